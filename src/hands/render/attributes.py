"""Per-pixel attributes from render buffers: barycentric interpolation, UV texture lookup, compositing.

These are the numpy (non-differentiable) counterparts of :mod:`hands.render.differentiable`: dense-matching
colours (Sec. 5.4.1), relative depth, normals, and the texture mapping of Eq. 3.12.

UV convention (as in OBJ files and PyTorch3D): ``u`` runs left to right along the texture's columns and ``v``
runs bottom to top, i.e. ``v = 0`` is the bottom row of the ``(Ht, Wt, C)`` texture image. Texel ``(r, c)``
has its centre at ``u = (c + 0.5) / Wt``, ``v = 1 - (r + 0.5) / Ht`` (``torch.nn.functional.grid_sample`` with
``align_corners=False``); lookups outside the texel centres clamp to the border texels.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hands.render.raycast import RenderBuffers, camera_rays, check_intrinsics


def _check_table(name: str, table: np.ndarray, n_rows: int | None = None) -> np.ndarray:
    table = np.asarray(table, dtype=np.float64)
    if table.ndim == 1:
        table = table[:, None]
    if table.ndim != 2:
        raise ValueError(f"{name} must have shape (N, C), got {table.shape}")
    if n_rows is not None and len(table) < n_rows:
        raise ValueError(f"{name} has {len(table)} rows but the faces index up to {n_rows - 1}")
    return table


def interpolate(
    buffers: RenderBuffers,
    vertex_attrs: Sequence[np.ndarray],
    attr_faces: Sequence[np.ndarray] | None = None,
    background: float | np.ndarray = 0.0,
) -> np.ndarray:
    """Barycentric interpolation of per-vertex attributes at every visible pixel.

    ``a(p) = l1 a(v1) + l2 a(v2) + l3 a(v3)`` with the barycentric coordinates ``(l1, l2, l3)`` of the pixel's
    surface point (the interpolation inside Eq. 3.12), which is perspective-correct because the coordinates
    come from the 3D ray-triangle intersection.

    Args:
        buffers: output of :func:`hands.render.raycast.render_buffers` for ``M`` meshes.
        vertex_attrs: ``M`` arrays ``(V_i, C)`` (or ``(V_i,)`` for ``C = 1``), one per mesh in the same order,
            e.g. dense-matching colours, camera-frame ``z`` minus the root's depth, or vertex normals.
        attr_faces: optional ``M`` arrays ``(F_i, 3)`` indexing ``vertex_attrs[i]`` per face corner instead of
            the mesh faces (attributes with seams, e.g. UV coordinates via ``uv_faces``).
        background: value of background pixels, a scalar or a ``(C,)`` vector.

    Returns:
        ``(H, W, C)`` float64 interpolated attributes.

    Example:
        >>> from hands.render import render_buffers
        >>> v = np.array([[-0.1, -0.1, 0.5], [0.1, -0.1, 0.5], [0.0, 0.1, 0.5]])
        >>> K = np.array([[100.0, 0.0, 8.0], [0.0, 100.0, 8.0], [0.0, 0.0, 1.0]])
        >>> buf = render_buffers([(v, np.array([[0, 1, 2]]))], K, 16, 16)
        >>> x = interpolate(buf, [v[:, :1]])  # the camera-frame x of every visible surface point
        >>> round(float(x[8, 10, 0]), 6)  # (10 - cx) / fx * z
        0.01
    """
    n_mesh = len(buffers.faces)
    if len(vertex_attrs) != n_mesh:
        raise ValueError(f"expected {n_mesh} attribute arrays (one per mesh), got {len(vertex_attrs)}")
    if attr_faces is not None and len(attr_faces) != n_mesh:
        raise ValueError(f"expected {n_mesh} attr_faces arrays (one per mesh), got {len(attr_faces)}")
    corner_faces = [np.asarray(f, dtype=np.int64) for f in (attr_faces or buffers.faces)]
    for i, (cf, f) in enumerate(zip(corner_faces, buffers.faces, strict=True)):
        if cf.shape != f.shape:
            raise ValueError(f"attr_faces[{i}] must have the mesh's face shape {f.shape}, got {cf.shape}")
    tables = [
        _check_table(f"vertex_attrs[{i}]", a, int(cf.max()) + 1 if cf.size else 0)
        for i, (a, cf) in enumerate(zip(vertex_attrs, corner_faces, strict=True))
    ]
    channels = {t.shape[1] for t in tables}
    if len(channels) > 1:
        raise ValueError(f"all vertex_attrs must have the same number of channels, got {sorted(channels)}")
    c = channels.pop() if channels else 1
    out = np.empty((buffers.height, buffers.width, c))
    out[...] = background
    for m, (table, cf) in enumerate(zip(tables, corner_faces, strict=True)):
        sel = buffers.mesh_id == m
        if not sel.any():
            continue
        corners = cf[buffers.face_id[sel]]  # (P, 3)
        out[sel] = np.einsum("pk,pkc->pc", buffers.bary[sel], table[corners])
    return out


def bilinear_sample(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a texture image at UV coordinates (the ``Omega(w)`` of Eq. 3.12).

    Args:
        texture: ``(Ht, Wt, C)`` texture image.
        uv: ``(..., 2)`` UV coordinates in ``[0, 1]`` (module docstring: ``v = 0`` is the bottom row).

    Returns:
        ``(..., C)`` float64 colours; outside the texel centres the border texels are repeated.
    """
    texture = np.asarray(texture, dtype=np.float64)
    if texture.ndim != 3:
        raise ValueError(f"texture must have shape (Ht, Wt, C), got {texture.shape}")
    uv = np.asarray(uv, dtype=np.float64)
    if uv.shape[-1] != 2:
        raise ValueError(f"uv must have shape (..., 2), got {uv.shape}")
    ht, wt = texture.shape[:2]
    x = np.clip(uv[..., 0] * wt - 0.5, 0.0, wt - 1.0)
    y = np.clip((1.0 - uv[..., 1]) * ht - 0.5, 0.0, ht - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), wt - 2) if wt > 1 else np.zeros(x.shape, np.int64)
    y0 = np.minimum(np.floor(y).astype(np.int64), ht - 2) if ht > 1 else np.zeros(y.shape, np.int64)
    x1 = np.minimum(x0 + 1, wt - 1)
    y1 = np.minimum(y0 + 1, ht - 1)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    top = texture[y0, x0] * (1 - fx) + texture[y0, x1] * fx
    bottom = texture[y1, x0] * (1 - fx) + texture[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def uv_lookup(
    buffers: RenderBuffers,
    uv_coords: np.ndarray,
    uv_faces: np.ndarray,
    texture: np.ndarray,
    meshes: Sequence[int] | None = None,
    background: float | np.ndarray = 0.0,
) -> np.ndarray:
    """Texture-mapped colour of every visible pixel, Eq. 3.12.

    The UV coordinates are interpolated per face through ``uv_faces`` (so UV seams, where one vertex has
    several UV coordinates, are handled) and the texture is then sampled bilinearly.

    Args:
        buffers: render buffers; the UV layout applies to every mesh listed in ``meshes``.
        uv_coords: ``(T, 2)`` UV coordinates in ``[0, 1]`` (``v = 0`` is the texture's bottom row).
        uv_faces: ``(F, 3)`` int indices into ``uv_coords``, one row per mesh face.
        texture: ``(Ht, Wt, C)`` texture image (e.g. RGB in ``[0, 1]``).
        meshes: indices of the meshes that carry this texture (default: all; they must all have ``F`` faces).
            Pixels of other meshes get ``background``.
        background: value of background pixels, scalar or ``(C,)``.

    Returns:
        ``(H, W, C)`` float64 colours.
    """
    uv_coords = _check_table("uv_coords", uv_coords)
    if uv_coords.shape[1] != 2:
        raise ValueError(f"uv_coords must have shape (T, 2), got {uv_coords.shape}")
    uv_faces = np.asarray(uv_faces, dtype=np.int64)
    texture = np.asarray(texture, dtype=np.float64)
    if texture.ndim != 3:
        raise ValueError(f"texture must have shape (Ht, Wt, C), got {texture.shape}")
    selected = range(len(buffers.faces)) if meshes is None else list(meshes)
    out = np.empty((buffers.height, buffers.width, texture.shape[2]))
    out[...] = background
    for m in selected:
        if buffers.faces[m].shape != uv_faces.shape:
            raise ValueError(f"uv_faces has shape {uv_faces.shape} but mesh {m} has faces {buffers.faces[m].shape}")
        sel = buffers.mesh_id == m
        if not sel.any():
            continue
        corners = uv_faces[buffers.face_id[sel]]  # (P, 3)
        uv = np.einsum("pk,pkc->pc", buffers.bary[sel], uv_coords[corners])  # Eq. 3.12, inside Omega
        out[sel] = bilinear_sample(texture, uv)
    return out


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals.

    Args:
        vertices: ``(V, 3)`` positions.
        faces: ``(F, 3)`` counter-clockwise (seen from outside) vertex indices.

    Returns:
        ``(V, 3)`` unit outward normals (zero for vertices in no face).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    from hands.render import _compiled

    if _compiled.AVAILABLE and vertices.ndim == 2 and vertices.shape[1] == 3 and faces.ndim == 2:
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise IndexError(f"vertex_normals: face indices outside [0, {len(vertices)})")
        out = np.empty_like(vertices)
        _compiled.vertex_normals(np.ascontiguousarray(vertices), np.ascontiguousarray(faces), out)
        return out
    return _vertex_normals_numpy(vertices, faces)


def _vertex_normals_numpy(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """:func:`vertex_normals` in numpy (float64 ``vertices``, int64 ``faces``): the reference of the compiled loop."""
    tri = vertices[faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 * area
    idx = faces.T.ravel()  # every face's three corners, corner-major
    n_v = vertices.shape[0]
    normals = np.stack([np.bincount(idx, np.tile(face_n[:, c], 3), minlength=n_v) for c in range(3)], 1)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


def unproject_depth(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame 3D points of every pixel of a depth image, as an image (inverse of the projection).

    Args:
        depth: ``(H, W)`` camera-frame ``z`` in metres (0 = background).
        K: ``(3, 3)`` intrinsics, pixels.

    Returns:
        ``(H, W, 3)`` points ``depth * K^-1 [c, r, 1]`` at pixel ``(r, c)`` (the pixel-centre convention of
        :mod:`hands.render.raycast`), metres; zeros where ``depth == 0``.
    """
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth must have shape (H, W), got {depth.shape}")
    h, w = depth.shape
    _, directions = camera_rays(check_intrinsics(K), w, h)
    return directions.reshape(h, w, 3) * depth[..., None]


def composite(image: np.ndarray, rendered: np.ndarray, mask: np.ndarray, alpha: float = 1.0) -> np.ndarray:
    """Overlay a rendering on an image where ``mask`` is set.

    Args:
        image: ``(H, W, C)`` background image.
        rendered: ``(H, W, C)`` rendered colours (same value range as ``image``).
        mask: ``(H, W)`` bool, e.g. ``buffers.mask`` or ``buffers.mesh_id == 1``.
        alpha: opacity of the rendering in ``[0, 1]``.

    Returns:
        ``(H, W, C)`` float64 composite ``image * (1 - alpha m) + rendered * alpha m``.
    """
    image = np.asarray(image, dtype=np.float64)
    rendered = np.asarray(rendered, dtype=np.float64)
    if image.shape != rendered.shape or image.shape[:2] != np.shape(mask):
        raise ValueError(f"shapes differ: image {image.shape}, rendered {rendered.shape}, mask {np.shape(mask)}")
    weight = alpha * np.asarray(mask, dtype=np.float64)[..., None]
    return image * (1.0 - weight) + rendered * weight
