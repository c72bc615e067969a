"""Capture driver: freshness under a slow consumer, loss and recovery, mode negotiation and the
mode list, device names, deinterlacing with its intrinsics, file replay pacing. One file for the
whole drivers/camera package (a little over 500 lines) because every part runs against the same
`FakeDevice`.

V4L2 paths run against `FakeDevice`, a capture card behind the cv2.VideoCapture surface
(grab/retrieve/read/set/get/isOpened/release): it makes a frame every period of its clock,
keeps OpenCV's default queue of 4 buffers unless asked for 1, and can be unplugged. Freshness,
stamps and the stall are timed on a `ManualClock` shared by the fake device and the grabber, so
they are exact whatever the load of the machine; the wall clock only bounds waits (`WAIT_S`)
and, as lower bounds, the reconnection back-off and the file pacing (which sleep for real).
Speed is measured in bench/bench_capture.py.
"""
from __future__ import annotations

import glob
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.camera import (CaptureError, CaptureSettings, Mode, deinterlace, list_modes,
                            list_video_devices, open_camera, resolve_device)
from groundstation.camera_model import CameraModel
from groundstation.config import ConfigError, load_config
from helpers import ManualClock, wait_until

WAIT_S = 10.0           # wall-clock bound on a wait for a frame (a failure bound, not a figure)
EPS = 1e-6              # float slack on the manual clock


class FakeCapture:
    """One open handle on a FakeDevice."""

    def __init__(self, device: "FakeDevice"):
        self.dev = device
        self.opened = device.plugged
        self.props = {cv2.CAP_PROP_BUFFERSIZE: 4.0}
        mode = device.modes[0]
        self._mode = (mode.pixel_format, mode.width_px, mode.height_px, mode.rates_hz[0])
        self._clock = device.clock
        self._t0 = self._clock()
        self._next = 0
        self._idx = -1

    # V4L2 S_FMT semantics: an unsupported request is adjusted to what the device can do.
    def set(self, prop, value) -> bool:
        fmt, w, h, fps = self._mode
        if prop == cv2.CAP_PROP_FOURCC:
            code = int(value)
            fmt = "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4))
        elif prop == cv2.CAP_PROP_FRAME_WIDTH:
            w = int(value)
        elif prop == cv2.CAP_PROP_FRAME_HEIGHT:
            h = int(value)
        elif prop == cv2.CAP_PROP_FPS:
            fps = float(value)
        else:
            self.props[prop] = float(value)
            return True
        fitting = [m for m in self.dev.modes if m.pixel_format == fmt] or list(self.dev.modes)
        best = min(fitting, key=lambda m: abs(m.width_px - w) + abs(m.height_px - h))
        rate = min(best.rates_hz, key=lambda r: abs(r - fps))
        self._mode = (best.pixel_format, best.width_px, best.height_px, rate)
        return True

    def get(self, prop) -> float:
        fmt, w, h, fps = self._mode
        if prop == cv2.CAP_PROP_FOURCC:
            return float(cv2.VideoWriter_fourcc(*fmt))
        return {cv2.CAP_PROP_FRAME_WIDTH: w, cv2.CAP_PROP_FRAME_HEIGHT: h,
                cv2.CAP_PROP_FPS: fps}.get(prop, self.props.get(prop, 0.0))

    def isOpened(self) -> bool:  # noqa: N802
        return self.opened

    @property
    def period_s(self) -> float:
        return 1.0 / self._mode[3]

    def produced_at(self, idx: int) -> float:
        return self._t0 + idx * self.period_s

    def newest_index(self) -> int:
        return int((self._clock() - self._t0) / self.period_s + EPS)

    def grab(self) -> bool:
        if not (self.opened and self.dev.plugged):
            return False
        newest = self.newest_index()
        if self._next > newest:          # nothing new yet: block until the next frame is made
            while self._clock() < self.produced_at(self._next) - EPS:
                if not self.dev.plugged:
                    return False
                time.sleep(0.001)
            newest = self.newest_index()
        queue = int(self.props[cv2.CAP_PROP_BUFFERSIZE])
        self._idx = max(self._next, newest - (queue - 1))   # older buffers were overwritten
        self._next = self._idx + 1
        return self.dev.plugged

    def retrieve(self):
        if self._idx < 0 or not self.dev.plugged:
            return False, None
        _, w, h, _ = self._mode
        img = np.full((h, w, 3), 90, np.uint8)
        img[0, :8, 0] = np.frombuffer(np.int64(self._idx).tobytes(), np.uint8)
        self.dev.last_capture = self
        return True, img

    def read(self):
        return self.retrieve() if self.grab() else (False, None)

    def release(self) -> None:
        self.opened = False


