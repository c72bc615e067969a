"""Plain records that the closed loop hands out each camera frame (to logs, viewer, console).

Append-only: add fields with defaults at the end, never rename, so every consumer keeps working.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from groundstation.interfaces import Pose, VelocityCommand
from groundstation.navigator import StepRecord
from groundstation.odometry import OdometryResult
from groundstation.planner import PlanRecord
from groundstation.vision import FrontendResult


@dataclass(frozen=True)
class LoopRecord:
    frame_index: int                       # camera frames processed so far (0-based)
    t_s: float                             # the frame's grab time [s]
    image: np.ndarray | None               # the frame as processed (grey or BGR), for the viewer
    frontend: FrontendResult | None        # None when the frame was rejected or absent
    nav: StepRecord | None                 # None when no navigation step ran
    pose_est: Pose | None                  # the pose the position controller used (mocap or VO)
    pose_true: Pose | None = None          # ground truth (simulation only)
    waypoint_index: int = 0                # active waypoint, 0-based
    n_waypoints: int = 0
    waypoints_xy_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))   # {W}
    goal_distance_m: float = float("nan")  # estimated distance to the active waypoint
    supervisor_state: str = ""             # e.g. TAKEOFF, FLYING, HOLD, LANDING, LANDED, ABORTED
    events: tuple[str, ...] = ()           # supervisor events / warnings raised this step
    tracked: bool = True                   # visual localization tracked this frame
    health: dict = field(default_factory=dict)   # battery_v, link_quality, mocap_hz, frame_hz, ...
    step_ms: float = float("nan")          # wall time of the whole control step [ms]
    cmd_body_mps: np.ndarray = field(default_factory=lambda: np.zeros(2))  # what was sent, {B}
    # appended by issue 3 (loop, odometry, supervisor)
    command: VelocityCommand | None = None  # the setpoint to stream; None = stop (landed, killed)
    odometry: OdometryResult | None = None  # visual odometry this frame (None without a frame)
    stalled: bool = False                  # the supervisor sees a local-minimum stall now
    t_step_s: float = float("nan")         # loop clock at this step [s] (t_s is the frame's grab time)
    # appended by issue 11 (texture map and planner)
    plan: PlanRecord | None = None         # route, aim, blind crossing, texture map (None: planner off)


class StepObserver(Protocol):
    """Something that watches the loop (viewer, console, log writer). Must never block."""

    def observe(self, rec: LoopRecord) -> None: ...

    def close(self) -> None: ...
