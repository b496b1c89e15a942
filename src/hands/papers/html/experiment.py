"""``run_row`` of the chapter-7 paper: scans -> texture PCA -> regressor on FreiHAND-like images -> Table A.2.

1. **Texture model** (7.2): the synthetic scans (:mod:`.scans`) canonicalised (:mod:`.canonical`, with shading
   removal unless ``texture.shading_removal`` is false) and their PCA (:mod:`.pca`), the first
   ``texture.components`` components kept. Deterministic (no run seed).
2. **Data**: FreiHAND-like single right hands (:mod:`.freihand`): a training set that follows the run seed and a
   test set fixed by ``data.seed``; or a FreiHAND-format ``--data`` folder (``training`` split: the first
   ``data.n_train`` images train, the next ``data.n_test`` test).
3. **Regressor** (:mod:`.regressor`, A.13) trained with the joint losses and priors, and the photometric loss of
   Eq. 7.7 through the textured hand layer unless ``loss.photometric`` is 0.
4. **Scores** as FreiHAND's evaluation computes them (:func:`hands.papers.html.freieval.freihand_scores`).

Rows with ``eval.kind`` ``"texture"`` or ``"personalize"`` are Table 7.6's (Fig. 7.6's texture model evaluation and
the personalization robustness of Fig. 7.9): :mod:`hands.papers.html.fig76`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["run_row", "texture_model"]


def texture_model(texture: dict[str, Any], cache_dir: Any = None) -> Any:
    """The :class:`~hands.papers.html.pca.TexturePCA` of the ``texture`` config (first ``components`` kept)."""
    from hands.papers.html.atlas import atlas_mask
    from hands.papers.html.canonical import canonicalize
    from hands.papers.html.pca import TexturePCA, build_pca
    from hands.papers.html.scans import make_scans

    cfg = {"n_subjects": int(texture["n_subjects"]), "texture_px": int(texture["texture_px"])}
    scans = make_scans(cfg, seed=0, cache_dir=cache_dir)
    textures = canonicalize(scans, cfg, shading_removal=bool(texture["shading_removal"]))
    full = build_pca(textures, atlas_mask(scans.S))
    k = min(int(texture["components"]), full.k)
    return TexturePCA(full.mean, full.components[:k], full.stddev[:k], full.mask)


def _sets(config: dict[str, Any], context: Any) -> tuple[Any, Any]:
    from hands.papers.html.freihand import make_freihand, read_freihand

    d = config["data"]
    if context.data_dir is not None:
        from hands.errors import DataError

        frei = read_freihand(context.data_dir, "training", limit=int(d["n_train"]) + int(d["n_test"]))
        if frei.mask is None or len(frei.rgb) < 2:
            raise DataError(f"{context.data_dir}: need at least 2 training images with masks")
        n_train = min(int(d["n_train"]), len(frei.rgb) - 1)
        return _subset(frei, slice(0, n_train)), _subset(frei, slice(n_train, None))
    px = int(d["image_px"])
    train = make_freihand({"image_px": px, "n_samples": int(d["n_train"])}, 1000 + context.seed, context.cache_dir)
    test = make_freihand({"image_px": px, "n_samples": int(d["n_test"])}, int(d["seed"]), context.cache_dir)
    return train, test


def _subset(frei: Any, index: slice) -> Any:
    from hands.papers.html.freihand import FreiSet

    return FreiSet(
        frei.rgb[index], frei.K[index], frei.xyz[index], frei.verts[index], frei.mano[index],
        None if frei.mask is None else frei.mask[index],
    )  # fmt: skip


def run_row(config: dict[str, Any], context: Any) -> dict[str, float | None]:
    """Train the regressor of ``config`` for ``context.seed`` and score it (module docstring); or, by
    ``eval.kind``, a texture-model or personalization row of Table 7.6 (:mod:`hands.papers.html.fig76`)."""
    kind = str(config.get("eval", {}).get("kind", "regressor"))
    if kind == "texture":
        from hands.papers.html.fig76 import texture_row

        return texture_row(config, context)
    if kind == "personalize":
        from hands.papers.html.fig76 import personalize_row

        return personalize_row(config, context)
    if kind != "regressor":
        raise ValueError(f"eval.kind: expected 'regressor', 'texture' or 'personalize', got {kind!r}")
    from hands.models.hand_model import load_hand_model
    from hands.papers.html.freieval import freihand_scores
    from hands.papers.html.regressor import predict, train_regressor

    pca = texture_model(config["texture"], context.cache_dir)
    train, test = _sets(config, context)
    hand_model = load_hand_model(context.hand_model, "right")
    cfg = {**config, "data": {**config["data"], "image_px": int(train.rgb.shape[1])}}
    steps = int(config["train"]["steps"])
    trainer = context.trainer(max_steps=steps, log_every_n_steps=max(1, min(50, steps // 10)))
    module = train_regressor(cfg, train, pca, hand_model, trainer, context.seed)
    pred = predict(module, test)
    scores = freihand_scores(pred["xyz"], pred["verts"], test.xyz, test.verts)
    out: dict[str, float | None] = {
        k: (None if scores.get(k) is None or not np.isfinite(scores[k]) else float(scores[k]))
        for k in ("kp_error_cm", "kp_auc", "mesh_error_cm", "mesh_auc", "f_at_5mm", "f_at_15mm")
    }
    logger = context.logger
    if logger is not None:
        logger.log_hyperparams({"texture.k": str(pca.k), "data.n_train_used": str(len(train.rgb))})
    return out
