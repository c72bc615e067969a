"""`sim --study planner` (issue 11): the table a user reads has, for every paper world and
arena_home, the planner off and on side by side (reached, tracked, path, blind distance)."""
from types import SimpleNamespace

import numpy as np

from groundstation.cli._study import blind_distance_m
from groundstation.cli._study_planner import WORLDS, cells, table


def fake(reached, tracked, path, lost_xy, events=None):
    """A run: a summary, and rows flown along x with the odometry lost over `lost_xy` (x0, x1)."""
    xs = np.linspace(0.0, 10.0, 101)
    rows = [{"x_true_m": x, "y_true_m": 4.0, "state": "FLYING",
             "vo_status": "LOST" if lost_xy[0] < x <= lost_xy[1] else "TRACKED"} for x in xs]
    return SimpleNamespace(rows=rows, summary={"reached_goal": reached, "tracked_fraction": tracked,
                                               "path_length_m": path, "events": events or {}})


def test_blind_distance_counts_the_true_path_flown_while_lost_in_flight():
    r = fake(True, 1.0, 10.0, (2.0, 5.0))
    assert np.isclose(blind_distance_m(r.rows), 3.0)
    for row in r.rows[:40]:
        row["state"] = "TAKEOFF"                       # lost on the ground does not count
    assert np.isclose(blind_distance_m(r.rows), 1.1)          # from x = 3.9 (row 39 on the ground) to 5.0


def test_the_table_puts_planner_off_and_on_side_by_side_for_every_world():
    todo = cells(2)
    assert [(c.world, c.planner) for c in todo][:2] == [("paper_plain_strip", "off"), ("paper_plain_strip", "texture")]
    assert {c.world for c in todo} == {w for w, _ in WORLDS} and "arena_home" in {c.world for c in todo}
    for c in todo:
        if c.planner == "off":
            c.results = [fake(False, 0.5, 4.5, (3.0, 7.0)), fake(False, 0.6, 4.7, (3.0, 6.0))]
        else:
            c.results = [fake(True, 1.0, 12.0, (0.0, 0.0), {"BLIND_CROSSING 2.50 m": 1}),
                         fake(True, 1.0, 12.4, (0.0, 0.0))]
    lines = table({c.key: c for c in todo}).splitlines()
    assert "Off: reached" in lines[0] and "On: blind" in lines[0]
    assert len(lines) == 2 + len(WORLDS)
    dead_end = next(line for line in lines if line.startswith("| paper_dead_end "))
    cols = [x.strip() for x in dead_end.strip("|").split("|")]
    assert cols[3] == "0/2" and cols[7] == "2/2"                     # reached: off, on
    assert cols[6].startswith("3.50 ± 0.50") and cols[10].startswith("0.00")   # blind distance
    assert "1 blind crossings" in cols[11]


def test_the_paper_study_flies_the_paper_without_the_planner_and_adds_six_planner_rows():
    from groundstation.cli._study import cell_config, plan, table
    from groundstation.config import load_config

    cells = plan(3)
    base = load_config()
    with_planner = [c for c in cells if cell_config(base, c)["navigation"]["planner"] != "off"]
    assert [c.world for c in with_planner] == ["paper_plain_strip", "paper_gap", "paper_corridor", "paper_textured",
                                               "paper_bifurcation", "paper_dead_end"]
    assert all(c.key.startswith("e6_") for c in with_planner)
    for c in cells:
        r = fake(True, 1.0, 10.5, (0.0, 0.0))
        r.summary.update(first_lost_progress=None, final_goal_distance_m=0.15, stalled=False, end_reason="mission complete",
                         first_stall_xy_m=None, final_estimate_error_m=0.01, straight_length_m=10.0,
                         path_overhead_frac=0.05)
        c.results = [r] * c.trials
    lines = table({c.key: c for c in cells}).splitlines()
    e6 = [line for line in lines if "active + planner" in line]
    assert len(e6) == 6 and "Beyond the paper: planner on" in e6[0] and all("blind 0.00 ± 0.00 m" in line for line in e6)
