"""``run_row`` of the chapter-5 paper: data -> (network | crops | depth) -> fitting -> Table 5.2 metrics and curves.

One call evaluates one method (a row of Table 5.2 or of its ablation figures 5.7, 5.8, 5.10) for one seed on both
test sets (TZIONAS-like, RGB2HANDS-like), and returns every metric :mod:`hands.papers.rgb2hands.evaluate` defines:

* ``model.method = "proposed"``: the multi-task network (5.4) trained on the mixed training sets (``data.synthetic``,
  ``data.reallike`` switch them: the data ablation) -> the LM fitter (5.3) with the terms ``fit.*`` switch on;
* ``"oracle"``: the same fitter on the ground-truth maps (what the fitter can do with a perfect network);
* ``"crop_mano"`` / ``"crop_2d"``: the crop-based single-hand baselines (:mod:`.baselines.crop`);
* ``"depth_realtime"`` / ``"depth_offline"``: two-hand fitting to the depth image (:mod:`.baselines.depthfit`).

**Trained once, shared by rows.** Rows that differ only in the fitter (the energy ablation, "w.o. smoothing") use
the same network: it is trained by the first row that needs it and stored under the cache folder by a fingerprint
of everything it depends on (the ``data``, ``model`` and ``train`` config, the seed, the hand model and the code of
this paper), behind a file lock, so under ``--jobs`` two processes never train the same network. The row that
trained it logs its training and the checkpoint (``network/network.pt``, what ``hands track`` loads); the other
rows log ``shared.*`` params naming that run. The crop baselines' networks are shared the same way.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from hands.papers.rgb2hands import evaluate as ev
from hands.papers.sharing import shared_model

__all__ = ["run_row"]

PROPOSED = ("proposed", "oracle")
CROP = ("crop_mano", "crop_2d")
DEPTH = ("depth_realtime", "depth_offline")
TEST_SETS = (("tzionas", "test_tzionas", False), ("rgb2hands", "test_rgb2hands", True))


# ----------------------------------------------------------------------------------------------- the methods
def _training_sets(sets: dict[str, Any], data: dict[str, Any]) -> dict[str, Any]:
    out = {}
    if data["synthetic"]:
        out["train_synthetic"] = sets["train_synthetic"]
    if data["reallike"]:
        out["train_reallike"] = sets["train_reallike"]
    if not out:
        from hands.errors import HandsError

        raise HandsError("rgb2hands: data.synthetic and data.reallike are both false: nothing to train on")
    return out


def _network(config: dict[str, Any], sets: dict[str, Any], context: Any) -> tuple[Any, dict[str, str]]:
    from hands.papers.rgb2hands.module import load_predictor, train_network

    train_sets = _training_sets(sets, config["data"])
    config = {**config, "train": {"seed": context.seed, **config["train"]}}  # the batch stream follows the run seed
    key = {"data": config["data"], "model": config["model"], "train": config["train"]}

    def build():
        steps = int(config["train"]["steps"])
        trainer = context.trainer(max_steps=steps, log_every_n_steps=max(1, min(50, steps // 10)))
        return train_network(config, train_sets, trainer)

    predictor, info = shared_model("network", key, context, build, lambda p, path: p.save(path), load_predictor)
    return predictor, info


def _predict(predictor: Any, frames: Any, batch_size: int) -> tuple[Any, float]:
    """Network outputs for every frame and the inference time per frame (ms, batched)."""
    from hands.papers.rgb2hands.module import NetOutput

    parts = []
    t0 = time.perf_counter()
    for start in range(0, len(frames), batch_size):
        parts.append(predictor(frames.rgb[start : start + batch_size]))
    ms = 1000.0 * (time.perf_counter() - t0) / max(1, len(frames))
    return NetOutput.concatenate(parts), ms


def _fit(config: dict[str, Any], net_out: Any, frames: Any, model: Any) -> Any:
    """The fitter over every sequence of ``frames`` (batched over sequences), one result in frame order."""
    from hands.papers.rgb2hands.fitter import FitterConfig, track_batch

    return track_batch(net_out, frames, FitterConfig.from_dict(config["fit"]), model)


def _crop(config: dict[str, Any], sets: dict[str, Any], context: Any) -> tuple[Any, dict[str, str]]:
    from hands.papers.rgb2hands.baselines.crop import (
        load_crop_baselines,
        save_crop_baselines,
        train_crop_baselines,
    )

    train_sets = _training_sets(sets, config["data"])
    crop = {"seed": context.seed, **config["crop"]}  # initialisation and training streams follow the run seed
    key = {"data": config["data"], "crop": crop}

    def build():
        return train_crop_baselines(crop, train_sets, context.trainer)

    return shared_model("crop", key, context, build, save_crop_baselines, load_crop_baselines)


def _pickle_save(obj: Any, path: Path) -> None:
    import pickle

    path.write_bytes(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))


def _pickle_load(path: Path) -> Any:
    import pickle

    return pickle.loads(path.read_bytes())


def _depth(config: dict[str, Any], sets: dict[str, Any], method: str, model: Any, context: Any) -> tuple[dict, dict]:
    """The depth fits on TZIONAS-like data (Table 5.2 has no RGB2HANDS numbers for them): real-time over every
    frame in order; offline on the annotated frames only, each from the previous annotated frame (it is an offline
    per-frame optimisation; running it on every frame would cost ~5x more and score nothing more). Deterministic
    (no training, fixed restart seed): computed once and shared by the seeds."""
    from hands.papers.rgb2hands.baselines.depthfit import fit_depth_sequences

    variant = method.removeprefix("depth_")
    frames = sets["test_tzionas"]

    def build():
        sub = frames if variant == "realtime" else frames.subset(np.flatnonzero(frames.annotated))
        res = fit_depth_sequences(sub, variant, config["depth"], model)
        if variant == "realtime":
            return res
        n = len(frames)
        full = {
            "keypoints3d": np.full((n, 2, 21, 3), np.nan),
            "keypoints2d": np.full((n, 2, 21, 2), np.nan),
            "missed": np.zeros(n, dtype=bool),
            "runtime_ms": np.full(n, np.nan),
        }
        ann = np.flatnonzero(frames.annotated)
        for name in full:
            full[name][ann] = np.asarray(getattr(res, name))
        return type(res)(**full)

    key = {"data": config["data"], "depth": config["depth"], "method": method}
    result, info = shared_model(f"depth-{variant}", key, context, build, _pickle_save, _pickle_load, per_seed=False)
    return {"tzionas": result}, info


# ------------------------------------------------------------------------------------------------------ run_row
def run_row(config: dict[str, Any], context: Any) -> dict[str, float]:
    import torch

    from hands.models.two_hands import TwoHandModel
    from hands.papers.rgb2hands.synthetic import make_sets
    from hands.papers.rgb2hands.userdata import is_user_frames

    sets = make_sets(config["data"], context.hand_model, context.cache_dir, context.seed, context.data_dir)
    method = config["model"]["method"]
    user = {prefix for prefix, name, _ in TEST_SETS if is_user_frames(sets[name])}
    if user and method in ("oracle", *DEPTH):
        # the user's frames have no ground-truth maps (the oracle) and no depth (the depth fits): not applicable
        out = {"runtime_ms": None}
        for prefix, _, _ in TEST_SETS:
            out.update(ev.undefined(prefix))
        return out
    ev_cfg = config["eval"]
    model = TwoHandModel(context.hand_model, dtype=torch.float32)
    metrics: dict[str, float] = {}
    params: dict[str, str] = {}
    results: dict[str, Any] = {}
    extra: dict[str, Any] = {}

    if method in PROPOSED:
        from hands.papers.rgb2hands.module import NetOutput

        predictor = None
        if method == "proposed":
            predictor, params = _network(config, sets, context)
        for prefix, name, _ in TEST_SETS:
            frames = sets[name]
            if predictor is None:
                net_out, net_ms = NetOutput.from_frames(frames), 0.0
            else:
                net_out, net_ms = _predict(predictor, frames, int(config["train"]["batch_size"]))
            fit = _fit(config, net_out, frames, model)
            fit.runtime_ms = np.asarray(fit.runtime_ms, dtype=np.float64) + net_ms
            metrics[f"{prefix}_network_ms"] = net_ms
            metrics[f"{prefix}_fit_ms"] = float(np.mean(fit.runtime_ms) - net_ms)
            results[prefix] = fit
            extra[prefix] = net_out
    elif method in CROP:
        baselines, params = _crop(config, sets, context)
        from hands.papers.rgb2hands.baselines.crop import METHOD_2D, METHOD_MANO

        key = METHOD_MANO if method == "crop_mano" else METHOD_2D
        for prefix, name, _ in TEST_SETS:
            results[prefix] = baselines.predict(sets[name])[key]
    elif method in DEPTH:
        results, params = _depth(config, sets, method, model, context)
    else:  # pragma: no cover - RANGES validates model.method before anything runs
        raise ValueError(f"unknown method {method!r}")

    for prefix, name, all_2d in TEST_SETS:
        if prefix not in results:  # a method not run on this set (the depth fits on RGB2HANDS-like data)
            metrics.update(ev.undefined(prefix))
            continue
        m, curves = ev.score(results[prefix], sets[name], prefix, all_2d, ev_cfg["pck_max_px"], ev_cfg["pck_max_mm"])
        metrics.update(m)
        for cname, (x, y) in ev.curves_of(curves).items():
            unit = "mm" if "3d" in cname else f"px of a {ev.REF_PX}-px image"
            what = "frames" if "pcf" in cname else "keypoints"
            context.log_curve(cname, x, y, f"error threshold ({unit})", f"correct {what} (%)")
    metrics["runtime_ms"] = float(np.nanmean(np.concatenate([np.asarray(r.runtime_ms) for r in results.values()])))

    logger = context.logger
    if logger is not None and params:
        logger.log_hyperparams(params)
    if method == "proposed" and params.get("shared.network_here") == "true":
        path = Path(context.cache_dir) / "models" / f"network-{params['shared.network']}.pt"
        dst = context.artifacts_dir / "network"
        dst.mkdir(exist_ok=True)
        shutil.copyfile(path, dst / "network.pt")
    if method in PROPOSED:
        from hands.papers.rgb2hands.pictures import qualitative_figure

        picture = context.work_dir / "qualitative.png"
        qualitative_figure(
            picture,
            sets["test_rgb2hands"],
            extra["rgb2hands"],
            results["rgb2hands"],
            model,
            title=f"{context.row} (seed {context.seed}): RGB2HANDS-like test frames",
        )
        context.log_image("qualitative.png", picture)
    if method == "oracle":
        from hands.papers.rgb2hands.figures import iou_figure

        picture = context.work_dir / "iou.png"
        iou_figure(picture, {"TZIONAS-like": sets["test_tzionas"], "RGB2HANDS-like": sets["test_rgb2hands"]})
        context.log_image("iou.png", picture)
    return metrics
