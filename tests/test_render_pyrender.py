"""pyrender renders checked against analytic geometry, ray casting and the contract."""
import numpy as np
import pytest
import trimesh
from helpers import front_face_depth, oblique_camera

from artgen.assets import load_object
from artgen.augment import make_variant
from artgen.contract import SCHEMA_VERSION
from artgen.render import (
    RenderError,
    get_renderer,
    plan_views,
    read_viewset,
    write_viewset,
)
from artgen.render.plan import CameraConfig, Plan, PlanConfig, View
from artgen.render.raycast import depth_disagreement, raycast_labels

SMALL = CameraConfig(width=128, height=128)


@pytest.fixture(scope="module", params=["7128", "40147"])
def real_render(request, partnet_root, pyrender_renderer):
    obj = load_object(partnet_root / request.param)
    variant = make_variant(obj, "joint_0", 0, seed=5)
    plan = plan_views(variant, PlanConfig(views=6, camera=SMALL), pyrender_renderer)
    return variant, pyrender_renderer.render(variant, plan)


def test_planar_depth_of_a_face_equals_the_analytic_value(box_variant, pyrender_renderer):
    """The body's front face is a known plane; every pixel that sees it has a known
    planar depth (z in the camera frame) under an oblique camera and an off-centre
    principal point, so a ray-distance depth, a flipped axis or a half-pixel shift fails."""
    cam = oblique_camera()
    views = pyrender_renderer.render(box_variant, Plan([View(cam, 0.0, 0)], PlanConfig()))
    on_face, analytic = front_face_depth(box_variant, cam)
    assert on_face.sum() > 2000
    rel = np.abs(views.depth[0][on_face] - analytic[on_face]) / analytic[on_face]
    assert rel.max() < 1e-4
    assert np.all(views.ids[0][on_face] == 1)       # the body is link 0


def test_label_invariants(real_render):
    _, views = real_render
    assert views.depth.dtype == np.float32 and views.depth.min() == 0.0
    for mask in (views.fg, views.part):
        assert set(np.unique(mask)) <= {0, 255}
    np.testing.assert_array_equal(views.fg > 0, views.depth > 0)
    assert not np.any((views.part > 0) & (views.fg == 0))
    assert (views.part > 0).any() and (views.fg > 0).mean() > 0.05


def test_masks_and_depth_match_ray_casting(real_render):
    variant, views = real_render
    part_ids = views.part_ids
    for i in range(len(views)):
        ids, depth = raycast_labels(variant.object, views.camera(i), {variant.joint: views.q(i)})
        a, b = np.isin(ids, part_ids), views.part[i] > 0
        if a.sum() + b.sum():
            assert (a & b).sum() / (a | b).sum() >= 0.98
        fa, fb = ids > 0, views.fg[i] > 0
        assert (fa & fb).sum() / (fa | fb).sum() >= 0.98
        both = fa & fb
        assert np.median(np.abs(depth[both] - views.depth[i][both])) < 1e-4


def test_unprojected_depth_lies_on_the_posed_mesh(real_render):
    variant, views = real_render
    rng = np.random.default_rng(0)
    for i in range(len(views)):
        points = views.camera(i).unproject(views.depth[i])
        points = points[rng.choice(len(points), min(len(points), 1500), replace=False)]
        mesh, _, _ = variant.object.posed_mesh({variant.joint: views.q(i)})
        _, dist, _ = trimesh.proximity.closest_point(mesh, points)
        assert np.median(dist) < 0.005           # object size is 1 after normalization


# Where rasterized and ray-cast depth disagreed before edge rays (16 views, seed 0):
# 40147 6 pixels at 96 px (up to 0.52), 7128 5 at 256 px (up to 0.40), 102379 13.
EDGE_CASES = [("40147", "joint_0", 96), ("7128", "joint_0", 256), ("102379", "joint_0", 256)]


@pytest.mark.parametrize("name,joint,size", EDGE_CASES)
def test_every_depth_pixel_agrees_with_an_independent_ray_cast(partnet_root, name, joint,
                                                               size):
    """No pixel that both the render and a ray cast of the posed object see is off by
    more than 0.01, not just the median; without edge rays the same views are not."""
    variant = make_variant(load_object(partnet_root / name), joint, 0, seed=0)
    fixed = get_renderer("pyrender")
    plan = plan_views(variant, PlanConfig(views=16, camera=CameraConfig(size, size)), fixed)
    raw = depth_disagreement(get_renderer("pyrender", edge_rays=False).render(variant, plan),
                             variant)
    got = depth_disagreement(fixed.render(variant, plan), variant)
    assert raw["bad_pixels"] - raw["ties"] > 0 and raw["worst"] > 0.1   # the fault is there
    assert got["bad_pixels"] == got["ties"] + got["cracks"] <= 1, got   # docs/rendering.md
    assert got["fg_only"] <= 2                                  # centres within ~1e-6 px


