"""Reconstruction, part one: metrics on cases with known answers, joint fitting on exact
and noisy 3D pairs, the joint type of every limited joint from the oracle view source
(the accuracy bar on a few joints: tests/test_recon_oracle.py; meshes, the asset and
`artgen eval`: tests/test_recon_eval.py)."""
import copy
import math
from dataclasses import replace

import numpy as np
import pytest
import trimesh

from artgen.assets import load_object
from artgen.errors import UsageError
from artgen.recon.evaluate import (
    variants_of,
)
from artgen.recon.joints import JointEstimate, estimate_joint
from artgen.recon.matching import Pairs, correspondences, normals, texture
from artgen.recon.rigid import (fit_prismatic, fit_revolute, kabsch, ransac_rigid,
                                revolute_jacobian, revolute_residual, rigid_fit)
from artgen.recon.metrics import (
    axis_angle_error,
    chamfer_fscore,
    joint_errors,
    line_distance,
    successes,
)
from artgen.metrics import psnr
from artgen.recon.sources import Observation, OracleSource
from helpers import ORACLE_CASES as CASES
from helpers import recon_objects, variant


@pytest.fixture(scope="module")
def objects(partnet_root, tmp_path_factory):
    return recon_objects(partnet_root, tmp_path_factory.mktemp("recon"))


# -- metrics ---------------------------------------------------------------------------
def test_chamfer_and_fscore_of_identical_and_shifted_point_sets():
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(0, 1, (20000, 2)), np.zeros(20000)]
    assert chamfer_fscore(plane, plane) == (0.0, 1.0)
    shifted = plane + [0, 0, 0.02]
    cd, f = chamfer_fscore(shifted, plane)
    assert cd == pytest.approx(0.02, abs=1e-3) and f == 1.0
    assert chamfer_fscore(shifted, plane, tau=0.01)[1] == 0.0
    assert chamfer_fscore(np.zeros((0, 3)), plane) == (math.inf, 0.0)


def test_axis_errors_for_tilted_parallel_and_skew_axes():
    tilted = [0, math.sin(0.1), math.cos(0.1)]
    assert axis_angle_error([0, 0, 1], tilted) == pytest.approx(0.1)
    assert axis_angle_error([0, 0, 1], [0, 0, -1]) == pytest.approx(0.0, abs=1e-7)
    # parallel lines 0.3 apart; skew lines: x axis at z=0, y direction at z=0.25
    assert line_distance([0, 0, 0], [0, 0, 1], [0.3, 0, 5], [0, 0, -1]) == pytest.approx(0.3)
    assert line_distance([0, 0, 0], [1, 0, 0], [2, 7, 0.25], [0, 1, 0]) == pytest.approx(0.25)
    # nearly parallel axes 0.16 apart at the object, tilted 0.2 degrees: they meet 46
    # units away, which is no help to a door hinged 0.16 off
    tilt = math.radians(0.2)
    off = ([0.16, 0, 0], [math.sin(tilt), 0, math.cos(tilt)], [0, 0, 0], [0, 0, 1])
    assert line_distance(*off) == pytest.approx(0.0, abs=1e-9)
    assert line_distance(*off, within=0.5) == pytest.approx(0.16, abs=0.002)
    assert line_distance([0, 0, 0], [1, 0, 0], [0.1, 7, 0.25], [0, 1, 0],
                         within=0.5) == pytest.approx(0.25)      # they cross inside
    assert joint_errors(JointEstimate("revolute", off[1], off[0], 1),
                        JointEstimate("revolute", off[3], off[2], 1),
                        np.zeros((1, 3)) + [0.3, 0, 0])["axis_origin"] > 0.15


def test_joint_errors_motion_range_and_direction():
    points = np.random.default_rng(0).uniform(-0.2, 0.2, (500, 3)) + [0.3, 0, 0]
    truth = JointEstimate("revolute", np.array([0, 0, 1.0]), np.zeros(3), 1.0)
    same = joint_errors(truth, truth, points)
    assert all(v == pytest.approx(0, abs=1e-9) for v in same.values())
    wrong_way = joint_errors(replace(truth, axis=-truth.axis), truth, points)
    assert wrong_way["axis_angle"] == pytest.approx(0, abs=1e-7)    # the line is right
    assert wrong_way["motion_direction"] > 1.5                      # the motion is not
    short = joint_errors(replace(truth, range=0.8), truth, points)
    assert short["motion_range"] == pytest.approx(0.2)
    assert successes(short) == {"axis_angle": True, "axis_origin": True,
                                "motion_range": True, "motion_direction": True}
    gray = np.full((4, 4, 3), 128, np.uint8)
    assert psnr(gray, gray + 1) == pytest.approx(20 * math.log10(255), rel=1e-6)


