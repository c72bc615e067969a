"""Signal gate: on an MJPG recording of a moving textured floor with snow, a blue screen, a
black screen and a frozen stretch spliced in, exactly those stretches are rejected, by reason;
plain and coloured floors a camera really sees stay valid; thresholds come from the config.
On video rendered through the simulated analog link (drivers/sim/analog.py: band-limited
static, weak signal, partial interference, lost sync, the receiver's screens, repeats, a UVC
receiver's MJPEG) every hit frame is caught, clean video of textured and plain floor and of a
fast-moving camera passes, and a recording read back through `file:` gets the same verdicts."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.camera import CaptureSettings, open_camera
from drivers.signal_gate import GatedCamera, GateEvent, GateParams, SignalGate
from drivers.sim.camera import SimCamera, SimCameraParams
from drivers.sim.world import load_world
from drivers.synthetic import textured_floor
from groundstation.camera_model import CameraModel
from groundstation.config import ConfigError, load_config
from groundstation.interfaces import Frame
from groundstation.vision import FeatureTracker
from gate_scenes import SCENES

W, H = 720, 480


def floor_frames(n: int, seed: int = 0, noise: float = 3.0) -> list[np.ndarray]:
    """A tinted textured floor seen by a camera moving 5 px a frame, with fresh sensor noise."""
    rng = np.random.default_rng(seed)
    floor = textured_floor(H + 40, W + 5 * n + 40, seed)
    tint = np.array([0.9, 1.0, 1.08], np.float32)
    out = []
    for k in range(n):
        view = floor[20:20 + H, 5 * k:5 * k + W].astype(np.float32)[..., None] * tint
        view += rng.normal(0.0, noise, view.shape).astype(np.float32)
        out.append(np.clip(view, 0, 255).astype(np.uint8))
    return out


def snow_frame(rng) -> np.ndarray:
    """Analog static: white noise, smeared a little along the line by the link's bandwidth."""
    noise = rng.integers(0, 256, (H, W), dtype=np.uint8)
    noise = cv2.blur(noise, (2, 1))
    return cv2.cvtColor(noise, cv2.COLOR_GRAY2BGR)


def screen_frame(bgr, text: str = "NO SIGNAL") -> np.ndarray:
    img = np.zeros((H, W, 3), np.uint8)
    img[:] = bgr
    if text:
        cv2.putText(img, text, (200, 250), cv2.FONT_HERSHEY_SIMPLEX, 2.0, (255, 255, 255), 4)
    return img


# Stretches spliced into a 90-frame floor recording: (first, last inclusive, reason).
STRETCHES = [(12, 21, "snow"), (30, 39, "blank"), (48, 53, "blank"), (62, 71, "frozen")]


def write_recording(path: Path) -> list[str | None]:
    """Write the MJPG AVI; returns the expected reason per frame (None = valid)."""
    rng = np.random.default_rng(7)
    frames = floor_frames(90)
    expected: list[str | None] = [None] * 90
    for first, last, reason in STRETCHES:
        for k in range(first, last + 1):
            expected[k] = reason
            if reason == "snow":
                frames[k] = snow_frame(rng)
            elif reason == "blank":
                frames[k] = screen_frame((200, 40, 20)) if first == 30 else screen_frame((8, 8, 8), "")
            else:
                frames[k] = frames[first - 1]          # the receiver repeats the last picture
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (W, H))
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()
    return expected


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("gate") / "flight.avi"
    return path, write_recording(path)


def run_gate(path: Path, cfg: dict) -> list:
    gate = SignalGate.from_config(cfg)
    with open_camera(f"file:{path}", CaptureSettings.from_config(cfg)) as cam:
        results = []
        while (f := cam.read(0.0)) is not None:
            results.append(gate.check(f.image))
    return results, gate


def near_edge(k: int) -> bool:
    return any(abs(k - first) <= 1 or abs(k - last) <= 1 for first, last, _ in STRETCHES)


def test_gate_rejects_exactly_the_bad_stretches_by_reason(recording):
    path, expected = recording
    results, gate = run_gate(path, load_config())
    assert len(results) == len(expected)
    for k, (res, want) in enumerate(zip(results, expected)):
        if near_edge(k):
            continue                                   # a frame of slack at each edge
        assert res.reason == want, (k, res)
    inside = {r: sum(1 for k, e in enumerate(expected) if e == r) for r in ("snow", "blank", "frozen")}
    for reason, n in inside.items():
        assert n - 2 * sum(1 for *_, r in STRETCHES if r == reason) <= gate.counts.rejected[reason] <= n + 2
    assert gate.counts.checked == 90
    assert gate.counts.passed + sum(gate.counts.rejected.values()) == 90


