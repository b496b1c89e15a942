"""Two hands in one camera frame: a left and a right MANO-format hand, posed together, with collision spheres.

The left hand is the mirror of the right one (``x -> -x``, :func:`hands.models.mano_io.mirror_arrays`) unless a
real ``MANO_LEFT.pkl`` is given. Hands are stacked in the order :data:`SIDES` = ``("left", "right")`` along
dimension 1 of every array. All positions are in metres in the camera frame (OpenCV: x right, y down, z forward,
:mod:`hands.models.camera`); angles are axis-angle in radians, each hand's in its own model's axes.

Collision spheres (:class:`BoneSpheres`): spheres along every one of the 20 keypoint bones (wrist to each finger
base, then finger base to tip, :data:`hands.models.keypoints.BONES`) plus palm spheres between the neighbouring
metacarpals, over the thenar and hypothenar eminences and across the wrist; each radius is 0.95 x the distance
from its centre to the rest-pose surface of the shaped template. They are built from the mesh and keypoints of
any MANO-format model (a user's MANO file has no spheres), so they are denser than the 42 built-in spheres
(``HandModel.sphere_centers``) and leave smaller gaps. Two hands interpenetrate when a sphere of one overlaps a
sphere of the other (:func:`sphere_penetration` > 0). The spheres lie inside the rest-pose hand and move rigidly
with their bones, so an overlap is a real interpenetration; a shallow one can go unseen: on the built-in hand's
rest surface 95 % of the vertices lie within 6 mm of the sphere set (finger vertices within 5 mm), the worst
(palm edge, forearm cut) 11 mm.

Example:
    >>> model = TwoHandModel(dtype=torch.float64)
    >>> out = model(transl=torch.tensor([[[0.1, 0.0, 0.5], [-0.1, 0.0, 0.5]]], dtype=torch.float64))
    >>> tuple(out.keypoints.shape), tuple(out.vertices.shape[:2])
    ((1, 2, 21, 3), (1, 2))
    >>> c, r = model.collision_spheres(out)
    >>> bool(sphere_penetration(c[:, 0], r[:, 0], c[:, 1], r[:, 1])[0] < 0)  # 20 cm apart: no contact
    True
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from hands.models.hand_model import HandModel, HandOutput, load_hand_model
from hands.models.keypoints import BONES, KP21_FROM_MANO16, TIP_KP21
from hands.models.rotations import mirror_axis_angle

__all__ = [
    "SIDES",
    "BoneSpheres",
    "TwoHandModel",
    "TwoHandOutput",
    "mirror_points",
    "mirror_to_left",
    "pairwise_penetration",
    "self_penetration",
    "sphere_penetration",
]

SIDES = ("left", "right")
RADIUS_FACTOR = 0.95  # sphere radius = 0.95 x distance to the rest surface, as the built-in spheres (extras.py)


def _palm_extras() -> list[dict[int, float]]:
    """Palm spheres beyond the bones, as affine combinations of rest keypoints (weights sum to 1)."""
    out: list[dict[int, float]] = []
    for a, b in ((5, 9), (9, 13), (13, 17)):  # between neighbouring metacarpals (wrist -> finger base)
        for t in (0.55, 0.9):
            out.append({0: 1.0 - t, a: 0.5 * t, b: 0.5 * t})
    for t, s_ in ((0.3, 0.4), (0.7, 0.7)):  # thenar: between the thumb's metacarpal (1 -> 2) and the index's
        out.append({1: 0.5 * (1 - t), 2: 0.5 * t, 0: 0.5 * (1 - s_), 5: 0.5 * s_})
    for t in (0.5, 0.85):  # hypothenar: beyond the pinky's metacarpal, a quarter of the ring-pinky spacing out
        out.append({0: 1.0 - t, 17: t + 0.25 * t, 13: -0.25 * t})
    for along in (-0.06, 0.15):  # across the wrist: 6 % of the palm length towards the forearm, 15 % into the palm
        for lateral in (-0.45, -0.22, 0.0, 0.22, 0.45):  # fractions of the index-pinky base spacing
            out.append({0: 1.0 - along, 9: along, 5: lateral, 17: -lateral})
    return out


def mirror_points(points: Tensor) -> Tensor:
    """Mirror camera-frame points through the plane ``x = 0``: ``(x, y, z) -> (-x, y, z)``; ``(..., 3)``."""
    return points * points.new_tensor([-1.0, 1.0, 1.0])


def mirror_to_left(pose: Tensor, global_orient: Tensor, transl: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Parameters of the left hand that is the mirror image (through ``x = 0``) of a posed right hand.

    With a mirrored left model (the built-in one), posing the left hand with these parameters and the same
    ``betas`` gives exactly the mirrored vertices and keypoints of the right hand: the axis-angles map
    ``(wx, wy, wz) -> (wx, -wy, -wz)`` and the translation ``x -> -x`` (the root rotation pivots about the rest
    wrist ``J_0``, and the mirrored model's wrist is the mirrored ``J_0``, so this holds for any ``J_0``).

    Args:
        pose: ``(B, 45)`` right-hand articulation, axis-angle, radians.
        global_orient: ``(B, 3)`` right-hand root axis-angle, radians.
        transl: ``(B, 3)`` right-hand translation, metres.

    Returns:
        ``pose (B, 45)``, ``global_orient (B, 3)``, ``transl (B, 3)`` of the left hand.
    """
    return mirror_axis_angle(pose), mirror_axis_angle(global_orient), mirror_points(transl)


