"""A sample as 3D things to look at, in plain numpy: camera frusta with their views,
its depth lifted into a coloured point cloud in the world frame, the target joint's
axis and range, and what QA would flag (points outside the object's sphere, cameras
that see nothing). The viewer (`artgen.view.server`) and the offline picture
(`artgen.view.screenshot`) draw the same :class:`SampleScene`."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from artgen.cameras import Camera
from artgen.contract import OBJECT_RADIUS, decode, meta_problems
from artgen.errors import DataError

#: points beyond the object's sphere by more than this share are flagged (as QA's
#: in_sphere check: `artgen.qa.checks.SPHERE_TOL`)
SPHERE_TOL = 0.02
PART_COLOUR = (230, 40, 40)
FLAG_COLOUR = (255, 0, 255)
AXIS_COLOUR, PATH_COLOUR = (240, 200, 0), (255, 140, 0)
CAMERA_COLOUR, BLIND_COLOUR = (40, 40, 40), (220, 0, 0)
SPHERE_COLOUR = (60, 110, 230)
EYE = (2.2, -2.5, 1.7)             # where the viewer and the picture look from (Z up)


@dataclass
class CameraGlyph:
    """One view: where it looks from, what it saw."""
    index: int
    camera: Camera
    q: float
    rgb: np.ndarray                  # (H, W, 3) uint8
    foreground: int                  # pixels of the object in the view

    @property
    def fov_y(self) -> float:
        return float(2 * np.arctan(0.5 * self.camera.height / self.camera.fy))

    @property
    def aspect(self) -> float:
        return self.camera.width / self.camera.height


@dataclass
class Cloud:
    """Every view's foreground pixels lifted to the world frame (one point per pixel,
    every `stride`-th pixel when asked)."""
    xyz: np.ndarray                  # (N, 3) float32
    rgb: np.ndarray                  # (N, 3) uint8
    part: np.ndarray                 # (N,) bool: on the movable part
    view: np.ndarray                 # (N,) int: the view it came from
    q: np.ndarray                    # (N,) float32: that view's joint state
    outside: np.ndarray              # (N,) bool: beyond the object's sphere (flagged)

    def colours(self, part_colour: bool = True, flags: bool = True) -> np.ndarray:
        out = self.rgb.copy()
        if part_colour:
            out[self.part] = PART_COLOUR
        if flags:
            out[self.outside] = FLAG_COLOUR
        return out


@dataclass
class JointGlyph:
    """The target joint in the world frame, and the path its part's centre takes."""
    name: str
    type: str
    origin: np.ndarray               # (3,) a point on the axis
    axis: np.ndarray                 # (3,) unit
    lower: float
    upper: float
    path: np.ndarray                 # (M, 3): an arc (revolute) or a segment (prismatic)

    def ends(self, length: float) -> np.ndarray:
        """(2, 3): the axis drawn `length` long, centred on the origin."""
        return np.stack([self.origin - self.axis * length / 2,
                         self.origin + self.axis * length / 2])


@dataclass
class SampleScene:
    key: str
    cameras: list[CameraGlyph]
    cloud: Cloud
    joint: JointGlyph | None
    radius: float = OBJECT_RADIUS
    problems: list[str] = field(default_factory=list)   # members that did not decode
    sphere: bool = False             # draw the object's sphere (a capture's frame)

    @property
    def states(self) -> list[float]:
        return sorted({c.q for c in self.cameras})

    def nearest_state(self, q: float) -> float:
        return min(self.states, key=lambda s: (abs(s - q), s))

    @property
    def blind(self) -> list[int]:
        """Views that see none of the object (flagged)."""
        return [c.index for c in self.cameras if c.foreground == 0]


def sphere_circles(radius: float, steps: int = 64) -> np.ndarray:
    """(3 * steps, 2, 3): the sphere's three great circles about the axes, as segments."""
    t = np.linspace(0.0, 2 * np.pi, steps + 1)
    ring = np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], 1) * radius
    rings = [ring, ring[:, [0, 2, 1]], ring[:, [2, 0, 1]]]
    return np.concatenate([np.stack([r[:-1], r[1:]], 1) for r in rings])


