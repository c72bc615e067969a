"""`groundstation fly`: fly a mission in real time with the method, on hardware or in mock mode.

The composition root of a flight. Devices are chosen by URI, nothing else changes:

    --uri     radio://0/80/2M/E7E7E7E7E7 (Crazyradio) | udp://127.0.0.1:19850 (simulated Crazyflie)
    --camera  /dev/video0 | 0 | a device-name fragment | file:flight.avi | sim
    --mocap   optitrack://IP | vicon://IP | qualisys://IP | vrpn://IP | sim | sim://IP:PORT | none
    --sim     mock mode in one flag: a simulated Crazyflie served in this process on a free
              loopback port, simulated camera and mocap (needs --world)
    --fault   KIND@T[:DUR], repeatable (mock mode): a fault T s after the take-off (drivers/sim/faults.py)

`--camera sim` or `--mocap sim` need the simulated vehicle in this process: with a `udp://`
URI and `--world` (or `--sim`), the simulated Crazyflie is served here and the real cflib
connects to it over UDP, so the mock flight runs exactly the code a real flight runs; the
simulated camera goes through the same signal gate as a real one (cli/_devices.py).

Flight order: bad input refused before anything connects (exit 2: arguments, configuration,
mission, a start off the floor or outside the geofence, a waypoint outside it, --fault specs,
an unwritable --log-dir or --rrd) -> the log folder (ui/flightlog.py) -> connect (bounded,
retried) -> the pre-flight check of `groundstation check` on the open devices (cli/check.py:
camera, mocap, link, mission; a failed part refuses the take-off, exit 1) -> with mocap: wait
for a pose, forward it (extpos), Kalman set-up, `kalman.initialX/Y/Z/Yaw` from the pose, reset,
and refuse to take off if the estimator's yaw or tilt disagrees with the mocap; without mocap:
a Flow deck or a refusal (exit 2) -> take-off -> the faults' clock starts -> the one closed loop
(`groundstation.flight.fly_mission`, recording into the log) -> landing.

Ending: Ctrl-C, SIGTERM and SIGHUP alike (cli/_flight.py `FlightSignals`): the first aborts and
lands under control, the second lands now (fast descent), a third stops the motors only below
the landed altitude; only the console's `k k` stops them in the air. Any exception lands
through the link's context manager. A lost link is reopened within the firmware's watchdog
window and the drone landed on the new link; if it does not come back, the summary says what
the drone does (it levels out, then its motors stop: drivers/crazyflie/link.py). Exit status:
0 mission complete; 1 ended early (one line on stderr with the reason, also `end_reason` in
summary.json: aborted, link lost, refused by a pre-flight check, ...); 2 bad input.

The log folder `LOG_DIR/<UTC date-time>_<mission>/` (ui/flightlog.py) holds config.yaml,
mission.yaml, telemetry.csv and events.jsonl (written as the flight goes: a killed flight keeps
them), camera.avi + camera_frames.csv, flight.rrd, summary.json, and in mock mode sim_truth.csv
(the simulated vehicle itself).
"""
from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import numpy as np

from groundstation.cli import UsageError
from groundstation.cli._devices import build_sim, open_any_mocap, open_camera_chain
from groundstation.cli._flight import (FlightInterrupted, FlightSignals, LinkVehicle, SimTruth, _SimPoseAt, _goal_distance,
                                      _let_sim_settle, _link_report, _write_csv, say)
from groundstation.cli._modes import add_mode_arguments, add_paper_argument, apply_mode, apply_paper
from groundstation.config import dump_config, load_config
from groundstation.flight import FlightStop
from groundstation.interfaces import Pose

NAME = "fly"
HELP = "fly a mission in real time: Crazyflie over cflib (radio:// or udp://), camera, motion capture"
__all__ = ["LinkVehicle", "_SimPoseAt", "run"]

POSE_WAIT_S = 3.0               # before the estimator reset: wait this long for a first mocap pose
SIM_SETTLE_S = 3.0              # mock mode, at the end: let the simulated vehicle finish coming down (a lost
                                # link: the firmware stops the motors 2 s after its last setpoint), so that
                                # sim_truth.csv shows what the drone did
FLOW_SETTLE_S = 1.0             # ours: after a reset with a Flow deck (no variance to watch)
GIL_SWITCH_S = 0.001            # ours: in flight, a thread holding the GIL (viewer, writers, simulator) hands it to
                                # the loop's thread within 1 ms instead of Python's 5 ms (grab -> setpoint p99)


