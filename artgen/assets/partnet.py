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

import json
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
from artgen.assets.urdf import read as read_urdf
from artgen.errors import AssetError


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
    for number, line in enumerate(path.read_text().splitlines(), 1):
        words = line.split()
        if not words:
            continue
        if len(words) < 3:
            warnings.append(f"{path}:{number}: expected 'link kind label', got '{line}'")
            continue
        out[words[0]] = (words[1], " ".join(words[2:]))
    return out


def _read_json(path: Path, warnings: list[str]):
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        warnings.append(f"{path}: not valid JSON ({e}); ignored")
        return None


def load_object(folder: str | Path,
                continuous_range: tuple[float, float] = DEFAULT_CONTINUOUS_RANGE
                ) -> ArticulatedObject:
    """Load a PartNet-Mobility-format folder (real or procedural).

    Repairs are listed in the returned object's ``warnings`` (callers log or record
    them); fatal problems raise AssetError.
    """
    folder = Path(folder)
    urdf_path = folder / "mobility.urdf"
    if not folder.is_dir():
        raise AssetError(folder, "object folder does not exist")
    urdf = read_urdf(urdf_path)
    robot = urdf.robot
    warnings: list[str] = []

    # Zero-configuration link poses, root outwards.
    children = {j.child for j in robot.joints}
    root = next(link.name for link in robot.links if link.name not in children)
    poses = {root: np.eye(4)}
    pending = list(robot.joints)
    while pending:
        ready = [j for j in pending if j.parent in poses]
        for j in ready:
            origin = np.eye(4) if j.origin is None else j.origin
            poses[j.child] = poses[j.parent] @ origin
        pending = [j for j in pending if j.child not in poses]

    semantics = read_semantics(folder / "semantics.txt", warnings)
    joints = {}
    for j in robot.joints:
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
        joints[j.name] = Joint(
            name=j.name, type=j.type, parent=j.parent, child=j.child,
            axis=_clean(axis), origin=_clean(poses[j.child][:3, 3]),
            lower=lower, upper=upper, limited=limited,
            label=semantics.get(j.child, ("", ""))[0])

    cache: dict[Path, LoadedMesh | AssetError] = {}
    links = {}
    for link in robot.links:
        parts = []
        for visual in link.visuals:
            origin = np.eye(4) if visual.origin is None else visual.origin
            name = visual.name or link.name
            geometry = visual.geometry
            if geometry.mesh is None:
                mesh = _primitive(geometry)
                if mesh is None:
                    warnings.append(f"{urdf_path}: link '{link.name}' visual '{name}': "
                                    f"no geometry; dropped")
                    continue
                parts.append(MeshPart(name, moved_mesh(mesh, poses[link.name] @ origin),
                                      "primitive"))
                continue
            path = (folder / geometry.mesh.filename).resolve()
            if path not in cache:
                try:
                    cache[path] = load_mesh_file(path, folder)
                except AssetError as e:
                    cache[path] = e
            loaded = cache[path]
            if isinstance(loaded, AssetError):
                warnings.append(f"{urdf_path}: link '{link.name}' visual '{name}': "
                                f"{loaded.problem} ({geometry.mesh.filename}); dropped")
                continue
            transform = poses[link.name] @ origin
            if geometry.mesh.scale is not None:
                transform = transform @ np.diag(list(np.broadcast_to(geometry.mesh.scale, 3)) + [1.0])
            for piece in loaded.pieces:
                parts.append(MeshPart(name, moved_mesh(piece, transform),
                                      geometry.mesh.filename))
        links[link.name] = Link(link.name, semantics.get(link.name, ("", ""))[1], parts)

    doubled = 0
    for path, loaded in cache.items():
        if isinstance(loaded, LoadedMesh):
            doubled += loaded.doubled_faces_removed
            for texture in loaded.missing_textures:
                warnings.append(f"{path}: texture '{texture}' not found; material keeps "
                                f"its colour")
    if not any(link.parts for link in links.values()):
        raise AssetError(urdf_path, "no visual geometry could be loaded")

    meta = _read_json(folder / "meta.json", warnings) or {}
    mobility = _read_json(folder / "mobility_v2.json", warnings)
    return ArticulatedObject(
        name=folder.name, links=links, joints=joints,
        category=str(meta.get("model_cat", "")), source=str(folder),
        meta={"meta": meta, "mobility_v2": mobility, "doubled_faces_removed": doubled,
              "mesh_files": len(cache)},
        warnings=warnings)