class FakeDevice:
    def __init__(self, modes=(Mode("MJPG", 640, 480, (60.0, 30.0)),), clock=time.monotonic):
        self.modes = list(modes)
        self.clock = clock
        self.plugged = True
        self.opens = 0
        self.open_wall_s: list[float] = []      # when each open was tried, on the wall clock
        self.targets = []
        self.last_capture: FakeCapture | None = None

    def open(self, target) -> FakeCapture:
        self.opens += 1
        self.open_wall_s.append(time.monotonic())
        self.targets.append(target)
        return FakeCapture(self)

    def list_modes(self, target):
        return list(self.modes)


def frame_index(img: np.ndarray) -> int:
    return int(np.frombuffer(img[0, :8, 0].tobytes(), np.int64)[0])


def settings(**over) -> CaptureSettings:
    base = dict(device="/dev/video9", pixel_format="MJPG", width_px=640, height_px=480, rate_hz=30.0,
                deinterlace="none", stall_timeout_s=0.5, reconnect_min_s=0.05, reconnect_max_s=0.2)
    base.update(over)
    return CaptureSettings(**base)


# ---- freshness --------------------------------------------------------------------------
def _grabbed(cam, n: int) -> None:
    """Wait (bounded) until the grab thread has taken `n` frames."""
    assert wait_until(lambda: cam.stats.grabbed >= n, WAIT_S), f"grab thread stuck at {cam.stats.grabbed}"


def test_a_slow_consumer_gets_the_newest_frame_stamped_when_grabbed():
    clock = ManualClock()
    dev = FakeDevice(clock=clock)
    period = 1.0 / 30.0
    reads = []
    with open_camera(None, settings(), capture_factory=dev.open, mode_lister=dev.list_modes, clock=clock) as cam:
        _grabbed(cam, 1)                               # frame 0, made when the device opened
        cap = dev.last_capture
        made = 1
        # The consumer takes 2.25 periods per frame (75 ms at 30 Hz); the grab thread takes each
        # frame as it is made. Where OpenCV's 4-buffer queue would hand out a frame 3-4 periods
        # old, every read gets the newest one, less than a period old, stamped when it came.
        for j in range(1, 26):
            t_read = cap.produced_at(0) + 0.075 * j
            while cap.produced_at(made) <= t_read + EPS:
                clock.set(cap.produced_at(made))
                made += 1
                _grabbed(cam, made)
            clock.set(t_read)
            f = cam.read(timeout_s=0.0)                # already there: no waiting
            assert f is not None
            idx = frame_index(f.image)
            reads.append((idx, cap.newest_index(), t_read - cap.produced_at(idx),
                          f.t_s - cap.produced_at(idx), f.seq))
        # A loaded machine: the grab thread runs 2.3 periods after the frame it waited for was
        # made. It gets the newest frame (one buffer), stamped when it took it.
        clock.set(cap.produced_at(made) + 2.3 * period)
        _grabbed(cam, made + 1)
        late = cam.read(timeout_s=0.0)
        stats = cam.stats
    idx, newest, ages, stamp_lags, seqs = (np.array(c) for c in zip(*reads))
    assert np.array_equal(idx, newest)
    assert np.all((ages >= -EPS) & (ages < period)) and ages.max() > 0.5 * period
    assert np.all(np.abs(stamp_lags) < EPS)
    assert np.all(np.diff(seqs) > 0)
    assert stats.delivered == 26 and stats.dropped == stats.grabbed - stats.delivered == made - 25
    assert frame_index(late.image) == made + 2 and late.t_s - cap.produced_at(made + 2) == pytest.approx(0.3 * period)
    assert cap.props[cv2.CAP_PROP_BUFFERSIZE] == 1.0


