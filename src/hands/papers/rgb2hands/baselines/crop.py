"""Crop-based single-hand RGB baselines of thesis 5.6.3, re-implemented on the chapter's frames.

The thesis compares against two single-hand methods that need a box per hand: OpenPose's hand keypoint detector
(2-D only) and Boukhayma et al. (2019)'s MANO regressor, both run on crops "based on OpenPose keypoint
predictions", each hand independently, the left crop flipped horizontally because the regressor knows only right
hands. Frames without both boxes get no estimate ("missed frames", Table 5.2). Here every part is a small network
trained with Lightning on the same training frames as the proposed method, and named for what it is:

1. **Hand detection** (:class:`HandDetectorNet`, OpenPose's role of giving a box per hand): a full-image CNN with
   output stride :data:`DET_STRIDE` = 4 predicting a hand-centre heatmap (one class: "a hand"), the log box size,
   a sub-cell centre offset and a handedness score (the probability that the hand centred there is a left one),
   CenterNet style: penalty-reduced focal loss on the heatmap; L1 on size and offset and binary cross-entropy on
   handedness at each true centre cell. Ground-truth box of a hand = the tight box of its 21 projected keypoints
   (occluded ones too: the box an annotator draws around the whole hand): centre = the box centre, size = its
   longer edge. :func:`decode_detections` applies the detection rule:

   * *candidates*: the local maxima (3 x 3) of the heatmap that reach ``det_conf``, the ``det_candidates``
     strongest;
   * *sanity*: a candidate's centre must lie inside the image and its size within
     ``[det_min_size, det_max_size]`` x the image's longer edge, else it is dropped;
   * *non-maximum suppression*: a single-hand detector has no notion of two hands in one place; as in any
     detector, boxes (squares of the detected size) overlapping a stronger kept box with an IoU above
     ``det_nms_iou`` are taken for the same hand and dropped. For two boxes of equal size this means centres
     closer than about a third of the size (IoU 0.5). When two hands overlap strongly their heatmap peaks also
     merge into one; either way one hand is lost. This is the documented form of the failure the thesis reports
     for strongly overlapping hands; the learned detector fails where it fails on top of it (no peak on an
     occluded hand, a spurious peak elsewhere);
   * *handedness*: of the (at most two) strongest kept boxes, the one with the larger left score is the left hand;
     a single box goes to the side its score says (``>= 0.5``: left).

   A side without a box gets status :data:`SUPPRESSED` (a candidate was suppressed), else :data:`BAD_BOX` (one
   failed the sanity check), else :data:`LOW_SCORE` (no further peak reached ``det_conf``). A frame is *missed*
   when either hand is not detected. (One heatmap per side instead was tried first: both peaks then often fell on
   the same hand -- the two hands are mirror images and here there is no arm or body to tell them apart --
   which made 30 % of the little-overlap frames missed.)

2. **Crops** (:func:`extract_crops`): a square of side ``crop_scale`` x the box size around the box centre,
   bilinearly resampled to ``crop_px`` x ``crop_px``; LEFT crops are flipped horizontally so that every crop looks
   like a right hand. Crop pixel ``(a, b)`` (centres at integers, ``c0 = (crop_px - 1) / 2``,
   ``m = side / crop_px`` image pixels per crop pixel, ``sgn = -1`` for a flipped crop, else ``+1``) samples the
   image at ``u = cu + sgn (a - c0) m``, ``v = cv + (b - c0) m`` (:func:`crop_to_image`, inverse
   :func:`image_to_crop`). Training crops use the true boxes jittered by ``crop_jitter_shift`` (x size, normal)
   and ``crop_jitter_scale`` (log-normal), so the crop networks see the offsets a detector makes.

3. **Crop 2-D heatmaps (OpenPose style)** (:class:`CropHeatmapNet`): a small encoder-decoder on the crop predicting
   21 keypoint heatmaps at stride :data:`KP_STRIDE` = 2, all keypoints, occluded ones too. Loss: KL divergence
   (cross-entropy minus the target's entropy, 0 when perfect) of each heatmap's spatial softmax from a Gaussian of
   radius ``kp_sigma`` output cells normalised to sum 1
   (OpenPose regresses the Gaussians with an L2 loss; with a few hundred steps that collapsed to near-zero maps
   here, the softmax form does not). Each keypoint independently = the arg-max of its softmax refined by the
   centroid of the 3 x 3 neighbourhood, mapped back to the full image (unflipped for the left hand). No 3-D output
   (NaN).

4. **Crop MANO regression (Boukhayma et al. style)** (:class:`CropManoNet`): an encoder on the crop regressing a
   RIGHT hand's MANO-format parameters -- ``betas`` (K), the 45-d articulation (axis-angle, around the training
   mean), a global rotation (6-D, around the training mean rotation) -- and a weak-perspective camera (scale ``s``
   in crop pixels per metre around the training median, and the crop position ``t`` of the keypoints' centroid).
   The built-in right hand (``load_hand_model("builtin", "right")``) turns them into keypoints; the global rotation
   is applied about the wrist, so the root-relative keypoints are ``P = R (X0 - X0_wrist)`` (``X0``: the hand posed
   with a zero global rotation). Loss: ``w_2d e_2d + w_3d e_3d + w_beta mean(beta^2) + w_pose mean(theta^2)`` with
   ``e_2d`` = mean distance of the weak-perspective projections ``s (P - mean P)_xy + t`` to the true crop keypoints
   in percent of the crop edge, ``e_3d`` = mean distance of ``P`` to the true root-relative keypoints in cm (the
   left hand's truth mirrored, ``x -> -x``, to match its flipped crop). At test time the left hand's ``P`` is
   mirrored back (:func:`hands.models.two_hands.mirror_points`); in the image the weak-perspective camera reads
   ``uv = S (P - mean P)_xy + o`` with ``S = s m`` (image pixels per metre) and ``o`` = ``t`` mapped back to the
   image, so the hand is placed in the camera frame with its centroid at depth ``Z = f / S`` (``f`` = the
   geometric mean of ``fx, fy``) on the ray through ``o``: ``X = P - mean P + Z K^-1 (o, 1)``. The 3-D output is
   thus a global two-hand estimate whose relative depth comes from the two crops' scales, which is what the 3-D
   evaluation (Procrustes without rotation, one translation and scale for both hands) scores. 2-D output = the
   weak-perspective projection mapped back to the image. Approximations of the original that are kept: the crop is
   treated as seen along the optical axis (no correction for its off-axis viewing direction), and flipping a crop
   is treated as mirroring ``x`` of the root-relative hand.

Runtime (:meth:`CropBaselines.predict`): frame by frame after one untimed warm-up pass, wall time of detection
(network + decoding), crops, and the method's network (+ the MANO layer and placement), per frame; a missed frame
costs the detection only. The detection share is returned per frame in ``params["detect_ms"]`` (the thesis lists
OpenPose's 516 ms as the detection part of Boukhayma et al.'s "(516) + 16").

Measured (``benchmarks/bench_rgb2hands_crop.py``: 480 training frames at 128 px, 16 generated sequences of both
regimes, defaults; 90 held-out frames per regime; one thread on a shared, loaded 2-core machine): training 153-163 s
CPU (detector ~60, heatmaps ~55, MANO ~40; 430 s wall under the load); TZIONAS-like: 4 % frames missed, 2-D error
2.95 px (heatmaps) / 3.91 px (MANO), 3-D 37.5 mm; RGB2HANDS-like: 49 % missed (merged or weak peaks 28, suppressed
16 of 90), 2-D 9.6 / 10.2 px (the detector often swaps the sides of crossed hands), 3-D 55 mm; runtime 15-25 ms per
frame (load-dependent), half (TZIONAS-like) to 60 % (RGB2HANDS-like, more missed frames) of it detection. A trained
:class:`CropBaselines` pickles whole (``torch.save``), e.g. for a cache.

Units: pixels with centres at integer coordinates, metres in the OpenCV camera frame, hands in ``SIDES`` order
(0 = left, 1 = right). torch and Lightning are imported at module level (import this module lazily).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from hands.papers.rgb2hands.baselines import MethodResult
from hands.papers.rgb2hands.config import CROP as _CROP
from hands.papers.rgb2hands.frames import TwoHandFrames

__all__ = [
    "BAD_BOX",
    "CROP_DEFAULTS",
    "DETECTED",
    "DETECTION_MAPS",
    "DET_STRIDE",
    "KP_STRIDE",
    "LOW_SCORE",
    "METHOD_2D",
    "METHOD_MANO",
    "SUPPRESSED",
    "CropBaselines",
    "CropHeatmapNet",
    "CropManoNet",
    "Detections",
    "HandDetectorNet",
    "crop_to_image",
    "decode_detections",
    "decode_heatmaps",
    "detection_maps",
    "extract_crops",
    "gt_boxes",
    "image_to_crop",
    "resolve_crop_config",
    "train_crop_baselines",
]

METHOD_MANO = "Crop MANO regression (Boukhayma et al. style)"
METHOD_2D = "Crop 2-D heatmaps (OpenPose style)"
DET_STRIDE = 4  # output stride of the detector: cell (i, j) <-> pixel (u, v) = (4 j, 4 i)
KP_STRIDE = 2  # output stride of the crop heatmaps: cell (i, j) <-> crop pixel (2 j, 2 i)
DETECTED, LOW_SCORE, BAD_BOX, SUPPRESSED = 0, 1, 2, 3  # detection status per hand

#: Defaults of every setting (``config`` of :func:`train_crop_baselines` overrides any of them).
CROP_DEFAULTS: dict[str, Any] = _CROP  # its one home: hands.papers.rgb2hands.config (torch-free)


def resolve_crop_config(config: dict[str, Any] | None) -> dict[str, Any]:
    """``config`` over :data:`CROP_DEFAULTS` (a copy), checked.

    Raises:
        ValueError: an unknown key or a bad value (one line).
    """
    config = dict(config or {})
    unknown = sorted(set(config) - set(CROP_DEFAULTS))
    if unknown:
        raise ValueError(f"crop baselines: unknown config key(s) {unknown}; known: {sorted(CROP_DEFAULTS)}")
    c = {**copy.deepcopy(CROP_DEFAULTS), **config}
    if int(c["crop_px"]) != c["crop_px"] or c["crop_px"] < 16 or c["crop_px"] % 8:
        raise ValueError(f"crop baselines: crop_px must be a multiple of 8 and >= 16, got {c['crop_px']!r}")
    if int(c["det_candidates"]) != c["det_candidates"] or c["det_candidates"] < 2:
        raise ValueError(f"crop baselines: det_candidates must be an integer >= 2, got {c['det_candidates']!r}")
    for key in ("det_steps", "det_batch", "kp_steps", "kp_batch", "mano_steps", "mano_batch"):
        if int(c[key]) != c[key] or c[key] < 1:
            raise ValueError(f"crop baselines: {key} must be a positive integer, got {c[key]!r}")
    if not 0.0 < c["det_conf"] < 1.0 or not 0.0 < c["det_nms_iou"] <= 1.0:
        raise ValueError(
            f"crop baselines: det_conf must be in (0, 1) and det_nms_iou in (0, 1], got {c['det_conf']}, "
            f"{c['det_nms_iou']}"
        )
    if not 0.0 <= c["det_min_size"] < c["det_max_size"] or c["crop_scale"] <= 0:
        raise ValueError("crop baselines: need 0 <= det_min_size < det_max_size and crop_scale > 0")
    return c


# ------------------------------------------------------------------------------------------ geometry
def gt_boxes(keypoints2d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True hand boxes: the tight box of the 21 projected keypoints of each hand.

    Args:
        keypoints2d: ``(N, 2, 21, 2)`` pixels.

    Returns:
        ``centre (N, 2, 2)`` pixels (the box centre) and ``size (N, 2)`` pixels (its longer edge).
    """
    kp = np.asarray(keypoints2d, dtype=np.float64)
    if kp.ndim != 4 or kp.shape[1:] != (2, 21, 2):
        raise ValueError(f"gt_boxes: keypoints2d must be (N, 2, 21, 2), got {kp.shape}")
    lo, hi = kp.min(axis=2), kp.max(axis=2)
    return 0.5 * (lo + hi), (hi - lo).max(axis=-1)


