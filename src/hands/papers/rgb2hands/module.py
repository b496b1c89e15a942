"""Network outputs, training and inference of the chapter-5 multi-task CNN (thesis 5.4).

:class:`NetOutput` is the contract between the network and the fitter (numpy float32, ``B`` frames of ``H x W``);
:meth:`NetOutput.from_frames` is the perfect prediction built from the ground truth (the "oracle").

Config (a row config; missing keys take :data:`DEFAULTS`):

* ``model.width`` (8): base width of each of the four U-Nets (:mod:`hands.papers.rgb2hands.network`).
* ``model.w_seg`` (1.0), ``model.w_dense`` (2.0), ``model.w_heat`` (250.0), ``model.w_intra`` (2.0),
  ``model.w_inter`` (0.5): loss weights. The thesis gives none; they are chosen so that the weighted terms have
  comparable magnitude (0.25-0.45) at initialisation, where each head predicts its bias
  (:mod:`hands.papers.rgb2hands.network`: the segmentation prior, dense 0.5, heatmaps and depths 0). Measured on
  16 rendered frames of four motions at 32, 64 and 128 px (the values barely depend on the size): ``L_seg``
  0.25; ``L_dense`` 0.12-0.13 (features in ``[0, 1]``); ``L_heat`` 1.2e-3 (the heatmaps are mostly 0: ``~ pi
  sigma^2 / (H W)`` per channel, and ``sigma`` grows with the image); ``L_intra`` 0.14 palm lengths^2;
  ``L_inter`` 0.87 (0.03-2.1 for single motions: it depends on how far apart in depth the two hands are).
* ``model.seg_hand_weight`` (1.0): cross-entropy weight of the two hand classes relative to the background
  (``torch.nn.functional.cross_entropy(weight=(1, w, w))``). The hands cover only ~6 % of the pixels at the
  default camera, so plain CE is dominated by the background and a short training run segments too few hand
  pixels; a weight > 1 counters this class imbalance (measured with ``benchmarks/probe_rgb2hands_net.py``).
* ``model.seg_lr_weight`` (0.0): weight of an extra left-vs-right cross-entropy on the ground-truth hand pixels
  (the logits of the two hand classes only), added to ``seg``: the chirality signal that plain CE over three
  classes gives weakly once hand and background are apart.
* ``model.coords`` (False): coordinate input channels (:class:`~hands.papers.rgb2hands.network.RGB2HandsNet`).
* ``train.steps`` (2000), ``train.batch_size`` (8), ``train.lr`` (1e-3, Adam with beta1 = 0.9, beta2 = 0.999,
  5.4.2), ``train.warmup_steps`` (100), ``train.schedule`` (``"cosine"``: linear warm-up then half-cosine decay
  to 0 at ``train.steps``, :func:`hands.papers.modelloss.module.lr_factor`; or ``"constant"``),
  ``train.seed`` (0, the batch stream), ``train.mix`` (``{"train_synthetic": 1.0, "train_reallike": 1.0}``: the
  mixing weights of the training sets, see :mod:`hands.papers.rgb2hands.batches`; it merges with the default key
  by key, a set of ``train_sets`` that ``mix`` does not name has weight 0), ``train.augment`` (True),
  ``train.augmentation`` (``{}``: overrides of :data:`hands.papers.rgb2hands.batches.DEFAULT_AUGMENTATION`).

Losses (5.4.2; per batch, :func:`loss_terms`): ``seg`` = softmax cross-entropy over all pixels (class-weighted
by ``model.seg_hand_weight``: the weighted mean of PyTorch, ``sum_p w_p CE_p / sum_p w_p``); ``dense`` = mean
over the pixels of a hand in the ground-truth segmentation with ``label_mask`` of the squared L2 distance of the
3 features; ``heat`` = mean square error over all pixels and the 12 channels; ``intra`` / ``inter`` = mean
squared error over the hand pixels with ``label_mask``. Logged as ``train/l_<term>`` and ``train/loss``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch import Tensor

from hands.checkpoints import read_checkpoint, write_checkpoint
from hands.papers.rgb2hands.config import MODEL as _CONFIG_MODEL
from hands.papers.rgb2hands.config import TRAIN as _CONFIG_TRAIN
from hands.papers.rgb2hands.frames import TwoHandFrames
from hands.papers.rgb2hands.network import RGB2HandsNet, frame_heatmaps

__all__ = [
    "DEFAULTS",
    "TERMS",
    "NetOutput",
    "Predictor",
    "RGB2HandsModule",
    "frame_heatmaps",
    "load_predictor",
    "loss_terms",
    "resolve_config",
    "train_network",
]

#: loss terms in logging order
TERMS = ("seg", "dense", "heat", "intra", "inter")
#: the network's and the training's defaults: the spec defaults of :mod:`hands.papers.rgb2hands.config` (one
#: source), without the row's ``method``, plus what only direct callers set (seed, mix, augmentation options)
DEFAULTS: dict[str, dict[str, Any]] = {
    "model": {k: v for k, v in _CONFIG_MODEL.items() if k != "method"},
    "train": {
        **_CONFIG_TRAIN,
        "seed": 0,
        "mix": {"train_synthetic": 1.0, "train_reallike": 1.0},
        "augmentation": {},
    },
}
CHECKPOINT_FORMAT = "hands.rgb2hands.net/1"
SCHEDULES = ("cosine", "constant")


@dataclass
class NetOutput:
    """What the network predicts for ``B`` frames of ``H x W`` pixels (5.4.1); numpy float32 arrays.

    Attributes:
        seg_prob: ``(B, 3, H, W)`` softmax probabilities of {0 background, 1 left, 2 right}.
        dense: ``(B, 3, H, W)`` dense matching features (the units of
            :func:`hands.render.two_hands.dense_features`, ``[0, 1]``).
        heat: ``(B, 12, H, W)`` keypoint heatmaps, left ``FIT_KP`` then right ``FIT_KP`` (1 = peak).
        intra: ``(B, H, W)`` intra-hand relative depth, palm lengths (``(z - z_root) / palm``).
        inter: ``(B, H, W)`` inter-hand distance, palm lengths (own root minus other root, per pixel).
    """

    seg_prob: np.ndarray
    dense: np.ndarray
    heat: np.ndarray
    intra: np.ndarray
    inter: np.ndarray

    def __post_init__(self) -> None:
        for f in fields(self):
            setattr(self, f.name, np.ascontiguousarray(getattr(self, f.name), dtype=np.float32))
        b, c, h, w = self.seg_prob.shape
        want = {"seg_prob": (b, 3, h, w), "dense": (b, 3, h, w), "heat": (b, 12, h, w), "intra": (b, h, w)}
        want["inter"] = (b, h, w)
        for name, shape in want.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"NetOutput: {name} must be {shape}, got {getattr(self, name).shape}")

    def __len__(self) -> int:
        return int(self.seg_prob.shape[0])

    @property
    def seg(self) -> np.ndarray:
        """``(B, H, W)`` uint8 segmentation: the most probable class per pixel (5.4.1)."""
        return self.seg_prob.argmax(axis=1).astype(np.uint8)

    @classmethod
    def from_frames(cls, frames: TwoHandFrames) -> NetOutput:
        """The perfect prediction from the ground truth: one-hot ``seg``, ``dense``, heatmaps rendered from
        ``keypoints2d`` and ``heat_sigma`` (:func:`frame_heatmaps`, also for occluded keypoints), ``intra``,
        ``inter``."""
        h, w = frames.size
        seg = np.asarray(frames.seg, dtype=np.int64)
        onehot = (seg[:, None] == np.arange(3)[None, :, None, None]).astype(np.float32)
        heat = frame_heatmaps(frames.keypoints2d, frames.heat_sigma, h, w).numpy()
        return cls(
            seg_prob=onehot,
            dense=np.moveaxis(np.asarray(frames.dense, dtype=np.float32), -1, 1),
            heat=heat,
            intra=frames.intra,
            inter=frames.inter,
        )

    def subset(self, index: Any) -> NetOutput:
        """The frames at ``index`` (int indices, a slice or a bool mask), every field sliced along axis 0."""
        return NetOutput(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    @staticmethod
    def concatenate(parts: list[NetOutput]) -> NetOutput:
        """Stack predictions along the frame axis."""
        if not parts:
            raise ValueError("NetOutput.concatenate: no parts")
        return NetOutput(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(NetOutput)})


# ---------------------------------------------------------------------------------------------- config, losses
def resolve_config(config: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The ``model`` and ``train`` sections of ``config`` over :data:`DEFAULTS` (a deep copy).

    ``train.mix`` and ``train.augmentation`` merge with their defaults key by key, so that
    ``{"train": {"mix": {"train_reallike": 0}}}`` is the "w.o. real-like" row (synthetic keeps weight 1).

    >>> resolve_config({"train": {"mix": {"train_reallike": 0}}})["train"]["mix"]
    {'train_synthetic': 1.0, 'train_reallike': 0}

    Raises:
        ValueError: a width < 1, a negative loss weight, or an unknown schedule.
    """
    out = {}
    for sec in ("model", "train"):
        given = copy.deepcopy(dict(config.get(sec, {}) or {}))
        merged = copy.deepcopy(DEFAULTS[sec])
        for k, v in given.items():  # dict-valued keys (mix, augmentation) merge one level deep
            merged[k] = {**merged[k], **v} if isinstance(merged.get(k), dict) and isinstance(v, dict) else v
        out[sec] = merged
    m, t = out["model"], out["train"]
    if int(m["width"]) < 1:
        raise ValueError(f"model.width must be >= 1, got {m['width']}")
    for k in TERMS:
        if not float(m[f"w_{k}"]) >= 0:
            raise ValueError(f"model.w_{k} must be >= 0, got {m[f'w_{k}']}")
    if not float(m["seg_hand_weight"]) > 0:
        raise ValueError(f"model.seg_hand_weight must be > 0, got {m['seg_hand_weight']}")
    if not float(m["seg_lr_weight"]) >= 0:
        raise ValueError(f"model.seg_lr_weight must be >= 0, got {m['seg_lr_weight']}")
    if t["schedule"] not in SCHEDULES:
        raise ValueError(f"train.schedule must be one of {SCHEDULES}, got {t['schedule']!r}")
    if int(t["steps"]) < 1:
        raise ValueError(f"train.steps must be >= 1, got {t['steps']}")
    return out


