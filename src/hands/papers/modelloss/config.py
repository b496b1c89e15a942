"""Defaults, metrics and curves of the chapter-4 paper (``modelloss``). Cheap to import: no torch.

Spec rows are overrides on :data:`DEFAULTS`. Sections: ``data`` (synthetic datasets, see
:mod:`hands.papers.modelloss.synthetic`), ``model`` (network and method variant), ``loss`` (energy weights of Eq. 4.3,
appendix A.1), ``train`` (optimisation and augmentation), ``eval`` and ``trainer`` (passed through to Lightning).
"""

from __future__ import annotations

# --- data: synthetic NYU-like / HANDID-like / HIM-like depth frames (owned by hands.papers.modelloss.synthetic) -
DATA = {
    "train_set": "nyu",  # "nyu": NYU-like labelled training subject; "him": HIM-like only (cross-benchmark, Fig. 4.8)
    "handid": True,  # mix HANDID-like frames (wrist + 5 tips, occluded ones 2-D only); NYU:HANDID = 3:1 per batch
    "him": False,  # mix HIM-like frames; NYU:HIM:HANDID = 3:3:2 per batch
    "n_train": 2000,  # NYU-like training frames (one subject); with --data: real NYU frames, evenly spaced
    "n_handid": 700,  # HANDID-like frames (7 subjects)
    "n_him": 2000,  # HIM-like training frames (many subjects and viewpoints, biased 3-D labels)
    "n_test": 400,  # NYU-like test frames (two other subjects, half each); with --data: real NYU test frames
    "n_him_test": 200,  # HIM-like test frames (for MDPC)
    "noise": True,  # Kinect-like sensor noise
    "seed": 0,  # the data seed: the same data for every row and training seed
    # augmentation ranges (train.augment switches it on; the thesis gives no magnitudes): rigid in-plane
    # rotation about the cube-centre ray, image shift of the cube centre, cube-centre depth offset
    "aug_rotation_deg": 45.0,
    "aug_translation_px": 8.0,
    "aug_depth_mm": 20.0,
}

# --- model: encoder + decoder variant ------------------------------------------------------------------------------
MODEL = {
    "method": "proposed",  # "proposed": encoder -> 26 pose + 20 bone-PCA params -> skeleton + SoG decoder
    #                        "kinematic": same kinematic layer, trained on 3-D keypoints only (Zhou et al. 2016 style)
    #                        "direct": encoder -> 21 x 3 keypoints (Oberweger / Baek / Ge family)
    #                        "ground_truth": no network, the true labels (Table 4.2 Ground Truth row)
    "width": 64,  # base channels of the ResNet-18-style encoder (64 = ResNet-18)
    "input_px": 128,  # side of the image the encoder sees (128 = the thesis's crop; smaller: area-resampled)
    "supervision": "lab6",  # "lab6": wrist + 5 fingertips labelled; "all21": every keypoint labelled
    "rotation": "6d",  # global rotation head, relative to network.default_rotation: "6d" (DESIGN.md: 6D for
    #                    networks; learns faster here) or "euler" (the thesis' 3 Euler angles)
}

# --- loss: weights of Eq. 4.3 (appendix A.1) -----------------------------------------------------------------------
LOSS = {
    "dissim": 0.6,  # lambda_dissim; 0 disables E_dissim (Eq. 4.4-4.6, each image Gaussian capped, see losses.py)
    "collision": 0.6,  # lambda_collision (Eq. 4.7; normalised overlap beyond contact, see losses.py)
    "collision_radius": 0.75,  # contact radius of E_collision in sigmas (1.0 = Eq. 4.7's 1-sigma spheres)
    "bone": 1e-4,  # lambda_bone (Eq. 4.8)
    "lim": 0.5,  # lambda_lim (Eq. 4.9)
    "joint": 8e-6,  # lambda_joint (Eq. 4.10-4.11, distances in mm)
    "slack_mm": 0.0,  # slack radius s of Eq. 4.11 (25 mm for rows that train on HIM)
}

# --- train: optimisation ------------------------------------------------------------------------------------------
TRAIN = {
    "steps": 2000,
    "batch_size": 16,
    "lr": 1e-3,  # Adam; the thesis used 1e-5 with an ImageNet-pretrained encoder, we train from scratch
    "schedule": "cosine",  # "cosine": linear warm-up, then half-cosine decay to 0 at `steps`; "constant" (module.py)
    "warmup_steps": 100,  # linear warm-up steps of the cosine schedule (capped below `steps`)
    "augment": True,
    "quadtree_threshold_mm": 20.0,  # c of section 4.2.2
    "n_image_gaussians": 2048,  # cap on image Gaussians per frame (NYU-like crops have <= ~600 cells: all kept)
}

