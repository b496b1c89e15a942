import math

import numpy as np
import pytest

from hands.metrics import distribution
from hands.metrics.distribution import DEFAULT_SIGMAS_M, mean_mmd2_two_hands, mmd2, mmd2_per_kernel, mmd2_two_hands


def naive_mmd2(x, y, sigma):
    def k(a, b):
        return math.exp(-float(np.sum((a - b) ** 2)) / (2 * sigma**2))

    n, m = len(x), len(y)
    kxx = sum(k(x[i], x[j]) for i in range(n) for j in range(n) if i != j) / (n * (n - 1))
    kyy = sum(k(y[i], y[j]) for i in range(m) for j in range(m) if i != j) / (m * (m - 1))
    kxy = sum(k(x[i], y[j]) for i in range(n) for j in range(m)) / (n * m)
    return kxx + kyy - 2 * kxy


def test_default_sigmas():
    assert DEFAULT_SIGMAS_M.shape == (100,)
    assert DEFAULT_SIGMAS_M[0] == pytest.approx(0.001) and DEFAULT_SIGMAS_M[-1] == pytest.approx(0.1)
    np.testing.assert_allclose(np.diff(DEFAULT_SIGMAS_M), 0.001)


def test_hand_computed_one_kernel():
    # X = Y = {0, 1}, sigma = 1: kxx = kyy = e^-1/2, kxy = (1 + 1 + 2 e^-1/2) / 4 -> MMD^2 = e^-1/2 - 1 < 0
    x = np.array([[0.0], [1.0]])
    assert mmd2(x, x, [1.0]) == pytest.approx(math.exp(-0.5) - 1.0)
    # X = {0, 1}, Y = {3, 4}: kxy = (e^-9/2 + e^-8 + e^-2 + e^-9/2) / 4
    y = np.array([[3.0], [4.0]])
    expected = 2 * math.exp(-0.5) - (2 * math.exp(-4.5) + math.exp(-8) + math.exp(-2)) / 2
    assert mmd2(x, y, [1.0]) == pytest.approx(expected)


def test_matches_naive_per_kernel_and_average():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(5, 4)) * 0.02, rng.normal(size=(6, 4)) * 0.02 + 0.01
    sig = [0.005, 0.02, 0.05]
    np.testing.assert_allclose(mmd2_per_kernel(x, y, sig), [naive_mmd2(x, y, s) for s in sig], atol=1e-12)
    assert mmd2(x, y) == pytest.approx(np.mean([naive_mmd2(x, y, s) for s in DEFAULT_SIGMAS_M]))


def test_chunking_gives_same_result(monkeypatch):
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(30, 6)) * 0.03, rng.normal(size=(20, 6)) * 0.03
    full = mmd2_per_kernel(x, y)
    monkeypatch.setattr(distribution, "_MAX_CHUNK", 700)  # < one row of distances: one sigma per block
    np.testing.assert_allclose(mmd2_per_kernel(x, y), full, atol=1e-14)


def test_same_distribution_near_zero_and_shift_increases():
    rng = np.random.default_rng(2)
    shape = (100, 2, 21, 3)  # 100 two-hand samples, d = 126
    x = rng.normal(size=shape) * 0.002
    y = rng.normal(size=shape) * 0.002
    same = mmd2(x, y)
    assert abs(same) < 0.01
    values = [mmd2(x, y + shift) for shift in (0.0, 0.002, 0.005, 0.02)]
    assert all(a < b for a, b in zip(values, values[1:], strict=False))
    assert values[-1] > 1.0
    assert mmd2(x, y + 0.005) == pytest.approx(mmd2(y + 0.005, x))  # symmetric


def test_dirac_delta_predictions():
    y = np.zeros((4, 3))
    x = np.repeat(np.array([[0.0, 0.0, 0.05]]), 100, axis=0)  # one deterministic prediction, 100 copies
    assert mmd2(y, y) == pytest.approx(0.0)
    # kxx = kyy = 1, kxy = exp(-d^2 / (2 s^2)) with d = 50 mm
    expected = np.mean(2 - 2 * np.exp(-(0.05**2) / (2 * DEFAULT_SIGMAS_M**2)))
    assert mmd2(x, y) == pytest.approx(expected)


def test_two_hand_alignments():
    rng = np.random.default_rng(3)
    ann = rng.normal(size=(50, 2, 21, 3)) * 0.002
    samples = rng.normal(size=(50, 2, 21, 3)) * 0.002
    moved = samples + [0.05, 0.0, 0.0]  # rigid shift of both hands
    assert mmd2_two_hands(moved, ann, "rrr") == pytest.approx(mmd2_two_hands(samples, ann, "rrr"))
    assert mmd2_two_hands(moved, ann, "rr") == pytest.approx(mmd2_two_hands(samples, ann, "rr"))
    assert mmd2_two_hands(moved, ann, "global") > mmd2_two_hands(samples, ann, "global") + 0.5
    left_moved = samples.copy()
    left_moved[:, 1] += 0.05  # left hand only: RR unchanged, RRR and Global not
    assert mmd2_two_hands(left_moved, ann, "rr") == pytest.approx(mmd2_two_hands(samples, ann, "rr"))
    assert mmd2_two_hands(left_moved, ann, "rrr") > mmd2_two_hands(samples, ann, "rrr") + 0.5
    batch = mean_mmd2_two_hands(np.stack([samples, moved]), np.stack([ann, ann]), "global")
    expected = (mmd2_two_hands(samples, ann) + mmd2_two_hands(moved, ann)) / 2
    assert batch == pytest.approx(expected)


def test_errors():
    with pytest.raises(ValueError, match="at least 2"):
        mmd2(np.zeros((1, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="dimension"):
        mmd2(np.zeros((2, 3)), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="positive"):
        mmd2(np.zeros((2, 3)), np.zeros((2, 3)), [0.0])


def test_mmd2_terms_recompose_mmd2_and_cross_term_matches_a_loop():
    rng = np.random.default_rng(5)
    x = rng.normal(size=(7, 2, 21, 3)) * 0.01
    y = rng.normal(size=(5, 2, 21, 3)) * 0.01 + 0.004
    kxx, kyy, kxy = distribution.mmd2_terms(x, y)
    assert mmd2(x, y) == pytest.approx(kxx + kyy - 2 * kxy, abs=1e-12)
    a, b = x.reshape(7, -1), y.reshape(5, -1)
    loop = np.mean(
        [np.mean([math.exp(-np.sum((u - v) ** 2) / (2 * s * s)) for u in a for v in b]) for s in DEFAULT_SIGMAS_M]
    )
    assert distribution.cross_kernel_mean(x, y) == pytest.approx(loop, rel=1e-10)
    # a Dirac (one sample) is allowed, and far sets have a cross term of ~0
    assert 0 < distribution.cross_kernel_mean(x[:1], y) <= 1
    assert distribution.cross_kernel_mean(x, y + 1.0) < 1e-12
    with pytest.raises(ValueError):
        distribution.cross_kernel_mean(x, y[..., :2])
