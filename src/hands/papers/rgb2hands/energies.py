"""The fitting energy of thesis 5.3 (Eq. 5.2-5.12) as weighted residual vectors for the batched LM.

Two parts:

* **Observation preprocessing** (:func:`prepare_observations`, once per frame, vectorised): from the five network
  maps (segmentation probabilities, dense matching, 12 heatmaps, intra-hand relative depth, inter-hand distance,
  normalised as in :mod:`hands.papers.rgb2hands.frames`) build the segmentation ``S = argmax`` (5.4.1), the dense
  matching map ``psi`` (Eq. 5.14-5.16), the per-hand occlusion-aware silhouette distance fields (5.5, Fig. 5.3),
  the 2-D keypoints ``Q_key`` (Eq. 5.18-5.19), the metric intra-hand depth ``Q_intra = alpha D_intra`` at ``psi``
  (Eq. 5.7) and ``q_inter`` from the median ensemble with the same-sign rule (Eq. 5.17).
* **Terms** (:class:`TermWeights`, A.5 exactly), each a function returning ``sqrt(lambda) x residual`` so that the
  LM minimises ``sum lambda r^2``: :func:`phi_dense` (5.4), :func:`phi_sil` (5.5), :func:`phi_key` (5.6),
  :func:`phi_intra` (5.7), :func:`phi_inter` (5.8), :func:`omega_0` (5.10), :func:`omega_overlap` (5.11),
  :func:`omega_scale` (5.12).

Parameters ``nu`` per frame (:data:`N_HAND` = 61 per hand, left then right, :func:`split_params`):
``betas (10) | articulation (45, axis-angle, rad) | global rotation (3, axis-angle, rad) | translation (3, m)``.

Units. Image terms are in pixels of a *reference image* of :data:`REFERENCE_PX` = 256 px width: a residual
measured in pixels of the actual (``W`` px wide) image is multiplied by ``256 / W`` (:func:`pixel_scale`, the ONE
place where resolution enters). The A.5 weights were set for the thesis's image resolution (not stated there);
256 px is this project's full camera (:func:`hands.data.motion.default_camera`) and the weights are used unchanged.
Depth terms (intra, inter, scale, translation in the temporal term) are in metres; angles in radians; shape
coefficients and dense features are unit-free (t_c = 0.04 in the units of
:func:`hands.render.two_hands.dense_features`).

Choices where the thesis leaves room (documented deviations):

* ``psi``: the hand-id feature ``sigma`` (0.5 right, 0 left) differs by 0.5 > t_c between the hands, so the
  nearest pixel of a vertex with distance < t_c is always on its own hand: the search runs over that hand's
  pixels only (same result, half the work). Background pixels take no part.
* Visibility: a vertex counts in Phi_dense and Phi_intra when ``psi(x) != empty`` AND it is seen in a render of
  the current estimate (redone with the boundary selection). Our dense embedding (3-D MDS of geodesic distances)
  puts a vertex on the back of a finger within t_c of the front pixel in front of it, so without this gate ~half
  the matches belong to hidden vertices, ~3-4 reference px off, and the term's minimum leaves the truth.
* Silhouette: the distance field is *signed* (pixels inside hand ``h`` negative, outside positive, distance to the
  boundary half-way between pixel centres), set to 0 on the other hand's pixels (Fig. 5.3); the residual is its
  bilinear value, whose square is ``DT^2`` of Eq. 5.5 (signed = smooth through 0 for LM). Boundary vertices are
  chosen from the current estimate's render (:func:`select_boundary`): fit vertices next to a model-to-background
  edge (not a hand-hand edge) of the rendered labels, not hidden, whose normal is within 60 deg of perpendicular to
  the viewing ray, and whose projection lies within 0.5 px of the rendered outline (the ``boundary_vertices``
  closest to it); each gets the normal weight ``1 - |n . ray|`` (Habermann et al. 2019 weight vertices by how
  grazing their normal is; this is our form of it). Choosing by the distance to the rendered outline keeps the
  term's minimum at the truth (vertices merely near the edge lie ~0.5 px inside and shrink the fit). The
  selection is redone at the start of every LM segment (``FitterConfig.boundary_updates`` segments per frame),
  not after every single iteration.
* ``psi`` sub-pixel: the matched pixel ``gamma`` is refined to ``gamma + delta`` (``|delta| <= 1`` px per axis) by
  one Gauss-Newton step on ``M(gamma + delta) ~ M(gamma) + G delta`` (``G`` the dense map's image gradient on the
  hand's pixels); at 64-128 px the pixel grid is coarse against the vertex spacing. Off with
  ``psi_subpixel=False``.
* Keypoints: the heatmap argmax is refined to sub-pixel by a 3-point parabola through the log heat (exact for a
  Gaussian heatmap); at 64 px a whole pixel is ~8 mm at 0.5 m. Off with ``key_subpixel=False``.
* Overlap: each collision sphere (centre ``c``, radius ``r``, :meth:`TwoHandModel.collision_spheres`) becomes an
  isotropic Gaussian with ``sigma = r / 3`` (the sphere holds the Gaussian's mass). The overlap of a pair is the
  closed-form product integral *normalised* by ``sqrt(int N_i^2 int N_j^2)`` (unit-free, 1 for identical
  Gaussians, independent of the length unit, which the thesis does not give):
  ``o_ij = (2 s_i s_j / (s_i^2 + s_j^2))^{3/2} exp(-|c_i - c_j|^2 / (2 (s_i^2 + s_j^2)))``. Pairs: every
  left/right pair and, within a hand, pairs of spheres on different fingers that do not touch in the rest pose
  (palm spheres only against the other hand). Only the ``overlap_pairs`` pairs with the largest overlap at the
  start of a segment enter the residual (the others are ~0).
* Pose prior ``1_{>t_theta}``: applied to each hand's 45-d articulation vector (its norm against t_theta), measured
  from the model's mean pose ``hands_mean`` (MANO's default, non-flat mean: "poses close to the mean pose are not
  penalized"); the A.6 recovery measures ``||theta_h||`` from the same mean. The fitted ``pose`` itself stays in
  the flat-mean axis-angle of :class:`~hands.models.two_hands.TwoHandModel`. (Measured from the flat hand, the
  generator's plausible poses have norms of 2-3.5 rad and t_r = 2.3 would clamp most of them.)
* Temporal term: on ``beta`` and the full ``theta`` (articulation, global rotation, translation) of each hand.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "N_HAND",
    "REFERENCE_PX",
    "Observations",
    "Posed",
    "PosedJacobian",
    "StackedPoser",
    "TermWeights",
    "fit_vertex_subset",
    "omega_0",
    "omega_overlap",
    "omega_scale",
    "overlap_candidates",
    "pair_overlap",
    "phi_dense",
    "phi_inter",
    "phi_intra",
    "phi_key",
    "phi_sil",
    "pixel_scale",
    "prepare_observations",
    "sample_bilinear",
    "select_boundary",
    "select_overlap_pairs",
    "split_params",
]

N_HAND = 61  # 10 betas + 45 articulation + 3 global rotation + 3 translation
N_BETAS = 10
REFERENCE_PX = 256
SIGMA_SIDE = (0.0, 0.5)  # sigma(LEFT), sigma(RIGHT) of Eq. 5.14
SPHERE_TO_SIGMA = 1.0 / 3.0


@dataclass(frozen=True)
class TermWeights:
    """Weights and thresholds of thesis A.5 (the defaults ARE A.5; change them only for an ablation)."""

    lambda_d: float = 0.003
    lambda_sil: float = 0.0045
    lambda_key: float = 0.005
    lambda_intra: float = 0.3
    lambda_inter: float = 0.1
    lambda_beta: float = 0.025
    lambda_theta: float = 0.0375
    lambda_tau: float = 0.3
    lambda_sym: float = 0.5
    lambda_n: float = 4.6e5
    lambda_s: float = 1e3
    t_theta: float = 0.1
    t_r: float = 2.3
    t_c: float = 0.04
    t_h: float = 0.7
    mu: float = 1.0


def pixel_scale(width: int) -> float:
    """Factor turning pixels of a ``width``-px image into pixels of the 256-px reference image (module docstring)."""
    return REFERENCE_PX / float(width)


def split_params(x: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``x (B, 122)`` -> ``betas (B, 2, 10)``, ``pose (B, 2, 45)``, ``global_orient (B, 2, 3)``,
    ``transl (B, 2, 3)``."""
    xh = x.reshape(x.shape[0], 2, N_HAND)
    return xh[..., :10], xh[..., 10:55], xh[..., 55:58], xh[..., 58:61]


