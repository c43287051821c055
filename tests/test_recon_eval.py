"""Reconstruction, part two: fused meshes, the exported URDF in yourdfpy and SAPIEN's
PhysX, and `artgen eval` with the oracle and with a LARM checkpoint (a file of its own,
so the slow halves of reconstruction run on different test workers)."""
import copy
import json

import numpy as np
import pytest

from artgen.assets import builtin_specs
from artgen.recon.evaluate import (EvalConfig, evaluate, evaluate_parts,
                                   reconstruction_variant, shared_variants)
from artgen.recon.sources import OracleSource
from helpers import recon_objects, variant


@pytest.fixture(scope="module")
def objects(partnet_root, tmp_path_factory):
    return recon_objects(partnet_root, tmp_path_factory.mktemp("recon"))


# -- meshes, asset, evaluation ---------------------------------------------------------
# Geometry scored at the fusion states only (whose oracle renders it reuses) and 4
# appearance views per state: the same checks for half the renders.
FEWER_VIEWS = {"metric_states": 3, "appearance_views": 4}


@pytest.mark.slow
def test_reconstructed_drawer_meshes_urdf_and_metrics(objects, pyrender_renderer, tmp_path):
    import yourdfpy
    v = variant(objects, "40147", "joint_1")
    drawn, renderer = [], copy.copy(pyrender_renderer)    # every view drawn, of any variant
    renderer.render = lambda variant, plan, scene: drawn.extend(
        (id(variant), w.camera.c2w.tobytes(), w.q) for w in plan.views) or \
        pyrender_renderer.render(variant, plan, scene)
    row = evaluate(v, OracleSource(v, renderer), tmp_path,
                   EvalConfig(points=20000, **FEWER_VIEWS), renderer)
    # the oracle given as the source also scores: no view of the truth is drawn twice
    assert len(drawn) == len(set(drawn)) and len({d[0] for d in drawn}) == 2
    for name in ("body", "part"):
        assert row[f"chamfer_{name}"] < 0.01 and row[f"fscore_{name}"] > 0.95, row
    assert row["chamfer_all"] < 0.01 and row["fscore_all"] > 0.95
    assert all(row["parts"][0]["joint_success"].values())
    assert row["appearance_psnr"] > 15
    urdf = tmp_path / "asset" / "mobility.urdf"
    robot = yourdfpy.URDF.load(str(urdf))
    assert robot.actuated_joint_names == ["joint_0"]
    est = row["parts"][0]["estimate"]
    robot.update_cfg({"joint_0": est["range"]})
    moved = robot.get_transform("part_0", "base")
    np.testing.assert_allclose(moved[:3, 3], np.array(est["axis"]) * est["range"], atol=1e-6)
    # artgen loads it back and re-renders it; the drawer moves out with q
    rebuilt = reconstruction_variant(tmp_path / "asset")
    from artgen.cameras import orbit_camera
    cam = orbit_camera(-30, 30, 1.6, 40, 64, 64)
    closed, opened = OracleSource(rebuilt, pyrender_renderer).observe([cam, cam], [0.0, 1.0])
    assert closed.fg.mean() > 0.1 and opened.part.sum() > closed.part.sum() * 0.5
    assert not np.array_equal(closed.part, opened.part)
    # SAPIEN's PhysX articulation moves the same link the same way
    sapien = pytest.importorskip("sapien")
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    builders = loader.parse(str(urdf))[0]
    for b in builders[0].link_builders:
        b.visual_records = []
    art = builders[0].build()
    art.set_qpos(np.zeros(1))
    zero = {l.name: l.entity_pose.to_transformation_matrix() for l in art.get_links()}
    art.set_qpos(np.array([est["range"]]))
    now = {l.name: l.entity_pose.to_transformation_matrix() for l in art.get_links()}
    np.testing.assert_allclose(now["part_0"][:3, 3] - zero["part_0"][:3, 3], moved[:3, 3],
                               atol=1e-5)
    np.testing.assert_allclose(now["body"], zero["body"], atol=1e-9)


@pytest.mark.slow
def test_multi_part_object_door_and_drawer_together(objects, pyrender_renderer, tmp_path):
    """Paper section 4.6: each part from its own source, the body without either."""
    import yourdfpy
    variants = shared_variants(objects["storage_furniture"])
    assert [v.joint for v in variants] == ["joint_0", "joint_1"]
    assert variants[1].object is variants[0].object
    row = evaluate_parts(variants, [OracleSource(v, pyrender_renderer) for v in variants],
                         tmp_path, EvalConfig(points=10000, **FEWER_VIEWS), pyrender_renderer)
    assert [p["joint"] for p in row["parts"]] == ["joint_0", "joint_1"]
    assert all(all(p["joint_success"].values()) for p in row["parts"])
    for name in ("body", "part", "visible"):
        assert row[f"chamfer_{name}"] < 0.01 and row[f"fscore_{name}"] > 0.95, row
    robot = yourdfpy.URDF.load(str(tmp_path / "asset" / "mobility.urdf"))
    assert robot.actuated_joint_names == ["joint_0", "joint_1"]
    types = [robot.joint_map[j].type for j in robot.actuated_joint_names]
    assert types == ["revolute", "prismatic"]


@pytest.mark.slow
def test_eval_cli_with_the_oracle_and_with_a_tiny_checkpoint(tmp_path, capsys):
    pytest.importorskip("torch")
    from artgen.cli.main import main
    spec = next(s for s in builtin_specs() if s.name == "trash_can").path
    transformers = pytest.importorskip("transformers")
    clip_dir = tmp_path / "clip"          # a tiny random CLIP vision model: the plumbing
    transformers.CLIPVisionModelWithProjection(transformers.CLIPVisionConfig(
        hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=4,
        image_size=32, patch_size=8, projection_dim=16)).save_pretrained(clip_dir)
    assert main(["eval", str(spec), "--points", "5000", "--clip", str(clip_dir),
                 "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "TrashCan" in out and "average" in out and "success:" in out
    results = json.loads((tmp_path / "o" / "results.json").read_text())
    assert results["source"] == "oracle" and results["rows"][0]["fscore_all"] > 0.95
    assert results["lpips"] == "not computed: no LPIPS weights given"
    assert results["clip"].startswith("CLIP image similarity")
    assert 0.5 < results["rows"][0]["appearance_clip"] <= 1.0 + 1e-6
    # an untrained checkpoint runs end to end and is scored as what it is (the plumbing:
    # 128 px views, 3 states)
    from helpers import lpips_files, tiny_checkpoint
    ckpt = tiny_checkpoint(tmp_path / "tiny.pt")
    _, backbone, linear = lpips_files(tmp_path)
    assert main(["eval", str(spec), "--points", "5000", "--checkpoint", str(ckpt),
                 "--size", "128", "--states", "3",
                 "--lpips-backbone", str(backbone), "--lpips-linear", str(linear),
                 "--out", str(tmp_path / "m")]) == 0
    results = json.loads((tmp_path / "m" / "results.json").read_text())
    rows = results["rows"]
    assert "nvs_psnr" in rows[0] and rows[0]["nvs_psnr"] < 30
    assert rows[0]["nvs_lpips"] > 0 and rows[0]["temporal_lpips_truth"] > 0
    assert results["lpips"].startswith("LPIPS v0.1 vgg")
    assert results["clip"] == "not computed: no CLIP model given"
    assert not all(rows[0]["parts"][0]["joint_success"].values())
