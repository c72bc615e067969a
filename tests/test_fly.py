"""`groundstation fly` in mock mode: the real cflib over UDP to the simulated Crazyflie, the
simulated camera and mocap, the one closed loop in real time, and a landing whatever happens:
an abort, a link cut (restored or not), Ctrl-C twice, SIGTERM, SIGHUP. What the drone did is
checked on the simulated vehicle itself (`sim_truth.csv` / `summary.json["sim_vehicle"]`, or
the simulator object in process), not on what the ground station believes."""
import csv
import json
import math
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from helpers import BrokenSocket

ROOT = Path(__file__).resolve().parent.parent
WORLD = ROOT / "configs/worlds/test_gap_detour.yaml"
ON_THE_FLOOR_M = 0.05
LANDED_NOT_DROPPED_M = 0.1          # motors stopped at most this high: a landing, not a fall


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def short_mission(tmp_path, to_y=4.0, altitude=1.0):
    """From the start (1.5, 1.8) north over gravel: textured all the way (the plain gap of
    this world begins at x = 2.3 and would be a local minimum for a short eastward mission)."""
    p = tmp_path / "short.yaml"
    p.write_text(f"name: short\naltitude_m: {altitude}\nspeed_mps: 0.4\narrival_radius_m: 0.15\n"
                 f"waypoints:\n  - [1.6, {to_y}]\n")
    return p


def world_facing(tmp_path, yaw_deg: float) -> Path:
    """test_gap_detour with the drone placed facing `yaw_deg` (90 = nose north, +y)."""
    text = WORLD.read_text().replace("start: [1.5, 1.8, 0.0]", f"start: [1.5, 1.8, {yaw_deg}]")
    assert f"start: [1.5, 1.8, {yaw_deg}]" in text
    p = tmp_path / f"world_yaw{int(yaw_deg)}.yaml"
    p.write_text(text)
    return p


def _log(folder_parent: Path) -> tuple[dict, list[dict]]:
    (folder,) = folder_parent.iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    truth = []
    if (folder / "sim_truth.csv").exists():
        with open(folder / "sim_truth.csv") as fh:
            truth = list(csv.DictReader(fh))
    return summary, truth


def _landed_under_control(sim_vehicle: dict) -> None:
    assert sim_vehicle["final_z_m"] < ON_THE_FLOOR_M and sim_vehicle["final_mode"] == "off", sim_vehicle
    assert sim_vehicle["motors_off_z_m"] is not None and sim_vehicle["motors_off_z_m"] < LANDED_NOT_DROPPED_M
    assert sim_vehicle["final_supervisor"] != "Locked" and sim_vehicle["max_z_m"] > 0.8
    assert sim_vehicle["max_descent_mps"] < 1.0                     # under control (free fall from 1 m: 4.4 m/s)


def _args(tmp_path, *extra):
    from groundstation.cli import build_parser
    return build_parser().parse_args(["fly", "--viewer", "none", "--log-dir", str(tmp_path / "logs"), *extra])