def add_arguments(p) -> None:
    p.add_argument("--mission", required=True, help="mission YAML (configs/missions/*.yaml)")
    p.add_argument("--sim", action="store_true",
                   help="mock mode in one flag: serve a simulated Crazyflie in this process on a free loopback "
                        "port, with the simulated camera and mocap (needs --world)")
    p.add_argument("--uri", help="Crazyflie URI (default link.uri): radio://0/80/2M/E7E7E7E7E7 or udp://127.0.0.1:19850")
    p.add_argument("--camera", default="sim", help="camera source: /dev/videoN, index, name fragment, file:PATH or sim")
    p.add_argument("--mocap", default="sim", help="motion capture URI, or none (then --state vo and a Flow deck)")
    p.add_argument("--world", help="world YAML for the simulated Crazyflie, camera and mocap (mock mode)")
    add_mode_arguments(p)
    add_paper_argument(p)          # fly: the paper's flight values (lambda 0.45, theta_cs 30 deg), mock mode too
    p.add_argument("--state", choices=("mocap", "vo"), default="mocap",
                   help="what the position controller uses (default mocap)")
    p.add_argument("--config", help="configuration YAML merged over configs/default.yaml")
    p.add_argument("--viewer", choices=("none", "serve", "connect", "spawn"), default=None,
                   help="live Rerun viewer (default viz.viewer, else serve: this program hosts it on 127.0.0.1)")
    p.add_argument("--rrd", help="record here instead of LOG_DIR/<flight>/flight.rrd")
    p.add_argument("--log-dir", default="logs", help="parent folder of the flight's log folder (default logs)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated devices")
    p.add_argument("--fault", action="append", default=[], metavar="KIND@T[:DUR]",
                   help="mock mode: inject a fault T s after the take-off, for DUR s (default: to the end); "
                        "repeatable. KIND: camera-dropout, camera-snow, camera-frozen, mocap-dropout, link-cut, "
                        "link-refuse, packet-loss=P, battery-low, gust=VX,VY (drivers/sim/faults.py)")


def _wait_pose(mocap, timeout_s: float, max_age_s: float) -> Pose | None:
    """The newest mocap pose once one younger than `max_age_s` is there (bounded)."""
    deadline = time.monotonic() + timeout_s
    while True:
        pose = mocap.latest()
        if pose is not None and time.monotonic() - pose.t_s <= max_age_s:
            return pose
        if time.monotonic() >= deadline:
            return None
        time.sleep(0.02)


def _preflight(link, mocap, stop: FlightStop) -> dict:
    """Estimator set-up before the take-off; what it found. Raises PreflightError / LinkError
    (exit 1) or UsageError (no position source: exit 2)."""
    from drivers.crazyflie import PreflightError
    if mocap is None:
        if not link.has_flow_deck():
            raise UsageError("--mocap none: no position source: this Crazyflie has no Flow deck (deck.bcFlow2 = 0), "
                             "and a hover without mocap or a Flow deck drifts (the velocity hold needs a velocity "
                             "estimate); not taking off")
        link.setup_estimator()
        link.set_initial_pose(Pose(0.0, np.zeros(3)))       # the estimator's frame: where it stands, facing +x
        link.reset_pulse()
        time.sleep(FLOW_SETTLE_S)
        say("Flow deck found: the estimator flies on it, its frame is the take-off spot facing the nose")
        return {"position_source": "flow deck"}
    pose = _wait_pose(mocap, POSE_WAIT_S, max(link.config.mocap_max_age_s, 0.1))
    if pose is None:
        raise PreflightError(f"no pose from the motion capture within {POSE_WAIT_S:g} s "
                             f"(is the rigid body {mocap.config.body!r} tracked?); not taking off")
    link.forward_mocap(mocap)
    link.setup_estimator()
    initial = link.set_initial_pose(pose)
    if stop.is_set():
        return {}
    reset_s = link.reset_estimator()
    pose = _wait_pose(mocap, 1.0, max(link.config.mocap_max_age_s, 0.1)) or pose
    yaw_err, tilt_err = link.check_attitude(pose)
    say(f"estimator reset in {reset_s:.1f} s (initial pose from mocap: {'yes' if initial else 'not in this firmware'}); "
        f"yaw {yaw_err:+.1f} deg, tilt {tilt_err:.1f} deg off the motion capture")
    return {"position_source": f"mocap ({link.config.mocap_forward})", "initial_pose_set": initial,
            "reset_s": round(reset_s, 3), "yaw_error_deg": round(yaw_err, 2), "tilt_error_deg": round(tilt_err, 2)}


