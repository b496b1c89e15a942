"""``run_row`` of the chapter-6 paper: crops -> MultiHands -> HandFlowNet (or a baseline) -> Tables 6.1-6.3, A.1.

One call trains (or loads) one method for one seed and scores it on the test crops of the synthetic InterHand-like
set (or an InterHand2.6M-format ``--data`` folder) against their MultiHands annotations:

1. **Data** (:mod:`.synthetic` / :mod:`.interhand`): train and test crops of two interacting hands, each frame
   seen by ``data.n_views`` cameras; the test split is fixed by ``data.seed``, the training split follows the run
   seed.
2. **MultiHands** (:mod:`.multihands`, 6.3 / A.8): ``multihands.n_test`` plausible annotations per test crop (and
   ``multihands.n_train`` per training crop unless ``multihands.train`` is false: "w.o. MultiHands" trains on the
   ground truth alone). Cached by fingerprint (a pure function of the crops and the config); the generator's
   acceptance rate and speed are logged.
3. **The method** (:mod:`.module`, ``model.head``): HandFlowNet (the conditional GLOW) or a baseline of A.10 on the
   same encoder. Rows that differ only in ``eval`` share the trained network
   (:func:`hands.papers.sharing.shared_model`), across the four tables.
4. **Scores** (:mod:`.evaluate`): ``eval.n_samples`` samples and the mode per test crop; MMD² (Global / RRR / RR),
   mean sample std, MPJPE of the mode against the closest or farthest annotation (``eval.annotation``, Table 6.1),
   best-of-samples or mode MPJPE against the ground truth (``eval.select``, Table A.1), and with ``eval.view`` the
   view-selection regret of 6.4.8 (:mod:`.viewselect`, cameras ranked per test sequence).

A deterministic head (``deterministic_flow``, ``deterministic_mlp``) is scored as a Dirac distribution at its
prediction (:func:`hands.papers.handflow.evaluate.score_distribution`).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from hands.papers.sharing import shared_model

__all__ = ["run_row", "DETERMINISTIC"]

DETERMINISTIC = ("deterministic_flow", "deterministic_mlp")
VIEW_KEY = {
    "best": "mono_regret_best_mm",
    "average": "mono_regret_mean_mm",
    "worst": "mono_regret_worst_mm",
    "best_pair": "stereo_regret_best_mm",
    "worst_pair": "stereo_regret_worst_mm",
}


def _data(config: dict[str, Any], context: Any) -> dict[str, Any]:
    """``{"train", "test"}`` crops: synthetic, or the user's InterHand2.6M-format folder."""
    data = config["data"]
    if context.data_dir is not None:
        from hands.papers.handflow.interhand import read_interhand

        px = int(data["image_px"])
        return {
            "train": read_interhand(context.data_dir, "train", px, hand_model=context.hand_model),
            "test": read_interhand(context.data_dir, "test", px, hand_model=context.hand_model),
        }
    from hands.papers.handflow.synthetic import make_frames

    return make_frames(data, context.hand_model, context.cache_dir, seed=context.seed)


def _annotations(frames: Any, n: int, config: dict[str, Any], model: Any, context: Any, seed: int) -> Any:
    from hands.papers.handflow.multihands import make_annotations

    extra = {k: v for k, v in config["multihands"].items() if k not in ("n_train", "n_test", "train")}
    return make_annotations(frames, n, extra, model, seed=seed, cache_dir=context.cache_dir)


