"""Exports read back the way their readers read them (docs/building.md, Exports): the
LARM loader's meta_*.json, Blender-axis c2w, one K per state, RGBA alpha, mask and
depth paths, depth channel B; LVSM's scene JSONs with OpenCV w2c and fxfycxcy. The
cameras and depths that come back agree with the shard's by reprojection."""
import glob
import json
from pathlib import Path

import numpy as np
import pytest

from artgen.builder import Build, load_recipe
from artgen.cameras import Camera
from artgen.cli.main import main
from artgen.contract import SCHEMA_VERSION, decode
from artgen.imageio import decode_png, read_exr
from artgen.shards import read_tar
from artgen.shards.export import ExportError, export

RECIPE = """
name = "export"
[objects]
source = "procedural"
specs = ["table"]
[variants]
per_joint = 1
[plan]
mode = "{mode}"
views = {views}
states = [0.0, 0.5, 1.0]
[plan.camera]
width = {width}
height = {height}
intrinsics = "{intrinsics}"
[split]
test_share = 0.0
"""


def built(tmp_path, name, intrinsics="per_variant", **fmt):
    (tmp_path / f"{name}.toml").write_text(RECIPE.format(intrinsics=intrinsics, **fmt))
    out = tmp_path / name
    Build(load_recipe(tmp_path / f"{name}.toml"), out).run(progress=False)
    return out


@pytest.fixture(scope="module")
def paired512(tmp_path_factory):
    """A paired build the LARM loader can read: 32 cameras x 3 states, 512 px high,
    intrinsics drawn once per variant."""
    return built(tmp_path_factory.mktemp("e"), "paired", mode="paired", views=32,
                 width=384, height=512)


def the_sample(build: Path) -> tuple[str, dict, dict]:
    key, members = next(iter(read_tar(next(build.glob("*.tar"))).items()))
    return key, json.loads(members["meta.json"]), members


def read_like_larm(list_line: str) -> dict[str, list[dict]]:
    """What LARM's data/data_mask.py (part mode) makes of one list line: per state the
    32 frames' K, OpenCV c2w (transform_matrix @ blender2opencv), RGBA image, mask and
    depth (channel B, clipped to [0, 5])."""
    blender2opencv = np.diag([1.0, -1.0, -1.0, 1.0])
    states = {}
    for path in glob.glob(list_line.replace("opencv_cameras", "meta_*")):
        qpos = Path(path).name.split("_")[-1].replace(".json", "")
        meta = json.loads(Path(path).read_text())
        assert f"{meta['joint_pose']:.2f}" == qpos
        k = np.array(meta["sample_0"]["intrinsics"])
        frames = []
        for i in range(32):
            image = str(Path(path).parent / f"color_{qpos}_in_{i:02d}.png")
            depth = read_exr(image.replace("color", "depth").replace(".png", ".exr"))["B"]
            frames.append({
                "K": k, "c2w": np.array(meta["sample_0"][f"input_frame_{i}"]
                                        ["transform_matrix"]) @ blender2opencv,
                "rgba": decode_png(Path(image).read_bytes()),
                "mask": decode_png(Path(image.replace("color", "mask")).read_bytes()),
                "depth": np.clip(depth, 0.0, 5.0)})
        states[qpos] = frames
    return states


def camera_of(frame: dict, width: int, height: int) -> Camera:
    k = frame["K"]
    return Camera(frame["c2w"], k[0, 0], k[1, 1], k[0, 2], k[1, 2], width, height)


