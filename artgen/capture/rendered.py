"""Captures made with artgen's own renderer, with their truth: the test captures.

There is no real capture in the repository; :func:`render_capture` makes one of an
object in two joint states, as hand-held photos (cameras all round at varied
distance, height and roll), written as RGBA photos (alpha: the object's foreground)
in state folders, with the truth beside them: every camera in the object's normalized
frame, and the similarity to the "phone's" frame the poses are given in
(``transforms.json``, nerfstudio's convention), so a capture of them can be scored.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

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

    def to_phone(self, camera: Camera) -> Camera:
        c2w = np.eye(4)
        c2w[:3, :3] = self.rotation @ camera.c2w[:3, :3]
        c2w[:3, 3] = self.scale * self.rotation @ camera.c2w[:3, 3] + self.offset
        return Camera(c2w, camera.fx, camera.fy, camera.cx, camera.cy, camera.width,
                      camera.height)


def hand_held(rng: np.random.Generator, n: int, size: int) -> list[Camera]:
    """`n` cameras all round (azimuth -160..160 degrees, spread, jittered), 15-50
    degrees up, 1.4-2.2 away, a 40-55 degree field of view, rolled up to 8 degrees."""
    out = []
    for azim in np.linspace(-160, 160, n) + rng.uniform(-8, 8, n):
        cam = orbit_camera(azim, rng.uniform(15, 50), rng.uniform(1.4, 2.2),
                           rng.uniform(40, 55), size, size)
        roll = np.radians(rng.uniform(-8, 8))
        spin = np.array([[np.cos(roll), -np.sin(roll), 0], [np.sin(roll), np.cos(roll), 0],
                         [0, 0, 1.0]])
        c2w = cam.c2w.copy()
        c2w[:3, :3] = c2w[:3, :3] @ spin
        out.append(Camera(c2w, cam.fx, cam.fy, cam.cx, cam.cy, size, size))
    return out


def render_capture(obj, joint: str, out: str | Path, states=(0.0, 1.0), per_state: int = 12,
                   size: int = 256, seed: int = 0) -> Truth:
    """Photos of `obj`'s `joint` at `states` under `out`/photos/state_{q:.2f}/, its
    ``transforms.json`` (in a phone's frame: a seeded similarity of the object's) at
    `out`/transforms.json, and the truth (returned, and in `out`/truth.json)."""
    out = Path(out)
    rng = np.random.default_rng(seed_sequence(seed, obj.name, joint, "capture"))
    variant = make_variant(obj, joint, 0, seed, AugmentConfig(augment=False))
    q_axis = rng.normal(size=(3, 3))
    rotation, _ = np.linalg.qr(q_axis)
    rotation *= np.sign(np.linalg.det(rotation))
    shown = np.concatenate([variant.object.sweep_points(None, held={joint: float(q)})
                            for q in states])
    centre = 0.5 * (shown.min(0) + shown.max(0))
    truth = Truth({}, float(rng.uniform(0.5, 3.0)), rotation, rng.uniform(-2, 2, 3), centre,
                  float(np.linalg.norm(shown - centre, axis=1).max()))
    views, names = [], []
    for q in states:
        for i, cam in enumerate(hand_held(rng, per_state, size)):
            views.append(View(cam, float(q), len(views)))
            names.append(f"state_{q:.2f}/{i:03d}.png")
    with get_renderer("pyrender") as renderer:
        rendered = renderer.render(variant, Plan(views, PlanConfig(views=len(views))))
    posed = []
    for k, (name, view) in enumerate(zip(names, views)):
        path = out / "photos" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(encode_png(np.dstack([rendered.rgb[k], rendered.fg[k]])))
        truth.cameras[name] = view.camera
        photo = Photo(path, view.q, size, size, None, True)
        posed.append(Posed(photo, truth.to_phone(view.camera)))
    write_transforms(out / "transforms.json", posed)
    (out / "truth.json").write_text(json.dumps({
        "object": obj.name, "joint": joint, "scale": truth.scale,
        "rotation": rotation.tolist(), "offset": truth.offset.tolist(),
        "sphere": {"centre": centre.tolist(), "radius": truth.radius},
        "cameras": {n: c.record() for n, c in truth.cameras.items()}}, indent=1))
    return truth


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
    diameter, 1), the share posed; and its object frame in the truth's: up error
    (degrees), the error of its sphere's centre and radius (shares of the radius of
    the object's vertices at the captured states)."""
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
            "object_centre_error": float(np.linalg.norm(t - truth.centre) / truth.radius),
            "object_radius_error": float(abs(s * 0.5 - truth.radius) / truth.radius)}
