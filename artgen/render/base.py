"""The renderer interface: ``render(variant, plan) -> ViewSet`` on any backend.

A backend implements `_draw(scene, views) -> (rgb, depth, ids)`; everything around it
(scene building, exact labels on edges, label invariants, metadata) is shared here so backends cannot
disagree on anything but pixels.
"""
from __future__ import annotations

import fcntl
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol, Sequence

import numpy as np

from artgen.contract import Provenance, sample_meta
from artgen.errors import ArtgenError, HelperLost
from artgen.files import open_own
from artgen.render.edges import EdgeCaster, settle_edges
from artgen.render.plan import Plan, View
from artgen.render.scene import LightingConfig, Scene, build_scene
from artgen.render.viewset import ViewSet, assemble
from artgen.render.visibility import VisibilityMap, load_map, map_name, save_map, survey


class RenderError(ArtgenError):
    """A render that failed: bad settings, a backend that is missing, a crashed worker."""


class RendererLost(RenderError, HelperLost):
    """The renderer's worker process died or stopped answering (a rerun retries)."""


class BackendUnavailable(RenderError):
    """The backend cannot run on this machine (the message says why)."""


class Measurer(Protocol):
    """What plans and reveals need of a renderer: the variant's scene, and from its
    label pass the pixel shares the object and part cover per (camera, q)
    (`measure`), the part's pixels hidden by each link (`occlusion`), and how many
    label passes it has drawn (`passes`, a census's unit of work)."""

    passes: int

    def scene(self, variant) -> Scene: ...

    def measure(self, scene: Scene, cameras, states, part_pixels: int | None = None
                ) -> tuple[np.ndarray, np.ndarray]: ...

    def occlusion(self, scene: Scene, cameras, states) -> np.ndarray: ...


@dataclass
class RenderSettings:
    """Settings every backend shares; backends add their own fields."""

    background: tuple[int, int, int] = (255, 255, 255)
    lighting: LightingConfig = field(default_factory=LightingConfig)
    edge_rays: bool = True     # ray cast the edge pixels' labels (render/edges.py)

    def __post_init__(self):      # settings read from JSON/CLI arrive as lists and dicts
        if isinstance(self.lighting, dict):
            self.lighting = LightingConfig(**{k: tuple(v) if isinstance(v, list) else v
                                              for k, v in self.lighting.items()})
        self.background = tuple(int(c) for c in self.background)
        if len(self.background) != 3 or not all(0 <= c <= 255 for c in self.background):
            raise RenderError(f"background {self.background}: expected 3 values in 0..255")

    def record(self) -> dict:
        return asdict(self)


