"""The training losses of HandFlowNet (thesis 6.2.3, Eqs. 6.3-6.9) with the weights of A.7.

``L = λ_nll L_nll + λ_DetMag L_DetMag + λ_ψ L_ψ + λ_J3D L_J3D + λ_J2D L_J2D + λ_θ L_θ`` (Eq. 6.3). Each term is
a pure function below (named as in the thesis, equation in its docstring); :func:`loss_terms` evaluates them on
one batch of a :class:`~hands.papers.handflow.network.HandFlowNet`. Every term is a mean over the images of the
batch of a per-image value:

* ``nll`` (6.4): ``-ln p(ψ*_a | v)``, mean over the image's *accepted* annotations ``a`` (MultiHands; annotation 0
  alone without them).
* ``detmag`` (6.5): ``-ln |det ∂f_v(z)/∂z|`` at ``loss.n_samples`` fresh latents ``z ~ N(0, I)`` per image, with
  the condition ``v`` *detached*: the term shapes the flow only, never the image encoder (6.2.3).
  ``loss.detmag_at = "annotations"`` evaluates it at ``z = f_v^{-1}(ψ*)`` instead (then, with
  ``λ_DetMag = λ_nll``, it cancels the log-determinant of ``L_nll`` in the flow's gradient exactly).
* ``psi`` (6.6): ``||f_v(0) - ψ*||²`` summed over the 218 values, ψ* = one annotation per image chosen at random
  once (fixed for the whole training, :class:`~hands.papers.handflow.module.CropSet`).
* ``j3d`` (6.7): ``sum_i ||J(f_v(0))_i - P3D_i||²`` over the 42 valid joints, **metres** (camera frame), against
  the joints of the same chosen annotation.
* ``j2d`` (6.8): ``sum_i η_i ||Π(J(ψ)_i) - P2D_i||²`` over the visible joints, in **pixels of the network's
  input crop** (``loss.j2d_units = "pixels"``, the default: P2D are "the 2D joint position annotations", pixels
  of the image the network sees) or in normalised crop units (``"normalised"``: pixels / (W/2), the crop spans
  [-1, 1]), averaged over the mode and ``loss.n_samples`` (2) samples.
* ``theta`` (6.9): ``sum_{A ∈ θ} ||AᵀA - I||²_F`` over the 32 6-D rotations, averaged over the same predictions.
* ``kl`` (A.10, the VAE baseline only): ``KL(q(c | v) || N(0, I))`` of :class:`~hands.papers.handflow.heads.VAEHead`.

The baseline heads of :mod:`hands.papers.handflow.heads` get the terms they define: ``nll`` and ``detmag`` where
the head has a density / a sampling Jacobian (flow, Gaussian), every other term for every head (A.10).

Units and weights. A.7 gives the weights, not the units; they are chosen so that the weighted terms keep the
magnitudes the weights imply: with metres, a 2 cm joint error gives ``L_J3D = 42 x 4e-4 = 0.017`` and
``λ_J3D L_J3D = 1.7`` (millimetres would make it 1.7e6 and swamp every other term); ``L_nll`` of a
218-dimensional ψ is O(100) (``218/2 ln 2π = 200`` for a unit Gaussian), hence its small ``λ_nll = 1e-3``;
``L_ψ`` is O(1-100) (the 218 values are O(1), :mod:`hands.papers.handflow.psi`).

Why ``L_J2D`` is in pixels. ``L_nll + L_DetMag`` with equal weights (A.7) do not bound the spread of the samples:
for a flow that is affine in a direction, ``L_DetMag`` at the samples cancels the log-determinant of ``L_nll``,
and what is left, ``½|f_v^{-1}(ψ*)|²``, falls as the flow widens. The terms on the samples (``L_J2D``, and
``L_θ`` for the rotations) are what keeps the samples consistent with the image (6.2.3: "the 2D position of
visible joints should be the same for the mode and the samples"). In normalised units (``λ_J2D L_J2D`` ~0.004 for
3 % of the crop) that bound is far too weak: measured with 512 crops, 32 px, 600 steps
(``benchmarks/probe_handflow_spread.py``), the samples' median joint lay ~1 m from its image's
mode (β and ``ln s`` spread by ~3.5 and ~2.4); in pixels of the 32-px crop the samples' mean joint std is 39 mm
and the best of 50 samples 69 mm from the ground truth (Global), the mode unchanged. The unit is the literal
reading of Eq. 6.8, not a value chosen for a table.

Config ``config["loss"]`` (missing keys take :data:`LOSS_DEFAULTS`): one weight per term (``nll``, ``detmag``,
``psi``, ``j3d``, ``j2d``, ``theta``, ``kl`` = 4e-4); a weight of 0, ``False`` or ``None`` switches the term off
(it is then not computed at all, e.g. the ablation rows "w.o. L_DetMag"); ``n_samples`` (2): samples for
``j2d``/``theta``/``detmag``; ``detmag_at`` (``"samples"`` or ``"annotations"``); ``j2d_units`` (``"pixels"``
or ``"normalised"``).
"""

