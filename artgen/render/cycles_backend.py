"""Blender Cycles through the `bpy` package, in a long-lived worker process.

The Blender side lives in ``blender_scripts/worker.py``; this module starts it, sends it
a variant's scene once and then its views, and turns what comes back into the
contract's arrays. One worker serves many variants (persistent data keeps the BVH and
shaders across views; per view only link transforms and the camera change) and is
replaced after `max_variants` variants or when its resident memory passes
`max_rss_mb`, because Blender's memory grows across scenes.

RGB is path-traced with the configured samples, bounces and denoiser (GPU when
Cycles finds one and `device` allows, CPU otherwise) and composited on the background
in linear light, then encoded with the sRGB transfer function, which is what the
Standard view transform does (set explicitly in the worker). Depth and ids come from
the same render's Z and object-index passes.
"""
from __future__ import annotations

import io
import socket
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Sequence

import numpy as np

from artgen import resources
from artgen.colour import linear_to_srgb, srgb_to_linear
from artgen.render.base import (
    BackendUnavailable,
    Renderer,
    RendererLost,
    RenderError,
    RenderSettings,
)
from artgen.render.plan import View
from artgen.render.scene import Scene


@dataclass
class CyclesSettings(RenderSettings):
    samples: int = 64
    denoise: bool = True
    adaptive: bool = True              # Cycles' adaptive sampling (noise threshold)
    bounces: int = 6
    device: str = "auto"               # auto | cpu | gpu
    roughness: float = 0.8
    light_power_scale: float = 1.5      # area-light power relative to pyrender's lights
    max_variants: int = 25             # variants per worker before it is replaced
    max_rss_mb: float = 6000.0         # ... or when it holds more memory than this
    timeout_s: float = 900.0           # for one request (a scene, or one variant's views)

    def __post_init__(self):
        super().__post_init__()
        self.validate()

    def validate(self) -> None:
        if self.device not in ("auto", "cpu", "gpu"):
            raise RenderError(f"cycles: device '{self.device}' (choose auto, cpu or gpu)")
        if self.samples < 1 or self.bounces < 0:
            raise RenderError("cycles: samples must be >= 1 and bounces >= 0")


class BlenderWorker:
    """One Blender process answering requests over a socket pair."""

    def __init__(self, python: str = sys.executable):
        script = resources.folder("blender_scripts") / "worker.py"
        if not script.is_file():
            raise BackendUnavailable(f"cycles: the Blender worker script is missing "
                                     f"({script})")
        ours, theirs = socket.socketpair()
        self.log = tempfile.NamedTemporaryFile(prefix="artgen-blender-", suffix=".log",
                                               delete=False)
        self.proc = subprocess.Popen([python, str(script), str(theirs.fileno())],
                                     pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL,
                                     stdout=self.log, stderr=subprocess.STDOUT)
        theirs.close()
        self.conn = Connection(ours.detach())
        self.variants = 0

    def log_tail(self, chars: int = 2000) -> str:
        try:
            return Path(self.log.name).read_text(errors="replace")[-chars:]
        except OSError:
            return ""

    def request(self, kind: str, payload=None, timeout: float = 900.0):
        try:
            self.conn.send((kind, payload))
            if not self.conn.poll(timeout):
                self.kill()
                raise RendererLost(f"cycles: the Blender worker did not answer '{kind}' in "
                                  f"{timeout:.0f}s (killed); log tail:\n{self.log_tail()}")
            status, result = self.conn.recv()
        except (EOFError, OSError, BrokenPipeError) as exc:
            code = self.proc.poll()
            self.kill()
            raise RendererLost(f"cycles: the Blender worker died during '{kind}' (exit "
                              f"{code}): {exc}; log tail:\n{self.log_tail()}") from exc
        if status != "ok":
            raise RenderError(f"cycles: '{kind}' failed in Blender:\n{result}")
        return result

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.conn.close()

    def close(self) -> None:
        if self.alive():
            try:
                self.request("quit", timeout=30)
                self.proc.wait(timeout=30)
            except (RenderError, subprocess.TimeoutExpired):
                pass
        self.kill()
        Path(self.log.name).unlink(missing_ok=True)


def _png(image) -> bytes:
    out = io.BytesIO()
    image.save(out, format="PNG", compress_level=1)
    return out.getvalue()


