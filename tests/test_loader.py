"""The trainers' loader: tensors that match the stored views, splits across DDP ranks
and DataLoader workers without repeats, seeded shuffling, resume; plain webdataset."""
import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
from torch.utils.data import DataLoader  # noqa: E402

from artgen.builder import Build, load_recipe  # noqa: E402
from artgen.shards.folder import BuildFolder  # noqa: E402
from artgen.contract import member  # noqa: E402
from artgen.imageio import decode_exr, decode_png  # noqa: E402
from artgen.shards import read_tar  # noqa: E402
from artgen.shards.loader import LarmShards  # noqa: E402


def build_shards(folder, split="train"):
    build = BuildFolder(folder)
    return [str(build.shard_path(n)) for n in build.shards(split)]


RECIPE = """
name = "loader"
seed = 1
[objects]
source = "procedural"
specs = ["table", "storage_furniture", "refrigerator"]
[variants]
per_joint = 2
[plan]
views = 8
[plan.camera]
width = 40
height = 32
[split]
test_share = 0.0
[shards]
samples_per_shard = {per_shard}
"""


def build(tmp_path_factory, per_shard):
    folder = tmp_path_factory.mktemp(f"build{per_shard}")
    (folder / "r.toml").write_text(RECIPE.format(per_shard=per_shard))
    Build(load_recipe(folder / "r.toml"), folder / "out").run(workers=2, progress=False)
    return folder / "out"


@pytest.fixture(scope="module")
def many_shards(tmp_path_factory):
    return build(tmp_path_factory, 1)          # 10 shards: whole shards per reader


@pytest.fixture(scope="module")
def few_shards(tmp_path_factory):
    return build(tmp_path_factory, 4)          # 3 shards: fewer than 4 readers


@pytest.fixture(scope="module")
def uneven_shards(tmp_path_factory):
    return build(tmp_path_factory, 3)          # 4 shards of 3, 3, 3, 1: whole shards


@pytest.fixture(scope="module")
def mixing(tmp_path_factory):
    """Shards as the demo writes them: 16 samples, the 4 variants of an object-joint
    next to each other (48 samples of 12 object-joints)."""
    folder = tmp_path_factory.mktemp("mixing")
    recipe = RECIPE.format(per_shard=16).replace("per_joint = 2", "per_joint = 4").replace(
        '"refrigerator"]', '"refrigerator", "safe", "trash_can", "microwave", "oven"]'
    ).replace("views = 8", "views = 6\nendpoint_share = 0.34")
    (folder / "r.toml").write_text(recipe)
    Build(load_recipe(folder / "r.toml"), folder / "out").run(workers=2, progress=False)
    return folder / "out"


def all_keys(folder):
    return sorted(k for url in build_shards(folder) for k in read_tar(url))


def test_sample_tensors_match_the_stored_views(many_shards):
    ds = LarmShards(many_shards, inputs=2, targets=2, with_plucker=True, shuffle=False)
    sample = next(iter(ds))
    assert sample["rgb"].shape == (6, 3, 32, 40) and sample["rgb"].dtype == torch.uint8
    assert sample["fg"].dtype == torch.bool and sample["depth"].dtype == torch.float32
    assert sample["depth"].shape == sample["fg"].shape == (6, 1, 32, 40)
    assert sample["plucker"].shape == (6, 6, 32, 40)
    assert sample["q"][:2].tolist() == [0, 0] and sample["q"][2:4].tolist() == [1, 1]
    members = read_tar(build_shards(many_shards)[0])[sample["key"]]
    meta = json.loads(members["meta.json"])
    # find which stored view each tensor came from by its camera, then compare pixels
    for v in range(6):
        i = next(i for i, r in enumerate(meta["views"])
                 if np.allclose(r["c2w"], sample["c2w"][v].numpy(), atol=1e-6))
        depth = decode_exr(members[member(i, "depth")])["Y"]
        np.testing.assert_array_equal(sample["depth"][v, 0].numpy(), depth)
        rgb = decode_png(members[member(i, "rgb")])
        np.testing.assert_array_equal(sample["rgb"][v].permute(1, 2, 0).numpy(), rgb)
        assert sample["q"][v] == meta["views"][i]["q"]
    assert not torch.any(sample["part"] & ~sample["fg"])
    assert torch.equal(sample["fg"], sample["depth"] > 0)
    assert sample["joint"]["axis"].shape == (3,)


