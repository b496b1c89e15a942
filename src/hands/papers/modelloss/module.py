"""Lightning module of the chapter-4 paper: encoder, model-based decoder and the energy of Eq. 4.3.

Methods (``config["model"]["method"]``):

* ``"proposed"`` (thesis Section 4.2): encoder -> pose + bone-PCA code -> skeleton + SoG decoder, trained with
  ``l_dissim E_dissim + l_collision E_collision + l_bone E_bone + l_lim E_lim + l_joint E_joint`` (Eq. 4.3). A
  weight of 0 removes its term (it is neither computed nor logged).
* ``"kinematic"`` (Zhou et al., 2016 style): the same kinematic decoder trained on keypoints only. ``E_dissim``
  is never used (``loss.dissim`` is ignored); ``loss.bone`` / ``loss.lim`` / ``loss.collision`` > 0 add those
  priors (``bone`` and ``lim`` > 0: the Malik et al., 2017 style). A Zhou et al. row sets them to 0.
* ``"direct"``: encoder -> 21 x 3 keypoints, trained with ``E_joint`` (squared L2 in mm^2) only.

Units: the terms of :mod:`hands.papers.modelloss.losses` as they are (``E_dissim`` = ``-S_sim`` in ``[-1, 0]``
with the per-image-Gaussian cap, ``E_joint`` in mm^2, ``E_collision`` normalised, contact radius
``loss.collision_radius``). How the A.1 weights were checked on single frames: :mod:`hands.papers.modelloss.tracker`.

Supervision (``model.supervision``): ``"lab6"`` uses the batch's labels on the wrist and the 5 fingertips
(:data:`hands.models.keypoints.LAB_6`) only; ``"all21"`` uses every labelled keypoint. Labels are taken from the batch
(``label3d``; ``label2d`` + ``rays`` for 2-D-only annotations, Eq. 4.10) and intersected with that subset.

Optimisation: Adam with ``train.lr``. The thesis fine-tuned an ImageNet-pretrained ResNet-18 with 1e-5; this
encoder is trained from scratch, for which 1e-3 (the default of ``config.TRAIN``) is the usual Adam rate.
``train.schedule`` (the thesis gives none): ``"cosine"`` (default) warms the rate up linearly over the first
``train.warmup_steps`` steps and then decays it along a half cosine to 0 at ``train.steps`` (:func:`lr_factor`), so
that a short budget ends converged rather than at a noisy constant rate; ``"constant"`` keeps ``train.lr``.

The batch contract (``hands.papers.modelloss.batches``): ``depth (B, 1, 128, 128)`` in [-1, 1], ``K (B, 3, 3)`` crop
intrinsics, ``centre (B, 3)`` m, ``keypoints (B, 21, 3)`` m, ``label3d``/``label2d (B, 21)`` bool,
``rays (B, 21, 3)``, ``img_mu (B, N, 2)`` px, ``img_sigma (B, N)`` px, ``img_depth (B, N)`` mm,
``img_mask (B, N)`` bool, optionally ``img_self_sim (B,)`` (the denominator of Eq. 4.6,
:func:`~hands.papers.modelloss.losses.image_self_similarity`, computed here when absent); other keys are ignored.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import lightning as L
import torch
from torch import Tensor

from hands.models.keypoints import LAB_6
from hands.models.skeleton import Skeleton
from hands.models.sog import SoGHand
from hands.papers.modelloss import config as cfg
from hands.papers.modelloss import losses
from hands.papers.modelloss.network import METHODS, ModelLossNet, decode_hand

__all__ = ["TERMS", "ModelLossModule", "lr_factor", "resolve_config"]

#: energy terms of Eq. 4.3 in logging order; config key in ``loss`` -> logged name
TERMS = {
    "dissim": "e_dissim",
    "collision": "e_collision",
    "bone": "e_bone",
    "lim": "e_lim",
    "joint": "e_joint",
}
_METHOD_TERMS = {
    "proposed": ("dissim", "collision", "bone", "lim", "joint"),
    "kinematic": ("collision", "bone", "lim", "joint"),
    "direct": ("joint",),
}
SUPERVISIONS = ("lab6", "all21")
SCHEDULES = ("cosine", "constant")


def lr_factor(step: int, steps: int, warmup: int, schedule: str = "cosine") -> float:
    """The learning-rate multiplier at optimiser step ``step`` (0-based) of ``steps``.

    ``"cosine"``: ``(step + 1) / warmup`` during the first ``warmup`` steps, then
    ``0.5 (1 + cos(pi (step - warmup) / (steps - warmup)))`` (1 at the end of the warm-up, 0 at ``steps``);
    ``"constant"``: 1.

    >>> [round(lr_factor(s, 10, 2), 3) for s in (0, 1, 2, 6, 10)]
    [0.5, 1.0, 1.0, 0.5, 0.0]
    >>> lr_factor(5, 10, 2, "constant")
    1.0
    """
    if schedule == "constant":
        return 1.0
    if schedule != "cosine":
        raise ValueError(f"train.schedule must be one of {SCHEDULES}, got {schedule!r}")
    warmup = max(0, min(int(warmup), steps - 1))
    if step < warmup:
        return (step + 1) / warmup
    span = max(1, steps - warmup)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, (step - warmup) / span)))


def resolve_config(config: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The ``model``, ``loss`` and ``train`` sections of ``config`` over the paper defaults (a deep copy).

    Args:
        config: a row config (sections as in :data:`hands.papers.modelloss.config.DEFAULTS`; missing keys
            take the defaults).

    Returns:
        dict with the three sections.
    """
    out = {}
    for sec in ("model", "loss", "train"):
        out[sec] = {**copy.deepcopy(cfg.DEFAULTS[sec]), **copy.deepcopy(dict(config.get(sec, {}) or {}))}
    return out


