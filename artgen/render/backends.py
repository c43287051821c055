"""The backend registry, and the one rule for who measures plans.

``get_renderer(name, **settings)`` builds a backend (imported on demand: bpy and
sapien are heavy). :func:`measurer_for` is the single place that decides which
renderer measures a plan: the given renderer when it `measures`, else a pyrender
renderer (the only backend with a label pass cheap enough to measure with).
"""
from __future__ import annotations

import importlib

from artgen.render.base import Renderer, RenderError
from artgen.render.plan import Plan, PlanConfig, make_plan
from artgen.render.visibility import RAY_PIXELS, RayChecked, part_screen

#: backend name -> (module, class)
BACKENDS = {
    "pyrender": ("artgen.render.pyrender_backend", "PyrenderRenderer"),
    "cycles": ("artgen.render.cycles_backend", "CyclesRenderer"),
    "sapien": ("artgen.render.sapien_backend", "SapienRenderer"),
}
MEASURING_BACKEND = "pyrender"


def backend_class(name: str) -> type[Renderer]:
    if name not in BACKENDS:
        raise RenderError(f"unknown backend '{name}' (choose from {', '.join(BACKENDS)})")
    module, cls = BACKENDS[name]
    return getattr(importlib.import_module(module), cls)


def get_renderer(name: str = "pyrender", **settings) -> Renderer:
    cls = backend_class(name)
    try:
        return cls(**settings)
    except TypeError as exc:
        raise RenderError(f"backend '{name}': {exc}") from exc


def measurer_for(renderer: Renderer | None = None) -> Renderer:
    """The renderer that measures plans for `renderer`: itself when it measures, else
    a new pyrender renderer, which the caller owns (close it when it is not
    `renderer`)."""
    if renderer is not None and renderer.measures:
        return renderer
    return get_renderer(MEASURING_BACKEND)


def plan_views(variant, config: PlanConfig | None = None,
               renderer: Renderer | None = None, source=None) -> Plan:
    """A validated plan for `variant`, measured by `renderer` when it measures (its
    scene is kept for the views that follow), else by a pyrender renderer started for
    this plan and closed. `source`, the object the variant was drawn from, lets a plan
    whose search for its part grows long screen its redraws by that object's
    visibility map (`Screens`)."""
    config = config or PlanConfig()
    measurer = measurer_for(renderer)
    try:
        screens = None if source is None else Screens(measurer, source, variant, config)
        least = config.camera.min_part_pixels      # the scene made at the first measure
        return make_plan(variant, config, lambda cams, qs: measurer.measure(
            measurer.scene(variant), cams, qs, least), screens)
    finally:
        if measurer is not renderer:
            measurer.close()


#: redraws a plan measures before its object's visibility map is surveyed for it
SURVEY_AFTER = 16


class Screens:
    """A plan's screens: the object's visibility map once its measurer holds one
    (another variant of the object surveyed it) or once the plan has measured
    SURVEY_AFTER redraws (a survey costs a few CPU seconds: most plans see their part
    in a few draws and never pay it)."""

    def __init__(self, measurer: Renderer, source, variant, config: PlanConfig):
        self.measurer, self.source, self.variant = measurer, source, variant
        self.states = tuple(config.states) if config.mode == "paired" else ()
        self.screen = None
        self.asked = False
        self.least = config.camera.min_part_pixels

    def __call__(self, measured: int):
        if not self.asked and (measured >= SURVEY_AFTER or self.measurer.holds_map(
                self.source, self.states)):
            self.asked = True
            screen = part_screen(self.measurer.visibility_map(self.source, self.states),
                                 self.variant)
            self.screen = None if screen is None else RayChecked(
                screen, self._rays, self.least)
        return self.screen

    def _rays(self, cameras, states) -> list[int | None]:
        """The part's pixels in each camera at its q by pixel-centre rays (None: too
        large to cast), against the variant's scene the plan measures."""
        scene = self.measurer.scene(self.variant)
        return self.measurer.caster(scene).part_pixels(cameras, states, RAY_PIXELS)
