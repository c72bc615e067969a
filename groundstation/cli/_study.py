"""`groundstation sim --study paper --out DIR`: the paper's simulation study (Sec. V-A) on our
worlds, run as a sweep (configs/sweeps/paper.yaml through cli/_sweep.py: resumable, on local
processes or a Dask scheduler), written as DIR/study.md (a Markdown table beside the paper's
numbers), DIR/study.json (every trial's summary) and one folder per experiment (summary.json,
trajectory.csv, report.png), with DIR/report.png the headline picture (passive and active on
the feature-poor straight line); the sweep's own files beside them (DIR/runs/<run id>/,
DIR/results.csv), so `groundstation sweep configs/sweeps/paper.yaml --out DIR` and this command
share their runs.

Experiments (worlds and missions from configs/; seeds 0..N-1; the spec's experiment names are
the cells below):
  E1  feature-poor straight line (paper_plain_strip), --state vo, passive vs active, N trials
  E1b the same on the plain-gap and curved-corridor worlds (fewer trials)
  E2  well-textured world (paper_textured): active path-length overhead
  E3  lambda 0.3 / 0.4 / 0.5 / 0.6 / auto-tuned path lengths on the feature-poor straight line
  E4  the two local-minimum worlds (bifurcation, dead end): outcome
  E5  frontend.selection global (paper) vs grid (ours) on E1's and E2's worlds
  E6  beyond the paper: the six scenarios with the planner on (navigation.planner: texture)
E1-E5 run with the planner off (the paper's method, exactly as before the planner existed);
`--study planner` (cli/_study_planner.py) compares off and on on every world.
"""
from __future__ import annotations

import json
import math
import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from groundstation.cli._runs import jsonable, load_scenario, write_outputs
from groundstation.config import DEFAULTS_PATH, dump_config, load_config

CONFIGS = DEFAULTS_PATH.parent
SPEC = CONFIGS / "sweeps" / "paper.yaml"
DEFAULT_TRIALS = 15


@dataclass
class Cell:
    key: str                     # folder name: the experiment, and a swept value (e3_lambda_0.3)
    world: str                   # name in configs/worlds (and configs/missions)
    label: str
    state: str = "mocap"
    trials: int = 3
    cfg: dict = field(default_factory=dict, repr=False)    # the cell's effective configuration
    runs: list = field(default_factory=list, repr=False)   # its sweep runs (_sweep_spec.Run), seed order
    results: list = field(default_factory=list)            # their results (summary, rows, path, lost)

    @property
    def planner(self) -> str:
        return self.cfg["navigation"]["planner"]


