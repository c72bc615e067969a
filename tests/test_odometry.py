"""Planar visual odometry: geometry on exact projections, and the real front end on rendered
frames (tracks on texture, reports lost on a plain floor and dead-reckons with growing error)."""
import math

import cv2
import numpy as np
import pytest

from groundstation.camera_model import CameraModel
from groundstation.config import load_config
from groundstation.odometry import (LOST, TRACKED, UNINITIALISED, OdometryParams, PlanarOdometry,
                                    estimate_translation, floor_points, project_floor, tilt_acceleration_xy)
from groundstation.rotations import matrix_from_rpy
from groundstation.vision import FeatureTracker

CAM = CameraModel.pinhole_from_fov(720, 480, 120.0)


def tilt(roll_rad, pitch_rad, yaw_rad=0.0):
    return matrix_from_rpy(roll_rad, pitch_rad, yaw_rad)


def test_floor_points_round_trip_and_tilt_acceleration():
    R = tilt(0.1, -0.15, 0.4)
    rel = np.random.default_rng(2).uniform(-1, 1, (30, 2))
    px = project_floor(rel, CAM, R, 1.2)
    back, ok = floor_points(px, CAM, R, 1.2)
    assert ok.all() and np.allclose(back, rel, atol=1e-9)
    # Pitching nose down (positive pitch about body y) tilts thrust toward +x: accelerating forward.
    assert tilt_acceleration_xy(tilt(0.0, 0.1))[0] == pytest.approx(9.81 * math.tan(0.1), rel=1e-6)


def test_translation_recovered_under_tilt_and_height_change():
    rng = np.random.default_rng(3)
    for _ in range(20):
        floor = rng.uniform(-1.5, 1.5, (60, 2))             # world points around the camera
        c0 = rng.uniform(-0.2, 0.2, 2)
        delta = rng.uniform(-0.03, 0.03, 2)
        R0, R1 = tilt(*rng.uniform(-0.2, 0.2, 2)), tilt(*rng.uniform(-0.2, 0.2, 2))
        h0, h1 = 1.0, 1.0 + rng.uniform(-0.02, 0.02)
        px0 = project_floor(floor - c0, CAM, R0, h0)
        px1 = project_floor(floor - c0 - delta, CAM, R1, h1)
        inside = ((px0 >= 0) & (px0 < [720, 480])).all(1) & ((px1 >= 0) & (px1 < [720, 480])).all(1)
        est, agree, res = estimate_translation(px0[inside], px1[inside], CAM, R0, R1, h0, h1, 2.0)
        assert np.allclose(est, delta, atol=1e-6)
        assert agree.all() and res.max() < 1e-3


def test_inconsistent_inliers_are_lost_consistent_ones_tracked():
    rng = np.random.default_rng(4)
    odo = PlanarOdometry(OdometryParams(min_inliers=15), CAM, seed=0)
    odo.reset([0.0, 0.0], 0.0)
    floor = rng.uniform(-1, 1, (40, 2))
    px0 = project_floor(floor, CAM, np.eye(3), 1.0)
    assert odo.update(0.0, px0, px0, np.eye(3), 1.0).status == UNINITIALISED
    px1 = project_floor(floor - [0.013, 0.0], CAM, np.eye(3), 1.0)
    r = odo.update(1 / 30, px1, px0, np.eye(3), 1.0)
    assert r.status == TRACKED and r.position_xy_m == pytest.approx([0.013, 0.0], abs=1e-6)
    # Every feature moving its own way (what noise corners do): no consensus -> lost.
    px2 = px1 + rng.normal(0, 15, px1.shape)
    r = odo.update(2 / 30, px2, px1, np.eye(3), 1.0)
    assert r.status == LOST and r.n_agree < 15
    # Too few inliers, even perfect ones -> lost.
    r = odo.update(3 / 30, px1[:10], px1[:10], np.eye(3), 1.0)
    assert r.status == LOST


# ---- real front end on rendered frames -----------------------------------------------------
RES_M = 0.005


def textured_floor(seed=0, size_px=(1600, 3000)):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur((rng.random(size_px) * 255).astype(np.float32), (0, 0), 1.5)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def render_level(floor, x_m, y_m, h_m, rng, noise=3.0):
    """Level camera at (x, y, h) over `floor` (origin at its lower-left pixel, north up)."""
    f, cx, cy = CAM.K[0, 0], CAM.K[0, 2], CAM.K[1, 2]
    # Default mount: image up = body +x, image right = body -y. Pixel (u, v) sees
    # X = x - h (v - cy) / f, Y = y - h (u - cx) / f; floor col = X / res, row = H-1 - Y / res.
    k = h_m / f / RES_M
    rows = floor.shape[0]
    A = np.array([[0.0, -k, (x_m + h_m * cy / f) / RES_M],          # floor col from (u, v)
                  [k, 0.0, rows - 1 - (y_m + h_m * cx / f) / RES_M]])  # floor row from (u, v)
    img = cv2.warpAffine(floor, A, (720, 480), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                         borderValue=60)
    return np.clip(img + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)


def fly(floor, n_frames=45, v_mps=(0.4, 0.1), seed=0):
    cfg = load_config()
    tracker = FeatureTracker.from_config(cfg, CAM)
    odo = PlanarOdometry.from_config(cfg, CAM, seed=seed)
    odo.reset([2.0, 3.0], 0.0, v_mps)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_frames):
        t = k / 30
        x, y = 2.0 + v_mps[0] * t, 3.0 + v_mps[1] * t
        fe = tracker.process(render_level(floor, x, y, 1.0, rng), t)
        out.append((odo.update(t, fe.inliers_px, fe.prev_inliers_px, np.eye(3), 1.0), (x, y)))
    return out


