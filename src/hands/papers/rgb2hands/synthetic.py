"""Synthetic two-hand RGB sequences with exact ground truth (thesis 5.5 "Synthetic Data", test sets of 5.6.1).

A sequence is a two-hand motion of :func:`hands.data.motion.generate_motion` (smooth, interacting,
interpenetration-free; regime ``"tzionas"`` or ``"rgb2hands"``) seen by the fixed camera
``default_camera().resized(px, px)``. Each frame is rendered once (:func:`hands.render.two_hands.render_two_hands`:
one raster call gives the segmentation, dense features, depths, face ids and barycentrics) and the RGB image is
composited from those buffers in numpy (no per-pixel Python loops):

* **Skin** (per subject = per sequence): a tone on a dark-to-light polyline of skin colours (:data:`SKIN_RAMP`,
  ``tone`` in ``Look.tone``), a random redness/yellowness shift, the palm side lighter and pinker than the back
  (per-vertex palm weight from the template normals: the built-in hand's palm faces ``-y``), lighter nails at the
  fingertips' back, darker knuckle creases, and a little fixed per-vertex noise. Colours are per vertex and
  interpolated with the rendered barycentrics.
* **Shading**: Lambert under one directional light per sequence (within ``Look.light_spread_deg`` of the
  viewing direction) plus ambient, interpolated vertex normals; the light may be tinted.
* **Background** (per sequence, static as a fixed camera would see it): a linear gradient plus Gaussian blobs
  (some skin-coloured, so that colour alone does not segment the hands), stripes and low-frequency value noise
  (:func:`procedural_background`); ``"indoor"`` backgrounds are smoother and duller than ``"busy"`` ones.
* **Forearms** (``Look.forearm``): a skin-coloured capsule from each wrist away from the fingers, drawn behind
  both hands and labelled background (the real frames of 5.6.1 show arms the network must not segment).
* **Camera**: optional 3x3 binomial blur, a per-sequence white-balance cast and Gaussian sensor noise.

Three :class:`Look` presets (:data:`LOOKS`) give the data sets their appearance statistics: ``"synthetic"``
(renderer-like: skin tones over the whole range, hard side light, busy backgrounds, no blur), ``"test"`` (the
stand-in for the *real* TZIONAS / RGB2HANDS recordings: a lab camera with blur, a colour cast and more noise, soft
frontal light, indoor backgrounds, a narrower range of tones) and ``"lab"`` (the real-like training set of
:mod:`.reallike`, recorded with the test camera and lighting, then green-screen keyed onto new backgrounds).

Labels (every field of :class:`~hands.papers.rgb2hands.frames.TwoHandFrames`, computed by :func:`frame_labels`):
``intra = rel_depth_m / palm`` and ``inter = inter_m / palm`` with the palm length of the pixel's own hand
(``inter`` = 0 when one hand has no pixel in the image);
``occluded[h, j]``: the keypoint projects outside the image, or onto a pixel where the other hand's surface is in
front of it, or where its own hand's surface lies more than ``near_j + 1 cm`` in front of it (``near_j`` = the
keypoint's distance to its own hand's nearest vertex: joints sit inside the fingers, so the skin over a visible
joint is ``near_j`` in front of it); ``heat_sigma = 0.07 x`` the longer edge of the tight box of the hand's
projected vertices; the depth image is the rendered depth with Kinect-like noise
(:func:`hands.data.depth.kinect_noise`; background = 0, no reading); ``label_mask`` all True; ``annotated`` every
5th frame (frame 0, 5, ...).

Data sets (:func:`make_sets`): ``train_synthetic`` (half of the sequences in each regime, ``"synthetic"`` look,
seeded by the run's seed; sequence ids from 0), ``train_reallike`` (:mod:`.reallike`; ids from
:data:`REALLIKE_FIRST_SEQUENCE`, so the two training sets can be concatenated), ``test_tzionas`` /
``test_rgb2hands`` (``"test"`` look, a fixed data seed: the same for every run seed). Sizes come from the
``data`` config (:data:`DATA_DEFAULTS`):

=================  =====  =====  ======
key                tiny   smoke  full
=================  =====  =====  ======
image_px           32     64     128
n_train_sequences  2      8      30
train_frames       6      24     40
n_test_sequences   1      2      4
test_frames        10     30     80
=================  =====  =====  ======

``n_train_sequences x train_frames`` frames per training set (full: 1,200 synthetic + 1,200 real-like) and
``n_test_sequences x test_frames`` per test set. A frame holds ``29 H W`` bytes plus ~2 kB in memory (full:
0.48 MB, all four sets 1.46 GB); on disk (compressed ``.npz``) ~62 kB at 128 px.

``data.zoom`` (default 1.0: unchanged) multiplies the scene camera's focal length for all four sets alike
(:func:`scene_camera`: principal point and image size kept, the hands project ``zoom`` times larger, e.g. ~11 px
-> ~22 px across at 64 px and zoom 2); the motions' in-view check uses the zoomed camera (:func:`motion_config`).

Measured (``benchmarks/bench_rgb2hands_data.py``, 40-frame sequences, one thread, CPU time of the process on the
shared 2-core machine): the synthetic frames take 3.8 / 5.9 ms per frame at 64 / 128 px (one bare
``render_two_hands`` call: 1.5 / 1.8 ms), the real-like ones 10 / 19 ms including their motions; the motions
themselves (:func:`hands.data.motion.generate_motion`, ``rgb2hands`` regime) ~55 ms per frame dominate
``make_sets`` (tiny: 1.3 s, smoke: 15 s). Left/right keypoint-box IoU of the full test sets (4 x 80 frames, Fig.
5.6): ``test_tzionas`` median 0.00 (0 % of the frames > 0: these four sequences never bring the hands close),
``test_rgb2hands`` median 0.26, 99 % > 0, 61 % > 0.2, 24 % > 0.4; 16 % / 29 % of the keypoints occluded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from hands.papers.rgb2hands.frames import TwoHandFrames

__all__ = [
    "DATA_DEFAULTS",
    "GENERATOR_VERSION",
    "LOOKS",
    "SKIN_RAMP",
    "REALLIKE_FIRST_SEQUENCE",
    "TEST_DATA_SEED",
    "HandAssets",
    "Look",
    "frame_labels",
    "generate_synthetic",
    "hand_assets",
    "make_sets",
    "procedural_background",
    "scene_camera",
]

GENERATOR_VERSION = "rgb2hands-synthetic-1"
TEST_DATA_SEED = 7_000_001  # fixed seed of the two test sets (the same for every run seed)
REALLIKE_FIRST_SEQUENCE = 10_000  # train_reallike's sequence ids start here (distinct from train_synthetic's)
ANNOTATE_EVERY = 5
HEAT_SIGMA_FACTOR = 0.07  # 5.4.1: Gaussian radius = 0.07 x the crop (box) edge
OCCLUSION_TOL_M = 0.01
ZOOM_MAX_ATTEMPTS = 300  # motion draws allowed per sequence when data.zoom > 1 (see motion_config)

DATA_DEFAULTS: dict[str, dict[str, int]] = {
    "tiny": {"image_px": 32, "n_train_sequences": 2, "train_frames": 6, "n_test_sequences": 1, "test_frames": 10},
    "smoke": {"image_px": 64, "n_train_sequences": 8, "train_frames": 24, "n_test_sequences": 2, "test_frames": 30},
    "full": {"image_px": 128, "n_train_sequences": 30, "train_frames": 40, "n_test_sequences": 4, "test_frames": 80},
}

# Skin albedo (RGB in [0, 1]) along the tone axis, dark -> light.
SKIN_RAMP = np.array(
    [
        [0.23, 0.14, 0.10],
        [0.42, 0.27, 0.18],
        [0.62, 0.43, 0.31],
        [0.80, 0.60, 0.47],
        [0.94, 0.78, 0.67],
    ]
)


@dataclass(frozen=True)
class Look:
    """Appearance statistics of a data set (module docstring); ranges are ``(low, high)`` of uniform draws.

    Attributes:
        tone: skin tone range on :data:`SKIN_RAMP` (0 darkest, 1 lightest).
        ambient: ambient light level range.
        diffuse: directional light level range.
        light_spread_deg: largest angle between the light direction and the direction towards the camera.
        light_tint: std of the light's per-channel tint.
        cast: std of the per-sequence white-balance cast (per-channel gain).
        noise: std of the Gaussian sensor noise (image in [0, 1]).
        blur: 3x3 binomial blur of the image (a lens / demosaicing stand-in).
        background: ``"busy"`` or ``"indoor"`` (:func:`procedural_background`).
        skin_blobs: range of the number of skin-coloured distractor blobs in the background.
        forearm: draw forearms (labelled background).
    """

    tone: tuple[float, float] = (0.0, 1.0)
    ambient: tuple[float, float] = (0.2, 0.5)
    diffuse: tuple[float, float] = (0.5, 0.9)
    light_spread_deg: float = 70.0
    light_tint: float = 0.05
    cast: float = 0.0
    noise: float = 0.01
    blur: bool = False
    background: str = "busy"
    skin_blobs: tuple[int, int] = (0, 3)
    forearm: bool = True


_TEST_LOOK = Look(
    tone=(0.15, 0.95),
    ambient=(0.45, 0.6),
    diffuse=(0.35, 0.55),
    light_spread_deg=30.0,
    light_tint=0.02,
    cast=0.05,
    noise=0.025,
    blur=True,
    background="indoor",
    skin_blobs=(1, 2),
    forearm=True,
)
LOOKS: dict[str, Look] = {
    "synthetic": Look(),
    "test": _TEST_LOOK,
    # the test look without the forearm, fewer skin blobs
    "lab": replace(_TEST_LOOK, skin_blobs=(0, 2), forearm=False),
}


# ------------------------------------------------------------------------------------------ hand assets
@dataclass(frozen=True)
class HandAssets:
    """What rendering needs of the two-hand model, computed once per model source.

    Attributes:
        model: the :class:`hands.models.two_hands.TwoHandModel` (float64).
        faces: ``(2, F, 3)`` int64 faces, left then right (the left with the mirrored winding).
        features: ``(V, 3)`` dense matching features in [0, 1].
        palm_side: ``(V,)`` float64 in [0, 1], 1 on the palm side, 0 on the back.
        nail: ``(V,)`` float64 in [0, 1], the nails (back of the fingertips).
        crease: ``(V,)`` float64 in [0, 1], the knuckle creases.
        incidence: ``(V, F)`` scipy sparse vertex-face incidence (for area-weighted vertex normals).
        normal_sign: ``(2,)`` +-1 making ``cross(v1 - v0, v2 - v0)`` point outwards for each side.
    """

    model: Any
    faces: np.ndarray
    features: np.ndarray
    palm_side: np.ndarray
    nail: np.ndarray
    crease: np.ndarray
    incidence: Any
    normal_sign: np.ndarray


def _vertex_normals(v: np.ndarray, faces: np.ndarray, incidence: Any) -> np.ndarray:
    """``(V, 3)`` unnormalised area-weighted vertex normals (sign of the faces' winding)."""
    fn = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    return np.asarray(incidence @ fn)


@lru_cache(maxsize=2)
def hand_assets(hand_model: str = "builtin") -> HandAssets:
    """The :class:`HandAssets` of a hand model source (``"builtin"`` or a MANO file/folder), cached."""
    import scipy.sparse as sp
    import torch

    from hands.data.motion import _two_hand_model
    from hands.models.keypoints import TIP_KP21
    from hands.render.two_hands import dense_features

    model = _two_hand_model(hand_model)
    faces = np.stack([model.left.faces.numpy(), model.right.faces.numpy()]).astype(np.int64)
    n_v = int(model.right.data.v_template.shape[0])
    n_f = faces.shape[1]
    rows = faces[1].ravel()
    incidence = sp.csr_matrix((np.ones(rows.size), (rows, np.repeat(np.arange(n_f), 3))), shape=(n_v, n_f))
    with torch.no_grad():
        out = model(betas=torch.zeros(1, 2, model.n_betas, dtype=torch.float64))
    verts = out.vertices[0].numpy()
    kp = out.keypoints[0].numpy()
    sign = np.ones(2)
    for h in range(2):
        n = _vertex_normals(verts[h], faces[h], incidence)
        sign[h] = 1.0 if float(np.sum(n * (verts[h] - verts[h].mean(0)))) > 0 else -1.0
    n = _vertex_normals(verts[1], faces[1], incidence) * sign[1]
    n /= np.linalg.norm(n, axis=1, keepdims=True).clip(1e-12)
    # the built-in right hand's palm faces -y in its own (rest) frame (hands.data.motion: canonical -y = palm)
    palm_side = np.clip((-n[:, 1] + 0.15) / 0.5, 0.0, 1.0)
    rest = verts[1]
    tips = kp[1, list(TIP_KP21)]
    d_tip = np.linalg.norm(rest[:, None] - tips[None], axis=-1).min(axis=1)
    nail = np.clip((0.009 - d_tip) / 0.004, 0.0, 1.0) * (1.0 - palm_side)
    joints = kp[1, [2, 3, 6, 7, 10, 11, 14, 15, 18, 19, 5, 9, 13, 17]]
    d_joint = np.linalg.norm(rest[:, None] - joints[None], axis=-1).min(axis=1)
    crease = np.clip((0.011 - d_joint) / 0.004, 0.0, 1.0)
    return HandAssets(
        model=model,
        faces=faces,
        features=dense_features(model.right),
        palm_side=palm_side,
        nail=nail,
        crease=crease,
        incidence=incidence,
        normal_sign=sign,
    )


# ------------------------------------------------------------------------------------------ appearance
def skin_albedo(assets: HandAssets, rng: np.random.Generator, look: Look) -> np.ndarray:
    """Per-vertex albedo of one subject's two hands: ``(2, V, 3)`` float64 in [0, 1] (module docstring)."""
    tone = rng.uniform(*look.tone) * (len(SKIN_RAMP) - 1)
    i = min(int(tone), len(SKIN_RAMP) - 2)
    base = SKIN_RAMP[i] + (tone - i) * (SKIN_RAMP[i + 1] - SKIN_RAMP[i])
    base = base * (1.0 + np.array([0.04, 0.0, -0.04]) * rng.normal(0.0, 1.0))  # redness / yellowness
    palm = base + (1.0 - base) * rng.uniform(0.15, 0.3) * np.array([1.0, 0.8, 0.8])
    nail = base + (1.0 - base) * 0.45 * np.array([1.0, 0.85, 0.85])
    crease = base * 0.8
    w = assets.palm_side[:, None]
    col = (1.0 - w) * base + w * palm
    col = col + assets.nail[:, None] * (nail - col)
    col = col + 0.6 * assets.crease[:, None] * (crease - col)
    n_v = col.shape[0]
    noise = 1.0 + 0.05 * rng.standard_normal((2, n_v, 1)) + 0.015 * rng.standard_normal((2, n_v, 3))
    return np.clip(col[None] * noise, 0.0, 1.0)


def _light(rng: np.random.Generator, look: Look) -> tuple[np.ndarray, np.ndarray, float, float]:
    """A light: direction ``(3,)`` towards the light (camera frame), tint ``(3,)``, ambient, diffuse levels."""
    theta = math.radians(look.light_spread_deg) * math.sqrt(rng.random())
    phi = rng.uniform(0.0, 2.0 * math.pi)
    direction = np.array([math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), -math.cos(theta)])
    tint = 1.0 + look.light_tint * rng.standard_normal(3)
    return direction, tint, rng.uniform(*look.ambient), rng.uniform(*look.diffuse)


