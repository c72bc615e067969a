"""Line plots for sweep reports, drawn with OpenCV (no plotting library is installed).

`render_panels` draws panels side by side over one shared x axis (the values of a swept
parameter), one coloured line with markers per series, optional ± error bars, a legend below
shared by all panels; `write_panels` saves it as PNG. The x axis is numeric (positions by
value) when `x_values` are given, else categorical (evenly spaced labels). NaN points are left
out (a series with no run at that value).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

PALETTE_BGR = ((230, 160, 30), (40, 120, 240), (60, 180, 60), (50, 50, 220), (180, 90, 190),
               (30, 190, 220), (140, 140, 140), (200, 200, 40), (90, 60, 150), (20, 100, 60))
BG, AXIS, GRID, TEXT = (255, 255, 255), (60, 60, 60), (225, 225, 225), (20, 20, 20)
FONT = cv2.FONT_HERSHEY_SIMPLEX
PANEL_W, PANEL_H, MARGIN_L, MARGIN_B, MARGIN_T = 440, 320, 64, 58, 36


@dataclass
class Panel:
    title: str
    ylabel: str
    series: Sequence[tuple[str, Sequence[float], Sequence[float] | None]]   # (label, y per x, ± per x)
    y_range: tuple[float, float] | None = None


def nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    """About `n` round tick values covering [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        lo, hi = (lo - 1.0, lo + 1.0) if math.isfinite(lo) else (0.0, 1.0)
    raw = (hi - lo) / max(1, n - 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    return np.arange(math.floor(lo / step) * step, hi + 0.5 * step, step)


def _text(img, s, org, scale=0.45, color=TEXT, thick=1, anchor="left"):
    (w, h), _ = cv2.getTextSize(s, FONT, scale, thick)
    x, y = org
    if anchor == "center":
        x -= w // 2
    elif anchor == "right":
        x -= w
    cv2.putText(img, s, (int(x), int(y)), FONT, scale, color, thick, cv2.LINE_AA)
    return w, h


def _panel(img, x0: int, y0: int, panel: Panel, xpos: np.ndarray, x_labels: Sequence[str], xlabel: str) -> None:
    ax0, ax1 = x0 + MARGIN_L, x0 + PANEL_W - 12
    ay0, ay1 = y0 + MARGIN_T, y0 + PANEL_H - MARGIN_B
    ys = [v for _, y, e in panel.series for i, v in enumerate(y) if math.isfinite(v)
          for v in ((v,) if not e or not math.isfinite(e[i]) else (v - e[i], v + e[i]))]
    if panel.y_range is not None:
        lo, hi = panel.y_range
    else:
        lo, hi = (min(ys), max(ys)) if ys else (0.0, 1.0)
        pad = 0.08 * (hi - lo) if hi > lo else 0.5
        lo, hi = lo - pad, hi + pad
    ticks = nice_ticks(lo, hi)
    lo, hi = min(lo, ticks[0]), max(hi, ticks[-1])

    def py(v):
        return ay1 - (v - lo) / (hi - lo) * (ay1 - ay0)

    xmin, xmax = float(xpos.min()), float(xpos.max())
    span = xmax - xmin if xmax > xmin else 1.0

    def px(v):
        return ax0 + 20 + (v - xmin + (0.5 if xmax == xmin else 0.0)) / span * (ax1 - ax0 - 40)

    for t in ticks:
        y = int(round(py(t)))
        cv2.line(img, (ax0, y), (ax1, y), GRID, 1)
        _text(img, f"{t:g}", (ax0 - 6, y + 4), 0.4, anchor="right")
    for v, lab in zip(xpos, x_labels):
        x = int(round(px(v)))
        cv2.line(img, (x, ay1), (x, ay1 + 4), AXIS, 1)
        _text(img, lab, (x, ay1 + 18), 0.4, anchor="center")
    cv2.rectangle(img, (ax0, ay0), (ax1, ay1), AXIS, 1)
    _text(img, panel.title, ((ax0 + ax1) // 2, y0 + 20), 0.55, anchor="center", thick=1)
    _text(img, xlabel, ((ax0 + ax1) // 2, ay1 + 40), 0.42, anchor="center")
    _text(img, panel.ylabel, (ax0 + 4, ay0 + 14), 0.38, (110, 110, 110))
    for k, (_, y, err) in enumerate(panel.series):
        color = PALETTE_BGR[k % len(PALETTE_BGR)]
        pts = [(int(round(px(xv))), int(round(py(v))), i) for i, (xv, v) in enumerate(zip(xpos, y)) if math.isfinite(v)]
        for (xa, ya, _), (xb, yb, _) in zip(pts, pts[1:]):
            cv2.line(img, (xa, ya), (xb, yb), color, 2, cv2.LINE_AA)
        for xa, ya, i in pts:
            if err is not None and math.isfinite(err[i]) and err[i] > 0:
                top, bot = int(round(py(y[i] + err[i]))), int(round(py(y[i] - err[i])))
                cv2.line(img, (xa, top), (xa, bot), color, 1, cv2.LINE_AA)
                cv2.line(img, (xa - 4, top), (xa + 4, top), color, 1, cv2.LINE_AA)
                cv2.line(img, (xa - 4, bot), (xa + 4, bot), color, 1, cv2.LINE_AA)
            cv2.circle(img, (xa, ya), 4, color, -1, cv2.LINE_AA)


def render_panels(title: str, xlabel: str, x_labels: Sequence[str], panels: Sequence[Panel],
                  x_values: Sequence[float] | None = None) -> np.ndarray:
    """The picture (BGR uint8): the title, the panels in a row, the legend of the first panel's
    series (every panel has the same series in the same order)."""
    n = max(1, len(panels))
    labels = [lab for lab, _, _ in panels[0].series] if panels else []
    legend_rows = math.ceil(len(labels) / 2)
    w, h = n * PANEL_W + 20, 40 + PANEL_H + 16 + 22 * legend_rows + 10
    img = np.full((h, w, 3), BG, np.uint8)
    _text(img, title, (14, 26), 0.6)
    xpos = np.asarray(x_values if x_values is not None else range(len(x_labels)), float)
    for i, p in enumerate(panels):
        _panel(img, 10 + i * PANEL_W, 40, p, xpos, x_labels, xlabel)
    col_w = w // 2
    for k, lab in enumerate(labels):
        x, y = 20 + (k % 2) * col_w, 40 + PANEL_H + 22 + 22 * (k // 2)
        color = PALETTE_BGR[k % len(PALETTE_BGR)]
        cv2.line(img, (x, y - 5), (x + 26, y - 5), color, 2, cv2.LINE_AA)
        cv2.circle(img, (x + 13, y - 5), 4, color, -1, cv2.LINE_AA)
        _text(img, lab[:90], (x + 34, y), 0.42)
    return img


def write_panels(path: str | Path, title: str, xlabel: str, x_labels: Sequence[str], panels: Sequence[Panel],
                 x_values: Sequence[float] | None = None) -> Path:
    path = Path(path)
    if not cv2.imwrite(str(path), render_panels(title, xlabel, x_labels, panels, x_values)):
        raise OSError(f"cannot write {path}")
    return path
