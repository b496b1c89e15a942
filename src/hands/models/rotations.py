"""Rotation representations and conversions, batched over any leading dimensions (torch).

Conventions (used everywhere in ``hands``):

* Rotation matrices ``R`` of shape ``(..., 3, 3)`` act on column vectors: ``x' = R @ x``.
* Axis-angle ``(..., 3)``: direction = rotation axis, norm = angle in radians (right-hand rule).
  This is MANO's pose format.
* Quaternions ``(..., 4)`` are ``(w, x, y, z)`` (scalar first), unit norm.
* 6D ``(..., 6)`` is the first two COLUMNS of ``R`` concatenated, ``[R[:, 0], R[:, 1]]`` (Zhou et al., 2019,
  "On the continuity of rotation representations"); mapped back with Gram-Schmidt. Used by networks (thesis
  Sec. 5.5: ``theta in R^{16 x 3 x 2}``).
* Euler angles ``(..., 3)`` in radians, INTRINSIC Tait-Bryan sequences: ``"XYZ"`` (default) means rotate about
  x, then about the new y, then about the new z, i.e. ``R = Rx(a) @ Ry(b) @ Rz(c)`` for angles ``(a, b, c)``.
  This is scipy's upper-case convention (``Rotation.from_euler("XYZ", ...)``). Used only for the chapter-4
  skeleton's global rotation.
* Left hands are mirrored right hands: ``x -> -x``; a rotation transforms as ``M R M`` with
  ``M = diag(-1, 1, 1)`` (:func:`conjugate_mirror`), an axis-angle as ``(wx, -wy, -wz)`` (:func:`mirror_axis_angle`).

All functions are differentiable; conversions to matrices are smooth everywhere (including angle 0), and the
conversions from matrices are numerically stable near angle 0 and near pi.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = [
    "axis_angle_to_matrix",
    "axis_angle_left_jacobian",
    "matrix_to_axis_angle",
    "axis_angle_to_quaternion",
    "quaternion_to_axis_angle",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "rotation_6d_to_matrix",
    "matrix_to_rotation_6d",
    "euler_to_matrix",
    "matrix_to_euler",
    "skew",
    "conjugate_mirror",
    "mirror_axis_angle",
    "EULER_CONVENTIONS",
]

# Intrinsic Tait-Bryan sequences supported by euler_to_matrix / matrix_to_euler.
EULER_CONVENTIONS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")

# Below this squared angle the Taylor expansions are used (error ~theta^6 < 1e-18).
_SMALL_ANGLE2 = 1e-6


def _check_last(x: Tensor, shape: tuple[int, ...], name: str) -> None:
    if not isinstance(x, Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if tuple(x.shape[x.dim() - len(shape) :]) != shape or x.dim() < len(shape):
        want = ", ".join(["..."] + [str(s) for s in shape])
        raise ValueError(f"{name}: expected shape ({want}), got {tuple(x.shape)}")


def skew(v: Tensor) -> Tensor:
    """Cross-product matrix ``[v]_x`` such that ``[v]_x @ u == cross(v, u)``.

    Args:
        v: ``(..., 3)``.

    Returns:
        ``(..., 3, 3)``.
    """
    _check_last(v, (3,), "v")
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*v.shape[:-1], 3, 3)


def axis_angle_to_matrix(axis_angle: Tensor) -> Tensor:
    """Rodrigues' formula ``R = I + sin(t)/t [w]_x + (1 - cos t)/t^2 [w]_x^2`` with ``t = |w|``.

    Evaluated as ``R = cos(t) I + a [w]_x + b w w^T`` with ``a = sin(t)/t = sinc(t/pi)`` and
    ``b = (1 - cos t)/t^2 = 2 sin^2(t/2)/t^2 = sinc(t/(2 pi))^2 / 2`` (no cancellation), ``cos t = 1 - b t^2``.
    Smooth at ``w = 0`` with exact derivatives there (``sinc`` is smooth; ``t = sqrt(t^2 + tiny)`` with a
    ``tiny`` below every representable ``t^2`` that matters keeps ``dt/dw`` finite), no branch.

    Args:
        axis_angle: ``(..., 3)`` axis-angle in radians.

    Returns:
        ``(..., 3, 3)`` rotation matrices.

    Example:
        >>> R = axis_angle_to_matrix(torch.tensor([0.0, 0.0, torch.pi / 2]))
        >>> torch.allclose(R @ torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.0, 1.0, 0.0]), atol=1e-6)
        True
    """
    _check_last(axis_angle, (3,), "axis_angle")
    # the coefficients (a, b) of all rotations in one (..., 2) tensor, c I + a [w]_x as one small matmul,
    # b w w^T as one fused multiply-add: ~12 tensor operations for any number of rotations
    w = axis_angle
    t2 = (w * w).sum(-1, keepdim=True)  # (..., 1)
    c = _coeffs(w)
    # the tiny offset under the root (no-op in the last bit for t^2 >= 1e-20) keeps dt/dw = w/t finite at w = 0
    s = torch.sinc(torch.sqrt(t2 + c[0]) * c[1])
    ab = s * torch.addcmul(c[2], s, c[3])
    b = ab[..., 1:]
    lin = (
        torch.cat([torch.addcmul(c[5], b, t2, value=-1.0), ab[..., :1] * w], dim=-1) @ c[4]
    )  # c = 1 - b t^2  # (..., 9): c I + a [w]_x, row-major
    bw = b * w
    return torch.addcmul(lin.reshape(*w.shape[:-1], 3, 3), bw[..., :, None], w[..., None, :])


def axis_angle_left_jacobian(axis_angle: Tensor) -> Tensor:
    """The left Jacobian of SO(3) at ``w``: ``J_l = I + (1 - cos t)/t^2 [w]_x + (t - sin t)/t^3 [w]_x^2``.

    It turns a change of the axis-angle into the rotation's change as a left (world-side) angular velocity:
    ``d R(w) / d w_i = [J_l(w) e_i]_x R(w)``, i.e. ``R(w + dw) ~ Exp(J_l(w) dw) R(w)`` (Barfoot, "State
    Estimation for Robotics", eq. 7.86). The analytic Jacobians of the hand model use it
    (:meth:`hands.papers.rgb2hands.energies.StackedPoser.jacobian`). The coefficients are evaluated in float64
    (a Taylor series below ``t^2 = 1e-2``: no cancellation) and returned in the input's dtype.

    Args:
        axis_angle: ``(..., 3)`` axis-angle in radians.

    Returns:
        ``(..., 3, 3)``.

    Example:
        >>> bool(torch.allclose(axis_angle_left_jacobian(torch.zeros(3)), torch.eye(3)))
        True
    """
    _check_last(axis_angle, (3,), "axis_angle")
    w64 = axis_angle.to(torch.float64)
    t2 = (w64 * w64).sum(-1, keepdim=True)[..., None]  # (..., 1, 1)
    small = t2 < 1e-2
    t2s = torch.where(small, torch.ones_like(t2), t2)
    t = torch.sqrt(t2s)
    a_big = (1.0 - torch.cos(t)) / t2s
    b_big = (t - torch.sin(t)) / (t2s * t)
    a_small = 0.5 - t2 / 24.0 + t2 * t2 / 720.0 - t2**3 / 40320.0
    b_small = 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0 - t2**3 / 362880.0
    a = torch.where(small, a_small, a_big)
    b = torch.where(small, b_small, b_big)
    k = skew(w64)
    eye = torch.eye(3, dtype=torch.float64, device=axis_angle.device)
    return (eye + a * k + b * (k @ k)).to(axis_angle.dtype)


_CONST_CACHE: dict[tuple[torch.dtype, torch.device], tuple[Tensor, ...]] = {}
_TINY = {torch.float64: 1e-40, torch.float32: 1e-30}


def _rodrigues_basis() -> list[list[float]]:
    # rows: coefficient of c, a w_x, a w_y, a w_z in the 9 row-major entries of c I + a [w]_x
    basis = [[0.0] * 9 for _ in range(4)]
    for i in (0, 4, 8):
        basis[0][i] = 1.0
    for comp, entries in ((1, ((7, 1.0), (5, -1.0))), (2, ((2, 1.0), (6, -1.0))), (3, ((3, 1.0), (1, -1.0)))):
        for i, v in entries:
            basis[comp][i] = v
    return basis


def _coeffs(like: Tensor) -> tuple[Tensor, ...]:
    """Constants of :func:`axis_angle_to_matrix` in like's dtype/device (made once, outside inference mode)."""
    key = (like.dtype, like.device)
    out = _CONST_CACHE.get(key)
    if out is None:
        with torch.inference_mode(False):

            def mk(v):
                return torch.tensor(v, dtype=like.dtype, device=like.device)

            out = _CONST_CACHE[key] = (
                mk(_TINY[like.dtype] if like.dtype in _TINY else 1e-30),
                mk([1.0 / math.pi, 0.5 / math.pi]),  # sinc arguments
                mk([1.0, 0.0]),  # (a, b) = s * (D + C s): a = s0, b = s1^2 / 2
                mk([0.0, 0.5]),
                mk(_rodrigues_basis()),  # (4, 9)
                mk(1.0),
            )
    return out


def axis_angle_to_quaternion(axis_angle: Tensor) -> Tensor:
    """Axis-angle to unit quaternion ``(cos(t/2), sin(t/2) w/t)``.

    Args:
        axis_angle: ``(..., 3)`` radians.

    Returns:
        ``(..., 4)`` quaternion ``(w, x, y, z)``.
    """
    _check_last(axis_angle, (3,), "axis_angle")
    t2 = (axis_angle * axis_angle).sum(-1, keepdim=True)
    small = t2 < _SMALL_ANGLE2
    t = torch.sqrt(torch.where(small, torch.ones_like(t2), t2))
    # sin(t/2)/t = 1/2 - t^2/48 + t^4/3840
    s = torch.where(small, 0.5 - t2 / 48.0 + t2 * t2 / 3840.0, torch.sin(0.5 * t) / t)
    w = torch.where(small, 1.0 - t2 / 8.0 + t2 * t2 / 384.0, torch.cos(0.5 * t))
    return torch.cat([w, s * axis_angle], dim=-1)


def quaternion_to_axis_angle(quaternion: Tensor) -> Tensor:
    """Unit quaternion to axis-angle with angle in ``[0, pi]``.

    Uses ``t = 2 atan2(|v|, w)`` (after flipping ``q`` to ``w >= 0``), which is stable near 0 and near pi.
    The input is normalised first.

    Args:
        quaternion: ``(..., 4)`` ``(w, x, y, z)``.

    Returns:
        ``(..., 3)`` axis-angle in radians.
    """
    _check_last(quaternion, (4,), "quaternion")
    q = quaternion / quaternion.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    q = torch.where(q[..., :1] < 0, -q, q)
    w, v = q[..., :1], q[..., 1:]
    n2 = (v * v).sum(-1, keepdim=True)
    small = n2 < _SMALL_ANGLE2
    n = torch.sqrt(torch.where(small, torch.ones_like(n2), n2))
    # 2 atan2(n, w) / n ~= 2/w - (2/3) n^2 / w^3 for small n (w ~ 1 there)
    w_safe = torch.where(small, w, torch.ones_like(w))
    factor = torch.where(small, 2.0 / w_safe - (2.0 / 3.0) * n2 / w_safe**3, 2.0 * torch.atan2(n, w) / n)
    return factor * v


def quaternion_to_matrix(quaternion: Tensor) -> Tensor:
    """Quaternion to rotation matrix (the input is normalised first).

    Args:
        quaternion: ``(..., 4)`` ``(w, x, y, z)``.

    Returns:
        ``(..., 3, 3)``.
    """
    _check_last(quaternion, (4,), "quaternion")
    w, x, y, z = quaternion.unbind(-1)
    s = 2.0 / (quaternion * quaternion).sum(-1).clamp_min(1e-12)
    m = [
        1 - s * (y * y + z * z),
        s * (x * y - z * w),
        s * (x * z + y * w),
        s * (x * y + z * w),
        1 - s * (x * x + z * z),
        s * (y * z - x * w),
        s * (x * z - y * w),
        s * (y * z + x * w),
        1 - s * (x * x + y * y),
    ]
    return torch.stack(m, dim=-1).reshape(*quaternion.shape[:-1], 3, 3)


def matrix_to_quaternion(matrix: Tensor) -> Tensor:
    """Rotation matrix to unit quaternion with ``w >= 0`` (Shepperd's method).

    Four candidate quaternions are formed (each divided by one of ``4|w|, 4|x|, 4|y|, 4|z|``) and the
    best-conditioned one (largest denominator, always ``>= 1``) is kept, so the result is stable for every
    angle including pi.

    Args:
        matrix: ``(..., 3, 3)`` rotation matrices.

    Returns:
        ``(..., 4)`` quaternion ``(w, x, y, z)``.
    """
    _check_last(matrix, (3, 3), "matrix")
    m = matrix.reshape(*matrix.shape[:-2], 9)
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m.unbind(-1)
    four_sq = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], dim=-1)
    # clamp before sqrt keeps gradients of the discarded candidates finite (they are multiplied by 0)
    q_abs = torch.sqrt(four_sq.clamp_min(1e-12))
    cand = torch.stack(
        [
            torch.stack([q_abs[..., 0] ** 2, m21 - m12, m02 - m20, m10 - m01], dim=-1),
            torch.stack([m21 - m12, q_abs[..., 1] ** 2, m10 + m01, m02 + m20], dim=-1),
            torch.stack([m02 - m20, m10 + m01, q_abs[..., 2] ** 2, m12 + m21], dim=-1),
            torch.stack([m10 - m01, m20 + m02, m21 + m12, q_abs[..., 3] ** 2], dim=-1),
        ],
        dim=-2,
    )  # (..., 4 candidates, 4)
    cand = cand / (2.0 * q_abs[..., None].clamp_min(0.1))
    idx = q_abs.argmax(dim=-1)[..., None, None].expand(*q_abs.shape[:-1], 1, 4)
    q = torch.gather(cand, -2, idx).squeeze(-2)
    return torch.where(q[..., :1] < 0, -q, q)


