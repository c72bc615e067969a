"""The simulated Crazyflie's flight firmware below the commanders: estimator, controller, battery.

- `Estimator`: the state estimate is the true state shifted onto the external-position frame,
  once extpos / extpose arrive (localization port 6, which also carries the legacy e-stop and
  the e-stop watchdog); the Kalman position variances converge fast with fresh external
  positions and slowly without, and a reset (`kalman.resetEstimation`) sets them back to 1.
- `Controller`: turns the active setpoint into a command of the shared vehicle model
  (drivers/sim/vehicle.py), as the firmware's controllers would: motors off unless the
  supervisor allows them and the battery has charge; level out in WarningLevelOut; hover and
  height holds directly; world velocity and position / trajectory setpoints through a P
  position controller with velocity feed-forward in the estimate's frame. Simplifications:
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

# estimator model (ours)
EXTPOS_GAIN = 0.2               # the estimate moves onto the external frame: first order, ~50 ms at 100 Hz
EXTPOS_FRESH_S = 0.2            # an external position younger than this counts as fresh
KALMAN_VAR_FRESH = (1e-4, 0.1)  # (floor [m^2], time constant [s]) with fresh external positions
KALMAN_VAR_STALE = (1e-3, 0.2)  # ... and without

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

    def __init__(self, wire, sim_time: Callable[[], float], vehicle, supervisor):
        self._wire, self._now, self._vehicle, self._supervisor = wire, sim_time, vehicle, supervisor
        self.offset = np.zeros(3)
        self.kalman_var = np.array([1.0, 1.0, 1.0])
        self.extpos_t_s = -1e9
        self.extpos = np.zeros(3)
        self.extquat = np.array([0.0, 0.0, 0.0, 1.0])

    def position(self) -> np.ndarray:
        return self._vehicle.state.position_m + self.offset

    def reset_variance(self) -> None:
        self.kalman_var[:] = 1.0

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
        if quat is not None:
            self.extquat = quat
        self.extpos_t_s = self._now()
        self.offset += EXTPOS_GAIN * ((pos - self._vehicle.state.position_m) - self.offset)


class Controller:
    """From the active setpoint to a vehicle command (module docstring)."""

    def __init__(self, vehicle, estimator: Estimator):
        self._vehicle, self._estimator = vehicle, estimator
        self.z_cmd_m = 0.0

    def thrusting(self) -> bool:
        st = self._vehicle.state
        return st.mode != "off" and (st.position_m[2] > THRUST_Z_M or self.z_cmd_m > THRUST_Z_M)

    def drive(self, supervisor_state: int, battery_empty: bool, sp: tuple, trajectory, t_s: float) -> None:
        veh, st = self._vehicle, self._vehicle.state
        if supervisor_state not in MOTORS_ALLOWED or battery_empty:
            veh.motors_off()
            return
        if supervisor_state == WARN_LEVEL_OUT:
            veh.level_out()                     # attitude level, height as last commanded
            return
        kind = sp[0]
        if kind == "null":
            veh.motors_off()
        elif kind == "hover":
            _, vx, vy, yr, z = sp
            self.z_cmd_m = z
            veh.command_hover(vx, vy, z, yr)
        elif kind == "hold_z":
            self.z_cmd_m = sp[1]
            veh.command_hover(0.0, 0.0, sp[1], 0.0)
        elif kind == "vel":
            _, vx, vy, vz, yr = sp
            c, s = math.cos(st.yaw_rad), math.sin(st.yaw_rad)
            self.z_cmd_m = self._estimator.position()[2] + vz * veh.params.tau_z_s
            veh.command_hover(c * vx + s * vy, -s * vx + c * vy, self.z_cmd_m - self._estimator.offset[2], yr)
        elif kind in ("pos", "hl"):
            if kind == "pos":
                p_ref, v_ref, yaw_ref = sp[1], np.zeros(3), sp[2]
            else:
                p_ref, v_ref, yaw_ref, _f = trajectory.ref(t_s)
            self._track(p_ref, v_ref, yaw_ref)

    def _track(self, p_ref: np.ndarray, v_ref: np.ndarray, yaw_ref: float) -> None:
        """Position controller in the estimate frame: P on position plus velocity feed-forward."""
        veh, st = self._vehicle, self._vehicle.state
        err = p_ref - self._estimator.position()
        v_w = v_ref[:2] + POSITION_GAIN_PER_S * err[:2]
        c, s = math.cos(st.yaw_rad), math.sin(st.yaw_rad)
        yr = max(-YAW_RATE_MAX_DPS, min(YAW_RATE_MAX_DPS, math.degrees(YAW_GAIN_PER_S * _wrap(yaw_ref - st.yaw_rad))))
        # height: the model follows z with a first-order lag, so lead by tau_z x the reference rate
        self.z_cmd_m = float(p_ref[2] + veh.params.tau_z_s * v_ref[2])
        veh.command_hover(c * v_w[0] + s * v_w[1], -s * v_w[0] + c * v_w[1],
                          self.z_cmd_m - float(self._estimator.offset[2]), yr)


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
