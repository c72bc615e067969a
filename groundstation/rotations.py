"""Rotations: the one place for quaternions, rotation matrices and the Crazyflie's Euler angles.

Conventions, everywhere in the ground station:

- quaternion `quat_xyzw`: (x, y, z, w) as in `interfaces.Pose`, unit norm; `quat_from_matrix`
  returns w >= 0 (q and -q are the same rotation; one sign keeps streams stable);
- matrix `R_world_from_body`: v_world = R @ v_body, its columns are the body axes in {W};
  {W} x, y on the floor, z up; {B} x forward, y left, z up (Crazyflie);
- Euler angles (radians, `matrix_from_rpy`): R = Rz(yaw) Ry(pitch) Rx(roll) (z-y'-x''),
  right-handed, so a positive pitch (about body +y, to the left) puts the nose DOWN;
- the Crazyflie log (`matrix_from_firmware_rpy_deg`): `stateEstimate.roll/pitch/yaw` in
  degrees, the same z-y'-x'' angles with the pitch NEGATED (the legacy sign: a logged
  positive pitch is nose UP).

The firmware convention, from bitcraze/crazyflie-firmware `kalman_core.c`,
`kalmanCoreExternalizeState`: with the estimator's quaternion q = (w, x, y, z) (the attitude
that rotates body vectors into the world, as `this->R` does for the body velocity),

    yaw   = atan2(2 (x y + w z), w^2 + x^2 - y^2 - z^2)
    pitch = asin(-2 (x z - w y))
    roll  = atan2(2 (y z + w x), w^2 - x^2 - y^2 + z^2)
    state->attitude = {roll, -pitch, yaw} in degrees   ("adjusted for the legacy CF2 body
                                                         coordinate system")

and `stabilizer.c` logs `stateEstimate.roll/pitch/yaw` (and `stabilizer.*`) from
`state.attitude`. The complementary estimator (`sensfusion6GetEulerRPY`, sensfusion6.c) gives
the same legacy sign: pitch = asin(gx) with gx = 2 (x z - w y) = -sin(pitch). The logged
quaternion `stateEstimate.qx..qw` is the attitude itself, not adjusted.

Pure numpy, no state.
"""
from __future__ import annotations

import math

import numpy as np

IDENTITY_QUAT = np.array([0.0, 0.0, 0.0, 1.0])


