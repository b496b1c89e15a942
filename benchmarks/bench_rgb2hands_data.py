"""Generation speed of the chapter-5 data: synthetic and real-like two-hand RGB frames, ms per frame.

Measures, in the same run and for each image size:

* the baseline: one bare :func:`hands.render.two_hands.render_two_hands` call per frame (the floor of the
  synthetic generator: one raster call per frame);
* the synthetic frames (:func:`hands.papers.rgb2hands.synthetic.render_sequence`: render + labels + skin,
  shading, background, forearms, camera stage, Kinect-like depth), motion excluded;
* the real-like frames (:func:`hands.papers.rgb2hands.reallike.generate_reallike`), motion included (it makes its
  motions itself; two renders + one depth-camera raster per frame);
* the motion generation itself (:func:`hands.data.motion.generate_motion`), which dominates ``make_sets``;
* the cache read and its size per frame.

Times are CPU seconds of this process (``time.process_time``), so that a shared, loaded machine does not inflate
them; run single-threaded. Run: ``OMP_NUM_THREADS=1 python benchmarks/bench_rgb2hands_data.py [--frames 40]
[--sizes 64 128]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from hands.data.cache import MEMORY, read_npz
from hands.data.motion import MotionConfig, default_camera, generate_motion
from hands.papers.rgb2hands import reallike, synthetic
from hands.papers.rgb2hands.frames import TwoHandFrames
from hands.render.two_hands import render_two_hands


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40, help="frames per sequence")
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 128])
    args = ap.parse_args()
    torch.set_num_threads(1)
    assets = synthetic.hand_assets()
    n = args.frames
    for px in args.sizes:
        cam = default_camera().resized(px, px)
        t = time.process_time()
        motion = generate_motion(0, MotionConfig(regime="rgb2hands", n_frames=n), cam)
        t_motion = (time.process_time() - t) / n
        t = time.process_time()
        for i in range(n):
            render_two_hands(
                motion.vertices[i], (assets.faces[0], assets.faces[1]), cam.K, px, px, assets.features,
                motion.keypoints[i, :, 0],
            )  # fmt: skip
        base = (time.process_time() - t) / n
        t = time.process_time()
        synthetic.render_sequence(motion, synthetic.LOOKS["synthetic"], np.random.default_rng(0), assets, 0)
        syn = (time.process_time() - t) / n
        t = time.process_time()
        reallike.generate_reallike(1, n, px, 0)
        real = (time.process_time() - t) / n
        print(
            f"{px:4d} px  baseline render {base * 1e3:6.2f} ms/frame | synthetic {syn * 1e3:6.2f} ms/frame "
            f"({syn / base:4.2f} x) | real-like incl. motion {real * 1e3:6.2f} ms/frame ({real / base:4.2f} x) | "
            f"motion {t_motion * 1e3:6.2f} ms/frame ({t_motion / base:4.2f} x)"
        )
    px = args.sizes[-1]
    with tempfile.TemporaryDirectory() as tmp:
        cfg = {"image_px": px, "n_train_sequences": 1, "train_frames": n, "n_test_sequences": 1, "test_frames": n}
        MEMORY.clear()
        t = time.process_time()
        synthetic.make_sets(cfg, "builtin", tmp, 0)
        build = time.process_time() - t
        files = sorted(Path(tmp).glob("*.npz"))
        MEMORY.clear()
        t = time.process_time()
        names = list(TwoHandFrames.__dataclass_fields__)
        for f in files:
            TwoHandFrames.from_arrays(read_npz(f, names))
        read = time.process_time() - t
        size = sum(f.stat().st_size for f in files)
        print(
            f"make_sets at {px} px: {build / (4 * n) * 1e3:.1f} ms/frame incl. motion; cache read "
            f"{read / (4 * n) * 1e3:.2f} ms/frame, {size / (4 * n) / 1024:.0f} KiB/frame on disk"
        )


if __name__ == "__main__":
    main()
