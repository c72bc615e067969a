"""Planar visual odometry from the front end's inliers: the localization under test (issue 3).

The paper judged localization by whether ORB-SLAM kept tracking; this is our own measure that
runs everywhere. The floor is a plane at a known height below the camera and the attitude
comes from the vehicle, so each inlier's ray meets the floor at a point known relative to the
camera in a world-aligned frame. A floor point does not move, hence between frames k-1 and k

    c_k - c_{k-1} = P_{k-1,i} - P_{k,i}          for every inlier i

and the camera translation is their robust mean. A frame is *tracked* when at least
`min_inliers` inliers support it and they agree (reprojection residual under
`max_residual_px` for at least `min_agree_frac` of them, implied speed plausible). Otherwise
it is *lost*: the estimate dead-reckons from the last velocity, integrating the horizontal
acceleration implied by the vehicle's tilt (thrust tilts along a + g z) plus an accelerometer
bias drawn anew for each lost episode, so its error grows roughly with t^2 as an
inertial-only estimator's would. Re-acquired tracking continues from the drifted estimate
(frame to frame, no loop closure).

Dead reckoning integrates every attitude sample it is given between the two frames (the
vehicle's own samples, `attitudes` of `update`; the acceleration linear between samples), not
one attitude over the whole interval: after a frame gap of seconds (`max_gap_s` exceeded: the
frames are not chained) a single tilt extrapolated over the gap would fly the estimate off
(5 deg for 2 s is 0.9 m) while the vehicle, seen by its samples, levelled out and held. A
stretch longer than `max_gap_s` with no sample at all is crossed at constant velocity: there
is no attitude to integrate, and one held would be a guess.

| symbol      | here                | unit / frame                                  |
|-------------|---------------------|-----------------------------------------------|
| p_i         | `inliers_px`        | undistorted px, {I}                           |
| R_WB        | `R_world_from_body` | attitude of the body in {W}                   |
| h           | `height_m`          | camera height above the floor [m]             |
| P_i         | `floor_points`      | floor point minus camera position, {W} [m]    |
| c_k         | `position_xy_m`     | camera/body position estimate, {W} [m]        |
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from groundstation.camera_model import CameraModel

G_MPS2 = 9.81
TRACKED = "TRACKED"
LOST = "LOST"                  # too few inliers, or they disagree: dead-reckoning
UNINITIALISED = "UNINITIALISED"


@dataclass(frozen=True)
class OdometryParams:
    min_inliers: int = 15              # ours
    max_residual_px: float = 2.0       # ours: reprojection residual of an agreeing inlier
    min_agree_frac: float = 0.6        # ours: share of inliers that must agree
    max_speed_mps: float = 2.0         # ours: implied speed above this is inconsistent
    max_gap_s: float = 0.5             # ours: frames further apart are not chained
    velocity_tau_s: float = 0.1        # ours: smoothing of the tracked velocity
    lost_accel_bias_mps2: float = 0.01  # ours: std per axis of the bias while lost
    height_tau_s: float = 0.3          # ours: smoothing of the height input (a height sensor's
    #                                    frame-to-frame noise would otherwise read as scale change)
    attitude_refine_deg: float = 2.0   # ours: largest correction of the current attitude the
    #                                    image may make when the given one disagrees (0 = off)

    @staticmethod
    def from_config(cfg: dict) -> "OdometryParams":
        return OdometryParams(**cfg["odometry"])


@dataclass(frozen=True)
class OdometryResult:
    t_s: float                        # frame time [s]
    status: str                       # TRACKED | LOST | UNINITIALISED
    position_xy_m: np.ndarray         # (2,) estimate at t_s, {W}
    velocity_xy_mps: np.ndarray       # (2,) estimate at t_s, {W}
    n_inliers: int
    n_agree: int                      # inliers whose residual is under max_residual_px
    residual_px: float                # median reprojection residual (nan if not computed)
    lost_for_s: float                 # time since tracking was last held (0 while tracked)
    sigma_m: float                    # rough 1-sigma of the drift accumulated while lost

    @property
    def tracked(self) -> bool:
        return self.status == TRACKED


# ---- attitude ------------------------------------------------------------------------------
def tilt_acceleration_xy(R_world_from_body: np.ndarray) -> np.ndarray:
    """Horizontal acceleration (2,) {W} [m/s^2] a hovering quadrotor has at this attitude.

    At constant height the thrust balances gravity vertically, so a_xy = g z_b,xy / z_b,z."""
    z_b = np.asarray(R_world_from_body, np.float64)[:, 2]
    return G_MPS2 * z_b[:2] / max(z_b[2], 0.2)


# ---- geometry -------------------------------------------------------------------------------
def floor_points(points_px: np.ndarray, camera: CameraModel, R_world_from_body: np.ndarray,
                 height_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted pixels (N, 2) -> (floor points relative to the camera (N, 2) {W} [m],
    valid mask (N,)): rays that do not point down toward the floor are invalid."""
    p = np.asarray(points_px, np.float64).reshape(-1, 2)
    M = np.asarray(R_world_from_body) @ camera.body_from_pixel                         # pixel -> {W} ray
    rays_w = M[:, :2] @ p.T + M[:, 2:]                                                  # (3, N)
    down = -rays_w[2]
    valid = down > 1e-3
    scale = np.where(valid, height_m / np.where(valid, down, 1.0), 0.0)
    return (rays_w[:2] * scale).T, valid