def test_opencv_default_queue_would_hand_out_stale_frames():
    """The fake reproduces what the grab thread is for: read() on a 4-buffer queue is 3 periods old."""
    clock = ManualClock()
    cap = FakeDevice(clock=clock).open(0)
    cap.set(cv2.CAP_PROP_FPS, 30.0)
    cap.read()
    ages = []
    for _ in range(6):
        clock.advance(0.2)                             # the consumer is busy for 6 periods
        ok, img = cap.read()
        ages.append(clock() - cap.produced_at(frame_index(img)))
    assert min(ages) >= 3 / 30.0 - EPS and max(ages) < 4 / 30.0


def test_read_never_repeats_a_frame_and_times_out_with_none():
    clock = ManualClock()
    dev = FakeDevice(modes=[Mode("MJPG", 640, 480, (10.0,))], clock=clock)
    with open_camera(None, settings(rate_hz=10.0), capture_factory=dev.open, mode_lister=dev.list_modes,
                     clock=clock) as cam:
        first = cam.read(timeout_s=WAIT_S)
        clock.advance(0.099)                           # the next frame is made at +0.1 s
        assert cam.read(timeout_s=0.05) is None        # its timeout, not the next frame, ends it
        assert cam.connected
        clock.advance(0.001)
        second = cam.read(timeout_s=WAIT_S)
    assert second.seq == first.seq + 1 and frame_index(second.image) == frame_index(first.image) + 1
    assert second.t_s - first.t_s == pytest.approx(0.1, abs=EPS)


# ---- unplug and re-plug -----------------------------------------------------------------
def test_unplug_is_reported_at_once_then_retried_with_backoff_and_resumes():
    dev = FakeDevice()
    events = []
    # The stall timer is 5 s here, so only the failed grab can report the loss. The back-off
    # waits for real (Event.wait): its schedule is checked from below (a loaded machine only
    # makes waits longer) and its cap against what doubling would give.
    s = settings(stall_timeout_s=5.0, reconnect_min_s=0.02, reconnect_max_s=0.08)
    with open_camera(None, s, capture_factory=dev.open, mode_lister=dev.list_modes,
                     on_status=lambda ok, msg: events.append((ok, msg))) as cam:
        for _ in range(3):
            before = cam.read(timeout_s=WAIT_S)
        opens_at_unplug = dev.opens
        dev.plugged = False
        assert wait_until(lambda: events, WAIT_S)
        assert events == [(False, "grab failed (device unplugged or stopped)")] and not cam.connected
        assert wait_until(lambda: dev.opens - opens_at_unplug >= 8, WAIT_S)
        assert cam.read(timeout_s=0.1) is None
        gaps = np.diff(dev.open_wall_s[opens_at_unplug:opens_at_unplug + 8])
        # 0.02 s doubling to 0.08 s: 0.02, 0.04, 0.08, 0.08 ... (doubling on would be 0.16, 0.32, 0.64)
        assert np.all(gaps >= np.array([0.02, 0.04, 0.08, 0.08, 0.08, 0.08, 0.08]) - 0.003), gaps
        assert gaps[4:].min() < 0.3, gaps
        dev.plugged = True
        after = cam.read(timeout_s=WAIT_S)
        assert after is not None and after.seq > before.seq
        assert cam.connected
        stats = cam.stats
    assert stats.losses == 1 and stats.reconnects == 1
    assert [ok for ok, _ in events] == [False, True]


def test_a_device_that_stops_sending_is_reported_lost_after_the_stall_timeout():
    clock = ManualClock()
    dev = FakeDevice(clock=clock)
    events = []
    with open_camera(None, settings(stall_timeout_s=0.2), capture_factory=dev.open, mode_lister=dev.list_modes,
                     clock=clock, on_status=lambda ok, msg: events.append((ok, msg))) as cam:
        assert cam.read(timeout_s=WAIT_S) is not None
        # Freeze the device: grab blocks (frames far in the future), as a hung driver would.
        dev.last_capture._t0 += 3600.0
        clock.advance(0.19)
        assert cam.read(timeout_s=0.05) is None and cam.connected       # 0.19 s without a frame: not yet
        clock.advance(0.02)
        assert cam.read(timeout_s=0.05) is None and not cam.connected   # 0.21 s: lost
        assert cam.stats.losses == 1 and events == [(False, "no frame for 0.21 s")]
        dev.last_capture._t0 -= 3600.0
        assert cam.read(timeout_s=WAIT_S) is not None and cam.connected


