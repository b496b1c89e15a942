"""The image -> (beta, theta, alpha) regressor of 7.3.2 / A.13, with and without the photometric loss.

**Network** (:class:`Regressor`): a ResNet-34-style encoder written here (basic residual blocks ``model.blocks`` =
(3, 4, 6, 3) per stage, widths ``w, 2w, 4w, 8w`` with ``w = model.width``, batch norm, global average pooling; the
thesis: ResNet-34 at 224 px) and a linear head whose weights start at zero, so that a fresh network predicts the
flat hand with no global rotation, its root keypoint at the image centre, 0.55 m deep (the depth range of the
FreiHAND-like data, an output offset), and the mean texture. Outputs per image: global orientation (3, axis-angle),
articulation (45, axis-angle, the model's flat-hand convention), beta (10), the root keypoint's pixel offset from
the image centre in half-image units (2) and log depth relative to 0.55 m (1), alpha (``texture.components``, in
units of the PCA's stddev). The root keypoint is FreiHAND's (9, middle-finger MCP): the hand is translated so that
it lies on the unprojected ray at that depth (FreiHAND's ``uv_root`` + ``scale`` in another form).

**Losses** (:func:`loss_terms`, weights ``loss.*``, 0 switches a term off): ``kp2d`` = mean over images of the sum
over the 21 keypoints of the squared projected-keypoint error in crop-normalised units (pixels / (W/2)); ``kp3d`` =
the same with root-relative 3-D keypoints in metres; ``shape`` / ``pose`` / ``texture`` = squared L2 norms of beta,
of the articulation and of alpha / stddev; ``photometric`` = Eq. 7.7 (:func:`hands.papers.html.layer.photometric_loss`)
between the textured render of the prediction under the layer's fixed light and the input image, over the pixels
the predicted hand covers that the image's hand mask also covers (the background is not the hand's appearance).
Adam (A.13: lr 1e-3).
"""

from __future__ import annotations

from typing import Any

import lightning as L
import numpy as np
import torch
from torch import Tensor, nn

__all__ = ["Regressor", "RegressorModule", "decode", "loss_terms", "predict", "train_regressor"]

ROOT_KEYPOINT = 9
DEPTH0_M = 0.55
N_OUT_FIXED = 3 + 45 + 10 + 3


class _Block(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.skip = (
            nn.Identity()
            if stride == 1 and c_in == c_out
            else nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))
        )

    def forward(self, x: Tensor) -> Tensor:
        y = torch.relu(self.bn1(self.conv1(x)))
        return torch.relu(self.bn2(self.conv2(y)) + self.skip(x))


class Regressor(nn.Module):
    """ResNet-34-style encoder + linear head (module docstring). ``forward(rgb (B, 3, H, W) in [0, 1]) -> (B, D)``."""

    def __init__(self, width: int, blocks: tuple[int, ...], n_alpha: int) -> None:
        super().__init__()
        self.n_alpha = int(n_alpha)
        w = int(width)
        self.stem = nn.Sequential(nn.Conv2d(3, w, 3, 1, 1, bias=False), nn.BatchNorm2d(w), nn.ReLU())
        layers, c = [], w
        for i, n in enumerate(blocks):
            c_out = w * 2**i
            for j in range(int(n)):
                layers.append(_Block(c, c_out, 2 if (j == 0 and i > 0) or (i == 0 and j == 0) else 1))
                c = c_out
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(c, N_OUT_FIXED + self.n_alpha)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def forward(self, rgb: Tensor) -> Tensor:
        # contiguous: a permuted (channels-last strided) input made the CPU convolution's backward crash here
        x = self.body(self.stem(rgb.contiguous() - 0.5))
        return self.head(x.mean(dim=(2, 3)))


def decode(out: Tensor, K: Tensor, image_px: int, hand_model: Any) -> dict[str, Tensor]:
    """Network outputs -> hand parameters, keypoints ``(B, 21, 3)`` and vertices ``(B, V, 3)`` (metres, camera
    frame), alpha (in PCA coefficient units once multiplied by the stddev: the caller does it)."""
    go, pose, betas = out[:, :3], out[:, 3:48], out[:, 48:58]
    duv, dz = out[:, 58:60], out[:, 60]
    z = DEPTH0_M * torch.exp(dz.clamp(-3.0, 3.0))
    half = 0.5 * image_px
    u = (half - 0.5) + half * duv[:, 0]
    v = (half - 0.5) + half * duv[:, 1]
    root = torch.stack([(u - K[:, 0, 2]) * z / K[:, 0, 0], (v - K[:, 1, 2]) * z / K[:, 1, 1], z], dim=1)
    posed = hand_model(betas=betas, pose=pose, global_orient=go)
    transl = root - posed.keypoints[:, ROOT_KEYPOINT]
    return {
        "betas": betas,
        "pose": pose,
        "global_orient": go,
        "transl": transl,
        "keypoints": posed.keypoints + transl[:, None],
        "vertices": posed.vertices + transl[:, None],
        "alpha": out[:, N_OUT_FIXED:],
    }


def _project(points: Tensor, K: Tensor) -> Tensor:
    """Pinhole projection ``(B, N, 3)`` -> ``(B, N, 2)`` pixels, depth floored at 1 cm
    (:func:`hands.models.camera.project`)."""
    from hands.models.camera import project

    return project(torch.cat([points[..., :2], points[..., 2:].clamp_min(1e-2)], dim=-1), K[:, None])


