"""Chapter-6 figures (matplotlib, Agg), each written to a PNG path: MMD bars, Fig. 6.5 sample overlays, Fig. 6.6 views.

* :func:`mmd_bars`: MMD^2 per method, one panel per alignment (Global, RRR, RR), published values beside
  (Tables 6.2 / 6.3 as bars, in the style of :func:`hands.harness.plots.bars_figure`).
* :func:`sample_overlay`: Fig. 6.5 / A.4 — ``n`` (30) pose samples as semi-transparent skeletons, translated so
  that their right-hand root sits on the mode's, the mode opaque; in the camera view (projected with ``K`` over
  the crop) and in a novel view (the scene turned about the vertical axis through the mode's centre, framed on
  the skeletons).
* :func:`view_selection_figure`: Fig. 6.6 — the best / worst mono view and the best / worst stereo pair of one
  group from :func:`hands.papers.handflow.viewselect.view_selection`, their crops titled with ambiguity and error.

Colours: right hand red, left hand blue (hand axis ``(right, left)``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hands.models.keypoints import BONES

__all__ = ["HAND_COLOURS", "mmd_bars", "sample_overlay", "view_selection_figure", "skeleton_segments"]

HAND_COLOURS = ("#d62728", "#1f77b4")  # right, left
_ALIGN_LABELS = {"mmd2_global": "Global", "mmd2_rrr": "RRR", "mmd2_rr": "RR"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)
    return path


def skeleton_segments(points2d: np.ndarray) -> np.ndarray:
    """Bone segments of one hand's 21 keypoints: ``(21, 2)`` -> ``(20, 2, 2)`` (``BONES`` of the 21 order)."""
    b = np.asarray(BONES)
    return np.stack([points2d[b[:, 0]], points2d[b[:, 1]]], axis=1)


