"""Compiled loops of the render layer (numba, optional): the same operations in the same order as the numpy
formulations they replace, so the results are the same to the bit (tests/render/test_compiled.py).

``AVAILABLE`` is False when numba does not import; the numpy formulations are then used. No ``fastmath``: it would
let the compiler reorder and fuse the floating-point operations.
"""

from __future__ import annotations

import numpy as np

from hands._numba import AVAILABLE, njit  # noqa: F401 - AVAILABLE is read (and patched) as this module's attribute


@njit(cache=True)
def vertex_normals(vertices, faces, out):  # pragma: no cover
    """:func:`hands.render.attributes.vertex_normals` into ``out (V, 3)``: face normals ``e1 x e2`` (as
    ``np.cross``), summed per vertex corner by corner in face order (as ``np.bincount`` of the corner-major
    indices), normalised (0 where the sum is 0)."""
    n_f = faces.shape[0]
    n_v = vertices.shape[0]
    fn = np.empty((n_f, 3))
    for f in range(n_f):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        e1x = vertices[b, 0] - vertices[a, 0]
        e1y = vertices[b, 1] - vertices[a, 1]
        e1z = vertices[b, 2] - vertices[a, 2]
        e2x = vertices[c, 0] - vertices[a, 0]
        e2y = vertices[c, 1] - vertices[a, 1]
        e2z = vertices[c, 2] - vertices[a, 2]
        fn[f, 0] = e1y * e2z - e1z * e2y
        fn[f, 1] = e1z * e2x - e1x * e2z
        fn[f, 2] = e1x * e2y - e1y * e2x
    acc = np.zeros((n_v, 3))
    for corner in range(3):
        for f in range(n_f):
            v = faces[f, corner]
            acc[v, 0] += fn[f, 0]
            acc[v, 1] += fn[f, 1]
            acc[v, 2] += fn[f, 2]
    for v in range(n_v):
        length = np.sqrt(acc[v, 0] * acc[v, 0] + acc[v, 1] * acc[v, 1] + acc[v, 2] * acc[v, 2])
        for k in range(3):
            out[v, k] = acc[v, k] / length if length > 0 else 0.0


@njit(cache=True, error_model="numpy")
def raster_hits(
    coef, parallel, ray_norm, c0, r0, ncol, nrow, width, near_lo, far, edge_eps, zbuf, fbuf, b1buf, b2buf
):  # pragma: no cover
    """The candidate pairs and z-buffer of :func:`hands.render.raster.rasterize` (its ``_chunk_hits`` and
    ``np.minimum.at`` passes) in one loop over faces in index order and their boxes' pixels: the same affine
    values ``(u C0 + v C1) + C2``, the same reciprocal, the same hit tests; a pixel keeps its first strictly
    nearest hit, i.e. the lowest face index among exact depth ties. ``far``: ``inf`` for none. ``zbuf`` (inf),
    ``fbuf`` (the number of faces), ``b1buf``, ``b2buf``: ``(H W,)`` per pixel, written in place."""
    for f in range(coef.shape[2]):
        for dr in range(nrow[f]):
            row = r0[f] + dr
            fr = float(row)
            for dc in range(ncol[f]):
                col = c0[f] + dc
                pix = row * width + col
                fc = float(col)
                det = coef[0, 0, f] * fc + coef[1, 0, f] * fr + coef[2, 0, f]
                inv = 1.0 / det
                b1 = (coef[0, 1, f] * fc + coef[1, 1, f] * fr + coef[2, 1, f]) * inv
                b2 = (coef[0, 2, f] * fc + coef[1, 2, f] * fr + coef[2, 2, f]) * inv
                t = (coef[0, 3, f] * fc + coef[1, 3, f] * fr + coef[2, 3, f]) * inv
                if not (b1 + b2 <= 1.0 + edge_eps and b1 >= -edge_eps and b2 >= -edge_eps):
                    continue
                if not (t > near_lo and t <= far):
                    continue
                if not abs(det) > parallel[f] * ray_norm[pix]:
                    continue
                if t < zbuf[pix]:
                    zbuf[pix] = t
                    fbuf[pix] = f
                    b1buf[pix] = b1
                    b2buf[pix] = b2
