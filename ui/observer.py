"""The viewer as a loop observer: `make_observer` builds a `VizObserver` (or a `NullObserver`).

The loop hands each `LoopRecord` to `observe()`, which only appends it to a bounded queue (the
oldest record is dropped when full, and counted). A worker thread runs a `RerunLogger` on an
explicit `rr.RecordingStream`; a dead or absent viewer can only slow that thread, never the loop.
Sinks are chosen by `ui/sinks.py` (see there for what each mode does and why), the layout by
`ui/blueprint.py`. Holds the thread, the queue and the composition; what is logged and how is
`ui/rerun_logger.py`.
"""
from __future__ import annotations

import collections
import os
import sys
import threading
import time
from pathlib import Path
from typing import Callable

import rerun as rr

from groundstation.camera_model import CameraModel
from groundstation.records import LoopRecord
from ui.blueprint import default_blueprint
from ui.overlays import arena_bounds
from ui.rerun_logger import RerunLogger, VizParams
from ui.sinks import SinkParams, open_sinks, start_web_viewer, stop_process


class NullObserver:
    """Visualisation off: observe() does nothing."""

    def __init__(self, messages: list[str] | None = None):
        self.messages = messages or []

    def observe(self, rec: LoopRecord) -> None:
        pass

    def close(self) -> None:
        pass

    def stats(self) -> dict:
        return {"received": 0, "logged": 0, "dropped": 0, "errors": 0}


class VizObserver:
    """Bounded queue + worker thread around a `RerunLogger`. observe() never blocks: when the
    queue is full the oldest record is dropped (and counted) to make room for the newest.

    The worker first lowers its own priority by `nice` (Linux: per thread), then calls
    `make_stream()`, so the threads Rerun starts for the stream inherit the lower priority too:
    on a busy machine the control loop wins the CPU and the viewer is what falls behind.

    `lossless=True` is for loops in simulated time only (the batch simulator has no deadline):
    observe() then waits for room, at most `close_timeout_s`, so a recording keeps every frame.

    `group_s` > 0: the worker lets the records of up to `group_s` (or half a queue) gather, logs
    them in a row, then has the logger send their rows, one chunk per entity (`send_rows`). A
    worker woken for every frame finds its code and data evicted from the caches by the 33 ms
    in between and pays for that at each frame (issue 14, measured: 2.4-2.6 ms of CPU a record
    paced at 30 Hz against 1.6 ms back to back); in a row the later ones find them warm, and a
    group's rows cost a few calls instead of a frame's worth each. Every record is still logged,
    in order; the view gets a group when it is done, at most `group_s` after its first frame,
    as Rerun's batcher, which the chunks pass straight through, did on its 0.2 s tick before. A
    stuck worker still holds at most one record: the rest stay in the queue, where the oldest
    are dropped."""

    def __init__(self, make_stream: Callable[[], object], logger: RerunLogger, *, queue_size: int,
                 close_timeout_s: float, messages: list[str] | None = None, viewer_process=None,
                 web_process=None, name: str = "viz", lossless: bool = False, nice: int = 0,
                 group_s: float = 0.0):
        self.lossless = lossless
        self.nice = nice
        self.group_s = float(group_s)
        self._group_max = max(1, queue_size // 2)     # a lossless producer never waits on a group
        self._first_t = 0.0                 # when the oldest queued record arrived (monotonic)
        self._draining = False              # the worker is logging a group: no hold in between
        if self.group_s > 0 and hasattr(logger, "hold_records"):
            logger.hold_records = self._group_max   # a group's rows go out together (`send_rows`)
        self._make_stream = make_stream
        self.stream = None
        self.logger = logger
        self.messages = messages or []
        self.viewer_process = viewer_process
        self.web_process = web_process
        self.close_timeout_s = close_timeout_s
        self._q: collections.deque = collections.deque(maxlen=queue_size)
        self._cv = threading.Condition()
        self._stop = False
        self._closed = False
        self.received = self.logged = self.dropped = self.errors = 0
        self.worker_cpu_s = 0.0
        self._first_error: str | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def observe(self, rec: LoopRecord) -> None:
        with self._cv:
            if self._closed:
                return
            self.received += 1
            if self.lossless and len(self._q) == self._q.maxlen:
                deadline = time.monotonic() + self.close_timeout_s
                while len(self._q) == self._q.maxlen and self._thread.is_alive():
                    left = deadline - time.monotonic()
                    if left <= 0 or not self._cv.wait(left):
                        break
            if len(self._q) == self._q.maxlen:
                self.dropped += 1           # deque(maxlen) discards the oldest on append
            elif not self._q:
                self._first_t = time.monotonic()
            self._q.append(rec)
            # Wake the worker when its wait ends: the first record of a group, a full group
            # (each notify of a waiting worker is a wake-up: once a group, not once a record).
            if self.group_s <= 0 or len(self._q) == 1 or len(self._q) >= self._group_max:
                self._cv.notify_all()

    def _run(self) -> None:
        if self.nice > 0 and not self.lossless:     # simulated time has no deadline to protect
            try:
                tid = threading.get_native_id()
                os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + self.nice))
            except (AttributeError, OSError):
                pass                      # not Linux, or not allowed: run at the loop's priority
        try:
            self.stream = self._make_stream()
            self.logger.rec = self.stream
            self.logger.log_static()
        except Exception as exc:  # a viz failure must never reach the loop
            self._note_error(exc)
        while True:
            with self._cv:
                while not self._q and not self._stop:
                    self._cv.wait(0.5)
                if not self._q:
                    break
                if self.group_s > 0 and not self._draining:      # let a group gather
                    deadline = self._first_t + self.group_s
                    while not self._stop and len(self._q) < self._group_max:
                        left = deadline - time.monotonic()
                        if left <= 0:
                            break
                        self._cv.wait(left)
                rec = self._q.popleft()
                self._draining = bool(self._q)   # the rest of the group follows at once
                self.logger.dropped = self.dropped
                self._cv.notify_all()            # room for a lossless producer
            if self.stream is None:
                continue                  # no stream could be made: records are discarded
            c0 = time.thread_time()
            try:
                self.logger.log(rec)
                self.logged += 1
            except Exception as exc:
                self._note_error(exc)
            if self.group_s > 0 and not self._draining and hasattr(self.logger, "send_rows"):
                try:
                    self.logger.send_rows()      # the group is done: its rows go out now
                except Exception as exc:
                    self._note_error(exc)
            self.worker_cpu_s += time.thread_time() - c0
        if self.stream is None:
            return
        try:
            self.logger.finish()
            if self.dropped:
                self.logger.log_message(f"viz dropped {self.dropped} of {self.received} records", "WARN")
            self.stream.flush(timeout_sec=self.close_timeout_s)
            self.stream.disconnect()      # writes the .rrd footer
        except Exception as exc:
            self._note_error(exc)

    def _note_error(self, exc: Exception) -> None:
        self.errors += 1
        if self._first_error is None:
            self._first_error = f"{exc.__class__.__name__}: {exc}"
            print(f"viz: logging failed ({self._first_error}); the loop is unaffected", file=sys.stderr)

    def close(self) -> None:
        """Drain what is queued (at most `queue_size` records), flush, finalise the file."""
        with self._cv:
            if self._closed:
                return
            self._closed = True
            self._stop = True
            self._cv.notify_all()
        self._thread.join(self.close_timeout_s)
        if self._thread.is_alive():
            print(f"viz: worker still busy after {self.close_timeout_s:.1f} s; the recording may be "
                  f"incomplete", file=sys.stderr)
        if self.dropped:
            print(f"viz: dropped {self.dropped} of {self.received} records (viewer behind; queue "
                  f"viz.queue_size = {self._q.maxlen})", file=sys.stderr)
        stop_process(self.web_process)

    def stats(self) -> dict:
        return {"received": self.received, "logged": self.logged, "dropped": self.dropped,
                "errors": self.errors,
                "worker_cpu_ms_per_record": 1e3 * self.worker_cpu_s / self.logged if self.logged else float("nan")}


