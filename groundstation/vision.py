"""Vision front end (paper Sec. V; DESIGN.md "Front end"): detect, track, keep the inliers.

Per frame k: track the corners detected in frame k-1 into k with pyramidal Lucas-Kanade,
classify the tracks with RANSAC (8-point fundamental matrix, the paper's, or a homography,
better posed over a flat floor), then detect the corners that frame k+1 will track (detect
once per frame). The inliers are the positions in frame k of the tracks RANSAC keeps,
undistorted: what the APF sees. Shi-Tomasi's quality level is relative to the strongest
corner, so on a plain noisy floor it returns the full budget of noise corners; an absolute
floor on the corner response (`cv2.cornerMinEigenVal`, what Shi-Tomasi ranks by) removes them.
`selection: grid` spreads the budget over cells so a strongly textured area cannot take all of
it; groundstation/corners.py chooses the corners of every cell from one response pass.

| symbol                       | name here                        | unit, frame                    |
|------------------------------|----------------------------------|--------------------------------|
| corners of frame k           | `FeatureTracker.detect`          | (K, 1, 2) float32 px, distorted |
| tracks k-1 -> k (LK)         | `n_tracked`                      | count                          |
| inliers p_i (RANSAC)         | `FrontendResult.inliers_px`      | (N, 2) px, undistorted, frame k |
| the same in frame k-1        | `FrontendResult.prev_inliers_px` | (N, 2) px, undistorted          |
| N_f                          | `FrontendResult.n_inliers`       | count                          |
| stage times                  | `FrontendResult.times_ms`        | ms: track, undistort, ransac, detect, total (+ detect_wait, select) |

Overlap (`overlap`): detecting frame k's corners needs only frame k, tracking k-1 -> k needs
only frame k-1's corners and frame k, so `process` can hand the corner response of frame k
(`cv2.cornerMinEigenVal`, two thirds of the detection) to one persistent worker thread and
track (LK, undistortion, RANSAC) on the calling thread at the same time, then select the
corners from the response. Both OpenCV calls release the GIL, and the worker runs no Python to
speak of, so with a core to spare the frame costs about the tracking plus the selection in wall
time. It is the same work on two threads (a little more CPU: the hand-off, and two threads
sharing caches), and it only pays when the other core is free: on a machine whose other core is
busy it is slower than doing both in turn. `always` overlaps every frame, `never` none, `auto`
(the default) overlaps while that is the faster: every `_Chooser.PERIOD` frames it runs a few
frames the other way and keeps the way with the lower median wall time. The detections run one
at a time in frame order, so the corners, tracks and inliers are the same whichever way (and
whatever `auto` chose). `close()` stops the worker (it also stops when the tracker is garbage
collected); every wait on it is bounded (`WORKER_TIMEOUT_S`).

This module and groundstation/corners.py are the ones in groundstation/ that use OpenCV's
image functions.
"""
from __future__ import annotations

import queue
import threading
import time
import weakref
from collections import deque
from dataclasses import dataclass, field
from statistics import median
from typing import Callable

import cv2
import numpy as np

from groundstation.camera_model import CameraModel
from groundstation.corners import CornerDetector

MIN_POINTS = {"fundamental": 8, "homography": 4}   # RANSAC models' minimum correspondences
OVERLAP_MODES = ("auto", "always", "never")
WORKER_TIMEOUT_S = 10.0    # ours: a detection takes milliseconds; this long means the worker is stuck


@dataclass(frozen=True)
class FrontendParams:
    max_features: int = 100            # paper
    quality_level: float = 0.01
    min_distance_px: float = 10.0
    block_size: int = 3
    min_eigenvalue: float = 0.005      # absolute floor; 0 = off (paper)
    selection: str = "grid"            # "global" is the paper's
    grid_cols: int = 6
    grid_rows: int = 4
    lk_window_px: int = 21
    lk_levels: int = 3
    lk_max_error: float = 30.0
    ransac_model: str = "fundamental"  # paper
    ransac_threshold_px: float = 1.0
    ransac_confidence: float = 0.99
    overlap: str = "auto"              # auto | always | never: detect on a worker while tracking

    @staticmethod
    def from_config(cfg: dict) -> "FrontendParams":
        return FrontendParams(**cfg["frontend"])