# ---- negotiation and device names ------------------------------------------------------
def test_refused_mode_is_a_clear_error_listing_what_the_device_offers():
    dev = FakeDevice(modes=[Mode("MJPG", 640, 480, (60.0, 30.0)), Mode("YUYV", 320, 240, (30.0,))])
    with pytest.raises(CaptureError) as err:
        open_camera(None, settings(pixel_format="YUYV", width_px=720, height_px=480),
                    capture_factory=dev.open, mode_lister=dev.list_modes)
    msg = str(err.value)
    assert "/dev/video9" in msg and "YUYV 720x480" in msg
    assert "MJPG 640x480 @ 60/30 Hz" in msg and "YUYV 320x240 @ 30 Hz" in msg
    assert "\n" not in msg
    # The same device opens when asked for what it has.
    with open_camera(None, settings(rate_hz=60.0), capture_factory=dev.open, mode_lister=dev.list_modes) as cam:
        assert cam.read(timeout_s=WAIT_S).image.shape == (480, 640, 3)


def test_ntsc_rate_is_accepted_within_the_configured_tolerance():
    """An NTSC card reports 29.97 Hz when asked for 30: accepted within capture.rate_tolerance_frac
    (default 5 %), refused, naming the rate, when the tolerance is tighter than that."""
    dev = FakeDevice(modes=[Mode("YUYV", 720, 480, (29.97,))])
    ntsc = dict(pixel_format="YUYV", width_px=720, height_px=480, rate_hz=30.0)
    with open_camera(None, settings(**ntsc), capture_factory=dev.open, mode_lister=dev.list_modes) as cam:
        assert cam.read(timeout_s=WAIT_S) is not None
    with pytest.raises(CaptureError, match="rate 29.97 Hz"):
        open_camera(None, settings(**ntsc, rate_tolerance_frac=0.0005), capture_factory=dev.open,
                    mode_lister=dev.list_modes)


def test_mode_list_reads_every_format_size_and_rate_the_driver_enumerates(monkeypatch):
    """A kernel answering VIDIOC_ENUM_FMT / FRAMESIZES / FRAMEINTERVALS the way linux/videodev2.h
    lays them out (EINVAL past the last index): discrete sizes each, a stepwise one as its largest."""
    import struct
    from drivers.camera import v4l2
    yuyv, mjpg = (int.from_bytes(f.encode(), "little") for f in ("YUYV", "MJPG"))
    sizes = {yuyv: [(1, (720, 480)), (1, (640, 480))],
             mjpg: [(3, (160, 1920, 16, 120, 1080, 8))]}      # min_w max_w step_w min_h max_h step_h
    intervals = {(720, 480): [(1, 1, 30), (1, 1001, 30000)], (640, 480): [(1, 1, 60)], (1920, 1080): []}

    def ioctl(fd, request, buf, mutate):
        index = struct.unpack_from("<I", buf, 0)[0]
        if request == v4l2._VIDIOC_ENUM_FMT:
            table = [yuyv, mjpg]
            if index >= len(table):
                raise OSError(22, "Invalid argument")
            struct.pack_into("<I", buf, 44, table[index])
        elif request == v4l2._VIDIOC_ENUM_FRAMESIZES:
            table = sizes[struct.unpack_from("<I", buf, 4)[0]]
            if index >= len(table):
                raise OSError(22, "Invalid argument")
            kind, values = table[index]
            struct.pack_into(f"<I{len(values)}I", buf, 8, kind, *values)
        elif request == v4l2._VIDIOC_ENUM_FRAMEINTERVALS:
            table = intervals[struct.unpack_from("<II", buf, 8)]
            if index >= len(table):
                raise OSError(22, "Invalid argument")
            struct.pack_into("<III", buf, 16, *table[index])
        return 0

    monkeypatch.setattr(v4l2.fcntl, "ioctl", ioctl)
    modes = [str(m) for m in list_modes("/dev/null")]     # any node that opens; the ioctls are the kernel's
    assert modes == ["YUYV 720x480 @ 30/29.97 Hz", "YUYV 640x480 @ 60 Hz", "MJPG 1920x1080"]


