"""`groundstation sim --study paper --out DIR`: the paper's simulation study (Sec. V-A) on our
worlds, written as DIR/study.md (a Markdown table beside the paper's numbers), DIR/study.json
(every trial's summary) and one folder per experiment (summary.json, trajectory.csv,
report.png), with DIR/report.png the headline picture (passive and active on the feature-poor
straight line).

Experiments (worlds and missions from configs/; seeds 0..N-1):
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

import copy
import json
import math
import multiprocessing as mp
import os
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from groundstation.cli._modes import apply_mode
from groundstation.cli._runs import Scenario, jsonable, load_scenario, run_in_worker, write_outputs
from groundstation.config import DEFAULTS_PATH, dump_config, load_config

CONFIGS = DEFAULTS_PATH.parent


@dataclass
class Cell:
    key: str                     # folder name
    world: str                   # name in configs/worlds (and configs/missions)
    label: str
    state: str = "mocap"
    lam: float | None = None     # None: configured lambda; 1.0 = passive
    autotune: bool = False
    selection: str | None = None
    trials: int = 3
    planner: str = "off"         # navigation.planner: off (the paper's method) | texture
    results: list = field(default_factory=list)


def plan(n: int) -> list[Cell]:
    few = max(3, n // 3)
    return [
        Cell("e1_plain_strip_passive", "paper_plain_strip", "passive (lambda 1)", "vo", lam=1.0, trials=n),
        Cell("e1_plain_strip_active", "paper_plain_strip", "active (lambda 0.4)", "vo", trials=n),
        Cell("e1b_gap_passive", "paper_gap", "passive (lambda 1)", "vo", lam=1.0, trials=few),
        Cell("e1b_gap_active", "paper_gap", "active (lambda 0.4)", "vo", trials=few),
        Cell("e1b_corridor_passive", "paper_corridor", "passive (lambda 1)", "vo", lam=1.0, trials=few),
        Cell("e1b_corridor_active", "paper_corridor", "active (lambda 0.4)", "vo", trials=few),
        Cell("e2_textured_active", "paper_textured", "active (lambda 0.4)", trials=few),
        Cell("e2_textured_passive", "paper_textured", "passive (lambda 1)", lam=1.0, trials=3),
        Cell("e3_lambda_0.3", "paper_plain_strip", "lambda 0.3", lam=0.3),
        Cell("e3_lambda_0.4", "paper_plain_strip", "lambda 0.4", lam=0.4),
        Cell("e3_lambda_0.5", "paper_plain_strip", "lambda 0.5", lam=0.5),
        Cell("e3_lambda_0.6", "paper_plain_strip", "lambda 0.6", lam=0.6),
        Cell("e3_lambda_auto", "paper_plain_strip", "auto-tuned lambda", autotune=True),
        Cell("e4_bifurcation", "paper_bifurcation", "active (lambda 0.4)"),
        Cell("e4_dead_end", "paper_dead_end", "active (lambda 0.4)"),
        Cell("e5_plain_strip_global", "paper_plain_strip", "active, selection global", "vo", selection="global", trials=few),
        Cell("e5_textured_global", "paper_textured", "active, selection global", selection="global", trials=few),
    ] + [Cell(f"e6_{w}_planner", f"paper_{w}", "active + planner", state, planner="texture")
         for w, state in PLANNER_WORLDS]


# E6: the six scenarios with the planner on, each in the state the paper's experiment flew it
PLANNER_WORLDS = (("plain_strip", "vo"), ("gap", "vo"), ("corridor", "vo"), ("textured", "mocap"),
                  ("bifurcation", "mocap"), ("dead_end", "mocap"))


def cell_config(base: dict, c: Cell) -> dict:
    cfg = apply_mode(copy.deepcopy(base), passive=c.lam == 1.0, lam=c.lam if c.lam not in (None, 1.0) else None,
                     autotune=c.autotune)
    if c.selection:
        cfg["frontend"]["selection"] = c.selection
    cfg["navigation"]["planner"] = c.planner
    return cfg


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


def run_cells(cells: list[Cell], base: dict, args) -> tuple[int, float]:
    """Every trial of every cell in worker processes (results appended to each cell in seed
    order); returns (processes, wall time [s]). Also used by the planner study."""
    jobs = []
    for c in cells:
        world = str(CONFIGS / "worlds" / f"{c.world}.yaml")
        mission = str(CONFIGS / "missions" / f"{c.world}.yaml")
        load_scenario(world, mission)                # fail early, one line, on a bad file
        cfg = cell_config(base, c)
        for k in range(c.trials):
            jobs.append((c, Scenario(cfg, world, mission, c.state), args.seed + k))
    n_jobs = max(1, min(args.jobs, os.cpu_count() or 1, len(jobs)))    # --jobs (default 1): the machine may be shared
    print(f"study: {len(jobs)} runs in {n_jobs} process(es)", file=sys.stderr)
    wall0 = time.perf_counter()
    # spawn, not fork: a forked child hangs in OpenCV's thread pool once the parent used it.
    with ProcessPoolExecutor(max_workers=n_jobs, mp_context=mp.get_context("spawn")) as ex:
        futures = [(c, ex.submit(run_in_worker, sc, seed)) for c, sc, seed in jobs]
        for i, (c, f) in enumerate(futures):
            c.results.append(f.result())
            s = c.results[-1].summary
            print(f"[{i + 1}/{len(jobs)}] {c.key} seed {s['seed']}: reached={s['reached_goal']} "
                  f"({s['end_reason']}) path {s['path_length_m']:.2f} m tracked {100 * s['tracked_fraction']:.1f} % "
                  f"final {s['final_goal_distance_m']:.2f} m", file=sys.stderr)
    return n_jobs, time.perf_counter() - wall0


def write_cells(out: Path, cells: list[Cell], base: dict) -> None:
    """One folder per cell: summary.json, trajectory.csv, report.png (texture_map.npz with the planner)."""
    for c in cells:
        world, mission = load_scenario(str(CONFIGS / "worlds" / f"{c.world}.yaml"),
                                       str(CONFIGS / "missions" / f"{c.world}.yaml"))
        write_outputs(out / c.key, c.results, world, mission, cell_config(base, c),
                      f"{c.world}: {c.label}, planner {c.planner}, state {c.state}, {c.trials} trial(s)")


def run_study(args) -> int:
    if args.study == "planner":
        from groundstation.cli._study_planner import run_planner_study
        return run_planner_study(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = load_config(args.config)
    n = 15 if args.study_trials is None else max(1, args.study_trials)
    cells = plan(n)
    n_jobs, wall = run_cells(cells, base, args)
    n_runs = sum(c.trials for c in cells)
    by_key = {c.key: c for c in cells}
    write_cells(out, cells, base)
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
    sim_total = sum(r.summary["sim_time_s"] for c in cells for r in c.results)
    cmd = "groundstation sim --study paper --out " + shlex.quote(str(args.out))
    if n != 15:
        cmd += f" --study-trials {n}"
    if args.config:
        cmd += f" --config {shlex.quote(args.config)}"
    if args.seed:
        cmd += f" --seed {args.seed}"
    md = ["# Simulation study (paper Sec. V-A) on our worlds", "",
          f"Produced by `{cmd}` ({n_runs} runs, {sim_total:.0f} s simulated in {wall:.0f} s on "
          f"{n_jobs} process(es)). Seeds {args.seed}..; per-experiment folders hold summary.json, "
          f"trajectory.csv and report.png.", "",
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
    print(f"{out}: study.md, study.json, report.png; real-time factor {sim_total / wall:.1f}x over "
          f"{n_jobs} process(es)")
    return 0
