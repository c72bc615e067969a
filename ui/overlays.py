"""What the viewer draws, as pure functions: arrays and colours in, arrays and colours out.

The paper's Fig. 5 and the arena, without a viewer: charge colours and the charge map (Fig. 5b),
zones and field arrows (Fig. 5c), the r and r+s circles and the θ̂_cs neutral segment, the
floor quad and arena bounds, the flown path (`Track`) split into runs by tracking state. Units
in names (`_px` image pixels, `_m` world metres, `_img` image frame). Nothing here calls Rerun:
`ui/rerun_logger.py` logs what these return, so the geometry is testable on its own.

| drawn                      | function                         | paper / DESIGN.md        |
|----------------------------|----------------------------------|--------------------------|
| p_i coloured by q_i        | charge_colors                    | Fig. 5a                  |
| q at each cell             | charge_map                       | Fig. 5b, apf.charges     |
| goal- / feature-friendly   | zones_from_field                 | Fig. 5c, DESIGN step 9   |
| F_j direction              | field_arrows                     | Fig. 5c, apf.field_map   |
| r, r + s                   | circle_strip                     | Sec. IV (r, s)           |
| θ̂_cs neutral segment       | segment_strip                    | Sec. IV (θ_cs)           |
| texture map cells          | texture_map_mesh                 | beyond the paper (issue 11) |
| planner route and aim      | plan_geometry                    | beyond the paper (issue 11) |
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from groundstation import apf

# ---- colours (RGB unless named RGBA) ------------------------------------------------------
NEUTRAL_RGB = np.array([70, 150, 255], np.uint8)       # q = 0: the feature does not pull
ATTRACT_LOW_RGB = np.array([255, 235, 60], np.float64)  # q -> 0+
ATTRACT_HIGH_RGB = np.array([255, 40, 20], np.float64)  # q = 1
OUTLIER_RGB = (150, 150, 150)
GOAL_RGB, FEATURE_RGB, CMD_RGB = (60, 220, 90), (255, 120, 30), (255, 255, 255)
TRACKED_RGB, LOST_RGB, ESTIMATE_RGB = (60, 220, 90), (255, 50, 50), (255, 80, 200)
WAYPOINT_DONE_RGB, WAYPOINT_NEXT_RGB, WAYPOINT_LATER_RGB = (140, 140, 140), (255, 220, 0), (255, 255, 255)
CIRCLE_RGBA = ((255, 255, 255, 160), (255, 255, 255, 110))   # r, r + s
SEGMENT_RGBA = (120, 180, 255, 200)
BODY_RGB = (230, 230, 230)
ARENA_OUTLINE_RGB = (180, 180, 180)

# texture map cells (see-through over the floor picture: Rerun 0.41 ignores a vertex colour's
# alpha, a mesh's albedo_factor alpha is honoured), the route, its aim
MAP_TEXTURED_RGB, MAP_PLAIN_RGB, MAP_MARKED_RGB = (60, 220, 90), (235, 60, 50), (230, 60, 230)
MAP_ALPHA = 0.45
ROUTE_RGB, ROUTE_BLIND_RGB, AIM_RGB = (80, 200, 255), (255, 150, 0), (255, 230, 0)
MAP_Z_M, ROUTE_Z_M = 0.01, 0.03     # drawn just above the floor (z = 0), the route above the cells

ZONE_NONE, ZONE_GOAL, ZONE_FEATURE = 0, 1, 2
ZONE_COLORS = {ZONE_GOAL: (40, 200, 80, 255), ZONE_FEATURE: (240, 120, 30, 255)}

FIELD_ARROW_CELL_FRAC = 0.8     # a field arrow spans this share of its cell: neighbours never touch
ARENA_MARGIN_M = 1.0            # around the waypoints when there is no floor picture


# ---- the camera image (pixels, image frame) -----------------------------------------------
def charge_colors(q) -> np.ndarray:
    """RGB (N, 3) uint8 for charges q (N,): neutral (q = 0) blue, attractive yellow -> red by q."""
    q = np.clip(np.asarray(q, np.float64).reshape(-1), 0.0, 1.0)
    rgb = ATTRACT_LOW_RGB + (ATTRACT_HIGH_RGB - ATTRACT_LOW_RGB) * q[:, None]
    out = np.rint(rgb).astype(np.uint8)
    out[q <= 0.0] = NEUTRAL_RGB
    return out


_NEUTRAL_PACKED = (int(NEUTRAL_RGB[0]) << 24) | (int(NEUTRAL_RGB[1]) << 16) | (int(NEUTRAL_RGB[2]) << 8) | 255


def charge_colors_packed(q) -> np.ndarray:
    """`pack_rgba(charge_colors(q))`, (N,) uint32, without the (N, 3) intermediates: the
    viewer's per-frame feature colours."""
    q = np.clip(np.asarray(q, np.float64).reshape(-1), 0.0, 1.0)
    out = np.full(len(q), 255, np.uint32)
    for channel, shift in ((0, 24), (1, 16), (2, 8)):
        lo, hi = ATTRACT_LOW_RGB[channel], ATTRACT_HIGH_RGB[channel]
        if lo == hi:                    # red: 255 along the whole ramp
            out |= np.uint32(int(lo) << shift)
        else:
            out |= np.rint(lo + (hi - lo) * q).astype(np.uint32) << np.uint32(shift)
    out[q <= 0.0] = _NEUTRAL_PACKED
    return out