def test_frames_a_camera_really_sees_stay_valid():
    rng = np.random.default_rng(11)
    gate = SignalGate(GateParams())
    yy, xx = np.mgrid[0:H, 0:W]
    vignette = 1.0 - 0.25 * (((xx - W / 2) / W) ** 2 + ((yy - H / 2) / H) ** 2)
    cases = {
        "plain grey floor": (118.0, 118.0, 118.0),
        "blue foam mat": (150.0, 95.0, 60.0),
        "dim floor": (40.0, 42.0, 45.0),
    }
    for name, bgr in cases.items():
        for _ in range(3):
            img = np.array(bgr, np.float32) * vignette[..., None]
            img += rng.normal(0.0, 2.0, img.shape)
            ok, buf = cv2.imencode(".jpg", np.clip(img, 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 80])
            res = gate.check(cv2.imdecode(buf, cv2.IMREAD_COLOR))
            assert res.valid, (name, res)
    for img in floor_frames(5, seed=3, noise=8.0):     # a noisy but real picture is not snow
        assert gate.check(img).valid
    weak = np.clip(0.4 * floor_frames(1)[0] + 0.6 * snow_frame(rng), 0, 255).astype(np.uint8)
    assert gate.check(weak).reason == "snow"           # picture drowned in static


def test_grey_input_is_gated_too():
    gate = SignalGate(GateParams())
    rng = np.random.default_rng(2)
    gray_floor = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in floor_frames(2)]
    assert gate.check(gray_floor[0]).valid and gate.check(gray_floor[1]).valid
    assert gate.check(rng.integers(0, 256, (H, W), dtype=np.uint8)).reason == "snow"
    assert gate.check(np.full((H, W), 5, np.uint8)).reason == "blank"
    buf = gray_floor[1].copy()
    assert gate.check(buf).valid
    buf[:] = gray_floor[1]                             # the same buffer refilled with the same picture
    assert gate.check(buf).reason == "frozen"


def test_thresholds_come_from_the_configuration(recording, tmp_path):
    path, expected = recording
    user = tmp_path / "gate.yaml"
    user.write_text("capture:\n  gate:\n    frozen_frames: 4\n    blank_min_chroma: 250.0\n")
    results, gate = run_gate(path, load_config(user))
    frozen = [k for k, r in enumerate(results) if r.reason == "frozen"]
    assert [k for k in frozen if k >= 60] == list(range(64, 72))   # the first two repeats now pass
    # The blue screen is no longer "blank"; from its fourth identical frame on it is "frozen".
    assert [k for k in frozen if 30 <= k < 40] == list(range(33, 40))
    assert all(results[k].valid for k in (30, 31, 32))
    assert gate.counts.rejected["blank"] == 6          # the black one (level 8) still is
    user.write_text("capture:\n  gate:\n    enabled: false\n")
    results, gate = run_gate(path, load_config(user))
    assert all(r.valid for r in results) and gate.counts.passed == 90


def test_bad_threshold_is_a_config_error_naming_the_key(tmp_path):
    user = tmp_path / "gate.yaml"
    user.write_text("capture:\n  gate:\n    static_band_kappa: 2.0\n")
    with pytest.raises(ConfigError, match=r"capture.gate.static_band_kappa: expected a value in \[0.0, 1.0\]"):
        load_config(user)
    user.write_text("capture:\n  gate:\n    partial: blur\n")
    with pytest.raises(ConfigError, match=r"capture.gate.partial: expected one of mask, reject"):
        load_config(user)


# ---- rendered through the simulated analog link ------------------------------------------
WORLDS = Path(__file__).resolve().parent.parent / "configs" / "worlds"


_worlds = {}


def render(scene, n, faults=(), seed=0, mjpeg_quality=80):
    """[(t_s, image, truth)]: the simulated camera in colour through a UVC receiver's MJPEG."""
    world_file, pose_at = SCENES[scene]
    if world_file not in _worlds:
        _worlds[world_file] = load_world(WORLDS / world_file)
    params = SimCameraParams(latency_s=0.0, latency_jitter_s=0.0, color=True, mjpeg_quality=mjpeg_quality,
                             faults=faults)
    cam = SimCamera(_worlds[world_file], CameraModel.pinhole_from_fov(W, H, 120.0), params, seed=seed)
    out = []
    for k in range(n):
        f = cam.capture(k / 30.0, *pose_at(k / 30.0))
        if f is not None:
            out.append((f.t_s, f.image, cam.last_truth))
    return out


