"""One whole navigation step: inliers + body goal velocity + timestamp -> a plain record.

DESIGN.md steps 1-8 in order: goal direction into the image (1), charges and force at
p_c = p_o (2-3), v_f (4), lambda fixed or auto-tuned from N_f (6), first-order low-pass on
the feature-driven action v_f (7), blend (5), back to the body frame with the goal speed (8).
The record is what the flight loop, the simulator and the viewer consume.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from groundstation import apf
from groundstation.autotune import autotune_lambda
from groundstation.camera_model import CameraModel
from groundstation.lowpass import LowPass

# Step status, for the supervisor and the viewer.
NO_GOAL = "NO_GOAL"          # zero goal velocity: command zero
NO_FORCE = "NO_FORCE"        # |f| = 0 (no features, all neutral, all within r): v_f := v_g
FIELD = "FIELD"              # the field acts
OPPOSED = "OPPOSED"          # v_f points against v_g (cos below `opposed_cos`): the local-minimum signature (paper Sec. VI)


@dataclass(frozen=True)
class NavigatorParams:
    theta_cs_hat_rad: float = math.radians(60.0)   # paper (simulation)
    r_px: float = 50.0                             # paper
    s_px: float = 150.0                            # paper
    lam: float = 0.4                               # paper (simulation)
    filter_cutoff_hz: float = 20.0                 # paper
    autotune: bool = False
    t_min: float = 25.0                            # features (paper: 25 % of 100)
    t_max: float = 90.0                            # features (paper: 90 % of 100)
    lam_min: float = 0.3
    lam_max: float = 0.8
    opposed_cos: float = -0.8                      # ours: cos(angle(v_f, v_g)) below this is OPPOSED

    @staticmethod
    def from_config(cfg: dict) -> "NavigatorParams":
        a, t = cfg["apf"], cfg["autotune"]
        n = cfg["frontend"]["max_features"]
        return NavigatorParams(
            theta_cs_hat_rad=math.radians(a["theta_cs_hat_deg"]), r_px=a["r_px"], s_px=a["s_px"],
            lam=a["lam"], filter_cutoff_hz=a["filter_cutoff_hz"], autotune=t["enabled"],
            t_min=t["t_min_frac"] * n, t_max=t["t_max_frac"] * n, lam_min=t["lam_min"], lam_max=t["lam_max"],
            opposed_cos=a["opposed_cos"])


@dataclass(frozen=True)
class StepRecord:
    t_s: float                       # frame time [s]
    points_px: np.ndarray            # (N, 2) inliers, undistorted, {I}
    q: np.ndarray                    # (N,) charges
    center_px: np.ndarray            # (2,) p_o = p_c
    v_goal_body_mps: np.ndarray      # (2,) goal velocity from the mission, {B}
    goal_dir_img: np.ndarray         # (2,) unit goal direction v̂_g, {I} (zeros if no goal)
    force_img: np.ndarray            # (2,) f, unnormalised
    v_f_img: np.ndarray              # (2,) unit v_f from f (zeros when |f| = 0)
    v_f_filtered_img: np.ndarray     # (2,) low-passed feature action used in the blend
    lam: float                       # goal weight used this step
    v_img: np.ndarray                # (2,) blended direction, |v| <= 1
    v_cmd_body_mps: np.ndarray       # (2,) velocity command, {B}
    status: str
    times_ms: dict = field(default_factory=dict)

    @property
    def n_f(self) -> int:
        return int(len(self.points_px))


class Navigator:
    """Stateful only through the low-pass filter; `reset()` clears it (e.g. after a hold)."""

    def __init__(self, params: NavigatorParams, camera: CameraModel):
        self.params = params
        self.camera = camera
        self._filter = LowPass(params.filter_cutoff_hz)
        self._center_px = camera.principal_point_px

    @staticmethod
    def from_config(cfg: dict, camera: CameraModel) -> "Navigator":
        return Navigator(NavigatorParams.from_config(cfg), camera)

    def reset(self) -> None:
        self._filter.reset()

    def lam_for(self, n_f: int) -> float:
        p = self.params
        if p.autotune:
            return autotune_lambda(n_f, p.t_min, p.t_max, p.lam_min, p.lam_max)
        return p.lam

    def step(self, inliers_px, v_goal_body_mps, t_s: float, lam: float | None = None) -> StepRecord:
        """Steps 1-8 for one frame. `lam`: a goal weight for this step instead of the
        configured or auto-tuned one (the planner's blind crossing flies with 1: passive)."""
        t0 = time.perf_counter()
        p = self.params
        pts = np.asarray(inliers_px, np.float64).reshape(-1, 2)
        v_goal = np.asarray(v_goal_body_mps, np.float64).reshape(-1)[:2]
        goal_speed = float(np.hypot(v_goal[0], v_goal[1]))
        g_img = apf.unit(self.camera.body_to_image_dir(v_goal))
        c = self._center_px
        f, q = apf.feature_force(pts, g_img, c, p.theta_cs_hat_rad, p.r_px, p.s_px)      # steps 2-3
        v_f = apf.unit(f)                                                                 # step 4
        lam = self.lam_for(len(pts)) if lam is None else float(lam)
        if not g_img.any():
            self._filter.reset()
            zero = np.zeros(2)
            return StepRecord(t_s, pts, q, c, v_goal, g_img, f, v_f, zero, lam, zero, zero, NO_GOAL,
                              {"apf": (time.perf_counter() - t0) * 1e3})
        # Step 4 then 7: the feature action (v_f, or v_g when no force acts) is low-passed.
        v_f_action = v_f if v_f.any() else g_img
        v_f_filt = self._filter(v_f_action, t_s)
        v = apf.blend(g_img, v_f_filt, lam)
        v_cmd = self.camera.image_dir_to_body(v) * (float(np.hypot(v[0], v[1])) * goal_speed)
        if not v_f.any():
            status = NO_FORCE
        elif float(v_f @ g_img) < p.opposed_cos:
            status = OPPOSED
        else:
            status = FIELD
        return StepRecord(t_s, pts, q, c, v_goal, g_img, f, v_f, v_f_filt, lam, v, v_cmd, status,
                          {"apf": (time.perf_counter() - t0) * 1e3})
