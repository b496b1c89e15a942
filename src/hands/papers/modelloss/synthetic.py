"""Synthetic depth datasets of chapter 4: NYU-like, HANDID-like and HIM-like frames, pre-processed (Sec. 4.3.2).

The thesis trains on NYU (one subject; test set: two subjects), HANDID (7 subjects, wrist + fingertips
annotated as pixels, occluded ones 2-D only, appendix A.2) and HIM (many subjects and views, 3-D labels with a
systematic, pose-dependent error). None of them can be shipped, so this module renders look-alikes from the
**mesh** of a MANO-format hand model (:func:`hands.models.load_hand_model`) at poses of the chapter-4 skeleton
(:meth:`hands.models.skeleton.Skeleton.to_mano_pose`, poses from :mod:`hands.papers.modelloss.poses`): model
(skeleton + Sum of Gaussians) and data (a mesh surface with sensor noise) differ as they do in reality. The
frames are :class:`~hands.papers.modelloss.depthset.DepthSet` (conventions there); the real NYU format is read
by :func:`hands.papers.modelloss.data.nyu_from_folder` into the same container.

Every frame is **pre-processed the thesis way** (Section 4.3.2, :mod:`hands.data.depth`): a 300 mm cube centred
on the hand (mean of the labelled 3-D keypoints), re-centred at the mean depth of the hand pixels inside it,
128 x 128 pixels, depth inside the cube scaled to ``[-1, 1]`` (background 1). Synthetic frames are rendered
straight into that crop (its intrinsics :attr:`hands.data.depth.CropTransform.K_crop`, integer pixel centres like
the ray caster), not into a 640 x 480 frame first; the re-centring depth comes from a 32 x 32 vertex z-buffer of
the first cube's crop. Depth is generated on the 0.1 mm grid it is stored on.

Determinism and cache: a generator's output is a pure function of (:data:`GENERATOR_VERSION`, its arguments,
the hand model's id, the seed); :func:`hands.data.cache.fingerprint` hashes them, and with ``cache_dir`` the set
is stored as ``cache_dir/<fingerprint>.npz`` (:func:`hands.data.cache.cached`: atomic, a damaged file is
regenerated) and kept in memory for the other rows of the invocation.

The HIM-like annotation error (Section 4.3.2, Fig. 4.6: "the 2D projection of the keypoints into the image
plane looks plausible [but] the 3D keypoint locations do not match"; "a systematic pose-dependent error in
corresponding the 3D magnetic sensor positions to the depth camera coordinate"): each label is displaced
**along its camera ray** (so its projection is exact) by ``h_dorsal (n_j . v_j) + h_flex phi_j + h_0``
millimetres, where ``n_j`` is the dorsal (back-of-hand) normal of the joint's bone, ``v_j`` the unit viewing
ray and ``phi_j`` the summed flexion of the joints proximal to ``j`` (radians): the magnetic sensors sit on the
back of the fingers and the error grows as the finger curls. The defaults (:data:`HIM_BIAS_MM`) are calibrated
so that the median MDPC of the biased labels is about 2.3 x that of the true joints (measured on 600 frames,
seeds 0 and 1: 16.9-17.3 mm vs 7.35-7.55 mm median, 22.0-22.3 vs 9.4-9.6 mm mean; thesis: 21.54 vs 9.10 mm
median, 23.98 vs 10.99 mm mean). Our clean MDPC is lower than NYU's because the fingertip keypoints of a
MANO-format model are surface vertices.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hands.data.cache import fingerprint as _fingerprint
from hands.data.depth import CROP_SIZE, CUBE_MM, crop_transform, kinect_noise, lift_annotations
from hands.data.nyu import keypoints21_to_nyu36
from hands.models.keypoints import LAB_6
from hands.papers.modelloss import poses as _poses
from hands.papers.modelloss.depthset import DEPTH_STEP_MM, DepthSet, cached_depthset, quantize_dmm

__all__ = [
    "GENERATOR_VERSION",
    "HIM_BIAS_MM",
    "fingerprint",
    "handid_like",
    "him_bias_mm",
    "him_like",
    "nyu_format_frames",
    "nyu_like",
]

# Bump when the output of any generator changes (it is part of every fingerprint, so caches are rebuilt).
# 2: one pixel convention (integer centres) in the crop and the annotations; depth held as uint16.
# 3: the true skeleton pose ``theta`` is stored with every frame (for the single-frame tracker).
GENERATOR_VERSION = "synthetic-depth-3"

NYU_K = (588.03, 587.07, 320.0, 240.0)  # hands.data.nyu intrinsics (fx, fy, cx, cy), 640 x 480
# Intel RealSense SR300 depth camera (HANDID and HIM / BigHand2.2M were captured with it), 640 x 480; typical
# factory intrinsics (approximate: the thesis gives none).
SR300_K = (475.07, 475.07, 315.94, 245.29)
IMAGE_WH = (640, 480)

# Shapes (betas of the hand model) of the NYU-like subjects: training subject 0 = the mean hand; test subjects
# 1 / 2 clearly larger / smaller (betas[0] = overall size) with longer / shorter fingers (betas[1]).
NYU_TRAIN_BETAS = np.zeros(10)
NYU_TEST_BETAS = np.array([[1.5, 1.0] + [0.0] * 8, [-1.5, -1.0] + [0.0] * 8])

# Kinect v1 (NYU) and SR300 (HANDID / HIM) noise: keyword arguments of hands.data.depth.kinect_noise.
KINECT_NOISE = {"sigma_mm": 1.0, "edge_drop_prob": 0.5}
SR300_NOISE = {"sigma_mm": 1.5, "edge_drop_prob": 0.3, "disparity_step_px": 0.0}

# HIM-like bias (mm): h_dorsal (n . v), h_flex per radian of proximal flexion, constant h_0; see the docstring.
HIM_BIAS_MM = {"h_dorsal": 30.0, "h_flex": 10.0, "h_0": 10.0}


def fingerprint(generator: str, **params: Any) -> str:
    """:func:`hands.data.cache.fingerprint` of a generator of this module (at :data:`GENERATOR_VERSION`)."""
    return _fingerprint(generator, GENERATOR_VERSION, **params)


def _intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# --------------------------------------------------------------------------------------------------------------
# Rendering synthetic frames
# --------------------------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=4)
def _model_and_skeleton(hand_model: str) -> tuple[Any, Any]:
    import torch

    from hands.models import load_hand_model
    from hands.models.skeleton import Skeleton

    model = load_hand_model(hand_model, "right", dtype=torch.float64)
    return model, Skeleton.from_hand_model(model)


@dataclass(frozen=True)
class _Spec:
    """How one kind of synthetic data is made."""

    source: str
    camera: tuple[float, float, float, float]
    noise: dict
    views: dict  # kwargs of _poses.sample_rotations
    depth_range_m: tuple[float, float]
    pose_mix: dict
    labels: str  # "full", "handid" or "him"


_NYU_SPEC = _Spec(
    "nyu", NYU_K, KINECT_NOISE, {"roll_deg": 40.0, "yaw_deg": 40.0, "pitch_deg": 30.0, "p_palm": 0.5},
    (0.4, 0.8), _poses.NYU_POSE_MIX, "full",
)  # fmt: skip
_HANDID_SPEC = _Spec(
    "handid", SR300_K, SR300_NOISE, {"roll_deg": 35.0, "yaw_deg": 45.0, "pitch_deg": 30.0, "p_palm": 0.5},
    (0.35, 0.7), _poses.HANDID_POSE_MIX, "handid",
)  # fmt: skip
_HIM_SPEC = _Spec(
    "him", SR300_K, SR300_NOISE,
    {"roll_deg": 180.0, "yaw_deg": 75.0, "pitch_deg": 60.0, "p_palm": 0.5, "p_uniform": 0.3},
    (0.3, 0.7), _poses.HIM_POSE_MIX, "him",
)  # fmt: skip


def _render_depth(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, size: int) -> np.ndarray:
    from hands.render import render_buffers

    return render_buffers([(vertices, faces)], K, size, size).depth


_RECENTRE_SIZE = 32  # resolution of the depth used for re-centring (a vertex z-buffer, see _splat_depth)


def _splat_depth(vertices: np.ndarray, K: np.ndarray, size: int) -> np.ndarray:
    """A coarse z-buffer of the mesh vertices (nearest vertex per pixel), metres, 0 = empty.

    Used only for the re-centring depth of Sec. 4.3.2 (mean depth of the hand pixels), at a fraction of the
    cost of a second ray cast. Its mean differs from that of a rendered depth by up to ~10 mm (vertex density
    is not pixel area), which only moves the cube a little along the ray, as sensor noise and background do
    for real data; the crop is rendered exactly at the cube that results.
    """
    uvw = vertices @ K.T
    col = np.rint(uvw[:, 0] / uvw[:, 2]).astype(np.int64)
    row = np.rint(uvw[:, 1] / uvw[:, 2]).astype(np.int64)
    ok = (col >= 0) & (col < size) & (row >= 0) & (row < size) & (vertices[:, 2] > 0)
    zbuf = np.full(size * size, np.inf)
    np.minimum.at(zbuf, row[ok] * size + col[ok], vertices[ok, 2])
    return np.where(np.isfinite(zbuf), zbuf, 0.0).reshape(size, size)


def _pose_hands(
    model: Any, skeleton: Any, betas: np.ndarray, angles: np.ndarray, rotations: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mesh and keypoints of hands at skeleton poses, wrist at the origin.

    Returns:
        ``(vertices (n, V, 3), keypoints (n, 21, 3), dorsal normals (n, 21, 3), theta (n, 26))`` float64.
    """
    import torch

    from hands.models.rotations import matrix_to_euler

    n = len(angles)
    with torch.no_grad():
        rot = torch.as_tensor(rotations, dtype=torch.float64)
        theta = torch.zeros(n, 26, dtype=torch.float64)
        theta[:, 0:3] = matrix_to_euler(rot, "XYZ")
        theta[:, 6:] = torch.as_tensor(angles)
        b = torch.as_tensor(betas, dtype=torch.float64)
        rest_wrist = model(betas=b).joints[:, 0]
        mp = skeleton.to_mano_pose(theta, rest_wrist=rest_wrist)
        out = model(betas=b, pose=mp.pose, global_orient=mp.global_orient, transl=mp.transl)
        # third column of each joint frame = outgoing bone x flexion axis = the dorsal normal
        dorsal = skeleton(theta).joint_frames[:, :, :3, 2]
    return out.vertices.numpy(), out.keypoints.numpy(), dorsal.numpy(), theta.numpy()


