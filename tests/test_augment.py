"""Variant invariants: rigid parts, hinges stay attached, prismatic travel scales,
the body never moves, and the same seed gives the same variant."""
import numpy as np
import pytest
import trimesh

from artgen.assets import TextureBank, load_object
from artgen.augment import AugmentConfig, make_variant
from artgen.errors import UsageError


@pytest.fixture(scope="module")
def tilted(procedural_dir):
    """The procedural cabinet turned by an arbitrary rotation: no axis is axis-aligned."""
    obj = load_object(procedural_dir / "storage_furniture-0")
    rotation = trimesh.transformations.random_rotation_matrix(np.random.default_rng(3).random(3))
    return obj.transformed(rotation[:3, :3])


def posed(obj, link, q):
    return trimesh.transform_points(obj.link_vertices(link), obj.link_transforms(q=q)[link])


def line_distance(points, pivot, axis):
    d = points - pivot
    return np.linalg.norm(d - np.outer(d @ axis, axis), axis=1)


def test_revolute_part_is_rigid_and_stays_on_its_hinge(tilted):
    v = make_variant(tilted, "joint_0", 0, seed=11)
    assert not np.allclose(v.scale, v.scale[0])           # really non-uniform
    obj, j = v.object, v.object.joints["joint_0"]
    assert abs(np.linalg.norm(j.axis) - 1) < 1e-12
    rest = posed(obj, j.child, {})
    on_hinge = line_distance(rest, j.origin, j.axis) < 1e-9
    assert on_hinge.sum() >= 2                            # the door's hinge edge
    for q in (0.3, 1.0):
        moved = posed(obj, j.child, {"joint_0": q})
        np.testing.assert_allclose(moved[on_hinge], rest[on_hinge], atol=1e-9)
        k = np.random.default_rng(0).integers(len(rest), size=(200, 2))
        np.testing.assert_allclose(np.linalg.norm(moved[k[:, 0]] - moved[k[:, 1]], axis=1),
                                   np.linalg.norm(rest[k[:, 0]] - rest[k[:, 1]], axis=1),
                                   atol=1e-9)


def test_hinge_edge_of_the_original_maps_onto_the_scaled_axis(tilted):
    """The scaled object at zero configuration is the scaled original (then normalized),
    and the original's hinge edge lies on the variant's axis line."""
    v = make_variant(tilted, "joint_0", 1, seed=11)
    j0, j = tilted.joints["joint_0"], v.object.joints["joint_0"]
    original = tilted.link_vertices(j0.child)
    mapped = (original * v.scale - v.centre) * v.norm_scale
    np.testing.assert_allclose(v.object.link_vertices(j.child), mapped, atol=1e-9)
    edge = line_distance(original, j0.origin, j0.axis) < 1e-9
    assert edge.sum() >= 2
    assert line_distance(mapped[edge], j.origin, j.axis).max() < 1e-9


def test_prismatic_travel_scales_with_the_stretch_along_the_axis(tilted):
    v = make_variant(tilted, "joint_1", 0, seed=5)
    j0, j = tilted.joints["joint_1"], v.object.joints["joint_1"]
    stretch = np.linalg.norm(v.scale * j0.axis)
    assert np.isclose(j.upper - j.lower, (j0.upper - j0.lower) * stretch * v.norm_scale)
    shift = posed(v.object, j.child, {"joint_1": 1.0}) - posed(v.object, j.child, {"joint_1": 0.0})
    np.testing.assert_allclose(shift, np.broadcast_to(j.axis * (j.upper - j.lower), shift.shape),
                               atol=1e-9)


@pytest.mark.parametrize("joint", ["joint_0", "joint_1"])
def test_static_body_never_moves(tilted, joint):
    v = make_variant(tilted, joint, 2, seed=1)
    moved = set(v.object.moved_links(joint))
    for link in v.object.links:
        if link in moved:
            continue
        rest = posed(v.object, link, {})
        for q in (0.0, 0.5, 1.0):
            np.testing.assert_array_equal(posed(v.object, link, {joint: q}), rest)


def test_normalized_sweep_fits_the_half_unit_sphere(tilted):
    v = make_variant(tilted, "joint_0", 0, seed=2)
    radius = max(np.linalg.norm(v.object.posed_mesh(q={"joint_0": q})[0].vertices, axis=1).max()
                 for q in np.linspace(0, 1, 46))
    assert 0.5 - 2e-3 < radius <= 0.5 + 1e-9


def test_same_seed_same_variant(tilted):
    bank = TextureBank.procedural(8, seed=0)
    a, b = (make_variant(tilted, "joint_0", 4, 99, bank=bank) for _ in range(2))
    assert a.record() == b.record()
    np.testing.assert_array_equal(a.object.posed_mesh()[0].vertices,
                                  b.object.posed_mesh()[0].vertices)
    c = make_variant(tilted, "joint_0", 5, 99, bank=bank)
    assert not np.allclose(a.scale, c.scale)


def test_texture_swaps_give_uvs_to_parts_without_them(tilted):
    bank = TextureBank.procedural(4, seed=0)
    config = AugmentConfig(texture_swap_prob=1.0, texture_size=32)
    v = make_variant(tilted, "joint_0", 0, 3, config, bank)
    assert v.textures and all(t is not None for t in v.textures.values())
    untextured_before = [p for link in tilted.links.values() for p in link.parts
                         if p.mesh.visual.uv is None]
    assert untextured_before                               # the handles
    for link in v.object.links.values():
        for p in link.parts:
            uv = p.mesh.visual.uv
            assert uv is not None and len(uv) == len(p.mesh.vertices)
            assert p.mesh.visual.material.image.size == (32, 32)
    none = make_variant(tilted, "joint_0", 0, 3, AugmentConfig(texture_swap_prob=0.0), bank)
    assert all(t is None for t in none.textures.values())


def test_bad_target_joint(tilted):
    with pytest.raises(UsageError, match="not a movable joint"):
        make_variant(tilted, "joint_2", 0, 0)
