"""Synthetic InterHand-like data: two interacting hands seen by a calibrated multi-camera rig (thesis 6.4 stand-in).

InterHand2.6M records two interacting hands with up to ~140 calibrated cameras and ships square crops around the
hands. This generator makes data with the same structure and exact ground truth, filling every field of
:class:`hands.papers.handflow.frames.HandFlowFrames`:

* **Motion.** Each sequence is a :func:`hands.data.motion.generate_motion` two-hand motion (smooth, interacting,
  interpenetration-free). A fraction ``rgb2hands_fraction`` of the sequences (deterministically: sequence ``i`` is
  ``"tzionas"`` when ``floor((i + 1)(1 - f)) > floor(i (1 - f))``, else ``"rgb2hands"``) uses the strong-interaction
  regime (one hand in front of the other, crossed, touching), the others the side-by-side ``"tzionas"`` regime.
  The motion's camera frame is the sequence's **world frame** (the person faces its ``-z`` direction). The
  motion starts at rest on its first keyframe (held up to 1 s), so its first :data:`WARMUP_FRAMES` frames are
  dropped, and every ``frame_stride``-th frame after them is kept.
* **Rig.** Per sequence, ``n_views`` cameras look at the mean midpoint ``m`` of the two hand centres (middle MCPs).
  Their directions from ``m`` are uniform on the sphere cap of half-angle ``cap_deg`` about ``-z`` (in front of the
  person), their distances uniform in ``distance_m``; each looks at ``m`` with the world's ``+y`` as "down" and a
  uniform roll within ``roll_deg``. ``world_from_camera`` is that pose (OpenCV camera: x right, y down, z forward).
* **Crops.** Each frame x view is rendered directly as a square ``image_px`` crop centred on the tight box of the
  projected vertices of both hands, its side ``(1 + 2 crop_margin)`` times the box's longer side (a crop of a
  pinhole image is a pinhole camera: ``K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]`` with the principal point where
  the optical axis meets the crop, generally not its centre).
* **Appearance** (chapter 5's, imported from :mod:`hands.papers.rgb2hands.synthetic`): per sequence one subject's
  procedural skin (:func:`~hands.papers.rgb2hands.synthetic.skin_albedo`), one directional light fixed in the
  world (turned into each camera's frame) with Lambert shading (:func:`~hands.papers.rgb2hands.synthetic.shade_hands`);
  per (sequence, view) a static procedural background; forearm capsules (labelled background) and the camera
  stage (blur, cast, noise) of the chosen :data:`~hands.papers.rgb2hands.synthetic.LOOKS` preset ``look``.
* **Labels.** ``joints3d`` the 21 keypoints of each hand in the view's camera frame; ``joints2d`` their projection
  with ``K``; MANO parameters moved into the camera frame (:func:`params_to_camera`: ``pose``/``betas`` unchanged,
  ``R_orient' = R R_orient``, ``transl' = R (transl + J0) + t - J0`` with ``J0`` the hand's rest wrist, because the
  root rotation pivots about ``J0``) so that posing ``TwoHandModel`` with them (hand axis flipped) gives
  ``joints3d``; ``depth`` (noise-free rendered z, metres, 0 = background) and ``seg`` (1 right, 2 left) from the
  same render; ``valid`` all True; ``visible`` from :func:`joint_visibility`.

Hand axis: every array of the output is ``(right, left)`` (:data:`hands.papers.handflow.frames.HANDS`); the motion,
the hand model and the renderer use ``SIDES = (left, right)``: flipped with ``[:, ::-1]`` where they meet.

Indices: crops are ordered sequence, frame, view. ``frame`` counts the two-hand frames of a split from 0 (all views of
one frame share it), ``view`` is the camera index ``0..n_views-1``, ``sequence`` is ``0..n_train_sequences-1`` in
``"train"`` and :data:`TEST_FIRST_SEQUENCE` ``+ i`` in ``"test"`` (disjoint).

Seeds: the training split depends on the run's ``seed`` (motion of sequence ``i``: ``seed * 100003 + i``; appearance
and rig: ``default_rng([seed, 1, i])``), the test split only on the data seed ``config["seed"]`` (data seed
:data:`TEST_DATA_SEED` ``+ seed``), so every run seed is evaluated on the same test set.

Config (:data:`DATA_DEFAULTS`; values of the tiny profile):

=====================  ==============  =========================================================================
key                    default         meaning
=====================  ==============  =========================================================================
image_px               32              crop side, pixels (a multiple of 16, >= 32)
n_train_sequences      2               sequences of the training split
n_test_sequences       1               sequences of the test split
frames_per_sequence    2               frames per sequence (>= 2)
n_views                8               cameras per frame (>= 1; InterHand-like: 8-16)
frame_stride           6               keep every k-th frame of the 30 fps motion (5 fps, as InterHand's release)
rgb2hands_fraction     0.75            fraction of sequences in the strong-interaction regime
cap_deg                60.0            half-angle of the cap of camera directions about the person's front, deg
distance_m             [0.4, 0.9]      range of the camera distances to the hands' midpoint, metres
roll_deg               15.0            largest camera roll about its optical axis, degrees
crop_margin            0.15            crop margin on each side, fraction of the two-hand box's longer side
look                   "synthetic"     appearance preset of chapter 5 (:data:`~hands.papers.rgb2hands.synthetic.LOOKS`)
seed                   0               data seed of the test split
=====================  ==============  =========================================================================

Visibility (:func:`joint_visibility`): a joint is visible when its nearest pixel centre lies in the crop, that pixel
does NOT show the *other* hand in front of the joint (rendered depth < joint depth), and the pixel or one of its
8 neighbours shows the joint's *own* hand no more than ``near_j + tol_m`` in front of it (``near_j`` = the joint's
distance to its own hand's nearest vertex: joints sit inside the fingers, so the skin over a visible joint is about
``near_j`` in front of it; ``tol_m`` = 1 cm). The 3x3 neighbourhood keeps joints at the silhouette (fingertips
are surface points) and in fingers thinner than a pixel of a 32-px crop visible.

Measured (``benchmarks/bench_handflow_data.py``, CPU seconds of one thread on the shared, loaded 2-core machine):
hand model + assets 1.2 s once per process; tiny (1 sequence x 2 frames x 2 views, 32 px) 0.6-1.8 s, almost all of
it the motion (its repair passes; seed 0 needs a second attempt); 8 sequences x 8 frames x 8 views at 64 px 7.2 s
(motions 4.8 s, 4.7 ms per crop besides, 2.6x a bare ``render_two_hands``); a cached split reads in ~5 ms.
Visible joints 82 %, hand pixels 21 % of the crop on that set.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import numpy as np

from hands.papers.handflow.frames import HandFlowFrames

__all__ = [
    "DATA_DEFAULTS",
    "GENERATOR_VERSION",
    "TEST_DATA_SEED",
    "TEST_FIRST_SEQUENCE",
    "check_config",
    "frames_from_arrays",
    "frames_to_arrays",
    "generate_split",
    "joint_visibility",
    "look_at",
    "nearest_vertex_distance",
    "make_frames",
    "params_to_camera",
    "pose_two_hands",
    "rest_wrists",
]

GENERATOR_VERSION = "handflow-synthetic-1"
TEST_DATA_SEED = 6_000_001
TEST_FIRST_SEQUENCE = 10_000
VISIBILITY_TOL_M = 0.01
WARMUP_FRAMES = 30  # motion frames dropped at the start: the motion rests on its first keyframe for up to 1 s

DATA_DEFAULTS: dict[str, Any] = {
    "image_px": 32,
    "n_train_sequences": 2,
    "n_test_sequences": 1,
    "frames_per_sequence": 2,
    "n_views": 8,
    "frame_stride": 6,
    "rgb2hands_fraction": 0.75,
    "cap_deg": 60.0,
    "distance_m": [0.4, 0.9],
    "roll_deg": 15.0,
    "crop_margin": 0.15,
    "look": "synthetic",
    "seed": 0,
}


# ------------------------------------------------------------------------------------------ config
def check_config(config: dict) -> dict[str, Any]:
    """The data config with defaults filled in (:data:`DATA_DEFAULTS`); unknown keys are ignored.

    Raises:
        HandsError: a value of the wrong type or out of range (one line naming ``data.<key>``).
    """
    from hands.errors import HandsError
    from hands.papers.rgb2hands.synthetic import LOOKS

    c = {**DATA_DEFAULTS, **{k: v for k, v in dict(config).items() if k in DATA_DEFAULTS}}

    def integer(k: str, lo: int) -> int:
        v = c[k]
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
            raise HandsError(f"data.{k}: expected an integer >= {lo}, got {v!r}")
        return int(v)

    def number(k: str, lo: float, hi: float) -> float:
        v = c[k]
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating) or not lo <= v <= hi:
            raise HandsError(f"data.{k}: expected a number in [{lo}, {hi}], got {v!r}")
        return float(v)

    out: dict[str, Any] = {
        "image_px": integer("image_px", 32),
        "n_train_sequences": integer("n_train_sequences", 1),
        "n_test_sequences": integer("n_test_sequences", 1),
        "frames_per_sequence": integer("frames_per_sequence", 2),
        "n_views": integer("n_views", 1),
        "frame_stride": integer("frame_stride", 1),
        "rgb2hands_fraction": number("rgb2hands_fraction", 0.0, 1.0),
        "cap_deg": number("cap_deg", 0.0, 89.0),
        "roll_deg": number("roll_deg", 0.0, 180.0),
        "crop_margin": number("crop_margin", 0.0, 2.0),
        "seed": integer("seed", 0),
    }
    if out["image_px"] % 16:
        raise HandsError(f"data.image_px: expected a multiple of 16, >= 32, got {out['image_px']}")
    d = c["distance_m"]
    ok = isinstance(d, list | tuple) and len(d) == 2 and all(isinstance(x, int | float) for x in d)
    if not ok or not 0.1 <= float(d[0]) <= float(d[1]) <= 10.0:
        raise HandsError(f"data.distance_m: expected [low, high] metres with 0.1 <= low <= high <= 10, got {d!r}")
    out["distance_m"] = [float(d[0]), float(d[1])]
    if c["look"] not in LOOKS:
        raise HandsError(f"data.look: expected one of {sorted(LOOKS)}, got {c['look']!r}")
    out["look"] = str(c["look"])
    return out


# ------------------------------------------------------------------------------------------ geometry
def look_at(position: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """``(4, 4)`` world-from-camera pose of an OpenCV camera at ``position`` looking at ``target``.

    The camera's z axis points at the target, its y axis ("down") is the world's ``+y`` made orthogonal to z, then
    both x and y are turned by ``roll`` radians about z. Raises ValueError if the view direction is parallel to y.
    """
    z = np.asarray(target, np.float64) - np.asarray(position, np.float64)
    z /= np.linalg.norm(z)
    y = np.array([0.0, 1.0, 0.0]) - z[1] * z
    if np.linalg.norm(y) < 1e-6:
        raise ValueError("look_at: the view direction is parallel to the world's y axis")
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    c, s = math.cos(roll), math.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    out = np.eye(4)
    out[:3, 0], out[:3, 1], out[:3, 2], out[:3, 3] = x, y, z, position
    return out


def rest_wrists(model: Any, betas: np.ndarray) -> np.ndarray:
    """Rest-pose wrist ``J0`` of each hand: ``betas (N, 2, K)`` in (right, left) order -> ``(N, 2, 3)`` float64 m.

    Args:
        model: a :class:`hands.models.two_hands.TwoHandModel` (its ``.right`` / ``.left`` hands are used).
        betas: shape coefficients, hand axis (right, left).
    """
    import torch

    b = torch.as_tensor(np.array(betas, np.float64))
    out = np.empty(b.shape[:2] + (3,))
    with torch.no_grad():
        for h, hand in enumerate((model.right, model.left)):
            bh = b[:, h].to(hand.v_template.dtype)
            out[:, h] = hand(betas=bh).rest_joints[:, 0].double().numpy()
    return out


def params_to_camera(
    R: np.ndarray, t: np.ndarray, global_orient: np.ndarray, transl: np.ndarray, wrist: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """MANO root parameters after the rigid change of frame ``p' = R p + t``.

    The hand model poses ``v = R_o (v_rest - J0) + J0 + transl`` (+ articulation), so the same hand in the new
    frame has ``R_o' = R R_o`` and ``transl' = R (transl + J0) + t - J0``; ``pose`` and ``betas`` are unchanged.

    Args:
        R: ``(..., 3, 3)`` rotation; t: ``(..., 3)`` translation, metres.
        global_orient: ``(..., 3)`` axis-angle radians; transl: ``(..., 3)`` metres; wrist: ``(..., 3)`` ``J0``.

    Returns:
        ``global_orient' (..., 3)``, ``transl' (..., 3)`` float64.
    """
    import torch

    from hands.models.rotations import axis_angle_to_matrix, matrix_to_axis_angle

    R = np.asarray(R, np.float64)
    ro = axis_angle_to_matrix(torch.as_tensor(np.array(global_orient, np.float64))).numpy()
    go = matrix_to_axis_angle(torch.as_tensor(R @ ro)).numpy()
    j0 = np.asarray(wrist, np.float64)
    tr = (R @ (np.asarray(transl, np.float64) + j0)[..., None])[..., 0] + np.asarray(t, np.float64) - j0
    return go, tr


def pose_two_hands(model: Any, betas: Any, global_orient: Any, pose: Any, transl: Any) -> tuple[np.ndarray, np.ndarray]:
    """Pose ``TwoHandModel`` with chapter-6 parameters (hand axis (right, left), flipped to ``SIDES`` inside).

    Args:
        model: :class:`hands.models.two_hands.TwoHandModel`.
        betas: ``(N, 2, K)``; global_orient ``(N, 2, 3)``; pose ``(N, 2, 45)``; transl ``(N, 2, 3)`` (numpy).

    Returns:
        ``keypoints (N, 2, 21, 3)`` and ``vertices (N, 2, V, 3)`` float64 numpy, metres, hand axis (right, left).
    """
    import torch

    dt = model.right.v_template.dtype

    def flip(a: Any) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(np.asarray(a, np.float64)[:, ::-1]), dtype=dt)

    with torch.no_grad():
        out = model(betas=flip(betas), pose=flip(pose), global_orient=flip(global_orient), transl=flip(transl))
    kp = out.keypoints.double().numpy()[:, ::-1]
    return np.ascontiguousarray(kp), np.ascontiguousarray(out.vertices.double().numpy()[:, ::-1])


def joint_visibility(
    seg: np.ndarray,
    depth: np.ndarray,
    joints: np.ndarray,
    K: np.ndarray,
    near: np.ndarray,
    tol_m: float = VISIBILITY_TOL_M,
) -> np.ndarray:
    """Which joints a rendered crop shows (module docstring): ``(2, 21)`` bool, hand axis (right, left).

    Args:
        seg: ``(H, W)`` uint8 labels {0 background, 1 right, 2 left}.
        depth: ``(H, W)`` rendered depth, metres (0 on background).
        joints: ``(2, 21, 3)`` camera frame, metres.
        K: ``(3, 3)`` intrinsics, pixels.
        near: ``(2, 21)`` each joint's distance to its own hand's nearest vertex, metres.
        tol_m: depth tolerance, metres.
    """
    from hands.models.camera import project

    h_img, w_img = seg.shape
    uv = np.asarray(project(np.asarray(joints, np.float64), np.asarray(K, np.float64)))
    c = np.rint(uv[..., 0]).astype(np.int64)
    r = np.rint(uv[..., 1]).astype(np.int64)
    z = joints[..., 2]
    inside = (c >= 0) & (c < w_img) & (r >= 0) & (r < h_img) & (z > 0)
    own = np.array([1, 2])[:, None]
    rc, cc = np.clip(r, 0, h_img - 1), np.clip(c, 0, w_img - 1)
    centre_seg = seg[rc, cc]
    other_front = (centre_seg > 0) & (centre_seg != own) & (depth[rc, cc] < z)
    seen = np.zeros_like(inside)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            rr, cn = r + dr, c + dc
            ok = (rr >= 0) & (rr < h_img) & (cn >= 0) & (cn < w_img)
            rr, cn = np.clip(rr, 0, h_img - 1), np.clip(cn, 0, w_img - 1)
            seen |= ok & (seg[rr, cn] == own) & (depth[rr, cn] >= z - near - tol_m)
    return inside & ~other_front & seen


def nearest_vertex_distance(keypoints: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """``(2, 21)`` distance of each keypoint ``(2, 21, 3)`` to its own hand's nearest vertex ``(2, V, 3)`` (the
    ``near`` of :func:`joint_visibility`; invariant under rigid motions of the pair), metres."""
    d2 = (
        (keypoints**2).sum(-1)[:, :, None]
        + (vertices**2).sum(-1)[:, None, :]
        - 2.0 * np.einsum("hkc,hvc->hkv", keypoints, vertices)
    )
    return np.sqrt(np.clip(d2.min(axis=2), 0.0, None))


def _regimes(n: int, fraction: float) -> list[str]:
    q = 1.0 - fraction
    return ["tzionas" if math.floor((i + 1) * q + 1e-9) > math.floor(i * q + 1e-9) else "rgb2hands" for i in range(n)]


def _rig(rng: np.random.Generator, target: np.ndarray, cfg: dict, vertices: np.ndarray) -> np.ndarray:
    """``(n_views, 4, 4)`` world-from-camera poses around ``target`` (module docstring); a draw that sees a vertex
    of ``vertices (T, 2, V, 3)`` closer than 5 cm is redrawn (up to 50 times)."""
    cap = math.radians(cfg["cap_deg"])
    poses = []
    pts = vertices.reshape(-1, 3)
    for _ in range(cfg["n_views"]):
        for _attempt in range(50):
            cos_t = rng.uniform(math.cos(cap), 1.0)
            phi = rng.uniform(0.0, 2.0 * math.pi)
            sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
            direction = np.array([sin_t * math.cos(phi), sin_t * math.sin(phi), -cos_t])
            pos = target + rng.uniform(*cfg["distance_m"]) * direction
            pose = look_at(pos, target, math.radians(cfg["roll_deg"]) * rng.uniform(-1.0, 1.0))
            z = (pts - pose[:3, 3]) @ pose[:3, 2]
            if z.min() > 0.05:
                break
        poses.append(pose)
    return np.stack(poses)


def _crop_K(v_cam: np.ndarray, px: int, margin: float) -> np.ndarray:
    """Intrinsics of the square ``px`` crop centred on the box of the projected points ``(M, 3)`` (camera frame)."""
    a = v_cam[:, :2] / v_cam[:, 2:3]
    lo, hi = a.min(axis=0), a.max(axis=0)
    centre = 0.5 * (lo + hi)
    side = float((hi - lo).max()) * (1.0 + 2.0 * margin)
    f = px / max(side, 1e-9)
    K = np.eye(3)
    K[0, 0] = K[1, 1] = f
    K[:2, 2] = 0.5 * px - 0.5 - f * centre
    return K


# ------------------------------------------------------------------------------------------ generation
def _render_sequence(
    motion: Any, cfg: dict, rng: np.random.Generator, assets: Any, look: Any, sequence_id: int, first_frame: int
) -> dict[str, np.ndarray]:
    """All crops of one motion: ``{field: array}`` of :class:`HandFlowFrames` (without meta)."""
    from hands.models.camera import project
    from hands.models.keypoints import palm_length
    from hands.papers.rgb2hands.synthetic import (
        _forearm_layer,
        _light,
        finish_image,
        procedural_background,
        shade_hands,
        skin_albedo,
    )
    from hands.render.two_hands import render_two_hands

    px, n_v = cfg["image_px"], cfg["n_views"]
    t_frames = motion.n_frames
    n = t_frames * n_v
    verts_w, kp_w = motion.vertices, motion.keypoints  # (T, 2, V, 3), (T, 2, 21, 3) SIDES, world
    target = kp_w[:, :, 9].mean(axis=(0, 1))
    rig = _rig(rng, target, cfg, verts_w)
    albedo = skin_albedo(assets, rng, look)
    light_dir, tint, ambient, diffuse = _light(rng, look)  # direction in the world frame (towards the person's front)
    cast = 1.0 + look.cast * rng.standard_normal(3)
    bgs = [procedural_background(rng, px, px, look.background, look.skin_blobs) for _ in range(n_v)]
    arm_albedo = albedo[:, assets.palm_side < 0.2].mean(axis=(0, 1))
    wrist = rest_wrists(assets.model, motion.betas[None, ::-1])[0]  # (2, 3) right, left

    out = HandFlowFrames.zeros(n, px, motion.betas.shape[-1])
    out["valid"][:] = True
    out["sequence"][:] = sequence_id
    faces = (assets.faces[0], assets.faces[1])
    for t in range(t_frames):
        near = nearest_vertex_distance(
            kp_w[t, ::-1], verts_w[t, ::-1]
        )  # rigid-invariant: once per frame, (right, left)
        for v in range(n_v):
            i = t * n_v + v
            pose_wc = rig[v]
            R_cw = pose_wc[:3, :3].T
            t_cw = -R_cw @ pose_wc[:3, 3]
            v_cam = verts_w[t] @ R_cw.T + t_cw  # SIDES
            kp_cam = kp_w[t] @ R_cw.T + t_cw
            K = _crop_K(v_cam.reshape(-1, 3), px, cfg["crop_margin"])
            maps = render_two_hands(v_cam, faces, K, px, px, assets.features, kp_cam[:, 0])
            seg6 = np.choose(maps.seg, [0, 2, 1]).astype(np.uint8)  # renderer 1 left, 2 right -> 1 right, 2 left
            joints = kp_cam[::-1]
            uv = np.asarray(project(joints, K))
            img = bgs[v].copy()
            if look.forearm:
                palm_px = K[0, 0] * np.asarray(palm_length(kp_cam)) / kp_cam[:, 0, 2]
                cover, sh = _forearm_layer(uv[::-1], palm_px, px, px)
                arm = (arm_albedo * tint).astype(np.float32) * (ambient + diffuse * (0.3 + 0.5 * sh))[..., None]
                img += cover[..., None] * (arm - img)
            fg, colour = shade_hands(maps, v_cam, assets, albedo, (R_cw @ light_dir, tint, ambient, diffuse))
            img[fg] = colour
            out["rgb"][i] = finish_image(img, rng, look, cast)
            out["K"][i] = K
            out["world_from_camera"][i] = pose_wc
            out["joints3d"][i] = joints
            out["joints2d"][i] = uv
            out["visible"][i] = joint_visibility(seg6, maps.depth, joints, K, near)
            out["depth"][i] = maps.depth
            out["seg"][i] = seg6
            out["frame"][i] = first_frame + t
            out["view"][i] = v
            go, tr = params_to_camera(R_cw, t_cw, motion.global_orient[t, ::-1], motion.transl[t, ::-1], wrist)
            out["global_orient"][i] = go
            out["transl"][i] = tr
    out["betas"][:] = motion.betas[::-1]
    out["pose"][:] = np.repeat(motion.pose[:, ::-1], n_v, axis=0)
    return out


def _every(motion: Any, k: int, start: int) -> Any:
    """The motion's frames ``start, start + k, ...`` (every per-frame array sliced, the rest kept)."""
    from dataclasses import replace

    per_frame = ("pose", "global_orient", "transl", "vertices", "keypoints", "penetration", "self_penetration")
    sliced = {a: getattr(motion, a)[start::k] for a in per_frame + ("repaired_frames",)}
    return replace(motion, **sliced)


