"""Tests for the LBS hot path (hands.models.lbs.prepare_lbs / lbs_prepared) and HandModel's use of it.

The reference is the plain :func:`hands.models.lbs.lbs` (itself tested against hand-computed poses, a naive
sequential chain and gradcheck in test_lbs.py) and a transcription of smplx's MANO forward with the same
rotation matrices; results must agree to 1e-12 m (float64), far inside the 1e-9 m budget.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from hands.models import HandModel, load_hand_model
from hands.models.lbs import batch_rigid_transform, lbs, lbs_prepared, prepare_lbs
from hands.models.rotations import axis_angle_to_matrix

sys.path.insert(0, str(Path(__file__).parent))
import synthetic_mano as sm  # noqa: E402

D = torch.float64
PARENTS = tuple(int(p) for p in sm.MANO_PARENTS)


def _tensors(dtype=D):
    m = sm.build_model()
    return m, {k: torch.tensor(m[k], dtype=dtype) for k in ("v_template", "shapedirs", "posedirs", "J_regressor")} | {
        "weights": torch.tensor(m["weights"], dtype=dtype)
    }


def _reference(t, parents, betas, pose, transl):
    v, j, a = lbs(betas, pose, t["v_template"], t["shapedirs"], t["posedirs"], t["J_regressor"], parents, t["weights"])
    a = a.clone()
    a[:, :, :3, 3] += transl[:, None]
    rest = torch.einsum(
        "jv,bvc->bjc",
        t["J_regressor"],
        t["v_template"] + torch.einsum("bk,vck->bvc", betas, t["shapedirs"][..., : betas.shape[1]]),
    )
    return v + transl[:, None], j + transl[:, None], a, rest


def _smplx_transcription(t, parents, betas, rot, transl):
    """smplx's lbs (pose2rot=False path: same rotations) + translation, written out op by op."""
    b = betas.shape[0]
    v_shaped = t["v_template"] + torch.einsum("bl,mkl->bmk", betas, t["shapedirs"][..., : betas.shape[1]])
    joints = torch.einsum("bik,ji->bjk", v_shaped, t["J_regressor"])[..., None]
    eye = torch.eye(3, dtype=D)
    posedirs = t["posedirs"].reshape(-1, t["posedirs"].shape[-1]).T
    v_posed = torch.matmul((rot[:, 1:] - eye).reshape(b, -1), posedirs).view(b, -1, 3) + v_shaped
    rel = joints.clone()
    rel[:, 1:] -= joints[:, list(parents[1:])]
    local = torch.cat([F.pad(rot, [0, 0, 0, 1]), F.pad(rel, [0, 0, 0, 1], value=1)], dim=3)
    chain = [local[:, 0]]
    for i in range(1, len(parents)):
        chain.append(torch.matmul(chain[parents[i]], local[:, i]))
    g = torch.stack(chain, dim=1)
    a = g - F.pad(torch.matmul(g, F.pad(joints, [0, 0, 0, 1])), [3, 0, 0, 0, 0, 0, 0, 0])
    tt = torch.matmul(t["weights"][None].expand(b, -1, -1), a.view(b, len(parents), 16)).view(b, -1, 4, 4)
    vh = torch.cat([v_posed, torch.ones(b, v_posed.shape[1], 1, dtype=D)], dim=2)
    v = torch.matmul(tt, vh[..., None])[:, :, :3, 0]
    return v + transl[:, None], g[:, :, :3, 3] + transl[:, None]


def _inputs(b, k=10, n=16, seed=0, dtype=D):
    g = torch.Generator().manual_seed(seed)
    return (
        torch.randn(b, k, generator=g, dtype=dtype) * 0.7,
        torch.randn(b, 3 * n, generator=g, dtype=dtype) * 0.8,
        torch.randn(b, 3, generator=g, dtype=dtype) * 0.3,
    )


@pytest.mark.parametrize(("b", "k"), [(1, 10), (5, 10), (3, 4)])
def test_prepared_equals_reference_lbs(b, k):
    _, t = _tensors()
    prep = prepare_lbs(t["v_template"], t["shapedirs"], t["posedirs"], t["J_regressor"], PARENTS, t["weights"])
    betas, pose, transl = _inputs(b, k)
    pose[0, 6:9] = 0.0  # one joint exactly unrotated
    got = lbs_prepared(prep, betas, pose, transl)[:4]
    for g, w in zip(got, _reference(t, PARENTS, betas, pose, transl), strict=True):
        assert g.shape == w.shape
        torch.testing.assert_close(g, w, atol=1e-12, rtol=0)


