"""`groundstation check`: the pre-flight check, without taking off.

    groundstation check [--sim --world W] [--uri U] [--camera C] [--mocap M] [--mission M]
                        [--config C] [--json]

Checks the parts named on the command line (none named: every part the configuration names:
`link.uri`, `capture.device`, `mocap.uri`; `--sim`: the simulated Crazyflie served here, the
simulated camera and motion capture), each with a bounded wait, and prints one line per part:

- camera: frame rate against `camera.rate_hz`, delivered size and format, the share of frames
  the signal gate passes (`flight.check.min_frame_rate_frac`, `min_gate_pass`);
- mocap: pose rate, age of the newest pose, the rigid body's position, tracked or not (healthy:
  `mocap.rate_min_hz`..`rate_max_hz`, younger than `mocap.max_age_s`);
- link: round trip, link quality, battery voltage, the firmware's supervisor / arming state,
  the estimator's yaw against the motion capture when both are there (`max_latency_ms`,
  `min_link_quality`, `min_battery_v`; locked, crashed, tumbled or flying fails); a warning for
  the factory radio address E7E7E7E7E7 (anyone on that channel can command the drone);
- mission (with `--mission`): the start (the motion capture's position, or the world's start)
  inside the geofence and on the floor, every waypoint inside the geofence.

`--json` prints one object: {"ok": bool, "parts": {"camera": {"ok": ..., ...}, ...}, "warnings": [...]}.
Exit 0 when every checked part is healthy, 1 when one is not, 2 for bad input, 130 when a
signal stopped it. Never a hang: the motion capture and the link are opened on their own
threads, each bounded (`mocap.connect_timeout_s` for an answer and again for frames, in a
worker process killed on timeout; `flight.check.link_timeout_s`, one attempt), while the camera
is watched (`flight.check.watch_s`). SIGINT, SIGTERM and SIGHUP stop it cleanly: what was
opened is closed, the parts checked so far are printed.

`fly` runs the same judgement (`run_checks`) on its open devices before it takes off and refuses
to when a part fails.
"""
from __future__ import annotations

import json
import math
import sys
import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np

from groundstation.cli import UsageError
from groundstation.cli._signals import StopSignals
from groundstation.config import ConfigError, load_config

NAME = "check"
HELP = "pre-flight check without taking off: camera, motion capture, link, mission (exit 0 healthy, 1 not)"
FACTORY_ADDRESS = "E7E7E7E7E7"
INTERRUPTED_EXIT = 130
JOIN_MARGIN_S = 2.0             # beyond a part's own bound, the most we wait for its thread
# supervisor.info bits (CRTP.md §7.3)
_CAN_ARM, _ARMED, _AUTO_ARM, _CAN_FLY, _FLYING, _TUMBLED, _LOCKED, _CRASHED = (1, 2, 4, 8, 16, 32, 64, 128)


@dataclass
class Part:
    """One checked part: healthy or not, its line, its figures (for --json)."""
    name: str
    ok: bool
    text: str
    data: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def line(self) -> str:
        return f"{self.name}: {'ok' if self.ok else 'FAIL'}: {self.text}"


@dataclass(frozen=True)
class CheckSettings:
    watch_s: float = 1.0
    link_timeout_s: float = 5.0
    min_frame_rate_frac: float = 0.8
    min_gate_pass: float = 0.9
    max_latency_ms: float = 50.0
    min_link_quality: float = 80.0
    min_battery_v: float = 3.7
    camera_rate_hz: float = 30.0

    @staticmethod
    def from_config(cfg: dict) -> "CheckSettings":
        c = cfg["flight"]["check"]
        return CheckSettings(watch_s=c["watch_s"], link_timeout_s=c["link_timeout_s"],
                             min_frame_rate_frac=c["min_frame_rate_frac"], min_gate_pass=c["min_gate_pass"],
                             max_latency_ms=c["max_latency_ms"], min_link_quality=c["min_link_quality"],
                             min_battery_v=c["min_battery_v"], camera_rate_hz=cfg["camera"]["rate_hz"])


def add_arguments(p) -> None:
    p.add_argument("--sim", action="store_true",
                   help="check the simulated set-up: a simulated Crazyflie served here, simulated camera and mocap (needs --world)")
    p.add_argument("--world", help="world YAML of the simulated parts")
    p.add_argument("--uri", help="Crazyflie URI to check (radio://..., udp://HOST:PORT)")
    p.add_argument("--camera", help="camera to check: /dev/videoN, index, name fragment, file:PATH or sim")
    p.add_argument("--mocap", help="motion capture to check: optitrack://IP, vicon://IP, qualisys://IP, vrpn://IP, mock, sim, sim://HOST:PORT")
    p.add_argument("--mission", help="mission YAML: its start and waypoints against its geofence")
    p.add_argument("--config", help="configuration YAML merged over configs/default.yaml")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated devices")


