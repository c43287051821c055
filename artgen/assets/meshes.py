"""Loading visual meshes as single-material pieces, coping with PartNet-Mobility quirks.

- Texture paths that leave the mesh's folder (``map_Kd ../images/texture_1.jpg``) are
  resolved anywhere inside the object folder (trimesh refuses them by default and drops
  the texture silently); names that leave the object folder are refused.
- Every face stored twice (a textured front face and an untextured back face with
  flipped winding) is reduced to one face, keeping the textured twin; renderers draw
  surfaces double-sided, so nothing becomes invisible.
"""
from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from trimesh.resolvers import FilePathResolver

from artgen.errors import AssetError


class ObjectFolderResolver(FilePathResolver):
    """Resolve names relative to a mesh file, allowing any file inside `root`."""

    def __init__(self, mesh_path: str | Path, root: str | Path):
        super().__init__(str(mesh_path), allow_anywhere=True)
        self.root = Path(root).resolve()
        self.missing: list[str] = []
        self.unreadable: list[str] = []     # texture files that are not images

    def absolute(self, name: str) -> Path:
        path = Path(super().absolute(name)).resolve()       # symlinks followed
        if not path.is_relative_to(self.root):
            raise ValueError(f"'{name}' leaves the object folder {self.root}")
        return path

    def get(self, name: str):
        try:
            data = super().get(name)
        except (FileNotFoundError, ValueError):
            self.missing.append(name)
            raise
        if Path(name).suffix.lower() not in (".mtl", ".obj") and not _is_image(data):
            self.unreadable.append(name)      # trimesh drops it without a word
        return data


def _is_image(data: bytes) -> bool:
    from PIL import Image
    try:
        with Image.open(io.BytesIO(data)):       # reads the header only
            return True
    except Exception:  # noqa: BLE001 - Pillow raises many types for a file that is no image
        return False


@dataclass
class LoadedMesh:
    """The pieces of one mesh file, and what loading them noticed."""

    pieces: list[trimesh.Trimesh]
    missing_textures: list[str]
    unreadable_textures: list[str]
    doubled_faces_removed: int
    nonfinite_faces_dropped: int = 0


def moved_mesh(mesh: trimesh.Trimesh, matrix: np.ndarray) -> trimesh.Trimesh:
    """`mesh` with its vertices mapped by the 4x4 `matrix`, sharing its material.

    ``Trimesh.copy`` deep-copies texture images (and decodes them again); materials
    are never modified in place here, so sharing them is safe and much faster.
    """
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals):
        visual = trimesh.visual.TextureVisuals(uv=visual.uv, material=visual.material)
    else:
        visual = visual.copy()
    return trimesh.Trimesh(trimesh.transform_points(mesh.vertices, matrix), mesh.faces,
                           visual=visual, process=False)


def has_texture(mesh: trimesh.Trimesh) -> bool:
    visual = mesh.visual
    return (isinstance(visual, trimesh.visual.TextureVisuals) and visual.uv is not None
            and getattr(visual.material, "image", None) is not None)


#: the largest mesh file read (PartNet-Mobility's are under 50 MB; a parser holds a few
#: times the file in memory, so a 2 GB file took 4.3 GB and 49 s before this cap)
MAX_MESH_BYTES = 512 << 20
#: the largest vertex coordinate taken (PartNet-Mobility's are metres, under 10); past
#: it a mesh is no object (1e38 made xatlas spin for good)
MAX_COORDINATE = 1e6


def check_mesh_file(path: Path, missing: str) -> None:
    """Refuse a mesh path that is not a regular file or is larger than MAX_MESH_BYTES,
    before any parser reads it."""
    if not path.is_file():
        raise AssetError(path, missing)
    size = path.stat().st_size
    if size > MAX_MESH_BYTES:
        raise AssetError(path, f"mesh file of {size / 1e6:.0f} MB is larger than the "
                         f"{MAX_MESH_BYTES >> 20} MB artgen reads (decimate it first)")


def load_mesh_file(path: str | Path, root: str | Path) -> LoadedMesh:
    """Load `path` (OBJ+MTL, GLB, PLY, ...) as a list of single-material meshes.

    Raises AssetError when the file does not exist, is too large (MAX_MESH_BYTES), does
    not parse, or holds no faces.
    """
    path = Path(path)
    check_mesh_file(path, "mesh file does not exist")
    resolver = ObjectFolderResolver(path, root)
    try:
        loaded = trimesh.load(str(path), resolver=resolver, group_material=True,
                              process=False)
    except Exception as e:  # trimesh raises many types for a broken file
        raise AssetError(path, f"mesh does not parse: {type(e).__name__}: {e}") from None
    if isinstance(loaded, trimesh.Scene):
        pieces = []
        for node in loaded.graph.nodes_geometry:
            transform, name = loaded.graph[node]
            geometry = loaded.geometry[name]
            if isinstance(geometry, trimesh.Trimesh):
                pieces.append(moved_mesh(geometry, transform))
    elif isinstance(loaded, trimesh.Trimesh):
        pieces = [loaded]
    else:
        pieces = []
    pieces, nonfinite = drop_nonfinite(pieces)
    if not pieces:
        raise AssetError(path, "mesh has no faces" + (
            f" with finite vertices ({nonfinite} faces had NaN or infinite ones)"
            if nonfinite else ""))
    extent = max(float(np.abs(m.vertices).max()) for m in pieces)
    if extent > MAX_COORDINATE:
        raise AssetError(path, f"vertex coordinates up to {extent:.3g}, beyond the "
                         f"{MAX_COORDINATE:g} any object has (a broken export?)")
    pieces, removed = remove_doubled_faces(pieces)
    missing = sorted({Path(m).name for m in resolver.missing if not m.endswith(".mtl")})
    unreadable = sorted({Path(m).name for m in resolver.unreadable})
    return LoadedMesh(pieces, missing, unreadable, removed, nonfinite)


