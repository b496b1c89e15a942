"""3D hand personalization from a single image (thesis 7.3.1, Eqs. 7.3-7.6) and its robustness (Fig. 7.9).

Four steps, as in the chapter:

1. **Shape and pose initialization** (:func:`fit_keypoints`). The thesis starts from Boukhayma et al. (2019);
   here the caller gives ``init_params`` (MANO-format ``betas (10,)``, ``pose (45,)`` axis-angle, ``global_orient
   (3,)``, ``transl (3,)`` metres, camera frame) and, optionally, ``keypoints_2d (21, 2)`` pixels (the
   :mod:`hands.models.keypoints` order). With keypoints, the parameters are refined by the batched
   Levenberg-Marquardt solver :func:`hands.fitting.solve` on the 2-D reprojection error plus L2 priors on
   ``betas`` and ``pose``; without, ``init_params`` are used as they are (the regressor's output).
2. **Non-rigid refinement** (:func:`silhouette_icp`): 20 ICP iterations on the vertices themselves. Boundary
   vertices ``V_bar`` = visible vertices on a contour edge (one adjacent face toward the camera, one away, or an
   open edge) that project within 1.5 px of the rendered silhouette's boundary. Each gets the nearest silhouette
   boundary pixel whose Sobel normal ``n(p)`` (outward, ``-grad mask / |grad mask|``) satisfies
   ``n(p)^T Pi(n(v)) > eta`` (Eq. 7.3, ``Pi(n(v))`` = the image-plane direction of the vertex normal,
   normalised), kept only if closer than ``delta = 4 %`` of ``max(H, W)`` (Eq. 7.4). Eq. 7.5 is then minimised
   over the displacements ``d = V - V0`` by one Gauss-Newton step (the projection linearised at ``V0``; the
   correspondences change every iteration anyway), a sparse linear solve. Deviation, written down: the thesis's
   regulariser compares 3-D edge vectors (metres) with a pixel data term and no weight; here the edge differences
   are converted to pixels with ``fx / mean depth`` so that the two terms share a unit and the weight
   ``w_smooth = 1`` of the thesis means something; a tiny ``damping * |d|^2`` (pixels^2) removes the null space
   of rigid motions along the viewing rays.
3. **Partial texture** (:func:`extract_partial_texture`): a vertex is visible when the rendered depth in the
   3x3 pixels around its projection reaches ``z_v - visibility_tol_m`` on some hand pixel (or holds no hand pixel:
   the vertex projects just outside the silhouette); a triangle
   is fully visible when its three vertices are and it faces the camera (an edge-on or back-facing triangle has
   no usable colour). Every atlas texel on a fully visible triangle takes the bilinear image colour at the
   projection of its 3-D point (the texel's barycentrics on that triangle). Other texels are unset. The partial
   texture is not shading-normalised (the thesis's 7.2.3 step is helper tex's :mod:`.canonical`).
4. **Appearance parameters** (:func:`fit_alpha`, Eq. 7.6): ``argmin_alpha sum_valid (t_i - t(alpha)_i)^2 +
   w_reg |alpha|^2`` with ``t(alpha) = mean + Phi alpha`` (Eq. 7.2, ``alpha`` in the components' raw units as in
   the thesis), solved in closed form on the valid texel channels.

:func:`direct_projection` is the baseline of Fig. 7.9: the partial texture of a mesh, no model.
:func:`robustness` renders a known textured hand (ground truth from the PCA plus optional off-model detail), adds
noise / occluders, and scores the model fit and direct projection against the truth; :func:`plot_robustness`
draws the Fig. 7.9-style picture.

Conventions: images ``(H, W, 3)`` uint8 (or float in ``[0, 1]``), pixel ``(row r, column c)`` has its centre at
``(u, v) = (c, r)`` (:mod:`hands.models.camera`); textures ``(S, S, 3)`` float32 RGB in ``[0, 1]`` in the right
hand's UV atlas, row 0 = ``v = 1`` (:mod:`.atlas`). The atlas lookup ``atlas = (face (S, S) int64, -1 outside the
atlas; bary (S, S, 3) float64)`` is the right hand's, from :func:`hands.papers.html.atlas.texel_faces` unless given;
for a left hand (the mirrored built-in, whose faces are the right's with corners 1 and 2 swapped) the barycentrics
are swapped alike inside, so one UV space serves both hands.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from hands.errors import HandsError

__all__ = [
    "PersonalizeConfig",
    "RobustnessResult",
    "boundary_distance_px",
    "boundary_normals",
    "degrade",
    "direct_projection",
    "extract_partial_texture",
    "fit_alpha",
    "fit_keypoints",
    "personalize",
    "plot_robustness",
    "render_textured",
    "robustness",
    "silhouette_correspondences",
    "silhouette_icp",
    "texel_points",
]

PARAM_KEYS = ("betas", "pose", "global_orient", "transl")


@dataclass(frozen=True)
class PersonalizeConfig:
    """Settings of :func:`personalize` (defaults: the thesis's values where it gives them).

    Attributes:
        eta: normal-compatibility threshold of Eq. 7.3 (cosine, 0.8).
        delta_frac: correspondence distance threshold of Eq. 7.4 as a fraction of ``max(H, W)`` (0.04).
        icp_iterations: ICP iterations of the non-rigid refinement (20).
        w_smooth: weight of Eq. 7.5's edge regulariser (1, the thesis's implicit weight; pixels^2, see module doc).
        damping: ``|d|^2`` weight (pixels^2) that fixes the null space of Eq. 7.5's linear step.
        w_reg: Tikhonov weight of Eq. 7.6 (texture units^2 per unit alpha^2); the thesis gives no value: 0.03
            was the best of {1e-3, 1e-2, 3e-2, 0.1} on :func:`robustness` with occluders (tiny PCA, 64 px).
        visibility_tol_m: depth tolerance of the vertex visibility test, metres.
        boundary_px: boundary vertices must project this close to the rendered silhouette's boundary, pixels.
        fit_iterations: LM iterations of the keypoint fit (step 1; only with ``keypoints_2d``).
        w_pose_prior: L2 prior weight on the articulation (per radian, against pixel residuals).
        w_shape_prior: L2 prior weight on ``betas``.
    """

    eta: float = 0.8
    delta_frac: float = 0.04
    icp_iterations: int = 20
    w_smooth: float = 1.0
    damping: float = 1e-4
    w_reg: float = 0.03
    visibility_tol_m: float = 0.005
    boundary_px: float = 1.5
    fit_iterations: int = 30
    w_pose_prior: float = 1.0
    w_shape_prior: float = 1.0

    def __post_init__(self) -> None:
        if not -1.0 <= self.eta < 1.0:
            raise HandsError(f"personalize: eta must lie in [-1, 1), got {self.eta}")
        for name in ("delta_frac", "visibility_tol_m", "boundary_px"):
            if not getattr(self, name) > 0:
                raise HandsError(f"personalize: {name} must be > 0, got {getattr(self, name)}")
        for name in ("w_smooth", "damping", "w_reg", "w_pose_prior", "w_shape_prior"):
            if not getattr(self, name) >= 0:
                raise HandsError(f"personalize: {name} must be >= 0, got {getattr(self, name)}")
        for name in ("icp_iterations", "fit_iterations"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 0:
                raise HandsError(f"personalize: {name} must be an int >= 0, got {getattr(self, name)}")


def _config(config: PersonalizeConfig | Mapping[str, Any] | None) -> PersonalizeConfig:
    if config is None:
        return PersonalizeConfig()
    if isinstance(config, PersonalizeConfig):
        return config
    if isinstance(config, Mapping):
        known = {f.name for f in fields(PersonalizeConfig)}
        unknown = sorted(set(config) - known)
        if unknown:
            raise HandsError(f"personalize: unknown config keys {unknown} (known: {sorted(known)})")
        return PersonalizeConfig(**dict(config))
    raise HandsError(f"personalize: config must be a PersonalizeConfig, a mapping or None, got {type(config)}")


# ------------------------------------------------------------------------------------------------ inputs
def _check_image(image: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 or float in ``[0, 1]`` -> float64 in ``[0, 1]``."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise HandsError(f"personalize: image must be (H, W, 3), got {image.shape}")
    if image.dtype == np.uint8:
        return image.astype(np.float64) / 255.0
    if not np.issubdtype(image.dtype, np.floating):
        raise HandsError(f"personalize: image must be uint8 or float in [0, 1], got {image.dtype}")
    return image.astype(np.float64)


def _check_k(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[2, 2] != 1.0 or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise HandsError(f"personalize: K must be a finite (3, 3) pinhole matrix with fx, fy > 0, got {K.tolist()}")
    return K


def _check_params(params: Mapping[str, Any]) -> dict[str, np.ndarray]:
    if not isinstance(params, Mapping):
        raise HandsError(f"personalize: params must be a mapping with keys {PARAM_KEYS}, got {type(params)}")
    out = {}
    for key, n in zip(PARAM_KEYS, (None, 45, 3, 3), strict=True):
        if key not in params:
            raise HandsError(f"personalize: params lack {key!r} (need {PARAM_KEYS})")
        a = np.asarray(params[key], dtype=np.float64).reshape(-1)
        if (n is not None and a.shape != (n,)) or not np.all(np.isfinite(a)):
            raise HandsError(f"personalize: params[{key!r}] must be finite ({n or 'K'},), got shape {a.shape}")
        out[key] = a
    if "vertices" in params and params["vertices"] is not None:
        out["vertices"] = np.asarray(params["vertices"], dtype=np.float64)
    return out


def _posed_vertices(hand_model: Any, params: Mapping[str, np.ndarray]) -> np.ndarray:
    """``(V, 3)`` float64 camera-frame vertices of ``params`` (``params["vertices"]`` when present), metres."""
    if params.get("vertices") is not None:
        v = np.asarray(params["vertices"], dtype=np.float64)
        if v.shape != (hand_model.n_vertices, 3):
            raise HandsError(f"personalize: params['vertices'] must be ({hand_model.n_vertices}, 3), got {v.shape}")
        return v
    import torch

    dt = hand_model.v_template.dtype
    with torch.no_grad():
        out = hand_model(**{k: torch.as_tensor(params[k], dtype=dt)[None] for k in PARAM_KEYS})
    return out.vertices[0].double().numpy()


def _faces(hand_model: Any) -> np.ndarray:
    return np.asarray(hand_model.faces.cpu().numpy(), dtype=np.int64)


def _atlas(hand_model: Any, S: int, atlas: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
    """The texel lookup ``(face (S, S) int64, -1 outside; bary (S, S, 3) float64)``, checked."""
    if atlas is None:
        from hands.papers.html.atlas import texel_faces

        atlas = texel_faces(S)
    face, bary = (np.asarray(a) for a in atlas[:2])
    if face.shape != (S, S) or bary.shape != (S, S, 3):
        raise HandsError(f"personalize: atlas must be (face (S, S), bary (S, S, 3)) for S={S}, got {face.shape}")
    if face.max() >= len(hand_model.faces):
        raise HandsError("personalize: atlas face ids exceed the hand model's faces")
    bary = bary.astype(np.float64)
    if getattr(hand_model, "side", "right") == "left":
        bary = bary[..., [0, 2, 1]]  # the mirrored hand's faces are the right's with corners 1 and 2 swapped
    return face.astype(np.int64), bary


def texel_points(vertices: np.ndarray, faces: np.ndarray, atlas: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """3-D point of every atlas texel on a mesh: ``sum_k bary_k v[faces[face, k]]``.

    Args:
        vertices: ``(V, 3)`` vertices, metres.
        faces: ``(F, 3)`` int faces of the same hand as the atlas (for a left hand, the lookup of :func:`_atlas`).
        atlas: ``(face (S, S), bary (S, S, 3))``.

    Returns:
        ``(S, S, 3)`` float64 points, metres (zeros outside the atlas).
    """
    face, bary = atlas
    inside = face >= 0
    out = np.zeros(face.shape + (3,))
    out[inside] = np.einsum("nk,nki->ni", bary[inside], np.asarray(vertices, np.float64)[faces[face[inside]]])
    return out


# ------------------------------------------------------------------------------------------------ geometry
def _project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``(N, 3)`` camera-frame metres -> ``(N, 2)`` pixels ``(u, v)`` (:func:`hands.models.camera.project`)."""
    from hands.models.camera import project

    return project(points, K)


