"""View plans: where each view of a variant looks from and at which joint state.

A plan is a list of (camera, q) views drawn from the variant's seed, child ``"view", i``
per view, so any view re-draws from the metadata alone. Validity has two layers:
geometric (the whole swept object projects inside the image, checked here) and
visual (coverage and part visibility, which need occlusion, measured by a renderer's
label pass: :func:`artgen.render.plan_views` passes one that `measures`). A `screen`
(from the object's visibility map, :mod:`artgen.render.visibility`) passes over the
draws that cannot show the part before any label pass is drawn for them. This module
imports nothing of ``render/``: it is seeded camera geometry and the drawing loop.
"""
from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, field, replace
from functools import cached_property
from typing import Callable, Protocol, Sequence

import numpy as np

from artgen.cameras import Camera, invert_rigid, orbit_cameras
from artgen.host import human_bytes
from artgen.contract import OBJECT_RADIUS
from artgen.errors import ArtgenError
from artgen.seeding import seed_sequence


class PlanError(ArtgenError):
    """A plan that cannot be made: bad settings, or cameras that never see the object.
    `reason` is the message without the variant's key (`key`, when there is one)."""

    def __init__(self, reason: str, key: str | None = None):
        self.reason, self.key = reason, key
        super().__init__(f"{key}: {reason}" if key else reason)


class PartHiddenError(PlanError):
    """The moving part is seen from too few camera slots: `seen` of `views`, where
    `required` are needed (what `joints.others = "reveal"` can mend)."""

    def __init__(self, reason: str, key: str, seen: int, views: int, required: int):
        super().__init__(reason, key)
        self.seen, self.views, self.required = seen, views, required


MAX_SIZE = 16384          # pixels per side: the largest image GL renderers draw
#: a screened draw is passed over when it can show under this share of min_part_pixels
SCREEN_SLACK = 0.5
#: how part visibility is searched: "map" screens redraws by the object's visibility
#: map (the draws are those of "search", minus those the map passes over), "search"
#: measures every draw (as artgen did before the map; meta.json's plan records which)
VISIBILITY = ("map", "search")
MAX_VIEWS = 10_000        # views of one variant
BYTES_PER_PIXEL = 20      # a renderer's arrays (rgb, depth, ids, masks) and encoded files