def test_tracks_on_textured_floor_with_the_real_front_end():
    out = fly(textured_floor())
    statuses = [r.status for r, _ in out[1:]]
    assert statuses.count(TRACKED) == len(statuses)
    r, (x, y) = out[-1]
    assert np.hypot(r.position_xy_m[0] - x, r.position_xy_m[1] - y) < 0.02
    assert r.velocity_xy_mps == pytest.approx([0.4, 0.1], abs=0.05)


def test_lost_on_plain_floor_and_drift_grows():
    plain = np.full((1600, 3000), 128, np.uint8)
    out = fly(plain, n_frames=60)
    assert all(r.status == LOST for r, _ in out[1:])
    lost_for = [r.lost_for_s for r, _ in out[1:]]
    assert lost_for == sorted(lost_for) and lost_for[-1] > 1.8
    assert out[-1][0].sigma_m > out[5][0].sigma_m > 0
    # Dead-reckoning moved on roughly the last velocity (0.4, 0.1) m/s, not frozen in place.
    r, (x, y) = out[-1]
    assert r.position_xy_m[0] > 2.5


# ---- frame gaps: dead reckoning through the vehicle's attitude samples -----------------------
def lost_gap(attitudes, tilt_at_frame_deg=5.0, gap_s=2.0, seed=0):
    """A tracked hover at rest, then the next frame 2 s later, lost (too few inliers), with the
    vehicle tilted `tilt_at_frame_deg` at that frame; returns the position change [m]."""
    floor = np.random.default_rng(seed).uniform(-1, 1, (40, 2))
    odo = PlanarOdometry(OdometryParams(lost_accel_bias_mps2=0.0), CAM, seed=seed)    # the tilt alone
    odo.reset([1.0, 2.0], 0.0)
    px = project_floor(floor, CAM, np.eye(3), 1.0)
    odo.update(0.0, px, px, np.eye(3), 1.0)
    odo.update(1 / 30, px, px, np.eye(3), 1.0)                       # tracked, at rest
    R_gap = tilt(0.0, math.radians(tilt_at_frame_deg))
    r = odo.update(1 / 30 + gap_s, px[:5], px[:5], R_gap, 1.0, attitudes=attitudes)
    assert r.status == LOST
    return r.position_xy_m - [1.0, 2.0]


def test_a_2s_gap_is_dead_reckoned_through_the_attitude_samples_not_one_tilt():
    t0 = 1 / 30
    # the vehicle hovered level through the gap and tipped only in its last 50 ms
    ts = t0 + np.arange(1, 200) * 0.01
    samples = [(t, tilt(0.0, math.radians(5.0) if t > t0 + 1.95 else 0.0)) for t in ts]
    moved = lost_gap(samples)
    assert np.hypot(*moved) < 0.01          # one 5 deg tilt extrapolated over 2 s: 1.7 m
    # a real acceleration inside the gap is integrated: 2 deg nose down for the whole gap
    a = 9.81 * math.tan(math.radians(2.0))
    moved = lost_gap([(t, tilt(0.0, math.radians(2.0))) for t in ts], tilt_at_frame_deg=2.0)
    assert moved[0] == pytest.approx(0.5 * a * 2.0 ** 2, rel=0.05) and abs(moved[1]) < 1e-3


def test_a_gap_without_attitude_samples_is_crossed_at_constant_velocity():
    assert np.hypot(*lost_gap(None)) < 1e-9           # at rest before: still at rest, not 1.7 m off


# ---- an attitude looked up at a wrong time ---------------------------------------------------
def test_the_image_corrects_a_slightly_mis_timed_attitude_but_not_garbage():
    rng = np.random.default_rng(5)
    floor = rng.uniform([-1.1, -1.7], [1.1, 1.7], (100, 2))          # the whole 120 deg view
    R0, R1 = tilt(0.02, 0.03), tilt(0.025, 0.04)                   # the truth at the two exposures
    px0 = project_floor(floor, CAM, R0, 1.0)
    px1 = project_floor(floor - [0.012, 0.004], CAM, R1, 1.0)
    inside = ((px0 >= 0) & (px0 < [720, 480])).all(1) & ((px1 >= 0) & (px1 < [720, 480])).all(1)
    px0, px1 = px0[inside], px1[inside]
    R1_given = tilt(0.025 + math.radians(1.0), 0.04)               # looked up ~20 ms off at 0.9 rad/s

    def second_frame(refine_deg, cur):
        odo = PlanarOdometry(OdometryParams(attitude_refine_deg=refine_deg), CAM)
        odo.reset([0.0, 0.0], 0.0)
        odo.update(0.0, px0, px0, R0, 1.0)
        return odo.update(1 / 30, cur, px0, R1_given, 1.0)

    assert second_frame(0.0, px1).status == LOST                   # the residuals at the edges > 2 px
    r = second_frame(2.0, px1)
    assert r.status == TRACKED and r.position_xy_m == pytest.approx([0.012, 0.004], abs=0.003)
    noise = px1 + rng.normal(0, 15, px1.shape)                     # what noise corners do
    assert second_frame(2.0, noise).status == LOST
