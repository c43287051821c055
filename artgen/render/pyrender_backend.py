"""pyrender (OpenGL through EGL): Mesa's llvmpipe on CPU, the NVIDIA driver on GPUs.

Per variant the scene is uploaded once (one node per link); per view only link poses
and the camera change. Two passes per view: the lit colour pass (4x multisampled, for
anti-aliased RGB) and the label pass (pyrender's SEG flag, drawn without multisampling:
every pixel is sampled at its centre), which gives the link ids and the planar depth.
The colour pass's own depth is never used: it is resolved from off-centre samples
(see docs/design.md, Backends).

Faces are drawn once per side with their own normals and back-face culling: PartNet
meshes are wound inconsistently and pyrender does not flip normals of back faces, so
single faces drawn double-sided would be lit from the wrong side half the time. The
label pass draws a second, lighter copy of each link (one indexed primitive per link
with both windings; pyrender culls back faces in SEG mode whatever the material says),
hidden from the colour pass.

A plan's measurement needs only the object's pixels and the part's, not which link is
which, so it draws a third copy: two primitives, the links that stay put and the links
the target joint moves (posed at q = 0, moved together by the joint's one rigid
motion, as the edge rays move them), labelled with one link of each. Pyrender spends
its time per primitive in Python (uniforms, pose lookups: 0.1 s a pass for a 59-link
remote), so a plan's label pass costs what a one-link object's does.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from artgen.cameras import CV_TO_GL, Camera
from artgen.contract import OBJECT_RADIUS
from artgen.render.base import BackendUnavailable, Renderer, RenderSettings
from artgen.render.edges import edge_pixels
from artgen.render.gl import offscreen
from artgen.render.plan import View
from artgen.render.scene import Scene, ScenePart, concatenate


@dataclass
class PyrenderSettings(RenderSettings):
    roughness: float = 0.8
    metallic: float = 0.0


def _basis(z: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit vector z."""
    z = z / np.linalg.norm(z)
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], 1)


def two_sided(vertices: np.ndarray, faces: np.ndarray, *attributes: np.ndarray | None
              ) -> tuple[np.ndarray, ...]:
    """Triangle soup with each face twice, once per winding, with flat normals:
    (positions, normals, *per-corner attributes) for per-vertex `attributes` (None
    stays None)."""
    tri = vertices[faces]                                     # (F, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
    back = faces[:, ::-1]
    positions = np.concatenate([tri, vertices[back]]).reshape(-1, 3)
    normals = np.repeat(np.concatenate([n, -n]), 3, axis=0)
    extra = [None if a is None else
             np.concatenate([a[faces], a[back]]).reshape(-1, a.shape[1]) for a in attributes]
    return (positions.astype(np.float32), normals.astype(np.float32), *extra)


LOOK_AT_MARGIN = 0.25       # beyond the object's sphere: where the look-at jitter can aim


class _OrderedNodes(dict):
    """An insertion-ordered stand-in for the sets pyrender keeps its mesh and light
    nodes in. A set of nodes iterates in memory-address order, which changes from run
    to run; pyrender draws meshes in that order (its depth sort ties for nodes at the
    same pose: coplanar faces of two links) and sums lights in it (float rounding):
    without this, the same variant's RGB differed by a level here and there."""

    def add(self, node) -> None:
        self[node] = None

    def remove(self, node) -> None:
        del self[node]


