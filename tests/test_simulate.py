"""End-to-end simulation through the CLI and the one closed loop: the paper's effect on the
small world, the files a user gets, timeouts, determinism, faults, operator requests."""
import csv
import json
import math

import numpy as np
import pytest

from groundstation.cli import main
from groundstation.cli._runs import Scenario, run_one
from groundstation.config import load_config
from groundstation.camera_model import CameraModel
from groundstation.interfaces import Frame, Pose
from groundstation.loop import ClosedLoop
from groundstation.mission import load_mission
from groundstation.config import DEFAULTS_PATH

CONFIGS = DEFAULTS_PATH.parent
WORLD = str(CONFIGS / "worlds" / "test_gap_detour.yaml")
MISSION = str(CONFIGS / "missions" / "test_gap_detour.yaml")


class Recorder:
    def __init__(self):
        self.records = []
        self.closed = False

    def observe(self, rec):
        self.records.append(rec)

    def close(self):
        self.closed = True


def short_mission(tmp_path, timeout_s, waypoints="[[6.5, 1.8]]"):
    p = tmp_path / f"short_{timeout_s}.yaml"
    p.write_text(f"name: short\naltitude_m: 1.0\nspeed_mps: 0.4\narrival_radius_m: 0.15\n"
                 f"waypoints: {waypoints}\ntimeout_s: {timeout_s}\n")
    return str(p)


def read_rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


# ---- the paper's effect ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def gap_runs():
    cfg_p = load_config()
    cfg_p["apf"]["lam"] = 1.0                       # passive: the goal velocity alone...
    cfg_p["navigation"]["planner"] = "off"          # ...straight to the goal (no planner's detour)
    passive_obs = Recorder()
    passive, _, _ = run_one(Scenario(cfg_p, WORLD, MISSION, "mocap"), 0, (passive_obs,))
    active, _, _ = run_one(Scenario(load_config(), WORLD, MISSION, "mocap"), 0)
    return passive, active, passive_obs


def test_passive_loses_tracking_over_the_gap_active_keeps_it_and_arrives(gap_runs):
    passive, active, _ = gap_runs
    p, a = passive.summary, active.summary
    assert p["tracked_fraction"] < 0.9 and passive.lost.any()
    assert a["tracked_fraction"] >= 0.98
    assert a["reached_goal"] and a["final_goal_distance_m"] <= 0.2
    # Passive flies the straight line; active takes the detour around the plain gap (north).
    assert p["path_length_m"] == pytest.approx(p["straight_length_m"], abs=0.3)
    assert a["path_length_m"] > a["straight_length_m"] + 0.3
    assert np.max(active.path_xy_m[:, 1]) > 2.3 > np.max(passive.path_xy_m[:, 1])
    # The lost stretch is where the gap is, not at the start.
    lost_x = passive.path_xy_m[passive.lost, 0]
    assert lost_x.min() > 2.5 and lost_x.max() < 5.7


def test_observer_sees_every_processed_frame_and_is_closed(gap_runs):
    passive, _, obs = gap_runs
    with_frames = [r for r in obs.records if r.frontend is not None]
    assert len(with_frames) == passive.summary["frames"]
    assert [r.frame_index for r in with_frames] == list(range(len(with_frames)))
    assert obs.closed
    assert all(r.pose_true is not None and r.odometry is not None for r in with_frames)


