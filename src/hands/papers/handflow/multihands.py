"""MultiHands (thesis 6.3, Algorithm 1, A.8): many plausible pose annotations of one image from its ground truth.

An annotation is *plausible* (6.3, "Plausible Pose Annotations") when

1. every **fixed** joint (below) projects within the pixel threshold ``T`` of the ground truth's projection;
2. every **occluded** joint stays occluded in the ORIGINAL image (its depth render and segmentation, below);
3. each hand's articulation has a log-likelihood ``>= log_likelihood_min`` (-60) under a Gaussian in the hand
   model's pose-PCA space;
4. the two hands' collision spheres (:class:`hands.models.two_hands.BoneSpheres`, the "1-sigma spheres") do not
   intersect (:func:`hands.models.two_hands.sphere_penetration` ``<= 0``).

Generation (Algorithm 1), vectorised over all chains (``images x n`` annotations, in chunks of ``chunk_chains``):

* **Translation sampling** (A.8.1). Moving a hand along the camera ray through its root (wrist) by a depth offset
  ``dz`` (every point ``p -> p + dz r / r_z``) keeps the root's pixel and moves every other joint's pixel along a
  line, monotonically in ``|dz|``; a vectorised bisection (``bisection_steps``) finds each hand's *image-consistent
  range* ``[lo, hi]`` of ``dz`` where the fixed joints move less than ``T``. A global offset ``g`` is drawn
  uniformly from the overlap of both hands' ranges (it contains 0), then the left hand's extra offset ``o`` from
  ``[lo_L - g, hi_L - g]`` restricted to the *collision-free range*: ``translation_tries`` uniform candidates, the
  first whose spheres do not intersect the right hand's (and which keeps occluded joints occluded) is kept, i.e.
  a uniform draw from the overlap; ``translation_rounds`` new ``g`` if none is; else both offsets stay 0.
* **Articulation sampling** (A.8.2), ``iterations`` times per chain: ``select_finger`` draws uniformly one
  (hand, finger) with an occluded joint whose finger descendants are all occluded (only PIP, DIP and tip can
  move: the finger base hangs on the wrist); from the first such joint to the tip, ``sample_joint`` casts the rays
  of the pixels that are occluded for this hand (jittered inside the pixel, ``+-0.49`` px) through the sphere of
  the joint's possible positions around its parent (the bone-length sphere; for a fingertip, a mesh vertex
  skinned mostly to the DIP, the exact sphere the DIP rotation moves it on: centre
  ``P - w_DIP R_DIP (v - J_DIP)``, radius ``w_DIP |v - J_DIP|``), keeps the ray-sphere intersections that lie
  behind the rendered surface (``occlusion_tol_*_m``) and, optionally, within ``proposal_cone_deg`` of the current
  bone direction, and draws one uniformly; ``update_pose`` composes the minimal rotation taking the joint to it
  into the parent joint's local rotation (``R_m <- G_pm^T D G_pm R_m``), ``update_child`` re-runs the forward
  kinematics; ``is_plausible`` checks criteria 1-4 and the proposal is accepted or dropped.

Conventions and choices:

* Hand axis ``(right, left)`` as :mod:`hands.papers.handflow.frames`; the hand model's ``(left, right)`` is never
  exposed. Each hand is posed by its own model of :class:`~hands.models.two_hands.TwoHandModel` (the left one in
  its own mirrored axes); keypoints are computed exactly as :class:`~hands.models.hand_model.HandModel` does (the
  16 joints by forward kinematics, the 5 tips by skinning their vertices, pose correctives included).
* ``T = pixel_threshold_px x image_px / reference_crop_px``: the thesis's 3.5 px at its 334-px crops, scaled so
  that the same relative image error is allowed at any crop size (0.67 px at 64 px, 0.34 px at 32 px). The 2-D
  reference is the projection of ``frames.joints3d`` with ``frames.K``.
* Occlusion, the one rule for criterion 2 and ``sample_joint`` (the rule of chapter 5's labels,
  :func:`hands.papers.rgb2hands.synthetic.frame_labels`, with a fixed own-hand tolerance): a point of hand ``h``
  is *occluded* when it projects outside the crop, or its (rounded) pixel shows the other hand more than
  ``occlusion_tol_other_m`` in front of it, or its own hand more than ``occlusion_tol_own_m`` in front of it
  (joints lie inside the fingers, ~5-9 mm under the skin). A joint is **occluded** (movable, criterion 2) when
  ``frames.visible`` is False AND this test holds for the ground truth; every other valid joint is **fixed**
  (criterion 1; a non-visible joint that fails the test, e.g. just behind a touching hand, is kept fixed).
* Pose prior: the Gaussian ``N(mean, diag(var))`` in the PCA basis of :func:`hands.models.builtin.pose.pose_pca`
  of :func:`~hands.models.builtin.pose.sample_poses` (``pca_samples``, ``pca_seed``) — the same components and
  mean as the built-in model's ``hands_components`` / ``hands_mean`` (which carry no variances); the log-likelihood
  is the full 45-d log-density (its normaliser is +73.8 at the mean, so -60 allows a Mahalanobis distance of
  ~16.4). Left-hand articulations are mirrored into right-hand axes first (``(wx, wy, wz) -> (wx, -wy, -wz)``).
* Slots: ``A = n + 1``; slot 0 is the ground truth (``accepted`` True); slot ``i >= 1`` is chain ``i``'s final
  state, ``accepted`` when it passes criteria 1-4 (re-checked on the float32 parameters it is stored with) and
  differs from the ground truth (a moved translation or an accepted articulation); otherwise the slot repeats
  slot 0 with ``accepted`` False. An image with no movable finger only gets translation changes.
* ``meta``: ``proposals`` (articulation proposals, including those for which ``sample_joint`` found no point),
  ``accepted`` (accepted proposals), ``acceptance_rate``, ``no_candidate``, ``rejected`` (per criterion, a
  proposal can fail several), ``translation_fallbacks``, ``images_without_movable_finger``, ``gt_implausible``
  (crops whose ground truth fails criterion 3), ``gt_log_likelihood_min_mean``, ``annotations`` (accepted slots
  beyond slot 0), ``seconds`` / ``annotations_per_s`` (wall), ``cpu_seconds`` / ``annotations_per_cpu_s`` (this
  process's CPU time: the figure to compare on a loaded machine), ``pixel_threshold_px``, ``config``, ``fingerprint``.

Example:
    >>> sorted(MULTIHANDS_DEFAULTS)[:3]
    ['bisection_steps', 'chunk_chains', 'iterations']
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from hands.papers.handflow.frames import Annotations, HandFlowFrames

__all__ = ["GENERATOR_VERSION", "MULTIHANDS_DEFAULTS", "make_annotations", "pixel_threshold", "pose_prior"]

GENERATOR_VERSION = "multihands-1"

MULTIHANDS_DEFAULTS: dict[str, Any] = {
    # criterion 1: visible joints' 2-D threshold, in pixels at a crop of reference_crop_px (thesis: 3.5 px, 334 px)
    "pixel_threshold_px": 3.5,
    "reference_crop_px": 334,
    # criterion 3: minimum log-likelihood of each hand's articulation under the pose-PCA Gaussian (thesis: -60)
    "log_likelihood_min": -60.0,
    # articulation-sampling iterations per annotation (thesis: 100)
    "iterations": 100,
    # criterion 2 / sample_joint: a point is occluded by its own hand when the rendered surface lies more than
    # this in front of it (metres; joints sit ~5-9 mm under the skin), by the other hand when more than the other
    "occlusion_tol_own_m": 0.015,
    "occlusion_tol_other_m": 0.0,
    # translation sampling: bracket of the depth-offset bisection per side (metres), bisection steps
    "max_depth_offset_m": 0.15,
    "bisection_steps": 30,
    # translation sampling: global offsets drawn, left-offset candidates per global offset
    "translation_rounds": 4,
    "translation_tries": 16,
    # sample_joint: proposals within this angle of the current bone direction (180 = the whole sphere, thesis)
    "proposal_cone_deg": 180.0,
    # pose prior: samples of the built-in pose sampler whose PCA gives the Gaussian, and their seed
    "pca_samples": 20000,
    "pca_seed": 1,
    # chains (annotations of all images) run together; memory ~ chunk_chains x hand pixels x 100 bytes
    "chunk_chains": 256,
}

_JITTER = 0.49  # sample_joint: ray jitter inside a pixel (keeps the proposal's rounded pixel the ray's pixel)
_MIN_Z = 0.05  # metres: no point closer to the camera than this (bracket of the negative bisection)


def pixel_threshold(config: dict, image_px: int) -> float:
    """The 2-D threshold ``T`` in pixels of an ``image_px`` crop: ``pixel_threshold_px x image_px / reference``."""
    return float(config["pixel_threshold_px"]) * float(image_px) / float(config["reference_crop_px"])


@lru_cache(maxsize=4)
def pose_prior(n_samples: int = 20000, seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pose-PCA Gaussian: ``components (45, 45)`` (orthonormal rows), ``mean (45,)``, ``variances (45,)``.

    From :func:`hands.models.builtin.pose.pose_pca` of :func:`~hands.models.builtin.pose.sample_poses`
    (right-hand axis-angle articulations, radians; variances in rad^2). Read-only arrays, cached.
    """
    from hands.models.builtin.pose import pose_pca, sample_poses

    comps, mean, var = pose_pca(sample_poses(int(n_samples), seed=int(seed)))
    for a in (comps, mean, var):
        a.setflags(write=False)
    return comps, mean, var


