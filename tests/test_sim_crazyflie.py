"""The simulated Crazyflie, driven by the real cflib over real UDP sockets on loopback.

Every simulator binds its own free port (port 0, or a probed free port for the CLI), so tests
can run in parallel. cflib has no timeouts over UDP: every wait here has one.

Times are the firmware's: the simulated Crazyflie's clock (`vehicle_state().t_s`, the log
blocks' ticks, `supervisor_timing()`) follows the wall clock but pauses when its process is
starved, as a real Crazyflie's does not. So durations are streamed and watchdogs timed in
simulated time, and the wall clock only bounds how long a test may wait (`WAIT_S`, generous:
a loaded 2-core machine meets it every time). Speed is measured in bench/bench_link.py.
"""
from __future__ import annotations

import inspect
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import cflib.crtp
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig

from drivers.crazyflie import close_quietly
from drivers.sim.crazyflie import SimCrazyflie, toc
from drivers.sim.crazyflie.supervisor import SUPERVISOR_DT_S, WATCHDOG_LEVEL_S, WATCHDOG_LOCK_S
from groundstation.config import load_config
from helpers import wait_until as _wait_until

REPO = Path(__file__).resolve().parent.parent
WAIT_S = 10.0           # wall-clock bound on any wait for the simulator (a failure bound, not a figure)


@pytest.fixture(scope="module", autouse=True)
def _drivers():
    from cflib.crtp.udpdriver import UdpDriver
    if UdpDriver not in cflib.crtp.CLASSES:
        cflib.crtp.init_drivers()


class Session:
    """A cflib Crazyflie with its connection callbacks turned into events."""

    def __init__(self, uri: str, cache: str | None = None):
        self.cf = Crazyflie(rw_cache=cache)
        self.connected, self.fully, self.lost = threading.Event(), threading.Event(), threading.Event()
        self.console = []
        self.cf.connected.add_callback(lambda _u: self.connected.set())
        self.cf.fully_connected.add_callback(lambda _u: self.fully.set())
        self.cf.connection_lost.add_callback(lambda _u, _m: self.lost.set())
        self.cf.console.receivedChar.add_callback(self.console.append)
        self.t0 = time.monotonic()
        self.cf.open_link(uri)

    def wait_fully(self, timeout_s: float = WAIT_S) -> None:
        assert self.fully.wait(timeout_s), "not fully connected in time"

    def close(self):
        close_quietly(self.cf)         # cf.close_link() without its two 1 s receive timeouts


@pytest.fixture
def session_factory():
    made = []

    def make(uri, cache=None):
        s = Session(uri, cache)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def _stream(sim, send, sim_seconds, rate_hz=50.0):
    """Call `send()` at `rate_hz` until `sim_seconds` of the simulator's time have passed."""
    t_end_sim = sim.vehicle_state().t_s + sim_seconds
    deadline = time.monotonic() + WAIT_S + 5.0 * sim_seconds
    while sim.vehicle_state().t_s < t_end_sim:
        assert time.monotonic() < deadline, "the simulator's clock stopped"
        send()
        time.sleep(1.0 / rate_hz)


def _stream_hover(sim, cf, vx, z, sim_seconds):
    _stream(sim, lambda: cf.commander.send_hover_setpoint(vx, 0.0, 0.0, z), sim_seconds)


def test_connects_fully_and_a_second_connection_uses_the_toc_cache(sim, session_factory, tmp_path):
    cache = str(tmp_path / "toc")
    s1 = session_factory(sim.uri, cache)
    s1.wait_fully()
    assert s1.cf.log.toc.get_element_by_complete_name("stateEstimate.x") is not None
    assert s1.cf.param.get_value("locSrv.extPosStdDev") == str(struct.unpack("<f", struct.pack("<f", 0.01))[0])
    first = sim.stats()
    assert first["log_toc_item_requests"] == len(toc.LOG_TOC)
    assert first["param_toc_item_requests"] == len(toc.PARAM_TOC)
    s1.close()
    assert len(list(Path(cache).glob("*.json"))) == 2       # log and param TOC, keyed by CRC

    s2 = session_factory(sim.uri, cache)
    s2.wait_fully()
    second = sim.stats()
    assert second["log_toc_item_requests"] == first["log_toc_item_requests"]
    assert second["param_toc_item_requests"] == first["param_toc_item_requests"]
    assert s2.cf.param.toc.get_element_by_complete_name("supervisor.prefltTimeout").is_persistent()


