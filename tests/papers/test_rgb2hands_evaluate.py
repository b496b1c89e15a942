"""Chapter-5 evaluation (5.6.1): what is scored, alignment without rotation, missed frames, curves."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from hands.data.motion import MotionConfig, default_camera, generate_motion
from hands.papers.rgb2hands import evaluate as ev
from hands.papers.rgb2hands.frames import INTERIOR_14, TwoHandFrames


@dataclass
class Result:
    keypoints3d: np.ndarray
    keypoints2d: np.ndarray
    missed: np.ndarray
    runtime_ms: np.ndarray


@pytest.fixture(scope="module")
def frames() -> TwoHandFrames:
    """Ten frames of a real motion (no images needed: the evaluation reads keypoints, occlusion and flags)."""
    motion = generate_motion(3, MotionConfig(n_frames=10))
    cam = default_camera().resized(64, 64)
    n = motion.n_frames
    kp3 = motion.keypoints.astype(np.float64)
    kp2 = cam.project(kp3)
    rng = np.random.default_rng(0)
    occluded = rng.random((n, 2, 21)) < 0.3
    z = np.zeros
    return TwoHandFrames(
        rgb=z((n, 64, 64, 3), np.uint8),
        seg=z((n, 64, 64), np.uint8),
        dense=z((n, 64, 64, 3), np.float32),
        intra=z((n, 64, 64), np.float32),
        inter=z((n, 64, 64), np.float32),
        label_mask=np.ones((n, 64, 64), bool),
        depth=z((n, 64, 64), np.float32),
        K=np.repeat(cam.K[None], n, 0),
        keypoints3d=kp3,
        keypoints2d=kp2,
        occluded=occluded,
        heat_sigma=np.ones((n, 2), np.float32),
        betas=np.repeat(motion.betas[None], n, 0),
        pose=motion.pose,
        global_orient=motion.global_orient,
        transl=motion.transl,
        palm=np.full((n, 2), 0.09),
        sequence=z(n, np.int64),
        frame=np.arange(n),
        annotated=np.arange(n) % 5 == 0,
    )


def _perfect(frames: TwoHandFrames) -> Result:
    n = len(frames)
    return Result(frames.keypoints3d.copy(), frames.keypoints2d.copy(), np.zeros(n, bool), np.full(n, 5.0))


def test_perfect_prediction_scores_zero_and_full_curves(frames):
    m, curves = ev.score(_perfect(frames), frames, "x", True, 40.0, 80.0)
    assert m["x_2d_px"] == pytest.approx(0.0, abs=1e-9) and m["x_3d_mm"] == pytest.approx(0.0, abs=1e-6)
    assert m["x_missed"] == 0 and m["x_frames"] == 2 and m["x_runtime_ms"] == 5.0
    for name in ("pck2d", "pcf2d", "pck3d", "pcf3d"):
        assert curves[f"x_{name}"][1][0] == 100.0 and m[f"x_{name}_auc"] == pytest.approx(1.0)


def test_3d_error_ignores_one_scale_and_translation_for_both_hands_but_not_a_rotation(frames):
    res = _perfect(frames)
    res.keypoints3d = 1.3 * frames.keypoints3d + np.array([0.05, -0.02, 0.3])  # depth/scale ambiguity: free
    m, _ = ev.score(res, frames, "x", True, 40.0, 80.0)
    assert m["x_3d_mm"] == pytest.approx(0.0, abs=1e-6)
    # moving ONE hand relative to the other is an error (the alignment is shared by both hands)
    shifted = frames.keypoints3d.copy()
    shifted[:, 0] += np.array([0.0, 0.0, 0.02])
    res.keypoints3d = shifted
    m, _ = ev.score(res, frames, "x", True, 40.0, 80.0)
    assert m["x_3d_mm"] > 3.0
    # a rotation is not aligned away
    a = np.deg2rad(20.0)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    centre = frames.keypoints3d.mean(axis=(1, 2), keepdims=True)
    res.keypoints3d = (frames.keypoints3d - centre) @ rot.T + centre
    m, _ = ev.score(res, frames, "x", True, 40.0, 80.0)
    assert m["x_3d_mm"] > 5.0


def test_only_annotated_frames_interior_joints_and_visibility_rules(frames):
    res = _perfect(frames)
    not_scored = [k for k in range(21) if k not in INTERIOR_14]
    res.keypoints2d[:, :, not_scored] += 50.0  # wrist, thumb CMC and tips are not scored
    res.keypoints2d[~frames.annotated] += 50.0  # nor are frames without annotation
    m, _ = ev.score(res, frames, "x", True, 40.0, 80.0)
    assert m["x_2d_px"] == pytest.approx(0.0, abs=1e-9)
    # an error on the occluded joints only counts where occluded joints are annotated (RGB2HANDS-like)
    res = _perfect(frames)
    res.keypoints2d[frames.occluded] += 3.0
    with_occ, _ = ev.score(res, frames, "x", True, 40.0, 80.0)
    visible_only, _ = ev.score(res, frames, "x", False, 40.0, 80.0)
    assert visible_only["x_2d_px"] == pytest.approx(0.0, abs=1e-9)
    assert with_occ["x_2d_px"] > 0.5
    # the 256-px column rescales pixels of the 64-px frames
    assert with_occ["x_2d_px_256"] == pytest.approx(4.0 * with_occ["x_2d_px"])


def test_missed_frames_are_counted_left_out_of_means_and_wrong_in_curves(frames):
    res = _perfect(frames)
    ann = np.flatnonzero(frames.annotated)
    res.missed[ann[0]] = True
    res.keypoints2d[ann[0]] = np.nan
    res.keypoints3d[ann[0]] = np.nan
    m, curves = ev.score(res, frames, "x", True, 40.0, 80.0)
    assert m["x_missed"] == 1 and m["x_2d_px"] == pytest.approx(0.0, abs=1e-9)
    assert m["x_3d_mm"] == pytest.approx(0.0, abs=1e-6)
    assert curves["x_pcf2d"][1][-1] == pytest.approx(50.0)  # 1 of 2 scored frames is never correct


def test_a_2d_only_method_has_no_3d_metrics(frames):
    res = _perfect(frames)
    res.keypoints3d[:] = np.nan
    m, curves = ev.score(res, frames, "x", True, 40.0, 80.0)
    assert m["x_3d_mm"] is None and m["x_pck3d_auc"] is None and "x_pck3d" not in curves
    assert m["x_pck2d_auc"] == pytest.approx(1.0)


def test_a_method_that_misses_every_frame_has_undefined_errors(frames):
    res = _perfect(frames)
    res.missed[:] = True
    res.keypoints2d[:] = np.nan
    res.keypoints3d[:] = np.nan
    m, curves = ev.score(res, frames, "x", True, 40.0, 80.0)
    assert m["x_2d_px"] is None and m["x_2d_px_256"] is None and m["x_3d_mm"] is None
    assert m["x_missed"] == 2 and m["x_pck2d_auc"] == 0.0 and curves["x_pcf2d"][1].max() == 0.0
