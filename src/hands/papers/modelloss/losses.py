"""Energy terms of the chapter-4 loss (thesis Eq. 4.3-4.11), batched and differentiable.

``E = l_dissim E_dissim + l_collision E_collision + l_bone E_bone + l_lim E_lim + l_joint E_joint`` (Eq. 4.3),
weights of appendix A.1 (``hands.papers.modelloss.config.LOSS``). Every function returns one value per frame,
shape ``(B,)``; the module averages over the batch.

Units (chosen so that the A.1 weights give terms of similar magnitude, as the appendix says they were tuned):

* ``E_dissim`` is dimensionless (``-S_sim``, Eq. 4.6 is a ratio of overlaps in px^2), in ``[-1, 0]``: each
  image Gaussian's explained overlap ``sum_p Delta(i, p) S_ip`` is capped at its self-overlap ``S_ii`` (as in the
  SoG trackers this chapter builds on, Stoll et al. 2011 and Sridhar et al. 2015), so an image region can be
  explained once, not many times over. Without the cap Eq. 4.6 is unbounded: started at the true pose, E_dissim
  alone drifted to 30-50 mm All-21 error, with bones 50-60 % too long when sigma grew with the bone length and
  25-50 % too short (Gaussians piled up) with the fixed sigma of Eq. 4.2 (single-frame fits, see
  :mod:`hands.papers.modelloss.tracker`); with the cap it stays at the truth. The denominator is Eq. 4.6's.
* ``E_collision`` sums the **normalised** 3D overlap ``S_jk / sqrt(S_jj S_kk)`` (1 for two coincident identical
  Gaussians, dimensionless) in excess of the overlap of two Gaussians whose spheres of radius ``r sigma`` touch
  (``r`` = ``loss.collision_radius``, default :data:`COLLISION_RADIUS`), over the pairs of
  :func:`collision_pair_mask` (see :func:`e_collision` for why). The thesis does not give the unit of its
  Eq. 4.7; a raw overlap in m^3 or mm^3 would be ~1e-6 or ~1e3 per pair, and it grows with sigma^3, which would
  reward shrinking the hand. The normalised overlap is scale-free.
* ``E_bone`` = ``|alpha|^2`` (standard-normal PCA units, Eq. 4.8); ``E_lim`` in rad^2 (Eq. 4.9);
* ``E_joint`` in **mm^2** (Eq. 4.10-4.11, slack ``s`` in mm): with ``l_joint = 8e-6``, 6 keypoints 30 mm off give
  ``0.04``.

Model Gaussian depth (Section 4.2.3, "the camera-facing surface"): ``z_p = [mu_h]_z - sigma_h``, the point of the
1-sigma sphere nearest to the camera along the optical axis (the image Gaussians carry the depth of the observed
surface, the model Gaussian centre lies inside the finger).
"""

from __future__ import annotations

import torch
from torch import Tensor

from hands.models.skeleton import Skeleton
from hands.models.sog import gaussian_overlap, project_sog

__all__ = [
    "COLLISION_RADIUS",
    "collision_pair_mask",
    "depth_weight",
    "e_bone",
    "e_collision",
    "e_dissim",
    "e_joint",
    "e_lim",
    "image_self_similarity",
    "normalised_overlap",
    "ray_distance",
    "s_sim",
    "touching_overlap",
]

M_TO_MM = 1000.0

#: collision radius ``r`` (in sigmas) of :func:`e_collision`: the largest value at which E_collision is 0 on at
#: least ~94 % of true NYU-like poses (1,000 train and 1,000 test poses, fixed sigma: 0 on 94.3 % / 93.4 % at
#: 0.75, 91.6 % / 90.6 % at 0.8, 0 % at 1.0; measured with :func:`hands.papers.modelloss.tracker.collision_at_truth`).
COLLISION_RADIUS = 0.75


