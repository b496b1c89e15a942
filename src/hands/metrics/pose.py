"""Keypoint metrics: MPJPE (single hand and the thesis's two-hand variants), PCK / PCF curves and their AUC.

Inputs are joint positions in METRES, outputs are in MILLIMETRES (``*_mm``) or fractions in ``[0, 1]``.
Two-hand arrays have shape ``(..., 2, J, 3)`` with the hand axis ordered ``(right, left)``
(:data:`RIGHT` = 0, :data:`LEFT` = 1) and the root (wrist) at joint index ``root`` (0 in the ``hands``
21-keypoint order). Masks mark annotated / evaluated joints; the mean is taken over all of them together
("N is the total number of annotated joints", Eq. A.1), not per frame.

Two-hand MPJPE variants of chapter 6 (Appendix A.9.1, followed exactly):

* Global (Eq. A.1): ``MPJPE_Global = 1/N sum_i |P^_i - P_i|_2`` -- "computed *without any alignment*".
* RRR (Eq. A.2, A.3): ``R_r(P_i) = P_i - P_right_root``;
  ``MPJPE_RRR = 1/N sum_i |R_r(P^_i) - R_r(P_i)|_2`` (prediction relative to the PREDICTED right root,
  ground truth relative to the ground-truth right root).
* RR (Eq. A.4, A.5): ``R(P_i) = P_i - root(P_i)`` with the root of the hand joint i belongs to;
  ``MPJPE_RR = 1/N sum_i |R(P^_i) - R(P_i)|_2``.

The roots are always used for the alignment (they are annotated in InterHand2.6M / MultiHands); ``mask`` only
selects which joints enter the mean (e.g. occluded joints for Table 6.1's RR*). Root joints themselves have
zero RR error and are included in N like every other masked joint, as in Eq. A.5.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hands.metrics._utils import as_f64, as_mask, check_points, check_same_shape

__all__ = [
    "RIGHT",
    "LEFT",
    "ALIGNMENTS",
    "joint_errors_mm",
    "mpjpe_mm",
    "root_relative",
    "right_root_relative",
    "align_two_hand_pose",
    "mpjpe_global_mm",
    "mpjpe_rrr_mm",
    "mpjpe_rr_mm",
    "mpjpe_per_frame_mm",
    "annotation_min_max_mpjpe_mm",
    "pck_curve",
    "pcf_curve",
    "auc",
    "auc_0_50mm",
    "subset_mpjpe_mm",
    "threshold_grid_mm",
]

RIGHT, LEFT = 0, 1
ALIGNMENTS = ("global", "rrr", "rr")


def _pair(pred: Any, gt: Any) -> tuple[np.ndarray, np.ndarray]:
    p, g = as_f64(pred, "pred"), as_f64(gt, "gt")
    check_points(p, "pred")
    check_same_shape(p, g, "pred", "gt")
    return p, g


def _two_hands(pred: Any, gt: Any) -> tuple[np.ndarray, np.ndarray]:
    p, g = _pair(pred, gt)
    if p.ndim < 3 or p.shape[-3] != 2:
        raise ValueError(f"pred: expected two hands of shape (..., 2, J, 3), got {p.shape}")
    return p, g


def _masked_mean(values: np.ndarray, mask: np.ndarray) -> float:
    n = int(mask.sum())
    return float(values[mask].sum() / n) if n else float("nan")


def joint_errors_mm(pred: Any, gt: Any) -> np.ndarray:
    """Euclidean error of each joint, ``1000 |pred - gt|_2``.

    Args:
        pred: ``(..., K, 3)`` metres.
        gt: ``(..., K, 3)`` metres.

    Returns:
        ``(..., K)`` millimetres.
    """
    p, g = _pair(pred, gt)
    return 1000.0 * np.linalg.norm(p - g, axis=-1)


def mpjpe_mm(pred: Any, gt: Any, mask: Any = None, root: int | None = None) -> float:
    """Mean per-joint position error over all (masked) joints, in mm.

    Args:
        pred: ``(..., K, 3)`` metres.
        gt: ``(..., K, 3)`` metres.
        mask: ``(..., K)`` bool, joints to average (default all).
        root: if given, both sets are first made relative to their own joint ``root`` (root-relative MPJPE of
            a single hand); ``None`` = no alignment.

    Returns:
        Scalar mm (NaN if the mask is empty).

    Example:
        >>> mpjpe_mm(np.zeros((1, 2, 3)), np.array([[[0.003, 0.004, 0.0], [0.0, 0.0, 0.0]]]))
        2.5
    """
    p, g = _pair(pred, gt)
    if root is not None:
        p, g = root_relative(p, root), root_relative(g, root)
    err = joint_errors_mm(p, g)
    return _masked_mean(err, as_mask(mask, err.shape))


def root_relative(points: Any, root: int = 0) -> np.ndarray:
    """``R(P_i) = P_i - root(P_i)`` (Eq. A.4): each hand relative to its own root joint.

    Args:
        points: ``(..., J, 3)``; for two hands ``(..., 2, J, 3)`` (each hand uses its own root).
        root: index of the root joint along ``J``.

    Returns:
        ``(..., J, 3)``.
    """
    p = as_f64(points, "points")
    check_points(p, "points")
    return p - p[..., root : root + 1, :]


def right_root_relative(points: Any, root: int = 0) -> np.ndarray:
    """``R_r(P_i) = P_i - P_right_root`` (Eq. A.2): both hands relative to the RIGHT hand's root.

    Args:
        points: ``(..., 2, J, 3)``, hand axis ``(right, left)``.
        root: index of the root joint along ``J``.

    Returns:
        ``(..., 2, J, 3)``.
    """
    p = as_f64(points, "points")
    if p.ndim < 3 or p.shape[-3] != 2 or p.shape[-1] != 3:
        raise ValueError(f"points: expected two hands of shape (..., 2, J, 3), got {p.shape}")
    return p - p[..., RIGHT : RIGHT + 1, root : root + 1, :]


def align_two_hand_pose(points: Any, alignment: str, root: int = 0) -> np.ndarray:
    """Apply one of the chapter-6 alignments to two-hand joints (used by the MPJPE and MMD variants).

    Args:
        points: ``(..., 2, J, 3)``.
        alignment: ``"global"`` (identity, Eq. A.1), ``"rrr"`` (Eq. A.2) or ``"rr"`` (Eq. A.4).
        root: root joint index.

    Returns:
        ``(..., 2, J, 3)``.
    """
    if alignment == "global":
        p = as_f64(points, "points")
        if p.ndim < 3 or p.shape[-3] != 2 or p.shape[-1] != 3:
            raise ValueError(f"points: expected two hands of shape (..., 2, J, 3), got {p.shape}")
        return p
    if alignment == "rrr":
        return right_root_relative(points, root)
    if alignment == "rr":
        p = right_root_relative(points, root)  # validates the two-hand shape
        return root_relative(p, root)
    raise ValueError(f"alignment: expected one of {ALIGNMENTS}, got {alignment!r}")


def mpjpe_global_mm(pred: Any, gt: Any, mask: Any = None) -> float:
    """Global MPJPE (Eq. A.1), no alignment: ``1/N sum_i |P^_i - P_i|_2``.

    Args:
        pred: ``(..., 2, J, 3)`` metres.
        gt: ``(..., 2, J, 3)`` metres.
        mask: ``(..., 2, J)`` annotated joints.

    Returns:
        mm.
    """
    p, g = _two_hands(pred, gt)
    return mpjpe_mm(p, g, mask)


def mpjpe_rrr_mm(pred: Any, gt: Any, mask: Any = None, root: int = 0) -> float:
    """Right-Root-Relative MPJPE (Eq. A.3): ``1/N sum_i |R_r(P^_i) - R_r(P_i)|_2``, ``R_r`` of Eq. A.2.

    Args:
        pred: ``(..., 2, J, 3)`` metres.
        gt: ``(..., 2, J, 3)`` metres.
        mask: ``(..., 2, J)`` joints to average.
        root: root joint index.

    Returns:
        mm.
    """
    p, g = _two_hands(pred, gt)
    return mpjpe_mm(right_root_relative(p, root), right_root_relative(g, root), mask)


def mpjpe_rr_mm(pred: Any, gt: Any, mask: Any = None, root: int = 0) -> float:
    """Root-Relative MPJPE (Eq. A.5): ``1/N sum_i |R(P^_i) - R(P_i)|_2``, ``R`` of Eq. A.4 (per hand).

    Args:
        pred: ``(..., 2, J, 3)`` metres.
        gt: ``(..., 2, J, 3)`` metres.
        mask: ``(..., 2, J)`` joints to average (RR* of Table 6.1: the occluded joints).
        root: root joint index.

    Returns:
        mm.
    """
    p, g = _two_hands(pred, gt)
    return mpjpe_mm(root_relative(p, root), root_relative(g, root), mask)


def mpjpe_per_frame_mm(pred: Any, gt: Any, mask: Any = None, alignment: str = "global", root: int = 0):
    """Per-frame two-hand MPJPE (mean over the frame's masked joints) after a chapter-6 alignment.

    Args:
        pred: ``(..., 2, J, 3)`` metres.
        gt: ``(..., 2, J, 3)`` metres.
        mask: ``(..., 2, J)``.
        alignment: ``"global"``, ``"rrr"`` or ``"rr"`` (see :func:`align_two_hand_pose`).
        root: root joint index.

    Returns:
        ``(...)`` mm; NaN for frames without masked joints.
    """
    p, g = _two_hands(pred, gt)
    err = joint_errors_mm(align_two_hand_pose(p, alignment, root), align_two_hand_pose(g, alignment, root))
    m = as_mask(mask, err.shape)
    n = m.sum(axis=(-2, -1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, (err * m).sum(axis=(-2, -1)) / n, np.nan)


def annotation_min_max_mpjpe_mm(
    pred: Any, annotations: Any, mask: Any = None, alignment: str = "global", root: int = 0
) -> tuple[float, float]:
    """MPJPE against the closest and the farthest of several annotations per frame (Table 6.1).

    For each frame the per-frame MPJPE (:func:`mpjpe_per_frame_mm`) to each of its ``A`` plausible
    annotations (MultiHands) is computed; the minimum and maximum over annotations are averaged over frames.

    Args:
        pred: ``(B, 2, J, 3)`` one prediction per frame, metres.
        annotations: ``(B, A, 2, J, 3)`` metres.
        mask: ``(B, 2, J)`` or ``(B, A, 2, J)`` joints to average.
        alignment: ``"global"``, ``"rrr"`` or ``"rr"``.
        root: root joint index.

    Returns:
        ``(mean over frames of the min, mean over frames of the max)`` in mm; frames without masked joints
        are skipped.
    """
    p = as_f64(pred, "pred")
    a = as_f64(annotations, "annotations")
    if p.ndim != 4 or p.shape[1] != 2 or p.shape[-1] != 3:
        raise ValueError(f"pred: expected shape (B, 2, J, 3), got {p.shape}")
    if a.ndim != 5 or a.shape[0] != p.shape[0] or a.shape[2:] != p.shape[1:]:
        raise ValueError(f"annotations: expected shape ({p.shape[0]}, A, {', '.join(map(str, p.shape[1:]))})")
    if mask is not None:
        m = np.asarray(mask).astype(bool)
        mask = np.broadcast_to(m[:, None] if m.ndim == 3 else m, a.shape[:-1])
    per = mpjpe_per_frame_mm(np.broadcast_to(p[:, None], a.shape), a, mask, alignment, root)  # (B, A)
    keep = ~np.isnan(per).all(axis=1)
    if not keep.any():
        return float("nan"), float("nan")
    return float(np.nanmin(per[keep], axis=1).mean()), float(np.nanmax(per[keep], axis=1).mean())


def threshold_grid_mm(stop: float, steps: int = 100, start: float = 0.0) -> np.ndarray:
    """Evenly spaced thresholds ``linspace(start, stop, steps)`` in mm (FreiHAND: 0-50 mm, 100 steps)."""
    return np.linspace(start, stop, steps)


def _curve_inputs(errors_mm: Any, thresholds: Any, mask: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    e = as_f64(errors_mm, "errors_mm")
    t = as_f64(thresholds, "thresholds_mm")
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"thresholds_mm: expected a non-empty 1-d array, got shape {t.shape}")
    return e, t, as_mask(mask, e.shape)


def pck_curve(errors_mm: Any, thresholds_mm: Any, mask: Any = None) -> np.ndarray:
    """Percentage of Correct Keypoints: fraction of (masked) keypoints with error ``<= t`` for each ``t``.

    A keypoint is correct when its error is at most the threshold (``<=``, as in the FreiHAND evaluation
    code; Sec. 5.6.1 says "less than", which is the same curve for continuous errors).

    Args:
        errors_mm: ``(N, K)`` (or any shape) per-keypoint errors, mm (or px for 2D PCK).
        thresholds_mm: ``(T,)`` thresholds in the same unit.
        mask: same shape as ``errors_mm``, keypoints to count.

    Returns:
        ``(T,)`` fractions in ``[0, 1]`` (NaN if the mask is empty).
    """
    e, t, m = _curve_inputs(errors_mm, thresholds_mm, mask)
    v = np.sort(e[m])
    if v.size == 0:
        return np.full(t.shape, np.nan)
    return np.searchsorted(v, t, side="right") / v.size


def pcf_curve(errors_mm: Any, thresholds_mm: Any, mask: Any = None) -> np.ndarray:
    """Percentage of Correct Frames: a frame is correct if its MAXIMUM keypoint error is ``<= t``.

    Thesis Fig. 4.5 and Sec. 5.6.3 ("a frame is considered correct if the maximum keypoint error is under a
    threshold"). Only masked keypoints count; frames with no masked keypoint are ignored.

    Args:
        errors_mm: ``(N, K)`` per-keypoint errors of N frames, mm.
        thresholds_mm: ``(T,)``.
        mask: ``(N, K)``.

    Returns:
        ``(T,)`` fractions in ``[0, 1]``.
    """
    e, t, m = _curve_inputs(errors_mm, thresholds_mm, mask)
    if e.ndim != 2:
        raise ValueError(f"errors_mm: expected shape (N, K), got {e.shape}")
    frame_max = np.where(m, e, -np.inf).max(axis=1)[m.any(axis=1)]
    if frame_max.size == 0:
        return np.full(t.shape, np.nan)
    return np.searchsorted(np.sort(frame_max), t, side="right") / frame_max.size


def auc(thresholds: Any, curve: Any) -> float:
    """Area under a PCK/PCF curve by the trapezoidal rule, normalised by the threshold range to ``[0, 1]``.

    ``AUC = trapz(curve, t) / (t_max - t_min)`` (FreiHAND ``EvalUtil``).

    Args:
        thresholds: ``(T,)`` strictly increasing, ``T >= 2``.
        curve: ``(T,)`` values in ``[0, 1]``.

    Returns:
        Scalar in ``[0, 1]``.
    """
    t, c = as_f64(thresholds, "thresholds"), as_f64(curve, "curve")
    if t.ndim != 1 or t.shape != c.shape or t.size < 2:
        raise ValueError(f"thresholds and curve: expected equal 1-d shapes (T>=2), got {t.shape}, {c.shape}")
    if np.any(np.diff(t) <= 0):
        raise ValueError("thresholds: must be strictly increasing")
    area = float(np.sum(0.5 * (c[1:] + c[:-1]) * np.diff(t)))
    return area / float(t[-1] - t[0])


def auc_0_50mm(errors_mm: Any, mask: Any = None, steps: int = 100) -> float:
    """AUC of the PCK curve over 0-50 mm (0-5 cm) with ``steps`` thresholds: FreiHAND's KP / Mesh AUC.

    Args:
        errors_mm: ``(N, K)`` keypoint (or vertex) errors after alignment, mm.
        mask: same shape.
        steps: number of thresholds in ``linspace(0, 50, steps)`` (FreiHAND: 100).

    Returns:
        Scalar in ``[0, 1]``.

    Example:
        >>> round(auc_0_50mm(np.array([[0.0, 100.0]])), 3)  # one keypoint always within 0 mm, one never
        0.5
    """
    t = threshold_grid_mm(50.0, steps)
    return auc(t, pck_curve(errors_mm, t, mask))


def subset_mpjpe_mm(errors_mm: Any, subsets: Mapping[str, Sequence[int]], mask: Any = None) -> dict[str, float]:
    """Mean error over named keypoint subsets, e.g. Table 4.1's ``Lab-6``, ``Unlab-15``, ``All-21``.

    Args:
        errors_mm: ``(N, K)`` per-keypoint errors, mm.
        subsets: name -> keypoint indices into ``K``.
        mask: ``(N, K)`` keypoints to count.

    Returns:
        name -> mean mm over all frames and the subset's (masked) keypoints.
    """
    e = as_f64(errors_mm, "errors_mm")
    if e.ndim != 2:
        raise ValueError(f"errors_mm: expected shape (N, K), got {e.shape}")
    m = as_mask(mask, e.shape)
    out = {}
    for name, idx in subsets.items():
        idx = np.asarray(idx, dtype=np.int64)
        if idx.size and (idx.min() < -e.shape[1] or idx.max() >= e.shape[1]):
            raise ValueError(f"subsets[{name!r}]: index out of range for K={e.shape[1]}")
        out[name] = _masked_mean(e[:, idx], m[:, idx])
    return out
