"""Pose and viewpoint sampling for the chapter-4 synthetic depth datasets (:mod:`hands.papers.modelloss.synthetic`).

Articulations are drawn from a mixture of gesture classes rather than uniformly inside the joint limits
(uniform sampling gives mostly implausible, extreme hands). Every finger gets a *curl* ``c in [0, 1]``; the
joint angles follow the usual coupling of real hands (MCP ~ 80 c, PIP ~ 100 c, DIP ~ 2/3 PIP, in degrees), the
abduction spread shrinks as the finger curls, and small independent noise is added. Results are clipped to the
chapter-4 joint limits (:data:`hands.models.skeleton.JOINT_LIMITS_DEG`).

Classes: ``open`` (flat, fingers spread or together), ``relaxed`` (rest half-curl, more on the ulnar side),
``grasp`` (cylindrical / spherical grasp with an opposed thumb), ``fist``, ``pointing`` (index extended),
``count`` (each finger extended or flexed at random: counting, V sign, pinch ...) and ``random`` (one common
curl plus large per-finger deviations: correlated random flexion).

Viewpoints: the global rotation is ``R = Rz(roll) Ry(yaw) Rx(pitch) R_0`` in the camera frame, with ``R_0`` the
frontal view (fingers up in the image, back of the hand or palm towards the camera).
"""

from __future__ import annotations

import numpy as np

from hands.models.skeleton import DOF_NAMES, JOINT_LIMITS_DEG

POSE_CLASSES = ("open", "relaxed", "grasp", "fist", "pointing", "count", "random")

# Mixture weights per dataset (normalised when used).
NYU_POSE_MIX = {
    "open": 0.2, "relaxed": 0.15, "grasp": 0.15, "fist": 0.1, "pointing": 0.1, "count": 0.15, "random": 0.15,
}  # fmt: skip
# HANDID (appendix A.2): "simple abduction, adduction, and flexion gestures"
HANDID_POSE_MIX = {"open": 0.4, "relaxed": 0.2, "random": 0.4}
HIM_POSE_MIX = {"open": 0.15, "relaxed": 0.1, "grasp": 0.15, "fist": 0.1, "pointing": 0.1, "count": 0.2, "random": 0.2}

_LOWER_DEG = np.array([JOINT_LIMITS_DEG[n][0] for n in DOF_NAMES[6:]])
_UPPER_DEG = np.array([JOINT_LIMITS_DEG[n][1] for n in DOF_NAMES[6:]])
# abduction direction per finger (index towards the thumb, ring / pinky away), degrees at full spread
_SPREAD_DEG = np.array([12.0, 2.0, -8.0, -15.0])

# Frontal view R_0 (model -> camera): model +x (towards the forearm) -> camera +y (down, so fingers point up),
# model +y (back of the hand) -> camera -z (towards the camera), model +z (thumb) -> camera -x.
R0_BACK = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
R0_PALM = np.diag([-1.0, 1.0, -1.0]) @ R0_BACK  # 180 deg about the camera y axis: palm towards the camera


def _curls(cls: str, rng: np.random.Generator) -> tuple[np.ndarray, float, float]:
    """``(finger curls (4,) for index..pinky, thumb curl, spread in [0, 1])`` of one gesture class."""
    u = rng.uniform
    if cls == "open":
        return u(0.0, 0.12, 4), float(u(0.0, 0.2)), float(u(0.0, 1.0))
    if cls == "relaxed":
        return np.array([0.18, 0.24, 0.3, 0.36]) + rng.normal(0.0, 0.07, 4), float(u(0.1, 0.4)), float(u(0.2, 0.6))
    if cls == "grasp":
        return u(0.3, 0.65) + rng.normal(0.0, 0.06, 4), float(u(0.35, 0.75)), float(u(0.0, 0.4))
    if cls == "fist":
        return u(0.8, 1.0, 4), float(u(0.6, 1.0)), 0.0
    if cls == "pointing":
        return np.concatenate([u(0.0, 0.1, 1), u(0.75, 1.0, 3)]), float(u(0.4, 1.0)), float(u(0.0, 0.3))
    if cls == "count":
        ext = rng.random(5) < 0.5
        c = np.where(ext[1:], u(0.0, 0.12, 4), u(0.7, 1.0, 4))
        return c, float(u(0.0, 0.2) if ext[0] else u(0.6, 1.0)), float(u(0.2, 1.0))
    if cls == "random":
        common = u(0.0, 1.0)
        return common + rng.normal(0.0, 0.25, 4), float(np.clip(common + rng.normal(0.0, 0.3), 0, 1)), float(u(0, 1))
    raise ValueError(f"unknown pose class {cls!r}; expected one of {POSE_CLASSES}")