# ---------------------------------------------------------------------------------------------- E_dissim
def depth_weight(z_img_mm: Tensor, z_model_mm: Tensor, sigma_model_mm: Tensor) -> Tensor:
    """Depth weight ``Delta(i, p) = max(0, 1 - |z_i - z_p| / (2 sigma_h))`` (Eq. 4.5).

    Args:
        z_img_mm: ``(B, N)`` image Gaussian depths ``z_i``, mm.
        z_model_mm: ``(B, G)`` model Gaussian depths ``z_p``, mm.
        sigma_model_mm: ``(B, G)`` 3D standard deviations ``sigma_h`` of the model Gaussians, mm.

    Returns:
        ``(B, N, G)`` weights in ``[0, 1]``.
    """
    dz = (z_img_mm[:, :, None] - z_model_mm[:, None, :]).abs()
    return (1.0 - dz / (2.0 * sigma_model_mm[:, None, :])).clamp_min(0.0)


def image_self_similarity(img_mu: Tensor, img_sigma: Tensor, img_mask: Tensor) -> Tensor:
    """Denominator of Eq. 4.6: ``sum_i sum_k S_ik`` over the valid image Gaussians (diagonal included), px^2.

    A data constant (no gradient is needed), evaluated from Eq. 3.7 without autograd; the data pipeline may
    precompute it once per frame (batch key ``img_self_sim``).

    Args:
        img_mu: ``(B, N, 2)`` px.
        img_sigma: ``(B, N)`` px.
        img_mask: ``(B, N)`` bool, True for real Gaussians.

    Returns:
        ``(B,)``; 0 for a frame without Gaussians.
    """
    with torch.no_grad():
        v = img_sigma * img_sigma * img_mask.to(img_sigma.dtype)  # masked slots: variance 0 -> S = 0
        inv = (v[:, :, None] + v[:, None, :]).clamp_min_(torch.finfo(v.dtype).tiny).reciprocal_()
        sq = (img_mu * img_mu).sum(-1)
        # |mu_i - mu_k|^2 = |mu_i|^2 + |mu_k|^2 - 2 mu_i.mu_k (no gradient needed, so the cancellation is harmless;
        # the clamp removes its tiny negative values); in-place ops keep this ~4x faster than the direct form
        d2 = torch.baddbmm(sq[:, :, None] + sq[:, None, :], img_mu, img_mu.transpose(1, 2), alpha=-2.0)
        # exponent floored at -60 (e^-60 ~ 1e-26 of a unit overlap): CPU exp() of underflowing arguments is slow
        e = d2.mul_(inv).mul_(-0.5).clamp_(-60.0, 0.0).exp_().mul_(inv)
        return (2.0 * torch.pi) * torch.einsum("bi,bik,bk->b", v, e, v)  # Eq. 3.7 with d = 2, summed


def s_sim(
    img_mu: Tensor,
    img_sigma: Tensor,
    img_depth_mm: Tensor,
    img_mask: Tensor,
    mu_p: Tensor,
    sigma_p: Tensor,
    z_p_mm: Tensor,
    sigma_h_mm: Tensor,
    self_similarity: Tensor | None = None,
    cap: bool = True,
) -> Tensor:
    """Depth-weighted overlap of image and projected model Gaussians, normalised (Eq. 4.4-4.6).

    ``S_sim = sum_i min(sum_p Delta(i, p) S_ip, S_ii) / sum_i sum_k S_ik`` with the 2D overlaps ``S`` of
    :func:`hands.models.sog.gaussian_overlap` (unnormalised Gaussians, Eq. 3.7, so ``S_ii = pi sigma_i^2``).
    The cap (``cap=True``) bounds what one image Gaussian can contribute by what it would contribute if it
    were explained exactly (see the module docstring); ``cap=False`` is Eq. 4.6 as printed.

    Args:
        img_mu: ``(B, N, 2)`` image Gaussian centres, px.
        img_sigma: ``(B, N)`` px.
        img_depth_mm: ``(B, N)`` ``z_i``, mm.
        img_mask: ``(B, N)`` bool.
        mu_p: ``(B, G, 2)`` projected model centres, px (same image as the image Gaussians).
        sigma_p: ``(B, G)`` projected standard deviations, px.
        z_p_mm: ``(B, G)`` model depths ``z_p``, mm.
        sigma_h_mm: ``(B, G)`` 3D standard deviations, mm (for ``Delta``).
        self_similarity: optional precomputed denominator ``(B,)`` (:func:`image_self_similarity`).
        cap: cap each image Gaussian's explained overlap at its self-overlap.

    Returns:
        ``(B,)`` ``S_sim`` in ``[0, 1]`` with the cap (0 for a frame without image Gaussians).
    """
    if self_similarity is None:
        self_similarity = image_self_similarity(img_mu, img_sigma, img_mask)
    mask = img_mask.to(mu_p.dtype)
    # masked slots may carry sigma 0: give them a harmless sigma (their overlap is multiplied by 0 below)
    sigma_i = torch.where(img_mask, img_sigma, torch.ones_like(img_sigma))
    s_ip = gaussian_overlap(img_mu, sigma_i, mu_p, sigma_p)  # Eq. 4.4, (B, N, G)
    delta = depth_weight(img_depth_mm, z_p_mm, sigma_h_mm)  # Eq. 4.5
    explained = (s_ip * delta).sum(dim=2)  # (B, N)
    if cap:
        explained = torch.minimum(explained, torch.pi * sigma_i * sigma_i)  # S_ii of Eq. 3.7, d = 2
    num = (explained * mask).sum(dim=1)
    return num / self_similarity.clamp_min(torch.finfo(num.dtype).tiny)  # Eq. 4.6


