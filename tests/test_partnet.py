"""The two real PartNet-Mobility objects: textures, joint tables, kinematics, quirks."""
import hashlib
import math
import re

import numpy as np
import pytest
import trimesh
import yourdfpy

from artgen.assets import load_object
from artgen.assets.meshes import has_texture, load_mesh_file, material_key

IDS = ["40147", "7128"]


@pytest.fixture(scope="module", params=IDS)
def real(request, partnet_root):
    return partnet_root / request.param, load_object(partnet_root / request.param)


def test_textures_outside_textured_objs_are_loaded(real):
    folder, obj = real
    referenced = set()
    for mtl in (folder / "textured_objs").glob("*.mtl"):
        referenced |= set(re.findall(r"map_Kd\s+(\S+)", mtl.read_text()))
    assert referenced and all(r.startswith("../images/") for r in referenced)
    images = {material_key(p.mesh) for link in obj.links.values() for p in link.parts
              if has_texture(p.mesh)}
    # texture_2.png and texture_5.png of 40147 are the same bytes: count distinct images
    distinct = {hashlib.md5((folder / "textured_objs" / r).read_bytes()).hexdigest()
                for r in referenced}
    assert len(images) == len(distinct)
    assert not obj.warnings


def test_joint_table_matches_urdf(real):
    folder, obj = real
    urdf = yourdfpy.URDF.load(str(folder / "mobility.urdf"), load_meshes=False)
    assert set(obj.joints) == set(urdf.joint_map)
    for name, ref in urdf.joint_map.items():
        j = obj.joints[name]
        assert (j.type, j.parent, j.child) == (ref.type, ref.parent, ref.child)
        if ref.type in ("revolute", "prismatic"):
            assert (j.lower, j.upper) == (ref.limit.lower + 0.0, ref.limit.upper)
            assert math.copysign(1.0, j.lower) == 1.0 or j.lower < 0   # no -0.0
        if ref.type != "fixed":
            child_pose = urdf.get_transform(ref.child, urdf.base_link)
            np.testing.assert_allclose(j.axis, child_pose[:3, :3] @ ref.axis, atol=1e-9)
            np.testing.assert_allclose(j.origin, child_pose[:3, 3], atol=1e-9)


def test_moved_links_are_child_and_descendants(partnet_root):
    obj = load_object(partnet_root / "40147")
    assert obj.moved_links("joint_0") == ["link_0"]
    assert set(obj.moved_links("joint_2")) == {"link_0", "link_1", "link_2"}


def test_fk_at_q1_moves_door_and_drawer_as_urdf_says(partnet_root):
    """yourdfpy's own forward kinematics at the upper limits is the reference."""
    folder = partnet_root / "40147"
    obj = load_object(folder)
    urdf = yourdfpy.URDF.load(str(folder / "mobility.urdf"), load_meshes=False)
    zero = {n: urdf.get_transform(n, urdf.base_link) for n in ("link_0", "link_1")}
    urdf.update_cfg({"joint_0": math.pi / 2, "joint_1": 0.6})
    moved = obj.link_transforms(q={"joint_0": 1.0, "joint_1": 1.0})
    for link in ("link_0", "link_1"):
        expected = urdf.get_transform(link, urdf.base_link) @ np.linalg.inv(zero[link])
        np.testing.assert_allclose(moved[link], expected, atol=1e-9)
    # the drawer slides 0.6 along -X (the front) and the door turns a quarter turn
    np.testing.assert_allclose(moved["link_1"][:3, 3], [-0.6, 0, 0], atol=1e-9)
    assert np.isclose(np.degrees(np.arccos((np.trace(moved["link_0"][:3, :3]) - 1) / 2)), 90)