def matrix_to_axis_angle(matrix: Tensor) -> Tensor:
    """Rotation matrix to axis-angle with angle in ``[0, pi]`` (via :func:`matrix_to_quaternion`).

    Stable near angle 0 (no division by ``sin t``) and near pi (no ``arccos`` of a value near -1). At exactly
    pi the sign of the axis is arbitrary (both represent the same rotation).

    Args:
        matrix: ``(..., 3, 3)``.

    Returns:
        ``(..., 3)`` radians.

    Example:
        >>> aa = torch.tensor([[0.3, -0.2, 0.1], [0.0, 0.0, 0.0]], dtype=torch.float64)
        >>> torch.allclose(matrix_to_axis_angle(axis_angle_to_matrix(aa)), aa, atol=1e-12)
        True
    """
    return quaternion_to_axis_angle(matrix_to_quaternion(matrix))


def rotation_6d_to_matrix(rot6d: Tensor, eps: float = 1e-8) -> Tensor:
    """6D representation (first two columns of R) to a rotation matrix by Gram-Schmidt (Zhou et al., 2019).

    ``b1 = a1/|a1|``, ``b2 = normalise(a2 - (b1.a2) b1)``, ``b3 = b1 x b2``, ``R = [b1 b2 b3]`` (columns).

    Args:
        rot6d: ``(..., 6)``: ``rot6d[..., :3]`` is the first column ``a1``, ``rot6d[..., 3:]`` the second ``a2``.
            Need not be orthonormal; ``a1`` and ``a2`` must not be parallel.
        eps: floor on the norms (avoids division by zero for degenerate inputs).

    Returns:
        ``(..., 3, 3)`` rotation matrices.

    Example:
        >>> R = axis_angle_to_matrix(torch.tensor([0.1, 0.2, -0.3], dtype=torch.float64))
        >>> torch.allclose(rotation_6d_to_matrix(matrix_to_rotation_6d(R)), R, atol=1e-12)
        True
        >>> rotation_6d_to_matrix(torch.tensor([2.0, 0.0, 0.0, 1.0, 1.0, 0.0]))  # orthonormalised
        tensor([[1., 0., 0.],
                [0., 1., 0.],
                [0., 0., 1.]])
    """
    _check_last(rot6d, (6,), "rot6d")
    a1, a2 = rot6d[..., :3], rot6d[..., 3:]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(eps)
    u2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = u2 / u2.norm(dim=-1, keepdim=True).clamp_min(eps)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rotation_6d(matrix: Tensor) -> Tensor:
    """Rotation matrix to the 6D representation ``[R[:, 0], R[:, 1]]`` (first two columns).

    Args:
        matrix: ``(..., 3, 3)``.

    Returns:
        ``(..., 6)``.
    """
    _check_last(matrix, (3, 3), "matrix")
    return torch.cat([matrix[..., :, 0], matrix[..., :, 1]], dim=-1)