# ---- watching and judging open devices (also fly's pre-flight) ---------------------------------
def watch_camera(tee, gated, seconds: float, stop=None) -> dict:
    """Read frames through the gate for `seconds`; what was delivered and what the gate passed.
    The rate is the camera's own: its frames' sequence numbers and stamps over the watch, so a
    reader that was late (a busy machine) does not make a slow camera of a good one."""
    c0 = gated.gate.counts
    checked0, passed0, rejected0 = c0.checked, c0.passed, dict(c0.rejected)
    frames0 = tee.frames
    first = None
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds and not (stop is not None and stop.is_set()):
        gated.read(0.1)
        if first is None and tee.last_seq is not None and tee.frames > frames0:
            first = (tee.last_seq, tee.last_t_s)
    dt = max(1e-6, time.monotonic() - t0)
    c = gated.gate.counts
    rate = None
    if first is not None and tee.last_seq is not None and tee.last_t_s > first[1]:
        rate = (tee.last_seq - first[0]) / (tee.last_t_s - first[1])
    return {"frames": tee.frames - frames0, "seconds": dt, "rate_hz": rate, "checked": c.checked - checked0,
            "passed": c.passed - passed0, "rejected": {k: v - rejected0.get(k, 0) for k, v in c.rejected.items()
                                                       if v - rejected0.get(k, 0)},
            "shape": tee.last_shape, "dtype": tee.last_dtype}


def judge_camera(w: dict, s: CheckSettings) -> Part:
    if w["frames"] == 0:
        return Part("camera", False, f"no frame within {w['seconds']:.1f} s", {"rate_hz": 0.0, "frames": 0})
    rate = w["rate_hz"] if w.get("rate_hz") is not None else w["frames"] / w["seconds"]
    share = w["passed"] / w["checked"] if w["checked"] else 0.0
    h, wd = w["shape"][:2]
    fmt = "BGR" if len(w["shape"]) == 3 else "grey"
    data = {"rate_hz": round(rate, 2), "size_px": [wd, h], "format": f"{fmt} {w['dtype']}",
            "frames": w["frames"], "gate_pass": round(share, 3), "rejected": w["rejected"]}
    rej = ", ".join(f"{k} {v}" for k, v in w["rejected"].items())
    text = (f"{rate:.1f} Hz ({s.camera_rate_hz:g} Hz asked), {wd}x{h} {fmt} {w['dtype']}, "
            f"gate passed {100 * share:.0f} % of {w['checked']} frames{f' (rejected: {rej})' if rej else ''}")
    problems = []
    if rate < s.min_frame_rate_frac * s.camera_rate_hz:
        problems.append(f"frame rate under {s.min_frame_rate_frac * s.camera_rate_hz:.0f} Hz")
    if share < s.min_gate_pass:
        problems.append(f"the gate passes under {100 * s.min_gate_pass:.0f} % (weak signal? antenna, channel)")
    return Part("camera", not problems, text + ("; " + "; ".join(problems) if problems else ""), data)


def judge_mocap(source) -> Part:
    h = source.health()
    pose = source.latest()
    data = {"rate_hz": round(h.rate_hz, 1), "age_ms": None if h.age_s is None else round(h.age_s * 1e3, 1),
            "position_m": None if pose is None else [round(float(v), 3) for v in pose.position_m],
            "tracked": bool(h.rate_hz > 0 and pose is not None), "body": source.config.body, "uri": source.uri}
    where = "no pose" if pose is None else "at ({:.2f}, {:.2f}, {:.2f}) m".format(*pose.position_m)
    age = "" if h.age_s is None else f", newest pose {h.age_s * 1e3:.0f} ms old"
    text = (f"{source.uri}: {h.rate_hz:.0f} Hz{age}, body {source.config.body!r} {where}, "
            f"{'tracked' if data['tracked'] else 'not tracked'}" + ("" if h.healthy else f"; {h.status}"))
    return Part("mocap", h.healthy, text, data)


