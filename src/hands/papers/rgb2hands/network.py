"""The two-stage multi-task network of chapter 5 (thesis 5.4.2, Fig. 5.2) and the ground-truth heatmaps (5.4.1).

**U-Net** (:class:`UNet`, Ronneberger et al., 2015): 4 down-sampling and 4 up-sampling layers, so the bottleneck is
``h/16 x w/16`` (the image side must be a multiple of 16, at least 32 so that instance norm sees > 1 pixel at the
bottleneck). Level ``i`` (0 = full resolution) has ``width * 2**i`` channels. Every layer is
``conv 3x3 -> InstanceNorm2d (affine) -> ReLU`` (instance norm instead of batch norm at every layer, Ulyanov et
al., 2016); only the final ``1x1`` output convolution has no norm (a regression output cannot be normalised).

* encoder level 0: two conv layers at ``h x w``; down layer ``i = 1..4``: a stride-2 conv (``h/2^i``) + one conv;
* decoder up layer ``i = 4..1``: nearest-neighbour x2 up-sampling, conv, concatenation with the encoder features
  of the same resolution (skip connection), conv;
* head: ``1x1`` conv to the output channels with zero weights, so that a fresh network predicts its biases for
  every image: 0 for the heatmaps and the depths, 0.5 (the centre of the feature range) for the dense features,
  and the segmentation prior :data:`SEG_PRIOR` (7 % hand pixels, as in the rendered frames at the default camera)
  for the segmentation logits. A zero-initialised segmentation bias (uniform probabilities) costs several hundred
  Adam steps at lr 1e-3 just to learn the class frequencies, which matters for the short CPU budgets here. The
  loss weights are set against these initial predictions (:mod:`hands.papers.rgb2hands.module`).

**Two stages** (:class:`RGB2HandsNet`, 5.4.1): stage 1 is a segmentation U-Net on the RGB image giving 3 logits
per pixel in class order {0 background, 1 left, 2 right} (= :data:`hands.render.two_hands.SEG_*`, as
``TwoHandFrames.seg``). Stage 2 sees the RGB image concatenated with the stage-1 softmax probabilities (6
channels; the probabilities keep their gradient, so the whole network trains end to end) and has three U-Nets:
dense matching (3 channels, the features of :func:`hands.render.two_hands.dense_features`), keypoint heatmaps
(12 channels: left :data:`~hands.papers.rgb2hands.frames.FIT_KP` then right ``FIT_KP``) and a shared depth head
(2 channels: intra-hand relative depth and inter-hand distance, both divided by the palm length). The RGB input
is ``[0, 1]`` and is centred to ``[-0.5, 0.5]`` inside the network.

**Heatmaps** (:func:`render_heatmaps`): ``H_j(u, v) = exp(-((u - x_j)^2 + (v - y_j)^2) / (2 sigma_h^2))`` with
``sigma_h`` the hand's ``heat_sigma`` (``0.07 x`` the longer edge of its tight box, 5.4.1), i.e. a Gaussian of
value 1 at the keypoint (so the peak pixel is 1 when the keypoint lies on a pixel centre, slightly less between
centres); drawn for every keypoint, occluded or not, and also when it lies outside the image (then only its tail
is visible). Pixel centres at integer coordinates. :func:`frame_heatmaps` (what the losses and
:meth:`~hands.papers.rgb2hands.module.NetOutput.from_frames` use) clamps ``sigma_h`` to at least
:data:`MIN_HEAT_SIGMA_PX`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from hands.papers.rgb2hands.frames import FIT_KP, N_HEATMAPS

__all__ = ["MIN_HEAT_SIGMA_PX", "N_DOWN", "SEG_PRIOR", "RGB2HandsNet", "UNet", "frame_heatmaps", "render_heatmaps"]

N_DOWN = 4  # down-sampling layers per U-Net (bottleneck h/16 x w/16)
N_SEG = 3
N_DENSE = 3
N_DEPTH = 2
SEG_PRIOR = (0.93, 0.035, 0.035)  # initial class probabilities {bg, left, right}
DENSE_INIT = 0.5  # initial dense feature prediction
MIN_HEAT_SIGMA_PX = 0.5  # frame_heatmaps clamps heat_sigma to this (a < 7 px hand box gives a sub-pixel Gaussian)


def _layer(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    """``conv 3x3 (stride) -> InstanceNorm2d(affine) -> ReLU``."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False),
        nn.InstanceNorm2d(c_out, affine=True),
        nn.ReLU(inplace=True),
    )