def test_fk_matches_sapien_physx(real):
    sapien = pytest.importorskip("sapien")
    folder, obj = real
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    builders = loader.parse(str(folder / "mobility.urdf"))[0]
    for b in builders[0].link_builders:
        b.visual_records = []
        b.collision_records = []
    art = builders[0].build()
    active = [j.name for j in art.get_active_joints()]

    def poses():
        return {l.name: l.entity_pose.to_transformation_matrix() for l in art.get_links()}

    art.set_qpos(np.zeros(len(active)))
    zero = poses()
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = {n: float(rng.uniform(0, 1)) for n in active}
        values = obj.values(q=q)
        art.set_qpos(np.array([values[n] for n in active]))
        theirs = poses()
        ours = obj.link_transforms(values=values)
        for name, link in obj.links.items():
            if not link.parts:
                continue
            p0 = obj.link_vertices(name)[:200]
            expected = trimesh.transform_points(p0, theirs[name] @ np.linalg.inv(zero[name]))
            np.testing.assert_allclose(trimesh.transform_points(p0, ours[name]), expected,
                                       atol=1e-5)


def test_doubled_faces_reduced_to_the_textured_twin(partnet_root):
    folder = partnet_root / "40147"
    path = folder / "textured_objs" / "original-11.obj"
    raw = trimesh.load(str(path), force="mesh", process=False)
    loaded = load_mesh_file(path, folder)
    faces = sum(len(p.faces) for p in loaded.pieces)
    assert faces * 2 == len(raw.faces) and loaded.doubled_faces_removed == faces
    assert all(has_texture(p) for p in loaded.pieces)
    tris = np.concatenate([np.sort(np.round(p.vertices[p.faces], 6).reshape(-1, 9), axis=1)
                           for p in loaded.pieces])
    assert len(np.unique(tris, axis=0)) == len(tris)


def test_quirks_continuous_helper_links_repeated_names(partnet_root):
    obj = load_object(partnet_root / "7128")
    for name in ("joint_2", "joint_3", "joint_4"):
        j = obj.joints[name]
        assert j.type == "continuous" and not j.limited
        assert (j.lower, j.upper) == (0.0, 2 * np.pi)
    assert obj.joints["joint_0"].lower == 0.0
    assert math.copysign(1.0, obj.joints["joint_0"].lower) == 1.0   # "-0.0" in the URDF
    assert obj.links["base"].parts == []
    names = [p.name for p in obj.links["link_0"].parts]
    assert names.count("glass-10") > 1
    assert obj.category == "Microwave" and obj.links["link_0"].label == "door"
    assert obj.joints["joint_0"].label == "hinge"


@pytest.mark.parametrize("joint", ["joint_0", "joint_1"])
def test_normalization_puts_the_sweep_in_the_half_unit_sphere(partnet_root, joint):
    obj = load_object(partnet_root / "40147")
    centre, scale = obj.normalization(joint)
    radii, boxes = [], []
    for q in np.linspace(0, 1, 91):
        mesh, _, _ = obj.posed_mesh(q={joint: q})
        p = (mesh.vertices - centre) * scale
        radii.append(np.linalg.norm(p, axis=1).max())
        boxes.append([p.min(axis=0), p.max(axis=0)])
    assert max(radii) <= 0.5 + 1e-9 and max(radii) > 0.5 - 1e-3
    boxes = np.array(boxes)
    np.testing.assert_allclose(boxes[:, 0].min(axis=0) + boxes[:, 1].max(axis=0), 0, atol=2e-3)


@pytest.mark.parametrize("pid", ["102387", "7128", "40147"])
def test_a_sweep_is_every_vertex_posed_at_every_step(partnet_root, pid):
    """A sweep moves the part's hull rigidly (the joint's one motion per step) instead
    of posing every link: the same extent as every vertex of every link posed through
    the tree at every step, the other joints held away from rest (a door's knob
    nested under it, a microwave's continuous helpers)."""
    obj = load_object(partnet_root / pid)
    for joint in [j.name for j in obj.movable_joints()][:3]:
        held = {j.name: 0.37 for j in obj.movable_joints() if j.name != joint}
        moved = set(obj.moved_links(joint))
        for moved_only in (False, True):
            hull = obj.sweep_points(joint, steps=7, held=held, moved_only=moved_only)
            every = []
            for q in np.linspace(0, 1, 7):
                posed = obj.link_transforms(q={**held, joint: q})
                every += [trimesh.transform_points(obj.link_vertices(n), posed[n])
                          for n in obj.links if n in moved or not moved_only]
            every = np.concatenate(every)
            np.testing.assert_allclose(hull.min(0), every.min(0), atol=1e-9)
            np.testing.assert_allclose(hull.max(0), every.max(0), atol=1e-9)
            far = np.array([3.0, -2.0, 1.0])
            assert abs(np.linalg.norm(hull - far, axis=1).max()
                       - np.linalg.norm(every - far, axis=1).max()) < 1e-9


