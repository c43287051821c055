"""The declarative scene every backend draws: geometry, materials, lights, link poses.

Built once per variant from its normalized object; backends map it to their own scene
graph (pyrender nodes, Blender objects, SAPIEN actors) and per view only change link
poses and the camera. Lighting is drawn once per variant, fixed to the object, so all
views of a variant see the same illumination (what multi-view training assumes).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from artgen.assets.articulated import ArticulatedObject
from artgen.assets.meshes import image_key
from artgen.seeding import seed_sequence

HDRI_SUFFIXES = (".hdr", ".exr")


@dataclass
class ScenePart:
    """One single-material triangle mesh of a link, world coordinates at zero config."""

    link: int
    vertices: np.ndarray             # (V, 3) float32
    faces: np.ndarray                # (F, 3) int32
    uv: np.ndarray | None            # (V, 2) float32, with `texture`
    texture: Image.Image | None      # RGB(A) image, sRGB
    colour: np.ndarray               # (4,) float, sRGB in [0, 1], multiplies the texture
    vertex_colours: np.ndarray | None = None   # (V, 4) float sRGB in [0, 1] (fused meshes)


@dataclass
class Light:
    direction: list[float]           # unit vector from the object towards the light
    colour: list[float]              # linear RGB in [0, 1]
    intensity: float                 # pyrender directional-light units (lux-like)
    size: float                      # extent of the area light standing in for it (Cycles)


@dataclass
class LightingConfig:
    lights: tuple[int, int] = (1, 3)                 # how many, inclusive
    key_intensity: tuple[float, float] = (2.0, 4.0)
    fill_intensity: tuple[float, float] = (0.5, 1.5)
    elevation_deg: tuple[float, float] = (15.0, 75.0)
    azimuth_deg: tuple[float, float] = (-120.0, 120.0)
    size: tuple[float, float] = (0.5, 1.5)
    environment_strength: tuple[float, float] = (0.3, 0.7)
    tint: float = 0.15                               # max deviation from white, per channel
    hdri_dir: str | None = None                      # Cycles: environment maps to draw from

    def hdris(self) -> list[Path]:
        if not self.hdri_dir:
            return []
        files = sorted(p for p in Path(self.hdri_dir).iterdir()
                       if p.suffix.lower() in HDRI_SUFFIXES)
        if not files:
            raise FileNotFoundError(f"{self.hdri_dir}: no .hdr or .exr environment maps")
        return files


@dataclass
class Lighting:
    lights: list[Light]
    environment_colour: list[float]
    environment_strength: float
    hdri: str | None = None
    hdri_rotation_deg: float = 0.0

    def record(self) -> dict:
        return {**asdict(self), "hdri": self.hdri or ""}     # one type for every sample


def _tint(rng: np.random.Generator, amount: float) -> list[float]:
    return (1.0 - rng.uniform(0.0, amount, 3)).tolist()


def sample_lighting(rng: np.random.Generator, config: LightingConfig) -> Lighting:
    lights = []
    for k in range(int(rng.integers(config.lights[0], config.lights[1] + 1))):
        elev = np.radians(rng.uniform(*config.elevation_deg))
        azim = np.radians(rng.uniform(*config.azimuth_deg))
        direction = [-np.cos(elev) * np.cos(azim), -np.cos(elev) * np.sin(azim),
                     np.sin(elev)]
        span = config.key_intensity if k == 0 else config.fill_intensity
        lights.append(Light([float(x) for x in direction], _tint(rng, config.tint),
                            float(rng.uniform(*span)), float(rng.uniform(*config.size))))
    hdris = config.hdris()
    hdri = str(hdris[int(rng.integers(len(hdris)))]) if hdris else None
    return Lighting(lights, _tint(rng, config.tint),
                    float(rng.uniform(*config.environment_strength)), hdri,
                    float(rng.uniform(0.0, 360.0)))


def _material(mesh: trimesh.Trimesh) -> tuple[np.ndarray | None, Image.Image | None,
                                               np.ndarray]:
    """(uv, texture, colour) of a single-material trimesh."""
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals):
        mat = visual.material
        image = getattr(mat, "image", None) or getattr(mat, "baseColorTexture", None)
        colour = getattr(mat, "diffuse", None)
        if colour is None:
            colour = getattr(mat, "baseColorFactor", None)
        colour = np.array([255] * 4 if colour is None else colour, dtype=np.float64) / 255.0
        uv = visual.uv
        if image is not None and uv is not None and len(uv) == len(mesh.vertices):
            return np.asarray(uv, dtype=np.float32), image, colour
        return None, None, colour
    colour = np.asarray(visual.main_color, dtype=np.float64) / 255.0
    return None, None, colour


@dataclass
class Scene:
    """A variant ready to draw: parts per link, which links form the part, lighting."""

    key: str
    link_names: list[str]
    parts: list[ScenePart]
    part_links: list[int]            # indices of the links the target joint moves
    lighting: Lighting
    object: ArticulatedObject = field(repr=False)
    joint: str
    render_seed: int                 # seeds a backend's own sampling (Cycles)
    background: tuple[int, int, int] = (255, 255, 255)
    held: dict[str, float] = field(default_factory=dict)   # q of the held other joints

    @cached_property
    def radius(self) -> float:
        """The farthest vertex from the origin at zero configuration (an object is
        within 0.5; a scene with a room around it is not)."""
        return max((float(np.linalg.norm(p.vertices, axis=1).max()) for p in self.parts
                    if len(p.vertices)), default=0.0)

    def poses(self, q: float) -> np.ndarray:
        """(L, 4, 4) world displacement of each link with the target joint at q (the
        other joints held where the variant holds them)."""
        target = {} if self.joint not in self.object.joints else {self.joint: float(q)}
        transforms = self.object.link_transforms(q={**self.held, **target})
        return np.stack([transforms[name] for name in self.link_names])

    def motion(self, q: float) -> np.ndarray:
        """(4, 4) the world rigid motion of the part's links from q = 0 to q: they all
        move by it (one joint moves them). Kept per q: a plan measures each camera
        slot's state again and again."""
        motions = self.__dict__.setdefault("_motions", {})
        if q not in motions:
            motions[q] = np.eye(4) if not self.part_links else self._mover(float(q))
        return motions[q]

    @cached_property
    def _mover(self):
        return self.object.part_mover(self.joint, self.held, start=0.0)


