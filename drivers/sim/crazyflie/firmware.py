"""The simulated Crazyflie's flight firmware below the commanders: estimator, controller, battery.

- `Estimator`: the state estimate is the true state shifted onto the estimator's frame: a
  position offset and a yaw error (CRTP.md "Estimator yaw and hover setpoints"). A reset
  (`kalman.resetEstimation`, and the boot) starts it at `kalman.initialX/Y/Z` and
  `kalman.initialYaw`, wherever the vehicle really is and whichever way it faces, and sets the
  Kalman position variances back to 1. External positions (localization port 6) pull the
  position onto their frame (first order, ~50 ms at 100 Hz); the variances converge fast with
  fresh external positions and slowly without. The yaw: `extpose` (position + quaternion)
  pulls the estimated yaw toward the quaternion's, first order with a time constant of
  EXTPOSE_YAW_TAU_S at the firmware's default `locSrv.extQuatStdDev` (4.5e-3 rad), longer in
  proportion to a larger std dev (a less trusted quaternion); `extpos` (position only) leaves
  the yaw as it is: the real filter observes it only through accelerations, which a hover at
  0.4 m/s barely excites, so holding it is the honest simplification. The gyro keeps the yaw
  error constant while the vehicle turns (the estimate turns with it). Roll, pitch and the
  velocities of the estimate are the true ones.
- `Controller`: turns the active setpoint into a command of the shared vehicle model
  (drivers/sim/vehicle.py), as the firmware's controllers would: motors off unless the
  supervisor allows them and the battery has charge; level out in WarningLevelOut; hover and
  height holds directly; world velocity and position / trajectory setpoints through a P
  position controller with velocity feed-forward in the estimate's frame. Every horizontal
  command is in the axes of the ESTIMATED yaw, as the PID position controller
  (`position_controller_pid.c`) rotates setpoints and state with `state->attitude.yaw`: the
  vehicle model flies them in its true axes, so a wrong estimated yaw rotates every command
  (a body-velocity hover setpoint lands rotated by the error in the world). Simplifications:
  no tumbling or crash detection; RPYT, manual and z-distance setpoints hold the height.
- `Battery`: a 1S LiPo drained over `battery_flight_time_s` of motor time (slower at rest),
  its voltage from a typical open-circuit curve, sagging under load; `pm.state` from the
  firmware's low and critical voltages.

The gains and curve below are our model (`ours`), like the vehicle's in drivers/sim/vehicle.py;
the battery's flight time, load sag and rest drain are `link.sim.battery_*` in the configuration.
Which setpoint is active is commander.py's business, the supervisor state supervisor.py's.
"""
from __future__ import annotations

import math
import struct
from typing import Callable

import numpy as np

from drivers.sim.crazyflie.supervisor import MOTORS_ALLOWED, WARN_LEVEL_OUT
from groundstation.rotations import rot_z, yaw_of_quat

# estimator model (ours)
EXTPOS_GAIN = 0.2               # the estimate moves onto the external frame: first order, ~50 ms at 100 Hz
EXTPOS_FRESH_S = 0.2            # an external position younger than this counts as fresh
KALMAN_VAR_FRESH = (1e-4, 0.1)  # (floor [m^2], time constant [s]) with fresh external positions
KALMAN_VAR_STALE = (1e-3, 0.2)  # ... and without
EXTPOSE_YAW_TAU_S = 0.1         # yaw pulled onto the extpose quaternion's, at extQuatStdDev 4.5e-3 rad
EXTQUAT_STD_DEFAULT = 4.5e-3    # firmware default of locSrv.extQuatStdDev [rad]
EXTPOSE_DT_MAX_S = 0.1          # a quaternion after a longer pause corrects no more than one this old
EXTPOSE_DT_FIRST_S = 0.01       # the first quaternion counts as one mocap period (100 Hz)

# position controller (ours)
POSITION_GAIN_PER_S = 2.0       # horizontal velocity per metre of position error
YAW_GAIN_PER_S = 3.0            # yaw rate per radian of yaw error
YAW_RATE_MAX_DPS = 200.0
THRUST_Z_M = 0.02               # above this height (or commanded height) a running motor is thrust

