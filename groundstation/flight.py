"""The one closed loop (`groundstation.loop.ClosedLoop`) in real time: `groundstation fly`.

The batch simulator (`groundstation.simulate`) drives the loop on simulated time; this runner
drives the very same loop on the monotonic clock with real (or UDP-simulated) devices:

    every step:  vehicle.check()                         (raises once the link is gone for good)
                 a reason to land?  stop request, flight time limit (`max_flight_s`),
                                    vehicle.alarm() (link lost and back, estimator yaw off)
                                    -> loop.request("abort"): the supervisor lands under control
                 frame = camera.read(frame_wait_s)       (None after the wait: the loop's frame
                                                          watchdog sees a dead camera)
                 loop.step(now, frame, new mocap pose, every vehicle attitude/height sample
                           since the last step, health)
                 vehicle.send(record.command)            (the link's streamer re-sends it at a
                                                          fixed rate between steps)
    until the supervisor has landed or aborted, or a "land now" request; then
    vehicle.finish("land" | "fast" | "kill").

Stop requests (`FlightStop`) come from outside the loop: signal handlers (the CLI maps
Ctrl-C, SIGTERM and SIGHUP onto it), a timer, a test. The first asks the supervisor to abort
and land under control; the second lands at once (a fast descent, `finish("fast")`); later
ones only matter below the landed altitude, where the vehicle may stop its motors (its
`finish` polls `motors_may_stop`). Only the operator's kill (the console's `k k`, the
supervisor's "kill") ends with `finish("kill")`: motors off wherever the drone is. Anything
raised in here propagates to the caller, whose link context lands.

Flight events (`FlightResult.events`, and `on_event(t_s, text)` as they happen) say what the
runner decided and when: abort requests and why, land now, finish.

A `FlightRecorder` (the flight log, ui/flightlog.py) gets, on the loop's thread and never
waiting for the disk: one telemetry row per control step (`telemetry_row`: estimated and mocap
pose, waypoint, v_g, v_f, λ, N_f, inliers, tracked, command, supervisor state, per-stage
latency, battery, link quality, mocap rate, the frame's age when its setpoint was handed to the
link) and one event per runner decision, loop event (supervisor, mission) and state change.
The summary adds what a listing of flights shows: waypoints reached of total, duration, path
length (mocap positions, counted after moving `PATH_STEP_M`), event counts.

Devices come in through the small protocols below; the CLI (composition root) builds them.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

from groundstation.interfaces import CameraSource, Pose, PoseSource, VelocityCommand
from groundstation.loop import ClosedLoop
from groundstation.odometry import LOST, TRACKED
from groundstation.supervisor import FLYING
KILL_REASON = "kill"            # Supervisor.reason after the operator's kill: motors off now
_REASONED = {"GEOFENCE", "POSE_STALE", "BATTERY_LOW", "HOLD_TIMEOUT", "TAKEOFF_TIMEOUT"}   # detail: the landing's reason
PATH_STEP_M = 0.02              # ours: the path length counts a mocap position once it moved this far
                                # (sub-mm mocap noise summed at 100 Hz would add metres a minute)


class FlightVehicle(Protocol):
    """The vehicle side of a flight, over a link (drivers.crazyflie behind an adapter)."""

    def check(self) -> None:
        """Raise if the link is lost for good."""

    def send(self, cmd: VelocityCommand) -> None:
        """Hand the newest setpoint to the streamer (never blocks)."""

    def attitude_samples(self) -> list[Pose]:
        """The vehicle's own attitude/height samples since the last call, stamped when they
        were taken (x, y may be NaN)."""

    def health(self) -> dict:
        """battery_v, link_quality, latency_ms, ... (numbers or None)."""

    def alarm(self) -> str | None:
        """A reason to land now that only the vehicle side sees (None: all is well)."""

    def finish(self, how: str, motors_may_stop: Callable[[], bool] | None = None) -> str:
        """End of flight: "land" (complete the landing), "fast" (land now, fast descent) or
        "kill" (motors off now). `motors_may_stop()` true: stop the motors once on the floor.
        Returns how it ended (e.g. "landed", "stopped", "killed", "lost")."""


class FlightRecorder(Protocol):
    """Where the runner reports as it goes (the flight log). Both calls must never block."""

    def step(self, t: float, row: dict) -> None:
        """One control step at clock time `t`: a telemetry row (numbers and strings)."""

    def event(self, t: float, event: str, detail: str = "", state: str | None = None) -> None:
        """One event or state change at clock time `t`."""


class FlightStop:
    """Requests to stop a flight from outside the loop, counted.

    `request(why)` only appends and counts (no lock): a signal handler may call it whatever
    the interrupted code holds. 1 = abort and land, 2 = land now, 3+ = stop the motors once
    below the landed altitude. Event-like (`set`, `is_set`) for a plain stop."""

    def __init__(self) -> None:
        self.count = 0
        self.reasons: list[str] = []

    def request(self, why: str = "stop requested") -> None:
        self.reasons.append(why)
        self.count += 1

    def set(self) -> None:
        self.request()

    def is_set(self) -> bool:
        return self.count >= 1

    @property
    def reason(self) -> str:
        return self.reasons[0] if self.reasons else ""

    @property
    def land_now(self) -> bool:
        return self.count >= 2

    @property
    def motors_may_stop(self) -> bool:
        return self.count >= 3


@dataclass(frozen=True)
class FlightSettings:
    """The `flight:` section of the configuration."""
    frame_wait_s: float = 0.033        # ours: longest a step waits for a frame (a 30 Hz period)
    max_flight_s: float = 360.0        # ours: abort (and land) after this long; a Crazyflie 2.1 hovers ~7 min

    @staticmethod
    def from_config(cfg: dict) -> "FlightSettings":
        f = cfg["flight"]
        return FlightSettings(frame_wait_s=f["frame_wait_s"], max_flight_s=f["max_flight_s"])


@dataclass
class FlightResult:
    summary: dict
    rows: list[dict] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)


def _row(rec) -> dict:
    est = rec.pose_est.position_m if rec.pose_est is not None else (math.nan,) * 3
    return {"t_s": round(rec.t_step_s, 4), "frame_t_s": round(rec.t_s, 4), "x_est_m": est[0],
            "y_est_m": est[1], "z_est_m": est[2], "tracked": int(rec.tracked),
            "n_inliers": rec.frontend.n_inliers, "lam": rec.nav.lam if rec.nav is not None else math.nan,
            "nav_status": rec.nav.status if rec.nav is not None else "", "state": rec.supervisor_state,
            "waypoint": rec.waypoint_index, "cmd_vx_mps": float(rec.cmd_body_mps[0]),
            "cmd_vy_mps": float(rec.cmd_body_mps[1]), "step_ms": round(rec.step_ms, 3),
            "events": " ".join(rec.events)}


def _num(v) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def telemetry_row(rec, frame, mocap: Pose | None, t_sent: float | None) -> dict:
    """The flight log's row of one control step (plain numbers and strings; the same keys every
    step, None where a value does not exist this step). `t_sent`: when its setpoint was handed
    to the link (clock time), for the frame-to-setpoint latency."""
    fe, nav, cmd, est, h = rec.frontend, rec.nav, rec.command, rec.pose_est, rec.health or {}
    ep = est.position_m if est is not None else (None,) * 3
    mp = mocap.position_m if mocap is not None else (None,) * 3
    ft = (fe.times_ms if fe is not None else {})
    return {
        "state": rec.supervisor_state, "waypoint": rec.waypoint_index,
        "frame_seq": frame.seq if frame is not None else None,
        "frame_age_ms": (rec.t_step_s - frame.t_s) * 1e3 if frame is not None else None,
        "x_est_m": _num(ep[0]), "y_est_m": _num(ep[1]), "z_est_m": _num(ep[2]),
        "yaw_est_deg": math.degrees(est.yaw_rad) if est is not None else None,
        "x_mocap_m": _num(mp[0]), "y_mocap_m": _num(mp[1]), "z_mocap_m": _num(mp[2]),
        "yaw_mocap_deg": math.degrees(mocap.yaw_rad) if mocap is not None else None,
        "mocap_age_ms": (rec.t_step_s - mocap.t_s) * 1e3 if mocap is not None else None,
        "vg_x_mps": float(nav.v_goal_body_mps[0]) if nav is not None else None,
        "vg_y_mps": float(nav.v_goal_body_mps[1]) if nav is not None else None,
        "vf_u": float(nav.v_f_img[0]) if nav is not None else None,
        "vf_v": float(nav.v_f_img[1]) if nav is not None else None,
        "lam": nav.lam if nav is not None else None, "n_f": nav.n_f if nav is not None else None,
        "nav_status": nav.status if nav is not None else "",
        "n_inliers": fe.n_inliers if fe is not None else None, "n_tracked": fe.n_tracked if fe is not None else None,
        "tracked": int(rec.tracked) if fe is not None else None,
        "cmd_vx_mps": cmd.vx_body_mps if cmd is not None else None,
        "cmd_vy_mps": cmd.vy_body_mps if cmd is not None else None,
        "cmd_z_m": cmd.z_m if cmd is not None else None,
        "ms_detect": ft.get("detect"), "ms_track": ft.get("track"), "ms_ransac": ft.get("ransac"),
        "ms_frontend": ft.get("total"), "ms_apf": (nav.times_ms.get("apf") if nav is not None else None),
        "ms_step": rec.step_ms,
        "ms_frame_to_setpoint": (t_sent - frame.t_s) * 1e3 if frame is not None and t_sent is not None else None,
        "battery_v": _num(h.get("battery_v")), "link_quality": _num(h.get("link_quality")),
        "latency_ms": _num(h.get("latency_ms")), "mocap_hz": _num(h.get("mocap_hz")),
        "yaw_error_deg": _num(h.get("yaw_error_deg")),
        "events": " ".join(rec.events),
    }


def fly_mission(loop: ClosedLoop, camera: CameraSource, mocap: PoseSource | None, vehicle: FlightVehicle,
                settings: FlightSettings, *, stop=None, clock: Callable[[], float] = time.monotonic,
                rows: list[dict] | None = None, events: list[dict] | None = None,
                on_event: Callable[[float, str], None] | None = None,
                recorder: FlightRecorder | None = None) -> FlightResult:
    """Fly `loop.mission` in real time until the supervisor has landed or aborted (module
    docstring). `stop`: a FlightStop (or anything with `is_set()`, e.g. a threading.Event).
    `rows` (one per processed frame) and `events` are filled as the flight goes, so a caller
    keeps them if this raises; `recorder` gets every step and event as they happen."""
    stop = stop if stop is not None else threading.Event()
    t0 = clock()
    wall0 = time.perf_counter()
    last_mocap_t = -math.inf
    abort_reason: str | None = None
    how = "land"
    rows = [] if rows is None else rows
    events = [] if events is None else events
    loop_events: dict[str, int] = {}
    frames = tracked = 0
    rec = None
    state = ""
    path_m, path_last = 0.0, None

    def tell(t: float, event: str, detail: str = "") -> None:
        if recorder is not None:
            try:
                recorder.event(t, event, detail, state or None)
            except Exception:               # a log writer never takes the flight down
                pass

    def note(text: str) -> None:
        now = clock()
        t = now - t0
        events.append({"t_s": round(t, 3), "event": text})
        tell(now, text)
        if on_event is not None:
            try:
                on_event(t, text)
            except Exception:               # a log writer never takes the flight down
                pass

    while not loop.finished:
        vehicle.check()
        if abort_reason is None:
            if stop.is_set():
                why = getattr(stop, "reason", "") or "stop requested"
            elif clock() - t0 > settings.max_flight_s:
                why = f"flight time limit (flight.max_flight_s = {settings.max_flight_s:g} s)"
            else:
                why = vehicle.alarm()
            if why:
                abort_reason = why
                loop.request("abort")
                note(f"abort: {why}")
        if getattr(stop, "land_now", False):
            how = "fast"
            note("land now")
            break
        frame = camera.read(settings.frame_wait_s)
        pose = mocap.latest() if mocap is not None else None
        new_pose = pose if pose is not None and pose.t_s > last_mocap_t else None
        if new_pose is not None:
            last_mocap_t = new_pose.t_s
            xy = new_pose.position_m[:2]
            if path_last is None:
                path_last = xy
            elif math.hypot(xy[0] - path_last[0], xy[1] - path_last[1]) >= PATH_STEP_M:
                path_m += math.hypot(xy[0] - path_last[0], xy[1] - path_last[1])
                path_last = xy
        rec = loop.step(clock(), frame, new_pose, vehicle.attitude_samples(), vehicle.health())
        for ev in rec.events:
            loop_events[ev] = loop_events.get(ev, 0) + 1
        if loop.supervisor.reason == KILL_REASON:
            how = "kill"
        t_sent = None
        if rec.command is not None:
            vehicle.send(rec.command)
            t_sent = clock()
        if rec.supervisor_state != state:
            tell(rec.t_step_s, f"state {state or '-'} -> {rec.supervisor_state}")
            state = rec.supervisor_state
        for ev in rec.events:
            tell(rec.t_step_s, ev, loop.supervisor.reason if ev in _REASONED else "")
        if recorder is not None:
            try:
                recorder.step(rec.t_step_s, telemetry_row(rec, frame, pose, t_sent))
            except Exception:
                pass
        if rec.frontend is not None:
            rows.append(_row(rec))
            # as the batch simulator counts it: frames the odometry judged (tracked or lost)
            if rec.supervisor_state == FLYING and rec.odometry is not None and rec.odometry.status in (TRACKED, LOST):
                frames += 1
                tracked += bool(rec.tracked)
    finish = vehicle.finish(how, motors_may_stop=lambda: bool(getattr(stop, "motors_may_stop", False)))
    note(f"finish {how}: {finish}")
    flight_s = clock() - t0
    end_reason = abort_reason or loop.supervisor.reason or (rec.supervisor_state.lower() if rec is not None else "")
    if how == "kill":
        end_reason = KILL_REASON
    summary = {
        "mission_complete": bool(loop.progress.complete) and how == "land",
        "final_state": rec.supervisor_state if rec is not None else "",
        "end_reason": end_reason,
        "finish": finish,
        "waypoints_reached": int(loop.progress.index) if not loop.progress.complete
        else len(loop.mission.waypoints_xy_m),
        "waypoints_total": len(loop.mission.waypoints_xy_m),
        "frames": len(rows),
        "frames_flying": frames,
        "tracked_fraction": tracked / frames if frames else 0.0,
        "flight_time_s": flight_s,
        "duration_s": flight_s,
        "path_length_m": round(path_m, 3),
        "wall_time_s": time.perf_counter() - wall0,
        "events": loop_events,
        "flight_events": events,
        "state_source": loop.state_source,
    }
    return FlightResult(summary, rows, events)
