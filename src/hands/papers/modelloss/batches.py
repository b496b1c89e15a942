"""Training and evaluation batches of the chapter-4 paper (``modelloss``): mixing, augmentation, image Gaussians.

:class:`MixedBatches` draws training batches that mix the sources of
:class:`~hands.papers.modelloss.data.ModellossData` in the thesis ratios (Sec. 4.3.2 / 4.3.5: NYU : HANDID =
3 : 1, NYU : HIM : HANDID = 3 : 3 : 2, HIM alone for the cross-benchmark of Fig. 4.8), augments them (Sec. 4.3.2:
in-plane rotation and translation, depth offset) and adds the quadtree image Gaussians of the augmented depth
(Sec. 4.2.2). Batch ``i`` is a pure function of ``(seed, i)``, whatever the number of DataLoader workers. The
frames' uint16 depth is converted to float32 here, per batch.

Batch dict (torch tensors; B frames, N = the most quadtree cells of a frame of the batch, at most
``n_image_gaussians``; pixel conventions as in
:mod:`hands.papers.modelloss.depthset`: pixel centres at integer coordinates, for ``K`` and ``img_mu`` alike):

* ``depth (B, 1, 128, 128)`` float32 normalised depth in ``[-1, 1]`` (background 1);
* ``depth_mm (B, 128, 128)`` float32 mm (0 = background); ``K (B, 3, 3)`` float32 crop intrinsics;
  ``centre (B, 3)`` float32 cube centre, metres;
* ``keypoints (B, 21, 3)`` float32 labels, metres; ``label3d``, ``label2d (B, 21)`` bool (what the joint loss
  may use, after ``supervision``); ``rays (B, 21, 3)`` float32 unit rays of the labels (Eq. 4.10);
* ``source (B,)`` int64 (0 nyu, 1 handid, 2 him); ``subject (B,)``, ``index (B,)`` int64 (frame in its set);
* ``img_mu (B, N, 2)`` float32 px ``(x, y)``, ``img_sigma (B, N)`` float32 px, ``img_depth (B, N)`` float32 mm,
  ``img_mask (B, N)`` bool (quadtree cells of ``depth_mm``; the smallest are dropped beyond ``n_image_gaussians``),
  ``img_dropped (B,)`` int64 cells dropped per frame.

:func:`eval_batches` yields the same dict without augmentation, plus ``keypoints_true (B, 21, 3)``.

Augmentation (Sec. 4.3.2: "in-image-plane translation and rotation augmentations, as well as depth
augmentations"; the ranges are ours, the thesis gives none), done **rigidly** so that the labels stay a hand
with the same bone lengths (the model-based loss fits bone lengths): the in-plane rotation turns the scene
about the viewing ray of the cube centre and the translation is the small camera pan / tilt that moves the
cube centre's image by ``(tx, ty)`` px (:func:`augmentation_rotation`). Both rotate about the camera centre,
so the new depth image is an exact re-projection of the old one (homography ``K R^T K^-1``, nearest neighbour,
depths recomputed) and the labels are ``R X``. (A 2-D rotation of the crop about its centre is not rigid in
3-D when the crop lies off the optical axis: it changes bone lengths by up to ~30 % at 180 deg.) The depth
offset ``dz`` moves the cube centre by ``-dz`` along its ray: the normalised depth shifts by ``dz / (cube / 2)``
while the metric hand is unchanged.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from hands.data.depth import BACKGROUND, CUBE_MM, Augmentation, normalize_depth, sample_augmentation
from hands.data.quadtree import quadtree_gaussians_batch
from hands.models.keypoints import LAB_6
from hands.papers.modelloss.data import ModellossData
from hands.papers.modelloss.depthset import SOURCES, DepthSet

__all__ = [
    "DEFAULT_AUGMENTATION",
    "SOURCE_ID",
    "MixedBatches",
    "augment_frame",
    "augmentation_ranges",
    "augmentation_rotation",
    "batch_composition",
    "eval_batches",
    "make_batch",
    "mixed_batches",
    "mixing_weights",
]

SOURCE_ID = {name: i for i, name in enumerate(SOURCES)}  # nyu 0, handid 1, him 2
SUPERVISIONS = ("lab6", "all21")
DEFAULT_AUGMENTATION = {"max_rotation_deg": 45.0, "max_translation_px": 8.0, "max_depth_offset_mm": 20.0}
_AUG_KEYS = {"aug_rotation_deg": "max_rotation_deg", "aug_translation_px": "max_translation_px",
             "aug_depth_mm": "max_depth_offset_mm"}  # fmt: skip
_LAB6_MASK = np.isin(np.arange(21), LAB_6)


def augmentation_ranges(data_cfg: Mapping[str, Any]) -> dict[str, float]:
    """Keyword arguments of :func:`hands.data.depth.sample_augmentation` from the ``data`` config's
    ``aug_rotation_deg`` / ``aug_translation_px`` / ``aug_depth_mm`` (defaults :data:`DEFAULT_AUGMENTATION`)."""
    out = dict(DEFAULT_AUGMENTATION)
    for key, arg in _AUG_KEYS.items():
        if key in data_cfg:
            out[arg] = float(data_cfg[key])
    return out


# --------------------------------------------------------------------------------------------------------------
# Mixing
# --------------------------------------------------------------------------------------------------------------


def mixing_weights(sources: Sequence[str]) -> dict[str, int]:
    """The thesis mixing ratios of the sources present.

    NYU : HANDID = 3 : 1 (Sec. 4.3.2), NYU : HIM : HANDID = 3 : 3 : 2 (Sec. 4.3.5); HIM : HANDID = 3 : 1 by
    analogy; a single source takes the whole batch.

    Args:
        sources: names among ``"nyu"``, ``"handid"``, ``"him"``.

    Returns:
        source -> integer weight, in :data:`SOURCES` order.
    """
    unknown = set(sources) - set(SOURCES)
    if unknown or not sources:
        raise ValueError(f"sources must be a non-empty subset of {SOURCES}, got {list(sources)}")
    present = [s for s in SOURCES if s in sources]
    if present == ["handid"]:
        return {"handid": 1}
    weights = {s: 3 for s in present if s != "handid"}
    if "handid" in present:
        weights["handid"] = 2 if len(weights) == 2 else 1
    return {s: weights[s] for s in present}


def batch_composition(weights: Mapping[str, float], batch_size: int) -> dict[str, int]:
    """Frames per source in a batch: ``batch_size * w / sum(w)`` rounded by largest remainder.

    Ties go to the source listed first. Exact for the thesis batch of 16: 3:1 -> 12 + 4, 3:3:2 -> 6 + 6 + 4.

    Args:
        weights: source -> weight (> 0).
        batch_size: B >= 1.

    Returns:
        source -> count (sums to ``batch_size``).
    """
    if int(batch_size) != batch_size or batch_size < 1:
        raise ValueError(f"batch_size must be an integer >= 1, got {batch_size}")
    names = list(weights)
    w = np.array([float(weights[k]) for k in names])
    if not names or np.any(w <= 0):
        raise ValueError(f"weights must be positive, got {dict(weights)}")
    exact = batch_size * w / w.sum()
    counts = np.floor(exact).astype(int)
    order = sorted(range(len(names)), key=lambda i: (-(exact[i] - counts[i]), i))
    for i in order[: batch_size - counts.sum()]:
        counts[i] += 1
    return {k: int(c) for k, c in zip(names, counts, strict=True)}


# --------------------------------------------------------------------------------------------------------------
# Frames -> batch
# --------------------------------------------------------------------------------------------------------------


def _axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotation by ``angle`` (radians) about the unit ``axis (3,)``."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def augmentation_rotation(K: np.ndarray, centre: np.ndarray, aug: Augmentation) -> np.ndarray:
    """The camera-centred rotation of an :class:`~hands.data.depth.Augmentation` (module docstring).

    ``R = R_shift R_roll``: ``R_roll`` turns by ``aug.rotation_rad`` about the viewing ray of the cube centre
    (positive = clockwise on screen, as in :mod:`hands.data.depth`), ``R_shift`` is the smallest rotation that
    moves the image of the cube centre by ``aug.translation_px``.

    Args:
        K: ``(3, 3)`` crop intrinsics (integer pixel centres).
        centre: ``(3,)`` cube centre, metres.
        aug: the augmentation.

    Returns:
        ``(3, 3)`` rotation of the camera frame.
    """
    a = np.asarray(centre, np.float64) / np.linalg.norm(centre)
    r_roll = _axis_angle_matrix(a, aug.rotation_rad)
    c_px = K @ a
    target = np.linalg.solve(K, np.array([*(c_px[:2] / c_px[2] + np.asarray(aug.translation_px)), 1.0]))
    w = target / np.linalg.norm(target)
    cross = np.cross(a, w)
    s = np.linalg.norm(cross)
    r_shift = np.eye(3) if s < 1e-12 else _axis_angle_matrix(cross / s, float(np.arctan2(s, a @ w)))
    return r_shift @ r_roll


@functools.lru_cache(maxsize=4)
def _pixel_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat float64 pixel-centre coordinates ``(u, v)`` of an ``h x w`` image, row-major (read-only, cached)."""
    vs, us = np.mgrid[0:h, 0:w]
    u, v = us.ravel().astype(np.float64), vs.ravel().astype(np.float64)
    u.flags.writeable = v.flags.writeable = False
    return u, v


