"""HandFlowNet (thesis 6.2.2): an image feature extractor and a conditional pose head.

**Image encoder** (:class:`ImageEncoder`): a small ResNet (He et al., 2016) standing in for the thesis's
ResNet-50 (224 px, 2048-d features pre-trained on InterHand2.6M, A.7), sized for 32-64 px crops on a CPU: a
``3x3`` stem conv to ``width`` channels, then ``n_stages`` stages of ``blocks`` basic residual blocks
(``conv3x3 -> norm -> ReLU -> conv3x3 -> norm``, plus the identity or a strided ``1x1`` projection, then ReLU),
stage ``i`` with ``width * 2**i`` channels and stride 2 from the second stage on; global average pooling and a
linear layer to ``v`` of ``feat_dim`` values (the condition of the flow). ``norm`` is ``"instance"`` (affine
instance norm, the default: the same in training and evaluation, as chapter 5) or ``"batch"``. The RGB input is
``[0, 1]``, centred to ``[-0.5, 0.5]`` inside.

**HandFlowNet** (:class:`HandFlowNet`) = encoder + head, where the head maps ``v`` to a distribution over ψ
(:mod:`hands.papers.handflow.psi`): the conditional GLOW of :mod:`hands.papers.handflow.flow` for HandFlowNet,
or one of the baseline heads of :mod:`hands.papers.handflow.heads`; every head has ``sample(cond, n) -> (B, n,
218)`` and ``mode(cond) -> (B, 218)``.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

__all__ = ["NORMS", "HandFlowNet", "ImageEncoder", "ResidualBlock"]

NORMS = ("instance", "batch")


def _norm(kind: str, c: int) -> nn.Module:
    return nn.InstanceNorm2d(c, affine=True) if kind == "instance" else nn.BatchNorm2d(c)


class ResidualBlock(nn.Module):
    """A basic residual block: ``relu(norm(conv(relu(norm(conv(x))))) + skip(x))``, ``(B, c_in, H, W) ->
    (B, c_out, H / stride, W / stride)``."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1, norm: str = "instance") -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.norm1 = _norm(norm, c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.norm2 = _norm(norm, c_out)
        self.skip = (
            nn.Identity()
            if stride == 1 and c_in == c_out
            else nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), _norm(norm, c_out))
        )

    def forward(self, x: Tensor) -> Tensor:
        y = torch.relu(self.norm1(self.conv1(x)))
        return torch.relu(self.norm2(self.conv2(y)) + self.skip(x))


class ImageEncoder(nn.Module):
    """The image feature extractor (module docstring).

    Args:
        feat_dim: size of the feature vector ``v``.
        width: channels of the first stage.
        n_stages: stages (each after the first halves the resolution).
        blocks: residual blocks per stage.
        norm: ``"instance"`` or ``"batch"``.
    """

    def __init__(
        self, feat_dim: int = 128, width: int = 16, n_stages: int = 4, blocks: int = 1, norm: str = "instance"
    ):
        super().__init__()
        if norm not in NORMS:
            raise ValueError(f"ImageEncoder: norm must be one of {NORMS}, got {norm!r}")
        if min(feat_dim, width, n_stages, blocks) < 1:
            raise ValueError(
                f"ImageEncoder: feat_dim, width, n_stages, blocks must be >= 1, got {feat_dim}, {width}, "
                f"{n_stages}, {blocks}"
            )
        self.feat_dim = int(feat_dim)
        self.stem = nn.Sequential(nn.Conv2d(3, width, 3, 1, 1, bias=False), _norm(norm, width), nn.ReLU())
        layers: list[nn.Module] = []
        c = width
        for i in range(n_stages):
            c_out = width * 2**i
            for k in range(blocks):
                layers.append(ResidualBlock(c, c_out, 2 if (i > 0 and k == 0) else 1, norm))
                c = c_out
        self.stages = nn.Sequential(*layers)
        self.fc = nn.Linear(c, feat_dim)
        self.min_px = 2 ** (n_stages - 1) * (2 if norm == "instance" else 1)  # instance norm needs > 1 pixel

    def forward(self, rgb: Tensor) -> Tensor:
        """``(B, 3, H, W)`` float ``[0, 1]`` -> ``v (B, feat_dim)``."""
        if rgb.dim() != 4 or rgb.shape[1] != 3 or min(rgb.shape[-2:]) < self.min_px:
            raise ValueError(
                f"ImageEncoder: rgb must be (B, 3, H, W) with H, W >= {self.min_px}, got {tuple(rgb.shape)}"
            )
        y = self.stages(self.stem(rgb - 0.5))
        return self.fc(y.mean(dim=(2, 3)))


class HandFlowNet(nn.Module):
    """Image encoder + pose head (module docstring).

    Args:
        encoder: maps ``(B, 3, H, W)`` ``[0, 1]`` images to ``v (B, feat_dim)``.
        head: a conditional distribution over ψ with ``sample(cond, n)`` and ``mode(cond)`` (and, for the flow,
            ``log_prob``, ``forward``, ``inverse``).
    """

    def __init__(self, encoder: nn.Module, head: Any) -> None:
        super().__init__()
        self.encoder = encoder
        self.head = head

    def forward(self, rgb: Tensor) -> Tensor:
        """The condition ``v (B, feat_dim)`` of the images."""
        return self.encoder(rgb)

    def mode(self, rgb: Tensor) -> Tensor:
        """``(B, 218)`` the mode ψ of each image (``f_v(0)`` for the flow)."""
        return self.head.mode(self.encoder(rgb))

    def sample(self, rgb: Tensor, n: int) -> Tensor:
        """``(B, n, 218)`` samples of ψ for each image."""
        return self.head.sample(self.encoder(rgb), n)
