"""`artgen capture`: photos of an object in two states -> a capture folder.

The steps: read the photos (:mod:`photos`), pose them (:mod:`poses`, or structure from
motion), mask them (:mod:`masks`), find the object's frame (:mod:`frame`), choose and
cut the model's inputs (:mod:`inputs`), write the folder. The folder::

    CAPTURE/cameras.json      the 3 + 3 inputs, as `artgen larm infer --images` reads
    CAPTURE/images/           those inputs, square, on white
    CAPTURE/poses.json        every posed photo (its name, c2w, fxfycxcy, q, size, its
                              reprojection error, sharpness and mask agreement) in the
                              object frame, the photos not posed, the object's sphere,
                              the similarity from the photos' frame, the warnings
    CAPTURE/points.ply        the object's points from structure from motion (those its
                              masks hold), in the object frame, coloured
    CAPTURE/report.html       the report a person reads (:mod:`report`), its pictures in
                              CAPTURE/report/
    CAPTURE/larm/             with `larm`: LARM's custom-inference layout
                              (meta_{q:.2f}.json, color_{q:.2f}_in_{i:02d}.png)

is written into a temporary folder beside it and renamed whole: a failed capture
leaves nothing, and `out` must be new or empty.
"""
from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from artgen.capture.checks import (
    PhotoCheck,
    check_photos,
    points_in_masks,
    warnings_of,
)
from artgen.capture.frame import ObjectFrame, object_frame
from artgen.capture.inputs import Input, choose, recentred, shared_focal, undistorted
from artgen.capture.masks import auto_masks, masks_for
from artgen.capture.photos import read_photos
from artgen.capture.poses import Poses, Posed, from_colmap, from_transforms
from artgen.capture.report import write_report
from artgen.capture.scene import POINTS, POSES
from artgen.contract import OBJECT_RADIUS
from artgen.errors import DataError, UsageError
from artgen.imageio import encode_png
from artgen.shards.export import larm_meta

INPUTS = 3                # views per state, as LARM takes them
SIZE = 512                # the released model's


@dataclass
class Capture:
    """What `make_capture` wrote, and what a person should know of it."""

    out: Path
    poses: Poses
    frame: ObjectFrame
    inputs: list[Input]
    checks: list[PhotoCheck] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> str:
        states = sorted({p.photo.q for p in self.poses.posed} |
                        {p.q for p in self.poses.unposed})
        lines = [f"{self.out}: {len(self.poses.posed)} photos posed by "
                 f"{self.poses.source}, {len(self.poses.unposed)} not"]
        for q in states:
            posed = len(self.poses.of_state(q))
            missing = [p.name for p in self.poses.unposed if p.q == q]
            lines.append(f"  state {q:.2f}: {posed} posed" + (
                f"; not posed: {', '.join(missing[:5])}" + (" ..." if len(missing) > 5 else "")
                if missing else ""))
        lines.append(f"  object frame: up from the {self.frame.up_from}, radius "
                     f"{self.frame.radius:.3g} photo units (scale {self.frame.scale:.4g})")
        lines.append(f"  report: {self.out / 'report.html'}")
        return "\n".join(lines + [f"  warning: {w}" for w in self.warnings])


def load_poses(photos, poses: str | Path | None, seed: int = 0) -> Poses:
    """The capture's poses: a transforms.json, a COLMAP model folder, or SfM (None)."""
    if poses is None:
        from artgen.capture.sfm import structure_from_motion
        return structure_from_motion(photos, seed=seed)
    poses = Path(poses)
    if poses.is_file():
        return from_transforms(poses, photos)
    if poses.is_dir():
        return from_colmap(poses, photos)
    raise DataError(f"{poses}: no such transforms.json or COLMAP model folder")


