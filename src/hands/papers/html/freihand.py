"""FreiHAND-like synthetic data, a reader of FreiHAND's published layout and a fixture writer (thesis A.13).

FreiHAND (Zimmermann et al., 2019) shows one RIGHT hand per 224 x 224 image, with the camera intrinsics ``K`` of
each image, 21 keypoints ``xyz``, the 778 MANO vertices ``verts`` (metres, camera frame), the MANO fit as a
61-d vector and a foreground mask. The thesis trains on the 32,560 unaltered (green-screen composited, "gs")
training images only (A.13); :func:`make_freihand` makes a set of that kind, :func:`read_freihand` reads the real
one, :func:`write_freihand_fixture` writes a set in the real layout (tests, ``--data`` fixtures).

Conventions, checked against FreiHAND's toolbox (github lmb-freiburg/freihand: ``utils/fh_utils.py``,
``utils/model.py``, ``utils/mano_utils.py``, ``setup_mano.py``) and tested:

* **Keypoint order**: FreiHAND's 21 keypoints are wrist, thumb (4, base to tip), index, middle, ring, pinky
  (``plot_hand``'s bones; ``get_keypoints_from_mesh_ch`` maps MANO joint ``j`` to keypoint
  :data:`FREIHAND_FROM_MANO16` ``[j]`` and takes the tips from vertices :data:`FREIHAND_TIP_VERTICES`). That is
  the project's order (:mod:`hands.models.keypoints`) exactly, so no reordering is done. Note: FreiHAND's ring and
  pinky tip vertices (555, 672) differ by one from the project's ``MANO_FINGERTIP_IDS`` (554, 671); the synthetic
  sets use the hand model's own keypoints, real FreiHAND ``xyz`` are read as published.
* **The 61-d MANO vector** (``split_theta``): ``[0:48]`` pose (axis-angle: ``[0:3]`` global orientation, ``[3:48]``
  the 15 finger joints RELATIVE TO MANO's ``hands_mean``: FreiHAND's ``HandModel(use_mean_pose=True)`` loads MANO
  with ``flat_hand_mean=False`` and ``use_pca=False``, so the applied articulation is ``hands_mean + theta[3:48]``),
  ``[48:58]`` shape betas, ``[58:60]`` ``uv_root``: the pixel of the root keypoint :data:`ROOT_KEYPOINT` = 9 (middle
  MCP), ``[60]`` ``scale`` = ``focal / z_root`` with ``focal = (fx + fy) / 2``. There is NO translation: FreiHAND
  recovers the root's 3-D position ``xyz_root = ((u - cx) / scale, (v - cy) / scale, focal / scale)``
  (``recover_root``) and translates the posed mesh so that keypoint 9 lands there (``pose_by_root``). The files
  store each entry as a ``1 x 61`` list. :func:`mano_to_params` / :func:`params_to_mano` convert to and from the
  project's hand-model parameters; the synthetic sets use fx = fy, so the round trip is exact.
* **Images**: ``uint8`` RGB, ``(H, W, 3)``; pixel centres at integer ``(u, v) = (column, row)``
  (:mod:`hands.render.raycast`; FreiHAND's ``projectPoints`` is the same pinhole ``K xyz``). Masks are ``bool``,
  stored as JPEG greyscale and read back as ``> 127``.

Synthetic sets (:func:`make_freihand`): sample ``i`` has a pose of :func:`hands.models.builtin.pose.sample_poses`,
random betas ``N(0, 1)`` clipped to +-2, a uniformly random global rotation, the root keypoint at a depth in
:data:`DEPTH_M` projected within 10 % of the image centre, a focal length of ``image_px x`` :data:`FOCAL_PER_PX`
(fx = fy) and the principal point near the centre; all 21 keypoints project inside the image (else the hand is
moved 15 % farther away and checked again). Appearance is chapter 5's (:mod:`hands.papers.rgb2hands.synthetic`,
imported, not copied): per-vertex procedural skin (``skin_albedo``: tone, palm side, nails, creases), Lambert
shading with ambient (``shade_hands``) under one directional light within 60 degrees of the view direction,
a procedural ``"busy"`` background (``procedural_background``), sensor noise (``finish_image``). Every draw of
sample ``i`` comes from ``default_rng([seed, 17, i])`` (the poses from ``sample_poses(n, seed + 1)``), so a set is
a pure function of ``(config, seed)`` and is cached by fingerprint (:func:`hands.data.cache.cached`).

Sizes (:data:`FREIHAND_DEFAULTS`; FreiHAND's own images are 224 px, :data:`FREIHAND_IMAGE_PX`):

=========  =====  =====  =====
key        tiny   smoke  full
=========  =====  =====  =====
image_px   32     64     224
n_samples  8      96     2048
=========  =====  =====  =====

Measured (``benchmarks/bench_html_freihand.py``, CPU time of the process, one thread, shared 2-core machine):
5.7 / 34 ms per image at 64 / 224 px (one bare ``render_buffers`` call: 0.85 / 5.0 ms); the masks cover ~10-20 %
of the image at these settings. ``full`` (2,048 images at 224 px) holds 308 MB of RGB in memory.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from functools import lru_cache
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

__all__ = [
    "FREIHAND_DEFAULTS",
    "FREIHAND_FROM_MANO16",
    "FREIHAND_IMAGE_PX",
    "FREIHAND_TIP_VERTICES",
    "GENERATOR_VERSION",
    "ROOT_KEYPOINT",
    "FreiSet",
    "freihand_config",
    "generate_freihand",
    "make_freihand",
    "mano_to_mesh",
    "mano_to_params",
    "params_to_mano",
    "read_freihand",
    "write_freihand_fixture",
]

GENERATOR_VERSION = "html-freihand-1"
FREIHAND_IMAGE_PX = 224
FREIHAND_DEFAULTS: dict[str, dict[str, Any]] = {
    "tiny": {"image_px": 32, "n_samples": 8, "hand_model": "builtin"},
    "smoke": {"image_px": 64, "n_samples": 96, "hand_model": "builtin"},
    "full": {"image_px": 224, "n_samples": 2048, "hand_model": "builtin"},
}
ROOT_KEYPOINT = 9  # FreiHAND's pose_by_root(root_id=9): the middle-finger MCP
# FreiHAND's get_keypoints_from_mesh_ch: MANO joint j -> FreiHAND keypoint FREIHAND_FROM_MANO16[j] (transcribed)
FREIHAND_FROM_MANO16 = (0, 5, 6, 7, 9, 10, 11, 17, 18, 19, 13, 14, 15, 1, 2, 3)
FREIHAND_TIP_VERTICES = (744, 320, 443, 555, 672)  # kpId2vertices: thumb, index, middle, ring, pinky tips
MANO_DIM = 61
SPLITS = ("training", "evaluation")

DEPTH_M = (0.45, 0.65)  # depth of the root keypoint
FOCAL_PER_PX = (1.9, 2.6)  # fx = fy = image_px x this
CENTRE_JITTER = 0.1  # the root keypoint projects within this fraction of the image size of the centre
BETA_CLIP = 2.0
LIGHT_SPREAD_DEG = 60.0
KEYPOINT_MARGIN_PX = 1.0
MAX_PLACEMENTS = 30


# ------------------------------------------------------------------------------------------ the set
@dataclass(frozen=True)
class FreiSet:
    """A FreiHAND-format set of ``N`` single right-hand images.

    Attributes:
        rgb: ``(N, H, W, 3)`` uint8 RGB.
        K: ``(N, 3, 3)`` float64 intrinsics, pixels.
        xyz: ``(N, 21, 3)`` float64 keypoints, metres, camera frame, project (= FreiHAND) order.
        verts: ``(N, V, 3)`` float64 mesh vertices, metres, camera frame (V = 778 for MANO and the built-in hand).
        mano: ``(N, 61)`` float64, FreiHAND's MANO vector (module docstring: pose 48 relative to ``hands_mean``,
            betas 10, uv_root 2, scale 1).
        mask: ``(N, H, W)`` bool foreground, or None (FreiHAND's evaluation split has no masks).
    """

    rgb: np.ndarray
    K: np.ndarray
    xyz: np.ndarray
    verts: np.ndarray
    mano: np.ndarray
    mask: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = self.rgb.shape[0]
        if self.rgb.ndim != 4 or self.rgb.shape[-1] != 3 or self.rgb.dtype != np.uint8:
            raise ValueError(f"FreiSet.rgb: expected (N, H, W, 3) uint8, got {self.rgb.shape} {self.rgb.dtype}")
        expect = {"K": (n, 3, 3), "xyz": (n, 21, 3), "mano": (n, MANO_DIM)}
        for name, shape in expect.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"FreiSet.{name}: expected shape {shape}, got {getattr(self, name).shape}")
        if self.verts.ndim != 3 or self.verts.shape[0] != n or self.verts.shape[2] != 3:
            raise ValueError(f"FreiSet.verts: expected shape ({n}, V, 3), got {self.verts.shape}")
        if self.mask is not None and self.mask.shape != self.rgb.shape[:3]:
            raise ValueError(f"FreiSet.mask: expected shape {self.rgb.shape[:3]}, got {self.mask.shape}")

    def __len__(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def image_px(self) -> tuple[int, int]:
        """``(H, W)`` of the images."""
        return int(self.rgb.shape[1]), int(self.rgb.shape[2])

    @property
    def nbytes(self) -> int:
        """Total size of the arrays, bytes (for the in-memory cache)."""
        return sum(a.nbytes for a in self.to_arrays().values())

    def uv(self) -> np.ndarray:
        """``(N, 21, 2)`` pixel coordinates ``(u, v)`` of the keypoints (FreiHAND's ``projectPoints``)."""
        uvw = np.einsum("nij,nkj->nki", self.K, self.xyz)
        return uvw[..., :2] / uvw[..., 2:3]

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``{name: array}`` (no mask entry when the mask is None)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        if out["mask"] is None:
            del out["mask"]
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, Any]) -> FreiSet:
        """Inverse of :meth:`to_arrays` (ValueError on a missing array or a wrong shape)."""
        missing = [k for k in ("rgb", "K", "xyz", "verts", "mano") if k not in arrays]
        if missing:
            raise ValueError(f"FreiSet: missing arrays {missing}")
        mask = arrays.get("mask")
        return cls(
            rgb=np.asarray(arrays["rgb"], np.uint8),
            K=np.asarray(arrays["K"], np.float64),
            xyz=np.asarray(arrays["xyz"], np.float64),
            verts=np.asarray(arrays["verts"], np.float64),
            mano=np.asarray(arrays["mano"], np.float64),
            mask=None if mask is None else np.asarray(mask, bool),
        )

    def subset(self, index: Any) -> FreiSet:
        """The samples ``index`` (an int array, a slice or a bool mask over ``N``)."""
        return FreiSet(**{k: v[index] for k, v in self.to_arrays().items()})


