"""A capture's masks: the object's pixels in each photo, from its alpha or from files.

``alpha``: the photo's own alpha channel (a cut-out, as capture apps and renders
write); a folder: per photo a mask file of the same size, found as
``DIR/<state folder>/<photo stem>.png`` or ``DIR/<photo stem>.png`` (white or any
non-zero value is the object); ``auto``: OpenCV's GrabCut in each photo, seeded by
the object's points (:func:`auto_masks`). A mask of another size than its photo, a
photo with no mask, a mask with no object pixel: a DataError naming the file.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageOps

from artgen.capture.photos import Photo
from artgen.errors import DataError

MASK_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def alpha_mask(photo: Photo) -> np.ndarray:
    """(H, W) bool: the photo's alpha above half."""
    if not photo.alpha:
        raise DataError(f"{photo.path}: no alpha channel (give --mask DIR)")
    return _checked(np.asarray(photo.image())[..., 3] >= 128, photo.path)


def mask_file(folder: Path, photo: Photo) -> Path:
    """The mask file of `photo` in `folder` (see the module docstring)."""
    stem = photo.path.stem
    for where in (folder / photo.path.parent.name, folder):
        for suffix in MASK_SUFFIXES:
            if (where / (stem + suffix)).is_file():
                return where / (stem + suffix)
    raise DataError(f"{folder}: no mask for {photo.name} (looked for "
                    f"{photo.path.parent.name}/{stem}.png and {stem}.png)")


def file_mask(folder: str | Path, photo: Photo) -> np.ndarray:
    """(H, W) bool: the photo's mask file, oriented as its photo."""
    path = mask_file(Path(folder), photo)
    try:
        with Image.open(path) as im:
            mask = np.asarray(ImageOps.exif_transpose(im).convert("L")) > 0
    except OSError as exc:
        raise DataError(f"{path}: not an image ({exc})") from None
    if mask.shape != (photo.height, photo.width):
        raise DataError(f"{path}: {mask.shape[1]}x{mask.shape[0]}, but {photo.name} is "
                        f"{photo.width}x{photo.height}")
    return _checked(mask, path)


def _checked(mask: np.ndarray, path: Path) -> np.ndarray:
    if not mask.any():
        raise DataError(f"{path}: the mask holds no object pixel")
    return mask


def masks_for(photos: list[Photo], how: str) -> list[np.ndarray]:
    """Every photo's mask: `how` is "alpha" or a folder of mask files."""
    if how == "alpha":
        return [alpha_mask(p) for p in photos]
    folder = Path(how)
    if not folder.is_dir():
        raise DataError(f"{folder}: no such folder of masks")
    return [file_mask(folder, p) for p in photos]


SEED_RADIUS = 0.01        # of the photo's diagonal: the disc a projected point seeds
GRABCUT_ITERATIONS = 5


def auto_mask(photo: Photo, camera, points: np.ndarray, sphere: tuple[np.ndarray, float]
              ) -> np.ndarray:
    """(H, W) bool: GrabCut's foreground in `photo`, seeded by the object's `points`
    (probably the object where they project, and in their hull) and its `sphere`
    (centre, radius: surely background outside it)."""
    import cv2
    image = np.asarray(photo.image().convert("RGB"))[..., ::-1].copy()     # BGR
    h, w = image.shape[:2]
    seeds = np.full((h, w), cv2.GC_PR_BGD, np.uint8)
    centre, radius = sphere
    (u, v), z = (x[0] for x in camera.project(centre[None]))
    if z <= radius:
        raise DataError(f"{photo.path}: the camera is inside the object's sphere")
    reach = camera.fy * radius / np.sqrt(z * z - radius * radius)
    outside = np.ones((h, w), np.uint8)
    cv2.circle(outside, (int(round(u)), int(round(v))), int(np.ceil(reach)), 0, -1)
    seeds[outside > 0] = cv2.GC_BGD
    uv, depth = camera.project(points)
    shown = uv[(depth > 0) & np.all((uv >= 0) & (uv < [w, h]), axis=1)].astype(np.int32)
    if len(shown) >= 3:
        hull = cv2.convexHull(shown)
        inner = np.zeros((h, w), np.uint8)
        cv2.fillConvexPoly(inner, hull, 1)
        seeds[(inner > 0) & (outside == 0)] = cv2.GC_PR_FGD
        dot = max(1, int(SEED_RADIUS * np.hypot(w, h)))
        for x, y in shown:
            cv2.circle(seeds, (int(x), int(y)), dot, cv2.GC_FGD, -1)
    background, foreground = np.zeros((1, 65)), np.zeros((1, 65))
    cv2.grabCut(image, seeds, None, background, foreground, GRABCUT_ITERATIONS,
                cv2.GC_INIT_WITH_MASK)
    return _checked((seeds == cv2.GC_FGD) | (seeds == cv2.GC_PR_FGD), photo.path)
