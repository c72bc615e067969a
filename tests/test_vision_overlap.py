"""The front end's overlap (`frontend.overlap`): detection on a worker thread while LK tracks
gives the very corners, tracks and inliers of the sequential front end, whichever way `auto`
chooses; the worker stops."""
import gc
import threading
from dataclasses import replace

import numpy as np
import pytest

from drivers.synthetic import synthetic_sequence, textured_floor
from frontend_reference import ReferenceTracker
from groundstation.camera_model import CameraModel
from groundstation.config import ConfigError, load_config
from groundstation.vision import FeatureTracker, FrontendParams, _Chooser

CAM = CameraModel.pinhole_from_fov(720, 480, 120.0)
DIST_CAM = CameraModel(K=CAM.K, width_px=720, height_px=480, dist=np.array([-0.2, 0.04, 0, 0, 0]),
                       distortion_model="plumb_bob")
FRAMES = [g for _, g in synthetic_sequence(40, 720, 480)]


def detect_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "frontend-detect"]


def tracker(overlap: str, cls=FeatureTracker, camera=CAM, **kw) -> FeatureTracker:
    return cls(replace(FrontendParams(), overlap=overlap, **kw), camera)


def masks(k: int):
    """Every 7th frame an interference band (the signal gate's row mask)."""
    if k % 7 != 3:
        return None
    m = np.zeros(480, bool)
    m[100 + 10 * k % 200:160 + 10 * k % 200] = True
    return m


def run(t: FeatureTracker, frames, with_masks: bool = True) -> list:
    out = []
    for k, g in enumerate(frames):
        r = t.process(g, k / 30, masks(k) if with_masks else None)
        out.append((r.inliers_px, r.prev_inliers_px, r.outliers_px, r.n_detected, r.n_tracked))
    return out


def assert_same(a: list, b: list) -> None:
    assert len(a) == len(b)
    for k, (x, y) in enumerate(zip(a, b)):
        for u, v in zip(x, y):
            assert np.array_equal(u, v), f"frame {k} differs"


@pytest.mark.parametrize("kw", [{}, {"selection": "global"}, {"ransac_model": "homography"},
                                {"camera": DIST_CAM}])
def test_overlap_gives_the_sequential_results(kw):
    kw = dict(kw)
    camera = kw.pop("camera", CAM)
    with tracker("never", camera=camera, **kw) as seq, tracker("always", camera=camera, **kw) as ovl:
        a, b = run(seq, FRAMES), run(ovl, FRAMES)
    assert_same(a, b)
    assert sum(r[0].shape[0] for r in b) > 30 * 80          # a sequence with inliers to compare


def test_overlap_matches_the_reference_selection_too():
    # The frozen pre-corners.py selection (24 goodFeaturesToTrack calls) overrides `detect`:
    # the worker runs the subclass's detection, not the base one.
    with tracker("never", ReferenceTracker) as seq, tracker("always", ReferenceTracker) as ovl:
        assert_same(run(seq, FRAMES[:12], with_masks=False), run(ovl, FRAMES[:12], with_masks=False))


def test_detection_runs_on_the_worker_while_the_caller_tracks():
    seen = []

    class Spy(FeatureTracker):
        def detect(self, gray, masked_rows=None):
            seen.append(threading.current_thread().name)
            return super().detect(gray, masked_rows)

    with tracker("always", Spy) as t:
        for k, g in enumerate(FRAMES[:5]):
            t.process(g, k / 30)
        t.detect(FRAMES[5])                                  # a direct call stays on the caller
    assert seen == ["frontend-detect"] * 5 + [threading.current_thread().name]
    seen.clear()
    with tracker("never", Spy) as t:
        t.process(FRAMES[0], 0.0)
    assert seen == [threading.current_thread().name]


def test_the_worker_computes_the_response_and_the_caller_selects():
    # The tracker's own detection is split: the corner response (one OpenCV call) on the
    # worker, the selection from it on the calling thread.
    seen = []
    with tracker("always") as t:
        corners = t._corners
        for name in ("response", "select"):
            def spy(*a, _f=getattr(corners, name), _n=name):
                seen.append((_n, threading.current_thread().name))
                return _f(*a)
            setattr(corners, name, spy)
        for k, g in enumerate(FRAMES[:3]):
            t.process(g, k / 30)
    me = threading.current_thread().name
    assert seen == [("response", "frontend-detect"), ("select", me)] * 3


def test_one_worker_for_the_whole_run_and_close_stops_it():
    before = len(detect_threads())
    t = tracker("always")
    assert len(detect_threads()) == before                   # started by the first frame, not before
    for k, g in enumerate(FRAMES[:10]):
        t.process(g, k / 30)
    assert len(detect_threads()) == before + 1               # one persistent thread, not one a frame
    t.close()
    t.close()                                                # idempotent
    assert len(detect_threads()) == before
    r = t.process(FRAMES[10], 10 / 30)                       # usable again: a new worker
    assert r.n_tracked > 80
    t.close()
    assert len(detect_threads()) == before


