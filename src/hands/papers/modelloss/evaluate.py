"""Chapter-4 evaluation: per-joint errors over the keypoint subsets, bone-length k-means F1, MDPC, PCF curves, and
the Fig. 4.6-style picture of test frames. Plain numpy on predictions; no torch.

Keypoint subsets (project order: wrist, thumb, index, middle, ring, pinky, base..tip; see :mod:`hands.data.nyu`):

* **Lab-6**: wrist + 5 fingertips, the keypoints with labels during training (Figure 4.4, right).
* **Unlab-15**: the other 15 (MCP/PIP/DIP of the fingers, CMC/MCP/IP of the thumb).
* **All-21**: all of them.
* **Match-11** (Table 4.3): the 11 of the 14 commonly evaluated NYU keypoints that correspond to joints of the
  volumetric model — the 14 minus the three palm points (two wrist-side surface points and the palm centre), i.e.
  the 5 fingertips, the 5 finger bases and the thumb's middle joint (``hands.models.keypoints.MATCH_11``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hands.metrics import bone_lengths, joint_errors_mm, kmeans_subject_f1, mdpc_mm, median_mean, pcf_curve
from hands.models.keypoints import ALL_21, LAB_6, MATCH_11, UNLAB_15

SUBSETS = {"unlab15_mm": UNLAB_15, "lab6_mm": LAB_6, "all21_mm": ALL_21, "match11_mm": MATCH_11}


def keypoint_metrics(pred: np.ndarray, true: np.ndarray, pcf_max_mm: float = 80.0) -> tuple[dict[str, float], dict]:
    """Mean per-joint errors (mm) over the subsets and the All-21 percentage-of-correct-frames curve.

    Args:
        pred, true: ``(N, 21, 3)`` metres, camera frame.
        pcf_max_mm: the curve runs over thresholds 0..pcf_max_mm (101 points).

    Returns:
        ``({"unlab15_mm", "lab6_mm", "all21_mm", "match11_mm", "pcf_auc"}, curve dict with x (mm) and y (%))``.
    """
    errors = joint_errors_mm(pred, true)  # (N, 21)
    metrics = {key: float(errors[:, list(idx)].mean()) for key, idx in SUBSETS.items()}
    thresholds = np.linspace(0.0, pcf_max_mm, 101)
    curve = pcf_curve(errors, thresholds)
    metrics["pcf_auc"] = float(np.trapezoid(curve, thresholds) / pcf_max_mm)
    return metrics, {"x": thresholds.tolist(), "y": (100.0 * curve).tolist()}


def bone_length_f1(lengths: np.ndarray, subject: np.ndarray) -> dict[str, float]:
    """Table 4.2: k-means (k=2) of the 20-d bone-length vectors of the two test subjects; F1 per subject.

    Args:
        lengths: ``(N, 20)`` metres (predicted, or true for the Ground Truth row).
        subject: ``(N,)`` ids of the two test subjects; the smaller id is S1.

    Returns:
        ``{"f1_s1", "f1_s2"}``; NaN (not logged, so a table asking for it shows the row as failed) unless exactly
        two subjects are present.
    """
    ids = sorted(np.unique(subject).tolist())
    if len(ids) != 2:  # e.g. a small slice of the real NYU test set holds one subject only
        return {"f1_s1": float("nan"), "f1_s2": float("nan")}
    f1 = kmeans_subject_f1(np.asarray(lengths, dtype=np.float64), np.asarray(subject), seed=0)
    return {"f1_s1": float(f1[ids[0]]), "f1_s2": float(f1[ids[1]])}


def lengths_from_keypoints(keypoints: np.ndarray) -> np.ndarray:
    """``(N, 21, 3)`` -> ``(N, 20)`` bone lengths (for methods without a bone-length output)."""
    return bone_lengths(keypoints)


def mdpc(keypoints: np.ndarray, clouds: list[np.ndarray]) -> tuple[float, float]:
    """(median, mean) minimum distance in mm from every keypoint of every frame to that frame's point cloud."""
    return median_mean(mdpc_mm(keypoints, clouds))


def frames_figure(
    path: Path,
    depth: np.ndarray,
    K: np.ndarray,
    clouds: list[np.ndarray],
    pred: np.ndarray,
    label: np.ndarray,
    title: str,
    n: int = 4,
) -> Path:
    """Fig. 4.6 style: for a few frames, the depth crop with projected prediction and label, and a side view.

    Args:
        depth: ``(N, H, W)`` normalised depth crops; ``K`` ``(N, 3, 3)`` their intrinsics.
        clouds: observed point clouds (metres); ``pred``, ``label``: ``(N, 21, 3)`` metres.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hands.models.camera import project
    from hands.models.keypoints import BONES

    n = min(n, len(depth))
    fig, axes = plt.subplots(2, n, figsize=(3.0 * n, 6.0), squeeze=False)
    for i in range(n):
        ax = axes[0][i]
        ax.imshow(depth[i], cmap="gray")
        for kp, colour, name in ((label[i], "tab:blue", "label"), (pred[i], "tab:green", "prediction")):
            uv = np.asarray(project(kp, K[i]))
            for a, b in BONES:
                ax.plot(uv[[a, b], 0], uv[[a, b], 1], color=colour, lw=1.2)
            ax.scatter(uv[:, 0], uv[:, 1], s=6, color=colour, label=name)
        ax.set_axis_off()
        side = axes[1][i]  # side view: depth (z) against image-down (y)
        cloud = clouds[i]
        if len(cloud):
            keep = cloud[:: max(1, len(cloud) // 1500)]
            side.scatter(keep[:, 2] * 1000, -keep[:, 1] * 1000, s=1, color="0.7")
        for kp, colour in ((label[i], "tab:blue"), (pred[i], "tab:green")):
            for a, b in BONES:
                side.plot(kp[[a, b], 2] * 1000, -kp[[a, b], 1] * 1000, color=colour, lw=1.2)
        side.set_xlabel("depth z (mm)")
        side.set_aspect("equal", adjustable="datalim")
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
