"""HandModel.forward's compiled inference path (hands.models._lbs_compiled) against its torch path."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from hands.models import _lbs_compiled, load_hand_model
from hands.models import hand_model as hm

sys.path.insert(0, str(Path(__file__).parent))
import synthetic_mano as sm  # noqa: E402

pytestmark = pytest.mark.skipif(not _lbs_compiled.AVAILABLE, reason="numba missing")
FIELDS = ("vertices", "joints", "keypoints", "transforms", "rest_joints")


@pytest.fixture(scope="module")
def model_files(tmp_path_factory):
    """The synthetic hand, and the same with pose correctives and dense skinning weights."""
    d = tmp_path_factory.mktemp("lbsc")
    data = sm.build_model()
    rng = np.random.default_rng(0)
    bent = dict(data)
    bent["posedirs"] = rng.normal(size=np.shape(data["posedirs"])) * 1e-3
    bent["weights"] = 0.9 * np.asarray(data["weights"]) + 0.1 / 16  # every joint on every vertex
    return sm.write_npz(data, d / "hand.npz"), sm.write_npz(bent, d / "bent.npz")


def _inputs(b, dtype, seed=0):
    g = torch.Generator().manual_seed(seed)
    betas = torch.randn(b, 10, generator=g, dtype=torch.float64).to(dtype)
    pose = (torch.randn(b, 45, generator=g, dtype=torch.float64) * 0.6).to(dtype)
    go = torch.randn(b, 3, generator=g, dtype=torch.float64).to(dtype)
    tr = (torch.randn(b, 3, generator=g, dtype=torch.float64) * 0.1).to(dtype)
    pose[0, 6:9] = 0.0  # a joint at exactly zero rotation
    pose[-1, 12:15] = 1e-5  # and one just off it (the series branch)
    return betas, pose, go, tr


def _both(monkeypatch, model, *args, **kw):
    with torch.no_grad():
        fast = model(*args, **kw)
        with monkeypatch.context() as m:
            m.setattr(hm, "_COMPILED", False)
            ref = model(*args, **kw)
    return fast, ref


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("which", [0, 1])
@pytest.mark.parametrize("b", [1, 4])
def test_compiled_forward_equals_the_torch_forward(monkeypatch, model_files, dtype, which, b):
    model = load_hand_model(model_files[which], dtype=dtype)
    fast, ref = _both(monkeypatch, model, *_inputs(b, dtype))
    tol = 1e-12 if dtype == torch.float64 else 3e-6
    for f in FIELDS:
        a, r = getattr(fast, f), getattr(ref, f)
        assert a.dtype == dtype and a.shape == r.shape, f
        torch.testing.assert_close(a, r, rtol=0, atol=tol * max(1.0, float(r.abs().max())), msg=f)
    assert torch.equal(fast.full_pose, ref.full_pose)


def test_compiled_forward_of_the_builtin_hand_fewer_betas_and_pca(monkeypatch):
    model = load_hand_model("builtin", dtype=torch.float64)
    betas, pose, go, tr = _inputs(3, torch.float64, seed=2)
    fast, ref = _both(monkeypatch, model, betas[:, :4], pose, go, tr)
    for f in FIELDS:
        torch.testing.assert_close(getattr(fast, f), getattr(ref, f), rtol=0, atol=1e-12)
    pca = load_hand_model("builtin", dtype=torch.float64, pose_space="pca")  # the articulation from 6 PCA terms
    fast, ref = _both(monkeypatch, pca, betas, pose[:, :6], go, tr)
    torch.testing.assert_close(fast.vertices, ref.vertices, rtol=0, atol=1e-12)


def test_gradients_and_transforms_take_the_torch_path(model_files):
    """Recording autograd or under torch.func the forward is the torch one; plain tensors take the compiled one."""
    model = load_hand_model(model_files[1], dtype=torch.float64)
    betas, pose, go, tr = _inputs(2, torch.float64)
    assert hm._compiled_ok(betas, pose, go, tr)
    p = pose.clone().requires_grad_()
    assert not hm._compiled_ok(betas, p, go, tr)
    out = model(betas, p, go, tr)
    assert out.vertices.grad_fn is not None
    out.vertices.sum().backward()
    assert p.grad is not None and bool(p.grad.abs().gt(0).any())
    jac = torch.func.jacfwd(lambda t: model(betas[:1], pose[:1], go[:1], t).vertices)(tr[:1])
    assert jac.shape == (1, model.n_vertices, 3, 1, 3)
    torch.testing.assert_close(jac[0, :, :, 0], torch.eye(3, dtype=torch.float64).expand(model.n_vertices, 3, 3))
    assert model(betas, pose, go, tr).vertices.grad_fn is None
