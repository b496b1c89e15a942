"""The texture convention of chapter 7: the right hand's UV atlas as an ``(S, S)`` texel grid.

A texture is an ``(S, S, 3)`` float32 RGB image in [0, 1] in the UV atlas of the built-in right hand
(``uv_coords (T, 2)`` in [0, 1], ``uv_faces (F, 3)`` one UV triangle per mesh face, see
:mod:`hands.models.builtin`). The left hand is the mirrored right one with the same UV atlas, so a left hand's
texture is used as is in the right hand's UV space ("left mirrored into right").

Texel grid (the v flip): texel ``(row, col)`` has its centre at

    ``u = (col + 0.5) / S``,  ``v = 1 - (row + 0.5) / S``

so row 0 is the top of the image, ``v = 1``, and the last row is ``v = 0`` (the convention of
:func:`hands.render.differentiable.texture_sample_torch`, ``grid_sample`` with ``align_corners=False``).
Continuous texel coordinates are ``(x, y) = (col, row)`` with texel centres at integers:
``x = u S - 0.5``, ``y = (1 - v) S - 0.5`` (:func:`uv_to_texel`, :func:`texel_to_uv`).

A texel belongs to the atlas (:func:`atlas_mask`) when its centre lies inside (or on the edge of) some UV
triangle; :func:`texel_faces` gives that triangle and the centre's barycentrics (the lowest face index wins
where UV triangles overlap). :func:`atlas_maps` adds per-texel attributes interpolated from the mesh: the
palm/back indicator (from the built-in hand's per-vertex ``palm_side`` of
:class:`hands.papers.rgb2hands.synthetic.HandAssets`), the UV chart id, the hand part, nails, creases, and
the rest-pose position and normal. Everything is cached per ``S``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = [
    "AtlasMaps",
    "atlas_maps",
    "atlas_mask",
    "push_pull",
    "rasterize_uv",
    "texel_faces",
    "texel_to_uv",
    "uv_to_texel",
]

# Barycentric tolerance at triangle edges: texel centres on a shared edge are not lost to rounding.
_EDGE_EPS = 1e-9


def _check_size(S: int) -> int:
    if isinstance(S, bool) or not isinstance(S, int | np.integer) or int(S) < 2:
        raise ValueError(f"texture_px: expected an integer >= 2, got {S!r}")
    return int(S)


def uv_to_texel(uv: np.ndarray, S: int) -> np.ndarray:
    """UV coordinates -> continuous texel coordinates ``(x, y) = (col, row)`` (module docstring: v flip).

    Args:
        uv: ``(..., 2)`` UV coordinates, ``u`` rightwards, ``v`` upwards, [0, 1] on the atlas.
        S: texture size in texels.

    Returns:
        ``(..., 2)`` float64 ``(x, y)`` with texel centres at integers: ``x = u S - 0.5``, ``y = (1 - v) S - 0.5``.
    """
    S = _check_size(S)
    uv = np.asarray(uv, dtype=np.float64)
    if uv.shape[-1:] != (2,):
        raise ValueError(f"uv: expected shape (..., 2), got {uv.shape}")
    return np.stack([uv[..., 0] * S - 0.5, (1.0 - uv[..., 1]) * S - 0.5], axis=-1)


def texel_to_uv(xy: np.ndarray, S: int) -> np.ndarray:
    """Continuous texel coordinates ``(x, y) = (col, row)`` -> UV (the inverse of :func:`uv_to_texel`).

    Args:
        xy: ``(..., 2)`` texel coordinates (texel centres at integers).
        S: texture size in texels.

    Returns:
        ``(..., 2)`` float64 ``(u, v)``: ``u = (x + 0.5) / S``, ``v = 1 - (y + 0.5) / S``.
    """
    S = _check_size(S)
    xy = np.asarray(xy, dtype=np.float64)
    if xy.shape[-1:] != (2,):
        raise ValueError(f"xy: expected shape (..., 2), got {xy.shape}")
    return np.stack([(xy[..., 0] + 0.5) / S, 1.0 - (xy[..., 1] + 0.5) / S], axis=-1)


def rasterize_uv(uv_coords: np.ndarray, uv_faces: np.ndarray, S: int) -> tuple[np.ndarray, np.ndarray]:
    """Rasterise UV triangles in texture space: the triangle and barycentrics of every texel centre.

    Vectorised: each triangle's bounding box gives candidate texels (``np.repeat``), barycentrics come from
    edge functions, a centre is inside when all three are ``>= -1e-9``; the lowest face index wins overlaps.

    Args:
        uv_coords: ``(T, 2)`` UV coordinates in [0, 1].
        uv_faces: ``(F, 3)`` int indices into ``uv_coords``.
        S: texture size in texels.

    Returns:
        ``face (S, S)`` int64 (``-1`` outside every triangle) and ``bary (S, S, 3)`` float64 (zeros outside),
        weights of the triangle's corners ``uv_faces[face]`` in that order.
    """
    S = _check_size(S)
    uv_coords = np.asarray(uv_coords, dtype=np.float64)
    uv_faces = np.asarray(uv_faces, dtype=np.int64)
    if uv_coords.ndim != 2 or uv_coords.shape[1] != 2:
        raise ValueError(f"uv_coords: expected shape (T, 2), got {uv_coords.shape}")
    if uv_faces.ndim != 2 or uv_faces.shape[1] != 3:
        raise ValueError(f"uv_faces: expected shape (F, 3), got {uv_faces.shape}")
    if uv_faces.size and (uv_faces.min() < 0 or uv_faces.max() >= len(uv_coords)):
        raise ValueError(f"uv_faces: index out of range [0, {len(uv_coords)})")
    p = uv_to_texel(uv_coords, S)[uv_faces]  # (F, 3, 2) texel coordinates of the corners
    area2 = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 2, 0] - p[:, 0, 0]) * (
        p[:, 1, 1] - p[:, 0, 1]
    )
    lo = np.clip(np.ceil(p.min(axis=1) - 1e-9), 0, S - 1).astype(np.int64)  # (F, 2)
    hi = np.clip(np.floor(p.max(axis=1) + 1e-9), 0, S - 1).astype(np.int64)
    nx = np.where(np.abs(area2) > 1e-12, hi[:, 0] - lo[:, 0] + 1, 0).clip(0)
    ny = np.where(np.abs(area2) > 1e-12, hi[:, 1] - lo[:, 1] + 1, 0).clip(0)
    counts = nx * ny
    fid = np.repeat(np.arange(len(p)), counts)
    start = np.repeat(np.cumsum(counts) - counts, counts)
    local = np.arange(fid.size) - start
    x = lo[fid, 0] + local % nx[fid]
    y = lo[fid, 1] + local // nx[fid]
    a, b, c = p[fid, 0], p[fid, 1], p[fid, 2]

    def edge(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:  # twice the signed area of (q0, q1, texel)
        return (q1[:, 0] - q0[:, 0]) * (y - q0[:, 1]) - (x - q0[:, 0]) * (q1[:, 1] - q0[:, 1])

    w = np.stack([edge(b, c), edge(c, a), edge(a, b)], axis=-1) / area2[fid, None]
    inside = (w >= -_EDGE_EPS).all(axis=1)
    fid, x, y, w = fid[inside], x[inside], y[inside], w[inside]
    pix = y * S + x
    _, first = np.unique(pix, return_index=True)  # pairs are in face order: the first is the lowest face
    face = np.full(S * S, -1, dtype=np.int64)
    bary = np.zeros((S * S, 3), dtype=np.float64)
    face[pix[first]] = fid[first]
    bary[pix[first]] = np.clip(w[first], 0.0, None) / np.clip(w[first], 0.0, None).sum(axis=1, keepdims=True)
    return face.reshape(S, S), bary.reshape(S, S, 3)


@dataclass(frozen=True)
class AtlasMaps:
    """Per-texel maps of the built-in right hand's UV atlas at ``S x S`` texels (read-only arrays).

    Attributes:
        S: texture size in texels.
        mask: ``(S, S)`` bool, texel centre inside some UV triangle (:func:`atlas_mask`).
        face: ``(S, S)`` int64 mesh face id (``-1`` outside the atlas).
        bary: ``(S, S, 3)`` float64 barycentrics of the texel centre in ``faces[face]`` (zeros outside).
        faces: ``(F, 3)`` int64 mesh faces (vertex indices; UV face ``i`` is mesh face ``i``).
        palm_weight: ``(S, S)`` float64 in [0, 1], the interpolated per-vertex ``palm_side`` (1 palm, 0 back).
        palm: ``(S, S)`` bool, palm-side texel (``palm_weight >= 0.5`` inside the atlas).
        chart: ``(S, S)`` int64 UV chart id (connected UV triangles; ``-1`` outside).
        part: ``(S, S)`` int64 hand part of the texel's nearest corner (0 palm, 1 thumb .. 5 pinky; ``-1`` outside).
        nail: ``(S, S)`` float64 in [0, 1], nails (back of the fingertips).
        crease: ``(S, S)`` float64 in [0, 1], knuckle creases.
        position: ``(S, S, 3)`` float64 rest-pose surface point, metres (hand frame: the palm faces -y).
        normal: ``(S, S, 3)`` float64 unit outward rest-pose normal (zeros outside).
    """

    S: int
    mask: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    faces: np.ndarray
    palm_weight: np.ndarray
    palm: np.ndarray
    chart: np.ndarray
    part: np.ndarray
    nail: np.ndarray
    crease: np.ndarray
    position: np.ndarray
    normal: np.ndarray

    def interpolate(self, values: np.ndarray) -> np.ndarray:
        """Per-vertex values ``(V, ...)`` -> per-texel ``(S, S, ...)`` (barycentric; zeros outside the atlas)."""
        return _interpolate(self.face, self.bary, self.faces, values)


def _interpolate(face: np.ndarray, bary: np.ndarray, faces: np.ndarray, values: np.ndarray) -> np.ndarray:
    values = np.asarray(values, dtype=np.float64)
    mask = face >= 0
    full = np.zeros((*face.shape, *values.shape[1:]), dtype=np.float64)
    full[mask] = np.einsum("tk,tk...->t...", bary[mask], values[faces[face[mask]]])
    return full


def _charts(uv_faces: np.ndarray, n_uv: int) -> np.ndarray:
    """``(F,)`` int64 chart id of every UV face: connected components through shared UV vertices."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    n_f = len(uv_faces)
    inc = sp.csr_matrix((np.ones(3 * n_f), (np.repeat(np.arange(n_f), 3), uv_faces.ravel())), shape=(n_f, n_uv))
    _, labels = connected_components(inc @ inc.T, directed=False)
    return labels.astype(np.int64)


