"""Defaults, metrics and curves of the chapter-7 paper (``html``). Cheap to import: no torch.

Spec rows are overrides on :data:`DEFAULTS`. Sections: ``data`` (the FreiHAND-like images,
:mod:`hands.papers.html.freihand`), ``texture`` (the synthetic scans and the texture PCA of 7.2,
:mod:`hands.papers.html.scans`, :mod:`.canonical`, :mod:`.pca`), ``model`` (the ResNet-34-style regressor of A.13,
:mod:`hands.papers.html.regressor`), ``loss`` (2-D / 3-D joint losses, L2 priors and the photometric loss of Eq.
7.7), ``train``, ``trainer``.
"""

from __future__ import annotations

DATA = {
    "image_px": 64,  # image side (FreiHAND: 224)
    "n_train": 256,  # training images (FreiHAND: 32,560 unaltered ones)
    "n_test": 64,  # test images
    "seed": 0,  # data seed of the test set (the training set follows the run seed)
}

TEXTURE = {
    "n_subjects": 51,  # scanned subjects (7.2.1), two hands each
    "texture_px": 32,  # texture side S
    "components": 20,  # PCA components the regressor predicts (at most 2 x n_subjects - 1)
    "shading_removal": True,  # 7.2.2
}

MODEL = {
    "width": 8,  # channels of the first ResNet stage (ResNet-34: 64)
    "blocks": (3, 4, 6, 3),  # basic blocks per stage (ResNet-34)
}

LOSS = {  # weights; 0 switches a term off
    "kp2d": 1.0,  # projected keypoints vs the 2-D annotation, crop-normalised units
    "kp3d": 100.0,  # root-relative keypoints, metres
    "shape": 1e-3,  # L2 prior on beta
    "pose": 1e-3,  # L2 prior on the articulation
    "texture": 1e-3,  # L2 prior on alpha / stddev
    "photometric": 1.0,  # Eq. 7.7 (0: the "w/o photometric" row)
}

TRAIN = {
    "steps": 2000,
    "batch_size": 16,
    "lr": 1e-3,  # Adam (A.13)
}

DEFAULTS = {
    "data": DATA,
    "texture": TEXTURE,
    "model": MODEL,
    "loss": LOSS,
    "train": TRAIN,
    "trainer": {},
}

RANGES = {
    "data.image_px": "[16, 512]",
    "data.n_train": "[1, inf)",
    "data.n_test": "[1, inf)",
    "texture.n_subjects": "[2, inf)",
    "texture.texture_px": "[8, 512]",
    "texture.components": "[1, inf)",
    "texture.shading_removal": (True, False),
    "model.width": "[1, inf)",
    "train.steps": "[1, inf)",
    "train.batch_size": "[1, inf)",
    "train.lr": "(0, inf)",
    **{f"loss.{k}": "[0, inf)" for k in LOSS},
}

METRICS = {
    "kp_error_cm": ("cm", "mean keypoint error after Procrustes with scale (FreiHAND's evaluation)"),
    "kp_auc": ("", "AUC of the keypoint PCK over 0-5 cm"),
    "mesh_error_cm": ("cm", "mean vertex error after Procrustes with scale"),
    "mesh_auc": ("", "AUC of the vertex PCK over 0-5 cm"),
    "f_at_5mm": ("", "F-score at 5 mm"),
    "f_at_15mm": ("", "F-score at 15 mm"),
}

CURVES: dict[str, str] = {}