def test_larm_export_reads_back_as_the_loader_reads_it(paired512, tmp_path):
    assert main(["export", str(paired512), "--format", "larm", "--out",
                 str(tmp_path / "x")]) == 0
    lines = (tmp_path / "x" / "list.txt").read_text().splitlines()
    assert len(lines) == 1 and lines[0].endswith("/opencv_cameras.json")
    states = read_like_larm(lines[0])
    assert sorted(states) == ["0.00", "0.50", "1.00"]
    _, src, members = the_sample(paired512)
    for qpos, frames in states.items():
        for i in (0, 5, 31):
            index = next(j for j, v in enumerate(src["views"]) if v["camera_index"] == i
                         and f"{v['q']:.2f}" == qpos)
            truth = Camera.from_record(src["views"][index])
            frame = frames[i]
            fg = frame["rgba"][..., 3] > 0
            np.testing.assert_array_equal(fg, decode(members, index, "fg") > 0)  # alpha
            np.testing.assert_array_equal(frame["mask"], decode(members, index, "part"))
            assert frame["rgba"].shape == (512, 384, 4)
            # the cameras and depths the loader sees put every surface point where the
            # shard's camera and depth do (one K per state is every frame's own K)
            cam = camera_of(frame, 384, 512)
            got = cam.unproject(np.where(fg, frame["depth"], 0))
            want = truth.unproject(decode(members, index, "depth"))
            np.testing.assert_allclose(got, want, atol=1e-5)
            assert np.all(frame["depth"][~fg] == 5.0)      # background: the far clip


def test_larm_export_refuses_per_view_intrinsics_naming_the_frames(tmp_path):
    per_view = built(tmp_path, "pv", intrinsics="per_view", mode="paired", views=32,
                     width=384, height=512)
    with pytest.raises(ExportError, match=r"other intrinsics \(state 0\.00, frames 0 and "
                                          r"\d+\).*per_variant"):
        export(per_view, "larm", tmp_path / "x")
    assert not (tmp_path / "x").exists()                  # a refusal writes nothing


def test_larm_export_refuses_a_build_its_reader_cannot_use(tmp_path):
    mixed = built(tmp_path, "mixed", mode="mixed", views=4, width=32, height=32)
    with pytest.raises(ExportError) as refused:
        export(mixed, "larm", tmp_path / "x")
    lines = str(refused.value).splitlines()        # every problem at once, each its fix
    assert "2 problems" in lines[0] and all("; fix: " in line for line in lines[1:])
    assert "paired plan" in lines[1] and 'plan.mode = "paired"' in lines[1]
    assert "512 pixels high" in lines[2] and "--resolution 32" in lines[2]
    few = built(tmp_path, "few", mode="paired", views=4, width=32, height=32)
    with pytest.raises(ExportError, match="exactly 32 frames") as refused:
        export(few, "larm", tmp_path / "y")
    assert "fix: plan.views = 32" in str(refused.value) and "512 pixels" in str(refused.value)
    assert not (tmp_path / "y").exists()
    assert main(["export", str(few), "--format", "larm", "--out", str(tmp_path / "z")]) == 2


def test_larm_export_at_the_resolution_of_the_users_config(tmp_path, capsys):
    """`--resolution` is the `resolution` of the LARM config that reads the export: a
    128 px paired build exports at 128 (and is refused at the default 512, with that
    fix named); the frames read back at 128."""
    small = built(tmp_path, "small", mode="paired", views=32, width=96, height=128)
    with pytest.raises(ExportError, match="--resolution 128"):
        export(small, "larm", tmp_path / "x")
    assert main(["export", str(small), "--format", "larm", "--out", str(tmp_path / "x"),
                 "--resolution", "128"]) == 0
    line = (tmp_path / "x" / "list.txt").read_text().splitlines()[0]
    frames = read_like_larm(line)
    assert sorted(frames) == ["0.00", "0.50", "1.00"]
    assert all(f["rgba"].shape == (128, 96, 4) for fs in frames.values() for f in fs)
    with pytest.raises(SystemExit) as stop:
        main(["export", str(small), "--format", "larm", "--out", str(tmp_path / "y"),
              "--resolution", "0"])
    assert stop.value.code == 2 and "--resolution: 0: must be" in capsys.readouterr().err


