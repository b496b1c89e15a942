"""Pinhole camera (OpenCV convention): projection, back-projection, depth maps to point clouds.

Camera frame: x right, y down, z forward (metres). Image: ``u`` = column, ``v`` = row, in pixels, with the
centre of pixel ``(row r, column c)`` at ``(u, v) = (c, r)`` (OpenCV; the one pixel convention of the project). The
intrinsics of a pre-processed crop are :attr:`hands.data.depth.CropTransform.K_crop`. Intrinsics

    K = [[fx, s,  cx],
         [0,  fy, cy],
         [0,  0,  1 ]]          (s = skew, normally 0)

Every function accepts either numpy arrays or torch tensors and returns the same kind (torch keeps gradients
and device; numpy inputs are computed in their own dtype, use float64 for evaluation). Mixed inputs (a torch
``points`` with a numpy ``K``) are converted to the kind of the first argument. Importing this module does not
import torch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["PinholeCamera", "intrinsics", "project", "unproject", "depth_to_points"]

Array = Any  # numpy.ndarray or torch.Tensor


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


def _like(x: Array, ref: Array) -> Array:
    """Convert ``x`` to the array kind (and dtype/device for torch) of ``ref``."""
    if _is_torch(ref):
        import torch

        return torch.as_tensor(x, dtype=ref.dtype, device=ref.device)
    if _is_torch(x):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=ref.dtype if np.issubdtype(ref.dtype, np.floating) else np.float64)


def _stack(arrays: list[Array], ref: Array) -> Array:
    if _is_torch(ref):
        import torch

        return torch.stack(arrays, dim=-1)
    return np.stack(arrays, axis=-1)


def _check_k(k: Array) -> None:
    if k.ndim < 2 or tuple(k.shape[-2:]) != (3, 3):
        raise ValueError(f"K: expected shape (3, 3) or (..., 3, 3), got {tuple(k.shape)}")


def intrinsics(fx: Any, fy: Any, cx: Any, cy: Any, skew: Any = 0.0) -> Array:
    """Build the intrinsic matrix ``K``.

    Args:
        fx, fy: focal lengths in pixels, scalars or arrays of a common broadcast shape ``(...)``.
        cx, cy: principal point in pixels.
        skew: axis skew ``s`` (default 0).

    Returns:
        ``(..., 3, 3)`` float64 numpy array, or a torch tensor (dtype of the first tensor argument) if any
        argument is a torch tensor.

    Example:
        >>> intrinsics(500.0, 500.0, 320.0, 240.0)[0]
        array([500.,   0., 320.])
    """
    args = [fx, fy, cx, cy, skew]
    ref = next((a for a in args if _is_torch(a)), None)
    if ref is not None:
        import torch

        dtype = ref.dtype if ref.dtype.is_floating_point else torch.get_default_dtype()
        t = torch.broadcast_tensors(*[torch.as_tensor(a, dtype=dtype, device=ref.device) for a in args])
        fx_, fy_, cx_, cy_, s_ = t
        o, i = torch.zeros_like(fx_), torch.ones_like(fx_)
        return torch.stack([fx_, s_, cx_, o, fy_, cy_, o, o, i], dim=-1).reshape(*fx_.shape, 3, 3)
    fx_, fy_, cx_, cy_, s_ = np.broadcast_arrays(*[np.asarray(a, dtype=np.float64) for a in args])
    o, i = np.zeros_like(fx_), np.ones_like(fx_)
    return np.stack([fx_, s_, cx_, o, fy_, cy_, o, o, i], axis=-1).reshape(*fx_.shape, 3, 3)


def project(points: Array, K: Array) -> Array:
    """Perspective projection ``(u, v) = (K p)_{xy} / (K p)_z``.

    Points must have ``z > 0`` (in front of the camera); no clamping is done, so ``z <= 0`` gives
    meaningless (inf or mirrored) pixels.

    Args:
        points: ``(..., 3)`` camera-frame points in metres.
        K: ``(3, 3)`` or ``(..., 3, 3)`` broadcastable with the leading dims of ``points``.

    Returns:
        ``(..., 2)`` pixel coordinates ``(u, v)``.

    Example:
        >>> K = intrinsics(100.0, 100.0, 50.0, 40.0)
        >>> project(np.array([0.1, -0.2, 2.0]), K)
        array([55., 30.])
    """
    if points.shape[-1] != 3:
        raise ValueError(f"points: expected shape (..., 3), got {tuple(points.shape)}")
    K = _like(K, points)
    _check_k(K)
    uvw = (K @ points[..., None])[..., 0]
    return uvw[..., :2] / uvw[..., 2:3]


def unproject(uv: Array, depth: Array, K: Array) -> Array:
    """Back-projection of pixels with known depth: ``p = z K^{-1} (u, v, 1)``.

    Args:
        uv: ``(..., 2)`` pixel coordinates.
        depth: ``(...)`` z-depth in metres (distance along the optical axis, not along the ray).
        K: ``(3, 3)`` or ``(..., 3, 3)``.

    Returns:
        ``(..., 3)`` camera-frame points in metres.

    Example:
        >>> K = intrinsics(100.0, 100.0, 50.0, 40.0)
        >>> unproject(np.array([55.0, 30.0]), np.array(2.0), K)
        array([ 0.1, -0.2,  2. ])
    """
    if uv.shape[-1] != 2:
        raise ValueError(f"uv: expected shape (..., 2), got {tuple(uv.shape)}")
    K = _like(K, uv)
    _check_k(K)
    z = _like(depth, uv)
    fx, s, cx = K[..., 0, 0], K[..., 0, 1], K[..., 0, 2]
    fy, cy = K[..., 1, 1], K[..., 1, 2]
    yn = (uv[..., 1] - cy) / fy
    xn = (uv[..., 0] - cx - s * yn) / fx
    return _stack([xn * z, yn * z, z + 0 * xn], uv)


def depth_to_points(depth: Array, K: Array, return_pixels: bool = False) -> Array | tuple[Array, Array]:
    """Turn a depth image into a point cloud of its valid pixels.

    A pixel is valid if its depth is finite and ``> 0`` (0 marks missing depth, as in NYU / Kinect data).

    Args:
        depth: ``(H, W)`` z-depth in metres.
        K: ``(3, 3)`` intrinsics of that image.
        return_pixels: also return the ``(N, 2)`` integer ``(row, column)`` of each point.

    Returns:
        ``(N, 3)`` camera-frame points in metres (row-major pixel order), and optionally the ``(N, 2)`` pixels.
    """
    if depth.ndim != 2:
        raise ValueError(f"depth: expected shape (H, W), got {tuple(depth.shape)}")
    if _is_torch(depth):
        import torch

        valid = torch.isfinite(depth) & (depth > 0)
        rc = torch.nonzero(valid)
        uv = rc.flip(-1).to(depth.dtype)
        pts = unproject(uv, depth[valid], K)
    else:
        depth = np.asarray(depth)
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(depth) & (depth > 0)
        rc = np.argwhere(valid)
        uv = rc[:, ::-1].astype(depth.dtype if np.issubdtype(depth.dtype, np.floating) else np.float64)
        pts = unproject(uv, depth[valid].astype(uv.dtype), K)
    return (pts, rc) if return_pixels else pts


@dataclass(frozen=True)
class PinholeCamera:
    """A fixed pinhole camera: intrinsics (pixels) and image size, no distortion, at the camera-frame origin.

    Attributes:
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels (pixel centres at integer coordinates, so the centre of a
            ``W x H`` image is ``((W - 1) / 2, (H - 1) / 2)``).
        width, height: image size in pixels.

    Example:
        >>> cam = PinholeCamera(200.0, 200.0, 63.5, 63.5, 128, 128)
        >>> cam.project(np.array([0.0, 0.0, 0.5]))
        array([63.5, 63.5])
        >>> cam.resized(64, 64).cx
        31.5
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"PinholeCamera: focal lengths must be > 0, got fx={self.fx}, fy={self.fy}")
        if not (int(self.width) == self.width >= 1 and int(self.height) == self.height >= 1):
            raise ValueError(f"PinholeCamera: width/height must be positive integers, got {self.width}x{self.height}")

    @property
    def K(self) -> np.ndarray:  # noqa: N802 (the usual name of the intrinsic matrix)
        """``(3, 3)`` float64 intrinsic matrix."""
        return intrinsics(self.fx, self.fy, self.cx, self.cy)

    def project(self, points: Array) -> Array:
        """``(..., 3)`` camera-frame points (metres, ``z > 0``) -> ``(..., 2)`` pixels ``(u, v)``."""
        return project(points, self.K)

    def resized(self, width: int, height: int) -> PinholeCamera:
        """The same camera (same field of view) for another image size: ``u' = (u + 0.5) s - 0.5``."""
        sx, sy = width / self.width, height / self.height
        return PinholeCamera(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, width, height
        )