def _supervisor_text(bits: int | None) -> tuple[str, bool]:
    if bits is None:
        return "supervisor state unknown (no supervisor.info yet)", True
    if bits < 0:
        return "no supervisor (old firmware)", True
    bad = [n for b, n in ((_LOCKED, "LOCKED (reboot it)"), (_CRASHED, "crashed"), (_TUMBLED, "tumbled"),
                          (_FLYING, "already flying")) if bits & b]
    good = [n for b, n in ((_ARMED, "armed"), (_AUTO_ARM, "auto-arm"), (_CAN_ARM, "can be armed"),
                           (_CAN_FLY, "can fly")) if bits & b]
    return f"supervisor {', '.join(bad + good) or 'not ready'} (0x{bits:04X})", not bad


def judge_link(link, s: CheckSettings, mocap_pose=None) -> Part:
    from drivers.crazyflie.yaw import attitude_error
    h = link.health()
    bat = link.battery()
    bits = link.supervisor_info()
    sup_text, sup_ok = _supervisor_text(bits)
    st = link.state()
    yaw_err = None
    if st is not None and mocap_pose is not None:
        yaw_err = attitude_error(st, mocap_pose)[0]
    data = {"uri": link.uri, "connect_s": round(link.connect_s, 3), "latency_ms": h.latency_ms,
            "link_quality": h.link_quality, "battery_v": None if bat is None else round(bat[0], 3),
            "supervisor_bits": bits, "supervisor": sup_text,
            "yaw_error_deg": None if yaw_err is None else round(yaw_err, 2)}
    problems = []
    if h.latency_ms is None:
        problems.append("no ping answered")
    elif h.latency_ms > s.max_latency_ms:
        problems.append(f"round trip over {s.max_latency_ms:g} ms")
    if h.link_quality is None or h.link_quality < s.min_link_quality:
        problems.append(f"link quality under {s.min_link_quality:g} %")
    if bat is None:
        problems.append("no battery reading")
    elif bat[0] < s.min_battery_v:
        problems.append(f"battery under {s.min_battery_v:g} V: charge it")
    if not sup_ok:
        problems.append("the supervisor refuses to fly")
    lat = "?" if h.latency_ms is None else f"{h.latency_ms:.1f} ms"
    q = "?" if h.link_quality is None else f"{h.link_quality:.0f} %"
    text = (f"{link.uri}: round trip {lat}, link quality {q}, battery "
            f"{'?' if bat is None else f'{bat[0]:.2f} V'}, {sup_text}")
    if yaw_err is not None:
        text += f"; estimator yaw {yaw_err:+.1f} deg off the motion capture (fly sets it from mocap before take-off)"
    part = Part("link", not problems, text + ("; " + "; ".join(problems) if problems else ""), data)
    part.warnings += address_warning(link.uri)
    return part


def address_warning(uri: str) -> list[str]:
    """The warning for a Crazyradio URI with the factory address (empty otherwise)."""
    if uri.startswith("radio://") and uri.upper().rstrip("/").endswith("/" + FACTORY_ADDRESS):
        return [f"link: the radio address is the factory default {FACTORY_ADDRESS}: anyone on this channel "
                "can command the drone (give it your own address with cfclient, then use it in the URI)"]
    return []


def judge_mission(mission, start_xy, floor_extent_m=None, margin_m: float = 0.0, source: str = "start") -> Part:
    from groundstation.mission import check_start
    fence = mission.geofence_m
    data = {"name": mission.name, "geofence_m": list(fence) if fence else None,
            "waypoints": len(mission.waypoints_xy_m), "start_xy_m": None if start_xy is None else
            [round(float(v), 3) for v in start_xy[:2]]}
    problems = []
    if start_xy is not None:
        try:
            check_start(start_xy, mission, floor_extent_m=floor_extent_m, geofence_margin_m=margin_m, source=source)
        except ConfigError as exc:
            problems.append(str(exc))
    if fence is not None:
        x0, y0, x1, y1 = fence
        out = [i + 1 for i, (x, y) in enumerate(mission.waypoints_xy_m)
               if not (x0 + margin_m <= x <= x1 - margin_m and y0 + margin_m <= y <= y1 - margin_m)]
        if out:
            problems.append(f"waypoint(s) {', '.join(map(str, out))} outside the geofence {list(fence)}")
    start = "start not checked (no position)" if start_xy is None else "start ({:.2f}, {:.2f})".format(*start_xy[:2])
    where = f"the geofence {list(fence)}" if fence else "no geofence (set one for a real room)"
    text = f"{mission.name}: {start}, {len(mission.waypoints_xy_m)} waypoint(s), {where}"
    part = Part("mission", not problems, text + ("; " + "; ".join(problems) if problems else ""), data)
    if fence is None:
        part.warnings.append("mission: no geofence: the supervisor cannot keep the drone in the room")
    return part


