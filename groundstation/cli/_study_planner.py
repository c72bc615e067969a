"""`groundstation sim --study planner --out DIR`: the planner above the field, off vs on (issue 11).

Every paper world and arena_home, N seeds each (`--study-trials`, default 5 here), flown with
`navigation.planner: off` (the paper's method) and `texture` (the texture map and planner), in
the state the paper's study flies each world (the odometry where localization is the question,
motion capture for the local minima and the textured floor; arena_home on the odometry).
Written as DIR/study_planner.md (the table: reached, tracked fraction, path length, blind
distance, for both), DIR/study.json (every trial's summary) and one folder per cell.
The runs are configs/sweeps/planner.yaml, through cli/_study.py's `run_cells` (the sweep
runner: resumable, --jobs processes or a --cluster Dask scheduler).
"""
from __future__ import annotations

import json

from groundstation.cli._runs import jsonable
from groundstation.cli._study import (CONFIGS, Cell, _ms, _pct, _s, blind_distance_m, load, ran_note,
                                      run_cells, start_study, study_command)
from groundstation.config import dump_config

SPEC = CONFIGS / "sweeps" / "planner.yaml"

WORLDS = (("paper_plain_strip", "vo"), ("paper_gap", "vo"), ("paper_corridor", "vo"),
          ("paper_textured", "mocap"), ("paper_bifurcation", "mocap"), ("paper_dead_end", "mocap"),
          ("arena_home", "vo"))
DEFAULT_TRIALS = 5


def load_study(n: int = DEFAULT_TRIALS, base: dict | None = None, first_seed: int = 0):
    """(the spec, its cells: <world>_off, <world>_texture per world) with N seeds each."""
    return load(n, base, first_seed, SPEC, trials=lambda count: n)


def cells(n: int = DEFAULT_TRIALS, base: dict | None = None) -> list[Cell]:
    return load_study(n, base)[1]


def _count(c: Cell, prefix: str) -> int:
    return sum(v for r in c.results for k, v in r.summary["events"].items() if k.startswith(prefix))


def _side(c: Cell) -> str:
    n = len(c.results)
    reached = sum(r.summary["reached_goal"] for r in c.results)
    blind = [blind_distance_m(r.rows) for r in c.results]
    return (f"{reached}/{n} | {_pct(_s(c, 'tracked_fraction'))} | {_ms(_s(c, 'path_length_m'), unit=' m')} | "
            f"{_ms(blind, unit=' m')}")


def table(by_key: dict[str, Cell]) -> str:
    rows = ["| World | State | Trials | Off: reached | Off: tracked | Off: path | Off: blind "
            "| On: reached | On: tracked | On: path | On: blind | On: events |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for world, state in WORLDS:
        off, on = by_key[f"{world}_off"], by_key[f"{world}_texture"]
        events = (f"{_count(on, 'BLIND_CROSSING ')} blind crossings, {_count(on, 'STALLED')} stalls, "
                  f"{_count(on, 'STUCK')} stuck, {_count(on, 'REROUTE')} reroutes")
        rows.append(f"| {world} | {state} | {len(on.results)} | {_side(off)} | {_side(on)} | {events} |")
    return "\n".join(rows)


def run_planner_study(args) -> int:
    out, base, n = start_study(args, DEFAULT_TRIALS)
    spec, todo = load_study(n, base, args.seed)
    outcome = run_cells(spec, todo, out, args)
    if outcome is None:
        return 1
    by_key = {c.key: c for c in todo}
    sim_total = sum(float(r.summary["sim_time_s"]) for c in todo for r in c.results)
    cmd = study_command(args, n, DEFAULT_TRIALS)
    md = ["# The planner above the field: off vs on", "",
          f"Produced by `{cmd}` ({len(spec.runs)} runs, {sim_total:.0f} s simulated; {ran_note(outcome)}). Seeds {args.seed}..{args.seed + n - 1}; per-cell folders hold summary.json, "
          f"trajectory.csv, report.png (and texture_map.npz with the planner on).", "",
          table(by_key), "",
          "Off = `navigation.planner: off`, the paper's method; on = `texture`, the texture map and the "
          "planner above the field. Reached = mission complete within sim.reach_tolerance_m of the goal "
          "(true position) before the timeout (30 s + 3 x the nominal time). Tracked = share of flying "
          "frames the odometry tracked. Path = true path length. Blind = true distance flown while the "
          "odometry was lost (mean ± std over the trials). Events are totals over the trials.", ""]
    (out / "study_planner.md").write_text("\n".join(md))
    (out / "study.json").write_text(json.dumps(jsonable(
        {c.key: {"world": c.world, "state": c.state, "planner": c.planner,
                 "blind_distance_m": [blind_distance_m(r.rows) for r in c.results],
                 "trials": [r.summary for r in c.results]} for c in todo}), indent=1) + "\n")
    (out / "config.yaml").write_text(dump_config(base))
    print("\n".join(md))
    rate = f"; real-time factor {outcome.sim_s / outcome.wall_s:.1f}x on {outcome.executor}" if outcome.ran else ""
    print(f"{out}: study_planner.md, study.json, results.csv{rate}")
    return 0