def make_capture(photos_dir: str | Path, out: str | Path, poses: str | Path | None = None,
                 mask: str = "alpha", size: int = SIZE, inputs: int = INPUTS,
                 chosen: list[str] | None = None, larm: bool = False,
                 seed: int = 0) -> Capture:
    """The capture folder `out` of the photos under `photos_dir` (see the module
    docstring); `chosen` names the input photos instead of K-means."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"{out}: exists and is not an empty folder")
    photos = read_photos(photos_dir)
    found = load_poses(photos, poses, seed)
    states = sorted({p.q for p in photos})
    for q in states:
        if len(found.of_state(q)) < inputs:
            raise DataError(f"state {q:.2f}: {len(found.of_state(q))} photos posed, the "
                            f"model takes {inputs}")
    masks = dict(zip([p.photo.name for p in found.posed], _masks(found, mask, seed)))
    frame = object_frame([([p.camera for p in found.of_state(q)],
                           [masks[p.photo.name] for p in found.of_state(q)]) for q in states],
                         found.points, seed)
    checks = check_photos(found, masks)
    blurred = {c.name for c in checks if c.blurred}
    picked = _pick(found, frame, states, inputs, chosen, blurred, seed)
    focal = shared_focal([frame.camera(p.camera) for p in picked], size)
    views = [_input(p, masks[p.photo.name], frame, focal, size) for p in picked]
    held = points_in_masks(found, masks)
    warnings = warnings_of(checks, found, inputs) + _outside(views) + \
        _leaving(frame, found.points[held])
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        _write(tmp, Path(photos_dir), found, frame, views, checks, warnings, held, larm)
        write_report(tmp, found, masks, checks, {v.name for v in views}, warnings, out)
        if out.exists():
            out.rmdir()
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return Capture(out, found, frame, views, checks, warnings)


def _masks(found: Poses, how: str, seed: int) -> list[np.ndarray]:
    """Every posed photo's mask: from its alpha, a folder, or GrabCut ("auto")."""
    if how != "auto":
        return masks_for([p.photo for p in found.posed], how)
    if not len(found.points):
        raise DataError(f"--mask auto needs the scene's points, which {found.source} does "
                        "not give (let structure from motion pose the photos, or give masks)")
    return auto_masks(found, seed)


def _pick(found: Poses, frame: ObjectFrame, states: list[float], inputs: int,
          chosen: list[str] | None, blurred: set[str], seed: int) -> list[Posed]:
    """The inputs: `chosen`, else K-means over each state's sharp photos' cameras (all
    its photos when fewer than `inputs` are sharp)."""
    if chosen:
        by_name = {p.photo.name: p for p in found.posed}
        missing = [n for n in chosen if n not in by_name]
        if missing:
            raise UsageError(f"--inputs: {', '.join(missing)} not among the posed photos "
                             f"(names are state folder/file: {next(iter(by_name))})")
        picked = [by_name[n] for n in chosen]
        for q in states:
            if sum(p.photo.q == q for p in picked) != inputs:
                raise UsageError(f"--inputs: {inputs} photos of each state are needed "
                                 f"(state {q:.2f} has "
                                 f"{sum(p.photo.q == q for p in picked)})")
        return picked
    picked = []
    for q in states:
        group = [p for p in found.of_state(q) if p.photo.name not in blurred]
        group = group if len(group) >= inputs else found.of_state(q)
        centres = np.array([frame.camera(p.camera).c2w[:3, 3] for p in group])
        picked += [group[i] for i in sorted(choose(centres, inputs, seed))]
    return picked


def _input(posed: Posed, mask: np.ndarray, frame: ObjectFrame, focal: float,
           size: int) -> Input:
    camera = frame.camera(posed.camera)
    rgb = undistorted(np.asarray(posed.photo.image().convert("RGB")), camera,
                      posed.distortion)
    mask = undistorted(mask.astype(np.uint8), camera, posed.distortion) > 0
    rgb, mask, cam = recentred(rgb, mask, camera, focal, size)
    return Input(posed.photo.name, posed.photo.q, cam, rgb, mask)


