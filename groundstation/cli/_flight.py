"""Parts of `groundstation fly` (cli/fly.py) that sit between the drivers and the flight runner.

- `LinkVehicle`: `groundstation.flight.FlightVehicle` over a drivers.crazyflie.CrazyflieLink:
  every attitude/height sample since the last step (stamped when the firmware took it), the
  alarms only the vehicle side sees (a lost link, the estimator's yaw drifting off the motion
  capture's), and the end of a flight (land, land now, kill).
- `FlightSignals`: Ctrl-C (SIGINT), SIGTERM (`kill PID`, a service manager, `timeout`) and
  SIGHUP (the terminal closed) during a flight, all alike. Before the link exists a signal
  ends the command at once (`FlightInterrupted`: nothing is flying). Once it exists the
  handler only counts (`FlightStop.request`: no lock, no raise, so it cannot deadlock or cut a
  landing short): 1 = abort and land under control, 2 = land now (fast descent), 3+ = stop
  the motors once below the landed altitude. It writes its one line with os.write (no Python
  stream lock; a closed terminal is ignored).
- `SimTruth`: in mock mode, the simulated vehicle itself sampled at 50 Hz (true position,
  vertical speed, motor mode, firmware supervisor state) for `sim_truth.csv` and the summary:
  did it end on the floor with its motors stopped under control, or did it fall?
- `_SimPoseAt`: the simulated camera's pose source.
- small helpers of the summary: `_link_report`, `_goal_distance`, `_let_sim_settle`, `_write_csv`.
"""
from __future__ import annotations

import csv
import math
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np

from groundstation.flight import FlightStop
from groundstation.interfaces import Pose
from groundstation.rotations import matrix_from_firmware_rpy_deg, quat_from_matrix

SIGNALS = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM", signal.SIGHUP: "SIGHUP (terminal closed)"}
FRESH_S = 0.2                   # the yaw watch compares an estimate and a mocap pose both younger than this


def say(text: str) -> None:
    """One line on stderr; never raises (a closed terminal after SIGHUP)."""
    try:
        os.write(2, f"groundstation fly: {text}\n".encode())
    except OSError:
        pass


class FlightInterrupted(Exception):
    """A termination signal before anything flies: the command ends at once."""


class FlightSignals:
    """SIGINT, SIGTERM and SIGHUP onto a FlightStop (module docstring). `install()` in the
    main thread; `armed = True` once a link exists; `restore()` at the end."""

    def __init__(self, stop: FlightStop, landed_altitude_m: float):
        self.stop = stop
        self.armed = False
        self.landed_altitude_m = landed_altitude_m
        self._old: dict = {}

    def install(self) -> "FlightSignals":
        if threading.current_thread() is threading.main_thread():
            for sig in SIGNALS:
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()

    def _handle(self, signum, _frame) -> None:
        name = SIGNALS.get(signum, f"signal {signum}")
        self.stop.request(name)
        if not self.armed:
            raise FlightInterrupted(f"interrupted before take-off ({name})")
        n = self.stop.count
        if n == 1:
            say(f"{name}: abort requested, landing under control (again: land now)")
        elif n == 2:
            say(f"{name} again: landing now (fast descent)")
        else:
            say(f"{name}: the motors stop once below {self.landed_altitude_m:g} m "
                f"(the console's k k stops them anywhere)")


class LinkVehicle:
    """`groundstation.flight.FlightVehicle` over a connected drivers.crazyflie.CrazyflieLink."""

    def __init__(self, link, mocap=None, stop: FlightStop | None = None, yaw_watch=None,
                 clock=time.monotonic):
        self.link, self.mocap, self.stop = link, mocap, stop
        self.yaw_watch = yaw_watch
        self.clock = clock
        self._seq = 0
        self._losses_seen = 0

    def check(self) -> None:
        self.link.check()

    def send(self, cmd) -> None:
        self.link.send_velocity(cmd)

    def attitude_samples(self) -> list[Pose]:
        """Every onboard-estimate sample since the last call, at the time the firmware took it:
        attitude and height; x, y left NaN (the loop takes those from mocap or the visual
        odometry, never from the estimator it feeds)."""
        out = []
        for st in self.link.state_samples(self._seq):
            self._seq = st.seq
            R = matrix_from_firmware_rpy_deg(st.roll_deg, st.pitch_deg, st.yaw_deg)   # log pitch: legacy sign
            out.append(Pose(st.t_s, np.array([math.nan, math.nan, float(st.position_m[2])]), quat_from_matrix(R)))
        return out

    def health(self) -> dict:
        h = self.link.health()
        bat = self.link.battery()
        out = {"link_quality": h.link_quality, "latency_ms": h.latency_ms, "ping_loss": h.ping_loss,
               "setpoint_hz": h.setpoint_rate_hz, "battery_v": bat[0] if bat else None, "link_state": h.state}
        if self.yaw_watch is not None and self.yaw_watch.error_deg is not None:
            out["yaw_error_deg"] = self.yaw_watch.error_deg
        if self.mocap is not None:
            out["mocap_hz"] = self.mocap.health().rate_hz
        return out

    def alarm(self) -> str | None:
        losses = self.link.losses
        if len(losses) > self._losses_seen:
            self._losses_seen = len(losses)
            return f"link lost ({losses[-1]['reason']})"
        if self.yaw_watch is None or self.mocap is None:
            return None
        st, pose, now = self.link.state(), self.mocap.latest(), self.clock()
        if st is None or pose is None or now - st.t_s > FRESH_S or now - pose.t_s > FRESH_S:
            return None
        return self.yaw_watch.update(now, st, pose)

    def finish(self, how: str, motors_may_stop=None) -> str:
        if how == "kill":
            self.link.emergency_stop()
            return "killed"
        stop = self.stop

        def poll() -> str | None:
            if (motors_may_stop is not None and motors_may_stop()) or (stop is not None and stop.motors_may_stop):
                return "stop"
            if stop is not None and stop.land_now:
                return "fast"
            return None

        speed = self.link.config.fast_landing_speed_mps if how == "fast" else None
        return self.link.land(speed_mps=speed, poll=poll)


