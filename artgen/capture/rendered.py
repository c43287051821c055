"""Captures made with artgen's own renderer, with their truth: the test captures.

There is no real capture in the repository; :func:`render_capture` makes one of an
object in two joint states, as hand-held photos (cameras all round at varied
distance, height and roll), with the truth beside them: every camera in the object's
normalized frame, and the similarity to the "phone's" frame the poses are given in
(``transforms.json``, nerfstudio's convention), so a capture of them can be scored.
Without a room the photos are RGBA cut-outs (alpha: the object's foreground); with
`room`, the object stands on a textured plinth in a textured room (what structure
from motion needs), the photos are JPEGs with sensor noise, some motion-blurred, and
the object's masks are written beside them (``masks/<state>/<name>.png``).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image, ImageDraw

from artgen.augment import AugmentConfig, make_variant
from artgen.cameras import Camera, orbit_camera
from artgen.capture.photos import Photo
from artgen.capture.poses import Posed, write_transforms
from artgen.imageio import encode_png
from artgen.render import get_renderer
from artgen.render.plan import Plan, PlanConfig, View
from artgen.seeding import seed_sequence


@dataclass
class Truth:
    """A rendered capture's truth: normalized cameras by photo name, and the phone's
    frame (``x_phone = scale * rotation @ x + offset``)."""

    cameras: dict[str, Camera]
    scale: float
    rotation: np.ndarray
    offset: np.ndarray
    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))  # of the object's
    radius: float = 0.5           # vertices at the captured states: what photos can show
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))   # those vertices
    blurred: list[str] = field(default_factory=list)      # photos shaken as they were taken

    def to_phone(self, camera: Camera) -> Camera:
        c2w = np.eye(4)
        c2w[:3, :3] = self.rotation @ camera.c2w[:3, :3]
        c2w[:3, 3] = self.scale * self.rotation @ camera.c2w[:3, 3] + self.offset
        return Camera(c2w, camera.fx, camera.fy, camera.cx, camera.cy, camera.width,
                      camera.height)


def hand_held(rng: np.random.Generator, n: int, size: int, fov: float) -> list[Camera]:
    """`n` cameras all round (azimuth -160..160 degrees, spread, jittered), 15-50
    degrees up, 1.4-2.2 away, rolled up to 8 degrees, one phone's `fov` (degrees)."""
    out = []
    for azim in np.linspace(-160, 160, n) + rng.uniform(-8, 8, n):
        cam = orbit_camera(azim, rng.uniform(15, 50), rng.uniform(1.4, 2.2), fov, size,
                           size)
        roll = np.radians(rng.uniform(-8, 8))
        spin = np.array([[np.cos(roll), -np.sin(roll), 0], [np.sin(roll), np.cos(roll), 0],
                         [0, 0, 1.0]])
        c2w = cam.c2w.copy()
        c2w[:3, :3] = c2w[:3, :3] @ spin
        out.append(Camera(c2w, cam.fx, cam.fy, cam.cx, cam.cy, size, size))
    return out