# -- fitting ---------------------------------------------------------------------------
def test_kabsch_ransac_and_joint_fits_recover_known_motions():
    rng = np.random.default_rng(1)
    p = rng.uniform(-0.3, 0.3, (400, 3))
    axis = np.array([0.2, -0.3, 0.93])
    axis /= np.linalg.norm(axis)
    pivot = np.array([0.1, 0.2, 0.0])
    dq = rng.choice([0.25, 0.5, 1.0], len(p))
    rot = [trimesh.transformations.rotation_matrix(1.3 * d, axis, pivot) for d in dq]
    q = np.array([(m @ np.r_[x, 1])[:3] for m, x in zip(rot, p)])
    q_noisy = q + rng.normal(0, 0.001, q.shape)
    a, c, k, _ = fit_revolute(p, q_noisy, dq)
    assert axis_angle_error(a, axis) < math.radians(0.5)
    assert line_distance(c, a, pivot, axis, within=0.5) < 0.005 and abs(abs(k) - 1.3) < 0.01
    r, t = kabsch(p, (p - pivot) @ rot[0][:3, :3].T + pivot)
    np.testing.assert_allclose(r, rot[0][:3, :3], atol=1e-9)
    outliers = q.copy()
    outliers[:100] += rng.uniform(-0.2, 0.2, (100, 3))
    same = dq == dq[0]
    bad = np.arange(len(p)) < 100
    inl = ransac_rigid(p[same], outliers[same], rng, 0.005)
    assert inl[~bad[same]].all() and not inl[bad[same]].any()
    slide = p + dq[:, None] * 0.4 * np.array([1.0, 0, 0])
    a, k, _ = fit_prismatic(p, slide, dq)
    np.testing.assert_allclose(a * k, [0.4, 0, 0], atol=1e-9)
    # stacked fits (RANSAC fits its samples in one call) are the fits one by one
    sets = rng.choice(len(p), (5, 3), replace=False)
    rs, ts = kabsch(p[sets], q[sets])
    for k_, idx in enumerate(sets):
        r1, t1 = kabsch(p[idx], q[idx])
        np.testing.assert_allclose(rs[k_], r1, atol=1e-12)
        np.testing.assert_allclose(ts[k_], t1, atol=1e-12)


def test_the_revolute_fits_jacobian_is_the_residuals_derivative():
    """The analytic Jacobian against central differences, away from any fit: a wrong
    column would only slow or bend the fit, which no other check sees."""
    rng = np.random.default_rng(3)
    p, q = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    dq = rng.choice([0.25, 0.5, -0.25, 1.0], len(p))
    for x in rng.normal(size=(4, 6)):
        numeric = np.stack([(revolute_residual(x + e, p, q, dq)
                             - revolute_residual(x - e, p, q, dq)) / 2e-6
                            for e in np.eye(6) * 1e-6], -1)
        np.testing.assert_allclose(revolute_jacobian(x, p, dq), numeric, atol=1e-6)


