"""Chapter-5 data: synthetic and real-like two-hand frames, the data sets and their cache, the user format."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hands.data.cache import MEMORY
from hands.data.motion import MotionConfig, default_camera, generate_motion, left_right_iou
from hands.errors import HandsError
from hands.models.camera import project
from hands.models.keypoints import palm_length
from hands.papers.rgb2hands import reallike, synthetic, userdata
from hands.papers.rgb2hands.figures import frame_ious, iou_figure, preview_figure
from hands.papers.rgb2hands.frames import INTERIOR_14, TwoHandFrames
from hands.render.two_hands import render_two_hands

PX = 32
SEED = 3


@pytest.fixture(scope="module")
def syn() -> TwoHandFrames:
    return synthetic.generate_synthetic(2, 5, PX, SEED)


@pytest.fixture(scope="module")
def real() -> tuple[TwoHandFrames, reallike.RealLikeTruth]:
    return reallike.generate_reallike(2, 6, 64, SEED, return_truth=True)


def _motions(frames_seed: int, n_seq: int, n_frames: int, px: int, regimes=("tzionas", "rgb2hands")):
    cam = default_camera().resized(px, px)
    cfgs = [MotionConfig(regime=regimes[i % len(regimes)], n_frames=n_frames) for i in range(n_seq)]
    return [generate_motion(frames_seed * 100003 + i, cfg, cam) for i, cfg in enumerate(cfgs)]


EXPECTED = {  # field: (shape with N, H, W, K symbolic, dtype)
    "rgb": (("N", "H", "W", 3), np.uint8),
    "seg": (("N", "H", "W"), np.uint8),
    "dense": (("N", "H", "W", 3), np.float32),
    "intra": (("N", "H", "W"), np.float32),
    "inter": (("N", "H", "W"), np.float32),
    "label_mask": (("N", "H", "W"), np.bool_),
    "depth": (("N", "H", "W"), np.float32),
    "K": (("N", 3, 3), np.float64),
    "keypoints3d": (("N", 2, 21, 3), np.float64),
    "keypoints2d": (("N", 2, 21, 2), np.float64),
    "occluded": (("N", 2, 21), np.bool_),
    "heat_sigma": (("N", 2), np.float32),
    "betas": (("N", 2, "K"), np.float64),
    "pose": (("N", 2, 45), np.float64),
    "global_orient": (("N", 2, 3), np.float64),
    "transl": (("N", 2, 3), np.float64),
    "palm": (("N", 2), np.float64),
    "sequence": (("N",), np.int64),
    "frame": (("N",), np.int64),
    "annotated": (("N",), np.bool_),
}


def _check_fields(frames: TwoHandFrames, n: int, px: int) -> None:
    sizes = {"N": n, "H": px, "W": px, "K": 10}
    arrays = frames.to_arrays()
    assert set(arrays) == set(EXPECTED)
    for name, (shape, dtype) in EXPECTED.items():
        a = arrays[name]
        assert a.shape == tuple(sizes.get(s, s) for s in shape), name
        assert a.dtype == dtype, name


def test_fields_shapes_dtypes_and_values(syn, real):
    _check_fields(syn, 10, PX)
    _check_fields(real[0], 12, 64)
    for f, true_seg in ((syn, syn.seg), (real[0], real[1].seg)):
        assert set(np.unique(f.seg)) <= {0, 1, 2}
        bg = f.seg == 0
        assert np.all(f.dense[bg] == 0) and np.all(f.intra[bg] == 0) and np.all(f.inter[bg] == 0)
        assert f.dense.min() >= 0 and f.dense.max() <= 1
        np.testing.assert_array_equal(f.sequence, np.repeat([0, 1], len(f) // 2))
        np.testing.assert_array_equal(f.annotated, f.frame % 5 == 0)
        np.testing.assert_allclose(f.palm, palm_length(f.keypoints3d))
        np.testing.assert_allclose(f.keypoints2d, project(f.keypoints3d, f.K[0]))
        assert np.all(f.depth[true_seg == 0] == 0) and np.all(f.depth >= 0)  # the depth sees the true hands
        assert np.all(np.abs(f.depth[f.depth > 0] - f.keypoints3d[..., 2].mean()) < 0.2)
    assert syn.label_mask.all()
    np.testing.assert_allclose(syn.K[0], default_camera().resized(PX, PX).K)


def test_same_seed_same_arrays_other_seed_differs(syn):
    again = synthetic.generate_synthetic(2, 5, PX, SEED)
    for name, a in syn.to_arrays().items():
        np.testing.assert_array_equal(a, getattr(again, name), err_msg=name)
    other = synthetic.generate_synthetic(1, 5, PX, SEED + 1)
    assert not np.array_equal(other.rgb, syn.rgb[:5])


def _dilate(mask: np.ndarray) -> np.ndarray:
    """3x3 dilation of a 2-D bool mask."""
    p = np.pad(mask, 1)
    h, w = mask.shape
    return np.any([p[dy : dy + h, dx : dx + w] for dy in range(3) for dx in range(3)], axis=0)


def test_labels_agree_with_the_motion_and_its_projection(syn):
    motions = _motions(SEED, 2, 5, PX)
    kp = np.concatenate([m.keypoints for m in motions])
    verts = np.concatenate([m.vertices for m in motions])
    np.testing.assert_allclose(syn.keypoints3d, kp)
    np.testing.assert_allclose(syn.betas[0], motions[0].betas)
    np.testing.assert_allclose(syn.pose[5:], motions[1].pose)
    K = syn.K[0]
    uv = project(verts, K)  # (N, 2, V, 2)
    cols, rows = np.rint(uv[..., 0]).astype(int), np.rint(uv[..., 1]).astype(int)
    for i in range(len(syn)):
        for h in range(2):
            # every pixel labelled hand h is within one pixel of a projected vertex of hand h
            hit = np.zeros((PX, PX), bool)
            hit[rows[i, h], cols[i, h]] = True
            assert np.all(_dilate(hit)[syn.seg[i] == h + 1])
            # and every projected vertex is within one pixel of a hand pixel (of either hand: occlusion)
            assert np.all(_dilate(syn.seg[i] > 0)[rows[i, h], cols[i, h]])
            # heatmap radius: 0.07 x the longer edge of the tight box of the projected vertices (5.4.1)
            edge = (uv[i, h].max(axis=0) - uv[i, h].min(axis=0)).max()
            assert syn.heat_sigma[i, h] == pytest.approx(0.07 * edge, rel=1e-5)
    # intra / inter are normalised by the pixel's own palm length
    i = 0
    for h in range(2):
        m = syn.seg[i] == h + 1
        np.testing.assert_allclose(
            syn.inter[i][m], (kp[i, h, 0, 2] - kp[i, 1 - h, 0, 2]) / syn.palm[i, h], rtol=1e-5, atol=1e-6
        )
        assert np.all(np.abs(syn.intra[i][m]) < 2.0)


def _posed(model, left_transl):
    from hands.data.motion import _orientation_matrices
    from hands.models.rotations import matrix_to_axis_angle

    rot = np.stack([_orientation_matrices(np.zeros((1, 3)), s)[0] for s in ("left", "right")])
    go = matrix_to_axis_angle(torch.as_tensor(rot))[None]
    t = torch.tensor([[left_transl, [0.0, 0.0, 0.4]]], dtype=torch.float64)
    with torch.no_grad():
        out = model(global_orient=go, transl=t)
    return out.vertices[0].numpy(), out.keypoints[0].numpy()


def test_occlusion_flags_when_one_hand_covers_the_other():
    assets = synthetic.hand_assets()
    K = default_camera().resized(64, 64).K
    counts = {}
    for name, left in (("covered", [0.0, 0.0, 0.6]), ("apart", [0.15, 0.0, 0.6])):
        v, kp = _posed(assets.model, left)
        maps = render_two_hands(v, (assets.faces[0], assets.faces[1]), K, 64, 64, assets.features, kp[:, 0])
        lab = synthetic.frame_labels(maps, v, kp, K)
        counts[name] = lab["occluded"].sum(axis=1)
        if name == "covered":  # a left keypoint on a right-hand pixel (the right hand is 20 cm closer) is hidden
            c, r = np.rint(lab["keypoints2d"][0]).astype(int).T
            on_right = maps.seg[r, c] == 2
            assert on_right.sum() >= 10 and lab["occluded"][0][on_right].all()
        if name == "apart":
            assert np.any(lab["inter"] != 0)
    # a hand out of view: its keypoints are all hidden and the inter-hand map is a constant 0 (frames.py)
    v, kp = _posed(assets.model, [1.0, 0.0, 0.6])
    maps = render_two_hands(v, (assets.faces[0], assets.faces[1]), K, 64, 64, assets.features, kp[:, 0])
    lab = synthetic.frame_labels(maps, v, kp, K)
    assert lab["occluded"][0].all() and not lab["occluded"][1].any()
    assert np.all(lab["inter"] == 0) and np.any(lab["intra"] != 0)
    assert counts["covered"][0] >= 15 > 5 >= counts["apart"][0]
    assert counts["covered"][1] == counts["apart"][1] == 0  # the front hand, palm to the camera, is all visible


def test_regimes_differ_in_overlap():
    tz = _motions(11, 2, 20, PX, ("tzionas",))
    rg = _motions(11, 2, 20, PX, ("rgb2hands",))
    iou_tz = np.concatenate([left_right_iou(m) for m in tz])
    iou_rg = np.concatenate([left_right_iou(m) for m in rg])
    assert np.median(iou_rg) > np.median(iou_tz) + 0.1
    f_tz = synthetic.generate_synthetic(1, 8, PX, 11, ("tzionas",), "test")
    f_rg = synthetic.generate_synthetic(1, 8, PX, 11, ("rgb2hands",), "test")
    assert np.median(frame_ious(f_rg)) > np.median(frame_ious(f_tz))


def test_reallike_labels_are_a_perturbed_fit_with_masked_holes(real):
    frames, truth = real
    err = np.linalg.norm(frames.keypoints3d - truth.keypoints3d, axis=-1)
    assert 0.004 < err.mean() < 0.016  # documented: ~8 mm mean
    assert np.all(np.abs(frames.betas - truth.betas).max(axis=-1) > 0.05)  # a shape error per hand
    tracker_hand, true_hand = frames.seg > 0, truth.seg > 0
    iou = (tracker_hand & true_hand).sum() / (tracker_hand | true_hand).sum()
    assert 0.5 < iou < 0.97
    # holes (hand pixels without dense / depth labels) only where the loss mask is off; some holes exist
    hole = tracker_hand & np.all(frames.dense == 0, axis=-1)
    assert hole.any() and not frames.label_mask[hole].any()
    assert 0.02 < (~frames.label_mask[tracker_hand]).mean() < 0.6
    near = np.stack([_dilate(m) for m in tracker_hand | true_hand])
    assert np.all(frames.label_mask[~near])  # away from the hands (> 1 px) every label is trusted
    # the image shows the true hands (green screen keyed out): true-hand pixels are not green-dominated
    rgb = frames.rgb.astype(float) / 255
    inner = true_hand & tracker_hand
    greenness = rgb[..., 1] - np.maximum(rgb[..., 0], rgb[..., 2])
    assert np.median(greenness[inner]) < 0.05
    # the left/right pairs are composited: per sequence one person (one true shape for both hands)
    np.testing.assert_array_equal(truth.betas[:, 0], truth.betas[:, 1])


def test_reallike_deterministic(real):
    again = reallike.generate_reallike(1, 6, 64, SEED)
    np.testing.assert_array_equal(again.rgb, real[0].rgb[:6])
    np.testing.assert_array_equal(again.label_mask, real[0].label_mask[:6])


def test_make_sets_cache_and_fixed_test_sets(tmp_path):
    cfg = {"image_px": 32, "n_train_sequences": 1, "train_frames": 3, "n_test_sequences": 1, "test_frames": 3}
    MEMORY.clear()
    first = synthetic.make_sets(cfg, "builtin", tmp_path, seed=0)
    assert sorted(first) == sorted(synthetic.SET_NAMES)
    for frames in first.values():
        _check_fields(frames, 3, 32)
        assert not frames.rgb.flags.writeable  # shared through the memory cache
    assert first["train_reallike"].sequence[0] == synthetic.REALLIKE_FIRST_SEQUENCE
    assert first["train_synthetic"].sequence[0] == first["test_tzionas"].sequence[0] == 0
    assert len(list(tmp_path.glob("*.npz"))) == 4
    MEMORY.clear()
    second = synthetic.make_sets(cfg, "builtin", tmp_path, seed=0)  # read back from the files
    for name in first:
        assert second[name] is not first[name]
        for field, a in first[name].to_arrays().items():
            np.testing.assert_array_equal(a, getattr(second[name], field), err_msg=f"{name}.{field}")
            assert a.dtype == getattr(second[name], field).dtype
    other = synthetic.make_sets(cfg, "builtin", tmp_path, seed=1)
    assert len(list(tmp_path.glob("*.npz"))) == 6  # only the two training sets are new
    np.testing.assert_array_equal(other["test_rgb2hands"].rgb, first["test_rgb2hands"].rgb)
    assert not np.array_equal(other["train_synthetic"].rgb, first["train_synthetic"].rgb)
    other_tests = synthetic.make_sets({**cfg, "seed": 1}, "builtin", None, seed=0)  # the data seed moves them
    assert not np.array_equal(other_tests["test_rgb2hands"].rgb, first["test_rgb2hands"].rgb)
    np.testing.assert_array_equal(other_tests["train_synthetic"].rgb, first["train_synthetic"].rgb)
    MEMORY.clear()
    with pytest.raises(HandsError, match="image_px"):
        synthetic.make_sets({"image_px": 40}, "builtin", None, 0)
    with pytest.raises(HandsError, match="train_frames"):
        synthetic.make_sets({"train_frames": "many"}, "builtin", None, 0)


def test_figures_are_written(tmp_path, syn):
    sets = {"test_tzionas": syn.subset(syn.sequence == 0), "RGB2HANDS-like": syn.subset(syn.sequence == 1)}
    stats = iou_figure(tmp_path / "fig5.6.png", sets)
    assert (tmp_path / "fig5.6.png").stat().st_size > 1000
    ious = frame_ious(sets["RGB2HANDS-like"])
    assert stats["RGB2HANDS-like median"] == pytest.approx(np.median(ious[syn.annotated[5:]]))
    assert 0 <= stats["TZIONAS-like median"] <= 1
    # missing keypoints are left out of the boxes; a hand without any makes the frame's IoU NaN
    kp = syn.keypoints2d.copy()
    kp[0, 0, 5:] = np.nan
    kp[1, 1] = np.nan
    part = TwoHandFrames(**{**syn.to_arrays(), "keypoints2d": kp})
    ious = frame_ious(part)
    assert np.isfinite(ious[0]) and np.isnan(ious[1]) and ious[2] == frame_ious(syn)[2]
    preview_figure(tmp_path / "preview.png", syn, 3)
    assert (tmp_path / "preview.png").stat().st_size > 1000


# ------------------------------------------------------------------------------------------ user data
def test_make_sets_with_user_data_replaces_the_test_sets(tmp_path, syn):
    cfg = {"image_px": 32, "n_train_sequences": 1, "train_frames": 3, "n_test_sequences": 1, "test_frames": 3}
    userdata.write_user_folder(syn, tmp_path / "one")
    sets = synthetic.make_sets(cfg, "builtin", None, 0, data_dir=tmp_path / "one")
    assert sets["test_tzionas"] is sets["test_rgb2hands"] and userdata.is_user_frames(sets["test_tzionas"])
    np.testing.assert_array_equal(sets["test_rgb2hands"].rgb, syn.rgb)
    assert len(sets["train_synthetic"]) == 3
    userdata.write_user_folder(syn.subset(syn.sequence == 1), tmp_path / "split" / "test_rgb2hands")
    sets = synthetic.make_sets(cfg, "builtin", None, 0, data_dir=tmp_path / "split")
    assert userdata.is_user_frames(sets["test_rgb2hands"]) and len(sets["test_rgb2hands"]) == 5
    assert not userdata.is_user_frames(sets["test_tzionas"])  # absent: stays synthetic
    with pytest.raises(HandsError, match="data folder not found"):
        synthetic.make_sets(cfg, "builtin", None, 0, data_dir=tmp_path / "nowhere")


def test_userdata_round_trip(tmp_path, syn):
    userdata.write_user_folder(syn, tmp_path)
    back = userdata.load_user_frames(tmp_path)
    _check_fields(back, len(syn), PX)
    assert userdata.is_user_frames(back) and not userdata.is_user_frames(syn)
    np.testing.assert_array_equal(back.rgb, syn.rgb)
    np.testing.assert_array_equal(back.K, syn.K)
    np.testing.assert_array_equal(back.annotated, syn.annotated)
    np.testing.assert_array_equal(back.sequence, syn.sequence)
    a = syn.annotated
    idx = list(INTERIOR_14)
    np.testing.assert_array_equal(back.keypoints2d[a][:, :, idx], syn.keypoints2d[a][:, :, idx])
    np.testing.assert_array_equal(back.keypoints3d[a][:, :, idx], syn.keypoints3d[a][:, :, idx])
    np.testing.assert_array_equal(back.occluded[a][:, :, idx], syn.occluded[a][:, :, idx])
    others = [k for k in range(21) if k not in idx]
    assert np.isnan(back.keypoints2d[:, :, others]).all() and back.occluded[:, :, others].all()
    assert np.isnan(back.keypoints2d[~a]).all()
    assert np.isnan(back.betas).all() and not back.label_mask.any()


def test_userdata_null_joint_is_missing_and_occluded(tmp_path, syn):
    every = TwoHandFrames(**{**syn.to_arrays(), "annotated": np.ones(len(syn), bool)})
    seq = userdata.write_user_folder(every.subset(syn.sequence == 0), tmp_path)[0]
    ann = json.loads((seq / "annotations.json").read_text())
    ann["frames"][0]["left"]["joints2d"][3] = None
    ann["frames"][0]["left"]["occluded"][3] = False
    ann["frames"][1]["right"] = None  # a hand not annotated in a frame
    (seq / "annotations.json").write_text(json.dumps(ann))
    back = userdata.load_user_frames(tmp_path)
    assert np.isnan(back.keypoints2d[0, 0, INTERIOR_14[3]]).all() and back.occluded[0, 0, INTERIOR_14[3]]
    assert not np.isnan(back.keypoints2d[0, 0, INTERIOR_14[4]]).any()
    t = ann["frames"][1]["frame"]
    assert back.annotated[t] and np.isnan(back.keypoints2d[t, 1]).all() and back.occluded[t, 1].all()
    assert np.isfinite(back.keypoints2d[t, 0, list(INTERIOR_14)]).all()


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("missing", "annotations.json: missing annotations file"),
        ("json", "annotations.json: not valid JSON"),
        ("joints", r"annotations.json: frames\[0\].right.joints2d: expected a list of 14"),
        ("K", "annotations.json: K: expected a 3x3"),
        ("frame", "frames.*frame indices must be consecutive"),
    ],
)
def test_userdata_bad_input_is_one_line(tmp_path, syn, damage, message):
    seq = userdata.write_user_folder(syn.subset(syn.sequence == 0), tmp_path)[0]
    ann_path = seq / "annotations.json"
    if damage == "missing":
        ann_path.unlink()
    elif damage == "json":
        ann_path.write_text('{"K": [[1, 0, 0], ')
    elif damage == "joints":
        ann = json.loads(ann_path.read_text())
        ann["frames"][0]["right"]["joints2d"] = ann["frames"][0]["right"]["joints2d"][:13]
        ann_path.write_text(json.dumps(ann))
    elif damage == "K":
        ann = json.loads(ann_path.read_text())
        ann["K"] = [[1.0, 0.0], [0.0, 1.0]]
        ann_path.write_text(json.dumps(ann))
    else:
        (seq / "frames" / "000002.png").unlink()
    with pytest.raises(HandsError, match=message) as info:
        userdata.load_user_frames(tmp_path)
    assert "\n" not in str(info.value) and str(seq) in str(info.value)


def test_zoom_one_is_the_unzoomed_pipeline(tmp_path):
    assert synthetic.scene_camera(PX) == synthetic.scene_camera(PX, 1.0) == default_camera().resized(PX, PX)
    zoomed = synthetic.generate_synthetic(2, 3, PX, SEED, zoom=1.0)
    # the frames as generate_synthetic made them before data.zoom: default camera, default MotionConfig
    assets = synthetic.hand_assets()
    cam = default_camera().resized(PX, PX)
    parts = []
    for i, regime in enumerate(("tzionas", "rgb2hands")):
        motion = generate_motion(SEED * 100003 + i, MotionConfig(regime=regime, n_frames=3), cam)
        rng = np.random.default_rng([SEED, 1, i])
        parts.append(synthetic.render_sequence(motion, synthetic.LOOKS["synthetic"], rng, assets, i))
    before = TwoHandFrames.concatenate(parts)
    for field, a in before.to_arrays().items():
        np.testing.assert_array_equal(getattr(zoomed, field), a, err_msg=field)
    cfg = {"image_px": 32, "n_train_sequences": 1, "train_frames": 3, "n_test_sequences": 1, "test_frames": 3}
    MEMORY.clear()
    synthetic.make_sets(cfg, "builtin", tmp_path, seed=0)
    synthetic.make_sets({**cfg, "zoom": 1.0}, "builtin", tmp_path, seed=0)
    assert len(list(tmp_path.glob("*.npz"))) == 4  # zoom 1: the same cache keys as before
    MEMORY.clear()
    for bad in (0, -1.0, float("nan"), "big", True):
        with pytest.raises(HandsError, match="data.zoom"):
            synthetic.make_sets({**cfg, "zoom": bad}, "builtin", None, seed=0)


def test_zoom_two_doubles_the_projected_hands():
    # seed 0: the first motion draw of either regime stays in view at zoom 2 (most tzionas draws do not)
    one = synthetic.generate_synthetic(1, 3, 64, 0, ("rgb2hands",), zoom=1.0)
    two = synthetic.generate_synthetic(1, 3, 64, 0, ("rgb2hands",), zoom=2.0)
    np.testing.assert_array_equal(two.keypoints3d, one.keypoints3d)  # the same motion (its first draw fits)
    c = np.array([31.5, 31.5])
    np.testing.assert_allclose(two.K[:, 0, 0], 2.0 * one.K[:, 0, 0])
    np.testing.assert_array_equal(two.K[:, :2, 2], one.K[:, :2, 2])
    np.testing.assert_allclose(two.keypoints2d - c, 2.0 * (one.keypoints2d - c), atol=1e-4)
    box = lambda f: np.ptp(f.keypoints2d, axis=2)  # noqa: E731 (T, 2, 2) per-hand keypoint box size, px
    np.testing.assert_allclose(box(two), 2.0 * box(one), rtol=1e-5)
    np.testing.assert_allclose(two.heat_sigma, 2.0 * one.heat_sigma, rtol=0.05)
    area = [(f.seg > 0).sum() for f in (one, two)]
    assert 3.0 < area[1] / area[0] < 5.0  # ~4x the hand pixels
    r1 = reallike.generate_reallike(1, 3, 64, 0, zoom=1.0)
    r2 = reallike.generate_reallike(1, 3, 64, 0, zoom=2.0)
    assert 1.6 < np.median(r2.heat_sigma / r1.heat_sigma) < 2.4  # re-placed hands, twice the size
