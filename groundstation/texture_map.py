"""Texture map: a world-frame grid of what the camera has seen of the floor (issue 11).

Beyond the paper: its field reacts to the current frame and forgets. This map remembers, per
floor cell, whether trackable texture was there, learned only through the camera: each frame
the front end's inliers, the corners RANSAC rejected and the camera's footprint are projected
onto the floor plane with the pose the loop already has (motion capture or the odometry) and
the attitude and height it gives the odometry (the same rays and floor plane as
`odometry.floor_points`). Never the simulator's floor picture.

Per cell three counts accumulate: frames the cell lay inside the footprint (`seen`), inliers
that fell in it (`hits`) and rejected corners (`rejected`). Over texture the grid selection
puts ~4 corners in each of the 24 image cells (about 12 inliers per m² at 1 m, ~0.8 a frame in
a 0.25 m cell); over plain floor the absolute corner floor leaves none. Texture is sparse at
the cell's scale (a 0.25 m cell inside one brick face has no corner), so the rate is judged
over the cell and its 8 neighbours (sums H, S, R over 3 x 3):

    TEXTURED  hits >= 1, H >= textured_rate * S and H >= R
    PLAIN     seen >= plain_min_frames and not TEXTURED (evidence of absence takes frames)
    UNSEEN    otherwise (never in view, or not long enough to tell)

Measured on paper_dead_end (one flight, 0.25 m cells, against the world's patches): 2 of 898
textured cells read plain, 33 of 860 plain cells read textured, all 33 on a texture's edge.

| quantity          | here            | unit / frame                                       |
|-------------------|-----------------|----------------------------------------------------|
| cell (i, j)       | row i, column j | i along +y, j along +x; centre origin + (j+.5, i+.5) res |
| origin            | `origin_xy_m`   | {W} x, y of the lower-left corner of cell (0, 0) [m] |
| footprint         | `footprint_px`  | the image border inset FOOTPRINT_INSET_PX, projected to the floor |

Update cost is bounded by the footprint (a few hundred cells) and the ~100 points a frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from groundstation.camera_model import CameraModel
from groundstation.odometry import floor_points

UNSEEN, PLAIN, TEXTURED = 0, 1, 2
CLASS_NAMES = {UNSEEN: "unseen", PLAIN: "plain", TEXTURED: "textured"}
MAX_CELLS = 250_000          # ours: 125 x 125 m at 0.25 m; a larger extent is refused (memory, planning time)
FOOTPRINT_INSET_PX = 20.0    # ours: the image border not counted as seen (LK drops tracks leaving the image)


@dataclass(frozen=True)
class TextureMapParams:
    resolution_m: float = 0.25        # ours: cell side [m]; the footprint at 1 m spans ~14 x 9 cells
    margin_m: float = 4.0             # ours: extent = start and waypoints +- this, clipped to the geofence
    textured_rate: float = 0.1        # ours: inliers per frame in view above which a cell is textured
    plain_min_frames: int = 10        # ours: frames in view without enough inliers before a cell is plain

    @staticmethod
    def from_config(cfg: dict) -> "TextureMapParams":
        return TextureMapParams(**cfg["navigation"]["texture_map"])


@dataclass(frozen=True)
class MapSnapshot:
    """An immutable copy of the classes, made when they change (for the viewer and the log)."""
    version: int
    origin_xy_m: np.ndarray         # (2,) {W}
    resolution_m: float
    classes: np.ndarray             # (ny, nx) uint8: UNSEEN | PLAIN | TEXTURED


def map_extent(start_xy_m, waypoints_xy_m, margin_m: float, geofence_m=None) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) {W} [m]: the start and waypoints' box grown by `margin_m`, clipped to
    the geofence (xmin, ymin, xmax, ymax) when there is one (the planner never routes outside it)."""
    pts = np.vstack([np.asarray(start_xy_m, float).reshape(1, 2), np.asarray(waypoints_xy_m, float).reshape(-1, 2)])
    lo, hi = pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m
    if geofence_m is not None:
        g = np.asarray(geofence_m, float)
        lo, hi = np.maximum(lo, g[:2]), np.minimum(hi, g[2:])
        if np.any(hi <= lo):                      # start outside the fence: keep the box
            lo, hi = pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def points_in_convex(poly_xy: np.ndarray, pts_xy: np.ndarray) -> np.ndarray:
    """(N,) bool: which points lie inside the convex polygon (K, 2) (either winding)."""
    a = np.asarray(poly_xy, float)
    b = np.roll(a, -1, axis=0)
    e = b - a                                                       # (K, 2) edges
    rel = pts_xy[:, None, :] - a[None, :, :]                        # (N, K, 2)
    cross = e[None, :, 0] * rel[:, :, 1] - e[None, :, 1] * rel[:, :, 0]
    return np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1)