def charge_map(width_px: int, height_px: int, cols: int, rows: int, goal_dir_img, center_px,
               theta_cs_hat: float) -> np.ndarray:
    """(rows, cols) float32: the charge q a feature would get at each cell centre (Fig. 5b)."""
    grid = apf.image_grid(width_px, height_px, cols, rows)
    return apf.charges(grid, goal_dir_img, center_px, theta_cs_hat).reshape(rows, cols).astype(np.float32)


def zones_from_field(field_img: np.ndarray, goal_dir_img) -> np.ndarray:
    """Class per cell (M,) uint8: goal-friendly where <F, v_g> > 0, feature-friendly where < 0,
    none where the force or the goal is zero (DESIGN.md step 9)."""
    dots = np.asarray(field_img, np.float64).reshape(-1, 2) @ np.asarray(goal_dir_img, np.float64).reshape(2)
    z = np.full(dots.shape, ZONE_NONE, np.uint8)
    z[dots > 1e-12] = ZONE_GOAL
    z[dots < -1e-12] = ZONE_FEATURE
    return z


def field_arrow_length_px(width_px: int, height_px: int, cols: int, rows: int) -> float:
    """Drawn length of every field arrow [px]: a share of the smaller side of a grid cell."""
    return FIELD_ARROW_CELL_FRAC * min(width_px / cols, height_px / rows)


def field_arrows(field_img: np.ndarray, length_px: float) -> np.ndarray:
    """Directions of the field (M, 2) drawn at a fixed length; zero force draws nothing."""
    f = np.asarray(field_img, np.float64).reshape(-1, 2)
    n = np.hypot(f[:, 0], f[:, 1])
    return np.where(n[:, None] > 1e-12, f / np.maximum(n, 1e-12)[:, None] * length_px, 0.0)


def circle_strip(center_px, radius_px: float, n: int = 72) -> np.ndarray:
    """Closed circle (n + 1, 2) of `radius_px` around `center_px`."""
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    c = np.asarray(center_px, np.float64).reshape(2)
    return np.column_stack([c[0] + radius_px * np.cos(a), c[1] + radius_px * np.sin(a)])


def segment_strip(center_px, goal_dir_img, theta_cs_hat: float, radius_px: float, n: int = 32) -> np.ndarray:
    """Closed outline (K, 2) of the neutral circular segment: features with θ_i > θ_cs, i.e.
    within θ̂_cs / 2 of -v_g, get q = 0. Empty when there is no goal or no segment."""
    g = apf.unit(goal_dir_img)
    if not g.any() or theta_cs_hat <= 0.0:
        return np.zeros((0, 2))
    c = np.asarray(center_px, np.float64).reshape(2)
    back = math.atan2(-g[1], -g[0])
    half = min(theta_cs_hat, 2.0 * np.pi) / 2.0
    a = np.linspace(back - half, back + half, n)
    arc = np.column_stack([c[0] + radius_px * np.cos(a), c[1] + radius_px * np.sin(a)])
    return np.vstack([c, arc, c])


def goal_turned(goal_dir_img, last_goal_dir_img, min_angle_rad: float) -> bool:
    """Whether the goal direction moved enough to redraw what depends on it alone (the charge
    map, the segment): no goal drawn yet, a goal appearing or vanishing, or a turn of at least
    `min_angle_rad`."""
    g, last = np.asarray(goal_dir_img, float), last_goal_dir_img
    if last is None or (not g.any()) != (not last.any()):
        return True
    if not g.any():
        return False
    cos = float(g @ last) / max(float(np.hypot(*g) * np.hypot(*last)), 1e-12)
    return cos < math.cos(min_angle_rad)


