"""Differentiable per-pixel quantities for fixed visibility (torch).

The ray caster (:func:`hands.render.raycast.render_buffers`) decides which triangle each pixel sees; this
module recomputes, in torch, where each pixel's ray hits that triangle (Moller-Trumbore), so the barycentric
coordinates, the depth and every interpolated attribute are differentiable w.r.t. the vertex positions, the
attributes, the texture and the intrinsics. Visibility itself (the face-id buffer) is held fixed: gradients do
not flow through silhouette or occlusion changes. This is what the photometric loss of Eq. 7.7 and the
dense-matching / depth terms of chapter 5 need between two ray-casting passes.

Pixel convention as in :mod:`hands.render.raycast` (and :mod:`hands.models.camera`): the ray of pixel
``(row r, column c)`` passes through ``(u, v) = (c, r)``; every function accepts an optional leading batch
dimension ``B``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F


def _batched(x: torch.Tensor, ndim: int, name: str) -> tuple[torch.Tensor, bool]:
    """Add a batch dimension if ``x`` has ``ndim`` dims; return it and whether it was added."""
    if x.dim() == ndim:
        return x.unsqueeze(0), True
    if x.dim() == ndim + 1:
        return x, False
    raise ValueError(f"{name} must have {ndim} or {ndim + 1} dimensions, got shape {tuple(x.shape)}")


def _prepare(
    face_id: torch.Tensor | np.ndarray,
    vertices: torch.Tensor,
    faces: torch.Tensor | np.ndarray,
    K: torch.Tensor | np.ndarray,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, bool]:
    if not torch.is_tensor(vertices):
        raise ValueError("vertices must be a torch tensor")
    dev, dt = vertices.device, vertices.dtype
    face_id = torch.as_tensor(face_id, device=dev).long()
    faces = torch.as_tensor(faces, device=dev).long()
    K = torch.as_tensor(K, device=dev, dtype=dt)
    face_id, unbatched = _batched(face_id, 2, "face_id")
    vertices, _ = _batched(vertices, 2, "vertices")
    K, _ = _batched(K, 2, "K")
    b = face_id.shape[0]
    if vertices.shape[-1] != 3:
        raise ValueError(f"vertices must have shape (V, 3) or (B, V, 3), got {tuple(vertices.shape)}")
    if faces.dim() != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {tuple(faces.shape)}")
    if K.shape[-2:] != (3, 3):
        raise ValueError(f"K must have shape (3, 3) or (B, 3, 3), got {tuple(K.shape)}")
    if vertices.shape[0] not in (1, b) or K.shape[0] not in (1, b):
        raise ValueError(
            f"batch sizes differ: face_id {b}, vertices {vertices.shape[0]}, K {K.shape[0]} (1 broadcasts)"
        )
    if face_id.numel() and int(face_id.max()) >= faces.shape[0]:
        raise ValueError(f"face_id holds {int(face_id.max())} but there are only {faces.shape[0]} faces")
    return face_id, vertices.expand(b, -1, -1), faces, K.expand(b, -1, -1), unbatched


class _Hits(NamedTuple):
    """The visible pixels of a batch, flattened: ``lin (P,)`` index into ``B * H * W``, ``batch (P,)``."""

    lin: torch.Tensor
    batch: torch.Tensor
    bary: torch.Tensor  # (P, 3)
    depth: torch.Tensor  # (P,)


def _pixel_rays(
    K: torch.Tensor, batch: torch.Tensor, row: torch.Tensor, col: torch.Tensor, orthographic: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    """Ray origins and directions (z component 1) of the pixels ``(row, col)`` of images ``batch``."""
    k = K.index_select(0, batch)  # (P, 3, 3)
    u = col.to(K.dtype)
    v = row.to(K.dtype)
    # K^-1 [u, v, 1] for K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]
    y = (v - k[:, 1, 2]) / k[:, 1, 1]
    x = (u - k[:, 0, 2] - k[:, 0, 1] * y) / k[:, 0, 0]
    one, zero = torch.ones_like(x), torch.zeros_like(x)
    if orthographic:
        return torch.stack([x, y, zero], 1), torch.stack([zero, zero, one], 1)
    return torch.stack([zero, zero, zero], 1), torch.stack([x, y, one], 1)


def _hits(
    face_id: torch.Tensor, vertices: torch.Tensor, faces: torch.Tensor, K: torch.Tensor, orthographic: bool
) -> _Hits:
    """Moller-Trumbore of every visible pixel's ray with its triangle (batched inputs from ``_prepare``)."""
    b, h, w = face_id.shape
    n_vert = vertices.shape[1]
    flat_fid = face_id.reshape(-1)
    lin = torch.nonzero(flat_fid >= 0).squeeze(1)
    batch = torch.div(lin, h * w, rounding_mode="floor")
    pix = lin - batch * (h * w)
    row = torch.div(pix, w, rounding_mode="floor")
    o, d = _pixel_rays(K, batch, row, pix - row * w, orthographic)
    corners = faces.index_select(0, flat_fid.index_select(0, lin)) + (batch * n_vert).unsqueeze(1)  # (P, 3)
    tri = vertices.reshape(-1, 3).index_select(0, corners.reshape(-1)).reshape(-1, 3, 3)
    t, bary = _moller_trumbore(o, d, tri)
    return _Hits(lin, batch, bary, o[:, 2] + t)  # depth: direction z == 1


