"""`groundstation sim`: fly a mission in the simulator, in simulated time, as fast as possible.

The composition root of the batch simulation: builds the simulated world, camera, vehicle and
motion capture (drivers.sim), the one closed loop (groundstation.loop) and the viewer (ui.observer),
runs `groundstation.simulate.run_simulation` (through cli/_runs.py: scenarios, one run,
trials, outputs), writes DIR/summary.json, DIR/trajectory.csv, DIR/report.png and
DIR/config.yaml (the effective configuration), and prints the real-time factor.
`--paper` flies the paper's configuration (cli/_modes.py `apply_paper`: global selection, no
planner, λ 0.4, θ̂_cs 60 deg). `--study paper` runs the paper's simulation study instead, and
`--study planner` the planner off-vs-on study (see cli/_study.py).

Before any simulated second: every numeric option is checked (--trials, --jobs, --seed, --lambda
in [0, 1]), the world's start pose must be on the floor and inside the geofence (a start outside
would end the run at once), --out must be a folder that can be written (or created) and --rrd
a file that can be. Should the outputs still fail to write at the end, they go to a
fallback folder named in the one-line error (exit 1): a finished run is never lost.
"""
from __future__ import annotations

import math
import os
import sys
from pathlib import Path

from groundstation.cli import UsageError
from groundstation.cli._modes import add_mode_arguments, add_paper_argument, apply_mode, apply_paper, mode_name
from groundstation.cli._outputs import check_output_dir, check_output_file, fallback_dir
from groundstation.cli._runs import Scenario, load_scenario, run_trials, write_outputs
from groundstation.config import load_config, quote
from groundstation.mission import check_start

NAME = "sim"
HELP = "fly a mission in the simulator (simulated time) and write summary.json, trajectory.csv, report.png"

# Option ranges (ours): generous for any study; a seed as numpy's legacy generators take it.
TRIALS_RANGE = (1, 10_000)
JOBS_RANGE = (1, 256)
SEED_RANGE = (0, 2**32 - 1)


def add_arguments(p) -> None:
    p.add_argument("--world", help="world YAML (configs/worlds/*.yaml)")
    p.add_argument("--mission", help="mission YAML (configs/missions/*.yaml)")
    p.add_argument("--out", required=True, help="output folder (created)")
    add_mode_arguments(p)
    add_paper_argument(p)
    p.add_argument("--state", choices=("mocap", "vo"), default="mocap",
                   help="what the position controller uses: motion capture or the visual odometry estimate")
    p.add_argument("--trials", type=int, default=1, help="seeded trials (seeds S, S+1, ...)")
    p.add_argument("--seed", type=int, default=0, help="first seed")
    p.add_argument("--config", help="configuration YAML merged over configs/default.yaml")
    p.add_argument("--study", choices=("paper", "planner"),
                   help="run a study into --out: the paper's simulation study, or the planner off vs on")
    p.add_argument("--viewer", choices=("none", "serve", "connect", "spawn"), default=None,
                   help="live Rerun viewer for the first trial (default viz.viewer, else none)")
    p.add_argument("--rrd", help="also record the first trial to this .rrd file")
    p.add_argument("--jobs", type=int, default=1, help="trials run in parallel processes (default 1)")
    p.add_argument("--cluster", metavar="tcp://HOST:PORT",
                   help="run the trials on this Dask scheduler instead of local processes")
    p.add_argument("--study-trials", type=int, default=None,
                   help="with --study: trials per cell (paper: 15 per passive/active cell; planner: 5)")


def _observers(args, cfg, world, mission):
    from ui.observer import make_observer, resolve_viewer_mode

    mode = resolve_viewer_mode(args.viewer, cfg, "none")
    if mode == "none" and not args.rrd:
        return ()
    from drivers.camera_info import camera_model_from_config

    # lossless: in simulated time the loop may wait for the viewer, so a recording has every frame.
    return (make_observer(mode, args.rrd, cfg=cfg, camera=camera_model_from_config(cfg),
                          floor_image=world.floor_gray, floor_resolution_m=world.resolution_m,
                          floor_origin_m=world.origin_m, waypoints_xy_m=mission.waypoints_xy_m,
                          app_id="groundstation-sim", lossless=True),)


