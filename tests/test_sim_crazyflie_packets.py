"""Hostile datagrams to the simulated Crazyflie (issue 15): it never dies of a packet.

Real UDP sockets on loopback and the real cflib. The four datagrams that used to kill the
receive thread (a 31-byte link echo, a 31-byte app-channel packet, a set-by-name with bytes
that are not UTF-8, a 31-byte set-by-name of an unknown name) and random streams of datagrams
(hypothesis: every header byte, lengths 0..64, random bytes) are sent; afterwards the sim still
answers, a cflib client connects and reads a parameter within a bounded time, and what was
dropped is counted in `stats()` and logged once. Should a worker thread die anyway, the
simulator says so (`failed`, SimCrazyflieFailed) and `groundstation sim-crazyflie` exits 1
with one line instead of pretending to listen.
"""
from __future__ import annotations

import contextlib
import io
import logging
import socket
import struct
import threading
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cflib.crazyflie import Crazyflie

from drivers.crazyflie import close_quietly
from drivers.crazyflie.connect import init_drivers
from drivers.sim.crazyflie import SimCrazyflie, SimCrazyflieFailed
from drivers.sim.crazyflie.crtp import ENOENT, MAX_PAYLOAD
from helpers import BrokenSocket, wait_until
from hostile_inputs import cflib_connects_and_reads_a_param

CONNECT_S = 5.0          # generous for a loaded 2-core machine (unhindered: ~25 ms)

# the four datagrams of the issue
ECHO_31 = b"\xf0" + bytes(range(31))
APP_31 = b"\xd2" + bytes(range(100, 131))
SET_BY_NAME_NOT_UTF8 = b"\x23\x00" + b"\xff\xfe" + b"\x00" + b"\xc3\x28" + b"\x00" + b"\x08\x01"
SET_BY_NAME_31_UNKNOWN = b"\x23\x00" + b"abcdefghijklm" + b"\x00" + b"nopqrstuvwxyzab" + b"\x00"
TRIGGERS = {"echo": ECHO_31, "app channel": APP_31, "set-by-name not UTF-8": SET_BY_NAME_NOT_UTF8,
            "set-by-name 31 bytes unknown": SET_BY_NAME_31_UNKNOWN}


@pytest.fixture(scope="module", autouse=True)
def _drivers():
    init_drivers()


class Peer:
    """A bare UDP socket speaking to the sim (an attacker, or a broken client)."""

    def __init__(self, port: int):
        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(0.5)

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def replies(self, header: int, timeout_s: float = 1.0) -> list[bytes]:
        """Datagrams received with this header byte within `timeout_s`."""
        got, t_end = [], time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            try:
                d = self.sock.recv(2048)
            except (socket.timeout, ConnectionRefusedError):
                break
            if d and d[0] == header:
                got.append(d)
                t_end = min(t_end, time.monotonic() + 0.1)      # a little more, then stop
        return got

    def ping(self) -> bool:
        """A link echo with a fresh payload comes back unchanged."""
        token = struct.pack("<Bd", 0, time.time())
        self.send(b"\xfc" + token)
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:
            try:
                d = self.sock.recv(2048)
            except (socket.timeout, ConnectionRefusedError):
                return False
            if d == b"\xfc" + token:
                return True
        return False

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def peer(sim):
    p = Peer(sim.port)
    yield p
    p.close()


# ---- the four triggers ------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(TRIGGERS), ids=list(TRIGGERS))
def test_each_trigger_leaves_the_sim_answering_cflib(sim, peer, name):
    peer.send(TRIGGERS[name])
    assert peer.ping(), f"no echo after the {name} datagram"
    assert all(t.is_alive() for t in sim._threads) and sim.failed is None
    assert cflib_connects_and_reads_a_param(sim.uri)


def test_a_long_echo_comes_back_cut_to_30_bytes_as_the_firmware_link_does(sim, peer):
    """The firmware's own UDP link reads a datagram into CRTPPacket.raw (header + 30 bytes)."""
    peer.send(ECHO_31)
    got = peer.replies(0xFC)          # the sim replies with the reserved bits set
    assert got == [b"\xfc" + bytes(range(30))]
    peer.send(APP_31)
    assert peer.replies(0xDE) == [b"\xde" + bytes(range(100, 130))]
    st_ = sim.stats()
    assert st_["rx_truncated"] == 2 and "tx_oversize" not in st_


def test_set_by_name_replies_like_the_firmware_and_drops_what_it_cannot_parse(sim, peer):
    # not UTF-8: matches no parameter, so ENOENT after the echoed group\0name\0
    peer.send(SET_BY_NAME_NOT_UTF8)
    assert peer.replies(0x2F) == [b"\x2f\x00\xff\xfe\x00\xc3\x28\x00" + bytes([ENOENT])]
    # 31 bytes: cut to 30, the name has lost its NUL: unparsable, dropped without a reply
    peer.send(SET_BY_NAME_31_UNKNOWN)
    assert peer.replies(0x2F, 0.5) == []
    # a full 30-byte request of an unknown name still gets its ENOENT, within 30 bytes
    full = b"\x23\x00" + b"abcdefghijkl" + b"\x00" + b"nopqrstuvwxyza" + b"\x00" + b"\x08"
    assert len(full) == 1 + MAX_PAYLOAD
    peer.send(full)
    got = peer.replies(0x2F)
    assert got == [b"\x2f" + full[1:-1] + bytes([ENOENT])] and len(got[0]) <= 1 + MAX_PAYLOAD
    # a known parameter by name still works
    peer.send(b"\x23\x00pm\x00lowVoltage\x00\x06" + struct.pack("<f", 3.1))
    assert peer.replies(0x2F) == [b"\x2f\x00pm\x00lowVoltage\x00\x00"]
    assert sim.param("pm.lowVoltage") == pytest.approx(3.1, abs=1e-6)
    assert sim.stats()["malformed"] == 1


