"""Joint estimation from a view source (paper section 3.2).

The joint type is given. The source is queried at `states` joint states with the same
cameras; for each camera and each pair of consecutive states, 2D correspondences are
found inside the part masks, matches with no motion or without depth are dropped,
and the rest are unprojected with depth and camera into 3D pairs (P at q_a, Q at q_b).
Each residual is weighted by what the evidence fixes (`Pairs`): the motion along the
surface normal by depth, across it only where the image is textured. Each pair of
states gets a rigid motion by RANSAC around Kabsch; the inliers of all cameras and
pairs are then pooled into one weighted least-squares fit of the joint:

  * revolute: axis direction a, a point c on the axis and the angle per unit q, k:
    Q = R(a, k (q_b - q_a)) (P - c) + c;
  * prismatic: direction a and distance per unit q, k: Q = P + k (q_b - q_a) a.

A revolute fit's k is then checked by render and compare (`refine_angle`), for turns
too large between states for the matcher. `range` is the motion from q=0 to q=1 (k),
reported positive with the axis signed to match. The matching lives in
:mod:`artgen.recon.matching`, the rigid and joint fits in :mod:`artgen.recon.rigid`.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from artgen.assets.articulated import joint_motion
from artgen.cameras import Camera, orbit_camera
from artgen.errors import ArtgenError, UsageError
from artgen.recon.matching import MATCHERS, Pairs, correspondences, part_points, weighted_norm
from artgen.recon.rigid import fit_prismatic, fit_revolute, ransac_rigid
from artgen.recon.sources import Observation, ViewSource


class EstimationError(ArtgenError):
    """The view source gave too little evidence to estimate the joint."""


@dataclass
class JointEstimate:
    type: str
    axis: np.ndarray
    origin: np.ndarray           # a point on the axis (closest to the object centre)
    range: float                 # motion from q=0 to q=1: radians or length
    matches: int = 0             # 3D pairs found
    inliers: int = 0             # pairs the fit kept
    residual: float = 0.0        # RMS of the kept pairs after the fit
    details: dict = field(default_factory=dict)

    def record(self) -> dict:
        out = asdict(self)
        out["axis"], out["origin"] = self.axis.tolist(), self.origin.tolist()
        return out


def _footprint(camera: Camera, points: np.ndarray) -> float:
    """World size of one pixel at the median depth of `points`."""
    z = (points @ camera.w2c[:3, :3].T + camera.w2c[:3, 3])[:, 2]
    return float(np.median(z) / camera.fx)


def _pair(a: Observation, b: Observation, matcher: str, rng: np.random.Generator,
          px_tol: float, found: dict, weights: str) -> bool:
    """Add the RANSAC inliers of one pair of states to `found`; whether it had any."""
    pairs = correspondences(a, b, matcher, weights=weights)
    inl = np.zeros(len(pairs), bool)
    if len(pairs) >= 6:
        tol = px_tol * _footprint(a.camera, pairs.p)
        inl = ransac_rigid(pairs.p, pairs.q, rng, tol, sqrt_w=pairs.sqrt_w)
    found["pairs"].append(int(inl.sum()))
    if inl.sum() < 6:
        return False
    found["sets"].append(pairs[inl])
    found["dq"].append(np.full(inl.sum(), b.q - a.q))
    found["tol"].append(np.full(inl.sum(), tol))
    return True


def _pairs(source: ViewSource, cameras: list[Camera], qs: np.ndarray, matcher: str,
           rng: np.random.Generator, px_tol: float, found: dict, weights: str = ""
           ) -> list[Observation]:
    """Query every camera at every state; pool the RANSAC inliers of consecutive states
    into `found`, or of the first and last where neighbours show too little motion
    (buttons). Inliers lie within `px_tol` pixels' world size of the pair's rigid
    motion."""
    n = len(qs)
    obs = source.observe([c for c in cameras for _ in qs], [q for _ in cameras for q in qs])
    for i in range(len(cameras)):
        row = obs[i * n:(i + 1) * n]
        used = sum(_pair(a, b, matcher, rng, px_tol, found, weights)
                   for a, b in zip(row, row[1:]))
        if not used and n > 2:          # motion too small between neighbours: 0 -> 1
            _pair(row[0], row[-1], matcher, rng, px_tol, found, weights)
    return obs


def agreement(a: Observation, b: Observation, points: np.ndarray, motions: np.ndarray,
              tol: float, chunk: int = 65536) -> np.ndarray:
    """For each 4x4 motion (M, 4, 4): the share of `points` (the part seen in `a`) that,
    moved, land on the part in `b` at their own depth (within `tol`): render and
    compare with the part's own surface. (Each motion and b's camera are folded into
    one transform, and the part's depth is looked up once per point: this runs for
    every angle of refine_angle's grid, `chunk` moved points at a time, which keeps
    the arrays in cache: 2.3x faster than all at once.)"""
    w2c = b.camera.w2c
    rot = w2c[:3, :3] @ motions[:, :3, :3]                   # (M, 3, 3): moved, then seen
    shift = motions[:, :3, 3] @ w2c[:3, :3].T + w2c[:3, 3]   # (M, 3)
    h, w = b.depth.shape
    surface = b.part_surface()
    step = max(1, chunk // max(len(points), 1))
    shares = []
    for i in range(0, len(motions), step):
        uv, z = b.camera.pixels(points @ rot[i:i + step].transpose(0, 2, 1)
                                + shift[i:i + step, None])          # (m, N, .)
        u, v = np.floor(uv[..., 0]), np.floor(uv[..., 1])
        with np.errstate(invalid="ignore"):
            inside = (z > 0) & (u >= 0) & (v >= 0) & (u < w) & (v < h)
            pixel = np.where(inside, v * w + u, h * w).astype(np.intp)
        shares.append((np.abs(surface[pixel] - z) < tol).mean(1))
    return np.concatenate(shares)


def consecutive_parts(rows: list[list[Observation]], rng: np.random.Generator,
                      samples: int):
    """(a, b, points) for each camera's consecutive states a, b whose part shows in a
    (10 points or more): up to `samples` of a's part points, drawn from `rng` in order."""
    for row in rows:
        for a, b in zip(row, row[1:]):
            points = part_points(a)
            if len(points) < 10:
                continue
            yield a, b, points[rng.choice(len(points), min(samples, len(points)),
                                          replace=False)]


