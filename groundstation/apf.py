"""The artificial potential field over image features (seed paper, Sec. III-IV; DESIGN.md 2-5, 9).

| paper        | here            | unit / frame                           |
|--------------|-----------------|----------------------------------------|
| p_i          | `points_px`     | inlier positions, undistorted, {I} px  |
| p_o          | `center_px`     | charge centre (principal point) px     |
| p_c          | `p_c_px`        | force evaluation point px              |
| v_g          | `goal_dir_img`  | goal direction in {I} (any length)     |
| theta_hat_cs | `theta_cs_hat`  | neutral circular segment width [rad]   |
| theta_cs     | `theta_cs`      | = pi - theta_hat_cs / 2 [rad]          |
| q_i          | `q`             | charge in [0, 1]                       |
| r, s         | `r_px`, `s_px`  | dead radius, ramp length px            |
| f, v_f       | `f`, `v_f`      | force (px units), its unit vector      |
| lambda       | `lam`           | goal weight in [0, 1]                  |

All functions are pure and vectorised; empty inputs and degenerate geometry give zeros, never NaN.
"""
from __future__ import annotations

import math

import numpy as np

_EPS = 1e-12


def _as_points(points_px) -> np.ndarray:
    return np.asarray(points_px, np.float64).reshape(-1, 2)


def unit(v) -> np.ndarray:
    """v / |v|, or zeros for a zero (or non-finite) vector."""
    return np.array(_unit_xy(v))


def _unit_xy(v) -> tuple[float, float]:
    """`unit(v)` as two Python floats (the same divisions, without numpy's per-call cost)."""
    x, y = np.asarray(v, np.float64).reshape(2).tolist()
    n = float(np.hypot(x, y))
    return (x / n, y / n) if n > _EPS and math.isfinite(n) else (0.0, 0.0)


def _q_from_cos_(cos_theta: np.ndarray, theta_cs_hat: float) -> np.ndarray:
    """q = 1 - theta / theta_cs for theta <= theta_cs else 0, with theta = arccos(cos_theta).
    Works in place on `cos_theta` (a temporary): the field map calls it on 120 000 values."""
    theta_cs = np.pi - theta_cs_hat / 2.0
    if theta_cs <= 0.0:
        cos_theta[...] = 0.0
        return cos_theta
    q = np.arccos(np.clip(cos_theta, -1.0, 1.0, out=cos_theta), out=cos_theta)
    q *= -1.0 / theta_cs
    q += 1.0
    return np.maximum(q, 0.0, out=q)


def _gain_(d_minus_r: np.ndarray, s_px: float) -> np.ndarray:
    """From d - r: 0 if d < r; (d - r) / s if r <= d <= s + r; 1 beyond (one clip, in place)."""
    d_minus_r *= 1.0 / s_px
    return np.clip(d_minus_r, 0.0, 1.0, out=d_minus_r)


def charges(points_px, goal_dir_img, center_px, theta_cs_hat: float) -> np.ndarray:
    """Charges q_i (N,) of DESIGN.md step 2.

    p̂_i = p_i - p_o;  theta_i = arccos(<p̂_i, v_g> / (|p̂_i| |v_g|));  theta_cs = pi - thetâ_cs / 2;
    q_i = 1 - theta_i / theta_cs if theta_i <= theta_cs else 0 (neutral).
    A feature exactly at p_o, or a zero goal direction, gives q_i = 0.
    """
    p = _as_points(points_px)
    off = p - np.asarray(center_px, np.float64).reshape(2)
    return _charges(off, np.hypot(off[:, 0], off[:, 1]), unit(goal_dir_img), theta_cs_hat)


def _charges(off: np.ndarray, n: np.ndarray, g: np.ndarray, theta_cs_hat: float) -> np.ndarray:
    """`charges` from the offsets p_i - p_o (N, 2), their lengths (N,) and the unit v_g."""
    if not g.any() or len(off) == 0:
        return np.zeros(len(off))
    q = _q_from_cos_((off @ g) / np.maximum(n, _EPS), theta_cs_hat)
    return np.where(n > _EPS, q, 0.0)                # a feature exactly at the centre: q = 0


def force(points_px, q, p_c_px, r_px: float, s_px: float) -> np.ndarray:
    """Total force f (2,) at p_c, DESIGN.md step 3.

    d_i = |p_i - p_c|, u_i = (p_i - p_c) / d_i;  f_i = 0 if d_i < r;
    ((d_i - r) / s) q_i u_i if r <= d_i <= s + r;  q_i u_i if d_i > s + r;  f = sum f_i.
    """
    p = _as_points(points_px)
    if len(p) == 0:
        return np.zeros(2)
    off = p - np.asarray(p_c_px, np.float64).reshape(2)
    return _force(off, np.hypot(off[:, 0], off[:, 1]), np.asarray(q, np.float64).reshape(-1), r_px, s_px)


