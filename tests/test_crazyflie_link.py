"""The ground station's Crazyflie link (drivers/crazyflie/), on the real cflib, against the
simulated Crazyflie over real UDP sockets on loopback. Each test has its own simulator on a
free port; every wait is bounded; every link is closed in `finally` (or by its `with`).

Clocks: flights and holds last a span of the simulator's (firmware) time, its log samples are
checked by their firmware ticks, and the detection of a silence is timed on an injected clock;
the wall clock bounds waits (`WAIT_S`) and, from below, timeouts and retries. The flights
and the tests of loss and false alarms talk to a simulated Crazyflie in a process of its own
(tests/sim_process.py), as a real one is a device of its own: in this process its starved
threads fell silent past the link's 0.2 s lost timeout on a loaded machine, and the link
rightly declared the silence a loss (then reconnected and landed the flight). Speed and detection times on
the wall clock are measured in bench/bench_link.py and bench/bench_link_loss.py."""
from __future__ import annotations

import math
import socket
import time
import warnings

import numpy as np
import pytest

from drivers.crazyflie import (BadUriError, CrazyflieLink, HandshakeStalledError, LinkConfig, LinkError,
                               LinkLostError, NoAnswerError, NoRadioError)
from drivers.mocap import MocapConfig
from drivers.sim.mocap import open_sim_mocap
from drivers.sim.crazyflie import SimCrazyflie, SimFaults
from groundstation.config import ConfigError, load_config
from groundstation.interfaces import VelocityCommand
from helpers import wait_until as _wait_until
from sim_process import ProcessSim, simulator_froze

FAST = dict(connect_retries=1, takeoff_speed_mps=0.6, landing_speed_mps=0.5, settle_timeout_s=1.5)
WAIT_S = 10.0           # wall-clock bound on a wait (a failure bound, not a figure)
EARLY_SILENCE_S = 0.05  # packets come every ~10 ms: a silence older than this when a freeze is asked is not its


@pytest.fixture
def cache(tmp_path):
    return tmp_path / "toc"


def _connect(sim, cache, **cfg):
    return CrazyflieLink.connect(sim.uri, LinkConfig(**{**FAST, **cfg}), toc_cache_dir=cache)


def _sim_wait(sim, sim_seconds, send=None, rate_hz=30.0):
    """Let `sim_seconds` of the simulator's time pass, calling `send()` at `rate_hz` meanwhile."""
    t_end = sim.vehicle_state().t_s + sim_seconds
    deadline = time.monotonic() + WAIT_S + 5.0 * sim_seconds
    while sim.vehicle_state().t_s < t_end:
        assert time.monotonic() < deadline, "the simulator's clock stopped"
        if send is not None:
            send()
        time.sleep(1.0 / rate_hz)


def _fly(link, sim, vx, sim_seconds, z=0.4):
    """Commands the way the flight loop hands them over, one per camera frame (30 Hz), for a
    span of the simulator's time."""
    _sim_wait(sim, sim_seconds, lambda: link.send_velocity(VelocityCommand(time.monotonic(), vx, 0.0, z)))


def _ready(sim):
    assert _wait_until(lambda: sim.supervisor_info() & 0x8, WAIT_S)     # can fly ~160 ms after boot


def _tick_steps_ms(samples) -> np.ndarray:
    return np.diff([s.tick_ms for s in samples])


def _newest_seq(link) -> int:
    """The number of the newest state sample (waiting, bounded, for the first)."""
    assert _wait_until(lambda: link.state_samples(0), WAIT_S)
    return link.state_samples(0)[-1].seq


def _losses_the_simulator_caused(link, sim, before_s: float = math.inf) -> list[str]:
    """One line for each loss declared before `before_s`, each of which must be a freeze of the
    simulated Crazyflie's process (tests/sim_process.py); any other fails the test."""
    spans = sim.frozen_spans()
    lines = []
    for loss in link.losses:
        if loss["t_lost_s"] < before_s:
            why = simulator_froze(loss, spans, link.config.lost_timeout_s)
            assert why is not None, f"a loss the simulated Crazyflie did not cause: {loss}"
            lines.append(why)
    return lines