def run_checks(*, tee=None, gated=None, mocap=None, link=None, mission=None, settings: CheckSettings,
               start_xy=None, floor_extent_m=None, margin_m: float = 0.0, stop=None, watch: bool = True) -> list[Part]:
    """Judge the open devices (the camera watched for `settings.watch_s`, which also lets the
    link's and the mocap's rates build up)."""
    parts = []
    if gated is not None:
        parts.append(judge_camera(watch_camera(tee, gated, settings.watch_s, stop), settings))
    elif watch:
        t_end = time.monotonic() + min(settings.watch_s, 1.2)     # rates are over the last second
        while time.monotonic() < t_end and not (stop is not None and stop.is_set()):
            time.sleep(0.05)
    pose = None
    if mocap is not None:
        parts.append(judge_mocap(mocap))
        pose = mocap.latest()
    if link is not None:
        parts.append(judge_link(link, settings, pose))
    if mission is not None:
        xy = start_xy if pose is None else pose.position_m[:2]
        parts.append(judge_mission(mission, xy, floor_extent_m, margin_m,
                                   "start (motion capture)" if pose is not None else "start"))
    return parts


# ---- the command ---------------------------------------------------------------------------
def _plan(args, cfg: dict) -> dict:
    """Which parts, from which URIs (UsageError for what cannot be checked as asked)."""
    if args.sim:
        if args.uri or (args.camera not in (None, "sim")) or (args.mocap not in (None, "sim")):
            raise UsageError("--sim checks the simulated Crazyflie, camera and mocap: leave out --uri, --camera, --mocap")
        if not args.world:
            raise UsageError("--sim: give --world W.yaml (the simulated floor)")
        return {"uri": "udp://127.0.0.1:0", "camera": "sim", "mocap": "sim", "serve_sim": True}
    named = {k: getattr(args, k) for k in ("uri", "camera", "mocap") if getattr(args, k)}
    if not named:
        named = {"uri": cfg["link"]["uri"], "camera": cfg["capture"]["device"], "mocap": cfg["mocap"]["uri"]}
    uses_sim = "sim" in (named.get("camera"), named.get("mocap"))
    if uses_sim and not (args.world and str(named.get("uri", "")).startswith("udp://")):
        raise UsageError("camera or mocap `sim` needs the simulated Crazyflie served here: --sim --world W, "
                         "or --uri udp://HOST:PORT --world W")
    return {**named, "serve_sim": uses_sim}


def _open_link(uri: str, cfg: dict, s: CheckSettings):
    from drivers.crazyflie import CrazyflieLink, LinkConfig
    config = replace(LinkConfig.from_config(cfg), connect_timeout_s=s.link_timeout_s, connect_retries=0)
    return CrazyflieLink.connect(uri, config)


ORDER = ("camera", "mocap", "link", "mission")
_EMPTY = {"camera": {"rate_hz": 0.0, "size_px": None, "format": None, "frames": 0, "gate_pass": None},
          "mocap": {"rate_hz": 0.0, "age_ms": None, "position_m": None, "tracked": False},
          "link": {"latency_ms": None, "link_quality": None, "battery_v": None, "supervisor": None}}


def _failed(name: str, exc: BaseException | str) -> Part:
    """A part that could not even be opened (its figures empty)."""
    text = str(exc)
    for prefix in ("--mocap ", "--camera "):
        if text.startswith(prefix):
            text = text.split(": ", 1)[-1] if ": " in text else text
    return Part(name, False, text.strip() or type(exc).__name__, dict(_EMPTY.get(name, {})))


