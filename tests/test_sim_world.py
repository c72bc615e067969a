"""Simulated world: picture and procedural floors, map_server geometry, texture strengths,
the shipped worlds' documented layout, and clean errors for bad files."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.sim.camera import SimCamera, SimCameraParams
from drivers.sim.world import TEXTURES, load_world
from groundstation.camera_model import CameraModel
from groundstation.config import ConfigError
from groundstation.vision import FeatureTracker, FrontendParams

WORLDS = Path(__file__).resolve().parent.parent / "configs" / "worlds"
CAM = CameraModel.pinhole_from_fov(720, 480, 120.0)
F = CAM.K[0, 0]
LEVEL = np.eye(3)


def write(tmp_path, text, name="w.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def bright_centroid(img, level):
    m = np.clip(img.astype(float) - level, 0, None)
    ys, xs = np.mgrid[: img.shape[0], : img.shape[1]]
    return np.array([(m * xs).sum() / m.sum(), (m * ys).sum() / m.sum()])


def mark_floor(tmp_path, marks_px, shape=(300, 500), color=False):
    """A dark picture with small bright discs at the given (u, v) pixels."""
    img = np.full(shape, 60, np.uint8)
    for u, v in marks_px:
        cv2.circle(img, (int(u * 16), int(v * 16)), 3 * 16, 255, -1, cv2.LINE_AA, 4)
    if color:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    cv2.imwrite(str(tmp_path / "floor.png"), img)


def test_picture_floor_honours_resolution_and_origin(tmp_path):
    # A mark at picture pixel (120, 80): with 1 cm/px and the lower-left corner at (-2, 1) m,
    # its centre is at x = -2 + 120.5 * 0.01, y = 1 + (300 - 80.5) * 0.01 (map_server rows).
    mark_floor(tmp_path, [(120, 80), (170, 80), (120, 50)], color=True)
    p = write(tmp_path, "floor: {image: floor.png, resolution: 0.01, origin: [-2.0, 1.0]}\n"
                        "start: [0.0, 2.0, 90.0]\n")
    w = load_world(p)
    assert w.floor_gray.shape == (300, 500) and w.floor_gray.dtype == np.uint8
    assert w.size_m == pytest.approx((5.0, 3.0)) and w.start == (0.0, 2.0, 90.0)
    xy = np.array([-2.0 + 120.5 * 0.01, 1.0 + (300 - 80.5) * 0.01])
    assert w.pixel_to_world([120, 80]) == pytest.approx(xy)
    assert w.world_to_pixel(xy) == pytest.approx([120, 80])
    # Rendered straight above that point: the mark is at the principal point; the mark 0.5 m
    # east (+x, body forward at yaw 0) is toward the image top, the one 0.3 m north (+y,
    # body left) toward the image left.
    cam = SimCamera(w, CAM, SimCameraParams(noise_sigma=0.0), seed=0)
    img = cam.render_clean(LEVEL, np.array([xy[0], xy[1], 1.0]))
    c = CAM.principal_point_px
    win = lambda img, p: img[int(p[1]) - 15:int(p[1]) + 16, int(p[0]) - 15:int(p[0]) + 16]
    assert bright_centroid(win(img, c), 60) + np.floor(c) - 15 == pytest.approx(c, abs=0.15)
    east = c + [0.0, -F * 0.5]
    assert bright_centroid(win(img, east), 60) + np.floor(east) - 15 == pytest.approx(east, abs=0.3)
    north = c + [-F * 0.3, 0.0]
    assert bright_centroid(win(img, north), 60) + np.floor(north) - 15 == pytest.approx(north, abs=0.3)


def test_procedural_patch_lands_at_its_world_coordinates(tmp_path):
    p = write(tmp_path, """
floor:
  size_m: [6.0, 4.0]
  resolution: 0.005
  origin: [10.0, -2.0]
  base: {gray: 100, texture: 0.0}
  patches:
    - {texture: plain, gray: 220, rect: [12.0, -1.0, 13.0, 0.5]}