class _Flight:
    """What one flight holds, for the steps below (the composition root's state)."""

    def __init__(self, args, cfg, mission, world, log):
        self.args, self.cfg, self.mission, self.world, self.log = args, cfg, mission, world, log
        self.sim = self.tee = self.gated = self.sim_camera = self.cam_model = self.mocap = None
        self.observer = self.link = self.truth = self.video = self.schedule = None
        self.stop = FlightStop()
        self.rows: list[dict] = []
        self.events: list[dict] = []
        self.info: dict = {}
        self.checks: list[dict] = []

    def note(self, event: str, detail: str = "", *, tell: bool = True) -> None:
        """One line on stderr (if `tell`) and one event in the log."""
        if tell:
            say(f"{event}: {detail}" if detail else event)
        if self.log is not None:
            self.log.event(time.monotonic(), event, detail)


def _preflight_check(f: _Flight) -> None:
    """`groundstation check` on the open devices; PreflightError (exit 1) when a part fails."""
    from drivers.crazyflie import PreflightError
    from groundstation.cli.check import CheckSettings, run_checks
    w = f.world
    parts = run_checks(tee=f.tee, gated=f.gated, mocap=f.mocap, link=f.link, mission=f.mission,
                       settings=CheckSettings.from_config(f.cfg), stop=f.stop,
                       start_xy=np.asarray(w.start[:2]) if w is not None else None,
                       floor_extent_m=w.extent_m if w is not None else None,
                       margin_m=f.cfg["supervisor"]["geofence_margin_m"])
    for part in parts:
        f.note("check", part.line(), tell=False)
        for warning in part.warnings:
            f.note("warning", warning)
    f.checks = [{"part": p.name, "ok": p.ok, "detail": p.text} for p in parts]
    bad = [p for p in parts if not p.ok]
    if bad and not f.stop.is_set():
        raise PreflightError("pre-flight check failed: " + "; ".join(p.line() for p in bad) + "; not taking off")
    say("pre-flight check passed: " + ", ".join(p.name for p in parts))


def _fly_connected(f: _Flight) -> dict:
    """Pre-flight, take off, fly the one closed loop, land: inside the link's context, which
    lands whatever raises."""
    from drivers.crazyflie.yaw import YawWatch
    from groundstation.flight import FlightSettings, fly_mission
    from groundstation.loop import ClosedLoop
    from ui.console import ConsoleObserver

    link, mocap, stop, mission, world = f.link, f.mocap, f.stop, f.mission, f.world
    with link:
        _preflight_check(f)
        if stop.is_set():
            return {"mission_complete": False, "end_reason": f"aborted before take-off ({stop.reason})"}
        f.info.update(_preflight(link, mocap, stop))
        f.note("estimator", str(f.info), tell=False)
        if stop.is_set():
            return {"mission_complete": False, "end_reason": f"aborted before take-off ({stop.reason})"}
        watch = YawWatch(link.config.max_yaw_error_deg) if mocap is not None else None
        vehicle = LinkVehicle(link, mocap, stop, watch)
        f.note(f"taking off to {mission.altitude_m:g} m")
        link.takeoff(mission.altitude_m, abort=stop.is_set)
        # Visual odometry starts at the world's start (mock), at mocap's first pose, or at the origin.
        start_xy = np.asarray(world.start[:2]) if world else (None if mocap else np.zeros(2))
        loop = ClosedLoop.from_config(f.cfg, f.cam_model, mission, state=f.args.state, observers=[f.observer],
                                      seed=f.args.seed, initial_xy_m=start_xy)
        console = ConsoleObserver(loop.request)     # keys: abort, hold, resume, next, kill (silent without a TTY)
        loop.observers.append(console)
        if f.video is not None:
            f.tee.sinks.append(f.video.frame)      # the video holds the flight, from here on
        if f.schedule is not None:
            f.schedule.arm()                        # the faults' T counts from here
        f.note("flying the mission")
        try:
            result = fly_mission(loop, f.gated, mocap, vehicle, FlightSettings.from_config(f.cfg), stop=stop,
                                 rows=f.rows, events=f.events, on_event=lambda _t, text: say(text),
                                 recorder=f.log)
        finally:
            console.close()
            loop.tracker.close()                    # its detection worker (the observers close below)
        if watch is not None:
            result.summary["max_yaw_error_deg"] = round(watch.max_seen_deg, 2)
        return result.summary


