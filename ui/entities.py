"""Names of what the viewer shows: the Rerun entity paths and the named scalar series.

The entity tree mirrors the transform tree: the camera hangs under the drone, which hangs in
the world, so the image overlays (features, field, zones, velocities) sit under the camera and
are drawn in its pixel frame. Tests, `ui/blueprint.py` and tools read recordings by these
names. Holds names (facts) only: no geometry (`ui/overlays.py`), no `rr.log` (`ui/rerun_logger.py`).
"""
from __future__ import annotations

WORLD = "world"
FLOOR = "world/floor"
WAYPOINTS = "world/waypoints"
TRAJECTORY = "world/trajectory"
ESTIMATE = "world/estimate"
TEXTURE_MAP = "world/texture_map"      # the planner's map of the floor: textured / plain cells (issue 11)
PLAN = "world/plan"                    # the planner's route, aim point and stall marks
PLAN_ROUTE = f"{PLAN}/route"
PLAN_AIM = f"{PLAN}/aim"
DRONE = "world/drone"
DRONE_BODY = f"{DRONE}/body"
CMD_VEL = f"{DRONE}/cmd_vel"
CAMERA = f"{DRONE}/camera"
IMAGE = f"{CAMERA}/image"
FEATURES = f"{CAMERA}/features"
OUTLIERS = f"{CAMERA}/outliers"
CHARGE = f"{CAMERA}/charge"
FIELD = f"{CAMERA}/field"
ZONES = f"{CAMERA}/zones"
VELOCITY = f"{CAMERA}/velocity"      # one Arrows2D: v_g, v_f, v (VELOCITY_ARROWS order) at p_c
VELOCITY_ARROWS = ("goal", "feature", "cmd")
OVERLAY = f"{CAMERA}/overlay"
SEGMENT = f"{OVERLAY}/segment"
CIRCLES = f"{OVERLAY}/circles"
LOG = "log"
METRICS = "metrics"
LATENCY = f"{METRICS}/latency_ms"    # one Scalars: a series per stage, in the order they first came

# Scalars with a fixed name under METRICS: key -> (line colour, label). Health keys add
# `metrics/<key>` as they appear; latency stages are series of the one LATENCY entity.
SERIES = {
    "lambda": ((230, 160, 40), "λ"),
    "inliers": ((80, 160, 255), "inliers N_f"),
    "tracked": ((60, 200, 90), "tracked"),
    "goal_distance_m": ((200, 200, 200), "distance to waypoint [m]"),
    "battery_v": ((240, 200, 40), "battery [V]"),
    "link_quality": ((120, 200, 255), "link quality [%]"),
    "mocap_hz": ((200, 120, 255), "mocap [Hz]"),
    "frame_hz": ((255, 120, 120), "frames [Hz]"),
    "viz_dropped": ((255, 80, 80), "viz records dropped"),
}
HEALTH_SERIES = {"battery_v", "link_quality", "mocap_hz", "frame_hz"}


def metric(key: str) -> str:
    """The entity path of the scalar series `key` (a name already safe as one path part)."""
    return f"{METRICS}/{key}"


def metric_name(key: str) -> str:
    """A health key or latency stage as one entity-path part: letters, digits, `_` and `-`."""
    return "".join(ch if ch.isalnum() or ch in "_-" else "_" for ch in str(key)) or "unnamed"