def test_weighted_fits_take_only_the_normal_motion_of_untextured_points():
    """A flat untextured face seen head-on: depth fixes the motion along its normal,
    the image says nothing across it (flow there is any consistent shift). The
    weighted fits recover the true motion where the plain ones follow the shift."""
    rng = np.random.default_rng(2)
    face = np.c_[np.zeros(300), rng.uniform(-0.05, 0.05, (300, 2))]
    normal = np.tile([-1.0, 0, 0], (300, 1))
    dq = np.full(300, 0.25)
    shift = np.array([0, 0.003, -0.002])          # the flow's error: along the face
    pushed = face + dq[:, None] * [0.004, 0, 0] + shift
    # normals from depth are a little off: that alone must not let the shift in
    tilt = normal + rng.normal(0, 0.01, normal.shape)
    blind = Pairs(face, pushed, tilt / np.linalg.norm(tilt, axis=1, keepdims=True),
                  np.zeros(300))
    assert axis_angle_error(fit_prismatic(face, pushed, dq)[0], [1, 0, 0]) > 1.0
    a, k, _ = fit_prismatic(face, pushed, dq, blind.sqrt_w)
    assert axis_angle_error(a, [1, 0, 0]) < math.radians(0.5)
    assert k == pytest.approx(0.004, rel=0.01)
    # sliding along the face: textured points carry the motion, untextured ones only
    # say that it has no normal part
    slide = face + dq[:, None] * [0, 0.3, 0]
    slide[100:] += shift                               # the untextured ones drift
    along = np.r_[np.ones(100), np.zeros(200)]
    a, k, _ = fit_prismatic(face, slide, dq, Pairs(face, slide, normal, along).sqrt_w)
    np.testing.assert_allclose(a * k, [0, 0.3, 0], atol=1e-9)
    # a box corner (three faces) under a small rigid motion, tangential errors on every
    # point: the weighted rigid fit still finds the motion
    corner = np.concatenate([np.c_[np.zeros(200), rng.uniform(0, 0.1, (200, 2))],
                             np.c_[rng.uniform(0, 0.1, 200), np.zeros(200),
                                   rng.uniform(0, 0.1, 200)],
                             np.c_[rng.uniform(0, 0.1, (200, 2)), np.zeros(200)]])
    normal = np.repeat(np.eye(3), 200, axis=0)
    rot = trimesh.transformations.rotation_matrix(0.05, [0.3, 0.2, 1.0])[:3, :3]
    t = np.array([0.004, -0.002, 0.003])
    moved = corner @ rot.T + t
    drift = np.repeat(rng.uniform(-0.01, 0.01, (3, 3)), 200, axis=0)    # one per face
    drift -= (drift * (normal @ rot.T)).sum(1, keepdims=True) * (normal @ rot.T)
    pairs = Pairs(corner, moved + drift, normal @ rot.T, np.zeros(600))
    r, t_fit = rigid_fit(pairs.p, pairs.q, pairs.sqrt_w, iterations=10)
    np.testing.assert_allclose(r, rot, atol=1e-6)
    np.testing.assert_allclose(t_fit, t, atol=1e-6)
    assert np.abs(kabsch(pairs.p, pairs.q)[1] - t).max() > 1e-3    # unweighted is off