def _config(config: dict | None) -> dict[str, Any]:
    config = dict(config or {})
    unknown = sorted(set(config) - set(MULTIHANDS_DEFAULTS))
    if unknown:
        raise ValueError(f"multihands: unknown config keys {unknown} (known: {sorted(MULTIHANDS_DEFAULTS)})")
    cfg = {**MULTIHANDS_DEFAULTS, **config}
    for key in ("iterations", "bisection_steps", "translation_rounds", "translation_tries", "chunk_chains"):
        if not (isinstance(cfg[key], int | np.integer) and cfg[key] >= (0 if key == "iterations" else 1)):
            raise ValueError(f"multihands: {key} must be a positive integer, got {cfg[key]!r}")
    for key in ("pixel_threshold_px", "reference_crop_px", "max_depth_offset_m"):
        if not float(cfg[key]) > 0:
            raise ValueError(f"multihands: {key} must be > 0, got {cfg[key]!r}")
    if not 0 < float(cfg["proposal_cone_deg"]) <= 180:
        raise ValueError(f"multihands: proposal_cone_deg must be in (0, 180], got {cfg['proposal_cone_deg']!r}")
    return cfg


# ------------------------------------------------------------------------------------------ the scene
# keypoint tables: the finger's keypoints are 4 f + 1 (base) .. 4 f + 4 (tip); keypoint 4 f + s (s = 2, 3, 4)
# moves with the rotation of MANO joint _ROT_JOINT[f, s] (the joint of keypoint 4 f + s - 1), whose parent is
# _ROT_PARENT[f, s]; _OWN_JOINT[f, s] is the MANO joint at keypoint 4 f + s (-1 for the tip).
def _tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from hands.models.keypoints import KP21_FROM_MANO16, MANO16_PARENTS

    rot = np.full((5, 5), -1, dtype=np.int64)
    par = np.full((5, 5), -1, dtype=np.int64)
    own = np.full((5, 5), -1, dtype=np.int64)
    for f in range(5):
        for s in (2, 3, 4):
            m = KP21_FROM_MANO16[4 * f + s - 1]
            rot[f, s], par[f, s], own[f, s] = m, MANO16_PARENTS[m], KP21_FROM_MANO16[4 * f + s]
    return rot, par, own


