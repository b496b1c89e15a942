"""The fitter's closed-form Jacobians (hand model, every term) against torch.func forward mode, float64."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from hands.data.motion import MotionConfig, default_camera, generate_motion
from hands.models.rotations import axis_angle_left_jacobian, axis_angle_to_matrix, skew
from hands.models.two_hands import TwoHandModel
from hands.papers.rgb2hands import _kernels as K
from hands.papers.rgb2hands import energies as E
from hands.papers.rgb2hands import fitter as F

PX = 64
F_NAMES = ("seg_prob", "dense", "heat", "intra", "inter")


@pytest.fixture(scope="module")
def model64():
    return TwoHandModel(dtype=torch.float64)


def _block_diagonal(jac_full: torch.Tensor) -> torch.Tensor:
    """``jacfwd`` of a batched function, ``(B, ..., B, P)`` -> the per-problem ``(B, ..., P)``."""
    b = jac_full.shape[0]
    idx = torch.arange(b)
    return jac_full.movedim(-2, 1)[idx, idx]


@pytest.mark.parametrize("scale", [0.0, 1e-4, 0.05, 0.7, 3.0])
def test_left_jacobian_turns_axis_angle_changes_into_world_angular_velocity(scale):
    g = torch.Generator().manual_seed(3)
    w = torch.randn(6, 3, generator=g, dtype=torch.float64) * scale
    for i in range(6):
        d = torch.func.jacfwd(axis_angle_to_matrix)(w[i])  # (3, 3, 3): d R / d w_k in the last axis
        jl = axis_angle_left_jacobian(w[i])
        pred = torch.stack([skew(jl[:, k]) @ axis_angle_to_matrix(w[i]) for k in range(3)], -1)
        torch.testing.assert_close(d, pred, rtol=0, atol=1e-13)
    assert axis_angle_left_jacobian(w.float()).dtype == torch.float32


BACKENDS = ["torch", pytest.param("numba", marks=pytest.mark.skipif(not K.AVAILABLE, reason="numba missing"))]


@pytest.fixture(scope="module")
def model64_correctives():
    """The built-in hand has no pose correctives (posedirs = 0); a MANO file has: random ones exercise them."""
    model = TwoHandModel(dtype=torch.float64)
    g = torch.Generator().manual_seed(9)
    for hand in model.hands:
        hand.posedirs.copy_(torch.randn(hand.posedirs.shape, generator=g, dtype=torch.float64) * 1e-3)
    return model


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("correctives", [False, True])
def test_posed_points_and_their_jacobian_match_forward_mode(model64, model64_correctives, backend, correctives):
    model = model64_correctives if correctives else model64
    poser = E.StackedPoser(model, E.fit_vertex_subset(model, 60))
    g = torch.Generator().manual_seed(0)
    x = torch.randn(3, 2 * E.N_HAND, generator=g, dtype=torch.float64) * 0.4
    x.view(3, 2, E.N_HAND)[:, :, 58:61] = torch.tensor([0.0, 0.0, 0.5], dtype=torch.float64)
    posed, jac = poser.jacobian(x, backend=backend)
    ref = poser(x)
    for name in ("vertices", "keypoints", "centres", "palm"):
        torch.testing.assert_close(getattr(posed, name), getattr(ref, name), rtol=0, atol=1e-12)

    def fn(xx):
        p = poser(xx)
        return p.vertices, p.keypoints, p.centres, p.palm

    full = torch.func.jacfwd(fn)(x)
    for name, jf in zip(("vertices", "keypoints", "centres"), full[:3], strict=True):
        jd = _block_diagonal(jf).reshape(*jf.shape[:4], 2, E.N_HAND)
        mine = getattr(jac, name)
        for h in range(2):
            torch.testing.assert_close(mine[:, h], jd[:, h, :, :, h], rtol=0, atol=1e-12)
            assert float(jd[:, h, :, :, 1 - h].abs().max()) == 0.0  # a hand's points ignore the other hand
    jp = _block_diagonal(full[3]).reshape(3, 2, 2, E.N_HAND)
    for h in range(2):
        torch.testing.assert_close(jac.palm[:, h], jp[:, h, h, :10], rtol=0, atol=1e-14)
        assert float(jp[:, h, h, 10:].abs().max()) == 0.0
    _, no_centres = poser.jacobian(x, centres=False, backend=backend)
    assert no_centres.centres.shape[2] == 0
    torch.testing.assert_close(no_centres.vertices, jac.vertices, rtol=0, atol=0)


@pytest.mark.skipif(not K.AVAILABLE, reason="numba missing")
def test_compiled_and_torch_jacobians_agree_in_float32():
    model = TwoHandModel(dtype=torch.float32)
    poser = E.StackedPoser(model, E.fit_vertex_subset(model, 200))
    g = torch.Generator().manual_seed(5)
    x = torch.randn(4, 2 * E.N_HAND, generator=g) * 0.5
    x.view(4, 2, E.N_HAND)[:, :, 58:61] = torch.tensor([0.0, 0.0, 0.5])
    (pa, ja), (pb, jb) = poser.jacobian(x, backend="numba"), poser.jacobian(x, backend="torch")
    for name in ("vertices", "keypoints", "centres"):
        torch.testing.assert_close(getattr(pa, name), getattr(pb, name), rtol=0, atol=1e-6)
        scale = float(getattr(jb, name).abs().max())
        torch.testing.assert_close(getattr(ja, name), getattr(jb, name), rtol=0, atol=2e-6 * scale)
    with pytest.raises(ValueError, match="backend"):
        poser.jacobian(x, backend="cuda")


def test_bilinear_gradient_is_the_interpolants_derivative_and_zero_where_clamped():
    g = torch.Generator().manual_seed(1)
    img = torch.randn(1, 2, 7, 9, generator=g, dtype=torch.float64)
    uv = torch.rand(1, 2, 40, 2, generator=g, dtype=torch.float64) * torch.tensor([11.0, 9.0]) - 1.0
    uv[0, 0, 0] = torch.tensor([8.0, 6.0])  # the last column and row
    val, grad = E.sample_bilinear(img, uv, with_grad=True)
    torch.testing.assert_close(val, E.sample_bilinear(img, uv), rtol=0, atol=0)
    uv_req = uv.clone().requires_grad_(True)
    E.sample_bilinear(img, uv_req).sum().backward()
    torch.testing.assert_close(grad, uv_req.grad, rtol=0, atol=1e-12)
    out = (uv[..., 0] < 0) | (uv[..., 0] > 8)
    assert bool(out.any()) and float(grad[..., 0][out].abs().max()) == 0.0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compiled_bilinear_lookup_equals_the_torch_one_bit_for_bit(dtype):
    """Plain tensors take the compiled loop, tensors that record gradients the torch formulation: the same values
    and gradients to the bit, at clamped points, on the last row/column, and NaN at non-finite points."""
    from hands.papers.rgb2hands import _kernels

    if not _kernels.AVAILABLE:
        pytest.skip("numba not importable: only the torch path exists")
    g = torch.Generator().manual_seed(2)
    img = torch.randn(3, 2, 7, 9, generator=g, dtype=dtype)
    uv = (torch.rand(3, 2, 50, 2, generator=g, dtype=torch.float64) * torch.tensor([12.0, 10.0]) - 1.5).to(dtype)
    uv[0, 0, :6] = torch.tensor(
        [[8.0, 6.0], [0.0, 0.0], [8.0, 0.0], [float("nan"), 1.0], [2.0, float("inf")], [-float("inf"), 3.0]]
    ).to(dtype)
    assert E._compiled_lookup_ok(img, uv) and not E._compiled_lookup_ok(img, uv.clone().requires_grad_(True))
    for with_grad in (False, True):
        fast = E.sample_bilinear(img, uv, with_grad=with_grad)
        ref = E.sample_bilinear(img, uv.clone().requires_grad_(True), with_grad=with_grad)
        fast, ref = (fast, ref) if with_grad else ((fast,), (ref,))
        for a, b in zip(fast, ref, strict=True):
            assert a.dtype == dtype and a.shape == b.shape
            assert torch.equal(a.isnan(), b.isnan())
            assert torch.equal(torch.nan_to_num(a, nan=7.0), torch.nan_to_num(b.detach(), nan=7.0))
    assert bool(fast[0][0, 0, 3:6].isnan().all()) and not bool(fast[1].isnan().any())


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_projection_with_number_intrinsics_equals_the_tensor_ones(dtype):
    """A plain K is read as Python numbers once per call; a K that records gradients stays a tensor: the same
    pixels and derivatives to the bit."""
    k = torch.tensor([[123.456, 0.7, 31.9], [0.0, 121.1, 30.3], [0.0, 0.0, 1.0]], dtype=dtype)
    p = torch.randn(3, 2, 50, 3, dtype=dtype, generator=torch.Generator().manual_seed(4)) * 0.05
    p = p + torch.tensor([0.0, 0.0, 0.5], dtype=dtype)
    k_req = k.clone().requires_grad_(True)
    assert torch.equal(E.project_k(p, k), E.project_k(p, k_req).detach())
    assert torch.equal(E.project_jacobian(p, k), E.project_jacobian(p, k_req).detach())
    assert E.project_k(p, k).dtype == dtype


@pytest.mark.parametrize("variant", ["all", "no_dense", "no_prior", "first_frame"])
def test_residual_jacobian_matches_forward_mode_for_every_term(model64, variant):
    cam = default_camera().resized(PX, PX)
    mo = generate_motion(1, MotionConfig(regime="rgb2hands", n_frames=2))  # hands close: overlap pairs selected
    arr = F.observation_arrays_from_truth(mo.vertices[:2], mo.keypoints[:2], cam.K, PX, PX, model64)
    cfg = F.FitterConfig(dtype="float64")
    tr = F.Tracker(model64, cfg)
    obs = E.prepare_observations(*[arr[k] for k in F_NAMES], tr.features, tr.alpha, dtype=torch.float64)
    x = np.concatenate([np.broadcast_to(mo.betas, (2, 2, 10)), mo.pose[:2], mo.global_orient[:2], mo.transl[:2]], -1)
    g = torch.Generator().manual_seed(2)
    x = torch.as_tensor(x.reshape(2, -1)) + 0.02 * torch.randn(2, 2 * E.N_HAND, generator=g, dtype=torch.float64)
    prev = x + 0.01 * torch.randn(x.shape, generator=g, dtype=torch.float64)
    boundary, overlap = tr._selections(x, obs, cam.K, cfg)
    assert bool(overlap[1].any()) and bool(boundary[1].gt(0).any())
    sym = True
    if variant == "no_dense":
        cfg = dataclasses.replace(cfg, use_dense=False, use_key=False)
    elif variant == "no_prior":
        cfg = dataclasses.replace(cfg, use_prior=False, use_temporal=False, use_scale=False)
    elif variant == "first_frame":  # the initialisation's energy: no boundary, overlap, previous frame, symmetry
        cfg = dataclasses.replace(cfg, use_sil=False, use_intra=False, use_inter=False, use_overlap=False)
        prev, boundary, overlap, sym = None, None, None, False
    k = torch.as_tensor(cam.K)
    fn = tr.residual_fn(obs, k, cfg, prev, boundary, overlap, symmetric=sym)
    mine = tr.analytic_jacobian(obs, k, cfg, prev, boundary, overlap, symmetric=sym)(x).to_dense()
    ref = _block_diagonal(torch.func.jacfwd(fn)(x))
    assert mine.shape == ref.shape
    assert float((mine - ref).abs().max()) <= 1e-11 * float(ref.abs().max())


def test_candidate_list_selects_the_same_overlap_pairs_as_the_matrix(model64):
    cands = E.overlap_candidates(model64)
    g = torch.Generator().manual_seed(4)
    c = torch.randn(3, 2, model64.spheres[0].n_spheres, 3, generator=g, dtype=torch.float64) * 0.03
    sig = torch.rand(3, 2, c.shape[2], generator=g, dtype=torch.float64) * 0.005 + 0.002
    p1, m1 = E.select_overlap_pairs(c, sig, cands, 16)
    p2, m2 = E.select_overlap_pairs(c, sig, torch.nonzero(cands), 16)
    assert torch.equal(p1, p2) and torch.equal(m1, m2)
    assert bool(cands[p1[..., 0], p1[..., 1]].all())


def test_analytic_fitter_tracks_like_forward_mode():
    model = TwoHandModel(dtype=torch.float32)
    cam = default_camera().resized(PX, PX)
    mo = generate_motion(0, MotionConfig(regime="rgb2hands", n_frames=2))
    arr = F.observation_arrays_from_truth(mo.vertices[:2], mo.keypoints[:2], cam.K, PX, PX, model)
    truth = np.concatenate([mo.betas, mo.pose[0], mo.global_orient[0], mo.transl[0]], -1).reshape(-1)
    fwd = F.track_sequence(arr, cam.K, F.FitterConfig(jacobian="forward-sparse"), model, init=truth)
    ana = F.track_sequence(arr, cam.K, F.FitterConfig(jacobian="analytic"), model, init=truth)
    np.testing.assert_allclose(ana.energy, fwd.energy, rtol=1e-3)
    np.testing.assert_allclose(ana.keypoints3d, fwd.keypoints3d, atol=1e-4)


def test_collision_radii_change_no_faster_than_the_lipschitz_bound_that_sets_their_refresh():
    model = TwoHandModel(dtype=torch.float64)
    tr = F.Tracker(model, F.FitterConfig(dtype="float64"))
    lip = tr.radius_lipschitz
    assert 0.0 < lip < 0.01  # metres per unit |beta| (the FitterConfig.radius_refresh docstring)
    g = torch.Generator().manual_seed(6)
    b0 = torch.randn(16, 2, 10, generator=g, dtype=torch.float64)
    step = torch.randn(16, 2, 10, generator=g, dtype=torch.float64) * 0.05
    r0 = tr.overlap_sigmas(b0) * 3.0
    r1 = tr.overlap_sigmas(b0 + step) * 3.0
    ratio = (r1 - r0).abs() / step.norm(dim=-1, keepdim=True)
    assert float(ratio.max()) <= lip
    assert float(ratio.max()) > 0.05 * lip  # the bound is not vacuous


def test_radius_refresh_zero_recomputes_every_frame_and_the_default_stays_close():
    model = TwoHandModel(dtype=torch.float32)
    cam = default_camera().resized(PX, PX)
    mo = generate_motion(2, MotionConfig(regime="rgb2hands", n_frames=3))
    arr = F.observation_arrays_from_truth(mo.vertices[:3], mo.keypoints[:3], cam.K, PX, PX, model)
    truth = np.concatenate([mo.betas, mo.pose[0], mo.global_orient[0], mo.transl[0]], -1).reshape(-1)
    every = F.track_sequence(arr, cam.K, F.FitterConfig(radius_refresh=0.0), model, init=truth)
    default = F.track_sequence(arr, cam.K, F.FitterConfig(), model, init=truth)
    np.testing.assert_allclose(default.keypoints3d, every.keypoints3d, atol=2e-4)
    with pytest.raises(ValueError, match="radius_refresh"):
        F.FitterConfig(radius_refresh=-1.0)


def test_fitter_heads_without_the_compiled_loops_match_forward_mode(model64, monkeypatch):
    """The torch formulation (what runs where numba is missing) of the dense and intra rows."""
    monkeypatch.setattr(F, "_kernels_if_available", lambda: None)
    monkeypatch.setattr(E, "_kernels_available", lambda: False)
    test_residual_jacobian_matches_forward_mode_for_every_term(model64, "all")


def _dense_gradients_image(dense: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Image gradients ``(H, W, 3, 2)`` (d/du, d/dv) of the dense map ``(3, H, W)`` inside ``mask``: central
    differences where both neighbours are in the mask, one-sided where one is, 0 where none is."""
    g = np.zeros((*mask.shape, 3, 2))
    m = np.pad(mask, 1)
    d = np.pad(dense, ((0, 0), (1, 1), (1, 1)))
    for ax, (dr, dc) in enumerate(((0, 1), (1, 0))):
        fwd = m[1 + dr : m.shape[0] - 1 + dr, 1 + dc : m.shape[1] - 1 + dc]
        bwd = m[1 - dr : m.shape[0] - 1 - dr, 1 - dc : m.shape[1] - 1 - dc]
        df = d[:, 1 + dr : d.shape[1] - 1 + dr, 1 + dc : d.shape[2] - 1 + dc] - dense
        db = dense - d[:, 1 - dr : d.shape[1] - 1 - dr, 1 - dc : d.shape[2] - 1 - dc]
        both = fwd & bwd
        grad = np.where(both, 0.5 * (df + db), np.where(fwd, df, np.where(bwd, db, 0.0)))
        g[..., ax] = np.where(mask, grad, 0.0).transpose(1, 2, 0)
    return g


def test_dense_gradients_at_pixels_equal_the_full_image_ones():
    g = np.random.default_rng(0)
    dense = g.normal(size=(3, 9, 11))
    mask = g.random((9, 11)) > 0.3
    rr, cc = np.nonzero(mask)
    torch.testing.assert_close(
        E._dense_gradients_at(dense, mask, rr, cc), _dense_gradients_image(dense, mask)[rr, cc], rtol=0, atol=0
    )