def fit_vertex_subset(model, n: int | None) -> np.ndarray:
    """Indices of the ``n`` fit vertices (farthest-point sampling on the right template from the wrist side;
    the left hand shares the indexing); ``None`` or ``n >= V``: all vertices. ``(n,)`` int64, sorted."""
    v = model.right.v_template.detach().cpu().numpy().astype(np.float64)
    nv = v.shape[0]
    if n is None or n >= nv:
        return np.arange(nv)
    if n < 1:
        raise ValueError(f"fit_vertices must be >= 1 or None, got {n}")
    chosen = [0]
    d = np.linalg.norm(v - v[0], axis=1)
    for _ in range(n - 1):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(v - v[i], axis=1))
    return np.sort(np.asarray(chosen, dtype=np.int64))


@dataclass
class Posed:
    """Both hands posed from ``x (B, 122)`` (metres, camera frame; hand axis 1 = left, right).

    Attributes:
        vertices: ``(B, 2, Vf, 3)`` the fit vertices.
        keypoints: ``(B, 2, 21, 3)``.
        centres: ``(B, 2, S, 3)`` collision sphere centres.
        palm: ``(B, 2)`` palm length of each hand's shape (wrist -> middle MCP of the rest pose), metres.
    """

    vertices: Tensor
    keypoints: Tensor
    centres: Tensor
    palm: Tensor