def e_dissim(
    mu: Tensor,
    sigma: Tensor,
    K: Tensor,
    img_mu: Tensor,
    img_sigma: Tensor,
    img_depth_mm: Tensor,
    img_mask: Tensor,
    self_similarity: Tensor | None = None,
    cap: bool = True,
) -> Tensor:
    """Dissimilarity ``E_dissim = -S_sim`` between the SoG hand and the image Gaussians (Eq. 4.4-4.6).

    The model Gaussians are projected with ``K`` (Eq. 3.5-3.6) and given the depth of their camera-facing
    surface ``z_p = [mu_h]_z - sigma_h``.

    Args:
        mu: ``(B, G, 3)`` model Gaussian centres, camera frame, metres.
        sigma: ``(B, G)`` metres.
        K: ``(B, 3, 3)`` or ``(3, 3)`` intrinsics of the image the image Gaussians live in, px.
        img_mu: ``(B, N, 2)`` px.
        img_sigma: ``(B, N)`` px.
        img_depth_mm: ``(B, N)`` mm.
        img_mask: ``(B, N)`` bool.
        self_similarity: optional precomputed denominator of Eq. 4.6, ``(B,)``.
        cap: cap each image Gaussian's explained overlap at its self-overlap (:func:`s_sim`).

    Returns:
        ``(B,)`` dimensionless, in ``[-1, 0]`` with the cap.
    """
    mu_p, sigma_p = project_sog(mu, sigma, K)
    sigma_mm = sigma * M_TO_MM
    z_p = mu[..., 2] * M_TO_MM - sigma_mm
    return -s_sim(img_mu, img_sigma, img_depth_mm, img_mask, mu_p, sigma_p, z_p, sigma_mm, self_similarity, cap)


# ---------------------------------------------------------------------------------------------- E_collision
def collision_pair_mask(bone_index: Tensor) -> Tensor:
    """Pairs of model Gaussians that E_collision (Eq. 4.7) compares: ``j < k`` on non-adjacent rigid parts.

    The hand has 16 rigid parts: the palm (the 5 wrist -> base bones, level 0, rigidly attached to the wrist)
    and the 15 phalanges (levels 1-3). Gaussians on the same part or on two parts joined by a joint (palm and a
    proximal bone, proximal and middle, middle and distal) overlap by construction at every pose (the SoG fit
    places a Gaussian on each joint), so their overlap is no collision: those pairs are excluded. Everything
    else counts: different fingers (incl. the thumb), a finger's middle/distal bones and the palm, and the
    proximal and distal bones of the same finger.

    Args:
        bone_index: ``(G,)`` long, the carrying bone (0..19) of each Gaussian.

    Returns:
        ``(G, G)`` bool, True for counted pairs (strictly upper triangular).
    """
    level = bone_index % 4
    part = torch.where(level == 0, torch.full_like(bone_index, -1), bone_index)  # -1 = palm
    parent = torch.where(level <= 1, torch.full_like(bone_index, -1), bone_index - 1)
    parent = torch.where(level == 0, torch.full_like(bone_index, -2), parent)  # the palm has no parent part
    pj, pk = part[:, None], part[None, :]
    same = pj == pk
    adjacent = (parent[:, None] == pk) | (pj == parent[None, :])
    g = bone_index.shape[0]
    upper = torch.ones(g, g, dtype=torch.bool, device=bone_index.device).triu(diagonal=1)
    return upper & ~same & ~adjacent


