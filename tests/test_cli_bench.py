"""`groundstation bench` as a user runs it: figures on stdout, clear errors on bad input,
memory that does not grow with --frames."""
import json
import re
import subprocess
import sys
import tracemalloc
import weakref

import cv2
import numpy as np
import pytest

from drivers.synthetic import synthetic_sequence
from groundstation.cli.bench import MAX_FRAMES, Reservoir, run_bench
from groundstation.config import load_config

STAGES_FE = {"detect", "track", "ransac", "undistort", "detect_wait", "other", "total", "cpu"}
STAGES_BARE = {"detect", "track", "ransac", "other", "total", "cpu"}


def gs(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "groundstation", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_bench_json_on_the_synthetic_sequence():
    r = gs("bench", "--frames", "12", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)                  # exactly one JSON object
    assert out["frames"] == 12
    for key in ("vision_ms", "apf_ms", "step_ms"):
        assert out[key]["median"] > 0 and out[key]["p99"] >= out[key]["median"]
    assert out["fps"] > 0 and out["inliers"]["median"] >= 80
    # The per-stage split of both pipelines, and their ratio.
    assert set(out["frontend_stages_ms"]) == STAGES_FE and set(out["bare_stages_ms"]) == STAGES_BARE
    for split in (out["frontend_stages_ms"], out["bare_stages_ms"]):
        for s in ("detect", "track", "total"):
            assert split[s]["median"] > 0
        assert split["cpu"]["mean"] > 0
    fe_split, bare_split = out["frontend_stages_ms"], out["bare_stages_ms"]
    assert bare_split["total"]["mean"] >= bare_split["detect"]["mean"] + bare_split["track"]["mean"] - 1e-3
    # The front end's overlap (the default, auto: overlapping first): the detection runs while
    # it tracks, so its total is the tracking thread's stages plus its wait for the detection,
    # and at least the detection.
    assert out["overlap"] == "auto" and out["overlapped_frames"] == 11 and fe_split["detect_wait"]["mean"] > 0
    assert fe_split["total"]["mean"] >= fe_split["track"]["mean"] + fe_split["detect_wait"]["mean"] - 1e-3
    assert fe_split["total"]["mean"] >= fe_split["detect"]["mean"] - 1e-3
    # ... and the same front end without it, interleaved, gave the very inliers of every frame.
    assert out["sequential_frames_differing"] == 0
    assert out["sequential_frontend_ms"]["total"]["median"] > 0 and out["sequential_vs_bare"] > 0
    assert out["cv_threads"] == cv2.getNumThreads()      # OpenCV's own pool, as in this process
    fe, bare = out["frontend_stages_ms"]["total"]["median"], out["bare_stages_ms"]["total"]["median"]
    assert out["frontend_vs_bare"] == pytest.approx(fe / bare, rel=0.01)
    fe, bare = out["frontend_stages_ms"]["cpu"]["mean"], out["bare_stages_ms"]["cpu"]["mean"]
    assert out["frontend_vs_bare_cpu"] == pytest.approx(fe / bare, rel=0.01)
    assert out["vision_ms"] == out["frontend_stages_ms"]["total"]


def test_bench_on_a_video_file(tmp_path):
    path = tmp_path / "flight.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (720, 480))
    for _, gray in synthetic_sequence(10, seed=2):
        w.write(cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR))
    w.release()
    r = gs("bench", "--video", str(path), "--json")          # asks for 300: the file has 10
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["frames"] == 10 and out["inliers"]["median"] >= 50
    assert out["source"] == str(path) and out["frontend_vs_bare"] > 0


def _figures(line: str, label: str) -> list[float]:
    """The numbers after `label` on a row of the human output ('-' and 'x' dropped)."""
    assert line.startswith(label), (line, label)
    return [float(v.rstrip("x")) for v in line[len(label):].replace("/", " ").split() if v != "-"]


def test_bench_human_output_gives_each_stage_and_the_ratio_to_the_bare_calls():
    """What a user reads: each stage timed (median <= p99, all positive), the ratio column
    agreeing with the figures beside it, the front end / bare ratio printed and plausible (the
    two run the same work in turn on the same frames), the step and throughput consistent."""
    r = gs("bench", "--frames", "20")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    head = lines[0]
    assert head.startswith("groundstation bench: 20 frames 720x480 (built-in synthetic sequence)")
    assert int(re.search(r"median inliers (\d+)", head).group(1)) >= 80
    rows = {}
    for label in ("detect", "track (LK)", "RANSAC", "undistort", "waiting for the detection", "other", "total",
                  "CPU time, all threads"):
        line = next(l for l in lines if l.startswith(label + " "))
        rows[label] = _figures(line, label)
    for label, v in rows.items():
        if label in ("undistort", "waiting for the detection"):     # the front end's own: no bare figure
            assert len(v) == 2 and 0 < v[0] <= v[1], (label, v)
            continue
        fe_med, fe_p99, bare_med, bare_p99, ratio = v
        floor = 0.0 if label == "other" else 1e-3         # "other": bookkeeping, may round to 0
        assert floor < fe_med <= fe_p99 and floor < bare_med <= bare_p99, (label, v)
        rounding = 0.006 + ratio * (0.0005 / fe_med + 0.0005 / bare_med)
        assert ratio == pytest.approx(fe_med / bare_med, abs=rounding), (label, v)
    fe_total, bare_total = rows["total"][0], rows["total"][2]
    assert fe_total >= max(rows["detect"][0], rows["track (LK)"][0])
    m = re.search(r"front end / bare OpenCV calls of the paper's pipeline: ([\d.]+)x \(CPU time: ([\d.]+)x\)",
                  r.stdout)
    assert m, r.stdout
    ratio, cpu_ratio = float(m.group(1)), float(m.group(2))
    assert ratio == pytest.approx(fe_total / bare_total, abs=0.0005 + ratio * (0.0005 / fe_total + 0.0005 / bare_total))
    assert 1 / 3 <= ratio <= 3 and 1 / 3 <= cpu_ratio <= 3
    nav = _figures(next(l for l in lines if l.startswith("navigator step (APF)")), "navigator step (APF)")
    step = _figures(next(l for l in lines if l.startswith("whole step")), "whole step")
    apf = _figures(next(l for l in lines if l.startswith("APF alone, 100 features")), "APF alone, 100 features")
    fmap = _figures(next(l for l in lines if l.startswith("field map 40x30")), "field map 40x30, 100 features")
    for v in (nav, step, apf, fmap):
        assert len(v) == 2 and 0 < v[0] <= v[1], v
    assert step[0] >= fe_total - 0.001 and step[0] >= nav[0] - 0.001    # each step = front end + navigator
    fps = float(re.search(r"front end \+ navigator throughput: ([\d.]+) frames/s", r.stdout).group(1))
    assert 0.2 <= fps * step[0] / 1000.0 <= 1.5, (fps, step)