@dataclass
class CameraConfig:
    """Ranges cameras are drawn from (uniform unless said otherwise)."""

    width: int = 256
    height: int = 256
    distance: tuple[float, float] = (1.2, 2.0)       # eye to look-at point, normalized units
    elevation_deg: tuple[float, float] = (-5.0, 60.0)
    azimuth_deg: tuple[float, float] = (-90.0, 90.0)  # 0 = in front (-X), + towards -Y
    fov_deg: tuple[float, float] = (30.0, 45.0)       # vertical field of view
    principal_jitter: float = 0.02                    # of the image size, each axis
    lookat_jitter: float = 0.05                       # normalized units, each axis
    frame_margin: float = 0.01      # the object stays this share of the size off the border
    min_coverage: float = 0.05      # share of pixels the object covers, per view
    min_part_pixels: int = 12       # visible part pixels (at this resolution) that count
                                    # as "the part is visible" (knobs are small)
    part_visible_share: float = 0.5 # share of views in which the part must be visible
    # a part too small to reach min_part_pixels in enough slots (a knob, a push button):
    # "refuse" the variant, or "aim" the missing slots at the part, close enough that
    # its swept extent spans part_fill of the image height (views marked "aimed")
    small_parts: str = "refuse"
    part_fill: float = 0.5
    max_attempts: int = 50          # per view, camera draws before giving up
    # per_view: each camera draws its own field of view and principal point; per_variant:
    # one draw per variant shared by all its cameras (as LARM's renderer does; its loader
    # reads one K per state); fixed: the middle of fov_deg, principal point centred
    intrinsics: str = "per_view"

    def validate(self) -> None:
        for name, value in asdict(self).items():
            numbers = value if isinstance(value, (tuple, list)) else [value]
            if not all(math.isfinite(v) for v in numbers if isinstance(v, (int, float))):
                raise PlanError(f"camera.{name} {value} is not finite")
        for name in ("distance", "elevation_deg", "azimuth_deg", "fov_deg"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise PlanError(f"camera.{name}: lower {lo} > upper {hi}")
        if self.width < 1 or self.height < 1:
            raise PlanError(f"camera resolution {self.width}x{self.height} is empty")
        if max(self.width, self.height) > MAX_SIZE:
            raise PlanError(f"camera resolution {self.width}x{self.height} is beyond "
                            f"{MAX_SIZE} pixels a side (the largest image GL draws)")
        if not (0 < self.fov_deg[0] and self.fov_deg[1] < 180):
            raise PlanError(f"camera.fov_deg {self.fov_deg} must lie in (0, 180)")
        if self.distance[0] <= 0:
            raise PlanError(f"camera.distance {self.distance} must be positive")
        if self.max_attempts < 1:
            raise PlanError("camera.max_attempts must be at least 1")
        if self.small_parts not in SMALL_PARTS:
            raise PlanError(f"camera.small_parts '{self.small_parts}': expected one of "
                            f"{', '.join(SMALL_PARTS)}")
        if not 0 < self.part_fill <= 1:
            raise PlanError(f"camera.part_fill {self.part_fill} must lie in (0, 1]")
        if self.intrinsics not in INTRINSICS:
            raise PlanError(f"camera.intrinsics '{self.intrinsics}': expected one of "
                            f"{', '.join(INTRINSICS)}")


INTRINSICS = ("per_view", "per_variant", "fixed")
SMALL_PARTS = ("refuse", "aim")
#: (vertical fov in degrees, principal point offset x, y as shares of the image size)
Intrinsics = tuple[float, float, float]


def shared_intrinsics(rng: np.random.Generator, config: CameraConfig) -> Intrinsics | None:
    """What every camera of a variant shares (None for per_view intrinsics)."""
    if config.intrinsics == "per_view":
        return None
    if config.intrinsics == "fixed":
        return float(np.mean(config.fov_deg)), 0.0, 0.0
    fov = float(rng.uniform(*config.fov_deg))
    jx, jy = rng.uniform(-1, 1, 2) * config.principal_jitter
    return fov, float(jx), float(jy)


def sample_camera(rng: np.random.Generator, config: CameraConfig,
                  shared: Intrinsics | None = None,
                  aim: tuple[np.ndarray, float] | None = None) -> Camera:
    """One camera from the configured ranges; `shared` intrinsics replace the drawn
    ones (the draws still happen, so positions do not depend on the mode). With `aim`
    (centre, radius of a part's swept points) it looks at the part from the distance
    at which the part spans `part_fill` of the image height."""
    return sample_cameras(rng, config, 1, shared, aim)[0]


#: what one camera draws from its stream, in order: distance, elevation, azimuth,
#: field of view, the look-at jitter (3), the principal point's jitter (2)
DRAWS = 9


def sample_cameras(rng: np.random.Generator, config: CameraConfig, n: int,
                   shared: Intrinsics | None = None,
                   aim: tuple[np.ndarray, float] | None = None) -> list[Camera]:
    """The next `n` cameras of `rng`'s stream, at once: the cameras `n` calls of
    :func:`sample_camera` would draw (a uniform draw is low + (high - low) * the
    stream's next double, so the doubles drawn as one block are the same)."""
    u = rng.random((n, DRAWS))

    def span(lo_hi, x):
        lo, hi = lo_hi
        return lo + (hi - lo) * x
    dist, elev = span(config.distance, u[:, 0]), span(config.elevation_deg, u[:, 1])
    azim, fov = span(config.azimuth_deg, u[:, 2]), span(config.fov_deg, u[:, 3])
    target = (-1 + 2 * u[:, 4:7]) * config.lookat_jitter
    jx, jy = ((-1 + 2 * u[:, 7:9]) * config.principal_jitter).T
    if shared is not None:
        fov, jx, jy = (np.full(n, float(v)) for v in shared)
    if aim is not None:
        centre, radius = aim
        target = centre + target * radius
        dist = radius / np.tan(np.radians(fov) / 2) / config.part_fill
    cams = orbit_cameras(azim, elev, dist, fov, config.width, config.height, target)
    return [replace(c, cx=c.width * (0.5 + x), cy=c.height * (0.5 + y))
            for c, x, y in zip(cams, jx.tolist(), jy.tolist())]


def largest_part_pixels(config: CameraConfig, radius: float) -> float:
    """Pixels a part of `radius` covers at most in a whole-object view (a disc at the
    nearest distance and narrowest field of view of the ranges)."""
    f = 0.5 * config.height / math.tan(math.radians(config.fov_deg[0]) / 2)
    return math.pi * (f * radius / max(config.distance[0] - OBJECT_RADIUS, 1e-3)) ** 2


def in_frame(camera: Camera, points: np.ndarray, near: float = 1e-3,
             margin: float = 0.0) -> bool:
    """Whether every point is in front of the camera and projects inside the image,
    `margin` (a share of the image size) away from its border."""
    return bool(in_frames([camera], points, near, margin)[0])


def in_frames(cameras: Sequence[Camera], points: np.ndarray, near: float = 1e-3,
              margin: float = 0.0) -> np.ndarray:
    """(N,) :func:`in_frame` of each camera (one size and principal point model)."""
    w2c = np.stack([invert_rigid(c.c2w) for c in cameras])
    p = points[None] @ w2c[:, :3, :3].transpose(0, 2, 1) + w2c[:, None, :3, 3]
    z = p[..., 2]
    f = np.array([[c.fx, c.fy, c.cx, c.cy] for c in cameras])
    with np.errstate(divide="ignore", invalid="ignore"):
        u = f[:, :1] * p[..., 0] / z + f[:, 2:3]
        v = f[:, 1:2] * p[..., 1] / z + f[:, 3:4]
    w, h = cameras[0].width, cameras[0].height
    mx, my = margin * w, margin * h
    return np.all((z > near) & (u >= mx) & (v >= my) & (u <= w - mx) & (v <= h - my), axis=1)


@dataclass
class PlanConfig:
    """How a variant's views are spread over cameras and joint states.

    ``mixed``: `views` views, `endpoint_share` of them at q=0 and as many at q=1, the
    rest at q ~ U(0, 1), each with its own camera. ``paired``: `views` cameras, each
    rendered at every state in `states` (views x len(states) views in all).
    """

    mode: str = "mixed"
    views: int = 32
    endpoint_share: float = 0.25
    states: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
    camera: CameraConfig = field(default_factory=CameraConfig)
    visibility: str = "map"       # see VISIBILITY

    def validate(self) -> None:
        if self.mode not in ("mixed", "paired"):
            raise PlanError(f"plan.mode '{self.mode}': expected 'mixed' or 'paired'")
        if self.visibility not in VISIBILITY:
            raise PlanError(f"plan.visibility '{self.visibility}': expected one of "
                            f"{', '.join(VISIBILITY)}")
        if self.views < 1:
            raise PlanError(f"plan.views must be at least 1 (got {self.views})")
        if not 0 <= self.endpoint_share <= 0.5:
            raise PlanError(f"plan.endpoint_share {self.endpoint_share} must lie in [0, 0.5]")
        if self.mode == "paired":
            if not self.states:
                raise PlanError("plan.states is empty: a paired plan needs states")
            bad = [q for q in self.states if not 0.0 <= q <= 1.0]
            if bad:
                raise PlanError(f"plan.states {bad} outside [0, 1]")
        self.camera.validate()
        if self.total_views > MAX_VIEWS:
            raise PlanError(f"{self.total_views} views per variant is more than {MAX_VIEWS} "
                            f"(they would need about {human_bytes(self.variant_bytes)} of "
                            "memory per variant); a variant's views are rendered and held "
                            "together")

    @property
    def total_views(self) -> int:
        """Views of one variant: `views`, times the states of a paired plan."""
        return self.views * (len(self.states) if self.mode == "paired" else 1)

    @property
    def variant_bytes(self) -> int:
        """About what one variant's views take in memory while they render (judged by
        the worker that renders them, `artgen.host.check_memory`, not here: the machine
        that parses a recipe is not the one that renders it)."""
        return self.total_views * self.camera.width * self.camera.height * BYTES_PER_PIXEL

    def record(self) -> dict:
        return asdict(self)


@dataclass
class View:
    camera: Camera
    q: float
    camera_index: int           # views sharing a camera (paired plans) share this
    aimed: bool = False         # the camera looks at the part, the object may leave the frame

    def record(self) -> dict:
        return {"q": self.q, "camera_index": self.camera_index, "aimed": self.aimed,
                **self.camera.record()}


@dataclass
class Plan:
    views: list[View]
    config: PlanConfig

    def __len__(self) -> int:
        return len(self.views)

    def record(self) -> dict:
        return {"config": self.config.record(), "views": [v.record() for v in self.views]}


#: measure(cameras, states) -> (fg_share, part_share), arrays of the views' pixel
#: shares covered by the object and by the moving part.
Measure = Callable[[Sequence[Camera], Sequence[float]], tuple[np.ndarray, np.ndarray]]
class Screen(Protocol):
    """The most pixels of the moving part each view can show (an upper estimate), and
    the most any camera can (`most`: the longest focal length of `height` pixels and
    `fov_deg`, from `distance` to the part's centre)."""

    centre: np.ndarray        # the part's centre

    def __call__(self, cameras: Sequence[Camera], states: Sequence[float]) -> np.ndarray: ...

    def most(self, height: int, fov_deg: float, distance: float) -> float: ...


#: screens(measured) -> a Screen, or None to measure every draw; asked before each
#: redraw with how many redraws the plan has measured so far (a screen that costs a
#: survey is worth it only to a search that is already long).
Screens = Callable[[int], "Screen | None"]


def _states(config: PlanConfig, rng: np.random.Generator) -> list[float]:
    """The q of each camera (mixed) drawn from the plan's own stream."""
    n = config.views
    k = int(round(config.endpoint_share * n))
    qs = [0.0] * k + [1.0] * k + list(rng.uniform(0.0, 1.0, n - 2 * k))
    return [float(q) for q in qs]


def make_plan(variant, config: PlanConfig | None = None,
              measure: Measure | None = None, screens: Screens | None = None) -> Plan:
    """Draw a valid plan for `variant` (see the module docstring for validity).

    Each camera slot i draws from ``seed_sequence(seed, object, joint, index, "view",
    i)`` until it passes (at most `max_attempts` draws); if fewer than
    `part_visible_share` of the slots see the part, slots that do not are drawn again
    (bounded); then, with ``small_parts = "aim"``, as many of them as are missing are
    drawn as cameras aimed at the part (at once when the part is too small for any
    whole-object view to show `min_part_pixels` of it); else, or when that fails too,
    a PartHiddenError. With ``visibility = "map"`` and `screens`, the redrawn and
    aimed draws a screen says cannot show SCREEN_SLACK of `min_part_pixels` fail in
    their round without being measured (rounds as in a search, so the plan is the
    search's wherever the screen rules out only draws a label pass would fail); when a
    screen is at hand from the start (the object's map is held), a part that too few
    slots' draws could show is refused before any label pass, and a redraw that can
    no longer reach the required slots (those seen, with those whose draws left
    include one the screen lets through) stops with the refusal it would end in.
    """
    config = config or PlanConfig()
    config.validate()
    slots = _Slots(variant, config, measure,
                   screens if config.visibility == "map" else None)
    slots.refuse_unseeable()
    slots.cover()
    slots.show_part()
    return slots.plan()


class _Slots:
    """The camera slots of one plan while they are drawn: each slot's random stream,
    states, camera so far, draws used and whether it sees the part."""

    def __init__(self, variant, config: PlanConfig, measure: Measure | None,
                 screens: Screens | None = None):
        self.variant, self.config, self.measure, self.screens = (variant, config, measure,
                                                                 screens)
        self.redrawn = 0                        # redraws measured
        self.cam = cam = config.camera
        obj = variant.object
        seed_path = (variant.seed, obj.name, variant.joint, variant.index)
        self.static = getattr(variant, "is_static", False)
        self.held = getattr(variant, "held", None)
        self.swept = obj.sweep_points(None if self.static else variant.joint, held=self.held)
        n = config.views
        if self.static:                              # no joint state: every view at q = 0
            self.states = [[0.0]] * n
        elif config.mode == "mixed":
            self.states = [[q] for q in _states(config, np.random.default_rng(
                seed_sequence(*seed_path, "states")))]
        else:
            self.states = [list(map(float, config.states))] * n
        self.rngs = [np.random.default_rng(seed_sequence(*seed_path, "view", i))
                     for i in range(n)]
        self.initial = copy.deepcopy(self.rngs)      # each slot's stream from its start
        self.passed: dict[tuple[int, int], np.ndarray] = {}   # see `screened`
        self.shared = shared_intrinsics(np.random.default_rng(
            seed_sequence(*seed_path, "intrinsics")), cam)
        self.cameras: list[Camera | None] = [None] * n
        self.part_seen = np.zeros(n, dtype=bool)
        self.aimed = np.zeros(n, dtype=bool)
        self.attempts = np.zeros(n, dtype=int)
        self.best = np.full(n, -1.0)            # best coverage measured; -1: none in frame
        self.part_min = cam.min_part_pixels / (cam.width * cam.height)   # as a share
        self.need_part = 0 if self.static else int(np.ceil(cam.part_visible_share * n))

    def measured(self, drawn: list[tuple[int, Camera]]) -> tuple[np.ndarray, np.ndarray]:
        """(object share, part share) of each drawn camera, the least over its states."""
        if self.measure is None:
            ones = np.ones(len(drawn))
            return ones, ones
        states = [self.states[i] for i, _ in drawn]
        fg, part = self.measure([c for (_, c), qs in zip(drawn, states) for _ in qs],
                                [q for qs in states for q in qs])
        splits = np.cumsum([len(qs) for qs in states])[:-1]
        return (np.array([x.min() for x in np.split(np.asarray(fg), splits)]),
                np.array([x.min() for x in np.split(np.asarray(part), splits)]))

    def draw(self, slots, aim=None) -> list[tuple[int, Camera]]:
        """The next in-frame camera of each slot that has draws left (with `aim`, a
        camera aimed at the part: (centre, radius, its swept points))."""
        out = []
        for i in slots:
            while self.attempts[i] < self.cam.max_attempts:
                self.attempts[i] += 1
                cam = sample_camera(self.rngs[i], self.cam, self.shared,
                                    None if aim is None else aim[:2])
                points = self.swept if aim is None else aim[2]
                if in_frame(cam, points, margin=self.cam.frame_margin):
                    out.append((i, cam))
                    break
        return out

    @cached_property
    def part_points(self) -> tuple[np.ndarray, np.ndarray, float]:
        """The part's swept points, their centre and radius (what aimed cameras see)."""
        points = self.variant.object.sweep_points(self.variant.joint, held=self.held,
                                                  moved_only=True)
        centre = 0.5 * (points.min(0) + points.max(0))
        return points, centre, max(float(np.linalg.norm(points - centre, axis=1).max()), 1e-3)

    def screened(self, i: int, screen: Screen, phase: int) -> np.ndarray:
        """(max_attempts,) whether each of slot `i`'s draws in `phase` (0: whole-object
        cameras, 1: aimed ones, drawn after them) is in frame and one `screen` lets
        through: its stream replayed from the start (a copy). Kept: a plan has one screen."""
        if (i, phase) in self.passed:
            return self.passed[i, phase]
        cam, least = self.cam, SCREEN_SLACK * self.cam.min_part_pixels
        points, centre, radius = self.part_points
        rng, qs = copy.deepcopy(self.initial[i]), self.states[i]
        for k in range(phase + 1):             # each phase's draws at once
            drawn = sample_cameras(rng, cam, cam.max_attempts, self.shared,
                                   None if k == 0 else (centre, radius))
        framed = np.flatnonzero(in_frames(drawn, self.swept if phase == 0 else points,
                                          margin=cam.frame_margin))
        passed = np.zeros(len(drawn), bool)
        if len(framed):
            shown = screen([drawn[j] for j in framed for _ in qs], list(qs) * len(framed))
            passed[framed] = shown.reshape(len(framed), len(qs)).min(1) >= least
        self.passed[i, phase] = passed
        return passed

    def refuse_unseeable(self) -> None:
        """0) With a screen at hand, count the slots whose draws (whole-object draws,
        then aimed ones with "aim") include one the screen lets through; fewer than
        are required: a PartHiddenError now."""
        screen = None if self.screens is None or not self.need_part else self.screens(0)
        if screen is None:
            return
        cam, least = self.cam, SCREEN_SLACK * self.cam.min_part_pixels
        phases = 2 if cam.small_parts == "aim" else 1
        nearest = cam.distance[0] - float(np.linalg.norm(screen.centre)) \
            - math.sqrt(3) * cam.lookat_jitter
        if phases == 1 and screen.most(cam.height, cam.fov_deg[0], nearest) < least:
            self.refuse_by_map(0, phases)           # too small from anywhere: no replay
        can = sum(any(self.screened(i, screen, k).any() for k in range(phases))
                  for i in range(self.config.views))
        if can < self.need_part:
            self.refuse_by_map(can, phases)

    def refuse_hopeless(self, screen: Screen) -> None:
        """While slots are redrawn for the part (the last phase when small parts are
        refused): the slots that see it, with those whose draws left include one the
        screen lets through, are fewer than are required: the search can only fail,
        so it fails now, with the reason it would give."""
        hopeful = np.array([self.screened(i, screen, 0) for i in range(self.config.views)])
        left = np.arange(self.cam.max_attempts)[None] >= self.attempts[:, None]
        can = int((self.part_seen | (hopeful & left).any(1)).sum())
        if can < self.need_part:
            self.refuse_by_map(can, 1)

    def refuse_by_map(self, can: int, phases: int) -> None:
        """The PartHiddenError of a part the map says `can` slots at most could show."""
        cam, n = self.cam, self.config.views
        raise PartHiddenError(
            f"the moving part is visible in at most {can} of {n} camera slots after "
            f"{cam.max_attempts} draws each (judged by the object's visibility map); "
            f"{self.need_part} are required (part_visible_share={cam.part_visible_share})"
            + ("; cameras aimed at it would not see it either (hidden by another part? "
               "see joints.others = \"reveal\")" if phases > 1 else
               "; for small parts (knobs, buttons) set plan.camera.small_parts = \"aim\""),
            self.variant.key, can, n, self.need_part)

    def cover(self) -> None:
        """1) Every slot gets a camera that covers `min_coverage` of the image."""
        cam, pending = self.cam, list(range(self.config.views))
        while pending:
            drawn = self.draw(pending)
            lost = sorted(set(pending) - {i for i, _ in drawn})
            if lost:
                best = self.best[lost[0]]
                what = (f"covers {cam.min_coverage:.1%} of the image (best {best:.2%})"
                        if best >= 0 else "keeps the object in frame")
                raise PlanError(f"no camera in the configured ranges {what} after "
                                f"{cam.max_attempts} draws (view slots {lost[:5]}); widen "
                                "the camera ranges or relax the thresholds",
                                self.variant.key)
            fg, part = self.measured(drawn)
            pending = []
            for (i, c), f, p in zip(drawn, fg, part):
                self.best[i] = max(self.best[i], f)
                if f >= cam.min_coverage:
                    self.cameras[i], self.part_seen[i] = c, p >= self.part_min
                else:
                    pending.append(i)

    def redraw_for_part(self, slots, aim=None) -> None:
        """Draw `slots` again until each sees the part or runs out of draws."""
        least = SCREEN_SLACK * self.cam.min_part_pixels
        while self.part_seen.sum() < self.need_part:
            screen = None if self.screens is None else self.screens(self.redrawn)
            if screen is not None and aim is None and self.cam.small_parts == "refuse":
                self.refuse_hopeless(screen)
            drawn = self.draw([i for i in slots if not self.part_seen[i]], aim)
            if not drawn:
                return
            if screen is not None:        # a draw the screen rules out fails unmeasured,
                drawn = [(i, c) for i, c in drawn   # in its round, as it would measured
                         if screen([c] * len(self.states[i]), self.states[i]).min() >= least]
                if not drawn:
                    continue
            self.redrawn += len(drawn)
            fg, part = self.measured(drawn)
            for (i, c), f, p in zip(drawn, fg, part):
                if f >= self.cam.min_coverage and p >= self.part_min:
                    self.cameras[i], self.part_seen[i] = c, True
                    self.aimed[i] = aim is not None

    def show_part(self) -> None:
        """2) Enough slots see the part: redraw, 3) aim the missing ones at it, or
        raise a PartHiddenError."""
        cam, n = self.cam, self.config.views
        if self.part_seen.sum() >= self.need_part:
            return
        part_points, centre, radius = self.part_points
        aim = cam.small_parts == "aim"
        most = largest_part_pixels(cam, radius)
        if not aim and 2 * most < cam.min_part_pixels:     # no draw can show it: say so now
            raise PartHiddenError(
                f"the moving part covers at most {most:.1f} pixels in any whole-object view "
                f"of the camera ranges, under the {cam.min_part_pixels} it must show; for "
                "small parts (knobs, buttons) set plan.camera.small_parts = \"aim\"",
                self.variant.key, int(self.part_seen.sum()), n, self.need_part)
        small = most < cam.min_part_pixels
        if not (aim and small):
            self.redraw_for_part(range(n))
        if aim and self.part_seen.sum() < self.need_part:
            unseen = [i for i in range(n) if not self.part_seen[i]]
            k = self.need_part - int(self.part_seen.sum())   # spread over slots and states
            missing = [unseen[j] for j in np.linspace(0, len(unseen) - 1, k).round().astype(int)]
            self.attempts[missing] = 0
            self.redraw_for_part(missing, (centre, radius, part_points))
        seen = int(self.part_seen.sum())
        if seen < self.need_part:
            raise PartHiddenError(
                f"the moving part is visible in {seen} of {n} camera slots after "
                f"{cam.max_attempts} draws each; {self.need_part} are required "
                f"(part_visible_share={cam.part_visible_share})"
                + ("; cameras aimed at it did not see it either (hidden by another "
                   "part? see joints.others = \"reveal\")" if aim else
                   "; for small parts (knobs, buttons) set plan.camera.small_parts = \"aim\""),
                self.variant.key, seen, n, self.need_part)

    def plan(self) -> Plan:
        views = [View(self.cameras[i], q, i, bool(self.aimed[i]))
                 for i in range(self.config.views) for q in self.states[i]]
        return Plan(views, self.config)
