"""Chapter-4 kinematic hand skeleton: 21 keypoints, 20 bones, 26 DOF, joint limits, bone-length PCA.

Thesis sections 3.1-3.2 and 4.2.1. The skeleton is built from a MANO-format hand model (:meth:`Skeleton.
from_hand_model`): its rest keypoints at ``betas = 0`` give the rest bone directions and lengths, so that the
skeleton, the Sum-of-Gaussians volume (:mod:`hands.models.sog`) and the mesh agree.

Pose vector ``theta (B, 26)`` (radians, metres):

* ``theta[:, 0:3]``  global rotation, intrinsic Euler ``"XYZ"`` (``R_g = Rx(a) Ry(b) Rz(c)``, see
  :func:`hands.models.rotations.euler_to_matrix`), about the wrist;
* ``theta[:, 3:6]``  global translation = wrist position in metres;
* ``theta[:, 6:26]`` 20 articulation angles, per finger in keypoint order (thumb, index, middle, ring, pinky):
  ``[base flexion, base abduction, middle-joint flexion, distal-joint flexion]``, i.e. for the thumb
  CMC flexion, CMC abduction, MCP flexion, IP flexion and for the fingers MCP flexion, MCP abduction, PIP
  flexion, DIP flexion (:data:`DOF_NAMES`). 5 x 4 = 20 articulation DOF on 15 articulating joints (fig. 4.3).

Bones ``b (B, 20)``: bone ``k = 4 f + l`` ends at keypoint ``k + 1`` (the order of
:data:`hands.models.keypoints.BONES`); level ``l = 0`` is the rigid palm bone from the wrist to the finger's
base joint, levels 1-3 are carried by the base, middle and distal joints.

Forward kinematics (eqs. 3.3-3.4), with all rotations expressed in the rest (model) frame: the global
rotation of finger ``f``'s bone ``l`` is ``G_{f,0} = R_g`` and ``G_{f,l} = G_{f,l-1} L_{f,l-1}`` where
``L`` is the local joint rotation about the joint's rest axes (2-DOF joints: ``L = R(a_abd, t_abd)
R(a_flex, t_flex)``, abduction outermost). Keypoint ``p_{f,l} = p_{f,l-1} + b_{f,l} G_{f,l} d_{f,l}`` with
``d`` the rest bone direction and ``p_{f,-1}`` the wrist. ``G_{f,l}`` is exactly the global rotation that a
MANO-format LBS layer gives the same bone, which makes :meth:`Skeleton.to_mano_pose` exact for the joints.

Axes (derived generically from any model's rest keypoints): palm normal ``n`` (palmar), radial direction
``r`` (pinky -> index MCP), both orthogonalised per bone. A flexion axis is ``d x m`` for a flexion target
direction ``m`` so that a positive angle moves the bone towards ``m``: ``m = n`` for the four fingers (curl
towards the palm) and ``m = 0.85 (-r) + 0.55 n`` for the thumb (across and towards the palm). The finger
abduction target is ``r`` (positive = towards the thumb side); the thumb CMC abduction target is the palmar
direction orthogonal to its flexion target (palmar abduction).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from hands.errors import ModelFileError
from hands.models.keypoints import BONES, FINGERS, KEYPOINT_NAMES, KP21_FROM_MANO16, N_BONES, bone_lengths
from hands.models.rotations import (
    axis_angle_to_matrix,
    axis_angle_to_quaternion,
    euler_to_matrix,
    matrix_to_axis_angle,
    quaternion_to_axis_angle,
)

__all__ = [
    "BONE_NAMES",
    "DOF_NAMES",
    "JOINT_LIMITS_DEG",
    "BoneLengthPCA",
    "ManoPose",
    "Skeleton",
    "SkeletonOutput",
    "joint_limit_energy",
]

N_KEYPOINTS = 21
N_DOF = 26
EULER_CONVENTION = "XYZ"
_FILE_VERSION = 1

BONE_NAMES = tuple(f"{KEYPOINT_NAMES[p]}-{KEYPOINT_NAMES[c]}" for p, c in BONES)

_JOINTS = {"thumb": ("cmc", "mcp", "ip"), "index": ("mcp", "pip", "dip")}
_JOINT_NAMES = {f: _JOINTS.get(f, _JOINTS["index"]) for f in FINGERS}
DOF_NAMES = ("global_rx", "global_ry", "global_rz", "global_tx", "global_ty", "global_tz") + tuple(
    name
    for f in FINGERS
    for name in (
        f"{f}_{_JOINT_NAMES[f][0]}_flex",
        f"{f}_{_JOINT_NAMES[f][0]}_abd",
        f"{f}_{_JOINT_NAMES[f][1]}_flex",
        f"{f}_{_JOINT_NAMES[f][2]}_flex",
    )
)

_LIN2000 = "Lin, Wu & Huang (2000), Modeling the constraints of human hand motion, static constraints"
_AAOS = "AAOS (1965), Joint Motion: Method of Measuring and Recording (as tabulated by Hume et al., 1990)"
_OURS = "project choice (see note)"
# Anatomical limits in degrees: name -> (lower, upper, source). Flexion > 0 curls towards the palm, finger
# abduction > 0 moves towards the thumb side, thumb abduction > 0 is palmar abduction. The thesis cites
# Serra (2011) for its limits; that text was not available, so the values below come from the sources named.
# Note (thumb CMC flexion): AAOS gives 20 deg extension / 15 deg flexion measured from the anatomical position;
# the upper bound is raised to 45 deg so that opposition is reachable from the flat MANO-format rest thumb.
JOINT_LIMITS_DEG: dict[str, tuple[float, float, str]] = {
    "thumb_cmc_flex": (-20.0, 45.0, _AAOS + "; upper bound: " + _OURS),
    "thumb_cmc_abd": (0.0, 70.0, _AAOS),
    "thumb_mcp_flex": (0.0, 50.0, _AAOS),
    "thumb_ip_flex": (-20.0, 80.0, _AAOS),
    **{
        name: lim
        for f in FINGERS[1:]
        for name, lim in (
            (f"{f}_mcp_flex", (0.0, 90.0, _LIN2000)),
            (f"{f}_mcp_abd", (-15.0, 15.0, _LIN2000)),
            (f"{f}_pip_flex", (0.0, 110.0, _LIN2000)),
            (f"{f}_dip_flex", (0.0, 90.0, _LIN2000)),
        )
    },
}
# Thumb flexion target m = 0.85 (-r) + 0.55 n (ulnar across the palm, and palmar); see the module docstring.
_THUMB_FLEX_ULNAR, _THUMB_FLEX_PALMAR = 0.85, 0.55


def _limit_vectors() -> tuple[np.ndarray, np.ndarray]:
    lower = np.full(N_DOF, -np.inf)
    upper = np.full(N_DOF, np.inf)
    for i, name in enumerate(DOF_NAMES[6:], start=6):
        lo, hi, _ = JOINT_LIMITS_DEG[name]
        lower[i], upper[i] = math.radians(lo), math.radians(hi)
    return lower, upper


@dataclass
class SkeletonOutput:
    """Posed skeleton.

    Attributes:
        keypoints: ``(B, 21, 3)`` metres, project keypoint order.
        bone_rotations: ``(B, 20, 3, 3)`` global rotation ``G`` of each bone (maps rest-frame directions to posed
            directions; identical to the MANO-format LBS global joint rotation of the joint carrying the bone).
        bone_origins: ``(B, 20, 3)`` metres, posed start keypoint of each bone.
        joint_frames: ``(B, 21, 4, 4)`` rigid frame of each keypoint: origin = keypoint; columns of the rotation
            = posed outgoing bone direction (incoming for tips), flexion axis, and their cross product
            (wrist: middle-MCP direction, radial direction, their cross product).
    """

    keypoints: Tensor
    bone_rotations: Tensor
    bone_origins: Tensor
    joint_frames: Tensor


@dataclass
class ManoPose:
    """MANO-format pose parameters (inputs of :class:`hands.models.HandModel`).

    Attributes:
        global_orient: ``(B, 3)`` axis-angle, radians.
        pose: ``(B, 45)`` axis-angle of MANO joints 1..15 in MANO's native order, radians.
        transl: ``(B, 3)`` metres.
    """

    global_orient: Tensor
    pose: Tensor
    transl: Tensor


def joint_limit_energy(theta: Tensor, lower: Tensor, upper: Tensor) -> Tensor:
    """Joint-limit penalty ``E_lim`` (eq. 4.9): squared violation of ``[lower, upper]``, summed over DOF.

    Args:
        theta: ``(B, D)`` angles (radians; unlimited DOF have infinite bounds).
        lower: ``(D,)`` lower limits.
        upper: ``(D,)`` upper limits.

    Returns:
        ``(B,)`` energy in radians^2.
    """
    if theta.dim() != 2 or lower.shape != (theta.shape[1],) or upper.shape != (theta.shape[1],):
        raise ValueError(
            f"joint_limit_energy expects theta (B, D) and limits (D,), got {tuple(theta.shape)}, "
            f"{tuple(lower.shape)}, {tuple(upper.shape)}"
        )
    below = (lower - theta).clamp_min(0.0)
    above = (theta - upper).clamp_min(0.0)
    # inf bounds give 0 violation (clamp of -inf), no NaN since theta is finite
    return (below * below + above * above).sum(dim=1)


def _axis_rotation(axes: Tensor, angles: Tensor) -> Tensor:
    """Rotations about fixed unit axes (:func:`hands.models.rotations.axis_angle_to_matrix` of ``t a``).

    Args:
        axes: ``(N, 3)`` unit axes.
        angles: ``(B, N)`` radians.

    Returns:
        ``(B, N, 3, 3)``.
    """
    return axis_angle_to_matrix(axes * angles[..., None])


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(n < 1e-9):
        raise ValueError("degenerate direction (zero-length bone or parallel axes) in the rest skeleton")
    return v / n


def _orth(v: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Unit component of ``v`` orthogonal to the unit vector ``d`` (row-wise)."""
    return _unit(v - (v * d).sum(-1, keepdims=True) * d)