def loss_terms(
    out: dict[str, Tensor], batch: dict[str, Tensor], seg_hand_weight: float = 1.0, seg_lr_weight: float = 0.0
) -> dict[str, Tensor]:
    """The unweighted loss terms of 5.4.2 (module docstring) on one batch.

    Args:
        out: :meth:`RGB2HandsNet.forward` outputs (``seg_logits``, ``dense``, ``heat``, ``intra``, ``inter``).
        batch: a :mod:`~hands.papers.rgb2hands.batches` batch (``seg``, ``dense``, ``heat``, ``intra``,
            ``inter``, ``mask``).
        seg_hand_weight: cross-entropy weight of the two hand classes relative to the background (1: plain CE).
        seg_lr_weight: weight of the left-vs-right cross-entropy on the hand pixels added to ``seg`` (0: none).

    Returns:
        dict ``term -> scalar`` for every name of :data:`TERMS`.
    """
    hand = ((batch["seg"] > 0) & batch["mask"].bool()).to(out["dense"].dtype)  # (B, H, W)
    n = hand.sum().clamp_min(1.0)
    cw = None
    if seg_hand_weight != 1.0:
        cw = torch.tensor([1.0, seg_hand_weight, seg_hand_weight], dtype=out["seg_logits"].dtype)
        cw = cw.to(out["seg_logits"].device)
    seg = torch.nn.functional.cross_entropy(out["seg_logits"], batch["seg"].long(), weight=cw)
    if seg_lr_weight > 0:
        hand_px = batch["seg"] > 0  # (B, H, W)
        if bool(hand_px.any()):
            lr_logits = out["seg_logits"][:, 1:3].permute(0, 2, 3, 1)[hand_px]  # (P, 2) left, right
            seg = seg + seg_lr_weight * torch.nn.functional.cross_entropy(lr_logits, batch["seg"][hand_px].long() - 1)
    return {
        "seg": seg,
        "dense": (((out["dense"] - batch["dense"]) ** 2).sum(1) * hand).sum() / n,
        "heat": ((out["heat"] - batch["heat"]) ** 2).mean(),
        "intra": (((out["intra"] - batch["intra"]) ** 2) * hand).sum() / n,
        "inter": (((out["inter"] - batch["inter"]) ** 2) * hand).sum() / n,
    }


