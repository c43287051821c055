"""The visibility map (issue 55): what it says against real label passes, plans that
screen by it against plans that search, refusals before any label pass, and a plan
counting a part's pixels by the rule QA counts the stored masks."""
import dataclasses

import numpy as np
import pytest

from artgen.assets.loading import load
from artgen.augment import make_variant
from artgen.render import get_renderer, plan_views
from artgen.render.plan import (SCREEN_SLACK, CameraConfig, PartHiddenError, PlanConfig,
                                sample_camera)
from artgen.render.visibility import part_screen, sphere_directions, survey


def test_the_directions_cover_the_sphere_evenly():
    d = sphere_directions(162)
    assert np.allclose(np.linalg.norm(d, axis=1), 1) and np.abs(d.mean(0)).max() < 0.01
    # every direction has a neighbour within 20 degrees, none nearer than 8
    cos = d @ d.T - 2 * np.eye(len(d))
    nearest = np.degrees(np.arccos(cos.max(1)))
    assert nearest.max() < 20 and nearest.min() > 8


def test_the_map_of_a_box_sees_each_face_from_its_own_side():
    """A unit cube body under a thin lid: from +X the body shows its 1 x 1 face (to
    the map's pixel), from below its bottom; the lid, on top, is seen from above only."""
    from helpers import box_object
    obj = box_object()
    vmap = survey(obj)
    body, lid = vmap.link_names.index("base"), vmap.link_names.index("lid")
    side = np.argmax(vmap.directions @ [1.0, 0, 0])
    below = np.argmax(vmap.directions @ [0, 0, -1.0])
    cos = float(vmap.directions[side] @ [1.0, 0, 0])      # the nearest direction's tilt
    assert vmap.areas[0, side, body] == pytest.approx(cos, rel=0.15)
    assert vmap.areas[0, below, lid] == 0 and vmap.areas[0, below, body] > 0.8


@pytest.fixture(scope="module")
def microwave(partnet_root):
    return load(partnet_root / "7128")


def test_the_map_is_an_upper_estimate_that_still_tells_hidden_from_seen(microwave):
    """Cameras from all round a scaled variant of the microwave's button: wherever a
    label pass counts `min_part_pixels` of it the screen lets the camera through, and
    most cameras that see none of it are screened out (a screen that lets all through
    would pass the first half only)."""
    variant = make_variant(microwave, "joint_1", 3, seed=5)
    assert not np.allclose(variant.scale, 1)
    screen = part_screen(survey(microwave), variant)
    config = CameraConfig(width=128, height=128, azimuth_deg=(-180, 180),
                          elevation_deg=(-60, 80))
    rng = np.random.default_rng(0)
    cameras = [sample_camera(rng, config) for _ in range(120)]
    states = rng.uniform(0, 1, len(cameras))
    renderer = get_renderer("pyrender")
    _, part = renderer.measure(renderer.scene(variant), cameras, states)
    measured, predicted = part * 128 * 128, screen(cameras, states)
    least = SCREEN_SLACK * config.min_part_pixels
    seen, hidden = measured >= config.min_part_pixels, measured == 0
    assert seen.sum() >= 20 and np.all(predicted[seen] >= least)
    assert hidden.sum() >= 20 and np.mean(predicted[hidden] < least) > 0.6
    # and near: where the part shows, the estimate is within a small factor of it
    ratio = np.median(predicted[seen] / measured[seen])
    assert 0.9 < ratio < 3


def test_with_the_map_held_a_hidden_part_is_refused_before_any_label_pass(remote_folder):
    """Once another variant of the remote surveyed its map, a button no slot's draws
    can show is refused with no label pass; by search the same refusal takes one pass
    per draw."""
    obj = load(remote_folder)
    config = PlanConfig(views=8, camera=CameraConfig(width=64, height=64, max_attempts=6))
    variant = make_variant(obj, "joint_3", 0, seed=1)
    renderer = get_renderer("pyrender")
    with pytest.raises(PartHiddenError) as searched:
        plan_views(variant, dataclasses.replace(config, visibility="search"), renderer,
                   source=obj)
    assert renderer.passes >= 8 + 2 * 8         # the cover, and redraws in every slot
    renderer.visibility_map(obj)                   # as the first variant's plan does
    before = renderer.passes
    with pytest.raises(PartHiddenError, match="judged by the object's visibility map") \
            as screened:
        plan_views(variant, config, renderer, source=obj)
    assert renderer.passes == before
    assert screened.value.seen >= searched.value.seen
    assert screened.value.required == searched.value.required == 4


