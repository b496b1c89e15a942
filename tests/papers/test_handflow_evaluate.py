"""Chapter-6 metrics on small arrays made here: Table 6.1, MMD^2 (Tables 6.2 / 6.3), Table A.1, std, view selection,
figures."""

import math

import numpy as np
import pytest

from hands.metrics.distribution import DEFAULT_SIGMAS_M
from hands.papers.handflow import evaluate, figures, viewselect
from hands.papers.handflow.evaluate import (
    KEYS,
    best_of_samples_mpjpe_mm,
    closest_farthest_mpjpe_mm,
    mean_std_mm,
    mmd2_table,
    score_distribution,
)

MM = 1e-3


def hand_pose(rng, n=1):
    """``(n, 2, 21, 3)`` two-hand joints ~0.5 m in front of the camera, hands ~10 cm apart."""
    p = rng.normal(size=(n, 2, 21, 3)) * 0.03
    p[:, :, :, 2] += 0.5
    p[:, 1, :, 0] += 0.1
    return p


def shifted(p, t_right, t_left):
    out = p.copy()
    out[:, 0] += np.asarray(t_right) * MM
    out[:, 1] += np.asarray(t_left) * MM
    return out


# ----------------------------------------------------------------------------------------- Table 6.1


def table_61_case():
    """One image: ann 0 (GT) moved 20 mm, ann 1 10 mm (both hands), ann 2 left hand 6 mm, ann 3 rejected 100 mm."""
    rng = np.random.default_rng(0)
    pred = hand_pose(rng)
    anns = [
        shifted(pred, [20, 0, 0], [20, 0, 0]),  # Global 20, RRR 0
        shifted(pred, [10, 0, 0], [10, 0, 0]),  # Global 10, RRR 0
        shifted(pred, [0, 0, 0], [0, 6, 0]),  # Global 3, RRR 3
        shifted(pred, [100, 0, 0], [0, 0, 0]),  # rejected
    ]
    a = np.stack(anns, axis=1)
    accepted = np.array([[True, True, True, False]])
    visible = np.ones((1, 2, 21), dtype=bool)
    return pred, a, accepted, visible


def test_closest_farthest_per_metric_values():
    pred, a, acc, vis = table_61_case()
    vis[0, 0, 8] = False  # one occluded joint; translations leave RR at 0
    out = closest_farthest_mpjpe_mm(pred, a, acc, vis)
    assert out["min_global_mm"] == pytest.approx(3.0) and out["max_global_mm"] == pytest.approx(20.0)
    assert out["min_rrr_mm"] == pytest.approx(0.0, abs=1e-9) and out["max_rrr_mm"] == pytest.approx(3.0)
    assert out["min_rr_occluded_mm"] == pytest.approx(0.0, abs=1e-9)
    # "global": the Global-closest annotation (ann 2) for every metric -> its RRR 3; farthest (ann 0) -> RRR 0
    one = closest_farthest_mpjpe_mm(pred, a, acc, vis, select="global")
    assert one["min_global_mm"] == pytest.approx(3.0) and one["max_global_mm"] == pytest.approx(20.0)
    assert one["min_rrr_mm"] == pytest.approx(3.0) and one["max_rrr_mm"] == pytest.approx(0.0, abs=1e-9)
    acc[0, 3] = True  # the 100 mm annotation now counts: Global max = (100 + 0) / 2
    assert closest_farthest_mpjpe_mm(pred, a, acc, vis)["max_global_mm"] == pytest.approx(50.0)
    with pytest.raises(ValueError, match="select"):
        closest_farthest_mpjpe_mm(pred, a, acc, vis, select="nearest")


def naive_min_max(pred, a, acc, mask, align):
    lo, hi = [], []
    for i in range(len(pred)):
        vals = []
        for k in range(a.shape[1]):
            if not acc[i, k] or not mask[i].any():
                continue
            p, g = pred[i].copy(), a[i, k].copy()
            if align == "rrr":
                p, g = p - p[0, 0], g - g[0, 0]
            if align == "rr":
                p, g = p - p[:, :1], g - g[:, :1]
            vals.append(1000 * np.linalg.norm(p - g, axis=-1)[mask[i]].mean())
        if vals:
            lo.append(min(vals))
            hi.append(max(vals))
    return np.mean(lo), np.mean(hi)