def _check_args(args, cfg: dict) -> tuple[str, bool]:
    """(uri, whether the simulated Crazyflie is served here); UsageError for what cannot fly."""
    if args.sim:
        if args.uri:
            raise UsageError("--sim serves its own simulated Crazyflie on a free port: leave out --uri "
                             "(or give --uri udp://HOST:PORT --world W without --sim)")
        if args.camera != "sim" or args.mocap not in ("sim", "none"):
            raise UsageError("--sim flies the simulated Crazyflie with the simulated camera and mocap: "
                             "leave out --camera and --mocap (or --mocap none)")
    uri = "udp://127.0.0.1:0" if args.sim else (args.uri or cfg["link"]["uri"])
    if args.mocap == "none" and args.state == "mocap":
        raise UsageError("--mocap none: the position controller needs --state vo without motion capture")
    needs_sim = args.sim or args.camera == "sim" or args.mocap == "sim"
    if needs_sim and (not uri.startswith("udp://") or not args.world):
        raise UsageError("--sim / --camera sim / --mocap sim fly the simulated Crazyflie: give --world W.yaml "
                         "(with --sim, or --uri udp://HOST:PORT), or real devices for all three")
    return uri, needs_sim


def _validate(args, cfg: dict, mission, world) -> list:
    """Everything that can be refused before anything connects (UsageError / ConfigError:
    exit 2): the fault specs and what they need, the start and the waypoints against the fence."""
    from drivers.sim.faults import parse_fault
    from groundstation.cli.check import judge_mission
    faults = []
    for text in args.fault:
        try:
            spec = parse_fault(text)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        if world is None:
            raise UsageError(f"--fault {text}: faults are injected into the simulated parts: fly --sim --world W")
        if spec.kind.startswith("camera-") and args.camera != "sim":
            raise UsageError(f"--fault {text}: needs the simulated camera (--camera sim)")
        if spec.kind == "mocap-dropout" and args.mocap != "sim":
            raise UsageError(f"--fault {text}: needs the simulated motion capture in this process (--mocap sim)")
        faults.append(spec)
    start = np.asarray(world.start[:2]) if world is not None else None
    part = judge_mission(mission, start, world.extent_m if world is not None else None,
                         cfg["supervisor"]["geofence_margin_m"],
                         f"{args.world}: start" if world is not None else "start")
    if not part.ok:
        raise UsageError(f"--mission {args.mission}: {part.text}")
    return faults


def _open_log(args, cfg: dict, mission):
    from groundstation.cli._outputs import check_output_dir, check_output_file
    from ui.flightlog import FlightLog
    check_output_dir("--log-dir", args.log_dir)
    if args.rrd:
        check_output_file("--rrd", args.rrd)
    try:
        log = FlightLog.create(args.log_dir, mission.name, flush_period_s=cfg["log"]["flush_period_s"],
                               fsync=cfg["log"]["fsync"])
        log.write_text("config.yaml", dump_config(cfg))
        log.write_text("mission.yaml", Path(args.mission).read_text())
    except OSError as exc:
        raise UsageError(f"--log-dir {args.log_dir}: cannot write the flight's log there ({exc.strerror or exc})") from None
    return log