def skeleton_axes(rest_keypoints: np.ndarray, side: str = "right") -> dict[str, np.ndarray]:
    """Rest bone directions, lengths and joint axes from 21 rest keypoints (generic for any MANO-format hand).

    Args:
        rest_keypoints: ``(21, 3)`` metres.
        side: ``"right"`` or ``"left"`` (decides which side of the palm plane is palmar).

    Returns:
        dict with ``directions (20, 3)``, ``lengths (20,)``, ``flex_axes (5, 3, 3)`` (finger, joint level,
        xyz), ``abd_axes (5, 3)``, ``palm_frame (3, 3)`` (columns: wrist->middle MCP, radial, palmar normal)
        and ``rest_frames (21, 3, 3)`` (see :class:`SkeletonOutput`).
    """
    kp = np.asarray(rest_keypoints, dtype=np.float64)
    if kp.shape != (N_KEYPOINTS, 3):
        raise ValueError(f"skeleton_axes expects (21, 3) rest keypoints, got {kp.shape}")
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    parents = np.array([p for p, _ in BONES])
    children = np.array([c for _, c in BONES])
    vec = kp[children] - kp[parents]
    lengths = np.linalg.norm(vec, axis=-1)
    directions = _unit(vec)
    wrist, index_mcp, middle_mcp, pinky_mcp = kp[0], kp[5], kp[9], kp[17]
    # For a right hand, (index - wrist) x (pinky - wrist) points out of the palm (palmar side).
    normal = _unit(np.cross(index_mcp - wrist, pinky_mcp - wrist)) * (1.0 if side == "right" else -1.0)
    along = _orth(middle_mcp - wrist, normal)
    radial = _orth(index_mcp - pinky_mcp, normal)
    radial = _orth(radial, along)
    d = directions.reshape(5, 4, 3)[:, 1:]  # (5, 3, 3) articulated bones
    flex_target = np.broadcast_to(normal, d.shape).copy()
    thumb_m = _THUMB_FLEX_ULNAR * (-radial) + _THUMB_FLEX_PALMAR * normal
    flex_target[0] = thumb_m
    m = _orth(flex_target.reshape(-1, 3), d.reshape(-1, 3)).reshape(5, 3, 3)
    flex_axes = _unit(np.cross(d, m))
    d0 = d[:, 0]
    abd_target = np.broadcast_to(radial, (5, 3)).copy()
    # thumb: palmar direction orthogonal to its flexion target (palmar abduction)
    abd_target[0] = _orth(_orth(normal[None], m[0, 0][None]), d0[0][None])[0]
    abd_axes = _unit(np.cross(d0, _orth(abd_target, d0)))
    # rest frames per keypoint: outgoing bone of the articulated joints, incoming bone for the tips
    frames = np.zeros((N_KEYPOINTS, 3, 3))
    frames[0] = np.stack([along, radial, np.cross(along, radial)], axis=-1)
    for f in range(5):
        for level in range(4):
            k = 1 + 4 * f + level
            j = min(level, 2)
            x = d[f, j]
            y = flex_axes[f, j]
            frames[k] = np.stack([x, y, np.cross(x, y)], axis=-1)
    return {
        "directions": directions,
        "lengths": lengths,
        "flex_axes": flex_axes,
        "abd_axes": abd_axes,
        "palm_frame": np.stack([along, radial, normal], axis=-1),
        "rest_frames": frames,
    }


