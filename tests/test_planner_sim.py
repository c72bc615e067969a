"""The planner in the one closed loop, on the simulator (issue 11): every paper scenario reached
with it, the paper's dead end kept with it off, a dead-end spur escaped by its detour on the
odometry, a floor with no textured route crossed blind with its event, the texture map against
the floor's known patches, `off` untouched by the planner's settings, the recording and --paper."""
import copy
import json
import math

import numpy as np
import pytest

from groundstation.cli import main
from groundstation.cli._modes import apply_paper
from groundstation.cli._runs import Scenario, run_one
from groundstation.config import DEFAULTS_PATH, load_config
from groundstation.texture_map import PLAIN, TEXTURED, UNSEEN
from viz_helpers import read_rrd

CONFIGS = DEFAULTS_PATH.parent
# the six scenarios, each in the state the paper's study flies it
PAPER = [("paper_plain_strip", "vo"), ("paper_gap", "vo"), ("paper_corridor", "vo"),
         ("paper_textured", "mocap"), ("paper_bifurcation", "mocap"), ("paper_dead_end", "mocap")]


def scenario(world: str, state: str, cfg: dict | None = None) -> Scenario:
    return Scenario(cfg or load_config(), str(CONFIGS / "worlds" / f"{world}.yaml"),
                    str(CONFIGS / "missions" / f"{world}.yaml"), state)


def events_starting(summary: dict, prefix: str) -> dict:
    return {k: v for k, v in summary["events"].items() if k.startswith(prefix)}


def flown_over(path_xy: np.ndarray, x0: float, x1: float) -> float:
    """True path length [m] while x0 < x < x1."""
    inside = (path_xy[:-1, 0] > x0) & (path_xy[:-1, 0] < x1)
    return float(np.sum(np.hypot(*np.diff(path_xy, axis=0).T)[inside]))


@pytest.mark.parametrize("world, state", PAPER, ids=[w for w, _ in PAPER])
def test_every_paper_scenario_reaches_the_goal_with_the_planner(world, state):
    res, _, _ = run_one(scenario(world, state), 0)
    s = res.summary
    assert s["reached_goal"], (world, s["end_reason"], s["final_goal_distance_m"])
    assert s["tracked_fraction"] >= 0.9
    if world == "paper_bifurcation":
        # broken deterministically to the left of the way (+x: north), along the branch
        assert np.max(res.path_xy_m[:, 1]) > 6.0 and np.min(res.path_xy_m[:, 1]) > 3.0
    if world == "paper_dead_end":
        # no textured route: crossed blind, said so, by the short way (the gap is x 8.5..11.0)
        assert len(events_starting(s, "BLIND_CROSSING ")) >= 1
        assert flown_over(res.path_xy_m, 8.6, 10.9) < 1.3 * 2.3


def test_without_the_planner_the_dead_end_still_defeats_the_method():
    cfg = load_config()
    cfg["navigation"]["planner"] = "off"
    cfg["sim"]["timeout_s"] = 45.0                 # the vehicle is at the corridor's end by ~25 s
    res, _, _ = run_one(scenario("paper_dead_end", "mocap", cfg), 0)
    s = res.summary
    assert not s["reached_goal"] and s["end_reason"] == "timeout"
    assert s["final_goal_distance_m"] > 2.5 and np.max(res.path_xy_m[:, 0]) < 8.6
    assert not events_starting(s, "BLIND_CROSSING") and getattr(res, "texture_map") is None


@pytest.fixture(scope="module")
def spur():
    return run_one(scenario("test_spur_detour", "vo"), 0)


def test_a_dead_end_spur_is_escaped_by_the_detour_on_the_odometry(spur):
    res, _, _ = spur
    s = res.summary
    assert s["state_source"] == "vo" and s["reached_goal"]
    # it went to the spur's end first, then round by the wood detour (y 4.1..4.9), never blind
    assert np.max(res.path_xy_m[:, 0][res.path_xy_m[:, 1] < 3.0][:200]) > 3.0
    assert np.max(res.path_xy_m[:, 1]) > 4.1
    assert not events_starting(s, "BLIND_CROSSING")
    assert s["tracked_fraction"] >= 0.95 and s["final_estimate_error_m"] < 0.3


def test_the_texture_map_matches_the_floors_patches_where_the_camera_flew(spur):
    res, world, _ = spur
    tm = res.texture_map
    cls, o, r = tm["classes"], tm["origin_xy_m"], float(tm["resolution_m"])
    # the world's patches (configs/worlds/test_spur_detour.yaml): textured rectangles on plain floor
    rects = [(0.5, 0.8, 2.5, 3.2), (2.5, 1.4, 4.0, 2.6), (6.5, 0.8, 8.5, 3.2), (0.9, 3.2, 2.1, 4.9),
             (0.9, 4.1, 8.1, 4.9), (6.9, 3.2, 8.1, 4.9)]
    ii, jj = np.indices(cls.shape)
    cx, cy = o[0] + (jj + 0.5) * r, o[1] + (ii + 0.5) * r

    def inside(margin):          # cell centres at least `margin` inside any patch
        return np.any([(cx > a + margin) & (cx < c - margin) & (cy > b + margin) & (cy < d - margin)
                       for a, b, c, d in rects], axis=0)

    textured, plain = inside(r), ~inside(-r)        # one cell clear of every edge
    seen = cls != UNSEEN
    assert (seen & textured).sum() > 150 and (seen & plain).sum() > 150   # the camera saw plenty of both
    assert np.mean(cls[seen & textured] == TEXTURED) > 0.97
    assert np.mean(cls[seen & plain] == PLAIN) > 0.97
    # and the floor picture agrees: the map's textured cells hold corners above the front end's
    # floor (frontend.min_eigenvalue), its plain cells almost none
    import cv2
    strong = cv2.cornerMinEigenVal(world.floor_gray, 3, ksize=3) > load_config()["frontend"]["min_eigenvalue"]

    def strong_share(i, j):
        (u0, v1), (u1, v0) = world.world_to_pixel(np.array([[o[0] + j * r, o[1] + i * r],
                                                            [o[0] + (j + 1) * r, o[1] + (i + 1) * r]])).astype(int)
        return strong[max(v0, 0):v1, max(u0, 0):u1].mean()

    tex_share = [strong_share(i, j) for i, j in zip(*np.nonzero(seen & textured & (cls == TEXTURED)))]
    plain_share = [strong_share(i, j) for i, j in zip(*np.nonzero(seen & plain & (cls == PLAIN)))]
    assert np.mean(np.array(tex_share) > 0.0) > 0.95
    assert np.mean(np.array(plain_share) < 1e-3) > 0.95