def _open_devices(f: _Flight, faults: list, on_sim) -> None:
    """Simulated Crazyflie (mock mode), camera chain, mocap, video log, viewer, fault schedule."""
    args, cfg, world = f.args, f.cfg, f.world
    from drivers.camera_info import camera_model_from_config
    if world is not None:
        f.sim = build_sim(cfg, f.uri, world, args.seed)
        f.uri = f.sim.uri
        f.sim.on_failure = lambda why: (f.note("simulated Crazyflie failed", why),
                                        f.stop.request(f"the simulated Crazyflie failed: {why}"))
        f.truth = SimTruth(f.sim, t0=f.log.t0)
        f.truth.start()
        if on_sim is not None:
            on_sim(f.sim)

    def gate_event(ev) -> None:
        if ev.kind == "rejecting":
            f.note(f"gate rejecting ({ev.reason})", "frames no longer reach the front end")
        else:
            dur = "" if ev.duration_s is None else f" after {ev.duration_s:.2f} s"
            f.note("gate passing", f"frames pass again: {ev.frames} rejected{dur}")

    f.tee, f.gated, f.cam_model, f.sim_camera = open_camera_chain(args.camera, cfg, camera_model_from_config(cfg),
                                                                 world, f.sim, args.seed, gate_event)
    if args.mocap != "none":
        f.mocap = open_any_mocap(args.mocap, cfg, f.sim)
    if cfg["log"]["video"]:
        from ui.videolog import VideoLog
        lg = cfg["log"]
        f.video = VideoLog(f.log.folder, cfg["camera"]["rate_hz"], lg["video_jpeg_quality"], lg["video_queue_frames"],
                           lg["flush_period_s"], lg["video_max_kib_per_frame"] * 1024, lg["video_min_jpeg_quality"],
                           nice=cfg["viz"]["worker_nice"])
    from ui.observer import make_observer, resolve_viewer_mode
    lg = cfg["log"]                                # flights: camera.avi holds the whole frames
    viz_cfg = {**cfg, "viz": {**cfg["viz"], "image_scale": lg["viewer_image_scale"],
                              "jpeg_quality": lg["viewer_jpeg_quality"]}}
    f.observer = make_observer(resolve_viewer_mode(args.viewer, cfg, "serve"),
                               args.rrd or str(f.log.folder / "flight.rrd"), cfg=viz_cfg, camera=f.cam_model,
                               floor_image=world.floor_gray if world is not None else None,
                               floor_resolution_m=world.resolution_m if world is not None else None,
                               floor_origin_m=world.origin_m if world is not None else None,
                               waypoints_xy_m=f.mission.waypoints_xy_m, app_id="groundstation-fly")
    if faults:
        from drivers.sim.faults import FaultParts, FaultSchedule
        ls = cfg["link"]["sim"]
        parts = FaultParts(f.sim, f.sim_camera, f.mocap, cfg["supervisor"]["battery_land_v"],
                           (ls["loss_up"], ls["loss_down"]))

        def fault_event(what, spec, detail) -> None:
            f.note(f"fault {what}: {spec.text}", detail)

        f.schedule = FaultSchedule(faults, parts, on_event=fault_event)
        try:
            f.schedule.check()
        except ValueError as exc:
            raise UsageError(str(exc)) from None


def _summary(f: _Flight, flown: dict) -> dict:
    """summary.json: the runner's, plus what only the composition root knows."""
    mission = f.mission
    section, lost_why = _link_report(f.link)
    s = {"mission_complete": False, "end_reason": "not flown", "waypoints_reached": 0,
         "waypoints_total": len(mission.waypoints_xy_m), "duration_s": 0.0, "path_length_m": 0.0,
         "tracked_fraction": 0.0, **flown}
    if lost_why is not None:
        s["end_reason"] = lost_why
    if f.sim is not None and f.sim.failed is not None:      # the cause, not what followed (a silent link)
        s["end_reason"] = f"the simulated Crazyflie failed: {f.sim.failed}"
    s.setdefault("flight_events", f.events)
    s.update({"mission": mission.name, "link": section, "preflight": f.info, "checks": f.checks,
              "state_source": f.args.state,
              "final_goal_distance_m": _goal_distance(mission, f.sim, f.mocap, f.truth),
              "event_counts": dict(f.log.event_counts) if f.log is not None else {}})
    if f.video is not None:
        s["video"] = f.video.stats()
    if f.schedule is not None:
        s["faults"] = [{"t_s": t, "what": what, "fault": text} for t, what, text in f.schedule.log]
    if f.observer is not None and hasattr(f.observer, "stats"):
        s["viewer"] = f.observer.stats()
    if f.truth is not None:
        s["sim_vehicle"] = f.truth.summary()
    return s


