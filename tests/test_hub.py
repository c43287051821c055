"""A build folder as Hugging Face `datasets` reads it: every split through the dataset
card, rows decoded to the loader's tensors, builds joined in either order or refused
with artgen's own message."""
import json

import pytest

datasets = pytest.importorskip("datasets")
torch = pytest.importorskip("torch")

from artgen import resources  # noqa: E402
from artgen.builder import Build, load_recipe  # noqa: E402
from artgen.errors import DataError  # noqa: E402
from artgen.shards.folder import BuildFolder  # noqa: E402
from artgen.shards.hub import collate, concatenate, larm_sample  # noqa: E402
from artgen.shards.loader import LarmShards  # noqa: E402
from artgen.shards.tar import read_tar  # noqa: E402

ARTICULATED = """
name = "hub"
[objects]
source = "procedural"
specs = ["table", "storage_furniture", "refrigerator", "safe", "oven"]
[variants]
per_joint = 1
[plan]
views = {views}
endpoint_share = 0.25
[plan.camera]
width = 48
height = 48
[split]
test_share = 0.34
held_out_categories = ["Oven"]
"""


def _build(folder, text):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "r.toml").write_text(text)
    Build(load_recipe(folder / "r.toml"), folder / "out").run(progress=False)
    return folder / "out"


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    root = tmp_path_factory.mktemp("hub")
    static = (resources.folder("asset_specs") / "static_demo.toml").read_text()
    static = static.replace("views = 16", "views = 4").replace("width = 128", "width = 48") \
        .replace("height = 128", "height = 48")
    return {"articulated": _build(root / "a", ARTICULATED.format(views=4)),
            "static": _build(root / "s", static),
            "six": _build(root / "six", ARTICULATED.format(views=6).replace(
                '"hub"', '"hub6"'))}


def test_load_dataset_of_the_folder_reads_every_split_whole(builds):
    folder = builds["articulated"]
    loaded = datasets.load_dataset(str(folder))
    counts = {s: len(BuildFolder(folder).index(s)) for s in ("train", "test", "heldout")}
    assert all(counts.values()), counts                   # the card names all three
    assert {s: len(loaded[s]) for s in loaded} == counts
    row = loaded["heldout"][0]
    assert isinstance(row["meta.json"], dict) and row["meta.json"]["object"]["category"] == \
        "Oven"
    card = (folder / "README.md").read_text()
    assert "split: heldout" in card and "license: mit" in card
    import yaml
    build = BuildFolder(folder)
    for record in yaml.safe_load(card.split("---")[1])["dataset_info"]["splits"]:
        # datasets 5 ignores a split record without num_bytes, with a warning every load
        assert set(record) == {"name", "num_bytes", "num_examples"}
        assert record["num_examples"] == counts[record["name"]]
        assert record["num_bytes"] == sum(build.shard_path(n).stat().st_size
                                          for n in build.shards(record["name"]))


def test_a_row_decodes_to_exactly_the_loaders_sample(builds):
    folder = builds["articulated"]
    rows = datasets.load_dataset(str(folder), split="train")
    ours = {s["key"]: s for s in LarmShards(folder, inputs=1, targets=2, seed=5, epoch=3,
                                            shuffle=False)}
    assert len(ours) == len(rows)
    for row in rows:
        theirs = larm_sample(row, inputs=1, targets=2, seed=5, epoch=3)
        mine = ours[theirs["key"]]
        for k in ("rgb", "depth", "fg", "part", "q"):
            assert theirs[k].dtype == mine[k].dtype and torch.equal(theirs[k], mine[k]), k
        for k in ("c2w", "fxfycxcy"):      # datasets keeps JSON numbers to 10 decimals
            assert theirs[k].dtype == mine[k].dtype
            torch.testing.assert_close(theirs[k], mine[k], rtol=0, atol=1e-6)
        assert theirs["depth"].dtype == torch.float32 and theirs["fg"].dtype == torch.bool
        assert theirs["depth"].max() > 0
    batch = next(iter(torch.utils.data.DataLoader(rows, batch_size=2,
                                                  collate_fn=collate(1, 2, seed=5))))
    assert batch["rgb"].shape == (2, 4, 3, 48, 48) and batch["fg"].dtype == torch.bool


