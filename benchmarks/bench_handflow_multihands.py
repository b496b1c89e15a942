"""Benchmark: MultiHands generation rate (annotations/s) and acceptance, vs a naive Gaussian-noise rejection sampler.

MultiHands (:func:`hands.papers.handflow.multihands.make_annotations`, thesis defaults: 100 iterations per
annotation) on a few crops of the chapter-6 synthetic data (:func:`hands.papers.handflow.synthetic.make_frames`).
The baseline, measured in the same run, is the naive sampler A.8 warns against: Gaussian noise on every
articulation angle of both hands (``--sigma-pose`` rad; 0.1, 0.03, 0.01) and on both translations
(``--sigma-transl-m``, 1 mm), each proposal checked against the same four plausibility criteria, as many proposals
as MultiHands made. Besides the acceptance rates it prints how far the accepted annotations are from the ground
truth (the largest root-relative joint move, mm): a tiny sigma is accepted often and changes little.

    python benchmarks/bench_handflow_multihands.py [--sequences 2] [--frames 2] [--views 2] [--n 20] [--px 64]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def load_frames(sequences: int, frames: int, views: int, px: int):
    """The chapter-6 synthetic training split (:func:`hands.papers.handflow.synthetic.make_frames`) and the model."""
    from hands.models.two_hands import TwoHandModel
    from hands.papers.handflow.synthetic import make_frames

    cfg = {"image_px": px, "n_train_sequences": sequences, "frames_per_sequence": frames, "n_views": views}
    return make_frames(cfg)["train"], TwoHandModel(dtype=torch.float64)


def naive_sampler(frames, model, cfg, n_proposals: int, sigma_pose: float, sigma_transl_m: float, seed: int = 0):
    """Acceptance of Gaussian-noise proposals around the ground truth under the same plausibility criteria."""
    from hands.models.rotations import axis_angle_to_matrix
    from hands.papers.handflow.multihands import _build_scene, _checks, _forward, _log_likelihood, _sphere_centres

    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    accepted = total = 0
    moves = []
    with torch.no_grad():
        scene = _build_scene(frames, model, cfg)
        per_image = max(1, n_proposals // len(frames))
        for i in range(len(frames)):
            b = per_image
            img = torch.full((b,), i, dtype=torch.long)
            aa = scene.aa0[img].clone()
            aa[:, :, 1:] += torch.from_numpy(sigma_pose * rng.standard_normal((b, 2, 15, 3)))
            transl = scene.transl0[img] + torch.from_numpy(sigma_transl_m * rng.standard_normal((b, 2, 3)))
            hand = torch.arange(2).repeat(b)
            img2 = img.repeat_interleave(2)
            kp, a = _forward(scene, img2, hand, axis_angle_to_matrix(aa).flatten(0, 1), transl.flatten(0, 1))
            ll = _log_likelihood(scene, hand, aa[:, :, 1:].flatten(2).reshape(2 * b, 45)).reshape(b, 2)
            cen = _sphere_centres(scene, img2, hand, a).reshape(b, 2, -1, 3)
            checks = _checks(scene, img, kp.reshape(b, 2, 21, 3), ll, cen, scene.sphere_radii[img])
            ok = checks["2d"] & checks["occlusion"] & checks["pca"] & checks["collision"]
            accepted += int(ok.sum())
            total += b
            j = kp.reshape(b, 2, 21, 3)[ok]
            moves.append(spread(j.numpy(), frames.joints3d[i].astype(np.float64)))
    return accepted, total, time.perf_counter() - t0, np.concatenate(moves)


def spread(joints: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """``(M,)`` mm: largest root-relative joint displacement of each annotation ``(M, 2, 21, 3)`` from ``gt``."""
    rel = joints - joints[..., :1, :] - (gt - gt[..., :1, :])
    return 1e3 * np.linalg.norm(rel, axis=-1).reshape(len(joints), 42).max(1, initial=0.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=2)
    ap.add_argument("--frames", type=int, default=2)
    ap.add_argument("--views", type=int, default=2)
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--px", type=int, default=64)
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--chunk-chains", type=int, default=None)
    ap.add_argument("--sigma-pose", type=float, nargs="+", default=[0.1, 0.03, 0.01])
    ap.add_argument("--sigma-transl-m", type=float, default=0.001)
    args = ap.parse_args()

    from hands.data.cache import MEMORY
    from hands.papers.handflow.multihands import _config, make_annotations

    frames, model = load_frames(args.sequences, args.frames, args.views, args.px)
    cfg = {"iterations": args.iterations}
    if args.chunk_chains:
        cfg["chunk_chains"] = args.chunk_chains
    MEMORY.clear()
    t = time.perf_counter()
    ann = make_annotations(frames, args.n, cfg, model, seed=0)
    wall = time.perf_counter() - t
    m = ann.meta
    print(f"MultiHands: {len(frames)} crops of {args.px} px, {args.n} annotations each, {args.iterations} iterations")
    print(f"  annotations found  {m['annotations']} / {len(frames) * args.n}   ({wall:.2f} s wall)")
    print(f"  annotations/s      {m['annotations_per_s']:.2f} wall, {m['annotations_per_cpu_s']:.2f} per CPU second")
    print(f"  proposals          {m['proposals']}, accepted {m['accepted']}, rate {m['acceptance_rate']:.3f}")
    acc_slots = ann.accepted.copy()
    acc_slots[:, 0] = False
    mv = np.concatenate(
        [spread(ann.joints3d[i][acc_slots[i]].astype(np.float64), frames.joints3d[i]) for i in range(len(frames))]
    )
    dz = 1e3 * np.abs(ann.transl[..., 2] - frames.transl[:, None, :, 2])[acc_slots].max(1)
    print(
        f"  median articulation change {np.median(mv):.1f} mm (largest root-relative joint move), "
        f"depth change {np.median(dz):.1f} mm"
    )
    print(f"  rejected by        {m['rejected']}  (no occluded point on the sphere: {m['no_candidate']})")
    for sigma in args.sigma_pose:
        acc, tot, sec, mv = naive_sampler(
            frames, model, _config(cfg), max(m["proposals"], 1000), sigma, args.sigma_transl_m
        )
        rate = acc / tot
        ratio = f"{m['acceptance_rate'] / rate:.2f}x" if rate > 0 else f"> {m['acceptance_rate'] * tot:.0f}x"
        print(
            f"naive Gaussian noise (sigma {sigma} rad, {1e3 * args.sigma_transl_m:.1f} mm): {acc} / {tot} accepted, "
            f"rate {rate:.5f}, {tot / sec:.0f} proposals/s; MultiHands' acceptance rate / naive: {ratio}; "
            f"median articulation change {np.median(mv) if len(mv) else float('nan'):.1f} mm"
        )


if __name__ == "__main__":
    main()