class LinkGuard:
    """`with LinkGuard(link, sim) as guard:` around checks (a flight) that need the link up.

    Should the link be declared lost all the same, because the simulated Crazyflie's process
    froze (tests/sim_process.py), the checks inside give way to what the product does then,
    checked here: not flying, or reconnected and landed: motors stopped on the floor, not
    Locked; a warning gives the figures. Any other loss, or a failure without such a loss, fails the
    test. `guard.fault()` marks a fault the test makes itself (a cut): losses from then on are
    the test's to check."""

    def __init__(self, link, sim):
        self.link, self.sim = link, sim
        self.fault_s = math.inf

    def fault(self) -> None:
        self.fault_s = time.monotonic()

    def __enter__(self) -> "LinkGuard":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if not any(loss["t_lost_s"] < self.fault_s for loss in self.link.losses):
            return False                                    # no loss of ours: the flight's verdict
        why = _losses_the_simulator_caused(self.link, self.sim, self.fault_s)
        assert _wait_until(lambda: self.sim.vehicle_state().mode == "off", WAIT_S), why
        assert self.sim.vehicle_state().position_m[2] < 0.05 and self.sim.supervisor_state() != "Locked", why
        warnings.warn("; ".join(why) + ": the link was declared lost (and landed, if flying); this run's "
                      "checks of a link that holds say nothing")
        return True


def test_connect_health_telemetry_and_warm_toc_cache(process_sim, cache):
    sim = process_sim
    link = _connect(sim, cache)
    try:
        with LinkGuard(link, sim):
            assert link.attempts == 1
            assert _wait_until(lambda: link.battery() is not None and link.supervisor_info() is not None
                               and link.radio() is not None, WAIT_S)
            assert _wait_until(lambda: link.monitor.pings.summary()[0] is not None
                               and len(link.state_samples(0)) >= 60, WAIT_S)   # a few pings, 0.6 s of state
            h = link.health()
            assert h.state in ("ok", "stale") and h.lost_reason is None
            assert h.latency_ms is not None and 0.0 < h.latency_ms < 100.0   # loopback: ~2 ms unloaded
            assert h.ping_loss == 0.0 and h.link_quality == pytest.approx(100.0)
            assert h.log_rate_hz > 0.0
            assert np.median(_tick_steps_ms(link.state_samples(0))) == 10       # 100 Hz on the firmware's clock
            st = link.state()
            assert st is not None and np.allclose(st.position_m, 0.0, atol=1e-6)
            vbat, pm_state = link.battery()
            assert 4.0 < vbat <= 4.2 and pm_state == 0
            assert link.supervisor_info() & 0xE == 0xE                  # armed (auto), can fly
            assert link.radio()[1] == 1                                 # radio.isConnected
    finally:
        link.close()
    assert link.health().state == "closed"
    items = sim.stats()["log_toc_item_requests"]
    link = _connect(sim, cache)
    try:
        assert sim.stats()["log_toc_item_requests"] == items        # TOC from the cache (speed: bench_link)
    finally:
        link.close()


def test_nothing_listening_is_a_quick_no_answer(cache):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    t0 = time.monotonic()
    with pytest.raises(NoAnswerError, match="nothing is listening") as err:
        CrazyflieLink.connect(f"udp://127.0.0.1:{port}", LinkConfig(**FAST), toc_cache_dir=cache)
    # refused at once, so it did not wait for one attempt's timeout (8 s), let alone two
    assert time.monotonic() - t0 < LinkConfig().connect_timeout_s and "2 attempts" in str(err.value)
    assert not isinstance(err.value, HandshakeStalledError)


def test_silent_endpoint_is_no_answer_after_bounded_retries(sim, cache):
    sim.set_loss(1.0, 0.0)                                          # bound, but nothing comes back
    t0 = time.monotonic()
    with pytest.raises(NoAnswerError, match="nothing answered") as err:
        _connect(sim, cache, connect_timeout_s=0.4, connect_retries=2)
    elapsed = time.monotonic() - t0
    assert elapsed >= 3 * 0.4 and "3 attempts" in str(err.value)       # each attempt waited its timeout
    assert not isinstance(err.value, HandshakeStalledError)


