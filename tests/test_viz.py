"""Rerun visualisation: what a recording holds, read back with rerun.chunk.RrdReader; the
logger's text events; the queue that keeps the loop from ever waiting for the viewer. Where the
stream goes (the sinks, a live viewer, the simulator's --viewer) is tests/test_viz_sinks.py."""
from __future__ import annotations

import math
import threading
import time
from dataclasses import replace

import cv2
import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from groundstation import apf
from groundstation.navigator import FIELD, OPPOSED
from ui import entities, observer, overlays
from ui.rerun_logger import RerunLogger, VizParams
from viz_helpers import ISSUE_PATHS, PER_FRAME, blob, column_by_frame, read_rrd, rgb_of, rows_by_frame, textured
from viz_helpers import cfg, synthetic  # noqa: F401 (fixtures)


@pytest.fixture(scope="module")
def recorded(cfg, synthetic, tmp_path_factory):
    camera, recs = synthetic
    path = tmp_path_factory.mktemp("viz") / "run.rrd"
    floor = textured(400, 600, 3)
    obs = observer.make_observer("none", path, cfg=cfg, camera=camera, floor_image=floor,
                            floor_resolution_m=0.01, floor_origin_m=(-1.0, -2.0),
                            waypoints_xy_m=[[1.0, 0.0], [2.0, 0.5]], lossless=True)
    for r in recs:
        obs.observe(r)
    obs.close()
    assert obs.stats()["dropped"] == 0 and obs.stats()["errors"] == 0
    return path, read_rrd(path), recs


# ---- the recording -------------------------------------------------------------------------------
def test_every_path_present_and_one_row_per_frame(recorded):
    _, data, recs = recorded
    missing = [p for p in ISSUE_PATHS if p not in data]
    assert not missing, missing
    names = data["metrics/latency_ms"]["static"][-1].column("SeriesLines:names").to_pylist()[0]
    assert {"frontend", "detect", "track", "ransac", "apf", "step", "viz"} <= set(names)
    lat = column_by_frame(data["metrics/latency_ms"], "Scalars:scalars")
    assert all(len(v) == len(names) for v in list(lat.values())[1:])
    r = recs[5]                                     # one call a frame: every stage, in the named order
    np.testing.assert_allclose(lat[5][names.index("detect")], r.frontend.times_ms["detect"], rtol=1e-6)
    np.testing.assert_allclose(lat[5][names.index("apf")], r.nav.times_ms["apf"], rtol=1e-6)
    for p in PER_FRAME:
        frames = sorted(f for rb in data[p]["temporal"] for f in rb.column("frame").to_pylist())
        assert frames == list(range(len(recs))), p
    # static things are logged once and only statically
    for p in ("world", "world/floor", "world/drone/camera"):
        assert not data[p]["temporal"] and sum(rb.num_rows for rb in data[p]["static"]) == 1, p


@pytest.mark.parametrize("group_s", [0.0, 60.0])
def test_records_held_in_groups_make_the_same_recording(recorded, cfg, synthetic, tmp_path, group_s):
    """The viewer's worker holds a group's rows and sends each entity's as one chunk
    (`viz.group_s`); one record at a time (0) they go as rows, and with 60 s every row waits for
    the end. The recording shows the same either way: every frame's image, features, outliers,
    field, zones, velocities, pose, trajectory and plot samples, value for value."""
    camera, recs = synthetic
    path = tmp_path / "grouped.rrd"
    c = {**cfg, "viz": {**cfg["viz"], "group_s": group_s}}
    obs = observer.make_observer("none", path, cfg=c, camera=camera, floor_image=textured(400, 600, 3),
                                 floor_resolution_m=0.01, floor_origin_m=(-1.0, -2.0),
                                 waypoints_xy_m=[[1.0, 0.0], [2.0, 0.5]], lossless=True)
    for r in recs:
        obs.observe(r)
    obs.close()
    _, reference, _ = recorded                      # the default group_s (0.2 s)
    data = read_rrd(path)
    shown = [p for p in PER_FRAME if p != entities.LATENCY] + [
        "world/drone/camera/outliers", "world/trajectory", "world/drone/cmd_vel", "metrics/lambda",
        "metrics/goal_distance_m", "metrics/battery_v"]
    for p in shown:
        got, want = rows_by_frame(data[p]), rows_by_frame(reference[p])
        assert got == want, p
    # the latency plot: every frame (its "viz" series is this run's own logging time)
    assert sorted(rows_by_frame(data[entities.LATENCY])) == list(range(len(recs)))
    assert sorted(rows_by_frame(data["world/drone/camera/image"])) == list(range(len(recs)))


