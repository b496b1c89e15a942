"""View selection by the predicted ambiguity (Sec. 6.4.8): mono views and stereo pairs, scored by regret in MPJPE.

"By using the sample standard deviations to estimate pose ambiguity, camera views that provide the most
information ... can be identified"; "regret in MPJPE: the difference between the MPJPE on the selected view and
the lowest MPJPE"; stereo: "the pose samples from each view can be approximated with normal distributions and thus
can be combined by taking their product" (conditional independence of the views).

Definitions used here (all positions in the frame's common WORLD frame, metres; :func:`samples_to_world` maps each
view's camera-frame samples with its ``world_from_camera``):

* **Ambiguity** of a view: the mean over both hands' joints of the per-joint sample spread
  ``sqrt(sx^2 + sy^2 + sz^2)`` (:func:`hands.papers.handflow.evaluate.joint_std_mm`, ``ddof = 0``), mm;
  equivalently ``sqrt(trace Sigma_j)`` of the joint's sample covariance.
* **Estimate** of a view: the mean of its samples (the mean of its Gaussian approximation, so that mono views and
  stereo pairs, whose estimate is the product Gaussian's mean, are scored alike); pass ``mode_world`` to score the
  mono views by the mode instead.
* **Error** of a view: its estimate's MPJPE against the ground truth (``alignment``, default Global, Eq. A.1;
  any alignment is invariant to the rigid world-from-camera map, so camera or world frame give the same), mm.
* **Groups**: views are ranked within a group of frames (default: each frame alone; pass ``groups``, e.g. the
  sequence index, to rank cameras over a whole sequence as in the thesis: a view's ambiguity and error are then
  its means over the group's frames). Regret of a choice in a group = its error minus the group's lowest error
  over the candidates; reported as the mean over groups, for the least ambiguous candidate (``best``), the most
  ambiguous (``worst``) and the average over all candidates (``mean``, "the average regret over the cameras").
* **Stereo**: per view and joint a Gaussian ``N(mu_v, Sigma_v)`` fitted to the samples (``covariance="full"``:
  3x3 per joint, ``"diag"``: per coordinate; ``Sigma + eps I``, ``eps = (0.1 mm)^2`` keeps deterministic inputs
  invertible); a pair ``(a, b)`` is the product ``Sigma = (Sigma_a^-1 + Sigma_b^-1)^-1``,
  ``mu = Sigma (Sigma_a^-1 mu_a + Sigma_b^-1 mu_b)``; its ambiguity is the mean ``sqrt(trace Sigma)`` (mm), its
  error the MPJPE of ``mu``. All ``V (V - 1) / 2`` unordered pairs are candidates.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hands.metrics._utils import as_f64
from hands.metrics.pose import mpjpe_per_frame_mm
from hands.papers.handflow.evaluate import joint_std_mm

__all__ = [
    "VIEW_KEYS",
    "EPS_M2",
    "samples_to_world",
    "stack_views",
    "gaussian_fit",
    "gaussian_product",
    "view_selection",
]

EPS_M2 = 1e-8  # (0.1 mm)^2 added to every covariance's diagonal
VIEW_KEYS = (
    "mono_regret_best_mm",
    "mono_regret_worst_mm",
    "mono_regret_mean_mm",
    "mono_best_error_mm",
    "mono_oracle_error_mm",
    "stereo_regret_best_mm",
    "stereo_regret_worst_mm",
    "stereo_regret_mean_mm",
    "stereo_best_error_mm",
    "stereo_oracle_error_mm",
    "n_groups",
    "n_views",
)


def samples_to_world(samples_cam: Any, world_from_camera: Any) -> np.ndarray:
    """Map camera-frame points into the world frame: ``p_w = R p_c + t`` with ``[R t] = world_from_camera``.

    Args:
        samples_cam: ``(..., *P, 3)`` metres, the leading dims ``...`` those of ``world_from_camera``
            (e.g. ``(F, V, S, 2, 21, 3)`` with ``world_from_camera (F, V, 4, 4)``).
        world_from_camera: ``(..., 4, 4)`` rigid transforms.

    Returns:
        Same shape as ``samples_cam``, metres, world frame.
    """
    x = as_f64(samples_cam, "samples_cam")
    t = as_f64(world_from_camera, "world_from_camera")
    if t.shape[-2:] != (4, 4) or x.shape[-1] != 3 or x.shape[: t.ndim - 2] != t.shape[:-2]:
        raise ValueError(f"samples_cam {x.shape} and world_from_camera {t.shape}: expected (..., P, 3), (..., 4, 4)")
    extra = x.ndim - t.ndim + 1  # point axes between the leading dims and xyz
    r = t[..., :3, :3].reshape(t.shape[:-2] + (1,) * extra + (3, 3))
    tr = t[..., :3, 3].reshape(t.shape[:-2] + (1,) * extra + (3,))
    return np.einsum("...ij,...j->...i", r, x) + tr


def stack_views(values: Any, frame: Any, view: Any, sequence: Any = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Regroup per-crop arrays (``HandFlowFrames`` order, ``N`` crops) into ``(F, V, ...)`` by frame and view.

    Args:
        values: ``(N, ...)``.
        frame: ``(N,)`` int frame index; ``view``: ``(N,)`` int camera index; ``sequence``: ``(N,)`` (default 0),
            frames are identified by ``(sequence, frame)``.

    Returns:
        ``(stacked (F, V, ...), keys (F, 2) int64 [sequence, frame], views (V,) int64)``, frames and views sorted.
        Raises ValueError unless every frame has exactly the same views once each.
    """
    v = np.asarray(values)
    fr, vw = np.asarray(frame, dtype=np.int64), np.asarray(view, dtype=np.int64)
    sq = np.zeros_like(fr) if sequence is None else np.asarray(sequence, dtype=np.int64)
    if not (len(v) == len(fr) == len(vw) == len(sq)):
        raise ValueError(f"values, frame, view, sequence: expected equal lengths, got {len(v)}, {len(fr)}, {len(vw)}")
    keys, f_idx = np.unique(np.stack([sq, fr], axis=1), axis=0, return_inverse=True)
    views, v_idx = np.unique(vw, return_inverse=True)
    f_idx, v_idx = f_idx.ravel(), v_idx.ravel()
    count = np.zeros((len(keys), len(views)), dtype=np.int64)
    np.add.at(count, (f_idx, v_idx), 1)
    if not (count == 1).all():
        raise ValueError("stack_views: every frame must have the same views, each exactly once")
    out = np.empty((len(keys), len(views)) + v.shape[1:], dtype=v.dtype)
    out[f_idx, v_idx] = v
    return out, keys, views


