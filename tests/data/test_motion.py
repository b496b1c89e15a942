"""Two-hand motion: deterministic, smooth, interpenetration-free, in view, and the two regimes' overlap differs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hands.data.motion import (
    REGIMES,
    MotionConfig,
    TwoHandMotion,
    box_iou,
    default_camera,
    generate_motion,
    generate_motions,
    hand_boxes,
    iou_exceedance,
    left_right_iou,
    smooth_track,
)
from hands.errors import HandsError
from hands.models.rotations import axis_angle_to_matrix
from hands.models.two_hands import TwoHandModel

N_FRAMES = 40
N_SEQ = 3
# Bounds at 30 fps. Generated motions reach about half of each (pose 0.11 rad/frame, 0.024 rad/frame^2; translation
# 16 mm/frame, 8 mm/frame^2; root 0.25 rad/frame); the raw keyframe tracks break them (see the jump test).
MAX_POSE_VEL = 0.2  # rad / frame (6 rad/s)
MAX_POSE_ACC = 0.05  # rad / frame^2
MAX_TRANSL_VEL = 0.03  # m / frame (0.9 m/s)
MAX_TRANSL_ACC = 0.015  # m / frame^2
MAX_ROOT_VEL = 0.35  # rad / frame


@pytest.fixture(scope="module")
def motions() -> dict[str, list]:
    return {r: generate_motions(N_SEQ, seed=11, config=MotionConfig(regime=r, n_frames=N_FRAMES)) for r in REGIMES}


def _smoothness(pose: np.ndarray, transl: np.ndarray, orient: np.ndarray) -> dict[str, float]:
    r = axis_angle_to_matrix(torch.as_tensor(orient)).numpy()
    rel = np.einsum("tsji,tsjk->tsik", r[:-1], r[1:])
    root = np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1))
    return {
        "pose_vel": float(np.abs(np.diff(pose, axis=0)).max()),
        "pose_acc": float(np.abs(np.diff(pose, 2, axis=0)).max()),
        "transl_vel": float(np.linalg.norm(np.diff(transl, axis=0), axis=-1).max()),
        "transl_acc": float(np.linalg.norm(np.diff(transl, 2, axis=0), axis=-1).max()),
        "root_vel": float(root.max()),
    }


def _smooth_enough(s: dict[str, float]) -> bool:
    return (
        s["pose_vel"] <= MAX_POSE_VEL
        and s["pose_acc"] <= MAX_POSE_ACC
        and s["transl_vel"] <= MAX_TRANSL_VEL
        and s["transl_acc"] <= MAX_TRANSL_ACC
        and s["root_vel"] <= MAX_ROOT_VEL
    )


def test_same_seed_same_arrays_other_seed_other_arrays():
    cfg = MotionConfig(regime="rgb2hands", n_frames=12)
    a, b, c = generate_motion(3, cfg), generate_motion(3, cfg), generate_motion(4, cfg)
    for name in ("betas", "pose", "global_orient", "transl", "vertices", "keypoints", "penetration"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert not np.allclose(getattr(a, name), getattr(c, name)), name
    # the regime is part of the stream: same seed, other regime, other motion
    d = generate_motion(3, MotionConfig(regime="tzionas", n_frames=12))
    assert not np.allclose(a.transl, d.transl)
    assert cfg.fingerprint()["generator"] and cfg.fingerprint()["regime"] == "rgb2hands"


def test_arrays_round_trip(motions, tmp_path):
    from hands.data.cache import read_npz, write_npz

    m = motions["rgb2hands"][1]
    write_npz(tmp_path / "m.npz", m.to_arrays(), "fp")
    back = TwoHandMotion.from_arrays(read_npz(tmp_path / "m.npz", m.to_arrays()))
    assert back.config == m.config and back.camera == m.camera and back.seed == m.seed
    assert (back.attempts, back.repair_passes) == (m.attempts, m.repair_passes)
    for name in TwoHandMotion.ARRAY_NAMES:
        assert np.array_equal(getattr(back, name), getattr(m, name)), name


def test_shapes_dtypes_units(motions):
    m = motions["rgb2hands"][0]
    v = TwoHandModel().right.n_vertices
    assert m.n_frames == N_FRAMES and m.betas.shape == (2, 10)
    # one person: the two hands' shapes are close but not equal, and people differ
    assert 0 < np.abs(m.betas[0] - m.betas[1]).max() < 0.6
    assert np.abs(motions["rgb2hands"][1].betas - m.betas).max() > 0.5
    assert m.pose.shape == (N_FRAMES, 2, 45) and m.global_orient.shape == (N_FRAMES, 2, 3)
    assert m.transl.shape == (N_FRAMES, 2, 3) and m.penetration.shape == (N_FRAMES,)
    assert m.vertices.shape == (N_FRAMES, 2, v, 3) and m.keypoints.shape == (N_FRAMES, 2, 21, 3)
    assert all(getattr(m, k).dtype == np.float64 for k in ("pose", "transl", "vertices", "keypoints"))
    # metres: the hands are half a metre to a metre in front of the camera, the hand ~0.2 m long
    assert np.all((m.keypoints[..., 2] > 0.3) & (m.keypoints[..., 2] < 1.0))
    length = np.linalg.norm(m.keypoints[:, :, 12] - m.keypoints[:, :, 0], axis=-1)
    assert np.all((length > 0.1) & (length < 0.25))


def test_motions_are_smooth(motions):
    for regime, ms in motions.items():
        for m in ms:
            s = _smoothness(m.pose, m.transl, m.global_orient)
            assert _smooth_enough(s), (regime, m.seed, s)
            kp_vel = np.linalg.norm(np.diff(m.keypoints, axis=0), axis=-1).max()
            assert kp_vel < 0.04, (regime, m.seed, kp_vel)  # no keypoint moves more than 4 cm between frames


def test_the_smoothness_check_catches_a_jump(motions):
    m = motions["tzionas"][0]
    jumped = m.transl.copy()
    jumped[N_FRAMES // 2 :, 1] += np.array([0.05, 0.0, 0.0])  # the right hand jumps by 5 cm
    assert not _smooth_enough(_smoothness(m.pose, jumped, m.global_orient))
    pose = m.pose.copy()
    pose[N_FRAMES // 2 :, 0, 3] += 0.5  # one joint snaps by 0.5 rad
    assert not _smooth_enough(_smoothness(pose, m.transl, m.global_orient))


def test_no_frame_interpenetrates_by_an_independent_recomputation(motions):
    model = TwoHandModel(dtype=torch.float64)
    for ms in motions.values():
        for m in ms:
            t = m.n_frames
            out = model(
                betas=torch.as_tensor(m.betas)[None].expand(t, -1, -1),
                pose=torch.as_tensor(m.pose),
                global_orient=torch.as_tensor(m.global_orient),
                transl=torch.as_tensor(m.transl),
            )
            pen = model.penetration(out).detach().numpy()
            assert np.all(pen <= 0), (m.seed, pen.max())
            assert np.allclose(pen, m.penetration, atol=1e-12)
            assert np.allclose(out.vertices.detach().numpy(), m.vertices, atol=1e-12)


def test_fingers_seldom_pass_through_each_other(motions):
    v = np.concatenate([m.self_penetration.ravel() for ms in motions.values() for m in ms])
    assert v.shape == (2 * N_SEQ * N_FRAMES * 2,)
    assert np.mean(v > 0) < 0.1 and v.max() < 0.015, (np.mean(v > 0), v.max())


def test_repair_is_what_makes_rgb2hands_interpenetration_free(motions):
    # strong interaction needs repair: some frames were pushed apart and end in contact (sphere gap < 5 mm)
    ms = motions["rgb2hands"]
    assert sum(int(m.repaired_frames.sum()) for m in ms) > 0
    assert all(m.repair_passes > 0 for m in ms if m.repaired_frames.any())
    gaps = np.concatenate([-m.penetration for m in ms])
    assert np.mean(gaps < 0.005) > 0.1, np.mean(gaps < 0.005)


def test_hands_stay_in_view(motions):
    cam = default_camera()
    for ms in motions.values():
        for m in ms:
            uv = m.project()
            assert np.all(m.vertices[..., 2] > 0.1)
            assert np.all(uv >= 0) and np.all(uv[..., 0] <= cam.width - 1) and np.all(uv[..., 1] <= cam.height - 1)


def test_regimes_differ_in_overlap_as_intended(motions):
    iou = {r: np.concatenate([left_right_iou(m) for m in ms]) for r, ms in motions.items()}
    assert np.median(iou["tzionas"]) < 0.05, np.median(iou["tzionas"])
    assert np.median(iou["rgb2hands"]) > np.median(iou["tzionas"]) + 0.15, {r: np.median(v) for r, v in iou.items()}
    # Fig. 5.6: at every threshold at least as many rgb2hands frames exceed it, and clearly more at 0.2
    thr = np.linspace(0.0, 0.8, 9)
    ex = {r: iou_exceedance(v, thr) for r, v in iou.items()}
    assert np.all(ex["rgb2hands"] >= ex["tzionas"]) and ex["rgb2hands"][2] > ex["tzionas"][2] + 0.3, ex
    # tzionas keeps the person's left hand on the image's right; rgb2hands also crosses them over
    cross = {
        r: np.mean([np.mean(m.keypoints[:, 0, 9, 0] < m.keypoints[:, 1, 9, 0]) for m in ms])
        for r, ms in motions.items()
    }
    assert cross["tzionas"] == 0.0
    kp_iou = np.concatenate([left_right_iou(m, points="keypoints") for m in motions["rgb2hands"]])
    assert np.median(kp_iou) > 0.05


def test_rgb2hands_hands_occlude_each_other():
    # over a longer sequence, some frames cross the hands over or put one in front of the other in the image
    ms = generate_motions(2, seed=5, config=MotionConfig(regime="rgb2hands", n_frames=60))
    crossed = np.concatenate([m.keypoints[:, 0, 9, 0] < m.keypoints[:, 1, 9, 0] for m in ms])
    overlap = np.concatenate([left_right_iou(m) for m in ms]) > 0.3
    assert crossed.any() or overlap.mean() > 0.2


def test_boxes_iou_and_exceedance():
    uv = np.array([[[0.0, 0.0], [2.0, 1.0], [1.0, 2.0]]])
    assert np.array_equal(hand_boxes(uv), [[0.0, 0.0, 2.0, 2.0]])
    a, b = np.array([0.0, 0, 2, 2]), np.array([1.0, 0, 3, 2])
    assert float(box_iou(a, b)) == pytest.approx(1 / 3)
    assert float(box_iou(a, a + 10)) == 0.0 and float(box_iou(a, a)) == 1.0
    assert np.allclose(iou_exceedance(np.array([0.0, 0.1, 0.5, 0.9]), np.array([0.0, 0.5])), [0.75, 0.25])
    with pytest.raises(ValueError):
        hand_boxes(np.zeros(3))


def test_smooth_track_is_a_convex_smoother():
    rng = np.random.default_rng(0)
    x = np.repeat(rng.uniform(-1, 1, (6, 3)), 10, axis=0)  # piecewise constant keyframes
    y = smooth_track(x, tau=3.0)
    assert np.array_equal(y[0], x[0])  # starts at rest at the first target
    assert np.all(y >= x.min(0) - 1e-12) and np.all(y <= x.max(0) + 1e-12)  # never leaves the targets' range
    # velocity bound of the module docs: range of the targets x peak of the impulse response (~0.22 / tau)
    impulse = np.diff(smooth_track(np.r_[np.zeros(1), np.ones(80)][:, None], tau=3.0)[:, 0]).max()
    assert 0.2 / 3.0 < impulse < 0.25 / 3.0
    assert np.all(np.abs(np.diff(y, axis=0)).max(0) <= np.ptp(x, axis=0) * impulse + 1e-12)
    assert np.abs(np.diff(x, axis=0)).max() > 10 * np.abs(np.diff(y, axis=0)).max()


def test_bad_input_is_one_clear_error():
    with pytest.raises(HandsError, match="regime"):
        MotionConfig(regime="freihand")
    with pytest.raises(HandsError, match="n_frames"):
        MotionConfig(n_frames=1)
    with pytest.raises(HandsError, match="seed"):
        generate_motion(-1, MotionConfig(n_frames=4))
    with pytest.raises(ValueError, match="points"):
        left_right_iou(generate_motion(0, MotionConfig(n_frames=3)), points="joints")