def test_blueprint_travels_with_the_recording(recorded):
    path, _, _ = recorded
    assert RrdReader(str(path)).blueprints(), "no default blueprint in the .rrd"


def test_feature_colours_follow_the_charges(recorded, cfg):
    _, data, recs = recorded
    pos = column_by_frame(data["world/drone/camera/features"], "Points2D:positions")
    col = column_by_frame(data["world/drone/camera/features"], "Points2D:colors")
    checked = neutral = attractive = 0
    for r in recs[1:]:
        p = np.asarray(pos[r.frame_index], float).reshape(-1, 2)
        c = rgb_of(col[r.frame_index])
        np.testing.assert_allclose(p, r.nav.points_px, atol=1e-3)
        np.testing.assert_array_equal(c, overlays.charge_colors(r.nav.q))
        # and independently of the viz: recompute the charges from the recorded positions
        q = apf.charges(p, r.nav.goal_dir_img, r.nav.center_px, math.radians(cfg["apf"]["theta_cs_hat_deg"]))
        is_neutral = np.all(c == overlays.NEUTRAL_RGB, axis=1)
        np.testing.assert_array_equal(is_neutral, q <= 1e-9)
        stronger = np.argsort(q[~is_neutral])
        greens = c[~is_neutral][stronger, 1].astype(int)        # green falls as the charge rises
        assert np.all(np.diff(greens) <= 1)
        checked += len(p)
        neutral += int(is_neutral.sum())
        attractive += int((~is_neutral).sum())
    assert checked > 500 and neutral > 20 and attractive > 100


def test_arrows_equal_the_navigator_output(recorded, cfg):
    _, data, recs = recorded
    s = cfg["viz"]["arrow_scale_px"]
    vel = column_by_frame(data["world/drone/camera/velocity"], "Arrows2D:vectors")     # goal, feature, cmd
    cmd3 = column_by_frame(data["world/drone/cmd_vel"], "Arrows3D:vectors")
    static = data["world/drone/camera/velocity"]["static"][0]
    origins = static.column("Arrows2D:origins").to_pylist()[0]
    assert static.column("Arrows2D:labels").to_pylist()[0] == ["v_g", "v_f", "v"]
    np.testing.assert_allclose(origins, [recs[0].nav.center_px] * 3, atol=1e-4)
    for r in recs[3::9]:
        np.testing.assert_allclose(vel[r.frame_index][2], r.nav.v_img * s, atol=1e-3)
        np.testing.assert_allclose(vel[r.frame_index][0], r.nav.goal_dir_img * s, atol=1e-3)
        np.testing.assert_allclose(vel[r.frame_index][1], r.nav.v_f_filtered_img * s, atol=1e-3)
        np.testing.assert_allclose(cmd3[r.frame_index][0][:2], r.nav.v_cmd_body_mps, atol=1e-5)


def test_field_zones_and_charge_map(recorded, cfg):
    _, data, recs = recorded
    v = cfg["viz"]
    cols, rows = v["field_cols"], v["field_rows"]
    grid = apf.image_grid(720, 480, cols, rows)
    r = recs[20]
    theta = math.radians(cfg["apf"]["theta_cs_hat_deg"])
    f = apf.field_map(r.nav.points_px, r.nav.goal_dir_img, grid, theta, cfg["apf"]["r_px"], cfg["apf"]["s_px"])
    vec = np.asarray(column_by_frame(data["world/drone/camera/field"], "Arrows2D:vectors")[20], float)
    ids = np.asarray(column_by_frame(data["world/drone/camera/field"], "Arrows2D:class_ids")[20])
    moving = np.hypot(*f.T) > 1e-9
    cos = np.sum(vec[moving] * f[moving], axis=1) / (np.hypot(*vec[moving].T) * np.hypot(*f[moving].T))
    assert np.all(cos > 0.9999)                                     # arrows point along the field
    dots = f @ r.nav.goal_dir_img
    np.testing.assert_array_equal(ids[dots > 1e-9], overlays.ZONE_GOAL)
    np.testing.assert_array_equal(ids[dots < -1e-9], overlays.ZONE_FEATURE)
    assert (ids == overlays.ZONE_GOAL).any() and (ids == overlays.ZONE_FEATURE).any()
    buf = column_by_frame(data["world/drone/camera/zones"], "SegmentationImage:buffer")[20]
    np.testing.assert_array_equal(np.frombuffer(blob(buf), np.uint8), ids)
    # charge map: the charge a feature would get at a cell, here (re)logged when the goal turns
    depth = data["world/drone/camera/charge"]["temporal"]
    assert depth, "no charge map"
    q_grid = overlays.charge_map(720, 480, v["charge_cols"], v["charge_rows"], r.nav.goal_dir_img,
                            r.nav.center_px, theta)
    last = blob(depth[-1].column("DepthImage:buffer").to_pylist()[-1])
    np.testing.assert_allclose(np.frombuffer(last, np.float32).reshape(q_grid.shape), q_grid, atol=1e-6)
    assert q_grid.max() > 0.9 and q_grid.min() == 0.0               # a full and a neutral region


