"""Where the Rerun stream goes: none / serve / connect / spawn and the web viewer, against the
real bundled viewer where one is needed; the simulator with --viewer and --rrd."""
from __future__ import annotations

import csv
import math
import signal
import socket
import subprocess
import time

import numpy as np
import pytest

from groundstation import apf
from groundstation.camera_model import CameraModel
from ui import observer, overlays
from ui.sinks import SinkParams, open_sinks, stop_process, tcp_probe, viewer_binary
from viz_helpers import ISSUE_PATHS, PER_FRAME, REPO, column_by_frame, free_port, read_rrd, rgb_of, rows_by_frame
from viz_helpers import cfg, synthetic  # noqa: F401 (fixtures)


# ---- sinks ----------------------------------------------------------------------------------------
def test_none_without_file_is_a_no_op(cfg):
    obs = observer.make_observer("none", None, cfg=cfg, camera=CameraModel.from_config(cfg))
    assert isinstance(obs, observer.NullObserver)


def test_connect_without_viewer_returns_at_once(cfg, capsys):
    t0 = time.perf_counter()
    obs = observer.make_observer("connect", None, cfg=cfg, camera=CameraModel.from_config(cfg))
    assert time.perf_counter() - t0 < 1.5
    assert isinstance(obs, observer.NullObserver)
    assert "no viewer listening" in capsys.readouterr().err