def test_missing_device_is_a_clear_error():
    class Closed:
        def isOpened(self):  # noqa: N802
            return False

        def release(self):
            pass

    with pytest.raises(CaptureError, match="/dev/video9: cannot open"):
        open_camera(None, settings(), capture_factory=lambda target: Closed())


def _fake_sysfs(root: Path) -> Path:
    for n, name, index in ((0, "Integrated Webcam: Integrated C", 0),
                           (2, "USB2.0 PC CAMERA: USB2.0 PC CAM", 0),
                           (3, "USB2.0 PC CAMERA: USB2.0 PC CAM", 1),
                           (10, "usbtv", 0)):
        d = root / f"video{n}"
        d.mkdir(parents=True)
        (d / "name").write_text(name + "\n")
        (d / "index").write_text(f"{index}\n")
    return root


def test_device_found_by_name_fragment(tmp_path):
    root = _fake_sysfs(tmp_path / "sys")
    assert [p for p, _, _ in list_video_devices(root)] == ["/dev/video0", "/dev/video2", "/dev/video3", "/dev/video10"]
    assert resolve_device("pc cam", root) == "/dev/video2"      # the capture node, not the metadata one
    assert resolve_device("USBTV", root) == "/dev/video10"
    assert resolve_device("/dev/video7", root) == "/dev/video7"
    assert resolve_device("1", root) == 1
    with pytest.raises(CaptureError, match="arkmicro.*found: /dev/video0 'Integrated Webcam"):
        resolve_device("arkmicro", root)
    dev = FakeDevice()
    with open_camera("pc cam", settings(), capture_factory=dev.open, mode_lister=dev.list_modes,
                     sysfs_root=root) as cam:
        assert cam.read(timeout_s=WAIT_S) is not None
    assert dev.targets == ["/dev/video2"]


def test_replugged_receiver_is_found_again_under_its_new_node(tmp_path):
    import shutil
    root = _fake_sysfs(tmp_path / "sys")
    dev = FakeDevice()
    with open_camera("pc cam", settings(), capture_factory=dev.open, mode_lister=dev.list_modes,
                     sysfs_root=root) as cam:
        assert cam.read(timeout_s=WAIT_S) is not None
        dev.plugged = False
        shutil.rmtree(root / "video2")
        shutil.rmtree(root / "video3")
        # the retries find no such device, and say so
        assert wait_until(lambda: "no video capture device whose name contains it" in cam.last_error, WAIT_S)
        (root / "video4").mkdir()
        (root / "video4" / "name").write_text("USB2.0 PC CAMERA: USB2.0 PC CAM\n")
        (root / "video4" / "index").write_text("0\n")
        dev.plugged = True
        assert cam.read(timeout_s=WAIT_S) is not None and cam.connected
    assert dev.targets[0] == "/dev/video2" and dev.targets[-1] == "/dev/video4"


# ---- deinterlacing and intrinsics ---------------------------------------------------------
def _blob(h: int, w: int, u: float, v: float, sigma: float = 2.0) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    g = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * sigma ** 2))
    return np.repeat((20 + 220 * g).astype(np.uint8)[..., None], 3, axis=2)


def _centroid(img: np.ndarray) -> tuple[float, float]:
    g = img[..., 0].astype(np.float64) - 20
    g[g < 0] = 0
    yy, xx = np.mgrid[0:g.shape[0], 0:g.shape[1]]
    return float((g * xx).sum() / g.sum()), float((g * yy).sum() / g.sum())


def _base_model() -> CameraModel:
    K = np.array([[400.0, 0, 361.0], [0, 390.0, 235.0], [0, 0, 1]])
    return CameraModel(K=K, width_px=720, height_px=480)


