"""Simulated camera: geometry through the camera model, sensor noise, blur, faults, and the
30 Hz capture grid with its latency line, in simulated time; the analog link's artifacts
(band-limited snow, weak signal, drifting interference bands, rolling sync loss, the receiver's
screens, repeats and drops by probability, colour and a UVC receiver's MJPEG) as modelled."""
import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from drivers.sim.analog import Fault
from drivers.sim.camera import SimCamera, SimCameraParams, SimCameraSource
from drivers.sim.world import World
from groundstation.camera_model import CameraModel
from groundstation.config import ConfigError, load_config
from groundstation.interfaces import Pose
from groundstation.timebuffer import PoseBuffer

CAM = CameraModel.pinhole_from_fov(720, 480, 120.0)
F = CAM.K[0, 0]
PP = CAM.principal_point_px
LEVEL = np.eye(3)
BG = 60


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def mark_world(marks_xy=((0.0, 0.0),), radius_m=0.015, gray=BG):
    """6 m x 6 m floor centred on the origin, 5 mm/px, bright discs at the given points."""
    f = np.full((1200, 1200), gray, np.uint8)
    w = World("marks", None, f, 0.005, (-3.0, -3.0), (0.0, 0.0, 0.0))
    for xy in marks_xy:
        u, v = w.world_to_pixel(xy)
        cv2.circle(f, (int(round(u * 16)), int(round(v * 16))), int(radius_m / 0.005 * 16), 255, -1, cv2.LINE_AA, 4)
    f.setflags(write=False)
    return World("marks", None, f, 0.005, (-3.0, -3.0), (0.0, 0.0, 0.0))


def centroid(img, near, half=25):
    """Centroid of the bright blob in a window around `near` [px]."""
    u0, v0 = int(near[0]) - half, int(near[1]) - half
    win = np.clip(img[v0:v0 + 2 * half + 1, u0:u0 + 2 * half + 1].astype(float) - BG, 0, None)
    ys, xs = np.mgrid[: win.shape[0], : win.shape[1]]
    return np.array([(win * xs).sum() / win.sum() + u0, (win * ys).sum() / win.sum() + v0])


def quiet(**kw):
    return SimCameraParams(noise_sigma=0.0, **kw)


# ---- geometry ---------------------------------------------------------------------------
@pytest.mark.parametrize("h", [0.6, 1.0, 1.5])
def test_mark_below_is_at_the_principal_point_and_forward_motion_moves_it_down(h):
    cam = SimCamera(mark_world(), CAM, quiet())
    below = centroid(cam.render_clean(LEVEL, np.array([0.0, 0.0, h])), PP)
    assert below == pytest.approx(PP, abs=0.1)
    # 0.1 m forward (body +x at yaw 0): the mark moves f 0.1 / h px toward the image bottom.
    ahead = centroid(cam.render_clean(LEVEL, np.array([0.1, 0.0, h])), PP + [0, F * 0.1 / h])
    assert ahead - below == pytest.approx([0.0, F * 0.1 / h], abs=0.1)
    # 0.1 m to the left (body +y): image right is body -y, so the mark moves right.
    left = centroid(cam.render_clean(LEVEL, np.array([0.0, 0.1, h])), PP + [F * 0.1 / h, 0])
    assert left - below == pytest.approx([F * 0.1 / h, 0.0], abs=0.1)


def test_yaw_turns_the_picture():
    # Yawed 90 deg, body +x is world +y: moving 0.1 m north moves the mark toward the bottom.
    cam = SimCamera(mark_world(), CAM, quiet())
    img = cam.render_clean(rot_z(math.pi / 2), np.array([0.0, 0.1, 1.0]))
    assert centroid(img, PP + [0, F * 0.1]) == pytest.approx(PP + [0, F * 0.1], abs=0.1)


