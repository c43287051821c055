"""Reference labels by ray casting (Embree through trimesh), independent of any renderer.

One ray per pixel centre against the posed mesh: the first hit gives the link id and
the planar depth. Slower than rasterizing, but it shares no code with the backends,
which is what makes it a reference for tests and QA.
"""
from __future__ import annotations

import numpy as np
import trimesh

from artgen.cameras import Camera, pixel_rays


def raycast_labels(obj, camera: Camera, q: dict[str, float] | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(ids uint16 with 0 = background and k+1 = link k of `obj.links`, planar depth)."""
    mesh, face_link, _ = obj.posed_mesh(q)
    origins, dirs = pixel_rays(camera)
    o, d = origins.reshape(-1, 3), dirs.reshape(-1, 3)
    points, ray, tri = mesh.ray.intersects_location(o, d, multiple_hits=False)
    ids = np.zeros(len(o), np.uint16)
    depth = np.zeros(len(o), np.float32)
    ids[ray] = face_link[tri] + 1
    depth[ray] = trimesh.transform_points(points, camera.w2c)[:, 2]
    shape = (camera.height, camera.width)
    return ids.reshape(shape), depth.reshape(shape)
