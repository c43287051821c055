"""`artgen view`: a local viewer of a sample in 3D, in the browser, through viser.

viser (a Python-driven three.js viewer) serves its whole client from its wheel and
fetches nothing at run time; the scene is built from Python, so what it shows is the
:class:`~artgen.view.glyphs.SampleScene` the tests check and the headless screenshot
(`artgen.view.screenshot`) draws. The server binds 127.0.0.1 unless ``--host`` names
another address, refuses a port that is in use (one line), and stops when asked (its
port freed).

Shown: every camera as a frustum with its RGB view (red: a camera that sees none of
the object); the depth of every view lifted into points in the world frame (coloured
from RGB, the movable part red when asked, points outside the object's sphere
magenta); the target joint's axis (yellow) and the path of its part from q = 0 to 1
(an arc or a segment, orange); a q slider that shows the views and points of the
nearest stored state; a picker over the build's samples with their QA verdicts (when
``qa/report.json`` is there). For an object folder: its meshes posed at q along a
chosen joint, with the joint's axis.
"""
from __future__ import annotations

import json
import socket
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from artgen.errors import ArtgenError, UsageError
from artgen.view.glyphs import (
    AXIS_COLOUR,
    BLIND_COLOUR,
    CAMERA_COLOUR,
    EYE,
    PATH_COLOUR,
    SPHERE_COLOUR,
    SampleScene,
    scene_of,
    sphere_circles,
)

THUMB = 160                               # pixels of the longer side of a frustum's image


def port_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # as servers bind
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def start_server(host: str, port: int):
    """A viser server on host:port, Z up, seen from the picture's eye; a port in use is
    one line (viser would quietly take the next one)."""
    import viser
    if not port_free(host, port):
        raise UsageError(f"{host}:{port} is in use (another viewer?): pass --port")
    server = viser.ViserServer(host=host, port=port, verbose=False)
    server.scene.set_up_direction("+z")                  # the contract's world: Z up
    cam = server.initial_camera
    cam.position, cam.look_at, cam.up = EYE, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)
    return server


def server_url(server) -> str:
    return f"http://{server.get_host()}:{server.get_port()}/"


