"""The planner above the field (issue 11) on hand-made texture maps: the route it takes, the aim
v_g points at, the symmetric fork broken to the left, the shortest gap crossed blind, a
dead-end spur left for the detour, and the search rate."""
import math

import numpy as np

from groundstation.planner import (BLIND_CROSSING, BLIND_CROSSING_END, STALL_REPLAN, STUCK, Planner,
                                   PlannerParams)
from groundstation.texture_map import PLAIN, TEXTURED, UNSEEN, TextureMap, TextureMapParams

RES = 0.25
CODES = {"T": TEXTURED, ".": PLAIN, "?": UNSEEN}


def make(rows: list[str], params: PlannerParams = PlannerParams()) -> tuple[Planner, TextureMap]:
    """A planner over a map drawn as text: first row north, one character a 0.25 m cell
    (T textured, . plain, ? unseen)."""
    ny, nx = len(rows), len(rows[0])
    m = TextureMap(TextureMapParams(resolution_m=RES), (0.0, 0.0, nx * RES, ny * RES))
    m.classes[:] = np.array([[CODES[ch] for ch in r] for r in reversed(rows)], np.uint8)
    m.version += 1
    return Planner(params, m), m


def xy(col: float, row_from_bottom: float) -> np.ndarray:
    """The centre of cell (column, row counted from the south edge)."""
    return (np.array([col, row_from_bottom], float) + 0.5) * RES


def fly(planner: Planner, start, goal, frames: int = 1, t0: float = 0.0, speed: float = 0.4):
    """`frames` planner steps at 30 Hz with the vehicle held at `start`; (last record, all events)."""
    events = []
    rec = None
    for k in range(frames):
        rec, ev = planner.step(t0 + k / 30.0, start, goal, 0, speed)
        events += ev
    return rec, events


def route_classes(m: TextureMap, route_xy: np.ndarray) -> np.ndarray:
    return np.array([m.classes[m.cell_of(p)] for p in route_xy[1:-1]])


def test_over_unseen_floor_the_aim_is_the_straight_line():
    p, _ = make(["?" * 40] * 20)
    start, goal = xy(2, 10), xy(37, 14)
    rec, _ = fly(p, start, goal)
    d_aim, d_goal = rec.aim_xy_m - start, goal - start
    angle = math.degrees(math.atan2(d_aim[1], d_aim[0]) - math.atan2(d_goal[1], d_goal[0]))
    assert abs(angle) < 3.0                               # string pulling: not the grid's 45 deg steps
    assert 1.2 <= np.hypot(*d_aim) <= PlannerParams().lookahead_m + 1e-9
    assert rec.replanned and np.allclose(rec.route_xy_m[-1], goal) and rec.lam is None


def test_a_plain_wall_is_passed_through_its_textured_gap():
    rows = ["T" * 30] * 12
    rows = [r[:14] + "." * 2 + r[16:] for r in rows]          # a plain wall across, columns 14-15 ...
    rows[10] = rows[10][:14] + "TT" + rows[10][16:]            # ... with a textured gap near the south edge
    p, m = make(rows)
    rec, _ = fly(p, xy(2, 3), xy(27, 3))
    assert not np.any(route_classes(m, rec.route_xy_m) == PLAIN)
    through = rec.route_xy_m[(rec.route_xy_m[:, 0] > 14 * RES) & (rec.route_xy_m[:, 0] < 16 * RES)]
    assert len(through) and np.all(np.abs(through[:, 1] - xy(0, 1)[1]) < 0.5 * RES)


def test_unseen_floor_is_optimistic_but_not_free():
    # (a) a metre of seen plain floor costs more than a 2 m detour over unseen floor
    rows = ["?" * 30] * 13
    rows = [r[:14] + "...." + r[18:] if 0 <= i <= 8 else r for i, r in enumerate(rows)]   # plain block, open north
    p, m = make(rows)
    rec, _ = fly(p, xy(2, 2), xy(27, 2))
    assert not np.any(route_classes(m, rec.route_xy_m) == PLAIN)
    # (b) but seen texture is preferred to unseen floor when the detour is short
    rows = ["?" * 30] * 8
    rows[2] = "T" * 30                                         # a textured lane one cell north of the line
    p, m = make(rows)
    rec, _ = fly(p, xy(2, 4), xy(27, 4))
    cls = route_classes(m, rec.route_xy_m)
    assert np.mean(cls == TEXTURED) > 0.7


FORK = ["....................",          # symmetric about its middle row (row 5)
        "..TTTTTTTTTTTTTTTT..",
        "..T..............T..",
        "..T..............T..",
        "..T..............T..",
        "TTT..............TTT",
        "..T..............T..",
        "..T..............T..",
        "..T..............T..",
        "..TTTTTTTTTTTTTTTT..",
        "...................."]


def test_a_symmetric_fork_is_broken_to_the_left_of_the_way_deterministically():
    p, m = make(FORK)
    east, _ = fly(p, xy(0, 5), xy(19, 5))          # flying +x: left is north
    assert np.mean(east.route_xy_m[1:-1, 1]) > 5.5 * RES
    assert not np.any(route_classes(m, east.route_xy_m) == PLAIN)
    p2, _ = make(FORK)
    west, _ = fly(p2, xy(19, 5), xy(0, 5))         # flying -x: left is south
    assert np.mean(west.route_xy_m[1:-1, 1]) < 5.5 * RES
    p3, _ = make(FORK)
    again, _ = fly(p3, xy(0, 5), xy(19, 5))
    assert np.array_equal(again.route_xy_m, east.route_xy_m)


