"""Procedural specs: every built-in one generates, loads and articulates sensibly."""
import filecmp

import numpy as np
import pytest
import trimesh

from artgen.assets import builtin_specs, generate, load_object, load_spec
from artgen.assets.specs import parse_spec
from artgen.errors import SpecError

SPECS = {s.name: s for s in builtin_specs()}
PAPER_CATEGORIES = {"StorageFurniture", "Microwave", "Refrigerator", "Safe", "TrashCan",
                    "Table", "Oven"}


def test_builtin_specs_cover_the_paper_categories():
    assert PAPER_CATEGORIES <= {s.category for s in SPECS.values()}


@pytest.mark.parametrize("name", sorted(SPECS))
def test_spec_generates_and_loads_as_declared(procedural_dir, name):
    spec = SPECS[name]
    obj = load_object(procedural_dir / f"{name}-0")
    assert obj.category == spec.category and not obj.warnings
    movable = obj.movable_joints()
    assert len(movable) == len(spec.parts)
    expected = {"door": "revolute", "drawer": "prismatic", "button": "prismatic"}
    for part, joint in zip(spec.parts, sorted(movable, key=lambda j: int(j.name[6:]))):
        want = expected.get(part.type, "continuous" if part.continuous else "revolute")
        assert joint.type == want
        assert obj.links[joint.child].label == part.label
        assert all(p.mesh.faces.size for p in obj.links[joint.child].parts)
    # the body stands on the floor (PartNet Y-up rotated to Z-up)
    assert abs(obj.bounds()[0, 2]) < 1e-9


@pytest.mark.parametrize("name", sorted(SPECS))
def test_parts_open_away_from_the_body(procedural_dir, name):
    obj = load_object(procedural_dir / f"{name}-0")
    moving = set().union(*(obj.moved_links(j.name) for j in obj.movable_joints()))
    static = np.concatenate([obj.link_vertices(n) for n in obj.links if n not in moving])
    lo, hi = static.min(axis=0), static.max(axis=0)
    centre = (lo + hi) / 2
    for joint in obj.movable_joints():
        spec_part = SPECS[name].parts[int(joint.name[6:])]
        if spec_part.type not in ("door", "drawer"):
            continue
        at = {q: trimesh.transform_points(obj.link_vertices(joint.child),
                                          obj.link_transforms(q={joint.name: q})[joint.child]
                                          ).mean(axis=0) for q in (0.0, 1.0)}
        outward = at[0.0] - centre
        assert np.dot(at[1.0] - at[0.0], outward) > 0, joint.name
        if spec_part.type == "door":   # a door at its upper limit is outside the body box
            assert np.any((at[1.0] < lo) | (at[1.0] > hi)), joint.name


def test_same_seed_same_bytes_other_seed_other_sizes(tmp_path):
    spec = SPECS["microwave"]
    a, b = generate(spec, 7, tmp_path / "a"), generate(spec, 7, tmp_path / "b")
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files and all(filecmp.cmp(a / f, b / f, shallow=False) for f in files)
    c = generate(spec, 8, tmp_path / "c")
    extent = lambda f: np.ptp(load_object(f).bounds(), axis=0)
    assert not np.allclose(extent(a), extent(c))
    for obj_folder in (a, c):
        w, d, h = extent(obj_folder)[[1, 0, 2]]
        assert spec.width[0] <= w <= spec.width[1] + 0.1   # handles may stand out
        assert spec.height[0] <= h <= spec.height[1] + 1e-9


def test_nested_part_moves_with_its_parent(procedural_dir):
    obj = load_object(procedural_dir / "safe-0")
    door, dial = obj.joints["joint_0"], obj.joints["joint_1"]
    assert dial.parent == door.child
    assert set(obj.moved_links("joint_0")) == {door.child, dial.child}


BASE = {"name": "x", "category": "Safe", "size": {"width": 1, "height": 1, "depth": 1},
        "body": {"shape": "cabinet"}, "parts": [{"name": "door", "type": "door", "label": "door"}]}


def _with(path, value):
    import copy
    data = copy.deepcopy(BASE)
    node = data
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node[k]
    node[keys[-1]] = value
    return data


@pytest.mark.parametrize("path,value,field,message", [
    ("size.width", [2, 1], "size.width", "min > max"),
    ("size.height", "tall", "size.height", "expected a number"),
    ("size.depth", -1, "size.depth", "must be > 0"),
    ("body.shape", "sofa", "body.shape", "not one of"),
    ("body.colour", "red", "body.colour", "unknown field"),
    ("parts.0.type", "flap", "parts[0].type", "not one of"),
    ("parts.0.region", {"u": [0.5, 1.5]}, "parts[0].region.u", "0 <= a < b <= 1"),
    ("parts.0.parent", "ghost", "parts[0].parent", "not a part defined before"),
    ("parts.0.material", "gold", "parts[0].material", "not one of"),
    ("parts.0.face", "top", "parts[0].face", "no top opening"),
])
def test_bad_spec_names_the_field(path, value, field, message):
    with pytest.raises(SpecError, match=message) as e:
        parse_spec(_with(path, value), "bad.toml")
    assert e.value.field == field and "bad.toml" in str(e.value)


def test_bad_toml_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("name = \n")
    with pytest.raises(SpecError, match="broken.toml.*not valid TOML"):
        load_spec(path)