def _skin_colour(rng: np.random.Generator) -> np.ndarray:
    t = rng.uniform(0.0, 1.0) * (len(SKIN_RAMP) - 1)
    i = min(int(t), len(SKIN_RAMP) - 2)
    return SKIN_RAMP[i] + (t - i) * (SKIN_RAMP[i + 1] - SKIN_RAMP[i])


def procedural_background(
    rng: np.random.Generator, height: int, width: int, style: str = "busy", skin_blobs: tuple[int, int] = (0, 3)
) -> np.ndarray:
    """A random background image: ``(H, W, 3)`` float32 in [0, 1].

    A linear gradient between two random colours, Gaussian blobs (``skin_blobs`` of them skin-coloured), stripes
    (``"busy"`` only, half of the time) and low-frequency value noise. ``"indoor"`` is duller (colours pulled
    towards grey) and smoother (fewer, larger blobs, weaker noise) than ``"busy"``.
    """
    if style not in ("busy", "indoor"):
        raise ValueError(f"procedural_background: style must be 'busy' or 'indoor', got {style!r}")
    busy = style == "busy"
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    yy /= max(height - 1, 1)
    xx /= max(width - 1, 1)

    def colour() -> np.ndarray:
        c = rng.random(3)
        return c if busy else 0.35 + 0.4 * (0.5 * c + 0.5 * c.mean())

    a = rng.uniform(0.0, 2.0 * math.pi)
    t = np.clip(0.5 + (xx - 0.5) * math.cos(a) + (yy - 0.5) * math.sin(a), 0.0, 1.0)[..., None]
    img = (1.0 - t) * colour() + t * colour()
    n_blobs = int(rng.integers(2, 7)) if busy else int(rng.integers(1, 4))
    n_skin = int(rng.integers(skin_blobs[0], skin_blobs[1] + 1))
    for k in range(n_blobs + n_skin):
        cy, cx = rng.random(2)
        r = rng.uniform(0.05, 0.25) if busy else rng.uniform(0.15, 0.4)
        if k >= n_blobs:
            r = rng.uniform(0.06, 0.2)
        ar = rng.uniform(0.5, 2.0)
        w = np.exp(-0.5 * (((xx - cx) / (r * ar)) ** 2 + ((yy - cy) / (r / ar)) ** 2))
        if k >= n_blobs:  # skin distractor: a sharper, nearly solid blob
            w = np.clip(2.0 * w - 0.3, 0.0, 1.0)
            c = _skin_colour(rng) * rng.uniform(0.7, 1.1)
        else:
            c = colour()
            w = w * rng.uniform(0.4, 0.9)
        img = img + w[..., None] * (c - img)
    if busy and rng.random() < 0.5:
        b = rng.uniform(0.0, math.pi)
        period = rng.uniform(0.05, 0.3)
        s = 0.5 + 0.5 * np.sin(2.0 * math.pi * (xx * math.cos(b) + yy * math.sin(b)) / period)
        img = img + rng.uniform(0.2, 0.5) * s[..., None] * (colour() - img)
    cells = 6
    grid = rng.random((cells + 1, cells + 1, 3))
    gy, gx = yy * cells, xx * cells
    iy, ix = np.minimum(gy.astype(int), cells - 1), np.minimum(gx.astype(int), cells - 1)
    fy, fx = (gy - iy)[..., None], (gx - ix)[..., None]
    fy, fx = fy * fy * (3 - 2 * fy), fx * fx * (3 - 2 * fx)
    vn = (
        grid[iy, ix] * (1 - fy) * (1 - fx)
        + grid[iy + 1, ix] * fy * (1 - fx)
        + grid[iy, ix + 1] * (1 - fy) * fx
        + grid[iy + 1, ix + 1] * fy * fx
    )
    img = img + (0.15 if busy else 0.06) * (vn - 0.5)
    return np.clip(img, 0.0, 1.0).astype(np.float32)