def test_resizing_scales_intrinsics_and_keeps_masks_binary(many_shards):
    full = next(iter(LarmShards(many_shards, inputs=2, shuffle=False)))
    half = next(iter(LarmShards(many_shards, inputs=2, shuffle=False, size=(16, 20))))
    assert half["rgb"].shape[-2:] == (16, 20) and full["key"] == half["key"]
    np.testing.assert_allclose(half["fxfycxcy"].numpy(), full["fxfycxcy"].numpy() / 2,
                               rtol=1e-6)
    assert half["part"].dtype == torch.bool and half["part"].any()


@pytest.mark.parametrize("fixture", ["many_shards", "few_shards"])
def test_workers_cover_every_sample_once(fixture, request):
    folder = request.getfixturevalue(fixture)
    ds = LarmShards(folder, inputs=2, seed=4)
    keys = [k for batch in DataLoader(ds, batch_size=2, num_workers=2) for k in batch["key"]]
    assert sorted(keys) == all_keys(folder)


def _ddp_reader(rank, folders, init, out, balances):
    """One DDP rank: for each folder and balance, a plain `for batch in loader` loop with
    an all-reduce per batch, as a trainer has; a rank with fewer batches would leave the
    other waiting."""
    import torch.distributed as dist
    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=2)
    for name, folder in folders.items():
        for balance in balances:
            ds = LarmShards(folder, inputs=2, seed=7, epoch=1, balance=balance)
            keys = []
            for b in DataLoader(ds, batch_size=1, num_workers=2):
                dist.all_reduce(torch.ones(1))
                keys += b["key"]
            Path(out, f"rank{rank}_{name}_{balance}.json").write_text(json.dumps(keys))
    dist.destroy_process_group()


@pytest.mark.slow
def test_ddp_ranks_get_equal_counts_and_pad_sees_every_sample(uneven_shards, few_shards,
                                                              tmp_path):
    """Two real ranks (gloo, two workers each) over shards whose counts do not split
    evenly (uneven shards; fewer shards than readers): the same number of batches on
    both, so the all-reduce loop ends; `pad` covers every sample (the only repeats make
    up the shorter rank), `drop` repeats nothing (all read by one pair of ranks, one
    after the other)."""
    import torch.multiprocessing as tmp
    folders = {"uneven": str(uneven_shards), "few": str(few_shards)}
    tmp.spawn(_ddp_reader, args=(folders, f"file://{tmp_path}/init", str(tmp_path),
                                 ["pad", "drop"]), nprocs=2, join=True)
    for name, folder in folders.items():
        keys = all_keys(Path(folder))
        for balance in ("pad", "drop"):
            a, b = (json.loads((tmp_path / f"rank{r}_{name}_{balance}.json").read_text())
                    for r in (0, 1))
            assert len(a) == len(b), (name, balance)
            if balance == "pad":
                assert set(a) | set(b) == set(keys)
                assert len(a) + len(b) - len(keys) == len(a + b) - len(set(a) | set(b)) \
                    < len(keys)
            else:
                assert len(a + b) == len(set(a + b)) and set(a + b) <= set(keys)
                assert len(a) + len(b) >= len(keys) - 2 * 4    # at most a shard per rank cut


def test_rank_quotas_are_equal_and_pad_or_cut_the_fewest():
    from artgen.shards.balance import quotas
    # 2 ranks x 2 workers holding 5+4 and 3+0 samples
    assert quotas([5, 4, 3, 0], 2, "pad") == [5, 4, 9, 0]
    assert quotas([5, 4, 3, 0], 2, "drop") == [1, 2, 3, 0]      # cut evenly from the fullest
    assert quotas([2, 2, 2, 2], 2, "pad") == [2, 2, 2, 2]
    pad = quotas([7, 1, 2, 2, 0, 3], 2, "pad")
    assert [sum(pad[i:i + 2]) for i in (0, 2, 4)] == [8, 8, 8]


