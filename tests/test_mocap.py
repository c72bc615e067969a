"""Motion capture: the simulated mocap in simulated time, the `mock` backend of motioncapture,
the in-process `sim` source and the `sim://` stream of the simulated Crazyflie.

Rates and ages are checked on the clock that made them: simulated time, a `ManualClock`
injected into the `sim` source, or the stamps of the stream itself (a median spacing); the
wall clock only bounds waits (`WAIT_S`) and, from below, latencies. What a loaded machine does
to the real-time rate is not a property of this code; the health's verdict on a rate is tested
on an injected clock."""
from __future__ import annotations

import math
import subprocess
import sys
import time

import numpy as np
import pytest

from drivers.mocap import (MocapConfig, MocapError, MocapSource, MotionCaptureSource, open_mocap, parse_mocap_uri,
                           y_up_to_z_up)
from drivers.sim.mocap import SimMocap, SimMocapParams, SimMocapServer, open_sim_mocap
from groundstation.interfaces import Pose
from groundstation.rotations import quat_from_matrix
from helpers import ManualClock, wait_until

WAIT_S = 10.0           # wall-clock bound on a wait (a failure bound, not a figure)


def _stamps(src, n: int) -> np.ndarray:
    """The stamps of the next `n` distinct poses of a source (bounded waits)."""
    out, last = [], None
    for _ in range(n):
        p = src.wait_newer(last, WAIT_S)
        assert p is not None, "the pose stream stopped"
        out.append(p.t_s)
        last = p.t_s
    return np.array(out)


def _moving(t_s: float) -> Pose:
    """A body flying along x at 0.5 m/s, 1 m up."""
    return Pose(t_s, np.array([0.5 * t_s, 0.0, 1.0]))


def _run(m: SimMocap, t_end_s: float, step_s: float) -> list[tuple[float, Pose | None]]:
    out = []
    for k in range(int(round(t_end_s / step_s)) + 1):
        t = k * step_s
        out.append((t, m.poll(t)))
    return out


def test_sim_mocap_rate_latency_noise_in_simulated_time():
    m = SimMocap(_moving, rate_hz=100.0, noise_m=0.001, latency_s=0.02, seed=3)
    polls = _run(m, 2.0, 0.001)
    assert m.samples_measured == 201                        # t = 0, 0.01, ..., 2.00
    poses = {p.t_s: p for _, p in polls if p is not None}
    assert len(poses) == 199                                # the last two are still in flight at 2.0 s
    for t, p in polls:
        if p is None:
            assert t < 0.02                                 # nothing before the first arrival
        else:
            assert t - 0.03 - 1e-9 < p.t_s <= t - 0.02 + 1e-9   # the newest that arrived, 20 ms late
    err = np.array([p.position_m - _moving(p.t_s).position_m for p in poses.values()])
    assert np.all(np.abs(err.mean(axis=0)) < 0.0005)
    assert np.all((0.0007 < err.std(axis=0)) & (err.std(axis=0) < 0.0013))
    # a coarse poll (the 30 Hz loop) gets the newest pose that has arrived
    m2 = SimMocap(_moving, rate_hz=100.0, noise_m=0.0, latency_s=0.02)
    assert m2.poll(1.0 / 30).t_s == pytest.approx(0.01)


def test_sim_mocap_is_deterministic_for_a_seed_and_dropouts_pause_the_stream():
    a = [p for _, p in _run(SimMocap(_moving, noise_m=0.01, seed=7), 0.5, 0.005) if p is not None]
    b = [p for _, p in _run(SimMocap(_moving, noise_m=0.01, seed=7), 0.5, 0.005) if p is not None]
    c = [p for _, p in _run(SimMocap(_moving, noise_m=0.01, seed=8), 0.5, 0.005) if p is not None]
    assert all(np.array_equal(x.position_m, y.position_m) for x, y in zip(a, b))
    assert not all(np.array_equal(x.position_m, y.position_m) for x, y in zip(a, c))

    m = SimMocap(_moving, noise_m=0.0, latency_s=0.01, seed=1)
    m.inject_dropout(1.0, 1.5)
    for t, p in _run(m, 2.0, 0.005):
        if 1.0 + 0.01 <= t < 1.5 + 0.01:
            assert p.t_s == pytest.approx(0.99)             # the last pose before the dropout, ageing
        elif t >= 1.52:
            assert p.t_s >= 1.5
    assert m.samples_dropped == 50
    # noise draws continue through the dropout, so what follows it does not depend on it
    n1 = SimMocap(_moving, noise_m=0.01, seed=9)
    n2 = SimMocap(_moving, noise_m=0.01, seed=9)
    n2.inject_dropout(0.2, 0.3)
    assert np.array_equal(n1.poll(0.6).position_m, n2.poll(0.6).position_m)