def lr_factor(step: int, steps: int, warmup: int, schedule: str = "cosine") -> float:
    """Learning-rate multiplier: the chapter-4 schedule, :func:`hands.papers.modelloss.module.lr_factor`."""
    from hands.papers.modelloss.module import lr_factor as _lr_factor

    return _lr_factor(step, steps, warmup, schedule)


# ---------------------------------------------------------------------------------------------- Lightning
class RGB2HandsModule(L.LightningModule):
    """The network of 5.4 and its weighted losses, trained with Adam (module docstring).

    Args:
        config: row config (sections ``model``, ``train``; missing keys take :data:`DEFAULTS`).
    """

    def __init__(self, config: dict[str, Any]) -> None:
        super().__init__()
        self.config = resolve_config(config)
        m, t = self.config["model"], self.config["train"]
        self.net = RGB2HandsNet(int(m["width"]), bool(m["coords"]))
        self.weights = {k: float(m[f"w_{k}"]) for k in TERMS}
        self.seg_hand_weight = float(m["seg_hand_weight"])
        self.seg_lr_weight = float(m["seg_lr_weight"])
        self.lr = float(t["lr"])
        self.steps, self.warmup, self.schedule = int(t["steps"]), int(t["warmup_steps"]), str(t["schedule"])

    def forward(self, rgb: Tensor) -> dict[str, Tensor]:
        """``(B, 3, H, W)`` float in ``[0, 1]`` -> the :class:`RGB2HandsNet` outputs."""
        return self.net(rgb)

    def total_loss(self, terms: dict[str, Tensor]) -> Tensor:
        """``sum_k w_k L_k`` over the terms."""
        return sum(self.weights[k] * v for k, v in terms.items())  # type: ignore[return-value]

    def training_step(self, batch: dict[str, Tensor], batch_idx: int) -> Tensor:
        """One step: log ``train/l_<term>`` (unweighted), ``train/loss`` (weighted sum); return the loss.

        Raises:
            FloatingPointError: if the total loss is not finite (names the terms' values).
        """
        terms = loss_terms(self(batch["rgb"]), batch, self.seg_hand_weight, self.seg_lr_weight)
        loss = self.total_loss(terms)
        if not torch.isfinite(loss):
            values = ", ".join(f"l_{k}={v.item():.4g}" for k, v in terms.items())
            raise FloatingPointError(f"rgb2hands: non-finite training loss at step {self.global_step}: {values}")
        bsz = int(batch["rgb"].shape[0])
        for k, v in terms.items():
            self.log(f"train/l_{k}", v.detach(), batch_size=bsz)
        self.log("train/loss", loss.detach(), batch_size=bsz, prog_bar=True)
        return loss

    def configure_optimizers(self) -> dict[str, Any]:
        """Adam, ``train.lr``, betas (0.9, 0.999) (5.4.2), scaled per step by :func:`lr_factor`."""
        opt = torch.optim.Adam(self.net.parameters(), lr=self.lr, betas=(0.9, 0.999))
        steps, warmup, schedule = self.steps, self.warmup, self.schedule
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda step: lr_factor(step, steps, warmup, schedule))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step", "frequency": 1}}


