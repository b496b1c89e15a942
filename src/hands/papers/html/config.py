"""Defaults, metrics and curves of the chapter-7 paper (``html``). Cheap to import: no torch.

Spec rows are overrides on :data:`DEFAULTS`. Sections: ``data`` (the FreiHAND-like images,
:mod:`hands.papers.html.freihand`), ``texture`` (the synthetic scans and the texture PCA of 7.2,
:mod:`hands.papers.html.scans`, :mod:`.canonical`, :mod:`.pca`), ``model`` (the ResNet-34-style regressor of A.13,
:mod:`hands.papers.html.regressor`), ``loss`` (2-D / 3-D joint losses, L2 priors and the photometric loss of Eq.
7.7), ``train``, ``trainer``; ``eval`` picks what a row runs (``eval.kind``: the regressor of Table A.2, or the
texture-model evaluation / the personalization robustness of Table 7.6, :mod:`hands.papers.html.fig76`) and
``personalize`` sets the robustness experiment of 7.3.1 / Fig. 7.9.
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

EVAL = {
    # what a row runs: "regressor" (Table A.2), "texture" (Fig. 7.6 / A.14 curves of the texture PCA, Table 7.6),
    # "personalize" (the robustness of the personalization of 7.3.1 / Fig. 7.9, Table 7.6)
    "kind": "regressor",
    # texture rows: the columns read the curves at k = max(1, round(k_frac (n - 1))) components, n = 2 n_subjects
    # textures (51 subjects: k = 10 of 101)
    "k_frac": 0.1,
    "n_samples": 200,  # texture rows: specificity samples (7.4.1: 200)
}

PERSONALIZE = {  # personalize rows (hands.papers.html.fig76); texture units are [0, 1] colours
    "method": "fit",  # "fit": ICP + Tikhonov alpha of Eq. 7.6 (the model); "direct": direct projection, no model
    "n_val": 2,  # held-out subjects after the PCA's texture.n_subjects on which w_reg is chosen (never scored)
    "n_test": 4,  # held-out subjects after the validation ones: the scored split (2 images each, one per hand)
    "image_px": 64,  # square input image side, pixels (focal length 1.25 image_px)
    "noise": 0.05,  # Gaussian image noise std, [0, 1] image units
    "corruption": 0.15,  # fraction of the hand's bounding box covered by random-coloured rectangles
    "init_offset_mm": 6.0,  # the start mesh (a regressor's) is shifted by this much in the image plane, mm
}

DEFAULTS = {
    "data": DATA,
    "texture": TEXTURE,
    "model": MODEL,
    "loss": LOSS,
    "train": TRAIN,
    "trainer": {},
    "eval": EVAL,
    "personalize": PERSONALIZE,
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
    "eval.kind": ("regressor", "texture", "personalize"),
    "eval.k_frac": "(0, 1]",
    "eval.n_samples": "[1, inf)",
    "personalize.method": ("fit", "direct"),
    "personalize.n_val": "[1, inf)",
    "personalize.n_test": "[1, inf)",
    "personalize.image_px": "[16, 512]",
    "personalize.noise": "[0, inf)",
    "personalize.corruption": "[0, 0.9]",
    "personalize.init_offset_mm": "[0, inf)",
}

METRICS = {
    "kp_error_cm": ("cm", "mean keypoint error after Procrustes with scale (FreiHAND's evaluation)"),
    "kp_auc": ("", "AUC of the keypoint PCK over 0-5 cm"),
    "mesh_error_cm": ("cm", "mean vertex error after Procrustes with scale"),
    "mesh_auc": ("", "AUC of the vertex PCK over 0-5 cm"),
    "f_at_5mm": ("", "F-score at 5 mm"),
    "f_at_15mm": ("", "F-score at 15 mm"),
    # Table 7.6, texture rows: Fig. 7.6 read at k = eval.k_frac of the components; errors in [0, 1] colour units
    "explained_variance": ("", "fraction of the training variance explained by the first k components (Fig. 7.6)"),
    "generalization_mad": ("", "leave-one-subject-out reconstruction MAD with k components, [0, 1] colour units"),
    "specificity_mad": ("", "MAD of k-component model samples to the nearest training texture, [0, 1] units"),
    "texture_level": ("", "texture rows (diagnostic, no column): mean colour of the textures over the atlas, [0, 1]"),
    # Table 7.6, personalize rows: held-out subjects, against their canonical texture, [0, 1] colour units
    "completion_mad": ("", "MAD of the complete texture over the atlas (direct projection's unseen texels: the mean)"),
    "seen_mad": ("", "MAD on the texels direct projection sees (fully visible triangles of the start mesh)"),
}

CURVES: dict[str, str] = {
    "compactness": "texture rows: explained variance fraction vs the number of components k (Fig. 7.6 left)",
    "generalization": "texture rows: leave-one-subject-out MAD vs k, k <= n - 3 ([0, 1] units; Fig. 7.6 middle)",
    "specificity": "texture rows: MAD of the samples to the nearest training texture vs k (Fig. 7.6 right)",
    "w_reg_validation": "personalize rows: completion MAD on the validation subjects vs the Tikhonov weight w_reg",
}
