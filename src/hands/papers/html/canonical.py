"""Data canonicalization of Section 7.2.2: shading removal, seamless stitching and hole filling.

For each hand, the palm-up and palm-down partial textures (:class:`.scans.Scans`) become one complete texture:

1. **Fill for filtering**: the unset texels of a capture (other side, holes, outside the atlas) are filled by
   push-pull (:func:`.atlas.push_pull`) so that the pyramid below sees no artificial edges; only the set texels
   are kept afterwards.
2. **Shading removal** (Fig. 7.4): a Laplacian pyramid with ``levels = 5`` levels (OpenCV ``pyrDown`` /
   ``pyrUp``); its deepest level, which holds the (almost) constant skin colour plus the smooth shading, is
   replaced by a constant skin colour, for the palm and the back captures separately: the mean colour of the
   capture's set texels in the well-lit area (the thesis's blue rectangles; here the middle of the palm, resp.
   of the back of the hand: hand part 0 with palm weight > 0.9, resp. < 0.1, see :func:`well_lit`). The
   texture is then rebuilt from the modified pyramid, which keeps the texture details of the finer levels.
3. **Stitching**: the two captures are blended with weights that cross-fade over the overlap band,
   ``w_palm = clip((palm_weight - (0.5 - overlap)) / (2 overlap), 0, 1)``, ``w_back = 1 - w_palm`` (times the
   set masks). ``palm_weight`` is interpolated from per-vertex values on the mesh, so the weights are
   continuous across UV chart boundaries on the 3D surface (a simple stand-in for the gradient-domain stitching
   of Prada et al., 2018, which also preserves continuity across the charts).
4. **Hole filling**: atlas texels set in neither capture are inpainted from their neighbours (push-pull
   within the atlas); texels outside the atlas are zero.

``shading_removal=False`` skips step 2 and does everything else the same.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from hands.papers.html.atlas import AtlasMaps, atlas_maps, push_pull
from hands.papers.html.scans import Scans, scan_params

__all__ = ["canonicalize", "remove_shading", "stitch", "well_lit"]


def well_lit(m: AtlasMaps, side: int) -> np.ndarray:
    """``(S, S)`` bool: the well-lit area of a capture (side 0 palm up, 1 palm down), the middle of that side."""
    core = m.palm_weight > 0.9 if side == 0 else m.palm_weight < 0.1
    return m.mask & core & (m.part == 0)


def remove_shading(filled: np.ndarray, colour: np.ndarray, levels: int = 5) -> np.ndarray:
    """Replace the deepest level of an image's Laplacian pyramid by a constant colour (Fig. 7.4).

    Args:
        filled: ``(S, S, 3)`` image without holes (float).
        colour: ``(3,)`` the constant skin colour for the deepest level.
        levels: pyramid levels (the thesis: 5): ``levels - 1`` detail levels and the deepest (Gaussian) level.

    Returns:
        ``(S, S, 3)`` float64, the image rebuilt from the detail levels on the constant colour.
    """
    import cv2

    if levels < 2:
        raise ValueError(f"levels: expected >= 2, got {levels}")
    g = [np.asarray(filled, dtype=np.float32)]
    for _ in range(levels - 1):
        g.append(cv2.pyrDown(g[-1]))
    details = [g[i] - cv2.pyrUp(g[i + 1], dstsize=g[i].shape[1::-1]) for i in range(levels - 1)]
    out = np.broadcast_to(np.asarray(colour, dtype=np.float32), g[-1].shape).copy()
    for i in reversed(range(levels - 1)):
        out = cv2.pyrUp(out, dstsize=g[i].shape[1::-1]) + details[i]
    return out.astype(np.float64)


def stitch(
    m: AtlasMaps, palm: np.ndarray, back: np.ndarray, valid_palm: np.ndarray, valid_back: np.ndarray, overlap: float
) -> np.ndarray:
    """Blend a palm-up and a palm-down texture over the overlap band and fill the holes (module docstring).

    Args:
        m: the atlas maps.
        palm, back: ``(..., S, S, 3)`` textures of the two captures.
        valid_palm, valid_back: ``(..., S, S)`` bool, their set texels.
        overlap: half width of the overlap band in palm weight.

    Returns:
        ``(..., S, S, 3)`` float32 complete textures in [0, 1] (zeros outside the atlas).
    """
    wp = np.clip((m.palm_weight - (0.5 - overlap)) / max(2.0 * overlap, 1e-6), 0.0, 1.0)
    a = wp * valid_palm
    b = (1.0 - wp) * valid_back
    wsum = a + b
    only = (wsum == 0) & (valid_palm | valid_back)  # set in a capture whose weight is 0 here: use it
    a, b = np.where(only, valid_palm, a), np.where(only, valid_back, b)
    wsum = a + b
    blend = (a[..., None] * palm + b[..., None] * back) / np.maximum(wsum, 1e-12)[..., None]
    full = push_pull(blend, (wsum > 0) & m.mask)
    return (np.clip(full, 0.0, 1.0) * m.mask[..., None]).astype(np.float32)


def canonicalize(
    scans: Scans, config: Mapping[str, Any] | None = None, shading_removal: bool = True, levels: int = 5
) -> np.ndarray:
    """Complete textures of every hand of the scans (Section 7.2.2; module docstring).

    Args:
        scans: the partial captures.
        config: the scans' config (its ``overlap`` is the stitching band, :data:`.scans.SCANS_DEFAULTS`).
        shading_removal: replace the deepest pyramid level by the well-lit skin colour (step 2).
        levels: Laplacian pyramid levels.

    Returns:
        ``(2N, S, S, 3)`` float32 textures in [0, 1], zeros outside the atlas; texture ``2 i + h`` is subject
        ``i``'s hand ``h`` (0 left, mirrored into the right UV space; 1 right).
    """
    S = scans.S
    m = atlas_maps(S)
    overlap = scan_params(config)["overlap"]
    cap = scans.captures.reshape(-1, 2, S, S, 3)
    val = scans.valid.reshape(-1, 2, S, S)
    out = cap.astype(np.float64)
    if shading_removal:
        filled = push_pull(cap, val)
        for j in range(cap.shape[0]):
            for side in range(2):
                lit = val[j, side] & well_lit(m, side)
                if not lit.any():
                    lit = val[j, side]
                colour = cap[j, side][lit].mean(axis=0) if lit.any() else np.zeros(3)
                out[j, side] = remove_shading(filled[j, side], colour, levels)
    return stitch(m, out[:, 0], out[:, 1], val[:, 0], val[:, 1], overlap)