def _inside_convex(poly_xy: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """`points_in_convex` for grids of points x, y (same shape): a half-plane test per edge,
    all edges in one array operation (K, ...)."""
    a = poly_xy
    e = np.concatenate((a[1:], a[:1])) - a                 # edges (K, 2), as np.roll(a, -1) - a
    sh = (len(a),) + (1,) * x.ndim
    c = e[:, 0].reshape(sh) * (y - a[:, 1].reshape(sh)) - e[:, 1].reshape(sh) * (x - a[:, 0].reshape(sh))
    return (c >= 0).all(axis=0) | (c <= 0).all(axis=0)


class TextureMap:
    """The grid and its counts; `update` once per frame, `classes` and `snapshot()` to read."""

    def __init__(self, params: TextureMapParams, extent_m: tuple[float, float, float, float]):
        x0, y0, x1, y1 = extent_m
        res = params.resolution_m
        nx, ny = max(1, math.ceil((x1 - x0) / res)), max(1, math.ceil((y1 - y0) / res))
        if nx * ny > MAX_CELLS:
            raise ValueError(f"texture map: {nx} x {ny} cells at {res} m exceed {MAX_CELLS}: "
                             f"set a geofence or a coarser navigation.texture_map.resolution_m")
        self.params = params
        self.origin_xy_m = np.array([x0, y0], float)
        self.resolution_m = float(res)
        self.shape = (ny, nx)
        # counts with a border of zero cells, so the 3 x 3 sums need no padding per frame;
        # `seen`, `hits`, `rejected` are views of their inside
        self._counts_p = np.zeros((3, ny + 2, nx + 2), np.float64)     # seen, hits, rejected
        self._seen_p, self._hits_p, self._rej_p = self._counts_p
        self.seen, self.hits, self.rejected = (a[1:-1, 1:-1] for a in self._counts_p)
        self.classes = np.zeros(self.shape, np.uint8)
        jj, ii = np.meshgrid(np.arange(nx), np.arange(ny))
        self._cx, self._cy = x0 + (jj + 0.5) * res, y0 + (ii + 0.5) * res      # cell centres
        self.version = 0
        self._snapshot: MapSnapshot | None = None
        self._camera: tuple[CameraModel, np.ndarray] | None = None     # (camera, its footprint)
        self.frames = 0

    # ---- geometry ------------------------------------------------------------------------
    def cell_of(self, xy_m) -> tuple[int, int] | None:
        """(i, j) of the cell holding `xy_m`, or None outside the map."""
        x, y = np.asarray(xy_m, float).reshape(2).tolist()     # Python floats: the same floor, cheaper
        ox, oy = self.origin_xy_m.tolist()
        qx, qy = (x - ox) / self.resolution_m, (y - oy) / self.resolution_m
        if not (math.isfinite(qx) and math.isfinite(qy)):
            return None
        j, i = math.floor(qx), math.floor(qy)
        if 0 <= i < self.shape[0] and 0 <= j < self.shape[1]:
            return i, j
        return None

    def cell_center(self, i, j) -> np.ndarray:
        """{W} centre(s) of cell(s) (i, j) [m]; vectorised: returns (..., 2)."""
        return self.origin_xy_m + (np.stack([np.asarray(j, float), np.asarray(i, float)], axis=-1) + 0.5) * self.resolution_m

    @staticmethod
    def footprint_px(camera: CameraModel, inset_px: float) -> np.ndarray:
        """The image border inset by `inset_px`, as undistorted pixels: its corners (4, 2), and
        with lens distortion also the edge midpoints (8, 2) (distortion bends the edges)."""
        w, h, d = camera.width_px - 1.0, camera.height_px - 1.0, inset_px
        if not camera.has_distortion:
            return np.array([[d, d], [w - d, d], [w - d, h - d], [d, h - d]])
        raw = np.array([[d, d], [w / 2, d], [w - d, d], [w - d, h / 2], [w - d, h - d], [w / 2, h - d],
                        [d, h - d], [d, h / 2]])
        return camera.undistort_points(raw)

    def _footprint(self, camera: CameraModel) -> np.ndarray:
        """`footprint_px` of `camera`, computed once per camera."""
        if self._camera is None or self._camera[0] is not camera:
            self._camera = (camera, self.footprint_px(camera, FOOTPRINT_INSET_PX))
        return self._camera[1]

    # ---- the update ----------------------------------------------------------------------
    def update(self, camera: CameraModel, position_xy_m, R_world_from_body, height_m: float,
               inliers_px, rejected_px) -> bool:
        """Add one frame: the footprint cells are seen once more, each inlier and rejected corner
        counts in its cell. Returns whether any cell changed class."""
        if not (math.isfinite(height_m) and height_m > 0):
            return False
        c = np.asarray(position_xy_m, float).reshape(2)
        if not (math.isfinite(c[0]) and math.isfinite(c[1])):
            return False
        inl = np.asarray(inliers_px, float).reshape(-1, 2)
        rej = np.asarray(rejected_px, float).reshape(-1, 2)
        fp = self._footprint(camera)
        rel, valid = floor_points(np.concatenate((fp, inl, rej)), camera, np.asarray(R_world_from_body, float),
                                  height_m)                                          # one projection
        k = len(fp)
        if not valid[:k].all():               # a corner ray misses the floor (tilted far): skip the frame
            return False
        xy = rel + c
        self.frames += 1
        res, origin = self.resolution_m, self.origin_xy_m
        ny, nx = self.shape
        # cells whose centres lie in the footprint: test only its bounding box, which is also
        # where classes can change (grown to any point that fell in the inset border)
        every = xy[valid]
        (x_lo, y_lo), (x_hi, y_hi) = every.min(axis=0).tolist(), every.max(axis=0).tolist()
        ox, oy = origin.tolist()                 # (Python floats: the same floor of the same quotient)
        j0, i0 = max(math.floor((x_lo - ox) / res), 0), max(math.floor((y_lo - oy) / res), 0)
        j1, i1 = min(math.floor((x_hi - ox) / res), nx - 1), min(math.floor((y_hi - oy) / res), ny - 1)
        if j1 < j0 or i1 < i0:
            return False
        box = (slice(i0, i1 + 1), slice(j0, j1 + 1))
        self.seen[box] += _inside_convex(xy[:k], self._cx[box], self._cy[box])
        if len(xy) > k:                       # each inlier / rejected corner counts in its cell
            ij = np.floor((xy[k:] - origin) / res).astype(np.int64)
            ok = valid[k:] & (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
            n_inl = len(inl)
            for acc, rows in ((self._hits_p, slice(0, n_inl)), (self._rej_p, slice(n_inl, None))):
                sel = ij[rows][ok[rows]]
                if len(sel):
                    np.add.at(acc, (sel[:, 1] + 1, sel[:, 0] + 1), 1.0)
        return self._classify(i0, i1 + 1, j0, j1 + 1)

    def _classify(self, i0: int, i1: int, j0: int, j1: int) -> bool:
        """Re-class the cells [i0:i1, j0:j1] grown by one (their 3 x 3 sums changed)."""
        p = self.params
        ny, nx = self.shape
        i0, i1, j0, j1 = max(i0 - 1, 0), min(i1 + 1, ny), max(j0 - 1, 0), min(j1 + 1, nx)
        a = self._counts_p[:, i0:i1 + 2, j0:j1 + 2]      # the box and its ring (zero border outside)
        rows = a[:, :-2] + a[:, 1:-1] + a[:, 2:]           # 3 x 3 sums, separable
        s, hh, r = rows[:, :, :-2] + rows[:, :, 1:-1] + rows[:, :, 2:]
        tex = (self.hits[i0:i1, j0:j1] >= 1) & (hh >= p.textured_rate * np.maximum(s, 1)) & (hh >= r)
        new = (self.seen[i0:i1, j0:j1] >= p.plain_min_frames).view(np.uint8) * np.uint8(PLAIN)   # else UNSEEN
        new[tex] = TEXTURED
        old = self.classes[i0:i1, j0:j1]
        if not (new != old).any():
            return False
        old[...] = new
        self.version += 1
        return True

    # ---- reading -------------------------------------------------------------------------
    def snapshot(self) -> MapSnapshot:
        """The classes as of now, copied only when they changed since the last snapshot."""
        if self._snapshot is None or self._snapshot.version != self.version:
            self._snapshot = MapSnapshot(self.version, self.origin_xy_m.copy(), self.resolution_m,
                                         self.classes.copy())
        return self._snapshot

    def counts(self) -> dict[str, int]:
        """Cells per class (for summaries)."""
        return {CLASS_NAMES[k]: int(np.count_nonzero(self.classes == k)) for k in CLASS_NAMES}

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything needed to save the map with a log (numpy .npz)."""
        return {"classes": self.classes.copy(), "seen": self.seen.copy(), "hits": self.hits.copy(),
                "rejected": self.rejected.copy(), "origin_xy_m": self.origin_xy_m.copy(),
                "resolution_m": np.array(self.resolution_m)}