def _vertex_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(V, 3)`` unit area-weighted vertex normals, signed to point outwards."""
    from hands.render.attributes import vertex_normals

    n = vertex_normals(verts, faces)
    return -n if float(np.sum(n * (verts - verts.mean(0)))) < 0 else n


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@lru_cache(maxsize=8)
def atlas_maps(S: int) -> AtlasMaps:
    """The :class:`AtlasMaps` of the built-in right hand at ``S x S`` texels (cached per ``S``)."""
    from hands.models.mano_io import load_hand_model_data
    from hands.papers.rgb2hands.synthetic import hand_assets

    S = _check_size(S)
    data = load_hand_model_data("builtin", "right")
    if data.uv_coords is None or data.uv_faces is None:
        raise ValueError("the built-in hand model has no UV atlas")
    faces = np.asarray(data.f, dtype=np.int64)
    face, bary = rasterize_uv(data.uv_coords, data.uv_faces, S)
    mask = face >= 0
    assets = hand_assets("builtin")
    chart_f = _charts(np.asarray(data.uv_faces), len(data.uv_coords))
    verts = np.asarray(data.v_template, dtype=np.float64)

    def interp(values: np.ndarray) -> np.ndarray:
        return _interpolate(face, bary, faces, values)

    palm_w = interp(assets.palm_side)
    normal = interp(_vertex_normals(verts, faces))
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True).clip(1e-12)
    corner = faces[face.clip(0), np.argmax(bary, axis=-1)]
    part = np.where(mask, np.asarray(data.vertex_part)[corner] if data.vertex_part is not None else 0, -1)
    return AtlasMaps(
        S=S,
        mask=_readonly(mask),
        face=_readonly(face),
        bary=_readonly(bary),
        faces=_readonly(faces),
        palm_weight=_readonly(palm_w),
        palm=_readonly(mask & (palm_w >= 0.5)),
        chart=_readonly(np.where(mask, chart_f[face.clip(0)], -1)),
        part=_readonly(part.astype(np.int64)),
        nail=_readonly(interp(assets.nail)),
        crease=_readonly(interp(assets.crease)),
        position=_readonly(interp(verts)),
        normal=_readonly(normal * mask[..., None]),
    )


def atlas_mask(S: int) -> np.ndarray:
    """``(S, S)`` bool (read-only): texels whose centre lies inside some UV triangle of the built-in hand."""
    return atlas_maps(S).mask


def texel_faces(S: int) -> tuple[np.ndarray, np.ndarray]:
    """Face id ``(S, S)`` int64 (``-1`` outside) and barycentrics ``(S, S, 3)`` float64 of every texel centre.

    The barycentrics weight the corners ``uv_faces[face]`` (equivalently the mesh vertices ``f[face]``), so a
    per-vertex attribute ``a (V, C)`` at a texel is ``sum_k bary[..., k] a[f[face, k]]``
    (:meth:`AtlasMaps.interpolate`).
    """
    m = atlas_maps(S)
    return m.face, m.bary


def _upsample2(a: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear 2x upsampling of ``(..., h, w, C)`` to ``(..., H, W, C)`` (texel centres, edges repeated)."""
    for axis, n in ((-3, shape[0]), (-2, shape[1])):
        prev = np.concatenate([np.take(a, [0], axis=axis), np.take(a, np.arange(a.shape[axis] - 1), axis=axis)], axis)
        nxt = np.concatenate([np.take(a, np.arange(1, a.shape[axis]), axis=axis), np.take(a, [-1], axis=axis)], axis)
        even, odd = 0.75 * a + 0.25 * prev, 0.75 * a + 0.25 * nxt
        a = np.stack([even, odd], axis=axis).reshape(*a.shape[: axis % a.ndim], -1, *a.shape[axis % a.ndim + 1 :])
        a = np.take(a, np.arange(n), axis=axis)
    return a


