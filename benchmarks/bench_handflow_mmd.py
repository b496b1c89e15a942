"""Benchmark: chapter-6 MMD^2 of one image, 100 two-hand samples vs 100 annotations (d = 126), 100 Gaussian kernels.

Prints, measured in the same run (best of ``--repeat``, CPU time of the process, single-threaded BLAS):

* the per-kernel Python-loop baseline: for each of the 100 sigmas, the three Gram matrices of Eq. A.6 computed
  from the poses (``cdist`` + ``exp``), as a straightforward implementation would;
* the same loop with the squared distances computed once (only the ``exp`` per kernel);
* the vectorised pass used by :mod:`hands.papers.handflow.evaluate` (``hands.metrics.mmd2_two_hands``: the
  ``n(n-1)/2 + m(m-1)/2 + nm`` squared distances once, all kernels by broadcasting ``exp(-d2 / 2 sigma^2)``
  in cache-sized blocks and one matrix-vector product with the Eq. A.6 weights),

and the ratios (target: >= 20x over the per-kernel loop). Checks that all agree to 1e-10.

    python benchmarks/bench_handflow_mmd.py [--repeat 10]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial.distance import cdist

from hands.metrics import DEFAULT_SIGMAS_M
from hands.metrics.distribution import mmd2_two_hands


def per_kernel_loop(x: np.ndarray, y: np.ndarray) -> float:
    """Eq. A.6 one kernel at a time, each kernel from the poses. ``x (n, 2, 21, 3)``, ``y (m, 2, 21, 3)`` m."""
    x, y = x.reshape(len(x), -1), y.reshape(len(y), -1)
    n, m = len(x), len(y)
    vals = []
    for s in DEFAULT_SIGMAS_M:
        kxx = np.exp(-cdist(x, x, "sqeuclidean") / (2 * s * s))
        kyy = np.exp(-cdist(y, y, "sqeuclidean") / (2 * s * s))
        kxy = np.exp(-cdist(x, y, "sqeuclidean") / (2 * s * s))
        vals.append((kxx.sum() - n) / (n * (n - 1)) + (kyy.sum() - m) / (m * (m - 1)) - 2 * kxy.mean())
    return float(np.mean(vals))


def distances_once_loop(x: np.ndarray, y: np.ndarray) -> float:
    """As :func:`per_kernel_loop` with the three distance matrices computed once (the ``exp`` per kernel)."""
    x, y = x.reshape(len(x), -1), y.reshape(len(y), -1)
    n, m = len(x), len(y)
    dxx, dyy, dxy = cdist(x, x, "sqeuclidean"), cdist(y, y, "sqeuclidean"), cdist(x, y, "sqeuclidean")
    vals = []
    for s in DEFAULT_SIGMAS_M:
        g = 1.0 / (2 * s * s)
        vals.append(
            (np.exp(-g * dxx).sum() - n) / (n * (n - 1))
            + (np.exp(-g * dyy).sum() - m) / (m * (m - 1))
            - 2 * np.exp(-g * dxy).mean()
        )
    return float(np.mean(vals))


def vectorised(x: np.ndarray, y: np.ndarray) -> float:
    return mmd2_two_hands(x, y, "global")


def best_time(fn, *args, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.process_time()  # CPU time of this (single-threaded) process: robust on a shared, loaded machine
        fn(*args)
        best = min(best, time.process_time() - t)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=10)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    # poses spread like the thesis's samples (~2 cm per joint), annotations shifted by 5 mm
    x = rng.normal(size=(100, 2, 21, 3)) * 0.02
    y = rng.normal(size=(100, 2, 21, 3)) * 0.02 + 0.005
    ref = per_kernel_loop(x, y)
    for fn in (distances_once_loop, vectorised):
        diff = abs(fn(x, y) - ref)
        assert diff < 1e-10, f"{fn.__name__} differs from the per-kernel loop by {diff:.3g}"
    t_loop = best_time(per_kernel_loop, x, y, repeat=args.repeat)
    t_once = best_time(distances_once_loop, x, y, repeat=args.repeat)
    t_vec = best_time(vectorised, x, y, repeat=args.repeat)
    print("MMD^2, 100 x 100 two-hand samples (d = 126), 100 Gaussian kernels 1..100 mm; all agree to 1e-10")
    print(f"per-kernel Python loop (baseline):      {1e3 * t_loop:8.2f} ms")
    print(f"loop, distances computed once:          {1e3 * t_once:8.2f} ms")
    print(f"vectorised pass (mmd2_two_hands):       {1e3 * t_vec:8.2f} ms")
    print(f"speed-up over the per-kernel loop:      {t_loop / t_vec:8.1f}x (target >= 20x)")
    print(f"speed-up over the distances-once loop:  {t_once / t_vec:8.1f}x")


if __name__ == "__main__":
    main()
