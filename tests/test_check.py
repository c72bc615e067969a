"""`groundstation check`, the pre-flight check without taking off: every simulated part found
healthy; a silent link, a motion capture that answers nothing and one that answers but streams
nothing, and a camera of static reported unhealthy (exit 1) within bounded time; bad input exit
2 in one line; a termination signal is a clean stop (exit 130)."""
import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
WORLD = ROOT / "configs/worlds/test_gap_detour.yaml"
MISSION = ROOT / "configs/missions/test_faults.yaml"
BOUND_S = 15.0                     # the bound for an unanswered or silent mocap


def _check(*args, timeout=60):
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "groundstation", "check", *map(str, args)], capture_output=True,
                       text=True, timeout=timeout)
    return r, time.monotonic() - t0


def _silent_udp() -> socket.socket:
    """A bound UDP socket that never answers (a Crazyflie or a mocap stream that is silent)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def test_every_simulated_part_is_healthy():
    r, _dt = _check("--sim", "--world", WORLD, "--mission", MISSION, "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    out = json.loads(r.stdout)
    assert out["ok"] and set(out["parts"]) == {"camera", "mocap", "link", "mission"}
    cam, mocap, link = out["parts"]["camera"], out["parts"]["mocap"], out["parts"]["link"]
    assert cam["ok"] and cam["rate_hz"] > 24 and cam["size_px"] == [720, 480] and cam["gate_pass"] == 1.0
    assert mocap["ok"] and mocap["tracked"] and 80 <= mocap["rate_hz"] <= 120 and mocap["age_ms"] < 50
    assert np.allclose(mocap["position_m"][:2], [1.5, 1.8], atol=0.01)      # the world's start
    assert link["ok"] and link["battery_v"] > 3.7 and link["latency_ms"] < 50 and abs(link["yaw_error_deg"]) < 5
    assert out["parts"]["mission"]["ok"] and out["warnings"] == []


def test_a_silent_link_and_an_unanswered_mocap_are_unhealthy_in_bounded_time():
    with _silent_udp() as s:
        port = s.getsockname()[1]
        r, dt = _check("--uri", f"udp://127.0.0.1:{port}", "--mocap", "optitrack://127.0.0.1", "--json")
    assert r.returncode == 1, r.stdout + r.stderr
    out = json.loads(r.stdout)
    assert not out["ok"] and not out["parts"]["link"]["ok"] and not out["parts"]["mocap"]["ok"]
    assert "nothing answered" in out["parts"]["link"]["detail"]
    assert "no answer" in out["parts"]["mocap"]["detail"] and out["parts"]["mocap"]["tracked"] is False
    assert dt < BOUND_S and "Traceback" not in r.stderr


def test_a_mocap_that_answers_but_streams_nothing_and_a_camera_of_static_are_unhealthy(tmp_path):
    from groundstation.interfaces import Frame
    from ui.videolog import VideoLog
    rng = np.random.default_rng(1)
    v = VideoLog(tmp_path, 30.0)
    for i in range(120):                                # 4 s of receiver static (white noise)
        v.frame(Frame(rng.integers(0, 255, (480, 720), np.uint8), i / 30.0, i))
    v.close()
    with _silent_udp() as s:
        port = s.getsockname()[1]
        r, dt = _check("--mocap", f"sim://127.0.0.1:{port}", "--camera", f"file:{tmp_path / 'camera.avi'}")
    assert r.returncode == 1, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    cam = next(x for x in lines if x.startswith("camera:"))
    assert cam.startswith("camera: FAIL") and "gate passed 0 %" in cam and "snow" in cam
    assert next(x for x in lines if x.startswith("mocap:")).startswith("mocap: FAIL") and "no pose stream" in r.stdout
    assert lines[-1] == "check: NOT ready to fly" and dt < BOUND_S


def test_bad_input_is_one_line_exit_2():
    for args, expected in ((["--sim"], "--world"), (["--camera", "sim"], "simulated Crazyflie"),
                           (["--sim", "--world", WORLD, "--uri", "udp://127.0.0.1:1"], "leave out"),
                           (["--sim", "--world", WORLD, "--mission", "/no/such.yaml"], "such.yaml")):
        r, _dt = _check(*args)
        assert r.returncode == 2, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and expected in r.stderr, r.stderr


def test_sigterm_stops_a_check_cleanly():
    with _silent_udp() as s:
        port = s.getsockname()[1]
        p = subprocess.Popen([sys.executable, "-m", "groundstation", "check", "--uri", f"udp://127.0.0.1:{port}"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(1.5)                                 # connecting (it would wait link_timeout_s)
        t0 = time.monotonic()
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=30)
    assert p.returncode == 130, err
    assert "stopped by SIGTERM" in out and "link: FAIL: not checked (interrupted)" in out and "Traceback" not in err
    assert time.monotonic() - t0 < 5.0


def test_the_factory_radio_address_is_warned_about():
    r, _dt = _check("--uri", "radio://0/80/2M/E7E7E7E7E7")      # no Crazyradio here: the link fails too
    assert r.returncode == 1
    assert "warning: link: the radio address is the factory default E7E7E7E7E7" in r.stdout