def _angles_deg(curls: np.ndarray, thumb: float, spread: float, rng: np.random.Generator) -> np.ndarray:
    """``(20,)`` articulation in degrees (skeleton DOF order) from the curls of one hand."""
    c = np.clip(curls, 0.0, 1.0)
    t = float(np.clip(thumb, 0.0, 1.0))
    out = np.empty((5, 4))
    # thumb: CMC flexion, CMC (palmar) abduction, MCP flexion, IP flexion
    out[0] = [-10.0 + 50.0 * t, 10.0 + 45.0 * t, 45.0 * t, 70.0 * t] + rng.normal(0.0, [5.0, 5.0, 5.0, 6.0])
    mcp = 80.0 * c + rng.normal(0.0, 5.0, 4)
    pip = 100.0 * c + rng.normal(0.0, 6.0, 4)
    dip = (2.0 / 3.0) * pip + rng.normal(0.0, 5.0, 4)
    abd = _SPREAD_DEG * spread * (1.0 - c) + rng.normal(0.0, 3.0, 4)
    out[1:] = np.stack([mcp, abd, pip, dip], axis=1)
    return np.clip(out.reshape(20), _LOWER_DEG, _UPPER_DEG)


def sample_articulation(n: int, rng: np.random.Generator, mix: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """Articulations from a gesture mixture, inside the chapter-4 joint limits.

    Args:
        n: number of hands.
        rng: numpy Generator.
        mix: class name -> weight (see :data:`POSE_CLASSES`).

    Returns:
        ``(angles (n, 20) radians in skeleton DOF order (theta[:, 6:]), class index (n,) into POSE_CLASSES)``.
    """
    names = list(mix)
    w = np.array([mix[k] for k in names], dtype=np.float64)
    choice = rng.choice(len(names), size=n, p=w / w.sum())
    angles = np.empty((n, 20))
    for i, k in enumerate(choice):
        angles[i] = _angles_deg(*_curls(names[k], rng), rng)
    cls = np.array([POSE_CLASSES.index(names[k]) for k in choice], dtype=np.int64)
    return np.deg2rad(angles), cls


def _rot(axis: int, a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    r = np.zeros((len(a), 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r[:, axis, axis] = 1.0
    r[:, i, i], r[:, i, j], r[:, j, i], r[:, j, j] = c, -s, s, c
    return r


def sample_rotations(
    n: int,
    rng: np.random.Generator,
    roll_deg: float,
    yaw_deg: float,
    pitch_deg: float,
    p_palm: float = 0.5,
    p_uniform: float = 0.0,
) -> np.ndarray:
    """Global hand rotations (model frame -> camera frame) around the frontal views.

    Args:
        n: number of rotations.
        rng: numpy Generator.
        roll_deg: in-plane rotation (about the camera z axis) from ``U(-roll, roll)``, degrees.
        yaw_deg: rotation about the camera y axis from ``U(-yaw, yaw)``, degrees.
        pitch_deg: rotation about the camera x axis from ``U(-pitch, pitch)``, degrees.
        p_palm: probability of the palm-facing base view (else back of the hand towards the camera).
        p_uniform: probability of a uniformly random rotation instead (HIM-like wide viewpoints).

    Returns:
        ``(n, 3, 3)`` float64 rotation matrices.
    """
    base = np.where((rng.random(n) < p_palm)[:, None, None], R0_PALM, R0_BACK)
    roll, yaw, pitch = (np.deg2rad(rng.uniform(-m, m, n)) for m in (roll_deg, yaw_deg, pitch_deg))
    r = _rot(2, roll) @ _rot(1, yaw) @ _rot(0, pitch) @ base
    if p_uniform > 0:
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        w, x, y, z = q.T
        ru = np.stack(
            [
                np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
            ],
            axis=1,
        )
        r = np.where((rng.random(n) < p_uniform)[:, None, None], ru, r)
    return r
