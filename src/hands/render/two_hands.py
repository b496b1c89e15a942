"""Ground-truth image maps of two posed hands (thesis 5.4.1, Fig. 5.4): segmentation, dense matching, depths.

One render of the two meshes together (so each hand occludes the other) gives, per pixel:

* ``seg``: :data:`SEG_BG` = 0, :data:`SEG_LEFT` = 1, :data:`SEG_RIGHT` = 2 (hands in
  :data:`hands.models.two_hands.SIDES` order, class = side index + 1);
* ``dense``: the dense matching features ``eta(x)`` (:func:`dense_features`, ``k = 3``, the same for both hands:
  the segmentation tells them apart, Eq. 5.14) interpolated at the visible surface point;
* ``rel_depth_m``: camera-frame ``z`` of the visible surface point minus ``z`` of the root (wrist) of the hand it
  belongs to, metres (Eq. 5.7 before the division by the palm length);
* ``inter_m``: on each hand's pixels, ``z`` of that hand's root minus ``z`` of the other hand's root, metres
  (5.4.1 "Inter-Hand Distance", before the division by the palm length);
* ``depth``: camera-frame ``z``, metres, 0 on background (the depth image of the depth baselines);
* ``vertex_visible``: ``(2, V)`` which vertices are seen (their projection falls on a pixel of their own hand whose
  depth is within ``tol_m`` of theirs).

All positions are metres in the OpenCV camera frame; pixel centres at integer coordinates
(:mod:`hands.models.camera`).

Example:
    >>> import torch
    >>> from hands.models.two_hands import TwoHandModel
    >>> from hands.models.camera import PinholeCamera
    >>> model = TwoHandModel(dtype=torch.float64)
    >>> t = torch.tensor([[[0.06, 0.0, 0.45], [-0.06, 0.0, 0.5]]], dtype=torch.float64)
    >>> out = model(transl=t)
    >>> cam = PinholeCamera(120.0, 120.0, 63.5, 63.5, 128, 128)
    >>> maps = render_two_hands(out.vertices[0].numpy(), (model.left.faces.numpy(), model.right.faces.numpy()),
    ...                         cam.K, 128, 128, dense_features(model.right), out.keypoints[0, :, 0].numpy())
    >>> sorted(int(c) for c in np.unique(maps.seg))
    [0, 1, 2]
    >>> bool(abs(maps.inter_m[maps.seg == 1].mean() - (0.45 - 0.5)) < 0.02)  # left root 5 cm closer
    True
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "SEG_BG",
    "SEG_LEFT",
    "SEG_RIGHT",
    "TwoHandMaps",
    "dense_features",
    "render_two_hands",
    "vertex_visibility",
]

SEG_BG, SEG_LEFT, SEG_RIGHT = 0, 1, 2


def dense_features(model: Any) -> np.ndarray:
    """The dense matching encoding ``eta`` of a MANO-format hand, scaled into ``[0, 1]``: ``(V, 3)`` float64.

    The built-in hand ships an embedding that approximately preserves geodesic distances (classical MDS of
    geodesic distances on the template, :func:`hands.models.builtin.extras.dense_encoding`; the thesis uses
    Bronstein et al.'s embedding as Mueller et al. 2019 did). A model file without one (real MANO) gets the same
    MDS computed from its template. The embedding is shifted to a minimum of 0 per axis and divided by its
    largest extent (one scale for all axes, so distances stay proportional to geodesic ones): features lie in
    ``[0, 1]``, the longest axis spans it fully, and ``t_c`` (A.5) is measured in these units.

    Args:
        model: a :class:`hands.models.hand_model.HandModel` (either side: the encoding is defined on the shared
            vertex indexing, so the left hand uses the right hand's features).
    """
    data = model.data
    emb = getattr(data, "dense_embedding", None)
    if emb is None:
        from hands.models.builtin.extras import classical_mds, geodesic_distances

        emb = classical_mds(geodesic_distances(np.asarray(data.v_template, dtype=np.float64), np.asarray(data.f)))
    emb = np.asarray(emb, dtype=np.float64)
    emb = emb - emb.min(axis=0)
    return emb / max(float(emb.max()), 1e-12)


@dataclass
class TwoHandMaps:
    """Per-pixel maps of one frame (module docstring); ``H x W`` images.

    Attributes:
        seg: ``(H, W)`` uint8 in {0 background, 1 left, 2 right}.
        dense: ``(H, W, 3)`` float64 dense matching features, 0 on background.
        rel_depth_m: ``(H, W)`` float64, metres, 0 on background.
        inter_m: ``(H, W)`` float64, metres, 0 on background.
        depth: ``(H, W)`` float64, metres, 0 on background.
        face_id: ``(H, W)`` int64 face of the visible hand (into that hand's faces), -1 on background.
        bary: ``(H, W, 3)`` float64 barycentric coordinates of the visible point.
        vertex_visible: ``(2, V)`` bool.
    """

    seg: np.ndarray
    dense: np.ndarray
    rel_depth_m: np.ndarray
    inter_m: np.ndarray
    depth: np.ndarray
    face_id: np.ndarray
    bary: np.ndarray
    vertex_visible: np.ndarray


def vertex_visibility(
    vertices: np.ndarray, hand: np.ndarray, depth: np.ndarray, K: np.ndarray, tol_m: float = 0.004
) -> np.ndarray:
    """Which vertices are seen: ``(2, V)`` bool.

    A vertex of hand ``h`` is visible when it projects inside the image onto the nearest pixel centre whose label is
    ``h`` and whose rendered depth is no more than ``tol_m`` in front of it.

    Args:
        vertices: ``(2, V, 3)`` metres, camera frame.
        hand: ``(H, W)`` int, ``-1`` background, else the hand index (0 left, 1 right).
        depth: ``(H, W)`` metres, rendered depth (0 on background).
        K: ``(3, 3)`` intrinsics, pixels.
        tol_m: depth tolerance, metres.
    """
    h, w = hand.shape
    z = vertices[..., 2]
    u = K[0, 0] * vertices[..., 0] / z + K[0, 1] * vertices[..., 1] / z + K[0, 2]
    v = K[1, 1] * vertices[..., 1] / z + K[1, 2]
    c = np.rint(u).astype(np.int64)
    r = np.rint(v).astype(np.int64)
    inside = (c >= 0) & (c < w) & (r >= 0) & (r < h) & (z > 0)
    cc, rr = np.clip(c, 0, w - 1), np.clip(r, 0, h - 1)
    side = np.arange(vertices.shape[0])[:, None]
    return inside & (hand[rr, cc] == side) & (depth[rr, cc] >= z - tol_m)


def render_two_hands(
    vertices: np.ndarray,
    faces: tuple[np.ndarray, np.ndarray],
    K: np.ndarray,
    width: int,
    height: int,
    features: np.ndarray,
    roots: np.ndarray,
    backend: str = "auto",
    tol_m: float = 0.004,
) -> TwoHandMaps:
    """Render the ground-truth maps of one frame (module docstring).

    Args:
        vertices: ``(2, V, 3)`` metres, camera frame, left then right.
        faces: ``(faces_left (F, 3), faces_right (F, 3))`` int (the left one with the mirrored winding).
        K: ``(3, 3)`` pinhole intrinsics, pixels.
        width, height: image size in pixels.
        features: ``(V, 3)`` dense matching features (:func:`dense_features`), or ``(2, V, C)`` per hand.
        roots: ``(2, 3)`` metres, the root (wrist) of each hand.
        backend: :func:`hands.render.raycast.render_buffers` backend.
        tol_m: depth tolerance of :func:`vertex_visibility`, metres.

    Returns:
        :class:`TwoHandMaps`.
    """
    from hands.render.attributes import interpolate
    from hands.render.raycast import render_buffers

    vertices = np.asarray(vertices, dtype=np.float64)
    roots = np.asarray(roots, dtype=np.float64)
    if vertices.ndim != 3 or vertices.shape[0] != 2 or vertices.shape[2] != 3:
        raise ValueError(f"render_two_hands: vertices must be (2, V, 3), got {vertices.shape}")
    if roots.shape != (2, 3):
        raise ValueError(f"render_two_hands: roots must be (2, 3), got {roots.shape}")
    feats = np.asarray(features, dtype=np.float64)
    if feats.ndim == 2:
        feats = np.stack([feats, feats])
    meshes = [(vertices[h], np.asarray(faces[h], dtype=np.int64)) for h in range(2)]
    buf = render_buffers(meshes, np.asarray(K, dtype=np.float64), int(width), int(height), backend=backend)
    hand = buf.mesh_id
    fg = hand >= 0
    dense = interpolate(buf, [feats[0], feats[1]])
    root_z = np.where(fg, roots[np.clip(hand, 0, 1), 2], 0.0)
    other_z = np.where(fg, roots[1 - np.clip(hand, 0, 1), 2], 0.0)
    rel = np.where(fg, buf.depth - root_z, 0.0)
    inter = np.where(fg, root_z - other_z, 0.0)
    return TwoHandMaps(
        seg=(hand + 1).astype(np.uint8),
        dense=dense,
        rel_depth_m=rel,
        inter_m=inter,
        depth=buf.depth,
        face_id=buf.face_id,
        bary=buf.bary,
        vertex_visible=vertex_visibility(vertices, hand, buf.depth, np.asarray(K, dtype=np.float64), tol_m),
    )
