"""The simulated camera's render child: `SimCamera._produce` (render, noise, link) in a forked
process, for the batch simulator's process pipeline (groundstation/sim_pipeline.py).

The parent's camera plans each capture (sequence number, latency, dropout, repeat: its own
draws, in order) and sends the plan with the pose; the child, a fork of the camera (the world
shared copy-on-write; the noise and link generators continue where the parent's stood),
produces the picture into a slot of the pipeline's frame ring and hands it on to the front-end
child, in capture order: the very draws of an in-line run. The pipeline's `render_hook`, if any,
runs on each picture here and its result travels with the frame (the pipeline's detection:
groundstation/sim_pipeline.py `DetectHook`). With `DETECT_THREAD` the hook runs on a second
thread of the child (`_Detector`, in capture order; it sends the frames on), so that the render
of the next capture (OpenCV and numpy's generator, the GIL released) runs beside the detection
of this one: the child is the busiest process and otherwise runs alone whenever the others
wait. Results do not change (the draws stay on the first thread, in order; the detection needs
only its frame). Off by default: measured 2026-12-15 (bench_sim --baseline, interleaved, the
machine loaded by others, load 1.6-6) it cost 0.0-0.35 ms more CPU a frame in the child and gave
no wall time back that stood out of the run-to-run spread; the idle it could fill is ~9 % of two
cores on a quiet machine (7.3 ms of CPU in 4.0 ms a frame), to be measured there. On `stop` it
sends the state it advanced (generators, the last picture for repeats, `last_truth`) back, so
the parent's camera continues exactly where the child stopped.

    proc = RenderProcess(camera, pipeline)           # forks; pipeline.add_child supervises it
    pending = proc.submit(capture, R, p, start)      # -> .result(): the Frame, when delivered
    state = proc.stop()                              # bounded; None if the child is gone
"""
from __future__ import annotations

import os
import queue
import sys
import threading
import time

from groundstation.interfaces import Frame
from groundstation.sim_pipeline import POLL_S, STOP_S, PipelineError, error_message, start_child, wait_for

DETECT_THREAD = False        # ours: off, no gain measured (module docstring); `bench_sim.py --baseline main --detect-thread both`
SWITCH_INTERVAL_S = 0.0005   # ours: a thread back from OpenCV waits at most this for the GIL


def _render_main(camera, ring, conn, out, hook, parent_pid: int) -> None:
    """Produce each capture in order (its draws: this thread) and detect its corners (`hook`),
    or, with `DETECT_THREAD`, hand it to the detection thread (`_Detector`), which sends each
    message's frames on once it has their corners."""
    det = _Detector(hook, out) if hook is not None and DETECT_THREAD else None
    send = det.put if det is not None else None
    try:
        while True:
            if not wait_for(conn, parent_pid):
                return
            try:
                msg = conn.recv()
            except EOFError:
                msg = ("eof",)
            if msg[0] != "captures":
                if det is not None and not det.finish():
                    return                                   # it failed: the error went down the chain
                if msg[0] == "stop":
                    conn.send(camera.render_state())
                out.send(("stop", time.process_time()))
                return
            done = []
            for c, slot, R, p, start in msg[1]:
                try:
                    frame = camera._produce(c, R, p, start)
                    ring.array(slot, frame.image.shape)[...] = frame.image
                    item = (c.seq, slot, frame.image.shape, frame.t_s, camera.last_truth)
                    if send is None:
                        done.append(item + ((hook(frame.image) if hook is not None else None),))
                except Exception as exc:                     # noqa: BLE001 - reported down the chain
                    if det is None or det.finish():
                        out.send(("error", c.seq, f"render: {error_message(exc)}"))
                    return
                if send is not None and not send(item, frame.image):
                    return
            if send is not None:
                if not send(None, None):                     # the end of the message: send it on
                    return
            else:
                out.send(("frames", done))
    finally:
        if det is not None:
            det.close()


