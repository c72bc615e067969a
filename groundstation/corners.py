"""Shi-Tomasi corners from one corner-response pass (paper Sec. V; DESIGN.md "Front end" and
"Where the 100 features land").

What `cv2.goodFeaturesToTrack` does, made cheaper for the grid: the response is computed once
for the whole frame (not once per cell), and each cell's corners are chosen from it.

| symbol (OpenCV / paper)      | name here                     | unit, frame                          |
|------------------------------|-------------------------------|--------------------------------------|
| min eigenvalue λ_min(M)      | `E` (cv2.cornerMinEigenVal)   | OpenCV's scale (block_size, ksize 3) |
| qualityLevel                 | `quality_level`               | fraction of the cell's strongest λ   |
| absolute floor               | `min_eigenvalue`              | same scale as λ_min                  |
| minDistance                  | `min_distance_px`             | px, Euclidean, within one cell       |
| maxCorners per cell          | `per_cell`                    | ceil(max_features / cells)           |
| corners                      | `points_px` (K, 1, 2) float32 | integer pixel (u, v), image frame    |

Selection per cell, exactly as `goodFeaturesToTrack` does on that cell: local maxima of the
response (3 x 3), strictly above `quality_level` x the cell's strongest response and at least the
absolute floor, the cell's 1-pixel rim excluded, taken strongest first (equal responses: the
later pixel first), a corner closer than `min_distance_px` to one already taken skipped, at most
`per_cell`. Then the strongest `max_features` of all cells. `global` selection is the same with
one cell (the frame) and `max_features` per cell: the paper's "100 strongest corners"; it gives
the very corners of one goodFeaturesToTrack call (tests/test_corners.py).

Where the grid result differs from one goodFeaturesToTrack call per cell crop (the reference
kept in tests/frontend_reference.py): a crop has no neighbours, so OpenCV reflects the crop's
edge; here the response 1 px inside a cell edge sees the true neighbouring pixels.

Why it is cheap (measured in tests/test_corners.py's terms: same corners; costs in
`groundstation bench`):
- One response pass into a buffer kept between frames, and no other full-frame pass but one
  comparison per cell: the local-maximum test (goodFeaturesToTrack's 3 x 3 dilation) and the
  sort are done only for the pixels above the threshold. goodFeaturesToTrack sorts every local
  maximum above the quality level (~20 000 on a textured floor). Whether the quality level or
  the absolute floor binds needs the frame's strongest response; the candidates at the floor's
  thresholds, the rims and the provisional thresholds bound it (a pixel off the rims that is no
  candidate is below its cell's threshold), so the maximum itself is taken only when that bound
  is above floor / quality (a very strong corner), and the candidates redone then if it binds.
- Few candidates: each cell starts from a provisional threshold, the strength reached by a few
  times the candidates that cell needed in the previous frame. A cell that runs out above it
  before it has its corners is redone at its exact threshold, so the corners are exactly those of
  the full search whatever the provisional threshold: it changes the cost, never the result.
- The per-cell work is a short Python loop over the few strongest candidates of each cell,
  inlined for the grid (a vectorised greedy over a window of candidates a cell was measured
  slower: some forty small numpy calls cost more than the loop they replace).
"""
from __future__ import annotations

import math

import cv2
import numpy as np

_EXCLUDED = {np.uint8: 255, np.uint16: 65535}
_KERNEL_3X3 = np.ones((3, 3), np.uint8)
_DEPTH_FACTOR = 2          # provisional threshold: 2x the candidates the cell needed last frame
_DEPTH_EXTRA = 4           # ... plus a few
_DECAY = 0.8               # fewer candidates than that above it: next frame a step lower
_DENSE_ABOVE = 20_000      # candidates beyond which one full-frame dilation beats 8 gathers
_TINY = np.nextafter(np.float32(0), np.float32(1))


