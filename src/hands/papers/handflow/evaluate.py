"""Chapter-6 evaluation on arrays: Table 6.1 (closest / farthest annotation), Tables 6.2 / 6.3 (MMD^2), Table A.1
(best-of-S and mode MPJPE) and the mean standard deviation of the samples (6.4.6).

Arrays only (no network, no data classes); shapes of CH6.md, hand axis ``(right, left)``, root = joint 0:

* ``samples``: ``(N, S, 2, J, 3)`` metres, ``S`` pose samples per image (``None`` or ``S = 1``: a deterministic
  method, treated as a Dirac delta at ``mode``).
* ``mode``: ``(N, 2, J, 3)`` metres, the method's single (deterministic / mode) prediction.
* ``annotations``: ``(N, A, 2, J, 3)`` metres, MultiHands; annotation 0 is the single ground truth.
* ``accepted``: ``(N, A)`` bool, the plausible annotations (rejected slots are left out of everything).
* ``visible``: ``(N, 2, J)`` bool, the joint is seen in the image; ``~visible`` = occluded (RR* of Table 6.1).

Outputs are millimetres (``*_mm``) or kernel-averaged ``MMD^2`` (dimensionless), ``None`` where undefined (no frame
qualifies). The MPJPE variants, their alignment and the MMD are the shared metrics of :mod:`hands.metrics.pose`
and :mod:`hands.metrics.distribution` (Eq. A.1-A.6), reused here.

Decisions (the thesis leaves them open; the tests check each):

* **Closest / farthest (Table 6.1)**: per metric. "predictions are evaluated against the closest and farthest
  annotation in MultiHands" and the text then quotes the min-max gap of *each* metric (36 mm Global, 18 mm RRR,
  2 mm RR*), i.e. each metric is minimised / maximised over the accepted annotations on its own (the RR* min uses
  the annotation closest in RR* over the occluded joints, not the one closest in Global). Per image the per-image
  MPJPE (mean over its joints) is taken, its min / max over the accepted annotations, then the mean over images.
  ``select="global"`` gives the alternative: one annotation per image, the one closest (farthest) in Global MPJPE,
  used for all three metrics.
* **RR*** is root-relative MPJPE (Eq. A.5) over the occluded joints only (each hand still aligned at its own root,
  whether or not the root is occluded; an occluded root enters with its zero error, as in Eq. A.5); images
  without occluded joints are skipped.
* **MMD^2 (Tables 6.2, 6.3)**: Eq. A.6 per image between the ``S`` samples and that image's accepted annotations
  (``m`` of them), Gaussian kernels sigma = 1, 2, ..., 100 mm averaged, then the mean over images. Images with
  ``m < 2`` accepted annotations have no unbiased annotation term (``1/(m(m-1))``) and are skipped.
* **Dirac (deterministic methods)**: the prediction repeated ``n`` times makes every ``k(x_i, x_j)``, ``i != j``,
  equal ``k(x, x) = 1``, so the first term of Eq. A.6 is exactly 1 for every kernel and every ``n >= 2``;
  ``MMD^2 = 1 + (annotation term) - 2 mean_j k(x, y_j)``. That value is returned (evaluated with ``n = 2`` copies,
  the result does not depend on ``n``), never NaN.
* **Best of S (Table A.1)**: per image and per metric the sample with the lowest MPJPE against annotation 0 is
  chosen (each metric its own best sample, "the values of the best sample according to each metric"); the errors
  of the chosen samples are then pooled over all joints of all images (Eq. A.1's "N is the total number of
  annotated joints"). The mode's MPJPE uses the same pooling. A Dirac's best of S is its mode's MPJPE.
* **Mean standard deviation (6.4.6, 18 -> 31 mm)**: per image and joint, the standard deviation of the sample
  positions along x, y, z (numpy's ``std``, ``ddof = 0``) combined as the norm ``sqrt(sx^2 + sy^2 + sz^2)``
  (the RMS distance of the samples from their mean, rotation invariant, so camera or world frame give the same),
  in the camera frame without alignment, averaged over joints, hands and images: ``mean_std_mm``. The mean of the
  per-axis stds, ``mean_std_axis_mm``, is also returned (for isotropic spread it is ``1/sqrt(3)`` of the norm).
  A Dirac has 0.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hands.metrics._utils import as_f64
from hands.metrics.distribution import DEFAULT_SIGMAS_M, mmd2_terms
from hands.metrics.pose import (
    ALIGNMENTS,
    align_two_hand_pose,
    annotation_min_max_mpjpe_mm,
    joint_errors_mm,
    mpjpe_per_frame_mm,
)

__all__ = [
    "KEYS",
    "closest_farthest_mpjpe_mm",
    "mmd2_table",
    "best_of_samples_mpjpe_mm",
    "joint_std_mm",
    "mean_std_mm",
    "score_distribution",
]

# Table 6.1: "min" = closest annotation, "max" = farthest; "rr_occluded" = RR*.
TABLE_6_1_KEYS = (
    "min_global_mm",
    "max_global_mm",
    "min_rrr_mm",
    "max_rrr_mm",
    "min_rr_occluded_mm",
    "max_rr_occluded_mm",
)
MMD_KEYS = ("mmd2_global", "mmd2_rrr", "mmd2_rr")  # Tables 6.2 / 6.3
CROSS_KEYS = ("cross_global", "cross_rrr", "cross_rr")  # the cross term k_xy of Eq. A.6 (diagnostic)
TABLE_A_1_KEYS = ("best_global_mm", "best_rrr_mm", "best_rr_mm", "mode_global_mm", "mode_rrr_mm", "mode_rr_mm")
STD_KEYS = ("mean_std_mm", "mean_std_axis_mm")
COUNT_KEYS = ("n_images", "n_samples", "n_mmd_images", "mean_accepted")
KEYS = TABLE_6_1_KEYS + MMD_KEYS + CROSS_KEYS + TABLE_A_1_KEYS + STD_KEYS + COUNT_KEYS


def _none(x: float) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def _poses(x: Any, name: str, ndim: int) -> np.ndarray:
    a = as_f64(x, name)
    if a.ndim != ndim or a.shape[-3] != 2 or a.shape[-1] != 3:
        dims = {4: "(N, 2, J, 3)", 5: "(N, S, 2, J, 3)"}[ndim]
        raise ValueError(f"{name}: expected shape {dims}, got {a.shape}")
    return a


def _annotations(annotations: Any, accepted: Any, n: int, j: int) -> tuple[np.ndarray, np.ndarray]:
    a = _poses(annotations, "annotations", 5)
    if a.shape[0] != n or a.shape[3] != j:
        raise ValueError(f"annotations: expected shape ({n}, A, 2, {j}, 3), got {a.shape}")
    acc = np.asarray(accepted).astype(bool)
    if acc.shape != a.shape[:2]:
        raise ValueError(f"accepted: expected shape {a.shape[:2]}, got {acc.shape}")
    return a, acc


def _joint_mask(mask: Any, n: int, j: int, name: str) -> np.ndarray:
    if mask is None:
        return np.ones((n, 2, j), dtype=bool)
    m = np.asarray(mask).astype(bool)
    if m.shape != (n, 2, j):
        raise ValueError(f"{name}: expected shape ({n}, 2, {j}), got {m.shape}")
    return m


def closest_farthest_mpjpe_mm(
    pred: Any, annotations: Any, accepted: Any, visible: Any, select: str = "per_metric", valid: Any = None
) -> dict[str, float | None]:
    """Table 6.1: MPJPE of one prediction per image against its closest and farthest accepted annotation.

    Args:
        pred: ``(N, 2, J, 3)`` metres (a deterministic prediction, or a method's mode).
        annotations: ``(N, A, 2, J, 3)`` metres.
        accepted: ``(N, A)`` bool.
        visible: ``(N, 2, J)`` bool; RR* averages the joints with ``visible == False``.
        select: ``"per_metric"`` (default: each metric's own closest / farthest annotation, see the module
            docstring) or ``"global"`` (the annotation closest / farthest in Global MPJPE, for all three).
        valid: ``(N, 2, J)`` bool joints to score at all (default all).

    Returns:
        :data:`TABLE_6_1_KEYS` -> mm (``None`` if no image qualifies, e.g. nothing occluded for RR*).
    """
    p = _poses(pred, "pred", 4)
    n, j = p.shape[0], p.shape[2]
    a, acc = _annotations(annotations, accepted, n, j)
    vis = _joint_mask(visible, n, j, "visible")
    val = _joint_mask(valid, n, j, "valid")
    masks = {"global": val, "rrr": val, "rr_occluded": val & ~vis}
    align = {"global": "global", "rrr": "rrr", "rr_occluded": "rr"}
    out: dict[str, float | None] = {}
    if select == "per_metric":
        for key, m in masks.items():
            full = acc[:, :, None, None] & m[:, None]  # (N, A, 2, J)
            lo, hi = annotation_min_max_mpjpe_mm(p, a, full, align[key])
            out[f"min_{key}_mm"], out[f"max_{key}_mm"] = _none(lo), _none(hi)
        return out
    if select != "global":
        raise ValueError(f"select: expected 'per_metric' or 'global', got {select!r}")
    pb = np.broadcast_to(p[:, None], a.shape)
    per_global = mpjpe_per_frame_mm(pb, a, acc[:, :, None, None] & val[:, None], "global")  # (N, A)
    keep = ~np.isnan(per_global).all(axis=1)
    if not keep.any():
        return dict.fromkeys(TABLE_6_1_KEYS)
    missing = np.isnan(per_global)
    idx = {
        "min": np.argmin(np.where(missing, np.inf, per_global), axis=1),
        "max": np.argmax(np.where(missing, -np.inf, per_global), axis=1),
    }
    rows = np.arange(n)
    for which, chosen in idx.items():
        target = a[rows, chosen]  # (N, 2, J, 3)
        for key, m in masks.items():
            per = mpjpe_per_frame_mm(p, target, m, align[key])[keep]
            out[f"{which}_{key}_mm"] = _none(np.nanmean(per)) if np.isfinite(per).any() else None
    return {k: out[k] for k in TABLE_6_1_KEYS}


def mmd2_table(
    samples: Any | None, annotations: Any, accepted: Any, mode: Any = None, sigmas_m: Any = DEFAULT_SIGMAS_M
) -> dict[str, float | None]:
    """Tables 6.2 / 6.3: kernel-averaged MMD^2 (Eq. A.6) per alignment, mean over images.

    Args:
        samples: ``(N, S, 2, J, 3)`` metres, ``S >= 2``; ``None`` or ``S == 1``: a Dirac at ``mode`` (or at the
            single sample) — first term of Eq. A.6 exactly 1, see the module docstring.
        annotations: ``(N, A, 2, J, 3)`` metres; ``accepted`` ``(N, A)`` bool selects each image's set.
        mode: ``(N, 2, J, 3)`` metres, needed only when ``samples`` is ``None``.
        sigmas_m: Gaussian kernel widths, metres (default 1..100 mm).

    Returns:
        ``{"mmd2_global", "mmd2_rrr", "mmd2_rr"}`` -> MMD^2 (``None`` if no image has 2 accepted annotations),
        ``{"cross_global", "cross_rrr", "cross_rr"}`` -> the cross term ``k_xy`` of Eq. A.6 (the kernel-averaged
        mean ``k(sample, annotation)``, :func:`hands.metrics.distribution.cross_kernel_mean`; ~0 means that the
        samples are beyond every kernel's reach and MMD^2 then only measures the spread of each set), mean over
        the same images, and ``"n_mmd_images"`` (images used).
    """
    x = _dirac_or_samples(samples, mode)
    n, j = x.shape[0], x.shape[3]
    a, acc = _annotations(annotations, accepted, n, j)
    sums = dict.fromkeys(ALIGNMENTS, 0.0)
    cross = dict.fromkeys(ALIGNMENTS, 0.0)
    used = 0
    for i in range(n):
        y = a[i][acc[i]]
        if len(y) < 2:
            continue
        used += 1
        for alignment in ALIGNMENTS:  # Eq. A.6 as k_xx + k_yy - 2 k_xy: one set of distances for both outputs
            k_xx, k_yy, k_xy = mmd2_terms(
                align_two_hand_pose(x[i], alignment), align_two_hand_pose(y, alignment), sigmas_m
            )
            sums[alignment] += k_xx + k_yy - 2.0 * k_xy
            cross[alignment] += k_xy
    out = {f"mmd2_{al}": (sums[al] / used if used else None) for al in ALIGNMENTS}
    out.update({f"cross_{al}": (cross[al] / used if used else None) for al in ALIGNMENTS})
    out["n_mmd_images"] = float(used)
    return out


def _dirac_or_samples(samples: Any | None, mode: Any) -> np.ndarray:
    """``(N, S, 2, J, 3)`` with ``S >= 2``; a Dirac (``samples`` None or ``S == 1``) as 2 identical copies."""
    if samples is None:
        if mode is None:
            raise ValueError("samples and mode: at least one must be given")
        x = _poses(mode, "mode", 4)[:, None]
    else:
        x = _poses(samples, "samples", 5)
    if x.shape[1] == 0:
        raise ValueError("samples: expected at least one sample per image")
    return np.repeat(x, 2, axis=1) if x.shape[1] == 1 else x


def _pooled_best(samples: np.ndarray, gt: np.ndarray, mask: np.ndarray, alignment: str) -> float:
    """Per image the sample with the lowest per-image MPJPE; its joint errors pooled over all images. mm."""
    err = joint_errors_mm(
        align_two_hand_pose(samples, alignment),
        align_two_hand_pose(np.broadcast_to(gt[:, None], samples.shape), alignment),
    )  # (N, S, 2, J)
    m = mask[:, None].astype(float)
    total = (err * m).sum(axis=(-2, -1))  # (N, S)
    count = m.sum(axis=(-2, -1))[:, 0]  # (N,)
    if count.sum() == 0:
        return float("nan")
    best = total.min(axis=1)  # argmin of the per-image mean = argmin of the per-image sum (same count)
    return float(best.sum() / count.sum())


def best_of_samples_mpjpe_mm(samples: Any | None, mode: Any, gt: Any, valid: Any = None) -> dict[str, float | None]:
    """Table A.1: best-of-S sample MPJPE per metric and the mode's MPJPE, against the single ground truth.

    Args:
        samples: ``(N, S, 2, J, 3)`` metres, or ``None`` (deterministic: best of S = the mode).
        mode: ``(N, 2, J, 3)`` metres, or ``None`` (then the ``mode_*`` keys are ``None``).
        gt: ``(N, 2, J, 3)`` metres (annotation 0).
        valid: ``(N, 2, J)`` annotated joints (default all).

    Returns:
        ``best_{global,rrr,rr}_mm`` and ``mode_{global,rrr,rr}_mm`` (pooled over joints and images).
    """
    g = _poses(gt, "gt", 4)
    n, j = g.shape[0], g.shape[2]
    val = _joint_mask(valid, n, j, "valid")
    out: dict[str, float | None] = {}
    mo = None if mode is None else _poses(mode, "mode", 4)
    if mo is not None and mo.shape != g.shape:
        raise ValueError(f"mode: expected shape {g.shape}, got {mo.shape}")
    x = None if samples is None else _poses(samples, "samples", 5)
    if x is not None and (x.shape[0] != n or x.shape[2:] != g.shape[1:]):
        raise ValueError(f"samples: expected shape ({n}, S, {', '.join(map(str, g.shape[1:]))}), got {x.shape}")
    if x is None and mo is None:
        raise ValueError("samples and mode: at least one must be given")
    for alignment in ALIGNMENTS:
        source = x if x is not None else mo[:, None]
        out[f"best_{alignment}_mm"] = _none(_pooled_best(source, g, val, alignment))
        out[f"mode_{alignment}_mm"] = None if mo is None else _none(_pooled_best(mo[:, None], g, val, alignment))
    return {k: out[k] for k in TABLE_A_1_KEYS}


def joint_std_mm(samples: Any) -> np.ndarray:
    """Spread of each joint over the samples: ``1000 sqrt(sx^2 + sy^2 + sz^2)`` (numpy ``std``, ``ddof = 0``), mm.

    Args:
        samples: ``(..., S, 2, J, 3)`` metres, the sample axis 4th from the end (``(N, S, 2, J, 3)``,
            ``(F, V, S, 2, J, 3)``).

    Returns:
        ``(..., 2, J)`` mm.
    """
    x = as_f64(samples, "samples")
    if x.ndim < 4 or x.shape[-3] != 2 or x.shape[-1] != 3:
        raise ValueError(f"samples: expected shape (..., S, 2, J, 3), got {x.shape}")
    return 1000.0 * np.linalg.norm(x.std(axis=-4), axis=-1)


def mean_std_mm(samples: Any | None) -> dict[str, float]:
    """``mean_std_mm`` (norm over xyz of the per-axis std) and ``mean_std_axis_mm`` (mean per-axis std), mm.

    Args:
        samples: ``(N, S, 2, J, 3)`` metres, or ``None`` (a Dirac: 0).
    """
    if samples is None:
        return {"mean_std_mm": 0.0, "mean_std_axis_mm": 0.0}
    x = _poses(samples, "samples", 5)
    return {
        "mean_std_mm": float(joint_std_mm(x).mean()),
        "mean_std_axis_mm": float(1000.0 * x.std(axis=1).mean()),
    }


def score_distribution(
    samples: Any | None,
    mode: Any | None,
    annotations: Any,
    accepted: Any,
    visible: Any,
    valid: Any = None,
    select: str = "per_metric",
    sigmas_m: Any = DEFAULT_SIGMAS_M,
) -> dict[str, float | None]:
    """Every column of Tables 6.1, 6.2, 6.3 and A.1 and the samples' mean std, for one method on N images.

    Args:
        samples: ``(N, S, 2, J, 3)`` metres; ``None`` (or ``S == 1``) for a deterministic method (a Dirac at
            ``mode`` for the MMD, best of S = mode, std 0).
        mode: ``(N, 2, J, 3)`` metres (the deterministic prediction / the flow's mode ``f(0)``); ``None``: the
            Table 6.1 and ``mode_*`` keys are ``None``.
        annotations: ``(N, A, 2, J, 3)`` metres, annotation 0 = ground truth.
        accepted: ``(N, A)`` bool.
        visible: ``(N, 2, J)`` bool (occluded = not visible, for RR*).
        valid: ``(N, 2, J)`` bool joints annotated in the ground truth (default all) for the MPJPE columns.
        select: closest / farthest rule of Table 6.1 (see :func:`closest_farthest_mpjpe_mm`).
        sigmas_m: MMD kernel widths in metres (default 1..100 mm).

    Returns:
        A dict with exactly the keys :data:`KEYS`, in this order:

        * Table 6.1 (mm): ``min_global_mm``, ``max_global_mm``, ``min_rrr_mm``, ``max_rrr_mm``,
          ``min_rr_occluded_mm``, ``max_rr_occluded_mm`` (the mode vs closest / farthest accepted annotation);
        * Tables 6.2 / 6.3 (MMD^2): ``mmd2_global``, ``mmd2_rrr``, ``mmd2_rr``;
        * Table A.1 (mm): ``best_global_mm``, ``best_rrr_mm``, ``best_rr_mm``, ``mode_global_mm``,
          ``mode_rrr_mm``, ``mode_rr_mm``;
        * 6.4.6 (mm): ``mean_std_mm``, ``mean_std_axis_mm``;
        * counts: ``n_images``, ``n_samples`` (1 for a Dirac), ``n_mmd_images`` (images with >= 2 accepted
          annotations), ``mean_accepted`` (accepted annotations per image).

        Values are floats, ``None`` where undefined.
    """
    if samples is None and mode is None:
        raise ValueError("samples and mode: at least one must be given")
    x = None if samples is None else _poses(samples, "samples", 5)
    if x is not None and x.shape[1] == 1:
        x = None if mode is not None else x
    ref = _poses(mode, "mode", 4) if mode is not None else x[:, 0]
    n, j = ref.shape[0], ref.shape[2]
    a, acc = _annotations(annotations, accepted, n, j)
    if x is not None and (x.shape[0] != n or x.shape[2:] != ref.shape[1:]):
        raise ValueError(f"samples: expected shape ({n}, S, 2, {j}, 3), got {x.shape}")
    _joint_mask(visible, n, j, "visible")
    out: dict[str, float | None] = {}
    if mode is not None:
        out.update(closest_farthest_mpjpe_mm(ref, a, acc, visible, select, valid))
    else:
        out.update(dict.fromkeys(TABLE_6_1_KEYS))
    out.update(mmd2_table(x, a, acc, mode=ref, sigmas_m=sigmas_m))
    out.update(best_of_samples_mpjpe_mm(x, mode, a[:, 0], valid))
    spread = mean_std_mm(x if x is None or x.shape[1] > 1 else None)
    out.update(spread)
    out["n_images"] = float(n)
    out["n_samples"] = float(1 if x is None else x.shape[1])
    out["mean_accepted"] = float(acc.sum(axis=1).mean())
    return {k: out[k] for k in KEYS}
