"""Loading a PartNet-Mobility object folder into an :class:`ArticulatedObject`.

A folder holds ``mobility.urdf``, ``textured_objs/`` (OBJ+MTL), ``images/`` (textures),
and optionally ``meta.json`` (category), ``semantics.txt`` (link labels) and
``mobility_v2.json``. What is fatal and what is repaired:

fatal (AssetError)   everything :mod:`artgen.assets.urdf` rejects; an object with no
                     loadable geometry at all
repaired, warned     a visual whose mesh file is missing or does not parse (dropped);
                     a texture image that is missing (the material keeps its colour);
                     a non-unit joint axis (normalized); unreadable meta.json or
                     semantics.txt lines (ignored)
repaired silently    doubled faces (one kept); ``-0.0``; ``<limit>`` without
                     effort/velocity; continuous joints without limits (configured
                     range); empty helper links; collision elements (ignored)
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from artgen.assets.articulated import (
    DEFAULT_CONTINUOUS_RANGE,
    ArticulatedObject,
    Joint,
    Link,
    MeshPart,
)
from artgen.assets.meshes import LoadedMesh, load_mesh_file, moved_mesh
from artgen.assets.partnet_folder import PartNetFolder
from artgen.assets.urdf import read as read_urdf
from artgen.errors import AssetError, DataError
from artgen.files import parse_json


def _primitive(geometry) -> trimesh.Trimesh | None:
    if geometry.box is not None:
        return trimesh.creation.box(geometry.box.size)
    if geometry.cylinder is not None:
        return trimesh.creation.cylinder(geometry.cylinder.radius, geometry.cylinder.length)
    if geometry.sphere is not None:
        return trimesh.creation.icosphere(radius=geometry.sphere.radius)
    return None


def _clean(v: np.ndarray) -> np.ndarray:
    """Zero the round-off of rotations (and -0.0) so printed axes read as written."""
    return np.where(np.abs(v) < 1e-12, 0.0, v)


def read_semantics(path: Path, warnings: list[str]) -> dict[str, tuple[str, str]]:
    """``link_0 hinge door`` lines -> {link: (joint kind, part label)}."""
    out = {}
    if not path.is_file():
        return out
    for number, line in enumerate(_read_text(path, warnings).splitlines(), 1):
        words = line.split()
        if not words:
            continue
        if len(words) < 3:
            warnings.append(f"{path}:{number}: expected 'link kind label', got '{line}'")
            continue
        out[words[0]] = (words[1], " ".join(words[2:]))
    return out


def _read_text(path: Path, warnings: list[str]) -> str:
    """A text file as UTF-8; bytes that are not are replaced, with a warning."""
    data = path.read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        warnings.append(f"{path}: not UTF-8 ({e.reason} at byte {e.start}); undecodable "
                        "bytes replaced")
        return data.decode("utf-8", errors="replace")


def _read_json(path: Path, warnings: list[str]):
    if not path.is_file():
        return None
    try:
        return parse_json(_read_text(path, warnings), str(path))
    except DataError as e:
        warnings.append(f"{e}; ignored")
        return None


def load_object(folder: str | Path,
                continuous_range: tuple[float, float] = DEFAULT_CONTINUOUS_RANGE
                ) -> ArticulatedObject:
    """Load a PartNet-Mobility-format folder (real or procedural).

    Repairs are listed in the returned object's ``warnings`` (callers log or record
    them); fatal problems raise AssetError.
    """
    found = _Read(folder, continuous_range)
    cache: dict[Path, LoadedMesh | AssetError] = {}
    links = {link.name: Link(link.name, found.semantics.get(link.name, ("", ""))[1],
                             _link_parts(link, found.poses[link.name], found.layout.path,
                                         found.layout.urdf, cache, found.warnings))
             for link in found.robot.links}
    doubled = _mesh_warnings(cache, found.warnings)
    if not any(link.parts for link in links.values()):
        raise AssetError(found.layout.urdf, "no visual geometry could be loaded")
    mobility = _read_json(found.layout.path / "mobility_v2.json", found.warnings)
    obj = found.object(links, {"meta": found.meta, "mobility_v2": mobility,
                               "doubled_faces_removed": doubled, "mesh_files": len(cache)})
    check_ranges(obj, found.layout.urdf)
    return obj


def read_articulation(folder: str | Path,
                      continuous_range: tuple[float, float] = DEFAULT_CONTINUOUS_RANGE
                      ) -> ArticulatedObject:
    """The object's category, links and joints from ``mobility.urdf``, ``meta.json``
    and ``semantics.txt`` alone, without reading a mesh: what a build plan needs, in a
    few milliseconds. Its links have no parts; the full :func:`load_object` (which may
    still refuse the object, e.g. for having no loadable mesh) runs in the workers."""
    found = _Read(folder, continuous_range)
    links = {link.name: Link(link.name, found.semantics.get(link.name, ("", ""))[1], [])
             for link in found.robot.links}
    return found.object(links, {"meta": found.meta})


class _Read:
    """What both readings share: the validated URDF, link poses, semantics, joints,
    meta.json and the warnings so far."""

    def __init__(self, folder, continuous_range):
        self.layout = PartNetFolder(folder)
        if not self.layout.path.is_dir():
            raise AssetError(self.layout.path, "object folder does not exist")
        self.robot = read_urdf(self.layout.urdf).robot
        self.warnings: list[str] = []
        self.poses = link_poses(self.robot)
        self.semantics = read_semantics(self.layout.semantics, self.warnings)
        self.joints = {j.name: _joint(j, self.poses, self.semantics, continuous_range,
                                      self.layout.urdf, self.warnings)
                       for j in self.robot.joints}
        self.meta = _read_json(self.layout.meta, self.warnings) or {}

    def object(self, links: dict, meta: dict) -> ArticulatedObject:
        return ArticulatedObject(name=self.layout.path.name, links=links, joints=self.joints,
                                 category=str(self.meta.get("model_cat", "")),
                                 source=str(self.layout.path), meta=meta,
                                 warnings=self.warnings)


def link_poses(robot) -> dict[str, np.ndarray]:
    """Each link's pose in the zero configuration (4x4, root frame), root outwards."""
    children = {j.child for j in robot.joints}
    root = next(link.name for link in robot.links if link.name not in children)
    poses = {root: np.eye(4)}
    by_parent: dict[str, list] = {}
    for j in robot.joints:
        by_parent.setdefault(j.parent, []).append(j)
    stack = [root]
    while stack:                                     # every joint once, parents first
        for j in by_parent.get(stack.pop(), []):
            origin = np.eye(4) if j.origin is None else j.origin
            poses[j.child] = poses[j.parent] @ origin
            stack.append(j.child)
    return poses


