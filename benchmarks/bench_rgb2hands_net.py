"""Benchmark of the chapter-5 network (thesis 5.4.2; the thesis trains 400k iterations on a GPU).

Prints, for image sizes 64 and 128 px, U-Net base widths 8 and 16 and 1 / 2 intra-op threads:

* one training step (forward of the four U-Nets, the five loss terms, backward, Adam) at batch 8, ms;
* inference (:class:`~hands.papers.rgb2hands.module.Predictor`, eval mode, batches of 8), ms per frame;

with the ratio of each against the baseline (64 px, width 8, 1 thread) measured in the same run, and the
parameter count. The batches are random tensors of the right shapes (the cost does not depend on the values).
Median of ``--repeats`` runs after one warm-up. On a shared machine, run under ``nice`` and say so.

``--learn STEPS`` instead trains one network (``--sizes`` / ``--widths`` first value, 1 thread) for STEPS steps on
rendered frames of ``--train-seqs`` motions and prints the held-out quality every ``--every`` steps: left / right
segmentation IoU, the 2-D error of the heatmap maxima (px, all 12 keypoints), the dense-feature error and the
intra / inter depth errors (RMS, palm lengths) on ground-truth hand pixels, and the wall time. The frames are a
stand-in for the synthetic set (:mod:`hands.papers.rgb2hands.synthetic`): depth-shaded skin of a random tone per
sequence over smooth random backgrounds.

Run: ``python benchmarks/bench_rgb2hands_net.py [--repeats R] [--sizes 64 128] [--widths 8 16] [--threads 1 2]``,
``python benchmarks/bench_rgb2hands_net.py --learn 600 --sizes 64 --widths 8``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from hands.papers.rgb2hands.module import NetOutput, Predictor, RGB2HandsModule, loss_terms


def _batch(b: int, px: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
    t = lambda *s: torch.from_numpy(rng.random(s, dtype=np.float32))  # noqa: E731
    return {
        "rgb": t(b, 3, px, px),
        "seg": torch.from_numpy(rng.integers(0, 3, (b, px, px))),
        "dense": t(b, 3, px, px),
        "heat": t(b, 12, px, px),
        "intra": t(b, px, px),
        "inter": t(b, px, px),
        "mask": torch.ones(b, px, px, dtype=torch.bool),
    }


def _median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1000.0)
    return statistics.median(times)


def measure(px: int, width: int, threads: int, repeats: int, batch: int = 8) -> dict[str, float]:
    """``train_ms`` per step at ``batch``, ``infer_ms`` per frame, ``params``."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    module = RGB2HandsModule({"model": {"width": width}})
    opt = torch.optim.Adam(module.net.parameters(), lr=1e-3)
    b = _batch(batch, px, rng)

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        loss = module.total_loss(loss_terms(module(b["rgb"]), b))
        loss.backward()
        opt.step()

    train_ms = _median_ms(step, repeats)
    pred = Predictor(module.net, module.config["model"], batch_size=batch)
    rgb = rng.integers(0, 256, (batch, px, px, 3), dtype=np.uint8)
    infer_ms = _median_ms(lambda: pred(rgb), repeats) / batch
    return {"train_ms": train_ms, "infer_ms": infer_ms, "params": sum(p.numel() for p in module.net.parameters())}