class StackedPoser:
    """Poses both hands of a :class:`~hands.models.two_hands.TwoHandModel` in one call, only the fit vertices,
    the 21 keypoints and the collision sphere centres (the LM's inner loop; ``torch.func`` traceable).

    Args:
        model: the two-hand model (its dtype is used).
        vertex_idx: ``(Vf,)`` fit vertex indices (:func:`fit_vertex_subset`).
    """

    def __init__(self, model, vertex_idx: np.ndarray) -> None:
        hands = model.hands
        idx = torch.as_tensor(np.asarray(vertex_idx), dtype=torch.long)
        self.idx = idx
        tips = [m.fingertip_ids for m in hands]
        both = [torch.cat([idx, t]) for t in tips]  # fit vertices, then the 5 tips
        self.n_fit = int(idx.numel())
        self.rest = torch.stack([m.rest_joints_mean for m in hands])  # (2, 16, 3)
        self.jdirs = torch.stack([m.joint_shapedirs[..., :N_BETAS] for m in hands])  # (2, 16, 3, 10)
        self.v0 = torch.stack([m.v_template[b] for m, b in zip(hands, both, strict=True)])  # (2, n, 3)
        self.sdirs = torch.stack([m.shapedirs[b][..., :N_BETAS] for m, b in zip(hands, both, strict=True)])
        self.pdirs = torch.stack(
            [m.posedirs[b].reshape(-1, m.posedirs.shape[-1]).T for m, b in zip(hands, both, strict=True)]
        )  # (2, 135, 3n)
        self.w = torch.stack([m.lbs_weights[b] for m, b in zip(hands, both, strict=True)])  # (2, n, 16)
        self.parents = hands[0]._parents_tuple
        self.kp_index = hands[0]._kp_index
        sph = model.spheres
        self.sph_w = torch.stack([s.weights for s in sph])  # (2, S, 21)
        self.sph_j = torch.stack([s.joints for s in sph])  # (2, S)
        self.rest_tip0 = torch.stack([m.v_template[t] for m, t in zip(hands, tips, strict=True)])  # (2, 5, 3)
        self.rest_tipd = torch.stack([m.shapedirs[t][..., :N_BETAS] for m, t in zip(hands, tips, strict=True)])
        # the same buffers as 2-D right-hand matmul operands
        self._jdirs2 = self.jdirs.reshape(2, -1, N_BETAS).transpose(1, 2).contiguous()  # (2, 10, 48)
        self._sdirs2 = self.sdirs.reshape(2, -1, N_BETAS).transpose(1, 2).contiguous()  # (2, 10, 3n)
        self._tipd2 = self.rest_tipd.reshape(2, -1, N_BETAS).transpose(1, 2).contiguous()  # (2, 10, 15)
        self._wT = self.w.transpose(1, 2).contiguous()  # (2, 16, n)
        self._sphT = self.sph_w.transpose(1, 2).contiguous()  # (2, 21, S)

    def rest_keypoints(self, betas: Tensor) -> Tensor:
        """``(B, 2, 10)`` -> ``(B, 2, 21, 3)`` rest-pose keypoints of the shaped hands (model frame, m)."""
        j = self.rest + torch.einsum("bhk,hjck->bhjc", betas, self.jdirs)
        t = self.rest_tip0 + torch.einsum("bhk,hvck->bhvc", betas, self.rest_tipd)
        return torch.cat([j, t], 2)[:, :, self.kp_index]

    def __call__(self, x: Tensor) -> Posed:
        """``x (B, 122)`` -> :class:`Posed`. Every contraction with a constant buffer is a 2-D matmul with the
        buffer on the right (per hand), so that ``vmap`` over Jacobian tangents never copies the buffers."""
        from hands.models.lbs import batch_rigid_transform, pose_features
        from hands.models.rotations import axis_angle_to_matrix

        b = x.shape[0]
        betas, pose, go, tr = split_params(x)
        rot = axis_angle_to_matrix(torch.cat([go, pose], -1).reshape(2 * b, 16, 3))
        feats = pose_features(rot).reshape(b, 2, -1)
        rest, verts, rkp = [], [], []
        for h in range(2):
            bh = betas[:, h]
            rest.append(self.rest[h] + (bh @ self._jdirs2[h]).reshape(b, 16, 3))
            v = self.v0[h] + (bh @ self._sdirs2[h]).reshape(b, -1, 3)
            verts.append(v + (feats[:, h] @ self.pdirs[h]).reshape(b, -1, 3))
            tips = self.rest_tip0[h] + (bh @ self._tipd2[h]).reshape(b, 5, 3)
            rkp.append(torch.cat([rest[h], tips], 1)[:, self.kp_index])
        rest_t = torch.stack(rest, 1)
        joints, rel = batch_rigid_transform(rot, rest_t.reshape(2 * b, 16, 3), self.parents)
        rel = rel.reshape(b, 2, 16, 4, 4)
        joints = joints.reshape(b, 2, 16, 3)
        out_v, centres = [], []
        for h in range(2):
            a12 = rel[:, h, :, :3, :].reshape(b, 16, 12).transpose(1, 2)  # (B, 12, 16)
            t = (a12 @ self._wT[h]).transpose(1, 2).reshape(b, -1, 3, 4)  # (B, n, 3, 4)
            out_v.append(_rotate(t, verts[h]) + tr[:, h, None])
            c_rest = (rkp[h].transpose(1, 2) @ self._sphT[h]).transpose(1, 2)  # (B, S, 3)
            a = rel[:, h, self.sph_j[h]]  # (B, S, 4, 4)
            centres.append(_rotate(a, c_rest) + tr[:, h, None])
        v_all = torch.stack(out_v, 1)
        kp = torch.cat([joints + tr[:, :, None], v_all[:, :, self.n_fit :]], 2)[:, :, self.kp_index]
        rkp_t = torch.stack(rkp, 1)
        palm = (rkp_t[:, :, 9] - rkp_t[:, :, 0]).norm(dim=-1)
        return Posed(v_all[:, :, : self.n_fit], kp, torch.stack(centres, 1), palm)

    # ------------------------------------------------------------------ analytic Jacobian
    def _jacobian_buffers(self) -> dict[str, Tensor]:
        """Constants of :meth:`jacobian`, made once: descendant matrix, blended weights, rest-shape directions of
        the rigid points (the 16 joints, then the collision sphere centres) and of the rest keypoints."""
        if getattr(self, "_jbuf", None) is not None:
            return self._jbuf
        nj = len(self.parents)
        desc = torch.zeros(nj, nj, dtype=self.w.dtype)  # desc[m, j] = 1: j is m or a descendant of m
        for j in range(nj):
            k = j
            while k >= 0:
                desc[k, j] = 1.0
                k = self.parents[k]
        kp_rest_dirs = torch.cat([self.jdirs, self.rest_tipd], 1)[:, self.kp_index]  # (2, 21, 3, 10)
        sph_dirs = torch.einsum("hsi,hick->hsck", self.sph_w, kp_rest_dirs)  # (2, S, 3, 10)
        rigid_j = torch.cat([torch.arange(nj).expand(2, nj), self.sph_j], 1)  # (2, 16 + S)
        levels = []
        depth = [0] * nj
        for j in range(1, nj):
            depth[j] = depth[self.parents[j]] + 1
        for d in range(1, max(depth) + 1):
            ch = [j for j in range(nj) if depth[j] == d]
            levels.append((torch.tensor(ch), torch.tensor([self.parents[j] for j in ch])))
        self._jbuf = {
            "desc": desc,
            "wdesc": torch.einsum("mj,hvj->hvm", desc, self.w),  # (2, n, 16): weight of m's subtree
            "rigid_j": rigid_j,
            "rigid_anc": desc[:, rigid_j].permute(1, 2, 0).contiguous(),  # (2, 16 + S, 16): m is an ancestor
            "rigid_dirs": torch.cat([self.jdirs, sph_dirs], 1),  # (2, 16 + S, 3, 10)
            "kp_rest_dirs": kp_rest_dirs,
            "pdirs": self.pdirs.reshape(2 * (nj - 1), 9, -1),  # (2 x 15, 9, 3n)
            "rest_dirs": torch.cat([self._sdirs2, self.pdirs], 1).contiguous(),  # (2, 10 + 135, 3n)
            # (2, n, 15): the vertex has pose correctives of joint m + 1
            "cor": (self.pdirs.reshape(2, nj - 1, 9, -1, 3) != 0).any(-1).any(2).transpose(1, 2).contiguous(),
            "has_correctives": bool((self.pdirs != 0).any()),
            "levels": levels,
        }
        return self._jbuf

    def jacobian(self, x: Tensor, centres: bool = True, backend: str = "auto") -> tuple[Posed, PosedJacobian]:
        """The posed points and their analytic derivatives with respect to each hand's own 61 parameters.

        Derivation (per hand; ``Q_k`` world rotation, ``c_k`` world position of joint ``k`` before the
        translation, ``J_k(beta)`` rest joint, ``p~ = T + S beta + P f(R)`` a rest vertex with pose correctives,
        ``x = sum_k w_k (Q_k (p~ - J_k) + c_k) + t``):

        * translation: the identity;
        * a rotation ``w_m`` (joint ``m``; ``m = 0`` the global rotation): changing it rotates every transform of
          ``m``'s subtree ``D(m)`` about ``c_m`` with the world angular velocity ``Omega_m = Q_parent(m)
          J_l(w_m)`` (:func:`~hands.models.rotations.axis_angle_left_jacobian`), so
          ``dx/dw_m = Omega_m x (sum_{j in D(m)} w_j (Q_j (p~ - J_j) + c_j) - W_m c_m)`` with
          ``W_m = sum_{j in D(m)} w_j``, plus the pose correctives ``M P_m d vec(R_m - I)/dw_m`` with the blended
          rotation ``M = sum_k w_k Q_k`` (vertices only);
        * shape: ``dx/dbeta = M S + sum_k w_k E_k`` with ``E_k = dc_k/dbeta - Q_k dJ_k/dbeta`` and
          ``dc_k = dc_parent + Q_parent (dJ_k - dJ_parent)`` along the chain.

        Joints and sphere centres are "rigid points" (one joint, no correctives). Agrees with ``torch.func``
        forward mode of :meth:`__call__` to rounding (tests/papers/rgb2hands/test_jacobian.py).

        Args:
            x: ``(B, 122)``.
            centres: also the collision sphere centres (``False``: ``centres`` of both results are empty,
                ``(B, 2, 0, 3)`` and ``(B, 2, 0, 3, 61)``).
            backend: ``"numba"`` (the compiled loops of :mod:`hands.papers.rgb2hands._kernels`, several times
                faster), ``"torch"``, or ``"auto"``: numba when it imports.

        Returns:
            :class:`Posed` (as :meth:`__call__`) and :class:`PosedJacobian`.
        """
        from hands.models.rotations import axis_angle_left_jacobian, axis_angle_to_matrix, skew

        if backend not in ("auto", "numba", "torch"):
            raise ValueError(f"StackedPoser.jacobian: backend must be 'auto', 'numba' or 'torch', got {backend!r}")
        use_numba = backend == "numba" or (backend == "auto" and _kernels_available())
        jb = self._jacobian_buffers()
        b = x.shape[0]
        dt = x.dtype
        nj = len(self.parents)
        m1 = nj - 1
        betas, pose, go, tr = split_params(x)
        aa = torch.cat([go, pose], -1).reshape(b, 2, nj, 3)
        rest_j = self.rest + (betas.unsqueeze(2) @ self._jdirs2).reshape(b, 2, nj, 3)  # (B, 2, 16, 3)
        if use_numba:
            from hands.papers.rgb2hands import _kernels as kern

            rot = torch.empty(b, 2, nj, 3, 3, dtype=dt)
            q, omega = torch.empty_like(rot), torch.empty_like(rot)
            c, offs = torch.empty(b, 2, nj, 3, dtype=dt), torch.empty(b, 2, nj, 3, dtype=dt)
            dc, e = torch.empty(b, 2, nj, 3, N_BETAS, dtype=dt), torch.empty(b, 2, nj, 3, N_BETAS, dtype=dt)
            dr = torch.empty(b, 2, m1, 3, 9, dtype=dt)
            if "parents_np" not in jb:
                jb["parents_np"] = np.asarray(self.parents, dtype=np.int64)
                jb["jdirs_np"] = self.jdirs.contiguous().numpy()
            kern.kinematics(
                aa.contiguous().numpy(), rest_j.numpy(), jb["jdirs_np"], jb["parents_np"],
                *(t.numpy() for t in (rot, q, c, dc, omega, offs, e, dr)),
            )  # fmt: skip
        else:
            rot = axis_angle_to_matrix(aa)  # (B, 2, 16, 3, 3) local rotations
            jl = axis_angle_left_jacobian(aa)
            jd = self.jdirs.expand(b, -1, -1, -1, -1)  # (B, 2, 16, 3, 10)
            q = torch.empty(b, 2, nj, 3, 3, dtype=dt)
            c = torch.empty(b, 2, nj, 3, dtype=dt)
            dc = torch.empty(b, 2, nj, 3, N_BETAS, dtype=dt)
            q[:, :, 0] = rot[:, :, 0]
            c[:, :, 0] = rest_j[:, :, 0]
            dc[:, :, 0] = jd[:, :, 0]
            for ch, par in jb["levels"]:
                qp = q[:, :, par]
                q[:, :, ch] = qp @ rot[:, :, ch]
                c[:, :, ch] = c[:, :, par] + (qp @ (rest_j[:, :, ch] - rest_j[:, :, par])[..., None])[..., 0]
                dc[:, :, ch] = dc[:, :, par] + qp @ (jd[:, :, ch] - jd[:, :, par])
            qpar = q[:, :, [0, *self.parents[1:]]]  # a copy (advanced indexing)
            qpar[:, :, 0] = torch.eye(3, dtype=dt)
            omega = qpar @ jl  # (B, 2, 16, 3, 3): column i = world angular velocity of d/dw_m,i
            offs = c - (q @ rest_j[..., None])[..., 0]  # (B, 2, 16, 3): translation of A_k
            e = dc - q @ jd  # (B, 2, 16, 3, 10)
            # pose correctives: d vec(R_m - I) / d w_m,i = vec([J_l e_i]_x R_m), m = 1..15, through P_m
            dr = (skew(jl[:, :, 1:].transpose(-1, -2)) @ rot[:, :, 1:, None]).reshape(b, 2, m1, 3, 9)

        # ---- vertices (fit vertices + tips), with pose correctives
        feats = (rot[:, :, 1:] - torch.eye(3, dtype=dt)).reshape(b, 2, -1)  # (B, 2, 135)
        n = self.v0.shape[1]
        coef = torch.cat([betas, feats], -1).transpose(0, 1)  # (2, B, 145)
        vt = (self.v0.reshape(2, 1, -1) + coef @ jb["rest_dirs"]).reshape(2, b, n, 3).transpose(0, 1)
        if jb["has_correctives"]:
            dr = dr.permute(1, 2, 0, 3, 4).reshape(2 * m1, b * 3, 9)
            dp = (dr @ jb["pdirs"]).reshape(2, m1, b, 3, n, 3)  # d p~ / d w_m,i
        else:  # no pose correctives (the built-in hand): nothing to differentiate
            dp = torch.zeros(2, m1, 1, 3, 1, 3, dtype=dt)
        n_rigid = jb["rigid_j"].shape[1] if centres else nj
        rj = jb["rigid_j"][:, :n_rigid]
        hi = torch.arange(2)[:, None]
        r_rest = rest_j
        rkp = self.rest_keypoints_from(rest_j, betas)  # (B, 2, 21, 3)
        if centres:
            c_rest = self.sph_w[None] @ rkp  # (B, 2, S, 3)
            r_rest = torch.cat([rest_j, c_rest], 2)  # (B, 2, 16 + S, 3)
        if use_numba:
            xv, jv, xr, jr = self._jacobian_numba(q, offs, c, omega, e, vt, dp, dc, r_rest.contiguous(), rj, n_rigid)
        else:
            xv, jv, xr, jr = self._jacobian_torch(
                q, offs, c, omega, e, vt, dp, dc, r_rest, rj, hi, n_rigid, betas.shape[0]
            )
        return self._finish(xv, jv, xr, jr, tr, rkp)

    def _jacobian_numba(self, q, offs, c, omega, e, vt, dp, dc, r_rest, rj, n_rigid):
        from hands.papers.rgb2hands import _kernels as kern

        jb = self._jacobian_buffers()
        b, _, n, _ = vt.shape
        dt = vt.dtype
        if "skin" not in jb:
            sj, sw = kern.sparse_skin(self.w.numpy())
            jb["skin"] = (sj, sw)
            jb["desc_np"] = jb["desc"].numpy().astype(sw.dtype)
            jb["rigid_dirs_np"] = jb["rigid_dirs"].contiguous().numpy()
            jb["jdirs_np"] = self.jdirs.contiguous().numpy()
            jb["rigid_j_np"] = jb["rigid_j"].contiguous().numpy()
            jb["sdirs_np"] = self.sdirs.contiguous().numpy()
        sj, sw = jb["skin"]
        npy = [t.contiguous().numpy() for t in (q, offs, c, omega, e, vt, dp, dc)]
        xv = torch.empty(b, 2, n, 3, dtype=dt)
        jv = torch.empty(b, 2, n, 3, N_HAND, dtype=dt)
        if "cor_np" not in jb:
            jb["cor_np"] = jb["cor"].numpy().astype(np.uint8)
        kern.vertex_jacobian(*npy[:7], jb["sdirs_np"], sj, sw, jb["desc_np"], jb["cor_np"], xv.numpy(), jv.numpy())
        xr = torch.empty(b, 2, n_rigid, 3, dtype=dt)
        jr = torch.empty(b, 2, n_rigid, 3, N_HAND, dtype=dt)
        rdirs = jb["rigid_dirs_np"][:, :n_rigid]
        joint = np.ascontiguousarray(jb["rigid_j_np"][:, :n_rigid])
        kern.rigid_jacobian(
            npy[0],
            npy[1],
            npy[2],
            npy[3],
            npy[7],
            r_rest.numpy(),
            np.ascontiguousarray(rdirs),
            jb["jdirs_np"],
            joint,
            jb["desc_np"],
            xr.numpy(),
            jr.numpy(),
        )
        return xv, jv, xr, jr

    def _jacobian_torch(self, q, offs, c, omega, e, vt, dp, dc, r_rest, rj, hi, n_rigid, b):
        jb = self._jacobian_buffers()
        nj = len(self.parents)
        m1 = nj - 1
        n = vt.shape[2]
        dt = vt.dtype
        y = torch.einsum("bhjcd,bhvd->bhvjc", q, vt) + offs[:, :, None]  # (B, 2, n, 16, 3): A_j p~
        wy = self.w[None, ..., None] * y
        xv = wy.sum(3)  # (B, 2, n, 3) before translation
        z = torch.einsum("mj,bhvjc->bhvmc", jb["desc"], wy) - jb["wdesc"][None, ..., None] * c[:, :, None]
        blend = (self.w[None] @ q.reshape(b, 2, nj, 9)).reshape(b, 2, n, 3, 3)  # M per vertex
        if jb["has_correctives"]:
            dp = dp.permute(2, 0, 4, 1, 3, 5)  # (B, 2, n, 15, 3i, 3d)
            d_cor = blend.reshape(-1, 3, 3) @ dp.reshape(-1, 3 * m1, 3).transpose(1, 2)  # (B 2 n, 3c, 45)
        else:
            d_cor = torch.zeros(b, 2, n, 3, 3 * m1, dtype=dt)
        d_beta_v = blend @ self.sdirs + (self.w[None] @ e.reshape(b, 2, nj, -1)).reshape(b, 2, n, 3, N_BETAS)
        jv = torch.empty(b, 2, n, 3, N_HAND, dtype=dt)
        rot_v = _cross_columns(omega, z)  # (B, 2, n, 3c, 16, 3i)
        jv[..., :10] = d_beta_v
        jv[..., 10:55] = rot_v[..., 1:, :].reshape(b, 2, n, 3, 3 * m1) + d_cor.reshape(b, 2, n, 3, 3 * m1)
        jv[..., 55:58] = rot_v[..., 0, :]
        jv[..., 58:61] = torch.eye(3, dtype=dt)

        # ---- rigid points: 16 joints, then the sphere centres
        qr = q[:, hi, rj]  # (B, 2, N, 3, 3)
        xr = (qr @ r_rest[..., None])[..., 0] + offs[:, hi, rj]
        zr = (xr[:, :, :, None] - c[:, :, None]) * jb["rigid_anc"][None, :, :n_rigid, :, None]  # (B, 2, N, 16, 3)
        rot_r = _cross_columns(omega, zr)
        nr = xr.shape[2]
        jr = torch.empty(b, 2, nr, 3, N_HAND, dtype=dt)
        jr[..., :10] = qr @ (jb["rigid_dirs"][:, :n_rigid] - self.jdirs[hi, rj]) + dc[:, hi, rj]
        jr[..., 10:55] = rot_r[..., 1:, :].reshape(b, 2, nr, 3, 3 * m1)
        jr[..., 55:58] = rot_r[..., 0, :]
        jr[..., 58:61] = torch.eye(3, dtype=dt)
        return xv, jv, xr, jr

    def _finish(self, xv, jv, xr, jr, tr, rkp) -> tuple[Posed, PosedJacobian]:
        jb = self._jacobian_buffers()
        nj = len(self.parents)
        xv = xv + tr[:, :, None]
        xr = xr + tr[:, :, None]
        kp = torch.cat([xr[:, :, :nj], xv[:, :, self.n_fit :]], 2)[:, :, self.kp_index]
        dkp = torch.cat([jr[:, :, :nj], jv[:, :, self.n_fit :]], 2)[:, :, self.kp_index]
        diff = rkp[:, :, 9] - rkp[:, :, 0]
        palm = diff.norm(dim=-1)
        ddiff = jb["kp_rest_dirs"][:, 9] - jb["kp_rest_dirs"][:, 0]  # (2, 3, 10)
        dpalm = ((diff / palm[..., None])[..., None, :] @ ddiff)[..., 0, :]  # (B, 2, 10)
        posed = Posed(xv[:, :, : self.n_fit], kp, xr[:, :, nj:], palm)
        jac = PosedJacobian(jv[:, :, : self.n_fit], dkp, jr[:, :, nj:], dpalm)
        return posed, jac

    def rest_keypoints_from(self, rest_joints: Tensor, betas: Tensor) -> Tensor:
        """Rest keypoints ``(B, 2, 21, 3)`` from already shaped rest joints ``(B, 2, 16, 3)`` and ``betas``."""
        tips = self.rest_tip0 + torch.einsum("bhk,hvck->bhvc", betas, self.rest_tipd)
        return torch.cat([rest_joints, tips], 2)[:, :, self.kp_index]


