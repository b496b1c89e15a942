"""Probe the chapter-5 network: train on small make_sets data, measure on the two test sets (run on demand).

Usage: ``PYTHONPATH=src OMP_NUM_THREADS=1 nice -n 19 python benchmarks/probe_rgb2hands_net.py PX STEPS WIDTH [LR]
[JSON]`` where JSON is a dict merged into the row config (sections ``data``, ``model``, ``train``). Prints the
process CPU seconds of training and, per test set: IoU of seg class 1 (left) / 2 (right), hand-vs-background IoU, on
the true hand pixels the left-vs-right accuracy (``p_right > p_left`` agrees with the label) and the mean margin
``|p_left - p_right| / (p_left + p_right)`` (0: undecided), keypoint error (heatmap argmax vs ``keypoints2d`` of
``FIT_KP``, px), dense feature error (mean L2 on the ground-truth hand pixels, feature units), intra / inter mean
absolute error on labelled hand pixels (palm lengths), and the same errors of a constant prediction (dense 0.5,
depths 0) as the baseline measured in the same run.

Measured (2026-12-15, shared loaded 2-core machine, 64 px, width 8, 400 steps, lr 3e-3, ``seg_hand_weight`` 4;
test IoU L/R, hand IoU for tzionas | rgb2hands): ``data.zoom`` 1.0: 0.25/0.00, 0.45 | 0.31/0.00, 0.50; 1.6:
0.38/0.00, 0.73 | 0.40/0.00, 0.67; 2.0: 0.00/0.37, 0.62 | 0.00/0.33, 0.58 (rerun 0.67 | 0.71; 1200 steps 0.64 |
0.60); 96 px zoom 1: 0.23/0.00, 0.55 | 0.38/0.00, 0.58. Left-vs-right margin on the true hand pixels 0.01 at zoom
2 (train frames too): the segmentation stage never decides the chirality; hand size is not the cause.
"""

import json
import sys
import time

import lightning as L
import numpy as np
import torch

from hands.papers.rgb2hands.frames import FIT_KP
from hands.papers.rgb2hands.module import train_network
from hands.papers.rgb2hands.synthetic import make_sets

torch.set_num_threads(1)
px, steps, width = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
lr = float(sys.argv[4]) if len(sys.argv) > 4 else 1e-3
extra = json.loads(sys.argv[5]) if len(sys.argv) > 5 else {}
data = {
    "image_px": px,
    "n_train_sequences": 16,
    "train_frames": 40,
    "n_test_sequences": 2,
    "test_frames": 40,
    "seed": 0,
}
data.update(extra.get("data", {}))
t = time.time()
s = make_sets(data, "builtin", "/tmp/h5cache", 0)
print("data", round(time.time() - t, 1), "s wall", flush=True)
cfg = {
    "data": data,
    "model": {"width": width, **extra.get("model", {})},
    "train": {"steps": steps, "batch_size": 8, "lr": lr, "warmup_steps": 50, **extra.get("train", {})},
}
print("config", json.dumps(cfg), flush=True)
tr = L.Trainer(
    max_steps=steps, logger=False, enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False
)
c0 = time.process_time()
pred = train_network(cfg, {"train_synthetic": s["train_synthetic"], "train_reallike": s["train_reallike"]}, tr)
print("train", round(time.process_time() - c0, 1), "s CPU", flush=True)
ev = {"train_synthetic[:80]": s["train_synthetic"].subset(np.arange(0, len(s["train_synthetic"]), 8))}
ev.update({k: s[k] for k in ("test_tzionas", "test_rgb2hands")})
for name, f in ev.items():
    out = pred(f.rgb)
    seg = out.seg_prob.argmax(1)
    ious = [((seg == c) & (f.seg == c)).sum() / max(((seg == c) | (f.seg == c)).sum(), 1) for c in (1, 2)]
    hand_iou = ((seg > 0) & (f.seg > 0)).sum() / ((seg > 0) | (f.seg > 0)).sum()
    gh = f.seg > 0  # chirality on the true hand pixels, background ignored: left-vs-right accuracy and margin
    p_l, p_r = out.seg_prob[:, 1][gh], out.seg_prob[:, 2][gh]
    lr_acc = float(((p_r > p_l) == (f.seg[gh] == 2)).mean())
    lr_margin = float((np.abs(p_l - p_r) / np.maximum(p_l + p_r, 1e-9)).mean())
    n = len(f)
    am = out.heat.reshape(n, 12, -1).argmax(-1)
    uv = np.stack([am % px, am // px], -1)
    gt = f.keypoints2d[:, :, list(FIT_KP)].reshape(n, 12, 2)
    kp = float(np.linalg.norm(uv - gt, axis=-1).mean())
    hand = f.seg > 0
    lab = hand & f.label_mask.astype(bool)
    gd = np.moveaxis(f.dense, -1, 1)
    dense = float(np.linalg.norm(out.dense - gd, axis=1)[hand].mean())
    dense0 = float(np.linalg.norm(0.5 - gd, axis=1)[hand].mean())
    intra = float(np.abs(out.intra - f.intra)[lab].mean())
    inter = float(np.abs(out.inter - f.inter)[lab].mean())
    intra0, inter0 = float(np.abs(f.intra)[lab].mean()), float(np.abs(f.inter)[lab].mean())
    print(
        f"{name:20s} IoU L/R {ious[0]:.3f}/{ious[1]:.3f} hand {hand_iou:.3f} L-vs-R acc {lr_acc:.3f}"
        f" margin {lr_margin:.3f} kp {kp:.2f}px"
        f" dense {dense:.3f} (const {dense0:.3f}) intra {intra:.3f} ({intra0:.3f}) inter {inter:.3f} ({inter0:.3f})",
        flush=True,
    )
