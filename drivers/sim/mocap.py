"""Simulated motion capture: the true pose plus noise, sampled at a fixed rate, delivered late.

`SimMocap` is clock-free: the caller says what time it is. The batch simulator calls
`poll(t_sim)` in simulated time; the real-time wrappers call it with `time.monotonic()`:
`SimMocapSource` (URI `sim`, in process) and `SimMocapServer` (behind `groundstation
sim-crazyflie`), whose stream `SimStreamSource` reads (URI `sim://HOST:PORT`). Both sources are
`drivers.mocap.MocapSource`s (newest pose, health, `wait_newer`), opened by
`open_sim_mocap`, which the composition root calls for a `sim` URI.

Timing model, for sample k:
  measurement time  t_k = t0_s + k / rate_hz      (the Pose is stamped t_k)
  arrival time      a_k = t_k + latency_s        (poll(t) returns it once t >= a_k)
`true_pose_fn(t_k)` is called once per sample, at the first `poll(t)` with t >= t_k. A simulator
that only knows its current state may ignore the argument; it should then poll at least at the
mocap rate (or wake at `next_event_s()`), so a measurement is taken within one poll of t_k.
Noise: Gaussian, `noise_m` per axis on position and `noise_yaw_rad` about world z, drawn for
every sample in order (also for samples lost to a dropout), so a seed fixes the noise sequence.
A dropout [t0, t1) loses every sample measured in it: the stream pauses, `poll` keeps
returning the last pose and its `t_s` shows its age.

`SimMocapServer` streams those poses over UDP (URI `sim://HOST:PORT`).
Datagram `<4sIdB7d>`: b"GSMC", sequence, age_s (now - t_k at send), visible (0 when the
subscriber asked for another body name), x y z [m], qx qy qz qw. A client subscribes by sending
b"SUB <body>" at least every 3 s.
"""
from __future__ import annotations

import socket
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from drivers.mocap import MocapConfig, MocapError, MocapSource, parse_mocap_uri, wait_for_frames
from groundstation.interfaces import Pose
from groundstation.rotations import quat_from_yaw, quat_mul

STREAM_MAGIC = b"GSMC"
STREAM_FMT = "<4sIdB7d"
SUBSCRIBER_TIMEOUT_S = 3.0



@dataclass(frozen=True)
class SimMocapParams:
    """The `mocap.sim` section: the simulated motion capture of mock flights."""
    rate_hz: float = 100.0
    noise_m: float = 0.0005
    noise_yaw_rad: float = 0.002
    latency_s: float = 0.01
    port_offset: int = 1000          # sim-crazyflie serves its pose stream on its port + this
    seed: int = 0

    @staticmethod
    def from_config(cfg: dict) -> "SimMocapParams":
        return SimMocapParams(**cfg["mocap"]["sim"])


