"""The object's frame of a capture: the contract's frame, found from posed photos.

The contract puts an object in the sphere of radius 0.5 about the origin, Z up, its
front towards -X (docs/design.md). From photos:

- **up**: the normal of the support plane (of the scene's points near the object,
  the plane below it within 30 degrees of level that RANSAC fits most of them to,
  refined by least squares) where there are points, else the cameras' up (the
  direction their right edges are most nearly orthogonal to: a phone is held level,
  give or take its roll);
- **centre and radius**: of the object's visual hull (the cells of a grid inside
  every photo's mask where they are in frame, per state, so the sphere holds the part
  at each state), above the support plane where there is one. The hull holds the
  object (the contract wants it inside the sphere), and is larger than it where no
  photo looks from (above a top seen only from high up; below it without a support
  plane). The scene's points inside the masks are too few on plain surfaces to bound
  it: on a rendered microwave, 27 a state, whose extent is 14% short of the object's;
- **front**: the object's sides are those of the smallest rectangle, seen from above,
  round a state's hull, the state whose rectangle is smallest (OpenCV's `minAreaRect`:
  a closed cabinet's faces). The front (-X) is the side the moving part comes out of
  in the other states (a door swings out of the front, a drawer slides out of it): the
  side most of their hull's cells lie beyond. Where the part stays within the
  footprint (a lid), it is the side nearest the middle of the cameras' arc, opposite
  the widest gap between them (people leave out an object's back). The cameras' mean
  direction is no axis: photos all round nearly cancel; it came 23 degrees off a
  microwave's front, its box then measured on the slant (the centre 22 % of the radius
  off, not 4 %), and 90 degrees off with 10 photos a state.

`ObjectFrame.similarity` maps the photos' frame to the object's (``x' = s R (x - c)``);
`scale` is s, so a reconstruction in the object frame is taken back to the photos'
units (metres when the poses are metric) by 1/s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from artgen.cameras import Camera
from artgen.contract import OBJECT_RADIUS
from artgen.errors import DataError

GRID = 64                 # cells a side of the visual hull's grid
IN_MASKS = 1.0            # share of the photos (where a cell is in frame) that keep it
PLANE_TOLERANCE = 0.01    # of the plane search's reach: RANSAC's inlier distance
PLANE_SHARE = 0.2         # a support plane holds at least this share of the points
MOVED_OUT = 0.01          # of the other states' hull cells beyond a side: the part's way out


@dataclass
class ObjectFrame:
    similarity: np.ndarray        # (4, 4): photos' frame -> object frame
    scale: float                  # s of the similarity
    up_from: str                  # "support plane" | "cameras"
    centre: np.ndarray            # the object's centre, photos' frame
    radius: float                 # its radius, photos' units
    shape_from: str = "visual hull"   # what the centre and radius are of

    def camera(self, camera: Camera) -> Camera:
        """`camera` in the object frame."""
        c2w = self.similarity @ camera.c2w
        c2w[:3, :3] /= self.scale                          # a rigid motion again
        return Camera(c2w, camera.fx, camera.fy, camera.cx, camera.cy, camera.width,
                      camera.height)

    def record(self) -> dict:
        return {"similarity": self.similarity.tolist(), "scale": self.scale,
                "up_from": self.up_from, "centre": self.centre.tolist(),
                "radius": self.radius, "shape_from": self.shape_from}


UPRIGHT = 30.0            # degrees: a support plane's normal this near the cameras' up


def support_plane(points: np.ndarray, cameras: list[Camera], near: np.ndarray,
                  rng: np.random.Generator, tries: int = 500
                  ) -> tuple[np.ndarray, np.ndarray] | None:
    """(unit normal towards the cameras, a point) of the plane the object stands on:
    of the scene's points within reach of the object (`near`: about where it is; reach:
    half the cameras' median distance to it), the near-level plane (UPRIGHT) below
    `near` that RANSAC finds most of them on, refined by least squares; None when none
    holds PLANE_SHARE of those points."""
    eyes = np.array([c.c2w[:3, 3] for c in cameras])
    reach = 0.5 * float(np.median(np.linalg.norm(eyes - near, axis=1)))
    points = points[np.linalg.norm(points - near, axis=1) < reach]
    if len(points) < 50:
        return None
    tolerance = PLANE_TOLERANCE * reach
    level = cameras_up(cameras)
    best, count = None, 0
    for _ in range(tries):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-12:
            continue
        n /= np.linalg.norm(n)
        n = n if n @ level > 0 else -n
        if n @ level < np.cos(np.radians(UPRIGHT)) or (near - a) @ n <= 0:
            continue                               # not level, or not under the object
        inliers = int(np.sum(np.abs((points - a) @ n) < tolerance))
        if inliers > count:
            best, count = (n, a), inliers
    if best is None or count < PLANE_SHARE * len(points):
        return None
    n, a = best
    on = points[np.abs((points - a) @ n) < tolerance]
    centre = on.mean(0)
    normal = np.linalg.svd(on - centre)[2][2]
    return (normal if normal @ n > 0 else -normal), centre


def pixels_of(camera: Camera, points: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, v, in frame) of `points` in `camera`'s image: the pixel each falls in."""
    uv, z = camera.project(points)
    u, v = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    return u, v, (z > 0) & (u >= 0) & (v >= 0) & (u < camera.width) & (v < camera.height)


