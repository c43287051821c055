"""Which links are seen from where: one set of label passes per object, for every joint.

A :class:`VisibilityMap` holds, for an object as loaded (before augmentation), the
area of every link seen in small orthographic link-ID images from a fixed spread of
directions around it (`DIRECTIONS` on the sphere), with every movable joint at each
of a few states (0 and 1, the ends of every range, and the states a plan renders).
The images are ray cast (Embree through trimesh, one ray per pixel centre): a GL
label pass pays its per-link draw calls in Python, which on a 59-link remote is 0.1 s
an image. A keyboard's 115 keys cost one set of images, not 115 searches.

A variant is the object scaled per axis and normalized, `x' = M x + t` with `M`
diagonal, so a ray along `v` through the variant is a ray along `M^-1 v` through the
object, and what a direction sees of a link scales by `det(M) |M^-1 v|` in area
(exact at the zero configuration, close elsewhere). :func:`part_screen` turns the map
into the most pixels of the part a camera of the variant can see, at its resolution.
Plans use it to screen camera draws (:func:`artgen.render.plan.make_plan`): a draw the
map says cannot show `min_part_pixels` is passed over without a label pass. The map is
a screen, never a verdict: every camera a plan keeps is measured by a real label pass.
"""
from __future__ import annotations

import hashlib
import io
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from artgen.cameras import Camera
from artgen.files import write_bytes
from artgen.render.plan import SCREEN_SLACK
from artgen.render.scene import posed_mesh

DIRECTIONS = 162          # directions around the object (a Fibonacci sphere)
SIZE = 128                # pixels a side of each orthographic label pass
NEAREST = 4               # a camera's direction looks up the largest of its nearest
RESOLVED = 4.0            # map pixels a part must reach somewhere for the map to judge it
ZOOM = 24                 # rays a side over a part's own outline, for a part it does not


def sphere_directions(n: int = DIRECTIONS) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (a Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5 ** 0.5) * k
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def map_states(states: Sequence[float] = ()) -> tuple[float, ...]:
    """The joint states a map is drawn at: both ends, the middle and `states`."""
    return tuple(sorted({0.0, 0.5, 1.0, *(float(q) for q in states)}))


@dataclass
class VisibilityMap:
    """Per state, direction and link: the link's area seen (object units squared).

    A part too small for the map's pixels (under RESOLVED of them from every direction:
    a remote's smallest buttons) is surveyed again on its own, its rays spread over its
    own outline from each direction (`ZOOM` x `ZOOM`), against the whole object."""

    link_names: list[str]
    states: np.ndarray            # (S,) q of every movable joint at once
    directions: np.ndarray        # (D, 3) unit vectors from the object towards the eye
    areas: np.ndarray             # (S, D, L)
    pixel_area: float             # object units squared of one map pixel
    centre: np.ndarray            # the sphere the images were taken of
    radius: float
    meshes: list = field(default_factory=list, repr=False)   # per state (mesh, face link)
    zoomed: dict = field(default_factory=dict, repr=False)   # links -> (S, D) areas

    def part_areas(self, links: Sequence[str]) -> np.ndarray:
        """(S, D) area of `links` seen from each direction at each state."""
        index = [self.link_names.index(n) for n in links]
        areas = self.areas[:, :, index].sum(2)
        if areas.max() >= RESOLVED * self.pixel_area or not self.meshes:
            return areas
        key = tuple(sorted(index))
        if key not in self.zoomed:
            self.zoomed[key] = self._zoom(index)
        return self.zoomed[key]

    def part_area(self, links: Sequence[str], qs: np.ndarray, towards: np.ndarray
                  ) -> np.ndarray:
        """(N,) the most of `links`' area seen from near each direction `towards[i]`
        (unit, object frame) at the two map states around `qs[i]`: an upper estimate,
        as a screen needs."""
        areas = self.part_areas(links)
        s = np.searchsorted(self.states, np.asarray(qs, float))
        hi, lo = np.minimum(s, len(self.states) - 1), np.maximum(s - 1, 0)
        near = np.argpartition(-(towards @ self.directions.T), NEAREST, axis=1)[:, :NEAREST]
        return np.maximum(areas[hi[:, None], near], areas[lo[:, None], near]).max(1)

    def _zoom(self, index: list[int]) -> np.ndarray:
        out = np.zeros((len(self.states), len(self.directions)))
        cell = (np.arange(ZOOM) + 0.5) / ZOOM
        for s, (mesh, face_link) in enumerate(self.meshes):
            mine = np.isin(face_link, index)
            points = mesh.vertices[mesh.faces[mine]].reshape(-1, 3)
            if not len(points):
                continue
            origins, steps, owner = [], [], []
            for d, u in enumerate(self.directions):
                x, y = _basis(u)
                px, py = points @ x, points @ y
                (x0, x1), (y0, y1) = (px.min(), px.max()), (py.min(), py.max())
                gx, gy = np.meshgrid(x0 + (x1 - x0) * cell, y0 + (y1 - y0) * cell)
                base = self.centre + 2 * self.radius * u - (self.centre @ x) * x \
                    - (self.centre @ y) * y
                origins.append(base + gx.reshape(-1, 1) * x + gy.reshape(-1, 1) * y)
                steps.append(np.broadcast_to(-u, (ZOOM * ZOOM, 3)))
                owner.append(np.full(ZOOM * ZOOM, d))
                out[s, d] = (x1 - x0) * (y1 - y0) / ZOOM ** 2       # a ray's share, for now
            tri = mesh.ray.intersects_first(np.concatenate(origins), np.concatenate(steps))
            hit = tri >= 0
            hit[hit] = mine[tri[hit]]
            out[s] *= np.bincount(np.concatenate(owner)[hit], minlength=len(self.directions))
        return out