def refine_angle(rows: list[list[Observation]], axis: np.ndarray, origin: np.ndarray,
                 k: float, rng: np.random.Generator, px_tol: float, samples: int = 1000,
                 margin: float = 0.05) -> tuple[float, dict]:
    """Check a revolute fit's angle per unit q by render and compare: over a grid of k
    in [-2 pi, 2 pi], how well each camera's part at one state, turned by k dq about the
    fitted axis, matches its depth at the next state. Matches track small turns well
    but lose large ones of small parts (a knob turning 60 degrees between states); the
    grid's best k replaces the fitted one where it agrees `margin` better."""
    grid = np.linspace(-2 * np.pi, 2 * np.pi, 1441)
    ks = np.r_[k, grid]
    score = np.zeros(len(ks))
    for a, b, points in consecutive_parts(rows, rng, samples):
        motions = np.tile(np.eye(4), (len(ks), 1, 1))
        motions[:, :3, :3] = Rotation.from_rotvec(np.outer(ks * (b.q - a.q), axis)
                                                  ).as_matrix()
        motions[:, :3, 3] = origin - motions[:, :3, :3] @ origin
        score += agreement(a, b, points, motions, px_tol * _footprint(a.camera, points))
    best = int(np.argmax(score[1:])) + 1
    replaced = bool(score[best] > (1 + margin) * score[0])
    return (float(ks[best]) if replaced else k), {
        "angle_check": {"fitted": float(k), "fitted_score": float(score[0]),
                        "grid_best": float(ks[best]), "grid_score": float(score[best]),
                        "replaced": replaced}}