start: [11.0, 0.0, 0.0]
""")
    w = load_world(p)
    assert w.floor_gray.shape == (800, 1200) and w.extent_m == pytest.approx((10.0, 16.0, -2.0, 2.0))
    cam = SimCamera(w, CAM, SimCameraParams(noise_sigma=0.0), seed=0)
    img = cam.render_clean(LEVEL, np.array([12.0, -1.0, 1.0])).astype(int)   # above the patch's SW corner
    cu, cv = (int(round(x)) for x in CAM.principal_point_px)
    # The patch lies east (image up) and north (image left) of the camera.
    assert img[cv - 6, cu - 6] == 220 and img[cv + 6, cu - 6] == 100
    assert img[cv - 6, cu + 6] == 100 and img[cv + 6, cu + 6] == 100
    # Its edges are where they belong: row of the south edge and column of the west edge.
    col = img[:, cu - 40]
    assert np.argmax(col[::-1] > 160) == pytest.approx(480 - cv, abs=1.5)
    row = img[cv - 40]
    assert np.argmax(row > 160) == pytest.approx(cu - 1.5 * F, abs=1.5)        # north edge, y = 0.5
    assert np.argmax(row[::-1] > 160) == pytest.approx(720 - cu, abs=1.5)


def test_procedural_floors_are_deterministic_and_seeded(tmp_path):
    text = """seed: {seed}
floor:
  size_m: [3.0, 2.0]
  resolution: 0.005
  patches:
    - {{texture: gravel, rect: [0.2, 0.2, 1.5, 1.8]}}
    - {{texture: wood, rect: [1.5, 0.2, 2.8, 1.8], angle_deg: 30}}
