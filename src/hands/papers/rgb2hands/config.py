"""Defaults, metrics and curves of the chapter-5 paper (``rgb2hands``). Cheap to import: no torch.

Spec rows are overrides on :data:`DEFAULTS`. Sections: ``data`` (synthetic / real-like training sets and the two
test sets, :mod:`hands.papers.rgb2hands.synthetic`), ``model`` (the method and the multi-task network, 5.4),
``train`` (its optimisation), ``fit`` (the fitter: every energy term of 5.3 switchable, weights of A.5 in
:class:`hands.papers.rgb2hands.fitter.FitterConfig`), ``crop`` / ``depth`` (the baselines), ``eval``, ``trainer``.
"""

from __future__ import annotations

DATA = {
    "image_px": 64,  # side of the square frames (a multiple of 16; the camera is default_camera() resized)
    "synthetic": True,  # train on the synthetic two-hand sequences (5.5 "Synthetic Data")
    "reallike": True,  # train on the real-like composited sequences with tracker labels (5.5 "Real Data", A.3-A.4)
    "n_train_sequences": 8,  # training sequences per training set
    "train_frames": 40,  # frames per training sequence
    "n_test_sequences": 4,  # sequences per test set (TZIONAS-like, RGB2HANDS-like)
    "test_frames": 40,  # frames per test sequence (every 5th is annotated)
    "seed": 0,  # data seed of the test sets (fixed for every row and training seed)
    "zoom": 1.0,  # scene camera focal-length factor for every set (1 = default_camera(); synthetic.scene_camera)
}

MODEL = {
    "method": "proposed",  # "proposed": network + fitter; "oracle": fitter on ground-truth maps;
    #                        "crop_mano" / "crop_2d": crop baselines; "depth_realtime" / "depth_offline"
    "width": 8,  # base channels of every U-Net (hands.papers.rgb2hands.network)
    # loss weights (the thesis gives none: comparable magnitude at initialisation, hands.papers.rgb2hands.module)
    "w_seg": 1.0,
    "w_dense": 2.0,
    "w_heat": 250.0,
    "w_intra": 2.0,
    "w_inter": 0.5,
    "seg_hand_weight": 1.0,  # CE weight of the two hand classes vs the background (module.py)
    "seg_lr_weight": 0.0,  # weight of the extra left-vs-right CE on the hand pixels (module.py)
    "coords": False,  # CoordConv input channels (network.py)
}

TRAIN = {  # the batch stream's seed is the run seed
    "steps": 2000,
    "batch_size": 8,
    "lr": 1e-3,  # Adam, beta1 0.9 (5.4.2)
    "warmup_steps": 100,  # linear warm-up, then half-cosine decay to 0 ("schedule": "cosine") or "constant"
    "schedule": "cosine",
    "augment": True,  # colour jitter + a horizontal flip that swaps the hands (hands.papers.rgb2hands.batches)
}

FIT = {
    "dense": True,  # Phi_dense (Eq. 5.4)
    "sil": True,  # Phi_sil (Eq. 5.5)
    "key": True,  # Phi_key (Eq. 5.6)
    "intra": True,  # Phi_intra (Eq. 5.7)
    "inter": True,  # Phi_inter (Eq. 5.8)
    "overlap": True,  # Omega_overlap (Eq. 5.11)
    "scale": True,  # Omega_scale (Eq. 5.12)
    "temporal": True,  # the temporal part of Omega_0 (Eq. 5.10): "w.o. smoothing" switches it off
    "prior": True,  # shape Tikhonov, thresholded pose and left/right symmetry of Omega_0 (Eq. 5.10)
    "iterations": 10,  # LM iterations per frame (5.3.5)
    "init_iterations": 5,  # LM iterations per rotation candidate on a sequence's first frame
    "recovery": True,  # automatic error recovery (A.6)
    "fit_vertices": 200,  # vertices per hand in the dense / silhouette / intra terms (a CPU speed choice)
}