# ---- the CLI: files, timeout, trials, determinism ----------------------------------------------
def test_cli_timeout_trials_and_files(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["sim", "--world", WORLD, "--mission", short_mission(tmp_path, 2.0), "--out", str(out),
               "--trials", "2", "--seed", "5", "--state", "vo", "--jobs", "2"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "real-time factor" in printed
    s = json.loads((out / "summary.json").read_text())
    assert s["reached_goal"] is False and len(s["trials"]) == 2
    for t in s["trials"]:
        assert t["reached_goal"] is False and t["end_reason"] == "timeout"
        assert t["sim_time_s"] == pytest.approx(2.0, abs=0.01) and t["frames"] > 40
        for key in ("path_length_m", "straight_length_m", "tracked_fraction", "wall_time_s",
                    "final_goal_distance_m", "final_estimate_error_m"):
            assert math.isfinite(t[key])
    assert set(s["mean"]) >= {"path_length_m", "tracked_fraction", "final_goal_distance_m"}
    assert s["std"]["final_goal_distance_m"] >= 0
    assert (out / "report.png").stat().st_size > 10_000
    assert load_config(out / "config.yaml") == load_config()       # effective config round-trips
    rows = read_rows(out / "trajectory.csv")
    assert {r["trial"] for r in rows} == {"0", "1"} and "x_true_m" in rows[0]

    # Determinism: seed 6 on its own gives exactly trial 1 of the run above.
    out2 = tmp_path / "again"
    assert main(["sim", "--world", WORLD, "--mission", short_mission(tmp_path, 2.0), "--out", str(out2),
                 "--seed", "6", "--state", "vo"]) == 0
    again = [{k: v for k, v in r.items() if k != "trial"} for r in read_rows(out2 / "trajectory.csv")]
    first = [{k: v for k, v in r.items() if k != "trial"} for r in rows if r["trial"] == "1"]
    assert again == first
    trial0 = [r for r in rows if r["trial"] == "0"]
    assert [r["x_true_m"] for r in trial0] != [r["x_true_m"] for r in first]


@pytest.mark.parametrize("which, text, needle", [
    ("world", "floor: {resolution: 0.005}\nstart: [1, 1, 0]\n", "floor"),
    ("mission", "name: x\naltitude_m: 1.0\nspeed_mps: 0.4\narrival_radius_m: 0.15\n", "waypoints"),
    ("mission", "name: x\naltitude_m: 1.0\nspeed_mps: 0.4\narrival_radius_m: 0.15\nwaypoints: [[50, 1]]\n",
     "outside the floor"),
])
def test_cli_bad_files_exit_2_with_one_line(tmp_path, capsys, which, text, needle):
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    world, mission = (str(bad), MISSION) if which == "world" else (WORLD, str(bad))
    assert main(["sim", "--world", world, "--mission", mission, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "bad.yaml" in err


def test_camera_dropout_holds_then_resumes(tmp_path):
    cfg = tmp_path / "faults.yaml"
    # a large accelerometer bias while lost: dead-reckoning the gap would drift metres
    cfg.write_text("sim_camera:\n  faults:\n    dropout: [[1.0, 2.0]]\nodometry:\n  lost_accel_bias_mps2: 2.0\n")
    out = tmp_path / "drop"
    assert main(["sim", "--world", WORLD, "--mission", short_mission(tmp_path, 3.5), "--out", str(out),
                 "--config", str(cfg)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["end_reason"] == "timeout"                         # held, then flew on: no landing
    assert s["final_estimate_error_m"] < 0.05                   # the odometry restarted from mocap
    assert s["events"]["FRAME_TIMEOUT"] == 1 and s["events"]["FRAMES_BACK"] == 1
    rows = read_rows(out / "trajectory.csv")
    # frames are stamped at grab, 150 +- 30 ms (3 sigma jitter) after their capture time
    t = np.array([float(r["frame_t_s"]) for r in rows])
    assert not ((t >= 1.0 + 0.18) & (t < 2.0 + 0.12)).any()     # no frame from the dropout
    states_after = {r["state"] for r in rows if float(r["frame_t_s"]) >= 2.2}
    assert "FLYING" in states_after and "FRAMES_BACK" in " ".join(r["events"] for r in rows)


@pytest.mark.parametrize("world", ["test_gap_detour", "paper_plain_strip"])
def test_grab_stamps_and_a_150ms_latency_localize_like_exposure_stamps(world):
    """Frames stamped on arrival (a grab thread's stamp) with the exposure recovered from
    camera.latency_ms and the frame grid track as well as the oracle stamps at exposure."""
    oracle = load_config()
    oracle["camera"]["latency_ms"] = 0.0
    oracle["sim_camera"]["stamp"] = "capture"
    grab = load_config()
    assert grab["sim_camera"]["stamp"] == "delivery" and grab["camera"]["latency_ms"] == 150.0
    paths = (str(CONFIGS / "worlds" / f"{world}.yaml"), str(CONFIGS / "missions" / f"{world}.yaml"))
    tracked = {name: [run_one(Scenario(cfg, *paths, "mocap"), seed)[0].summary["tracked_fraction"]
                      for seed in (0, 1)] for name, cfg in (("oracle", oracle), ("grab", grab))}
    assert min(tracked["grab"]) > 0.97, tracked
    assert abs(np.mean(tracked["grab"]) - np.mean(tracked["oracle"])) <= 0.01, tracked


def test_sim_is_faster_than_real_time(gap_runs):
    """Not a benchmark (bench/bench_sim.py is): a generous floor that catches a pathology."""
    passive, _, _ = gap_runs
    assert passive.summary["realtime_factor"] > 1.0


# ---- the loop itself: operator requests ----------------------------------------------------------
def test_loop_operator_next_and_kill(tmp_path):
    cfg = load_config()
    cam = CameraModel.from_config(cfg)
    mission = load_mission(short_mission(tmp_path, 10, "[[3.0, 1.0], [5.0, 1.0]]"))
    rec = Recorder()
    loop = ClosedLoop.from_config(cfg, cam, mission, observers=(rec,))
    gray = np.full((480, 720), 128, np.uint8)
    pose = lambda t: Pose(t, np.array([1.0, 1.0, 1.0]))
    r = loop.step(0.0, Frame(gray, 0.0, 0), mocap=pose(0.0))
    assert r.supervisor_state == "FLYING" and r.command is not None and r.command.z_m == 1.0
    r = loop.step(1 / 30, Frame(gray, 1 / 30, 1), mocap=pose(1 / 30))
    assert r.nav is not None and r.cmd_body_mps[0] > 0          # toward +x, the first waypoint
    loop.request("next")
    r = loop.step(2 / 30, Frame(gray, 2 / 30, 2), mocap=pose(2 / 30))
    assert r.waypoint_index == 1 and "OPERATOR_NEXT" in r.events
    loop.request("kill")
    r = loop.step(3 / 30, None, mocap=pose(3 / 30))
    assert r.supervisor_state == "ABORTED" and r.command is None and loop.finished
    assert rec.records[-1].supervisor_state == "ABORTED"          # frame-less events reach observers


def test_loop_attitude_at_a_frames_grab_time_is_interpolated(tmp_path):
    """The odometry needs the attitude at the exposure, between the vehicle's own samples:
    interpolated (slerp, height linear), not the older sample held."""
    from groundstation.rotations import matrix_from_rpy, quat_from_matrix

    cfg = load_config()
    loop = ClosedLoop.from_config(cfg, CameraModel.from_config(cfg), load_mission(short_mission(tmp_path, 10)))
    tilt = lambda roll_deg: quat_from_matrix(matrix_from_rpy(math.radians(roll_deg), 0.0, 0.0))
    loop.step(0.1, None, vehicle=[Pose(0.0, np.array([math.nan, math.nan, 1.0]), tilt(0.0)),
                                  Pose(0.1, np.array([math.nan, math.nan, 1.2]), tilt(10.0))])
    R, h = loop._attitude_at(0.025)
    assert np.allclose(R, matrix_from_rpy(math.radians(2.5), 0.0, 0.0)) and h == pytest.approx(1.05)


def test_loop_started_in_flight_does_not_judge_frames_exposed_before_its_first_attitude(tmp_path):
    """`groundstation fly` builds the loop after the take-off: the first frames it grabs were
    exposed 150 ms earlier, before any attitude it holds. They start the chain and are judged
    neither tracked nor lost; from the first attitude sample on, frames are judged (and track)."""
    import cv2
    cfg = load_config()
    loop = ClosedLoop.from_config(cfg, CameraModel.from_config(cfg), load_mission(short_mission(tmp_path, 10)))
    rng = np.random.default_rng(0)
    floor = cv2.GaussianBlur((rng.random((600, 1200)) * 255).astype(np.float32), (0, 0), 1.5)
    floor = cv2.normalize(floor, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    t0, statuses = 10.0, []
    for k in range(12):
        t = t0 + k / 30
        veh = [Pose(t - 0.005 * i, np.array([math.nan, math.nan, 1.0])) for i in range(6, -1, -1)
               if t - 0.005 * i >= t0]                                   # samples only from t0 on
        image = np.ascontiguousarray(floor[60:540, 200 + 3 * k: 920 + 3 * k])   # drifting sideways
        rec = loop.step(t, Frame(image, t, k), mocap=Pose(t, np.array([1.0, 1.0, 1.0])), vehicle=veh)
        statuses.append((round(t - 0.150 - t0, 3), rec.odometry.status))
    before = [s for dt, s in statuses if dt < -0.02]
    after = [s for dt, s in statuses if dt >= -0.02]
    assert len(before) == 4 and set(before) == {"UNINITIALISED"}, statuses
    assert len(after) == 8 and set(after) == {"TRACKED"}, statuses