EVAL = {
    "pcf_max_mm": 80.0,  # percentage-of-correct-frames curve up to this threshold (Fig. 4.5)
}

DEFAULTS = {
    "data": DATA,
    "model": MODEL,
    "loss": LOSS,
    "train": TRAIN,
    "eval": EVAL,
    "trainer": {"accelerator": "cpu", "devices": 1},
}

#: dotted key -> allowed values, checked for spec rows, profiles and ``--set`` before anything runs (and in
#: ``--dry-run``): interval notation (``"[1, inf)"`` is >= 1, ``"(0, inf)"`` is > 0, ``"[0, 1]"`` a fraction) or a
#: tuple of choices; see :class:`hands.harness.config.Range`. Keys left out are only type-checked.
RANGES = {
    "data.train_set": ("nyu", "him"),
    "data.n_train": "[1, inf)",
    "data.n_handid": "[0, inf)",
    "data.n_him": "[0, inf)",
    "data.n_test": "[1, inf)",
    "data.n_him_test": "[1, inf)",
    "data.seed": "[0, inf)",
    "data.aug_rotation_deg": "[0, 180]",
    "data.aug_translation_px": "[0, inf)",
    "data.aug_depth_mm": "[0, inf)",
    "model.method": ("proposed", "kinematic", "direct", "ground_truth"),
    "model.width": "[1, inf)",
    "model.input_px": "[16, 128]",
    "model.supervision": ("lab6", "all21"),
    "model.rotation": ("6d", "euler"),
    "loss.dissim": "[0, inf)",
    "loss.collision": "[0, inf)",
    "loss.bone": "[0, inf)",
    "loss.lim": "[0, inf)",
    "loss.joint": "[0, inf)",
    "loss.slack_mm": "[0, inf)",
    "train.steps": "[1, inf)",
    "train.batch_size": "[1, inf)",
    "train.lr": "(0, inf)",
    "train.schedule": ("cosine", "constant"),
    "train.warmup_steps": "[0, inf)",
    "train.quadtree_threshold_mm": "(0, inf)",
    "train.n_image_gaussians": "[1, inf)",
    "eval.pcf_max_mm": "(0, inf)",
}

#: metric key -> (unit, description). Every row returns all that apply to its method.
METRICS = {
    "unlab15_mm": ("mm", "mean per-joint error over the 15 unlabelled keypoints (NYU-like test)"),
    "lab6_mm": ("mm", "mean per-joint error over the 6 labelled keypoints (wrist + tips)"),
    "all21_mm": ("mm", "mean per-joint error over all 21 keypoints"),
    "match11_mm": ("mm", "mean per-joint error over the Match-11 keypoints (Table 4.3)"),
    "f1_s1": ("", "k-means (k=2) F1 of predicted bone-length vectors, test subject 1 (Table 4.2)"),
    "f1_s2": ("", "k-means (k=2) F1 of predicted bone-length vectors, test subject 2"),
    "mdpc_median_mm": ("mm", "median minimum distance to the point cloud of the predictions on HIM-like test data"),
    "mdpc_mean_mm": ("mm", "mean minimum distance to the point cloud on HIM-like test data"),
    "label_mdpc_median_mm": ("mm", "median MDPC of the (biased) HIM-like labels themselves"),
    "label_mdpc_mean_mm": ("mm", "mean MDPC of the HIM-like labels"),
    "clean_mdpc_median_mm": ("mm", "median MDPC of the clean NYU-like labels"),
    "clean_mdpc_mean_mm": ("mm", "mean MDPC of the clean NYU-like labels"),
    "pcf_auc": ("", "area under the percentage-of-correct-frames curve, 0..pcf_max_mm (All-21)"),
}

CURVES = {
    "pcf_all21": "percentage of frames whose max All-21 error is below a threshold (Fig. 4.5)",
    "learning_all21": "All-21 error (mm) of 64 test frames over the training steps (convergence check)",
    "learning_unlab15": "Unlab-15 error (mm) of 64 test frames over the training steps (convergence check)",
    "learning_lab6": "Lab-6 error (mm) of 64 test frames over the training steps (convergence check)",
}
