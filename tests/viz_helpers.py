"""Shared by the viewer tests: seeded synthetic loop records (the real front end and navigator
on a textured floor seen while moving), a configuration on free ports, and readers of a recording
(`rerun.chunk.RrdReader`); the module-scoped fixtures `cfg` and `synthetic` (a test module
imports them by name). Importable: pytest puts tests/ on sys.path."""
from __future__ import annotations

import socket
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from rerun.chunk import RrdReader

from groundstation.camera_model import CameraModel
from groundstation.config import load_config
from groundstation.interfaces import Pose
from groundstation.navigator import Navigator
from groundstation.records import LoopRecord
from groundstation.vision import FeatureTracker

REPO = Path(__file__).resolve().parent.parent
ISSUE_PATHS = [
    "world", "world/floor", "world/waypoints", "world/trajectory", "world/drone", "world/drone/camera",
    "world/drone/camera/image", "world/drone/camera/features", "world/drone/camera/charge",
    "world/drone/camera/field", "world/drone/camera/zones", "world/drone/camera/velocity",
    "metrics/lambda", "metrics/latency_ms", "metrics/inliers", "metrics/tracked", "metrics/battery_v", "metrics/link_quality",
    "metrics/mocap_hz", "log"]
PER_FRAME = ["world/drone", "world/drone/camera/image", "world/drone/camera/features",
             "world/drone/camera/field", "world/drone/camera/zones", "world/drone/camera/velocity",
             "metrics/inliers", "metrics/tracked", "metrics/latency_ms"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---- synthetic loop: real front end and navigator on a textured floor seen while moving --------
def textured(h: int, w: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.normal(0, 1, (h, w)), (0, 0), 2.0)
    img = 128 + 45 * img / img.std()
    img[:, w // 3: w // 3 + 250] = 128          # a plain band: features thin out, zones shift
    return np.clip(img, 0, 255).astype(np.uint8)


def synthetic_records(cfg: dict, n: int, seed: int = 0):
    camera = CameraModel.from_config(cfg)
    tracker = FeatureTracker.from_config(cfg, camera)
    nav = Navigator.from_config(cfg, camera)
    floor = textured(camera.height_px + 60, camera.width_px + 12 * n, seed)
    rng = np.random.default_rng(seed + 1)
    recs = []
    for k in range(n):
        t = k / 30.0
        frame = floor[30: 30 + camera.height_px, 12 * k: 12 * k + camera.width_px]
        frame = cv2.add(frame, rng.normal(0, 2, frame.shape).astype(np.int8), dtype=cv2.CV_8U)
        fe = tracker.process(frame, t)
        # goal to the body's front-left, so the goal arrow is not along an image axis
        step = nav.step(fe.inliers_px, np.array([0.3, 0.2]), t)
        pose = Pose(t, np.array([0.05 * k, 0.0, 1.0]))
        recs.append(LoopRecord(
            frame_index=k, t_s=t, image=frame, frontend=fe, nav=step, pose_est=pose, pose_true=pose,
            waypoint_index=0 if k < n // 2 else 1, n_waypoints=2,
            waypoints_xy_m=np.array([[1.0, 0.0], [2.0, 0.5]]), goal_distance_m=2.0 - 0.05 * k,
            supervisor_state="FLYING", events=("HOLD requested",) if k == 5 else (),
            tracked=fe.n_inliers >= 20, health={"battery_v": 3.9, "link_quality": 99.0, "mocap_hz": 100.0},
            step_ms=5.0, cmd_body_mps=step.v_cmd_body_mps))
    return camera, recs


def viz_config() -> dict:
    """The default configuration with the viewer's ports free (tests run beside a real viewer)."""
    c = load_config()
    c["viz"]["grpc_port"] = free_port()
    c["viz"]["connect_url"] = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    return c


def read_rrd(path) -> dict:
    """entity path -> {"static": [record batches], "temporal": [record batches]}"""
    out: dict = {}
    with warnings.catch_warnings():      # files saved by a viewer client have no footer: fine here
        warnings.filterwarnings("ignore", message=".*no footer.*")
        chunks = list(RrdReader(str(path)).stream())
    for chunk in chunks:
        d = out.setdefault(chunk.entity_path.lstrip("/"), {"static": [], "temporal": []})
        d["static" if chunk.is_static else "temporal"].append(chunk.to_record_batch())
    return out


def column_by_frame(entity: dict, column: str) -> dict:
    """frame -> value of `column` (lists of per-instance values)."""
    res = {}
    for rb in entity["temporal"]:
        if column not in rb.schema.names:
            continue
        for f, v in zip(rb.column("frame").to_pylist(), rb.column(column).to_pylist()):
            if v is not None:
                res[f] = v
    return res


def blob(value) -> bytes:
    """A Blob cell (one instance: a list of uint8) as bytes."""
    return bytes(value[0])


def rgb_of(packed) -> np.ndarray:
    c = np.asarray(packed, np.uint64)
    return np.column_stack([(c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255]).astype(np.uint8)


@pytest.fixture(scope="module")
def cfg():
    """The viewer tests' configuration (one per test module)."""
    return viz_config()


@pytest.fixture(scope="module")
def synthetic(cfg):
    """(camera, 40 seeded loop records) for the configuration."""
    return synthetic_records(cfg, 40)


ROW_FACTS = {"rerun.controls.RowId", "log_time", "log_tick"}     # of when a row was sent, not what it shows


def rows_by_frame(entity: dict) -> dict:
    """frame -> {column: value} of an entity's temporal rows (component columns and capture
    time), without the facts of when each row was sent."""
    out: dict = {}
    for rb in entity["temporal"]:
        cols = [n for n in rb.schema.names if n not in ROW_FACTS and n != "frame"]
        frames = rb.column("frame").to_pylist()
        values = {n: rb.column(n).cast("int64").to_pylist() if n == "capture_time" else rb.column(n).to_pylist()
                  for n in cols}
        for i, f in enumerate(frames):
            out.setdefault(f, {}).update({n: values[n][i] for n in cols})
    return out
