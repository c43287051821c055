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
    assert {f.joint for f in failures} == {"joint_1", "joint_2"}        # the two knobs
    assert all('small_parts = "aim"' in f.error for f in failures)
    # each refusal says what the worker spent on it (its CPU, in the failure record)
    assert all(f.stage == "plan" and 0 < f.cpu_seconds < 60 for f in failures)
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

