"""A 10 cm hop and a landing: the Crazyflie (GS_CF_URI) on the motion capture (GS_MOCAP),
through the product's pre-flight (mocap forwarded, estimator set up from the mocap pose, reset,
attitude checked) and its link's take-off, hold and landing. It flies only with
GS_ALLOW_FLIGHT=1: nothing takes off by accident. Bounded: the hold lasts HOLD_S, every wait
has a timeout, and the landing runs in `finally`, whatever raised. Clear 1 m around the drone
and keep the Crazyflie's power switch within reach."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

from helpers import wait_until

HOP_M = 0.10
HOLD_S = 2.0
MAX_FLIGHT_S = 20.0             # the whole hop, take-off to motors off


@pytest.fixture
def allowed(cf_uri, mocap_uri):
    if os.environ.get("GS_ALLOW_FLIGHT", "").strip() != "1":
        pytest.skip("GS_ALLOW_FLIGHT not set to 1: this test flies (a 10 cm hop); set GS_ALLOW_FLIGHT=1 to allow it")


def test_a_ten_centimetre_hop_holds_its_height_and_lands(allowed, link, mocap, fresh_pose):
    pose = fresh_pose(mocap, link.config.mocap_max_age_s)
    link.forward_mocap(mocap)
    link.setup_estimator()
    link.set_initial_pose(pose)
    link.reset_estimator()
    link.check_attitude(fresh_pose(mocap, link.config.mocap_max_age_s))   # refuses to take off when off
    z_floor = float(pose.position_m[2])
    target_m = z_floor + HOP_M
    heights, t_start, outcome = [], time.monotonic(), None
    try:
        link.takeoff(target_m)
        t_end = time.monotonic() + HOLD_S
        while time.monotonic() < t_end:                  # the streamer holds (no commands)
            link.check()
            p = mocap.latest()
            if p is not None:
                heights.append((p.position_m[2], np.linalg.norm(p.position_m[:2] - pose.position_m[:2])))
            time.sleep(0.02)
    finally:
        outcome = link.land()                            # whatever raised: down, motors stopped on the floor
    flight_s = time.monotonic() - t_start
    z = np.array([h for h, _ in heights[len(heights) // 2:]])     # the second half of the hold
    drift = max(d for _, d in heights)
    # motors stop below link.landing_stop_z_m (5 cm): it drops the rest, then sits where it stood
    on_floor = wait_until(lambda: abs(mocap.latest().position_m[2] - z_floor) < 0.01, 3.0, step_s=0.02)
    landed_z = mocap.latest().position_m[2]
    print(f"hop: held {np.mean(z) - z_floor:.3f} m above the floor (asked {HOP_M}), drift {drift:.3f} m, "
          f"landed at {landed_z - z_floor:+.3f} m, {flight_s:.1f} s, outcome {outcome}")
    assert outcome in ("landed", "stopped")
    assert abs(np.mean(z) - target_m) < 0.05 and drift < 0.2
    assert on_floor and flight_s < MAX_FLIGHT_S