class CyclesRenderer(Renderer):
    name = "cycles"
    Settings = CyclesSettings

    def __init__(self, settings: CyclesSettings | None = None, **overrides):
        super().__init__(settings, **overrides)
        try:
            import importlib.metadata as md
            self._version = md.version("bpy")
        except Exception as exc:
            raise BackendUnavailable(f"cycles: the bpy package is not installed ({exc}); "
                                     "pip install 'artgen[blender]'") from exc
        self.worker: BlenderWorker | None = None
        self._loaded: Scene | None = None
        self.workers_started = 0

    def version(self) -> str:
        return f"bpy {self._version}"

    def _spec(self, scene: Scene) -> dict:
        s = self.settings
        textures: dict[int, bytes] = {}
        parts = []
        for p in scene.parts:
            if p.vertex_colours is not None:
                raise RenderError(f"{scene.key}: cycles does not draw per-vertex colours "
                                  "(fused reconstructions); render it with pyrender")
            png = None
            if p.texture is not None:
                png = textures.setdefault(id(p.texture), _png(p.texture))
            parts.append({"link": p.link, "vertices": p.vertices, "faces": p.faces,
                          "uv": p.uv, "texture": png, "colour": p.colour.tolist()})
        return {"parts": parts, "lighting": scene.lighting.record(),
                "settings": {"samples": s.samples, "denoise": s.denoise,
                             "adaptive": s.adaptive, "bounces": s.bounces,
                             "device": s.device, "roughness": s.roughness,
                             "light_power_scale": s.light_power_scale}}

    def _ready_worker(self) -> BlenderWorker:
        w = self.worker
        if w is not None and w.alive() and w.variants >= self.settings.max_variants:
            self.recycle()
        elif w is not None and w.alive() and w.variants:
            if self.stats()["rss_mb"] > self.settings.max_rss_mb:
                self.recycle()
        if self.worker is None or not self.worker.alive():
            self.worker = BlenderWorker()
            self.workers_started += 1
            self._loaded = None
        return self.worker

    def recycle(self) -> None:
        if self.worker is not None:
            self.worker.close()
        self.worker, self._loaded = None, None

    def stats(self) -> dict:
        if self.worker is None or not self.worker.alive():
            return {"rss_mb": 0.0}
        return self.worker.request("stats", timeout=60)

    def load(self, scene: Scene) -> BlenderWorker:
        """Make `scene` the worker's current scene (a no-op when it already is)."""
        if self._loaded is scene and self.worker is not None and self.worker.alive():
            return self.worker
        worker = self._ready_worker()
        worker.request("scene", self._spec(scene), self.settings.timeout_s)
        worker.variants += 1
        self._loaded = scene
        return worker

    def view_requests(self, scene: Scene, views: Sequence[View]) -> list[dict]:
        poses: dict[float, np.ndarray] = {}
        out = []
        for i, v in enumerate(views):
            if v.q not in poses:
                poses[v.q] = scene.poses(v.q)
            c = v.camera
            if abs(c.fx - c.fy) > 1e-6 * c.fx:
                raise RenderError(f"cycles: fx != fy ({c.fx} vs {c.fy}) is not supported")
            out.append({"poses": poses[v.q], "c2w": c.c2w, "fxfycxcy": c.fxfycxcy,
                        "width": c.width, "height": c.height,
                        "seed": int((scene.render_seed + i) % 2**31)})
        return out

    def _draw(self, scene: Scene, views: Sequence[View]):
        worker = self.load(scene)
        results = worker.request("render", self.view_requests(scene, views),
                                 self.settings.timeout_s)
        bg = srgb_to_linear(np.asarray(scene.background) / 255.0)
        rgb, depth, ids = [], [], []
        for r in results:
            rgba = r["rgba"].astype(np.float64)
            lin = rgba[..., :3] + (1.0 - rgba[..., 3:4]) * bg
            rgb.append(np.round(linear_to_srgb(lin) * 255.0).astype(np.uint8))
            ids.append(np.rint(r["ids"]).astype(np.uint16))
            depth.append(r["depth"])
        self.last_seconds = [r["seconds"] for r in results]
        return np.stack(rgb), np.stack(depth).astype(np.float32), np.stack(ids)

    def close(self) -> None:
        self.recycle()
