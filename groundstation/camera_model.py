"""Camera model: intrinsics, distortion, mount rotation and the two direction maps.

| paper            | here                      | unit / frame                          |
|------------------|---------------------------|---------------------------------------|
| K                | `K`                       | px, image {I}: u right, v down        |
| R (body->camera) | `R_cam_from_body`         | body {B}: x fwd, y left, z up         |
| v_g (body)       | `v_body`                  | m/s, {B}                              |
| v_g (image)      | `body_to_image_dir(...)`  | direction in {I} (only its direction) |

DESIGN.md step 1: `v_g_img = (K R v_g_body)[:2]` with the direction's homogeneous coordinate 0,
i.e. the camera-frame direction is taken parallel to the image plane (its optical-axis component
is dropped). Step 8 is the inverse map: `R^T K^-1 [v; 0]`, z dropped.
Distortion models follow ROS camera_info names: `plumb_bob` / `rational_polynomial`
(OpenCV radial-tangential) and `equidistant` (OpenCV fisheye); `none` for an ideal pinhole.
Pure: the model takes numbers; calibration files (ROS camera_info YAML) are read and written
by drivers/camera_info.py.
"""
from __future__ import annotations

import math
from functools import cached_property
from dataclasses import dataclass, field, replace

import numpy as np

from groundstation.config import ConfigError

DEFAULT_R_CAM_FROM_BODY = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
DISTORTION_MODELS = {"none", "plumb_bob", "rational_polynomial", "equidistant"}


@dataclass(frozen=True)
class CameraModel:
    K: np.ndarray                       # 3x3 intrinsics [px]
    width_px: int
    height_px: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))   # distortion coefficients
    distortion_model: str = "none"
    R_cam_from_body: np.ndarray = field(default_factory=lambda: DEFAULT_R_CAM_FROM_BODY.copy())

    @cached_property
    def body_from_pixel(self) -> np.ndarray:
        """(3, 3): undistorted pixel (u, v, 1) -> ray in {B} (not unit), R_cam_from_body^T K^-1;
        computed once per camera (the odometry projects every frame's inliers with it)."""
        return self.R_cam_from_body.T @ np.linalg.inv(self.K)

    # ---- construction -----------------------------------------------------------------
    @staticmethod
    def pinhole_from_fov(width_px: int, height_px: int, hfov_deg: float,
                         R_cam_from_body: np.ndarray | None = None) -> "CameraModel":
        """Ideal pinhole, square pixels, principal point at the image centre."""
        fx = (width_px / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        K = np.array([[fx, 0.0, width_px / 2.0], [0.0, fx, height_px / 2.0], [0.0, 0.0, 1.0]])
        R = DEFAULT_R_CAM_FROM_BODY if R_cam_from_body is None else np.asarray(R_cam_from_body, float)
        return CameraModel(K=K, width_px=int(width_px), height_px=int(height_px), R_cam_from_body=R)

    @staticmethod
    def from_config(cfg: dict, calibration: "CameraModel | None" = None) -> "CameraModel":
        """From the numbers of the `camera` section: the calibrated intrinsics if handed in
        (`calibration`, read from `camera.calibration` by drivers.camera_info), else the
        pinhole from `hfov_deg`; with the configured mount, scaled to `width_px` x `height_px`.
        No file is read here: with `camera.calibration` set, `calibration` is required."""
        cam = cfg["camera"]
        R = np.asarray(cam["R_cam_from_body"], float)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ConfigError("configuration: camera.R_cam_from_body: expected a rotation matrix "
                              "(orthonormal, determinant +1)")
        if calibration is not None:
            return replace(calibration, R_cam_from_body=R).scaled(cam["width_px"], cam["height_px"])
        if cam["calibration"]:
            raise ValueError(f"camera.calibration is set ({cam['calibration']}): read it with "
                             f"drivers.camera_info.camera_model_from_config, which hands it in here")
        return CameraModel.pinhole_from_fov(cam["width_px"], cam["height_px"], cam["hfov_deg"], R)

    def scaled(self, width_px: int, height_px: int) -> "CameraModel":
        """Intrinsics for another resolution of the same sensor (e.g. 720x480 -> 640x480, or
        one 720x240 field). Pixel centres map exactly: c' = (c + 0.5) s - 0.5."""
        if (width_px, height_px) == (self.width_px, self.height_px):
            return self
        sx, sy = width_px / self.width_px, height_px / self.height_px
        K = self.K.copy()
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return replace(self, K=K, width_px=int(width_px), height_px=int(height_px))

    # ---- properties -------------------------------------------------------------------
    @property
    def principal_point_px(self) -> np.ndarray:
        """p_o, the charge centre of DESIGN.md step 2 [px]."""
        return np.array([self.K[0, 2], self.K[1, 2]])

    @property
    def has_distortion(self) -> bool:
        return self.distortion_model != "none" and bool(np.any(self.dist != 0))

    # ---- points -----------------------------------------------------------------------
    def undistort_points(self, points_px: np.ndarray) -> np.ndarray:
        """Distorted pixels (N, 2) -> undistorted pixels of the same K (N, 2)."""
        pts = np.asarray(points_px, np.float64).reshape(-1, 2)
        if not self.has_distortion or len(pts) == 0:
            return pts.copy()
        import cv2  # the only OpenCV use here; kept local so the model stays importable alone
        src = pts.reshape(-1, 1, 2)
        if self.distortion_model == "equidistant":
            out = cv2.fisheye.undistortPoints(src, self.K, self.dist[:4], P=self.K)
        else:
            out = cv2.undistortPoints(src, self.K, self.dist, P=self.K)
        return out.reshape(-1, 2)

    def project_cam(self, points_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3), z forward along the optical axis -> distorted pixels."""
        p = np.asarray(points_cam, np.float64).reshape(-1, 3)
        if len(p) == 0:
            return np.zeros((0, 2))
        import cv2
        src = p.reshape(-1, 1, 3)
        zero = np.zeros(3)
        if self.distortion_model == "equidistant":
            out, _ = cv2.fisheye.projectPoints(src, zero, zero, self.K, self.dist[:4])
        else:
            dist = self.dist if self.has_distortion else np.zeros(5)
            out, _ = cv2.projectPoints(src, zero, zero, self.K, dist)
        return out.reshape(-1, 2)

    # ---- direction maps (DESIGN.md steps 1 and 8) ---------------------------------------
    def body_to_image_dir(self, v_body: np.ndarray) -> np.ndarray:
        """Step 1: body velocity (2,) or (3,) -> direction in the image (2,), not normalised."""
        v = np.zeros(3)
        vb = np.asarray(v_body, np.float64).ravel()
        v[: len(vb)] = vb
        d_cam = self.R_cam_from_body @ v
        d_cam[2] = 0.0          # a direction: homogeneous coordinate 0
        return (self.K @ d_cam)[:2]

    def image_dir_to_body(self, v_img: np.ndarray) -> np.ndarray:
        """Step 8: image direction (2,) -> unit body xy direction (2,), or zeros."""
        d = np.linalg.solve(self.K, np.array([v_img[0], v_img[1], 0.0]))
        b = (self.R_cam_from_body.T @ d)[:2]
        n = math.hypot(b[0], b[1])
        return b / n if n > 1e-12 else np.zeros(2)