def test_a_lost_handshake_packet_times_out_and_the_retry_connects(sim, cache):
    """cflib would wait forever for the lost reply (see test_sim_crazyflie); the link retries."""
    sim.drop_next("down", 1, port=5)                                # the reply to the log RESET
    t0 = time.monotonic()
    link = _connect(sim, cache, connect_timeout_s=1.0, connect_retries=2)
    try:
        assert link.attempts == 2
        assert time.monotonic() - t0 >= 1.0                          # the first attempt waited its timeout
    finally:
        link.close()


def test_a_handshake_that_keeps_stalling_is_reported_with_where_it_stalled(sim, cache):
    sim.drop_next("down", 1000, port=2)                             # every param reply
    with pytest.raises(HandshakeStalledError, match="param TOC") as err:
        _connect(sim, cache, connect_timeout_s=0.6, connect_retries=1)
    assert "2 attempts" in str(err.value)


def test_no_crazyradio_and_bad_uri_are_their_own_errors(cache):
    from cflib.drivers.crazyradio import get_serials
    try:
        dongles = get_serials()
    except Exception:                                               # no USB backend: no dongle either
        dongles = ()
    if dongles:
        pytest.skip(f"a Crazyradio is plugged in ({dongles}): cannot test its absence")
    with pytest.raises(NoRadioError, match="no Crazyradio found") as err:
        CrazyflieLink.connect("radio://0/80/2M/E7E7E7E7E7", LinkConfig(**FAST), toc_cache_dir=cache)
    assert "gave up after" not in str(err.value)                    # not retried: cannot help
    with pytest.raises(BadUriError):
        CrazyflieLink.connect("carrier-pigeon://home", LinkConfig(**FAST), toc_cache_dir=cache)


def test_streamed_flight_holds_across_a_pause_and_the_context_exit_lands(process_sim, cache):
    sim = process_sim                   # a flight: its own process (module docstring)
    _ready(sim)
    link = _connect(sim, cache)
    with LinkGuard(link, sim):
        with pytest.raises(RuntimeError, match="the flight loop failed"):
            with link:
                z = link.takeoff(0.4)
                assert z is not None and abs(z - 0.4) < 0.1
                x0 = sim.vehicle_state().position_m[0]
                _fly(link, sim, 0.3, 2.0)                           # 2 s of the firmware's time at 0.3 m/s
                st = sim.vehicle_state()
                assert 0.4 <= st.position_m[0] - x0 <= 0.6 and st.velocity_mps[0] == pytest.approx(0.3, abs=0.05)
                _sim_wait(sim, 1.0)                                 # no commands: the streamer holds
                st = sim.vehicle_state()
                assert sim.supervisor_state() == "Flying" and st.mode == "hover"
                assert np.linalg.norm(st.velocity_mps[:2]) < 0.1 and abs(st.position_m[2] - 0.4) < 0.1
                h = link.health()
                # 50 Hz on its schedule; what the firmware would notice is a gap of 0.5 s (level out)
                assert h.setpoint_rate_hz >= 25.0 and h.setpoint_max_gap_ms < 400.0
                raise RuntimeError("the flight loop failed")
        st = sim.vehicle_state()
        assert st.mode == "off" and st.position_m[2] < 0.05
        assert sim.supervisor_state() != "Locked"
        trace = [(port, chan, payload) for _t, port, chan, payload, _a in sim.setpoints() if port == 7]
        assert trace[-2] == (7, 0, b"\x00")                         # stop setpoint...
        assert trace[-1][:2] == (7, 1) and trace[-1][2][0] == 0     # ...then notify-setpoint-stop
        assert link.health().state == "closed"