def test_prepared_agrees_with_smplx_transcription_to_1e9_m():
    _, t = _tensors()
    prep = prepare_lbs(t["v_template"], t["shapedirs"], t["posedirs"], t["J_regressor"], PARENTS, t["weights"])
    betas, pose, transl = _inputs(4)
    v, j = _smplx_transcription(t, PARENTS, betas, axis_angle_to_matrix(pose.reshape(4, 16, 3)), transl)
    got_v, got_j = lbs_prepared(prep, betas, pose, transl)[:2]
    assert (got_v - v).abs().max() < 1e-12 and (got_j - j).abs().max() < 1e-12


def test_level_order_chain_equals_sequential_chain_on_random_trees():
    # random topologically sorted trees, including levels whose parents are not the previous level in order
    rng = np.random.default_rng(4)
    for trial in range(4):
        n = int(rng.integers(3, 12))
        parents = (-1,) + tuple(int(rng.integers(0, j)) for j in range(1, n))
        v = 9
        gen = torch.Generator().manual_seed(trial)
        t = {
            "v_template": torch.randn(v, 3, generator=gen, dtype=D),
            "shapedirs": torch.randn(v, 3, 2, generator=gen, dtype=D) * 0.1,
            "posedirs": torch.randn(v, 3, 9 * (n - 1), generator=gen, dtype=D) * 0.1,
            "J_regressor": torch.softmax(torch.randn(n, v, generator=gen, dtype=D), 1),
            "weights": torch.softmax(torch.randn(v, n, generator=gen, dtype=D), 1),
        }
        prep = prepare_lbs(t["v_template"], t["shapedirs"], t["posedirs"], t["J_regressor"], parents, t["weights"])
        betas, pose, transl = _inputs(2, k=2, n=n, seed=trial)
        got = lbs_prepared(prep, betas, pose, transl)
        rot = axis_angle_to_matrix(pose.reshape(2, n, 3))
        want_v, want_j = _smplx_transcription(t, parents, betas, rot, transl)  # sequential chain
        torch.testing.assert_close(got[0], want_v, atol=1e-12, rtol=0)
        torch.testing.assert_close(got[1], want_j, atol=1e-12, rtol=0)
        torch.testing.assert_close(got[1], batch_rigid_transform(rot, got[3], parents)[0] + transl[:, None])


def test_weights_not_summing_to_one_still_translate_exactly():
    _, t = _tensors()
    t["weights"] = t["weights"] * 1.0005  # within the loader's 1e-3 tolerance
    prep = prepare_lbs(t["v_template"], t["shapedirs"], t["posedirs"], t["J_regressor"], PARENTS, t["weights"])
    betas, pose, transl = _inputs(2)
    transl = transl * 10
    got = lbs_prepared(prep, betas, pose, transl)[0]
    torch.testing.assert_close(got, _reference(t, PARENTS, betas, pose, transl)[0], atol=1e-12, rtol=0)


def test_prepared_rejects_bad_shapes():
    _, t = _tensors()
    prep = prepare_lbs(t["v_template"], t["shapedirs"], t["posedirs"], t["J_regressor"], PARENTS, t["weights"])
    with pytest.raises(ValueError, match="48"):
        lbs_prepared(prep, torch.zeros(1, 10, dtype=D), torch.zeros(1, 45, dtype=D))
    with pytest.raises(ValueError, match="shape coefficients"):
        lbs_prepared(prep, torch.zeros(1, 11, dtype=D), torch.zeros(1, 48, dtype=D))
    with pytest.raises(ValueError, match="inconsistent sizes"):
        prepare_lbs(t["v_template"], t["shapedirs"], t["posedirs"], t["J_regressor"][:, 1:], PARENTS, t["weights"])


# ---------------------------------------------------------------- HandModel


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    return sm.write_npz(sm.build_model(), tmp_path_factory.mktemp("lbs") / "hand.npz")


def _model(path, dtype=D) -> HandModel:
    return load_hand_model(path, dtype=dtype)


def test_hand_model_matches_reference_lbs_float64(model_file):
    model = _model(model_file)
    _, t = _tensors()
    betas, pose, transl = _inputs(3)
    out = model(betas, pose[:, 3:], pose[:, :3], transl)
    v, j, a, rest = _reference(t, PARENTS, betas, pose, transl)
    for got, want in ((out.vertices, v), (out.joints, j), (out.transforms, a), (out.rest_joints, rest)):
        torch.testing.assert_close(got, want, atol=1e-12, rtol=0)
    tips = v[:, model.fingertip_ids]
    torch.testing.assert_close(out.keypoints, torch.cat([j, tips], 1)[:, model._kp_index], atol=1e-12, rtol=0)


