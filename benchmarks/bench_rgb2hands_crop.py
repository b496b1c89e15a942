"""Train the chapter-5 crop baselines at the full profile's size and report time and quality.

Plain script: ``python benchmarks/bench_rgb2hands_crop.py [--px 128] [--train-seqs 8] [--frames 30] [--scale 1.0]``
(``--scale`` multiplies every network's steps). One thread (``threadpool_limits(1)``). Frames are generated here
(motions of both regimes rendered with skin-coloured, dense-feature-shaded hands over noise), since the chapter's
data generator is another module; this measures the baselines, not the data.

Prints: training wall time per network and in total; on held-out sequences of each regime the missed-frame rate
(and why: low score / bad box / suppressed), the mean 2-D error (px, 14 interior joints, detected frames) of both
methods, the MANO regressor's 3-D error (mm, Procrustes without rotation, one translation and scale for both
hands), and the runtime per frame with its detection share; the baseline is the detection time measured in the
same run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits


def make_frames(seed: int, regime: str, n: int, px: int, sequence: int):
    """``n`` rendered frames of one motion (as the tests' frames)."""
    from hands.data.motion import MotionConfig, default_camera, generate_motion
    from hands.models.keypoints import palm_length
    from hands.models.two_hands import TwoHandModel
    from hands.papers.rgb2hands.frames import TwoHandFrames
    from hands.render.two_hands import dense_features, render_two_hands

    cam = default_camera().resized(px, px)
    motion = generate_motion(seed, MotionConfig(n_frames=n, regime=regime), cam)
    model = TwoHandModel()
    faces = (model.left.faces.numpy(), model.right.faces.numpy())
    feats = dense_features(model.right)
    rng = np.random.default_rng(seed)
    skin = rng.uniform([150, 100, 70], [235, 185, 160], (2, 3))
    rgbs, segs = [], []
    for t in range(n):
        maps = render_two_hands(motion.vertices[t], faces, cam.K, px, px, feats, motion.keypoints[t, :, 0])
        fg = maps.seg > 0
        tone = skin[np.clip(maps.seg.astype(int) - 1, 0, 1)]
        shade = (0.55 + 0.45 * maps.dense[..., :1]) * tone
        rgb = np.where(fg[..., None], shade, rng.uniform(0, 255, (px, px, 3)))
        rgbs.append(np.clip(rgb, 0, 255).astype(np.uint8))
        segs.append(maps.seg)
    kp3 = motion.keypoints
    kp2 = cam.project(kp3)
    z = np.zeros((n, px, px), dtype=np.float32)
    return TwoHandFrames(
        rgb=np.stack(rgbs), seg=np.stack(segs), dense=np.zeros((n, px, px, 3), np.float32), intra=z, inter=z,
        label_mask=np.ones((n, px, px), bool), depth=z, K=np.broadcast_to(cam.K, (n, 3, 3)).copy(),
        keypoints3d=kp3, keypoints2d=kp2, occluded=np.zeros((n, 2, 21), bool),
        heat_sigma=np.ones((n, 2), np.float32), betas=np.broadcast_to(motion.betas, (n, *motion.betas.shape)).copy(),
        pose=motion.pose, global_orient=motion.global_orient, transl=motion.transl, palm=palm_length(kp3),
        sequence=np.full(n, sequence), frame=np.arange(n), annotated=np.ones(n, bool),
    )  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--px", type=int, default=128)
    ap.add_argument("--train-seqs", type=int, default=8, help="training sequences per regime")
    ap.add_argument("--test-seqs", type=int, default=3, help="test sequences per regime")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--scale", type=float, default=1.0, help="multiplies every network's steps")
    args = ap.parse_args()

    import lightning as L

    from hands.harness.context import quiet_training
    from hands.metrics.alignment import align_two_hands_translation_scale
    from hands.papers.rgb2hands.baselines import crop
    from hands.papers.rgb2hands.frames import INTERIOR_14, TwoHandFrames

    with threadpool_limits(1):
        t0 = time.perf_counter()
        regimes = ("tzionas", "rgb2hands")
        train = TwoHandFrames.concatenate(
            [
                make_frames(1000 * r + i, reg, args.frames, args.px, 100 * r + i)
                for r, reg in enumerate(regimes)
                for i in range(args.train_seqs)
            ]
        )
        tests = {
            reg: TwoHandFrames.concatenate(
                [make_frames(5000 + 1000 * r + i, reg, args.frames, args.px, i) for i in range(args.test_seqs)]
            )
            for r, reg in enumerate(regimes)
        }
        print(f"data: {len(train)} training frames at {args.px} px, {time.perf_counter() - t0:.1f} s")
        config = {k: int(round(crop.CROP_DEFAULTS[k] * args.scale)) for k in ("det_steps", "kp_steps", "mano_steps")}

        def trainer(**kw):
            return L.Trainer(
                accelerator="cpu", devices=1, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                enable_model_summary=False, **kw,
            )  # fmt: skip

        with quiet_training():
            model = crop.train_crop_baselines(config, {"train": train}, trainer)
        total = sum(model.train_seconds.values())
        cpu = sum(model.train_cpu_seconds.values())
        for k, s in model.train_seconds.items():
            h = model.history[k]
            print(
                f"train {k:5s}: {config[k + '_steps']} steps {s:6.1f} s wall, {model.train_cpu_seconds[k]:6.1f} s "
                f"CPU ({model.train_cpu_seconds[k] / cpu:.0%}); loss first 10 {np.mean(h[:10]):.3f} -> last 10 "
                f"{np.mean(h[-10:]):.3f}"
            )
        print(f"train total: {total:.1f} s wall, {cpu:.1f} s CPU (one thread)")
        j = list(INTERIOR_14)
        for reg, fr in tests.items():
            out = model.predict(fr)
            status = out[crop.METHOD_MANO].params["status"]
            why = {
                n: int((status == v).any(axis=1).sum())
                for n, v in (("low score", crop.LOW_SCORE), ("bad box", crop.BAD_BOX), ("suppressed", crop.SUPPRESSED))
            }
            print(f"[{reg}] {len(fr)} frames")
            for name, res in out.items():
                ok = ~res.missed
                e2d = np.linalg.norm(res.keypoints2d[ok][:, :, j] - fr.keypoints2d[ok][:, :, j], axis=-1).mean()
                line = f"  {name}: missed {res.missed.mean():.0%} {why}; 2-D {e2d:.2f} px"
                if np.isfinite(res.keypoints3d[ok]).all() and ok.any():
                    al = align_two_hands_translation_scale(res.keypoints3d[ok][:, :, j], fr.keypoints3d[ok][:, :, j])
                    e3d = 1000 * np.linalg.norm(al - fr.keypoints3d[ok][:, :, j], axis=-1).mean()
                    rr = res.keypoints3d[ok] - res.keypoints3d[ok][:, :, :1]
                    gt_rr = fr.keypoints3d[ok] - fr.keypoints3d[ok][:, :, :1]
                    e_rr = 1000 * np.linalg.norm(rr[:, :, j] - gt_rr[:, :, j], axis=-1).mean()
                    line += f"; 3-D {e3d:.1f} mm (root-relative per hand, unaligned: {e_rr:.1f} mm)"
                det = res.params["detect_ms"]
                line += (
                    f"; runtime {res.runtime_ms.mean():.2f} ms/frame, detection {det.mean():.2f} ms "
                    f"({det.mean() / res.runtime_ms.mean():.0%})"
                )
                print(line)


if __name__ == "__main__":
    main()
