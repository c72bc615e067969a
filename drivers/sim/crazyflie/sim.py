"""`SimCrazyflie`: the simulated Crazyflie, wired from the parts of this package.

Reached with `udp://127.0.0.1:19850` instead of `radio://0/80/2M/E7E7E7E7E7`; the real cflib
runs unchanged against it. The protocol and the firmware behaviour follow /work/shared/CRTP.md
(cflib 0.1.34, crazyflie-firmware 2a18fc29); "§n" points there.

What runs where:
- a receive thread (transport.py) hands each datagram to `_handle`, which answers at once
  (cflib never retransmits over UDP, so each request it waits for gets exactly one
  well-formed reply, §1), through the service of its port: services.py (link, platform,
  memory, console), log.py, param.py, commander.py (ports 3, 7, 8), firmware.py
  (localization, 6), supervisor.py (9);
- a physics thread runs `_tick` every `physics_dt_s` on the monotonic clock: delayed
  datagrams, scheduled cuts, parameter write-backs, the high-level planner (100 Hz), the
  supervisor (25 Hz), the controller and one step of the shared vehicle model
  (drivers/sim/vehicle.py), battery, estimator, link silence and the log blocks. Log packets
  carry the firmware's millisecond tick: simulated time since boot, the time the sample was
  taken (its own clock, not the host's; a block at 10 ms runs at 100 Hz on the 5 ms step).
  The true pose of each step is kept on the monotonic clock (`pose_at`, for the camera). Simulated
  time is `steps × physics_dt_s`; it follows the wall clock and pauses, rather than racing,
  if the process is starved for more than `starve_pause_s`.
Both hold one lock, so a packet is handled between two physics steps. `reboot()` builds every
service afresh (Locked and every volatile state cleared); the vehicle stays where it is and
the battery keeps its charge.

No datagram stops it: `_handle` runs each one inside a per-packet guard (what a service cannot
parse is dropped, counted in `stats()` and logged, rate-limited, by the transport). Should a
worker thread die all the same, `failed` says why, `on_failure` is called, and `check()` and
`vehicle_state()` raise SimCrazyflieFailed, so no caller mistakes it for a silent link.

This file holds the wiring, the two loops and the methods for tests, benchmarks and the CLI
(inspection and faults); the values of the log variables are in variables.py.
"""
from __future__ import annotations

import logging
import math
import struct
import threading
import time
from functools import partial
from typing import Callable

import numpy as np

from drivers.sim.crazyflie.commander import Commander
from drivers.sim.crazyflie.crtp import (P_GENERIC, P_HL, P_LINK, P_LOC, P_LOG, P_MEM, P_PARAM, P_PLATFORM, P_RPYT,
                                        P_SUPERVISOR)
from drivers.sim.crazyflie.firmware import Battery, Controller, Estimator
from drivers.sim.crazyflie.log import LogService
from drivers.sim.crazyflie.param import ParamService
from drivers.sim.crazyflie.services import Platform, console, handle_link, handle_mem
from drivers.sim.crazyflie.supervisor import STATE_NAMES, Supervisor
from drivers.sim.crazyflie.transport import SimFaults, UdpTransport
from drivers.sim.crazyflie.variables import log_values
from groundstation.rotations import quat_from_matrix
from drivers.sim.vehicle import SimVehicle, VehicleParams
from groundstation.interfaces import Pose
from groundstation.timebuffer import PoseBuffer

LINK_SILENCE_S = 1.0            # firmware: radio.isConnected -> 0, log blocks reset (§4.3, §7.6)
TRUE_HISTORY_S = 1.0            # true poses kept for `pose_at` (a camera renders within a frame or two)

log = logging.getLogger("drivers.sim.crazyflie")


class SimCrazyflieFailed(RuntimeError):
    """A worker thread of the simulated Crazyflie died: it no longer answers anything."""