def _elementary(axis: int, angle: Tensor) -> Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    o, i = torch.zeros_like(angle), torch.ones_like(angle)
    if axis == 0:
        m = [i, o, o, o, c, -s, o, s, c]
    elif axis == 1:
        m = [c, o, s, o, i, o, -s, o, c]
    else:
        m = [c, -s, o, s, c, o, o, o, i]
    return torch.stack(m, dim=-1).reshape(*angle.shape, 3, 3)


def _parse_convention(convention: str) -> tuple[int, int, int, float]:
    if convention not in EULER_CONVENTIONS:
        raise ValueError(f"convention: expected one of {EULER_CONVENTIONS} (intrinsic Tait-Bryan), got {convention!r}")
    i, j, k = ("XYZ".index(c) for c in convention)
    sign = 1.0 if (j - i) % 3 == 1 else -1.0  # +1 for cyclic sequences (XYZ, YZX, ZXY)
    return i, j, k, sign


def euler_to_matrix(angles: Tensor, convention: str = "XYZ") -> Tensor:
    """Intrinsic Tait-Bryan Euler angles to a rotation matrix.

    For ``convention = "XYZ"`` and ``angles = (a, b, c)``: ``R = Rx(a) @ Ry(b) @ Rz(c)`` (rotate about x, then
    about the rotated y, then about the twice-rotated z). Matches ``scipy.spatial.transform.Rotation.from_euler``
    with the same upper-case string.

    Args:
        angles: ``(..., 3)`` radians, in the order of ``convention``.
        convention: one of :data:`EULER_CONVENTIONS`.

    Returns:
        ``(..., 3, 3)``.

    Example:
        >>> R = euler_to_matrix(torch.tensor([torch.pi / 2, 0.0, 0.0]))  # 90 degrees about x: y -> z
        >>> torch.allclose(R @ torch.tensor([0.0, 1.0, 0.0]), torch.tensor([0.0, 0.0, 1.0]), atol=1e-6)
        True
    """
    _check_last(angles, (3,), "angles")
    i, j, k, _ = _parse_convention(convention)
    r = [_elementary(ax, angles[..., n]) for n, ax in enumerate((i, j, k))]
    return r[0] @ r[1] @ r[2]