def grid_bounds(height_px: int, width_px: int, rows: int, cols: int) -> list[tuple[int, int, int, int]]:
    """Cells (v0, v1, u0, u1), row-major, as the grid selection has always cut them."""
    us = np.linspace(0, width_px, cols + 1).round().astype(int)
    vs = np.linspace(0, height_px, rows + 1).round().astype(int)
    return [(int(vs[i]), int(vs[i + 1]), int(us[j]), int(us[j + 1])) for i in range(rows) for j in range(cols)]


def _greedy(F: list, w: int, s0: int, s1: int, k: int, min_d: float) -> tuple[list[int], int]:
    """Positions i in s0..s1 of the candidates (flat pixel indices F, strongest first, rows of
    w pixels) taken: each one not closer than min_d to one taken before, at most k. Also how
    many were looked at."""
    taken: list[int] = []
    if min_d <= 0:
        taken = list(range(s0, min(s1, s0 + k)))
        return taken, len(taken)
    d2 = min_d * min_d
    if k <= 16:                                 # few taken: compare with each of them
        tu: list = []
        tv: list = []
        for i in range(s0, s1):
            y, x = divmod(F[i], w)
            for a, b in zip(tu, tv):
                if (x - a) * (x - a) + (y - b) * (y - b) < d2:
                    break
            else:
                taken.append(i)
                if len(taken) == k:
                    return taken, i + 1 - s0
                tu.append(x)
                tv.append(y)
        return taken, s1 - s0
    buckets: dict = {}                          # many taken: buckets of min_d, as OpenCV does
    for i in range(s0, s1):
        y, x = divmod(F[i], w)
        bx, by = int(x // min_d), int(y // min_d)
        near = False
        for nb in ((bx - 1, by - 1), (bx, by - 1), (bx + 1, by - 1), (bx - 1, by), (bx, by), (bx + 1, by),
                   (bx - 1, by + 1), (bx, by + 1), (bx + 1, by + 1)):
            for a, b in buckets.get(nb, ()):
                if (x - a) * (x - a) + (y - b) * (y - b) < d2:
                    near = True
                    break
            if near:
                break
        if not near:
            taken.append(i)
            if len(taken) == k:
                return taken, i + 1 - s0
            buckets.setdefault((bx, by), []).append((x, y))
    return taken, s1 - s0


class CornerDetector:
    """Per-cell Shi-Tomasi selection on one response pass; keeps its buffers between frames.

    `detect(gray)` -> (points_px (K, 1, 2) float32, response (K,) float64), strongest first
    within each cell, at most `max_features`. Deterministic: what is carried between frames
    changes the cost, never the corners (see the module docstring).
    """

    def __init__(self, max_features: int, quality_level: float, min_distance_px: float, block_size: int,
                 min_eigenvalue: float, selection: str, grid_rows: int, grid_cols: int):
        if selection not in ("grid", "global"):
            raise ValueError(f"selection: expected grid or global, got {selection!r}")
        self.max_features = int(max_features)
        self.quality_level = float(quality_level)
        self.min_distance_px = float(min_distance_px)
        self.block_size = int(block_size)
        self.min_eigenvalue = float(min_eigenvalue)
        self.rows, self.cols = (grid_rows, grid_cols) if selection == "grid" else (1, 1)
        self._n_cells = self.rows * self.cols
        self.per_cell = max(1, math.ceil(self.max_features / self._n_cells))
        self._floor = max(np.float32(self.min_eigenvalue), _TINY)
        self._shape: tuple[int, int] | None = None
        self.redone_cells = 0                   # cells redone at their exact threshold (cost only)

    def reset(self) -> None:
        """Forget the provisional thresholds (the corners do not depend on them)."""
        if self._shape is not None:
            self._tau[:] = 0.0

    def _setup(self, h: int, w: int) -> None:
        self._shape = (h, w)
        self._cells = grid_bounds(h, w, self.rows, self.cols)
        dtype = np.uint8 if self._n_cells < 255 else np.uint16
        self._cell_id = np.full((h, w), _EXCLUDED[dtype], dtype)
        self._inner = []                        # (cell, rows, cols) of each cell without its rim
        for c, (v0, v1, u0, u1) in enumerate(self._cells):
            if v1 - v0 >= 3 and u1 - u0 >= 3:
                self._inner.append((c, slice(v0 + 1, v1 - 1), slice(u0 + 1, u1 - 1)))
                self._cell_id[v0 + 1:v1 - 1, u0 + 1:u1 - 1] = c
        self._tau = np.zeros(self._n_cells, np.float32)
        self._thr_floor = np.full(self._n_cells, np.inf, np.float32)
        self._inner_cells = np.array([c for c, _, _ in self._inner], np.intp)
        self._thr_floor[self._inner_cells] = self._floor
        self._rim = np.flatnonzero(self._cell_id.ravel() == _EXCLUDED[dtype])   # rims and tiny cells
        self._mask = np.zeros((h, w), np.uint8)     # rims and the frame's border stay 0
        self._dilated = np.empty((h, w), np.float32)
        self._eig = np.empty((h, w), np.float32)
        # The response and the mask are the same buffers every frame: their cell views too.
        self._views = [(c, self._eig[r, q], self._mask[r, q]) for c, r, q in self._inner]

    def _floor_binds(self, e_max: float) -> bool:
        """Whether quality x e_max is below the absolute floor (then it binds in every cell)."""
        return bool(np.nextafter(np.float32(self.quality_level * float(e_max)), np.float32(np.inf)) <= self._floor)

    def _thresholds(self, E: np.ndarray) -> np.ndarray:
        """Per cell: strictly above quality x the cell's strongest response, and >= the floor."""
        up = np.float32(np.inf)
        if self._floor_binds(E.max()):
            return self._thr_floor                   # usual case: the floor binds in every cell
        thr = np.full(self._n_cells, np.inf, np.float32)
        for c, (v0, v1, u0, u1) in enumerate(self._cells):
            if v1 - v0 >= 3 and u1 - u0 >= 3:
                q = np.nextafter(np.float32(self.quality_level * float(E[v0:v1, u0:u1].max())), up)
                thr[c] = max(q, self._floor)
        return thr

    def _local_maxima(self, E: np.ndarray, flat: np.ndarray, e: np.ndarray) -> np.ndarray:
        """Which pixels (flat indices, none on the frame's border) equal the 3x3 dilation of E."""
        if len(flat) > _DENSE_ABOVE:           # many: one full-frame dilation is cheaper
            return e == cv2.dilate(E, _KERNEL_3X3, dst=self._dilated).ravel().take(flat)
        Ef, w = E.ravel(), E.shape[1]
        keep = e >= Ef.take(flat - w - 1)
        for off in (-w, -w + 1, -1, 1, w - 1, w, w + 1):
            keep &= e >= Ef.take(flat + off)
        return keep

    def _candidates(self, E: np.ndarray, tau: list) -> tuple[np.ndarray, np.ndarray, list, float]:
        """Local maxima off the rims with E >= tau of their cell, by cell, strongest first (the
        later pixel first among equals, as OpenCV): flat indices (N,), responses (N,), where
        each cell's run starts (cells + 1), and the largest response off the rims that is >= tau
        of its cell (0 if none)."""
        for c, e_cell, m_cell in self._views:   # views of E (= self._eig) and of the mask
            cv2.compare(e_cell, tau[c], cv2.CMP_GE, dst=m_cell)
        nz = cv2.findNonZero(self._mask)
        if nz is None:
            return np.zeros(0, np.int64), np.zeros(0, np.float32), [0] * (self._n_cells + 1), 0.0
        uv = nz.reshape(-1, 2)[::-1]            # findNonZero is row-major: reversed, later first
        flat = uv[:, 1].astype(np.int64) * E.shape[1] + uv[:, 0]
        e = E.ravel().take(flat)
        e_top = float(e.max())
        keep = self._local_maxima(E, flat, e)
        flat, e = flat[keep], e[keep]
        cid = self._cell_id.ravel().take(flat)
        # One sort by cell, then strongest first: 0 <= response < 1 (λ_min <= the box sum of I_u^2,
        # and |I_u| <= 1 / block_size at OpenCV's scale), so cell - response orders both; stable
        # for ties.
        order = np.argsort(cid - e.astype(np.float64), kind="stable")
        cid = cid.take(order)
        starts = np.searchsorted(cid, np.arange(self._n_cells + 1)).tolist()
        return flat.take(order), e.take(order), starts, e_top

    def _cell_exact(self, c: int, E: np.ndarray, thr: float) -> tuple[list, list]:
        """Candidates of cell c alone at its exact threshold: flat indices, responses, strongest first."""
        v0, v1, u0, u1 = self._cells[c]
        nz = cv2.findNonZero(cv2.compare(E[v0 + 1:v1 - 1, u0 + 1:u1 - 1], float(thr), cv2.CMP_GE))
        if nz is None:
            return [], []
        uv = nz.reshape(-1, 2)[::-1]
        flat = (uv[:, 1].astype(np.int64) + v0 + 1) * E.shape[1] + uv[:, 0] + u0 + 1
        e = E.ravel().take(flat)
        keep = self._local_maxima(E, flat, e)
        flat, e = flat[keep], e[keep]
        order = np.argsort(-e, kind="stable")
        return flat.take(order).tolist(), e.take(order).tolist()

    def _next_tau(self, vals: list, s0: int, s1: int, n_taken: int, seen: int, tau: float, thr: float) -> float:
        """This cell's provisional threshold for the next frame."""
        if n_taken < self.per_cell:             # too few corners here: search it all next time
            return 0.0
        depth = s0 + _DEPTH_FACTOR * seen + _DEPTH_EXTRA
        if depth < s1:
            return vals[depth]
        return 0.0 if tau <= thr else _DECAY * tau

    def detect(self, gray: np.ndarray, masked_rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """`masked_rows` (optional (H,) bool): rows where no corner may be taken (the signal
        gate's interference mask); as goodFeaturesToTrack's mask, the quality level is then
        relative to the strongest response outside them. The same as `select(response(...))`."""
        return self.select(self.response(gray, masked_rows))

    def response(self, gray: np.ndarray, masked_rows: np.ndarray | None = None) -> np.ndarray:
        """The first half of `detect`: the corner response of the frame (into a buffer kept
        between frames: valid until the next call), zero in `masked_rows`. One OpenCV call, so
        another thread can compute it while this one holds the GIL (vision.py's overlap)."""
        h, w = gray.shape[:2]
        if self._shape != (h, w):
            self._setup(h, w)
        E = cv2.cornerMinEigenVal(gray, self.block_size, dst=self._eig, ksize=3)
        if masked_rows is not None and masked_rows.any():
            E[np.asarray(masked_rows, bool)] = 0.0
        return E

    def select(self, E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The second half of `detect`: the corners chosen from `response`'s result."""
        # Thresholds: the floor, unless quality x the frame's strongest response is above it. The
        # candidates at the floor's thresholds bound that response without a full-frame pass: a
        # pixel off the rims that is not one is below its cell's tau.
        thr = self._thr_floor
        tau = np.maximum(thr, self._tau)
        tau_l = tau.tolist()
        flat, e, starts, e_top = self._candidates(E, tau_l)
        bound = max(e_top, float(E.ravel().take(self._rim).max()) if len(self._rim) else 0.0,
                    float(tau.take(self._inner_cells).max()) if len(self._inner_cells) else 0.0)
        if not self._floor_binds(bound):
            thr = self._thresholds(E)
            if thr is not self._thr_floor:
                tau = np.maximum(thr, self._tau)
                tau_l = tau.tolist()
                flat, e, starts, _ = self._candidates(E, tau_l)
        return self._select_loop(E, thr.tolist(), tau_l, flat, e, starts)

    def _finish(self, f: np.ndarray, eig: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray]:
        """The corners taken, in cell order: the strongest `max_features` of them as points."""
        if len(f) == 0:
            return np.zeros((0, 1, 2), np.float32), np.zeros(0)
        if len(f) > self.max_features:          # grid: the cells' ceil share can exceed the budget
            keep = np.argsort(-eig, kind="stable")[: self.max_features]
            f, eig = f[keep], eig[keep]
        pts = np.empty((len(f), 1, 2), np.float32)
        pts[:, 0, 0] = f % w
        pts[:, 0, 1] = f // w
        return pts, eig

    def _redo(self, c: int, E: np.ndarray, thr: float) -> tuple[list, list]:
        """Cell c alone at its exact threshold (it ran out above its provisional one): the flat
        indices and responses of its corners, and its provisional threshold for the next frame."""
        self.redone_cells += 1
        cf, ce = self._cell_exact(c, E, thr)
        taken, seen = _greedy(cf, E.shape[1], 0, len(cf), self.per_cell, self.min_distance_px)
        self._tau[c] = self._next_tau(ce, 0, len(ce), len(taken), seen, thr, thr)
        return [cf[i] for i in taken], [ce[i] for i in taken]

    def _select_loop(self, E, thr_l, tau_l, flat, e, starts) -> tuple[np.ndarray, np.ndarray]:
        """The greedy cell by cell (`_greedy`; inlined for few corners a cell, the grid's case)."""
        w = E.shape[1]
        F, vals = flat.tolist(), e.tolist()
        k, md = self.per_cell, self.min_distance_px
        if k > 16 or md <= 0:
            return self._select_cells(E, thr_l, tau_l, F, vals, starts)
        d2 = md * md
        sel_f: list = []
        sel_e: list = []
        next_tau = self._tau.tolist()
        for c in range(self._n_cells):
            s0, s1 = starts[c], starts[c + 1]
            taken: list = []                         # _greedy's first branch, inlined
            seen = s1 - s0
            for i in range(s0, s1):
                y, x = divmod(F[i], w)
                for a, b in taken:
                    dx, dy = x - a, y - b
                    if dx * dx + dy * dy < d2:
                        break
                else:
                    taken.append((x, y))
                    sel_f.append(F[i])
                    sel_e.append(vals[i])
                    if len(taken) == k:
                        seen = i + 1 - s0
                        break
            n = len(taken)
            if n < k and tau_l[c] > thr_l[c]:           # ran out above the provisional one
                if n:
                    del sel_f[-n:], sel_e[-n:]
                f_c, e_c = self._redo(c, E, thr_l[c])
                next_tau[c] = float(self._tau[c])
                sel_f += f_c
                sel_e += e_c
                continue
            if n < k:                                   # `_next_tau`, inlined
                next_tau[c] = 0.0
            else:
                depth = s0 + _DEPTH_FACTOR * seen + _DEPTH_EXTRA
                next_tau[c] = vals[depth] if depth < s1 else 0.0 if tau_l[c] <= thr_l[c] else _DECAY * tau_l[c]
        self._tau[:] = next_tau
        return self._finish(np.array(sel_f, np.int64), np.array(sel_e, np.float64), w)

    def _select_cells(self, E, thr_l, tau_l, F, vals, starts) -> tuple[np.ndarray, np.ndarray]:
        """The greedy cell by cell in Python (global selection, many corners per cell)."""
        w = E.shape[1]
        k, md = self.per_cell, self.min_distance_px
        sel_f: list = []
        sel_e: list = []
        for c in range(self._n_cells):
            s0, s1 = starts[c], starts[c + 1]
            taken, seen = _greedy(F, w, s0, s1, k, md)
            if len(taken) < k and tau_l[c] > thr_l[c]:        # ran out above the provisional one
                f_c, e_c = self._redo(c, E, thr_l[c])
                sel_f += f_c
                sel_e += e_c
                continue
            self._tau[c] = self._next_tau(vals, s0, s1, len(taken), seen, tau_l[c], thr_l[c])
            sel_f += [F[i] for i in taken]
            sel_e += [vals[i] for i in taken]
        return self._finish(np.array(sel_f, np.int64), np.array(sel_e, np.float64), w)
