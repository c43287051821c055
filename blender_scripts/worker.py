"""A long-lived Blender (bpy) render worker for artgen's Cycles backend.

Run as ``python blender_scripts/worker.py FD`` with FD one end of a socket pair; it
answers pickled requests on it (see artgen/render/cycles_backend.py, which owns the
protocol):

- ``("scene", scene)``: clear the previous variant and build this one: one object per
  mesh part (pass_index = link id), Principled materials, world and area lights;
- ``("render", views)``: for each view set link transforms and the camera and render
  once; returns (rgb linear premultiplied RGBA float32, depth, ids, seconds) per view;
- ``("stats", None)``: resident memory and the Blender version;
- ``("quit", None)``.

Depth (Cycles' Z pass: camera-space z, i.e. planar) and object index come from the
same render as the colour; Cycles writes both from the first sample only, so they are
never blended across surfaces. Blender's stdout chatter goes to the log file the
driver gave it, never into the protocol.
"""
from __future__ import annotations

import os
import sys
import tempfile
import time
import traceback
from multiprocessing.connection import Connection
from pathlib import Path

import bpy
import numpy as np
import OpenEXR
from mathutils import Matrix

from artgen.colour import srgb_to_linear

CV_TO_BLENDER = np.diag([1.0, -1.0, -1.0, 1.0])   # OpenCV camera axes -> Blender's
LIGHT_DISTANCE = 4.0                               # area lights sit this far out


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return 0.0


