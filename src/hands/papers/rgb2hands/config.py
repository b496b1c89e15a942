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
}

MODEL = {
    "method": "proposed",  # "proposed": network + fitter; "oracle": fitter on ground-truth maps;
    #                        "crop_mano" / "crop_2d": crop baselines; "depth_realtime" / "depth_offline"
    "width": 8,  # base channels of every U-Net
}

TRAIN = {
    "steps": 400,
    "batch_size": 8,
    "lr": 1e-3,  # Adam, beta1 0.9 (5.4.2)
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
    "iterations": 10,  # LM iterations per frame (5.3.5)
    "recovery": True,  # automatic error recovery (A.6)
}

CROP: dict = {}  # overrides of hands.papers.rgb2hands.baselines.crop.CROP_DEFAULTS
DEPTH: dict = {}  # overrides of hands.papers.rgb2hands.baselines.depthfit.DEPTHFIT_DEFAULTS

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
    "model.method": ("proposed", "oracle", "crop_mano", "crop_2d", "depth_realtime", "depth_offline"),
    "model.width": "[1, inf)",
    "train.steps": "[1, inf)",
    "train.batch_size": "[1, inf)",
    "train.lr": "(0, inf)",
    "fit.iterations": "[1, inf)",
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