def rotate(points: np.ndarray, origin: np.ndarray, axis: np.ndarray, angle: float
           ) -> np.ndarray:
    """`points` (N, 3) rotated by `angle` about the line through `origin` along the
    unit `axis` (Rodrigues)."""
    p = points - origin
    c, s = np.cos(angle), np.sin(angle)
    return (p * c + np.cross(axis, p) * s + np.outer(p @ axis, axis) * (1 - c)) + origin


def joint_glyph(record: dict, part_at_zero: np.ndarray, steps: int = 48) -> JointGlyph:
    """The joint of a meta.json `target_joint` record; its path starts at the centre of
    the part's points seen at the lowest state and follows the motion to q = 1."""
    axis = np.asarray(record["axis"], float)
    axis = axis / (np.linalg.norm(axis) or 1.0)
    origin = np.asarray(record["origin"], float)
    lower, upper = float(record["lower"]), float(record["upper"])
    start = part_at_zero.mean(0) if len(part_at_zero) else origin
    t = np.linspace(0.0, 1.0, steps)
    if record["type"] == "prismatic":
        path = start + np.outer(t * (upper - lower), axis)
    else:
        path = np.concatenate([rotate(start[None], origin, axis, a * (upper - lower))
                               for a in t])
    return JointGlyph(record.get("name", ""), record["type"], origin, axis, lower, upper,
                      path)


def sample_scene(meta: dict, members: dict[str, bytes], stride: int = 1) -> SampleScene:
    """The scene of one shard sample (its meta.json parsed); a view whose members do
    not decode is left out and named in `problems` (the rest is shown)."""
    problems = meta_problems(meta)
    if problems:
        raise DataError(f"{meta.get('key', '?') if isinstance(meta, dict) else '?'}: "
                        + "; ".join(problems))
    cameras, parts, bad = [], {k: [] for k in ("xyz", "rgb", "part", "view", "q")}, []
    for i, record in enumerate(meta["views"]):
        try:
            rgb, depth = decode(members, i, "rgb"), decode(members, i, "depth")
            fg, part = decode(members, i, "fg") > 0, decode(members, i, "part") > 0
        except Exception as exc:  # noqa: BLE001 - PNG and EXR decoders raise many types
            bad.append(f"view {i}: {type(exc).__name__}: {exc}"[:300])
            continue
        cam = Camera.from_record(record)
        cameras.append(CameraGlyph(i, cam, float(record["q"]), rgb, int(fg.sum())))
        keep = fg & (depth > 0)
        if stride > 1:
            grid = np.zeros_like(keep)
            grid[::stride, ::stride] = True
            keep &= grid
        v, u = np.nonzero(keep)
        parts["xyz"].append(cam.unproject_pixels(u, v, depth[v, u]).astype(np.float32))
        parts["rgb"].append(rgb[v, u])
        parts["part"].append(part[v, u])
        parts["view"].append(np.full(len(u), i))
        parts["q"].append(np.full(len(u), record["q"], np.float32))
    if not cameras:
        raise DataError(f"{meta['key']}: no view decodes ({bad[0] if bad else 'no views'})")
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    outside = np.linalg.norm(cat["xyz"], axis=1) > OBJECT_RADIUS * (1 + SPHERE_TOL)
    cloud = Cloud(cat["xyz"], cat["rgb"].astype(np.uint8), cat["part"].astype(bool),
                  cat["view"].astype(int), cat["q"], outside)
    joint = None
    if meta.get("target_joint"):
        low = cloud.q == cloud.q.min() if len(cloud.q) else np.zeros(0, bool)
        joint = joint_glyph(meta["target_joint"], cloud.xyz[low & cloud.part])
    return SampleScene(meta["key"], cameras, cloud, joint, problems=bad)


def scene_of(build, key: str, stride: int = 1) -> SampleScene:
    """The scene of sample `key` of a build folder (`artgen.shards.folder.BuildFolder`)."""
    meta, members = build.sample(key)
    return sample_scene(meta, members, stride)
