"""Tests of the synthetic chapter-4 depth datasets (papers/modelloss/synthetic.py), their container and cache
(depthset.py, hands.data.cache) and the real-NYU adapter (data.py)."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from hands.data.cache import MEMORY, read_npz, write_npz
from hands.data.nyu import LAB_6, NYU_TO_21, keypoints21_to_nyu36, write_nyu_fixture
from hands.errors import DataError
from hands.metrics import median_mean
from hands.papers.modelloss import data as mdata
from hands.papers.modelloss import depthset as dset
from hands.papers.modelloss import synthetic as sd

N = 12


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("synthetic_cache")


@pytest.fixture(scope="module")
def sets(cache):
    return {
        "nyu": sd.nyu_like(N, seed=0, cache_dir=cache),
        "nyu_test": sd.nyu_like(N, seed=0, split="test", cache_dir=cache),
        "handid": sd.handid_like(N, seed=0, cache_dir=cache),
        "him": sd.him_like(N, seed=0, cache_dir=cache),
    }


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _assert_same(a: dset.DepthSet, b: dset.DepthSet) -> None:
    for f in fields(dset.DepthSet):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        else:
            assert x == y, f.name


def _pixels(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, J, 2) integer (col, row) pixel of each point (pixel centres at integer coordinates)."""
    uvw = np.einsum("nij,nkj->nki", K, points)
    return np.rint(uvw[..., :2] / uvw[..., 2:3]).astype(np.int64)


def _on_foreground(ds: dset.DepthSet, points: np.ndarray) -> np.ndarray:
    px = _pixels(points, ds.K)
    inside = ((px >= 0) & (px < ds.depth.shape[-1])).all(-1)
    n = np.broadcast_to(np.arange(len(ds))[:, None], inside.shape)
    fg = np.zeros(inside.shape, bool)
    fg[inside] = ds.depth_mm[n[inside], px[inside][:, 1], px[inside][:, 0]] > 0
    return fg


# ---------------------------------------------------------------------------------------- determinism, cache


def test_same_seed_same_data_other_seed_other_data(sets):
    a = sd.nyu_like(4, seed=0)
    b = sd.nyu_like(4, seed=0)
    _assert_same(a, b)
    c = sd.nyu_like(4, seed=1)
    assert a.fingerprint != c.fingerprint
    assert not np.allclose(a.keypoints, c.keypoints)
    # the cached 12-frame set is a different set (fingerprint includes n)
    assert sets["nyu"].fingerprint != a.fingerprint


def test_cache_hit_returns_identical_data_and_reads_the_file(sets, cache):
    ds = sets["handid"]
    path = cache / f"{ds.fingerprint}.npz"
    assert path.is_file()
    assert not list(cache.glob("*.tmp")), "temporary files left behind"
    assert sd.handid_like(N, seed=0, cache_dir=cache) is ds  # the same invocation: shared from memory
    MEMORY.clear()
    again = sd.handid_like(N, seed=0, cache_dir=cache)
    assert again is not ds
    _assert_same(ds, again)
    # a valid file under that fingerprint is what the generator returns: the cache is really read
    marked = ds.subset(slice(None))
    marked.subject = marked.subject + 1000
    write_npz(path, marked.to_arrays(), ds.fingerprint)
    MEMORY.clear()
    assert (sd.handid_like(N, seed=0, cache_dir=cache).subject >= 1000).all()
    write_npz(path, ds.to_arrays(), ds.fingerprint)  # restore
    MEMORY.clear()


