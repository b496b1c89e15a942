"""The container of chapter-4 depth frames (:class:`DepthSet`), its cache format and helpers.

Conventions (read these before using the arrays):

* **Pixels**: integer pixel centres everywhere (:mod:`hands.models.camera`, :mod:`hands.render`,
  :mod:`hands.data.depth`, :mod:`hands.data.quadtree`): pixel ``(row r, column c)`` covers
  ``[c - 0.5, c + 0.5) x [r - 0.5, r + 0.5)``, so ``hands.models.camera.project(X, K)`` rounded is the pixel a
  point falls on and ``depth_to_points(depth_mm / 1000, K)`` is the frame's point cloud (:func:`point_clouds`).
* **Depth** is held as ``depth_dmm``, uint16 tenths of a millimetre (the generators work on that grid), 2 bytes a
  pixel instead of 8 for the two float32 images; :meth:`DepthSet.depth_mm_at` / :meth:`DepthSet.depth_at` give
  float32 millimetres / normalised depth of the frames a batch needs. ``depth_mm`` is zero outside the cube
  (exactly the pixels where the normalised depth is 1).
* Labels: ``keypoints`` are the **labels** (what a method is trained on), ``keypoints_true`` the joints of the
  rendered mesh. ``label3d[i, j]``: a 3-D label; ``label2d[i, j]``: a 2-D-only label, whose ray (unit vector from
  the camera centre through the annotated pixel, the ``J_bar`` of Eq. 4.10) is ``rays[i, j]`` and whose
  ``keypoints[i, j]`` is only a placeholder on that ray at the cube-centre depth. Unlabelled keypoints have
  both flags False and the cube centre as placeholder. ``rays`` holds the unit ray of every keypoint's label
  (unlabelled: the ray through the cube centre).
* Subjects: 0 = the NYU(-like) training subject, 1 and 2 = the two test subjects, 3.. = HANDID subjects,
  100.. = HIM subjects.
* ``bone_lengths`` are those of ``keypoints_true`` (metres, bone ``k`` ends at keypoint ``k + 1``).

The arrays of a set are read-only: sets are shared between the rows of one invocation
(:data:`hands.data.cache.MEMORY`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from hands.data.cache import cached
from hands.data.depth import CUBE_MM, normalize_depth

__all__ = ["ARRAYS", "DEPTH_STEP_MM", "SOURCES", "DepthSet", "cached_depthset", "concat", "mdpc_of", "point_clouds",
           "quantize_dmm"]  # fmt: skip

SOURCES = ("nyu", "handid", "him")  # index = the batch's ``source`` id
DEPTH_STEP_MM = 0.1  # depth is stored (and generated) on this grid: uint16 tenths of a millimetre
ARRAYS = ("depth_dmm", "K", "centre", "keypoints", "keypoints_true", "label3d", "label2d", "rays", "subject",
          "bone_lengths", "betas", "theta")  # fmt: skip


def quantize_dmm(depth_mm: np.ndarray) -> np.ndarray:
    """Depth in millimetres to the stored uint16 tenths of a millimetre (``0`` = no reading).

    Args:
        depth_mm: ``(..., H, W)`` millimetres in ``[0, 6553.5]`` (NaN = no reading).

    Returns:
        ``(..., H, W)`` uint16.

    Raises:
        ValueError: a depth outside the storable range.
    """
    dmm = np.rint(np.nan_to_num(np.asarray(depth_mm, dtype=np.float64)) / DEPTH_STEP_MM)
    if dmm.size and (dmm.min() < 0 or dmm.max() > np.iinfo(np.uint16).max):
        raise ValueError("depth_mm outside the storable range [0, 6553.5] mm")
    return dmm.astype(np.uint16)


@dataclass
class DepthSet:
    """``N`` pre-processed depth frames with labels (numpy arrays; see the module docstring for conventions).

    Attributes:
        depth_dmm: ``(N, 128, 128)`` uint16 depth, tenths of a millimetre, ``0`` = background / outside the cube.
        K: ``(N, 3, 3)`` float64 crop intrinsics, pixels (pixel centres at integer coordinates).
        centre: ``(N, 3)`` float64 cube centre (normalised depth 0), camera frame, metres.
        keypoints: ``(N, 21, 3)`` float64 labels, metres (HIM-like: biased).
        keypoints_true: ``(N, 21, 3)`` float64 true keypoints, metres.
        label3d: ``(N, 21)`` bool, 3-D label available.
        label2d: ``(N, 21)`` bool, only a 2-D label (the ray ``rays``) available.
        rays: ``(N, 21, 3)`` float64 unit viewing rays of the labels.
        subject: ``(N,)`` int64 subject id.
        bone_lengths: ``(N, 20)`` float64 true bone lengths, metres.
        betas: ``(N, 10)`` float64 shape parameters of the rendered hand (NaN for real data).
        theta: ``(N, 26)`` float64 true pose of the chapter-4 skeleton (Euler XYZ rotation, wrist position in
            metres in the camera frame, 20 articulation angles; with ``bone_lengths`` its forward kinematics
            reproduce ``keypoints_true`` to < 1 mm; NaN for real data). Used by the single-frame tracker.
        source: ``"nyu"``, ``"handid"`` or ``"him"``.
        fingerprint: hash of everything the data depends on.
    """

    depth_dmm: np.ndarray
    K: np.ndarray
    centre: np.ndarray
    keypoints: np.ndarray
    keypoints_true: np.ndarray
    label3d: np.ndarray
    label2d: np.ndarray
    rays: np.ndarray
    subject: np.ndarray
    bone_lengths: np.ndarray
    betas: np.ndarray
    theta: np.ndarray
    source: str
    fingerprint: str

    def __post_init__(self) -> None:
        for name in ARRAYS:
            a = getattr(self, name)
            if isinstance(a, np.ndarray) and a.flags.writeable:
                a = a.copy() if a.base is not None else a  # never freeze a caller's view of another array
                a.flags.writeable = False
                setattr(self, name, a)

    def __len__(self) -> int:
        return int(self.depth_dmm.shape[0])

    @property
    def nbytes(self) -> int:
        """Memory held by the arrays, bytes."""
        return int(sum(getattr(self, name).nbytes for name in ARRAYS))

    def depth_mm_at(self, index: Any) -> np.ndarray:
        """Depth of the frames ``index`` (int, slice or int array), float32 millimetres, ``0`` = background."""
        return (self.depth_dmm[index].astype(np.float64) * DEPTH_STEP_MM).astype(np.float32)

    def depth_at(self, index: Any) -> np.ndarray:
        """Normalised depth of the frames ``index`` (Sec. 4.3.2): float32 in ``[-1, 1]``, background ``1``."""
        d = self.depth_mm_at(index)
        z = self.centre[index, 2]
        if d.ndim == 2:
            return normalize_depth(d, float(z) * 1000.0, CUBE_MM)
        return normalize_batch(d, z)

    @property
    def depth_mm(self) -> np.ndarray:
        """``(N, S, S)`` float32 millimetres of every frame (allocates: use :meth:`depth_mm_at` for batches)."""
        return self.depth_mm_at(slice(None))

    @property
    def depth(self) -> np.ndarray:
        """``(N, S, S)`` float32 normalised depth of every frame (allocates: use :meth:`depth_at` for batches)."""
        return self.depth_at(slice(None))

    def subset(self, index: Any) -> DepthSet:
        """The frames ``index`` (slice, int array or bool mask) as a new :class:`DepthSet` (same fingerprint + tag)."""
        arrays = {name: getattr(self, name)[index] for name in ARRAYS}
        return DepthSet(**arrays, source=self.source, fingerprint=self.fingerprint + "[subset]")

    def check(self) -> None:
        """Raise ValueError if the arrays are inconsistent (shapes, dtypes)."""
        n = len(self)
        s = self.depth_dmm.shape[1:]
        expected = {
            "depth_dmm": (n, *s), "K": (n, 3, 3), "centre": (n, 3), "keypoints": (n, 21, 3),
            "keypoints_true": (n, 21, 3), "label3d": (n, 21), "label2d": (n, 21), "rays": (n, 21, 3),
            "subject": (n,), "bone_lengths": (n, 20), "betas": (n, 10), "theta": (n, 26),
        }  # fmt: skip
        for name, shape in expected.items():
            a = getattr(self, name)
            if not isinstance(a, np.ndarray) or a.shape != shape:
                raise ValueError(f"DepthSet.{name}: expected shape {shape}, got {getattr(a, 'shape', type(a))}")
        if self.depth_dmm.dtype != np.uint16:
            raise ValueError(f"DepthSet.depth_dmm: expected uint16, got {self.depth_dmm.dtype}")
        if np.any(self.label3d & self.label2d):
            raise ValueError("DepthSet: a keypoint is labelled both 3-D and 2-D-only")
        if self.source not in SOURCES:
            raise ValueError(f"DepthSet.source must be one of {SOURCES}, got {self.source!r}")

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The arrays of the cache file (:func:`hands.data.cache.cached`)."""
        return {**{name: getattr(self, name) for name in ARRAYS}, "source": np.array(self.source)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, Any], fp: str) -> DepthSet:
        """The set of a cache file's arrays (:meth:`to_arrays`); ValueError if they are inconsistent."""
        ds = cls(**{name: arrays[name] for name in ARRAYS}, source=str(arrays["source"]), fingerprint=fp)
        ds.check()
        return ds