class BoneLengthPCA(torch.nn.Module):
    """Bone-length PCA (eqs. 3.1-3.2 / 4.1): ``b = b_avg + Phi' Lambda'^(1/2) alpha``.

    Buffers: ``mean (20,)`` metres, ``components (20, 20)`` (columns = unit principal directions, sorted by
    decreasing eigenvalue), ``eigenvalues (20,)`` m^2; ``n_components`` = K columns used by :meth:`lengths`.
    With the scaling by ``Lambda^(1/2)``, ``alpha ~ N(0, I)`` on the training distribution, so the bone prior
    is ``E_bone = |alpha|^2`` (eq. 4.8). ``alpha`` is the thesis' ``beta`` of eqs. 4.1/4.8, renamed so that it
    is not confused with MANO's shape ``betas``. K = 20 (all components, as in the thesis) is the default;
    the builtin hand has 10 shape betas, so only about 10 eigenvalues are non-negligible (bone lengths are
    nearly linear in betas) and the others add (almost) nothing to ``b``.
    """

    def __init__(self, mean: Tensor, components: Tensor, eigenvalues: Tensor, n_components: int = 20) -> None:
        super().__init__()
        d = mean.shape[0]
        if components.shape != (d, d) or eigenvalues.shape != (d,):
            raise ValueError(
                f"BoneLengthPCA expects mean (D,), components (D, D), eigenvalues (D,), got {tuple(mean.shape)}, "
                f"{tuple(components.shape)}, {tuple(eigenvalues.shape)}"
            )
        if not 1 <= n_components <= d:
            raise ValueError(f"n_components must be in [1, {d}], got {n_components}")
        self.n_components = int(n_components)
        self.register_buffer("mean", mean)
        self.register_buffer("components", components)
        self.register_buffer("eigenvalues", eigenvalues)

    @classmethod
    def fit(cls, samples: Tensor, n_components: int = 20) -> BoneLengthPCA:
        """PCA of bone-length samples (eq. 3.1: covariance with ``1 / (n - 1)``, then ``C = Phi Lambda Phi^T``).

        Args:
            samples: ``(N, 20)`` bone lengths in metres, ``N >= 2``.
            n_components: K principal components used by :meth:`lengths`.

        Returns:
            the fitted model (float64 buffers; call ``.to(dtype)`` to change). Component signs are fixed so
            that the largest-magnitude entry of each column is positive (deterministic output).
        """
        x = samples.detach().to(torch.float64)
        if x.dim() != 2 or x.shape[0] < 2:
            raise ValueError(f"BoneLengthPCA.fit expects (N >= 2, D) samples, got {tuple(x.shape)}")
        mean = x.mean(0)
        xc = x - mean
        cov = xc.T @ xc / (x.shape[0] - 1)  # eq. 3.1
        evals, evecs = torch.linalg.eigh(cov)
        order = torch.argsort(evals, descending=True)
        evals = evals[order].clamp_min(0.0)
        evecs = evecs[:, order]
        idx = evecs.abs().argmax(0)
        sign = torch.sign(evecs[idx, torch.arange(evecs.shape[1])])
        evecs = evecs * torch.where(sign == 0, torch.ones_like(sign), sign)
        return cls(mean, evecs, evals, n_components)

    @property
    def basis(self) -> Tensor:
        """``M_pca = Phi' Lambda'^(1/2)`` (eq. 4.1), ``(20, K)`` metres."""
        k = self.n_components
        return self.components[:, :k] * self.eigenvalues[:k].sqrt()

    def lengths(self, alpha: Tensor) -> Tensor:
        """Bone lengths from PCA coefficients (eq. 3.2 / 4.1).

        Args:
            alpha: ``(B, K)`` standard-normal coefficients.

        Returns:
            ``(B, 20)`` metres.
        """
        if alpha.dim() != 2 or alpha.shape[1] != self.n_components:
            raise ValueError(f"lengths expects alpha (B, {self.n_components}), got {tuple(alpha.shape)}")
        return self.mean + alpha @ self.basis.T

    def coefficients(self, lengths: Tensor) -> Tensor:
        """Least-squares inverse of :meth:`lengths` (exact when K = 20 and all eigenvalues are positive).

        Args:
            lengths: ``(B, 20)`` metres.

        Returns:
            ``(B, K)`` coefficients; directions with (numerically) zero variance get 0.
        """
        k = self.n_components
        ev = self.eigenvalues[:k]
        inv_sqrt = torch.where(ev > ev.max() * 1e-12, ev.clamp_min(1e-300).rsqrt(), torch.zeros_like(ev))
        return (lengths - self.mean) @ self.components[:, :k] * inv_sqrt

    def explained_variance_ratio(self) -> Tensor:
        """``(20,)`` eigenvalues divided by their sum."""
        return self.eigenvalues / self.eigenvalues.sum().clamp_min(1e-30)