def test_params_are_read_and_written_with_the_firmware_write_back(sim, session_factory):
    s = session_factory(sim.uri)
    s.wait_fully()
    p = s.cf.param
    assert float(p.get_value("pm.lowVoltage")) == pytest.approx(3.2, abs=1e-6)
    echoed = threading.Event()
    p.add_update_callback(group="pid_attitude", name="pitch_kd", cb=lambda _n, _v: echoed.set())
    p.set_value("pid_attitude.pitch_kd", 0.37)
    assert echoed.wait(WAIT_S)
    assert float(p.get_value("pid_attitude.pitch_kd")) == pytest.approx(0.37, abs=1e-6)
    assert sim.param("pid_attitude.pitch_kd") == pytest.approx(0.37, abs=1e-6)

    # stabilizer.estimator = 0 (auto): echoed as written, then the firmware stores the active type
    got = []
    ev = threading.Event()
    p.add_update_callback(group="stabilizer", name="estimator", cb=lambda _n, v: (got.append(v), ev.set()))
    p.set_value("stabilizer.estimator", 0)
    assert ev.wait(WAIT_S) and got[-1] == "0"
    ev.clear()
    assert _wait_until(lambda: sim.param("stabilizer.estimator") == 1, WAIT_S)   # at its next physics step
    p.request_param_update("stabilizer.estimator")
    assert ev.wait(WAIT_S) and got[-1] == "1"

    with pytest.raises(AttributeError):                     # read-only: cflib refuses it
        p.set_value("cpu.flash", 1)


def test_log_blocks_arrive_at_their_period_with_plausible_values(sim, session_factory):
    s = session_factory(sim.uri)
    s.wait_fully()
    fast, slow = [], []
    lf = LogConfig(name="fast", period_in_ms=20)
    for v in ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z"):
        lf.add_variable(v, "float")
    ls = LogConfig(name="slow", period_in_ms=100)
    ls.add_variable("pm.vbat", "float")
    ls.add_variable("pm.state", "int8_t")
    ls.add_variable("supervisor.info", "uint16_t")
    ls.add_variable("stateEstimate.z", "FP16")
    lf.data_received_cb.add_callback(lambda ts, d, _c: fast.append((ts, d)))
    ls.data_received_cb.add_callback(lambda ts, d, _c: slow.append((ts, d)))
    for lc in (lf, ls):
        s.cf.log.add_config(lc)
        lc.start()
    assert _wait_until(lambda: len(slow) >= 10, WAIT_S)      # 1 s of the firmware's time, or more
    lf.stop()
    ls.stop()
    # The firmware stamps each sample with its own tick (ms): every period, none lost, none
    # doubled, and the two blocks cover the same firmware time at their 5:1 ratio. (The first
    # sample of a block comes at the simulator's first physics step after START, off the grid.)
    fast_ms, slow_ms = [ts for ts, _ in fast][1:], [ts for ts, _ in slow][1:]
    assert set(np.diff(fast_ms)) == {20} and set(np.diff(slow_ms)) == {100}
    both = [t for t in slow_ms if fast_ms[0] <= t <= fast_ms[-1]]
    n_fast = sum(both[0] <= t <= both[-1] for t in fast_ms)
    assert len(both) >= 8 and n_fast in (5 * (len(both) - 1), 5 * (len(both) - 1) + 1)
    assert all(abs(d["stateEstimate.z"]) < 1e-6 for _, d in fast)      # on the floor
    for _, d in slow:
        assert 3.0 < d["pm.vbat"] <= 4.25
        assert d["pm.state"] == 0
    assert slow[-1][1]["supervisor.info"] & 0xE == 0xE      # auto-armed 160 ms after boot: can fly


