"""``run_row`` of the chapter-4 paper: data -> Lightning training -> evaluation -> metrics, curves, pictures.

One call trains one row (a configuration of :data:`hands.papers.modelloss.config.DEFAULTS`) for one seed and returns
every metric the chapter defines, so a row shared by Tables 4.1, 4.2 and 4.3 is trained once:

* keypoint errors on the NYU-like test set over Unlab-15 / Lab-6 / All-21 / Match-11 (Tables 4.1, 4.3),
* k-means (k=2) F1 of the predicted bone-length vectors of the two test subjects (Table 4.2),
* MDPC of the predictions, of the biased labels and of the clean labels on HIM-like / NYU-like test data (4.3.4),
* the All-21 percentage-of-correct-frames curve (Fig. 4.5, 4.8) and a picture of HIM-like test frames (Fig. 4.6),
* learning curves: Unlab-15 / Lab-6 / All-21 error on :data:`MONITOR_FRAMES` evenly spaced test frames at
  :data:`MONITOR_POINTS` points of the training (``learning_*`` curves and ``monitor/*`` metrics with their step).
  They only show whether the training has converged at the profile's step count; nothing is selected by them.
"""

from __future__ import annotations

from typing import Any

import lightning as L
import numpy as np

from hands.papers.modelloss import evaluate as ev

MONITOR_FRAMES = 64  # test frames evaluated during training for the learning curves
MONITOR_POINTS = 12  # evaluations per training (evenly spaced steps, the last one at the end)


def _predict(module, depthset, batch_size: int) -> tuple[np.ndarray, np.ndarray | None]:
    import torch

    from hands.papers.modelloss.batches import eval_batches

    keypoints, lengths = [], []
    module.eval()
    with torch.no_grad():
        for batch in eval_batches(depthset, batch_size):
            out = module.predict(batch)
            keypoints.append(out["keypoints"].detach().cpu().double().numpy())
            if out.get("bone_lengths") is not None:
                lengths.append(out["bone_lengths"].detach().cpu().double().numpy())
    return np.concatenate(keypoints), (np.concatenate(lengths) if lengths else None)


class LearningMonitor(L.Callback):
    """Errors on a fixed subset of the test frames at evenly spaced steps (see the module docstring).

    ``.curves`` holds ``{subset key: (steps, mm)}`` afterwards in the process that trained; with ``ddp_spawn`` the
    training ran in worker processes, so only the ``monitor/*`` metrics (logged by rank 0) remain.
    """

    def __init__(self, test, batch_size: int, steps: int) -> None:
        from hands.papers.modelloss.batches import eval_batches

        index = np.unique(np.linspace(0, len(test) - 1, min(MONITOR_FRAMES, len(test))).round().astype(int))
        self.subset = test.subset(index)
        self.batches = list(eval_batches(self.subset, batch_size))
        self.at = set(np.unique(np.linspace(0, steps, MONITOR_POINTS + 1)[1:].round().astype(int)).tolist())
        self.steps: list[int] = []
        self.values: dict[str, list[float]] = {}

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        import torch

        step = int(trainer.global_step)
        if step not in self.at or (self.steps and self.steps[-1] == step):
            return
        with torch.no_grad():
            pred = np.concatenate([pl_module.predict(b)["keypoints"].cpu().double().numpy() for b in self.batches])
        metrics, _ = ev.keypoint_metrics(pred, self.subset.keypoints_true)
        self.steps.append(step)
        for key in ("unlab15_mm", "lab6_mm", "all21_mm"):
            self.values.setdefault(key, []).append(metrics[key])
        if trainer.logger is not None:
            trainer.logger.log_metrics({f"monitor/{k}": metrics[k] for k in self.values}, step=step)

    @property
    def curves(self) -> dict[str, tuple[list[int], list[float]]]:
        return {key: (self.steps, values) for key, values in self.values.items()}


def run_row(config: dict[str, Any], context) -> dict[str, float]:
    import torch
    from torch.utils.data import DataLoader

    from hands.models import load_hand_model
    from hands.papers.modelloss.batches import mixed_batches
    from hands.papers.modelloss.data import load_data
    from hands.papers.modelloss.depthset import point_clouds

    data = load_data(config["data"], context.hand_model, context.cache_dir, context.data_dir)
    test, him = data.test, data.him_test
    method = config["model"]["method"]
    batch_size = config["train"]["batch_size"]
    if method == "ground_truth":  # the labels themselves: no network
        pred_test, lengths, pred_him = test.keypoints, test.bone_lengths, him.keypoints
    else:
        from hands.models.skeleton import Skeleton
        from hands.models.sog import sog_from_hand_model
        from hands.papers.modelloss.module import ModelLossModule

        hand = load_hand_model(context.hand_model, "right", dtype=torch.float32)
        skeleton = Skeleton.from_hand_model(hand)
        sog = sog_from_hand_model(hand, skeleton)
        module = ModelLossModule(config, skeleton, sog)
        train = config["train"]
        stream = mixed_batches(
            data,
            config["data"],
            batch_size=batch_size,
            seed=context.seed,
            supervision=config["model"]["supervision"],
            n_image_gaussians=train["n_image_gaussians"],
            quadtree_threshold_mm=train["quadtree_threshold_mm"],
            augment=train["augment"],
        )
        loader = DataLoader(stream, batch_size=None)
        steps = config["train"]["steps"]
        monitor = LearningMonitor(test, batch_size, steps)
        trainer = context.trainer(max_steps=steps, log_every_n_steps=max(1, min(50, steps // 10)), callbacks=[monitor])
        trainer.fit(module, loader)
        for key, (at_steps, values) in monitor.curves.items():
            name = "learning_" + key.removesuffix("_mm")
            context.log_curve(name, at_steps, values, "training step", f"{key.removesuffix('_mm')} error (mm)")
        pred_test, lengths = _predict(module, test, batch_size)
        pred_him, _ = _predict(module, him, batch_size)
        if lengths is None:  # direct regression has no bone-length output: measure its keypoints
            lengths = ev.lengths_from_keypoints(pred_test)

    metrics, curve = ev.keypoint_metrics(pred_test, test.keypoints_true, config["eval"]["pcf_max_mm"])
    metrics.update(ev.bone_length_f1(lengths, test.subject))
    him_clouds = point_clouds(him)
    metrics["mdpc_median_mm"], metrics["mdpc_mean_mm"] = ev.mdpc(pred_him, him_clouds)
    metrics["label_mdpc_median_mm"], metrics["label_mdpc_mean_mm"] = ev.mdpc(him.keypoints, him_clouds)
    test_clouds = point_clouds(test)
    metrics["clean_mdpc_median_mm"], metrics["clean_mdpc_mean_mm"] = ev.mdpc(test.keypoints_true, test_clouds)

    context.log_curve("pcf_all21", curve["x"], curve["y"], "max joint error threshold (mm)", "frames (%)")
    picture = context.work_dir / "him_frames.png"
    ev.frames_figure(
        picture,
        him.depth,
        him.K,
        him_clouds,
        pred_him,
        him.keypoints,
        title=f"{context.row} (seed {context.seed}): HIM-like test frames — label (blue), prediction (green)",
    )
    context.log_image("him_frames.png", picture)
    return metrics
