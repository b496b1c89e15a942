"""Depth, face-id, hand-label and barycentric buffers of triangle meshes by ray casting.

One ray per pixel is cast from an OpenCV pinhole camera (x right, y down, z forward, metres) and the nearest
triangle of all meshes in the scene is kept. By default :func:`render_buffers` finds it with the z-buffer
rasteriser of :mod:`hands.render.raster`, which evaluates the same float64 ray-triangle intersection for the
pixels of each face's projected bounding box (no BVH to build). With ``backend="embree"`` a BVH query in Embree
(``embreex`` through ``trimesh.ray.ray_pyembree``) supplies the index of the hit triangle; depth and
barycentric coordinates are then recomputed in float64 by a Moller-Trumbore intersection of the pixel ray with
that triangle, exactly as the differentiable path in :mod:`hands.render.differentiable` does it in torch.

Pixel convention (the one of the project: :mod:`hands.models.camera`, :mod:`hands.data.depth`,
:mod:`hands.data.quadtree`, OpenCV): the centre of pixel
``(row r, column c)`` is at ``(u, v) = (c, r)``, where a camera-frame point ``(x, y, z)`` projects to
``u = fx x / z + s y / z + cx``, ``v = fy y / z + cy`` (``hands.models.camera.project``); the pixel covers
``[c - 0.5, c + 0.5) x [r - 0.5, r + 0.5)`` and its ray passes through its centre. A point projecting to
``u = 10.7`` therefore falls into column ``floor(10.7 + 0.5) = 11``.
"""

from __future__ import annotations

import functools
import importlib.util
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

# "raster" (render_buffers only, the default there) is the z-buffer rasteriser of hands.render.raster.
BACKENDS = ("auto", "raster", "embree", "trimesh", "numpy")

# Rays within ~1e-12 rad of a triangle's plane (or degenerate triangles) are not a hit.
_PARALLEL_EPS = 1e-12


@dataclass(frozen=True)
class RenderBuffers:
    """Per-pixel outputs of :func:`render_buffers` for an ``H x W`` image.

    Attributes:
        depth: ``(H, W)`` float64, metres: the camera-frame ``z`` of the visible surface point (not the length
            of the ray); ``0.0`` on background pixels.
        face_id: ``(H, W)`` int64, index of the visible triangle into the faces of the mesh given by
            ``mesh_id``; ``-1`` on background pixels.
        mesh_id: ``(H, W)`` int64, index of the visible mesh in the ``meshes`` argument (the hand-label
            buffer: 0 / 1 for two hands); ``-1`` on background pixels.
        bary: ``(H, W, 3)`` float64, barycentric coordinates of the hit point w.r.t. the three vertices of the
            face (in the face's vertex order); they sum to 1; zeros on background pixels. At a triangle's
            edges they can lie outside ``[0, 1]`` by ``1e-12`` (backends ``"raster"``, ``"numpy"``) or by
            about ``1e-6`` (``"embree"``, whose BVH query runs in float32).
        faces: the ``(F_i, 3)`` int64 face arrays of the rendered meshes, kept so that attributes can be
            interpolated (:func:`hands.render.attributes.interpolate`).
    """

    depth: np.ndarray
    face_id: np.ndarray
    mesh_id: np.ndarray
    bary: np.ndarray
    faces: tuple[np.ndarray, ...]

    @property
    def mask(self) -> np.ndarray:
        """``(H, W)`` bool, True where any mesh is visible."""
        return self.mesh_id >= 0

    @property
    def height(self) -> int:
        return self.depth.shape[0]

    @property
    def width(self) -> int:
        return self.depth.shape[1]

    def face_id_of(self, mesh: int) -> np.ndarray:
        """``(H, W)`` int64 face ids of the pixels showing mesh ``mesh``, ``-1`` elsewhere."""
        return np.where(self.mesh_id == mesh, self.face_id, -1)


