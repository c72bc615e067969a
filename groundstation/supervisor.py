"""The supervisor: flight states, watchdogs and operator requests, decided once per loop step.

States:
    TAKEOFF -> FLYING            altitude within tolerance of the mission altitude, frames coming
                                 (a pose that never came during TAKEOFF is waited for, bounded
                                 by takeoff_timeout_s)
    FLYING  -> HOLD              frame timeout (auto-resumes when frames return), operator hold
    HOLD    -> FLYING            frames back / operator resume
    HOLD    -> LANDING           held longer than hold_timeout_s
    any airborne -> LANDING      mission complete, pose stale, geofence, battery low, abort
    LANDING -> LANDED            down, after mission completion
    LANDING -> ABORTED           down, after any other reason (abort, watchdog)
    any     -> ABORTED           kill: motors off at once
STALLED is an event, not a state: navigator status OPPOSED with the vehicle barely moving
for stall_time_s (the paper's local minimum). `stall_action` says what follows: report only
(the paper's behaviour), replan (the decision's `replan` flag: the loop's planner marks the
stalled region and searches again, groundstation/planner.py; without a planner it is report),
hold, or land. Escaping the minimum is beyond the paper.

Operator requests (`request(cmd)`, any thread): abort | hold | resume | next | kill.
"""
from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from groundstation.navigator import OPPOSED

TAKEOFF, FLYING, HOLD, LANDING, LANDED, ABORTED = "TAKEOFF", "FLYING", "HOLD", "LANDING", "LANDED", "ABORTED"
AIRBORNE = {TAKEOFF, FLYING, HOLD}
COMMANDS = {"abort", "hold", "resume", "next", "kill"}
STALL_ACTIONS = {"replan", "report", "hold", "land"}

# Events
TAKEOFF_DONE = "TAKEOFF_DONE"
TAKEOFF_TIMEOUT = "TAKEOFF_TIMEOUT"
FRAME_TIMEOUT = "FRAME_TIMEOUT"
FRAMES_BACK = "FRAMES_BACK"
HOLD_TIMEOUT = "HOLD_TIMEOUT"
POSE_STALE = "POSE_STALE"
GEOFENCE = "GEOFENCE"
BATTERY_LOW = "BATTERY_LOW"
STALLED = "STALLED"
OPERATOR = "OPERATOR_"             # + ABORT, HOLD, RESUME, NEXT, KILL
LANDING_DONE = "TOUCHDOWN"


@dataclass(frozen=True)
class SupervisorParams:
    frame_timeout_s: float = 0.5       # ours
    hold_timeout_s: float = 10.0       # ours
    pose_timeout_s: float = 0.5        # ours
    takeoff_tolerance_m: float = 0.1   # ours
    takeoff_timeout_s: float = 10.0    # ours
    land_speed_mps: float = 0.3        # ours
    landed_altitude_m: float = 0.05    # ours
    battery_land_v: float = 3.1        # ours: 1S LiPo under load
    geofence_margin_m: float = 0.0     # ours: shrinks the mission geofence
    stall_time_s: float = 5.0          # ours
    stall_radius_m: float = 0.2        # ours: moved less than this over stall_time_s
    stall_opposed_frac: float = 0.3    # ours: share of OPPOSED navigator steps in that window
    stall_action: str = "replan"       # ours: replan | report | hold | land
    land_grace_s: float = 2.0          # ours: the landing ends this long after its ramp, touchdown seen or not

    @staticmethod
    def from_config(cfg: dict) -> "SupervisorParams":
        return SupervisorParams(**cfg["supervisor"])


@dataclass(frozen=True)
class SupervisorInputs:
    """What the supervisor judges, per step. Ages are seconds since the newest sample."""
    t_s: float
    frame_age_s: float                       # inf if no frame yet
    pose_age_s: float                        # age of the state the position controller uses
    position_xy_m: np.ndarray | None         # estimated position {W}
    altitude_m: float | None                 # estimated height above the floor
    nav_status: str | None = None            # navigator status this step, if it ran
    mission_complete: bool = False
    battery_v: float | None = None


