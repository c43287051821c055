"""Small parts as targets (knobs, buttons): plans that aim cameras at a part too small
to be seen in whole-object views, on the procedural oven's knobs at 64 px."""
import numpy as np
import pytest

from artgen.builder import Build, load_recipe
from artgen.shards.folder import BuildFolder
from artgen.contract import decode
from artgen.qa import check_sample
from artgen.render.plan import CameraConfig, PlanError

RECIPE = """
name = "knobs"
seed = 0
[objects]
source = "procedural"
specs = ["oven"]
[joints]
types = ["revolute"]
[variants]
per_joint = 1
[plan]
views = 8
[plan.camera]
width = 64
height = 64
small_parts = "{mode}"
[split]
test_share = 0.0
"""


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    out = {}
    for mode in ("refuse", "aim"):
        folder = tmp_path_factory.mktemp(mode)
        (folder / "r.toml").write_text(RECIPE.format(mode=mode))
        Build(load_recipe(folder / "r.toml"), folder / "build").run(progress=False)
        out[mode] = BuildFolder(folder / "build")
    return out


def test_knobs_are_refused_with_a_hint_unless_plans_aim_at_them(builds):
    failures = builds["refuse"].failures()
    assert {f["joint"] for f in failures} == {"joint_1", "joint_2"}        # the two knobs
    assert all('small_parts = "aim"' in f["error"] for f in failures)
    assert builds["aim"].failures() == []
    assert {e.joint for e in builds["aim"].index()} == {"joint_0", "joint_1", "joint_2"}


def test_aimed_views_see_the_knob_large_and_pass_qa(builds):
    folder = builds["aim"]
    for entry in folder.index():
        meta, members = folder.sample(entry.key)
        cam = meta["plan"]["camera"]
        part = [int(np.count_nonzero(decode(members, i, "part")))
                for i in range(len(meta["views"]))]
        aimed = [v["aimed"] for v in meta["views"]]
        if entry.joint == "joint_0":                  # the door needs no aiming
            assert not any(aimed)
        else:
            seen = [p >= cam["min_part_pixels"] for p in part]
            assert sum(seen) >= cam["part_visible_share"] * len(part)
            assert all(s for s, a in zip(seen, aimed) if a)
            plain = max(p for p, a in zip(part, aimed) if not a)
            assert min(p for p, a in zip(part, aimed) if a) > 20 * max(plain, 1)
            qs = {v["q"] for v, a in zip(meta["views"], aimed) if a}
            assert len(qs) >= 2                           # spread over the states
            for i, a in enumerate(aimed):                 # the part spans ~part_fill
                if a:
                    rows = np.flatnonzero(decode(members, i, "part").any(1))
                    assert rows[-1] - rows[0] + 1 >= 0.2 * cam["height"]
        results = check_sample(entry.key, members)
        assert all(r.passed for r in results), [r for r in results if not r.passed]


def test_aiming_leaves_plans_that_need_none_as_they_were(builds):
    door = [e.key for e in builds["refuse"].index()]
    assert door == ["oven-0_joint_0_000"]
    a, b = (builds[m].sample(door[0])[0]["views"] for m in ("refuse", "aim"))
    assert [v["c2w"] for v in a] == [v["c2w"] for v in b]


@pytest.mark.parametrize("bad, message", [({"small_parts": "zoom"}, "small_parts"),
                                          ({"part_fill": 0.0}, "part_fill")])
def test_bad_small_part_settings_are_refused(bad, message):
    with pytest.raises(PlanError, match=message):
        CameraConfig(**bad).validate()


def test_the_projected_bound_never_undercounts_and_changes_no_plan(partnet_root,
                                                                  procedural_dir,
                                                                  pyrender_renderer,
                                                                  monkeypatch):
    """part_pixels_bound lets a plan refuse a camera without measuring it: it is never
    below the part pixels the label pass measures (random cameras about a real object
    with a 0.8 cm button, and a procedural oven's knob), and plans drawn with it are the
    plans drawn without it (the same cameras, the same refusals)."""
    import artgen.render.plan as plan
    from artgen.assets import load_object
    from artgen.augment import AugmentConfig, make_variant
    from artgen.render import plan_views
    cases = [(load_object(partnet_root / "7128"), "joint_1"),
             (load_object(procedural_dir / "oven-0"), "joint_1")]
    rng = np.random.default_rng(0)
    checked = 0
    for obj, joint in cases:
        variant = make_variant(obj, joint, 0, 0, AugmentConfig(augment=False))
        scene = pyrender_renderer.scene(variant)
        config = CameraConfig(96, 96, small_parts="refuse")
        slots = plan._Slots(variant, plan.PlanConfig(views=4, camera=config), None)
        cams = [plan.sample_camera(rng, config, slots.shared) for _ in range(40)]
        qs = list(rng.uniform(0, 1, len(cams)))
        _, part = pyrender_renderer.measure(scene, cams, qs)
        for cam, q, share in zip(cams, qs, part):
            bound = plan.part_pixels_bound(cam, slots.part_at(float(q)))
            assert bound >= share * 96 * 96 - 1e-9, (obj.name, bound, share * 96 * 96)
            checked += share > 0
    assert checked >= 10                        # the part was in view in many of them

    def plans(config):
        out = []
        for obj, joint in cases:
            variant = make_variant(obj, joint, 0, 0, AugmentConfig(augment=False))
            try:
                got = plan_views(variant, plan.PlanConfig(views=8, camera=config),
                                 pyrender_renderer)
                out.append([v.camera.c2w.tobytes() for v in got.views])
            except PlanError as exc:
                out.append(str(exc))
        return out
    for mode in ("refuse", "aim"):
        config = CameraConfig(64, 64, small_parts=mode)
        with_bound = plans(config)
        monkeypatch.setattr(plan, "part_pixels_bound", lambda camera, points: np.inf)
        assert plans(config) == with_bound, mode
        monkeypatch.undo()