def run(args) -> int:
    import logging
    from groundstation.cli._devices import build_sim, open_any_mocap, open_camera_chain
    from groundstation.mission import load_mission
    logging.getLogger("cflib").setLevel(logging.CRITICAL)     # our lines say what failed
    logging.getLogger("drivers.crazyflie").setLevel(logging.ERROR)
    if not 0 <= args.seed < 2**32:
        raise UsageError(f"--seed: expected an integer in [0, 2**32), got {args.seed}")
    cfg = load_config(args.config)
    s = CheckSettings.from_config(cfg)
    plan = _plan(args, cfg)
    mission = load_mission(args.mission) if args.mission else None
    world = None
    if args.world:
        from drivers.sim.world import load_world
        world = load_world(args.world)
    parts: list[Part] = []
    opened: list = []
    sim = link = mocap = tee = gated = None
    interrupted = None
    with StopSignals() as stop:
        try:
            if plan["serve_sim"]:
                sim = build_sim(cfg, plan.get("uri", "udp://127.0.0.1:0"), world, args.seed)
                opened.append(sim.stop)
            uri = sim.uri if sim is not None and plan.get("uri") else plan.get("uri")
            opening = {}
            if plan.get("mocap"):
                opening["mocap"] = _Opening(open_any_mocap, plan["mocap"], cfg, sim)
            if uri:
                opening["link"] = _Opening(_open_link, uri, cfg, s)
            if plan.get("camera"):
                try:
                    tee, gated, _model, _src = open_camera_chain(plan["camera"], cfg, _camera_base(cfg), world,
                                                                 sim, args.seed)
                    opened.append(gated.close)
                    parts.append(judge_camera(watch_camera(tee, gated, s.watch_s, stop), s))
                except UsageError as exc:
                    parts.append(_failed("camera", exc))
            bound = {"mocap": 2 * cfg["mocap"]["connect_timeout_s"], "link": s.link_timeout_s}
            for name, op in opening.items():
                # the mocap's worker process is killed by its own bound: always wait for it (a
                # process left behind would outlive this one); the link's threads die with us
                interruptible = name == "link"
                t_end = time.monotonic() + bound[name] + JOIN_MARGIN_S
                while not op.done.wait(0.05) and time.monotonic() < t_end:
                    if interruptible and stop.is_set():
                        break
                if not op.done.is_set():
                    parts.append(_failed(name, "not checked (interrupted)" if stop.is_set() else
                                         f"no answer within {bound[name]:g} s"))
                    op.close_when_done = True
                    if op.done.is_set() and op.result is not None:      # it returned just now
                        _close(op.result.close)
                    continue
                if op.error is not None:
                    parts.append(_failed(name, op.error))
                    if name == "link":
                        parts[-1].warnings += address_warning(uri)
                    continue
                opened.append(op.result.close)
                if name == "mocap":
                    mocap = op.result
                else:
                    link = op.result
            if (mocap is not None or link is not None) and not stop.is_set():
                waited = s.watch_s if gated is None else 0.0           # the camera watch gave them time
                t_end = time.monotonic() + max(waited, 1.1)            # health rates are over the last second
                while time.monotonic() < t_end and not stop.is_set():
                    time.sleep(0.05)
            start = np.asarray(world.start[:2]) if world is not None else None
            parts += run_checks(mocap=mocap, link=link, mission=mission, settings=s, start_xy=start,
                                floor_extent_m=world.extent_m if world is not None else None,
                                margin_m=cfg["supervisor"]["geofence_margin_m"], watch=False)
        except KeyboardInterrupt:
            interrupted = "a second signal"
        finally:
            for close in reversed(opened):
                try:
                    close()
                except Exception:
                    pass
        if stop.is_set() and interrupted is None:
            interrupted = stop.signal_name
    return _report(parts, args.json, interrupted)


def _camera_base(cfg: dict):
    from drivers.camera_info import camera_model_from_config
    return camera_model_from_config(cfg)


def _close(close) -> None:
    try:
        close()
    except Exception:
        pass


class _Opening(threading.Thread):
    """Opens a device on a daemon thread (each opener has its own bound); `done` when it returned."""

    def __init__(self, fn, *a):
        super().__init__(name=f"check-{fn.__name__}", daemon=True)
        self.fn, self.a = fn, a
        self.done = threading.Event()
        self.result = self.error = None
        self.close_when_done = False
        self.start()

    def run(self) -> None:
        try:
            self.result = self.fn(*self.a)
            if self.close_when_done:
                self.result.close()
        except Exception as exc:
            self.error = exc
        finally:
            self.done.set()


def _report(parts: list[Part], as_json: bool, interrupted: str | None) -> int:
    parts = sorted(parts, key=lambda p: ORDER.index(p.name) if p.name in ORDER else len(ORDER))
    ok = bool(parts) and all(p.ok for p in parts) and interrupted is None
    warnings = [w for p in parts for w in p.warnings]
    if as_json:
        print(json.dumps({"ok": ok, "parts": {p.name: {"ok": p.ok, "detail": p.text, **p.data} for p in parts},
                          "warnings": warnings, "interrupted": interrupted}, default=_plain))
    else:
        for p in parts:
            print(p.line())
        for w in warnings:
            print(f"warning: {w}")
        print(f"check: {'every checked part is healthy' if ok else 'NOT ready to fly'}"
              + (f" (stopped by {interrupted})" if interrupted else ""))
    sys.stdout.flush()
    if interrupted:
        return INTERRUPTED_EXIT
    return 0 if ok else 1


def _plain(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        return str(v)
