"""What can be wrong with a posed, masked capture, photo by photo: blur, a mask that
the scene's points disagree with, and too few usable photos of a state.

- **Sharpness** is the variance of the photo's Laplacian at a fixed size (SHARP_SIDE
  pixels on its longer side, so photos of any size compare): a shaken photo loses its
  fine detail and scores a fraction of its state's sharp ones. A photo under
  BLURRED_SHARE of its state's median is blurred: never chosen as an input.
- **Mask agreement**: the scene's points that most masks of a state hold (the object's
  own, MASK_CONSENSUS of the photos that have them in frame) must project inside every
  mask of that state (a silhouette holds the whole object, seen or hidden): the share
  that does is the mask's agreement, under MASK_AGREEMENT a warning. Without points
  (poses from a transforms.json) there is nothing to check against.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from artgen.capture.frame import mask_votes, pixels_of
from artgen.capture.poses import Poses, Posed

SHARP_SIDE = 512          # pixels: the longer side sharpness is measured at
BLURRED_SHARE = 0.35      # of the state's median sharpness: below it a photo is blurred
MASK_CONSENSUS = 0.8      # of the photos with a point in frame whose masks hold it
MASK_AGREEMENT = 0.85     # a mask holding less of the object's points is named
MASK_SLACK = 0.01         # of the photo's diagonal: how far a point may fall outside
MIN_SHARED = 20           # object points a state needs for its masks to be checked


@dataclass
class PhotoCheck:
    """What a capture knows of one posed photo's quality."""

    name: str
    sharpness: float
    blurred: bool
    mask_agreement: float | None      # None: no points to check the mask against


def sharpness(rgb: np.ndarray) -> float:
    """The variance of the Laplacian of `rgb` (H, W, 3) in grey, at SHARP_SIDE."""
    import cv2
    grey = cv2.cvtColor(np.ascontiguousarray(rgb[..., :3]), cv2.COLOR_RGB2GRAY)
    scale = SHARP_SIDE / max(grey.shape)
    grey = cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return float(cv2.Laplacian(grey.astype(np.float32), cv2.CV_32F).var())


def _grown(mask: np.ndarray) -> np.ndarray:
    """`mask` grown by MASK_SLACK: a point's projection may miss it by that much."""
    import cv2
    slack = max(1, int(MASK_SLACK * np.hypot(*mask.shape)))
    return cv2.dilate(mask.astype(np.uint8), np.ones((2 * slack + 1,) * 2, np.uint8)) > 0


def held(group: list[Posed], masks: list[np.ndarray], points: np.ndarray) -> np.ndarray:
    """(N,) bool: the points the masks of one state hold (the object's: in the frame of
    3 photos at least, inside MASK_CONSENSUS of the masks that have them in frame)."""
    inside, seen = mask_votes(points, [p.camera for p in group], masks)
    return (seen >= 3) & (inside >= MASK_CONSENSUS * seen)


def mask_agreements(group: list[Posed], masks: list[np.ndarray], points: np.ndarray
                    ) -> list[float | None]:
    """Each mask's agreement with the object's points of its state (the module
    docstring); None for every photo when the state has too few such points."""
    grown = [_grown(m) for m in masks]
    shared = points[held(group, grown, points)]
    if len(shared) < MIN_SHARED:
        return [None] * len(group)
    out = []
    for posed, mask in zip(group, grown):
        u, v, frame = pixels_of(posed.camera, shared)
        out.append(float(mask[v[frame], u[frame]].mean()) if frame.any() else None)
    return out


def points_in_masks(poses: Poses, masks: dict[str, np.ndarray]) -> np.ndarray:
    """(N,) bool over `poses.points`: those the masks of some state hold."""
    found = np.zeros(len(poses.points), bool)
    for q in sorted({p.photo.q for p in poses.posed}):
        group = poses.of_state(q)
        found |= held(group, [_grown(masks[p.photo.name]) for p in group], poses.points)
    return found


def check_photos(poses: Poses, masks: dict[str, np.ndarray]) -> list[PhotoCheck]:
    """A :class:`PhotoCheck` of every posed photo, in `poses.posed`'s order."""
    found: dict[str, PhotoCheck] = {}
    for q in sorted({p.photo.q for p in poses.posed}):
        group = poses.of_state(q)
        sharp = [sharpness(np.asarray(p.photo.image().convert("RGB"))) for p in group]
        median = float(np.median(sharp))
        agree = mask_agreements(group, [masks[p.photo.name] for p in group], poses.points)
        for p, s, a in zip(group, sharp, agree):
            found[p.photo.name] = PhotoCheck(p.photo.name, s, s < BLURRED_SHARE * median, a)
    return [found[p.photo.name] for p in poses.posed]


def warnings_of(checks: list[PhotoCheck], poses: Poses, inputs: int) -> list[str]:
    """What a person should know before trusting the capture, one line each."""
    out = []
    by_name = {c.name: c for c in checks}
    for q in sorted({p.photo.q for p in poses.posed}):
        usable = [p for p in poses.of_state(q) if not by_name[p.photo.name].blurred]
        if len(usable) < inputs:
            out.append(f"state {q:.2f}: {len(usable)} sharp posed photos, fewer than the "
                       f"{inputs} inputs: blurred ones are used")
    for c in checks:
        if c.blurred:
            out.append(f"{c.name}: blurred (sharpness {c.sharpness:.0f}, under "
                       f"{BLURRED_SHARE:.0%} of its state's median): not an input")
        if c.mask_agreement is not None and c.mask_agreement < MASK_AGREEMENT:
            out.append(f"{c.name}: its mask holds {c.mask_agreement:.0%} of the object's "
                       "points that the state's other masks hold (a mask of another "
                       "photo, or cut short?)")
    return out
