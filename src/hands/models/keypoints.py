"""Keypoint orders and converters (numpy only; the converters also accept torch tensors).

The project's order (21 keypoints, FreiHAND/OpenPose): ``0`` wrist, then thumb, index, middle, ring, pinky,
4 each from base to tip (``1-4`` thumb MCP/CMC..tip, ``5-8`` index, ``9-12`` middle, ``13-16`` ring,
``17-20`` pinky).

MANO's native 16 joints: ``0`` wrist, ``1-3`` index, ``4-6`` middle, ``7-9`` pinky, ``10-12`` ring,
``13-15`` thumb (no fingertips; those are mesh vertices).

InterHand2.6M per hand (21): thumb tip..base (``Thumb_4..Thumb_1``), index tip..base, middle, ring, pinky, and
the wrist last; the two-hand array is right hand ``0-20`` then left hand ``21-41``.

This module is the one home of the hand's keypoint facts: orders, kinematic trees (:data:`KEYPOINT_PARENTS`,
:data:`MANO16_PARENTS`), bones (:data:`BONES`, :func:`bone_lengths`) and the evaluation subsets of thesis
Figure 4.4 (:data:`KEYPOINT_SUBSETS`: Lab-6, Unlab-15, All-21, Match-11).

Example:
    >>> KEYPOINT_NAMES[KEYPOINT_PARENTS[8]], KEYPOINT_NAMES[8]
    ('index_3', 'index_4')
    >>> [KEYPOINT_NAMES[k] for k in LAB_6]
    ['wrist', 'thumb_4', 'index_4', 'middle_4', 'ring_4', 'pinky_4']
    >>> MANO16_NAMES[MANO16_PARENTS[14]]
    'thumb_1'
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "ALL_21",
    "BONES",
    "FINGERS",
    "FINGER_FIRST_MANO_JOINT",
    "FINGER_LAST_MANO_JOINT",
    "INTERHAND_FROM_KP21",
    "KEYPOINT_NAMES",
    "KEYPOINT_PARENTS",
    "KEYPOINT_SUBSETS",
    "KP21_FROM_INTERHAND",
    "KP21_FROM_MANO16",
    "LAB_6",
    "MANO16_FROM_KP21",
    "MANO16_NAMES",
    "MANO16_PARENTS",
    "MANO_FINGERTIP_IDS",
    "MATCH_11",
    "N_BONES",
    "TIP_KP21",
    "UNLAB_15",
    "bone_lengths",
    "palm_length",
    "derive_fingertip_ids",
    "from_interhand",
    "from_mano16_with_tips",
    "to_interhand",
    "to_mano16",
]

FINGERS = ("thumb", "index", "middle", "ring", "pinky")

KEYPOINT_NAMES = ("wrist",) + tuple(f"{f}_{i}" for f in FINGERS for i in range(1, 5))

MANO16_NAMES = (
    "wrist",
    "index_1",
    "index_2",
    "index_3",
    "middle_1",
    "middle_2",
    "middle_3",
    "pinky_1",
    "pinky_2",
    "pinky_3",
    "ring_1",
    "ring_2",
    "ring_3",
    "thumb_1",
    "thumb_2",
    "thumb_3",
)

# MANO16_FROM_KP21[j] = index into the 21 keypoints of MANO joint j (so kp21[MANO16_FROM_KP21] is MANO order).
MANO16_FROM_KP21 = tuple(KEYPOINT_NAMES.index(n) for n in MANO16_NAMES)
# KP21_FROM_MANO16[k] = MANO joint index of keypoint k, or -1 for the five fingertips.
KP21_FROM_MANO16 = tuple(MANO16_NAMES.index(n) if n in MANO16_NAMES else -1 for n in KEYPOINT_NAMES)
TIP_KP21 = (4, 8, 12, 16, 20)  # thumb, index, middle, ring, pinky tips

# MANO's (778-vertex) fingertip vertex ids, thumb..pinky (the ids used by FreiHAND/InterHand tooling).
MANO_FINGERTIP_IDS = (744, 320, 443, 554, 671)

# InterHand2.6M per-hand order: position i holds our keypoint INTERHAND_FROM_KP21[i].
INTERHAND_FROM_KP21 = tuple(4 * f + i for f in range(5) for i in (4, 3, 2, 1)) + (0,)
KP21_FROM_INTERHAND = tuple(int(i) for i in np.argsort(INTERHAND_FROM_KP21))

# 20 bones (parent, child) over the 21 keypoints: bone k = 4 f + l ends at keypoint k + 1.
BONES = tuple((0 if i == 0 else 4 * f + i, 4 * f + i + 1) for f in range(5) for i in range(4))
N_BONES = len(BONES)
# Parent of each of the 21 keypoints (root -1): each finger's base hangs on the wrist.
KEYPOINT_PARENTS = (-1,) + tuple(p for p, _ in BONES)
# MANO's native 16-joint kinematic tree (root -1), the same tree in MANO's joint order.
MANO16_PARENTS = (-1,) + tuple(KP21_FROM_MANO16[KEYPOINT_PARENTS[k]] for k in MANO16_FROM_KP21[1:])
# First and distal MANO joint of each finger, thumb, index, middle, ring, pinky.
FINGER_FIRST_MANO_JOINT = tuple(KP21_FROM_MANO16[4 * f + 1] for f in range(5))  # (13, 1, 4, 10, 7)
FINGER_LAST_MANO_JOINT = tuple(KP21_FROM_MANO16[4 * f + 3] for f in range(5))  # (15, 3, 6, 12, 9)

# Keypoint subsets of thesis Figure 4.4 (indices into the 21 keypoints).
ALL_21 = tuple(range(21))
LAB_6 = (0,) + TIP_KP21  # wrist + 5 fingertips: the labelled (supervised) keypoints of chapter 4
UNLAB_15 = tuple(k for k in ALL_21 if k not in LAB_6)
# The 11 keypoints that NYU's 14 evaluation points name once its three palm points are left out: the thumb's
# MCP, IP and tip, and each finger's PIP and tip (hands.data.nyu derives them from its NYU mapping).
MATCH_11 = (2, 3, 4, 6, 8, 10, 12, 14, 16, 18, 20)
KEYPOINT_SUBSETS: dict[str, tuple[int, ...]] = {
    "Match-11": MATCH_11,
    "All-21": ALL_21,
    "Lab-6": LAB_6,
    "Unlab-15": UNLAB_15,
}


def _check(points: Any, n: int, name: str) -> None:
    if points.ndim < 2 or tuple(points.shape[-2:]) != (n, 3):
        raise ValueError(f"{name} expects (..., {n}, 3) points, got {tuple(points.shape)}")


def bone_lengths(keypoints: Any, parents: Any = KEYPOINT_PARENTS) -> Any:
    """Lengths of the bones of a kinematic tree (numpy arrays or torch tensors, differentiable in torch).

    Args:
        keypoints: ``(..., K, 3)`` metres.
        parents: ``(K,)`` parent of each keypoint, ``-1`` for the root(s) (default: the 21-keypoint hand).

    Returns:
        ``(..., K - #roots)`` lengths in metres, in keypoint order (child index ascending): ``(..., 20)`` in
        the order of :data:`BONES` for the default hand.

    Example:
        >>> kp = np.zeros((21, 3)); kp[1:, 0] = np.arange(1, 21) * 0.01
        >>> bone_lengths(kp)[:5].round(3).tolist()
        [0.01, 0.01, 0.01, 0.01, 0.05]
    """
    par = np.asarray(parents, dtype=np.int64)
    if keypoints.ndim < 2 or keypoints.shape[-1] != 3 or keypoints.shape[-2] != par.size:
        raise ValueError(f"keypoints: expected shape (..., {par.size}, 3), got {tuple(keypoints.shape)}")
    child = np.flatnonzero(par >= 0)
    diff = keypoints[..., child.tolist(), :] - keypoints[..., par[child].tolist(), :]
    if isinstance(diff, np.ndarray):
        return np.linalg.norm(diff, axis=-1)
    return diff.norm(dim=-1)


def to_mano16(kp21: Any) -> Any:
    """21 keypoints (project order) -> MANO's 16 joints (fingertips dropped).

    Args:
        kp21: ``(..., 21, 3)`` numpy array or torch tensor.

    Returns:
        ``(..., 16, 3)`` in MANO joint order.
    """
    _check(kp21, 21, "to_mano16")
    return kp21[..., list(MANO16_FROM_KP21), :]


def from_mano16_with_tips(joints16: Any, tips: Any) -> Any:
    """MANO's 16 joints plus 5 fingertips -> 21 keypoints (project order).

    Args:
        joints16: ``(..., 16, 3)`` in MANO order.
        tips: ``(..., 5, 3)`` fingertips, thumb..pinky.

    Returns:
        ``(..., 21, 3)``, same array type as the inputs.
    """
    _check(joints16, 16, "from_mano16_with_tips")
    _check(tips, 5, "from_mano16_with_tips (tips)")
    idx = [j if j >= 0 else 16 + TIP_KP21.index(k) for k, j in enumerate(KP21_FROM_MANO16)]
    if isinstance(joints16, np.ndarray):
        return np.concatenate([joints16, tips], axis=-2)[..., idx, :]
    import torch

    return torch.cat([joints16, tips], dim=-2)[..., idx, :]


def to_interhand(kp21: Any) -> Any:
    """21 keypoints (project order) -> InterHand2.6M per-hand order (tip..base per finger, wrist last).

    Args:
        kp21: ``(..., 21, 3)`` (or ``(..., 21, 2)`` / any last size) keypoints.

    Returns:
        ``(..., 21, C)`` reordered.
    """
    if kp21.ndim < 2 or kp21.shape[-2] != 21:
        raise ValueError(f"to_interhand expects (..., 21, C) keypoints, got {tuple(kp21.shape)}")
    return kp21[..., list(INTERHAND_FROM_KP21), :]


def from_interhand(ih21: Any) -> Any:
    """InterHand2.6M per-hand order -> project order; inverse of :func:`to_interhand`.

    Args:
        ih21: ``(..., 21, C)`` keypoints in InterHand2.6M order.

    Returns:
        ``(..., 21, C)`` in project order.
    """
    if ih21.ndim < 2 or ih21.shape[-2] != 21:
        raise ValueError(f"from_interhand expects (..., 21, C) keypoints, got {tuple(ih21.shape)}")
    return ih21[..., list(KP21_FROM_INTERHAND), :]


def derive_fingertip_ids(
    vertices: np.ndarray, weights: np.ndarray, joints: np.ndarray, parents: np.ndarray
) -> np.ndarray:
    """Fingertip vertices for a model file that does not name them.

    For each finger, among the vertices skinned mostly (arg-max weight) to the finger's distal joint, take the
    one farthest along the last bone direction (distal joint minus its parent) from the distal joint; among
    near-ties (within 0.1 % of the bone length) the one closest to the bone's axis.

    Args:
        vertices: ``(V, 3)`` rest template in metres.
        weights: ``(V, 16)`` skinning weights.
        joints: ``(16, 3)`` rest joints in MANO order.
        parents: ``(16,)`` parent indices.

    Returns:
        ``(5,)`` int64 vertex ids, thumb..pinky.

    Raises:
        ValueError: if a distal joint carries no vertex.
    """
    owner = np.argmax(weights, axis=1)
    ids = []
    for finger, j in zip(FINGERS, FINGER_LAST_MANO_JOINT, strict=True):
        cand = np.flatnonzero(owner == j)
        if cand.size == 0:
            raise ValueError(f"no vertex is skinned mostly to the {finger}'s distal joint {j}")
        bone = joints[j] - joints[int(parents[j])]
        length = max(float(np.linalg.norm(bone)), 1e-12)
        bone = bone / length
        rel = vertices[cand] - joints[j]
        proj = rel @ bone
        # ties (a flat tip) go to the vertex closest to the bone's axis
        near = np.flatnonzero(proj >= proj.max() - 1e-3 * length)
        radial = np.linalg.norm(rel[near] - proj[near, None] * bone, axis=1)
        ids.append(int(cand[near[int(np.argmin(radial))]]))
    return np.asarray(ids, dtype=np.int64)


PALM_KP21 = (0, 9)  # wrist -> middle-finger MCP: the palm length of thesis Eq. 5.12


def palm_length(keypoints: Any) -> Any:
    """Palm length: distance from the wrist to the middle-finger MCP (thesis 5.3.4, Eq. 5.12).

    Args:
        keypoints: ``(..., 21, 3)`` in the project's order (numpy or torch), any length unit.

    Returns:
        ``(...)`` lengths in the same unit.

    Example:
        >>> kp = np.zeros((21, 3)); kp[9] = [0.0, 0.09, 0.0]
        >>> float(palm_length(kp))
        0.09
    """
    _check(keypoints, 21, "keypoints")
    d = keypoints[..., PALM_KP21[1], :] - keypoints[..., PALM_KP21[0], :]
    return (d**2).sum(-1) ** 0.5