# open-circuit voltage of a 1S LiPo against state of charge (ours, typical curve)
_OCV = [(0.0, 3.0), (0.05, 3.45), (0.1, 3.6), (0.3, 3.72), (0.6, 3.85), (0.9, 4.05), (1.0, 4.2)]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Estimator:
    """The onboard state estimate and the localization port of one boot."""

    def __init__(self, wire, sim_time: Callable[[], float], vehicle, supervisor, param: Callable[[str], float]):
        self._wire, self._now, self._vehicle, self._supervisor = wire, sim_time, vehicle, supervisor
        self._param = param
        self.offset = np.zeros(3)              # estimated minus true position [m]
        self.yaw_error_rad = 0.0               # estimated minus true yaw [rad]
        self.kalman_var = np.array([1.0, 1.0, 1.0])
        self.extpos_t_s = -1e9
        self._extquat_t_s: float | None = None
        self.extpos = np.zeros(3)
        self.extquat = np.array([0.0, 0.0, 0.0, 1.0])
        self.reset()

    def position(self) -> np.ndarray:
        return self._vehicle.state.position_m + self.offset

    def yaw_rad(self) -> float:
        """The estimated yaw [rad] (what the controller and the log use)."""
        return _wrap(self._vehicle.state.yaw_rad + self.yaw_error_rad)

    def attitude(self) -> np.ndarray:
        """The estimated attitude R_world_from_body: the true roll and pitch, the estimated yaw."""
        return rot_z(self.yaw_error_rad) @ self._vehicle.state.R_world_from_body

    def reset(self) -> None:
        """kalman.resetEstimation (and the boot): start at kalman.initialX/Y/Z/Yaw."""
        st = self._vehicle.state
        initial = np.array([self._param("kalman.initialX"), self._param("kalman.initialY"),
                            self._param("kalman.initialZ")], float)
        self.offset = initial - st.position_m
        self.yaw_error_rad = _wrap(self._param("kalman.initialYaw") - st.yaw_rad)
        self.kalman_var[:] = 1.0
        self._extquat_t_s = None

    def step(self, dt_s: float) -> None:
        fresh = self._now() - self.extpos_t_s < EXTPOS_FRESH_S
        floor, tau = KALMAN_VAR_FRESH if fresh else KALMAN_VAR_STALE
        self.kalman_var += (floor - self.kalman_var) * (dt_s / tau)

    def handle_loc(self, chan: int, p: bytes) -> None:
        """Localization port (6): extpos on channel 0; extpose and the legacy e-stops on 1."""
        if chan == 0:
            self._external(np.array(struct.unpack("<fff", p[:12])), None)
        elif chan == 1 and p:
            if p[0] == 8:
                v = struct.unpack("<fffffff", p[1:29])
                self._external(np.array(v[:3]), np.array(v[3:]))
            elif p[0] == 3:
                self._supervisor.emergency_stop("legacy e-stop")
            elif p[0] == 4:
                self._supervisor.feed_estop_watchdog()

    def _external(self, pos: np.ndarray, quat: np.ndarray | None) -> None:
        self._wire.count("extpose" if quat is not None else "extpos")
        if not np.all(np.isfinite(pos)):
            return
        self.extpos = pos
        now = self._now()
        self.extpos_t_s = now
        self.offset += EXTPOS_GAIN * ((pos - self._vehicle.state.position_m) - self.offset)
        if quat is None or not np.all(np.isfinite(quat)) or np.linalg.norm(quat) < 0.5:
            return
        self.extquat = quat
        dt = EXTPOSE_DT_FIRST_S if self._extquat_t_s is None else min(max(now - self._extquat_t_s, 0.0),
                                                                       EXTPOSE_DT_MAX_S)
        self._extquat_t_s = now
        std = max(self._param("locSrv.extQuatStdDev"), 1e-6)
        tau = EXTPOSE_YAW_TAU_S * std / EXTQUAT_STD_DEFAULT
        innovation = _wrap(yaw_of_quat(quat) - self.yaw_rad())
        self.yaw_error_rad = _wrap(self.yaw_error_rad + (1.0 - math.exp(-dt / tau)) * innovation)