def test_closest_farthest_matches_naive_and_orders():
    rng = np.random.default_rng(1)
    n, a_n = 4, 5
    pred = hand_pose(rng, n)
    a = pred[:, None] + rng.normal(size=(n, a_n, 2, 21, 3)) * 0.01
    acc = rng.random((n, a_n)) < 0.7
    acc[:, 0] = True
    vis = rng.random((n, 2, 21)) < 0.6
    vis[2] = True  # image 2: nothing occluded -> skipped for RR*
    out = closest_farthest_mpjpe_mm(pred, a, acc, vis)
    full = np.ones_like(vis)
    for key, mask, align in (("global", full, "global"), ("rrr", full, "rrr"), ("rr_occluded", ~vis, "rr")):
        lo, hi = naive_min_max(pred, a, acc, mask, align)
        assert out[f"min_{key}_mm"] == pytest.approx(lo) and out[f"max_{key}_mm"] == pytest.approx(hi)
        assert out[f"min_{key}_mm"] < out[f"max_{key}_mm"]


def test_rr_star_only_occluded_joints():
    pred, a, acc, vis = table_61_case()
    vis[0, 1, 3] = False  # the left thumb tip is occluded
    base = closest_farthest_mpjpe_mm(pred, a, acc, vis)
    moved = a.copy()
    moved[0, 1, 0, 8] += [0.2, 0, 0]  # a VISIBLE joint of ann 1 moved 200 mm: RR* unchanged
    out = closest_farthest_mpjpe_mm(pred, moved, acc, vis)
    assert out["max_rr_occluded_mm"] == pytest.approx(base["max_rr_occluded_mm"], abs=1e-9)
    assert out["max_rrr_mm"] > base["max_rrr_mm"]  # ... while RRR sees it
    moved[0, 1, 1, 3] += [0, 0.04, 0]  # the OCCLUDED joint of ann 1 moved 40 mm: RR* max = 40 mm
    assert closest_farthest_mpjpe_mm(pred, moved, acc, vis)["max_rr_occluded_mm"] == pytest.approx(40.0)
    vis[:] = True
    none = closest_farthest_mpjpe_mm(pred, moved, acc, vis)
    assert none["min_rr_occluded_mm"] is None and none["max_rr_occluded_mm"] is None


# ----------------------------------------------------------------------------------------- MMD^2


def gaussian_sets(rng, n_img, s, spread_mm, shift_mm=0.0):
    base = hand_pose(rng, n_img)
    x = base[:, None] + rng.normal(size=(n_img, s, 2, 21, 3)) * spread_mm * MM
    y = base[:, None] + rng.normal(size=(n_img, s, 2, 21, 3)) * spread_mm * MM
    return x, y + shift_mm * MM


def test_mmd_identical_near_zero_and_grows_with_shift():
    rng = np.random.default_rng(2)
    x, y = gaussian_sets(rng, 2, 40, 1.0)
    acc = np.ones(y.shape[:2], dtype=bool)
    same = mmd2_table(x, y, acc)
    for key in evaluate.MMD_KEYS:
        assert abs(same[key]) < 0.05
    assert same["n_mmd_images"] == 2
    # the cross term k_xy: high for matching 1-mm sets, ~0 once the sets are farther apart than the kernels reach
    far = mmd2_table(x, y + 100 * MM, acc)
    assert same["cross_global"] > 0.5 and far["cross_global"] < 1e-3
    assert far["cross_rr"] == pytest.approx(same["cross_rr"])
    vals = [mmd2_table(x, y + d * MM, acc)["mmd2_global"] for d in (1.0, 3.0, 10.0)]
    assert same["mmd2_global"] < vals[0] < vals[1] < vals[2]
    # a shift of both hands together is removed by the RRR and RR alignments
    moved = mmd2_table(x, y + 10 * MM, acc)
    assert moved["mmd2_rrr"] == pytest.approx(same["mmd2_rrr"]) and moved["mmd2_rr"] == pytest.approx(same["mmd2_rr"])


def test_mmd_wide_spread_matches_per_kernel_loop():
    # ~2 cm per coordinate (the thesis's sample spread): most narrow-kernel values underflow, which the shared
    # mmd2 leaves out below exp(-700); the result must equal a plain per-kernel evaluation
    rng = np.random.default_rng(12)
    x, y = rng.normal(size=(30, 126)) * 0.02, rng.normal(size=(25, 126)) * 0.02 + 0.004
    n, m = len(x), len(y)
    vals = []
    for s in DEFAULT_SIGMAS_M:
        k = lambda a, b, s=s: np.exp(-((a[:, None] - b[None]) ** 2).sum(-1) / (2 * s * s))  # noqa: E731
        vals.append((k(x, x).sum() - n) / (n * (n - 1)) + (k(y, y).sum() - m) / (m * (m - 1)) - 2 * k(x, y).mean())
    from hands.metrics.distribution import mmd2

    assert mmd2(x, y) == pytest.approx(np.mean(vals), abs=1e-14)
    assert mmd2(x, y, DEFAULT_SIGMAS_M[::-1]) == pytest.approx(np.mean(vals), abs=1e-14)  # any sigma order


