"""The camera paths of the signal-gate clips, shared by tests/test_signal_gate.py and
bench/bench_gate.py: world file, pose at t (R_world_from_body, position_m). "fast": 1 m/s at
0.5 m, +-10 deg of roll and pitch, 30 deg/s of yaw."""
import math

import numpy as np

from groundstation.rotations import matrix_from_rpy

SCENES = {
    "textured": ("paper_textured.yaml", lambda t: (matrix_from_rpy(0.035 * math.sin(6 * t), 0.035 * math.cos(5 * t), 0.0),
                                                   np.array([1.5 + 0.5 * t, 4.0, 1.0]))),
    "plain": ("paper_plain_strip.yaml", lambda t: (matrix_from_rpy(0.035 * math.sin(6 * t), 0.035 * math.cos(5 * t), 0.0),
                                                   np.array([5.0 + 0.5 * t, 3.0, 1.0]))),
    "fast": ("paper_textured.yaml", lambda t: (matrix_from_rpy(0.17 * math.sin(9 * t), 0.17 * math.cos(8 * t),
                                                               math.radians(30) * t),
                                               np.array([1.5 + 1.0 * t, 4.0 + 0.3 * math.sin(t), 0.5]))),
}