class SimMocap:
    """True pose + noise at `rate_hz`, `latency_s` late, with dropouts. See the module docstring."""

    def __init__(self, true_pose_fn: Callable[[float], Pose], rate_hz: float = 100.0,
                 noise_m: float = 0.0005, latency_s: float = 0.01, seed: int = 0,
                 noise_yaw_rad: float = 0.0, t0_s: float = 0.0):
        if rate_hz <= 0.0 or latency_s < 0.0 or noise_m < 0.0 or noise_yaw_rad < 0.0:
            raise ValueError("SimMocap: rate_hz > 0, latency_s >= 0, noise >= 0 expected")
        self.true_pose_fn = true_pose_fn
        self.rate_hz = float(rate_hz)
        self.noise_m = float(noise_m)
        self.noise_yaw_rad = float(noise_yaw_rad)
        self.latency_s = float(latency_s)
        self.t0_s = float(t0_s)
        self._rng = np.random.default_rng(seed)
        self._k = 0                                   # next sample index to measure
        self._pending: deque[tuple[float, Pose]] = deque()
        self._latest: Pose | None = None
        self._dropouts: list[tuple[float, float]] = []
        self.samples_measured = 0
        self.samples_dropped = 0

    def inject_dropout(self, t0_s: float, t1_s: float) -> None:
        """Lose every sample measured in [t0_s, t1_s)."""
        self._dropouts.append((float(t0_s), float(t1_s)))

    def _in_dropout(self, t_s: float) -> bool:
        return bool(self._dropouts) and any(a <= t_s < b for a, b in self._dropouts)

    def _t_of(self, k: int) -> float:
        return self.t0_s + k / self.rate_hz

    def _measure(self, t_k: float) -> Pose | None:
        d_pos = self._rng.standard_normal(3) * self.noise_m
        d_yaw = self._rng.standard_normal() * self.noise_yaw_rad
        if self._in_dropout(t_k):
            self.samples_dropped += 1
            return None
        true = self.true_pose_fn(t_k)
        q = np.asarray(true.quat_xyzw, float)
        if d_yaw:
            q = quat_mul(quat_from_yaw(d_yaw), q)
        self.samples_measured += 1
        return Pose(t_s=t_k, position_m=np.asarray(true.position_m, float) + d_pos, quat_xyzw=q)

    def poll(self, t_s: float) -> Pose | None:
        """The newest pose that has arrived by `t_s` (measured at or before t_s - latency_s),
        stamped with its measurement time; None before the first arrival."""
        self.poll_arrived(t_s)
        return self._latest

    def poll_arrived(self, t_s: float) -> list[Pose]:
        """Like `poll`, but every pose that arrived since the last call, oldest first (a client
        woken late still receives every frame, as a real one reading its socket does)."""
        while self._t_of(self._k) <= t_s + 1e-12:
            t_k = self._t_of(self._k)
            self._k += 1
            pose = self._measure(t_k)
            if pose is not None:
                self._pending.append((t_k + self.latency_s, pose))
        out = []
        while self._pending and self._pending[0][0] <= t_s + 1e-12:
            self._latest = self._pending.popleft()[1]
            out.append(self._latest)
        return out

    def next_event_s(self) -> float:
        """When `poll` next has something to do: the next measurement or the next arrival."""
        t = self._t_of(self._k)
        return min(t, self._pending[0][0]) if self._pending else t


