"""A capture's masks: the object's pixels in each photo, from its alpha or from files.

``alpha``: the photo's own alpha channel (a cut-out, as capture apps and renders
write); a folder: per photo a mask file of the same size, found as
``DIR/<state folder>/<photo stem>.png`` or ``DIR/<photo stem>.png`` (white or any
non-zero value is the object); ``auto``: OpenCV's GrabCut in each photo, seeded by
the object's points (:func:`auto_mask`), then again seeded by the visual hull of a
state's first masks (:func:`refined_masks`: a pixel one photo takes from a busy
background, the others rule out). A mask of another size than its photo, a
photo with no mask, a mask with no object pixel: a DataError naming the file.
"""
from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
from PIL import Image, ImageOps

from artgen.capture.frame import (cube_cells, mask_votes, object_points,
                                  rays_meeting_point, support_plane)
from artgen.capture.photos import Photo
from artgen.capture.poses import Poses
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


def auto_mask(photo: Photo, camera, points: np.ndarray, sphere: tuple[np.ndarray, float],
              seed: int = 0) -> np.ndarray:
    """(H, W) bool: GrabCut's foreground in `photo`, seeded by the object's `points`
    (probably the object where they project, and in their hull) and its `sphere`
    (centre, radius: surely background outside it); `seed`: GrabCut's, with the
    photo's name."""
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
    return _checked(grabcut(image, seeds, _seed(photo, seed)), photo.path)


def _seed(photo: Photo, seed: int) -> int:
    """GrabCut's seed for `photo`: from the run's `seed` and the photo's name (its
    k-means draws from OpenCV's one random state, which every call moves on)."""
    return zlib.crc32(f"{seed}/{photo.name}".encode()) & 0x7FFFFFFF


def grabcut(image: np.ndarray, seeds: np.ndarray, seed: int) -> np.ndarray:
    """(H, W) bool: GrabCut's foreground of the BGR `image` from the label `seeds`
    (cv2.GC_*; changed in place), its random state set from `seed`."""
    import cv2
    cv2.setRNGSeed(seed)
    background, foreground = np.zeros((1, 65)), np.zeros((1, 65))
    cv2.grabCut(image, seeds, None, background, foreground, GRABCUT_ITERATIONS,
                cv2.GC_INIT_WITH_MASK)
    return (seeds == cv2.GC_FGD) | (seeds == cv2.GC_PR_FGD)


HULL_GRID = 64            # cells a side of the hull's grid, over the object's sphere
HULL_SHARE = 0.5          # of the photos that have a cell in frame, those that must hold it
PLANE_CELLS = 2.0         # a hull cell this near the support plane (in cells) is the support


def refined_masks(photos: list[Photo], cameras: list, first: list[np.ndarray],
                  sphere: tuple[np.ndarray, float],
                  plane: tuple[np.ndarray, np.ndarray] | None = None, seed: int = 0
                  ) -> list[np.ndarray]:
    """GrabCut again in each photo of one state, seeded by two visual hulls of the
    state's `first` masks: the cells of a grid over the object's `sphere` inside every
    mask that has them in frame, and those inside the masks of HULL_SHARE of them, each
    more than PLANE_CELLS cells above the support `plane` (normal, point), where there
    is one. Inside the first hull's silhouette probably the object; inside the second's,
    and a band of a cell round both, probably not, for the photo's colours to decide;
    beyond, surely not. Every photo's vote alone would let one first mask that missed a
    thin door carve it from all; most photos' votes alone would keep the support round
    the object's foot that most first masks take. `seed`: GrabCut's, with each photo's
    name."""
    import cv2
    centre, radius = sphere
    cell = 2 * radius / (HULL_GRID - 1)
    cells = cube_cells(centre, radius, HULL_GRID)
    if plane is not None:
        cells = cells[(cells - plane[1]) @ plane[0] > PLANE_CELLS * cell]
    inside, seen = mask_votes(cells, cameras, first)
    framed = seen >= 0.5 * len(cameras)
    sure, most = cells[framed & (inside >= seen)], cells[framed & (inside >= HULL_SHARE * seen)]
    if not len(sure):
        return first
    out = []
    for photo, cam, mask in zip(photos, cameras, first):
        drawn = _silhouette(cam, sure, cell)
        if drawn is None:
            out.append(mask)
            continue
        silhouette, disc = drawn
        loose = np.maximum(silhouette, _silhouette(cam, most, cell)[0])
        seeds = np.full(silhouette.shape, cv2.GC_BGD, np.uint8)
        seeds[cv2.dilate(loose, disc) > 0] = cv2.GC_PR_BGD
        seeds[silhouette > 0] = cv2.GC_PR_FGD
        seeds[cv2.erode(silhouette, cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (2 * disc.shape[0] - 1,) * 2)) > 0] = cv2.GC_FGD
        image = np.asarray(photo.image().convert("RGB"))[..., ::-1].copy()     # BGR
        got = grabcut(image, seeds, _seed(photo, seed))
        out.append(got if got.any() else mask)
    return out


def _silhouette(cam, cells: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray] | None:
    """((H, W) uint8 the `cells` drawn in `cam`'s photo as discs of a cell's size, that
    disc), or None when none is in frame."""
    import cv2
    uv, z = cam.project(cells)
    h, w = cam.height, cam.width
    keep = (z > 0) & np.all((uv >= 0) & (uv < [w, h]), axis=1)
    if not keep.any():
        return None
    r = max(1, int(np.ceil(cam.fy * cell / float(np.median(z[keep])))))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    dots = np.zeros((h, w), np.uint8)
    dots[uv[keep, 1].astype(int), uv[keep, 0].astype(int)] = 1
    return cv2.dilate(dots, disc), disc


def auto_masks(poses: Poses, seed: int = 0) -> list[np.ndarray]:
    """`--mask auto`: every posed photo's mask, in `poses.posed`'s order: GrabCut seeded
    by the object's points (:func:`auto_mask`), then by its state's visual hull of
    those (:func:`refined_masks`)."""
    cameras = [p.camera for p in poses.posed]
    points, sphere = object_points(poses.points, cameras, seed)
    plane = support_plane(poses.points, cameras, rays_meeting_point(cameras),
                          np.random.default_rng(seed))
    first = {p.photo.name: auto_mask(p.photo, p.camera, points, sphere, seed)
             for p in poses.posed}
    masks = {}
    for q in sorted({p.photo.q for p in poses.posed}):
        group = poses.of_state(q)
        masks.update(zip([p.photo.name for p in group], refined_masks(
            [p.photo for p in group], [p.camera for p in group],
            [first[p.photo.name] for p in group], sphere, plane, seed)))
    return [masks[p.photo.name] for p in poses.posed]
