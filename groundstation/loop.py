"""THE closed-loop step (DESIGN.md "One loop, two clocks"): frame + poses in, setpoint out.

`ClosedLoop.step(t_s, frame, mocap, vehicle, health)` is called by whoever owns the clock:
the batch simulator in simulated time, `groundstation fly` in real time. Per call:

1. ingest the newest motion-capture poses and the vehicle's own attitude/height samples;
2. if a frame came: front end (detect, track, RANSAC inliers) and planar visual odometry
   at the frame's EXPOSURE time, `frame.t_s - camera.latency_ms` (a frame is stamped when it
   was grabbed, as a grab thread does; the analog chain delivers it ~150 ms after the
   exposure, DESIGN.md "Time"), de-jittered on the camera's frame grid
   (`groundstation.frameclock.FrameClock`, from `frame.seq`), with the attitude and height
   interpolated there from the vehicle's own samples (slerp, linear: `timebuffer.PoseBuffer`)
   and, for dead reckoning, the vehicle's samples since the previous frame. A frame exposed
   before the first attitude sample (a loop started in flight) only starts the chain. After a frame gap longer than
   `odometry.max_gap_s` the odometry restarts from mocap when the controller flies on mocap
   (the odometry is only the measure of tracking then); on `vo` it dead-reckons the gap;
3. the state estimate the position controller uses: mocap, or the odometry (`state="vo"`,
   the paper's simulation setting), extrapolated from the frame's exposure time to now;
4. FLYING and a frame: mission controller -> v_g (body) -> Navigator -> v (body); with
   `navigation.planner: texture` the texture map learns the frame (step 2's projection, at the
   exposure time) and the planner's sub-goal is the point v_g aims at (groundstation/planner.py);
   `off` is the paper's method, computed exactly as without a planner;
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
from dataclasses import replace
from typing import Iterable, Sequence

import numpy as np

from groundstation.camera_model import CameraModel
from groundstation.frameclock import FrameClock
from groundstation.interfaces import Frame, Pose, VelocityCommand
from groundstation.mission import ControllerParams, Mission, MissionProgress, goal_velocity_world
from groundstation.navigator import Navigator
from groundstation.odometry import PlanarOdometry
from groundstation.planner import OFF, Planner, PlannerParams
from groundstation.records import LoopRecord, StepObserver
from groundstation.rotations import quat_from_yaw
from groundstation.supervisor import (FLYING, HOLD, LANDED, ABORTED, TAKEOFF, OPERATOR, Supervisor,
                                      SupervisorInputs, SupervisorParams)
from groundstation.texture_map import TextureMap, TextureMapParams, map_extent
from groundstation.timebuffer import PoseBuffer
from groundstation.vision import FeatureTracker

STATE_SOURCES = ("mocap", "vo")
ATTITUDE_GRACE_S = 0.02  # an exposure this much before the first attitude sample still uses it
OBSERVER_FAILED = "OBSERVER_FAILED"
POSE_HORIZON_S = 15.0    # poses kept: > the ~150 ms image latency, and the longest frame gap the
#                          odometry dead-reckons through (a dead camera holds, then lands after
#                          supervisor.hold_timeout_s, 10 s): ~1500 samples at 100 Hz


class _Attitudes:
    """The (t_s, R_world_from_body) of `poses`, as `PlanarOdometry.update` takes them, each
    matrix made only when iterated: the odometry reads them only to dead-reckon (lost)."""
    __slots__ = ("_poses",)

    def __init__(self, poses: Sequence[Pose]):
        self._poses = poses

    def __len__(self) -> int:
        return len(self._poses)

    def __iter__(self):
        return ((p.t_s, p.R_world_from_body) for p in self._poses)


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
                 initial_xy_m: np.ndarray | None = None, camera_latency_s: float = 0.0,
                 planner: tuple[TextureMapParams, PlannerParams] | None = None):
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
        if not 0.0 <= camera_latency_s < POSE_HORIZON_S:
            raise ValueError(f"camera_latency_s: expected 0 <= latency < {POSE_HORIZON_S} s, got {camera_latency_s}")
        self.camera_latency_s = float(camera_latency_s)    # grab -> exposure (camera.latency_ms)
        self.frame_clock = FrameClock(self.camera_latency_s)
        self._mocap = PoseBuffer(POSE_HORIZON_S)
        self._vehicle = PoseBuffer(POSE_HORIZON_S)
        self._frames = 0
        self._last_frame_arrival: float | None = None
        self._cmd_body = np.zeros(2)
        # The planner above the field (None: the paper's method). Its map is built at the first
        # frame with a position, when the extent (start and waypoints) is known.
        self._planner_params = planner
        self.texture_map: TextureMap | None = None
        self.planner: Planner | None = None
        self._plan = None

    @staticmethod
    def from_config(cfg: dict, camera: CameraModel, mission: Mission, *, state: str = "mocap",
                    observers: Iterable[StepObserver] = (), initial_xy_m=None, seed: int = 0,
                    start_state: str = TAKEOFF, geofence_m=None) -> "ClosedLoop":
        sup = Supervisor(SupervisorParams.from_config(cfg), mission.altitude_m,
                         geofence_m if geofence_m is not None else mission.geofence_m, start_state)
        planner = None
        if cfg["navigation"]["planner"] != OFF:
            planner = (TextureMapParams.from_config(cfg), PlannerParams.from_config(cfg))
        return ClosedLoop(camera, mission, FeatureTracker.from_config(cfg, camera),
                          Navigator.from_config(cfg, camera), PlanarOdometry.from_config(cfg, camera, seed),
                          sup, ControllerParams.from_config(cfg), state=state, observers=observers,
                          initial_xy_m=initial_xy_m, camera_latency_s=cfg["camera"]["latency_ms"] / 1e3,
                          planner=planner)

    # ---- operator --------------------------------------------------------------------------
    def request(self, cmd: str) -> None:
        """abort | hold | resume | next | kill (thread-safe)."""
        self.supervisor.request(cmd)

    def close(self) -> None:
        """Close the observers and stop the tracker's detection worker (`frontend.overlap`)."""
        for obs in self.observers:
            try:
                obs.close()
            except Exception:      # a viewer failing at exit must not hide the flight's result
                pass
        self.tracker.close()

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

    def _odometry_update(self, t_exp: float, fe):
        """The odometry on the frame exposed at `t_exp` (module docstring, step 2): (its result,
        the attitude and height at `t_exp` it used)."""
        odo = self.odometry
        last = odo.last
        t_prev = last.t_s if last is not None else None
        if (t_prev is not None and t_exp - t_prev > odo.params.max_gap_s and self.state_source == "mocap"
                and self._mocap.latest is not None):
            m = self._mocap.at(t_exp)
            odo.reset(m.position_m[:2], t_exp)       # a gap: restart where mocap saw the vehicle
            t_prev = None
        buf = self._vehicle if len(self._vehicle) else self._mocap
        span = buf.span
        if span is not None and t_exp < span[0] - ATTITUDE_GRACE_S:
            # exposed before the first attitude sample (a loop started in flight): the attitude
            # there is unknown, so this frame only starts the chain
            odo.unchain()
            t_prev = None
        R, h = self._attitude_at(t_exp)
        attitudes = None
        if t_prev is not None:
            attitudes = _Attitudes(buf.between(t_prev, t_exp))
        return odo.update(t_exp, fe.inliers_px, fe.prev_inliers_px, R, h, attitudes), R, h

    def _maybe_init_odometry(self, t_s: float) -> None:
        if self.odometry.initialised:
            return
        if self._initial_xy is not None:
            self.odometry.reset(self._initial_xy, t_s)
        elif self._mocap.latest is not None:
            self.odometry.reset(self._mocap.latest.position_m[:2], self._mocap.latest.t_s)

    def _learn_floor(self, t_exp_s: float, fe, R: np.ndarray, h: float, odo) -> float:
        """The texture map learns this frame: the position at its exposure time (mocap, or the
        odometry's) with the attitude and height the odometry used. Returns the time [ms]."""
        w0 = time.perf_counter()
        if self.state_source == "mocap":
            xy = self._mocap.position_at(t_exp_s)             # (the attitude is not needed)
            xy = None if xy is None else xy[:2]
        else:
            xy = odo.position_xy_m if odo is not None and self.odometry.initialised else None
        if xy is None or not (math.isfinite(xy[0]) and math.isfinite(xy[1])):
            return math.nan
        if self.texture_map is None:
            map_params, plan_params = self._planner_params
            fence = self.supervisor.geofence_m
            self.texture_map = TextureMap(map_params, map_extent(xy, self.mission.waypoints_xy_m,
                                                                 map_params.margin_m, fence))
            self.planner = Planner(plan_params, self.texture_map)
        self.texture_map.update(self.camera, xy, R, h, fe.inliers_px, fe.outliers_px)
        return (time.perf_counter() - w0) * 1e3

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
        fe = odo = nav = plan = None
        map_ms = math.nan
        if frame is not None:
            self._last_frame_arrival = t_s
            fe = self.tracker.process(frame.image, frame.t_s, masked_rows=frame.masked_rows)
            t_exp = self.frame_clock.exposure(frame.t_s, frame.seq)
            odo, R, h = self._odometry_update(t_exp, fe)
            if self._planner_params is not None:
                map_ms = self._learn_floor(t_exp, fe, R, h, odo)
        xy, yaw, alt, age = self._estimate(t_s)

        events: list[str] = []
        if self.supervisor.state == FLYING and xy is not None:
            events += self.progress.update(xy)
        if self.supervisor.state == FLYING and fe is not None and xy is not None:
            aim = lam = None
            if self.planner is not None and not self.progress.complete:
                wp = self.progress.active_waypoint_xy_m
                asked = float(np.hypot(*goal_velocity_world(xy, wp, self.mission.speed_mps, self.controller)))
                plan, plan_events = self.planner.step(frame.t_s, xy, wp, self.progress.index, asked)
                events += plan_events
                aim, lam = plan.aim_xy_m, plan.lam
            v_goal = self.progress.goal_velocity_body(xy, yaw, self.controller, aim_xy_m=aim)
            nav = self.navigator.step(fe.inliers_px, v_goal, frame.t_s, lam=lam)
            self._cmd_body = nav.v_cmd_body_mps.copy()
        if self.planner is not None and fe is not None:
            plan = plan or self.planner.idle_record()
            plan = replace(plan, map_ms=map_ms)
            self._plan = plan
        frame_age = math.inf if self._last_frame_arrival is None else t_s - self._last_frame_arrival
        health = dict(health or {})
        dec = self.supervisor.update(SupervisorInputs(
            t_s=t_s, frame_age_s=frame_age, pose_age_s=age, position_xy_m=xy, altitude_m=alt,
            nav_status=nav.status if nav is not None else None, mission_complete=self.progress.complete,
            battery_v=health.get("battery_v")))
        events += dec.events
        if dec.replan and self.planner is not None and xy is not None:
            self.planner.stalled(xy, self._plan.aim_xy_m if self._plan is not None else None)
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
            command=command, odometry=odo, stalled=dec.stalled, t_step_s=t_s, plan=plan)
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
