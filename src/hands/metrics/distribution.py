"""Maximum Mean Discrepancy between predicted pose samples and multiple annotations (Appendix A.9.2).

Eq. A.6 (unbiased estimator, Gretton et al., 2012), for samples ``X = {x_i}_{i=1..n}`` and annotations
``Y = {y_j}_{j=1..m}``:

    MMD^2(X, Y) = 1/(n(n-1)) sum_{i != j} k(x_i, x_j) + 1/(m(m-1)) sum_{i != j} k(y_i, y_j)
                  - 2/(nm) sum_{i, j} k(x_i, y_j)

with Gaussian kernels ``k(x, y) = exp(-|x - y|^2 / (2 sigma^2))`` on the flattened pose vectors (two hands:
``2 x 21 x 3 = 126`` numbers), "averaged across Gaussian kernels with standard deviations ranging between
[1-100mm] and sampled at 1mm intervals" (:data:`DEFAULT_SIGMAS_M` = 0.001, 0.002, ..., 0.100 m).
Inputs are in METRES; the sigmas are in metres too.

The estimator is unbiased, so it can be slightly negative when both sets come from the same distribution.
The thesis reports "MMD" values computed from Eq. A.6; these functions return the kernel-averaged
``MMD^2`` of Eq. A.6 (take the square root yourself if a table needs MMD).
A deterministic method is treated as a Dirac delta: pass its single prediction repeated ``n`` times; then the
first term is exactly 1 and ``MMD^2 = 1 + (annotation term) - 2 (cross term)``.

Scale: a pose-vector distance is ``sqrt(#joints)`` times the RMS per-joint distance (``sqrt(42) ~ 6.5`` for two
hands), so sets whose samples spread by more than ~1-2 cm per joint have kernel terms near 0 for most of the
1-100 mm widths, and their MMD^2 stays small even when the sets are far apart.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.distance import cdist, pdist

from hands.metrics._utils import as_f64
from hands.metrics.pose import align_two_hand_pose

__all__ = [
    "DEFAULT_SIGMAS_M",
    "mmd2_per_kernel",
    "mmd2",
    "mmd2_terms",
    "mmd2_two_hands",
    "mean_mmd2_two_hands",
    "cross_kernel_mean",
]

DEFAULT_SIGMAS_M = np.arange(1, 101, dtype=np.float64) * 1e-3


def _samples(x: Any, name: str, min_n: int = 2) -> np.ndarray:
    a = as_f64(x, name)
    if a.ndim < 2:
        raise ValueError(f"{name}: expected shape (n, d) or (n, ...), got {a.shape}")
    if a.shape[0] < min_n:
        if min_n == 2:
            raise ValueError(f"{name}: the unbiased MMD needs at least 2 samples, got {a.shape[0]}")
        raise ValueError(f"{name}: expected at least {min_n} samples, got {a.shape[0]}")
    return a.reshape(a.shape[0], -1)


def _pair(x: Any, y: Any, sigmas_m: Any, min_n: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``x (n, d)``, ``y (m, d)`` flattened and checked, and ``1 / (2 sigma^2)`` of the checked ``sigmas_m``."""
    a, b = _samples(x, "x", min_n), _samples(y, "y", min_n)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"x and y: expected the same dimension d, got {a.shape[1]} and {b.shape[1]}")
    s = as_f64(sigmas_m, "sigmas_m").ravel()
    if s.size == 0 or np.any(s <= 0):
        raise ValueError("sigmas_m: expected a non-empty array of positive values")
    return a, b, 1.0 / (2.0 * s * s)


def _mean_kernel(d2: np.ndarray, inv_two_sigma2: np.ndarray) -> float:
    """Mean of ``exp(-d2 / (2 sigma^2))`` over the distances, averaged over the sigmas."""
    return float(np.mean(_weighted_kernel_sums(d2, np.full(d2.size, 1.0 / d2.size), inv_two_sigma2)))


# Kernel values evaluated per block (sigmas x pairs): 2^17 float64 = 1 MiB stays in cache, which measured faster
# than one big block and than a Python loop over sigmas on the full distance matrices (benchmarks/bench_mmd.py,
# benchmarks/bench_handflow_mmd.py).
_MAX_CHUNK = 1 << 17
# exp(-t) for t > 700 is < 1e-304: such kernel values are left out (t beyond the cut) or evaluated at t = 700
# (inside a block whose widest sigma still needs the pair). Either changes a sum by < 1e-300, and it keeps numpy's
# exp off its slow underflow path, which made wide-spread samples (~2 cm per coordinate) ~1.6x slower.
_EXP_CUT = 700.0