def drop_nonfinite(pieces: list[trimesh.Trimesh]) -> tuple[list[trimesh.Trimesh], int]:
    """The pieces without the faces that touch a NaN or infinite vertex (and without
    pieces left empty), and how many faces were dropped."""
    out, dropped = [], 0
    for mesh in pieces:
        bad = ~np.isfinite(mesh.vertices).all(axis=1)
        if bad.any():
            keep = ~bad[mesh.faces].any(axis=1)
            dropped += int((~keep).sum())
            mesh = mesh.copy()
            mesh.update_faces(keep)
            mesh.remove_unreferenced_vertices()
        if len(mesh.faces):
            out.append(mesh)
    return out, dropped


#: points per unit (over the mesh's size, when it is under 1) for the doubled-face
#: check: 1 µm apart on a metre-sized object are one point, 10 pm on a 10 µm one
POINTS_PER_UNIT = 10**6


def _face_keys(mesh: trimesh.Trimesh, per_unit: float = POINTS_PER_UNIT) -> np.ndarray:
    """One row per face: its three vertex positions times `per_unit`, rounded, in a
    canonical order."""
    tri = np.round(mesh.vertices[mesh.faces] * per_unit).astype(np.int64)
    flat = tri.reshape(-1, 3)
    rank = np.lexsort((flat[:, 2], flat[:, 1], flat[:, 0]))
    position = np.empty(len(flat), dtype=np.int64)
    position[rank] = np.arange(len(flat))
    per_face = np.argsort(position.reshape(-1, 3), axis=1)
    ordered = np.take_along_axis(tri, per_face[..., None], axis=1)
    return ordered.reshape(len(tri), 9)


def remove_doubled_faces(pieces: list[trimesh.Trimesh]) -> tuple[list[trimesh.Trimesh], int]:
    """Keep one face of each set of faces on the same three points.

    Textured pieces are preferred, so the untextured back twin is the one dropped.
    Returns the pieces (empty ones removed) and the number of faces dropped.
    """
    order = sorted(range(len(pieces)), key=lambda i: not has_texture(pieces[i]))
    size = max((float(np.ptp(p.vertices, axis=0).max()) for p in pieces), default=1.0)
    per_unit = POINTS_PER_UNIT / size if 0 < size < 1 else POINTS_PER_UNIT
    keys = [_face_keys(pieces[i], per_unit) for i in order]
    _, first = np.unique(np.concatenate(keys), axis=0, return_index=True)
    keep = np.zeros(sum(len(k) for k in keys), dtype=bool)
    keep[first] = True
    result: dict[int, trimesh.Trimesh] = {}
    removed = 0
    start = 0
    for i, k in zip(order, keys):
        mask = keep[start:start + len(k)]
        start += len(k)
        mesh = pieces[i]
        if not mask.all():
            removed += int((~mask).sum())
            mesh = mesh.copy()
            mesh.update_faces(mask)
            mesh.remove_unreferenced_vertices()
        if len(mesh.faces):
            result[i] = mesh
    return [result[i] for i in sorted(result)], removed


def image_key(image) -> str:
    """A name for a texture image's content (kept on the image: hashing a 1024^2 image
    costs milliseconds)."""
    if "artgen_key" not in image.info:
        digest = hashlib.blake2b(image.tobytes(), digest_size=6).hexdigest()
        image.info["artgen_key"] = "image:" + digest
    return image.info["artgen_key"]


def material_key(mesh: trimesh.Trimesh) -> str:
    """A name for the look of a piece: its texture image's content, else its colour.

    Pieces that share a texture image (or a plain colour) share a key, so a texture
    swap changes them together.
    """
    material = getattr(mesh.visual, "material", None)
    image = getattr(material, "image", None)
    if image is not None:
        return image_key(image)
    if material is not None and hasattr(material, "main_color"):
        r, g, b, _ = (int(c) for c in material.main_color)
        return f"color:{r:02x}{g:02x}{b:02x}"
    if mesh.visual.kind == "vertex":
        return "vertex-colors"
    return "color:default"
