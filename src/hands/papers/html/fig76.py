"""Table 7.6: the texture model evaluation of Fig. 7.6 / A.14 and the personalization robustness of Fig. 7.9.

Two row kinds of the ``html`` paper, chosen by ``eval.kind`` (dispatched in :func:`.experiment.run_row`). Every
error is a mean absolute difference (MAD) over texel channels in ``[0, 1]`` colour units (x 255 for 8-bit units),
as :mod:`.texeval` computes it. The scans' data seed is the run seed (each seed is another set of subjects).

**texture** (:func:`texture_row`): the synthetic scans of ``texture.n_subjects`` subjects (:mod:`.scans`),
canonicalised with or without shading removal (``texture.shading_removal``, :mod:`.canonical`), and the
compactness / generalization (leave one subject out) / specificity (``eval.n_samples`` samples) curves of their PCA
(:func:`.texeval.evaluate_texture_model`, all ``k = 1 .. n - 1``; ``n = 2 n_subjects`` textures). The columns read
the curves at one ``k = max(1, round(eval.k_frac (n - 1)))`` (10 % of the components: 10 of 101 for 51 subjects):
``explained_variance`` (higher is better), ``generalization_mad`` and ``specificity_mad`` (lower is better). The
full curves are logged (``compactness``, ``generalization`` for ``k <= n - 3``, ``specificity``), the textures'
mean colour as the diagnostic metric ``texture_level`` (no column), and two pictures:
``components.png`` (the mean and the first components, :func:`.texeval.figure_components`; A.14's Fig. A.6 for
the model without shading removal) and ``fig-7.6.png`` (:func:`.texeval.figure_7_6` with both models of the same
seed; the other model's curves come from the shared cache, so each is computed once per seed).

What the synthetic scans show (not tuned away): the baked shading multiplies the albedo by less than 1, so the
textures without shading removal are darker (mean colour ~0.41 vs ~0.49 with removal, 51 subjects, S = 32) and
every absolute difference between them shrinks with it. Shading removal wins on compactness, but the absolute
generalization and specificity MADs favour the darker, lower-contrast model; divided by the mean colour, or after
normalising each texture's brightness, the model with shading removal is better on all three. The absolute MAD of
the thesis is kept as the metric; ``texture_level`` is logged so that the effect can be read off every run.

**personalize** (:func:`personalize_row`): the robustness of 7.3.1 / Fig. 7.9 on subjects the PCA never saw. One
set of scans of ``n + n_val + n_test`` subjects (``n = texture.n_subjects``) is canonicalised; the PCA (first
``texture.components`` components) is built from the first ``n`` subjects only; the next ``personalize.n_val``
subjects are the *validation* split and the last ``personalize.n_test`` the *scored* split (2 images each, one per
hand: the left texture is used in the right hand's UV space, shown palm first; the right one back first). Each
image renders the subject's canonical texture on the built-in right hand (random small articulation, 0.3 m away,
:func:`.personalize.render_textured`, albedo only), adds Gaussian noise and random-coloured occluders
(:func:`.personalize.degrade`), and starts from a mesh shifted by ``personalize.init_offset_mm`` in the image plane
(a regressor's misaligned mesh). Methods, as :func:`.personalize.robustness` compares them:

* ``fit`` — :func:`.personalize.personalize`: silhouette ICP from the start mesh, partial texture, Tikhonov
  ``alpha`` (Eq. 7.6), the complete texture ``t(alpha)``;
* ``direct`` — :func:`.personalize.direct_projection` on the start mesh (no model); its unset texels take the
  PCA mean (its most favourable guess).

Columns: ``completion_mad`` (over the whole atlas) and ``seen_mad`` (on the texels direct projection sets), mean
over the scored images. **Choosing** ``w_reg`` **without the scored split**: every validation image is personalized
once (the ICP and the partial texture do not depend on ``w_reg``), then ``alpha`` is solved for every ``w_reg`` of
:data:`W_REG_GRID` on its partial texture (:func:`.personalize.fit_alpha`) and the ``w_reg`` with the lowest mean
completion MAD on the validation images is kept (the smallest on a tie); the scored images are personalized with it
and with nothing else looked at. The validation curve is logged (``w_reg_validation``) and the chosen value is a
parameter of the run. Both rows share one computation per seed (cached under the code fingerprint), so both
methods see the same images; the ``fit`` row logs ``fig-7.9.png`` (:func:`figure_7_9`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "PersonalizationResult",
    "W_REG_GRID",
    "column_k",
    "figure_7_9",
    "personalization_experiment",
    "personalize_row",
    "texture_curves",
    "texture_row",
]

#: Version of the cached results of this module (bump when their meaning changes).
FIG76_VERSION = "1"
#: Tikhonov weights tried on the validation split (texture units^2 per unit alpha^2, Eq. 7.6): 1e-3 .. 10.
W_REG_GRID = tuple(float(f"{10.0**e:.4g}") for e in np.arange(-3.0, 1.01, 0.5))
_CURVE_KEYS = ("compactness", "generalization", "generalization_std", "specificity", "specificity_std")
_TEXTURE_METRICS = ("explained_variance", "generalization_mad", "specificity_mad")
_PERSONALIZE_METRICS = ("completion_mad", "seen_mad")


def column_k(n_textures: int, k_frac: float) -> int:
    """The ``k`` the texture columns read: ``max(1, round(k_frac (n - 1)))``, at most ``n - 1``."""
    if n_textures < 2 or not 0 < k_frac <= 1:
        raise ValueError(f"column_k: need n >= 2 textures and 0 < k_frac <= 1, got {n_textures}, {k_frac}")
    return int(min(n_textures - 1, max(1, round(k_frac * (n_textures - 1)))))


def _code_fp(context: Any) -> str:
    return str(getattr(context, "code_fp", "") or "")


# ------------------------------------------------------------------------------------------------ texture rows
@dataclass
class _Curves:
    arrays: dict[str, np.ndarray]

    @property
    def nbytes(self) -> int:
        return sum(int(a.nbytes) for a in self.arrays.values())


def texture_curves(
    n_subjects: int,
    texture_px: int,
    shading_removal: bool,
    n_samples: int,
    seed: int,
    cache_dir: Any = None,
    code_fp: str = "",
) -> dict[str, np.ndarray]:
    """Fig. 7.6's curves of the PCA of ``n_subjects`` synthetic subjects' canonical textures (data seed ``seed``).

    Returns:
        :func:`.texeval.evaluate_texture_model`'s dict (``k (n - 1,)`` and the curves, float64), cached by the
        arguments and ``code_fp`` (in memory and under ``cache_dir``).
    """
    from hands.data.cache import cached, fingerprint

    params = {"n_subjects": int(n_subjects), "texture_px": int(texture_px)}
    fp = fingerprint(
        "html_fig76_texture_curves", FIG76_VERSION, **params, shading_removal=bool(shading_removal),
        n_samples=int(n_samples), seed=int(seed), code=code_fp,
    )  # fmt: skip

    def build() -> _Curves:
        from hands.papers.html.atlas import atlas_mask
        from hands.papers.html.canonical import canonicalize
        from hands.papers.html.scans import make_scans
        from hands.papers.html.texeval import evaluate_texture_model

        scans = make_scans(params, seed=int(seed), cache_dir=cache_dir)
        textures = canonicalize(scans, params, shading_removal=bool(shading_removal))
        out = evaluate_texture_model(textures, atlas_mask(scans.S), None, int(n_samples), int(seed))
        return _Curves({k: np.asarray(v) for k, v in out.items()})

    def load(arrays: dict[str, Any], _fp: str) -> _Curves:
        return _Curves({k: np.asarray(arrays[k]) for k in ("k", *_CURVE_KEYS)})

    return dict(cached(cache_dir, fp, build, lambda c: c.arrays, load, required=("k", *_CURVE_KEYS)).arrays)


def texture_row(config: dict[str, Any], context: Any) -> dict[str, float | None]:
    """One texture-model row of Table 7.6 (module docstring): columns at ``column_k``, curves and pictures logged."""
    from hands.papers.html.atlas import atlas_mask
    from hands.papers.html.canonical import canonicalize
    from hands.papers.html.pca import build_pca
    from hands.papers.html.scans import make_scans
    from hands.papers.html.texeval import figure_7_6, figure_components

    tex, ev = config["texture"], config["eval"]
    n_subjects, S, sr = int(tex["n_subjects"]), int(tex["texture_px"]), bool(tex["shading_removal"])
    n_samples, seed = int(ev["n_samples"]), int(context.seed)

    def curves_of(removal: bool) -> dict[str, np.ndarray]:
        return texture_curves(n_subjects, S, removal, n_samples, seed, context.cache_dir, _code_fp(context))

    c = curves_of(sr)
    n = 2 * n_subjects
    k = column_k(n, float(ev["k_frac"]))
    gen = float(c["generalization"][k - 1])
    out: dict[str, float | None] = dict.fromkeys(_PERSONALIZE_METRICS)
    out["explained_variance"] = float(c["compactness"][k - 1])
    out["generalization_mad"] = gen if np.isfinite(gen) else None  # k > n - 3: undefined (module doc)
    out["specificity_mad"] = float(c["specificity"][k - 1])

    ks = c["k"]
    context.log_curve("compactness", ks, c["compactness"], "number of components k", "explained variance")
    finite = np.isfinite(c["generalization"])
    context.log_curve(
        "generalization", ks[finite], c["generalization"][finite], "number of components k", "MAD ([0, 1] units)"
    )
    context.log_curve("specificity", ks, c["specificity"], "number of components k", "MAD ([0, 1] units)")

    work = Path(context.work_dir)
    params = {"n_subjects": n_subjects, "texture_px": S}
    textures = canonicalize(make_scans(params, seed=seed, cache_dir=context.cache_dir), params, shading_removal=sr)
    out["texture_level"] = float(textures[:, atlas_mask(S)].mean())  # absolute MADs scale with it (module doc)
    label = "w/ sr" if sr else "w/o sr"
    context.log_image("components.png", figure_components(build_pca(textures, atlas_mask(S)), work / "components.png"))
    both = {label: c, ("w/o sr" if sr else "w/ sr"): curves_of(not sr)}
    both = {key: both[key] for key in ("w/ sr", "w/o sr")}
    context.log_image("fig-7.6.png", figure_7_6(both, work / "fig-7.6.png"))
    if context.logger is not None:
        context.logger.log_hyperparams({"eval.k_column": str(k), "eval.n_textures": str(n)})
    return out


# ------------------------------------------------------------------------------------------------ personalize rows
@dataclass
class PersonalizationResult:
    """What :func:`personalization_experiment` computes for one seed (both methods, the same images).

    Attributes:
        fit_completion, direct_completion: ``(m,)`` float64 completion MAD over the atlas per scored image.
        fit_seen, direct_seen: ``(m,)`` float64 MAD on the texels direct projection sets.
        seen_fraction: ``(m,)`` float64 share of the atlas direct projection sets.
        w_reg_grid: ``(g,)`` float64 the validated Tikhonov weights (:data:`W_REG_GRID`).
        val_mad: ``(g,)`` float64 mean completion MAD of the model fit on the validation images per weight.
        w_reg: ``()`` float64 the chosen weight (argmin of ``val_mad``).
        images: ``(m, H, W, 3)`` uint8 the scored inputs.
        direct, fitted, truth: ``(m, S, S, 3)`` float32 direct projection (unset texels 0), model fit and truth.
        atlas_mask: ``(S, S)`` bool.
    """

    fit_completion: np.ndarray
    direct_completion: np.ndarray
    fit_seen: np.ndarray
    direct_seen: np.ndarray
    seen_fraction: np.ndarray
    w_reg_grid: np.ndarray
    val_mad: np.ndarray
    w_reg: np.ndarray
    images: np.ndarray
    direct: np.ndarray
    fitted: np.ndarray
    truth: np.ndarray
    atlas_mask: np.ndarray

    @property
    def nbytes(self) -> int:
        return sum(int(np.asarray(getattr(self, k)).nbytes) for k in _RESULT_ARRAYS)


_RESULT_ARRAYS = tuple(PersonalizationResult.__dataclass_fields__)


def _view(hand_model: Any, palm_first: bool, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """MANO-format parameters of a hand seen palm (or back) first, centred 0.3 m in front of the camera."""
    from hands.papers.html.personalize import _posed_vertices

    p = {
        "betas": np.zeros(10),
        "pose": 0.075 * rng.standard_normal(45),
        "global_orient": np.array([np.pi / 2 if palm_first else -np.pi / 2, 0.0, 0.0]),
        "transl": np.zeros(3),
    }
    v = _posed_vertices(hand_model, p)
    centre = (v.max(0) + v.min(0)) / 2
    p["transl"] = np.array([-centre[0], -centre[1], 0.3 - centre[2]])
    return p


def _images(
    textures: np.ndarray, hand_model: Any, K: np.ndarray, px: int, cfg: dict[str, Any], seed: int, split: int
) -> list[tuple[np.ndarray, np.ndarray, dict[str, np.ndarray], np.ndarray]]:
    """Per texture ``(image uint8, hand mask, start params, truth)`` of one split (module docstring)."""
    from hands.papers.html.atlas import atlas_mask
    from hands.papers.html.personalize import _posed_vertices, degrade, render_textured

    amask = atlas_mask(textures.shape[1])
    out = []
    for j, truth in enumerate(textures):
        rng = np.random.default_rng([int(seed), 76, split, j])
        params = _view(hand_model, j % 2 == 0, rng)
        clean, hand = render_textured(truth, _posed_vertices(hand_model, params), hand_model, K, px, atlas_mask=amask)
        image = degrade(clean, hand, float(cfg["noise"]), float(cfg["corruption"]), rng)
        phi = rng.uniform(0.0, 2.0 * np.pi)
        shift = float(cfg["init_offset_mm"]) * 1e-3 * np.array([np.cos(phi), np.sin(phi), 0.0])
        out.append((image, hand, dict(params, transl=params["transl"] + shift), np.asarray(truth, np.float64)))
    return out


def _mad(a: np.ndarray, b: np.ndarray, where: np.ndarray) -> float:
    return float(np.abs(np.asarray(a, np.float64) - b)[where].mean()) if where.any() else float("nan")


def personalization_experiment(
    texture: dict[str, Any],
    personalize_cfg: dict[str, Any],
    seed: int,
    hand_model_source: str = "builtin",
    cache_dir: Any = None,
    code_fp: str = "",
) -> PersonalizationResult:
    """The robustness experiment of the module docstring for one seed (both methods), cached.

    Args:
        texture: the ``texture`` config (``n_subjects`` of the PCA, ``texture_px``, ``components``,
            ``shading_removal``).
        personalize_cfg: the ``personalize`` config (its ``method`` is ignored: both are computed).
        seed: the data seed (scans, views, noise, occluders, start offsets).
        hand_model_source: ``"builtin"`` or a hand model file (``--hand-model``).
        cache_dir: the data cache folder (None: memory only).
        code_fp: the code fingerprint (part of the cache key).

    Returns:
        :class:`PersonalizationResult`.
    """
    from hands.data.cache import cached, fingerprint

    tex = {k: texture[k] for k in ("n_subjects", "texture_px", "components", "shading_removal")}
    pcfg = {k: v for k, v in personalize_cfg.items() if k != "method"}
    fp = fingerprint(
        "html_fig76_personalize", FIG76_VERSION, texture=tex, personalize=pcfg, seed=int(seed),
        hand_model=str(hand_model_source), grid=list(W_REG_GRID), code=code_fp,
    )  # fmt: skip

    def build() -> PersonalizationResult:
        return _personalization(tex, pcfg, int(seed), hand_model_source, cache_dir)

    def load(arrays: dict[str, Any], _fp: str) -> PersonalizationResult:
        return PersonalizationResult(**{k: np.asarray(arrays[k]) for k in _RESULT_ARRAYS})

    return cached(
        cache_dir, fp, build, lambda r: {k: np.asarray(getattr(r, k)) for k in _RESULT_ARRAYS}, load,
        required=_RESULT_ARRAYS,
    )  # fmt: skip


def _personalization(
    tex: dict[str, Any], pcfg: dict[str, Any], seed: int, hand_model_source: str, cache_dir: Any
) -> PersonalizationResult:
    import torch

    from hands.models.hand_model import load_hand_model
    from hands.papers.html.atlas import atlas_mask, texel_faces
    from hands.papers.html.canonical import canonicalize
    from hands.papers.html.pca import build_pca
    from hands.papers.html.personalize import PersonalizeConfig, direct_projection, fit_alpha, personalize
    from hands.papers.html.scans import make_scans

    n, n_val, n_test = int(tex["n_subjects"]), int(pcfg["n_val"]), int(pcfg["n_test"])
    S, px = int(tex["texture_px"]), int(pcfg["image_px"])
    params = {"n_subjects": n + n_val + n_test, "texture_px": S}
    textures = canonicalize(
        make_scans(params, seed=seed, cache_dir=cache_dir), params, shading_removal=bool(tex["shading_removal"])
    )
    amask = atlas_mask(S)
    pca = build_pca(textures[: 2 * n], amask, k=min(int(tex["components"]), 2 * n - 1))
    val, test = textures[2 * n : 2 * (n + n_val)], textures[2 * (n + n_val) :]
    hand_model = load_hand_model(hand_model_source, "right", dtype=torch.float64)
    K = np.array([[1.25 * px, 0.0, px / 2 - 0.5], [0.0, 1.25 * px, px / 2 - 0.5], [0.0, 0.0, 1.0]])
    atlas = texel_faces(S)
    mean = np.asarray(pca.mean, np.float64)

    # 1. choose w_reg on the validation subjects (the scored split is not touched here)
    grid = np.asarray(W_REG_GRID, dtype=np.float64)
    val_mad = np.zeros(len(grid))
    images = _images(val, hand_model, K, px, pcfg, seed, split=0)
    for image, hand, start, truth in images:
        _, _, _, partial, valid = personalize(image, hand, K, pca, hand_model, start, None, atlas)
        for g, w in enumerate(grid):
            fitted = np.clip(mean + (fit_alpha(pca, partial, valid, float(w)) @ pca.components).reshape(mean.shape),
                             0.0, 1.0)  # fmt: skip
            val_mad[g] += _mad(fitted, truth, amask) / len(images)
    w_reg = float(grid[int(np.argmin(val_mad))])

    # 2. score both methods on the held-out test subjects with that w_reg
    cfg = PersonalizeConfig(w_reg=w_reg)
    rows: list[tuple[float, ...]] = []
    shown: dict[str, list[np.ndarray]] = {"images": [], "direct": [], "fitted": [], "truth": []}
    for image, hand, start, truth in _images(test, hand_model, K, px, pcfg, seed, split=1):
        _, _, fitted, _, _ = personalize(image, hand, K, pca, hand_model, start, cfg, atlas)
        tex_dp, seen = direct_projection(image, K, start, hand_model, S, atlas, cfg.visibility_tol_m)
        filled = np.where(seen[..., None], tex_dp, mean)
        rows.append(
            (
                _mad(fitted, truth, amask), _mad(filled, truth, amask), _mad(fitted, truth, seen),
                _mad(filled, truth, seen), float(seen.sum() / amask.sum()),
            )
        )  # fmt: skip
        for key, value in zip(shown, (image, tex_dp, fitted, truth), strict=True):
            shown[key].append(value)
    r = np.asarray(rows, dtype=np.float64)
    return PersonalizationResult(
        r[:, 0], r[:, 1], r[:, 2], r[:, 3], r[:, 4], grid, val_mad, np.asarray(w_reg),
        np.stack(shown["images"]).astype(np.uint8),
        *(np.stack(shown[k]).astype(np.float32) for k in ("direct", "fitted", "truth")),
        amask,
    )  # fmt: skip


def figure_7_9(result: PersonalizationResult, path: str | Path, n: int = 4) -> Path:
    """Fig. 7.9-style picture: per scored image (row, at most ``n``) the input, direct projection, fit and truth."""
    from matplotlib.figure import Figure

    n = max(1, min(int(n), len(result.images)))
    fig = Figure(figsize=(8, 2.1 * n))
    axes = fig.subplots(n, 4, squeeze=False)
    white = ~np.asarray(result.atlas_mask, bool)
    titles = ("input (noisy, occluded)", "direct projection", "model fit (Eq. 7.6)", "truth (held out)")
    for i in range(n):
        panels = (result.images[i], result.direct[i], result.fitted[i], result.truth[i])
        for j, (ax, im) in enumerate(zip(axes[i], panels, strict=True)):
            im = np.asarray(im)
            if j > 0:
                im = np.where(white[..., None], 1.0, np.clip(im, 0.0, 1.0))
            ax.imshow(im, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(titles[j], fontsize=8)
        axes[i, 1].set_xlabel(f"MAD {result.direct_completion[i]:.3f}", fontsize=8)
        axes[i, 2].set_xlabel(f"MAD {result.fit_completion[i]:.3f}", fontsize=8)
    fig.suptitle(f"w_reg = {float(result.w_reg):g} (chosen on the validation subjects)", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path


def personalize_row(config: dict[str, Any], context: Any) -> dict[str, float | None]:
    """One personalization row of Table 7.6 (module docstring): ``fit`` or ``direct`` on the scored images."""
    p = config["personalize"]
    method = str(p["method"])
    if method not in ("fit", "direct"):
        raise ValueError(f"personalize.method: expected 'fit' or 'direct', got {method!r}")
    res = personalization_experiment(
        config["texture"], p, int(context.seed), str(context.hand_model), context.cache_dir, _code_fp(context)
    )
    out: dict[str, float | None] = dict.fromkeys(_TEXTURE_METRICS)
    completion, seen = (
        (res.fit_completion, res.fit_seen) if method == "fit" else (res.direct_completion, res.direct_seen)
    )
    out["completion_mad"] = float(np.mean(completion))
    out["seen_mad"] = float(np.nanmean(seen)) if np.isfinite(seen).any() else None
    context.log_curve("w_reg_validation", res.w_reg_grid, res.val_mad, "w_reg (Eq. 7.6)", "validation MAD")
    if method == "fit":
        context.log_image("fig-7.9.png", figure_7_9(res, Path(context.work_dir) / "fig-7.9.png"))
    if context.logger is not None:
        context.logger.log_hyperparams(
            {"personalize.w_reg_chosen": f"{float(res.w_reg):g}", "personalize.n_scored_images": str(len(completion))}
        )
    return out