def test_pitch_and_roll_move_the_mark_the_expected_way():
    cam = SimCamera(mark_world(), CAM, quiet())
    a = math.radians(10.0)
    # Nose down (a quadrotor accelerating forward): the camera looks back, the mark below
    # moves toward the image top by f tan(a).
    pitched = centroid(cam.render_clean(rot_y(a), np.array([0.0, 0.0, 1.0])), PP - [0, F * math.tan(a)])
    assert pitched == pytest.approx(PP - [0, F * math.tan(a)], abs=0.25)
    # Rolled right (left side up): the camera looks left, the mark moves toward the image right.
    rolled = centroid(cam.render_clean(rot_x(a), np.array([0.0, 0.0, 1.0])), PP + [F * math.tan(a), 0])
    assert rolled == pytest.approx(PP + [F * math.tan(a), 0], abs=0.25)


def test_render_agrees_with_the_camera_model_projection_with_distortion():
    """Random poses and a distorted lens: each mark lands where CameraModel.project_cam says."""
    rng = np.random.default_rng(4)
    grid = np.array([(x, y) for x in (-0.6, -0.2, 0.2, 0.6) for y in (-0.6, -0.2, 0.2, 0.6)])
    marks = [tuple(m) for m in grid + rng.uniform(-0.05, 0.05, grid.shape)]   # >= 0.3 m apart
    world = mark_world(marks)
    lens = replace(CAM, dist=np.array([-0.2, 0.04, 0.001, -0.001, 0.0]), distortion_model="plumb_bob")
    for model in (CAM, lens):
        cam = SimCamera(world, model, quiet())
        for _ in range(3):
            R = rot_z(rng.uniform(-math.pi, math.pi)) @ rot_y(rng.uniform(-0.2, 0.2)) @ rot_x(rng.uniform(-0.2, 0.2))
            p = np.array([*rng.uniform(-0.2, 0.2, 2), rng.uniform(0.8, 1.3)])
            img = cam.render_clean(R, p)
            for m in marks:
                uv = cam.project_floor_point(m, R, p)
                if 30 < uv[0] < 690 and 30 < uv[1] < 450:
                    assert centroid(img, uv, 12) == pytest.approx(uv, abs=0.35)


def test_pixels_a_distortion_model_cannot_reach_show_the_outside_grey():
    # k1 = -0.1 on a 120 deg pinhole K folds back at normalised radius 1.22: the corners of
    # the frame have no ray; they must not show floor.
    lens = replace(CAM, dist=np.array([-0.1, 0.0, 0.0, 0.0, 0.0]), distortion_model="plumb_bob")
    cam = SimCamera(mark_world((), gray=150), lens, quiet(outside_gray=40))
    img = cam.render_clean(LEVEL, np.array([0.0, 0.0, 1.0]))
    assert img[0, 0] == 40 and img[479, 719] == 40 and img[240, 360] == 150


def test_outside_the_floor_is_uniform_dark_grey_and_above_the_horizon_too():
    world = mark_world(gray=150)
    cam = SimCamera(world, CAM, SimCameraParams(outside_gray=40, noise_sigma=3.0))
    far = cam.render_clean(LEVEL, np.array([10.0, 10.0, 1.0]))
    assert np.all(far == 40)
    assert abs(cam.render(LEVEL, np.array([10.0, 10.0, 1.0])).mean() - 40) < 0.2
    # Pitched 70 deg nose down: the image bottom looks back above the horizon; those rays see the
    # outside grey, the rest the floor (grey 150), nothing else.
    a = math.radians(70)
    img = cam.render_clean(rot_y(a), np.array([0.0, 0.0, 1.0]))
    sky = np.arange(480) > PP[1] + F * math.tan(math.pi / 2 - a) + 2     # the bottom looks back
    assert sky.any() and np.all(img[sky] == 40) and np.all(img[:150] == 150)
    assert set(np.unique(img)) <= set(range(40, 151))


def test_landed_camera_still_renders():
    cam = SimCamera(mark_world(), CAM, quiet())
    img = cam.render_clean(LEVEL, np.array([0.0, 0.0, 0.0]))
    assert img.shape == (480, 720) and img.max() == 255          # the mark fills the view


