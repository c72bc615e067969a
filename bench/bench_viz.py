"""Benchmark of the visualisation: control-step latency with viz on vs off, viz CPU per frame,
queue drops at 30 Hz.

    .venv/bin/python bench/bench_viz.py [--frames 300] [--rate-hz 30] [--repeat 2]
        [--kinds off,file,...] [--baseline REV] [--threads]

The control step is the real front end and navigator on a synthetic textured floor (720x480,
noise 3 grey levels) seen from a camera moving at 0.4 m/s -- the per-frame work of the loop
without the simulator's renderer -- paced at --rate-hz in real time, with `observe()` inside the
timed step. Runs: off (no observer), file (.rrd), serve (the app's gRPC server, no viewer),
serve+client (a viewer stand-in, the bundled `rerun --save`, pulling from the server) and
file+serve (what `fly` does). Printed: median / p90 control-step latency and its change against
off; viz CPU per frame = process CPU minus the CPU of the threads that existed before the
observer (so: the viz worker plus Rerun's own threads, file finalising included); the worker's
own CPU per record; queue drops (worst run). `--threads` splits the viz CPU by thread (the
worker, and Rerun's by the names it gives them: file_writer, tokio-rt-worker, ChunkBatcher...).

`--baseline REV` (a git revision, e.g. `main`) also runs the viewer code of REV (its `ui/` and
`groundstation/apf.py`, loaded from git as a separate package) in the same process, each of its
runs next to the same run of this tree: an A/B on the same machine load. The front end and
navigator are this tree's in both.
"""
from __future__ import annotations

import argparse
import importlib
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from groundstation.camera_model import CameraModel  # noqa: E402
from groundstation.config import load_config  # noqa: E402
from groundstation.interfaces import Pose  # noqa: E402
from groundstation.navigator import Navigator  # noqa: E402
from groundstation.records import LoopRecord  # noqa: E402
from groundstation.vision import FeatureTracker  # noqa: E402