def normalised_overlap(mu_a: Tensor, sigma_a: Tensor, mu_b: Tensor, sigma_b: Tensor) -> Tensor:
    """3D overlap ``S_jk / sqrt(S_jj S_kk)`` (Eq. 3.7 divided by the self-overlaps), 1 for identical Gaussians.

    ``= (2 sa sb / (sa^2 + sb^2))^(d/2) exp(-|mu_a - mu_b|^2 / (2 (sa^2 + sb^2)))``.

    Args:
        mu_a: ``(B, Na, d)``.
        sigma_a: ``(B, Na)``, same unit.
        mu_b: ``(B, Nb, d)``.
        sigma_b: ``(B, Nb)``.

    Returns:
        ``(B, Na, Nb)`` dimensionless, in ``(0, 1]``.
    """
    d = mu_a.shape[2]
    s = gaussian_overlap(mu_a, sigma_a, mu_b, sigma_b)
    norm = (torch.pi * sigma_a[:, :, None] * sigma_b[:, None, :]) ** (0.5 * d)  # sqrt(S_aa S_bb)
    return s / norm


def touching_overlap(sigma_a: Tensor, sigma_b: Tensor, d: int = 3, radius: float = 1.0) -> Tensor:
    """Normalised overlap of two Gaussians whose ``radius``-sigma spheres just touch (``|mu_a - mu_b| = r (sa + sb)``).

    Args:
        sigma_a: ``(...)`` standard deviations.
        sigma_b: ``(...)`` same unit, broadcastable.
        d: dimension.
        radius: ``r``, sphere radius in sigmas.

    Returns:
        ``(...)`` ``(2 sa sb / (sa^2 + sb^2))^(d/2) exp(-r^2 (sa + sb)^2 / (2 (sa^2 + sb^2)))`` (``e^-r^2`` for equal
        sigmas).
    """
    var = sigma_a * sigma_a + sigma_b * sigma_b
    ratio = (2.0 * sigma_a * sigma_b / var) ** (0.5 * d)
    return ratio * torch.exp(-(radius**2) * (sigma_a + sigma_b) ** 2 / (2.0 * var))


def e_collision(mu: Tensor, sigma: Tensor, pair_mask: Tensor, radius: float = COLLISION_RADIUS) -> Tensor:
    """Collision prior (Eq. 4.7): overlap of model Gaussians on non-adjacent parts beyond contact at ``r`` sigma.

    ``E_collision = sum_{(j, k) in pairs} max(0, O_jk - O_jk^touch(r))`` with ``O`` the normalised overlap
    (:func:`normalised_overlap`) and ``O^touch(r)`` its value when the two spheres of radius ``r sigma`` touch
    (:func:`touching_overlap`). The thesis sums the plain overlaps ``S_jk`` "to ensure that the surface
    represented by the 1-sigma isosurface ... does not interpenetrate". Documented deviation: the 1-sigma
    spheres of neighbouring fingers' knuckle Gaussians overlap in every natural pose (the SoG fit of the mesh
    makes them a little fatter than the flesh, so that ~90 % of the surface lies inside 1 sigma), so the plain sum
    is > 0 on every true pose (0.24 on average) and its gradient spreads the fingers and shortens proximal bones.
    Contact at ``r = 0.75`` sigma (:data:`COLLISION_RADIUS`) is 0 on ~94 % of true poses and still > 1 for
    crossed fingers (index/middle crossed by 30 deg: 1.65; two fingers in the same place: 0.68 per Gaussian
    pair).

    Args:
        mu: ``(B, G, 3)`` model Gaussian centres, metres.
        sigma: ``(B, G)`` metres.
        pair_mask: ``(G, G)`` bool from :func:`collision_pair_mask`.
        radius: ``r``, contact radius in sigmas (1.0 = the thesis' 1-sigma spheres).

    Returns:
        ``(B,)`` dimensionless, ``>= 0``.
    """
    g = mu.shape[1]
    if pair_mask.shape != (g, g):
        raise ValueError(f"e_collision: pair_mask must be ({g}, {g}), got {tuple(pair_mask.shape)}")
    if not radius > 0:
        raise ValueError(f"e_collision: radius must be > 0, got {radius}")
    o = normalised_overlap(mu, sigma, mu, sigma)  # (B, G, G); G ~ 70, so the full matrix is cheap
    o_touch = touching_overlap(sigma[:, :, None], sigma[:, None, :], radius=radius)
    return ((o - o_touch).clamp_min(0.0) * pair_mask.to(o.dtype)).sum(dim=(1, 2))


