"""A Crazyflie-like vehicle for the simulator: body-velocity hover setpoints at a fixed height.

Shared by the batch simulator (in-process, simulated time) and the simulated Crazyflie behind
UDP (real time). Horizontal velocity tracks the commanded one as a first-order system with
acceleration and speed limits; height is held by a first-order response with a climb-rate
limit; small random accelerations stand in for air disturbances. Attitude is derived from the
horizontal acceleration the way a quadrotor gets it: thrust tilts along (a + g z).
Deterministic for a seed: the same command sequence and steps give the same trajectory.

Modes (what the firmware would be doing):
- `hover`: track the last hover setpoint (vx, vy in {B}, z, yaw rate).
- `level`: setpoint watchdog at 0.5 s: attitude level, no horizontal control, height kept.
- `off`:   motors off: falls to the floor and stays.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

G_MPS2 = 9.81


@dataclass(frozen=True)
class VehicleParams:
    tau_xy_s: float = 0.3              # ours: velocity tracking time constant
    max_accel_mps2: float = 2.5        # ours
    max_speed_mps: float = 1.0         # ours
    tau_z_s: float = 0.5               # ours: altitude hold time constant
    max_climb_mps: float = 0.6         # ours
    drag_per_s: float = 0.3            # ours: horizontal drag when not controlled (level mode)
    disturbance_mps2: float = 0.05     # ours: std of random acceleration
    disturbance_tau_s: float = 1.0     # ours: correlation time of the disturbance

    @staticmethod
    def from_dict(d: dict | None) -> "VehicleParams":
        return VehicleParams(**(d or {}))


@dataclass
class VehicleState:
    t_s: float = 0.0
    position_m: np.ndarray = field(default_factory=lambda: np.zeros(3))   # {W}
    velocity_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))  # {W}
    accel_mps2: np.ndarray = field(default_factory=lambda: np.zeros(3))    # {W}, last step
    yaw_rad: float = 0.0
    mode: str = "off"

    def copy(self) -> "VehicleState":
        return VehicleState(self.t_s, self.position_m.copy(), self.velocity_mps.copy(),
                            self.accel_mps2.copy(), self.yaw_rad, self.mode)

    @property
    def R_world_from_body(self) -> np.ndarray:
        """Attitude: yaw, then the tilt that points thrust along (a + g z)."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        R_yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        thrust = np.array([self.accel_mps2[0], self.accel_mps2[1], G_MPS2])
        z_b = thrust / np.linalg.norm(thrust)
        x_c = R_yaw[:, 0]
        y_b = np.cross(z_b, x_c)
        y_b /= np.linalg.norm(y_b)
        x_b = np.cross(y_b, z_b)
        return np.column_stack([x_b, y_b, z_b])

    @property
    def velocity_body_mps(self) -> np.ndarray:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        vx, vy = self.velocity_mps[0], self.velocity_mps[1]
        return np.array([c * vx + s * vy, -s * vx + c * vy, self.velocity_mps[2]])


class SimVehicle:
    """Integrates the vehicle; call `step(dt_s)` at a fixed small step (e.g. 5 ms)."""

    def __init__(self, params: VehicleParams | None = None, x_m: float = 0.0, y_m: float = 0.0,
                 yaw_deg: float = 0.0, z_m: float = 0.0, seed: int = 0):
        self.params = params or VehicleParams()
        self.state = VehicleState(position_m=np.array([x_m, y_m, z_m], float),
                                  yaw_rad=math.radians(yaw_deg))
        self._rng = np.random.default_rng(seed)
        self._dist = np.zeros(2)
        self._cmd_v_body = np.zeros(2)
        self._cmd_z_m = z_m
        self._cmd_yaw_rate = 0.0
        self.gust_mps = np.zeros(2)           # fault: the air's velocity {W}; it carries the vehicle while airborne

    # ---- commands ----------------------------------------------------------------------
    def command_hover(self, vx_body_mps: float, vy_body_mps: float, z_m: float,
                      yaw_rate_dps: float = 0.0) -> None:
        self._cmd_v_body = np.array([vx_body_mps, vy_body_mps], float)
        self._cmd_z_m = float(z_m)
        self._cmd_yaw_rate = math.radians(yaw_rate_dps)
        self.state.mode = "hover"

    def level_out(self) -> None:
        if self.state.mode == "hover":
            self.state.mode = "level"

    def motors_off(self) -> None:
        self.state.mode = "off"

    # ---- dynamics ----------------------------------------------------------------------
    def step(self, dt_s: float) -> VehicleState:
        p, st = self.params, self.state
        a = np.zeros(3)
        # Disturbance: first-order Gauss-Markov, same draws whatever the mode (determinism).
        k = math.exp(-dt_s / p.disturbance_tau_s)
        self._dist = k * self._dist + math.sqrt(1 - k * k) * p.disturbance_mps2 * self._rng.standard_normal(2)
        airborne = st.position_m[2] > 0.005
        if st.mode == "hover":
            c, s = math.cos(st.yaw_rad), math.sin(st.yaw_rad)
            v_cmd = np.array([c * self._cmd_v_body[0] - s * self._cmd_v_body[1],
                              s * self._cmd_v_body[0] + c * self._cmd_v_body[1]])
            speed = float(np.linalg.norm(v_cmd))
            if speed > p.max_speed_mps:
                v_cmd *= p.max_speed_mps / speed
            a_xy = (v_cmd - st.velocity_mps[:2]) / p.tau_xy_s
            n = float(np.linalg.norm(a_xy))
            if n > p.max_accel_mps2:
                a_xy *= p.max_accel_mps2 / n
            a[:2] = a_xy + (self._dist if airborne else 0.0)
            vz_cmd = np.clip((self._cmd_z_m - st.position_m[2]) / p.tau_z_s, -p.max_climb_mps, p.max_climb_mps)
            a[2] = (vz_cmd - st.velocity_mps[2]) / 0.1
            st.yaw_rad = (st.yaw_rad + self._cmd_yaw_rate * dt_s + math.pi) % (2 * math.pi) - math.pi
        elif st.mode == "level":
            a[:2] = -p.drag_per_s * st.velocity_mps[:2] + self._dist
            vz_cmd = np.clip((self._cmd_z_m - st.position_m[2]) / p.tau_z_s, -p.max_climb_mps, p.max_climb_mps)
            a[2] = (vz_cmd - st.velocity_mps[2]) / 0.1
        else:  # off: free fall, stopped by the floor
            a[:2] = -p.drag_per_s * st.velocity_mps[:2]
            a[2] = -G_MPS2 if airborne else 0.0
        st.velocity_mps = st.velocity_mps + a * dt_s
        st.position_m = st.position_m + st.velocity_mps * dt_s
        if airborne:                          # a gust carries it: the velocity loop acts relative to the air
            st.position_m[:2] += self.gust_mps * dt_s
        if st.position_m[2] <= 0.0:           # the floor
            st.position_m[2] = 0.0
            st.velocity_mps[:] = 0.0 if st.mode == "off" else np.array([0.0, 0.0, max(0.0, st.velocity_mps[2])])
        st.accel_mps2 = a if airborne else np.zeros(3)
        st.t_s += dt_s
        return st
