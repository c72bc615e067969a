"""The batch simulator's process pipeline: render, detection and tracking in child processes,
off the parent's GIL (`sim.pipeline: process`, groundstation/simulate.py).

    parent (this process)          render child                          front-end child
    physics, mocap, the loop  -->  SimCamera._produce (render, noise,  -->  FeatureTracker.process
    plans each capture (seq,       link) into a slot of the frame ring,    (LK, RANSAC) with those
    latency, faults), ships        then the frame's corners                corners, in capture order
    its pose                       (`DetectHook`: tracker.detect)
         ^                                                                        |
         +--- (seq, slot, FrontendResult): the parent copies the image, frees the slot

Why it is exact: a frame is captured (its pose known) ~150 ms (4-5 frames) before it is
delivered, and its front end needs only the frames before it. So the parent plans capture k
(every random draw of the plan stays on its thread, in order), ships the pose to the render
child and flies on. The render child (drivers/sim/render_process.py), a fork of the camera,
draws the noise and link from the camera's generators (their streams continue where the
parent's stood) in capture order, then detects the frame's corners with its copy of the
loop's tracker (detection needs only the frame; that copy sees every frame in order). The
front-end child, a fork of the loop's tracker, tracks the previous frame's corners into each
frame (`process(..., detected=)`: the very result of `process` alone). When the loop steps a
delivered frame, `ProcessTracker.process` hands it that result. The calls and draws are those
of a run on one thread, so the results are bit-identical (tests/test_sim_pipeline.py).
Detection goes with the render because the two children then weigh about the same (measured,
bench/bench_sim.py prints each process's CPU a frame): with two cores the wall time a frame is
bound by the busiest process and by half the sum.

Each capture goes to the render child as soon as it is planned, one a message, and each frame
on down the chain the same way. Holding captures to send several a message was measured
interleaved in one process (paper_textured, medians of 4 runs; 2026-12-15 16:49): on a quiet
machine one a message ran 9.42x real time against 8.79x for two (paper_plain_strip 10.19x
against 9.83x; three and four were worse still, 5.4x and 4.3x at load ~1: they use up the ~4.5
frames of slack between capture and delivery); with the other core busy two did a little
better (6.47x against 6.25x), and on a machine loaded by others (load 3.4-10) two cost 8.6
against 9.5 ms of CPU a frame: every wake-up of a child costs a context switch and cold caches.
One a message is for a machine that runs this simulation (study workers run in line anyway).

Measured and dropped (2026-12-15, interleaved with this layout, medians of 4-5 runs, the machine
loaded by others, load 2.6-4.9, so only differences beyond ~0.3 ms count): the parent rendering
the clean floor into the slot (the render child then 2.75 ms of CPU a frame instead of 3.45, but
the parent +0.9: the same warp costs more beside the loop; wall 5.14 / 4.36 against 5.02 / 4.16
ms); the detection of some frames in the front-end child (2 in 3, 1 in 2, or whenever captures
are waiting in the render child: the same corners, but a detector that skips frames starts from
older provisional thresholds and costs 2.3-2.5 ms instead of 2.25; +0.2-0.3 ms of CPU a frame,
wall 4.28-4.61 against 4.16-4.18); nice +5 / +10 for the front-end child (8.7 / 5.8 against 4.9
ms: others' processes then win); pinning the children to cores (4.1-4.7 against 4.4, noise);
the render child detecting on a second thread of its own while it renders the next capture
(measured on a quiet machine, 16:47, 4 rounds interleaved: 4.12 / 3.73 ms a frame against 3.76 /
3.45 without; +0.1-0.25 ms of CPU in the child).
The children's CPU is their work: messages and copies are ~0.25 ms a frame of the 6.9.
Also measured and dropped (2026-12-15 18:05-19:02, interleaved in one process, paper_textured
unless said; medians of 4-6): the corner selection in the front-end child, the render child
writing the response into a ring of its own (3.91 against 3.41 ms a frame: the render child 2.77
instead of 3.27 ms of CPU, the front end 2.60 instead of 1.89: it reads the response cold, from
the other core); the parent drawing each capture's noise into a ring (3.67 against 3.51;
paper_plain_strip 3.41 against 3.46: the parent +0.3 ms, the child -0.25); SCHED_BATCH for the
children or the parent, nice +2 / +5 for the front end, +2 for the render child (3.40-3.50
against 3.44-3.47: noise).
And on 2026-12-15 20:34-20:55 (paper_plain_strip, interleaved in one process, medians of 6-10,
on a quiet machine), each with the same results: the detection cut in bands of cell rows, the
render child detecting the top rows and the front end the others after its LK, the strongest
100 of both bands kept (the same corners as one detector on 800 frames: a band's response needs
only its rows and two more) - 2 of 4 rows: 3.97 against 3.51 ms a frame, 3 of 4: 3.77 (the
render child 2.54 / 2.89 ms of CPU instead of 3.51, the front end 3.37 / 2.52 instead of 1.82);
the front-end child rendering the clean floor into the slot for the render child (which then
adds the noise and detects): 3.72 against 3.51 (render 2.84 instead of 3.42, front end 2.82
instead of 1.84); the parent rendering it: 3.94 against 3.47 (parent 2.23 instead of 1.38,
render 2.65 instead of 3.51); the render child alone on one core, the parent and front end on
the other: 3.30 / 3.46 / 3.43 against 3.49 / 3.64 / 3.41 (three A/Bs: noise). Spinning 0.3 ms
more a frame costs +0.22 ms of wall time in the render child, +0.07 in the parent, -0.05 in the
front end (noise), yet each move above made the wall time worse: the work costs more CPU where
it lands (cold caches, another wake-up a frame) than it saves where it left, and with two cores
and ~95 % of them busy the wall time follows the sum.

Frames travel through `FrameRing`: anonymous shared memory (`mmap(-1)`, MAP_SHARED) made
before the fork and inherited by the children, so there is no name in /dev/shm to unlink or to
leak, whatever way a process ends; only poses, slot numbers, corners and front-end results go
through pipes. A slot is free again once the parent has copied its image (the record and the
viewer may keep it) and the front end has tracked the next frame (its tracker keeps the previous
frame: it reads it in the slot, uncopied). Copying a 720x480 frame costs ~10-30 us.

Lifetime: children are forked (`fork`: the world, up to ~500 MB, is shared copy-on-write, never
pickled), daemonic, ignore SIGINT (Ctrl-C is the parent's: it stops them), die with the parent
(PR_SET_PDEATHSIG, and they check), and every wait of the parent is bounded: a child that dies
or stops answering gives one `PipelineError` naming it, never a hang. `close()` stops them (stop
message, join with a timeout, then terminate, then kill) on every path, waking as soon as a child
ends or sends. At the end of a run the frames still in flight are dropped (a flag in the ring:
the children skip them on their way to the stop message). They run one OpenCV thread each (set
before the fork: OpenCV's pool cannot be reconfigured in a forked child). Messages go through
`Channel`s (pipes), not multiprocessing Connections: see that class.

Not available (`process_unavailable`): without `fork` (not Linux), in a daemonic process (a
multiprocessing or Dask worker cannot have children); the caller falls back to threads.
"""
from __future__ import annotations

