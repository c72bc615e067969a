"""The simulated Crazyflie's onboard estimator (CRTP.md "Estimator yaw and hover setpoints"): it
starts where `kalman.initialX/Y/Z/Yaw` say, whatever the truth; hover setpoints are flown in the
axes of its yaw; `extpose` corrects that yaw, `extpos` does not. The firmware model stepped in
simulated time (no threads, no clock), then once end to end through the real cflib."""
from __future__ import annotations

import math
import struct
import threading
import time

import numpy as np
import pytest

import cflib.crtp
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig

from drivers.crazyflie import close_quietly
from drivers.sim.crazyflie import SimCrazyflie, toc
from drivers.sim.crazyflie.firmware import Controller, Estimator
from drivers.sim.crazyflie.supervisor import FLYING
from drivers.sim.vehicle import SimVehicle, VehicleParams
from groundstation.rotations import quat_from_matrix, quat_from_yaw, yaw_of_quat
from helpers import wait_until

DT = 0.005


class Wire:
    def count(self, *_a) -> None: ...

    def send(self, *_a) -> None: ...


class Firmware:
    """Vehicle + estimator + controller of the simulated Crazyflie, stepped by hand."""

    def __init__(self, x_m=1.5, y_m=1.8, yaw_deg=0.0, **params):
        self.t_s = 0.0
        self.params = {p.group + "." + p.name: float(p.default) for p in toc.PARAM_TOC}
        self.params.update(params)
        self.vehicle = SimVehicle(VehicleParams(disturbance_mps2=0.0), x_m=x_m, y_m=y_m, yaw_deg=yaw_deg)
        self.estimator = Estimator(Wire(), lambda: self.t_s, self.vehicle, None, self.params.__getitem__)
        self.controller = Controller(self.vehicle, self.estimator)

    def fly(self, seconds, setpoint, extpose=False, extpos=False):
        """Step the firmware for `seconds` with `setpoint`; mocap at 100 Hz if asked."""
        for k in range(int(round(seconds / DT))):
            self.controller.drive(FLYING, False, setpoint, None, self.t_s)
            st = self.vehicle.step(DT)
            self.t_s += DT
            if k % 2 == 0 and (extpose or extpos):
                pos = struct.pack("<fff", *st.position_m)
                if extpose:
                    q = quat_from_matrix(st.R_world_from_body)
                    self.estimator.handle_loc(1, bytes([8]) + pos + struct.pack("<ffff", *q))
                else:
                    self.estimator.handle_loc(0, pos)
            self.estimator.step(DT)

    def airborne(self, **mocap):
        self.fly(4.0, ("hover", 0.0, 0.0, 0.0, 1.0), **mocap)
        return self.vehicle.state.position_m.copy()


def test_reset_starts_at_initial_position_and_yaw_whatever_the_truth():
    fw = Firmware(x_m=1.5, y_m=1.8, yaw_deg=90.0)           # placed nose north
    assert fw.estimator.yaw_rad() == pytest.approx(0.0, abs=1e-12)     # boots at initialYaw 0
    assert fw.estimator.position() == pytest.approx([0.0, 0.0, 0.0])
    fw.params.update({"kalman.initialX": 1.4, "kalman.initialY": 1.9, "kalman.initialZ": 0.0,
                      "kalman.initialYaw": 1.5})
    fw.estimator.reset()
    assert fw.estimator.yaw_rad() == pytest.approx(1.5)
    assert fw.estimator.position() == pytest.approx([1.4, 1.9, 0.0])
    R = fw.estimator.attitude()                             # logged attitude: the estimate's
    assert yaw_of_quat(quat_from_matrix(R)) == pytest.approx(1.5)
    assert fw.vehicle.state.yaw_rad == pytest.approx(math.pi / 2)        # the truth is untouched


def test_a_yaw_error_rotates_every_hover_command_in_the_world():
    """Placed 30 deg off +x with initialYaw 0: "forward" is flown along the estimate's +x."""
    fw = Firmware(yaw_deg=30.0)
    p0 = fw.airborne(extpos=True)                           # extpos: position only, yaw held
    fw.fly(3.0, ("hover", 0.3, 0.0, 0.0, 1.0), extpos=True)
    v = fw.vehicle.state.velocity_mps[:2]
    assert math.degrees(math.atan2(v[1], v[0])) == pytest.approx(0.0, abs=2.0)    # not 30 deg
    assert np.linalg.norm(v) == pytest.approx(0.3, abs=0.01)
    assert fw.estimator.yaw_rad() == pytest.approx(0.0, abs=1e-9)       # extpos never fixed it
    assert fw.vehicle.state.position_m[0] - p0[0] > 0.7


def test_nose_north_with_initial_yaw_0_does_not_fly_where_asked():
    """The defect a real flight meets (issue 9): facing 90 deg, estimator at 0 deg. The velocity
    loop's feedback is rotated by 90 deg too, so the vehicle does not settle on any heading: it
    circles off, as a Crazyflie with a wrong yaw estimate does."""
    fw = Firmware(yaw_deg=90.0)
    p0 = fw.airborne(extpos=True)
    speeds, headings = [], []
    for _ in range(30):
        fw.fly(0.1, ("hover", 0.3, 0.0, 0.0, 1.0), extpos=True)
        v = fw.vehicle.state.velocity_mps[:2]
        speeds.append(float(np.linalg.norm(v)))
        headings.append(math.degrees(math.atan2(v[1], v[0])))
    moved = fw.vehicle.state.position_m[:2] - p0[:2]
    assert moved[1] < 0.3 * 0.9                 # the nose (+y): far less than the 0.9 m asked
    assert max(speeds) > 0.45                   # no steady 0.3 m/s: the loop swings
    assert np.ptp(headings) > 90.0              # its heading wanders round