def _proximal_flexion(angles: np.ndarray) -> np.ndarray:
    """``(n, 21)`` summed flexion (radians, >= 0) of the joints proximal to each keypoint."""
    a = np.clip(angles.reshape(-1, 5, 4), 0.0, None)
    flex = np.stack([a[..., 0], a[..., 2], a[..., 3]], axis=-1)  # base, middle, distal flexion
    cum = np.concatenate([np.zeros(flex.shape[:2] + (1,)), np.cumsum(flex, axis=-1)], axis=-1)  # (n, 5, 4)
    return np.concatenate([np.zeros((len(a), 1)), cum.reshape(len(a), 20)], axis=1)


def him_bias_mm(
    keypoints: np.ndarray, dorsal: np.ndarray, angles: np.ndarray, h_dorsal: float, h_flex: float, h_0: float
) -> np.ndarray:
    """Signed displacement along the viewing ray of the HIM-like labels (module docstring), millimetres.

    Args:
        keypoints: ``(n, 21, 3)`` true keypoints, camera frame, metres.
        dorsal: ``(n, 21, 3)`` unit dorsal normals, camera frame.
        angles: ``(n, 20)`` articulation, radians.
        h_dorsal: mm per unit of ``n . v``.
        h_flex: mm per radian of proximal flexion.
        h_0: constant, mm.

    Returns:
        ``(n, 21)`` mm (positive = away from the camera).
    """
    v = _unit(keypoints)
    return h_dorsal * np.sum(dorsal * v, axis=-1) + h_flex * _proximal_flexion(angles) + h_0


