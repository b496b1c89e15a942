"""Generation speed of the chapter-6 synthetic data (:mod:`hands.papers.handflow.synthetic`), per crop.

Measures, in the same run:

* the baseline: one bare :func:`hands.render.two_hands.render_two_hands` call per crop at the same size;
* :func:`~hands.papers.handflow.synthetic.generate_split` for a tiny set (1 sequence x 2 frames x 2 views, 32 px)
  and a larger one (``--sequences`` x ``--frames`` x ``--views``, ``--px``), motions included;
* the motions alone (:func:`hands.data.motion.generate_motion` with the generator's lengths);
* a cache round trip (write + read of the ``.npz``).

Times are CPU seconds of this process (``time.process_time``, so a loaded shared machine does not inflate them);
run single-threaded: ``OMP_NUM_THREADS=1 python benchmarks/bench_handflow_data.py [--px 64 --sequences 8
--frames 8 --views 8]``. The hand model is loaded (and timed) first.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--px", type=int, default=64)
    ap.add_argument("--sequences", type=int, default=8)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--views", type=int, default=8)
    args = ap.parse_args()

    from hands.data.cache import MEMORY
    from hands.data.motion import MotionConfig, default_camera, generate_motion
    from hands.papers.handflow import synthetic as syn
    from hands.papers.rgb2hands.synthetic import hand_assets
    from hands.render.two_hands import render_two_hands

    t = time.process_time()
    assets = hand_assets("builtin")
    print(f"hand model + assets: {time.process_time() - t:.2f} s")

    tiny = {"image_px": 32, "n_train_sequences": 1, "n_test_sequences": 1, "frames_per_sequence": 2, "n_views": 2}
    t = time.process_time()
    f = syn.generate_split(syn.check_config(tiny), 1, 0, 0)
    print(f"tiny split (1 x 2 x 2 crops, 32 px): {time.process_time() - t:.2f} s for {len(f)} crops")

    cfg = syn.check_config(
        {"image_px": args.px, "frames_per_sequence": args.frames, "n_views": args.views, "n_train_sequences": 1}
    )
    n_motion = syn.WARMUP_FRAMES + (args.frames - 1) * cfg["frame_stride"] + 1
    t = time.process_time()
    for i, regime in enumerate(syn._regimes(args.sequences, cfg["rgb2hands_fraction"])):
        generate_motion(i, MotionConfig(regime=regime, n_frames=n_motion), default_camera())
    t_motion = time.process_time() - t
    t = time.process_time()
    big = syn.generate_split(cfg, args.sequences, 0, 0)
    t_big = time.process_time() - t
    n = len(big)
    t_render_only = max(t_big - t_motion, 1e-9)

    # baseline: a bare render of the same crops
    from hands.papers.handflow.synthetic import pose_two_hands

    _, verts = pose_two_hands(assets.model, big.betas, big.global_orient, big.pose, big.transl)
    faces = (assets.faces[0], assets.faces[1])
    m = min(n, 64)
    t = time.process_time()
    for i in range(m):
        render_two_hands(
            verts[i, ::-1], faces, big.K[i].astype(np.float64), args.px, args.px, assets.features, verts[i, ::-1, 0]
        )
    t_bare = (time.process_time() - t) / m

    with tempfile.TemporaryDirectory() as d:
        MEMORY.clear()
        t = time.process_time()
        syn.make_frames({**tiny, "image_px": args.px}, cache_dir=Path(d), seed=0)
        t_w = time.process_time() - t
        MEMORY.clear()
        t = time.process_time()
        syn.make_frames({**tiny, "image_px": args.px}, cache_dir=Path(d), seed=0)
        t_r = time.process_time() - t
    print(
        f"{args.sequences} x {args.frames} x {args.views} crops at {args.px} px: {t_big:.2f} s total "
        f"(motions {t_motion:.2f} s), {1000 * t_render_only / n:.2f} ms per crop without the motions; "
        f"bare render {1000 * t_bare:.2f} ms per crop (ratio {t_render_only / n / t_bare:.1f}x)"
    )
    print(f"cache: build + write {t_w:.2f} s, read {t_r:.3f} s (tiny counts at {args.px} px)")
    print(f"visible fraction {big.visible.mean():.2f}, hand pixels {(big.seg > 0).mean():.2f}")


if __name__ == "__main__":
    main()