# ---------------------------------------------------------------------------------------------- inference
class Predictor:
    """The trained network for inference: evaluation mode, no gradient, batched.

    Args:
        net: the network (its weights are used as they are; it is put in evaluation mode and its parameters stop
            requiring gradients).
        model_config: the ``model`` section it was built from (stored in checkpoints).
        batch_size: frames per forward pass.
        image_px: the side of the square frames it was trained on (``data.image_px``; stored in checkpoints,
            ``hands track`` resizes to it), None if unknown.
    """

    def __init__(
        self, net: RGB2HandsNet, model_config: dict[str, Any], batch_size: int = 16, image_px: int | None = None
    ) -> None:
        self.image_px = None if image_px is None else int(image_px)
        self.net = net.eval()
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.model_config = copy.deepcopy(dict(model_config))
        self.batch_size = int(batch_size)

    def __call__(self, rgb: np.ndarray) -> NetOutput:
        """Predict the outputs of 5.4.1.

        Args:
            rgb: ``(B, H, W, 3)`` uint8 images; ``H, W`` multiples of 16, at least 32.

        Returns:
            :class:`NetOutput` of ``B`` frames.
        """
        rgb = np.asarray(rgb)
        if rgb.dtype != np.uint8 or rgb.ndim != 4 or rgb.shape[-1] != 3:
            raise ValueError(f"Predictor: rgb must be (B, H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        parts = []
        device = next(self.net.parameters()).device
        with torch.inference_mode():
            for a in range(0, len(rgb), self.batch_size):
                x = torch.from_numpy(np.moveaxis(rgb[a : a + self.batch_size], -1, 1).astype(np.float32) / 255.0)
                out = self.net(x.to(device))
                parts.append(
                    NetOutput(
                        **{k: out[k].float().cpu().numpy() for k in ("seg_prob", "dense", "heat", "intra", "inter")}
                    )
                )
        if not parts:
            h, w = rgb.shape[1:3]
            z = np.zeros
            return NetOutput(z((0, 3, h, w)), z((0, 3, h, w)), z((0, 12, h, w)), z((0, h, w)), z((0, h, w)))
        return NetOutput.concatenate(parts)

    def save(self, path: str | Path) -> Path:
        """Write a torch checkpoint (format tag, ``model`` config, state dict), atomically; returns the path."""
        return write_checkpoint(path, CHECKPOINT_FORMAT, self.model_config, self.net, image_px=self.image_px)


def load_predictor(path: str | Path, batch_size: int = 16) -> Predictor:
    """Load a checkpoint written by :meth:`Predictor.save`.

    Raises:
        HandsError: a missing, unreadable or malformed checkpoint (one line naming the file).
    """

    def build(ckpt: dict) -> Predictor:
        model_config = resolve_config({"model": ckpt["model"]})["model"]
        net = RGB2HandsNet(int(model_config["width"]), bool(model_config["coords"]))
        net.load_state_dict(ckpt["state_dict"], strict=True)
        return Predictor(net, model_config, batch_size, ckpt.get("image_px"))

    return read_checkpoint(path, CHECKPOINT_FORMAT, "rgb2hands network", build)


def train_network(config: dict[str, Any], train_sets: dict[str, TwoHandFrames], trainer: Any) -> Predictor:
    """Train the network of 5.4 on mixed, augmented batches of ``train_sets`` (module docstring).

    Args:
        config: row config (``model``, ``train``; see the module docstring).
        train_sets: named frame sets (``train_synthetic``, ``train_reallike``), mixed by ``train.mix``.
        trainer: a ``lightning.Trainer`` made by the caller with ``max_steps = train.steps`` (e.g.
            ``context.trainer(max_steps=steps)``); it runs ``trainer.fit`` once.

    Returns:
        the trained :class:`Predictor` (on the CPU).

    Raises:
        ValueError: the trainer's ``max_steps`` is not ``train.steps``, or no training set has a positive weight.
    """
    from hands.papers.rgb2hands.batches import TrainBatches

    module = RGB2HandsModule(config)
    t = module.config["train"]
    if int(getattr(trainer, "max_steps", -1)) != int(t["steps"]):
        raise ValueError(
            f"train_network: the trainer must stop after train.steps = {t['steps']} steps "
            f"(make it with max_steps={t['steps']}), it has max_steps={getattr(trainer, 'max_steps', None)}"
        )
    stream = TrainBatches(
        train_sets, t["mix"], int(t["batch_size"]), int(t["seed"]), bool(t["augment"]), t["augmentation"]
    )
    loader = torch.utils.data.DataLoader(stream, batch_size=None, num_workers=0)
    trainer.fit(module, train_dataloaders=loader)
    net = module.net.cpu()
    return Predictor(net, module.config["model"], image_px=(config.get("data") or {}).get("image_px"))