def test_waypoints_trajectory_and_events(recorded):
    _, data, recs = recorded
    labels = [rb.column("Points3D:labels").to_pylist() for rb in data["world/waypoints"]["temporal"]]
    assert labels[0][-1] == ["WP1", "WP2"]
    assert sum(rb.num_rows for rb in data["world/waypoints"]["temporal"]) == 2   # once, then on change
    strips = data["world/trajectory"]["temporal"][-1].column("LineStrips3D:strips").to_pylist()[-1]
    end = np.asarray(strips[-1][-1])
    np.testing.assert_allclose(end, recs[-1].pose_true.position_m, atol=1e-9)   # the last pose is in
    texts = [t for rb in data["log"]["temporal"] for t in rb.column("TextLog:text").to_pylist()]
    assert any("HOLD requested" in str(t) for t in texts) and any("FLYING" in str(t) for t in texts)


class RecordingStream:
    """Stands in for rr.RecordingStream: keeps what was logged, by entity path."""

    def __init__(self):
        self.logged: list[tuple[str, tuple]] = []

    def log(self, path, *archetypes, static=False):
        self.logged.append((path, archetypes))

    def set_time(self, *a, **k):
        pass

    def send_columns(self, path, indexes, columns):
        self.logged.append((path, tuple(columns)))


@pytest.mark.parametrize("quiet_s, warnings_expected", [(2.0, 2), (0.5, 6)])
def test_opposed_warning_once_per_quiet_period(cfg, synthetic, quiet_s, warnings_expected):
    """The OPPOSED status flickers near a local minimum; the log warns at most once per
    `viz.opposed_quiet_s`, and only on the navigator's own OPPOSED status."""
    camera, recs = synthetic
    c = {**cfg, "viz": {**cfg["viz"], "opposed_quiet_s": quiet_s}}
    stream = RecordingStream()
    lg = RerunLogger(stream, VizParams.from_config(c), camera)
    base = recs[0]
    for k in range(90):                                  # 3 s at 30 Hz, opposed every other frame
        status = OPPOSED if k % 2 == 0 else FIELD
        lg.log(replace(base, frame_index=k, t_s=k / 30.0, image=None, events=(),
                       nav=replace(base.nav, status=status)))
    texts = [a[0].text.as_arrow_array().to_pylist()[0] for p, a in stream.logged if p == entities.LOG]
    assert sum("local-minimum" in t for t in texts) == warnings_expected


# ---- the queue: the loop never waits ------------------------------------------------------------
class SlowLogger:
    """Stands in for RerunLogger: each record takes 20 ms to 'log'."""

    def __init__(self):
        self.seen: list[int] = []
        self.dropped = 0

    def log_static(self):
        pass

    def log(self, rec):
        time.sleep(0.02)
        self.seen.append(rec.frame_index)

    def finish(self):
        pass

    def log_message(self, *a):
        pass


class NullStream:
    def flush(self, timeout_sec=None):
        pass

    def disconnect(self):
        pass


class BlockedLogger(SlowLogger):
    """A logger stuck until released: a viewer that has stopped reading."""

    def __init__(self):
        super().__init__()
        self.release = threading.Event()

    def log(self, rec):
        self.release.wait(30.0)
        self.seen.append(rec.frame_index)