def push_pull(image: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill the unset texels of images from the set ones (push-pull: a weighted pyramid, coarse fills fine).

    Push: 2x2 weighted means with weights ``min(1, sum of the four weights)`` down to one texel. Pull: from
    the coarsest level up, ``fine = w fine + (1 - w) up(coarse)`` (bilinear upsampling), so set texels keep
    their value and holes get a smooth blend of their nearest set texels.

    Args:
        image: ``(..., H, W, C)`` float images.
        valid: ``(..., H, W)`` bool (or weights in [0, 1]), the set texels.

    Returns:
        ``(..., H, W, C)`` float64, equal to ``image`` where ``valid`` is 1 (an image without any set texel
        stays zero).
    """
    image = np.asarray(image, dtype=np.float64)
    w = np.asarray(valid, dtype=np.float64)
    if image.ndim < 3 or w.shape != image.shape[:-1]:
        raise ValueError(
            f"push_pull: image (..., H, W, C) and valid (..., H, W) expected, got {image.shape}, {w.shape}"
        )
    w = w[..., None]
    stack = []
    img = np.where(w > 0, image, 0.0)
    while img.shape[-3] > 1 or img.shape[-2] > 1:
        stack.append((img, w))
        h, wd = img.shape[-3], img.shape[-2]
        pad = [(0, 0)] * (img.ndim - 3) + [(0, h % 2), (0, wd % 2), (0, 0)]
        iw, ww = np.pad(img * w, pad), np.pad(w, pad)
        s_i = iw[..., 0::2, 0::2, :] + iw[..., 1::2, 0::2, :] + iw[..., 0::2, 1::2, :] + iw[..., 1::2, 1::2, :]
        s_w = ww[..., 0::2, 0::2, :] + ww[..., 1::2, 0::2, :] + ww[..., 0::2, 1::2, :] + ww[..., 1::2, 1::2, :]
        img = s_i / np.maximum(s_w, 1e-12)
        w = np.minimum(s_w, 1.0)
    out = img
    for fine, fw in reversed(stack):
        out = fw * fine + (1.0 - fw) * _upsample2(out, fine.shape[-3:-1])
    return out
