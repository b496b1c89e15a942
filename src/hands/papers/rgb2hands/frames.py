"""The chapter-5 data contract: RGB frames of two hands with their ground truth, and the keypoint sets.

Every generator (synthetic, real-like, the user's ``--data`` folder) yields a :class:`TwoHandFrames`; the network,
the fitter, the baselines and the evaluation read only this. Hands are in
:data:`hands.models.two_hands.SIDES` order (index 0 = left, 1 = right) along axis 1; segmentation classes are
:data:`hands.render.two_hands.SEG_BG` = 0, ``SEG_LEFT`` = 1, ``SEG_RIGHT`` = 2. Metres in the OpenCV camera frame,
pixels with centres at integer coordinates (:mod:`hands.models.camera`).

Keypoint sets (indices into the project's 21-keypoint order, :mod:`hands.models.keypoints`):

* :data:`FIT_KP` — the 6 keypoints per hand of the 2-D keypoint term and the heatmaps (wrist + 5 fingertips,
  5.3.3 "2D keypoints"); the 12 heatmap channels are left ``FIT_KP`` then right ``FIT_KP``.
* :data:`INTERIOR_14` — the 14 "interior" joints per hand that the TZIONAS and RGB2HANDS annotations give
  (5.6.1): the 15 joints between wrist and fingertips minus the thumb's first (CMC) joint, whose position
  annotators cannot see. The thesis does not list them; this choice is documented here, the one home.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from hands.models.keypoints import TIP_KP21

__all__ = ["FIT_KP", "INTERIOR_14", "N_HEATMAPS", "TwoHandFrames"]

FIT_KP = (0, *TIP_KP21)  # wrist + thumb/index/middle/ring/pinky tips
N_HEATMAPS = 2 * len(FIT_KP)
INTERIOR_14 = (2, 3, 5, 6, 7, 9, 10, 11, 13, 14, 15, 17, 18, 19)


@dataclass
class TwoHandFrames:
    """``N`` frames (of one or several sequences) with everything the chapter needs. Shapes below.

    Attributes:
        rgb: ``(N, H, W, 3)`` uint8 images.
        seg: ``(N, H, W)`` uint8 segmentation {0 background, 1 left, 2 right}.
        dense: ``(N, H, W, 3)`` float32 dense matching features (:func:`hands.render.two_hands.dense_features`),
            0 on background.
        intra: ``(N, H, W)`` float32 intra-hand relative depth ``(z - z_root) / palm length`` of the pixel's hand,
            0 on background (Eq. 5.7, 5.4.1; dimensionless).
        inter: ``(N, H, W)`` float32 inter-hand distance ``(z_root,own - z_root,other) / palm length of the
            pixel's hand`` on hand pixels (a constant 0 when only one hand is in view), 0 on background.
        label_mask: ``(N, H, W)`` bool, True where the dense / depth labels can be trusted (False in the holes of
            the real-like data's depth->colour transfer, A.3); the losses skip False pixels.
        depth: ``(N, H, W)`` float32 depth image, metres, 0 = no measurement (for the depth baselines).
        K: ``(N, 3, 3)`` float64 intrinsics, pixels.
        keypoints3d: ``(N, 2, 21, 3)`` float64 true keypoints, metres, camera frame.
        keypoints2d: ``(N, 2, 21, 2)`` float64 their projections, pixels.
        occluded: ``(N, 2, 21)`` bool, keypoint hidden (by the other hand or itself) in the image.
        heat_sigma: ``(N, 2)`` float32 heatmap Gaussian radius per hand, pixels: ``0.07 x`` the longer edge of the
            hand's tight 2-D box (5.4.1).
        betas: ``(N, 2, K)`` float64 true shape coefficients.
        pose: ``(N, 2, 45)`` float64 true articulation, axis-angle, each hand in its own model's axes.
        global_orient: ``(N, 2, 3)`` float64 true root rotation, axis-angle.
        transl: ``(N, 2, 3)`` float64 true model translation, metres.
        palm: ``(N, 2)`` float64 true palm length (wrist -> middle MCP), metres.
        sequence: ``(N,)`` int64 sequence id (frames of one sequence are consecutive, in time order).
        frame: ``(N,)`` int64 frame index inside its sequence.
        annotated: ``(N,)`` bool, the frames the evaluation scores (every 5th frame, as the datasets of 5.6.1).
    """

    rgb: np.ndarray
    seg: np.ndarray
    dense: np.ndarray
    intra: np.ndarray
    inter: np.ndarray
    label_mask: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    keypoints3d: np.ndarray
    keypoints2d: np.ndarray
    occluded: np.ndarray
    heat_sigma: np.ndarray
    betas: np.ndarray
    pose: np.ndarray
    global_orient: np.ndarray
    transl: np.ndarray
    palm: np.ndarray
    sequence: np.ndarray
    frame: np.ndarray
    annotated: np.ndarray

    def __len__(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def nbytes(self) -> int:
        """Total size of the arrays, bytes (the in-memory data cache bounds its size by it)."""
        return sum(int(getattr(self, f.name).nbytes) for f in fields(self))

    @property
    def size(self) -> tuple[int, int]:
        """``(H, W)`` in pixels."""
        return int(self.rgb.shape[1]), int(self.rgb.shape[2])

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``{field: array}`` for :func:`hands.data.cache.cached`; inverse :meth:`from_arrays`."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> TwoHandFrames:
        return cls(**{f.name: np.asarray(arrays[f.name]) for f in fields(cls)})

    def subset(self, index: np.ndarray) -> TwoHandFrames:
        """The frames at ``index`` (int indices or a bool mask), every field sliced along axis 0."""
        return TwoHandFrames(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def sequences(self) -> list[np.ndarray]:
        """Frame indices of each sequence, in time order."""
        return [np.flatnonzero(self.sequence == s) for s in np.unique(self.sequence)]

    @staticmethod
    def concatenate(parts: list[TwoHandFrames]) -> TwoHandFrames:
        """Stack frame sets (sequence ids are kept: give the parts distinct ids)."""
        return TwoHandFrames(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(parts[0])})
