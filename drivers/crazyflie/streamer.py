"""The setpoint streamer: the one thread that talks to the Crazyflie's commander in flight.

Its contract, which every flight relies on:

- **Fixed rate.** One setpoint every 1/`setpoint_rate_hz` on an absolute schedule, whatever
  the caller does (a late tick is not made up for by a burst; after an overrun of more than a
  period the schedule restarts from now). So the firmware's setpoint watchdog (level out after
  0.5 s, motors off and Locked after 2 s) never trips while this process lives.
- **Newest command, with a deadline.** `command()` only hands over a VelocityCommand, never
  blocks. The newest one is sent as a hover setpoint (body vx, vy, yaw rate, absolute z) while
  it is younger than `command_deadline_s`, measured from when it was handed over. In flight
  (FLY) a fresh command wakes the thread and is sent at once, and the schedule restarts from
  that send: the setpoint leaves within a thread switch of the step that computed it instead of
  waiting up to a period (grab -> setpoint latency, bench/bench_flight.py), and no gap between
  two setpoints ever exceeds a period.
- **Hold after the deadline.** Then the streamer holds: `hold_mode: velocity` = zero velocity
  at the current height; `position` = a position setpoint where the estimate was (if the
  estimate is younger than `hold_max_age_s`, else the velocity hold). The hold is chosen once
  and repeated until a fresh command comes.
- **Ramps.** `start_ramp(z0, z1, duration, then)` moves the commanded height linearly from z0
  to z1 (hover setpoints at zero velocity), then enters `then`: FLY (take-off: `phase_done`
  is set when the ramp ends) or SETTLE (landing: hold the last height until the estimate is
  below `landing_stop_z_m` or `settle_timeout_s` passed, then STOP).
- **Stop.** STOP sends the stop setpoint followed by notify-setpoint-stop (the firmware's
  high-level commander may take over), sets `phase_done` and `stopped`, and goes IDLE.
  `stop_now()` enters STOP at the next tick (motors off: only for a vehicle on the floor).
  `halt()` goes IDLE at once, sending nothing more (emergency stop). `quit()` ends the
  thread. IDLE sends nothing.
- **A new connection.** `set_commander()` swaps the cflib commander (after a reconnection):
  the schedule, the phase and the ramp go on, so a landing continues on the new link.
- An exception in one tick is logged and the next tick runs: the streamer never dies silently.

It measures what it sends: `rate` (setpoints/s), `max_gap_s` (longest gap between two
setpoints while streaming), `sent`, and `trace` (set it to a list to record (time before the
send, setpoint)). It knows nothing of the connection, telemetry or mocap: the link builds it
with the cflib commander, the configuration, the clock and a function giving the newest state
estimate.
"""
from __future__ import annotations

import logging
import threading
from typing import Callable

from drivers.crazyflie.config import LinkConfig
from drivers.crazyflie.meters import RateMeter
from groundstation.interfaces import VelocityCommand

log = logging.getLogger(__name__)

IDLE, RAMP, FLY, SETTLE, STOP = "idle", "ramp", "fly", "settle", "stop"