class ModelLossModule(L.LightningModule):
    """Encoder + decoder + loss of the chapter-4 paper (see the module docstring).

    Args:
        config: row config with sections ``model``, ``loss``, ``train`` (missing keys take the defaults of
            :mod:`hands.papers.modelloss.config`).
        skeleton: the chapter-4 skeleton (``Skeleton.from_hand_model``).
        sog: the SoG hand on that skeleton (``sog_from_hand_model``).

    Raises:
        ValueError: unknown method / supervision, or no term with a positive weight.
    """

    def __init__(self, config: dict[str, Any], skeleton: Skeleton, sog: SoGHand) -> None:
        super().__init__()
        c = resolve_config(config)
        self.config = c
        method = c["model"]["method"]
        if method not in METHODS:
            raise ValueError(f"model.method must be one of {METHODS} for ModelLossModule, got {method!r}")
        supervision = c["model"]["supervision"]
        if supervision not in SUPERVISIONS:
            raise ValueError(f"model.supervision must be one of {SUPERVISIONS}, got {supervision!r}")
        self.method = method
        self.weights = {k: float(c["loss"][k]) for k in _METHOD_TERMS[method] if float(c["loss"][k]) > 0}
        if not self.weights:
            raise ValueError(f"method {method!r} has no loss term with a positive weight: {c['loss']}")
        self.slack_mm = float(c["loss"]["slack_mm"])
        self.collision_radius = float(c["loss"]["collision_radius"])
        self.lr = float(c["train"]["lr"])
        self.schedule = str(c["train"].get("schedule", "cosine"))
        if self.schedule not in SCHEDULES:
            raise ValueError(f"train.schedule must be one of {SCHEDULES}, got {self.schedule!r}")
        self.steps = int(c["train"]["steps"])
        self.warmup = int(c["train"].get("warmup_steps", 0))
        self.skeleton = skeleton
        self.sog = sog
        self.net = ModelLossNet(
            skeleton, method, int(c["model"]["width"]), str(c["model"]["rotation"]), int(c["model"]["input_px"])
        )
        self.register_buffer("pair_mask", losses.collision_pair_mask(sog.bone_index), persistent=False)
        sup = torch.zeros(21, dtype=torch.bool)
        sup[list(LAB_6) if supervision == "lab6" else slice(None)] = True
        self.register_buffer("supervised", sup, persistent=False)

    # ------------------------------------------------------------------ forward
    def forward(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """Predict and decode a batch.

        Args:
            batch: needs ``depth (B, 1, H, W)`` and ``centre (B, 3)``.

        Returns:
            kinematic methods: the :func:`~hands.papers.modelloss.network.decode_hand` outputs
            (``keypoints``, ``bone_lengths``, ``mu``, ``sigma``, ``theta``) plus ``alpha`` and ``articulation``;
            direct: ``keypoints (B, 21, 3)`` metres.
        """
        out = self.net(batch["depth"], batch["centre"])
        if self.method == "direct":
            return out
        dec = decode_hand(self.skeleton, self.sog, out["rotation"], out["wrist"], out["articulation"], out["alpha"])
        dec["alpha"] = out["alpha"]
        dec["articulation"] = out["articulation"]
        return dec

    def loss_terms(self, batch: dict[str, Tensor], out: dict[str, Tensor] | None = None) -> dict[str, Tensor]:
        """Batch means of the active (positive-weight) energy terms, unweighted.

        Args:
            batch: a training batch (see the module docstring).
            out: output of :meth:`forward` (computed if None).

        Returns:
            dict ``loss key -> scalar`` for the terms of this method with a positive weight.
        """
        out = self(batch) if out is None else out
        terms: dict[str, Tensor] = {}
        w = self.weights
        if "dissim" in w:
            terms["dissim"] = losses.e_dissim(
                out["mu"], out["sigma"], batch["K"], batch["img_mu"], batch["img_sigma"], batch["img_depth"],
                batch["img_mask"], batch.get("img_self_sim"),
            ).mean()  # fmt: skip
        if "collision" in w:
            e_col = losses.e_collision(out["mu"], out["sigma"], self.pair_mask, self.collision_radius)
            terms["collision"] = e_col.mean()
        if "bone" in w:
            terms["bone"] = losses.e_bone(out["alpha"]).mean()
        if "lim" in w:
            terms["lim"] = losses.e_lim(out["articulation"], self.skeleton).mean()
        if "joint" in w:
            sup = self.supervised[None]
            mask3d = batch["label3d"].bool() & sup
            mask2d = batch["label2d"].bool() & sup & ~mask3d if "label2d" in batch else None
            terms["joint"] = losses.e_joint(
                out["keypoints"], batch["keypoints"], mask3d, batch.get("rays"), mask2d, self.slack_mm
            ).mean()
        return terms

    def total_loss(self, terms: dict[str, Tensor]) -> Tensor:
        """``sum_k lambda_k E_k`` (Eq. 4.3) over the given terms."""
        return sum(self.weights[k] * v for k, v in terms.items())  # type: ignore[return-value]

    # ------------------------------------------------------------------ Lightning hooks
    def training_step(self, batch: dict[str, Tensor], batch_idx: int) -> Tensor:
        """One step: log every active term (``train/e_<term>``) and ``train/loss``; return the loss.

        Raises:
            FloatingPointError: if the total loss is not finite (names the terms' values).
        """
        out = self(batch)
        terms = self.loss_terms(batch, out)
        loss = self.total_loss(terms)
        if not torch.isfinite(loss):
            values = ", ".join(f"{TERMS[k]}={v.item():.4g}" for k, v in terms.items())
            raise FloatingPointError(f"modelloss: non-finite training loss at step {self.global_step}: {values}")
        bsz = int(batch["depth"].shape[0])
        for k, v in terms.items():
            self.log(f"train/{TERMS[k]}", v.detach(), batch_size=bsz)
        self.log("train/loss", loss.detach(), batch_size=bsz, prog_bar=True)
        with torch.no_grad():
            lab = batch["label3d"].bool()
            err = (out["keypoints"] - batch["keypoints"]).norm(dim=-1) * 1000.0
            self.log("train/labelled_mm", (err * lab).sum() / lab.sum().clamp_min(1), batch_size=bsz)
        return loss

    def configure_optimizers(self) -> dict[str, Any]:
        """Adam (Kingma & Ba, 2015) with ``train.lr`` over the network parameters, scaled per step by
        :func:`lr_factor` (``train.schedule``, ``train.warmup_steps``, ``train.steps``)."""
        opt = torch.optim.Adam(self.net.parameters(), lr=self.lr)
        steps, warmup, schedule = self.steps, self.warmup, self.schedule
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda step: lr_factor(step, steps, warmup, schedule))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step", "frequency": 1}}

    def predict_step(self, batch: dict[str, Tensor], batch_idx: int = 0) -> dict[str, Tensor | None]:
        """:meth:`predict` for ``Trainer.predict``."""
        return self.predict(batch)

    # ------------------------------------------------------------------ inference
    @torch.no_grad()
    def predict(self, batch: dict[str, Tensor]) -> dict[str, Tensor | None]:
        """Inference on a batch (evaluation mode for the call; the previous mode is restored).

        Args:
            batch: needs ``depth (B, 1, H, W)`` and ``centre (B, 3)``, on the module's device.

        Returns:
            ``keypoints (B, 21, 3)`` metres, camera frame; ``bone_lengths (B, 20)`` metres (None for "direct").
        """
        was_training = self.training
        self.eval()
        try:
            out = self(batch)
        finally:
            self.train(was_training)
        return {"keypoints": out["keypoints"], "bone_lengths": out.get("bone_lengths")}
