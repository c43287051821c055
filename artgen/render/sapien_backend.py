"""SAPIEN 3 (Vulkan rasterizer), for machines with a Vulkan GPU.

Each link is a kinematic entity whose visuals are the link's parts (written once per
variant as GLB files, textures included); per view only entity poses and the camera
pose change. Colour comes from the "Color" picture; ids from the entity-level
"Segmentation" picture and planar depth from the camera-space "Position" picture,
both rasterized per pixel centre without blending. On a machine without a Vulkan
device SAPIEN says "failed to find a rendering device", and this backend raises
BackendUnavailable with that reason.
"""
from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh

from artgen.render.base import BackendUnavailable, Renderer, RenderSettings
from artgen.render.plan import View
from artgen.render.scene import Scene

#: Columns: SAPIEN's camera axes (x forward, y left, z up) in OpenCV camera axes
#: (x right, y down, z forward).
CV_TO_SAPIEN = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0],
                         [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def sapien_pose_matrix(c2w: np.ndarray) -> np.ndarray:
    """The SAPIEN camera-entity pose for an OpenCV c2w (same centre, axes relabelled)."""
    return c2w @ CV_TO_SAPIEN


@dataclass
class SapienSettings(RenderSettings):
    shader: str = "default"       # SAPIEN's shader directory name ("default", "rt", ...)


class SapienRenderer(Renderer):
    name = "sapien"
    Settings = SapienSettings
    needs_gpu = True                  # Vulkan: there is no CPU path to time

    def __init__(self, settings: SapienSettings | None = None, **overrides):
        super().__init__(settings, **overrides)
        try:
            import sapien
        except ImportError as exc:
            raise BackendUnavailable(f"sapien: not installed ({exc}); "
                                     "pip install 'artgen[sapien]'") from exc
        self._sapien = sapien
        try:
            sapien.render.set_camera_shader_dir(self.settings.shader)
            # fails here without a Vulkan device; probing with sapien.Scene() instead
            # leaves a half-built scene whose __del__ crashes the interpreter
            sapien.render.RenderSystem()
        except RuntimeError as exc:
            raise BackendUnavailable(f"sapien: {exc}") from exc
        self._loaded: tuple[Scene, object, list, dict] | None = None
        self._tmp = Path(tempfile.mkdtemp(prefix="artgen-sapien-"))

    def version(self) -> str:
        return self._sapien.__version__

    def _build(self, scene: Scene):
        if self._loaded is not None and self._loaded[0] is scene:
            return self._loaded[1:]
        sp = self._sapien
        shutil.rmtree(self._tmp, ignore_errors=True)
        self._tmp.mkdir()
        s = sp.Scene()
        light = scene.lighting
        s.set_ambient_light(list(np.asarray(light.environment_colour)
                                 * light.environment_strength))
        for lt in light.lights:
            s.add_directional_light(-np.asarray(lt.direction),
                                    list(np.asarray(lt.colour) * lt.intensity))
        entities, ids = [], {}
        for k, name in enumerate(scene.link_names):
            builder = s.create_actor_builder()
            for j, part in enumerate(p for p in scene.parts if p.link == k):
                path = self._tmp / f"link{k}_part{j}.glb"
                _part_mesh(part).export(path)
                builder.add_visual_from_file(str(path))
            entity = builder.build_kinematic(name=name)
            entities.append(entity)
            ids[entity.per_scene_id] = k + 1
        self._loaded = (scene, s, entities, ids)
        return s, entities, ids

    def _draw(self, scene: Scene, views: Sequence[View]):
        sp = self._sapien
        s, entities, ids = self._build(scene)
        w, h = views[0].camera.width, views[0].camera.height
        camera = s.add_camera("artgen", w, h, 1.0, 0.01, 10.0)
        lut = np.zeros(max(ids) + 1, np.uint16)
        for entity_id, link_id in ids.items():
            lut[entity_id] = link_id
        bg = np.asarray(scene.background, np.float64) / 255.0
        rgb, depth, out_ids, poses = [], [], [], {}
        try:
            for v in views:
                if v.q not in poses:
                    poses[v.q] = scene.poses(v.q)
                for entity, pose in zip(entities, poses[v.q]):
                    entity.set_pose(sp.Pose(pose.astype(np.float32)))
                c = v.camera
                dist = float(np.linalg.norm(c.c2w[:3, 3]))
                camera.set_perspective_parameters(max(1e-3, dist - 0.75), dist + 0.75,
                                                  c.fx, c.fy, c.cx, c.cy, 0.0)
                camera.entity.set_pose(sp.Pose(sapien_pose_matrix(c.c2w).astype(np.float32)))
                s.update_render()
                camera.take_picture()
                colour = camera.get_picture("Color").astype(np.float64)
                rgb.append(np.round(np.clip(colour[..., :3] * colour[..., 3:4]
                                            + bg * (1 - colour[..., 3:4]), 0, 1) * 255)
                           .astype(np.uint8))
                seg = camera.get_picture("Segmentation")[..., 1]
                out_ids.append(lut[np.clip(seg, 0, len(lut) - 1)])
                depth.append(-camera.get_picture("Position")[..., 2])
        finally:
            s.remove_camera(camera)
        return np.stack(rgb), np.stack(depth).astype(np.float32), np.stack(out_ids)

    def close(self) -> None:
        self._loaded = None
        shutil.rmtree(self._tmp, ignore_errors=True)


def _part_mesh(part) -> trimesh.Trimesh:
    """A ScenePart as a trimesh with its material, for GLB export."""
    colour = (np.asarray(part.colour) * 255).round().astype(np.uint8)
    if part.vertex_colours is not None:
        visual = trimesh.visual.ColorVisuals(
            vertex_colors=(part.vertex_colours * 255).round().astype(np.uint8))
    elif part.texture is not None:
        material = trimesh.visual.material.PBRMaterial(
            baseColorTexture=part.texture, baseColorFactor=colour, metallicFactor=0.0,
            roughnessFactor=0.8, doubleSided=True)
        visual = trimesh.visual.TextureVisuals(uv=part.uv, material=material)
    else:
        material = trimesh.visual.material.PBRMaterial(
            baseColorFactor=colour, metallicFactor=0.0, roughnessFactor=0.8,
            doubleSided=True)
        visual = trimesh.visual.TextureVisuals(material=material)
    return trimesh.Trimesh(part.vertices, part.faces, visual=visual, process=False)