class UNet(nn.Module):
    """A U-Net with 4 down / 4 up layers, skip connections and instance norm at every layer (module docstring).

    Args:
        c_in: input channels.
        c_out: output channels (of the final ``1x1`` conv, no norm, no activation).
        width: channels at full resolution; level ``i`` has ``width * 2**i``.
    """

    def __init__(self, c_in: int, c_out: int, width: int = 8) -> None:
        super().__init__()
        if width < 1:
            raise ValueError(f"UNet: width must be >= 1, got {width}")
        ch = [width * 2**i for i in range(N_DOWN + 1)]
        self.inc = nn.Sequential(_layer(c_in, ch[0]), _layer(ch[0], ch[0]))
        self.down = nn.ModuleList(
            nn.Sequential(_layer(ch[i - 1], ch[i], stride=2), _layer(ch[i], ch[i])) for i in range(1, N_DOWN + 1)
        )
        self.up = nn.ModuleList(_layer(ch[i], ch[i - 1]) for i in range(N_DOWN, 0, -1))
        self.fuse = nn.ModuleList(_layer(2 * ch[i - 1], ch[i - 1]) for i in range(N_DOWN, 0, -1))
        self.head = nn.Conv2d(ch[0], c_out, 1)
        nn.init.zeros_(self.head.weight)  # a fresh U-Net predicts its bias (set by RGB2HandsNet)
        nn.init.zeros_(self.head.bias)

    def forward(self, x: Tensor, return_bottleneck: bool = False) -> Tensor | tuple[Tensor, Tensor]:
        """``(B, c_in, H, W) -> (B, c_out, H, W)``; ``H, W`` multiples of 16, at least 32.

        With ``return_bottleneck`` also the ``(B, 16 width, H/16, W/16)`` bottleneck features.
        """
        h, w = x.shape[-2:]
        if x.dim() != 4 or h % 16 or w % 16 or min(h, w) < 32:
            raise ValueError(
                f"UNet: input must be (B, C, H, W) with H, W multiples of 16 and >= 32, got {tuple(x.shape)}"
            )
        skips = [self.inc(x)]
        for down in self.down:
            skips.append(down(skips[-1]))
        y = skips.pop()
        bottleneck = y
        for up, fuse in zip(self.up, self.fuse, strict=True):
            y = up(nn.functional.interpolate(y, scale_factor=2.0, mode="nearest"))
            y = fuse(torch.cat([y, skips.pop()], dim=1))
        out = self.head(y)
        return (out, bottleneck) if return_bottleneck else out


class RGB2HandsNet(nn.Module):
    """Stage 1 segmentation U-Net + stage 2 dense / heatmap / depth U-Nets (module docstring).

    Args:
        width: base width of every U-Net (channels at full resolution).
        coords: append two coordinate channels (``x``, ``y`` of the pixel centre, ``-1`` at the left / top edge
            to ``+1`` at the right / bottom, CoordConv, Liu et al. 2018) to the input of both stages, so that the
            network can use where in the frame a hand is (the camera faces the person: the left hand is usually
            on the image's right) besides what it looks like; False: a translation-equivariant network.
    """

    def __init__(self, width: int = 8, coords: bool = False) -> None:
        super().__init__()
        self.width = int(width)
        self.coords = bool(coords)
        c = 3 + 2 * self.coords
        self.seg = UNet(c, N_SEG, width)
        self.dense = UNet(c + N_SEG, N_DENSE, width)
        self.heat = UNet(c + N_SEG, N_HEATMAPS, width)
        self.depth = UNet(c + N_SEG, N_DEPTH, width)
        with torch.no_grad():
            self.seg.head.bias.copy_(torch.log(torch.tensor(SEG_PRIOR)))
            self.dense.head.bias.fill_(DENSE_INIT)

    def forward(self, rgb: Tensor) -> dict[str, Tensor]:
        """Predict every output of 5.4.1.

        Args:
            rgb: ``(B, 3, H, W)`` float in ``[0, 1]``; ``H, W`` multiples of 16, at least 32.

        Returns:
            dict of float tensors: ``seg_logits (B, 3, H, W)`` (classes {bg, left, right}),
            ``seg_prob (B, 3, H, W)`` (their softmax), ``dense (B, 3, H, W)``, ``heat (B, 12, H, W)``,
            ``intra (B, H, W)`` and ``inter (B, H, W)`` (both in palm lengths).
        """
        if rgb.dim() != 4 or rgb.shape[1] != 3:
            raise ValueError(f"RGB2HandsNet: rgb must be (B, 3, H, W), got {tuple(rgb.shape)}")
        x = rgb - 0.5
        if self.coords:
            b, _, h, w = rgb.shape
            ys = torch.linspace(-1.0, 1.0, h, dtype=rgb.dtype, device=rgb.device).view(1, 1, h, 1).expand(b, 1, h, w)
            xs = torch.linspace(-1.0, 1.0, w, dtype=rgb.dtype, device=rgb.device).view(1, 1, 1, w).expand(b, 1, h, w)
            x = torch.cat([x, xs, ys], dim=1)
        logits = self.seg(x)
        prob = torch.softmax(logits, dim=1)
        x2 = torch.cat([x, prob], dim=1)  # stage 2 input: RGB + stage-1 masks (with gradient: end to end)
        depth = self.depth(x2)
        return {
            "seg_logits": logits,
            "seg_prob": prob,
            "dense": self.dense(x2),
            "heat": self.heat(x2),
            "intra": depth[:, 0],
            "inter": depth[:, 1],
        }