def _scatter(hits: _Hits, values: torch.Tensor, shape: tuple[int, ...], fill: float = 0.0) -> torch.Tensor:
    """``(P, ...)`` values of the visible pixels into a ``(B, H, W, ...)`` image filled with ``fill``."""
    n = int(np.prod(shape[:3]))
    out = values.new_full((n, *values.shape[1:]), fill)
    return out.index_copy(0, hits.lin, values).reshape(*shape[:3], *values.shape[1:])


def _moller_trumbore(o: torch.Tensor, d: torch.Tensor, tri: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Ray parameter ``t (P,)`` and barycentrics ``(P, 3)`` of rays ``o + t d`` on tris ``(P, 3, 3)``."""
    v0, v1, v2 = tri.unbind(1)
    e1, e2 = v1 - v0, v2 - v0
    pvec = torch.linalg.cross(d, e2)
    det = (e1 * pvec).sum(-1)
    # a pixel's ray cannot be parallel to the triangle it hit (render_buffers drops such hits); guard the
    # division anyway so that a stale face id yields a large value rather than inf/nan
    det = torch.where(det.abs() < 1e-30, torch.full_like(det, 1e-30), det)
    tvec = o - v0
    qvec = torch.linalg.cross(tvec, e1)
    b1 = (tvec * pvec).sum(-1) / det
    b2 = (d * qvec).sum(-1) / det
    t = (e2 * qvec).sum(-1) / det
    return t, torch.stack([1.0 - b1 - b2, b1, b2], dim=-1)


def ray_triangle_torch(
    face_id: torch.Tensor | np.ndarray,
    vertices: torch.Tensor,
    faces: torch.Tensor | np.ndarray,
    K: torch.Tensor | np.ndarray,
    orthographic: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Barycentric coordinates and depth of each pixel's ray on its (fixed) triangle, differentiably.

    The 3D ray-triangle intersection makes the interpolation perspective-correct.

    Args:
        face_id: ``(H, W)`` or ``(B, H, W)`` int face index per pixel into ``faces``, ``-1`` = background
            (``RenderBuffers.face_id_of(mesh)``).
        vertices: ``(V, 3)`` or ``(B, V, 3)`` camera-frame vertex positions, metres.
        faces: ``(F, 3)`` int vertex indices.
        K: ``(3, 3)`` or ``(B, 3, 3)`` intrinsics, pixels.
        orthographic: scaled orthographic camera (rays along +z from the plane z = 0), see ``render_buffers``.

    Returns:
        ``bary (H, W, 3)`` (or ``(B, H, W, 3)``), zeros on background, and ``depth (H, W)``
        (or ``(B, H, W)``), camera-frame ``z`` in metres, zero on background; both in ``vertices.dtype``.
    """
    face_id, vertices, faces, K, unbatched = _prepare(face_id, vertices, faces, K)
    hits = _hits(face_id, vertices, faces, K, orthographic)
    bary = _scatter(hits, hits.bary, face_id.shape)
    depth = _scatter(hits, hits.depth, face_id.shape)
    if unbatched:
        return bary[0], depth[0]
    return bary, depth


def render_depth_torch(
    face_id: torch.Tensor | np.ndarray,
    vertices: torch.Tensor,
    faces: torch.Tensor | np.ndarray,
    K: torch.Tensor | np.ndarray,
    orthographic: bool = False,
) -> torch.Tensor:
    """Depth image, differentiable w.r.t. the vertices for fixed visibility.

    Args:
        face_id: ``(H, W)`` or ``(B, H, W)`` face index per pixel, ``-1`` = background.
        vertices: ``(V, 3)`` or ``(B, V, 3)`` camera-frame positions, metres.
        faces: ``(F, 3)`` int vertex indices.
        K: ``(3, 3)`` or ``(B, 3, 3)`` intrinsics, pixels.
        orthographic: scaled orthographic camera.

    Returns:
        ``(H, W)`` or ``(B, H, W)`` camera-frame ``z`` in metres, 0 on background.
    """
    return ray_triangle_torch(face_id, vertices, faces, K, orthographic)[1]


def interpolate_torch(
    face_id: torch.Tensor | np.ndarray,
    vertices: torch.Tensor,
    faces: torch.Tensor | np.ndarray,
    attrs: torch.Tensor,
    K: torch.Tensor | np.ndarray,
    attr_faces: torch.Tensor | np.ndarray | None = None,
    background: float = 0.0,
    orthographic: bool = False,
) -> torch.Tensor:
    """Per-pixel barycentric interpolation of vertex attributes with gradients to vertices and attributes.

    Args:
        face_id: ``(H, W)`` or ``(B, H, W)`` face index per pixel, ``-1`` = background.
        vertices: ``(V, 3)`` or ``(B, V, 3)`` camera-frame positions, metres.
        faces: ``(F, 3)`` int vertex indices.
        attrs: ``(V, C)`` or ``(B, V, C)`` per-vertex attributes (e.g. dense-matching colours), or, with
            ``attr_faces``, a ``(T, C)`` / ``(B, T, C)`` table indexed per face corner (e.g. UV coordinates).
        K: ``(3, 3)`` or ``(B, 3, 3)`` intrinsics, pixels.
        attr_faces: optional ``(F, 3)`` int indices into ``attrs`` per face corner (attributes with seams).
        background: value of background pixels.
        orthographic: scaled orthographic camera.

    Returns:
        ``(H, W, C)`` or ``(B, H, W, C)`` interpolated attributes.
    """
    fid, verts, faces_t, K, unbatched = _prepare(face_id, vertices, faces, K)
    if not torch.is_tensor(attrs):
        raise ValueError("attrs must be a torch tensor")
    attrs_b, _ = _batched(attrs, 2, "attrs")
    b = fid.shape[0]
    if attrs_b.shape[0] not in (1, b):
        raise ValueError(f"attrs batch {attrs_b.shape[0]} does not match face_id batch {b}")
    corner = faces_t if attr_faces is None else torch.as_tensor(attr_faces, device=fid.device).long()
    if corner.shape != faces_t.shape:
        raise ValueError(f"attr_faces must have shape {tuple(faces_t.shape)}, got {tuple(corner.shape)}")
    if corner.numel() and int(corner.max()) >= attrs_b.shape[1]:
        raise ValueError(f"attrs has {attrs_b.shape[1]} rows but the faces index up to {int(corner.max())}")
    hits = _hits(fid, verts, faces_t, K, orthographic)
    n_attr = attrs_b.shape[1]
    flat_attrs = attrs_b.expand(b, -1, -1).reshape(-1, attrs_b.shape[-1])
    idx = corner.index_select(0, fid.reshape(-1).index_select(0, hits.lin)) + (hits.batch * n_attr).unsqueeze(1)
    values = flat_attrs.index_select(0, idx.reshape(-1)).reshape(-1, 3, attrs_b.shape[-1])  # (P, 3, C)
    interp = (hits.bary.to(attrs.dtype).unsqueeze(-1) * values).sum(1)  # (P, C)
    out = _scatter(hits, interp, fid.shape, float(background))
    return out[0] if unbatched else out


def texture_sample_torch(uv: torch.Tensor, texture: torch.Tensor) -> torch.Tensor:
    """Bilinear texture lookup (``Omega`` in Eq. 3.12) with gradients to the texture and the UVs.

    Same convention as :func:`hands.render.attributes.bilinear_sample`: ``v = 0`` is the texture's bottom row,
    texel centres at ``(c + 0.5) / Wt``, border texels repeated (``grid_sample``, ``align_corners=False``).

    Args:
        uv: ``(H, W, 2)`` or ``(B, H, W, 2)`` UV coordinates per pixel, e.g. from :func:`interpolate_torch`
            with ``attr_faces=uv_faces``.
        texture: ``(Ht, Wt, C)`` or ``(B, Ht, Wt, C)`` texture image.

    Returns:
        ``(H, W, C)`` or ``(B, H, W, C)`` colours (mask background pixels yourself).
    """
    uv_b, unbatched = _batched(uv, 3, "uv")
    tex_b, _ = _batched(texture, 3, "texture")
    if uv_b.shape[-1] != 2:
        raise ValueError(f"uv must have shape (H, W, 2) or (B, H, W, 2), got {tuple(uv.shape)}")
    b = max(uv_b.shape[0], tex_b.shape[0])
    if {uv_b.shape[0], tex_b.shape[0]} - {1, b}:
        raise ValueError(f"batch sizes differ: uv {uv_b.shape[0]}, texture {tex_b.shape[0]}")
    # grid_sample: x = -1 is the left edge of the first column, y = -1 the top edge of the first row
    grid = torch.stack([2.0 * uv_b[..., 0] - 1.0, 1.0 - 2.0 * uv_b[..., 1]], dim=-1).to(texture.dtype)
    sampled = F.grid_sample(
        tex_b.permute(0, 3, 1, 2).expand(b, -1, -1, -1),
        grid.expand(b, -1, -1, -1),
        mode="bilinear",
        padding_mode="border",
        align_corners=False,
    )  # (B, C, H, W)
    out = sampled.permute(0, 2, 3, 1)
    return out[0] if unbatched else out
