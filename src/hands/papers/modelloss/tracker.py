"""Single-frame tracker: the chapter-4 energy (Eq. 4.3) minimised directly over one frame's ``(theta, alpha)``.

Appendix A.1: "To find the weights lambda ... an implementation of the losses as a traditional model-based tracker
on single images was used as a proxy. The weights are tuned so that the different terms evaluate to similar
values in this setting". This module is that proxy, with no network. It serves to

1. prove every energy term on its own (``tests/papers/modelloss/test_energies.py``): started at the truth it
   stays there, started from a perturbation it pulls toward the truth;
2. check the weights (:func:`calibrate`): the weighted terms at perturbed starts;
3. measure what the docstrings of :mod:`hands.papers.modelloss.losses` quote (:func:`collision_at_truth`).

Parameters are the skeleton's (Section 4.2.1): ``theta (B, 26)`` = Euler XYZ global rotation (rad), wrist
translation (m, camera frame), 20 articulation angles (rad); ``alpha (B, K)`` = bone-length PCA coefficients
(Eq. 4.1). The optimiser is Adam on both (plain gradient descent, as a tracker on single images); the step of
the translation is scaled to millimetres.

Batches are those of :func:`hands.papers.modelloss.batches.make_batch` (``img_mu``, ``img_sigma``,
``img_depth``, ``img_mask``, ``K``, ``keypoints``, ``label3d``; optionally ``label2d`` + ``rays``).

Calibration procedure (run ``python -m hands.papers.modelloss.tracker``): 12 NYU-like training frames and 12 test
frames, starts perturbed by uniform +-20 deg on every angle (articulation and global rotation) and +-15 mm on the
wrist, bone PCA at the mean (``alpha = 0``). With the A.1 weights (``dissim = collision = 0.6``, ``bone = 1e-4``,
``lim = 0.5``, ``joint = 8e-6``, E_joint in mm^2) the data terms at the starts are of the same size: weighted
E_joint 0.07-0.08, E_lim 0.02-0.03, the drop of E_dissim from the truth to the start 0.04; E_collision is ~0
(the starts seldom interpenetrate, it acts as a barrier) and E_bone 0 (``alpha = 0``). As the appendix says for the
thesis, the A.1 weights therefore give terms of similar value in our units too, and they are used unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from hands.models.keypoints import LAB_6
from hands.models.skeleton import Skeleton
from hands.models.sog import SoGHand
from hands.papers.modelloss import losses

__all__ = [
    "FitResult",
    "calibrate",
    "collision_at_truth",
    "energy_terms",
    "fit_frames",
    "frame_batch",
    "keypoint_error_mm",
    "perturb",
    "truth",
    "truth_alpha",
]

TERM_NAMES = ("dissim", "collision", "bone", "lim", "joint")


def truth_alpha(skeleton: Skeleton, bone_lengths: Tensor, rel_eigenvalue: float = 1e-3) -> Tensor:
    """Bone-PCA coefficients of true bone lengths, on the components with non-negligible variance.

    The builtin hand's bone lengths depend on 10 shape betas, so 10 of the 20 PCA eigenvalues are ~0 and two more
    are < 1e-4 of the largest; the least-squares inverse puts coefficients of 5-200 on them for the sub-millimetre,
    pose-dependent differences of the measured bone lengths (the fingertip keypoints are mesh vertices, not FK
    points). Components below ``rel_eigenvalue`` of the largest are set to 0 here (< 0.5 mm of length).

    Args:
        skeleton: supplies ``bone_pca``.
        bone_lengths: ``(B, 20)`` metres.
        rel_eigenvalue: components with eigenvalue below this fraction of the largest are dropped.

    Returns:
        ``(B, K)`` coefficients.
    """
    pca = skeleton.bone_pca
    alpha = pca.coefficients(bone_lengths.to(pca.mean.dtype))
    keep = pca.eigenvalues[: pca.n_components] > rel_eigenvalue * pca.eigenvalues.max()
    return alpha * keep.to(alpha.dtype)


def frame_batch(ds, dtype: torch.dtype = torch.float64) -> dict[str, Tensor]:
    """Every frame of a set as one tracker batch (:func:`~hands.papers.modelloss.batches.make_batch`, Lab-6
    supervision, with ``keypoints_true``), floating tensors in ``dtype``."""
    from hands.papers.modelloss.batches import make_batch

    batch = make_batch([(ds, i) for i in range(len(ds))], supervision="lab6", with_truth=True)
    return {k: (v.to(dtype) if v.is_floating_point() else v) for k, v in batch.items()}


def truth(ds, skeleton: Skeleton) -> tuple[Tensor, Tensor]:
    """True ``theta (N, 26)`` and bone coefficients ``alpha (N, K)`` (:func:`truth_alpha`) of a synthetic set's
    frames, in the skeleton's dtype (the set's ``theta`` is NaN for real data)."""
    dtype = skeleton.rest_lengths.dtype
    theta = torch.tensor(ds.theta, dtype=dtype)
    return theta, truth_alpha(skeleton, torch.tensor(ds.bone_lengths, dtype=dtype))


def perturb(theta: Tensor, generator: torch.Generator, angle_deg: float = 20.0, translation_mm: float = 15.0) -> Tensor:
    """A start for the tracker: every angle moved by ``U(-angle, angle)``, the wrist by ``U(-t, t)`` per axis.

    Args:
        theta: ``(B, 26)`` true pose.
        generator: torch generator (CPU).
        angle_deg: angle perturbation bound, degrees (articulation and global Euler angles).
        translation_mm: wrist perturbation bound per axis, mm.

    Returns:
        ``(B, 26)`` perturbed pose.
    """
    b = theta.shape[0]
    u = torch.rand(b, 26, generator=generator, dtype=torch.float64).to(theta.dtype) * 2.0 - 1.0
    scale = torch.full((26,), math.radians(angle_deg), dtype=theta.dtype)
    scale[3:6] = translation_mm / 1000.0
    return theta + u * scale


def _decode(skeleton: Skeleton, sog: SoGHand, theta: Tensor, alpha: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    lengths = skeleton.bone_pca.lengths(alpha)  # Eq. 4.1
    skel = skeleton(theta, lengths)
    mu, sigma = sog.pose_from_skeleton(skel, lengths)
    return skel.keypoints, mu, sigma


def energy_terms(
    theta: Tensor,
    alpha: Tensor,
    batch: Mapping[str, Tensor],
    skeleton: Skeleton,
    sog: SoGHand,
    terms: Iterable[str] = TERM_NAMES,
    supervised: Sequence[int] = LAB_6,
    slack_mm: float = 0.0,
    collision_radius: float = losses.COLLISION_RADIUS,
    dissim_cap: bool = True,
    pair_mask: Tensor | None = None,
) -> dict[str, Tensor]:
    """Unweighted energy terms of Eq. 4.3 per frame, for skeleton parameters.

    Args:
        theta: ``(B, 26)`` pose.
        alpha: ``(B, K)`` bone-PCA coefficients.
        batch: image Gaussians, intrinsics and labels (see the module docstring).
        skeleton, sog: the chapter-4 hand.
        terms: which terms to compute (names of :data:`TERM_NAMES`).
        supervised: keypoint indices that E_joint may use (default Lab-6).
        slack_mm: slack of Eq. 4.11, mm.
        collision_radius: contact radius of E_collision, sigmas.
        dissim_cap: cap each image Gaussian's explained overlap (``False``: Eq. 4.6 as printed).
        pair_mask: :func:`~hands.papers.modelloss.losses.collision_pair_mask` of ``sog`` (computed if None).

    Returns:
        dict name -> ``(B,)`` (the units of :mod:`hands.papers.modelloss.losses`).
    """
    keypoints, mu, sigma = _decode(skeleton, sog, theta, alpha)
    out: dict[str, Tensor] = {}
    terms = tuple(terms)
    if "dissim" in terms:
        out["dissim"] = losses.e_dissim(
            mu, sigma, batch["K"].to(mu.dtype), batch["img_mu"].to(mu.dtype), batch["img_sigma"].to(mu.dtype),
            batch["img_depth"].to(mu.dtype), batch["img_mask"], batch.get("img_self_sim"), dissim_cap,
        )  # fmt: skip
    if "collision" in terms:
        if pair_mask is None:
            pair_mask = losses.collision_pair_mask(sog.bone_index)
        out["collision"] = losses.e_collision(mu, sigma, pair_mask, collision_radius)
    if "bone" in terms:
        out["bone"] = losses.e_bone(alpha)
    if "lim" in terms:
        out["lim"] = skeleton.limit_energy(theta)
    if "joint" in terms:
        sup = torch.zeros(21, dtype=torch.bool)
        sup[list(supervised)] = True
        mask3d = batch["label3d"].bool() & sup
        mask2d = batch["label2d"].bool() & sup & ~mask3d if "label2d" in batch else None
        out["joint"] = losses.e_joint(
            keypoints, batch["keypoints"].to(keypoints.dtype), mask3d, batch.get("rays"), mask2d, slack_mm
        )
    return out


@dataclass
class FitResult:
    """Outcome of :func:`fit_frames`: the fitted ``theta (B, 26)``, ``alpha (B, K)`` and the final weighted terms."""

    theta: Tensor
    alpha: Tensor
    terms: dict[str, Tensor]


def fit_frames(
    batch: Mapping[str, Tensor],
    skeleton: Skeleton,
    sog: SoGHand,
    theta0: Tensor,
    alpha0: Tensor,
    weights: Mapping[str, float],
    iterations: int = 300,
    lr: float | None = None,
    lr_alpha: float | None = None,
    optimizer: str = "adam",
    **term_options,
) -> FitResult:
    """Minimise ``sum_k lambda_k E_k`` (Eq. 4.3) over each frame's ``(theta, alpha)``.

    Frames are independent (the energy is a sum over frames). Terms with weight 0 are not computed.

    Optimisers: ``"adam"`` (default; robust steps of about ``lr`` whatever the gradient's size, good for pulling
    back from a perturbation) and ``"gd"`` (gradient descent with momentum 0.9: steps proportional to the
    gradient). Use ``"gd"`` to ask whether a start is a minimum: on a plateau (E_dissim is flat where every
    image Gaussian is already fully explained) Adam's normalised steps still walk at ``lr`` per step along
    gradients of 1e-4, gradient descent does not.

    Args:
        batch: see the module docstring (B frames).
        skeleton, sog: the chapter-4 hand (its dtype sets the computation's).
        theta0: ``(B, 26)`` start pose.
        alpha0: ``(B, K)`` start bone coefficients.
        weights: term name -> lambda.
        iterations: Adam steps.
        lr: step for the angles (Adam: rad per step, default 0.01; gd: rad per unit gradient, default 0.005);
            the wrist translation uses ``lr / 10`` (Adam: m per step) or ``lr / 250`` (gd).
        lr_alpha: step for ``alpha`` (Adam default 0.05, gd default 1.0).
        optimizer: ``"adam"`` or ``"gd"``.
        **term_options: passed to :func:`energy_terms` (``supervised``, ``slack_mm``, ``collision_radius``).

    Returns:
        :class:`FitResult`.
    """
    active = {k: float(v) for k, v in weights.items() if float(v) > 0}
    unknown = set(active) - set(TERM_NAMES)
    if unknown:
        raise ValueError(f"fit_frames: unknown terms {sorted(unknown)} (known: {TERM_NAMES})")
    if optimizer not in ("adam", "gd"):
        raise ValueError(f"fit_frames: optimizer must be 'adam' or 'gd', got {optimizer!r}")
    adam = optimizer == "adam"
    lr = (0.01 if adam else 0.005) if lr is None else float(lr)
    lr_alpha = (0.05 if adam else 1.0) if lr_alpha is None else float(lr_alpha)
    dtype = skeleton.rest_lengths.dtype
    theta = theta0.detach().to(dtype).clone().requires_grad_(True)
    alpha = alpha0.detach().to(dtype).clone().requires_grad_(True)
    groups = [{"params": [theta], "lr": lr}, {"params": [alpha], "lr": lr_alpha}]
    opt = torch.optim.Adam(groups) if adam else torch.optim.SGD(groups, momentum=0.9)
    step_scale = torch.ones(26, dtype=dtype)
    # translation in metres: 1 mm steps where the angles take 0.01 rad (Adam); gd: gradients per metre are ~10x
    # those per radian, and a radian is ~25x the hand's size in metres
    step_scale[3:6] = 0.1 if adam else 0.004
    if "collision" in active:  # the same pairs at every iteration
        term_options.setdefault("pair_mask", losses.collision_pair_mask(sog.bone_index))
    for _ in range(int(iterations)):
        opt.zero_grad()
        t = energy_terms(theta, alpha, batch, skeleton, sog, active, **term_options)
        total = sum(active[k] * v for k, v in t.items()).sum()
        total.backward()
        if theta.grad is not None:  # (E_bone alone does not depend on theta)
            theta.grad.mul_(step_scale)
        opt.step()
    with torch.no_grad():
        t = energy_terms(theta, alpha, batch, skeleton, sog, active, **term_options)
    return FitResult(theta.detach(), alpha.detach(), {k: active[k] * v for k, v in t.items()})


def keypoint_error_mm(
    skeleton: Skeleton, theta: Tensor, alpha: Tensor, truth: Tensor, subset: Sequence[int] | None = None
) -> Tensor:
    """Mean keypoint error per frame, mm.

    Args:
        skeleton: the chapter-4 skeleton.
        theta: ``(B, 26)``.
        alpha: ``(B, K)``.
        truth: ``(B, 21, 3)`` true keypoints, metres.
        subset: keypoint indices (e.g. :data:`hands.models.keypoints.UNLAB_15`), None = all 21.

    Returns:
        ``(B,)`` mm.
    """
    kp = skeleton(theta, skeleton.bone_pca.lengths(alpha)).keypoints
    err = (kp - truth.to(kp.dtype)).norm(dim=-1) * 1000.0
    return (err if subset is None else err[:, list(subset)]).mean(dim=1)


def collision_at_truth(
    skeleton: Skeleton, sog: SoGHand, theta: Tensor, bone_lengths: Tensor, radius: float = losses.COLLISION_RADIUS
) -> Tensor:
    """E_collision at true poses (no image needed): ``(B,)``.

    Args:
        skeleton, sog: the chapter-4 hand.
        theta: ``(B, 26)`` true poses.
        bone_lengths: ``(B, 20)`` true bone lengths, metres.
        radius: contact radius, sigmas.
    """
    with torch.no_grad():
        _, mu, sigma = _decode(skeleton, sog, theta, truth_alpha(skeleton, bone_lengths))
        return losses.e_collision(mu, sigma, losses.collision_pair_mask(sog.bone_index), radius)


def calibrate(
    batch: Mapping[str, Tensor],
    skeleton: Skeleton,
    sog: SoGHand,
    theta_true: Tensor,
    alpha_true: Tensor,
    weights: Mapping[str, float],
    seed: int = 0,
    **term_options,
) -> dict[str, dict[str, float]]:
    """Weighted terms (batch means) at the truth and at perturbed starts (:func:`perturb`, ``alpha = 0``).

    Returns:
        ``{"truth": {term: value}, "start": {term: value}}``.
    """
    gen = torch.Generator().manual_seed(seed)
    theta0 = perturb(theta_true, gen)
    with torch.no_grad():
        at_truth = energy_terms(theta_true, alpha_true, batch, skeleton, sog, TERM_NAMES, **term_options)
        at_start = energy_terms(theta0, torch.zeros_like(alpha_true), batch, skeleton, sog, TERM_NAMES, **term_options)
    return {
        "truth": {k: float(weights.get(k, 0.0)) * float(v.mean()) for k, v in at_truth.items()},
        "start": {k: float(weights.get(k, 0.0)) * float(v.mean()) for k, v in at_start.items()},
    }


def main(n_frames: int = 12, iterations: int = 300) -> None:
    """Print the calibration of the module docstring and the single-frame fits (Unlab-15 / All-21, mm)."""
    from hands.models import load_hand_model
    from hands.models.keypoints import UNLAB_15
    from hands.models.sog import sog_from_hand_model
    from hands.papers.modelloss import config as cfg
    from hands.papers.modelloss.synthetic import nyu_like

    model = load_hand_model("builtin", "right", dtype=torch.float64)
    skeleton = Skeleton.from_hand_model(model)
    sog = sog_from_hand_model(model, skeleton)
    weights = {k: float(cfg.LOSS[k]) for k in TERM_NAMES}
    base = {k: weights[k] for k in ("joint", "lim", "bone")}
    for split in ("train", "test"):
        ds = nyu_like(n_frames, seed=5, split=split)
        batch, (theta, alpha) = frame_batch(ds), truth(ds, skeleton)
        cal = calibrate(batch, skeleton, sog, theta, alpha, weights)
        print(f"{split}: weighted terms at the truth  {_fmt(cal['truth'])}")
        print(f"{split}: weighted terms at the starts {_fmt(cal['start'])}")
        theta0 = perturb(theta, torch.Generator().manual_seed(1))
        alpha0 = torch.zeros_like(alpha)
        fits = {
            "joint+lim+bone": base,
            "+ collision": {**base, "collision": weights["collision"]},
            "+ dissim": {**base, "dissim": weights["dissim"]},
            "all terms (Eq. 4.3)": weights,
        }
        for name, w in fits.items():
            fit = fit_frames(batch, skeleton, sog, theta0, alpha0, w, iterations)
            unlab = keypoint_error_mm(skeleton, fit.theta, fit.alpha, batch["keypoints_true"], UNLAB_15).mean()
            all21 = keypoint_error_mm(skeleton, fit.theta, fit.alpha, batch["keypoints_true"]).mean()
            print(f"{split}: {name:22s} Unlab-15 {float(unlab):6.2f} mm  All-21 {float(all21):6.2f} mm")


def _fmt(values: Mapping[str, float]) -> str:
    return "  ".join(f"{k} {v:+.4f}" for k, v in values.items())


if __name__ == "__main__":
    main()