def _blur3(img: np.ndarray) -> np.ndarray:
    """3x3 binomial blur of ``(H, W, C)`` (edge pixels replicated)."""
    p = np.pad(img, ((1, 1), (1, 1), (0, 0)), mode="edge")
    p = 0.25 * p[:-2] + 0.5 * p[1:-1] + 0.25 * p[2:]
    return 0.25 * p[:, :-2] + 0.5 * p[:, 1:-1] + 0.25 * p[:, 2:]


def shade_hands(
    maps: Any, vertices: np.ndarray, assets: HandAssets, albedo: np.ndarray, light: tuple
) -> tuple[np.ndarray, np.ndarray]:
    """Lambert-shaded colours of the hand pixels of one render.

    Args:
        maps: a :class:`hands.render.two_hands.TwoHandMaps` (or anything with ``seg``, ``face_id``, ``bary``).
        vertices: ``(2, V, 3)`` the rendered vertices, metres.
        assets: :class:`HandAssets`.
        albedo: ``(2, V, 3)`` per-vertex albedo.
        light: ``(direction (3,), tint (3,), ambient, diffuse)`` of :func:`_light`.

    Returns:
        ``fg (H, W)`` bool and ``colour (n_fg, 3)`` float64 of the foreground pixels in row-major order.
    """
    fg = maps.seg > 0
    hand = maps.seg[fg].astype(np.int64) - 1
    tri = assets.faces[hand, maps.face_id[fg]]  # (n, 3) vertex ids
    bary = maps.bary[fg][..., None]  # (n, 3, 1)
    normals = np.stack(
        [_vertex_normals(vertices[h], assets.faces[h], assets.incidence) * assets.normal_sign[h] for h in range(2)]
    )
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True).clip(1e-12)
    hv = hand[:, None]
    alb = (albedo[hv, tri] * bary).sum(axis=1)
    nrm = (normals[hv, tri] * bary).sum(axis=1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True).clip(1e-12)
    direction, tint, ambient, diffuse = light
    lam = np.clip(nrm @ direction, 0.0, None)
    # light wrapping a little around the silhouette (skin scatters): keeps unlit sides from going black
    shade = ambient + diffuse * (0.85 * lam + 0.15 * np.clip(0.5 + 0.5 * (nrm @ direction), 0.0, 1.0))
    return fg, alb * shade[:, None] * tint