def refine_joint(rows: list[list[Observation]], axis: np.ndarray, origin: np.ndarray,
                 k: float, rng: np.random.Generator, px_tol: float, samples: int = 600,
                 ) -> tuple[np.ndarray, np.ndarray, float, dict]:
    """Refine a revolute fit (axis direction, axis point, angle per unit q) by render
    and compare: a local search (Nelder-Mead) for the joint whose motions carry each
    camera's part at one state onto its depth at the next best (:func:`agreement`).
    Matches fix the joint well enough to start from, but a knob's large turns leave
    its axis a few degrees off; its own surface then decides."""
    sets = []
    for row in rows:
        for a, b in zip(row, row[1:]):
            points = part_points(a)
            if len(points) >= 10:
                pick = rng.choice(len(points), min(samples, len(points)), replace=False)
                sets.append((a, b, points[pick], px_tol * _footprint(a.camera, points)))
    if not sets:
        return axis, origin, k, {}
    e1 = np.cross(axis, [1.0, 0, 0] if abs(axis[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    scale = float(np.median([np.linalg.norm(p - origin, axis=1).mean() for *_, p, _ in sets]))

    def joint(x):
        a = axis + x[0] * e1 + x[1] * e2
        a /= np.linalg.norm(a)
        return a, origin + scale * (x[2] * e1 + x[3] * e2), k * (1 + x[4])

    def score(x) -> float:
        a, c, kk = joint(x)
        total, motions = 0.0, {}                 # one motion per step in q
        for obs_a, obs_b, points, tol in sets:
            dq = obs_b.q - obs_a.q
            if dq not in motions:
                m = motions[dq] = np.eye(4)[None]
                m[0, :3, :3] = Rotation.from_rotvec(kk * dq * a).as_matrix()
                m[0, :3, 3] = c - m[0, :3, :3] @ c
            total += agreement(obs_a, obs_b, points, motions[dq], tol)[0]
        return total / len(sets)

    start = score(np.zeros(5))
    result = minimize(lambda x: -score(x), np.zeros(5), method="Nelder-Mead",
                      options={"initial_simplex": np.vstack([np.zeros(5), 0.05 * np.eye(5)]),
                               "xatol": 1e-4, "fatol": 1e-4, "maxfev": 400})
    if -result.fun <= start:
        return axis, origin, k, {"joint_check": {"start": start, "refined": start,
                                                 "moved": False}}
    a, c, kk = joint(result.x)
    return a, c, float(kk), {"joint_check": {"start": start, "refined": float(-result.fun),
                                             "moved": True}}


def part_cameras(obs: list[Observation], count: int = 8, fill: float = 0.6
                 ) -> list[Camera]:
    """Cameras aimed at the part seen in `obs` (its centre and extent over all views),
    close enough that it spans `fill` of the image: small parts (knobs, buttons) move
    by whole pixels there."""
    points = [part_points(o) for o in obs]
    points = np.concatenate([p for p in points if len(p)] or [np.zeros((0, 3))])
    if len(points) < 10:
        return []
    centre = np.median(points, 0)
    radius = np.percentile(np.linalg.norm(points - centre, axis=1), 95)
    cam = obs[0].camera
    fov = np.degrees(2 * np.arctan(0.5 * cam.height / cam.fy))
    distance = max(radius / np.tan(np.radians(fov) / 2) / fill, 2.5 * radius)
    # around the azimuth that looks at the part from outside (orbit_camera puts
    # azimuth a at direction (-cos a, -sin a)); the front (0) for central parts
    x, y = centre[:2]
    base = np.degrees(np.arctan2(-y, -x)) if np.hypot(x, y) > 0.05 else 0.0
    return [orbit_camera(base + a, e, distance, fov, cam.width, cam.height, centre)
            for e in (15.0, 40.0) for a in np.linspace(-45, 45, count // 2)]


AXIS_FAR = 1.0        # a rotation about an axis this far from the centre is a translation
TYPE_MARGIN = 0.05    # a revolute fit must agree this much better to be chosen


def _motion(kind: str, axis, origin, k: float, dq: float) -> np.ndarray:
    return joint_motion(kind, axis, origin, k * dq)


def _fit(kind: str, pairs: Pairs, dq: np.ndarray, tol: np.ndarray,
         rows: list[list[Observation]], zoomed: bool, rng: np.random.Generator,
         px_tol: float) -> tuple[np.ndarray, np.ndarray, float, dict]:
    """(axis, origin, range, details) of a `kind` joint fitted to the pooled pairs; a
    revolute fit's angle (and, with part-aimed views, the whole joint) is then checked
    by render and compare."""
    if kind == "prismatic":
        axis, k, _ = fit_prismatic(pairs.p, pairs.q, dq, pairs.sqrt_w)
        return axis, pairs.p.mean(0), k, {}
    axis, origin, k, _ = fit_revolute(pairs.p, pairs.q, dq, float(np.median(tol)) / 2,
                                      pairs.sqrt_w)
    # twice the match tolerance: the axis and origin it turns about are fitted too
    k, checked = refine_angle(rows, axis, origin, k, rng, 2 * px_tol)
    if zoomed:
        axis, origin, k, refined = refine_joint(rows, axis, origin, k, rng, px_tol)
        checked.update(refined)
        # coarse to fine: the angle again about the refined axis (a knob's turn that the
        # matches lost leaves the first axis a little off, which biases the first grid)
        k2, again = refine_angle(rows, axis, origin, k, rng, px_tol)
        checked["angle_recheck"] = again["angle_check"]
        if k2 != k:
            axis, origin, k, refined = refine_joint(rows, axis, origin, k2, rng, px_tol)
            checked["joint_recheck"] = refined["joint_check"]
    return axis, origin, k, checked


def _score(kind: str, axis, origin, k: float, rows: list[list[Observation]],
           rng: np.random.Generator, px_tol: float, samples: int = 600) -> float:
    """Mean render-and-compare agreement of a fitted joint over consecutive states."""
    values = []
    for a, b, points in consecutive_parts(rows, rng, samples):
        m = _motion(kind, axis, origin, k, b.q - a.q)[None]
        values.append(agreement(a, b, points, m, px_tol * _footprint(a.camera, points))[0])
    return float(np.mean(values)) if values else 0.0


def choose_type(fits: dict[str, tuple], rows, rng, px_tol: float) -> tuple[str, dict]:
    """Revolute or prismatic, from two fits to the same matches: a revolute axis far
    outside the object is a translation; otherwise the revolute fit must carry the
    part onto its next state (render and compare) clearly better than the prismatic
    one, which is the simpler motion and wins ties (a drawer fits a huge circle)."""
    axis, origin, _, _ = fits["revolute"]
    closest = origin - (origin @ axis) * axis
    far = float(np.linalg.norm(closest))
    scores = {t: _score(t, *fits[t][:3], rows, rng, px_tol) for t in fits}
    if far > AXIS_FAR:
        kind = "prismatic"
    else:
        kind = ("revolute" if scores["revolute"] > (1 + TYPE_MARGIN) * scores["prismatic"]
                else "prismatic")
    return kind, {"type_choice": {"chosen": kind, "axis_distance": far, **{
        f"{t}_agreement": v for t, v in scores.items()}}}


def estimate_joint(source: ViewSource, kind: str, cameras: list[Camera] | None = None,
                   states: int = 5, matcher: str = "flow", seed: int = 0,
                   size: int = 256, px_tol: float = 2.0,
                   zoom: bool = True, weights: str = "",
                   zoom_states: int | None = None) -> JointEstimate:
    """Fit a `kind` joint (revolute | prismatic, or auto: both, and choose with
    :func:`choose_type`) from `states` states x `cameras`, and (with `zoom`) from
    cameras aimed at the part found in the first pass, at `zoom_states` states
    (default: steps half as large, so a small knob's big turns split into steps a
    matcher follows); a revolute fit is then checked and refined by render and
    compare there (:func:`refine_angle`, :func:`refine_joint`)."""
    if kind not in ("revolute", "prismatic", "auto"):
        raise UsageError(f"joint type '{kind}': expected revolute, prismatic or auto")
    if matcher not in MATCHERS:
        raise UsageError(f"matcher '{matcher}': expected one of {', '.join(MATCHERS)}")
    rng = np.random.default_rng(seed)
    cameras = cameras or default_cameras(size)
    qs = np.linspace(0.0, 1.0, states)
    found = {"sets": [], "dq": [], "tol": [], "pairs": []}
    obs = _pairs(source, cameras, qs, matcher, rng, px_tol, found, weights)
    close = part_cameras([o for o in obs if o.q == 0.0]) if zoom else []
    if close:       # the part-aimed views also check a revolute fit's angle
        states = zoom_states or 2 * (states - 1) + 1
        obs = _pairs(source, close, np.linspace(0.0, 1.0, states), matcher, rng, px_tol,
                     found, weights)
    if not found["sets"]:
        raise EstimationError("no camera and state pair gave enough part correspondences "
                              "(is the part visible and moving?)")
    pairs = Pairs(*(np.concatenate([getattr(s, f) for s in found["sets"]])
                    for f in ("p", "q", "normal", "along")))
    dq, tol = np.concatenate(found["dq"]), np.concatenate(found["tol"])
    rows = [obs[i:i + states] for i in range(0, len(obs), states)]
    kinds = ("revolute", "prismatic") if kind == "auto" else (kind,)
    fits = {t: _fit(t, pairs, dq, tol, rows, bool(close), rng, px_tol) for t in kinds}
    chose = {}
    if kind == "auto":
        kind, chose = choose_type(fits, rows, rng, px_tol)
    axis, origin, k, checked = fits[kind]
    if k < 0:
        axis, k = -axis, -k
    # the point of the axis line closest to the object centre (the origin)
    origin = origin - (origin @ axis) * axis
    p = pairs.p
    m = _motion(kind, axis, origin, k, 1.0)
    moved = np.stack([_motion(kind, axis, origin, k, d) for d in np.unique(dq)])
    which = np.searchsorted(np.unique(dq), dq)
    res = np.einsum("nij,nj->ni", moved[which, :3, :3], p) + moved[which, :3, 3] - pairs.q
    dist = weighted_norm(pairs.sqrt_w, res)
    kept = dist < tol
    est = JointEstimate(kind, axis, origin, float(k), len(p), int(kept.sum()),
                        float(np.sqrt((dist[kept] ** 2).mean())) if kept.any() else 0.0,
                        {"pairs": found["pairs"], "matcher": matcher, "states": states,
                         "cameras": len(cameras) + len(close), **checked, **chose})
    # how far the fitted motion from q=0 to q=1 carries the matched points, in pixels
    travel = np.linalg.norm(p @ m[:3, :3].T + m[:3, 3] - p, axis=1).mean()
    est.details["motion_px"] = float(travel / (np.median(tol) / px_tol))
    return est


def default_cameras(size: int = 256, count: int = 8) -> list[Camera]:
    """Cameras around the front half of the object, at two heights."""
    azimuths = np.linspace(-60, 60, count // 2)
    return [orbit_camera(a, e, 1.6, 40.0, size, size) for e in (15.0, 40.0) for a in azimuths]