def test_twenty_percent_loss_each_way_streamer_keeps_it_flying(process_sim, cache):
    """What an operator sees on a bad radio: the drone flies as commanded and holds when the
    commands pause, the link stays up, and the health shows the loss."""
    sim = process_sim
    _ready(sim)
    link = _connect(sim, cache)
    try:
        with LinkGuard(link, sim):
            link.takeoff(0.4)
            sim.set_loss(0.2, 0.2)
            x0 = sim.vehicle_state().position_m[0]
            _fly(link, sim, 0.3, 2.0)
            st = sim.vehicle_state()
            assert 0.4 <= st.position_m[0] - x0 <= 0.6 and st.velocity_mps[0] == pytest.approx(0.3, abs=0.05)
            _sim_wait(sim, 1.0)
            assert sim.supervisor_state() == "Flying"               # never levelled out or locked
            assert np.linalg.norm(sim.vehicle_state().velocity_mps[:2]) < 0.1
            h = link.health()
            assert h.state in ("ok", "stale") and not link.lost.is_set() and link.losses == []
            assert 0.1 <= h.ping_loss <= 0.65                       # ~0.36 = 1 - 0.8 x 0.8
            assert h.link_quality < 90.0
            assert sim.stats()["rx_dropped"] > 0 and sim.stats()["tx_dropped"] > 0
            sim.set_loss(0.0, 0.0)
            link.emergency_stop()
            assert _wait_until(lambda: sim.supervisor_info() & 0x40, WAIT_S)  # locked, motors off
            assert sim.vehicle_state().mode == "off"
    finally:
        link.close()


@pytest.mark.parametrize("mode", ["silent", "refuse"])
def test_a_cut_link_is_reported(sim, cache, mode):
    link = _connect(sim, cache)
    try:
        reasons = []
        link.on_lost.append(reasons.append)
        sim.cut(mode)
        assert link.lost.wait(WAIT_S)                       # within 0.22 s: the injected-clock test below
        assert _wait_until(lambda: reasons, WAIT_S)         # callbacks run right after the event is set
        assert len(reasons) == 1 and ("no packet" in reasons[0] or (mode == "refuse" and "cflib" in reasons[0]))
        assert link.health().state == "lost"
        with pytest.raises(LinkLostError):
            link.send_velocity(VelocityCommand(0.0, 0.1, 0.0, 0.4))
    finally:
        link.close()


def test_added_latency_shows_in_health_and_a_scheduled_refusal_is_reported(cache):
    with ProcessSim(faults=SimFaults(refuse_at_s=3.0)) as sim:       # "not lost" until then: its own process
        link = CrazyflieLink.connect(sim.uri, LinkConfig(**FAST), toc_cache_dir=cache)
        try:
            with LinkGuard(link, sim) as guard:
                sim.set_latency(0.04)                                    # after the handshake
                # the median round trip of the newest pings: 2 x 40 ms, each way, and a little
                assert _wait_until(lambda: 80.0 <= (link.health().latency_ms or 0.0) <= 200.0, WAIT_S), link.health()
                assert not link.lost.is_set() and sim.vehicle_state().t_s < 3.0
                guard.fault()
                assert link.lost.wait(WAIT_S)                            # the sim refuses at 3.0 s of its time
                # cflib reports the refused port on its next ping; a silence of 0.2 s may come first
                assert sim.stats()["rx_port15"] > 0 and ("cflib" in link.lost_reason or "no packet" in link.lost_reason)
        finally:
            link.close()


def test_position_hold_mode_holds_where_the_commands_stopped(process_sim, cache):
    sim = process_sim                   # a flight: its own process (module docstring)
    _ready(sim)
    link = _connect(sim, cache, hold_mode="position", command_deadline_s=0.2)
    with LinkGuard(link, sim):
        with link:
            link.takeoff(0.3)
            _fly(link, sim, 0.3, 0.6, z=0.3)
            t_last_command = time.monotonic()
            # the deadline passes: the streamer holds a position setpoint where the estimate was
            position_setpoints = lambda: [np.frombuffer(payload[1:13], "<f4") for t, port, chan, payload, _a
                                          in sim.setpoints() if t > t_last_command and (port, chan) == (7, 0)
                                          and payload[0] == 7]
            assert _wait_until(position_setpoints, WAIT_S)
            _sim_wait(sim, 1.0)
            held = position_setpoints()
            assert all(np.array_equal(p, held[0]) for p in held)     # chosen once and repeated
            st = sim.vehicle_state()
            assert held[0][0] > 0.05 and held[0][2] == pytest.approx(0.3)   # where it had flown to, at its height
            assert np.allclose(st.position_m[:2], held[0][:2], atol=0.06)
            assert np.linalg.norm(st.velocity_mps[:2]) < 0.15 and sim.supervisor_state() == "Flying"
        assert sim.vehicle_state().mode == "off"