@dataclass
class TwoHandOutput:
    """Both hands posed, metres, camera frame; dimension 1 is :data:`SIDES` (0 = left, 1 = right).

    Attributes:
        vertices: ``(B, 2, V, 3)``.
        joints: ``(B, 2, 16, 3)`` MANO joint order.
        keypoints: ``(B, 2, 21, 3)`` wrist, thumb, index, middle, ring, pinky (base..tip).
        hands: the two per-hand :class:`~hands.models.hand_model.HandOutput` (left, right), each ``(B, ...)``.
        betas: ``(B, 2, K')`` the shape coefficients used.
    """

    vertices: Tensor
    joints: Tensor
    keypoints: Tensor
    hands: tuple[HandOutput, HandOutput]
    betas: Tensor


class BoneSpheres(nn.Module):
    """Collision spheres of one hand along its keypoint bones, built from any MANO-format model.

    Each sphere centre is a fixed convex combination of the 21 *rest* keypoints of the shaped hand
    (``weights (S, 21)``), carried rigidly by one MANO joint (``joints (S,)``): sphere ``s`` of bone
    ``(p, c)`` sits at ``(1 - t) k_p + t k_c`` for ``t = 0, 1/n, .., (n-1)/n`` and moves with keypoint ``p``'s
    joint; the palm spheres (between the metacarpals, thenar, hypothenar, wrist) move with the wrist. The radius of
    each sphere is ``0.95 x`` the distance from its rest centre to the rest surface of the shaped template
    (densely sampled: a barycentric grid on every face), so it depends on ``betas``.

    Args:
        model: the hand.
        per_bone: spheres per bone ``n`` (>= 1).
        surface_order: order of the barycentric grid used to sample the surface (>= 1).
    """

    def __init__(self, model: HandModel, per_bone: int = 4, surface_order: int = 3) -> None:
        super().__init__()
        if per_bone < 1 or surface_order < 1:
            raise ValueError(f"BoneSpheres: per_bone and surface_order must be >= 1, got {per_bone}, {surface_order}")
        rows: list[np.ndarray] = []
        joints: list[int] = []

        def add(w: np.ndarray, joint: int) -> None:
            if not any(np.array_equal(w, r) for r in rows):
                rows.append(w)
                joints.append(joint)

        for p, c in BONES:
            for i in range(per_bone):
                t = i / per_bone
                w = np.zeros(21)
                w[p] += 1.0 - t
                w[c] += t
                add(w, max(KP21_FROM_MANO16[p], 0))
        for extra in _palm_extras():
            w = np.zeros(21)
            for k, x in extra.items():
                w[k] += x
            add(w, 0)
        dt = model.v_template.dtype
        self.model = model
        # finger of each sphere (0 thumb .. 4 pinky) if it lies on that finger's bones beyond the wrist, else -1
        finger = []
        for w in rows:
            kps = set(np.flatnonzero(np.abs(w) > 1e-12).tolist())
            fingers = {(k - 1) // 4 for k in kps}
            finger.append(fingers.pop() if 0 not in kps and len(fingers) == 1 else -1)
        self.register_buffer("finger", torch.tensor(finger, dtype=torch.long))
        self.register_buffer("weights", torch.tensor(np.stack(rows), dtype=dt))
        self.register_buffer("joints", torch.tensor(joints, dtype=torch.long))
        n = surface_order
        ij = [(i, j) for i in range(n + 1) for j in range(n + 1 - i)]
        bary = torch.tensor([(i / n, j / n, 1.0 - (i + j) / n) for i, j in ij], dtype=dt)
        self.register_buffer("bary", bary)
        # the grid points shared by neighbouring faces (corners, edge points) once: the same point set, ~2x fewer
        # distances in radii(); a point is identified by its (vertex, integer weight) pairs
        fv = model.faces.cpu().numpy()
        wi = np.array([(i, j, n - i - j) for i, j in ij])
        verts = np.broadcast_to(fv[:, None, :], (len(fv), len(ij), 3)).reshape(-1, 3)
        wts = np.broadcast_to(wi[None], (len(fv), len(ij), 3)).reshape(-1, 3)
        ids = np.where(wts > 0, verts, -1)
        order = np.argsort(ids, axis=1)
        key = np.concatenate([np.take_along_axis(ids, order, 1), np.take_along_axis(wts, order, 1)], axis=1)
        first = np.sort(np.unique(key, axis=0, return_index=True)[1])
        self.register_buffer("surface_vertices", torch.tensor(verts[first], dtype=torch.long), persistent=False)
        self.register_buffer("surface_bary", bary.repeat(len(fv), 1)[torch.from_numpy(first)], persistent=False)
        kp_idx = [j if j >= 0 else 16 + TIP_KP21.index(k) for k, j in enumerate(KP21_FROM_MANO16)]
        self.register_buffer("_kp_index", torch.tensor(kp_idx, dtype=torch.long), persistent=False)

    @property
    def n_spheres(self) -> int:
        """Number of spheres ``S``."""
        return int(self.weights.shape[0])

    def rest_keypoints(self, betas: Tensor) -> Tensor:
        """``(B, K')`` betas -> ``(B, 21, 3)`` keypoints of the shaped hand in its rest pose (model frame, m)."""
        m = self.model
        v = m.v_template + torch.einsum("bk,vck->bvc", betas.to(m.v_template), m.shapedirs[..., : betas.shape[1]])
        j = torch.einsum("jv,bvc->bjc", m.J_regressor, v)
        return torch.cat([j, v[:, m.fingertip_ids]], dim=1)[:, self._kp_index]

    def rest_centers(self, betas: Tensor) -> Tensor:
        """``(B, K')`` betas -> ``(B, S, 3)`` sphere centres in the rest pose (model frame, metres)."""
        return torch.einsum("sk,bkc->bsc", self.weights, self.rest_keypoints(betas))

    # |beta| bounds of the candidate sets of radii() (beyond the last one: every surface sample)
    RADIUS_LEVELS = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)

    def radii(self, betas: Tensor) -> Tensor:
        """``(B, K')`` betas -> ``(B, S)`` radii in metres (0.95 x distance to the shaped rest surface).

        Exact, without the distance from every sphere to every one of the ``U`` (~7k) surface samples: a sphere
        centre and a sample are both linear in ``betas``, ``c_s - p_u = e_su + E_su beta``, so their distance is
        within ``|E_su|_F |beta|`` of its mean-shape value ``d_su``. For ``|beta| <= b`` the nearest sample of
        sphere ``s`` is therefore among the ``u`` with ``d_su - |E_su|_F b <= min_u' (d_su' + |E_su'|_F b)``
        (a few hundred for ``b <= 3``); :meth:`_radius_candidates` keeps those per level of
        :attr:`RADIUS_LEVELS` (each row uses the smallest level above its ``|beta|``), and the distances of those
        pairs are one ``(B, K) @ (K, 3 S C)`` product per level. Above the last level every sample is used."""
        k = betas.shape[1]
        norms = betas.detach().norm(dim=1).tolist() if k else [0.0] * betas.shape[0]
        levels = [next((b for b in self.RADIUS_LEVELS if n <= b), None) for n in norms]
        if len(set(levels)) > 1:  # rows of different levels: each group with its own candidates
            out = betas.new_empty(betas.shape[0], self.n_spheres, dtype=self.model.v_template.dtype)
            for lv in set(levels):
                rows = torch.tensor([i for i, x in enumerate(levels) if x == lv], device=betas.device)
                out = out.index_copy(0, rows, self.radii(betas.index_select(0, rows)))
            return out
        level = levels[0] if levels else self.RADIUS_LEVELS[0]
        if level is None:  # far from the mean shape: every sample (p = p_0 + P beta, one matmul)
            p0, pdirs = self._surface_basis()
            pts = (p0 + betas.to(p0) @ pdirs[:k]).reshape(betas.shape[0], -1, 3)  # (B, U, 3) surface
            c = self.rest_centers(betas)
            return RADIUS_FACTOR * torch.cdist(c, pts, compute_mode="donot_use_mm_for_euclid_dist").amin(dim=2)
        e0, e = self._radius_candidates(level)  # (S, C, 3), (K, S, C, 3)
        s_, c_ = e0.shape[:2]
        diff = torch.addmm(e0.reshape(1, -1), betas.to(e0), e[:k].reshape(k, -1)).reshape(-1, s_, c_, 3)
        return RADIUS_FACTOR * diff.square().sum(-1).amin(-1).sqrt()

    def _radius_candidates(self, level: float) -> tuple[Tensor, Tensor]:
        """For ``|beta| <= level`` (one of :attr:`RADIUS_LEVELS`): ``e (S, C, 3)`` and ``E (K, S, C, 3)`` of
        ``c_s - p_u = e + E beta`` over each sphere's candidate samples (padded with its first candidate, which
        leaves the minimum unchanged). Every level is made at the first call, in float64 (one pass over the
        ``S x U`` pairs), and cached in the model's dtype and device."""
        m = self.model
        key = (m.v_template.dtype, m.v_template.device)
        cache = self.__dict__.setdefault("_radius_cache", {})
        if key not in cache:
            with torch.no_grad():
                p0, pd = (t.double() for t in self._surface_basis())
                k = pd.shape[0]
                pts0, pdir = p0.reshape(-1, 3), pd.reshape(k, -1, 3)  # (U, 3), (K, U, 3)
                sd = m.shapedirs.double()
                kdirs = torch.cat([m.J_regressor.double() @ sd.flatten(1), sd[m.fingertip_ids].flatten(1)])
                cdir = (self.weights.double() @ kdirs[self._kp_index]).reshape(-1, 3, k).permute(2, 0, 1)  # (K,S,3)
                c0 = self.rest_centers(torch.zeros(1, k, dtype=m.v_template.dtype, device=m.v_template.device))
                c0 = c0[0].double()
                e0 = c0[:, None] - pts0[None]  # (S, U, 3)
                d0 = e0.norm(dim=-1)
                lip2 = torch.zeros_like(d0)
                for kk in range(k):  # |E_su|_F^2 accumulated per coefficient and axis ((S, U) at a time)
                    for ax in range(3):
                        lip2 += (cdir[kk, :, ax, None] - pdir[kk, None, :, ax]) ** 2
                lip = lip2.sqrt()  # (S, U)
                s_idx = torch.arange(d0.shape[0])[:, None]
                levels = {}
                for lv in self.RADIUS_LEVELS:
                    upper = (d0 + lip * lv).amin(dim=1, keepdim=True)
                    cand = d0 - lip * lv <= upper + 1e-6  # + 1 um for rounding
                    n_c = int(cand.sum(1).max())
                    idx = torch.stack(
                        [
                            torch.cat([row.nonzero()[:, 0], row.nonzero()[:1, 0].repeat(n_c - int(row.sum()))])
                            for row in cand
                        ]
                    )  # (S, C)
                    ee = cdir[:, :, None] - pdir[:, idx.reshape(-1)].reshape(k, *idx.shape, 3)
                    levels[lv] = (e0[s_idx, idx].to(m.v_template).contiguous(), ee.to(m.v_template).contiguous())
                cache[key] = levels
        return cache[key][level]

    @property
    def radius_lipschitz(self) -> float:
        """An upper bound of ``|r(beta') - r(beta)| / |beta' - beta|`` over every sphere (metres per unit):
        ``RADIUS_FACTOR max_{s,u} |D c_s - D p_u|_F``, the Frobenius norm of the difference of a sphere centre's
        and a surface sample's shape directions bounds how fast their distance changes (a minimum of such
        distances changes no faster than the fastest). Made once, in float64."""
        if getattr(self, "_lipschitz", None) is None:
            m = self.model
            with torch.no_grad():
                pd = self._surface_basis()[1].double()  # (K, 3U), sample-major
                k = pd.shape[0]
                pdir = pd.reshape(k, -1, 3).permute(1, 2, 0).reshape(-1, 3 * k)  # (U, 3K) as (c, k)
                sd = m.shapedirs.double()
                kdirs = torch.cat([m.J_regressor.double() @ sd.flatten(1), sd[m.fingertip_ids].flatten(1)])
                cdir = self.weights.double() @ kdirs[self._kp_index]  # (S, 3K)
                fro2 = (cdir**2).sum(1)[:, None] + (pdir**2).sum(1)[None] - 2.0 * cdir @ pdir.T
                self._lipschitz = RADIUS_FACTOR * float(fro2.clamp_min(0.0).sqrt().max())
        return self._lipschitz

    def _surface_basis(self) -> tuple[Tensor, Tensor]:
        """``p_0 (3U,)`` and ``P (K, 3U)`` of the rest surface samples (made on first use, in the model's
        dtype and device; not a buffer, so old state dicts load unchanged)."""
        m = self.model
        key = (m.v_template.dtype, m.v_template.device)
        cached = getattr(self, "_surf_cache", None)
        if cached is None or cached[0] != key:
            with torch.no_grad():
                p0 = torch.einsum("ut,utc->uc", self.surface_bary, m.v_template[self.surface_vertices])
                sd = m.shapedirs[self.surface_vertices]  # (U, 3, 3, K)
                pd = torch.einsum("ut,utck->kuc", self.surface_bary, sd)
                cached = (key, p0.reshape(-1).contiguous(), pd.reshape(pd.shape[0], -1).contiguous())
            self._surf_cache = cached
        return cached[1], cached[2]

    def forward(self, output: HandOutput, betas: Tensor) -> tuple[Tensor, Tensor]:
        """Posed sphere centres and radii.

        Args:
            output: a :class:`HandOutput` of this model (its LBS transforms move the rest centres).
            betas: ``(B, K')`` or ``(1, K')`` (broadcast) the shape coefficients of ``output``.

        Returns:
            ``centres (B, S, 3)`` in the output's frame and ``radii (B, S)``, metres.
        """
        b = output.transforms.shape[0]
        if betas.shape[0] > 1 and bool((betas == betas[:1]).all()):
            betas = betas[:1]  # one shape for the whole batch (a sequence): the radii once
        c = self.rest_centers(betas).expand(b, -1, -1)
        r = self.radii(betas).expand(b, -1)
        a = output.transforms[:, self.joints]  # (B, S, 4, 4)
        return torch.einsum("bsij,bsj->bsi", a[..., :3, :3], c) + a[..., :3, 3], r


