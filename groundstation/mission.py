"""Missions (declarative YAML) and the position controller that turns them into goal velocities.

A mission file:

    name: crossing
    altitude_m: 1.0            # hover height [m]
    speed_mps: 0.4             # cruise speed [m/s]
    arrival_radius_m: 0.15     # a waypoint is reached within this distance [m] (paper: 0.15)
    waypoints:                 # {W} x, y [m], flown in order
      - [12.5, 4.0]
    geofence: [0, 0, 14, 8]    # optional: xmin, ymin, xmax, ymax {W} [m]
    timeout_s: 120             # optional: simulated runs end here

The controller gives the goal velocity v_g of the paper: toward the active waypoint at the
cruise speed, slowing linearly inside `slow_radius_m` so the vehicle settles on it, in the body
frame (x forward, y left) for the navigator.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundstation.config import ConfigError, load_yaml_file, quote
from groundstation.rotations import rot_z

ARRIVED = "ARRIVED"                # a waypoint was reached this step
MISSION_COMPLETE = "MISSION_COMPLETE"


@dataclass(frozen=True)
class Mission:
    name: str
    altitude_m: float
    speed_mps: float
    arrival_radius_m: float
    waypoints_xy_m: np.ndarray               # (N, 2) {W}
    geofence_m: tuple[float, float, float, float] | None = None   # xmin, ymin, xmax, ymax {W}
    timeout_s: float | None = None


def _number(path: Path, data: dict, key: str, lo: float, hi: float, required: bool = True) -> float | None:
    if key not in data:
        if required:
            raise ConfigError(f"{path}: {key}: missing (expected a number in [{lo}, {hi}])")
        return None
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        raise ConfigError(f"{path}: {key}: expected a number in [{lo}, {hi}], got {quote(v)}")
    return float(v)


def _xy_list(path: Path, key: str, value, length: int | None) -> np.ndarray:
    ok = isinstance(value, list) and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in value)
    if not ok or (length is not None and len(value) != length):
        want = f"a list of {length} numbers" if length else "a list of numbers"
        raise ConfigError(f"{path}: {key}: expected {want}, got {quote(value)}")
    return np.array(value, np.float64)


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file; every problem is one ConfigError line naming the key."""
    path = Path(path)
    data = load_yaml_file(path, "mission file")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping with name, altitude_m, speed_mps, "
                          f"arrival_radius_m, waypoints")
    known = {"name", "altitude_m", "speed_mps", "arrival_radius_m", "waypoints", "geofence", "timeout_s"}
    for key in data:
        if key not in known:
            raise ConfigError(f"{path}: {quote(str(key), 60, repr_=False)}: unknown key (expected one of: {', '.join(sorted(known))})")
    name = data.get("name", path.stem)
    if not isinstance(name, str):
        raise ConfigError(f"{path}: name: expected a string, got {quote(name)}")
    wps = data.get("waypoints")
    if not isinstance(wps, list) or not wps:
        raise ConfigError(f"{path}: waypoints: expected a non-empty list of [x, y] pairs")
    waypoints = np.array([_xy_list(path, f"waypoints[{i}]", w, 2) for i, w in enumerate(wps)])
    fence = None
    if data.get("geofence") is not None:
        f = _xy_list(path, "geofence", data["geofence"], 4)
        if not (f[0] < f[2] and f[1] < f[3]):
            raise ConfigError(f"{path}: geofence: expected [xmin, ymin, xmax, ymax] with min < max, got {f.tolist()}")
        fence = tuple(float(x) for x in f)
    return Mission(name=name,
                   altitude_m=_number(path, data, "altitude_m", 0.1, 5.0),
                   speed_mps=_number(path, data, "speed_mps", 0.01, 2.0),
                   arrival_radius_m=_number(path, data, "arrival_radius_m", 0.01, 5.0),
                   waypoints_xy_m=waypoints, geofence_m=fence,
                   timeout_s=_number(path, data, "timeout_s", 1.0, 1e5, required=False))


def check_start(start_xy_m, mission: Mission, *, floor_extent_m: tuple[float, float, float, float] | None = None,
                geofence_margin_m: float = 0.0, source: str = "start") -> None:
    """Refuse a start pose the supervisor would end the run at (ConfigError, one line): off the
    floor (`floor_extent_m` = x_min, x_max, y_min, y_max, as World.extent_m), or outside the
    geofence the run flies in (the mission's, else the floor's) shrunk by `geofence_margin_m`,
    exactly as groundstation/supervisor.py tests it. `source` names where the start came from."""
    x, y = (float(v) for v in np.asarray(start_xy_m, np.float64).reshape(-1)[:2])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ConfigError(f"{source}: expected a finite start position, got [{x}, {y}]")
    if floor_extent_m is not None:
        x0, x1, y0, y1 = floor_extent_m
        if not (x0 <= x <= x1 and y0 <= y <= y1):
            raise ConfigError(f"{source}: [{x:g}, {y:g}] is off the floor (x {x0:g}..{x1:g}, "
                              f"y {y0:g}..{y1:g})")
    fence = mission.geofence_m
    named = "the mission's geofence"
    if fence is None and floor_extent_m is not None:
        fx0, fx1, fy0, fy1 = floor_extent_m
        fence, named = (fx0, fy0, fx1, fy1), "the geofence (the floor's extent)"
    if fence is None:
        return
    m = geofence_margin_m
    g0, h0, g1, h1 = fence
    if not (g0 + m <= x <= g1 - m and h0 + m <= y <= h1 - m):
        margin = f" less the margin {m:g} m" if m else ""
        raise ConfigError(f"{source}: [{x:g}, {y:g}] is outside {named} [{g0:g}, {h0:g}, {g1:g}, {h1:g}]"
                          f"{margin}: the run would end at once")


