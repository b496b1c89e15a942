"""Sum-of-Gaussians (SoG) hand volume, its projection and Gaussian overlaps (thesis 3.3, eqs. 3.5-3.8, 4.2).

The hand volume is a set of ``G`` isotropic 3D Gaussians rigidly attached to the bones of the chapter-4
:class:`~hands.models.skeleton.Skeleton` (eq. 4.2); a Gaussian's 1-sigma sphere approximates the flesh around
it. :func:`sog_from_hand_model` fits them to a MANO-format mesh at its rest pose:

* finger bones (15): centres on the bone axis at evenly spaced fractions, about one local radius apart;
* palm (the 5 rigid wrist->base bones): centres on the palm's mid-surface (k-means of the palm surface
  points in the palm plane, depth = middle between the palmar and dorsal surface), each attached to the
  nearest palm bone ("radial offsets" from that bone);
* sigmas from the local mesh thickness: every surface point is assigned to the Gaussian it is closest to
  relative to sigma (among those of its own finger and the palm, never a neighbouring finger's), and each
  sigma is set to the ``coverage_quantile`` (default 0.9) of its points'
  distances (kept within [0.6, 1.6] x the initial local radius), iterated 3 times, so that about that
  fraction of the surface lies within 1 sigma of a centre.

Posing (:meth:`SoGHand.pose_sog`): with ``s_k = b_k / b_k^rest`` the bone-length ratio of the carrying
bone ``k`` and ``o_k`` its posed start keypoint, ``mu = o_k + s_k G_k (c^rest - o_k^rest)`` and
``sigma = sigma^rest``: the centres move with the bone's length, the standard deviations stay fixed (eq. 4.2
gives each Gaussian a fixed ``sigma_h``; scaling sigma with the bone length made a longer hand cover more of the
image and let E_dissim reward inflated hands).

Example::

    model = load_hand_model("builtin")
    skeleton = Skeleton.from_hand_model(model)          # rest pose + bone-length PCA (eq. 4.1)
    sog = sog_from_hand_model(model, skeleton)           # G Gaussians
    mu, sigma = sog.pose_sog(theta, skeleton.bone_pca.lengths(alpha))   # (B, G, 3), (B, G) metres
    mu_p, sigma_p = project_sog(mu, sigma, K)            # (B, G, 2), (B, G) pixels
    s = total_overlap(img_mu, img_sigma, mu_p, sigma_p, weights=delta)  # eq. 4.6 numerator, (B,)

Overlaps use the *unnormalised* Gaussians ``g(x) = exp(-|x - mu|^2 / (2 sigma^2))`` of eq. 3.7, so two
identical d-dimensional Gaussians overlap by ``(pi sigma^2)^(d/2)``.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.spatial import ConvexHull
from torch import Tensor

from hands.models.keypoints import BONES
from hands.models.skeleton import N_BONES, Skeleton, SkeletonOutput, skeleton_axes

__all__ = [
    "SoGHand",
    "fit_sog",
    "gaussian_overlap",
    "project_sog",
    "self_overlap",
    "sog_coverage",
    "sog_from_hand_model",
    "surface_samples",
    "total_overlap",
]

_LOG_2PI = math.log(2.0 * math.pi)


# ---------------------------------------------------------------------------------------------- overlaps
def _check_gaussians(mu: Tensor, sigma: Tensor, name: str) -> None:
    if mu.dim() != 3 or sigma.shape != mu.shape[:2]:
        raise ValueError(f"{name}: expected mu (B, N, d) and sigma (B, N), got {tuple(mu.shape)}, {tuple(sigma.shape)}")


def gaussian_overlap(mu_a: Tensor, sigma_a: Tensor, mu_b: Tensor, sigma_b: Tensor) -> Tensor:
    """Pairwise overlap ``S_{h,k} = int g_h g_k dx`` of isotropic unnormalised Gaussians (eq. 3.7).

    ``S = (2 pi sa^2 sb^2 / (sa^2 + sb^2))^(d/2) exp(-|mu_a - mu_b|^2 / (2 (sa^2 + sb^2)))``, evaluated in log
    space; the squared distance is accumulated per coordinate from differences (no ``|a|^2 + |b|^2 - 2ab``
    cancellation, finite gradients at coincident centres). Overlaps below ``exp(log(tiny) + 5)`` of the
    dtype (about 1e-36 in float32, 1e-306 in float64) are returned as that floor with zero gradient.

    Args:
        mu_a: ``(B, Na, d)`` centres, d = 2 (pixels) or 3 (metres).
        sigma_a: ``(B, Na)`` standard deviations, same unit, > 0.
        mu_b: ``(B, Nb, d)``.
        sigma_b: ``(B, Nb)``.

    Returns:
        ``(B, Na, Nb)`` overlaps in unit^d.
    """
    _check_gaussians(mu_a, sigma_a, "gaussian_overlap (a)")
    _check_gaussians(mu_b, sigma_b, "gaussian_overlap (b)")
    if mu_a.shape[0] != mu_b.shape[0] or mu_a.shape[2] != mu_b.shape[2]:
        raise ValueError(f"gaussian_overlap: batch/dimension mismatch {tuple(mu_a.shape)} vs {tuple(mu_b.shape)}")
    d = mu_a.shape[2]
    var_a = (sigma_a * sigma_a)[:, :, None]
    var_b = (sigma_b * sigma_b)[:, None, :]
    var_sum = var_a + var_b
    sq = torch.zeros_like(var_sum)
    for c in range(d):
        diff = mu_a[:, :, None, c] - mu_b[:, None, :, c]
        sq = sq + diff * diff
    log_s = 0.5 * d * (_LOG_2PI + 2.0 * torch.log(sigma_a)[:, :, None] + 2.0 * torch.log(sigma_b)[:, None, :])
    log_s = log_s - 0.5 * d * torch.log(var_sum) - sq / (2.0 * var_sum)
    if log_s.dtype in (torch.float32, torch.float64):
        # Floor the exponent just above the underflow limit: values below it are < 1e-35 (float32) of a unit
        # overlap, and CPU exp() of arguments that underflow is several times slower than of normal ones.
        log_s = log_s.clamp_min(math.log(torch.finfo(log_s.dtype).tiny) + 5.0)
    return torch.exp(log_s)


def total_overlap(
    mu_a: Tensor, sigma_a: Tensor, mu_b: Tensor, sigma_b: Tensor, weights: Tensor | None = None
) -> Tensor:
    """Total overlap ``S_total = sum_h sum_k w_hk S_hk`` of two Gaussian sets (eq. 3.8; eq. 4.6 with weights).

    Args:
        mu_a, sigma_a, mu_b, sigma_b: as in :func:`gaussian_overlap`.
        weights: optional ``(B, Na, Nb)`` pair weights (e.g. the depth weights ``Delta(i, p)`` of eq. 4.5).

    Returns:
        ``(B,)``.
    """
    s = gaussian_overlap(mu_a, sigma_a, mu_b, sigma_b)
    if weights is not None:
        if weights.shape != s.shape:
            raise ValueError(f"total_overlap: weights must be {tuple(s.shape)}, got {tuple(weights.shape)}")
        s = s * weights
    return s.sum(dim=(1, 2))


def self_overlap(mu: Tensor, sigma: Tensor) -> Tensor:
    """Overlap of a Gaussian set with itself over distinct pairs ``sum_{j<k} S_jk`` (the sum of eq. 4.7).

    Args:
        mu: ``(B, N, d)``.
        sigma: ``(B, N)``.

    Returns:
        ``(B,)``.
    """
    s = gaussian_overlap(mu, sigma, mu, sigma)
    return torch.triu(s, diagonal=1).sum(dim=(1, 2))


# ---------------------------------------------------------------------------------------------- projection
def project_sog(mu: Tensor, sigma: Tensor, K: Tensor, min_depth: float = 1e-3) -> tuple[Tensor, Tensor]:
    """Project 3D Gaussians to the image (eqs. 3.5-3.6): ``mu_p = (K mu) / z``, ``sigma_p = sigma f / z``.

    ``f = (fx + fy) / 2``. Depths below ``min_depth`` are clamped (Gaussians behind the camera are invalid).

    Args:
        mu: ``(B, G, 3)`` centres in the camera frame (OpenCV: x right, y down, z forward), metres.
        sigma: ``(B, G)`` metres.
        K: ``(3, 3)`` or ``(B, 3, 3)`` intrinsics in pixels.
        min_depth: metres.

    Returns:
        ``mu_p (B, G, 2)`` pixels ``(u, v)`` and ``sigma_p (B, G)`` pixels.
    """
    _check_gaussians(mu, sigma, "project_sog")
    if mu.shape[2] != 3:
        raise ValueError(f"project_sog expects 3D centres (B, G, 3), got {tuple(mu.shape)}")
    if K.shape == (3, 3):
        K = K.expand(mu.shape[0], 3, 3)
    if K.shape != (mu.shape[0], 3, 3):
        raise ValueError(f"project_sog: K must be (3, 3) or ({mu.shape[0]}, 3, 3), got {tuple(K.shape)}")
    K = K.to(mu.dtype)
    z = mu[..., 2].clamp_min(min_depth)
    uvw = mu @ K.transpose(1, 2)  # eq. 3.5 numerator
    mu_p = uvw[..., :2] / z[..., None]
    f = 0.5 * (K[:, 0, 0] + K[:, 1, 1])
    sigma_p = sigma * f[:, None] / z  # eq. 3.6
    return mu_p, sigma_p


# ---------------------------------------------------------------------------------------------- coverage
def sog_coverage(points: Tensor, mu: Tensor, sigma: Tensor, k: float = 1.0) -> Tensor:
    """Fraction of points within ``k`` sigma of at least one Gaussian centre.

    Args:
        points: ``(B, N, 3)`` e.g. mesh surface points, metres.
        mu: ``(B, G, 3)`` metres.
        sigma: ``(B, G)`` metres.
        k: radius in units of sigma.

    Returns:
        ``(B,)`` fractions in [0, 1].
    """
    d = torch.cdist(points, mu) / sigma[:, None, :]
    return (d.min(dim=2).values <= k).to(points.dtype).mean(dim=1)


# ---------------------------------------------------------------------------------------------- the model
class SoGHand(torch.nn.Module):
    """SoG hand: Gaussians rigidly attached to the bones of a :class:`Skeleton` (eq. 4.2).

    Buffers: ``bone_index (G,)`` long (carrying bone, 0..19), ``offsets (G, 3)`` rest-frame offset of each
    centre from its bone's start keypoint (metres), ``sigma_rest (G,)`` metres, ``rest_centers (G, 3)``.
    Submodule ``skeleton``.
    """

    def __init__(self, skeleton: Skeleton, bone_index: Tensor, rest_centers: Tensor, sigma_rest: Tensor) -> None:
        super().__init__()
        g = bone_index.shape[0]
        if rest_centers.shape != (g, 3) or sigma_rest.shape != (g,):
            raise ValueError("SoGHand expects bone_index (G,), rest_centers (G, 3), sigma_rest (G,)")
        self.skeleton = skeleton
        dtype = skeleton.rest_keypoints.dtype
        parents = torch.tensor([p for p, _ in BONES])
        origin = skeleton.rest_keypoints[parents][bone_index.long()]
        self.register_buffer("bone_index", bone_index.long())
        self.register_buffer("rest_centers", rest_centers.to(dtype))
        self.register_buffer("offsets", rest_centers.to(dtype) - origin)
        self.register_buffer("sigma_rest", sigma_rest.to(dtype))

    @property
    def n_gaussians(self) -> int:
        """Number of Gaussians ``G`` (``N_m`` in the thesis)."""
        return int(self.bone_index.shape[0])

    def pose_from_skeleton(self, skel: SkeletonOutput, bone_lengths: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Pose the Gaussians on an already posed skeleton.

        Args:
            skel: output of ``self.skeleton(theta, bone_lengths)``.
            bone_lengths: ``(B, 20)`` metres used for that output (None = rest lengths).

        Returns:
            ``mu (B, G, 3)`` metres and ``sigma (B, G)`` metres.
        """
        b = skel.keypoints.shape[0]
        dtype = skel.keypoints.dtype
        rest = self.skeleton.rest_lengths.to(dtype)
        scale = torch.ones(b, N_BONES, dtype=dtype, device=rest.device) if bone_lengths is None else bone_lengths / rest
        idx = self.bone_index
        rot = skel.bone_rotations[:, idx]  # (B, G, 3, 3)
        s = scale[:, idx]  # (B, G)
        mu = skel.bone_origins[:, idx] + s[..., None] * (rot @ self.offsets.to(dtype)[..., None])[..., 0]
        sigma = self.sigma_rest.to(dtype=dtype, device=mu.device).expand(b, -1)  # fixed sigma_h (eq. 4.2)
        return mu, sigma

    def pose_sog(self, theta: Tensor, bone_lengths: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Posed Gaussians ``mu_h(theta, b)`` and their fixed ``sigma_h`` (eq. 4.2).

        Args:
            theta: ``(B, 26)`` skeleton pose (see :mod:`hands.models.skeleton`).
            bone_lengths: ``(B, 20)`` metres (None = rest lengths).

        Returns:
            ``mu (B, G, 3)`` metres and ``sigma (B, G)`` metres.
        """
        return self.pose_from_skeleton(self.skeleton(theta, bone_lengths), bone_lengths)

    forward = pose_sog


# ---------------------------------------------------------------------------------------------- fitting
def surface_samples(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """Mesh surface points: all vertices plus ``n`` area-weighted uniform samples (seeded).

    Args:
        vertices: ``(V, 3)``.
        faces: ``(F, 3)`` int.
        n: number of random samples.
        seed: numpy seed.

    Returns:
        ``(V + n, 3)``.
    """
    rng = np.random.default_rng(seed)
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=-1)
    face = rng.choice(len(faces), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s1 = np.sqrt(r1)
    w = np.stack([1 - s1, s1 * (1 - r2), s1 * r2], axis=-1)
    pts = (tri[face] * w[..., None]).sum(1)
    return np.concatenate([vertices, pts], axis=0)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances ``(N, S)`` of points to segments and the clamped fractions ``t (N, S)``."""
    ab = b - a
    t = np.clip(((p[:, None] - a[None]) * ab[None]).sum(-1) / (ab * ab).sum(-1)[None], 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(p[:, None] - closest, axis=-1), t


def _kmeans(x: np.ndarray, k: int, seed: int, iters: int = 50) -> np.ndarray:
    """Deterministic Lloyd k-means with farthest-point initialisation; returns ``(k, D)`` centres."""
    rng = np.random.default_rng(seed)
    centres = [x[rng.integers(len(x))]]
    d = np.linalg.norm(x - centres[0], axis=-1)
    for _ in range(1, k):
        centres.append(x[int(np.argmax(d))])
        d = np.minimum(d, np.linalg.norm(x - centres[-1], axis=-1))
    c = np.stack(centres)
    for _ in range(iters):
        lab = np.argmin(((x[:, None] - c[None]) ** 2).sum(-1), axis=1)
        new = np.stack([x[lab == j].mean(0) if np.any(lab == j) else c[j] for j in range(k)])
        if np.allclose(new, c):
            break
        c = new
    return c


def fit_sog(
    vertices: np.ndarray,
    faces: np.ndarray,
    rest_keypoints: np.ndarray,
    side: str = "right",
    n_surface_samples: int = 4000,
    coverage_quantile: float = 0.9,
    finger_spacing: float = 1.0,
    palm_spacing: float = 1.5,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fit bone-attached isotropic Gaussians to a rest-pose mesh (numpy, float64).

    Args:
        vertices: ``(V, 3)`` rest mesh, metres.
        faces: ``(F, 3)``.
        rest_keypoints: ``(21, 3)`` rest keypoints of the same mesh, metres.
        side: ``"right"`` / ``"left"``.
        n_surface_samples: random surface samples added to the vertices.
        coverage_quantile: target fraction of each Gaussian's surface points inside its 1-sigma sphere.
        finger_spacing: distance between finger centres in units of the local radius.
        palm_spacing: distance between palm centres in units of the palm half-thickness.
        seed: seed of the surface sampling and k-means initialisation.

    Returns:
        ``bone_index (G,)``, ``centres (G, 3)``, ``sigmas (G,)``.
    """
    kp = np.asarray(rest_keypoints, dtype=np.float64)
    pts = surface_samples(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), n_surface_samples, seed)
    starts = kp[[p for p, _ in BONES]]
    ends = kp[[c for _, c in BONES]]
    dist, frac = _segment_distance(pts, starts, ends)
    owner = np.argmin(dist, axis=1)
    lengths = np.linalg.norm(ends - starts, axis=-1)
    bone_idx: list[int] = []
    centres: list[np.ndarray] = []
    sig0: list[float] = []
    # finger bones: centres along the axis
    for k in range(N_BONES):
        level = k % 4
        if level == 0:
            continue
        sel = owner == k
        r = dist[sel, k]
        t = frac[sel, k]
        if r.size < 5:
            continue
        r_med = float(np.median(r))
        length = lengths[k]
        # the tip keypoint lies on the surface: stop the distal bone one tip radius short of it
        t_end = 1.0
        if level == 3:
            r_tip = float(np.median(r[t > 0.5])) if np.any(t > 0.5) else r_med
            t_end = max(0.5, 1.0 - r_tip / length)
        n_c = int(np.clip(round(t_end * length / (finger_spacing * r_med)), 1, 4))
        if level == 3:  # from the distal joint to one tip radius short of the tip, both ends included
            n_c = max(n_c + 1, 2)
            t_c = np.linspace(0.0, t_end, n_c)
        else:  # a centre on the joint itself (covers the knuckle at any flexion), then evenly spaced
            t_c = np.arange(n_c) / n_c
        for ti in t_c:
            near = np.abs(t - ti) <= 0.5 * t_end / n_c
            bone_idx.append(k)
            centres.append(starts[k] + ti * (ends[k] - starts[k]))
            sig0.append(float(np.median(r[near])) if near.sum() >= 5 else r_med)
    # palm: k-means on the palm plane, depth = mid-surface
    axes = skeleton_axes(kp, side)
    frame = axes["palm_frame"]  # columns: along, radial, palmar normal
    palm_sel = owner % 4 == 0
    uvw = (pts[palm_sel] - kp[0]) @ frame
    uv, w = uvw[:, :2], uvw[:, 2]
    cell = 0.01
    keys = np.floor(uv / cell).astype(np.int64)
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    half = []
    for c in range(inv.max() + 1):
        wc = w[inv == c]
        if wc.size >= 6:
            half.append(0.5 * (np.quantile(wc, 0.95) - np.quantile(wc, 0.05)))
    h = float(np.median(half)) if half else 0.01
    area = float(ConvexHull(uv).volume)
    n_palm = int(np.clip(round(area / (palm_spacing * h) ** 2), 4, 40))
    uv_c = _kmeans(uv, n_palm, seed)
    lab = np.argmin(((uv[:, None] - uv_c[None]) ** 2).sum(-1), axis=1)
    palm_bones = np.arange(0, N_BONES, 4)
    for j in range(n_palm):
        wc = w[lab == j]
        if wc.size < 5:
            continue
        lo, hi = np.quantile(wc, 0.05), np.quantile(wc, 0.95)
        c = kp[0] + frame @ np.array([uv_c[j, 0], uv_c[j, 1], 0.5 * (lo + hi)])
        dseg, _ = _segment_distance(c[None], starts[palm_bones], ends[palm_bones])
        bone_idx.append(int(palm_bones[int(np.argmin(dseg[0]))]))
        centres.append(c)
        sig0.append(max(0.5 * (hi - lo), 0.5 * h))
    cen = np.stack(centres)
    bones = np.asarray(bone_idx, dtype=np.int64)
    s0 = np.asarray(sig0)
    sig = s0.copy()
    d = np.linalg.norm(pts[:, None] - cen[None], axis=-1)  # (N, G)
    # A point may only be explained by Gaussians that move with it: those of its own finger and the palm
    # (palm points: the palm and the Gaussians on the base joints), never by a neighbouring finger.
    finger_of_point = owner // 4
    finger_of_g = bones // 4
    palm_g = bones % 4 == 0
    allowed = (finger_of_point[:, None] == finger_of_g[None]) | palm_g[None]
    allowed[palm_sel] = (palm_g | (bones % 4 == 1))[None]
    d_allowed = np.where(allowed, d, np.inf)
    for _ in range(3):
        assign = np.argmin(d_allowed / sig[None], axis=1)
        for g in range(len(cen)):
            dg = d[assign == g, g]
            if dg.size >= 5:
                sig[g] = np.clip(np.quantile(dg, coverage_quantile), 0.6 * s0[g], 1.6 * s0[g])
    return bones, cen, sig


def sog_from_hand_model(model: torch.nn.Module, skeleton: Skeleton, **fit_kwargs: object) -> SoGHand:
    """Fit an SoG hand to a MANO-format model's rest mesh (``betas = 0``, zero pose), see :func:`fit_sog`.

    Args:
        model: a :class:`hands.models.HandModel`.
        skeleton: the skeleton built from the same model (:meth:`Skeleton.from_hand_model`).
        **fit_kwargs: options of :func:`fit_sog` (``coverage_quantile``, ``finger_spacing``, ...).

    Returns:
        the :class:`SoGHand` in the skeleton's dtype.
    """
    dtype = skeleton.rest_keypoints.dtype
    with torch.no_grad():
        out = model()  # betas = 0, zero pose
    verts = out.vertices[0].double().cpu().numpy()
    faces = model.faces.cpu().numpy()
    bone_idx, cen, sig = fit_sog(
        verts, faces, skeleton.rest_keypoints.double().cpu().numpy(), skeleton.side, **fit_kwargs
    )
    return SoGHand(
        skeleton, torch.as_tensor(bone_idx), torch.as_tensor(cen, dtype=dtype), torch.as_tensor(sig, dtype=dtype)
    )