def self_penetration(spheres: BoneSpheres, centres: Tensor, radii: Tensor) -> Tensor:
    """Deepest overlap between spheres of *different fingers* of one hand (fingers passing through each other).

    Args:
        spheres: the hand's :class:`BoneSpheres` (gives each sphere's finger; palm spheres are left out).
        centres: ``(B, S, 3)`` posed centres, metres.
        radii: ``(B, S)``.

    Returns:
        ``(B,)`` metres, > 0 where two fingers interpenetrate.
    """
    f = spheres.finger
    mask = (f[:, None] >= 0) & (f[None, :] >= 0) & (f[:, None] != f[None, :])
    pen = pairwise_penetration(centres, radii, centres, radii)
    return torch.where(mask, pen, torch.full_like(pen, -1.0)).flatten(1).amax(dim=1)


def pairwise_penetration(centres_a: Tensor, radii_a: Tensor, centres_b: Tensor, radii_b: Tensor) -> Tensor:
    """Overlap depth of every sphere pair: ``r_i + r_j - |c_i - c_j|``.

    Args:
        centres_a: ``(B, Sa, 3)`` metres.
        radii_a: ``(B, Sa)`` or ``(Sa,)`` metres.
        centres_b: ``(B, Sb, 3)``.
        radii_b: ``(B, Sb)`` or ``(Sb,)``.

    Returns:
        ``(B, Sa, Sb)`` metres: > 0 where the two spheres overlap, < 0 the gap between them.
    """
    if centres_a.dim() != 3 or centres_b.dim() != 3 or centres_a.shape[-1] != 3 or centres_b.shape[-1] != 3:
        raise ValueError(
            f"pairwise_penetration: centres must be (B, S, 3), got {tuple(centres_a.shape)}, {tuple(centres_b.shape)}"
        )
    ra = radii_a.expand(centres_a.shape[:2])
    rb = radii_b.expand(centres_b.shape[:2])
    return ra[:, :, None] + rb[:, None, :] - torch.cdist(centres_a, centres_b)