class Skeleton(torch.nn.Module):
    """Kinematic hand skeleton with named 1-/2-DOF joints, anatomical limits and a bone-length PCA.

    Build it with :meth:`from_hand_model` (or :meth:`load`). Buffers (float, metres / radians):
    ``rest_keypoints (21, 3)``, ``rest_directions (20, 3)``, ``rest_lengths (20,)``, ``flex_axes (5, 3, 3)``,
    ``abd_axes (5, 3)``, ``rest_frames (21, 3, 3)``, ``lower (26,)``, ``upper (26,)``; submodule
    ``bone_pca`` (:class:`BoneLengthPCA`).
    """

    def __init__(
        self,
        rest_keypoints: np.ndarray | Tensor,
        bone_pca: BoneLengthPCA | None = None,
        side: str = "right",
        model_id: str = "",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        kp = rest_keypoints.detach().cpu().numpy() if isinstance(rest_keypoints, Tensor) else rest_keypoints
        kp = np.asarray(kp, dtype=np.float64)
        axes = skeleton_axes(kp, side)
        self.side = side
        self.model_id = model_id
        lower, upper = _limit_vectors()

        def buf(name: str, value: np.ndarray) -> None:
            self.register_buffer(name, torch.as_tensor(np.ascontiguousarray(value), dtype=dtype))

        buf("rest_keypoints", kp)
        buf("rest_directions", axes["directions"])
        buf("rest_lengths", axes["lengths"])
        buf("flex_axes", axes["flex_axes"])
        buf("abd_axes", axes["abd_axes"])
        buf("rest_frames", axes["rest_frames"])
        buf("lower", lower)
        buf("upper", upper)
        if bone_pca is None:
            # degenerate PCA around the rest lengths (no shape variation known)
            d = N_BONES
            bone_pca = BoneLengthPCA(
                torch.as_tensor(axes["lengths"]), torch.eye(d, dtype=torch.float64), torch.zeros(d, dtype=torch.float64)
            )
        self.bone_pca = bone_pca.to(dtype)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_hand_model(
        cls, model: torch.nn.Module, n_samples: int = 10_000, n_components: int = 20, seed: int = 0
    ) -> Skeleton:
        """Skeleton whose rest pose is the model's rest keypoints at ``betas = 0``, with a bone-length PCA.

        The PCA (eq. 4.1) is fitted to the bone lengths of ``n_samples`` hands with ``betas ~ N(0, I)``
        (thesis: 10,000 samples of MANO's shape space), drawn from a ``torch.Generator`` seeded with ``seed``.
        Keypoints are the model's 21 keypoints at zero pose (computed from ``n_betas + 1`` model evaluations,
        exact because they are affine in ``betas`` there).

        Args:
            model: a :class:`hands.models.HandModel` (MANO-format; anything with the same call signature).
            n_samples: number of shape samples.
            n_components: K principal components (default 20 = all, as in the thesis).
            seed: generator seed.

        Returns:
            the skeleton, in the model's dtype.
        """
        dtype = model_dtype(model)
        n_betas = _num_betas(model)
        with torch.no_grad():
            # At zero pose a MANO-format model's keypoints are affine in betas (shape blend shapes, a linear
            # joint regressor, identity skinning), so n_betas + 1 evaluations give them for any betas exactly.
            basis_betas = torch.cat([torch.zeros(1, n_betas), torch.eye(n_betas)]).to(dtype)
            kp_basis = model(betas=basis_betas).keypoints.to(torch.float64)
            rest = kp_basis[0]
            kp_dirs = (kp_basis[1:] - rest).reshape(n_betas, -1)
            gen = torch.Generator().manual_seed(seed)
            betas = torch.randn(n_samples, n_betas, generator=gen, dtype=torch.float64)
            kp = (rest.reshape(1, -1) + betas @ kp_dirs).reshape(n_samples, N_KEYPOINTS, 3)
        pca = BoneLengthPCA.fit(bone_lengths(kp), n_components)
        side = str(getattr(model, "side", None) or getattr(getattr(model, "data", None), "side", "right"))
        model_id = str(getattr(getattr(model, "data", None), "id", ""))
        return cls(rest, pca, side=side, model_id=model_id, dtype=dtype)

    def save(self, path: str | Path) -> None:
        """Write the skeleton (rest keypoints, side, model id and the PCA) to an ``.npz`` file."""
        pca = self.bone_pca
        np.savez(
            path,
            version=np.array(_FILE_VERSION),
            rest_keypoints=self.rest_keypoints.detach().cpu().double().numpy(),
            side=np.array(self.side),
            model_id=np.array(self.model_id),
            pca_mean=pca.mean.detach().cpu().double().numpy(),
            pca_components=pca.components.detach().cpu().double().numpy(),
            pca_eigenvalues=pca.eigenvalues.detach().cpu().double().numpy(),
            pca_n_components=np.array(pca.n_components),
        )

    @classmethod
    def load(cls, path: str | Path, dtype: torch.dtype = torch.float32) -> Skeleton:
        """Read a skeleton written by :meth:`save`.

        Raises:
            ModelFileError: if the file is missing, unreadable or malformed (one line naming the file).
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as f:
                data = {k: f[k] for k in f.files}
        except FileNotFoundError:
            raise ModelFileError(f"{path}: skeleton file not found") from None
        except Exception as exc:  # zip/npy corruption
            raise ModelFileError(f"{path}: not a readable skeleton .npz file ({type(exc).__name__})") from None
        shapes = {
            "rest_keypoints": (21, 3),
            "pca_mean": (20,),
            "pca_components": (20, 20),
            "pca_eigenvalues": (20,),
        }
        for key, shape in shapes.items():
            if key not in data:
                raise ModelFileError(f"{path}: skeleton file lacks the array '{key}'")
            if data[key].shape != shape or not np.all(np.isfinite(data[key])):
                raise ModelFileError(f"{path}: '{key}' must be finite with shape {shape}, got {data[key].shape}")
        side = str(data.get("side", "right"))
        k = int(data.get("pca_n_components", 20))
        if side not in ("right", "left") or not 1 <= k <= 20:
            raise ModelFileError(f"{path}: bad side {side!r} or pca_n_components {k}")
        pca = BoneLengthPCA(
            torch.as_tensor(data["pca_mean"]),
            torch.as_tensor(data["pca_components"]),
            torch.as_tensor(data["pca_eigenvalues"]),
            k,
        )
        return cls(data["rest_keypoints"], pca, side=side, model_id=str(data.get("model_id", "")), dtype=dtype)

    # ------------------------------------------------------------------ kinematics
    def local_rotations(self, theta: Tensor) -> Tensor:
        """Local joint rotations ``L`` of the 15 articulating joints, in the rest frame.

        Args:
            theta: ``(B, 26)`` pose (only ``theta[:, 6:]`` is used).

        Returns:
            ``(B, 5, 3, 3, 3)``: finger (thumb..pinky), joint level (base, middle, distal), 3x3 rotation.
        """
        _check_theta(theta)
        art = theta[:, 6:].reshape(-1, 5, 4)
        flex = self.flex_axes.to(theta.dtype)
        r_abd = _axis_rotation(self.abd_axes.to(theta.dtype), art[..., 1])
        l0 = r_abd @ _axis_rotation(flex[:, 0], art[..., 0])
        l1 = _axis_rotation(flex[:, 1], art[..., 2])
        l2 = _axis_rotation(flex[:, 2], art[..., 3])
        return torch.stack([l0, l1, l2], dim=2)

    def forward(self, theta: Tensor, bone_lengths: Tensor | None = None) -> SkeletonOutput:
        """Forward kinematics ``F(theta, b)`` (eqs. 3.3-3.4).

        Args:
            theta: ``(B, 26)`` pose: Euler XYZ global rotation (rad), wrist translation (m), 20 angles (rad).
            bone_lengths: ``(B, 20)`` metres; the rest lengths if None.

        Returns:
            :class:`SkeletonOutput` with keypoints ``(B, 21, 3)`` metres and the bone/joint frames.
        """
        _check_theta(theta)
        b = theta.shape[0]
        if bone_lengths is None:
            bone_lengths = self.rest_lengths.to(theta.dtype).expand(b, N_BONES)
        if bone_lengths.shape != (b, N_BONES):
            raise ValueError(f"bone_lengths must be ({b}, 20), got {tuple(bone_lengths.shape)}")
        r_g = euler_to_matrix(theta[:, 0:3], EULER_CONVENTION)  # (B, 3, 3)
        wrist = theta[:, 3:6]
        local = self.local_rotations(theta)  # (B, 5, 3, 3, 3)
        g = [r_g[:, None].expand(b, 5, 3, 3)]
        for level in range(3):
            g.append(g[-1] @ local[:, :, level])
        rot = torch.stack(g, dim=2)  # (B, 5, 4, 3, 3) global rotation of each bone
        d = self.rest_directions.to(theta.dtype).reshape(5, 4, 3, 1)
        vec = (rot @ d)[..., 0] * bone_lengths.reshape(b, 5, 4, 1)
        finger_kp = wrist[:, None, None] + torch.cumsum(vec, dim=2)  # (B, 5, 4, 3)
        keypoints = torch.cat([wrist[:, None], finger_kp.reshape(b, 20, 3)], dim=1)
        origins = torch.cat([wrist[:, None, None].expand(b, 5, 1, 3), finger_kp[:, :, :3]], dim=2)
        bone_rot = rot.reshape(b, N_BONES, 3, 3)
        # joint frames: wrist uses R_g; keypoint (f, l) uses the bone leaving it (tips: the bone ending there)
        frame_rot = torch.cat([r_g[:, None], rot[:, :, [1, 2, 3, 3]].reshape(b, 20, 3, 3)], dim=1)
        frame_rot = frame_rot @ self.rest_frames.to(theta.dtype)
        frames = torch.zeros(b, N_KEYPOINTS, 4, 4, dtype=theta.dtype, device=theta.device)
        frames[:, :, :3, :3] = frame_rot
        frames[:, :, :3, 3] = keypoints
        frames[:, :, 3, 3] = 1.0
        return SkeletonOutput(keypoints, bone_rot, origins.reshape(b, N_BONES, 3), frames)

    # ------------------------------------------------------------------ priors, sampling
    def limit_energy(self, theta: Tensor) -> Tensor:
        """``E_lim`` (eq. 4.9) of ``theta (B, 26)`` -> ``(B,)`` rad^2 (the 6 global DOF are unlimited)."""
        _check_theta(theta)
        return joint_limit_energy(theta, self.lower.to(theta.dtype), self.upper.to(theta.dtype))

    def sample_articulation(self, batch: int, generator: torch.Generator | None = None) -> Tensor:
        """Uniform random articulation inside the joint limits, identity global rotation, zero translation.

        Args:
            batch: B.
            generator: optional torch generator (CPU) for reproducibility.

        Returns:
            ``(B, 26)`` pose.
        """
        dtype = self.lower.dtype
        u = torch.rand(batch, N_DOF - 6, generator=generator, dtype=dtype).to(self.lower.device)
        lo, hi = self.lower[6:], self.upper[6:]
        theta = torch.zeros(batch, N_DOF, dtype=dtype, device=self.lower.device)
        theta[:, 6:] = lo + u * (hi - lo)
        return theta

    # ------------------------------------------------------------------ MANO-format pose
    def to_mano_pose(self, theta: Tensor, rest_wrist: Tensor | None = None) -> ManoPose:
        """Map a 26-DOF skeleton pose to MANO-format axis-angle parameters.

        The MANO joint carrying bone ``(f, l)`` gets the local rotation ``L_{f,l-1}`` (the same rotation in the
        rest frame), the root gets ``R_g`` and ``transl = wrist - J_0``, so the MANO-format model's joints equal
        the skeleton's keypoints at the rest bone lengths (fingertips agree up to the pose correctives).

        Args:
            theta: ``(B, 26)`` pose.
            rest_wrist: ``(B, 3)`` or ``(3,)`` the model's rest wrist joint ``J_0`` for the betas used;
                default: the skeleton's rest wrist (``betas = 0``).

        Returns:
            :class:`ManoPose` with ``pose (B, 45)`` in MANO joint order (pass it with the model's axis-angle
            pose space and a flat hand mean, i.e. ``pose = 0`` is the rest pose).
        """
        _check_theta(theta)
        b = theta.shape[0]
        # compose 2-DOF rotations as quaternions (exact, no log of a matrix needed)
        art = theta[:, 6:].reshape(b, 5, 4)
        flex = self.flex_axes.to(theta.dtype)
        aa_flex0 = flex[:, 0] * art[..., 0:1]
        aa_abd = self.abd_axes.to(theta.dtype) * art[..., 1:2]
        q = _quat_mul(axis_angle_to_quaternion(aa_abd), axis_angle_to_quaternion(aa_flex0))
        aa0 = quaternion_to_axis_angle(q)  # (B, 5, 3)
        aa1 = flex[:, 1] * art[..., 2:3]
        aa2 = flex[:, 2] * art[..., 3:4]
        per_joint = torch.stack([aa0, aa1, aa2], dim=2).reshape(b, 15, 3)  # keypoint order (f, level)
        pose = torch.zeros(b, 16, 3, dtype=theta.dtype, device=theta.device)
        for kp_index, mano_j in enumerate(KP21_FROM_MANO16):
            f, level = divmod(kp_index - 1, 4)
            if mano_j > 0:
                pose[:, mano_j] = per_joint[:, 3 * f + level]
        r_g = euler_to_matrix(theta[:, 0:3], EULER_CONVENTION)
        global_orient = matrix_to_axis_angle(r_g)
        j0 = self.rest_keypoints[0].to(theta.dtype) if rest_wrist is None else rest_wrist.to(theta.dtype)
        transl = theta[:, 3:6] - j0
        return ManoPose(global_orient, pose[:, 1:].reshape(b, 45), transl)


def _quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product of ``(..., 4)`` quaternions ``(w, x, y, z)``: rotation ``a`` after ``b``."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def _check_theta(theta: Tensor) -> None:
    if not isinstance(theta, Tensor) or theta.dim() != 2 or theta.shape[1] != N_DOF:
        shape = tuple(theta.shape) if isinstance(theta, Tensor) else type(theta).__name__
        raise ValueError(f"theta must be (B, 26) (Euler XYZ rotation, translation, 20 angles), got {shape}")


def model_dtype(model: torch.nn.Module) -> torch.dtype:
    """Floating dtype of a hand model's buffers (float32 if it has none)."""
    for t in model.buffers():
        if t.dtype.is_floating_point:
            return t.dtype
    return torch.float32


def _num_betas(model: torch.nn.Module) -> int:
    for name in ("num_betas", "n_betas"):
        if hasattr(model, name):
            return int(getattr(model, name))
    data = getattr(model, "data", None)
    if data is not None and getattr(data, "shapedirs", None) is not None:
        return int(np.asarray(data.shapedirs).shape[-1])
    shapedirs = getattr(model, "shapedirs", None)
    if shapedirs is not None:
        return int(shapedirs.shape[-1])
    return 10
