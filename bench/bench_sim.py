"""Benchmark: real-time factor of `groundstation sim` on the 10 m scenarios against a naive
reference loop measured in the same run, and where the time goes.

    .venv/bin/python bench/bench_sim.py [--world paper_textured] [--state mocap] [--seed 0]
                                        [--repeat 2] [--busy] [--json] [--baseline REV]

Per world, in this process (no viewer; world generation outside the timing), in turn so that
each sees the same machine load:
- `processes`: `sim.pipeline: process` (render and detection in one child process, tracking in
  another, frames through shared memory: groundstation/sim_pipeline.py), with the CPU time of
  each process a frame (the wall time is bound by the busiest, and by the sum over two cores);
- `threads`: `sim.pipeline: thread` (render and front end on worker threads);
- `one thread`: `sim.pipeline: off` (everything in line), with the per-frame stage split (front
  end and its stages, the rest of the loop step, render, physics/devices);
- `pipelined`: the row of the default mode (configs/default.yaml `sim.pipeline`), as
  `groundstation sim` runs it; all rows give identical results (checked: `results identical`);
- `naive`: a reference loop as one writes it plainly from DESIGN.md, single-threaded: render
  the floor under the vehicle (one `cv2.warpPerspective` of the full-resolution floor picture,
  Gaussian noise of `sim_camera.noise_sigma` drawn with `rng.normal` and clipped), the paper's
  bare OpenCV calls (goodFeaturesToTrack of the 100 strongest corners, LK, fundamental-matrix
  RANSAC, as `groundstation bench` times them), the APF (`Navigator.step`) on the RANSAC
  inliers, and a kinematic vehicle that takes the command; no latency, odometry or supervisor;
  as many frames as the simulated run had.
Real-time factor = simulated time / wall time of the run (the naive loop: frames / 30 Hz / wall).
CPU = process time per frame, all threads and the pipeline's child processes (reaped children's
rusage). `--busy` keeps one core busy with a spinning child
process for the whole benchmark (the "other core busy" figure); the child is stopped at the end.
The 1-minute load average is printed with every figure.

`--baseline REV` (a git revision, e.g. `main`) measures instead the process pipeline of this
tree against REV's, interleaved: per world, `--repeat` rounds, each one run of each version in a
fresh process (the order alternating round by round, so both see the same load), from REV's
files extracted to a temporary directory (`git archive`) and run with this interpreter; per
run its wall and CPU time a frame by process and the load, then the medians and whether both
versions gave the same summary (they must: bit-identical results).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from groundstation.cli._runs import Scenario, run_one  # noqa: E402
from groundstation.config import load_config  # noqa: E402


class StageTimer:
    """Observer collecting per-frame stage times from the loop's records."""

    def __init__(self):
        self.frontend, self.nav, self.step = [], [], []
        self.stages = {"detect": [], "track": [], "ransac": []}

    def observe(self, rec):
        if rec.frontend is None:
            return
        self.frontend.append(rec.frontend.times_ms.get("total", np.nan))
        for k, v in self.stages.items():
            v.append(rec.frontend.times_ms.get(k, np.nan))
        self.nav.append(rec.nav.times_ms.get("apf", np.nan) if rec.nav is not None else 0.0)
        self.step.append(rec.step_ms)

    def close(self):
        pass


def world_files(world: str) -> tuple[str, str]:
    return str(ROOT / "configs" / "worlds" / f"{world}.yaml"), str(ROOT / "configs" / "missions" / f"{world}.yaml")


def cpu_s() -> float:
    """CPU time of this process (all threads) and of its reaped children (the pipeline's)."""
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ch.ru_utime + ch.ru_stime