def gaussian_fit(samples: Any, covariance: str = "full", eps: float = EPS_M2) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian per joint fitted to samples (maximum likelihood, ``ddof = 0``) plus ``eps I``.

    Args:
        samples: ``(..., S, 2, J, 3)`` metres.
        covariance: ``"full"`` (3x3 per joint) or ``"diag"`` (per coordinate).
        eps: m^2 added to the variances.

    Returns:
        ``mu (..., 2, J, 3)`` m and ``Sigma (..., 2, J, 3, 3)`` m^2 (``"full"``) or variances ``(..., 2, J, 3)``
        (``"diag"``).
    """
    x = as_f64(samples, "samples")
    if x.ndim < 4 or x.shape[-3] != 2 or x.shape[-1] != 3:
        raise ValueError(f"samples: expected shape (..., S, 2, J, 3), got {x.shape}")
    mu = x.mean(axis=-4)
    d = x - mu[..., None, :, :, :]
    if covariance == "diag":
        return mu, (d * d).mean(axis=-4) + eps
    if covariance != "full":
        raise ValueError(f"covariance: expected 'full' or 'diag', got {covariance!r}")
    cov = np.einsum("...sjki,...sjkl->...jkil", d, d) / x.shape[-4]
    return mu, cov + eps * np.eye(3)


def gaussian_product(
    mu_a: np.ndarray, cov_a: np.ndarray, mu_b: np.ndarray, cov_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Product of two Gaussians (normalised): ``Sigma = (Sigma_a^-1 + Sigma_b^-1)^-1``,
    ``mu = Sigma (Sigma_a^-1 mu_a + Sigma_b^-1 mu_b)``.

    Args:
        mu_a, mu_b: ``(..., 3)``.
        cov_a, cov_b: ``(..., 3, 3)`` full covariances, or ``(..., 3)`` per-coordinate variances (then the
            product is per coordinate and the returned covariance is ``(..., 3)`` variances).

    Returns:
        ``(mu (..., 3), Sigma)`` in the input's covariance form.
    """
    if cov_a.shape == mu_a.shape:  # diagonal
        var = 1.0 / (1.0 / cov_a + 1.0 / cov_b)
        return var * (mu_a / cov_a + mu_b / cov_b), var
    pa, pb = np.linalg.inv(cov_a), np.linalg.inv(cov_b)
    cov = np.linalg.inv(pa + pb)
    info = np.einsum("...ij,...j->...i", pa, mu_a) + np.einsum("...ij,...j->...i", pb, mu_b)
    return np.einsum("...ij,...j->...i", cov, info), cov


