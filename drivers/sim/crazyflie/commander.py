"""The simulated Crazyflie's commanders: which setpoint the controller follows (CRTP.md §7.1, §7.2).

- Low-level setpoints, priority 2 (CRTP): generic commander (port 7: stop, hover, world
  velocity, position, full state, z-distance / manual) and legacy RPYT (port 3; thrust 0
  unlocks it, as the firmware demands, and it holds the current height rather than fly
  attitude). A low-level setpoint stops the high-level planner.
- The high-level commander (port 8), priority 1: take-off, land, go-to (v1 and v2, relative or
  absolute, minimum-jerk or linear), stop; trajectories and spirals are refused (ENOEXEC); a
  take-off while the supervisor cannot fly is refused (EBUSY). Its planner ticks at 100 Hz;
  idle, it holds the motors off.
- Priorities: a lower-priority setpoint is ignored while a higher one is active;
  notify-setpoint-stop hands back to the planner (which stops the motors unless an HL command
  follows). On the ground a low-level setpoint older than the watchdog's lock time loses its
  priority (as in older firmware), so a high-level script works after a low-level one closed
  its link.

A setpoint is a tuple: ("null",) motors off, ("hover", vx_b, vy_b, yaw_rate_dps, z),
("hold_z", z), ("vel", vx_w, vy_w, vz_w, yaw_rate_dps), ("pos", p, yaw_rad), ("hl",) = follow
the trajectory. What it does not do: fly them (firmware.py) or judge them (supervisor.py).
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Callable

import numpy as np

from drivers.sim.crazyflie.crtp import EBUSY, ENOEXEC, P_HL
from drivers.sim.crazyflie.supervisor import AIRBORNE, WATCHDOG_LOCK_S

# priorities (commander.h)
PRIO_DISABLE, PRIO_HL, PRIO_CRTP = 0, 1, 2

# high-level planner states, and their supervisor.info bits
HL_IDLE, HL_FLYING, HL_LANDING, HL_DISABLED = range(4)
HL_ACTIVE_BIT, HL_FINISHED_BIT, HL_DISABLED_BIT = 0x100, 0x200, 0x400
HL_DT_S = 0.01                  # 100 Hz


@dataclass
class Trajectory:
    t0_s: float
    duration_s: float
    p0: np.ndarray
    p1: np.ndarray
    yaw0: float
    yaw1: float
    linear: bool = False

    def ref(self, t_s: float) -> tuple[np.ndarray, np.ndarray, float, bool]:
        """Position, velocity, yaw [rad] and finished at `t_s`: a minimum-jerk (or linear) blend."""
        d = max(self.duration_s, 1e-3)
        tau = min(max((t_s - self.t0_s) / d, 0.0), 1.0)
        if self.linear:
            s, ds = tau, (1.0 / d if tau < 1.0 else 0.0)
        else:
            s = tau ** 3 * (10 - 15 * tau + 6 * tau * tau)
            ds = 30 * tau * tau * (1 - tau) ** 2 / d
        dyaw = (self.yaw1 - self.yaw0 + math.pi) % (2 * math.pi) - math.pi
        return self.p0 + (self.p1 - self.p0) * s, (self.p1 - self.p0) * ds, self.yaw0 + dyaw * s, tau >= 1.0


class Commander:
    """Setpoint selection of one boot (module docstring)."""

    def __init__(self, wire, sim_time: Callable[[], float], vehicle, estimator, supervisor):
        self._wire, self._now = wire, sim_time
        self._vehicle, self._estimator, self._supervisor = vehicle, estimator, supervisor
        self.priority = PRIO_DISABLE
        self.setpoint: tuple = ("null",)
        self.setpoint_t_s = 0.0
        self._rpyt_locked = True
        self.hl_state = HL_IDLE
        self.trajectory: Trajectory | None = None
        self._traj_finished = True
        self._next_hl_s = 0.0

    def hl_bits(self) -> int:
        bits = HL_ACTIVE_BIT if self.hl_state in (HL_FLYING, HL_LANDING) else 0
        bits |= HL_FINISHED_BIT if self._traj_finished else 0
        return bits | (HL_DISABLED_BIT if self.hl_state == HL_DISABLED else 0)

    def accept(self, priority: int, sp: tuple) -> bool:
        if priority < self.priority:
            return False
        self.priority = priority
        self.setpoint = sp
        self.setpoint_t_s = self._now()
        if priority == PRIO_CRTP and self.hl_state in (HL_FLYING, HL_LANDING):
            self.hl_state = HL_IDLE             # a low-level setpoint stops the planner
        return True

    def release_stale(self) -> None:
        """On the ground, a low-level setpoint older than the watchdog's lock time loses its priority."""
        if (self.priority == PRIO_CRTP and self._supervisor.state not in AIRBORNE
                and self._now() - self.setpoint_t_s > WATCHDOG_LOCK_S):
            self.priority = PRIO_DISABLE

    # ---- low level (ports 3 and 7) -------------------------------------------------------
    def handle_rpyt(self, chan: int, p: bytes) -> None:
        if chan != 0:
            return
        _roll, _pitch, _yawrate, thrust = struct.unpack("<fffH", p[:14])
        if thrust == 0:
            self._rpyt_locked = False
        if self._rpyt_locked or thrust < 1000:
            self.accept(PRIO_CRTP, ("null",))
        else:
            self.accept(PRIO_CRTP, ("hold_z", self._estimator.position()[2]))

    def handle_generic(self, chan: int, p: bytes) -> None:
        if chan == 1:                           # meta: notify setpoint stop
            if p and p[0] == 0:
                self.priority = PRIO_HL
                self._wire.count("notify_stop")
            return
        if chan != 0 or not p:
            return
        kind = p[0]
        legacy_yaw = -1.0 if kind in (1, 2, 5) else 1.0
        if kind == 0:                           # stop: motors off
            self._wire.count("stop_setpoints")
            self.accept(PRIO_CRTP, ("null",))
        elif kind in (10, 5):                   # hover: vx vy (body), yaw rate, z (absolute)
            vx, vy, yr, z = struct.unpack("<ffff", p[1:17])
            self.accept(PRIO_CRTP, ("hover", vx, vy, legacy_yaw * yr, z))
        elif kind in (8, 1):                    # velocity world
            vx, vy, vz, yr = struct.unpack("<ffff", p[1:17])
            self.accept(PRIO_CRTP, ("vel", vx, vy, vz, legacy_yaw * yr))
        elif kind == 7:                         # position, yaw in degrees
            x, y, z, yaw = struct.unpack("<ffff", p[1:17])
            self.accept(PRIO_CRTP, ("pos", np.array([x, y, z]), math.radians(yaw)))
        elif kind == 6:                         # full state: use the position part
            vals = struct.unpack("<hhhhhhhhhIhhh", p[1:])
            self.accept(PRIO_CRTP, ("pos", np.array(vals[0:3], float) / 1000.0, self._estimator.yaw_rad()))
        elif kind in (9, 2, 11):                # z-distance / manual: hold height (simplified)
            z = struct.unpack("<ffff", p[1:17])[3] if kind in (9, 2) else self._estimator.position()[2]
            self.accept(PRIO_CRTP, ("hold_z", z))

    # ---- high level (port 8) -------------------------------------------------------------
    def handle_hl(self, chan: int, p: bytes) -> None:
        if chan != 0 or not p:
            return
        cmd = p[0]
        ret = 0
        blocked = not self._supervisor.can_fly
        t_s = self._now()
        if cmd in (0x07, 0x08):                 # takeoff / land v2: group, height, yaw, useCurrentYaw, dur
            _g, h, yaw, use_cur, dur = struct.unpack("<BffBf", p[1:15])
            if blocked:
                ret = EBUSY
            elif cmd == 0x07 and self.hl_state != HL_IDLE:
                ret = 1
            elif cmd == 0x08 and self.hl_state == HL_LANDING:
                ret = 1
            else:
                p0, yaw0 = self._hl_start()
                yaw1 = yaw0 if use_cur else yaw
                self.trajectory = Trajectory(t_s, dur, p0, np.array([p0[0], p0[1], h]), yaw0, yaw1)
                self.hl_state = HL_FLYING if cmd == 0x07 else HL_LANDING
                self._traj_finished = False
        elif cmd in (0x0C, 0x04):               # go_to v2 (with linear) / v1
            if cmd == 0x0C:
                _g, rel, lin, x, y, z, yaw, dur = struct.unpack("<BBBfffff", p[1:24])
            else:
                (_g, rel, x, y, z, yaw, dur), lin = struct.unpack("<BBfffff", p[1:23]), 0
            p0, yaw0 = self._hl_start()
            goal = np.array([x, y, z]) + (p0 if rel else 0.0)
            self.trajectory = Trajectory(t_s, dur, p0, goal, yaw0, yaw0 + yaw if rel else yaw, bool(lin))
            self.hl_state = HL_FLYING
            self._traj_finished = False
        elif cmd == 0x03:                       # stop
            self.hl_state = HL_IDLE
        elif cmd == 0x00:                       # set group mask
            pass
        else:                                   # trajectories, spiral: not simulated
            ret = ENOEXEC
        self._wire.count(f"hl_cmd_{cmd}")
        self._wire.send(P_HL, 0, bytes([cmd, p[1] if len(p) > 1 else 0, p[2] if len(p) > 2 else 0, ret]))

    def _hl_start(self) -> tuple[np.ndarray, float]:
        """Where a new trajectory starts: the current reference when flying, else the estimate."""
        if self.hl_state in (HL_FLYING, HL_LANDING) and self.trajectory is not None:
            pos, _v, yaw, _f = self.trajectory.ref(self._now())
            return pos, yaw
        return self._estimator.position().copy(), self._estimator.yaw_rad()

    def hl_tick_if_due(self) -> None:
        """The planner's 100 Hz tick: offer its setpoint (priority 1) if its period has come."""
        if self._now() < self._next_hl_s:
            return
        self._next_hl_s += HL_DT_S
        if not self._supervisor.can_fly:
            self.hl_state = HL_IDLE
            return
        if self.hl_state in (HL_FLYING, HL_LANDING) and self.trajectory is not None:
            _p, _v, _y, finished = self.trajectory.ref(self._now())
            self._traj_finished = finished
            if finished and self.hl_state == HL_LANDING:
                self.hl_state = HL_IDLE
                self.accept(PRIO_HL, ("null",))
            else:
                self.accept(PRIO_HL, ("hl",))
        elif self.hl_state == HL_IDLE:
            self.accept(PRIO_HL, ("null",))    # the planner idles with the motors off
