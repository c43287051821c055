"""Rigid and joint fits of weighted 3D pairs: Kabsch, RANSAC around it, and the
least-squares revolute (axis, point on it, angle per unit q) and prismatic (direction,
distance per unit q) fits the joint estimate pools every pair into.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from artgen.recon.matching import weigh, weighted_norm


def kabsch(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) minimising |R p + t - q|^2; stacked pairs (..., n, 3) give stacked fits
    (..., 3, 3), (..., 3): RANSAC fits all its samples in one call."""
    cp, cq = p.mean(-2), q.mean(-2)
    u, _, vt = np.linalg.svd(np.swapaxes(p - cp[..., None, :], -1, -2) @ (q - cq[..., None, :]))
    v, ut = np.swapaxes(vt, -1, -2), np.swapaxes(u, -1, -2)
    flip = np.ones(v.shape[:-1])                        # diag(1, 1, det) against reflections
    flip[..., 2] = np.sign(np.linalg.det(v @ ut))
    r = (v * flip[..., None, :]) @ ut
    return r, cq - (r @ cp[..., None])[..., 0]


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
        res = weigh(sqrt_w, q - moved)
        step = _solve_constrained(np.einsum("nji,njk->ik", jac, jac),
                                  np.einsum("nji,nj->i", jac, res))
        e = Rotation.from_rotvec(step[:3] / scale).as_matrix()
        r, t = e @ r, e @ (t - m) + m + step[3:]
    return r, t


def ransac_rigid(p: np.ndarray, q: np.ndarray, rng: np.random.Generator,
                 threshold: float, iterations: int = 200,
                 sqrt_w: np.ndarray | None = None) -> np.ndarray:
    """Inlier mask of the best rigid motion of 3-point samples (refit on inliers); with
    `sqrt_w` residuals are measured with the pairs' weights. The samples are fitted
    in one stacked call."""
    best = np.zeros(len(p), bool)
    if len(p) < 3:
        return best
    idx = np.stack([rng.choice(len(p), 3, replace=False) for _ in range(iterations)])
    for r, t in zip(*kabsch(p[idx], q[idx])):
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


def _turn(a: np.ndarray, angle: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Each row of v (N, 3) turned by its angle (N,) about the unit axis a (Rodrigues)."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return v * c + np.cross(a, v) * s + np.outer(v @ a, a) * (1 - c)


def revolute_residual(x: np.ndarray, p, q, dq) -> np.ndarray:
    """(N, 3) residuals R(a, k dq)(p - c) + c - q of the revolute parameters x = (polar
    angles of the axis a, axis point c, angle per unit q k)."""
    return _turn(_unit(x[0], x[1]), x[5] * dq, p - x[2:5]) + x[2:5] - q


def revolute_jacobian(x: np.ndarray, p, dq) -> np.ndarray:
    """(N, 3, 6) derivatives of :func:`revolute_residual`: R v turns with the axis
    through its two polar derivatives, c enters as I - R, and k as dq a x R v."""
    theta, phi, c, k = x[0], x[1], x[2:5], x[5]
    a, v, angle = _unit(theta, phi), p - c, k * dq
    cos, sin = np.cos(angle)[:, None], np.sin(angle)[:, None]
    polar = (np.array([np.cos(theta) * np.cos(phi), np.cos(theta) * np.sin(phi),
                       -np.sin(theta)]),
             np.array([-np.sin(theta) * np.sin(phi), np.sin(theta) * np.cos(phi), 0.0]))
    jac = np.empty((len(p), 3, 6))
    for col, da in enumerate(polar):
        jac[:, :, col] = (np.cross(da, v) * sin
                          + (np.outer(v @ a, da) + np.outer(v @ da, a)) * (1 - cos))
    rot = (cos[:, :, None] * np.eye(3) + sin[:, :, None] * _cross_matrix(a)
           + (1 - cos)[:, :, None] * np.outer(a, a))
    jac[:, :, 2:5] = np.eye(3) - rot
    jac[:, :, 5] = np.cross(a, _turn(a, angle, v)) * dq[:, None]
    return jac


#: Function evaluations a revolute fit may take. A hinge converges in a few dozen; a
#: translation fitted as a rotation drifts its axis outwards for hundreds (seconds on
#: a zoomed drawer's pairs), and is told apart by `choose_type` all the same.
REVOLUTE_EVALS = 100


def fit_revolute(p, q, dq, scale: float = 0.005, sqrt_w: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """(axis, origin, angle per unit q, residuals) by robust least squares (soft L1
    beyond `scale`) on the (weighted) residuals with their analytic Jacobian,
    initialised from the rigid motion of the pairs with the largest |dq|."""
    big = np.abs(dq) == np.abs(dq).max()
    r, t = rigid_fit(p[big], q[big], None if sqrt_w is None else sqrt_w[big])
    rotvec = Rotation.from_matrix(r).as_rotvec()
    angle = np.linalg.norm(rotvec)
    axis0 = rotvec / max(angle, 1e-12)
    c0 = np.linalg.lstsq(np.eye(3) - r, t, rcond=1e-6)[0]  # the axis point nearest 0
    k0 = angle / np.abs(dq[big]).mean() * np.sign(dq[big].mean())

    def jacobian(x):                      # of the weighted residuals, (3N, 6)
        jac = revolute_jacobian(x, p, dq)
        return (jac if sqrt_w is None else sqrt_w @ jac).reshape(-1, 6)

    x = least_squares(lambda x: weigh(sqrt_w, revolute_residual(x, p, q, dq)).ravel(),
                      np.r_[_angles(axis0), c0, k0], jac=jacobian, loss="soft_l1",
                      f_scale=scale, max_nfev=REVOLUTE_EVALS).x
    return _unit(x[0], x[1]), x[2:5], x[5], revolute_residual(x, p, q, dq)


def _cross_matrix(a: np.ndarray) -> np.ndarray:
    """[a]x: the matrix of v -> a x v."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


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
