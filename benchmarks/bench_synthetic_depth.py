"""Throughput of the chapter-4 synthetic depth generators and of the training-batch pipeline.

Measures, in the same run:

* frames/s of :func:`hands.papers.modelloss.synthetic.nyu_like`, ``handid_like`` and ``him_like`` (no cache), against
  the baseline of one bare 128 x 128 ray cast of the same hand meshes per frame (the floor of the generator);
* read time and size per frame of the ``.npz`` cache;
* batches/s of :class:`hands.papers.modelloss.batches.MixedBatches` (batch 16, NYU:HIM:HANDID = 3:3:2) with and
  without augmentation (the un-augmented collate is the baseline);
* the MDPC of the clean and the HIM-like biased labels (Sec. 4.3.2: 9.10 vs 21.54 mm median).

Run: ``python benchmarks/bench_synthetic_depth.py [--frames 200] [--batches 30]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from hands.data.cache import MEMORY, read_npz
from hands.data.depth import crop_transform
from hands.metrics import median_mean
from hands.papers.modelloss import batches as md
from hands.papers.modelloss import poses as _poses
from hands.papers.modelloss import synthetic as sd
from hands.papers.modelloss.depthset import ARRAYS, DepthSet, mdpc_of


def _render_baseline(n: int) -> float:
    """Seconds for one bare 128 x 128 crop ray cast of ``n`` NYU-like hand meshes (posing excluded)."""
    model, skeleton = sd._model_and_skeleton("builtin")
    faces = model.faces.numpy().astype(np.int64)
    rng = np.random.default_rng(0)
    angles, _ = _poses.sample_articulation(n, rng, _poses.NYU_POSE_MIX)
    rot = _poses.sample_rotations(n, rng, 40.0, 40.0, 30.0)
    verts, kp, _, _ = sd._pose_hands(model, skeleton, np.zeros((n, 10)), angles, rot)
    shift = np.array([0.0, 0.0, 0.6]) - kp.mean(axis=1)
    K = sd._intrinsics(*sd.NYU_K)
    t = time.perf_counter()
    for i in range(n):
        Kc = crop_transform(K, kp[i].mean(0) + shift[i], 300.0, 128).K_crop
        sd._render_depth(verts[i] + shift[i], faces, Kc, 128)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200, help="frames per generator")
    ap.add_argument("--batches", type=int, default=30, help="batches of 16 for the pipeline")
    args = ap.parse_args()
    n = args.frames
    torch.set_num_threads(1)
    sd._model_and_skeleton("builtin")  # load once, outside the timings

    base = _render_baseline(n)
    print(f"baseline: bare 128x128 ray cast        {n / base:8.1f} frames/s")
    sets = {}
    for name, gen in (("nyu_like", sd.nyu_like), ("handid_like", sd.handid_like), ("him_like", sd.him_like)):
        t = time.perf_counter()
        sets[name] = gen(n, seed=0)
        dt = time.perf_counter() - t
        print(f"{name:12s} (no cache)               {n / dt:8.1f} frames/s   {dt / base:5.2f} x baseline")

    with tempfile.TemporaryDirectory() as tmp:
        MEMORY.clear()  # time the disk cache, not the in-memory one
        t = time.perf_counter()
        sd.nyu_like(n, seed=0, cache_dir=tmp)
        write = time.perf_counter() - t
        path = next(Path(tmp).glob("*.npz"))
        t = time.perf_counter()
        DepthSet.from_arrays(read_npz(path, ARRAYS), path.stem)
        read = time.perf_counter() - t
        size = path.stat().st_size
        print(
            f"cache: generate+write {write:.2f} s, read {read * 1e3 / n:.2f} ms/frame, {size / n / 1024:.1f} KiB/frame"
        )

    train = {"nyu": sets["nyu_like"], "handid": sets["handid_like"], "him": sets["him_like"]}
    rates = {}
    for augment in (False, True):
        stream = md.MixedBatches(train, batch_size=16, seed=0, augment=augment)
        stream.batch(0)
        t = time.perf_counter()
        for i in range(args.batches):
            stream.batch(i)
        rates[augment] = args.batches / (time.perf_counter() - t)
    print(f"batches (16, 3:3:2, quadtree 256): plain {rates[False]:.1f}/s, augmented {rates[True]:.1f}/s "
          f"({rates[False] / rates[True]:.2f} x slower) = {16 * rates[True]:.0f} frames/s")  # fmt: skip

    clean_nyu = median_mean(mdpc_of(sets["nyu_like"]))
    him = sets["him_like"]
    clean_him = median_mean(mdpc_of(him, him.keypoints_true))
    biased = median_mean(mdpc_of(him))
    print(f"MDPC median / mean mm: NYU-like labels {clean_nyu[0]:.2f} / {clean_nyu[1]:.2f}; HIM-like true "
          f"{clean_him[0]:.2f} / {clean_him[1]:.2f}; HIM-like labels {biased[0]:.2f} / {biased[1]:.2f} "
          f"(ratio {biased[0] / clean_him[0]:.2f}; thesis 21.54 / 9.10 = 2.37)")  # fmt: skip


if __name__ == "__main__":
    main()