def mask_votes(points: np.ndarray, cameras: list[Camera], masks: list[np.ndarray]
               ) -> tuple[np.ndarray, np.ndarray]:
    """((N,) how many masks hold each point, (N,) how many photos have it in frame)."""
    inside, seen = np.zeros(len(points)), np.zeros(len(points))
    for cam, mask in zip(cameras, masks):
        u, v, frame = pixels_of(cam, points)
        seen += frame
        inside[frame] += mask[v[frame], u[frame]] > 0
    return inside, seen


def inside_masks(points: np.ndarray, cameras: list[Camera], masks: list[np.ndarray],
                 share: float = IN_MASKS) -> np.ndarray:
    """(N,) bool: points inside the masks of `share` of the photos that have them in
    frame (half the photos at least)."""
    inside, seen = mask_votes(points, cameras, masks)
    return (seen >= 0.5 * len(cameras)) & (inside >= share * seen)


def cube_cells(centre: np.ndarray, half: float, n: int = GRID) -> np.ndarray:
    """(n^3, 3) the centres of an n x n x n grid over the cube about `centre`."""
    axis = np.linspace(-half, half, n)
    return np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3) + centre


def cameras_up(cameras: list[Camera]) -> np.ndarray:
    """The cameras' up: the direction their right (x) axes are most nearly
    orthogonal to (a phone is held with its edge level, give or take its roll, and
    pitching it to look down does not tilt that edge), turned to their mean up (-y).
    Unit."""
    mean = -np.mean([c.c2w[:3, 1] for c in cameras], axis=0)
    level = np.linalg.svd(np.array([c.c2w[:3, 0] for c in cameras]))[2][2]
    return level if level @ mean > 0 else -level


def rays_meeting_point(cameras: list[Camera], masks: list[np.ndarray] | None = None
                       ) -> np.ndarray:
    """The point nearest (least squares) to the rays through each mask's centroid
    (without masks, through each principal point: people centre what they shoot)."""
    a, b = np.zeros((3, 3)), np.zeros(3)
    for k, cam in enumerate(cameras):
        if masks is None:
            u, v = np.array([cam.cx - 0.5]), np.array([cam.cy - 0.5])
        else:
            v, u = np.nonzero(masks[k])
        if not len(u):
            continue
        d = cam.c2w[:3, :3] @ np.array([(u.mean() + 0.5 - cam.cx) / cam.fx,
                                        (v.mean() + 0.5 - cam.cy) / cam.fy, 1.0])
        d /= np.linalg.norm(d)
        p = np.eye(3) - np.outer(d, d)
        a += p
        b += p @ cam.c2w[:3, 3]
    return np.linalg.lstsq(a, b, rcond=None)[0]


def object_points(points: np.ndarray, cameras: list[Camera], seed: int = 0
                  ) -> tuple[np.ndarray, tuple[np.ndarray, float]]:
    """The scene's points on the object, found without masks, and a sphere about them
    (centre, radius): the points within reach of where the cameras' axes meet (half
    their median distance to it), above the support plane, the farthest tenth left
    out; the sphere holds the rest with a fifth to spare. What `--mask auto` seeds by."""
    near = rays_meeting_point(cameras)
    plane = support_plane(points, cameras, near, np.random.default_rng(seed))
    eyes = np.array([c.c2w[:3, 3] for c in cameras])
    reach = 0.5 * float(np.median(np.linalg.norm(eyes - near, axis=1)))
    mine = points[np.linalg.norm(points - near, axis=1) < reach]
    if plane is not None:
        mine = mine[(mine - plane[1]) @ plane[0] > 2 * PLANE_TOLERANCE * reach]
    if len(mine) < 10:
        raise DataError(f"{len(mine)} scene points on the object: too few to find it in the "
                        "photos (give masks: --mask DIR, or photos with alpha)")
    centre = np.median(mine, axis=0)
    d = np.linalg.norm(mine - centre, axis=1)
    mine = mine[d <= np.quantile(d, 0.9)]
    centre = 0.5 * (mine.min(0) + mine.max(0))
    return mine, (centre, 1.2 * float(np.linalg.norm(mine - centre, axis=1).max()))