def _trace_std_mm(cov: np.ndarray, diag: bool) -> np.ndarray:
    """Mean over joints of ``sqrt(trace Sigma)``, mm: ``(..., 2, J, 3[, 3])`` -> ``(...)``."""
    tr = cov.sum(-1) if diag else np.trace(cov, axis1=-2, axis2=-1)
    return 1000.0 * np.sqrt(tr).mean(axis=(-2, -1))


def _regrets(ambiguity: np.ndarray, error: np.ndarray) -> dict[str, Any]:
    """``(G, C)`` ambiguity / error per candidate -> mean regrets and the chosen candidates."""
    rows = np.arange(len(error))
    best, worst = np.argmin(ambiguity, axis=1), np.argmax(ambiguity, axis=1)
    low = error.min(axis=1)
    return {
        "best": best,
        "worst": worst,
        "regret_best_mm": float((error[rows, best] - low).mean()),
        "regret_worst_mm": float((error[rows, worst] - low).mean()),
        "regret_mean_mm": float((error.mean(axis=1) - low).mean()),
        "best_error_mm": float(error[rows, best].mean()),
        "oracle_error_mm": float(low.mean()),
    }


def _group_mean(values: np.ndarray, groups: np.ndarray, n_groups: int) -> np.ndarray:
    """``(F, C)`` -> ``(G, C)`` mean over each group's frames."""
    out = np.zeros((n_groups,) + values.shape[1:])
    np.add.at(out, groups, values)
    return out / np.bincount(groups, minlength=n_groups).reshape((-1,) + (1,) * (values.ndim - 1))


