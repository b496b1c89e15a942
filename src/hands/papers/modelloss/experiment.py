"""``run_row`` of the chapter-4 paper: data -> Lightning training -> evaluation -> metrics, curves, pictures.

One call trains one row (a configuration of :data:`hands.papers.modelloss.config.DEFAULTS`) for one seed and returns
every metric the chapter defines, so a row shared by Tables 4.1, 4.2 and 4.3 is trained once:

* keypoint errors on the NYU-like test set over Unlab-15 / Lab-6 / All-21 / Match-11 (Tables 4.1, 4.3),
* k-means (k=2) F1 of the predicted bone-length vectors of the two test subjects (Table 4.2),
* MDPC of the predictions, of the biased labels and of the clean labels on HIM-like / NYU-like test data (4.3.4),
* the All-21 percentage-of-correct-frames curve (Fig. 4.5, 4.8) and a picture of HIM-like test frames (Fig. 4.6).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hands.papers.modelloss import evaluate as ev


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
        trainer = context.trainer(max_steps=steps, log_every_n_steps=max(1, min(50, steps // 10)))
        trainer.fit(module, loader)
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