def test_high_camera_samples_a_coarser_level_without_aliasing():
    # A fine checker (1 px = 5 mm squares) seen from 4 m: ~19 mm per image pixel. Point
    # sampling would alias into a loud random pattern; the pyramid gives a flat mean grey.
    f = ((np.indices((1200, 1200)).sum(axis=0) % 2) * 200 + 28).astype(np.uint8)
    cam = SimCamera(World("c", None, f, 0.005, (-3.0, -3.0), (0, 0, 0)), CAM, quiet())
    img = cam.render_clean(LEVEL, np.array([0.0, 0.0, 4.0]))[180:300, 280:440].astype(float)
    assert abs(img.mean() - 128) < 3 and img.std() < 6


# ---- noise and blur ----------------------------------------------------------------------
def test_noise_is_new_every_frame_and_seeded():
    world = mark_world((), gray=128)
    cam = SimCamera(world, CAM, SimCameraParams(noise_sigma=3.0), seed=7)
    pose = (LEVEL, np.array([1.0, 1.0, 1.0]))
    a, b = (cam.render(*pose).astype(float) for _ in range(2))
    d = a - b
    assert d.std() == pytest.approx(3.0 * math.sqrt(2), rel=0.1) and abs(d.mean()) < 0.05
    assert abs(a.mean() - 128) < 0.1 and np.corrcoef(a.ravel(), b.ravel())[0, 1] < 0.02
    again = SimCamera(world, CAM, SimCameraParams(noise_sigma=3.0), seed=7)
    other = SimCamera(world, CAM, SimCameraParams(noise_sigma=3.0), seed=8)
    assert np.array_equal(again.render(*pose), a.astype(np.uint8))
    assert not np.array_equal(other.render(*pose), a.astype(np.uint8))


def test_motion_blur_smears_along_the_image_motion():
    cam = SimCamera(mark_world(radius_m=0.004), CAM, quiet())
    p = np.array([0.0, 0.0, 1.0])
    sharp = cam.render(LEVEL, p)
    # Flying forward 0.05 m during the exposure: the content moves 10 px down the image.
    blurred = cam.render(LEVEL, p, exposure_start=(LEVEL, p - [0.05, 0.0, 0.0]))

    def spread(img):
        win = np.clip(img[200:280, 320:400].astype(float) - BG, 0, None)
        ys, xs = np.mgrid[:80, :80]
        m = win.sum()
        cx, cy = (win * xs).sum() / m, (win * ys).sum() / m
        return math.sqrt((win * (xs - cx) ** 2).sum() / m), math.sqrt((win * (ys - cy) ** 2).sum() / m), cy

    su, sv, cy_sharp = spread(sharp)
    bu, bv, cy_blur = spread(blurred)
    assert bv > 2.0 * sv and bu == pytest.approx(su, rel=0.2)
    assert cy_blur < cy_sharp - 3          # the average over the exposure lies behind the end


# ---- timing, latency, faults -------------------------------------------------------------
def run(cam, t_end_s=2.0, dt_s=0.005, speed_mps=0.0):
    """Poll like the batch runner: vehicle moving along +x at 1 m; returns (t_poll, frame)."""
    hist, out, t = PoseBuffer(), [], 0.0
    hist.add(Pose(0.0, np.array([0.0, 0.0, 1.0])))
    while t < t_end_s - 1e-9:
        t = round(t + dt_s, 9)
        hist.add(Pose(t, np.array([speed_mps * t, 0.0, 1.0])))
        out += [(t, f) for f in cam.poll(t, hist.attitude_position_at)]
    return out


