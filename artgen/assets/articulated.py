"""The articulated object: links with meshes, joints in the world frame, kinematics.

Everything is stored in the object's world frame at the URDF zero configuration (every
joint value 0): each link's meshes, and each joint's unit axis and a point on it. That
makes scaling and normalization plain affine maps of points and axes, and it makes
forward kinematics a product of world-frame rigid motions along the tree:
``D(child) = D(parent) @ M(joint, value)``, where M rotates about the joint's axis line
(revolute, continuous) or translates along its axis (prismatic).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np
import trimesh

from artgen.assets.meshes import moved_mesh
from artgen.assets.urdf import MOVABLE_TYPES
from artgen.contract import OBJECT_RADIUS
from artgen.errors import AssetError, UsageError

#: Range used for continuous joints (which have no limits), in radians.
DEFAULT_CONTINUOUS_RANGE = (0.0, 2.0 * np.pi)


@dataclass
class MeshPart:
    """One single-material mesh of a link, in world coordinates at zero configuration."""

    name: str                 # the URDF visual's name (repeats are allowed)
    mesh: trimesh.Trimesh
    source: str = ""          # file it came from, relative to the object folder


@dataclass
class Link:
    name: str
    label: str = ""           # semantic label, e.g. "door" (from semantics.txt)
    parts: list[MeshPart] = field(default_factory=list)


def _descendants(children: dict[str, list[str]], link: str,
                 limit: int | None = None) -> list[str]:
    """`link` and the links below it, breadth first (the first `limit`)."""
    out, k = [link], 0
    while k < len(out) and (limit is None or len(out) < limit):
        out += children.get(out[k], [])
        k += 1
    return out if limit is None else out[:limit]


def joint_motion(kind: str, axis, origin, value: float) -> np.ndarray:
    """4x4 rigid motion of a joint of type `kind` about/along `axis` (through the point
    `origin`) for a physical value (radians or length); identity for fixed joints."""
    m = np.eye(4)
    if kind in ("revolute", "continuous"):
        m = trimesh.transformations.rotation_matrix(value, axis, origin)
    elif kind == "prismatic":
        m[:3, 3] = value * np.asarray(axis, float) / np.linalg.norm(axis)
    return m


@dataclass
class Joint:
    """A joint, with its axis and a point on it in world coordinates at zero configuration.

    `lower`/`upper` are physical values (radians or length units); for a continuous
    joint they are the configured range and `limited` is False.
    """

    name: str
    type: str                 # revolute | prismatic | continuous | fixed
    parent: str
    child: str
    axis: np.ndarray          # unit vector, world frame
    origin: np.ndarray        # a point on the axis, world frame (meta.json's "origin")
    lower: float = 0.0
    upper: float = 0.0
    limited: bool = True
    label: str = ""           # semantic joint kind, e.g. "hinge", "slider"

    @property
    def movable(self) -> bool:
        return self.type in MOVABLE_TYPES

    @property
    def rest(self) -> float:
        """The value non-target joints are held at: the lower limit, clamped."""
        value = 0.0 if not self.limited else float(self.lower)
        return min(max(value, float(self.lower)), float(self.upper))

    @property
    def range(self) -> float:
        """The motion from q=0 to q=1: radians or length."""
        return float(self.upper - self.lower)

    def value(self, q: float) -> float:
        """Physical value for normalized state q in [0, 1]."""
        return float(self.lower + q * (self.upper - self.lower))

    def q(self, value: float) -> float:
        span = self.upper - self.lower
        return 0.0 if span == 0 else float((value - self.lower) / span)

    def motion(self, value: float) -> np.ndarray:
        """4x4 world-frame rigid motion of the child for a physical value."""
        return joint_motion(self.type, self.axis, self.origin, value)


@dataclass
class ArticulatedObject:
    """Links, joints and the tree, plus metadata; see the module docstring for frames."""

    name: str
    links: dict[str, Link]
    joints: dict[str, Joint]
    category: str = ""
    source: str = ""
    meta: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    # ---- the tree -------------------------------------------------------------------
    @property
    def root(self) -> str:
        children = {j.child for j in self.joints.values()}
        return next(name for name in self.links if name not in children)

    def joint_order(self) -> list[Joint]:
        """Joints from the root outwards (a parent's joint before its children's)."""
        by_parent: dict[str, list[Joint]] = {}
        for j in self.joints.values():
            by_parent.setdefault(j.parent, []).append(j)
        order, stack = [], [self.root]
        while stack:
            link = stack.pop()
            for j in by_parent.get(link, []):
                order.append(j)
                stack.append(j.child)
        return order

    def _children(self) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {}
        for j in self.joints.values():
            out.setdefault(j.parent, []).append(j.child)
        return out

    def moved_links(self, joint: str) -> list[str]:
        """The child of `joint` and all its descendants (parents before children): what
        the joint moves."""
        return _descendants(self._children(), self.joints[joint].child)

    def moved_summary(self, shown: int = 4) -> dict[str, tuple[list[str], int]]:
        """For every joint at once, in time linear in the links (a 10,000-link chain
        too): the first `shown` links it moves and how many it moves."""
        children, size = self._children(), {}
        for j in reversed(self.joint_order()):        # children before parents
            size[j.child] = 1 + sum(size[c] for c in children.get(j.child, []))
        return {j.name: (_descendants(children, j.child, shown), size[j.child])
                for j in self.joints.values()}

    def movable_joints(self) -> list[Joint]:
        return [j for j in self.joint_order() if j.movable]

    # ---- state ----------------------------------------------------------------------
    def values(self, q: Mapping[str, float] | None = None,
               values: Mapping[str, float] | None = None) -> dict[str, float]:
        """Physical value of every movable joint: rest, overridden by `q` or `values`."""
        out = {j.name: j.rest for j in self.movable_joints()}
        for name, qi in (q or {}).items():
            if not 0.0 <= qi <= 1.0:
                raise UsageError(f"joint '{name}': q={qi} is outside [0, 1]")
            out[self._movable(name).name] = self.joints[name].value(qi)
        for name, v in (values or {}).items():
            out[self._movable(name).name] = float(v)
        return out

    def _movable(self, name: str) -> Joint:
        if name not in self.joints:
            raise UsageError(f"{self.name}: no joint '{name}' (joints: "
                           f"{', '.join(self.joints)})")
        joint = self.joints[name]
        if not joint.movable:
            raise UsageError(f"{self.name}: joint '{name}' is {joint.type}, not movable")
        return joint

    def link_transforms(self, q: Mapping[str, float] | None = None,
                        values: Mapping[str, float] | None = None) -> dict[str, np.ndarray]:
        """World-frame displacement (4x4) of each link from its zero-configuration pose."""
        vals = self.values(q, values)
        out = {self.root: np.eye(4)}
        for j in self.joint_order():
            out[j.child] = out[j.parent] @ j.motion(vals.get(j.name, 0.0))
        return out

    def part_motion(self, joint: str, q: float) -> np.ndarray:
        """World motion (4x4) of `joint`'s part from q=0 to q, other joints at rest."""
        return self.part_mover(joint, start=0.0)(q)

    def part_mover(self, joint: str, held: Mapping[str, float] | None = None,
                   start: float | None = None) -> Callable[[float], np.ndarray]:
        """q -> the world motion (4x4) of `joint`'s part from where it is with the joint
        at q = `start` (None: at rest), the others at rest or at `held` (q per joint):
        the tree walked once, then one joint's motion per state (every link the joint
        moves moves by it)."""
        j = self._movable(joint)
        posed = self.link_transforms(q={**(held or {}),
                                        **({} if start is None else {joint: start})})
        base, back = posed[j.parent], np.linalg.inv(posed[j.child])
        return lambda q: base @ j.motion(j.value(q)) @ back

    # ---- geometry -------------------------------------------------------------------
    def link_hull(self, link: str) -> np.ndarray:
        """The vertices of `link`'s convex hull at zero configuration (kept: sweeps ask
        for them often, and a copy made by `transformed` maps them instead of
        recomputing: an affine map keeps a hull's vertices its hull's)."""
        hulls = self._kept_hulls()
        if link not in hulls:
            hulls[link] = _hull_points(self.link_vertices(link))
        return hulls[link]

    def _kept_hulls(self) -> dict[str, np.ndarray]:
        return self.__dict__.setdefault("_hulls", {})

    def link_vertices(self, link: str) -> np.ndarray:
        parts = self.links[link].parts
        if not parts:
            return np.zeros((0, 3))
        return np.concatenate([p.mesh.vertices for p in parts])

    def posed_mesh(self, q: Mapping[str, float] | None = None,
                   values: Mapping[str, float] | None = None
                   ) -> tuple[trimesh.Trimesh, np.ndarray, list[str]]:
        """All geometry posed at a state, one mesh; returns (mesh, face_link, link_names).

        `face_link[i]` indexes `link_names` for face i.
        """
        transforms = self.link_transforms(q, values)
        names = list(self.links)
        verts, faces, face_link, offset = [], [], [], 0
        for k, name in enumerate(names):
            for part in self.links[name].parts:
                v = trimesh.transform_points(part.mesh.vertices, transforms[name])
                verts.append(v)
                faces.append(part.mesh.faces + offset)
                face_link.append(np.full(len(part.mesh.faces), k))
                offset += len(v)
        mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)
        return mesh, np.concatenate(face_link), names

    def sweep_points(self, joint: str | None, steps: int | None = None,
                     q_range: tuple[float, float] = (0.0, 1.0),
                     held: Mapping[str, float] | None = None,
                     moved_only: bool = False) -> np.ndarray:
        """The convex hull's vertices of every link (with `moved_only`, of the links
        `joint` moves) at states sampled over `joint`'s range of q (joint None: at
        rest, for static objects).

        Other joints are at rest, or at the states `held` gives them (q per joint).
        Revolute sweeps are sampled at <= 2 degree steps; prismatic motion is linear,
        so its two ends bound it. Hull vertices suffice: bounds and farthest-point
        distances are attained on them, and a convex set is in a camera's frame (a
        convex frustum) when they are; the hull of all the links' hulls, not each
        link's, since plans test every camera draw against them.
        """
        held = dict(held or {})
        if joint is None:
            rest = self.link_transforms(q=held)
            return _hull_points(np.concatenate([
                trimesh.transform_points(self.link_hull(n), rest[n]) for n in self.links]))
        j = self._movable(joint)
        moved = set(self.moved_links(joint))
        if steps is None:
            span = np.degrees(abs(j.upper - j.lower) * (q_range[1] - q_range[0]))
            steps = 2 if j.type == "prismatic" else max(2, int(np.ceil(span / 2)) + 1)
        rest = self.link_transforms(q=held)
        points = [trimesh.transform_points(self.link_hull(n), rest[n])
                  for n in self.links if n not in moved and not moved_only]
        part = _hull_points(np.concatenate(      # the part at rest, moved rigidly by q
            [trimesh.transform_points(self.link_hull(n), rest[n]) for n in moved]))
        mover = self.part_mover(joint, held)
        points += [trimesh.transform_points(part, mover(q))
                   for q in np.linspace(q_range[0], q_range[1], steps)]
        return _hull_points(np.concatenate(points))

    def bounds(self, joint: str | None = None,
               q_range: tuple[float, float] = (0.0, 1.0)) -> np.ndarray:
        """(2, 3) axis-aligned bounds at rest, or swept over `joint` for q in `q_range`."""
        if joint is None:
            rest = self.link_transforms()
            pts = [trimesh.transform_points(self.link_vertices(n), rest[n]) for n in self.links]
            return _aabb(np.concatenate(pts))
        return _aabb(self.sweep_points(joint, q_range=q_range))

    def normalization(self, joint: str | None, held: Mapping[str, float] | None = None
                      ) -> tuple[np.ndarray, float]:
        """(centre, scale) of the design contract: world = (p - centre) * scale.

        centre is the centre of the box swept over `joint`'s range (the other joints
        at rest or `held`); scale puts the farthest vertex of the sweep at distance 0.5.
        """
        pts = self.sweep_points(joint, held=held)
        box = _aabb(pts)
        centre = box.mean(axis=0)
        radius = float(np.linalg.norm(pts - centre, axis=1).max())
        if radius <= 0:
            raise AssetError(self.source or self.name, "the object has no extent")
        return centre, OBJECT_RADIUS / radius

    def with_links(self, links: dict[str, Link]) -> "ArticulatedObject":
        """A copy with `links` in place of the links (the same geometry drawn another
        way: its kept hulls are shared)."""
        out = copy.copy(self)
        out.links, out.meta, out.warnings = links, dict(self.meta), list(self.warnings)
        out._hulls = self._kept_hulls()
        return out

    # ---- affine maps ----------------------------------------------------------------
    def transformed(self, linear: np.ndarray, offset: np.ndarray | None = None
                    ) -> "ArticulatedObject":
        """A copy with every point p mapped to ``linear @ p + offset``.

        `linear` is any invertible 3x3 (per-axis scale, similarity). Joint lines map as
        lines: origins as points, axes as directions (renormalized), and prismatic
        ranges scale by how much the map stretches the axis, so the motion is the
        motion of the mapped object.
        """
        linear = np.asarray(linear, dtype=float)
        offset = np.zeros(3) if offset is None else np.asarray(offset, dtype=float)
        matrix = np.eye(4)
        matrix[:3, :3] = linear
        matrix[:3, 3] = offset
        out = copy.copy(self)
        out._hulls = {n: self.link_hull(n) @ linear.T + offset   # made once, on the source
                      for n in self.links}
        out.links = {}
        for name, link in self.links.items():
            parts = []
            for p in link.parts:
                parts.append(MeshPart(p.name, moved_mesh(p.mesh, matrix), p.source))
            out.links[name] = Link(link.name, link.label, parts)
        out.joints = {}
        for name, j in self.joints.items():
            stretched = linear @ j.axis
            stretch = float(np.linalg.norm(stretched))
            nj = copy.copy(j)
            nj.axis = stretched / stretch
            nj.origin = linear @ j.origin + offset
            if j.type == "prismatic":
                nj.lower, nj.upper = j.lower * stretch, j.upper * stretch
            out.joints[name] = nj
        out.meta = dict(self.meta)
        out.warnings = list(self.warnings)
        return out


def _aabb(points: np.ndarray) -> np.ndarray:
    return np.stack([points.min(axis=0), points.max(axis=0)])


def _hull_points(points: np.ndarray) -> np.ndarray:
    """Vertices of the convex hull (what bounds and farthest-point queries need)."""
    if len(points) < 5:
        return points
    try:
        from scipy.spatial import ConvexHull
        return points[ConvexHull(points).vertices]
    except Exception:  # flat or degenerate point sets: keep them all
        return points