def test_observe_never_waits_and_drops_the_oldest(synthetic):
    """With the logger stuck, every observe() still returns (were one to wait, the producer would
    never finish: no timing needed); the queue keeps the newest, the rest are dropped and counted."""
    _, recs = synthetic
    lg = BlockedLogger()
    obs = observer.VizObserver(NullStream, lg, queue_size=4, close_timeout_s=5.0)
    produced = threading.Event()
    producer = threading.Thread(target=lambda: ([obs.observe(r) for r in recs], produced.set()), daemon=True)
    producer.start()
    assert produced.wait(20.0), "observe() waited for a stuck logger"
    lg.release.set()
    obs.close()
    st = obs.stats()
    # The worker took at most one record before it got stuck; the queue holds the last 4.
    assert st["dropped"] >= len(recs) - 1 - 4 and st["logged"] + st["dropped"] == len(recs)
    assert lg.seen[-4:] == [r.frame_index for r in recs[-4:]]       # the newest always get through
    assert lg.seen == sorted(lg.seen)


def test_lossless_mode_keeps_every_record(synthetic):
    _, recs = synthetic
    lg = SlowLogger()
    obs = observer.VizObserver(NullStream, lg, queue_size=2, close_timeout_s=5.0, lossless=True)
    for r in recs[:15]:
        obs.observe(r)
    obs.close()
    assert obs.stats()["dropped"] == 0 and lg.seen == list(range(15))


def test_reduced_image_still_spans_the_camera_frame(cfg, synthetic, tmp_path):
    camera, recs = synthetic
    c = {**cfg, "viz": {**cfg["viz"], "image_scale": 0.5}}
    path = tmp_path / "half.rrd"
    obs = observer.make_observer("none", path, cfg=c, camera=camera, lossless=True)
    for r in recs[:3]:
        obs.observe(r)
    obs.close()
    img = read_rrd(path)["world/drone/camera/image"]
    jpg = np.frombuffer(blob(column_by_frame(img, "EncodedImage:blob")[2]), np.uint8)
    assert cv2.imdecode(jpg, cv2.IMREAD_UNCHANGED).shape == (240, 360)
    scale = [rb.column("Transform3D:scale").to_pylist() for rb in img["static"]
             if "Transform3D:scale" in rb.schema.names]
    assert scale and scale[0][0][0] == [2.0, 2.0, 1.0]


# ---- the plots: samples sent in columns, none lost ------------------------------------------------
@pytest.mark.parametrize("batch_s", [0.0, 0.25, 60.0])
def test_every_plot_sample_is_recorded_when_the_run_is_stopped(cfg, synthetic, tmp_path, batch_s):
    """Ctrl-C part-way: the observer is closed in a `finally`, and every frame seen so far has
    its image and all its plot samples in the file, whatever the column length (60 s: all of
    them were still held at the stop)."""
    camera, recs = synthetic
    c = {**cfg, "viz": {**cfg["viz"], "plot_batch_s": batch_s}}
    path = tmp_path / "stopped.rrd"
    obs = observer.make_observer("none", path, cfg=c, camera=camera, lossless=True)
    with pytest.raises(KeyboardInterrupt):
        try:
            for r in recs:
                if r.frame_index == 23:
                    raise KeyboardInterrupt
                obs.observe(r)
        finally:
            obs.close()
    data = read_rrd(path)
    seen = recs[:23]
    frames = list(range(23))
    assert sorted(column_by_frame(data["world/drone/camera/image"], "EncodedImage:blob")) == frames
    for name, value in (("inliers", lambda r: r.frontend.n_inliers), ("lambda", lambda r: r.nav.lam),
                        ("tracked", lambda r: float(r.tracked)), ("goal_distance_m", lambda r: r.goal_distance_m),
                        ("battery_v", lambda r: r.health["battery_v"])):
        got = column_by_frame(data[f"metrics/{name}"], "Scalars:scalars")
        assert sorted(got) == frames, name
        np.testing.assert_allclose([got[k][0] for k in frames], [value(r) for r in seen], rtol=1e-12, err_msg=name)
    # each sample sits at its frame's capture time, exactly where the frame's image is
    def capture_ns(entity):
        return {f: t for rb in entity["temporal"] for f, t in
                zip(rb.column("frame").to_pylist(), rb.column("capture_time").cast(pa.int64()).to_pylist())}
    assert capture_ns(data["metrics/inliers"]) == capture_ns(data["world/drone/camera/image"])
    names = data["metrics/latency_ms"]["static"][-1].column("SeriesLines:names").to_pylist()[0]
    lat = column_by_frame(data["metrics/latency_ms"], "Scalars:scalars")
    assert sorted(lat) == frames
    np.testing.assert_allclose([lat[k][names.index("track")] for k in frames],
                               [r.frontend.times_ms["track"] for r in seen], rtol=1e-9)