def project_floor(rel_xy_m: np.ndarray, camera: CameraModel, R_world_from_body: np.ndarray,
                  height_m: float) -> np.ndarray:
    """Floor points relative to the camera (N, 2) {W} -> undistorted pixels (N, 2)."""
    return _project_floor(rel_xy_m, camera.R_cam_from_body @ np.asarray(R_world_from_body).T, camera.K, height_m)


def _project_floor(rel_xy_m: np.ndarray, cam_from_world: np.ndarray, K: np.ndarray, height_m: float) -> np.ndarray:
    """`project_floor` with R_cam_from_body @ R_world_from_body.T given (the odometry projects
    through one attitude up to three times a frame)."""
    rel = np.asarray(rel_xy_m, np.float64).reshape(-1, 2)
    pts = np.empty((len(rel), 3))                 # np.column_stack([rel, -h]), filled in place
    pts[:, :2] = rel
    pts[:, 2] = -height_m
    pts_cam = cam_from_world @ pts.T
    z = np.where(pts_cam[2] > 1e-6, pts_cam[2], np.nan)
    uv = K @ (pts_cam / z)
    return uv[:2].T


def _median(a: np.ndarray):
    """`np.median(a, axis=0)` of a (N, ...) array without NaNs, N >= 1: the same values (the
    middle one, or the mean of the middle two: (a + b) / 2 as np.mean takes it), by one sort,
    ~10x cheaper for the ~100 inliers of a frame."""
    s = np.sort(a, axis=0)
    m = len(s) // 2
    return s[m].copy() if len(s) % 2 else (s[m - 1] + s[m]) / 2.0


def _distance_px(a_px: np.ndarray, b_px: np.ndarray) -> np.ndarray:
    """Row-wise distance (N,) between two (N, 2) point sets."""
    d = a_px - b_px
    return np.hypot(d[:, 0], d[:, 1])


