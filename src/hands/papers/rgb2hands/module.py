"""Network outputs, training and inference of the chapter-5 multi-task CNN (thesis 5.4).

:class:`NetOutput` is the contract between the network and the fitter (numpy float32, ``B`` frames of ``H x W``);
:meth:`NetOutput.from_frames` is the perfect prediction built from the ground truth (the "oracle").

Config (a row config; missing keys take :data:`DEFAULTS`):

* ``model.width`` (8): base width of each of the four U-Nets (:mod:`hands.papers.rgb2hands.network`).
* ``model.w_seg`` (1.0), ``model.w_dense`` (1.0), ``model.w_heat`` (100.0), ``model.w_intra`` (1.0),
  ``model.w_inter`` (1.0): loss weights. The thesis gives none; they are chosen so that the weighted terms have
  comparable magnitude at initialisation on the synthetic data (a fresh network predicts ~0 for the regression
  outputs, and uniform probabilities for the segmentation): ``L_seg = ln 3 ~ 1.1``; the dense features are in
  ``[0, 1]`` (squared norm ~0.3-0.5 on hand pixels); intra / inter are in palm lengths (squared ~0.05-0.5); the
  heatmaps are mostly 0, their per-pixel mean square is ``~ pi sigma^2 / (H W)`` per channel, ~1e-3-1e-2 at
  32-128 px, hence the weight 100.
* ``train.steps`` (2000), ``train.batch_size`` (8), ``train.lr`` (1e-3, Adam with beta1 = 0.9, beta2 = 0.999,
  5.4.2), ``train.warmup_steps`` (100), ``train.schedule`` (``"cosine"``: linear warm-up then half-cosine decay
  to 0 at ``train.steps``, :func:`hands.papers.modelloss.module.lr_factor`; or ``"constant"``),
  ``train.seed`` (0, the batch stream), ``train.mix`` (``{"train_synthetic": 1.0, "train_reallike": 1.0}``: the
  mixing weights of the training sets, see :mod:`hands.papers.rgb2hands.batches`), ``train.augment`` (True).

Losses (5.4.2; per batch, :func:`loss_terms`): ``seg`` = softmax cross-entropy over all pixels; ``dense`` = mean
over the pixels of a hand in the ground-truth segmentation with ``label_mask`` of the squared L2 distance of the
3 features; ``heat`` = mean square error over all pixels and the 12 channels; ``intra`` / ``inter`` = mean
squared error over the hand pixels with ``label_mask``. Logged as ``train/l_<term>`` and ``train/loss``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import torch
from torch import Tensor

from hands.papers.rgb2hands.frames import TwoHandFrames
from hands.papers.rgb2hands.network import render_heatmaps

__all__ = ["DEFAULTS", "TERMS", "NetOutput", "frame_heatmaps"]

#: loss terms in logging order
TERMS = ("seg", "dense", "heat", "intra", "inter")
DEFAULTS: dict[str, dict[str, Any]] = {
    "model": {"width": 8, "w_seg": 1.0, "w_dense": 1.0, "w_heat": 100.0, "w_intra": 1.0, "w_inter": 1.0},
    "train": {
        "steps": 2000,
        "batch_size": 8,
        "lr": 1e-3,
        "warmup_steps": 100,
        "schedule": "cosine",
        "seed": 0,
        "mix": {"train_synthetic": 1.0, "train_reallike": 1.0},
        "augment": True,
    },
}
MIN_HEAT_SIGMA_PX = 0.5  # heat_sigma is clamped to this (a hand box of < 7 px would give a sub-pixel Gaussian)
CHECKPOINT_FORMAT = "hands.rgb2hands.net/1"


def frame_heatmaps(
    keypoints2d: np.ndarray | Tensor, heat_sigma: np.ndarray | Tensor, height: int, width: int
) -> Tensor:
    """Ground-truth heatmaps of frames: :func:`~hands.papers.rgb2hands.network.render_heatmaps` with
    ``heat_sigma`` clamped to :data:`MIN_HEAT_SIGMA_PX`. ``(B, 2, 21, 2)`` px, ``(B, 2)`` px -> ``(B, 12, H, W)``
    float32 tensor."""
    sigma = torch.as_tensor(np.asarray(heat_sigma, dtype=np.float32)).clamp_min(MIN_HEAT_SIGMA_PX)
    return render_heatmaps(torch.as_tensor(np.asarray(keypoints2d, dtype=np.float32)), sigma, height, width)


@dataclass
class NetOutput:
    """What the network predicts for ``B`` frames of ``H x W`` pixels (5.4.1); numpy float32 arrays.

    Attributes:
        seg_prob: ``(B, 3, H, W)`` softmax probabilities of {0 background, 1 left, 2 right}.
        dense: ``(B, 3, H, W)`` dense matching features (the units of
            :func:`hands.render.two_hands.dense_features`, ``[0, 1]``).
        heat: ``(B, 12, H, W)`` keypoint heatmaps, left ``FIT_KP`` then right ``FIT_KP`` (1 = peak).
        intra: ``(B, H, W)`` intra-hand relative depth, palm lengths (``(z - z_root) / palm``).
        inter: ``(B, H, W)`` inter-hand distance, palm lengths (own root minus other root, per pixel).
    """

    seg_prob: np.ndarray
    dense: np.ndarray
    heat: np.ndarray
    intra: np.ndarray
    inter: np.ndarray

    def __post_init__(self) -> None:
        for f in fields(self):
            setattr(self, f.name, np.ascontiguousarray(getattr(self, f.name), dtype=np.float32))
        b, c, h, w = self.seg_prob.shape
        want = {"seg_prob": (b, 3, h, w), "dense": (b, 3, h, w), "heat": (b, 12, h, w), "intra": (b, h, w)}
        want["inter"] = (b, h, w)
        for name, shape in want.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"NetOutput: {name} must be {shape}, got {getattr(self, name).shape}")

    def __len__(self) -> int:
        return int(self.seg_prob.shape[0])

    @property
    def seg(self) -> np.ndarray:
        """``(B, H, W)`` uint8 segmentation: the most probable class per pixel (5.4.1)."""
        return self.seg_prob.argmax(axis=1).astype(np.uint8)

    @classmethod
    def from_frames(cls, frames: TwoHandFrames) -> NetOutput:
        """The perfect prediction from the ground truth: one-hot ``seg``, ``dense``, heatmaps rendered from
        ``keypoints2d`` and ``heat_sigma`` (:func:`frame_heatmaps`, also for occluded keypoints), ``intra``,
        ``inter``."""
        h, w = frames.size
        seg = np.asarray(frames.seg, dtype=np.int64)
        onehot = (seg[:, None] == np.arange(3)[None, :, None, None]).astype(np.float32)
        heat = frame_heatmaps(frames.keypoints2d, frames.heat_sigma, h, w).numpy()
        return cls(
            seg_prob=onehot,
            dense=np.moveaxis(np.asarray(frames.dense, dtype=np.float32), -1, 1),
            heat=heat,
            intra=frames.intra,
            inter=frames.inter,
        )

    def subset(self, index: Any) -> NetOutput:
        """The frames at ``index`` (int indices, a slice or a bool mask), every field sliced along axis 0."""
        return NetOutput(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    @staticmethod
    def concatenate(parts: list[NetOutput]) -> NetOutput:
        """Stack predictions along the frame axis."""
        if not parts:
            raise ValueError("NetOutput.concatenate: no parts")
        return NetOutput(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(NetOutput)})
