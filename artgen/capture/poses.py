"""A capture's camera poses, from one of three sources, in the photos' own frame.

- **transforms.json** in the nerfstudio convention, as phone capture apps (Polycam,
  Record3D, KIRI) and nerfstudio's own tools write it: ``frames[].file_path`` and
  ``transform_matrix`` (c2w, OpenGL camera axes), intrinsics ``fl_x, fl_y, cx, cy, w,
  h`` at the top or per frame (or ``camera_angle_x``, instant-ngp's), distortion
  ``k1 k2 p1 p2`` (``camera_model`` OPENCV) or none (PINHOLE).
- **A COLMAP sparse model** the user has (a folder of ``cameras``, ``images``,
  ``points3D``, .bin or .txt), read by pycolmap.
- **Structure from motion** over the photos of every state together
  (:mod:`artgen.capture.sfm`).

Each gives :class:`Poses`: every photo it poses as a :class:`Posed` (an OpenCV camera at
the photo's size and its distortion), the photos it does not, and the scene's points
where it has them. A frame naming no photo, a matrix that is not a rigid motion, a
camera of another size than its photo: a DataError naming the file and the frame.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from artgen.cameras import CV_TO_GL, Camera
from artgen.capture.photos import Photo
from artgen.errors import DataError
from artgen.files import parse_json

#: OpenCV distortion (k1, k2, p1, p2); all zero: a pinhole
NO_DISTORTION = (0.0, 0.0, 0.0, 0.0)


@dataclass
class Posed:
    """A photo with its camera (OpenCV axes, in the poses' frame, at its size)."""

    photo: Photo
    camera: Camera
    distortion: tuple[float, float, float, float] = NO_DISTORTION
    reprojection_px: float | None = None     # its points' mean reprojection error


@dataclass
class Poses:
    """What a source poses of a capture's photos."""

    posed: list[Posed]
    unposed: list[Photo]
    source: str                              # transforms.json | colmap | sfm
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    colours: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.uint8))
    reprojection_px: float | None = None     # the mean reprojection error, where known
    metric: bool = False                     # whether its units are metres
    seconds: dict[str, float] = field(default_factory=dict)   # its steps' wall time

    def of_state(self, q: float) -> list[Posed]:
        return [p for p in self.posed if p.photo.q == q]


def match_photo(path: str, photos: list[Photo], where: str) -> Photo:
    """The photo a source's file path names: the one whose state folder and name end
    the path, else the only one of that file name."""
    path = path.replace("\\", "/")
    for photo in photos:
        if path == photo.name or path.endswith("/" + photo.name):
            return photo
    named = [p for p in photos if p.path.name == path.rsplit("/", 1)[-1]]
    if len(named) == 1:
        return named[0]
    if named:
        raise DataError(f"{where}: '{path}' could be any of {', '.join(p.name for p in named)}"
                        " (give the state folder in the path)")
    raise DataError(f"{where}: '{path}' is none of the capture's photos")


def rigid(matrix, where: str) -> np.ndarray:
    """A 4x4 rigid motion from a list (a 3x4 is completed); else a DataError."""
    try:
        m = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{where}: not a matrix of numbers") from None
    if m.shape == (3, 4):
        m = np.vstack([m, [0, 0, 0, 1]])
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise DataError(f"{where}: expected a 4x4 (or 3x4) matrix, got shape {m.shape}")
    r = m[:3, :3]
    if not (np.allclose(r @ r.T, np.eye(3), atol=1e-4) and np.linalg.det(r) > 0
            and np.allclose(m[3], [0, 0, 0, 1])):
        raise DataError(f"{where}: not a rigid motion (rotation part not orthonormal, or a "
                        "scaled or mirrored matrix: is it a c2w in this convention?)")
    return m


def from_transforms(path: str | Path, photos: list[Photo]) -> Poses:
    """Poses from a nerfstudio ``transforms.json`` (see the module docstring)."""
    path = Path(path)
    record = parse_json(path.read_bytes(), str(path))
    frames = record.get("frames") if isinstance(record, dict) else None
    if not isinstance(frames, list) or not frames:
        raise DataError(f"{path}: no 'frames' (a nerfstudio transforms.json lists them)")
    posed, taken = [], {}
    for i, frame in enumerate(frames):
        where = f"{path}: frames[{i}]"
        if not isinstance(frame, dict) or "file_path" not in frame \
                or "transform_matrix" not in frame:
            raise DataError(f"{where}: needs 'file_path' and 'transform_matrix'")
        photo = match_photo(str(frame["file_path"]), photos, where)
        if photo.name in taken:
            raise DataError(f"{where}: {photo.name} is also frames[{taken[photo.name]}]")
        taken[photo.name] = i
        c2w = rigid(frame["transform_matrix"], where) @ CV_TO_GL     # OpenGL -> OpenCV
        camera, distortion = _intrinsics({**record, **frame}, photo, where)
        posed.append(Posed(photo, Camera(c2w, *camera), distortion))
    unposed = [p for p in photos if p.name not in taken]
    return Poses(posed, unposed, "transforms.json")