def augment_frame(
    depth_mm: np.ndarray,
    K: np.ndarray,
    centre: np.ndarray,
    keypoints: np.ndarray,
    rays: np.ndarray,
    aug: Augmentation,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Augment one crop and its labels consistently and rigidly (module docstring).

    The hand is rotated about the camera centre by :func:`augmentation_rotation` ``R``: labels ``X' = R X``,
    rays ``R r``, and each output pixel takes the nearest source pixel under ``K R^T K^-1 p'`` with the new
    depth ``(R X_src)_z`` (a camera-centred rotation changes no visibility, so this is the depth image of the
    rotated hand up to nearest-neighbour resampling). The depth offset moves the cube centre by
    ``-aug.depth_offset_mm`` along its ray (normalised depth ``+ dz / (cube / 2)``).

    Args:
        depth_mm: ``(S, S)`` mm (0 = background).
        K: ``(3, 3)`` crop intrinsics (integer pixel centres; unchanged by the augmentation).
        centre: ``(3,)`` cube centre, metres.
        keypoints: ``(J, 3)`` labels (and placeholders on their rays), metres.
        rays: ``(J, 3)`` unit label rays.
        aug: the augmentation.

    Returns:
        ``(depth_norm (S, S) float32, depth_mm (S, S) float32, centre (3,), keypoints (J, 3), rays (J, 3))``.
    """
    h, w = depth_mm.shape
    R = augmentation_rotation(K, centre, aug)
    K_inv = np.linalg.inv(K)
    us, vs = _pixel_grid(h, w)
    H = K @ R.T @ K_inv  # homography of the inverse rotation: source pixel of each output pixel
    sx = H[0, 0] * us + H[0, 1] * vs + H[0, 2]
    sy = H[1, 0] * us + H[1, 1] * vs + H[1, 2]
    sz = H[2, 0] * us + H[2, 1] * vs + H[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        col = np.rint(sx / sz)
        row = np.rint(sy / sz)
    ok = (sz > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    col_i, row_i = np.where(ok, col, 0).astype(np.int64), np.where(ok, row, 0).astype(np.int64)
    d_src = np.where(ok, depth_mm[row_i, col_i].astype(np.float64), 0.0)
    m = R[2] @ K_inv  # new depth of the source point d K^-1 p: (R d K^-1 p)_z = d (R_z K^-1) p
    z_new = d_src * (m[0] * col_i + m[1] * row_i + m[2])
    d_mm = np.where(d_src > 0, z_new, 0.0).reshape(h, w)
    new_centre = np.asarray(centre, np.float64) * (1.0 - aug.depth_offset_mm / (centre[2] * 1000.0))
    d_norm = normalize_depth(d_mm, new_centre[2] * 1000.0, CUBE_MM)
    d_mm = np.where(d_norm < BACKGROUND, d_mm, 0.0)
    return d_norm, d_mm.astype(np.float32), new_centre, keypoints @ R.T, rays @ R.T


def make_batch(
    frames: Sequence[tuple[DepthSet, int]],
    supervision: str = "lab6",
    n_image_gaussians: int = 2048,
    quadtree_threshold_mm: float = 20.0,
    augmentations: Sequence[Augmentation] | None = None,
    with_truth: bool = False,
) -> dict[str, torch.Tensor]:
    """Collate frames (optionally augmented) into the batch dict of the module docstring.

    Args:
        frames: ``(set, index)`` pairs.
        supervision: ``"lab6"`` (NYU/HIM labels only for wrist + tips) or ``"all21"``; HANDID frames keep
            their own labels either way.
        n_image_gaussians: at most this many quadtree cells per frame (smallest dropped first, counted in
            ``img_dropped``); the slots are trimmed to the fullest frame of the batch.
        quadtree_threshold_mm: split threshold ``c`` (Sec. 4.2.2), mm.
        augmentations: one per frame, or None (no augmentation).
        with_truth: add ``keypoints_true (B, 21, 3)`` (evaluation only).

    Returns:
        dict of tensors.
    """
    if supervision not in SUPERVISIONS:
        raise ValueError(f"supervision must be one of {SUPERVISIONS}, got {supervision!r}")
    if augmentations is not None and len(augmentations) != len(frames):
        raise ValueError(f"need one augmentation per frame, got {len(augmentations)} for {len(frames)} frames")
    cols: dict[str, list] = {k: [] for k in ("depth", "depth_mm", "K", "centre", "keypoints", "label3d", "label2d",
                                             "rays", "source", "subject", "index", "keypoints_true")}  # fmt: skip
    for b, (ds, i) in enumerate(frames):
        depth_mm, centre, kp, rays = ds.depth_mm_at(i), ds.centre[i], ds.keypoints[i], ds.rays[i]
        if augmentations is not None:
            depth, depth_mm, centre, kp, rays = augment_frame(depth_mm, ds.K[i], centre, kp, rays, augmentations[b])
        else:
            depth = normalize_depth(depth_mm, float(centre[2]) * 1000.0, CUBE_MM)
        l3, l2 = ds.label3d[i].copy(), ds.label2d[i].copy()
        if supervision == "lab6" and ds.source != "handid":
            l3 &= _LAB6_MASK
            l2 &= _LAB6_MASK
        for key, val in (("depth", depth), ("depth_mm", depth_mm), ("K", ds.K[i]), ("centre", centre),
                         ("keypoints", kp), ("label3d", l3), ("label2d", l2), ("rays", rays),
                         ("source", SOURCE_ID[ds.source]), ("subject", ds.subject[i]), ("index", i),
                         ("keypoints_true", ds.keypoints_true[i])):  # fmt: skip
            cols[key].append(val)
    depth_mm = np.stack(cols["depth_mm"]).astype(np.float32)
    g = quadtree_gaussians_batch(depth_mm, n_image_gaussians, quadtree_threshold_mm)
    n_used = max(int(g.mask.sum(axis=1).max(initial=0)), 1)  # trim the padding to the fullest frame of the batch

    def f32(key: str) -> torch.Tensor:
        return torch.as_tensor(np.stack(cols[key]).astype(np.float32))

    batch = {
        "depth": f32("depth")[:, None],
        "depth_mm": torch.as_tensor(depth_mm),
        "K": f32("K"),
        "centre": f32("centre"),
        "keypoints": f32("keypoints"),
        "label3d": torch.as_tensor(np.stack(cols["label3d"])),
        "label2d": torch.as_tensor(np.stack(cols["label2d"])),
        "rays": f32("rays"),
        "source": torch.as_tensor(np.array(cols["source"], dtype=np.int64)),
        "subject": torch.as_tensor(np.array(cols["subject"], dtype=np.int64)),
        "index": torch.as_tensor(np.array(cols["index"], dtype=np.int64)),
        "img_mu": torch.as_tensor(g.centres[:, :n_used]),
        "img_sigma": torch.as_tensor(g.sigmas[:, :n_used]),
        "img_depth": torch.as_tensor(g.depths[:, :n_used]),
        "img_mask": torch.as_tensor(g.mask[:, :n_used]),
        "img_dropped": torch.as_tensor(g.n_dropped),
    }
    if with_truth:
        batch["keypoints_true"] = f32("keypoints_true")
    return batch


class MixedBatches(torch.utils.data.IterableDataset):
    """Endless stream of mixed, augmented training batches (use with ``DataLoader(batch_size=None)``).

    Each source is read in shuffled epochs (a fresh permutation per epoch, from ``(seed, source, epoch)``);
    batch ``i`` takes the next ``count`` frames of every source (:func:`batch_composition`) and augmentations
    drawn from ``(seed, i)``, so :meth:`batch` is a pure function of ``i``. With several DataLoader workers,
    worker ``w`` of ``W`` yields batches ``w, w + W, ...`` (the loader interleaves them back in order).

    Args:
        train: source name -> frames (e.g. :attr:`ModellossData.train`).
        batch_size: B.
        seed: stream seed.
        supervision: ``"lab6"`` or ``"all21"`` (see :func:`make_batch`).
        n_image_gaussians: N.
        quadtree_threshold_mm: quadtree threshold, mm.
        augment: apply augmentation.
        aug_ranges: keyword arguments of :func:`hands.data.depth.sample_augmentation`
            (default :data:`DEFAULT_AUGMENTATION`, see :func:`augmentation_ranges`).
        weights: source -> mixing weight (default :func:`mixing_weights`).
        start: index of the first batch (to resume a stream).
    """

    def __init__(
        self,
        train: Mapping[str, DepthSet],
        batch_size: int = 16,
        seed: int = 0,
        supervision: str = "lab6",
        n_image_gaussians: int = 2048,
        quadtree_threshold_mm: float = 20.0,
        augment: bool = True,
        aug_ranges: Mapping[str, float] | None = None,
        weights: Mapping[str, float] | None = None,
        start: int = 0,
    ) -> None:
        super().__init__()
        sets = {k: v for k, v in train.items() if len(v)}
        if not sets:
            raise ValueError("MixedBatches needs at least one non-empty training set")
        for name, ds in sets.items():
            if ds.source != name:
                raise ValueError(f"train[{name!r}] holds frames of source {ds.source!r}")
        if supervision not in SUPERVISIONS:
            raise ValueError(f"supervision must be one of {SUPERVISIONS}, got {supervision!r}")
        self.sets = sets
        self.weights = dict(weights) if weights is not None else mixing_weights(list(sets))
        self.counts = {k: c for k, c in batch_composition(self.weights, batch_size).items() if c > 0}
        self.batch_size = int(batch_size)
        self.seed = int(seed)
        self.supervision = supervision
        self.n_image_gaussians = int(n_image_gaussians)
        self.quadtree_threshold_mm = float(quadtree_threshold_mm)
        self.augment = bool(augment)
        self.aug_ranges = dict(DEFAULT_AUGMENTATION if aug_ranges is None else aug_ranges)
        self.start = int(start)

    @functools.lru_cache(maxsize=64)  # noqa: B019 (a few permutations per stream)
    def _permutation(self, source: str, epoch: int) -> np.ndarray:
        seq = np.random.SeedSequence([self.seed, SOURCE_ID[source], epoch])
        return np.random.default_rng(seq).permutation(len(self.sets[source]))

    def indices(self, i: int) -> list[tuple[str, int]]:
        """``(source, frame index)`` of the frames of batch ``i``, in batch order."""
        out = []
        for name, count in self.counts.items():
            n = len(self.sets[name])
            for pos in range(i * count, (i + 1) * count):
                epoch, k = divmod(pos, n)
                out.append((name, int(self._permutation(name, epoch)[k])))
        return out

    def batch(self, i: int) -> dict[str, torch.Tensor]:
        """Batch ``i`` of the stream (a pure function of ``(seed, i)``)."""
        frames = [(self.sets[name], k) for name, k in self.indices(i)]
        augs = None
        if self.augment:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, 7, int(i)]))
            augs = [sample_augmentation(rng, **self.aug_ranges) for _ in frames]
        return make_batch(frames, self.supervision, self.n_image_gaussians, self.quadtree_threshold_mm, augs)

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        info = torch.utils.data.get_worker_info()
        step, offset = (1, 0) if info is None else (info.num_workers, info.id)
        i = self.start + offset
        while True:
            yield self.batch(i)
            i += step


def mixed_batches(
    data: ModellossData,
    data_cfg: Mapping[str, Any],
    batch_size: int,
    seed: int,
    supervision: str,
    n_image_gaussians: int,
    quadtree_threshold_mm: float,
    augment: bool = True,
) -> MixedBatches:
    """:class:`MixedBatches` over ``data.train`` with the augmentation ranges of ``data_cfg``."""
    return MixedBatches(
        data.train, batch_size, seed, supervision, n_image_gaussians, quadtree_threshold_mm, augment,
        augmentation_ranges(data_cfg),
    )  # fmt: skip


def eval_batches(
    depthset: DepthSet,
    batch_size: int = 16,
    supervision: str = "all21",
    n_image_gaussians: int = 2048,
    quadtree_threshold_mm: float = 20.0,
) -> Iterator[dict[str, torch.Tensor]]:
    """The frames of ``depthset`` in order, as batch dicts without augmentation (plus ``keypoints_true``).

    Args:
        depthset: the frames.
        batch_size: frames per batch (the last one may be smaller).
        supervision: label masking as in :func:`make_batch`.
        n_image_gaussians: N.
        quadtree_threshold_mm: quadtree threshold, mm.

    Yields:
        batch dicts.
    """
    if int(batch_size) != batch_size or batch_size < 1:
        raise ValueError(f"batch_size must be an integer >= 1, got {batch_size}")
    for s in range(0, len(depthset), batch_size):
        frames = [(depthset, i) for i in range(s, min(s + batch_size, len(depthset)))]
        yield make_batch(frames, supervision, n_image_gaussians, quadtree_threshold_mm, None, with_truth=True)
