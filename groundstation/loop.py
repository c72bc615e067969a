"""THE closed-loop step (DESIGN.md "One loop, two clocks"): frame + poses in, setpoint out.

`ClosedLoop.step(t_s, frame, mocap, vehicle, health)` is called by whoever owns the clock:
the batch simulator in simulated time, `groundstation fly` in real time. Per call:

1. ingest the newest motion-capture poses and the vehicle's own attitude/height samples;
2. if a frame came: front end (detect, track, RANSAC inliers) and planar visual odometry
   with the attitude and height at the frame's grab time;
3. the state estimate the position controller uses: mocap, or the odometry (`state="vo"`,
   the paper's simulation setting), extrapolated from the frame's grab time to now;
4. FLYING and a frame: mission controller -> v_g (body) -> Navigator -> v (body);
5. supervisor (watchdogs, operator requests, stall) overrides: TAKEOFF/HOLD/LANDING send zero
   horizontal velocity at their height, LANDED/ABORTED send nothing (`command is None`);
6. a LoopRecord to every observer (never blocking), returned to the caller.

Pure and clock-agnostic: no drivers, no sleeps, no threads (only `Supervisor.request` is
thread-safe, for the operator console). Between frames the caller keeps streaming the last
command; the record's `command` is what to stream. In real time (`groundstation fly`), with
every stamp on one monotonic clock:

    loop = ClosedLoop.from_config(cfg, camera_model, mission, state="mocap", observers=[viewer])
    while not loop.finished:
        frame = camera.read(timeout_s=0.05)                  # interfaces.CameraSource
        rec = loop.step(time.monotonic(), frame, mocap.latest(), vehicle_pose, health)
        if rec.command is None: link.stop()                  # landed or killed
        else: link.send_velocity(rec.command)                # the streamer repeats it

With `state="vo"` and no motion capture, pass `initial_xy_m` (where the odometry starts).
"""
from __future__ import annotations

import math
import time
from typing import Iterable, Sequence

import numpy as np

from groundstation.camera_model import CameraModel
from groundstation.interfaces import Frame, Pose, VelocityCommand
from groundstation.mission import ControllerParams, Mission, MissionProgress
from groundstation.navigator import Navigator
from groundstation.odometry import PlanarOdometry
from groundstation.records import LoopRecord, StepObserver
from groundstation.rotations import quat_from_yaw
from groundstation.supervisor import (FLYING, HOLD, LANDED, ABORTED, TAKEOFF, OPERATOR, Supervisor,
                                      SupervisorInputs, SupervisorParams)
from groundstation.timebuffer import PoseBuffer
from groundstation.vision import FeatureTracker

STATE_SOURCES = ("mocap", "vo")
OBSERVER_FAILED = "OBSERVER_FAILED"
POSE_HORIZON_S = 2.0     # poses kept for look-ups at a frame's grab time: > the ~150 ms image latency


def _as_list(x: Pose | Sequence[Pose] | None) -> list[Pose]:
    if x is None:
        return []
    if isinstance(x, Pose):
        return [x]
    return [p for p in x if p is not None]