def _stack(parts: list[Any], like: Any) -> Any:
    return torch.stack(parts, dim=-1) if isinstance(like, Tensor) else np.stack(parts, axis=-1)


def image_to_crop(uv: Any, box: Any, flip: Any, crop_px: int) -> Any:
    """Image pixels -> crop pixels (module docstring, item 2); numpy or torch.

    Args:
        uv: ``(..., K, 2)`` image pixels.
        box: ``(..., 3)`` crop squares ``(cu, cv, side)``, pixels.
        flip: ``(...)`` True for a horizontally flipped (left-hand) crop.
        crop_px: crop edge ``C``.

    Returns:
        ``(..., K, 2)`` crop pixels.
    """
    c0 = (crop_px - 1) / 2.0
    sgn = 1.0 - 2.0 * (flip * 1.0)
    m = box[..., 2] / crop_px
    a = c0 + sgn[..., None] * (uv[..., 0] - box[..., 0:1]) / m[..., None]
    b = c0 + (uv[..., 1] - box[..., 1:2]) / m[..., None]
    return _stack([a, b], uv)


def crop_to_image(ab: Any, box: Any, flip: Any, crop_px: int) -> Any:
    """Crop pixels -> image pixels, the inverse of :func:`image_to_crop` (same arguments)."""
    c0 = (crop_px - 1) / 2.0
    sgn = 1.0 - 2.0 * (flip * 1.0)
    m = box[..., 2] / crop_px
    u = box[..., 0:1] + sgn[..., None] * (ab[..., 0] - c0) * m[..., None]
    v = box[..., 1:2] + (ab[..., 1] - c0) * m[..., None]
    return _stack([u, v], ab)


