"""FreiHAND-like data, FreiHAND's layout, FreiHAND's evaluation (hands.papers.html.freihand / freieval)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.linalg import orthogonal_procrustes
from scipy.spatial import procrustes as scipy_procrustes
from scipy.spatial.transform import Rotation

from hands.data.cache import fingerprint, read_npz
from hands.errors import DataError, HandsError
from hands.metrics.alignment import align_similarity
from hands.metrics.pose import auc_0_50mm
from hands.models.keypoints import BONES, MANO16_FROM_KP21, TIP_KP21
from hands.papers.html import freieval, freihand
from hands.papers.html.freieval import eval_util_measures, freihand_align, freihand_scores
from hands.papers.html.freihand import (
    FreiSet,
    generate_freihand,
    make_freihand,
    mano_to_mesh,
    read_freihand,
    write_freihand_fixture,
)

CFG = {"image_px": 32, "n_samples": 3}
SEED = 5


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("frei_cache")


@pytest.fixture(scope="module")
def frei(cache) -> FreiSet:
    return make_freihand(CFG, SEED, cache)


# ------------------------------------------------------------------------------------------ data
def test_keypoint_order_is_freihands():
    # FreiHAND's get_keypoints_from_mesh_ch mapping {mano_id: freihand_id}, transcribed
    mapping = {0: 0, 1: 5, 2: 6, 3: 7, 4: 9, 5: 10, 6: 11, 7: 17, 8: 18, 9: 19, 10: 13, 11: 14, 12: 15, 13: 1, 14: 2}
    mapping[15] = 3
    assert tuple(mapping[j] for j in range(16)) == freihand.FREIHAND_FROM_MANO16 == MANO16_FROM_KP21
    assert sorted(set(range(21)) - set(mapping.values())) == list(TIP_KP21)  # kpId2vertices keys 4, 8, ..., 20
    # plot_hand's bones: each finger from the wrist, base to tip
    fh_bones = [(0 if i == 0 else 4 * f + i, 4 * f + i + 1) for f in range(5) for i in range(4)]
    assert tuple(fh_bones) == BONES


def test_shapes_dtypes(frei):
    n, px = CFG["n_samples"], CFG["image_px"]
    assert len(frei) == n and frei.image_px == (px, px)
    assert frei.rgb.shape == (n, px, px, 3) and frei.rgb.dtype == np.uint8
    assert frei.mask.shape == (n, px, px) and frei.mask.dtype == bool
    assert frei.K.shape == (n, 3, 3) and frei.xyz.shape == (n, 21, 3) and frei.mano.shape == (n, 61)
    assert frei.verts.shape == (n, 778, 3)
    assert np.all(frei.mask.sum(axis=(1, 2)) > 10)
    assert np.allclose(frei.K[:, 0, 0], frei.K[:, 1, 1]) and np.all(frei.K[:, 2] == [0.0, 0.0, 1.0])
    assert np.all(frei.xyz[..., 2] > 0.3)
    hand = frei.rgb[frei.mask].astype(float).mean(0)
    assert hand[0] > hand[2]  # skin: more red than blue
    assert not frei.rgb.flags.writeable


def test_determinism_and_cache(frei, cache):
    c = freihand.freihand_config(CFG)
    fp = fingerprint("html.freihand", freihand.GENERATOR_VERSION, seed=SEED, **c)
    on_disk = FreiSet.from_arrays(read_npz(cache / f"{fp}.npz", ("rgb", "mask"), fp))
    again = generate_freihand(CFG["image_px"], CFG["n_samples"], SEED)
    for k, v in frei.to_arrays().items():
        assert np.array_equal(v, getattr(again, k)), k
        assert np.array_equal(v, getattr(on_disk, k)), k
    other = generate_freihand(CFG["image_px"], 2, SEED + 1)
    assert not np.allclose(other.xyz, frei.xyz[:2])


def test_params_reproduce_xyz_verts(frei):
    xyz, verts = mano_to_mesh(frei.mano, frei.K, "builtin")
    assert np.abs(xyz - frei.xyz).max() < 1e-9 and np.abs(verts - frei.verts).max() < 1e-9
    # FreiHAND's split_theta / get_focal_pp / recover_root, transcribed: keypoint 9 sits at xyz_root
    for m, K, x in zip(frei.mano, frei.K, frei.xyz, strict=True):
        uv_root, scale = m[58:60], m[60:]
        focal, pp = 0.5 * (K[0, 0] + K[1, 1]), K[:2, 2]
        root = np.concatenate([uv_root - pp, [focal]]) / scale
        assert np.allclose(root, x[9], atol=1e-12)
    # the 45 finger parameters are relative to hands_mean (use_mean_pose=True)
    model = freihand._model("builtin")
    p = freihand.mano_to_params(frei.mano, frei.K, model)
    assert np.allclose(p["pose"] - np.asarray(model.data.hands_mean), frei.mano[:, 3:48])


def test_xyz_projects_onto_mask(frei):
    uv = frei.uv()
    px = CFG["image_px"]
    assert np.all(uv >= 0) and np.all(uv <= px - 1)
    r, c = np.rint(uv[..., 1]).astype(int), np.rint(uv[..., 0]).astype(int)
    m = frei.mask
    grown = m.copy()  # 1-pixel dilation: the fingertips are surface points, thinner than a pixel at 32 px
    grown[:, 1:] |= m[:, :-1]
    grown[:, :-1] |= m[:, 1:]
    grown[:, 1:, :] |= m[:, :-1, :]
    grown[:, :-1, :] |= m[:, 1:, :]
    hit = grown[np.arange(len(frei))[:, None], r, c]
    assert hit.mean() >= 0.95
    assert m[np.arange(len(frei))[:, None], r, c].mean() >= 0.7


def test_fixture_round_trip(frei, tmp_path):
    root = write_freihand_fixture(tmp_path / "fh", frei)
    assert (root / "training" / "rgb" / "00000002.jpg").is_file()
    assert np.shape(json.loads((root / "training_mano.json").read_text())) == (3, 1, 61)
    back = read_freihand(root)
    for k in ("K", "xyz", "verts", "mano", "mask"):
        assert np.array_equal(getattr(back, k), getattr(frei, k)), k
    assert np.abs(back.rgb.astype(int) - frei.rgb).mean() < 8
    assert len(read_freihand(root, limit=2)) == 2
    no_mask = FreiSet(**{**frei.subset(slice(0, 2)).to_arrays(), "mask": None})
    ev = write_freihand_fixture(tmp_path / "ev", no_mask, split="evaluation")
    assert read_freihand(ev, "evaluation").mask is None


def _one_line_data_error(fn, *needles):
    with pytest.raises(DataError) as err:
        fn()
    msg = str(err.value)
    assert "\n" not in msg and all(s in msg for s in needles), msg


def test_reader_errors(frei, tmp_path):
    root = write_freihand_fixture(tmp_path / "fh", frei.subset(slice(0, 2)))
    (root / "training_verts.json").write_text("[[[0.0, 1.0")
    _one_line_data_error(lambda: read_freihand(root), "training_verts.json", "JSON")
    (root / "training_verts.json").write_text(json.dumps(frei.verts[:1].tolist()))
    _one_line_data_error(lambda: read_freihand(root), "training_verts.json", "1 entries")
    (root / "training_xyz.json").write_text(json.dumps(frei.xyz[:2, :20].tolist()))
    _one_line_data_error(lambda: read_freihand(root), "training_xyz.json", "21 x 3")
    (root / "training_mano.json").write_text(json.dumps([[frei.mano[0].tolist()], [frei.mano[1, :60].tolist()]]))
    _one_line_data_error(lambda: read_freihand(root), "training_mano.json", "MANO vectors")
    (root / "training_K.json").unlink()
    _one_line_data_error(lambda: read_freihand(root), "training_K.json", "missing")
    root = write_freihand_fixture(tmp_path / "fh2", frei.subset(slice(0, 2)))
    (root / "training" / "mask" / "00000001.jpg").unlink()
    _one_line_data_error(lambda: read_freihand(root), "00000001.jpg")
    (root / "training" / "rgb" / "00000000.jpg").write_bytes(b"not a jpeg")
    _one_line_data_error(lambda: read_freihand(root), "00000000.jpg", "unreadable")
    with pytest.raises(HandsError, match="image_px"):
        make_freihand({"image_px": 8}, 0, None)


# ------------------------------------------------------------------------------------------ evaluation
def _random_pair(rng, b=4, n=21, noise=0.004):
    gt = rng.normal(size=(b, n, 3)) * 0.04 + [0.0, 0.0, 0.5]
    R = Rotation.random(b, random_state=rng).as_matrix()
    pred = 1.3 * np.einsum("bij,bnj->bni", R, gt) + rng.normal(size=(b, 1, 3)) + noise * rng.normal(size=gt.shape)
    return gt, pred


def test_procrustes_matches_scipy_reference():
    gt, pred = _random_pair(np.random.default_rng(0), noise=0.01)
    al = freihand_align(gt, pred)
    for b in range(len(gt)):
        g = gt[b] - gt[b].mean(0)
        ref_g, ref_p, _ = scipy_procrustes(gt[b], pred[b])  # both standardised, pred rotated and scaled onto gt
        assert np.allclose(g / np.linalg.norm(g), ref_g, atol=1e-12)
        assert np.allclose((al[b] - gt[b].mean(0)) / np.linalg.norm(g), ref_p, atol=1e-7)


def test_freihand_alignment_vs_shared_alignment():
    gt, pred = _random_pair(np.random.default_rng(1), noise=0.003)
    assert np.allclose(freihand_align(gt, pred), align_similarity(pred, gt), atol=1e-8)
    # a mirrored copy: orthogonal_procrustes reflects, the shared (proper-rotation) alignment cannot
    mirrored = gt * [-1.0, 1.0, 1.0]
    assert np.abs(freihand_align(gt, mirrored) - gt).max() < 1e-7  # the 1e-8 added to the norms
    assert np.abs(align_similarity(mirrored, gt) - gt).max() > 1e-3


def test_zero_error_for_similar_copy():
    rng = np.random.default_rng(2)
    gt_xyz, pred_xyz = _random_pair(rng, noise=0.0)
    gt_v = rng.normal(size=(4, 778, 3)) * 0.04
    R = Rotation.random(4, random_state=rng).as_matrix()
    pred_v = 0.7 * np.einsum("bij,bnj->bni", R, gt_v) - 0.2
    s = freihand_scores(pred_xyz, pred_v, gt_xyz, gt_v)
    assert s["kp_error_cm"] < 1e-5 and s["mesh_error_cm"] < 1e-5  # 0.1 um: the 1e-8 of the norms
    assert s["f_at_5mm"] == s["f_at_15mm"] == 1.0
    # errors of ~1e-9 m miss only the first threshold, 0 (counted by <= for exact zeros alone)
    assert np.isclose(s["kp_auc"], 1.0 - 0.5 / 99) and np.isclose(s["mesh_auc"], 1.0 - 0.5 / 99)
    assert s["kp_error_cm_unaligned"] > 1.0 and s["f_at_5mm_unaligned"] < 1.0
    assert set(freieval.TABLE_A2_COLUMNS.values()) <= set(s)


def test_pck_auc_edges():
    t = np.linspace(0.0, 0.05, 100)
    e = np.full((3, 2), t[10])  # every error exactly on threshold 10
    _, _, auc, pck, thr = eval_util_measures(e)
    assert np.array_equal(thr, t)
    assert pck[10] == 1.0 and pck[9] == 0.0  # <= counts the tie
    assert eval_util_measures(np.zeros((2, 3)))[2] == 1.0
    assert eval_util_measures(np.full((2, 3), 0.0501))[2] == 0.0
    last = eval_util_measures(np.full((2, 3), 0.05))  # correct only at the last threshold
    assert last[3][-1] == 1.0 and np.isclose(last[2], 0.5 / 99)
    # per-keypoint means (EvalUtil), not pooled: equal when every keypoint is seen in every sample
    e = np.random.default_rng(3).uniform(0, 0.06, (7, 21))
    assert np.isclose(eval_util_measures(e)[2], auc_0_50mm(1000.0 * e), atol=1e-12)


def test_fscore_strict_threshold():
    y = np.arange(30) * 0.1
    gt = np.stack([np.zeros(30), y, np.ones(30)], axis=1)
    pred = gt + [0.005, 0.0, 0.0]  # every nearest distance exactly 5 mm
    xyz = np.random.default_rng(4).normal(size=(1, 21, 3))
    s = freihand_scores(xyz, pred[None], xyz, gt[None])
    assert s["f_at_5mm_unaligned"] == 0.0 and s["f_at_15mm_unaligned"] == 1.0
    near = gt + [0.0049, 0.0, 0.0]
    assert freihand_scores(xyz, near[None], xyz, gt[None])["f_at_5mm_unaligned"] == 1.0


# FreiHAND's eval.py main() loop, transcribed (numpy pairwise distances in place of open3d)
def _fh_fscore(gt, pr, th):
    d = np.linalg.norm(gt[:, None] - pr[None], axis=-1)
    d1, d2 = d.min(axis=1), d.min(axis=0)
    recall = float(sum(x < th for x in d2)) / float(len(d2))
    precision = float(sum(x < th for x in d1)) / float(len(d1))
    return 2 * recall * precision / (recall + precision) if recall + precision > 0 else 0


def _fh_align(mtx1, mtx2, return_trafo=False):
    t1, t2 = mtx1.mean(0), mtx2.mean(0)
    mtx1_t, mtx2_t = mtx1 - t1, mtx2 - t2
    s1 = np.linalg.norm(mtx1_t) + 1e-8
    mtx1_t /= s1
    s2 = np.linalg.norm(mtx2_t) + 1e-8
    mtx2_t /= s2
    R, s = orthogonal_procrustes(mtx1_t, mtx2_t)
    if return_trafo:
        return R, s, s1, t1 - t2
    return np.dot(mtx2_t, R.T) * s * s1 + t1


def _fh_measures(dists):  # EvalUtil.feed + get_measures(0.0, 0.05, 100), all visible
    data = [list(col) for col in np.asarray(dists).T]
    thresholds = np.linspace(0.0, 0.05, 100)
    norm = np.trapezoid(np.ones_like(thresholds), thresholds)
    means, aucs = [], []
    for d in data:
        d = np.array(d)
        means.append(np.mean(d))
        pck = np.array([np.mean((d <= t).astype("float")) for t in thresholds])
        aucs.append(np.trapezoid(pck, thresholds) / norm)
    return np.mean(means), np.mean(aucs)


def test_agrees_with_transcription_of_freihand_eval():
    rng = np.random.default_rng(5)
    gt_x, pr_x = _random_pair(rng, b=3, noise=0.01)
    gt_v, pr_v = _random_pair(rng, b=3, n=60, noise=0.006)
    s = freihand_scores(pr_x, pr_v, gt_x, gt_v)
    al_x = [_fh_align(g, p) for g, p in zip(gt_x, pr_x, strict=True)]
    al_v = [_fh_align(g, p) for g, p in zip(gt_v, pr_v, strict=True)]
    for suffix, px, pv in (("", al_x, al_v), ("_unaligned", pr_x, pr_v)):
        kp = _fh_measures([np.linalg.norm(g - p, axis=1) for g, p in zip(gt_x, px, strict=True)])
        me = _fh_measures([np.linalg.norm(g - p, axis=1) for g, p in zip(gt_v, pv, strict=True)])
        assert np.isclose(s[f"kp_error_cm{suffix}"], 100 * kp[0], rtol=1e-10)
        assert np.isclose(s[f"kp_auc{suffix}"], kp[1], rtol=1e-10)
        assert np.isclose(s[f"mesh_error_cm{suffix}"], 100 * me[0], rtol=1e-10)
        assert np.isclose(s[f"mesh_auc{suffix}"], me[1], rtol=1e-10)
        for th, key in ((0.005, "f_at_5mm"), (0.015, "f_at_15mm")):
            ref = np.mean([_fh_fscore(g, p, th) for g, p in zip(gt_v, pv, strict=True)])
            assert np.isclose(s[key + suffix], ref, rtol=1e-12)
    assert 0.0 < s["f_at_5mm"] < s["f_at_15mm"] <= 1.0 and 0.0 < s["kp_auc"] < 1.0


def test_non_mano_mesh_uses_keypoint_transform():
    rng = np.random.default_rng(6)
    gt_x, pr_x = _random_pair(rng, b=2)
    gt_v, pr_v = rng.normal(size=(2, 50, 3)) * 0.04, rng.normal(size=(2, 40, 3)) * 0.04
    s = freihand_scores(pr_x, pr_v, gt_x, gt_v)
    assert np.isnan(s["mesh_error_cm"]) and np.isnan(s["mesh_auc"])
    ref = []
    for g, p, gv, pv in zip(gt_x, pr_x, gt_v, pr_v, strict=True):  # eval.py's align_by_trafo branch
        R, sc, s1, t1 = _fh_align(g, p, return_trafo=True)
        t2 = pv.mean(0)
        ref.append(_fh_fscore(gv, np.dot(pv - t2, R.T) * sc * s1 + t1 + t2, 0.015))
    assert np.isclose(s["f_at_15mm"], np.mean(ref))


def test_score_input_errors():
    x, v = np.zeros((2, 21, 3)), np.zeros((2, 30, 3))
    with pytest.raises(ValueError, match="pred_xyz"):
        freihand_scores(np.zeros((2, 20, 3)), v, x, v)
    with pytest.raises(ValueError, match="same number"):
        freihand_scores(x[:1], v, x, v)
    with pytest.raises(ValueError, match="non-finite"):
        freihand_scores(x, v, x, np.full((2, 30, 3), np.nan))
