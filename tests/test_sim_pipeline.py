"""The pipelined batch simulator (render and front end on worker threads, or in child
processes) gives the very same frames, summary and trajectory as everything on one thread, for
a seed, faults included; its children never outlive a run, whatever way it ends."""
import contextlib
import json
import multiprocessing as mp
import os
import signal

import numpy as np
import pytest

from drivers.sim.camera import SimCamera, SimCameraParams
from drivers.synthetic import textured_floor
from drivers.sim.world import World
from groundstation.camera_model import CameraModel
from groundstation.cli._runs import Scenario, run_one
from groundstation.config import DEFAULTS_PATH, load_config
from groundstation.interfaces import Pose
from groundstation.cli import main
from groundstation.cli._runs import run_in_worker
from groundstation.config import ConfigError
from groundstation.sim_pipeline import DEFAULT_SLOTS, PipelineError, ProcessPipeline
from groundstation.simulate import PipelinedTracker
from groundstation.timebuffer import PoseBuffer
from groundstation.vision import FeatureTracker, FrontendParams

CONFIGS = DEFAULTS_PATH.parent
WORLD = str(CONFIGS / "worlds" / "test_gap_detour.yaml")
CAM = CameraModel.pinhole_from_fov(720, 480, 120.0)
FAULTS = (("dropout", 0.3, 0.5, 0.5), ("frozen", 0.6, 0.9, 0.5), ("snow", 1.0, 1.1), ("interference", 1.2, 1.4, 0.5))
WALL_CLOCK = ("wall_time_s", "realtime_factor")


def tex_world():
    f = textured_floor(1200, 1200, 3)
    f.setflags(write=False)
    return World("tex", None, f, 0.005, (-3.0, -3.0), (0.0, 0.0, 0.0))


class StraightFlight:
    """Poses along +x at 0.3 m/s, 1 m up, in 5 ms steps, as the batch runner polls a camera;
    `t` is the time polled last."""

    def __init__(self):
        self.hist, self.t = PoseBuffer(), 0.0
        self.hist.add(Pose(0.0, np.array([0.0, 0.0, 1.0])))

    def step(self, cam) -> list:
        self.t = round(self.t + 0.005, 9)
        self.hist.add(Pose(self.t, np.array([0.3 * self.t, 0.0, 1.0])))
        return cam.poll(self.t, self.hist.attitude_position_at)


def polled(pipelined, seconds=1.6, seed=4, after_s=0.0, faults=FAULTS):
    """Frames of a camera polled like the batch runner (moving along +x), and those its
    on_frame hook saw. `pipelined`: False, True (a render thread) or "process" (a render child
    feeding a front-end child); `after_s`: polled on in line that long after the pipeline stops."""
    cam = SimCamera(tex_world(), CAM, SimCameraParams(faults=faults), seed=seed)
    seen, procs = [], None
    if pipelined == "process":
        procs = ProcessPipeline(FeatureTracker.from_config(load_config(), CAM), cam.frame_nbytes)
        cam.start_process_pipeline(procs)
    elif pipelined:
        cam.start_pipeline(seen.append)
    flight, out = StraightFlight(), []
    try:
        while flight.t < seconds + after_s:
            if flight.t >= seconds and pipelined:
                cam.stop_pipeline()
                pipelined = False
            out += flight.step(cam)
        cam.stop_pipeline()
    finally:
        if procs is not None:
            procs.close()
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


def test_camera_rendering_in_a_child_process_gives_the_same_frames_and_continues_in_line_where_it_stopped():
    plain, _ = polled(False, seconds=1.2, after_s=0.6)
    piped, _ = polled("process", seconds=1.2, after_s=0.6)
    assert len(plain) == len(piped) > 40
    assert [(f.seq, f.t_s) for f in plain] == [(f.seq, f.t_s) for f in piped]
    # bit for bit, faults (dropout, repeat, snow, interference) included, before and after the
    # stop: the child handed its noise and link state back
    assert all(np.array_equal(a.image, b.image) for a, b in zip(plain, piped))
    assert not mp.active_children()