def test_a_shuffled_batch_mixes_objects_as_a_uniform_draw_does(mixing):
    """The trainer-data issue's defect: shards in build order put the 4 variants of one
    object-joint in one batch. Share of batches of 4 with two samples of one
    object-joint: the loader's over 6 epochs against uniform permutations, and against
    the same loader with no buffer (which must be far worse, or the test proves
    nothing)."""
    def groups(keys):
        return [k.rsplit("_", 1)[0] for k in keys]

    def crowded(keys):
        g = groups(keys)
        batches = [g[i:i + 4] for i in range(0, len(g) - 3, 4)]
        return np.mean([len(set(b)) < len(b) for b in batches])

    def rate(**kw):
        ds = LarmShards(mixing, inputs=2, seed=0, **kw)
        out = []
        for epoch in range(6):
            ds.set_epoch(epoch)
            out.append(crowded([s["key"] for s in ds]))
        return float(np.mean(out))

    keys = all_keys(mixing)
    rng = np.random.default_rng(0)
    uniform = np.mean([crowded(list(rng.permutation(keys))) for _ in range(400)])
    shuffled, unbuffered = rate(shuffle_buffer=16), rate(shuffle_buffer=1)
    assert unbuffered > 0.9                                   # the defect, reproduced
    assert abs(shuffled - uniform) < 0.15, (shuffled, uniform)


def test_persistent_workers_see_each_epoch(many_shards):
    """`set_epoch` in the main process reaches workers that live across epochs: each
    epoch its own order and view choice, and an epoch asked for again repeats."""
    ds = LarmShards(many_shards, inputs=2, seed=2)
    loader = DataLoader(ds, batch_size=None, num_workers=2, persistent_workers=True)

    def epoch(e):
        ds.set_epoch(e)
        return [(s["key"], s["c2w"][0].sum().item()) for s in loader]

    e0, e1, again = epoch(0), epoch(1), epoch(0)
    assert e0 != e1 and e0 == again
    assert sorted(k for k, _ in e0) == sorted(k for k, _ in e1) == all_keys(many_shards)


def test_epochs_shuffle_from_the_seed_and_resume_skips_what_was_consumed(many_shards):
    def order(seed, epoch, workers=0, consumed=0):
        ds = LarmShards(many_shards, inputs=2, seed=seed)
        ds.resume(epoch, consumed, batch_size=1, drop_last=False)
        return [k for b in DataLoader(ds, batch_size=1, num_workers=workers)
                for k in b["key"]]
    first = order(0, 0)
    assert first == order(0, 0) and first != order(0, 1) and sorted(first) == all_keys(
        many_shards)
    assert order(3, 2, consumed=4) == order(3, 2)[4:]        # in-process: exact order
    full = order(3, 2, workers=2)                             # workers: the same samples
    resumed = order(3, 2, workers=2, consumed=5)
    assert sorted(resumed) == sorted(full[5:]) and not set(resumed) & set(full[:5])


@pytest.mark.parametrize("fixture", ["uneven_shards", "few_shards"])
def test_resume_as_the_trainer_uses_it_delivers_every_sample_once(request, fixture):
    """DataLoader workers, batches > 1, uneven shards (4 shards of 3, 3, 3, 1: one
    worker runs dry first), two epochs, resumed at every batch of the epoch and resumed
    twice in one epoch: the rest of the epoch is exactly what the uninterrupted run
    delivers, so every sample comes once per epoch."""
    folder = request.getfixturevalue(fixture)
    ds = LarmShards(folder, inputs=2, seed=5)

    def order(epoch, workers, batch, consumed=0, stop=None):
        ds.resume(epoch, consumed, batch_size=batch, drop_last=True)
        keys = []
        for b in DataLoader(ds, batch_size=batch, num_workers=workers, drop_last=True):
            keys += b["key"]
            if stop is not None and consumed + len(keys) >= stop:
                break
        return keys

    for workers, batch, epoch in ((2, 2, 0), (2, 1, 1), (3, 2, 1), (2, 3, 0)):
        full = order(epoch, workers, batch)
        assert len(full) == len(set(full)), (workers, batch)
        for consumed in range(batch, len(full), batch):
            assert order(epoch, workers, batch, consumed) == full[consumed:], \
                (workers, batch, consumed)
        # resumed, stopped two batches later, resumed again: still the same epoch
        first = order(epoch, workers, batch, batch, stop=3 * batch)
        again = order(epoch, workers, batch, 3 * batch)
        assert full[:batch] + first + again == full, (workers, batch)


