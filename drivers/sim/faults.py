"""Faults injected into a mock flight from the command line: `fly --sim --fault KIND@T[:DUR]`.

`T` is seconds after the take-off (the moment the vehicle reached the mission altitude and the
closed loop starts), `DUR` how long the fault lasts (without it: to the end of the flight).
Repeatable; several may overlap. Each acts on the simulated part a real fault would hit, through
that part's own fault hooks, so the ground station sees it only the way it would see the real one:

| KIND                       | acts on                                 | hook                               |
|----------------------------|-----------------------------------------|------------------------------------|
| `camera-dropout[=P]`       | the simulated camera: no frame (P: the  | SimCamera.add_fault("dropout")     |
|                            | probability a frame is lost, default 1) |                                    |
| `camera-snow[=S]`          | carrier lost: band-limited static over  | SimCamera.add_fault("snow")        |
|                            | a faint picture (drivers/sim/analog.py) |                                    |
| `camera-frozen[=P]`        | the receiver repeats its last picture   | SimCamera.add_fault("frozen")      |
| `camera-KIND[=S]`          | the other analog kinds: weak,           | SimCamera.add_fault(KIND)          |
|                            | interference, sync, blue, black         |                                    |
| `mocap-dropout`            | the motion capture stream pauses        | SimMocapSource.inject_dropout      |
| `link-cut`                 | silent cut: every datagram dropped      | SimCrazyflie.cut("silent"), restore|
| `link-refuse`              | socket closed: ICMP port unreachable    | SimCrazyflie.cut("refuse"), restore|
| `packet-loss=P`            | datagrams lost both ways with prob. P   | SimCrazyflie.set_loss(P, P)        |
| `battery-low`              | the battery falls under the landing     | SimCrazyflie.set_battery_soc       |
|                            | threshold (no DUR: it does not recover) |                                    |
| `gust=VX,VY`               | the air moves at (VX, VY) m/s {W}: it   | SimCrazyflie.set_gust              |
|                            | carries the vehicle                     |                                    |

`parse_fault(text)` checks one spec (ValueError, one line, for the CLI's exit 2);
`FaultSchedule(specs, parts).arm(t0)` applies them at their times from a thread of its own (every
wait bounded, `close()` ends it and undoes what is still in force) and reports each start and end
through `on_event(kind, spec, detail)`. Pure scheduling on an injectable clock; the parts are
duck-typed (`FaultParts`), so a test can hand in its own.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Callable

from drivers.sim.analog import KINDS as CAMERA_KINDS

MAX_T_S = 3600.0                # ours: a fault later than an hour after take-off is a typo
MAX_GUST_MPS = 5.0              # ours: a Crazyflie cannot fly in more (its top speed is ~1 m/s here)
WAIT_SLICE_S = 0.05             # the schedule thread checks for close() at least this often

SIM_KINDS = ("mocap-dropout", "link-cut", "link-refuse", "packet-loss", "battery-low", "gust")
KINDS = tuple(f"camera-{k}" for k in CAMERA_KINDS) + SIM_KINDS
_VALUE_NEEDED = {"packet-loss": "a probability in (0, 1]", "gust": "VX,VY in m/s"}
_NO_VALUE = {"mocap-dropout", "link-cut", "link-refuse", "battery-low"}
_NO_DURATION = {"battery-low"}


@dataclass(frozen=True)
class FaultSpec:
    kind: str                         # one of KINDS
    t_s: float                        # start, seconds after take-off
    duration_s: float | None = None   # None: to the end of the flight
    value: tuple[float, ...] = ()     # strength / probability (1 value) or gust (vx, vy)
    text: str = ""                    # as given on the command line

    @property
    def end_s(self) -> float:
        return math.inf if self.duration_s is None else self.t_s + self.duration_s


def _number(text: str, what: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"--fault {spec}: {what}: expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"--fault {spec}: {what}: expected a finite number, got {text!r}")
    return v


def parse_fault(spec: str) -> FaultSpec:
    """`KIND[=VALUE]@T[:DUR]` -> FaultSpec; ValueError (one line) for anything else."""
    usage = f"expected KIND[=VALUE]@T[:DUR] with KIND one of {', '.join(KINDS)}"
    head, at, when = spec.partition("@")
    if not at or not head or not when:
        raise ValueError(f"--fault {spec!r}: {usage}")
    kind, eq, value_text = head.partition("=")
    if kind not in KINDS:
        raise ValueError(f"--fault {spec!r}: unknown kind {kind!r} ({usage})")
    t_text, colon, dur_text = when.partition(":")
    t_s = _number(t_text, "T (seconds after take-off)", spec)
    if not 0.0 <= t_s <= MAX_T_S:
        raise ValueError(f"--fault {spec}: T: expected seconds after take-off in [0, {MAX_T_S:g}], got {t_text}")
    duration = None
    if colon:
        if kind in _NO_DURATION:
            raise ValueError(f"--fault {spec}: {kind} takes no duration (a battery does not recharge in flight)")
        duration = _number(dur_text, "DUR (seconds)", spec)
        if not 0.0 < duration <= MAX_T_S:
            raise ValueError(f"--fault {spec}: DUR: expected seconds in (0, {MAX_T_S:g}], got {dur_text}")
    value: tuple[float, ...] = ()
    if kind in _VALUE_NEEDED and not eq:
        raise ValueError(f"--fault {spec}: {kind} needs ={_VALUE_NEEDED[kind]} (e.g. "
                         f"{'packet-loss=0.3@2:3' if kind == 'packet-loss' else 'gust=1.5,0@2:3'})")
    if eq and kind in _NO_VALUE:
        raise ValueError(f"--fault {spec}: {kind} takes no value")
    if eq and kind == "gust":
        parts = value_text.split(",")
        if len(parts) != 2:
            raise ValueError(f"--fault {spec}: gust: expected VX,VY in m/s, got {value_text!r}")
        value = tuple(_number(p, "gust", spec) for p in parts)
        if math.hypot(*value) > MAX_GUST_MPS:
            raise ValueError(f"--fault {spec}: gust: expected at most {MAX_GUST_MPS:g} m/s, got {value_text}")
    elif eq:
        p = _number(value_text, "value", spec)
        if not 0.0 < p <= 1.0:
            raise ValueError(f"--fault {spec}: {kind}: expected a value in (0, 1], got {value_text}")
        value = (p,)
    return FaultSpec(kind, t_s, duration, value, spec)


class FaultParts:
    """What the schedule acts on (the composition root fills it): the simulated Crazyflie,
    the simulated camera source, the simulated mocap source, and the landing threshold."""

    def __init__(self, sim=None, camera_source=None, mocap=None, battery_land_v: float = 3.1,
                 loss_restore: tuple[float, float] = (0.0, 0.0)):
        self.sim, self.camera_source, self.mocap = sim, camera_source, mocap
        self.battery_land_v = battery_land_v
        self.loss_restore = loss_restore

    def missing_for(self, spec: FaultSpec) -> str | None:
        """What this fault needs and is not there (None: it can be applied)."""
        if spec.kind.startswith("camera-"):
            ok = self.camera_source is not None and hasattr(self.camera_source, "add_fault_now")
            return None if ok else "the simulated camera (--camera sim)"
        if spec.kind == "mocap-dropout":
            ok = self.mocap is not None and hasattr(self.mocap, "inject_dropout")
            return None if ok else "the simulated motion capture in this process (--mocap sim)"
        return None if self.sim is not None else "the simulated Crazyflie served here (--sim)"


class FaultSchedule:
    """Applies FaultSpecs at their times after `arm(t0)` (module docstring)."""

    def __init__(self, specs: list[FaultSpec], parts: FaultParts,
                 on_event: Callable[[str, FaultSpec, str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.specs, self.parts, self.on_event, self.clock = list(specs), parts, on_event, clock
        self.t0: float | None = None
        self.log: list[tuple[float, str, str]] = []      # (t since take-off, "start"/"end", spec text)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._active: list[FaultSpec] = []

    def check(self) -> None:
        """ValueError if a spec needs a part that is not there (before anything flies)."""
        for s in self.specs:
            missing = self.parts.missing_for(s)
            if missing:
                raise ValueError(f"--fault {s.text}: needs {missing}")

    def arm(self, t0: float | None = None) -> "FaultSchedule":
        """Start the clock of the faults (the take-off) and the thread that applies them."""
        if self._thread is not None or not self.specs:
            return self
        self.t0 = self.clock() if t0 is None else t0
        self._thread = threading.Thread(target=self._run, name="FaultSchedule", daemon=True)
        self._thread.start()
        return self

    def _timeline(self) -> list[tuple[float, int, str, FaultSpec]]:
        out = []
        for i, s in enumerate(self.specs):
            out.append((s.t_s, i, "start", s))
            if s.duration_s is not None:
                out.append((s.end_s, i, "end", s))
        return sorted(out, key=lambda e: (e[0], e[1], e[2] != "end"))

    def _run(self) -> None:
        for t_rel, _i, what, spec in self._timeline():
            while not self._stop.is_set():
                left = self.t0 + t_rel - self.clock()
                if left <= 0:
                    break
                self._stop.wait(min(left, WAIT_SLICE_S))
            if self._stop.is_set():
                return
            self._apply(what, spec)

    def _apply(self, what: str, spec: FaultSpec) -> None:
        t_rel = self.clock() - self.t0
        try:
            detail = self._start(spec) if what == "start" else self._end(spec)
        except Exception as exc:               # a fault hook failing must not stop the others
            detail = f"could not be applied: {type(exc).__name__}: {exc}"
        if what == "start":
            self._active.append(spec)
        elif spec in self._active:
            self._active.remove(spec)
        self.log.append((round(t_rel, 3), what, spec.text))
        if self.on_event is not None:
            try:
                self.on_event(what, spec, detail)
            except Exception:
                pass

    def _start(self, spec: FaultSpec) -> str:
        p, k = self.parts, spec.kind
        dur = math.inf if spec.duration_s is None else spec.duration_s
        if k.startswith("camera-"):
            strength = spec.value[0] if spec.value else 1.0
            p.camera_source.add_fault_now(k[len("camera-"):], dur, strength)
            return f"camera {k[len('camera-'):]} (strength {strength:g})"
        if k == "mocap-dropout":
            p.mocap.inject_dropout(0.0, dur)
            return "motion capture stream paused"
        if k in ("link-cut", "link-refuse"):
            p.sim.cut("silent" if k == "link-cut" else "refuse")
            return "link cut: every datagram dropped" if k == "link-cut" else "link refused: socket closed"
        if k == "packet-loss":
            p.sim.set_loss(spec.value[0], spec.value[0])
            return f"packet loss {spec.value[0]:g} both ways"
        if k == "battery-low":
            volts = p.sim.set_battery_under(p.battery_land_v - 0.1)
            return f"battery at {volts:.2f} V under load (landing threshold {p.battery_land_v:g} V)"
        if k == "gust":
            p.sim.set_gust(*spec.value)
            return f"gust ({spec.value[0]:g}, {spec.value[1]:g}) m/s"
        raise ValueError(k)                     # pragma: no cover - parse_fault knows the kinds

    def _end(self, spec: FaultSpec) -> str:
        p, k = self.parts, spec.kind
        if k.startswith("camera-") or k == "mocap-dropout":
            return "over"                         # the interval given at the start ends by itself
        if k in ("link-cut", "link-refuse"):
            p.sim.restore()
            return "link restored"
        if k == "packet-loss":
            p.sim.set_loss(*p.loss_restore)
            return "packet loss back to the configuration's"
        if k == "gust":
            p.sim.set_gust(0.0, 0.0)
            return "calm"
        return "over"

    def close(self) -> None:
        """Stop the thread; undo what is still in force (the simulated vehicle is left calm)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        for spec in list(self._active):
            if spec.kind in ("gust", "packet-loss"):
                try:
                    self._end(spec)
                except Exception:
                    pass
