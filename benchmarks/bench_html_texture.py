"""Fig. 7.6 metrics at S = 64 with 51 subjects (plain script: ``python benchmarks/bench_html_texture.py [S] [N]``).

Prints the time of each stage (scans, canonicalization, compactness / generalization / specificity) and the
ratio of the specificity's L2 pre-selection (5 candidates) against the exhaustive MAD search measured in the
same run (the baseline), then the curves' key numbers with and without shading removal.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from threadpoolctl import threadpool_limits

from hands.papers.html.atlas import atlas_maps
from hands.papers.html.canonical import canonicalize
from hands.papers.html.scans import make_scans
from hands.papers.html.texeval import compactness, generalization, specificity


def main(S: int = 64, n: int = 51) -> None:
    with threadpool_limits(1):
        m = atlas_maps(S)
        t0 = time.perf_counter()
        scans = make_scans({"n_subjects": n, "texture_px": S}, seed=0)
        print(f"scans ({n} subjects, S={S}): {time.perf_counter() - t0:.2f} s")
        gt = scans.textures_albedo()[:, m.mask]
        groups = [np.array([2 * i, 2 * i + 1]) for i in range(n)]
        for sr in (True, False):
            t0 = time.perf_counter()
            tex = canonicalize(scans, None, shading_removal=sr)
            t_c = time.perf_counter() - t0
            x = tex[:, m.mask].reshape(2 * n, -1).astype(np.float64)
            t0 = time.perf_counter()
            comp = compactness(x)
            t1 = time.perf_counter()
            gen, _ = generalization(x, groups)
            t2 = time.perf_counter()
            spec, _ = specificity(x, 200, 0, 5)
            t3 = time.perf_counter()
            label = "w/ sr" if sr else "w/o sr"
            print(f"[{label}] canonicalize {t_c:.2f} s, compactness {t1 - t0:.3f} s, generalization {t2 - t1:.2f} s,"
                  f" specificity {t3 - t2:.2f} s; albedo MAD {np.abs(tex[:, m.mask] - gt).mean():.4f},"
                  f" mean level {x.mean():.3f}")  # fmt: skip
            if sr:
                t0 = time.perf_counter()
                exact, _ = specificity(x, 200, 0, None)
                t_ex = time.perf_counter() - t0
                print(f"  specificity exhaustive (baseline) {t_ex:.2f} s: ratio {t_ex / (t3 - t2):.1f}x,"
                      f" max rel. difference {np.max(np.abs(spec - exact) / exact):.2e}")  # fmt: skip
            for k in (1, 2, 5, 10, 20, 50, 2 * n - 3):
                print(f"  k={k:3d}: compactness {comp[k - 1]:.4f}  generalization {gen[k - 1]:.4f}"
                      f"  specificity {spec[k - 1]:.4f}")  # fmt: skip


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:3]))
