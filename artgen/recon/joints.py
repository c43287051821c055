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
reported positive with the axis signed to match. Matchers: ``flow`` (OpenCV DIS optical flow with a forward-backward check; needs
no weights), ``sift`` (OpenCV SIFT with Lowe's ratio test), ``loftr`` (kornia's LoFTR,
when a weights file is given).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares, minimize
from scipy.spatial.transform import Rotation

from artgen.assets.articulated import joint_motion
from artgen.cameras import Camera, orbit_camera
from artgen.errors import ArtgenError, DataError, UsageError
from artgen.recon.sources import Observation, ViewSource


class EstimationError(ArtgenError):
    """The view source gave too little evidence to estimate the joint."""

MATCHERS = ("flow", "sift", "loftr")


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


# -- 2D matching -----------------------------------------------------------------------
def _grey(o: Observation) -> np.ndarray:
    return cv2.cvtColor(o.rgb, cv2.COLOR_RGB2GRAY)


def match_flow(a: Observation, b: Observation, stride: int = 2, fb_tol: float = 0.5
               ) -> tuple[np.ndarray, np.ndarray]:
    """Dense DIS flow a->b and b->a; part pixels of `a` whose round trip returns within
    `fb_tol` pixels and that land on the part in `b`."""
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST + 2)
    ga, gb = _grey(a), _grey(b)
    fwd, bwd = dis.calc(ga, gb, None), dis.calc(gb, ga, None)
    v, u = np.nonzero(a.part)
    keep = (u % stride == 0) & (v % stride == 0)
    u, v = u[keep], v[keep]
    ub, vb = u + fwd[v, u, 0], v + fwd[v, u, 1]
    h, w = a.part.shape
    inside = (ub >= 0) & (vb >= 0) & (ub <= w - 1) & (vb <= h - 1)
    u, v, ub, vb = u[inside], v[inside], ub[inside], vb[inside]
    ri, ci = np.rint(vb).astype(int), np.rint(ub).astype(int)
    back = bwd[ri, ci]
    ok = (np.hypot(ub + back[:, 0] - u, vb + back[:, 1] - v) < fb_tol) & b.part[ri, ci]
    return np.stack([u[ok], v[ok]], 1).astype(float), np.stack([ub[ok], vb[ok]], 1)


