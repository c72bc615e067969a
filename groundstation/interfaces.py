"""The small interfaces through which the pure core talks to devices.

Drivers (`drivers/`) implement these; the loop only ever sees these types. Times are seconds on
one monotonic clock (`t_s`): real time in flight, simulated time in the batch simulator.
World frame {W}: x, y on the floor, z up (metres). Body frame {B}: x forward, y left, z up.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from groundstation.rotations import matrix_from_quat, yaw_of_quat


@dataclass(frozen=True)
class Frame:
    """One camera frame, stamped when it was grabbed (not when it was processed)."""
    image: np.ndarray          # HxW uint8 grey or HxWx3 uint8 BGR
    t_s: float                 # grab time [s]
    seq: int                   # sequence number from the source, increasing
    masked_rows: np.ndarray | None = None   # (H,) bool: rows the signal gate found hit (not to be used); None = none


@dataclass(frozen=True)
class Pose:
    """A rigid-body pose in {W}."""
    t_s: float                                   # measurement time [s]
    position_m: np.ndarray                       # (3,) x, y, z in {W} [m]
    quat_xyzw: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))

    @property
    def yaw_rad(self) -> float:
        """Heading [rad] (groundstation.rotations.yaw_of_quat)."""
        return yaw_of_quat(self.quat_xyzw)

    @property
    def R_world_from_body(self) -> np.ndarray:
        """The attitude as a rotation matrix (3, 3) (groundstation.rotations.matrix_from_quat)."""
        return matrix_from_quat(self.quat_xyzw)


@dataclass(frozen=True)
class VelocityCommand:
    """A hover setpoint: body-frame horizontal velocity at a fixed height."""
    t_s: float
    vx_body_mps: float
    vy_body_mps: float
    z_m: float
    yaw_rate_dps: float = 0.0


class CameraSource(Protocol):
    def read(self, timeout_s: float) -> Frame | None:
        """The newest fresh frame, or None when none came within `timeout_s`."""

    def close(self) -> None: ...


class PoseSource(Protocol):
    def latest(self) -> Pose | None:
        """The newest pose, or None when there is none yet (callers judge its age)."""

    def close(self) -> None: ...


class VehicleLink(Protocol):
    def send_velocity(self, cmd: VelocityCommand) -> None:
        """Hand the newest command to the setpoint streamer (never blocks)."""

    def close(self) -> None: ...