# ---- position controller ----------------------------------------------------------------------
@dataclass(frozen=True)
class ControllerParams:
    slow_radius_m: float = 0.5      # ours: speed ramps down linearly inside this distance
    min_speed_mps: float = 0.05     # ours: floor on the ramp so arrival is reached in finite time

    @staticmethod
    def from_config(cfg: dict) -> "ControllerParams":
        return ControllerParams(**cfg["controller"])


def goal_velocity_world(position_xy_m, waypoint_xy_m, speed_mps: float, params: ControllerParams,
                        aim_xy_m=None) -> np.ndarray:
    """v_g in {W} (2,) [m/s]: toward the waypoint at `speed_mps`, scaled by d / slow_radius
    inside the slow-down radius (never below min_speed_mps), zero exactly at the waypoint.
    With `aim_xy_m` (a planner's sub-goal) v_g points at it instead, its speed still set by
    the distance to the waypoint."""
    # element by element on Python floats (every frame): numpy's arithmetic on the 2-vectors
    px, py = np.asarray(position_xy_m, np.float64).reshape(2).tolist()
    wx, wy = np.asarray(waypoint_xy_m, np.float64).reshape(2).tolist()
    dx, dy = wx - px, wy - py
    d = float(np.hypot(dx, dy))
    if d < 1e-9:
        return np.zeros(2)
    scale = min(1.0, d / params.slow_radius_m) if params.slow_radius_m > 0 else 1.0
    speed = max(speed_mps * scale, min(params.min_speed_mps, speed_mps))
    if aim_xy_m is not None:
        ax, ay = np.asarray(aim_xy_m, np.float64).reshape(2).tolist()
        ax, ay = ax - px, ay - py
        a = float(np.hypot(ax, ay))
        if a >= 1e-9:
            return np.array([ax / a * speed, ay / a * speed])
    return np.array([dx / d * speed, dy / d * speed])


def world_to_body_xy(v_world_xy, yaw_rad: float) -> np.ndarray:
    """Rotate a horizontal vector from {W} into {B} (x forward, y left) at heading `yaw_rad`."""
    return rot_z(-yaw_rad)[:2, :2] @ np.asarray(v_world_xy, np.float64).reshape(-1)[:2]


class MissionProgress:
    """Which waypoint is active; `update(position)` advances on arrival, `skip()` on request."""

    def __init__(self, mission: Mission):
        self.mission = mission
        self.index = 0
        self.complete = False

    @property
    def active_waypoint_xy_m(self) -> np.ndarray:
        return self.mission.waypoints_xy_m[min(self.index, len(self.mission.waypoints_xy_m) - 1)]

    def distance_m(self, position_xy_m) -> float:
        wx, wy = self.active_waypoint_xy_m.tolist()              # Python floats, the same values
        px, py = np.asarray(position_xy_m, np.float64).reshape(2).tolist()
        return float(np.hypot(wx - px, wy - py))

    def skip(self) -> tuple[str, ...]:
        """Operator 'next': make the following waypoint active (completes after the last)."""
        return self._advance()

    def _advance(self) -> tuple[str, ...]:
        if self.complete:
            return ()
        if self.index + 1 >= len(self.mission.waypoints_xy_m):
            self.complete = True
            return (MISSION_COMPLETE,)
        self.index += 1
        return ()

    def update(self, position_xy_m) -> tuple[str, ...]:
        """Events of this step: ARRIVED (a waypoint within arrival radius) and MISSION_COMPLETE."""
        if self.complete or self.distance_m(position_xy_m) > self.mission.arrival_radius_m:
            return ()
        return (ARRIVED,) + self._advance()

    def goal_velocity_body(self, position_xy_m, yaw_rad: float, params: ControllerParams,
                           aim_xy_m=None) -> np.ndarray:
        """v_g in {B} (2,) [m/s] toward the active waypoint (or a planner's sub-goal
        `aim_xy_m` on the way to it); zero once the mission is complete."""
        if self.complete:
            return np.zeros(2)
        v_w = goal_velocity_world(position_xy_m, self.active_waypoint_xy_m, self.mission.speed_mps, params, aim_xy_m)
        return world_to_body_xy(v_w, yaw_rad)


def straight_length_m(start_xy_m, mission: Mission) -> float:
    """Length [m] of the polyline start -> waypoints (the path passive flight would take)."""
    pts = np.vstack([np.asarray(start_xy_m, np.float64).reshape(1, 2), mission.waypoints_xy_m])
    return float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))
