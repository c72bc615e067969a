"""A Crazyflie-like vehicle for the simulator: body-velocity hover setpoints at a fixed height.

Shared by the batch simulator (in-process, simulated time) and the simulated Crazyflie behind
UDP (real time). Per physics step:

1. velocity loop: the commanded horizontal velocity gives a desired acceleration
   `a_des = (v_cmd - v) / tau_xy_s` (speed and acceleration limited), in the axes of the
   controller's yaw;
2. commanded tilt: the roll and pitch that point the thrust along (a_des + g z) in those axes,
   `pitch_cmd = atan(a_fwd / g)`, `roll_cmd = atan(-a_left cos(pitch_cmd) / g)`;
3. attitude response: roll and pitch follow their commands through the second-order model
   identified for a Crazyflie 2.x (DESIGN.md "Attitude response": crazyflow 0.4.0,
   `dynamics/so_rpy/params.toml`, cf2x_L250)

       roll'' = -485.9 roll - 33.2 roll' + 448.0 roll_cmd        (pitch the same)

   i.e. omega_n = 22.0 rad/s, zeta = 0.75, DC gain 0.92, 10-90 % rise ~0.1 s, 2 % settling
   ~0.25 s, ~3 % overshoot. It is integrated exactly for a command held over the step (zero-
   order hold, the 2x2 matrix exponential), so it is stable and accurate at any step; the
   5 ms physics step resolves it (omega_n dt = 0.11);
4. horizontal acceleration from the ACTUAL tilt (thrust balancing gravity vertically):
   `a_fwd = g tan(pitch)`, `a_left = -g tan(roll) / cos(pitch)` in the true body axes, plus
   small random accelerations (air disturbances, which do not tilt the body).

So the tilt lags the command by ~0.05-0.1 s, as a real Crazyflie's does, and the attitude the
camera and the logs see is smooth, not a jump per command. Height is held by a first-order
response with a climb-rate limit; yaw follows the commanded yaw rate. Deterministic for a
seed: the same command sequence and steps give the same trajectory.

The controller's yaw (`control_yaw_rad` of `command_hover`) is the heading the firmware
BELIEVES the vehicle has (its estimator's yaw): the firmware's PID position controller
(`position_controller_pid.c`) turns body-velocity setpoints and the estimated velocity into
those axes and commands roll / pitch in them, which the real body then applies in its true
axes. With a correct estimate (the default, None) it is the true yaw; with a wrong one the
vehicle flies the command rotated by the error, as a real Crazyflie does.

Modes (what the firmware would be doing):
- `hover`: track the last hover setpoint (vx, vy in the controller's body axes, z, yaw rate).
- `level`: setpoint watchdog at 0.5 s: attitude commanded level, no horizontal control, height kept.
- `off`:   motors off: no thrust, no attitude control: falls to the floor and stays (level).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from groundstation.rotations import matrix_from_rpy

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
    # Attitude response, roll and pitch: angle'' = -k_angle angle - k_rate angle' + k_cmd cmd
    # (crazyflow 0.4.0 so_rpy cf2x_L250, DESIGN.md "Attitude response").
    att_k_angle_per_s2: float = 485.9
    att_k_rate_per_s: float = 33.2
    att_k_cmd_per_s2: float = 448.0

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
    roll_rad: float = 0.0              # z-y'-x'' Euler angles (groundstation.rotations):
    pitch_rad: float = 0.0             # positive pitch = nose down = accelerating forward
    roll_rate_rps: float = 0.0
    pitch_rate_rps: float = 0.0

    def copy(self) -> "VehicleState":
        return VehicleState(self.t_s, self.position_m.copy(), self.velocity_mps.copy(),
                            self.accel_mps2.copy(), self.yaw_rad, self.mode, self.roll_rad,
                            self.pitch_rad, self.roll_rate_rps, self.pitch_rate_rps)

    @property
    def R_world_from_body(self) -> np.ndarray:
        """Attitude: Rz(yaw) Ry(pitch) Rx(roll)."""
        return matrix_from_rpy(self.roll_rad, self.pitch_rad, self.yaw_rad)

    @property
    def velocity_body_mps(self) -> np.ndarray:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        vx, vy = self.velocity_mps[0], self.velocity_mps[1]
        return np.array([c * vx + s * vy, -s * vx + c * vy, self.velocity_mps[2]])


def _expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small matrix: scaling and squaring over a Taylor series."""
    n = max(0, int(math.ceil(math.log2(max(np.abs(M).sum(axis=1).max(), 1e-12)))) + 1)
    A = M / (2.0 ** n)
    out, term = np.eye(len(M)), np.eye(len(M))
    for k in range(1, 20):
        term = term @ A / k
        out = out + term
    for _ in range(n):
        out = out @ out
    return out


