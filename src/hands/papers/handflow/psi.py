"""The pose parameters ψ of HandFlowNet (thesis 6.2.1): MANO rotations as 6-D, shape, image position, scale.

Layout (float, ``PSI_DIM = 218``): ψ = ``[ψ_right, ψ_left]`` (the chapter's hand axis
:data:`hands.papers.handflow.frames.HANDS`), each hand ``PSI_HAND = 109`` values:

* ``θ`` (96): 16 rotations in the 6-D representation of Zhou et al. (2019) — the first two columns of each
  rotation matrix, :func:`hands.models.rotations.matrix_to_rotation_6d` — the global orientation first, then
  MANO's 15 joints in MANO joint order; each hand in its own model's axes (the left hand is the mirrored hand of
  :class:`~hands.models.two_hands.TwoHandModel`, as in :class:`~hands.papers.handflow.frames.HandFlowFrames`).
* ``β`` (10): shape coefficients.
* ``t`` (2): the wrist's projection in the crop, normalised to ``[-1, 1]`` over the crop's extent:
  ``u = (W - 1) / 2 + t_x W / 2``, ``v = (W - 1) / 2 + t_y W / 2`` (pixel centres at integers, so ``t = -1`` is
  the crop's left edge ``u = -0.5`` and ``t = 1`` its right edge ``u = W - 0.5``). The origin is the crop's
  centre, not the principal point ``K[:2, 2]``: the network sees only the crop, so ``t`` is what it can read
  from the image whatever the intrinsics.
* ``ln s`` (1): the natural log of the perspective scale ``s = f_x / (z_wrist W)`` ("image widths per metre";
  ``z_wrist`` in metres). The thesis's ψ holds ``s``; the flow here models ``ln s`` so that every value of ψ is a
  hand in front of the camera with a gradient: with ``s`` itself a sample's ``s <= 0`` had to be floored, and a
  floored sample (a hand ~100 m away) got no gradient back from ``L_J2D``, so the flow's samples drifted there
  and stayed (measured: median sample 3 m from its image's mode). ``split_psi`` returns both ``log_s`` and ``s``.

``W`` is the crop's side in pixels (``image_px``, square crops). :func:`joints_from_psi` places each hand so that
its wrist is at the back-projection of ``t`` at depth ``z = f_x / (s W)`` (:func:`hands.models.camera.unproject`
with the crop's ``K``); ``ln s`` is clamped to ``±`` :data:`MAX_LOG_SCALE` there (float32 overflow only: hands
between 1e-9 and 1e9 image widths per metre). Typical magnitudes: θ in ``[-1, 1]``, β ~ N(0, 1), t in
``[-1, 1]``, s ~ 1-3 (``ln s`` ~ 0-1.1) for a hand 0.3-1 m away in a crop of ~50° field of view, so every part of
ψ is O(1) for the flow.

Example:
    >>> import torch
    >>> from hands.models.two_hands import TwoHandModel
    >>> model = TwoHandModel(dtype=torch.float64)
    >>> K = torch.tensor([[[40.0, 0, 15.5], [0, 40.0, 15.5], [0, 0, 1]]], dtype=torch.float64)
    >>> transl = torch.tensor([[[0.05, 0.0, 0.5], [-0.05, 0.0, 0.5]]], dtype=torch.float64)  # (right, left)
    >>> z = torch.zeros(1, 2, 3, dtype=torch.float64)
    >>> psi = psi_from_params(torch.zeros(1, 2, 10), z, torch.zeros(1, 2, 45), transl, K, model, 32)
    >>> tuple(psi.shape)
    (1, 218)
    >>> j = joints_from_psi(psi, K, model, 32)
    >>> ref = model(transl=transl.flip(1)).keypoints.flip(1)
    >>> bool((j - ref).abs().max() < 1e-9)
    True
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from hands.models.rotations import (
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    matrix_to_rotation_6d,
    rotation_6d_to_matrix,
)

__all__ = [
    "MAX_LOG_SCALE",
    "N_BETAS",
    "N_ROT",
    "PSI_DIM",
    "PSI_HAND",
    "joints_from_psi",
    "params_from_psi",
    "psi_from_params",
    "split_psi",
    "vertices_from_psi",
]

N_ROT = 16  # global orientation + MANO's 15 joints
N_BETAS = 10
PSI_HAND = 6 * N_ROT + N_BETAS + 2 + 1  # 109
PSI_DIM = 2 * PSI_HAND  # 218
#: bound on ``|ln s|`` where ψ is turned into a hand (keeps ``exp`` finite in float32; never reached by real hands)
MAX_LOG_SCALE = 20.0
# per-hand slices
THETA = slice(0, 6 * N_ROT)
BETA = slice(6 * N_ROT, 6 * N_ROT + N_BETAS)
T = slice(6 * N_ROT + N_BETAS, 6 * N_ROT + N_BETAS + 2)
S = slice(PSI_HAND - 1, PSI_HAND)


def _tensor(x: Any, like: Tensor | None = None, dtype: torch.dtype | None = None) -> Tensor:
    if isinstance(x, Tensor):
        return x if dtype is None else x.to(dtype)
    dt = dtype or (like.dtype if like is not None else torch.float32)
    return torch.as_tensor(np.asarray(x), dtype=dt, device=None if like is None else like.device)


def _check_k(K: Tensor, b: int, name: str) -> None:
    if K.shape != (b, 3, 3):
        raise ValueError(f"{name}: K must be ({b}, 3, 3), got {tuple(K.shape)}")


def _check_px(image_px: int, name: str) -> float:
    if not (isinstance(image_px, int | np.integer) and image_px > 0):
        raise ValueError(f"{name}: image_px must be a positive integer (the crop's side), got {image_px!r}")
    return float(image_px)


def split_psi(psi: Tensor) -> dict[str, Tensor]:
    """The parts of ψ, hand axis (right, left).

    Args:
        psi: ``(B, 218)``.

    Returns:
        ``theta (B, 2, 16, 6)``, ``betas (B, 2, 10)``, ``t (B, 2, 2)``, ``log_s (B, 2)`` (views of ``psi``) and
        ``s = exp(log_s) (B, 2)``.
    """
    if psi.dim() != 2 or psi.shape[1] != PSI_DIM:
        raise ValueError(f"psi must be (B, {PSI_DIM}), got {tuple(psi.shape)}")
    h = psi.reshape(psi.shape[0], 2, PSI_HAND)
    return {
        "theta": h[..., THETA].reshape(psi.shape[0], 2, N_ROT, 6),
        "betas": h[..., BETA],
        "t": h[..., T],
        "log_s": h[..., S][..., 0],
        "s": h[..., S][..., 0].exp(),
    }


def psi_from_params(
    betas: Any, global_orient: Any, pose: Any, transl: Any, K: Any, model: Any, image_px: int
) -> Tensor | np.ndarray:
    """ψ of two posed hands (the inverse of :func:`joints_from_psi`, exact up to rounding).

    Args:
        betas: ``(N, 2, 10)`` shape coefficients, hand axis (right, left).
        global_orient: ``(N, 2, 3)`` root axis-angle, radians, each hand in its own model's axes.
        pose: ``(N, 2, 45)`` articulation axis-angle, radians.
        transl: ``(N, 2, 3)`` model translation, metres, camera frame of the crop.
        K: ``(N, 3, 3)`` the crop's intrinsics (pixels).
        model: the :class:`~hands.models.two_hands.TwoHandModel` (hand axis (left, right): flipped inside).
        image_px: the crop's side ``W`` in pixels.

    Returns:
        ``(N, 218)`` ψ (module docstring): a float32 numpy array if ``betas`` is numpy, else a tensor of the
        model's dtype.
    """
    numpy_in = not isinstance(betas, Tensor)
    dt = model.right.v_template.dtype
    dev = model.right.v_template.device
    b_, go, po, tr, k_ = (_tensor(x, dtype=dt).to(dev) for x in (betas, global_orient, pose, transl, K))
    n = b_.shape[0]
    for name, x, d in (("betas", b_, N_BETAS), ("global_orient", go, 3), ("pose", po, 45), ("transl", tr, 3)):
        if x.shape != (n, 2, d):
            raise ValueError(f"psi_from_params: {name} must be ({n}, 2, {d}), got {tuple(x.shape)}")
    _check_k(k_, n, "psi_from_params")
    w = _check_px(image_px, "psi_from_params")
    out = model(betas=b_.flip(1), pose=po.flip(1), global_orient=go.flip(1), transl=tr.flip(1))
    wrist = out.keypoints[:, :, 0].flip(1)  # (N, 2, 3), hand axis (right, left)
    z = wrist[..., 2]
    if bool((z <= 0).any()):
        raise ValueError("psi_from_params: a wrist is not in front of the camera (z <= 0)")
    fx, fy = k_[:, None, 0, 0], k_[:, None, 1, 1]
    u = fx * wrist[..., 0] / z + k_[:, None, 0, 1] * wrist[..., 1] / z + k_[:, None, 0, 2]
    v = fy * wrist[..., 1] / z + k_[:, None, 1, 2]
    c = (w - 1.0) / 2.0
    t = torch.stack([(u - c) / (w / 2.0), (v - c) / (w / 2.0)], dim=-1)
    s = fx / (z * w)
    rot = axis_angle_to_matrix(torch.cat([go, po], dim=2).reshape(n, 2, N_ROT, 3))
    theta = matrix_to_rotation_6d(rot).reshape(n, 2, 6 * N_ROT)
    psi = torch.cat([theta, b_, t, s.log()[..., None]], dim=2).reshape(n, PSI_DIM)
    return psi.detach().cpu().numpy().astype(np.float32) if numpy_in else psi


def _posed(psi: Tensor, K: Tensor, model: Any, image_px: int, name: str) -> tuple[Any, Tensor, dict[str, Tensor]]:
    """Pose both hands from ψ: ``(TwoHandOutput-like outputs per hand (right, left), transl (B, 2, 3), parts)``."""
    parts = split_psi(psi)
    b = psi.shape[0]
    _check_k(K, b, name)
    w = _check_px(image_px, name)
    K = K.to(psi)
    rot = rotation_6d_to_matrix(parts["theta"])  # (B, 2, 16, 3, 3)
    c = (w - 1.0) / 2.0
    uv = c + parts["t"] * (w / 2.0)  # (B, 2, 2) pixels
    fx, fy = K[:, None, 0, 0], K[:, None, 1, 1]
    z = fx / (w * parts["log_s"].clamp(-MAX_LOG_SCALE, MAX_LOG_SCALE).exp())  # (B, 2) metres
    y = (uv[..., 1] - K[:, None, 1, 2]) / fy * z
    x = (uv[..., 0] - K[:, None, 0, 2] - K[:, None, 0, 1] * y / z) / fx * z
    target = torch.stack([x, y, z], dim=-1)  # (B, 2, 3) the wrist, camera frame
    hands = (model.right, model.left)  # chapter-6 hand axis
    outs, transl = [], []
    for h in range(2):
        o = hands[h](betas=parts["betas"][:, h], rotations=rot[:, h])  # transl 0: the wrist is the rest J_0
        tr = target[:, h] - o.keypoints[:, 0]
        outs.append((o, tr))
        transl.append(tr)
    return outs, torch.stack(transl, dim=1), parts


def joints_from_psi(psi: Tensor, K: Tensor, model: Any, image_px: int) -> Tensor:
    """The 21 keypoints of both hands from ψ, differentiable.

    Args:
        psi: ``(B, 218)`` (module docstring), float32 or float64 (the computation runs in the model's dtype).
        K: ``(B, 3, 3)`` the crop's intrinsics (pixels).
        model: the :class:`~hands.models.two_hands.TwoHandModel`.
        image_px: the crop's side ``W`` in pixels.

    Returns:
        ``(B, 2, 21, 3)`` metres, camera frame of the crop, hand axis (right, left).
    """
    outs, _, _ = _posed(psi.to(model.right.v_template.dtype), K, model, image_px, "joints_from_psi")
    return torch.stack([o.keypoints + tr[:, None] for o, tr in outs], dim=1)


def vertices_from_psi(psi: Tensor, K: Tensor, model: Any, image_px: int) -> Tensor:
    """The mesh vertices of both hands from ψ, differentiable: ``(B, 2, V, 3)`` metres, hand axis (right, left).

    Arguments as :func:`joints_from_psi`.
    """
    outs, _, _ = _posed(psi.to(model.right.v_template.dtype), K, model, image_px, "vertices_from_psi")
    return torch.stack([o.vertices + tr[:, None] for o, tr in outs], dim=1)


def params_from_psi(psi: Tensor, K: Tensor, model: Any, image_px: int) -> dict[str, Tensor]:
    """MANO-format parameters of ψ (the inverse of :func:`psi_from_params`), hand axis (right, left).

    The 6-D rotations are orthonormalised (Gram-Schmidt) first, so a ψ off the rotation manifold maps to the hand
    that :func:`joints_from_psi` poses.

    Args: as :func:`joints_from_psi`.

    Returns:
        ``betas (B, 2, 10)``, ``global_orient (B, 2, 3)`` and ``pose (B, 2, 45)`` axis-angle radians,
        ``transl (B, 2, 3)`` metres (the model translation that puts the wrist where ψ says).
    """
    psi = psi.to(model.right.v_template.dtype)
    _, transl, parts = _posed(psi, K, model, image_px, "params_from_psi")
    aa = matrix_to_axis_angle(rotation_6d_to_matrix(parts["theta"]))  # (B, 2, 16, 3)
    b = psi.shape[0]
    return {
        "betas": parts["betas"],
        "global_orient": aa[:, :, 0],
        "pose": aa[:, :, 1:].reshape(b, 2, 45),
        "transl": transl,
    }