def render_frames(seed: int, n: int, px: int, stride: int = 3):
    """``n`` frames (every ``stride``-th of a motion) of motion ``seed`` at ``px``: a stand-in training set."""
    from hands.data.motion import MotionConfig, default_camera, generate_motion
    from hands.models.camera import project
    from hands.models.keypoints import palm_length
    from hands.models.two_hands import TwoHandModel
    from hands.papers.rgb2hands.frames import TwoHandFrames
    from hands.render.two_hands import dense_features, render_two_hands

    regime = ("rgb2hands", "tzionas")[seed % 2]
    motion = generate_motion(seed, MotionConfig(regime=regime, n_frames=n * stride))
    cam = default_camera().resized(px, px)
    model = TwoHandModel(dtype=torch.float64)
    faces = (model.left.faces.numpy(), model.right.faces.numpy())
    feats = dense_features(model.right)
    rng = np.random.default_rng(1000 + seed)
    skin = rng.uniform([0.45, 0.3, 0.2], [0.95, 0.75, 0.6])
    idx = np.arange(0, n * stride, stride)
    kp3 = motion.keypoints[idx].astype(np.float64)
    palm = palm_length(kp3)
    f: dict[str, list] = {k: [] for k in ("rgb", "seg", "dense", "intra", "inter", "depth", "sigma")}
    for t, j in enumerate(idx):
        maps = render_two_hands(motion.vertices[j], faces, cam.K, px, px, feats, kp3[t, :, 0])
        hand = maps.seg.astype(np.int64) - 1
        fg = hand >= 0
        p = np.where(fg, palm[t][np.clip(hand, 0, 1)], 1.0)
        coarse = rng.random((4, 4, 3))
        bg = np.kron(coarse, np.ones((px // 4, px // 4, 1))) * 0.7 + 0.3 * rng.random((px, px, 3))
        shade = np.clip(1.0 - 4.0 * maps.rel_depth_m / 0.1, 0.4, 1.3)[..., None]
        img = np.where(fg[..., None], skin * shade * (1 + 0.05 * (hand[..., None] == 1)), bg)
        f["rgb"].append((np.clip(img, 0, 1) * 255).astype(np.uint8))
        f["seg"].append(maps.seg)
        f["dense"].append(maps.dense.astype(np.float32))
        f["intra"].append((maps.rel_depth_m / p).astype(np.float32))
        f["inter"].append((maps.inter_m / p).astype(np.float32))
        f["depth"].append(maps.depth.astype(np.float32))
        pv = project(motion.vertices[j], cam.K)
        f["sigma"].append((0.07 * (pv.max(axis=1) - pv.min(axis=1)).max(axis=-1)).astype(np.float32))
    return TwoHandFrames(
        rgb=np.stack(f["rgb"]), seg=np.stack(f["seg"]).astype(np.uint8), dense=np.stack(f["dense"]),
        intra=np.stack(f["intra"]), inter=np.stack(f["inter"]), label_mask=np.ones((n, px, px), dtype=bool),
        depth=np.stack(f["depth"]), K=np.repeat(cam.K[None], n, axis=0), keypoints3d=kp3,
        keypoints2d=project(kp3, cam.K), occluded=np.zeros((n, 2, 21), dtype=bool), heat_sigma=np.stack(f["sigma"]),
        betas=np.broadcast_to(motion.betas, (n, *motion.betas.shape)).copy(), pose=motion.pose[idx],
        global_orient=motion.global_orient[idx], transl=motion.transl[idx], palm=palm,
        sequence=np.full(n, seed, dtype=np.int64), frame=idx.astype(np.int64), annotated=np.ones(n, dtype=bool),
    )  # fmt: skip


def quality(out, frames) -> dict[str, float]:
    """Quality of a :class:`~hands.papers.rgb2hands.module.NetOutput` on ``frames`` (the module docstring)."""
    from hands.papers.rgb2hands.frames import FIT_KP

    seg = out.seg
    res = {}
    for c, name in ((1, "iou_left"), (2, "iou_right")):
        inter = ((seg == c) & (frames.seg == c)).sum()
        union = ((seg == c) | (frames.seg == c)).sum()
        res[name] = float(inter / max(union, 1))
    n, _, h, w = out.heat.shape
    flat = out.heat.reshape(n, 12, -1).argmax(-1)
    peaks = np.stack([flat % w, flat // w], axis=-1)
    gt = frames.keypoints2d[:, :, list(FIT_KP)].reshape(n, 12, 2)
    res["kp_px"] = float(np.linalg.norm(peaks - gt, axis=-1).mean())
    hand = frames.seg > 0
    res["dense"] = float(np.linalg.norm(np.moveaxis(out.dense, 1, -1) - frames.dense, axis=-1)[hand].mean())
    res["intra"] = float(np.sqrt(((out.intra - frames.intra)[hand] ** 2).mean()))
    res["inter"] = float(np.sqrt(((out.inter - frames.inter)[hand] ** 2).mean()))
    return res


def learn(steps: int, px: int, width: int, every: int, n_seq: int, batch: int, per_seq: int = 20) -> None:
    """Train for ``steps`` steps (one thread) and print the held-out quality every ``every`` steps."""
    from hands.papers.rgb2hands.batches import TrainBatches
    from hands.papers.rgb2hands.frames import TwoHandFrames

    torch.set_num_threads(1)
    torch.manual_seed(0)
    t0 = time.perf_counter()
    train = TwoHandFrames.concatenate([render_frames(s, per_seq, px, stride=60 // per_seq) for s in range(n_seq)])
    test = TwoHandFrames.concatenate([render_frames(100 + s, 10, px) for s in range(2)])
    print(f"data: {len(train)} training / {len(test)} test frames at {px} px in {time.perf_counter() - t0:.0f} s")
    config = {"model": {"width": width}, "train": {"steps": steps, "batch_size": batch, "warmup_steps": 50}}
    module = RGB2HandsModule(config)
    opt_conf = module.configure_optimizers()
    opt, sched = opt_conf["optimizer"], opt_conf["lr_scheduler"]["scheduler"]
    stream = TrainBatches({"train_synthetic": train}, batch_size=batch, seed=0)
    oracle = quality(NetOutput.from_frames(test), test)
    print("oracle (ground truth):", {k: round(v, 3) for k, v in oracle.items()})
    t0 = time.perf_counter()
    for step in range(steps):
        module.net.train()
        b = stream.batch(step)
        opt.zero_grad(set_to_none=True)
        terms = loss_terms(module(b["rgb"]), b)
        module.total_loss(terms).backward()
        opt.step()
        sched.step()
        if (step + 1) % every == 0 or step + 1 == steps:
            q = quality(Predictor(module.net, module.config["model"])(test.rgb), test)
            module.net.requires_grad_(True)
            loss = {k: round(float(v.detach()), 4) for k, v in terms.items()}
            print(f"step {step + 1:5d} {time.perf_counter() - t0:6.0f} s", {k: round(v, 3) for k, v in q.items()}, loss)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 128])
    ap.add_argument("--widths", type=int, nargs="+", default=[8, 16])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--learn", type=int, default=0, help="train this many steps and print the held-out quality")
    ap.add_argument("--every", type=int, default=100)
    ap.add_argument("--train-seqs", type=int, default=6)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--frames-per-seq", type=int, default=20, help="training frames per motion (of 60)")
    args = ap.parse_args()
    if args.learn:
        learn(args.learn, args.sizes[0], args.widths[0], args.every, args.train_seqs, args.batch, args.frames_per_seq)
        return
    rows = []
    for px in args.sizes:
        for width in args.widths:
            for threads in args.threads:
                rows.append((px, width, threads, measure(px, width, threads, args.repeats)))
    base = rows[0][3]
    print(f"baseline: {rows[0][0]} px, width {rows[0][1]}, {rows[0][2]} thread(s); batch 8; median of {args.repeats}")
    print(f"{'px':>4} {'width':>5} {'thr':>3} {'params':>8} {'train ms/step':>13} {'x base':>6} "
          f"{'infer ms/frame':>14} {'x base':>6} {'steps/4 min':>11}")  # fmt: skip
    for px, width, threads, r in rows:
        print(
            f"{px:>4} {width:>5} {threads:>3} {r['params']:>8} {r['train_ms']:>13.1f} "
            f"{r['train_ms'] / base['train_ms']:>6.2f} {r['infer_ms']:>14.2f} {r['infer_ms'] / base['infer_ms']:>6.2f} "
            f"{int(240_000 / r['train_ms']):>11}"
        )


if __name__ == "__main__":
    main()