def test_lvsm_export_is_one_scene_per_state_with_opencv_w2c(paired512, tmp_path):
    result = export(paired512, "lvsm", tmp_path / "l")
    assert result["folders"] == 3
    paths = (tmp_path / "l" / "scenes.txt").read_text().split()
    scenes = [json.loads(Path(p).read_text()) for p in paths]
    key, src, members = the_sample(paired512)
    assert [s["scene_name"] for s in scenes] == [f"{key}_q0p00", f"{key}_q0p50",
                                                 f"{key}_q1p00"]
    for scene, q in zip(scenes, (0.0, 0.5, 1.0)):
        assert "." not in scene["scene_name"] and len(scene["frames"]) == 32
        assert {f["q"] for f in scene["frames"]} == {q}      # a window never mixes states
        for i in (0, 9):
            frame = scene["frames"][i]
            index = next(j for j, v in enumerate(src["views"]) if v["camera_index"] == i
                         and v["q"] == q)
            truth = Camera.from_record(src["views"][index])
            np.testing.assert_allclose(np.linalg.inv(frame["w2c"]), truth.c2w, atol=1e-9)
            np.testing.assert_allclose(frame["fxfycxcy"], truth.fxfycxcy)
            image = decode_png(Path(frame["image_path"]).read_bytes())
            assert image.shape == (512, 384, 3)
            np.testing.assert_array_equal(image, decode(members, index, "rgb"))


def test_lvsm_export_refuses_scenes_too_short_for_its_loader(tmp_path):
    few = built(tmp_path, "few", mode="paired", views=4, width=32, height=32)
    with pytest.raises(ExportError, match="at least 27 frames"):
        export(few, "lvsm", tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_hugging_face_datasets_loads_a_build_map_style_and_streaming(tmp_path):
    """One schema for every sample (docs/design.md, Shards): Hugging Face `datasets`
    (what the Hub's viewer runs) reads a build's train split as it is."""
    datasets = pytest.importorskip("datasets")
    (tmp_path / "hf.toml").write_text(RECIPE.format(
        intrinsics="per_view", mode="mixed", views=4, width=32, height=32).replace(
        'specs = ["table"]', 'specs = ["table", "safe", "microwave"]'))
    build = tmp_path / "hf"
    Build(load_recipe(tmp_path / "hf.toml"), build).run(progress=False)
    index = [json.loads(line) for line in (build / "index.jsonl").read_text().splitlines()]
    keys = {e["key"] for e in index if e["split"] == "train"}
    shards = sorted({str(build / e["shard"]) for e in index if e["split"] == "train"})
    table = datasets.load_dataset("webdataset", data_files={"train": shards}, split="train",
                                  cache_dir=str(tmp_path / "cache"))
    assert len(table) == len(keys) >= 3
    row = table[0]
    assert row["meta.json"]["schema_version"] == SCHEMA_VERSION
    assert np.asarray(row["000.rgb.png"]).shape == (32, 32, 3)
    streamed = list(datasets.load_dataset("webdataset", data_files={"train": shards},
                                          split="train", streaming=True))
    assert {r["__key__"] for r in streamed} == keys


@pytest.mark.slow
def test_the_shipped_larm_recipe_exports_without_complaint(partnet_root, tmp_path):
    """asset_specs/larm_paired.toml as shipped (one real object, one variant, pyrender
    instead of Cycles and 128 px instead of 512, for time; exported for a LARM config
    at that resolution) builds data the LARM export takes as it is."""
    from artgen import resources
    recipe = load_recipe(resources.folder("asset_specs") / "larm_paired.toml",
                         data_root=str(partnet_root))
    recipe.objects.ids, recipe.objects.categories = ["40147"], []
    recipe.variants.per_joint, recipe.render.backend, recipe.render.settings = 1, "pyrender", {}
    recipe.split.test_share = 0.0
    recipe.plan.camera.width = recipe.plan.camera.height = 128
    Build(recipe, tmp_path / "b").run(progress=False)
    result = export(tmp_path / "b", "larm", tmp_path / "x", resolution=128)
    assert result["samples"] == 2                         # door and drawer
    line = (tmp_path / "x" / "list.txt").read_text().splitlines()[0]
    assert sorted(read_like_larm(line)) == ["0.00", "0.25", "0.50", "0.75", "1.00"]