@dataclass
class _Scene:
    """Per-image tensors (float64, hand axis (right, left)) shared by every chain of the image."""

    K: Any  # (N, 3, 3)
    rest_joints: Any  # (N, 2, 16, 3) J(beta)
    tip_rest: Any  # (N, 2, 5, 3) shaped rest fingertip vertices
    tip_posedirs: Any  # (2, 5, 3, 135)
    tip_weights: Any  # (2, 5, 16)
    sphere_rest: Any  # (N, 2, S, 3)
    sphere_radii: Any  # (N, 2, S)
    sphere_joints: Any  # (2, S)
    rot0: Any  # (N, 2, 16, 3, 3) ground-truth local rotations (joint 0 = global orientation)
    aa0: Any  # (N, 2, 16, 3)
    transl0: Any  # (N, 2, 3)
    depth: Any  # (N, H, W)
    seg: Any  # (N, H, W) long {0, 1 right, 2 left}
    ref2d: Any  # (N, 2, 21, 2) projection of the ground-truth joints
    fixed: Any  # (N, 2, 21) bool
    occluded: Any  # (N, 2, 21) bool
    start: Any  # (N, 2, 5) long: first movable finger offset s (2..4), 0 = finger not movable
    parents: tuple[int, ...]
    kp_index: Any  # (21,) into cat([16 joints, 5 tips])
    tables: tuple[Any, Any, Any]
    mirror: Any  # (45,) right-hand axes of a left articulation
    prior: tuple[Any, Any, Any]
    threshold: float
    cfg: dict

    @property
    def n_spheres(self) -> int:
        return int(self.sphere_rest.shape[2])


def _build_scene(frames: HandFlowFrames, model: Any, cfg: dict) -> _Scene:
    import torch

    from hands.models.camera import project
    from hands.models.keypoints import KP21_FROM_MANO16, TIP_KP21
    from hands.models.rotations import axis_angle_to_matrix

    dt = torch.float64
    hands = (model.right, model.left)
    spheres = (model.spheres[1], model.spheres[0])
    parents = tuple(int(p) for p in model.right.parents)
    if tuple(int(p) for p in model.left.parents) != parents:
        raise ValueError("multihands: the left and right hand models have different kinematic trees")
    betas = torch.tensor(np.asarray(frames.betas), dtype=dt)
    n, _, k = betas.shape
    if k > model.n_betas:
        raise ValueError(f"multihands: frames have {k} shape coefficients, the hand model {model.n_betas}")
    rest, tips, rc, rr = [], [], [], []
    for h, (hand, sph) in enumerate(zip(hands, spheres, strict=True)):
        b = betas[:, h]
        js = hand.joint_shapedirs.to(dt)[..., :k]
        rest.append(hand.rest_joints_mean.to(dt) + torch.einsum("jck,nk->njc", js, b))
        tid = hand.fingertip_ids
        tips.append(hand.v_template.to(dt)[tid] + torch.einsum("vck,nk->nvc", hand.shapedirs.to(dt)[tid][..., :k], b))
        with torch.no_grad():
            uniq, inv = torch.unique(b, dim=0, return_inverse=True)  # views of one frame share a shape
            rc.append(sph.rest_centers(uniq.to(sph.weights.dtype)).to(dt)[inv])
            rr.append(sph.radii(uniq.to(sph.weights.dtype)).to(dt)[inv])
    if rc[0].shape != rc[1].shape:
        raise ValueError("multihands: the two hands have different numbers of collision spheres")
    aa0 = torch.cat(
        [
            torch.tensor(np.asarray(frames.global_orient), dtype=dt)[:, :, None],
            torch.tensor(np.asarray(frames.pose), dtype=dt).reshape(n, 2, 15, 3),
        ],
        dim=2,
    )
    K = torch.tensor(np.asarray(frames.K), dtype=dt)
    j3d = torch.tensor(np.asarray(frames.joints3d), dtype=dt)
    ref2d = project(j3d, K[:, None, None])
    depth = torch.tensor(np.asarray(frames.depth), dtype=dt)
    seg = torch.tensor(np.asarray(frames.seg), dtype=torch.long)
    comps, mean, var = pose_prior(int(cfg["pca_samples"]), int(cfg["pca_seed"]))
    mirror = torch.tensor(np.tile([1.0, -1.0, -1.0], 15), dtype=dt)
    kp_idx = [j if j >= 0 else 16 + TIP_KP21.index(kk) for kk, j in enumerate(KP21_FROM_MANO16)]
    tables = tuple(torch.as_tensor(t) for t in _tables())
    scene = _Scene(
        K=K,
        rest_joints=torch.stack(rest, 1),
        tip_rest=torch.stack(tips, 1),
        tip_posedirs=torch.stack([hd.posedirs.to(dt)[hd.fingertip_ids] for hd in hands]),
        tip_weights=torch.stack([hd.lbs_weights.to(dt)[hd.fingertip_ids] for hd in hands]),
        sphere_rest=torch.stack(rc, 1),
        sphere_radii=torch.stack(rr, 1),
        sphere_joints=torch.stack([s.joints for s in spheres]),
        rot0=axis_angle_to_matrix(aa0),
        aa0=aa0,
        transl0=torch.tensor(np.asarray(frames.transl), dtype=dt),
        depth=depth,
        seg=seg,
        ref2d=ref2d,
        fixed=torch.zeros(n, 2, 21, dtype=torch.bool),
        occluded=torch.zeros(n, 2, 21, dtype=torch.bool),
        start=torch.zeros(n, 2, 5, dtype=torch.long),
        parents=parents,
        kp_index=torch.tensor(kp_idx),
        tables=tables,
        mirror=mirror,
        prior=tuple(torch.as_tensor(np.array(a), dtype=dt) for a in (comps, mean, var)),
        threshold=pixel_threshold(cfg, frames.image_px),
        cfg=cfg,
    )
    # the parameters must reproduce joints3d with this hand model (else: another model, or the wrong hand axis)
    img = torch.arange(n).repeat_interleave(2)
    hand = torch.arange(2).repeat(n)
    kp, _ = _forward(scene, img, hand, scene.rot0.flatten(0, 1), scene.transl0.flatten(0, 1))
    err = float((kp.reshape(n, 2, 21, 3) - j3d).norm(dim=-1).max()) if n else 0.0
    if err > 1e-4:
        raise ValueError(
            f"multihands: posing the hand model with the frames' parameters misses joints3d by {1e3 * err:.2f} mm "
            "(another hand model, or the hand axis is not (right, left)?)"
        )
    hand_b = torch.arange(2)[None, :, None].expand(n, 2, 21)
    occl = _occluded(scene, torch.arange(n)[:, None, None].expand(n, 2, 21), hand_b, j3d)
    valid = torch.tensor(np.asarray(frames.valid), dtype=torch.bool)
    scene.occluded = occl & ~torch.tensor(np.asarray(frames.visible), dtype=torch.bool)
    scene.fixed = valid & ~scene.occluded
    for s in (4, 3, 2):  # the first offset s whose keypoints s..4 of the finger are all occluded
        idx = torch.arange(5)[:, None] * 4 + torch.arange(s, 5)[None]  # (5, 5 - s)
        all_occ = scene.occluded[:, :, idx].all(-1)  # (N, 2, 5)
        scene.start = torch.where(all_occ, torch.full_like(scene.start, s), scene.start)
    return scene


