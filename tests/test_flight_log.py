"""The flight log (ui/flightlog.py, ui/videolog.py) and the exit status of `fly`: a flight killed
with `kill -9` keeps its telemetry, events, video and recording readable and loses at most the
last second; the recorded video replays through the method like the flight; the writers never
hold a half line; bad input is refused in one line before anything connects (exit 2); an
unreachable Crazyflie is one line, no traceback (exit 1)."""
import csv
import json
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

ROOT = Path(__file__).resolve().parent.parent
WORLD = ROOT / "configs/worlds/test_gap_detour.yaml"
FAULTS_MISSION = ROOT / "configs/missions/test_faults.yaml"
FENCE_MISSION = ROOT / "configs/missions/test_fence.yaml"


def _gs(*args, timeout=60, cwd=None):
    return subprocess.run([sys.executable, "-m", "groundstation", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


def _video_frames(path: Path) -> int:
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.isOpened():
        ok, _img = cap.read()
        if not ok:
            break
        n += 1
    cap.release()
    return n


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_kill_9_in_flight_keeps_the_log_readable_and_loses_at_most_a_second(tmp_path):
    from rerun.chunk import RrdReader
    from ui.flightlog import read_events, read_telemetry
    p = subprocess.Popen([sys.executable, "-m", "groundstation", "fly", "--sim", "--world", str(WORLD),
                          "--mission", str(FAULTS_MISSION), "--viewer", "none", "--log-dir", str(tmp_path / "logs")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    flying = threading.Event()
    lines: list[str] = []

    def read():
        for line in p.stderr:
            lines.append(line)
            if "flying the mission" in line:
                flying.set()

    threading.Thread(target=read, daemon=True).start()
    try:
        assert flying.wait(90.0), "".join(lines)
        time.sleep(4.0)
        t_kill = time.time()
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    (folder,) = (tmp_path / "logs").iterdir()
    assert not (folder / "summary.json").exists()                # it really died in flight
    rows = read_telemetry(folder)
    with open(folder / "telemetry.csv", newline="") as fh:
        raw = list(csv.reader(fh))
    assert len(raw) == len(rows) + 1 and all(len(r) == len(raw[0]) for r in raw)   # no half row on disk
    flying_rows = [r for r in rows if r["state"] == "FLYING"]
    assert len(flying_rows) > 60
    assert t_kill - float(rows[-1]["wall_time"]) <= 1.0          # at most the last second lost
    events = read_events(folder)
    assert len(events) == len((folder / "events.jsonl").read_text().splitlines())    # every line whole
    names = [e["event"] for e in events]
    assert "flying the mission" in names and "TAKEOFF_DONE" in names
    assert t_kill - events[-1]["wall_time"] < 10.0
    frames = _video_frames(folder / "camera.avi")                # no index: FFmpeg reads it all the same
    with_frame = sum(1 for r in rows if r["frame_seq"])
    assert frames >= with_frame - 30, (frames, with_frame)      # at most a second of 30 Hz video lost
    index = (folder / "camera_frames.csv").read_text().splitlines()
    assert len(index) - 1 >= with_frame - 30
    images = sum(c.num_rows for c in RrdReader(str(folder / "flight.rrd")).stream()
                 if c.entity_path == "/world/drone/camera/image")
    assert images > 30                                           # the recording up to its last chunk
    listing = _gs("logs", "--log-dir", tmp_path / "logs")
    assert listing.returncode == 0 and "no summary (killed or still flying)" in listing.stdout, listing.stdout


def test_video_quality_adapts_to_the_byte_budget_and_the_file_reads_back(tmp_path):
    from groundstation.interfaces import Frame
    from ui.videolog import VideoLog
    rng = np.random.default_rng(3)
    v = VideoLog(tmp_path, 30.0, jpeg_quality=90, max_bytes_per_frame=20_000, min_jpeg_quality=30)
    for i in range(40):
        v.frame(Frame(rng.integers(0, 255, (240, 320), np.uint8), float(i) / 30.0, i))
    v.close()
    s = v.stats()
    assert s["frames"] == 40 and s["dropped"] == 0 and s["error"] is None
    q = [int(line.split(",")[3]) for line in (tmp_path / "camera_frames.csv").read_text().splitlines()[1:]]
    assert q[0] == 90 and q[-1] < 60                              # noise is expensive: the quality came down
    assert _video_frames(tmp_path / "camera.avi") == 40
    cap = cv2.VideoCapture(str(tmp_path / "camera.avi"))
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(30.0) and cap.get(cv2.CAP_PROP_FRAME_WIDTH) == 320


def test_log_readers_skip_a_cut_last_line(tmp_path):
    from ui.flightlog import FlightLog, list_logs, read_events, read_telemetry
    log = FlightLog.create(tmp_path, "my mission/../x")
    assert log.folder.parent == tmp_path and "/" not in log.folder.name[16:]
    t = time.monotonic()
    for k in range(5):
        log.step(t + k, {"state": "FLYING", "n_inliers": k, "x_est_m": 0.1 * k})
    log.event(t, "TAKEOFF_DONE")
    log.close()
    with open(log.folder / "telemetry.csv", "a") as fh:
        fh.write("9.0,123,FLY")                                  # a write cut by a kill
    with open(log.folder / "events.jsonl", "a") as fh:
        fh.write('{"t_s": 1.0, "eve')
    rows = read_telemetry(log.folder)
    assert [int(r["n_inliers"]) for r in rows] == [0, 1, 2, 3, 4]
    assert [e["event"] for e in read_events(log.folder)] == ["TAKEOFF_DONE"]
    (entry,) = list_logs(tmp_path)
    assert entry["summary"] is None and entry["partial"]["rows"] == 5


@pytest.mark.parametrize("extra, expected", [
    (["--fault", "camera-snow@"], "expected KIND"),
    (["--fault", "rain@2"], "unknown kind"),
    (["--fault", "packet-loss@2:3"], "needs =a probability"),
    (["--fault", "packet-loss=1.5@2"], "in (0, 1]"),
    (["--fault", "gust=9,0@2"], "at most 5"),
    (["--fault", "battery-low@2:3"], "takes no duration"),
    (["--fault", "camera-dropout@nan"], "finite"),
    (["--seed", "-1"], "--seed"),
], ids=["syntax", "kind", "value", "probability", "gust", "duration", "nan", "seed"])
def test_fly_refuses_bad_input_in_one_line_before_anything_connects(tmp_path, extra, expected):
    r = _gs("fly", "--sim", "--world", WORLD, "--viewer", "none", "--log-dir", tmp_path / "logs",
            "--mission", FAULTS_MISSION, *extra)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and expected in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "logs").exists()                      # nothing was started


def test_fly_refuses_a_start_or_waypoint_outside_the_geofence_and_faults_without_the_simulator(tmp_path):
    m = tmp_path / "out.yaml"
    m.write_text("name: out\naltitude_m: 0.6\nspeed_mps: 0.4\narrival_radius_m: 0.15\n"
                 "waypoints:\n  - [1.6, 4.0]\n  - [3.0, 4.0]\ngeofence: [0.5, 0.8, 2.5, 5.3]\n")
    r = _gs("fly", "--sim", "--world", WORLD, "--mission", m, "--viewer", "none", "--log-dir", tmp_path / "logs")
    assert r.returncode == 2 and "waypoint(s) 2 outside the geofence" in r.stderr, r.stderr
    m.write_text(m.read_text().replace("[0.5, 0.8, 2.5, 5.3]", "[2.0, 2.0, 5.0, 5.0]").replace("[3.0, 4.0]", "[3.0, 4.5]"))
    r = _gs("fly", "--sim", "--world", WORLD, "--mission", m, "--viewer", "none", "--log-dir", tmp_path / "logs")
    assert r.returncode == 2 and "outside the mission's geofence" in r.stderr, r.stderr
    r = _gs("fly", "--mission", FENCE_MISSION, "--camera", "file:x.avi", "--mocap", "mock", "--fault", "link-cut@1",
            "--viewer", "none", "--log-dir", tmp_path / "logs")
    assert r.returncode == 2 and "simulated parts" in r.stderr, r.stderr
    r = _gs("fly", "--mission", FENCE_MISSION, "--sim", "--world", WORLD, "--mocap", "none", "--state", "vo",
            "--fault", "mocap-dropout@1", "--viewer", "none", "--log-dir", tmp_path / "logs")
    assert r.returncode == 2 and "--mocap sim" in r.stderr, r.stderr
    r = _gs("fly", "--mission", FENCE_MISSION, "--sim", "--world", WORLD, "--viewer", "none", "--log-dir", "/proc/x")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--log-dir" in r.stderr, r.stderr


def _noise_video(path: Path, frames: int = 20) -> Path:
    from groundstation.interfaces import Frame
    from ui.videolog import VideoLog
    rng = np.random.default_rng(0)
    path.mkdir(parents=True, exist_ok=True)
    v = VideoLog(path, 30.0)
    for i in range(frames):
        v.frame(Frame(rng.integers(0, 255, (480, 720, 3), np.uint8), i / 30.0, i))
    v.close()
    return path / "camera.avi"


def test_fly_to_a_refused_port_is_one_line_and_the_summary_says_why(tmp_path):
    """Issue 15 item 8: cflib's own tracebacks (once per attempt) never reach the terminal; the
    summary holds the connect error, and fly exits 1 with the reason as its last line."""
    video = _noise_video(tmp_path / "video")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]                                # closed again: nothing listens there
    r = _gs("fly", "--mission", FENCE_MISSION, "--uri", f"udp://127.0.0.1:{port}", "--camera", f"file:{video}",
            "--mocap", "mock", "--viewer", "none", "--log-dir", tmp_path / "logs", timeout=120)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr and "cflib" not in r.stderr and "During handling" not in r.stderr, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("groundstation fly: ended early: connect: ") and "nothing is listening" in last
    (folder,) = (tmp_path / "logs").iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["end_reason"].startswith("connect: ") and "nothing is listening" in summary["end_reason"]
    assert [e["event"] for e in json.loads("[" + ",".join((folder / "events.jsonl").read_text().splitlines()) + "]")
            ][-1] == "end"
