"""Batch simulation in simulated time: the one closed loop (`groundstation.loop`) against
simulated devices, as fast as the machine allows and deterministic for a seed.

Per physics step of `dt_s` (simulated time t):
  camera  `poll(t, state_at)` -> frames whose latency has elapsed (the renderer captures
          at 30 Hz from the true pose at the capture time, delivers ~150 ms later, stamped
          at delivery as a grab thread stamps them: the loop finds the exposure time from
          the configured latency, as in a real flight);
  mocap   `poll(t)` -> newest pose (new ones are handed to the loop);
  vehicle own attitude/height samples at `vehicle_rate_hz` (100 Hz: the rate the Crazyflie
          logs its state at; its IMU and height sensor), x and y left NaN so the visual
          odometry cannot peek at the truth; the loop interpolates between them;
  loop    `step(t, frame, ...)` for each delivered frame, or with no frame once a camera
          period has passed without one (so watchdogs see a dead camera);
  vehicle the record's command (hover setpoint; None = motors off), then `step(dt_s)`.
Pipelined (`SimSettings.pipeline`, `sim.pipeline`): nothing waits on a result before the loop
needs it: a frame is delivered ~150 ms (4-5 frames) after its capture, and the front end of frame
k+1 needs only the frames before it; so frame k+1 is rendered and processed while this thread
steps the physics and the rest of the loop for frame k.
- `process` (the default): the camera renders and detects the frame's corners in a child
  process and another tracks them (groundstation/sim_pipeline.py: forked, frames through
  shared memory), off this process's GIL. Where children cannot be had (no fork; a daemonic
  worker) it falls back to `thread`, saying so in `SimResult.pipeline_note`.
- `thread`: the camera renders on a worker thread and two more run the front end (one detects
  the frame's corners, the other tracks the previous frame's into it: `PipelinedTracker`);
  OpenCV releases the GIL, the Python parts contend for it.
- `off`: everything in line on this thread.
The results are bit-identical whatever the mode: every random draw and every front-end call
happens in the same order, one thread or process each. `SimResult.pipeline` says which ran.

A run ends when the supervisor leaves the air (mission complete -> LANDING, watchdog,
abort), at the first STALLED event when `stop_on_stall` (off by default: a stall can be a
hesitation the vehicle later escapes), or at the timeout.

Devices are handed in (this module imports no drivers): anything with the small protocols
below, e.g. `drivers.sim` objects built by `groundstation sim`.
"""
from __future__ import annotations

import logging
import math
import sys
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from groundstation.interfaces import Frame, Pose
from groundstation.loop import ClosedLoop
from groundstation.odometry import LOST, TRACKED
from groundstation.rotations import quat_from_matrix
from groundstation.records import LoopRecord
from groundstation.sim_pipeline import ProcessPipeline, process_unavailable
from groundstation.supervisor import AIRBORNE, FLYING, STALLED
from groundstation.timebuffer import PoseBuffer


class SimVehicleLike(Protocol):
    state: Any          # .t_s, .position_m (3,), .velocity_mps (3,), .R_world_from_body, .yaw_rad

    def command_hover(self, vx_body_mps: float, vy_body_mps: float, z_m: float,
                      yaw_rate_dps: float = 0.0) -> None: ...

    def motors_off(self) -> None: ...

    def step(self, dt_s: float) -> Any: ...


class SimCameraLike(Protocol):
    def poll(self, t_s: float, state_at: Callable[[float], tuple[np.ndarray, np.ndarray]]) -> Sequence[Frame]:
        """Capture every frame due by `t_s` (vehicle pose at a past time from `state_at`:
        t -> (R_world_from_body, position_m)); return the frames delivered by `t_s`, oldest first."""


class SimMocapLike(Protocol):
    def poll(self, t_s: float) -> Pose | None: ...