def sphere_penetration(centres_a: Tensor, radii_a: Tensor, centres_b: Tensor, radii_b: Tensor) -> Tensor:
    """Deepest overlap between two sphere sets (e.g. two hands), the interpenetration check.

    Args: as :func:`pairwise_penetration`.

    Returns:
        ``(B,)`` metres: ``max_ij (r_i + r_j - |c_i - c_j|)``; > 0 means the sets interpenetrate (by that depth),
        <= 0 means they do not (minus the smallest gap; 0 = touching).
    """
    return pairwise_penetration(centres_a, radii_a, centres_b, radii_b).flatten(1).amax(dim=1)


class TwoHandModel(nn.Module):
    """Left and right hand of one MANO-format model, posed in one frame.

    Args:
        source: ``"builtin"`` (the left hand is the mirrored built-in right hand), a MANO file or a folder with
            ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` (see :func:`hands.models.hand_model.load_hand_model`).
        dtype: ``torch.float32`` or ``torch.float64``.
        per_bone: collision spheres per bone (:class:`BoneSpheres`).

    Attributes:
        left, right: the two :class:`HandModel` (``left.faces`` has the mirrored, i.e. flipped, winding).
        spheres: ``nn.ModuleList`` of the two :class:`BoneSpheres`, in :data:`SIDES` order.
    """

    def __init__(self, source: str | Path = "builtin", dtype: torch.dtype = torch.float32, per_bone: int = 4):
        super().__init__()
        self.left = load_hand_model(source, "left", dtype=dtype)
        self.right = load_hand_model(source, "right", dtype=dtype)
        self.spheres = nn.ModuleList([BoneSpheres(self.left, per_bone), BoneSpheres(self.right, per_bone)])

    @property
    def hands(self) -> tuple[HandModel, HandModel]:
        """``(left, right)``."""
        return self.left, self.right

    @property
    def n_betas(self) -> int:
        """Shape coefficients per hand ``K``."""
        return self.right.n_betas

    def forward(
        self,
        betas: Tensor | None = None,
        pose: Tensor | None = None,
        global_orient: Tensor | None = None,
        transl: Tensor | None = None,
    ) -> TwoHandOutput:
        """Pose both hands (batched).

        Args:
            betas: ``(B, 2, K')`` shape coefficients per hand (zeros by default).
            pose: ``(B, 2, 45)`` articulation axis-angle per hand, radians, each in its own model's axes.
            global_orient: ``(B, 2, 3)`` root axis-angle per hand, radians (rotation about each wrist).
            transl: ``(B, 2, 3)`` translation per hand, metres, camera frame.

        Returns:
            :class:`TwoHandOutput`.
        """
        given = [t for t in (betas, pose, global_orient, transl) if t is not None]
        for name, t in (("betas", betas), ("pose", pose), ("global_orient", global_orient), ("transl", transl)):
            if t is not None and (t.dim() != 3 or t.shape[1] != 2):
                raise ValueError(f"TwoHandModel: {name} must be (B, 2, D) (left, right), got {tuple(t.shape)}")
        b = given[0].shape[0] if given else 1
        dt = self.right.v_template.dtype
        if betas is None:
            betas = torch.zeros(b, 2, self.n_betas, dtype=dt)
        outs = tuple(
            hand(
                betas=betas[:, h],
                pose=None if pose is None else pose[:, h],
                global_orient=None if global_orient is None else global_orient[:, h],
                transl=None if transl is None else transl[:, h],
            )
            for h, hand in enumerate(self.hands)
        )
        if outs[0].vertices.shape != outs[1].vertices.shape:
            raise ValueError(
                f"TwoHandModel: left and right models differ in size ({tuple(outs[0].vertices.shape)} vs "
                f"{tuple(outs[1].vertices.shape)})"
            )
        return TwoHandOutput(
            vertices=torch.stack([o.vertices for o in outs], dim=1),
            joints=torch.stack([o.joints for o in outs], dim=1),
            keypoints=torch.stack([o.keypoints for o in outs], dim=1),
            hands=outs,
            betas=betas.to(dt),
        )

    def collision_spheres(self, output: TwoHandOutput) -> tuple[Tensor, Tensor]:
        """Posed collision spheres of both hands.

        Args:
            output: a :class:`TwoHandOutput` of this model.

        Returns:
            ``centres (B, 2, S, 3)`` and ``radii (B, 2, S)``, metres, camera frame.
        """
        cr = [sph(o, output.betas[:, h]) for h, (sph, o) in enumerate(zip(self.spheres, output.hands, strict=True))]
        return torch.stack([c for c, _ in cr], dim=1), torch.stack([r for _, r in cr], dim=1)

    def self_penetration(self, output: TwoHandOutput) -> Tensor:
        """``(B, 2)`` metres: deepest finger-finger sphere overlap within each hand (> 0 = self-interpenetration)."""
        c, r = self.collision_spheres(output)
        return torch.stack([self_penetration(self.spheres[h], c[:, h], r[:, h]) for h in range(2)], dim=1)

    def penetration(self, output: TwoHandOutput) -> Tensor:
        """``(B,)`` metres: deepest left/right sphere overlap (> 0 = the hands interpenetrate)."""
        c, r = self.collision_spheres(output)
        return sphere_penetration(c[:, 0], r[:, 0], c[:, 1], r[:, 1])
