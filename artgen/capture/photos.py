"""A capture's photos: a folder per joint state, read as a phone wrote them.

``PHOTOS/state_0.00/``, ``PHOTOS/state_1.00/`` (or ``q0/``, ``q1/``): the number in the
folder's name is the state q in [0, 1]; two states at least. Every file of a state
folder must be an image Pillow reads; EXIF orientation is applied (a phone stores a
portrait photo as a landscape one with a tag), and the EXIF focal length in 35 mm
terms, where the photo has one, is kept as the prior of its intrinsics. One image size
for every photo (after orientation), no photo twice: the problems are named, file by
file, before anything is computed.
"""
from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from artgen.errors import DataError

STATE_FOLDER = re.compile(r"^(?:state_|q)(\d+(?:\.\d+)?)$")
FULL_FRAME_DIAGONAL = 43.27     # mm: the 35 mm film frame the EXIF equivalent refers to


@dataclass
class Photo:
    """One photo of one state, oriented as a person sees it."""

    path: Path
    q: float
    width: int
    height: int
    focal_35mm: float | None      # EXIF FocalLengthIn35mmFilm, mm
    alpha: bool                   # whether it carries an alpha channel (a mask)

    @property
    def name(self) -> str:
        """The name a capture lists it by: its state folder and file name."""
        return f"{self.path.parent.name}/{self.path.name}"

    def image(self) -> Image.Image:
        """The photo, oriented, RGB or RGBA."""
        with Image.open(self.path) as im:
            im = ImageOps.exif_transpose(im)
            return im.convert("RGBA" if self.alpha else "RGB")

    def focal_prior(self) -> float | None:
        """fx = fy in pixels from the 35 mm equivalent focal length (None: no EXIF)."""
        if not self.focal_35mm:
            return None
        return self.focal_35mm / FULL_FRAME_DIAGONAL * float(np.hypot(self.width,
                                                                      self.height))


def state_of(folder: Path) -> float | None:
    """The q a folder's name gives (None: not a state folder)."""
    found = STATE_FOLDER.match(folder.name)
    return float(found[1]) if found else None


def read_photos(root: str | Path) -> list[Photo]:
    """Every photo under `root`'s state folders, sorted by state then name; a
    DataError naming each file (or folder) that is wrong."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: not a folder of state folders (state_0.00/, state_1.00/)")
    states = {}
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        q = state_of(folder)
        if q is None:
            continue
        if not 0.0 <= q <= 1.0:
            raise DataError(f"{folder}: state {q:g} outside [0, 1]")
        if q in states:
            raise DataError(f"{folder}: state {q:g} is also {states[q]}")
        states[q] = folder
    if len(states) < 2:
        raise DataError(f"{root}: {len(states)} state folders; a capture needs two at "
                        "least, named by their q (state_0.00/ and state_1.00/, or q0/ q1/)")
    photos, problems, seen = [], [], {}
    for q, folder in sorted(states.items()):
        files = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
        if not files:
            problems.append(f"{folder}: no photos")
        for path in files:
            try:
                photo = _read(path, q)
            except (UnidentifiedImageError, OSError, ValueError) as exc:
                problems.append(f"{path}: not an image Pillow reads ({type(exc).__name__})")
                continue
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
            if digest in seen:
                problems.append(f"{path}: the same file as {seen[digest]}")
                continue
            seen[digest] = path
            photos.append(photo)
    sizes = {(p.width, p.height) for p in photos}
    if len(sizes) > 1:
        common = max(sizes, key=lambda s: sum((p.width, p.height) == s for p in photos))
        problems += [f"{p.path}: {p.width}x{p.height}, the other photos {common[0]}x"
                     f"{common[1]} (one camera, one size: resize or leave it out)"
                     for p in photos if (p.width, p.height) != common]
    if problems:
        raise DataError("; ".join(problems[:8]) + (f"; and {len(problems) - 8} more"
                                                   if len(problems) > 8 else ""))
    return photos


def _read(path: Path, q: float) -> Photo:
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        exif = im.getexif()
        oriented = ImageOps.exif_transpose(im)
        width, height = oriented.size
        alpha = "A" in im.getbands()
        focal = exif.get_ifd(0x8769).get(0xA405)       # Exif IFD: FocalLengthIn35mmFilm
    return Photo(path, q, width, height, float(focal) if focal else None, alpha)