def test_a_search_that_can_no_longer_see_the_part_enough_stops_with_its_refusal(
        remote_folder):
    """A button some draws of the map lets through, in too few slots once measured,
    its map surveyed only once the search grew long: the plan redraws until the slots
    seen, with those whose draws left include one the map (and its rays) let through,
    are fewer than required, then refuses as the whole search does, in a fraction of
    its label passes. (With the map held from the start, the rays refuse it before any
    label pass.)"""
    from artgen.render.backends import SURVEY_AFTER
    obj = load(remote_folder)
    config = PlanConfig(views=8, camera=CameraConfig(width=64, height=64))
    variant = make_variant(obj, "joint_18", 0, seed=1)
    renderer = get_renderer("pyrender")
    before = renderer.passes
    with pytest.raises(PartHiddenError, match="judged by the object's visibility map") \
            as screened:
        plan_views(variant, config, renderer, source=obj)
    early = renderer.passes - before
    before = renderer.passes
    with pytest.raises(PartHiddenError) as searched:
        plan_views(variant, dataclasses.replace(config, visibility="search"), renderer,
                   source=obj)
    searched_passes = renderer.passes - before
    assert early >= 8 + SURVEY_AFTER            # the cover, and the search before the map
    assert early < searched_passes / 3
    assert renderer.holds_map(obj)
    before = renderer.passes
    with pytest.raises(PartHiddenError, match="judged by the object's visibility map"):
        plan_views(variant, config, renderer, source=obj)
    assert renderer.passes == before
    assert searched.value.seen <= screened.value.seen < screened.value.required

def test_a_plan_counts_the_part_as_the_stored_masks_do(remote_folder):
    """The plan's label passes are the render's, edges settled, at the stored size: a
    button aimed at counts the same pixels in the plan's measure and in the sample's
    part masks, view by view, and QA's part_visible passes the sample."""
    from artgen.qa.checks import check_framing, decode
    obj = load(remote_folder)
    config = PlanConfig(views=8, camera=CameraConfig(width=64, height=64,
                                                     small_parts="aim"))
    variant = make_variant(obj, "joint_3", 0, seed=1)
    renderer = get_renderer("pyrender")
    plan = plan_views(variant, config, renderer, source=obj)
    assert any(v.aimed for v in plan.views)
    cams, qs = [v.camera for v in plan.views], [v.q for v in plan.views]
    _, part = renderer.measure(renderer.scene(variant), cams, qs)
    views = renderer.render(variant, plan)
    stored = np.array([np.count_nonzero(p) for p in views.part])
    assert np.array_equal(np.round(part * 64 * 64).astype(int), stored)
    sample, results = decode(variant.key, views.all_members())
    assert all(r.passed for r in results)
    visible = next(r for r in check_framing(sample) if r.check == "part_visible")
    assert visible.passed


def test_the_plans_two_group_label_pass_counts_what_the_render_stores(remote_folder,
                                                                      microwave):
    """A plan measures with two primitives (the links that stay put, the part) where the
    render draws one per link: view by view, over cameras all round at a state each,
    the object's and the part's pixels are the stored fg and part masks' exactly (a
    group posed wrong, or labelled as the other, would miss by whole parts)."""
    from artgen.render.plan import Plan, View
    config = CameraConfig(width=64, height=64, azimuth_deg=(-180, 180),
                          elevation_deg=(-60, 80))
    renderer = get_renderer("pyrender")
    seen = 0
    for obj, joint in ((load(remote_folder), "joint_3"), (microwave, "joint_0")):
        variant = make_variant(obj, joint, 1, seed=2)
        rng = np.random.default_rng(3)
        cams = [sample_camera(rng, config) for _ in range(24)]
        qs = [float(q) for q in rng.uniform(0, 1, len(cams))]
        fg, part = renderer.measure(renderer.scene(variant), cams, qs)
        views = renderer.render(variant, Plan([View(c, q, i) for i, (c, q) in
                                               enumerate(zip(cams, qs))], PlanConfig()))
        assert np.array_equal(np.round(fg * 64 * 64).astype(int),
                              [np.count_nonzero(m) for m in views.fg])
        stored = [np.count_nonzero(m) for m in views.part]
        assert np.array_equal(np.round(part * 64 * 64).astype(int), stored)
        seen += sum(n > 0 for n in stored)
    assert seen >= 12                   # the parts were in view, not only the bodies