def match_sift(a: Observation, b: Observation, ratio: float = 0.8
               ) -> tuple[np.ndarray, np.ndarray]:
    sift = cv2.SIFT_create()
    ka, da = sift.detectAndCompute(_grey(a), a.part.astype(np.uint8))
    kb, db = sift.detectAndCompute(_grey(b), b.part.astype(np.uint8))
    if da is None or db is None or len(kb) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    pairs = [m for m in cv2.BFMatcher().knnMatch(da, db, k=2)
             if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    return (np.array([ka[m[0].queryIdx].pt for m in pairs]).reshape(-1, 2),
            np.array([kb[m[0].trainIdx].pt for m in pairs]).reshape(-1, 2))


_LOFTR: dict = {}


def match_loftr(a: Observation, b: Observation, weights: str, min_confidence: float = 0.5
                ) -> tuple[np.ndarray, np.ndarray]:
    """kornia's LoFTR with the user's weights file (``loftr_outdoor.ckpt``-style: a
    Lightning checkpoint with ``state_dict``, or a bare state dict); matches inside
    both part masks above `min_confidence`."""
    try:
        import kornia
        import torch
    except ImportError:
        raise UsageError("matcher 'loftr' needs kornia (pip install kornia)") from None
    if not weights:
        raise UsageError("matcher 'loftr' needs a weights file (LoFTR weights cannot be "
                         "downloaded here); use matcher 'flow' without one")
    if weights not in _LOFTR:
        from artgen.larm.checkpoint import read_torch_file
        state = read_torch_file(weights, "LoFTR weights")
        model = kornia.feature.LoFTR(pretrained=None)
        try:
            model.load_state_dict(state.get("state_dict", state))
        except (AttributeError, KeyError, RuntimeError) as exc:
            raise DataError(f"{weights}: not LoFTR weights ({str(exc).splitlines()[0]})"
                            ) from None
        _LOFTR[weights] = model.eval()
    with torch.no_grad():
        out = _LOFTR[weights]({"image0": torch.from_numpy(_grey(a))[None, None].float() / 255,
                               "image1": torch.from_numpy(_grey(b))[None, None].float() / 255})
    ua, ub = out["keypoints0"].numpy(), out["keypoints1"].numpy()
    ok = out["confidence"].numpy() >= min_confidence
    for o, uv in ((a, ua), (b, ub)):
        ui, vi = _pixels(o, uv)
        ok &= o.part[vi, ui]
    return ua[ok].astype(float), ub[ok].astype(float)


def texture(o: Observation, window: int = 7) -> np.ndarray:
    """Smaller eigenvalue of the grey image's structure tensor over `window` pixels, in
    (grey levels per pixel)^2, inside the part and 0 within `window` pixels of its
    outline. Where it is small (flat colour, a straight edge) the image does not fix
    where on the surface a match lies (the aperture problem); the outline is left out
    because an occluder may draw it (a button's rim stays put while the button moves)."""
    g = _grey(o).astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8
    xx, yy, xy = (cv2.blur(t, (window, window)) for t in (gx * gx, gy * gy, gx * gy))
    inside = cv2.erode(o.part.astype(np.uint8), np.ones((window, window), np.uint8)) > 0
    return (0.5 * (xx + yy) - np.sqrt(0.25 * (xx - yy) ** 2 + xy ** 2)) * inside


def normals(o: Observation, max_jump: float = 0.05) -> np.ndarray:
    """(H, W, 3) unit surface normals of the part from its depth map, facing the camera;
    zero where a neighbour is off the part or across a depth step (relative > max_jump)."""
    h, w = o.depth.shape
    v, u = np.mgrid[:h, :w]
    x = o.camera.unproject_pixels(u.ravel(), v.ravel(), o.depth.ravel()).reshape(h, w, 3)
    z = np.where(o.part, o.depth, 0.0)
    n = np.zeros((h, w, 3))
    du, dv = x[1:-1, 2:] - x[1:-1, :-2], x[2:] - x[:-2]
    n[1:-1, 1:-1] = np.cross(du, dv[:, 1:-1])
    c = z[1:-1, 1:-1]
    ok = c > 0
    for nb in (z[1:-1, 2:], z[1:-1, :-2], z[2:, 1:-1], z[:-2, 1:-1]):
        ok &= (nb > 0) & (np.abs(nb - c) < max_jump * c)
    n[1:-1, 1:-1][~ok] = 0
    length = np.linalg.norm(n, axis=2, keepdims=True)
    n = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    towards = o.camera.c2w[:3, 3] - x
    return n * np.where((n * towards).sum(2, keepdims=True) < 0, -1.0, 1.0)


def _pixels(o: Observation, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Integer pixel indices of positions (matchers put pixel centres at integers, as
    our pixel indices do)."""
    return (np.clip(np.rint(uv[:, 0]).astype(int), 0, o.depth.shape[1] - 1),
            np.clip(np.rint(uv[:, 1]).astype(int), 0, o.depth.shape[0] - 1))


def _lift(o: Observation, ui: np.ndarray, vi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points of pixels and which of them have depth on the part."""
    z = o.depth[vi, ui]
    return o.camera.unproject_pixels(ui, vi, z), (z > 0) & o.part[vi, ui]


def _part_points(o: Observation) -> np.ndarray:
    """World points of the part pixels with depth."""
    return o.camera.unproject(np.where(o.part, o.depth, 0))


@dataclass
class Pairs:
    """3D correspondences P (state a) -> Q (state b) with a weight for each residual
    Q - motion(P): full along the surface normal at Q, which depth alone determines,
    and `along` (0..1, from the image texture at P's pixel) across it, which only the
    2D match determines. ``sqrt_w`` is the (N, 3, 3) square root of those weights."""
    p: np.ndarray
    q: np.ndarray
    normal: np.ndarray
    along: np.ndarray

    @property
    def sqrt_w(self) -> np.ndarray:
        nn = self.normal[:, :, None] * self.normal[:, None, :]
        return nn + np.sqrt(self.along)[:, None, None] * (np.eye(3) - nn)

    def __len__(self) -> int:
        return len(self.p)

    def __getitem__(self, keep) -> "Pairs":
        return Pairs(self.p[keep], self.q[keep], self.normal[keep], self.along[keep])


def _weigh(sqrt_w: np.ndarray | None, r: np.ndarray) -> np.ndarray:
    """W^1/2 r per row (r itself without weights)."""
    return r if sqrt_w is None else np.einsum("nij,nj->ni", sqrt_w, r)


def weighted_norm(sqrt_w: np.ndarray | None, r: np.ndarray) -> np.ndarray:
    """|W^1/2 r| per row (plain |r| without weights)."""
    return np.linalg.norm(_weigh(sqrt_w, r), axis=1)


def correspondences(a: Observation, b: Observation, matcher: str = "flow",
                    min_motion_px: float = 1.0, weights: str = "", texture_scale: float = 2.0
                    ) -> Pairs:
    """3D pairs from 2D matches inside the part masks. A match is kept when it moves at
    least `min_motion_px` in the image or along the surface normal (a push toward the
    camera barely moves in the image but changes depth). The weight across the normal
    grows from 0 at texture `texture_scale` to 1 at twice that."""
    if matcher == "flow":
        ua, ub = match_flow(a, b)
    elif matcher == "sift":
        ua, ub = match_sift(a, b)
    elif matcher == "loftr":
        ua, ub = match_loftr(a, b, weights)
    else:
        raise UsageError(f"matcher '{matcher}': expected one of {', '.join(MATCHERS)}")
    ua_i, va_i = _pixels(a, ua)
    ub_i, vb_i = _pixels(b, ub)
    p, ok_a = _lift(a, ua_i, va_i)
    q, ok_b = _lift(b, ub_i, vb_i)
    normal = normals(b)[vb_i, ub_i]
    lam = texture(a)[va_i, ua_i]
    footprint = a.depth[va_i, ua_i] / a.camera.fx
    moved = ((np.linalg.norm(ub - ua, axis=1) >= min_motion_px)
             | (np.abs(((q - p) * normal).sum(1)) >= min_motion_px * footprint))
    keep = ok_a & ok_b & moved
    return Pairs(p, q, normal, np.clip(lam / texture_scale - 1, 0, 1))[keep]


# -- 3D fitting ------------------------------------------------------------------------
def kabsch(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) minimising |R p + t - q|^2."""
    cp, cq = p.mean(0), q.mean(0)
    u, _, vt = np.linalg.svd((p - cp).T @ (q - cq))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1, 1, d]) @ u.T
    return r, cq - r @ cp


def _solve_constrained(a: np.ndarray, b: np.ndarray, rcond: float = 1e-2) -> np.ndarray:
    """x with a x = b in the directions a constrains at least `rcond` as strongly as
    its best one, and 0 in the others (a pseudo-inverse): the weights leave motion
    across an untextured surface free, and free directions get no motion."""
    return np.linalg.lstsq(a, b, rcond=rcond)[0]


def rigid_fit(p: np.ndarray, q: np.ndarray, sqrt_w: np.ndarray | None = None,
              iterations: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) minimising sum |W^1/2 (R p + t - q)|^2: Kabsch, then Gauss-Newton steps on
    the weighted residuals (directions the weights leave free stay put)."""
    r, t = kabsch(p, q)
    if sqrt_w is None:
        return r, t
    for _ in range(iterations):
        moved = p @ r.T + t
        m = moved.mean(0)
        scale = np.sqrt(((moved - m) ** 2).sum(1).mean()) + 1e-12
        x = (moved - m) / scale             # rotation columns in translation units
        skew = np.zeros((len(p), 3, 3))     # d(w x x)/dw = -[x]_x
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = x[:, 2], -x[:, 1], x[:, 0]
        skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = -x[:, 2], x[:, 1], -x[:, 0]
        jac = np.einsum("nij,njk->nik", sqrt_w, np.concatenate(
            [skew, np.broadcast_to(np.eye(3), skew.shape)], 2))
        res = _weigh(sqrt_w, q - moved)
        step = _solve_constrained(np.einsum("nji,njk->ik", jac, jac),
                                  np.einsum("nji,nj->i", jac, res))
        e = Rotation.from_rotvec(step[:3] / scale).as_matrix()
        r, t = e @ r, e @ (t - m) + m + step[3:]
    return r, t


def ransac_rigid(p: np.ndarray, q: np.ndarray, rng: np.random.Generator,
                 threshold: float, iterations: int = 200,
                 sqrt_w: np.ndarray | None = None) -> np.ndarray:
    """Inlier mask of the best rigid motion of 3-point samples (refit on inliers); with
    `sqrt_w` residuals are measured with the pairs' weights."""
    best = np.zeros(len(p), bool)
    if len(p) < 3:
        return best
    for _ in range(iterations):
        idx = rng.choice(len(p), 3, replace=False)
        r, t = kabsch(p[idx], q[idx])
        inl = weighted_norm(sqrt_w, p @ r.T + t - q) < threshold
        if inl.sum() > best.sum():
            best = inl
    if best.sum() >= 3:
        r, t = rigid_fit(p[best], q[best], None if sqrt_w is None else sqrt_w[best])
        best = weighted_norm(sqrt_w, p @ r.T + t - q) < threshold
    return best


def _unit(theta: float, phi: float) -> np.ndarray:
    return np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])


