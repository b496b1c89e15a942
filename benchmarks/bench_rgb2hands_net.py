"""Benchmark of the chapter-5 network (thesis 5.4.2; the thesis trains 400k iterations on a GPU).

Prints, for image sizes 64 and 128 px, U-Net base widths 8 and 16 and 1 / 2 intra-op threads:

* one training step (forward of the four U-Nets, the five loss terms, backward, Adam) at batch 8, ms;
* inference (:class:`~hands.papers.rgb2hands.module.Predictor`, eval mode, batches of 8), ms per frame;

with the ratio of each against the baseline (64 px, width 8, 1 thread) measured in the same run, and the
parameter count. The batches are random tensors of the right shapes (the cost does not depend on the values).
Median of ``--repeats`` runs after one warm-up. On a shared machine, run under ``nice`` and say so.

Run: ``python benchmarks/bench_rgb2hands_net.py [--repeats R] [--sizes 64 128] [--widths 8 16] [--threads 1 2]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from hands.papers.rgb2hands.module import Predictor, RGB2HandsModule, loss_terms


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 128])
    ap.add_argument("--widths", type=int, nargs="+", default=[8, 16])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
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