def test_depth_is_held_as_uint16_and_arrays_are_read_only(sets):
    ds = sets["nyu"]
    assert ds.depth_dmm.dtype == np.uint16
    assert ds.nbytes < 3 * ds.depth_dmm.nbytes  # depth dominates: 2 bytes a pixel, no float copies
    np.testing.assert_allclose(ds.depth_mm_at(3), ds.depth_dmm[3] / 10.0, rtol=1e-7)
    np.testing.assert_array_equal(ds.depth_at(slice(2, 4)), ds.depth[2:4])
    with pytest.raises(ValueError, match="read-only"):
        ds.keypoints[0, 0, 0] = 1.0


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_corrupt_cache_is_regenerated(tmp_path, damage):
    MEMORY.clear()  # the disk cache is under test
    ds = sd.nyu_like(3, seed=5, cache_dir=tmp_path)
    path = tmp_path / f"{ds.fingerprint}.npz"
    raw = path.read_bytes()
    path.write_bytes({"garbage": b"not a zip file", "truncated": raw[: len(raw) // 2], "empty": b""}[damage])
    with pytest.raises(DataError, match=path.name):
        read_npz(path, dset.ARRAYS)
    MEMORY.clear()
    again = sd.nyu_like(3, seed=5, cache_dir=tmp_path)
    _assert_same(ds, again)
    _assert_same(ds, dset.DepthSet.from_arrays(read_npz(path, dset.ARRAYS, ds.fingerprint), ds.fingerprint))


# ---------------------------------------------------------------------------------------- pre-processing


@pytest.mark.parametrize("name", ["nyu", "handid", "him"])
def test_crop_is_normalised_thesis_way(sets, name):
    ds = sets[name]
    ds.check()
    assert ds.depth.shape == (N, 128, 128) and ds.depth.dtype == np.float32
    assert ds.depth.min() >= -1.0 and ds.depth.max() <= 1.0
    fg = ds.depth_mm > 0
    np.testing.assert_array_equal(fg, ds.depth < 1.0)  # background exactly where depth_mm is 0
    zc = ds.centre[:, 2, None, None] * 1000.0
    expected = (ds.depth_mm - zc) / 150.0  # 300 mm cube -> [-1, 1]
    np.testing.assert_allclose(ds.depth[fg], expected[fg], atol=1e-5)
    assert np.all(np.abs(ds.depth_mm - zc)[fg] <= 150.0 + 1e-3)
    # re-centred at the mean depth of the hand: the cube centre sits within the hand's depth range
    for i in range(N):
        d = ds.depth_mm[i][fg[i]]
        assert d.min() - 20.0 < zc[i, 0, 0] < d.max() + 20.0
    # the cube centre projects onto the crop centre (pixel centres at integers: 63.5)
    uvw = np.einsum("nij,nj->ni", ds.K, ds.centre)
    np.testing.assert_allclose(uvw[:, :2] / uvw[:, 2:], 63.5, atol=1e-6)
    # depth is stored on a 0.1 mm grid
    assert ds.depth_dmm.dtype == np.uint16


@pytest.mark.parametrize("name", ["nyu", "nyu_test", "handid", "him"])
def test_true_keypoints_project_onto_the_hand(sets, name):
    ds = sets[name]
    fg = _on_foreground(ds, ds.keypoints_true)
    assert fg.mean() > 0.75, fg.mean()
    # and the keypoints lie near the observed surface (inside fingers, not centimetres away)
    med, _ = median_mean(dset.mdpc_of(ds, ds.keypoints_true))
    assert 1.0 < med < 15.0, med


def test_nyu_views_are_at_nyu_distances(sets):
    z = sets["nyu"].centre[:, 2]
    assert np.all((z > 0.35) & (z < 0.85))


# ---------------------------------------------------------------------------------------- labels


def test_nyu_labels_are_the_true_keypoints(sets):
    ds = sets["nyu"]
    np.testing.assert_array_equal(ds.keypoints, ds.keypoints_true)
    assert ds.label3d.all() and not ds.label2d.any()
    np.testing.assert_allclose(np.linalg.norm(ds.rays, axis=-1), 1.0)


def test_him_labels_project_right_but_sit_off_the_joints(sets):
    ds = sets["him"]
    assert ds.label3d.all()
    uvw_l = np.einsum("nij,nkj->nki", ds.K, ds.keypoints)
    uvw_t = np.einsum("nij,nkj->nki", ds.K, ds.keypoints_true)
    np.testing.assert_allclose(uvw_l[..., :2] / uvw_l[..., 2:], uvw_t[..., :2] / uvw_t[..., 2:], atol=1e-6)
    err_mm = 1000.0 * np.linalg.norm(ds.keypoints - ds.keypoints_true, axis=-1)
    assert err_mm.mean() > 10.0
    # pose dependent: not one constant offset
    assert err_mm.std() > 3.0
    lab, _ = median_mean(dset.mdpc_of(ds))
    true, _ = median_mean(dset.mdpc_of(ds, ds.keypoints_true))
    assert lab > 1.5 * true, (lab, true)


def test_him_bias_formula_by_hand():
    # one keypoint straight ahead, dorsal normal towards the camera, 30 deg flexion on the base joint
    kp = np.zeros((1, 21, 3))
    kp[..., 2] = 0.5
    dorsal = np.zeros((1, 21, 3))
    dorsal[..., 2] = -1.0
    angles = np.zeros((1, 20))
    angles[0, 4] = np.deg2rad(30.0)  # index MCP flexion -> keypoints 6, 7, 8 are distal to it
    b = sd.him_bias_mm(kp, dorsal, angles, h_dorsal=30.0, h_flex=10.0, h_0=10.0)
    np.testing.assert_allclose(b[0, 0], -30.0 + 10.0)  # wrist: no flexion
    np.testing.assert_allclose(b[0, 5], -20.0)  # index MCP: its own flexion is not proximal
    np.testing.assert_allclose(b[0, 6:9], -20.0 + 10.0 * np.deg2rad(30.0))


def test_handid_occluded_keypoints_are_exactly_the_2d_only_ones(sets):
    ds = sets["handid"]
    lab6 = np.zeros(21, bool)
    lab6[list(LAB_6)] = True
    np.testing.assert_array_equal(ds.label3d | ds.label2d, np.broadcast_to(lab6, ds.label3d.shape))
    assert not (ds.label3d & ds.label2d).any()
    assert ds.label3d.sum() > ds.label2d.sum() > 0  # mostly visible, some occluded
    tol = dict(zip(LAB_6, sd._VISIBLE_TOL_MM, strict=True))
    px = _pixels(ds.rays, ds.K)  # the annotated pixel of every label
    for i in range(N):
        for j in LAB_6:
            c, r = px[i, j]
            z_true = ds.keypoints_true[i, j, 2] * 1000.0
            if ds.label3d[i, j]:
                d = ds.depth_mm[i, r, c]
                # visible: a hand pixel whose surface is not far in front; the label is that surface point
                assert d > 0 and z_true - d <= tol[j] + 1e-6
                np.testing.assert_allclose(ds.keypoints[i, j, 2] * 1000.0, d, atol=1e-3)
            else:
                # occluded: no hand pixel within 3 px, or the nearest one is far in front of the keypoint
                win = ds.depth_mm[i, max(r - 3, 0) : r + 4, max(c - 3, 0) : c + 4]
                rr, cc = np.nonzero(win > 0)
                if rr.size:
                    d2 = (rr + max(r - 3, 0) - r) ** 2 + (cc + max(c - 3, 0) - c) ** 2
                    if d2.min() <= 9:
                        near = win[rr[d2 == d2.min()], cc[d2 == d2.min()]]
                        assert np.all(z_true - near > tol[j])
            # the 2-D annotation is close to the true projection (click noise 1 px, snapping <= 3 px)
            t = _pixels(ds.keypoints_true[i : i + 1, j : j + 1], ds.K[i : i + 1])[0, 0]
            assert np.abs(px[i, j] - t).max() <= 8
    np.testing.assert_allclose(np.linalg.norm(ds.rays, axis=-1), 1.0)
    # 2-D-only placeholders lie on their rays
    cos = np.einsum("nkc,nkc->nk", _unit(ds.keypoints), ds.rays)
    np.testing.assert_allclose(cos[ds.label2d], 1.0, atol=1e-9)


def test_handid_has_seven_other_subjects():
    ds = sd.handid_like(14, seed=0)
    assert sorted(set(ds.subject.tolist())) == list(range(3, 10))
    assert len({tuple(b) for b in ds.betas}) == 7


# ---------------------------------------------------------------------------------------- subjects


def test_test_subjects_differ_from_the_training_subject(sets):
    train, test = sets["nyu"], sets["nyu_test"]
    assert set(train.subject.tolist()) == {0}
    np.testing.assert_array_equal(test.subject, [1] * (N // 2) + [2] * (N // 2))
    # one fixed shape per subject: bone lengths constant up to the tip vertices' pose dependence
    assert train.bone_lengths.std(axis=0).max() < 1e-3
    totals = {s: test.bone_lengths[test.subject == s].sum(axis=1).mean() for s in (1, 2)}
    t0 = train.bone_lengths.sum(axis=1).mean()
    assert totals[1] > t0 + 0.03 and totals[2] < t0 - 0.03, (totals, t0)  # metres summed over 20 bones
    # per-subject bone-length vectors are well separated (k-means of the ground truth is perfect)
    b1, b2 = (test.bone_lengths[test.subject == s] for s in (1, 2))
    gap = np.linalg.norm(b1.mean(0) - b2.mean(0))
    spread = max(np.linalg.norm(b1 - b1.mean(0), axis=1).max(), np.linalg.norm(b2 - b2.mean(0), axis=1).max())
    assert gap > 5 * spread


# ---------------------------------------------------------------------------------------- real NYU format


@pytest.fixture(scope="module")
def nyu_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("nyu")
    depth, joints = sd.nyu_format_frames(4, seed=0, split="test")
    write_nyu_fixture(root, depth, joints, split="test")
    write_nyu_fixture(root, depth[:2], joints[:2], split="train")
    return root, joints


def test_keypoints21_to_nyu36_inverts_the_all21_mapping(sets):
    kp = sets["nyu"].keypoints_true
    np.testing.assert_allclose(np.einsum("kj,njc->nkc", NYU_TO_21, keypoints21_to_nyu36(kp)), kp, atol=1e-12)


def test_nyu_folder_round_trips_to_a_depthset(nyu_root, tmp_path):
    root, joints = nyu_root
    ds = mdata.nyu_from_folder(root, "test", cache_dir=tmp_path)
    ds.check()
    assert len(ds) == 4 and ds.source == "nyu"
    kp = np.einsum("kj,njc->nkc", NYU_TO_21, joints)
    np.testing.assert_allclose(ds.keypoints, kp, atol=1e-9)
    np.testing.assert_array_equal(ds.keypoints_true, ds.keypoints)
    assert ds.label3d.all() and not ds.label2d.any()
    np.testing.assert_array_equal(ds.subject, 1)  # frames 0..2439 are NYU test subject 1
    assert np.isnan(ds.betas).all()
    assert ds.depth.min() >= -1.0 and ds.depth.max() <= 1.0
    np.testing.assert_array_equal(ds.depth_mm > 0, ds.depth < 1.0)
    assert _on_foreground(ds, ds.keypoints).mean() > 0.75
    med, _ = median_mean(dset.mdpc_of(ds))
    assert 1.0 < med < 15.0
    # the same hands as the crop renderer: the same keypoints and a similar crop
    ref = sd.nyu_like(4, seed=0, split="test")
    np.testing.assert_allclose(ref.keypoints_true, ds.keypoints, atol=1e-9)
    np.testing.assert_allclose(ds.centre, ref.centre, atol=0.02)
    ratio = (ds.depth_mm > 0).sum((1, 2)) / (ref.depth_mm > 0).sum((1, 2))
    assert np.all((ratio > 0.8) & (ratio < 1.25))
    _assert_same(ds, mdata.nyu_from_folder(root, "test", cache_dir=tmp_path))  # cache hit
    train = mdata.nyu_from_folder(root, "train", n=1)
    assert len(train) == 1 and train.subject.tolist() == [0]


def test_nyu_test_subject_split_index():
    assert mdata.NYU_TEST_SUBJECT_SPLIT == 2440
    np.testing.assert_array_equal(mdata._even_subset(10, 4), [0, 3, 6, 9])
    np.testing.assert_array_equal(mdata._even_subset(3, None), [0, 1, 2])


@pytest.mark.parametrize("case", ["missing_root", "missing_split", "bad_mat"])
def test_bad_nyu_folder_is_one_line_data_error(tmp_path, case):
    root = tmp_path / "nyu"
    if case != "missing_root":
        (root / "test").mkdir(parents=True)
    if case == "bad_mat":
        (root / "test" / "joint_data.mat").write_bytes(b"garbage")
    with pytest.raises(DataError) as e:
        mdata.nyu_from_folder(root, "test" if case != "missing_split" else "train")
    msg = str(e.value)
    assert "\n" not in msg and str(root) in msg, msg


# ---------------------------------------------------------------------------------------- small API


def test_subset_concat_and_argument_errors(sets):
    ds = sets["nyu"]
    sub = ds.subset(np.arange(3))
    assert len(sub) == 3
    both = dset.concat([sub, ds.subset(slice(3, 5))])
    assert len(both) == 5
    np.testing.assert_array_equal(both.keypoints, ds.keypoints[:5])
    with pytest.raises(ValueError, match="mixed sources"):
        dset.concat([ds, sets["him"]])
    with pytest.raises(ValueError, match="split"):
        sd.nyu_like(2, split="val")
    with pytest.raises(ValueError, match="bias_mm"):
        sd.him_like(2, bias_mm={"h": 1.0})
    empty = sd.nyu_like(0)
    assert len(empty) == 0 and empty.depth.shape == (0, 128, 128)