def test_bounds_over_a_state_range_grow_with_the_range(partnet_root):
    obj = load_object(partnet_root / "40147")
    rest = obj.bounds()
    half = obj.bounds("joint_1", q_range=(0.0, 0.5))
    full = obj.bounds("joint_1")
    np.testing.assert_allclose(obj.bounds("joint_1", q_range=(0.0, 0.0)), rest, atol=1e-12)
    # the drawer slides 0.6 along -X: half the range reaches 0.3 further (if it sticks out)
    assert full[0, 0] < half[0, 0] <= rest[0, 0]
    np.testing.assert_allclose(half[0, 0] - full[0, 0], 0.3, atol=1e-9)


def test_posed_mesh_face_link_ids_follow_the_links(partnet_root):
    obj = load_object(partnet_root / "40147")
    mesh, face_link, names = obj.posed_mesh(q={"joint_0": 1.0})
    door = names.index("link_0")
    expected = trimesh.transform_points(obj.link_vertices("link_0"),
                                        obj.link_transforms(q={"joint_0": 1.0})["link_0"])
    door_vertices = np.unique(mesh.faces[face_link == door])
    np.testing.assert_allclose(np.sort(mesh.vertices[door_vertices], axis=0),
                               np.sort(expected, axis=0), atol=1e-12)
    assert len(face_link) == len(mesh.faces)
    assert set(np.unique(face_link)) == {names.index(n) for n, l in obj.links.items() if l.parts}


def test_reading_the_files_alone_gives_the_plan_what_a_full_load_gives(partnet_root,
                                                                       tmp_path):
    """Category, joints (type, limits, axis) and link labels from the URDF, meta.json
    and semantics.txt, without a mesh, for every shared object; a folder without any
    mesh still reads (the full load refuses it later, in a worker)."""
    import shutil

    from artgen.assets.partnet import read_articulation
    from artgen.builder.jobs import target_joints
    from artgen.builder.recipe import Recipe
    folders = sorted(p for p in partnet_root.iterdir() if (p / "mobility.urdf").is_file())
    assert len(folders) >= 12
    recipe = Recipe()
    for folder in folders:
        full, light = load_object(folder), read_articulation(folder)
        assert light.category == full.category and light.category, folder.name
        assert target_joints(light, recipe) == target_joints(full, recipe), folder.name
        for name, j in full.joints.items():
            k = light.joints[name]
            assert (k.type, k.lower, k.upper, k.limited) == (j.type, j.lower, j.upper,
                                                              j.limited)
            np.testing.assert_allclose(k.axis, j.axis)
        assert {n: link.label for n, link in light.links.items()} == \
            {n: link.label for n, link in full.links.items()}
        assert not any(link.parts for link in light.links.values())
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("mobility.urdf", "meta.json"):
        shutil.copy(folders[0] / name, bare / name)
    assert read_articulation(bare).joints.keys() == load_object(folders[0]).joints.keys()
    with pytest.raises(Exception, match="no visual geometry"):
        load_object(bare)
    # a build plans it from those files alone: its jobs are made, no object error
    from artgen.builder.jobs import plan_build
    recipe.objects.source, recipe.objects.data_root = "partnet", str(tmp_path)
    plan = plan_build(recipe, tmp_path / "build")
    assert [e.error for e in plan.objects] == [""]
    assert {j.joint for j in plan.jobs} == set(target_joints(load_object(folders[0]),
                                                             recipe))