def _project_jacobian(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``(N, 2, 3)`` derivative of the pinhole projection at ``points (N, 3)``, pixels per metre."""
    x, y, z = points.T
    fx, s, fy = K[0, 0], K[0, 1], K[1, 1]
    j = np.zeros((len(points), 2, 3))
    j[:, 0, 0] = fx / z
    j[:, 0, 1] = s / z
    j[:, 0, 2] = -(fx * x + s * y) / z**2
    j[:, 1, 1] = fy / z
    j[:, 1, 2] = -fy * y / z**2
    return j


def _render(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, height: int, width: int) -> Any:
    from hands.render import render_buffers

    return render_buffers([(vertices, faces)], K, width, height)


def _mask_boundary(mask: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool: foreground pixels with a background 4-neighbour (outside the image counts as background)."""
    m = np.pad(mask, 1, constant_values=False)
    inner = m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
    return mask & ~inner


def boundary_normals(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Silhouette boundary pixels and their 2-D outward normals by Sobel filtering (the ``n(p)`` of Eq. 7.3).

    Args:
        mask: ``(H, W)`` bool hand silhouette.

    Returns:
        ``pixels (P, 2)`` float64 ``(u, v)`` = (column, row) of the boundary pixels (foreground pixels with a
        background 4-neighbour) and ``normals (P, 2)`` float64 unit outward normals ``-grad(mask) / |grad|``
        (``u`` right, ``v`` down); boundary pixels with a zero gradient are dropped.
    """
    from scipy import ndimage

    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise HandsError(f"personalize: mask must be (H, W) bool, got {mask.shape}")
    f = mask.astype(np.float64)
    gu = ndimage.sobel(f, axis=1, mode="constant")  # d/du (columns)
    gv = ndimage.sobel(f, axis=0, mode="constant")  # d/dv (rows)
    rows, cols = np.nonzero(_mask_boundary(mask))
    g = -np.stack([gu[rows, cols], gv[rows, cols]], axis=1)
    norm = np.linalg.norm(g, axis=1)
    keep = norm > 1e-9
    pixels = np.stack([cols, rows], axis=1).astype(np.float64)[keep]
    return pixels, g[keep] / norm[keep, None]


def _vertex_visibility(
    vertices: np.ndarray, K: np.ndarray, depth: np.ndarray, hit: np.ndarray, tol: float
) -> np.ndarray:
    """``(V,)`` bool: some hand pixel of the 3x3 around the projection reaches ``z - tol`` (module doc)."""
    h, w = depth.shape
    uv = _project(vertices, K)
    c = np.rint(uv[:, 0]).astype(np.int64)
    r = np.rint(uv[:, 1]).astype(np.int64)
    inside = (c >= 0) & (c < w) & (r >= 0) & (r < h) & (vertices[:, 2] > 0)
    far = np.where(hit, depth, -np.inf)
    far = np.pad(far, 1, constant_values=-np.inf)
    best = np.full(len(vertices), -np.inf)
    cc, rr = np.clip(c, 0, w - 1), np.clip(r, 0, h - 1)
    for dr in (0, 1, 2):
        for dc in (0, 1, 2):
            best = np.maximum(best, far[rr + dr, cc + dc])
    return inside & ((best >= vertices[:, 2] - tol) | (best == -np.inf))


def _front_facing(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(F,)`` bool: the face's outward normal points toward the camera (origin)."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return np.einsum("fi,fi->f", n, tri.mean(1)) < 0


def _edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges ``(E, 2)`` and, per edge, its two faces ``(E, 2)`` (``-1`` for an open edge)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    fid = np.tile(np.arange(len(faces)), 3)
    e = np.sort(e, axis=1)
    order = np.lexsort((e[:, 1], e[:, 0]))
    e, fid = e[order], fid[order]
    uniq, start, count = np.unique(e, axis=0, return_index=True, return_counts=True)
    adj = np.full((len(uniq), 2), -1, dtype=np.int64)
    adj[:, 0] = fid[start]
    two = count >= 2
    adj[two, 1] = fid[start[two] + 1]
    return uniq, adj


def _boundary_vertices(
    vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, buffers: Any, cfg: PersonalizeConfig
) -> np.ndarray:
    """Indices of the boundary vertices ``V_bar`` (module doc, step 2), int64 ascending."""
    from scipy import ndimage

    edges, adj = _edges(faces)
    front = _front_facing(vertices, faces)
    f0 = front[adj[:, 0]]
    f1 = np.where(adj[:, 1] >= 0, front[np.maximum(adj[:, 1], 0)], ~f0)
    contour = np.zeros(len(vertices), dtype=bool)
    contour[edges[f0 != f1].reshape(-1)] = True
    mask = buffers.mask
    visible = _vertex_visibility(vertices, K, buffers.depth, mask, cfg.visibility_tol_m)
    dist = ndimage.distance_transform_edt(~_mask_boundary(mask))
    uv = _project(vertices, K)
    h, w = mask.shape
    c = np.clip(np.rint(uv[:, 0]).astype(np.int64), 0, w - 1)
    r = np.clip(np.rint(uv[:, 1]).astype(np.int64), 0, h - 1)
    near = dist[r, c] <= cfg.boundary_px
    return np.flatnonzero(contour & visible & near)


def silhouette_correspondences(
    vertices: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    mask: np.ndarray,
    config: PersonalizeConfig | Mapping[str, Any] | None = None,
) -> dict[str, np.ndarray]:
    """Boundary vertices and their silhouette correspondences, Eqs. 7.3-7.4.

    Args:
        vertices: ``(V, 3)`` camera-frame vertices, metres.
        faces: ``(F, 3)`` int faces (outward counter-clockwise).
        K: ``(3, 3)`` pinhole intrinsics, pixels.
        mask: ``(H, W)`` bool target silhouette.
        config: ``eta``, ``delta_frac``, ``visibility_tol_m``, ``boundary_px`` are used.

    Returns:
        ``boundary (N,)`` int64 vertex ids ``V_bar``; ``uv (N, 2)`` their projections, pixels; ``vnormal (N, 2)``
        unit ``Pi(n(v))``; ``target (N, 2)`` the matched pixel ``p_bar`` (NaN where none); ``valid (N,)`` bool
        (``c_bar != empty``: a compatible pixel exists and is closer than ``delta``); ``delta`` the threshold, px.
    """
    from hands.render import vertex_normals

    cfg = _config(config)
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    K = _check_k(K)
    mask = np.asarray(mask, dtype=bool)
    h, w = mask.shape
    buffers = _render(vertices, faces, K, h, w)
    ids = _boundary_vertices(vertices, faces, K, buffers, cfg)
    uv = _project(vertices[ids], K)
    n3 = vertex_normals(vertices, faces)[ids]
    n2 = np.einsum("nij,nj->ni", _project_jacobian(vertices[ids], K), n3)
    n2 /= np.maximum(np.linalg.norm(n2, axis=1, keepdims=True), 1e-12)
    pix, pn = boundary_normals(mask)
    delta = cfg.delta_frac * max(h, w)
    target = np.full((len(ids), 2), np.nan)
    valid = np.zeros(len(ids), dtype=bool)
    if len(ids) and len(pix):
        d2 = ((uv[:, None, :] - pix[None]) ** 2).sum(-1)  # (N, P)
        compatible = n2 @ pn.T > cfg.eta  # Eq. 7.3's constraint
        d2 = np.where(compatible, d2, np.inf)
        best = d2.argmin(1)
        dist = np.sqrt(d2[np.arange(len(ids)), best])
        valid = dist < delta  # Eq. 7.4
        target[valid] = pix[best[valid]]
    return {"boundary": ids, "uv": uv, "vnormal": n2, "target": target, "valid": valid, "delta": np.float64(delta)}


def _neighbour_matrix(faces: np.ndarray, n_vertices: int) -> Any:
    """Sparse ``(2E, V)`` rows ``sqrt(1/|N_j|) (e_j - e_k)`` for every directed edge ``(j, k)`` (Eq. 7.5)."""
    from scipy import sparse

    edges, _ = _edges(faces)
    directed = np.concatenate([edges, edges[:, ::-1]])
    deg = np.bincount(directed[:, 0], minlength=n_vertices).astype(np.float64)
    wgt = np.sqrt(1.0 / deg[directed[:, 0]])
    rows = np.repeat(np.arange(len(directed)), 2)
    cols = directed.reshape(-1)
    vals = np.stack([wgt, -wgt], axis=1).reshape(-1)
    return sparse.csr_matrix((vals, (rows, cols)), shape=(len(directed), n_vertices))


def silhouette_icp(
    vertices: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    mask: np.ndarray,
    config: PersonalizeConfig | Mapping[str, Any] | None = None,
) -> tuple[np.ndarray, list[dict[str, float]]]:
    """Non-rigid silhouette ICP, Eqs. 7.3-7.5 (module doc, step 2).

    Args:
        vertices: ``(V, 3)`` camera-frame start vertices ``V = V0``, metres.
        faces: ``(F, 3)`` int faces.
        K: ``(3, 3)`` pinhole intrinsics, pixels.
        mask: ``(H, W)`` bool target silhouette.
        config: ``icp_iterations``, ``w_smooth``, ``damping`` and the correspondence settings.

    Returns:
        ``(V, 3)`` float64 refined vertices, and per iteration ``{"boundary": |V_bar|, "matched": n,
        "data_px2": mean squared correspondence distance before the step}``.
    """
    from scipy import sparse
    from scipy.sparse.linalg import spsolve

    cfg = _config(config)
    v = np.array(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    K = _check_k(K)
    n = len(v)
    lap = _neighbour_matrix(faces, n)
    lap = (lap.T @ lap).tocsr()  # sum_j 1/|N_j| sum_k |d_j - d_k|^2 = d^T (D^T D) d per coordinate
    history = []
    for _ in range(int(cfg.icp_iterations)):
        corr = silhouette_correspondences(v, faces, K, mask, cfg)
        ids, ok = corr["boundary"], corr["valid"]
        nb = max(len(ids), 1)
        m_ids = ids[ok]
        res0 = corr["uv"][ok] - corr["target"][ok]  # (M, 2) pixels
        history.append(
            {
                "boundary": float(len(ids)),
                "matched": float(ok.sum()),
                "data_px2": float((res0**2).sum(1).mean()) if ok.any() else 0.0,
            }
        )
        if not ok.any():
            break
        s2 = (K[0, 0] / float(np.mean(v[:, 2]))) ** 2  # (pixels per metre)^2 at the mean depth
        jac = _project_jacobian(v[m_ids], K)  # (M, 2, 3)
        jtj = np.einsum("mai,maj->mij", jac, jac) / nb  # (M, 3, 3)
        jtr = np.einsum("mai,ma->mi", jac, res0) / nb  # (M, 3)
        rows = (3 * m_ids[:, None, None] + np.arange(3)[None, :, None]).repeat(3, 2)
        cols = (3 * m_ids[:, None, None] + np.arange(3)[None, None, :]).repeat(3, 1)
        data = sparse.csr_matrix((jtj.reshape(-1), (rows.reshape(-1), cols.reshape(-1))), shape=(3 * n, 3 * n))
        reg = sparse.kron(lap, sparse.identity(3), format="csr") * (cfg.w_smooth * s2)
        damp = sparse.identity(3 * n, format="csr") * (cfg.damping * s2)
        g = np.zeros(3 * n)
        g.reshape(n, 3)[m_ids] = jtr
        d = -spsolve((data + reg + damp).tocsc(), g)
        v = v + d.reshape(n, 3)  # V0 <- V for the next iteration
    return v, history


def boundary_distance_px(rendered: np.ndarray, target: np.ndarray) -> float:
    """Symmetric mean distance between two silhouettes' boundary pixels (chamfer), pixels.

    Args:
        rendered: ``(H, W)`` bool silhouette.
        target: ``(H, W)`` bool silhouette.

    Returns:
        ``(mean_{p in B(a)} d(p, B(b)) + mean_{p in B(b)} d(p, B(a))) / 2`` with ``B`` the boundary pixels;
        ``inf`` when either is empty.
    """
    from scipy import ndimage

    ba, bb = _mask_boundary(np.asarray(rendered, bool)), _mask_boundary(np.asarray(target, bool))
    if not ba.any() or not bb.any():
        return float("inf")
    da = ndimage.distance_transform_edt(~bb)[ba].mean()
    db = ndimage.distance_transform_edt(~ba)[bb].mean()
    return float((da + db) / 2.0)


# ------------------------------------------------------------------------------------------------ texture
def _sample_image(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear colours ``(N, 3)`` of ``image (H, W, 3)`` at ``uv (N, 2)`` pixels (centres at integers, clamped)."""
    h, w = image.shape[:2]
    x = np.clip(uv[:, 0], 0.0, w - 1.0)
    y = np.clip(uv[:, 1], 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.int64), max(h - 2, 0))
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bottom = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def extract_partial_texture(
    image: np.ndarray,
    K: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    atlas: tuple[np.ndarray, np.ndarray],
    visibility_tol_m: float = 0.005,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Partial texture from the fully visible triangles (module doc, step 3).

    Args:
        image: ``(H, W, 3)`` uint8 or float in ``[0, 1]``.
        K: ``(3, 3)`` pinhole intrinsics, pixels.
        vertices: ``(V, 3)`` camera-frame vertices, metres.
        faces: ``(F, 3)`` int faces.
        atlas: ``(face (S, S) int64, -1 outside; bary (S, S, 3))`` texel lookup of this mesh's faces (for a left
            hand the swapped one, as :func:`personalize` passes it).
        visibility_tol_m: vertex visibility depth tolerance, metres.

    Returns:
        ``texture (S, S, 3)`` float32 in ``[0, 1]`` (0 where unset), ``mask (S, S)`` bool (set texels), and
        ``fully_visible (F,)`` bool (the triangles the texels were taken from).
    """
    img = _check_image(image)
    K = _check_k(K)
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    face, bary = atlas
    h, w = img.shape[:2]
    buffers = _render(vertices, faces, K, h, w)
    vis = _vertex_visibility(vertices, K, buffers.depth, buffers.mask, visibility_tol_m)
    fully = vis[faces].all(1) & _front_facing(vertices, faces)
    texel = (face >= 0) & fully[np.maximum(face, 0)]
    points = texel_points(vertices, faces, atlas)[texel]
    uv = _project(points, K)
    inside = (uv[:, 0] >= -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < h - 0.5)
    rr, cc = np.nonzero(texel)
    texel[rr[~inside], cc[~inside]] = False
    texture = np.zeros(face.shape + (3,), dtype=np.float32)
    texture[texel] = _sample_image(img, uv[inside]).astype(np.float32)
    return texture, texel, fully


def _pca_arrays(pca: Any) -> tuple[np.ndarray, np.ndarray]:
    """``mean (S*S*3,)`` float64 and ``components (k, S*S*3)`` float64 of a :class:`TexturePCA`."""
    mean = np.asarray(pca.mean, dtype=np.float64)
    comp = np.asarray(pca.components, dtype=np.float64)
    if mean.ndim != 3 or mean.shape[0] != mean.shape[1] or mean.shape[2] != 3 or comp.ndim != 2:
        raise HandsError(f"personalize: pca needs mean (S, S, 3) and components (k, S*S*3), got {mean.shape}")
    if comp.shape[1] != mean.size:
        raise HandsError(f"personalize: pca components {comp.shape} do not match mean {mean.shape}")
    return mean.reshape(-1), comp


def _decode(pca: Any, alpha: np.ndarray) -> np.ndarray:
    mean, comp = _pca_arrays(pca)
    s = int(np.asarray(pca.mean).shape[0])
    return (mean + alpha @ comp).reshape(s, s, 3)


def fit_alpha(pca: Any, texture: np.ndarray, valid: np.ndarray, w_reg: float) -> np.ndarray:
    """Texture parameters by Tikhonov-regularised least squares on the valid texels, Eq. 7.6.

    ``alpha = (Phi_v^T Phi_v + w_reg I)^-1 Phi_v^T (t_v - mean_v)`` over the valid texel channels ``v``.

    Args:
        pca: a :class:`hands.papers.html.pca.TexturePCA` (``mean (S, S, 3)``, ``components (k, S*S*3)``).
        texture: ``(S, S, 3)`` target texture ``t^trgt`` (values at invalid texels are ignored).
        valid: ``(S, S)`` bool, the set texels (``t_i != empty``).
        w_reg: Tikhonov weight ``>= 0`` (0 = plain least squares, needs ``Phi_v`` of full column rank).

    Returns:
        ``(k,)`` float64 ``alpha``.
    """
    mean, comp = _pca_arrays(pca)
    s = int(np.asarray(pca.mean).shape[0])
    texture = np.asarray(texture, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if texture.shape != (s, s, 3) or valid.shape != (s, s):
        raise HandsError(f"fit_alpha: texture must be ({s}, {s}, 3) and valid ({s}, {s}), got {texture.shape}")
    if not w_reg >= 0:
        raise HandsError(f"fit_alpha: w_reg must be >= 0, got {w_reg}")
    sel = np.repeat(valid.reshape(-1), 3)
    phi = comp[:, sel].T  # (n_valid * 3, k)
    a = phi.T @ phi + w_reg * np.eye(comp.shape[0])
    b = phi.T @ (texture.reshape(-1)[sel] - mean[sel])
    try:
        return np.linalg.solve(a, b)
    except np.linalg.LinAlgError as exc:
        raise HandsError("fit_alpha: singular system (too few valid texels for w_reg = 0)") from exc


# ------------------------------------------------------------------------------------------------ step 1
def fit_keypoints(
    hand_model: Any,
    K: np.ndarray,
    keypoints_2d: np.ndarray,
    init_params: Mapping[str, Any],
    config: PersonalizeConfig | Mapping[str, Any] | None = None,
) -> dict[str, np.ndarray]:
    """MANO-format fit to 2-D keypoints by the batched LM (:func:`hands.fitting.solve`), step 1.

    Minimises ``sum_j |Pi(k_j(x)) - k2d_j|^2 + w_pose^2 |pose|^2 + w_shape^2 |betas|^2`` (pixels^2) over
    ``x = (betas, pose, global_orient, transl)``, started at ``init_params``.

    Args:
        hand_model: a :class:`hands.models.hand_model.HandModel` (axis-angle pose space).
        K: ``(3, 3)`` pinhole intrinsics, pixels.
        keypoints_2d: ``(21, 2)`` pixel targets (NaN rows are ignored).
        init_params: the start (keys ``betas``, ``pose``, ``global_orient``, ``transl``).
        config: ``fit_iterations``, ``w_pose_prior``, ``w_shape_prior``.

    Returns:
        The fitted parameters (same keys, float64 numpy).
    """
    import torch

    from hands.fitting import solve

    cfg = _config(config)
    K = _check_k(K)
    p0 = _check_params(init_params)
    kp = np.asarray(keypoints_2d, dtype=np.float64)
    if kp.shape != (21, 2):
        raise HandsError(f"fit_keypoints: keypoints_2d must be (21, 2) pixels, got {kp.shape}")
    ok = np.all(np.isfinite(kp), axis=1)
    if ok.sum() < 4:
        raise HandsError("fit_keypoints: need at least 4 finite keypoints")
    nb = len(p0["betas"])
    sizes = [nb, 45, 3, 3]
    x0 = torch.as_tensor(np.concatenate([p0[k] for k in PARAM_KEYS]), dtype=torch.float64)[None]
    model = hand_model if hand_model.v_template.dtype == torch.float64 else copy.deepcopy(hand_model).double()
    k_t = torch.as_tensor(K)
    target = torch.as_tensor(kp[ok])
    idx = torch.as_tensor(np.flatnonzero(ok))

    def residuals(x: torch.Tensor) -> torch.Tensor:
        betas, pose, go, tr = torch.split(x, sizes, dim=1)
        out = model(betas=betas, pose=pose, global_orient=go, transl=tr)
        uvw = out.keypoints[:, idx] @ k_t.T
        r = (uvw[..., :2] / uvw[..., 2:3] - target).reshape(x.shape[0], -1)
        return torch.cat([r, cfg.w_pose_prior * pose, cfg.w_shape_prior * betas], dim=1)

    res = solve(residuals, x0, iterations=int(cfg.fit_iterations), jacobian="forward")
    parts = torch.split(res.x[0], sizes)
    return {k: p.numpy().copy() for k, p in zip(PARAM_KEYS, parts, strict=True)}


# ------------------------------------------------------------------------------------------------ entry points
def personalize(
    image: np.ndarray,
    mask: np.ndarray,
    K: np.ndarray,
    pca: Any,
    hand_model: Any,
    init_params: Mapping[str, Any],
    config: PersonalizeConfig | Mapping[str, Any] | None = None,
    atlas: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Personalized hand (shape, pose, refined mesh, complete texture) from one image, thesis 7.3.1.

    Args:
        image: ``(H, W, 3)`` uint8 (or float in ``[0, 1]``) RGB image.
        mask: ``(H, W)`` bool hand silhouette (segmentation; a green screen in the thesis).
        K: ``(3, 3)`` pinhole intrinsics, pixels.
        pca: the texture model :class:`hands.papers.html.pca.TexturePCA` (``mean (S, S, 3)``, ``components``).
        hand_model: :class:`hands.models.hand_model.HandModel` of the hand in the image (right, or a left one:
            the same UV atlas serves both).
        init_params: start ``betas (K,)``, ``pose (45,)``, ``global_orient (3,)``, ``transl (3,)`` (metres,
            camera frame) and optionally ``keypoints_2d (21, 2)`` pixels (then step 1 fits them first).
        config: :class:`PersonalizeConfig` or a mapping of its fields (None: the defaults).
        atlas: optional texel lookup (module doc); default :func:`hands.papers.html.atlas.texel_faces`.

    Returns:
        ``params`` (the fitted ``betas``, ``pose``, ``global_orient``, ``transl`` and ``vertices (V, 3)`` the
        non-rigidly refined mesh, metres, plus ``icp`` the per-iteration history), ``alpha (k,)`` float64,
        ``texture (S, S, 3)`` float32 = ``t(alpha)`` clipped to ``[0, 1]``, ``partial_texture (S, S, 3)``
        float32 and ``partial_mask (S, S)`` bool.
    """
    cfg = _config(config)
    K = _check_k(K)
    img = _check_image(image)
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != img.shape[:2]:
        raise HandsError(f"personalize: mask {mask.shape} must match the image {img.shape[:2]}")
    if not mask.any():
        raise HandsError("personalize: the mask is empty")
    s = int(np.asarray(pca.mean).shape[0])
    atlas = _atlas(hand_model, s, atlas)
    params = _check_params(init_params)
    kp = init_params.get("keypoints_2d") if isinstance(init_params, Mapping) else None
    if kp is not None:
        params = fit_keypoints(hand_model, K, kp, params, cfg)
    faces = _faces(hand_model)
    vertices = _posed_vertices(hand_model, {k: params[k] for k in PARAM_KEYS})
    vertices, history = silhouette_icp(vertices, faces, K, mask, cfg)
    partial, valid, _ = extract_partial_texture(img, K, vertices, faces, atlas, cfg.visibility_tol_m)
    if not valid.any():
        raise HandsError("personalize: no texel is visible (the mesh does not project into the image)")
    alpha = fit_alpha(pca, partial, valid, cfg.w_reg)
    texture = np.clip(_decode(pca, alpha), 0.0, 1.0).astype(np.float32)
    out = {k: params[k] for k in PARAM_KEYS}
    out["vertices"] = vertices
    out["icp"] = history
    return out, alpha, texture, partial, valid


def direct_projection(
    image: np.ndarray,
    K: np.ndarray,
    params: Mapping[str, Any],
    hand_model: Any,
    S: int,
    atlas: tuple[np.ndarray, np.ndarray] | None = None,
    visibility_tol_m: float = 0.005,
) -> tuple[np.ndarray, np.ndarray]:
    """Texture by projecting the image onto the mesh of ``params``, no model (the baseline of Fig. 7.9).

    Args:
        image: ``(H, W, 3)`` uint8 (or float in ``[0, 1]``).
        K: ``(3, 3)`` pinhole intrinsics, pixels.
        params: ``betas``, ``pose``, ``global_orient``, ``transl`` (and optionally ``vertices (V, 3)``, used
            instead of the model's mesh).
        hand_model: :class:`hands.models.hand_model.HandModel`.
        S: texture size (texels).
        atlas: optional texel lookup (module doc).
        visibility_tol_m: vertex visibility tolerance, metres.

    Returns:
        ``texture (S, S, 3)`` float32 (0 where unset) and ``mask (S, S)`` bool of the set texels.
    """
    p = _check_params(params)
    vertices = _posed_vertices(hand_model, p)
    tex, valid, _ = extract_partial_texture(
        image, K, vertices, _faces(hand_model), _atlas(hand_model, int(S), atlas), visibility_tol_m
    )
    return tex, valid


# ------------------------------------------------------------------------------------------------ robustness
def render_textured(
    texture: np.ndarray,
    vertices: np.ndarray,
    hand_model: Any,
    K: np.ndarray,
    image_px: int,
    background: Sequence[float] = (0.1, 0.7, 0.2),
    atlas_mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Albedo render of a textured hand: per-pixel UV via the barycentrics, bilinear texture lookup (Eq. 3.12).

    Args:
        texture: ``(S, S, 3)`` float in ``[0, 1]`` (row 0 = ``v = 1``).
        vertices: ``(V, 3)`` camera-frame vertices, metres.
        hand_model: the model (its ``faces`` and ``data.uv_coords`` / ``data.uv_faces``).
        K: ``(3, 3)`` intrinsics, pixels.
        image_px: square image size.
        background: RGB in ``[0, 1]`` (a green screen by default).
        atlas_mask: optional ``(S, S)`` bool atlas mask; texels outside it take their nearest texel inside, so
            that the bilinear lookup near a chart's edge does not blend in the unused (zero) texels.

    Returns:
        ``image (H, W, 3)`` float64 in ``[0, 1]`` and ``mask (H, W)`` bool.
    """
    from hands.render import uv_lookup

    data = hand_model.data
    if data.uv_coords is None or data.uv_faces is None:
        raise HandsError("render_textured: the hand model has no UV atlas (uv_coords / uv_faces)")
    texture = np.asarray(texture, np.float64)
    if atlas_mask is not None and np.any(atlas_mask):
        from scipy import ndimage

        _, (ri, ci) = ndimage.distance_transform_edt(~np.asarray(atlas_mask, bool), return_indices=True)
        texture = texture[ri, ci]
    buffers = _render(np.asarray(vertices, np.float64), _faces(hand_model), _check_k(K), image_px, image_px)
    img = uv_lookup(buffers, data.uv_coords, data.uv_faces, texture)
    img[~buffers.mask] = np.asarray(background, dtype=np.float64)
    return img, buffers.mask


@dataclass
class RobustnessResult:
    """Output of :func:`robustness`: one row per noise level (MAD = mean absolute texel-channel difference in
    ``[0, 1]`` units over the atlas mask, against the ground truth).

    Attributes:
        rows: per level ``{"noise", "corruption", "seen_fraction", "mad_fit", "mad_direct", "mad_fit_seen",
            "mad_direct_seen", "mad_fit_unseen", "mad_direct_unseen"}``; "seen" = the texels direct projection
            sets, direct projection's unset texels are filled with the PCA mean (its most favourable guess).
        truth: ``(S, S, 3)`` ground-truth texture.
        images: per level the ``(H, W, 3)`` uint8 input image.
        direct: per level the direct-projection texture ``(S, S, 3)`` (unset texels 0).
        fitted: per level the model-fit texture ``(S, S, 3)``.
        atlas_mask: ``(S, S)`` bool.
    """

    rows: list[dict[str, float]]
    truth: np.ndarray
    images: list[np.ndarray] = field(default_factory=list)
    direct: list[np.ndarray] = field(default_factory=list)
    fitted: list[np.ndarray] = field(default_factory=list)
    atlas_mask: np.ndarray | None = None


def degrade(
    clean: np.ndarray, hand: np.ndarray, noise: float, corruption: float, rng: np.random.Generator
) -> np.ndarray:
    """The noisy / corrupted input of :func:`robustness`: Gaussian noise, then random-coloured occluders.

    Args:
        clean: ``(H, W, 3)`` float image in ``[0, 1]`` (e.g. :func:`render_textured`).
        hand: ``(H, W)`` bool hand silhouette (the occluders cover ``corruption`` of its bounding box).
        noise: Gaussian noise std, ``[0, 1]`` units (0: none).
        corruption: occluded fraction of the hand's box, ``[0, 1)`` (0: none).
        rng: the random generator (drawn from in this order: noise, then the rectangles).

    Returns:
        ``(H, W, 3)`` uint8 image.
    """
    img = clean + rng.normal(scale=noise, size=clean.shape) if noise > 0 else np.array(clean, dtype=np.float64)
    if corruption > 0:
        rr, cc = np.nonzero(hand)
        r0, r1, c0, c1 = rr.min(), rr.max() + 1, cc.min(), cc.max() + 1
        target = corruption * (r1 - r0) * (c1 - c0)
        covered = np.zeros(hand.shape, dtype=bool)
        while covered[r0:r1, c0:c1].sum() < target:
            hh = rng.integers(2, max(3, (r1 - r0) // 3))
            ww = rng.integers(2, max(3, (c1 - c0) // 3))
            y, x = rng.integers(r0, max(r0 + 1, r1 - hh)), rng.integers(c0, max(c0 + 1, c1 - ww))
            img[y : y + hh, x : x + ww] = rng.uniform(0.0, 1.0, size=3)
            covered[y : y + hh, x : x + ww] = True
    return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def robustness(
    pca: Any,
    hand_model: Any,
    K: np.ndarray,
    image_px: int,
    params: Mapping[str, Any],
    noise_levels: Sequence[float],
    corruption: float = 0.0,
    detail: float = 0.0,
    seed: int = 0,
    init_params: Mapping[str, Any] | None = None,
    config: PersonalizeConfig | Mapping[str, Any] | None = None,
    atlas: tuple[np.ndarray, np.ndarray] | None = None,
) -> RobustnessResult:
    """Model fit vs direct projection on a rendered hand of known texture, under image noise and occluders.

    The truth is ``t(alpha*)`` with ``alpha* ~ N(0, stddev^2)`` (seeded) plus ``detail`` x uniform texel noise in
    ``[-1, 1]`` (off-model detail), clipped to ``[0, 1]``; it is rendered (:func:`render_textured`, no shading)
    on the mesh of ``params``; each level adds Gaussian noise of std ``noise`` (``[0, 1]`` units) and, when
    ``corruption > 0``, random-coloured rectangles over that fraction of the hand's bounding box (the silhouette
    mask stays the hand's). The model fit is :func:`personalize` from ``init_params`` (default ``params``);
    direct projection is :func:`direct_projection` on the mesh of ``init_params`` (no refinement, as the
    thesis's baseline on the regressor's mesh).

    Args:
        pca: the texture model.
        hand_model: :class:`hands.models.hand_model.HandModel`.
        K: ``(3, 3)`` intrinsics for an ``image_px`` square image.
        image_px: image size, pixels.
        params: the true hand (``betas``, ``pose``, ``global_orient``, ``transl``).
        noise_levels: Gaussian noise std per level, ``[0, 1]`` image units.
        corruption: occluded fraction of the hand's box, ``[0, 1)``.
        detail: amplitude of the off-model texel noise.
        seed: random seed.
        init_params: the start of the fit and the mesh of direct projection (default: ``params``).
        config: :class:`PersonalizeConfig`.
        atlas: optional texel lookup.

    Returns:
        :class:`RobustnessResult`.
    """
    if not 0.0 <= corruption < 1.0:
        raise HandsError(f"robustness: corruption must lie in [0, 1), got {corruption}")
    if not len(noise_levels) or any(not n >= 0 for n in noise_levels):
        raise HandsError(f"robustness: noise_levels must be non-empty and >= 0, got {list(noise_levels)}")
    cfg = _config(config)
    K = _check_k(K)
    rng = np.random.default_rng(seed)
    s = int(np.asarray(pca.mean).shape[0])
    if atlas is None:
        from hands.papers.html.atlas import texel_faces

        atlas = texel_faces(s)
    amask = _atlas(hand_model, s, atlas)[0] >= 0  # the raw (right-hand) lookup goes on to personalize
    stddev = np.asarray(pca.stddev, dtype=np.float64)
    truth = _decode(pca, rng.normal(size=stddev.shape) * stddev)
    truth = truth + detail * rng.uniform(-1.0, 1.0, size=truth.shape) * amask[..., None]
    truth = np.clip(truth, 0.0, 1.0)
    p_true = _check_params(params)
    p_init = p_true if init_params is None else _check_params(init_params)
    clean, hand = render_textured(truth, _posed_vertices(hand_model, p_true), hand_model, K, image_px, atlas_mask=amask)
    rows, images, direct, fitted = [], [], [], []
    mean_tex = np.asarray(pca.mean, dtype=np.float64)
    for noise in noise_levels:
        img8 = degrade(clean, hand, noise, corruption, rng)
        init = dict(p_init)
        _, _, tex_fit, _, _ = personalize(img8, hand, K, pca, hand_model, init, cfg, atlas)
        tex_dp, seen = direct_projection(img8, K, p_init, hand_model, s, atlas, cfg.visibility_tol_m)
        dp_filled = np.where(seen[..., None], tex_dp, mean_tex)
        unseen = amask & ~seen

        def mad(a: np.ndarray, where: np.ndarray) -> float:
            return float(np.abs(a - truth)[where].mean()) if where.any() else float("nan")

        rows.append(
            {
                "noise": float(noise),
                "corruption": float(corruption),
                "seen_fraction": float(seen.sum() / max(amask.sum(), 1)),
                "mad_fit": mad(tex_fit, amask),
                "mad_direct": mad(dp_filled, amask),
                "mad_fit_seen": mad(tex_fit, seen),
                "mad_direct_seen": mad(dp_filled, seen),
                "mad_fit_unseen": mad(tex_fit, unseen),
                "mad_direct_unseen": mad(dp_filled, unseen),
            }
        )
        images.append(img8)
        direct.append(tex_dp)
        fitted.append(tex_fit)
    return RobustnessResult(rows, truth.astype(np.float32), images, direct, fitted, amask)


def plot_robustness(result: RobustnessResult, path: str | Path) -> Path:
    """Fig. 7.9-style picture: per level (row) the input image, direct projection, model fit and truth.

    Args:
        result: output of :func:`robustness`.
        path: the image file to write (``.png``).

    Returns:
        The written path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(result.rows)
    fig, axes = plt.subplots(n, 4, figsize=(8, 2.1 * n), squeeze=False)
    titles = ("input", "direct projection", "model fit (7.6)", "truth")
    for i, row in enumerate(result.rows):
        panels = (result.images[i], result.direct[i], result.fitted[i], result.truth)
        for j, (ax, im) in enumerate(zip(axes[i], panels, strict=True)):
            ax.imshow(np.clip(im, 0, 255 if im.dtype == np.uint8 else 1))
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(titles[j], fontsize=9)
        axes[i, 0].set_ylabel(f"noise {row['noise']:.2f}\ncorr. {row['corruption']:.2f}", fontsize=8)
        axes[i, 1].set_xlabel(f"MAD {row['mad_direct']:.3f}", fontsize=8)
        axes[i, 2].set_xlabel(f"MAD {row['mad_fit']:.3f}", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