def test_hover_moves_the_vehicle_and_the_watchdog_levels_then_locks(session_factory):
    with SimCrazyflie(port=0, battery_flight_time_s=30.0) as sim:
        s = session_factory(sim.uri)
        s.wait_fully()
        v_rest = sim.battery_v()
        _stream_hover(sim, s.cf, 0.0, 0.4, 1.0)
        x0 = sim.vehicle_state().position_m[0]
        _stream_hover(sim, s.cf, 0.3, 0.4, 2.0)             # 2 s of the firmware's time at 0.3 m/s
        st = sim.vehicle_state()
        assert 0.4 <= st.position_m[0] - x0 <= 0.6           # 0.6 m less the speed-up (0.48 m measured)
        assert st.velocity_mps[0] == pytest.approx(0.3, abs=0.03) and abs(st.position_m[1]) < 0.02
        assert st.position_m[2] > 0.3 and sim.supervisor_state() == "Flying"

        # Setpoints stop here. The firmware levels out 0.5 s after the newest one it got and
        # stops the motors (Locked) 2 s after it, at its 25 Hz supervisor tick, on its own clock.
        assert _wait_until(lambda: sim.supervisor_state() == "WarningLevelOut", WAIT_S)
        state, level_s, last_setpoint_s = sim.supervisor_timing()
        assert state == "WarningLevelOut"
        tick = SUPERVISOR_DT_S + sim.dt_s + 1e-9
        assert WATCHDOG_LEVEL_S < level_s - last_setpoint_s <= WATCHDOG_LEVEL_S + tick
        st = sim.vehicle_state()
        assert st.mode == "level" and st.position_m[2] > 0.3          # level, height kept
        assert _wait_until(lambda: sim.supervisor_state() == "Locked", WAIT_S)
        state, locked_s, newest_s = sim.supervisor_timing()
        assert newest_s == last_setpoint_s                  # nothing came meanwhile
        assert WATCHDOG_LOCK_S < locked_s - last_setpoint_s <= WATCHDOG_LOCK_S + SUPERVISOR_DT_S + tick  # free fall, then Locked
        assert sim.supervisor_info() & 0x40 and sim.vehicle_state().mode == "off"
        assert _wait_until(lambda: "locked" in "".join(s.console), WAIT_S)
        # battery: ~3 s of a 30 s flight time, measured at rest again
        assert sim.battery_v() < v_rest - 0.05

        _stream_hover(sim, s.cf, 0.0, 0.4, 0.3)             # Locked ignores setpoints
        assert sim.vehicle_state().mode == "off"
        sim.reboot()
        assert _wait_until(lambda: sim.supervisor_info() & 0x8, WAIT_S)   # can fly again


def test_high_level_commander_and_setpoint_priorities(sim, session_factory):
    s = session_factory(sim.uri)
    s.wait_fully()
    hl = s.cf.high_level_commander
    assert _wait_until(lambda: sim.supervisor_info() & 0x8, WAIT_S)   # can fly ~160 ms after boot
    hl.takeoff(0.5, 1.0)
    assert _wait_until(lambda: abs(sim.vehicle_state().position_m[2] - 0.5) < 0.05, WAIT_S)
    assert _wait_until(lambda: sim.supervisor_info() & 0x0311 == 0x0310, WAIT_S)  # flying, HL active, finished
    hl.go_to(0.4, 0.0, 0.5, 0.0, 1.0)
    assert _wait_until(lambda: abs(sim.vehicle_state().position_m[0] - 0.4) < 0.05, WAIT_S)

    _stream_hover(sim, s.cf, 0.0, 0.5, 0.4)                # low-level takes over (priority 2)
    # HL go_to without notify-stop: the planner starts but its setpoints are refused
    hl.go_to(0.0, 0.0, 0.5, 0.0, 0.5)
    _stream_hover(sim, s.cf, 0.0, 0.5, 0.6)
    assert sim.vehicle_state().position_m[0] > 0.3
    # notify-stop then go_to at once: the planner flies on from where the vehicle is
    s.cf.commander.send_notify_setpoint_stop()
    hl.go_to(0.0, 0.0, 0.5, 0.0, 1.0)
    assert _wait_until(lambda: abs(sim.vehicle_state().position_m[0]) < 0.05, WAIT_S)
    assert sim.supervisor_state() == "Flying"
    hl.land(0.0, 1.0)
    assert _wait_until(lambda: sim.vehicle_state().mode == "off", WAIT_S)
    assert _wait_until(lambda: sim.vehicle_state().position_m[2] < 0.01, WAIT_S)     # the last cm: falls
    assert not sim.supervisor_info() & 0x40


def test_arming_when_required_emergency_stop_and_hl_refused_while_blocked(session_factory):
    with SimCrazyflie(port=0, auto_arm=False) as sim:
        s = session_factory(sim.uri)
        s.wait_fully()
        replies = []
        s.cf.add_port_callback(8, lambda pk: replies.append(bytes(pk.data)))
        assert _wait_until(lambda: s.cf.supervisor.read_bitfield() & 0x1, WAIT_S)   # can be armed
        assert not s.cf.supervisor.read_bitfield() & 0xA                          # not armed, cannot fly
        s.cf.high_level_commander.takeoff(0.5, 1.0)
        assert _wait_until(lambda: replies, WAIT_S) and replies[-1][0] == 0x07 and replies[-1][3] == 16  # EBUSY
        s.cf.supervisor.send_arming_request(True)
        assert _wait_until(lambda: sim.supervisor_info() & 0xA == 0xA, WAIT_S)      # armed, can fly
        _stream_hover(sim, s.cf, 0.0, 0.4, 0.6)
        assert sim.vehicle_state().position_m[2] > 0.1
        # position setpoints (yaw in degrees), then world-frame velocity setpoints
        _stream(sim, lambda: s.cf.commander.send_position_setpoint(0.3, 0.2, 0.5, 45.0), 1.8)
        st = sim.vehicle_state()
        assert np.allclose(st.position_m, [0.3, 0.2, 0.5], atol=0.08) and abs(math.degrees(st.yaw_rad) - 45) < 5
        y0 = st.position_m[1]
        _stream(sim, lambda: s.cf.commander.send_velocity_world_setpoint(0.0, 0.3, 0.0, 0.0), 1.0)
        assert 0.15 < sim.vehicle_state().position_m[1] - y0 < 0.32   # +y in the world, whatever the yaw
        s.cf.supervisor.send_emergency_stop()
        assert _wait_until(lambda: sim.supervisor_info() & 0x40, WAIT_S)
        assert sim.vehicle_state().mode == "off"


