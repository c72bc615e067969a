"""Faults injected into mock flights (`fly --sim --fault KIND@T[:DUR]`): one test per row of the
README's faults table, each asserting what the ground station did from the flight log's events,
and what the drone did from the simulated vehicle itself (sim_truth.csv, sampled from the
simulated Crazyflie at 50 Hz, and the simulated Crazyflie object), never only from what the
ground station believes. The rows `link-cut` and `link-refuse` are tested in test_fly.py.

Mock flights are real time: the faults that hold the flight and let it resume share one flight
(`held_flight`, ~25 s); each fault that ends a flight has its own short one (fault 1 s after the
take-off, 0.6 m altitude). Time bounds are generous (a loaded 2-core machine); no speed is asserted.
"""
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
WORLD = ROOT / "configs/worlds/test_gap_detour.yaml"
FAULTS_MISSION = ROOT / "configs/missions/test_faults.yaml"
FENCE_MISSION = ROOT / "configs/missions/test_fence.yaml"
ON_THE_FLOOR_M = 0.05
LANDED_NOT_DROPPED_M = 0.1          # motors stopped at most this high: a landing, not a fall
def _gs(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "groundstation", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


HELD = ("camera-dropout@1:1", "camera-snow@3.5:1.2", "camera-frozen@6:1", "packet-loss=0.3@8:2")


class Flight:
    """One mock flight through the CLI's own code, and what it left: its folder, summary,
    events, telemetry, the simulated vehicle's samples and the simulated Crazyflie."""

    def __init__(self, parent: Path, mission: Path, *faults: str):
        from groundstation.cli import build_parser, fly
        from ui.flightlog import read_events, read_telemetry
        holder: dict = {}
        args = build_parser().parse_args(["fly", "--sim", "--world", str(WORLD), "--mission", str(mission),
                                          "--viewer", "none", "--log-dir", str(parent),
                                          *[x for f in faults for x in ("--fault", f)]])
        self.code = fly.run(args, on_sim=lambda sim: holder.setdefault("sim", sim))
        self.sim = holder["sim"]
        (self.folder,) = parent.iterdir()
        self.summary = json.loads((self.folder / "summary.json").read_text())
        self.events = read_events(self.folder)
        self.rows = read_telemetry(self.folder)
        with open(self.folder / "sim_truth.csv") as fh:
            self.truth = list(csv.DictReader(fh))

    def t(self, name: str, after: float = -1.0) -> float:
        """Time of the first event named `name` (or starting with it) after `after`."""
        for e in self.events:
            if e["t_s"] > after and (e["event"] == name or e["event"].startswith(name)):
                return e["t_s"]
        raise AssertionError(f"no event {name!r} after t = {after}: {[e['event'] for e in self.events]}")

    def truth_between(self, t0: float, t1: float) -> list[dict]:
        return [r for r in self.truth if t0 <= float(r["t_s"]) <= t1]


def _landed_under_control(f: Flight) -> None:
    sv = f.summary["sim_vehicle"]
    assert sv["final_z_m"] < ON_THE_FLOOR_M and sv["final_mode"] == "off", sv
    assert sv["motors_off_z_m"] is not None and sv["motors_off_z_m"] < LANDED_NOT_DROPPED_M, sv
    assert sv["final_supervisor"] != "Locked" and f.sim.supervisor_state() != "Locked"
    assert sv["max_descent_mps"] < 1.0                  # under control (a fall from 0.6 m: 3.4 m/s)


def _hovering(rows: list[dict]) -> bool:
    """The simulated vehicle itself stayed in the air under control over these samples."""
    return bool(rows) and all(r["mode"] == "hover" and float(r["z_m"]) > 0.4 for r in rows)


@pytest.fixture(scope="module")
def held_flight(tmp_path_factory) -> Flight:
    return Flight(tmp_path_factory.mktemp("held") / "logs", FAULTS_MISSION, *HELD)


def _held_then_resumed(f: Flight, spec: str) -> tuple[float, float]:
    """FRAME_TIMEOUT (HOLD) after the fault started, FRAMES_BACK (FLYING) after it ended."""
    t_start, t_end = f.t(f"fault start: {spec}"), f.t(f"fault end: {spec}")
    t_hold = f.t("FRAME_TIMEOUT", t_start)
    t_back = f.t("FRAMES_BACK", t_hold)
    assert t_start < t_hold < t_start + 1.5, (t_start, t_hold)          # 0.5 s without a frame, + latency
    assert t_end <= t_back < t_end + 1.5, (t_end, t_back)               # frames back after the fault
    assert f.t("state FLYING -> HOLD", t_start) <= t_hold + 0.01
    assert f.t("state HOLD -> FLYING", t_hold) <= t_back + 0.01
    assert _hovering(f.truth_between(t_hold, t_back))                   # held in the air, not landed
    return t_hold, t_back


def _no_frame_reached_the_front_end(f: Flight, t0: float, t1: float) -> None:
    """No telemetry row between t0 and t1 carries a processed frame (no inliers from it)."""
    processed = [r for r in f.rows if t0 < float(r["t_s"]) < t1 and r["frame_seq"]]
    assert not processed, processed[:2]


def test_held_flight_completes_its_mission_and_lands(held_flight):
    f = held_flight
    assert f.code == 0 and f.summary["mission_complete"], f.summary["end_reason"]
    assert f.summary["waypoints_reached"] == f.summary["waypoints_total"] == 2
    assert len(f.summary["faults"]) == 2 * len(HELD)                    # each started and ended
    _landed_under_control(f)
    x, y = f.summary["sim_vehicle"]["final_xy_m"]
    assert abs(x - 4.5) < 0.3 and abs(y - 4.6) < 0.3                    # the vehicle itself is at the goal


def test_camera_dropout_holds_then_resumes(held_flight):
    _held_then_resumed(held_flight, "camera-dropout@1:1")


def test_camera_snow_is_rejected_by_the_gate_holds_and_resumes(held_flight):
    """Band-limited analog snow (drivers/sim/analog.py): the gate rejects it, so the flight holds
    instead of flying on the snow's fake inliers, and resumes when the picture is back."""
    f = held_flight
    t_hold, t_back = _held_then_resumed(f, "camera-snow@3.5:1.2")
    t_rej = f.t("gate rejecting (snow)", f.t("fault start: camera-snow"))
    t_pass = f.t("gate passing", t_rej)
    assert t_rej < t_hold and t_pass <= t_back + 0.01
    _no_frame_reached_the_front_end(f, t_rej + 0.01, t_pass - 0.01)


def test_camera_frozen_is_rejected_by_the_gate_holds_and_resumes(held_flight):
    f = held_flight
    t_hold, t_back = _held_then_resumed(f, "camera-frozen@6:1")
    t_rej = f.t("gate rejecting (frozen)", f.t("fault start: camera-frozen"))
    assert t_rej < t_hold
    _no_frame_reached_the_front_end(f, t_rej + 0.01, f.t("gate passing", t_rej) - 0.01)


def test_packet_loss_is_flown_through(held_flight):
    """30 % of the datagrams lost each way for 2 s: no link loss is declared, the flight goes on."""
    f = held_flight
    t0, t1 = f.t("fault start: packet-loss=0.3@8:2"), f.t("fault end: packet-loss=0.3@8:2")
    assert f.summary["link"]["losses"] == []
    assert not [e for e in f.events if t0 <= e["t_s"] <= t1 + 0.5 and e["event"].startswith(("abort", "state"))]
    assert _hovering(f.truth_between(t0, t1))
    moved = f.truth_between(t0, t1)
    assert abs(float(moved[-1]["x_m"]) - float(moved[0]["x_m"])) > 0.3     # still flying the mission


def test_the_flights_video_replays_like_the_flight(held_flight):
    """camera.avi of the held flight (tests/test_faults.py: dropout, snow and frozen frames in
    it) through `groundstation replay`: the gate rejects what it rejected in flight, and the
    median inlier count is within 10 % of the flight's."""
    from ui.flightlog import read_telemetry
    f = held_flight
    r = _gs("replay", "--camera", f"file:{f.folder / 'camera.avi'}", "--json", timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    flight = [int(row["n_inliers"]) for row in read_telemetry(f.folder) if row["n_inliers"]]
    assert out["valid_frames"] == len(flight)                    # the same frames passed the gate
    assert out["rejected"]["snow"] > 10 and out["rejected"]["frozen"] > 10
    med = float(np.median(flight))
    assert med > 30 and abs(out["inliers"]["median"] - med) <= 0.1 * med, (out["inliers"], med)


def test_the_log_folder_is_complete_and_reads_back(held_flight):
    from rerun.chunk import RrdReader
    f = held_flight
    names = {p.name for p in f.folder.iterdir()}
    assert {"config.yaml", "mission.yaml", "telemetry.csv", "events.jsonl", "camera.avi", "camera_frames.csv",
            "flight.rrd", "summary.json", "sim_truth.csv"} <= names
    s = f.summary
    for key in ("mission_complete", "waypoints_reached", "waypoints_total", "duration_s", "path_length_m",
                "tracked_fraction", "final_goal_distance_m", "end_reason", "event_counts"):
        assert key in s, key
    assert s["event_counts"]["FRAME_TIMEOUT"] == 3 and s["video"]["dropped"] == 0
    assert 4.0 < s["path_length_m"] < 9.0 and s["final_goal_distance_m"] < 0.3
    cols = set(f.rows[0])
    assert {"t_s", "wall_time", "state", "x_est_m", "x_mocap_m", "waypoint", "vg_x_mps", "vf_u", "lam", "n_f",
            "n_inliers", "tracked", "cmd_vx_mps", "ms_frontend", "ms_step", "battery_v", "link_quality",
            "mocap_hz"} <= cols
    # a row per control step, the whole flight through: never a gap of half a second, and at least
    # 10 a second of flight (30 when the machine keeps up; a starved 2-core machine made 289 in 17 s)
    assert len(f.rows) >= 10 * s["duration_s"], (len(f.rows), s["duration_s"])
    assert max(float(b["t_s"]) - float(a["t_s"]) for a, b in zip(f.rows, f.rows[1:])) < 0.5
    kinds = {c.entity_path for c in RrdReader(str(f.folder / "flight.rrd")).stream()}
    assert {"/world/drone/camera/image", "/world/drone/camera/features"} <= kinds


def test_mocap_dropout_lands(tmp_path):
    f = Flight(tmp_path / "logs", FENCE_MISSION, "mocap-dropout@1")
    assert f.code == 1 and f.summary["end_reason"] == "pose stale", f.summary["end_reason"]
    t0 = f.t("fault start: mocap-dropout@1")
    t_stale = f.t("POSE_STALE", t0)
    assert t_stale < t0 + 1.5 and f.t("state FLYING -> LANDING", t0) <= t_stale + 0.01
    assert f.summary["final_state"] == "ABORTED" and f.summary["finish"] == "landed"
    _landed_under_control(f)
    assert _hovering(f.truth_between(t0, t_stale))            # it was flying when the poses stopped


def test_battery_low_lands(tmp_path):
    f = Flight(tmp_path / "logs", FENCE_MISSION, "battery-low@1")
    assert f.code == 1 and f.summary["end_reason"] == "battery low", f.summary["end_reason"]
    t0 = f.t("fault start: battery-low@1")
    t_low = f.t("BATTERY_LOW", t0)
    assert t_low < t0 + 2.0                                   # battery log at 2 Hz
    low = [float(r["battery_v"]) for r in f.rows if float(r["t_s"]) >= t_low and r["battery_v"]]
    assert low and low[0] < 3.1                               # what the link reported
    assert f.sim.battery.soc < 0.05                           # the simulated battery itself
    _landed_under_control(f)


def test_gust_out_of_the_geofence_lands(tmp_path):
    """A 1.5 m/s gust east for 3 s pushes the vehicle out of a fence 1 m away: the supervisor
    lands it (the gust carries it on while it comes down)."""
    f = Flight(tmp_path / "logs", FENCE_MISSION, "gust=1.5,0@1:3")
    assert f.code == 1 and f.summary["end_reason"] == "geofence", f.summary["end_reason"]
    t0 = f.t("fault start: gust=1.5,0@1:3")
    t_fence = f.t("GEOFENCE", t0)
    assert t_fence < t0 + 2.5
    crossed = [r for r in f.truth_between(t0, t_fence + 0.5) if float(r["x_m"]) > 2.5]
    assert crossed and float(crossed[0]["z_m"]) > 0.4         # the vehicle itself left the fence, airborne
    _landed_under_control(f)