def matrix_to_euler(matrix: Tensor, convention: str = "XYZ", eps: float = 1e-7) -> Tensor:
    """Rotation matrix to intrinsic Tait-Bryan Euler angles (inverse of :func:`euler_to_matrix`).

    The middle angle is in ``[-pi/2, pi/2]``, the others in ``(-pi, pi]``. In gimbal lock (middle angle
    ``+-pi/2``, i.e. ``cos(b) < eps``) the third angle is set to 0 and the first absorbs the rotation.

    Args:
        matrix: ``(..., 3, 3)``.
        convention: one of :data:`EULER_CONVENTIONS`.
        eps: gimbal-lock threshold on ``cos`` of the middle angle.

    Returns:
        ``(..., 3)`` radians.
    """
    _check_last(matrix, (3, 3), "matrix")
    i, j, k, s = _parse_convention(convention)
    # R = R_i(a) R_j(b) R_k(c):  R[i,k] = s sin b,  R[j,k] = -s sin a cos b,  R[k,k] = cos a cos b,
    #                            R[i,j] = -s cos b sin c,  R[i,i] = cos b cos c.
    cos_b = torch.sqrt(matrix[..., i, i] ** 2 + matrix[..., i, j] ** 2)
    b = torch.atan2(s * matrix[..., i, k], cos_b)
    locked = cos_b < eps
    a = torch.atan2(-s * matrix[..., j, k], matrix[..., k, k])
    c = torch.atan2(-s * matrix[..., i, j], matrix[..., i, i])
    # gimbal lock, c := 0: column j of R equals R_i(a) e_j = cos a e_j + s sin a e_k
    a_locked = torch.atan2(s * matrix[..., k, j], matrix[..., j, j])
    a = torch.where(locked, a_locked, a)
    c = torch.where(locked, torch.zeros_like(c), c)
    return torch.stack([a, b, c], dim=-1)


