"""Figures of the chapter-5 data: Fig. 5.6 (left/right box overlap of the test sets) and a preview strip.

Boxes here are the tight boxes of the 21 projected keypoints of each hand (``keypoints2d``), as an
annotation-based box would be (:func:`hands.data.motion.hand_boxes`); the motion module's own measurement
(:func:`hands.data.motion.left_right_iou`) boxes the projected meshes, which gives slightly larger IoUs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hands.papers.rgb2hands.frames import FIT_KP, TwoHandFrames

__all__ = ["frame_ious", "heatmaps", "iou_figure", "preview_figure"]


def frame_ious(frames: TwoHandFrames) -> np.ndarray:
    """``(N,)`` IoU of the left and right hands' keypoint boxes per frame, in [0, 1].

    Missing (NaN) keypoints are left out of the boxes; a frame where a hand has no keypoint at all gets NaN.
    """
    from hands.data.motion import box_iou

    kp = np.asarray(frames.keypoints2d, dtype=np.float64)  # (N, 2, 21, 2)
    ok = np.isfinite(kp).all(axis=-1).any(axis=-1).all(axis=-1)  # (N,)
    big = np.where(np.isfinite(kp), kp, np.inf)
    small = np.where(np.isfinite(kp), kp, -np.inf)
    boxes = np.concatenate([big.min(axis=2), small.max(axis=2)], axis=-1)  # (N, 2, 4)
    boxes = np.where(ok[:, None, None], boxes, 0.0)
    return np.where(ok, box_iou(boxes[:, 0], boxes[:, 1]), np.nan)


def heatmaps(frames: TwoHandFrames, index: int) -> np.ndarray:
    """The 12 ground-truth heatmaps of frame ``index``: ``(12, H, W)`` float32 in [0, 1] (left FIT_KP, right).

    ``exp(-d^2 / (2 sigma^2))`` around each keypoint (also when occluded), ``sigma = heat_sigma`` of its hand.
    """
    h, w = frames.size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    kp = frames.keypoints2d[index][:, list(FIT_KP)]  # (2, 6, 2)
    sig = np.maximum(frames.heat_sigma[index].astype(np.float64), 0.5)[:, None, None, None]
    d2 = (xx - kp[..., 0, None, None]) ** 2 + (yy - kp[..., 1, None, None]) ** 2
    return np.exp(-d2 / (2.0 * sig**2)).reshape(-1, h, w).astype(np.float32)


_LABELS = {"test_tzionas": "TZIONAS-like", "test_rgb2hands": "RGB2HANDS-like"}


def iou_figure(path: str | Path, sets: dict[str, TwoHandFrames]) -> dict[str, float]:
    """Fig. 5.6: percentage of frames whose left/right box IoU exceeds each threshold, one curve per set.

    Args:
        path: the PNG to write.
        sets: ``{label: frames}`` in legend order, e.g. ``{"TZIONAS-like": ..., "RGB2HANDS-like": ...}``
            (the keys ``test_tzionas`` / ``test_rgb2hands`` of :func:`~.synthetic.make_sets` are shown with
            those labels). Only the annotated frames count, as in the thesis.

    Returns:
        ``{"<label> median": ..., "<label> >0.2": ...}``: each set's median IoU and fraction of frames above 0.2.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hands.data.motion import iou_exceedance

    thresholds = np.linspace(0.0, 1.0, 101)
    fig, ax = plt.subplots(figsize=(4.5, 3.2), dpi=120)
    stats: dict[str, float] = {}
    for k, (name, frames) in enumerate(sets.items()):
        label = _LABELS.get(name, name)
        ann = np.asarray(frames.annotated, dtype=bool)
        ious = frame_ious(frames.subset(ann) if ann.any() else frames)
        ious = ious[np.isfinite(ious)]
        if ious.size == 0:
            continue
        ax.plot(thresholds, 100.0 * iou_exceedance(ious, thresholds), ("-", "--", ":", "-.")[k % 4], label=label)
        stats[f"{label} median"] = float(np.median(ious))
        stats[f"{label} >0.2"] = float(np.mean(ious > 0.2))
    ax.set_xlabel("IoU threshold (left/right hand boxes)")
    ax.set_ylabel("frames with IoU > threshold (%)")
    ax.set_xlim(0, 1)
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return stats


def preview_figure(path: str | Path, frames: TwoHandFrames, n: int = 6) -> None:
    """A strip of ``n`` frames (evenly spaced): rgb, seg, dense, intra, inter, heatmap sum, label mask.

    intra / inter are shown on a diverging scale (-1..1), background grey; the heatmap sum over the 12 channels
    is clipped to 1.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx = np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int)
    cols = ("rgb", "seg", "dense", "intra", "inter", "heatmaps", "label_mask")
    fig, axes = plt.subplots(len(idx), len(cols), figsize=(1.6 * len(cols), 1.6 * len(idx)), dpi=100, squeeze=False)
    seg_colours = np.array([[0.0, 0.0, 0.0], [0.2, 0.4, 1.0], [1.0, 0.3, 0.2]])
    for r, i in enumerate(idx):
        fg = frames.seg[i] > 0
        images = {
            "rgb": frames.rgb[i],
            "seg": seg_colours[frames.seg[i]],
            "dense": np.clip(frames.dense[i], 0, 1),
            "heatmaps": np.clip(heatmaps(frames, i).sum(axis=0), 0, 1),
            "label_mask": frames.label_mask[i],
        }
        for c, name in enumerate(cols):
            ax = axes[r, c]
            if name in ("intra", "inter"):
                img = np.ma.masked_where(~fg, frames.__dict__[name][i])
                ax.set_facecolor("0.6")
                ax.imshow(img, cmap="coolwarm", vmin=-1, vmax=1, interpolation="nearest")
            elif name in ("heatmaps", "label_mask"):
                ax.imshow(images[name], cmap="gray", vmin=0, vmax=1, interpolation="nearest")
            else:
                ax.imshow(images[name], interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(name, fontsize=8)
        axes[r, 0].set_ylabel(f"seq {int(frames.sequence[i])} fr {int(frames.frame[i])}", fontsize=7)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
