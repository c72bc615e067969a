"""Simulated runs: scenarios, one seeded run, trials, and their output files.

Used by `groundstation sim` (cli/sim.py), the paper's study (cli/_study.py) and the tests and
benchmarks that fly the batch simulator. It builds drivers.sim objects (world, camera,
vehicle, mocap) and hands them to the one closed loop, so it belongs to the composition root
(groundstation/cli/), not to the pure core; the leading underscore keeps it from being
discovered as a subcommand. It imports no subcommand module, so no circle can form through it.

    world, mission = load_scenario(world_yaml, mission_yaml)     # checked against each other
    result, world, mission = run_one(Scenario(cfg, world_yaml, mission_yaml, "mocap"), seed)
    results = run_trials(scenario, seeds, jobs)                  # seed order, whatever jobs is
    results = run_trials(scenario, seeds, cluster="tcp://host:8786")   # on a Dask scheduler
    summary = write_outputs(out_dir, results, world, mission, cfg, title)

The simulator's pipeline (`sim.pipeline`, groundstation/simulate.py): as configured in this
process (`process` by default: render and front end in child processes); in a worker process
of trials, studies and sweeps (local pool or Dask), where every core already runs a trial,
always in line (`off`: children would only contend, and a daemonic worker cannot have any).
`SimResult.pipeline` and summary.json's `pipeline` say what ran.
"""
from __future__ import annotations

import csv
import json
import logging
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from groundstation.config import ConfigError, dump_config


@dataclass
class Scenario:
    """What one run flies: the effective configuration, world and mission files, and what the
    position controller uses (`mocap` or `vo`)."""
    cfg: dict
    world_path: str
    mission_path: str
    state: str


def load_scenario(world_path: str, mission_path: str):
    """World and mission, checked against each other (start and waypoints on the floor)."""
    from drivers.sim.world import load_world
    from groundstation.mission import load_mission

    world = load_world(world_path)
    mission = load_mission(mission_path)
    x0, x1, y0, y1 = world.extent_m
    for i, (x, y) in enumerate(mission.waypoints_xy_m):
        if not (x0 <= x <= x1 and y0 <= y <= y1):
            raise ConfigError(f"{mission_path}: waypoints[{i}]: [{x}, {y}] is outside the floor of "
                              f"{world_path} (x {x0}..{x1}, y {y0}..{y1})")
    return world, mission


def run_one(sc: Scenario, seed: int, observers=(), pipeline: str | bool | None = None):
    """One seeded run; returns (SimResult, world, mission). `pipeline` overrides `sim.pipeline`."""
    from drivers.camera_info import camera_model_from_config
    from drivers.sim.camera import SimCamera, SimCameraParams
    from drivers.sim.mocap import SimMocap
    from drivers.sim.vehicle import SimVehicle, VehicleParams
    from groundstation.loop import ClosedLoop
    from groundstation.mission import straight_length_m
    from groundstation.simulate import SimSettings, TruePose, run_simulation, timeout_for
    from groundstation.supervisor import TAKEOFF

    cfg = sc.cfg
    world, mission = load_scenario(sc.world_path, sc.mission_path)
    s_veh, s_cam, s_mocap, s_odo = (int(x) for x in np.random.SeedSequence(seed).generate_state(4))
    sim = cfg["sim"]
    x, y, yaw = world.start
    airborne = sim["start_airborne"]
    vehicle = SimVehicle(VehicleParams(), x_m=x, y_m=y, yaw_deg=yaw,
                         z_m=mission.altitude_m if airborne else 0.0, seed=s_veh)
    if airborne:
        vehicle.command_hover(0.0, 0.0, mission.altitude_m)
    model = camera_model_from_config(cfg)
    camera = SimCamera(world, model, SimCameraParams.from_config(cfg), seed=s_cam)
    truth = TruePose(vehicle)
    mocap = SimMocap(truth, sim["mocap_rate_hz"], sim["mocap_noise_m"], sim["mocap_latency_s"], seed=s_mocap)
    ex0, ex1, ey0, ey1 = world.extent_m
    loop = ClosedLoop.from_config(cfg, model, mission, state=sc.state, observers=observers,
                                  initial_xy_m=(x, y), seed=s_odo, start_state=TAKEOFF,
                                  geofence_m=mission.geofence_m or (ex0, ey0, ex1, ey1))
    straight = straight_length_m((x, y), mission)
    timeout_s = timeout_for(straight, mission.speed_mps, mission.timeout_s, sim["timeout_s"],
                            sim["timeout_base_s"], sim["timeout_factor"])
    settings = SimSettings(dt_s=sim["dt_s"], timeout_s=timeout_s,
                           vehicle_rate_hz=sim["vehicle_rate_hz"], height_noise_m=sim["height_noise_m"],
                           reach_tolerance_m=sim["reach_tolerance_m"], stop_on_stall=sim["stop_on_stall"],
                           camera_period_s=1.0 / camera.params.rate_hz, seed=seed,
                           pipeline=sim["pipeline"] if pipeline is None else pipeline)
    try:
        result = run_simulation(loop, vehicle, camera, mocap, settings, (x, y), truth=truth)
    finally:
        loop.close()
    # the planner's texture map goes with the run's outputs (write_outputs: texture_map.npz)
    result.texture_map = loop.texture_map.arrays() if loop.texture_map is not None else None
    return result, world, mission