class _SimPoseAt:
    """The simulated vehicle's pose for the camera at a capture time (monotonic clock): the
    camera renders a capture when it is next polled, maybe a loop step late, but exposes it at
    its own time (`SimCrazyflie.pose_at` interpolates the physics steps)."""

    def __init__(self, sim):
        self.sim = sim

    def __call__(self, t_s: float):
        return self.sim.pose_at(t_s)


class SimTruth(threading.Thread):
    """The simulated vehicle sampled every `period_s` (module docstring)."""

    FIELDS = ("t_s", "x_m", "y_m", "z_m", "vz_mps", "yaw_deg", "mode", "supervisor")

    def __init__(self, sim, period_s: float = 0.02, clock=time.monotonic, t0: float | None = None):
        super().__init__(name="SimTruth", daemon=True)
        self.sim, self.period_s, self.clock = sim, period_s, clock
        self.rows: list[dict] = []
        self._stop_ev = threading.Event()
        self._t0 = clock() if t0 is None else t0          # the flight log's t0: one time base for both

    def run(self) -> None:
        while not self._stop_ev.wait(self.period_s):
            self.sample()

    def sample(self) -> None:
        from drivers.sim.crazyflie import SimCrazyflieFailed
        try:
            st = self.sim.vehicle_state()
        except SimCrazyflieFailed:                       # a dead simulator has no state: the rows end there
            return
        self.rows.append({"t_s": round(self.clock() - self._t0, 3), "x_m": float(st.position_m[0]),
                          "y_m": float(st.position_m[1]), "z_m": float(st.position_m[2]),
                          "vz_mps": float(st.velocity_mps[2]), "yaw_deg": math.degrees(st.yaw_rad),
                          "mode": st.mode, "supervisor": self.sim.supervisor_state()})

    def close(self) -> None:
        self._stop_ev.set()
        self.join(timeout=1.0)
        self.sample()

    def summary(self) -> dict:
        """Where the simulated vehicle ended and how it came down: `motors_off_z_m` is its
        height when the motors first stopped after it had flown (on the floor: a landing; high
        up: a fall), `max_descent_mps` its fastest descent with the motors running."""
        rows = self.rows
        if not rows:
            return {}
        airborne = [i for i, r in enumerate(rows) if r["z_m"] > 0.1]
        off_z = None
        if airborne:
            after = [r for r in rows[airborne[0]:] if r["mode"] == "off"]
            off_z = after[0]["z_m"] if after else None
        last = rows[-1]
        return {"final_xy_m": [round(last["x_m"], 3), round(last["y_m"], 3)], "final_z_m": round(last["z_m"], 3),
                "final_mode": last["mode"], "final_supervisor": last["supervisor"],
                "max_z_m": round(max(r["z_m"] for r in rows), 3),
                "motors_off_z_m": None if off_z is None else round(off_z, 3),
                "max_descent_mps": round(max([0.0] + [-r["vz_mps"] for r in rows if r["mode"] != "off"]), 3)}


def _write_csv(path: Path, rows: list[dict]) -> None:
    if rows:
        with open(path, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)


def _link_report(link) -> tuple[dict, str | None]:
    """The summary's `link` section and, after a loss, the end reason that says what happened."""
    if link is None:
        return {}, None
    from drivers.crazyflie.link import LOST_NOTE
    h = link.health()
    section = {"uri": link.uri, "connect_s": round(link.connect_s, 3), "losses": link.losses,
               "latency_ms": h.latency_ms, "ping_loss": h.ping_loss}
    if not link.losses:
        return section, None
    last = link.losses[-1]
    if last["outcome"] == "reconnected":
        why = f"link lost ({last['reason']}); reconnected after {last['reconnected_after_s']:.2f} s and landed"
    else:
        why = (f"link lost ({last['reason']}); not back within {link.config.reconnect_window_s:g} s of the last "
               f"packet: {LOST_NOTE}")
    return section, why


def _goal_distance(mission, sim, mocap, truth: SimTruth | None) -> float | None:
    """Final distance to the mission's last waypoint: the true position in mock mode, else mocap's."""
    goal = np.asarray(mission.waypoints_xy_m[-1], float)
    if sim is not None and sim.failed is None:
        xy = sim.vehicle_state().position_m[:2]
    elif truth is not None and truth.rows:               # the simulator died: where it was last seen
        xy = (truth.rows[-1]["x_m"], truth.rows[-1]["y_m"])
    elif mocap is not None and mocap.latest() is not None:
        xy = mocap.latest().position_m[:2]
    else:
        return None
    return round(float(np.hypot(*(np.asarray(xy, float) - goal))), 4)


def _let_sim_settle(sim, timeout_s: float) -> None:
    """Wait (bounded) until the simulated vehicle is on the floor with its motors off."""
    deadline = time.monotonic() + timeout_s
    from drivers.sim.crazyflie import SimCrazyflieFailed
    while time.monotonic() < deadline:
        try:
            st = sim.vehicle_state()
        except SimCrazyflieFailed:                       # a dead simulator never settles
            return
        if st.mode == "off" and st.position_m[2] < 0.02:
            return
        time.sleep(0.05)