def _basis(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors that make a right-handed frame with the unit `u`."""
    x = np.cross([0.0, 0.0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0.0, 0.0], u)
    x /= np.linalg.norm(x)
    return x, np.cross(u, x)


def _posed(obj, names: list[str], qs: Sequence[float]) -> list:
    """Per state, `obj` posed as one mesh (every movable joint at that q), face -> link."""
    posed = []
    for q in qs:
        moved = obj.link_transforms(q={j.name: q for j in obj.movable_joints()})
        posed.append(posed_mesh(obj, names, [moved[n] for n in names]))
    return posed


def survey(obj, states: Sequence[float] = (), size: int = SIZE,
           directions: int = DIRECTIONS) -> VisibilityMap:
    """The visibility map of `obj` (as loaded) at `map_states(states)`: `directions`
    orthographic images of `size` x `size` pixel-centre rays per state."""
    names = list(obj.links)
    qs = map_states(states)
    posed = _posed(obj, names, qs)
    toward = sphere_directions(directions)
    areas = np.zeros((len(qs), len(toward), len(names)))
    if posed[0][0] is None:                     # no faces: nothing is seen from anywhere
        return VisibilityMap(names, np.array(qs), toward, areas, 1.0, np.zeros(3), 1.0)
    points = np.concatenate([mesh.vertices for mesh, _ in posed])
    centre = 0.5 * (points.min(0) + points.max(0))
    radius = 1.02 * float(np.linalg.norm(points - centre, axis=1).max())
    grid = (np.arange(size) + 0.5) / size * 2 - 1
    gx, gy = (g.ravel()[:, None] for g in np.meshgrid(grid, grid))
    pixel_area = (2 * radius / size) ** 2
    for s, (mesh, face_link) in enumerate(posed):
        for d, u in enumerate(toward):
            x, y = _basis(u)
            origins = centre + 2 * radius * u + radius * (gx * x + gy * y)
            tri = mesh.ray.intersects_first(origins, np.broadcast_to(-u, origins.shape))
            areas[s, d] = np.bincount(face_link[tri[tri >= 0]], minlength=len(names))
    return VisibilityMap(names, np.array(qs), toward, areas * pixel_area, pixel_area,
                         centre, radius, posed)


#: what a kept map file was surveyed with; a file of another is surveyed again
MAP_FORMAT = f"artgen-visibility-1/{DIRECTIONS}/{SIZE}"
_ARRAYS = ("states", "directions", "areas", "centre")


def map_name(obj, states: Sequence[float] = ()) -> str:
    """The file name of `obj`'s map at `states`: a digest of the object's geometry and
    joints, the states and MAP_FORMAT (an object changed on disk is surveyed again)."""
    h = hashlib.sha256(f"{MAP_FORMAT}|{map_states(states)}".encode())
    for name, link in obj.links.items():
        h.update(f"|link {name}".encode())
        for part in link.parts:
            h.update(np.ascontiguousarray(part.mesh.vertices, "<f8").tobytes())
            h.update(np.ascontiguousarray(part.mesh.faces, "<i8").tobytes())
    for j in obj.joints.values():
        h.update(f"|joint {j.name} {j.type} {j.parent} {j.child} {j.lower!r} "
                 f"{j.upper!r}".encode())
        h.update(np.asarray([*j.axis, *j.origin], "<f8").tobytes())
    return f"{h.hexdigest()[:32]}.npz"


def save_map(vmap: VisibilityMap, path: Path) -> None:
    """Write `vmap` (its arrays; no meshes, no pickles) to `path` atomically."""
    buffer = io.BytesIO()
    np.savez(buffer, format=np.array(MAP_FORMAT), links=np.array(vmap.link_names),
             pixel_area=np.array(vmap.pixel_area), radius=np.array(vmap.radius),
             **{k: getattr(vmap, k) for k in _ARRAYS})
    write_bytes(path, buffer.getvalue())


def load_map(path: Path, obj) -> VisibilityMap | None:
    """The map of `obj` kept at `path` (its meshes posed again), or None when there is
    none or it is not a whole map of `obj` in MAP_FORMAT (it is then surveyed again)."""
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in ("format", "links", "pixel_area", "radius", *_ARRAYS)}
    except (OSError, ValueError, KeyError, zipfile.BadZipFile):
        return None
    names = list(obj.links)
    if str(data["format"]) != MAP_FORMAT or list(data["links"]) != names \
            or data["areas"].shape[1:] != (DIRECTIONS, len(names)) \
            or data["areas"].shape[0] != len(data["states"]):
        return None
    posed = _posed(obj, names, data["states"])
    return VisibilityMap(names, data["states"], data["directions"], data["areas"],
                         float(data["pixel_area"]), data["centre"], float(data["radius"]),
                         posed if posed and posed[0][0] is not None else [])


class PartScreen:
    """The most pixels of a variant's part a camera can show, from the map of the
    object the variant was drawn from (see the module docstring)."""

    def __init__(self, vmap: VisibilityMap, variant, links: list[str]):
        self.vmap, self.links = vmap, links
        self.m = variant.norm_scale * np.asarray(variant.scale, float)   # x' = m * x + t
        part = variant.object.sweep_points(variant.joint, moved_only=True)
        self.centre = 0.5 * (part.min(0) + part.max(0))

    def __call__(self, cameras: Sequence[Camera], states: Sequence[float]) -> np.ndarray:
        """Per camera (at its q): the part's pixels it can show at most."""
        v = np.array([c.c2w[:3, 3] for c in cameras]) - self.centre
        z = np.linalg.norm(v, axis=1)
        u = v / z[:, None] / self.m                              # M^-1 of the unit v
        length = np.linalg.norm(u, axis=1)
        stretch = np.prod(self.m) * length                       # area: object -> variant
        area = self.vmap.part_area(self.links, states, u / length[:, None]) * stretch
        f = np.array([0.5 * (c.fx + c.fy) for c in cameras])
        return area * (f / z) ** 2

    def most(self, height: int, fov_deg: float, distance: float) -> float:
        """The most pixels any camera can show: the part's largest area from any map
        direction, stretched as much as the variant's scale can, seen by the longest
        focal length (`height` pixels, the narrowest `fov_deg`) from `distance`."""
        area = float(self.vmap.part_areas(self.links).max())
        stretch = float(np.prod(self.m) / self.m.min())
        f = 0.5 * height / np.tan(np.radians(fov_deg) / 2)
        return area * stretch * (f / max(distance, 1e-3)) ** 2


def part_screen(vmap: VisibilityMap, variant) -> PartScreen | None:
    """`variant`'s screen from the map of the object it was drawn from; None when the
    map cannot say (other joints held away from rest, a static variant)."""
    if variant.is_static or variant.held:
        return None
    return PartScreen(vmap, variant, variant.object.moved_links(variant.joint))


#: a ray-checked draw is passed over when its pixel-centre rays count under this share
#: of min_part_pixels (they are the labels' own rule; a grazing ray keeps the render's
#: label, so a little is left to spare)
RAY_SHARE = 0.8
#: the most rays a check casts for one draw (a part larger in the image is left to the
#: label pass, which it will likely pass)
RAY_PIXELS = 1024


class RayChecked:
    """A map's screen, and for each draw it lets through, the part's pixels counted by
    pixel-centre rays over the part's outline in the image (`rays(cameras, states)`:
    per camera a count, or None when too large to cast; a small part: a few dozen
    rays): a draw the map judges
    only roughly (a button that shows 6-11 pixels where 12 are required) is ruled out
    without a label pass, and a search whose slots cannot reach the required count
    ends at once. Values are on the map's scale (compared with SCREEN_SLACK of
    `least`, min_part_pixels)."""

    def __init__(self, screen: PartScreen, rays, least: int):
        self.screen, self.rays, self.least = screen, rays, least
        self.centre = screen.centre

    def most(self, height: int, fov_deg: float, distance: float) -> float:
        return self.screen.most(height, fov_deg, distance)

    def __call__(self, cameras: Sequence[Camera], states: Sequence[float]) -> np.ndarray:
        shown = np.asarray(self.screen(cameras, states), float)
        check = np.flatnonzero(shown >= SCREEN_SLACK * self.least)
        if len(check):
            counted = self.rays([cameras[i] for i in check], [float(states[i]) for i in check])
            for i, n in zip(check, counted):
                if n is not None:
                    shown[i] = min(shown[i], n * SCREEN_SLACK / RAY_SHARE)
        return shown