@dataclass(frozen=True)
class SupervisorDecision:
    state: str
    events: tuple[str, ...]
    z_target_m: float                        # height setpoint to send
    motors_off: bool                         # stop sending hover setpoints: stop / cut
    stalled: bool = False                    # currently in a detected stall
    replan: bool = False                     # a new stall with stall_action replan: the planner acts


@dataclass
class _Window:
    samples: deque = field(default_factory=deque)   # (t_s, x, y, opposed)
    opposed: int = 0                                # how many of the samples are opposed

    def clear(self) -> None:
        self.samples.clear()
        self.opposed = 0


class Supervisor:
    def __init__(self, params: SupervisorParams, altitude_m: float,
                 geofence_m: tuple[float, float, float, float] | None = None, start_state: str = TAKEOFF):
        if params.stall_action not in STALL_ACTIONS:
            raise ValueError(f"stall_action: expected replan, report, hold or land, got {params.stall_action!r}")
        self.params = params
        self.altitude_m = float(altitude_m)
        self.geofence_m = geofence_m
        self.state = start_state
        self._lock = threading.Lock()
        self._requests: deque[str] = deque()
        self._t_state: float | None = None
        self._hold_by_operator = False
        self._hold_for_frames = False
        self._landing_complete_mission = False
        self._land_from_m = self.altitude_m
        self._win = _Window()
        self._stalled = False
        self.stall_count = 0
        self.reason = ""                       # why the flight ended / is landing

    # ---- operator ------------------------------------------------------------------------
    def request(self, cmd: str) -> None:
        """Queue an operator command (thread-safe); acted on at the next `update`."""
        if cmd not in COMMANDS:
            raise ValueError(f"operator command: expected one of {', '.join(sorted(COMMANDS))}, got {cmd!r}")
        with self._lock:
            self._requests.append(cmd)

    def _pop_requests(self) -> list[str]:
        with self._lock:
            out = list(self._requests)
            self._requests.clear()
        return out

    # ---- transitions ---------------------------------------------------------------------
    def _enter(self, state: str, t_s: float) -> None:
        self.state = state
        self._t_state = t_s

    def _land(self, t_s: float, altitude_m: float | None, reason: str, complete: bool = False) -> None:
        if self.state not in AIRBORNE:
            return
        self._landing_complete_mission = complete
        self._land_from_m = altitude_m if altitude_m is not None else self.altitude_m
        self.reason = reason
        self._enter(LANDING, t_s)

    def _outside_fence(self, xy: np.ndarray | None) -> bool:
        if self.geofence_m is None or xy is None:
            return False
        m = self.params.geofence_margin_m
        x0, y0, x1, y1 = self.geofence_m
        return not (x0 + m <= xy[0] <= x1 - m and y0 + m <= xy[1] <= y1 - m)

    def _stall_check(self, inp: SupervisorInputs) -> bool:
        """True once per stall episode: OPPOSED often and barely moving over stall_time_s."""
        p = self.params
        win = self._win
        w = win.samples
        if inp.position_xy_m is None or inp.nav_status is None:
            return False
        opp = inp.nav_status == OPPOSED
        w.append((inp.t_s, float(inp.position_xy_m[0]), float(inp.position_xy_m[1]), opp))
        win.opposed += opp
        while w and w[0][0] < inp.t_s - p.stall_time_s:
            win.opposed -= w.popleft()[3]
        if not w or inp.t_s - w[0][0] < 0.95 * p.stall_time_s:
            return False
        n = len(w)
        opposed = win.opposed / n
        if opposed < p.stall_opposed_frac and not self._stalled:
            return False        # not a stall, whatever the spread (the window's scan is skipped)
        x, y = np.fromiter((s[1] for s in w), float, n), np.fromiter((s[2] for s in w), float, n)
        spread = float(np.max(np.hypot(x - x[0], y - y[0])))
        now = spread < p.stall_radius_m and opposed >= p.stall_opposed_frac
        new = now and not self._stalled
        if not now and spread >= p.stall_radius_m:
            self._stalled = False              # moving again: the next stall is a new episode
        if new:
            self._stalled = True
            self.stall_count += 1
        return new

    def update(self, inp: SupervisorInputs) -> SupervisorDecision:
        p = self.params
        t = inp.t_s
        if self._t_state is None:
            self._t_state = t
        ev: list[str] = []
        for cmd in self._pop_requests():
            ev.append(OPERATOR + cmd.upper())
            if cmd == "kill":
                self.reason = "kill"
                self._enter(ABORTED, t)
            elif cmd == "abort":
                self._land(t, inp.altitude_m, "abort")
            elif cmd == "hold" and self.state in (FLYING, HOLD):
                self._hold_by_operator = True
                if self.state == FLYING:
                    self._enter(HOLD, t)
            elif cmd == "resume" and self.state == HOLD:
                self._hold_by_operator = False
                if not self._hold_for_frames:
                    self._enter(FLYING, t)
            # "next" is acted on by the loop (mission progress); the event is reported here.

        if self.state in AIRBORNE:
            never_seen = not math.isfinite(inp.pose_age_s)
            if inp.pose_age_s > p.pose_timeout_s and not (never_seen and self.state == TAKEOFF):
                ev.append(POSE_STALE)
                self._land(t, inp.altitude_m, "pose stale")
            elif self._outside_fence(inp.position_xy_m):
                ev.append(GEOFENCE)
                self._land(t, inp.altitude_m, "geofence")
            elif inp.battery_v is not None and 0 < inp.battery_v < p.battery_land_v:
                ev.append(BATTERY_LOW)
                self._land(t, inp.altitude_m, "battery low")

        if self.state == TAKEOFF:
            # The mission starts only at altitude and with the camera delivering.
            if (inp.altitude_m is not None and abs(inp.altitude_m - self.altitude_m) <= p.takeoff_tolerance_m
                    and inp.frame_age_s <= p.frame_timeout_s):
                ev.append(TAKEOFF_DONE)
                self._enter(FLYING, t)
            elif t - self._t_state > p.takeoff_timeout_s:
                ev.append(TAKEOFF_TIMEOUT)
                self._land(t, inp.altitude_m, "takeoff timeout")

        if self.state == FLYING and inp.mission_complete:
            self._land(t, inp.altitude_m, "mission complete", complete=True)

        if self.state in (FLYING, HOLD):
            frames_late = inp.frame_age_s > p.frame_timeout_s
            if frames_late and not self._hold_for_frames:
                self._hold_for_frames = True
                ev.append(FRAME_TIMEOUT)
                if self.state == FLYING:
                    self._enter(HOLD, t)
            elif not frames_late and self._hold_for_frames:
                self._hold_for_frames = False
                ev.append(FRAMES_BACK)
                if self.state == HOLD and not self._hold_by_operator:
                    self._enter(FLYING, t)
            if self.state == HOLD and t - self._t_state > p.hold_timeout_s:
                ev.append(HOLD_TIMEOUT)
                self._land(t, inp.altitude_m, "hold timeout")

        replan = False
        if self.state == FLYING and self._stall_check(inp):
            ev.append(STALLED)
            replan = p.stall_action == "replan"
            if p.stall_action == "hold":
                self._hold_by_operator = True   # a person decides what next
                self._enter(HOLD, t)
            elif p.stall_action == "land":
                self._land(t, inp.altitude_m, "stalled")
        elif self.state != FLYING:
            self._win.clear()

        z_target = self.altitude_m
        if self.state == LANDING:
            z_target = max(0.0, self._land_from_m - p.land_speed_mps * (t - self._t_state))
            ramp_done_s = self._land_from_m / max(p.land_speed_mps, 1e-6)
            down = inp.altitude_m is not None and inp.altitude_m <= p.landed_altitude_m
            if down or t - self._t_state > ramp_done_s + p.land_grace_s:   # bounded: never wait forever
                ev.append(LANDING_DONE)
                self._enter(LANDED if self._landing_complete_mission else ABORTED, t)
        motors_off = self.state in (LANDED, ABORTED)
        if motors_off:
            z_target = 0.0
        return SupervisorDecision(self.state, tuple(ev), z_target, motors_off,
                                  self._stalled and self.state == FLYING, replan)
