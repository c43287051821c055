"""Parts the rest state hides: the non-target joint policy (rest, random, reveal), on a
procedural cabinet whose door covers a drawer and on the real microwave's tray."""
import json

import numpy as np

from artgen.builder import Build, load_recipe
from artgen.shards.folder import BuildFolder
from artgen.contract import decode
from artgen.qa import check_sample

WARDROBE = """
name = "wardrobe"
category = "StorageFurniture"
description = "a cabinet whose closed door covers a drawer inside it"
[size]
width = [0.6, 0.7]
height = [0.8, 0.9]
depth = [0.45, 0.5]
[body]
shape = "cabinet"
label = "furniture_body"
wall = [0.02, 0.02]
material = "wood"
[[parts]]
name = "door"
type = "door"
label = "rotation_door"
region = { u = [0.0, 1.0], v = [0.0, 1.0] }
hinge = "left"
open_deg = [100, 110]
thickness = [0.02, 0.02]
material = "wood"
handle = "metal"
[[parts]]
name = "drawer"
type = "drawer"
label = "drawer"
region = { u = [0.05, 0.95], v = [0.05, 0.3] }
inset = [0.05, 0.05]
thickness = [0.015, 0.02]
travel = [0.05, 0.06]
material = "plastic"
handle = "metal"
"""

RECIPE = """
name = "reveal"
seed = 0
[objects]
{objects}
[joints]
types = {types}
others = "{others}"
[variants]
per_joint = {per_joint}
[plan]
views = 8
[plan.camera]
width = 96
height = 96
min_part_pixels = {min_part}
max_attempts = {attempts}
[render]
links = true
[split]
test_share = 0.0
"""


def build(tmp_path, others, objects=None, types='["revolute", "prismatic"]', per_joint=2,
          min_part=40, attempts=50):
    spec = tmp_path / "wardrobe.toml"
    spec.write_text(WARDROBE)
    objects = objects or f'source = "procedural"\nspecs = ["{spec}"]'
    path = tmp_path / f"{others}.toml"
    path.write_text(RECIPE.format(objects=objects, types=types, others=others,
                                  per_joint=per_joint, min_part=min_part, attempts=attempts))
    out = tmp_path / others
    summary = Build(load_recipe(path), out).run(progress=False)
    return out, summary


def samples(out):
    folder = BuildFolder(out)
    return {e.key: folder.sample(e.key) for e in folder.index()}


def test_a_drawer_behind_a_closed_door_is_revealed_and_recorded(tmp_path):
    rest, summary = build(tmp_path, "rest")
    failures = BuildFolder(rest).failures()
    assert {f.joint for f in failures} == {"joint_1"} and summary.failures == 2
    assert all("moving part is visible in" in f.error for f in failures)
    revealed, summary = build(tmp_path, "reveal")
    assert summary.failures == 0 and summary.samples == 4
    for key, (meta, members) in samples(revealed).items():
        held = {h["joint"]: h["q"] for h in meta["variant"]["held"]}
        assert meta["variant"]["others"] == "reveal"
        if meta["target_joint"]["name"] == "joint_1":        # the drawer: door opened a bit
            assert 0 < held["joint_0"] <= 1.0
            drawer = [meta["links"].index(n) + 1 for n in meta["target_joint"]["moves"]]
            for i in range(len(meta["views"])):               # the part mask: drawer only
                part = decode(members, i, "part") > 0
                assert np.isin(decode(members, i, "links")[part], drawer).all()
        else:
            assert held == {"joint_1": 0.0}                   # nothing hides the door
        results = check_sample(key, members)
        assert all(r.passed for r in results), [r for r in results if not r.passed]


def test_random_states_of_the_other_joints_are_drawn_from_the_seed(tmp_path):
    out, summary = build(tmp_path, "random")
    assert summary.samples + summary.failures == 4
    held = {k: {h["joint"]: h["q"] for h in m["variant"]["held"]}
            for k, (m, _) in samples(out).items()}
    states = [q for h in held.values() for q in h.values()]
    assert len(set(states)) == len(states) and all(0 <= q <= 1 for q in states)
    (tmp_path / "again").mkdir()
    again, _ = build(tmp_path / "again", "random")
    assert {k: {h["joint"]: h["q"] for h in m["variant"]["held"]}
            for k, (m, _) in samples(again).items()} == held


def test_the_real_microwaves_tray_is_revealed_by_opening_its_door(partnet_root, tmp_path):
    objects = f'source = "partnet"\ndata_root = "{partnet_root}"\nids = ["7128"]'
    out, _ = build(tmp_path, "reveal", objects, types='["continuous"]', per_joint=1,
                   min_part=12, attempts=10)
    metas = {m["target_joint"]["name"]: m for m, _ in samples(out).values()}
    tray = metas["joint_4"]            # the turntable inside: hidden while the door is shut
    held = {h["joint"]: h["q"] for h in tray["variant"]["held"]}
    assert held["joint_0"] > 0 and all(q == 0 for j, q in held.items() if j != "joint_0")
    assert json.dumps(tray)                                     # records stay JSON
