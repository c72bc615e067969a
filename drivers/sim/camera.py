"""Simulated downward camera: the world's floor seen from the vehicle's full pose.

Geometry. The floor is the plane z = 0 of {W}. The camera sits at the body origin with the
mount `camera_model.R_cam_from_body` (body vectors -> camera vectors; camera z = optical axis,
image u right, v down; default: looking straight down, image top toward body +x, image right
toward body -y). A pixel's ray hits the floor through one 3x3 homography per pose,
`H = A_floor_px_from_world @ M(c) @ R_world_from_cam` applied to normalised rays; with an
ideal pinhole the whole frame is one `cv2.warpPerspective`, with distortion the normalised
rays of all pixels are precomputed once and the frame is one `cv2.remap`. Beyond the floor
(and above the horizon) the camera sees `outside_gray`. The floor is sampled from a
Gaussian pyramid level matched to the footprint of a pixel (altitude), so a high camera does
not alias. Then, in order: optional motion blur (a line kernel along the image motion of the
centre over the exposure), temporal sensor noise (Gaussian, new every frame), the analog link
(`drivers/sim/analog.py`: its faults, colour, a UVC receiver's MJPEG).

Timing (simulated time, deterministic for a seed). Frames are captured on the grid
`t_k = start_s + k / rate_hz`; frame k shows the vehicle state at t_k and is delivered at
`t_k + latency_k`, `latency_k ~ N(latency_s, latency_jitter_s)` clipped to +-3 sigma and >= 0,
first in first out (a later frame never overtakes an earlier one). The jitter is the capture's
delivery jitter (a few ms), not the chain's latency, which is fixed for a set-up. `Frame.t_s` is the
delivery time, as a PC grab thread stamps a frame on arrival (`stamp: delivery`, the default:
the loop then takes exposure = grab - `camera.latency_ms`, the code path of a real flight);
`stamp: capture` stamps the capture time t_k itself, an oracle no hardware gives, kept to
compare against (with `camera.latency_ms: 0`). `Frame.seq` is k, so a dropout shows as a gap
in seq.

Faults (`analog.Fault`: a kind, sim-time interval [t0_s, t1_s) of capture times and a strength in
(0, 1]; `add_fault` or `sim_camera.faults`): `dropout` no frame (with probability = strength),
`frozen` the frame delivered last repeated bit for bit with new t_s and seq (probability =
strength; 1 = held), and the link's own: `snow`, `weak`, `interference`, `sync`, `blue`,
`black` (see analog.py for what each models). Overlapping kinds combine in the order of the
chain; a dropped or repeated frame is not rendered. `last_truth` says what the link did to the
frame `capture` returned last (`analog.Truth`: hit, hit rows), for tests and benchmarks.

The batch runner polls it at its own step, handing a callable that gives the vehicle pose
at a past time (`groundstation.timebuffer.PoseBuffer.attitude_position_at` is one):

    cam = SimCamera(world, CameraModel.from_config(cfg), SimCameraParams.from_config(cfg), seed)
    history = PoseBuffer()
    while t < t_end:
        t += dt; vehicle.step(dt)
        history.add(pose_of(vehicle.state))     # groundstation.simulate.pose_of: an interfaces.Pose
        for frame in cam.poll(t, history.attitude_position_at):   # delivered by t, oldest first
            ...                                 # frame.t_s = delivery (grab) time

Lower level: `render(R, p)` (one noisy image now), `render_clean(R, p)` (no noise, no
faults), `capture(t_s, R, p)` (one capture at your own time, queued) and `deliverable(t_s)`.
`next_event_s` tells an event-driven runner when something next happens.
`start_pipeline(on_frame)` renders on a worker thread, frame k+1 while the caller works on
frame k, bit-identical to rendering in line (the batch simulator uses it; `stop_pipeline`);
`start_process_pipeline(pipeline)` renders in a child process instead (drivers/sim/render_process.py,
groundstation/sim_pipeline.py), also bit-identical. The module is longer than most (~560 lines):
geometry, timing, faults and both pipelines share one camera's state and draws.
`SimCameraSource` wraps it as an `interfaces.CameraSource` in real time (mock mode).
"""
from __future__ import annotations

