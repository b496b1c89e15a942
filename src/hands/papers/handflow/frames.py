"""The chapter-6 data contract: multi-view RGB crops of two interacting hands with ground truth and annotations.

Every source (the synthetic InterHand-like generator, an InterHand2.6M-format folder given with ``--data``) yields
a :class:`HandFlowFrames`; MultiHands (:mod:`hands.papers.handflow.multihands`) adds a :class:`Annotations`; the
network, the losses and the evaluation read only these.

Conventions (the one home for chapter 6):

* **Hand axis ``(right, left)``** — :data:`HANDS`, index 0 = right, 1 = left — as the thesis's
  ``ψ_both = [ψ_right, ψ_left]`` (6.2.1), InterHand2.6M (right joints 0-20, left 21-41) and
  :mod:`hands.metrics.pose` (``RIGHT`` = 0). NOTE: :mod:`hands.models.two_hands` and chapter 5 use the opposite
  ``SIDES = (left, right)``; convert with ``[:, ::-1]`` on the hand axis where they meet.
* Joints in the project's 21-keypoint order (:mod:`hands.models.keypoints`, wrist = 0); InterHand2.6M's 42-joint
  order is converted only where its files are read or written.
* Every view is its own OpenCV camera frame (x right, y down, z forward, metres); ``K`` maps that frame to the
  crop's pixels (centres at integer coordinates). ``world_from_camera`` gives each view's pose in the frame's
  common world frame, for combining views (view selection, stereo pairs).
* MANO-format parameters per hand: ``betas (10,)``, ``global_orient (3,)`` and ``pose (45,)`` axis-angle radians
  (articulation in the hand model's "flat hand mean" convention, :class:`hands.models.hand_model.HandModel`),
  ``transl (3,)`` metres; the left hand is the mirrored built-in hand (:class:`hands.models.two_hands.TwoHandModel`
  ``.left``), its parameters are in its own model's convention. Posing ``TwoHandModel`` with them (hand axis
  flipped to ``SIDES``) reproduces ``joints3d`` in the view's camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = ["HANDS", "RIGHT", "LEFT", "Annotations", "HandFlowFrames"]

HANDS = ("right", "left")
RIGHT, LEFT = 0, 1


@dataclass
class HandFlowFrames:
    """``N`` image crops (views of ``F <= N`` two-hand frames) with their ground truth. Shapes below.

    Attributes:
        rgb: ``(N, H, W, 3)`` uint8 crops (square, ``H = W``).
        K: ``(N, 3, 3)`` float32 intrinsics of each crop (pixels).
        world_from_camera: ``(N, 4, 4)`` float32 rigid transform of each view's camera into the world frame.
        betas: ``(N, 2, 10)`` float32; global_orient, ``(N, 2, 3)``; pose, ``(N, 2, 45)``; transl, ``(N, 2, 3)``.
        joints3d: ``(N, 2, 21, 3)`` float32 metres, camera frame of the view.
        joints2d: ``(N, 2, 21, 2)`` float32 pixels of the crop.
        visible: ``(N, 2, 21)`` bool — the joint is seen in this view (see the generator's docstring for the test).
        valid: ``(N, 2, 21)`` bool — the joint is annotated (all True for synthetic data).
        depth: ``(N, H, W)`` float32 rendered depth of both hands (metres, 0 = background).
        seg: ``(N, H, W)`` uint8 {0 background, 1 right, 2 left} (this chapter's hand order + 1).
        frame: ``(N,)`` int64 index of the two-hand frame a view shows (views of one frame share it).
        view: ``(N,)`` int64 camera index within the frame.
        sequence: ``(N,)`` int64 sequence index.
        meta: free-form provenance (source, generator version, camera count, ...), not arrays.
    """

    rgb: np.ndarray
    K: np.ndarray
    world_from_camera: np.ndarray
    betas: np.ndarray
    global_orient: np.ndarray
    pose: np.ndarray
    transl: np.ndarray
    joints3d: np.ndarray
    joints2d: np.ndarray
    visible: np.ndarray
    valid: np.ndarray
    depth: np.ndarray
    seg: np.ndarray
    frame: np.ndarray
    view: np.ndarray
    sequence: np.ndarray
    meta: dict

    def __post_init__(self) -> None:
        n = len(self.rgb)
        if self.rgb.ndim != 4 or self.rgb.shape[3] != 3 or self.rgb.shape[1] != self.rgb.shape[2]:
            raise ValueError(f"HandFlowFrames: rgb must be (N, H, H, 3), got {self.rgb.shape}")
        h = self.rgb.shape[1]
        expected = {
            "K": (n, 3, 3),
            "world_from_camera": (n, 4, 4),
            "betas": (n, 2, 10),
            "global_orient": (n, 2, 3),
            "pose": (n, 2, 45),
            "transl": (n, 2, 3),
            "joints3d": (n, 2, 21, 3),
            "joints2d": (n, 2, 21, 2),
            "visible": (n, 2, 21),
            "valid": (n, 2, 21),
            "depth": (n, h, h),
            "seg": (n, h, h),
            "frame": (n,),
            "view": (n,),
            "sequence": (n,),
        }
        for name, shape in expected.items():
            got = getattr(self, name).shape
            if got != shape:
                raise ValueError(f"HandFlowFrames: {name} must be {shape}, got {got}")

    def __len__(self) -> int:
        return len(self.rgb)

    @staticmethod
    def zeros(n: int, px: int, n_betas: int = 10) -> dict[str, np.ndarray]:
        """Zero-filled arrays of every field for ``n`` crops of ``px`` pixels (``valid`` all False), to fill in
        and pass as ``HandFlowFrames(**arrays, meta=...)``."""
        return {
            "rgb": np.zeros((n, px, px, 3), np.uint8),
            "K": np.zeros((n, 3, 3), np.float32),
            "world_from_camera": np.zeros((n, 4, 4), np.float32),
            "betas": np.zeros((n, 2, n_betas), np.float32),
            "global_orient": np.zeros((n, 2, 3), np.float32),
            "pose": np.zeros((n, 2, 45), np.float32),
            "transl": np.zeros((n, 2, 3), np.float32),
            "joints3d": np.zeros((n, 2, 21, 3), np.float32),
            "joints2d": np.zeros((n, 2, 21, 2), np.float32),
            "visible": np.zeros((n, 2, 21), bool),
            "valid": np.zeros((n, 2, 21), bool),
            "depth": np.zeros((n, px, px), np.float32),
            "seg": np.zeros((n, px, px), np.uint8),
            "frame": np.zeros(n, np.int64),
            "view": np.zeros(n, np.int64),
            "sequence": np.zeros(n, np.int64),
        }

    @property
    def image_px(self) -> int:
        return int(self.rgb.shape[1])

    def subset(self, index) -> HandFlowFrames:
        """The crops ``index`` (an index array or a boolean mask), ``meta`` shared."""
        index = np.asarray(index)
        return HandFlowFrames(
            **{f.name: getattr(self, f.name)[index] for f in fields(self) if f.name != "meta"}, meta=dict(self.meta)
        )


@dataclass
class Annotations:
    """MultiHands: ``A`` plausible annotations of each of ``N`` crops (annotation 0 = the ground truth).

    Attributes:
        betas: ``(N, A, 2, 10)`` float32; global_orient ``(N, A, 2, 3)``; pose ``(N, A, 2, 45)``; transl
            ``(N, A, 2, 3)`` — in each crop's camera frame, conventions of the module docstring.
        joints3d: ``(N, A, 2, 21, 3)`` float32 metres.
        accepted: ``(N, A)`` bool — False where fewer than ``A`` plausible annotations were found (those slots
            repeat annotation 0 and must be left out of every mean).
        meta: provenance and the generator's counters (proposals, accepted, acceptance rate, seconds).
    """

    betas: np.ndarray
    global_orient: np.ndarray
    pose: np.ndarray
    transl: np.ndarray
    joints3d: np.ndarray
    accepted: np.ndarray
    meta: dict

    def __post_init__(self) -> None:
        n, a = self.accepted.shape
        expected = {
            "betas": (n, a, 2, 10),
            "global_orient": (n, a, 2, 3),
            "pose": (n, a, 2, 45),
            "transl": (n, a, 2, 3),
            "joints3d": (n, a, 2, 21, 3),
        }
        for name, shape in expected.items():
            got = getattr(self, name).shape
            if got != shape:
                raise ValueError(f"Annotations: {name} must be {shape}, got {got}")

    def __len__(self) -> int:
        return len(self.accepted)

    def subset(self, index) -> Annotations:
        index = np.asarray(index)
        return Annotations(
            **{f.name: getattr(self, f.name)[index] for f in fields(self) if f.name != "meta"}, meta=dict(self.meta)
        )
