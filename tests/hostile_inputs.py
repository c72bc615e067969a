"""Hostile inputs shared by the tests and bench/bench_inputs.py (issue 15): one copy of each."""
from __future__ import annotations

import threading


def bomb(levels: int = 9) -> str:
    """The billion-laughs document as a flow list: 9 levels of 9 aliases each (9^9 strings)."""
    parts = ['&a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for k in range(1, levels):
        prev, cur = chr(ord("a") + k - 1), chr(ord("a") + k)
        parts.append(f"&{cur} [" + ",".join([f"*{prev}"] * 9) + "]")
    return "[" + ", ".join(parts) + "]"


def cflib_connects_and_reads_a_param(uri: str, timeout_s: float = 5.0) -> bool:
    """A fresh cflib client: open_link to fully connected, then one parameter read round trip
    (pm.lowVoltage, 3.2 V on the simulated Crazyflie)."""
    from cflib.crazyflie import Crazyflie

    from drivers.crazyflie import close_quietly
    from drivers.crazyflie.connect import init_drivers

    init_drivers()
    cf = Crazyflie(rw_cache=None)
    fully, updated = threading.Event(), threading.Event()
    cf.fully_connected.add_callback(lambda _u: fully.set())
    try:
        cf.open_link(uri)
        if not fully.wait(timeout_s):
            return False
        cf.param.add_update_callback(group="pm", name="lowVoltage", cb=lambda _n, _v: updated.set())
        cf.param.request_param_update("pm.lowVoltage")
        return updated.wait(timeout_s) and abs(float(cf.param.get_value("pm.lowVoltage")) - 3.2) < 1e-6
    finally:
        close_quietly(cf)
