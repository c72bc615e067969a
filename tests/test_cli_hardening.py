"""The commands under hostile use (issue 15): clean stops on SIGTERM and SIGHUP, outputs checked
before any work, every numeric option in range, a start pose off the floor or outside the
geofence refused, and no traceback reaching the user (one line, `--debug` for the traceback).

The refusals run the real command in a fresh process (tests/bounded_run.py: exit 2, one line, no
traceback, within a hang bound and 300 MB); the signals go to real subprocesses.
"""
from __future__ import annotations

import contextlib
import io
import json
import logging
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from bounded_run import run_cli
from drivers.synthetic import textured_floor
from groundstation.cli import configure_output, main, without_traceback
from groundstation.config import ConfigError
from groundstation.mission import check_start, load_mission

ROOT = Path(__file__).resolve().parent.parent
WORLD = ROOT / "configs" / "worlds" / "test_gap_detour.yaml"
MISSION = ROOT / "configs" / "missions" / "test_gap_detour.yaml"


def sim_args(out, *extra, world=WORLD, mission=MISSION):
    return ["sim", "--world", world, "--mission", mission, "--out", out, *extra]


def write_world_with_start(tmp_path: Path, x: float, y: float) -> Path:
    text = WORLD.read_text().replace("start: [1.5, 1.8, 0.0]", f"start: [{x}, {y}, 0.0]")
    assert f"start: [{x}, {y}, 0.0]" in text
    p = tmp_path / "world.yaml"
    p.write_text(text)
    return p


def short_mission(tmp_path: Path, extra: str = "", timeout_s: float = 1.0) -> Path:
    p = tmp_path / "short.yaml"
    p.write_text(f"name: short\naltitude_m: 1.0\nspeed_mps: 0.4\narrival_radius_m: 0.15\n"
                 f"waypoints: [[6.5, 1.8]]\ntimeout_s: {timeout_s}\n{extra}")
    return p


# ---- outputs checked before any work -----------------------------------------------------------
def test_sim_out_that_is_a_file_or_unwritable_is_refused_before_the_run(tmp_path):
    existing = tmp_path / "a_file"
    existing.write_text("x")
    for out, says in ((existing, "exists and is not a folder"), ("/proc/x", "cannot create the folder /proc/x")):
        r = run_cli(sim_args(out))
        assert r.refused_cleanly() and "--out: " in r.stderr and says in r.stderr, r
        assert r.seconds < 10                    # refused, not simulated (a run takes longer)


def test_output_folder_checks_create_nothing(tmp_path):
    from groundstation.cli import UsageError
    from groundstation.cli._outputs import check_output_dir
    nested = tmp_path / "a" / "b" / "c"
    assert check_output_dir("--out", str(nested)) == nested and not (tmp_path / "a").exists()
    assert list(tmp_path.iterdir()) == []                       # the probe is gone too
    (tmp_path / "f").write_text("x")
    with pytest.raises(UsageError, match=r"cannot create the folder .*f/sub \(.*f is not a folder\)"):
        check_output_dir("--out", str(tmp_path / "f" / "sub"))


def test_sim_and_replay_refuse_an_rrd_that_cannot_be_written(tmp_path):
    r = run_cli(sim_args(tmp_path / "out", "--rrd", "/proc/x.rrd"))
    assert r.refused_cleanly() and "--rrd: cannot write /proc/x.rrd" in r.stderr, r
    assert not (tmp_path / "out" / "summary.json").exists()
    video = tmp_path / "v.avi"
    write_video(video, 10)
    r = run_cli(["replay", "--camera", f"file:{video}", "--rrd", "/proc/x.rrd"])
    assert r.refused_cleanly() and "--rrd: cannot write /proc/x.rrd" in r.stderr, r
    r = run_cli(["replay", "--camera", f"file:{video}", "--rrd", tmp_path / "missing" / "x.rrd"])
    assert r.refused_cleanly() and "does not exist" in r.stderr, r


def test_a_late_write_failure_keeps_the_results_in_a_named_fallback_folder(tmp_path):
    """/proc accepts no new folder, even for root: the failure the check guards against."""
    from groundstation.cli._runs import Scenario, run_one
    from groundstation.cli.sim import write_outputs_or_fallback
    from groundstation.config import load_config

    mission = short_mission(tmp_path)
    cfg = load_config()
    result, world, m = run_one(Scenario(cfg, str(WORLD), str(mission), "mocap"), seed=3)
    written, error = write_outputs_or_fallback(Path("/proc/x"), [result], world, m, cfg, "title")
    try:
        assert error and written != Path("/proc/x") and written.name.startswith("groundstation-sim-")
        summary = json.loads((written / "summary.json").read_text())
        assert summary["frames"] == result.summary["frames"] > 0
        assert {p.name for p in written.iterdir()} == {"summary.json", "trajectory.csv", "config.yaml", "report.png",
                                                     "texture_map.npz"}   # the planner is on by default
    finally:
        for p in written.iterdir():
            p.unlink()
        written.rmdir()


