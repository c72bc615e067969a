"""Motion capture behind a URI: the newest timestamped pose of one rigid body, and its health.

URIs:
  optitrack://HOST   vicon://HOST   qualisys://HOST[:PORT]   vrpn://HOST
                     the `motioncapture` package (libmotioncapture); HOST is resolved to an IP
                     address first (the package refuses names such as `localhost`)
  mock               motioncapture's mock: a static pose (`mocap.mock_position_m`)

The simulated sources `sim` (in process) and `sim://HOST[:PORT]` (the stream of `groundstation
sim-crazyflie`) live in drivers/sim/mocap.py and are opened by the composition root
(groundstation/cli); this real driver knows nothing of the simulator and refuses them.
`parse_mocap_uri` knows the whole grammar, so a composition root can tell which is which.

Each source runs one thread that keeps the newest pose; `latest()` never blocks, and
`wait_newer()` lets a forwarder (drivers.crazyflie) send each pose once. Poses are stamped on
arrival (`clock()`, monotonic). `MocapSource` is also the base of the simulated sources.
motioncapture's `connect()` can block forever when nothing answers, holding the GIL, and
`waitForNextFrame()` has no timeout (DESIGN.md), so those backends run in a worker process:
`open_mocap` enforces its own `connect_timeout_s` and kills a worker that does not answer.

Health: the body's pose rate over the last second and the age of the newest pose; healthy is
`rate_min_hz`..`rate_max_hz` (80–120 Hz, DESIGN.md) and younger than `max_age_s`. A tracking loss
shows as frames without the body; a stream pause as no frames at all.

OptiTrack set-ups streaming Y-up: `y_up: true` remaps to Z-up by a +90° rotation about x,
(x, y, z) -> (x, -z, y), applied to the position and, by conjugation, to the attitude.
"""
from __future__ import annotations

import math
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable
from urllib.parse import urlparse

import numpy as np

from groundstation.interfaces import Pose
from groundstation.rotations import quat_conj, quat_mul

MOTIONCAPTURE_KINDS = ("optitrack", "vicon", "qualisys", "vrpn")
_Q_X90 = np.array([math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4)])   # +90° about x, xyzw


class MocapError(Exception):
    """A motion-capture problem worded for the operator (bad URI, no answer, ...)."""


@dataclass(frozen=True)
class MocapConfig:
    """The `mocap:` section of the configuration (its `sim:` part: drivers.sim.mocap.SimMocapParams)."""
    body: str = "cf"
    connect_timeout_s: float = 3.0
    rate_min_hz: float = 80.0
    rate_max_hz: float = 120.0
    max_age_s: float = 0.05
    y_up: bool = False
    mock_position_m: tuple = (0.0, 0.0, 0.0)
    mock_rate_hz: int = 100

    @staticmethod
    def from_config(cfg: dict) -> "MocapConfig":
        m = cfg["mocap"]
        pos = m["mock_position_m"]
        if len(pos) != 3 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pos):
            from groundstation.config import ConfigError
            raise ConfigError(f"mocap.mock_position_m: expected [x_m, y_m, z_m], got {pos!r}")
        if m["rate_min_hz"] > m["rate_max_hz"]:
            from groundstation.config import ConfigError
            raise ConfigError("mocap.rate_min_hz: expected a value below mocap.rate_max_hz")
        return MocapConfig(body=m["body"], connect_timeout_s=m["connect_timeout_s"],
                           rate_min_hz=m["rate_min_hz"], rate_max_hz=m["rate_max_hz"],
                           max_age_s=m["max_age_s"], y_up=m["y_up"],
                           mock_position_m=tuple(float(v) for v in m["mock_position_m"]),
                           mock_rate_hz=m["mock_rate_hz"])


@dataclass(frozen=True)
class MocapHealth:
    rate_hz: float              # poses of the body per second, last second
    frame_rate_hz: float        # frames per second (with or without the body), last second
    age_s: float | None         # age of the newest pose; None before the first
    healthy: bool
    status: str                 # "ok", or what is wrong, for the operator


def y_up_to_z_up(position_m, quat_xyzw) -> tuple[np.ndarray, np.ndarray]:
    """Remap a Y-up pose to Z-up: rotate the frame +90° about x, (x, y, z) -> (x, -z, y)."""
    x, y, z = (float(v) for v in position_m)
    q = np.asarray(quat_xyzw, float)
    return np.array([x, -z, y]), quat_mul(quat_mul(_Q_X90, q), quat_conj(_Q_X90))