@dataclass(frozen=True)
class SimSettings:
    dt_s: float = 0.005                # ours
    timeout_s: float = 60.0            # simulated seconds
    vehicle_rate_hz: float = 100.0     # ours: 0 = every physics step
    height_noise_m: float = 0.005      # ours
    reach_tolerance_m: float = 0.5     # ours
    stop_on_stall: bool = False        # ours
    camera_period_s: float = 1 / 30    # a frame-less loop step after this long without a frame
    seed: int = 0
    pipeline: str = "process"          # ours: process | thread | off (same results; True = thread, False = off)


TRUE_HISTORY_S = 0.5      # the camera asks for the pose at capture times up to an exposure back
PIPELINE_MODES = ("process", "thread", "off")
log = logging.getLogger(__name__)


@dataclass
class SimResult:
    summary: dict
    rows: list[dict] = field(default_factory=list)      # one per loop step with a frame
    path_xy_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))   # true, per frame
    lost: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))       # per frame
    pipeline: str = "off"              # the pipeline mode that ran (module docstring)
    pipeline_note: str = ""            # why it is not the one asked for, if it is not
    cpu_s: dict = field(default_factory=dict)   # CPU time of the run: parent_s (all threads), render_s, frontend_s (children)


def pipeline_mode(value) -> str:
    """`sim.pipeline` as one of PIPELINE_MODES (the booleans of older configurations: True =
    thread, False = off; YAML reads a bare `off` as False)."""
    if isinstance(value, bool):
        return "thread" if value else "off"
    if value not in PIPELINE_MODES:
        raise ValueError(f"sim.pipeline: expected one of {', '.join(PIPELINE_MODES)}, got {value!r}")
    return value


def pose_of(state) -> Pose:
    """The vehicle's true pose as a Pose."""
    return Pose(state.t_s, np.asarray(state.position_m, float).copy(), quat_from_matrix(state.R_world_from_body))


class TruePose:
    """The vehicle's true pose, computed at most once per physics step (the attitude is not
    free to compute); callable as a mocap `true_pose_fn` (its time argument is ignored: the
    runner polls at every physics step, which is finer than the mocap period)."""

    def __init__(self, vehicle: SimVehicleLike):
        self.vehicle = vehicle
        self._t: float | None = None
        self.R = np.eye(3)
        self.pose: Pose | None = None

    def update(self) -> Pose:
        st = self.vehicle.state
        if st.t_s != self._t or self.pose is None:
            self._t = st.t_s
            self.R = np.asarray(st.R_world_from_body, float)
            self.pose = Pose(st.t_s, np.array(st.position_m, float), quat_from_matrix(self.R))
        return self.pose

    def __call__(self, _t_s: float | None = None) -> Pose:
        return self.update()


class PipelinedTracker:
    """Stands in for `loop.tracker` (a `vision.FeatureTracker`) during a pipelined run.

    `submit(frame)` (the camera's render worker calls it, in capture order) starts the frame's
    front end on two worker threads: one detects the frame's corners (`detect`, which needs
    only this frame), the other tracks the previous frame's corners into it and keeps the
    RANSAC inliers (`process`, handed the detection when it needs it), so detection and tracking
    of a frame overlap. `process(image, t_s)`, the loop's call, returns that frame's result,
    waiting only if the workers are not done yet. Each worker takes the frames in the order
    the loop will see them (the camera delivers first in, first out), so every call sees the
    tracker state of a sequential run. A frame that was never submitted is processed in line;
    an out-of-order call raises (it would give other results)."""

    def __init__(self, tracker):
        self.tracker = tracker
        self._detect = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sim-detect")
        self._track = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sim-frontend")
        self._jobs: deque = deque()
        self._lock = threading.Lock()

    def __getattr__(self, name):            # params, camera, detect, ... of the real tracker
        return getattr(self.tracker, name)

    def submit(self, frame: Frame) -> None:
        corners = self._detect.submit(self.tracker.detect, frame.image)
        fut = self._track.submit(self.tracker.process, frame.image, frame.t_s, None, corners.result)
        with self._lock:
            self._jobs.append((frame.image, frame.t_s, fut))

    def process(self, gray: np.ndarray, t_s: float, masked_rows: np.ndarray | None = None):
        with self._lock:
            job = self._jobs.popleft() if self._jobs else None
        if job is None:
            return self.tracker.process(gray, t_s, masked_rows)
        image, t_job, fut = job
        if image is not gray or t_job != t_s or masked_rows is not None:
            raise RuntimeError("PipelinedTracker: frames out of capture order")
        return fut.result()

    def reset(self) -> None:
        raise RuntimeError("PipelinedTracker: reset during a pipelined run")

    def close(self) -> None:
        self._track.shutdown(wait=True, cancel_futures=True)
        self._detect.shutdown(wait=True, cancel_futures=True)


