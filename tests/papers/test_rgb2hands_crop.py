"""Crop-based baselines of chapter 5 (``hands.papers.rgb2hands.baselines.crop``) on small real renders."""

from __future__ import annotations

import lightning as L
import numpy as np
import pytest
import torch

from hands.data.motion import MotionConfig, box_iou, default_camera, generate_motion
from hands.models.camera import project
from hands.models.keypoints import palm_length
from hands.models.two_hands import TwoHandModel
from hands.papers.rgb2hands.baselines import MethodResult
from hands.papers.rgb2hands.baselines.crop import (
    BAD_BOX,
    DETECTED,
    LOW_SCORE,
    METHOD_2D,
    METHOD_MANO,
    SUPPRESSED,
    crop_to_image,
    decode_detections,
    detection_maps,
    extract_crops,
    gt_boxes,
    image_to_crop,
    resolve_crop_config,
    train_crop_baselines,
)
from hands.papers.rgb2hands.frames import TwoHandFrames
from hands.render.two_hands import dense_features, render_two_hands

SKIN = np.array([205.0, 150.0, 120.0])


def make_frames(seed: int, regime: str, n: int = 6, px: int = 64, sequence: int = 0) -> TwoHandFrames:
    """``n`` frames of one generated motion rendered at ``px``: skin-coloured hands (shaded by the dense
    features) over uniform noise."""
    cam = default_camera().resized(px, px)
    motion = generate_motion(seed, MotionConfig(n_frames=n, regime=regime), cam)
    model = TwoHandModel()
    faces = (model.left.faces.numpy(), model.right.faces.numpy())
    feats = dense_features(model.right)
    rng = np.random.default_rng(seed)
    kp3 = motion.keypoints
    palm = palm_length(kp3)  # (n, 2)
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("rgb", "seg", "dense", "intra", "inter", "depth")}
    for t in range(n):
        maps = render_two_hands(motion.vertices[t], faces, cam.K, px, px, feats, kp3[t, :, 0])
        fg = maps.seg > 0
        hand = np.clip(maps.seg.astype(int) - 1, 0, 1)
        shade = (0.55 + 0.45 * maps.dense[..., :1]) * SKIN
        rgb = np.where(fg[..., None], shade, rng.uniform(0, 255, (px, px, 3)))
        out["rgb"].append(np.clip(rgb, 0, 255).astype(np.uint8))
        out["seg"].append(maps.seg)
        out["dense"].append(maps.dense.astype(np.float32))
        out["intra"].append(np.where(fg, maps.rel_depth_m / palm[t][hand], 0).astype(np.float32))
        out["inter"].append(np.where(fg, maps.inter_m / palm[t][hand], 0).astype(np.float32))
        out["depth"].append(maps.depth.astype(np.float32))
    kp2 = cam.project(kp3)
    lo, hi = kp2.min(axis=2), kp2.max(axis=2)
    return TwoHandFrames(
        **{k: np.stack(v) for k, v in out.items()},
        label_mask=np.ones((n, px, px), dtype=bool),
        K=np.broadcast_to(cam.K, (n, 3, 3)).copy(),
        keypoints3d=kp3,
        keypoints2d=kp2,
        occluded=np.zeros((n, 2, 21), dtype=bool),
        heat_sigma=(0.07 * (hi - lo).max(axis=-1)).astype(np.float32),
        betas=np.broadcast_to(motion.betas, (n, *motion.betas.shape)).copy(),
        pose=motion.pose,
        global_orient=motion.global_orient,
        transl=motion.transl,
        palm=palm,
        sequence=np.full(n, sequence, dtype=np.int64),
        frame=np.arange(n, dtype=np.int64),
        annotated=np.arange(n) % 5 == 0,
    )


@pytest.fixture(scope="module")
def frames() -> TwoHandFrames:
    return TwoHandFrames.concatenate([make_frames(3, "tzionas", sequence=0), make_frames(4, "rgb2hands", sequence=1)])


def _trainer(**kw):
    return L.Trainer(
        accelerator="cpu", devices=1, logger=False, enable_checkpointing=False, enable_progress_bar=False,
        enable_model_summary=False, **kw,
    )  # fmt: skip


@pytest.fixture(scope="module")
def trained(frames):
    steps = 30
    config = {
        "det_width": 8, "det_steps": steps, "det_batch": 6, "kp_width": 8, "kp_steps": steps, "kp_batch": 12,
        "mano_width": 8, "mano_steps": steps, "mano_batch": 12, "crop_px": 32,
    }  # fmt: skip
    torch.manual_seed(0)
    return train_crop_baselines(config, {"synthetic": frames}, _trainer)