def test_frames_are_captured_on_the_30hz_grid_and_delivered_after_the_latency():
    # stamp="capture" (the oracle) shows the capture grid; the default stamps the delivery
    cam = SimCamera(mark_world(), CAM, SimCameraParams(latency_s=0.150, latency_jitter_s=0.010, stamp="capture"),
                    seed=1)
    got = run(cam, 3.0)
    grabbed = run(SimCamera(mark_world(), CAM, SimCameraParams(latency_s=0.150, latency_jitter_s=0.010), seed=1), 3.0)
    assert [f.seq for _, f in grabbed] == [f.seq for _, f in got]
    assert all(0.0 <= t - f.t_s < 0.005 + 1e-9 for t, f in grabbed)   # stamped on arrival, like a grabber
    seqs = [f.seq for _, f in got]
    assert seqs == list(range(len(seqs))) and len(seqs) >= 85      # (3.0 - 0.15) * 30 = 85.5
    assert all(f.t_s == pytest.approx(f.seq / 30.0) for _, f in got)
    lat = np.array([t - f.t_s for t, f in got])
    assert lat.mean() == pytest.approx(0.150 + 0.0025, abs=0.006)  # + half a poll step
    assert lat.min() >= 0.150 - 0.030 and lat.max() <= 0.150 + 0.030 + 0.005
    assert lat.std() > 0.004                                        # jitter is there
    assert all(a[0] <= b[0] for a, b in zip(got, got[1:]))          # first in, first out


def test_frame_shows_the_pose_at_capture_time_not_at_delivery():
    cam = SimCamera(mark_world(), CAM, quiet(latency_s=0.2, latency_jitter_s=0.0))
    got = run(cam, 1.0, speed_mps=0.3)
    for _, f in got[:10]:
        expected = PP + [0.0, F * 0.3 * f.seq / 30.0]               # mark at x = 0, camera at 0.3 t_capture
        assert centroid(f.image, expected) == pytest.approx(expected, abs=0.3)


def test_the_latency_line_is_deterministic_for_a_seed():
    a = run(SimCamera(mark_world(), CAM, SimCameraParams(), seed=3), 1.5)
    b = run(SimCamera(mark_world(), CAM, SimCameraParams(), seed=3), 1.5)
    assert [(t, f.t_s, f.seq) for t, f in a] == [(t, f.t_s, f.seq) for t, f in b]
    assert all(np.array_equal(x.image, y.image) for (_, x), (_, y) in zip(a, b))


def test_zero_latency_delivers_at_capture_and_stamp_delivery_stamps_the_arrival():
    now = run(SimCamera(mark_world(), CAM, quiet(latency_s=0.0, latency_jitter_s=0.0)), 0.5)
    assert all(t - f.t_s < 0.005 + 1e-9 for t, f in now) and len(now) == 16
    late = run(SimCamera(mark_world(), CAM, quiet(latency_s=0.1, latency_jitter_s=0.0, stamp="delivery")), 0.5)
    assert all(f.t_s == pytest.approx(f.seq / 30.0 + 0.1) for _, f in late)


def test_dropout_snow_and_frozen_faults():
    params = quiet(latency_s=0.0, latency_jitter_s=0.0,
                   faults=(("dropout", 0.5, 0.7), ("snow", 1.0, 1.2), ("frozen", 1.5, 1.8)))
    cam = SimCamera(mark_world((), gray=128), CAM, replace(params, noise_sigma=3.0), seed=2)
    got = {f.seq: f for _, f in run(cam, 2.2, speed_mps=0.3)}
    t = lambda k: k / 30.0
    # dropout: those capture times never arrive; the sequence shows the gap
    assert all((k in got) != (0.5 <= t(k) < 0.7) for k in range(60))
    # snow: loud static with hundreds of strong corners, unlike the plain floor
    for k in range(30, 36):
        img = got[k].image if not 1.0 <= t(k) < 1.2 else None
        if img is not None:
            assert img.std() < 5
    snowy = [got[k].image for k in got if 1.0 <= t(k) < 1.2]
    assert len(snowy) == 6
    for img in snowy:
        assert img.std() > 40
        strong = cv2.goodFeaturesToTrack(img, 1000, 1e-3, 5, blockSize=3)
        eig = cv2.cornerMinEigenVal(img, 3, ksize=3)
        assert len(strong) > 300 and np.sum(eig[np.rint(strong[:, 0, 1]).astype(int),
                                              np.rint(strong[:, 0, 0]).astype(int)] > 0.005) > 200
    # frozen: bit-identical to the last good frame before it, with fresh stamps and seq
    frozen = [k for k in got if 1.5 <= t(k) < 1.8]
    last_good = max(k for k in got if t(k) < 1.5 and not 1.0 <= t(k) < 1.2)
    assert len(frozen) == 9 and all(np.array_equal(got[k].image, got[last_good].image) for k in frozen)
    assert [got[k].t_s for k in frozen] == sorted(got[k].t_s for k in frozen)
    after = [k for k in got if t(k) >= 1.8]
    assert not np.array_equal(got[after[0]].image, got[last_good].image)