# ---- numeric options ---------------------------------------------------------------------------
@pytest.mark.parametrize("extra, says", [
    (["--trials", "0"], "--trials: expected an integer in [1, 10000], got 0"),
    (["--jobs", "0"], "--jobs: expected an integer in [1, 256], got 0"),
    (["--seed", "-1"], "--seed: expected an integer in [0, 4294967295], got -1"),
    (["--lambda", "nan"], "--lambda: expected a value in [0, 1], got nan"),
    (["--lambda", "1.5"], "--lambda: expected a value in [0, 1], got 1.5"),
    (["--study-trials", "0"], "--study-trials"),
    (["--trials", "many"], "argument --trials: invalid int value: 'many' (see groundstation sim --help)"),
])
def test_sim_numeric_options(tmp_path, extra, says):
    r = run_cli(sim_args(tmp_path / "out", *extra))
    assert r.refused_cleanly() and says in r.stderr, r
    assert not (tmp_path / "out").exists()          # checked before anything, the folder too


@pytest.mark.parametrize("extra, says", [
    (["--goal-dir", "1e300"], "--goal-dir: expected degrees in [-360, 360], got 1e+300"),
    (["--goal-dir", "nan"], "--goal-dir"),
    (["--speed", "-0.1"], "--speed: expected m/s in [0, 10], got -0.1"),
    (["--speed", "inf"], "--speed"),
    (["--max-frames", "-1"], "--max-frames: expected an integer in [0, 1000000000] (0 = all), got -1"),
])
def test_replay_numeric_options_are_checked_before_the_video_is_opened(tmp_path, extra, says):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(["replay", "--camera", f"file:{tmp_path / 'missing.avi'}", *extra])
    assert code == 2 and err.getvalue().count("\n") == 1 and says in err.getvalue(), err.getvalue()


@pytest.mark.parametrize("frames", ["1", "-3", "100001", "10000000", "1e3", "nan"])
def test_bench_frames_are_refused_before_anything_is_allocated(frames):
    """Frames are made or decoded one at a time (memory does not grow with N), but N is bounded
    (MAX_FRAMES, an hour of video) and must be a whole number: one line, exit 2."""
    r = run_cli(["bench", "--frames", frames])
    assert r.refused_cleanly() and "--frames: expected a whole number from 2 to 100000" in r.stderr, r


# ---- the start pose ----------------------------------------------------------------------------
def test_sim_refuses_a_start_off_the_floor_or_outside_the_geofence(tmp_path):
    off = write_world_with_start(tmp_path, 9.0, 1.8)
    r = run_cli(sim_args(tmp_path / "out", world=off))
    assert r.refused_cleanly() and "start: [9, 1.8] is off the floor (x 0..8.5, y 0..5.5)" in r.stderr, r
    inside_floor = write_world_with_start(tmp_path, 0.5, 1.8)
    fenced = short_mission(tmp_path, "geofence: [1.0, 1.0, 8.0, 5.0]\n")
    r = run_cli(sim_args(tmp_path / "out", world=inside_floor, mission=fenced))
    assert r.refused_cleanly() and "is outside the mission's geofence [1, 1, 8, 5]" in r.stderr, r
    assert not (tmp_path / "out" / "summary.json").exists()


def test_check_start_is_the_supervisors_geofence_test():
    m = load_mission(MISSION)
    floor = (0.0, 8.5, 0.0, 5.5)
    check_start((1.5, 1.8), m, floor_extent_m=floor)
    check_start((0.0, 5.5), m, floor_extent_m=floor)              # on the edge: inside, as the supervisor says
    with pytest.raises(ConfigError, match="off the floor"):
        check_start((-0.01, 1.0), m, floor_extent_m=floor)
    with pytest.raises(ConfigError, match="the floor's extent.*less the margin 0.2 m"):
        check_start((0.1, 1.0), m, floor_extent_m=floor, geofence_margin_m=0.2)
    with pytest.raises(ConfigError, match="finite"):
        check_start((float("nan"), 1.0), m)
    check_start((100.0, 100.0), m)                                # no floor, no fence: nothing to refuse