def test_extpose_corrects_the_yaw_and_then_the_command_goes_where_asked():
    fw = Firmware(yaw_deg=90.0)
    fw.fly(0.5, ("hover", 0.0, 0.0, 0.0, 0.3), extpose=True)       # 0.5 s of full poses (5 tau)
    assert math.degrees(fw.estimator.yaw_rad()) == pytest.approx(90.0, abs=1.0)
    p0 = fw.airborne(extpose=True)
    fw.fly(3.0, ("hover", 0.3, 0.0, 0.0, 1.0), extpose=True)
    v = fw.vehicle.state.velocity_mps[:2]
    assert math.degrees(math.atan2(v[1], v[0])) == pytest.approx(90.0, abs=2.0)   # along the nose
    assert fw.vehicle.state.position_m[1] - p0[1] > 0.7


def test_a_larger_ext_quat_std_dev_converges_more_slowly():
    fast, slow = Firmware(yaw_deg=60.0), Firmware(yaw_deg=60.0, **{"locSrv.extQuatStdDev": 0.045})
    for fw in (fast, slow):
        fw.fly(0.2, ("hover", 0.0, 0.0, 0.0, 0.3), extpose=True)
    assert abs(math.degrees(fast.estimator.yaw_rad()) - 60.0) < 15.0      # tau 0.1 s: e^-2
    assert abs(math.degrees(slow.estimator.yaw_rad()) - 60.0) > 40.0      # tau 1 s: e^-0.2


# ---- end to end: the parameters and the log over cflib ----------------------------------------
@pytest.fixture(scope="module", autouse=True)
def _drivers():
    from cflib.crtp.udpdriver import UdpDriver
    if UdpDriver not in cflib.crtp.CLASSES:
        cflib.crtp.init_drivers()


def test_over_cflib_reset_to_initial_yaw_then_extpose_pulls_the_logged_yaw_to_the_truth():
    with SimCrazyflie(port=0, start_x_m=1.5, start_y_m=1.8, start_yaw_deg=90.0) as sim:
        cf = Crazyflie(rw_cache=None)
        fully = threading.Event()
        cf.fully_connected.add_callback(lambda _u: fully.set())
        cf.open_link(sim.uri)
        try:
            assert fully.wait(3.0)
            logged: list[tuple[int, float, float]] = []
            lc = LogConfig(name="yaw", period_in_ms=10)
            for v in ("stateEstimate.yaw", "stateEstimate.x", "stateEstimate.qz"):
                lc.add_variable(v, "float")
            lc.data_received_cb.add_callback(lambda ts, d, _l: logged.append(
                (ts, d["stateEstimate.yaw"], d["stateEstimate.x"])))
            cf.log.add_config(lc)
            lc.start()
            for name, value in (("kalman.initialX", 1.5), ("kalman.initialYaw", 0.5)):
                cf.param.set_value(name, value)
            assert wait_until(lambda: sim.param("kalman.initialYaw") == pytest.approx(0.5), 2.0)
            cf.param.set_value("kalman.resetEstimation", 1)
            assert wait_until(lambda: logged and abs(logged[-1][1] - math.degrees(0.5)) < 0.01, 2.0)
            assert logged[-1][2] == pytest.approx(1.5, abs=1e-3)
            # the truth is 90 deg: full poses at 100 Hz correct the estimate within a fraction of a second
            q = quat_from_yaw(math.pi / 2)
            t_end = time.monotonic() + 0.6
            while time.monotonic() < t_end:
                cf.extpos.send_extpose(1.5, 1.8, 0.0, *q)
                time.sleep(0.01)
            assert wait_until(lambda: abs(logged[-1][1] - 90.0) < 1.0, 1.0)
            # the firmware's own millisecond tick, one sample per 10 ms of its clock
            gaps = np.diff([ts for ts, _y, _x in logged])[1:]    # (the first comes at the next step)
            assert np.all(gaps % 10 == 0) and np.all(gaps > 0) and np.median(gaps) == 10
        finally:
            close_quietly(cf)


def test_a_10_ms_log_block_samples_at_100_hz_on_the_firmware_clock():
    """Each packet: [id][u24 ms tick][values], the tick = simulated time since boot when the
    sample was taken (the simulator's 5 ms step), not the host's clock."""
    from drivers.sim.crazyflie.log import LogService

    sent = []

    class W:
        def send(self, port, chan, body):
            sent.append(body)

        def count(self, *_a):
            pass

    t = [0.0]
    logs = LogService(W(), lambda: t[0])
    z = toc.LOG_INDEX["stateEstimate.z"]
    logs.handle(1, bytes([0x06, 1]) + struct.pack("<BH", toc.FLOAT, z))         # CREATE v2
    logs.handle(1, bytes([0x08, 1]) + struct.pack("<H", 10))                     # START v2, 10 ms
    for step in range(0, 200):                                                   # 1 s of 5 ms steps
        t[0] = step * DT
        logs.stream(lambda: [t[0] if i == z else 0.0 for i in range(len(toc.LOG_TOC))])
    data = [b for b in sent if len(b) == 8]
    ticks = [int.from_bytes(b[1:4], "little") for b in data]
    values = [struct.unpack("<f", b[4:8])[0] for b in data]
    assert len(data) == 100 and np.all(np.diff(ticks) == 10)
    assert values == pytest.approx([k / 1000.0 for k in ticks], abs=1e-6)      # taken at its tick