def attitude_step_matrices(params: VehicleParams, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation (Ad (2, 2), Bd (2,)) of the attitude response for
    state (angle [rad], rate [rad/s]): x' = A x + B cmd  ->  x_k+1 = Ad x_k + Bd cmd_k."""
    A = np.array([[0.0, 1.0], [-params.att_k_angle_per_s2, -params.att_k_rate_per_s]])
    B = np.array([0.0, params.att_k_cmd_per_s2])
    E = _expm(np.block([[A, B[:, None]], [np.zeros((1, 3))]]) * dt_s)    # the augmented system
    return E[:2, :2], E[:2, 2]


class SimVehicle:
    """Integrates the vehicle; call `step(dt_s)` at a fixed small step (e.g. 5 ms)."""

    def __init__(self, params: VehicleParams | None = None, x_m: float = 0.0, y_m: float = 0.0,
                 yaw_deg: float = 0.0, z_m: float = 0.0, seed: int = 0):
        self.params = params or VehicleParams()
        self.state = VehicleState(position_m=np.array([x_m, y_m, z_m], float),
                                  yaw_rad=math.radians(yaw_deg))
        self._rng = np.random.default_rng(seed)
        self._dist = (0.0, 0.0)
        self._cmd_v_body = (0.0, 0.0)
        self._cmd_z_m = z_m
        self._cmd_yaw_rate = 0.0
        self._control_yaw_error = 0.0          # controller's yaw minus the true yaw [rad]
        self._att_matrices: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self.gust_mps = np.zeros(2)           # fault: the air's velocity {W}; it carries the vehicle while airborne

    # ---- commands ----------------------------------------------------------------------
    def command_hover(self, vx_body_mps: float, vy_body_mps: float, z_m: float,
                      yaw_rate_dps: float = 0.0, control_yaw_rad: float | None = None) -> None:
        """Hover setpoint: horizontal velocity in the body axes of `control_yaw_rad` (the
        firmware's estimated yaw; None = the true yaw), height `z_m`, yaw rate."""
        self._cmd_v_body = (float(vx_body_mps), float(vy_body_mps))
        self._cmd_z_m = float(z_m)
        self._cmd_yaw_rate = math.radians(yaw_rate_dps)
        self._control_yaw_error = 0.0 if control_yaw_rad is None else _wrap(control_yaw_rad - self.state.yaw_rad)
        self.state.mode = "hover"

    def level_out(self) -> None:
        if self.state.mode == "hover":
            self.state.mode = "level"

    def motors_off(self) -> None:
        self.state.mode = "off"

    # ---- dynamics ----------------------------------------------------------------------
    def _tilt_command(self, a_xy_world: np.ndarray, yaw_rad: float) -> tuple[float, float]:
        """(roll_cmd, pitch_cmd) [rad] that point the thrust along (a + g z), in the axes of
        heading `yaw_rad`."""
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        a_fwd = c * a_xy_world[0] + s * a_xy_world[1]
        a_left = -s * a_xy_world[0] + c * a_xy_world[1]
        pitch = math.atan2(a_fwd, G_MPS2)
        roll = math.atan2(-a_left * math.cos(pitch), G_MPS2)
        return roll, pitch

    def _attitude(self, dt_s: float, roll_cmd: float, pitch_cmd: float) -> None:
        m = self._att_matrices.get(dt_s)
        if m is None:
            Ad, Bd = attitude_step_matrices(self.params, dt_s)
            m = self._att_matrices[dt_s] = (*map(float, Ad.ravel()), *map(float, Bd))
        a00, a01, a10, a11, b0, b1 = m
        st = self.state
        r, rr, q, qr = st.roll_rad, st.roll_rate_rps, st.pitch_rad, st.pitch_rate_rps
        st.roll_rad, st.roll_rate_rps = a00 * r + a01 * rr + b0 * roll_cmd, a10 * r + a11 * rr + b1 * roll_cmd
        st.pitch_rad, st.pitch_rate_rps = a00 * q + a01 * qr + b0 * pitch_cmd, a10 * q + a11 * qr + b1 * pitch_cmd

    def _tilt_acceleration_xy(self) -> tuple[float, float]:
        """Horizontal acceleration {W} [m/s^2] of the actual tilt, thrust balancing gravity."""
        st = self.state
        a_fwd = G_MPS2 * math.tan(st.pitch_rad)
        a_left = -G_MPS2 * math.tan(st.roll_rad) / math.cos(st.pitch_rad)
        c, s = math.cos(st.yaw_rad), math.sin(st.yaw_rad)
        return c * a_fwd - s * a_left, s * a_fwd + c * a_left

    def step(self, dt_s: float) -> VehicleState:
        # Scalar arithmetic on purpose: this runs ~200 times a simulated second, and numpy's
        # per-call overhead on 2- and 3-vectors cost more than the physics.
        p, st = self.params, self.state
        # Disturbance: first-order Gauss-Markov, same draws whatever the mode (determinism).
        k = math.exp(-dt_s / p.disturbance_tau_s)
        d0, d1 = self._rng.standard_normal(2).tolist()
        c_dist = math.sqrt(1 - k * k) * p.disturbance_mps2
        dist0, dist1 = k * self._dist[0] + c_dist * d0, k * self._dist[1] + c_dist * d1
        self._dist = (dist0, dist1)
        px, py, pz = st.position_m.tolist()
        vx, vy, vz = st.velocity_mps.tolist()
        airborne = pz > 0.005
        ax = ay = az = 0.0
        if st.mode in ("hover", "level"):
            if st.mode == "hover":
                yaw_c = st.yaw_rad + self._control_yaw_error       # the controller's axes
                c, s = math.cos(yaw_c), math.sin(yaw_c)
                vb0, vb1 = self._cmd_v_body
                cx, cy = c * vb0 - s * vb1, s * vb0 + c * vb1
                speed = math.sqrt(cx * cx + cy * cy)
                if speed > p.max_speed_mps:
                    f = p.max_speed_mps / speed
                    cx, cy = cx * f, cy * f
                adx, ady = (cx - vx) / p.tau_xy_s, (cy - vy) / p.tau_xy_s
                n = math.sqrt(adx * adx + ady * ady)
                if n > p.max_accel_mps2:
                    f = p.max_accel_mps2 / n
                    adx, ady = adx * f, ady * f
                roll_cmd, pitch_cmd = self._tilt_command((adx, ady), yaw_c)
                drag_x = drag_y = 0.0
            else:
                roll_cmd = pitch_cmd = 0.0
                drag_x, drag_y = -p.drag_per_s * vx, -p.drag_per_s * vy
            if airborne:
                self._attitude(dt_s, roll_cmd, pitch_cmd)
                tx, ty = self._tilt_acceleration_xy()
                ax, ay = tx + drag_x + dist0, ty + drag_y + dist1
            else:                               # on the floor: level, held by the ground
                self._level()
            vz_cmd = min(max((self._cmd_z_m - pz) / p.tau_z_s, -p.max_climb_mps), p.max_climb_mps)
            az = (vz_cmd - vz) / 0.1
            if st.mode == "hover":
                st.yaw_rad = _wrap(st.yaw_rad + self._cmd_yaw_rate * dt_s)
        else:  # off: free fall (no thrust, no attitude control), stopped by the floor
            ax, ay = -p.drag_per_s * vx, -p.drag_per_s * vy
            az = -G_MPS2 if airborne else 0.0
        vx, vy, vz = vx + ax * dt_s, vy + ay * dt_s, vz + az * dt_s
        px, py, pz = px + vx * dt_s, py + vy * dt_s, pz + vz * dt_s
        if airborne:                          # a gust carries it: the velocity loop acts relative to the air
            gx, gy = np.asarray(self.gust_mps, np.float64).tolist()
            px, py = px + gx * dt_s, py + gy * dt_s
        if pz <= 0.0:                         # the floor
            pz = 0.0
            vx = vy = 0.0
            vz = 0.0 if st.mode == "off" else max(0.0, vz)
            if st.mode == "off":
                self._level()
        st.velocity_mps = np.array([vx, vy, vz])
        st.position_m = np.array([px, py, pz])
        st.accel_mps2 = np.array([ax, ay, az]) if airborne else np.zeros(3)
        st.t_s += dt_s
        return st

    def _level(self) -> None:
        st = self.state
        st.roll_rad = st.pitch_rad = st.roll_rate_rps = st.pitch_rate_rps = 0.0


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