def seeds_for(n: int):
    """--study-trials N: the 15-seed cells get N seeds, the 5-seed ones max(3, N // 3), others stay."""
    return lambda count: n if count == DEFAULT_TRIALS else max(3, n // 3) if count == 5 else count


def load(n: int = DEFAULT_TRIALS, base: dict | None = None, first_seed: int = 0, spec_path: Path = SPEC,
         trials=None):
    """(the spec, its cells in order) with N trials (`trials`: a count of seeds -> the count to
    run; default `seeds_for(n)`, none for the spec's own counts)."""
    from groundstation.cli._sweep_spec import load_spec

    if trials is None and n != DEFAULT_TRIALS:
        trials = seeds_for(n)
    spec = load_spec(spec_path, base if base is not None else load_config(), first_seed, trials)
    cells: dict[tuple, Cell] = {}
    for run in spec.runs:
        c = cells.get(run.cell)
        if c is None:
            values = [str(v) for _, v in run.params]
            c = cells[run.cell] = Cell("_".join([run.experiment, *values]), run.world,
                                       " ".join([run.label, *values]), run.state, 0, run.cfg)
        c.runs.append(run)
        c.trials += 1
    return spec, list(cells.values())


def plan(n: int, base: dict | None = None) -> list[Cell]:
    """The study's cells with N trials (configs/sweeps/paper.yaml)."""
    return load(n, base)[1]


def cell_config(base: dict, c: Cell) -> dict:
    """The effective configuration a cell flies (from the spec, over `base`)."""
    return c.cfg


# E6: the six scenarios with the planner on, each in the state the paper's experiment flew it
PLANNER_WORLDS = (("plain_strip", "vo"), ("gap", "vo"), ("corridor", "vo"), ("textured", "mocap"),
                  ("bifurcation", "mocap"), ("dead_end", "mocap"))


def blind_distance_m(rows: list[dict]) -> float:
    """True distance [m] flown while the visual odometry was lost (FLYING frames only)."""
    d = 0.0
    for a, b in zip(rows, rows[1:]):
        if b["vo_status"] == "LOST" and b["state"] == "FLYING":
            d += math.hypot(b["x_true_m"] - a["x_true_m"], b["y_true_m"] - a["y_true_m"])
    return d


# ---- formatting ---------------------------------------------------------------------------
def _ms(vals, fmt="{:.2f}", unit=""):
    v = np.array([x for x in vals if x is not None and math.isfinite(x)], float)
    if not len(v):
        return "–"
    if len(v) == 1:
        return fmt.format(v[0]) + unit
    return f"{fmt.format(v.mean())} ± {fmt.format(v.std())}{unit}"


def _pct(vals):
    v = np.array([x for x in vals if x is not None and math.isfinite(x)], float)
    return "–" if not len(v) else (f"{100 * v.mean():.1f} ± {100 * v.std():.1f} %" if len(v) > 1 else f"{100 * v[0]:.1f} %")


def _s(c: Cell, key):
    return [r.summary[key] for r in c.results]


def _outcome(c: Cell) -> str:
    n = len(c.results)
    reached = sum(r.summary["reached_goal"] for r in c.results)
    stalled = [r for r in c.results if r.summary["stalled"]]
    timeout = sum(r.summary["end_reason"] == "timeout" for r in c.results)
    parts = [f"reached {reached}/{n}"]
    if stalled:
        xs = [r.summary["first_stall_xy_m"][0] for r in stalled]
        recovered = sum(r.summary["reached_goal"] for r in stalled)
        parts.append(f"STALLED {len(stalled)}/{n} (first at x ≈ {np.mean(xs):.1f} m"
                     + (f"; {recovered} escaped and arrived)" if recovered else ")"))
    if timeout:
        parts.append(f"timeout {timeout}/{n}")
    return ", ".join(parts)


def table(cells: dict[str, Cell]) -> str:
    c = cells
    p, a = c["e1_plain_strip_passive"], c["e1_plain_strip_active"]
    rows = [
        ("Tracked frames, feature-poor straight line", "plain strip, state vo", p.label, len(p.results),
         f"{_pct(_s(p, 'tracked_fraction'))}; first lost at {_pct(_s(p, 'first_lost_progress'))} of the way",
         "loses localization a quarter of the way"),
        ("", "", a.label, len(a.results),
         f"{_pct(_s(a, 'tracked_fraction'))}; first lost at {_pct(_s(a, 'first_lost_progress'))} of the way"
         if any(x is not None for x in _s(a, 'first_lost_progress')) else f"{_pct(_s(a, 'tracked_fraction'))}; never lost",
         "keeps it the whole way"),
        ("Final true distance to goal", "plain strip, state vo", p.label, len(p.results),
         f"{_ms(_s(p, 'final_goal_distance_m'), unit=' m')}; {_outcome(p)}", "2.33 ± 1.02 m (30 runs)"),
        ("", "", a.label, len(a.results), f"{_ms(_s(a, 'final_goal_distance_m'), unit=' m')}; {_outcome(a)}",
         "0.85 ± 0.48 m (30 runs)"),
        ("Final estimate error (VO vs truth)", "plain strip, state vo", p.label, len(p.results),
         _ms(_s(p, "final_estimate_error_m"), unit=" m"), "–"),
        ("", "", a.label, len(a.results), _ms(_s(a, "final_estimate_error_m"), unit=" m"), "–"),
    ]
    for w, name in (("gap", "plain gap"), ("corridor", "curved corridor")):
        for kind in ("passive", "active"):
            cc = c[f"e1b_{w}_{kind}"]
            rows.append((f"Tracked / final distance, {name}" if kind == "passive" else "", f"{name}, state vo",
                         cc.label, len(cc.results),
                         f"{_pct(_s(cc, 'tracked_fraction'))}; {_ms(_s(cc, 'final_goal_distance_m'), unit=' m')}; "
                         f"{_outcome(cc)}", "–"))
    t, tp = c["e2_textured_active"], c["e2_textured_passive"]
    over = [r.summary["path_length_m"] - r.summary["straight_length_m"] for r in t.results]
    rows.append(("Path length, well textured", "textured, state mocap", t.label, len(t.results),
                 f"{_ms(_s(t, 'path_length_m'), unit=' m')} (overhead {_ms(over, unit=' m')}, "
                 f"{_pct(_s(t, 'path_overhead_frac'))}); tracked {_pct(_s(t, 'tracked_fraction'))}",
                 "10.9 m: overhead 0.9 ± 0.2 m (9 %)"))
    rows.append(("", "", tp.label, len(tp.results),
                 f"{_ms(_s(tp, 'path_length_m'), unit=' m')}; tracked {_pct(_s(tp, 'tracked_fraction'))}", "–"))
    paper_lam = {"e3_lambda_0.3": "12.05 m", "e3_lambda_auto": "11.1 m"}
    for i, key in enumerate(("e3_lambda_0.3", "e3_lambda_0.4", "e3_lambda_0.5", "e3_lambda_0.6", "e3_lambda_auto")):
        cc = c[key]
        rows.append(("Path length vs lambda" if i == 0 else "", "plain strip, state mocap" if i == 0 else "",
                     cc.label, len(cc.results),
                     f"{_ms(_s(cc, 'path_length_m'), unit=' m')}; tracked {_pct(_s(cc, 'tracked_fraction'))}; {_outcome(cc)}",
                     paper_lam.get(key, "–")))
    for key, name in (("e4_bifurcation", "symmetric bifurcation"), ("e4_dead_end", "dead end")):
        cc = c[key]
        rows.append((f"Local minimum: {name}", f"{name}, state mocap", cc.label, len(cc.results),
                     f"{_outcome(cc)}; final distance {_ms(_s(cc, 'final_goal_distance_m'), unit=' m')}",
                     "defeats the method"))
    for key, ref, name in (("e5_plain_strip_global", "e1_plain_strip_active", "plain strip, state vo"),
                           ("e5_textured_global", "e2_textured_active", "textured, state mocap")):
        g, r = c[key], c[ref]
        for cc, lab in ((g, "selection global (paper)"), (r, "selection grid (ours)")):
            rows.append(("frontend.selection" if cc is g and key.startswith("e5_plain") else "",
                         name if cc is g else "", lab, len(cc.results),
                         f"{_outcome(cc)}; path {_ms(_s(cc, 'path_length_m'), unit=' m')}; "
                         f"tracked {_pct(_s(cc, 'tracked_fraction'))}; final distance "
                         f"{_ms(_s(cc, 'final_goal_distance_m'), unit=' m')}", "–"))
    for i, (w, state) in enumerate(PLANNER_WORLDS):
        cc = c.get(f"e6_{w}_planner")
        if cc is None:
            continue
        blind = [blind_distance_m(r.rows) for r in cc.results]
        rows.append(("Beyond the paper: planner on" if i == 0 else "", f"{w.replace('_', ' ')}, state {state}",
                     cc.label, len(cc.results),
                     f"{_outcome(cc)}; path {_ms(_s(cc, 'path_length_m'), unit=' m')}; tracked "
                     f"{_pct(_s(cc, 'tracked_fraction'))}; blind {_ms(blind, unit=' m')}", "–"))
    out = ["| Measure | World, state | Method | Trials | Ours (mean ± std) | Paper (Sec. V-A) |",
           "|---|---|---|---|---|---|"]
    out += [f"| {m} | {w} | {meth} | {n} | {ours} | {paper} |" for m, w, meth, n, ours, paper in rows]
    return "\n".join(out)


def run_cells(spec, cells: list[Cell], out: Path, args):
    """Every run of `spec` through the sweep runner (resumable; --jobs processes or the --cluster
    Dask scheduler), each cell's results in seed order, OUT/results.csv and one folder per cell
    (summary.json, trajectory.csv, report.png; texture_map.npz with the planner). Returns the
    sweep's outcome, or None when runs failed (said on stderr; the same command runs them again).
    Also used by the planner study."""
    from groundstation.cli._sweep import results_csv, run_sweep, write_atomic

    for c in cells:
        load_scenario(c.runs[0].world_path, c.runs[0].mission_path)     # fail early, one line, on a bad file
    where = f"the Dask scheduler {args.cluster}" if args.cluster else f"{args.jobs} process(es)"
    print(f"study: {len(spec.runs)} runs on {where}", file=sys.stderr)
    outcome = run_sweep(spec, out, jobs=args.jobs, cluster=args.cluster)
    if outcome.failed:
        run, why = outcome.failed[0]
        print(f"study: {len(outcome.failed)} run(s) failed (the first: {run.id}: {why}); the same command "
              f"runs them again", file=sys.stderr)
        return None
    stored = {s.run.id: s for s in outcome.stored}
    for c in cells:
        c.results = [stored[r.id] for r in c.runs]
    write_atomic(out / "results.csv", results_csv(spec, outcome.stored))
    for c in cells:
        world, mission = load_scenario(c.runs[0].world_path, c.runs[0].mission_path)
        write_outputs(out / c.key, c.results, world, mission, c.cfg,
                      f"{c.world}: {c.label}, planner {c.planner}, state {c.state}, {c.trials} trial(s)")
    return outcome


def ran_note(outcome) -> str:
    """How the runs were made, for a study's header line."""
    if not outcome.ran:
        return "all on disk already"
    note = f"{outcome.ran} run now, {outcome.sim_s:.0f} s simulated in {outcome.wall_s:.0f} s on {outcome.executor}"
    return note + (f", {outcome.cached} on disk already" if outcome.cached else "")


def study_command(args, n: int, default_n: int) -> str:
    """The command that reproduces this study (for its header line)."""
    cmd = f"groundstation sim --study {args.study} --out " + shlex.quote(str(args.out))
    if n != default_n:
        cmd += f" --study-trials {n}"
    if args.config:
        cmd += f" --config {shlex.quote(args.config)}"
    if args.seed:
        cmd += f" --seed {args.seed}"
    return cmd


def start_study(args, default_n: int) -> tuple[Path, dict, int]:
    """(the output folder, created; the base configuration; trials N) of a study's arguments."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    n = default_n if args.study_trials is None else max(1, args.study_trials)
    return out, load_config(args.config), n


def run_study(args) -> int:
    out, base, n = start_study(args, DEFAULT_TRIALS)
    spec, cells = load(n, base, args.seed)
    outcome = run_cells(spec, cells, out, args)
    if outcome is None:
        return 1
    by_key = {c.key: c for c in cells}
    # Headline picture: passive and active on the feature-poor straight line together.
    world, mission = load_scenario(str(CONFIGS / "worlds" / "paper_plain_strip.yaml"),
                                   str(CONFIGS / "missions" / "paper_plain_strip.yaml"))
    from ui.report import write_report
    p, a = by_key["e1_plain_strip_passive"], by_key["e1_plain_strip_active"]
    write_report(out / "report.png", world.floor_gray, world.world_to_pixel, world.resolution_m,
                 [r.path_xy_m for r in p.results + a.results], [r.lost for r in p.results + a.results],
                 world.start[:2], mission.waypoints_xy_m, mission.arrival_radius_m,
                 [f"paper_plain_strip, state vo: {len(p.results)} passive (straight) and {len(a.results)} active runs",
                  f"passive tracked {_pct(_s(p, 'tracked_fraction'))}, final distance {_ms(_s(p, 'final_goal_distance_m'), unit=' m')}; "
                  f"active tracked {_pct(_s(a, 'tracked_fraction'))}, final distance {_ms(_s(a, 'final_goal_distance_m'), unit=' m')}"])
    sim_total = sum(float(r.summary["sim_time_s"]) for c in cells for r in c.results)
    cmd = study_command(args, n, DEFAULT_TRIALS)
    md = ["# Simulation study (paper Sec. V-A) on our worlds", "",
          f"Produced by `{cmd}` ({len(spec.runs)} runs, {sim_total:.0f} s simulated; {ran_note(outcome)}). "
          f"Seeds {args.seed}..; per-experiment folders hold summary.json, trajectory.csv and report.png; "
          f"the runs are configs/sweeps/paper.yaml (runs/, results.csv).", "",
          table(by_key), "",
          "Notes: `state vo` = the position controller flies on our planar visual odometry (the paper's "
          "simulation setting); `state mocap` = on simulated motion capture. Tracked = the odometry's "
          "frames supported by ≥ odometry.min_inliers agreeing inliers. STALLED = the supervisor's "
          "local-minimum detector (v_f opposed to v_g, not moving for supervisor.stall_time_s); runs go on "
          "to the timeout (30 s + 3 x the nominal time), so a stall the vehicle escapes shows as arrived. "
          "Every row but the last six flies the paper's method (navigation.planner: off); the last six add "
          "the texture map and planner above the field (beyond the paper); blind = true distance flown "
          "while the odometry was lost.", ""]
    (out / "study.md").write_text("\n".join(md))
    (out / "study.json").write_text(json.dumps(jsonable(
        {c.key: {"world": c.world, "label": c.label, "state": c.state, "planner": c.planner,
                 "trials": [r.summary for r in c.results]}
         for c in cells}), indent=1) + "\n")
    (out / "config.yaml").write_text(dump_config(base))
    print("\n".join(md))
    rate = f"; real-time factor {outcome.sim_s / outcome.wall_s:.1f}x on {outcome.executor}" if outcome.ran else ""
    print(f"{out}: study.md, study.json, report.png, results.csv{rate}")
    return 0