@dataclass(frozen=True)
class FrontendResult:
    t_s: float
    inliers_px: np.ndarray          # (N, 2) inliers in this frame, undistorted px
    prev_inliers_px: np.ndarray     # (N, 2) the same features in the previous frame, undistorted
    outliers_px: np.ndarray         # (M, 2) tracked but rejected by RANSAC, undistorted
    n_detected: int                 # corners detected in this frame (tracked into the next one)
    n_tracked: int                  # tracks from the previous frame that LK kept
    times_ms: dict = field(default_factory=dict)   # track, undistort, ransac, detect, total; detect_wait, select (overlap)

    @property
    def n_inliers(self) -> int:
        return int(len(self.inliers_px))


def _empty() -> np.ndarray:
    return np.zeros((0, 2))


class _Job:
    """One call handed to the worker: `fn(*args)`, its result or exception, and when it is done."""
    __slots__ = ("call", "result", "error", "done")

    def __init__(self, fn: Callable, args: tuple):
        self.call: tuple | None = (fn, args)
        self.result = None
        self.error: BaseException | None = None
        self.done = threading.Event()

    def wait(self, timeout_s: float):
        if not self.done.wait(timeout_s):
            raise TimeoutError(f"front end: the detection worker gave no result within {timeout_s:g} s")
        if self.error is not None:
            raise self.error
        return self.result


def _serve(jobs: "queue.SimpleQueue[_Job | None]") -> None:
    """The worker thread: run the jobs in order until None. It holds no reference to the tracker
    between jobs, so a tracker nobody closed is still garbage collected (and then stops it)."""
    while True:
        try:
            job = jobs.get(timeout=1.0)
        except queue.Empty:
            continue
        if job is None:
            return
        fn, args = job.call
        job.call = None
        try:
            job.result = fn(*args)
        except BaseException as exc:        # handed to the waiting caller, raised there
            job.error = exc
        del fn, args
        job.done.set()
        del job


class _Worker:
    """One persistent daemon thread running jobs one at a time, in submission order."""

    def __init__(self, name: str):
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=_serve, args=(self._jobs,), name=name, daemon=True)
        self._thread.start()

    def submit(self, fn: Callable, *args) -> _Job:
        job = _Job(fn, args)
        self._jobs.put(job)
        return job

    def stop(self, timeout_s: float = WORKER_TIMEOUT_S) -> None:
        self._jobs.put(None)
        if self._thread is not threading.current_thread():
            self._thread.join(timeout_s)


class _Chooser:
    """`overlap: auto`: overlap or not, whichever has the lower median wall time per frame over
    its last `PROBE` frames. Overlapping first; every `PERIOD` frames the other way runs for
    `PROBE` frames, then the faster is kept for the next period. Only the latency depends on
    the choice, never a result."""
    PERIOD = 120          # ours: frames between probes (4 s at 30 Hz: follows a load change)
    PROBE = 7             # ours: frames a probe runs the other way (6 %); their median, so a
    #                       frame the scheduler delayed does not decide

    def __init__(self):
        self.times_ms = {True: deque(maxlen=self.PROBE), False: deque(maxlen=self.PROBE)}
        self.current = True
        self.frames = 0

    def overlap(self) -> bool:
        """How the next frame runs."""
        probing = self.frames % self.PERIOD >= self.PERIOD - self.PROBE
        return self.current != probing

    def record(self, overlapped: bool, total_ms: float) -> None:
        """The wall time of a frame that ran `overlapped` (as `overlap()` said)."""
        self.times_ms[overlapped].append(total_ms)
        self.frames += 1
        if self.frames % self.PERIOD == 0 and all(self.times_ms.values()):
            self.current = median(self.times_ms[True]) <= median(self.times_ms[False])