def sim_run(world: str, state: str, seed: int, pipeline: str) -> dict:
    """One simulated run (`sim.pipeline` = `pipeline`); with the stage split when in line (the
    split needs one thread)."""
    import drivers.sim.camera as cam_mod

    cfg = load_config()
    cfg["sim"]["pipeline"] = pipeline
    pipeline = pipeline != "off"
    render_ms: list[float] = []
    original = cam_mod.SimCamera.render

    def timed_render(self, *a, **k):
        t0 = time.perf_counter()
        try:
            return original(self, *a, **k)
        finally:
            render_ms.append((time.perf_counter() - t0) * 1e3)

    timer = StageTimer()
    if not pipeline:
        cam_mod.SimCamera.render = timed_render
    c0 = cpu_s()
    try:
        result, _, _ = run_one(Scenario(cfg, *world_files(world), state), seed, () if pipeline else (timer,))
    finally:
        cam_mod.SimCamera.render = original
    cpu = cpu_s() - c0
    s = result.summary
    n = max(1, s["frames"])
    out = {"frames": s["frames"], "sim_time_s": s["sim_time_s"], "wall_time_s": s["wall_time_s"],
           "realtime_factor": s["realtime_factor"], "cpu_ms_per_frame": cpu * 1e3 / n, "mode": result.pipeline,
           "cpu_ms_per_frame_by_process": {k[:-2]: v * 1e3 / n for k, v in result.cpu_s.items()},
           "wall_ms_per_frame": s["wall_time_s"] * 1e3 / n, "reached_goal": s["reached_goal"],
           "summary": {k: v for k, v in s.items() if k not in ("wall_time_s", "realtime_factor")}}
    if not pipeline:
        wall_ms = s["wall_time_s"] * 1e3
        fe, nav, step = np.array(timer.frontend), np.array(timer.nav), np.array(timer.step)
        out["per_frame_ms"] = {
            "frontend_mean": float(fe.mean()), "frontend_median": float(np.median(fe)),
            **{f"frontend_{k}_median": float(np.median(v)) for k, v in timer.stages.items()},
            "navigator_median": float(np.median(nav)),
            "loop_minus_frontend_mean": float((step - fe).mean()),
            "render_mean": float(np.mean(render_ms)) if render_ms else math.nan,
            "physics_devices_mean": (wall_ms - step.sum() - sum(render_ms)) / n,
            "total_mean": wall_ms / n,
        }
    return out