def _angles(a: np.ndarray) -> tuple[float, float]:
    a = a / np.linalg.norm(a)
    return float(np.arccos(np.clip(a[2], -1, 1))), float(np.arctan2(a[1], a[0]))


#: Function evaluations a revolute fit may take. A hinge converges in a few dozen; a
#: translation fitted as a rotation drifts its axis outwards for hundreds (a minute on
#: a zoomed drawer's pairs), and is told apart by `choose_type` all the same.
REVOLUTE_EVALS = 100


def fit_revolute(p, q, dq, scale: float = 0.005, sqrt_w: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """(axis, origin, angle per unit q, residuals) by robust least squares (soft L1
    beyond `scale`) on the (weighted) residuals, initialised from the rigid motion of
    the pairs with the largest |dq|."""
    big = np.abs(dq) == np.abs(dq).max()
    r, t = rigid_fit(p[big], q[big], None if sqrt_w is None else sqrt_w[big])
    rotvec = Rotation.from_matrix(r).as_rotvec()
    angle = np.linalg.norm(rotvec)
    axis0 = rotvec / max(angle, 1e-12)
    c0 = np.linalg.lstsq(np.eye(3) - r, t, rcond=1e-6)[0]  # the axis point nearest 0
    k0 = angle / np.abs(dq[big]).mean() * np.sign(dq[big].mean())

    def residual(x):
        a = _unit(x[0], x[1])
        c = x[2:5]
        rot = Rotation.from_rotvec((x[5] * dq)[:, None] * a).as_matrix()
        return np.einsum("nij,nj->ni", rot, p - c) + c - q

    x = least_squares(lambda x: _weigh(sqrt_w, residual(x)).ravel(),
                      np.r_[_angles(axis0), c0, k0], loss="soft_l1", f_scale=scale,
                      max_nfev=REVOLUTE_EVALS).x
    return _unit(x[0], x[1]), x[2:5], x[5], residual(x)


def fit_prismatic(p, q, dq, sqrt_w: np.ndarray | None = None
                  ) -> tuple[np.ndarray, float, np.ndarray]:
    """(axis, distance per unit q, residuals): least squares of W^1/2 (Q - P - dq v) with
    v = k a; directions the weights barely constrain get no motion."""
    if sqrt_w is None:
        v = (dq[:, None] * (q - p)).sum(0) / (dq ** 2).sum()
    else:
        w = np.einsum("nji,njk->nik", sqrt_w, sqrt_w)
        v = _solve_constrained(np.einsum("n,nij->ij", dq ** 2, w),
                               np.einsum("n,nij,nj->i", dq, w, q - p))
    k = np.linalg.norm(v)
    return v / max(k, 1e-12), k, q - p - dq[:, None] * v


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
              tol: float) -> np.ndarray:
    """For each 4x4 motion (M, 4, 4): the share of `points` (the part seen in `a`) that,
    moved, land on the part in `b` at their own depth (within `tol`): render and
    compare with the part's own surface. (Each motion and b's camera are folded into
    one transform, and the part's depth is looked up once per point: this runs for
    every angle of refine_angle's grid.)"""
    w2c = b.camera.w2c
    rot = w2c[:3, :3] @ motions[:, :3, :3]                   # (M, 3, 3): moved, then seen
    shift = motions[:, :3, 3] @ w2c[:3, :3].T + w2c[:3, 3]   # (M, 3)
    uv, z = b.camera.pixels(points @ rot.transpose(0, 2, 1) + shift[:, None])  # (M, N, .)
    u, v = np.floor(uv[..., 0]), np.floor(uv[..., 1])
    h, w = b.depth.shape
    with np.errstate(invalid="ignore"):
        inside = (z > 0) & (u >= 0) & (v >= 0) & (u < w) & (v < h)
        pixel = np.where(inside, v * w + u, h * w).astype(np.intp)
    surface = np.append(np.where(b.part, b.depth, np.nan).ravel(), np.nan)  # NaN: no part
    return (np.abs(surface[pixel] - z) < tol).mean(1)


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
    for row in rows:
        for a, b in zip(row, row[1:]):
            points = _part_points(a)
            if len(points) < 10:
                continue
            points = points[rng.choice(len(points), min(samples, len(points)), replace=False)]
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
            points = _part_points(a)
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
        total = 0.0
        for obs_a, obs_b, points, tol in sets:
            m = np.eye(4)
            m[:3, :3] = Rotation.from_rotvec(kk * (obs_b.q - obs_a.q) * a).as_matrix()
            m[:3, 3] = c - m[:3, :3] @ c
            total += agreement(obs_a, obs_b, points, m[None], tol)[0]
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
    points = [_part_points(o) for o in obs]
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
    for row in rows:
        for a, b in zip(row, row[1:]):
            points = _part_points(a)
            if len(points) < 10:
                continue
            points = points[rng.choice(len(points), min(samples, len(points)), replace=False)]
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
