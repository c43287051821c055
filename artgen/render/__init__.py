"""Rendering: one interface (`Renderer.render(variant, plan) -> ViewSet`), three backends.

``get_renderer("pyrender" | "cycles" | "sapien", **settings)`` builds a backend;
:func:`plan_views` draws a validated plan, measured (coverage and part visibility) by
a renderer that `measures` (pyrender), so every backend renders the same plan for the
same seed.
"""
from __future__ import annotations

import importlib

from artgen.render.base import BackendUnavailable, Renderer, RenderError, RenderSettings
from artgen.render.plan import Plan, PlanConfig, plan_views
from artgen.render.scene import LightingConfig, Scene, build_scene
from artgen.render.viewset import ViewSet, read_viewset, write_viewset

#: backend name -> (module, class); imported on demand (bpy and sapien are heavy).
BACKENDS = {
    "pyrender": ("artgen.render.pyrender_backend", "PyrenderRenderer"),
    "cycles": ("artgen.render.cycles_backend", "CyclesRenderer"),
    "sapien": ("artgen.render.sapien_backend", "SapienRenderer"),
}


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


def render(variant, plan: Plan | PlanConfig | None = None, backend: str = "pyrender",
           **settings) -> ViewSet:
    """Render one variant: plan it (unless a Plan is given), draw it, close the backend."""
    with get_renderer(backend, **settings) as renderer:
        if not isinstance(plan, Plan):
            plan = plan_views(variant, plan, renderer if renderer.measures else None)
        return renderer.render(variant, plan)


__all__ = ["BACKENDS", "BackendUnavailable", "LightingConfig", "Renderer", "RenderError",
           "RenderSettings", "Scene", "ViewSet", "backend_class", "build_scene",
           "get_renderer", "plan_views", "read_viewset", "render", "write_viewset"]