class MocapSource:
    """Newest pose + health; subclasses feed `_push` / `_frame` from their thread."""

    def __init__(self, uri: str, config: MocapConfig, clock: Callable[[], float] = time.monotonic):
        self.uri, self.config, self.clock = uri, config, clock
        self._cond = threading.Condition()
        self._latest: Pose | None = None
        self._pose_times: deque[float] = deque()
        self._frame_times: deque[float] = deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.bodies_seen: tuple[str, ...] = ()
        self.error: str | None = None

    def _frame(self, t_s: float) -> None:
        with self._cond:
            self._frame_times.append(t_s)
            self._trim(self._frame_times, t_s)

    def _push(self, pose: Pose) -> None:
        if self.config.y_up:
            p, q = y_up_to_z_up(pose.position_m, pose.quat_xyzw)
            pose = Pose(pose.t_s, p, q)
        if not (np.all(np.isfinite(pose.position_m)) and np.all(np.isfinite(pose.quat_xyzw))):
            return
        with self._cond:
            self._latest = pose
            self._pose_times.append(pose.t_s)
            self._trim(self._pose_times, pose.t_s)
            self._cond.notify_all()

    @staticmethod
    def _trim(times: deque, now: float) -> None:
        while times and times[0] < now - 1.0:
            times.popleft()

    def latest(self) -> Pose | None:
        with self._cond:
            return self._latest

    def wait_newer(self, after_t_s: float | None, timeout_s: float) -> Pose | None:
        """The newest pose stamped after `after_t_s` (any pose if None), waiting at most `timeout_s`."""
        deadline = self.clock() + timeout_s
        with self._cond:
            while self._latest is None or (after_t_s is not None and self._latest.t_s <= after_t_s):
                remaining = deadline - self.clock()
                if remaining <= 0 or self._stop.is_set():
                    return None
                self._cond.wait(remaining)
            return self._latest

    def health(self) -> MocapHealth:
        now = self.clock()
        c = self.config
        with self._cond:
            self._trim(self._pose_times, now)
            self._trim(self._frame_times, now)
            rate = float(len(self._pose_times))
            frames = float(len(self._frame_times))
            age = None if self._latest is None else now - self._latest.t_s
        if self.error:
            status = self.error
        elif frames == 0 and rate == 0:
            status = "no frames (stream paused or not connected)"
        elif rate == 0:
            seen = ", ".join(self.bodies_seen) or "none"
            status = f"rigid body {c.body!r} not tracked (bodies in frames: {seen})"
        elif age is not None and age > c.max_age_s:
            status = f"newest pose is {age * 1000:.0f} ms old"
        elif rate < c.rate_min_hz:
            status = f"rate {rate:.0f} Hz below {c.rate_min_hz:.0f} Hz"
        elif rate > c.rate_max_hz:
            status = f"rate {rate:.0f} Hz above {c.rate_max_hz:.0f} Hz"
        else:
            status = "ok"
        return MocapHealth(rate, max(frames, rate), age, status == "ok", status)

    def _start(self, target, name: str) -> None:
        self._thread = threading.Thread(target=target, name=name, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=0.5)      # a thread stuck in motioncapture stays behind

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# The worker runs motioncapture in its own process: `motioncapture.connect()` blocks while
# holding the GIL (measured with 1.1: an OptiTrack host that never answers freezes every thread
# of the process), so only a process the driver can kill keeps the ground station alive.
# Protocol on its stdout, one line per event: "C" connected, "E <message>" error,
# "F <t_monotonic> x y z qx qy qz qw" the body's pose, "N <t_monotonic> <bodies,...>" a frame
# without the body.
_WORKER = r"""
import json, sys, time
import motioncapture
kind, cfg, body = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3]
out = sys.stdout
try:
    mc = motioncapture.connect(kind, cfg)
except Exception as exc:
    out.write("E %s\n" % str(exc).replace("\n", " ")); out.flush(); sys.exit(1)
out.write("C\n"); out.flush()
while True:
    mc.waitForNextFrame()
    t = time.monotonic()
    bodies = mc.rigidBodies
    rb = bodies.get(body)
    if rb is None:
        out.write("N %.6f %s\n" % (t, ",".join(sorted(bodies))[:200]))
    else:
        p, q = rb.position, rb.rotation
        out.write("F %.6f %.6f %.6f %.6f %.7f %.7f %.7f %.7f\n" % (t, p[0], p[1], p[2], q.x, q.y, q.z, q.w))
    out.flush()
"""


