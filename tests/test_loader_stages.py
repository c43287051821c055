"""The loader's stages, each alone (artgen.shards: assign, read, shuffle, balance,
decode), on real shards of a small procedural build."""
import json

import numpy as np
import pytest

pytest.importorskip("torch")

from artgen.builder import Build, load_recipe  # noqa: E402
from artgen.contract import META, view_members  # noqa: E402
from artgen.errors import DataError  # noqa: E402
from artgen.shards import read_tar  # noqa: E402
from artgen.shards.assign import Assignment, assign, worker_part  # noqa: E402
from artgen.shards.balance import exactly, rank_quotas, resume_point  # noqa: E402
from artgen.shards.decode import choose_views, decode_sample, view_rng, views_for  # noqa: E402
from artgen.shards.folder import BuildFolder  # noqa: E402
from artgen.shards.read import read_items  # noqa: E402
from artgen.shards.shuffle import buffer_seed, shard_order, shuffled  # noqa: E402

RECIPE = """
name = "stages"
seed = 2
[objects]
source = "procedural"
specs = ["table", "storage_furniture"]
[variants]
per_joint = 2
[plan]
views = 6
endpoint_share = 0.34
[plan.camera]
width = 24
height = 20
[split]
test_share = 0.0
[shards]
samples_per_shard = 2
"""


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    folder = tmp_path_factory.mktemp("stages")
    (folder / "r.toml").write_text(RECIPE)
    Build(load_recipe(folder / "r.toml"), folder / "out").run(workers=2, progress=False)
    build = BuildFolder(folder / "out")
    return {str(build.shard_path(n)): c for n, c in build.shard_counts("train").items()}


def first_views(key, meta):
    return [0, 1]


def keys_read(assignment, **kw):
    return [item.key for item in read_items(assignment, first_views, _raise, **kw)]


def _raise(message, exc):
    raise DataError(message) from exc


def test_assignment_gives_every_sample_to_exactly_one_reader(shards):
    urls = sorted(shards)
    every = sorted(k for u in urls for k in read_tar(u))
    assert len(urls) >= 3
    for readers in (1, 2, len(urls), len(urls) + 2):    # whole shards, then strided
        parts = [assign(urls, r, readers) for r in range(readers)]
        read = [keys_read(p) for p in parts]
        assert sorted(k for keys in read for k in keys) == every
        assert [p.held(shards) for p in parts] == [len(keys) for keys in read]
        whole = readers <= len(urls)
        assert all((p.stride == 1) == whole for p in parts)


def test_a_resumed_worker_plays_the_reader_the_next_batch_comes_from():
    # 2 workers holding 5 and 3 samples, batches of 2: batches come 0, 1, 0, 1, 0
    assert resume_point([5, 3], 4, 2, True) == ([2, 2], 0)
    assert worker_part(0, 0, 2, 4, [5, 3], 2, True) == (0, 2)
    assert worker_part(0, 1, 2, 4, [5, 3], 2, True) == (1, 2)
    # rank 1 (readers 2 and 3), partial batches kept: 0, 1, 0, 1 (of 1), 0 (of 1);
    # after 6 worker 1 is next, so worker 0 plays reader 3 and worker 1 reader 2
    assert worker_part(1, 0, 2, 6, [9, 9, 5, 3], 2, False) == (3, 2)
    assert worker_part(1, 1, 2, 6, [9, 9, 5, 3], 2, False) == (2, 4)
    # batches dropped: worker 1 has one, so after 6 every batch is out
    assert worker_part(1, 0, 2, 6, [9, 9, 5, 3], 2, True) == (2, 4)


def test_the_shard_order_is_a_seeded_permutation_per_epoch(shards):
    urls = sorted(shards)
    a, again, later = (shard_order(urls, 7, e) for e in (0, 0, 1))
    assert sorted(a) == urls and a == again
    orders = {tuple(shard_order(urls, 7, e)) for e in range(6)}
    assert len(orders) > 1 and urls == sorted(shards)      # the input is left as it was


def test_the_sample_buffer_shuffles_from_its_seed_and_loses_nothing():
    items = list(range(50))
    a = list(shuffled(items, 16, buffer_seed(0, 0, 0)))
    assert sorted(a) == items and a != items
    assert a == list(shuffled(items, 16, buffer_seed(0, 0, 0)))
    assert a != list(shuffled(items, 16, buffer_seed(0, 0, 1)))    # another reader
    assert a != list(shuffled(items, 16, buffer_seed(0, 1, 0)))    # another epoch
    assert list(shuffled(items, 1, 5)) == items