def _forward(scene: _Scene, img: Any, hand: Any, rot: Any, transl: Any) -> tuple[Any, Any]:
    """Keypoints ``(B, 21, 3)`` and LBS transforms ``(B, 16, 4, 4)`` (transl included) of one hand per chain.

    ``img``/``hand`` ``(B,)`` long, ``rot (B, 16, 3, 3)`` local rotations, ``transl (B, 3)`` metres. Exactly the
    keypoints of :class:`~hands.models.hand_model.HandModel` (joints by forward kinematics, tips skinned).
    """
    import torch

    from hands.models.lbs import batch_rigid_transform

    b = rot.shape[0]
    posed, a = batch_rigid_transform(rot, scene.rest_joints[img, hand], scene.parents)
    eye = torch.eye(3, dtype=rot.dtype)
    feat = (rot[:, 1:] - eye).reshape(b, -1)
    v = scene.tip_rest[img, hand] + torch.einsum("bvck,bk->bvc", scene.tip_posedirs[hand], feat)
    av = torch.einsum("bjrc,bvc->bvjr", a[..., :3, :3], v) + a[:, None, :, :3, 3]  # (B, 5, 16, 3)
    tips = torch.einsum("bvj,bvjr->bvr", scene.tip_weights[hand], av) + transl[:, None]
    kp = torch.cat([posed + transl[:, None], tips], dim=1)[:, scene.kp_index]
    a = a.clone()
    a[..., :3, 3] = a[..., :3, 3] + transl[:, None]
    return kp, a


def _sphere_centres(scene: _Scene, img: Any, hand: Any, a: Any) -> Any:
    """Posed collision-sphere centres ``(B, S, 3)`` of one hand per chain from its transforms ``(B, 16, 4, 4)``."""
    import torch

    aj = a[torch.arange(a.shape[0])[:, None], scene.sphere_joints[hand]]  # (B, S, 4, 4)
    return torch.einsum("bsrc,bsc->bsr", aj[..., :3, :3], scene.sphere_rest[img, hand]) + aj[..., :3, 3]


def _occluded(scene: _Scene, img: Any, hand: Any, points: Any) -> Any:
    """Occlusion test of the module docstring: ``points (..., 3)`` of hand ``hand`` in image ``img`` -> bool."""
    import torch

    from hands.models.camera import project

    _, h, w = scene.depth.shape
    uv = project(points, scene.K[img])
    c, r = torch.round(uv[..., 0]), torch.round(uv[..., 1])
    inside = (c >= 0) & (c <= w - 1) & (r >= 0) & (r <= h - 1) & (points[..., 2] > 0)
    c = c.clamp(0, w - 1).long()
    r = r.clamp(0, h - 1).long()
    d, s = scene.depth[img, r, c], scene.seg[img, r, c]
    z = points[..., 2]
    own = hand + 1
    other = (s > 0) & (s != own) & (d < z - scene.cfg["occlusion_tol_other_m"])
    mine = (s == own) & (d < z - scene.cfg["occlusion_tol_own_m"])
    return ~inside | other | mine


def _log_likelihood(scene: _Scene, hand: Any, aa: Any) -> Any:
    """``(B,)`` log-density of articulations ``aa (B, 45)`` (hand ``(B,)``: 1 = left, mirrored first)."""
    import torch

    comps, mean, var = scene.prior
    x = torch.where((hand == 1)[:, None], aa * scene.mirror, aa)
    c = (x - mean) @ comps.T
    return -0.5 * (c * c / var + torch.log(2 * math.pi * var)).sum(-1)


def _checks(scene: _Scene, img: Any, kp: Any, ll: Any, centres: Any, radii: Any) -> dict[str, Any]:
    """Criteria 1-4 for chains: ``kp (B, 2, 21, 3)``, ``ll (B, 2)``, sphere ``centres (B, 2, S, 3)``, ``radii``."""
    import torch

    from hands.models.camera import project
    from hands.models.two_hands import sphere_penetration

    b = kp.shape[0]
    err = (project(kp, scene.K[img][:, None, None]) - scene.ref2d[img]).norm(dim=-1)
    ok2d = ~(scene.fixed[img] & ~(err < scene.threshold)).flatten(1).any(1)
    hand = torch.arange(2)[None, :, None].expand(b, 2, 21)
    occ = _occluded(scene, img[:, None, None].expand(b, 2, 21), hand, kp)
    okocc = ~(scene.occluded[img] & ~occ).flatten(1).any(1)
    okll = (ll >= scene.cfg["log_likelihood_min"]).all(1)
    okcol = sphere_penetration(centres[:, 0], radii[:, 0], centres[:, 1], radii[:, 1]) <= 0
    return {"2d": ok2d, "occlusion": okocc, "pca": okll, "collision": okcol}


