"""Chapter 6 data: the synthetic InterHand-like generator and the InterHand2.6M-format reader/writer."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hands.errors import DataError, HandsError
from hands.models.camera import project
from hands.papers.handflow import synthetic as syn
from hands.papers.handflow.interhand import annotation_path, read_interhand, write_interhand_fixture

TINY = {"image_px": 32, "n_train_sequences": 1, "n_test_sequences": 1, "frames_per_sequence": 2, "n_views": 2}


@pytest.fixture(scope="module")
def model():
    from hands.papers.rgb2hands.synthetic import hand_assets

    return hand_assets("builtin").model


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("hf_cache")


@pytest.fixture(scope="module")
def splits(cache_dir):
    from hands.data.cache import MEMORY

    MEMORY.clear()  # an earlier test of the session may hold these splits in memory: then nothing is written to disk
    return syn.make_frames(TINY, cache_dir=cache_dir, seed=0)


def _world(frames):
    wfc = frames.world_from_camera.astype(np.float64)
    j = frames.joints3d.astype(np.float64)
    return np.einsum("nij,nhkj->nhki", wfc[:, :3, :3], j) + wfc[:, None, None, :3, 3]


def test_shapes_dtypes_and_disjoint_splits(splits):
    assert set(splits) == {"train", "test"}
    dtypes = {
        "rgb": np.uint8,
        "K": np.float32,
        "joints3d": np.float32,
        "joints2d": np.float32,
        "visible": bool,
        "valid": bool,
        "depth": np.float32,
        "seg": np.uint8,
        "frame": np.int64,
        "view": np.int64,
        "sequence": np.int64,
        "betas": np.float32,
        "pose": np.float32,
        "world_from_camera": np.float32,
    }
    for f in splits.values():
        assert len(f) == 1 * 2 * 2 and f.image_px == 32
        for name, dt in dtypes.items():
            assert getattr(f, name).dtype == dt, name
        assert set(np.unique(f.seg)) <= {0, 1, 2} and {1, 2} <= set(np.unique(f.seg))
        assert np.array_equal(f.depth > 0, f.seg > 0)
        assert f.valid.all() and 0.2 < f.visible.mean() < 1.0
        assert np.array_equal(f.view, [0, 1, 0, 1]) and np.array_equal(f.frame, [0, 0, 1, 1])
        assert f.meta["source"] == "synthetic" and f.meta["n_views"] == 2
        assert not f.rgb.flags.writeable
        # the crop is centred on the two-hand box: the hands fill the middle of the crop
        assert (f.seg > 0).mean() > 0.15
        # hand axis (right, left) in seg too: a right joint's pixel shows label 1 more often than a left joint's
        r = np.rint(f.joints2d).astype(int).clip(0, f.image_px - 1)
        lab = f.seg[np.arange(len(f))[:, None, None], r[..., 1], r[..., 0]]
        assert (lab[:, 0] == 1).mean() > (lab[:, 1] == 1).mean() and (lab[:, 1] == 2).mean() > (lab[:, 0] == 2).mean()
    assert not set(splits["train"].sequence) & set(splits["test"].sequence)
    # the two frames of a sequence differ (frame_stride)
    assert np.abs(splits["train"].joints3d[0] - splits["train"].joints3d[2]).max() > 1e-3


def test_regime_mix_mostly_strong_interaction():
    assert syn._regimes(4, 0.75) == ["rgb2hands", "rgb2hands", "rgb2hands", "tzionas"]
    assert syn._regimes(3, 1.0) == ["rgb2hands"] * 3 and syn._regimes(2, 0.0) == ["tzionas"] * 2


def test_determinism_and_cache_hit(splits, cache_dir, monkeypatch):
    from hands.data.cache import MEMORY

    assert len(list(cache_dir.glob("*.npz"))) == 2
    MEMORY.clear()

    def fail(*a, **k):
        raise AssertionError("regenerated instead of read from the cache")

    monkeypatch.setattr(syn, "generate_split", fail)
    again = syn.make_frames(TINY, cache_dir=cache_dir, seed=0)
    monkeypatch.undo()
    for split in ("train", "test"):
        for name in ("rgb", "joints3d", "K", "visible", "pose", "transl"):
            assert np.array_equal(getattr(again[split], name), getattr(splits[split], name))
    fresh = syn.generate_split(syn.check_config(TINY), 1, 0, 0)  # built again from scratch: identical
    assert np.array_equal(fresh.rgb, splits["train"].rgb) and np.array_equal(fresh.K, splits["train"].K)
    other = syn.make_frames(TINY, cache_dir=None, seed=1)
    assert not np.allclose(other["train"].joints3d, splits["train"].joints3d)
    assert np.array_equal(other["test"].joints3d, splits["test"].joints3d)  # test set: data seed only


def test_params_reproduce_joints(splits, model):
    for f in splits.values():
        kp, verts = syn.pose_two_hands(model, f.betas, f.global_orient, f.pose, f.transl)
        assert np.abs(kp - f.joints3d).max() < 1e-5 and verts.shape[:2] == (len(f), 2)
        # the parameters really are per view: two cameras of one frame see different root poses
        assert np.abs(f.global_orient[0] - f.global_orient[1]).max() > 1e-2
        assert np.abs(f.transl[0] - f.transl[1]).max() > 1e-2


def test_joints2d_is_projection_and_views_agree(splits):
    for f in splits.values():
        uv = project(f.joints3d.astype(np.float64), f.K.astype(np.float64)[:, None, None])
        assert np.abs(uv - f.joints2d).max() < 1e-3
        assert np.allclose(f.K[:, 0, 0], f.K[:, 1, 1]) and np.all(f.K[:, 0, 1] == 0)
        R = f.world_from_camera[:, :3, :3].astype(np.float64)
        assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-6)
        assert np.allclose(np.linalg.det(R), 1.0, atol=1e-6)
        w = _world(f)
        for fr in np.unique(f.frame):
            idx = np.flatnonzero(f.frame == fr)
            assert np.abs(w[idx] - w[idx[0]]).max() < 1e-5
            assert np.abs(f.world_from_camera[idx[0]] - f.world_from_camera[idx[1]]).max() > 1e-3  # two cameras


def _scene(model, left_offset):
    """Both hands palm to the camera, the pair's middle MCPs centred on (0, 0, 0.5) m, left minus right =
    ``left_offset``; hand axis (right, left)."""
    from hands.models.rotations import matrix_to_axis_angle

    r0 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # palm to the camera, fingers up
    m = np.diag([-1.0, 1.0, 1.0])
    go = matrix_to_axis_angle(torch.as_tensor(np.stack([r0, m @ r0 @ m]))).numpy()[None]
    betas, pose = np.zeros((1, 2, 10)), np.zeros((1, 2, 45))
    kp, _ = syn.pose_two_hands(model, betas, go, pose, np.zeros((1, 2, 3)))
    centre = np.array([0.0, 0.0, 0.5])
    target = np.stack([centre - 0.5 * left_offset, centre + 0.5 * left_offset])
    transl = (target - kp[0, :, 9])[None]
    kp, verts = syn.pose_two_hands(model, betas, go, pose, transl)
    return kp[0], verts[0]


def _visibility(model, kp, verts, K, px):
    from hands.papers.rgb2hands.synthetic import hand_assets
    from hands.render.two_hands import render_two_hands

    a = hand_assets("builtin")
    maps = render_two_hands(verts[::-1], (a.faces[0], a.faces[1]), K, px, px, a.features, kp[::-1, 0])
    seg6 = np.choose(maps.seg, [0, 2, 1]).astype(np.uint8)
    return syn.joint_visibility(seg6, maps.depth, kp, K, syn.nearest_vertex_distance(kp, verts)), seg6


def test_visibility_when_one_hand_occludes_the_other(model):
    px = 64
    K = np.array([[110.0, 0.0, 31.5], [0.0, 110.0, 31.5], [0.0, 0.0, 1.0]])
    kp, verts = _scene(model, np.array([0.0, 0.0, -0.08]))  # left hand 8 cm in front of the right one
    vis, seg = _visibility(model, kp, verts, K, px)
    assert (seg == 2).sum() > 2 * (seg == 1).sum()  # the left hand covers most of the right
    assert vis[1].mean() > 0.8 and vis[0].mean() < 0.3
    kp, verts = _scene(model, np.array([0.2, 0.0, 0.0]))  # side by side: both hands seen
    vis, _ = _visibility(model, kp, verts, K, px)
    assert vis[0].mean() > 0.8 and vis[1].mean() > 0.8
    K_off = K.copy()
    K_off[0, 2] += 200.0  # every joint projects outside the crop
    vis, _ = _visibility(model, kp, verts, K_off, px)
    assert not vis.any()


def test_interhand_round_trip(splits, model, tmp_path):
    f = splits["train"]
    write_interhand_fixture(tmp_path, f, split="test")
    assert annotation_path(tmp_path, "test", "MANO_NeuralAnnot").is_file()
    assert len(list((tmp_path / "images" / "test").rglob("image*.jpg"))) == len(f)
    g = read_interhand(tmp_path, "test", 32)
    assert len(g) == len(f) and g.meta["source"] == "interhand2.6m"
    assert np.abs(g.joints3d - f.joints3d).max() < 1e-5
    assert np.abs(g.joints2d - f.joints2d).max() < 1e-3
    assert np.abs(g.K - f.K).max() < 1e-4
    assert np.abs(g.world_from_camera - f.world_from_camera).max() < 1e-5
    kp, _ = syn.pose_two_hands(model, g.betas, g.global_orient, g.pose, g.transl)
    assert np.abs(kp - f.joints3d).max() < 1e-5
    assert np.array_equal(g.view, f.view) and np.array_equal(g.frame, f.frame) and np.array_equal(g.valid, f.valid)
    assert np.abs(g.rgb.astype(int) - f.rgb.astype(int)).mean() < 8  # JPEG
    assert (g.visible == f.visible).mean() > 0.95 and (g.seg == f.seg).mean() > 0.98
    assert np.all(g.meta["params_valid"])
    # another crop size: K scales with the crop, joints2d stay the projection
    h = read_interhand(tmp_path, "test", 48)
    assert np.allclose(h.K[:, 0, 0], f.K[:, 0, 0] * 1.5, rtol=1e-5)
    uv = project(h.joints3d.astype(np.float64), h.K.astype(np.float64)[:, None, None])
    assert np.abs(uv - h.joints2d).max() < 1e-3


def test_interhand_errors_are_one_line(splits, tmp_path):
    f = splits["train"].subset([0, 1])
    write_interhand_fixture(tmp_path, f, split="val")
    cam = annotation_path(tmp_path, "val", "camera")
    cam.write_text(cam.read_text()[:-5])
    with pytest.raises(DataError, match="camera.json: not valid JSON") as e:
        read_interhand(tmp_path, "val", 32)
    assert "\n" not in str(e.value)
    write_interhand_fixture(tmp_path, f, split="val")
    img = next((tmp_path / "images" / "val").rglob("image*.jpg"))
    img.unlink()
    with pytest.raises(DataError, match="missing or unreadable image") as e:
        read_interhand(tmp_path, "val", 32)
    assert str(img) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(DataError, match="InterHand2.6M_train_data.json: missing file"):
        read_interhand(tmp_path, "train", 32)
    write_interhand_fixture(tmp_path, f, split="val")
    j3d = annotation_path(tmp_path, "val", "joint_3d")
    db = json.loads(j3d.read_text())
    db[next(iter(db))] = {}
    j3d.write_text(json.dumps(db))
    with pytest.raises(DataError, match="joint_3d.json: no joints of capture"):
        read_interhand(tmp_path, "val", 32)


def test_config_errors():
    with pytest.raises(HandsError, match="data.image_px"):
        syn.check_config({"image_px": 40})
    with pytest.raises(HandsError, match="data.n_views"):
        syn.check_config({"n_views": 0})
    with pytest.raises(HandsError, match="data.distance_m"):
        syn.check_config({"distance_m": [0.9, 0.4]})
    with pytest.raises(HandsError, match="data.look"):
        syn.check_config({"look": "nope"})
    assert syn.check_config({})["n_views"] == syn.DATA_DEFAULTS["n_views"]