from __future__ import annotations

import copy
from typing import Any

import torch
from torch import Tensor

from hands.papers.handflow.config import LOSS as CONFIG_LOSS
from hands.papers.handflow.psi import PSI_DIM, joints_from_psi, split_psi

__all__ = [
    "LOSS_DEFAULTS",
    "TERMS",
    "l_detmag",
    "l_j2d",
    "l_j3d",
    "l_nll",
    "l_psi",
    "l_theta",
    "loss_terms",
    "project_normalised",
    "resolve_loss_config",
    "total_loss",
]

#: the terms of Eq. 6.3 in logging order
TERMS = ("nll", "detmag", "psi", "j3d", "j2d", "theta", "kl")
#: A.7's weights (+ the VAE baseline's KL weight of A.10), the samples of 6.8 and where L_DetMag is evaluated
LOSS_DEFAULTS: dict[str, Any] = {
    **CONFIG_LOSS,  # nll 1e-3, detmag 1e-3, psi 1.25e-3, j3d 1e2, j2d 1e-1, theta 1e-1, kl 4e-4 (config.py)
    "n_samples": 2,
    "detmag_at": "samples",
    "j2d_units": "pixels",
}
DETMAG_AT = ("samples", "annotations")
J2D_UNITS = ("pixels", "normalised")
MIN_DEPTH = 1e-2  # metres: depths are floored here where joints are projected (an untrained net's odd hands)


def resolve_loss_config(config: dict[str, Any] | None) -> dict[str, Any]:
    """``config["loss"]`` over :data:`LOSS_DEFAULTS`; switched-off terms get weight ``0.0``.

    >>> resolve_loss_config({"loss": {"detmag": False}})["detmag"]
    0.0

    Raises:
        ValueError: an unknown key, a negative weight, ``n_samples < 1`` or an unknown ``detmag_at``.
    """
    given = dict((config or {}).get("loss") or {})
    unknown = sorted(set(given) - set(LOSS_DEFAULTS))
    if unknown:
        raise ValueError(f"loss: unknown key(s) {unknown}; known: {sorted(LOSS_DEFAULTS)}")
    out = {**copy.deepcopy(LOSS_DEFAULTS), **given}
    for k in TERMS:
        w = out[k]
        out[k] = 0.0 if w is None or w is False else float(w)
        if not out[k] >= 0:
            raise ValueError(f"loss.{k} must be a weight >= 0 (0/False/None = off), got {w!r}")
    if int(out["n_samples"]) < 1:
        raise ValueError(f"loss.n_samples must be >= 1, got {out['n_samples']}")
    out["n_samples"] = int(out["n_samples"])
    if out["detmag_at"] not in DETMAG_AT:
        raise ValueError(f"loss.detmag_at must be one of {DETMAG_AT}, got {out['detmag_at']!r}")
    if out["j2d_units"] not in J2D_UNITS:
        raise ValueError(f"loss.j2d_units must be one of {J2D_UNITS}, got {out['j2d_units']!r}")
    return out


# ---------------------------------------------------------------------------------------------- the terms
def l_nll(log_prob: Tensor, accepted: Tensor) -> Tensor:
    """Eq. 6.4: ``-ln p(ψ*_a | v)`` averaged over each image's accepted annotations, then over the images.

    Args:
        log_prob: ``(B, A)`` log densities of the annotations (nats; ψ space).
        accepted: ``(B, A)`` bool; every image needs at least one accepted annotation.
    """
    acc = accepted.to(log_prob.dtype)
    n = acc.sum(1)
    if bool((n == 0).any()):
        raise ValueError("l_nll: an image has no accepted annotation")
    return (-(log_prob * acc).sum(1) / n).mean()


