"""Tests of the quadtree image Gaussians (thesis Section 4.2.2)."""

from __future__ import annotations

import numpy as np
import pytest

from hands.data.quadtree import (
    quadtree_gaussians,
    quadtree_gaussians_batch,
    quadtree_gaussians_reference,
    root_size,
)


def _cells(g):
    """Rows (x, y, sigma, depth) sorted, for set comparisons."""
    a = np.column_stack([g.centres, g.sigmas, g.depths])
    return a[np.lexsort(a.T[::-1])]


def _coverage(g, shape):
    """How many cells cover each pixel."""
    cover = np.zeros(shape, dtype=int)
    for (x, y), s in zip(g.centres, g.sigmas, strict=True):
        x0, y0, side = int(x - s + 0.5), int(y - s + 0.5), int(2 * s)  # integer pixel centres
        cover[y0 : y0 + side, x0 : x0 + side] += 1
    return cover


def _smooth_hand(rng, h=128, w=128):
    yy, xx = np.mgrid[0:h, 0:w]
    mask = ((xx - w / 2) / (w / 3)) ** 2 + ((yy - h / 2) / (h / 2.5)) ** 2 <= 1
    mask |= (np.abs(xx - w / 2 - 10) < 5) & (yy < h / 2)
    depth = 500 + 0.7 * yy + 0.4 * xx + 5 * np.sin(xx / 9.0) + rng.normal(0, 0.5, (h, w))
    return np.where(mask, depth, 0.0)


def test_aligned_constant_square_is_one_cell():
    d = np.zeros((64, 64))
    d[32:64, 0:32] = 700.0  # bottom-left quadrant
    g = quadtree_gaussians(d)
    np.testing.assert_array_equal(g.centres, [[15.5, 47.5]])  # columns 0..31, rows 32..63
    np.testing.assert_array_equal(g.sigmas, [16.0])
    np.testing.assert_array_equal(g.depths, [700.0])


def test_unaligned_constant_square_tiles_exactly():
    d = np.zeros((64, 64))
    d[10:42, 5:37] = 612.5
    g = quadtree_gaussians(d)
    cover = _coverage(g, d.shape)
    np.testing.assert_array_equal(cover, (d > 0).astype(int))
    np.testing.assert_allclose(g.depths, 612.5)
    # the largest cell fits in the square's aligned interior: rows 16..31, cols 16..31
    assert g.sigmas.max() == 8.0
    assert [16.0 + 7.5, 16.0 + 7.5] in g.centres.tolist()


def test_step_edge_forces_splits_hand_counted():
    # full 64 x 64 image, 500 mm left of column 40, 600 mm right of it
    d = np.full((64, 64), 500.0)
    d[:, 40:] = 600.0
    g = quadtree_gaussians(d, threshold_mm=20.0)
    sides, counts = np.unique(2 * g.sigmas, return_counts=True)
    # left quadrants: 2 cells of 32; right quadrants: cols 48..63 -> 2 x 2 cells of 16,
    # cols 32..47 contain the step -> 2 x 2 x 4 cells of 8
    assert dict(zip(sides.tolist(), counts.tolist(), strict=True)) == {8.0: 16, 16.0: 4, 32.0: 2}
    np.testing.assert_array_equal(_coverage(g, d.shape), 1)
    for (x, _), z in zip(g.centres, g.depths, strict=True):
        assert z == (500.0 if x < 40 else 600.0)


def test_threshold_is_strict():
    d = np.full((8, 8), 500.0)
    d[:, 4:] = 520.0  # range exactly 20 mm
    assert len(quadtree_gaussians(d, threshold_mm=20.0).sigmas) == 4
    assert len(quadtree_gaussians(d, threshold_mm=20.001).sigmas) == 1
    np.testing.assert_allclose(quadtree_gaussians(d, threshold_mm=21.0).depths, [510.0])


def test_threshold_monotonicity():
    d = _smooth_hand(np.random.default_rng(0))
    counts = [len(quadtree_gaussians(d, threshold_mm=t).sigmas) for t in (2.0, 5.0, 10.0, 20.0, 40.0, 80.0)]
    assert all(a >= b for a, b in zip(counts, counts[1:], strict=False)), counts
    assert counts[0] > counts[-1]


def test_background_dropped_and_foreground_tiled_non_power_of_two():
    rng = np.random.default_rng(1)
    d = _smooth_hand(rng, 100, 70)
    d[rng.random(d.shape) < 0.05] = 0.0
    d[3, 3] = np.nan
    g = quadtree_gaussians(d)
    assert root_size(100, 70) == 64
    cover = _coverage(g, (128, 128))
    valid = np.isfinite(d) & (d > 0)
    np.testing.assert_array_equal(cover[:100, :70], valid.astype(int))
    assert cover[100:].sum() == 0 and cover[:, 70:].sum() == 0
    # each depth is the mean of its cell
    for (x, y), s, z in zip(g.centres, g.sigmas, g.depths, strict=True):
        block = d[int(y - s + 0.5) : int(y + s + 0.5), int(x - s + 0.5) : int(x + s + 0.5)]
        assert z == pytest.approx(block.mean(), abs=1e-3)
        assert block.max() - block.min() < 20.0


