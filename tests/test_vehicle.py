"""The simulated vehicle's response to hover setpoints (shared by the batch simulator and the
simulated Crazyflie): what a user sees the drone do for a command."""
import math

import numpy as np
import pytest

from drivers.sim.vehicle import SimVehicle, VehicleParams, attitude_step_matrices

DT = 0.005
QUIET = VehicleParams(disturbance_mps2=0.0)


def fly(v: SimVehicle, seconds: float) -> None:
    for _ in range(int(round(seconds / DT))):
        v.step(DT)


def airborne(params=QUIET, yaw_deg=0.0, seed=0) -> SimVehicle:
    v = SimVehicle(params, yaw_deg=yaw_deg, seed=seed)
    v.command_hover(0.0, 0.0, 1.0)
    fly(v, 6.0)
    return v


def test_climbs_to_the_commanded_height_and_holds_it():
    v = SimVehicle(QUIET)
    v.command_hover(0.0, 0.0, 1.0)
    fly(v, 1.0)
    assert 0.3 < v.state.position_m[2] < 0.9          # climb-rate limited, not a jump
    fly(v, 5.0)
    assert v.state.position_m[2] == pytest.approx(1.0, abs=0.01)


def test_velocity_loop_still_tracks_through_the_attitude_lag():
    v = airborne()
    v.command_hover(0.3, 0.0, 1.0)
    fly(v, QUIET.tau_xy_s)
    # slower than the bare first-order loop (63 % by tau): the tilt has to build up first
    assert 0.3 * 0.45 < v.state.velocity_mps[0] < 0.3 * (1 - math.exp(-1))
    fly(v, 2.0)
    assert v.state.velocity_mps[0] == pytest.approx(0.3, abs=0.005)
    x0 = v.state.position_m[0]
    fly(v, 2.0)
    assert v.state.position_m[0] - x0 == pytest.approx(0.6, abs=0.01)
    assert abs(v.state.pitch_rad) < 1e-3 and abs(v.state.roll_rad) < 1e-3     # level in cruise


def test_speed_and_acceleration_limits():
    v = airborne()
    v.command_hover(5.0, 0.0, 1.0)
    for _ in range(200):
        prev = v.state.velocity_mps[:2].copy()
        v.step(DT)
        # the tilt overshoots its command by ~3 % (zeta 0.75)
        assert np.linalg.norm(v.state.velocity_mps[:2] - prev) / DT <= 1.05 * QUIET.max_accel_mps2
    fly(v, 3.0)
    assert np.linalg.norm(v.state.velocity_mps[:2]) == pytest.approx(QUIET.max_speed_mps, abs=1e-3)


def test_body_velocity_is_rotated_by_yaw():
    v = airborne(yaw_deg=90.0)
    v.command_hover(0.3, 0.0, 1.0)                     # forward = world +y when yawed 90 deg
    fly(v, 3.0)
    assert v.state.velocity_mps[:2] == pytest.approx([0.0, 0.3], abs=0.005)
    assert v.state.velocity_body_mps[:2] == pytest.approx([0.3, 0.0], abs=0.005)


def test_accelerating_forward_tilts_the_nose_down_after_a_lag():
    v = airborne()
    v.command_hover(0.5, 0.0, 1.0)
    v.step(DT)
    assert 0.0 < v.state.R_world_from_body[0, 2] < 0.005          # one step: barely started
    fly(v, 0.1)
    R = v.state.R_world_from_body
    assert R[0, 2] > 0.05                               # thrust axis leans toward +x
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)


def step_response(dt_s: float, seconds: float = 1.0):
    """Pitch [rad] after each step, for a pitch command of 0.1 rad held from t = 0."""
    Ad, Bd = attitude_step_matrices(QUIET, dt_s)
    x, out = np.zeros(2), []
    for _ in range(int(round(seconds / dt_s))):
        x = Ad @ x + Bd * 0.1
        out.append(x[0])
    return np.arange(1, len(out) + 1) * dt_s, np.array(out)


@pytest.mark.parametrize("dt_s", [0.005, 0.001, 0.02])
def test_attitude_step_response_is_a_crazyflies(dt_s):
    """DESIGN.md "Attitude response" (crazyflow so_rpy cf2x_L250): DC gain 0.92, 10-90 % rise
    ~0.1 s, 2 % settling ~0.25 s, a few % overshoot; the same at any physics step (exact ZOH)."""
    t, y = step_response(dt_s)
    final = 0.1 * 448.0 / 485.9
    assert y[-1] == pytest.approx(final, rel=1e-4)
    rise = t[np.argmax(y >= 0.9 * final)] - t[np.argmax(y >= 0.1 * final)]
    settle = t[np.nonzero(np.abs(y - final) > 0.02 * final)[0][-1] + 1]
    assert 0.08 <= rise <= 0.12
    assert 0.2 <= settle <= 0.3
    assert 0.01 < y.max() / final - 1 < 0.05


def test_tilt_lags_the_command_in_flight():
    """A velocity step: the commanded tilt jumps, the actual one follows ~0.05-0.1 s later."""
    v = airborne()
    v.command_hover(0.4, 0.0, 1.0)
    pitch = []
    for _ in range(100):
        v.step(DT)
        pitch.append(v.state.pitch_rad)
    cmd0 = math.atan(0.4 / QUIET.tau_xy_s / 9.81)        # the first command (no velocity yet)
    i_half = int(np.argmax(np.array(pitch) >= 0.5 * cmd0))
    assert 0.03 <= (i_half + 1) * DT <= 0.08                 # half way only after tens of ms
    assert max(pitch) < cmd0                                  # the velocity builds meanwhile


def test_level_out_stops_horizontal_control_but_keeps_height():
    v = airborne()
    v.command_hover(0.4, 0.0, 1.0)
    fly(v, 2.0)
    v.level_out()
    fly(v, 1.0)
    speed = v.state.velocity_mps[0]
    assert 0.1 < speed < 0.4                            # drifts on, decaying by drag only
    assert v.state.position_m[2] == pytest.approx(1.0, abs=0.02)


def test_motors_off_falls_to_the_floor_and_stays():
    v = airborne()
    v.motors_off()
    fly(v, 1.0)
    assert v.state.position_m[2] == 0.0 and np.allclose(v.state.velocity_mps, 0.0)


def test_deterministic_for_a_seed_with_disturbances():
    def run(seed):
        v = airborne(VehicleParams(), seed=seed)
        v.command_hover(0.3, 0.1, 1.0)
        fly(v, 2.0)
        return v.state.position_m.copy()
    assert np.array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))
