"""Exports checked against the facts the readers depend on (docs/design.md, Export
targets): file names, frame counts, axes, alpha, mask paths, depth channel and range."""
import glob
import json
from pathlib import Path

import numpy as np
import pytest

from artgen.builder import Build, load_recipe
from artgen.cli.main import main
from artgen.contract import member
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
[split]
test_share = 0.0
"""


def built(tmp_path, name, **fmt):
    (tmp_path / f"{name}.toml").write_text(RECIPE.format(**fmt))
    out = tmp_path / name
    Build(load_recipe(tmp_path / f"{name}.toml"), out).run(progress=False)
    return out


@pytest.fixture(scope="module")
def paired512(tmp_path_factory):
    return built(tmp_path_factory.mktemp("e"), "paired", mode="paired", views=32,
                 width=384, height=512)


@pytest.mark.slow
def test_larm_export_meets_the_readers_facts(paired512, tmp_path):
    assert main(["export", str(paired512), "--format", "larm", "--out", str(tmp_path / "x")]) == 0
    lines = (tmp_path / "x" / "list.txt").read_text().splitlines()
    assert len(lines) == 1 and "opencv_cameras" in lines[0]
    metas = sorted(glob.glob(lines[0].replace("opencv_cameras", "meta_*")))
    assert [Path(m).name for m in metas] == ["meta_0.00.json", "meta_0.50.json",
                                              "meta_1.00.json"]
    folder = Path(metas[0]).parent
    assert folder.name.startswith("views_table-0_joint_0_") and "color" not in str(folder)
    key, members = next(iter(read_tar(next(paired512.glob("*.tar"))).items()))
    src = json.loads(members["meta.json"])
    for path in metas:
        meta = json.loads(Path(path).read_text())
        q = "%.2f" % meta["joint_pose"]
        assert Path(path).name == f"meta_{q}.json"
        frames = [k for k in meta["sample_0"] if k.startswith("input_frame_")]
        assert sorted(frames) == sorted(f"input_frame_{i}" for i in range(32))
        K = np.array(meta["sample_0"]["intrinsics"])
        assert K.shape == (3, 3) and K[0, 0] == src["views"][0]["fxfycxcy"][0]
        # frame i of state q is camera i of the paired plan, in Blender camera axes
        view = next(v for v in src["views"] if v["camera_index"] == 5 and
                    "%.2f" % v["q"] == q)
        np.testing.assert_allclose(meta["sample_0"]["input_frame_5"]["transform_matrix"],
                                   np.array(view["c2w"]) @ np.diag([1, -1, -1, 1]))
    colour = folder / "color_1.00_in_05.png"
    rgba = decode_png(colour.read_bytes())
    assert rgba.shape == (512, 384, 4)
    index = next(i for i, v in enumerate(src["views"]) if v["camera_index"] == 5
                 and v["q"] == 1.0)
    fg = decode_png(members[member(index, "fg")])
    np.testing.assert_array_equal(rgba[..., 3], fg)                  # alpha = foreground
    mask = Path(str(colour).replace("color", "mask"))
    assert mask.exists()
    np.testing.assert_array_equal(decode_png(mask.read_bytes()),
                                  decode_png(members[member(index, "part")]))
    depth = read_exr(folder / "depth_1.00_in_05.exr")
    assert depth["B"].dtype == np.float32
    assert np.all(depth["B"][fg > 0] < 5) and np.all(depth["B"][fg == 0] == 1e10)


def test_lvsm_export_frames_are_opencv_w2c(paired512, tmp_path):
    result = export(paired512, "lvsm", tmp_path / "l")
    assert result["variants"] == 1 and not result["warnings"]
    scene = json.loads(Path((tmp_path / "l" / "scenes.txt").read_text().split()[0]).read_text())
    assert "." not in scene["scene_name"] and len(scene["frames"]) == 96
    key, members = next(iter(read_tar(next(paired512.glob("*.tar"))).items()))
    src = json.loads(members["meta.json"])
    f = scene["frames"][7]
    np.testing.assert_allclose(np.linalg.inv(f["w2c"]), src["views"][7]["c2w"], atol=1e-9)
    assert decode_png(Path(f["image_path"]).read_bytes()).shape == (512, 384, 3)


def test_larm_export_refuses_a_build_its_reader_cannot_use(tmp_path):
    mixed = built(tmp_path, "mixed", mode="mixed", views=4, width=32, height=32)
    with pytest.raises(ExportError, match="paired plan"):
        export(mixed, "larm", tmp_path / "x")
    few = built(tmp_path, "few", mode="paired", views=4, width=32, height=32)
    with pytest.raises(ExportError, match="exactly 32 frames"):
        export(few, "larm", tmp_path / "y")
    assert not list((tmp_path / "y").glob("views_*"))
    assert main(["export", str(few), "--format", "larm", "--out", str(tmp_path / "z")]) == 2
