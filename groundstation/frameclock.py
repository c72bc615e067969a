"""When a frame was exposed, from when it was grabbed: grab stamps de-jittered on the frame grid.

A grab thread stamps each frame on arrival at the PC (`Frame.t_s`, host monotonic clock).
The analog chain delivered it `camera.latency_ms` after its exposure (DESIGN.md "Time"), so

    exposure_k ~ grab_k - latency

but a grab stamp also carries the jitter of the chain and of the host (USB, scheduling, the
interpreter's lock): a few ms, on a loaded machine more. The odometry needs two things from
these times: the attitude at each exposure (a stamp error e at a tilt rate w is an attitude
error w e; at a 120 deg lens 0.2 deg moves the image edges by over 2 px) and the interval
between two exposures (speed and velocity; two jittered stamps can come 5 ms apart). The
camera itself exposes on a regular grid and the source numbers its frames (`Frame.seq`, a gap
= a frame dropped as stale), so the exposures lie on a line in seq:

    exposure_k = a + b seq_k - latency,    (a, b) fitted to the last `window` (seq, grab) pairs

by least squares: the jitter averages out over the window (~3 s at 30 Hz) and the fitted
period b follows the camera's real rate (NTSC's 29.97 Hz, a 60 Hz receiver) without being told
it. Until `min_fit` frames are in, the raw `grab - latency` is used. A grab further than half a
period from the line is an outlier (a scheduling hiccup) and is left out; `RESTART_AFTER` in a
row on the same side mean the grid itself moved (a frame the device dropped without a seq gap,
a camera that paused), and a seq that does not increase means a new source: the fit restarts.

    clock = FrameClock(latency_s=0.150)
    t_exp = clock.exposure(frame.t_s, frame.seq)
"""
from __future__ import annotations

from collections import deque

import numpy as np

RESTART_AFTER = 5          # grabs off the line on the same side in a row: the grid moved


class FrameClock:
    """Exposure times [s] from grab stamps and frame numbers (module docstring)."""

    def __init__(self, latency_s: float, window: int = 90, min_fit: int = 8):
        if not latency_s >= 0 or window < min_fit or min_fit < 2:
            raise ValueError(f"FrameClock: expected latency_s >= 0 and 2 <= min_fit <= window, "
                             f"got {latency_s}, {min_fit}, {window}")
        self.latency_s = float(latency_s)
        self.min_fit = int(min_fit)
        self._seqs: deque[int] = deque(maxlen=int(window))     # the window: frame numbers
        self._grabs: deque[float] = deque(maxlen=int(window))  # ... and their grab stamps [s]
        self._consecutive: dict[int, tuple[np.ndarray, float, float]] = {}   # n -> the seq terms of the fit
        self._fit: tuple[float, float, int] | None = None      # (a at seq0, b [s/frame], seq0)
        self._off_line = 0                                     # same-side outliers in a row
        self._off_sign = 0.0

    def _line(self, seq: int) -> float | None:
        if self._fit is None:
            return None
        a, b, s0 = self._fit
        return a + b * (seq - s0)

    def _refit(self) -> None:
        n = len(self._seqs)
        if n < self.min_fit:
            self._fit = None
            return
        s0 = self._seqs[-1]                            # centred on the newest: well conditioned
        if s0 - self._seqs[0] == n - 1:
            # consecutive numbers (no frame dropped in the window, the usual case): the seq side
            # of the fit is the same every frame, computed once per window length
            seq_terms = self._consecutive.get(n)
            if seq_terms is None:
                seq_terms = self._consecutive[n] = self._seq_terms(np.arange(1 - n, 1, dtype=np.float64))
        else:
            seq_terms = self._seq_terms(np.fromiter(self._seqs, np.float64, n) - s0)
        ds_c, sxx, ds_mean = seq_terms
        if sxx <= 0.0:
            self._fit = None
            return
        g = np.fromiter(self._grabs, np.float64, n)
        g_mean = np.add.reduce(g) / n                  # g.mean(), without its Python layers
        b = float(ds_c @ (g - g_mean)) / sxx
        a = float(g_mean) - b * ds_mean
        self._fit = (a, b, s0) if b > 0 else None

    @staticmethod
    def _seq_terms(ds: np.ndarray) -> tuple[np.ndarray, float, float]:
        """The least-squares line's terms of the seq offsets `ds`, two-pass (what np.polyfit
        gives, without its SVD): (centred offsets, their sum of squares, their mean)."""
        ds_mean = ds.mean()
        ds_c = ds - ds_mean
        return ds_c, float(ds_c @ ds_c), float(ds_mean)

    def exposure(self, grab_s: float, seq: int) -> float:
        """The exposure time [s] of the frame grabbed at `grab_s` with number `seq`."""
        grab_s, seq = float(grab_s), int(seq)
        if self._seqs and seq <= self._seqs[-1]:
            self.restart()
        predicted = self._line(seq)
        if predicted is not None and abs(grab_s - predicted) > 0.5 * self._fit[1]:
            sign = 1.0 if grab_s > predicted else -1.0
            self._off_line = self._off_line + 1 if sign == self._off_sign else 1
            self._off_sign = sign
            if self._off_line < RESTART_AFTER:
                return predicted - self.latency_s          # an outlier: the grid knows better
            self.restart()
        self._off_line = 0
        self._seqs.append(seq)
        self._grabs.append(grab_s)
        self._refit()
        line = self._line(seq)
        return (grab_s if line is None else line) - self.latency_s

    def restart(self) -> None:
        self._seqs.clear()
        self._grabs.clear()
        self._fit = None
        self._off_line, self._off_sign = 0, 0.0