def _outside(views: list[Input]) -> list[str]:
    """Warnings for inputs whose object touches the square's edge (it leaves the sphere)."""
    out = []
    for v in views:
        edge = np.concatenate([v.mask[0], v.mask[-1], v.mask[:, 0], v.mask[:, -1]])
        if edge.mean() > 0.01:
            out.append(f"{v.name}: the object reaches the edge of its input (it leaves the "
                       f"{OBJECT_RADIUS} sphere, or its mask holds more than the object)")
    return out


SPHERE_SLACK = 0.02       # of the radius: object points beyond it leave the sphere
LEAVING = 0.02            # share of the object's points outside the sphere: a warning


def _leaving(frame: ObjectFrame, points: np.ndarray) -> list[str]:
    """A warning when the object's points (those its masks hold) leave its sphere."""
    if not len(points):
        return []
    outside = np.linalg.norm(points - frame.centre, axis=1) > frame.radius * (1 + SPHERE_SLACK)
    if outside.mean() <= LEAVING:
        return []
    return [f"{outside.mean():.0%} of the object's {len(points)} points lie outside its "
            f"sphere (the masks miss part of the object, or hold another thing)"]


def _image_name(v: Input, k: int) -> str:
    return f"images/{v.q:.2f}_{k}.png"


def _write(tmp: Path, photos_dir: Path, found: Poses, frame: ObjectFrame,
           views: list[Input], checks: list[PhotoCheck], warnings: list[str],
           held: np.ndarray, larm: bool) -> None:
    import trimesh
    (tmp / "images").mkdir(parents=True)
    cameras = []
    for k, v in enumerate(views):
        (tmp / _image_name(v, k)).write_bytes(encode_png(v.rgb))
        cameras.append({"image": _image_name(v, k), "photo": v.name,
                        "c2w": v.camera.c2w.tolist(), "fxfycxcy": v.camera.fxfycxcy,
                        "q": v.q})
    (tmp / "cameras.json").write_text(json.dumps({"views": cameras}, indent=1))
    photos = []
    for p, check in zip(found.posed, checks):
        cam = frame.camera(p.camera)
        photos.append({"image": p.photo.name, "c2w": cam.c2w.tolist(),
                       "fxfycxcy": cam.fxfycxcy, "q": p.photo.q, "width": cam.width,
                       "height": cam.height, "distortion": list(p.distortion),
                       "input": any(v.name == p.photo.name for v in views),
                       "reprojection_px": p.reprojection_px, "sharpness": check.sharpness,
                       "blurred": check.blurred, "mask_agreement": check.mask_agreement})
    (tmp / POSES).write_text(json.dumps({
        "source": found.source, "metric": found.metric, "photos": str(photos_dir.resolve()),
        "reprojection_px": found.reprojection_px, "views": photos,
        "unposed": [p.name for p in found.unposed],
        "object_sphere": {"centre": frame.centre.tolist(), "radius": frame.radius},
        "photos_frame": frame.record(), "warnings": warnings}, indent=1))
    if held.any():
        xyz = found.points[held] @ frame.similarity[:3, :3].T + frame.similarity[:3, 3]
        trimesh.PointCloud(xyz, colors=found.colours[held]).export(tmp / POINTS,
                                                                   file_type="ply")
    if larm:
        _write_larm(tmp / "larm", views)


def _write_larm(folder: Path, views: list[Input]) -> None:
    """LARM's custom-inference layout of the inputs (RGBA, alpha = the mask)."""
    folder.mkdir()
    for q in sorted({v.q for v in views}):
        mine = [v for v in views if v.q == q]
        for i, v in enumerate(mine):
            rgba = np.dstack([v.rgb, np.where(v.mask, 255, 0).astype(np.uint8)])
            Image.fromarray(rgba).save(folder / f"color_{q:.2f}_in_{i:02d}.png")
        (folder / f"meta_{q:.2f}.json").write_text(json.dumps(
            larm_meta(q, [v.camera for v in mine], resolution=mine[0].camera.width),
            indent=1))