class ClosedLoop:
    """One closed loop for simulation and flight. Build with `ClosedLoop.from_config`."""

    def __init__(self, camera: CameraModel, mission: Mission, tracker: FeatureTracker, navigator: Navigator,
                 odometry: PlanarOdometry, supervisor: Supervisor, controller: ControllerParams, *,
                 state: str = "mocap", observers: Iterable[StepObserver] = (),
                 initial_xy_m: np.ndarray | None = None):
        if state not in STATE_SOURCES:
            raise ValueError(f"state: expected mocap or vo, got {state!r}")
        self.camera = camera
        self.mission = mission
        self.progress = MissionProgress(mission)
        self.tracker = tracker
        self.navigator = navigator
        self.odometry = odometry
        self.supervisor = supervisor
        self.controller = controller
        self.state_source = state
        self.observers: list[StepObserver] = list(observers)
        self._initial_xy = None if initial_xy_m is None else np.asarray(initial_xy_m, float).reshape(2)
        self._mocap = PoseBuffer(POSE_HORIZON_S)
        self._vehicle = PoseBuffer(POSE_HORIZON_S)
        self._frames = 0
        self._last_frame_arrival: float | None = None
        self._cmd_body = np.zeros(2)

    @staticmethod
    def from_config(cfg: dict, camera: CameraModel, mission: Mission, *, state: str = "mocap",
                    observers: Iterable[StepObserver] = (), initial_xy_m=None, seed: int = 0,
                    start_state: str = TAKEOFF, geofence_m=None) -> "ClosedLoop":
        sup = Supervisor(SupervisorParams.from_config(cfg), mission.altitude_m,
                         geofence_m if geofence_m is not None else mission.geofence_m, start_state)
        return ClosedLoop(camera, mission, FeatureTracker.from_config(cfg, camera),
                          Navigator.from_config(cfg, camera), PlanarOdometry.from_config(cfg, camera, seed),
                          sup, ControllerParams.from_config(cfg), state=state, observers=observers,
                          initial_xy_m=initial_xy_m)

    # ---- operator --------------------------------------------------------------------------
    def request(self, cmd: str) -> None:
        """abort | hold | resume | next | kill (thread-safe)."""
        self.supervisor.request(cmd)

    def close(self) -> None:
        for obs in self.observers:
            try:
                obs.close()
            except Exception:      # a viewer failing at exit must not hide the flight's result
                pass

    # ---- helpers ---------------------------------------------------------------------------
    def _attitude_at(self, t_s: float) -> tuple[np.ndarray, float]:
        """(R_world_from_body, height above floor [m]) at `t_s`, interpolated between the
        samples around it: the vehicle's own estimate, else mocap, else level at the mission
        altitude."""
        pose = self._vehicle.at(t_s) or self._mocap.at(t_s)
        if pose is None:
            return np.eye(3), self.mission.altitude_m
        z = float(pose.position_m[2])
        return pose.R_world_from_body, (z if math.isfinite(z) else self.mission.altitude_m)

    def _estimate(self, t_s: float) -> tuple[np.ndarray | None, float, float | None, float]:
        """(position xy {W}, yaw [rad], altitude [m], age [s]) the controller uses now."""
        veh = self._vehicle.latest
        if self.state_source == "mocap":
            m = self._mocap.latest
            if m is None:
                return None, 0.0, None, math.inf
            return np.asarray(m.position_m[:2], float), m.yaw_rad, float(m.position_m[2]), t_s - m.t_s
        att = veh or self._mocap.latest
        if att is None or not self.odometry.initialised:
            return None, 0.0, None, math.inf
        z = float(att.position_m[2])
        return self.odometry.predict(t_s), att.yaw_rad, (z if math.isfinite(z) else None), t_s - att.t_s

    def _maybe_init_odometry(self, t_s: float) -> None:
        if self.odometry.initialised:
            return
        if self._initial_xy is not None:
            self.odometry.reset(self._initial_xy, t_s)
        elif self._mocap.latest is not None:
            self.odometry.reset(self._mocap.latest.position_m[:2], self._mocap.latest.t_s)

    def _notify(self, rec: LoopRecord) -> tuple[str, ...]:
        failed = []
        for obs in list(self.observers):
            try:
                obs.observe(rec)
            except Exception:       # an observer is never allowed to take the flight down
                self.observers.remove(obs)
                failed.append(OBSERVER_FAILED)
        return tuple(failed)

    # ---- the step --------------------------------------------------------------------------
    def step(self, t_s: float, frame: Frame | None = None, mocap: Pose | Sequence[Pose] | None = None,
             vehicle: Pose | Sequence[Pose] | None = None, health: dict | None = None,
             pose_true: Pose | None = None) -> LoopRecord:
        """One control step at loop time `t_s` [s]. `mocap`/`vehicle`: the samples received
        since the last step (or the newest one). Returns the record (also sent to observers)."""
        w0 = time.perf_counter()
        for p in _as_list(mocap):
            self._mocap.add(p)
        for p in _as_list(vehicle):
            self._vehicle.add(p)
        self._maybe_init_odometry(t_s)
        fe = odo = nav = None
        if frame is not None:
            self._last_frame_arrival = t_s
            fe = self.tracker.process(frame.image, frame.t_s, masked_rows=frame.masked_rows)
            R, h = self._attitude_at(frame.t_s)
            odo = self.odometry.update(frame.t_s, fe.inliers_px, fe.prev_inliers_px, R, h)
        xy, yaw, alt, age = self._estimate(t_s)

        events: list[str] = []
        if self.supervisor.state == FLYING and xy is not None:
            events += self.progress.update(xy)
        if self.supervisor.state == FLYING and fe is not None and xy is not None:
            v_goal = self.progress.goal_velocity_body(xy, yaw, self.controller)
            nav = self.navigator.step(fe.inliers_px, v_goal, frame.t_s)
            self._cmd_body = nav.v_cmd_body_mps.copy()
        frame_age = math.inf if self._last_frame_arrival is None else t_s - self._last_frame_arrival
        health = dict(health or {})
        dec = self.supervisor.update(SupervisorInputs(
            t_s=t_s, frame_age_s=frame_age, pose_age_s=age, position_xy_m=xy, altitude_m=alt,
            nav_status=nav.status if nav is not None else None, mission_complete=self.progress.complete,
            battery_v=health.get("battery_v")))
        events += dec.events
        if OPERATOR + "NEXT" in dec.events:
            events += self.progress.skip()

        if dec.state != FLYING:
            if dec.state == HOLD:
                self.navigator.reset()          # no stale filter state after a hold
            self._cmd_body = np.zeros(2)
        command = None if dec.motors_off else VelocityCommand(
            t_s, float(self._cmd_body[0]), float(self._cmd_body[1]), float(dec.z_target_m))

        pose_est = None
        if xy is not None:
            pose_est = Pose(t_s, np.array([xy[0], xy[1], alt if alt is not None else math.nan]), quat_from_yaw(yaw))
        if fe is not None:
            self._frames += 1
        rec = LoopRecord(
            frame_index=max(0, self._frames - 1), t_s=frame.t_s if frame is not None else t_s,
            image=frame.image if frame is not None else None, frontend=fe, nav=nav, pose_est=pose_est,
            pose_true=pose_true, waypoint_index=self.progress.index,
            n_waypoints=len(self.mission.waypoints_xy_m), waypoints_xy_m=self.mission.waypoints_xy_m,
            goal_distance_m=self.progress.distance_m(xy) if xy is not None else math.nan,
            supervisor_state=dec.state, events=tuple(events),
            tracked=bool(odo.tracked) if odo is not None else False, health=health,
            step_ms=(time.perf_counter() - w0) * 1e3, cmd_body_mps=self._cmd_body.copy(),
            command=command, odometry=odo, stalled=dec.stalled, t_step_s=t_s)
        # Observers see every processed frame, and frame-less steps only when something happened.
        if fe is not None or events:
            failed = self._notify(rec)
            if failed:
                rec = LoopRecord(**{**rec.__dict__, "events": rec.events + failed})
        return rec

    @property
    def finished(self) -> bool:
        """The flight is over: landed or aborted (motors off)."""
        return self.supervisor.state in (LANDED, ABORTED)


__all__ = ["ClosedLoop", "STATE_SOURCES", "TAKEOFF", "FLYING"]
