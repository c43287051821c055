"""An offline picture of a :class:`~artgen.view.glyphs.SampleScene`: the viewer's scene
(frusta, points, joint axis and path) drawn headless by pyrender on EGL, for docs and
for machines with no browser (`artgen view ... --screenshot FILE.png`)."""
from __future__ import annotations

import numpy as np

from artgen.cameras import CV_TO_GL, look_at
from artgen.render.gl import offscreen    # sets PYOPENGL_PLATFORM=egl first
from artgen.view import glyphs
from artgen.view.glyphs import SampleScene


def frustum_lines(scene: SampleScene, scale: float = 0.12) -> tuple[np.ndarray, np.ndarray]:
    """(segments (8 per camera, 2, 3), colours (same, 3)) of every camera's frustum:
    the apex to the four image corners at depth `scale`, and the image's edges."""
    segments, colours, blind = [], [], set(scene.blind)
    for c in scene.cameras:
        cam = c.camera
        u = np.array([0.0, cam.width, cam.width, 0.0]) - 0.5
        v = np.array([0.0, 0.0, cam.height, cam.height]) - 0.5
        corners = cam.unproject_pixels(u, v, np.full(4, scale))
        apex = cam.c2w[:3, 3]
        segments += [(apex, p) for p in corners]
        segments += [(corners[k], corners[(k + 1) % 4]) for k in range(4)]
        colours += [glyphs.BLIND_COLOUR if c.index in blind else glyphs.CAMERA_COLOUR] * 8
    return np.asarray(segments), np.asarray(colours, np.uint8)


def _lines(pyrender, segments: np.ndarray, colour) -> object:
    colours = np.broadcast_to(np.asarray(colour, np.float32) / 255,
                              segments.shape[:-1] + (3,)).reshape(-1, 3)
    primitive = pyrender.Primitive(positions=segments.reshape(-1, 3).astype(np.float32),
                                   color_0=np.c_[colours, np.ones(len(colours))],
                                   mode=pyrender.constants.GLTF.LINES)
    return pyrender.Mesh([primitive])


def picture(scene: SampleScene, q: float | None = None, size: tuple[int, int] = (960, 720),
            eye=glyphs.EYE, part_colour: bool = True) -> np.ndarray:
    """(H, W, 3) uint8: the cameras, the points of the state nearest `q` (every state
    when None) and the joint, seen from `eye`."""
    import pyrender
    w, h = size
    state = None if q is None else scene.nearest_state(q)
    cloud = scene.cloud
    at = np.ones(len(cloud.xyz), bool) if state is None else cloud.q == np.float32(state)
    world = pyrender.Scene(bg_color=[1.0, 1.0, 1.0, 1.0], ambient_light=[1.0, 1.0, 1.0])
    if at.any():
        world.add(pyrender.Mesh.from_points(cloud.xyz[at],
                                            colors=cloud.colours(part_colour)[at] / 255))
    segments, colours = frustum_lines(scene)
    shown = [c.index for c in scene.cameras if state is None or c.q == state]
    keep = np.repeat(np.isin([c.index for c in scene.cameras], shown), 8)
    for colour in {tuple(c) for c in colours[keep]}:
        world.add(_lines(pyrender, segments[keep & (colours == colour).all(1)], colour))
    if scene.joint is not None:
        world.add(_lines(pyrender, scene.joint.ends(2 * scene.radius)[None],
                         glyphs.AXIS_COLOUR))
        path = scene.joint.path
        world.add(_lines(pyrender, np.stack([path[:-1], path[1:]], 1), glyphs.PATH_COLOUR))
    if scene.sphere:
        world.add(_lines(pyrender, glyphs.sphere_circles(scene.radius), glyphs.SPHERE_COLOUR))
    pose = look_at(eye, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)) @ CV_TO_GL
    world.add(pyrender.PerspectiveCamera(yfov=np.radians(38.0), aspectRatio=w / h), pose=pose)
    renderer = offscreen(w, h)     # the process's one GL context (see there)
    renderer.point_size = 3.0
    try:
        rgb, _ = renderer.render(world, flags=pyrender.RenderFlags.FLAT)
    finally:
        renderer.point_size = 1.0
    return np.ascontiguousarray(rgb[..., :3])
