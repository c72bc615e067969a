"""Opening a cflib Crazyflie with a deadline, and closing one without its parting shot.

`Crazyflie.open_link` waits forever when a handshake datagram is lost (the UDP driver never
retransmits, CRTP.md §1). `open_crazyflie` gives each attempt `connect_timeout_s`, retries
`connect_retries` times, and turns the outcome into one operator-readable exception:
`NoRadioError` (no Crazyradio plugged in), `BadUriError`, `NoAnswerError` (nothing answered at
the URI) or `HandshakeStalledError` (something answered but the set-up never finished; the
message names the stage). TOCs are cached in the user's cache folder, so a second connection
skips the TOC download.

A reconnection in flight (link.py) asks for one attempt with its own short timeout and is
satisfied at cflib's `connected` (TOCs done, commander usable) instead of `fully_connected`,
which also waits for every parameter value: seconds over a radio that the firmware's 2 s
setpoint watchdog does not give.

`guard_link_statistics` works around a deadlock of cflib 0.1.34 that froze the ground station
when a send failed in flight (see there).

What it does not do: anything after the connection is made (that is link.py's).
"""
from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path
from typing import Callable

from drivers.crazyflie.config import PING_STOP_WAIT_S, LinkConfig
from drivers.crazyflie.errors import BadUriError, HandshakeStalledError, LinkError, NoAnswerError, NoRadioError

log = logging.getLogger(__name__)


def user_cache_dir() -> Path:
    """Where TOCs are cached: $XDG_CACHE_HOME (or ~/.cache)/crazyflie-avn-groundstation/toc."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "crazyflie-avn-groundstation" / "toc"


def init_drivers() -> None:
    import cflib.crtp
    from cflib.crtp.udpdriver import UdpDriver
    if UdpDriver not in cflib.crtp.CLASSES:     # init_drivers appends on every call
        cflib.crtp.init_drivers()


def close_quietly(cf, driver=None, wait: bool = True) -> None:
    """Close a cflib Crazyflie without its parting shot, and without idling.

    close_link() sends a thrust-0 RPYT setpoint first (a flying drone would drop): the driver
    (`driver`, or the current cf.link) is closed before, so that packet goes nowhere. cflib's
    incoming-packet thread sits in a 1 s queue wait: an empty item wakes it at once. The UDP
    driver's own thread only ends after its next datagram or its 1 s socket timeout; with
    `wait=False` all of this happens on a daemon thread (used for abandoned connect attempts).
    """
    driver = driver if driver is not None else cf.link

    def work() -> None:
        if driver is not None:
            try:
                driver.close()
            except Exception:               # half-open: cflib closes it again below
                pass
            queue_in = getattr(driver, "in_queue", None)
            if queue_in is not None and cf.incoming.is_alive():
                cf.incoming.stop()
                queue_in.put(None)          # receive_packet() returns None: the loop sees stop
        try:
            cf.close_link()
        except Exception as exc:
            log.warning("close_link: %s", exc)

    if wait:
        work()
    else:
        threading.Thread(target=work, name="CrazyflieClose", daemon=True).start()


def guard_link_statistics(cf, wait_s: float = PING_STOP_WAIT_S) -> None:
    """Make stopping cflib's latency pings unable to deadlock.

    cflib 0.1.34: a send that fails (a refused UDP port, a dead radio) calls the link-error
    callbacks from inside `Crazyflie.send_packet`, holding its send lock; `disconnected` stops
    the link statistics, and `Latency.stop` joins the ping thread, which is blocked on that very
    lock in its own `send_packet`. The sending thread (our setpoint streamer) and every thread
    that then closes the link wait forever (a mock flight hung this way with the port refused).
    Here `stop` asks the ping thread to end and waits at most `wait_s`: once the lock is free
    the thread sends into no link, sees the stop and ends by itself. (cflib's private names:
    the pinned 0.1.x.)"""
    lat = cf.link_statistics.latency

    def stop() -> None:
        lat._stop_event.set()
        thread = lat._ping_thread_instance
        if thread is not None and thread is not threading.current_thread():
            thread.join(wait_s)
        lat._ping_thread_instance = None

    lat.stop = stop


class ConnectProbe:
    """Callbacks of one connection attempt, and how far the set-up got."""

    def __init__(self, cf, until_connected: bool = False):
        self._until_connected = until_connected
        self.done = threading.Event()
        self.failed: str | None = None
        self.fully = False
        self.packets = 0
        self.last_port: int | None = None
        self.connected = False
        self._cf = cf
        cf.fully_connected.add_callback(self._fully)
        cf.connected.add_callback(self._connected)
        cf.connection_failed.add_callback(self._failed)
        cf.packet_received.add_callback(self._rx)

    def _fully(self, _uri):
        self.fully = True
        self.done.set()

    def _connected(self, _uri):
        self.connected = True
        if self._until_connected:
            self.done.set()

    def _failed(self, _uri, msg):
        self.failed = str(msg)
        self.done.set()

    def _rx(self, pk):
        self.packets += 1
        self.last_port = pk.port

    def detach(self) -> None:
        for caller, cb in ((self._cf.fully_connected, self._fully), (self._cf.connected, self._connected),
                           (self._cf.connection_failed, self._failed), (self._cf.packet_received, self._rx)):
            try:
                caller.remove_callback(cb)
            except ValueError:
                pass

    def stage(self) -> str:
        """Where the set-up stalled, from the port of the last reply (CRTP.md §2.1 order:
        link 15 -> platform 13 -> log 5 -> memory 4 -> param 2 -> connected -> param values)."""
        if self.connected:
            return "parameter values"
        return {None: "first reply", 15: "platform info", 13: "log TOC", 5: "log TOC or memory count",
                4: "param TOC", 2: "param TOC"}.get(self.last_port, "set-up")


def classify_failure(uri: str, msg: str) -> LinkError:
    """cflib's connection_failed message as one of our exceptions."""
    first = msg.strip().splitlines()[0] if msg.strip() else msg
    if "Crazyradio" in msg or "Cannot find radio" in msg:
        return NoRadioError(f"{uri}: no Crazyradio found (plugged in? permissions for USB device "
                            f"1915:7777?): {first}")
    if "No driver found or malformed URI" in msg:
        return BadUriError(f"{uri}: not a URI cflib knows (radio://, usb://, udp://HOST:PORT)")
    if "refused" in msg.lower():
        return NoAnswerError(f"{uri}: nothing is listening there (connection refused; is the "
                             f"Crazyflie or groundstation sim-crazyflie running?)")
    if "Too many packets lost" in msg:
        return NoAnswerError(f"{uri}: no Crazyflie answered (is it on, on this channel and address?)")
    return NoAnswerError(f"{uri}: connection failed: {first}")


