"""Depth-fit baselines of Table 5.2 (``hands.papers.rgb2hands.baselines.depthfit``): ms/frame of both variants.

Frames: ``--sequences`` two-hand motions (``generate_motion``, regime ``--regime``) of ``--frames`` frames each at
``--px`` x ``--px`` pixels (``default_camera().resized``), depth and segmentation rendered by
``render_two_hands``. Both variants run on the same frames from the centroid initialisation
(:func:`fit_depth_sequences`); printed per variant: wall ms/frame (what the table reports), CPU ms/frame of this
process (less sensitive to other processes on a shared machine), the mean 3-D keypoint error (mm) and 2-D error
(px), and the ratio offline / real-time measured in the same run. The thesis: Tzionas et al. 4960 ms/frame,
Mueller et al. 33 ms/frame (GPU / their own hardware), the RGB fitter 47 ms/frame; the issue's claim is offline
>= 50x the RGB fitter (~10-20 ms/frame here).

Measured 2026-12-15 (``--sequences 2 --frames 2``, 64 px, TZIONAS-like, machine loaded: load average 4-6 on 2
cores, ``nice -n 19``): real-time 10 it x 1: 2466-3418 ms/frame wall, ~1400 ms/frame CPU; offline 100 it x 4:
30439 ms/frame wall, 15502 CPU (12.3x); offline 50 it x 8 (default): 59033 ms/frame wall, 20211 CPU (17.3x).

Run: ``python benchmarks/bench_rgb2hands_depthfit.py [--sequences S] [--frames F] [--px P] [--regime R]
[--offline-iterations N] [--offline-restarts R] [--threads T] [--float64]``
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch


def make_frames(n_seq: int, n_frames: int, px: int, regime: str):
    from hands.data.motion import MotionConfig, default_camera, generate_motion
    from hands.models.two_hands import TwoHandModel
    from hands.papers.rgb2hands.frames import TwoHandFrames
    from hands.render.two_hands import dense_features, render_two_hands

    cam = default_camera().resized(px, px)
    m = TwoHandModel(dtype=torch.float64)
    faces = (m.left.faces.numpy(), m.right.faces.numpy())
    feats = dense_features(m.right)
    parts = []
    for s in range(n_seq):
        mo = generate_motion(s, MotionConfig(regime=regime, n_frames=max(n_frames, 2)), cam)
        n = n_frames
        maps = [render_two_hands(mo.vertices[t], faces, cam.K, px, px, feats, mo.keypoints[t, :, 0]) for t in range(n)]
        z = lambda *shape, dt=np.float32, n=n: np.zeros((n, *shape), dt)  # noqa: E731
        parts.append(
            TwoHandFrames(
                rgb=z(px, px, 3, dt=np.uint8),
                seg=np.stack([mp.seg for mp in maps]),
                dense=z(px, px, 3),
                intra=z(px, px),
                inter=z(px, px),
                label_mask=np.ones((n, px, px), bool),
                depth=np.stack([mp.depth for mp in maps]).astype(np.float32),
                K=np.repeat(cam.K[None], n, 0),
                keypoints3d=mo.keypoints[:n],
                keypoints2d=cam.project(mo.keypoints[:n]),
                occluded=np.zeros((n, 2, 21), bool),
                heat_sigma=z(2),
                betas=np.repeat(mo.betas[None], n, 0),
                pose=mo.pose[:n],
                global_orient=mo.global_orient[:n],
                transl=mo.transl[:n],
                palm=z(2, dt=np.float64),
                sequence=np.full(n, s, np.int64),
                frame=np.arange(n),
                annotated=np.ones(n, bool),
            )
        )
    return TwoHandFrames.concatenate(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sequences", type=int, default=2)
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--px", type=int, default=64)
    ap.add_argument("--regime", default="tzionas", choices=("tzionas", "rgb2hands"))
    ap.add_argument("--offline-iterations", type=int, default=None)
    ap.add_argument("--offline-restarts", type=int, default=None)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--float64", action="store_true")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    from hands.models.two_hands import TwoHandModel
    from hands.papers.rgb2hands.baselines.depthfit import DEPTHFIT_DEFAULTS, METHOD_NAMES, fit_depth_sequences

    frames = make_frames(args.sequences, args.frames, args.px, args.regime)
    model = TwoHandModel(dtype=torch.float64 if args.float64 else torch.float32)
    cfg: dict = {"iterations": {}, "restarts": {}}
    if args.offline_iterations is not None:
        cfg["iterations"]["offline"] = args.offline_iterations
    if args.offline_restarts is not None:
        cfg["restarts"]["offline"] = args.offline_restarts
    budget = {
        v: (
            cfg["iterations"].get(v, DEPTHFIT_DEFAULTS["iterations"][v]),
            cfg["restarts"].get(v, DEPTHFIT_DEFAULTS["restarts"][v]),
        )
        for v in METHOD_NAMES
    }
    print(
        f"{len(frames)} frames ({args.sequences} x {args.frames}, {args.regime}, {args.px} px), "
        f"torch threads {torch.get_num_threads()}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, "
        f"load average {os.getloadavg()[0]:.1f} (a shared machine inflates wall times)"
    )
    wall = {}
    for variant, name in METHOD_NAMES.items():
        cpu0 = time.process_time()
        res = fit_depth_sequences(frames, variant, cfg, model)
        cpu = (time.process_time() - cpu0) * 1000.0 / len(frames)
        wall[variant] = float(res.runtime_ms.mean())
        e3 = np.linalg.norm(res.keypoints3d - frames.keypoints3d, axis=-1).mean() * 1000.0
        e2 = np.linalg.norm(res.keypoints2d - frames.keypoints2d, axis=-1).mean()
        it, rs = budget[variant]
        print(
            f"{name:45s} {it:4d} it x {rs} starts: {wall[variant]:9.1f} ms/frame wall, {cpu:9.1f} ms/frame CPU, "
            f"3-D {e3:5.1f} mm, 2-D {e2:5.2f} px"
        )
    print(f"ratio offline / real-time (wall, same run): {wall['offline'] / wall['realtime']:.1f}x")


if __name__ == "__main__":
    main()