# ------------------------------------------------------------------------------------------ translation
def _depth_ranges(scene: _Scene) -> tuple[Any, Any]:
    """Image-consistent depth-offset ranges (A.8.1) and ray directions of each hand.

    Vectorised bisection over images, hands and both directions; a hand without fixed joints gets the bracket.

    Returns:
        ``ranges (N, 2, 2)`` ``[lo, hi]`` metres (``lo <= 0 <= hi``) and ``u (N, 2, 3)``: the displacement of a
        hand per metre of depth offset (its root's ray, ``u_z = 1``).
    """
    import torch

    from hands.models.camera import project

    cfg = scene.cfg
    n = scene.K.shape[0]
    img = torch.arange(n)
    hand = torch.arange(2)
    kp0, _ = _forward(
        scene, img.repeat_interleave(2), hand.repeat(n), scene.rot0.flatten(0, 1), scene.transl0.flatten(0, 1)
    )
    kp0 = kp0.reshape(n, 2, 21, 3)
    u = kp0[:, :, 0] / kp0[:, :, 0, 2:3]  # (N, 2, 3) displacement per metre of depth along the root's ray
    zmin = kp0[..., 2].amin(-1)  # (N, 2)
    fixed = scene.fixed

    def ok(dz: Any) -> Any:  # dz (N, 2, 2) -> (N, 2, 2) bool
        p = kp0[:, :, None] + dz[..., None, None] * u[:, :, None, None]  # (N, 2, 2, 21, 3)
        err = (project(p, scene.K[:, None, None, None]) - scene.ref2d[:, :, None]).norm(dim=-1)
        return ~(fixed[:, :, None] & ~(err < scene.threshold)).any(-1)

    sign = torch.tensor([-1.0, 1.0], dtype=kp0.dtype)
    bracket = torch.full((n, 2, 2), float(cfg["max_depth_offset_m"]), dtype=kp0.dtype)
    bracket[..., 0] = torch.minimum(bracket[..., 0], (zmin - _MIN_Z).clamp_min(0.0))
    lo = torch.zeros_like(bracket)
    hi = bracket.clone()
    for _ in range(int(cfg["bisection_steps"])):
        mid = 0.5 * (lo + hi)
        good = ok(sign * mid)
        lo = torch.where(good, mid, lo)
        hi = torch.where(good, hi, mid)
    edge = torch.where(ok(sign * bracket), bracket, lo)
    return torch.stack([-edge[..., 0], edge[..., 1]], dim=-1), u


def _sample_translation(scene: _Scene, img: Any, state: dict, ranges: Any, u: Any, rng: np.random.Generator) -> Any:
    """Draw the depth offsets ``dz (B, 2)`` of each chain (A.8.1); moves ``state`` in place; returns ``found``."""
    import torch

    from hands.models.two_hands import sphere_penetration

    cfg = scene.cfg
    b = img.shape[0]
    lo, hi = ranges[img, :, 0], ranges[img, :, 1]  # (B, 2)
    uu = u[img]  # (B, 2, 3)
    glo, ghi = torch.maximum(lo[:, 0], lo[:, 1]), torch.minimum(hi[:, 0], hi[:, 1])
    dz = torch.zeros(b, 2, dtype=lo.dtype)
    done = torch.zeros(b, dtype=torch.bool)
    t = int(cfg["translation_tries"])
    for _ in range(int(cfg["translation_rounds"])):
        g = glo + (ghi - glo) * torch.from_numpy(rng.random(b))
        o = (lo[:, 1] - g)[:, None] + (hi[:, 1] - lo[:, 1])[:, None] * torch.from_numpy(rng.random((b, t)))
        good = torch.zeros(b, t, dtype=torch.bool)
        for i in range(t):
            d = torch.stack([g, g + o[:, i]], dim=1)  # (B, 2)
            shift = d[..., None] * uu  # (B, 2, 3)
            kp = state["kp"] + shift[:, :, None]
            cen = state["centres"] + shift[:, :, None]
            occ = _occluded(scene, img[:, None, None].expand(b, 2, 21), torch.arange(2)[None, :, None], kp)
            okocc = ~(scene.occluded[img] & ~occ).flatten(1).any(1)
            okcol = sphere_penetration(cen[:, 0], state["radii"][:, 0], cen[:, 1], state["radii"][:, 1]) <= 0
            good[:, i] = okocc & okcol
        first = torch.argmax(good.to(torch.int8), dim=1)
        found = good.any(1) & ~done
        o_sel = o[torch.arange(b), first]
        dz = torch.where(found[:, None], torch.stack([g, g + o_sel], dim=1), dz)
        done |= found
        if bool(done.all()):
            break
    shift = dz[..., None] * uu
    state["transl"] = state["transl"] + shift
    state["kp"] = state["kp"] + shift[:, :, None]
    state["centres"] = state["centres"] + shift[:, :, None]
    state["dz"] = dz
    return done


# ------------------------------------------------------------------------------------------ articulation
def _rotation_between(a: Any, b: Any) -> Any:
    """``(B, 3, 3)`` minimal rotation taking direction ``a (B, 3)`` to direction ``b (B, 3)``."""
    import torch

    a = a / a.norm(dim=-1, keepdim=True)
    b = b / b.norm(dim=-1, keepdim=True)
    v = torch.cross(a, b, dim=-1)
    c = (a * b).sum(-1)
    # antiparallel: half turn about an axis perpendicular to a
    ref = torch.where(a[:, :1].abs() < 0.9, a.new_tensor([1.0, 0.0, 0.0]), a.new_tensor([0.0, 1.0, 0.0]))
    perp = torch.cross(a, ref, dim=-1)
    perp = perp / perp.norm(dim=-1, keepdim=True)
    z = torch.zeros_like(c)
    vx = torch.stack([z, -v[:, 2], v[:, 1], v[:, 2], z, -v[:, 0], -v[:, 1], v[:, 0], z], -1).reshape(-1, 3, 3)
    eye = torch.eye(3, dtype=a.dtype).expand_as(vx)
    near = c < -1 + 1e-9
    r = eye + vx + vx @ vx / torch.where(near, torch.ones_like(c), 1 + c)[:, None, None]
    half = 2 * perp[:, :, None] * perp[:, None, :] - eye
    return torch.where(near[:, None, None], half, r)