def generate_split(
    cfg: dict, n_sequences: int, data_seed: int, first_sequence_id: int, hand_model: str = "builtin"
) -> HandFlowFrames:
    """``n_sequences`` synthetic sequences (module docstring) from one data seed; ``cfg`` from :func:`check_config`.

    Sequence ``i`` gets the motion seed ``data_seed * 100003 + i``, the random stream ``default_rng([data_seed, 1,
    i])`` (rig, subject, light, backgrounds, noise) and the id ``first_sequence_id + i``.
    """
    from hands.data.motion import MotionConfig, default_camera, generate_motion
    from hands.papers.rgb2hands.synthetic import LOOKS, hand_assets

    cfg = check_config(cfg)
    look = LOOKS[cfg["look"]]
    assets = hand_assets(hand_model)
    regimes = _regimes(int(n_sequences), cfg["rgb2hands_fraction"])
    parts = []
    for i, regime in enumerate(regimes):
        k = cfg["frame_stride"]
        n_motion = WARMUP_FRAMES + (cfg["frames_per_sequence"] - 1) * k + 1
        mcfg = MotionConfig(regime=regime, n_frames=n_motion, hand_model=hand_model)
        motion = _every(generate_motion(int(data_seed) * 100003 + i, mcfg, default_camera()), k, WARMUP_FRAMES)
        rng = np.random.default_rng([int(data_seed), 1, i])
        first = i * cfg["frames_per_sequence"]
        parts.append(_render_sequence(motion, cfg, rng, assets, look, int(first_sequence_id) + i, first))
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    meta = {
        "source": "synthetic",
        "generator": GENERATOR_VERSION,
        "config": cfg,
        "data_seed": int(data_seed),
        "hand_model": str(hand_model),
        "regimes": regimes,
        "n_views": cfg["n_views"],
        "visibility": f"joint_visibility, tol {VISIBILITY_TOL_M} m, 3x3 own-hand neighbourhood",
    }
    return HandFlowFrames(**arrays, meta=meta)


