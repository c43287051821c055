"""Augmentation: drawing a :class:`~artgen.variant.Variant` of an object's joint.

Augmentation is per-axis scaling in the object frame (default U(0.5, 2) per axis, the
paper's practice) and texture swaps per material group (pieces that share a texture
image or a colour change together). Scaling is applied at the URDF zero configuration
with joint lines mapped as lines (see :meth:`ArticulatedObject.transformed`), so the
articulated motion is that of the scaled object for any axis direction, and prismatic
travel scales with the stretch along its axis. Pieces without UVs that get a texture
are given UVs by xatlas (in a helper process: :mod:`artgen.unwrap`). Every draw comes
from ``seed_sequence(seed, object, joint, index)`` and is recorded.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import trimesh

from artgen.assets.articulated import ArticulatedObject, Link, MeshPart
from artgen.assets.meshes import material_key
from artgen.assets.textures import TextureBank, TextureEntry
from artgen.errors import UsageError
from artgen.seeding import seed_sequence
from artgen.unwrap import Unwrapper
from artgen.variant import OTHERS, STATIC, Variant


@dataclass
class AugmentConfig:
    scale_range: tuple[float, float] = (0.5, 2.0)   # per axis, uniform
    texture_swap_prob: float = 0.5                   # per material group
    texture_size: int = 256                          # procedural textures, pixels
    augment: bool = True                             # False: identity (normalized only)


_ATLAS_CACHE: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
_ATLAS_CACHE_SIZE = 4096
_UNWRAP = Unwrapper()       # xatlas in a helper process (see artgen.unwrap: it can hang)


def _atlas(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """xatlas (vmapping, faces, uvs) of a mesh, cached by geometry: variants of one
    object parametrize the same loaded pieces, and xatlas dominates the variant cost."""
    key = hashlib.blake2b(mesh.vertices.tobytes() + mesh.faces.tobytes(),
                          digest_size=16).digest()
    if key not in _ATLAS_CACHE:
        if len(_ATLAS_CACHE) >= _ATLAS_CACHE_SIZE:
            _ATLAS_CACHE.pop(next(iter(_ATLAS_CACHE)))
        _ATLAS_CACHE[key] = _UNWRAP(mesh.vertices, mesh.faces)
    return _ATLAS_CACHE[key]


def with_uvs(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, np.ndarray]:
    """The mesh and per-vertex UVs; xatlas parametrizes meshes that have none."""
    uv = getattr(mesh.visual, "uv", None)
    if uv is not None and len(uv) == len(mesh.vertices):
        return mesh, np.asarray(uv)
    vmapping, indices, uvs = _atlas(mesh)
    out = trimesh.Trimesh(mesh.vertices[vmapping], indices.astype(np.int64), process=False)
    return out, uvs.astype(np.float64)


def retextured(mesh: trimesh.Trimesh, image) -> trimesh.Trimesh:
    """A copy of `mesh` drawn with `image` (UVs from xatlas where it has none)."""
    base, uv = with_uvs(mesh)
    material = trimesh.visual.material.SimpleMaterial(image=image, diffuse=[255] * 4)
    return trimesh.Trimesh(base.vertices, base.faces, process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uv, material=material))


def swap_textures(obj: ArticulatedObject, bank: TextureBank, rng: np.random.Generator,
                  prob: float, size: int) -> tuple[ArticulatedObject, dict[str, dict | None]]:
    """Draw a texture (or none) per material group and apply it; returns the record."""
    keys = sorted({material_key(p.mesh) for link in obj.links.values() for p in link.parts})
    chosen: dict[str, TextureEntry | None] = {}
    for key in keys:   # draw in sorted order so the stream does not depend on load order
        swap = len(bank) > 0 and rng.random() < prob
        chosen[key] = bank.sample(rng) if swap else None
    images = {e: e.image(size) for e in set(chosen.values()) if e is not None}
    out = obj.with_links({})
    for name, link in obj.links.items():
        parts = []
        for p in link.parts:
            entry = chosen[material_key(p.mesh)]
            mesh = p.mesh if entry is None else retextured(p.mesh, images[entry])
            parts.append(MeshPart(p.name, mesh, p.source))
        out.links[name] = Link(link.name, link.label, parts)
    return out, {k: (None if e is None else e.record()) for k, e in chosen.items()}


def make_variant(obj: ArticulatedObject, joint: str, index: int, seed: int,
                 config: AugmentConfig | None = None, bank: TextureBank | None = None,
                 others: str = "rest", held: dict[str, float] | None = None) -> Variant:
    """Variant `index` of `obj` for target `joint`, drawn from the run `seed`. The other
    movable joints are at rest, or (``others="random"``) at states drawn from the
    child stream ``"others"``; `held` sets some of them to given states (q), as
    :func:`artgen.builder.reveal.reveal` does. Normalization sweeps the target with the
    others where they are held."""
    config = config or AugmentConfig()
    target = obj.joints.get(joint)
    static = joint == STATIC and target is None
    if not static and (target is None or not target.movable):
        movable = ", ".join(j.name for j in obj.movable_joints()) or "none"
        raise UsageError(f"{obj.name}: '{joint}' is not a movable joint (movable: {movable})")
    if others not in OTHERS:
        raise UsageError(f"others '{others}': expected one of {', '.join(OTHERS)}")
    states: dict[str, float] = {}
    if others == "random":
        draw = np.random.default_rng(seed_sequence(seed, obj.name, joint, index, "others"))
        states = {j.name: float(draw.uniform()) for j in obj.movable_joints()
                  if j.name != joint}
    for name, q in (held or {}).items():
        if name == joint or name not in obj.joints or not obj.joints[name].movable:
            raise UsageError(f"{obj.name}: cannot hold '{name}' (not another movable joint)")
        states[name] = float(q)
    rng = np.random.default_rng(seed_sequence(seed, obj.name, joint, index))
    scale = np.ones(3)
    textures: dict[str, dict | None] = {}
    augmented = obj
    if config.augment:
        lo, hi = config.scale_range
        if not 0 < lo <= hi:
            raise UsageError(f"scale_range {config.scale_range} must satisfy 0 < lo <= hi")
        scale = rng.uniform(lo, hi, size=3)
        if bank is not None:   # before scaling: UVs then depend on the loaded pieces only
            augmented, textures = swap_textures(obj, bank, rng, config.texture_swap_prob,
                                                config.texture_size)
        augmented = augmented.transformed(np.diag(scale))
    centre, s = augmented.normalization(None if static else joint, held=states)
    normalized = augmented.transformed(np.eye(3) * s, -s * centre)
    return Variant(normalized, joint, index, seed, scale=scale, textures=textures,
                   centre=centre, norm_scale=s, scale_range=tuple(config.scale_range),
                   held=states, others=others)