def _vertex_colours(mesh: trimesh.Trimesh) -> np.ndarray | None:
    """(V, 4) sRGB colours in [0, 1] of a mesh coloured per vertex, else None."""
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.ColorVisuals) and visual.kind == "vertex":
        return np.asarray(visual.vertex_colors, dtype=np.float32) / 255.0
    return None


def concatenate(meshes: list[tuple[np.ndarray, np.ndarray]]):
    """One (vertices, faces) of several: a draw call instead of many (scenes of hundreds
    of nodes are common in mesh collections)."""
    offsets = np.cumsum([0] + [len(v) for v, _ in meshes[:-1]])
    return (np.concatenate([v for v, _ in meshes]),
            np.concatenate([f + o for (_, f), o in zip(meshes, offsets)]).astype(np.int32))


def posed_mesh(obj, names: list[str], poses, links=None):
    """(one trimesh of the links `links` (indices into `names`; default all) of `obj`,
    each placed by its pose in `poses` (indexed as `names`), face -> link index), or
    (None, None) when they have no faces: what ray casts are made against."""
    vertices, faces, face_link, offset = [], [], [], 0
    for k in range(len(names)) if links is None else links:
        for part in obj.links[names[k]].parts:
            if not len(part.mesh.faces):
                continue
            vertices.append(trimesh.transform_points(part.mesh.vertices, poses[k]))
            faces.append(np.asarray(part.mesh.faces) + offset)
            face_link.append(np.full(len(part.mesh.faces), k))
            offset += len(part.mesh.vertices)
    if not faces:
        return None, None
    return (trimesh.Trimesh(np.concatenate(vertices), np.concatenate(faces), process=False),
            np.concatenate(face_link))


def build_scene(variant, lighting: LightingConfig | None = None,
                background: tuple[int, int, int] = (255, 255, 255)) -> Scene:
    obj = variant.object
    names = list(obj.links)
    parts = []
    for k, name in enumerate(names):
        # a link's meshes of one look drawn as one: PartNet parts come one OBJ file each,
        # each with its own copy of a texture image the others share (40147: 55 pieces,
        # 5 images), and a renderer's cost goes per draw call, not per triangle
        looks: dict[tuple, list] = {}       # (image content or None, colour) -> meshes
        coloured = []                       # coloured per vertex
        for p in obj.links[name].parts:
            uv, image, colour = _material(p.mesh)
            vertices = np.asarray(p.mesh.vertices, dtype=np.float32)
            faces = np.asarray(p.mesh.faces, dtype=np.int32)
            per_vertex = _vertex_colours(p.mesh)
            if per_vertex is not None:
                coloured.append((vertices, faces, per_vertex))
            else:
                key = (None if image is None else image_key(image), tuple(colour))
                looks.setdefault(key, []).append((vertices, faces, uv, image))
        # textured looks first, then plain colours, each in order of first appearance
        for (_, colour), meshes in sorted(looks.items(), key=lambda kv: kv[0][0] is None):
            image = meshes[0][3]
            parts.append(ScenePart(k, *concatenate([(v, f) for v, f, _, _ in meshes]),
                                   None if image is None else
                                   np.concatenate([uv for _, _, uv, _ in meshes]),
                                   image, np.array(colour)))
        if coloured:
            parts.append(ScenePart(k, *concatenate([(v, f) for v, f, _ in coloured]), None,
                                   None, np.ones(4), np.concatenate([c for _, _, c in coloured])))
    moved = set() if variant.is_static else set(obj.moved_links(variant.joint))
    path = (variant.seed, obj.name, variant.joint, variant.index)
    rng = np.random.default_rng(seed_sequence(*path, "lighting"))
    render_seed = int(seed_sequence(*path, "render").generate_state(1)[0] % 2**31)
    return Scene(variant.key, names, parts, [k for k, n in enumerate(names) if n in moved],
                 sample_lighting(rng, lighting or LightingConfig()), obj, variant.joint,
                 render_seed, tuple(background), dict(getattr(variant, "held", {})))