def _kernels_available() -> bool:
    from hands.papers.rgb2hands import _kernels

    return _kernels.AVAILABLE


def _cross_columns(omega: Tensor, z: Tensor) -> Tensor:
    """``out[..., v, c, m, i] = (omega[..., m, :, i] x z[..., v, m, :])_c``: ``omega (B, 2, M, 3, 3)`` (columns =
    vectors), ``z (B, 2, N, M, 3)`` -> ``(B, 2, N, 3, M, 3)`` (the layout of the Jacobian's rotation columns),
    written as component products (a batched 3 x 3 matmul per point is far slower)."""
    w = omega[:, :, None]  # (B, 2, 1, M, 3c, 3i)
    zc = z[..., None]  # (B, 2, N, M, 3c, 1)
    out = [
        w[..., (c + 1) % 3, :] * zc[..., (c + 2) % 3, :] - w[..., (c + 2) % 3, :] * zc[..., (c + 1) % 3, :]
        for c in range(3)
    ]
    return torch.stack(out, 3)


@dataclass
class PosedJacobian:
    """Derivatives of :class:`Posed` with respect to each point's own hand's 61 parameters (the other hand's are
    0), last axis in :func:`split_params` order ``betas | articulation | global rotation | translation``.

    Attributes:
        vertices: ``(B, 2, Vf, 3, 61)`` metres per unit.
        keypoints: ``(B, 2, 21, 3, 61)``.
        centres: ``(B, 2, S, 3, 61)``.
        palm: ``(B, 2, 10)`` (shape only).
    """

    vertices: Tensor
    keypoints: Tensor
    centres: Tensor
    palm: Tensor


