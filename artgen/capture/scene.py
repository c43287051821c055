"""A capture folder as the viewer's scene: every posed photo as a camera (its photo on
the frustum where the photos are still where the capture found them), the object's
points from structure from motion (``points.ply``, in the object frame) at every state,
those outside the object's sphere flagged, as `artgen view` and the report draw it."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageOps

from artgen.cameras import Camera
from artgen.contract import OBJECT_RADIUS
from artgen.errors import DataError
from artgen.files import parse_json
from artgen.view.glyphs import SPHERE_TOL, CameraGlyph, Cloud, SampleScene

POSES, POINTS = "poses.json", "points.ply"
THUMB = 160               # pixels of a frustum's photo, its longer side


def is_capture(folder: Path) -> bool:
    return (folder / POSES).is_file() and (folder / "cameras.json").is_file()


def read_points(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """((N, 3) float, (N, 3) uint8) of the capture's points.ply (empty without)."""
    import trimesh
    path = folder / POINTS
    if not path.is_file():
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    cloud = trimesh.load(path, file_type="ply")
    colours = getattr(cloud, "colors", None)
    colours = np.full((len(cloud.vertices), 3), 128, np.uint8) if colours is None or \
        not len(colours) else np.asarray(colours)[:, :3]
    return np.asarray(cloud.vertices, float), colours.astype(np.uint8)


def _thumb(path: Path, size: tuple[int, int]) -> np.ndarray:
    """The photo at `path` small (a grey tile where it is gone)."""
    scale = THUMB / max(size)
    small = (max(1, round(size[0] * scale)), max(1, round(size[1] * scale)))
    try:
        with Image.open(path) as im:
            return np.asarray(ImageOps.exif_transpose(im).convert("RGB").resize(small))
    except OSError:
        return np.full((small[1], small[0], 3), 160, np.uint8)


def capture_scene(folder: str | Path) -> SampleScene:
    """The scene of capture folder `folder` (see the module docstring)."""
    folder = Path(folder)
    record = parse_json((folder / POSES).read_bytes(), str(folder / POSES))
    if not isinstance(record, dict) or not isinstance(record.get("views"), list):
        raise DataError(f"{folder / POSES}: not a capture's poses (no 'views')")
    photos = Path(record.get("photos", folder))
    cameras = []
    for i, view in enumerate(record["views"]):
        cam = Camera.from_record(view)
        cameras.append(CameraGlyph(i, cam, float(view["q"]),
                                   _thumb(photos / view["image"], (cam.width, cam.height)),
                                   1))
    xyz, rgb = read_points(folder)
    states = sorted({c.q for c in cameras})
    n = len(xyz)
    outside = np.linalg.norm(xyz, axis=1) > OBJECT_RADIUS * (1 + SPHERE_TOL)
    cloud = Cloud(np.tile(xyz, (len(states), 1)).astype(np.float32),
                  np.tile(rgb, (len(states), 1)), np.zeros(n * len(states), bool),
                  np.full(n * len(states), -1),
                  np.repeat(np.asarray(states, np.float32), n), np.tile(outside, len(states)))
    return SampleScene(folder.name, cameras, cloud, None, sphere=True)


class CaptureScenes:
    """A capture folder as the viewer's one sample."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def labels(self) -> dict[str, str]:
        return {self.folder.name: self.folder.name}

    def scene(self, key: str, stride: int = 1) -> SampleScene:
        return capture_scene(self.folder)