def _forearm_layer(
    keypoints2d: np.ndarray, palm_px: np.ndarray, height: int, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """Forearm capsules of both hands: coverage ``(H, W)`` in [0, 1] and cylinder shading ``(H, W)``.

    Each forearm runs from the wrist away from the middle-finger MCP for 2.5 palm lengths, half-width 0.42 palm
    lengths (in the image).
    """
    cover = np.zeros((height, width), np.float32)
    shade = np.zeros((height, width), np.float32)
    for h in range(2):
        w, m = keypoints2d[h, 0], keypoints2d[h, 9]
        d = w - m
        n = np.linalg.norm(d)
        if n < 1e-6:
            continue
        d /= n
        length, radius = 2.5 * palm_px[h], 0.42 * palm_px[h]
        ends = np.stack([w, w + length * d])
        lo = np.clip(np.floor(ends.min(axis=0) - radius - 1), 0, [width, height]).astype(int)
        hi = np.clip(np.ceil(ends.max(axis=0) + radius + 2), 0, [width, height]).astype(int)
        if np.any(hi <= lo):
            continue
        yy, xx = np.mgrid[lo[1] : hi[1], lo[0] : hi[0]].astype(np.float32)  # the capsule's box only
        px, py = xx - w[0], yy - w[1]
        t = np.clip(px * d[0] + py * d[1], 0.0, length)
        dist = np.hypot(px - t * d[0], py - t * d[1])
        c = np.clip(radius + 0.5 - dist, 0.0, 1.0)
        s = np.sqrt(np.clip(1.0 - (dist / max(radius, 1e-6)) ** 2, 0.0, 1.0))
        box = (slice(lo[1], hi[1]), slice(lo[0], hi[0]))
        shade[box] = np.where(c > cover[box], s, shade[box])
        cover[box] = np.maximum(cover[box], c)
    return cover, shade


# ------------------------------------------------------------------------------------------ labels
def frame_labels(maps: Any, vertices: np.ndarray, keypoints: np.ndarray, K: np.ndarray) -> dict[str, np.ndarray]:
    """Per-frame labels of :class:`TwoHandFrames` from one render (module docstring).

    Args:
        maps: :class:`hands.render.two_hands.TwoHandMaps` of ``vertices``.
        vertices: ``(2, V, 3)`` metres, camera frame.
        keypoints: ``(2, 21, 3)`` metres, camera frame.
        K: ``(3, 3)`` intrinsics, pixels.

    Returns:
        ``seg (H, W) uint8``, ``dense (H, W, 3) float32``, ``intra``, ``inter`` ``(H, W) float32``,
        ``keypoints2d (2, 21, 2) float64``, ``occluded (2, 21) bool``, ``heat_sigma (2,) float32``,
        ``palm (2,) float64``.
    """
    from hands.models.camera import project
    from hands.models.keypoints import palm_length

    seg = maps.seg
    h_img, w_img = seg.shape
    palm = np.asarray(palm_length(keypoints), dtype=np.float64)
    fg = seg > 0
    own = np.clip(seg.astype(np.int64) - 1, 0, 1)
    inv_palm = np.where(fg, 1.0 / palm[own], 0.0)
    both_seen = bool(np.any(seg == 1) and np.any(seg == 2))  # else inter is a constant 0 (frames.py)
    kp2d = np.asarray(project(keypoints, K), dtype=np.float64)
    c = np.rint(kp2d[..., 0]).astype(np.int64)
    r = np.rint(kp2d[..., 1]).astype(np.int64)
    inside = (c >= 0) & (c < w_img) & (r >= 0) & (r < h_img)
    rc, cc = np.clip(r, 0, h_img - 1), np.clip(c, 0, w_img - 1)
    pix_seg = seg[rc, cc].astype(np.int64)
    pix_z = maps.depth[rc, cc]
    kz = keypoints[..., 2]
    d2 = (
        (keypoints**2).sum(-1)[:, :, None]
        + (vertices**2).sum(-1)[:, None, :]
        - 2.0 * np.einsum("hkc,hvc->hkv", keypoints, vertices)
    )
    near = np.sqrt(np.clip(d2.min(axis=2), 0.0, None))
    side = np.arange(2)[:, None] + 1
    other_front = (pix_seg > 0) & (pix_seg != side) & (pix_z < kz)
    own_front = (pix_seg == side) & (pix_z < kz - near - OCCLUSION_TOL_M)
    uv = np.asarray(project(vertices, K))
    edge = (uv.max(axis=1) - uv.min(axis=1)).max(axis=1)
    return {
        "seg": seg.astype(np.uint8),
        "dense": np.where(fg[..., None], maps.dense, 0.0).astype(np.float32),
        "intra": (maps.rel_depth_m * inv_palm).astype(np.float32),
        "inter": (maps.inter_m * inv_palm * both_seen).astype(np.float32),
        "keypoints2d": kp2d,
        "occluded": ~inside | other_front | own_front,
        "heat_sigma": (HEAT_SIGMA_FACTOR * edge).astype(np.float32),
        "palm": palm,
    }


def noisy_depth(depth_m: np.ndarray, rng: np.random.Generator, edge_drop_prob: float = 0.5) -> np.ndarray:
    """Kinect-like depth image (:func:`hands.data.depth.kinect_noise`, 1.5 mm noise, disparity quantisation,
    ``edge_drop_prob`` of the depth-edge pixels lost): ``(H, W)`` float32 metres, 0 = no reading."""
    from hands.data.depth import kinect_noise

    noisy = kinect_noise(depth_m * 1000.0, rng, sigma_mm=1.5, edge_drop_prob=edge_drop_prob)
    return (noisy / 1000.0).astype(np.float32)


def finish_image(img: np.ndarray, rng: np.random.Generator, look: Look, cast: np.ndarray) -> np.ndarray:
    """Camera stage: blur (``look.blur``), white-balance ``cast (3,)``, sensor noise -> ``(H, W, 3)`` uint8."""
    if look.blur:
        img = _blur3(img)
    img = img * np.asarray(cast, np.float32) + np.float32(look.noise) * rng.standard_normal(img.shape, np.float32)
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)


