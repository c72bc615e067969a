"""Benchmark: the texture map and the planner (issue 11): cost per frame and on the simulator.

    .venv/bin/python bench/bench_planner.py [--repeat 3] [--seed 0] [--json]

1. In the closed loop (simulated runs of paper_dead_end and paper_bifurcation, planner on, no
   viewer): texture-map update per frame (median, p99), planner step per frame, the searches
   (median, p99, max) and the share of frames with one; the most searches in any 10 frames; the
   time spent in the map and the planner as a share of the run's wall time (its cost, measured
   inside one run, so other work on the machine inflates both sides alike).
2. Alone, on the default 14 x 8 m map (56 x 32 cells) at 1 m over a textured floor: one map
   update with 100 inliers and 10 rejected corners; one search (Dijkstra over the grid).
3. Real-time factor with the planner on vs off: paper_textured (state mocap; both fly ~10 m
   and arrive), runs alternated `--repeat` times, medians compared (the cost budget: <= 10 %),
   also as CPU time of this process per frame (less sensitive to other work on the machine
   than the wall time; OpenCV runs single-threaded here so the two agree on an idle machine).
Budgets (issue 11): map <= 1 ms a frame, a search <= 20 ms and never in more than one frame in ten.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from groundstation.camera_model import CameraModel  # noqa: E402
from groundstation.cli._runs import Scenario, run_one  # noqa: E402
from groundstation.config import load_config  # noqa: E402
from groundstation.planner import Planner, PlannerParams  # noqa: E402
from groundstation.texture_map import TextureMap, TextureMapParams  # noqa: E402


class PlanTimes:
    def __init__(self):
        self.map_ms, self.step_ms, self.search_ms, self.searched = [], [], [], []

    def observe(self, rec):
        if rec.frontend is None or rec.plan is None:
            return
        self.map_ms.append(rec.plan.map_ms)
        if rec.nav is not None:                       # a navigation frame: the planner stepped
            self.step_ms.append(rec.plan.step_ms)
            self.searched.append(rec.plan.replanned)
            if rec.plan.replanned:
                self.search_ms.append(rec.plan.plan_ms)

    def close(self):
        pass


def _stats(v) -> dict:
    a = np.asarray([x for x in v if np.isfinite(x)], float)
    if not len(a):
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()), "n": len(a)}


def scenario(world: str, cfg: dict, state: str = "mocap") -> Scenario:
    return Scenario(cfg, str(ROOT / "configs" / "worlds" / f"{world}.yaml"),
                    str(ROOT / "configs" / "missions" / f"{world}.yaml"), state)


def in_the_loop(world: str, seed: int) -> dict:
    t = PlanTimes()
    res, _, _ = run_one(scenario(world, load_config()), seed, (t,))
    s = np.array(t.searched, bool)
    window = max((int(s[k:k + 10].sum()) for k in range(max(1, len(s) - 9))), default=0)
    spent = np.nansum(t.map_ms) + np.nansum(t.step_ms)          # time inside the map and the planner
    return {"world": world, "reached_goal": res.summary["reached_goal"], "frames": res.summary["frames"],
            "planner_share_of_run": float(spent / (1e3 * res.summary["wall_time_s"])),
            "map_ms": _stats(t.map_ms), "planner_step_ms": _stats(t.step_ms), "search_ms": _stats(t.search_ms),
            "search_frame_share": float(s.mean()) if len(s) else float("nan"), "most_searches_in_10_frames": window}


def alone(n: int = 2000) -> dict:
    cfg = load_config()
    cam = CameraModel.from_config(cfg)
    rng = np.random.default_rng(0)
    tmap = TextureMap(TextureMapParams.from_config(cfg), (0.0, 0.0, 14.0, 8.0))
    inl = rng.uniform([20, 20], [700, 460], (100, 2))
    rej = rng.uniform([20, 20], [700, 460], (10, 2))
    upd = []
    for k in range(n):                                  # flying along x at 0.4 m/s, 30 Hz
        xy = (1.0 + 10.0 * (k % 750) / 750, 4.0)
        t0 = time.perf_counter()
        tmap.update(cam, xy, np.eye(3), 1.0, inl, rej)
        upd.append((time.perf_counter() - t0) * 1e3)
    planner = Planner(PlannerParams.from_config(cfg), tmap)
    planner.step(0.0, (1.5, 4.0), (11.5, 4.0), 0, 0.4)
    search = []
    for _ in range(200):
        t0 = time.perf_counter()
        planner._search()
        search.append((time.perf_counter() - t0) * 1e3)
    return {"cells": int(np.prod(tmap.shape)), "map_update_ms": _stats(upd), "search_ms": _stats(search)}


def rtf(world: str, seed: int, repeat: int) -> dict:
    from drivers.sim.world import load_world
    load_world(str(ROOT / "configs" / "worlds" / f"{world}.yaml"))     # floor generated outside the timing
    out = {"off": [], "texture": []}
    for _ in range(repeat):
        for mode in ("off", "texture"):
            cfg = load_config()
            cfg["navigation"]["planner"] = mode
            c0 = time.process_time()
            res, _, _ = run_one(scenario(world, copy.deepcopy(cfg)), seed)
            cpu = time.process_time() - c0
            s = res.summary
            n = max(1, s["frames"])
            out[mode].append({"rtf": s["realtime_factor"], "ms_per_frame": 1e3 * s["wall_time_s"] / n,
                              "cpu_ms_per_frame": 1e3 * cpu / n, "reached": s["reached_goal"]})
    med = {m: float(np.median([r["rtf"] for r in v])) for m, v in out.items()}
    per_frame = {m: float(np.median([r["ms_per_frame"] for r in v])) for m, v in out.items()}
    cpu = {m: float(np.median([r["cpu_ms_per_frame"] for r in v])) for m, v in out.items()}
    return {"world": world, "runs": out, "rtf_median": med, "wall_ms_per_frame_median": per_frame,
            "cpu_ms_per_frame_median": cpu, "cost_frac": per_frame["texture"] / per_frame["off"] - 1.0,
            "cpu_cost_frac": cpu["texture"] / cpu["off"] - 1.0}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3, help="alternated off/on runs for the real-time factor")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    import cv2
    cv2.setNumThreads(1)             # as in the study's workers: one process, one core's worth of work
    out = {"load_avg_start": os.getloadavg(),
           "loop": [in_the_loop(w, args.seed) for w in ("paper_dead_end", "paper_bifurcation")],
           "alone": alone(), "rtf": rtf("paper_textured", args.seed, args.repeat), "load_avg_end": os.getloadavg()}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"load average at start {out['load_avg_start'][0]:.2f}, at end {out['load_avg_end'][0]:.2f} (1 min)")
    for r in out["loop"]:
        m, st, se = r["map_ms"], r["planner_step_ms"], r["search_ms"]
        print(f"{r['world']} (reached {r['reached_goal']}, {r['frames']} frames): map update median {m['median']:.3f} / "
              f"p99 {m['p99']:.3f} ms; planner step median {st['median']:.3f} / p99 {st['p99']:.3f} ms; "
              f"search median {se['median']:.2f} / p99 {se['p99']:.2f} / max {se['max']:.2f} ms in "
              f"{100 * r['search_frame_share']:.1f} % of frames, at most {r['most_searches_in_10_frames']} in any 10; "
              f"map + planner = {100 * r['planner_share_of_run']:.1f} % of the run's wall time")
    a = out["alone"]
    print(f"alone ({a['cells']} cells): map update median {a['map_update_ms']['median']:.3f} / p99 "
          f"{a['map_update_ms']['p99']:.3f} ms; search median {a['search_ms']['median']:.2f} / p99 {a['search_ms']['p99']:.2f} ms")
    r = out["rtf"]
    print(f"{r['world']}: real-time factor off {r['rtf_median']['off']:.2f}x, on {r['rtf_median']['texture']:.2f}x; "
          f"wall per frame off {r['wall_ms_per_frame_median']['off']:.2f} ms, on {r['wall_ms_per_frame_median']['texture']:.2f} ms "
          f"-> planner cost {100 * r['cost_frac']:+.1f} %; CPU per frame off {r['cpu_ms_per_frame_median']['off']:.2f} ms, "
          f"on {r['cpu_ms_per_frame_median']['texture']:.2f} ms -> {100 * r['cpu_cost_frac']:+.1f} % "
          f"(medians of {args.repeat} alternated runs each)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