class Controller:
    """From the active setpoint to a vehicle command (module docstring)."""

    def __init__(self, vehicle, estimator: Estimator):
        self._vehicle, self._estimator = vehicle, estimator
        self.z_cmd_m = 0.0

    def thrusting(self) -> bool:
        st = self._vehicle.state
        return st.mode != "off" and (st.position_m[2] > THRUST_Z_M or self.z_cmd_m > THRUST_Z_M)

    def drive(self, supervisor_state: int, battery_empty: bool, sp: tuple, trajectory, t_s: float) -> None:
        veh, est = self._vehicle, self._estimator
        if supervisor_state not in MOTORS_ALLOWED or battery_empty:
            veh.motors_off()
            return
        if supervisor_state == WARN_LEVEL_OUT:
            veh.level_out()                     # attitude level, height as last commanded
            return
        kind = sp[0]
        yaw_est = est.yaw_rad()
        dz = float(est.offset[2])               # the estimate's height minus the true one
        if kind == "null":
            veh.motors_off()
        elif kind == "hover":                   # body velocities: in the estimated yaw's axes
            _, vx, vy, yr, z = sp
            self.z_cmd_m = z
            veh.command_hover(vx, vy, z - dz, yr, control_yaw_rad=yaw_est)
        elif kind == "hold_z":
            self.z_cmd_m = sp[1]
            veh.command_hover(0.0, 0.0, sp[1] - dz, 0.0, control_yaw_rad=yaw_est)
        elif kind == "vel":
            _, vx, vy, vz, yr = sp
            c, s = math.cos(yaw_est), math.sin(yaw_est)
            self.z_cmd_m = est.position()[2] + vz * veh.params.tau_z_s
            veh.command_hover(c * vx + s * vy, -s * vx + c * vy, self.z_cmd_m - dz, yr, control_yaw_rad=yaw_est)
        elif kind in ("pos", "hl"):
            if kind == "pos":
                p_ref, v_ref, yaw_ref = sp[1], np.zeros(3), sp[2]
            else:
                p_ref, v_ref, yaw_ref, _f = trajectory.ref(t_s)
            self._track(p_ref, v_ref, yaw_ref)

    def _track(self, p_ref: np.ndarray, v_ref: np.ndarray, yaw_ref: float) -> None:
        """Position controller in the estimate frame: P on position plus velocity feed-forward."""
        veh, est = self._vehicle, self._estimator
        err = p_ref - est.position()
        v_w = v_ref[:2] + POSITION_GAIN_PER_S * err[:2]
        yaw_est = est.yaw_rad()
        c, s = math.cos(yaw_est), math.sin(yaw_est)
        yr = max(-YAW_RATE_MAX_DPS, min(YAW_RATE_MAX_DPS, math.degrees(YAW_GAIN_PER_S * _wrap(yaw_ref - yaw_est))))
        # height: the model follows z with a first-order lag, so lead by tau_z x the reference rate
        self.z_cmd_m = float(p_ref[2] + veh.params.tau_z_s * v_ref[2])
        veh.command_hover(c * v_w[0] + s * v_w[1], -s * v_w[0] + c * v_w[1],
                          self.z_cmd_m - float(est.offset[2]), yr, control_yaw_rad=yaw_est)


def _ocv(soc: float) -> float:
    soc = min(max(soc, 0.0), 1.0)
    for (s0, v0), (s1, v1) in zip(_OCV, _OCV[1:]):
        if soc <= s1:
            return v0 + (v1 - v0) * (soc - s0) / (s1 - s0)
    return _OCV[-1][1]


class Battery:
    """Charge and voltage; survives a reboot (the charge does, the sag does not)."""

    def __init__(self, soc: float, flight_time_s: float, load_sag_v: float, rest_drain: float):
        self.soc = float(soc)
        self._flight_time_s, self._sag_v, self._rest_drain = float(flight_time_s), float(load_sag_v), float(rest_drain)
        self.vbat = _ocv(self.soc)

    @property
    def empty(self) -> bool:
        return self.soc <= 0.0

    def at_rest(self) -> None:
        self.vbat = _ocv(self.soc)

    def step(self, dt_s: float, thrusting: bool) -> None:
        """Full drain over the flight time while the motors run, `rest_drain` of that at rest."""
        self.soc -= dt_s / self._flight_time_s * (1.0 if thrusting else self._rest_drain)
        self.vbat = _ocv(self.soc) - (self._sag_v if thrusting else 0.0)

    def drain_to(self, volts_loaded: float) -> float:
        """Fault (battery-low): drain until the voltage under load is `volts_loaded` (never
        charges, never below empty); returns the voltage under load now."""
        lo, hi = 0.0, 1.0
        for _ in range(40):                     # invert the open-circuit curve (monotonic)
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _ocv(mid) - self._sag_v < volts_loaded else (lo, mid)
        self.soc = min(self.soc, hi)
        return _ocv(self.soc) - self._sag_v

    def pm_state(self, param: Callable[[str], float]) -> int:
        """pm.state: 0 on battery, 3 low, 4 critically low (shut down)."""
        if self.vbat < param("pm.criticalLowVoltage"):
            return 4
        return 3 if self.vbat < param("pm.lowVoltage") else 0