def test_packet_lost_in_the_handshake_leaves_cflib_waiting(sim):
    """CRTP.md §1: the UDP driver never retransmits, so one lost reply stalls open_link for good."""
    sim.drop_next("down", 1, port=5)                        # the reply to the log RESET
    s = Session(sim.uri)
    try:
        assert not s.connected.wait(1.0)                    # unhindered, it takes ~20 ms
    finally:
        s.close()


def test_link_cuts_silent_goes_unnoticed_by_cflib_refused_is_reported(sim, session_factory):
    s = session_factory(sim.uri)
    s.wait_fully()
    sim.cut("silent")
    assert not s.lost.wait(1.2)                             # cflib's UDP driver has no timeout
    sim.restore()
    s.close()
    s2 = session_factory(sim.uri)
    s2.wait_fully()
    sim.cut("refuse")
    assert s2.lost.wait(WAIT_S), "connection_lost not fired"   # at its next ping (10/s): bench_link_loss times it


def test_scan_probe_is_answered_without_stealing_the_session(sim, session_factory):
    s = session_factory(sim.uri)
    s.wait_fully()
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.settimeout(WAIT_S)
    try:
        probe.sendto(b"\xff", ("127.0.0.1", sim.port))
        assert probe.recv(64) == b"\xff"
    finally:
        probe.close()
    pings = []
    s.cf.add_header_callback(lambda pk: pings.append(pk), 15, 0)
    assert _wait_until(lambda: len(pings) >= 2, WAIT_S)    # echoes still reach the cflib session


def _free_port_pair(offset: int = 1000) -> int:
    for _ in range(50):
        a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        a.bind(("127.0.0.1", 0))
        port = a.getsockname()[1]
        b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if port + offset > 65535:
                continue
            b.bind(("127.0.0.1", port + offset))
            return port
        except OSError:
            continue
        finally:
            a.close()
            b.close()
    raise RuntimeError("no free port pair")


# A script written the way cflib's own examples are (examples/logging/basiclog_sync.py for the
# SyncCrazyflie + SyncLogger part, examples/parameters/basicparam.py for the parameter part):
# nothing in it knows about this project; it only gets its URI from CFLIB_URI.
EXAMPLE = textwrap.dedent("""
    import logging
    import time

    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.log import LogConfig
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
    from cflib.crazyflie.syncLogger import SyncLogger
    from cflib.utils import uri_helper

    uri = uri_helper.uri_from_env(default='radio://0/80/2M/E7E7E7E7E7')

    logging.basicConfig(level=logging.ERROR)

    if __name__ == '__main__':
        cflib.crtp.init_drivers()

        lg_stab = LogConfig(name='Stabilizer', period_in_ms=10)
        lg_stab.add_variable('stabilizer.roll', 'float')
        lg_stab.add_variable('stabilizer.pitch', 'float')
        lg_stab.add_variable('stabilizer.yaw', 'float')
        lg_stab.add_variable('stateEstimate.x', 'float')
        lg_stab.add_variable('stateEstimate.y', 'float')

        cf = Crazyflie(rw_cache='./cache')
        with SyncCrazyflie(uri, cf=cf) as scf:
            with SyncLogger(scf, lg_stab) as logger:
                endTime = time.time() + 1
                for log_entry in logger:
                    timestamp = log_entry[0]
                    data = log_entry[1]
                    logconf_name = log_entry[2]
                    print('[%d][%s]: %s' % (timestamp, logconf_name, data))
                    if time.time() > endTime:
                        break

            def param_callback(name, value):
                print('Readback: {0}={1}'.format(name, value))

            scf.wait_for_params()
            print('pid_attitude.pitch_kd = %s' % cf.param.get_value('pid_attitude.pitch_kd'))
            cf.param.add_update_callback(group='pid_attitude', name='pitch_kd', cb=param_callback)
            cf.param.set_value('pid_attitude.pitch_kd', '0.25')
            time.sleep(0.5)
""")