class Worker:
    def __init__(self):
        self.tmp = Path(tempfile.mkdtemp(prefix="artgen-blender-"))
        bpy.ops.wm.read_factory_settings(use_empty=True)
        self.scene = bpy.context.scene
        self.objects: list[tuple[bpy.types.Object, int]] = []
        self.device = "CPU"

    # -- settings -----------------------------------------------------------------------
    def _use_device(self, wanted: str) -> str:
        if wanted == "cpu":
            return "CPU"
        prefs = bpy.context.preferences.addons["cycles"].preferences
        for kind in ("OPTIX", "CUDA", "HIP", "ONEAPI", "METAL"):
            try:
                prefs.compute_device_type = kind
            except TypeError:
                continue
            prefs.get_devices()
            gpus = [d for d in prefs.devices if d.type == kind]
            if gpus:
                for d in prefs.devices:
                    d.use = d.type == kind
                return "GPU"
        if wanted == "gpu":
            raise RuntimeError("device=gpu but Cycles finds no GPU (OptiX/CUDA/HIP/oneAPI)")
        return "CPU"

    def _configure(self, s: dict) -> None:
        scene = self.scene
        scene.render.engine = "CYCLES"
        self.device = self._use_device(s["device"])
        scene.cycles.device = self.device
        scene.cycles.samples = s["samples"]
        scene.cycles.use_adaptive_sampling = s["adaptive"]
        scene.cycles.use_denoising = s["denoise"]
        if s["denoise"]:
            scene.cycles.denoiser = "OPENIMAGEDENOISE"
        scene.cycles.max_bounces = s["bounces"]
        scene.cycles.diffuse_bounces = min(s["bounces"], scene.cycles.diffuse_bounces)
        scene.cycles.glossy_bounces = min(s["bounces"], scene.cycles.glossy_bounces)
        scene.cycles.transparent_max_bounces = s["bounces"]
        scene.cycles.use_light_tree = True
        scene.render.use_persistent_data = True    # keep BVH and shaders between renders
        scene.render.film_transparent = True
        scene.render.resolution_percentage = 100
        scene.view_settings.view_transform = "Standard"
        scene.view_settings.look = "None"
        scene.view_settings.exposure = 0.0
        scene.view_settings.gamma = 1.0
        scene.display_settings.display_device = "sRGB"
        settings = scene.render.image_settings
        settings.file_format = "OPEN_EXR_MULTILAYER"
        settings.color_depth = "32"
        settings.exr_codec = "ZIP"
        layer = scene.view_layers[0]
        layer.use_pass_z = True
        layer.use_pass_object_index = True

    # -- scene --------------------------------------------------------------------------
    def _clear(self) -> None:
        for collection in (bpy.data.objects, bpy.data.meshes, bpy.data.materials,
                           bpy.data.images, bpy.data.lights, bpy.data.cameras,
                           bpy.data.worlds, bpy.data.node_groups):
            for block in list(collection):
                collection.remove(block)
        self.objects = []
        for f in self.tmp.iterdir():
            f.unlink()

    def _material(self, name: str, colour, texture_png: bytes | None, roughness: float):
        mat = bpy.data.materials.new(name)
        mat.use_nodes = True
        nodes, links = mat.node_tree.nodes, mat.node_tree.links
        bsdf = nodes["Principled BSDF"]
        bsdf.inputs["Roughness"].default_value = roughness
        bsdf.inputs["Metallic"].default_value = 0.0
        linear = [*srgb_to_linear(colour[:3]), float(colour[3])]
        if texture_png is None:
            bsdf.inputs["Base Color"].default_value = linear
            return mat
        path = self.tmp / f"{name}.png"
        path.write_bytes(texture_png)
        tex = nodes.new("ShaderNodeTexImage")
        tex.image = bpy.data.images.load(str(path))
        mix = nodes.new("ShaderNodeMix")
        mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
        mix.inputs["Factor"].default_value = 1.0
        mix.inputs[7].default_value = linear                  # B (colour)
        links.new(tex.outputs["Color"], mix.inputs[6])         # A (colour)
        links.new(mix.outputs[2], bsdf.inputs["Base Color"])   # Result (colour)
        return mat

    def _world(self, lighting: dict) -> None:
        world = bpy.data.worlds.new("world")
        world.use_nodes = True
        self.scene.world = world
        nodes, links = world.node_tree.nodes, world.node_tree.links
        bg = nodes["Background"]
        bg.inputs["Strength"].default_value = lighting["environment_strength"]
        if lighting.get("hdri"):
            env = nodes.new("ShaderNodeTexEnvironment")
            env.image = bpy.data.images.load(lighting["hdri"])
            mapping = nodes.new("ShaderNodeMapping")
            coords = nodes.new("ShaderNodeTexCoord")
            mapping.inputs["Rotation"].default_value[2] = np.radians(
                lighting["hdri_rotation_deg"])
            links.new(coords.outputs["Generated"], mapping.inputs["Vector"])
            links.new(mapping.outputs["Vector"], env.inputs["Vector"])
            links.new(env.outputs["Color"], bg.inputs["Color"])
        else:
            bg.inputs["Color"].default_value = [*lighting["environment_colour"], 1.0]

    def _lights(self, lighting: dict, power_scale: float) -> None:
        for k, lt in enumerate(lighting["lights"]):
            data = bpy.data.lights.new(f"light{k}", "AREA")
            data.size = lt["size"]
            data.color = lt["colour"]
            data.energy = lt["intensity"] * np.pi * LIGHT_DISTANCE ** 2 * power_scale
            obj = bpy.data.objects.new(f"light{k}", data)
            d = np.asarray(lt["direction"], dtype=np.float64)
            z = d / np.linalg.norm(d)                     # area lights shine along -Z
            x = np.cross([0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0], z)
            x /= np.linalg.norm(x)
            m = np.eye(4)
            m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, np.cross(z, x), z, LIGHT_DISTANCE * z
            obj.matrix_world = Matrix(m.tolist())
            self.scene.collection.objects.link(obj)

    def build(self, spec: dict) -> dict:
        t0 = time.perf_counter()
        self._clear()
        self._configure(spec["settings"])
        for k, part in enumerate(spec["parts"]):
            mesh = bpy.data.meshes.new(f"part{k}")
            mesh.from_pydata(part["vertices"].tolist(), [], part["faces"].tolist())
            if part["uv"] is not None and part["texture"] is not None:
                layer = mesh.uv_layers.new(name="uv")
                layer.data.foreach_set("uv", part["uv"][part["faces"]].ravel())
            mesh.materials.append(self._material(f"mat{k}", part["colour"], part["texture"],
                                                 spec["settings"]["roughness"]))
            obj = bpy.data.objects.new(f"part{k}", mesh)
            obj.pass_index = part["link"] + 1
            self.scene.collection.objects.link(obj)
            self.objects.append((obj, part["link"]))
        self._world(spec["lighting"])
        self._lights(spec["lighting"], spec["settings"]["light_power_scale"])
        cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
        self.scene.collection.objects.link(cam)
        self.scene.camera = cam
        return {"seconds": time.perf_counter() - t0, "device": self.device}

    # -- views --------------------------------------------------------------------------
    def _place(self, view: dict) -> None:
        for obj, link in self.objects:
            obj.matrix_world = Matrix(view["poses"][link].tolist())
        fx, fy, cx, cy = view["fxfycxcy"]
        w, h = view["width"], view["height"]
        cam = self.scene.camera
        cam.matrix_world = Matrix((np.asarray(view["c2w"]) @ CV_TO_BLENDER).tolist())
        data = cam.data
        data.sensor_fit = "HORIZONTAL"
        data.sensor_width = 36.0
        data.lens = fx * 36.0 / w
        big = max(w, h)
        data.shift_x = (0.5 * w - cx) / big
        data.shift_y = (cy - 0.5 * h) / big
        dist = float(np.linalg.norm(np.asarray(view["c2w"])[:3, 3]))
        data.clip_start, data.clip_end = max(1e-3, dist - 0.75), dist + 0.75
        r = self.scene.render
        r.resolution_x, r.resolution_y = w, h
        r.pixel_aspect_x, r.pixel_aspect_y = 1.0, 1.0
        self.scene.cycles.seed = view["seed"]

    def render(self, views: list[dict]) -> list[dict]:
        out = []
        layer = self.scene.view_layers[0]
        base_samples = self.scene.cycles.samples
        for view in views:
            self._place(view)
            labels = view.get("labels", True)
            layer.use_pass_z = layer.use_pass_object_index = labels
            self.scene.cycles.samples = view.get("samples") or base_samples
            path = self.tmp / "view.exr"
            self.scene.render.filepath = str(path)
            t0 = time.perf_counter()
            bpy.ops.render.render(write_still=True)
            seconds = time.perf_counter() - t0
            channels = {name: np.asarray(ch.pixels) for name, ch in
                        OpenEXR.File(str(path), separate_channels=True).channels().items()}
            result = {"seconds": seconds, "rgba": np.stack(
                [_channel(channels, "Combined", c) for c in "RGBA"], -1)}
            if labels:
                result["depth"] = _channel(channels, "Depth", "Z")
                result["ids"] = _channel(channels, "IndexOB", "X")
            out.append(result)
        self.scene.cycles.samples = base_samples
        return out


def _channel(channels: dict, layer_pass: str, c: str) -> np.ndarray:
    for name, pixels in channels.items():
        parts = name.split(".")
        if len(parts) >= 2 and parts[-2] == layer_pass and parts[-1] == c:
            return pixels.astype(np.float32)
    raise KeyError(f"no {layer_pass}.{c} in the EXR (channels: {sorted(channels)})")


def main() -> None:
    conn = Connection(int(sys.argv[1]))
    worker = Worker()
    while True:
        try:
            kind, payload = conn.recv()
        except EOFError:
            return
        try:
            if kind == "quit":
                conn.send(("ok", None))
                return
            if kind == "scene":
                result = worker.build(payload)
            elif kind == "render":
                result = worker.render(payload)
            elif kind == "stats":
                result = {"rss_mb": rss_mb(), "blender": bpy.app.version_string,
                          "device": worker.device, "pid": os.getpid()}
            else:
                raise ValueError(f"unknown request '{kind}'")
            conn.send(("ok", result))
        except Exception:
            conn.send(("error", traceback.format_exc()))


if __name__ == "__main__":
    main()
