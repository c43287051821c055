"""Part and body meshes from a view source: TSDF fusion of masked RGB-D views.

Cameras all around the object (two rings above, one below) are queried at several
joint states. Body pixels (foreground, not part) are fused as they are: the body does
not move. Part pixels seen at state q are fused in the part's canonical (q=0) pose:
their camera is moved by the inverse of the estimated joint motion from 0 to q, so
views of an open drawer add its inside. Fusion is Open3D's ScalableTSDFVolume (RGB8
colour): it averages depth noise of predicted views, fills no holes it has no
evidence for and meshes by marching cubes; Poisson reconstruction would close
surfaces the views never saw, and those would count against Chamfer distance as
much as holes. Meshes come out with vertex colours in the normalized object frame,
decimated to `keep_faces` of what marching cubes gives.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from artgen.assets.articulated import joint_motion
from artgen.cameras import Camera, orbit_camera
from artgen.recon.joints import JointEstimate
from artgen.recon.sources import Observation, ViewSource


@dataclass
class FusionConfig:
    voxel: float = 1 / 256          # normalized units (the object spans about 1)
    truncation: float = 3.0         # in voxels
    states: tuple = (0.0, 0.5, 1.0)
    azimuths: int = 12              # cameras per ring
    elevations: tuple = (-30.0, 20.0, 55.0)
    distance: float = 1.6
    fov_deg: float = 40.0
    size: int = 256
    keep_faces: float = 0.25        # quadric decimation to this share of the faces (1: none)


def fusion_cameras(c: FusionConfig) -> list[Camera]:
    return [orbit_camera(a, e, c.distance, c.fov_deg, c.size, c.size)
            for e in c.elevations for a in np.linspace(0, 360, c.azimuths, endpoint=False)]


def motion(joint: JointEstimate, q: float) -> np.ndarray:
    """The part's motion from q=0 to q under the estimated joint."""
    return joint_motion(joint.type, joint.axis, joint.origin, joint.range * q)


def _volume(c: FusionConfig):
    import open3d as o3d
    return o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=c.voxel, sdf_trunc=c.truncation * c.voxel,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8)


def _integrate(volume, o: Observation, mask: np.ndarray, extrinsic: np.ndarray) -> None:
    import open3d as o3d
    cam = o.camera
    depth = np.where(mask, o.depth, 0).astype(np.float32)
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(o.rgb)), o3d.geometry.Image(depth),
        depth_scale=1.0, depth_trunc=10.0, convert_rgb_to_intensity=False)
    # Open3D puts pixel centres at integers, artgen at +0.5
    intrinsic = o3d.camera.PinholeCameraIntrinsic(cam.width, cam.height, cam.fx, cam.fy,
                                                  cam.cx - 0.5, cam.cy - 0.5)
    volume.integrate(rgbd, intrinsic, extrinsic)


def _trimesh(m) -> trimesh.Trimesh:
    """An Open3D mesh with vertex colours as a trimesh one."""
    colours = (np.asarray(m.vertex_colors) * 255 + 0.5).astype(np.uint8)
    return trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.triangles),
                           vertex_colors=np.c_[colours, np.full(len(colours), 255, np.uint8)],
                           process=False)


def _mesh(volume) -> trimesh.Trimesh:
    mesh = _trimesh(volume.extract_triangle_mesh())
    # drop specks: connected components with under 1% of the faces (fusion noise)
    if len(mesh.faces):
        labels = trimesh.graph.connected_component_labels(mesh.face_adjacency,
                                                          node_count=len(mesh.faces))
        sizes = np.bincount(labels)
        mesh.update_faces(sizes[labels] >= min(0.01 * len(mesh.faces), sizes.max()))
        mesh.remove_unreferenced_vertices()
    return mesh


def decimate(mesh: trimesh.Trimesh, keep: float) -> trimesh.Trimesh:
    """`mesh` with `keep` of its faces (Open3D's quadric decimation, vertex colours
    carried): marching cubes gives a face or two per voxel of surface, flat sides
    included, four times more than the geometry needs (docs/recon.md, Meshes)."""
    import open3d as o3d
    if keep >= 1 or not len(mesh.faces):
        return mesh
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(mesh.vertices),
                                  o3d.utility.Vector3iVector(mesh.faces))
    m.vertex_colors = o3d.utility.Vector3dVector(mesh.visual.vertex_colors[:, :3] / 255.0)
    m = m.simplify_quadric_decimation(max(1, int(len(mesh.faces) * keep)))
    return _trimesh(m)


def fuse(source: ViewSource, joint: JointEstimate, config: FusionConfig | None = None
         ) -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    """(body, part) meshes; the part in its canonical q=0 pose (either may be empty
    when the source shows nothing of it)."""
    body, parts = fuse_parts([(source, joint)], config)
    return body, parts[0]


def fuse_parts(sources: list[tuple[ViewSource, JointEstimate]],
               config: FusionConfig | None = None
               ) -> tuple[trimesh.Trimesh, list[trimesh.Trimesh]]:
    """A multi-part object (paper section 4.6): one view source per movable part (its
    own input views, its joint moving, the others at rest). Each part is fused from its
    source; the body from every source's body pixels, then with the movable parts
    removed (each source shows the other parts at rest as body): body faces within two
    voxels of a fused part are dropped."""
    c = config or FusionConfig()
    cameras = fusion_cameras(c)
    body, volumes = _volume(c), []
    for source, joint in sources:
        part = _volume(c)
        for q in c.states:
            back = motion(joint, q)               # canonical -> pose at q
            for o in source.observe(cameras, [q] * len(cameras)):
                _integrate(body, o, o.fg & ~o.part, o.camera.w2c)
                if o.part.any():
                    _integrate(part, o, o.part, o.camera.w2c @ back)
        volumes.append(part)
    body_mesh, parts = _mesh(body), [_mesh(v) for v in volumes]
    if len(parts) > 1 and len(body_mesh.faces):
        near = np.zeros(len(body_mesh.faces), bool)
        centres = body_mesh.triangles_center
        for part in parts:
            if len(part.faces):
                near |= cKDTree(part.vertices).query(centres)[0] < 2 * c.voxel
        body_mesh.update_faces(~near)
        body_mesh.remove_unreferenced_vertices()
    return decimate(body_mesh, c.keep_faces), [decimate(p, c.keep_faces) for p in parts]