PIPELINE_SWITCH_INTERVAL_S = 0.0005   # ours: a worker back from OpenCV waits at most this for the GIL


def timeout_for(straight_m: float, speed_mps: float, mission_timeout_s: float | None, cfg_timeout_s: float,
                base_s: float = 30.0, factor: float = 3.0) -> float:
    """Simulated-time limit [s]: the mission's, else the configuration's (`sim.timeout_s`), else
    `base_s` + `factor` x the nominal time of the straight path (`sim.timeout_base_s`, `_factor`)."""
    if mission_timeout_s:
        return float(mission_timeout_s)
    if cfg_timeout_s > 0:
        return float(cfg_timeout_s)
    return base_s + factor * straight_m / max(speed_mps, 1e-3)


def run_simulation(loop: ClosedLoop, vehicle: SimVehicleLike, camera: SimCameraLike,
                   mocap: SimMocapLike | None, settings: SimSettings, start_xy_m, *,
                   t0_s: float = 0.0, truth: TruePose | None = None) -> SimResult:
    """Fly `loop.mission` to the end (see the module docstring). Returns the summary and
    per-frame rows; the caller writes files."""
    wall0, cpu0 = time.perf_counter(), time.process_time()
    rng = np.random.default_rng(settings.seed + 7919)     # height-sensor noise, its own stream
    goal = loop.mission.waypoints_xy_m[-1]
    start = np.asarray(start_xy_m, float).reshape(2)
    pts = np.vstack([start, loop.mission.waypoints_xy_m])
    straight = float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))
    line_dir = (goal - start) / max(np.hypot(*(goal - start)), 1e-9)

    t = t0_s
    dt = settings.dt_s
    veh_period = 1.0 / settings.vehicle_rate_hz if settings.vehicle_rate_hz > 0 else 0.0
    next_veh = t
    last_step = -math.inf
    last_mocap_t = -math.inf
    pending_mocap: list[Pose] = []
    pending_veh: list[Pose] = []
    path_len = 0.0
    prev_x, prev_y = np.asarray(vehicle.state.position_m[:2], float).tolist()
    rows: list[dict] = []
    path: list[np.ndarray] = []
    lost: list[bool] = []
    frames_flying = tracked_flying = 0
    first_lost_progress = None
    stalls = 0
    end_reason = "timeout"
    last_rec: LoopRecord | None = None
    n_frames = 0
    event_counts: dict[str, int] = {}
    first_stall_xy = None

    def handle(rec: LoopRecord) -> None:
        nonlocal frames_flying, tracked_flying, first_lost_progress, stalls, last_rec, n_frames, first_stall_xy
        last_rec = rec
        for ev in rec.events:
            event_counts[ev] = event_counts.get(ev, 0) + 1
        if STALLED in rec.events:
            stalls += 1
            if first_stall_xy is None:
                first_stall_xy = [float(v) for v in vehicle.state.position_m[:2]]
        cmd = rec.command
        if cmd is None:
            vehicle.motors_off()
        else:
            vehicle.command_hover(cmd.vx_body_mps, cmd.vy_body_mps, cmd.z_m, cmd.yaw_rate_dps)
        if rec.frontend is None:
            return
        n_frames += 1
        st = vehicle.state
        xy = np.asarray(st.position_m[:2], float)
        odo = rec.odometry
        in_flight = rec.supervisor_state == FLYING
        is_lost = odo is not None and odo.status == LOST
        if in_flight and odo is not None and odo.status in (TRACKED, LOST):
            frames_flying += 1
            tracked_flying += odo.status == TRACKED
            if is_lost and first_lost_progress is None:
                first_lost_progress = float((xy - start) @ line_dir) / max(straight, 1e-9)
        path.append(xy.copy())
        lost.append(bool(is_lost and in_flight))
        est = rec.pose_est.position_m if rec.pose_est is not None else np.full(3, np.nan)
        vo = odo.position_xy_m if odo is not None else np.full(2, np.nan)
        rows.append({
            "t_s": round(rec.t_step_s, 4), "frame_t_s": round(rec.t_s, 4),
            "x_true_m": xy[0], "y_true_m": xy[1], "z_true_m": float(st.position_m[2]),
            "x_est_m": est[0], "y_est_m": est[1], "x_vo_m": vo[0], "y_vo_m": vo[1],
            "vo_status": odo.status if odo is not None else "", "tracked": int(bool(odo and odo.tracked)),
            "n_inliers": rec.frontend.n_inliers, "lam": rec.nav.lam if rec.nav is not None else math.nan,
            "nav_status": rec.nav.status if rec.nav is not None else "", "state": rec.supervisor_state,
            "waypoint": rec.waypoint_index, "cmd_vx_mps": float(rec.cmd_body_mps[0]),
            "cmd_vy_mps": float(rec.cmd_body_mps[1]), "events": " ".join(rec.events)})

    timeout = t0_s + settings.timeout_s
    history = PoseBuffer(TRUE_HISTORY_S)          # the true pose, for captures between physics steps
    truth = truth or TruePose(vehicle)
    tracker = loop.tracker
    piped = procs = None
    mode, used, note = pipeline_mode(settings.pipeline), "off", ""
    if mode == "process" and hasattr(camera, "start_process_pipeline"):
        note = process_unavailable() or ""
        if note:
            note = f"process pipeline unavailable ({note}): threads"
            log.info("simulation: %s", note)
            mode = "thread"
        else:
            procs = ProcessPipeline(tracker, camera.frame_nbytes)
            try:
                camera.start_process_pipeline(procs)
            except BaseException:
                procs.close()
                raise
            loop.tracker, used = procs.tracker_proxy, "process"
    if mode == "thread" and hasattr(camera, "start_pipeline"):
        piped = PipelinedTracker(tracker)
        switch = sys.getswitchinterval()
        sys.setswitchinterval(min(switch, PIPELINE_SWITCH_INTERVAL_S))
        loop.tracker, used = piped, "thread"
        camera.start_pipeline(piped.submit)
    try:
        while True:
            st = vehicle.state
            true_pose = truth.update()
            history.add(true_pose)
            frames = camera.poll(t, history.attitude_position_at)
            if mocap is not None:
                m = mocap.poll(t)
                if m is not None and m.t_s > last_mocap_t:
                    last_mocap_t = m.t_s
                    pending_mocap.append(m)
            if t + 1e-12 >= next_veh:
                z = float(st.position_m[2]) + float(rng.normal(0.0, settings.height_noise_m))
                pending_veh.append(Pose(t, np.array([math.nan, math.nan, z]), true_pose.quat_xyzw))
                next_veh += veh_period
            for frame in frames:
                handle(loop.step(t, frame, pending_mocap, pending_veh, pose_true=true_pose))
                pending_mocap, pending_veh = [], []
                last_step = t
            if not frames and t - last_step >= settings.camera_period_s - 1e-9:
                handle(loop.step(t, None, pending_mocap, pending_veh, pose_true=true_pose))
                pending_mocap, pending_veh = [], []
                last_step = t
            if last_rec is not None:
                if last_rec.supervisor_state not in AIRBORNE:
                    end_reason = loop.supervisor.reason or last_rec.supervisor_state.lower()
                    break
                if settings.stop_on_stall and stalls:
                    end_reason = "stalled"
                    break
            if t >= timeout:
                break
            vehicle.step(dt)
            t += dt
            x, y = np.asarray(vehicle.state.position_m[:2], float).tolist()   # floats: every physics step
            path_len += float(np.hypot(x - prev_x, y - prev_y))
            prev_x, prev_y = x, y
    finally:
        if procs is not None:
            try:
                # The run is over: the captures still in flight (never delivered) are dropped,
                # not rendered and tracked; the camera, like the tracker, is not continued.
                camera.stop_pipeline(abort=True)
            finally:
                procs.close()
                loop.tracker = tracker      # it saw no frame here: the state stayed in the child
        if piped is not None:
            camera.stop_pipeline()
            piped.close()
            loop.tracker = tracker
            sys.setswitchinterval(switch)

    cpu = {"parent_s": time.process_time() - cpu0, **(procs.children_cpu_s if procs is not None else {})}
    st = vehicle.state
    true_xy = np.asarray(st.position_m[:2], float)
    odo = loop.odometry.last
    vo_xy = loop.odometry.predict(t) if odo is not None else np.full(2, np.nan)
    est = last_rec.pose_est.position_m[:2] if last_rec is not None and last_rec.pose_est is not None else np.full(2, np.nan)
    final_goal = float(np.hypot(*(true_xy - goal)))
    complete = loop.progress.complete
    wall = time.perf_counter() - wall0
    sim_time = t - t0_s
    summary = {
        "reached_goal": bool(complete and final_goal <= settings.reach_tolerance_m),
        "mission_complete": bool(complete),
        "end_reason": end_reason,
        "final_state": last_rec.supervisor_state if last_rec is not None else "",
        "path_length_m": path_len,
        "straight_length_m": straight,
        "path_overhead_frac": path_len / straight - 1.0 if straight > 0 else math.nan,
        "tracked_fraction": tracked_flying / frames_flying if frames_flying else 0.0,
        "first_lost_progress": first_lost_progress,
        "frames": n_frames,
        "sim_time_s": sim_time,
        "wall_time_s": wall,
        "realtime_factor": sim_time / wall if wall > 0 else math.inf,
        "final_goal_distance_m": final_goal,
        "final_estimate_error_m": float(np.hypot(*(vo_xy - true_xy))),
        "final_control_error_m": float(np.hypot(*(est - true_xy))),
        "stalled": bool(stalls),
        "first_stall_xy_m": first_stall_xy,
        "events": event_counts,
        "state_source": loop.state_source,
        "seed": settings.seed,
    }
    return SimResult(summary, rows, np.array(path).reshape(-1, 2), np.array(lost, bool), used, note, cpu)


NUMERIC_KEYS = ("path_length_m", "straight_length_m", "path_overhead_frac", "tracked_fraction", "frames",
                "sim_time_s", "wall_time_s", "realtime_factor", "final_goal_distance_m",
                "final_estimate_error_m", "final_control_error_m")


def aggregate(summaries: list[dict]) -> dict:
    """`trials`, and `mean`/`std` of every number (booleans as rates) over them."""
    mean, std = {}, {}
    for key in NUMERIC_KEYS + ("reached_goal", "mission_complete", "stalled"):
        vals = np.array([float(s[key]) for s in summaries if s.get(key) is not None], float)
        vals = vals[np.isfinite(vals)]
        mean[key] = float(vals.mean()) if len(vals) else math.nan
        std[key] = float(vals.std()) if len(vals) else math.nan
    out = {"trials": summaries, "mean": mean, "std": std}
    # The headline flags of a multi-trial run: all trials must have done it.
    out["reached_goal"] = all(s["reached_goal"] for s in summaries)
    for key in NUMERIC_KEYS:
        out[key] = mean[key]
    return out
