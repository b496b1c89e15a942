"""The chapter-5 fitter as a whole (thesis 5.3): every term on ground-truth observations tracks a short sequence."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from hands.data.motion import MotionConfig, default_camera, generate_motion
from hands.metrics.alignment import align_two_hands_translation_scale
from hands.models.two_hands import TwoHandModel
from hands.papers.rgb2hands import energies as E
from hands.papers.rgb2hands import fitter as F

PX = 64
F_NAMES = ("seg_prob", "dense", "heat", "intra", "inter")


@pytest.fixture(scope="module")
def model():
    return TwoHandModel(dtype=torch.float32)


def _sequence(model, seed: int, n: int, regime: str = "tzionas"):
    cam = default_camera().resized(PX, PX)
    mo = generate_motion(seed, MotionConfig(regime=regime, n_frames=max(n, 2)))
    arr = F.observation_arrays_from_truth(mo.vertices[:n], mo.keypoints[:n], cam.K, PX, PX, model)
    truth = np.concatenate([mo.betas, mo.pose[0], mo.global_orient[0], mo.transl[0]], -1).reshape(-1)
    return cam, mo, arr, truth


@pytest.fixture(scope="module")
def tracked(model):
    cam, mo, arr, _ = _sequence(model, 0, 4)
    return cam, mo, F.track_sequence(arr, cam.K, F.FitterConfig(), model)


def test_full_fit_tracks_a_sequence_from_its_own_initialisation(tracked):
    cam, mo, res = tracked
    n = 4
    assert res.keypoints3d.shape == (n, 2, 21, 3) and res.keypoints2d.shape == (n, 2, 21, 2)
    assert res.betas.shape == (n, 2, 10) and res.pose.shape == (n, 2, 45)
    assert res.global_orient.shape == (n, 2, 3) and res.transl.shape == (n, 2, 3)
    assert res.runtime_ms.shape == (n,) and (res.runtime_ms > 0).all()
    assert res.missed.dtype == bool and not res.missed.any()
    assert np.isfinite(res.energy).all()
    gt = mo.keypoints[:n]
    aligned = align_two_hands_translation_scale(res.keypoints3d, gt)
    err3 = np.linalg.norm(aligned - gt, axis=-1).mean((1, 2)) * 1e3
    err2 = np.linalg.norm(res.keypoints2d - cam.project(gt), axis=-1).mean((1, 2))
    print(f"full fit, aligned 3-D error per frame (mm): {np.round(err3, 1)}, 2-D (px): {np.round(err2, 2)}")
    assert (err3 < 8.0).all(), err3
    assert (err2 < 0.5).all(), err2


def test_track_sequences_solves_sequences_independently(model):
    cfg = F.FitterConfig(iterations=4)
    cam, _, a0, t0 = _sequence(model, 0, 3)
    _, _, a1, t1 = _sequence(model, 1, 2)
    tracker = F.Tracker(model, cfg)
    both = F.track_sequences([a0, a1], cam.K, cfg, model, inits=[t0, t1], tracker=tracker)
    assert [len(r.energy) for r in both] == [3, 2]
    for arr, init, res in ((a0, t0, both[0]), (a1, t1, both[1])):
        alone = F.track_sequences([arr], cam.K, cfg, model, inits=[init], tracker=tracker)[0]
        np.testing.assert_allclose(res.keypoints3d, alone.keypoints3d, atol=2e-4)
    assert not np.allclose(both[0].keypoints3d[:2], both[1].keypoints3d)


def test_a_sequence_whose_start_cannot_be_evaluated_is_reinitialised_not_fatal(model):
    """One sequence of a batch starting from parameters whose energy is not finite (NaN) used to stop the whole
    batch (``lm.solve: residual_fn is not finite at x0``, seen once in the full profile without the temporal term):
    it is re-initialised from its frame like a first frame, and the other sequence is solved as if alone."""
    cfg = F.FitterConfig(iterations=3)
    cam, _, a0, t0 = _sequence(model, 0, 2)
    _, _, a1, t1 = _sequence(model, 1, 2)
    tracker = F.Tracker(model, cfg)
    bad = t1.copy()
    bad[-6:] = 1e30  # both hands 1e30 m away: the squared residuals overflow float32 (inf energy at the start)
    both = F.track_sequences([a0, a1], cam.K, cfg, model, inits=[t0, bad], tracker=tracker)
    assert all(np.isfinite(r.keypoints3d).all() and np.isfinite(r.energy).all() for r in both)
    alone = F.track_sequences([a0], cam.K, cfg, model, inits=[t0], tracker=tracker)[0]
    np.testing.assert_allclose(both[0].keypoints3d, alone.keypoints3d, atol=2e-4)


def test_every_term_switches_its_residuals(model):
    cam, mo, arr, truth = _sequence(model, 0, 1)
    cfg = F.FitterConfig()
    tr = F.Tracker(model, cfg)
    names = ("seg_prob", "dense", "heat", "intra", "inter")
    obs = E.prepare_observations(*[arr[k] for k in names], tr.features, tr.alpha)
    x = torch.as_tensor(truth, dtype=torch.float32)[None]
    boundary, overlap = tr._selections(x, obs, cam.K, cfg)
    k = torch.as_tensor(cam.K, dtype=torch.float32)
    full = tr.residual_fn(obs, k, cfg, x, boundary, overlap)(x).shape[1]
    sizes = {
        "use_dense": 4 * len(tr.vidx),
        "use_sil": 2 * cfg.boundary_vertices,
        "use_key": 24,
        "use_intra": 2 * len(tr.vidx),
        "use_inter": 1,
        "use_overlap": cfg.overlap_pairs,
        "use_scale": 2,
        "use_temporal": 2 * E.N_HAND,
    }
    for name, size in sizes.items():
        off = dataclasses.replace(cfg, **{name: False})
        assert tr.residual_fn(obs, k, off, x, boundary, overlap)(x).shape[1] == full - size, name


def test_recovery_inside_the_fitter(model):
    cam, _, arr, truth = _sequence(model, 0, 1)
    cfg = F.FitterConfig(iterations=0, use_sil=False, use_overlap=False)
    tr = F.Tracker(model, cfg)
    init = truth.copy().reshape(2, E.N_HAND)
    mean = tr.pose_mean.double().numpy()
    init[:, 10:55] = mean + 0.6  # 4.0 rad from the mean pose
    res = F.track_sequence(arr, cam.K, cfg, model, init=init.reshape(-1))
    dist = np.linalg.norm(res.pose[0] - mean, axis=-1)
    np.testing.assert_allclose(dist, cfg.weights.t_r, rtol=1e-5)
    off = F.track_sequence(arr, cam.K, dataclasses.replace(cfg, recovery=False), model, init=init.reshape(-1))
    assert (np.linalg.norm(off.pose[0] - mean, axis=-1) > 3.9).all()


def test_bad_input_is_one_clear_error(model):
    cam, _, arr, truth = _sequence(model, 0, 1)
    cfg = F.FitterConfig(iterations=1)
    with pytest.raises(ValueError, match="K must be"):
        F.track_sequence(arr, np.eye(4), cfg, model, init=truth)
    with pytest.raises(ValueError, match="init must be"):
        F.track_sequence(arr, cam.K, cfg, model, init=truth[:5])
    with pytest.raises(ValueError, match="dtype"):
        F.FitterConfig(dtype="float16")
    with pytest.raises(ValueError, match="alpha"):
        F.FitterConfig(alpha=-0.1)
    bad = dict(arr, heat=arr["heat"][:, :6])
    with pytest.raises(ValueError, match="heat"):
        F.track_sequence(bad, cam.K, cfg, model, init=truth)


def test_jacobian_pattern_covers_the_jacobian_and_colouring_is_exact():
    from hands.fitting.lm import _jacobian_forward, color_columns

    model = TwoHandModel(dtype=torch.float64)
    cam, mo, arr, _ = _sequence(model, 0, 2, regime="rgb2hands")  # hands close: overlap pairs selected
    cfg = F.FitterConfig(dtype="float64")
    tr = F.Tracker(model, cfg)
    obs = E.prepare_observations(*[arr[k] for k in F_NAMES], tr.features, tr.alpha, dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    x = np.concatenate([np.broadcast_to(mo.betas, (2, 2, 10)), mo.pose[:2], mo.global_orient[:2], mo.transl[:2]], -1)
    x = torch.as_tensor(x.reshape(2, -1)) + 0.05 * torch.randn(2, 2 * E.N_HAND, generator=g, dtype=torch.float64)
    boundary, overlap = tr._selections(x, obs, cam.K, cfg)
    assert bool(overlap[1].any())
    fn = tr.residual_fn(obs, torch.as_tensor(cam.K), cfg, x.flip(0), boundary, overlap)
    pattern = tr.sparsity(cfg, x.flip(0), boundary, overlap)
    cols = torch.arange(2 * E.N_HAND)
    jac = _jacobian_forward(fn, x, cols, None)
    assert pattern.shape == jac.shape[1:]
    assert float((jac.abs() * ~pattern).max()) == 0.0
    colors = torch.tensor(color_columns(pattern))
    assert int(colors.max()) + 1 < 2 * E.N_HAND
    torch.testing.assert_close(_jacobian_forward(fn, x, cols, None, pattern, colors), jac, rtol=0, atol=0)


def test_track_batch_over_a_frame_set_and_config_from_a_spec(model):
    from dataclasses import fields

    from hands.papers.rgb2hands.frames import TwoHandFrames

    cam, mo, a0, _ = _sequence(model, 0, 2)
    _, _, a1, _ = _sequence(model, 1, 2)
    n, h = 4, PX
    arrays = {f.name: np.zeros((n,)) for f in fields(TwoHandFrames)}
    arrays.update(
        rgb=np.zeros((n, h, h, 3), np.uint8),
        K=np.broadcast_to(cam.K, (n, 3, 3)).copy(),
        sequence=np.array([7, 3, 7, 3]),  # interleaved, out of order: frame 1 of sequence 7 comes before frame 0
        frame=np.array([1, 0, 0, 1]),
    )
    frames = TwoHandFrames(**arrays)
    idx = {(7, 0): (a0, 0), (7, 1): (a0, 1), (3, 0): (a1, 0), (3, 1): (a1, 1)}
    net = {
        k: np.stack(
            [
                idx[int(s), int(f)][0][k][idx[int(s), int(f)][1]]
                for s, f in zip(frames.sequence, frames.frame, strict=True)
            ]
        )
        for k in F_NAMES
    }
    cfg = F.FitterConfig.from_dict(
        {"sil": False, "overlap": False, "temporal": True, "iterations": 3, "recovery": True}
    )
    assert not cfg.use_sil and cfg.iterations == 3
    with pytest.raises(ValueError, match="unknown fit option"):
        F.FitterConfig.from_dict({"silhouette": True})
    res = F.track_batch(net, frames, cfg, model)
    assert res.keypoints3d.shape == (n, 2, 21, 3) and not res.missed.any()
    alone = F.track_sequence({k: v[:2] for k, v in a0.items()}, cam.K, cfg, model)
    np.testing.assert_allclose(res.keypoints3d[[2, 0]], alone.keypoints3d, atol=2e-4)


def test_central64_jacobian_matches_forward_mode_and_tracks_like_it():
    from hands.fitting.lm import _jacobian_forward

    model = TwoHandModel(dtype=torch.float32)
    cam, mo, arr, truth = _sequence(model, 0, 2, regime="rgb2hands")
    cfg = F.FitterConfig(jacobian="central64-sparse")
    tr = F.Tracker(model, cfg)
    obs = E.prepare_observations(*[arr[k] for k in F_NAMES], tr.features, tr.alpha, dtype=torch.float32)
    g = torch.Generator().manual_seed(1)
    x = np.concatenate([np.broadcast_to(mo.betas, (2, 2, 10)), mo.pose[:2], mo.global_orient[:2], mo.transl[:2]], -1)
    x = torch.as_tensor(x.reshape(2, -1), dtype=torch.float32)
    x = x + 0.05 * torch.randn(2, 2 * E.N_HAND, generator=g)
    boundary, overlap = tr._selections(x, obs, cam.K, cfg)
    k_t = torch.as_tensor(cam.K, dtype=torch.float32)
    pattern = tr.sparsity(cfg, x.flip(0), boundary, overlap)
    jac = tr.central64_jacobian(obs, k_t, cfg, x.flip(0), boundary, overlap, pattern)(x)
    assert jac.dtype == torch.float32
    twin = tr._twin64()
    b64 = (boundary[0], boundary[1].double(), boundary[2])
    o64 = (overlap[0], overlap[1], overlap[2].double())
    fn64 = twin.residual_fn(obs.to(torch.float64), k_t.double(), cfg, x.flip(0).double(), b64, o64)
    ref = _jacobian_forward(fn64, x.double(), torch.arange(2 * E.N_HAND), None)
    assert float((jac.double() - ref).abs().max()) <= 1e-5 * float(ref.abs().max())
    fwd = F.track_sequence(arr, cam.K, F.FitterConfig(jacobian="forward-sparse"), model, init=truth)
    cen = F.track_sequence(arr, cam.K, cfg, model, init=truth)
    np.testing.assert_allclose(cen.energy, fwd.energy, rtol=1e-3)
    np.testing.assert_allclose(cen.keypoints3d, fwd.keypoints3d, atol=1e-4)