def test_a_floor_without_a_textured_route_is_crossed_blind_by_the_gap_with_its_event():
    res, _, _ = run_one(scenario("test_blind_gap", "vo"), 0)
    s = res.summary
    crossing = events_starting(s, "BLIND_CROSSING ")
    ended = events_starting(s, "BLIND_CROSSING_END")
    assert s["reached_goal"] and len(crossing) == 1 and len(ended) == 1
    planned = float(next(iter(crossing)).split()[1])
    flown = float(next(iter(ended)).split()[1])
    assert 2.5 <= planned <= 5.6            # the gap (2.5 m) up to the next seen texture or the goal
    assert 2.3 <= flown <= 3.5              # the gap is 2.5 m: crossed straight, not along its edge
    assert flown_over(res.path_xy_m, 3.1, 5.4) < 1.3 * 2.3


SHORT = "name: short\naltitude_m: 1.0\nspeed_mps: 0.4\narrival_radius_m: 0.15\nwaypoints: [[6.5, 1.8]]\ntimeout_s: 6\n"


def test_planner_off_is_untouched_by_every_planner_setting(tmp_path):
    mission = tmp_path / "short.yaml"
    mission.write_text(SHORT)
    world = str(CONFIGS / "worlds" / "test_gap_detour.yaml")
    a = load_config()
    a["navigation"]["planner"] = "off"
    b = copy.deepcopy(a)
    b["navigation"]["texture_map"].update(resolution_m=1.0, margin_m=0.0, textured_rate=5.0, plain_min_frames=1)
    for k, v in b["navigation"]["route"].items():
        b["navigation"]["route"][k] = type(v)(v * 3 if not isinstance(v, bool) else v)
    b["navigation"]["route"]["switch_margin_frac"] = 0.5
    runs = [run_one(Scenario(c, world, str(mission), "vo"), 3)[0] for c in (a, b)]
    assert runs[0].rows == runs[1].rows and len(runs[0].rows) > 100
    drop = ("wall_time_s", "realtime_factor")
    assert {k: v for k, v in runs[0].summary.items() if k not in drop} == \
           {k: v for k, v in runs[1].summary.items() if k not in drop}
    assert runs[0].texture_map is None


def test_the_recording_has_the_texture_map_and_the_plan_and_the_log_has_the_map(tmp_path):
    mission = tmp_path / "short.yaml"
    mission.write_text(SHORT.replace("timeout_s: 6", "timeout_s: 10"))
    rrd = tmp_path / "run.rrd"
    out = tmp_path / "out"
    assert main(["sim", "--world", str(CONFIGS / "worlds" / "test_gap_detour.yaml"), "--mission", str(mission),
                 "--out", str(out), "--rrd", str(rrd)]) == 0
    rec = read_rrd(rrd)
    mesh = [rb for rb in rec["world/texture_map"]["temporal"] if "Mesh3D:vertex_positions" in rb.schema.names]
    assert mesh and sum(rb.num_rows for rb in mesh) >= 2          # drawn, and redrawn as it grew
    last = mesh[-1].column("Mesh3D:vertex_positions").to_pylist()[-1]
    assert len(last) >= 4 * 50                                    # dozens of seen cells
    route = [rb for rb in rec["world/plan/route"]["temporal"] if "LineStrips3D:strips" in rb.schema.names]
    assert route and sum(rb.num_rows for rb in route) >= 10
    assert "world/plan/aim" in rec
    saved = np.load(out / "texture_map.npz")
    assert (saved["classes"] == TEXTURED).sum() > 50 and saved["resolution_m"] == 0.25
    summary = json.loads((out / "summary.json").read_text())
    assert "planner texture" in summary["title"]


def test_paper_flag_flies_the_papers_configuration(tmp_path):
    mission = tmp_path / "short.yaml"
    mission.write_text(SHORT.replace("timeout_s: 6", "timeout_s: 3"))
    out = tmp_path / "out"
    assert main(["sim", "--paper", "--world", str(CONFIGS / "worlds" / "test_gap_detour.yaml"),
                 "--mission", str(mission), "--out", str(out)]) == 0
    import yaml
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["frontend"]["selection"] == "global" and cfg["navigation"]["planner"] == "off"
    assert cfg["apf"]["lam"] == 0.4 and cfg["apf"]["theta_cs_hat_deg"] == 60.0 and not cfg["autotune"]["enabled"]
    assert not (out / "texture_map.npz").exists()
    assert "the paper's configuration" in json.loads((out / "summary.json").read_text())["title"]
    flight = apply_paper(load_config(), "flight")
    assert flight["apf"]["lam"] == 0.45 and flight["apf"]["theta_cs_hat_deg"] == 30.0
    assert math.isclose(apply_paper(load_config(), "sim")["apf"]["lam"], 0.4)
