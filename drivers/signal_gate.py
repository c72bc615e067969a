"""Signal gate: reject frames of a lossy analog FPV link before feature detection, and mask the
rows a partial interference hits.

Runs on every delivered frame, before the front end. A rejected frame is counted by reason and
never reaches the tracker (static alone yields hundreds of strong, untrackable corners); a
frame with only some rows hit passes with `masked_rows`, the rows the front end must not use.

| reason   | what the link shows                     | test (thresholds: `capture.gate.*`)             |
|----------|-----------------------------------------|-------------------------------------------------|
| `blank`  | the receiver's blue / single-colour     | on an 8x8 area average (analog noise on the     |
|          | screen, or black (no sync)              | screen averaged away): >= `blank_min_fraction`  |
|          |                                         | within +-`blank_tol` of one colour, saturated   |
|          |                                         | (>= `blank_min_chroma`) or dark (<= `blank_max_level`) |
| `sync`   | vertical sync lost: the picture rolls,  | a run of >= `sync_min_rows` rows that are dark  |
|          | its blanking interval a black bar       | (<= `blank_max_level`) and flat along the line  |
|          |                                         | (<= `sync_max_activity`), inside the frame, or  |
|          |                                         | at its edge but not where it was last frame     |
| `snow`   | static: no or weak carrier, or bands of | see "Static" below; the whole frame, or more    |
|          | interference over most of the frame     | than `max_masked_fraction` of its rows          |
| `frozen` | the receiver or driver repeating the    | mean |difference| to the previous frame         |
|          | last picture                            | <= `frozen_max_diff`, `frozen_frames` in a row  |

Static. Analog static is low-passed along the line by the video bandwidth (4.2 MHz luma, less
after a receiver's filters and the MJPEG of a USB receiver) but each line is its own 63.5 us of
signal, so it is independent from line to line, and from frame to frame. A picture is
correlated at small distances both ways and consistent over time. Per band of rows (1/60 of the
height), from mean absolute differences d(.) on the grey image ("2 lines": two lines of one
field, i.e. 2 rows of a woven 480-row frame, 1 row of a 240-row field, so that interlace combing
is not mistaken for static):

- noise level `sigma_u = d_v(2 lines) / 1.128` (the std of line-independent noise; a picture's
  detail counts too). A band below `static_min_std` is never static: such noise makes no
  corners above the front end's absolute floor.
- noise-likeness `kappa = min/max of d_v(2 lines)^2, d_v(4 lines)^2, d_h(8 px)^2`: static is
  decorrelated at all three distances (kappa ~ 0.85-1, whatever its bandwidth while its
  correlation along the line stays under 8 px); a picture's structure grows with distance
  (kappa 0.1-0.5 on the floors measured, up to 0.72 for fine wood grain at 1.5 m), a texture
  with lines along the rows has a small d_h, one with lines across them a small d_v(2).
- temporal consistency `ncc`: the band's row means in 8 vertical strips, against the previous
  frame's, each strip shifted by its own best vertical match (+-1/10 of the height, sub-row).
  A moving floor's profiles agree (~0.9), fresh static's do not (~0.1-0.3). It vetoes: a band
  or frame that agrees better than `static_consistent_ncc` is a fine real texture.

A band is hit when loud, `kappa >= static_band_kappa` and not vetoed; hit bands grow row by row
while the rows stay at least half as loud (a band's soft edge), plus `mask_margin_rows`; slivers
at the top and bottom edge, too thin for a band, are judged on their rows. The frame is static
(`snow`) when at least half its bands are loud with median kappa >= `static_min_kappa`
(`static_band_kappa` for a first frame, which has nothing to agree with) and their median ncc
does not veto it. Otherwise the hit rows are masked (`partial: mask`, chosen because it keeps
localization: bench/bench_gate.py --localization) or the frame is rejected (`partial: reject`);
more than `max_masked_fraction` hit rejects it as `snow`. Priority: blank, sync, snow, frozen.

Why the old test went: "the std surviving a 4x4 average" holds for white static only; band-
limited static survives it as a picture does (0 of 30 spliced frames caught, issue 12).

Events: `events` (a deque, and `on_event` if given) records when the gate starts rejecting
(`GateEvent(kind="rejecting", reason=...)`) and when frames pass again (`kind="passing"`, with
the count and the time since the start), stamped with the frames' `t_s` when `check` is given
it. `drain_events()` hands them over once (for the flight's event log).
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Callable

import cv2
import numpy as np

REASONS = ("snow", "blank", "frozen", "sync")
PARTIAL_MODES = ("mask", "reject")
_BLANK_BLOCK = 8             # area-average block for the blank test [px]
_BANDS = 60                  # bands of rows per frame for the static test (8 rows at 480)
_STRIPS = 8                  # vertical strips for the temporal profiles
_SLIVER_STEP = 1.8           # an edge row hit by a sliver of static is this many times louder than the band
                             # further in (static rows ~50-60 levels; floor texture varies less over 16 rows)
_SLIVER_KAPPA = 0.45         # ...and noise-like on its own: static edge rows measure 0.5-0.75 (their lags reach
                             # into the picture), rows of floor texture entering the frame 0.2-0.35
_SYNC_HOLD = 15              # frames after a roll in which a thin bar at an edge counts too
_MAD_PER_STD = 2.0 / math.sqrt(math.pi)   # E|x - y| / std for independent Gaussian x, y: 2/sqrt(pi)


@dataclass(frozen=True)
class GateParams:
    enabled: bool = True
    static_min_std: float = 12.0           # grey levels
    static_min_kappa: float = 0.6          # frame: median over loud bands
    static_band_kappa: float = 0.8         # band
    static_consistent_ncc: float = 0.75    # veto: profiles agree with the previous frame's
    partial: str = "mask"                  # mask | reject
    mask_margin_rows: int = 8              # rows added above and below a hit band (at 480 rows)
    max_masked_fraction: float = 0.5       # more masked than this: the frame is rejected
    sync_min_rows: int = 4                 # rows of black bar (at 480 rows)
    sync_max_activity: float = 2.0         # mean |difference| along a bar row [grey levels]
    blank_tol: int = 3                     # grey levels, per channel
    blank_min_fraction: float = 0.85
    blank_min_chroma: float = 80.0         # max - min channel of the screen colour
    blank_max_level: float = 24.0          # brightest channel of a black screen or bar
    frozen_max_diff: float = 0.5           # mean |difference| [grey levels]
    frozen_frames: int = 2                 # frames unchanged in a row (2 = every repeat)

    def __post_init__(self):
        if self.partial not in PARTIAL_MODES:
            raise ValueError(f"partial: expected mask or reject, got {self.partial!r}")

    @staticmethod
    def from_config(cfg: dict) -> "GateParams":
        return GateParams(**cfg["capture"]["gate"])


@dataclass(frozen=True)
class GateResult:
    """Verdict on one frame, with the measured quantities (for tuning and logs)."""
    valid: bool
    reason: str | None              # one of REASONS when rejected
    masked_rows: np.ndarray | None  # (H,) bool, True = row hit (not to be used); None = none
    sigma_u: float                  # median line-independent noise level over the bands [levels]
    kappa: float                    # median noise-likeness over the loud bands (0 when none)
    ncc: float | None               # median temporal consistency of the loud bands (None: not needed)
    blank_fraction: float           # share of 8x8 blocks within blank_tol of the modal colour (of
                                    # single pixels when the mode is no screen colour)
    diff: float                     # mean |difference| to the previous frame [levels]; inf for the first
    bar_rows: int                   # rows of the longest black bar counted for `sync`

    @property
    def n_masked_rows(self) -> int:
        return 0 if self.masked_rows is None else int(self.masked_rows.sum())


@dataclass
class GateCounts:
    checked: int = 0
    passed: int = 0
    rejected: dict = field(default_factory=lambda: {r: 0 for r in REASONS})
    masked_frames: int = 0          # passed frames with some rows masked
    masked_rows: int = 0            # rows masked, summed over those frames


@dataclass(frozen=True)
class GateEvent:
    kind: str                       # "rejecting" (a run of rejected frames starts) | "passing" (it ended)
    reason: str | None              # the first rejected frame's reason ("rejecting")
    t_s: float | None               # stamp of the frame that changed it (None: check() had no t_s)
    frames: int = 0                 # "passing": frames rejected in the run
    duration_s: float | None = None  # "passing": time from the first rejected frame to this one


def _modal_colour(sub: np.ndarray) -> np.ndarray:
    """Most frequent value per channel of a small HxWxC (or HxW) uint8 image."""
    chans = [sub] if sub.ndim == 2 else cv2.split(sub)
    return np.array([int(np.argmax(cv2.calcHist([c], [0], None, [256], [0, 256]))) for c in chans])


def _row_mad(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mean |a - b| of each row (float64), both uint8 of one shape."""
    d = cv2.absdiff(a, b)
    return cv2.reduce(d, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S).ravel() / float(d.shape[1])