def test_plots_stay_live_while_flying(cfg, synthetic):
    """With columns of 0.25 s the plot samples leave at least every 0.25 s of capture time (plus
    a frame), each sample once, before the run ends."""
    camera, recs = synthetic
    stream = RecordingStream()
    lg = RerunLogger(stream, replace(VizParams.from_config(cfg), plot_batch_s=0.25), camera)
    sent_at = []                                        # frame being logged when inliers were sent
    for r in recs:
        before = sum(p == "metrics/inliers" for p, _ in stream.logged)
        lg.log(r)
        if sum(p == "metrics/inliers" for p, _ in stream.logged) > before:
            sent_at.append(r.frame_index)
    assert sent_at, "no plot sample sent before the end"
    gaps = np.diff([-1, *sent_at])
    assert gaps.max() <= round(0.25 * 30) + 1            # 30 Hz records
    assert recs[-1].frame_index - sent_at[-1] <= round(0.25 * 30) + 1
    lg.finish()
    rows = sum(len(cols[0].as_arrow_array()) for p, cols in stream.logged if p == "metrics/inliers")
    assert rows == len(recs)


def test_the_rejected_tracks_shown_at_every_frame_are_that_frames(cfg, synthetic, tmp_path):
    """Outliers come and go; what the viewer shows at frame k (the latest row at or before k,
    its latest-at rule) is frame k's outliers, also where frames without any send no row."""
    camera, recs = synthetic
    rng = np.random.default_rng(3)
    with_out = {3, 4, 9, 20, 21}
    recs = [replace(r, frontend=replace(r.frontend, outliers_px=rng.uniform(0, 400, (k % 3 + 1, 2))
                                        if r.frame_index in with_out else np.zeros((0, 2))))
            for k, r in enumerate(recs[:30])]
    path = tmp_path / "outliers.rrd"
    obs = observer.make_observer("none", path, cfg=cfg, camera=camera, lossless=True)
    for r in recs:
        obs.observe(r)
    obs.close()
    rows = column_by_frame(read_rrd(path)["world/drone/camera/outliers"], "Points2D:positions")
    assert len(rows) < len(recs)                        # frames of none after none send nothing
    for r in recs:
        shown = rows[max(f for f in rows if f <= r.frame_index)]
        np.testing.assert_allclose(np.asarray(shown, float).reshape(-1, 2), r.frontend.outliers_px, atol=1e-3)


def test_a_record_that_fails_part_way_keeps_what_was_drawn_at_its_own_frame(cfg, synthetic, tmp_path):
    """A malformed record (no command) fails in the pose part: its image and features are still
    recorded at its frame, the viewer counts one error, and the next frame is whole."""
    camera, recs = synthetic
    bad = replace(recs[6], cmd_body_mps=None)
    path = tmp_path / "failed.rrd"
    obs = observer.make_observer("none", path, cfg=cfg, camera=camera, lossless=True)
    for r in [*recs[:6], bad, *recs[7:10]]:
        obs.observe(r)
    obs.close()
    assert obs.stats()["errors"] == 1
    data = read_rrd(path)
    images = column_by_frame(data["world/drone/camera/image"], "EncodedImage:blob")
    assert sorted(images) == list(range(10))
    pos = column_by_frame(data["world/drone/camera/features"], "Points2D:positions")
    np.testing.assert_allclose(np.asarray(pos[6], float).reshape(-1, 2), recs[6].nav.points_px, atol=1e-3)
    np.testing.assert_allclose(np.asarray(pos[7], float).reshape(-1, 2), recs[7].nav.points_px, atol=1e-3)
    assert sorted(column_by_frame(data["world/drone/cmd_vel"], "Arrows3D:vectors")) == [k for k in range(10) if k != 6]