def render_capture(obj, joint: str, out: str | Path, states=(0.0, 1.0), per_state: int = 12,
                   size: int = 256, seed: int = 0, room: bool = False) -> Truth:
    """Photos of `obj`'s `joint` at `states` under `out`/photos/state_{q:.2f}/, its
    ``transforms.json`` (in a phone's frame: a seeded similarity of the object's) at
    `out`/transforms.json, and the truth (returned, and in `out`/truth.json)."""
    out = Path(out)
    rng = np.random.default_rng(seed_sequence(seed, obj.name, joint, "capture"))
    variant = make_variant(obj, joint, 0, seed, AugmentConfig(augment=False))
    own = set(variant.object.links)
    shown = np.concatenate([variant.object.sweep_points(None, held={joint: float(q)})
                            for q in states])
    if room:
        variant = dataclasses.replace(variant, object=in_room(variant.object, rng))
    q_axis = rng.normal(size=(3, 3))
    rotation, _ = np.linalg.qr(q_axis)
    rotation *= np.sign(np.linalg.det(rotation))
    centre = 0.5 * (shown.min(0) + shown.max(0))
    truth = Truth({}, float(rng.uniform(0.5, 3.0)), rotation, rng.uniform(-2, 2, 3), centre,
                  float(np.linalg.norm(shown - centre, axis=1).max()), shown)
    views, names = [], []
    fov = float(rng.uniform(40, 55))
    for q in states:
        for i, cam in enumerate(hand_held(rng, per_state, size, fov)):
            views.append(View(cam, float(q), len(views)))
            names.append(f"state_{q:.2f}/{i:03d}.png")
    with get_renderer("pyrender") as renderer:
        rendered = renderer.render(variant, Plan(views, PlanConfig(views=len(views))))
    mine = np.array([k + 1 for k, n in enumerate(variant.object.links) if n in own])
    posed = []
    for k, (name, view) in enumerate(zip(names, views)):
        fg = np.where(np.isin(rendered.ids[k], mine), 255, 0).astype(np.uint8)
        path = out / "photos" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if room:
            path = path.with_suffix(".jpg")
            photo, shaken = as_photographed(rendered.rgb[k], rng)
            Image.fromarray(photo).save(path, quality=90)
            (out / "masks" / name).parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(fg).save(out / "masks" / name)
            name = str(Path(name).with_suffix(".jpg"))
            truth.blurred += [name] if shaken else []
        else:
            path.write_bytes(encode_png(np.dstack([rendered.rgb[k], fg])))
        truth.cameras[name] = view.camera
        photo = Photo(path, view.q, size, size, None, not room)
        posed.append(Posed(photo, truth.to_phone(view.camera)))
    write_transforms(out / "transforms.json", posed)
    (out / "truth.json").write_text(json.dumps({
        "object": obj.name, "joint": joint, "scale": truth.scale,
        "rotation": rotation.tolist(), "offset": truth.offset.tolist(),
        "sphere": {"centre": centre.tolist(), "radius": truth.radius},
        "blurred": truth.blurred,
        "cameras": {n: c.record() for n, c in truth.cameras.items()}}, indent=1))
    return truth


ROOM_HALF = 4.0           # the room's walls stand this far from the object's centre
PLINTH = 0.7              # the plinth's height under the object
PLINTH_HALF = 0.8


def clutter(rng: np.random.Generator, size: int = 512) -> Image.Image:
    """A texture with detail at every scale (rectangles, discs and noise in random
    colours): what SIFT finds features in, as on a real room's books and posters."""
    base = rng.integers(60, 200, 3)
    noise = rng.normal(0, 18, (size, size, 3))
    image = Image.fromarray(np.clip(base + noise, 0, 255).astype(np.uint8))
    draw = ImageDraw.Draw(image)
    for _ in range(220):
        x, y = rng.integers(0, size, 2)
        w, h = rng.integers(4, size // 6, 2)
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        box = [int(x), int(y), int(x + w), int(y + h)]
        (draw.rectangle if rng.random() < 0.6 else draw.ellipse)(box, fill=colour)
    return image


def _quad(corners: np.ndarray, image: Image.Image) -> trimesh.Trimesh:
    """Two triangles over four corners (counter-clockwise seen from the side they
    face), textured by `image` once across."""
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]])
    material = trimesh.visual.material.SimpleMaterial(image=image, diffuse=[255] * 4)
    return trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3]], process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uv, material=material))


