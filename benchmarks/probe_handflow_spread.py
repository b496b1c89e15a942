"""Probe HandFlowNet's accuracy and the spread of its samples on generated crops (32 px, the ground truth alone).

Usage: ``PYTHONPATH=src OMP_NUM_THREADS=1 nice -n 19 python benchmarks/probe_handflow_spread.py N_SEQ FRAMES VIEWS
STEPS ['{"loss": {"j2d_units": "normalised"}}']`` (e.g. ``64 2 4 600``; the JSON overrides the data / model / train
/ loss sections). Trains one model (flow head by default) on ``N_SEQ x FRAMES x VIEWS`` crops and prints one JSON
line: train / test MPJPE of the mode (Global, RR, wrist depth error; mm), the samples' mean joint std (mm), MMD²
(Global, RRR, RR) and best-of-50 MPJPE against 20 MultiHands annotations of the 2 test sequences, and the seconds
spent on data and training (the machine may be loaded). Data and annotations are cached under ``.hands/probe``.
The chapter-6 note's comparison of ``loss.j2d_units`` and ``ln s`` came from this script.
"""

import json
import sys
import time

import lightning as L
import numpy as np
import torch

from hands.models.two_hands import TwoHandModel
from hands.papers.handflow import evaluate as ev
from hands.papers.handflow.module import train_handflow
from hands.papers.handflow.multihands import make_annotations
from hands.papers.handflow.synthetic import make_frames

torch.set_num_threads(1)
CACHE = ".hands/probe"
n_seq, frames, views, steps = (int(a) for a in sys.argv[1:5])
extra = json.loads(sys.argv[5]) if len(sys.argv) > 5 else {}
data = {
    "image_px": 32,
    "n_train_sequences": n_seq,
    "frames_per_sequence": frames,
    "n_views": views,
    "n_test_sequences": 2,
    "seed": 0,
}
data.update(extra.get("data", {}))
t0 = time.time()
sets = make_frames(data, "builtin", CACHE, seed=0)
model = TwoHandModel("builtin")
test = sets["test"]
ann = make_annotations(test, 20, {}, model, seed=0, cache_dir=CACHE)
t_data = time.time() - t0
cfg = {
    "data": {"image_px": 32},
    "model": {"width": 16, "feat_dim": 128, "flow_blocks": 4, "flow_hidden": 128, **extra.get("model", {})},
    "train": {"steps": steps, "batch_size": 16, "lr": 1e-3, **extra.get("train", {})},
    "loss": extra.get("loss", {}),
}
trainer = L.Trainer(
    max_steps=steps,
    logger=False,
    enable_checkpointing=False,
    enable_progress_bar=False,
    enable_model_summary=False,
    accelerator="cpu",
    devices=1,
)
t0 = time.time()
torch.manual_seed(0)
pred = train_handflow(cfg, sets["train"], None, trainer)
t_train = time.time() - t0


def errs(f, idx):
    m = pred.mode(f.rgb[idx], f.K[idx])
    gt = f.joints3d[idx]
    g = 1000 * np.linalg.norm(m - gt, axis=-1).mean()
    rr = 1000 * np.linalg.norm((m - m[:, :, :1]) - (gt - gt[:, :, :1]), axis=-1).mean()
    dz = 1000 * np.abs(m[..., 0, 2] - gt[..., 0, 2]).mean()
    return g, rr, dz


tr = sets["train"]
i_tr = np.linspace(0, len(tr) - 1, 64).astype(int)
i_te = np.arange(len(test))
s = pred.sample(test.rgb, test.K, 50, seed=0)
mode = pred.mode(test.rgb, test.K)
head = cfg["model"].get("head", "flow")
sc = ev.score_distribution(
    None if head.startswith("det") else s, mode, ann.joints3d, ann.accepted, test.visible, test.valid
)
print(
    json.dumps(
        {
            "n_seq": n_seq,
            "frames": frames,
            "views": views,
            "steps": steps,
            "extra": extra,
            "n_train": len(tr),
            "t_data": round(t_data),
            "t_train": round(t_train),
            "train_G_RR_dz": [round(x) for x in errs(tr, i_tr)],
            "test_G_RR_dz": [round(x) for x in errs(test, i_te)],
            "std": round(sc["mean_std_mm"], 1),
            "mmd": [round(sc[k], 3) for k in ("mmd2_global", "mmd2_rrr", "mmd2_rr")],
            "best": [round(sc[k]) for k in ("best_global_mm", "best_rr_mm")],
            "ann_min_max_global": [round(sc["min_global_mm"]), round(sc["max_global_mm"])],
        }
    )
)