def test_reading_keeps_only_the_keys_and_the_chosen_views(shards):
    url = sorted(shards)[0]
    stored = read_tar(url)
    key = sorted(stored)[1]
    (item,) = read_items(Assignment([url]), first_views, _raise, {key})
    assert item.key == key and item.views == [0, 1] and item.url == url
    assert item.meta == json.loads(stored[key][META])
    assert set(item.members) == view_members([0, 1]) <= set(stored[key])
    assert all(item.members[m] == stored[key][m] for m in item.members)


def test_reading_names_the_shard_and_the_sample_it_cannot_use(shards, tmp_path):
    url = sorted(shards)[0]
    cut = tmp_path / "cut.tar"
    data = open(url, "rb").read()
    cut.write_bytes(data[: len(data) // 2])
    seen = []
    list(read_items(Assignment([str(cut)]), first_views, lambda m, e: seen.append(m)))
    assert seen and str(cut) in seen[-1]

    def refuse(key, meta):
        raise DataError("no views at q=0")
    seen.clear()
    list(read_items(Assignment([url]), refuse, lambda m, e: seen.append(m)))
    assert seen == [f"{url}: sample {k}: no views at q=0" for k in sorted(read_tar(url))]


def test_exactly_pads_by_reading_again_and_cuts_at_the_count():
    assert list(exactly(iter("abc"), 7, lambda: iter("abc"))) == list("abcabca")
    assert list(exactly(iter("abcde"), 2, lambda: iter("abcde"))) == list("ab")
    assert list(exactly(iter(""), 3, lambda: iter(""))) == []      # nothing to repeat


def test_rank_quotas_refuse_a_rank_left_nothing_to_repeat():
    assert rank_quotas([3, 1, 2, 0], 2, 2, "pad", 3) == [3, 1, 4, 0]   # a reader repeats its own
    with pytest.raises(DataError, match="4 samples in 2 shards cannot be shared over 2 ranks"):
        rank_quotas([3, 1, 0, 0], 2, 2, "pad", 2)
    assert rank_quotas([3, 1, 0, 0], 2, 2, "drop", 2) == [0, 0, 0, 0]


def test_decoding_checks_the_meta_then_decodes_only_the_chosen_views(shards):
    url = sorted(shards)[0]
    key, members = sorted(read_tar(url).items())[0]
    meta = json.loads(members[META])
    views = views_for(key, meta, 2, 1, 3, 4)
    assert views == choose_views([v["q"] for v in meta["views"]], 2, 1, view_rng(3, 4, key))
    assert [meta["views"][i]["q"] for i in views[:4]] == [0, 0, 1, 1]
    sample = decode_sample(members, views, meta=meta)
    assert sample["rgb"].shape == (5, 3, 20, 24) and sample["key"] == key
    np.testing.assert_array_equal(sample["q"].numpy(),
                                  np.float32([meta["views"][i]["q"] for i in views]))
    broken = {**meta, "views": meta["views"][:1] + [{"q": 0.5}]}
    with pytest.raises(DataError):
        views_for(key, broken, 2, 1, 3, 4)


def test_larms_batch_pastes_the_foreground_on_white_and_draws_targets_from_every_view(
        shards):
    """The official config's data switches: `rgb = "fg_on_white"` gives the stored RGB on
    the foreground and white off it (the anti-aliased fringe, kept by default, gone);
    `targets_from = "all"` draws targets from every view, an input view included as
    often as chance has it, where the default never does."""
    url = sorted(shards)[0]
    key, members = sorted(read_tar(url).items())[0]
    meta = json.loads(members[META])
    views = list(range(len(meta["views"])))
    stored = decode_sample(members, views, meta=meta)
    white = decode_sample(members, views, meta=meta, rgb="fg_on_white")
    fg = stored["fg"].numpy()[:, 0]
    a, b = stored["rgb"].numpy(), white["rgb"].numpy()
    assert (a.transpose(1, 0, 2, 3)[:, fg] == b.transpose(1, 0, 2, 3)[:, fg]).all()
    assert (b.transpose(1, 0, 2, 3)[:, ~fg] == 255).all()
    assert (a.transpose(1, 0, 2, 3)[:, ~fg] < 255).any()     # a fringe there to remove
    qs = [0.0] * 4 + [1.0] * 4 + [0.5] * 4
    shares = {}
    for where in ("others", "all"):
        hits = 0
        for seed in range(600):
            chosen = choose_views(qs, 3, 1, np.random.default_rng(seed), targets_from=where)
            hits += chosen[-1] in chosen[:6]
        shares[where] = hits / 600
    assert shares["others"] == 0.0
    assert abs(shares["all"] - 6 / 12) < 0.07               # 6 of the 12 views are inputs