def test_a_tracker_nobody_closed_stops_its_worker_when_collected():
    t = tracker("always")
    t.process(FRAMES[0], 0.0)
    t.process(FRAMES[1], 1 / 30)
    thread = t._worker._thread
    assert thread.is_alive()
    del t
    gc.collect()
    thread.join(5.0)
    assert not thread.is_alive()


def test_a_failing_detection_is_raised_to_the_caller_and_the_tracker_goes_on():
    class Flaky(FeatureTracker):
        fail = False

        def detect(self, gray, masked_rows=None):
            if self.fail:
                raise RuntimeError("detector broke")
            return super().detect(gray, masked_rows)

    with tracker("always", Flaky) as t:
        t.process(FRAMES[0], 0.0)
        t.fail = True
        with pytest.raises(RuntimeError, match="detector broke"):
            t.process(FRAMES[1], 1 / 30)
        t.fail = False
        t.reset()
        t.process(FRAMES[2], 2 / 30)
        assert t.process(FRAMES[3], 3 / 30).n_inliers > 80


def test_a_detection_handed_in_bypasses_the_worker():
    # The batch simulator's API (groundstation/simulate.py PipelinedTracker): `detected=`.
    with tracker("always") as t, tracker("never") as ref:
        for k, g in enumerate(FRAMES[:6]):
            r = t.process(g, k / 30, None, lambda g=g: ref.detect(g))
            assert r.n_detected == 100
        assert t._worker is None


def test_config_key(tmp_path):
    assert load_config()["frontend"]["overlap"] == "auto"
    f = tmp_path / "c.yaml"
    f.write_text("frontend:\n  overlap: never\n")
    assert FeatureTracker.from_config(load_config(f), CAM).params.overlap == "never"
    for bad, what in (("true", "a string"), ("sometimes", "one of always, auto, never")):
        f.write_text(f"frontend:\n  overlap: {bad}\n")
        with pytest.raises(ConfigError, match=rf"c\.yaml: frontend\.overlap: expected {what}"):
            load_config(f)
    with pytest.raises(ValueError, match="overlap: expected one of auto, always, never"):
        tracker("yes")


def test_overlap_on_a_textured_floor_recovers_the_shift():
    floor = textured_floor(700, 1000, seed=3)
    with tracker("auto") as t:
        t.process(floor[100:580, 100:820].copy(), 0.0)
        r = t.process(floor[97:577, 105:825].copy(), 1 / 30)       # the floor moves by (-5, +3) px
    assert np.median(r.inliers_px - r.prev_inliers_px, axis=0) == pytest.approx([-5.0, 3.0], abs=0.1)


def test_auto_gives_the_same_results_whichever_way_it_runs():
    # A short period so that the run switches ways several times within the sequence.
    with tracker("never") as seq, tracker("auto") as auto:
        auto.chooser.PERIOD, auto.chooser.PROBE = 8, 3
        ways = []
        original = auto.chooser.overlap
        auto.chooser.overlap = lambda: ways.append(original()) or ways[-1]
        a, b = run(seq, FRAMES), run(auto, FRAMES)
    assert_same(a, b)
    assert True in ways and False in ways


def choices(times: dict, frames: int) -> list[bool]:
    """How `_Chooser` runs each of `frames` frames when a frame costs times[way] ms."""
    c, out = _Chooser(), []
    for _ in range(frames):
        way = c.overlap()
        out.append(way)
        c.record(way, times[way])
    return out


def test_auto_keeps_the_overlap_while_it_is_faster():
    ways = choices({True: 2.6, False: 3.8}, 10 * _Chooser.PERIOD)
    probes = ways.count(False)
    assert probes == 10 * _Chooser.PROBE                     # only the probes run the other way
    assert all(ways[k] for k in range(_Chooser.PERIOD - _Chooser.PROBE))


def test_auto_turns_the_overlap_off_when_the_other_core_is_busy_and_back_on():
    c = _Chooser()
    ways = []
    for k in range(6 * _Chooser.PERIOD):
        busy = 2 * _Chooser.PERIOD <= k < 4 * _Chooser.PERIOD      # another process takes the other core
        way = c.overlap()
        ways.append(way)
        c.record(way, (4.8 if way else 4.2) if busy else (2.6 if way else 3.8))
    per_period = [sum(ways[i:i + _Chooser.PERIOD]) for i in range(0, len(ways), _Chooser.PERIOD)]
    on, off = _Chooser.PERIOD - _Chooser.PROBE, _Chooser.PROBE
    # Overlapping; the load arrives in period 2: from period 3 on it is off (probes only); the
    # load goes in period 4: from period 5 on it overlaps again.
    assert per_period == [on, on, on, off, off, on]


def test_auto_is_not_decided_by_one_slow_frame():
    c = _Chooser()
    for k in range(3 * _Chooser.PERIOD):
        way = c.overlap()
        spike = k % 40 == 0                                  # a frame the scheduler delayed
        c.record(way, 50.0 if spike else (2.6 if way else 3.8))
    assert c.current is True