def _sample_joint(scene: _Scene, img: Any, hand: Any, centre: Any, radius: Any, current: Any, rng) -> tuple[Any, Any]:
    """``sample_joint`` (A.8.2): a point on each chain's sphere on an occluded pixel ray, drawn uniformly.

    Args: ``img``/``hand (B,)``, sphere ``centre (B, 3)`` and ``radius (B,)`` metres, ``current (B, 3)`` the
    joint now. Returns ``Q (B, 3)`` and ``found (B,)`` (False: no occluded point on the sphere).
    """
    import torch

    from hands.models.camera import project

    cfg = scene.cfg
    _, h_img, w_img = scene.depth.shape
    k = scene.K[img]
    # the pixels the sphere can cover: a window around its centre's pixel, half-width f r (z + |x|) / (z (z - r))
    # (the largest image-plane offset of a point of the sphere) plus a pixel; one window size for all chains
    cz = centre[:, 2].clamp_min(radius + 1e-3)
    reach = radius[:, None] * (cz[:, None] + centre[:, :2].abs()) / (cz * (cz - radius))[:, None]  # (B, 2)
    half = int(min(max(h_img, w_img), math.ceil(float((reach * k[:, [0, 1], [0, 1]]).max()) + 1.0)))
    off = torch.arange(-half, half + 1, dtype=centre.dtype)
    grid = torch.stack(torch.meshgrid(off, off, indexing="xy"), dim=-1).reshape(-1, 2)  # (G, 2) (du, dv)
    cpix = torch.round(project(centre, k))  # (B, 2)
    pix = cpix[:, None] + grid[None]  # (B, G, 2) pixel centres (u, v)
    inside = (pix[..., 0] >= 0) & (pix[..., 0] <= w_img - 1) & (pix[..., 1] >= 0) & (pix[..., 1] <= h_img - 1)
    b, p = pix.shape[:2]
    uv = pix + torch.from_numpy(rng.uniform(-_JITTER, _JITTER, (b, p, 2)))
    y = (uv[..., 1] - k[:, None, 1, 2]) / k[:, None, 1, 1]
    x = (uv[..., 0] - k[:, None, 0, 2] - k[:, None, 0, 1] * y) / k[:, None, 0, 0]
    dirs = torch.stack([x, y, torch.ones_like(x)], dim=-1)  # (B, P, 3), z = 1: t is the depth
    qa = (dirs * dirs).sum(-1)
    qb = (dirs * centre[:, None]).sum(-1)
    qc = (centre * centre).sum(-1) - radius * radius
    disc = qb * qb - qa * qc[:, None]
    sq = disc.clamp_min(0.0).sqrt()
    t = torch.stack([(qb - sq) / qa, (qb + sq) / qa], dim=-1)  # (B, P, 2)
    q = t[..., None] * dirs[:, :, None]  # (B, P, 2, 3)
    r = pix[..., 1].long().clamp(0, h_img - 1)
    c = pix[..., 0].long().clamp(0, w_img - 1)
    im = img[:, None].expand(b, p)
    d, s = scene.depth[im, r, c], scene.seg[im, r, c]
    own = (hand + 1)[:, None]
    tol = torch.where(
        s == own,
        torch.tensor(float(cfg["occlusion_tol_own_m"]), dtype=d.dtype),
        torch.tensor(float(cfg["occlusion_tol_other_m"]), dtype=d.dtype),
    )
    valid = (inside & (disc >= 0) & (s > 0))[..., None] & (t > _MIN_Z) & (t > (d + tol)[..., None])
    if float(cfg["proposal_cone_deg"]) < 180:
        cos = ((q - centre[:, None, None]) * (current - centre)[:, None, None]).sum(-1) / (radius * radius)[
            :, None, None
        ]
        valid &= cos >= math.cos(math.radians(float(cfg["proposal_cone_deg"])))
    keys = torch.from_numpy(rng.random((b, p, 2)))
    keys = torch.where(valid, keys, torch.full_like(keys, -1.0)).flatten(1)
    best = keys.argmax(1)
    found = keys[torch.arange(b), best] >= 0
    return q.flatten(1, 2)[torch.arange(b), best], found


def _articulate(scene: _Scene, img: Any, state: dict, rng: np.random.Generator, counts: dict) -> None:
    """One iteration of Algorithm 1's loop for every chain (select, sample, update, check, accept); in place."""
    import torch

    from hands.models.rotations import matrix_to_axis_angle

    b = img.shape[0]
    ar = torch.arange(b)
    start = scene.start[img].flatten(1)  # (B, 10): hand-major
    movable = start > 0
    active = movable.any(1)
    if not bool(active.any()):
        return
    keys = torch.from_numpy(rng.random((b, 10)))
    sel = torch.where(movable, keys, torch.full_like(keys, -1.0)).argmax(1)
    hand, finger = sel // 5, sel % 5
    s0 = start[ar, sel]
    rot = state["rot"][ar, hand].clone()  # (B, 16, 3, 3)
    aa = state["aa"][ar, hand].clone()  # (B, 16, 3)
    transl = state["transl"][ar, hand]
    rot_j, par_j, own_j = scene.tables
    failed = ~active
    for s in (2, 3, 4):
        step = active & ~failed & (s0 <= s)
        if not bool(step.any()):
            continue
        kp, a = _forward(scene, img, hand, rot, transl)
        m = rot_j[finger, s]
        pm = par_j[finger, s]
        cur = kp[ar, 4 * finger + s]
        if s < 4:
            x_rest = scene.rest_joints[img, hand, own_j[finger, s].clamp_min(0)]
            w = torch.ones(b, dtype=rot.dtype)
        else:  # the tip vertex (posed rest with its correctives) and its weight on the DIP
            eye = torch.eye(3, dtype=rot.dtype)
            feat = (rot[:, 1:] - eye).reshape(b, -1)
            v = scene.tip_rest[img, hand] + torch.einsum("bvck,bk->bvc", scene.tip_posedirs[hand], feat)
            x_rest = v[ar, finger]
            w = scene.tip_weights[hand, finger, m]
        gm = a[ar, m, :3, :3]
        centre = cur - w[:, None] * (gm @ (x_rest - scene.rest_joints[img, hand, m])[..., None])[..., 0]
        radius = (cur - centre).norm(dim=-1)
        sub = ar[step]  # only the chains that move this joint cast rays
        q = cur.clone()
        found = torch.zeros(b, dtype=torch.bool)
        q[sub], found[sub] = _sample_joint(scene, img[sub], hand[sub], centre[sub], radius[sub], cur[sub], rng)
        failed |= step & ~found
        do = step & found
        delta = _rotation_between(cur - centre, q - centre)
        gpm = a[ar, pm, :3, :3]
        new = gpm.transpose(1, 2) @ delta @ gpm @ rot[ar, m]
        rot[ar[do], m[do]] = new[do]
        aa[ar[do], m[do]] = matrix_to_axis_angle(new[do])
    proposal = active & ~failed
    counts["proposals"] += int(active.sum())
    counts["no_candidate"] += int((active & failed).sum())
    if not bool(proposal.any()):
        return
    kp_h, a_h = _forward(scene, img, hand, rot, transl)
    kp = state["kp"].clone()
    kp[ar, hand] = kp_h
    centres = state["centres"].clone()
    centres[ar, hand] = _sphere_centres(scene, img, hand, a_h)
    ll = state["ll"].clone()
    ll[ar, hand] = _log_likelihood(scene, hand, aa[:, 1:].flatten(1))
    checks = _checks(scene, img, kp, ll, centres, state["radii"])
    ok = proposal.clone()
    for name, good in checks.items():
        counts["rejected"][name] += int((proposal & ~good).sum())
        ok &= good
    counts["accepted"] += int(ok.sum())
    idx, hd = ar[ok], hand[ok]
    state["rot"][idx, hd] = rot[ok]
    state["aa"][idx, hd] = aa[ok]
    state["kp"][idx] = kp[ok]
    state["centres"][idx] = centres[ok]
    state["ll"][idx] = ll[ok]
    state["moved"] |= ok