# ------------------------------------------------------------------------------------------ sequences
def _allocate(n: int, px: int, n_betas: int) -> dict[str, np.ndarray]:
    return {
        "rgb": np.zeros((n, px, px, 3), np.uint8),
        "seg": np.zeros((n, px, px), np.uint8),
        "dense": np.zeros((n, px, px, 3), np.float32),
        "intra": np.zeros((n, px, px), np.float32),
        "inter": np.zeros((n, px, px), np.float32),
        "label_mask": np.ones((n, px, px), bool),
        "depth": np.zeros((n, px, px), np.float32),
        "K": np.zeros((n, 3, 3)),
        "keypoints3d": np.zeros((n, 2, 21, 3)),
        "keypoints2d": np.zeros((n, 2, 21, 2)),
        "occluded": np.zeros((n, 2, 21), bool),
        "heat_sigma": np.zeros((n, 2), np.float32),
        "betas": np.zeros((n, 2, n_betas)),
        "pose": np.zeros((n, 2, 45)),
        "global_orient": np.zeros((n, 2, 3)),
        "transl": np.zeros((n, 2, 3)),
        "palm": np.zeros((n, 2)),
        "sequence": np.zeros(n, np.int64),
        "frame": np.zeros(n, np.int64),
        "annotated": np.zeros(n, bool),
    }


