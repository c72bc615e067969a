"""Small helpers shared by the tests (importable: pytest puts tests/ on sys.path)."""
import time


def wait_until(pred, timeout_s: float, step_s: float = 0.01) -> bool:
    """Poll `pred` until it is true or `timeout_s` passes; its last value either way."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(step_s)
    return bool(pred())


class ManualClock:
    """A clock that moves only when a test moves it: inject it as `clock=` and step the time
    a driver sees exactly, whatever the load of the machine. Reads are atomic (one float)."""

    def __init__(self, t_s: float = 1000.0):
        self.t_s = float(t_s)

    def __call__(self) -> float:
        return self.t_s

    def set(self, t_s: float) -> None:
        self.t_s = float(t_s)

    def advance(self, dt_s: float) -> None:
        self.t_s += float(dt_s)


class BrokenSocket:
    """A simulated Crazyflie's socket whose receive fails in a way no datagram can cause
    (outside its packet guard): its receive thread dies and `sim.failed` says why."""

    def __init__(self, real):
        self.real = real

    def recvfrom(self, _n):
        raise RuntimeError("receive failed")

    def __getattr__(self, name):
        return getattr(self.real, name)
