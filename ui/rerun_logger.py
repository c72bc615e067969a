"""How the view is logged: `RerunLogger` turns one `LoopRecord` into `rr.log` calls on a stream.

Holds the adapter and its parameters (`VizParams`, from the `viz:` and `apf:` sections). What
is drawn comes from `ui/overlays.py` (pure), where it goes from `ui/entities.py` (names); the
thread that runs this off the control loop is `ui/observer.py`. Nothing here owns a thread.

| shown                     | entity (under world/drone/camera unless absolute) | from          |
|---------------------------|---------------------------------------------------|---------------|
| image                     | image (JPEG)                                      | rec.image     |
| p_i coloured by q_i       | features (neutral blue, attractive yellow->red)   | nav.points_px, nav.q |
| charge map (Fig. 5b)      | charge: q a feature would get at each cell        | apf.charges   |
| field map F_j (Fig. 5c)   | field: direction of the unnormalised force        | apf.field_map |
| zones                     | zones: goal-friendly (F.v_g > 0) / feature-friendly | apf.field_map |
| v̂_g, v_f, v at p_c        | velocity (3 arrows, in that order)                | nav           |
| θ̂_cs segment, r, r+s      | overlay/segment, overlay/circles                  | cfg apf       |
| texture map (issue 11)    | /world/texture_map: seen cells, stall marks       | rec.plan.map  |
| route, aim (issue 11)     | /world/plan/route, /world/plan/aim                | rec.plan      |

Arrow lengths on the image are `arrow_scale_px` per unit: v̂_g is a unit vector, the feature
arrow is the low-passed feature action that enters the blend, the command arrow is v (|v| <= 1).

Cost (issue 14: < 3 ms of CPU a frame, all threads): the rows logged every frame are held as
numpy data for the observer's group of records (`viz.group_s`) and sent as one chunk per
entity, built in Arrow with Rerun's own types (`ui/batches.py`: Rerun's archetype converters
cost more than the rows' data); alone (`hold_records` 1) a record's rows go out as rows. The
plots' samples leave in columns of `viz.plot_batch_s` (`ui/scalars.py`), everything that does
not change is static (`log_scene`), and the camera image is JPEG-encoded once per frame for
every sink of the stream (file and server alike).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np
import rerun as rr

from groundstation import apf
from groundstation.camera_model import CameraModel
from groundstation.navigator import OPPOSED
from groundstation.records import LoopRecord
from ui import batches as B
from ui import entities as E
from ui import overlays as O
from ui.scalars import ScalarColumns


# Descriptors of the components logged every frame (built as Arrow arrays by ui/batches.py).
_IMAGE_BLOB = rr.EncodedImage.descriptor_blob()
_POINTS_POS, _POINTS_RGBA = rr.Points2D.descriptor_positions(), rr.Points2D.descriptor_colors()
_ARROWS_VEC, _ARROWS_CLASS = rr.Arrows2D.descriptor_vectors(), rr.Arrows2D.descriptor_class_ids()
_SEG_BUFFER = rr.SegmentationImage.descriptor_buffer()
_TF_TRANSLATION, _TF_QUAT = rr.Transform3D.descriptor_translation(), rr.Transform3D.descriptor_quaternion()
_ARROWS3_VEC = rr.Arrows3D.descriptor_vectors()
_POINTS3_POS = rr.Points3D.descriptor_positions()
_STRIPS3 = rr.LineStrips3D.descriptor_strips()
_STRIPS3_RGBA, _STRIPS3_RADII = rr.LineStrips3D.descriptor_colors(), rr.LineStrips3D.descriptor_radii()


@dataclass(frozen=True)
class VizParams:
    jpeg_quality: int = 75
    image_scale: float = 1.0
    field_cols: int = 24
    field_rows: int = 16
    charge_cols: int = 90
    charge_rows: int = 60
    arrow_scale_px: float = 120.0
    trajectory_min_step_m: float = 0.02
    trajectory_max_points: int = 2000
    trajectory_period_s: float = 0.2
    charge_redraw_rad: float = math.radians(2.0)
    opposed_quiet_s: float = 2.0
    image_plane_m: float = 0.3
    floor_max_px: int = 1024
    texture_map_period_s: float = 0.5
    plot_batch_s: float = 0.25
    queue_size: int = 16
    group_s: float = 0.2
    close_timeout_s: float = 5.0
    worker_nice: int = 5
    theta_cs_hat_rad: float = math.radians(60.0)   # paper (simulation)
    r_px: float = 50.0                             # paper
    s_px: float = 150.0                            # paper

    @staticmethod
    def from_config(cfg: dict) -> "VizParams":
        v, a = cfg["viz"], cfg["apf"]
        return VizParams(
            jpeg_quality=v["jpeg_quality"], image_scale=v["image_scale"],
            field_cols=v["field_cols"], field_rows=v["field_rows"],
            charge_cols=v["charge_cols"], charge_rows=v["charge_rows"], arrow_scale_px=v["arrow_scale_px"],
            trajectory_min_step_m=v["trajectory_min_step_m"],
            trajectory_max_points=v["trajectory_max_points"], trajectory_period_s=v["trajectory_period_s"],
            charge_redraw_rad=math.radians(v["charge_redraw_deg"]), opposed_quiet_s=v["opposed_quiet_s"],
            image_plane_m=v["image_plane_m"], texture_map_period_s=v["texture_map_period_s"],
            plot_batch_s=v["plot_batch_s"],
            floor_max_px=v["floor_max_px"], queue_size=v["queue_size"], worker_nice=v["worker_nice"],
            group_s=v["group_s"],
            close_timeout_s=v["close_timeout_s"], theta_cs_hat_rad=math.radians(a["theta_cs_hat_deg"]),
            r_px=a["r_px"], s_px=a["s_px"])


def event_level(text: str) -> str:
    """Rerun text-log level of an event or state name, by the words it contains."""
    t = text.lower()
    if any(w in t for w in ("abort", "kill", "error", "fail", "crash")):
        return "ERROR"
    if any(w in t for w in ("warn", "lost", "stall", "hold", "timeout", "drop", "geofence", "low")):
        return "WARN"
    return "INFO"


def log_scene(r, p: VizParams, cam: CameraModel, field_grid_px: np.ndarray, floor: tuple,
              waypoints_xy_m: np.ndarray | None) -> None:
    """Log what never changes, statically: the world frame, the floor, the camera (pose on the
    body, pinhole, zone classes), the map grids, the drone body, the r and r + s circles, and the
    static parts of per-frame entities (only their changing components are logged per record)."""
    w, h, center = cam.width_px, cam.height_px, cam.principal_point_px
    r.log(E.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    _log_floor(r, floor, waypoints_xy_m, p.floor_max_px)
    # Camera: parent (body) from child (camera) is R_cam_from_body^T; pixels follow OpenCV (RDF).
    # The annotation context colours the zones and the field arrows by class.
    r.log(E.CAMERA, rr.Transform3D(mat3x3=np.asarray(cam.R_cam_from_body, float).T),
          rr.Pinhole(image_from_camera=cam.K, resolution=[cam.width_px, cam.height_px],
                     camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=p.image_plane_m),
          rr.AnnotationContext([
              rr.AnnotationInfo(id=O.ZONE_NONE, label="no force", color=(0, 0, 0, 0)),
              rr.AnnotationInfo(id=O.ZONE_GOAL, label="goal-friendly", color=O.ZONE_COLORS[O.ZONE_GOAL]),
              rr.AnnotationInfo(id=O.ZONE_FEATURE, label="feature-friendly", color=O.ZONE_COLORS[O.ZONE_FEATURE])]),
          static=True)
    r.log(E.CHARGE, rr.Transform3D(scale=[w / p.charge_cols, h / p.charge_rows, 1.0]), static=True)
    r.log(E.ZONES, rr.Transform3D(scale=[w / p.field_cols, h / p.field_rows, 1.0]),
          rr.SegmentationImage.from_fields(
              format=rr.components.ImageFormat(width=p.field_cols, height=p.field_rows,
                                               channel_datatype=rr.ChannelDatatype.U8),
              opacity=0.35), static=True)
    r.log(E.IMAGE, rr.EncodedImage.from_fields(media_type="image/jpeg"), static=True)
    if p.image_scale != 1.0:          # a reduced image still spans the full pixel frame
        r.log(E.IMAGE, rr.Transform3D(scale=[1.0 / p.image_scale, 1.0 / p.image_scale, 1.0]), static=True)
    r.log(E.ESTIMATE, rr.Points3D.from_fields(colors=[O.ESTIMATE_RGB], radii=0.04), static=True)
    r.log(E.FIELD, rr.Arrows2D.from_fields(origins=field_grid_px, radii=1.0), static=True)
    r.log(E.FEATURES, rr.Points2D.from_fields(radii=4.0), static=True)
    r.log(E.OUTLIERS, rr.Points2D.from_fields(radii=2.0, colors=[O.OUTLIER_RGB]), static=True)
    r.log(E.VELOCITY, rr.Arrows2D.from_fields(origins=[center] * 3, colors=[O.GOAL_RGB, O.FEATURE_RGB, O.CMD_RGB],
                                              radii=2.5, labels=["v_g", "v_f", "v"]), static=True)
    r.log(E.CMD_VEL, rr.Arrows3D.from_fields(colors=[O.CMD_RGB], radii=0.01), static=True)
    r.log(E.PLAN_AIM, rr.Points3D.from_fields(colors=[O.AIM_RGB], radii=0.08, labels=["aim"]), static=True)
    # The body: axes (x red forward, y green left, z blue up) and a Crazyflie-sized box.
    r.log(E.DRONE, rr.TransformAxes3D(0.25), static=True)
    r.log(E.DRONE_BODY, rr.Boxes3D(half_sizes=[[0.05, 0.05, 0.015]], colors=[O.BODY_RGB], fill_mode="solid"),
          static=True)
    circles = [O.circle_strip(center, p.r_px), O.circle_strip(center, p.r_px + p.s_px)]
    r.log(E.CIRCLES, rr.LineStrips2D(circles, colors=list(O.CIRCLE_RGBA), radii=0.8), static=True)
    for name, (rgb, label) in E.SERIES.items():
        r.log(E.metric(name), rr.SeriesLines(colors=[rgb], names=[label], widths=[1.5]), static=True)


def _log_floor(r, floor: tuple, waypoints_xy_m: np.ndarray | None, max_px: int) -> None:
    """The floor picture as a textured quad; without one (flight), an outline around the
    waypoints and the origin, 1 m margin."""
    img, res, origin = floor
    if img is not None and res:
        origin = (0.0, 0.0) if origin is None else origin
        verts, tris, tex, rgb = O.floor_quad(img, float(res), origin, max_px)
        r.log(E.FLOOR, rr.Mesh3D(vertex_positions=verts, triangle_indices=tris, vertex_texcoords=tex,
                                 albedo_texture=rgb, vertex_normals=np.tile([0.0, 0.0, 1.0], (4, 1))), static=True)
        return
    box = O.arena_outline(*O.arena_bounds(waypoints_xy_m=waypoints_xy_m))
    r.log(E.FLOOR, rr.LineStrips3D([box], colors=[O.ARENA_OUTLINE_RGB], radii=0.01), static=True)


class RerunLogger:
    """Synchronous logging of records on `stream`; `VizObserver` runs it off the control thread.

    Per record: image, features, outliers, field, zones, the three velocities, the drone pose and
    command, the scalars (sent in columns of `plot_batch_s`, `ui/scalars.py`). Only when they
    change: the charge map and the θ̂_cs segment (functions of the goal direction alone, redrawn
    past `charge_redraw_rad`), the waypoints, the trajectory (at most every
    `trajectory_period_s`)."""

    def __init__(self, stream, params: VizParams, camera: CameraModel, *, floor_image=None,
                 floor_resolution_m=None, floor_origin_m=None, waypoints_xy_m=None):
        self.rec = stream
        self.p = params
        self.camera = camera
        self._floor = (floor_image, floor_resolution_m, floor_origin_m)
        self._waypoints = None if waypoints_xy_m is None else np.asarray(waypoints_xy_m, float).reshape(-1, 2)
        self._wp_key = None
        self._w, self._h = camera.width_px, camera.height_px
        self._center = camera.principal_point_px
        self._field_grid = apf.image_grid(self._w, self._h, params.field_cols, params.field_rows)
        self._field_len_px = O.field_arrow_length_px(self._w, self._h, params.field_cols, params.field_rows)
        self._track = O.Track(params.trajectory_min_step_m, params.trajectory_max_points)
        self._track_est = O.Track(params.trajectory_min_step_m, params.trajectory_max_points)
        self._track_dirty = False
        self._track_logged_t = -math.inf
        self._goal_logged: np.ndarray | None = None
        self._health_paths: dict[str, str] = {}   # health key -> its metrics/ path
        self._outliers_shown = True          # so the first frame logs its (maybe empty) outliers
        self._goal_unturned = b""            # bytes of the last goal found not to have turned
        self._last_state = None
        self._last_status = None
        self._opposed_logged_t = -math.inf
        self._last_tracked = None
        self._map_key = None                 # (version, marks) of the texture map logged last
        self._map_pending = None             # a newer map held back by texture_map_period_s
        self._map_logged_t = -math.inf
        self._plan_logged_t = -math.inf
        self._plan_blind = None
        self._stages: list[str] = []      # latency series, in their order on the LATENCY entity
        self._plots = ScalarColumns(params.plot_batch_s)   # every plot sample, sent in columns
        self._cols = B.Columns()            # the rows of the records held, one chunk per entity at send_rows()
        self.hold_records = 1               # records whose rows are held before they go (the observer's group)
        self._held = 0
        self._frame, self._t_s = 0, 0.0    # of the record being logged: where its samples go
        self._t_ns = self._log_ns = 0
        self.dropped = 0          # set by the observer, logged as metrics/viz_dropped
        self._dropped_logged = -1
        self.last_log_ms = float("nan")

    def log_static(self) -> None:
        """The scene's static facts, once, before the first record."""
        log_scene(self.rec, self.p, self.camera, self._field_grid, self._floor, self._waypoints)
        if self._waypoints is not None and len(self._waypoints) == 0:
            self._waypoints = None

    # -- per record ----------------------------------------------------------------------------
    def log(self, rec: LoopRecord) -> None:
        t0 = time.perf_counter()
        r = self.rec
        self._frame, self._t_s = int(rec.frame_index), float(rec.t_s)
        self._t_ns, self._log_ns = round(1e9 * self._t_s), time.time_ns()   # as set_time rounds
        B.set_frame_time(r, self._frame, self._t_s)
        try:
            if rec.image is None and rec.frontend is None:
                # A step between frames, sent for its events (e.g. ARRIVED on a mocap pose): it
                # carries the last frame's index, so it must not overwrite that frame's rows
                # (camera view, pose, metrics), and it knows nothing of tracking.
                self._log_waypoints(rec)
                self._log_text(rec, with_frame=False)
            else:
                self._log_camera(rec)
                self._log_pose(rec)
                self._log_plan(rec)
                self._log_waypoints(rec)
                self._log_metrics(rec)
                if self._plots.due(self._t_s):
                    self._plots.flush(r)
                self._log_text(rec)
        finally:                            # what was built, at this record's time, even if a part failed
            self._held += 1
            if self._held >= self.hold_records:
                self.send_rows()
        self.last_log_ms = (time.perf_counter() - t0) * 1e3

    def send_rows(self) -> None:
        """Send the rows of the records held (`hold_records`; the observer calls this when its
        group is done): one chunk per entity."""
        if self._held == 1 and self.hold_records == 1:
            self._cols.send_as_rows(self.rec)   # one record: as rows, merged by Rerun's batcher
        else:
            self._cols.send(self.rec)
        self._held = 0

    def _row(self, path: str, *components) -> None:
        """A row of `path` at the record's frame and times; components (descriptor, kind, data)."""
        self._cols.add(path, self._frame, self._t_ns, self._log_ns, *components)

    def _log_camera(self, rec: LoopRecord) -> None:
        r, p = self.rec, self.p
        nav, fe = rec.nav, rec.frontend

        if rec.image is not None:
            img = rec.image
            if p.image_scale != 1.0:
                img = cv2.resize(img, None, fx=p.image_scale, fy=p.image_scale, interpolation=cv2.INTER_AREA)
            ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, p.jpeg_quality])
            if ok:
                self._row(E.IMAGE, (_IMAGE_BLOB, "blob", jpg))

        # features coloured by charge (no navigation step: all neutral); rejected tracks grey
        if nav is not None:
            pts, colors = nav.points_px, O.charge_colors_packed(nav.q)
        elif fe is not None:
            pts = fe.inliers_px
            colors = O.charge_colors_packed(np.zeros(len(pts)))
        else:
            pts, colors = np.zeros((0, 2)), np.zeros(0, np.uint32)
        self._row(E.FEATURES, (_POINTS_POS, "vec2", pts), (_POINTS_RGBA, "rgba", colors))
        outliers = fe.outliers_px if fe is not None else np.zeros((0, 2))
        if len(outliers) or self._outliers_shown:     # none after none: the view already shows none
            self._row(E.OUTLIERS, (_POINTS_POS, "vec2", outliers))
            self._outliers_shown = len(outliers) > 0

        # field map and zones (Fig. 5c); the charge map (Fig. 5b) depends on the goal alone
        g = np.asarray(nav.goal_dir_img, float) if nav is not None else np.zeros(2)
        f_map = apf.field_map(pts if nav is not None else np.zeros((0, 2)), g, self._field_grid,
                              p.theta_cs_hat_rad, p.r_px, p.s_px)
        zones = O.zones_from_field(f_map, g)
        self._row(E.FIELD, (_ARROWS_VEC, "vec2", O.field_arrows(f_map, self._field_len_px)),
                  (_ARROWS_CLASS, "class_ids", zones))
        self._row(E.ZONES, (_SEG_BUFFER, "blob", zones))
        g_key = g.tobytes()                 # the goal rarely changes between frames: skip the test then
        if g_key != self._goal_unturned and O.goal_turned(g, self._goal_logged, p.charge_redraw_rad):
            q_map = O.charge_map(self._w, self._h, p.charge_cols, p.charge_rows, g, self._center, p.theta_cs_hat_rad)
            r.log(E.CHARGE, rr.DepthImage(q_map, meter=1.0, colormap="viridis", depth_range=[0.0, 1.0]))
            r.log(E.SEGMENT, rr.LineStrips2D([O.segment_strip(self._center, g, p.theta_cs_hat_rad, p.r_px + p.s_px)],
                                             colors=[O.SEGMENT_RGBA], radii=1.0, labels=["θ̂_cs neutral"]))
            self._goal_logged = g.copy()
        self._goal_unturned = g_key         # now it has not turned from the goal drawn

        # the three velocities at p_c, one entity (origins, colours and labels are static)
        vel = np.zeros((3, 2))
        vel[0] = g
        if nav is not None:
            vel[1], vel[2] = nav.v_f_filtered_img, nav.v_img
        self._row(E.VELOCITY, (_ARROWS_VEC, "vec2", vel * p.arrow_scale_px))

    def _log_pose(self, rec: LoopRecord) -> None:
        r = self.rec
        pose = rec.pose_true if rec.pose_true is not None else rec.pose_est
        if pose is not None:
            self._row(E.DRONE, (_TF_TRANSLATION, "vec3", pose.position_m), (_TF_QUAT, "quat", pose.quat_xyzw))
            cmd = np.asarray(rec.cmd_body_mps, float).reshape(-1)[:2]
            self._row(E.CMD_VEL, (_ARROWS3_VEC, "vec3", (cmd[0], cmd[1], 0.0)))
            self._track_dirty |= self._track.add(pose.position_m, bool(rec.tracked))
        if (rec.pose_true is not None and rec.pose_est is not None
                and rec.pose_true is not rec.pose_est
                and not np.allclose(rec.pose_true.position_m, rec.pose_est.position_m, atol=1e-6)):
            self._row(E.ESTIMATE, (_POINTS3_POS, "vec3", rec.pose_est.position_m))
            self._track_dirty |= self._track_est.add(rec.pose_est.position_m)
        flag_changed = self._last_tracked is not None and rec.tracked != self._last_tracked
        if self._track_dirty and (flag_changed or rec.t_s - self._track_logged_t >= self.p.trajectory_period_s):
            self._log_trajectory()
            self._track_logged_t = rec.t_s

    def _log_trajectory(self) -> None:
        strips, colors, radii = O.trajectory_strips(self._track, self._track_est)
        self._row(E.TRAJECTORY, (_STRIPS3, "strips3", [np.array(st, np.float32) for st in strips]),  # copies: the track changes
                  (_STRIPS3_RGBA, "rgba", O.pack_rgba(colors) if colors else []), (_STRIPS3_RADII, "floats", radii))
        self._track_dirty = False

    def _log_plan(self, rec: LoopRecord) -> None:
        """The texture map when its classes or marks changed (at most every texture_map_period_s,
        the last one at finish), the route and aim at the trajectory's pace (at once when a
        blind crossing starts or ends)."""
        plan = rec.plan
        if plan is None:
            return
        if plan.map is not None:
            key = (plan.map.version, len(plan.marked_xy_m))
            if key != self._map_key:
                self._map_pending = (key, plan.map, plan.marked_xy_m)
        if self._map_pending is not None and rec.t_s - self._map_logged_t >= self.p.texture_map_period_s:
            self._log_texture_map()
            self._map_logged_t = rec.t_s
        if plan.blind != self._plan_blind or rec.t_s - self._plan_logged_t >= self.p.trajectory_period_s:
            strip, rgb, aim = O.plan_geometry(plan.route_xy_m, plan.aim_xy_m, plan.blind)
            label = f"blind crossing {plan.blind_length_m:.1f} m" if plan.blind else "route"
            self.rec.log(E.PLAN_ROUTE, rr.LineStrips3D([strip] if len(strip) >= 2 else [], colors=[rgb],
                                                      radii=0.04, labels=[label]))
            self.rec.log(E.PLAN_AIM, rr.Points3D.from_fields(positions=aim))
            self._plan_logged_t, self._plan_blind = rec.t_s, plan.blind

    def _log_texture_map(self) -> None:
        key, snap, marked = self._map_pending
        verts, tris, colors = O.texture_map_mesh(snap.classes, snap.origin_xy_m, snap.resolution_m, marked)
        if len(verts):
            self.rec.log(E.TEXTURE_MAP, rr.Mesh3D(vertex_positions=verts, triangle_indices=tris,
                                                 vertex_colors=O.pack_rgba(colors),
                                                 albedo_factor=[1.0, 1.0, 1.0, O.MAP_ALPHA]))
        self._map_key, self._map_pending = key, None

    def _log_waypoints(self, rec: LoopRecord) -> None:
        wp = self._waypoints
        if rec.waypoints_xy_m is not None and len(rec.waypoints_xy_m):
            wp = np.asarray(rec.waypoints_xy_m, float).reshape(-1, 2)
        if wp is None or len(wp) == 0:
            return
        key = (wp.tobytes(), int(rec.waypoint_index))
        if key == self._wp_key:
            return
        self._wp_key = key
        self.rec.log(E.WAYPOINTS, rr.Points3D(np.column_stack([wp, np.zeros(len(wp))]),
                                              colors=O.waypoint_colors(len(wp), int(rec.waypoint_index)),
                                              radii=0.06, labels=[f"WP{k + 1}" for k in range(len(wp))]))

    def _scalar(self, path: str, value) -> None:
        try:
            v = float(value)
        except (TypeError, ValueError):
            return
        if not math.isfinite(v):
            return
        self._plots.add(path, self._frame, self._t_s, v)

    def _log_metrics(self, rec: LoopRecord) -> None:
        nav, fe = rec.nav, rec.frontend
        if nav is not None:
            self._scalar(E.metric("lambda"), nav.lam)
        self._scalar(E.metric("inliers"), fe.n_inliers if fe is not None else 0)
        self._scalar(E.metric("tracked"), 1.0 if rec.tracked else 0.0)
        self._scalar(E.metric("goal_distance_m"), rec.goal_distance_m)
        if self.dropped != self._dropped_logged or rec.frame_index == 0:    # a step series: log changes only
            self._scalar(E.metric("viz_dropped"), self.dropped)
            self._dropped_logged = self.dropped
        stages = {}
        if fe is not None:
            stages.update({("frontend" if k == "total" else k): v for k, v in fe.times_ms.items()})
        if nav is not None:
            stages.update(nav.times_ms)
        if rec.plan is not None:
            stages["texture_map"] = rec.plan.map_ms
            stages["planner"] = rec.plan.step_ms
        stages["step"] = rec.step_ms
        stages["viz"] = self.last_log_ms
        self._log_latency(stages)
        for key, value in (rec.health or {}).items():
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                path = self._health_paths.get(key)
                if path is None:
                    path = self._health_paths[key] = E.metric(E.metric_name(key))
                self._scalar(path, value)

    def _log_latency(self, stages: dict) -> None:
        """Every stage's latency [ms] in one call: a series per stage of the LATENCY entity, in
        the order of `self._stages` (named by a static SeriesLines, re-sent when a stage first
        appears); a stage this record lacks shows 0 (it did not run)."""
        new = [k for k in stages if k not in self._stages]
        if new:
            self._stages += new
            self.rec.log(E.LATENCY, rr.SeriesLines(names=[E.metric_name(k) for k in self._stages],
                                                   widths=[1.5] * len(self._stages)), static=True)
        vals = np.zeros(len(self._stages))
        for i, k in enumerate(self._stages):
            try:
                v = float(stages.get(k, 0.0))
            except (TypeError, ValueError):
                v = 0.0
            vals[i] = v if math.isfinite(v) else 0.0
        self._plots.add(E.LATENCY, self._frame, self._t_s, vals)

    def _log_text(self, rec: LoopRecord, with_frame: bool = True) -> None:
        lines: list[tuple[str, str]] = []
        if rec.supervisor_state and rec.supervisor_state != self._last_state:
            prev = self._last_state or "-"
            lines.append((f"state {prev} -> {rec.supervisor_state}", event_level(rec.supervisor_state)))
            self._last_state = rec.supervisor_state
        for ev in rec.events:
            lines.append((str(ev), event_level(str(ev))))
        if not with_frame:
            for text, level in lines:
                self.rec.log(E.LOG, rr.TextLog(text, level=level))
            return
        if self._last_tracked is not None and rec.tracked != self._last_tracked:
            lines.append(("visual tracking regained" if rec.tracked else "visual tracking lost",
                          "INFO" if rec.tracked else "WARN"))
        self._last_tracked = rec.tracked
        status = rec.nav.status if rec.nav is not None else None
        # The status flickers near a minimum: warn at most once per `opposed_quiet_s`.
        if (status == OPPOSED and self._last_status != OPPOSED
                and rec.t_s - self._opposed_logged_t >= self.p.opposed_quiet_s):
            lines.append(("v_f opposes v_g: local-minimum signature", "WARN"))
            self._opposed_logged_t = rec.t_s
        self._last_status = status
        for text, level in lines:
            self.rec.log(E.LOG, rr.TextLog(text, level=level))

    def finish(self) -> None:
        """Log what was held back (the plots' last samples, the last trajectory points, the
        texture map) before the stream closes."""
        self._plots.flush(self.rec)
        if self._track_dirty:
            self._log_trajectory()
        if self._map_pending is not None:
            self._log_texture_map()
        self.send_rows()

    def log_message(self, text: str, level: str = "INFO") -> None:
        self.rec.log(E.LOG, rr.TextLog(text, level=level))
