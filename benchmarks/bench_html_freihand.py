"""Speed of the chapter-7 FreiHAND pieces: synthetic image generation and FreiHAND's evaluation.

Measures, in the same run:

* the baseline: one bare :func:`hands.render.render_buffers` call per image (the floor of the generator);
* :func:`hands.papers.html.freihand.generate_freihand` per image (pose, placement, render, skin, shading,
  background, camera stage, the 61-d vectors), hand assets built beforehand;
* :func:`hands.papers.html.freieval.freihand_scores` per sample (two Procrustes alignments, errors, AUCs, four
  F-scores twice), against the shared :func:`hands.metrics.alignment.align_similarity` of the same keypoints and
  vertices (vectorised) as a baseline.

Times are CPU seconds of this process (``time.process_time``). Run: ``OMP_NUM_THREADS=1 python
benchmarks/bench_html_freihand.py [--n 16] [--sizes 64 224]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=16, help="images per size / samples evaluated x 10")
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 224])
    args = ap.parse_args()

    from hands.metrics.alignment import align_similarity
    from hands.papers.html.freieval import freihand_scores
    from hands.papers.html.freihand import generate_freihand
    from hands.papers.rgb2hands.synthetic import hand_assets
    from hands.render import render_buffers

    faces = hand_assets("builtin").faces[1]
    for px in args.sizes:
        generate_freihand(px, 1, 0)  # warm-up (imports, caches)
        t = time.process_time()
        s = generate_freihand(px, args.n, 1)
        gen = (time.process_time() - t) / args.n
        t = time.process_time()
        for i in range(args.n):
            render_buffers([(s.verts[i], faces)], s.K[i], px, px)
        base = (time.process_time() - t) / args.n
        print(
            f"{px:4d} px  render_buffers {1e3 * base:7.2f} ms/image  generate_freihand {1e3 * gen:7.2f} ms/image"
            f"  ratio {gen / base:5.1f}"
        )
    rng = np.random.default_rng(0)
    b = 10 * args.n
    gx, gv = rng.normal(size=(b, 21, 3)) * 0.04, rng.normal(size=(b, 778, 3)) * 0.04
    px, pv = gx + 0.005 * rng.normal(size=gx.shape), gv + 0.005 * rng.normal(size=gv.shape)
    t = time.process_time()
    freihand_scores(px, pv, gx, gv)
    ev = (time.process_time() - t) / b
    t = time.process_time()
    align_similarity(px, gx)
    align_similarity(pv, gv)
    al = (time.process_time() - t) / b
    print(
        f"freihand_scores {1e3 * ev:.3f} ms/sample; shared align_similarity (xyz + verts) {1e3 * al:.3f} "
        f"ms/sample; ratio {ev / al:.1f}"
    )


if __name__ == "__main__":
    main()