def _rotate(t: Tensor, p: Tensor) -> Tensor:
    """``t (..., 3, >=3)`` affine (rotation columns 0-2, optional translation column 3), ``p (..., 3)`` ->
    ``t[:, :3] p (+ t[:, 3])``, written as three column products (a ``sum`` over a length-3 axis is slow)."""
    out = t[..., :3, 0] * p[..., 0:1] + t[..., :3, 1] * p[..., 1:2] + t[..., :3, 2] * p[..., 2:3]
    return out + t[..., :3, 3] if t.shape[-1] > 3 else out


def _intrinsics(K: Tensor) -> tuple:
    """``(fx, s, cx, fy, cy)`` of ``K (3, 3)``: Python numbers for a plain tensor (one conversion instead of five
    0-d tensor indexings per call; a number is cast to the points' dtype exactly as the 0-d tensor of that dtype
    is), else the 0-d tensors (autograd or ``torch.func`` tracking ``K``)."""
    if isinstance(K, Tensor) and not K.requires_grad and not torch._C._functorch.is_functorch_wrapped_tensor(K):
        (fx, s, cx), (_, fy, cy), _ = K.tolist()
        return fx, s, cx, fy, cy
    return K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]


def project_k(points: Tensor, K: Tensor) -> Tensor:
    """``(..., 3)`` metres -> ``(..., 2)`` pixels with ``K (3, 3)`` (no skew assumed beyond K[0, 1])."""
    fx, s, cx, fy, cy = _intrinsics(K)
    z = points[..., 2]
    u = fx * points[..., 0] / z + s * points[..., 1] / z + cx
    v = fy * points[..., 1] / z + cy
    return torch.stack([u, v], -1)


def project_jacobian(points: Tensor, K: Tensor) -> Tensor:
    """``d project_k / d points``: ``(..., 3)`` metres -> ``(..., 2, 3)`` pixels per metre."""
    x, y, z = points.unbind(-1)
    iz = 1.0 / z
    fx, s, _, fy, _ = _intrinsics(K)
    zero = torch.zeros_like(z)
    du = torch.stack([fx * iz, s * iz, -(fx * x + s * y) * iz * iz], -1)
    dv = torch.stack([zero, fy * iz, -fy * y * iz * iz], -1)
    return torch.stack([du, dv], -2)


# ------------------------------------------------------------------------------------------ observations
@dataclass
class Observations:
    """Everything the terms read, for ``N`` frames (torch tensors in the fitter's dtype unless noted).

    Attributes:
        seg: ``(N, H, W)`` int64 segmentation {0 bg, 1 left, 2 right} (argmax of the probabilities).
        psi_uv: ``(N, 2, V, 2)`` pixel ``(u, v)`` matched to each vertex (Eq. 5.15), 0 where invalid.
        psi_valid: ``(N, 2, V)`` bool, ``psi(x) != empty`` (Eq. 5.16).
        q_intra: ``(N, 2, V)`` metres, ``alpha D_intra(psi(x))`` (Eq. 5.7), 0 where invalid.
        sdf: ``(N, 2, H, W)`` pixels (of the actual image), signed distance to each hand's silhouette edge,
            0 on the other hand's pixels.
        key_uv: ``(N, 12, 2)`` pixels, ``Q_key`` (left FIT_KP then right FIT_KP).
        key_valid: ``(N, 12)`` bool, heat max > t_h (Eq. 5.19).
        d_hand: ``(N, 2)`` the medians ``d_left, d_right`` of Eq. 5.17 (unit-free, NaN when a hand has no pixel).
        q_inter: ``(N,)`` metres, ``alpha d_inter`` (0 in the same-sign case).
        alpha: ``(N,)`` metres, the palm length used.
        width, height: image size, pixels.
    """

    seg: Tensor
    psi_uv: Tensor
    psi_valid: Tensor
    q_intra: Tensor
    sdf: Tensor
    key_uv: Tensor
    key_valid: Tensor
    d_hand: Tensor
    q_inter: Tensor
    alpha: Tensor
    width: int
    height: int

    def __len__(self) -> int:
        return int(self.seg.shape[0])

    def to(self, dtype: torch.dtype) -> Observations:
        """The same observations with the floating-point fields in ``dtype`` (int/bool fields unchanged)."""
        names = ("seg", "psi_uv", "psi_valid", "q_intra", "sdf", "key_uv", "key_valid", "d_hand", "q_inter", "alpha")
        out = {n: getattr(self, n) for n in names}
        out = {n: v.to(dtype) if v.is_floating_point() else v for n, v in out.items()}
        return Observations(**out, width=self.width, height=self.height)

    def take(self, index) -> Observations:
        """The frames at ``index`` (int, slice or index tensor) as a new :class:`Observations`."""
        names = ("seg", "psi_uv", "psi_valid", "q_intra", "sdf", "key_uv", "key_valid", "d_hand", "q_inter", "alpha")
        out = {n: getattr(self, n)[index] for n in names}
        return Observations(**out, width=self.width, height=self.height)


def _signed_distance(mask: np.ndarray, other: np.ndarray) -> np.ndarray:
    """Signed distance (pixels) to the edge of ``mask`` (H, W) bool, half-way between pixel centres: negative
    inside, positive outside, 0 on ``other`` (the other hand's pixels, Fig. 5.3)."""
    from scipy.ndimage import distance_transform_edt

    if not mask.any():
        return np.where(other, 0.0, float(max(mask.shape))).astype(np.float64)
    d_out = distance_transform_edt(~mask)  # outside: distance to the nearest hand pixel centre
    d_in = distance_transform_edt(mask)  # inside: distance to the nearest non-hand pixel centre
    sdf = np.where(mask, -(d_in - 0.5), d_out - 0.5)
    return np.where(other, 0.0, sdf)