def test_crop_flip_round_trip_and_sampling():
    rng = np.random.default_rng(0)
    box = np.array([[30.0, 20.0, 24.0], [10.0, 40.0, 12.0]])
    flip = np.array([True, False])
    uv = box[:, None, :2] + rng.uniform(-10, 10, (2, 21, 2))
    ab = image_to_crop(uv, box, flip, 32)
    np.testing.assert_allclose(crop_to_image(ab, box, flip, 32), uv, atol=1e-9)
    # the left (flipped) crop mirrors: a point right of the box centre lands left of the crop centre
    right_of = np.array([[[box[0, 0] + 5.0, box[0, 1]]]])
    assert image_to_crop(right_of, box[:1], flip[:1], 32)[0, 0, 0] < 15.5
    # the sampled crop agrees with the mapping: a bright dot at a keypoint is brightest where the keypoint maps
    img = torch.zeros(2, 3, 64, 64)
    dots = np.array([[36, 22], [8, 43]])
    for i, (u, v) in enumerate(dots):
        img[i, :, v, u] = 1.0
    crops = extract_crops(img, torch.tensor(box, dtype=torch.float32), torch.tensor(flip), 32)
    want = image_to_crop(dots[:, None].astype(float), box, flip, 32)[:, 0]
    for i in range(2):
        r, c = np.unravel_index(int(crops[i, 0].argmax()), (32, 32))
        assert abs(c - want[i, 0]) <= 1.0 and abs(r - want[i, 1]) <= 1.0
    # torch and numpy give the same mapping
    ab_t = image_to_crop(torch.tensor(uv), torch.tensor(box), torch.tensor(flip), 32)
    np.testing.assert_allclose(ab_t.numpy(), ab, atol=1e-9)


def test_detection_rule_on_true_maps(frames):
    c = resolve_crop_config({"det_nms_iou": 0.2})  # the fixture's box IoUs: tzionas 0.16, rgb2hands 0.25
    centre, size = gt_boxes(frames.keypoints2d)
    maps = detection_maps(centre, size, frames.size)
    det = decode_detections(maps, frames.size, c)
    # boxes overlapping by more than det_nms_iou are one hand (the rgb2hands frames here), the others are kept
    sq = np.concatenate([centre - size[..., None] / 2, centre + size[..., None] / 2], axis=-1)
    merged = box_iou(sq[:, 0], sq[:, 1]) > c["det_nms_iou"]
    assert merged.any() and not merged.all()
    np.testing.assert_array_equal(det.missed, merged)
    np.testing.assert_array_equal((det.status == SUPPRESSED).any(axis=1), merged)
    found = det.detected
    np.testing.assert_allclose(det.centre[found], centre[found], atol=1e-3)  # each box on its own side
    np.testing.assert_allclose(det.size[found], size[found], rtol=1e-5)
    np.testing.assert_allclose(det.score[found], 1.0)
    assert np.isnan(det.centre[~found]).all()
    # a hand that is absent (no heat) is not detected, and its frame is missed
    absent = centre.copy()
    absent[0, 1] = np.nan
    d2 = decode_detections(detection_maps(absent, size, frames.size), frames.size, c)
    assert d2.status[0].tolist() == [DETECTED, LOW_SCORE] and d2.missed[0]
    np.testing.assert_allclose(d2.centre[0, 0], centre[0, 0], atol=1e-3)


def test_detection_rule_overlap_sanity_handedness():
    c = resolve_crop_config({"det_nms_iou": 0.5, "det_max_size": 0.7})
    hw = (64, 64)
    centre = np.array(
        [
            [[20.0, 30.0], [44.0, 30.0]],  # apart: both found
            [[30.0, 30.0], [40.0, 30.0]],  # boxes of 40 px, IoU 0.6: one hand (the weaker left is dropped)
            [[20.0, 20.0], [40.0, 40.0]],  # the right box is too large (50 px > 0.7 x 64)
            [[30.0, 30.0], [31.0, 30.0]],  # the same cell: one peak, the other hand is not found at all
            [[48.0, 30.0], [16.0, 30.0]],  # crossed hands: the side comes from the handedness, not the position
        ]
    )
    size = np.array([[16.0, 16.0], [40.0, 40.0], [16.0, 50.0], [16.0, 16.0], [16.0, 16.0]])
    maps = detection_maps(centre, size, hw)
    maps["heat"][1] *= np.where(maps["left"][1] > 0.5, 0.9, 1.0)
    det = decode_detections(maps, hw, c)
    assert det.status.tolist() == [
        [DETECTED, DETECTED], [SUPPRESSED, DETECTED], [DETECTED, BAD_BOX], [DETECTED, LOW_SCORE],
        [DETECTED, DETECTED],
    ]  # fmt: skip
    np.testing.assert_array_equal(det.missed, [False, True, True, True, False])
    np.testing.assert_allclose(det.centre[4], centre[4], atol=1e-3)
    np.testing.assert_allclose(det.centre[1, 1], centre[1, 1], atol=1e-3)


