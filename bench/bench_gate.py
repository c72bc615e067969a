"""Benchmark of the signal gate on rendered analog-link video: for each artifact of
drivers/sim/analog.py at three strengths, the share of hit frames the gate catches (rejects, or
masks every hit row of), and the false rejects on clean video; plus the gate's cost per frame.

    .venv/bin/python bench/bench_gate.py [--frames 110] [--clean-frames 600] [--quality 80]
                                         [--seed 0] [--localization] [--json]

Video: the simulated camera (720x480, noise sigma 3, colour, a UVC receiver's MJPEG at
`--quality`) over three clean scenes: `textured` (configs/worlds/paper_textured.yaml along
its gravel/brick boundary, 0.5 m/s at 1 m, attitude wobble +-2 deg), `plain` (the plain floor of
paper_plain_strip.yaml, 0.5 m/s at 1 m), `fast` (textured, 1 m/s at 0.5 m, roll and pitch
+-10 deg at ~1.4 Hz, yaw 30 deg/s: ~15-25 px of image motion a frame). Each artifact clip
has `--frames` frames per scene, the fault over all but the first 10. A frame is hit as the
link's truth says (analog.Truth); caught = rejected, or (partial interference) all hit rows
masked. `--localization` runs the front end on the interference clips three ways (mask the hit
rows, reject the frame, no gate), and on the weakest weak signal and snow with and without the
gate, and scores the inliers against the true motion.
Prints figures; asserts nothing.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from drivers.sim.camera import SimCamera, SimCameraParams  # noqa: E402
from drivers.sim.world import load_world  # noqa: E402
from drivers.signal_gate import GateParams, SignalGate  # noqa: E402
from groundstation.camera_model import CameraModel  # noqa: E402
from groundstation.config import load_config  # noqa: E402

sys.path.insert(0, str(ROOT / "tests"))          # the gate clips' camera paths the tests use, one copy
from gate_scenes import SCENES  # noqa: E402

ARTIFACTS = ("snow", "weak", "interference", "sync", "blue", "black", "frozen")
STRENGTHS = (0.25, 0.5, 1.0)
FAULT_START = 10                      # clean frames before the fault in each clip
WORLDS = ROOT / "configs" / "worlds"




class Renderer:
    def __init__(self, quality: int):
        cfg = load_config()
        self.model = CameraModel.from_config(cfg)
        self.quality = quality
        self._worlds = {}

    def world(self, name: str):
        if name not in self._worlds:
            self._worlds[name] = load_world(WORLDS / name)
        return self._worlds[name]

    def clip(self, scene: str, n: int, faults=(), seed: int = 0, t0_s: float = 0.0):
        """[(t_s, image, truth, camera, pose)] of n captures (dropped ones left out)."""
        world_name, pose_at = SCENES[scene]
        params = SimCameraParams(latency_s=0.0, latency_jitter_s=0.0, color=True, mjpeg_quality=self.quality,
                                 faults=faults)
        cam = SimCamera(self.world(world_name), self.model, params, seed=seed)
        out = []
        for k in range(n):
            t = t0_s + k / params.rate_hz
            pose = pose_at(t)
            f = cam.capture(t, *pose)
            if f is not None:
                out.append((t, f.image, cam.last_truth, cam, pose))
        return out


def caught(res, truth) -> bool:
    if not res.valid:
        return True
    if truth.hit_rows is None or res.masked_rows is None:
        return False
    return bool(res.masked_rows[truth.hit_rows].all())


def detection_table(r: Renderer, params: GateParams, n: int, n_clean: int, seed: int = 0) -> dict:
    rows, ms_all = {}, []
    for kind in ARTIFACTS:
        for s in STRENGTHS:
            hit = got = masked = 0
            for i, scene in enumerate(SCENES):
                fault = (kind, FAULT_START / 30.0 - 1e-6, 1e3, s)
                gate = SignalGate(params)
                for t, img, truth, *_ in r.clip(scene, n, (fault,), seed=seed + 100 + i):
                    t0 = time.perf_counter()
                    res = gate.check(img, t)
                    ms_all.append((time.perf_counter() - t0) * 1e3)
                    if truth.hit:
                        hit += 1
                        got += caught(res, truth)
                        masked += res.valid and res.masked_rows is not None
            rows[f"{kind}@{s:g}"] = {"hit": hit, "caught": got, "caught_pct": round(100.0 * got / max(hit, 1), 1),
                                     "masked": masked}
    clean, ms_clean = {}, []
    for i, scene in enumerate(SCENES):
        gate = SignalGate(params)
        for t, img, *_ in r.clip(scene, n_clean, seed=seed + 200 + i):
            t0 = time.perf_counter()
            gate.check(img, t)
            ms_clean.append((time.perf_counter() - t0) * 1e3)
        c = gate.counts
        rej = sum(c.rejected.values())
        clean[scene] = {"frames": c.checked, "rejected": rej, "false_reject_pct": round(100.0 * rej / c.checked, 2),
                        "by_reason": {k: v for k, v in c.rejected.items() if v}, "masked_frames": c.masked_frames}
    a, b = np.array(ms_clean), np.array(ms_all)
    timing = {"clean_median_ms": round(float(np.median(a)), 3), "clean_p95_ms": round(float(np.percentile(a, 95)), 3),
              "faulted_median_ms": round(float(np.median(b)), 3), "faulted_p95_ms": round(float(np.percentile(b, 95)), 3)}
    return {"artifacts": rows, "clean": clean, "timing": timing}


def timing(r: Renderer, params: GateParams, n: int = 60, passes: int = 5) -> dict:
    """ms per gate.check on pre-rendered frames (no rendering in between): clean textured floor,
    weak signal 0.5 (every frame judged for static, with the temporal check), interference 0.5
    (bands masked)."""
    out = {}
    for name, faults in (("clean", ()), ("weak@0.5", (("weak", 0.0, 1e3, 0.5),)),
                         ("interference@0.5", (("interference", 0.0, 1e3, 0.5),))):
        frames = [(t, img) for t, img, *_ in r.clip("textured", n, faults, seed=400)]
        ms = []
        for _ in range(passes):
            gate = SignalGate(params)
            for t, img in frames:
                t0 = time.perf_counter()
                gate.check(img, t)
                ms.append((time.perf_counter() - t0) * 1e3)
        a = np.array(ms)
        out[name] = {"median_ms": round(float(np.median(a)), 3), "p95_ms": round(float(np.percentile(a, 95)), 3)}
    return out


# ---- localization under partial interference: mask vs reject ------------------------------
def true_motion_px(cam: SimCamera, pts_px: np.ndarray, pose0, pose1) -> np.ndarray:
    """Where the floor points seen at pts_px under pose0 appear under pose1 (pinhole camera)."""
    H0 = cam.floor_homography(*pose0)
    K_inv = np.linalg.inv(cam.model.K)
    rays = K_inv @ np.vstack([pts_px.T, np.ones(len(pts_px))])
    X = H0 @ rays
    xy = (X[:2] / X[2]).T
    return np.array([cam.project_floor_point(p, *pose1) for p in xy]).reshape(-1, 2)


LOCALIZATION_CASES = [("interference", s, mode) for s in STRENGTHS for mode in ("mask", "reject", "none")] + [
    (kind, 0.25, mode) for kind in ("weak", "snow") for mode in ("gate", "none")]


def localization(r: Renderer, cfg: dict, n: int) -> dict:
    """The front end behind the gate on faulted clips (textured and fast scenes), scored against
    the true image motion: an inlier is true when within 2 px of where the floor point it
    came from really moved; a frame is tracked with >= 15 true inliers, >= 60 % of them.
    Modes: mask (the gate masks hit rows), reject (`partial: reject`), gate (whole-frame
    faults), none (every frame to the front end, no gate)."""
    from groundstation.vision import FeatureTracker
    out = {}
    for kind, s, mode in LOCALIZATION_CASES:
        params = replace(GateParams.from_config(cfg), partial="reject" if mode == "reject" else "mask")
        tracked = frames = good_sum = bad_sum = 0
        for i, scene in enumerate(("textured", "fast")):
            clip = r.clip(scene, n, ((kind, FAULT_START / 30.0 - 1e-6, 1e3, s),), seed=300 + i)
            gate, ft = SignalGate(params), FeatureTracker.from_config(cfg, r.model)
            prev_pose = None
            for k, (t, img, truth, cam, pose) in enumerate(clip):
                res = gate.check(img, t)
                frames += k >= FAULT_START
                if mode != "none" and not res.valid:
                    continue
                gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
                fr = ft.process(gray, t, masked_rows=res.masked_rows if mode != "none" else None)
                if prev_pose is not None and k >= FAULT_START and fr.n_inliers:
                    expect = true_motion_px(cam, fr.prev_inliers_px, prev_pose, pose)
                    err = np.linalg.norm(expect - fr.inliers_px, axis=1)
                    good, bad = int((err <= 2.0).sum()), int((err > 2.0).sum())
                    good_sum += good
                    bad_sum += bad
                    tracked += good >= 15 and good >= 0.6 * (good + bad)
                prev_pose = pose
        out[f"{kind}@{s:g}/{mode}"] = {
            "frames": frames, "tracked_pct": round(100.0 * tracked / max(frames, 1), 1),
            "true_inliers_per_frame": round(good_sum / max(frames, 1), 1),
            "false_inliers_per_frame": round(bad_sum / max(frames, 1), 1)}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=110, help="frames per artifact clip and scene")
    ap.add_argument("--clean-frames", type=int, default=600, help="frames per clean scene")
    ap.add_argument("--quality", type=int, default=80, help="MJPEG quality (0 = raw)")
    ap.add_argument("--seed", type=int, default=0, help="offset of every clip's seed")
    ap.add_argument("--localization", action="store_true", help="also score mask vs reject with the front end")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    cfg = load_config()
    r = Renderer(args.quality)
    load_before = os.getloadavg()
    result = {"size_px": [r.model.width_px, r.model.height_px], "mjpeg_quality": args.quality,
              **detection_table(r, GateParams.from_config(cfg), args.frames, args.clean_frames, args.seed)}
    result["timing_prerendered"] = timing(r, GateParams.from_config(cfg))
    if args.localization:
        result["localization"] = localization(r, cfg, args.frames)
    result["loadavg_1min"] = [round(load_before[0], 2), round(os.getloadavg()[0], 2)]
    result["cpus"] = os.cpu_count()
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"signal gate on rendered video: {result['size_px'][0]}x{result['size_px'][1]}, colour, MJPEG quality "
          f"{args.quality}; 3 scenes x {args.frames - FAULT_START} faulted frames per cell")
    print(f"{'artifact':14s}" + "".join(f"{'strength ' + format(s, 'g'):>18s}" for s in STRENGTHS))
    for kind in ARTIFACTS:
        cells = [result["artifacts"][f"{kind}@{s:g}"] for s in STRENGTHS]
        print(f"{kind:14s}" + "".join(f"{c['caught_pct']:6.1f} % ({c['caught']}/{c['hit']})".rjust(18) for c in cells))
    print("clean video (false rejects):")
    for scene, c in result["clean"].items():
        print(f"  {scene:9s} {c['false_reject_pct']:5.2f} % ({c['rejected']}/{c['frames']}) {c['by_reason'] or ''}"
              f"  frames with masked rows: {c['masked_frames']}")
    t = result["timing"]
    print(f"gate per frame: clean median {t['clean_median_ms']:.3f} ms (p95 {t['clean_p95_ms']:.3f}), "
          f"faulted median {t['faulted_median_ms']:.3f} ms (p95 {t['faulted_p95_ms']:.3f})")
    print("gate per frame on pre-rendered frames: " + ", ".join(
        f"{k} median {v['median_ms']:.3f} ms (p95 {v['p95_ms']:.3f})" for k, v in result["timing_prerendered"].items()))
    print(f"load average (1 min) {result['loadavg_1min'][0]} at the start, {result['loadavg_1min'][1]} at the end, "
          f"{result['cpus']} CPUs; OpenCV on 1 thread")
    if args.localization:
        print("front end behind the gate (textured + fast), inliers scored against the true motion (<= 2 px):")
        for k, v in result["localization"].items():
            print(f"  {k:26s} tracked {v['tracked_pct']:5.1f} % of {v['frames']} frames, true inliers "
                  f"{v['true_inliers_per_frame']:5.1f}/frame, false {v['false_inliers_per_frame']:5.1f}/frame")
    return 0


if __name__ == "__main__":
    sys.exit(main())