class PyrenderRenderer(Renderer):
    name = "pyrender"
    measures = True
    Settings = PyrenderSettings

    def __init__(self, settings: PyrenderSettings | None = None, **overrides):
        super().__init__(settings, **overrides)
        try:
            import pyrender
        except Exception as exc:  # PyOpenGL fails to import without an EGL library
            raise BackendUnavailable(f"pyrender cannot start: {exc} (install libegl1 "
                                     "libegl-mesa0 libgl1-mesa-dri libgles2)") from exc
        self._pr = pyrender
        self._cached: tuple | None = None   # (scene, pr.Scene, link nodes, labels)
        self._grouped: tuple | None = None  # (scene, its groups' pr.Scene, their labels)

    def version(self) -> str:
        return self._pr.__version__

    # -- scene ----------------------------------------------------------------------------
    def _primitive(self, part: ScenePart):
        pr = self._pr
        positions, normals, uv, colours = two_sided(part.vertices, part.faces, part.uv,
                                                    part.vertex_colours)
        texture = None
        if part.texture is not None:
            # always RGBA: pyrender uploads rows tightly packed under GL's default 4-byte
            # unpack alignment, so RGB rows of a width that is not a multiple of 4 came
            # out sheared a byte per row (and read past the buffer)
            image = np.asarray(part.texture.convert("RGBA"))
            texture = pr.Texture(source=image, source_channels="RGBA")
        material = pr.MetallicRoughnessMaterial(
            baseColorFactor=part.colour, baseColorTexture=texture,
            metallicFactor=self.settings.metallic, roughnessFactor=self.settings.roughness,
            doubleSided=False)
        return pr.Primitive(positions=positions, normals=normals, color_0=colours,
                            texcoord_0=uv if texture is not None else None, material=material)

    def _label_primitive(self, meshes: list[tuple[np.ndarray, np.ndarray]]):
        """All the faces of (vertices, faces) `meshes`, both windings, in one indexed
        primitive (no shading)."""
        vertices, faces = concatenate(meshes)
        return self._pr.Primitive(
            positions=vertices, indices=np.concatenate([faces, faces[:, ::-1]]),
            material=self._pr.MetallicRoughnessMaterial())

    def _upload(self, scene: Scene):
        """The pyrender scene of `scene`, its link nodes and their label nodes (node,
        id); cached for the last one drawn."""
        if self._cached is not None and self._cached[0] is scene:
            return self._cached[1:]
        pr = self._pr
        light = scene.lighting
        ambient = np.asarray(light.environment_colour) * light.environment_strength
        bg = np.array([*scene.background, 255]) / 255.0
        prs = pr.Scene(bg_color=bg, ambient_light=ambient)
        for kind in ("mesh", "point_light", "spot_light", "directional_light"):
            setattr(prs, f"_{kind}_nodes", _OrderedNodes())   # pyrender 0.1.45's sets
        nodes, labels = [], []
        for k in range(len(scene.link_names)):
            parts = [p for p in scene.parts if p.link == k and len(p.faces)]
            node = pr.Node(name=scene.link_names[k],
                           mesh=pr.Mesh([self._primitive(p) for p in parts]) if parts else None)
            prs.add_node(node)
            nodes.append(node)
            if parts:
                label = pr.Node(mesh=pr.Mesh([self._label_primitive(
                    [(p.vertices, p.faces) for p in parts])], is_visible=False))
                prs.add_node(label, parent_node=node)
                labels.append((label, k + 1))
        for lt in light.lights:
            pose = np.eye(4)
            pose[:3, :3] = _basis(np.asarray(lt.direction))   # shines along -z = -direction
            prs.add(pr.DirectionalLight(color=lt.colour, intensity=lt.intensity), pose=pose)
        self._cached = (scene, prs, nodes, labels)
        return self._cached[1:]

    def _groups(self, scene: Scene) -> tuple:
        """A pyrender scene of the links that stay put and those the target joint moves,
        each one primitive posed at q = 0, and its label nodes (node, id, moves), each
        labelled by its first link. A scene of its own: pyrender sorts and poses every
        mesh node of a scene each pass, hidden ones too."""
        rest, moved = scene.poses(0.0), set(scene.part_links)
        prs, groups = self._pr.Scene(), []
        for moves in (False, True):
            parts = [p for p in scene.parts if (p.link in moved) == moves and len(p.faces)]
            if parts:
                node = self._pr.Node(mesh=self._pr.Mesh([self._label_primitive([
                    (p.vertices @ rest[p.link][:3, :3].T + rest[p.link][:3, 3], p.faces)
                    for p in parts])], is_visible=False))
                prs.add_node(node)
                groups.append((node, min(p.link for p in parts) + 1, moves))
        return prs, groups

    def _target(self, width: int, height: int):
        return offscreen(width, height)

    def _place(self, prs, nodes, scene: Scene, camera: Camera, q: float, poses: dict):
        if q not in poses:
            poses[q] = scene.poses(q)
        for node, pose in zip(nodes, poses[q]):
            prs.set_pose(node, pose)
        self._look(prs, scene, camera)

    def _place_groups(self, prs, groups, scene: Scene, camera: Camera, q: float) -> None:
        """Pose the groups' moving one at `q` (the joint's rigid motion from q = 0)."""
        for node, _, moves in groups:
            if moves:
                prs.set_pose(node, scene.motion(q))
        self._look(prs, scene, camera)

    def _look(self, prs, scene: Scene, camera: Camera) -> None:
        """Put the scene's one camera at `camera`, its clip planes round the object."""
        dist = float(np.linalg.norm(camera.c2w[:3, 3]))
        # the object (or a room around it), and the look-at jitter
        reach = max(OBJECT_RADIUS, scene.radius) + LOOK_AT_MARGIN
        near, far = max(1e-3, dist - reach), dist + reach
        cam = self._pr.IntrinsicsCamera(camera.fx, camera.fy, camera.cx, camera.cy, near, far)
        for old in list(prs.camera_nodes):
            prs.remove_node(old)
        prs.add(cam, pose=camera.c2w @ CV_TO_GL)

    def colour(self, prs, labels, width: int, height: int) -> np.ndarray:
        """(H, W, 3) uint8 from the lit, multisampled colour pass."""
        return self._target(width, height).render(prs, flags=self._pr.RenderFlags.NONE)[0]

    def labels(self, prs, labels, width: int, height: int, only: set[int] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """(ids uint16, planar depth float32) from the single-sample SEG pass (of the
        links whose ids are in `only`, when given)."""
        labels = [(node, k) for node, k, *_ in labels if only is None or k in only]
        seg_map = {node: (k & 255, k >> 8, 0) for node, k in labels}
        for node, _ in labels:
            node.mesh.is_visible = True
        try:
            colour, depth = self._target(width, height).render(
                prs, flags=self._pr.RenderFlags.SEG, seg_node_map=seg_map)
        finally:
            for node, _ in labels:
                node.mesh.is_visible = False
        self.passes += 1
        ids = colour[..., 0].astype(np.uint16)
        if max((k for _, k in labels), default=0) > 255:   # ids past 255 go on in green
            ids |= colour[..., 1].astype(np.uint16) << 8
        return ids, depth

    def _draw(self, scene: Scene, views: Sequence[View]):
        prs, nodes, labels = self._upload(scene)
        w, h = views[0].camera.width, views[0].camera.height
        n = len(views)
        rgb = np.empty((n, h, w, 3), np.uint8)
        depth = np.empty((n, h, w), np.float32)
        ids = np.empty((n, h, w), np.uint16)
        poses: dict[float, np.ndarray] = {}
        for i, view in enumerate(views):
            self._place(prs, nodes, scene, view.camera, view.q, poses)
            rgb[i] = self.colour(prs, labels, w, h)
            ids[i], depth[i] = self.labels(prs, labels, w, h)
        return rgb, depth, ids

    def measure(self, scene: Scene, cameras: Sequence[Camera], states: Sequence[float],
                part_pixels: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Pixel shares covered by the object and by the part, from label passes at the
        cameras' own resolution, their edges settled as a render settles them: a plan
        counts a part's pixels by the rule QA counts the stored masks. With
        `part_pixels`, only views whose edges could carry the part's count across it
        are settled (a settled edge pixel changes the count by one at most). Drawn
        by the two groups' label pass (see the module docstring)."""
        if self._grouped is None or self._grouped[0] is not scene:
            self._grouped = (scene, *self._groups(scene))
        _, group_scene, groups = self._grouped
        part_ids = np.asarray(scene.part_links) + 1
        fg, part = [], []
        for cam, q in zip(cameras, states):
            self._place_groups(group_scene, groups, scene, cam, q)
            ids, depth = self.labels(group_scene, groups, cam.width, cam.height)
            if self.settings.edge_rays and (part_pixels is None or abs(
                    int(np.isin(ids, part_ids).sum()) - part_pixels)
                    <= int(edge_pixels(depth, ids).sum())):
                self.settle(scene, [cam], [q], depth[None], ids[None])
            fg.append(float((ids > 0).mean()))
            part.append(float(np.isin(ids, part_ids).mean()))
        return np.array(fg), np.array(part)

    def occlusion(self, scene: Scene, cameras: Sequence[Camera], states: Sequence[float],
                  size: int = 256) -> np.ndarray:
        """(L,) for each link, how many pixels of the part it hides over the views:
        the label pass of the part's links alone against that of the whole scene."""
        prs, nodes, labels = self._upload(scene)
        part_ids = {k + 1 for k in scene.part_links}
        hidden, poses = np.zeros(len(scene.link_names) + 1, np.int64), {}
        for cam, q in zip(cameras, states):
            s = min(1.0, size / max(cam.width, cam.height))
            small = cam.scaled(max(1, round(cam.width * s)), max(1, round(cam.height * s)))
            self._place(prs, nodes, scene, small, q, poses)
            alone, _ = self.labels(prs, labels, small.width, small.height, only=part_ids)
            ids, _ = self.labels(prs, labels, small.width, small.height)
            covered = ids[(alone > 0) & ~np.isin(ids, list(part_ids))]
            hidden += np.bincount(covered, minlength=len(hidden))
        return hidden[1:]

    def close(self) -> None:
        self._cached = self._grouped = None   # the GL context stays (see offscreen)