import ctypes
import math
import mmap
import multiprocessing as mp
import multiprocessing.connection as mp_connection
import os
import pickle
import select
import signal
import struct
import time
import traceback
from collections import deque
from typing import Callable

import numpy as np

WAIT_S = 60.0               # ours: a frame takes milliseconds; a minute without one is a hung child
POLL_S = 0.25               # ours: how often a wait checks that the children are alive
REPORT_S = 1.0              # ours: a failing pipeline's wait for the error a child sent on its way out
STOP_S = 5.0                # ours: a child's time to finish after the stop message
DEFAULT_SLOTS = 12          # ours: > the captures in flight (latency 150 ms = ~5 frames), render-ahead, the tracked one
PR_SET_PDEATHSIG = 1        # linux/prctl.h


class PipelineError(RuntimeError):
    """A child of the pipeline died, failed or stopped answering (one line: which and why)."""


def process_unavailable() -> str | None:
    """Why child processes cannot be used here (None: they can)."""
    if "fork" not in mp.get_all_start_methods():
        return "no fork on this platform"
    if mp.current_process().daemon:
        return "in a daemonic worker process"
    return None


class FrameRing:
    """`n_slots` preallocated frames of up to `slot_bytes` each in anonymous shared memory.
    Made before the children are forked (they inherit the mapping); freed with the last process."""

    def __init__(self, n_slots: int, slot_bytes: int):
        self.n_slots, self.slot_bytes = int(n_slots), int(slot_bytes)
        self._mem = mmap.mmap(-1, self.n_slots * self.slot_bytes + 1)  # MAP_SHARED | MAP_ANONYMOUS
        self._flag = np.frombuffer(self._mem, np.uint8, 1, self.n_slots * self.slot_bytes)
        self._free = deque(range(self.n_slots))
        self._views: dict[tuple, np.ndarray] = {}      # (slot, shape) -> its view: made once

    def array(self, slot: int, shape: tuple[int, ...]) -> np.ndarray:
        """The slot's bytes as a uint8 array of `shape` (a view: copy it to keep it)."""
        view = self._views.get((slot, shape))
        if view is None:
            n = math.prod(shape)
            if n > self.slot_bytes:
                raise ValueError(f"frame of {n} bytes does not fit a slot of {self.slot_bytes}")
            view = self._views[(slot, tuple(shape))] = np.frombuffer(
                self._mem, np.uint8, n, slot * self.slot_bytes).reshape(shape)
        return view

    @property
    def dropping(self) -> bool:
        """Set by the parent when the frames still in flight are of no use (an abort): the
        children then skip them on their way to the stop message."""
        return bool(self._flag[0])

    def drop_in_flight(self) -> None:
        self._flag[0] = 1

    def acquire(self) -> int | None:
        return self._free.popleft() if self._free else None

    def release(self, slot: int) -> None:
        self._free.append(slot)

    def close(self) -> None:
        self._views.clear()
        self._flag = None
        try:
            self._mem.close()
        except BufferError:         # a view still exported: the mapping goes with the process
            pass