def estimate_translation(prev_px, cur_px, camera: CameraModel, R_prev: np.ndarray, R_cur: np.ndarray,
                         h_prev_m: float, h_cur_m: float, max_residual_px: float):
    """Camera translation (2,) {W} [m] from frame k-1 to k, with the agreeing mask and the
    reprojection residuals (N,) [px] of each inlier under that translation."""
    P0, ok0 = floor_points(prev_px, camera, R_prev, h_prev_m)
    cur = np.asarray(cur_px, np.float64).reshape(-1, 2)
    P1, ok1 = floor_points(cur, camera, R_cur, h_cur_m)
    ok = ok0 & ok1
    n = len(ok)
    if not ok.any():
        return np.zeros(2), np.zeros(n, bool), np.full(n, np.inf)
    d = P0 - P1                                       # c_k - c_{k-1} per inlier
    delta = _median(d[ok])
    A = camera.R_cam_from_body @ np.asarray(R_cur).T

    def residuals(delta):
        res = _distance_px(_project_floor(P0 - delta, A, camera.K, h_cur_m), cur)
        return np.where(ok & np.isfinite(res), res, np.inf)

    for _ in range(2):                                # refine on the agreeing inliers
        res, res_delta = residuals(delta), delta
        agree = res <= max_residual_px
        if not agree.any():
            break
        on = d[agree]
        delta = np.add.reduce(on, axis=0) / len(on)   # on.mean(axis=0), without its Python layers
    if delta.tobytes() != res_delta.tobytes():        # (the same delta, bit for bit: the same residuals)
        res = residuals(delta)
    return delta, res <= max_residual_px, res


def _rotvec_matrix(w) -> np.ndarray:
    """Rotation (3, 3) of the rotation vector `w` [rad] (Rodrigues)."""
    w = np.asarray(w, np.float64)
    a = float(np.linalg.norm(w))
    if a < 1e-12:
        return np.eye(3)
    k = w / a
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(a) * K + (1.0 - math.cos(a)) * (K @ K)


def estimate_translation_rotation(prev_px, cur_px, camera: CameraModel, R_prev: np.ndarray, R_cur: np.ndarray,
                                  h_prev_m: float, h_cur_m: float, max_residual_px: float,
                                  delta0=None, iterations: int = 6):
    """As `estimate_translation`, and also a small rotation `w` (3,) {W} [rad] of the current
    attitude, `R_cur' = exp([w]x) R_cur`, both fitted to the inliers by Gauss-Newton on the
    reprojection residuals (Huber-weighted at `max_residual_px`, starting at `delta0`, w = 0).

    What it is for: the attitude handed in is looked up at a stamped time; a stamp error of
    e [s] at a tilt rate omega makes it wrong by ~omega e, and with a 120 deg lens an error
    of 0.2 deg already moves the image edges by more than 2 px. Over a floor seen by a wide
    lens the inter-frame rotation is observable from the features themselves (it bends the
    flow, a translation does not), so the image corrects it. Returns (delta, agree, res, w)."""
    P0, ok0 = floor_points(prev_px, camera, R_prev, h_prev_m)
    cur = np.asarray(cur_px, np.float64).reshape(-1, 2)
    _, ok1 = floor_points(cur, camera, R_cur, h_cur_m)
    ok = ok0 & ok1
    n = len(ok)
    x = np.zeros(5)
    if delta0 is not None:
        x[:2] = delta0
    if ok.sum() < 3:
        return x[:2], np.zeros(n, bool), np.full(n, np.inf), x[2:]
    P0k, curk = P0[ok], cur[ok]

    def residual(xx):
        r = project_floor(P0k - xx[:2], camera, _rotvec_matrix(xx[2:]) @ R_cur, h_cur_m) - curk
        return np.where(np.isfinite(r), r, 1e3).ravel()

    eps = np.array([1e-6, 1e-6, 1e-7, 1e-7, 1e-7])
    for _ in range(iterations):
        r = residual(x)
        J = np.column_stack([(residual(x + e) - r) / e[i] for i, e in enumerate(np.diag(eps))])
        per_pt = np.hypot(r[0::2], r[1::2])
        wgt = np.repeat(np.minimum(1.0, max_residual_px / np.maximum(per_pt, 1e-9)), 2)   # Huber
        A = J.T @ (J * wgt[:, None])
        try:
            step = np.linalg.solve(A + 1e-9 * np.eye(5), -J.T @ (wgt * r))
        except np.linalg.LinAlgError:
            break
        x = x + step
        if np.abs(step[:2]).max() < 1e-7 and np.abs(step[2:]).max() < 1e-8:
            break
    res = np.full(n, np.inf)
    rr = residual(x)
    res[ok] = np.hypot(rr[0::2], rr[1::2])
    return x[:2], res <= max_residual_px, res, x[2:]


