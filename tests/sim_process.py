"""A simulated Crazyflie in a process of its own, as a real Crazyflie is a device of its own.

In the test's own process the simulated firmware shares the interpreter lock with cflib and
the link: on a loaded machine its physics thread was measured silent for 167 ms while the
link's monitor ran on time (load ~3, two busy cores), and a lossy link's silences then come
from the simulator, not from the link. Tests of the link's loss behaviour talk to this one.

`ProcessSim(**kwargs)` starts `SimCrazyflie(port=0, **kwargs)` in a spawned process and
forwards method calls to it over a pipe (`set_loss`, `vehicle_state`, `stats`, ...; results
pickled back). Every call and the start are bounded; `close()` stops it.
"""
from __future__ import annotations

import multiprocessing
import threading

START_S = 60.0          # bound on the child's start (imports numpy and the simulator)
CALL_S = 20.0           # bound on one call


def _serve(conn, kwargs: dict) -> None:
    from drivers.sim.crazyflie import SimCrazyflie
    sim = SimCrazyflie(port=0, **kwargs).start()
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