def test_min_size_keeps_majority_valid_cells():
    d = np.zeros((4, 4))
    d[0, 0], d[0, 1], d[1, 0] = 500.0, 510.0, 530.0  # 3 of 4 valid, range 30 mm -> still the smallest cell
    d[2, 2] = 800.0  # 1 of 4 valid -> dropped
    g = quadtree_gaussians(d, min_size=2)
    np.testing.assert_array_equal(g.centres, [[0.5, 0.5]])  # pixels 0..1
    np.testing.assert_array_equal(g.sigmas, [1.0])
    np.testing.assert_allclose(g.depths, [(500 + 510 + 530) / 3])


@pytest.mark.parametrize("min_size", [1, 2, 4])
def test_matches_recursive_reference(min_size):
    rng = np.random.default_rng(2)
    for _ in range(25):
        h, w = rng.integers(4, 80, 2)
        d = np.round(rng.uniform(400, 600, (h, w)) / 25) * 25 * (rng.random((h, w)) < 0.85)
        if min_size > root_size(h, w):
            continue
        a = _cells(quadtree_gaussians(d, 30.0, min_size))
        b = _cells(quadtree_gaussians_reference(d, 30.0, min_size))
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, atol=1e-3)


def test_order_is_large_first():
    g = quadtree_gaussians(_smooth_hand(np.random.default_rng(3)))
    assert np.all(np.diff(g.sigmas) <= 0)


def test_empty_image_gives_no_cells():
    g = quadtree_gaussians(np.zeros((16, 16)))
    assert g.centres.shape == (0, 2) and g.sigmas.shape == (0,) and g.depths.shape == (0,)


def test_batch_matches_single_frames_and_pads():
    rng = np.random.default_rng(4)
    frames = np.stack([_smooth_hand(rng, 64, 64), np.zeros((64, 64)), _smooth_hand(rng, 64, 64)[::-1]])
    singles = [quadtree_gaussians(f) for f in frames]
    n_max = max(len(s.sigmas) for s in singles) + 3
    batch = quadtree_gaussians_batch(frames, n_max)
    assert batch.centres.shape == (3, n_max, 2) and batch.mask.shape == (3, n_max)
    for b, s in enumerate(singles):
        n = len(s.sigmas)
        assert batch.mask[b].sum() == n and batch.mask[b, :n].all()
        np.testing.assert_allclose(batch.centres[b, :n], s.centres)
        np.testing.assert_allclose(batch.sigmas[b, :n], s.sigmas)
        np.testing.assert_allclose(batch.depths[b, :n], s.depths, rtol=1e-6)
        np.testing.assert_array_equal(batch.sigmas[b, n:], 1.0)  # padded slots stay finite for 1 / sigma
        np.testing.assert_array_equal(batch.depths[b, n:], 0.0)
    np.testing.assert_array_equal(batch.n_dropped, 0)


def test_batch_drops_smallest_cells_first():
    d = np.zeros((16, 16))
    d[:8, :8] = 500.0  # one 8-px cell
    d[8:12, 8:12] = 600.0  # one 4-px cell
    d[15, 15], d[14, 14] = 700.0, 710.0  # two 1-px cells
    batch = quadtree_gaussians_batch(d[None], n_max=3)
    np.testing.assert_array_equal(batch.sigmas[0], [4.0, 2.0, 0.5])
    np.testing.assert_array_equal(batch.centres[0, 2], [14.0, 14.0])  # raster order: (14, 14) before (15, 15)
    np.testing.assert_array_equal(batch.n_dropped, [1])
    assert batch.mask.all()


def test_torch_input_and_output():
    torch = pytest.importorskip("torch")
    d = torch.zeros(2, 8, 8, dtype=torch.float64)
    d[0, :4, :4] = 500.0
    batch = quadtree_gaussians_batch(d, n_max=2).to_torch()
    assert isinstance(batch.centres, torch.Tensor) and batch.centres.dtype == torch.float32
    assert batch.mask.dtype == torch.bool
    assert batch.mask.tolist() == [[True, False], [False, False]]
    assert batch.centres[0, 0].tolist() == [1.5, 1.5]


@pytest.mark.parametrize(
    "kwargs",
    [dict(threshold_mm=0.0), dict(threshold_mm=-1.0), dict(min_size=3), dict(min_size=0), dict(min_size=32)],
)
def test_bad_arguments_raise_value_error(kwargs):
    with pytest.raises(ValueError):
        quadtree_gaussians(np.zeros((16, 16)), **kwargs)


def test_bad_shapes_raise_value_error():
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        quadtree_gaussians(np.zeros((2, 16, 16)))
    with pytest.raises(ValueError, match=r"\(B, H, W\)"):
        quadtree_gaussians_batch(np.zeros((16, 16)), n_max=4)
    with pytest.raises(ValueError, match="n_max"):
        quadtree_gaussians_batch(np.zeros((1, 16, 16)), n_max=0)