class SetpointStreamer(threading.Thread):
    """Sends one setpoint per period on an absolute schedule (module docstring)."""

    def __init__(self, commander, config: LinkConfig, clock: Callable[[], float], estimate: Callable):
        super().__init__(name="SetpointStreamer", daemon=True)
        self._commander = commander
        self._cfg = config
        self._clock = clock
        self._estimate = estimate                   # () -> StateEstimate | None
        self._lock = threading.Lock()
        self._quit = threading.Event()
        self._wake = threading.Event()
        self.phase = IDLE
        self.phase_done = threading.Event()
        self.stopped = threading.Event()            # a STOP was sent (cleared by a ramp)
        self._ramp = (0.0, 0.0, 0.0, 1.0, FLY)      # z0, z1, t0, duration, next phase
        self._settle_deadline = 0.0
        self._z_m = 0.0
        self._cmd: VelocityCommand | None = None
        self._cmd_t = -1e9
        self._hold: tuple | None = None
        self.last_send_t: float | None = None
        self.max_gap_s = 0.0
        self.sent = 0
        self.rate = RateMeter(self._clock, config.rate_window_s)
        self.trace: list | None = None           # set to a list to record (t before send, setpoint)

    @property
    def z_m(self) -> float:
        """The height last commanded (by a ramp or a command)."""
        return self._z_m

    # called from other threads
    def command(self, cmd: VelocityCommand) -> None:
        with self._lock:
            self._cmd, self._cmd_t = cmd, self._clock()
            flying = self.phase == FLY
        if flying:
            self._wake.set()                        # sent at once (module docstring)

    def start_ramp(self, z0: float, z1: float, duration_s: float, then: str) -> None:
        with self._lock:
            self._ramp = (z0, z1, self._clock(), max(duration_s, 1e-3), then)
            self._cmd, self._hold = None, None
            self.phase_done.clear()
            self.stopped.clear()
            self._enter(RAMP)

    def set_commander(self, commander) -> None:
        """Send through this commander from the next tick on (a new connection)."""
        with self._lock:
            self._commander = commander

    def stop_now(self) -> None:
        """Stop setpoint + notify-stop at the next tick, then IDLE (a vehicle on the floor)."""
        with self._lock:
            self._enter(STOP)

    def halt(self) -> None:
        """Stop streaming at once (emergency stop): nothing more is sent."""
        with self._lock:
            self._enter(IDLE)
            self.phase_done.set()

    def quit(self) -> None:
        self._quit.set()
        self._wake.set()

    def _enter(self, phase: str) -> None:
        if self.phase == IDLE and phase != IDLE:
            self.last_send_t = None                  # gaps count only while streaming
        self.phase = phase

    # the thread
    def run(self) -> None:
        period = 1.0 / self._cfg.setpoint_rate_hz
        next_t = self._clock()
        while not self._quit.is_set():
            try:
                self._step()
            except Exception as exc:                # never let the streamer die silently
                log.error("setpoint streamer: %s", exc)
            next_t += period
            now = self._clock()
            if next_t < now - period:                # overran by more than a period: resync
                next_t = now
            if self._wake.wait(max(0.0, next_t - now)) and not self._quit.is_set():
                self._wake.clear()                   # a fresh command: send it now, count the period from it
                next_t = self._clock()

    def _step(self) -> None:
        now = self._clock()
        with self._lock:
            phase = self.phase
            if phase == IDLE:
                return
            if phase == RAMP:
                z0, z1, t0, dur, then = self._ramp
                a = min(1.0, (now - t0) / dur)
                self._z_m = z0 + (z1 - z0) * a
                sp = ("hover", 0.0, 0.0, 0.0, self._z_m)
                if a >= 1.0:
                    self._settle_deadline = now + self._cfg.settle_timeout_s
                    self._enter(then)
                    if then == FLY:
                        self.phase_done.set()
            elif phase == FLY:
                sp = self._fly_setpoint(now)
            elif phase == SETTLE:
                sp = ("hover", 0.0, 0.0, 0.0, self._z_m)
                est = self._estimate()
                if now > self._settle_deadline or (est is not None and est.position_m[2] < self._cfg.landing_stop_z_m):
                    self._enter(STOP)
            if self.phase == STOP:
                sp = ("stop",)
                self._enter(IDLE)
                self.phase_done.set()
                self.stopped.set()
            commander = self._commander
        self._send(commander, sp, now)

    def _fly_setpoint(self, now: float) -> tuple:
        cmd = self._cmd
        if cmd is not None and now - self._cmd_t <= self._cfg.command_deadline_s:
            self._hold = None
            self._z_m = cmd.z_m
            return ("hover", cmd.vx_body_mps, cmd.vy_body_mps, cmd.yaw_rate_dps, cmd.z_m)
        if self._hold is None:
            est = self._estimate()
            if self._cfg.hold_mode == "position" and est is not None and now - est.t_s < self._cfg.hold_max_age_s:
                self._hold = ("position", float(est.position_m[0]), float(est.position_m[1]), self._z_m,
                              est.yaw_deg)
            else:
                self._hold = ("hover", 0.0, 0.0, 0.0, self._z_m)
        return self._hold

    def _send(self, c, sp: tuple, now: float) -> None:
        if self.trace is not None:
            self.trace.append((self._clock(), sp))
        if sp[0] == "hover":
            c.send_hover_setpoint(sp[1], sp[2], sp[3], sp[4])
        elif sp[0] == "position":
            c.send_position_setpoint(sp[1], sp[2], sp[3], sp[4])
        elif sp[0] == "stop":
            c.send_stop_setpoint()
            c.send_notify_setpoint_stop()
        if self.last_send_t is not None:
            self.max_gap_s = max(self.max_gap_s, now - self.last_send_t)
        self.last_send_t = None if sp[0] == "stop" else now
        self.sent += 1
        self.rate.tick()