def render_heatmaps(keypoints2d: Tensor, heat_sigma: Tensor, height: int, width: int) -> Tensor:
    """Ground-truth keypoint heatmaps (5.4.1, module docstring): Gaussians of value 1 at the keypoints.

    Args:
        keypoints2d: ``(B, 2, 21, 2)`` keypoint pixels ``(x, y)`` (all 21; the :data:`FIT_KP` ones are drawn), or
            ``(B, 2, 6, 2)`` already restricted to ``FIT_KP``. Pixel centres at integer coordinates.
        heat_sigma: ``(B, 2)`` Gaussian radius per hand, pixels (> 0).
        height, width: image size, pixels.

    Returns:
        ``(B, 12, height, width)`` float32 in ``[0, 1]``: left ``FIT_KP`` then right ``FIT_KP``.

    Example:
        >>> kp = torch.zeros(1, 2, 6, 2); kp[0, 1, 2] = torch.tensor([5.0, 3.0])
        >>> h = render_heatmaps(kp, torch.ones(1, 2), 8, 10)
        >>> h.shape, float(h[0, 8, 3, 5]), float(h[0, 8].max())
        (torch.Size([1, 12, 8, 10]), 1.0, 1.0)
    """
    kp = torch.as_tensor(keypoints2d, dtype=torch.float32)
    sigma = torch.as_tensor(heat_sigma, dtype=torch.float32, device=kp.device)
    if kp.dim() != 4 or kp.shape[1] != 2 or kp.shape[-1] != 2 or kp.shape[2] not in (21, len(FIT_KP)):
        raise ValueError(f"render_heatmaps: keypoints2d must be (B, 2, 21 or 6, 2), got {tuple(kp.shape)}")
    if sigma.shape != kp.shape[:2]:
        raise ValueError(f"render_heatmaps: heat_sigma must be {tuple(kp.shape[:2])}, got {tuple(sigma.shape)}")
    if not bool((sigma > 0).all()):
        raise ValueError("render_heatmaps: heat_sigma must be > 0")
    if kp.shape[2] == 21:
        kp = kp[:, :, list(FIT_KP)]
    b = kp.shape[0]
    kp = kp.reshape(b, N_HEATMAPS, 2)
    s = sigma.repeat_interleave(len(FIT_KP), dim=1)  # (B, 12)
    u = torch.arange(width, dtype=torch.float32, device=kp.device)
    v = torch.arange(height, dtype=torch.float32, device=kp.device)
    gu = torch.exp(-((u - kp[..., 0:1]) ** 2) / (2 * s[..., None] ** 2))  # (B, 12, W)
    gv = torch.exp(-((v - kp[..., 1:2]) ** 2) / (2 * s[..., None] ** 2))  # (B, 12, H)
    return gv[..., :, None] * gu[..., None, :]


def frame_heatmaps(keypoints2d: Any, heat_sigma: Any, height: int, width: int) -> Tensor:
    """The ground-truth heatmaps of frames (:class:`~hands.papers.rgb2hands.frames.TwoHandFrames` fields):
    :func:`render_heatmaps` with ``heat_sigma`` clamped to at least :data:`MIN_HEAT_SIGMA_PX`.

    Args:
        keypoints2d: ``(B, 2, 21, 2)`` pixels (numpy or torch).
        heat_sigma: ``(B, 2)`` pixels.
        height, width: image size, pixels.

    Returns:
        ``(B, 12, height, width)`` float32 tensor.
    """
    kp = torch.as_tensor(np.asarray(keypoints2d, dtype=np.float32))
    sigma = torch.as_tensor(np.asarray(heat_sigma, dtype=np.float32)).clamp_min(MIN_HEAT_SIGMA_PX)
    return render_heatmaps(kp, sigma, height, width)