def l_detmag(log_det: Tensor) -> Tensor:
    """Eq. 6.5: ``-ln |det ∂f_v(z)/∂z|``, mean over ``log_det (B, ...)`` (nats). Detach ``v`` before (6.2.3)."""
    return -log_det.mean()


def l_psi(mode: Tensor, target: Tensor) -> Tensor:
    """Eq. 6.6: ``||f_v(0) - ψ*||²`` summed over ψ's values, mean over the batch; ``(B, 218)`` each."""
    return ((mode - target) ** 2).sum(-1).mean()


def l_j3d(joints: Tensor, target: Tensor, valid: Tensor | None = None) -> Tensor:
    """Eq. 6.7: ``sum_i ||J_i - P3D_i||²`` over the (valid) joints, mean over the batch.

    Args:
        joints: ``(B, 2, 21, 3)`` metres.
        target: ``(B, 2, 21, 3)`` metres.
        valid: ``(B, 2, 21)`` bool, joints without annotation are left out (all by default).

    Returns:
        scalar, m².
    """
    d = ((joints - target) ** 2).sum(-1)
    if valid is not None:
        d = d * valid.to(d.dtype)
    return d.flatten(1).sum(1).mean()


def project_normalised(joints: Tensor, K: Tensor, image_px: int) -> Tensor:
    """Project camera-frame joints to normalised crop coordinates (the crop spans ``[-1, 1]``).

    Args:
        joints: ``(B, ..., 3)`` metres (depths floored at :data:`MIN_DEPTH`).
        K: ``(B, 3, 3)`` the crop's intrinsics.
        image_px: the crop's side ``W``.

    Returns:
        ``(B, ..., 2)``: ``(uv - (W - 1) / 2) / (W / 2)`` with ``uv`` the pixel position.
    """
    b = joints.shape[0]
    k = K.to(joints).reshape(b, *([1] * (joints.dim() - 2)), 3, 3)
    p = joints / joints[..., 2:].clamp_min(MIN_DEPTH)
    uv = (k[..., :2, :] @ p[..., None])[..., 0]
    return (uv - (image_px - 1) / 2.0) / (image_px / 2.0)


def l_j2d(uv: Tensor, target: Tensor, visible: Tensor) -> Tensor:
    """Eq. 6.8: ``sum_i η_i ||Π(J_i) - P2D_i||²`` over the visible joints, mean over predictions and images.

    Args:
        uv: ``(B, P, 2, 21, 2)`` projections of ``P`` predictions (the mode and samples), normalised crop units
            (:func:`project_normalised`).
        target: ``(B, 2, 21, 2)`` the annotation, same units.
        visible: ``(B, 2, 21)`` bool ``η``.
    """
    d = ((uv - target[:, None]) ** 2).sum(-1) * visible[:, None].to(uv.dtype)
    return d.flatten(2).sum(2).mean()


def l_theta(psi: Tensor) -> Tensor:
    """Eq. 6.9: ``sum_{A ∈ θ} ||AᵀA - I||²_F`` over the 32 6-D rotations of each ψ, mean over the rest.

    Args:
        psi: ``(..., 218)``.
    """
    theta = split_psi(psi.reshape(-1, PSI_DIM))["theta"]  # (N, 2, 16, 6): columns a1, a2
    a1, a2 = theta[..., :3], theta[..., 3:]
    e = ((a1 * a1).sum(-1) - 1) ** 2 + ((a2 * a2).sum(-1) - 1) ** 2 + 2 * (a1 * a2).sum(-1) ** 2
    return e.flatten(1).sum(1).mean()


# ---------------------------------------------------------------------------------------------- one batch
def total_loss(terms: dict[str, Tensor], weights: dict[str, Any]) -> Tensor:
    """``sum_k λ_k L_k`` over the computed terms (Eq. 6.3)."""
    return sum(float(weights[k]) * v for k, v in terms.items())  # type: ignore[return-value]


