"""The simulated camera behind a grab thread, as a real capture is (mock flights: `fly --sim`).

`SimCameraSource` (drivers/sim/camera.py) renders in the caller's thread when the caller polls:
in a real-time flight that is the control loop's thread, which then spends 2-4 ms per frame on
the simulator's rendering and renders a capture when the loop happens to poll rather than at
its capture time. `GrabbedSimCamera` runs the SimCamera on its own thread instead, like the
grab thread of drivers/camera/grabber.py: it wakes at each capture time of the camera's grid
(renders it with the vehicle's pose then) and at each delivery time (publishes the frame),
keeping only the newest delivered frame. `read(timeout_s)` returns a frame newer than the last
one returned, waiting at most `timeout_s`, exactly the `interfaces.CameraSource` contract of a
real camera, so the loop's thread only runs the ground station's own work. Should the thread
fail (the simulated Crazyflie it takes the pose from died), `read` raises that exception.

Stamps are the SimCamera's (capture time, or delivery with `sim_camera.stamp: delivery`), on the
monotonic clock (camera time 0 = construction). Faults: `add_fault_now(kind, duration_s,
strength)` as SimCameraSource (drivers/sim/faults.py uses it).
"""
from __future__ import annotations

import threading
import time
from dataclasses import replace
from typing import Callable

from drivers.sim.camera import SimCamera, StateAt

MAX_SLEEP_S = 0.05              # the thread checks for close() at least this often


class GrabbedSimCamera:
    """A SimCamera on its own grab thread (module docstring)."""

    def __init__(self, camera: SimCamera, state_at: StateAt, clock: Callable[[], float] = time.monotonic):
        self.camera, self._state_at, self._clock = camera, state_at, clock
        self._t0 = clock()
        self._cond = threading.Condition()
        self._latest = None
        self._returned_seq = -1
        self._stop = threading.Event()
        self.delivered = 0
        self.error: Exception | None = None
        self._thread = threading.Thread(target=self._run, name="SimCameraGrab", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                now = self._clock()
                frames = self.camera.poll(now - self._t0, lambda t: self._state_at(t + self._t0))
                if frames:
                    f = frames[-1]
                    with self._cond:
                        self._latest = replace(f, t_s=f.t_s + self._t0)
                        self.delivered += len(frames)
                        self._cond.notify_all()
                wait = self.camera.next_event_s + self._t0 - self._clock()
                if wait > 0:
                    self._stop.wait(min(wait, MAX_SLEEP_S))
        except Exception as exc:                # e.g. the simulated Crazyflie failed: read() raises it
            self.error = exc
            with self._cond:
                self._cond.notify_all()

    def read(self, timeout_s: float):
        """The newest frame delivered since the last read, or None after `timeout_s`."""
        deadline = self._clock() + timeout_s
        with self._cond:
            while self._latest is None or self._latest.seq <= self._returned_seq:
                if self.error is not None:
                    raise self.error            # as SimCameraSource would have, in the caller's thread
                left = deadline - self._clock()
                if left <= 0 or self._stop.is_set():
                    return None
                self._cond.wait(left)
            self._returned_seq = self._latest.seq
            return self._latest

    def add_fault_now(self, kind: str, duration_s: float, strength: float = 1.0) -> None:
        """A fault over the captures from now for `duration_s` (inf: for good), in camera time."""
        t = self._clock() - self._t0
        self.camera.add_fault(kind, t, t + duration_s, strength)

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        self._thread.join(timeout=1.0)
