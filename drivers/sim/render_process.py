"""The simulated camera's render child: `SimCamera._produce` (render, noise, link) in a forked
process, for the batch simulator's process pipeline (groundstation/sim_pipeline.py).

The parent's camera plans each capture (sequence number, latency, dropout, repeat: its own
draws, in order) and sends the plan with the pose; the child, a fork of the camera (the world
shared copy-on-write; the noise and link generators continue where the parent's stood),
produces the picture into a slot of the pipeline's frame ring and hands it on to the front-end
child, in capture order: the very draws of an in-line run. The pipeline's `render_hook`, if any,
runs on each picture here and its result travels with the frame (the pipeline's detection:
groundstation/sim_pipeline.py `DetectHook`). On `stop` it sends the state it
advanced (generators, the last picture for repeats, `last_truth`) back, so the parent's
camera continues exactly where the child stopped.

    proc = RenderProcess(camera, pipeline)           # forks; pipeline.add_child supervises it
    pending = proc.submit(capture, R, p, start)      # -> .result(): the Frame, when delivered
    state = proc.stop()                              # bounded; None if the child is gone
"""
from __future__ import annotations

import os
import time

from groundstation.interfaces import Frame
from groundstation.sim_pipeline import POLL_S, STOP_S, Channel, PipelineError, error_message, start_child, wait_for


def _render_main(camera, ring, conns, out, hook, parent_pid: int) -> None:
    conn, state_out = conns
    while True:
        if not wait_for(conn, parent_pid):
            return
        try:
            msg = conn.recv()
        except EOFError:
            out.send(("stop", time.process_time()))
            return
        if msg[0] == "stop":
            state_out.send(camera.render_state())
            out.send(("stop", time.process_time()))
            return
        _, c, slot, R, p, start = msg
        if ring.dropping:
            continue
        try:
            frame = camera._produce(c, R, p, start, ring.array(slot, camera.frame_shape))
            extra = hook(frame.image) if hook is not None else None
        except Exception as exc:                         # noqa: BLE001 - reported down the chain
            out.send(("error", c.seq, f"render: {error_message(exc)}"))
            return
        out.send(("frame", c.seq, slot, frame.image.shape, frame.t_s, camera.last_truth, extra))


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
        self.pipeline = pipeline
        child_in, self._conn = Channel.pipe()                 # captures, stop: parent -> child
        self._state, child_out = Channel.pipe()               # the render state: child -> parent
        self.proc = start_child("sim-render", _render_main,
                                (camera, pipeline.ring, (child_in, child_out), pipeline.render_out,
                                 getattr(pipeline, "render_hook", None), os.getpid()))
        child_in.close()                                      # the child's ends
        child_out.close()
        pipeline.add_child("render", self.proc)
        self._stopped = False

    def submit(self, capture, R_world_from_body, position_m, exposure_start) -> Pending:
        """Send a planned capture to the child (a free slot first: waits while all are in flight)."""
        slot = self.pipeline.acquire_slot()
        if not self._stopped:
            try:
                self._conn.send(("capture", capture, slot, R_world_from_body, position_m, exposure_start))
            except OSError:
                self.pipeline.broken("render")
        return Pending(self.pipeline, capture.seq)

    def stop(self, drop: bool = False) -> dict | None:
        """Ask the child to stop; its render state, or None when it is gone or does not answer
        within STOP_S (the pipeline's `close` then ends it). `drop`: the captures still in
        flight are skipped, not rendered (the state is then not the camera's to continue)."""
        if self._stopped:
            return None
        self._stopped = True
        if drop:
            self.pipeline.ring.drop_in_flight()
        try:
            self._conn.send(("stop",))
            deadline = time.monotonic() + STOP_S
            while not self._state.poll(POLL_S):
                if self.proc.exitcode is not None or time.monotonic() > deadline:
                    return None
            return self._state.recv()
        except (OSError, EOFError):
            return None
        finally:
            self._conn.close()
            self._state.close()

    def state_or_raise(self) -> dict:
        state = self.stop()
        if state is None:
            raise PipelineError("simulation pipeline: the render process did not hand its state back")
        return state