def test_joint_state_moves_the_part_and_only_the_part(partnet_root, pyrender_renderer):
    obj = load_object(partnet_root / "40147")
    variant = make_variant(obj, "joint_1", 0, seed=2)        # the drawer
    cfg = PlanConfig(mode="paired", views=3, states=(0.0, 1.0), camera=SMALL)
    views = pyrender_renderer.render(variant, plan_views(variant, cfg, pyrender_renderer))
    part_ids = views.part_ids
    for c in range(3):
        a, b = 2 * c, 2 * c + 1
        assert views.q(a) == 0.0 and views.q(b) == 1.0
        static = (~np.isin(views.ids[a], part_ids) & (views.ids[a] > 0) &
                  ~np.isin(views.ids[b], part_ids) & (views.ids[b] > 0))
        assert static.sum() > 100
        np.testing.assert_allclose(views.depth[a][static], views.depth[b][static], rtol=1e-5)
        assert (views.part[a] != views.part[b]).mean() > 0.005


def test_renders_are_bit_identical_for_the_same_seed(box_variant, pyrender_renderer):
    cfg = PlanConfig(views=3, camera=CameraConfig(width=64, height=64))
    one = pyrender_renderer.render(box_variant, plan_views(box_variant, cfg))
    two = get_renderer("pyrender").render(box_variant, plan_views(box_variant, cfg))
    for name in ("rgb", "depth", "ids"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name))
    assert one.meta == two.meta


def test_background_colour_fills_the_empty_pixels(box_variant):
    cfg = PlanConfig(views=2, camera=CameraConfig(width=64, height=64))
    plan = plan_views(box_variant, cfg)
    views = get_renderer("pyrender", background=(10, 200, 30)).render(box_variant, plan)
    empty = views.fg == 0
    far = empty.copy()      # away from the object's edges (the colour pass is anti-aliased)
    for dy, dx in [(-1, 0), (1, 0), (0, -1), (0, 1)]:
        far &= np.roll(empty, (dy, dx), axis=(1, 2))
    assert np.all(views.rgb[far] == [10, 200, 30])
    assert views.meta["background"] == [10, 200, 30]


def test_view_folder_round_trip_and_atomic_writes(box_variant, pyrender_renderer, tmp_path):
    cfg = PlanConfig(views=2, camera=CameraConfig(width=64, height=48))
    views = pyrender_renderer.render(box_variant, plan_views(box_variant, cfg))
    out = write_viewset(views, tmp_path / "v", links=True)
    names = sorted(p.name for p in out.iterdir())
    assert names[:5] == ["000.depth.exr", "000.fg.png", "000.links.png", "000.part.png",
                         "000.rgb.png"] and "meta.json" in names
    back = read_viewset(out)
    np.testing.assert_array_equal(back.rgb, views.rgb)
    np.testing.assert_array_equal(back.depth, views.depth)
    np.testing.assert_array_equal(back.ids, views.ids)
    meta = back.meta
    assert meta["schema_version"] == SCHEMA_VERSION and meta["target_joint"]["name"] == "hinge"
    assert meta["target_joint"]["moves"] == ["lid"] and meta["part_links"] == [1]
    assert meta["renderer"]["name"] == "pyrender" and len(meta["views"]) == 2
    with pytest.raises(FileExistsError):
        write_viewset(views, out)
    broken = type(views)(views.rgb.astype(np.float32), views.depth, views.ids, views.meta)
    with pytest.raises(TypeError):
        write_viewset(broken, tmp_path / "w")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v"]    # nothing half-written


def test_unknown_backend_is_named():
    with pytest.raises(RenderError, match="unknown backend 'povray'.*pyrender"):
        get_renderer("povray")


def test_part_mask_covers_links_nested_below_the_target(procedural_dir, pyrender_renderer):
    """The safe's dial hangs off its door: opening the door moves the dial, so the
    dial's pixels are part pixels (the released pipeline masked the door alone)."""
    obj = load_object(procedural_dir / "safe-0")
    door = next(j for j in obj.movable_joints() if obj.links[j.child].label == "door")
    dial = next(j.child for j in obj.joints.values() if j.parent == door.child)
    variant = make_variant(obj, door.name, 0, seed=1)
    views = pyrender_renderer.render(variant, plan_views(
        variant, PlanConfig(views=4, camera=SMALL), pyrender_renderer))
    dial_id = views.meta["links"].index(dial) + 1
    on_dial = views.ids == dial_id
    assert on_dial.sum() > 0 and np.all(views.part[on_dial] == 255)


