"""The fused analytic Jacobian pass (hands.papers.rgb2hands._fused) against the torch assembly it replaces."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from hands.data.motion import MotionConfig, default_camera, generate_motion
from hands.models.two_hands import TwoHandModel
from hands.papers.rgb2hands import _kernels as K
from hands.papers.rgb2hands import energies as E
from hands.papers.rgb2hands import fitter as F

pytestmark = pytest.mark.skipif(not K.AVAILABLE, reason="numba missing")

PX = 64
F_NAMES = ("seg_prob", "dense", "heat", "intra", "inter")
VARIANTS = ["all", "no_dense", "no_key_prior", "first_frame", "no_sil_overlap", "no_temporal"]


def _model(dtype: torch.dtype, correctives: bool) -> TwoHandModel:
    model = TwoHandModel(dtype=dtype)
    if correctives:  # the built-in hand has none; a MANO file has
        g = torch.Generator().manual_seed(9)
        for hand in model.hands:
            hand.posedirs.copy_(torch.randn(hand.posedirs.shape, generator=g, dtype=torch.float64).to(dtype) * 1e-3)
            hand._prepare_lbs()  # the forward's layouts from the changed arrays
    return model


@pytest.fixture(scope="module")
def scene():
    """Three frames of two close hands (overlap pairs get selected) with perfect network outputs."""
    cam = default_camera().resized(PX, PX)
    mo = generate_motion(2, MotionConfig(regime="rgb2hands", n_frames=3))
    arr = F.observation_arrays_from_truth(mo.vertices, mo.keypoints, cam.K, PX, PX, TwoHandModel(dtype=torch.float64))
    x = np.concatenate([np.broadcast_to(mo.betas, (3, 2, 10)), mo.pose, mo.global_orient, mo.transl], -1)
    g = torch.Generator().manual_seed(2)
    x = torch.as_tensor(x.reshape(3, -1)) + 0.02 * torch.randn(3, 2 * E.N_HAND, generator=g, dtype=torch.float64)
    x.view(3, 2, E.N_HAND)[0, 0, 10:55] *= 4.0  # one hand far from the mean pose: the prior's threshold is on
    prev = x + 0.01 * torch.randn(x.shape, generator=g, dtype=torch.float64)
    return cam, arr, x, prev


def _problem(scene, dtype, correctives, variant):
    cam, arr, x, prev = scene
    cfg = F.FitterConfig(dtype="float64" if dtype == torch.float64 else "float32")
    tr = F.Tracker(_model(dtype, correctives), cfg)
    obs = E.prepare_observations(*[arr[k] for k in F_NAMES], tr.features, tr.alpha, dtype=dtype)
    x, prev = x.to(dtype), prev.to(dtype)
    boundary, overlap = tr._selections(x, obs, cam.K, cfg)
    assert bool(overlap[1].any()) and bool(boundary[1].gt(0).any())
    sym = True
    if variant == "no_dense":
        cfg = dataclasses.replace(cfg, use_dense=False)
    elif variant == "no_key_prior":
        cfg = dataclasses.replace(cfg, use_key=False, use_prior=False, use_scale=False, use_intra=False)
    elif variant == "first_frame":  # the initialisation's energy
        cfg = dataclasses.replace(cfg, use_sil=False, use_intra=False, use_inter=False, use_overlap=False)
        prev, boundary, overlap, sym = None, None, None, False
    elif variant == "no_sil_overlap":
        cfg = dataclasses.replace(cfg, use_sil=False, use_overlap=False, use_inter=False)
    elif variant == "no_temporal":
        cfg = dataclasses.replace(cfg, use_temporal=False, use_dense=False, use_intra=False)
    return tr, obs, torch.as_tensor(cam.K, dtype=dtype), cfg, prev, boundary, overlap, sym, x


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("correctives", [False, True])
def test_fused_pass_equals_the_torch_assembly_in_float64(scene, variant, correctives):
    tr, obs, k, cfg, prev, boundary, overlap, sym, x = _problem(scene, torch.float64, correctives, variant)
    args = (obs, k, cfg, prev, boundary, overlap, sym)
    jf, rf = tr.analytic_jacobian(*args, with_residual=True, backend="fused")(x)
    jt, rt = tr.analytic_jacobian(*args, with_residual=True, backend="torch")(x)
    r_ref = tr.residual_fn(*args[:6], symmetric=sym)(x)
    assert rf.shape == r_ref.shape and rf.dtype == torch.float64
    torch.testing.assert_close(rf, r_ref, rtol=0, atol=1e-12 * float(r_ref.abs().max()))
    torch.testing.assert_close(rt, r_ref, rtol=0, atol=1e-12 * float(r_ref.abs().max()))
    assert torch.equal(jf.block_rows, jt.block_rows) and torch.equal(jf.dense_rows, jt.dense_rows)
    a, b = jf.to_dense(), jt.to_dense()
    assert a.shape == b.shape
    assert float((a - b).abs().max()) <= 1e-12 * float(b.abs().max())
    assert bool(b.abs().gt(0).any(-1).any(-1).all())  # every problem has rows (not a vacuous comparison)


@pytest.mark.parametrize("variant", ["all", "first_frame"])
def test_fused_pass_agrees_in_float32(scene, variant):
    tr, obs, k, cfg, prev, boundary, overlap, sym, x = _problem(scene, torch.float32, False, variant)
    args = (obs, k, cfg, prev, boundary, overlap, sym)
    jf, rf = tr.analytic_jacobian(*args, with_residual=True, backend="fused")(x)
    jt, rt = tr.analytic_jacobian(*args, with_residual=True, backend="torch")(x)
    assert rf.dtype == torch.float32 and jf.blocks.dtype == torch.float32
    torch.testing.assert_close(rf, rt, rtol=0, atol=2e-5 * float(rt.abs().max()))
    a, b = jf.to_dense(), jt.to_dense()
    torch.testing.assert_close(a, b, rtol=0, atol=2e-5 * float(b.abs().max()))


def test_fused_pass_contract(scene):
    tr, obs, k, cfg, prev, boundary, overlap, sym, x = _problem(scene, torch.float64, False, "all")
    args = (obs, k, cfg, prev, boundary, overlap, sym)
    jac = tr.analytic_jacobian(*args, backend="fused")
    assert not jac.returns_residual
    out = jac(x)
    assert tuple(out.shape) == (x.shape[0], tr.residual_fn(*args[:6]).__call__(x).shape[1], 2 * E.N_HAND)
    with pytest.raises(ValueError, match="backend"):
        tr.analytic_jacobian(*args, backend="cuda")
    # a non-finite point gives non-finite residuals (the LM rejects the step), not garbage
    bad = x.clone()
    bad[1, 60] = float("nan")
    _, r = tr.analytic_jacobian(*args, with_residual=True, backend="fused")(bad)
    assert bool(r[1].isnan().any()) and bool(r[0].isfinite().all())


def test_tracking_with_the_fused_pass_matches_the_torch_one(scene, monkeypatch):
    """A short track: the same fitted parameters to float64 rounding, whichever assembly runs."""
    cam, arr, _, _ = scene
    model = TwoHandModel(dtype=torch.float64)
    cfg = F.FitterConfig(dtype="float64")
    tr = F.Tracker(model, cfg)
    a = F.track_sequences([arr], cam.K, cfg, model, tracker=tr)[0]
    orig = F.Tracker.analytic_jacobian

    def torch_only(self, *args, **kw):
        return orig(self, *args, **{**kw, "backend": "torch"})

    monkeypatch.setattr(F.Tracker, "analytic_jacobian", torch_only)
    b = F.track_sequences([arr], cam.K, cfg, model, tracker=F.Tracker(model, cfg))[0]
    for name in ("betas", "pose", "global_orient", "transl"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-7)
    np.testing.assert_allclose(a.energy, b.energy, rtol=1e-7)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("correctives", [False, True])
def test_posed_meshes_equal_the_model_forward_and_the_poser_centres(dtype, correctives):
    model = _model(dtype, correctives)
    tr = F.Tracker(model, F.FitterConfig(dtype="float64" if dtype == torch.float64 else "float32"))
    g = torch.Generator().manual_seed(1)
    x = (torch.randn(3, 2 * E.N_HAND, generator=g, dtype=torch.float64) * 0.4).to(dtype)
    x.view(3, 2, E.N_HAND)[:, :, 58:61] = torch.tensor([0.0, 0.0, 0.5], dtype=dtype)
    verts, centres = tr.posed_meshes(x)
    betas, pose, go, trn = E.split_params(x)
    with torch.no_grad():
        ref_v = model(betas=betas, pose=pose, global_orient=go, transl=trn).vertices
        ref_c = tr.poser(x).centres
    tol = 1e-12 if dtype == torch.float64 else 2e-6
    assert verts.dtype == dtype and verts.shape == ref_v.shape and centres.shape == ref_c.shape
    torch.testing.assert_close(verts, ref_v, rtol=0, atol=tol)
    torch.testing.assert_close(centres, ref_c, rtol=0, atol=tol)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compiled_overlap_selection_picks_the_torch_pairs(dtype):
    model = TwoHandModel(dtype=dtype)
    cands = torch.nonzero(E.overlap_candidates(model))
    g = torch.Generator().manual_seed(4)
    c = (torch.randn(3, 2, model.spheres[0].n_spheres, 3, generator=g, dtype=torch.float64) * 0.05).to(dtype)
    sig = (torch.rand(3, 2, c.shape[2], generator=g, dtype=torch.float64) * 0.005 + 0.002).to(dtype)
    fast = E.select_overlap_pairs(c, sig, cands, 1000)
    ref = E.select_overlap_pairs(c.clone().requires_grad_(True), sig, cands, 1000)  # recording: the torch path
    # the same overlapping pairs in the same order (the order of the padding pairs, overlap ~0, is not defined)
    assert torch.equal(fast[1], ref[1]) and torch.equal(fast[0][fast[1]], ref[0][ref[1]])
    assert bool(fast[1].any()) and not bool(fast[1].all())  # overlapping and padding pairs both present