import math
import sys
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Callable

import cv2
import numpy as np

from groundstation.camera_model import CameraModel
from groundstation.config import ConfigError
from groundstation.interfaces import Frame

from drivers.sim.analog import CLEAN, KINDS, AnalogLink, Fault, LinkParams, Truth
from drivers.sim.world import World

FAULT_KINDS = KINDS
MAX_PYRAMID_LEVELS = 5
StateAt = Callable[[float], tuple[np.ndarray, np.ndarray]]   # t_s -> (R_world_from_body, position_m)


@dataclass(frozen=True)
class SimCameraParams:
    rate_hz: float = 30.0              # paper
    latency_s: float = 0.150           # paper
    latency_jitter_s: float = 0.002    # ours: std (sim_camera.latency_jitter_ms)
    noise_sigma: float = 3.0           # ours: grey levels
    exposure_s: float = 0.0            # ours: motion blur exposure; 0 = off
    outside_gray: int = 40             # ours
    min_height_m: float = 0.02         # ours: the lens is never lower (landed)
    snow_signal: float = 0.2           # ours: share of the picture left under snow
    stamp: str = "delivery"            # ours: delivery (a grab thread's stamp) | capture (oracle)
    start_s: float = 0.0               # time of the first capture
    faults: tuple[Fault, ...] = ()     # (kind, t0_s, t1_s[, strength]) tuples are accepted too
    color: bool = False                # ours: BGR frames (a capture's) instead of grey
    mjpeg_quality: int = 0             # ours: 0 = raw; 1-100 = a UVC receiver's MJPEG
    luma_bandwidth_hz: float = 4.2e6   # NTSC video band
    chroma_bandwidth_hz: float = 1.3e6  # NTSC I channel

    def __post_init__(self):
        object.__setattr__(self, "faults", tuple(f if isinstance(f, Fault) else Fault(*f) for f in self.faults))

    @staticmethod
    def from_config(cfg: dict) -> "SimCameraParams":
        """From the `sim_camera` section (and `camera.rate_hz` when its rate is 0)."""
        sc = cfg["sim_camera"]
        faults = []
        for kind in FAULT_KINDS:
            for item in sc["faults"][kind]:
                ok = (isinstance(item, list) and len(item) in (2, 3)
                      and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in item)
                      and item[0] < item[1] and (len(item) == 2 or 0.0 < item[2] <= 1.0))
                if not ok:
                    raise ConfigError(f"configuration: sim_camera.faults.{kind}: expected a list of "
                                      f"[t0_s, t1_s] or [t0_s, t1_s, strength] with t0_s < t1_s and "
                                      f"0 < strength <= 1, got {item!r}")
                faults.append(Fault(kind, *(float(x) for x in item)))
        return SimCameraParams(
            rate_hz=sc["rate_hz"] or cfg["camera"]["rate_hz"], latency_s=sc["latency_ms"] / 1e3,
            latency_jitter_s=sc["latency_jitter_ms"] / 1e3, noise_sigma=sc["noise_sigma"],
            exposure_s=sc["exposure_ms"] / 1e3, outside_gray=sc["outside_gray"],
            min_height_m=sc["min_height_m"], snow_signal=sc["snow_signal"], stamp=sc["stamp"],
            faults=tuple(faults), color=sc["color"], mjpeg_quality=sc["mjpeg_quality"],
            luma_bandwidth_hz=sc["luma_bandwidth_mhz"] * 1e6, chroma_bandwidth_hz=sc["chroma_bandwidth_mhz"] * 1e6)


@dataclass(frozen=True)
class _Capture:
    """One planned capture: what `_plan` drew for it on the caller's thread."""
    seq: int
    t_s: float
    t_deliver_s: float
    active: dict
    frozen: bool


def _gaussian_lut(sigma: float) -> np.ndarray:
    """uint8 uniform byte -> int16 Gaussian sample (inverse CDF at the byte's bin centre)."""
    out = np.zeros(256, np.int16)
    for i in range(256):
        p, lo, hi = (i + 0.5) / 256.0, -10.0, 10.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if 0.5 * (1.0 + math.erf(mid / math.sqrt(2.0))) < p else (lo, mid)
        out[i] = int(round(sigma * 0.5 * (lo + hi)))
    return out