def conjugate_mirror(matrix: Tensor) -> Tensor:
    """Mirror a rotation across the x = 0 plane: ``M R M`` with ``M = diag(-1, 1, 1)``.

    Turns a right-hand joint rotation into the matching left-hand one (and back; it is an involution).

    Args:
        matrix: ``(..., 3, 3)``.

    Returns:
        ``(..., 3, 3)``.
    """
    _check_last(matrix, (3, 3), "matrix")
    sign = matrix.new_tensor([[1.0, -1.0, -1.0], [-1.0, 1.0, 1.0], [-1.0, 1.0, 1.0]])
    return matrix * sign


def mirror_axis_angle(axis_angle: Tensor) -> Tensor:
    """Axis-angle counterpart of :func:`conjugate_mirror`: ``(wx, wy, wz) -> (wx, -wy, -wz)``.

    Since ``M R(w) M = R(det(M) M w)``. Works on any ``(..., 3k)`` stack of axis-angles (e.g. a MANO
    ``(B, 45)`` pose vector).

    Args:
        axis_angle: ``(..., 3k)`` radians.

    Returns:
        same shape.

    Example:
        >>> aa = torch.tensor([0.1, 0.2, 0.3])
        >>> mirror_axis_angle(aa)
        tensor([ 0.1000, -0.2000, -0.3000])
        >>> torch.allclose(axis_angle_to_matrix(mirror_axis_angle(aa)), conjugate_mirror(axis_angle_to_matrix(aa)))
        True
    """
    if not isinstance(axis_angle, Tensor) or axis_angle.dim() < 1 or axis_angle.shape[-1] % 3:
        shape = tuple(axis_angle.shape) if isinstance(axis_angle, Tensor) else type(axis_angle).__name__
        raise ValueError(f"axis_angle: expected a tensor of shape (..., 3k), got {shape}")
    sign = axis_angle.new_tensor([1.0, -1.0, -1.0]).repeat(axis_angle.shape[-1] // 3)
    return axis_angle * sign