start: [1.0, 1.0, 0.0]
"""
    a = load_world(write(tmp_path, text.format(seed=5), "a.yaml"))
    b = load_world(write(tmp_path, text.format(seed=5), "b.yaml"))
    c = load_world(write(tmp_path, text.format(seed=6), "c.yaml"))
    assert np.array_equal(a.floor_gray, b.floor_gray)
    assert not np.array_equal(a.floor_gray, c.floor_gray)
    assert load_world(tmp_path / "a.yaml") is a                  # cached in memory
    assert not a.floor_gray.flags.writeable                      # shared, so read-only


def test_picture_cache_notices_a_changed_picture(tmp_path):
    mark_floor(tmp_path, [(100, 100)])
    p = write(tmp_path, "floor: {image: floor.png, resolution: 0.01}\nstart: [1, 1, 0]\n")
    first = load_world(p).floor_gray.copy()
    mark_floor(tmp_path, [(300, 100)])
    assert not np.array_equal(load_world(p).floor_gray, first)


def _texture_world(tmp_path):
    kinds = [k for k in TEXTURES if k not in ("plain", "picture")]
    patches = "\n".join(f"    - {{texture: {k}, rect: [{4 * i + 4}, 0, {4 * i + 8}, 3]}}" for i, k in enumerate(kinds))
    p = write(tmp_path, f"floor:\n  size_m: [{4 * len(kinds) + 4}, 3]\n  resolution: 0.005\n  patches:\n{patches}\n"
                        "start: [2, 1.5, 0]\n")
    return load_world(p), kinds


def test_texture_strengths_at_the_paper_geometry(tmp_path):
    """720x480, 120 deg, 1 m up, noise sigma 3: the corners the front end keeps."""
    w, kinds = _texture_world(tmp_path)
    cam = SimCamera(w, CAM, SimCameraParams(noise_sigma=3.0), seed=1)
    ft = FeatureTracker(FrontendParams(), CAM)       # grid selection, absolute floor 0.005
    strength = {}
    for i, k in enumerate(["plain"] + kinds):
        img = cam.render(LEVEL, np.array([4.0 * i + 2.0, 1.5, 1.0]))
        eig = cv2.cornerMinEigenVal(img, 3, ksize=3)
        pts = ft.detect(img).reshape(-1, 2)
        if k == "plain":
            assert eig.max() < 1e-3 and len(pts) == 0
            continue
        at = eig[np.rint(pts[:, 1]).astype(int), np.rint(pts[:, 0]).astype(int)]
        assert len(pts) >= 90, k
        strength[k] = float(np.median(at))
    assert 0.02 <= strength["gravel"] <= 0.1
    for k in ("brick", "wood", "tiles", "carpet"):
        assert 0.008 <= strength[k] <= strength["gravel"] / 2.5, (k, strength)


def test_texture_is_tracked_and_plain_floor_is_not(tmp_path):
    """Moving 3 cm between frames: LK + RANSAC keep most corners on brick, none on plain."""
    w, kinds = _texture_world(tmp_path)
    cam = SimCamera(w, CAM, SimCameraParams(noise_sigma=3.0), seed=2)
    x_brick = 4.0 * (kinds.index("brick") + 1) + 2.0
    for x0, lo, hi in [(x_brick, 60, 1000), (2.0, 0, 0)]:
        ft = FeatureTracker(FrontendParams(), CAM)
        ft.process(cam.render(LEVEL, np.array([x0, 1.5, 1.0])), 0.0)
        r = ft.process(cam.render(LEVEL, np.array([x0 + 0.03, 1.5, 1.0])), 1 / 30)
        assert lo <= r.n_inliers <= hi, (x0, r.n_inliers)


# ---- the shipped worlds -----------------------------------------------------------------
# (world, start, goal, a point of the straight path with no texture in view, a point with texture)
SHIPPED = [
    ("paper_plain_strip", (1.5, 4.0), (11.5, 4.0), (7.0, 4.0), (7.0, 5.0)),
    ("paper_gap", (1.5, 4.0), (11.5, 4.0), (6.2, 4.0), (6.2, 5.2)),
    ("paper_corridor", (1.5, 4.0), (11.5, 4.0), (6.5, 4.0), (6.5, 6.2)),
    ("paper_textured", (1.5, 4.0), (11.5, 4.0), None, (6.5, 4.0)),
    ("paper_bifurcation", (1.5, 4.0), (11.5, 4.0), (6.5, 4.0), (6.5, 6.0)),
    ("paper_dead_end", (1.5, 4.0), (11.5, 4.0), (9.75, 4.0), (6.0, 4.0)),
    ("test_gap_detour", (1.5, 1.8), (6.5, 1.8), (4.0, 1.8), (4.0, 2.6)),
    ("arena_home", (1.0, 3.0), (9.0, 3.0), None, (2.0, 3.0)),
    ("test_spur_detour", (1.5, 2.0), (7.5, 2.0), (5.25, 2.0), (3.0, 2.0)),
    ("test_blind_gap", (1.5, 1.7), (7.0, 1.7), (4.25, 1.7), (2.0, 1.7)),
]


def test_every_world_file_is_listed_here():
    assert sorted(p.stem for p in WORLDS.glob("*.yaml")) == sorted(s[0] for s in SHIPPED)


@pytest.mark.parametrize("name, start, goal, plain_xy, textured_xy", SHIPPED, ids=[s[0] for s in SHIPPED])
def test_shipped_world_matches_its_documented_layout(name, start, goal, plain_xy, textured_xy):
    w = load_world(WORLDS / f"{name}.yaml")
    assert w.name == name and w.resolution_m == 0.005
    assert w.start[:2] == start and w.goal_xy_m == goal
    x0, x1, y0, y1 = w.extent_m
    assert x0 < start[0] < x1 and y0 < start[1] < y1 and x0 < goal[0] < x1 and y0 < goal[1] < y1
    if name.startswith("paper_"):
        assert goal[0] - start[0] == pytest.approx(10.0) and goal[1] == start[1]
    cam = SimCamera(w, CAM, SimCameraParams(noise_sigma=3.0), seed=3)
    ft = FeatureTracker(FrontendParams(), CAM)
    n_start = len(ft.detect(cam.render(LEVEL, np.array([start[0], start[1], 1.0]))))
    assert n_start >= 60                                         # every mission starts on texture
    if plain_xy is not None:
        assert len(ft.detect(cam.render(LEVEL, np.array([*plain_xy, 1.0])))) <= 2
    assert len(ft.detect(cam.render(LEVEL, np.array([*textured_xy, 1.0])))) >= 15   # a strip at the side


# ---- bad files ----------------------------------------------------------------------------
GOOD_FLOOR = "floor: {size_m: [2, 2], resolution: 0.01}\n"


@pytest.mark.parametrize("text, match", [
    ("start: [0, 0, 0]\n", r"w.yaml: floor: missing"),
    (GOOD_FLOOR, r"w.yaml: start: missing"),
    (GOOD_FLOOR + "start: [0, 0]\n", r"w.yaml: start: expected a list of 3 numbers"),
    ("floor: {size_m: [2, 2], resolution: -1}\nstart: [0, 0, 0]\n",
     r"w.yaml: floor.resolution: expected a number in \[0.0001, 1.0\], got -1"),
    ("floor: {size_m: [2, 2], resolution: fine}\nstart: [0, 0, 0]\n", r"floor.resolution: expected a number in"),
    ("floor: {size_m: [2, 2], resolution: 0.01, colour: 3}\nstart: [0, 0, 0]\n", r"floor.colour: unknown key"),
    ("floor: {image: x.png, size_m: [2, 2], resolution: 0.01}\nstart: [0, 0, 0]\n", r"floor: expected exactly one of image"),
    ("floor: {image: nowhere.png, resolution: 0.01}\nstart: [0, 0, 0]\n", r"floor.image: cannot read picture"),
    ("floor: {size_m: [500, 2], resolution: 0.005}\nstart: [0, 0, 0]\n", r"floor.size_m: .*expected 2..30000 px"),
    ("floor:\n  size_m: [2, 2]\n  resolution: 0.01\n  patches:\n    - {texture: marble, rect: [0, 0, 1, 1]}\n"
     "start: [0, 0, 0]\n", r"floor.patches\[0\].texture: expected one of plain, gravel"),
    ("floor:\n  size_m: [2, 2]\n  resolution: 0.01\n  patches:\n    - {texture: gravel, rect: [1, 0, 0, 1]}\n"
     "start: [0, 0, 0]\n", r"floor.patches\[0\].rect: expected \[x_min, y_min, x_max, y_max\]"),
    ("floor:\n  size_m: [2, 2]\n  resolution: 0.01\n  patches:\n    - {texture: gravel}\n"
     "start: [0, 0, 0]\n", r"floor.patches\[0\]: expected exactly one shape"),
    ("floor:\n  size_m: [2, 2]\n  resolution: 0.01\n  patches:\n    - {texture: wood, polyline: [[0, 0], [1, 1]]}\n"
     "start: [0, 0, 0]\n", r"floor.patches\[0\].width_m: missing"),
    ("floor:\n  size_m: [2, 2]\n  resolution: 0.01\n  patches:\n    - {texture: picture, image: no.png, rect: [0, 0, 1, 1]}\n"
     "start: [0, 0, 0]\n", r"floor.patches\[0\].image: cannot read picture"),
    ("floor: [1, 2\n", r"w.yaml: not valid YAML"),
    ("- 1\n", r"w.yaml: top level: expected a mapping"),
])
def test_bad_world_files_are_one_clear_config_error(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match):
        load_world(write(tmp_path, text))


def test_missing_world_file(tmp_path):
    with pytest.raises(ConfigError, match="absent.yaml: file not found"):
        load_world(tmp_path / "absent.yaml")


def test_tiled_picture_patch(tmp_path):
    tile = np.zeros((20, 20), np.uint8)
    tile[:10, :10] = tile[10:, 10:] = 200
    cv2.imwrite(str(tmp_path / "tile.png"), tile)
    p = write(tmp_path, "floor:\n  size_m: [1, 1]\n  resolution: 0.01\n  base: {gray: 50, texture: 0}\n  patches:\n"
                        "    - {texture: picture, image: tile.png, scale_m: 0.02, rect: [0, 0, 1, 1]}\n"
                        "start: [0.5, 0.5, 0]\n")
    f = load_world(p).floor_gray.astype(int)
    assert f.shape == (100, 100)
    # one picture pixel = 2 cm = 2 floor pixels: the 20 px tile repeats every 40 floor pixels
    assert np.array_equal(f[:, :40], f[:, 40:80]) and np.array_equal(f[:40], f[40:80])
    assert f.max() - f.min() >= 190