def render_sequence(
    motion: Any, look: Look, rng: np.random.Generator, assets: HandAssets, sequence_id: int
) -> TwoHandFrames:
    """Render one :class:`hands.data.motion.TwoHandMotion` into :class:`TwoHandFrames` (module docstring).

    Args:
        motion: the motion (its camera sets the image size and ``K``).
        look: the :class:`Look`.
        rng: the sequence's random stream (subject, light, background, noise).
        assets: :func:`hand_assets` of the motion's model.
        sequence_id: the value of ``sequence`` for every frame.
    """
    from hands.render.two_hands import render_two_hands

    cam = motion.camera
    px_w, px_h = int(cam.width), int(cam.height)
    if px_w != px_h:
        raise ValueError(f"render_sequence: the camera must be square, got {px_w}x{px_h}")
    K = cam.K
    n = motion.n_frames
    out = _allocate(n, px_w, motion.betas.shape[-1])
    albedo = skin_albedo(assets, rng, look)
    light = _light(rng, look)
    cast = 1.0 + look.cast * rng.standard_normal(3)
    bg = procedural_background(rng, px_h, px_w, look.background, look.skin_blobs)  # float32
    arm_albedo = albedo[:, assets.palm_side < 0.2].mean(axis=(0, 1))  # the back of the hand's colour
    for t in range(n):
        v, kp = motion.vertices[t], motion.keypoints[t]
        maps = render_two_hands(v, (assets.faces[0], assets.faces[1]), K, px_w, px_h, assets.features, kp[:, 0])
        lab = frame_labels(maps, v, kp, K)
        img = bg.copy()
        if look.forearm:
            palm_px = K[0, 0] * lab["palm"] / kp[:, 0, 2]
            cover, sh = _forearm_layer(lab["keypoints2d"], palm_px, px_h, px_w)
            arm = (arm_albedo * light[1]).astype(np.float32) * (light[2] + light[3] * (0.3 + 0.5 * sh))[..., None]
            img += cover[..., None] * (arm - img)
        fg, colour = shade_hands(maps, v, assets, albedo, light)
        img[fg] = colour
        out["rgb"][t] = finish_image(img, rng, look, cast)
        out["depth"][t] = noisy_depth(maps.depth, rng)
        for k in ("seg", "dense", "intra", "inter", "keypoints2d", "occluded", "heat_sigma", "palm"):
            out[k][t] = lab[k]
    out["K"][:] = K
    out["keypoints3d"][:] = motion.keypoints
    out["betas"][:] = motion.betas
    out["pose"][:] = motion.pose
    out["global_orient"][:] = motion.global_orient
    out["transl"][:] = motion.transl
    out["sequence"][:] = sequence_id
    out["frame"][:] = np.arange(n)
    out["annotated"][:] = np.arange(n) % ANNOTATE_EVERY == 0
    return TwoHandFrames(**out)