def _network(config: dict[str, Any], sets: dict[str, Any], train_ann: Any, context: Any) -> tuple[Any, dict]:
    from hands.papers.handflow.module import load_predictor, train_handflow

    cfg = {
        "data": {"image_px": int(config["data"]["image_px"])},
        "model": {**config["model"], "hand_model": context.hand_model},
        "loss": dict(config["loss"]),
        "train": {"seed": context.seed, **config["train"]},
    }
    key = {k: config[k] for k in ("data", "multihands", "model", "loss", "train")}

    def build():
        steps = int(cfg["train"]["steps"])
        trainer = context.trainer(max_steps=steps, log_every_n_steps=max(1, min(50, steps // 10)))
        return train_handflow(cfg, sets["train"], train_ann, trainer)

    kind = f"handflow-{config['model']['head']}"
    return shared_model(kind, key, context, build, lambda p, path: p.save(path), load_predictor)


def _view_regret(view: str, samples: np.ndarray, mode: np.ndarray, test: Any, context: Any = None) -> float | None:
    """The regret (mm) of 6.4.8 for ``eval.view`` on the test crops (cameras ranked per sequence).

    For ``eval.view = "best_pair"`` (one row per seed) it also logs the Fig. 6.6-style picture of the first test
    sequence's first frame (image ``view-selection``): the best / worst view and stereo pair by predicted ambiguity.
    """
    from hands.papers.handflow.viewselect import samples_to_world, stack_views, view_selection

    world_s = samples_to_world(samples, test.world_from_camera)  # (N, S, 2, 21, 3)
    world_m = samples_to_world(mode[:, None], test.world_from_camera)[:, 0]
    gt = samples_to_world(test.joints3d[:, None], test.world_from_camera)[:, 0]
    s, keys, _ = stack_views(world_s, test.frame, test.view, test.sequence)  # keys (F, 2): sequence, frame
    m, _, _ = stack_views(world_m, test.frame, test.view, test.sequence)
    g, _, _ = stack_views(gt, test.frame, test.view, test.sequence)
    out = view_selection(s, g[:, 0], mode_world=m, groups=keys[:, 0], stereo=view.endswith("pair"))
    if view == "best_pair" and context is not None:
        from hands.papers.handflow.figures import view_selection_figure

        crops, _, _ = stack_views(test.rgb, test.frame, test.view, test.sequence)  # (F, V, H, W, 3)
        path = Path(context.artifacts_dir) / "images" / "view-selection.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        view_selection_figure(path, crops[0], out, group=0, title="View selection by predicted ambiguity (6.4.8)")
        context.log_image("view-selection", path)
    value = out[VIEW_KEY[view]]
    return None if value is None else float(value)


def run_row(config: dict[str, Any], context: Any) -> dict[str, float | None]:
    """Train/load the method of ``config`` for ``context.seed`` and score it (module docstring).

    Returns:
        every metric of :data:`hands.papers.handflow.config.METRICS` (None where undefined for this row).
    """
    from hands.models.two_hands import TwoHandModel
    from hands.papers.handflow import evaluate as ev

    model = TwoHandModel(context.hand_model)
    sets = _data(config, context)
    test, train = sets["test"], sets["train"]
    mh = config["multihands"]
    t0 = time.perf_counter()
    test_ann = _annotations(test, int(mh["n_test"]), config, model, context, seed=int(config["data"]["seed"]))
    train_ann = None
    if mh["train"] and int(mh["n_train"]) > 0:
        train_ann = _annotations(train, int(mh["n_train"]), config, model, context, seed=context.seed)
    t_ann = time.perf_counter() - t0

    predictor, info = _network(config, sets, train_ann, context)
    head = config["model"]["head"]
    ev_cfg = config["eval"]
    t0 = time.perf_counter()
    mode = predictor.mode(test.rgb, test.K)
    samples = predictor.sample(test.rgb, test.K, int(ev_cfg["n_samples"]), seed=context.seed)
    t_pred = (time.perf_counter() - t0) / max(1, len(test))
    scores = ev.score_distribution(
        None if head in DETERMINISTIC else samples, mode, test_ann.joints3d, test_ann.accepted, test.visible, test.valid
    )
    prefix = "min" if ev_cfg["annotation"] == "closest" else "max"
    pick = "best" if ev_cfg["select"] == "best" else "mode"
    metrics: dict[str, float | None] = {
        "mmd_global": scores["mmd2_global"],
        "mmd_rrr": scores["mmd2_rrr"],
        "mmd_rr": scores["mmd2_rr"],
        "sample_std_mm": scores["mean_std_mm"],
        "cross_global": scores["cross_global"],
        "cross_rrr": scores["cross_rrr"],
        "ann_global_mm": scores[f"{prefix}_global_mm"],
        "ann_rrr_mm": scores[f"{prefix}_rrr_mm"],
        "ann_rr_occluded_mm": scores[f"{prefix}_rr_occluded_mm"],
        "mpjpe_global_mm": scores[f"{pick}_global_mm"],
        "mpjpe_rrr_mm": scores[f"{pick}_rrr_mm"],
        "mpjpe_rr_mm": scores[f"{pick}_rr_mm"],
        "regret_mm": None,
        "multihands_acceptance": _meta_float(test_ann.meta, "acceptance_rate"),
        "multihands_per_s": _meta_float(test_ann.meta, "annotations_per_s"),
        "predict_ms_per_crop": 1000.0 * t_pred,
    }
    if ev_cfg["view"] != "none":
        det = head in DETERMINISTIC
        metrics["regret_mm"] = None if det else _view_regret(ev_cfg["view"], samples, mode, test, context)
    _log(context, info, scores, test_ann, t_ann)
    _pictures(context, samples, mode, test)
    return metrics


def _meta_float(meta: dict, key: str) -> float | None:
    value = meta.get(key)
    return None if value is None else float(value)


def _log(context: Any, info: dict, scores: dict, ann: Any, seconds: float) -> None:
    params = {**info, "multihands.seconds": f"{seconds:.1f}"}
    params.update({f"multihands.{k}": str(v) for k, v in ann.meta.items() if isinstance(v, (int, float, str))})
    params.update({f"scores.{k}": str(v) for k, v in scores.items() if k.startswith(("n_", "mean_accepted"))})
    logger = context.logger
    if logger is not None:
        logger.log_hyperparams(params)


def _pictures(context: Any, samples: np.ndarray, mode: np.ndarray, test: Any) -> None:
    """A Fig. 6.5-style sample overlay of the first test crops (logged image ``samples``)."""
    from hands.papers.handflow.figures import sample_overlay

    path = Path(context.artifacts_dir) / "images" / "samples.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    picks = [int(np.argmin(test.visible.reshape(len(test), -1).sum(1)))]  # the most occluded crop
    sample_overlay(path, samples[picks[0]], mode[picks[0]], test.K[picks[0]], rgb=test.rgb[picks[0]])
    context.log_image("samples", path)
