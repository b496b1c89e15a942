"""Quadtree Gaussian representation of a depth image (thesis Section 4.2.2).

The depth image is summarised by ``N_i`` pairs of a 2D image Gaussian and a depth value
``{(g_{mu_i, sigma_i}(x), z_i)}``: the image is recursively divided into quadrants until the depth range inside
each region is below a threshold ``c`` (``c = 20 mm`` in all experiments of the thesis); ``mu_i`` is the centre of
the region, ``sigma_i`` half its side length and ``z_i`` its mean depth. These are the image Gaussians of the
dissimilarity term ``E_dissim`` (Eq. 4.4 - 4.6).

Conventions and rules (decided here, the thesis does not spell them out):

* **Pixels.** Integer pixel centres, as everywhere in the project (:mod:`hands.models.camera`,
  :mod:`hands.render.raycast`): pixel ``(row j, column i)`` has its centre at ``(x, y) = (i, j)`` and covers
  ``[i - 0.5, i + 0.5) x [j - 0.5, j + 0.5)``. A cell covering columns ``x0 .. x0+s-1`` and rows
  ``y0 .. y0+s-1`` has centre ``(x0 + (s-1)/2, y0 + (s-1)/2)`` px (a single pixel: its own centre) and
  ``sigma = s/2`` px. Centres are ``(x, y)`` = ``(column, row)``.
* **Valid pixels.** A pixel is valid when its depth is finite and ``> 0``; ``0`` (or NaN) is background.
* **Split rule.** A cell is a leaf when it is *homogeneous*: all of its pixels are valid and
  ``max - min < threshold_mm`` (strictly below). Cells that mix foreground and background are split
  ("split while mixed": the background's depth differs from the hand by far more than ``c``), empty cells are
  dropped. A cell of the smallest allowed side ``min_size`` cannot be split: it is kept when at least half of
  its pixels are valid (its depth is the mean of the valid ones) and dropped otherwise. With ``min_size = 1``
  the kept cells therefore tile the foreground exactly.
* **Image size.** Images of any size are padded with background on the bottom/right to a grid of square root
  cells of side ``S = 2**floor(log2(min(H, W)))`` (one root for a ``128 x 128`` crop; ``2 x 3`` roots of 256 px
  for ``480 x 640``). Every root is a quadtree of its own.
* **Precision.** Depths are reduced in float32 (exact min / max of the float32 depths; mean depths to ~1e-4 mm).
* **Order.** Cells are returned large first (decreasing side), then by frame, row and column of the cell.

The implementation is vectorised: one min / max / count / sum pyramid for the whole batch (each level is a
2 x 2 reduction of the one below), and a cell is emitted when it is a leaf and its parent is not
(homogeneity is inherited by children, so "the parent was split" implies "every ancestor was split").
:func:`quadtree_gaussians_reference` is the plain recursive version used as the oracle in the tests and as the
baseline of ``benchmarks/bench_quadtree.py``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

THRESHOLD_MM = 20.0  # thesis Section 4.2.2: c = 20 mm for all experiments


class ImageGaussians(NamedTuple):
    """Image Gaussians of one depth frame (thesis Section 4.2.2).

    Attributes:
        centres: ``(N, 2)`` float64, cell centres ``mu_i`` as ``(x, y)`` pixels.
        sigmas: ``(N,)`` float64, ``sigma_i`` = half the cell side, pixels.
        depths: ``(N,)`` float64, ``z_i`` = mean depth of the valid pixels of the cell, millimetres.
    """

    centres: np.ndarray
    sigmas: np.ndarray
    depths: np.ndarray


class ImageGaussiansBatch(NamedTuple):
    """Image Gaussians of a batch, padded to a fixed count ``N_max`` (for the batched loss).

    Attributes:
        centres: ``(B, N_max, 2)`` float32, ``(x, y)`` pixels; ``0`` in padded slots.
        sigmas: ``(B, N_max)`` float32, pixels; ``1`` in padded slots (so that ``1 / sigma`` stays finite).
        depths: ``(B, N_max)`` float32, millimetres; ``0`` in padded slots.
        mask: ``(B, N_max)`` bool, True for real Gaussians.
        n_dropped: ``(B,)`` int64, number of cells of each frame that did not fit into ``N_max``.
    """

    centres: Any
    sigmas: Any
    depths: Any
    mask: Any
    n_dropped: Any

    def to_torch(self, device: Any = None) -> ImageGaussiansBatch:
        """The same batch as torch tensors (float32 / bool / int64) on ``device``."""
        import torch

        return ImageGaussiansBatch(*(torch.as_tensor(np.asarray(a), device=device) for a in self))


def _as_numpy(depth: Any) -> np.ndarray:
    if hasattr(depth, "detach"):  # a torch tensor
        depth = depth.detach().cpu().numpy()
    return np.asarray(depth, dtype=np.float64)


def _check_args(threshold_mm: float, min_size: int) -> None:
    if not threshold_mm > 0:
        raise ValueError(f"threshold_mm must be > 0, got {threshold_mm}")
    if int(min_size) != min_size or min_size < 1 or (int(min_size) & (int(min_size) - 1)) != 0:
        raise ValueError(f"min_size must be a power of two >= 1, got {min_size}")


def root_size(height: int, width: int) -> int:
    """Side ``S`` of the root cells: the largest power of two ``<= min(height, width)``.

    Args:
        height: image height, pixels (``>= 1``).
        width: image width, pixels (``>= 1``).

    Returns:
        ``S`` in pixels; the image is padded to ``(ceil(H / S) * S, ceil(W / S) * S)``.
    """
    if height < 1 or width < 1:
        raise ValueError(f"image must be at least 1 x 1, got {height} x {width}")
    return 1 << (int(min(height, width)).bit_length() - 1)


def _pad(depth: np.ndarray, size: int) -> np.ndarray:
    """Pad ``(B, H, W)`` with zeros (background) to multiples of ``size``."""
    b, h, w = depth.shape
    hp, wp = -(-h // size) * size, -(-w // size) * size
    if (hp, wp) == (h, w):
        return depth
    out = np.zeros((b, hp, wp), dtype=depth.dtype)
    out[:, :h, :w] = depth
    return out


def _pool(a: np.ndarray, op: Any) -> np.ndarray:
    """2 x 2 reduction of the last two axes with the binary ufunc ``op`` (rows first, then columns)."""
    rows = op(a[..., 0::2, :], a[..., 1::2, :])
    return op(rows[..., 0::2], rows[..., 1::2])


def _quadtree_cells(
    depth: np.ndarray, threshold_mm: float, min_size: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Emitted cells of a batch ``(B, H, W)``: frame index, x0, y0, side (all int64) and mean depth, large first."""
    b, h, w = depth.shape
    s_root = root_size(h, w)
    if min_size > s_root:
        raise ValueError(f"min_size {min_size} exceeds the root cell side {s_root} of a {h} x {w} image")
    d = _pad(depth, s_root)
    d32 = d.astype(np.float32)
    valid = (d32 > 0) & (d32 < np.inf)  # False for NaN, 0, negative and inf
    # float32 pyramids (depths are far below 2**24 mm, so min / max are exact and sums are accurate to
    # ~1e-7 relative). Level 0 = single pixels. mm stacks [min, -max] so that one min-pool gives both;
    # cs stacks [count, sum].
    mm = np.empty((2, *d.shape), dtype=np.float32)
    cs = np.empty((2, *d.shape), dtype=np.float32)
    np.copyto(cs[0], valid)
    np.copyto(cs[1], np.where(valid, d32, np.float32(0.0)))
    mm.fill(np.inf)
    np.copyto(mm[0], d32, where=valid)
    np.negative(d32, out=mm[1], where=valid)
    levels = []  # (side, mm, cs) from side 1 up to s_root
    side = 1
    while True:
        levels.append((side, mm, cs))
        if side == s_root:
            break
        mm, cs = _pool(mm, np.minimum), _pool(cs, np.add)
        side *= 2

    # Emission masks of all levels (from the root down to min_size) are written into one flat buffer, level
    # after level, so that a single nonzero finds every cell; flat indices are decoded into (frame, row, col).
    levels = [lv for lv in reversed(levels) if lv[0] >= min_size]
    sizes = np.array([lv[2][0].size for lv in levels], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    emit_all = np.empty(offsets[-1], dtype=bool)
    mean_all = np.empty(offsets[-1], dtype=np.float32)
    parent_leaf = None
    with np.errstate(invalid="ignore", divide="ignore"):  # empty cells: 0 / 0, never emitted
        for k, (side, mm, cs) in enumerate(levels):
            count, total = cs[0], cs[1]
            leaf = (count == side * side) & (-mm[1] - mm[0] < threshold_mm)  # homogeneous (Section 4.2.2)
            if side == min_size:
                leaf |= count >= 0.5 * side * side  # smallest cell: kept when at least half valid
            emit = leaf
            if parent_leaf is not None:
                bb, ny, nx = leaf.shape
                emit = leaf.reshape(bb, ny // 2, 2, nx // 2, 2) & ~parent_leaf[:, :, None, :, None]
            emit_all[offsets[k] : offsets[k + 1]] = emit.reshape(-1)
            np.divide(total, count, out=mean_all[offsets[k] : offsets[k + 1]].reshape(count.shape))
            parent_leaf = leaf
    idx = np.flatnonzero(emit_all)
    lvl = np.searchsorted(offsets, idx, side="right") - 1
    side_of = np.array([lv[0] for lv in levels], dtype=np.int64)
    nx_of = np.array([lv[2].shape[3] for lv in levels], dtype=np.int64)
    ny_of = np.array([lv[2].shape[2] for lv in levels], dtype=np.int64)
    local = idx - offsets[lvl]
    nx, ny = nx_of[lvl], ny_of[lvl]
    sides = side_of[lvl]
    xs, ys, frames = (local % nx) * sides, (local // nx % ny) * sides, local // (nx * ny)
    zs = mean_all[idx].astype(np.float64)
    if b > 1:
        order = np.argsort(frames, kind="stable")  # keeps large-first, raster order inside each frame
        frames, xs, ys, sides, zs = frames[order], xs[order], ys[order], sides[order], zs[order]
    return frames, xs, ys, sides, zs


def quadtree_gaussians(depth_mm: Any, threshold_mm: float = THRESHOLD_MM, min_size: int = 1) -> ImageGaussians:
    """Quadtree image Gaussians of one depth image (thesis Section 4.2.2).

    Args:
        depth_mm: ``(H, W)`` depth image, millimetres; ``0`` / NaN / negative = background. numpy or torch.
        threshold_mm: split threshold ``c`` on the depth range (max - min) inside a cell, millimetres.
        min_size: smallest cell side, pixels (a power of two).

    Returns:
        :class:`ImageGaussians` ``(centres (N, 2) px (x, y), sigmas (N,) px, depths (N,) mm)``, large cells first.

    Example:
        >>> d = np.zeros((8, 8)); d[:4, 4:] = 500.0
        >>> g = quadtree_gaussians(d)
        >>> g.centres.tolist(), g.sigmas.tolist(), g.depths.tolist()
        ([[5.5, 1.5]], [2.0], [500.0])
    """
    _check_args(threshold_mm, min_size)
    depth = _as_numpy(depth_mm)
    if depth.ndim != 2:
        raise ValueError(f"depth_mm must have shape (H, W), got {depth.shape}")
    _, xs, ys, sides, zs = _quadtree_cells(depth[None], threshold_mm, min_size)
    half = sides / 2.0
    return ImageGaussians(np.stack([xs + half - 0.5, ys + half - 0.5], axis=1), half, zs)


def quadtree_gaussians_batch(
    depth_mm: Any, n_max: int, threshold_mm: float = THRESHOLD_MM, min_size: int = 1
) -> ImageGaussiansBatch:
    """Quadtree image Gaussians of a batch, padded to ``n_max`` per frame with a validity mask.

    Frames with more than ``n_max`` cells drop the excess **smallest cells first** (the cells are ordered large
    first, so the ``n_max`` largest are kept; among equal sides the ones later in raster order go first). The
    number of dropped cells is reported in ``n_dropped``.

    Args:
        depth_mm: ``(B, H, W)`` depth images, millimetres; ``0`` / NaN = background. numpy or torch.
        n_max: number of slots per frame (``>= 1``).
        threshold_mm: split threshold ``c``, millimetres.
        min_size: smallest cell side, pixels (a power of two).

    Returns:
        :class:`ImageGaussiansBatch` with numpy arrays (``.to_torch()`` converts).
    """
    _check_args(threshold_mm, min_size)
    if int(n_max) != n_max or n_max < 1:
        raise ValueError(f"n_max must be an integer >= 1, got {n_max}")
    depth = _as_numpy(depth_mm)
    if depth.ndim != 3:
        raise ValueError(f"depth_mm must have shape (B, H, W), got {depth.shape}")
    b = depth.shape[0]
    frames, xs, ys, sides, zs = _quadtree_cells(depth, threshold_mm, min_size)
    counts = np.bincount(frames, minlength=b)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rank = np.arange(frames.size) - starts[frames]
    keep = rank < n_max
    f, r = frames[keep], rank[keep]
    half = sides[keep] / 2.0
    centres = np.zeros((b, n_max, 2), dtype=np.float32)
    sigmas = np.ones((b, n_max), dtype=np.float32)
    depths = np.zeros((b, n_max), dtype=np.float32)
    mask = np.zeros((b, n_max), dtype=bool)
    centres[f, r, 0] = xs[keep] + half - 0.5
    centres[f, r, 1] = ys[keep] + half - 0.5
    sigmas[f, r] = half
    depths[f, r] = zs[keep]
    mask[f, r] = True
    return ImageGaussiansBatch(centres, sigmas, depths, mask, np.maximum(counts - n_max, 0).astype(np.int64))


def quadtree_gaussians_reference(
    depth_mm: Any, threshold_mm: float = THRESHOLD_MM, min_size: int = 1
) -> ImageGaussians:
    """Plain recursive quadtree with the same rules as :func:`quadtree_gaussians` (slow; oracle and baseline).

    Args:
        depth_mm: ``(H, W)`` depth image, millimetres.
        threshold_mm: split threshold ``c``, millimetres.
        min_size: smallest cell side, pixels (a power of two).

    Returns:
        :class:`ImageGaussians` in depth-first order (compare as sets with the vectorised version).
    """
    _check_args(threshold_mm, min_size)
    depth = _as_numpy(depth_mm)
    if depth.ndim != 2:
        raise ValueError(f"depth_mm must have shape (H, W), got {depth.shape}")
    s_root = root_size(*depth.shape)
    d = _pad(depth[None], s_root)[0]
    cells: list[tuple[float, float, float, float]] = []

    def visit(y0: int, x0: int, s: int) -> None:
        block = d[y0 : y0 + s, x0 : x0 + s]
        vals = block[np.isfinite(block) & (block > 0)]
        if vals.size == 0:
            return
        if (vals.size == s * s and vals.max() - vals.min() < threshold_mm) or (
            s == min_size and vals.size >= 0.5 * s * s
        ):
            cells.append((x0 + (s - 1) / 2, y0 + (s - 1) / 2, s / 2, float(vals.mean())))
        elif s > min_size:
            h = s // 2
            for dy, dx in ((0, 0), (0, h), (h, 0), (h, h)):
                visit(y0 + dy, x0 + dx, h)

    for y0 in range(0, d.shape[0], s_root):
        for x0 in range(0, d.shape[1], s_root):
            visit(y0, x0, s_root)
    arr = np.asarray(cells, dtype=np.float64).reshape(-1, 4)
    return ImageGaussians(arr[:, :2], arr[:, 2], arr[:, 3])