CROP: dict = {  # the one home of these defaults (crop.py)
    # hand detector (full image)
    "det_width": 16,  # channels of the first layer (then 2x, 2x)
    "det_steps": 900,  # optimiser steps
    "det_batch": 16,  # frames per step
    "det_lr": 2e-3,  # Adam learning rate (half-cosine decay to 0 over the steps, for every network)
    "det_conf": 0.2,  # heatmap peak (sigmoid) a hand needs to be detected
    "det_nms_iou": 0.5,  # two boxes overlapping more than this are one hand (the weaker is dropped)
    "det_candidates": 4,  # heatmap peaks considered per frame
    "det_min_size": 0.03,  # sanity: box size >= this x the image's longer edge
    "det_max_size": 0.9,  # sanity: box size <= this x the image's longer edge
    # crops
    "crop_px": 48,  # crop edge, pixels (a multiple of 8)
    "crop_scale": 1.5,  # crop side = this x the box size (the box is the tight keypoint box's longer edge)
    "crop_jitter_shift": 0.08,  # training crops: centre += N(0, this x size) per axis
    "crop_jitter_scale": 0.08,  # training crops: size x exp(N(0, this))
    # crop 2-D heatmap detector (OpenPose style)
    "kp_width": 16,
    "kp_steps": 500,
    "kp_batch": 32,  # crops per step
    "kp_lr": 2e-3,
    "kp_sigma": 1.0,  # Gaussian radius of the target heatmaps, output cells (= 2 crop pixels)
    # crop MANO regression (Boukhayma et al. style)
    "mano_width": 16,
    "mano_steps": 900,
    "mano_batch": 32,
    "mano_lr": 1e-3,
    "w_2d": 1.0,  # weight of e_2d (percent of the crop edge)
    "w_3d": 1.0,  # weight of e_3d (cm)
    "w_beta": 0.01,  # L2 prior on betas
    "w_pose": 0.01,  # L2 prior on the articulation (radians^2)
    "seed": 0,  # seed of the training streams (jitter, sampling)
}
DEPTH: dict = {  # the one home of these defaults (depthfit.py)
    # budget: the only difference between the variants
    "iterations": {"realtime": 10, "offline": 50},  # LM iterations per frame (per start)
    "restarts": {"realtime": 1, "offline": 8},  # starts per frame: the warm start + (restarts - 1) perturbed ones
    "restart_noise": {"pose": 0.1, "global_orient": 0.1, "transl": 0.01},  # std of the perturbations, rad / m
    "seed": 0,  # of the restart perturbations
    # data
    "n_points": 128,  # depth points per hand (data-to-model term)
    "face_stride": 2,  # every k-th face of a hand in the model-to-data depth term
    "vertex_stride": 2,  # every k-th vertex of a hand in the silhouette term
    "min_points": 10,  # a hand with fewer segmented depth pixels is not tracked in that frame
    "tau_occ_m": 0.015,  # |z - D| above which a front-facing face counts as self-occluded (m)
    "edge_m": 0.01,  # a depth pixel quad spanning more than this is a depth edge: no two-sided depth residual (m)
    "free_space_tol_m": 0.005,  # tolerance of the free-space violation on the other hand's pixels (m)
    "sil_margin_px": 0.7,  # silhouette residual = max(0, DT - margin) (pixels)
    "depth_offset_m": 0.01,  # initial mesh centroid behind the point-cloud centroid (m)
    # weights (multiply each term's mean squared residual; units in the module docstring)
    "w_d2m_plane": 1.0,  # mm^2
    "w_d2m_point": 0.01,  # mm^2
    "w_m2d_depth": 0.5,  # mm^2
    "w_sil": 5.0,  # px^2
    "w_shape": 0.05,  # per coefficient^2 (summed)
    "w_pose": 1.0,  # rad^2 beyond the threshold
    "pose_threshold": 2.0,  # rad, |theta - theta_mean| not penalised below it
    "w_sym": 0.1,  # (beta_l - beta_r)^2
    "w_temporal_shape": 1.0,
    "w_temporal_pose": 1.0,  # rad^2
    "w_temporal_global": 1.0,  # rad^2
    "w_temporal_transl": 0.01,  # mm^2
    "w_collision": 1.0,  # mm^2 per sphere
    # solver
    "damping": 1e-3,
    "min_damping": 1e-7,
}