def _force(off: np.ndarray, n: np.ndarray, q: np.ndarray, r_px: float, s_px: float) -> np.ndarray:
    """`force` from the offsets p_i - p_c (N, 2), their lengths (N,) and the charges (N,)."""
    d = np.maximum(n, _EPS)
    w = _gain_(d - r_px, s_px) * q / d                 # |f_i| / d_i, so w_i * off_i = f_i
    return w @ off


def feature_force(points_px, goal_dir_img, center_px, theta_cs_hat: float, r_px: float,
                  s_px: float) -> tuple[np.ndarray, np.ndarray]:
    """(f (2,), q (N,)): the charges with centre p_o and the force at p_c = p_o (DESIGN.md
    steps 2-3), f unnormalised."""
    p = _as_points(points_px)                      # p_c = p_o: one offset and length for both
    off = p - np.asarray(center_px, np.float64).reshape(2)
    n = np.hypot(off[:, 0], off[:, 1])
    q = _charges(off, n, unit(goal_dir_img), theta_cs_hat)
    return (_force(off, n, q, r_px, s_px) if len(p) else np.zeros(2)), q


def feature_velocity(points_px, goal_dir_img, center_px, theta_cs_hat: float, r_px: float,
                     s_px: float) -> tuple[np.ndarray, np.ndarray]:
    """(v_f (2,), q (N,)): `feature_force`, then v_f = f / |f| (DESIGN.md steps 2-4).

    v_f is a unit vector, or zeros when no force acts (no features, all neutral, all within r);
    `blend` then substitutes the goal direction (step 4).
    """
    f, q = feature_force(points_px, goal_dir_img, center_px, theta_cs_hat, r_px, s_px)
    return unit(f), q


def blend(goal_dir_img, v_f, lam: float) -> np.ndarray:
    """v = lam * v̂_g + (1 - lam) * v̂_f (DESIGN.md steps 4-5).

    v̂_f := v̂_g when v_f is zero; v = 0 when the goal direction is zero. |v| <= 1.
    """
    gx, gy = _unit_xy(goal_dir_img)                # element by element on Python floats
    if not (gx or gy):
        return np.zeros(2)
    fx, fy = _unit_xy(v_f)
    if not (fx or fy):
        fx, fy = gx, gy
    k = 1.0 - lam
    return np.array([lam * gx + k * fx, lam * gy + k * fy])


def field_map(points_px, goal_dir_img, grid_px, theta_cs_hat: float, r_px: float, s_px: float) -> np.ndarray:
    """Unnormalised force (M, 2) at each grid point with the charge centre moved there (step 9).

    For grid point g_j: q_ij = charges(p, v_g, g_j), F_j = force(p, q_.j, g_j). An acute angle
    between F_j and v_g marks a goal-friendly cell, an obtuse one a feature-friendly cell.
    """
    p = np.asarray(points_px, np.float32).reshape(-1, 2)     # float32: 3x faster, ~1e-6 relative
    grid = np.asarray(grid_px, np.float32).reshape(-1, 2)
    g = unit(goal_dir_img).astype(np.float32)
    if len(p) == 0 or len(grid) == 0 or not g.any():
        return np.zeros((len(grid), 2))
    dx = p[None, :, 0] - grid[:, 0, None]                     # (M, N): p_i - g_j
    dy = p[None, :, 1] - grid[:, 1, None]
    d = np.sqrt(dx * dx + dy * dy)                            # not np.hypot: 7x slower in float32
    np.maximum(d, np.float32(1e-6), out=d)
    c = dx * g[0]
    c += dy * g[1]
    c /= d
    w = _q_from_cos_(c, theta_cs_hat)                         # charges with the centre at g_j
    w *= _gain_(d - np.float32(r_px), s_px)                   # force at p_c = g_j ...
    w /= d                                                    # ... as w_ij * (p_i - g_j)
    return np.column_stack([(w * dx).sum(axis=1), (w * dy).sum(axis=1)]).astype(np.float64)


def image_grid(width_px: int, height_px: int, cols: int = 40, rows: int = 30) -> np.ndarray:
    """Cell centres (rows*cols, 2) of a cols x rows grid over the image, row-major."""
    u = (np.arange(cols) + 0.5) * width_px / cols
    v = (np.arange(rows) + 0.5) * height_px / rows
    uu, vv = np.meshgrid(u, v)
    return np.column_stack([uu.ravel(), vv.ravel()])