class FeatureTracker:
    """Feed one frame at a time with `process`; `reset()` forgets the previous frame; `close()`
    stops the detection worker (`overlap`; started at the first frame that uses it)."""

    def __init__(self, params: FrontendParams, camera: CameraModel):
        if params.ransac_model not in MIN_POINTS:
            raise ValueError(f"ransac_model: expected fundamental or homography, got {params.ransac_model!r}")
        if params.overlap not in OVERLAP_MODES:
            raise ValueError(f"overlap: expected one of {', '.join(OVERLAP_MODES)}, got {params.overlap!r}")
        self.params = params
        self.camera = camera
        self._lk_criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        self._corners = CornerDetector(params.max_features, params.quality_level, params.min_distance_px,
                                       params.block_size, params.min_eigenvalue, params.selection,
                                       params.grid_rows, params.grid_cols)
        self._prev_gray: np.ndarray | None = None
        self._prev_pts = np.zeros((0, 1, 2), np.float32)
        self._worker: _Worker | None = None
        self._finalizer: weakref.finalize | None = None
        self.chooser = _Chooser() if params.overlap == "auto" else None

    def _start_worker(self) -> _Worker:
        self._worker = _Worker("frontend-detect")
        self._finalizer = weakref.finalize(self, self._worker.stop, 0.0)
        return self._worker

    def close(self) -> None:
        """Stop the detection worker, if any (idempotent; `process` starts a new one if called again)."""
        worker, self._worker = self._worker, None
        if self._finalizer is not None:
            self._finalizer.detach()
            self._finalizer = None
        if worker is not None:
            worker.stop()

    def __enter__(self) -> "FeatureTracker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @staticmethod
    def from_config(cfg: dict, camera: CameraModel) -> "FeatureTracker":
        return FeatureTracker(FrontendParams.from_config(cfg), camera)

    def reset(self) -> None:
        self._prev_gray = None
        self._prev_pts = np.zeros((0, 1, 2), np.float32)
        self._corners.reset()

    def detect(self, gray: np.ndarray, masked_rows: np.ndarray | None = None) -> np.ndarray:
        """Shi-Tomasi corners (K, 1, 2) float32, at most `max_features`, above the absolute floor;
        none in `masked_rows` (optional (H,) bool)."""
        return self._corners.detect(gray, masked_rows)[0]

    def process(self, gray: np.ndarray, t_s: float, masked_rows: np.ndarray | None = None,
                detected: Callable[[], np.ndarray] | None = None) -> FrontendResult:
        """Track the previous frame's corners into `gray`, keep RANSAC inliers, detect anew.
        `masked_rows` (optional (H,) bool, the signal gate's): rows hit by interference; no
        corner is detected there and tracks that land there are dropped. `detected`: a callable
        giving `detect(gray, masked_rows)` of this frame computed elsewhere (the batch simulator
        runs the detection on another thread while this one tracks): the same result. Without
        it and when overlapping (`overlap`), the detection runs on this tracker's worker while it
        tracks.
        `times_ms["detect"]` is the detection's own time wherever it ran; `total` is the wall
        time of the call; with the overlap, `detect_wait` is how long this thread then waited
        for the worker and `select` the part of `detect` it then did itself (`total` is then
        less than the sum of the stages)."""
        p = self.params
        clock = time.perf_counter
        t_start = clock()
        if gray.ndim == 3:
            gray = cv2.cvtColor(gray, cv2.COLOR_BGR2GRAY)
        ms = {"track": 0.0, "undistort": 0.0, "ransac": 0.0}
        job = None
        overlap = p.overlap == "always" or (self.chooser is not None and self.chooser.overlap())
        if detected is None and overlap:
            # The worker computes the corner response (OpenCV alone, the GIL released) while
            # this thread tracks, then this one selects the corners from it: the worker never
            # needs the GIL while this thread runs Python. A subclass's own `detect` runs whole
            # on the worker.
            split = type(self).detect is FeatureTracker.detect
            job = (self._worker or self._start_worker()).submit(
                self._timed, self._corners.response if split else self.detect, gray, masked_rows)
        try:
            inl0, inl1, out1, n_tracked = self._track(gray, masked_rows, ms)
        finally:
            if job is not None:             # never leave the worker detecting behind our back
                t0 = clock()
                out, ms["detect"] = job.wait(WORKER_TIMEOUT_S)
                t1 = clock()
                ms["detect_wait"] = (t1 - t0) * 1e3
        if detected is not None:
            pts, ms["detect"] = self._timed(detected)
        elif job is None:
            pts, ms["detect"] = self._timed(self.detect, gray, masked_rows)
        elif split:
            pts = self._corners.select(out)[0]
            ms["select"] = (clock() - t1) * 1e3
            ms["detect"] += ms["select"]
        else:
            pts = out
        self._prev_pts = pts
        self._prev_gray = gray
        ms["total"] = (clock() - t_start) * 1e3
        if self.chooser is not None and detected is None and ms["track"] > 0:
            self.chooser.record(job is not None, ms["total"])     # frames that did both stages
        return FrontendResult(t_s, inl1, inl0, out1, int(len(pts)), n_tracked, ms)

    @staticmethod
    def _timed(fn: Callable, *args) -> tuple:
        """(fn(*args), its wall time in ms)."""
        t0 = time.perf_counter()
        out = fn(*args)
        return out, (time.perf_counter() - t0) * 1e3

    def _track(self, gray: np.ndarray, masked_rows: np.ndarray | None, ms: dict):
        """LK from the previous frame's corners into `gray`, undistortion, RANSAC: (inliers in the
        previous frame, in this one, outliers in this one, tracks kept); stage times into `ms`."""
        p = self.params
        clock = time.perf_counter
        if self._prev_gray is None or not len(self._prev_pts) or self._prev_gray.shape != gray.shape:
            return _empty(), _empty(), _empty(), 0
        t0 = clock()
        nxt, status, err = cv2.calcOpticalFlowPyrLK(
            self._prev_gray, gray, self._prev_pts, None, winSize=(p.lk_window_px, p.lk_window_px),
            maxLevel=p.lk_levels, criteria=self._lk_criteria)
        ms["track"] = (clock() - t0) * 1e3
        h, w = gray.shape
        n = nxt.reshape(-1, 2)
        ok = ((status.ravel() == 1) & (err.ravel() <= p.lk_max_error)
              & (n[:, 0] >= 0) & (n[:, 0] <= w - 1) & (n[:, 1] >= 0) & (n[:, 1] <= h - 1))
        if masked_rows is not None:
            ok[ok] = ~masked_rows[np.rint(n[ok, 1]).astype(int)]
        n_tracked = int(ok.sum())
        if not n_tracked:
            return _empty(), _empty(), _empty(), 0
        t0 = clock()
        u0 = self.camera.undistort_points(self._prev_pts.reshape(-1, 2)[ok])
        u1 = self.camera.undistort_points(n[ok])
        t1 = clock()
        m = classify_inliers(u0, u1, p.ransac_model, p.ransac_threshold_px, p.ransac_confidence)
        ms["undistort"], ms["ransac"] = (t1 - t0) * 1e3, (clock() - t1) * 1e3
        return u0[m], u1[m], u1[~m], n_tracked