class SimCamera:
    """Renders frames of `world` through `camera_model`; see the module docstring."""

    def __init__(self, world: World, camera_model: CameraModel, params: SimCameraParams | None = None,
                 seed: int = 0):
        self.world, self.model = world, camera_model
        self.params = params or SimCameraParams()
        if self.params.stamp not in ("capture", "delivery"):
            raise ValueError(f"stamp: expected capture or delivery, got {self.params.stamp!r}")
        ss = np.random.SeedSequence(seed)
        noise_ss, latency_ss, link_ss, fault_ss = ss.spawn(4)
        self._noise_rng = np.random.default_rng(noise_ss)
        self._noise_whole: bool | None = None             # no half 64-bit draw buffered (None: look)
        self._latency_rng = np.random.default_rng(latency_ss)
        self._fault_rng = np.random.default_rng(fault_ss)      # dropout / repeat draws
        self._noise_lut = _gaussian_lut(self.params.noise_sigma)
        # the same table as int8 when it fits, else split by sign (see _add_noise)
        fits = -128 <= int(self._noise_lut.min()) and int(self._noise_lut.max()) <= 127
        self._noise_s8 = self._noise_lut.astype(np.int8) if fits else None
        self._noise_up = np.clip(self._noise_lut, 0, 255).astype(np.uint8)
        self._noise_down = np.clip(-self._noise_lut.astype(np.int32), 0, 255).astype(np.uint8)
        self._noise_buf: np.ndarray | None = None        # the table's output, kept between frames
        self._size = (camera_model.width_px, camera_model.height_px)
        p = self.params
        self._link = AnalogLink(LinkParams(p.luma_bandwidth_hz, p.chroma_bandwidth_hz, p.snow_signal, p.color,
                                           p.mjpeg_quality), self._size, np.random.default_rng(link_ss))
        self.last_truth: Truth = CLEAN
        self._levels = [world.floor_gray]
        self._A = world.pixel_from_world_matrix()
        self._A_levels: dict[int, np.ndarray] = {}        # level -> its pixels from world (the same product)
        self._K_inv = np.linalg.inv(camera_model.K)
        self._no_ray: np.ndarray | None = None           # pixels the lens model cannot reach
        self._norm_grid = self._normalised_rays() if camera_model.has_distortion else None
        if self._norm_grid is not None:
            g = self._norm_grid.reshape(-1, 2)
            if self._no_ray is not None:
                g = g[~self._no_ray.ravel()]
            lo, hi = g.min(axis=0), g.max(axis=0)
        else:
            w, h = self._size
            corners = self._K_inv @ np.array([[-0.5, w - 0.5, -0.5, w - 0.5], [-0.5, -0.5, h - 0.5, h - 0.5],
                                              [1.0, 1.0, 1.0, 1.0]])
            c = corners[:2] / corners[2]
            lo, hi = c.min(axis=1), c.max(axis=1)
        self._ray_box = np.array([[lo[0], lo[1], 1.0], [hi[0], lo[1], 1.0], [lo[0], hi[1], 1.0], [hi[0], hi[1], 1.0]])
        self._faults: list[Fault] = list(self.params.faults)
        self._k = 0                                   # next capture index on the grid
        self._seq = 0
        self._queue: deque[tuple[float, Frame | Future]] = deque()
        self._last_delivery_s = -math.inf
        self._last_image: np.ndarray | None = None      # the frame delivered last (for repeats)
        self._have_image = False                         # a frame was made (a repeat is possible)
        self._pool: ThreadPoolExecutor | None = None     # render worker while pipelined
        self._proc = None                                # render child (RenderProcess) while process-pipelined
        self._on_frame: Callable[[Frame], None] | None = None

    # ---- geometry ------------------------------------------------------------------------
    def _normalised_rays(self) -> np.ndarray:
        """(H, W, 2) float32 undistorted normalised coordinates (x/z, y/z) of every pixel centre.

        Iterated to convergence (OpenCV's default is 5 fixed iterations, far off in the corners
        of a wide lens) and checked by reprojecting: a pixel the distortion model cannot reach
        (beyond the radius where the model folds back) gets no ray and shows `outside_gray`."""
        w, h = self._size
        uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pts = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
        m = self.model
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-10)   # corners converge slowly
        if m.distortion_model == "equidistant":
            n = cv2.fisheye.undistortPoints(pts, m.K, m.dist[:4], criteria=crit).reshape(-1, 2)
            theta = np.linspace(0.0, math.pi / 2 - 1e-3, 4000)
            k = np.zeros(4)
            k[: min(4, m.dist.size)] = m.dist[:4]
            theta_d = theta * (1 + k[0] * theta**2 + k[1] * theta**4 + k[2] * theta**6 + k[3] * theta**8)
            fold = np.nonzero(np.diff(theta_d) <= 0)[0]
            r_max = math.tan(theta[fold[0]]) if len(fold) else math.inf
        else:
            n = cv2.undistortPoints(pts, m.K, m.dist, R=None, P=None, criteria=crit).reshape(-1, 2)
            d = np.zeros(8)
            d[: min(8, m.dist.size)] = m.dist[:8]
            r = np.linspace(0.0, 20.0, 20000)
            r2 = r * r
            f = (1 + d[0] * r2 + d[1] * r2**2 + d[4] * r2**3) / (1 + d[5] * r2 + d[6] * r2**2 + d[7] * r2**3)
            fold = np.nonzero((np.diff(r * f) <= 0) | (f[1:] <= 0))[0]
            r_max = r[fold[0]] if len(fold) else math.inf
        back = m.project_cam(np.hstack([n, np.ones((len(n), 1))]))
        err = np.linalg.norm(back - pts.reshape(-1, 2), axis=1)
        bad = ~np.isfinite(err) | (err > 0.1) | (np.hypot(n[:, 0], n[:, 1]) >= r_max)
        n[bad] = 0.0
        self._no_ray = bad.reshape(h, w) if bad.any() else None
        return n.reshape(h, w, 2).astype(np.float32)

    def _camera_pose(self, R_world_from_body: np.ndarray, position_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        R_wc = np.asarray(R_world_from_body, np.float64) @ self.model.R_cam_from_body.T
        c = np.asarray(position_m, np.float64).reshape(3).copy()
        c[2] = max(c[2], self.params.min_height_m)
        return R_wc, c

    def floor_homography(self, R_world_from_body: np.ndarray, position_m: np.ndarray) -> np.ndarray:
        """3x3 H: normalised camera ray (x, y, 1) -> homogeneous floor point (x, y, 1) [m] in {W}.
        The third coordinate is positive exactly for rays that go down to the floor."""
        return self._floor_homography(*self._camera_pose(R_world_from_body, position_m))

    @staticmethod
    def _floor_homography(R_wc: np.ndarray, c: np.ndarray) -> np.ndarray:
        M = np.array([[c[2], 0.0, -c[0]], [0.0, c[2], -c[1]], [0.0, 0.0, -1.0]])
        return M @ R_wc

    def _level(self, R_wc: np.ndarray, c: np.ndarray) -> int:
        """Pyramid level whose pixel matches the floor footprint of a central image pixel."""
        cos_tilt = max(0.2, -R_wc[2, 2])
        footprint_m = c[2] / (cos_tilt * cos_tilt) / self.model.K[0, 0]
        ratio = footprint_m / self.world.resolution_m
        level = 0 if ratio < 1.5 else int(math.floor(math.log2(ratio / 1.5))) + 1
        level = min(level, MAX_PYRAMID_LEVELS)
        while len(self._levels) <= level:
            prev = self._levels[-1]
            if min(prev.shape) < 16:
                break
            self._levels.append(cv2.pyrDown(prev))
        return min(level, len(self._levels) - 1)

    def render_clean(self, R_world_from_body: np.ndarray, position_m: np.ndarray) -> np.ndarray:
        """The noiseless image (H x W uint8) at this pose: floor, outside grey, no faults."""
        R_wc, c = self._camera_pose(R_world_from_body, position_m)
        H_world = self._floor_homography(R_wc, c)
        level = self._level(R_wc, c)
        A_level = self._A_levels.get(level)
        if A_level is None:
            s = 0.5 ** level                               # pyrDown: level pixel i <-> base pixel 2i
            A_level = self._A_levels[level] = np.diag([s, s, 1.0]) @ self._A
        H = A_level @ H_world                             # normalised ray -> floor px at the level
        src, gray = self._levels[level], int(self.params.outside_gray)
        w_box = self._ray_box @ H[2]
        if self._norm_grid is None and np.all(w_box > 1e-3):
            return cv2.warpPerspective(src, H @ self._K_inv, self._size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                       borderMode=cv2.BORDER_CONSTANT, borderValue=gray)
        grid = self._norm_grid
        if grid is None:
            w, h = self._size
            uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
            grid = np.stack([(uu - self.model.K[0, 2]) / self.model.K[0, 0],
                             (vv - self.model.K[1, 2]) / self.model.K[1, 1]], axis=-1).astype(np.float32)
            grid[..., 0] -= (self.model.K[0, 1] / self.model.K[0, 0]) * grid[..., 1]
        if np.all(w_box > 1e-3):
            maps = cv2.perspectiveTransform(grid.reshape(-1, 1, 2), H).reshape(grid.shape)
        else:                                              # part of the view is above the horizon
            x, y = grid[..., 0].astype(np.float64), grid[..., 1].astype(np.float64)
            wz = H[2, 0] * x + H[2, 1] * y + H[2, 2]
            ok = wz > 1e-3
            wz = np.where(ok, wz, 1.0)
            maps = np.stack([(H[0, 0] * x + H[0, 1] * y + H[0, 2]) / wz,
                             (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / wz], axis=-1)
            maps[~ok] = -1e5
            maps = np.clip(maps, -1e5, 1e5).astype(np.float32)
        img = cv2.remap(src, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=gray)
        if self._no_ray is not None:
            np.copyto(img, np.uint8(gray), where=self._no_ray)
        return img

    def project_floor_point(self, xy_m, R_world_from_body: np.ndarray, position_m: np.ndarray) -> np.ndarray:
        """Where a floor point (x, y) [m] appears in the (distorted) image [px]."""
        R_wc, c = self._camera_pose(R_world_from_body, position_m)
        X = np.array([xy_m[0], xy_m[1], 0.0])
        return self.model.project_cam((R_wc.T @ (X - c)).reshape(1, 3))[0]

    def _motion_blur(self, img: np.ndarray, R: np.ndarray, p: np.ndarray,
                     exposure_start: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """Average over the exposure as a line kernel along the image motion of the centre."""
        H = self.floor_homography(R, p)
        X = H @ np.array([0.0, 0.0, 1.0])
        if X[2] <= 1e-3:
            return img
        p_start = self.project_floor_point(X[:2] / X[2], *exposure_start)
        d = self.model.principal_point_px - p_start        # motion of the content [px]
        n = float(np.hypot(*d))
        if not np.all(np.isfinite(d)) or n < 0.5:
            return img
        if n > 60.0:
            d *= 60.0 / n
        m = int(math.ceil(max(abs(d[0]), abs(d[1])))) + 1
        k = np.zeros((2 * m + 1, 2 * m + 1), np.float32)
        sc = 16.0
        cv2.line(k, (int(m * sc), int(m * sc)), (int(round((m + d[0]) * sc)), int(round((m + d[1]) * sc))),
                 1.0, 1, cv2.LINE_AA, 4)
        k /= k.sum()
        return cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REPLICATE)

    def _uniform_bytes(self, n: int) -> np.ndarray:
        """`n` uniform bytes of the noise stream, exactly `Generator.bytes(n)`: that is the
        generator's 64-bit draws, low half first, little-endian, so when `n` is a whole number
        of draws and no half draw is buffered the raw draws viewed as bytes are the same bytes
        (and state), at a quarter of the cost (tests/test_sim_pipeline.py)."""
        bg = self._noise_rng.bit_generator
        if self._noise_whole is None:                   # reading the state costs ~5 us: once
            self._noise_whole = not bg.state.get("has_uint32", 0)
        if n % 8 == 0 and sys.byteorder == "little" and self._noise_whole:
            return bg.random_raw(n // 8).view(np.uint8)   # leaves no half draw
        self._noise_whole = None
        return np.frombuffer(self._noise_rng.bytes(n), np.uint8)

    def _add_noise(self, img: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """img + noise, saturated to 0..255: per pixel a uniform byte through the Gaussian table.
        Done in int8 when the table fits (|noise| <= 127: sigma up to ~47): with s = img - 128
        (flipping the top bit), int8 saturation of s + noise is uint8 saturation of img + noise,
        shifted by 128, so it is one table look-up and one saturating add (plus two cheap bit
        flips), without int16 arithmetic. Otherwise (img + up) - down with the table split by
        sign (uint8, each saturating): one of the two is 0 at every pixel. Into `out` (H x W
        uint8) when given: the render child writes the frame straight into its slot."""
        if self.params.noise_sigma <= 0:
            if out is None:
                return img.copy()
            np.copyto(out, img)
            return out
        h, w = img.shape
        u = self._uniform_bytes(h * w).reshape(h, w)
        if self._noise_s8 is not None:
            if self._noise_buf is None or self._noise_buf.shape != (h, w):
                self._noise_buf = np.empty((h, w), np.int8)
            s = np.bitwise_xor(img, np.uint8(128), out=out).view(np.int8)
            cv2.add(s, cv2.LUT(u, self._noise_s8, dst=self._noise_buf), dst=s)
            out = s.view(np.uint8)
            return np.bitwise_xor(out, np.uint8(128), out=out)
        out = cv2.add(img, cv2.LUT(u, self._noise_up), dst=out)
        return cv2.subtract(out, cv2.LUT(u, self._noise_down), dst=out)

    def render(self, R_world_from_body: np.ndarray, position_m: np.ndarray,
               exposure_start: tuple[np.ndarray, np.ndarray] | None = None,
               out: np.ndarray | None = None) -> np.ndarray:
        """The image (H x W uint8) as the camera sees it now: floor, blur (when
        `exposure_start`, the pose at the start of the exposure, is given), fresh noise; into
        `out` when given."""
        img = self.render_clean(R_world_from_body, position_m)
        if exposure_start is not None:
            img = self._motion_blur(img, R_world_from_body, position_m, exposure_start)
        return self._add_noise(img, out)

    # ---- faults and timing ---------------------------------------------------------------
    def add_fault(self, kind: str, t0_s: float, t1_s: float, strength: float = 1.0) -> None:
        """Inject a fault over capture times [t0_s, t1_s) (ValueError on a bad one)."""
        self._faults.append(Fault(kind, float(t0_s), float(t1_s), float(strength)))

    def faults_at(self, t_s: float) -> dict[str, float]:
        """The faults in force at capture time t_s: kind -> strength (the largest when several)."""
        active: dict[str, float] = {}
        for f in self._faults:
            if f.covers(t_s):
                active[f.kind] = max(f.strength, active.get(f.kind, 0.0))
        return active

    def fault_at(self, t_s: float) -> str | None:
        """The first of FAULT_KINDS in force at capture time t_s, or None."""
        active = self.faults_at(t_s)
        return next((k for k in FAULT_KINDS if k in active), None)

    def capture_time(self, k: int) -> float:
        return self.params.start_s + k / self.params.rate_hz

    @property
    def next_capture_s(self) -> float:
        return self.capture_time(self._k)

    @property
    def next_delivery_s(self) -> float:
        return self._queue[0][0] if self._queue else math.inf

    @property
    def next_event_s(self) -> float:
        return min(self.next_capture_s, self.next_delivery_s)

    def _latency(self) -> float:
        p = self.params
        j = float(np.clip(self._latency_rng.standard_normal(), -3.0, 3.0)) * p.latency_jitter_s
        return max(0.0, p.latency_s + j)

    def _plan(self, t_s: float) -> _Capture | None:
        """The draws of one capture, in capture order on the caller's thread (sequence number,
        latency, dropout, repeat): None in a dropout."""
        seq = self._seq
        self._seq += 1
        t_deliver = max(t_s + self._latency(), self._last_delivery_s)
        active = self.faults_at(t_s)
        if "dropout" in active and self._fault_rng.random() < active["dropout"]:
            self.last_truth = Truth(("dropout",), True)
            return None
        frozen = bool("frozen" in active and self._have_image and self._fault_rng.random() < active["frozen"])
        self._have_image = True
        self._last_delivery_s = t_deliver
        return _Capture(seq, t_s, t_deliver, active, frozen)

    def _produce(self, c: _Capture, R_world_from_body: np.ndarray, position_m: np.ndarray,
                 exposure_start: tuple[np.ndarray, np.ndarray] | None, out: np.ndarray | None = None) -> Frame:
        """The picture of a planned capture (render, noise, link): on the render thread when
        pipelined, in capture order either way (the noise and link draws follow it). `out`
        (`frame_shape` uint8, optional): where the picture goes (the render child's slot: the
        frame is then a view of it, and so is the picture kept for a repeat, which the slot
        outlives: it is freed only after the next frame is tracked)."""
        if c.frozen:                                  # into `out` (below) or a copy: one copy either way
            img, truth = self._last_image if out is not None else self._last_image.copy(), Truth(("frozen",), True)
        else:
            grey_out = out if out is not None and out.ndim == 2 else None      # the link reads it whole first
            img, truth = self._link.transmit(self.render(R_world_from_body, position_m, exposure_start, grey_out),
                                             c.active)
        if out is not None and img is not out:
            np.copyto(out, img)
            img = out
        self._last_image, self.last_truth = img, truth
        frame = Frame(image=img, t_s=c.t_s if self.params.stamp == "capture" else c.t_deliver_s, seq=c.seq)
        if self._on_frame is not None:
            self._on_frame(frame)
        return frame

    def capture(self, t_s: float, R_world_from_body: np.ndarray, position_m: np.ndarray,
                exposure_start: tuple[np.ndarray, np.ndarray] | None = None) -> Frame | None:
        """Capture one frame at time t_s (faults apply) and queue it for delivery.
        Returns the frame, or None in a dropout (the sequence number is used up anyway).
        While pipelined it waits for the render (use `poll` to render ahead)."""
        c = self._plan(t_s)
        if c is None:
            return None
        if self._pool is not None or self._proc is not None:
            fut = self._submit(c, R_world_from_body, position_m, exposure_start)
            self._queue.append((c.t_deliver_s, fut))
            return fut.result()
        frame = self._produce(c, R_world_from_body, position_m, exposure_start)
        self._queue.append((c.t_deliver_s, frame))
        return frame

    # ---- pipelining ------------------------------------------------------------------------
    def _submit(self, c: _Capture, R: np.ndarray, p: np.ndarray, start) -> Future:
        """Hand a planned capture to the render worker (thread or child process): a future Frame."""
        if self._proc is not None:
            return self._proc.submit(c, R, p, start)
        return self._pool.submit(self._produce, c, R, p, start)

    @property
    def frame_shape(self) -> tuple[int, ...]:
        """Shape of one delivered frame: (H, W) grey, or (H, W, 3) BGR with `color`."""
        w, h = self._size
        return (h, w, 3) if self.params.color else (h, w)

    @property
    def frame_nbytes(self) -> int:
        """Bytes of one delivered frame (grey, or BGR with `color`)."""
        w, h = self._size
        return w * h * (3 if self.params.color else 1)

    def render_state(self) -> dict:
        """What rendering advances (noise and link generators, the picture a repeat shows,
        `last_truth`): a render child hands it back (`set_render_state`) when it stops."""
        return {"noise": self._noise_rng.bit_generator.state, "link": self._link.get_state(),
                "last_image": self._last_image, "last_truth": self.last_truth}

    def set_render_state(self, state: dict) -> None:
        self._noise_rng.bit_generator.state = state["noise"]
        self._noise_whole = None
        self._link.set_state(state["link"])
        self._last_image, self.last_truth = state["last_image"], state["last_truth"]

    def start_process_pipeline(self, pipeline) -> None:
        """Render in a child process from now on (drivers/sim/render_process.py), feeding
        `pipeline` (a groundstation.sim_pipeline.ProcessPipeline: its frame ring and its
        front-end child): `poll` plans each capture here and ships its pose; `deliverable`
        waits for a frame only when it is due. Bit-identical to rendering in line: the child is
        a fork of this camera and draws in capture order; `stop_pipeline` takes its state back."""
        from drivers.sim.render_process import RenderProcess

        if self._pool is not None or self._proc is not None:
            raise RuntimeError("SimCamera: a pipeline is already running")
        self._proc = RenderProcess(self, pipeline)

    def start_pipeline(self, on_frame: Callable[[Frame], None] | None = None) -> None:
        """Render on one worker thread from now on: `poll` plans each capture (its random draws,
        in order) and hands the picture to the worker, which renders frame k+1 while the caller
        processes frame k (OpenCV releases the GIL); `deliverable` waits for a frame only when
        it is due, ~150 ms of simulated time later. Every frame is bit-identical to an
        unpipelined run for the seed: one worker keeps the capture order of every draw.
        `on_frame(frame)` is called on the worker as each frame is rendered, in capture order
        (a batch runner starts the frame's front end there). `last_truth` then belongs to the
        worker (read it after `stop_pipeline`)."""
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sim-camera")
        self._on_frame = on_frame

    def stop_pipeline(self, abort: bool = False) -> None:
        """Back to rendering on the caller's thread; frames already planned are finished first
        (the render child's state taken back). `abort` (with a render child: a failed run, or
        one over, whose camera is done with): the frames in flight are dropped, skipped by the
        children, and the camera is not to be used again."""
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True)
            self._queue = deque((t, item.result() if isinstance(item, Future) else item) for t, item in self._queue)
        proc, self._proc = self._proc, None
        if proc is not None:
            if abort:
                proc.stop(drop=True)
                self._queue.clear()
            else:
                self._queue = deque((t, item if isinstance(item, Frame) else item.result()) for t, item in self._queue)
                self.set_render_state(proc.state_or_raise())
        self._on_frame = None

    def deliverable(self, t_s: float) -> list[Frame]:
        """Frames whose delivery time has come by t_s, oldest first (removed from the queue)."""
        out = []
        while self._queue and self._queue[0][0] <= t_s + 1e-9:
            item = self._queue.popleft()[1]
            out.append(item if isinstance(item, Frame) else item.result())
        return out

    def poll(self, t_s: float, state_at: StateAt) -> list[Frame]:
        """Capture every grid time up to t_s (vehicle pose from `state_at`), then return the
        frames delivered by t_s, oldest first. Call it at least once per frame period."""
        while self.capture_time(self._k) <= t_s + 1e-9:
            t_cap = self.capture_time(self._k)
            R, p = state_at(t_cap)
            start = state_at(t_cap - self.params.exposure_s) if self.params.exposure_s > 0 else None
            self._seq = self._k
            if self._pool is None and self._proc is None:
                self.capture(t_cap, R, p, start)
            else:
                c = self._plan(t_cap)
                if c is not None:
                    self._queue.append((c.t_deliver_s, self._submit(c, R, p, start)))
            self._k += 1
        return self.deliverable(t_s)


class SimCameraSource:
    """`interfaces.CameraSource` over a SimCamera in real time (mock mode): `read` returns the
    newest frame delivered within `timeout_s` (older ones are dropped, like a grab thread),
    stamped on `clock`. Camera time 0 is the clock at construction."""

    def __init__(self, camera: SimCamera, state_at: StateAt, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        self.camera, self._state_at, self._clock, self._sleep = camera, state_at, clock, sleep
        self._t0 = clock()

    def read(self, timeout_s: float) -> Frame | None:
        deadline = self._clock() + timeout_s
        while True:
            now = self._clock()
            frames = self.camera.poll(now - self._t0, lambda t: self._state_at(t + self._t0))
            if frames:
                f = frames[-1]
                return replace(f, t_s=f.t_s + self._t0)
            if now >= deadline:
                return None
            wait = min(deadline, self.camera.next_event_s + self._t0) - now
            self._sleep(max(wait, 1e-4))

    def add_fault_now(self, kind: str, duration_s: float, strength: float = 1.0) -> None:
        """A fault over the captures from now for `duration_s` (inf: for good), in camera time."""
        t = self._clock() - self._t0
        self.camera.add_fault(kind, t, t + duration_s, strength)

    def close(self) -> None:
        self.camera = None