def extract_crops(images: Tensor, box: Tensor, flip: Tensor, crop_px: int) -> Tensor:
    """Resample square crops (bilinear; zeros outside the image).

    Args:
        images: ``(B, 3, H, W)`` float (any normalisation; outside the image reads 0).
        box: ``(B, 3)`` ``(cu, cv, side)`` pixels.
        flip: ``(B,)`` bool, flip horizontally (left hands).
        crop_px: crop edge ``C``.

    Returns:
        ``(B, 3, C, C)``: crop pixel ``(a, b)`` = the image at :func:`crop_to_image` of ``(a, b)``.
    """
    b, _, h, w = images.shape
    grid = torch.arange(crop_px, dtype=images.dtype, device=images.device)
    ab = torch.stack(torch.meshgrid(grid, grid, indexing="xy"), dim=-1).reshape(1, -1, 2).expand(b, -1, -1)
    uv = crop_to_image(ab, box.to(images.dtype), flip.to(images.dtype), crop_px)  # (B, C*C, 2)
    norm = torch.stack([2.0 * uv[..., 0] / max(w - 1, 1) - 1.0, 2.0 * uv[..., 1] / max(h - 1, 1) - 1.0], dim=-1)
    return F.grid_sample(images, norm.reshape(b, crop_px, crop_px, 2), align_corners=True, padding_mode="zeros")


def _normalise_rgb(rgb: np.ndarray | Tensor) -> Tensor:
    """``(B, H, W, 3)`` uint8 -> ``(B, 3, H, W)`` float32 in ``[-0.5, 0.5]``."""
    x = torch.as_tensor(np.asarray(rgb) if not isinstance(rgb, Tensor) else rgb)
    return x.permute(0, 3, 1, 2).float() / 255.0 - 0.5