def plane_observation(texture_image: bool) -> Observation:
    """A camera 2 units in front of the plane x = 0.2 z (tilted), analytic planar depth;
    the part is a centred 40 x 40 square, grey or a checkerboard."""
    from artgen.cameras import orbit_camera
    cam = orbit_camera(0, 0, 2.0, 40, 64, 64)
    v, u = np.mgrid[:64, :64]
    rays = np.stack([(u + 0.5 - cam.cx) / cam.fx, (v + 0.5 - cam.cy) / cam.fy,
                     np.ones_like(u, float)], -1) @ cam.c2w[:3, :3].T
    n = np.array([1.0, 0, -0.2])
    depth = (-(cam.c2w[:3, 3] @ n) / (rays @ n)).astype(np.float32)
    part = np.zeros((64, 64), bool)
    part[12:52, 12:52] = True
    rgb = np.full((64, 64, 3), 128, np.uint8)
    if texture_image:
        rgb[((u // 3 + v // 3) % 2 == 0)] = 230
    return Observation(cam, 0.0, rgb, np.where(part, depth, 0), part, part)


def test_normals_and_texture_of_an_analytic_plane():
    grey, checker = plane_observation(False), plane_observation(True)
    n = normals(grey)
    expected = -np.array([1.0, 0, -0.2]) / np.linalg.norm([1.0, 0, -0.2])  # camera side
    inner = n[14:50, 14:50].reshape(-1, 3)
    np.testing.assert_allclose(inner, np.tile(expected, (len(inner), 1)), atol=1e-4)
    assert not n[12, 30].any() and not n[30, 51].any()     # the outline has no normal
    assert not texture(grey).any()                          # flat colour
    tex = texture(checker)
    assert tex[20:44, 20:44].min() > 4                      # beyond twice the scale
    assert not tex[12:15, :].any() and not tex[:, 49:].any()   # outline band left out
    assert not tex[~checker.part].any()


@pytest.mark.slow
def test_the_joint_type_of_every_limited_joint_is_told_from_the_views(
        objects, partnet_root, pyrender_renderer):
    """Revolute or prismatic, for every limited joint of the shared real objects and of
    the procedural ones: those the accuracy test above leaves out, from quicker
    estimates (no part-aimed views, 128 px views)."""
    real = {p.name: load_object(p) for p in sorted(partnet_root.iterdir())
            if (p / "mobility.urdf").is_file()}
    wrong, checked = [], 0
    for name, obj in {**real, **objects}.items():
        for v in variants_of(obj):
            if (name, v.joint) in CASES:
                continue
            checked += 1
            est = estimate_joint(OracleSource(v, pyrender_renderer), "auto", zoom=False,
                                 size=128)
            if est.type != v.object.joints[v.joint].type:
                wrong.append((name, v.joint, est.details["type_choice"]))
    assert checked >= 12 and not wrong


def test_bad_estimation_input_is_refused(objects, pyrender_renderer):
    src = OracleSource(variant(objects, "oven", "joint_1"), pyrender_renderer)
    with pytest.raises(UsageError, match="joint type 'fixed'"):
        estimate_joint(src, "fixed")
    with pytest.raises(UsageError, match="matcher 'orb'"):
        estimate_joint(src, "revolute", matcher="orb")


@pytest.mark.slow
def test_loftr_matcher_runs_through_kornia_with_a_weights_file(objects, pyrender_renderer,
                                                               tmp_path):
    kornia = pytest.importorskip("kornia")
    torch = pytest.importorskip("torch")
    v = variant(objects, "storage_furniture", "joint_1")
    from artgen.cameras import orbit_camera
    cam = orbit_camera(20, 25, 1.6, 40, 96, 96)
    a, b = OracleSource(v, pyrender_renderer).observe([cam, cam], [0.0, 0.5])
    with pytest.raises(UsageError, match="needs a weights file"):
        correspondences(a, b, "loftr")
    torch.manual_seed(0)
    weights = tmp_path / "loftr.ckpt"          # random weights: the plumbing, not quality
    torch.save({"state_dict": kornia.feature.LoFTR(pretrained=None).state_dict()}, weights)
    pairs = correspondences(a, b, "loftr", weights=str(weights))
    assert pairs.p.shape == pairs.q.shape == pairs.normal.shape and pairs.p.shape[1] == 3


def test_the_oracle_draws_a_view_asked_for_again_once_and_returns_the_same(
        objects, pyrender_renderer):
    from artgen.cameras import orbit_camera
    v = variant(objects, "microwave", "joint_0")
    a, b, c = (orbit_camera(az, 20, 1.6, 40, 48, 48) for az in (-40, 0, 40))

    def counted(source):                      # views each render call draws
        drawn, render = [], source.renderer.render
        source.renderer = copy.copy(source.renderer)
        source.renderer.render = lambda variant, plan, scene: drawn.append(
            len(plan.views)) or render(variant, plan, scene)
        return source, drawn

    src, drawn = counted(OracleSource(v, pyrender_renderer))
    first = src.observe([a, b], [0.0, 0.5])
    again = src.observe([b, c, a, b], [0.5, 1.0, 0.0, 1.0])
    assert drawn == [2, 2]                    # only (c, 1) and (b, 1) are new
    fresh = OracleSource(v, pyrender_renderer).observe([b, c, a, b], [0.5, 1.0, 0.0, 1.0])
    for got, want in zip(again, fresh):
        assert got.q == want.q and np.array_equal(got.camera.c2w, want.camera.c2w)
        for k in ("rgb", "depth", "fg", "part"):
            assert np.array_equal(getattr(got, k), getattr(want, k))
    assert again[0] is first[1] and not np.array_equal(again[0].part, again[3].part)
    with pytest.raises(ValueError, match="read-only"):      # one asker cannot spoil it
        again[0].depth[0, 0] = 1.0
    # within its memory bound: about two 48 px views, the oldest asked for go first
    small, drawn = counted(OracleSource(v, pyrender_renderer, keep_mb=0.04))
    small.observe([a, b, c], [0.0, 0.0, 0.0])
    small.observe([c], [0.0])
    small.observe([a], [0.0])
    assert drawn == [3, 1]


def test_decimation_keeps_a_quarter_of_the_faces_the_surface_and_its_colours():
    """A dense mesh coloured by side (as marching cubes gives a box) keeps a quarter of
    its faces, its surface and each side's colour."""
    from artgen.recon.fusion import decimate
    half = np.array([0.3, 0.2, 0.15])
    mesh = trimesh.creation.box(extents=2 * half).subdivide_to_size(1 / 64)
    colours = np.where(mesh.vertices[:, :1] > 0.29, [255, 0, 0, 255], [40, 90, 200, 255])
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=colours.astype(np.uint8))
    small = decimate(mesh, 0.25)
    assert abs(len(small.faces) - len(mesh.faces) // 4) <= 2
    assert decimate(mesh, 1.0) is mesh
    # samples of the decimated surface lie on the box (its signed distance is 0)
    d = np.abs(trimesh.sample.sample_surface(small, 5000, seed=1)[0]) - half
    sdf = np.linalg.norm(np.maximum(d, 0), axis=1) + np.minimum(d.max(1), 0)
    assert np.abs(sdf).max() < 1e-3 / 256
    red = small.vertices[:, 0] > 0.299
    got = small.visual.vertex_colors[:, :3].astype(int)
    assert red.any() and (got[red] == [255, 0, 0]).all(1).mean() > 0.9
    assert (got[small.vertices[:, 0] < 0.2] == [40, 90, 200]).all()