def test_a_rank_outside_the_world_is_refused(many_shards):
    from artgen.errors import UsageError
    for rank, world in ((3, 1), (-1, 2), (0, 0), (0, -1), (1.0, 2)):
        with pytest.raises(UsageError, match="need a whole world_size >= 1 and 0 <= rank"):
            LarmShards(many_shards, rank=rank, world_size=world)
    with pytest.raises(UsageError, match="consumed -1"):
        LarmShards(many_shards).resume(0, -1, batch_size=1, drop_last=False)
    with pytest.raises(TypeError, match="batch_size"):     # never left to a default
        LarmShards(many_shards).resume(0, 4)
    with pytest.raises(UsageError, match="epoch 9223372036854775808"):
        LarmShards(many_shards).set_epoch(2 ** 63)


def test_plain_webdataset_reads_the_shards(many_shards):
    import webdataset as wds
    urls = build_shards(many_shards)
    samples = list(wds.WebDataset(urls, shardshuffle=False).decode("pil"))
    assert sorted(s["__key__"] for s in samples) == all_keys(many_shards)
    s = samples[0]
    assert s["meta.json"]["key"] == s["__key__"]
    assert s["000.fg.png"].size == (40, 32) and isinstance(s["000.depth.exr"], bytes)


def test_shard_urls_webdataset_opens_work_too(many_shards):
    """A pipe: URL gives a stream that cannot seek: the reader must read through it."""
    local = build_shards(many_shards)
    urls = [f"pipe:cat {u}" for u in local]
    a = [s["key"] for s in LarmShards(urls, inputs=2, shuffle=False)]
    b = [s["key"] for s in LarmShards(local, inputs=2, shuffle=False)]
    assert a == b and sorted(a) == all_keys(many_shards)
    one = next(iter(LarmShards(urls[:1], inputs=2, shuffle=False)))
    two = next(iter(LarmShards(local[:1], inputs=2, shuffle=False)))
    assert torch.equal(one["rgb"], two["rgb"]) and torch.equal(one["depth"], two["depth"])


def test_every_common_reader_decodes_the_depth_member_to_the_same_values(many_shards,
                                                                         tmp_path):
    """OpenEXR, OpenCV with EXR enabled and imageio (its OpenCV plugin) read the depth
    member of a shard to the loader's float array, background zeros included; a
    schema-2 sample (channel "Z") still reads in artgen."""
    import os
    import subprocess
    import sys
    members = next(iter(read_tar(build_shards(many_shards)[0]).values()))
    data = members[member(0, "depth")]
    truth = next(iter(LarmShards(many_shards, inputs=2, shuffle=False, keys=[
        json.loads(members["meta.json"])["key"]])))
    path = tmp_path / "d.exr"
    path.write_bytes(data)
    ours = decode_exr(data)["Y"]
    assert (ours > 0).any() and (ours == 0).any()
    code = ("import sys, numpy as np, cv2, imageio.v3 as iio\n"
            "a = cv2.imread(sys.argv[1], cv2.IMREAD_UNCHANGED)\n"
            "b = iio.imread(sys.argv[1], plugin='opencv', flags=cv2.IMREAD_UNCHANGED)\n"
            "np.save(sys.argv[2], np.stack([a, b]))\n")
    env = dict(os.environ, OPENCV_IO_ENABLE_OPENEXR="1")    # read when cv2 is imported
    subprocess.run([sys.executable, "-c", code, str(path), str(tmp_path / "r.npy")],
                   check=True, env=env)
    for array in np.load(tmp_path / "r.npy"):
        assert array.dtype == np.float32
        np.testing.assert_array_equal(array, ours)
    views = [i for i, r in enumerate(json.loads(members["meta.json"])["views"])
             if np.allclose(r["c2w"], truth["c2w"][0].numpy(), atol=1e-6)]
    np.testing.assert_array_equal(decode_exr(members[member(views[0], "depth")])["Y"],
                                  truth["depth"][0, 0].numpy())

    from artgen.contract import decode
    from artgen.imageio import encode_exr
    old = dict(members, **{member(0, "depth"): encode_exr({"Z": ours})})
    np.testing.assert_array_equal(decode(old, 0, "depth"), ours)
