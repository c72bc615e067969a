"""What the viewer draws of the planner (issue 11), as pure geometry: the texture map's cells
and stall marks, the route and its aim."""
import numpy as np

from groundstation.texture_map import PLAIN, TEXTURED, UNSEEN
from ui import overlays as O


def test_the_texture_map_draws_one_square_per_seen_cell_and_the_marks_above():
    cls = np.full((4, 6), UNSEEN, np.uint8)
    cls[1, 2], cls[3, 5], cls[0, 0] = TEXTURED, PLAIN, PLAIN
    verts, tris, rgb = O.texture_map_mesh(cls, (10.0, 20.0), 0.25, marked_xy_m=[[10.875, 20.125]])
    assert verts.shape == (16, 3) and tris.shape == (8, 3) and rgb.shape == (16, 3)
    assert tris.max() == 15 and tris.dtype == np.uint32
    cells = verts[:12].reshape(3, 4, 3)
    lo = cells[:, :, :2].min(axis=1)
    # the textured cell (row 1, column 2) spans x 10.5..10.75, y 20.25..20.5, drawn green
    k = int(np.flatnonzero(np.all(np.isclose(lo, [10.5, 20.25]), axis=1))[0])
    assert np.allclose(cells[k, :, :2].max(axis=0), [10.75, 20.5])
    assert tuple(rgb[4 * k]) == O.MAP_TEXTURED_RGB
    assert sum(tuple(c) == O.MAP_PLAIN_RGB for c in rgb[:12:4]) == 2
    # the marked cell: centred on its point, magenta, just above the cells, all above the floor
    assert np.allclose(verts[12:, :2].mean(axis=0), [10.875, 20.125]) and tuple(rgb[12]) == O.MAP_MARKED_RGB
    assert np.all(verts[12:, 2] > verts[:12, 2].max()) and np.all(verts[:, 2] > 0)
    # counter-clockwise from above: every triangle's normal points up
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    assert np.all(np.cross(b - a, c - a)[:, 2] > 0)
    empty = O.texture_map_mesh(np.zeros((3, 3), np.uint8), (0, 0), 0.25)
    assert all(len(x) == 0 for x in empty)


def test_the_route_turns_orange_while_crossing_blind():
    strip, rgb, aim = O.plan_geometry([[0, 0], [1, 0], [2, 1]], [1.5, 0.5], blind=False)
    assert strip.shape == (3, 3) and np.all(strip[:, 2] > 0) and rgb == O.ROUTE_RGB
    assert np.allclose(aim, [[1.5, 0.5, strip[0, 2]]])
    _, rgb, aim = O.plan_geometry(np.zeros((0, 2)), None, blind=True)
    assert rgb == O.ROUTE_BLIND_RGB and aim.shape == (0, 3)