def test_mock_backend_gives_the_configured_pose_at_its_rate():
    cfg = MocapConfig(body="cf1", mock_position_m=(0.5, -1.0, 0.25), connect_timeout_s=WAIT_S)
    with open_mocap("mock", cfg) as src:
        p = src.wait_newer(None, WAIT_S)
        assert p is not None and np.allclose(p.position_m, [0.5, -1.0, 0.25])
        assert np.allclose(p.quat_xyzw, [0, 0, 0, 1])
        # 100 Hz (mocap.mock_rate_hz) by the stamps the worker puts on its frames: 10.2 ms median
        # spacing measured, with the other core busy too (the mock sleeps a period per frame).
        spacing = np.median(np.diff(_stamps(src, 101)))
        assert 1.0 / cfg.mock_rate_hz - 0.001 <= spacing <= 1.5 / cfg.mock_rate_hz
        assert src.health().rate_hz > 0.0
        assert wait_until(lambda: src.health().age_s < cfg.max_age_s, WAIT_S)


def test_untracked_body_shows_in_health_and_latest_stays_empty():
    # motioncapture's mock streams "cf1"; the ground station asks for "cf9": frames, no body
    ghost = MotionCaptureSource("mock", "mock", {"rigid_bodies": "cf1(0,0,0,1,0,0,0)"}, MocapConfig(body="cf9"))
    try:
        assert ghost.connected.wait(WAIT_S)
        assert wait_until(lambda: ghost.health().frame_rate_hz > 0, WAIT_S)
        h = ghost.health()
        assert ghost.latest() is None and not h.healthy
        assert "'cf9' not tracked" in h.status and "cf1" in h.status
    finally:
        ghost.close()


def test_bad_uris_and_unanswered_systems_are_clear_errors():
    with pytest.raises(MocapError, match="expected optitrack://HOST"):
        parse_mocap_uri("natnet://10.0.0.1")
    with pytest.raises(MocapError, match="expected optitrack://HOST"):
        parse_mocap_uri("vicon://")
    assert parse_mocap_uri("qualisys://10.0.0.2:22223") == ("qualisys", "10.0.0.2", 22223)
    for sim_uri in ("sim", "sim://127.0.0.1:20850"):          # the real driver refuses the simulator's URIs
        with pytest.raises(MocapError, match="composition root"):
            open_mocap(sim_uri)
    with pytest.raises(MocapError, match="true pose"):
        open_sim_mocap("sim", MocapConfig())
    with pytest.raises(MocapError, match="not a simulated source"):
        open_sim_mocap("vicon://10.0.0.1", MocapConfig())
    with pytest.raises(MocapError, match="cannot resolve"):
        open_mocap("vicon://no-such-host.invalid", MocapConfig(connect_timeout_s=0.5))
    t0 = time.monotonic()
    with pytest.raises(MocapError, match="optitrack://127.0.0.1"):
        open_mocap("optitrack://127.0.0.1", MocapConfig(connect_timeout_s=0.5))   # nothing there
    # its own deadline (motioncapture alone would wait forever); the rest is the worker's start
    assert 0.5 <= time.monotonic() - t0 < 0.5 + WAIT_S


def test_y_up_remap():
    p, q = y_up_to_z_up([1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0])
    assert np.allclose(p, [1.0, -3.0, 2.0]) and np.allclose(q, [0, 0, 0, 1])
    a = math.radians(30.0)                                  # a turn about Y-up's vertical...
    _, q = y_up_to_z_up([0, 0, 0], [0.0, math.sin(a / 2), 0.0, math.cos(a / 2)])
    assert np.allclose(q, [0.0, 0.0, math.sin(a / 2), math.cos(a / 2)])     # ...is a yaw about z
    c, s = math.cos(a), math.sin(a)
    assert np.allclose(quat_from_matrix([[c, -s, 0], [s, c, 0], [0, 0, 1]]), q)


