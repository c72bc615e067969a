"""Planner above the potential field (issue 11): a route over the texture map whose next
sub-goal is the goal the field bends. Beyond the paper, which names local minima as its limit.

The paper's steps run unchanged underneath: the planner only chooses the point v_g aims at
(`aim_xy_m`), and during a blind crossing the goal weight λ (`lam`, the paper's passive flight:
the field's pull back to the texture behind is what traps the vehicle at a texture's end).

Route: Dijkstra from the active waypoint over the map's cells (8-connected, edge = length x
mean cell cost; a diagonal also pays for the two cells it squeezes between, so it cannot slip
through a one-cell wall). Cell costs:

    TEXTURED  cost_textured (1)         seen texture: preferred
    UNSEEN    cost_unseen   (4)         optimistic, but not free
    PLAIN     cost_plain    (30)        seen, nothing to track: paid heavily
    marked    + cost_marked             where the vehicle stalled (local-minimum handling)

times (1 + tie_break_frac) right of the leg's start -> waypoint line (a symmetric fork is
broken to the left, deterministically, never by noise) and (1 - switch_margin_frac) on the
route in use (a route is kept until another is clearly cheaper). The search runs from the
goal, so the cost-to-go serves every vehicle position: a new search is needed only when the
map's classes changed, the waypoint changed or the vehicle stalled, and never within
`replan_min_frames` frames of the last one. Each frame the aim is the farthest route point
toward the farthest route point within SIGHT_M whose straight line costs no more than the
route to it (string pulling, so v_g is not bent to the grid's 45 degree steps), at most
`lookahead_m` away.

Local minima: the vehicle is *stuck* when over `stuck_time_s` it moved less than `stuck_frac`
of what v_g asked (no OPPOSED needed, unlike the supervisor's STALLED, which marks the same way
with `supervisor.stall_action: replan`). Stuck, the cells within `stall_mark_m` of the point
`stall_mark_m` ahead toward the aim are marked and the route searched again (STUCK,
STALL_REPLAN): the vehicle backs out of a dead-end spur and takes a detour when one exists.
But if the route ahead had at least `blind_min_m` of plain floor beginning within
`blind_lookahead_m`, and the new route crosses at least as much plain floor elsewhere, or costs
(without the marks) more than `detour_frac` above the route in use, or a way round was already
tried at plain floor on this leg (then plain floor within RETRY_NEAR_M on the route counts),
there is no way around worth taking: the marks are dropped and the vehicle crosses where the
route in use does (the cheapest gap) instead of walking along the edge or exploring far off. The field cannot bridge it (it pulls back to
the texture behind), so the planner says BLIND_CROSSING with the planned untextured length (to
the next seen texture or the waypoint) and flies it with λ = `blind_lam` until the vehicle is
over texture again with no plain floor ahead (BLIND_CROSSING_END, with the length crossed).

| quantity      | here              | unit / frame                                   |
|---------------|-------------------|------------------------------------------------|
| v_g aim       | `aim_xy_m`        | {W} point the goal velocity points at [m]      |
| route         | `route_xy_m`      | {W} polyline vehicle -> waypoint [m]           |
| λ override    | `lam`             | None = the navigator's own λ                   |
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from groundstation.apf import unit
from groundstation.texture_map import PLAIN, TEXTURED, MapSnapshot, TextureMap

OFF, TEXTURE = "off", "texture"
MODES = (TEXTURE, OFF)

# Events (one per decision)
BLIND_CROSSING = "BLIND_CROSSING"          # + " <length> m": no textured route, crossing plain floor
BLIND_CROSSING_END = "BLIND_CROSSING_END"  # + " <length> m crossed": over texture again
REROUTE = "REROUTE"                        # a new search turned the aim by more than REROUTE_DEG
STALL_REPLAN = "STALL_REPLAN"              # a stall: its region marked, a new search
STUCK = "STUCK"                            # no progress without plain ahead (no OPPOSED needed): marked as a stall
REROUTE_DEG = 45.0                         # ours: a search turning the aim more than this is a REROUTE
SIGHT_M, SIGHT_POINTS = 8.0, 24            # ours: how far along the route string pulling looks, in how many points
RETRY_NEAR_M = 3.0                         # ours: after a way round was tried, plain floor this near on the route counts
STUCK_SAMPLE_S = 0.1                       # ours: progress is sampled this often
AIM_STEP_M = 0.025                         # ours: the aim is recomputed when the vehicle moved this much (memo)


@dataclass(frozen=True)
class PlannerParams:
    cost_textured: float = 1.0        # ours
    cost_unseen: float = 4.0          # ours: optimistic but not free
    cost_plain: float = 30.0          # ours: a metre of plain floor costs 30 m of texture
    cost_marked: float = 60.0         # ours: added where the vehicle stalled
    tie_break_frac: float = 0.03      # ours: right of the leg's line costs this much more
    switch_margin_frac: float = 0.1   # ours: the route in use costs this much less
    lookahead_m: float = 1.5          # ours: farthest aim point along the route
    replan_min_frames: int = 10       # ours: at most one search in this many frames
    blind_min_m: float = 0.25         # ours: stuck with this much plain ahead: a blind crossing
    blind_lookahead_m: float = 0.75   # ours: how close ahead that stretch must begin
    blind_lam: float = 1.0            # ours: λ while crossing (1 = the goal velocity alone)
    stall_mark_m: float = 0.75        # ours: cells within this of the point this far ahead toward the aim are marked
    stuck_time_s: float = 2.0         # ours: window over which progress is judged
    stuck_frac: float = 0.25          # ours: moved less than this share of what v_g asked: stuck
    detour_frac: float = 0.25         # ours: stuck at plain floor, a way around is tried if it costs at most this much more

    @staticmethod
    def from_config(cfg: dict) -> "PlannerParams":
        return PlannerParams(**cfg["navigation"]["route"])


@dataclass(frozen=True)
class PlanRecord:
    """What the planner decided this frame (for the loop, the viewer and the log)."""
    route_xy_m: np.ndarray            # (K, 2) {W} vehicle -> waypoint; empty when no plan
    aim_xy_m: np.ndarray | None       # (2,) {W} the point v_g aims at; None = the waypoint itself
    lam: float | None                 # λ override (blind crossing), None = the navigator's
    blind: bool                       # a blind crossing is being flown
    blind_length_m: float             # its planned untextured length (nan when none)
    replanned: bool                   # a search ran this frame
    route_cost: float                 # cost-to-go from the vehicle (nan when no plan)
    plan_ms: float                    # the search's time this frame [ms] (0 without one)
    step_ms: float                    # the whole planner step [ms]
    map: MapSnapshot | None = None    # the texture map's classes
    marked_xy_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))   # stall-marked cells' centres
    map_ms: float = float("nan")      # the texture map's update this frame [ms]


class GridGraph:
    """The 8-connected graph of a (ny, nx) grid: edge end points, lengths, diagonal sides."""

    def __init__(self, shape: tuple[int, int], resolution_m: float):
        ny, nx = shape
        idx = np.arange(ny * nx).reshape(ny, nx)
        a, b, length, s1, s2 = [], [], [], [], []
        for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
            i0, i1 = max(0, -di), ny - max(0, di)
            j0, j1 = max(0, -dj), nx - max(0, dj)
            if i1 <= i0 or j1 <= j0:
                continue
            ea = idx[i0:i1, j0:j1].ravel()
            eb = idx[i0 + di:i1 + di, j0 + dj:j1 + dj].ravel()
            a.append(ea)
            b.append(eb)
            diag = di != 0 and dj != 0
            length.append(np.full(len(ea), resolution_m * (math.sqrt(2.0) if diag else 1.0)))
            # the two cells a diagonal squeezes between (for a straight edge: its own ends)
            s1.append(idx[i0 + di:i1 + di, j0:j1].ravel() if diag else ea)
            s2.append(idx[i0:i1, j0 + dj:j1 + dj].ravel() if diag else eb)
        self.n = ny * nx
        self.a, self.b = np.concatenate(a), np.concatenate(b)
        self.length = np.concatenate(length)
        self.s1, self.s2 = np.concatenate(s1), np.concatenate(s2)
        # The CSR layout `csr_matrix((w, (a, b)))` gives depends only on (a, b): learnt once, with
        # each edge's number as its value, so a search only permutes its weights into it
        # (no COO -> CSR conversion per search; the same matrix, entry for entry)
        g = csr_matrix((np.arange(1.0, len(self.a) + 1.0), (self.a, self.b)), shape=(self.n, self.n))
        self._csr_order = g.data.astype(np.int64) - 1
        self._csr_indices, self._csr_indptr = g.indices, g.indptr

    def cost_to_go(self, cell_cost: np.ndarray, goal: int) -> tuple[np.ndarray, np.ndarray]:
        """(cost-to-go (N,), predecessor toward the goal (N,)) by Dijkstra from `goal`."""
        c = cell_cost.ravel()
        w = self.length * 0.25 * (c[self.a] + c[self.b] + c[self.s1] + c[self.s2])
        g = csr_matrix((w[self._csr_order], self._csr_indices.copy(), self._csr_indptr.copy()),
                       shape=(self.n, self.n))
        dist, pred = dijkstra(g, directed=False, indices=goal, return_predecessors=True)
        return dist, pred


class Planner:
    """Route and aim over a `TextureMap`; `step` once per navigation frame."""

    def __init__(self, params: PlannerParams, tmap: TextureMap):
        self.params = params
        self.map = tmap
        self.graph = GridGraph(tmap.shape, tmap.resolution_m)
        self.marked = np.zeros(tmap.shape, bool)
        self._marked_xy = np.zeros((0, 2))
        self._dist: np.ndarray | None = None
        self._pred: np.ndarray | None = None
        self._cost: np.ndarray | None = None
        self._goal_cell: int | None = None
        self._waypoint_index: int | None = None
        self._leg_start: np.ndarray | None = None
        self._planned_version = -1
        self._frames_since = 10 ** 9
        self._stall_pending = False
        self._route_cells: np.ndarray = np.zeros(0, np.int64)
        self._last_aim_dir: np.ndarray | None = None
        self.blind = False
        self._blind_length = math.nan
        self._blind_from: np.ndarray | None = None
        self._blind_flown = 0.0
        self._last_xy: np.ndarray | None = None
        self._crossed_plain = False
        self._progress: deque = deque()           # (t_s, x, y, asked speed) over stuck_time_s
        self._memo_field = None
        self._memo: dict = {}
        self._cell_max = np.array([tmap.shape[1] - 1, tmap.shape[0] - 1])[:, None, None]   # largest j, i
        self._bad_memo: tuple | None = None                            # (cells, map version, marks, bad)
        self._tie_break: tuple[tuple, np.ndarray] | None = None        # (leg key, cost factor)
        self._seg_memo: tuple[np.ndarray, np.ndarray] | None = None   # (route points, lengths between them)
        self._sight_memo: dict[int, np.ndarray] = {}                  # candidates -> the SIGHT_POINTS picked
        self._stuck_now = False
        self._plain_stucks = 0                     # ways round tried at plain floor this leg
        self.searches = 0

    # ---- inputs ----------------------------------------------------------------------------
    def stalled(self, xy_m, aim_xy_m=None) -> None:
        """The supervisor saw a stall at `xy_m`: mark the cells the vehicle was trying to enter
        (a disc ahead toward the aim) and search again at the next allowed frame."""
        self._mark(xy_m, aim_xy_m)
        self._stall_pending = True
        self._progress.clear()

    def _mark(self, xy_m, aim_xy_m=None) -> None:
        p, m = self.params, self.map
        xy = np.asarray(xy_m, float).reshape(2)
        aim = np.asarray(aim_xy_m, float).reshape(2) if aim_xy_m is not None else None
        ahead = unit(aim - xy) if aim is not None else np.zeros(2)
        centre = xy + p.stall_mark_m * ahead
        ii, jj = np.indices(m.shape)
        cc = m.cell_center(ii, jj)
        disc = np.hypot(cc[..., 0] - centre[0], cc[..., 1] - centre[1]) <= p.stall_mark_m
        self.marked = self.marked | disc
        self._marked_xy = m.cell_center(*np.nonzero(self.marked))

    def _stuck(self, t_s: float, xy: np.ndarray, speed_mps: float) -> bool:
        """Whether the vehicle moved less than stuck_frac of what v_g asked over stuck_time_s."""
        p, w = self.params, self._progress
        if w and t_s - w[-1][0] < STUCK_SAMPLE_S:          # one sample a tenth of a second is plenty
            return self._stuck_now
        w.append((t_s, xy[0], xy[1], speed_mps))
        while w and w[0][0] < t_s - p.stuck_time_s:
            w.popleft()
        if not w or t_s - w[0][0] < 0.95 * p.stuck_time_s:
            self._stuck_now = False
            return False
        pts = np.array([(q[1], q[2]) for q in w])
        moved = float(np.max(np.hypot(*(pts - pts[0]).T)))
        asked = float(np.mean([q[3] for q in w])) * p.stuck_time_s
        self._stuck_now = moved < p.stuck_frac * asked
        return self._stuck_now

    # ---- costs -----------------------------------------------------------------------------
    def cell_costs(self, marks: bool = True) -> np.ndarray:
        """The cost of every cell (ny, nx) as the next search will use it (`marks`: with the
        stall marks' extra cost)."""
        p, m = self.params, self.map
        cls = m.classes
        cost = np.where(cls == TEXTURED, p.cost_textured, np.where(cls == PLAIN, p.cost_plain, p.cost_unseen))
        if marks:
            cost = cost + self.marked * p.cost_marked
        if self._leg_start is not None and self._goal_cell is not None and p.tie_break_frac > 0:
            cost = cost * self._tie_break_factor()
        if len(self._route_cells) and p.switch_margin_frac > 0:
            flat = cost.reshape(-1)
            flat[self._route_cells] *= 1.0 - p.switch_margin_frac
        return cost

    def _tie_break_factor(self) -> np.ndarray:
        """(ny, nx): 1 + tie_break_frac right of the leg's start -> waypoint line, else 1; kept
        for the leg (it changes only with the leg's start or goal cell)."""
        key = (self._leg_start.tobytes(), self._goal_cell)
        if self._tie_break is None or self._tie_break[0] != key:
            m = self.map
            g = m.cell_center(*np.unravel_index(self._goal_cell, m.shape))
            d = g - self._leg_start
            ii, jj = np.indices(m.shape)
            cc = m.cell_center(ii, jj) - self._leg_start
            right = d[0] * cc[..., 1] - d[1] * cc[..., 0] < 0
            self._tie_break = (key, np.where(right, 1.0 + self.params.tie_break_frac, 1.0))
        return self._tie_break[1]

    def _search(self) -> float:
        """A new cost-to-go field; returns its time [ms]."""
        t0 = time.perf_counter()
        self._cost = self.cell_costs()
        self._dist, self._pred = self.graph.cost_to_go(self._cost, self._goal_cell)
        self._planned_version = self.map.version
        self._frames_since = 0
        self._stall_pending = False
        self.searches += 1
        return (time.perf_counter() - t0) * 1e3

    # ---- route and aim ---------------------------------------------------------------------
    def _route(self, start: int) -> np.ndarray:
        pred, goal = self._pred, self._goal_cell
        out = [start]
        k = start
        while k != goal and len(out) <= self.graph.n:
            k = int(pred[k])
            if k < 0:
                return np.zeros(0, np.int64)
            out.append(k)
        return np.array(out, np.int64)

    def _line_cost(self, xy: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Cost of the straight segments xy -> each target (K,), sampled at res / 2."""
        m = self.map
        res = m.resolution_m
        dv = (targets - xy).T                                              # (2, K)
        d = np.hypot(dv[0], dv[1])
        n = np.maximum(1, np.ceil(d / (res / 2.0)).astype(int))
        nmax = int(n.max())
        t = (np.arange(nmax) + 0.5)[None, :] / n[:, None]                 # (K, nmax) in (0, 1)
        # the sample points' cells, x and y stacked (2, K, nmax): the same values as on points
        # (K, nmax, 2), in fewer array operations
        ij = np.floor((xy[:, None, None] + t * dv[:, :, None] - m.origin_xy_m[:, None, None]) / res).astype(int)
        np.clip(ij, 0, self._cell_max, out=ij)
        flat = ij[1] * m.shape[1]
        flat += ij[0]
        c = self._cost.reshape(-1).take(flat)
        c[t >= 1.0] = 0.0
        return np.sum(c, axis=1) * (d / n)

    def _segments(self, xy: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """`np.hypot(*np.diff(np.vstack([xy, pts]), axis=0).T)`: the length into each route point
        from the one before (the first from xy); those between route points are kept per route."""
        memo = self._seg_memo
        if memo is None or memo[0] is not pts:
            memo = self._seg_memo = (pts, np.hypot(*np.diff(pts, axis=0).T))
        return np.concatenate(((np.hypot(pts[0, 0] - xy[0], pts[0, 1] - xy[1]),), memo[1]))

    def _aim(self, xy: np.ndarray, cells: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """The point v_g aims at: toward the farthest route point within SIGHT_M whose straight
        line costs no more than the route to it (string pulling), at most lookahead_m away."""
        p = self.params
        arc = np.cumsum(self._segments(xy, pts))
        # route points 1.. within sight (arc does not decrease: they are the first ones)
        m = int(np.count_nonzero(arc <= SIGHT_M))
        if m <= 1:
            return pts[min(1, len(pts) - 1)]
        cand = self._sight_memo.get(m)
        if cand is None:
            cand = np.arange(1, m)
            if len(cand) > SIGHT_POINTS:
                cand = cand[np.linspace(0, len(cand) - 1, SIGHT_POINTS).round().astype(int)]
            self._sight_memo[m] = cand
        route_cost = self._dist[cells[0]] - self._dist[cells[cand]]
        start_cost = self._cost.reshape(-1)[cells[0]] * self.map.resolution_m
        ok = np.flatnonzero(self._line_cost(xy, pts[cand]) <= route_cost * 1.1 + start_cost)
        target = pts[cand[ok[-1]]] if len(ok) else pts[cand[0]]
        d = float(np.hypot(target[0] - xy[0], target[1] - xy[1]))
        return target if d <= p.lookahead_m else xy + (target - xy) * (p.lookahead_m / d)

    def _blind_run(self, cells: np.ndarray, pts: np.ndarray, xy: np.ndarray,
                   within_m: float | None = None) -> tuple[float, float]:
        """(plain length, untextured length) [m] of the stretch of plain or marked cells that
        begins within `within_m` (default blind_lookahead_m) ahead, up to the next textured
        unmarked cell; (0, 0) if none."""
        within = self.params.blind_lookahead_m if within_m is None else within_m
        bad = self._bad(cells)
        if not bad.any():                       # all textured and unmarked (the usual case)
            return 0.0, 0.0
        seg = self._segments(xy, pts)                                    # into each route point
        s = np.cumsum(seg)
        first = np.flatnonzero(bad & (s - seg <= within))
        if not len(first):
            return 0.0, 0.0
        k0 = int(first[0])
        cls = self.map.classes.reshape(-1)[cells]
        rest = np.flatnonzero((cls[k0:] == TEXTURED) & ~bad[k0:])
        k1 = k0 + int(rest[0]) if len(rest) else len(cells)
        own = np.append(seg[1:], self.map.resolution_m)                  # each point's share onward
        span = own[k0:k1]
        return float(np.sum(span[bad[k0:k1]])), float(np.sum(span))

    def _route_from(self, xy: np.ndarray, wp: np.ndarray, here):
        """(route cells, their points with the waypoint last, aim) from the vehicle's cell, or None.
        Memoised until the next search or mark: per cell the route, per AIM_STEP_M of position the aim."""
        if self._dist is None or here is None:
            return None
        field = (self.searches, len(self._marked_xy), tuple(wp))
        if self._memo_field != field:
            self._memo_field, self._memo = field, {}
        start = here[0] * self.map.shape[1] + here[1]
        key = (start, round(float(xy[0]) / AIM_STEP_M), round(float(xy[1]) / AIM_STEP_M))
        hit = self._memo.get(key)
        if hit is not None:
            return hit
        route = self._memo.get(start)
        if route is None:
            cells = self._route(start)
            pts = self.map.cell_center(*np.unravel_index(cells, self.map.shape)) if len(cells) else None
            if pts is not None:
                pts[-1] = wp
            route = self._memo[start] = (cells, pts)
        cells, pts = route
        if not len(cells):
            return None
        out = self._memo[key] = (cells, pts, self._aim(xy, cells, pts))
        return out

    def _path_cost(self, pts: np.ndarray, xy: np.ndarray) -> float:
        """Cost of the polyline xy -> pts without the stall marks (each segment: its length x the
        mean of its end cells' costs)."""
        m = self.map
        unmarked = self.cell_costs(marks=False)
        poly = np.vstack([xy, pts])
        ij = np.clip(np.floor((poly - m.origin_xy_m) / m.resolution_m).astype(int), 0, [m.shape[1] - 1, m.shape[0] - 1])
        c = unmarked[ij[:, 1], ij[:, 0]]
        return float(np.sum(np.hypot(*np.diff(poly, axis=0).T) * 0.5 * (c[1:] + c[:-1])))

    def _bad(self, cells: np.ndarray) -> np.ndarray:
        """Which route cells are plain or marked; kept while the route, the map's classes and
        the marks are the same (the route in use is asked every frame). Do not modify."""
        memo = self._bad_memo
        if memo is None or memo[0] is not cells or memo[1] != self.map.version or memo[2] is not self.marked:
            bad = (self.map.classes.reshape(-1)[cells] == PLAIN) | self.marked.reshape(-1)[cells]
            memo = self._bad_memo = (cells, self.map.version, self.marked, bad)
        return memo[3]

    def _any_plain(self, cells: np.ndarray) -> bool:
        return bool(np.any(self._bad(cells)))

    def _plain_length(self, cells: np.ndarray, pts: np.ndarray, xy: np.ndarray) -> float:
        """Metres of plain or marked cells along the whole route (beyond the vehicle's own cell)."""
        own = np.append(self._segments(xy, pts)[1:], self.map.resolution_m)
        bad = self._bad(cells).copy()
        bad[0] = False
        return float(np.sum(own[bad]))

    # ---- the step --------------------------------------------------------------------------
    def step(self, t_s: float, xy_m, waypoint_xy_m, waypoint_index: int,
             speed_mps: float) -> tuple[PlanRecord, tuple[str, ...]]:
        """One navigation frame at time `t_s` [s] and the controller's position `xy_m` toward the
        active waypoint; `speed_mps` is the speed v_g asks for (progress is judged against it)."""
        t0 = time.perf_counter()
        p, m = self.params, self.map
        xy = np.asarray(xy_m, float).reshape(2)
        wp = np.asarray(waypoint_xy_m, float).reshape(2)
        events: list[str] = []
        self._frames_since += 1
        if self.blind and self._last_xy is not None:
            self._blind_flown += float(np.hypot(*(xy - self._last_xy)))
        self._last_xy = xy

        if waypoint_index != self._waypoint_index:                 # a new leg
            self._waypoint_index = waypoint_index
            self._leg_start = xy.copy()
            gc = m.cell_of(wp)
            if gc is None:                                           # waypoint off the map: aim at it
                ij = np.clip(np.floor((wp - m.origin_xy_m) / m.resolution_m).astype(int), 0,
                             [m.shape[1] - 1, m.shape[0] - 1])
                gc = (int(ij[1]), int(ij[0]))
            self._goal_cell = gc[0] * m.shape[1] + gc[1]
            self._route_cells = np.zeros(0, np.int64)
            self._dist = None
            self._frames_since = 10 ** 9                             # search now
            self._progress.clear()
            self._plain_stucks = 0
        due = self._dist is None or self._stall_pending or m.version != self._planned_version
        replanned = False
        t_plan = 0.0
        if due and self._frames_since >= p.replan_min_frames:
            if self._stall_pending:
                events.append(STALL_REPLAN)
            t_plan += self._search()
            replanned = True

        here = m.cell_of(xy)
        route = self._route_from(xy, wp, here)
        if route is not None:
            cells, pts, aim = route
            stuck = self._stuck(t_s, xy, speed_mps)
            plain_len, run_len = self._blind_run(cells, pts, xy)
            on = m.classes[here]
            if self.blind:
                self._crossed_plain |= bool(on == PLAIN)
                if on == TEXTURED and plain_len == 0.0 and (self._crossed_plain or not self._any_plain(cells)):
                    events.append(f"{BLIND_CROSSING_END} {self._blind_flown:.2f} m crossed")
                    self.blind, self._blind_length = False, math.nan
                    self._progress.clear()
                    self._plain_stucks = 0
            elif stuck and self._frames_since >= p.replan_min_frames:
                # Held. With plain floor ahead (or, once a way round was tried at plain floor on
                # this leg, anywhere on the next RETRY_NEAR_M of the route) and no way round worth
                # taking, cross it blind where the route in use does (the cheapest gap) instead of
                # walking along the edge or exploring far off. Otherwise mark where the vehicle
                # could not go and search again.
                tried = self._plain_stucks > 0
                at_plain = plain_len >= p.blind_min_m or (
                    tried and self._blind_run(cells, pts, xy, RETRY_NEAR_M)[0] >= p.blind_min_m)
                if at_plain and tried:
                    _, run_len = self._blind_run(cells, pts, xy, RETRY_NEAR_M)
                before = (self.marked.copy(), self._marked_xy, self._dist, self._pred, self._cost)
                self._mark(xy, aim)
                t_plan += self._search()
                replanned = True
                around = self._route_from(xy, wp, here)
                if at_plain and (tried or around is None
                                 or self._plain_length(around[0], around[1], xy) >= p.blind_min_m
                                 or self._path_cost(around[1], xy) > (1 + p.detour_frac) * self._path_cost(pts, xy)):
                    self.marked, self._marked_xy, self._dist, self._pred, self._cost = before
                    self.blind, self._blind_length, self._blind_flown = True, run_len, 0.0
                    self._crossed_plain = bool(on == PLAIN)
                    events.append(f"{BLIND_CROSSING} {run_len:.2f} m")
                else:
                    events += [STUCK, STALL_REPLAN]
                    self._plain_stucks += at_plain
                    if around is not None:
                        cells, pts, aim = around
                self._progress.clear()
            route_xy = np.concatenate((xy.reshape(1, 2), pts))          # np.vstack([xy, pts])
            cost = float(self._dist[cells[0]])
            self._route_cells = cells
        else:
            route_xy, aim, cost = np.zeros((0, 2)), None, math.nan
        aim_dir = unit((aim if aim is not None else wp) - xy)
        if (replanned and self._last_aim_dir is not None and aim_dir.any()
                and float(aim_dir @ self._last_aim_dir) < math.cos(math.radians(REROUTE_DEG))):
            events.append(REROUTE)
        if aim_dir.any():
            self._last_aim_dir = aim_dir
        rec = PlanRecord(route_xy_m=route_xy, aim_xy_m=aim, lam=p.blind_lam if self.blind else None,
                         blind=self.blind, blind_length_m=self._blind_length, replanned=replanned,
                         route_cost=cost, plan_ms=t_plan, step_ms=(time.perf_counter() - t0) * 1e3,
                         map=m.snapshot(), marked_xy_m=self._marked_xy)
        return rec, tuple(events)

    def idle_record(self) -> PlanRecord:
        """A record without a step (not flying): the map only."""
        return PlanRecord(route_xy_m=np.zeros((0, 2)), aim_xy_m=None, lam=None, blind=self.blind,
                          blind_length_m=self._blind_length, replanned=False, route_cost=math.nan,
                          plan_ms=0.0, step_ms=0.0, map=self.map.snapshot(), marked_xy_m=self._marked_xy)