def test_the_route_in_use_is_kept_until_another_is_clearly_cheaper():
    p, m = make(FORK)
    first, _ = fly(p, xy(0, 5), xy(19, 5))
    m.classes[9, 8] = UNSEEN                            # the north branch gets an unseen cell: a bit dearer
    m.version += 1
    rec, _ = fly(p, xy(0, 5), xy(19, 5), frames=11)
    assert np.mean(rec.route_xy_m[1:-1, 1]) > 5.5 * RES   # kept
    m.classes[9, 4:16] = PLAIN                          # now the north branch is cut: switch south
    m.version += 1
    rec, _ = fly(p, xy(0, 5), xy(19, 5), frames=11, t0=1.0)
    assert np.mean(rec.route_xy_m[1:-1, 1]) < 5.5 * RES


GAP = ["TTTTTTTT...........TTTTTTT",      # no textured way: plain across the whole floor,
       "TTTTTTTT...........TTTTTTT",      # narrowest (5 cells) between the tongues in the
       "TTTTTTTTTTTT.....TTTTTTTTT",      # third and fourth rows
       "TTTTTTTTTTTT.....TTTTTTTTT",
       "TTTTTTTT...........TTTTTTT",
       "TTTTTTTT...........TTTTTTT",
       "TTTTTTTT...........TTTTTTT"]


def test_with_no_textured_route_a_held_vehicle_crosses_by_the_shortest_gap():
    p, m = make(GAP)
    start, goal = xy(11, 3.5), xy(24, 1)                # held at the near tongue's tip
    rec, events = fly(p, start, goal, frames=40)
    assert not rec.blind and rec.lam is None            # still moving along... not stuck yet
    rec, events = fly(p, start, goal, frames=40, t0=40 / 30)   # held for more than stuck_time_s
    crossing = [e for e in events if e.startswith(BLIND_CROSSING + " ")]
    assert len(crossing) == 1 and rec.blind and rec.lam == 1.0
    assert STUCK not in events                          # no way around to try first
    # the route crosses where the gap is narrowest: through the tongues' rows
    cls = np.array([m.classes[m.cell_of(q)] for q in rec.route_xy_m[1:]])
    plain_pts = rec.route_xy_m[1:][cls == PLAIN]
    assert len(plain_pts) and np.all((plain_pts[:, 1] > 3 * RES) & (plain_pts[:, 1] < 5.5 * RES))
    length = float(crossing[0].split()[1])
    assert 5 * RES <= length <= 9 * RES
    # flown across (the vehicle passes plain cells) and over texture again: the crossing ends
    events = []
    for k, q in enumerate(np.linspace(start, xy(19, 3.5), 30)):
        rec, ev = p.step(3.0 + k / 30.0, q, goal, 0, 0.4)
        events += ev
    assert any(e.startswith(BLIND_CROSSING_END) for e in events) and not rec.blind and rec.lam is None


SPUR = ["????????????????????????????",    # a spur (row 3) ending in plain floor, unseen beyond it;
        "T.......................????",    # a way around: back to the start area, north along its
        "T.......................????",    # west edge into unseen floor, east, and down
        "T.......................????",
        "T.......................????",
        "TTTT....................????",
        "TTTTTTTTTTTT...?????????????",
        "TTTT....................????",
        "TTTT....................????",
        "............................"]


def test_held_at_a_spur_end_with_a_way_around_it_marks_the_end_and_backs_out():
    p, m = make(SPUR)
    end, goal = xy(11, 3), xy(26, 3)
    rec, _ = fly(p, end, goal)
    assert rec.aim_xy_m[0] > end[0]                      # first, straight on: the gap may end soon
    rec, events = fly(p, end, goal, frames=70, t0=1 / 30)
    assert STUCK in events and STALL_REPLAN in events and not rec.blind
    assert not any(e.startswith(BLIND_CROSSING) for e in events)
    assert len(rec.marked_xy_m) and np.all(rec.marked_xy_m[:, 0] > end[0] - 0.2)   # marked ahead
    assert rec.aim_xy_m[0] < end[0]                      # now back along the spur, toward the opening north


def test_a_search_runs_at_most_once_in_ten_frames_however_often_the_map_changes():
    p, m = make(["?" * 40] * 20)
    searched = []
    for k in range(200):
        m.classes[k % 20, 20] = PLAIN if k % 2 else UNSEEN       # the classes change every frame
        m.version += 1
        rec, _ = p.step(k / 30.0, xy(2, 10), xy(37, 10), 0, 0.4)
        searched.append(rec.replanned)
    idx = np.flatnonzero(searched)
    assert len(idx) >= 15 and np.all(np.diff(idx) >= PlannerParams().replan_min_frames)
    assert p.searches == len(idx)


def test_a_supervisor_stall_marks_the_cells_ahead_toward_the_aim():
    p, m = make(["T" * 30] * 10)
    rec, _ = fly(p, xy(5, 5), xy(25, 5))
    p.stalled(xy(5, 5), rec.aim_xy_m)
    assert len(p._marked_xy) and np.all(p._marked_xy[:, 0] > xy(5, 5)[0] - 1e-9)
    rec, events = fly(p, xy(5, 5), xy(25, 5), frames=10, t0=1.0)
    assert STALL_REPLAN in events
    assert np.all(np.abs(rec.route_xy_m[:, 1] - xy(5, 5)[1]) < 3 * RES) is np.False_   # goes round the marks