EVAL = {
    "pck_max_px": 40.0,  # 2-D PCK / PCF curves up to this error, pixels of a 256-px image
    "pck_max_mm": 80.0,  # 3-D PCK / PCF curves up to this error, mm
}

DEFAULTS = {
    "data": DATA,
    "model": MODEL,
    "train": TRAIN,
    "fit": FIT,
    "crop": CROP,
    "depth": DEPTH,
    "eval": EVAL,
    "trainer": {"accelerator": "cpu", "devices": 1},
}

RANGES = {
    "data.image_px": "[32, 512]",
    "data.n_train_sequences": "[1, inf)",
    "data.train_frames": "[2, inf)",
    "data.n_test_sequences": "[1, inf)",
    "data.test_frames": "[5, inf)",
    "data.seed": "[0, inf)",
    "data.zoom": "(0, inf)",
    "model.method": ("proposed", "oracle", "crop_mano", "crop_2d", "depth_realtime", "depth_offline"),
    "model.width": "[1, inf)",
    "model.seg_hand_weight": "(0, inf)",
    "model.seg_lr_weight": "[0, inf)",
    "model.coords": (True, False),
    "train.steps": "[1, inf)",
    "train.batch_size": "[1, inf)",
    "train.lr": "(0, inf)",
    "train.warmup_steps": "[0, inf)",
    "train.schedule": ("cosine", "constant"),
    "fit.iterations": "[1, inf)",
    "fit.init_iterations": "[0, inf)",
    "fit.fit_vertices": "[8, inf)",
    "eval.pck_max_px": "(0, inf)",
    "eval.pck_max_mm": "(0, inf)",
}

_SETS = {"tzionas": "TZIONAS-like", "rgb2hands": "RGB2HANDS-like"}

METRICS: dict[str, tuple[str, str]] = {"runtime_ms": ("ms", "mean time per frame, both test sets (measured here)")}
for _p, _name in _SETS.items():
    METRICS.update(
        {
            f"{_p}_2d_px": ("px", f"mean 2-D error of the 14 interior joints per hand, {_name}, evaluated image"),
            f"{_p}_2d_px_256": ("px", f"the same in pixels of a 256-px image, {_name}"),
            f"{_p}_3d_mm": ("mm", f"mean 3-D error of the visible joints after Procrustes w/o rotation, {_name}"),
            f"{_p}_missed": ("frames", f"annotated frames without an estimate, {_name}"),
            f"{_p}_frames": ("frames", f"annotated frames scored, {_name}"),
            f"{_p}_runtime_ms": ("ms", f"mean time per frame, {_name}"),
            f"{_p}_network_ms": ("ms", f"network inference per frame, {_name} (proposed method)"),
            f"{_p}_fit_ms": ("ms", f"LM fitting per frame, {_name} (proposed method)"),
            f"{_p}_pck2d_auc": ("", f"area under the 2-D PCK curve, {_name}"),
            f"{_p}_pcf2d_auc": ("", f"area under the 2-D PCF curve, {_name}"),
            f"{_p}_pck3d_auc": ("", f"area under the 3-D PCK curve, {_name}"),
            f"{_p}_pcf3d_auc": ("", f"area under the 3-D PCF curve, {_name}"),
        }
    )

CURVES = {
    f"{_p}_{_c}": f"{_what}, {_name}"
    for _p, _name in _SETS.items()
    for _c, _what in (
        ("pck2d", "2-D percentage of correct keypoints (px of a 256-px image)"),
        ("pcf2d", "2-D percentage of correct frames (largest joint error, px of a 256-px image)"),
        ("pck3d", "3-D percentage of correct keypoints after Procrustes w/o rotation (mm)"),
        ("pcf3d", "3-D percentage of correct frames (mm)"),
    )
}
