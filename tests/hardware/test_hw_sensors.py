"""The FPV receiver (GS_CAMERA) and the motion capture (GS_MOCAP): the mode, the rate and
the signal gate a flight will see, and a tracked body at a healthy rate."""
from __future__ import annotations

import time

import numpy as np

MEASURE_S = 3.0


def test_camera_delivers_the_configured_mode_at_its_rate_and_the_gate_passes_a_static_scene(camera_spec, cfg):
    """Point the camera at a still, textured floor: the negotiated mode, frames at its rate
    (grab stamps), each frame seen once, and at least 80 % passed by the signal gate."""
    from drivers.camera import CaptureSettings, delivered_size, open_camera
    from drivers.signal_gate import SignalGate
    settings = CaptureSettings.from_config(cfg)
    gate = SignalGate.from_config(cfg)
    frames = []
    with open_camera(camera_spec, settings) as cam:       # a mode it refuses raises, listing what it has
        t_end = time.monotonic() + MEASURE_S
        while time.monotonic() < t_end:
            f = cam.read(timeout_s=1.0)
            assert f is not None, f"no frame within 1 s ({cam.last_error or 'no error'})"
            frames.append((f.seq, f.t_s, gate.check(f.image, f.t_s).valid, f.image.shape))
        stats, size, raw = cam.stats, cam.size_px, cam.raw_size_px
    seqs, stamps, valid, shapes = zip(*frames)
    rate = (seqs[-1] - seqs[0]) / (stamps[-1] - stamps[0])
    passed = float(np.mean(valid))
    print(f"{camera_spec}: {settings.pixel_format} {size[0]}x{size[1]} delivered, {rate:.2f} frames/s grabbed "
          f"(asked {settings.rate_hz:g}), {stats.dropped} dropped of {stats.grabbed}; gate passed "
          f"{passed:.0%}: {gate.counts.rejected}")
    assert raw == (settings.width_px, settings.height_px)            # the mode asked for
    assert size == delivered_size(*raw, settings.deinterlace)
    assert all(s[:2] == (size[1], size[0]) for s in shapes)
    assert all(b > a for a, b in zip(seqs, seqs[1:]))
    assert abs(rate - settings.rate_hz) <= 0.1 * settings.rate_hz
    assert passed >= 0.8


def test_mocap_streams_the_body_at_a_healthy_rate(mocap):
    """80-120 Hz (`mocap.rate_min_hz`..`rate_max_hz`) of the named body, fresh, its pose finite."""
    cfg = mocap.config
    time.sleep(1.2)                                     # a full second in the rate window
    samples = []
    t_end = time.monotonic() + MEASURE_S
    while time.monotonic() < t_end:
        samples.append(mocap.health())
        time.sleep(0.25)
    rates = np.array([h.rate_hz for h in samples])
    p = mocap.latest()
    print(f"{mocap.uri} body {cfg.body!r}: {np.median(rates):.0f} Hz median ({rates.min():.0f}-{rates.max():.0f}), "
          f"newest pose {p.position_m if p is not None else None}; status {samples[-1].status}")
    assert p is not None, f"body {cfg.body!r} not tracked: {samples[-1].status}"
    assert np.all(np.isfinite(p.position_m)) and abs(np.linalg.norm(p.quat_xyzw) - 1.0) < 1e-3
    assert cfg.rate_min_hz <= np.median(rates) <= cfg.rate_max_hz
    assert sum(h.healthy for h in samples) >= 0.8 * len(samples), [h.status for h in samples]