def test_faults_can_be_added_at_run_time_and_bad_ones_are_refused():
    cam = SimCamera(mark_world(), CAM, quiet(latency_s=0.0, latency_jitter_s=0.0))
    cam.add_fault("dropout", 0.0, 10.0)
    assert run(cam, 0.5) == []
    with pytest.raises(ValueError):
        cam.add_fault("smoke", 0.0, 1.0)
    with pytest.raises(ValueError):
        cam.add_fault("snow", 2.0, 1.0)


# ---- the analog link (drivers/sim/analog.py) ------------------------------------------------
def texture_world(seed=3):
    from drivers.synthetic import textured_floor
    f = textured_floor(1200, 1200, seed)
    f.setflags(write=False)
    return World("tex", None, f, 0.005, (-3.0, -3.0), (0.0, 0.0, 0.0))


def frames_of(params, world, n=6, seed=5, speed_mps=0.2):
    """n captures at 30 Hz moving along +x at 1 m; [(image, truth)] (dropped captures left out)."""
    cam = SimCamera(world, CAM, params, seed=seed)
    out = []
    for k in range(n):
        f = cam.capture(k / 30.0, LEVEL, np.array([speed_mps * k / 30.0, 0.0, 1.0]))
        if f is not None:
            out.append((f.image, cam.last_truth))
    return out


def corr(a, b):
    a, b = a.astype(float).ravel() - a.mean(), b.astype(float).ravel() - b.mean()
    return float(a @ b / np.sqrt((a @ a) * (b @ b)))


def test_snow_is_smeared_along_the_lines_independent_between_them_and_scales_with_strength():
    plain = mark_world((), gray=128)
    static = {}
    for bw in (4.2e6, 1.3e6):
        img, truth = frames_of(quiet(faults=(("snow", 0.0, 9.0, 1.0),), snow_signal=0.0, luma_bandwidth_hz=bw), plain, 1)[0]
        assert truth.hit and truth.kinds == ("snow",)
        n = img.astype(float) - 128.0
        static[bw] = n
        along, across = corr(n[:, 1:], n[:, :-1]), corr(n[2:], n[:-2])
        assert abs(across) < 0.05                          # each line is its own signal
        assert along > across + 0.1                        # smeared along the line (and the line offsets)
        assert 50 < n.std() < 75                           # full-strength static, std 64 before clipping
    # A narrower video band smears the static over more pixels.
    assert corr(static[1.3e6][:, 3:], static[1.3e6][:, :-3]) > corr(static[4.2e6][:, 3:], static[4.2e6][:, :-3]) + 0.2
    faint = frames_of(quiet(faults=(("snow", 0.0, 9.0, 0.25),), snow_signal=0.0), plain, 1)[0][0].astype(float)
    assert faint.std() == pytest.approx(0.25 * static[4.2e6].std(), rel=0.15)


def test_weak_signal_mixes_picture_and_static_at_its_ratio():
    world = texture_world()
    clean = frames_of(quiet(), world, 3)
    for r in (0.25, 0.5):
        weak = frames_of(quiet(faults=(("weak", 0.0, 9.0, r),)), world, 3)
        for (c, _), (wk, truth) in zip(clean, weak):
            assert truth.hit and truth.hit_rows is None
            c, wk = c.astype(float), wk.astype(float)
            slope = ((wk - wk.mean()) * (c - c.mean())).sum() / ((c - c.mean()) ** 2).sum()
            assert slope == pytest.approx(1.0 - r, abs=0.05)           # (1 - r) of the picture is left