def check_intrinsics(K: np.ndarray) -> np.ndarray:
    """Validate a pinhole intrinsic matrix.

    Args:
        K: ``(3, 3)`` intrinsics ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, pixels.

    Returns:
        ``(3, 3)`` float64 copy of ``K``.

    Raises:
        ValueError: wrong shape, last row not ``[0, 0, 1]`` or non-positive focal lengths.
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must have shape (3, 3), got {K.shape}")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0.0:
        raise ValueError(f"K must be upper-triangular with last row [0, 0, 1], got {K.tolist()}")
    if K[0, 0] <= 0.0 or K[1, 1] <= 0.0:
        raise ValueError(f"K must have positive focal lengths, got fx={K[0, 0]}, fy={K[1, 1]}")
    return K


@functools.lru_cache(maxsize=32)
def _camera_rays_cached(k_bytes: bytes, width: int, height: int, orthographic: bool) -> tuple[np.ndarray, np.ndarray]:
    K = np.frombuffer(k_bytes, dtype=np.float64).reshape(3, 3)
    u = np.arange(width, dtype=np.float64)
    v = np.arange(height, dtype=np.float64)
    uu, vv = np.meshgrid(u, v, indexing="xy")
    pix = np.stack([uu.ravel(), vv.ravel(), np.ones(width * height)], axis=1)  # (H*W, 3)
    xy1 = pix @ np.linalg.inv(K).T  # K^-1 [u, v, 1]^T: a point on the plane z = 1
    if orthographic:
        origins = xy1.copy()
        origins[:, 2] = 0.0
        directions = np.zeros_like(xy1)
        directions[:, 2] = 1.0
    else:
        origins = np.zeros_like(xy1)
        directions = xy1
    origins.setflags(write=False)
    directions.setflags(write=False)
    return origins, directions


def camera_rays(K: np.ndarray, width: int, height: int, orthographic: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """One ray per pixel centre, cached per ``(K, width, height, orthographic)``.

    Perspective: every ray starts at the camera centre and the direction of pixel ``(row r, column c)`` is
    ``K^-1 [c, r, 1]`` (pixel centres at integer coordinates, see the module docstring).
    Orthographic (the scaled orthographic camera of Eq. 7.7, ``u = fx x + cx``): rays start at
    ``(K^-1 [c, r, 1])_xy`` on the plane ``z = 0`` and point along ``+z``.
    In both cases the direction's ``z`` component is 1, so the ray parameter ``t`` of a hit is its depth
    (minus the origin's ``z``).

    Args:
        K: ``(3, 3)`` intrinsics, pixels.
        width: image width ``W`` in pixels.
        height: image height ``H`` in pixels.
        orthographic: parallel rays instead of a pinhole.

    Returns:
        ``origins (H*W, 3)`` and ``directions (H*W, 3)``, float64, read-only, row-major pixel order
        (index ``r * W + c``).
    """
    K = check_intrinsics(K)
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got width={width}, height={height}")
    return _camera_rays_cached(K.tobytes(), int(width), int(height), bool(orthographic))


def moller_trumbore(
    origins: np.ndarray, directions: np.ndarray, triangles: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intersection of rays with their triangles (one triangle per ray), float64.

    Args:
        origins: ``(N, 3)`` ray origins.
        directions: ``(N, 3)`` ray directions (not necessarily unit).
        triangles: ``(N, 3, 3)`` triangle corners ``v0, v1, v2``.

    Returns:
        ``t (N,)`` ray parameter of the hit (``origin + t * direction`` lies on the triangle's plane),
        ``bary (N, 3)`` barycentric coordinates w.r.t. ``(v0, v1, v2)`` and ``valid (N,)`` bool, False where
        the ray is parallel to the triangle's plane (there ``t`` and ``bary`` are 0).
    """
    v0, v1, v2 = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    e1 = v1 - v0
    e2 = v2 - v0
    pvec = np.cross(directions, e2)
    det = np.einsum("ij,ij->i", e1, pvec)
    # |det| = |d| |e1 x e2| |cos(angle between d and the normal)|: compare it scale-free
    scale = np.linalg.norm(directions, axis=1) * np.linalg.norm(np.cross(e1, e2), axis=1)
    valid = np.abs(det) > _PARALLEL_EPS * scale
    inv_det = np.where(valid, 1.0 / np.where(valid, det, 1.0), 0.0)
    tvec = origins - v0
    b1 = np.einsum("ij,ij->i", tvec, pvec) * inv_det
    qvec = np.cross(tvec, e1)
    b2 = np.einsum("ij,ij->i", directions, qvec) * inv_det
    t = np.einsum("ij,ij->i", e2, qvec) * inv_det
    bary = np.stack([1.0 - b1 - b2, b1, b2], axis=1)
    bary[~valid] = 0.0
    return t, bary, valid


def available_backends() -> tuple[str, ...]:
    """Ray-casting backends usable in this environment, fastest first."""
    found = []
    if importlib.util.find_spec("embreex") is not None:
        found.append("embree")
    if importlib.util.find_spec("rtree") is not None:
        found.append("trimesh")
    found.append("numpy")
    return tuple(found)


def _first_hit_numpy(
    vertices: np.ndarray, faces: np.ndarray, origins: np.ndarray, directions: np.ndarray, chunk: int = 256
) -> np.ndarray:
    """Brute-force nearest hit (all rays x all faces, in chunks of rays): the dependency-free fallback."""
    tri = vertices[faces]  # (F, 3, 3)
    v0 = tri[:, 0]
    e1 = tri[:, 1] - v0
    e2 = tri[:, 2] - v0
    out = np.full(len(origins), -1, dtype=np.int64)
    for start in range(0, len(origins), chunk):
        o = origins[start : start + chunk, None, :]  # (R, 1, 3)
        d = directions[start : start + chunk, None, :]
        pvec = np.cross(d, e2[None])  # (R, F, 3)
        det = np.einsum("rfk,fk->rf", pvec, e1)
        ok = np.abs(det) > 1e-18
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tvec = o - v0[None]
        b1 = np.einsum("rfk,rfk->rf", tvec, pvec) * inv
        qvec = np.cross(tvec, e1[None])
        b2 = np.einsum("rfk,rfk->rf", np.broadcast_to(d, qvec.shape), qvec) * inv
        t = np.einsum("rfk,fk->rf", qvec, e2) * inv
        hit = ok & (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (t > 0)
        t = np.where(hit, t, np.inf)
        best = np.argmin(t, axis=1)
        any_hit = np.isfinite(t[np.arange(len(best)), best])
        out[start : start + chunk] = np.where(any_hit, best, -1)
    return out


def first_hit(
    vertices: np.ndarray,
    faces: np.ndarray,
    origins: np.ndarray,
    directions: np.ndarray,
    backend: str = "auto",
) -> np.ndarray:
    """Index of the nearest triangle hit by each ray (no back-face culling).

    Args:
        vertices: ``(V, 3)`` float vertex positions.
        faces: ``(F, 3)`` int vertex indices.
        origins: ``(N, 3)`` ray origins.
        directions: ``(N, 3)`` ray directions.
        backend: ``"embree"`` (embreex BVH, float32), ``"trimesh"`` (trimesh's pure-python intersector, needs
            ``rtree``), ``"numpy"`` (brute force, no extra dependency) or ``"auto"`` (the first available);
            ``"raster"`` works on camera images only (:func:`render_buffers`) and is refused here.

    Returns:
        ``(N,)`` int64 face index, ``-1`` where the ray hits nothing.
    """
    if backend not in BACKENDS or backend == "raster":
        choices = tuple(b for b in BACKENDS if b != "raster")
        raise ValueError(f"first_hit backend must be one of {choices} (raster is for render_buffers), got {backend!r}")
    if backend == "auto":
        backend = available_backends()[0]
    if len(faces) == 0 or len(origins) == 0:
        return np.full(len(origins), -1, dtype=np.int64)
    if backend == "numpy":
        return _first_hit_numpy(vertices, faces, origins, directions)

    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
    if backend == "embree":
        from trimesh.ray.ray_pyembree import RayMeshIntersector
    else:
        from trimesh.ray.ray_triangle import RayMeshIntersector
    return np.asarray(RayMeshIntersector(mesh).intersects_first(origins, directions), dtype=np.int64)


def _project(vertices: np.ndarray, K: np.ndarray, orthographic: bool) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates ``(N, 2)`` of points and whether each is usable (in front of a pinhole camera)."""
    if orthographic:
        xy1 = np.concatenate([vertices[:, :2], np.ones((len(vertices), 1))], axis=1)
        return xy1 @ K[:2].T, np.ones(len(vertices), dtype=bool)
    ok = vertices[:, 2] > 1e-9
    z = np.where(ok, vertices[:, 2], 1.0)
    return (vertices @ K.T)[:, :2] / z[:, None], ok


def _pixel_box(uv: np.ndarray, width: int, height: int) -> tuple[int, int, int, int]:
    """Conservative (1 px margin) column/row range ``c0, c1, r0, r1`` of pixel centres inside a 2D box."""
    c0, r0 = np.floor(uv.min(0)).astype(np.int64) - 1
    c1, r1 = np.ceil(uv.max(0)).astype(np.int64) + 1
    return max(c0, 0), min(c1, width - 1), max(r0, 0), min(r1, height - 1)


def _candidate_pixels(
    meshes: list[tuple[np.ndarray, np.ndarray]], K: np.ndarray, width: int, height: int, orthographic: bool
) -> np.ndarray:
    """Flat indices of the pixels inside the union of the meshes' projected bounding boxes."""
    inside = np.zeros((height, width), dtype=bool)
    for vertices, faces in meshes:
        if len(faces) == 0:
            continue
        used = vertices[np.unique(faces)]
        uv, ok = _project(used, K, orthographic)
        if not ok.all():  # part of the mesh is behind the camera: its projection is unbounded
            return np.arange(width * height)
        c0, c1, r0, r1 = _pixel_box(uv, width, height)
        if c0 <= c1 and r0 <= r1:  # (else the mesh projects outside the image)
            inside[r0 : r1 + 1, c0 : c1 + 1] = True
    return np.flatnonzero(inside)


def _first_hit_raster(
    vertices: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    orthographic: bool,
    near: float | None,
    max_pairs: int = 2_000_000,
) -> tuple[np.ndarray, np.ndarray]:
    """Dependency-free visibility: test each face against the pixels of its projected bounding box.

    Returns the flat indices of the hit pixels and the (global) face each one sees.
    """
    n = width * height
    best_t = np.full(n, np.inf)
    best_f = np.full(n, -1, dtype=np.int64)
    if len(faces) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    origins, directions = camera_rays(K, width, height, orthographic)
    uv, ok = _project(vertices, K, orthographic)
    tri_uv, tri_ok = uv[faces], ok[faces].all(1)  # (F, 3, 2), (F,)
    # pixel centres inside each face's projected bounding box (+- 1e-9 px: the float64 test below is exact)
    c0 = np.ceil(tri_uv[..., 0].min(1) - 1e-9).astype(np.int64)
    c1 = np.floor(tri_uv[..., 0].max(1) + 1e-9).astype(np.int64)
    r0 = np.ceil(tri_uv[..., 1].min(1) - 1e-9).astype(np.int64)
    r1 = np.floor(tri_uv[..., 1].max(1) + 1e-9).astype(np.int64)
    # faces reaching behind a pinhole camera project without bound: test them against every pixel
    c0, r0 = np.where(tri_ok, np.maximum(c0, 0), 0), np.where(tri_ok, np.maximum(r0, 0), 0)
    c1, r1 = (
        np.where(tri_ok, np.minimum(c1, width - 1), width - 1),
        np.where(tri_ok, np.minimum(r1, height - 1), height - 1),
    )
    ncol = np.maximum(c1 - c0 + 1, 0)
    counts = ncol * np.maximum(r1 - r0 + 1, 0)
    min_depth = 0.0 if near is None else near
    chunks = np.split(np.arange(len(faces)), np.flatnonzero(np.diff(np.cumsum(counts) // max_pairs)) + 1)
    for chunk in chunks:
        cnt = counts[chunk]
        face = np.repeat(chunk, cnt)
        local = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        pix = (r0[face] + local // ncol[face]) * width + c0[face] + local % ncol[face]
        t, bary, valid = moller_trumbore(origins[pix], directions[pix], vertices[faces[face]])
        depth = origins[pix, 2] + t
        # a tiny tolerance so that pixel centres exactly on a shared edge are not lost to rounding
        hit = valid & (bary >= -1e-12).all(1) & (depth > 0) & (depth >= min_depth)
        pix, face, depth = pix[hit], face[hit], depth[hit]
        order = np.lexsort((depth, pix))  # nearest hit first within each pixel
        first = order[np.r_[True, pix[order][1:] != pix[order][:-1]]] if len(order) else order
        better = depth[first] < best_t[pix[first]]
        best_t[pix[first[better]]] = depth[first[better]]
        best_f[pix[first[better]]] = face[first[better]]
    rays = np.flatnonzero(best_f >= 0)
    return rays, best_f[rays]


def _check_mesh(i: int, vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"meshes[{i}] vertices must have shape (V, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"meshes[{i}] faces must be an integer array of shape (F, 3), got {faces.shape}")
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError(f"meshes[{i}] faces index outside [0, {len(vertices)})")
    return vertices, faces.astype(np.int64)


def render_buffers(
    meshes: Sequence[tuple[np.ndarray, np.ndarray]],
    K: np.ndarray,
    width: int,
    height: int,
    near: float | None = None,
    far: float | None = None,
    orthographic: bool = False,
    backend: str = "auto",
) -> RenderBuffers:
    """Ray-cast depth, face-id, mesh-id (hand label) and barycentric buffers of several meshes.

    All meshes are intersected together and the nearest hit wins, so two interacting hands occlude each other
    correctly. Faces are two-sided (no back-face culling).

    Args:
        meshes: sequence of ``(vertices (V_i, 3) metres, faces (F_i, 3) int)`` in the camera frame (or of
            ``trimesh.Trimesh``).
        K: ``(3, 3)`` pinhole intrinsics, pixels (see the module docstring for the pixel convention).
        width: image width ``W`` in pixels.
        height: image height ``H`` in pixels.
        near: optional near clipping depth in metres: rays start on the plane ``z = near``, so surfaces closer
            than ``near`` are cut away and what lies behind them becomes visible. Orthographic rays start at
            ``z = near`` (default 0).
        far: optional far clipping depth in metres: hits deeper than ``far`` become background.
        orthographic: scaled orthographic camera ``u = fx x + cx`` (Eq. 7.7) instead of a pinhole.
        backend: ``"raster"`` (the default for ``"auto"``): the vectorised z-buffer rasteriser of
            :mod:`hands.render.raster`, float64, no BVH, the fastest (``benchmarks/bench_render.py``);
            ``"numpy"``: every face against the pixels of its projected bounding box by Moller-Trumbore (the
            older dependency-free rasteriser); ``"embree"`` / ``"trimesh"``: ray casting, see :func:`first_hit`.
            All give the same buffers up to pixel centres within rounding of a triangle's edge.

    Returns:
        :class:`RenderBuffers` with ``(H, W)`` ``depth`` (metres, 0 on background), ``face_id``, ``mesh_id``
        (``-1`` on background) and ``(H, W, 3)`` ``bary``.

    Example:
        >>> import trimesh
        >>> box = trimesh.creation.box(extents=(0.2, 0.2, 0.1))  # front face at z = 0.5 once moved
        >>> K = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 31.5], [0.0, 0.0, 1.0]])
        >>> buf = render_buffers([(box.vertices + [0.0, 0.0, 0.55], box.faces)], K, 64, 64)
        >>> float(buf.depth[32, 32]), int(buf.mask.sum()), int(buf.mesh_id[0, 0])
        (0.5, 1600, -1)
    """
    if isinstance(meshes, tuple) and len(meshes) == 2 and isinstance(meshes[0], np.ndarray):
        raise ValueError("meshes must be a sequence of (vertices, faces) pairs, e.g. [(vertices, faces)]")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    pairs = [(m.vertices, m.faces) if hasattr(m, "faces") else m for m in meshes]  # also trimesh.Trimesh
    checked = [_check_mesh(i, v, f) for i, (v, f) in enumerate(pairs)]
    K = check_intrinsics(K)
    origins, directions = camera_rays(K, width, height, orthographic)
    if near is not None:
        if near < 0:
            raise ValueError(f"near must be >= 0, got {near}")
        # shift every origin along its ray to the plane z = near (the direction's z component is 1)
        origins = origins + (near - origins[:, 2:3]) * directions

    n_faces = np.array([len(f) for _, f in checked], dtype=np.int64)
    face_offset = np.concatenate([[0], np.cumsum(n_faces)])
    vert_offset = np.concatenate([[0], np.cumsum([len(v) for v, _ in checked])]).astype(np.int64)
    if checked:
        all_v = np.concatenate([v for v, _ in checked], axis=0)
        all_f = np.concatenate([f + vert_offset[i] for i, (_, f) in enumerate(checked)], axis=0)
    else:
        all_v, all_f = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)

    if backend == "auto":
        backend = "raster"
    if backend == "raster":
        from hands.render.raster import rasterize

        rays, faces_hit, depth, bary = rasterize(all_v, all_f, K, width, height, orthographic, near, far)
        return _buffers(rays, faces_hit, depth, bary, face_offset, checked, width, height)
    if backend == "numpy":
        rays, faces_hit = _first_hit_raster(all_v, all_f, K, width, height, orthographic, near)
    else:
        # only the rays inside the meshes' projected bounding boxes can hit anything
        cand = _candidate_pixels(checked, K, width, height, orthographic)
        hit_face = first_hit(all_v, all_f, origins[cand], directions[cand], backend)
        rays = cand[hit_face >= 0]
        faces_hit = hit_face[hit_face >= 0]
    # float64 re-intersection of each pixel ray with its hit triangle (from the camera centre / z = 0 plane)
    base_origins, _ = camera_rays(K, width, height, orthographic)
    t, bary, valid = moller_trumbore(base_origins[rays], directions[rays], all_v[all_f[faces_hit]])
    depth = base_origins[rays, 2] + t  # direction z == 1
    keep = valid & (depth > 0)
    if near is not None:
        keep &= depth >= near - 1e-9
    if far is not None:
        keep &= depth <= far
    return _buffers(rays[keep], faces_hit[keep], depth[keep], bary[keep], face_offset, checked, width, height)


def _buffers(
    rays: np.ndarray,
    faces_hit: np.ndarray,
    depth: np.ndarray,
    bary: np.ndarray,
    face_offset: np.ndarray,
    checked: list[tuple[np.ndarray, np.ndarray]],
    width: int,
    height: int,
) -> RenderBuffers:
    """Scatter the hits (flat pixel, global face, depth, barycentrics) into :class:`RenderBuffers`."""
    n = width * height
    depth_buf = np.zeros(n)
    face_buf = np.full(n, -1, dtype=np.int64)
    mesh_buf = np.full(n, -1, dtype=np.int64)
    bary_buf = np.zeros((n, 3))
    mesh_of_hit = np.searchsorted(face_offset, faces_hit, side="right") - 1
    depth_buf[rays] = depth
    face_buf[rays] = faces_hit - face_offset[mesh_of_hit]
    mesh_buf[rays] = mesh_of_hit
    bary_buf[rays] = bary
    return RenderBuffers(
        depth=depth_buf.reshape(height, width),
        face_id=face_buf.reshape(height, width),
        mesh_id=mesh_buf.reshape(height, width),
        bary=bary_buf.reshape(height, width, 3),
        faces=tuple(f for _, f in checked),
    )