def test_a_frame_held_longer_than_the_frame_ring_is_repeated_bit_for_bit_by_the_render_child():
    # the render child renders into the ring's slots and keeps the last picture there for a
    # repeat: a freeze of 0.7 s (21 frames) outlasts every slot of the ring (12)
    held = (("frozen", 0.3, 1.0, 1.0),)
    plain, _ = polled(False, seconds=1.3, faults=held)
    piped, _ = polled("process", seconds=1.3, faults=held)
    assert [(f.seq, f.t_s) for f in plain] == [(f.seq, f.t_s) for f in piped]
    assert all(np.array_equal(a.image, b.image) for a, b in zip(plain, piped))
    frozen = [f for f in piped if 0.32 < f.t_s - 0.15 < 0.98]       # exposed inside the freeze
    assert len(frozen) > DEFAULT_SLOTS
    assert all(np.array_equal(f.image, frozen[0].image) for f in frozen)
    assert not np.array_equal(piped[0].image, piped[-1].image)      # it moved before and after


def short_mission(tmp_path, timeout_s=4.0):
    mission = tmp_path / "m.yaml"
    mission.write_text("name: short\naltitude_m: 1.0\nspeed_mps: 0.4\narrival_radius_m: 0.15\n"
                       f"waypoints: [[6.5, 1.8]]\ntimeout_s: {timeout_s}\n")
    return str(mission)


def faulty_config(pipeline):
    cfg = load_config()
    cfg["sim"]["pipeline"] = pipeline
    cfg["sim_camera"]["faults"]["dropout"] = [[1.0, 1.3, 0.5]]
    cfg["sim_camera"]["faults"]["frozen"] = [[2.0, 2.3, 0.5]]
    return cfg


@pytest.mark.parametrize("state", ["mocap", "vo"])
def test_summary_and_trajectory_are_identical_in_processes_threads_and_in_line(tmp_path, state):
    shm_before = set(os.listdir("/dev/shm"))
    runs = {mode: run_one(Scenario(faulty_config(mode), WORLD, short_mission(tmp_path), state), 3)[0]
            for mode in ("off", "thread", "process")}
    a = runs["off"]
    assert a.summary["frames"] > 90
    for mode, b in runs.items():
        assert b.pipeline == mode and b.pipeline_note == ""
        assert {k: v for k, v in a.summary.items() if k not in WALL_CLOCK} == \
            {k: v for k, v in b.summary.items() if k not in WALL_CLOCK}
        assert a.rows == b.rows
        assert np.array_equal(a.path_xy_m, b.path_xy_m) and np.array_equal(a.lost, b.lost)
    # nothing left behind: no child process, nothing in /dev/shm
    assert not mp.active_children()
    assert set(os.listdir("/dev/shm")) <= shm_before


def test_colour_frames_through_a_uvc_receiver_are_identical_in_processes_and_in_line(tmp_path):
    """BGR frames (the front end converts them; the render child leaves their detection to it)."""
    runs = {}
    for mode in ("off", "process"):
        cfg = faulty_config(mode)
        cfg["sim_camera"].update(color=True, mjpeg_quality=80)
        cfg["sim_camera"]["faults"]["interference"] = [[0.5, 1.5, 0.5]]
        runs[mode] = run_one(Scenario(cfg, WORLD, short_mission(tmp_path, 2.5), "mocap"), 5)[0]
    a, b = runs["off"], runs["process"]
    assert b.pipeline == "process" and a.summary["frames"] > 60
    assert a.rows == b.rows
    assert {k: v for k, v in a.summary.items() if k not in WALL_CLOCK} == \
        {k: v for k, v in b.summary.items() if k not in WALL_CLOCK}
    # the CPU time of each process of the run is reported (for the benchmark)
    assert set(b.cpu_s) == {"parent_s", "render_s", "frontend_s"} and all(v > 0 for v in b.cpu_s.values())
    assert set(a.cpu_s) == {"parent_s"}


