"""Loader (and fixture writer) for the NYU hand pose dataset (Tompson et al., 2014) in its published format.

Layout of a split folder ``<root>/<split>/`` (``split`` = ``train`` or ``test``):

* ``joint_data.mat`` (MATLAB v5) with ``joint_names`` (1 x 36 cell of strings), ``joint_uvd`` and ``joint_xyz``,
  each of shape ``(n_kinects, N, 36, 3)`` (the three Kinects: 1 front, 2 top, 3 side).
  ``joint_uvd`` is ``(u px, v px, depth mm)``; ``joint_xyz`` is millimetres in NYU's camera frame, which has
  **y pointing up**: ``x = (u - cx) z / fx``, ``y = (cy - v) z / fy``, ``z = depth`` (the convention of the
  DeepPrior / DeepPrior++ importers). The loader converts to the project's frame (metres, OpenCV: x right,
  **y down**, z forward): ``(x, y, z)_project = (x, -y, z)_nyu / 1000``.
* ``depth_<kinect>_<frame:07d>.png``, frames numbered from 1: 640 x 480 RGB PNG, depth in millimetres
  ``= G * 256 + B`` (R unused). ``0`` means no reading; values above 10 m (e.g. the ``32001`` no-value code
  used by some NYU tools) are set to ``0`` as well.
* Intrinsics (all Kinects): ``fx = 588.03, fy = 587.07, cx = 320, cy = 240`` pixels.

Keypoints. NYU labels 36 points: for each finger F1 (pinky), F2 (ring), F3 (middle), F4 (index) and the thumb TH,
six points ``KNU3_A, KNU3_B, KNU2_A, KNU2_B, KNU1_A, KNU1_B`` (distal, middle, proximal segment; ``A`` the
distal end of the segment, ``B`` its base joint), then ``PALM_1 .. PALM_6`` (``PALM_1`` / ``PALM_2`` the
ulnar / radial side of the wrist). The project's 21 keypoints (wrist, then thumb, index, middle, ring, pinky,
each base to tip) are taken from NYU as (All-21, thesis Figure 4.4 right):

* finger ``MCP, PIP, DIP, tip`` = ``KNU1_B, KNU2_B, KNU3_B, KNU3_A``;
* thumb ``CMC, MCP, IP, tip`` = ``TH_KNU1_B, TH_KNU2_B, TH_KNU3_B, TH_KNU3_A`` (for the thumb the NYU segments
  are metacarpal, proximal and distal phalanx);
* wrist = midpoint of ``PALM_1`` and ``PALM_2`` (NYU has no point on the wrist joint itself).

The 14 NYU points commonly evaluated (Tompson et al.; indices ``0 3 6 9 12 15 18 21 24 25 27 30 31 32``) are
the tip and PIP of the four fingers, tip / IP / MCP of the thumb, the two wrist-side points and ``PALM_3``
(the palm centre). **Match-11** (thesis Figure 4.4 left: "only 11 of the 14 ... have a joint roughly
corresponding to the volumetric model") keeps the 11 finger and thumb points, which are exactly joints of the
kinematic skeleton, and drops the three palm points: the two wrist-side points lie on the surface on either side
of the wrist and the palm centre lies inside the palm, none at a skeleton joint. **Lab-6** = wrist and the five
fingertips (the supervised keypoints, as annotated in HANDID), **Unlab-15** = the other 15.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hands.errors import DataError
from hands.models.keypoints import ALL_21, KEYPOINT_SUBSETS, LAB_6, MATCH_11, UNLAB_15  # noqa: F401 (re-exported)

NYU_FX, NYU_FY, NYU_CX, NYU_CY = 588.03, 587.07, 320.0, 240.0
NYU_IMAGE_SHAPE = (480, 640)  # (H, W)
NYU_MAX_DEPTH_MM = 10000.0  # readings above this are no readings
SPLITS = ("train", "test")

NYU_JOINT_NAMES: tuple[str, ...] = tuple(
    [
        f"{f}_{k}"
        for f in ("F1", "F2", "F3", "F4", "TH")
        for k in ("KNU3_A", "KNU3_B", "KNU2_A", "KNU2_B", "KNU1_A", "KNU1_B")
    ]
    + [f"PALM_{i}" for i in range(1, 7)]
)
# The 14 NYU points evaluated by Tompson et al. and most later work.
NYU_EVAL_14 = (0, 3, 6, 9, 12, 15, 18, 21, 24, 25, 27, 30, 31, 32)

KEYPOINT_NAMES_21 = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "pinky_mcp", "pinky_pip", "pinky_dip", "pinky_tip",
)  # fmt: skip


def _nyu_to_21() -> np.ndarray:
    w = np.zeros((21, 36))
    w[0, 30] = w[0, 31] = 0.5  # wrist = midpoint of the two wrist-side points PALM_1, PALM_2
    for k, first in enumerate((24, 18, 12, 6, 0)):  # thumb, index, middle, ring, pinky
        for j, off in enumerate((5, 3, 1, 0)):  # KNU1_B, KNU2_B, KNU3_B, KNU3_A: base .. tip
            w[1 + 4 * k + j, first + off] = 1.0
    return w


NYU_TO_21 = _nyu_to_21()  # (21, 36): keypoints21 = NYU_TO_21 @ joints36 (All-21)

# NYU_EVAL_14 without the three palm points: pinky/ring/middle/index tip and PIP, thumb tip, IP, MCP; in the
# 21 keypoints they are hands.models.keypoints.MATCH_11 (keypoint subsets of Figure 4.4 have their home there).
MATCH_11_NYU = (0, 3, 6, 9, 12, 15, 18, 21, 24, 25, 27)


def nyu_intrinsics() -> np.ndarray:
    """``(3, 3)`` float64 intrinsics of the NYU Kinects, pixels."""
    return np.array([[NYU_FX, 0.0, NYU_CX], [0.0, NYU_FY, NYU_CY], [0.0, 0.0, 1.0]])


def nyu_to_keypoints21(joints36: np.ndarray) -> np.ndarray:
    """The project's 21 keypoints from NYU's 36 points (All-21, see the module docstring).

    Args:
        joints36: ``(..., 36, 3)`` NYU points (any units / frame).

    Returns:
        ``(..., 21, 3)`` in the same units and frame.
    """
    j = np.asarray(joints36, dtype=np.float64)
    if j.shape[-2:] != (36, 3):
        raise ValueError(f"joints36 must have shape (..., 36, 3), got {j.shape}")
    return np.einsum("kj,...jc->...kc", NYU_TO_21, j)


def keypoints21_to_nyu36(keypoints: np.ndarray, palm_half_width_m: float = 0.02) -> np.ndarray:
    """36 NYU points whose All-21 mapping (:data:`hands.data.nyu.NYU_TO_21`) gives back ``keypoints``.

    The finger joints are copied, the segment ends ``KNU1_A`` / ``KNU2_A`` are put on the next joint,
    ``PALM_1`` / ``PALM_2`` at ``palm_half_width_m`` either side of the wrist along the pinky -> index MCP
    direction, ``PALM_3 .. PALM_6`` on the middle of the palm (wrist to middle MCP). For fixtures only.

    Args:
        keypoints: ``(N, 21, 3)`` metres.
        palm_half_width_m: half the distance of the two wrist-side points, metres.

    Returns:
        ``(N, 36, 3)`` metres.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[1:] != (21, 3):
        raise ValueError(f"keypoints must have shape (N, 21, 3), got {kp.shape}")
    j = np.zeros((kp.shape[0], 36, 3))
    for k, first in enumerate((24, 18, 12, 6, 0)):  # thumb, index, middle, ring, pinky blocks of NYU
        base, mid, dist, tip = (kp[:, 1 + 4 * k + m] for m in range(4))
        j[:, first + 0], j[:, first + 1] = tip, dist  # KNU3_A, KNU3_B
        j[:, first + 2], j[:, first + 3] = dist, mid  # KNU2_A, KNU2_B
        j[:, first + 4], j[:, first + 5] = mid, base  # KNU1_A, KNU1_B
    side = kp[:, 5] - kp[:, 17]
    side = side / np.linalg.norm(side, axis=-1, keepdims=True)
    j[:, 30] = kp[:, 0] - palm_half_width_m * side
    j[:, 31] = kp[:, 0] + palm_half_width_m * side
    j[:, 32:36] = (0.5 * (kp[:, 0] + kp[:, 9]))[:, None]
    return j