def qa_verdicts(build: Path) -> dict[str, bool]:
    """Key -> passed every QA check, from the build's qa/report.json ({} without)."""
    path = build / "qa" / "report.json"
    try:
        report = json.loads(path.read_text())
        return {k: all(r["passed"] for r in rs) for k, rs in report["samples"].items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return {}


def _thumb(rgb: np.ndarray) -> np.ndarray:
    step = max(1, int(np.ceil(max(rgb.shape[:2]) / THUMB)))
    return np.ascontiguousarray(rgb[::step, ::step])


@dataclass
class Shown:
    """What the viewer put in the scene for the current sample (read by the tests)."""
    key: str = ""
    frusta: dict[int, object] = field(default_factory=dict)      # view -> handle
    clouds: dict[float, object] = field(default_factory=dict)    # state -> handle
    points: dict[float, int] = field(default_factory=dict)       # state -> point count
    flagged: int = 0                                             # points outside
    axis: np.ndarray | None = None                               # (2, 3)
    error: str = ""


class BuildScenes:
    """A build folder's samples as the viewer picks them: labelled with their QA
    verdicts where qa/report.json is there."""

    def __init__(self, folder: str | Path):
        from artgen.shards.folder import BuildFolder
        self.folder = Path(folder)
        self.build = BuildFolder(self.folder)

    def labels(self) -> dict[str, str]:
        """Label -> key, in the index's order."""
        try:
            keys = [e.key for e in self.build.require().index()]
        except ArtgenError as exc:
            raise UsageError(f"{self.folder}: {exc}") from None
        if not keys:
            raise UsageError(f"{self.folder}: the build has no samples yet")
        verdicts = qa_verdicts(self.folder)
        return {(f"{k} ({'passes' if verdicts[k] else 'FAILS'} QA)" if k in verdicts else k): k
                for k in keys}

    def scene(self, key: str, stride: int = 1) -> SampleScene:
        return scene_of(self.build, key, stride)


class Viewer:
    """A running viewer of a build folder's samples (or of any `scenes` with the verbs
    of :class:`BuildScenes`: a capture's); :meth:`stop` ends it."""

    def __init__(self, source, key: str | None = None, host: str = "127.0.0.1",
                 port: int = 8080, stride: int = 1, point_size: float = 0.01):
        self.scenes = BuildScenes(source) if isinstance(source, (str, Path)) else source
        self.stride, self.point_size = stride, point_size
        self.server = start_server(host, port)
        self.shown = Shown()
        self.scene: SampleScene | None = None
        self._lock = threading.Lock()
        try:
            self._gui(key)
        except BaseException:
            self.server.stop()                  # a refused folder or key holds no port
            raise

    @property
    def url(self) -> str:
        return server_url(self.server)

    # -- the panel -------------------------------------------------------------------
    def _gui(self, key: str | None) -> None:
        gui = self.server.gui
        self.labels = self.scenes.labels()
        keys = list(self.labels.values())
        if key is not None and key not in keys:
            raise UsageError(f"{self.scenes.folder}: no sample '{key}' (see its index.jsonl)")
        first = next(label for label, k in self.labels.items() if k == (key or keys[0]))
        self.picker = gui.add_dropdown("sample", list(self.labels), initial_value=first)
        self.q = gui.add_slider("q", 0.0, 1.0, 0.01, 0.0)
        self.all_states = gui.add_checkbox("every state", False)
        self.part = gui.add_checkbox("part in red", True)
        self.part_only = gui.add_checkbox("part points only", False)
        self.status = gui.add_markdown("")
        self.picker.on_update(lambda _: self.show(self.labels[self.picker.value]))
        for control in (self.q, self.all_states):       # which state: visibility only
            control.on_update(lambda _: self._refresh())
        for control in (self.part, self.part_only):     # which points, which colours
            control.on_update(lambda _: self._recolour())
        self.show(key or keys[0])

    # -- one sample ------------------------------------------------------------------
    def show(self, key: str) -> None:
        """Put sample `key` in the scene; a sample that cannot be read says so in the
        panel (one line) and the viewer goes on serving the others."""
        import viser.transforms as vt
        with self._lock:
            self.server.scene.reset()
            self.shown = Shown(key)
            try:
                scene = self.scene = self.scenes.scene(key, self.stride)
            except ArtgenError as exc:
                self.scene, self.shown.error = None, str(exc).splitlines()[0]
                self.status.content = f"**{key}**: cannot be shown: {self.shown.error}"
                return
            blind = set(scene.blind)
            for c in scene.cameras:
                self.shown.frusta[c.index] = self.server.scene.add_camera_frustum(
                    f"/cameras/view_{c.index:03d}", c.fov_y, c.aspect, scale=0.12,
                    thickness=0.003, image=_thumb(c.rgb), format="jpeg",
                    color=BLIND_COLOUR if c.index in blind else CAMERA_COLOUR,
                    wxyz=vt.SO3.from_matrix(c.camera.c2w[:3, :3]).wxyz,
                    position=c.camera.c2w[:3, 3])
            if scene.joint is not None:
                j = scene.joint
                self.shown.axis = j.ends(2 * scene.radius)
                self.server.scene.add_line_segments(
                    "/joint/axis", self.shown.axis[None], AXIS_COLOUR, thickness=0.006)
                self.server.scene.add_spline_catmull_rom(
                    "/joint/path", j.path, color=PATH_COLOUR, thickness=0.005)
            if scene.sphere:
                self.server.scene.add_line_segments(
                    "/sphere", sphere_circles(scene.radius), SPHERE_COLOUR, thickness=0.003)
            self.shown.flagged = int(scene.cloud.outside.sum())
            notes = [f"**{key}**: {len(scene.cameras)} views, {len(scene.cloud.xyz):,} "
                     f"points at {len(scene.states)} states"]
            if blind:
                notes.append(f"views that see nothing (red): {sorted(blind)}")
            if self.shown.flagged:
                notes.append(f"{self.shown.flagged:,} points outside the object's sphere "
                             "(magenta)")
            notes += scene.problems
            self.status.content = "  \n".join(notes)
            self._clouds()
            self._show_state()

    def _clouds(self) -> None:
        scene, cloud = self.scene, self.scene.cloud
        keep = cloud.part if self.part_only.value else np.ones(len(cloud.xyz), bool)
        colours = cloud.colours(part_colour=self.part.value)
        for handle in self.shown.clouds.values():
            handle.remove()
        self.shown.clouds, self.shown.points = {}, {}
        for k, state in enumerate(scene.states):
            at = keep & (cloud.q == np.float32(state))
            self.shown.points[state] = int(at.sum())
            self.shown.clouds[state] = self.server.scene.add_point_cloud(
                f"/points/state_{k:02d}", cloud.xyz[at], colours[at],
                point_size=self.point_size, point_shape="circle")

    def _recolour(self) -> None:
        """The point clouds again, after a toggle of which points or colours."""
        with self._lock:
            if self.scene is not None:
                self._clouds()
                self._show_state()

    def _refresh(self) -> None:
        """After the slider: the views and points of the state nearest it (or all)."""
        with self._lock:
            if self.scene is not None:
                self._show_state()

    def _show_state(self) -> None:
        state = self.scene.nearest_state(float(self.q.value))
        every = bool(self.all_states.value)
        for c in self.scene.cameras:
            self.shown.frusta[c.index].visible = every or c.q == state
        for s, handle in self.shown.clouds.items():
            handle.visible = every or s == state

    def stop(self) -> None:
        self.server.stop()


class ObjectViewer:
    """An object folder before it is built: its meshes posed at q along a chosen joint
    (the moved links red), with that joint's axis; :meth:`stop` ends it."""

    def __init__(self, folder: str | Path, host: str = "127.0.0.1", port: int = 8080):
        from artgen.assets import load_object
        self.object = load_object(folder)
        self.joints = [j.name for j in self.object.movable_joints()]
        self.server = start_server(host, port)
        self.shown = Shown(self.object.name)
        gui = self.server.gui
        self.joint = gui.add_dropdown("joint", self.joints or ["(none)"])
        self.q = gui.add_slider("q", 0.0, 1.0, 0.01, 0.0)
        gui.add_markdown(f"**{self.object.name}** ({self.object.category}): "
                         f"{len(self.joints)} movable joints")
        for control in (self.joint, self.q):
            control.on_update(lambda _: self.pose())
        self.pose()

    @property
    def url(self) -> str:
        return server_url(self.server)

    def pose(self) -> None:
        import trimesh
        obj, name = self.object, self.joint.value
        q = {name: float(self.q.value)} if name in self.joints else {}
        mesh, face_link, links = obj.posed_mesh(q=q)
        moved = set(obj.moved_links(name)) if q else set()
        colours = np.where(np.isin(face_link, [links.index(m) for m in moved])[:, None],
                           (230, 40, 40, 255), (170, 170, 170, 255)).astype(np.uint8)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=colours)
        self.server.scene.add_mesh_trimesh("/object", mesh)
        if q:
            joint = obj.joints[name]
            pose = obj.link_transforms(q=q)[joint.parent]
            origin = pose[:3, :3] @ np.asarray(joint.origin) + pose[:3, 3]
            axis = pose[:3, :3] @ np.asarray(joint.axis)
            size = float(np.ptp(mesh.vertices, axis=0).max())
            self.shown.axis = np.stack([origin - axis * size / 2, origin + axis * size / 2])
            self.server.scene.add_line_segments("/joint/axis", self.shown.axis[None],
                                                AXIS_COLOUR, thickness=0.006 * size)

    def stop(self) -> None:
        self.server.stop()
