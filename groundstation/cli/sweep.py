"""`groundstation sweep SPEC.yaml --out DIR`: the product of worlds x methods x parameter values x
seeds that a YAML spec describes (cli/_sweep_spec.py), run once each, resumable.

    groundstation sweep configs/sweeps/lambda.yaml --out logs/lambda [--jobs 2]
    groundstation sweep configs/sweeps/lambda.yaml --out logs/lambda --cluster tcp://10.0.0.5:8786
    groundstation sweep configs/sweeps/lambda.yaml --out logs/lambda --dry-run     # list, run nothing

Writes into DIR: runs/<run id>/{summary.json, trajectory.csv} (one per run, atomically: see
cli/_sweep.py), results.csv (one row per run), summary.md (one row per cell: reached, tracked
frames, path length, final distance, stalls), plots/<key>.png (reached share, tracked fraction
and path length against each swept key), spec.yaml and config.yaml (what was asked). Running
the same command again runs only what is missing (or what a changed spec or configuration
made different); `--jobs N` runs N local processes, `--cluster` submits to a Dask scheduler
instead. A mistake in the spec is one line and exit 2 before anything runs; a run that fails is
one line, the others go on, and the exit status is 1 (the next start retries it).
"""
from __future__ import annotations

import sys
from pathlib import Path

from groundstation.cli import UsageError
from groundstation.cli._outputs import check_output_dir
from groundstation.config import dump_config, load_config

NAME = "sweep"
HELP = "run a sweep (worlds x methods x parameter values x seeds) from a YAML spec, resumable"
JOBS_RANGE = (1, 256)


def add_arguments(p) -> None:
    p.add_argument("spec", help="sweep spec YAML (e.g. configs/sweeps/paper.yaml)")
    p.add_argument("--out", required=True, help="output folder (created; reused to resume)")
    p.add_argument("--jobs", type=int, default=1, help="runs in parallel local processes (default 1)")
    p.add_argument("--cluster", metavar="tcp://HOST:PORT", help="submit the runs to this Dask scheduler")
    p.add_argument("--config", help="configuration YAML merged over configs/default.yaml (under the spec's)")
    p.add_argument("--dry-run", action="store_true", help="list the runs and what is on disk; run nothing")


def check_worlds(spec) -> None:
    """Each distinct world and mission loads, and its start is one the supervisor accepts
    (one line, exit 2), before any run."""
    from groundstation.cli._runs import load_scenario
    from groundstation.mission import check_start

    seen = set()
    for run in spec.runs:
        key = (run.world_path, run.mission_path, run.cfg["supervisor"]["geofence_margin_m"])
        if key in seen:
            continue
        seen.add(key)
        world, mission = load_scenario(run.world_path, run.mission_path)
        check_start(world.start[:2], mission, floor_extent_m=world.extent_m,
                    geofence_margin_m=key[2], source=f"{run.world_path}: start")


def run(args) -> int:
    from groundstation.cli._executors import check_cluster_address
    from groundstation.cli._sweep import load_stored, results_csv, run_sweep, summary_table, write_atomic, write_plots
    from groundstation.cli._sweep_spec import load_spec

    lo, hi = JOBS_RANGE
    if not lo <= args.jobs <= hi:
        raise UsageError(f"--jobs: expected an integer in [{lo}, {hi}], got {args.jobs}")
    if args.cluster is not None:
        check_cluster_address(args.cluster)
    out = check_output_dir("--out", args.out)
    base = load_config(args.config)
    spec = load_spec(args.spec, base)
    check_worlds(spec)
    if args.dry_run:
        on_disk = 0
        for r in spec.runs:
            have = load_stored(out, r, r.fingerprint()) is not None
            on_disk += have
            print(f"{r.id}  {'on disk' if have else 'to run'}")
        print(f"{spec.name}: {len(spec.runs)} runs, {on_disk} on disk, {len(spec.runs) - on_disk} to run")
        return 0
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "spec.yaml", Path(args.spec).read_text())
    write_atomic(out / "config.yaml", dump_config(base))
    try:
        outcome = run_sweep(spec, out, jobs=args.jobs, cluster=args.cluster)
    except KeyboardInterrupt:
        done = sum(load_stored(out, r) is not None for r in spec.runs)
        print(f"groundstation sweep: interrupted; {done} of {len(spec.runs)} runs on disk in {out} "
              f"(the same command resumes)", file=sys.stderr)
        return 130
    write_atomic(out / "results.csv", results_csv(spec, outcome.stored))
    table = summary_table(spec, outcome.stored)
    plots = write_plots(spec, outcome.stored, out / "plots")
    kept = [s for s in outcome.stored if s is not None]
    md = [f"# Sweep {spec.name}", "", spec.description.strip(), "",
          f"{len(kept)} of {len(spec.runs)} runs on disk ({outcome.ran} run now on {outcome.executor}, "
          f"{outcome.cached} found on disk, {len(outcome.failed)} failed); {outcome.wall_s:.0f} s of wall time now.",
          "", table, ""]
    md += ["Plots: " + ", ".join(f"plots/{p.name}" for p in plots), ""] if plots else []
    write_atomic(out / "summary.md", "\n".join(line for line in md if line is not None) + "\n")
    print(table)
    rate = f", {outcome.sim_s / outcome.wall_s:.1f}x real time" if outcome.ran and outcome.wall_s > 0 else ""
    ran = f"ran {outcome.ran} on {outcome.executor} in {outcome.wall_s:.0f} s{rate}" if outcome.ran else "ran 0"
    print(f"{out}: results.csv ({len(kept)} runs), summary.md, {len(plots)} plot(s); {ran}, "
          f"{outcome.cached} on disk already")
    if outcome.failed:
        print(f"groundstation sweep: {len(outcome.failed)} of {len(spec.runs)} runs failed (the first: "
              f"{outcome.failed[0][0].id}: {outcome.failed[0][1]}); the same command retries them", file=sys.stderr)
        return 1
    return 0