def test_mock_flight_with_explicit_uris_completes_the_mission_and_logs_it(tmp_path):
    r = subprocess.run([sys.executable, "-m", "groundstation", "fly", "--mission", str(short_mission(tmp_path)),
                        "--uri", f"udp://127.0.0.1:{free_udp_port()}", "--camera", "sim", "--mocap", "sim",
                        "--world", str(WORLD), "--viewer", "none", "--log-dir", str(tmp_path / "logs")],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "mission complete" in r.stdout
    summary, truth = _log(tmp_path / "logs")
    assert summary["mission_complete"] and summary["final_state"] == "LANDED" and summary["finish"] == "landed"
    assert summary["tracked_fraction"] > 0.85 and summary["frames_flying"] > 50, summary
    assert summary["final_goal_distance_m"] < 0.3                   # the true position, 0.15 m arrival radius
    assert summary["link"]["losses"] == [] and summary["preflight"]["position_source"] == "mocap (extpos)"
    _landed_under_control(summary["sim_vehicle"])
    (folder,) = (tmp_path / "logs").iterdir()
    rows = (folder / "telemetry.csv").read_text().splitlines()
    assert len(rows) >= summary["frames"] + 1                      # one per control step, frame or not
    assert (folder / "config.yaml").exists() and (folder / "flight.rrd").stat().st_size > 10_000
    assert len(truth) > 100 and float(truth[-1]["z_m"]) < ON_THE_FLOOR_M


def test_fly_sim_nose_north_completes(tmp_path):
    """`--sim` in one flag, the drone placed facing north (yaw 90°). Hover setpoints are body
    velocities that the firmware turns into world axes with its estimator's yaw: with extpos
    only, that yaw is kalman.initialYaw (0 unless set from mocap before the reset). Against an
    estimator that models it, this flight is refused (or flies 90° off) without that handling."""
    from groundstation.cli import fly
    code = fly.run(_args(tmp_path, "--sim", "--world", str(world_facing(tmp_path, 90.0)),
                         "--mission", str(short_mission(tmp_path))))
    summary, _truth = _log(tmp_path / "logs")
    assert code == 0, summary["end_reason"]
    assert summary["mission_complete"] and summary["link"]["uri"].startswith("udp://127.0.0.1:")
    assert abs(summary["preflight"]["yaw_error_deg"]) < 5.0
    assert summary["max_yaw_error_deg"] < 10.0
    assert summary["final_goal_distance_m"] < 0.3
    x, y = summary["sim_vehicle"]["final_xy_m"]
    assert math.hypot(x - 1.6, y - 4.0) < 0.3
    _landed_under_control(summary["sim_vehicle"])


def test_abort_mid_flight_lands_and_keeps_the_log(tmp_path):
    """The in-process path the CLI takes, with a stop request (what the first Ctrl-C makes) set mid-flight."""
    from drivers.crazyflie import CrazyflieLink, LinkConfig
    from drivers.mocap import MocapConfig
    from drivers.sim.camera import SimCamera, SimCameraParams, SimCameraSource
    from drivers.sim.crazyflie import SimCrazyflie
    from drivers.sim.mocap import SimMocapParams, open_sim_mocap
    from drivers.sim.world import load_world
    from groundstation.camera_model import CameraModel
    from groundstation.cli.fly import LinkVehicle, _SimPoseAt
    from groundstation.config import load_config
    from groundstation.flight import FlightSettings, FlightStop, fly_mission
    from groundstation.loop import ClosedLoop
    from groundstation.mission import load_mission

    cfg = load_config()
    world = load_world(WORLD)
    mission = load_mission(short_mission(tmp_path, to_y=5.2))
    port = free_udp_port()
    sim = SimCrazyflie("127.0.0.1", port, start_x_m=world.start[0], start_y_m=world.start[1]).start()
    cam_model = CameraModel.from_config(cfg)
    camera = SimCameraSource(SimCamera(world, cam_model, SimCameraParams.from_config(cfg), seed=0), _SimPoseAt(sim))
    mocap = open_sim_mocap("sim", MocapConfig.from_config(cfg), SimMocapParams.from_config(cfg),
                           true_pose_fn=lambda _t: sim.true_pose())
    stop = FlightStop()
    rows: list = []
    try:
        with CrazyflieLink.connect(f"udp://127.0.0.1:{port}", LinkConfig.from_config(cfg)) as link:
            link.forward_mocap(mocap)
            link.takeoff(mission.altitude_m)
            loop = ClosedLoop.from_config(cfg, cam_model, mission, state="mocap")
            timer = threading.Timer(3.0, stop.request, args=("operator abort",))     # 3 s into the loop
            timer.start()
            t0 = time.monotonic()
            result = fly_mission(loop, camera, mocap, LinkVehicle(link, mocap, stop), FlightSettings(), stop=stop,
                                 rows=rows)
            timer.cancel()
        st = sim.vehicle_state()
        assert result.summary["final_state"] == "ABORTED" and not result.summary["mission_complete"]
        assert result.summary["end_reason"] == "operator abort" and result.summary["finish"] == "landed"
        assert [e["event"] for e in result.events][0] == "abort: operator abort"
        assert st.position_m[2] < ON_THE_FLOOR_M and st.mode == "off"       # on the floor
        assert st.position_m[1] < 4.7                   # stopped well short of the goal
        assert time.monotonic() - t0 < 15.0
        assert len(rows) > 30                            # the frames before the abort were kept
    finally:
        mocap.close()
        sim.stop()


def _fault_events(folder_parent: Path) -> list[dict]:
    from ui.flightlog import read_events
    (folder,) = folder_parent.iterdir()
    return read_events(folder)


def test_link_cut_mid_flight_and_restored_reconnects_and_lands(tmp_path):
    """README faults table, `link-cut@T:DUR`: a silent cut, restored after 0.6 s."""
    from groundstation.cli import fly
    holder: dict = {}
    code = fly.run(_args(tmp_path, "--sim", "--world", str(WORLD), "--mission", str(short_mission(tmp_path)),
                         "--fault", "link-cut@1:0.6"), on_sim=lambda sim: holder.setdefault("sim", sim))
    summary, _truth = _log(tmp_path / "logs")
    assert code == 1, summary["end_reason"]
    (loss,) = summary["link"]["losses"]
    assert loss["silence_s"] <= 0.3                         # reported within 0.3 s of the last packet
    assert loss["outcome"] == "reconnected" and loss["reconnected_after_s"] < 2.0
    assert "link lost" in summary["end_reason"] and "reconnected after" in summary["end_reason"]
    assert "landed" in summary["end_reason"] and summary["finish"] == "landed"
    assert summary["flight_events"][0]["event"].startswith("abort: link lost")
    names = [e["event"] for e in _fault_events(tmp_path / "logs")]
    i_cut, i_back = names.index("fault start: link-cut@1:0.6"), names.index("fault end: link-cut@1:0.6")
    assert i_cut < next(i for i, n in enumerate(names) if n.startswith("abort: link lost")) and i_cut < i_back
    _landed_under_control(summary["sim_vehicle"])
    sim = holder["sim"]                                     # the simulated vehicle itself
    st = sim.vehicle_state()
    assert st.mode == "off" and st.position_m[2] < ON_THE_FLOOR_M and sim.supervisor_state() != "Locked"


def test_link_cut_for_good_is_reported_as_what_the_drone_does(tmp_path):
    """README faults table, `link-refuse@T`: the socket closed for good."""
    from groundstation.cli import fly
    holder: dict = {}
    code = fly.run(_args(tmp_path, "--sim", "--world", str(WORLD), "--mission", str(short_mission(tmp_path)),
                         "--fault", "link-refuse@1"), on_sim=lambda sim: holder.setdefault("sim", sim))
    summary, _truth = _log(tmp_path / "logs")
    assert code == 1
    (loss,) = summary["link"]["losses"]
    assert loss["outcome"] == "not back" and loss["silence_s"] <= 0.3
    assert "not back within 2 s" in summary["end_reason"] and "levels out" in summary["end_reason"]
    names = [e["event"] for e in _fault_events(tmp_path / "logs")]
    assert "fault start: link-refuse@1" in names and any(n.startswith("abort: link lost") for n in names)
    sv = summary["sim_vehicle"]
    # honest: nothing reached it; the simulated firmware levelled out and stopped its motors in the air
    assert sv["final_supervisor"] == "Locked" and sv["motors_off_z_m"] > 0.8 and sv["final_z_m"] < ON_THE_FLOOR_M
    assert holder["sim"].supervisor_state() == "Locked"




def test_a_simulated_crazyflie_that_dies_in_flight_is_the_end_reason(tmp_path):
    """The simulator's own failure (SimCrazyflieFailed) is what the flight reports, not the
    silent link that follows; exit 1, the log and its summary are written."""
    from groundstation.cli import fly
    holder: dict = {}

    def kill_when_flying(sim):
        holder["sim"] = sim

        def watch():
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and sim.vehicle_state().position_m[2] < 0.8:
                time.sleep(0.05)
            with sim._lock:
                sim.wire.sock = BrokenSocket(sim.wire.sock)
        threading.Thread(target=watch, daemon=True).start()

    code = fly.run(_args(tmp_path, "--sim", "--world", str(WORLD), "--mission", str(short_mission(tmp_path))),
                   on_sim=kill_when_flying)
    summary, truth = _log(tmp_path / "logs")
    assert code == 1
    assert holder["sim"].failed is not None and "receive failed" in holder["sim"].failed
    assert summary["end_reason"].startswith("the simulated Crazyflie failed:") and "receive failed" in summary["end_reason"]
    # it died in the air (killed at 0.8 m; sim_truth.csv samples the climb at its own rate)
    assert not summary["mission_complete"] and max(float(r["z_m"]) for r in truth) > 0.6
    names = [e["event"] for e in _fault_events(tmp_path / "logs")]
    assert "simulated Crazyflie failed" in names and names[-1] == "end"


@pytest.mark.parametrize("signals, name, finish", [
    ((signal.SIGINT, signal.SIGINT), "Ctrl-C", "fast"),
    ((signal.SIGTERM,), "SIGTERM", "land"),
    ((signal.SIGHUP,), "SIGHUP", "land"),
], ids=["sigint-twice", "sigterm", "sighup"])
def test_termination_signals_in_flight_land_and_leave_the_summary(tmp_path, signals, name, finish):
    """A real process flying a mock mission gets the signal(s) mid-flight: it lands (the second
    Ctrl-C at once, a fast descent), writes its log and exits 1; the simulated vehicle is on the
    floor with its motors stopped there, not dropped."""
    p = subprocess.Popen([sys.executable, "-m", "groundstation", "fly", "--sim", "--world", str(WORLD),
                          "--mission", str(short_mission(tmp_path)), "--viewer", "none",
                          "--log-dir", str(tmp_path / "logs")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    lines: list[str] = []
    flying = threading.Event()

    def read():
        for line in p.stderr:
            lines.append(line)
            if "flying the mission" in line:
                flying.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert flying.wait(90.0), "".join(lines)
        time.sleep(1.5)                                     # into the mission
        for sig in signals:
            p.send_signal(sig)
            time.sleep(0.3)                                 # quickly, as a hurried operator would
        out, _ = p.communicate(timeout=90)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5)
    reader.join(5)
    assert p.returncode == 1, "".join(lines)
    summary, truth = _log(tmp_path / "logs")
    assert summary["end_reason"].startswith(name) and summary["finish"] == "landed", summary["end_reason"]
    events = [e["event"] for e in summary["flight_events"]]
    assert events[0] == f"abort: {summary['end_reason']}" and events[-1] == f"finish {finish}: landed"
    assert ("land now" in events) == (finish == "fast")
    _landed_under_control(summary["sim_vehicle"])
    assert float(truth[-1]["z_m"]) < ON_THE_FLOOR_M and truth[-1]["mode"] == "off"
    assert name in out and "frames" in out


def test_mocap_none_without_a_flow_deck_refuses_before_takeoff(tmp_path):
    r = subprocess.run([sys.executable, "-m", "groundstation", "fly", "--sim", "--world", str(WORLD),
                        "--mission", str(short_mission(tmp_path)), "--mocap", "none", "--state", "vo",
                        "--viewer", "none", "--log-dir", str(tmp_path / "logs")],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert "Flow deck" in last and "drifts" in last and "Traceback" not in r.stderr
    summary, _truth = _log(tmp_path / "logs")
    assert summary["end_reason"].startswith("refused:") and summary["sim_vehicle"]["max_z_m"] < 0.05


def test_flight_time_limit_from_the_configuration_lands(tmp_path):
    from groundstation.cli import fly
    cfg = tmp_path / "short_flight.yaml"
    cfg.write_text("flight:\n  max_flight_s: 2.0\n  frame_wait_s: 0.05\n")
    code = fly.run(_args(tmp_path, "--sim", "--world", str(WORLD), "--mission", str(short_mission(tmp_path, 5.2)),
                         "--config", str(cfg)))
    summary, _truth = _log(tmp_path / "logs")
    assert code == 1
    assert summary["end_reason"] == "flight time limit (flight.max_flight_s = 2 s)"
    assert 2.0 <= summary["flight_events"][0]["t_s"] < 4.0
    _landed_under_control(summary["sim_vehicle"])


def test_sim_flag_refuses_what_it_cannot_fly(tmp_path, capsys):
    from groundstation.cli import main
    mission = str(short_mission(tmp_path))
    assert main(["fly", "--sim", "--mission", mission]) == 2
    assert "--world" in capsys.readouterr().err
    assert main(["fly", "--sim", "--world", str(WORLD), "--mission", mission, "--uri", "udp://127.0.0.1:1"]) == 2
    assert "leave out --uri" in capsys.readouterr().err
    assert main(["fly", "--sim", "--world", str(WORLD), "--mission", mission, "--camera", "/dev/video0"]) == 2
    assert "leave out --camera" in capsys.readouterr().err


def test_a_growing_yaw_disagreement_in_flight_lands(tmp_path):
    """In flight the estimator's yaw (the one the firmware turns hover commands with) and the
    mocap's drift apart at 20 deg/s (here the mocap's turns; to the ground station it is the
    same disagreement): past link.max_yaw_error_deg for 0.3 s the flight lands."""
    from drivers.crazyflie import CrazyflieLink, LinkConfig
    from drivers.crazyflie.yaw import YawWatch
    from drivers.mocap import MocapConfig
    from drivers.sim.camera import SimCamera, SimCameraParams, SimCameraSource
    from drivers.sim.crazyflie import SimCrazyflie
    from drivers.sim.mocap import SimMocapParams, open_sim_mocap
    from drivers.sim.world import load_world
    from groundstation.camera_model import CameraModel
    from groundstation.cli.fly import LinkVehicle, _SimPoseAt
    from groundstation.config import load_config
    from groundstation.flight import FlightSettings, FlightStop, fly_mission
    from groundstation.interfaces import Pose
    from groundstation.loop import ClosedLoop
    from groundstation.mission import load_mission
    from groundstation.rotations import quat_from_yaw, quat_mul

    class TurningMocap:
        def __init__(self, inner):
            self.inner, self.t0 = inner, None

        def start_turning(self):
            self.t0 = time.monotonic()

        def latest(self):
            p = self.inner.latest()
            if p is None or self.t0 is None:
                return p
            extra = math.radians(20.0 * max(0.0, p.t_s - self.t0))
            return Pose(p.t_s, p.position_m, quat_mul(quat_from_yaw(extra), p.quat_xyzw))

        def health(self):
            return self.inner.health()

    cfg = load_config()
    world = load_world(WORLD)
    mission = load_mission(short_mission(tmp_path, to_y=5.2))
    sim = SimCrazyflie("127.0.0.1", 0, start_x_m=world.start[0], start_y_m=world.start[1]).start()
    cam_model = CameraModel.from_config(cfg)
    camera = SimCameraSource(SimCamera(world, cam_model, SimCameraParams.from_config(cfg), seed=0), _SimPoseAt(sim))
    inner = open_sim_mocap("sim", MocapConfig.from_config(cfg), SimMocapParams.from_config(cfg),
                           true_pose_fn=lambda _t: sim.true_pose())
    mocap = TurningMocap(inner)
    stop = FlightStop()
    try:
        with CrazyflieLink.connect(sim.uri, LinkConfig.from_config(cfg)) as link:
            link.forward_mocap(inner)
            link.takeoff(mission.altitude_m)
            loop = ClosedLoop.from_config(cfg, cam_model, mission, state="mocap")
            threading.Timer(1.5, mocap.start_turning).start()
            watch = YawWatch(link.config.max_yaw_error_deg)
            result = fly_mission(loop, camera, mocap, LinkVehicle(link, mocap, stop, watch), FlightSettings(),
                                 stop=stop)
        s = result.summary
        assert "yaw disagrees with the motion capture" in s["end_reason"], s["end_reason"]
        assert s["finish"] == "landed" and not s["mission_complete"]
        t_abort = result.events[0]["t_s"]
        assert 2.2 <= t_abort < 6.0                               # 10 deg 0.5 s after 1.5 s, held 0.3 s
        assert watch.max_seen_deg < 60.0                          # landed while the error was still modest
        st = sim.vehicle_state()
        assert st.mode == "off" and st.position_m[2] < ON_THE_FLOOR_M and sim.supervisor_state() != "Locked"
    finally:
        inner.close()
        sim.stop()


def test_signals_before_the_link_end_the_command_and_after_it_only_count():
    """Before a link exists nothing flies: a signal ends the command. Once it exists the handler
    never raises (a raise mid-landing would cut it short): it counts, 1 abort, 2 land now, 3+
    motors may stop on the floor."""
    import os
    from groundstation.cli._flight import FlightInterrupted, FlightSignals
    from groundstation.flight import FlightStop
    stop = FlightStop()
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    sigs = FlightSignals(stop, 0.05).install()
    try:
        with pytest.raises(FlightInterrupted, match="before take-off .SIGTERM"):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)                                 # the handler runs here
        sigs.armed = True
        for sig in (signal.SIGHUP, signal.SIGINT, signal.SIGTERM):
            os.kill(os.getpid(), sig)
            time.sleep(0.05)
        assert stop.count == 4 and stop.land_now and stop.motors_may_stop
        assert stop.reasons[1:] == ["SIGHUP (terminal closed)", "Ctrl-C", "SIGTERM"]
    finally:
        sigs.restore()
    assert {sig: signal.getsignal(sig) for sig in before} == before        # handlers given back


def test_paper_flag_flies_the_papers_flight_configuration(tmp_path):
    """`fly --paper`: the paper's flight values (λ 0.45, θ̂_cs 30°, global selection, no planner)
    are what the flight log says was flown (a refused start writes the log too: nothing flies)."""
    r = subprocess.run([sys.executable, "-m", "groundstation", "fly", "--sim", "--paper", "--world", str(WORLD),
                        "--mission", str(short_mission(tmp_path)), "--mocap", "none", "--state", "vo",
                        "--viewer", "none", "--log-dir", str(tmp_path / "logs")],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    import yaml
    (folder,) = [p for p in (tmp_path / "logs").iterdir() if p.is_dir()]
    cfg = yaml.safe_load((folder / "config.yaml").read_text())
    assert cfg["apf"]["lam"] == 0.45 and cfg["apf"]["theta_cs_hat_deg"] == 30.0
    assert cfg["frontend"]["selection"] == "global" and cfg["navigation"]["planner"] == "off"
    assert not cfg["autotune"]["enabled"]