def _weighted_kernel_sums(d2: np.ndarray, weights: np.ndarray, inv_two_sigma2: np.ndarray) -> np.ndarray:
    """``sum_l w_l exp(-d2_l / (2 sigma_s^2))`` for every sigma ``s``, in blocks of sigmas. Returns ``(S,)``.

    The distances are sorted once; for each sigma only the prefix with ``d2 / (2 sigma^2) <= 700`` is evaluated,
    sigmas from narrow to wide, several sigmas per block (one broadcast ``exp`` and one matrix-vector product).
    """
    order = np.argsort(d2)
    d2, weights = d2[order], weights[order]
    by_width = np.argsort(-inv_two_sigma2)  # narrow (large 1 / 2 sigma^2) first: growing prefixes
    g = inv_two_sigma2[by_width]
    cut = np.searchsorted(d2, _EXP_CUT / g, side="right")
    vals = np.zeros(g.shape)
    buf = np.empty(max(_MAX_CHUNK, d2.size))
    s0 = int(np.count_nonzero(cut == 0))  # all pairs beyond the cut: sum 0
    while s0 < g.size:
        s1 = s0 + 1
        while s1 < g.size and (s1 + 1 - s0) * cut[s1] <= _MAX_CHUNK:
            s1 += 1
        k = cut[s1 - 1]
        block = buf[: (s1 - s0) * k].reshape(s1 - s0, k)
        np.multiply.outer(-g[s0:s1], d2[:k], out=block)
        np.maximum(block, -_EXP_CUT, out=block)
        np.exp(block, out=block)
        vals[s0:s1] = block @ weights[:k]
        s0 = s1
    out = np.empty_like(vals)
    out[by_width] = vals
    return out