def test_mmd_uses_only_accepted_and_skips_single_annotation():
    rng = np.random.default_rng(3)
    x, y = gaussian_sets(rng, 2, 10, 1.0)
    acc = np.ones(y.shape[:2], dtype=bool)
    far = y.copy()
    far[:, 5:] += 0.05
    acc_part = acc.copy()
    acc_part[:, 5:] = False
    assert mmd2_table(x, far, acc_part)["mmd2_global"] == pytest.approx(
        mmd2_table(x, y[:, :5], acc[:, :5])["mmd2_global"]
    )
    acc_part[0, 1:] = False  # image 0: only the GT -> skipped
    out = mmd2_table(x, far, acc_part)
    assert out["n_mmd_images"] == 1
    assert out["mmd2_rr"] == pytest.approx(mmd2_table(x[1:], y[1:, :5], acc[1:, :5])["mmd2_rr"])
    acc_part[1, 1:] = False
    assert mmd2_table(x, far, acc_part)["mmd2_global"] is None


def test_dirac_first_term_is_one():
    rng = np.random.default_rng(4)
    mode = hand_pose(rng, 1)
    y = mode[:, None] + rng.normal(size=(1, 6, 2, 21, 3)) * 2 * MM
    acc = np.ones((1, 6), dtype=bool)
    out = mmd2_table(None, y, acc, mode=mode)
    yf, xf = y[0].reshape(6, -1), mode[0].ravel()
    expected = []
    for s in DEFAULT_SIGMAS_M:  # Eq. A.6 with k(x, x) = 1 as the first term
        k = lambda a, b, s=s: math.exp(-float(np.sum((a - b) ** 2)) / (2 * s * s))  # noqa: E731
        kyy = sum(k(yf[i], yf[j]) for i in range(6) for j in range(6) if i != j) / 30
        kxy = sum(k(xf, yf[j]) for j in range(6)) / 6
        expected.append(1.0 + kyy - 2 * kxy)
    assert out["mmd2_global"] == pytest.approx(np.mean(expected), abs=1e-12)
    for s in (1, 7):  # the prediction repeated: the same value for any n
        rep = np.repeat(mode[:, None], s, axis=1)
        assert mmd2_table(rep, y, acc)["mmd2_global"] == pytest.approx(out["mmd2_global"], abs=1e-12)
    assert out["mmd2_global"] > mmd2_table(y[:, :3] + 0.0, y[:, 3:], acc[:, 3:])["mmd2_global"]


# ----------------------------------------------------------------------------------------- Table A.1, std


def test_best_of_samples_below_mode_and_matches_naive():
    rng = np.random.default_rng(5)
    n, s = 3, 8
    gt = hand_pose(rng, n)
    samples = gt[:, None] + rng.normal(size=(n, s, 2, 21, 3)) * 0.01
    mode = samples[:, 3]
    out = best_of_samples_mpjpe_mm(samples, mode, gt)
    for al in ("global", "rrr", "rr"):
        assert out[f"best_{al}_mm"] <= out[f"mode_{al}_mm"]
    naive = np.mean(
        [min(1000 * np.linalg.norm(samples[i, k] - gt[i], axis=-1).mean() for k in range(s)) for i in range(n)]
    )
    assert out["best_global_mm"] == pytest.approx(naive)
    assert out["mode_global_mm"] == pytest.approx(1000 * np.linalg.norm(mode - gt, axis=-1).mean())
    det = best_of_samples_mpjpe_mm(None, mode, gt)
    assert det["best_rrr_mm"] == pytest.approx(det["mode_rrr_mm"]) == pytest.approx(out["mode_rrr_mm"])
    assert best_of_samples_mpjpe_mm(samples, None, gt)["mode_rr_mm"] is None


def test_std_matches_numpy_on_known_gaussian():
    rng = np.random.default_rng(6)
    sig = np.array([3.0, 4.0, 12.0]) * MM  # norm 13 mm, per-axis mean 19/3 mm
    x = hand_pose(rng, 2)[:, None] + rng.normal(size=(2, 4000, 2, 21, 3)) * sig
    out = mean_std_mm(x)
    assert out["mean_std_mm"] == pytest.approx(1000 * np.linalg.norm(np.std(x, axis=1), axis=-1).mean(), rel=1e-12)
    assert out["mean_std_mm"] == pytest.approx(13.0, rel=0.03)
    assert out["mean_std_axis_mm"] == pytest.approx(19.0 / 3.0, rel=0.03)
    assert mean_std_mm(None) == {"mean_std_mm": 0.0, "mean_std_axis_mm": 0.0}