def naive_run(world: str, seed: int, max_frames: int) -> dict:
    """The naive reference loop (module docstring) on the same world and mission, until it
    arrives or after `max_frames` (its paper-global corners may stall it at a texture boundary,
    DESIGN.md: the time per frame is the figure)."""
    import cv2

    from drivers.camera_info import camera_model_from_config
    from drivers.sim.world import load_world
    from groundstation.mission import load_mission
    from groundstation.navigator import Navigator
    from groundstation.vision import FrontendParams

    cfg = load_config()
    w, m = world_files(world)
    wd, mission = load_world(w), load_mission(m)
    cam = camera_model_from_config(cfg)
    nav = Navigator.from_config(cfg, cam)
    fp = FrontendParams.from_config(cfg)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    prev = prev_pts = None
    rng = np.random.default_rng(seed)
    sigma = float(cfg["sim_camera"]["noise_sigma"])
    rate = float(cfg["camera"]["rate_hz"])
    floor = wd.floor_gray
    A = wd.pixel_from_world_matrix()
    K_inv = np.linalg.inv(cam.K)
    R_wc = cam.R_cam_from_body.T                       # level, yaw 0: camera -> world
    xy = np.array(wd.start[:2], float)
    goal = mission.waypoints_xy_m[-1]
    z = mission.altitude_m
    t_render = t_front = t_apf = 0.0
    frames = 0
    wall0 = time.perf_counter()
    while frames < max_frames:
        clock = time.perf_counter()
        M = np.array([[z, 0.0, -xy[0]], [0.0, z, -xy[1]], [0.0, 0.0, -1.0]])
        H = A @ M @ R_wc @ K_inv                       # image pixel -> floor pixel
        img = cv2.warpPerspective(floor, H, (cam.width_px, cam.height_px),
                                  flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderValue=40)
        img = np.clip(img + rng.normal(0.0, sigma, img.shape), 0, 255).astype(np.uint8)
        t1 = time.perf_counter()
        inliers = np.zeros((0, 2))
        if prev is not None and prev_pts is not None and len(prev_pts):
            nxt, st, _ = cv2.calcOpticalFlowPyrLK(prev, img, prev_pts, None, winSize=(fp.lk_window_px, fp.lk_window_px),
                                                  maxLevel=fp.lk_levels, criteria=crit)
            ok = st.ravel() == 1
            a, b = prev_pts[ok].reshape(-1, 2), nxt[ok].reshape(-1, 2)
            if len(a) >= 8:
                _, mask = cv2.findFundamentalMat(a, b, cv2.FM_RANSAC, fp.ransac_threshold_px, fp.ransac_confidence)
                if mask is not None and len(mask) == len(b):
                    inliers = b[mask.ravel().astype(bool)]
        prev_pts = cv2.goodFeaturesToTrack(img, fp.max_features, fp.quality_level, fp.min_distance_px,
                                           blockSize=fp.block_size)
        prev = img
        t2 = time.perf_counter()
        d = goal - xy
        dist = float(np.hypot(*d))
        v_goal = d / max(dist, 1e-9) * mission.speed_mps
        rec = nav.step(inliers, v_goal, frames / rate)
        xy = xy + rec.v_cmd_body_mps / rate             # yaw 0: body = world axes
        t3 = time.perf_counter()
        t_render += t1 - clock
        t_front += t2 - t1
        t_apf += t3 - t2
        frames += 1
        if dist < mission.arrival_radius_m:
            break
    wall = time.perf_counter() - wall0
    n = max(frames, 1)
    return {"frames": frames, "sim_time_s": frames / rate, "wall_time_s": wall,
            "realtime_factor": frames / rate / wall, "wall_ms_per_frame": wall * 1e3 / n,
            "per_frame_ms": {"render": t_render * 1e3 / n, "bare_frontend": t_front * 1e3 / n,
                             "apf": t_apf * 1e3 / n}}


def machine() -> str:
    model = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import cv2
    return (f"{model}, {os.cpu_count()} CPUs, Python {platform.python_version()}, OpenCV {cv2.__version__}, "
            f"numpy {np.__version__}")


def bench(world: str, state: str, seed: int, repeat: int) -> dict:
    from drivers.sim.world import load_world

    load_world(world_files(world)[0])                  # generate the floor outside the timing
    runs = {"processes": [], "threads": [], "one_thread": [], "naive": []}
    loads = []
    for _ in range(repeat):
        for key, mode in (("processes", "process"), ("threads", "thread"), ("one_thread", "off")):
            runs[key].append(sim_run(world, state, seed, mode))
            loads.append(os.getloadavg()[0])
        runs["naive"].append(naive_run(world, seed, runs["one_thread"][-1]["frames"]))
        loads.append(os.getloadavg()[0])
    sims = runs["processes"] + runs["threads"] + runs["one_thread"]
    same = all(r["summary"] == runs["one_thread"][0]["summary"] for r in sims)
    best = {k: max(v, key=lambda r: r["realtime_factor"]) for k, v in runs.items()}
    default = load_config()["sim"]["pipeline"]
    best["pipelined"] = best[{"process": "processes", "thread": "threads"}.get(default, "one_thread")]
    return {"world": world, "state": state, "seed": seed, "repeat": repeat, "identical_results": same,
            "default_mode": default, "modes_run": sorted({r["mode"] for r in sims}),
            "load_1min": [round(x, 2) for x in loads], "runs": runs, "best": best,
            "pipelined_vs_naive": best["pipelined"]["realtime_factor"] / best["naive"]["realtime_factor"]}