# ------------------------------------------------------------------------------------------ MANO vector
@lru_cache(maxsize=2)
def _model(source: str) -> Any:
    import torch

    from hands.models.hand_model import load_hand_model

    return load_hand_model(source, "right", dtype=torch.float64)


def _resolve_model(hand_model: Any) -> Any:
    return _model(str(hand_model)) if isinstance(hand_model, str | Path) else hand_model


def _hands_mean(model: Any) -> np.ndarray:
    hm = model.data.hands_mean
    return np.zeros(45) if hm is None else np.asarray(hm, np.float64)


def _focal_pp(K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """FreiHAND's ``get_focal_pp``: ``focal = (fx + fy) / 2`` ``(N,)`` and the principal point ``(N, 2)``."""
    return 0.5 * (K[:, 0, 0] + K[:, 1, 1]), K[:, :2, 2]


def _posed(model: Any, betas: np.ndarray, pose: np.ndarray, global_orient: np.ndarray) -> tuple:
    import torch

    t = lambda a: torch.tensor(np.asarray(a, np.float64))  # noqa: E731 (a copy: inputs may be read-only)
    with torch.no_grad():
        out = model(betas=t(betas), pose=t(pose), global_orient=t(global_orient))
    return out.keypoints.double().numpy(), out.vertices.double().numpy()


def mano_to_params(mano: Any, K: Any, hand_model: Any = "builtin") -> dict[str, np.ndarray]:
    """FreiHAND's 61-d vectors -> the project's hand-model parameters (FreiHAND's ``pose_by_root``).

    Args:
        mano: ``(N, 61)`` (or ``(N, 1, 61)``) FreiHAND MANO vectors (module docstring).
        K: ``(N, 3, 3)`` intrinsics of the images, pixels.
        hand_model: a right :class:`hands.models.hand_model.HandModel` or a model source (``"builtin"``, MANO file).

    Returns:
        ``{"betas" (N, 10), "pose" (N, 45) absolute articulation (hands_mean added), "global_orient" (N, 3),
        "transl" (N, 3) metres}``: ``hand_model(**params)`` poses the hand in the camera frame.
    """
    m = np.asarray(mano, np.float64).reshape(-1, MANO_DIM)
    K = np.asarray(K, np.float64).reshape(-1, 3, 3)
    if len(K) != len(m):
        raise ValueError(f"mano_to_params: {len(m)} MANO vectors but {len(K)} intrinsics")
    model = _resolve_model(hand_model)
    n_betas = min(10, int(model.n_betas))
    betas = m[:, 48 : 48 + n_betas]
    pose = _hands_mean(model) + m[:, 3:48]
    orient = m[:, :3]
    focal, pp = _focal_pp(K)
    scale = m[:, 60]
    root = np.concatenate([(m[:, 58:60] - pp) / scale[:, None], (focal / scale)[:, None]], axis=1)
    kp, _ = _posed(model, betas, pose, orient)
    return {"betas": betas, "pose": pose, "global_orient": orient, "transl": root - kp[:, ROOT_KEYPOINT]}


def mano_to_mesh(mano: Any, K: Any, hand_model: Any = "builtin") -> tuple[np.ndarray, np.ndarray]:
    """FreiHAND's 61-d vectors -> ``(xyz (N, 21, 3), verts (N, V, 3))`` in metres, camera frame."""
    import torch

    model = _resolve_model(hand_model)
    p = mano_to_params(mano, K, model)
    with torch.no_grad():
        out = model(**{k: torch.tensor(v) for k, v in p.items()})
    return out.keypoints.double().numpy(), out.vertices.double().numpy()


def params_to_mano(
    betas: Any, pose: Any, global_orient: Any, transl: Any, K: Any, hand_model: Any = "builtin"
) -> np.ndarray:
    """The project's hand-model parameters -> FreiHAND's ``(N, 61)`` vectors (inverse of :func:`mano_to_params`).

    Args:
        betas: ``(N, B)`` with ``B <= 10`` (zero-padded to 10).
        pose: ``(N, 45)`` absolute articulation, radians (``hands_mean`` is subtracted).
        global_orient: ``(N, 3)`` axis-angle.
        transl: ``(N, 3)`` metres.
        K: ``(N, 3, 3)``; ``uv_root`` and ``scale`` come from it (exact inverse when fx = fy).
        hand_model: as in :func:`mano_to_params`.

    Returns:
        ``(N, 61)`` float64.
    """
    model = _resolve_model(hand_model)
    betas = np.asarray(betas, np.float64)
    n = len(betas)
    pose, orient, transl = (np.asarray(a, np.float64).reshape(n, -1) for a in (pose, global_orient, transl))
    K = np.asarray(K, np.float64).reshape(n, 3, 3)
    kp, _ = _posed(model, betas, pose, orient)
    root = kp[:, ROOT_KEYPOINT] + transl
    focal, _ = _focal_pp(K)
    uvw = np.einsum("nij,nj->ni", K, root)
    out = np.zeros((n, MANO_DIM))
    out[:, :3] = orient
    out[:, 3:48] = pose - _hands_mean(model)
    out[:, 48 : 48 + betas.shape[1]] = betas
    out[:, 58:60] = uvw[:, :2] / uvw[:, 2:3]
    out[:, 60] = focal / root[:, 2]
    return out


# ------------------------------------------------------------------------------------------ synthetic sets
def freihand_config(config: dict | None) -> dict[str, Any]:
    """The keys of :data:`FREIHAND_DEFAULTS` from ``config`` (missing keys: the ``tiny`` values; other keys ignored).

    Raises:
        HandsError: ``image_px`` not an integer >= 16, ``n_samples`` not a positive integer, ``hand_model`` not a
            string.
    """
    from hands.errors import HandsError

    out = dict(FREIHAND_DEFAULTS["tiny"])
    for k in ("image_px", "n_samples"):
        v = (config or {}).get(k, out[k])
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < (16 if k == "image_px" else 1):
            raise HandsError(f"freihand.{k}: expected an integer >= {16 if k == 'image_px' else 1}, got {v!r}")
        out[k] = int(v)
    hm = (config or {}).get("hand_model", out["hand_model"])
    if not isinstance(hm, str | Path):
        raise HandsError(f"freihand.hand_model: expected a model source (a string), got {hm!r}")
    out["hand_model"] = str(hm)
    return out


def _random_rotvec(rng: np.random.Generator) -> np.ndarray:
    """A uniformly distributed rotation (normalised Gaussian quaternion) as an axis-angle vector."""
    from scipy.spatial.transform import Rotation

    q = rng.standard_normal(4)
    return Rotation.from_quat(q / np.linalg.norm(q)).as_rotvec()


def _place(
    rng: np.random.Generator, kp0: np.ndarray, v0: np.ndarray, px: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rotate the (orientation-free) hand about its wrist and place it in front of a camera.

    Returns ``(global_orient (3,), transl (3,), K (3, 3), (xyz (21, 3), verts (V, 3)) stacked as a tuple)``.
    """
    from scipy.spatial.transform import Rotation

    wrist = kp0[0]
    f = px * rng.uniform(*FOCAL_PER_PX)
    c = (px - 1) / 2.0 + rng.uniform(-0.03, 0.03, 2) * px
    K = np.array([[f, 0.0, c[0]], [0.0, f, c[1]], [0.0, 0.0, 1.0]])
    target_uv = (px - 1) / 2.0 + rng.uniform(-CENTRE_JITTER, CENTRE_JITTER, 2) * px
    z = rng.uniform(*DEPTH_M)
    rotvec = _random_rotvec(rng)
    for attempt in range(MAX_PLACEMENTS):
        if 0 < attempt < MAX_PLACEMENTS // 2:
            rotvec = _random_rotvec(rng)  # a new orientation
        R = Rotation.from_rotvec(rotvec).as_matrix()
        kp = (kp0 - wrist) @ R.T + wrist  # the model's global rotation acts about the wrist (MANO joint 0)
        root = np.array([(target_uv[0] - c[0]) * z / f, (target_uv[1] - c[1]) * z / f, z])
        transl = root - kp[ROOT_KEYPOINT]
        xyz = kp + transl
        uv = xyz[:, :2] / xyz[:, 2:3] * f + c
        if np.all(xyz[:, 2] > 0.05) and np.all(uv >= KEYPOINT_MARGIN_PX) and np.all(uv <= px - 1 - KEYPOINT_MARGIN_PX):
            break
        if attempt >= MAX_PLACEMENTS // 2:
            z *= 1.15  # keep the last orientation, move the hand away until it fits
    verts = (v0 - wrist) @ R.T + wrist + transl
    return rotvec, transl, K, (xyz, verts)


def _light(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float, float]:
    """One directional light for ``shade_hands``: direction towards the light (camera frame, within
    :data:`LIGHT_SPREAD_DEG` of the direction to the camera), tint ``(3,)``, ambient and diffuse levels."""
    theta = math.radians(LIGHT_SPREAD_DEG) * math.sqrt(rng.random())
    phi = rng.uniform(0.0, 2.0 * math.pi)
    d = np.array([math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), -math.cos(theta)])
    return d, 1.0 + 0.04 * rng.standard_normal(3), rng.uniform(0.25, 0.5), rng.uniform(0.5, 0.8)


def generate_freihand(image_px: int, n_samples: int, seed: int, hand_model: str = "builtin") -> FreiSet:
    """Render a FreiHAND-like set (module docstring); deterministic in its arguments, not cached.

    Args:
        image_px: image side ``H = W``, pixels (FreiHAND: 224).
        n_samples: number of images ``N``.
        seed: non-negative data seed.
        hand_model: hand model source (its right hand is used).

    Returns:
        :class:`FreiSet` with masks.
    """
    from hands.models.builtin.pose import sample_poses
    from hands.papers.rgb2hands.synthetic import (
        LOOKS,
        finish_image,
        hand_assets,
        procedural_background,
        shade_hands,
        skin_albedo,
    )
    from hands.render import render_buffers

    if seed < 0:
        raise ValueError(f"generate_freihand: seed must be >= 0, got {seed}")
    px, n = int(image_px), int(n_samples)
    assets = hand_assets(hand_model)
    model = assets.model.right
    faces = assets.faces[1]
    look = LOOKS["synthetic"]
    n_betas = min(10, int(model.n_betas))
    poses = sample_poses(n, seed=int(seed) + 1)
    rngs = [np.random.default_rng([int(seed), 17, i]) for i in range(n)]
    betas = np.stack([np.clip(r.standard_normal(n_betas), -BETA_CLIP, BETA_CLIP) for r in rngs])
    kp0, v0 = _posed(model, betas, poses, np.zeros((n, 3)))
    rgb = np.zeros((n, px, px, 3), np.uint8)
    mask = np.zeros((n, px, px), bool)
    K = np.zeros((n, 3, 3))
    xyz = np.zeros((n, 21, 3))
    verts = np.zeros((n, v0.shape[1], 3))
    orient = np.zeros((n, 3))
    transl = np.zeros((n, 3))
    for i, rng in enumerate(rngs):
        orient[i], transl[i], K[i], (xyz[i], verts[i]) = _place(rng, kp0[i], v0[i], px)
        buf = render_buffers([(verts[i], faces)], K[i], px, px)
        fg = buf.mask
        albedo = skin_albedo(assets, rng, look)  # (2, V, 3), left then right: the right hand is index 1
        light = _light(rng)
        img = procedural_background(rng, px, px, "busy", (0, 2))
        maps = SimpleNamespace(seg=np.where(fg, 2, 0), face_id=buf.face_id, bary=buf.bary)
        _, colour = shade_hands(maps, np.stack([verts[i], verts[i]]), assets, albedo, light)
        img[fg] = colour
        rgb[i] = finish_image(img, rng, look, np.ones(3))
        mask[i] = fg
    mano = params_to_mano(betas, poses, orient, transl, K, model)
    return FreiSet(rgb=rgb, K=K, xyz=xyz, verts=verts, mano=mano, mask=mask)


def _readonly(s: FreiSet) -> FreiSet:
    for a in s.to_arrays().values():
        a.flags.writeable = False
    return s


def make_freihand(config: dict | None, seed: int, cache_dir: str | Path | None) -> FreiSet:
    """A FreiHAND-like synthetic set, cached by fingerprint (:func:`hands.data.cache.cached`).

    Args:
        config: ``{"image_px", "n_samples", "hand_model"}`` (:data:`FREIHAND_DEFAULTS`; :func:`freihand_config`).
        seed: non-negative data seed (use different seeds for training and test sets).
        cache_dir: cache folder (None: no disk cache; the in-memory cache is still used).

    Returns:
        :class:`FreiSet` (read-only arrays, shared through the in-memory cache: do not modify).

    Raises:
        HandsError: a bad config value or a negative seed (one line).
    """
    from hands.data.cache import cached, fingerprint
    from hands.errors import HandsError

    c = freihand_config(config)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise HandsError(f"freihand seed: expected a non-negative integer, got {seed!r}")
    fp = fingerprint("html.freihand", GENERATOR_VERSION, seed=int(seed), **c)
    return cached(
        cache_dir,
        fp,
        lambda: _readonly(generate_freihand(c["image_px"], c["n_samples"], int(seed), c["hand_model"])),
        lambda s: s.to_arrays(),
        lambda arrays, _fp: _readonly(FreiSet.from_arrays(arrays)),
        required=("rgb", "K", "xyz", "verts", "mano", "mask"),
    )


# ------------------------------------------------------------------------------------------ FreiHAND's layout
def _json(path: Path) -> Any:
    from hands.errors import DataError

    if not path.is_file():
        raise DataError(f"{path}: missing file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: unreadable ({type(exc).__name__})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None


def _stack(obj: Any, path: Path, shape: tuple[int | None, ...], what: str) -> np.ndarray:
    """A JSON list of ``N`` arrays of ``shape`` (None = any size, equal for all) -> ``(N, *shape)`` float64."""
    from hands.errors import DataError

    if not isinstance(obj, list) or not obj:
        raise DataError(f"{path}: expected a non-empty list of {what}")
    try:
        a = np.asarray(obj, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{path}: expected a list of equally shaped numeric {what}") from None
    if a.ndim != len(shape) + 1 or any(s is not None and s != t for s, t in zip(shape, a.shape[1:], strict=True)):
        want = " x ".join("V" if s is None else str(s) for s in shape)
        raise DataError(f"{path}: expected {what} of {want} numbers each, got an array of shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise DataError(f"{path}: {what} contain non-finite numbers")
    return a


def _image(path: Path, grey: bool) -> np.ndarray:
    import cv2

    from hands.errors import DataError

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR) if path.is_file() else None
    if img is None:
        raise DataError(f"{path}: missing or unreadable image")
    return img if grey else img[..., ::-1]


def read_freihand(folder: str | Path, split: str = "training", limit: int | None = None) -> FreiSet:
    """Read FreiHAND's published layout (the unaltered "gs" images: ids ``0 .. N-1``).

    Files (``S`` = ``split``): ``S_K.json`` (``N`` 3 x 3), ``S_mano.json`` (``N`` 1 x 61), ``S_xyz.json``
    (``N`` 21 x 3, metres), ``S_verts.json`` (``N`` 778 x 3, metres), ``S/rgb/%08d.jpg`` and, for ``training``,
    ``S/mask/%08d.jpg`` (``> 127`` is foreground). FreiHAND's evaluation split has no masks unless the folder
    ``evaluation/mask`` exists (then it is read like the training one); otherwise ``mask`` is None. The training
    folder holds 4 x 32,560 images (four compositing versions, ``sample_version``): only the first ``N`` (the
    green-screen composites the thesis trains on, A.13) are read.

    Args:
        folder: the data set root (the folder with ``training_K.json`` and ``training/``).
        split: ``"training"`` or ``"evaluation"``.
        limit: read only the first ``limit`` samples (the JSON files are parsed whole).

    Returns:
        :class:`FreiSet`.

    Raises:
        DataError: a missing or corrupt file, inconsistent counts or image sizes (one line naming the file).
        ValueError: a bad ``split`` or ``limit``.
    """
    from hands.errors import DataError

    if split not in SPLITS:
        raise ValueError(f"read_freihand: split must be one of {SPLITS}, got {split!r}")
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 1):
        raise ValueError(f"read_freihand: limit must be a positive integer or None, got {limit!r}")
    root = Path(folder)
    paths = {k: root / f"{split}_{k}.json" for k in ("K", "mano", "xyz", "verts")}
    K = _stack(_json(paths["K"]), paths["K"], (3, 3), "3 x 3 intrinsics")
    mano = _json(paths["mano"])
    nested = isinstance(mano, list) and bool(mano) and isinstance(mano[0], list) and bool(mano[0])
    nested = nested and isinstance(mano[0][0], list)  # FreiHAND's entries are 1 x 61; plain 61-lists also pass
    mano = _stack(mano, paths["mano"], (1, MANO_DIM) if nested else (MANO_DIM,), "MANO vectors")
    mano = mano.reshape(-1, MANO_DIM)
    xyz = _stack(_json(paths["xyz"]), paths["xyz"], (21, 3), "keypoint sets")
    verts = _stack(_json(paths["verts"]), paths["verts"], (None, 3), "vertex sets")
    n = len(K)
    for name, a in (("mano", mano), ("xyz", xyz), ("verts", verts)):
        if len(a) != n:
            raise DataError(f"{paths[name]}: {len(a)} entries, but {paths['K'].name} has {n}")
    n = n if limit is None else min(n, int(limit))
    mask_dir = root / split / "mask"
    with_mask = split == "training" or mask_dir.is_dir()
    rgb, masks = [], []
    for i in range(n):
        p = root / split / "rgb" / f"{i:08d}.jpg"
        img = _image(p, grey=False)
        if rgb and img.shape != rgb[0].shape:
            raise DataError(
                f"{p}: image of {img.shape[1]} x {img.shape[0]} px, the first one is "
                f"{rgb[0].shape[1]} x {rgb[0].shape[0]}"
            )
        rgb.append(img)
        if with_mask:
            pm = mask_dir / f"{i:08d}.jpg"
            m = _image(pm, grey=True)
            if m.shape != img.shape[:2]:
                raise DataError(
                    f"{pm}: mask of {m.shape[1]} x {m.shape[0]} px, its image is {img.shape[1]} x {img.shape[0]}"
                )
            masks.append(m > 127)
    return FreiSet(
        rgb=np.stack(rgb).astype(np.uint8),
        K=K[:n],
        xyz=xyz[:n],
        verts=verts[:n],
        mano=mano[:n],
        mask=np.stack(masks) if with_mask else None,
    )


def write_freihand_fixture(folder: str | Path, frei: FreiSet, split: str = "training", quality: int = 95) -> Path:
    """Write ``frei`` in FreiHAND's layout (the files :func:`read_freihand` reads), e.g. for tests and ``--data``.

    JSON files as FreiHAND's (``S_mano.json`` entries ``1 x 61``), images as JPEG (``quality``; lossy: pixel values
    change by a few levels), masks as greyscale JPEG 0 / 255 (read back exactly for binary masks).

    Args:
        folder: the root to write (created).
        frei: the set.
        split: ``"training"`` or ``"evaluation"``.
        quality: JPEG quality.

    Returns:
        ``folder`` as a Path.
    """
    import cv2

    if split not in SPLITS:
        raise ValueError(f"write_freihand_fixture: split must be one of {SPLITS}, got {split!r}")
    root = Path(folder)
    (root / split / "rgb").mkdir(parents=True, exist_ok=True)
    docs = {
        "K": frei.K.tolist(),
        "mano": frei.mano[:, None, :].tolist(),
        "xyz": frei.xyz.tolist(),
        "verts": frei.verts.tolist(),
    }
    for k, v in docs.items():
        (root / f"{split}_{k}.json").write_text(json.dumps(v))
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    for i in range(len(frei)):
        cv2.imwrite(str(root / split / "rgb" / f"{i:08d}.jpg"), np.ascontiguousarray(frei.rgb[i, ..., ::-1]), params)
    if frei.mask is not None:
        (root / split / "mask").mkdir(parents=True, exist_ok=True)
        for i in range(len(frei)):
            m = np.where(frei.mask[i], 255, 0).astype(np.uint8)
            cv2.imwrite(str(root / split / "mask" / f"{i:08d}.jpg"), m, params)
    return root