def test_interference_hits_drifting_bands_of_rows_and_leaves_the_others_untouched():
    world = texture_world()
    clean = frames_of(SimCameraParams(latency_s=0.0), world, 8)
    for s in (0.25, 1.0):
        hit = frames_of(SimCameraParams(latency_s=0.0, faults=(("interference", 0.0, 9.0, s),)), world, 8)
        positions = []
        for (c, _), (img, truth) in zip(clean, hit):
            rows = truth.hit_rows
            assert truth.hit and rows is not None
            assert 0.2 * s - 0.02 < rows.mean() < 0.4 * s + 0.02      # two bands of 20 s % each (may overlap)
            diff = np.abs(img.astype(int) - c.astype(int)).max(axis=1)
            touched = diff > 0
            assert touched[rows].all() and np.abs(img[rows].astype(int) - c[rows].astype(int)).mean() > 30
            assert touched.mean() < rows.mean() + 0.03                # the rest is the same picture, bit for bit
            positions.append(np.nonzero(rows)[0].min())
        assert len(set(positions)) > 4                                 # the bands drift from frame to frame


def test_lost_vertical_sync_rolls_the_picture_behind_a_black_blanking_bar():
    world = texture_world()
    clean = frames_of(quiet(), world, 8, speed_mps=0.0)
    rolled = frames_of(quiet(faults=(("sync", 0.0, 9.0, 0.5),)), world, 8, speed_mps=0.0)
    interior = {}
    for k, ((c, _), (img, truth)) in enumerate(zip(clean, rolled)):
        assert truth.kinds == ("sync",)
        bar = np.nonzero(img.mean(axis=1) <= 16.5)[0]
        if not truth.hit:                                  # rolled round to within a row of its place
            assert len(bar) <= 1
            continue
        a, b = bar.min(), bar.max() + 1
        assert len(bar) == b - a                           # one bar
        if 0 < a and b < 480:
            interior[k] = a
            assert b - a == 45                             # NTSC: 45 of 525 lines of blanking
            if b + 120 <= 480:                             # below it the picture starts again from its
                assert np.array_equal(img[b + 80:b + 120], c[80:120])   # top, once the bent lines settle
    assert len(interior) >= 2
    for i in interior:                                     # the bar climbs 44 rows a frame at strength 0.5
        for j in interior:
            assert (interior[j] - interior[i]) % 525 == (-44 * (j - i)) % 525


def test_receiver_screens_and_the_capture_colour_and_mjpeg():
    world = texture_world()
    for kind, bgr in (("blue", (220, 40, 16)), ("black", (16, 16, 16))):
        for s, std in ((0.25, 1.5), (1.0, 6.0)):
            img, truth = frames_of(quiet(color=True, faults=((kind, 0.0, 9.0, s),)), world, 1)[0]
            assert img.shape == (480, 720, 3) and truth.hit
            assert img.reshape(-1, 3).mean(axis=0) == pytest.approx(bgr, abs=3)
            assert img[..., 1].std() == pytest.approx(std, rel=0.3)    # the AV path's analog noise
    raw = frames_of(SimCameraParams(latency_s=0.0, color=True), world, 1, seed=9)[0][0]
    assert raw.shape == (480, 720, 3) and np.array_equal(raw[..., 0], raw[..., 2])   # a grey floor
    grey = frames_of(SimCameraParams(latency_s=0.0), world, 1, seed=9)[0][0]
    assert np.array_equal(raw[..., 1], grey)
    jpeg = frames_of(SimCameraParams(latency_s=0.0, color=True, mjpeg_quality=80), world, 1, seed=9)[0][0]
    err = np.abs(jpeg.astype(int) - raw.astype(int))
    assert 0.5 < err.mean() < 6 and not np.array_equal(jpeg, raw)      # a UVC receiver's MJPEG


def test_dropout_and_repeat_strength_is_a_probability():
    world = texture_world()
    kept = frames_of(quiet(faults=(("dropout", 0.0, 99.0, 0.3),)), world, 150)
    assert 0.6 < len(kept) / 150 < 0.8
    rep = frames_of(quiet(faults=(("frozen", 0.0, 99.0, 0.5),)), world, 150)
    repeats = [np.array_equal(a, b) for (a, _), (b, _) in zip(rep, rep[1:])]
    assert 0.38 < np.mean(repeats) < 0.62
    assert all(t.hit == r for r, (_, t) in zip(repeats, rep[1:]))    # the truth says which


