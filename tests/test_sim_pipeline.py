"""The pipelined batch simulator (render and front end on worker threads) gives the very same
frames, summary and trajectory as everything on one thread, for a seed, faults included."""
import numpy as np
import pytest

from drivers.sim.camera import SimCamera, SimCameraParams
from drivers.synthetic import textured_floor
from drivers.sim.world import World
from groundstation.camera_model import CameraModel
from groundstation.cli._runs import Scenario, run_one
from groundstation.config import DEFAULTS_PATH, load_config
from groundstation.interfaces import Pose
from groundstation.simulate import PipelinedTracker
from groundstation.timebuffer import PoseBuffer
from groundstation.vision import FeatureTracker

CONFIGS = DEFAULTS_PATH.parent
WORLD = str(CONFIGS / "worlds" / "test_gap_detour.yaml")
CAM = CameraModel.pinhole_from_fov(720, 480, 120.0)
FAULTS = (("dropout", 0.3, 0.5, 0.5), ("frozen", 0.6, 0.9, 0.5), ("snow", 1.0, 1.1), ("interference", 1.2, 1.4, 0.5))
WALL_CLOCK = ("wall_time_s", "realtime_factor")


def tex_world():
    f = textured_floor(1200, 1200, 3)
    f.setflags(write=False)
    return World("tex", None, f, 0.005, (-3.0, -3.0), (0.0, 0.0, 0.0))


def polled(pipelined: bool, seconds=1.6, seed=4):
    """Frames of a camera polled like the batch runner (moving along +x), and those its
    on_frame hook saw."""
    cam = SimCamera(tex_world(), CAM, SimCameraParams(faults=FAULTS), seed=seed)
    seen = []
    if pipelined:
        cam.start_pipeline(seen.append)
    hist, out, t = PoseBuffer(), [], 0.0
    hist.add(Pose(0.0, np.array([0.0, 0.0, 1.0])))
    while t < seconds:
        t = round(t + 0.005, 9)
        hist.add(Pose(t, np.array([0.3 * t, 0.0, 1.0])))
        out += cam.poll(t, hist.attitude_position_at)
    cam.stop_pipeline()
    return out, seen


def test_pipelined_camera_gives_the_same_frames_bit_for_bit_and_hooks_them_in_capture_order():
    plain, _ = polled(False)
    piped, seen = polled(True)
    assert len(plain) == len(piped) > 30
    assert [(f.seq, f.t_s) for f in plain] == [(f.seq, f.t_s) for f in piped]
    assert all(np.array_equal(a.image, b.image) for a, b in zip(plain, piped))
    # the hook saw every frame made (delivered ones first, then those still in flight), in order
    assert [f.seq for f in seen[:len(piped)]] == [f.seq for f in piped]
    assert [f.seq for f in seen] == sorted(f.seq for f in seen)
    assert len({f.seq for f in plain}) < plain[-1].seq + 1          # the dropout left gaps


def test_pipelined_tracker_matches_in_line_processing_and_refuses_frames_out_of_order():
    frames, _ = polled(False, seconds=0.8)
    ref = FeatureTracker.from_config(load_config(), CAM)
    want = [ref.process(f.image, f.t_s) for f in frames]
    piped = PipelinedTracker(FeatureTracker.from_config(load_config(), CAM))
    try:
        for f in frames:
            piped.submit(f)
        got = [piped.process(f.image, f.t_s) for f in frames]
        assert all(np.array_equal(a.inliers_px, b.inliers_px) and a.n_tracked == b.n_tracked
                   for a, b in zip(want, got))
        assert piped.params is piped.tracker.params                  # the rest is the real tracker's
        piped.submit(frames[0])
        with pytest.raises(RuntimeError, match="order"):
            piped.process(frames[1].image, frames[1].t_s)
    finally:
        piped.close()


@pytest.mark.parametrize("state", ["mocap", "vo"])
def test_summary_and_trajectory_are_identical_with_pipelining_on_and_off(tmp_path, state):
    mission = tmp_path / "m.yaml"
    mission.write_text("name: short\naltitude_m: 1.0\nspeed_mps: 0.4\narrival_radius_m: 0.15\n"
                       "waypoints: [[6.5, 1.8]]\ntimeout_s: 4.0\n")
    runs = {}
    for pipeline in (False, True):
        cfg = load_config()
        cfg["sim"]["pipeline"] = pipeline
        cfg["sim_camera"]["faults"]["dropout"] = [[1.0, 1.3, 0.5]]
        cfg["sim_camera"]["faults"]["frozen"] = [[2.0, 2.3, 0.5]]
        result, _, _ = run_one(Scenario(cfg, WORLD, str(mission), state), 3)
        runs[pipeline] = result
    a, b = runs[False], runs[True]
    assert a.summary["frames"] > 90
    assert {k: v for k, v in a.summary.items() if k not in WALL_CLOCK} == \
        {k: v for k, v in b.summary.items() if k not in WALL_CLOCK}
    assert a.rows == b.rows
    assert np.array_equal(a.path_xy_m, b.path_xy_m) and np.array_equal(a.lost, b.lost)