# ------------------------------------------------------------------------------------------ the generator
def _run_chains(scene: _Scene, img: Any, ranges: Any, u: Any, rng: np.random.Generator, counts: dict) -> dict:
    """Algorithm 1 for chains ``img (B,)``: the final parameters (float32 numpy) and their ``accepted`` flags."""
    import torch

    b = img.shape[0]
    hand = torch.arange(2).repeat(b)
    img2 = img.repeat_interleave(2)
    rot = scene.rot0[img].clone()
    transl = scene.transl0[img].clone()
    kp, a = _forward(scene, img2, hand, rot.flatten(0, 1), transl.flatten(0, 1))
    state = {
        "rot": rot,
        "aa": scene.aa0[img].clone(),
        "transl": transl,
        "kp": kp.reshape(b, 2, 21, 3),
        "centres": _sphere_centres(scene, img2, hand, a).reshape(b, 2, -1, 3),
        "radii": scene.sphere_radii[img],
        "ll": _log_likelihood(scene, hand, scene.aa0[img][:, :, 1:].flatten(1).reshape(2 * b, 45)).reshape(b, 2),
        "moved": torch.zeros(b, dtype=torch.bool),
    }
    found = _sample_translation(scene, img, state, ranges, u, rng)
    counts["translation_fallbacks"] += int((~found).sum())
    for _ in range(int(scene.cfg["iterations"])):
        _articulate(scene, img, state, rng, counts)
    # the stored (float32) parameters, re-posed and re-checked
    out = {
        "global_orient": state["aa"][:, :, 0].to(torch.float32),
        "pose": state["aa"][:, :, 1:].flatten(2).to(torch.float32),
        "transl": state["transl"].to(torch.float32),
    }
    rot32 = torch.cat([out["global_orient"][:, :, None], out["pose"].reshape(b, 2, 15, 3)], 2).to(torch.float64)
    from hands.models.rotations import axis_angle_to_matrix

    kp, a = _forward(scene, img2, hand, axis_angle_to_matrix(rot32).flatten(0, 1), out["transl"].double().flatten(0, 1))
    ll = _log_likelihood(scene, hand, rot32[:, :, 1:].flatten(2).reshape(2 * b, 45)).reshape(b, 2)
    centres = _sphere_centres(scene, img2, hand, a).reshape(b, 2, -1, 3)
    checks = _checks(scene, img, kp.reshape(b, 2, 21, 3), ll, centres, state["radii"])
    plausible = checks["2d"] & checks["occlusion"] & checks["pca"] & checks["collision"]
    changed = state["moved"] | (state["dz"] != 0).any(1)
    out = {k: v.numpy() for k, v in out.items()}
    out["joints3d"] = kp.reshape(b, 2, 21, 3).to(torch.float32).numpy()
    out["accepted"] = (plausible & changed).numpy()
    return out