@pytest.mark.parametrize("mode", ["field", "line-double", "none"])
def test_deinterlacing_size_and_intrinsics_follow_the_picture(tmp_path, mode):
    base = _base_model()
    folder = tmp_path / "frames"
    folder.mkdir()
    u, v = 500.3, 301.0
    cv2.imwrite(str(folder / "000.png"), _blob(480, 720, u, v))
    s = settings(file_deinterlace=mode)
    with open_camera(f"file:{folder}", s) as cam:
        f = cam.read(0.0)
        model = cam.camera_model(base)
    h_expected = 240 if mode == "field" else 480
    assert f.image.shape == (h_expected, 720, 3) and cam.size_px == (720, h_expected)
    assert (model.width_px, model.height_px) == (720, h_expected)
    if mode == "field":
        assert model.K[1, 1] == pytest.approx(base.K[1, 1] / 2)
        assert model.K[1, 2] == pytest.approx(base.K[1, 2] / 2, abs=0.3)
    else:
        assert np.allclose(model.K, base.K)
    assert model.K[0, 0] == base.K[0, 0] and model.K[0, 2] == base.K[0, 2]
    # The same ray lands where the delivered model says.
    x, y = (u - base.K[0, 2]) / base.K[0, 0], (v - base.K[1, 2]) / base.K[1, 1]
    cu, cv_ = _centroid(f.image)
    assert cu == pytest.approx(model.K[0, 0] * x + model.K[0, 2], abs=0.5)
    assert cv_ == pytest.approx(model.K[1, 1] * y + model.K[1, 2], abs=0.5)


def test_field_and_line_double_remove_combing():
    # A woven frame: even lines show the scene at t, odd lines the scene 1/60 s later, shifted.
    rng = np.random.default_rng(3)
    scene = cv2.GaussianBlur(rng.integers(0, 256, (480, 740), dtype=np.uint8), (0, 0), 3)
    woven = scene[:, :720].copy()
    woven[1::2] = scene[1::2, 12:732]
    field = deinterlace(woven, "field")
    assert np.array_equal(field, scene[0::2, :720])
    doubled = deinterlace(woven, "line-double")
    assert np.array_equal(doubled[0::2], scene[0::2, :720])
    expected_odd = (scene[0:-2:2, :720].astype(int) + scene[2::2, :720] + 1) // 2
    assert np.array_equal(doubled[1:-1:2], expected_odd)
    combing = np.abs(np.diff(woven.astype(int), axis=0)).mean()
    assert np.abs(np.diff(doubled.astype(int), axis=0)).mean() < 0.6 * combing


def test_intrinsics_follow_a_receiver_delivering_another_size():
    cfg = load_config()
    base = CameraModel.from_config(cfg)                       # 720x480 (the configured camera)
    dev = FakeDevice()                                        # a UVC receiver: 640x480
    with open_camera(None, settings(rate_hz=60.0), capture_factory=dev.open, mode_lister=dev.list_modes) as cam:
        model = cam.camera_model(base)
    assert (model.width_px, model.height_px) == (640, 480)
    assert model.K[0, 0] == pytest.approx(base.K[0, 0] * 640 / 720)
    assert model.K[1, 1] == pytest.approx(base.K[1, 1])


def test_settings_come_from_the_configuration(tmp_path):
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text("capture:\n  deinterlace: line-double\n  reconnect_max_s: 5.0\n")
    s = CaptureSettings.from_config(load_config(cfg_file))
    assert s.deinterlace == "line-double" and s.reconnect_max_s == 5.0 and s.buffer_frames == 1
    cfg_file.write_text("capture:\n  reconnect_min_s: 3.0\n  reconnect_max_s: 2.0\n")
    with pytest.raises(ConfigError, match="capture.reconnect_min_s: expected at most"):
        CaptureSettings.from_config(load_config(cfg_file))
    cfg_file.write_text("capture:\n  deinterlace: weave\n")
    with pytest.raises(ConfigError, match="capture.deinterlace: expected one of"):
        load_config(cfg_file)


