"""The model's inputs of a capture: which photos, cut to the model's square.

LARM takes 3 views per state, picked by K-means over the cameras' positions (its
inference code's rule); here scipy's k-means++ from a recorded seed, each cluster
giving the photo nearest its centre, or the photos the user names. Each chosen photo
is undistorted to the pinhole model (OpenCV), then turned (a homography: the camera
rotated about its own centre) to look at the object's centre with image up along +Z
and one focal length for every input, square at the model's size, and composited on
white by its mask, as the model was trained (LARM's reader takes one K per state).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from artgen.cameras import Camera, look_at
from artgen.contract import OBJECT_RADIUS
from artgen.errors import DataError

MARGIN = 1.1              # the square spans the sphere's projection this many times


@dataclass
class Input:
    """One input view: its photo's name, state, camera (object frame) and pixels."""

    name: str
    q: float
    camera: Camera                # at `size`
    rgb: np.ndarray               # (size, size, 3) uint8, on white
    mask: np.ndarray              # (size, size) bool


def choose(centres: np.ndarray, k: int, seed: int) -> list[int]:
    """`k` of the cameras (indices into `centres`, (N, 3)) by K-means over their
    positions: per cluster the camera nearest its centre, no camera twice."""
    from scipy.cluster.vq import kmeans2
    if len(centres) < k:
        raise DataError(f"{len(centres)} posed photos, {k} needed")
    means, _ = kmeans2(centres, k, minit="++", seed=np.random.default_rng(seed))
    chosen: list[int] = []
    for m in means:
        order = np.argsort(np.linalg.norm(centres - m, axis=1))
        chosen.append(int(next(i for i in order if i not in chosen)))
    return chosen


def undistorted(image: np.ndarray, camera: Camera, distortion) -> np.ndarray:
    """`image` as the pinhole `camera` (the same K) sees it, without OpenCV's lens
    `distortion` (k1, k2, p1, p2)."""
    if not any(distortion):
        return image
    import cv2
    return cv2.undistort(image, camera.K, np.asarray(distortion, np.float64))


def shared_focal(cameras: list[Camera], size: int) -> float:
    """The focal length (pixels at `size`) at which every camera, turned to look at
    the object's centre, holds its sphere with MARGIN to spare: one K for all inputs,
    as LARM's renders and its reader (one K per state) have it."""
    widest = 0.0
    for cam in cameras:
        d = float(np.linalg.norm(cam.c2w[:3, 3]))
        if d <= OBJECT_RADIUS * MARGIN:
            raise DataError("a camera inside the object's sphere: the frame is wrong")
        widest = max(widest, np.arcsin(OBJECT_RADIUS / d))
    return 0.5 * size / (MARGIN * np.tan(widest))


def recentred(rgb: np.ndarray, mask: np.ndarray, camera: Camera, focal: float, size: int
              ) -> tuple[np.ndarray, np.ndarray, Camera]:
    """The photo as seen by a camera at the same place turned to look at the object's
    centre (image up along the object's +Z, as renders have it), with focal length
    `focal` and the principal point centred at `size` x `size`: a rotation about the
    camera's centre, so a homography of the photo, exact for any scene. On white."""
    import cv2
    eye = camera.c2w[:3, 3]
    c2w = look_at(eye, np.zeros(3))
    new = Camera(c2w, focal, focal, size / 2, size / 2, size, size)
    # new pixel -> old pixel, both with centres at +0.5 (OpenCV's at +0)
    h = camera.K @ camera.c2w[:3, :3].T @ c2w[:3, :3] @ np.linalg.inv(new.K)
    shift = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]])
    h = np.linalg.inv(shift) @ h @ shift
    shown = np.where(mask[..., None], rgb, 255).astype(np.uint8)
    flags = cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP
    out = cv2.warpPerspective(shown, h, (size, size), flags=flags,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=(255, 255, 255))
    kept = cv2.warpPerspective(mask.astype(np.uint8) * 255, h, (size, size),
                               flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    kept = kept >= 128
    return np.where(kept[..., None], out, 255).astype(np.uint8), kept, new
