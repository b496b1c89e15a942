"""The depth-fit baselines (``hands.papers.rgb2hands.baselines.depthfit``) on small rendered two-hand frames.

Frames: ``generate_motion(0, MotionConfig(regime=..., n_frames=...))`` framed for ``default_camera().resized(64, 64)``,
depth and segmentation rendered by ``render_two_hands``. The stay/pull-back tests use the ``tzionas`` regime (both
hands in view: ~140 and ~120 depth pixels at 64 px); in the ``rgb2hands`` regime's seed 0 the right hand is almost
hidden (13 pixels), and a hand the data does not see is held only by the priors.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
import torch

from hands.data.motion import MotionConfig, default_camera, generate_motion
from hands.models.two_hands import TwoHandModel
from hands.papers.rgb2hands.baselines import depthfit as D
from hands.papers.rgb2hands.frames import TwoHandFrames
from hands.render.two_hands import dense_features, render_two_hands

PX = 64


@lru_cache(maxsize=2)
def _model(dtype: torch.dtype = torch.float32) -> TwoHandModel:
    return TwoHandModel(dtype=dtype)


@lru_cache(maxsize=4)
def _frames(regime: str = "tzionas", n: int = 3, seed: int = 0, sequence: int = 0) -> TwoHandFrames:
    cam = default_camera().resized(PX, PX)
    mo = generate_motion(seed, MotionConfig(regime=regime, n_frames=n), cam)
    m = _model(torch.float64)
    faces = (m.left.faces.numpy(), m.right.faces.numpy())
    feats = dense_features(m.right)
    maps = [render_two_hands(mo.vertices[t], faces, cam.K, PX, PX, feats, mo.keypoints[t, :, 0]) for t in range(n)]

    def z(*shape, dtype=np.float32):
        return np.zeros((n, *shape), dtype)

    return TwoHandFrames(
        rgb=z(PX, PX, 3, dtype=np.uint8),
        seg=np.stack([mp.seg for mp in maps]),
        dense=z(PX, PX, 3),
        intra=z(PX, PX),
        inter=z(PX, PX),
        label_mask=np.ones((n, PX, PX), bool),
        depth=np.stack([mp.depth for mp in maps]).astype(np.float32),
        K=np.repeat(cam.K[None], n, 0),
        keypoints3d=mo.keypoints,
        keypoints2d=cam.project(mo.keypoints),
        occluded=np.zeros((n, 2, 21), bool),
        heat_sigma=z(2),
        betas=np.repeat(mo.betas[None], n, 0),
        pose=mo.pose,
        global_orient=mo.global_orient,
        transl=mo.transl,
        palm=z(2, dtype=np.float64),
        sequence=np.full(n, sequence, np.int64),
        frame=np.arange(n),
        annotated=np.ones(n, bool),
    )


def _truth(frames: TwoHandFrames) -> np.ndarray:
    return D.pack_params(frames.betas, frames.pose, frames.global_orient, frames.transl)


def _kp_error_mm(params: np.ndarray, frames: TwoHandFrames) -> float:
    m = _model(torch.float64)
    b, p, g, t = (torch.as_tensor(a) for a in D.unpack_params(params, m.n_betas))
    with torch.no_grad():
        kp = m(betas=b, pose=p, global_orient=g, transl=t).keypoints.numpy()
    return float(np.linalg.norm(kp - frames.keypoints3d, axis=-1).mean() * 1000.0)


def _perturbed(truth: np.ndarray, transl=(0.01, 0.0, 0.0), pose: float = 0.1, seed: int = 1) -> np.ndarray:
    k = _model().n_betas
    out = truth.copy()
    out[..., k + 48 :] += np.asarray(transl)
    out[..., k : k + 45] += pose * np.random.default_rng(seed).standard_normal(out[..., k : k + 45].shape)
    return out


def _one() -> tuple[TwoHandFrames, np.ndarray]:
    fr = _frames("tzionas", 3).subset(np.arange(1))
    return fr, _truth(fr)


def test_fit_started_at_the_truth_stays():
    fr, truth = _one()
    tr = D.track_depth(fr, "realtime", model=_model(), init=truth)
    moved = np.linalg.norm(tr.keypoints3d - fr.keypoints3d, axis=-1) * 1000.0
    assert moved.mean() < 3.0, moved.mean()
    assert np.median(moved) < 3.0


def test_fit_from_a_perturbation_reduces_the_keypoint_error():
    fr, truth = _one()
    start = _perturbed(truth)
    before = _kp_error_mm(start, fr)
    tr = D.track_depth(fr, "realtime", model=_model(), init=start)
    after = _kp_error_mm(tr.params, fr)
    assert before > 8.0  # the perturbation is a real one
    assert after < 0.7 * before, (before, after)
    assert tr.energy[0] < D.depth_energy(fr, start, _model())["total"][0]


@pytest.mark.parametrize("term", ["d2m", "m2d_depth", "sil"])
def test_each_data_term_is_minimal_at_the_truth(term):
    fr, truth = _one()
    m = _model(torch.float64)
    at_truth = D.depth_energy(fr, truth, m, terms=(term,))[term][0]
    k = m.n_betas
    for ax in range(3):
        for step in (-0.004, 0.004):
            p = truth.copy()
            p[..., k + 48 + ax] += step
            e = D.depth_energy(fr, p, m, terms=(term,))[term][0]
            if term == "sil" and ax == 2:
                continue  # a silhouette hardly changes with depth
            assert e > at_truth, (term, ax, step, e, at_truth)
    for seed in range(3):
        e = D.depth_energy(fr, _perturbed(truth, (0, 0, 0), 0.15, seed), m, terms=(term,))[term][0]
        assert e > at_truth, (term, seed, e, at_truth)


@pytest.mark.parametrize(
    "term, transl", [("d2m", (0.006, -0.006, 0.006)), ("m2d_depth", (0.0, 0.0, 0.008)), ("sil", (0.008, -0.008, 0.0))]
)
def test_each_data_term_alone_pulls_back(term, transl):
    fr, truth = _one()
    start = _perturbed(truth, transl, pose=0.0)
    cfg = {"iterations": {"realtime": 15}}
    rigid = np.ones((2, truth.shape[-1]), dtype=bool)
    rigid[:, -6:] = False  # a term alone (no priors) fits the rigid pose; shape and articulation are held
    if term == "sil":  # one-sided (model inside the silhouette): moving away shrinks the projection, so only
        rigid[:, -6:] = True  # the image-plane translation is fitted; depth comes from the other terms
        rigid[:, -3:-1] = False
    tr = D.track_depth(fr, "realtime", cfg, model=_model(), init=start, terms=(term,), fixed=rigid)
    assert _kp_error_mm(tr.params, fr) < 0.6 * _kp_error_mm(start, fr)  # sil: 0.7 px dead zone (~5 mm at 64 px)
    stays = D.track_depth(fr, "realtime", cfg, model=_model(), init=truth, terms=(term,), fixed=rigid)
    assert _kp_error_mm(stays.params, fr) < 3.0


def test_priors_vanish_at_their_targets_and_collision_pushes_apart():
    fr, truth = _one()
    m = _model(torch.float64)
    k = m.n_betas
    mean = truth.copy()
    mean[..., :k] = 0.0
    mean[:, 0, k : k + 45] = m.left.hands_mean.numpy()
    mean[:, 1, k : k + 45] = m.right.hands_mean.numpy()
    e = D.depth_energy(fr, mean, m, prev=mean)
    assert e["shape"][0] == 0 and e["pose"][0] == 0 and e["sym"][0] == 0 and e["temporal"][0] == 0
    assert D.depth_energy(fr, truth, m, prev=_perturbed(truth))["temporal"][0] > 0
    assert D.depth_energy(fr, truth, m)["collision"][0] == 0  # the generated motions do not interpenetrate
    # push the left hand into the right one: the collision term alone pushes them apart again
    inside = truth.copy()
    inside[:, 0, k + 48 :] += 0.8 * (fr.keypoints3d[0, 1, 9] - fr.keypoints3d[0, 0, 9])
    assert D.depth_energy(fr, inside, m)["collision"][0] > 0

    def penetration(params):
        b, p, g, t = (torch.as_tensor(a) for a in D.unpack_params(params, k))
        with torch.no_grad():
            return float(m.penetration(m(betas=b, pose=p, global_orient=g, transl=t))[0])

    tr = D.track_depth(fr, "realtime", model=_model(), init=inside, terms=("collision",))
    assert penetration(tr.params) < 0.5 * penetration(inside)


def test_offline_reaches_a_lower_energy_than_realtime():
    fr = _frames("rgb2hands", 2, seed=0).subset(np.arange(1))
    cfg = {"iterations": {"realtime": 10, "offline": 30}, "restarts": {"offline": 3}}
    rt = D.track_depth(fr, "realtime", cfg, model=_model())
    off = D.track_depth(fr, "offline", cfg, model=_model())
    assert off.energy[0] < rt.energy[0]
    assert off.runtime_ms[0] > rt.runtime_ms[0]


def test_fit_depth_sequences_shapes_runtime_and_no_ground_truth_used():
    a = _frames("tzionas", 3, seed=0, sequence=0)
    b = _frames("tzionas", 2, seed=1, sequence=7)
    frames = TwoHandFrames.concatenate([a, b])
    cfg = {"iterations": {"realtime": 3}, "n_points": 64}
    res = D.fit_depth_sequences(frames, "realtime", cfg, _model())
    assert set(vars(res)) == {"keypoints3d", "keypoints2d", "missed", "runtime_ms"}
    assert res.keypoints3d.shape == (5, 2, 21, 3) and res.keypoints2d.shape == (5, 2, 21, 2)
    assert res.missed.shape == (5,) and not res.missed.any()
    assert res.runtime_ms.shape == (5,) and np.all(np.isfinite(res.runtime_ms)) and np.all(res.runtime_ms > 0)
    k = frames.K[:, None, None]
    uvw = np.einsum("nhkij,nhkj->nhki", np.broadcast_to(k, (5, 2, 21, 3, 3)), res.keypoints3d)
    np.testing.assert_allclose(res.keypoints2d, uvw[..., :2] / uvw[..., 2:], atol=1e-6)
    # the fit reads only depth, seg and K: wiping the ground truth changes nothing
    blind = TwoHandFrames(**vars(frames))
    for name in ("keypoints3d", "keypoints2d", "betas", "pose", "global_orient", "transl"):
        setattr(blind, name, np.full_like(getattr(frames, name), np.nan))
    again = D.fit_depth_sequences(blind, "realtime", cfg, _model())
    np.testing.assert_allclose(again.keypoints3d, res.keypoints3d, atol=1e-9)
    # a fit from the centroid start, 3 iterations a frame: the hands are found (the mean pose is ~2 cm off)
    err = np.linalg.norm(res.keypoints3d - frames.keypoints3d, axis=-1).mean() * 1000.0
    assert err < 40.0, err


def test_initialisation_faces_the_camera_at_the_point_cloud():
    from hands.data.motion import _orientation_matrices
    from hands.models.rotations import axis_angle_to_matrix

    fr, truth = _one()
    m = _model(torch.float64)
    init = D.initial_params(fr, 0, m)
    k = m.n_betas
    for h, side in enumerate(("left", "right")):
        r = axis_angle_to_matrix(torch.as_tensor(init[h, k + 45 : k + 48])).numpy()
        np.testing.assert_allclose(r, _orientation_matrices(np.zeros((1, 3)), side)[0], atol=1e-9)
        np.testing.assert_allclose(init[h, k : k + 45], m.hands[h].hands_mean.numpy())
        assert np.all(init[h, :k] == 0)
    b, p, g, t = (torch.as_tensor(a[None]) for a in D.unpack_params(init, k))
    with torch.no_grad():
        verts = m(betas=b, pose=p, global_orient=g, transl=t).vertices[0].numpy()
    from hands.models.camera import depth_to_points

    for h in range(2):
        cloud = depth_to_points(np.where(fr.seg[0] == h + 1, fr.depth[0], 0.0).astype(np.float64), fr.K[0])
        np.testing.assert_allclose(verts[h].mean(0), cloud.mean(0) + [0, 0, 0.01], atol=1e-9)


def test_bad_input_is_one_clear_error():
    fr, _ = _one()
    with pytest.raises(ValueError, match="variant"):
        D.fit_depth_sequences(fr, "fast", None, _model())
    with pytest.raises(ValueError, match="unknown config key"):
        D.fit_depth_sequences(fr, "realtime", {"iters": 3}, _model())
    with pytest.raises(ValueError, match="init"):
        D.track_depth(fr, "realtime", None, _model(), init=np.zeros((2, 2, 61)))
    assert set(D.METHOD_NAMES.values()) == {
        "Depth fit, real-time (Mueller et al. style)",
        "Depth fit, offline (Tzionas et al. style)",
    }
    assert "segmentation" in D.NOTE
