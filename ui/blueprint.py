"""The default Rerun layout, for one 1920x1080 screen: the paper's Fig. 5 as a live view.

    +-------------------+-------------------+--------------+
    | camera + charges  | field map + zones |  λ, tracked  |
    | v_g, v_f, v, θ̂_cs |  (Fig. 5c)        |  inliers     |
    +-------------------+-------------------+  latency     |
    | charge map        | 3D arena: floor,  |  health      |
    |  (Fig. 5b)        | path, waypoints,  |  log         |
    |                   | texture map, plan |              |
    |                   | [tab: planner]    |              |
    +-------------------+-------------------+--------------+

The arena shows the planner's texture map (see-through cells) and route over the floor
picture; its second tab, "planner", shows them alone from above (issue 11).

Declared once beside the set-up (`ui/observer.py`) and sent with the recording; the entity
paths it shows come from `ui/entities.py`.
"""
from __future__ import annotations

from ui import entities as E


def arena_eye(lo_xy_m, hi_xy_m):
    """A 3D eye that frames the floor rectangle lo..hi [m] from the south-west, above."""
    import rerun.blueprint as rrb

    lo, hi = [float(v) for v in lo_xy_m[:2]], [float(v) for v in hi_xy_m[:2]]
    cx, cy = (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2
    ext = max(hi[0] - lo[0], hi[1] - lo[1], 1.0)
    return rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, look_target=[cx, cy, 0.0],
                             position=[cx - 0.15 * ext, cy - 0.75 * ext, 0.55 * ext], eye_up=[0.0, 0.0, 1.0])


def default_blueprint(arena_lo_xy_m=None, arena_hi_xy_m=None):
    """The layout above; with the arena's floor rectangle [m] the 3D view starts framing it."""
    import rerun.blueprint as rrb

    cam = E.CAMERA
    camera_view = rrb.Spatial2DView(
        name="camera: features by charge, v_g (green) v_f (orange) v (white)", origin=cam,
        contents=["+ $origin/image", "+ $origin/outliers", "+ $origin/features",
                  "+ $origin/overlay/**", "+ $origin/velocity/**"])
    field_view = rrb.Spatial2DView(
        name="potential field: goal-friendly (green) / feature-friendly (orange)", origin=cam,
        contents=["+ $origin/zones", "+ $origin/field", "+ $origin/features", "+ $origin/velocity/**"])
    charge_view = rrb.Spatial2DView(
        name="charge map q (0 dark .. 1 yellow)", origin=cam,
        contents=["+ $origin/charge", "+ $origin/features", "+ $origin/overlay/**"])
    arena_view = rrb.Spatial3DView(
        name="arena", origin=E.WORLD,
        contents=[f"+ {E.WORLD}/**", f"- {E.CHARGE}/**", f"- {E.ZONES}/**", f"- {E.FIELD}/**",
                  f"- {E.OVERLAY}/**", f"- {E.VELOCITY}/**", f"- {E.OUTLIERS}/**"],
        eye_controls=(arena_eye(arena_lo_xy_m, arena_hi_xy_m)
                      if arena_lo_xy_m is not None and arena_hi_xy_m is not None else None))
    planner_view = rrb.Spatial3DView(
        name="planner: texture map (green textured, red plain, magenta stalled), route, aim", origin=E.WORLD,
        contents=[f"+ {E.TEXTURE_MAP}", f"+ {E.PLAN}/**", f"+ {E.WAYPOINTS}", f"+ {E.TRAJECTORY}",
                  f"+ {E.DRONE}", f"+ {E.DRONE_BODY}"],
        eye_controls=(arena_eye(arena_lo_xy_m, arena_hi_xy_m)
                      if arena_lo_xy_m is not None and arena_hi_xy_m is not None else None))
    m = E.METRICS
    series = rrb.Vertical(
        rrb.TimeSeriesView(name="λ and tracked", origin=m, contents=[f"+ {m}/lambda", f"+ {m}/tracked"]),
        rrb.TimeSeriesView(name="inliers N_f", origin=m, contents=[f"+ {m}/inliers"]),
        rrb.TimeSeriesView(name="latency [ms]", origin=E.LATENCY),
        rrb.TimeSeriesView(name="health", origin=m,
                           contents=[f"+ {m}/battery_v", f"+ {m}/link_quality", f"+ {m}/mocap_hz",
                                     f"+ {m}/frame_hz", f"+ {m}/viz_dropped"]),
        rrb.TextLogView(name="events", origin=E.LOG),
        row_shares=[1, 1, 1, 1, 1.2])
    grid = rrb.Vertical(rrb.Horizontal(camera_view, field_view),
                        rrb.Horizontal(charge_view, rrb.Tabs(arena_view, planner_view, active_tab=0)))
    return rrb.Blueprint(
        rrb.Horizontal(grid, series, column_shares=[3.2, 1.0]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="frame"),
        auto_views=False)
