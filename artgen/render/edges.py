"""Exact labels on edges: pixels a rasterizer may put on the wrong side are ray cast.

Labels are defined at pixel centres (docs/design.md). A rasterizer decides which side
of a triangle edge a centre falls on at fixed-point precision (1/256 px on Mesa), and
evaluates depth from a plane equation that a sliver triangle extrapolates wildly. Where
the edge bounds a depth jump, a centre within about 1e-3 px of it takes the surface in
front while the exact ray passes behind it (or the reverse); seen on real objects as a
few pixels per 16 views off by up to 0.5, some outside the object's bounding sphere.

Such pixels all lie on an edge of the label maps: where the id or the foreground
changes, or the depth kinks (second difference above `KINK`). Those few per cent of
the pixels are cast again, one ray per centre against the variant's own float64 meshes
(Embree through trimesh), and take the ray's id and depth. Per variant there are two
ray meshes: the links that stay put, and the links the target joint moves, which all
move together (by the joint's one rigid motion), so rays are moved instead of meshes.
"""
from __future__ import annotations

from functools import cached_property
from typing import Sequence

import numpy as np

from artgen.cameras import Camera, rays_through
from artgen.render.scene import Scene, posed_mesh

KINK = 0.01       # normalized units: a depth second difference above it marks an edge
GRAZING = 1e-6    # |cos| between a ray and its triangle's normal below which it grazes


def edge_pixels(depth: np.ndarray, ids: np.ndarray, kink: float = KINK) -> np.ndarray:
    """(H, W) bool: pixels whose id or foreground differs from a 4-neighbour's, or
    whose depth kinks along a row, column or diagonal (both sides of a jump)."""
    h, w = depth.shape
    pi = np.pad(ids.astype(np.int32), 1, constant_values=-1)
    pd = np.pad(depth, 1, mode="edge")
    edge = np.zeros((h, w), bool)
    for dy, dx in ((0, 1), (1, 0)):
        a = pi[1:h + 1, 1:w + 1]
        b = pi[1 + dy:h + 1 + dy, 1 + dx:w + 1 + dx]
        differ = (a != b) & (b >= 0)
        edge |= differ
        edge[dy:, dx:] |= differ[:h - dy, :w - dx]     # the neighbour's side too
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        before = pd[1 - dy:h + 1 - dy, 1 - dx:w + 1 - dx]
        after = pd[1 + dy:h + 1 + dy, 1 + dx:w + 1 + dx]
        edge |= np.abs(before + after - 2 * depth) > kink
    return edge


