"""Training and inference of HandFlowNet (thesis 6.2, A.7): crops + annotations -> a :class:`Predictor`.

Config (a row config; missing keys take :data:`DEFAULTS`, ``loss`` takes
:data:`hands.papers.handflow.losses.LOSS_DEFAULTS`):

* ``model.feat_dim`` (128), ``model.width`` (16), ``model.n_stages`` (4), ``model.blocks`` (1), ``model.norm``
  (``"instance"``): the image encoder (:class:`~hands.papers.handflow.network.ImageEncoder`, a small ResNet in
  place of the thesis's InterHand2.6M-pre-trained ResNet-50, which needs 224 px and weights we do not have).
* ``model.head`` (``"flow"``): the pose head, a name of :func:`hands.papers.handflow.heads.make_head`
  (``flow`` = HandFlowNet's conditional GLOW; ``gaussian``, ``vae``, ``mc_dropout``, ``deterministic_flow``,
  ``deterministic_mlp`` the baselines of A.10), built with ``n_blocks = model.flow_blocks`` (8), ``hidden =
  model.flow_hidden`` (256), ``dropout = model.dropout`` (0.0; flow, gaussian, vae) and the extra keyword
  arguments ``model.head_kwargs`` (``{}``, e.g. ``{"p": 0.5}`` for MC-dropout). Before the first step the head is
  initialised from the data (:func:`initialize_head`): the flow's ActNorm layers (GLOW's data-dependent init), and
  for the baselines that run a flow at ``z = 0`` the same init, so that every head starts near the mean ψ (a
  zero ψ, ``ln s = 0``, would put the hands at the wrong depth with every joint error large).
* ``model.hand_model`` (``"builtin"``): the :class:`~hands.models.two_hands.TwoHandModel` source of ``J(ψ)``.
* ``train.steps`` (2000), ``train.batch_size`` (16), ``train.lr`` (1e-4) and ``train.weight_decay`` (1e-4) of
  AdamW (A.7; the other AdamW settings PyTorch's defaults), ``train.seed`` (0: the batch stream, the choice of the
  annotation for L_ψ, the samples' ``z``), ``train.grad_clip`` (5.0: the gradient's total norm is clipped to it,
  None = off; not in the thesis, it keeps the early flow steps, where ``L_nll`` is O(100), finite),
  ``train.augment`` (True) with ``train.jitter`` (``{"brightness": 0.2, "contrast": 0.2, "saturation": 0.2}``:
  colour jitter factors drawn uniformly in ``1 ± value`` per crop; geometric augmentation is left out because it
  would change ``K`` and the 2D annotation).

Batches (:class:`CropSet`, :class:`CropBatches`): random crops of the training set with every annotation's ψ
(MultiHands: ``A`` annotations per crop with ``accepted``; without them the ground truth alone). One annotation
per crop is chosen at random once (``train.seed``) as the target of the mode (``L_ψ``, ``L_J3D``, 6.2.3). The
losses and their units: :mod:`hands.papers.handflow.losses`. Logged: ``train/l_<term>`` (unweighted) and
``train/loss``.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch import Tensor

from hands.checkpoints import read_checkpoint, write_checkpoint
from hands.papers.handflow.frames import Annotations, HandFlowFrames
from hands.papers.handflow.losses import loss_terms, resolve_loss_config, total_loss
from hands.papers.handflow.network import HandFlowNet, ImageEncoder
from hands.papers.handflow.psi import PSI_DIM, joints_from_psi, psi_from_params

__all__ = [
    "DEFAULTS",
    "HEADS",
    "CropBatches",
    "CropSet",
    "HandFlowModule",
    "Predictor",
    "build_net",
    "initialize_head",
    "load_predictor",
    "resolve_config",
    "train_handflow",
]

DEFAULTS: dict[str, dict[str, Any]] = {
    "model": {
        "feat_dim": 128,
        "width": 16,
        "n_stages": 4,
        "blocks": 1,
        "norm": "instance",
        "head": "flow",
        "flow_blocks": 8,
        "flow_hidden": 256,
        "dropout": 0.0,
        "head_kwargs": {},
        "hand_model": "builtin",
    },
    "train": {
        "steps": 2000,
        "batch_size": 16,
        "lr": 1e-4,
        "weight_decay": 1e-4,
        "seed": 0,
        "grad_clip": 5.0,
        "augment": True,
        "jitter": {"brightness": 0.2, "contrast": 0.2, "saturation": 0.2},
    },
}
HEADS = ("flow", "gaussian", "vae", "mc_dropout", "deterministic_flow", "deterministic_mlp")
CHECKPOINT_FORMAT = "hands.handflow.net/1"
#: ψ units: noise added to the annotations that initialise a flow head (:func:`initialize_head`)
INIT_NOISE = 0.01


def resolve_config(config: dict[str, Any]) -> dict[str, Any]:
    """The ``model``, ``train`` and ``loss`` sections of ``config`` over their defaults (a deep copy).

    Raises:
        ValueError: an unknown key or head, or a value out of range.
    """
    out: dict[str, Any] = {}
    for sec in ("model", "train"):
        given = copy.deepcopy(dict(config.get(sec) or {}))
        unknown = sorted(set(given) - set(DEFAULTS[sec]))
        if unknown:
            raise ValueError(f"{sec}: unknown key(s) {unknown}; known: {sorted(DEFAULTS[sec])}")
        merged = copy.deepcopy(DEFAULTS[sec])
        for k, v in given.items():
            merged[k] = {**merged[k], **v} if isinstance(merged.get(k), dict) and isinstance(v, dict) else v
        out[sec] = merged
    out["loss"] = resolve_loss_config(config)
    m, t = out["model"], out["train"]
    if m["head"] not in HEADS:
        raise ValueError(f"model.head must be one of {HEADS}, got {m['head']!r}")
    for k in ("feat_dim", "width", "n_stages", "blocks", "flow_blocks", "flow_hidden"):
        if int(m[k]) < 1:
            raise ValueError(f"model.{k} must be >= 1, got {m[k]}")
    for k in ("steps", "batch_size"):
        if int(t[k]) < 1:
            raise ValueError(f"train.{k} must be >= 1, got {t[k]}")
    if not (float(t["lr"]) > 0 and float(t["weight_decay"]) >= 0):
        raise ValueError(f"train.lr must be > 0 and train.weight_decay >= 0, got {t['lr']}, {t['weight_decay']}")
    for k, v in t["jitter"].items():
        if k not in ("brightness", "contrast", "saturation") or not 0 <= float(v) < 1:
            raise ValueError(f"train.jitter: {k} must be one of brightness/contrast/saturation in [0, 1), got {v}")
    return out


def build_net(model_config: dict[str, Any]) -> HandFlowNet:
    """The :class:`HandFlowNet` of a resolved ``model`` section (encoder + the head ``model.head``)."""
    from hands.papers.handflow.heads import make_head

    m = model_config
    encoder = ImageEncoder(int(m["feat_dim"]), int(m["width"]), int(m["n_stages"]), int(m["blocks"]), str(m["norm"]))
    kwargs: dict[str, Any] = {"n_blocks": int(m["flow_blocks"]), "hidden": int(m["flow_hidden"])}
    if m["head"] in ("flow", "gaussian", "vae"):
        kwargs["dropout"] = float(m["dropout"])
    head = make_head(str(m["head"]), PSI_DIM, int(m["feat_dim"]), **{**kwargs, **dict(m["head_kwargs"])})
    return HandFlowNet(encoder, head)


@torch.no_grad()
def initialize_head(head: Any, psi: Tensor, cond: Tensor) -> None:
    """Data-dependent init of a head from annotations ``psi (B, 218)`` and their images' ``cond (B, feat_dim)``.

    The flow (HandFlowNet, MC-dropout, deterministic-flow heads; the VAE's decoder with a zero code; the Gaussian's
    ``[μ, s]`` network with ``s = 0``): :meth:`~hands.papers.handflow.flow.ConditionalGlow.initialize`, so that
    ``f(0)`` starts near the mean ψ. The MLP head: its last bias = the mean ψ. The flows are initialised on
    ``psi`` plus Gaussian noise of :data:`INIT_NOISE` (a fixed seed), so that a value that barely varies in the
    batch (one person's shape, a tiny training set) does not start as a near-singular density: its ActNorm scale
    is then at least ~``INIT_NOISE``, not the raw std (e.g. 1e-4, where one AdamW step on the bias moves it by
    many standard deviations and ``L_nll`` explodes).
    """
    from hands.papers.handflow.flow import ConditionalGlow
    from hands.papers.handflow.heads import DeterministicHead, DropoutHead, FlowHead, GaussianHead, VAEHead

    if not isinstance(head, DeterministicHead) or head.kind == "flow":
        g = torch.Generator(psi.device).manual_seed(0)
        psi = psi + INIT_NOISE * torch.randn(psi.shape, generator=g, dtype=psi.dtype, device=psi.device)

    if isinstance(head, FlowHead):
        head.flow.initialize(psi, cond)
    elif isinstance(head, DropoutHead):
        head.flow.initialize(psi, cond)
    elif isinstance(head, GaussianHead):
        head.net.initialize(torch.cat([psi, torch.zeros_like(psi)], dim=1), cond)
    elif isinstance(head, VAEHead):
        head.decoder.initialize(psi, cond.new_zeros(len(psi), head.latent_dim))
    elif isinstance(head, DeterministicHead) and isinstance(head.net, ConditionalGlow):
        head.net.initialize(psi, cond)
    elif isinstance(head, DeterministicHead):
        head.net[-1].bias.copy_(psi.mean(0))


def _hand_model(source: str) -> Any:
    from hands.models.two_hands import TwoHandModel

    return TwoHandModel(source)


# ---------------------------------------------------------------------------------------------- batches
class CropSet:
    """The training crops as tensors, with every annotation's ψ (module docstring).

    Args:
        frames: the crops.
        annotations: MultiHands annotations of the same crops, or None (the ground truth alone).
        model: the :class:`~hands.models.two_hands.TwoHandModel` (for ψ).
        seed: the choice of each crop's mode annotation.

    Attributes:
        rgb: ``(N, H, W, 3)`` uint8; ``K (N, 3, 3)``; ``psi (N, A, 218)`` float32; ``accepted (N, A)`` bool;
        ``psi_mode (N, 218)``, ``joints3d (N, 2, 21, 3)`` m of the chosen annotation (index ``choice (N,)``);
        ``joints2d (N, 2, 21, 2)`` px, ``visible``, ``valid`` ``(N, 2, 21)`` of the frames.
    """

    def __init__(self, frames: HandFlowFrames, annotations: Annotations | None, model: Any, seed: int = 0):
        n, w = len(frames), frames.image_px
        if n == 0:
            raise ValueError("train_handflow: no training crops")
        if annotations is None:
            params = {k: getattr(frames, k)[:, None] for k in ("betas", "global_orient", "pose", "transl")}
            accepted = np.ones((n, 1), dtype=bool)
            joints = frames.joints3d[:, None]
        else:
            if len(annotations) != n:
                raise ValueError(f"train_handflow: {len(annotations)} annotations for {n} crops")
            params = {k: getattr(annotations, k) for k in ("betas", "global_orient", "pose", "transl")}
            accepted = np.asarray(annotations.accepted, dtype=bool)
            joints = annotations.joints3d
            if not accepted.any(1).all():
                raise ValueError("train_handflow: a crop has no accepted annotation")
        a = accepted.shape[1]
        k_rep = np.repeat(frames.K, a, axis=0)
        flat = {k: v.reshape(n * a, *v.shape[2:]) for k, v in params.items()}
        psi = np.concatenate(
            [
                psi_from_params(
                    *(flat[k][i : i + 512] for k in ("betas", "global_orient", "pose", "transl")),
                    k_rep[i : i + 512],
                    model,
                    w,
                )  # fmt: skip
                for i in range(0, n * a, 512)
            ]
        )
        rng = np.random.default_rng([int(seed), 6])
        self.choice = np.array([rng.choice(np.flatnonzero(acc)) for acc in accepted])
        self.rgb = np.ascontiguousarray(frames.rgb)
        self.K = np.asarray(frames.K, dtype=np.float32)
        self.psi = psi.reshape(n, a, PSI_DIM).astype(np.float32)
        self.accepted = accepted
        self.psi_mode = self.psi[np.arange(n), self.choice]
        self.joints3d = np.asarray(joints, dtype=np.float32)[np.arange(n), self.choice]
        self.joints2d = np.asarray(frames.joints2d, dtype=np.float32)
        self.visible = np.asarray(frames.visible, dtype=bool)
        self.valid = np.asarray(frames.valid, dtype=bool)

    def __len__(self) -> int:
        return len(self.rgb)

    def batch(self, index: np.ndarray, rng: np.random.Generator | None = None, jitter: dict | None = None) -> dict:
        """The crops ``index`` as a :func:`~hands.papers.handflow.losses.loss_terms` batch (colour-jittered with
        ``rng`` and ``jitter`` if given)."""
        rgb = self.rgb[index].astype(np.float32) / 255.0
        if rng is not None and jitter:
            rgb = color_jitter(rgb, rng, jitter)
        out = {
            "rgb": torch.from_numpy(np.ascontiguousarray(np.moveaxis(rgb, -1, 1))),
            "accepted": torch.from_numpy(self.accepted[index]),
            "visible": torch.from_numpy(self.visible[index]),
            "valid": torch.from_numpy(self.valid[index]),
        }
        for k in ("K", "psi", "psi_mode", "joints3d", "joints2d"):
            out[k] = torch.from_numpy(getattr(self, k)[index])
        return out


def color_jitter(rgb: np.ndarray, rng: np.random.Generator, jitter: dict[str, float]) -> np.ndarray:
    """Per-crop brightness, contrast and saturation jitter of ``(B, H, W, 3)`` float ``[0, 1]`` images.

    Factors ``f ~ U(1 - j, 1 + j)``: brightness ``x f``; contrast ``mean + (x - mean) f`` (the crop's mean grey);
    saturation ``grey + (x - grey) f`` (per pixel); clipped to ``[0, 1]``.
    """
    b = len(rgb)

    def factor(name: str) -> np.ndarray:
        j = float(jitter.get(name, 0.0))
        return rng.uniform(1 - j, 1 + j, size=(b, 1, 1, 1)).astype(np.float32)

    grey = (rgb @ np.array([0.299, 0.587, 0.114], dtype=np.float32))[..., None]
    rgb = grey + (rgb - grey) * factor("saturation")
    rgb = rgb * factor("brightness")
    mean = rgb.mean(axis=(1, 2, 3), keepdims=True)
    rgb = mean + (rgb - mean) * factor("contrast")
    return np.clip(rgb, 0.0, 1.0)


class CropBatches(torch.utils.data.IterableDataset):
    """An endless stream of random batches of a :class:`CropSet` (seeded; with replacement across batches)."""

    def __init__(self, crops: CropSet, batch_size: int, seed: int, jitter: dict | None) -> None:
        super().__init__()
        self.crops, self.batch_size, self.seed, self.jitter = crops, int(batch_size), int(seed), jitter

    def __iter__(self):
        rng = np.random.default_rng([self.seed, 61])
        n = len(self.crops)
        while True:
            index = rng.choice(n, size=self.batch_size, replace=n < self.batch_size)
            yield self.crops.batch(index, rng, self.jitter)


# ---------------------------------------------------------------------------------------------- Lightning
class HandFlowModule(L.LightningModule):
    """HandFlowNet and its weighted losses (Eq. 6.3), trained with AdamW (module docstring).

    Args:
        config: row config (``model``, ``train``, ``loss``; missing keys take the defaults).
    """

    def __init__(self, config: dict[str, Any]) -> None:
        super().__init__()
        self.config = resolve_config(config)
        self.net = build_net(self.config["model"])
        self.hand_model = _hand_model(self.config["model"]["hand_model"])
        self.weights = self.config["loss"]
        self._generator: torch.Generator | None = None

    def generator(self, device: torch.device) -> torch.Generator:
        """The samples' ``z`` stream (seeded by ``train.seed``) on ``device``."""
        if self._generator is None or self._generator.device != device:
            self._generator = torch.Generator(device).manual_seed(int(self.config["train"]["seed"]))
        return self._generator

    def terms(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """The unweighted loss terms on one batch (:func:`~hands.papers.handflow.losses.loss_terms`)."""
        return loss_terms(self.net, batch, self.hand_model, self.weights, self.generator(batch["rgb"].device))

    def training_step(self, batch: dict[str, Tensor], batch_idx: int) -> Tensor:
        """One step: log ``train/l_<term>`` and ``train/loss``; return the weighted loss.

        Raises:
            FloatingPointError: the loss is not finite (names the terms' values).
        """
        terms = self.terms(batch)
        loss = total_loss(terms, self.weights)
        if not torch.isfinite(loss):
            values = ", ".join(f"l_{k}={v.item():.4g}" for k, v in terms.items())
            raise FloatingPointError(f"handflow: non-finite training loss at step {self.global_step}: {values}")
        bsz = int(batch["rgb"].shape[0])
        for k, v in terms.items():
            self.log(f"train/l_{k}", v.detach(), batch_size=bsz)
        self.log("train/loss", loss.detach(), batch_size=bsz, prog_bar=True)
        return loss

    def configure_optimizers(self) -> torch.optim.Optimizer:
        """AdamW with ``train.lr`` and ``train.weight_decay`` (A.7)."""
        t = self.config["train"]
        return torch.optim.AdamW(self.net.parameters(), lr=float(t["lr"]), weight_decay=float(t["weight_decay"]))

    def configure_gradient_clipping(self, optimizer, gradient_clip_val=None, gradient_clip_algorithm=None) -> None:
        """Clip the gradient's total norm to ``train.grad_clip`` (unless the trainer sets its own clipping)."""
        clip = self.config["train"]["grad_clip"] if gradient_clip_val is None else gradient_clip_val
        if clip is not None:
            self.clip_gradients(optimizer, gradient_clip_val=float(clip), gradient_clip_algorithm="norm")


# ---------------------------------------------------------------------------------------------- inference
class Predictor:
    """The trained HandFlowNet for inference: evaluation mode, no gradient, batched.

    Args:
        net: the network (put in evaluation mode; its parameters stop requiring gradients).
        model_config: the resolved ``model`` section it was built from (stored in checkpoints).
        image_px: the crop side it was trained on (inputs must have it).
        batch_size: crops per forward pass.
    """

    def __init__(self, net: HandFlowNet, model_config: dict[str, Any], image_px: int, batch_size: int = 64) -> None:
        self.net = net.eval()
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.model_config = copy.deepcopy(dict(model_config))
        self.image_px = int(image_px)
        self.batch_size = int(batch_size)
        self.hand_model = _hand_model(self.model_config["hand_model"])

    def _inputs(self, rgb: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rgb, K = np.asarray(rgb), np.asarray(K, dtype=np.float32)
        w = self.image_px
        if rgb.dtype != np.uint8 or rgb.shape[1:] != (w, w, 3):
            raise ValueError(f"Predictor: rgb must be (B, {w}, {w}, 3) uint8, got {rgb.shape} {rgb.dtype}")
        if K.shape != (len(rgb), 3, 3):
            raise ValueError(f"Predictor: K must be ({len(rgb)}, 3, 3), got {K.shape}")
        return rgb, K

    def _cond(self, rgb: np.ndarray) -> Tensor:
        device = next(self.net.parameters()).device
        x = torch.from_numpy(np.moveaxis(rgb, -1, 1).astype(np.float32) / 255.0).to(device)
        return self.net.encoder(x)

    def _joints(self, psi: Tensor, K: np.ndarray) -> Tensor:
        model = self.hand_model.to(psi.device)
        return joints_from_psi(psi, torch.from_numpy(K).to(psi.device), model, self.image_px).float()

    def mode_psi(self, rgb: np.ndarray) -> np.ndarray:
        """``(B, 218)`` float32: the mode ψ of each crop ``rgb (B, W, W, 3)`` uint8."""
        rgb, _ = self._inputs(rgb, np.zeros((len(rgb), 3, 3)))
        with torch.inference_mode():
            out = [
                self.net.head.mode(self._cond(rgb[a : a + self.batch_size]))
                for a in range(0, len(rgb), self.batch_size)
            ]
        return torch.cat(out).cpu().numpy() if out else np.zeros((0, PSI_DIM), np.float32)

    def mode(self, rgb: np.ndarray, K: np.ndarray) -> np.ndarray:
        """The mode's joints: ``rgb (B, W, W, 3)`` uint8, ``K (B, 3, 3)`` -> ``(B, 2, 21, 3)`` float32 metres, camera
        frame, hand axis (right, left)."""
        rgb, K = self._inputs(rgb, K)
        parts = []
        with torch.inference_mode():
            for a in range(0, len(rgb), self.batch_size):
                psi = self.net.head.mode(self._cond(rgb[a : a + self.batch_size]))
                parts.append(self._joints(psi, K[a : a + self.batch_size]).cpu().numpy())
        return np.concatenate(parts) if parts else np.zeros((0, 2, 21, 3), np.float32)

    def sample_psi(self, rgb: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
        """``(B, n, 218)`` float32 samples of ψ (deterministic in ``seed``)."""
        return self._sample(rgb, np.zeros((len(rgb), 3, 3), np.float32), n, seed, joints=False)

    def sample(self, rgb: np.ndarray, K: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
        """``n`` samples of the pose distribution per crop (deterministic in ``seed``).

        Args:
            rgb: ``(B, W, W, 3)`` uint8 crops.
            K: ``(B, 3, 3)`` their intrinsics.
            n: samples per crop (>= 1).
            seed: the latent draws (the global torch RNG is left untouched).

        Returns:
            ``(B, n, 2, 21, 3)`` float32 metres, camera frame, hand axis (right, left).
        """
        return self._sample(rgb, K, n, seed, joints=True)

    def _sample(self, rgb: np.ndarray, K: np.ndarray, n: int, seed: int, joints: bool) -> np.ndarray:
        rgb, K = self._inputs(rgb, K)
        if int(n) != n or n < 1:
            raise ValueError(f"Predictor: n must be a positive integer, got {n!r}")
        n = int(n)
        parts = []
        device = next(self.net.parameters()).device
        generator = torch.Generator(device).manual_seed(int(seed))
        with torch.inference_mode():
            for a in range(0, len(rgb), self.batch_size):
                psi = self.net.head.sample(self._cond(rgb[a : a + self.batch_size]), n, generator)  # (b, n, 218)
                if joints:
                    b = psi.shape[0]
                    k = np.repeat(K[a : a + self.batch_size], n, axis=0)
                    psi = self._joints(psi.reshape(b * n, PSI_DIM), k).reshape(b, n, 2, 21, 3)
                parts.append(psi.float().cpu().numpy())
        shape = (0, n, 2, 21, 3) if joints else (0, n, PSI_DIM)
        return np.concatenate(parts) if parts else np.zeros(shape, np.float32)

    def save(self, path: str | Path) -> Path:
        """Write a torch checkpoint (format tag, ``model`` config, ``image_px``, state dict), atomically."""
        return write_checkpoint(path, CHECKPOINT_FORMAT, self.model_config, self.net, image_px=self.image_px)


def load_predictor(path: str | Path, batch_size: int = 64) -> Predictor:
    """Load a checkpoint written by :meth:`Predictor.save`.

    Raises:
        HandsError: a missing, unreadable or malformed checkpoint (one line naming the file).
    """

    def build(ckpt: dict) -> Predictor:
        model_config = resolve_config({"model": ckpt["model"]})["model"]
        net = build_net(model_config)
        net.load_state_dict(ckpt["state_dict"], strict=True)
        return Predictor(net, model_config, int(ckpt["image_px"]), batch_size)

    return read_checkpoint(path, CHECKPOINT_FORMAT, "handflow network", build)


def train_handflow(
    config: dict[str, Any], frames: HandFlowFrames, annotations: Annotations | None, trainer: Any
) -> Predictor:
    """Train HandFlowNet on random, colour-jittered batches of ``frames`` (module docstring).

    Args:
        config: row config (``model``, ``train``, ``loss``; ``data.image_px``, if given, must be the crops').
        frames: the training crops.
        annotations: their MultiHands annotations, or None (the ground truth alone: ``L_nll`` on one annotation).
        trainer: a ``lightning.Trainer`` with ``max_steps = train.steps``; ``trainer.fit`` runs once.

    Returns:
        the trained :class:`Predictor` (on the CPU).

    Raises:
        ValueError: the trainer's ``max_steps`` is not ``train.steps``, ``data.image_px`` differs from the crops,
            or the annotations do not fit the frames.
    """
    module = HandFlowModule(config)
    t = module.config["train"]
    if int(getattr(trainer, "max_steps", -1)) != int(t["steps"]):
        raise ValueError(
            f"train_handflow: the trainer must stop after train.steps = {t['steps']} steps "
            f"(make it with max_steps={t['steps']}), it has max_steps={getattr(trainer, 'max_steps', None)}"
        )
    want = (config.get("data") or {}).get("image_px")
    if want is not None and int(want) != frames.image_px:
        raise ValueError(f"train_handflow: data.image_px = {want} but the crops are {frames.image_px} px")
    crops = CropSet(frames, annotations, module.hand_model, int(t["seed"]))
    # data-dependent ActNorm initialisation on (up to) 256 crops' annotation 0 before the first step
    with torch.no_grad():
        first = crops.batch(np.arange(min(len(crops), 256)))
        initialize_head(module.net.head, first["psi"][:, 0], module.net.encoder(first["rgb"]))
    stream = CropBatches(crops, int(t["batch_size"]), int(t["seed"]), t["jitter"] if t["augment"] else None)
    loader = torch.utils.data.DataLoader(stream, batch_size=None, num_workers=0)
    trainer.fit(module, train_dataloaders=loader)
    return Predictor(module.net.cpu(), module.config["model"], frames.image_px)