# ---- the estimator --------------------------------------------------------------------------
class PlanarOdometry:
    """Frame-to-frame planar odometry; `reset(position_xy_m, t_s)` sets the start.

    `update` takes one front-end result (inliers and the same features in the previous frame)
    with the attitude and height at that frame's exposure time, and optionally the vehicle's
    attitude samples since the previous frame (for dead reckoning)."""

    def __init__(self, params: OdometryParams, camera: CameraModel, seed: int = 0):
        self.params = params
        self.camera = camera
        self._rng = np.random.default_rng(seed)
        self._p = np.zeros(2)
        self._v = np.zeros(2)
        self._t: float | None = None
        self._prev_att: tuple[np.ndarray, float] | None = None
        self._bias = np.zeros(2)
        self._lost_since: float | None = None
        self._initialised = False
        self._h: float | None = None          # smoothed height [m]
        self.last: OdometryResult | None = None

    @staticmethod
    def from_config(cfg: dict, camera: CameraModel, seed: int = 0) -> "PlanarOdometry":
        return PlanarOdometry(OdometryParams.from_config(cfg), camera, seed)

    def reset(self, position_xy_m, t_s: float, velocity_xy_mps=(0.0, 0.0)) -> None:
        self._p = np.asarray(position_xy_m, np.float64).reshape(2).copy()
        self._v = np.asarray(velocity_xy_mps, np.float64).reshape(2).copy()
        self._t = float(t_s)
        self._prev_att = None
        self._lost_since = None
        self._h = None
        self._initialised = True

    def unchain(self) -> None:
        """Keep the estimate but do not chain the next frame to the last one (its attitude is
        unknown): the next frame starts a new chain, judged neither tracked nor lost."""
        self._prev_att = None

    @property
    def initialised(self) -> bool:
        return self._initialised

    def predict(self, t_s: float) -> np.ndarray:
        """Position (2,) {W} [m] extrapolated from the last frame to `t_s` on the last velocity
        (frames arrive ~150 ms after they were grabbed; the controller wants the present)."""
        if self._t is None:
            return self._p.copy()
        return self._p + self._v * max(0.0, t_s - self._t)

    def _dead_reckon(self, t_s: float, R: np.ndarray, attitudes) -> None:
        """Integrate position and velocity from the last frame to `t_s` through the tilt of
        the attitude knots: the previous frame's, each sample (t_s, R) strictly between, this
        frame's. Acceleration linear between knots; a knot interval longer than max_gap_s is
        crossed at constant velocity."""
        t0 = self._t
        knots = [(t0, self._prev_att[0] if self._prev_att is not None else R)]
        knots += [(float(t), np.asarray(Rs, np.float64)) for t, Rs in (attitudes or ()) if t0 < t < t_s]
        knots.append((t_s, R))
        p, v = self._p, self._v
        a0 = tilt_acceleration_xy(knots[0][1]) + self._bias
        for (ta, _), (tb, Rb) in zip(knots, knots[1:]):
            a1 = tilt_acceleration_xy(Rb) + self._bias
            h = tb - ta
            if h <= 0.0:
                a0 = a1
                continue
            if h > self.params.max_gap_s:
                p = p + v * h
            else:
                p = p + v * h + h * h * (2.0 * a0 + a1) / 6.0
                v = v + 0.5 * h * (a0 + a1)
            a0 = a1
        self._p, self._v = p, v

    def update(self, t_s: float, inliers_px, prev_inliers_px, R_world_from_body, height_m: float,
               attitudes=None) -> OdometryResult:
        """One frame at its exposure time `t_s` [s]; `attitudes`: the vehicle's (t_s,
        R_world_from_body) samples since the previous frame, oldest first (dead reckoning)."""
        p = self.params
        R = np.asarray(R_world_from_body, np.float64)
        cur = np.asarray(inliers_px, np.float64).reshape(-1, 2)
        prev = np.asarray(prev_inliers_px, np.float64).reshape(-1, 2)
        if not self._initialised:
            self.reset(np.zeros(2), t_s)
        dt = t_s - self._t if self._t is not None else 0.0
        if self._h is None or not math.isfinite(self._h) or dt > p.max_gap_s:
            self._h = float(height_m)
        elif dt > 0.0 and p.height_tau_s > 0:
            self._h += (1.0 - math.exp(-dt / p.height_tau_s)) * (float(height_m) - self._h)
        elif p.height_tau_s <= 0:
            self._h = float(height_m)
        height_m = self._h
        n = len(cur)
        n_agree, residual = 0, float("nan")
        tracked = False
        if (self._prev_att is not None and 0.0 < dt <= p.max_gap_s and n >= p.min_inliers
                and len(prev) == n and height_m > 0):
            R0, h0 = self._prev_att
            delta, agree, res = estimate_translation(prev, cur, self.camera, R0, R, h0, height_m,
                                                     p.max_residual_px)
            n_agree = int(agree.sum())
            finite = res[np.isfinite(res)]
            residual = float(_median(finite)) if len(finite) else float("inf")
            speed = float(np.hypot(*delta)) / dt
            tracked = (n_agree >= p.min_inliers and n_agree >= p.min_agree_frac * n
                       and speed <= p.max_speed_mps)
            if not tracked and p.attitude_refine_deg > 0:
                # the attitude (looked up at a stamped time) may be off: let the image correct it
                d2, agree2, res2, w = estimate_translation_rotation(prev, cur, self.camera, R0, R, h0, height_m,
                                                                    p.max_residual_px, delta0=delta)
                n_agree2 = int(agree2.sum())
                speed2 = float(np.hypot(*d2)) / dt
                if (math.degrees(float(np.linalg.norm(w))) <= p.attitude_refine_deg
                        and n_agree2 >= p.min_inliers and n_agree2 >= p.min_agree_frac * n
                        and speed2 <= p.max_speed_mps):
                    delta, n_agree, speed, tracked = d2, n_agree2, speed2, True
                    finite = res2[np.isfinite(res2)]
                    residual = float(_median(finite)) if len(finite) else float("inf")
        first = self._prev_att is None
        if first:                               # nothing to chain to yet: not a loss
            self._p = self._p + self._v * max(dt, 0.0)
        elif tracked:
            k = 1.0 - math.exp(-dt / p.velocity_tau_s) if p.velocity_tau_s > 0 else 1.0
            # element by element on Python floats, as numpy does it on the 2-vectors
            (px, py), (vx, vy), (dx, dy) = self._p.tolist(), self._v.tolist(), delta.tolist()
            self._p = np.array([px + dx, py + dy])
            self._v = np.array([vx + k * (dx / dt - vx), vy + k * (dy / dt - vy)])
            self._lost_since = None
        elif dt > 0.0:
            if self._lost_since is None:        # a new lost episode: a new bias
                self._lost_since = self._t
                self._bias = self._rng.normal(0.0, p.lost_accel_bias_mps2, 2)
            self._dead_reckon(t_s, R, attitudes)
        if dt >= 0.0 or first:              # (a first frame may predate the reset: latency)
            self._t = t_s
        self._prev_att = (R, float(height_m))
        lost_for = 0.0 if self._lost_since is None else t_s - self._lost_since
        sigma = 0.5 * p.lost_accel_bias_mps2 * lost_for * lost_for
        status = UNINITIALISED if first else (TRACKED if tracked else LOST)
        self.last = OdometryResult(t_s, status, self._p.copy(), self._v.copy(), n,
                                   n_agree, residual, lost_for, sigma)
        return self.last
