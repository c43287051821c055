"""Cameras: the contract's pinhole camera, look-at and orbit placement, Plücker rays.

Cameras follow the contract: OpenCV axes (x right, y down, z forward), ``c2w`` rigid
4x4, intrinsics ``fx, fy, cx, cy`` in pixels with pixel centres at ``(u+0.5, v+0.5)``.
Objects are normalized (inside the sphere of radius 0.5 about the origin, Z up, front
towards -X), so placements are absolute: distance, elevation above the XY plane and
azimuth measured from the front (-X) towards -Y. Where views are drawn from (view
plans) is :mod:`artgen.render.plan`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

#: Flips the y and z axes: OpenCV camera axes <-> OpenGL/Blender camera axes.
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class Camera:
    c2w: np.ndarray            # (4, 4) float64, OpenCV axes
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def w2c(self) -> np.ndarray:
        return invert_rigid(self.c2w)

    @property
    def fxfycxcy(self) -> list[float]:
        return [self.fx, self.fy, self.cx, self.cy]

    def scaled(self, width: int, height: int) -> "Camera":
        """The same camera for another resolution (intrinsics scaled per axis)."""
        sx, sy = width / self.width, height / self.height
        return Camera(self.c2w, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy,
                      width, height)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) pixel coordinates (continuous, centres at +0.5) and (N,) planar depth."""
        return self.pixels(points @ self.w2c[:3, :3].T + self.w2c[:3, 3])

    def pixels(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 2) pixel coordinates and (...) planar depth of camera-frame points
        (..., 3): the pinhole part of :meth:`project`."""
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx * p[..., 0] / z + self.cx,
                           self.fy * p[..., 1] / z + self.cy], -1)
        return uv, z

    def unproject(self, depth: np.ndarray) -> np.ndarray:
        """World points (M, 3) of the pixels with depth > 0 of a planar depth map."""
        v, u = np.nonzero(depth > 0)
        return self.unproject_pixels(u, v, depth[v, u])

    def unproject_pixels(self, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
        """World points (N, 3) of integer pixels (u, v) at planar depths z."""
        z = np.asarray(z, dtype=np.float64)
        cam = np.stack([(u + 0.5 - self.cx) / self.fx * z,
                        (v + 0.5 - self.cy) / self.fy * z, z], 1)
        return cam @ self.c2w[:3, :3].T + self.c2w[:3, 3]

    def record(self) -> dict:
        return {"c2w": self.c2w.tolist(), "fxfycxcy": self.fxfycxcy,
                "width": self.width, "height": self.height}

    @classmethod
    def from_record(cls, r: dict) -> "Camera":
        return cls(np.asarray(r["c2w"], dtype=np.float64), *map(float, r["fxfycxcy"]),
                   int(r["width"]), int(r["height"]))


def invert_rigid(m: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out


def look_at(eye: Sequence[float], target: Sequence[float],
            up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV c2w looking from `eye` at `target` with image-up along `up`."""
    return looks_at(np.asarray(eye, np.float64)[None], np.asarray(target, np.float64)[None],
                    up)[0]


def looks_at(eyes: np.ndarray, targets: np.ndarray,
             up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """(N, 4, 4) OpenCV c2w, each looking from `eyes[i]` at `targets[i]` (N, 3) with
    image-up along `up`."""
    up = np.asarray(up, dtype=np.float64)
    z = np.asarray(targets, np.float64) - eyes
    z = z / np.linalg.norm(z, axis=1, keepdims=True)
    x = np.cross(z, up)
    along = np.linalg.norm(x, axis=1) < 1e-9      # looking along `up`: any right vector
    if along.any():
        other = np.where(np.abs(z[along, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        x[along] = np.cross(z[along], other)
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    c2w = np.tile(np.eye(4), (len(z), 1, 1))
    c2w[:, :3, 0], c2w[:, :3, 1], c2w[:, :3, 2], c2w[:, :3, 3] = x, y, z, eyes
    return c2w


def pixel_rays(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """World ray origins and unit directions, (H, W, 3) each, through pixel centres."""
    v, u = np.meshgrid(np.arange(camera.height) + 0.5, np.arange(camera.width) + 0.5,
                       indexing="ij")
    return rays_through(camera, u, v)


def rays_through(camera: Camera, u: np.ndarray, v: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """World ray origins and unit directions (shape of `u` + (3,)) through the image
    points (u, v), in continuous pixel coordinates (a pixel's centre at +0.5)."""
    d = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy,
                  np.ones_like(u, dtype=float)], -1) @ camera.c2w[:3, :3].T
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    o = np.broadcast_to(camera.c2w[:3, 3], d.shape)
    return o, d


def plucker(camera: Camera) -> np.ndarray:
    """(H, W, 6) Plücker coordinates (d, o x d) of the pixel-centre rays, float32."""
    o, d = pixel_rays(camera)
    return np.concatenate([d, np.cross(o, d)], -1).astype(np.float32)


def orbit_camera(azimuth_deg: float, elevation_deg: float, distance: float,
                 fov_deg: float, width: int, height: int,
                 target: Sequence[float] = (0.0, 0.0, 0.0)) -> Camera:
    """A camera on a sphere around `target` (azimuth from the front -X towards -Y),
    looking at it, with vertical field of view `fov_deg` and a centred principal point."""
    return orbit_cameras(*(np.atleast_1d(np.asarray(v, np.float64)) for v in
                           (azimuth_deg, elevation_deg, distance, fov_deg)),
                         width, height, np.asarray(target, np.float64)[None])[0]


def orbit_cameras(azimuth_deg: np.ndarray, elevation_deg: np.ndarray, distance: np.ndarray,
                  fov_deg: np.ndarray, width: int, height: int, targets: np.ndarray
                  ) -> list[Camera]:
    """:func:`orbit_camera` of each row: (N,) angles, distances and fields of view,
    (N, 3) targets."""
    elev, azim = np.radians(elevation_deg), np.radians(azimuth_deg)
    direction = np.stack([-np.cos(elev) * np.cos(azim), -np.cos(elev) * np.sin(azim),
                          np.sin(elev)], 1)
    targets = np.broadcast_to(targets, direction.shape)
    f = 0.5 * height / np.tan(0.5 * np.radians(fov_deg))
    c2w = looks_at(targets + distance[:, None] * direction, targets)
    return [Camera(m, float(fi), float(fi), 0.5 * width, 0.5 * height, width, height)
            for m, fi in zip(c2w, f)]