def generate_synthetic(
    n_sequences: int,
    n_frames: int,
    image_px: int,
    seed: int,
    regimes: tuple[str, ...] = ("tzionas", "rgb2hands"),
    look: str | Look = "synthetic",
    hand_model: str = "builtin",
    first_sequence_id: int = 0,
    zoom: float = 1.0,
) -> TwoHandFrames:
    """Synthetic sequences: sequence ``i`` has regime ``regimes[i % len(regimes)]`` and id ``first_sequence_id + i``.

    Deterministic in all arguments: the motion of sequence ``i`` comes from seed ``seed * 100003 + i``
    (:func:`hands.data.motion.generate_motion`), its appearance from ``default_rng([seed, 1, i])``.

    Args:
        n_sequences: number of sequences (>= 1).
        n_frames: frames per sequence (>= 2).
        image_px: image side, pixels.
        seed: non-negative data seed.
        regimes: motion regimes, cycled over the sequences.
        look: a :data:`LOOKS` name or a :class:`Look`.
        hand_model: hand model source.
        first_sequence_id: the ``sequence`` id of the first sequence.
        zoom: focal-length factor of the scene camera (:func:`scene_camera`; 1 = ``default_camera()``).

    Returns:
        :class:`TwoHandFrames` of ``n_sequences x n_frames`` frames, sequences consecutive.
    """
    from hands.data.motion import generate_motion

    if n_sequences < 1 or n_frames < 2 or image_px < 8:
        raise ValueError(
            f"generate_synthetic: need n_sequences >= 1, n_frames >= 2, image_px >= 8, got "
            f"{n_sequences}, {n_frames}, {image_px}"
        )
    lk = LOOKS[look] if isinstance(look, str) else look
    cam = scene_camera(int(image_px), zoom)
    assets = hand_assets(hand_model)
    parts = []
    for i in range(int(n_sequences)):
        cfg = motion_config(regimes[i % len(regimes)], int(n_frames), hand_model, zoom)
        motion = generate_motion(int(seed) * 100003 + i, cfg, cam)
        rng = np.random.default_rng([int(seed), 1, i])
        parts.append(render_sequence(motion, lk, rng, assets, int(first_sequence_id) + i))
    return TwoHandFrames.concatenate(parts)


def scene_camera(image_px: int, zoom: float = 1.0) -> Any:
    """The scene camera of every set: ``default_camera().resized(image_px, image_px)`` with both focal lengths
    multiplied by ``zoom`` (principal point and image size unchanged), a :class:`hands.models.camera.PinholeCamera`.

    ``zoom > 1`` narrows the field of view: the same 3-D hands project ``zoom`` times larger about the image
    centre (the ``data.zoom`` key of :func:`make_sets`). ``zoom = 1`` returns the unzoomed camera exactly.

    Raises:
        HandsError: ``zoom`` not a finite number > 0.
    """
    from hands.data.motion import default_camera

    z = check_zoom(zoom)
    cam = default_camera().resized(int(image_px), int(image_px))
    return cam if z == 1.0 else replace(cam, fx=cam.fx * z, fy=cam.fy * z)


def check_zoom(zoom: Any) -> float:
    """``zoom`` as a float, or :class:`hands.errors.HandsError` (one line) unless it is a finite number > 0."""
    from hands.errors import HandsError

    if isinstance(zoom, bool) or not isinstance(zoom, int | float | np.integer | np.floating):
        raise HandsError(f"data.zoom: expected a number > 0, got {zoom!r}")
    if not (math.isfinite(float(zoom)) and float(zoom) > 0):
        raise HandsError(f"data.zoom: expected a finite number > 0, got {zoom!r}")
    return float(zoom)


def motion_config(regime: str, n_frames: int, hand_model: str, zoom: float = 1.0) -> Any:
    """The :class:`hands.data.motion.MotionConfig` of a sequence at ``zoom``.

    The motion generator's in-view check uses the zoomed camera (a sequence a hand of which leaves the narrower
    view is drawn again from the next attempt's seed), so a zoom > 1 allows :data:`ZOOM_MAX_ATTEMPTS` draws instead
    of the default 10: measured at 64 px, 40 frames, 4 test seeds, the draws needed were 1 everywhere at zoom 1;
    ``tzionas`` 1-5 / ``rgb2hands`` 1 at zoom 1.5; ``tzionas`` 9-60 (~3 % accepted: its hands are far apart) /
    ``rgb2hands`` 1-4 at zoom 2. A zoomed set therefore keeps only the draws whose hands stay inside the narrower
    view (closer together, nearer the optical axis); the motions are not moved or re-centred.
    """
    from hands.data.motion import MotionConfig

    attempts = 10 if zoom <= 1.0 else ZOOM_MAX_ATTEMPTS
    return MotionConfig(regime=regime, n_frames=int(n_frames), hand_model=hand_model, max_attempts=attempts)


# ------------------------------------------------------------------------------------------ data sets
SET_NAMES = ("train_synthetic", "train_reallike", "test_tzionas", "test_rgb2hands")


def data_sizes(data_config: dict) -> dict[str, int]:
    """The size keys of :data:`DATA_DEFAULTS` and ``seed`` from a ``data`` config (missing keys: the ``tiny``
    values and seed 0; other keys, e.g. the ``synthetic`` / ``reallike`` switches of run_row, are ignored).

    Raises:
        HandsError: a size that is not a positive integer (``image_px``: a multiple of 16, >= 32), a negative seed.
    """
    from hands.errors import HandsError

    sizes = {**DATA_DEFAULTS["tiny"], "seed": 0}
    for k in sizes:
        if k in data_config:
            v = data_config[k]
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < (0 if k == "seed" else 1):
                raise HandsError(
                    f"data.{k}: expected a {'non-negative' if k == 'seed' else 'positive'} integer, got {v!r}"
                )
            sizes[k] = int(v)
    if sizes["image_px"] % 16 or sizes["image_px"] < 32:
        raise HandsError(f"data.image_px: expected a multiple of 16, >= 32, got {sizes['image_px']}")
    if sizes["train_frames"] < 2 or sizes["test_frames"] < 2:
        raise HandsError("data.train_frames and data.test_frames must be >= 2")
    return sizes


