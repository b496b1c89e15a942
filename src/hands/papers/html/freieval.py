"""FreiHAND's evaluation (Zimmermann et al., 2019) as its authors compute it: Table A.2 of the thesis.

Transcribed from FreiHAND's ``eval.py`` and ``utils/eval_util.py`` (github lmb-freiburg/freihand), per sample
``b`` with ground truth ``gt_xyz (21, 3)``, ``gt_verts (778, 3)`` and predictions of the same shapes (metres):

* **Alignment** (``align_w_scale``, :func:`freihand_align`): both sets are centred (``t1 = mean gt``, ``t2 = mean
  pred``) and divided by their Frobenius norms plus ``1e-8`` (``s1``, ``s2``); ``R, s =
  scipy.linalg.orthogonal_procrustes(gt_n, pred_n)`` (``gt_n R ~ pred_n``; ``s`` = the sum of the singular values);
  the aligned prediction is ``(pred_n R^T) s s1 + t1``. Keypoints and vertices are aligned SEPARATELY, each by its
  own Procrustes. ``orthogonal_procrustes`` may return a reflection (``det R = -1``); the shared
  :func:`hands.metrics.alignment.align_similarity` never does, and differs in the ``1e-8`` of the norms (relative
  ~1e-7), so the FreiHAND variant lives here; both agree wherever the best fit is a proper rotation (tested).
  When the vertex counts differ (not a MANO mesh), FreiHAND applies the KEYPOINT transform to the vertices with
  ``align_by_trafo``, which centres the vertices on their own mean and omits ``1 / s2`` (reproduced as is, see
  :func:`align_by_trafo`); the mesh error and AUC are then not defined (NaN here, ``-1`` in FreiHAND's files).
* **Errors** (``EvalUtil``): Euclidean distance of each keypoint (vertex), pooled over samples per keypoint; the
  mean error is the mean over keypoints of the per-keypoint means (reported in cm); the PCK of keypoint ``k`` at
  threshold ``t`` is the fraction of its distances ``<= t`` (``<=``), over ``np.linspace(0, 0.05, 100)`` metres;
  the AUC is ``trapz(pck_k, t) / trapz(1, t)`` per keypoint, averaged over keypoints. With every keypoint
  visible in every sample (FreiHAND feeds ``ones``) this equals the pooled curve of
  :func:`hands.metrics.pose.auc_0_50mm`; here it is computed in metres, as FreiHAND's, so that ties at a
  threshold count the same way (``1000 d`` vs ``linspace(0, 50, 100)`` can round differently).
* **F-score** (``calculate_fscore``): nearest-neighbour distances both ways between the vertex sets, the fraction of
  each side's points closer than the threshold (strict ``<``), ``F = 2 P R / (P + R)`` (0 when both are 0), at
  5 mm and 15 mm, averaged over samples; Table A.2 reports it for the ALIGNED vertices. FreiHAND's names for
  precision and recall are swapped relative to :func:`hands.metrics.surface.f_score`, which is otherwise the same
  (symmetric in F) and is reused.

:func:`freihand_scores` returns (keys = Table A.2's columns, :data:`TABLE_A2_COLUMNS`):

==============================  ==========  ========================================================
key                             column      meaning
==============================  ==========  ========================================================
``kp_error_cm``                 KP Error    mean aligned keypoint error, cm (``xyz_al_mean3d``)
``kp_auc``                      KP AUC      AUC of the aligned keypoint PCK, 0-5 cm (``xyz_al_auc3d``)
``mesh_error_cm``               Mesh Error  mean aligned vertex error, cm (``mesh_al_mean3d``)
``mesh_auc``                    Mesh AUC    AUC of the aligned vertex PCK, 0-5 cm (``mesh_al_auc3d``)
``f_at_5mm``                    F@5mm       mean F-score of the aligned vertices at 5 mm (``f_al_score_5``)
``f_at_15mm``                   F@15mm      same at 15 mm (``f_al_score_15``)
``*_unaligned``                 --          the same six without alignment (``xyz_mean3d``, ..., ``f_score_5``)
``n_samples``                   --          number of samples
==============================  ==========  ========================================================
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hands.metrics._utils import as_f64

__all__ = [
    "AUC_RANGE_M",
    "AUC_STEPS",
    "F_THRESHOLDS_M",
    "TABLE_A2_COLUMNS",
    "align_by_trafo",
    "align_w_scale",
    "eval_util_measures",
    "freihand_align",
    "freihand_scores",
]

AUC_RANGE_M = (0.0, 0.05)  # get_measures(0.0, 0.05, 100)
AUC_STEPS = 100
F_THRESHOLDS_M = (0.005, 0.015)
NORM_EPS = 1e-8  # align_w_scale: np.linalg.norm(mtx_t) + 1e-8
TABLE_A2_COLUMNS = {
    "KP Error": "kp_error_cm",
    "KP AUC": "kp_auc",
    "Mesh Error": "mesh_error_cm",
    "Mesh AUC": "mesh_auc",
    "F@5mm": "f_at_5mm",
    "F@15mm": "f_at_15mm",
}


def align_w_scale(gt: Any, pred: Any, return_transform: bool = False) -> Any:
    """FreiHAND's ``align_w_scale(mtx1=gt, mtx2=pred)`` for one sample (module docstring).

    Args:
        gt: ``(N, 3)`` ground truth.
        pred: ``(N, 3)`` prediction.
        return_transform: return FreiHAND's ``(R (3, 3), s, s1, t1 - t2)`` instead of the aligned points.

    Returns:
        ``(N, 3)`` aligned prediction (float64), or the transform.
    """
    from scipy.linalg import orthogonal_procrustes

    g, p = as_f64(gt, "gt"), as_f64(pred, "pred")
    if g.ndim != 2 or g.shape[1] != 3 or g.shape != p.shape:
        raise ValueError(f"align_w_scale: expected gt and pred of the same shape (N, 3), got {g.shape}, {p.shape}")
    t1, t2 = g.mean(0), p.mean(0)
    g_t, p_t = g - t1, p - t2
    s1 = np.linalg.norm(g_t) + NORM_EPS
    s2 = np.linalg.norm(p_t) + NORM_EPS
    g_t, p_t = g_t / s1, p_t / s2
    R, s = orthogonal_procrustes(g_t, p_t)
    if return_transform:
        return R, float(s), float(s1), t1 - t2
    return (p_t @ R.T) * s * s1 + t1


def align_by_trafo(points: Any, transform: tuple) -> np.ndarray:
    """FreiHAND's ``align_by_trafo``: apply a keypoint transform of :func:`align_w_scale` to other points.

    Reproduced as FreiHAND has it: the points are centred on THEIR OWN mean ``t2'`` and the result is
    ``(p - t2') R^T s s1 + (t1 - t2) + t2'`` -- the keypoints' ``1 / s2`` is not applied and the rotation acts about
    the points' mean, not the keypoints'. FreiHAND uses it only for non-MANO meshes (vertex counts that differ
    from the ground truth's), for the F-scores.

    Args:
        points: ``(M, 3)``.
        transform: ``(R, s, s1, t1 - t2)`` of ``align_w_scale(..., return_transform=True)``.

    Returns:
        ``(M, 3)``.
    """
    p = as_f64(points, "points")
    R, s, s1, t = transform
    t2 = p.mean(0)
    return ((p - t2) @ np.asarray(R).T) * s * s1 + t + t2


def freihand_align(gt: Any, pred: Any) -> np.ndarray:
    """:func:`align_w_scale` of every sample: ``gt``, ``pred`` ``(B, N, 3)`` -> aligned ``pred`` ``(B, N, 3)``."""
    g, p = as_f64(gt, "gt"), as_f64(pred, "pred")
    if g.ndim != 3 or g.shape != p.shape or g.shape[-1] != 3:
        raise ValueError(f"freihand_align: expected gt and pred of the same shape (B, N, 3), got {g.shape}, {p.shape}")
    return np.stack([align_w_scale(g[b], p[b]) for b in range(len(g))]) if len(g) else p.copy()


def eval_util_measures(
    errors_m: Any, val_min: float = AUC_RANGE_M[0], val_max: float = AUC_RANGE_M[1], steps: int = AUC_STEPS
) -> tuple[float, float, float, np.ndarray, np.ndarray]:
    """FreiHAND's ``EvalUtil.get_measures`` with every keypoint visible (vectorised).

    Args:
        errors_m: ``(B, K)`` Euclidean errors of ``K`` keypoints (or vertices) in ``B`` samples, metres.
        val_min: first threshold, metres.
        val_max: last threshold, metres.
        steps: number of thresholds ``np.linspace(val_min, val_max, steps)``.

    Returns:
        ``(mean, median, auc, pck_curve (steps,), thresholds (steps,))``: the mean over keypoints of the
        per-keypoint mean / median error (metres), of the per-keypoint AUC (``[0, 1]``) and of the per-keypoint
        PCK curves (``<=``).
    """
    e = as_f64(errors_m, "errors_m")
    if e.ndim != 2 or e.shape[0] < 1 or e.shape[1] < 1:
        raise ValueError(f"eval_util_measures: expected errors of shape (B, K), B, K >= 1, got {e.shape}")
    if steps < 2:
        raise ValueError(f"eval_util_measures: steps must be >= 2, got {steps}")
    t = np.linspace(val_min, val_max, steps)
    pck = (e[:, :, None] <= t[None, None, :]).mean(axis=0)  # (K, T): _get_pck per keypoint
    dt = np.diff(t)
    norm = float(np.sum(dt))  # np.trapz(ones, t)
    auc = (0.5 * (pck[:, 1:] + pck[:, :-1]) * dt).sum(axis=1) / norm
    return (
        float(np.mean(e.mean(axis=0))),
        float(np.mean(np.median(e, axis=0))),
        float(np.mean(auc)),
        pck.mean(axis=0),
        t,
    )


def _points(x: Any, name: str, n: int | None = None) -> np.ndarray:
    a = as_f64(x, name)
    if a.ndim != 3 or a.shape[-1] != 3 or (n is not None and a.shape[1] != n):
        want = f"(B, {n}, 3)" if n is not None else "(B, N, 3)"
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains non-finite values")
    return a


def freihand_scores(pred_xyz: Any, pred_verts: Any, gt_xyz: Any, gt_verts: Any) -> dict[str, float]:
    """Table A.2's FreiHAND scores of a set of predictions (module docstring for the keys and definitions).

    Args:
        pred_xyz: ``(B, 21, 3)`` predicted keypoints, metres (numpy or torch).
        pred_verts: ``(B, V', 3)`` predicted vertices, metres (``V' = V`` for a MANO-topology mesh).
        gt_xyz: ``(B, 21, 3)`` ground-truth keypoints, metres.
        gt_verts: ``(B, V, 3)`` ground-truth vertices, metres.

    Returns:
        ``{key: float}``: errors in cm, AUCs and F-scores in ``[0, 1]``; ``mesh_*`` NaN when ``V' != V``.

    Example:
        >>> gt = np.random.default_rng(0).normal(size=(2, 21, 3)) * 0.05
        >>> s = freihand_scores(2.0 * gt + 0.1, 2.0 * gt + 0.1, gt, gt)  # a similar copy: zero aligned error
        >>> round(s["kp_error_cm"], 6), round(s["kp_auc"], 3), s["f_at_5mm"]  # AUC: ~1e-9 m misses only t = 0
        (0.0, 0.995, 1.0)
    """
    from hands.metrics.surface import f_score

    gx = _points(gt_xyz, "gt_xyz", 21)
    px = _points(pred_xyz, "pred_xyz", 21)
    gv = _points(gt_verts, "gt_verts")
    pv = _points(pred_verts, "pred_verts")
    b = len(gx)
    if b < 1 or not len(px) == len(gv) == len(pv) == b:
        raise ValueError(
            f"freihand_scores: expected the same number B >= 1 of samples, got {len(px)}, {len(pv)}, {b}, {len(gv)}"
        )
    is_mano = pv.shape[1] == gv.shape[1]
    px_al = freihand_align(gx, px)
    if is_mano:
        pv_al = freihand_align(gv, pv)
    else:
        pv_al = [align_by_trafo(pv[i], align_w_scale(gx[i], px[i], return_transform=True)) for i in range(b)]
    out: dict[str, float] = {}
    for suffix, kp, verts in (("", px_al, pv_al), ("_unaligned", px, pv)):
        kp_mean, _, kp_auc, _, _ = eval_util_measures(np.linalg.norm(kp - gx, axis=-1))
        out[f"kp_error_cm{suffix}"] = 100.0 * kp_mean
        out[f"kp_auc{suffix}"] = kp_auc
        if is_mano:
            m_mean, _, m_auc, _, _ = eval_util_measures(np.linalg.norm(np.asarray(verts) - gv, axis=-1))
            out[f"mesh_error_cm{suffix}"] = 100.0 * m_mean
            out[f"mesh_auc{suffix}"] = m_auc
        else:
            out[f"mesh_error_cm{suffix}"] = float("nan")
            out[f"mesh_auc{suffix}"] = float("nan")
        for th, name in zip(F_THRESHOLDS_M, ("f_at_5mm", "f_at_15mm"), strict=True):
            out[f"{name}{suffix}"] = float(np.mean([f_score(verts[i], gv[i], th).f for i in range(b)]))
    out["n_samples"] = float(b)
    return out