def test_estimator_setup_reset_and_mocap_forwarding(sim, cache):
    link = _connect(sim, cache)
    mocap = open_sim_mocap("sim", MocapConfig(), true_pose_fn=lambda _t: sim.true_pose())
    try:
        link.setup_estimator()
        assert sim.param("stabilizer.estimator") == 2
        assert sim.param("locSrv.extPosStdDev") == pytest.approx(0.01)
        link.forward_mocap(mocap, "extpose")
        link.reset_estimator(timeout_s=WAIT_S)
        # Every fresh pose the mocap measured reaches the Crazyflie, once (on a quiet machine all
        # of them, at the mocap's 100 Hz; a pose that waited past mocap_max_age_s is not sent).
        fwd = link.forwarder
        m0, sent0, stale0, got0 = mocap.mocap.samples_measured, fwd.sent, fwd.stale, sim.stats().get("extpose", 0)
        assert _wait_until(lambda: mocap.mocap.samples_measured - m0 >= 100, WAIT_S)    # 1 s of mocap
        measured, sent, got = mocap.mocap.samples_measured - m0, fwd.sent - sent0, sim.stats()["extpose"] - got0
        assert 0.5 * measured <= sent + (fwd.stale - stale0) <= measured + 2
        assert abs(got - sent) <= 3                                 # what was sent arrived (a few in flight)
        assert link.health().extpos_rate_hz > 0.0
        true = sim.vehicle_state().position_m
        pos, quat, age_s = sim.external_pose()
        assert np.allclose(pos, true, atol=0.005) and age_s < 0.1     # what the mocap measured
        assert np.allclose(quat, [0.0, 0.0, 0.0, 1.0], atol=0.01)
        assert np.allclose(link.state().position_m, true, atol=0.01)
    finally:
        mocap.close()
        link.close()


def test_arming_through_the_supervisor_where_required(cache):
    with SimCrazyflie(port=0, auto_arm=False) as sim:
        link = CrazyflieLink.connect(sim.uri, LinkConfig(**FAST, arming="auto"), toc_cache_dir=cache)
        try:
            assert _wait_until(lambda: sim.supervisor_info() & 0x1, WAIT_S)   # can be armed, not armed
            assert not sim.supervisor_info() & 0x2
            link.arm(timeout_s=WAIT_S)
            assert sim.supervisor_info() & 0xA == 0xA
        finally:
            link.close()


def test_configuration_is_validated(tmp_path):
    cfg = load_config()
    lc = LinkConfig.from_config(cfg)
    assert lc.setpoint_rate_hz >= 30.0 and lc.connect_retries >= 1
    assert lc == LinkConfig()                   # the code's defaults are the configuration file's
    bad = tmp_path / "bad.yaml"
    bad.write_text("link:\n  ping_timeout_s: -1.0\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: link.ping_timeout_s: expected a value in"):
        load_config(bad)
    with pytest.raises(ConfigError, match="log_budget_pps"):
        LinkConfig(log_state_hz=100.0, log_supervisor_hz=100.0, log_budget_pps=150.0).check()
    with pytest.raises(ConfigError, match="setpoint_rate_hz"):
        LinkConfig(setpoint_rate_hz=10.0).check()
    with pytest.raises(ConfigError, match="log_radio_hz"):
        LinkConfig(log_radio_hz=0.1).check()
    assert issubclass(NoAnswerError, LinkError) and issubclass(LinkLostError, LinkError)