class Channel:
    """One direction of a pipe between the pipeline's processes: whole pickled messages,
    length-prefixed, over os.read / os.write, and a poll that is one system call. (A
    multiprocessing Connection builds a selector for every poll, ~6 us, and a pickler with a
    fresh dispatch table for every send; with three messages a frame, each end woken with cold
    caches, that was ~0.4 ms of CPU a frame over the three processes.) Made before the fork:
    each process uses its own end; `pipe()` makes a pair."""

    __slots__ = ("_fd", "_poller")
    _HEADER = struct.Struct("<Q")

    def __init__(self, fd: int, writer: bool):
        self._fd = fd
        self._poller = None
        if not writer:
            self._poller = select.poll()
            self._poller.register(fd, select.POLLIN)

    @staticmethod
    def pipe() -> tuple["Channel", "Channel"]:
        """(reading end, writing end) of a new pipe."""
        r, w = os.pipe()
        return Channel(r, False), Channel(w, True)

    def fileno(self) -> int:
        return self._fd

    def send(self, obj) -> None:
        data = pickle.dumps(obj, pickle.HIGHEST_PROTOCOL)
        view = memoryview(self._HEADER.pack(len(data)) + data)
        while view:                     # a blocking write may still be partial (a signal)
            view = view[os.write(self._fd, view):]

    def poll(self, timeout_s: float = 0.0) -> bool:
        """Whether a message (or the end of the pipe: `recv` then raises EOFError) is there."""
        return bool(self._poller.poll(max(0, int(math.ceil(timeout_s * 1e3)))))

    def recv(self):
        (n,) = self._HEADER.unpack(self._read(self._HEADER.size))
        return pickle.loads(self._read(n))

    def _read(self, n: int) -> bytes:
        data = os.read(self._fd, n)
        if len(data) == n:
            return data
        parts = [data]
        got = len(data)
        while got < n:
            if not data:
                raise EOFError("simulation pipeline: the pipe was closed")
            data = os.read(self._fd, n - got)
            parts.append(data)
            got += len(data)
        return b"".join(parts)

    def close(self) -> None:
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            os.close(fd)

    def __del__(self):
        try:
            self.close()
        except OSError:
            pass


def _die_with_parent() -> None:
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass


def _child_entry(target: Callable, args: tuple, parent_pid: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)        # Ctrl-C is the parent's; it stops us
    _die_with_parent()
    if os.getppid() != parent_pid:                       # the parent died before prctl took effect
        os._exit(1)
    target(*args)


def start_child(name: str, target: Callable, args: tuple) -> mp.process.BaseProcess:
    """Fork a daemonic child running `target(*args)` (see the module docstring). The child
    gets one OpenCV thread (one process per stage: OpenCV's own pool would only contend), set
    here before the fork: OpenCV's pool cannot be reconfigured in a forked child (it waits for
    the parent's pool threads, which a fork does not copy: measured, a hang)."""
    import cv2

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        proc = mp.get_context("fork").Process(target=_child_entry, args=(target, args, os.getpid()),
                                              name=name, daemon=True)
        proc.start()
    finally:
        cv2.setNumThreads(threads)
    return proc


def error_message(exc: BaseException) -> str:
    """The last line of a child's traceback, to send up the chain."""
    return "".join(traceback.format_exception_only(type(exc), exc)).strip().splitlines()[-1]