class EdgeCaster:
    """Pixel-centre rays against one scene's geometry, posed at any q of its target."""

    def __init__(self, scene: Scene):
        self.scene = scene
        rest = scene.poses(0.0)
        moved = set(scene.part_links)
        self._groups = [g for g in (
            self._group(rest, [k for k in range(len(rest)) if k not in moved], False),
            self._group(rest, sorted(moved), True)) if g is not None]

    def _group(self, rest: np.ndarray, links: list[int], moves: bool):
        """(mesh of `links` posed at q = 0, face -> link index, moves) or None if empty."""
        mesh, face_link = posed_mesh(self.scene.object, self.scene.link_names, rest, links)
        return None if mesh is None else (mesh, face_link, moves)

    def cast(self, camera: Camera, q: float, u: np.ndarray, v: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
        """(planar depth float32, ids uint16) of the rays through pixel centres (u, v);
        0 and 0 where a ray hits nothing, NaN depth where the nearest hit grazes its
        triangle (the ray lies in its plane: no depth to trust; the caller keeps its own)."""
        o, d = rays_through(camera, u + 0.5, v + 0.5)
        depth = np.full(len(u), np.inf)
        ids = np.zeros(len(u), np.uint16)
        unsure = np.zeros(len(u), bool)
        for mesh, face_link, moves in self._groups:
            motion = self.scene.motion(q) if moves else np.eye(4)
            back = _rigid_inverse(motion)       # the rays move back, not the meshes on
            lo, ld = o @ back[:3, :3].T + back[:3, 3], d @ back[:3, :3].T
            tri = mesh.ray.intersects_first(lo, ld)
            hit = np.nonzero(tri >= 0)[0]
            normal = mesh.face_normals[tri[hit]]
            corner = mesh.vertices[mesh.faces[tri[hit], 0]]
            facing = (ld[hit] * normal).sum(1)
            grazing = np.abs(facing) < GRAZING
            t = ((corner - lo[hit]) * normal).sum(1) / np.where(grazing, 1.0, facing)
            world = (lo[hit] + t[:, None] * ld[hit]) @ motion[:3, :3].T + motion[:3, 3]
            z = world @ camera.w2c[2, :3] + camera.w2c[2, 3]
            z[grazing] = ((mesh.vertices[mesh.faces[tri[hit[grazing]]]] @ motion[:3, :3].T
                           + motion[:3, 3]) @ camera.w2c[2, :3]).min(1) + camera.w2c[2, 3]
            nearer = z < depth[hit]
            depth[hit[nearer]] = z[nearer]
            ids[hit[nearer]] = face_link[tri[hit[nearer]]] + 1
            unsure[hit[nearer]] = grazing[nearer]
        depth[np.isinf(depth)] = 0.0
        depth[unsure] = np.nan
        return depth.astype(np.float32), ids


    def part_pixels(self, cameras: Sequence[Camera], states: Sequence[float], most: int
                    ) -> list[int | None]:
        """How many of each camera's pixel centres see the part at its q: rays cast over
        the box the part's outline spans in the image (all of it in front of the
        camera), the labels' own rule, every camera's rays at once; None for a camera
        whose box holds more than `most` pixels."""
        outline, part_ids = self._part_outline, np.asarray(self.scene.part_links) + 1
        counts: list[int | None] = [0] * len(cameras)
        origins, steps, owner, qs = [], [], [], []
        for i, (camera, q) in enumerate(zip(cameras, states)):
            if outline is None:
                break
            motion = self.scene.motion(q)
            uv, z = camera.project(outline @ motion[:3, :3].T + motion[:3, 3])
            if (z <= 0).any():
                counts[i] = None
                continue
            lo = np.maximum(np.ceil(uv.min(0) - 0.5), 0).astype(int)
            hi = np.minimum(np.floor(uv.max(0) - 0.5),
                            [camera.width - 1, camera.height - 1]).astype(int)
            if (hi < lo).any():
                continue                            # out of the image: 0
            if np.prod(hi - lo + 1) > most:
                counts[i] = None
                continue
            v, u = np.mgrid[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1]
            o, d = rays_through(camera, u.ravel() + 0.5, v.ravel() + 0.5)
            origins.append(o)
            steps.append(d)
            owner.append(np.full(len(d), i))
            qs.append(np.full(len(d), float(q)))
        if not origins:
            return counts
        o, d, owner, qs = map(np.concatenate, (origins, steps, owner, qs))
        nearest = np.full(len(d), np.inf)
        label = np.zeros(len(d), np.int64)
        for mesh, face_link, moves in self._groups:
            lo_, ld = o.copy(), d.copy()
            if moves:                               # each ray moved back by its q's motion
                for q in np.unique(qs):
                    back = _rigid_inverse(self.scene.motion(float(q)))
                    at = qs == q
                    lo_[at] = o[at] @ back[:3, :3].T + back[:3, 3]
                    ld[at] = d[at] @ back[:3, :3].T
            tri = mesh.ray.intersects_first(lo_, ld)
            hit = np.nonzero(tri >= 0)[0]
            normal = mesh.face_normals[tri[hit]]
            corner = mesh.vertices[mesh.faces[tri[hit], 0]]
            facing = (ld[hit] * normal).sum(1)
            t = ((corner - lo_[hit]) * normal).sum(1) / np.where(
                np.abs(facing) < GRAZING, 1.0, facing)
            nearer = t < nearest[hit]
            nearest[hit[nearer]] = t[nearer]
            label[hit[nearer]] = face_link[tri[hit[nearer]]] + 1
        seen = np.bincount(owner[np.isin(label, part_ids)], minlength=len(cameras))
        return [None if c is None else int(seen[i]) for i, c in enumerate(counts)]

    @cached_property
    def _part_outline(self) -> np.ndarray | None:
        """The vertices of the convex hull of the links the joint moves, at q = 0."""
        mesh = next((m for m, _, moves in self._groups if moves), None)
        return None if mesh is None else mesh.convex_hull.vertices


def _rigid_inverse(m: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out


def settle_edges(caster: EdgeCaster, cameras: Sequence[Camera], states: Sequence[float],
                 depth: np.ndarray, ids: np.ndarray) -> None:
    """Ray cast the edge pixels of rendered (N, H, W) `depth` and `ids`, in place."""
    for i, (camera, q) in enumerate(zip(cameras, states)):
        v, u = np.nonzero(edge_pixels(depth[i], ids[i]))
        if not len(u):
            continue
        z, k = caster.cast(camera, q, u, v)
        sure = ~np.isnan(z)                       # a grazing hit keeps the render's label
        depth[i][v[sure], u[sure]], ids[i][v[sure], u[sure]] = z[sure], k[sure]