def _joint(j, poses: dict, semantics: dict, continuous_range, urdf_path: Path,
           warnings: list[str]) -> Joint:
    """A URDF joint in the root frame: unit axis, origin, limits (-0.0 made 0.0)."""
    axis_local = np.array([1.0, 0.0, 0.0]) if j.axis is None else np.asarray(j.axis, float)
    norm = np.linalg.norm(axis_local)
    if abs(norm - 1.0) > 1e-6 and j.type != "fixed":
        warnings.append(f"{urdf_path}: joint '{j.name}': axis {axis_local.tolist()} "
                        f"is not unit length; normalized")
    axis = poses[j.child][:3, :3] @ (axis_local / norm)
    limited = j.type in ("revolute", "prismatic")
    if limited:
        lower = float(j.limit.lower or 0.0) + 0.0   # + 0.0 turns -0.0 into 0.0
        upper = float(j.limit.upper or 0.0) + 0.0
    elif j.type == "continuous":
        lower, upper = (float(v) for v in continuous_range)
    else:
        lower = upper = 0.0
    return Joint(name=j.name, type=j.type, parent=j.parent, child=j.child,
                 axis=_clean(axis), origin=_clean(poses[j.child][:3, 3]),
                 lower=lower, upper=upper, limited=limited,
                 label=semantics.get(j.child, ("", ""))[0])


