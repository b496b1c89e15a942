"""Training batches of the chapter-5 network: mixing of the training sets and on-the-fly augmentation (5.4.2, A.4).

:class:`TrainBatches` is an infinite stream of random batches drawn from named
:class:`~hands.papers.rgb2hands.frames.TwoHandFrames` sets with mixing weights (``{"train_synthetic": 1.0,
"train_reallike": 1.0}``). Each frame of a batch picks its set with probability proportional to the set's weight,
then a frame of that set uniformly; a set with weight 0, or absent from the dict of sets, is never drawn (this is
how the data-ablation rows "w.o. real-like" / "w.o. synthetic" train). Batch ``i`` is a pure function of
``(seed, i)`` (:meth:`TrainBatches.batch`).

Augmentation (A.4 in spirit; the ranges are ours, :data:`DEFAULT_AUGMENTATION`), per frame:

* **horizontal flip** with probability ``flip``: the image, and every label map, mirror left-right
  (``u' = W - 1 - u``, pixel centres at integer coordinates). A mirrored left hand looks like a right hand (the
  left model is the mirrored right one), so the labels swap sides: segmentation classes 1 <-> 2, the keypoints of
  the two hands swap (``keypoints2d[:, [1, 0]]`` with ``x' = W - 1 - x``; the heatmaps, drawn from them, swap
  their channel groups accordingly) and so does ``heat_sigma``. The dense features are defined on the shared
  (right-hand) vertex indexing for both hands, so a pixel keeps its feature value (it only moves); the intra depth
  ``z - z_root`` and the inter distance ``z_root,own - z_root,other`` are per pixel of the pixel's own hand, and
  the mirror changes no depth, so they move with their pixel and keep their value;
* **colour jitter**: per-channel gains ``U(1 - gain, 1 + gain)``, a contrast factor ``U(1 - contrast,
  1 + contrast)`` about the image mean and a brightness offset ``U(-brightness, brightness)``, clipped to
  ``[0, 1]``.

Batch dict (torch tensors, ``B`` frames of ``H x W``):

* ``rgb (B, 3, H, W)`` float32 in ``[0, 1]``; ``seg (B, H, W)`` int64 {0 bg, 1 left, 2 right};
* ``dense (B, 3, H, W)`` float32; ``heat (B, 12, H, W)`` float32 (rendered here,
  :func:`~hands.papers.rgb2hands.network.frame_heatmaps`); ``intra``, ``inter (B, H, W)`` float32 (palm lengths);
* ``mask (B, H, W)`` bool (the frames' ``label_mask``);
* ``keypoints2d (B, 2, 21, 2)`` float32 px, ``heat_sigma (B, 2)`` float32 px (after the flip);
* ``source (B,)`` int64 index into :attr:`TrainBatches.names`, ``index (B,)`` int64 frame in its set,
  ``flipped (B,)`` bool.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
import torch

from hands.papers.rgb2hands.frames import TwoHandFrames
from hands.papers.rgb2hands.network import frame_heatmaps
from hands.render.two_hands import SEG_LEFT, SEG_RIGHT

__all__ = ["DEFAULT_AUGMENTATION", "TrainBatches", "flip_sample", "jitter_colour", "sample_frame"]

#: augmentation ranges (module docstring); ``flip`` is a probability, the others half-widths of uniform ranges
DEFAULT_AUGMENTATION: dict[str, float] = {"flip": 0.5, "gain": 0.15, "contrast": 0.2, "brightness": 0.1}
_SAMPLE_KEYS = ("rgb", "seg", "dense", "intra", "inter", "mask", "keypoints2d", "heat_sigma")


def sample_frame(frames: TwoHandFrames, i: int) -> dict[str, np.ndarray]:
    """Frame ``i`` of ``frames`` as a sample dict (numpy, channels last): ``rgb (H, W, 3)`` float32 in ``[0, 1]``,
    ``seg (H, W)`` int64, ``dense (H, W, 3)``, ``intra``, ``inter (H, W)`` float32, ``mask (H, W)`` bool,
    ``keypoints2d (2, 21, 2)`` float32 px, ``heat_sigma (2,)`` float32 px."""
    return {
        "rgb": frames.rgb[i].astype(np.float32) / 255.0,
        "seg": frames.seg[i].astype(np.int64),
        "dense": frames.dense[i].astype(np.float32),
        "intra": frames.intra[i].astype(np.float32),
        "inter": frames.inter[i].astype(np.float32),
        "mask": frames.label_mask[i].astype(bool),
        "keypoints2d": frames.keypoints2d[i].astype(np.float32),
        "heat_sigma": frames.heat_sigma[i].astype(np.float32),
    }


def flip_sample(sample: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Mirror a sample (:func:`sample_frame`) left-right and swap the hands' labels (module docstring).

    Flipping twice gives the sample back exactly.
    """
    w = sample["seg"].shape[1]
    out = {k: np.ascontiguousarray(sample[k][:, ::-1]) for k in ("rgb", "seg", "dense", "intra", "inter", "mask")}
    seg = out["seg"].copy()
    seg[out["seg"] == SEG_LEFT] = SEG_RIGHT
    seg[out["seg"] == SEG_RIGHT] = SEG_LEFT
    out["seg"] = seg
    kp = sample["keypoints2d"][::-1].copy()  # (2, 21, 2): hands swap
    kp[..., 0] = (w - 1) - kp[..., 0]
    out["keypoints2d"] = kp
    out["heat_sigma"] = sample["heat_sigma"][::-1].copy()
    return out


