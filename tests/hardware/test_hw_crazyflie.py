"""The Crazyflie through the Crazyradio (GS_CF_URI), and its estimator against the motion
capture (GS_MOCAP): what `groundstation fly` relies on before it takes off. Nothing flies here."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from drivers.crazyflie.config import log_period_ms
from drivers.crazyflie.preflight import in_toc
from helpers import wait_until

# Harmless to write on the ground and restored at once: read by the estimator only at its next
# reset (which the flight writes itself first), or rewritten by every flight's set-up.
HARMLESS_PARAMS = ("kalman.initialX", "locSrv.extPosStdDev")
MEASURE_S = 3.0


def test_connects_with_the_tables_of_contents_the_ground_station_needs(link):
    log_toc, param_toc = link.cf.log.toc, link.cf.param.toc
    for name in ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.yaw",
                 "stateEstimate.roll", "stateEstimate.pitch", "pm.vbat", "supervisor.info"):
        assert log_toc.get_element_by_complete_name(name) is not None, f"log TOC lacks {name}"
    for name in ("stabilizer.estimator", "locSrv.extPosStdDev", "kalman.resetEstimation"):
        assert in_toc(param_toc, name), f"param TOC lacks {name}"
    print(f"connected in {link.connect_s:.2f} s after {link.attempts} attempt(s); "
          f"{len(list(log_toc.toc))} log groups, {len(list(param_toc.toc))} param groups; "
          f"initial pose params: {all(in_toc(param_toc, n) for n in ('kalman.initialX', 'kalman.initialYaw'))}")


def test_a_parameter_round_trip_is_echoed_and_restored(link):
    name = next((n for n in HARMLESS_PARAMS if in_toc(link.cf.param.toc, n)), None)
    if name is None:
        pytest.skip(f"none of {HARMLESS_PARAMS} in this firmware's param TOC")
    original = float(link.cf.param.get_value(name))
    probe = original + 0.125 if abs(original) < 1.0 else original * 0.5
    try:
        echoed = float(link.set_param(name, probe))
        assert echoed == pytest.approx(probe, rel=1e-6, abs=1e-6)
        assert float(link.cf.param.get_value(name)) == pytest.approx(probe, rel=1e-6, abs=1e-6)
    finally:
        restored = float(link.set_param(name, original))
    assert restored == pytest.approx(original, rel=1e-6, abs=1e-6)


def test_log_blocks_run_at_their_configured_rates(link):
    """The state block at `link.log_state_hz` on the Crazyflie's clock (its ticks), and arriving
    at 80-105 % of it over the radio (a healthy link loses a few); battery and supervisor too."""
    cfg = link.config
    period_ms = log_period_ms(cfg.log_state_hz)
    assert wait_until(lambda: link.state_samples(0), 5.0), "no state log"
    seq0 = link.state_samples(0)[-1].seq
    t0 = time.monotonic()
    time.sleep(MEASURE_S)
    samples = link.state_samples(seq0)
    elapsed = time.monotonic() - t0
    arrived = samples[-1].seq - seq0
    rate = arrived / elapsed
    steps = np.diff([s.tick_ms for s in samples]) % (1 << 24)
    print(f"state block: {rate:.1f} packets/s of {1000.0 / period_ms:.0f} configured, median tick step "
          f"{np.median(steps):.0f} ms; link quality {link.health().link_quality}, latency {link.health().latency_ms} ms")
    assert np.median(steps) == period_ms
    assert 0.8 * 1000.0 / period_ms <= rate <= 1.05 * 1000.0 / period_ms
    assert link.battery() is not None and 3.0 < link.battery()[0] < 4.3
    assert link.supervisor_info() is not None


def test_the_estimator_faces_the_way_the_motion_capture_says_after_the_reset(link, mocap, fresh_pose):
    """The pre-flight of `groundstation fly`: forward the mocap, set the Kalman estimator up,
    write kalman.initialX/Y/Z/Yaw from the mocap pose, reset, then compare (drivers/crazyflie/yaw.py)."""
    pose = fresh_pose(mocap, link.config.mocap_max_age_s)
    link.forward_mocap(mocap)
    link.setup_estimator()
    written = link.set_initial_pose(pose)
    reset_s = link.reset_estimator()
    pose = fresh_pose(mocap, link.config.mocap_max_age_s)
    yaw_err, tilt_err = link.check_attitude(pose)       # raises PreflightError beyond the bounds
    est = link.state()
    print(f"initial pose written: {written}; reset in {reset_s:.2f} s; yaw {yaw_err:+.1f} deg, tilt "
          f"{tilt_err:.1f} deg off the mocap; estimate {np.round(est.position_m, 3)} vs mocap "
          f"{np.round(pose.position_m, 3)}")
    assert abs(yaw_err) <= link.config.max_yaw_error_deg and tilt_err <= link.config.max_tilt_error_deg
    assert np.linalg.norm(est.position_m - pose.position_m) < 0.05
    assert link.forwarder.sent > 0 and math.isfinite(link.health().extpos_rate_hz)
