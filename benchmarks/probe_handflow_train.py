"""Probe HandFlowNet's training on tiny generated crops: the weighted loss terms before / after, seconds per step.

Usage: ``PYTHONPATH=src OMP_NUM_THREADS=1 nice -n 19 python benchmarks/probe_handflow_train.py [STEPS] [HEAD ...]``
(default 100 steps, head ``flow``). The crops are random images of the frames of one generated motion (4 distinct
frames x 2 copies, 32 px, the ground truth alone as annotation): the images carry no information, so the probe
measures how the terms of Eq. 6.3 compare in size under A.7's weights and that each head's loss goes down (fitting
the mean pose), not accuracy. Prints per head ``λ_k L_k`` of every term on a fixed batch at initialisation and after
training, and the process CPU seconds per step (the machine may be loaded: compare heads within one run).
"""

import sys
import time

import lightning as L
import numpy as np
import torch

from hands.data.motion import MotionConfig, generate_motion
from hands.models.camera import project
from hands.papers.handflow.frames import HandFlowFrames
from hands.papers.handflow.losses import loss_terms
from hands.papers.handflow.module import CropSet, HandFlowModule, initialize_head, train_handflow

torch.set_num_threads(1)
steps = int(sys.argv[1]) if len(sys.argv) > 1 else 100
heads = sys.argv[2:] or ["flow"]
px = 32
motion = generate_motion(0, MotionConfig(regime="rgb2hands", n_frames=40))
idx = np.repeat([0, 13, 26, 39], 2)
n = len(idx)
flip = slice(None, None, -1)
K = np.repeat(motion.camera.resized(px, px).K[None].astype(np.float32), n, axis=0)
joints = motion.keypoints[idx][:, flip].astype(np.float32)
rng = np.random.default_rng(0)
frames = HandFlowFrames(
    rgb=rng.integers(0, 256, (n, px, px, 3), dtype=np.uint8),
    K=K,
    world_from_camera=np.repeat(np.eye(4, dtype=np.float32)[None], n, axis=0),
    betas=np.repeat(motion.betas[None], n, axis=0)[:, flip].astype(np.float32),
    global_orient=motion.global_orient[idx][:, flip].astype(np.float32),
    pose=motion.pose[idx][:, flip].astype(np.float32),
    transl=motion.transl[idx][:, flip].astype(np.float32),
    joints3d=joints,
    joints2d=project(joints.astype(np.float64), K[:, None, None].astype(np.float64)).astype(np.float32),
    visible=np.ones((n, 2, 21), bool),
    valid=np.ones((n, 2, 21), bool),
    depth=np.zeros((n, px, px), np.float32),
    seg=np.zeros((n, px, px), np.uint8),
    frame=idx.astype(np.int64),
    view=np.zeros(n, np.int64),
    sequence=np.zeros(n, np.int64),
    meta={},
)
for head in heads:
    cfg = {
        "model": {"feat_dim": 32, "width": 8, "n_stages": 3, "flow_blocks": 4, "flow_hidden": 64, "head": head},
        "train": {"steps": steps, "batch_size": 8, "lr": 1e-3},
    }
    torch.manual_seed(0)
    probe = HandFlowModule(cfg)
    crops = CropSet(frames, None, probe.hand_model)
    batch = crops.batch(np.arange(n))

    def weighted(net, batch=batch, probe=probe):
        with torch.no_grad():
            t = loss_terms(net, batch, probe.hand_model, probe.weights, torch.Generator().manual_seed(0))
        return {k: probe.weights[k] * float(v) for k, v in t.items()}

    initialize_head(probe.net.head, batch["psi"][:, 0], probe.net.encoder(batch["rgb"]))
    before = weighted(probe.net)
    trainer = L.Trainer(
        max_steps=steps, logger=False, enable_checkpointing=False, enable_progress_bar=False,
        enable_model_summary=False, accelerator="cpu", devices=1,
    )  # fmt: skip
    torch.manual_seed(0)
    t0 = time.process_time()
    pred = train_handflow(cfg, frames, None, trainer)
    sec = (time.process_time() - t0) / steps
    after = weighted(pred.net)
    print(f"{head}: {sec * 1e3:.1f} ms CPU/step")
    for k in before:
        print(f"  {k:7s} λL before {before[k]:10.4g}  after {after[k]:10.4g}")
    print(f"  total   before {sum(before.values()):10.4g}  after {sum(after.values()):10.4g}")