def test_spawn_without_display_falls_back_to_serving(cfg, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    p = SinkParams.from_config(cfg)
    plan = open_sinks("spawn", None, SinkParams(**{**p.__dict__, "grpc_port": free_port()}))
    try:
        assert plan.viewer_process is None and plan.server_uri
        assert "no display" in plan.messages[0] and "open it with" in plan.messages[-1]
    finally:
        import rerun as rr
        rec = rr.RecordingStream("t")
        rec.set_sinks(*plan.sinks)
        rec.disconnect()


def paced(obs, recs, rate_hz: float = 30.0) -> None:
    """Feed records at the camera rate, as the loop does, and wait until all are logged."""
    for r in recs:
        obs.observe(r)
        time.sleep(1.0 / rate_hz)
    deadline = time.monotonic() + 10
    while obs.stats()["logged"] + obs.stats()["dropped"] < obs.stats()["received"] and time.monotonic() < deadline:
        time.sleep(0.02)
    assert obs.stats()["dropped"] == 0, obs.stats()


def _start_viewer_binary(args: list[str]) -> subprocess.Popen:
    exe = viewer_binary()
    assert exe is not None, "rerun-sdk ships rerun_cli/rerun"
    return subprocess.Popen([str(exe), *args], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def _stop(proc: subprocess.Popen) -> None:
    stop_process(proc, timeout_s=10.0, sig=signal.SIGINT)     # a --save receiver writes its file on SIGINT


def _wait_port(port: int, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not tcp_probe("127.0.0.1", port, 0.2):
        assert time.monotonic() < deadline, f"nothing listens on {port}"
        time.sleep(0.1)


def test_serve_late_viewer_gets_the_history(cfg, synthetic, tmp_path):
    """`serve`: the app hosts the gRPC server on 127.0.0.1; a viewer that comes late (here the
    bundled viewer as a display-less client that saves what it receives) still gets it all."""
    camera, recs = synthetic
    c = {**cfg, "viz": {**cfg["viz"], "grpc_port": free_port()}}
    obs = observer.make_observer("serve", None, cfg=c, camera=camera)
    port = c["viz"]["grpc_port"]
    paced(obs, recs[:20])
    _wait_port(port)
    time.sleep(0.5)                       # past the SDK's 200 ms batching: the history is served
    out = tmp_path / "late.rrd"
    client = _start_viewer_binary(["--save", str(out), "--port", str(free_port()), "--bind", "127.0.0.1",
                                   f"rerun+http://127.0.0.1:{port}/proxy"])
    try:
        paced(obs, recs[20:])
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:             # wait until the client has the last frame
            time.sleep(0.5)
            if out.exists() and out.stat().st_size > 200_000:
                try:
                    rows = column_by_frame(read_rrd(out)["world/drone/camera/image"], "EncodedImage:blob")
                    if len(rows) == len(recs):
                        break
                except Exception:
                    pass
    finally:
        obs.close()
        _stop(client)
    data = read_rrd(out)
    assert sorted(column_by_frame(data["world/drone/camera/image"], "EncodedImage:blob")) == list(range(len(recs)))
    # bound to loopback only: another local address does not answer
    other = [a for a in {i[4][0] for i in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET)}
             if not a.startswith("127.")]
    for addr in other:
        assert not tcp_probe(addr, port, 0.3)


def test_connect_to_a_running_viewer(cfg, synthetic, tmp_path):
    camera, recs = synthetic
    port = free_port()
    out = tmp_path / "received.rrd"
    receiver = _start_viewer_binary(["--save", str(out), "--port", str(port), "--bind", "127.0.0.1"])
    try:
        _wait_port(port)
        c = {**cfg, "viz": {**cfg["viz"], "connect_url": f"rerun+http://127.0.0.1:{port}/proxy"}}
        obs = observer.make_observer("connect", None, cfg=c, camera=camera)
        assert isinstance(obs, observer.VizObserver)
        paced(obs, recs[:10])
        obs.close()
        time.sleep(1.0)
    finally:
        _stop(receiver)
    frames = column_by_frame(read_rrd(out)["world/drone/camera/image"], "EncodedImage:blob")
    assert sorted(frames) == list(range(10))


def test_file_and_serve_both_get_every_frame(cfg, synthetic, tmp_path):
    """What `fly` does: serve and a file at once, records at the camera rate (the worker holds
    `viz.group_s` of them, then sends). The file and a viewer attached to the server both get
    every frame's image, features, outliers, field, zones, pose and plot samples, the same."""
    camera, recs = synthetic
    port = free_port()
    c = {**cfg, "viz": {**cfg["viz"], "grpc_port": port}}
    rrd = tmp_path / "flight.rrd"
    obs = observer.make_observer("serve", rrd, cfg=c, camera=camera)
    _wait_port(port)
    out = tmp_path / "viewer.rrd"
    client = _start_viewer_binary(["--save", str(out), "--port", str(free_port()), "--bind", "127.0.0.1",
                                   f"rerun+http://127.0.0.1:{port}/proxy"])
    try:
        paced(obs, recs)
    finally:
        obs.close()                       # the last group, the plots' last column, the footer
        time.sleep(1.0)                   # what the server sent at close reaches the client
        _stop(client)
    in_file, in_viewer = read_rrd(rrd), read_rrd(out)
    shown = [*PER_FRAME, "world/drone/camera/outliers", "world/trajectory", "metrics/lambda"]
    for p in shown:
        assert rows_by_frame(in_file[p]) == rows_by_frame(in_viewer[p]), p
    for p in PER_FRAME:
        assert sorted(rows_by_frame(in_file[p])) == list(range(len(recs))), p


# ---- the simulator with --viewer / --rrd ------------------------------------------------------------
def _sim(args: list[str]) -> None:
    from groundstation.cli import main

    assert main(["sim", *args]) == 0


@pytest.fixture(scope="module")
def short_mission(tmp_path_factory):
    d = tmp_path_factory.mktemp("mission")
    m = d / "short.yaml"
    # two legs on the textured part of the small test world: ~170 frames, ~2 s
    m.write_text("name: short\naltitude_m: 1.0\nspeed_mps: 0.4\narrival_radius_m: 0.15\n"
                 "waypoints:\n  - [2.2, 1.8]\n  - [1.4, 2.3]\n")
    return m


WORLD = REPO / "configs" / "worlds" / "test_gap_detour.yaml"


def test_simulated_run_recorded_with_rrd(short_mission, tmp_path, cfg):
    rrd = tmp_path / "sim.rrd"
    _sim(["--world", str(WORLD), "--mission", str(short_mission), "--out", str(tmp_path / "out"),
          "--rrd", str(rrd)])
    data = read_rrd(rrd)
    missing = [p for p in ISSUE_PATHS if p not in data]
    assert not missing, missing
    with open(tmp_path / "out" / "trajectory.csv") as f:
        rows = list(csv.DictReader(f))
    dropped = max(column_by_frame(data["metrics/viz_dropped"], "Scalars:scalars").values())[0]
    assert dropped <= 0.05 * len(rows)
    for p in ("world/drone/camera/image", "world/drone/camera/features", "world/drone/camera/field",
              "world/drone/camera/velocity"):
        frames = [f for rb in data[p]["temporal"] for f in rb.column("frame").to_pylist()]
        assert len(frames) == len(set(frames)), p                       # one row per frame
        assert len(frames) + dropped >= len(rows), p                    # every processed frame
    # colours follow the charges recomputed from what was recorded (positions, goal arrow)
    model = CameraModel.from_config(cfg)
    theta = math.radians(cfg["apf"]["theta_cs_hat_deg"])
    pos = column_by_frame(data["world/drone/camera/features"], "Points2D:positions")
    col = column_by_frame(data["world/drone/camera/features"], "Points2D:colors")
    vel = column_by_frame(data["world/drone/camera/velocity"], "Arrows2D:vectors")     # goal, feature, cmd
    goal = {f: v[0:1] for f, v in vel.items()}
    cmd = {f: v[2:3] for f, v in vel.items()}
    n = 0
    for f in list(pos)[::10]:
        p = np.asarray(pos[f], float).reshape(-1, 2)
        if len(p) == 0 or f not in col:
            continue
        q = apf.charges(p, goal[f][0], model.principal_point_px, theta)
        np.testing.assert_array_equal(rgb_of(col[f]), overlays.charge_colors(q))
        n += 1
    assert n >= 10
    # the command arrow is the navigator's v; mapped to the body frame it points where the sent
    # command points (sampled FLYING frames with a real command)
    by_t = {round(float(r["frame_t_s"]), 3): r for r in rows}
    times = cmd
    t_of = {}
    for rb in data["world/drone/camera/velocity"]["temporal"]:
        ns = rb.column("capture_time").to_numpy().astype("timedelta64[ns]").astype(np.int64)
        for fr, t in zip(rb.column("frame").to_pylist(), ns):
            t_of[fr] = t / 1e9
    compared = 0
    for f in sorted(times)[20::10]:
        row = by_t.get(round(t_of[f], 3))
        if row is None or row["state"] != "FLYING":
            continue
        sent = np.array([float(row["cmd_vx_mps"]), float(row["cmd_vy_mps"])])
        if np.hypot(*sent) < 0.05:
            continue
        body = model.image_dir_to_body(np.asarray(cmd[f][0], float))
        assert float(body @ sent) / np.hypot(*sent) > 0.999, (f, body, sent)
        compared += 1
    assert compared >= 5


def test_connect_without_viewer_leaves_the_sim_as_it_was(short_mission, tmp_path, cfg, capsys):
    """--viewer connect with nobody listening: the live view is off at once, said in one line (no
    gRPC client that could block 5 s and then stall, see test_connect_without_viewer_returns_at_once),
    and the run flies exactly what --viewer none flies. Compared by content, not by wall time."""
    port = free_port()
    conf = tmp_path / "c.yaml"
    conf.write_text(f"viz:\n  connect_url: rerun+http://127.0.0.1:{port}/proxy\n")
    base = ["--world", str(WORLD), "--mission", str(short_mission), "--config", str(conf)]
    _sim([*base, "--out", str(tmp_path / "none"), "--viewer", "none"])
    capsys.readouterr()
    _sim([*base, "--out", str(tmp_path / "conn"), "--viewer", "connect"])
    err = capsys.readouterr().err
    assert f"no viewer listening at 127.0.0.1:{port}; live view off" in err
    flown = [(tmp_path / d / "trajectory.csv").read_text() for d in ("none", "conn")]
    assert flown[0] == flown[1] and flown[0].count("\n") > 100


def test_web_viewer_is_served_on_loopback(cfg):
    import urllib.request

    import rerun as rr
    from ui.sinks import start_web_viewer

    p = SinkParams(**{**SinkParams.from_config(cfg).__dict__, "grpc_port": free_port(),
                      "web_viewer": True, "web_port": free_port()})
    plan = open_sinks("serve", None, p)
    rec = rr.RecordingStream("t")
    rec.set_sinks(*plan.sinks)
    start_web_viewer(plan, p)
    try:
        assert plan.web_process is not None, plan.messages
        _wait_port(p.web_port)
        with urllib.request.urlopen(f"http://127.0.0.1:{p.web_port}/", timeout=5) as resp:
            assert resp.status == 200 and b"<html" in resp.read(2000).lower()
        assert f"?url={plan.server_uri}" in plan.messages[-1]
    finally:
        stop_process(plan.web_process)
        rec.disconnect()
    assert plan.web_process.poll() is not None
