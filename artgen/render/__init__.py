"""Rendering: one interface (`Renderer.render(variant, plan) -> ViewSet`), three backends.

``get_renderer("pyrender" | "cycles" | "sapien", **settings)`` builds a backend;
:func:`plan_views` draws a validated plan, measured (coverage and part visibility) by
the renderer :func:`measurer_for` picks (the backend itself when it `measures`, else
pyrender), so every backend renders the same plan for the same seed.
"""
from __future__ import annotations

from artgen.render.backends import (BACKENDS, backend_class, get_renderer, measurer_for,
                                    plan_views)
from artgen.render.base import (BackendUnavailable, Measurer, Renderer, RenderError,
                                RenderSettings)
from artgen.render.plan import CameraConfig, Plan, PlanConfig
from artgen.render.scene import LightingConfig, Scene, build_scene
from artgen.render.viewset import ViewSet, read_viewset, write_viewset


def render(variant, plan: Plan | PlanConfig | None = None, backend: str = "pyrender",
           **settings) -> ViewSet:
    """Render one variant: plan it (unless a Plan is given), draw it, close the backend."""
    with get_renderer(backend, **settings) as renderer:
        if not isinstance(plan, Plan):
            plan = plan_views(variant, plan, renderer)
        return renderer.render(variant, plan)


__all__ = ["BACKENDS", "BackendUnavailable", "CameraConfig", "LightingConfig", "Measurer",
           "Plan", "PlanConfig", "Renderer",
           "RenderError", "RenderSettings", "Scene", "ViewSet", "backend_class",
           "build_scene", "get_renderer", "measurer_for", "plan_views", "read_viewset",
           "render", "write_viewset"]