def test_health_follows_rate_and_age_on_an_injected_clock():
    now = [0.0]
    src = MocapSource("test", MocapConfig(max_age_s=0.05), clock=lambda: now[0])
    for k in range(100):                                    # 1 s at 100 Hz
        now[0] = k * 0.01
        src._frame(now[0])
        src._push(Pose(now[0], np.zeros(3)))
    assert src.health().healthy and src.health().rate_hz == pytest.approx(100, abs=1)
    now[0] += 0.2                                           # stream pauses
    h = src.health()
    assert not h.healthy and h.age_s == pytest.approx(0.2) and "old" in h.status
    for k in range(50):                                     # back, but at 50 Hz
        now[0] += 0.02
        src._frame(now[0])
        src._push(Pose(now[0], np.zeros(3)))
    assert not src.health().healthy and "below 80" in src.health().status


def test_sim_source_in_real_time_and_its_dropout():
    """The in-process `sim` source on a ManualClock: each step of the clock waits until the
    source's thread has taken the pose due then, so rates and stamps are exact."""
    clock = ManualClock()
    t0 = clock()
    params = SimMocapParams(latency_s=0.01, noise_m=0.0)
    cfg = MocapConfig()
    newest = lambda: (src.latest().t_s if src.latest() is not None else None)

    def until(t_s, expect_newest):
        clock.set(t_s)
        if expect_newest is not None:
            assert wait_until(lambda: newest() is not None and abs(newest() - expect_newest) < 1e-9, WAIT_S)

    with open_sim_mocap("sim", cfg, params, true_pose_fn=lambda t: _moving(t - t0), clock=clock) as src:
        for k in range(150):                    # 1.5 s: sample k measured at t0 + k/100, delivered 10 ms later
            until(t0 + 0.01 * k + 0.01, t0 + 0.01 * k)
        h = src.health()
        assert h.healthy and h.rate_hz == pytest.approx(100.0, abs=1.0), h
        p = src.latest()
        assert p.position_m[0] == pytest.approx(0.5 * (p.t_s - t0), abs=1e-9)   # stamped when measured
        assert clock() - p.t_s == pytest.approx(params.latency_s)                 # and delivered late
        src.inject_dropout(0.0, 0.4)            # samples measured in the next 0.4 s are lost
        until(t0 + 1.51, t0 + 1.50)             # the one measured just before still arrives
        for k in range(151, 160):
            until(t0 + 0.01 * k + 0.01, None)
        time.sleep(0.05)                        # let the source's thread look (it finds nothing new)
        assert newest() == pytest.approx(t0 + 1.50) and not src.health().healthy
        assert "old" in src.health().status
        for k in range(160, 190):
            until(t0 + 0.01 * k + 0.01, None)
        until(t0 + 1.91, t0 + 1.90)             # the first sample after the dropout
        assert src.latest().position_m[0] == pytest.approx(0.5 * 1.90)


def test_sim_stream_of_the_simulated_crazyflie():
    truth = Pose(0.0, np.array([1.0, 2.0, 0.3]), np.array([0.0, 0.0, math.sin(0.2), math.cos(0.2)]))
    server = SimMocapServer(lambda: Pose(time.monotonic(), truth.position_m, truth.quat_xyzw), port=0,
                            body="cf", noise_m=0.0, latency_s=0.01)
    try:
        port = server.address[1]
        with open_sim_mocap(f"sim://127.0.0.1:{port}", MocapConfig(body="cf", connect_timeout_s=WAIT_S)) as src:
            p = src.wait_newer(None, WAIT_S)
            assert np.allclose(p.position_m, truth.position_m) and np.allclose(p.quat_xyzw, truth.quat_xyzw)
            # stamped when measured: at least the stream's 10 ms latency before it is seen here
            assert 0.009 <= time.monotonic() - p.t_s < 1.0
            spacing = np.median(np.diff(_stamps(src, 51)))             # 100 Hz
            assert 0.009 <= spacing <= 0.015, spacing
            assert src.health().rate_hz > 0.0
        with open_sim_mocap(f"sim://127.0.0.1:{port}", MocapConfig(body="other", connect_timeout_s=WAIT_S)) as src:
            assert wait_until(lambda: "not tracked" in src.health().status, WAIT_S)
            assert src.latest() is None
    finally:
        server.close()
    with pytest.raises(MocapError, match="no pose stream"):
        open_sim_mocap(f"sim://127.0.0.1:{port}", MocapConfig(connect_timeout_s=0.3))


def test_the_real_driver_loads_nothing_of_the_simulator():
    code = ("import sys, drivers.mocap; "
            "sim = sorted(m for m in sys.modules if m.startswith('drivers.sim')); print(sim); assert not sim")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr
