"""``hands track``: two-hand tracking of a video or an image folder with a trained network + the LM fitter.

Reading (OpenCV): a video file (anything ``cv2.VideoCapture`` opens) or a folder of images (``.png``, ``.jpg``,
``.jpeg``, ``.bmp``, sorted by name). Each frame is centre-cropped to a square and resized to the network's image
size ``px`` (the frames it was trained on); the intrinsics are the training camera's scaled to ``px``
(:func:`hands.data.motion.default_camera`), or ``fx`` given in pixels of the square crop at full resolution.
Then every frame goes through the network (batched) and the fitter (frame by frame, each frame starting from
the previous one, the temporal term on), as in :func:`hands.papers.rgb2hands.fitter.track_batch`.

Outputs in ``out_dir``:

* ``params.json`` / ``params.npz``: per frame and hand (``left``, ``right``) the shape ``betas (10,)``, the
  articulation ``pose (45,)`` axis-angle, ``global_orient (3,)``, ``transl (3,)`` metres (camera frame of the
  square crop at network resolution, up to the global scale the palm-length prior fixes), ``keypoints3d (21, 3)``
  metres and ``keypoints2d (21, 2)`` pixels of the ORIGINAL frame; plus the intrinsics and the crop;
* ``meshes/%06d.ply``: both hands of every frame in one mesh (vertex colours: left blue, right red);
* ``overlay.mp4``: the input frames with the fitted hands drawn over them (left blue, right red).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hands.errors import HandsError

__all__ = ["IMAGE_SUFFIXES", "Crop", "read_frames", "square_crop", "track_frames", "write_outputs"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
PER_HAND = ("betas", "pose", "global_orient", "transl", "keypoints3d", "keypoints2d")
HAND_COLOURS = np.array([[40, 110, 255], [255, 60, 40]], dtype=np.uint8)  # left blue, right red (RGB)


def read_frames(source: str | Path, max_frames: int | None = None) -> tuple[np.ndarray, float]:
    """Frames of a video file or an image folder: ``(T, H, W, 3)`` uint8 RGB and the frame rate (folder: 30).

    Raises:
        HandsError: a missing path, an unreadable video or image, an empty folder, frames of different sizes.
    """
    import cv2

    path = Path(source)
    if not path.exists():
        raise HandsError(f"{path}: no such video or folder")
    frames: list[np.ndarray] = []
    fps = 30.0
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise HandsError(f"{path}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
        for f in files[:max_frames]:
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if img is None:
                raise HandsError(f"{f}: not a readable image")
            frames.append(img[..., ::-1])
    else:
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise HandsError(f"{path}: not a readable video")
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 30.0) or 30.0
        while max_frames is None or len(frames) < max_frames:
            ok, img = cap.read()
            if not ok:
                break
            frames.append(img[..., ::-1])
        cap.release()
        if not frames:
            raise HandsError(f"{path}: not a readable video (no frame could be decoded)")
    shapes = {f.shape for f in frames}
    if len(shapes) > 1:
        raise HandsError(f"{path}: frames of different sizes {sorted(shapes)[:3]}")
    return np.ascontiguousarray(np.stack(frames)), fps


@dataclass(frozen=True)
class Crop:
    """The centred square crop of an ``H x W`` frame resized to ``px``: original pixel = ``offset + scale * p``.

    ``offset`` is ``(x0, y0)`` of the crop's first pixel centre in the original frame, ``scale`` original pixels
    per network pixel (pixel centres at integer coordinates on both sides).
    """

    offset: tuple[float, float]
    scale: float
    px: int

    def to_original(self, uv: np.ndarray) -> np.ndarray:
        """``(..., 2)`` network pixels -> original-frame pixels."""
        return np.asarray(self.offset) + self.scale * (np.asarray(uv) + 0.5) - 0.5


def square_crop(frames: np.ndarray, px: int) -> tuple[np.ndarray, Crop]:
    """Centre-crop ``(T, H, W, 3)`` frames to a square and area-resize them to ``px x px``."""
    import cv2

    t, h, w, _ = frames.shape
    side = min(h, w)
    y0, x0 = (h - side) // 2, (w - side) // 2
    out = np.stack(
        [cv2.resize(f[y0 : y0 + side, x0 : x0 + side], (px, px), interpolation=cv2.INTER_AREA) for f in frames]
    )
    return out, Crop(offset=(float(x0), float(y0)), scale=side / px, px=px)


def track_frames(
    frames: np.ndarray,
    predictor: Any,
    fit_config: Any,
    model: Any,
    K: np.ndarray,
    batch_size: int = 8,
    progress: Callable[[str, int, int], None] | None = None,
) -> tuple[Any, Any]:
    """Network + fitter over one sequence of ``px x px`` frames in time order.

    Args:
        frames: ``(T, px, px, 3)`` uint8.
        predictor: a :class:`hands.papers.rgb2hands.module.Predictor`.
        fit_config: :class:`hands.papers.rgb2hands.fitter.FitterConfig`.
        model: :class:`hands.models.two_hands.TwoHandModel`.
        K: ``(3, 3)`` intrinsics of the ``px`` frames.
        batch_size: network batch.
        progress: called as ``progress(stage, done, total)``.

    Returns:
        ``(net_out, fit_result)``.
    """
    from hands.papers.rgb2hands.fitter import track_frames_online
    from hands.papers.rgb2hands.module import NetOutput

    parts = []
    for start in range(0, len(frames), batch_size):
        parts.append(predictor(frames[start : start + batch_size]))
        if progress:
            progress("network", min(start + batch_size, len(frames)), len(frames))
    net_out = NetOutput.concatenate(parts)
    fit = track_frames_online(
        net_out,
        np.asarray(K, dtype=np.float64),
        fit_config,
        model,
        progress=(lambda done, total: progress("fit", done, total)) if progress else None,
    )
    return net_out, fit


def write_outputs(
    out_dir: str | Path,
    original: np.ndarray,
    crop: Crop,
    K: np.ndarray,
    fit: Any,
    model: Any,
    fps: float,
    progress: Callable[[str, int, int], None] | None = None,
) -> dict[str, Path]:
    """Write ``params.json``, ``params.npz``, ``meshes/%06d.ply`` and ``overlay.mp4`` (module docstring)."""
    import cv2
    import torch
    import trimesh

    from hands.papers.rgb2hands.pictures import overlay_hands

    out = Path(out_dir)
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    dt = model.right.v_template.dtype
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=dt)  # noqa: E731
    with torch.no_grad():
        posed = model(betas=t(fit.betas), pose=t(fit.pose), global_orient=t(fit.global_orient), transl=t(fit.transl))
    vertices = posed.vertices.double().numpy()
    faces = (model.left.faces.numpy(), model.right.faces.numpy())
    kp2_orig = crop.to_original(np.asarray(fit.keypoints2d))
    n = len(original)
    arrays = {
        "betas": np.asarray(fit.betas),
        "pose": np.asarray(fit.pose),
        "global_orient": np.asarray(fit.global_orient),
        "transl": np.asarray(fit.transl),
        "keypoints3d": np.asarray(fit.keypoints3d),
        "keypoints2d": kp2_orig,
        "K": np.asarray(K),
        "crop_offset": np.asarray(crop.offset),
        "crop_scale": np.asarray(crop.scale),
    }
    np.savez(out / "params.npz", **arrays)
    sides = ("left", "right")
    per_frame = [
        {
            "frame": i,
            **{side: {k: arrays[k][i, h].tolist() for k in PER_HAND} for h, side in enumerate(sides)},
        }
        for i in range(n)
    ]
    meta = {
        "units": "metres (camera frame of the network-size square crop), pixels of the original frame",
        "K_network": np.asarray(K).tolist(),
        "crop": {"offset_xy": list(crop.offset), "scale": crop.scale, "px": crop.px},
        "frames": per_frame,
    }
    (out / "params.json").write_text(json.dumps(meta))
    colours = np.concatenate([np.repeat(HAND_COLOURS[h][None], vertices.shape[2], 0) for h in (0, 1)])
    nv = vertices.shape[2]
    all_faces = np.concatenate([faces[0], faces[1] + nv])
    h, w = original.shape[1:3]
    # intrinsics of the original frame: network pixels -> original pixels is an affine map
    s, (x0, y0) = crop.scale, crop.offset
    k_orig = np.array(K, dtype=np.float64).copy()
    k_orig[:2] *= s
    k_orig[0, 2] += x0 + 0.5 * s - 0.5
    k_orig[1, 2] += y0 + 0.5 * s - 0.5
    writer = cv2.VideoWriter(str(out / "overlay.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    if not writer.isOpened():
        raise HandsError(f"{out / 'overlay.mp4'}: cannot write a video here")
    try:
        for i in range(n):
            mesh = trimesh.Trimesh(np.concatenate(vertices[i]), all_faces, vertex_colors=colours, process=False)
            mesh.export(out / "meshes" / f"{i:06d}.ply")
            img = overlay_hands(original[i], vertices[i], faces, k_orig)
            writer.write((255.0 * img[..., ::-1]).round().astype(np.uint8))
            if progress:
                progress("write", i + 1, n)
    finally:
        writer.release()
    return {
        "json": out / "params.json",
        "npz": out / "params.npz",
        "meshes": out / "meshes",
        "video": out / "overlay.mp4",
    }
