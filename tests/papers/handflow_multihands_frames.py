"""Hand-made HandFlowFrames for the MultiHands tests (a pose the chapter-6 generator does not make: no occlusion).

Two-hand parameters in chapter 6's hand axis ``(right, left)`` (flipped to the model's ``(left, right)`` to pose),
seen by a square crop camera around both hands (the default scene camera's focal length scaled to the crop),
rendered with :func:`hands.render.two_hands.render_two_hands`; ``visible`` is the complement of chapter 5's
``occluded`` label (:func:`hands.papers.rgb2hands.synthetic.frame_labels`).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

from hands.models.camera import intrinsics, project
from hands.models.two_hands import TwoHandModel
from hands.papers.handflow.frames import HandFlowFrames


@lru_cache(maxsize=2)
def two_hand_model() -> TwoHandModel:
    return TwoHandModel(dtype=torch.float64)


def crop_K(vertices: np.ndarray, K: np.ndarray, image_px: int, margin: float = 0.15) -> np.ndarray:
    """Intrinsics of a square ``image_px`` crop around ``vertices (2, V, 3)`` seen by a camera of intrinsics ``K``."""
    uv = project(vertices.reshape(-1, 3), K)
    lo, hi = uv.min(0), uv.max(0)
    side = (1 + 2 * margin) * float((hi - lo).max())
    x0, y0 = 0.5 * (lo + hi) - 0.5 * side
    s = image_px / side
    return intrinsics(K[0, 0] * s, K[1, 1] * s, (K[0, 2] - x0) * s - 0.5, (K[1, 2] - y0) * s - 0.5)


def frames_from_params(
    betas: np.ndarray, global_orient: np.ndarray, pose: np.ndarray, transl: np.ndarray, image_px: int
) -> HandFlowFrames:
    """Render ``F`` two-hand poses given in chapter 6's hand axis (right, left): ``(F, 2, ...)`` arrays."""
    from hands.data.motion import default_camera
    from hands.papers.rgb2hands.synthetic import frame_labels
    from hands.render.two_hands import dense_features, render_two_hands

    model = two_hand_model()
    flip = lambda a: torch.as_tensor(np.ascontiguousarray(np.asarray(a)[:, ::-1]), dtype=torch.float64)  # noqa: E731
    with torch.no_grad():
        out = model(betas=flip(betas), pose=flip(pose), global_orient=flip(global_orient), transl=flip(transl))
    verts, kps = out.vertices.numpy(), out.keypoints.numpy()  # (F, 2, ...) left, right
    faces = (model.left.faces.numpy(), model.right.faces.numpy())
    feats = dense_features(model.right)
    f = len(verts)
    cols = {k: [] for k in ("K", "depth", "seg", "visible", "j2d")}
    for t in range(f):
        K = crop_K(verts[t], default_camera().K, image_px)
        maps = render_two_hands(verts[t], faces, K, image_px, image_px, feats, kps[t, :, 0])
        lab = frame_labels(maps, verts[t], kps[t], K)
        seg = np.select([maps.seg == 2, maps.seg == 1], [1, 2], 0).astype(np.uint8)  # -> 1 right, 2 left
        cols["K"].append(K)
        cols["depth"].append(maps.depth)
        cols["seg"].append(seg)
        cols["visible"].append(~lab["occluded"][::-1])
        cols["j2d"].append(project(kps[t, ::-1], K))
    depth = np.stack(cols["depth"]).astype(np.float32)
    seg = np.stack(cols["seg"])
    shade = np.clip(255 * (1.2 - 2.0 * (depth - depth[depth > 0].min(initial=0))), 0, 255) * (depth > 0)
    rgb = np.stack([shade * (seg == 1), shade * 0.8, shade * (seg == 2)], axis=-1).astype(np.uint8)
    return HandFlowFrames(
        rgb=rgb,
        K=np.stack(cols["K"]).astype(np.float32),
        world_from_camera=np.tile(np.eye(4, dtype=np.float32), (f, 1, 1)),
        betas=np.asarray(betas, dtype=np.float32),
        global_orient=np.asarray(global_orient, dtype=np.float32),
        pose=np.asarray(pose, dtype=np.float32),
        transl=np.asarray(transl, dtype=np.float32),
        joints3d=kps[:, ::-1].astype(np.float32),
        joints2d=np.stack(cols["j2d"]).astype(np.float32),
        visible=np.stack(cols["visible"]),
        valid=np.ones((f, 2, 21), dtype=bool),
        depth=depth,
        seg=seg,
        frame=np.arange(f, dtype=np.int64),
        view=np.zeros(f, dtype=np.int64),
        sequence=np.zeros(f, dtype=np.int64),
        meta={"source": "tests/papers/handflow_multihands_frames.py"},
    )


# Right hand "palm to the camera, fingers up" (hands.data.motion's _R0), the left one mirrored.
_R0 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def open_hands_frames(image_px: int = 32) -> HandFlowFrames:
    """Both hands flat, palms to the camera, 20 cm apart: every joint visible (no occlusion)."""
    from hands.models.rotations import matrix_to_axis_angle

    m = np.diag([-1.0, 1.0, 1.0])
    orient = matrix_to_axis_angle(torch.as_tensor(np.stack([_R0, m @ _R0 @ m]))).numpy()
    model = two_hand_model()
    transl = np.zeros((2, 3))
    for h, hand in enumerate((model.right, model.left)):
        with torch.no_grad():
            kp = hand(global_orient=torch.as_tensor(orient[h : h + 1])).keypoints[0, 9].numpy()
        transl[h] = np.array([-0.1 if h == 0 else 0.1, 0.0, 0.5]) - kp
    return frames_from_params(np.zeros((1, 2, 10)), orient[None], np.zeros((1, 2, 45)), transl[None], image_px=image_px)