def test_static_and_articulated_builds_concatenate_in_either_order(builds):
    a = datasets.load_dataset(str(builds["articulated"]), split="train")
    s = datasets.load_dataset(str(builds["static"]), split="train")
    for parts in ([a, s], [s, a]):
        both = concatenate(parts)
        assert len(both) == len(a) + len(s)
        kinds = {json.dumps(r["meta.json"]["target_joint"] is None) for r in both}
        assert kinds == {"true", "false"}                 # static rows and articulated ones
    six = datasets.load_dataset(str(builds["six"]), split="train")
    with pytest.raises(DataError, match="6 views against 4"):
        concatenate([a, six], ["articulated", "six"])
    with pytest.raises(DataError, match="3 parts but 2 names"):    # the third unchecked
        concatenate([a, a, six], ["articulated", "again"])


def test_a_broken_row_is_a_data_error_naming_the_row_and_member(builds):
    row = dict(datasets.load_dataset(str(builds["articulated"]), split="train")[0])
    key = row["meta.json"]["key"]
    broken = [({**row, "meta.json": {k: v for k, v in row["meta.json"].items()
                                     if k != "views"}}, "lacks 'views'"),
              ({**row, "meta.json": {k: v for k, v in row["meta.json"].items()
                                     if k != "key"}}, "lacks 'key'"),
              ({**row, **{k: {"bytes": b"not a png"} for k in row if k.endswith(".rgb.png")}},
               f"row {key}: 00[0-3].rgb.png does not decode"),
              ({**row, **{k: b"not an exr" for k in row if k.endswith(".depth.exr")}},
               f"row {key}: 00[0-3].depth.exr does not decode")]
    for bad, message in broken:
        with pytest.raises(DataError, match=message):
            larm_sample(bad, inputs=1, targets=2, seed=5, epoch=3)


def test_another_build_in_a_folder_of_the_same_name_is_not_read_from_the_cache(
        builds, tmp_path):
    """`datasets` keys a local folder's cache by its name and card: the card's sample
    fingerprint is what tells two `out` folders of one recipe apart."""
    first = datasets.load_dataset(str(builds["articulated"]), split="train")
    other = _build(tmp_path / "b", "seed = 1\n" + ARTICULATED.format(views=4))
    assert other.name == builds["articulated"].name
    second = datasets.load_dataset(str(other), split="train")
    expected = {e.key: e.sha256 for e in BuildFolder(other).index("train")}
    assert sorted(second["__key__"]) == sorted(expected)
    assert [r["meta.json"] for r in first] != [r["meta.json"] for r in second]
    folder = BuildFolder(other)
    on_disk = {k: json.loads(m["meta.json"]) for e in folder.index("train")
               for k, m in read_tar(folder.shard_path(e.shard)).items()}
    # datasets' Json column keeps 10 decimals (pandas' JSON): equal to 1e-9
    assert all(_close(r["meta.json"], on_disk[r["__key__"]]) for r in second)


def _close(a, b) -> bool:
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and \
            all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(map(_close, a, b))
    if isinstance(a, float) or isinstance(b, float):
        return abs(a - b) <= 1e-9 * max(1.0, abs(b))
    return a == b


def test_the_card_of_a_build_without_samples_lets_datasets_say_it_is_empty(tmp_path):
    from artgen.shards.card import card_text, is_own_card
    text = card_text(recipe="r", source="procedural", views=4, links=False,
                     splits={"train": 0, "test": 0}, categories={}, objects=0,
                     artgen_version="x", schema_version=3, samples_fingerprint="f")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "README.md").write_text(text)
    assert is_own_card(text)
    with pytest.raises(FileNotFoundError, match="doesn't contain any data files"):
        datasets.load_dataset(str(tmp_path / "b"), cache_dir=str(tmp_path / "cache"))