def test_the_cli_says_which_pipeline_ran_and_a_yaml_off_means_in_line(tmp_path):
    out = tmp_path / "run"
    assert main(["sim", "--world", WORLD, "--mission", short_mission(tmp_path, 1.0), "--out", str(out)]) == 0
    assert json.loads((out / "summary.json").read_text())["pipeline"] == "process"      # the default
    user = tmp_path / "user.yaml"
    user.write_text("sim:\n  pipeline: off\n")               # YAML reads a bare off as false
    assert load_config(user)["sim"]["pipeline"] == "off"
    assert main(["sim", "--world", WORLD, "--mission", short_mission(tmp_path, 1.0), "--out", str(out),
                 "--config", str(user)]) == 0
    assert json.loads((out / "summary.json").read_text())["pipeline"] == "off"
    user.write_text("sim:\n  pipeline: fast\n")
    with pytest.raises(ConfigError, match=r"user.yaml: sim.pipeline: expected one of off, process, thread"):
        load_config(user)


def _pipeline_in_daemon(args):
    sc, seed = args
    r = run_one(sc, seed)[0]
    return r.pipeline, r.pipeline_note


def test_workers_run_in_line_and_a_daemonic_process_falls_back_to_threads(tmp_path):
    sc = Scenario(load_config(), WORLD, short_mission(tmp_path, 1.0), "mocap")
    r = run_in_worker(sc, 0)
    assert r.pipeline == "off" and "worker" in r.pipeline_note
    with mp.get_context("fork").Pool(1) as pool:          # pool workers are daemonic: no children
        mode, note = pool.map(_pipeline_in_daemon, [(sc, 0)])[0]
    assert mode == "thread" and "daemonic" in note
    assert run_one(sc, 0)[0].pipeline == "process"      # and here, where children are possible


class Killer:
    """An observer that kills one of the pipeline's children (or interrupts) at frame 30."""

    def __init__(self, what):
        self.what, self.n = what, 0

    def observe(self, rec):
        self.n += rec.frontend is not None
        if self.n == 30:
            if self.what == "interrupt":
                raise KeyboardInterrupt
            child = next(p for p in mp.active_children() if p.name == self.what)
            os.kill(child.pid, signal.SIGKILL)

    def close(self):
        pass


@pytest.mark.parametrize("what, error", [("sim-frontend", PipelineError), ("sim-render", PipelineError),
                                         ("interrupt", KeyboardInterrupt)])
def test_a_dead_child_or_ctrl_c_ends_the_run_with_one_error_and_no_child_left(tmp_path, what, error):
    sc = Scenario(faulty_config("process"), WORLD, short_mission(tmp_path), "mocap")
    with pytest.raises(error) as exc:
        run_one(sc, 3, (Killer(what),))
    if error is PipelineError:
        role = "front-end" if what == "sim-frontend" else "render"
        assert str(exc.value) == f"simulation pipeline: the {role} process died (exit code -9)"
    assert not mp.active_children()


@pytest.mark.parametrize("sigma", [3.0, 40.0, 120.0])
def test_the_sensor_noise_is_the_saturated_sum_of_the_seeded_gaussian_table(sigma):
    """The noise as first written (Generator.bytes through the int16 table, cv2.add) is what
    the faster path gives, bit for bit, frame after frame, also when the frame size leaves half
    a 64-bit draw over (odd sizes take the plain path)."""
    import cv2

    from drivers.sim.camera import _gaussian_lut
    for w, h in ((720, 480), (33, 7)):
        cam = SimCamera(tex_world(), CameraModel.pinhole_from_fov(w, h, 90.0), SimCameraParams(noise_sigma=sigma),
                        seed=11)
        ref_rng = np.random.default_rng(np.random.SeedSequence(11).spawn(4)[0])      # the camera's noise stream
        lut = _gaussian_lut(sigma)
        img = (np.random.default_rng(1).random((h, w)) * 255).astype(np.uint8)
        img[0, :5] = (0, 1, 254, 255, 128)
        for _ in range(3):
            u = np.frombuffer(ref_rng.bytes(h * w), np.uint8).reshape(h, w)
            want = cv2.add(img, cv2.LUT(u, lut), dtype=cv2.CV_8U)
            assert np.array_equal(cam._add_noise(img), want)
        assert cam._noise_rng.bit_generator.state["state"] == ref_rng.bit_generator.state["state"]