def loss_terms(
    net: Any, batch: dict[str, Tensor], model: Any, weights: dict[str, Any], generator: torch.Generator | None = None
) -> dict[str, Tensor]:
    """The unweighted terms of Eq. 6.3 that have a positive weight, on one batch (module docstring).

    Args:
        net: a :class:`~hands.papers.handflow.network.HandFlowNet`: its ``encoder`` gives ``v``, its ``head`` is a
            :class:`~hands.papers.handflow.heads.PoseHead` (``nll`` / ``detmag`` are computed where the head has
            ``nll`` / ``log_det_at``, ``kl`` where it has ``kl``, i.e. the VAE).
        batch: ``rgb (B, 3, H, W)`` float ``[0, 1]``, ``K (B, 3, 3)``, ``psi (B, A, 218)`` the annotations,
            ``accepted (B, A)`` bool, ``psi_mode (B, 218)`` the chosen annotation, ``joints3d (B, 2, 21, 3)`` m
            of the chosen annotation, ``joints2d (B, 2, 21, 2)`` pixels, ``visible`` / ``valid`` ``(B, 2, 21)``.
        model: the :class:`~hands.models.two_hands.TwoHandModel` (``J`` of Eq. 6.7).
        weights: :func:`resolve_loss_config` output.
        generator: draws the samples and the latents of ``detmag`` (default: the global generator).

    Returns:
        ``{term: scalar}`` for the switched-on terms of :data:`TERMS` that the head supports.
    """
    on = {k for k in TERMS if weights[k] > 0}
    rgb = batch["rgb"]
    b, image_px = rgb.shape[0], int(rgb.shape[-1])
    cond = net.encoder(rgb)
    head = net.head
    terms: dict[str, Tensor] = {}
    s = int(weights["n_samples"])
    if "nll" in on:
        nll = head.nll(batch["psi"].to(cond), cond)  # (B, A)
        if nll is not None:
            terms["nll"] = l_nll(-nll, batch["accepted"])
    if "detmag" in on and weights["detmag_at"] == "annotations":
        from hands.papers.handflow.heads import FlowHead

        if not isinstance(head, FlowHead):
            raise ValueError("loss.detmag_at = 'annotations' needs the flow head (model.head = 'flow')")
        _, log_det_inv = head.flow.inverse(batch["psi"].to(cond), cond.detach())  # (B, A): -ln|det df/dz| at f^-1(ψ*)
        terms["detmag"] = l_detmag(-log_det_inv[batch["accepted"].bool()])
    elif "detmag" in on:
        z = torch.randn(b, s, PSI_DIM, generator=generator, dtype=cond.dtype, device=cond.device)
        log_det = head.log_det_at(z, cond.detach())  # no gradient into the encoder (6.2.3)
        if log_det is not None:
            terms["detmag"] = l_detmag(log_det)
    if "kl" in on and hasattr(head, "kl"):
        terms["kl"] = head.kl(cond).mean()
    preds = []  # ψ of the mode and the samples, (B, 218) each
    if on & {"psi", "j3d", "j2d", "theta"}:
        mode = head.mode(cond)
        preds.append(mode)
        if "psi" in on:
            terms["psi"] = l_psi(mode, batch["psi_mode"].to(mode))
        if "j3d" in on:
            j = joints_from_psi(mode, batch["K"], model, image_px)
            terms["j3d"] = l_j3d(j, batch["joints3d"].to(j), batch["valid"])
    if on & {"j2d", "theta"}:
        preds.extend(head.sample(cond, s, generator).unbind(1))
    if "j2d" in on:
        p = torch.stack(preds, dim=1)  # (B, P, 218)
        j = joints_from_psi(p.reshape(-1, PSI_DIM), batch["K"].repeat_interleave(p.shape[1], 0), model, image_px)
        uv = project_normalised(j.reshape(b, p.shape[1], 2, 21, 3), batch["K"], image_px)
        target = (batch["joints2d"].to(uv) - (image_px - 1) / 2.0) / (image_px / 2.0)
        if weights["j2d_units"] == "pixels":
            uv, target = uv * (image_px / 2.0), target * (image_px / 2.0)
        terms["j2d"] = l_j2d(uv, target, batch["visible"] & batch["valid"])
    if "theta" in on:
        terms["theta"] = l_theta(torch.stack(preds, dim=1))
    return {k: terms[k] for k in TERMS if k in terms}
