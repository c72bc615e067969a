"""`groundstation bench`: per-stage latency of the front end, of the bare OpenCV calls of the
paper's pipeline, and of the navigator.

Each frame (the built-in synthetic sequence, or `--video FILE`, decoded one at a time; decoding
is not timed) goes through FeatureTracker.process and Navigator.step with a fixed forward goal
velocity, and through the paper's pipeline written as bare OpenCV calls in a plain loop (the
`max_features` strongest Shi-Tomasi corners of the whole frame with one goodFeaturesToTrack,
pyramidal LK, RANSAC with the configured model: no grid, no floor, no undistortion, no
bookkeeping). Both run on the same frame one after the other, in turn first, so both see the
same machine load and caches; the ratio of their medians is the figure. The CPU time of each
(all threads of the process, OpenCV's included) is given beside the wall-clock time: on a
shared machine it is the steadier of the two, and it is what the overlap does not save.

Both pipelines run with the same OpenCV thread setting (`--cv-threads`, default OpenCV's own
pool, printed in the header): the bare calls get OpenCV's pool exactly when the front end does
(LK is the call that uses it). With `frontend.overlap` (`--overlap auto|always|never` overrides
it) the front end detects on its worker thread while it tracks: its `detect` row is the
detection's own time (the response on the worker, the selection from it on the calling thread),
`detect_wait` how long the tracking thread waited for the worker, and `total` the wall time of
the call (less than the sum of the rows); `other` is the calling thread's bookkeeping. Unless
the overlap is `never`, the same front end with `never` runs interleaved as a third pipeline
(an A/B in one run): its total and CPU time, and whether it gave the very inliers of every
frame, are printed below the table.

Before measuring, the C allocator is told to keep freed memory for reuse (`keep_freed_memory`):
OpenCV allocates megabytes of temporaries per call, and whether glibc hands them back to the
system (and the next call page-faults them in again) depends on the process's history: measured
on this 2-core VM, the front end took ~1200 page faults a frame (~1-2 ms) in a process that had
decoded a video, none in one that had built the synthetic floor. With it both pipelines are
timed for their work alone, whatever ran before.

Memory does not grow with --frames: frames are made or decoded one at a time, and the per-frame
times go into bounded reservoirs (`Reservoir`: exact below `RESERVOIR_SIZE` samples, a seeded
uniform sample beyond, from which the median and p99 are read).
"""
from __future__ import annotations

import ctypes
import dataclasses
import json
import os
import random
import sys
import time

import numpy as np

import cv2

from groundstation import apf
from drivers.camera_info import camera_model_from_config
from groundstation.cli import UsageError
from groundstation.config import load_config
from groundstation.navigator import Navigator
from groundstation.vision import OVERLAP_MODES, FeatureTracker, FrontendParams

NAME = "bench"
HELP = "benchmark the front end and the potential field on a video or a built-in synthetic sequence"

MAX_FRAMES = 100_000                # ~an hour of video at 30 Hz; the bench takes ~20 ms a frame
RESERVOIR_SIZE = 10_000
FRONTEND_STAGES = ("detect", "track", "ransac", "undistort", "detect_wait", "other", "total", "cpu")
OWN_STAGES = ("track", "ransac", "undistort")    # on the calling thread whatever the overlap
BARE_STAGES = ("detect", "track", "ransac", "other", "total", "cpu")