def run_in_worker(sc: Scenario, seed: int):
    """`run_one` in a worker process (one OpenCV thread, in line: one process per core); the
    result only."""
    import cv2

    from groundstation.simulate import pipeline_mode
    cv2.setNumThreads(1)             # OpenCV's own threads only contend with the other processes
    # nor a detection worker beside the tracking (`frontend.overlap`: the same results either way)
    sc = replace(sc, cfg={**sc.cfg, "frontend": {**sc.cfg["frontend"], "overlap": "never"}})
    result, _, _ = run_one(sc, seed, pipeline="off")
    if result.pipeline != pipeline_mode(sc.cfg["sim"]["pipeline"]):
        result.pipeline_note = "in line in a worker process (every core runs a trial)"
        logging.getLogger(__name__).info("seed %d: simulation pipeline %s", seed, result.pipeline_note)
    return result


def run_here(sc: Scenario, seed: int):
    """`run_one` in this process; the result only."""
    return run_one(sc, seed)[0]


def absolute(sc: Scenario) -> Scenario:
    """The scenario with absolute file paths (for workers with another working directory)."""
    return Scenario(sc.cfg, str(Path(sc.world_path).resolve()), str(Path(sc.mission_path).resolve()), sc.state)


def run_trials(sc: Scenario, seeds: list[int], jobs: int = 1, observers_for_first=(), cluster: str | None = None):
    """Results in seed order (deterministic whatever `jobs` or the executor is). The first
    trial runs in this process when it has observers (a viewer); the others in `jobs` local
    processes, or on the Dask scheduler at `cluster` (cli/_executors.py)."""
    from groundstation.cli._executors import execute

    results = [None] * len(seeds)
    todo = list(range(len(seeds)))
    if observers_for_first:
        results[0] = run_one(sc, seeds[0], observers_for_first)[0]
        todo = todo[1:]
    remote = bool(cluster) or (jobs > 1 and len(todo) > 1)
    fn, scenario = (run_in_worker, absolute(sc)) if remote else (run_here, sc)
    for k, result in execute([(fn, (scenario, seeds[i])) for i in todo], jobs, cluster):
        if isinstance(result, BaseException):
            raise result
        results[todo[k]] = result
    return results


# ---- outputs --------------------------------------------------------------------------------
def jsonable(x):
    """`x` with numpy scalars as Python numbers and non-finite floats as None (JSON null)."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def write_outputs(out: Path, results, world, mission, cfg: dict, title: str) -> dict:
    """OUT/summary.json (one run's summary, or `aggregate` over trials), trajectory.csv,
    config.yaml, report.png and, with the planner on, texture_map.npz (the first trial's map:
    classes, counts, origin, resolution); returns the summary."""
    from groundstation.simulate import aggregate
    from ui.report import write_report

    out.mkdir(parents=True, exist_ok=True)
    summaries = [r.summary for r in results]
    summary = dict(summaries[0]) if len(results) == 1 else aggregate(summaries)
    summary.update({"world": str(world.path), "mission": str(mission.name), "title": title})
    modes = [getattr(r, "pipeline", "off") for r in results]
    summary["pipeline"] = modes[0] if len(set(modes)) == 1 else modes      # what ran (module docstring)
    notes = sorted({getattr(r, "pipeline_note", "") for r in results} - {""})
    if notes:
        summary["pipeline_note"] = "; ".join(notes)
    (out / "summary.json").write_text(json.dumps(jsonable(summary), indent=2) + "\n")
    with open(out / "trajectory.csv", "w", newline="") as f:
        keys = ["trial", "seed"] + list(results[0].rows[0].keys()) if results[0].rows else ["trial", "seed"]
        wr = csv.DictWriter(f, fieldnames=keys)
        wr.writeheader()
        for i, r in enumerate(results):
            for row in r.rows:
                wr.writerow({"trial": i, "seed": r.summary["seed"],
                             **{k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in row.items()}})
    (out / "config.yaml").write_text(dump_config(cfg))
    tmap = getattr(results[0], "texture_map", None)
    if tmap is not None:
        np.savez_compressed(out / "texture_map.npz", **tmap)
    m = summary.get("mean", summary)
    lines = [title,
             f"reached {sum(s['reached_goal'] for s in summaries)}/{len(summaries)}   "
             f"path {m['path_length_m']:.2f} m (straight {m['straight_length_m']:.2f} m)   "
             f"tracked {100 * m['tracked_fraction']:.1f} %   final distance {m['final_goal_distance_m']:.2f} m   "
             f"estimate error {m['final_estimate_error_m']:.2f} m"]
    write_report(out / "report.png", world.floor_gray, world.world_to_pixel, world.resolution_m,
                 [r.path_xy_m for r in results], [r.lost for r in results], world.start[:2],
                 mission.waypoints_xy_m, mission.arrival_radius_m, lines)
    return summary