def test_a_map_kept_in_a_build_folder_is_surveyed_once_for_every_process(
        partnet_root, tmp_path, monkeypatch):
    """A build's workers keep maps in its folder: a second process's renderer (its own
    load of the object) holds the map before any survey and reads the same map, its
    meshes posed again (a small part's zoomed survey agrees); a damaged file is
    surveyed again, and a changed object never reads another's map."""
    import artgen.render.base as base
    from artgen.render.visibility import map_name
    first = get_renderer("pyrender")
    first.map_folder = tmp_path / "maps"
    surveyed = first.visibility_map(load(partnet_root / "7128"))
    (path,) = (tmp_path / "maps").glob("*.npz")

    def no_survey(*args, **kwargs):
        raise AssertionError("surveyed again")
    monkeypatch.setattr(base, "survey", no_survey)
    again, second = load(partnet_root / "7128"), get_renderer("pyrender")
    second.map_folder = tmp_path / "maps"
    assert second.holds_map(again)
    kept = second.visibility_map(again)
    assert second.holds_map(load(partnet_root / "7128"))     # a worker's object loaded anew
    for name in ("states", "directions", "areas", "centre"):
        np.testing.assert_array_equal(getattr(kept, name), getattr(surveyed, name))
    assert kept.link_names == surveyed.link_names and kept.radius == surveyed.radius
    button = [surveyed.link_names.index(n) for n in again.moved_links("joint_1")]
    np.testing.assert_array_equal(kept._zoom(button), surveyed._zoom(button))
    monkeypatch.undo()
    path.write_bytes(path.read_bytes()[:100])                  # a worker killed mid-copy
    third = get_renderer("pyrender")
    third.map_folder = tmp_path / "maps"
    np.testing.assert_array_equal(third.visibility_map(load(partnet_root / "7128")).areas,
                                  surveyed.areas)
    assert len(path.read_bytes()) > 100                        # written whole again
    assert map_name(again.transformed(np.diag([1.0, 1.0, 1.2]))) != path.name
    assert map_name(again, (0.25,)) != path.name


def test_the_rays_count_a_parts_pixels_as_the_label_pass_does(microwave):
    """The ray check counts the part's pixel centres over its outline's box: the count
    the plan's label pass (edges settled, the labels' rule) gives, camera by camera,
    for a small part (the button) and a large one (the door, past the rays' bound: not
    counted)."""
    config = CameraConfig(width=64, height=64, azimuth_deg=(-180, 180),
                          elevation_deg=(-40, 70))
    rng = np.random.default_rng(3)
    cameras = [sample_camera(rng, config) for _ in range(40)]
    states = list(rng.uniform(0, 1, len(cameras)))
    renderer = get_renderer("pyrender")
    for joint, most in (("joint_1", 1024), ("joint_0", 64)):
        variant = make_variant(microwave, joint, 2, seed=4)
        scene = renderer.scene(variant)
        _, part = renderer.measure(scene, cameras, states)
        counted = renderer.caster(scene).part_pixels(cameras, states, most)
        labelled = np.round(part * 64 * 64).astype(int)
        if joint == "joint_1":
            assert None not in counted and labelled.max() > 20
            assert np.abs(np.array(counted) - labelled).max() <= 1
            assert (np.array(counted) == labelled).mean() > 0.9
        else:
            assert sum(c is None for c in counted) > 30      # the door's box is large
            assert all(c == n for c, n in zip(counted, labelled) if c is not None)