class SimCrazyflie:
    """CRTP/UDP server around a SimVehicle. `start()` binds and serves; `stop()` ends it.

    The inspection methods (`vehicle_state`, `supervisor_info`, `stats`, ...) and the fault
    methods are for tests, benchmarks and the CLI; cflib sees only the UDP socket.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 19850, *, start_x_m: float = 0.0,
                 start_y_m: float = 0.0, start_yaw_deg: float = 0.0, physics_dt_s: float = 0.005,
                 protocol_version: int = 12, auto_arm: bool = True, battery_flight_time_s: float = 420.0,
                 battery_soc: float = 1.0, battery_load_sag_v: float = 0.25, battery_rest_drain: float = 0.05,
                 starve_pause_s: float = 0.25, faults: SimFaults | None = None, seed: int = 0,
                 vehicle_params: VehicleParams | None = None, trace: bool = False,
                 clock: Callable[[], float] = time.monotonic):
        self.dt_s = float(physics_dt_s)
        self.protocol_version = int(protocol_version)
        self.auto_arm = bool(auto_arm)
        self.starve_pause_s = float(starve_pause_s)
        self.faults = faults or SimFaults()
        self._clock = clock
        self._seed = seed
        self._start = (start_x_m, start_y_m, start_yaw_deg)
        self._vehicle_params = vehicle_params
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.failed: str | None = None          # why a worker thread died (see check())
        self.on_failure: Callable[[str], None] | None = None   # called once, from the dying thread
        self.wire = UdpTransport(host, port, self.faults, seed, trace, clock, self._sim_time)
        self.battery = Battery(battery_soc, battery_flight_time_s, battery_load_sag_v, battery_rest_drain)
        self._boot()

    @classmethod
    def from_config(cls, cfg: dict, host: str, port: int, *, start=(0.0, 0.0, 0.0), faults: SimFaults | None = None,
                    auto_arm: bool | None = None, seed: int | None = None) -> "SimCrazyflie":
        """Built from `link.sim` of the configuration; `start` = (x_m, y_m, yaw_deg)."""
        s = cfg["link"]["sim"]
        x, y, yaw = start
        return cls(host, port, start_x_m=x, start_y_m=y, start_yaw_deg=yaw, physics_dt_s=s["physics_dt_s"],
                   protocol_version=s["protocol_version"], auto_arm=s["auto_arm"] if auto_arm is None else auto_arm,
                   battery_flight_time_s=s["battery_flight_time_s"], battery_soc=s["battery_soc"],
                   battery_load_sag_v=s["battery_load_sag_v"], battery_rest_drain=s["battery_rest_drain"],
                   starve_pause_s=s["starve_pause_s"], faults=faults, seed=s["seed"] if seed is None else seed)

    def _sim_time(self) -> float:
        return self.t_s

    # ---- the services of one boot --------------------------------------------------------
    def _boot(self) -> None:
        x, y, yaw = self._start if not hasattr(self, "vehicle") else (
            self.vehicle.state.position_m[0], self.vehicle.state.position_m[1],
            math.degrees(self.vehicle.state.yaw_rad))
        self.vehicle = SimVehicle(self._vehicle_params, x_m=x, y_m=y, yaw_deg=yaw, seed=self._seed)
        self._history = PoseBuffer(TRUE_HISTORY_S)      # true poses on the monotonic clock
        self.t_s = 0.0
        self._steps = 0
        self.wire.reset()
        self._last_rx_s = -1e9
        self._blocks_reset_for_silence = False
        wire, now = self.wire, self._sim_time
        # the two back edges (parameters -> supervisor, supervisor -> planner bits) are late-bound
        self.params = ParamService(wire, emergency_stop=lambda why: self.supervisor.emergency_stop(why),
                                   reset_kalman=lambda: self.estimator.reset())
        self.supervisor = Supervisor(wire, now, self.params.get, self.auto_arm,
                                     hl_bits=lambda: self.commander.hl_bits())
        # boots at kalman.initialX/Y/Z/Yaw (0), wherever the vehicle stands and faces
        self.estimator = Estimator(wire, now, self.vehicle, self.supervisor, self.params.get)
        self.commander = Commander(wire, now, self.vehicle, self.estimator, self.supervisor)
        self.controller = Controller(self.vehicle, self.estimator)
        self.logs = LogService(wire, now)
        self.battery.at_rest()
        self._handlers = {
            P_LINK: partial(handle_link, wire), P_PLATFORM: Platform(wire, self.supervisor, self.protocol_version).handle,
            P_LOG: self.logs.handle, P_PARAM: self.params.handle, P_MEM: partial(handle_mem, wire),
            P_RPYT: self.commander.handle_rpyt, P_GENERIC: self.commander.handle_generic,
            P_HL: self.commander.handle_hl, P_LOC: self.estimator.handle_loc, P_SUPERVISOR: self.supervisor.handle}

    # ---- life cycle ----------------------------------------------------------------------
    def start(self) -> "SimCrazyflie":
        self.wire.open_socket()
        rx = partial(self.wire.rx_loop, self._stop, self._lock, self._handle)
        for target, name in ((rx, "SimCrazyflieRx"), (self._physics_loop, "SimCrazyfliePhysics")):
            th = threading.Thread(target=self._worker, args=(name, target), name=name, daemon=True)
            th.start()
            self._threads.append(th)
        with self._lock:
            console(self.wire, "SIM: booted\n")
        return self

    def _worker(self, name: str, target: Callable[[], None]) -> None:
        """A thread's body: should it ever end by an exception, the simulator is `failed`."""
        try:
            target()
        except BaseException as exc:            # noqa: B036 - reported, never swallowed silently
            self._fail(f"its {name} thread died ({type(exc).__name__}: {exc})"[:300])

    def _fail(self, reason: str) -> None:
        if self.failed is None:
            self.failed = reason
            if self.on_failure is not None:     # its owner says it (the CLI: one line, exit 1)
                self.on_failure(reason)
            else:
                log.error("simulated Crazyflie: %s; it no longer serves", reason)

    def check(self) -> None:
        """Raise SimCrazyflieFailed if a worker thread died (the simulator no longer serves)."""
        if self.failed is not None:
            raise SimCrazyflieFailed(f"the simulated Crazyflie failed: {self.failed}")

    def stop(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2.0)
        with self._lock:
            self.wire.close_socket()

    def __enter__(self) -> "SimCrazyflie":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def host(self) -> str:
        return self.wire.host

    @property
    def port(self) -> int:
        return self.wire.port

    @property
    def uri(self) -> str:
        return f"udp://{self.host}:{self.port}"

    # ---- faults (thread-safe) ------------------------------------------------------------
    def set_loss(self, up: float, down: float) -> None:
        with self._lock:
            self.faults.loss_up, self.faults.loss_down = float(up), float(down)

    def set_latency(self, latency_s: float) -> None:
        with self._lock:
            self.faults.latency_s = float(latency_s)

    def drop_next(self, direction: str, count: int = 1, port: int | None = None) -> None:
        """Drop the next `count` datagrams going `direction` ("up" = to the sim, "down"),
        only those on CRTP `port` if given. Deterministic loss for tests."""
        with self._lock:
            self.wire.drop_next(direction, count, port)

    def cut(self, mode: str = "silent") -> None:
        """Cut the link now: `silent` drops everything, `refuse` closes the socket."""
        with self._lock:
            self.wire.cut(mode)

    def restore(self) -> None:
        """Undo a cut (the socket is reopened on the same port)."""
        with self._lock:
            self.wire.restore()

    def set_gust(self, vx_mps: float, vy_mps: float) -> None:
        """Fault: the air moves at (vx, vy) m/s in {W} and carries the vehicle (drivers/sim/vehicle.py)."""
        with self._lock:
            self.vehicle.gust_mps = np.array([vx_mps, vy_mps], float)

    def set_battery_under(self, volts_loaded: float) -> float:
        """Fault: the battery falls to `volts_loaded` under load (firmware.Battery.drain_to)."""
        with self._lock:
            return self.battery.drain_to(volts_loaded)

    def reboot(self) -> None:
        """Power-cycle: clears Locked and every volatile state; the vehicle stays where it is."""
        with self._lock:
            self._boot()
            console(self.wire, "SIM: rebooted\n")

    # ---- inspection (thread-safe) --------------------------------------------------------
    def vehicle_state(self):
        """The vehicle's state; raises SimCrazyflieFailed once the simulator stopped serving
        (a mock flight's camera asks for it every frame, so the flight ends saying why)."""
        self.check()
        with self._lock:
            return self.vehicle.state.copy()

    def true_pose(self) -> Pose:
        """The vehicle's true pose now, stamped on the monotonic clock (feeds SimMocapServer)."""
        with self._lock:
            st = self.vehicle.state
            return Pose(t_s=self._clock(), position_m=st.position_m.copy(),
                        quat_xyzw=quat_from_matrix(st.R_world_from_body))

    def pose_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(R_world_from_body, position_m) of the vehicle at monotonic time `t_s`, interpolated
        between physics steps (within the last TRUE_HISTORY_S; clamped outside): the pose a
        simulated camera exposes a frame at, however late it gets to render it."""
        with self._lock:
            p = self._history.at(t_s)
            if p is None:
                st = self.vehicle.state
                return st.R_world_from_body, st.position_m.copy()
            return p.R_world_from_body, np.asarray(p.position_m, float).copy()

    def supervisor_info(self) -> int:
        with self._lock:
            return self.supervisor.bitfield()

    def supervisor_state(self) -> str:
        with self._lock:
            return STATE_NAMES[self.supervisor.state]

    def supervisor_timing(self) -> tuple[str, float, float]:
        """(supervisor state, simulated time it was entered, of the newest setpoint) [s]: the
        firmware's own clock, so a test times the watchdog whatever the load of the machine."""
        with self._lock:
            return STATE_NAMES[self.supervisor.state], self.supervisor._entered_s, self.commander.setpoint_t_s

    def param(self, name: str) -> float:
        with self._lock:
            return self.params.get(name)

    def external_pose(self) -> tuple[np.ndarray, np.ndarray, float]:
        """The last extpos/extpose received: position, quaternion (x, y, z, w), age [s]."""
        with self._lock:
            e = self.estimator
            return e.extpos.copy(), e.extquat.copy(), self.t_s - e.extpos_t_s

    def battery_v(self) -> float:
        with self._lock:
            return self.battery.vbat

    def stats(self) -> dict:
        with self._lock:
            return dict(self.wire.counters)

    def setpoints(self) -> list[tuple[float, int, int, bytes, float | None]]:
        """Every setpoint packet as (monotonic time received, port, channel, payload, monotonic
        time of the physics step that first applied it to the vehicle); needs trace=True."""
        with self._lock:
            return [tuple(e) for e in self.wire.setpoint_trace]

    # ---- the two loops (lock held in both handlers) --------------------------------------
    def _handle(self, data: bytes, now_wall: float) -> None:
        """One datagram, inside the per-packet guard: whatever it holds, it is answered or
        dropped (counted and logged by the transport), and the next one is served."""
        header, payload = data[0], data[1:]
        port, chan = header >> 4, header & 3
        try:
            self._last_rx_s = self.t_s
            self._blocks_reset_for_silence = False
            self.wire.received(port, chan, payload, now_wall)
            handler = self._handlers.get(port)
            if handler is not None:
                handler(chan, payload)
        except (struct.error, IndexError, ValueError) as exc:   # the firmware drops what it cannot parse
            kind = "struct.error" if isinstance(exc, struct.error) else type(exc).__name__
            self.wire.anomaly("malformed", f"port {port} channel {chan}, {len(payload)} bytes "
                                           f"({kind}: {exc})"[:200] + "; dropped")
        except Exception as exc:                # a fault of the simulator itself: still one packet
            self.wire.anomaly("handler_errors", f"port {port} channel {chan}, {len(payload)} bytes: "
                                                f"{type(exc).__name__}: {exc}"[:200])

    def _physics_loop(self) -> None:
        next_t = self._clock()
        while not self._stop.is_set():
            next_t += self.dt_s
            delay = next_t - self._clock()
            if delay > 0:
                self._stop.wait(delay)
            elif delay < -self.starve_pause_s:
                next_t = self._clock()          # starved: let simulated time pause
            with self._lock:
                try:
                    self._tick()
                except Exception as exc:        # keep serving; say what happened (rate-limited)
                    logged = self.wire.counters.get("tick_errors", 0)
                    self.wire.anomaly("tick_errors", f"{type(exc).__name__}: {exc}"[:200])
                    if logged == 0:
                        console(self.wire, f"SIM: error {exc.__class__.__name__}\n")

    def _tick(self) -> None:
        now_wall = self._clock()
        for data in self.wire.due_uplink(now_wall):
            self._handle(data, now_wall)
        self._steps += 1
        self.t_s = self._steps * self.dt_s
        self.wire.apply_schedule(self.t_s)
        self.params.apply_writeback()
        self.commander.hl_tick_if_due()
        self.supervisor.tick_if_due(self.commander.setpoint_t_s)
        self.commander.release_stale()
        cmd = self.commander
        self.controller.drive(self.supervisor.state, self.battery.empty, cmd.setpoint, cmd.trajectory, self.t_s)
        st = self.vehicle.step(self.dt_s)
        self._history.add(Pose(now_wall, st.position_m.copy(), quat_from_matrix(st.R_world_from_body)))
        self.wire.stamp_applied(now_wall)
        self.wire.rates()                       # trims the rate windows
        thrusting = self.controller.thrusting()
        if thrusting:
            self.supervisor.thrust_seen()
        self.battery.step(self.dt_s, thrusting)
        self.estimator.step(self.dt_s)
        # link silence: the firmware drops its log blocks (§4.3)
        if (self.wire.peer is not None and self.t_s - self._last_rx_s >= LINK_SILENCE_S
                and not self._blocks_reset_for_silence):
            self.logs.clear()
            self._blocks_reset_for_silence = True
        self.logs.stream(self._log_values)
        self.wire.flush_downlink(now_wall)

    def _log_values(self) -> list[float]:
        """Every log variable now, in TOC order."""
        return log_values(self.vehicle.state, estimator=self.estimator, supervisor=self.supervisor,
                          controller=self.controller, battery=self.battery, param=self.params.get,
                          loss=max(self.faults.loss_up, self.faults.loss_down),
                          connected=self.t_s - self._last_rx_s < LINK_SILENCE_S, rates=self.wire.rates())
