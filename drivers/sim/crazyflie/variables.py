"""What each log variable of the simulated Crazyflie holds (the values behind toc.LOG_TOC).

One function, `log_values`, reads the firmware model at one physics step and returns every
log variable in TOC order; log.py packs and sends the ones a block asks for. Conventions of
the firmware log kept: pitch in its legacy sign (§4.4), accelerations in g, `pm.vbatMV` in
mV, `range.zrange` in mm; radio.rssi (dBm, lower is better) rises with the simulated loss and
reads 94 once the link is silent. The estimate is the true state shifted by the estimator's
offset and yaw error (`stateEstimate.*`, `stabilizer.roll/pitch/yaw`: what the firmware
believes, firmware.Estimator); roll, pitch and the velocities are the true ones.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from drivers.sim.crazyflie import toc
from drivers.sim.crazyflie.supervisor import CAN_FLY, IS_FLYING
from drivers.sim.vehicle import G_MPS2
from groundstation.rotations import firmware_rpy_deg_from_matrix, quat_from_matrix

RSSI_GOOD_DBM, RSSI_PER_LOSS_DBM, RSSI_SILENT_DBM = 35.0, 50.0, 94.0    # ours: radio.rssi model
THRUST_FLYING = 36000.0                                                # ours: stabilizer.thrust of a hover


def log_values(st, *, estimator, supervisor, controller, battery, param: Callable[[str], float], loss: float,
               connected: bool, rates: tuple[float, float]) -> list[float]:
    """Every log variable now, in TOC order; `st` is the vehicle's true state."""
    e = estimator
    R = e.attitude()                                            # the estimate's, not the truth
    est = st.position_m + e.offset
    roll, pitch_log, yaw = firmware_rpy_deg_from_matrix(R)     # pitch in the log's legacy sign (§4.4)
    q = quat_from_matrix(R)
    acc_g = st.accel_mps2 / G_MPS2
    info = supervisor.bitfield()
    thrusting = controller.thrusting()
    vbat, soc = battery.vbat, battery.soc
    rx_rate, tx_rate = rates
    v = {
        "stateEstimate.x": est[0], "stateEstimate.y": est[1], "stateEstimate.z": est[2],
        "stateEstimate.vx": st.velocity_mps[0], "stateEstimate.vy": st.velocity_mps[1],
        "stateEstimate.vz": st.velocity_mps[2], "stateEstimate.ax": acc_g[0],
        "stateEstimate.ay": acc_g[1], "stateEstimate.az": acc_g[2],
        "stateEstimate.roll": roll, "stateEstimate.pitch": pitch_log, "stateEstimate.yaw": yaw,
        "stateEstimate.qx": q[0], "stateEstimate.qy": q[1], "stateEstimate.qz": q[2], "stateEstimate.qw": q[3],
        "stabilizer.roll": roll, "stabilizer.pitch": pitch_log, "stabilizer.yaw": yaw,
        "stabilizer.thrust": THRUST_FLYING if thrusting else 0.0,
        "pm.vbat": vbat, "pm.vbatMV": vbat * 1000.0, "pm.state": battery.pm_state(param),
        "pm.batteryLevel": round(100.0 * min(max(soc, 0.0), 1.0)),
        "radio.rssi": (RSSI_GOOD_DBM + RSSI_PER_LOSS_DBM * loss) if connected else RSSI_SILENT_DBM,
        "radio.isConnected": int(connected),
        "supervisor.info": info, "supervisor.accNorm": float(np.linalg.norm(acc_g + [0, 0, 1.0])),
        "sys.canfly": int(supervisor.state in CAN_FLY), "sys.isFlying": int(bool(info & IS_FLYING)),
        "sys.isTumbled": 0,
        "kalman.varPX": e.kalman_var[0], "kalman.varPY": e.kalman_var[1], "kalman.varPZ": e.kalman_var[2],
        "locSrv.x": e.extpos[0], "locSrv.y": e.extpos[1], "locSrv.z": e.extpos[2],
        "locSrv.qx": e.extquat[0], "locSrv.qy": e.extquat[1], "locSrv.qz": e.extquat[2],
        "locSrv.qw": e.extquat[3],
        "range.zrange": st.position_m[2] * 1000.0,
        "crtp.rxRate": rx_rate, "crtp.txRate": tx_rate,
    }
    return [v[f"{var.group}.{var.name}"] for var in toc.LOG_TOC]