# ---- time, loss, reconnection, landing whatever happens (issue 9) ---------------------------------
class FakeClock:
    def __init__(self, t: float = 1000.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


def _sim_offset_s(sim, reads: int = 200) -> float:
    """host monotonic time - simulated firmware time, from the simulator itself (its physics tick
    stamps the log; the smallest difference is read right after a tick)."""
    best = float("inf")
    for _ in range(reads):
        best = min(best, time.monotonic() - sim.t_s)
        time.sleep(0.002)
    return best


def test_log_samples_are_stamped_when_taken_not_when_they_arrive(sim, cache):
    """60 ms one-way latency on the simulated link: the samples arrive 60 ms late, the stamps do
    not (the window minimum of arrival - tick, less half the smallest ping round trip)."""
    link = _connect(sim, cache, clock_window_s=1.0, ping_rtt_window=10)
    try:
        sim.set_latency(0.06)
        # both windows hold only delayed packets now: 1.2 s of state samples and 10 pings later
        seq0 = _newest_seq(link)
        assert _wait_until(lambda: len(link.state_samples(seq0)) >= 120, WAIT_S)
        assert _wait_until(lambda: (link.monitor.pings.min_rtt_ms() or 0.0) >= 110.0, WAIT_S)
        truth = _sim_offset_s(sim)
        samples = link.state_samples(0)[-50:]
        assert len(samples) == 50
        offsets = np.array([s.t_s - s.tick_ms / 1000.0 for s in samples])
        lateness = np.array([s.arrival_s - s.t_s for s in samples])
        assert np.max(np.abs(offsets - truth)) < 0.015, (offsets - truth)
        assert 0.05 <= np.median(lateness) <= 0.1                      # what stamping at arrival would cost
        assert 110.0 <= link.health().latency_ms <= 250.0              # 2 x 60 ms and a little
        assert np.median(_tick_steps_ms(samples)) == 10                # 100 Hz state block
    finally:
        link.close()


def test_a_silence_is_declared_a_loss_at_the_first_check_after_the_timeout(sim, cache):
    """On an injected clock: live traffic keeps the link alive however long; after a cut the loss
    is declared within lost_timeout_s + monitor_period_s (<= 0.3 s) of the last packet."""
    from drivers.crazyflie.health import LinkMonitor
    link = _connect(sim, cache)
    clock = FakeClock()
    reasons: list = []
    mon = LinkMonitor(link.cf, link.config, clock, on_lost=[reasons.append])
    received = [0]
    link.cf.packet_received.add_callback(lambda _pk: received.__setitem__(0, received[0] + 1))
    try:
        for _ in range(40):                             # 2 s on the fake clock, packets in every step
            n = received[0]
            assert _wait_until(lambda: received[0] > n, WAIT_S, step_s=0.002)
            clock.t += 0.05
            mon.check()
        assert not reasons and clock.t - mon.last_rx <= 0.05
        sim.cut("silent")
        n = -1                                          # the last datagrams in flight arrive
        while n != received[0]:
            n = received[0]
            time.sleep(0.3)
        t_last = mon.last_rx
        step = link.config.monitor_period_s
        while not reasons and clock.t < t_last + 1.0:
            clock.t += step
            mon.check()
        assert reasons and "no packet" in reasons[0]
        assert link.config.lost_timeout_s < mon.loss.silence_s <= link.config.lost_timeout_s + step + 1e-9
        assert link.config.lost_timeout_s + link.config.monitor_period_s <= 0.3
    finally:
        mon.stop(1.0)
        link.close()


def test_no_false_alarm_on_a_lossy_slow_link(process_sim, cache):
    """20 % loss each way and 30 ms latency, 5 s: the link is not declared lost and the state
    keeps coming. On the Crazyflie's own clock too: between two state samples that got through,
    its log ticks never advanced half the lost timeout, so the loss alone comes nowhere near a
    silence that declares the link lost. A loss declared while the simulated Crazyflie's
    process froze (tests/sim_process.py) is this machine's: said in a warning, with figures."""
    sim = process_sim
    link = _connect(sim, cache)
    try:
        sim.set_loss(0.2, 0.2)
        sim.set_latency(0.03)
        seq = _newest_seq(link)
        ticks = []
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end:                 # the link keeps 2.5 s of samples: collect them
            time.sleep(0.5)
            new = link.state_samples(seq)
            if new:
                ticks += [s.tick_ms for s in new]
                seq = new[-1].seq
        between_ms = np.diff(ticks) % (1 << 24)
        assert len(ticks) > 0.6 * 400 and np.median(between_ms) == 10     # ~400 of 500 through the loss
        assert between_ms.max() < 1000.0 * link.config.lost_timeout_s / 2, between_ms.max()
        stalls = _losses_the_simulator_caused(link, sim)                    # any other loss fails here
        if stalls:
            warnings.warn("; ".join(stalls))
        else:
            assert not link.lost.is_set() and link.health().state in ("ok", "stale")
    finally:
        link.close()


def test_a_freeze_of_the_simulator_is_told_from_a_silent_link(process_sim, cache):
    """What lets the tests above excuse a loss: a frozen simulator is told apart from a cut.
    A silence that began well before the freeze was asked for (this test's own process stalled
    by the machine's load: seen once with three suites at once on two cores) says nothing about
    the freeze, so the freeze is tried again on a new link, at most three times."""
    sim = process_sim
    for _ in range(3):
        link = _connect(sim, cache)
        try:
            _newest_seq(link)
            t_asked = time.monotonic()
            sim.freeze(0.5)                             # returns when it thaws
            assert _wait_until(lambda: link.losses, WAIT_S)
            loss, timeout_s = link.losses[0], link.config.lost_timeout_s
        finally:
            link.close()
        if loss["silence_s"] is None or loss["t_lost_s"] - loss["silence_s"] > t_asked - EARLY_SILENCE_S:
            break
        warnings.warn(f"the link fell silent before the freeze was asked for: {loss}; again")
    assert "did not run" in simulator_froze(loss, sim.frozen_spans(), timeout_s)
    link = _connect(sim, cache)
    try:
        sim.cut("silent")
        assert _wait_until(lambda: link.losses, WAIT_S)
        assert simulator_froze(link.losses[0], sim.frozen_spans(), link.config.lost_timeout_s) is None
    finally:
        link.close()


def test_a_cut_in_flight_is_reconnected_and_landed_on_the_new_link(process_sim, cache):
    sim = process_sim                   # a flight: its own process (module docstring)
    _ready(sim)
    link = _connect(sim, cache)
    with LinkGuard(link, sim) as guard:
        with link:
            link.takeoff(0.5)
            _fly(link, sim, 0.0, 0.5, z=0.5)
            guard.fault()
            sim.cut("silent")
            assert link.lost.wait(WAIT_S)
            _sim_wait(sim, 0.5)
            t_restore = time.monotonic()
            sim.restore()
            assert _wait_until(lambda: link.losses[0]["outcome"] == "reconnected", WAIT_S), link.losses
            assert _wait_until(lambda: sim.vehicle_state().mode == "off", WAIT_S)   # the link landed it
            assert link.land() == "landed"                                      # already down: nothing more
        loss = link.losses[0]
        assert "no packet" in loss["reason"] and loss["silence_s"] > link.config.lost_timeout_s
        assert loss["reconnected_after_s"] < link.config.reconnect_window_s and loss["attempts"] >= 1
        st = sim.vehicle_state()
        # stopped under control, within the firmware's 2 s watchdog (on its own clock)
        assert st.position_m[2] < 0.05 and sim.supervisor_state() != "Locked"
        after = [(payload[0], payload) for t, port, chan, payload, _a in sim.setpoints()
                 if t > t_restore and (port, chan) == (7, 0)]
        hover_z = [np.frombuffer(p[13:17], "<f4")[0] for kind, p in after if kind == 0x0A]
        assert len(hover_z) > 20 and hover_z[0] > 0.3 and hover_z[-1] < 0.05  # the landing, on the new link
        assert after[-1] == (0, b"\x00")                                        # then the stop setpoint


def test_a_link_that_never_comes_back_is_reported_and_not_landed_into_nothing(process_sim, cache):
    sim = process_sim                   # a flight: its own process (module docstring)
    _ready(sim)
    link = _connect(sim, cache)
    with LinkGuard(link, sim) as guard:
        with link:
            link.takeoff(0.5)
            _fly(link, sim, 0.0, 0.3, z=0.5)
            guard.fault()
            sim.cut("refuse")
            assert link.lost.wait(WAIT_S)
            assert _wait_until(lambda: not link.recovering, WAIT_S)
            assert link.losses[0]["outcome"] == "not back"
            with pytest.raises(LinkLostError):
                link.check()
            assert link.land() == "lost"
        # what the README says the drone does: level out, then motors off and locked after 2 s
        assert _wait_until(lambda: sim.supervisor_state() == "Locked", WAIT_S)
        assert _wait_until(lambda: sim.vehicle_state().position_m[2] < 0.02, WAIT_S)


def test_ctrl_c_in_flight_and_again_during_the_landing_still_lands(process_sim, cache):
    """KeyboardInterrupt raised in the flight, and a second one while the context lands: the
    landing goes on and the motors stop on the floor, never in the air (no emergency stop)."""
    import _thread
    import threading
    sim = process_sim                   # a flight: its own process (module docstring)
    _ready(sim)
    link = _connect(sim, cache)
    with LinkGuard(link, sim):
        with pytest.raises(KeyboardInterrupt):
            with link:
                link.takeoff(0.5)
                threading.Timer(0.3, _thread.interrupt_main).start()       # the second Ctrl-C
                raise KeyboardInterrupt
        st = sim.vehicle_state()
        assert st.mode == "off" and st.position_m[2] < 0.05
        assert sim.supervisor_state() != "Locked"                           # no emergency stop
        trace = [(port, chan, payload) for _t, port, chan, payload, _a in sim.setpoints() if port == 7]
        assert trace[-2] == (7, 0, b"\x00")


def test_initial_pose_and_the_attitude_check_before_takeoff(cache):
    """The drone faces 120°; the estimator is set up from the true pose (kalman.initial* where the
    firmware has them) and reset: the check passes; a mocap 30° off is refused; no Flow deck."""
    from drivers.crazyflie import PreflightError
    from drivers.crazyflie.preflight import INITIAL_POSE_PARAMS, in_toc
    from groundstation.interfaces import Pose
    from groundstation.rotations import quat_from_yaw
    with SimCrazyflie(port=0, start_x_m=1.0, start_y_m=2.0, start_yaw_deg=120.0) as sim:
        link = CrazyflieLink.connect(sim.uri, LinkConfig(**FAST), toc_cache_dir=cache)
        mocap = open_sim_mocap("sim", MocapConfig(), true_pose_fn=lambda _t: sim.true_pose())
        try:
            link.forward_mocap(mocap)
            link.setup_estimator()
            truth = sim.true_pose()
            written = link.set_initial_pose(truth)
            assert written == all(in_toc(link.cf.param.toc, n) for n in INITIAL_POSE_PARAMS)
            if written:
                assert sim.param("kalman.initialYaw") == pytest.approx(math.radians(120.0), abs=1e-3)
                assert sim.param("kalman.initialX") == pytest.approx(1.0, abs=0.01)
            link.reset_estimator(timeout_s=WAIT_S)
            yaw_err, tilt_err = link.check_attitude(sim.true_pose())
            assert abs(yaw_err) < 2.0 and tilt_err < 2.0
            off = Pose(time.monotonic(), truth.position_m, quat_from_yaw(math.radians(150.0)))
            with pytest.raises(PreflightError, match="disagrees"):
                link.check_attitude(off)
            assert not link.has_flow_deck()
        finally:
            mocap.close()
            link.close()


def test_loss_detection_and_log_budget_arithmetic_is_checked():
    lc = LinkConfig()
    assert lc.lost_timeout_s + lc.monitor_period_s <= 0.3
    from drivers.crazyflie.config import effective_log_rate
    total = sum(effective_log_rate(hz) for hz in (lc.log_state_hz, lc.log_battery_hz, lc.log_supervisor_hz,
                                                   lc.log_radio_hz))
    assert total == pytest.approx(114.0) and total <= lc.log_budget_pps
    with pytest.raises(ConfigError, match="0.3 s"):
        LinkConfig(lost_timeout_s=0.28, monitor_period_s=0.05).check()
    with pytest.raises(ConfigError, match="densest stream"):      # logs off: cflib's 10 Hz pings only
        LinkConfig(log_state_hz=0.0, log_supervisor_hz=0.0, log_battery_hz=0.0, log_radio_hz=0.0).check()