def frames_to_arrays(frames: HandFlowFrames) -> dict[str, np.ndarray]:
    """``{field: array}`` of a :class:`HandFlowFrames` (``meta`` as a JSON string array), for the data cache."""
    out = {f.name: getattr(frames, f.name) for f in fields(frames) if f.name != "meta"}
    out["meta"] = np.array(json.dumps(frames.meta, sort_keys=True, default=str))
    return out


def frames_from_arrays(arrays: dict[str, np.ndarray], _fp: str = "") -> HandFlowFrames:
    """Inverse of :func:`frames_to_arrays` (read-only arrays)."""
    kw = {f.name: np.asarray(arrays[f.name]) for f in fields(HandFlowFrames) if f.name != "meta"}
    return _readonly(HandFlowFrames(**kw, meta=json.loads(str(arrays["meta"]))))


def _readonly(frames: HandFlowFrames) -> HandFlowFrames:
    for f in fields(frames):
        if f.name != "meta":
            getattr(frames, f.name).flags.writeable = False
    return frames


def _nbytes(frames: HandFlowFrames) -> int:
    return sum(int(getattr(frames, f.name).nbytes) for f in fields(frames) if f.name != "meta")


def make_frames(
    config: dict, hand_model: str = "builtin", cache_dir: str | Path | None = None, seed: int = 0
) -> dict[str, HandFlowFrames]:
    """The synthetic ``{"train", "test"}`` splits (disjoint sequences), each cached by fingerprint.

    Args:
        config: the ``data`` config (:data:`DATA_DEFAULTS`; missing keys take the defaults).
        hand_model: hand model source (``"builtin"`` or a MANO file/folder).
        cache_dir: cache folder (None: memory cache only).
        seed: the run's seed (the training split depends on it; the test split on ``config["seed"]`` only).

    Returns:
        ``{"train": HandFlowFrames, "test": HandFlowFrames}`` with read-only arrays (shared through the
        in-memory cache: do not modify them).

    Raises:
        HandsError: a bad config value or a negative seed.
    """
    from hands.data.cache import MEMORY, cached, fingerprint
    from hands.data.motion import GENERATOR_VERSION as MOTION_VERSION
    from hands.errors import HandsError
    from hands.papers.rgb2hands.synthetic import GENERATOR_VERSION as CH5_VERSION
    from hands.papers.rgb2hands.synthetic import LOOKS

    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise HandsError(f"seed: expected a non-negative integer, got {seed!r}")
    cfg = check_config(config)
    specs = {
        "train": (int(seed), cfg["n_train_sequences"], 0),
        "test": (TEST_DATA_SEED + cfg["seed"], cfg["n_test_sequences"], TEST_FIRST_SEQUENCE),
    }
    names = [f.name for f in fields(HandFlowFrames)]
    out = {}
    for split, (data_seed, n_seq, first) in specs.items():
        fp = fingerprint(
            f"handflow.synthetic.{split}",
            f"{GENERATOR_VERSION}+{MOTION_VERSION}+{CH5_VERSION}",
            config={k: v for k, v in cfg.items() if k != "seed"},
            n_sequences=n_seq,
            data_seed=data_seed,
            first_sequence_id=first,
            hand_model=str(hand_model),
            look=asdict(LOOKS[cfg["look"]]),
            visibility_tol_m=VISIBILITY_TOL_M,
            warmup_frames=WARMUP_FRAMES,
        )
        hit = MEMORY.get(fp)
        if hit is None:
            hit = cached(
                cache_dir,
                fp,
                lambda s=data_seed, n=n_seq, f=first: _readonly(generate_split(cfg, n, s, f, hand_model)),
                frames_to_arrays,
                frames_from_arrays,
                required=names,
                memory=None,
            )
            MEMORY.put(fp, hit, _nbytes(hit))
        out[split] = hit
    return out