# ------------------------------------------------------------------------------------------ networks
def _block(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    groups = max(1, min(8, cout // 4))
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
        nn.GroupNorm(groups, cout),
        nn.ReLU(inplace=True),
    )


class HandDetectorNet(nn.Module):
    """Full-image hand detector: ``(B, 3, H, W)`` normalised RGB -> ``(B, 5, H/4, W/4)``.

    Output channels: ``heat`` logit, ``logsize`` (log of the box size over the image's longer edge), ``du, dv``
    (centre offset in cells from the cell: centre = ``DET_STRIDE (cell + offset)``), ``left`` logit
    (handedness). The input gets the pixel position as two extra channels (``u, v`` scaled to ``[-1, 1]``,
    CoordConv, Liu et al. 2018), so that the detector can learn where each hand usually is (a person's right hand on
    the image's left): the cue OpenPose takes from the body skeleton, which these frames do not show. Two stride-2
    layers, then dilated 3 x 3 layers (dilation 2, 4) for a
    receptive field of ~90 pixels.

    Args:
        width: channels of the first layer (``w, 2w, 2w, 2w, 2w``).
    """

    def __init__(self, width: int = 16) -> None:
        super().__init__()
        w = int(width)
        self.body = nn.Sequential(
            _block(5, w, 2), _block(w, 2 * w, 2), _block(2 * w, 2 * w), _block(2 * w, 2 * w, dilation=2),
            _block(2 * w, 2 * w, dilation=4),
        )  # fmt: skip
        self.head = nn.Conv2d(2 * w, 5, 1)
        with torch.no_grad():
            self.head.bias.zero_()
            self.head.bias[0] = -2.2  # initial peak probability ~0.1 (focal-loss practice)
            self.head.bias[1] = math.log(0.2)

    def forward(self, x: Tensor) -> Tensor:
        b, _, h, w = x.shape
        v = torch.linspace(-1.0, 1.0, h, dtype=x.dtype, device=x.device)[:, None].expand(h, w)
        u = torch.linspace(-1.0, 1.0, w, dtype=x.dtype, device=x.device)[None, :].expand(h, w)
        coords = torch.stack([u, v])[None].expand(b, -1, -1, -1)
        return self.head(self.body(torch.cat([x, coords], dim=1)))

    def maps(self, x: Tensor) -> dict[str, Tensor]:
        """The decoder's inputs (:func:`decode_detections`): ``heat``, ``logsize``, ``offset``, ``left``."""
        out = self(x)
        return {
            "heat": torch.sigmoid(out[:, 0]),
            "logsize": out[:, 1],
            "offset": out[:, 2:4],
            "left": torch.sigmoid(out[:, 4]),
        }


class CropHeatmapNet(nn.Module):
    """Crop keypoint detector: ``(B, 3, C, C)`` -> ``(B, 21, C/2, C/2)`` heatmap logits (spatial softmax).

    Encoder ``C -> C/2 -> C/4`` (dilated at ``C/4``), bilinear up to ``C/2``, reduced by a 1 x 1 convolution and
    added to the ``C/2`` features, one 3 x 3 layer, a 1 x 1 head.
    """

    def __init__(self, width: int = 16, n_keypoints: int = 21) -> None:
        super().__init__()
        w = int(width)
        self.e1 = _block(3, w)
        self.e2 = nn.Sequential(_block(w, 2 * w, 2), _block(2 * w, 2 * w))
        self.e3 = nn.Sequential(_block(2 * w, 4 * w, 2), _block(4 * w, 4 * w, dilation=2))
        self.lateral = nn.Conv2d(4 * w, 2 * w, 1)
        self.d = _block(2 * w, 2 * w)
        self.head = nn.Conv2d(2 * w, n_keypoints, 1)

    def forward(self, x: Tensor) -> Tensor:
        f2 = self.e2(self.e1(x))
        f3 = self.e3(f2)
        up = F.interpolate(f3, size=f2.shape[-2:], mode="bilinear", align_corners=False)
        return self.head(self.d(f2 + self.lateral(up)))


class CropManoNet(nn.Module):
    """Crop MANO regressor: ``(B, 3, C, C)`` -> right-hand parameters and a weak-perspective camera.

    The outputs are residuals around buffers set from the training data (:meth:`set_priors`): ``pose_mean (45,)``,
    ``rot_mean (3, 3)``, ``scale0`` (crop pixels per metre); the last layer starts at zero, so an untrained net
    predicts the mean hand at the crop centre.

    Args:
        width: channels of the first layer (``w, 2w, 2w, 4w, 4w``, then a 256-wide hidden layer).
        crop_px: crop edge ``C`` (the encoder flattens its ``C/8`` map).
        n_betas: shape coefficients ``K``.
    """

    def __init__(self, width: int, crop_px: int, n_betas: int) -> None:
        super().__init__()
        w = int(width)
        self.crop_px = int(crop_px)
        self.n_betas = int(n_betas)
        self.body = nn.Sequential(
            _block(3, w, 2), _block(w, 2 * w, 2), _block(2 * w, 2 * w), _block(2 * w, 4 * w, 2), _block(4 * w, 4 * w)
        )
        side = self.crop_px // 8
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(4 * w * side * side, 256), nn.ReLU(inplace=True))
        self.out = nn.Linear(256, self.n_betas + 45 + 6 + 3)
        with torch.no_grad():
            self.out.weight.mul_(0.01)
            self.out.bias.zero_()
        self.register_buffer("pose_mean", torch.zeros(45))
        self.register_buffer("rot_mean", torch.eye(3))
        self.register_buffer("scale0", torch.tensor(float(crop_px) / 0.25))

    def set_priors(self, pose_mean: Tensor, rot_mean: Tensor, scale0: float) -> None:
        """Set the training means (right-hand frame) the outputs are residuals around."""
        self.pose_mean.copy_(pose_mean)
        self.rot_mean.copy_(rot_mean)
        self.scale0.fill_(float(scale0))

    def forward(self, x: Tensor) -> dict[str, Tensor]:
        """Returns ``betas (B, K)``, ``pose (B, 45)`` axis-angle rad, ``rotation (B, 3, 3)``, ``scale (B,)`` crop
        px per metre, ``centre (B, 2)`` crop px of the keypoints' centroid."""
        from hands.models.rotations import rotation_6d_to_matrix

        o = self.out(self.fc(self.body(x)))
        k = self.n_betas
        eye6 = o.new_tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
        rot = self.rot_mean @ rotation_6d_to_matrix(o[:, k + 45 : k + 51] + eye6)
        c0 = (self.crop_px - 1) / 2.0
        return {
            "betas": o[:, :k],
            "pose": self.pose_mean + o[:, k : k + 45],
            "rotation": rot,
            "scale": self.scale0 * torch.exp(o[:, k + 51]),
            "centre": c0 + o[:, k + 52 : k + 54] * (self.crop_px / 4.0),
        }


def mano_keypoints(hand: nn.Module, out: dict[str, Tensor]) -> Tensor:
    """Root-relative right-hand keypoints ``P = R (X0 - X0_wrist)``: ``(B, 21, 3)`` metres (module docstring)."""
    x0 = hand(betas=out["betas"], pose=out["pose"]).keypoints
    return torch.einsum("bij,bkj->bki", out["rotation"], x0 - x0[:, :1])


def weak_perspective(points: Tensor, scale: Tensor, centre: Tensor) -> Tensor:
    """``s (P - mean P)_xy + t``: ``(B, 21, 3)`` m, ``(B,)`` px/m, ``(B, 2)`` px -> ``(B, 21, 2)`` px."""
    rel = points[..., :2] - points[..., :2].mean(dim=1, keepdim=True)
    return scale[:, None, None] * rel + centre[:, None, :]


# ------------------------------------------------------------------------------------------ detection
@dataclass
class Detections:
    """Decoded hand boxes of ``B`` frames (hands: 0 = left, 1 = right).

    Attributes:
        centre: ``(B, 2, 2)`` pixels (NaN where a side has no box).
        size: ``(B, 2)`` pixels (box edge: the tight keypoint box's longer edge, as the training boxes; NaN where
            a side has no box).
        score: ``(B, 2)`` heatmap peak in ``[0, 1]`` (0 where a side has no box).
        status: ``(B, 2)`` int8, :data:`DETECTED`, :data:`LOW_SCORE`, :data:`BAD_BOX` or :data:`SUPPRESSED`.
    """

    centre: np.ndarray
    size: np.ndarray
    score: np.ndarray
    status: np.ndarray

    @property
    def detected(self) -> np.ndarray:
        """``(B, 2)`` bool."""
        return self.status == DETECTED

    @property
    def missed(self) -> np.ndarray:
        """``(B,)`` bool: a frame is missed when either hand is not detected."""
        return ~self.detected.all(axis=1)


def _square_iou(c1: np.ndarray, s1: np.ndarray, c2: np.ndarray, s2: np.ndarray) -> np.ndarray:
    """IoU of axis-aligned squares (centres ``(..., 2)``, edges ``(...)``)."""
    lo = np.maximum(c1 - s1[..., None] / 2, c2 - s2[..., None] / 2)
    hi = np.minimum(c1 + s1[..., None] / 2, c2 + s2[..., None] / 2)
    inter = np.clip(hi - lo, 0, None).prod(axis=-1)
    union = s1**2 + s2**2 - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


DETECTION_MAPS = ("heat", "logsize", "offset", "left")


def decode_detections(maps: dict[str, np.ndarray], image_hw: tuple[int, int], config: dict[str, Any]) -> Detections:
    """The detection rule (module docstring, item 1) on detector outputs.

    Args:
        maps: ``heat (B, h, w)`` hand-centre probability in ``[0, 1]`` (``h = ceil(H / DET_STRIDE)``),
            ``logsize (B, h, w)`` log(box size / longer image edge), ``offset (B, 2, h, w)`` centre offset
            ``(du, dv)`` in cells, ``left (B, h, w)`` probability that the hand centred there is a left hand.
        image_hw: ``(H, W)`` of the image.
        config: resolved config (``det_conf``, ``det_nms_iou``, ``det_min_size``, ``det_max_size``,
            ``det_candidates``).

    Returns:
        :class:`Detections` (a side without a box has NaN centre and size, score 0).
    """
    heat, logsize, offset, left = (np.asarray(maps[k], dtype=np.float64) for k in DETECTION_MAPS)
    if heat.ndim != 3 or logsize.shape != heat.shape or left.shape != heat.shape:
        raise ValueError(f"decode_detections: heat/logsize/left must be (B, h, w), got {heat.shape}, {logsize.shape}")
    b, h, w = heat.shape
    if offset.shape != (b, 2, h, w):
        raise ValueError(f"decode_detections: offset must be {(b, 2, h, w)}, got {offset.shape}")
    H, W = image_hw  # noqa: N806
    edge = float(max(H, W))
    pad = np.pad(heat, ((0, 0), (1, 1), (1, 1)), constant_values=-np.inf)
    windows = np.lib.stride_tricks.sliding_window_view(pad, (3, 3), axis=(1, 2))
    peak = (heat >= windows.max(axis=(-1, -2))) & (heat >= config["det_conf"])
    centre = np.full((b, 2, 2), np.nan)
    size = np.full((b, 2), np.nan)
    score = np.zeros((b, 2))
    status = np.full((b, 2), DETECTED, dtype=np.int8)
    for f in range(b):
        ii, jj = np.nonzero(peak[f])
        order = np.argsort(-heat[f, ii, jj], kind="stable")[: int(config["det_candidates"])]
        ii, jj = ii[order], jj[order]
        cen = np.stack([(jj + offset[f, 0, ii, jj]) * DET_STRIDE, (ii + offset[f, 1, ii, jj]) * DET_STRIDE], -1)
        siz = np.exp(logsize[f, ii, jj]) * edge
        inside = (cen >= -0.5).all(-1) & (cen[:, 0] <= W - 0.5) & (cen[:, 1] <= H - 0.5)
        sane = inside & (siz >= config["det_min_size"] * edge) & (siz <= config["det_max_size"] * edge)
        bad = bool((~sane).any())
        kept: list[int] = []
        suppressed = False
        for c in np.flatnonzero(sane):  # greedy NMS, strongest first
            if any(_square_iou(cen[c], siz[c], cen[k], siz[k]) > config["det_nms_iou"] for k in kept):
                suppressed = True
                continue
            kept.append(int(c))
        kept = kept[:2]
        if len(kept) == 2:  # the more left-looking box is the left hand
            p = left[f, ii[kept], jj[kept]]
            sides = [0, 1] if p[0] >= p[1] else [1, 0]
        else:
            sides = [0 if left[f, ii[k], jj[k]] >= 0.5 else 1 for k in kept]
        for side, k in zip(sides, kept, strict=True):
            centre[f, side], size[f, side], score[f, side] = cen[k], siz[k], heat[f, ii[k], jj[k]]
        for side in {0, 1} - set(sides):
            status[f, side] = SUPPRESSED if suppressed else BAD_BOX if bad else LOW_SCORE
    return Detections(centre=centre, size=size, score=score, status=status)


def detection_maps(
    centre: np.ndarray, size: np.ndarray, image_hw: tuple[int, int], sigma_cells: float = 1.0
) -> dict[str, np.ndarray]:
    """Detector targets (= a perfect detector's output) for known boxes.

    Each hand contributes a Gaussian of radius ``sigma_cells`` centred on the cell nearest its centre (peak exactly
    1 there); ``heat`` is the larger of the two. ``logsize``, ``offset`` (``centre / DET_STRIDE - cell``) and
    ``left`` (1 for the left hand) are those of the hand whose Gaussian is larger at the cell. A hand whose centre
    or size is NaN (absent) contributes nothing.

    Args:
        centre: ``(B, 2, 2)`` pixels; ``size``: ``(B, 2)`` pixels; ``image_hw``: ``(H, W)``.

    Returns:
        float32 ``heat (B, h, w)``, ``logsize (B, h, w)``, ``offset (B, 2, h, w)``, ``left (B, h, w)``; per hand
        the training targets ``cell (B, 2, 2)`` int64 ``(i, j)`` of its centre (clipped into the map),
        ``hand_logsize (B, 2)``, ``hand_offset (B, 2, 2)`` float32 and ``present (B, 2)`` bool.
    """
    H, W = image_hw  # noqa: N806
    h, w = -(-H // DET_STRIDE), -(-W // DET_STRIDE)
    centre = np.asarray(centre, dtype=np.float64)
    size = np.asarray(size, dtype=np.float64)
    present = np.isfinite(centre).all(axis=-1) & np.isfinite(size) & (size > 0)
    g = np.where(present[..., None], centre, 0.0) / DET_STRIDE  # (B, 2, 2) in cells (u, v)
    cj = np.clip(np.rint(g[..., 0]), 0, w - 1).astype(np.int64)
    ci = np.clip(np.rint(g[..., 1]), 0, h - 1).astype(np.int64)
    ii, jj = np.arange(h)[:, None], np.arange(w)[None, :]
    d2 = (ii - ci[..., None, None]) ** 2 + (jj - cj[..., None, None]) ** 2
    gauss = np.exp(-d2 / (2.0 * sigma_cells**2)) * present[..., None, None]  # (B, 2, h, w)
    owner = np.argmax(gauss, axis=1)  # (B, h, w): 0 where the left Gaussian is at least as large
    logs = np.log(np.where(present, size, 1.0) / max(H, W))  # (B, 2)
    du = np.broadcast_to(g[..., 0, None, None] - jj, gauss.shape)
    dv = np.broadcast_to(g[..., 1, None, None] - ii, gauss.shape)
    off = np.stack([du, dv], axis=2)  # (B, 2, 2, h, w)
    pick = owner[:, None]  # (B, 1, h, w)
    logsize = np.take_along_axis(np.broadcast_to(logs[..., None, None], gauss.shape), pick, 1)[:, 0]
    offset = np.take_along_axis(off, pick[:, :, None], 1)[:, 0]
    return {
        "heat": gauss.max(axis=1).astype(np.float32),
        "logsize": logsize.astype(np.float32),
        "offset": offset.astype(np.float32),
        "left": (owner == 0).astype(np.float32),
        "cell": np.stack([ci, cj], axis=-1),
        "hand_logsize": logs.astype(np.float32),
        "hand_offset": (g - np.stack([cj, ci], axis=-1)).astype(np.float32),
        "present": present,
    }


def decode_heatmaps(heat: Tensor) -> Tensor:
    """Keypoints from crop heatmaps: arg-max refined by the centroid of its 3 x 3 neighbourhood (weights
    ``max(heat, 0)``), in crop pixels (``KP_STRIDE x`` cells).

    Args:
        heat: ``(B, K, h, w)``.

    Returns:
        ``(B, K, 2)`` crop pixels ``(a, b)``.
    """
    b, k, h, w = heat.shape
    idx = heat.reshape(b, k, -1).argmax(dim=-1)
    i, j = idx // w, idx % w
    pad = F.pad(heat.clamp_min(0.0), (1, 1, 1, 1))
    d = torch.arange(-1, 2, device=heat.device)
    rows = (i[..., None, None] + 1 + d[:, None]).expand(b, k, 3, 3)
    cols = (j[..., None, None] + 1 + d[None, :]).expand(b, k, 3, 3)
    bb = torch.arange(b, device=heat.device)[:, None, None, None].expand(b, k, 3, 3)
    kk = torch.arange(k, device=heat.device)[None, :, None, None].expand(b, k, 3, 3)
    win = pad[bb, kk, rows, cols]  # (B, K, 3, 3)
    total = win.sum(dim=(-1, -2)).clamp_min(1e-12)
    di = (win * d[:, None]).sum(dim=(-1, -2)) / total
    dj = (win * d[None, :]).sum(dim=(-1, -2)) / total
    return KP_STRIDE * torch.stack([j + dj, i + di], dim=-1)


# ------------------------------------------------------------------------------------------ training data
def _frames_present(frames: TwoHandFrames) -> np.ndarray:
    kp = frames.keypoints2d
    return np.isfinite(kp).all(axis=(2, 3)) & np.isfinite(frames.keypoints3d).all(axis=(2, 3))


class _Stream(torch.utils.data.IterableDataset):
    """Endless random training batches (deterministic in ``seed``) of one network's kind."""

    def __init__(self, kind: str, frames: TwoHandFrames, c: dict[str, Any], seed: int) -> None:
        super().__init__()
        self.kind, self.c, self.seed = kind, c, seed
        self.rgb = torch.as_tensor(np.ascontiguousarray(frames.rgb))  # (N, H, W, 3) uint8
        self.hw = frames.size
        centre, size = gt_boxes(frames.keypoints2d)
        present = _frames_present(frames)
        self.centre, self.size, self.present = centre, size, present
        self.kp2d = torch.as_tensor(frames.keypoints2d, dtype=torch.float32)
        rr = frames.keypoints3d - frames.keypoints3d[:, :, :1]
        rr[:, 0, :, 0] *= -1.0  # the left hand mirrored: it is seen in a flipped crop
        self.kp_rr = torch.as_tensor(rr, dtype=torch.float32)
        self.pairs = np.argwhere(present)  # (P, 2) (frame, hand)
        if kind == "det":
            maps = detection_maps(centre, size, self.hw)
            self.maps = {k: torch.as_tensor(v) for k, v in maps.items()}
        elif len(self.pairs) == 0:
            raise ValueError("crop baselines: no hand with finite keypoints in the training frames")

    def __iter__(self):
        gen = np.random.default_rng([self.seed, ("det", "kp", "mano").index(self.kind)])
        while True:
            yield self.det_batch(gen) if self.kind == "det" else self.crop_batch(gen)

    def det_batch(self, gen: np.random.Generator) -> dict[str, Tensor]:
        idx = torch.as_tensor(gen.integers(0, len(self.rgb), int(self.c["det_batch"])))
        return {"image": _normalise_rgb(self.rgb[idx]), **{k: v[idx] for k, v in self.maps.items()}}

    def crop_batch(self, gen: np.random.Generator, jitter: bool = True) -> dict[str, Tensor]:
        key = "kp_batch" if self.kind == "kp" else "mano_batch"
        pick = self.pairs[gen.integers(0, len(self.pairs), int(self.c[key]))]
        f, hand = pick[:, 0], pick[:, 1]
        size = self.size[f, hand]
        centre = self.centre[f, hand].copy()
        if jitter:
            centre += gen.normal(0.0, self.c["crop_jitter_shift"], (len(f), 2)) * size[:, None]
            size = size * np.exp(gen.normal(0.0, self.c["crop_jitter_scale"], len(f)))
        box = torch.as_tensor(np.concatenate([centre, (self.c["crop_scale"] * size)[:, None]], 1), dtype=torch.float32)
        flip = torch.as_tensor(hand == 0)
        ft, ht = torch.as_tensor(f), torch.as_tensor(hand)
        crops = extract_crops(_normalise_rgb(self.rgb[ft]), box, flip, int(self.c["crop_px"]))
        kp_crop = image_to_crop(self.kp2d[ft, ht], box, flip, int(self.c["crop_px"]))
        return {"crop": crops, "kp_crop": kp_crop, "kp_rr": self.kp_rr[ft, ht], "box": box, "flip": flip}


def _cosine(steps: int) -> Callable[[int], float]:
    return lambda step: 0.5 * (1.0 + math.cos(math.pi * min(1.0, step / max(1, steps))))


class _Module(L.LightningModule):
    """Shared Lightning plumbing: Adam with a half-cosine decay, loss history, logging under ``crop_<kind>/``."""

    kind = ""

    def __init__(self, net: nn.Module, lr: float, steps: int) -> None:
        super().__init__()
        self.net, self.lr, self.steps = net, float(lr), int(steps)
        self.history: list[float] = []

    def terms(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        raise NotImplementedError

    def total(self, terms: dict[str, Tensor]) -> Tensor:
        return terms["loss"]

    def training_step(self, batch: dict[str, Tensor], batch_idx: int) -> Tensor:
        terms = self.terms(batch)
        loss = self.total(terms)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"crop baselines: non-finite {self.kind} loss at step {self.global_step}")
        bsz = int(next(iter(batch.values())).shape[0])
        for k, v in terms.items():
            self.log(f"crop_{self.kind}/{k}", v.detach(), batch_size=bsz)
        self.history.append(float(loss.detach()))
        return loss

    def configure_optimizers(self) -> dict[str, Any]:
        opt = torch.optim.Adam(self.net.parameters(), lr=self.lr)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, _cosine(self.steps))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step", "frequency": 1}}


def _focal(logits: Tensor, target: Tensor) -> Tensor:
    """CenterNet's penalty-reduced focal loss (alpha 2, beta 4), normalised by the number of centres."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target >= 1.0 - 1e-6
    lpos = -((1 - p) ** 2) * torch.log(p) * pos
    lneg = -((1 - target) ** 4) * p**2 * torch.log(1 - p) * ~pos
    return (lpos.sum() + lneg.sum()) / pos.sum().clamp_min(1)


class _DetectorModule(_Module):
    kind = "det"

    def terms(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        out = self.net(batch["image"])
        b = out.shape[0]
        heat = _focal(out[:, 0], batch["heat"])
        cell, present = batch["cell"], batch["present"].float()
        bi = torch.arange(b, device=out.device)[:, None].expand(b, 2)
        ci, cj = cell[..., 0], cell[..., 1]
        at = out.permute(0, 2, 3, 1)[bi, ci, cj]  # (B, 2 hands, 5 channels) at each hand's centre cell
        n = present.sum().clamp_min(1)
        size = ((at[..., 1] - batch["hand_logsize"]).abs() * present).sum() / n
        offset = ((at[..., 2:4] - batch["hand_offset"]).abs().sum(-1) * present).sum() / n
        is_left = torch.tensor([1.0, 0.0], device=out.device).expand(b, 2)
        hand = (F.binary_cross_entropy_with_logits(at[..., 4], is_left, reduction="none") * present).sum() / n
        loss = heat + size + offset + hand
        return {"heat": heat, "size": size, "offset": offset, "handedness": hand, "loss": loss}


class _KeypointModule(_Module):
    kind = "kp"

    def __init__(self, net: nn.Module, lr: float, steps: int, sigma: float) -> None:
        super().__init__(net, lr, steps)
        self.sigma = float(sigma)

    def terms(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        logits = self.net(batch["crop"])
        b, k, h, w = logits.shape
        g = batch["kp_crop"] / KP_STRIDE  # (B, 21, 2) cells (u, v)
        jj = torch.arange(w, device=logits.device, dtype=logits.dtype)
        ii = torch.arange(h, device=logits.device, dtype=logits.dtype)
        gu = torch.exp(-((jj - g[..., 0:1]) ** 2) / (2 * self.sigma**2))  # (B, 21, w)
        gv = torch.exp(-((ii - g[..., 1:2]) ** 2) / (2 * self.sigma**2))  # (B, 21, h)
        target = (gv[..., :, None] * gu[..., None, :]).reshape(b, k, -1)
        target = target / target.sum(-1, keepdim=True).clamp_min(1e-12)  # a keypoint outside the crop: ~0 weight
        logp = torch.log_softmax(logits.reshape(b, k, -1), dim=-1)
        kl = (torch.xlogy(target, target) - target * logp).sum(-1).mean()  # cross-entropy minus target entropy
        with torch.no_grad():
            err = (decode_heatmaps(logp.exp().reshape(b, k, h, w)) - batch["kp_crop"]).norm(dim=-1).mean()
        return {"kl": kl, "err_px": err, "loss": kl}


class _ManoModule(_Module):
    kind = "mano"

    def __init__(self, net: CropManoNet, lr: float, steps: int, hand: nn.Module, c: dict[str, Any]) -> None:
        super().__init__(net, lr, steps)
        self.hand = hand
        self.w = {k: float(c[k]) for k in ("w_2d", "w_3d", "w_beta", "w_pose")}
        self.crop_px = int(c["crop_px"])

    def terms(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        out = self.net(batch["crop"])
        p = mano_keypoints(self.hand, out)
        proj = weak_perspective(p, out["scale"], out["centre"])
        e2d = (proj - batch["kp_crop"]).norm(dim=-1).mean() * (100.0 / self.crop_px)
        e3d = (p - batch["kp_rr"]).norm(dim=-1).mean() * 100.0
        beta = (out["betas"] ** 2).mean()
        pose = (out["pose"] ** 2).mean()
        return {"e_2d": e2d, "e_3d_cm": e3d, "beta": beta, "pose": pose}

    def total(self, terms: dict[str, Tensor]) -> Tensor:
        w = self.w
        return (
            w["w_2d"] * terms["e_2d"]
            + w["w_3d"] * terms["e_3d_cm"]
            + w["w_beta"] * terms["beta"]
            + (w["w_pose"] * terms["pose"])
        )


def _mano_priors(frames: TwoHandFrames, c: dict[str, Any]) -> tuple[Tensor, Tensor, float]:
    """Training means in the right-hand frame: articulation ``(45,)``, rotation ``(3, 3)`` (chordal mean) and the
    median weak-perspective scale (crop px per metre, on the true boxes)."""
    from hands.models.rotations import axis_angle_to_matrix, conjugate_mirror, mirror_axis_angle

    present = _frames_present(frames)
    pose = torch.as_tensor(frames.pose, dtype=torch.float64).clone()
    orient = torch.as_tensor(frames.global_orient, dtype=torch.float64).clone()
    pose[:, 0] = mirror_axis_angle(pose[:, 0])
    rot = axis_angle_to_matrix(orient)
    rot[:, 0] = conjugate_mirror(rot[:, 0])
    mask = torch.as_tensor(present)
    pose_mean = pose[mask].mean(dim=0)
    u, _, vh = torch.linalg.svd(rot[mask].sum(dim=0))
    d = torch.sign(torch.linalg.det(u @ vh))
    rot_mean = u @ torch.diag(torch.stack([torch.ones_like(d), torch.ones_like(d), d])) @ vh
    _, size = gt_boxes(frames.keypoints2d)
    f = np.sqrt(frames.K[:, 0, 0] * frames.K[:, 1, 1])[:, None]
    z = frames.keypoints3d[..., 2].mean(axis=-1)
    scale = (f / z) * c["crop_px"] / (c["crop_scale"] * size)
    return pose_mean.float(), rot_mean.float(), float(np.median(scale[present]))


# ------------------------------------------------------------------------------------------ the baselines
@dataclass
class CropBaselines:
    """The trained crop baselines (eval mode, CPU). Build with :func:`train_crop_baselines`.

    Attributes:
        config: the resolved config.
        detector, keypoints, mano: the three networks.
        hand: the built-in right hand (float32).
        history: per network (``"det"``, ``"kp"``, ``"mano"``) the training loss of every step.
        train_seconds: per network, wall time of its ``trainer.fit``.
        train_cpu_seconds: per network, CPU time of the process during its ``trainer.fit`` (all threads).
    """

    config: dict[str, Any]
    detector: HandDetectorNet
    keypoints: CropHeatmapNet
    mano: CropManoNet
    hand: nn.Module
    history: dict[str, list[float]] = field(default_factory=dict)
    train_seconds: dict[str, float] = field(default_factory=dict)
    train_cpu_seconds: dict[str, float] = field(default_factory=dict)

    @torch.inference_mode()
    def detect(self, rgb: np.ndarray) -> Detections:
        """Hand boxes of ``(B, H, W, 3)`` uint8 frames (:func:`decode_detections`)."""
        maps = self.detector.eval().maps(_normalise_rgb(rgb))
        return decode_detections({k: v.numpy() for k, v in maps.items()}, tuple(rgb.shape[1:3]), self.config)

    def crop_boxes(self, det: Detections) -> np.ndarray:
        """``(B, 2, 3)`` crop squares ``(cu, cv, side)`` of detections (side = ``crop_scale`` x size)."""
        return np.concatenate([det.centre, self.config["crop_scale"] * det.size[..., None]], axis=-1)

    @torch.inference_mode()
    def predict(self, frames: TwoHandFrames) -> dict[str, MethodResult]:
        """Run both methods frame by frame (timed per frame; module docstring).

        Args:
            frames: ``N`` frames (only ``rgb`` and ``K`` are read).

        Returns:
            ``{METHOD_MANO: ..., METHOD_2D: ...}`` :class:`~hands.papers.rgb2hands.baselines.MethodResult` with
            ``keypoints3d (N, 2, 21, 3)`` m (NaN for the 2-D method and on missed frames), ``keypoints2d
            (N, 2, 21, 2)`` px (NaN on missed frames), ``missed (N,)``, ``runtime_ms (N,)``; ``params``: both get
            ``detect_ms (N,)`` (detection share of the runtime), ``box (N, 2, 3)`` ``(cu, cv, side)`` crop squares,
            ``score (N, 2)``, ``status (N, 2)``; the MANO method also ``betas (N, 2, K)``, ``pose (N, 2, 45)`` and
            ``global_orient (N, 2, 3)`` in each hand's own model axes, and ``centroid (N, 2, 3)`` metres, where each
            hand's keypoint centroid was placed (NaN on missed frames).
        """
        from hands.models.rotations import matrix_to_axis_angle, mirror_axis_angle
        from hands.models.two_hands import mirror_points

        c = self.config
        cp = int(c["crop_px"])
        for net in (self.detector, self.keypoints, self.mano):
            net.eval()
        n = len(frames)
        k = self.mano.n_betas
        nan = np.nan
        kp2_h = np.full((n, 2, 21, 2), nan)
        kp2_m = np.full((n, 2, 21, 2), nan)
        kp3_m = np.full((n, 2, 21, 3), nan)
        betas, pose, orient = np.full((n, 2, k), nan), np.full((n, 2, 45), nan), np.full((n, 2, 3), nan)
        centroid = np.full((n, 2, 3), nan)
        ms_det, ms_h, ms_m = np.zeros(n), np.zeros(n), np.zeros(n)
        boxes, score, status = np.full((n, 2, 3), nan), np.zeros((n, 2)), np.zeros((n, 2), dtype=np.int8)
        flip = torch.tensor([True, False])
        if n:  # warm-up (first-call allocations), not timed
            warm = _normalise_rgb(frames.rgb[:1])
            self.detector(warm)
            crops = extract_crops(warm.expand(2, -1, -1, -1), torch.tensor([[8.0, 8.0, 16.0]] * 2), flip, cp)
            self.keypoints(crops)
            mano_keypoints(self.hand, self.mano(crops))
        for t in range(n):
            t0 = time.perf_counter()
            det = self.detect(frames.rgb[t : t + 1])
            t1 = time.perf_counter()
            ms_det[t] = 1e3 * (t1 - t0)
            box = self.crop_boxes(det)[0]
            boxes[t], score[t], status[t] = box, det.score[0], det.status[0]
            if det.missed[0]:
                ms_h[t] = ms_m[t] = ms_det[t]
                continue
            box_t = torch.as_tensor(box, dtype=torch.float32)
            crops = extract_crops(_normalise_rgb(frames.rgb[t : t + 1]).expand(2, -1, -1, -1), box_t, flip, cp)
            t2 = time.perf_counter()
            logits = self.keypoints(crops)
            ab = decode_heatmaps(torch.softmax(logits.flatten(2), dim=-1).reshape(logits.shape))
            kp2_h[t] = crop_to_image(ab, box_t, flip, cp).numpy()
            t3 = time.perf_counter()
            out = self.mano(crops)
            p = mano_keypoints(self.hand, out)  # (2, 21, 3) right-hand frame
            uv = crop_to_image(weak_perspective(p, out["scale"], out["centre"]), box_t, flip, cp)
            p = torch.stack([mirror_points(p[0]), p[1]])
            K = torch.as_tensor(frames.K[t], dtype=torch.float32)  # noqa: N806
            s_img = out["scale"] * box_t[:, 2] / cp  # image px per metre
            z = torch.sqrt(K[0, 0] * K[1, 1]) / s_img
            o = crop_to_image(out["centre"][:, None], box_t, flip, cp)[:, 0]
            ray = torch.stack([(o[:, 0] - K[0, 2]) / K[0, 0], (o[:, 1] - K[1, 2]) / K[1, 1], torch.ones(2)], -1)
            cen = z[:, None] * ray
            kp3_m[t] = (p - p.mean(dim=1, keepdim=True) + cen[:, None]).numpy()
            kp2_m[t] = uv.numpy()
            t4 = time.perf_counter()
            ms_h[t] = 1e3 * (t3 - t0)
            ms_m[t] = 1e3 * (t4 - t3 + t2 - t0)
            rot = matrix_to_axis_angle(out["rotation"].double())
            betas[t] = out["betas"].numpy()
            pose[t, 1], orient[t, 1] = out["pose"][1].numpy(), rot[1].numpy()
            pose[t, 0] = mirror_axis_angle(out["pose"][0]).numpy()
            orient[t, 0] = mirror_axis_angle(rot[0]).numpy()
            centroid[t] = cen.numpy()
        missed = (status != DETECTED).any(axis=1)
        common = {"detect_ms": ms_det, "box": boxes, "score": score, "status": status}
        return {
            METHOD_MANO: MethodResult(
                keypoints3d=kp3_m, keypoints2d=kp2_m, missed=missed.copy(), runtime_ms=ms_m,
                params={**common, "betas": betas, "pose": pose, "global_orient": orient, "centroid": centroid},
            ),
            METHOD_2D: MethodResult(
                keypoints3d=np.full((n, 2, 21, 3), nan), keypoints2d=kp2_h, missed=missed.copy(), runtime_ms=ms_h,
                params=dict(common),
            ),
        }  # fmt: skip


def train_crop_baselines(
    config: dict[str, Any] | None, train_sets: dict[str, TwoHandFrames], trainer_factory: Callable[..., Any]
) -> CropBaselines:
    """Train the hand detector, the crop heatmap detector and the crop MANO regressor (module docstring).

    Args:
        config: settings over :data:`CROP_DEFAULTS` (unknown keys are an error).
        train_sets: named training frame sets; all of them are used (concatenated).
        trainer_factory: ``trainer_factory(**kwargs) -> lightning.Trainer`` (e.g. ``RowContext.trainer``), called
            once per network with ``max_steps`` and ``log_every_n_steps``. Metrics are logged as
            ``crop_det/*``, ``crop_kp/*``, ``crop_mano/*``.

    Returns:
        :class:`CropBaselines` (CPU, eval mode) with the per-step loss history and the training wall times.

    Raises:
        ValueError: bad config, no training frames, or no hand with finite keypoints.
    """
    from hands.models.hand_model import load_hand_model

    c = resolve_crop_config(config)
    sets = [s for s in train_sets.values() if len(s)]
    if not sets:
        raise ValueError("crop baselines: no training frames")
    frames = TwoHandFrames.concatenate(sets) if len(sets) > 1 else sets[0]
    seed = int(c["seed"])
    hand = load_hand_model("builtin", "right", dtype=torch.float32)
    n_betas = int(frames.betas.shape[-1])
    if n_betas > hand.n_betas:
        raise ValueError(f"crop baselines: frames have {n_betas} betas, the built-in hand {hand.n_betas}")
    torch.manual_seed(seed)
    detector = HandDetectorNet(int(c["det_width"]))
    kp_net = CropHeatmapNet(int(c["kp_width"]))
    mano_net = CropManoNet(int(c["mano_width"]), int(c["crop_px"]), n_betas)
    mano_net.set_priors(*_mano_priors(frames, c))
    modules = {
        "det": _DetectorModule(detector, c["det_lr"], c["det_steps"]),
        "kp": _KeypointModule(kp_net, c["kp_lr"], c["kp_steps"], c["kp_sigma"]),
        "mano": _ManoModule(mano_net, c["mano_lr"], c["mano_steps"], hand, c),
    }
    history, seconds, cpu = {}, {}, {}
    for kind, module in modules.items():
        steps = int(c[f"{kind}_steps"])
        loader = torch.utils.data.DataLoader(_Stream(kind, frames, c, seed), batch_size=None)
        trainer = trainer_factory(max_steps=steps, log_every_n_steps=max(1, min(50, steps // 10)))
        t0, c0 = time.perf_counter(), time.process_time()
        trainer.fit(module, loader)
        seconds[kind] = time.perf_counter() - t0
        cpu[kind] = time.process_time() - c0
        history[kind] = list(module.history)
    for net in (detector, kp_net, mano_net, hand):
        net.cpu().eval()
    return CropBaselines(c, detector, kp_net, mano_net, hand, history, seconds, cpu)


def save_crop_baselines(baselines: CropBaselines, path: str | Path) -> Path:
    """Write trained crop baselines (config, the three networks' weights, training history) atomically."""
    import os

    path = Path(path)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    blob = {
        "format": "hands.rgb2hands.crop/1",
        "config": baselines.config,
        "n_betas": baselines.mano.n_betas,
        "state": {k: getattr(baselines, k).state_dict() for k in ("detector", "keypoints", "mano")},
        "history": baselines.history,
        "train_seconds": baselines.train_seconds,
        "train_cpu_seconds": baselines.train_cpu_seconds,
    }
    torch.save(blob, tmp)
    os.replace(tmp, path)
    return path


def load_crop_baselines(path: str | Path) -> CropBaselines:
    """Read what :func:`save_crop_baselines` wrote; a missing or corrupt file is a one-line HandsError."""
    from hands.errors import HandsError
    from hands.models.hand_model import load_hand_model

    try:
        blob = torch.load(Path(path), map_location="cpu", weights_only=False)
        if not isinstance(blob, dict) or blob.get("format") != "hands.rgb2hands.crop/1":
            raise ValueError("unknown format")
        c = blob["config"]
        nets = {
            "detector": HandDetectorNet(int(c["det_width"])),
            "keypoints": CropHeatmapNet(int(c["kp_width"])),
            "mano": CropManoNet(int(c["mano_width"]), int(c["crop_px"]), int(blob["n_betas"])),
        }
        for name, net in nets.items():
            net.load_state_dict(blob["state"][name])
            net.eval()
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user error
        raise HandsError(f"{path}: not a crop-baselines checkpoint ({type(exc).__name__}: {exc})") from None
    hand = load_hand_model("builtin", "right", dtype=torch.float32).eval()
    return CropBaselines(
        c,
        nets["detector"],
        nets["keypoints"],
        nets["mano"],
        hand,
        blob["history"],
        blob["train_seconds"],
        blob["train_cpu_seconds"],
    )