def pack_rgba(rgb) -> np.ndarray:
    """(N, 3|4) uint8 -> (N,) uint32 0xRRGGBBAA, Rerun's native colour (skips its conversion)."""
    c = np.asarray(rgb, np.uint32).reshape(-1, np.shape(rgb)[-1])
    a = c[:, 3] if c.shape[1] == 4 else np.full(len(c), 255, np.uint32)
    return (c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | a


# ---- the arena (world frame {W}, metres) ----------------------------------------------------
def floor_quad(floor_image: np.ndarray, resolution_m: float, origin_m, max_px: int):
    """(vertices (4, 3), triangles, texcoords, RGB texture) of the floor picture in {W}.

    ROS map_server convention: row 0 is north (+y), `origin_m` is the world x, y of the
    lower-left pixel's corner. Texture coordinates: (0, 0) is the top-left texel."""
    img = np.asarray(floor_image)
    h, w = img.shape[:2]
    x0, y0 = float(origin_m[0]), float(origin_m[1])
    x1, y1 = x0 + w * resolution_m, y0 + h * resolution_m
    scale = min(1.0, max_px / max(h, w))
    if scale < 1.0:
        img = cv2.resize(img, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    if img.ndim == 2:
        rgb = np.repeat(img[:, :, None], 3, axis=2)
    else:
        rgb = cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2RGB)   # OpenCV pictures are BGR
    verts = np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])
    tex = np.array([[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]])
    tris = np.array([[0, 1, 2], [0, 2, 3]], np.uint32)
    return verts, tris, tex, np.ascontiguousarray(rgb.astype(np.uint8))


def arena_bounds(floor_image=None, floor_resolution_m=None, floor_origin_m=None, waypoints_xy_m=None):
    """(lo (2,), hi (2,)) of the floor picture in {W}, else of the origin and the waypoints with
    a 1 m margin [m]."""
    if floor_image is not None and floor_resolution_m:
        h, w = np.asarray(floor_image).shape[:2]
        o = np.zeros(2) if floor_origin_m is None else np.asarray(floor_origin_m, float)[:2]
        return o, o + np.array([w, h]) * float(floor_resolution_m)
    pts = np.zeros((1, 2))
    if waypoints_xy_m is not None and len(waypoints_xy_m):
        pts = np.vstack([pts, np.asarray(waypoints_xy_m, float).reshape(-1, 2)])
    return pts.min(axis=0) - ARENA_MARGIN_M, pts.max(axis=0) + ARENA_MARGIN_M


def arena_outline(lo_xy_m, hi_xy_m) -> np.ndarray:
    """Closed rectangle (5, 3) on the floor (z = 0) from lo to hi [m]."""
    lo, hi = lo_xy_m, hi_xy_m
    return np.array([[lo[0], lo[1], 0], [hi[0], lo[1], 0], [hi[0], hi[1], 0], [lo[0], hi[1], 0], [lo[0], lo[1], 0]])


def waypoint_colors(n: int, next_index: int) -> list[tuple[int, int, int]]:
    """One colour per waypoint: reached grey, the one flown to yellow, the later ones white."""
    return [WAYPOINT_DONE_RGB if k < next_index else WAYPOINT_NEXT_RGB if k == next_index else WAYPOINT_LATER_RGB
            for k in range(n)]


class Track:
    """A thinned 3D path with a flag per point (visual tracking held). A point is added after
    moving `min_step_m` or when the flag changes; past `cap` points every other point is
    dropped, keeping the points where the flag changes."""

    def __init__(self, min_step_m: float, cap: int):
        self.min_step_m, self.cap = min_step_m, cap
        self.pts = np.zeros((0, 3))
        self.flags = np.zeros(0, bool)
        self._last: tuple | None = None        # the last point and flag, as floats (the common reject is cheap)

    def add(self, pos, flag: bool = True) -> bool:
        x, y, z = (float(v) for v in np.asarray(pos, float).reshape(3))
        if self._last is not None and flag == self._last[3] and math.dist((x, y, z), self._last[:3]) < self.min_step_m:
            return False
        self._last = (x, y, z, flag)
        pos = np.array([x, y, z])
        self.pts = np.vstack([self.pts, pos])
        self.flags = np.append(self.flags, flag)
        if len(self.pts) > self.cap:
            keep = np.zeros(len(self.pts), bool)
            keep[::2] = True
            keep[-1] = True
            keep[1:] |= self.flags[1:] != self.flags[:-1]
            if keep.sum() > self.cap:          # the flag flickers: thin regardless
                keep[:] = False
                keep[::2] = True
                keep[-1] = True
            self.pts, self.flags = self.pts[keep], self.flags[keep]
        return True

    def runs(self) -> list[tuple[np.ndarray, bool]]:
        """(strip, flag) per run of equal flags; each strip ends where the next one starts."""
        if len(self.pts) < 2:
            return []
        cuts = [0, *(np.flatnonzero(self.flags[1:] != self.flags[:-1]) + 1), len(self.pts)]
        out = []
        for a, b in zip(cuts[:-1], cuts[1:]):
            strip = self.pts[a:min(b + 1, len(self.pts))]
            if len(strip) >= 2:
                out.append((strip, bool(self.flags[a])))
        return out