def keep_freed_memory() -> bool:
    """glibc: serve allocations up to 32 MB from the heap and trim it only beyond 1 GB free
    (mallopt M_MMAP_THRESHOLD, M_TRIM_THRESHOLD), so freed temporaries are reused without faults.
    False where that is not available (not Linux/glibc): figures then include the faults."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        return bool(libc.mallopt(-3, 32 << 20)) and bool(libc.mallopt(-1, 1 << 30))
    except (OSError, AttributeError):
        return False


def add_arguments(p) -> None:
    p.add_argument("--video", help="video file read with OpenCV (default: built-in synthetic sequence)")
    p.add_argument("--frames", default="300", metavar="N",
                   help=f"frames to process, 2 to {MAX_FRAMES} (default 300)")
    p.add_argument("--config", help="YAML configuration merged over configs/default.yaml")
    p.add_argument("--overlap", choices=OVERLAP_MODES,
                   help="frontend.overlap: detect on a worker thread while tracking (default: the configuration's)")
    p.add_argument("--cv-threads", metavar="N",
                   help="cv2.setNumThreads(N) for both pipelines, 1 to 64 (default: OpenCV's own pool)")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")


def parse_cv_threads(text: str | None) -> int | None:
    """--cv-threads: a whole number 1..64, else one UsageError line."""
    if text is None:
        return None
    try:
        n = int(str(text).strip(), 10)
    except ValueError:
        n = None
    if n is None or not 1 <= n <= 64:
        raise UsageError(f"--cv-threads: expected a whole number from 1 to 64, got {str(text)[:40]!r}")
    return n


def parse_frames(text: str) -> int:
    """--frames: a whole number 2..MAX_FRAMES, else one UsageError line."""
    try:
        n = int(str(text).strip(), 10)
    except ValueError:
        n = None
    if n is None or not 2 <= n <= MAX_FRAMES:
        raise UsageError(f"--frames: expected a whole number from 2 to {MAX_FRAMES}, got {str(text)[:40]!r}")
    return n


class Reservoir:
    """Count, mean, min and max of a stream, and a bounded uniform sample for percentiles
    (Vitter's algorithm R, seeded: the same stream gives the same figures)."""

    def __init__(self, size: int = RESERVOIR_SIZE, seed: int = 0):
        self.size = size
        self.n = 0
        self.total = 0.0
        self.lo = float("inf")
        self.hi = float("-inf")
        self.sample: list[float] = []
        self._rng = random.Random(seed)

    def add(self, x: float) -> None:
        self.n += 1
        self.total += x
        self.lo = min(self.lo, x)
        self.hi = max(self.hi, x)
        if len(self.sample) < self.size:
            self.sample.append(x)
        else:
            j = self._rng.randrange(self.n)
            if j < self.size:
                self.sample[j] = x

    def median(self) -> float:
        return float(np.median(self.sample)) if self.sample else float("nan")

    def stats(self) -> dict:
        if not self.sample:
            return {"median": 0.0, "p99": 0.0, "mean": 0.0}
        a = np.asarray(self.sample)
        return {"median": round(float(np.median(a)), 4), "p99": round(float(np.percentile(a, 99)), 4),
                "mean": round(self.total / self.n, 4)}


class BarePaperPipeline:
    """The paper's per-frame calls, bare: goodFeaturesToTrack (the whole frame), LK, RANSAC."""

    def __init__(self, params: FrontendParams):
        self.cv2 = cv2
        self.p = params
        self.crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        self.prev = None
        self.prev_pts = None

    def step(self, gray: np.ndarray) -> dict:
        cv2, p = self.cv2, self.p
        clock = time.perf_counter
        ms = {"track": 0.0, "ransac": 0.0}
        t_start = clock()
        if self.prev is not None and self.prev_pts is not None and len(self.prev_pts):
            t0 = clock()
            nxt, st, _ = cv2.calcOpticalFlowPyrLK(self.prev, gray, self.prev_pts, None,
                                                  winSize=(p.lk_window_px, p.lk_window_px),
                                                  maxLevel=p.lk_levels, criteria=self.crit)
            ms["track"] = (clock() - t0) * 1e3
            ok = st.ravel() == 1
            a, b = self.prev_pts[ok], nxt[ok]
            if len(a) >= 8:
                t0 = clock()
                if p.ransac_model == "fundamental":
                    cv2.findFundamentalMat(a, b, cv2.FM_RANSAC, p.ransac_threshold_px, p.ransac_confidence)
                else:
                    cv2.findHomography(a, b, cv2.RANSAC, p.ransac_threshold_px, confidence=p.ransac_confidence)
                ms["ransac"] = (clock() - t0) * 1e3
        t0 = clock()
        self.prev_pts = cv2.goodFeaturesToTrack(gray, p.max_features, p.quality_level, p.min_distance_px,
                                                blockSize=p.block_size)
        t_end = clock()
        self.prev = gray
        ms["detect"] = (t_end - t0) * 1e3
        ms["total"] = (t_end - t_start) * 1e3
        ms["other"] = ms["total"] - ms["detect"] - ms["track"] - ms["ransac"]
        return ms


def _cpu_timed(step, gray) -> dict:
    c0 = time.process_time()
    ms = step(gray)
    ms["cpu"] = (time.process_time() - c0) * 1e3
    return ms


def _frames(args, n: int, width_px: int, height_px: int):
    if not args.video:
        from drivers.synthetic import synthetic_sequence
        return "built-in synthetic sequence", synthetic_sequence(n, width_px, height_px)
    from drivers.video import iter_video_gray
    try:
        return args.video, iter_video_gray(args.video, n)
    except (FileNotFoundError, ValueError) as exc:
        raise UsageError(str(exc)) from None


def _frontend_split(t: dict, cpu_ms: float) -> dict:
    """The front end's stages of one frame, with `other` (the calling thread's bookkeeping):
    total = own stages + detect (in turn), or + detect_wait + select (the part of the detection
    done on the calling thread) with the overlap."""
    waited = t["detect_wait"] + t.get("select", 0.0) if "detect_wait" in t else t.get("detect", 0.0)
    other = t["total"] - sum(t.get(s, 0.0) for s in OWN_STAGES) - waited
    return {**t, "detect_wait": t.get("detect_wait", 0.0), "other": other, "cpu": cpu_ms}


def _same_result(a, b) -> bool:
    return (np.array_equal(a.inliers_px, b.inliers_px) and np.array_equal(a.prev_inliers_px, b.prev_inliers_px)
            and np.array_equal(a.outliers_px, b.outliers_px) and a.n_detected == b.n_detected
            and a.n_tracked == b.n_tracked)


def run_bench(cfg: dict, frames, source: str = "") -> dict:
    """Run both pipelines over `frames` (an iterable of (t_s, gray)); figures as a dict. With
    `frontend.overlap`, the front end without it runs as a third pipeline, interleaved."""
    tracker = nav = camera = bare = seq = None
    fe = {k: Reservoir() for k in FRONTEND_STAGES}
    bp = {k: Reservoir() for k in BARE_STAGES}
    sq = {k: Reservoir() for k in ("total", "cpu")}
    apf_ms, step_ms, inliers = Reservoir(), Reservoir(), Reservoir()
    v_goal = np.array([0.4, 0.0])
    n_frames, inliers_min, busy_s, differing, overlapped = 0, None, 0.0, 0, 0
    try:
        for k, (t_s, gray) in enumerate(frames):
            if tracker is None:
                h, w = gray.shape[:2]
                camera = camera_model_from_config(cfg).scaled(w, h)
                tracker = FeatureTracker.from_config(cfg, camera)
                nav = Navigator.from_config(cfg, camera)
                bare = BarePaperPipeline(tracker.params)
                if tracker.params.overlap != "never":
                    seq = FeatureTracker(dataclasses.replace(tracker.params, overlap="never"), camera)
            res: dict = {}

            def ours():
                c0 = time.process_time()            # all threads of the process: OpenCV's and ours
                t0 = time.perf_counter()
                res["fr"] = tracker.process(gray, t_s)
                t1 = time.perf_counter()
                res["cpu"] = (time.process_time() - c0) * 1e3
                nav.step(res["fr"].inliers_px, v_goal, t_s)
                t2 = time.perf_counter()
                res["apf"], res["step"] = (t2 - t1) * 1e3, (t2 - t0) * 1e3

            def sequential():
                c0 = time.process_time()
                res["seq"] = seq.process(gray, t_s)
                res["seq_cpu"] = (time.process_time() - c0) * 1e3

            def paper():
                res["bare"] = _cpu_timed(bare.step, gray)

            order = [ours, paper] + ([sequential] if seq is not None else [])
            shift = k % len(order)                  # each pipeline in turn first
            for run_one in order[shift:] + order[:shift]:
                run_one()
            fr, b = res["fr"], res["bare"]
            n_frames += 1
            busy_s += res["step"] / 1e3
            if seq is not None and not _same_result(fr, res["seq"]):
                differing += 1
            if k == 0:                                  # the first frame detects only
                continue
            overlapped += "detect_wait" in fr.times_ms
            t = _frontend_split(fr.times_ms, res["cpu"])
            for s in FRONTEND_STAGES:
                fe[s].add(t.get(s, 0.0))
            for s in BARE_STAGES:
                bp[s].add(b[s])
            if seq is not None:
                sq["total"].add(res["seq"].times_ms["total"])
                sq["cpu"].add(res["seq_cpu"])
            apf_ms.add(res["apf"])
            step_ms.add(res["step"])
            inliers.add(fr.n_inliers)
            inliers_min = fr.n_inliers if inliers_min is None else min(inliers_min, fr.n_inliers)
    finally:
        for t in (tracker, seq):
            if t is not None:
                t.close()
    if n_frames < 2:
        raise UsageError(f"{source or 'input'}: expected at least 2 frames, got {n_frames}")
    h, w = gray.shape[:2]
    # APF alone and the field map on 100 seeded features.
    rng = np.random.default_rng(0)
    pts = rng.uniform([0, 0], [w, h], (100, 2))
    g_img = camera.body_to_image_dir(v_goal)
    p = nav.params
    c = camera.principal_point_px
    grid = apf.image_grid(w, h, 40, 30)
    t_apf, t_map = Reservoir(), Reservoir()
    for _ in range(200):
        t0 = time.perf_counter()
        v_f, _ = apf.feature_velocity(pts, g_img, c, p.theta_cs_hat_rad, p.r_px, p.s_px)
        apf.blend(g_img, v_f, p.lam)
        t1 = time.perf_counter()
        apf.field_map(pts, g_img, grid, p.theta_cs_hat_rad, p.r_px, p.s_px)
        t2 = time.perf_counter()
        t_apf.add((t1 - t0) * 1e3)
        t_map.add((t2 - t1) * 1e3)
    ratio = fe["total"].median() / max(bp["total"].median(), 1e-9)
    cpu_ratio = fe["cpu"].total / max(bp["cpu"].total, 1e-9)
    return {
        "frames": n_frames,
        "source": source,
        "size_px": [w, h],
        "selection": cfg["frontend"]["selection"],
        "ransac_model": cfg["frontend"]["ransac_model"],
        "inliers": {"median": inliers.median(), "min": int(inliers_min or 0)},
        "vision_ms": fe["total"].stats(),
        "frontend_stages_ms": {s: fe[s].stats() for s in FRONTEND_STAGES},
        "bare_stages_ms": {s: bp[s].stats() for s in BARE_STAGES},
        "frontend_vs_bare": round(float(ratio), 3),
        "frontend_vs_bare_cpu": round(float(cpu_ratio), 3),
        "overlap": tracker.params.overlap,
        "overlapped_frames": overlapped,
        "cv_threads": cv2.getNumThreads(),
        "sequential_frontend_ms": None if seq is None else {s: sq[s].stats() for s in sq},
        "sequential_vs_bare": None if seq is None else round(sq["total"].median() / max(bp["total"].median(), 1e-9), 3),
        "sequential_vs_bare_cpu": None if seq is None else round(sq["cpu"].total / max(bp["cpu"].total, 1e-9), 3),
        "sequential_frames_differing": None if seq is None else differing,
        "apf_ms": apf_ms.stats(),
        "step_ms": step_ms.stats(),
        "apf_100_features_ms": t_apf.stats(),
        "field_map_40x30_ms": t_map.stats(),
        "fps": round(n_frames / max(busy_s, 1e-9), 1),
        "load_1min": round(os.getloadavg()[0], 2),
    }


LABELS = {"detect": "detect", "track": "track (LK)", "ransac": "RANSAC", "undistort": "undistort",
          "detect_wait": "waiting for the detection", "other": "other", "total": "total", "cpu": "CPU time, all threads"}


def _print_human(r: dict) -> None:
    print(f"groundstation bench: {r['frames']} frames {r['size_px'][0]}x{r['size_px'][1]} ({r['source']}), "
          f"selection {r['selection']}, RANSAC {r['ransac_model']}, "
          f"median inliers {r['inliers']['median']:.0f}, load {r['load_1min']}, allocator {r.get('allocator', 'default')}")
    print(f"OpenCV threads {r['cv_threads']} for both pipelines; front end overlap {r['overlap']}: "
          f"{r['overlapped_frames']} of {r['frames'] - 1} frames detected on the worker while tracking "
          f"(there the total is less than the sum of the rows)")
    fe, bp = r["frontend_stages_ms"], r["bare_stages_ms"]
    print(f"{'per frame, median / p99 ms':26s} {'front end':>17s} {'bare paper calls':>17s} {'ratio':>7s}")
    for s in FRONTEND_STAGES:
        b = bp.get(s)
        bare = f"{b['median']:7.3f} / {b['p99']:7.3f}" if b else f"{'-':>17s}"
        ratio = f"{fe[s]['median'] / b['median']:6.2f}x" if b and b["median"] > 0 else f"{'':7s}"
        print(f"{LABELS[s]:26s} {fe[s]['median']:7.3f} / {fe[s]['p99']:7.3f} {bare} {ratio}")
    print(f"front end / bare OpenCV calls of the paper's pipeline: {r['frontend_vs_bare']:.3f}x "
          f"(CPU time: {r['frontend_vs_bare_cpu']:.3f}x)")
    sq = r.get("sequential_frontend_ms")
    if sq:
        print(f"the same front end without the overlap, interleaved: total {sq['total']['median']:.3f} ms, "
              f"CPU {sq['cpu']['median']:.3f} ms (median); {r['sequential_vs_bare']:.3f}x the bare calls "
              f"(CPU time: {r['sequential_vs_bare_cpu']:.3f}x); frames with other inliers than the overlap's: "
              f"{r['sequential_frames_differing']}")
    rows = [("navigator step (APF)", r["apf_ms"]), ("whole step", r["step_ms"]),
            ("APF alone, 100 features", r["apf_100_features_ms"]),
            ("field map 40x30, 100 features", r["field_map_40x30_ms"])]
    print(f"{'stage':34s} {'median ms':>10s} {'p99 ms':>10s}")
    for name, s in rows:
        print(f"{name:34s} {s['median']:10.3f} {s['p99']:10.3f}")
    print(f"front end + navigator throughput: {r['fps']:.1f} frames/s")


def run(args) -> int:
    n = parse_frames(args.frames)
    threads = parse_cv_threads(args.cv_threads)
    cfg = load_config(args.config)
    if args.overlap:
        cfg["frontend"]["overlap"] = args.overlap
    if threads is not None:
        cv2.setNumThreads(threads)
    kept = keep_freed_memory()
    source, frames = _frames(args, n, cfg["camera"]["width_px"], cfg["camera"]["height_px"])
    result = run_bench(cfg, frames, source)
    result["allocator"] = "keeps freed memory" if kept else "default"
    if args.json:
        print(json.dumps(result))
    else:
        _print_human(result)
    return 0