def cached_depthset(cache_dir: str | Path | None, fp: str, build: Callable[[], DepthSet]) -> DepthSet:
    """The set of fingerprint ``fp`` through :func:`hands.data.cache.cached` (memory, then ``cache_dir``, then built).

    Args:
        cache_dir: the cache folder (None: memory only).
        fp: the set's fingerprint.
        build: makes the set.

    Returns:
        the (shared, read-only) :class:`DepthSet`.
    """
    return cached(cache_dir, fp, build, DepthSet.to_arrays, DepthSet.from_arrays, (*ARRAYS, "source"))


def normalize_batch(depth_mm: np.ndarray, centre_z_m: np.ndarray, cube_mm: float = CUBE_MM) -> np.ndarray:
    """:func:`hands.data.depth.normalize_depth` of ``(N, H, W)`` mm with per-frame centres ``(N,)`` metres."""
    if not len(depth_mm):
        return np.zeros(depth_mm.shape, np.float32)
    return np.stack([normalize_depth(d, float(z) * 1000.0, cube_mm) for d, z in zip(depth_mm, centre_z_m, strict=True)])


def point_clouds(ds: DepthSet) -> list[np.ndarray]:
    """The back-projected point cloud of every frame (the reference of the MDPC, Sec. 4.3.2).

    Args:
        ds: the frames.

    Returns:
        ``N`` arrays ``(P_i, 3)``, camera frame, metres (pixels with ``depth_mm > 0``).
    """
    from hands.models.camera import depth_to_points

    return [depth_to_points(ds.depth_mm_at(i).astype(np.float64) / 1000.0, ds.K[i]) for i in range(len(ds))]


def mdpc_of(ds: DepthSet, points: np.ndarray | None = None) -> np.ndarray:
    """MDPC (:func:`hands.metrics.mdpc_mm`) of 3-D points against each frame's point cloud.

    Args:
        ds: the frames.
        points: ``(N, J, 3)`` metres; the labels ``ds.keypoints`` by default.

    Returns:
        ``(N, J)`` mm.
    """
    from hands.metrics import mdpc_mm

    return mdpc_mm(ds.keypoints if points is None else points, point_clouds(ds))


def concat(sets: Sequence[DepthSet]) -> DepthSet:
    """Concatenate sets of the same source (fingerprints joined with ``+``)."""
    if not sets:
        raise ValueError("concat needs at least one DepthSet")
    if len({s.source for s in sets}) != 1:
        raise ValueError(f"concat: mixed sources {[s.source for s in sets]}")
    arrays = {f.name: np.concatenate([getattr(s, f.name) for s in sets]) for f in fields(DepthSet) if f.name in ARRAYS}
    return replace(sets[0], **arrays, fingerprint="+".join(s.fingerprint for s in sets))