class Renderer:
    """Base class: subclasses set `name`, `Settings`, and implement `_draw`; a backend
    that can measure plans (coverage and part visibility from a label pass) sets
    `measures` and implements `measure` and `occlusion` (it is a :class:`Measurer`);
    `needs_gpu`: it renders on a GPU only (its cost is GPU time, not CPU time)."""

    name = "base"
    Settings = RenderSettings
    measures = False
    needs_gpu = False

    def __init__(self, settings: RenderSettings | None = None, **overrides):
        self.settings = settings or self.Settings(**overrides)
        if settings is not None and overrides:
            raise TypeError("pass either a settings object or keyword settings, not both")
        self._last: tuple[object, Scene] | None = None   # (variant, its scene)
        self._caster: EdgeCaster | None = None            # of the last scene rendered
        self._map: tuple | None = None                    # (object, states, its map)
        self._map_path: tuple | None = None               # (object, states, its file)
        self.map_folder = None            # where a build's processes keep maps, if set
        self.passes = 0                                   # label passes drawn so far

    # -- what backends provide ----------------------------------------------------------
    def version(self) -> str:
        raise NotImplementedError

    def _draw(self, scene: Scene, views: Sequence[View]
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb (N,H,W,3) uint8, depth (N,H,W) float32, ids (N,H,W) uint16)."""
        raise NotImplementedError

    def measure(self, scene: Scene, cameras, states, part_pixels: int | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """Pixel shares covered by the object and by the part, per (camera, q), the
        part's counted exactly where it matters: about `part_pixels`."""
        raise NotImplementedError(f"the {self.name} renderer does not measure plans")

    def occlusion(self, scene: Scene, cameras, states) -> np.ndarray:
        """Part pixels hidden by each link (indexed as `scene.link_names`), summed."""
        raise NotImplementedError(f"the {self.name} renderer does not measure plans")

    def close(self) -> None:
        pass

    # -- shared -------------------------------------------------------------------------
    def info(self) -> dict:
        return {"name": self.name, "version": self.version(),
                "settings": self.settings.record()}

    def scene(self, variant) -> Scene:
        """The variant's scene; the last one is kept, so plans of one variant share it."""
        if self._last is None or self._last[0] is not variant:
            self._last = (variant, build_scene(variant, self.settings.lighting,
                                               self.settings.background))
        return self._last[1]

    def visibility_map(self, obj, states=()) -> VisibilityMap:
        """`obj`'s visibility map at `states` (see :mod:`artgen.render.visibility`);
        the last one is kept, so the variants of one object share it, and with a
        `map_folder` it is kept there too, so the processes of one build survey an
        object once."""
        if not self._holds(obj, states):
            self._map = (obj, tuple(map(float, states)), self._kept_map(obj, states))
        return self._map[2]

    def _holds(self, obj, states) -> bool:
        return (self._map is not None and self._map[0] is obj
                and self._map[1] == tuple(map(float, states)))

    def _kept_map(self, obj, states) -> VisibilityMap:
        """`obj`'s map from `map_folder`, else surveyed (and kept there). One process
        surveys an object at a time: the others wait for its map (on a lock the kernel
        drops when the process ends, however it ends) instead of surveying it too."""
        path = self._map_file(obj, states)
        if path is None:
            return survey(obj, states)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = open_own(path.with_suffix(".lock"), os.O_RDWR | os.O_CREAT)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            vmap = load_map(path, obj)
            if vmap is None:
                vmap = survey(obj, states)
                save_map(vmap, path)
            return vmap
        finally:
            os.close(fd)

    def _map_file(self, obj, states) -> Path | None:
        """Where `obj`'s map at `states` is kept in `map_folder` (None without one)."""
        if self.map_folder is None:
            return None
        key = tuple(map(float, states))
        if self._map_path is None or self._map_path[0] is not obj \
                or self._map_path[1] != key:
            self._map_path = (obj, key, Path(self.map_folder) / map_name(obj, states))
        return self._map_path[2]

    def holds_map(self, obj, states=()) -> bool:
        """Whether `obj`'s map at `states` is the one kept, or is in `map_folder`."""
        if self._holds(obj, states):
            return True
        path = self._map_file(obj, states)
        return path is not None and path.is_file()

    def render(self, variant, plan: Plan, scene: Scene | None = None,
               provenance: Provenance | None = None) -> ViewSet:
        """The views of `plan`; a build passes its samples' `provenance` for meta.json."""
        if not len(plan):
            raise RenderError(f"{variant.key}: the plan has no views")
        sizes = {(v.camera.width, v.camera.height) for v in plan.views}
        if len(sizes) != 1:
            raise RenderError(f"{variant.key}: views of one plan must share a resolution "
                              f"(got {sorted(sizes)})")
        scene = scene or self.scene(variant)
        rgb, depth, ids = self._draw(scene, plan.views)
        self.settle(scene, [v.camera for v in plan.views], [v.q for v in plan.views],
                    depth, ids)
        return assemble(rgb, depth, ids,
                        sample_meta(variant, scene, plan, self.info(), provenance))

    def settle(self, scene: Scene, cameras, states, depth: np.ndarray,
               ids: np.ndarray) -> None:
        """Ray cast the edge pixels of (N, H, W) `depth` and `ids` in place, when the
        settings say so: what a render stores, and so what a plan measures."""
        if self.settings.edge_rays:
            settle_edges(self.caster(scene), cameras, states, depth, ids)

    def caster(self, scene: Scene) -> EdgeCaster:
        """Pixel-centre rays against `scene` (the last scene's kept)."""
        if self._caster is None or self._caster.scene is not scene:
            self._caster = EdgeCaster(scene)
        return self._caster

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