def loss_terms(
    pred: dict[str, Tensor], batch: dict[str, Tensor], weights: dict[str, float], layer: Any, pca_t: dict
) -> dict[str, Tensor]:
    """The unweighted loss terms whose weight is > 0 (module docstring)."""
    w_img = batch["rgb"].shape[2]
    terms: dict[str, Tensor] = {}
    if weights["kp2d"] > 0:
        uv = _project(pred["keypoints"], batch["K"])
        gt = _project(batch["xyz"], batch["K"])
        terms["kp2d"] = (((uv - gt) / (0.5 * w_img)) ** 2).sum((1, 2)).mean()
    if weights["kp3d"] > 0:
        rel = pred["keypoints"] - pred["keypoints"][:, ROOT_KEYPOINT : ROOT_KEYPOINT + 1]
        gt = batch["xyz"] - batch["xyz"][:, ROOT_KEYPOINT : ROOT_KEYPOINT + 1]
        terms["kp3d"] = ((rel - gt) ** 2).sum((1, 2)).mean()
    if weights["shape"] > 0:
        terms["shape"] = (pred["betas"] ** 2).sum(1).mean()
    if weights["pose"] > 0:
        terms["pose"] = (pred["pose"] ** 2).sum(1).mean()
    if weights["texture"] > 0:
        terms["texture"] = (pred["alpha"] ** 2).sum(1).mean()
    if weights["photometric"] > 0:
        from hands.papers.html.layer import photometric_loss

        coeff = pred["alpha"] * pca_t["stddev"]
        texture = pca_t["mean"] + (coeff @ pca_t["components"]).reshape(-1, *pca_t["mean"].shape)
        img = batch["rgb"].permute(0, 2, 3, 1)
        rend = layer(pred["betas"], pred["pose"], pred["global_orient"], pred["transl"], texture, batch["K"], w_img)
        terms["photometric"] = photometric_loss(rend.image, img, rend.mask & batch["mask"])
    return terms


class RegressorModule(L.LightningModule):
    """Lightning wrapper: Adam, the weighted loss terms; logs ``train/l_<term>`` and ``train/loss``."""

    def __init__(self, config: dict[str, Any], pca: Any, hand_model: Any) -> None:
        super().__init__()
        self.config = config
        self.net = Regressor(config["model"]["width"], tuple(config["model"]["blocks"]), pca.k)
        self.hand_model = hand_model
        self.weights = {k: float(v) for k, v in config["loss"].items()}
        self.pca_t = {
            "mean": torch.as_tensor(pca.mean),
            "components": torch.as_tensor(pca.components),
            "stddev": torch.as_tensor(pca.stddev),
        }
        self.layer = None
        if self.weights["photometric"] > 0:
            from hands.papers.html.layer import TexturedHand

            self.layer = TexturedHand(hand_model, pca.mask.shape[0])
        self.image_px = int(config["data"]["image_px"])

    def training_step(self, batch: dict[str, Tensor], batch_idx: int) -> Tensor:
        pred = decode(self.net(batch["rgb"]), batch["K"], self.image_px, self.hand_model)
        terms = loss_terms(pred, batch, self.weights, self.layer, self.pca_t)
        loss = sum(self.weights[k] * v for k, v in terms.items())
        if not torch.isfinite(loss):
            raise FloatingPointError(f"html regressor: loss not finite ({ {k: float(v) for k, v in terms.items()} })")
        for k, v in terms.items():
            self.log(f"train/l_{k}", v.detach(), on_step=True, on_epoch=False)
        self.log("train/loss", loss.detach(), on_step=True, on_epoch=False)
        return loss

    def configure_optimizers(self):
        return torch.optim.Adam(self.net.parameters(), lr=float(self.config["train"]["lr"]))


class _Batches(torch.utils.data.IterableDataset):
    def __init__(self, frei: Any, batch_size: int, seed: int) -> None:
        self.frei, self.batch_size, self.seed = frei, int(batch_size), int(seed)

    def __iter__(self):
        rng = np.random.default_rng(self.seed)
        f = self.frei
        while True:
            i = rng.integers(0, len(f.rgb), self.batch_size)
            yield {
                "rgb": torch.from_numpy(np.ascontiguousarray(f.rgb[i])).float().permute(0, 3, 1, 2) / 255.0,
                "K": torch.from_numpy(np.ascontiguousarray(f.K[i])).float(),
                "xyz": torch.from_numpy(np.ascontiguousarray(f.xyz[i])).float(),
                "mask": torch.from_numpy(np.ascontiguousarray(f.mask[i])),
            }


def train_regressor(config: dict[str, Any], frei: Any, pca: Any, hand_model: Any, trainer: Any, seed: int):
    """Train on the FreiHAND-like set ``frei`` (needs masks) and return the trained :class:`RegressorModule`."""
    module = RegressorModule(config, pca, hand_model)
    stream = _Batches(frei, config["train"]["batch_size"], seed)
    trainer.fit(module, train_dataloaders=torch.utils.data.DataLoader(stream, batch_size=None, num_workers=0))
    return module


def predict(module: RegressorModule, frei: Any, batch_size: int = 64) -> dict[str, np.ndarray]:
    """Keypoints ``(N, 21, 3)`` and vertices ``(N, V, 3)`` (metres, float64) of every image of ``frei``."""
    module.eval()
    kps, verts = [], []
    with torch.no_grad():
        for a in range(0, len(frei.rgb), batch_size):
            rgb = torch.from_numpy(np.ascontiguousarray(frei.rgb[a : a + batch_size])).float().permute(0, 3, 1, 2)
            K = torch.from_numpy(np.ascontiguousarray(frei.K[a : a + batch_size])).float()
            pred = decode(module.net(rgb / 255.0), K, module.image_px, module.hand_model)
            kps.append(pred["keypoints"].double().numpy())
            verts.append(pred["vertices"].double().numpy())
    return {"xyz": np.concatenate(kps), "verts": np.concatenate(verts)}