def check_options(args) -> None:
    """Every numeric option in range (one line, exit 2), before anything is loaded."""
    for flag, value, (lo, hi) in (("--trials", args.trials, TRIALS_RANGE), ("--jobs", args.jobs, JOBS_RANGE),
                                  ("--seed", args.seed, SEED_RANGE),
                                  ("--study-trials", args.study_trials, TRIALS_RANGE)):
        if value is not None and not lo <= value <= hi:
            raise UsageError(f"{flag}: expected an integer in [{lo}, {hi}], got {value}")
    if args.lam is not None and not (math.isfinite(args.lam) and 0.0 <= args.lam <= 1.0):
        raise UsageError(f"--lambda: expected a value in [0, 1], got {args.lam}")
    if args.cluster is not None:
        from groundstation.cli._executors import check_cluster_address
        check_cluster_address(args.cluster)


def write_outputs_or_fallback(out: Path, results, world, mission, cfg: dict, title: str) -> tuple[Path, str | None]:
    """write_outputs into `out`; should that fail (disk full, folder removed since the check),
    into a new fallback folder instead. Returns (the folder written, the error or None)."""
    try:
        write_outputs(out, results, world, mission, cfg, title)
        return out, None
    except OSError as exc:
        error = exc.strerror or str(exc)
    folder = fallback_dir("sim")
    write_outputs(folder, results, world, mission, cfg, title)
    return folder, error


def run(args) -> int:
    check_options(args)
    out = check_output_dir("--out", args.out)
    if args.study == "planner":
        from groundstation.cli._study_planner import run_planner_study
        return run_planner_study(args)
    if args.study:
        from groundstation.cli._study import run_study
        return run_study(args)
    if not args.world or not args.mission:
        raise UsageError("--world and --mission are required (or --study paper|planner)")
    if args.rrd:
        check_output_file("--rrd", args.rrd)
    cfg = load_config(args.config)
    if args.paper:
        apply_paper(cfg, "sim")
    cfg = apply_mode(cfg, args.passive, args.lam, args.autotune)
    world, mission = load_scenario(args.world, args.mission)
    check_start(world.start[:2], mission, floor_extent_m=world.extent_m,
                geofence_margin_m=cfg["supervisor"]["geofence_margin_m"], source=f"{args.world}: start")
    sc = Scenario(cfg, args.world, args.mission, args.state)
    observers = _observers(args, cfg, world, mission)
    seeds = [args.seed + i for i in range(args.trials)]
    results = run_trials(sc, seeds, min(args.jobs, os.cpu_count() or 1), observers, cluster=args.cluster)
    title = (f"{world.name}: {mode_name(args)}, planner {cfg['navigation']['planner']}, state {args.state}, "
             f"{args.trials} trial(s) from seed {args.seed}")
    written, write_error = write_outputs_or_fallback(out, results, world, mission, cfg, title)
    for r in results:
        s = r.summary
        print(f"seed {s['seed']}: reached_goal={s['reached_goal']} ({s['end_reason']}) "
              f"path {s['path_length_m']:.2f} m / straight {s['straight_length_m']:.2f} m, "
              f"tracked {100 * s['tracked_fraction']:.1f} %, final distance {s['final_goal_distance_m']:.2f} m, "
              f"estimate error {s['final_estimate_error_m']:.2f} m, {s['frames']} frames, "
              f"sim {s['sim_time_s']:.1f} s in {s['wall_time_s']:.1f} s: real-time factor {s['realtime_factor']:.1f}x")
    wall = sum(r.summary["wall_time_s"] for r in results)
    simt = sum(r.summary["sim_time_s"] for r in results)
    print(f"{written}: summary.json, trajectory.csv, report.png; real-time factor {simt / wall:.1f}x "
          f"(simulated {simt:.1f} s in {wall:.1f} s of run time)")
    if write_error is not None:
        print(f"groundstation sim: cannot write {quote(args.out, 120, repr_=False)} ({quote(write_error, 80, repr_=False)}); "
              f"the results were saved to {written} instead", file=sys.stderr)
        return 1
    return 0
