"""Vectorised z-buffer rasteriser: the visible triangle, depth and barycentrics of every pixel, in numpy.

The default backend of :func:`hands.render.raycast.render_buffers` (``backend="raster"``). It gives the same
result as casting one ray per pixel centre (same pixel, depth and barycentric conventions, see
:mod:`hands.render.raycast`) without building a BVH:

1. Every face's projected bounding box gives the pixel centres it can cover; ``np.repeat`` / ``np.arange``
   turn the boxes into candidate ``(face, pixel)`` pairs (a hand face at 128 px covers a few pixels).
2. The ray of pixel ``p = [u, v, 1]`` (origin ``o = O p``, direction ``d = D p``, both affine in ``p``) meets
   the plane of triangle ``(v0, v0 + e1, v0 + e2)`` where the Moller-Trumbore quantities are affine in ``p``:
   ``det = d . (e2 x e1)``, ``det b1 = (o - v0) . (d x e2)``, ``det b2 = d . ((o - v0) x e1)`` and
   ``det t = (o - v0) . (e1 x e2)`` (perspective: ``o = 0``, ``D = K^-1``; orthographic: ``o`` on ``z = 0``,
   ``d = (0, 0, 1)``). Their three coefficients per face are computed once, so a pair costs a few multiply-adds
   and one division, in float64. This is the exact ray-triangle intersection, so faces reaching behind a
   pinhole camera need no clipping (their box is the whole image).
3. A pair is a hit when the ray is not parallel to the face (``|det| > 1e-12 |d| |e1 x e2|``, as in
   :func:`hands.render.raycast.moller_trumbore`), all three barycentrics are ``>= -1e-12`` (pixel centres on a
   shared edge are not lost to rounding) and the depth lies in ``(0, inf)``, ``[near, far]``. The nearest hit
   of each pixel wins (``np.minimum.at`` on the depth); an exact depth tie goes to the lower face index.
"""

from __future__ import annotations

import functools

import numpy as np

from hands.render.raycast import _PARALLEL_EPS, camera_rays

# Barycentric tolerance at triangle edges (the one of the "numpy" backend of render_buffers).
_EDGE_EPS = 1e-12
# Bounding-box rounding slack in pixels: a centre this close outside a box is still tested exactly.
_BOX_EPS = 1e-9
# Vertices closer than this to a pinhole camera's plane z = 0 do not project (their faces test every pixel).
_Z_EPS = 1e-9


@functools.lru_cache(maxsize=32)
def _ray_norms(k_bytes: bytes, width: int, height: int, orthographic: bool) -> np.ndarray:
    """``(H*W,)`` float64 length of each pixel's ray direction (read-only)."""
    K = np.frombuffer(k_bytes, dtype=np.float64).reshape(3, 3)
    norms = np.linalg.norm(camera_rays(K, width, height, orthographic)[1], axis=1)
    norms.setflags(write=False)
    return norms