def mmd2_per_kernel(x: Any, y: Any, sigmas_m: Any = DEFAULT_SIGMAS_M) -> np.ndarray:
    """Unbiased ``MMD^2`` (Eq. A.6) for each Gaussian kernel width.

    All kernel widths are evaluated together: the ``n(n-1)/2 + m(m-1)/2 + nm`` squared distances are computed
    once (exactly, with scipy), and Eq. A.6 becomes one weighted sum of ``exp(-d^2 / (2 sigma^2))`` per sigma
    (each unordered pair ``i < j`` counted twice for the ``i != j`` sums).

    Args:
        x: ``(n, d)`` (or ``(n, ...)``, flattened) predicted samples, metres, ``n >= 2``.
        y: ``(m, d)`` (or ``(m, ...)``) annotations, metres, ``m >= 2``.
        sigmas_m: ``(S,)`` kernel standard deviations in metres.

    Returns:
        ``(S,)`` MMD^2 values (dimensionless, at most 2).
    """
    a, b, g = _pair(x, y, sigmas_m)
    n, m = a.shape[0], b.shape[0]
    d2 = np.concatenate([pdist(a, "sqeuclidean"), pdist(b, "sqeuclidean"), cdist(a, b, "sqeuclidean").ravel()])
    weights = np.concatenate(
        [
            np.full(n * (n - 1) // 2, 2.0 / (n * (n - 1))),
            np.full(m * (m - 1) // 2, 2.0 / (m * (m - 1))),
            np.full(n * m, -2.0 / (n * m)),
        ]
    )
    return _weighted_kernel_sums(d2, weights, g)


def mmd2_terms(x: Any, y: Any, sigmas_m: Any = DEFAULT_SIGMAS_M) -> tuple[float, float, float]:
    """The three kernel-averaged terms of Eq. A.6: ``(k_xx, k_yy, k_xy)`` with ``MMD^2 = k_xx + k_yy - 2 k_xy``.

    ``k_xx`` = mean of ``k(x_i, x_j)`` over ``i != j``, ``k_yy`` the same for the annotations, ``k_xy`` = mean of
    ``k(x_i, y_j)`` over all pairs; each averaged over ``sigmas_m`` (dimensionless, in ``[0, 1]``). ``k_xy`` is the
    only term that compares the prediction with the annotations: when it is ~0 (samples farther from every
    annotation than the widest kernel sees), ``MMD^2`` only measures how spread out each set is.

    Args: as :func:`mmd2_per_kernel`.
    """
    a, b, g = _pair(x, y, sigmas_m)
    return (
        _mean_kernel(pdist(a, "sqeuclidean"), g),
        _mean_kernel(pdist(b, "sqeuclidean"), g),
        _mean_kernel(cdist(a, b, "sqeuclidean").ravel(), g),
    )


def cross_kernel_mean(x: Any, y: Any, sigmas_m: Any = DEFAULT_SIGMAS_M) -> float:
    """``k_xy`` of :func:`mmd2_terms`: the kernel-averaged mean ``k(x_i, y_j)`` over all sample-annotation pairs.

    Unlike the other two terms it is defined for a single sample (a Dirac) or a single annotation.

    Args:
        x: ``(n, d)`` or ``(n, ...)`` samples, metres, ``n >= 1``.
        y: ``(m, d)`` or ``(m, ...)`` annotations, metres, ``m >= 1``.
        sigmas_m: ``(S,)`` metres.
    """
    a, b, g = _pair(x, y, sigmas_m, min_n=1)
    return _mean_kernel(cdist(a, b, "sqeuclidean").ravel(), g)


def mmd2(x: Any, y: Any, sigmas_m: Any = DEFAULT_SIGMAS_M) -> float:
    """Kernel-averaged unbiased ``MMD^2`` (Eq. A.6, averaged over ``sigmas_m``; default 1-100 mm).

    Args:
        x: ``(n, d)`` or ``(n, ...)`` samples, metres.
        y: ``(m, d)`` or ``(m, ...)`` annotations, metres.
        sigmas_m: ``(S,)`` metres.

    Returns:
        Scalar (may be slightly negative for matching distributions).
    """
    return float(np.mean(mmd2_per_kernel(x, y, sigmas_m)))


def mmd2_two_hands(
    samples: Any, annotations: Any, alignment: str = "global", root: int = 0, sigmas_m: Any = DEFAULT_SIGMAS_M
) -> float:
    """``MMD^2_Global``, ``MMD^2_RRR`` or ``MMD^2_RR`` for one image.

    "MMD_RR^2 and MMD_RRR^2 are defined analogously" with ``R(P)`` (Eq. A.4) or ``R_r(P)`` (Eq. A.2) applied
    to every sample and annotation before Eq. A.6.

    Args:
        samples: ``(n, 2, J, 3)`` predicted two-hand joints (hand axis right, left), metres.
        annotations: ``(m, 2, J, 3)`` plausible annotations (MultiHands), metres.
        alignment: ``"global"``, ``"rrr"`` or ``"rr"``.
        root: root joint index.
        sigmas_m: kernel widths, metres.

    Returns:
        Kernel-averaged MMD^2.
    """
    x = align_two_hand_pose(samples, alignment, root)
    y = align_two_hand_pose(annotations, alignment, root)
    if x.ndim != 4 or y.ndim != 4:
        raise ValueError(f"samples, annotations: expected (n, 2, J, 3) and (m, 2, J, 3), got {x.shape}, {y.shape}")
    return mmd2(x, y, sigmas_m)


def mean_mmd2_two_hands(
    samples: Any, annotations: Any, alignment: str = "global", root: int = 0, sigmas_m: Any = DEFAULT_SIGMAS_M
) -> float:
    """Mean over images of :func:`mmd2_two_hands` (the Table 6.2 / 6.3 value).

    Args:
        samples: ``(B, n, 2, J, 3)`` metres.
        annotations: ``(B, m, 2, J, 3)`` metres (or a sequence of ``B`` arrays ``(m_b, 2, J, 3)``).
        alignment: ``"global"``, ``"rrr"`` or ``"rr"``.
        root: root joint index.
        sigmas_m: metres.

    Returns:
        Mean kernel-averaged MMD^2 over the B images.
    """
    xs, ys = list(samples), list(annotations)
    if len(xs) != len(ys) or not xs:
        raise ValueError(f"samples and annotations: expected equal non-zero lengths, got {len(xs)}, {len(ys)}")
    vals = [mmd2_two_hands(x, y, alignment, root, sigmas_m) for x, y in zip(xs, ys, strict=True)]
    return float(np.mean(vals))
