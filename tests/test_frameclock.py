"""Exposure times from grab stamps: the latency taken off, the grab jitter averaged out on the
camera's frame grid, whatever its real rate; drops, a moved grid and a new source handled."""
import numpy as np
import pytest

from groundstation.frameclock import RESTART_AFTER, FrameClock


def grabs(n, rate_hz=30.0, latency_s=0.150, jitter_s=0.010, seed=0, t0_s=100.0):
    """(exposure, grab) times of n frames: exposure on the grid, grab = + latency + clipped jitter."""
    rng = np.random.default_rng(seed)
    exp = t0_s + np.arange(n) / rate_hz
    return exp, exp + latency_s + np.clip(rng.normal(0.0, jitter_s, n), -3 * jitter_s, 3 * jitter_s)


def run(clock, grab, seqs=None):
    seqs = range(len(grab)) if seqs is None else seqs
    return np.array([clock.exposure(g, s) for g, s in zip(grab, seqs)])


def test_without_jitter_it_is_grab_minus_latency():
    exp, grab = grabs(50, jitter_s=0.0)
    assert run(FrameClock(0.150), grab) == pytest.approx(exp, abs=1e-9)


def test_grab_jitter_is_averaged_out_and_intervals_stay_a_frame():
    exp, grab = grabs(600, jitter_s=0.010)
    est = run(FrameClock(0.150), grab)
    raw = grab - 0.150
    settled = slice(60, None)                                # after 2 s
    assert (raw - exp)[settled].std() > 0.008                # what the stamps alone give
    err = (est - exp)[settled]
    assert err.std() < 0.003 and np.abs(err).max() < 0.008  # a 3 s line's end: sigma * 2 / sqrt(90)
    dt_raw, dt_est = np.diff(raw), np.diff(est)
    assert dt_raw.min() < 0.005                              # two raw stamps can nearly touch
    assert np.abs(dt_est[settled] - 1 / 30).max() < 0.002    # raw: a frame +- 30 ms


@pytest.mark.parametrize("rate_hz", [29.97, 60.0])
def test_the_camera_rate_is_learnt_not_told(rate_hz):
    exp, grab = grabs(900, rate_hz=rate_hz, jitter_s=0.003)
    est = run(FrameClock(0.150), grab)
    assert np.abs(est - exp)[90:].max() < 0.003


def test_dropped_frames_leave_seq_gaps_and_keep_the_grid():
    exp, grab = grabs(300, jitter_s=0.005)
    keep = np.array([k for k in range(300) if k % 7 != 3 and not 100 <= k < 110])   # stale drops, a burst
    est = run(FrameClock(0.150), grab[keep], keep)
    assert np.abs(est - exp[keep])[60:].max() < 0.004


def test_a_moved_grid_restarts_the_fit_and_a_new_source_too():
    exp, grab = grabs(300, jitter_s=0.002)
    grab[150:] += 1 / 30                 # a frame the device dropped without a seq gap
    clock = FrameClock(0.150)
    est = run(clock, grab)
    true = exp.copy()
    true[150:] += 1 / 30                 # what the exposures now are, counted by seq
    assert np.abs(est - true)[150 + RESTART_AFTER + 10:].max() < 0.004
    # a reconnected camera counts from 0 again: a fresh start, no leftovers
    assert clock.exposure(500.0, 0) == pytest.approx(500.0 - 0.150)