def run(args, *, on_sim=None) -> int:
    """The subcommand. `on_sim(sim)`, if given, is called with the simulated Crazyflie once it
    serves (mock mode; tests and demos inject link faults through it)."""
    from drivers.crazyflie import CrazyflieLink, LinkConfig, LinkError
    from drivers.sim.crazyflie import SimCrazyflieFailed
    from groundstation.cli._outputs import check_output_dir
    from groundstation.mission import load_mission

    # cflib logs every link error with its whole traceback (dozens while a refused link is
    # retried, up to three times per connect); the link's own lines say what happened.
    logging.getLogger("cflib").setLevel(logging.DEBUG if getattr(args, "debug", False) else logging.CRITICAL)
    if not 0 <= args.seed < 2**32:
        raise UsageError(f"--seed: expected an integer in [0, 2**32), got {args.seed}")
    check_output_dir("--log-dir", args.log_dir)              # before any work (nothing lost later)
    cfg = load_config(args.config)
    if args.paper:
        apply_paper(cfg, "flight")
    cfg = apply_mode(cfg, args.passive, args.lam, args.autotune)
    mission = load_mission(args.mission)
    uri, needs_sim = _check_args(args, cfg)
    link_config = LinkConfig.from_config(cfg)
    world = None
    if needs_sim:
        from drivers.sim.world import load_world
        world = load_world(args.world)
    faults = _validate(args, cfg, mission, world)
    f = _Flight(args, cfg, mission, world, _open_log(args, cfg, mission))
    f.uri = uri
    say(f"logging to {f.log.folder}")
    f.note("log opened", str(f.log.folder), tell=False)
    signals = FlightSignals(f.stop, cfg["supervisor"]["landed_altitude_m"]).install()
    switch = sys.getswitchinterval()
    sys.setswitchinterval(GIL_SWITCH_S)
    flown: dict = {}
    code = 1
    try:
        _open_devices(f, faults, on_sim)
        try:
            f.link = CrazyflieLink.connect(f.uri, link_config)
        except LinkError as exc:
            flown = {"end_reason": f"connect: {exc}"}
            return 1
        signals.armed = True                        # from here on a signal lands, it never raises
        f.note(f"connected to {f.uri} in {f.link.connect_s:.2f} s")
        try:
            flown = _fly_connected(f)
        except LinkError as exc:               # lost for good, or refused before the take-off
            flown = {**flown, "end_reason": f"refused: {exc}" if "pre-flight check" in str(exc) else str(exc)}
        code = 0 if flown.get("mission_complete") else 1
        return code
    except (FlightInterrupted, SimCrazyflieFailed) as exc:   # the simulator's death: reported, exit 1
        flown = {**flown, "end_reason": str(exc)}
        return 1
    except UsageError as exc:
        flown = {**flown, "end_reason": f"refused: {exc}"}
        code = 2                                # main() prints the one line
        raise
    except BaseException as exc:
        flown = {**flown, "end_reason": f"error: {type(exc).__name__}: {exc}"}
        raise
    finally:
        signals.armed = True                    # closing must not be cut short either
        if f.schedule is not None:
            f.schedule.close()
        if f.truth is not None:
            _let_sim_settle(f.sim, SIM_SETTLE_S)
            f.truth.close()
        summary = _summary(f, flown)
        for part in (f.observer, f.gated, f.mocap):
            if part is not None:
                try:
                    part.close()
                except Exception as exc:      # closing must not hide the flight's own error
                    say(f"closing {type(part).__name__}: {exc}")
        if f.video is not None:
            f.video.close()
            summary["video"] = f.video.stats()
        f.note("end", summary["end_reason"], tell=False)
        try:
            f.log.close(summary)
            if f.truth is not None:
                _write_csv(f.log.folder / "sim_truth.csv", f.truth.rows)
        except OSError as exc:
            say(f"cannot write the log to {f.log.folder}: {exc}")
        if f.sim is not None:
            f.sim.stop()
        signals.restore()
        sys.setswitchinterval(switch)
        _say_result(summary, f.log.folder, code)


def _say_result(s: dict, folder: Path, code: int) -> None:
    """The last lines: the result and the command that opens the recording on stdout; when it
    ended early, the reason on stderr."""
    if "frames" in s:
        print(f"groundstation fly: {s['end_reason'] or s.get('final_state', '')}, {s['frames']} frames, "
              f"tracked {100 * s['tracked_fraction']:.1f} %, {s.get('flight_time_s', 0.0):.1f} s; log {folder}",
              flush=True)
    else:
        print(f"groundstation fly: {s['end_reason']}; log {folder}", flush=True)
    rrd = folder / "flight.rrd"
    if rrd.exists():
        viewer = Path(sys.executable).parent / "rerun"
        print(f"groundstation fly: open its recording: {viewer if viewer.exists() else 'rerun'} {rrd}", flush=True)
    if code == 1 and not s.get("mission_complete"):
        say(f"ended early: {s['end_reason']}")
