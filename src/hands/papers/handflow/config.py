"""Defaults, metrics and curves of the chapter-6 paper (``handflow``). Cheap to import: no torch.

Spec rows are overrides on :data:`DEFAULTS`. Sections: ``data`` (the synthetic InterHand-like multi-view crops,
:mod:`hands.papers.handflow.synthetic`), ``multihands`` (the plausible-annotation generator of 6.3 / A.8,
:mod:`hands.papers.handflow.multihands`), ``model`` (the method: HandFlowNet or a baseline of A.10, and the
network sizes), ``loss`` (every term of Eq. 6.3 switchable, weights of A.7), ``train``, ``eval``, ``trainer``.

Rows of the four tables that share a trained model (``data``, ``multihands``, ``model``, ``loss``, ``train`` and the
seed equal) train it once (:func:`hands.papers.sharing.shared_model`); ``eval`` only changes how it is scored.
"""

from __future__ import annotations

DATA = {  # hands.papers.handflow.synthetic.DATA_DEFAULTS has the generator's other keys (camera rig, look, ...)
    "image_px": 64,  # side of the square crops (a multiple of 16; the thesis: 334-px crops resized to 224)
    "n_train_sequences": 8,  # training sequences (two-hand motions; the training split follows the run seed)
    "n_test_sequences": 2,  # test sequences (disjoint from the training ones, fixed by data.seed)
    "frames_per_sequence": 8,  # two-hand frames per sequence (5 fps)
    "n_views": 8,  # calibrated cameras per frame (InterHand2.6M has up to 140)
    "seed": 0,  # data seed of the test split
}

MULTIHANDS = {  # hands.papers.handflow.multihands.MULTIHANDS_DEFAULTS has the generator's other keys
    "n_train": 10,  # plausible annotations per training crop (0: the ground truth alone)
    "n_test": 100,  # plausible annotations per test crop (the thesis: 100)
    "train": True,  # L_nll / L_DetMag over every training annotation ("w.o. MultiHands": the ground truth only)
}

MODEL = {  # hands.papers.handflow.module.DEFAULTS["model"] documents every key
    "head": "flow",  # "flow" (HandFlowNet); baselines of A.10: "vae", "gaussian", "mc_dropout",
    #                  "deterministic_flow" (the flow at z = 0: InterNet stand-in), "deterministic_mlp" (Fan et al.)
    "width": 16,  # base channels of the image encoder (a small ResNet in place of ResNet-50)
    "feat_dim": 128,  # the image feature v (the thesis: 2048)
    "flow_blocks": 8,  # GLOW blocks (ActNorm, invertible linear, affine coupling)
    "flow_hidden": 256,  # coupling MLP width
    "dropout": 0.0,  # dropout in the coupling MLPs (MC-dropout: its own p = 0.5, A.10)
}

LOSS = {  # weights of A.7 (0 / false switches a term off); hands.papers.handflow.losses
    "nll": 1e-3,
    "detmag": 1e-3,
    "psi": 1.25e-3,
    "j3d": 1e2,
    "j2d": 1e-1,
    "theta": 1e-1,
    "kl": 4e-4,  # the VAE baseline's KL weight (A.10)
}

TRAIN = {  # the batch stream's seed is the run seed
    "steps": 2000,
    "batch_size": 16,
    "lr": 1e-4,  # AdamW (A.7)
    "weight_decay": 1e-4,  # AdamW (A.7)
}

EVAL = {
    "n_samples": 100,  # samples per crop (6.4.4: 100 samples vs 100 annotations)
    "annotation": "closest",  # Table 6.1: score against the "closest" or the "farthest" plausible annotation
    "select": "best",  # Table A.1: "best" of the samples per metric, or the "mode" f_v(0)
    "view": "none",  # view selection row (6.4.8): "none", "best", "average", "worst", "best_pair", "worst_pair"
}

DEFAULTS = {
    "data": DATA,
    "multihands": MULTIHANDS,
    "model": MODEL,
    "loss": LOSS,
    "train": TRAIN,
    "eval": EVAL,
    "trainer": {},
}

HEADS = ("flow", "vae", "gaussian", "mc_dropout", "deterministic_flow", "deterministic_mlp")

RANGES = {
    "data.image_px": "[16, 512]",
    "data.n_train_sequences": "[1, inf)",
    "data.n_test_sequences": "[1, inf)",
    "data.frames_per_sequence": "[1, inf)",
    "data.n_views": "[1, inf)",
    "multihands.n_train": "[0, inf)",
    "multihands.n_test": "[1, inf)",
    "multihands.train": (True, False),
    "model.head": HEADS,
    "model.width": "[1, inf)",
    "model.feat_dim": "[1, inf)",
    "model.flow_blocks": "[1, inf)",
    "model.flow_hidden": "[1, inf)",
    "model.dropout": "[0, 1)",
    "train.steps": "[1, inf)",
    "train.batch_size": "[1, inf)",
    "train.lr": "(0, inf)",
    "train.weight_decay": "[0, inf)",
    "eval.n_samples": "[2, inf)",
    "eval.annotation": ("closest", "farthest"),
    "eval.select": ("best", "mode"),
    "eval.view": ("none", "best", "average", "worst", "best_pair", "worst_pair"),
    **{f"loss.{k}": "[0, inf)" for k in ("nll", "detmag", "psi", "j3d", "j2d", "theta", "kl")},
}

METRICS = {
    "mmd_global": ("MMD²", "Eq. A.6 MMD² of the samples vs the accepted annotations, no alignment (Table 6.2/6.3)"),
    "mmd_rrr": ("MMD²", "MMD², joints relative to the right wrist"),
    "mmd_rr": ("MMD²", "MMD², each hand relative to its own wrist"),
    "sample_std_mm": ("mm", "mean standard deviation of the sampled joint positions (6.4.6)"),
    "cross_global": (
        "",
        "the cross term k_xy of Eq. A.6 (Global): kernel-averaged mean k(sample, annotation); ~0 = "
        "the samples are beyond every kernel's reach and MMD² only measures the spread of each set",
    ),
    "cross_rrr": ("", "the cross term k_xy of Eq. A.6, RRR"),
    "ann_global_mm": ("mm", "Table 6.1: MPJPE (Global) of the mode vs the closest/farthest annotation"),
    "ann_rrr_mm": ("mm", "Table 6.1: MPJPE (RRR) vs the closest/farthest annotation"),
    "ann_rr_occluded_mm": ("mm", "Table 6.1: RR* = root-relative MPJPE over occluded joints"),
    "mpjpe_global_mm": ("mm", "Table A.1: MPJPE (Global) vs the ground truth, best sample or mode (eval.select)"),
    "mpjpe_rrr_mm": ("mm", "Table A.1: MPJPE (RRR) vs the ground truth"),
    "mpjpe_rr_mm": ("mm", "Table A.1: MPJPE (RR) vs the ground truth"),
    "regret_mm": ("mm", "6.4.8: MPJPE regret of the view (pair) chosen by eval.view (None when eval.view = none)"),
    "multihands_acceptance": ("", "MultiHands: accepted / proposed annotations"),
    "multihands_per_s": ("1/s", "MultiHands: accepted annotations per second"),
    "predict_ms_per_crop": ("ms", "mode + samples of one test crop (CPU)"),
}

CURVES: dict[str, str] = {}
