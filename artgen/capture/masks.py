"""A capture's masks: the object's pixels in each photo, from its alpha or from files.

``alpha``: the photo's own alpha channel (a cut-out, as capture apps and renders
write); a folder: per photo a mask file of the same size, found as
``DIR/<state folder>/<photo stem>.png`` or ``DIR/<photo stem>.png`` (white or any
non-zero value is the object). A mask of another size than its photo, a photo with
no mask, a mask with no object pixel: a DataError naming the file.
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