# ---- clean stops -------------------------------------------------------------------------------
def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _popen(argv):
    return subprocess.Popen([sys.executable, "-m", "groundstation", *map(str, argv)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)


def _first_line(stream, timeout_s: float = 15.0) -> str:
    got = []
    reader = threading.Thread(target=lambda: got.append(stream.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    return got[0] if got else ""


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT], ids=lambda s: s.name)
def test_sim_crazyflie_stops_cleanly_on_each_signal_after_the_hostile_datagrams(sig):
    from test_sim_crazyflie_packets import TRIGGERS, Peer, cflib_connects_and_reads_a_param
    port = _free_port()
    server = _popen(["sim-crazyflie", "--port", port, "--no-mocap"])
    try:
        assert _first_line(server.stdout) == f"listening on udp://127.0.0.1:{port}\n"
        peer = Peer(port)
        for data in TRIGGERS.values():
            peer.send(data)
        assert peer.ping()
        peer.close()
        assert cflib_connects_and_reads_a_param(f"udp://127.0.0.1:{port}")
        server.send_signal(sig)
        code = server.wait(10.0)
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()
    err = server.stderr.read()
    assert code == 0, err
    assert f"groundstation sim-crazyflie: stopped ({sig.name})" in err and "Traceback" not in err


def write_video(path: Path, frames: int, size=(320, 240)) -> None:
    w, h = size
    floor = textured_floor(h + 8, w + 4 * frames + 8, seed=5)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (w, h))
    assert writer.isOpened()
    for k in range(frames):
        writer.write(cv2.cvtColor(np.ascontiguousarray(floor[4:4 + h, 4 * k:4 * k + w]), cv2.COLOR_GRAY2BGR))
    writer.release()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=lambda s: s.name)
def test_realtime_replay_stops_cleanly_and_keeps_its_outputs(tmp_path, sig):
    video = tmp_path / "long.avi"
    write_video(video, 300)                                  # 10 s in real time
    rrd = tmp_path / "replay.rrd"
    p = _popen(["replay", "--camera", f"file:{video}", "--realtime", "--viewer", "none", "--rrd", rrd, "--json"])
    try:
        assert "in real time" in _first_line(p.stderr)
        time.sleep(1.5)
        p.send_signal(sig)
        out, err = p.communicate(timeout=15.0)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err                          # as Ctrl-C
    result = json.loads(out)                                 # still exactly one JSON object
    assert result["interrupted"] == sig.name and 5 < result["frames"] < 300
    assert f"stopped by {sig.name} after {result['frames']} frames" in err and "Traceback" not in err
    assert rrd.stat().st_size > 0


# ---- no traceback reaches the user -------------------------------------------------------------
def test_an_internal_error_is_one_line_with_a_hint_and_debug_shows_the_traceback(monkeypatch):
    import groundstation.cli.bench as bench

    def broken(_args):
        raise RuntimeError("something inside broke\nsecond line")

    monkeypatch.setattr(bench, "run", broken)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["bench"]) == 1
    assert err.getvalue() == ("groundstation bench: internal error: RuntimeError: something inside broke "
                              "(run again with --debug for the traceback)\n")
    for argv in (["--debug", "bench"], ["bench", "--debug"]):
        with pytest.raises(RuntimeError, match="something inside broke"):
            main(argv)


def test_a_thread_that_dies_is_one_line(monkeypatch):
    import groundstation.cli.bench as bench

    def run(_args):
        t = threading.Thread(target=lambda: 1 / 0, name="Worker")
        t.start()
        t.join()
        return 0

    monkeypatch.setattr(bench, "run", run)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["bench"]) == 0
    assert err.getvalue() == ("groundstation: internal error in thread Worker: ZeroDivisionError: division by zero "
                              "(run again with --debug for the traceback)\n")


CFLIB_MESSAGE = ("Got link error callback [Error communicating with the Crazyflie\nException:[Errno 111] "
                 "Connection refused\n\nTraceback (most recent call last):\n  File \"udpdriver.py\", line 285, "
                 "in run\n    packet = self._socket.recv(1024)\n             ^^^^^^^^\nConnectionRefusedError: "
                 "[Errno 111] Connection refused\n] in state [1]")


def test_cflib_log_tracebacks_are_one_line_unless_debug():
    assert without_traceback(CFLIB_MESSAGE) == ("Got link error callback [Error communicating with the Crazyflie "
                                                "Exception:[Errno 111] Connection refused ] in state [1]")
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            configure_output(debug=False)
            logging.getLogger("cflib.crazyflie").error("%s", CFLIB_MESSAGE)
            configure_output(debug=True)
            logging.getLogger("cflib.crazyflie").error("%s", CFLIB_MESSAGE)
    finally:
        configure_output(debug=False)
    lines = err.getvalue().splitlines()
    assert lines[0] == "cflib: " + without_traceback(CFLIB_MESSAGE)
    assert "Traceback (most recent call last):" in lines[1:]         # --debug: the whole message


def test_a_refused_connection_prints_no_cflib_traceback():
    """The real cflib connecting to a port where nothing listens (as `fly` does): one line each."""
    from drivers.crazyflie.config import LinkConfig
    from drivers.crazyflie.connect import open_crazyflie
    from drivers.crazyflie.errors import LinkError
    from groundstation.config import load_config

    cfg = load_config()
    cfg["link"]["connect_retries"] = 0
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        configure_output(debug=False)
        with pytest.raises(LinkError):
            open_crazyflie(f"udp://127.0.0.1:{_free_port()}", LinkConfig.from_config(cfg))
        time.sleep(0.2)
    text = err.getvalue()
    assert "Traceback" not in text and "cflib: Got link error callback" in text, text
    assert all(len(line) < 320 for line in text.splitlines())
