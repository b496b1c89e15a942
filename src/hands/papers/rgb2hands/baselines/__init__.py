"""The comparison methods of thesis 5.6.3 (Table 5.2), re-implemented on the same frames and named for what they are.

* :mod:`.crop` — crop-based single-hand RGB methods: a learned hand detector gives a box per hand, each hand is
  cropped (the left one flipped so it looks like a right hand) and run through a 2-D keypoint heatmap detector
  (``Crop 2-D heatmaps (OpenPose style)``) or a MANO regressor (``Crop MANO regression (Boukhayma et al. style)``);
  a frame is *missed* when either box is not found.
* :mod:`.depthfit` — two-hand model fitting to the depth image (``Depth fit, real-time (Mueller et al. style)``,
  ``Depth fit, offline (Tzionas et al. style)``).

Every method returns a :class:`MethodResult` per frame set, the subset of the fitter's ``FitResult`` that the
evaluation reads.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["MethodResult"]


@dataclass
class MethodResult:
    """What a method gives for ``N`` frames (hands in ``SIDES`` order: 0 = left, 1 = right).

    Attributes:
        keypoints3d: ``(N, 2, 21, 3)`` float64 metres, camera frame; NaN where the method has no 3-D output
            (2-D-only methods) or no estimate (missed frames).
        keypoints2d: ``(N, 2, 21, 2)`` float64 pixels (centres at integer coordinates); NaN on missed frames.
        missed: ``(N,)`` bool, True where the method gives no estimate for the frame.
        runtime_ms: ``(N,)`` float64 measured wall time per frame, milliseconds.
        params: optional extra per-frame arrays (e.g. ``betas``, ``pose``), each with leading dimension ``N``.
    """

    keypoints3d: np.ndarray
    keypoints2d: np.ndarray
    missed: np.ndarray
    runtime_ms: np.ndarray
    params: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = int(np.shape(self.missed)[0]) if np.ndim(self.missed) == 1 else -1
        expected = {
            "keypoints3d": (n, 2, 21, 3),
            "keypoints2d": (n, 2, 21, 2),
            "missed": (n,),
            "runtime_ms": (n,),
        }
        for name, shape in expected.items():
            got = tuple(np.shape(getattr(self, name)))
            if n < 0 or got != shape:
                raise ValueError(f"MethodResult: {name} must have shape {shape} (N from missed), got {got}")

    def __len__(self) -> int:
        return int(self.missed.shape[0])
