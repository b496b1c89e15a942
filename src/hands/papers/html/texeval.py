"""Texture model evaluation of Section 7.4.1 (Fig. 7.6) and Appendix A.14: compactness, generalization, specificity.

All errors are mean absolute differences (MAD) between vectorised textures, i.e. the mean over the atlas texels
and the three channels of ``|t - t'|``, in texture units (colours in [0, 1]; multiply by 255 for 8-bit units).

* **Compactness** (Fig. 7.6 left): the fraction of the training variance explained by the first ``k``
  components, ``sum_{j<=k} lambda_j / sum_j lambda_j``.
* **Generalization** (middle): leave one subject out (both of its textures), rebuild the PCA from the others
  (one SVD per subject), reconstruct the left-out textures by projection on the first ``k`` components, MAD
  to the left-out texture; mean (and std) over all left-out textures. Defined for ``k <= n - 3`` (the rank of
  the reduced training set); NaN beyond.
* **Specificity** (right): ``n_samples = 200`` textures drawn from the model with the first ``k`` components
  (``alpha_j ~ N(0, stddev_j^2)``, the same draws for every ``k``), MAD to the nearest training texture; mean
  (and std) over the samples. The nearest in MAD is searched among the ``n_candidates`` nearest in L2 (exact
  and cheap in PCA coordinates, since the samples and the training textures lie in the model's affine span);
  ``n_candidates=None`` searches all of them.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hands.papers.html.pca import TexturePCA, pca_basis

__all__ = [
    "evaluate_texture_model",
    "figure_7_6",
    "figure_components",
    "shading_removal_curves",
]


def _check(textures: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, int]:
    textures = np.asarray(textures)
    mask = np.asarray(mask, dtype=bool)
    if textures.ndim != 4 or textures.shape[3] != 3 or textures.shape[1:3] != mask.shape:
        raise ValueError(f"textures: expected shape (n, S, S, 3) matching mask {mask.shape}, got {textures.shape}")
    n = textures.shape[0]
    return textures[:, mask].reshape(n, -1).astype(np.float64), n


def compactness(x: np.ndarray) -> np.ndarray:
    """``(n - 1,)`` cumulative explained variance fraction for ``k = 1 .. n - 1`` of data rows ``x (n, D)``."""
    s = np.linalg.svd(x - x.mean(axis=0), compute_uv=False)[: x.shape[0] - 1]
    var = s**2
    return np.cumsum(var) / max(var.sum(), 1e-300)


def generalization(x: np.ndarray, groups: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Leave-one-group-out reconstruction MAD, mean and std ``(n - 1,)`` each for ``k = 1 .. n - 1`` (NaN past rank)."""
    n = x.shape[0]
    errs = np.full((n, n - 1), np.nan)
    for g in groups:
        keep = np.ones(n, dtype=bool)
        keep[g] = False
        n_tr = int(keep.sum())
        if n_tr < 2:
            raise ValueError(f"generalization: leaving out {len(g)} of {n} textures leaves fewer than 2")
        mean, vt, _ = pca_basis(x[keep], n_tr - 1)
        test = x[g]
        coef = (test - mean) @ vt.T  # (m, K)
        recon = np.broadcast_to(mean, test.shape).copy()
        for k in range(vt.shape[0]):
            recon += coef[:, k : k + 1] * vt[k]
            errs[g, k] = np.abs(test - recon).mean(axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns past the rank
        return np.nanmean(errs, axis=0), np.nanstd(errs, axis=0)


def specificity(
    x: np.ndarray, n_samples: int = 200, seed: int = 0, n_candidates: int | None = 5
) -> tuple[np.ndarray, np.ndarray]:
    """MAD of model samples to the nearest training texture, mean and std ``(n - 1,)`` for ``k = 1 .. n - 1``."""
    n = x.shape[0]
    mean, vt, sd = pca_basis(x, n - 1)
    k_all = vt.shape[0]
    coef_tr = (x - mean) @ vt.T  # (n, K): exact coordinates of the training textures
    z = np.random.default_rng(seed).standard_normal((n_samples, k_all))
    a = z * sd
    m = n if n_candidates is None else min(int(n_candidates), n)
    sample = np.broadcast_to(mean, (n_samples, x.shape[1])).copy()
    mean_out, std_out = np.zeros(k_all), np.zeros(k_all)
    d2 = np.broadcast_to((coef_tr**2).sum(axis=1), (n_samples, n)).copy()  # squared L2, sample = mean
    for k in range(k_all):
        sample += a[:, k : k + 1] * vt[k]
        d2 += (a[:, k : k + 1] - coef_tr[None, :, k]) ** 2 - coef_tr[None, :, k] ** 2
        cand = np.argsort(d2, axis=1, kind="stable")[:, :m]
        mad = np.empty((n_samples, m))
        for j in range(m):
            mad[:, j] = np.abs(x[cand[:, j]] - sample).mean(axis=1)
        best = mad.min(axis=1)
        mean_out[k], std_out[k] = best.mean(), best.std()
    return mean_out, std_out


def evaluate_texture_model(
    textures: np.ndarray,
    mask: np.ndarray,
    groups: Sequence[np.ndarray] | None = None,
    n_samples: int = 200,
    seed: int = 0,
    n_candidates: int | None = 5,
) -> dict[str, np.ndarray]:
    """Compactness, generalization and specificity curves of the PCA of ``textures`` (module docstring).

    Args:
        textures: ``(n, S, S, 3)`` training textures (e.g. :func:`.canonical.canonicalize`).
        mask: ``(S, S)`` bool atlas mask.
        groups: the left-out sets of the generalization (index arrays); default one subject = the texture
            pairs ``(2 i, 2 i + 1)``.
        n_samples: specificity samples (the thesis: 200).
        seed: the specificity draws' seed.
        n_candidates: specificity's L2 candidates for the MAD-nearest (None: all).

    Returns:
        ``{"k": (n - 1,) int, "compactness", "generalization", "generalization_std", "specificity",
        "specificity_std"}``, each curve ``(n - 1,)`` float64 over ``k = 1 .. n - 1`` components.
    """
    x, n = _check(textures, mask)
    if n < 4:
        raise ValueError(f"textures: need at least 4 textures, got {n}")
    if groups is None:
        if n % 2:
            raise ValueError(f"textures: expected pairs (left, right) per subject, got an odd number {n}")
        groups = [np.array([2 * i, 2 * i + 1]) for i in range(n // 2)]
    gen, gen_sd = generalization(x, groups)
    spec, spec_sd = specificity(x, n_samples, seed, n_candidates)
    return {
        "k": np.arange(1, n),
        "compactness": compactness(x),
        "generalization": gen,
        "generalization_std": gen_sd,
        "specificity": spec,
        "specificity_std": spec_sd,
    }


def shading_removal_curves(
    scans: Any, config: Mapping[str, Any] | None = None, n_samples: int = 200, seed: int = 0
) -> dict[str, dict[str, np.ndarray]]:
    """Fig. 7.6's curves for the model with (``"w/ sr"``) and without (``"w/o sr"``) shading removal."""
    from hands.papers.html.atlas import atlas_mask
    from hands.papers.html.canonical import canonicalize

    mask = atlas_mask(scans.S)
    return {
        label: evaluate_texture_model(canonicalize(scans, config, shading_removal=sr), mask, None, n_samples, seed)
        for label, sr in (("w/ sr", True), ("w/o sr", False))
    }


def figure_7_6(curves: Mapping[str, Mapping[str, np.ndarray]], path: str | Path) -> Path:
    """Write Fig. 7.6: compactness, generalization and specificity vs the number of components, one line per model."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 3.6))
    axes = fig.subplots(1, 3)
    panels = (
        ("compactness", "explained variance", "Compactness"),
        ("generalization", "MAD", "Generalization"),
        ("specificity", "MAD", "Specificity"),
    )
    for ax, (key, ylabel, title) in zip(axes, panels, strict=True):
        for label, c in curves.items():
            ax.plot(c["k"], c[key], label=label)
            if f"{key}_std" in c:
                ax.fill_between(c["k"], c[key] - c[f"{key}_std"], c[key] + c[f"{key}_std"], alpha=0.15)
        ax.set_xlabel("number of components")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path


def figure_components(pca: TexturePCA, path: str | Path, n: int = 4, scale: float = 2.0) -> Path:
    """Write a picture of the mean texture and ``mean +- scale stddev_j Phi_j`` for the first ``n`` components.

    Textures are shown as stored (row 0 = ``v = 1`` at the top); texels outside the mask are white.
    """
    from matplotlib.figure import Figure

    n = min(int(n), pca.k)
    fig = Figure(figsize=(2.0 * (n + 1), 4.2))
    axes = fig.subplots(2, n + 1, squeeze=False)

    def show(ax: Any, tex: np.ndarray, title: str) -> None:
        img = np.where(pca.mask[..., None], np.clip(tex, 0.0, 1.0), 1.0)
        ax.imshow(img, interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.axis("off")

    show(axes[0, 0], pca.mean, "mean")
    axes[1, 0].axis("off")
    for j in range(n):
        alpha = np.zeros((2, pca.k), dtype=np.float32)
        alpha[:, j] = [scale * pca.stddev[j], -scale * pca.stddev[j]]
        tex = pca.decode(alpha)
        show(axes[0, j + 1], tex[0], f"PC{j + 1} +{scale:g}sd")
        show(axes[1, j + 1], tex[1], f"PC{j + 1} -{scale:g}sd")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path