def resolve_viewer_mode(cli_value: str | None, cfg: dict, command_default: str) -> str:
    """--viewer if given, else `viz.viewer` unless it is `default`, else the command's default
    (`none` for sim, `serve` for fly and replay)."""
    if cli_value:
        return cli_value
    v = cfg.get("viz", {}).get("viewer", "default")
    return command_default if v == "default" else v


def make_observer(mode: str, rrd_path: str | Path | None, *, cfg: dict, camera: CameraModel,
                  floor_image=None, floor_resolution_m=None, floor_origin_m=None, waypoints_xy_m=None,
                  app_id: str = "groundstation", lossless: bool = False):
    """A `StepObserver` logging to Rerun per `mode` (none | serve | connect | spawn), teeing to
    `rrd_path` when given. With nothing to log to it is a no-op (never an unbounded buffer).
    What was decided is printed as one line each on stderr.

    floor_image: top-down HxW (or HxWx3 BGR) uint8 picture, ROS map_server convention (row 0 =
    north, +y), `floor_resolution_m` [m/px], `floor_origin_m` = world x, y of the lower-left
    pixel [m]. `lossless`: simulated time only (see `VizObserver`)."""
    sink_params = SinkParams.from_config(cfg)
    plan = open_sinks(mode, rrd_path, sink_params)
    if not plan.sinks:
        for line in plan.messages:
            print(line, file=sys.stderr)
        return NullObserver(plan.messages)
    params = VizParams.from_config(cfg)
    lo, hi = arena_bounds(floor_image, floor_resolution_m, floor_origin_m, waypoints_xy_m)
    blueprint = default_blueprint(lo, hi)

    def make_stream():
        stream = rr.RecordingStream(app_id)
        stream.set_sinks(*plan.sinks, default_blueprint=blueprint)
        return stream

    start_web_viewer(plan, sink_params)
    for line in plan.messages:
        print(line, file=sys.stderr)
    logger = RerunLogger(None, params, camera, floor_image=floor_image,
                         floor_resolution_m=floor_resolution_m, floor_origin_m=floor_origin_m,
                         waypoints_xy_m=waypoints_xy_m)
    return VizObserver(make_stream, logger, queue_size=params.queue_size, close_timeout_s=params.close_timeout_s,
                       messages=plan.messages, viewer_process=plan.viewer_process,
                       web_process=plan.web_process, lossless=lossless, nice=params.worker_nice,
                       group_s=params.group_s)