def _ray_maps(K: np.ndarray, orthographic: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(O, D)``, ``(3, 3)`` each: pixel ``p = [u, v, 1]`` has ray origin ``O p`` and direction ``D p``."""
    k_inv = np.linalg.inv(K)
    if orthographic:
        o_map = k_inv.copy()
        o_map[2] = 0.0  # origins on the plane z = 0
        d_map = np.zeros((3, 3))
        d_map[2, 2] = 1.0  # d = (0, 0, 1) for every pixel
        return o_map, d_map
    return np.zeros((3, 3)), k_inv


def face_coefficients(
    vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, orthographic: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Affine coefficients of the ray-triangle intersection in pixel coordinates.

    Args:
        vertices: ``(V, 3)`` float64 camera-frame vertex positions, metres.
        faces: ``(F, 3)`` int64 vertex indices.
        K: ``(3, 3)`` intrinsics, pixels (already checked).
        orthographic: parallel rays along ``+z`` from the plane ``z = 0`` instead of a pinhole.

    Returns:
        ``(3, 4, F)`` float64 ``C``: at the pixel centre ``(u, v)`` (column ``u``, row ``v``),
        ``u C[0, :, f] + v C[1, :, f] + C[2, :, f]`` is ``(det, det * b1, det * b2, det * t)`` of the pixel's ray
        and face ``f`` (see the module docstring); ``t`` is the hit's depth (camera-frame ``z``) since every
        ray's origin has ``z = 0`` and its direction ``z = 1``. And ``(F,)`` float64 ``|e1 x e2|`` (twice the
        face's area, m^2).
    """
    o_map, d_map = _ray_maps(K, orthographic)
    nf = len(faces)
    # component-major (3 coordinates, 3 corners, F): every array below is a contiguous row per coordinate
    tri = np.take(np.ascontiguousarray(vertices.T), np.ascontiguousarray(faces.T), axis=1)
    v0 = tri[:, 0]
    e1 = tri[:, 1] - v0
    e2 = tri[:, 2] - v0
    # -n = e2 x e1, v0 x e2, e1 x v0 in one call: det = d . (e2 x e1), det b1 = -v0 . (d x e2) = d . (v0 x e2),
    # det b2 = d . (-v0 x e1) = d . (e1 x v0); each is (D^T w) . p
    w = _cross(np.concatenate([e2, v0, e1], axis=1), np.concatenate([e1, e2, v0], axis=1))  # (3, 3F)
    neg_n = w[:, :nf]
    coef = np.empty((3, 4, nf))  # ([u, v, 1], [det, det b1, det b2, det t], F)
    coef[:, :3] = (d_map.T @ w).reshape(3, 3, nf)
    coef[:, 3] = -o_map.T @ neg_n  # det t = (o - v0) . n = (O^T n) . p - v0 . n
    coef[2, 3] += np.einsum("if,if->f", v0, neg_n)
    if orthographic:  # o depends on p while d is constant: add the o-terms of det b1 and det b2
        d0 = np.array([[0.0], [0.0], [1.0]])
        coef[:, 1] += o_map.T @ _cross(d0, e2)  # o . (d x e2)
        coef[:, 2] += o_map.T @ _cross(e1, d0)  # d . (o x e1) = o . (e1 x d)
    return coef, np.sqrt(np.einsum("if,if->f", neg_n, neg_n))


def _min3(a: np.ndarray) -> np.ndarray:
    """Minimum over axis 1 of length 3 (faster than ``a.min(1)`` for short axes)."""
    return np.minimum(np.minimum(a[:, 0], a[:, 1]), a[:, 2])


def _max3(a: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(a[:, 0], a[:, 1]), a[:, 2])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two ``(3, N)`` component-major arrays (``np.cross`` without its axis handling)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


def _pixel_boxes(
    vertices: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    orthographic: bool,
    near: float | None,
    far: float | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per face: first column, first row, number of columns and rows of the pixel centres it may cover.

    Faces that cannot be hit (wholly behind the camera or outside ``[near, far]``) get an empty box; faces
    reaching behind a pinhole camera project without bound and get the whole image.
    """
    x, y, z = (np.ascontiguousarray(vertices[:, i]) for i in range(3))
    z_f = np.take(z, faces)  # (F, 3); np.take on 1-D columns is much faster than fancy indexing
    zmin, zmax = _min3(z_f), _max3(z_f)
    if orthographic:
        u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
        v = K[1, 1] * y + K[1, 2]
        bounded = np.ones(len(faces), dtype=bool)
    else:
        inv_z = 1.0 / np.where(z > _Z_EPS, z, 1.0)
        u = (K[0, 0] * x + K[0, 1] * y) * inv_z + K[0, 2]
        v = K[1, 1] * y * inv_z + K[1, 2]
        bounded = zmin > _Z_EPS
    alive = zmax > 0.0
    if near is not None:
        alive &= zmax >= near
    if far is not None:
        alive &= zmin <= far
    out = []
    for coord, size in ((u, width), (v, height)):
        c_f = np.take(coord, faces)  # (F, 3)
        # clip in float first: a vertex just in front of the camera can project beyond the int64 range
        lo = np.clip(np.ceil(_min3(c_f) - _BOX_EPS), 0, size).astype(np.int64)
        hi = np.clip(np.floor(_max3(c_f) + _BOX_EPS), -1, size - 1).astype(np.int64)
        ext = np.where(bounded, np.maximum(hi - lo + 1, 0), size)  # unbounded: the whole image
        out += [np.where(bounded, lo, 0), np.where(alive, ext, 0)]
    return out[0], out[2], out[1], out[3]


def rasterize(
    vertices: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    orthographic: bool = False,
    near: float | None = None,
    far: float | None = None,
    max_pairs: int = 1_000_000,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The nearest triangle under every pixel centre, with its depth and barycentric coordinates.

    Faces are two-sided (no back-face culling). Inputs are not validated here (see
    :func:`hands.render.raycast.render_buffers`, which does and which is the public entry point).

    Args:
        vertices: ``(V, 3)`` float64 camera-frame vertex positions, metres.
        faces: ``(F, 3)`` int64 vertex indices.
        K: ``(3, 3)`` float64 pinhole intrinsics, pixels; pixel ``(row r, column c)`` has its centre at
            ``(u, v) = (c, r)``.
        width: image width ``W`` in pixels.
        height: image height ``H`` in pixels.
        orthographic: scaled orthographic camera ``u = fx x + cx`` (rays along ``+z`` from ``z = 0``).
        near: optional near clipping depth in metres: hits with ``z < near`` are dropped (so what lies behind
            them becomes visible).
        far: optional far clipping depth in metres: hits with ``z > far`` are dropped.
        max_pairs: candidate ``(face, pixel)`` pairs evaluated at once (bounds the memory, ~150 bytes a pair).

    Returns:
        ``pixels (N,)`` int64 flat pixel indices ``r * W + c`` of the covered pixels (ascending), ``face (N,)``
        int64 index into ``faces`` of the visible triangle, ``depth (N,)`` float64 camera-frame ``z`` of the hit
        (metres) and ``bary (N, 3)`` float64 barycentric coordinates w.r.t. the face's three vertices (they sum
        to 1 and lie in ``[-1e-12, 1 + 1e-12]``).
    """
    n_pix = width * height
    empty = np.zeros(0, dtype=np.int64)
    if len(faces) == 0 or n_pix == 0:
        return empty, empty, np.zeros(0), np.zeros((0, 3))
    coef, area2 = face_coefficients(vertices, faces, K, orthographic)  # (3, 4, F), (F,)
    k_bytes = K.tobytes()
    ray_norm = _ray_norms(k_bytes, int(width), int(height), bool(orthographic))
    parallel = area2 * _PARALLEL_EPS  # |det| threshold without the ray length |d| (per pixel below)
    c0, r0, ncol, nrow = _pixel_boxes(vertices, faces, K, width, height, orthographic, near, far)
    from hands.render import _compiled

    if _compiled.AVAILABLE:  # the pairs and the z-buffer in one compiled loop (the same values as below)
        zbuf = np.full(n_pix, np.inf)
        fbuf = np.full(n_pix, len(faces), dtype=np.int64)
        b1, b2 = np.empty(n_pix), np.empty(n_pix)
        near_lo = np.nextafter(near, -np.inf) if near else 0.0
        _compiled.raster_hits(
            coef, parallel, ray_norm, c0, r0, ncol, nrow, int(width), float(near_lo),
            np.inf if far is None else float(far), _EDGE_EPS, zbuf, fbuf, b1, b2,
        )  # fmt: skip
        pixels = np.flatnonzero(fbuf < len(faces))
        bary = np.empty((len(pixels), 3))
        bary[:, 1] = b1[pixels]
        bary[:, 2] = b2[pixels]
        bary[:, 0] = 1.0 - bary[:, 1] - bary[:, 2]
        return pixels, fbuf[pixels], zbuf[pixels], bary
    counts = ncol * nrow

    parts = []
    ends = np.cumsum(counts)
    start = 0
    while start < len(faces):
        # the next run of faces with at most max_pairs pairs (at least one face)
        base = ends[start - 1] if start else 0
        stop = max(int(np.searchsorted(ends, base + max_pairs, side="right")), start + 1)
        if ends[stop - 1] > base:
            parts.append(_chunk_hits(coef, parallel, ray_norm, c0, r0, ncol, counts, start, stop, width, near, far))
        start = stop
    if not parts:
        return empty, empty, np.zeros(0), np.zeros((0, 3))
    pix, face = (np.concatenate(a) for a in list(zip(*parts, strict=True))[:2])
    val = np.concatenate([p[2] for p in parts], axis=1)  # (4, N): det, b1, b2, t
    t = val[3]

    # z-buffer: nearest depth per pixel, then the lowest face index among exact ties
    zbuf = np.full(n_pix, np.inf)
    np.minimum.at(zbuf, pix, t)
    win = np.flatnonzero(t == zbuf[pix])
    fbuf = np.full(n_pix, len(faces), dtype=np.int64)
    np.minimum.at(fbuf, pix[win], face[win])
    sel = win[face[win] == fbuf[pix[win]]]  # one pair per covered pixel (each (face, pixel) pair is unique)
    pixels = np.flatnonzero(fbuf < len(faces))
    slot = np.empty(n_pix, dtype=np.int64)
    slot[pix[sel]] = sel
    sel = slot[pixels]  # in ascending pixel order
    bary = np.empty((len(sel), 3))
    bary[:, 1] = val[1, sel]
    bary[:, 2] = val[2, sel]
    bary[:, 0] = 1.0 - bary[:, 1] - bary[:, 2]
    return pixels, face[sel], t[sel], bary


def _chunk_hits(
    coef: np.ndarray,
    parallel: np.ndarray,
    ray_norm: np.ndarray,
    c0: np.ndarray,
    r0: np.ndarray,
    ncol: np.ndarray,
    counts: np.ndarray,
    start: int,
    stop: int,
    width: int,
    near: float | None,
    far: float | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate pairs of faces ``start:stop`` and the ones that hit: ``pix (N,)``, ``face (N,)``, ``(4, N)``
    ``(det, b1, b2, t)``."""
    chunk_counts = counts[start:stop]
    face = np.repeat(np.arange(start, stop), chunk_counts)
    first = np.cumsum(chunk_counts) - chunk_counts
    local = np.arange(len(face)) - np.take(first, face - start if start else face)  # index inside the box
    cols = np.take(ncol, face)
    dr = local // cols
    row = np.take(r0, face) + dr
    col = np.take(c0, face) + local - dr * cols
    pix = row * width + col
    # (4, P): det, det b1, det b2, det t at the pixel centres (np.take is faster than fancy indexing)
    val = np.take(coef[0], face, axis=1)
    val *= col.astype(np.float64)
    tmp = np.take(coef[1], face, axis=1)
    tmp *= row.astype(np.float64)
    val += tmp
    val += np.take(coef[2], face, axis=1)
    det = val[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        val[1:] *= 1.0 / det  # inf / nan where det = 0: removed by the parallel test
        b1, b2, t = val[1], val[2], val[3]
        hit = b1 + b2 <= 1.0 + _EDGE_EPS  # b0 = 1 - b1 - b2 >= -eps
    hit &= np.minimum(b1, b2) >= -_EDGE_EPS
    hit &= t > (np.nextafter(near, -np.inf) if near else 0.0)  # t > 0 and t >= near
    if far is not None:
        hit &= t <= far
    keep = np.flatnonzero(hit)
    pix, face, val = np.take(pix, keep), np.take(face, keep), np.take(val, keep, axis=1)
    ok = np.flatnonzero(np.abs(val[0]) > np.take(parallel, face) * np.take(ray_norm, pix))  # not parallel
    return np.take(pix, ok), np.take(face, ok), np.take(val, ok, axis=1)