# ---- quaternion <-> matrix ----------------------------------------------------------------
def quat_from_matrix(R) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit quaternion (x, y, z, w) with w >= 0 (Shepperd's method)."""
    # Python floats: called at every physics step, where numpy's per-element access cost more
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(R, np.float64).tolist()
    tr = r00 + r11 + r22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = ((r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s, 0.25 * s)
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2
        q = (0.25 * s, (r01 + r10) / s, (r02 + r20) / s, (r21 - r12) / s)
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2
        q = ((r01 + r10) / s, 0.25 * s, (r12 + r21) / s, (r02 - r20) / s)
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2
        q = ((r02 + r20) / s, (r12 + r21) / s, 0.25 * s, (r10 - r01) / s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[3] < 0:
        n = -n
    return np.array([q[0] / n, q[1] / n, q[2] / n, q[3] / n])


def matrix_from_quat(quat_xyzw) -> np.ndarray:
    """Quaternion (x, y, z, w), normalised here -> rotation matrix (3, 3)."""
    x, y, z, w = np.asarray(quat_xyzw, np.float64).tolist()
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


# ---- quaternion algebra -------------------------------------------------------------------
def quat_mul(a, b) -> np.ndarray:
    """Hamilton product a ⊗ b, both (x, y, z, w): rotate by b, then by a."""
    # float64 arrays as Python floats: the same arithmetic, without numpy's per-scalar cost
    ax, ay, az, aw = a.tolist() if isinstance(a, np.ndarray) and a.dtype == np.float64 else a
    bx, by, bz, bw = b.tolist() if isinstance(b, np.ndarray) and b.dtype == np.float64 else b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


def quat_conj(q) -> np.ndarray:
    """Conjugate (x, y, z, w) -> (-x, -y, -z, w): the inverse rotation of a unit quaternion."""
    x, y, z, w = q
    return np.array([-x, -y, -z, w], np.float64)


def slerp(q0, q1, a: float) -> np.ndarray:
    """Spherical linear interpolation from q0 (a = 0) to q1 (a = 1) along the shorter arc
    (q and -q are one rotation, so a yaw of +179 deg to -179 deg passes through 180 deg).
    A NaN anywhere gives NaN."""
    p = np.asarray(q0, np.float64).tolist()
    q = np.asarray(q1, np.float64).tolist()
    if not all(math.isfinite(v) for v in p + q):
        return np.full(4, np.nan)
    n0 = math.sqrt(sum(v * v for v in p))
    n1 = math.sqrt(sum(v * v for v in q))
    p = [v / n0 for v in p]
    q = [v / n1 for v in q]
    dot = p[0] * q[0] + p[1] * q[1] + p[2] * q[2] + p[3] * q[3]
    if dot < 0.0:
        q, dot = [-v for v in q], -dot
    if dot > 0.9995:                      # nearly parallel: the linear blend is exact enough
        r = [u + a * (v - u) for u, v in zip(p, q)]
        n = math.sqrt(sum(v * v for v in r))
        return np.array([v / n for v in r])
    theta = math.acos(min(dot, 1.0))
    s = math.sin(theta)
    w0, w1 = math.sin((1.0 - a) * theta), math.sin(a * theta)
    return np.array([(w0 * u + w1 * v) / s for u, v in zip(p, q)])


# ---- yaw ------------------------------------------------------------------------------------
def yaw_of_quat(quat_xyzw) -> float:
    """Heading [rad] in (-pi, pi]: the z-y'-x'' yaw (where body +x points in the floor plane)."""
    # float64 arrays as Python floats: the same arithmetic, without numpy's per-scalar cost
    q = quat_xyzw.tolist() if isinstance(quat_xyzw, np.ndarray) and quat_xyzw.dtype == np.float64 else quat_xyzw
    x, y, z, w = q
    return float(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def rot_z(yaw_rad: float) -> np.ndarray:
    """Rotation (3, 3) about world z by `yaw_rad` (counter-clockwise seen from above)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_from_yaw(yaw_rad: float) -> np.ndarray:
    """Level attitude at heading `yaw_rad`, as (x, y, z, w) with w >= 0 for |yaw| <= pi."""
    return np.array([0.0, 0.0, math.sin(yaw_rad / 2.0), math.cos(yaw_rad / 2.0)])


# ---- Euler angles ---------------------------------------------------------------------------
def matrix_from_rpy(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """R_world_from_body = Rz(yaw) Ry(pitch) Rx(roll); positive pitch is nose down."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def rpy_from_matrix(R) -> tuple[float, float, float]:
    """Inverse of `matrix_from_rpy`: (roll, pitch, yaw) [rad], pitch in [-pi/2, pi/2]."""
    R = np.asarray(R, np.float64)
    roll = math.atan2(R[2, 1], R[2, 2])
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


def matrix_from_firmware_rpy_deg(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """A logged `stateEstimate.roll/pitch/yaw` [deg] -> R_world_from_body (module docstring:
    the log's pitch has the legacy sign, positive = nose up)."""
    return matrix_from_rpy(math.radians(roll_deg), -math.radians(pitch_deg), math.radians(yaw_deg))


def firmware_rpy_deg_from_matrix(R) -> tuple[float, float, float]:
    """R_world_from_body -> (roll, pitch, yaw) [deg] as the firmware logs them (legacy pitch)."""
    roll, pitch, yaw = rpy_from_matrix(R)
    return math.degrees(roll), -math.degrees(pitch), math.degrees(yaw)