def test_hand_model_after_to_uses_the_moved_buffers(model_file):
    m32 = _model(model_file, torch.float32)
    m64 = m32.to(D)
    betas, pose, transl = _inputs(2)
    out = m64(betas, pose[:, 3:], pose[:, :3], transl)
    assert out.vertices.dtype == D
    torch.testing.assert_close(
        out.vertices, _model(model_file)(betas, pose[:, 3:], pose[:, :3], transl).vertices, atol=1e-6, rtol=0
    )


def test_inference_mode_gives_the_same_results_and_autograd_still_works(model_file):
    model = _model(model_file)
    betas, pose, transl = _inputs(2)
    with torch.inference_mode():
        v_inf = model(betas, pose[:, 3:], pose[:, :3], transl).vertices
    v = model(betas, pose[:, 3:], pose[:, :3], transl).vertices
    assert torch.equal(v_inf, v)
    p = pose.clone().requires_grad_()
    model(betas, p[:, 3:], p[:, :3], transl).vertices.sum().backward()
    assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0


def test_jacfwd_and_jacrev_match_finite_differences(model_file):
    model = _model(model_file)
    betas, pose, transl = _inputs(1, seed=3)
    pose[0, 9:12] = 0.0  # a joint at exactly zero rotation (the Taylor branch)
    x0 = torch.cat([betas[0], pose[0], transl[0]])

    def f(x):
        out = model(x[None, :10], x[None, 13:58], x[None, 10:13], x[None, 58:])
        return torch.cat([out.vertices[0, ::7].reshape(-1), out.keypoints[0].reshape(-1)])

    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # e.g. "no batching rule": a slow per-sample fallback
        jf = torch.func.jacfwd(f)(x0)
        jr = torch.func.jacrev(f)(x0)
    eps = 1e-6
    eye = torch.eye(x0.numel(), dtype=D)
    fd = torch.stack([(f(x0 + eps * e) - f(x0 - eps * e)) / (2 * eps) for e in eye], dim=1)
    torch.testing.assert_close(jf, fd, atol=1e-7, rtol=0)
    torch.testing.assert_close(jr, jf, atol=1e-12, rtol=0)


def test_vmap_over_frames_equals_the_batched_call(model_file):
    model = _model(model_file)
    betas, pose, transl = _inputs(4)

    def one(b, p, t):
        out = model(b[None], p[None, 3:], p[None, :3], t[None])
        return out.vertices[0], out.keypoints[0]

    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        v, k = torch.func.vmap(one)(betas, pose, transl)
    out = model(betas, pose[:, 3:], pose[:, :3], transl)
    torch.testing.assert_close(v, out.vertices, atol=1e-12, rtol=0)
    torch.testing.assert_close(k, out.keypoints, atol=1e-12, rtol=0)


def test_zero_pose_zero_shape_gives_the_exact_template(model_file):
    model = _model(model_file)
    out = model()
    torch.testing.assert_close(out.vertices[0], model.v_template, atol=1e-15, rtol=0)
    assert torch.equal(out.transforms[0, :, 3], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=D).expand(16, 4))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_rodrigues_derivatives_at_exactly_zero_are_finite_and_exact(dtype):
    # the branch-free sinc form: first derivatives at w = 0 are the skew generators, in both dtypes
    jac = torch.func.jacfwd(axis_angle_to_matrix)(torch.zeros(3, dtype=dtype))
    gens = torch.stack(
        [torch.linalg.cross(torch.eye(3, dtype=dtype)[i].expand(3, 3), torch.eye(3, dtype=dtype)) for i in range(3)]
    )
    assert torch.isfinite(jac).all()
    torch.testing.assert_close(jac.permute(2, 1, 0), gens, atol=0, rtol=0)
    hess = torch.func.jacfwd(torch.func.jacrev(axis_angle_to_matrix))(torch.zeros(3, dtype=dtype))
    assert torch.isfinite(hess).all()


def test_load_state_dict_rebuilds_the_prepared_layouts(model_file):
    model = _model(model_file)
    state = model.state_dict()
    state["v_template"] = state["v_template"] + torch.tensor([0.01, 0.0, 0.0], dtype=D)
    model.load_state_dict(state)
    out = model()
    torch.testing.assert_close(out.vertices[0], state["v_template"], atol=1e-15, rtol=0)
