"""Proofs of every term of the chapter-5 fitting energy on its own (DESIGN.md "Energies").

Observations are rendered from the truth (``observation_arrays_from_truth`` on a frame of ``generate_motion``,
camera ``default_camera().resized(128, 128)``). For each image term alone (only the parameters it determines are
free, the others held at the truth): started at the truth the fit stays (moves less than the pixel quantisation
allows), started from a perturbation of a few mm / degrees the error to the truth decreases.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from hands.data.motion import MotionConfig, default_camera, generate_motion
from hands.fitting import solve
from hands.models.keypoints import palm_length
from hands.models.two_hands import TwoHandModel
from hands.papers.rgb2hands import energies as E
from hands.papers.rgb2hands import fitter as F

DT = torch.float64
PX = 128
OFF = {"betas": slice(0, 10), "pose": slice(10, 55), "rot": slice(55, 58), "t": slice(58, 61), "tz": slice(60, 61)}


@pytest.fixture(scope="module")
def model():
    return TwoHandModel(dtype=DT)


@pytest.fixture(scope="module")
def tracker(model):
    return F.Tracker(model, F.FitterConfig(dtype="float64"))


def _scene(model, tracker, regime: str, seed: int = 0):
    cam = default_camera().resized(PX, PX)
    mo = generate_motion(seed, MotionConfig(regime=regime, n_frames=2))
    arr = F.observation_arrays_from_truth(mo.vertices[:1], mo.keypoints[:1], cam.K, PX, PX, model)
    alpha = float(palm_length(mo.keypoints[0]).mean())  # the user's measurement (Eq. 5.12 option)
    names = ("seg_prob", "dense", "heat", "intra", "inter")
    obs = E.prepare_observations(*[arr[k] for k in names], tracker.features, alpha, dtype=DT)
    truth = np.concatenate([mo.betas[None], mo.pose[:1], mo.global_orient[:1], mo.transl[:1]], -1)
    return {"cam": cam, "mo": mo, "arr": arr, "obs": obs, "truth": torch.tensor(truth.reshape(1, -1), dtype=DT)}


@pytest.fixture(scope="module")
def apart(model, tracker):
    return _scene(model, tracker, "tzionas")


@pytest.fixture(scope="module")
def overlapping(model, tracker):
    return _scene(model, tracker, "rgb2hands")


def _free(*names: str) -> torch.Tensor:
    m = torch.zeros(2, E.N_HAND, dtype=torch.bool)
    for n in names:
        m[:, OFF[n]] = True
    return m.reshape(-1)


def _only(tracker, term: str | None, **extra) -> F.FitterConfig:
    off = {s: False for s in (*F.TermSwitches, "use_prior", "use_temporal")}
    if term is not None:
        off[term] = True
    off.update(extra)
    return dataclasses.replace(tracker.config, **off)


def _perturb(x: torch.Tensor, free: torch.Tensor, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    scale = torch.zeros(2, E.N_HAND, dtype=DT)
    scale[:, OFF["betas"]] = 0.5
    scale[:, OFF["pose"]] = 0.1  # rad
    scale[:, OFF["rot"]] = 0.05  # rad (~3 deg)
    scale[:, OFF["t"]] = 0.005  # m
    noise = torch.randn(1, 2 * E.N_HAND, generator=g, dtype=DT) * scale.reshape(1, -1)
    return x + noise * free


def _errors(tracker, x, truth, K):
    """Mean 3-D keypoint error (mm), 2-D keypoint error (px), root-relative vertex depth error (mm)."""
    p, q = tracker.poser(x), tracker.poser(truth)
    e3 = float((p.keypoints - q.keypoints).norm(dim=-1).mean()) * 1e3
    k = torch.as_tensor(K, dtype=DT)
    e2 = float((E.project_k(p.keypoints, k) - E.project_k(q.keypoints, k)).norm(dim=-1).mean())
    rel = lambda o: o.vertices[..., 2] - o.keypoints[:, :, :1, 2]  # noqa: E731
    ez = float((rel(p) - rel(q)).abs().mean()) * 1e3
    return e3, e2, ez


def _fit(tracker, scene, cfg, x0, free, iterations=20, prev=None):
    obs, k = scene["obs"], scene["cam"].K
    boundary, overlap = tracker._selections(scene["truth"], obs, k, cfg)
    fn = tracker.residual_fn(obs, torch.as_tensor(k, dtype=DT), cfg, prev, boundary, overlap)
    return solve(fn, x0, iterations=iterations, mode="levenberg", damping=1.0, fixed=~free)


# ---------------------------------------------------------------------------------------- preprocessing
def test_observations_match_the_truth(apart, tracker):
    obs, mo, cam = apart["obs"], apart["mo"], apart["cam"]
    kuv = cam.project(mo.keypoints[0])[:, list(F.FIT_KP)].reshape(12, 2)
    assert obs.key_valid.all()
    assert np.abs(obs.key_uv[0].numpy() - kuv).max() < 0.05  # sub-pixel maxima of Gaussian heatmaps
    true_dz = mo.keypoints[0, 0, 0, 2] - mo.keypoints[0, 1, 0, 2]
    assert abs(float(obs.q_inter[0]) - true_dz) < 0.003  # median ensemble, alpha = mean true palm
    assert float(obs.d_hand[0, 0]) * float(obs.d_hand[0, 1]) < 0
    # psi: matched vertices project close to their pixel (reference px), and a vertex matches its own hand only
    uv = cam.project(mo.vertices[0])
    ok = obs.psi_valid[0].numpy()
    err = np.linalg.norm(uv - obs.psi_uv[0].numpy(), axis=-1)[ok] * E.pixel_scale(PX)
    assert ok.sum() > 300 and np.median(err) < 2.0
    seg = obs.seg[0].numpy()
    names = ("seg_prob", "dense", "heat", "intra", "inter")
    whole = E.prepare_observations(
        *[apart["arr"][k] for k in names], tracker.features, 0.09, dtype=DT, psi_subpixel=False
    )
    assert torch.equal(whole.psi_valid, obs.psi_valid)
    assert float((whole.psi_uv - obs.psi_uv).abs().max()) <= 1.0  # the sub-pixel step stays within 1 px
    for h in range(2):
        c, r = whole.psi_uv[0, h][whole.psi_valid[0, h]].long().T.numpy()
        assert (seg[r, c] == h + 1).all()
    # matches of a vertex subset (the fitter's fit vertices): the same matches there, invalid elsewhere
    sub = np.sort(np.random.default_rng(0).choice(obs.psi_valid.shape[-1], 150, replace=False))
    part = E.prepare_observations(*[apart["arr"][k] for k in names], tracker.features, 0.09, dtype=DT, vertices=sub)
    ref = E.prepare_observations(*[apart["arr"][k] for k in names], tracker.features, 0.09, dtype=DT)
    for name in ("psi_uv", "psi_valid", "q_intra"):
        a, b = getattr(part, name), getattr(ref, name)
        assert torch.equal(a[:, :, sub], b[:, :, sub]), name
        rest = np.setdiff1d(np.arange(a.shape[2]), sub)
        assert not a[:, :, rest].any(), name
    assert part.psi_valid[:, :, sub].sum() > 100
    for name in ("sdf", "key_uv", "key_valid", "d_hand", "q_inter", "seg"):
        assert torch.equal(getattr(part, name), getattr(ref, name)), name
    with pytest.raises(ValueError, match="vertices must index"):
        E.prepare_observations(*[apart["arr"][k] for k in names], tracker.features, 0.09, vertices=[0, 9999])
    # the silhouette field is signed and 0 on the other hand's pixels (Fig. 5.3)
    sdf = obs.sdf[0].numpy()
    assert (sdf[0][seg == 2] == 0).all() and (sdf[1][seg == 1] == 0).all()
    assert (sdf[0][seg == 1] < 0).all() and (sdf[0][seg == 0] > 0).all()


def test_inter_same_sign_rule_and_missing_hand(tracker):
    h = w = 8
    seg = np.zeros((2, 3, h, w), np.float32)
    seg[:, 0] = 1.0
    seg[:, 0, 1:3, 1:3], seg[:, 1, 1:3, 1:3] = 0.0, 1.0  # left hand pixels
    seg[:, 0, 5:7, 5:7], seg[:, 2, 5:7, 5:7] = 0.0, 1.0  # right hand pixels
    inter = np.zeros((2, h, w), np.float32)
    inter[0, 1:3, 1:3], inter[0, 5:7, 5:7] = 0.4, -0.6  # opposite signs: d_inter = mean(0.4, 0.6) = 0.5
    inter[1, 1:3, 1:3], inter[1, 5:7, 5:7] = 0.4, 0.3  # same sign: degenerate, 0
    z = np.zeros((2, 3, h, w), np.float32)
    obs = E.prepare_observations(seg, z, np.zeros((2, 12, h, w)), np.zeros((2, h, w)), inter, tracker.features, 0.1)
    assert np.allclose(obs.q_inter.numpy(), [0.05, 0.0])
    assert not obs.key_valid.any()  # heat 0 < t_h
    with pytest.raises(ValueError, match="heat"):
        E.prepare_observations(seg, z, np.zeros((2, 11, h, w)), z[:, 0], inter, tracker.features, 0.1)
    with pytest.raises(ValueError, match="alpha"):
        E.prepare_observations(seg, z, np.zeros((2, 12, h, w)), z[:, 0], inter, tracker.features, -1.0)


# ---------------------------------------------------------------------------------------- image terms alone
# term, free parameters, tolerances: (stay: 3-D mm, 2-D px, rel-z mm), and which error must decrease
CASES = [
    ("use_dense", ("rot", "t"), (4.0, 0.2, 1.0), 1),
    ("use_sil", ("t",), (2.0, 0.15, 0.01), 1),
    ("use_key", ("rot", "t"), (0.01, 0.001, 0.01), 0),
    ("use_intra", ("pose",), (8.0, 1.5, 1.0), 2),
]


@pytest.mark.parametrize(("term", "free", "tol", "which"), CASES)
def test_image_term_alone_stays_at_truth_and_pulls_back(apart, tracker, term, free, tol, which):
    cfg = _only(tracker, term)
    fr = _free(*free)
    truth, k = apart["truth"], apart["cam"].K
    stay = _fit(tracker, apart, cfg, truth, fr)
    e_stay = _errors(tracker, stay.x, truth, k)
    assert all(e <= t for e, t in zip(e_stay, tol, strict=True)), (term, e_stay)
    x0 = _perturb(truth, fr)
    e0 = _errors(tracker, x0, truth, k)
    back = _fit(tracker, apart, cfg, x0, fr)
    e1 = _errors(tracker, back.x, truth, k)
    assert float(back.cost[0]) < float(back.history_cost[0, 0])
    assert e1[which] < 0.5 * e0[which], (term, e0, e1)
    print(f"{term}: at truth -> {e_stay}; perturbed {e0} -> {e1}")


def test_inter_term_sets_the_depth_offset(apart, tracker):
    cfg = _only(tracker, "use_inter")
    fr = torch.zeros(2, E.N_HAND, dtype=torch.bool)
    fr[0, 60] = True  # the left hand's depth
    fr = fr.reshape(-1)
    truth = apart["truth"]
    stay = _fit(tracker, apart, cfg, truth, fr)
    assert abs(float(stay.x[0, 60] - truth[0, 60])) < 0.003  # within the median's quantisation
    x0 = truth.clone()
    x0[0, 60] += 0.03
    back = _fit(tracker, apart, cfg, x0, fr)
    assert abs(float(back.x[0, 60] - truth[0, 60])) < 0.003


# ---------------------------------------------------------------------------------------- regularisers
def test_overlap_is_zero_apart_and_pushes_interpenetrating_hands_apart(apart, model, tracker):
    tw = E.TermWeights()
    cands = E.overlap_candidates(model)

    def energy(x):
        b, p, g, t = E.split_params(x)
        out = model(betas=b, pose=p, global_orient=g, transl=t)
        c, r = model.collision_spheres(out)
        pairs, mask = E.select_overlap_pairs(c, r / 3, cands, 64)
        o = E.omega_overlap(c, r / 3, pairs, mask, tw)
        return float((o**2).sum()), float(model.penetration(out)[0])

    truth = apart["truth"]
    e_true, pen_true = energy(truth)
    assert pen_true <= 0
    # dense term at the truth for scale: the overlap energy is negligible next to it
    cfg = _only(tracker, "use_dense")
    fn = tracker.residual_fn(apart["obs"], torch.as_tensor(apart["cam"].K, dtype=DT), cfg)
    assert e_true < 0.05 * float((fn(truth) ** 2).sum())
    # move the left hand into the right one: interpenetration, large overlap energy
    xh = truth.reshape(2, E.N_HAND).clone()
    kp = tracker.poser(truth).keypoints[0, :, 9]
    xh[0, 58:61] += 0.8 * (kp[1] - kp[0])
    x_in = xh.reshape(1, -1)
    e_in, pen_in = energy(x_in)
    assert pen_in > 0.01 and e_in > 100 * max(e_true, 1e-6)
    free = _free("t")
    ov = _only(tracker, "use_overlap")
    for _ in range(3):  # re-select the pairs, as the fitter does per segment
        boundary, overlap = tracker._selections(x_in, apart["obs"], apart["cam"].K, ov)
        fn = tracker.residual_fn(apart["obs"], torch.as_tensor(apart["cam"].K, dtype=DT), ov, None, None, overlap)
        x_in = solve(fn, x_in, iterations=10, mode="levenberg", damping=1.0, fixed=~free).x
    e_out, pen_out = energy(x_in)
    print(
        f"overlap: truth {e_true:.3g} (pen {pen_true * 1e3:.1f} mm), pushed in {e_in:.3g} "
        f"(pen {pen_in * 1e3:.1f} mm) -> {e_out:.3g} (pen {pen_out * 1e3:.1f} mm)"
    )
    assert e_out < 0.01 * e_in and pen_out < 0.3 * pen_in


def test_scale_term_pulls_the_palm_to_alpha(apart, tracker):
    cfg = _only(tracker, "use_scale")
    truth = apart["truth"].clone()
    truth[:, :10] = 0.0
    truth[:, 61:71] = 0.0
    for alpha in (0.08, 0.1):
        obs = dataclasses.replace(apart["obs"], alpha=torch.tensor([alpha], dtype=DT))
        fn = tracker.residual_fn(obs, torch.as_tensor(apart["cam"].K, dtype=DT), cfg)
        r = solve(fn, truth, iterations=10, mode="levenberg", damping=1.0, fixed=~_free("betas"))
        palm = tracker.poser(r.x).palm
        assert torch.allclose(palm, torch.full_like(palm, alpha), atol=1e-5), palm


def test_recovery_resets_a_pose_beyond_t_r():
    x = torch.zeros(1, 2 * E.N_HAND, dtype=DT)
    x[0, 10:55] = 0.5  # norm 3.35 > 2.3
    x[0, 71:116] = 0.2  # norm 1.34: inside
    y = F.recover(x, 2.3)
    assert abs(float(y[0, 10:55].norm()) - 2.3) < 1e-9
    assert torch.allclose(y[0, 10:55] / y[0, 10:55].norm(), x[0, 10:55] / x[0, 10:55].norm())  # closest point
    assert torch.equal(y[0, 71:116], x[0, 71:116]) and torch.equal(y[0, :10], x[0, :10])


def test_temporal_term_holds_the_previous_frame(apart, tracker):
    cfg = _only(tracker, None, use_temporal=True)
    prev = apart["truth"]
    x0 = _perturb(prev, torch.ones(2 * E.N_HAND, dtype=torch.bool))
    fn = tracker.residual_fn(apart["obs"], torch.as_tensor(apart["cam"].K, dtype=DT), cfg, prev)
    r = solve(fn, x0, iterations=20, mode="levenberg", damping=1.0)
    assert float((r.x - prev).abs().max()) < 1e-6 < float((x0 - prev).abs().max())
    # in a full energy it damps the change: the same start moves less with it than without it
    full = dataclasses.replace(tracker.config, use_sil=False, use_overlap=False)
    ref = _fit(tracker, apart, dataclasses.replace(full, use_temporal=False), x0, torch.ones_like(_free()), 10)
    held = _fit(tracker, apart, full, x0, torch.ones_like(_free()), 10, prev=x0)
    assert float((held.x - x0).norm()) < float((ref.x - x0).norm())


def test_pose_prior_is_thresholded(tracker):
    tw = E.TermWeights()
    x = torch.zeros(1, 2 * E.N_HAND, dtype=DT)
    x[0, 10] = 0.05  # left articulation norm 0.05 < t_theta: not penalised
    x[0, 71] = 0.5  # right 0.5 > t_theta
    r = E.omega_0(x, None, tw)
    assert r.shape == (1, 120)
    pose_part = r[0, 20:110].reshape(2, 45)
    assert float(pose_part[0].abs().sum()) == 0.0 and abs(float(pose_part[1, 0]) - 0.0375**0.5 * 0.5) < 1e-12


def test_sample_bilinear_reads_the_last_row_and_column_in_float32():
    """A point on (or clamped to) the image's last row/column must read that pixel, not past the buffer (a float
    margin ``W - 1.000001`` rounds to ``W - 1`` in float32 and used to index one row beyond the image)."""
    from hands.papers.rgb2hands.energies import sample_bilinear

    h = w = 64
    img = torch.arange(h * w, dtype=torch.float32).reshape(1, 1, h, w)
    uv = torch.tensor([[[[63.0, 63.0], [70.0, 80.0], [0.0, 63.0], [63.0, 0.0], [10.5, 20.25], [-3.0, -2.0]]]])
    got = sample_bilinear(img, uv)[0, 0]
    want = torch.tensor([63 * 64 + 63, 63 * 64 + 63, 63 * 64, 63, 20.25 * 64 + 10.5, 0.0])
    assert torch.allclose(got, want)
    bad = sample_bilinear(img, torch.tensor([[[[float("nan"), 3.0], [2.0, float("inf")], [1.0, 1.0]]]]))[0, 0]
    assert torch.isnan(bad[:2]).all() and float(bad[2]) == 65.0