def _box_faces(lo: np.ndarray, hi: np.ndarray, rng, inward: bool) -> list:
    """The six faces of an axis-aligned box as textured quads, facing out (or in)."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    faces = [[[x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]],     # top
             [[x0, y1, z0], [x1, y1, z0], [x1, y0, z0], [x0, y0, z0]],     # bottom
             [[x0, y0, z0], [x1, y0, z0], [x1, y0, z1], [x0, y0, z1]],     # -y
             [[x1, y1, z0], [x0, y1, z0], [x0, y1, z1], [x1, y1, z1]],     # +y
             [[x0, y1, z0], [x0, y0, z0], [x0, y0, z1], [x0, y1, z1]],     # -x
             [[x1, y0, z0], [x1, y1, z0], [x1, y1, z1], [x1, y0, z1]]]     # +x
    return [_quad(np.array(f[::-1] if inward else f, float), clutter(rng)) for f in faces]


def in_room(obj, rng: np.random.Generator):
    """`obj` (normalized) on a textured plinth in a textured room: two links more, fixed
    to its root."""
    from artgen.assets.articulated import ArticulatedObject, Joint, Link, MeshPart
    points = obj.sweep_points(None)
    floor = points[:, 2].min()
    plinth = _box_faces(np.array([-PLINTH_HALF, -PLINTH_HALF, floor - PLINTH]),
                        np.array([PLINTH_HALF, PLINTH_HALF, floor]), rng, inward=False)
    room = _box_faces(np.array([-ROOM_HALF, -ROOM_HALF, floor - PLINTH]),
                      np.array([ROOM_HALF, ROOM_HALF, floor - PLINTH + 2 * ROOM_HALF]), rng,
                      inward=True)
    links = dict(obj.links)
    joints = dict(obj.joints)
    for name, meshes in (("capture_plinth", plinth), ("capture_room", room)):
        links[name] = Link(name, name, [MeshPart(f"{name}_{i}", m) for i, m in enumerate(meshes)])
        joints[name] = Joint(name, "fixed", obj.root, name, np.array([0, 0, 1.0]),
                             np.zeros(3), 0.0, 0.0)
    return ArticulatedObject(obj.name, links, joints, obj.category, obj.source,
                             dict(obj.meta), list(obj.warnings))


def as_photographed(rgb: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, bool]:
    """A render as a phone's photo: sensor noise, and one photo in four blurred by a
    short hand shake (a line kernel at a random angle); and whether it was."""
    import cv2
    out = rgb.astype(np.float32) + rng.normal(0, 3.0, rgb.shape)
    shaken = bool(rng.random() < 0.25)
    if shaken:
        length = int(rng.integers(3, 7))
        kernel = np.zeros((length, length), np.float32)
        kernel[length // 2] = 1.0 / length
        turn = cv2.getRotationMatrix2D(((length - 1) / 2, (length - 1) / 2),
                                       float(rng.uniform(0, 180)), 1.0)
        kernel = cv2.warpAffine(kernel, turn, (length, length))
        out = cv2.filter2D(out, -1, kernel / max(kernel.sum(), 1e-6))
    return np.clip(out, 0, 255).astype(np.uint8), shaken


def umeyama(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) minimising |s R source + t - target|^2 (Umeyama, 1991)."""
    ms, mt = source.mean(0), target.mean(0)
    a, b = source - ms, target - mt
    u, d, vt = np.linalg.svd(b.T @ a / len(source))
    e = np.eye(3)
    e[2, 2] = np.sign(np.linalg.det(u @ vt))
    r = u @ e @ vt
    s = float(np.trace(np.diag(d) @ e) / (a ** 2).sum(1).mean())
    return s, r, mt - s * r @ ms


def score_capture(poses_json: str | Path, truth: Truth) -> dict:
    """A capture's cameras (poses.json, object frame) against the truth after the best
    similarity: rotation error (degrees), camera-centre error (share of the sphere's
    diameter, 1), the share posed; and its object frame in the truth's: up error and
    front error (its X turned about up from the truth's; degrees), the error of its
    sphere's centre and radius (shares of the radius of the object's vertices at the
    captured states)."""
    record = json.loads(Path(poses_json).read_text())
    names = [v["image"] for v in record["views"]]
    got = np.array([np.asarray(v["c2w"]) for v in record["views"]])
    want = np.array([truth.cameras[n].c2w for n in names])
    s, r, t = umeyama(got[:, :3, 3], want[:, :3, 3])
    rot = [np.degrees(np.arccos(np.clip((np.trace(w[:3, :3].T @ r @ g[:3, :3]) - 1) / 2,
                                        -1, 1))) for g, w in zip(got, want)]
    centre = np.linalg.norm(s * got[:, :3, 3] @ r.T + t - want[:, :3, 3], axis=1)
    return {"posed": len(names) / len(truth.cameras),
            "rotation_deg": {"median": float(np.median(rot)), "max": float(np.max(rot))},
            "centre_error": {"median": float(np.median(centre)), "max": float(centre.max())},
            "up_deg": float(np.degrees(np.arccos(np.clip(r[2, 2], -1, 1)))),
            "front_deg": float(np.degrees(abs(np.arctan2(r[1, 0], r[0, 0])))),
            "object_centre_error": float(np.linalg.norm(t - truth.centre) / truth.radius),
            "object_radius_error": float(abs(s * 0.5 - truth.radius) / truth.radius),
            # whether the capture's sphere holds the object (its vertices at its states)
            "holds_object": bool(np.linalg.norm((truth.points - t) @ r, axis=1).max()
                                 <= 1.02 * s * 0.5)}
