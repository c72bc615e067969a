"""The cflib 0.1.34 deadlock that froze a mock flight whose UDP port was refused
(drivers/crazyflie/connect.py: guard_link_statistics), reproduced on a real cflib Crazyflie:
the thread that holds the send lock (a send failing into the link-error callbacks) stops the
link statistics while the ping thread waits for that lock."""
import sys
import threading

from cflib.crazyflie import Crazyflie

from drivers.crazyflie.connect import guard_link_statistics
from helpers import wait_until

WAIT_S = 10.0          # bounds only: with the guard the stop returns within PING_STOP_WAIT_S


def _waiting_for_the_send_lock(thread: threading.Thread) -> bool:
    frame = sys._current_frames().get(thread.ident)
    while frame is not None:
        if frame.f_code.co_name == "send_packet":
            return True
        frame = frame.f_back
    return False


def test_stopping_the_pings_from_under_the_send_lock_returns_and_the_ping_thread_ends():
    cf = Crazyflie(rw_cache=None)
    guard_link_statistics(cf)
    latency = cf.link_statistics.latency
    stopped = threading.Event()
    pinger: list[threading.Thread] = []

    def failing_send():                     # what a failing UdpDriver.send_packet leads to
        with cf._send_lock:
            latency.start()                  # its first ping now waits for the lock
            pinger.append(latency._ping_thread_instance)
            assert wait_until(lambda: _waiting_for_the_send_lock(pinger[0]), WAIT_S)
            cf.link_statistics.stop()        # the `disconnected` callback
        stopped.set()

    threading.Thread(target=failing_send, daemon=True).start()
    assert stopped.wait(WAIT_S), "stopping cflib's pings deadlocked"
    assert wait_until(lambda: bool(pinger) and not pinger[0].is_alive(), WAIT_S)