def _subpixel(heat: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parabola through the log heat at the argmax and its two neighbours, per axis (clamped to +-0.5 px)."""
    n, c, h, w = heat.shape
    lh = np.log(np.clip(heat, 1e-12, None))
    ni, ci = np.meshgrid(np.arange(n), np.arange(c), indexing="ij")

    def off(a, b, m):
        den = a - 2.0 * m + b
        o = np.where(den < -1e-12, 0.5 * (a - b) / np.where(den < -1e-12, den, -1.0), 0.0)
        return np.clip(o, -0.5, 0.5)

    r0, r1 = np.clip(rows - 1, 0, h - 1), np.clip(rows + 1, 0, h - 1)
    c0, c1 = np.clip(cols - 1, 0, w - 1), np.clip(cols + 1, 0, w - 1)
    m = lh[ni, ci, rows, cols]
    dr = np.where((rows > 0) & (rows < h - 1), off(lh[ni, ci, r0, cols], lh[ni, ci, r1, cols], m), 0.0)
    dc = np.where((cols > 0) & (cols < w - 1), off(lh[ni, ci, rows, c0], lh[ni, ci, rows, c1], m), 0.0)
    return rows + dr, cols + dc


def _dense_gradients_at(dense: np.ndarray, mask: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Image gradients (d/du, d/dv) of the dense map ``(3, H, W)`` inside ``mask`` at the pixels ``(rows, cols)
    (N,)``: ``(N, 3, 2)``; central differences where both neighbours are in the mask, one-sided where one is, 0
    where none is (or the pixel is outside the mask)."""
    h, w = mask.shape
    out = np.zeros((rows.size, dense.shape[0], 2))
    here = dense[:, rows, cols]  # (3, N)
    for ax, (dr, dc) in enumerate(((0, 1), (1, 0))):
        rf, cf, rb, cb = rows + dr, cols + dc, rows - dr, cols - dc
        fwd = (rf < h) & (cf < w) & mask[np.minimum(rf, h - 1), np.minimum(cf, w - 1)]
        bwd = (rb >= 0) & (cb >= 0) & mask[np.maximum(rb, 0), np.maximum(cb, 0)]
        df = dense[:, np.minimum(rf, h - 1), np.minimum(cf, w - 1)] - here
        db = here - dense[:, np.maximum(rb, 0), np.maximum(cb, 0)]
        grad = np.where(fwd & bwd, 0.5 * (df + db), np.where(fwd, df, np.where(bwd, db, 0.0)))
        out[..., ax] = np.where(mask[rows, cols], grad, 0.0).T
    return out


def prepare_observations(
    seg_prob: np.ndarray,
    dense: np.ndarray,
    heat: np.ndarray,
    intra: np.ndarray,
    inter: np.ndarray,
    features: np.ndarray,
    alpha: float | np.ndarray,
    weights: TermWeights | None = None,
    key_subpixel: bool = True,
    dtype: torch.dtype = torch.float32,
    psi_subpixel: bool = True,
    vertices: np.ndarray | None = None,
) -> Observations:
    """Preprocess network outputs of ``N`` frames (module docstring; thesis 5.4.1).

    Args:
        seg_prob: ``(N, 3, H, W)`` class probabilities (bg, left, right).
        dense: ``(N, 3, H, W)`` dense matching features (units of ``dense_features``).
        heat: ``(N, 12, H, W)`` keypoint heatmaps (peak 1), left FIT_KP then right FIT_KP.
        intra: ``(N, H, W)`` intra-hand relative depth / palm length.
        inter: ``(N, H, W)`` inter-hand distance / palm length.
        features: ``(V, 3)`` ``eta`` of the model vertices (:func:`hands.render.two_hands.dense_features`).
        alpha: palm length, metres (scalar or ``(N,)``).
        weights: thresholds t_c, t_h (A.5 by default).
        key_subpixel: refine the heat argmax to sub-pixel (module docstring).
        dtype: float dtype of the returned tensors.
        psi_subpixel: refine each match ``psi(x)`` within +-1 px by one Gauss-Newton step on the linearised dense
            map (module docstring).
        vertices: indices of the vertices whose matches ``psi`` (and ``q_intra``) are computed — the fitter's fit
            vertices, the only ones its terms read; the others are left invalid (``psi_valid`` False, 0). ``None``:
            every vertex. The matches of the computed vertices are the same either way.

    Returns:
        :class:`Observations` (``psi_*`` and ``q_intra`` over all ``V`` vertices).
    """
    w_ = weights or TermWeights()
    seg_prob = np.asarray(seg_prob)
    if seg_prob.ndim != 4 or seg_prob.shape[1] != 3:
        raise ValueError(f"prepare_observations: seg_prob must be (N, 3, H, W), got {seg_prob.shape}")
    n, _, h, w = seg_prob.shape
    for name, a, shp in (
        ("dense", dense, (n, 3, h, w)),
        ("heat", heat, (n, 12, h, w)),
        ("intra", intra, (n, h, w)),
        ("inter", inter, (n, h, w)),
    ):
        if np.shape(a) != shp:
            raise ValueError(f"prepare_observations: {name} must be {shp}, got {np.shape(a)}")
    features = np.asarray(features)
    nv = features.shape[0]
    sub = np.arange(nv) if vertices is None else np.asarray(vertices, dtype=np.int64).reshape(-1)
    if sub.size and (sub.min() < 0 or sub.max() >= nv):
        raise ValueError(f"prepare_observations: vertices must index the {nv} features")
    feats_np = np.asarray(features[sub], dtype=np.float64)
    feats = torch.as_tensor(feats_np.astype(np.float32))
    alpha_n = np.broadcast_to(np.asarray(alpha, dtype=np.float64), (n,)).copy()
    if not (np.isfinite(alpha_n).all() and (alpha_n > 0).all()):
        raise ValueError(f"prepare_observations: alpha must be a positive length in metres, got {alpha!r}")
    seg = np.asarray(seg_prob).argmax(1)  # (N, H, W)
    dense_t = torch.as_tensor(np.asarray(dense, dtype=np.float32))
    psi_uv = np.zeros((n, 2, nv, 2))
    psi_valid = np.zeros((n, 2, nv), dtype=bool)
    q_intra = np.zeros((n, 2, nv))
    sdf = np.zeros((n, 2, h, w))
    d_hand = np.full((n, 2), np.nan)
    q_inter = np.zeros(n)
    intra = np.asarray(intra, dtype=np.float64)
    inter = np.asarray(inter, dtype=np.float64)
    for i in range(n):
        for hnd in range(2):
            mask = seg[i] == hnd + 1
            sdf[i, hnd] = _signed_distance(mask, seg[i] == 2 - hnd)
            rr, cc = np.nonzero(mask)
            if rr.size == 0:
                continue
            pix = dense_t[i][:, rr, cc].T  # (P, 3); sigma equal on both sides: drops out of the distance
            dmin, arg = torch.cdist(feats, pix).min(dim=1)  # (V',) over the computed vertices
            ok = (dmin < w_.t_c).numpy()
            a = arg.numpy()
            uv_i = np.stack([cc[a], rr[a]], 1).astype(np.float64)
            if psi_subpixel:
                dn = np.asarray(dense[i], dtype=np.float64)
                g = _dense_gradients_at(dn, mask, rr[a], cc[a])  # (V', 3, 2)
                res = dn[:, rr[a], cc[a]].T - feats_np  # (V', 3)
                gtg = np.einsum("vci,vcj->vij", g, g) + 1e-6 * np.eye(2)
                step = -np.linalg.solve(gtg, np.einsum("vci,vc->vi", g, res)[..., None])[..., 0]
                uv_i = uv_i + np.clip(step, -1.0, 1.0)
            psi_uv[i, hnd, sub] = np.where(ok[:, None], uv_i, 0.0)
            psi_valid[i, hnd, sub] = ok
            q_intra[i, hnd, sub] = np.where(ok, alpha_n[i] * intra[i, rr[a], cc[a]], 0.0)
            d_hand[i, hnd] = np.median(inter[i, rr, cc])
        dl, dr = d_hand[i]
        if np.isfinite(dl) and np.isfinite(dr) and dl * dr < 0:
            q_inter[i] = alpha_n[i] * 0.5 * (dl - dr)
        elif np.isfinite(dl) and not np.isfinite(dr):
            q_inter[i] = alpha_n[i] * dl
        elif np.isfinite(dr) and not np.isfinite(dl):
            q_inter[i] = -alpha_n[i] * dr
    heat = np.asarray(heat, dtype=np.float64)
    flat = heat.reshape(n, 12, -1)
    am = flat.argmax(-1)
    rows, cols = am // w, am % w
    conf = np.take_along_axis(flat, am[..., None], -1)[..., 0]
    if key_subpixel:
        rows, cols = _subpixel(heat, rows, cols)
    key_uv = np.stack([cols, rows], -1).astype(np.float64)

    def t(a, dt=dtype):
        return torch.as_tensor(np.asarray(a), dtype=dt)

    return Observations(
        seg=t(seg, torch.long),
        psi_uv=t(psi_uv),
        psi_valid=t(psi_valid, torch.bool),
        q_intra=t(q_intra),
        sdf=t(sdf),
        key_uv=t(key_uv),
        key_valid=t(conf > w_.t_h, torch.bool),
        d_hand=t(d_hand),
        q_inter=t(q_inter),
        alpha=t(alpha_n),
        width=int(w),
        height=int(h),
    )


# ------------------------------------------------------------------------------------------ terms
def _plain_cpu(*tensors: Tensor) -> bool:
    """:func:`hands._numba.plain_cpu` (numba present, plain CPU float tensors) and this module's compiled loops
    importable."""
    from hands._numba import plain_cpu
    from hands.papers.rgb2hands import _kernels

    return _kernels.AVAILABLE and plain_cpu(*tensors)


def _compiled_lookup_ok(img: Tensor, uv: Tensor) -> bool:
    """Whether :func:`sample_bilinear` may use the compiled loop: :func:`_plain_cpu` and an image of at least
    2 x 2."""
    return img.shape[-1] >= 2 and img.shape[-2] >= 2 and _plain_cpu(img, uv)


def sample_bilinear(img: Tensor, uv: Tensor, with_grad: bool = False) -> Tensor | tuple[Tensor, Tensor]:
    """Bilinear lookup: ``img (B, C, H, W)``, ``uv (B, C, N, 2)`` pixels -> ``(B, C, N)``; clamped to the image.

    The cell's corner is clamped as an integer to ``[0, W - 2] x [0, H - 2]`` (a float margin such as
    ``W - 1.000001`` rounds back to ``W - 1`` in float32 and then reads past the last row); a point on the last
    row or column gets fraction 1 in its cell, the same value. A non-finite point reads NaN (so the energy says
    so) instead of indexing with ``floor(NaN)``.

    With ``with_grad`` also the derivative ``(B, C, N, 2)`` (d/du, d/dv, per pixel) of the interpolant, as
    autograd gives it: 0 along an axis where the point was clamped to the image.

    Without autograd or ``torch.func`` in play (plain CPU tensors, e.g. the analytic Jacobian's pass) the lookup is
    one compiled loop (:func:`hands.papers.rgb2hands._kernels.bilinear`, the same operations in the same dtype)
    instead of ~30 torch operations."""
    b, c, h, w = img.shape
    if _compiled_lookup_ok(img, uv):
        from hands.papers.rgb2hands import _kernels

        im = np.ascontiguousarray(img.numpy())
        pts = np.ascontiguousarray(uv.numpy())
        consts = np.array([0, 1, w - 1, h - 1, w - 2, h - 2], dtype=im.dtype)
        out = np.empty(pts.shape[:3], dtype=im.dtype)
        grad = np.empty(pts.shape if with_grad else (0, 0, 0, 2), dtype=im.dtype)
        _kernels.bilinear(im, pts, consts, out, grad, with_grad)
        return (torch.from_numpy(out), torch.from_numpy(grad)) if with_grad else torch.from_numpy(out)
    bad = ~(torch.isfinite(uv[..., 0]) & torch.isfinite(uv[..., 1]))  # NaN / inf points: NaN out, never an index
    u = torch.where(bad, torch.zeros_like(uv[..., 0]), uv[..., 0]).clamp(0.0, w - 1.0)
    v = torch.where(bad, torch.zeros_like(uv[..., 1]), uv[..., 1]).clamp(0.0, h - 1.0)
    u0 = torch.floor(u).clamp(max=w - 2).detach()
    v0 = torch.floor(v).clamp(max=h - 2).detach()
    fu, fv = u - u0, v - v0
    i0 = (v0.long() * w + u0.long()).reshape(b, c, -1)
    flat = img.reshape(b, c, h * w)

    def g(off):
        return torch.gather(flat, 2, i0 + off).reshape(u.shape)

    g00, g01, g10, g11 = g(0), g(1), g(w), g(w + 1)
    top = (1 - fu) * g00 + fu * g01
    bot = (1 - fu) * g10 + fu * g11
    out = (1 - fv) * top + fv * bot
    out = torch.where(bad, torch.full_like(out, float("nan")), out)
    if not with_grad:
        return out
    inside_u = (uv[..., 0] >= 0.0) & (uv[..., 0] <= w - 1.0)
    inside_v = (uv[..., 1] >= 0.0) & (uv[..., 1] <= h - 1.0)
    du = ((1 - fv) * (g01 - g00) + fv * (g11 - g10)) * inside_u
    dv = (bot - top) * inside_v
    return out, torch.stack([du, dv], -1)


def phi_dense(uv: Tensor, obs: Observations, vidx: Tensor, tw: TermWeights, active: Tensor | None = None) -> Tensor:
    """Eq. 5.4: ``sqrt(lambda_d) s (Pi(x) - psi(x))`` on matched vertices; ``uv (B, 2, Vf, 2)`` px -> ``(B, 4 Vf)``
    reference pixels (``s`` = :func:`pixel_scale`); ``active (B, 2, Vf)`` bool: also seen in the current estimate
    (module docstring; ``None`` = every matched vertex)."""
    valid = obs.psi_valid[:, :, vidx]
    valid = (valid if active is None else valid & active)[..., None].to(uv.dtype)
    r = (uv - obs.psi_uv[:, :, vidx]) * valid
    return (tw.lambda_d**0.5 * pixel_scale(obs.width)) * r.reshape(uv.shape[0], -1)


def phi_sil(uv_b: Tensor, weight_b: Tensor, obs: Observations, tw: TermWeights) -> Tensor:
    """Eq. 5.5: ``sqrt(lambda_sil) w_b s SDF_h(Pi(x_b))``; ``uv_b (B, 2, Nb, 2)`` boundary-vertex pixels,
    ``weight_b (B, 2, Nb)`` normal weights (0 = padding) -> ``(B, 2 Nb)`` reference pixels."""
    d = sample_bilinear(obs.sdf, uv_b)
    return (tw.lambda_sil**0.5 * pixel_scale(obs.width)) * (weight_b * d).reshape(uv_b.shape[0], -1)


def phi_key(uv_kp: Tensor, obs: Observations, tw: TermWeights) -> Tensor:
    """Eq. 5.6: ``uv_kp (B, 12, 2)`` projected FIT_KP keypoints (left then right) -> ``(B, 24)`` reference px."""
    r = (uv_kp - obs.key_uv) * obs.key_valid[..., None].to(uv_kp.dtype)
    return (tw.lambda_key**0.5 * pixel_scale(obs.width)) * r.reshape(uv_kp.shape[0], -1)


def phi_intra(
    verts: Tensor, roots: Tensor, obs: Observations, vidx: Tensor, tw: TermWeights, active: Tensor | None = None
) -> Tensor:
    """Eq. 5.7: ``verts (B, 2, Vf, 3)``, ``roots (B, 2, 3)`` metres -> ``(B, 2 Vf)`` metres (weighted);
    ``active`` as :func:`phi_dense`."""
    rel = verts[..., 2] - roots[:, :, None, 2]
    valid = obs.psi_valid[:, :, vidx]
    valid = valid if active is None else valid & active
    r = (obs.q_intra[:, :, vidx] - rel) * valid.to(verts.dtype)
    return tw.lambda_intra**0.5 * r.reshape(verts.shape[0], -1)


def phi_inter(roots: Tensor, obs: Observations, tw: TermWeights) -> Tensor:
    """Eq. 5.8: ``roots (B, 2, 3)`` metres -> ``(B, 1)`` metres (weighted)."""
    return tw.lambda_inter**0.5 * (roots[:, 0, 2] - roots[:, 1, 2] - obs.q_inter)[:, None]


def omega_0(
    x: Tensor, prev: Tensor | None, tw: TermWeights, prior: bool = True, pose_mean: Tensor | None = None
) -> Tensor:
    """Eq. 5.10 as residuals ``(B, R0)``: shape Tikhonov (20), thresholded articulation (90), symmetry (10) when
    ``prior``; temporal on betas and the full theta (122) when ``prev (B, 122)`` is given. The articulation is
    measured from ``pose_mean (2, 45)`` (the model's mean pose, module docstring; ``None`` = 0)."""
    betas, pose, _, _ = split_params(x)
    if pose_mean is not None:
        pose = pose - pose_mean
    parts = []
    if prior:
        parts.append(tw.lambda_beta**0.5 * betas.reshape(x.shape[0], -1))
        on = (pose.detach().norm(dim=-1, keepdim=True) > tw.t_theta).to(x.dtype)
        parts.append(tw.lambda_theta**0.5 * (pose * on).reshape(x.shape[0], -1))
        parts.append(tw.lambda_sym**0.5 * (betas[:, 0] - betas[:, 1]))
    if prev is not None:
        parts.append(tw.lambda_tau**0.5 * (prev - x))
    return torch.cat(parts, 1) if parts else x[:, :0]


def omega_scale(palm: Tensor, alpha: Tensor, tw: TermWeights) -> Tensor:
    """Eq. 5.12: ``palm (B, 2)``, ``alpha (B,)`` metres -> ``(B, 2)`` metres (weighted)."""
    return tw.lambda_s**0.5 * (palm - alpha[:, None])


def pair_overlap(ci: Tensor, si: Tensor, cj: Tensor, sj: Tensor) -> Tensor:
    """Normalised Gaussian overlap (module docstring): centres ``(..., 3)``, sigmas ``(...)`` -> ``(...)`` in [0, 1]."""
    return _overlap_of_distance(((ci - cj) ** 2).sum(-1), si, sj)


def _overlap_of_distance(d2: Tensor, si: Tensor, sj: Tensor) -> Tensor:
    """:func:`pair_overlap` from the squared centre distance ``d2``."""
    s2 = si * si + sj * sj
    return (2.0 * si * sj / s2) ** 1.5 * torch.exp(-d2 / (2.0 * s2))


def overlap_candidates(model) -> Tensor:
    """``(2S, 2S)`` bool: the sphere pairs of Eq. 5.11 over the stacked (left S, right S) spheres, upper triangle:
    every left/right pair; within a hand, different fingers not touching in the mean-shape rest pose."""
    s = model.spheres[0].n_spheres
    out = torch.zeros(2 * s, 2 * s, dtype=torch.bool)
    out[:s, s:] = True
    for h, sph in enumerate(model.spheres):
        z = torch.zeros(1, model.n_betas, dtype=sph.weights.dtype)
        c = sph.rest_centers(z)[0]
        r = sph.radii(z)[0]
        touching = torch.cdist(c, c) < r[:, None] + r[None, :]
        f = sph.finger
        ok = (f[:, None] >= 0) & (f[None, :] >= 0) & (f[:, None] != f[None, :]) & ~touching
        out[h * s : (h + 1) * s, h * s : (h + 1) * s] = torch.triu(ok, diagonal=1)
    return out


def select_overlap_pairs(centres: Tensor, sigmas: Tensor, candidates: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """The ``k`` candidate pairs with the largest overlap now: ``centres (B, 2, S, 3)``, ``sigmas (B, 2, S)``,
    ``candidates`` the ``(2S, 2S)`` bool matrix of :func:`overlap_candidates` or its ``(Nc, 2)`` long
    ``nonzero()`` (made once by the caller) -> ``pairs (B, k, 2)`` long into the stacked 2S spheres and
    ``mask (B, k)`` (False = padding). Only the candidate pairs are evaluated (one compiled loop for plain CPU
    tensors, :func:`hands.papers.rgb2hands._kernels.candidate_overlaps`)."""
    b = centres.shape[0]
    c = centres.reshape(b, -1, 3)
    s = sigmas.reshape(b, -1)
    cand = torch.nonzero(candidates) if candidates.dtype == torch.bool else candidates
    if _plain_cpu(c, s):
        from hands.papers.rgb2hands import _kernels

        o = torch.empty(b, cand.shape[0], dtype=c.dtype)
        _kernels.candidate_overlaps(
            np.ascontiguousarray(c.numpy()), np.ascontiguousarray(s.numpy()), cand.contiguous().numpy(), o.numpy()
        )
    else:
        n = c.shape[1]
        flat = cand[:, 0] * n + cand[:, 1]
        d2 = torch.cdist(c, c, compute_mode="donot_use_mm_for_euclid_dist").reshape(b, -1)[:, flat] ** 2
        o = _overlap_of_distance(d2, s[:, cand[:, 0]], s[:, cand[:, 1]])  # every candidate (B, Nc)
    k = min(k, int(cand.shape[0]))
    val, top = o.topk(k, dim=1)
    return cand[top], val > 1e-8


def omega_overlap(centres: Tensor, sigmas: Tensor, pairs: Tensor, mask: Tensor, tw: TermWeights) -> Tensor:
    """Eq. 5.11: ``sqrt(lambda_N) o_ij`` for the selected pairs -> ``(B, k)`` (unit-free)."""
    b = centres.shape[0]
    c = centres.reshape(b, -1, 3)
    s = sigmas.reshape(b, -1)
    i, j = pairs[..., 0], pairs[..., 1]
    ci = torch.gather(c, 1, i[..., None].expand(-1, -1, 3))
    cj = torch.gather(c, 1, j[..., None].expand(-1, -1, 3))
    o = pair_overlap(ci, torch.gather(s, 1, i), cj, torch.gather(s, 1, j))
    return tw.lambda_n**0.5 * o * mask.to(o.dtype)


def _bilinear_np(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """:func:`sample_bilinear` for one ``(H, W)`` numpy image at pixel coordinates ``u, v (N,)`` (same clamping)."""
    h, w = img.shape
    bad = ~(np.isfinite(u) & np.isfinite(v))  # NaN out, never an index
    u = np.clip(np.where(bad, 0.0, u), 0.0, w - 1.0)
    v = np.clip(np.where(bad, 0.0, v), 0.0, h - 1.0)
    u0 = np.minimum(np.floor(u), w - 2).astype(np.int64)
    v0 = np.minimum(np.floor(v), h - 2).astype(np.int64)
    fu, fv = u - u0, v - v0
    top = (1 - fu) * img[v0, u0] + fu * img[v0, u0 + 1]
    bot = (1 - fu) * img[v0 + 1, u0] + fu * img[v0 + 1, u0 + 1]
    return np.where(bad, np.nan, (1 - fv) * top + fv * bot)


def select_boundary(
    vertices: np.ndarray,
    faces: tuple[np.ndarray, np.ndarray],
    K: np.ndarray,
    width: int,
    height: int,
    vidx: np.ndarray,
    n_max: int,
    max_angle_deg: float = 60.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Boundary vertices of one frame's current estimate (module docstring, Eq. 5.5).

    Args:
        vertices: ``(2, V, 3)`` metres, the current full meshes.
        faces: the two face arrays.
        K, width, height: the camera.
        vidx: ``(Vf,)`` fit vertex indices (boundary vertices are chosen among them).
        n_max: slots per hand.
        max_angle_deg: a boundary vertex's normal is within this of perpendicular to its viewing ray.

    Returns:
        ``index (2, n_max)`` int64 into ``vidx`` (0 for padding), ``weight (2, n_max)`` (0 for padding) and
        ``visible (2, Vf)`` bool, the fit vertices seen in this render
        (:func:`hands.render.two_hands.vertex_visibility`).
    """
    from scipy.ndimage import binary_dilation

    from hands.render.attributes import vertex_normals
    from hands.render.raycast import render_buffers
    from hands.render.two_hands import vertex_visibility

    faces = tuple(np.asarray(f) for f in faces)
    buf = render_buffers([(vertices[h], np.asarray(faces[h])) for h in range(2)], K, width, height)
    lab = buf.mesh_id
    fg = lab >= 0
    edge_bg = binary_dilation(~fg, structure=np.ones((3, 3), bool)) & fg  # hand pixels touching background
    visible = vertex_visibility(vertices[:, vidx], lab, buf.depth, np.asarray(K, dtype=np.float64))
    sdf_union = _signed_distance(fg, np.zeros_like(fg))  # model-to-background
    index = np.zeros((2, n_max), np.int64)
    weight = np.zeros((2, n_max))
    for h in range(2):
        band = binary_dilation(edge_bg & (lab == h), structure=np.ones((3, 3), bool))
        v = vertices[h][vidx]
        nrm = vertex_normals(vertices[h], faces[h])[vidx]
        ray = v / np.linalg.norm(v, axis=1, keepdims=True)
        cos = np.abs((nrm * ray).sum(1))
        z = v[:, 2]
        u = K[0, 0] * v[:, 0] / z + K[0, 1] * v[:, 1] / z + K[0, 2]
        w_ = K[1, 1] * v[:, 1] / z + K[1, 2]
        c = np.clip(np.rint(u).astype(int), 0, width - 1)
        r = np.clip(np.rint(w_).astype(int), 0, height - 1)
        # on the model's own outline: |signed distance to the rendered model-to-background edge| < 0.5 px
        on = np.abs(_bilinear_np(sdf_union, u, w_))
        # not hidden behind another surface at that pixel (or the pixel is background)
        unhidden = (~fg[r, c]) | (buf.depth[r, c] >= z - 0.004)
        ok = band[r, c] & unhidden & (on < 0.5) & (cos < np.cos(np.deg2rad(90.0 - max_angle_deg)))
        sel = np.flatnonzero(ok)
        if sel.size > n_max:
            sel = sel[np.argsort(on[sel])[:n_max]]
        index[h, : sel.size] = sel
        weight[h, : sel.size] = 1.0 - cos[sel]
    return index, weight, visible