def jitter_colour(rgb: np.ndarray, rng: np.random.Generator, aug: Mapping[str, float]) -> np.ndarray:
    """Colour / contrast / brightness jitter of one ``(H, W, 3)`` float image in ``[0, 1]`` (module docstring)."""
    gain = rng.uniform(1 - aug["gain"], 1 + aug["gain"], 3).astype(np.float32)
    contrast = np.float32(rng.uniform(1 - aug["contrast"], 1 + aug["contrast"]))
    offset = np.float32(rng.uniform(-aug["brightness"], aug["brightness"]))
    x = rgb * gain
    x = (x - x.mean()) * contrast + x.mean() + offset
    return np.clip(x, 0.0, 1.0).astype(np.float32)


class TrainBatches(torch.utils.data.IterableDataset):
    """An infinite, deterministic stream of augmented training batches (module docstring).

    Args:
        sets: named frame sets (all of one image size, a multiple of 16).
        mix: mixing weight per set name (>= 0); a name of ``sets`` missing from ``mix`` has weight 0. None: 1 each.
        batch_size: frames per batch.
        seed: seed of the stream.
        augment: apply the augmentation (False: the frames as they are).
        augmentation: ranges (keys of :data:`DEFAULT_AUGMENTATION`; missing keys take the defaults).

    Raises:
        ValueError: no set with a positive weight, a negative weight, unequal image sizes, or bad batch size.
    """

    def __init__(
        self,
        sets: Mapping[str, TwoHandFrames],
        mix: Mapping[str, float] | None = None,
        batch_size: int = 8,
        seed: int = 0,
        augment: bool = True,
        augmentation: Mapping[str, float] | None = None,
    ) -> None:
        super().__init__()
        mix = {name: 1.0 for name in sets} if mix is None else dict(mix)
        bad = {k: v for k, v in mix.items() if not float(v) >= 0}
        if bad:
            raise ValueError(f"TrainBatches: mixing weights must be >= 0, got {bad}")
        used = [n for n in sorted(sets) if float(mix.get(n, 0.0)) > 0 and len(sets[n]) > 0]
        if not used:
            raise ValueError(f"TrainBatches: no training set with a positive weight (sets {sorted(sets)}, mix {mix})")
        sizes = {n: sets[n].size for n in used}
        if len(set(sizes.values())) != 1:
            raise ValueError(f"TrainBatches: the training sets have different image sizes: {sizes}")
        if int(batch_size) < 1:
            raise ValueError(f"TrainBatches: batch_size must be >= 1, got {batch_size}")
        self.names = used
        self.sets = [sets[n] for n in used]
        w = np.array([float(mix[n]) for n in used])
        self.probs = w / w.sum()
        self.batch_size = int(batch_size)
        self.seed = int(seed)
        self.augment = bool(augment)
        self.augmentation = {**DEFAULT_AUGMENTATION, **dict(augmentation or {})}
        self.size = sizes[used[0]]

    def batch(self, i: int) -> dict[str, torch.Tensor]:
        """Batch ``i`` of the stream (a pure function of ``(seed, i)``); keys in the module docstring."""
        rng = np.random.default_rng([self.seed, int(i)])
        source = rng.choice(len(self.sets), size=self.batch_size, p=self.probs)
        index = np.array([rng.integers(len(self.sets[s])) for s in source], dtype=np.int64)
        samples, flipped = [], np.zeros(self.batch_size, dtype=bool)
        for b, (s, j) in enumerate(zip(source, index, strict=True)):
            sample = sample_frame(self.sets[s], int(j))
            if self.augment:
                if rng.random() < self.augmentation["flip"]:
                    sample = flip_sample(sample)
                    flipped[b] = True
                sample["rgb"] = jitter_colour(sample["rgb"], rng, self.augmentation)
            samples.append(sample)
        st = {k: np.stack([s[k] for s in samples]) for k in _SAMPLE_KEYS}
        h, w = self.size
        out: dict[str, Any] = {
            "rgb": torch.from_numpy(np.moveaxis(st["rgb"], -1, 1).copy()),
            "seg": torch.from_numpy(st["seg"]),
            "dense": torch.from_numpy(np.moveaxis(st["dense"], -1, 1).copy()),
            "heat": frame_heatmaps(st["keypoints2d"], st["heat_sigma"], h, w),
            "intra": torch.from_numpy(st["intra"]),
            "inter": torch.from_numpy(st["inter"]),
            "mask": torch.from_numpy(st["mask"]),
            "keypoints2d": torch.from_numpy(st["keypoints2d"]),
            "heat_sigma": torch.from_numpy(st["heat_sigma"]),
            "source": torch.from_numpy(source.astype(np.int64)),
            "index": torch.from_numpy(index),
            "flipped": torch.from_numpy(flipped),
        }
        return out

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        """Batches ``0, 1, 2, ...`` forever (each DataLoader worker would repeat the stream: use 0 workers)."""
        i = 0
        while True:
            yield self.batch(i)
            i += 1
