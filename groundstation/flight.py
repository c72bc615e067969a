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

Flight events (`FlightResult.events`, and `on_event(t_s, text)` as they happen, for a log
writer) say what the runner decided and when: abort requests and why, land now, finish.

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
        return FlightSettings(**cfg["flight"])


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


def fly_mission(loop: ClosedLoop, camera: CameraSource, mocap: PoseSource | None, vehicle: FlightVehicle,
                settings: FlightSettings, *, stop=None, clock: Callable[[], float] = time.monotonic,
                rows: list[dict] | None = None, events: list[dict] | None = None,
                on_event: Callable[[float, str], None] | None = None) -> FlightResult:
    """Fly `loop.mission` in real time until the supervisor has landed or aborted (module
    docstring). `stop`: a FlightStop (or anything with `is_set()`, e.g. a threading.Event).
    `rows` (one per processed frame) and `events` are filled as the flight goes, so a caller
    keeps them if this raises."""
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

    def note(text: str) -> None:
        t = clock() - t0
        events.append({"t_s": round(t, 3), "event": text})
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
        rec = loop.step(clock(), frame, new_pose, vehicle.attitude_samples(), vehicle.health())
        for ev in rec.events:
            loop_events[ev] = loop_events.get(ev, 0) + 1
        if loop.supervisor.reason == KILL_REASON:
            how = "kill"
        if rec.command is not None:
            vehicle.send(rec.command)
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
        "frames": len(rows),
        "frames_flying": frames,
        "tracked_fraction": tracked / frames if frames else 0.0,
        "flight_time_s": flight_s,
        "wall_time_s": time.perf_counter() - wall0,
        "events": loop_events,
        "flight_events": events,
        "state_source": loop.state_source,
    }
    return FlightResult(summary, rows, events)