class MotionCaptureSource(MocapSource):
    """optitrack / vicon / qualisys / vrpn / mock through the motioncapture package, in a worker process."""

    def __init__(self, uri: str, kind: str, mc_cfg: dict, config: MocapConfig, clock=time.monotonic):
        import json
        import subprocess
        import sys
        super().__init__(uri, config, clock)
        self.connected = threading.Event()
        # Its own session: a Ctrl-C (or the terminal closing) signals the whole foreground group,
        # and a worker killed by it would stop the poses while the flight lands on them.
        self._proc = subprocess.Popen([sys.executable, "-c", _WORKER, kind, json.dumps(mc_cfg), config.body],
                                      stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                      stderr=subprocess.DEVNULL, text=True, bufsize=1, start_new_session=True)
        self._start(self._run, f"Mocap-{kind}")

    def _run(self) -> None:
        same_clock = self.clock is time.monotonic
        for line in self._proc.stdout:          # ends when the worker exits or is killed
            kind, _, rest = line.rstrip("\n").partition(" ")
            if kind == "F":
                v = [float(x) for x in rest.split()]
                t = v[0] if same_clock else self.clock()
                self._frame(t)
                self._push(Pose(t, np.array(v[1:4]), np.array(v[4:8])))
            elif kind == "N":
                t_str, _, names = rest.partition(" ")
                self._frame(float(t_str) if same_clock else self.clock())
                self.bodies_seen = tuple(n for n in names.split(",") if n)[:8]
            elif kind == "C":
                self.connected.set()
            elif kind == "E":
                self.error = f"{self.uri}: {rest}"
                self.connected.set()
        if not self._stop.is_set() and self.error is None:
            self.error = f"{self.uri}: the motioncapture worker stopped"

    def close(self) -> None:
        self._stop.set()
        if self._proc.poll() is None:
            self._proc.kill()
        try:
            self._proc.wait(timeout=1.0)
        except Exception:
            pass
        super().close()
        self._proc.stdout.close()


def parse_mocap_uri(uri: str) -> tuple[str, str | None, int | None]:
    """(kind, host, port) of a mocap URI; raises MocapError for anything else."""
    if uri in ("mock", "sim"):
        return uri, None, None
    parsed = urlparse(uri)
    kind = parsed.scheme
    if kind not in MOTIONCAPTURE_KINDS + ("sim",) or not parsed.hostname:
        raise MocapError(f"mocap URI {uri!r}: expected optitrack://HOST, vicon://HOST, qualisys://HOST, "
                         f"vrpn://HOST, mock, sim or sim://HOST[:PORT]")
    try:
        port = parsed.port
    except ValueError:
        raise MocapError(f"mocap URI {uri!r}: bad port") from None
    return kind, parsed.hostname, port


def wait_for_frames(src: MocapSource, timeout_s: float) -> bool:
    """Wait (real time) until the first frame, with or without the body; False on timeout or error."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if src.latest() is not None or src.health().frame_rate_hz > 0 or src.error:
            return not src.error
        time.sleep(0.01)
    return False


def open_mocap(uri: str, config: MocapConfig | None = None, *,
               clock: Callable[[], float] = time.monotonic) -> MocapSource:
    """Open the motion capture at a real `uri` (or motioncapture's `mock`) tracking
    `config.body`. Waits up to `connect_timeout_s` for the system to answer (first frame);
    raises MocapError if it does not, and for a simulated URI (see the module docstring)."""
    config = config or MocapConfig()
    kind, host, port = parse_mocap_uri(uri)
    if kind == "sim":
        raise MocapError(f"mocap URI {uri!r} is a simulated source: the composition root (groundstation "
                         f"fly) opens it through drivers.sim.mocap.open_sim_mocap, not drivers.mocap")
    if kind == "mock":
        x, y, z = config.mock_position_m
        mc_cfg = {"rigid_bodies": f"{config.body}({x},{y},{z},1,0,0,0)", "frequency": str(int(config.mock_rate_hz))}
    else:
        try:
            ip = socket.gethostbyname(host)
        except OSError:
            raise MocapError(f"{uri}: cannot resolve host {host!r}") from None
        mc_cfg = {"hostname": ip}
        if port is not None:
            mc_cfg["port" if kind == "qualisys" else "port_command"] = str(port)
    src = MotionCaptureSource(uri, kind, mc_cfg, config, clock)
    try:
        if not src.connected.wait(config.connect_timeout_s):
            raise MocapError(f"{uri}: no answer within {config.connect_timeout_s:g} s (is the mocap software "
                             f"streaming to this machine? unicast/multicast settings?)")
        if src.error:
            raise MocapError(src.error)
        if not wait_for_frames(src, config.connect_timeout_s):
            raise MocapError(f"{uri}: connected but no frames within {config.connect_timeout_s:g} s")
    except BaseException:                   # also a signal's exception: never leave the worker behind
        src.close()
        raise
    return src
