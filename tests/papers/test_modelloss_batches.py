"""Tests of the chapter-4 data pipeline: datasets per config (data.py), mixed batches, augmentation, eval batches
(batches.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hands.data.depth import Augmentation
from hands.data.nyu import LAB_6, write_nyu_fixture
from hands.data.quadtree import quadtree_gaussians_batch
from hands.errors import DataError, HandsError
from hands.models.skeleton import BONES
from hands.papers.modelloss import batches as md
from hands.papers.modelloss import data as mdata
from hands.papers.modelloss import synthetic as sd
from hands.papers.modelloss.config import DATA

TINY = dict(DATA, n_train=12, n_handid=8, n_him=12, n_test=6, n_him_test=4)
PARENTS, CHILDREN = [p for p, _ in BONES], [c for _, c in BONES]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("modelloss_cache")


@pytest.fixture(scope="module")
def data(cache):
    return mdata.load_data(dict(TINY, him=True), "builtin", cache, None)


def _bones(kp: np.ndarray) -> np.ndarray:
    return np.linalg.norm(kp[..., CHILDREN, :] - kp[..., PARENTS, :], axis=-1)


# ---------------------------------------------------------------------------------------- datasets per config


def test_load_data_sources_follow_the_config(data, cache):
    assert set(data.train) == {"nyu", "handid", "him"}
    assert [len(data.train[k]) for k in ("nyu", "handid", "him")] == [12, 8, 12]
    assert len(data.test) == 6 and set(data.test.subject.tolist()) == {1, 2}
    assert len(data.him_test) == 4 and data.him_test.source == "him"
    assert data.train["him"].fingerprint != data.him_test.fingerprint
    default = mdata.load_data(TINY, "builtin", cache, None)  # handid on, him off
    assert set(default.train) == {"nyu", "handid"}
    assert default.fingerprint != data.fingerprint
    cross = mdata.load_data(dict(TINY, train_set="him", handid=False), "builtin", cache, None)
    assert set(cross.train) == {"him"}  # Fig. 4.8: HIM only
    # same config -> same fingerprint (cached)
    assert mdata.load_data(dict(TINY, him=True), "builtin", cache, None).fingerprint == data.fingerprint


def test_rows_of_one_invocation_share_the_loaded_data(data, cache):
    from hands.data.cache import MEMORY

    again = mdata.load_data(dict(TINY, him=True), "builtin", cache, None)  # the next row, same data config
    for name in data.train:
        assert again.train[name] is data.train[name]  # one copy in memory, not one per row
    assert again.test is data.test and again.him_test is data.him_test
    other = mdata.load_data(dict(TINY, handid=False), "builtin", cache, None)  # w.o. HANDID: shares the rest
    assert other.train["nyu"] is data.train["nyu"] and "handid" not in other.train
    assert MEMORY.get(data.test.fingerprint) is data.test
    MEMORY.clear()
    assert mdata.load_data(dict(TINY, him=True), "builtin", cache, None).test is not data.test  # from disk


@pytest.mark.parametrize(
    "override, key",
    [({"train_set": "msra"}, "train_set"), ({"n_train": -1}, "n_train"), ({"handid": "yes"}, "handid")],
)
def test_bad_config_values_are_one_line_hands_errors(override, key):
    with pytest.raises(HandsError) as e:
        mdata.load_data(dict(TINY, **override), "builtin", None, None)
    assert f"data.{key}" in str(e.value) and "\n" not in str(e.value)


def test_load_data_with_a_real_nyu_folder(tmp_path, cache):
    depth, joints = sd.nyu_format_frames(3, seed=1, split="test")
    write_nyu_fixture(tmp_path, depth, joints, split="test")
    write_nyu_fixture(tmp_path, depth, joints, split="train")
    d = mdata.load_data(dict(TINY, handid=False), "builtin", cache, tmp_path)
    assert len(d.train["nyu"]) == 3 and len(d.test) == 3
    np.testing.assert_array_equal(d.train["nyu"].subject, 0)
    assert len(d.him_test) == 4  # HIM-like test stays synthetic
    with pytest.raises(DataError):
        mdata.load_data(TINY, "builtin", cache, tmp_path / "missing")


# ---------------------------------------------------------------------------------------- mixing


def test_thesis_mixing_ratios_are_exact():
    assert md.mixing_weights(["nyu", "handid"]) == {"nyu": 3, "handid": 1}
    assert md.mixing_weights(["him", "handid", "nyu"]) == {"nyu": 3, "handid": 2, "him": 3}
    assert md.mixing_weights(["him"]) == {"him": 3}
    assert md.batch_composition({"nyu": 3, "handid": 1}, 16) == {"nyu": 12, "handid": 4}
    assert md.batch_composition({"nyu": 3, "handid": 2, "him": 3}, 16) == {"nyu": 6, "handid": 4, "him": 6}
    assert md.batch_composition({"nyu": 3, "handid": 2, "him": 3}, 8) == {"nyu": 3, "handid": 2, "him": 3}
    assert md.batch_composition({"nyu": 3, "handid": 1}, 6) == {"nyu": 5, "handid": 1}  # 4.5 / 1.5: tie -> first
    assert sum(md.batch_composition({"a": 1, "b": 1, "c": 1}, 7).values()) == 7
    with pytest.raises(ValueError):
        md.mixing_weights(["msra"])


def test_batches_mix_sources_in_thesis_ratio(data):
    stream = md.MixedBatches(data.train, batch_size=16, seed=0)
    for i in range(4):
        src = stream.batch(i)["source"]
        assert torch.bincount(src, minlength=3).tolist() == [6, 4, 6]
    two = md.MixedBatches({k: data.train[k] for k in ("nyu", "handid")}, batch_size=16, seed=0)
    assert torch.bincount(two.batch(0)["source"], minlength=3).tolist() == [12, 4, 0]


def test_every_frame_once_per_epoch(data):
    stream = md.MixedBatches({"nyu": data.train["nyu"]}, batch_size=4, seed=3)
    idx = [k for i in range(3) for _, k in stream.indices(i)]  # 12 frames = one epoch
    assert sorted(idx) == list(range(12))
    idx2 = [k for i in range(3, 6) for _, k in stream.indices(i)]
    assert sorted(idx2) == list(range(12)) and idx2 != idx  # a fresh permutation per epoch


def test_batches_are_deterministic_and_worker_independent(data):
    a = md.MixedBatches(data.train, batch_size=8, seed=0)
    b = md.MixedBatches(data.train, batch_size=8, seed=0)
    c = md.MixedBatches(data.train, batch_size=8, seed=1)
    x, y, z = a.batch(2), b.batch(2), c.batch(2)
    assert all(torch.equal(x[k], y[k]) for k in x)
    assert not torch.equal(x["depth"], z["depth"])
    stream = iter(md.MixedBatches(data.train, batch_size=8, seed=0, start=1))
    first = next(stream)
    assert all(torch.equal(first[k], a.batch(1)[k]) for k in first)
    loader = torch.utils.data.DataLoader(a, batch_size=None, num_workers=2)
    got = [b for _, b in zip(range(3), loader, strict=False)]
    for i, bt in enumerate(got):
        assert torch.equal(bt["depth"], a.batch(i)["depth"]), i


# ---------------------------------------------------------------------------------------- batch contents


def test_batch_layout(data):
    b = md.MixedBatches(data.train, batch_size=16, seed=0, n_image_gaussians=128).batch(0)
    shapes = {
        "depth": (16, 1, 128, 128), "depth_mm": (16, 128, 128), "K": (16, 3, 3), "centre": (16, 3),
        "keypoints": (16, 21, 3), "label3d": (16, 21), "label2d": (16, 21), "rays": (16, 21, 3), "source": (16,),
        "img_mu": (16, 128, 2), "img_sigma": (16, 128), "img_depth": (16, 128), "img_mask": (16, 128),
    }  # fmt: skip
    for k, s in shapes.items():
        assert tuple(b[k].shape) == s, k
    assert b["label3d"].dtype == torch.bool and b["img_mask"].dtype == torch.bool
    assert b["depth"].dtype == torch.float32 and b["source"].dtype == torch.int64
    assert b["depth"].min() >= -1 and b["depth"].max() <= 1
    assert torch.equal(b["depth_mm"] > 0, b["depth"][:, 0] < 1)


def test_quadtree_fields_are_those_of_the_augmented_depth(data):
    b = md.MixedBatches(data.train, batch_size=8, seed=0, n_image_gaussians=64, quadtree_threshold_mm=15.0).batch(1)
    g = quadtree_gaussians_batch(b["depth_mm"].numpy(), 64, 15.0)
    np.testing.assert_array_equal(b["img_mask"].numpy(), g.mask)
    m = g.mask
    np.testing.assert_allclose(b["img_mu"].numpy()[m], g.centres[m])  # integer pixel centres, as the quadtree
    np.testing.assert_allclose(b["img_sigma"].numpy()[m], g.sigmas[m])
    np.testing.assert_allclose(b["img_depth"].numpy()[m], g.depths[m])
    assert m.sum(1).min() > 0
    # a 1-px cell's Gaussian sits on its pixel: depth_mm there equals the cell depth
    for f in range(8):
        one = m[f] & (g.sigmas[f] == 0.5)
        cols, rows = np.rint(b["img_mu"][f].numpy()[one]).astype(int).T
        np.testing.assert_allclose(b["depth_mm"][f].numpy()[rows, cols], g.depths[f][one], atol=1e-3)


def test_supervision_masks_labels(data):
    lab6 = np.zeros(21, bool)
    lab6[list(LAB_6)] = True
    for sup in ("lab6", "all21"):
        b = md.MixedBatches(data.train, batch_size=16, seed=0, supervision=sup).batch(0)
        src = b["source"].numpy()
        l3 = b["label3d"].numpy()
        nyu_him = np.isin(src, [0, 2])
        if sup == "lab6":
            assert not l3[nyu_him][:, ~lab6].any() and l3[nyu_him][:, lab6].all()
        else:
            assert l3[nyu_him].all()
        hid = src == 1
        np.testing.assert_array_equal((l3 | b["label2d"].numpy())[hid], np.broadcast_to(lab6, (hid.sum(), 21)))
    with pytest.raises(ValueError, match="supervision"):
        md.MixedBatches(data.train, supervision="all")


def test_augmentation_is_rigid_and_keeps_labels_on_the_hand(data):
    plain = md.MixedBatches(data.train, batch_size=16, seed=0, augment=False)
    aug = md.MixedBatches(data.train, batch_size=16, seed=0, aug_ranges={"max_rotation_deg": 180.0})
    frac = []
    for i in range(3):
        p, a = plain.batch(i), aug.batch(i)
        assert not torch.equal(p["depth"], a["depth"])
        assert torch.equal(p["index"], a["index"])  # same frames, augmented
        kp_t, kp_a = p["keypoints"].double().numpy(), a["keypoints"].double().numpy()
        full = (a["source"] != 1).numpy()  # NYU / HIM: 21 labels with a valid skeleton
        np.testing.assert_allclose(_bones(kp_a[full]), _bones(kp_t[full]), atol=1e-6)
        # the labels still project onto hand pixels of the augmented depth
        for f in np.flatnonzero(full):
            uvw = kp_a[f] @ a["K"][f].double().numpy().T
            px = np.rint(uvw[:, :2] / uvw[:, 2:]).astype(int)
            ok = ((px >= 0) & (px < 128)).all(1)
            frac.append((a["depth_mm"][f].numpy()[px[ok, 1], px[ok, 0]] > 0).sum() / 21)
        # 3-D labels lie on their rays, rays are unit vectors
        l3 = a["label3d"].numpy()
        cos = np.einsum("bkc,bkc->bk", kp_a / np.linalg.norm(kp_a, axis=-1, keepdims=True), a["rays"].double().numpy())
        np.testing.assert_allclose(cos[l3], 1.0, atol=1e-5)
    assert np.mean(frac) > 0.75


def test_augment_frame_by_hand(data):
    ds = data.train["nyu"]
    i = 0
    args = (ds.depth_mm[i], ds.K[i], ds.centre[i], ds.keypoints[i], ds.rays[i])
    # depth offset only: metric hand unchanged, normalised depth shifted by dz / 150 mm, cube centre 20 mm closer
    d, dmm, c, kp, rays = md.augment_frame(*args, Augmentation(0.0, (0.0, 0.0), 20.0))
    np.testing.assert_allclose(kp, ds.keypoints[i], atol=1e-12)
    np.testing.assert_allclose(c[2], ds.centre[i, 2] - 0.020, atol=1e-12)
    np.testing.assert_allclose(c[:2] / c[2], ds.centre[i, :2] / ds.centre[i, 2], atol=1e-12)  # same ray
    fg = (dmm > 0) & (ds.depth_mm[i] > 0)
    np.testing.assert_allclose(d[fg], ds.depth[i][fg] + 20.0 / 150.0, atol=1e-5)
    np.testing.assert_allclose(dmm[fg], ds.depth_mm[i][fg], atol=1e-3)
    # a half turn about the cube-centre ray, twice, is the identity for the labels
    half = Augmentation(np.pi, (0.0, 0.0), 0.0)
    _, dmm1, c1, kp1, r1 = md.augment_frame(*args, half)
    _, _, _, kp2, _ = md.augment_frame(dmm1, ds.K[i], c1, kp1, r1, half)
    np.testing.assert_allclose(kp2, ds.keypoints[i], atol=1e-9)
    # the cube centre is on the rotation axis; a translation moves the centre's image by (tx, ty) px
    R = md.augmentation_rotation(ds.K[i], ds.centre[i], Augmentation(0.3, (5.0, -3.0), 0.0))
    moved = ds.K[i] @ (R @ ds.centre[i])
    np.testing.assert_allclose(moved[:2] / moved[2], [63.5 + 5.0, 63.5 - 3.0], atol=1e-9)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


# ---------------------------------------------------------------------------------------- evaluation batches


def test_eval_batches_cover_the_set_in_order(data):
    ds = data.test
    batches = list(md.eval_batches(ds, batch_size=4))
    assert [len(b["source"]) for b in batches] == [4, 2]
    depth = torch.cat([b["depth"] for b in batches])[:, 0].numpy()
    np.testing.assert_array_equal(depth, ds.depth)
    kp_true = torch.cat([b["keypoints_true"] for b in batches]).numpy()
    np.testing.assert_allclose(kp_true, ds.keypoints_true, atol=1e-6)
    np.testing.assert_array_equal(torch.cat([b["index"] for b in batches]).numpy(), np.arange(len(ds)))
    assert batches[0]["label3d"].all()  # default all21