def visual_hull(cameras: list[Camera], masks: list[np.ndarray]
                ) -> tuple[np.ndarray, float]:
    """((N, 3) centres of the grid cells inside the masks (IN_MASKS of the photos that
    see them), the cells' size): the object's hull in one state, from a cube about
    where the masks' rays meet."""
    centre = rays_meeting_point(cameras, masks)
    half = 0.6 * min(float(np.linalg.norm(c.c2w[:3, 3] - centre)) for c in cameras)
    cells = cube_cells(centre, half)
    kept = cells[inside_masks(cells, cameras, masks)]
    if not len(kept):
        raise DataError("the masks share no point in space: are the poses and the masks "
                        "of the same photos?")
    return kept, 2 * half / (GRID - 1)


def front_of(hulls: list[np.ndarray], cell: float, up: np.ndarray, eyes: np.ndarray
             ) -> np.ndarray:
    """The unit horizontal normal of the object's front (see the module docstring):
    `hulls` per state and `eyes` (the cameras) from the object's centre, `up` unit."""
    import cv2
    e1 = np.cross(up, [1.0, 0, 0] if abs(up[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    rects = [cv2.minAreaRect(np.stack([h @ e1, h @ e2], 1).astype(np.float32))
             for h in hulls]
    k = int(np.argmin([w * h for _, (w, h), _ in rects]))   # the smallest footprint
    rest, angle = hulls[k], np.radians(rects[k][2])
    side = np.cos(angle) * e1 + np.sin(angle) * e2
    sides = [side, np.cross(up, side), -side, -np.cross(up, side)]
    moved = [h for j, h in enumerate(hulls) if j != k]
    beyond = [sum(int(np.sum(h @ d > (rest @ d).max() + 2 * cell)) for h in moved)
              for d in sides]
    if max(beyond) >= MOVED_OUT * sum(len(h) for h in moved) > 0:
        return sides[int(np.argmax(beyond))]
    azimuth = np.sort(np.arctan2(eyes @ e2, eyes @ e1))
    gaps = np.diff(np.append(azimuth, azimuth[0] + 2 * np.pi))
    back = azimuth[np.argmax(gaps)] + 0.5 * gaps.max()
    toward = -(np.cos(back) * e1 + np.sin(back) * e2)
    return max(sides, key=lambda d: float(d @ toward))


def object_frame(states: list[tuple[list[Camera], list[np.ndarray]]],
                 points: np.ndarray, seed: int = 0) -> ObjectFrame:
    """The object frame of posed, masked photos, (cameras, masks) per state (see the
    module docstring)."""
    cameras = [c for group, _ in states for c in group]
    near = rays_meeting_point(cameras, [m for _, masks in states for m in masks])
    plane = support_plane(points, cameras, near, np.random.default_rng(seed))
    up, up_from = (plane[0], "support plane") if plane is not None else \
        (cameras_up(cameras), "cameras")
    hulls = [visual_hull(group, masks) for group, masks in states]
    cell = max(c for _, c in hulls)
    hulls = [h if plane is None else h[(h - plane[1]) @ plane[0] >= -cell] for h, _ in hulls]
    hull = np.concatenate(hulls)
    shape_from = "visual hull" + (" above the support plane" if plane is not None else "")
    z = up
    eyes = np.array([c.c2w[:3, 3] for c in cameras])
    centre = 0.5 * (hull.min(0) + hull.max(0))
    x = -front_of([h - centre for h in hulls], cell, z, eyes - centre)   # front: -X
    rotation = np.stack([x, np.cross(z, x), z])     # rows: the object axes
    local = (hull - centre) @ rotation.T
    centre = centre + rotation.T @ (0.5 * (local.min(0) + local.max(0)))
    radius = float(np.linalg.norm(hull - centre, axis=1).max()) + cell
    s = OBJECT_RADIUS / radius
    similarity = np.eye(4)
    similarity[:3, :3] = s * rotation
    similarity[:3, 3] = -s * rotation @ centre
    return ObjectFrame(similarity, s, up_from, centre, radius, shape_from)