def _textured_quad_variant(width: int, height: int):
    """A static object: one quad facing the cameras (-X), textured left half red and
    right half blue by an RGB image of `width` x `height` pixels."""
    from PIL import Image

    from artgen.assets.articulated import ArticulatedObject, Link, MeshPart
    from artgen.augment import AugmentConfig
    from artgen.variant import STATIC
    image = np.zeros((height, width, 3), np.uint8)
    image[:, : width // 2] = (255, 0, 0)
    image[:, width // 2 + 1:] = (0, 0, 255)
    vertices = np.array([[0.0, 0.4, -0.4], [0.0, -0.4, -0.4], [0.0, -0.4, 0.4],
                         [0.0, 0.4, 0.4]])
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    material = trimesh.visual.material.SimpleMaterial(image=Image.fromarray(image),
                                                      diffuse=[255] * 4)
    quad = trimesh.Trimesh(vertices, [[0, 1, 2], [0, 2, 3]], process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uv, material=material))
    obj = ArticulatedObject("quad", {"base": Link("base", "", [MeshPart("quad", quad)])}, {})
    return make_variant(obj, STATIC, 0, 0, AugmentConfig(augment=False))


@pytest.mark.parametrize("width", [64, 101])
def test_textures_of_any_width_are_drawn_unsheared(width, pyrender_renderer):
    """RGB rows of a width that is not a multiple of 4 are not 4-byte aligned: uploaded
    as they are under GL's default unpack alignment, the texture shears a byte per row
    (red turns green and blue row by row) and reads past its buffer."""
    from artgen.cameras import orbit_camera
    variant = _textured_quad_variant(width, 63)
    cam = orbit_camera(0.0, 0.0, 1.6, 40.0, 96, 96)
    rgb = pyrender_renderer.render(variant, Plan([View(cam, 0.0, 0)], PlanConfig())).rgb[0]
    on = rgb.astype(int).sum(-1) < 600                   # the quad, not the white backdrop
    dominant = rgb.astype(int).argmax(-1)[on]
    assert on.sum() > 2000
    assert np.mean(dominant == 1) == 0                   # no green anywhere
    red_cols = [np.flatnonzero(on[r] & (rgb[r].argmax(-1) == 0)) for r in range(96)]
    edges = {int(c.max()) if c[0] < 48 else int(c.min()) for c in red_cols if len(c) > 5}
    assert max(edges) - min(edges) <= 1                  # one straight red/blue edge


RENDER_ONCE = """
import hashlib, sys
from artgen.assets import TextureBank, load_object
from artgen.augment import make_variant
from artgen.contract import SCHEMA_VERSION
from artgen.render import get_renderer, plan_views
from artgen.render.plan import CameraConfig, PlanConfig
from artgen.render.scene import LightingConfig
v = make_variant(load_object(sys.argv[1]), "joint_0", 0, 3,
                 bank=TextureBank.from_spec("procedural", 3))
r = get_renderer("pyrender", lighting=LightingConfig(lights=(3, 3)))
views = r.render(v, plan_views(v, PlanConfig(views=4, camera=CameraConfig(96, 96)), r))
print(hashlib.sha256(views.rgb.tobytes() + views.depth.tobytes()
                     + views.ids.tobytes()).hexdigest())
"""


def test_a_variant_renders_bit_for_bit_in_every_process(partnet_root):
    """The contract's promise (a variant re-renders bit for bit from its metadata) across
    processes, on a textured real object under three lights: pyrender's node sets order
    draws and lights by memory address, and odd texture widths read past the buffer."""
    import subprocess
    import sys
    runs = {subprocess.run([sys.executable, "-c", RENDER_ONCE, str(partnet_root / "102387")],
                           capture_output=True, text=True, check=True).stdout
            for _ in range(3)}
    assert len(runs) == 1


def test_a_links_meshes_of_one_look_are_one_part(partnet_root):
    """PartNet-Mobility gives every piece its own copy of a shared texture image: the
    scene draws one part per link and look (image content, colour), every face kept."""
    from artgen.assets.meshes import image_key
    from artgen.render.scene import build_scene
    obj = load_object(partnet_root / "40147")
    scene = build_scene(make_variant(obj, "joint_0", 0, seed=0))
    looks = {(p.link, image_key(p.texture) if p.texture is not None else None,
              tuple(p.colour)) for p in scene.parts}
    pieces = [p for link in obj.links.values() for p in link.parts]
    assert len(scene.parts) == len(looks) < len(pieces) // 3          # 13 of 57
    assert sum(len(p.faces) for p in scene.parts) == sum(len(p.mesh.faces) for p in pieces)
    for p in scene.parts:
        assert p.uv is None or len(p.uv) == len(p.vertices)