def _snap_to_foreground(depth: np.ndarray, r: int, c: int, radius: int) -> tuple[int, int] | None:
    """Nearest pixel with depth within ``radius`` of ``(r, c)`` (the pixel an annotator would click), or None."""
    h, w = depth.shape
    if 0 <= r < h and 0 <= c < w and depth[r, c] > 0:
        return r, c
    r0, r1, c0, c1 = max(r - radius, 0), min(r + radius + 1, h), max(c - radius, 0), min(c + radius + 1, w)
    if r0 >= r1 or c0 >= c1:
        return None
    rr, cc = np.nonzero(depth[r0:r1, c0:c1] > 0)
    if rr.size == 0:
        return None
    d2 = (rr + r0 - r) ** 2 + (cc + c0 - c) ** 2
    k = int(np.argmin(d2))
    return (int(rr[k] + r0), int(cc[k] + c0)) if d2[k] <= radius * radius else None


# visibility tolerance of the HANDID-like annotators (mm behind the visible surface): the wrist joint lies
# inside the wrist, the fingertips (mesh vertices) on the surface
_VISIBLE_TOL_MM = np.array([40.0, 22.0, 22.0, 22.0, 22.0, 22.0])


def _handid_labels(
    depth_mm: np.ndarray, K: np.ndarray, kp_true: np.ndarray, centre: np.ndarray, noise_px: float, rng: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """HANDID-like annotation of one crop: ``(keypoints (21, 3), label3d, label2d, rays (21, 3))``."""
    kp6 = kp_true[list(LAB_6)]
    uvw = kp6 @ K.T
    uv = uvw[:, :2] / uvw[:, 2:3] + rng.normal(0.0, noise_px, (6, 2))
    visible = np.zeros(6, dtype=bool)
    for j in range(6):
        hit = _snap_to_foreground(depth_mm, int(np.rint(uv[j, 1])), int(np.rint(uv[j, 0])), radius=3)
        if hit is None:
            continue
        r, c = hit
        # the annotator clicks a hand pixel; visible when that surface is not far in front of the keypoint
        visible[j] = kp6[j, 2] * 1000.0 - depth_mm[r, c] <= _VISIBLE_TOL_MM[j]
        if visible[j]:
            uv[j] = (c, r)
    lifted = lift_annotations(depth_mm, uv, visible, K)  # Appendix A.2
    keypoints = np.broadcast_to(centre, (21, 3)).copy()
    rays = np.broadcast_to(_unit(centre), (21, 3)).copy()
    label3d = np.zeros(21, dtype=bool)
    label2d = np.zeros(21, dtype=bool)
    idx = np.array(LAB_6)
    label3d[idx] = lifted.is_3d
    label2d[idx] = ~lifted.is_3d
    rays[idx] = lifted.rays
    on_ray = lifted.rays * (centre[2] / lifted.rays[:, 2:3])  # placeholder at the cube-centre depth
    keypoints[idx] = np.where(lifted.is_3d[:, None], lifted.points_m, on_ray)
    return keypoints, label3d, label2d, rays


def _sample_scenes(spec: _Spec, n: int, seq: np.random.SeedSequence, n_subjects: int):
    """Subjects, articulations, viewpoints and image placement of ``n`` frames: shared by :func:`_generate` and
    :func:`nyu_format_frames`, so both give the same hands for the same arguments.

    Returns:
        ``(which (n,) subject index, angles (n,20) rad, rotations, K_full (3,3), target (n,3) m,
        rng_noise, rng_label)``.
    """
    rng_pose, rng_view, rng_place, rng_noise, rng_label = (np.random.default_rng(s) for s in seq.spawn(5))
    which = (np.arange(n) * n_subjects) // max(n, 1)
    angles, _ = _poses.sample_articulation(n, rng_pose, spec.pose_mix)
    rotations = _poses.sample_rotations(n, rng_view, **spec.views)
    K_full = _intrinsics(*spec.camera)
    w, h = IMAGE_WH
    z = rng_place.uniform(*spec.depth_range_m, n)
    uv = np.stack([rng_place.uniform(0.3 * w, 0.7 * w, n), rng_place.uniform(0.3 * h, 0.7 * h, n)], axis=1)
    target = np.concatenate([uv, np.ones((n, 1))], axis=1) @ np.linalg.inv(K_full).T * z[:, None]
    return which, angles, rotations, K_full, target, rng_noise, rng_label


def _generate(
    spec: _Spec,
    n: int,
    seq: np.random.SeedSequence,
    subject_ids: np.ndarray,
    subject_betas: np.ndarray,
    noise: bool,
    hand_model: str,
    fp: str,
    annotation_noise_px: float = 0.0,
    him_bias: dict | None = None,
) -> DepthSet:
    """Render ``n`` frames of ``spec`` (subjects in contiguous blocks, like recorded sequences)."""
    model, skeleton = _model_and_skeleton(hand_model)
    faces = model.faces.numpy().astype(np.int64)
    which, angles, rotations, K_full, target, rng_noise, rng_label = _sample_scenes(spec, n, seq, len(subject_ids))
    betas = subject_betas[which].astype(np.float64)

    out = {k: [] for k in ("K", "centre", "keypoints", "keypoints_true", "label3d", "label2d", "rays")}
    theta = np.zeros((n, 26))
    depth_dmm = np.zeros((n, CROP_SIZE, CROP_SIZE), np.uint16)  # filled in place: no float copy of the whole set
    chunk = 256
    for s in range(0, n, chunk):
        e = min(s + chunk, n)
        verts, kp, dorsal, theta[s:e] = _pose_hands(model, skeleton, betas[s:e], angles[s:e], rotations[s:e])
        shift = target[s:e] - kp.mean(axis=1)  # the mean keypoint lands on the sampled image position / depth
        verts = verts + shift[:, None]
        kp = kp + shift[:, None]
        theta[s:e, 3:6] = kp[:, 0]  # the skeleton's wrist translation = the wrist keypoint
        if spec.labels == "him":
            bias = him_bias_mm(kp, dorsal, angles[s:e], **(him_bias or HIM_BIAS_MM))
            labels = kp + (bias / 1000.0)[..., None] * _unit(kp)
        else:
            labels = kp
        for i in range(e - s):
            # Sec. 4.3.2: cube on the (labelled) joints' mean, re-centred at the mean depth of the hand pixels
            c0 = (kp[i] if spec.labels == "handid" else labels[i]).mean(axis=0)
            t0 = crop_transform(K_full, c0, CUBE_MM, _RECENTRE_SIZE)
            d0 = _splat_depth(verts[i], t0.K_crop, _RECENTRE_SIZE) * 1000.0
            hand = d0[(d0 > 0) & (np.abs(d0 - c0[2] * 1000.0) <= CUBE_MM / 2.0)]
            c1 = c0 * (hand.mean() / (c0[2] * 1000.0)) if hand.size else c0
            Kc = crop_transform(K_full, c1, CUBE_MM, CROP_SIZE).K_crop
            d = _render_depth(verts[i], faces, Kc, CROP_SIZE) * 1000.0
            if noise:
                d = kinect_noise(d, rng_noise, **spec.noise)
            inside = (d > 0) & (np.abs(d - c1[2] * 1000.0) <= CUBE_MM / 2.0)
            d = np.where(inside, np.rint(d / DEPTH_STEP_MM) * DEPTH_STEP_MM, 0.0)
            if spec.labels == "handid":
                lab, l3, l2, rays = _handid_labels(d, Kc, kp[i], c1, annotation_noise_px, rng_label)
            else:
                lab, l3, l2, rays = labels[i], np.ones(21, bool), np.zeros(21, bool), _unit(labels[i])
            depth_dmm[s + i] = quantize_dmm(d)
            for key, val in zip(out, (Kc, c1, lab, kp[i], l3, l2, rays), strict=True):
                out[key].append(val)

    def stack(key: str, shape: tuple, dtype: Any) -> np.ndarray:
        return np.stack(out[key]).astype(dtype) if n else np.zeros((0, *shape), dtype)

    from hands.models.skeleton import BONES

    centre = stack("centre", (3,), np.float64)
    kp_true = stack("keypoints_true", (21, 3), np.float64)
    parents, children = [p for p, _ in BONES], [c for _, c in BONES]
    ds = DepthSet(
        depth_dmm=depth_dmm,
        K=stack("K", (3, 3), np.float64),
        centre=centre,
        keypoints=stack("keypoints", (21, 3), np.float64),
        keypoints_true=kp_true,
        label3d=stack("label3d", (21,), bool),
        label2d=stack("label2d", (21,), bool),
        rays=stack("rays", (21, 3), np.float64),
        subject=subject_ids[which].astype(np.int64),
        bone_lengths=np.linalg.norm(kp_true[:, children] - kp_true[:, parents], axis=-1),
        betas=betas,
        theta=theta,
        source=spec.source,
        fingerprint=fp,
    )
    ds.check()
    return ds


def _check_n(n: int) -> int:
    if int(n) != n or n < 0:
        raise ValueError(f"n must be an integer >= 0, got {n}")
    return int(n)


def _nyu_subjects(seed: int, split: str) -> tuple[np.ndarray, np.ndarray, np.random.SeedSequence]:
    """``(ids, betas (n, 10), seed sequence)`` of the NYU-like subjects of a split (:func:`nyu_like`, the fixtures)."""
    if split == "train":
        ids, betas = np.array([0]), NYU_TRAIN_BETAS[None]
    else:
        ids, betas = np.array([1, 2]), NYU_TEST_BETAS
    return ids, betas, np.random.SeedSequence([int(seed), 1, 0 if split == "train" else 1])


def _drawn_subjects(seed: int, tag: int, n_subjects: int, first_id: int) -> tuple[np.ndarray, np.ndarray]:
    """``(ids, betas (n_subjects, 10) ~ N(0, I))`` of the HANDID-like (tag 2) or HIM-like (tag 3) subjects."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), tag, 99]))
    return first_id + np.arange(int(n_subjects)), rng.normal(size=(int(n_subjects), 10))


def _model_id(hand_model: str) -> str:
    return _model_and_skeleton(str(hand_model))[0].data.id


# --------------------------------------------------------------------------------------------------------------
# Public generators
# --------------------------------------------------------------------------------------------------------------


def nyu_like(
    n: int,
    seed: int = 0,
    split: str = "train",
    noise: bool = True,
    hand_model: str = "builtin",
    cache_dir: str | Path | None = None,
) -> DepthSet:
    """NYU-like frames (Kinect v1, NYU intrinsics, mostly frontal views, hand at 0.4-0.8 m, 21 3-D labels).

    Args:
        n: number of frames.
        seed: data seed.
        split: ``"train"``: one subject (id 0, :data:`NYU_TRAIN_BETAS`); ``"test"``: two other subjects (ids 1
            and 2, :data:`NYU_TEST_BETAS`), the first half of the frames subject 1, the rest subject 2.
        noise: Kinect-like sensor noise (:func:`hands.data.depth.kinect_noise`).
        hand_model: hand model source (``"builtin"`` or a MANO file / folder).
        cache_dir: cache folder (None: no cache).

    Returns:
        :class:`DepthSet` with ``source = "nyu"``.
    """
    n = _check_n(n)
    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    fp = fingerprint("nyu_like", n=n, seed=int(seed), split=split, noise=bool(noise), model=_model_id(hand_model))
    ids, betas, seq = _nyu_subjects(seed, split)
    return cached_depthset(cache_dir, fp, lambda: _generate(_NYU_SPEC, n, seq, ids, betas, noise, str(hand_model), fp))


def handid_like(
    n: int,
    seed: int = 0,
    noise: bool = True,
    hand_model: str = "builtin",
    cache_dir: str | Path | None = None,
    n_subjects: int = 7,
    annotation_noise_px: float = 1.0,
) -> DepthSet:
    """HANDID-like frames (appendix A.2): SR300 camera, 7 further subjects, wrist + 5 fingertips annotated.

    An annotator clicks the pixel of each of the 6 keypoints (projection plus ``annotation_noise_px`` Gaussian
    noise; a pixel just off the silhouette snaps to the nearest hand pixel within 3 px). A keypoint is visible
    when the surface seen at its pixel is at most 22 mm (fingertips: about a finger's thickness, the tip vertex
    may sit on the far side of the finger) / 40 mm (wrist, which lies inside the wrist) in front of it;
    visible keypoints become 3-D labels from the depth of their pixel (a surface point), occluded ones
    2-D-only rays (:func:`hands.data.depth.lift_annotations`, Eq. 4.10).

    Args:
        n: number of frames.
        seed: data seed (also draws the subjects' betas ~ N(0, I)).
        noise: SR300-like sensor noise.
        hand_model: hand model source.
        cache_dir: cache folder (None: no cache).
        n_subjects: number of subjects (ids 3, 4, ...).
        annotation_noise_px: standard deviation of the clicked pixel, crop pixels.

    Returns:
        :class:`DepthSet` with ``source = "handid"``.
    """
    n = _check_n(n)
    fp = fingerprint(
        "handid_like", n=n, seed=int(seed), noise=bool(noise), model=_model_id(hand_model),
        n_subjects=int(n_subjects), annotation_noise_px=float(annotation_noise_px),
    )  # fmt: skip
    seq = np.random.SeedSequence([int(seed), 2])
    ids, betas = _drawn_subjects(seed, 2, n_subjects, first_id=3)
    return cached_depthset(
        cache_dir,
        fp,
        lambda: _generate(_HANDID_SPEC, n, seq, ids, betas, noise, str(hand_model), fp, annotation_noise_px),
    )


def him_like(
    n: int,
    seed: int = 0,
    noise: bool = True,
    hand_model: str = "builtin",
    cache_dir: str | Path | None = None,
    n_subjects: int = 10,
    bias_mm: dict | None = None,
    split: str = "train",
) -> DepthSet:
    """HIM-like frames: SR300, many subjects and wide viewpoints, 21 3-D labels with a systematic error.

    The labels are the true keypoints moved along their viewing rays by :func:`him_bias_mm` (module
    docstring): their 2-D projections are exact, their 3-D positions are not.

    Args:
        n: number of frames.
        seed: data seed (also draws the subjects' betas ~ N(0, I)).
        noise: SR300-like sensor noise.
        hand_model: hand model source.
        cache_dir: cache folder (None: no cache).
        n_subjects: number of subjects (ids 100, 101, ...; the same subjects for train and test).
        bias_mm: ``{"h_dorsal", "h_flex", "h_0"}`` in mm (default :data:`HIM_BIAS_MM`; all 0 = clean labels).
        split: ``"train"`` or ``"test"`` (different frames of the same subjects).

    Returns:
        :class:`DepthSet` with ``source = "him"``.
    """
    n = _check_n(n)
    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    bias = dict(HIM_BIAS_MM if bias_mm is None else bias_mm)
    if set(bias) != set(HIM_BIAS_MM):
        raise ValueError(f"bias_mm must have the keys {sorted(HIM_BIAS_MM)}, got {sorted(bias)}")
    fp = fingerprint(
        "him_like", n=n, seed=int(seed), noise=bool(noise), model=_model_id(hand_model),
        n_subjects=int(n_subjects), bias=bias, split=split,
    )  # fmt: skip
    seq = np.random.SeedSequence([int(seed), 3, 0 if split == "train" else 1])
    ids, betas = _drawn_subjects(seed, 3, n_subjects, first_id=100)
    return cached_depthset(
        cache_dir, fp, lambda: _generate(_HIM_SPEC, n, seq, ids, betas, noise, str(hand_model), fp, him_bias=bias)
    )


def nyu_format_frames(
    n: int, seed: int = 0, split: str = "test", noise: bool = True, hand_model: str = "builtin"
) -> tuple[np.ndarray, np.ndarray]:
    """Full 640 x 480 NYU-like frames for :func:`hands.data.nyu.write_nyu_fixture` (tests and examples).

    The hands are those of :func:`nyu_like` (same poses, subjects and placement for the same arguments), rendered
    into the whole Kinect image (background 0) instead of the crop.

    Args:
        n: number of frames.
        seed: data seed.
        split: ``"train"`` (subject 0) or ``"test"`` (subjects 1 and 2).
        noise: Kinect-like noise.
        hand_model: hand model source.

    Returns:
        ``(depth_mm (n, 480, 640) float64, joints36 (n, 36, 3) metres, camera frame)``; the joints are
        :func:`keypoints21_to_nyu36` of the mesh keypoints.
    """
    from hands.render import render_buffers

    n = _check_n(n)
    model, skeleton = _model_and_skeleton(str(hand_model))
    faces = model.faces.numpy().astype(np.int64)
    ids, betas, seq = _nyu_subjects(seed, split)
    which, angles, rotations, K, target, rng_noise, _ = _sample_scenes(_NYU_SPEC, n, seq, len(ids))
    w, h = IMAGE_WH
    verts, kp, _, _ = _pose_hands(model, skeleton, betas[which], angles, rotations)
    shift = target - kp.mean(axis=1)
    depth = np.zeros((n, h, w))
    for i in range(n):
        d = render_buffers([(verts[i] + shift[i], faces)], K, w, h).depth * 1000.0
        depth[i] = kinect_noise(d, rng_noise, **_NYU_SPEC.noise) if noise else d
    return depth, keypoints21_to_nyu36(kp + shift[:, None])
