"""Designed skeleton of the built-in right hand: 16 joints, bone lengths, radii and joint axes.

All design numbers are in centimetres in the *anatomical frame* ``(a, t, d)``:
``a`` runs from the wrist towards the fingertips, ``t`` towards the thumb side, ``d`` towards the back of the
hand (dorsal). :func:`to_canonical` maps them to the canonical model frame in metres (see
:mod:`hands.models.builtin`): ``x = -a``, ``y = d``, ``z = t`` (fingers along -x, back of the hand +y, thumb +z),
which is the orientation of MANO's right-hand template.

Proportions follow adult anthropometry (palm length wrist->middle MCP 9.4 cm, hand length wrist->middle
fingertip ~18.9 cm, palm breadth ~8.4 cm); the joint order is MANO's native order
(0 wrist, 1-3 index, 4-6 middle, 7-9 pinky, 10-12 ring, 13-15 thumb).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hands.models.keypoints import FINGER_FIRST_MANO_JOINT, MANO16_PARENTS

# MANO native 16-joint kinematic tree: parents (root = -1).
PARENTS = np.array(MANO16_PARENTS, dtype=np.int64)
JOINT_NAMES = (
    "wrist",
    "index_mcp", "index_pip", "index_dip",
    "middle_mcp", "middle_pip", "middle_dip",
    "pinky_mcp", "pinky_pip", "pinky_dip",
    "ring_mcp", "ring_pip", "ring_dip",
    "thumb_cmc", "thumb_mcp", "thumb_ip",
)  # fmt: skip
# First MANO joint of each finger, in the thesis keypoint order thumb, index, middle, ring, pinky.
FINGER_ROOTS = FINGER_FIRST_MANO_JOINT
# vertex_part label of each finger in that same order (0 = palm).
FINGER_PARTS = (1, 2, 3, 4, 5)


@dataclass(frozen=True)
class Finger:
    """Design of one finger (or the thumb) in the anatomical frame, centimetres.

    Attributes:
        root: position (a, t, d) of the first joint (MCP; CMC for the thumb).
        directions: (3, 3) unit-ish direction of each of the three bones (normalised on use).
        lengths: (3,) bone lengths; the last one runs from DIP/IP to the fingertip pad centre.
        radii: (4,) soft-tissue radius at the first joint, the two next joints and the tip.
    """

    root: tuple[float, float, float]
    directions: tuple[tuple[float, float, float], ...]
    lengths: tuple[float, float, float]
    radii: tuple[float, float, float, float]


def _splay(deg: float, droop: float = 0.0) -> tuple[float, float, float]:
    r = np.deg2rad(deg)
    return (float(np.cos(r)), float(np.sin(r)), droop)


# Index, middle, ring, pinky splay slightly apart (flat, relaxed-open hand, as MANO's template).
FINGERS: dict[str, Finger] = {
    "index": Finger((8.9, 2.6, 0.0), (_splay(9.0), _splay(8.0), _splay(7.0)), (3.8, 2.25, 1.65),
                    (0.93, 0.85, 0.78, 0.72)),
    "middle": Finger((9.4, 0.5, 0.0), (_splay(1.5), _splay(1.5), _splay(1.5)), (4.3, 2.65, 1.75),
                     (0.96, 0.87, 0.80, 0.74)),
    "ring": Finger((8.85, -1.6, -0.05), (_splay(-8.0), _splay(-7.0), _splay(-6.5)), (3.95, 2.55, 1.7),
                   (0.90, 0.82, 0.75, 0.69)),
    "pinky": Finger((7.95, -3.55, -0.15), (_splay(-16.0), _splay(-15.0), _splay(-14.0)), (3.1, 1.85, 1.6),
                    (0.80, 0.73, 0.67, 0.62)),
    "thumb": Finger((1.9, 1.55, -0.55), ((0.62, 0.72, -0.26), (0.80, 0.57, -0.20), (0.86, 0.48, -0.16)),
                    (4.3, 3.0, 2.2), (1.45, 1.08, 0.94, 0.84)),
}  # fmt: skip
# MANO joint indices of each finger's three joints.
FINGER_JOINTS = {"index": (1, 2, 3), "middle": (4, 5, 6), "pinky": (7, 8, 9), "ring": (10, 11, 12),
                 "thumb": (13, 14, 15)}  # fmt: skip
FINGER_ORDER = ("thumb", "index", "middle", "ring", "pinky")  # thesis keypoint order
PALM_NORMAL_ATD = np.array([0.0, 0.0, -1.0])  # palmar direction in (a, t, d)


def to_canonical(p_atd_cm: np.ndarray) -> np.ndarray:
    """Map anatomical-frame points (a, t, d) in cm to the canonical frame in metres.

    Args:
        p_atd_cm: (..., 3) points in centimetres.

    Returns:
        (..., 3) points in metres with x = -a, y = d, z = t.
    """
    p = np.asarray(p_atd_cm, dtype=np.float64)
    return np.stack([-p[..., 0], p[..., 2], p[..., 1]], axis=-1) * 0.01


def to_anatomical(p_xyz_m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_canonical`: (..., 3) metres -> (..., 3) centimetres (a, t, d)."""
    p = np.asarray(p_xyz_m, dtype=np.float64) * 100.0
    return np.stack([-p[..., 0], p[..., 2], p[..., 1]], axis=-1)


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def finger_points(f: Finger) -> np.ndarray:
    """(4, 3) joint positions of a finger plus its tip point, centimetres, anatomical frame."""
    pts = [np.asarray(f.root, dtype=np.float64)]
    for d, length in zip(f.directions, f.lengths, strict=True):
        pts.append(pts[-1] + length * _unit(np.asarray(d)))
    return np.stack(pts)