def nyu_xyz_to_camera(xyz_mm: np.ndarray) -> np.ndarray:
    """NYU ``joint_xyz`` (mm, y up) to the project's camera frame (metres, y down)."""
    p = np.asarray(xyz_mm, dtype=np.float64) / 1000.0
    return p * np.array([1.0, -1.0, 1.0])


def camera_to_nyu_xyz(xyz_m: np.ndarray) -> np.ndarray:
    """Project camera frame (metres, y down) to NYU ``joint_xyz`` (mm, y up); inverse of :func:`nyu_xyz_to_camera`."""
    p = np.asarray(xyz_m, dtype=np.float64) * 1000.0
    return p * np.array([1.0, -1.0, 1.0])


def depth_png_path(split_dir: Path, kinect: int, frame: int) -> Path:
    """``<split_dir>/depth_<kinect>_<frame:07d>.png`` (frames numbered from 1)."""
    return Path(split_dir) / f"depth_{kinect}_{frame:07d}.png"


def read_nyu_depth(path: str | Path) -> np.ndarray:
    """Read one NYU depth PNG.

    Args:
        path: the ``depth_*.png`` file.

    Returns:
        ``(480, 640)`` float32 depth, millimetres (``0`` = no reading).

    Raises:
        DataError: missing, unreadable, or not a 480 x 640 8-bit RGB PNG.
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: depth image not found")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"{path}: cannot read the PNG (corrupt or not an image)")
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3 or img.shape[:2] != NYU_IMAGE_SHAPE:
        raise DataError(f"{path}: expected a 480 x 640 8-bit RGB PNG, got shape {img.shape} of {img.dtype}")
    depth = img[:, :, 1].astype(np.float32) * 256.0 + img[:, :, 0]  # OpenCV order is B, G, R
    depth[depth > NYU_MAX_DEPTH_MM] = 0.0
    return depth


@dataclass
class NYUSet:
    """One split of the NYU dataset for one Kinect, with lazily read depth images.

    Attributes:
        split_dir: the split folder.
        kinect: Kinect index (1 front, 2 top, 3 side).
        frames: ``(N,)`` int64 NYU frame numbers (from 1).
        joints: ``(N, 36, 3)`` float64 NYU points in the project's camera frame, metres.
        joints_uvd: ``(N, 36, 3)`` float64 ``(u px, v px, depth mm)`` as stored.
        joint_names: the 36 names from the file.
        K: ``(3, 3)`` intrinsics, pixels.
    """

    split_dir: Path
    kinect: int
    frames: np.ndarray
    joints: np.ndarray
    joints_uvd: np.ndarray
    joint_names: tuple[str, ...]
    K: np.ndarray = field(default_factory=nyu_intrinsics)

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    @property
    def keypoints21(self) -> np.ndarray:
        """``(N, 21, 3)`` project keypoints (All-21 mapping), camera frame, metres."""
        return nyu_to_keypoints21(self.joints)

    def depth_path(self, i: int) -> Path:
        """Path of the depth PNG of item ``i``."""
        return depth_png_path(self.split_dir, self.kinect, int(self.frames[i]))

    def depth(self, i: int) -> np.ndarray:
        """``(480, 640)`` float32 depth of item ``i``, millimetres (read from disk)."""
        return read_nyu_depth(self.depth_path(i))

    def depths(self, indices: Sequence[int] | None = None) -> np.ndarray:
        """``(n, 480, 640)`` float32 depths of ``indices`` (all items by default), millimetres."""
        idx = range(len(self)) if indices is None else indices
        return np.stack([self.depth(i) for i in idx]) if len(idx) else np.zeros((0, *NYU_IMAGE_SHAPE), np.float32)


def _check_link(path: Path, what: str) -> None:
    """Raise DataError if ``path`` is a symlink that loops or dangles (``is_dir`` / ``is_file`` say only False)."""
    if path.is_symlink():
        try:
            path.resolve(strict=True)
        except (OSError, RuntimeError):  # ELOOP / ENOENT; Python < 3.13 raises RuntimeError for a loop
            raise DataError(f"{path}: {what} is a symlink loop or a dangling link") from None


def _load_mat(path: Path) -> dict:
    import scipy.io

    if not path.is_file():
        raise DataError(f"{path}: joint_data.mat not found")
    try:
        return scipy.io.loadmat(str(path))
    except Exception as exc:  # scipy raises ValueError, TypeError, OSError, ... on corrupt files
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DataError(f"{path}: cannot read the MATLAB file ({msg})") from None


def _joint_names(mat: dict, path: Path) -> tuple[str, ...]:
    if "joint_names" not in mat:
        raise DataError(f"{path}: missing key 'joint_names'")
    try:
        names = tuple(str(np.asarray(n).reshape(-1)[0]) for n in np.asarray(mat["joint_names"]).reshape(-1))
    except (IndexError, TypeError, ValueError):
        raise DataError(f"{path}: 'joint_names' is not a cell array of strings") from None
    if len(names) != 36:
        raise DataError(f"{path}: 'joint_names' has {len(names)} names, expected 36")
    return names


def _joint_array(mat: dict, key: str, path: Path) -> np.ndarray:
    if key not in mat:
        raise DataError(f"{path}: missing key '{key}'")
    arr = np.asarray(mat[key])
    if arr.ndim != 4 or arr.shape[2:] != (36, 3) or not np.issubdtype(arr.dtype, np.number):
        raise DataError(f"{path}: '{key}' has shape {arr.shape}, expected (n_kinects, N, 36, 3) numbers")
    return arr.astype(np.float64)


def load_nyu(root: str | Path, split: str = "train", kinect: int = 1, max_frames: int | None = None) -> NYUSet:
    """Load the annotations of one NYU split and check that its depth images exist.

    Args:
        root: dataset folder holding ``train/`` and ``test/``.
        split: ``"train"`` or ``"test"``.
        kinect: Kinect index 1..n_kinects of the file (1 = front view, used by all benchmarks).
        max_frames: keep only the first ``max_frames`` frames.

    Returns:
        :class:`NYUSet` (depth images are read on access).

    Raises:
        DataError: missing root / split / files, a symlink loop or dangling link among them, corrupt or malformed
            ``joint_data.mat`` (no frames, joints at depth <= 0 such as all-zero joints), missing depth PNGs.
    """
    root = Path(root)
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    _check_link(root, "the NYU dataset folder")
    if not root.is_dir():
        raise DataError(f"{root}: NYU dataset folder not found")
    split_dir = root / split
    _check_link(split_dir, "the NYU split folder")
    if not split_dir.is_dir():
        raise DataError(f"{split_dir}: NYU split folder not found")
    mat_path = split_dir / "joint_data.mat"
    _check_link(mat_path, "joint_data.mat")
    mat = _load_mat(mat_path)
    names = _joint_names(mat, mat_path)
    xyz = _joint_array(mat, "joint_xyz", mat_path)
    uvd = _joint_array(mat, "joint_uvd", mat_path)
    if uvd.shape != xyz.shape:
        raise DataError(f"{mat_path}: 'joint_uvd' has shape {uvd.shape} but 'joint_xyz' has {xyz.shape}")
    if not 1 <= kinect <= xyz.shape[0]:
        raise DataError(f"{mat_path}: kinect {kinect} requested but the file has {xyz.shape[0]} Kinect(s)")
    if xyz.shape[1] == 0:
        raise DataError(f"{mat_path}: no frames ('joint_xyz' has shape {xyz.shape})")
    n = xyz.shape[1] if max_frames is None else min(int(max_frames), xyz.shape[1])
    xyz, uvd = xyz[kinect - 1, :n], uvd[kinect - 1, :n]
    if not (np.isfinite(xyz).all() and np.isfinite(uvd).all()):
        raise DataError(f"{mat_path}: 'joint_xyz' / 'joint_uvd' contain NaN or inf")
    behind = np.flatnonzero((xyz[..., 2] <= 0).any(axis=1))  # all-zero joints, or joints behind the camera
    if behind.size:
        raise DataError(
            f"{mat_path}: {behind.size} frame(s) of Kinect {kinect} have joints at depth <= 0 "
            f"(all-zero joints?), the first is frame {int(behind[0]) + 1}"
        )
    frames = np.arange(1, n + 1, dtype=np.int64)
    present = set(os.listdir(split_dir))
    for f in frames:
        p = depth_png_path(split_dir, kinect, int(f))
        if p.name not in present:
            raise DataError(f"{p}: depth image not found")
        _check_link(p, "the depth image")
    return NYUSet(split_dir, int(kinect), frames, nyu_xyz_to_camera(xyz), uvd, names)


def write_nyu_fixture(
    root: str | Path,
    depth_mm: np.ndarray,
    joints_xyz_m: np.ndarray,
    split: str = "train",
    kinect: int = 1,
) -> Path:
    """Write a small NYU-format split (for tests and examples) that :func:`load_nyu` reads back.

    ``joint_xyz`` is written in NYU's convention (mm, y up), ``joint_uvd`` is the projection with the NYU
    intrinsics, depth PNGs as ``G * 256 + B``. The file holds ``kinect`` Kinect slots; the slots of the
    other Kinects repeat the same annotations (depth PNGs are written for ``kinect`` only).

    Args:
        root: dataset folder (created); the split goes to ``<root>/<split>/``.
        depth_mm: ``(N, 480, 640)`` depth, millimetres (rounded to integers, ``0`` = no reading, max 65535).
        joints_xyz_m: ``(N, 36, 3)`` NYU points in the project's camera frame, metres (``z > 0``).
        split: ``"train"`` or ``"test"``.
        kinect: Kinect index of the depth PNGs (``>= 1``).

    Returns:
        the split folder.
    """
    import cv2
    import scipy.io

    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    depth = np.asarray(depth_mm, dtype=np.float64)
    joints = np.asarray(joints_xyz_m, dtype=np.float64)
    if depth.ndim != 3 or depth.shape[1:] != NYU_IMAGE_SHAPE:
        raise ValueError(f"depth_mm must have shape (N, 480, 640), got {depth.shape}")
    if joints.shape != (depth.shape[0], 36, 3):
        raise ValueError(f"joints_xyz_m must have shape ({depth.shape[0]}, 36, 3), got {joints.shape}")
    if not (joints[..., 2] > 0).all():
        raise ValueError("joints_xyz_m must lie in front of the camera (z > 0)")
    if int(kinect) != kinect or kinect < 1:
        raise ValueError(f"kinect must be an integer >= 1, got {kinect}")
    d16 = np.clip(np.rint(np.nan_to_num(depth)), 0, 65535).astype(np.uint16)
    split_dir = Path(root) / split
    split_dir.mkdir(parents=True, exist_ok=True)
    for i, d in enumerate(d16):
        bgr = np.stack([(d & 0xFF).astype(np.uint8), (d >> 8).astype(np.uint8), np.zeros_like(d, np.uint8)], -1)
        path = depth_png_path(split_dir, kinect, i + 1)
        if not cv2.imwrite(str(path), bgr):
            raise OSError(f"{path}: cannot write")
    xyz_nyu = camera_to_nyu_xyz(joints)
    uvw = joints @ nyu_intrinsics().T
    uvd = np.concatenate([uvw[..., :2] / uvw[..., 2:3], joints[..., 2:3] * 1000.0], axis=-1)
    names = np.empty((1, 36), dtype=object)
    names[0, :] = [np.array([n]) for n in NYU_JOINT_NAMES]
    scipy.io.savemat(
        str(split_dir / "joint_data.mat"),
        {
            "joint_names": names,
            "joint_xyz": np.repeat(xyz_nyu[None], kinect, axis=0),
            "joint_uvd": np.repeat(uvd[None], kinect, axis=0),
        },
    )
    return split_dir