def test_bench_overlap_never_and_one_opencv_thread():
    r = gs("bench", "--frames", "8", "--overlap", "never", "--cv-threads", "1", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["overlap"] == "never" and out["overlapped_frames"] == 0 and out["cv_threads"] == 1
    assert out["sequential_frontend_ms"] is None and out["frontend_stages_ms"]["detect_wait"]["mean"] == 0
    fe = out["frontend_stages_ms"]
    assert fe["total"]["mean"] >= fe["detect"]["mean"] + fe["track"]["mean"] - 1e-3
    r = gs("bench", "--frames", "4", "--cv-threads", "1", "--overlap", "always")
    assert r.returncode == 0, r.stderr
    assert "OpenCV threads 1 for both pipelines; front end overlap always: 3 of 3 frames" in r.stdout
    assert "the same front end without the overlap, interleaved" in r.stdout


@pytest.mark.parametrize("args", [["--cv-threads", "0"], ["--cv-threads", "two"], ["--cv-threads", "65"],
                                  ["--overlap", "maybe"]])
def test_bad_bench_options_are_one_line_exit_2(args):
    r = gs("bench", "--frames", "4", *args, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert args[0] in lines[-1] and "Traceback" not in r.stderr


def test_missing_and_unreadable_video_exit_2(tmp_path):
    r = gs("bench", "--video", str(tmp_path / "nope.mp4"))
    assert r.returncode == 2 and "nope.mp4: video file not found" in r.stderr
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(np.random.default_rng(0).bytes(2000))
    r = gs("bench", "--video", str(junk))
    assert r.returncode == 2 and "junk.mp4" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("frames", ["0", "1", "-5", "abc", "2.5", "1e3", "", str(MAX_FRAMES + 1), "10000000",
                                    "9" * 400])
def test_bad_frame_counts_are_one_line_exit_2(frames):
    r = gs("bench", "--frames", frames, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--frames" in lines[0] and str(MAX_FRAMES) in lines[0]
    assert len(lines[0]) < 200 and "Traceback" not in r.stderr


def test_the_bench_keeps_no_frame_behind():
    # What grew before: the list of all frames (and the synthetic floor, with the square of
    # the length). Now at most the current and the previous frame are alive at any time.
    cfg = load_config()
    alive, most = [], 0

    def frames(n):
        nonlocal most
        for t_s, g in synthetic_sequence(n, 160, 120):
            alive.append(weakref.ref(g))
            most = max(most, sum(r() is not None for r in alive))
            yield t_s, g

    out = run_bench(cfg, frames(400))
    assert out["frames"] == 400 and most <= 3


def test_the_synthetic_sequence_needs_the_same_memory_whatever_its_length():
    sizes = []
    for n in (10, 10_000_000):
        tracemalloc.start()
        next(iter(synthetic_sequence(n)))
        sizes.append(tracemalloc.get_traced_memory()[1] / 2 ** 20)
        tracemalloc.stop()
    assert sizes[1] == pytest.approx(sizes[0], abs=1.0) and sizes[1] < 100, sizes


def test_the_synthetic_sequence_is_the_same_whatever_its_length():
    short = [g for _, g in synthetic_sequence(4)]
    long_ = synthetic_sequence(10_000_000)          # made lazily: nothing is allocated per frame ahead
    for a, (_, b) in zip(short, long_):
        assert np.array_equal(a, b)


def test_reservoir_is_bounded_and_keeps_percentiles():
    rng = np.random.default_rng(0)
    x = rng.lognormal(0.0, 0.5, 50_000)
    r = Reservoir(size=5000, seed=1)
    for v in x:
        r.add(float(v))
    assert len(r.sample) == 5000 and r.n == 50_000
    s = r.stats()
    assert s["median"] == pytest.approx(np.median(x), rel=0.03)
    assert s["p99"] == pytest.approx(np.percentile(x, 99), rel=0.05)
    assert s["mean"] == pytest.approx(x.mean(), abs=1e-4)
    exact = Reservoir(size=5000)
    for v in x[:1000]:
        exact.add(float(v))
    assert exact.stats()["median"] == round(float(np.median(x[:1000])), 4)    # exact below the size