def trajectory_strips(flown: Track, estimated: Track) -> tuple[list, list, list]:
    """(strips, colours, radii [m]) of the flown path, green where visual tracking held and red
    where it was lost, then the estimate (pink, thinner) when it is not the truth (simulation)."""
    strips, colors, radii = [], [], []
    for strip, tracked in flown.runs():
        strips.append(strip)
        colors.append(TRACKED_RGB if tracked else LOST_RGB)
        radii.append(0.02)
    for strip, _ in estimated.runs():
        strips.append(strip)
        colors.append(ESTIMATE_RGB)
        radii.append(0.008)
    return strips, colors, radii


# ---- the planner (world frame {W}, metres) -----------------------------------------------------
def _quads(lo_xy: np.ndarray, size_m: float, z_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (4K, 3) and triangles (2K, 3) of K axis-aligned squares with lower-left corners
    `lo_xy` (K, 2), counter-clockwise seen from above."""
    k = len(lo_xy)
    corners = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]) * size_m
    xy = (lo_xy[:, None, :] + corners[None, :, :]).reshape(-1, 2)
    verts = np.column_stack([xy, np.full(len(xy), z_m)])
    base = (np.arange(k, dtype=np.uint32) * 4)[:, None]
    tris = np.concatenate([base + np.array([0, 1, 2], np.uint32), base + np.array([0, 2, 3], np.uint32)], axis=1)
    return verts, tris.reshape(-1, 3)


def texture_map_mesh(classes: np.ndarray, origin_xy_m, resolution_m: float, marked_xy_m=None):
    """(vertices (V, 3), triangles (T, 3), RGB colours (V, 3) uint8) of the texture map: one
    square per seen cell (textured green, plain red; unseen cells are not drawn), and the
    stall-marked cells (magenta) just above them; drawn with MAP_ALPHA. Empty when nothing is seen."""
    from groundstation.texture_map import PLAIN, TEXTURED
    cls = np.asarray(classes)
    o = np.asarray(origin_xy_m, float).reshape(2)
    ii, jj = np.nonzero((cls == TEXTURED) | (cls == PLAIN))
    lo = o + np.column_stack([jj, ii]) * resolution_m
    rgba = np.where((cls[ii, jj] == TEXTURED)[:, None], MAP_TEXTURED_RGB, MAP_PLAIN_RGB).astype(np.uint8)
    verts, tris = _quads(lo, resolution_m, MAP_Z_M)
    colors = np.repeat(rgba, 4, axis=0)
    m = np.zeros((0, 2)) if marked_xy_m is None else np.asarray(marked_xy_m, float).reshape(-1, 2)
    if len(m):
        mv, mt = _quads(m - resolution_m / 2, resolution_m, MAP_Z_M + 0.002)
        tris = np.vstack([tris, mt + len(verts)])
        verts = np.vstack([verts, mv])
        colors = np.vstack([colors, np.tile(np.array(MAP_MARKED_RGB, np.uint8), (len(mv), 1))])
    return verts, tris.astype(np.uint32), colors


def plan_geometry(route_xy_m, aim_xy_m, blind: bool):
    """(route strip (K, 3), its colour, aim point (1, 3) or (0, 3)) of the planner's route from
    the vehicle to the waypoint; orange while it crosses plain floor blind."""
    r = np.asarray(route_xy_m, float).reshape(-1, 2)
    strip = np.column_stack([r, np.full(len(r), ROUTE_Z_M)])
    aim = np.zeros((0, 3)) if aim_xy_m is None else np.array([[float(aim_xy_m[0]), float(aim_xy_m[1]), ROUTE_Z_M]])
    return strip, (ROUTE_BLIND_RGB if blind else ROUTE_RGB), aim