def joints_atd() -> np.ndarray:
    """(16, 3) designed joint positions (MANO order), centimetres, anatomical frame; wrist at the origin."""
    j = np.zeros((16, 3))
    for name, f in FINGERS.items():
        j[list(FINGER_JOINTS[name])] = finger_points(f)[:3]
    return j


def tips_atd() -> np.ndarray:
    """(5, 3) designed fingertip pad centres, thumb..pinky order, centimetres, anatomical frame."""
    return np.stack([finger_points(FINGERS[n])[3] for n in FINGER_ORDER])


def bone_segments_atd() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The 15 finger bones, each carried by (= rotated with) its proximal joint.

    Returns:
        start (15, 3), end (15, 3) cm, radius at start (15,), radius at end (15,) cm; row ``k`` is the bone
        carried by MANO joint ``k + 1``.
    """
    start = np.zeros((15, 3))
    end = np.zeros((15, 3))
    r0 = np.zeros(15)
    r1 = np.zeros(15)
    for name, f in FINGERS.items():
        pts = finger_points(f)
        for i, jid in enumerate(FINGER_JOINTS[name]):
            start[jid - 1], end[jid - 1] = pts[i], pts[i + 1]
            r0[jid - 1], r1[jid - 1] = f.radii[i], f.radii[i + 1]
    return start, end, r0, r1


def flexion_axes_atd() -> np.ndarray:
    """(16, 3) unit flexion axis per joint (anatomical frame); a positive rotation curls towards the palm.

    For a bone direction ``b`` and a flexion direction ``m`` (palmar; for the thumb palmar and across the
    palm), the axis is ``k = b x m`` so that ``R(theta) b ~ b + theta m`` (small angles). Row 0 (wrist) is
    the palm's own flexion axis.
    """
    start, end, _, _ = bone_segments_atd()
    axes = np.zeros((16, 3))
    axes[0] = np.array([0.0, -1.0, 0.0])  # b = +a, m = -d: a x (-d) = -t
    for k in range(15):
        b = _unit(end[k] - start[k])
        m = PALM_NORMAL_ATD if k < 12 else _unit(np.array([0.0, -0.85, -0.55]))
        m = _unit(m - np.dot(m, b) * b)
        axes[k + 1] = _unit(np.cross(b, m))
    return axes


def abduction_axes_atd() -> np.ndarray:
    """(16, 3) unit abduction axis per joint (anatomical frame); a positive rotation moves the bone towards
    the thumb side (for the thumb: away from the palm, i.e. palmar abduction)."""
    start, end, _, _ = bone_segments_atd()
    flex = flexion_axes_atd()
    axes = np.zeros((16, 3))
    axes[0] = np.array([0.0, 0.0, 1.0])
    for k in range(15):
        b = _unit(end[k] - start[k])
        axes[k + 1] = _unit(np.cross(flex[k + 1], b))
        if k < 12:
            # make it point along +d-ish so that rotating moves the bone towards +t
            if np.dot(np.cross(axes[k + 1], b), [0.0, 1.0, 0.0]) < 0:
                axes[k + 1] = -axes[k + 1]
    return axes


def twist_axes_atd() -> np.ndarray:
    """(16, 3) unit bone axis per joint (anatomical frame); row 0 is +a."""
    start, end, _, _ = bone_segments_atd()
    axes = np.zeros((16, 3))
    axes[0] = np.array([1.0, 0.0, 0.0])
    axes[1:] = _unit(end - start)
    return axes