def caught(res, truth) -> bool:
    """Rejected, or every row the link hit masked."""
    return not res.valid or (truth.hit_rows is not None and res.masked_rows is not None
                             and bool(res.masked_rows[truth.hit_rows].all()))


EXPECTED_REASON = {"snow": {"snow"}, "weak": {"snow"}, "interference": {None, "snow"}, "sync": {"sync"},
                   "blue": {"blank"}, "black": {"blank"}, "frozen": {"frozen"}}


@pytest.mark.parametrize("strength", [0.5, 1.0])
@pytest.mark.parametrize("kind", sorted(EXPECTED_REASON))
def test_every_artifact_of_the_analog_link_is_caught(kind, strength):
    scene = "fast" if kind in ("weak", "interference") else "textured"     # the harder scene for static
    gate = SignalGate(GateParams())
    hit = 0
    for t, img, truth in render(scene, 24, ((kind, 4 / 30.0 - 1e-6, 9.0, strength),), seed=11):
        res = gate.check(img, t)
        if truth.hit:
            hit += 1
            assert caught(res, truth), (t, truth.kinds, res)
            assert res.reason in EXPECTED_REASON[kind]
            if kind == "interference" and res.valid:                # masked, not much more than hit
                assert res.n_masked_rows <= truth.hit_rows.sum() + 60
        elif t < 4 / 30.0:
            assert res.valid and res.masked_rows is None
    assert hit >= 10


@pytest.mark.parametrize("scene", sorted(SCENES))
def test_clean_video_passes_textured_plain_and_fast(scene):
    gate = SignalGate(GateParams())
    for t, img, _ in render(scene, 60, seed=21):
        res = gate.check(img, t)
        assert res.valid and res.masked_rows is None, (scene, t, res)
    assert gate.counts.passed == 60


def test_a_fine_texture_that_looks_like_static_passes_because_it_moves_consistently():
    """Pixel-fine random texture has no spatial structure to tell it from static; moving under
    the camera, it stays itself from frame to frame, fresh static does not."""
    rng = np.random.default_rng(4)
    fine = rng.integers(40, 216, (H + 20, W + 200), dtype=np.uint8)
    gate = SignalGate(GateParams())
    results = []
    for k in range(20):
        view = fine[10:10 + H, 3 * k:3 * k + W].astype(np.float32) + rng.normal(0, 3, (H, W))
        if 10 <= k < 15:                                 # the same look, but new every frame
            view = rng.integers(40, 216, (H, W)).astype(np.float32)
        results.append(gate.check(np.clip(view, 0, 255).astype(np.uint8)))
    assert results[1].kappa > 0.8                        # spatially indistinguishable from static
    assert all(r.valid for r in results[1:10]) and all(r.valid for r in results[16:])
    assert all(r.reason == "snow" for r in results[10:15])


def test_recorded_mjpg_read_back_through_file_gets_the_same_verdicts(tmp_path):
    faults = (("snow", 0.3, 0.5, 0.5), ("interference", 0.7, 1.0, 1.0), ("sync", 1.2, 1.4, 0.5),
              ("blue", 1.6, 1.7, 1.0), ("frozen", 1.9, 2.1, 1.0), ("weak", 2.3, 2.5, 1.0))
    clip = render("textured", 80, faults, seed=5, mjpeg_quality=0)          # raw, as the receiver sends it
    path = tmp_path / "flight.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (W, H))
    assert writer.isOpened()
    for _, img, _ in clip:
        writer.write(img)
    writer.release()
    live = SignalGate(GateParams())
    expected = [live.check(img, t) for t, img, _ in clip]
    results, gate = run_gate(path, load_config())
    assert len(results) == len(expected) == 80
    for k, (a, b) in enumerate(zip(expected, results)):
        assert (a.reason, a.masked_rows is None) == (b.reason, b.masked_rows is None), k
    truth = [tr for *_, tr in clip]
    assert all(caught(r, tr) for r, tr in zip(results, truth) if tr.hit)
    assert all(r.valid and r.masked_rows is None for r, tr in zip(results, truth) if not tr.kinds)
    assert set(k for k, v in gate.counts.rejected.items() if v) == {"snow", "sync", "blank", "frozen"}
    assert gate.counts.masked_frames >= 5