def test_score_distribution_keys_and_dirac():
    rng = np.random.default_rng(7)
    x, y = gaussian_sets(rng, 2, 6, 5.0)
    acc = np.ones(y.shape[:2], dtype=bool)
    vis = rng.random((2, 2, 21)) < 0.5
    mode = x.mean(axis=1)
    out = score_distribution(x, mode, y, acc, vis)
    assert tuple(out) == KEYS
    assert all(v is None or isinstance(v, float) for v in out.values())
    assert out["n_samples"] == 6 and out["mean_accepted"] == 6 and out["mean_std_mm"] > 0
    assert out["min_global_mm"] <= out["max_global_mm"]
    det = score_distribution(None, mode, y, acc, vis)
    assert det["n_samples"] == 1 and det["mean_std_mm"] == 0.0
    assert det["best_global_mm"] == pytest.approx(det["mode_global_mm"])
    assert det["min_rrr_mm"] == pytest.approx(out["min_rrr_mm"])
    assert det["mmd2_global"] == pytest.approx(mmd2_table(None, y, acc, mode=mode)["mmd2_global"])
    with pytest.raises(ValueError, match="annotations"):
        score_distribution(x, mode, y[:1], acc, vis)
    with pytest.raises(ValueError, match="visible"):
        score_distribution(x, mode, y, acc, vis[:, :, :5])


# ----------------------------------------------------------------------------------------- view selection


def view_case(rng, f=3, v=5, s=40):
    """Views with noise sigma_v and a bias of the same size along x: the ambiguity tracks the error."""
    gt = hand_pose(rng, f)
    sig = np.array([2.0, 5.0, 10.0, 20.0, 40.0])[:v] * MM
    samples = np.empty((f, v, s, 2, 21, 3))
    order = np.empty((f, v), dtype=int)
    for i in range(f):
        order[i] = rng.permutation(v)
        for k in range(v):
            sg = sig[order[i, k]]
            samples[i, k] = gt[i] + [sg, 0, 0] + rng.normal(size=(s, 2, 21, 3)) * sg
    return samples, gt, order


def test_view_selection_regret_ordering():
    rng = np.random.default_rng(8)
    samples, gt, order = view_case(rng)
    out = viewselect.view_selection(samples, gt)
    for kind in ("mono", "stereo"):
        assert 0 <= out[f"{kind}_regret_best_mm"] <= out[f"{kind}_regret_mean_mm"] <= out[f"{kind}_regret_worst_mm"]
    per = out["per_group"]
    np.testing.assert_array_equal(per["mono_best"], np.argmin(order, axis=1))  # the least noisy view
    np.testing.assert_array_equal(per["mono_worst"], np.argmax(order, axis=1))
    for i in range(3):
        assert set(per["stereo_best"][i]) == set(np.argsort(order[i])[:2])  # the two least noisy views
    assert out["n_groups"] == 3 and out["n_views"] == 5
    # one group over all frames: the same ordering holds
    seq = viewselect.view_selection(samples, gt, groups=[0, 0, 0], covariance="diag")
    assert seq["n_groups"] == 1
    assert seq["mono_regret_best_mm"] <= seq["mono_regret_mean_mm"] <= seq["mono_regret_worst_mm"]
    same = viewselect.view_selection(samples, gt, mode_world=samples.mean(axis=2), stereo=False)
    assert same["mono_regret_worst_mm"] == pytest.approx(out["mono_regret_worst_mm"])
    assert same["stereo_regret_best_mm"] is None
    rrr = viewselect.view_selection(samples, gt, alignment="rrr", stereo=False)
    assert rrr["mono_regret_best_mm"] <= rrr["mono_regret_worst_mm"]
    with pytest.raises(ValueError, match="mode_world"):
        viewselect.view_selection(samples, gt, mode_world=gt)
    mono = viewselect.view_selection(samples[:, :1], gt)
    assert mono["stereo_regret_best_mm"] is None and mono["mono_regret_best_mm"] == 0.0