# ---- file sources -----------------------------------------------------------------------
def _folder(tmp_path: Path, n: int) -> Path:
    folder = tmp_path / "seq"
    folder.mkdir()
    for k in range(n):
        img = np.full((48, 64, 3), 10 * k, np.uint8)
        cv2.imwrite(str(folder / f"{k:04d}.png"), img)
    return folder


def test_folder_as_fast_as_possible_delivers_every_frame_in_order(tmp_path):
    folder = _folder(tmp_path, 12)
    (folder / "0005b.png").write_bytes(b"not a png")             # damaged: skipped and counted
    with open_camera(f"file:{folder}", settings(rate_hz=25.0)) as cam:
        frames = []
        while (f := cam.read(0.0)) is not None:
            frames.append(f)
        assert cam.ended
        stats = cam.stats
    assert [int(f.image[0, 0, 0]) // 10 for f in frames] == list(range(12))
    assert [f.seq for f in frames] == list(range(12))
    assert np.allclose(np.diff([f.t_s for f in frames]), 1 / 25.0)
    assert stats.delivered == 12 and stats.dropped == 0 and stats.unreadable == 1


def test_video_paced_in_real_time_and_dropping_under_a_slow_consumer(tmp_path):
    path = tmp_path / "clip.avi"
    rate_hz, n = 10.0, 16
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), rate_hz, (64, 48))
    for k in range(n):
        w.write(np.full((48, 64, 3), 10 * k, np.uint8))
    w.release()
    t = time.monotonic()
    with open_camera(f"file:{path}", settings(), realtime=True) as cam:
        fast = [cam.read(WAIT_S) for _ in range(6)]               # keeping up: every frame
        slow = []
        while (f := cam.read(WAIT_S)) is not None:
            time.sleep(2.5 / rate_hz)                             # 2.5 periods a frame
            slow.append(f)
        stats = cam.stats
        assert cam.ended
    elapsed = time.monotonic() - t
    seqs = [f.seq for f in fast]
    # A consumer that keeps up gets every frame (one may be lost should this process not run
    # for a whole 100 ms period), at the recording's rate, never faster.
    assert seqs[0] == 0 and all(b > a for a, b in zip(seqs, seqs[1:])) and seqs[-1] <= 6
    assert np.median(np.diff([f.t_s for f in fast])) == pytest.approx(1 / rate_hz, abs=0.02)
    assert elapsed >= (n - 1) / rate_hz - 0.02
    # A slow one gets the newest frame each time; the ones it missed are counted as dropped.
    assert all(b.seq > a.seq for a, b in zip(slow, slow[1:])) and np.mean(np.diff([f.seq for f in slow])) >= 1.5
    assert stats.dropped > 0 and stats.delivered == 6 + len(slow) and len(slow) < n - 6


def test_missing_file_is_a_one_line_error(tmp_path):
    with pytest.raises(CaptureError, match="no such file or folder"):
        open_camera(f"file:{tmp_path / 'nope.avi'}", settings())
    (tmp_path / "empty").mkdir()
    with pytest.raises(CaptureError, match="folder has no images"):
        open_camera(f"file:{tmp_path / 'empty'}", settings())


# ---- a real device, when there is one ----------------------------------------------------
VIDEO_NODES = sorted(glob.glob("/dev/video*"))


@pytest.mark.skipif(not VIDEO_NODES, reason="no /dev/video* device on this machine")
def test_real_v4l2_device_lists_modes_and_delivers_a_fresh_frame():
    capture_nodes = [p for p, _, _ in list_video_devices() if list_modes(p)]
    if not capture_nodes:
        pytest.skip(f"{', '.join(VIDEO_NODES)} present but none lists capture modes (no permission?)")
    node = capture_nodes[0]
    mode = list_modes(node)[0]
    s = settings(device=node, pixel_format=mode.pixel_format, width_px=mode.width_px,
                 height_px=mode.height_px, rate_hz=float(mode.rates_hz[0]) if mode.rates_hz else 30.0,
                 stall_timeout_s=3.0)
    with open_camera(None, s) as cam:
        f = cam.read(timeout_s=5.0)
    assert f is not None and f.image.shape[:2] == (mode.height_px, mode.width_px)
    assert abs(time.monotonic() - f.t_s) < 5.0