def test_cli_serves_an_unmodified_cflib_example_and_stops_on_sigterm(tmp_path):
    port = _free_port_pair()
    world = tmp_path / "world.yaml"
    world.write_text("start: [1.5, -0.5, 90.0]\nfloor: whatever the simulator wants\n")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    server = subprocess.Popen([sys.executable, "-m", "groundstation", "sim-crazyflie", "--port", str(port),
                               "--world", str(world)], cwd=REPO, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = []
        reader = threading.Thread(target=lambda: line.append(server.stdout.readline()), daemon=True)
        reader.start()
        reader.join(30.0)                                   # a bound: startup takes ~1 s unloaded
        assert line == [f"listening on udp://127.0.0.1:{port}\n"]
        script = tmp_path / "basic_log_param.py"
        script.write_text(EXAMPLE)
        out = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True,
                             timeout=60, env=dict(env, CFLIB_URI=f"udp://127.0.0.1:{port}"))
        assert out.returncode == 0, out.stderr
        # (SyncLogger yields the LogConfig object itself as "logconf_name": the example prints its repr)
        rows = [l for l in out.stdout.splitlines() if "]: {'stabilizer.roll'" in l]
        # 1 s of the example's wall clock of a 10 ms block (100 rows unloaded), every row a
        # period of the firmware's clock after the one before
        assert len(rows) >= 20
        ticks_ms = [int(l[1:l.index("]")]) for l in rows]
        assert set(np.diff(ticks_ms[1:])) == {10}
        last = eval(rows[-1].split("]: ", 1)[1])            # the example prints the dict
        # placed at (1.5, -0.5) facing 90 deg, it boots believing kalman.initialX/Y/Yaw (0), as
        # the firmware's estimator does until something (extpos, a reset from mocap) tells it
        assert last["stateEstimate.x"] == pytest.approx(0.0, abs=1e-3)
        assert last["stateEstimate.y"] == pytest.approx(0.0, abs=1e-3)
        assert last["stabilizer.yaw"] == pytest.approx(0.0, abs=0.1)
        assert "pid_attitude.pitch_kd = 0.0" in out.stdout
        assert "Readback: pid_attitude.pitch_kd=0.25" in out.stdout
        assert (tmp_path / "cache").is_dir()
    finally:
        server.send_signal(signal.SIGTERM)
        try:
            rc = server.wait(15.0)
        except subprocess.TimeoutExpired:
            server.kill()
            raise
    assert rc == 0
    assert server.stdout.read() == ""                       # nothing else on stdout


def test_cli_refuses_a_bad_world_with_one_line(tmp_path):
    bad = tmp_path / "w.yaml"
    bad.write_text("start: [1.0, 2.0]\n")
    out = subprocess.run([sys.executable, "-m", "groundstation", "sim-crazyflie", "--port", "0", "--world", str(bad)],
                         cwd=REPO, capture_output=True, text=True, timeout=20,
                         env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "start: expected [x_m, y_m, yaw_deg]" in out.stderr
    assert "Traceback" not in out.stderr


def test_toc_crcs_follow_the_firmware_chain():
    # changing one entry's type must change the CRC (cflib would use a stale cached TOC otherwise)
    changed = list(toc.LOG_TOC)
    changed[0] = toc.LogVar(changed[0].group, changed[0].name, toc.FP16)
    assert toc.toc_crc(changed) != toc.LOG_CRC
    assert toc.LOG_CRC != toc.PARAM_CRC
    for i, e in enumerate(toc.LOG_TOC):
        assert 1 <= e.type <= 8 and len(toc.toc_item(i, e)) <= 30
    assert math.isfinite(struct.unpack("<e", toc.pack_log_value(toc.FP16, 1e9))[0])
    assert toc.pack_log_value(toc.I8, -1.7) == b"\xff"                  # C cast toward zero: -1


def test_constructor_defaults_are_the_configuration():
    """`SimCrazyflie()` in a test behaves as `groundstation sim-crazyflie` with the default file."""
    sim_cfg = load_config()["link"]["sim"]
    params = inspect.signature(SimCrazyflie).parameters
    shared = [k for k in sim_cfg if k in params]
    assert len(shared) >= 10
    assert {k: params[k].default for k in shared} == {k: sim_cfg[k] for k in shared}