def _frames_digest(frames: HandFlowFrames) -> str:
    h = hashlib.sha256()
    for name in ("K", "betas", "global_orient", "pose", "transl", "joints3d", "visible", "valid", "depth", "seg"):
        a = np.ascontiguousarray(getattr(frames, name))
        h.update(f"{name}{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


@dataclass
class _Held:
    """The cached value: annotations and their size (for the in-memory cache's bound)."""

    annotations: Annotations
    nbytes: int


_FIELDS = ("betas", "global_orient", "pose", "transl", "joints3d", "accepted")


def _generate(frames: HandFlowFrames, n: int, cfg: dict, model: Any, seed: int) -> Annotations:
    import torch

    t0, c0_cpu = time.perf_counter(), time.process_time()
    with torch.no_grad():
        scene = _build_scene(frames, model, cfg)
        ranges, u = _depth_ranges(scene)
        m = len(frames)
        a = n + 1
        out = {
            "betas": np.repeat(np.asarray(frames.betas, dtype=np.float32)[:, None], a, axis=1),
            "global_orient": np.repeat(np.asarray(frames.global_orient, dtype=np.float32)[:, None], a, axis=1),
            "pose": np.repeat(np.asarray(frames.pose, dtype=np.float32)[:, None], a, axis=1),
            "transl": np.repeat(np.asarray(frames.transl, dtype=np.float32)[:, None], a, axis=1),
            "joints3d": np.repeat(np.asarray(frames.joints3d, dtype=np.float32)[:, None], a, axis=1),
            "accepted": np.zeros((m, a), dtype=bool),
        }
        out["accepted"][:, 0] = True
        counts: dict[str, Any] = {
            "proposals": 0,
            "accepted": 0,
            "no_candidate": 0,
            "translation_fallbacks": 0,
            "rejected": {"2d": 0, "occlusion": 0, "pca": 0, "collision": 0},
        }
        chains = np.repeat(np.arange(m), n)
        slot = np.tile(np.arange(1, n + 1), m)
        step = int(cfg["chunk_chains"])
        for c0 in range(0, len(chains), step):
            rng = np.random.default_rng([int(seed), c0])
            img = torch.as_tensor(chains[c0 : c0 + step])
            res = _run_chains(scene, img, ranges, u, rng, counts)
            ok = res["accepted"]
            ii, ss = chains[c0 : c0 + step][ok], slot[c0 : c0 + step][ok]
            for k in ("global_orient", "pose", "transl", "joints3d"):
                out[k][ii, ss] = res[k][ok]
            out["accepted"][ii, ss] = True
        # ground truth's own plausibility (criteria 3 and 4; 1 and 2 hold by construction)
        hand = torch.arange(2).repeat(m)
        ll0 = _log_likelihood(scene, hand, scene.aa0[:, :, 1:].flatten(2).reshape(2 * m, 45)).reshape(m, 2)
        gt_bad = int((ll0 < cfg["log_likelihood_min"]).any(1).sum())
        gt_ll = [float(ll0.min()), float(ll0.mean())] if m else [None, None]
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0_cpu
    n_ann = int(out["accepted"][:, 1:].sum())
    meta = {
        "generator": "multihands",
        "version": GENERATOR_VERSION,
        "n": int(n),
        "seed": int(seed),
        "config": cfg,
        "slots": "A = n + 1: slot 0 = ground truth; accepted False = repeats slot 0",
        "pixel_threshold_px": pixel_threshold(cfg, frames.image_px),
        **{k: v for k, v in counts.items()},
        "acceptance_rate": counts["accepted"] / counts["proposals"] if counts["proposals"] else None,
        "images_without_movable_finger": int((~(scene.start > 0).flatten(1).any(1)).sum()),
        "gt_implausible": gt_bad,
        "gt_log_likelihood_min_mean": gt_ll,
        "annotations": n_ann,
        "seconds": seconds,
        "annotations_per_s": n_ann / seconds if seconds > 0 else None,
        "cpu_seconds": cpu,
        "annotations_per_cpu_s": n_ann / cpu if cpu > 0 else None,
    }
    for v in out.values():
        v.setflags(write=False)
    return Annotations(**out, meta=meta)


def make_annotations(
    frames: HandFlowFrames,
    n: int,
    config: dict | None,
    model: Any,
    seed: int = 0,
    cache_dir: str | Path | None = None,
) -> Annotations:
    """MultiHands: ``n`` plausible annotations per crop besides its ground truth (module docstring).

    Args:
        frames: the crops and their ground truth (:class:`HandFlowFrames`, hand axis (right, left)).
        n: generated annotations per crop (>= 0); the result has ``A = n + 1`` slots, slot 0 the ground truth.
        config: overrides of :data:`MULTIHANDS_DEFAULTS` (unknown keys are an error).
        model: the :class:`~hands.models.two_hands.TwoHandModel` the frames' parameters belong to.
        seed: RNG seed (the result is a pure function of the frames, ``n``, the config, the model and the seed).
        cache_dir: folder of the fingerprinted cache (:func:`hands.data.cache.cached`); None: memory cache only.

    Returns:
        :class:`Annotations` ``(N, n + 1, ...)`` float32 (read-only arrays, shared with the cache), with the
        generator's counters in ``meta``.

    Raises:
        ValueError: bad ``n`` or config, or parameters that do not reproduce ``frames.joints3d`` with ``model``.
    """
    from hands.data.cache import cached, fingerprint
    from hands.models.two_hands import TwoHandModel

    if not isinstance(frames, HandFlowFrames):
        raise ValueError(f"multihands: frames must be a HandFlowFrames, got {type(frames).__name__}")
    if not isinstance(model, TwoHandModel):
        raise ValueError(f"multihands: model must be a TwoHandModel, got {type(model).__name__}")
    if not (isinstance(n, int | np.integer) and n >= 0):
        raise ValueError(f"multihands: n must be a non-negative integer, got {n!r}")
    if not (isinstance(seed, int | np.integer) and seed >= 0):
        raise ValueError(f"multihands: seed must be a non-negative integer, got {seed!r}")
    cfg = _config(config)
    fp = fingerprint(
        "multihands",
        GENERATOR_VERSION,
        frames=_frames_digest(frames),
        n=int(n),
        seed=int(seed),
        config=cfg,
        model=[model.right.data.id, model.left.data.id],
    )

    def build() -> _Held:
        ann = _generate(frames, int(n), cfg, model, int(seed))
        ann.meta["fingerprint"] = fp
        return _Held(ann, sum(getattr(ann, k).nbytes for k in _FIELDS))

    def save(held: _Held) -> dict[str, np.ndarray]:
        ann = held.annotations
        return {**{k: getattr(ann, k) for k in _FIELDS}, "meta_json": np.array(json.dumps(ann.meta))}

    def load(arrays: dict[str, Any], fp_: str) -> _Held:
        meta = json.loads(str(arrays["meta_json"]))
        fields = {k: arrays[k] for k in _FIELDS}
        for v in fields.values():
            v.setflags(write=False)
        ann = Annotations(**fields, meta={**meta, "fingerprint": fp_, "from_cache": True})
        if ann.accepted.shape != (len(frames), int(n) + 1):
            raise ValueError("multihands: cached annotations of another size")
        return _Held(ann, sum(getattr(ann, k).nbytes for k in _FIELDS))

    return cached(cache_dir, fp, build, save, load, required=(*_FIELDS, "meta_json")).annotations