class SimMocapServer:
    """Serves a SimMocap in real time over UDP to `sim://HOST:PORT` clients (module docstring)."""

    def __init__(self, true_pose_fn: Callable[[], Pose], host: str = "127.0.0.1", port: int = 20850,
                 body: str = "cf", rate_hz: float = 100.0, noise_m: float = 0.0005,
                 latency_s: float = 0.01, noise_yaw_rad: float = 0.0, seed: int = 0,
                 clock: Callable[[], float] = time.monotonic):
        self._clock = clock
        self.body = body
        self.mocap = SimMocap(lambda _t: true_pose_fn(), rate_hz, noise_m, latency_s, seed,
                              noise_yaw_rad, t0_s=clock())
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise OSError(f"mocap stream: cannot bind udp://{host}:{port}: {exc.strerror or exc}") from None
        self.address = self._sock.getsockname()
        self._subs: dict[tuple, tuple[float, str]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._seq = 0
        self.frames_sent = 0
        self._thread = threading.Thread(target=self._run, name="SimMocapServer", daemon=True)
        self._thread.start()

    def inject_dropout(self, t0_s: float, t1_s: float) -> None:
        """Pause the stream for [t0_s, t1_s) seconds from now."""
        now = self._clock()
        with self._lock:
            self.mocap.inject_dropout(now + t0_s, now + t1_s)

    def _read_subscriptions(self, timeout_s: float) -> None:
        self._sock.settimeout(max(1e-4, timeout_s))
        try:
            data, addr = self._sock.recvfrom(128)
        except (socket.timeout, BlockingIOError):
            return
        except OSError:
            return
        if data.startswith(b"SUB "):
            self._subs[addr] = (self._clock(), data[4:].decode("utf-8", "replace"))

    def _run(self) -> None:
        last_t = None
        while not self._stop.is_set():
            with self._lock:
                wake = self.mocap.next_event_s()
            self._read_subscriptions(wake - self._clock())
            now = self._clock()
            if now < wake:
                continue
            with self._lock:
                pose = self.mocap.poll(now)
            if pose is None or pose.t_s == last_t:
                continue
            last_t = pose.t_s
            self._seq += 1
            for addr, (t_sub, name) in list(self._subs.items()):
                if now - t_sub > SUBSCRIBER_TIMEOUT_S:
                    del self._subs[addr]
                    continue
                pkt = struct.pack(STREAM_FMT, STREAM_MAGIC, self._seq & 0xFFFFFFFF, now - pose.t_s,
                                  1 if name == self.body else 0, *pose.position_m, *pose.quat_xyzw)
                try:
                    self._sock.sendto(pkt, addr)
                    self.frames_sent += 1
                except OSError:
                    pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._sock.close()


# ---- real-time sources behind the simulated URIs (drivers.mocap.MocapSource) ----------------
class SimMocapSource(MocapSource):
    """URI `sim`: an in-process SimMocap run in real time on `clock`."""

    def __init__(self, uri: str, true_pose_fn: Callable[[float], Pose], config: MocapConfig,
                 params: SimMocapParams | None = None, clock=time.monotonic):
        super().__init__(uri, config, clock)
        p = params or SimMocapParams()
        self.mocap = SimMocap(true_pose_fn, p.rate_hz, p.noise_m, p.latency_s, p.seed, p.noise_yaw_rad, t0_s=clock())
        self._lock = threading.Lock()
        self._start(self._run, "Mocap-sim")

    def inject_dropout(self, t0_s: float, t1_s: float) -> None:
        """Pause the stream for [t0_s, t1_s) seconds from now."""
        now = self.clock()
        with self._lock:
            self.mocap.inject_dropout(now + t0_s, now + t1_s)

    def _run(self) -> None:
        last = None
        while not self._stop.is_set():
            with self._lock:
                wake = self.mocap.next_event_s()
            delay = wake - self.clock()
            if delay > 0 and self._stop.wait(delay):
                return
            with self._lock:
                poses = self.mocap.poll_arrived(self.clock())
            for pose in poses:                  # every frame, also after the thread was starved
                if pose.t_s != last:
                    last = pose.t_s
                    self._frame(self.clock())
                    self._push(pose)


class SimStreamSource(MocapSource):
    """URI `sim://HOST:PORT`: the pose stream of a SimMocapServer (the module docstring)."""

    def __init__(self, uri: str, host: str, port: int, config: MocapConfig, clock=time.monotonic):
        super().__init__(uri, config, clock)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.connect((host, port))
        self._sock.settimeout(0.1)
        self._start(self._run, "Mocap-simstream")

    def _run(self) -> None:
        sub = b"SUB " + self.config.body.encode()
        next_sub = 0.0
        size = struct.calcsize(STREAM_FMT)
        while not self._stop.is_set():
            now = self.clock()
            if now >= next_sub:
                try:
                    self._sock.send(sub)
                except OSError:
                    pass                          # server not up yet: keep asking
                next_sub = now + 1.0
            try:
                data = self._sock.recv(256)
            except (socket.timeout, ConnectionRefusedError):
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            if len(data) != size:
                continue
            magic, _seq, age_s, visible, *v = struct.unpack(STREAM_FMT, data)
            if magic != STREAM_MAGIC:
                continue
            t = self.clock()
            self._frame(t)
            if not visible:
                self.bodies_seen = ("(another body)",)
                continue
            self._push(Pose(t - age_s, np.array(v[:3]), np.array(v[3:])))

    def close(self) -> None:
        super().close()
        self._sock.close()


def open_sim_mocap(uri: str, config: MocapConfig, params: SimMocapParams | None = None, *,
                   true_pose_fn: Callable[[float], Pose] | None = None, crazyflie_port: int = 19850,
                   clock: Callable[[], float] = time.monotonic) -> MocapSource:
    """Open a simulated mocap URI (the composition root's call; drivers.mocap refuses these):
    `sim` runs a SimMocap in this process on `true_pose_fn` (the simulated vehicle's truth);
    `sim://HOST[:PORT]` subscribes to a SimMocapServer (default port: `crazyflie_port` +
    `params.port_offset`) and waits up to `config.connect_timeout_s` for its first pose."""
    params = params or SimMocapParams()
    kind, host, port = parse_mocap_uri(uri)
    if kind != "sim":
        raise MocapError(f"mocap URI {uri!r}: not a simulated source (expected sim or sim://HOST[:PORT])")
    if host is None:
        if true_pose_fn is None:
            raise MocapError("mocap URI 'sim' needs the simulator's true pose (an in-process simulated "
                             "vehicle); for groundstation sim-crazyflie use sim://127.0.0.1:20850")
        return SimMocapSource(uri, true_pose_fn, config, params, clock)
    src = SimStreamSource(uri, host, port or crazyflie_port + params.port_offset, config, clock)
    if not wait_for_frames(src, config.connect_timeout_s):
        src.close()
        raise MocapError(f"{uri}: no pose stream within {config.connect_timeout_s:g} s "
                         f"(is groundstation sim-crazyflie running?)")
    return src
