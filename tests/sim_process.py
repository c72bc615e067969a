"""A simulated Crazyflie in a process of its own, as a real Crazyflie is a device of its own,
and how to tell its freezes from lost links.

Why its own process: in the test's process the simulated firmware shares the interpreter lock
with cflib and the link, and on a loaded machine its physics thread was measured silent for
167 ms while the link's monitor ran on time (load ~3, two busy cores).

Why freezes still happen: on this 2-core machine at load 6-8 every process was measured not
running for 0.2-0.75 s now and then, a few times a minute (the simulator's physics thread,
this process's monitor and cflib's reader, at about the same time). A real Crazyflie does not
freeze with the ground station's machine; a simulated one does, and the link then rightly
sees a silence of more than `link.lost_timeout_s` (0.2 s) and declares a loss that no radio
caused. So the child records when its physics loop did not run (`frozen_spans()`, wall-clock
spans on the host's monotonic clock, which every process here shares), and
`simulator_froze(loss, spans, lost_timeout_s)` says whether a declared loss is one: its
silence, less the time the simulator was frozen within it, is shorter than the timeout. A
stall of this process alone is not excused: the link's own guard must handle it.

`ProcessSim(**kwargs)` starts `SimCrazyflie(port=0, **kwargs)` in a spawned process and
forwards method calls to it over a pipe (`set_loss`, `vehicle_state`, `stats`, ...; results
pickled back). Every call and the start are bounded; `close()` stops it.
"""
from __future__ import annotations

import multiprocessing
import threading
import time

START_S = 60.0          # bound on the child's start (imports numpy and the simulator)
CALL_S = 20.0           # bound on one call
FROZEN_S = 0.05         # a physics step this late (10 steps of 5 ms) counts as a freeze


def _serve(conn, kwargs: dict) -> None:
    from drivers.sim.crazyflie import SimCrazyflie

    class TimedSim(SimCrazyflie):
        """Records the spans in which its physics loop did not run."""

        def __init__(self, **kw):
            super().__init__(**kw)
            self._last_tick_wall = None
            self._frozen: list[tuple[float, float]] = []

        def _tick(self) -> None:
            now = time.monotonic()
            if self._last_tick_wall is not None and now - self._last_tick_wall > FROZEN_S:
                self._frozen.append((self._last_tick_wall, now))
            self._last_tick_wall = now
            super()._tick()

        def frozen_spans(self) -> list[tuple[float, float]]:
            with self._lock:
                return list(self._frozen)

        def freeze(self, seconds: float) -> None:
            """Stop serving for `seconds`, as a starved process does (to test the tests)."""
            with self._lock:
                time.sleep(seconds)

    sim = TimedSim(port=0, **kwargs).start()
    try:
        conn.send(sim.port)
        while True:
            msg = conn.recv()
            if msg is None:
                return
            name, args = msg
            try:
                conn.send(("ok", getattr(sim, name)(*args)))
            except Exception as exc:                  # the caller raises it
                conn.send(("err", f"{type(exc).__name__}: {exc}"))
    finally:
        sim.stop()


class ProcessSim:
    """A SimCrazyflie served by a child process (module docstring)."""

    def __init__(self, **kwargs):
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, kwargs), name="ProcessSim", daemon=True)
        self._proc.start()
        child.close()
        self._lock = threading.Lock()
        if not self._conn.poll(START_S):
            self.close()
            raise RuntimeError(f"the simulated Crazyflie's process did not start within {START_S:g} s")
        self.port = self._conn.recv()
        self.uri = f"udp://127.0.0.1:{self.port}"

    def call(self, name: str, *args):
        with self._lock:
            self._conn.send((name, args))
            if not self._conn.poll(CALL_S):
                raise RuntimeError(f"simulated Crazyflie: {name}() did not answer within {CALL_S:g} s")
            status, value = self._conn.recv()
        if status == "err":
            raise RuntimeError(f"simulated Crazyflie: {name}(): {value}")
        return value

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        return lambda *args: self.call(name, *args)

    def close(self) -> None:
        try:
            with self._lock:
                self._conn.send(None)
        except (OSError, ValueError):
            pass
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5.0)
        self._conn.close()

    def __enter__(self) -> "ProcessSim":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def simulator_froze(loss: dict, spans: list[tuple[float, float]], lost_timeout_s: float) -> str | None:
    """Why a declared loss (a record of `CrazyflieLink.losses`) was the simulator's freeze, in
    one line; None when the link's silence was not (the module docstring)."""
    t0 = loss["t_lost_s"] - loss["silence_s"]
    t1 = loss["t_lost_s"]
    frozen = sum(max(0.0, min(b, t1) - max(a, t0)) for a, b in spans)
    if frozen <= 0.0 or loss["silence_s"] - frozen >= lost_timeout_s:
        return None
    return (f"declared lost after {loss['silence_s']:.2f} s without a packet, {frozen:.2f} s of which the "
            f"simulated Crazyflie's process did not run (this machine's load): no radio's silence")
