"""Cycles (bpy worker): the contract's labels, agreement with pyrender, lighting, and
the worker's lifecycle (reuse, recycling, recovery from a dead worker)."""
import importlib.util

import numpy as np
import OpenEXR
import pytest
from helpers import front_face_depth, oblique_camera

from artgen.assets import load_object
from artgen.augment import make_variant
from artgen.metrics import iou
from artgen.render import RenderError, get_renderer, plan_views
from artgen.render.plan import CameraConfig, Plan, PlanConfig, View
from artgen.render.raycast import depth_disagreement
from artgen.render.scene import LightingConfig

if importlib.util.find_spec("bpy") is None:   # never import bpy here: it lives in the worker
    pytest.skip("bpy is not installed (pip install artgen[blender])", allow_module_level=True)
SMALL = CameraConfig(width=128, height=128)
FAST = dict(samples=4, denoise=False)


@pytest.fixture(scope="module")
def cycles():
    renderer = get_renderer("cycles", **FAST)
    yield renderer
    renderer.close()


def test_planar_depth_of_a_face_equals_the_analytic_value(box_variant, cycles):
    cam = oblique_camera()
    views = cycles.render(box_variant, Plan([View(cam, 0.0, 0)], PlanConfig()))
    on_face, analytic = front_face_depth(box_variant, cam)
    assert on_face.sum() > 2000
    rel = np.abs(views.depth[0][on_face] - analytic[on_face]) / analytic[on_face]
    assert rel.max() < 1e-3
    assert np.all(views.ids[0][on_face] == 1)       # the body is link 0


@pytest.mark.slow
def test_cycles_and_pyrender_agree_on_labels(partnet_root, cycles):
    obj = load_object(partnet_root / "7128")
    variant = make_variant(obj, "joint_0", 0, seed=9)
    plan = plan_views(variant, PlanConfig(views=4, camera=SMALL))
    a = get_renderer("pyrender").render(variant, plan)
    b = cycles.render(variant, plan)
    np.testing.assert_array_equal(b.fg > 0, b.depth > 0)
    assert set(np.unique(b.part)) <= {0, 255} and not np.any((b.part > 0) & (b.fg == 0))
    for i in range(len(plan)):
        assert iou(a.fg[i] > 0, b.fg[i] > 0) >= 0.98
        assert iou(a.part[i] > 0, b.part[i] > 0) >= 0.98
        both = (a.fg[i] > 0) & (b.fg[i] > 0)
        assert np.median(np.abs(a.depth[i][both] - b.depth[i][both])) < 1e-3
    # RGB differs by shading only: same silhouette, broadly the same brightness
    fg = a.fg > 0
    assert abs(float(a.rgb[fg].mean()) - float(b.rgb[fg].mean())) < 60
    assert b.meta["renderer"]["name"] == "cycles" and "bpy" in b.meta["renderer"]["version"]


def test_every_depth_pixel_agrees_with_an_independent_ray_cast(partnet_root, cycles):
    """Cycles too: no pixel both it and a ray cast of the posed object see is off by
    more than 0.01 (the cabinet whose lid pyrender's rasterized depth left by 0.5)."""
    variant = make_variant(load_object(partnet_root / "40147"), "joint_0", 0, seed=0)
    plan = plan_views(variant, PlanConfig(views=8, camera=CameraConfig(96, 96)))
    got = depth_disagreement(cycles.render(variant, plan), variant)
    assert got["bad_pixels"] == got["ties"] + got["cracks"] <= 1, got
    assert got["worst"] < 0.05 and got["fg_only"] <= 2, got


def test_worker_is_reused_recycled_and_replaced_when_it_dies(box_variant):
    plan = plan_views(box_variant, PlanConfig(views=2, camera=CameraConfig(width=48, height=48)))
    others = [make_variant(box_variant.object, "hinge", k, seed=3) for k in (1, 2)]
    with get_renderer("cycles", max_variants=2, **FAST) as r:
        first = r.render(box_variant, plan)
        r.render(box_variant, plan)                   # same variant: scene kept loaded
        r.render(others[0], plan)
        assert r.workers_started == 1
        r.render(others[1], plan)                     # a third variant: a fresh worker
        assert r.workers_started == 2
        r.worker.proc.kill()
        r.worker.proc.wait()
        again = r.render(box_variant, plan)           # a dead worker is replaced
        assert r.workers_started == 3
        np.testing.assert_array_equal(first.ids, again.ids)
        assert r.stats()["rss_mb"] > 0


def test_environment_map_lights_the_scene(box_variant, tmp_path):
    hdri = tmp_path / "hdri"
    hdri.mkdir()
    blue = np.zeros((16, 32), np.float32)
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"R": blue + 0.05, "G": blue + 0.1, "B": blue + 2.0}).write(
        str(hdri / "sky.exr"))
    lighting = LightingConfig(lights=(0, 0), hdri_dir=str(hdri),
                              environment_strength=(1.0, 1.0))
    plan = plan_views(box_variant, PlanConfig(views=1, camera=CameraConfig(width=48, height=48)))
    with get_renderer("cycles", lighting=lighting, **FAST) as r:
        views = r.render(box_variant, plan)
    assert views.meta["lighting"]["hdri"].endswith("sky.exr")
    lit = views.rgb[views.fg > 0].astype(float).mean(0)
    assert lit[2] > lit[0] + 40                        # the object is lit blue


def test_bad_settings_are_refused():
    with pytest.raises(RenderError, match="device 'tpu'"):
        get_renderer("cycles", device="tpu")
    with pytest.raises(RenderError, match="unexpected keyword"):
        get_renderer("cycles", smaples=3)
