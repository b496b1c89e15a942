"""The user's own two-hand RGB data (``--data DIR``), annotated the way TZIONAS and RGB2HANDS are (5.6.1).

Folder format::

    DIR/
      <sequence>/                  one folder per sequence (any name; sequences are taken in sorted name order,
                                   sequence id = position in that order)
        frames/000000.png          RGB frames (8-bit PNG, RGB or grey; all frames of DIR the same size),
        frames/000001.png          named %06d.png by frame index; indices must be consecutive from 0
        ...
        annotations.json

``annotations.json``::

    {
      "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],       # intrinsics, pixels (integer pixel centres)
      "frames": [                                         # the annotated frames (e.g. every 5th)
        {
          "frame": 0,                                     # index of the PNG
          "left":  {"joints2d": [[u, v] | null] * 14,     # pixels; null = not annotated
                    "occluded": [true | false] * 14,      # annotator's occlusion flag
                    "joints3d": [[x, y, z] | null] * 14}, # optional: metres, camera frame
          "right": {...}                                  # or null: that hand not annotated in this frame
        }
      ]
    }

The 14 joints per hand are :data:`hands.papers.rgb2hands.frames.INTERIOR_14` in that order (indices into the
project's 21-keypoint order). As in RGB2HANDS, an occluded joint may still be annotated (its 2-D guess, flagged),
and a joint nobody could place is ``null``.

:func:`load_user_frames` returns a :class:`~hands.papers.rgb2hands.frames.TwoHandFrames` whose fields without
ground truth are filled so that nothing can mistake them for labels: ``seg`` 0, ``dense`` / ``intra`` / ``inter``
0 with ``label_mask`` all False (the flag: no per-pixel labels), ``depth`` 0 (no reading), ``keypoints2d`` /
``keypoints3d`` NaN except the annotated joints, ``occluded`` True except annotated joints not flagged occluded,
``heat_sigma``, ``betas``, ``pose``, ``global_orient``, ``transl``, ``palm`` NaN (``betas`` with 10 columns);
``annotated`` marks the frames listed in the JSON. :func:`is_user_frames` tests for such a set.
:func:`write_user_folder` writes frames in this format (the annotated frames' :data:`INTERIOR_14` keypoints).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from hands.errors import DataError
from hands.papers.rgb2hands.frames import INTERIOR_14, TwoHandFrames

__all__ = ["N_BETAS", "is_user_frames", "load_user_frames", "write_user_folder"]

N_BETAS = 10
_FRAME_RE = re.compile(r"^(\d{6})\.png$")
_SIDES = ("left", "right")


def _read_png(path: Path) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"), dtype=np.uint8)
    except (OSError, UnidentifiedImageError, ValueError) as exc:
        raise DataError(f"{path}: unreadable image ({type(exc).__name__})") from None


def _points(value: object, n_dim: int, where: str) -> np.ndarray:
    """``(14, n_dim)`` float64 from a JSON list of 14 points or nulls (NaN for null)."""
    if not isinstance(value, list) or len(value) != len(INTERIOR_14):
        got = f"{len(value)} entries" if isinstance(value, list) else type(value).__name__
        raise ValueError(f"{where}: expected a list of {len(INTERIOR_14)} points or nulls, got {got}")
    out = np.full((len(INTERIOR_14), n_dim), np.nan)
    for j, p in enumerate(value):
        if p is None:
            continue
        if (
            not isinstance(p, list)
            or len(p) != n_dim
            or not all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in p)
        ):
            raise ValueError(f"{where}[{j}]: expected null or {n_dim} finite numbers, got {json.dumps(p)}")
        out[j] = p
    return out


def _flags(value: object, where: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != len(INTERIOR_14) or not all(isinstance(x, bool) for x in value):
        raise ValueError(f"{where}: expected a list of {len(INTERIOR_14)} booleans")
    return np.asarray(value, dtype=bool)


def _intrinsics(value: object) -> np.ndarray:
    try:
        K = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError("K: expected a 3x3 list of numbers") from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"K: expected a 3x3 pinhole matrix with fx, fy > 0, got shape {K.shape}")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0:
        raise ValueError("K: the last row must be [0, 0, 1] and K[1][0] must be 0")
    return K


def _load_sequence(seq_dir: Path, seq_id: int) -> tuple[dict[str, np.ndarray], tuple[int, int]]:
    frame_dir = seq_dir / "frames"
    ann_path = seq_dir / "annotations.json"
    if not frame_dir.is_dir():
        raise DataError(f"{frame_dir}: missing frames folder")
    names = sorted(p.name for p in frame_dir.iterdir() if _FRAME_RE.match(p.name))
    if not names:
        raise DataError(f"{frame_dir}: no frames named %06d.png")
    indices = [int(_FRAME_RE.match(n).group(1)) for n in names]  # type: ignore[union-attr]
    if indices != list(range(len(indices))):
        raise DataError(f"{frame_dir}: frame indices must be consecutive from 000000.png")
    if not ann_path.is_file():
        raise DataError(f"{ann_path}: missing annotations file")
    try:
        ann = json.loads(ann_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{ann_path}: not valid JSON ({exc})".replace("\n", " ")) from None
    n = len(names)
    kp2 = np.full((n, 2, 21, 2), np.nan)
    kp3 = np.full((n, 2, 21, 3), np.nan)
    occ = np.ones((n, 2, 21), dtype=bool)
    annotated = np.zeros(n, dtype=bool)
    try:
        if not isinstance(ann, dict) or "K" not in ann or "frames" not in ann:
            raise ValueError("expected an object with keys 'K' and 'frames'")
        K = _intrinsics(ann["K"])
        if not isinstance(ann["frames"], list):
            raise ValueError("frames: expected a list")
        for a_i, entry in enumerate(ann["frames"]):
            where = f"frames[{a_i}]"
            if (
                not isinstance(entry, dict)
                or not isinstance(entry.get("frame"), int)
                or isinstance(entry.get("frame"), bool)
            ):
                raise ValueError(f"{where}: expected an object with an integer 'frame'")
            t = entry["frame"]
            if not 0 <= t < n:
                raise ValueError(f"{where}.frame: {t} is not one of the {n} frames")
            if annotated[t]:
                raise ValueError(f"{where}.frame: frame {t} is annotated twice")
            annotated[t] = True
            for h, side in enumerate(_SIDES):
                if side not in entry:
                    raise ValueError(f"{where}: missing '{side}' (null if that hand is not annotated)")
                hand = entry[side]
                if hand is None:  # the hand is not annotated in this frame (e.g. out of view)
                    continue
                if not isinstance(hand, dict):
                    raise ValueError(f"{where}.{side}: expected an object with 'joints2d' and 'occluded'")
                j2 = _points(hand.get("joints2d"), 2, f"{where}.{side}.joints2d")
                flags = _flags(hand.get("occluded"), f"{where}.{side}.occluded")
                kp2[t, h, list(INTERIOR_14)] = j2
                occ[t, h, list(INTERIOR_14)] = flags | np.isnan(j2[:, 0])
                if hand.get("joints3d") is not None:
                    kp3[t, h, list(INTERIOR_14)] = _points(hand["joints3d"], 3, f"{where}.{side}.joints3d")
    except ValueError as exc:
        raise DataError(f"{ann_path}: {exc}") from None
    rgb = []
    for name in names:
        img = _read_png(frame_dir / name)
        if rgb and img.shape != rgb[0].shape:
            raise DataError(f"{frame_dir / name}: size {img.shape[1]}x{img.shape[0]} differs from the first frame's")
        rgb.append(img)
    arrays = {
        "rgb": np.stack(rgb),
        "K": np.broadcast_to(K, (n, 3, 3)).copy(),
        "keypoints2d": kp2,
        "keypoints3d": kp3,
        "occluded": occ,
        "annotated": annotated,
        "sequence": np.full(n, seq_id, dtype=np.int64),
        "frame": np.arange(n, dtype=np.int64),
    }
    return arrays, rgb[0].shape[:2]


def load_user_frames(directory: str | Path) -> TwoHandFrames:
    """Read a ``--data`` folder (module docstring) into :class:`TwoHandFrames`.

    Raises:
        DataError (a :class:`hands.errors.HandsError`): a missing folder or file, invalid JSON, a wrong shape or
            value, an unreadable PNG, frames of different sizes; one line naming the file and the problem.
    """
    root = Path(directory)
    if not root.is_dir():
        raise DataError(f"{root}: data folder not found")
    seqs = sorted(p for p in root.iterdir() if p.is_dir())
    if not seqs:
        raise DataError(f"{root}: no sequence folders (expected DIR/<sequence>/frames/%06d.png)")
    parts, size = [], None
    for i, seq in enumerate(seqs):
        arrays, hw = _load_sequence(seq, i)
        if size is not None and hw != size:
            raise DataError(f"{seq}: frame size {hw[1]}x{hw[0]} differs from {seqs[0]}'s {size[1]}x{size[0]}")
        size = hw
        parts.append(arrays)
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    n = cat["rgb"].shape[0]
    h, w = size  # type: ignore[misc]
    nan = np.nan
    return TwoHandFrames(
        rgb=cat["rgb"],
        seg=np.zeros((n, h, w), np.uint8),
        dense=np.zeros((n, h, w, 3), np.float32),
        intra=np.zeros((n, h, w), np.float32),
        inter=np.zeros((n, h, w), np.float32),
        label_mask=np.zeros((n, h, w), bool),
        depth=np.zeros((n, h, w), np.float32),
        K=cat["K"],
        keypoints3d=cat["keypoints3d"],
        keypoints2d=cat["keypoints2d"],
        occluded=cat["occluded"],
        heat_sigma=np.full((n, 2), nan, np.float32),
        betas=np.full((n, 2, N_BETAS), nan),
        pose=np.full((n, 2, 45), nan),
        global_orient=np.full((n, 2, 3), nan),
        transl=np.full((n, 2, 3), nan),
        palm=np.full((n, 2), nan),
        sequence=cat["sequence"],
        frame=cat["frame"],
        annotated=cat["annotated"],
    )


def is_user_frames(frames: TwoHandFrames) -> bool:
    """True for a set read by :func:`load_user_frames` (no per-pixel labels, no parameters)."""
    return not bool(frames.label_mask.any()) and bool(np.isnan(frames.betas).all())


def _json_points(points: np.ndarray) -> list:
    return [None if not np.all(np.isfinite(p)) else [float(x) for x in p] for p in points]


def write_user_folder(frames: TwoHandFrames, directory: str | Path, with_3d: bool = True) -> list[Path]:
    """Write ``frames`` in the ``--data`` format: one folder ``seq%03d`` per sequence id.

    Every frame becomes a PNG; the ``annotated`` frames get the :data:`INTERIOR_14` keypoints of
    ``keypoints2d`` (and ``keypoints3d`` if ``with_3d``) with the ``occluded`` flags (NaN -> null). ``K`` is
    that of each sequence's first frame.

    Returns:
        the sequence folders written.
    """
    from PIL import Image

    root = Path(directory)
    out = []
    for idx in frames.sequences():
        seq_dir = root / f"seq{int(frames.sequence[idx[0]]):03d}"
        (seq_dir / "frames").mkdir(parents=True, exist_ok=True)
        entries = []
        for t, i in enumerate(idx):
            Image.fromarray(np.asarray(frames.rgb[i])).save(seq_dir / "frames" / f"{t:06d}.png")
            if not frames.annotated[i]:
                continue
            entry: dict[str, object] = {"frame": t}
            for h, side in enumerate(_SIDES):
                hand = {
                    "joints2d": _json_points(frames.keypoints2d[i, h, list(INTERIOR_14)]),
                    "occluded": [bool(x) for x in frames.occluded[i, h, list(INTERIOR_14)]],
                }
                if with_3d:
                    hand["joints3d"] = _json_points(frames.keypoints3d[i, h, list(INTERIOR_14)])
                entry[side] = hand
            entries.append(entry)
        ann = {"K": np.asarray(frames.K[idx[0]]).tolist(), "frames": entries}
        (seq_dir / "annotations.json").write_text(json.dumps(ann, indent=1), encoding="utf-8")
        out.append(seq_dir)
    return out