@pytest.mark.parametrize("smear", ["3x3", "5px-along-the-line"])
def test_band_limited_snow_in_an_mjpg_recording_is_rejected(tmp_path, smear):
    """Issue 12 as a user met it: 30 frames of snow smeared by the video bandwidth (a 3x3 blur,
    or 5 px along the line), spliced into an MJPG recording of a moving floor: 0 of 30 were
    caught by the old test; all are, and no floor frame is lost."""
    rng = np.random.default_rng(12)
    frames = floor_frames(60, seed=2)
    for k in range(20, 50):
        noise = rng.integers(0, 256, (H, W), dtype=np.uint8)
        noise = cv2.blur(noise, (3, 3) if smear == "3x3" else (5, 1))
        frames[k] = cv2.cvtColor(noise, cv2.COLOR_GRAY2BGR)
    path = tmp_path / "snow.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (W, H))
    for f in frames:
        writer.write(f)
    writer.release()
    results, gate = run_gate(path, load_config())
    assert [r.reason for r in results[20:50]] == ["snow"] * 30
    assert all(r.valid for r in results[:20] + results[50:])


def test_masked_rows_keep_the_front_end_off_the_interference():
    clip = render("textured", 16, (("interference", 4 / 30.0 - 1e-6, 9.0, 0.5),), seed=8)
    gate = SignalGate(GateParams())
    tracker = FeatureTracker.from_config(load_config(), CameraModel.pinhole_from_fov(W, H, 120.0))
    masked_frames = 0
    for t, img, truth in clip:
        res = gate.check(img, t)
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        fr = tracker.process(gray, t, masked_rows=res.masked_rows)
        if res.masked_rows is None:
            continue
        masked_frames += 1
        rows = np.flatnonzero(res.masked_rows)
        v_detected = tracker._prev_pts.reshape(-1, 2)[:, 1]
        assert not np.isin(np.rint(v_detected).astype(int), rows).any()       # nothing detected there
        assert not np.isin(np.rint(fr.inliers_px[:, 1]).astype(int), rows).any()   # nor tracked into it
        assert fr.n_detected >= 40                                            # the rest of the floor is used
    assert masked_frames >= 10


def test_gate_events_say_when_rejecting_starts_and_stops():
    got = []
    gate = SignalGate(GateParams(), on_event=got.append)
    rng = np.random.default_rng(3)
    frames = floor_frames(12)
    for k in range(12):
        img = snow_frame(rng) if 4 <= k < 9 else frames[k]
        gate.check(img, 100.0 + k / 30.0)
    events = gate.drain_events()
    assert events == got and gate.drain_events() == []
    assert [(e.kind, e.reason, e.frames) for e in events] == [("rejecting", "snow", 0), ("passing", None, 5)]
    assert events[0].t_s == pytest.approx(100.0 + 4 / 30.0) and events[1].t_s == pytest.approx(100.0 + 9 / 30.0)
    assert events[1].duration_s == pytest.approx(5 / 30.0)


class ListSource:
    """A CameraSource over a list of frames (no I/O): read returns the next one, then None."""

    def __init__(self, images):
        self.frames = [Frame(img, 10.0 + k / 30.0, k) for k, img in enumerate(images)]

    def read(self, timeout_s):
        return self.frames.pop(0) if self.frames else None

    def close(self):
        pass


def test_gated_camera_skips_rejected_frames_and_hands_over_the_mask():
    clip = render("textured", 14, (("snow", 4 / 30.0 - 1e-6, 7 / 30.0, 1.0), ("interference", 9 / 30.0, 9.0, 0.5)),
                  seed=2)
    cam = GatedCamera(ListSource([img for _, img, _ in clip]), SignalGate(GateParams()), clock=lambda: 0.0)
    seqs, masks = [], []
    while (f := cam.read(1.0)) is not None:
        seqs.append(f.seq)
        masks.append(cam.last_verdict.masked_rows is not None)
    assert seqs == [0, 1, 2, 3] + list(range(7, 14))           # the snow frames never come out
    assert masks == [False] * 6 + [True] * 5                   # interference from seq 9 on: masked rows
    kinds = [(e.kind, e.reason, e.frames) for e in cam.gate.drain_events()]
    assert kinds == [("rejecting", "snow", 0), ("passing", None, 3)]
