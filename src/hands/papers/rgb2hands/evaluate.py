"""Chapter-5 evaluation (5.6.1): 2-D / 3-D keypoint errors, missed frames, PCK and PCF curves, runtime.

What is scored, as the thesis's benchmarks annotate it (one home: here):

* the **annotated frames** only (every 5th frame, ``TwoHandFrames.annotated``) and the 14 interior joints per hand
  (:data:`hands.papers.rgb2hands.frames.INTERIOR_14`);
* **2-D error** (pixels): on TZIONAS-like data only the *visible* joints (that dataset annotates visible joints
  only); on RGB2HANDS-like data every joint, occluded ones included (its annotators marked occluded joints they
  could infer). Pixels of the evaluated image size; ``*_2d_px_256`` columns rescale them to a 256-px-wide image
  so that profiles of different image sizes compare;
* **3-D error** (mm): visible joints only (depth is recovered by back-projection only where the joint is seen),
  after "Procrustes analysis without rotation" with ONE translation and ONE scale for both hands
  (:func:`hands.metrics.alignment.align_two_hands_translation_scale`, fitted on the scored joints of the frame);
* **missed frames**: annotated frames for which a method gives no estimate (the crop-based methods when a hand
  is not detected). Mean errors are over the frames with an estimate (as a table of per-frame errors can only
  be); the PCK / PCF curves count every joint of a missed frame as incorrect, so a method cannot gain by
  missing the hard frames;
* **PCK** (fraction of joints with error ``<= t``) and **PCF** (fraction of frames whose largest joint error is
  ``<= t``, 5.6.3) curves, 2-D in pixels of a 256-px image and 3-D in mm, and their areas (normalised to
  ``[0, 1]``) as scalar columns.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hands.metrics.alignment import align_two_hands_translation_scale
from hands.metrics.pose import auc, pcf_curve, pck_curve
from hands.papers.rgb2hands.frames import INTERIOR_14, TwoHandFrames

__all__ = ["REF_PX", "curves_of", "score", "undefined"]

REF_PX = 256  # 2-D errors are also reported in pixels of a 256-px image (the scene camera's native size)


def _errors(result: Any, frames: TwoHandFrames, all_joints_2d: bool) -> dict[str, np.ndarray]:
    ann = np.asarray(frames.annotated, dtype=bool)
    j = list(INTERIOR_14)
    gt2 = frames.keypoints2d[ann][:, :, j]  # (n, 2, 14, 2)
    gt3 = frames.keypoints3d[ann][:, :, j]
    # a joint without an annotation (NaN: the user's data) is never scored; 3-D only where visible and given
    has2 = np.isfinite(gt2).all(-1)
    visible = ~frames.occluded[ann][:, :, j] & has2  # (n, 2, 14)
    gt2 = np.nan_to_num(gt2)
    has3 = visible & np.isfinite(gt3).all(-1)
    gt3 = np.nan_to_num(gt3)
    missed = np.asarray(result.missed, dtype=bool)[ann]
    p2 = np.asarray(result.keypoints2d, dtype=np.float64)[ann][:, :, j]
    p3 = np.asarray(result.keypoints3d, dtype=np.float64)[ann][:, :, j]
    mask2 = has2 if all_joints_2d else visible
    e2 = np.linalg.norm(p2 - gt2, axis=-1)  # (n, 2, 14) px
    has3d = bool(np.isfinite(p3[~missed]).all()) and (~missed).any()
    e3 = np.full(e2.shape, np.nan)
    if has3d:
        ok = ~missed
        fit = ok & has3.any(axis=(1, 2))  # frames with at least one 3-D annotation
        aligned = align_two_hands_translation_scale(p3[fit], gt3[fit], has3[fit])
        e3[fit] = np.linalg.norm(aligned - gt3[fit], axis=-1) * 1000.0
    has3d = has3d and bool(has3.any())
    return {"e2": e2, "e3": e3, "mask2": mask2, "mask3": has3, "missed": missed, "has3d": np.array(has3d)}


def _mean(e: np.ndarray, mask: np.ndarray, missed: np.ndarray) -> float | None:
    """Mean over the scored joints of the frames with an estimate; None (undefined) when there is none."""
    m = mask & ~missed[:, None, None]
    return float(e[m].mean()) if m.any() else None


def _curve_errors(e: np.ndarray, missed: np.ndarray) -> np.ndarray:
    """``(n, 28)`` errors with every joint of a missed frame set to infinity (counted as incorrect)."""
    out = e.reshape(len(e), -1).copy()
    out[missed] = np.inf
    return out


def score(
    result: Any, frames: TwoHandFrames, prefix: str, all_joints_2d: bool, pck_max_px: float, pck_max_mm: float
) -> tuple[dict[str, float], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Score one method on one test set.

    Args:
        result: any object with ``keypoints3d (N, 2, 21, 3)`` metres (NaN = no 3-D output), ``keypoints2d
            (N, 2, 21, 2)`` pixels, ``missed (N,)`` bool, ``runtime_ms (N,)``.
        frames: the test set (``N`` frames).
        prefix: metric prefix, ``"tzionas"`` or ``"rgb2hands"``.
        all_joints_2d: score occluded joints in 2-D too (RGB2HANDS-like) or only visible ones (TZIONAS-like).
        pck_max_px: the 2-D curves run from 0 to this many pixels of a 256-px image.
        pck_max_mm: the 3-D curves run from 0 to this many mm.

    Returns:
        ``(metrics, curves)``: metrics ``{prefix}_2d_px`` (evaluated image), ``{prefix}_2d_px_256``,
        ``{prefix}_3d_mm`` (absent for a 2-D-only method), ``{prefix}_missed`` (count), ``{prefix}_frames``
        (annotated frames scored), ``{prefix}_pck2d_auc``, ``{prefix}_pcf2d_auc``, ``{prefix}_pck3d_auc``,
        ``{prefix}_pcf3d_auc``, ``{prefix}_runtime_ms`` (mean over all frames); a metric that is undefined for the
        method is ``None`` (3-D for a 2-D-only method, mean errors when no annotated frame has an estimate: the
        harness shows "n/a"); curves ``{prefix}_pck2d`` etc. as ``(thresholds, percentages)``.
    """
    e = _errors(result, frames, all_joints_2d)
    px_scale = REF_PX / frames.size[1]
    missed = e["missed"]
    m: dict[str, float | None] = {
        f"{prefix}_2d_px": _mean(e["e2"], e["mask2"], missed),
        f"{prefix}_missed": float(missed.sum()),
        f"{prefix}_frames": float(len(missed)),
        f"{prefix}_runtime_ms": float(np.nanmean(result.runtime_ms)),  # NaN: frames a method did not run on
    }
    m[f"{prefix}_2d_px_256"] = None if m[f"{prefix}_2d_px"] is None else m[f"{prefix}_2d_px"] * px_scale
    curves: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    t2 = np.linspace(0.0, pck_max_px, 101)
    e2 = _curve_errors(e["e2"] * px_scale, missed)
    mask2 = e["mask2"].reshape(len(missed), -1)
    for name, fn in (("pck2d", pck_curve), ("pcf2d", pcf_curve)):
        y = fn(e2, t2, mask2)
        curves[f"{prefix}_{name}"] = (t2, 100.0 * y)
        m[f"{prefix}_{name}_auc"] = auc(t2, y)
    m[f"{prefix}_3d_mm"] = None  # a 2-D-only method (or one without any estimate) has no 3-D error
    for name in ("pck3d", "pcf3d"):
        m[f"{prefix}_{name}_auc"] = None
    if bool(e["has3d"]):
        m[f"{prefix}_3d_mm"] = _mean(e["e3"], e["mask3"], missed)
        t3 = np.linspace(0.0, pck_max_mm, 101)
        e3 = _curve_errors(np.nan_to_num(e["e3"], nan=np.inf), missed)
        mask3 = e["mask3"].reshape(len(missed), -1)
        for name, fn in (("pck3d", pck_curve), ("pcf3d", pcf_curve)):
            y = fn(e3, t3, mask3)
            curves[f"{prefix}_{name}"] = (t3, 100.0 * y)
            m[f"{prefix}_{name}_auc"] = auc(t3, y)
    return m, curves


def undefined(prefix: str) -> dict[str, None]:
    """Every metric of :func:`score` as None: a method that was not run on this test set."""
    keys = ("2d_px", "2d_px_256", "3d_mm", "missed", "frames", "runtime_ms")
    aucs = tuple(f"{c}_auc" for c in ("pck2d", "pcf2d", "pck3d", "pcf3d"))
    return {f"{prefix}_{k}": None for k in keys + aucs}


def curves_of(curves: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, tuple[list[float], list[float]]]:
    """Plain lists for :meth:`hands.harness.context.RowContext.log_curve`."""
    return {k: (x.tolist(), y.tolist()) for k, (x, y) in curves.items()}