def _intrinsics(spec: dict, photo: Photo, where: str):
    """((fx, fy, cx, cy, width, height) at the photo's size, distortion)."""
    try:
        w = float(spec.get("w", photo.width))
        h = float(spec.get("h", photo.height))
        if "fl_x" in spec:
            fx = float(spec["fl_x"])
            fy = float(spec.get("fl_y", fx))
        elif "camera_angle_x" in spec:
            fx = fy = 0.5 * w / math.tan(0.5 * float(spec["camera_angle_x"]))
        else:
            raise DataError(f"{where}: no focal length (fl_x, or camera_angle_x)")
        cx, cy = float(spec.get("cx", w / 2)), float(spec.get("cy", h / 2))
        distortion = tuple(float(spec.get(k, 0.0)) for k in ("k1", "k2", "p1", "p2"))
    except (TypeError, ValueError) as exc:
        raise DataError(f"{where}: intrinsics are not numbers ({exc})") from None
    model = spec.get("camera_model", "OPENCV")
    if model not in ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE"):
        raise DataError(f"{where}: camera_model {model!r}; artgen takes OPENCV and PINHOLE "
                        "(undistort fisheye photos first)")
    if abs(w / h - photo.width / photo.height) > 0.01:
        raise DataError(f"{where}: the camera is {w:g}x{h:g} but {photo.name} is "
                        f"{photo.width}x{photo.height} (another aspect: rotated?)")
    sx, sy = photo.width / w, photo.height / h
    return (fx * sx, fy * sy, cx * sx, cy * sy, photo.width, photo.height), distortion


def from_colmap(folder: str | Path, photos: list[Photo]) -> Poses:
    """Poses from a COLMAP sparse model folder (read by pycolmap)."""
    import pycolmap
    folder = Path(folder)
    try:
        model = pycolmap.Reconstruction(str(folder))
    except Exception as exc:           # pycolmap raises its own errors for unreadable files
        raise DataError(f"{folder}: not a COLMAP sparse model ({exc})") from None
    return colmap_poses(model, photos, f"{folder}", "colmap")


def colmap_poses(model, photos: list[Photo], where: str, source: str,
                 names: dict[str, Photo] | None = None) -> Poses:
    """:class:`Poses` of a pycolmap Reconstruction, its images matched to the photos
    by name (or by `names`, image name -> photo)."""
    posed, taken = [], set()
    for image in sorted(model.images.values(), key=lambda im: im.name):
        if not image.has_pose:
            continue
        photo = names[image.name] if names is not None else \
            match_photo(image.name, photos, f"{where}: image {image.name}")
        camera = model.cameras[image.camera_id]
        if (camera.width, camera.height) != (photo.width, photo.height):
            raise DataError(f"{where}: image {image.name} has a {camera.width}x"
                            f"{camera.height} camera but the photo is {photo.width}x"
                            f"{photo.height} (as oriented by its EXIF tag)")
        w2c = np.eye(4)
        w2c[:3] = image.cam_from_world().matrix()
        fx, fy, cx, cy, distortion = _colmap_intrinsics(camera, where)
        c2w = np.linalg.inv(w2c)
        posed.append(Posed(photo, Camera(c2w, fx, fy, cx, cy, photo.width, photo.height),
                           distortion, _image_error(model, image)))
        taken.add(photo.name)
    found = list(model.points3D.values())
    points = np.array([p.xyz for p in found]).reshape(-1, 3)
    colours = np.array([p.color for p in found], np.uint8).reshape(-1, 3)
    errors = [p.error for p in found]
    return Poses(posed, [p for p in photos if p.name not in taken], source, points,
                 colours, float(np.mean(errors)) if errors else None)


def _image_error(model, image) -> float | None:
    """The mean distance in pixels between an image's keypoints and its 3D points'
    projections (None: it sees none)."""
    errors = []
    for point in image.get_observation_points2D():
        xy = image.project_point(model.points3D[point.point3D_id].xyz)
        if xy is not None:
            errors.append(float(np.linalg.norm(np.asarray(xy) - np.asarray(point.xy))))
    return float(np.mean(errors)) if errors else None


def _colmap_intrinsics(camera, where: str):
    """(fx, fy, cx, cy, OpenCV distortion) of a COLMAP camera model."""
    model, p = camera.model_name, list(camera.params)
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        f, cx, cy = p[:3]
        k = (p[3] if len(p) > 3 else 0.0, p[4] if model == "RADIAL" else 0.0, 0.0, 0.0)
        return f, f, cx, cy, k
    if model in ("PINHOLE", "OPENCV"):
        fx, fy, cx, cy = p[:4]
        return fx, fy, cx, cy, tuple(p[4:8]) if model == "OPENCV" else NO_DISTORTION
    raise DataError(f"{where}: camera model {model}; artgen takes the pinhole and radial "
                    "models (SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV)")


def write_transforms(path: str | Path, posed: list[Posed]) -> None:
    """A nerfstudio transforms.json of `posed` (per-frame intrinsics), as the apps
    write one: what `from_transforms` reads back."""
    frames = [{"file_path": p.photo.name,
               "transform_matrix": (p.camera.c2w @ CV_TO_GL).tolist(),
               "fl_x": p.camera.fx, "fl_y": p.camera.fy, "cx": p.camera.cx,
               "cy": p.camera.cy, "w": p.camera.width, "h": p.camera.height,
               **dict(zip(("k1", "k2", "p1", "p2"), p.distortion))} for p in posed]
    Path(path).write_text(json.dumps({"camera_model": "OPENCV", "frames": frames}, indent=1))