class _Detector:
    """The render child's detection thread: `hook(image)` of each frame in order (OpenCV's
    corner response releases the GIL, so the next render runs beside it: the child fills a
    core the other processes leave idle), and a message's frames sent on together. It alone
    writes to `out` while it runs. `put` is False once it has failed (it reported the error)."""

    def __init__(self, hook, out):
        self.hook, self.out = hook, out
        self.jobs: "queue.SimpleQueue" = queue.SimpleQueue()
        self.failed = threading.Event()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self.thread = threading.Thread(target=self._run, name="sim-detect", daemon=True)
        self.thread.start()

    def put(self, item, image) -> bool:
        self.jobs.put((item, image))
        return not self.failed.is_set()

    def _run(self) -> None:
        done = []
        while True:
            item, image = self.jobs.get()
            if item is None:
                if image is not None:                        # finish(): all sent
                    image.set()
                    return
                self.out.send(("frames", done))
                done = []
                continue
            try:
                corners = self.hook(image)
            except Exception as exc:                         # noqa: BLE001 - reported down the chain
                self.out.send(("error", item[0], f"render: {error_message(exc)}"))
                self.failed.set()
                return
            done.append(item + (corners,))

    def finish(self) -> bool:
        """Wait (bounded) until every frame queued is sent on; False if it failed or hung."""
        if self.failed.is_set() or not self.thread.is_alive():
            return False
        ev = threading.Event()
        self.jobs.put((None, ev))
        return ev.wait(STOP_S) and not self.failed.is_set()

    def close(self) -> None:
        self.jobs.put((None, threading.Event()))
        self.thread.join(STOP_S)


class Pending:
    """A capture on its way through the children; `result()` is its Frame (waits, bounded)."""

    __slots__ = ("_pipeline", "seq", "_frame")

    def __init__(self, pipeline, seq: int):
        self._pipeline, self.seq, self._frame = pipeline, seq, None

    def result(self) -> Frame:
        if self._frame is None:
            image, t_s, _ = self._pipeline.fetch(self.seq)
            self._frame = Frame(image=image, t_s=t_s, seq=self.seq)
        return self._frame


class RenderProcess:
    """Parent side of the render child (module docstring)."""

    def __init__(self, camera, pipeline):
        import multiprocessing as mp

        self.pipeline = pipeline
        self._conn, child_conn = mp.get_context("fork").Pipe(duplex=True)
        self.proc = start_child("sim-render", _render_main,
                                (camera, pipeline.ring, child_conn, pipeline.render_out,
                                 getattr(pipeline, "render_hook", None), os.getpid()))
        child_conn.close()
        pipeline.add_child("render", self.proc)
        pipeline.before_wait = self.flush
        self._stopped = False
        self._batch: list[tuple] = []

    def submit(self, capture, R_world_from_body, position_m, exposure_start) -> Pending:
        """Queue a planned capture; sent with the next ones (`pipeline.batch` a message), or as
        soon as the pipeline would wait for a result."""
        slot = self.pipeline.acquire_slot()
        self._batch.append((capture, slot, R_world_from_body, position_m, exposure_start))
        if len(self._batch) >= self.pipeline.batch:
            self.flush()
        return Pending(self.pipeline, capture.seq)

    def flush(self) -> None:
        if not self._batch or self._stopped:
            return
        batch, self._batch = self._batch, []
        try:
            self._conn.send(("captures", batch))
        except OSError:
            self.pipeline.broken("render")

    def stop(self) -> dict | None:
        """Ask the child to stop; its render state, or None when it is gone or does not answer
        within STOP_S (the pipeline's `close` then ends it)."""
        if self._stopped:
            return None
        self._stopped = True
        try:
            self._conn.send(("stop",))
            deadline = time.monotonic() + STOP_S
            while not self._conn.poll(POLL_S):
                if self.proc.exitcode is not None or time.monotonic() > deadline:
                    return None
            return self._conn.recv()
        except (OSError, EOFError):
            return None
        finally:
            self._conn.close()

    def state_or_raise(self) -> dict:
        state = self.stop()
        if state is None:
            raise PipelineError("simulation pipeline: the render process did not hand its state back")
        return state