@contextlib.contextmanager
def camera_in_a_child(tracker, wait_s: float):
    """A camera rendering in a child process and feeding `tracker`'s front-end child (the
    pipeline waits `wait_s` for a frame); both stopped on the way out, whatever happened."""
    cam = SimCamera(tex_world(), CAM, SimCameraParams(), seed=2)
    procs = ProcessPipeline(tracker, cam.frame_nbytes, wait_s=wait_s)
    cam.start_process_pipeline(procs)
    try:
        yield cam
    finally:
        cam.stop_pipeline(abort=True)
        procs.close()


def fly_until_it_fails(cam, seconds: float, match: str) -> StraightFlight:
    """Poll `cam` along a straight flight until the pipeline raises `match` (within `seconds`)."""
    flight = StraightFlight()
    with pytest.raises(PipelineError, match=match):
        while flight.t < seconds:
            flight.step(cam)
    return flight


def test_a_child_that_stops_answering_gives_one_error_after_the_wait_not_a_hang():
    with camera_in_a_child(FeatureTracker.from_config(load_config(), CAM), wait_s=1.0) as cam:
        frontend = next(p for p in mp.active_children() if p.name == "sim-frontend")
        os.kill(frontend.pid, signal.SIGSTOP)
        try:
            flight = fly_until_it_fails(cam, 2.0, r"^simulation pipeline: no frame from the children for 1 s$")
        finally:
            os.kill(frontend.pid, signal.SIGCONT)
    assert flight.t < 1.0           # the first frame due (at ~0.15 s) was the one waited for
    assert not mp.active_children()


class FailingDetector(FeatureTracker):
    """A tracker whose detection fails at its `fail_at`-th frame (in the render child, the copy
    that detects)."""

    def __init__(self, fail_at: int):
        super().__init__(FrontendParams.from_config(load_config()), CAM)
        self.fail_at, self.calls = fail_at, 0

    def detect(self, gray, masked_rows=None):
        self.calls += 1
        if self.calls == self.fail_at:
            raise ValueError("corner response failed")
        return super().detect(gray, masked_rows)


def test_a_detection_that_fails_in_the_render_child_gives_one_error_naming_it_and_no_child_left():
    with camera_in_a_child(FailingDetector(fail_at=20), wait_s=5.0) as cam:
        flight = fly_until_it_fails(cam, 3.0, r"^simulation pipeline: render: ValueError: corner response failed$")
    assert flight.t < 1.5           # the failed frame (the 20th, delivered at ~0.8 s) was the one
    assert not mp.active_children()


def test_the_render_childs_error_is_reported_even_when_its_end_is_seen_before_the_error_arrives(monkeypatch):
    """The render child fails and ends while the front end, which passes its error on, is held:
    the parent sees the end first (a busy machine's order), and still reports the error."""
    with camera_in_a_child(FailingDetector(fail_at=5), wait_s=5.0) as cam:
        frontend = next(p for p in mp.active_children() if p.name == "sim-frontend")
        os.kill(frontend.pid, signal.SIGSTOP)
        waits = []
        wait_for_report = ProcessPipeline._raise_reported

        def resume_then_wait(self, *args):
            waits.append(1)
            os.kill(frontend.pid, signal.SIGCONT)          # the end is seen: let the error come
            return wait_for_report(self, *args)

        monkeypatch.setattr(ProcessPipeline, "_raise_reported", resume_then_wait)
        try:
            fly_until_it_fails(cam, 3.0, r"^simulation pipeline: render: ValueError: corner response failed$")
        finally:
            os.kill(frontend.pid, signal.SIGCONT)
    assert waits                    # the end was seen before the error
    assert not mp.active_children()
