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

from pathlib import Path

import numpy as np
from PIL import Image, ImageOps

from artgen.capture.frame import (cube_cells, inside_masks, object_points,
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


HULL_GRID = 64            # cells a side of the hull's grid, over the object's sphere
PLANE_CELLS = 1.0         # a hull cell this near the support plane (in cells) is the support


def refined_masks(photos: list[Photo], cameras: list, first: list[np.ndarray],
                  sphere: tuple[np.ndarray, float],
                  plane: tuple[np.ndarray, np.ndarray] | None = None) -> list[np.ndarray]:
    """GrabCut again in each photo of one state, seeded by the visual hull of the
    state's `first` masks (the cells of a grid over the object's `sphere` inside every
    mask that has them in frame, more than PLANE_CELLS cells above the support `plane`,
    (normal, point), where there is one): inside the hull's silhouette probably the
    object, a band of a cell around it probably not, beyond it surely not. Each photo's
    mask is then what all the photos agree the object can be, cut again by its own
    colours; the support's top round the object's foot, which the first masks take
    (it lies inside the object's points' outline), is not the object."""
    import cv2
    centre, radius = sphere
    cell = 2 * radius / (HULL_GRID - 1)
    cells = cube_cells(centre, radius, HULL_GRID)
    hull = cells[inside_masks(cells, cameras, first)]
    if plane is not None:
        hull = hull[(hull - plane[1]) @ plane[0] > PLANE_CELLS * cell]
    if not len(hull):
        return first
    out = []
    for photo, cam, mask in zip(photos, cameras, first):
        uv, z = cam.project(hull)
        h, w = cam.height, cam.width
        keep = (z > 0) & np.all((uv >= 0) & (uv < [w, h]), axis=1)
        if not keep.any():
            out.append(mask)
            continue
        r = max(1, int(np.ceil(cam.fy * cell / float(np.median(z[keep])))))
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        dots = np.zeros((h, w), np.uint8)
        dots[uv[keep, 1].astype(int), uv[keep, 0].astype(int)] = 1
        silhouette = cv2.dilate(dots, disc)
        seeds = np.full((h, w), cv2.GC_BGD, np.uint8)
        seeds[cv2.dilate(silhouette, disc) > 0] = cv2.GC_PR_BGD
        seeds[silhouette > 0] = cv2.GC_PR_FGD
        seeds[cv2.erode(silhouette, cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (4 * r + 1, 4 * r + 1))) > 0] = cv2.GC_FGD
        image = np.asarray(photo.image().convert("RGB"))[..., ::-1].copy()     # BGR
        background, foreground = np.zeros((1, 65)), np.zeros((1, 65))
        cv2.grabCut(image, seeds, None, background, foreground, GRABCUT_ITERATIONS,
                    cv2.GC_INIT_WITH_MASK)
        got = (seeds == cv2.GC_FGD) | (seeds == cv2.GC_PR_FGD)
        out.append(got if got.any() else mask)
    return out


def auto_masks(poses: Poses, seed: int = 0) -> list[np.ndarray]:
    """`--mask auto`: every posed photo's mask, in `poses.posed`'s order: GrabCut seeded
    by the object's points (:func:`auto_mask`), then by its state's visual hull of
    those (:func:`refined_masks`)."""
    cameras = [p.camera for p in poses.posed]
    points, sphere = object_points(poses.points, cameras, seed)
    plane = support_plane(poses.points, cameras, rays_meeting_point(cameras),
                          np.random.default_rng(seed))
    first = {p.photo.name: auto_mask(p.photo, p.camera, points, sphere) for p in poses.posed}
    masks = {}
    for q in sorted({p.photo.q for p in poses.posed}):
        group = poses.of_state(q)
        masks.update(zip([p.photo.name for p in group], refined_masks(
            [p.photo for p in group], [p.camera for p in group],
            [first[p.photo.name] for p in group], sphere, plane)))
    return [masks[p.photo.name] for p in poses.posed]