def _link_parts(link, pose: np.ndarray, folder: Path, urdf_path: Path, cache: dict,
                warnings: list[str]) -> list[MeshPart]:
    """The mesh pieces of one link's visuals, posed; a visual that cannot be used (no
    geometry, a mesh outside the folder or unreadable) is dropped with a warning. Mesh
    files are read once (`cache`: path -> LoadedMesh or its AssetError)."""
    parts = []
    root = folder.resolve()
    for visual in link.visuals:
        origin = np.eye(4) if visual.origin is None else visual.origin
        name = visual.name or link.name
        where = f"{urdf_path}: link '{link.name}' visual '{name}'"
        geometry = visual.geometry
        if geometry.mesh is None:
            mesh = _primitive(geometry)
            if mesh is None:
                warnings.append(f"{where}: no geometry; dropped")
                continue
            parts.append(MeshPart(name, moved_mesh(mesh, pose @ origin), "primitive"))
            continue
        path = (folder / geometry.mesh.filename).resolve()
        if not path.is_relative_to(root):
            warnings.append(f"{where}: mesh '{geometry.mesh.filename}' is outside the "
                            f"object folder ({path}); refused")
            continue
        if path not in cache:
            try:
                cache[path] = load_mesh_file(path, folder)
            except AssetError as e:
                cache[path] = e
        loaded = cache[path]
        if isinstance(loaded, AssetError):
            warnings.append(f"{where}: {loaded.problem} ({geometry.mesh.filename}); dropped")
            continue
        transform = pose @ origin
        if geometry.mesh.scale is not None:
            transform = transform @ np.diag(list(np.broadcast_to(geometry.mesh.scale, 3)) + [1.0])
        parts += [MeshPart(name, moved_mesh(piece, transform), geometry.mesh.filename)
                  for piece in loaded.pieces]
    return parts


def _mesh_warnings(cache: dict, warnings: list[str]) -> int:
    """Add the mesh files' repairs to `warnings`; returns the doubled faces removed."""
    doubled = 0
    for path, loaded in cache.items():
        if isinstance(loaded, LoadedMesh):
            doubled += loaded.doubled_faces_removed
            for texture in loaded.missing_textures:
                warnings.append(f"{path}: texture '{texture}' not found; material keeps "
                                f"its colour")
            for texture in loaded.unreadable_textures:
                warnings.append(f"{path}: texture '{texture}' is not a readable image; "
                                "material keeps its colour")
            if loaded.nonfinite_faces_dropped:
                warnings.append(f"{path}: {loaded.nonfinite_faces_dropped} faces with NaN "
                                "or infinite vertices dropped")
    return doubled


MAX_TURNS = 4                # a revolute range of more turns than this is not a joint
MAX_TRAVEL = 100             # nor a prismatic one travelling this many object sizes


def check_ranges(obj: ArticulatedObject, path: Path) -> None:
    """Refuse joint ranges no real object has (they overflow normalization): revolute
    limits beyond MAX_TURNS turns, prismatic ones beyond MAX_TRAVEL times the object's
    size."""
    points = np.concatenate([obj.link_vertices(n) for n in obj.links])
    size = float(np.linalg.norm(points.max(0) - points.min(0)))     # zero configuration
    for j in obj.joints.values():
        if not j.limited:
            continue
        where = f'<joint name="{j.name}">'
        if j.type == "revolute" and max(abs(j.lower), abs(j.upper)) > MAX_TURNS * 2 * np.pi:
            raise AssetError(path, f"revolute limits [{j.lower:.4g}, {j.upper:.4g}] rad "
                             f"span more than {MAX_TURNS} turns", where)
        if j.type == "prismatic" and max(abs(j.lower), abs(j.upper)) > MAX_TRAVEL * size:
            raise AssetError(path, f"prismatic limits [{j.lower:.4g}, {j.upper:.4g}] reach "
                             f"beyond {MAX_TRAVEL} times the object's size ({size:.3g})",
                             where)