def _median(a: np.ndarray) -> float:
    """Median of a small 1-D array (np.median's overhead is ~50 us)."""
    b = np.sort(a)
    n = len(b)
    return float(b[n // 2]) if n % 2 else 0.5 * float(b[n // 2 - 1] + b[n // 2])


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each run of True."""
    d = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]))


class SignalGate:
    """Call `check(image[, t_s])` on every frame in order; it keeps the previous frame."""

    def __init__(self, params: GateParams, on_event: Callable[[GateEvent], None] | None = None):
        self.params = params
        self.counts = GateCounts()
        self.events: deque[GateEvent] = deque(maxlen=256)
        self.on_event = on_event
        self._rejecting: tuple[int, float | None] | None = None   # (frames, t_s of the first) while rejecting
        self.reset()

    @staticmethod
    def from_config(cfg: dict, on_event: Callable[[GateEvent], None] | None = None) -> "SignalGate":
        return SignalGate(GateParams.from_config(cfg), on_event)

    def reset(self) -> None:
        """Forget the previous frame (after a reconnect: the next frame is not a repeat)."""
        self._prev_gray: np.ndarray | None = None
        self._prev_profiles: np.ndarray | None = None
        self._cur_profiles: np.ndarray | None = None
        self._prev_edge_bars: set[tuple[int, int]] = set()
        self._sync_hold = 0
        self._same_run = 0

    def drain_events(self) -> list[GateEvent]:
        out = list(self.events)
        self.events.clear()
        return out

    # ---- the tests -------------------------------------------------------------------------
    def _blank(self, image: np.ndarray) -> tuple[bool, float]:
        """A receiver's own screen: one saturated or black colour nearly everywhere, judged on
        8x8 blocks (16 samples each: a nearest 2x subsample, then two 2x area averages, so the
        analog noise on the screen averages away). A frame whose modal colour (on every 8th
        pixel) is neither saturated nor dark is no screen: it skips the averaging."""
        p = self.params
        h, w = image.shape[:2]

        def fraction_near_mode(sub):
            mode = _modal_colour(sub)
            lo, hi = np.clip(mode - p.blank_tol, 0, 255), np.clip(mode + p.blank_tol, 0, 255)
            if sub.ndim == 2:
                inside = cv2.inRange(sub, int(lo[0]), int(hi[0]))
            else:
                inside = cv2.inRange(sub, lo.astype(np.float64), hi.astype(np.float64))
            screen = (float(mode.max() - mode.min()) >= p.blank_min_chroma if mode.size == 3 else False) \
                or float(mode.max()) <= p.blank_max_level
            return cv2.countNonZero(inside) / inside.size, screen

        coarse = cv2.resize(image, (max(1, w // _BLANK_BLOCK), max(1, h // _BLANK_BLOCK)), interpolation=cv2.INTER_NEAREST)
        fraction, screen = fraction_near_mode(coarse)
        if not screen:
            return False, fraction
        sub = cv2.resize(image, (max(4, w // 2), max(4, h // 2)), interpolation=cv2.INTER_NEAREST)
        for _ in range(2):
            sub = cv2.resize(sub, (max(1, sub.shape[1] // 2), max(1, sub.shape[0] // 2)), interpolation=cv2.INTER_AREA)
        fraction, screen = fraction_near_mode(sub)
        return fraction >= p.blank_min_fraction and screen, fraction

    def _bar(self, gray: np.ndarray, row_activity: np.ndarray) -> int:
        """Rows of the longest black bar that counts as a rolling picture's blanking (0: none).

        A bar: a run of dark rows (mean <= blank_max_level) that are flat along the line
        (<= sync_max_activity), at least sync_min_rows long, inside the frame, or at its top or
        bottom edge but not where one was last frame (a capture's fixed black border is no
        roll). Once a roll is seen, and for `_SYNC_HOLD` frames after, a dark run of 2 rows at
        an edge whose median flatness is within 3x counts too: the bar entering or leaving the
        frame, whose rows share an 8x8 JPEG block with picture (ringing)."""
        p = self.params
        h = gray.shape[0]
        row_mean = cv2.reduce(gray, 1, cv2.REDUCE_AVG, dtype=cv2.CV_32F).ravel()
        dark = row_mean <= p.blank_max_level
        flat = dark & (row_activity <= p.sync_max_activity)
        min_rows = max(2, int(round(p.sync_min_rows * h / 480)))
        best, edge_bars = 0, set()
        for a, b in _runs(flat):
            if b - a < min_rows or b - a >= h:
                continue
            if a == 0 or b == h:
                edge_bars.add((int(a), int(b)))
                if (int(a), int(b)) in self._prev_edge_bars:
                    continue
            best = max(best, int(b - a))
        if not best and self._sync_hold > 0:
            for a, b in _runs(dark):
                if (a == 0 or b == h) and 2 <= b - a < h and _median(row_activity[a:b]) <= 3 * p.sync_max_activity:
                    best = max(best, int(b - a))
        self._prev_edge_bars = edge_bars
        self._sync_hold = _SYNC_HOLD if best else max(0, self._sync_hold - 1)
        return best

    @staticmethod
    def _profiles(gray: np.ndarray) -> np.ndarray:
        """(H, strips) float32 row means of `_STRIPS` vertical strips."""
        h, w = gray.shape
        sw = w // _STRIPS
        g = np.ascontiguousarray(gray[:, : sw * _STRIPS]).reshape(h * _STRIPS, sw)
        return cv2.reduce(g, 1, cv2.REDUCE_AVG, dtype=cv2.CV_32F).reshape(h, _STRIPS)

    def _consistency(self, gray: np.ndarray, bands: int, band_rows: int) -> np.ndarray:
        """(bands,) ncc of each band's strip profiles with the previous frame's, each strip
        shifted vertically by its own best match (sub-row); nan where they do not overlap."""
        cur = self._profiles(gray)
        prev = self._prev_profiles if self._prev_profiles is not None else self._profiles(self._prev_gray)
        self._cur_profiles = cur
        h = cur.shape[0]
        m = max(2, h // 10)
        length = h - 2 * m
        # Normalised correlation of each strip's central profile with the previous frame's at
        # every shift -m..m (one FFT for all strips): r[d] = sum T(t) P(t+d) / (|T| |P_d|).
        tpl = cur[m:h - m] - cur[m:h - m].mean(axis=0)
        nfft = 1 << int(math.ceil(math.log2(h + length)))
        corr = np.fft.irfft(np.fft.rfft(prev, nfft, axis=0) * np.conj(np.fft.rfft(tpl, nfft, axis=0)), nfft,
                            axis=0)[: 2 * m + 1]
        c = np.cumsum(np.concatenate([np.zeros((1, 2 * _STRIPS)), np.hstack([prev, prev * prev])]), axis=0)
        s1, s2 = np.hsplit(c[length:length + 2 * m + 1] - c[: 2 * m + 1], 2)
        r = corr / np.sqrt(np.maximum(s2 - s1 * s1 / length, 1e-9) * np.maximum((tpl * tpl).sum(axis=0), 1e-9))
        k = np.arange(_STRIPS)
        i = np.argmax(r, axis=0)
        ic = np.clip(i, 1, 2 * m - 1)
        a, b, e = r[ic - 1, k], r[ic, k], r[ic + 1, k]
        den = a - 2 * b + e
        frac = np.where((i == ic) & (den < 0), 0.5 * (a - e) / np.where(den < 0, den, -1.0), 0.0)   # sub-row peak
        d = i + frac - m                               # row t of this frame is row t + d of the previous
        i0 = np.floor(d).astype(int)
        f = (d - i0).astype(np.float32)
        src = np.arange(h)[:, None] + i0[None, :]
        valid = (src >= 0) & (src + 1 < h)
        src = np.clip(src, 0, h - 2)
        shifted = (1.0 - f) * np.take_along_axis(prev, src, axis=0) + f * np.take_along_axis(prev, src + 1, axis=0)
        n_rows = bands * band_rows
        shape = (bands, band_rows, _STRIPS)
        v = valid[:n_rows].reshape(shape)
        aa = np.where(v, cur[:n_rows].reshape(shape), 0.0)
        bb = np.where(v, shifted[:n_rows].reshape(shape), 0.0)
        n = np.maximum(v.sum(axis=1), 1)
        sa, sb = aa.sum(axis=1), bb.sum(axis=1)
        cov = ((aa * bb).sum(axis=1) - sa * sb / n).sum(axis=1)
        va = ((aa * aa).sum(axis=1) - sa * sa / n).sum(axis=1)
        vb = ((bb * bb).sum(axis=1) - sb * sb / n).sum(axis=1)
        ncc = cov / np.sqrt(np.maximum(va * vb, 1e-9))
        return np.where(v.sum(axis=(1, 2)) >= band_rows * _STRIPS // 2, ncc, np.nan)

    def _static(self, gray: np.ndarray) -> tuple[np.ndarray, float, float, float | None, bool, np.ndarray]:
        """(hit rows (H,) bool, median sigma_u, median kappa of the loud bands, their median ncc
        (None: not needed), frame static, per-row d_h for the bar test)."""
        p = self.params
        h, w = gray.shape
        lag = 2 if h > 300 else 1                      # two lines of one field
        v1 = _row_mad(gray[lag:], gray[:-lag])
        v2 = _row_mad(gray[2 * lag:], gray[:-2 * lag])
        hz = _row_mad(gray[:, 8:], gray[:, :-8])
        v1 = np.concatenate([v1, np.repeat(v1[-1:], lag)])             # (H,) per row
        band_rows = max(2, h // _BANDS)
        bands = h // band_rows
        n = bands * band_rows

        def per_band(a):
            a = np.concatenate([a, np.repeat(a[-1:], h - len(a))])[:n]
            return a.reshape(bands, band_rows).mean(axis=1)

        d = np.stack([per_band(v1), per_band(v2), per_band(hz)]) ** 2
        kappa = d.min(axis=0) / np.maximum(d.max(axis=0), 1e-9)
        sigma_u = per_band(v1) / _MAD_PER_STD
        loud = sigma_u >= p.static_min_std
        seed = loud & (kappa >= p.static_band_kappa)
        frame_kappa = _median(kappa[loud]) if loud.any() else 0.0
        have_prev = self._prev_gray is not None and self._prev_gray.shape == gray.shape
        # Without a previous frame to agree with, the frame must look as noise-like as a band.
        frame_static = loud.sum() * 2 >= bands and frame_kappa >= (p.static_min_kappa if have_prev else p.static_band_kappa)
        ncc_med, ncc = None, None
        if (seed.any() or frame_static) and have_prev:
            ncc = self._consistency(gray, bands, band_rows)
            seed &= ~(np.nan_to_num(ncc, nan=-1.0) >= p.static_consistent_ncc)
            ncc_loud = ncc[loud & ~np.isnan(ncc)]
            ncc_med = _median(ncc_loud) if ncc_loud.size else None
            if ncc_med is not None and ncc_med >= p.static_consistent_ncc:
                frame_static = False
        rows = self._grow(seed, v1, band_rows)
        loud_row = 2.0 * p.static_min_std * _MAD_PER_STD
        if v1[:band_rows].max() >= loud_row or v1[-(band_rows + lag):].max() >= loud_row:
            top, bottom = self._edge_slivers(gray, lag, v1, hz, band_rows)
            if (top or bottom) and have_prev:          # the edge band moving with the floor: texture
                if ncc is None:
                    ncc = self._consistency(gray, bands, band_rows)
                consistent = np.nan_to_num(ncc[[0, -1]], nan=-1.0) >= p.static_consistent_ncc
                top, bottom = (0 if consistent[0] else top), (0 if consistent[1] else bottom)
            rows[:top] = True
            rows[h - bottom:] = True
        return rows, _median(sigma_u), frame_kappa, ncc_med, frame_static, hz

    def _edge_slivers(self, gray: np.ndarray, lag: int, v1: np.ndarray, hz: np.ndarray,
                      band_rows: int) -> tuple[int, int]:
        """(rows to mask at the top, at the bottom). A band of interference leaving the frame
        leaves a sliver of a few rows at an edge, too thin for a band: a row of the outermost
        band is hit when it is loud (>= 2 static_min_std, against the rows further in), at
        least `_SLIVER_STEP` times as loud as the band further in (static ends there, a fine
        texture does not) and noise-like on its own (kappa >= `_SLIVER_KAPPA`; texture
        entering the frame from a plain floor is not). The caller vetoes a sliver whose edge
        band moves with the floor. Masked: the run of hit rows from the edge on (a sliver starts
        at the edge), plus the margin."""
        p = self.params
        h = gray.shape[0]
        if h < 3 * band_rows + 2 * lag:
            return 0, 0
        margin = int(round(p.mask_margin_rows * h / 480))
        out = []
        for top in (True, False):
            r = np.arange(band_rows) if top else np.arange(h - 1, h - 1 - band_rows, -1)   # from the edge in
            inward = lag if top else -lag
            d1, d2 = _row_mad(gray[r], gray[r + inward]), _row_mad(gray[r], gray[r + 2 * inward])
            kappa = (np.minimum(np.minimum(d1, d2), hz[r]) / np.maximum(np.maximum(np.maximum(d1, d2), hz[r]), 1e-9)) ** 2
            inner = v1[band_rows:2 * band_rows] if top else v1[h - 2 * band_rows - lag:h - band_rows - lag]
            hit = ((d1 >= 2.0 * p.static_min_std * _MAD_PER_STD) & (d1 >= _SLIVER_STEP * _median(inner))
                   & (kappa >= _SLIVER_KAPPA))
            n = int(np.argmin(hit)) if not hit.all() else band_rows      # the hit rows from the edge on
            out.append(n + margin if n else 0)
        return out[0], out[1]

    def _grow(self, seed: np.ndarray, v1: np.ndarray, band_rows: int) -> np.ndarray:
        """Rows hit: the runs of seed bands, grown row by row while a row's line-independent
        level stays above half the run's (the soft edge of an interference band), plus the margin."""
        h = len(v1)
        rows = np.zeros(h, bool)
        margin = int(round(self.params.mask_margin_rows * h / 480))
        for b0, b1 in _runs(seed):
            a, e = b0 * band_rows, (b1 * band_rows if b1 < len(seed) else h)
            floor = 0.5 * _median(v1[a:e])
            while a > 0 and v1[a - 1] >= floor:
                a -= 1
            while e < h and v1[e] >= floor:
                e += 1
            rows[max(0, a - margin): min(h, e + margin)] = True
        return rows

    def check(self, image: np.ndarray, t_s: float | None = None) -> GateResult:
        """Judge one HxW grey or HxWx3 BGR uint8 frame, count the verdict, record transitions."""
        p = self.params
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        blank, blank_fraction = self._blank(image)
        rows, sigma_u, kappa, ncc, frame_static, row_activity = self._static(gray)
        bar = self._bar(gray, row_activity)

        # Frozen: at full resolution, where even a still camera's fresh noise shows (>~1.5 sigma).
        if self._prev_gray is not None and self._prev_gray.shape == gray.shape:
            diff = float(cv2.mean(cv2.absdiff(gray, self._prev_gray))[0])
        else:
            diff = float("inf")
        self._same_run = self._same_run + 1 if diff <= p.frozen_max_diff else 1
        self._prev_gray = gray if gray is not image else gray.copy()   # the caller may reuse its buffer
        self._prev_profiles, self._cur_profiles = self._cur_profiles, None   # this frame's, if computed

        reason, masked = None, None
        if p.enabled:
            masked_share = float(rows.mean())
            if blank:
                reason = "blank"
            elif bar:
                reason = "sync"
            elif frame_static or masked_share > p.max_masked_fraction or (masked_share > 0 and p.partial == "reject"):
                reason = "snow"
            elif self._same_run >= p.frozen_frames:
                reason = "frozen"
            elif masked_share > 0:
                masked = rows
        self.counts.checked += 1
        if reason is None:
            self.counts.passed += 1
            if masked is not None:
                self.counts.masked_frames += 1
                self.counts.masked_rows += int(masked.sum())
        else:
            self.counts.rejected[reason] += 1
        self._transition(reason, t_s)
        return GateResult(reason is None, reason, masked, sigma_u, kappa, ncc, blank_fraction, diff, bar)

    def _transition(self, reason: str | None, t_s: float | None) -> None:
        event = None
        if reason is not None and self._rejecting is None:
            self._rejecting = (0, t_s)
            event = GateEvent("rejecting", reason, t_s)
        if self._rejecting is not None:
            if reason is not None:
                self._rejecting = (self._rejecting[0] + 1, self._rejecting[1])
            else:
                frames, t0 = self._rejecting
                self._rejecting = None
                dur = t_s - t0 if t_s is not None and t0 is not None else None
                event = GateEvent("passing", None, t_s, frames, dur)
        if event is not None:
            self.events.append(event)
            if self.on_event is not None:
                self.on_event(event)


class GatedCamera:
    """A CameraSource whose `read` only ever returns frames the gate passed (the flight loop's
    camera): rejected frames are counted in `gate.counts` and skipped within the same timeout.
    `last_verdict` is the gate's result for the frame `read` returned last; its `masked_rows`
    (the rows the front end must not detect in) also ride on the frame (`Frame.masked_rows`), for
    the loop to hand to the tracker; `gate.drain_events()` the transitions."""

    def __init__(self, source, gate: SignalGate, clock=time.monotonic):
        self.source, self.gate = source, gate
        self._clock = clock
        self._reconnects = getattr(getattr(source, "stats", None), "reconnects", 0)
        self.last_verdict: GateResult | None = None

    def read(self, timeout_s: float):
        deadline = self._clock() + timeout_s
        while True:
            stats = getattr(self.source, "stats", None)
            if stats is not None and stats.reconnects != self._reconnects:
                self._reconnects = stats.reconnects
                self.gate.reset()                  # the first frame after a re-plug is no repeat
            frame = self.source.read(max(0.0, deadline - self._clock()))
            if frame is None:
                return None
            verdict = self.gate.check(frame.image, frame.t_s)
            if verdict.valid:
                self.last_verdict = verdict
                return frame if verdict.masked_rows is None else replace(frame, masked_rows=verdict.masked_rows)
            if self._clock() >= deadline:
                return None

    def close(self) -> None:
        self.source.close()