def test_faults_are_deterministic_for_a_seed_and_combine_in_the_order_of_the_chain():
    world = texture_world()
    params = SimCameraParams(latency_s=0.0, color=True, mjpeg_quality=70,
                             faults=(("interference", 0.0, 0.2, 0.5), ("weak", 0.1, 0.3, 0.5), ("sync", 0.15, 0.3, 1.0)))
    a, b = frames_of(params, world, 10), frames_of(params, world, 10)
    assert all(np.array_equal(x, y) for (x, _), (y, _) in zip(a, b))
    assert [t.kinds for _, t in a][:6] == [("interference",)] * 3 + [("weak", "interference")] * 2 + [("weak", "interference", "sync")]
    with pytest.raises(ValueError, match="strength"):
        SimCamera(world, CAM, quiet()).add_fault("weak", 0.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="kind"):
        Fault("smoke", 0.0, 1.0)


# ---- configuration and adapters -----------------------------------------------------------
def test_params_from_the_configuration(tmp_path):
    p = SimCameraParams.from_config(load_config())
    assert (p.rate_hz, p.latency_s, p.noise_sigma, p.faults) == (30.0, 0.150, 3.0, ())
    user = tmp_path / "u.yaml"
    user.write_text("sim_camera:\n  rate_hz: 15\n  latency_ms: 120\n  faults:\n    snow: [[1, 2.5]]\n")
    p = SimCameraParams.from_config(load_config(user))
    assert (p.rate_hz, p.latency_s, p.faults) == (15.0, 0.12, (Fault("snow", 1.0, 2.5, 1.0),))
    user.write_text("sim_camera:\n  faults:\n    weak: [[1, 2, 0.5]]\n    sync: [[0, 1]]\n")
    assert SimCameraParams.from_config(load_config(user)).faults == (Fault("weak", 1.0, 2.0, 0.5), Fault("sync", 0.0, 1.0))
    user.write_text("sim_camera:\n  faults:\n    weak: [[1, 2, 1.5]]\n")
    with pytest.raises(ConfigError, match=r"sim_camera.faults.weak: expected .* 0 < strength <= 1"):
        SimCameraParams.from_config(load_config(user))
    user.write_text("sim_camera:\n  faults:\n    frozen: [[3, 1]]\n")
    with pytest.raises(ConfigError, match=r"sim_camera.faults.frozen: expected a list of \[t0_s, t1_s\]"):
        SimCameraParams.from_config(load_config(user))
    user.write_text("sim_camera:\n  stamp: exposure\n")
    with pytest.raises(ConfigError, match=r"u.yaml: sim_camera.stamp: expected one of capture, delivery"):
        load_config(user)


def test_sim_camera_source_in_real_time_with_an_injected_clock():
    now = [100.0]
    clock = lambda: now[0]

    def sleep(s):
        now[0] += s

    cam = SimCamera(mark_world(), CAM, quiet(latency_s=0.15, latency_jitter_s=0.0))
    src = SimCameraSource(cam, lambda t: (LEVEL, np.array([0.0, 0.0, 1.0])), clock, sleep)
    assert src.read(0.05) is None and now[0] == pytest.approx(100.05)     # nothing before the latency
    f = src.read(1.0)
    assert f is not None and f.seq == 0 and f.t_s == pytest.approx(100.15)     # stamped at delivery
    assert now[0] == pytest.approx(100.15, abs=1e-3)
    now[0] += 0.2                                                          # the reader was slow
    g = src.read(1.0)
    assert g.seq == 6                          # the newest frame; the five older ones are dropped
    cam.add_fault("dropout", 0.36, 5.0)
    seqs = []
    while (f := src.read(0.5)) is not None:
        seqs.append(f.seq)
    assert seqs == [7, 8, 9, 10]         # captured before the dropout (by t = 0.35), then nothing
