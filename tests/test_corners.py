"""Corner selection from one response pass: the same corners goodFeaturesToTrack picks."""
from dataclasses import replace

import cv2
import numpy as np
import pytest

from drivers.synthetic import synthetic_sequence, textured_floor
from frontend_reference import reference_detect
from groundstation.corners import CornerDetector, grid_bounds
from groundstation.vision import FrontendParams

FLOOR = textured_floor(700, 1000, seed=5)


def detector(p: FrontendParams) -> CornerDetector:
    return CornerDetector(p.max_features, p.quality_level, p.min_distance_px, p.block_size, p.min_eigenvalue,
                          p.selection, p.grid_rows, p.grid_cols)


def images():
    """Real-pixel test images: textures, fresh noise, and plateaus (equal responses)."""
    rng = np.random.default_rng(1)
    yield "texture", FLOOR[100:580, 100:820].copy()
    yield "synthetic frame", next(iter(synthetic_sequence(1)))[1]
    yield "noise", np.clip(128 + rng.normal(0, 20, (480, 720)), 0, 255).astype(np.uint8)
    checker = ((np.indices((480, 720)) // 24).sum(axis=0) % 2 * 160 + 40).astype(np.uint8)
    yield "checkerboard (ties)", checker
    yield "coarse steps (ties)", (FLOOR[:480, :720] // 64 * 64).astype(np.uint8)


def flat_cell_edges(img: np.ndarray, rows: int, cols: int, band_px: int = 4) -> np.ndarray:
    """The image with a grey band along every cell edge, so a crop's reflected edge and the
    true neighbours give the same response there (the one place the two selections differ)."""
    out = img.copy()
    for v0, v1, u0, u1 in grid_bounds(*img.shape, rows, cols):
        for v in (v0, v1):
            out[max(0, v - band_px):v + band_px, :] = 128
        for u in (u0, u1):
            out[:, max(0, u - band_px):u + band_px] = 128
    return out


@pytest.mark.parametrize("name,img", list(images()))
def test_global_selection_is_goodfeaturestotrack(name, img):
    # The paper's selection, floor off: the very corners of one goodFeaturesToTrack call, in its order.
    p = replace(FrontendParams(), selection="global", min_eigenvalue=0.0)
    ours, eig = detector(p).detect(img)
    ref = cv2.goodFeaturesToTrack(img, p.max_features, p.quality_level, p.min_distance_px, blockSize=p.block_size)
    assert len(ours) > 20
    assert np.array_equal(ours, ref)
    assert np.all(np.diff(eig) <= 0)                         # strongest first


@pytest.mark.parametrize("rows,cols", [(4, 6), (5, 7), (16, 20)])     # 24 cells, uneven cells, > 255 cells
@pytest.mark.parametrize("name,img", list(images())[:3])
def test_grid_selection_matches_one_call_per_cell(name, img, rows, cols):
    img = flat_cell_edges(img, rows, cols)
    p = replace(FrontendParams(), grid_rows=rows, grid_cols=cols)
    ours, _ = detector(p).detect(img)
    assert np.array_equal(ours, reference_detect(img, p))
    assert len(ours) >= 60


def test_quality_level_relative_to_each_cell_when_it_binds():
    # A very strong corner makes quality x max exceed the absolute floor in its cell only.
    img = flat_cell_edges(FLOOR[100:580, 100:820] // 4 + 96, 4, 6)
    img[40:60, 40:60] = 0
    img[40:60, 60:80] = 255
    p = replace(FrontendParams(), quality_level=0.2)
    e = cv2.cornerMinEigenVal(img, 3, ksize=3)
    assert p.quality_level * e[:120, :120].max() > p.min_eigenvalue > p.quality_level * e[:120, 120:240].max()
    ours, _ = detector(p).detect(img)
    assert np.array_equal(ours, reference_detect(img, p))


def test_what_carries_over_between_frames_never_changes_the_corners():
    # Provisional thresholds from the previous frame only make the search cheaper. Switching
    # between a strong and a weak floor forces cells to be redone at their exact threshold.
    p = FrontendParams()
    carried = detector(p)
    frames = [g for _, g in synthetic_sequence(12)]
    frames += [(g // 3 + 85).astype(np.uint8) for g in frames[:6]] + frames[6:9]
    for g in frames:
        a, ea = carried.detect(g)
        b, eb = detector(p).detect(g)
        assert np.array_equal(a, b) and np.array_equal(ea, eb)
    assert carried.redone_cells > 0


def test_tiny_cells_and_blank_frames_are_handled():
    p = replace(FrontendParams(), grid_rows=64, grid_cols=64)
    pts, _ = detector(p).detect(FLOOR[:80, :100].copy())     # cells of 1-2 px: no rim, no corner
    assert len(pts) == 0
    pts, _ = detector(FrontendParams()).detect(np.full((480, 720), 128, np.uint8))
    assert len(pts) == 0


def test_min_distance_within_each_cell_and_budget():
    p = FrontendParams()
    pts, _ = detector(p).detect(FLOOR[100:580, 100:820].copy())
    pts = pts.reshape(-1, 2)
    assert len(pts) == p.max_features
    cells = grid_bounds(480, 720, p.grid_rows, p.grid_cols)
    for v0, v1, u0, u1 in cells:
        inside = pts[(pts[:, 0] >= u0) & (pts[:, 0] < u1) & (pts[:, 1] >= v0) & (pts[:, 1] < v1)]
        assert len(inside) <= 5
        if len(inside) < 2:
            continue
        d = np.linalg.norm(inside[:, None] - inside[None], axis=2) + np.eye(len(inside)) * 1e9
        assert d.min() >= p.min_distance_px



def test_masked_rows_get_no_corner_and_the_rest_match_a_masked_goodfeaturestotrack():
    """The signal gate's row mask: no corner in the hit rows; elsewhere the global selection is
    what goodFeaturesToTrack gives with the same mask (quality relative to the unmasked part)."""
    import cv2
    from groundstation.corners import CornerDetector
    rng = np.random.default_rng(3)
    gray = cv2.GaussianBlur(rng.integers(0, 255, (480, 720), dtype=np.uint8), (5, 5), 1.5)
    rows = np.zeros(480, bool)
    rows[100:220] = True
    det = CornerDetector(100, 0.01, 10.0, 3, 0.0, "global", 4, 6)
    pts, _ = det.detect(gray, rows)
    assert len(pts) > 50 and not rows[pts[:, 0, 1].astype(int)].any()
    mask = np.where(rows, 0, 255).astype(np.uint8)[:, None].repeat(720, axis=1)
    ref = cv2.goodFeaturesToTrack(gray, 100, 0.01, 10.0, mask=mask, blockSize=3)
    ours = {tuple(p) for p in pts.reshape(-1, 2).astype(int)}
    theirs = {tuple(p) for p in ref.reshape(-1, 2).astype(int)}
    assert len(ours & theirs) >= 0.9 * len(theirs)


def test_a_strong_corner_among_frames_where_the_floor_binds_gives_the_same_corners():
    # Where the floor binds everywhere the frame's strongest response is bounded from the
    # candidates, not looked up; a very strong corner must still make the quality level bind in
    # its cell, whatever the provisional thresholds carried over from the frames before.
    base = flat_cell_edges(FLOOR[100:580, 100:820] // 4 + 96, 4, 6)
    strong = base.copy()
    strong[40:60, 40:60] = 255                                  # four strong corners: one short of a cell's five
    p = replace(FrontendParams(), quality_level=0.2)
    assert p.quality_level * cv2.cornerMinEigenVal(base, 3, ksize=3).max() < p.min_eigenvalue
    cell = [tuple(q) for q in reference_detect(strong, p).reshape(-1, 2).astype(int) if q[0] < 120 and q[1] < 120]
    assert len(cell) == 4                                       # the quality level left only those
    carried = detector(p)
    for g in (base, base, strong, base, strong, strong, base):
        a, ea = carried.detect(g)
        b, eb = detector(p).detect(g)
        assert np.array_equal(a, reference_detect(g, p))
        assert np.array_equal(a, b) and np.array_equal(ea, eb)