# ---- the front-end child -----------------------------------------------------------------------
def wait_for(conn, parent_pid: int) -> bool:
    """A child's wait for its next message: as long as the parent lives (False: it is gone)."""
    while not conn.poll(1.0):
        if os.getppid() != parent_pid:
            return False
    return True


class DetectHook:
    """Runs in the render child after each picture: the frame's corners (`tracker.detect`, the
    tracker's own detection: this copy of it sees every frame in order), handed on with the
    frame so that the front-end child only tracks (`process(..., detected=)`, the same result).
    That puts the detection (the biggest stage) beside the render, the lighter child. Colour
    frames are left to the front end (it converts them first)."""

    def __init__(self, tracker):
        self.tracker = tracker

    def __call__(self, image: np.ndarray):
        return self.tracker.detect(image) if image.ndim == 2 else None


def _frontend_main(tracker, ring: FrameRing, conn_in, conn_out, parent_pid: int) -> None:
    """Every rendered frame, in capture order: the loop's `tracker.process(image, t_s)` (with the
    corners the render child detected, when it did)."""
    while True:
        if not wait_for(conn_in, parent_pid):
            return
        msg = conn_in.recv()
        if msg[0] == "stop":                             # with the render child's CPU time, and ours
            conn_out.send(("stop", {"render_s": msg[1], "frontend_s": time.process_time()}))
            return
        if msg[0] != "frame":
            conn_out.send(msg)                           # a render "error": pass it on
            return
        _, seq, slot, shape, t_s, extra, corners = msg
        if ring.dropping:
            continue
        try:
            image = ring.array(slot, shape)              # kept by the tracker: the slot is freed after the next frame
            if corners is None:
                result = tracker.process(image, t_s)
            else:
                result = tracker.process(image, t_s, None, lambda: corners)
        except Exception as exc:                         # noqa: BLE001 - reported to the parent
            conn_out.send(("error", seq, f"front end: {error_message(exc)}"))
            return
        conn_out.send(("frame", seq, slot, shape, t_s, extra, result))