def view_selection(
    samples_world: Any,
    gt_world: Any,
    mode_world: Any = None,
    groups: Any = None,
    alignment: str = "global",
    stereo: bool = True,
    covariance: str = "full",
    eps: float = EPS_M2,
) -> dict[str, Any]:
    """Mono view and stereo pair selection by ambiguity, scored by regret in MPJPE (Sec. 6.4.8).

    Args:
        samples_world: ``(F, V, S, 2, J, 3)`` metres, world frame (:func:`samples_to_world`), ``S >= 2``.
        gt_world: ``(F, 2, J, 3)`` metres, world frame.
        mode_world: optional ``(F, V, 2, J, 3)``: score the mono views by the mode instead of the sample mean.
        groups: ``(F,)`` int group of each frame (default: every frame its own group); candidates are ranked
            on their mean ambiguity over the group's frames and scored on their mean error.
        alignment: MPJPE alignment, ``"global"``, ``"rrr"`` or ``"rr"``.
        stereo: also score the ``V (V - 1) / 2`` pairs (needs ``V >= 2``; else the stereo keys are ``None``).
        covariance: ``"full"`` or ``"diag"`` Gaussians for the stereo product.
        eps: m^2 added to the fitted variances.

    Returns:
        :data:`VIEW_KEYS` -> float mm (``mono_*`` / ``stereo_*``: ``regret_best`` (least ambiguous candidate),
        ``regret_worst`` (most ambiguous), ``regret_mean`` (average over candidates), ``best_error`` (error of
        the least ambiguous), ``oracle_error`` (lowest error); ``n_groups``, ``n_views``) and ``"per_group"``:
        ``mono_ambiguity_mm``, ``mono_error_mm`` ``(G, V)``, ``mono_best``, ``mono_worst`` ``(G,)`` view indices,
        and with stereo ``pairs (P, 2)``, ``stereo_ambiguity_mm``, ``stereo_error_mm`` ``(G, P)``,
        ``stereo_best``, ``stereo_worst`` ``(G, 2)`` view index pairs.
    """
    x = as_f64(samples_world, "samples_world")
    if x.ndim != 6 or x.shape[3] != 2 or x.shape[-1] != 3 or x.shape[2] < 2:
        raise ValueError(f"samples_world: expected shape (F, V, S >= 2, 2, J, 3), got {x.shape}")
    f, v = x.shape[:2]
    gt = as_f64(gt_world, "gt_world")
    if gt.shape != (f,) + x.shape[3:]:
        raise ValueError(f"gt_world: expected shape {(f,) + x.shape[3:]}, got {gt.shape}")
    g = np.arange(f) if groups is None else np.asarray(groups)
    if g.shape != (f,):
        raise ValueError(f"groups: expected shape ({f},), got {g.shape}")
    _, g = np.unique(g, return_inverse=True)
    g = g.ravel()
    n_groups = int(g.max()) + 1
    est = x.mean(axis=2) if mode_world is None else as_f64(mode_world, "mode_world")
    if est.shape != (f, v) + x.shape[3:]:
        raise ValueError(f"mode_world: expected shape {(f, v) + x.shape[3:]}, got {est.shape}")
    gt_v = np.broadcast_to(gt[:, None], est.shape)
    amb = joint_std_mm(x).mean(axis=(-2, -1))  # (F, V)
    err = mpjpe_per_frame_mm(est, gt_v, alignment=alignment)  # (F, V)
    mono = _regrets(_group_mean(amb, g, n_groups), _group_mean(err, g, n_groups))
    out: dict[str, Any] = {f"mono_{k}": mono[k] for k in mono if k.endswith("_mm")}
    per_group: dict[str, Any] = {
        "mono_ambiguity_mm": _group_mean(amb, g, n_groups),
        "mono_error_mm": _group_mean(err, g, n_groups),
        "mono_best": mono["best"],
        "mono_worst": mono["worst"],
    }
    if stereo and v >= 2:
        diag = covariance == "diag"
        mu, cov = gaussian_fit(x, covariance, eps)  # (F, V, 2, J, 3), (F, V, 2, J, 3[, 3])
        ia, ib = np.triu_indices(v, k=1)
        s_amb, s_err = np.empty((f, len(ia))), np.empty((f, len(ia)))
        for i in range(f):  # one frame at a time: P x 2 x J x 3 x 3 per frame
            mu_p, cov_p = gaussian_product(mu[i, ia], cov[i, ia], mu[i, ib], cov[i, ib])
            s_amb[i] = _trace_std_mm(cov_p, diag)
            s_err[i] = mpjpe_per_frame_mm(mu_p, np.broadcast_to(gt[i], mu_p.shape), alignment=alignment)
        st = _regrets(_group_mean(s_amb, g, n_groups), _group_mean(s_err, g, n_groups))
        pairs = np.stack([ia, ib], axis=1)
        out.update({f"stereo_{k}": st[k] for k in st if k.endswith("_mm")})
        per_group.update(
            pairs=pairs,
            stereo_ambiguity_mm=_group_mean(s_amb, g, n_groups),
            stereo_error_mm=_group_mean(s_err, g, n_groups),
            stereo_best=pairs[st["best"]],
            stereo_worst=pairs[st["worst"]],
        )
    out["n_groups"] = float(n_groups)
    out["n_views"] = float(v)
    result = {k: out.get(k) for k in VIEW_KEYS}
    result["per_group"] = per_group
    return result