# ---------------------------------------------------------------------------------------------- priors
def e_bone(alpha: Tensor) -> Tensor:
    """Bone-length prior ``E_bone = |alpha|^2`` (Eq. 4.8; ``alpha`` = the thesis' ``beta`` of Eq. 4.1).

    Args:
        alpha: ``(B, K)`` standard-normal PCA coefficients.

    Returns:
        ``(B,)``.
    """
    return (alpha * alpha).sum(dim=1)


def e_lim(theta: Tensor, skeleton: Skeleton) -> Tensor:
    """Joint-limit prior (Eq. 4.9) via :meth:`hands.models.skeleton.Skeleton.limit_energy`.

    Args:
        theta: ``(B, 26)`` pose, or ``(B, 20)`` articulation angles only (radians).
        skeleton: supplies the limits.

    Returns:
        ``(B,)`` rad^2 (the global DOF are unlimited).
    """
    if theta.dim() == 2 and theta.shape[1] == 20:
        theta = torch.cat([theta.new_zeros(theta.shape[0], 6), theta], dim=1)
    return skeleton.limit_energy(theta)


# ---------------------------------------------------------------------------------------------- E_joint
def ray_distance(points: Tensor, rays: Tensor) -> Tensor:
    """Squared distance of points to rays through the camera centre ``|F - <F, r> r|^2`` (Eq. 4.10, 2-D case).

    Args:
        points: ``(..., 3)`` camera frame.
        rays: ``(..., 3)`` unit directions (the back-projected 2-D annotations).

    Returns:
        ``(...)`` squared distances, unit^2 of ``points``.
    """
    along = (points * rays).sum(-1, keepdim=True)
    perp = points - along * rays
    return (perp * perp).sum(-1)


def e_joint(
    pred: Tensor,
    target: Tensor,
    mask3d: Tensor,
    rays: Tensor | None = None,
    mask2d: Tensor | None = None,
    slack_mm: float = 0.0,
) -> Tensor:
    """Keypoint supervision with slack (Eq. 4.10-4.11): ``sum_j max(0, Phi_j - s)^2``, in mm^2.

    ``Phi_j`` is the 3D distance to the annotation where a 3-D label exists, otherwise the distance to the
    annotation's camera ray (2-D label). Keypoints with neither label contribute 0.

    Args:
        pred: ``(B, J, 3)`` predicted keypoints ``F_j``, camera frame, metres.
        target: ``(B, J, 3)`` 3-D annotations, metres (ignored where ``mask3d`` is False).
        mask3d: ``(B, J)`` bool, 3-D label present.
        rays: ``(B, J, 3)`` unit rays of 2-D labels (camera frame), or None.
        mask2d: ``(B, J)`` bool, 2-D-only label present (ignored where ``mask3d`` is True), or None.
        slack_mm: slack radius ``s``, mm (Eq. 4.11).

    Returns:
        ``(B,)`` mm^2.
    """
    if pred.shape != target.shape or pred.shape[:2] != mask3d.shape:
        raise ValueError(
            f"e_joint: pred {tuple(pred.shape)}, target {tuple(target.shape)}, mask3d {tuple(mask3d.shape)}"
        )
    p = pred * M_TO_MM
    diff = p - target * M_TO_MM
    sq = (diff * diff).sum(-1)  # Phi^2, 3-D case
    m3 = mask3d.to(torch.bool)
    use = m3
    if rays is not None and mask2d is not None:
        sq = torch.where(m3, sq, ray_distance(p, rays.to(p.dtype)))
        use = m3 | mask2d.to(torch.bool)
    if slack_mm > 0:
        phi = sq.clamp_min(torch.finfo(sq.dtype).tiny).sqrt()
        per = (phi - slack_mm).clamp_min(0.0) ** 2
    else:
        per = sq  # (Phi - 0)^2 without the square root (smooth at Phi = 0)
    return (per * use.to(per.dtype)).sum(dim=1)
