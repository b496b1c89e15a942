"""Depth-image pre-processing, training augmentation and Kinect-like sensor noise (thesis Section 4.3.2).

**Pre-processing** (Section 4.3.2, "similar to established procedures (Baek et al., 2018)"): the hand is localised
with a 3D hand centre (from the ground-truth joints), the image is cropped to the window onto which a cube of
300 mm side centred on the hand projects, re-cropped with the same cube centred at the mean depth of the hand
pixels inside the first cube, resized to 128 x 128 and its depth inside the cube scaled to ``[-1, 1]``.
Choices made here (not given by the thesis):

* Units: depth images in **millimetres** (as stored by the sensors), 3D points in **metres** (camera frame,
  OpenCV pinhole: x right, y down, z forward), cube side in millimetres.
* Pixels: integer pixel centres, the one convention of the project (:mod:`hands.models.camera`,
  :mod:`hands.render.raycast`, :mod:`hands.data.quadtree`): pixel ``(row j, column i)`` has its centre at
  ``(u, v) = (i, j)`` and covers ``[i - 0.5, i + 0.5) x [j - 0.5, j + 0.5)``; a point projects to
  ``(u, v) = (fx x / z + cx, fy y / z + cy)`` (plus skew) and falls into column ``floor(u + 0.5)``. The same
  holds in the crop: crop pixel ``(0, 0)`` covers ``[-0.5, 0.5)^2``, and :attr:`CropTransform.K_crop` is the
  (only) crop-intrinsics function: render with it and the image lands on the crop's pixels.
* Re-centring keeps the image position of the first centre and moves it along its ray to the mean depth
  (``c1 = c0 * z_mean / z0``); the hand pixels are the valid pixels of the first window whose depth lies in the
  first cube (``|d - z0| <= 150 mm``). Without any hand pixel the first centre is kept.
* Resizing is **nearest neighbour** (each crop pixel takes the original pixel under its centre), so silhouette
  pixels never blend hand and background depths.
* Depth normalisation: ``d_norm = (d - z_c) / (cube / 2)``; pixels with no reading (``0``/NaN) or outside the
  cube's depth range get the background value ``1`` (the far face of the cube).

The crop is an affine map of pixels plus an affine map of depth, so keypoints are mapped exactly into the crop
(:func:`keypoints_to_crop`: ``(u_crop px, v_crop px, z_norm)``) and back (:func:`crop_to_keypoints`).

**Augmentation** (Section 4.3.2: "in-image-plane translation and rotation augmentations, as well as depth
augmentations"): the magnitudes are not given by the thesis; :func:`sample_augmentation` draws one
:class:`Augmentation` with our default ranges (a paper applies it to its frames, e.g. rigidly in 3-D in
:mod:`hands.papers.modelloss.batches`).

**Sensor noise** (:func:`kinect_noise`): a documented simple Kinect v1 model (Khoshelham & Elberink, 2012):
structured-light disparity ``d = f b / z`` is quantised in steps of 1/8 px, so the depth step grows as
``z^2 / (8 f b)`` (2.9 mm at 1 m); small Gaussian noise before quantisation; pixels on silhouette edges (depth
discontinuities) go missing with a given probability. Every random function takes a seed or a Generator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

CUBE_MM = 300.0  # thesis Section 4.3.2: cube of 300 mm side
CROP_SIZE = 128  # thesis Section 4.3.2: crops are 128 x 128
BACKGROUND = 1.0  # normalised depth of background / out-of-cube pixels

# Kinect v1 structured light (Khoshelham & Elberink 2012): IR focal length ~580 px, baseline ~75 mm,
# disparity measured in 1/8 px steps.
KINECT_FOCAL_PX = 580.0
KINECT_BASELINE_MM = 75.0
KINECT_DISPARITY_STEP_PX = 1.0 / 8.0


def _generator(rng: int | np.random.Generator) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise ValueError(f"rng must be an int seed or a numpy Generator, got {type(rng).__name__}")


def _check_depth(depth_mm: np.ndarray, name: str = "depth_mm") -> np.ndarray:
    depth = np.asarray(depth_mm, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"{name} must have shape (H, W), got {depth.shape}")
    return depth


def _check_K(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not (K[0, 0] > 0 and K[1, 1] > 0) or not np.allclose(K[2], [0, 0, 1]):
        raise ValueError(f"K must be a (3, 3) pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K}")
    return K


def _valid(depth: np.ndarray) -> np.ndarray:
    return np.isfinite(depth) & (depth > 0)


# --------------------------------------------------------------------------------------------------------------
# Pre-processing
# --------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CropTransform:
    """The map from the original image / camera frame into a normalised crop.

    Attributes:
        affine: ``(2, 3)`` float64, original pixel coordinates to crop pixel coordinates:
            ``[u', v'] = affine @ [u, v, 1]``.
        K: ``(3, 3)`` intrinsics of the original image, pixels.
        centre_m: ``(3,)`` cube centre in the camera frame, metres (after re-centring).
        cube_mm: cube side, millimetres.
        size: crop side, pixels.
    """

    affine: np.ndarray
    K: np.ndarray
    centre_m: np.ndarray
    cube_mm: float
    size: int

    @property
    def K_crop(self) -> np.ndarray:
        """``(3, 3)`` intrinsics of the crop: a camera-frame point projects with it straight into crop pixels."""
        return np.vstack([self.affine, [0.0, 0.0, 1.0]]) @ self.K

    @property
    def inverse_affine(self) -> np.ndarray:
        """``(2, 3)`` crop pixel coordinates to original pixel coordinates."""
        return np.linalg.inv(np.vstack([self.affine, [0.0, 0.0, 1.0]]))[:2]

    @property
    def centre_mm(self) -> float:
        """Depth ``z_c`` of the cube centre, millimetres (normalised depth 0)."""
        return float(self.centre_m[2] * 1000.0)


class DepthCrop(NamedTuple):
    """A pre-processed depth crop.

    Attributes:
        depth: ``(size, size)`` float32 normalised depth in ``[-1, 1]``, background ``1``.
        transform: the :class:`CropTransform` of the crop.
    """

    depth: np.ndarray
    transform: CropTransform


def crop_transform(
    K: np.ndarray, centre_m: np.ndarray, cube_mm: float = CUBE_MM, size: int = CROP_SIZE
) -> CropTransform:
    """The crop of a cube of side ``cube_mm`` centred at ``centre_m``, resized to ``size x size``.

    The window is centred on the projection ``(u_c, v_c)`` of the centre and spans ``fx * cube / z_c`` by
    ``fy * cube / z_c`` pixels (the cube's front-to-back mid plane); its edges are the crop's outer pixel edges.

    Args:
        K: ``(3, 3)`` intrinsics, pixels.
        centre_m: ``(3,)`` cube centre, camera frame, metres (``z > 0``).
        cube_mm: cube side, millimetres.
        size: crop side, pixels.

    Returns:
        the :class:`CropTransform`.
    """
    K = _check_K(K)
    c = np.asarray(centre_m, dtype=np.float64).reshape(-1)
    if c.shape != (3,) or not c[2] > 0:
        raise ValueError(f"centre_m must be a (3,) point in front of the camera (z > 0), got {centre_m}")
    if not cube_mm > 0 or int(size) != size or size < 1:
        raise ValueError(f"cube_mm must be > 0 and size an integer >= 1, got {cube_mm}, {size}")
    uc, vc = (K @ c)[:2] / c[2]
    half_w = K[0, 0] * cube_mm / 2.0 / (c[2] * 1000.0)
    half_h = K[1, 1] * cube_mm / 2.0 / (c[2] * 1000.0)
    sx, sy = size / (2 * half_w), size / (2 * half_h)
    # the window's left edge uc - half_w maps to the crop's left edge -0.5 (integer pixel centres)
    affine = np.array([[sx, 0.0, -sx * (uc - half_w) - 0.5], [0.0, sy, -sy * (vc - half_h) - 0.5]])
    return CropTransform(affine, K, c.copy(), float(cube_mm), int(size))


def _sample_nearest(depth: np.ndarray, transform: CropTransform) -> np.ndarray:
    """``(size, size)`` mm: the original pixel under each crop pixel centre, ``0`` outside the image."""
    inv = transform.inverse_affine
    centres = np.arange(transform.size, dtype=np.float64)  # crop pixel centres
    cols = np.floor(inv[0, 0] * centres + inv[0, 2] + 0.5).astype(np.int64)  # the original pixel covering it
    rows = np.floor(inv[1, 1] * centres + inv[1, 2] + 0.5).astype(np.int64)
    h, w = depth.shape
    ok = (rows[:, None] >= 0) & (rows[:, None] < h) & (cols[None] >= 0) & (cols[None] < w)
    out = depth[np.clip(rows, 0, h - 1)[:, None], np.clip(cols, 0, w - 1)[None]]
    return np.where(ok, out, 0.0)


def normalize_depth(depth_mm: np.ndarray, centre_mm: float, cube_mm: float = CUBE_MM) -> np.ndarray:
    """Scale depth inside the cube to ``[-1, 1]``; no reading / outside the cube -> ``1`` (background).

    Args:
        depth_mm: ``(H, W)`` depth, millimetres (``0``/NaN = no reading).
        centre_mm: depth ``z_c`` of the cube centre, millimetres.
        cube_mm: cube side, millimetres.

    Returns:
        ``(H, W)`` float32, ``(d - z_c) / (cube / 2)``.
    """
    depth = np.asarray(depth_mm, dtype=np.float64)
    half = cube_mm / 2.0
    with np.errstate(invalid="ignore"):
        inside = _valid(depth) & (np.abs(depth - centre_mm) <= half)
    return np.where(inside, (depth - centre_mm) / half, BACKGROUND).astype(np.float32)


def preprocess_depth(
    depth_mm: np.ndarray,
    K: np.ndarray,
    centre_m: np.ndarray,
    cube_mm: float = CUBE_MM,
    size: int = CROP_SIZE,
    recentre: bool = True,
) -> DepthCrop:
    """The thesis pre-processing of a depth frame (Section 4.3.2): cube crop, re-centring, resize, normalise.

    Args:
        depth_mm: ``(H, W)`` depth image, millimetres (``0``/NaN = no reading).
        K: ``(3, 3)`` intrinsics of the image, pixels.
        centre_m: ``(3,)`` hand centre in the camera frame, metres (e.g. the mean of the ground-truth joints).
        cube_mm: cube side, millimetres.
        size: crop side, pixels.
        recentre: re-crop at the mean depth of the hand pixels inside the first cube.

    Returns:
        :class:`DepthCrop` ``(depth (size, size) float32 in [-1, 1], transform)``.
    """
    depth = _check_depth(depth_mm)
    first = crop_transform(K, centre_m, cube_mm, size)
    transform = first
    if recentre:
        z0 = first.centre_mm
        inv = first.inverse_affine
        u0, v0 = inv[:, :2] @ [-0.5, -0.5] + inv[:, 2]  # the window's edges in the original image
        u1, v1 = inv[:, :2] @ [size - 0.5, size - 0.5] + inv[:, 2]
        h, w = depth.shape  # the pixels overlapping it (pixel c covers [c - 0.5, c + 0.5))
        c0, c1 = max(int(np.floor(u0 + 0.5)), 0), min(int(np.ceil(u1 + 0.5)), w)
        r0, r1 = max(int(np.floor(v0 + 0.5)), 0), min(int(np.ceil(v1 + 0.5)), h)
        window = depth[r0:r1, c0:c1]
        with np.errstate(invalid="ignore"):
            hand = window[_valid(window) & (np.abs(window - z0) <= cube_mm / 2.0)]
        if hand.size:
            transform = crop_transform(K, first.centre_m * (hand.mean() / z0), cube_mm, size)
    crop_mm = _sample_nearest(depth, transform)
    return DepthCrop(normalize_depth(crop_mm, transform.centre_mm, cube_mm), transform)


def keypoints_to_crop(xyz_m: np.ndarray, transform: CropTransform) -> np.ndarray:
    """Camera-frame points into crop coordinates.

    Args:
        xyz_m: ``(..., 3)`` camera frame, metres (``z > 0``).
        transform: the crop's :class:`CropTransform`.

    Returns:
        ``(..., 3)`` ``(u, v)`` crop pixels and ``z_norm = (z - z_c) / (cube / 2)``.
    """
    p = np.asarray(xyz_m, dtype=np.float64)
    if p.shape[-1] != 3:
        raise ValueError(f"xyz_m must have shape (..., 3), got {p.shape}")
    uvw = p @ transform.K_crop.T
    z_mm = p[..., 2] * 1000.0
    z_norm = (z_mm - transform.centre_mm) / (transform.cube_mm / 2.0)
    return np.concatenate([uvw[..., :2] / uvw[..., 2:3], z_norm[..., None]], axis=-1)


def crop_to_keypoints(uvz: np.ndarray, transform: CropTransform) -> np.ndarray:
    """Crop coordinates back to camera-frame points (inverse of :func:`keypoints_to_crop`).

    Args:
        uvz: ``(..., 3)`` ``(u, v)`` crop pixels and normalised depth.
        transform: the crop's :class:`CropTransform`.

    Returns:
        ``(..., 3)`` camera frame, metres.
    """
    q = np.asarray(uvz, dtype=np.float64)
    if q.shape[-1] != 3:
        raise ValueError(f"uvz must have shape (..., 3), got {q.shape}")
    z_m = (transform.centre_mm + q[..., 2] * transform.cube_mm / 2.0) / 1000.0
    pix = np.concatenate([q[..., :2], np.ones_like(q[..., :1])], axis=-1)
    rays = pix @ np.linalg.inv(transform.K_crop).T  # z component 1
    return rays * z_m[..., None]


# --------------------------------------------------------------------------------------------------------------
# Augmentation
# --------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Augmentation:
    """One in-plane augmentation of a normalised crop.

    Attributes:
        rotation_rad: in-plane rotation about the crop centre, radians; positive = about the camera's +z axis
            (clockwise on screen, since y points down).
        translation_px: ``(tx, ty)`` crop pixels, applied after the rotation.
        depth_offset_mm: added to the depth of the hand, millimetres (positive = farther).
    """

    rotation_rad: float = 0.0
    translation_px: tuple[float, float] = (0.0, 0.0)
    depth_offset_mm: float = 0.0


def sample_augmentation(
    rng: int | np.random.Generator,
    max_rotation_deg: float = 180.0,
    max_translation_px: float = 8.0,
    max_depth_offset_mm: float = 20.0,
) -> Augmentation:
    """Uniformly sampled :class:`Augmentation` (the ranges are our defaults; the thesis gives none).

    Args:
        rng: seed or numpy Generator.
        max_rotation_deg: rotation drawn from ``U(-max, max)``, degrees.
        max_translation_px: each translation component from ``U(-max, max)``, crop pixels.
        max_depth_offset_mm: depth offset from ``U(-max, max)``, millimetres.

    Returns:
        the sampled :class:`Augmentation`.
    """
    g = _generator(rng)
    rot = np.deg2rad(g.uniform(-max_rotation_deg, max_rotation_deg))
    tx, ty = g.uniform(-max_translation_px, max_translation_px, 2)
    dz = g.uniform(-max_depth_offset_mm, max_depth_offset_mm)
    return Augmentation(float(rot), (float(tx), float(ty)), float(dz))


# --------------------------------------------------------------------------------------------------------------
# Sensor noise
# --------------------------------------------------------------------------------------------------------------


def quantize_depth(
    depth_mm: np.ndarray,
    focal_px: float = KINECT_FOCAL_PX,
    baseline_mm: float = KINECT_BASELINE_MM,
    disparity_step_px: float = KINECT_DISPARITY_STEP_PX,
) -> np.ndarray:
    """Kinect v1 disparity quantisation: ``z' = f b / (step * round(f b / (z step)))``.

    The depth step is about ``z^2 step / (f b)``: 2.9 mm at 1 m, 11.5 mm at 2 m with the defaults.

    Args:
        depth_mm: ``(H, W)`` depth, millimetres (``0``/NaN = no reading, kept as ``0``).
        focal_px: focal length of the IR camera, pixels.
        baseline_mm: projector-camera baseline, millimetres.
        disparity_step_px: disparity resolution, pixels.

    Returns:
        ``(H, W)`` float64 quantised depth, millimetres.
    """
    depth = _check_depth(depth_mm)
    valid = _valid(depth)
    fb = focal_px * baseline_mm
    disp = np.where(valid, fb / np.where(valid, depth, 1.0), 0.0)
    steps = np.maximum(np.round(disp / disparity_step_px), 1.0)
    return np.where(valid, fb / (steps * disparity_step_px), 0.0)


def depth_edges(depth_mm: np.ndarray, jump_mm: float = 30.0) -> np.ndarray:
    """Silhouette / discontinuity pixels: valid pixels with a 4-neighbour that is missing or ``jump_mm`` away.

    Pixels on the image border count their outside neighbours as present (no edge).

    Args:
        depth_mm: ``(H, W)`` depth, millimetres (``0``/NaN = no reading).
        jump_mm: depth difference that counts as a discontinuity, millimetres.

    Returns:
        ``(H, W)`` bool.
    """
    depth = _check_depth(depth_mm)
    valid = _valid(depth)
    d = np.where(valid, depth, np.nan)
    pad = np.pad(d, 1, mode="edge")
    edge = np.zeros(depth.shape, dtype=bool)
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        nb = pad[dy : dy + depth.shape[0], dx : dx + depth.shape[1]]
        with np.errstate(invalid="ignore"):
            edge |= ~np.isfinite(nb) | (np.abs(nb - d) > jump_mm)
    return edge & valid


def kinect_noise(
    depth_mm: np.ndarray,
    rng: int | np.random.Generator,
    sigma_mm: float = 1.0,
    edge_drop_prob: float = 0.5,
    jump_mm: float = 30.0,
    focal_px: float = KINECT_FOCAL_PX,
    baseline_mm: float = KINECT_BASELINE_MM,
    disparity_step_px: float = KINECT_DISPARITY_STEP_PX,
) -> np.ndarray:
    """Kinect-like sensor noise: Gaussian noise, disparity quantisation, missing pixels at silhouette edges.

    Background (``0``/NaN) stays ``0``; only pixels of :func:`depth_edges` of the clean input can go missing.

    Args:
        depth_mm: ``(H, W)`` clean depth, millimetres.
        rng: seed or numpy Generator.
        sigma_mm: standard deviation of the Gaussian noise added to valid pixels, millimetres.
        edge_drop_prob: probability that an edge pixel loses its reading.
        jump_mm: discontinuity threshold of :func:`depth_edges`, millimetres.
        focal_px: see :func:`quantize_depth`.
        baseline_mm: see :func:`quantize_depth`.
        disparity_step_px: see :func:`quantize_depth`; ``0`` disables quantisation.

    Returns:
        ``(H, W)`` float64 noisy depth, millimetres (``0`` = no reading).
    """
    depth = _check_depth(depth_mm)
    if sigma_mm < 0 or not 0 <= edge_drop_prob <= 1:
        raise ValueError(f"need sigma_mm >= 0 and 0 <= edge_drop_prob <= 1, got {sigma_mm}, {edge_drop_prob}")
    g = _generator(rng)
    valid = _valid(depth)
    edges = depth_edges(depth, jump_mm)
    noisy = np.where(valid, depth + sigma_mm * g.standard_normal(depth.shape), 0.0)
    noisy = np.where(valid & (noisy > 0), noisy, 0.0)
    if disparity_step_px > 0:
        noisy = quantize_depth(noisy, focal_px, baseline_mm, disparity_step_px)
    drop = edges & (g.random(depth.shape) < edge_drop_prob)
    return np.where(drop, 0.0, noisy)


# --------------------------------------------------------------------------------------------------------------
# Pixel annotations (HANDID, thesis Appendix A.2)
# --------------------------------------------------------------------------------------------------------------


class LiftedAnnotations(NamedTuple):
    """Pixel annotations lifted to 3D where the depth allows (thesis Appendix A.2).

    Attributes:
        points_m: ``(K, 3)`` camera-frame points, metres; NaN where only 2D supervision exists.
        rays: ``(K, 3)`` unit viewing rays through the annotated pixels (the ``J_bar`` of Eq. 4.10).
        is_3d: ``(K,)`` bool, True where ``points_m`` is valid.
    """

    points_m: np.ndarray
    rays: np.ndarray
    is_3d: np.ndarray


def lift_annotations(depth_mm: np.ndarray, uv: np.ndarray, visible: np.ndarray, K: np.ndarray) -> LiftedAnnotations:
    """HANDID-style annotations: visible pixels become 3D from their depth, occluded ones stay 2D rays.

    A visible annotation whose pixel has no depth reading also stays 2D.

    Args:
        depth_mm: ``(H, W)`` depth, millimetres.
        uv: ``(K, 2)`` annotated pixel positions ``(u, v)``, pixels (integer centres: the pixel read is
            ``(floor(v + 0.5), floor(u + 0.5))``).
        visible: ``(K,)`` bool, False for annotations marked occluded.
        K: ``(3, 3)`` intrinsics, pixels.

    Returns:
        :class:`LiftedAnnotations`.
    """
    depth = _check_depth(depth_mm)
    K = _check_K(K)
    uv = np.asarray(uv, dtype=np.float64)
    visible = np.asarray(visible, dtype=bool)
    if uv.ndim != 2 or uv.shape[1] != 2 or visible.shape != (uv.shape[0],):
        raise ValueError(f"uv must be (K, 2) and visible (K,), got {uv.shape} and {visible.shape}")
    rays = np.concatenate([uv, np.ones((uv.shape[0], 1))], axis=1) @ np.linalg.inv(K).T  # z = 1
    h, w = depth.shape
    cols, rows = np.floor(uv[:, 0] + 0.5).astype(np.int64), np.floor(uv[:, 1] + 0.5).astype(np.int64)
    inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    z = np.where(inside, depth[np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1)], 0.0)
    is_3d = visible & inside & _valid(z)
    points = np.where(is_3d[:, None], rays * (np.where(is_3d, z, 0.0) / 1000.0)[:, None], np.nan)
    return LiftedAnnotations(points, rays / np.linalg.norm(rays, axis=1, keepdims=True), is_3d)
