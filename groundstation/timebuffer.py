"""Recent poses by time, looked up at any time in between: the one time-indexed pose buffer.

Who needs a pose at a past time: the loop wants the attitude and height at a frame's exposure
time, ~150 ms before the frame was grabbed (DESIGN.md "Time"), and the vehicle's samples
between two frames (dead reckoning); the batch simulator renders each capture from the true
pose at the capture time, between two physics steps; the simulated Crazyflie keeps its true
poses on the monotonic clock for the simulated camera of a mock flight (`SimCrazyflie.pose_at`).

    buf = PoseBuffer(horizon_s=2.0)
    buf.add(pose)                  # in time order; a repeat or an older sample is ignored
    buf.at(t_s)                    # the pose at t_s, interpolated between the samples around it
    buf.between(t0_s, t1_s)        # the samples inside [t0_s, t1_s], oldest first
    buf.attitude_position_at(t_s)  # (R_world_from_body, position_m): a simulated camera's state_at
    buf.latest, buf.span, len(buf)

Interpolation: position linear, attitude by slerp (the shorter arc, so a yaw across +-180 deg
is not swung the long way). A NaN component stays NaN (the vehicle's own samples carry
x, y = NaN: they are not invented from neighbours). Outside the span `at` CLAMPS: before the
oldest sample it returns the oldest, after the newest the newest, unchanged, so its `t_s`
shows the caller how far from `t_s` it is. Memory is bounded by the horizon: samples older
than `horizon_s` before the newest are dropped (one older sample is kept so that the whole
horizon can be interpolated).
"""
from __future__ import annotations

import bisect

import numpy as np

from groundstation.interfaces import Pose
from groundstation.rotations import slerp


class PoseBuffer:
    """Poses in time order over the last `horizon_s` seconds [s]; see the module docstring."""

    def __init__(self, horizon_s: float = 2.0):
        if not horizon_s > 0.0:
            raise ValueError(f"PoseBuffer: horizon_s must be > 0, got {horizon_s}")
        self.horizon_s = float(horizon_s)
        self._t: list[float] = []
        self._p: list[Pose] = []

    def __len__(self) -> int:
        return len(self._t)

    def add(self, pose: Pose) -> bool:
        """Append `pose`; False (and nothing changes) when it is not newer than the newest
        (a source polled twice hands the same pose again; a late one is out of order)."""
        t = float(pose.t_s)
        if self._t and t <= self._t[-1]:
            return False
        self._t.append(t)
        self._p.append(pose)
        cut = bisect.bisect_left(self._t, t - self.horizon_s) - 1     # keep one older sample
        if cut > 0:
            del self._t[:cut], self._p[:cut]
        return True

    @property
    def latest(self) -> Pose | None:
        return self._p[-1] if self._p else None

    @property
    def span(self) -> tuple[float, float] | None:
        """(oldest, newest) sample time [s], or None when empty."""
        return (self._t[0], self._t[-1]) if self._t else None

    def at(self, t_s: float) -> Pose | None:
        """The pose at `t_s`, interpolated; clamped to the oldest/newest sample outside the
        span (returned as stored, with its own t_s); None when empty."""
        if not self._t:
            return None
        p0, p1, a = self._bracket(t_s)
        if p1 is None:
            return p0
        return Pose(float(t_s), self._lerp(p0, p1, a), slerp(p0.quat_xyzw, p1.quat_xyzw, a))

    def _bracket(self, t_s: float) -> tuple[Pose, Pose | None, float]:
        """(p0, p1, a): `t_s` lies a of the way from sample p0 to p1; (the sample, None, 0)
        at a sample or outside the span (clamped). Not empty."""
        i = bisect.bisect_right(self._t, t_s)
        if i == 0:
            return self._p[0], None, 0.0
        if i == len(self._t):
            return self._p[-1], None, 0.0
        t0, t1 = self._t[i - 1], self._t[i]
        if t_s == t0:
            return self._p[i - 1], None, 0.0
        return self._p[i - 1], self._p[i], (t_s - t0) / (t1 - t0)

    @staticmethod
    def _lerp(p0: Pose, p1: Pose, a: float) -> np.ndarray:
        # element by element as numpy's (1 - a) * p0 + a * p1 would, on Python floats: a
        # tenth of the cost on 3-vectors
        b = 1.0 - a
        x0, y0, z0 = np.asarray(p0.position_m, np.float64).tolist()
        x1, y1, z1 = np.asarray(p1.position_m, np.float64).tolist()
        return np.array([b * x0 + a * x1, b * y0 + a * y1, b * z0 + a * z1])

    def position_at(self, t_s: float) -> np.ndarray | None:
        """`at(t_s).position_m` (float64), without the attitude's interpolation; None when empty."""
        if not self._t:
            return None
        p0, p1, a = self._bracket(t_s)
        return np.asarray(p0.position_m, np.float64) if p1 is None else self._lerp(p0, p1, a)

    def attitude_position_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """`at(t_s)` as (R_world_from_body (3, 3), position_m (3,)): the `state_at` callable a
        simulated camera polls with. Raises LookupError when empty."""
        p = self.at(t_s)
        if p is None:
            raise LookupError("PoseBuffer: empty")
        return p.R_world_from_body, np.asarray(p.position_m, np.float64)

    def between(self, t0_s: float, t1_s: float) -> list[Pose]:
        """The stored samples with t0_s <= t_s <= t1_s, oldest first (none interpolated)."""
        lo = bisect.bisect_left(self._t, t0_s)
        hi = bisect.bisect_right(self._t, t1_s)
        return self._p[lo:hi]
