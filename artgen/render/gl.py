"""The process's one offscreen OpenGL context (pyrender on EGL by default), shared by
the pyrender backend and the viewer's screenshot.

One per process because pyrender's EGL teardown calls eglTerminate, which destroys
every other context on the display too: a second renderer's close would break the
first. Uploaded buffers follow the scene being drawn (pyrender syncs per render).
Importing this module sets ``PYOPENGL_PLATFORM=egl`` unless it is set: PyOpenGL reads
it once, at its own first import.
"""
from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

_OFFSCREEN = None


def offscreen(width: int, height: int):
    """The process's offscreen renderer (`pyrender.OffscreenRenderer`), resized on
    demand."""
    global _OFFSCREEN
    if _OFFSCREEN is None:
        import pyrender
        _OFFSCREEN = pyrender.OffscreenRenderer(width, height)
    elif (_OFFSCREEN.viewport_width, _OFFSCREEN.viewport_height) != (width, height):
        _OFFSCREEN.viewport_width, _OFFSCREEN.viewport_height = width, height
    return _OFFSCREEN