def test_gaussian_product_closed_form():
    rng = np.random.default_rng(9)
    a, b = rng.normal(size=(2, 3, 3)), rng.normal(size=(2, 3, 3))
    cov_a, cov_b = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(3), b @ b.transpose(0, 2, 1) + 0.1 * np.eye(3)
    mu_a, mu_b = rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
    mu, cov = viewselect.gaussian_product(mu_a, cov_a, mu_b, cov_b)

    def logpdf(x, m, c):
        d = x - m
        return -0.5 * d @ np.linalg.solve(c, d) - 0.5 * np.linalg.slogdet(2 * np.pi * c)[1]

    # N(x; a) N(x; b) = const * N(x; mu, cov): the log ratio is the same at every x
    for i in range(2):
        ratios = [
            logpdf(x, mu_a[i], cov_a[i]) + logpdf(x, mu_b[i], cov_b[i]) - logpdf(x, mu[i], cov[i])
            for x in rng.normal(size=(5, 3))
        ]
        np.testing.assert_allclose(ratios, ratios[0], atol=1e-9)
    # 1-D closed form per coordinate: var = va vb / (va + vb), mu = (ma vb + mb va) / (va + vb)
    va, vb = np.array([1.0, 4.0, 0.25]), np.array([3.0, 4.0, 1.0])
    m1, v1 = viewselect.gaussian_product(np.zeros(3), va, np.array([1.0, 2.0, 3.0]), vb)
    np.testing.assert_allclose(v1, va * vb / (va + vb))
    np.testing.assert_allclose(m1, np.array([1.0, 2.0, 3.0]) * va / (va + vb))
    m2, c2 = viewselect.gaussian_product(np.zeros(3), np.diag(va), np.array([1.0, 2.0, 3.0]), np.diag(vb))
    np.testing.assert_allclose(m2, m1)
    np.testing.assert_allclose(np.diag(c2), v1)


def test_gaussian_fit_and_world_frame():
    rng = np.random.default_rng(10)
    x = rng.normal(size=(50, 2, 21, 3))
    mu, cov = viewselect.gaussian_fit(x, eps=0.0)
    np.testing.assert_allclose(cov[1, 4], np.cov(x[:, 1, 4].T, ddof=0))
    np.testing.assert_allclose(mu, x.mean(0))
    ang = 0.7
    t = np.eye(4)
    t[:3, :3] = [[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]]
    t[:3, 3] = [0.1, -0.2, 0.3]
    w = viewselect.samples_to_world(x[None, None], t[None, None])[0, 0]
    np.testing.assert_allclose(w[7, 1, 3], t[:3, :3] @ x[7, 1, 3] + t[:3, 3])
    with pytest.raises(ValueError, match="world_from_camera"):
        viewselect.samples_to_world(x, t[None])


def test_stack_views_roundtrip_and_missing_view():
    frame, view = np.array([1, 0, 1, 0]), np.array([1, 1, 0, 0])
    values = np.arange(4) * 10
    stacked, keys, views = viewselect.stack_views(values, frame, view)
    np.testing.assert_array_equal(stacked, [[30, 10], [20, 0]])
    np.testing.assert_array_equal(keys[:, 1], [0, 1])
    np.testing.assert_array_equal(views, [0, 1])
    with pytest.raises(ValueError, match="same views"):
        viewselect.stack_views(values[:3], frame[:3], view[:3])


# ----------------------------------------------------------------------------------------- figures


def is_png(path):
    data = path.read_bytes()
    return len(data) > 1000 and data[:8] == b"\x89PNG\r\n\x1a\n"


def test_figures_write_png(tmp_path):
    rng = np.random.default_rng(11)
    scores = {"HandFlowNet": {"mmd2_global": 0.5, "mmd2_rrr": 0.4, "mmd2_rr": None}, "VAE": {"mmd2_global": 0.6}}
    assert is_png(figures.mmd_bars(tmp_path / "bars.png", scores, published={"VAE": {"mmd2_rr": 0.48}}))
    k = np.array([[60.0, 0, 16], [0, 60.0, 16], [0, 0, 1]])
    mode = hand_pose(rng)[0]
    samples = mode + rng.normal(size=(40, 2, 21, 3)) * 0.005
    rgb = rng.integers(0, 255, size=(32, 32, 3), dtype=np.uint8)
    assert is_png(figures.sample_overlay(tmp_path / "overlay.png", samples, mode, k, rgb))
    assert is_png(figures.sample_overlay(tmp_path / "sub" / "overlay2.png", samples, mode, k))
    s, gt, _ = view_case(rng, f=1, v=4, s=10)
    sel = viewselect.view_selection(s, gt)
    crops = rng.integers(0, 255, size=(4, 32, 32, 3), dtype=np.uint8)
    assert is_png(figures.view_selection_figure(tmp_path / "views.png", crops, sel))
    with pytest.raises(ValueError, match="crops"):
        figures.view_selection_figure(tmp_path / "bad.png", crops[:2], sel)
