"""MultiHands (thesis 6.3, Algorithm 1, A.8): every accepted annotation is plausible, checked here independently."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))

from handflow_multihands_frames import open_hands_frames, two_hand_model  # noqa: E402

from hands.data.cache import MEMORY  # noqa: E402
from hands.models.builtin.pose import pose_pca, sample_poses  # noqa: E402
from hands.models.camera import project  # noqa: E402
from hands.models.keypoints import KEYPOINT_PARENTS, TIP_KP21  # noqa: E402
from hands.papers.handflow.multihands import (  # noqa: E402
    MULTIHANDS_DEFAULTS,
    _build_scene,
    _config,
    _depth_ranges,
    make_annotations,
    pixel_threshold,
)
from hands.papers.handflow.synthetic import make_frames  # noqa: E402

N_ANN = 6
CONFIG = {"iterations": 25}


@pytest.fixture(scope="module")
def frames():
    """The chapter-6 synthetic data at its tiny size: 1 sequence x 2 frames x 2 views, 32 px."""
    tiny = {"image_px": 32, "n_train_sequences": 1, "n_test_sequences": 1, "frames_per_sequence": 2, "n_views": 2}
    return make_frames(tiny)["train"]


@pytest.fixture(scope="module")
def ann(frames):
    MEMORY.clear()
    return make_annotations(frames, N_ANN, CONFIG, two_hand_model(), seed=0)


def occluded_np(points, hand, depth, seg, K, tol_own=0.015, tol_other=0.0):
    """The occlusion rule of the module docstring, re-implemented: ``points (..., 21, 3)`` of hand ``hand``."""
    uv = project(points, K)
    c, r = np.rint(uv[..., 0]).astype(int), np.rint(uv[..., 1]).astype(int)
    h, w = depth.shape
    inside = (c >= 0) & (c < w) & (r >= 0) & (r < h)
    d = depth[r.clip(0, h - 1), c.clip(0, w - 1)]
    s = seg[r.clip(0, h - 1), c.clip(0, w - 1)].astype(int)
    z = points[..., 2]
    return ~inside | ((s > 0) & (s != hand + 1) & (d < z - tol_other)) | ((s == hand + 1) & (d < z - tol_own))


def pose_both(ann_params):
    """Official TwoHandModel forward of (right, left) parameters ``(M, 2, ...)`` -> keypoints, penetration."""
    model = two_hand_model()
    flip = lambda a: torch.as_tensor(np.ascontiguousarray(a[:, ::-1]), dtype=torch.float64)  # noqa: E731
    with torch.no_grad():
        out = model(**{k: flip(v) for k, v in ann_params.items()})
        return out.keypoints.numpy()[:, ::-1], model.penetration(out).numpy()


def log_likelihood(pose, left):
    comps, mean, var = pose_pca(sample_poses(20000, seed=1))
    x = pose * np.tile([1.0, -1.0, -1.0], 15) if left else pose
    c = (x - mean) @ comps.T
    return -0.5 * (c * c / var + np.log(2 * np.pi * var)).sum(-1)


def test_every_accepted_annotation_is_plausible(frames, ann):
    t = pixel_threshold(MULTIHANDS_DEFAULTS, frames.image_px)
    assert ann.accepted.shape == (len(frames), N_ANN + 1) and ann.accepted[:, 0].all()
    assert ann.accepted[:, 1:].sum() >= len(frames) * N_ANN // 2  # most slots found an annotation
    checked = 0
    for i in range(len(frames)):
        gt2d = project(frames.joints3d[i].astype(np.float64), frames.K[i].astype(np.float64))
        occ_gt = np.stack(
            [occluded_np(frames.joints3d[i, h], h, frames.depth[i], frames.seg[i], frames.K[i]) for h in range(2)]
        )
        occluded = ~frames.visible[i] & occ_gt
        fixed = ~occluded
        a = np.flatnonzero(ann.accepted[i])
        params = {k: getattr(ann, k)[i, a] for k in ("betas", "pose", "global_orient", "transl")}
        kp, pen = pose_both(params)
        np.testing.assert_allclose(kp, ann.joints3d[i, a], atol=2e-6)  # the stored joints are the parameters'
        err = np.linalg.norm(project(kp, frames.K[i].astype(np.float64)) - gt2d, axis=-1)
        assert (err[:, fixed] < t).all()  # 1. visible (fixed) joints within the threshold
        for h in range(2):  # 2. occluded joints stay occluded in the original render
            occ = occluded_np(kp[:, h], h, frames.depth[i], frames.seg[i], frames.K[i])
            assert occ[:, occluded[h]].all()
            assert (log_likelihood(params["pose"][:, h].astype(np.float64), h == 1) >= -60).all()  # 3. pose prior
        assert (pen <= 0).all()  # 4. no collision of the spheres
        checked += len(a)
    assert checked > len(frames)


def test_bone_lengths_are_preserved(frames, ann):
    j = ann.joints3d.astype(np.float64)
    child = np.arange(1, 21)
    bones = np.linalg.norm(j[..., child, :] - j[..., np.array(KEYPOINT_PARENTS)[child], :], axis=-1)
    gt = np.linalg.norm(
        frames.joints3d[..., child, :].astype(np.float64)
        - frames.joints3d[..., np.array(KEYPOINT_PARENTS)[child], :].astype(np.float64),
        axis=-1,
    )[:, None]
    kinematic = ~np.isin(child, TIP_KP21)  # the 15 bones between MANO joints: rigid
    assert np.abs(bones - gt)[..., kinematic].max() < 1e-6
    # the DIP -> tip "bone" ends on a mesh vertex skinned ~96-98 % to the DIP: it bends a little (< 2 mm)
    assert np.abs(bones - gt)[..., ~kinematic].max() < 2e-3


def test_annotations_differ_mostly_in_depth_and_occluded_fingers(frames, ann):
    acc = ann.accepted.copy()
    acc[:, 0] = False
    dz = np.abs(ann.transl[..., 2] - frames.transl[:, None, :, 2])[acc]  # (M, 2)
    assert (dz > 1e-3).any(1).mean() > 0.5  # most annotations moved a hand in depth
    rel = ann.joints3d - ann.joints3d[..., :1, :]  # root-relative: translation removed
    moved = np.linalg.norm(rel - (frames.joints3d - frames.joints3d[..., :1, :])[:, None], axis=-1)[acc]
    occluded = ~np.repeat(frames.visible[:, None], N_ANN + 1, 1)[acc]
    assert moved[occluded].max() > 5e-3  # some occluded joint was re-articulated by more than 5 mm
    # visible joints keep their place relative to the root (up to the fingertips' ~0.1 % skinning weights on
    # neighbouring fingers)
    assert moved[~occluded].max() < 2e-4
    assert (ann.betas == frames.betas[:, None]).all() and (ann.global_orient == frames.global_orient[:, None]).all()


def test_translation_ranges_reach_the_threshold(frames):
    cfg = _config(CONFIG)
    with torch.no_grad():
        scene = _build_scene(frames, two_hand_model(), cfg)
        ranges, u = _depth_ranges(scene)
    j = frames.joints3d.astype(np.float64)
    gt2d = project(j, frames.K.astype(np.float64)[:, None, None])
    fixed = scene.fixed.numpy()
    t = pixel_threshold(cfg, frames.image_px)
    for i in range(len(frames)):
        for h in range(2):
            lo, hi = ranges[i, h].numpy()
            assert lo < 0 < hi
            for edge, inside in ((lo, 0.999), (hi, 0.999), (lo, 1.01), (hi, 1.01)):
                p = j[i, h] + inside * edge * u[i, h].numpy()
                err = np.linalg.norm(project(p, frames.K[i].astype(np.float64)) - gt2d[i, h], axis=-1)[fixed[i, h]]
                assert (err.max() < t) == (inside < 1)  # inside the range within T, just beyond it not


def test_deterministic_and_cached(frames, ann, tmp_path):
    MEMORY.clear()
    again = make_annotations(frames, N_ANN, CONFIG, two_hand_model(), seed=0)
    other = make_annotations(frames, N_ANN, CONFIG, two_hand_model(), seed=1)
    for k in ("pose", "transl", "joints3d", "accepted"):
        np.testing.assert_array_equal(getattr(again, k), getattr(ann, k))
    assert not np.array_equal(other.transl, ann.transl)
    MEMORY.clear()
    first = make_annotations(frames, N_ANN, CONFIG, two_hand_model(), seed=0, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 1
    MEMORY.clear()
    loaded = make_annotations(frames, N_ANN, CONFIG, two_hand_model(), seed=0, cache_dir=tmp_path)
    assert loaded.meta.get("from_cache") and not first.meta.get("from_cache")
    for k in ("pose", "transl", "joints3d", "accepted"):
        np.testing.assert_array_equal(getattr(loaded, k), getattr(ann, k))
    assert loaded.meta["acceptance_rate"] == ann.meta["acceptance_rate"]


def test_acceptance_rate_is_reported(ann):
    m = ann.meta
    assert m["proposals"] > 0 and 0 < m["accepted"] <= m["proposals"]
    assert m["acceptance_rate"] == pytest.approx(m["accepted"] / m["proposals"])
    assert m["annotations"] == int(ann.accepted[:, 1:].sum()) and m["annotations_per_s"] > 0
    assert set(m["rejected"]) == {"2d", "occlusion", "pca", "collision"}
    assert m["pixel_threshold_px"] == pytest.approx(3.5 * 32 / 334)


def test_image_without_occlusion_changes_only_translations():
    fr = open_hands_frames(image_px=32)
    assert fr.visible.all()
    ann = make_annotations(fr, 4, {"iterations": 5}, two_hand_model(), seed=0)
    assert ann.meta["images_without_movable_finger"] == 1 and ann.meta["proposals"] == 0
    assert ann.accepted[0, 1:].any()
    assert (ann.pose == fr.pose[:, None]).all() and (ann.global_orient == fr.global_orient[:, None]).all()
    acc = ann.accepted[0, 1:]
    assert (np.abs(ann.transl[0, 1:][acc] - fr.transl[0]).max(axis=(1, 2)) > 1e-4).all()


def test_bad_input(frames):
    model = two_hand_model()
    with pytest.raises(ValueError, match="unknown config keys"):
        make_annotations(frames, 2, {"iteration": 3}, model)
    with pytest.raises(ValueError, match="non-negative integer"):
        make_annotations(frames, -1, {}, model)
    swapped = frames.subset([0])
    for k in ("betas", "global_orient", "pose", "transl"):
        setattr(swapped, k, np.ascontiguousarray(getattr(swapped, k)[:, ::-1]))
    with pytest.raises(ValueError, match="misses joints3d"):
        make_annotations(swapped, 2, {}, model)