# One `sim.pipeline: process` run of the tree in the current directory, as JSON on stdout (the
# baseline's own bench_sim.py may not have this mode, so it is passed as a script).
ONE_RUN = r"""
import json, os, sys, time
sys.path.insert(0, os.getcwd())
from groundstation.cli._runs import Scenario, run_one
from groundstation.config import load_config
from drivers.sim.world import load_world
world, state, seed = sys.argv[1], sys.argv[2], int(sys.argv[3])
w, m = f"configs/worlds/{world}.yaml", f"configs/missions/{world}.yaml"
load_world(w)
cfg = load_config()
cfg["sim"]["pipeline"] = "process"
load = os.getloadavg()[0]
res, _, _ = run_one(Scenario(cfg, w, m, state), seed, ())
s = res.summary
n = max(1, s["frames"])
print(json.dumps({"wall_ms_per_frame": s["wall_time_s"] * 1e3 / n, "realtime_factor": s["realtime_factor"],
                  "cpu_ms_per_frame_by_process": {k[:-2]: v * 1e3 / n for k, v in res.cpu_s.items()},
                  "mode": res.pipeline, "load_1min": load,
                  "summary": {k: v for k, v in s.items() if k not in ("wall_time_s", "realtime_factor")}},
                 default=str))
"""


def extract_revision(rev: str) -> Path:
    """REV's files (git archive) in a temporary directory."""
    out = Path(tempfile.mkdtemp(prefix="bench_sim_rev_"))
    archive = subprocess.run(["git", "archive", rev], cwd=ROOT, check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(out)], input=archive, check=True)
    return out