def mmd_bars(
    path: str | Path,
    scores: dict[str, dict[str, Any]],
    published: dict[str, dict[str, Any]] | None = None,
    keys: tuple[str, ...] = ("mmd2_global", "mmd2_rrr", "mmd2_rr"),
    title: str = "MMD per method and alignment (lower is better)",
) -> Path:
    """MMD bars: one panel per alignment, one bar per method (reproduced), published beside it if given.

    Args:
        path: PNG to write.
        scores: method name -> dict with ``keys`` (e.g. :func:`~.evaluate.score_distribution`'s output);
            missing / ``None`` values are drawn as empty bars.
        published: method name -> ``{key: value}`` of the thesis's table (same keys), optional.
        keys: the columns to draw.
        title: figure title.

    Returns:
        ``path``.
    """
    if not scores:
        raise ValueError("scores: expected at least one method")
    plt = _pyplot()
    methods = list(scores)
    xs = np.arange(len(methods))
    width = max(4.0, 0.6 * len(methods) + 1.5)
    fig, axes = plt.subplots(1, len(keys), figsize=(width * len(keys) / 1.6, 3.8), squeeze=False)
    for ax, key in zip(axes[0], keys, strict=True):
        vals = [scores[m].get(key) for m in methods]
        shift = 0.2 if published else 0.0
        ax.bar(xs - shift, [np.nan if v is None else v for v in vals], 0.4, color="#3572a5", label="reproduced")
        if published:
            pubs = [published.get(m, {}).get(key) for m in methods]
            ax.bar(xs + shift, [np.nan if p is None else p for p in pubs], 0.4, color="#bbbbbb", label="published")
        ax.set_xticks(xs)
        ax.set_xticklabels(methods, rotation=35, ha="right", fontsize=8)
        ax.set_title(_ALIGN_LABELS.get(key, key), fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("MMD$^2$ (mean over kernels 1-100 mm)", fontsize=8)
    if published:
        axes[0][0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``(..., 3)`` camera frame -> ``(..., 2)`` pixels (depth clipped at 1 mm; :func:`hands.models.camera.project`)."""
    from hands.models.camera import project

    return project(np.concatenate([points[..., :2], np.maximum(points[..., 2:3], 1e-3)], axis=-1), K)


def _rotate_y(points: np.ndarray, centre: np.ndarray, degrees: float) -> np.ndarray:
    a = np.deg2rad(degrees)
    r = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    return (points - centre) @ r.T + centre


def _draw_skeletons(ax, poses2d: np.ndarray, alpha: float, lw: float) -> None:
    """``poses2d (P, 2, 21, 2)``: all skeletons of both hands as two LineCollections."""
    from matplotlib.collections import LineCollection

    for h in range(2):
        segs = np.concatenate([skeleton_segments(p[h]) for p in poses2d], axis=0)
        ax.add_collection(LineCollection(segs, colors=HAND_COLOURS[h], alpha=alpha, linewidths=lw))


def sample_overlay(
    path: str | Path,
    samples: Any,
    mode: Any,
    K: Any,
    rgb: Any = None,
    n: int = 30,
    novel_degrees: float = 90.0,
    title: str | None = None,
) -> Path:
    """Fig. 6.5-style overlay of ``n`` samples (semi-transparent) and the mode (opaque), camera and novel view.

    Every sample is translated so that its right-hand root (joint 0 of hand 0) coincides with the mode's ("aligned
    to the root joint of one hand"). The novel view turns the aligned skeletons by ``novel_degrees`` about the
    camera's vertical (y) axis through the mode's mean joint and projects them with the same ``K``.

    Args:
        path: PNG to write.
        samples: ``(S, 2, 21, 3)`` metres, camera frame (the first ``n`` are drawn).
        mode: ``(2, 21, 3)`` metres, camera frame.
        K: ``(3, 3)`` intrinsics of the crop (pixels).
        rgb: optional ``(H, W, 3)`` uint8 crop shown under the camera view.
        n: samples drawn.
        novel_degrees: rotation of the novel view.
        title: optional figure title.

    Returns:
        ``path``.
    """
    x = np.asarray(samples, dtype=np.float64)
    m = np.asarray(mode, dtype=np.float64)
    k = np.asarray(K, dtype=np.float64)
    if x.ndim != 4 or x.shape[1:] != (2, 21, 3) or m.shape != (2, 21, 3) or k.shape != (3, 3):
        raise ValueError(f"samples (S, 2, 21, 3), mode (2, 21, 3), K (3, 3): got {x.shape}, {m.shape}, {k.shape}")
    x = x[:n] - x[:n, :1, :1] + m[:1, :1]  # right roots on the mode's
    centre = m.reshape(-1, 3).mean(axis=0)
    if rgb is not None:
        img = np.asarray(rgb)
        h, w = img.shape[:2]
    else:
        img, (w, h) = None, (int(round(2 * k[0, 2] + 1)), int(round(2 * k[1, 2] + 1)))
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(7.0, 3.6))
    for ax, deg, name in (
        (axes[0], 0.0, "camera view"),
        (axes[1], novel_degrees, f"novel view ({novel_degrees:g} deg)"),
    ):
        xs, ms = (x, m) if deg == 0 else (_rotate_y(x, centre, deg), _rotate_y(m, centre, deg))
        if img is not None and deg == 0:
            ax.imshow(img, interpolation="nearest")
        _draw_skeletons(ax, _project(xs, k), alpha=0.15, lw=0.8)
        _draw_skeletons(ax, _project(ms, k)[None], alpha=1.0, lw=1.8)
        if deg == 0:
            ax.set_xlim(-0.5, w - 0.5)
            ax.set_ylim(h - 0.5, -0.5)
        else:  # the novel view is framed on the skeletons
            uv = _project(xs, k).reshape(-1, 2)
            lo, hi = uv.min(axis=0), uv.max(axis=0)
            half = 0.55 * max(float((hi - lo).max()), 1.0)
            mid = 0.5 * (lo + hi)
            ax.set_xlim(mid[0] - half, mid[0] + half)
            ax.set_ylim(mid[1] + half, mid[1] - half)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(name, fontsize=9)
    fig.suptitle(title or f"{len(x)} samples (transparent) and the mode (opaque); right red, left blue", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def view_selection_figure(
    path: str | Path, crops: Any, selection: dict[str, Any], group: int = 0, title: str | None = None
) -> Path:
    """Fig. 6.6: the best / worst mono view and the best / worst stereo pair of one group, as their crops.

    Args:
        path: PNG to write.
        crops: ``(V, H, W, 3)`` uint8, the group's (e.g. one frame's) crop of every view, view order of
            ``selection``.
        selection: the output of :func:`hands.papers.handflow.viewselect.view_selection`.
        group: which group's choice to show.
        title: optional figure title.

    Returns:
        ``path``.
    """
    c = np.asarray(crops)
    per = selection["per_group"]
    if c.ndim != 4 or c.shape[0] != per["mono_ambiguity_mm"].shape[1]:
        raise ValueError(f"crops: expected (V, H, W, 3) with V = {per['mono_ambiguity_mm'].shape[1]}, got {c.shape}")
    amb, err = per["mono_ambiguity_mm"][group], per["mono_error_mm"][group]
    panels = [
        ("Best Mono", int(per["mono_best"][group]), amb, err),
        ("Worst Mono", int(per["mono_worst"][group]), amb, err),
    ]
    if "stereo_best" in per:
        for label, key in (("Best Stereo", "stereo_best"), ("Worst Stereo", "stereo_worst")):
            pair = per[key][group]
            p_idx = int(np.flatnonzero((per["pairs"] == pair).all(axis=1))[0])
            s_amb, s_err = per["stereo_ambiguity_mm"][group, p_idx], per["stereo_error_mm"][group, p_idx]
            for j, view in enumerate(pair):
                panels.append((f"{label} ({'ab'[j]})", int(view), {int(view): s_amb}, {int(view): s_err}))
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(1.9 * len(panels), 2.4), squeeze=False)
    for ax, (label, view, a, e) in zip(axes[0], panels, strict=True):
        ax.imshow(c[view], interpolation="nearest")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"{label}\nview {view}\nstd {a[view]:.1f} / err {e[view]:.1f} mm", fontsize=7)
    fig.suptitle(title or "View selection by predicted ambiguity (std), error = MPJPE", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.9))
    return _save(fig, path)