def test_config_errors():
    with pytest.raises(ValueError, match="unknown config key"):
        resolve_crop_config({"crop_size": 32})
    with pytest.raises(ValueError, match="crop_px"):
        resolve_crop_config({"crop_px": 30})


def test_training_lowers_each_loss(trained):
    assert set(trained.history) == {"det", "kp", "mano"}
    for kind, hist in trained.history.items():
        assert len(hist) == 30, kind
        assert np.mean(hist[-5:]) < 0.9 * np.mean(hist[:5]), (kind, hist[:5], hist[-5:])
        assert trained.train_seconds[kind] > 0


def test_predict_outputs(trained, frames):
    baselines = trained
    baselines.config.update(det_conf=1e-3, det_nms_iou=1.0, det_min_size=0.0, det_max_size=10.0)
    out = baselines.predict(frames)
    n = len(frames)
    assert set(out) == {METHOD_MANO, METHOD_2D}
    for res in out.values():
        assert isinstance(res, MethodResult)
        assert res.keypoints3d.shape == (n, 2, 21, 3) and res.keypoints2d.shape == (n, 2, 21, 2)
        assert res.missed.dtype == bool and res.runtime_ms.shape == (n,)
        assert (res.runtime_ms > 0).all() and (res.runtime_ms >= res.params["detect_ms"]).all()
    heat, mano = out[METHOD_2D], out[METHOD_MANO]
    np.testing.assert_array_equal(heat.missed, mano.missed)
    ok = ~mano.missed
    assert ok.sum() >= n // 2  # permissive thresholds: the box is taken wherever the peak is
    assert np.isnan(heat.keypoints3d).all()
    assert np.isfinite(heat.keypoints2d[ok]).all() and np.isnan(heat.keypoints2d[~ok]).all()
    assert np.isfinite(mano.keypoints3d[ok]).all() and np.isfinite(mano.keypoints2d[ok]).all()
    assert np.isnan(mano.keypoints3d[~ok]).all()
    assert (mano.keypoints3d[ok][..., 2] > 0).all()
    # the centroid is placed on the ray of the weak-perspective centroid: it projects onto the 2-D mean
    cen = mano.params["centroid"][ok]
    np.testing.assert_allclose(project(cen, frames.K[ok][:, None]), mano.keypoints2d[ok].mean(axis=2), atol=1e-3)
    # the 2-D outputs land near the hands (in the image, around the detected box)
    box = mano.params["box"][ok]
    dist = np.abs(heat.keypoints2d[ok] - box[:, :, None, :2]).max(axis=-1)
    assert (dist <= box[:, :, None, 2] * 0.75 + 1).all()


def test_untrained_detector_misses_frames(trained, frames):
    """With the default (strict) thresholds a barely trained detector misses frames; missed frames have NaN
    outputs and cost the detection only."""
    import copy

    strict = copy.copy(trained)
    strict.config = resolve_crop_config({**{k: trained.config[k] for k in trained.config}, "det_conf": 0.999})
    out = strict.predict(frames.subset(np.arange(3)))
    res = out[METHOD_MANO]
    assert res.missed.all()
    assert np.isnan(res.keypoints2d).all() and np.isnan(res.keypoints3d).all()
    np.testing.assert_allclose(res.runtime_ms, res.params["detect_ms"])


def test_save_and_load_round_trip(tmp_path, trained, frames):
    """A saved, reloaded CropBaselines predicts exactly what the trained one does; a corrupt file is one line."""
    from hands.errors import HandsError
    from hands.papers.rgb2hands.baselines.crop import load_crop_baselines, save_crop_baselines

    path = save_crop_baselines(trained, tmp_path / "crop.pt")
    again = load_crop_baselines(path)
    a, b = trained.predict(frames), again.predict(frames)
    for name in a:
        np.testing.assert_array_equal(a[name].missed, b[name].missed)
        np.testing.assert_allclose(a[name].keypoints2d, b[name].keypoints2d, equal_nan=True)
        np.testing.assert_allclose(a[name].keypoints3d, b[name].keypoints3d, equal_nan=True)
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(HandsError, match="bad.pt: not a crop-baselines checkpoint"):
        load_crop_baselines(tmp_path / "bad.pt")