def _toc_cache(config: LinkConfig, toc_cache_dir: str | Path | None) -> str | None:
    cache = Path(toc_cache_dir) if toc_cache_dir else (
        Path(config.toc_cache_dir).expanduser() if config.toc_cache_dir else user_cache_dir())
    try:
        cache.mkdir(parents=True, exist_ok=True)
        return str(cache)
    except OSError as exc:
        log.warning("TOC cache %s unusable (%s): connecting without a cache", cache, exc)
        return None


def open_crazyflie(uri: str, config: LinkConfig, toc_cache_dir: str | Path | None = None,
                   clock: Callable[[], float] = time.monotonic, *, attempts: int | None = None,
                   timeout_s: float | None = None, until_connected: bool = False):
    """A fully connected cflib Crazyflie: (cf, the attempt that made it, its seconds). Raises
    NoRadioError, NoAnswerError / HandshakeStalledError or BadUriError. `attempts` and
    `timeout_s` (per attempt) default to the configuration's; `until_connected` returns at
    cflib's `connected` (parameter values still loading), for a reconnection in flight."""
    from cflib.crazyflie import Crazyflie
    init_drivers()
    rw_cache = _toc_cache(config, toc_cache_dir)
    attempts = 1 + config.connect_retries if attempts is None else attempts
    timeout_s = config.connect_timeout_s if timeout_s is None else timeout_s
    last: LinkError | None = None
    t_start = clock()
    for attempt in range(1, attempts + 1):
        cf = Crazyflie(rw_cache=rw_cache)
        guard_link_statistics(cf)
        probe = ConnectProbe(cf, until_connected)
        t0 = clock()
        cf.open_link(uri)
        driver = cf.link                        # kept: cflib drops it on a link error
        probe.done.wait(timeout_s)
        probe.detach()
        if probe.fully or (until_connected and probe.connected and probe.failed is None):
            return cf, attempt, clock() - t0
        close_quietly(cf, driver, wait=False)
        if probe.failed is not None:
            last = classify_failure(uri, probe.failed)
            if isinstance(last, (NoRadioError, BadUriError)):
                raise last                       # retrying cannot help
        elif probe.packets == 0:
            last = NoAnswerError(f"{uri}: nothing answered within {timeout_s:g} s")
        else:
            last = HandshakeStalledError(
                f"{uri}: the Crazyflie answered but the connection set-up stalled at the "
                f"{probe.stage()} (a lost packet: cflib does not retransmit over UDP)")
        (log.warning if attempts > 1 else log.debug)("connect attempt %d/%d: %s", attempt, attempts, last)
        if attempt < attempts:
            time.sleep(config.connect_retry_pause_s)
    total = clock() - t_start
    if attempts == 1:
        raise last
    raise type(last)(f"{last} — gave up after {attempts} attempts in {total:.1f} s")