def classify_inliers(p0_px: np.ndarray, p1_px: np.ndarray, model: str, threshold_px: float,
                     confidence: float) -> np.ndarray:
    """RANSAC inlier mask (N,) for correspondences p0 -> p1 under `model`.

    Fewer correspondences than the model's minimum cannot be verified: none is an inlier.
    Note that over a plane the fundamental matrix is degenerate (a 2-parameter family fits the
    plane's points), so it rejects outliers less reliably than the homography does.
    OpenCV's RANSAC already adapts its iteration count to the inlier ratio it finds.
    """
    n = len(p1_px)
    if n < MIN_POINTS[model]:
        return np.zeros(n, bool)
    if model == "fundamental":
        _, mask = cv2.findFundamentalMat(p0_px, p1_px, cv2.FM_RANSAC, threshold_px, confidence)
    else:
        _, mask = cv2.findHomography(p0_px, p1_px, cv2.RANSAC, threshold_px, confidence=confidence)
    if mask is None or len(mask) != n:
        return np.zeros(n, bool)
    return mask.ravel().astype(bool)


def min_eigenvalues_at(gray: np.ndarray, points_px: np.ndarray, block_size: int) -> np.ndarray:
    """`cv2.cornerMinEigenVal(gray, block_size, 3)` evaluated only at `points_px` (K,).

    The patches around the points are stacked into one small image so one OpenCV call serves
    them all; each patch is wide enough that its centre value equals the full-image one.
    """
    pts = np.asarray(points_px).reshape(-1, 2)
    rad = block_size // 2 + 2
    size = 2 * rad + 1
    h, w = gray.shape[:2]
    cu = np.clip(np.rint(pts[:, 0]).astype(int), rad, w - 1 - rad)
    cv = np.clip(np.rint(pts[:, 1]).astype(int), rad, h - 1 - rad)
    off = np.arange(-rad, rad + 1)
    patches = gray[(cv[:, None] + off)[:, :, None], (cu[:, None] + off)[:, None, :]]
    eig = cv2.cornerMinEigenVal(np.ascontiguousarray(patches.reshape(-1, size)), block_size, ksize=3)
    return eig[rad::size, rad].astype(np.float64)