def _readonly(frames: TwoHandFrames) -> TwoHandFrames:
    for a in frames.to_arrays().values():
        a.flags.writeable = False
    return frames


def make_sets(
    data_config: dict, hand_model: str, cache_dir: Path | None, seed: int, data_dir: Path | None = None
) -> dict[str, TwoHandFrames]:
    """The four data sets of the chapter, each cached by :func:`hands.data.cache.cached` (one file per set).

    Args:
        data_config: the ``data`` config: the keys of :data:`DATA_DEFAULTS` and ``seed`` (the data seed of the
            test sets, default 0; see :func:`data_sizes`), and ``zoom`` (default 1.0: the focal-length factor of
            the scene camera, :func:`scene_camera`, the same for all four sets; in the fingerprint when != 1).
        hand_model: hand model source (``"builtin"`` or a MANO file/folder).
        cache_dir: cache folder (None: no disk cache).
        seed: the run's seed; the training sets depend on it. The test sets do not: they use the data seed
            ``TEST_DATA_SEED + 2 x data.seed`` (``test_tzionas``) and ``+ 1`` (``test_rgb2hands``).
        data_dir: the user's ``--data`` folder (:mod:`.userdata` format), or None. Its sets replace the test sets:
            ``DIR/test_tzionas`` and ``DIR/test_rgb2hands``, where present, each replace that set (a missing one
            stays synthetic); a folder with neither is one user set given under both test keys. Not cached (read
            each time).

    Returns:
        ``{"train_synthetic", "train_reallike", "test_tzionas", "test_rgb2hands": TwoHandFrames}`` (read-only
        arrays, shared through the in-memory cache).
    """
    from hands.data.cache import cached, fingerprint
    from hands.papers.rgb2hands import reallike

    s = data_sizes(data_config)
    px = s["image_px"]
    zoom = check_zoom(data_config.get("zoom", 1.0))
    test_seed = TEST_DATA_SEED + 2 * s["seed"]
    n_tr, f_tr, n_te, f_te = s["n_train_sequences"], s["train_frames"], s["n_test_sequences"], s["test_frames"]
    builders = {
        "train_synthetic": (
            int(seed),
            lambda: generate_synthetic(n_tr, f_tr, px, int(seed), hand_model=hand_model, zoom=zoom),
        ),
        "train_reallike": (
            int(seed),
            lambda: reallike.generate_reallike(
                n_tr,
                f_tr,
                px,
                int(seed),
                hand_model=hand_model,
                first_sequence_id=REALLIKE_FIRST_SEQUENCE,
                zoom=zoom,
            ),
        ),
        "test_tzionas": (
            test_seed,
            lambda: generate_synthetic(n_te, f_te, px, test_seed, ("tzionas",), "test", hand_model, zoom=zoom),
        ),
        "test_rgb2hands": (
            test_seed + 1,
            lambda: generate_synthetic(n_te, f_te, px, test_seed + 1, ("rgb2hands",), "test", hand_model, zoom=zoom),
        ),
    }
    user: dict[str, TwoHandFrames] = {}
    if data_dir is not None:
        from hands.papers.rgb2hands.userdata import load_user_frames

        root = Path(data_dir)
        parts = {k: root / k for k in ("test_tzionas", "test_rgb2hands") if (root / k).is_dir()}
        if parts:
            user = {k: _readonly(load_user_frames(p)) for k, p in parts.items()}
        else:
            frames = _readonly(load_user_frames(root))
            user = {"test_tzionas": frames, "test_rgb2hands": frames}
    names = [f.name for f in fields(TwoHandFrames)]
    out = {}
    for name, (data_seed, build) in builders.items():
        if name in user:
            out[name] = user[name]
            continue
        train = name.startswith("train")
        version = reallike.GENERATOR_VERSION if name == "train_reallike" else GENERATOR_VERSION
        # zoom 1 adds nothing, so the unzoomed sets keep their cache keys of before data.zoom existed
        zoomed = {} if zoom == 1.0 else {"zoom": zoom, "zoom_max_attempts": ZOOM_MAX_ATTEMPTS}
        fp = fingerprint(
            f"rgb2hands.{name}",
            f"{version}+{_motion_version()}",
            image_px=px,
            n_sequences=n_tr if train else n_te,
            n_frames=f_tr if train else f_te,
            seed=data_seed,
            hand_model=str(hand_model),
            params=_generator_params(),
            **zoomed,
        )
        out[name] = cached(
            cache_dir,
            fp,
            lambda b=build: _readonly(b()),
            lambda f: f.to_arrays(),
            lambda arrays, _fp: _readonly(TwoHandFrames.from_arrays(arrays)),
            required=names,
        )
    return out


def _generator_params() -> dict[str, Any]:
    """The module constants the sets depend on (in the fingerprint besides the versions)."""
    from dataclasses import asdict

    from hands.papers.rgb2hands import reallike

    return {
        "looks": {k: asdict(v) for k, v in LOOKS.items()},
        "skin": SKIN_RAMP.tolist(),
        "tracker": reallike.TRACKER_ERROR,
        "baseline_m": reallike.BASELINE_M,
        "annotate_every": ANNOTATE_EVERY,
    }


def _motion_version() -> str:
    from hands.data.motion import GENERATOR_VERSION as MOTION_VERSION

    return MOTION_VERSION


def with_look(look: str, **changes: Any) -> Look:
    """A :data:`LOOKS` preset with some fields changed."""
    return replace(LOOKS[look], **changes)