def test_a_connected_session_survives_the_triggers_sent_from_another_socket(sim, peer):
    """In a mock flight the same datagrams used to end the flight as "link lost"."""
    cf = Crazyflie(rw_cache=None)
    fully, lost = threading.Event(), threading.Event()
    cf.fully_connected.add_callback(lambda _u: fully.set())
    cf.connection_lost.add_callback(lambda _u, _m: lost.set())
    try:
        cf.open_link(sim.uri)
        assert fully.wait(CONNECT_S)
        for _ in range(20):
            for data in TRIGGERS.values():
                peer.send(data)
        time.sleep(0.3)                      # the session's next pings make it the peer again
        updated = threading.Event()
        cf.param.add_update_callback(group="pm", name="criticalLowVoltage", cb=lambda _n, _v: updated.set())
        cf.param.request_param_update("pm.criticalLowVoltage")
        assert updated.wait(2.0) and not lost.is_set()
    finally:
        close_quietly(cf)
    assert sim.stats()["rx_truncated"] == 60 and sim.stats()["malformed"] == 20


def test_what_is_dropped_is_logged_once_per_kind_rate_limited(sim, peer, caplog):
    caplog.set_level(logging.WARNING, logger="drivers.sim.crazyflie")
    for _ in range(50):
        for data in TRIGGERS.values():
            peer.send(data)
    assert wait_until(lambda: sim.stats().get("malformed", 0) == 50, 5.0)
    lines = [r.getMessage() for r in caplog.records if r.name == "drivers.sim.crazyflie"]
    assert len(lines) == 2, lines                # one for rx_truncated, one for malformed
    assert any("rx_truncated" in x and "cut to 31" in x for x in lines)
    assert any("malformed" in x and "set-by-name" in x for x in lines)
    assert all("still serving" in x and "\n" not in x for x in lines)


# ---- random and adversarial streams (hypothesis) ----------------------------------------------
datagram = st.one_of(
    st.builds(lambda h, body: bytes([h]) + body, st.integers(0, 255), st.binary(min_size=0, max_size=63)),
    st.sampled_from(list(TRIGGERS.values())),
    st.builds(lambda port, chan, body: bytes([(port << 4) | 0x0C | chan]) + body,      # as cflib frames them
              st.sampled_from([0, 2, 3, 4, 5, 6, 7, 8, 9, 13, 15]), st.integers(0, 3),
              st.binary(min_size=0, max_size=40)),
)


@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(stream=st.lists(datagram, min_size=1, max_size=80))
def test_after_any_stream_of_datagrams_a_cflib_client_still_connects(stream):
    with SimCrazyflie(port=0) as sim:
        peer = Peer(sim.port)
        try:
            for data in stream:
                peer.send(data)
            assert peer.ping(), "the sim stopped answering"
        finally:
            peer.close()
        assert sim.failed is None and all(t.is_alive() for t in sim._threads)
        assert cflib_connects_and_reads_a_param(sim.uri)
        counters = sim.stats()
        assert "handler_errors" not in counters and "tx_oversize" not in counters, counters


def test_oversize_datagrams_of_every_port_are_cut_and_served(sim, peer):
    for port in range(16):
        for chan in range(4):
            peer.send(bytes([(port << 4) | 0x0C | chan]) + bytes(range(64)))
    peer.send(b"\xfc" + bytes(2000))                       # beyond the receive buffer too
    assert peer.ping()
    assert sim.stats()["rx_truncated"] == 65 and "tx_oversize" not in sim.stats()
    assert cflib_connects_and_reads_a_param(sim.uri)


def test_a_reply_over_30_bytes_is_never_sent(sim):
    """The last guard (the firmware ASSERTs here): dropped and counted, the caller goes on."""
    with sim._lock:
        sim.wire.peer = ("127.0.0.1", 9)
        sim.wire.send(15, 0, bytes(31))
    assert sim.stats()["tx_oversize"] == 1


# ---- a worker thread that dies anyway ---------------------------------------------------------


def test_a_dead_worker_is_reported_not_hidden():
    reasons = []
    sim = SimCrazyflie(port=0)
    sim.on_failure = reasons.append
    sim.start()
    try:
        with sim._lock:
            sim.wire.sock = BrokenSocket(sim.wire.sock)
        assert wait_until(lambda: sim.failed is not None, 2.0)
        assert "SimCrazyflieRx thread died (RuntimeError: receive failed)" in sim.failed
        assert reasons == [sim.failed]
        with pytest.raises(SimCrazyflieFailed, match="receive failed"):
            sim.vehicle_state()                 # a mock flight's camera asks every frame
        with pytest.raises(SimCrazyflieFailed):
            sim.check()
    finally:
        with sim._lock:
            sim.wire.sock = sim.wire.sock.real
        sim.stop()


def test_sim_crazyflie_command_exits_1_with_one_line_when_a_worker_dies(monkeypatch):
    from drivers.sim.crazyflie import transport
    from groundstation.cli import main

    def dying_rx_loop(self, stop, lock, handle):
        time.sleep(0.2)
        raise OSError("receive failed")

    monkeypatch.setattr(transport.UdpTransport, "rx_loop", dying_rx_loop)
    out, err = io.StringIO(), io.StringIO()
    t0 = time.monotonic()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["sim-crazyflie", "--port", "0", "--no-mocap"])
    assert code == 1 and time.monotonic() - t0 < 5.0
    assert out.getvalue().startswith("listening on udp://127.0.0.1:")
    assert err.getvalue() == ("groundstation sim-crazyflie: stopped serving: its SimCrazyflieRx thread died "
                              "(OSError: receive failed)\n")