class ProcessPipeline:
    """Parent side: the frame ring, the front-end child, the render child the camera adds
    (`add_child`), and the results on their way back (`fetch`)."""

    def __init__(self, tracker, slot_bytes: int, n_slots: int = DEFAULT_SLOTS, wait_s: float = WAIT_S,
                 detect_in_render: bool = True):
        self.tracker_proxy = ProcessTracker(tracker)
        self.render_hook = DetectHook(tracker) if detect_in_render else None
        self.ring = FrameRing(n_slots, slot_bytes)
        self.wait_s = wait_s
        self.frontend_in, self.render_out = Channel.pipe()     # render child -> front end
        self._results, fe_out = Channel.pipe()                 # front end -> parent
        self._children: list[tuple[str, mp.process.BaseProcess]] = []
        self._done: dict[int, tuple] = {}
        self._tracked_slot: int | None = None           # the front end's previous frame: its tracker reads it
        self._closed = False
        self.children_cpu_s: dict[str, float] = {}      # render_s, frontend_s: sent as they stop
        self.add_child("front-end", start_child("sim-frontend", _frontend_main,
                                                (tracker, self.ring, self.frontend_in, fe_out, os.getpid())))
        fe_out.close()                                   # the child's end

    def add_child(self, role: str, proc) -> None:
        self._children.append((role, proc))

    def check_children(self) -> None:
        for role, proc in self._children:
            if proc.exitcode is not None:
                self._raise_reported()
                raise PipelineError(f"simulation pipeline: the {role} process died (exit code {proc.exitcode})")

    def _raise_reported(self, timeout_s: float = REPORT_S) -> None:
        """Raise the error a child sent down the chain on its way out, if it reaches the results
        pipe within `timeout_s`: it names the cause, which its exit does not (the front end may
        not have passed it on yet when the render child's end is seen)."""
        deadline = time.monotonic() + timeout_s
        try:
            while self._results.poll(max(0.0, deadline - time.monotonic())):
                msg = self._results.recv()
                if msg[0] == "error":
                    raise PipelineError(f"simulation pipeline: {msg[2]}")
        except (EOFError, OSError):
            return

    def broken(self, role: str):
        """A pipe to the `role` child broke: raise the error naming the child that died (its exit
        status may take a moment to arrive)."""
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline and all(p.exitcode is None for _, p in self._children):
            time.sleep(0.01)
        self.check_children()
        raise PipelineError(f"simulation pipeline: the pipe to the {role} process broke")

    def _receive(self) -> None:
        """Wait (bounded) for the next front-end result; copy its image and free the slot before."""
        deadline = time.monotonic() + self.wait_s
        while not self._results.poll(POLL_S):
            self.check_children()
            if time.monotonic() > deadline:
                raise PipelineError(f"simulation pipeline: no frame from the children for {self.wait_s:.0f} s")
        try:
            msg = self._results.recv()
        except EOFError:
            self.broken("front-end")
        if msg[0] != "frame":
            raise PipelineError(f"simulation pipeline: {msg[2] if msg[0] == 'error' else 'stopped unexpectedly'}")
        _, seq, slot, shape, t_s, extra, result = msg
        image = self.ring.array(slot, shape).copy()
        if self._tracked_slot is not None:               # the front end is done with the frame before
            self.ring.release(self._tracked_slot)
        self._tracked_slot = slot
        self._done[seq] = (image, t_s, extra, result)

    def _discard(self, timeout_s: float) -> bool:
        """Read what is left in the results pipe (on close): results nobody waits for, and the
        children's CPU times (the front end's last message). False once the pipe is closed."""
        try:
            while self._results.poll(timeout_s):
                msg = self._results.recv()
                if msg[0] == "stop":
                    self.children_cpu_s = dict(msg[1])
        except (EOFError, OSError):
            return False
        return True

    def drain(self) -> None:
        """Take every result already back (frees their slots), without waiting."""
        while self._results.poll(0):
            self._receive()

    def acquire_slot(self) -> int:
        """A free slot for the next capture (waits for a result when every slot is in flight)."""
        self.drain()
        slot = self.ring.acquire()
        while slot is None:
            self._receive()
            slot = self.ring.acquire()
        return slot

    def fetch(self, seq: int) -> tuple[np.ndarray, float, object]:
        """Frame `seq`'s (image, t_s, extra) once the front end is done with it; its result goes
        to the tracker proxy, for the loop's `process` call on this image."""
        while seq not in self._done:
            self._receive()
        image, t_s, extra, result = self._done.pop(seq)
        self.tracker_proxy.ready(image, t_s, result)
        return image, t_s, extra

    def close(self) -> None:
        """Stop and reap every child (bounded), on every path. The camera's render child is
        stopped first by the camera (`stop_pipeline`); here whatever still runs is ended."""
        if self._closed:
            return
        self._closed = True
        deadline = time.monotonic() + STOP_S
        results_open = True
        while True:
            alive = [proc for _, proc in self._children if proc.exitcode is None]
            left_s = deadline - time.monotonic()
            if not alive or left_s <= 0:
                break
            # Wake when a child ends or sends (one blocked on a full pipe can then finish),
            # not after a fixed nap: a run's wall time includes this.
            ready = mp_connection.wait([p.sentinel for p in alive] + ([self._results] if results_open else []),
                                       min(left_s, POLL_S))
            if self._results in ready:
                results_open = self._discard(0.0)
            for proc in alive:
                proc.join(0)
        self._discard(0.0)
        for _, proc in self._children:
            if proc.exitcode is None:
                proc.terminate()
                proc.join(1.0)
            if proc.exitcode is None:
                proc.kill()
                proc.join(1.0)
        for conn in (self._results, self.frontend_in, self.render_out):
            conn.close()
        self.ring.close()


class ProcessTracker:
    """Stands in for `loop.tracker` (a `vision.FeatureTracker`) during a process-pipelined run:
    `process(image, t_s)` returns the result the front-end child computed for that frame (the
    frames reach the loop in the order the child processed them). The real tracker's state
    lives in the child meanwhile: a frame that did not come through the pipeline, or a reset,
    raises (it would give other results)."""

    def __init__(self, tracker):
        self.tracker = tracker
        self._ready: deque = deque()

    def __getattr__(self, name):            # params, camera, ... of the real tracker
        return getattr(self.tracker, name)

    def ready(self, image: np.ndarray, t_s: float, result) -> None:
        self._ready.append((image, t_s, result))

    def process(self, gray: np.ndarray, t_s: float, masked_rows: np.ndarray | None = None, detected=None):
        if not self._ready:
            raise RuntimeError("ProcessTracker: a frame that did not come through the pipeline")
        image, t_job, result = self._ready.popleft()
        if image is not gray or t_job != t_s or masked_rows is not None or detected is not None:
            raise RuntimeError("ProcessTracker: frames out of capture order")
        return result

    def reset(self) -> None:
        raise RuntimeError("ProcessTracker: reset during a pipelined run")