def one_run(root: Path, world: str, state: str, seed: int) -> dict:
    out = subprocess.run([sys.executable, "-c", ONE_RUN, world, state, str(seed)], cwd=root,
                         capture_output=True, text=True, timeout=1800)
    if out.returncode:
        raise RuntimeError(f"run in {root} failed: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def versus(world: str, state: str, seed: int, repeat: int, rev: str, base_root: Path) -> dict:
    """This tree's process pipeline against REV's, interleaved (module docstring)."""
    roots = {"this tree": ROOT, f"@{rev}": base_root}
    runs: dict[str, list] = {k: [] for k in roots}
    for i in range(repeat):
        for key in (list(roots) if i % 2 == 0 else list(roots)[::-1]):
            runs[key].append(one_run(roots[key], world, state, seed))
    summaries = [r["summary"] for v in runs.values() for r in v]
    return {"world": world, "state": state, "seed": seed, "repeat": repeat, "baseline": rev, "runs": runs,
            "identical_results": all(x == summaries[0] for x in summaries),
            "modes_run": sorted({r["mode"] for v in runs.values() for r in v})}


def print_versus(r: dict) -> None:
    med = statistics.median
    print(f"{r['world']} ({r['state']}, seed {r['seed']}), sim.pipeline process, {r['repeat']} rounds interleaved:")
    for key, rows in r["runs"].items():
        for q in rows:
            c = q["cpu_ms_per_frame_by_process"]
            print(f"  {key:>12}  {q['realtime_factor']:5.2f}x  {q['wall_ms_per_frame']:.2f} ms wall, CPU "
                  f"{sum(c.values()):.2f} ms a frame ({', '.join(f'{k} {v:.2f}' for k, v in c.items())}); "
                  f"load {q['load_1min']:.2f}; ran {q['mode']}")
    for key, rows in r["runs"].items():
        c = [q["cpu_ms_per_frame_by_process"] for q in rows]
        print(f"  median {key:>12}  {med(q['realtime_factor'] for q in rows):5.2f}x  "
              f"{med(q['wall_ms_per_frame'] for q in rows):.2f} ms wall, CPU {med(sum(x.values()) for x in c):.2f} ms a frame "
              f"({', '.join(f'{k} {med(x[k] for x in c):.2f}' for k in c[0])})")
    print(f"  results identical in both versions: {r['identical_results']}")


def spin() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", action="append", help="world name in configs/worlds (repeatable)")
    ap.add_argument("--state", default="mocap", choices=("mocap", "vo"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=2, help="runs of each kind; the best is reported")
    ap.add_argument("--busy", action="store_true", help="keep one core busy with a spinning process")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--baseline", metavar="REV", default=None,
                    help="instead: this tree's process pipeline against REV's, interleaved (e.g. main)")
    args = ap.parse_args()
    worlds = args.world or ["paper_textured", "paper_plain_strip"]
    base_root = None
    if args.baseline:
        try:
            base_root = extract_revision(args.baseline)
        except subprocess.CalledProcessError:
            print(f"bench_sim: --baseline: not a git revision here: {args.baseline!r}", file=sys.stderr)
            return 2
    busy = spin() if args.busy else None
    try:
        if base_root is not None:
            out = [versus(w, args.state, args.seed, max(1, args.repeat), args.baseline, base_root)
                   for w in worlds]
        else:
            out = [bench(w, args.state, args.seed, max(1, args.repeat)) for w in worlds]
    finally:
        if base_root is not None:
            shutil.rmtree(base_root, ignore_errors=True)
        if busy is not None:
            busy.terminate()
            busy.wait(timeout=5)
    head = (f"{time.strftime('%Y-%m-%d %H:%M')}, {machine()}, "
            f"{'one core kept busy' if args.busy else 'no extra load'}")
    if args.json:
        print(json.dumps({"when": head, "worlds": out}, indent=2))
        return 0
    print(head)
    if base_root is not None:
        for r in out:
            print_versus(r)
        return 0
    for r in out:
        b = r["best"]
        p, o, nv = b["pipelined"], b["one_thread"], b["naive"]
        print(f"{r['world']} ({r['state']}, seed {r['seed']}), best of {r['repeat']}, load {r['load_1min']}:")
        for key, label in (("processes", "processes "), ("threads", "threads   "), ("one_thread", "one thread")):
            q = b[key]
            print(f"  {label}  {q['realtime_factor']:5.2f}x real time  ({q['frames']} frames, {q['sim_time_s']:.1f} s "
                  f"in {q['wall_time_s']:.2f} s; {q['wall_ms_per_frame']:.2f} ms wall, {q['cpu_ms_per_frame']:.2f} ms CPU "
                  f"a frame; ran {q['mode']})")
        c = b["processes"]["cpu_ms_per_frame_by_process"]
        if {"parent", "render", "frontend"} <= set(c):
            print(f"  processes, CPU a frame [ms]: parent (physics, devices, loop) {c['parent']:.2f}, render child "
                  f"(render, noise, link, detection) {c['render']:.2f}, front-end child (LK, RANSAC) {c['frontend']:.2f}")
        print(f"  pipelined = sim.pipeline {r['default_mode']}: {p['realtime_factor']:.2f}x; results identical in "
              f"every mode: {r['identical_results']}")
        print(f"  naive loop  {nv['realtime_factor']:5.2f}x real time  ({nv['frames']} frames, "
              f"{nv['wall_ms_per_frame']:.2f} ms a frame: render {nv['per_frame_ms']['render']:.2f}, bare front end {nv['per_frame_ms']['bare_frontend']:.2f}, APF {nv['per_frame_ms']['apf']:.2f})")
        print(f"  pipelined / naive: {r['pipelined_vs_naive']:.2f}x")
        f = o["per_frame_ms"]
        print(f"  one thread per frame [ms]: total {f['total_mean']:.2f} = front end {f['frontend_mean']:.2f} "
              f"(detect {f['frontend_detect_median']:.2f}, LK {f['frontend_track_median']:.2f}, RANSAC "
              f"{f['frontend_ransac_median']:.2f} medians) + rest of loop step {f['loop_minus_frontend_mean']:.2f} "
              f"+ render {f['render_mean']:.2f} + physics/devices {f['physics_devices_mean']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
