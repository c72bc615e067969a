"""The texture map (issue 11): what the camera saw of the floor, cell by cell, from the front
end's points projected with the pose, attitude and height the loop has."""
import numpy as np
import pytest

from groundstation.camera_model import CameraModel
from groundstation.rotations import rot_z
from groundstation.texture_map import (PLAIN, TEXTURED, UNSEEN, TextureMap, TextureMapParams, map_extent,
                                       points_in_convex)

CAM = CameraModel.pinhole_from_fov(720, 480, 120.0)
LEVEL = np.eye(3)


def grid_px(u0, u1, v0, v1, step=12.0):
    """Pixels on a regular grid over the image box u0..u1, v0..v1 (like corners spread by the grid selection)."""
    u, v = np.meshgrid(np.arange(u0, u1, step), np.arange(v0, v1, step))
    return np.column_stack([u.ravel(), v.ravel()]).astype(float)


def test_extent_is_the_mission_box_grown_and_clipped_to_the_geofence():
    assert map_extent((1.5, 4.0), [[11.5, 4.0]], 4.0) == (-2.5, 0.0, 15.5, 8.0)
    assert map_extent((1.5, 4.0), [[11.5, 4.0]], 4.0, (0.0, 0.0, 14.0, 8.0)) == (0.0, 0.0, 14.0, 8.0)


def test_points_in_convex_either_winding():
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    pts = np.array([[0.5, 0.5], [1.5, 0.5], [0.0, 0.5]])
    assert points_in_convex(sq, pts).tolist() == [True, False, True]
    assert points_in_convex(sq[::-1], pts).tolist() == [True, False, True]


def test_a_point_projects_into_the_cell_below_it_with_the_mount_and_yaw():
    m = TextureMap(TextureMapParams(), (0.0, 0.0, 4.0, 3.0))
    c = CAM.principal_point_px
    fx = CAM.K[0, 0]
    # straight down under the camera, and 0.6 m to the image's right: body -y (default mount)
    m.update(CAM, (2.1, 1.6), LEVEL, 1.0, np.array([c, c + [0.6 * fx, 0.0]]), np.zeros((0, 2)))
    assert m.hits[m.cell_of((2.1, 1.6))] == 1 and m.hits[m.cell_of((2.1, 1.0))] == 1
    assert m.hits.sum() == 2
    # yawed 90 deg left: body -y is world +x
    m2 = TextureMap(TextureMapParams(), (0.0, 0.0, 4.0, 3.0))
    m2.update(CAM, (2.1, 1.6), rot_z(np.pi / 2), 1.0, np.array([c + [0.6 * fx, 0.0]]), np.zeros((0, 2)))
    assert m2.hits[m2.cell_of((2.7, 1.6))] == 1


def test_the_footprint_is_seen_plain_after_enough_frames_without_corners():
    p = TextureMapParams()
    m = TextureMap(p, (0.0, 0.0, 8.0, 6.0))
    for k in range(p.plain_min_frames):
        assert (m.classes == PLAIN).sum() == 0             # not yet: evidence of absence takes frames
        m.update(CAM, (4.0, 3.0), LEVEL, 1.0, np.zeros((0, 2)), np.zeros((0, 2)))
    assert m.classes[m.cell_of((4.0, 3.0))] == PLAIN
    # the footprint at 1 m: ~ +-1.15 m along the nose (x), +-1.73 m across (y), minus the inset
    assert m.classes[m.cell_of((4.9, 3.0))] == PLAIN and m.classes[m.cell_of((4.0, 4.4))] == PLAIN
    assert m.classes[m.cell_of((5.4, 3.0))] == UNSEEN and m.classes[m.cell_of((4.0, 4.9))] == UNSEEN
    assert m.classes[m.cell_of((1.0, 1.0))] == UNSEEN


def test_texture_where_inliers_fall_and_not_where_rejected_corners_outnumber_them():
    m = TextureMap(TextureMapParams(), (0.0, 0.0, 8.0, 6.0))
    left = grid_px(40, 300, 40, 440)             # image left = body +y = world +y (yaw 0)
    for _ in range(12):
        m.update(CAM, (4.0, 3.0), LEVEL, 1.0, left, np.zeros((0, 2)))
    assert m.classes[m.cell_of((4.0, 3.8))] == TEXTURED
    assert m.classes[m.cell_of((4.0, 2.2))] == PLAIN
    m2 = TextureMap(TextureMapParams(), (0.0, 0.0, 8.0, 6.0))
    for _ in range(12):
        m2.update(CAM, (4.0, 3.0), LEVEL, 1.0, left[::3], left)   # RANSAC rejected most of them
    assert m2.classes[m2.cell_of((4.0, 3.8))] == PLAIN


def test_a_tilt_shifts_the_projection_like_the_odometry_does():
    from groundstation.odometry import floor_points
    m = TextureMap(TextureMapParams(), (0.0, 0.0, 8.0, 6.0))
    R = np.array([[np.cos(0.2), 0, np.sin(0.2)], [0, 1, 0], [-np.sin(0.2), 0, np.cos(0.2)]])   # pitched
    c = CAM.principal_point_px.reshape(1, 2)
    m.update(CAM, (4.0, 3.0), R, 1.0, c, np.zeros((0, 2)))
    rel, _ = floor_points(c, CAM, R, 1.0)
    assert abs(rel[0, 0]) > 0.15                                     # the tilt moves the point a lot
    assert m.hits[m.cell_of(rel[0] + (4.0, 3.0))] == 1


def test_snapshot_is_a_copy_made_only_when_classes_change():
    m = TextureMap(TextureMapParams(), (0.0, 0.0, 8.0, 6.0))
    s0 = m.snapshot()
    assert m.snapshot() is s0
    for _ in range(12):
        m.update(CAM, (4.0, 3.0), LEVEL, 1.0, np.zeros((0, 2)), np.zeros((0, 2)))
    s1 = m.snapshot()
    assert s1 is not s0 and s1.version > s0.version and (s0.classes == PLAIN).sum() == 0
    m.classes[:] = TEXTURED                       # the snapshot does not follow later changes
    assert (s1.classes == TEXTURED).sum() == 0


def test_bad_heights_and_positions_are_skipped_and_huge_extents_refused():
    m = TextureMap(TextureMapParams(), (0.0, 0.0, 8.0, 6.0))
    for h, xy in ((0.0, (4, 3)), (np.nan, (4, 3)), (1.0, (np.nan, 3.0))):
        assert m.update(CAM, xy, LEVEL, h, np.zeros((0, 2)), np.zeros((0, 2))) is False
    assert m.frames == 0
    with pytest.raises(ValueError, match="exceed"):
        TextureMap(TextureMapParams(), (0.0, 0.0, 1000.0, 1000.0))
