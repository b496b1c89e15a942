"""The qualitative strip of Table 5.2 (Fig. 5.4 / 5.14 style): input, segmentation, dense matching, fitted hands."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["overlay_hands", "qualitative_figure"]

SEG_COLOURS = np.array([[0, 0, 0], [40, 110, 255], [255, 60, 40]], dtype=np.float32) / 255.0  # bg, left, right


def overlay_hands(
    rgb: np.ndarray, vertices: np.ndarray, faces: tuple[np.ndarray, np.ndarray], K: np.ndarray
) -> np.ndarray:
    """``(H, W, 3)`` float image in [0, 1]: ``rgb`` with both posed hands ``(2, V, 3)`` drawn (left blue, right red)."""
    from hands.render.raycast import render_buffers

    h, w = rgb.shape[:2]
    buf = render_buffers([(vertices[0], faces[0]), (vertices[1], faces[1])], K, w, h)
    out = rgb.astype(np.float32) / 255.0
    for hand in (0, 1):
        m = buf.mesh_id == hand
        out[m] = 0.4 * out[m] + 0.6 * SEG_COLOURS[hand + 1]
    return out


def qualitative_figure(
    path: str | Path, frames: Any, net_out: Any, fit: Any, model: Any, title: str, n: int = 4
) -> None:
    """Save a ``4 x n`` picture of ``n`` evenly spaced annotated frames: input, predicted segmentation, predicted
    dense matching (features as RGB on the predicted hand pixels), the fitted hands over the input.

    Args:
        path: PNG to write.
        frames: the :class:`hands.papers.rgb2hands.frames.TwoHandFrames` shown.
        net_out: what the fitter saw (``seg_prob (N, 3, H, W)``, ``dense (N, 3, H, W)``).
        fit: the fit (``betas, pose, global_orient, transl`` per frame).
        model: the :class:`hands.models.two_hands.TwoHandModel` it was fitted with.
        title: figure title.
        n: number of frames.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    ann = np.flatnonzero(frames.annotated)
    pick = ann[np.unique(np.linspace(0, len(ann) - 1, min(n, len(ann))).round().astype(int))]
    dt = model.right.v_template.dtype

    def t(a: Any) -> torch.Tensor:
        return torch.as_tensor(np.asarray(a)[pick], dtype=dt)

    with torch.no_grad():
        posed = model(betas=t(fit.betas), pose=t(fit.pose), global_orient=t(fit.global_orient), transl=t(fit.transl))
    verts = posed.vertices.double().numpy()
    faces = (model.left.faces.numpy(), model.right.faces.numpy())
    fig, axes = plt.subplots(4, len(pick), figsize=(2.2 * len(pick), 9.0), squeeze=False)
    rows = ("input", "segmentation", "dense matching", "fitted hands")
    for j, i in enumerate(pick):
        seg = np.asarray(net_out.seg_prob[i]).argmax(0)
        dense = np.clip(np.moveaxis(np.asarray(net_out.dense[i]), 0, -1), 0.0, 1.0) * (seg > 0)[..., None]
        panels = (
            frames.rgb[i],
            SEG_COLOURS[seg],
            dense,
            overlay_hands(frames.rgb[i], verts[j], faces, frames.K[i]),
        )
        for r, img in enumerate(panels):
            ax = axes[r, j]
            ax.imshow(img, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if j == 0:
                ax.set_ylabel(rows[r])
        axes[0, j].set_title(f"frame {int(frames.frame[i])} (seq. {int(frames.sequence[i])})", fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