def textured_floor(h_px: int, w_px: int, seed: int) -> np.ndarray:
    """Blurred noise at two scales with a plain band: trackable corners and a feature-poor area."""
    rng = np.random.default_rng(seed)
    fine = cv2.GaussianBlur(rng.normal(0, 1, (h_px, w_px)), (0, 0), 2.0)
    coarse = cv2.GaussianBlur(rng.normal(0, 1, (h_px, w_px)), (0, 0), 9.0)
    img = 128 + 40 * fine / fine.std() + 30 * coarse / coarse.std()
    img[:, w_px // 2: w_px // 2 + 300] = 128 + 0.15 * (img[:, w_px // 2: w_px // 2 + 300] - 128)
    return np.clip(img, 0, 255).astype(np.uint8)


class SyntheticLoop:
    """One control step per call: crop the next frame, front end, navigator, a LoopRecord."""

    def __init__(self, cfg: dict, seed: int = 0, m_per_px: float = 0.004, speed_mps: float = 0.4,
                 rate_hz: float = 30.0):
        self.cfg = cfg
        self.camera = CameraModel.from_config(cfg)
        self.tracker = FeatureTracker.from_config(cfg, self.camera)
        self.nav = Navigator.from_config(cfg, self.camera)
        self.w, self.h = self.camera.width_px, self.camera.height_px
        self.floor = textured_floor(self.h + 400, 4000, seed)
        self.m_per_px, self.speed, self.dt = m_per_px, speed_mps, 1.0 / rate_hz
        self.rng = np.random.default_rng(seed + 1)
        self.k = 0
        self.goal_x_m = (self.floor.shape[1] - self.w) * m_per_px

    def step(self) -> LoopRecord:
        t0 = time.perf_counter()
        k, t_s = self.k, self.k * self.dt
        x_m = self.speed * t_s
        u0 = int(round(x_m / self.m_per_px)) % (self.floor.shape[1] - self.w)
        v0 = 200 + int(round(30 * math.sin(0.05 * k)))
        frame = self.floor[v0:v0 + self.h, u0:u0 + self.w]
        frame = cv2.add(frame, self.rng.normal(0, 3, frame.shape).astype(np.int8), dtype=cv2.CV_8U)
        fe = self.tracker.process(frame, t_s)
        # The camera's image right is body -y; the floor moves left in the image as we fly +x.
        v_goal_body = np.array([self.speed, 0.0])
        nav = self.nav.step(fe.inliers_px, v_goal_body, t_s)
        pose = Pose(t_s, np.array([x_m, 0.03 * v0, 1.0]))
        rec = LoopRecord(
            frame_index=k, t_s=t_s, image=frame, frontend=fe, nav=nav, pose_est=pose, pose_true=pose,
            waypoint_index=0, n_waypoints=1, waypoints_xy_m=np.array([[self.goal_x_m, 0.0]]),
            goal_distance_m=self.goal_x_m - x_m, supervisor_state="FLYING", tracked=fe.n_inliers >= 20,
            health={"frame_hz": 1.0 / self.dt}, step_ms=(time.perf_counter() - t0) * 1e3,
            cmd_body_mps=nav.v_cmd_body_mps)
        self.k += 1
        return rec


def thread_cpu_s(names: dict | None = None) -> dict[int, float]:
    """CPU seconds (user + system) of each live thread of this process, from /proc; `names`
    (given) gets each thread's name (Rerun names its threads; Python's show as `python`)."""
    tck = os.sysconf("SC_CLK_TCK")
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                st = f.read()
        except OSError:
            continue
        fields = st[st.rindex(")") + 2:].split()
        out[int(tid)] = (int(fields[11]) + int(fields[12])) / tck
        if names is not None:
            names[int(tid)] = st[st.index("(") + 1:st.rindex(")")]
    return out


def load_revision(rev: str):
    """`make_observer` of the viewer at git revision `rev`: its ui/*.py and groundstation/apf.py
    written to a temporary package `ui_at_<rev>` (imports of `ui` and `apf` pointed at it)."""
    root = Path(__file__).resolve().parent.parent
    pkg = "ui_at_" + "".join(c if c.isalnum() else "_" for c in rev)
    out = Path(tempfile.mkdtemp(prefix="bench_viz_rev_")) / pkg
    out.mkdir()
    names = subprocess.run(["git", "ls-tree", "--name-only", rev, "ui/"], cwd=root, check=True,
                           capture_output=True, text=True).stdout.split()
    for name in [*names, "groundstation/apf.py"]:
        if not name.endswith(".py"):
            continue
        src = subprocess.run(["git", "show", f"{rev}:{name}"], cwd=root, check=True, capture_output=True,
                             text=True).stdout
        src = (src.replace("from groundstation import apf", f"from {pkg} import apf")
               .replace("from ui import ", f"from {pkg} import ").replace("from ui.", f"from {pkg}."))
        (out / Path(name).name).write_text(src)
    sys.path.insert(0, str(out.parent))
    return importlib.import_module(f"{pkg}.observer").make_observer


def run(mode: str, rrd: str | None, frames: int, rate_hz: float, cfg: dict, seed: int,
        client: bool = False, make_observer=None) -> dict:
    """One paced run. The viz CPU is the process CPU minus that of the threads that existed
    before the observer (the control thread and OpenCV's pool): the viz worker plus Rerun's
    batcher, encoder, file and gRPC threads, until the file is finalised."""
    from ui.sinks import viewer_binary
    if make_observer is None:
        from ui.observer import make_observer

    loop = SyntheticLoop(cfg, seed=seed, rate_hz=rate_hz)
    loop.step()                                        # OpenCV's pool starts before the baseline
    before = thread_cpu_s()
    c0 = time.process_time()
    obs = make_observer(mode, rrd, cfg=cfg, camera=loop.camera) if (mode != "none" or rrd) else None
    proc = None
    if client:                                         # a viewer stand-in pulling from our server
        proc = subprocess.Popen([str(viewer_binary()), "--save", str(Path(tempfile.mkdtemp()) / "client.rrd"),
                                 "--port", "19877",
                                 "--bind", "127.0.0.1", f"rerun+http://127.0.0.1:{cfg['viz']['grpc_port']}/proxy"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    period = 1.0 / rate_hz
    steps_ms, steps_cpu_ms = [], []
    w0 = time.perf_counter()
    next_t = time.perf_counter()
    for _ in range(frames):
        t0, c0_thread = time.perf_counter(), time.thread_time()
        rec = loop.step()
        if obs is not None:
            obs.observe(rec)
        steps_ms.append((time.perf_counter() - t0) * 1e3)
        steps_cpu_ms.append((time.thread_time() - c0_thread) * 1e3)
        next_t += period
        delay = next_t - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    split: dict[str, float] = {}          # the viz's threads alive before the close, CPU by name
    if obs is not None:
        time.sleep(0.3)                   # the last group goes out
        names: dict[int, str] = {}
        live = thread_cpu_s(names)
        worker = getattr(getattr(obs, "_thread", None), "native_id", None)
        for tid, cpu in live.items():
            if tid not in before:
                name = "viz worker" if tid == worker else names.get(tid, "?")
                split[name] = split.get(name, 0.0) + cpu * 1e3 / frames
        obs.close()
    if proc is not None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:       # a viewer that saves slowly: its figures are not ours
            proc.kill()
            proc.wait(timeout=10)
    cpu_total = time.process_time() - c0
    after = thread_cpu_s()
    loop_cpu = sum(after.get(t, v) - v for t, v in before.items())
    stats = obs.stats() if obs is not None else {"dropped": 0, "logged": 0, "worker_cpu_ms_per_record": float("nan")}
    steps_ms = steps_ms[10:]
    return {"median_ms": statistics.median(steps_ms), "p90_ms": float(np.percentile(steps_ms, 90)),
            "step_cpu_ms": statistics.median(steps_cpu_ms[10:]),
            "cpu_ms_per_frame": cpu_total * 1e3 / frames, "viz_cpu_ms": (cpu_total - loop_cpu) * 1e3 / frames,
            "wall_s": time.perf_counter() - w0, "threads": split, **stats}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--rate-hz", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=2, help="runs of each kind, interleaved; medians reported")
    ap.add_argument("--image-scale", type=float, default=None, help="override viz.image_scale")
    ap.add_argument("--rrd-dir", default=None, help="where the .rrd of the file run goes (default: a temp dir)")
    ap.add_argument("--kinds", default="off,file,serve,serve+client,file+serve",
                    help="runs to make, comma-separated (off is always made: the reference)")
    ap.add_argument("--threads", action="store_true", help="also print the viz CPU split by thread")
    ap.add_argument("--baseline", default=None, metavar="REV",
                    help="also run the viewer code of this git revision, interleaved (A/B)")
    args = ap.parse_args(argv)
    cfg = load_config()
    cfg["viz"]["grpc_port"] = 19876                    # away from 9876, where a viewer may be open
    if args.image_scale is not None:
        cfg["viz"]["image_scale"] = args.image_scale
    out_dir = Path(args.rrd_dir or tempfile.mkdtemp(prefix="bench_viz_"))
    rrd = out_dir / "bench_viz.rrd"
    kinds = [("off", "none", None, False), ("file", "none", str(rrd), False),
             ("serve", "serve", None, False), ("serve+client", "serve", None, True),
             ("file+serve", "serve", str(rrd), False)]
    wanted = {"off", *args.kinds.split(",")}
    unknown = wanted - {k[0] for k in kinds}
    if unknown:
        ap.error(f"--kinds: unknown {', '.join(sorted(unknown))}")
    kinds = [k for k in kinds if k[0] in wanted]
    versions = [("", None)]
    if args.baseline:
        try:
            versions.insert(0, (f" @{args.baseline}", load_revision(args.baseline)))
        except subprocess.CalledProcessError as exc:
            ap.error(f"--baseline: not a git revision with ui/ here: {args.baseline!r} "
                     f"({((exc.stderr or '').strip().splitlines() or ['git failed'])[-1]})")
    load0 = os.getloadavg()[0]
    run("none", None, 30, args.rate_hz, cfg, args.seed)        # warm-up (imports, OpenCV)
    results: dict[str, list[dict]] = {}
    for _ in range(args.repeat):
        for name, mode, path, client in kinds:
            for tag, make in versions if name != "off" else versions[-1:]:
                results.setdefault(name + tag, []).append(
                    run(mode, path, args.frames, args.rate_hz, cfg, args.seed, client, make))
    med = {name: {key: statistics.median(r[key] for r in rs) for key in rs[0] if key != "threads"}
           for name, rs in results.items()}
    off = med["off"]
    print(f"viz benchmark: {args.frames} frames at {args.rate_hz:g} Hz, 720x480 grey, real front end + "
          f"navigator; median of {args.repeat} interleaved runs each; image_scale {cfg['viz']['image_scale']:g}, "
          f"JPEG q{cfg['viz']['jpeg_quality']}, field {cfg['viz']['field_cols']}x{cfg['viz']['field_rows']}")
    print(f"load average (1 min): {load0:.2f} at the start, {os.getloadavg()[0]:.2f} at the end; "
          f"OpenCV threads {cv2.getNumThreads()}")
    print(f"{'run':19} {'step median':>11} {'p90':>8} {'vs off':>7} {'step CPU':>9} {'viz CPU/frame':>13} "
          f"{'worker CPU':>10} {'dropped':>7} {'logged':>6}")
    for name, r in med.items():
        extra = 100.0 * (r["median_ms"] / off["median_ms"] - 1.0)
        viz_cpu = r["viz_cpu_ms"] if name != "off" else 0.0
        print(f"{name:19} {r['median_ms']:9.2f}ms {r['p90_ms']:6.2f}ms {extra:+6.1f}% "
              f"{r['step_cpu_ms']:7.2f}ms {viz_cpu:11.2f}ms "
              f"{r['worker_cpu_ms_per_record']:8.2f}ms {int(max(x['dropped'] for x in results[name])):7d} "
              f"{int(r['logged']):6d}")
    if args.threads:
        print("viz CPU/frame by thread (alive before the close; the file's finishing is not in it), medians:")
        for name, rs in results.items():
            if name == "off":
                continue
            keys = sorted({k for r in rs for k in r["threads"]})
            split = {k: statistics.median(r["threads"].get(k, 0.0) for r in rs) for k in keys}
            print(f"  {name:19} " + ", ".join(f"{k} {v:.2f}" for k, v in sorted(split.items(), key=lambda kv: -kv[1])
                                              if v >= 0.005))
    size = f", {rrd.stat().st_size / 1024 / args.frames:.0f} KiB a frame" if rrd.exists() else ""
    print(f"(dropped: worst run; rrd: {rrd}{size})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
