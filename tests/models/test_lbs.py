"""Tests for the pure LBS functions (hands.models.lbs)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from hands.models import lbs as lbs_module
from hands.models.lbs import (
    batch_rigid_transform,
    blend_shapes,
    lbs,
    pose_features,
    skin_vertices,
    vertices2joints,
)
from hands.models.rotations import axis_angle_to_matrix

sys.path.insert(0, str(Path(__file__).parent))
import synthetic_mano as sm  # noqa: E402

D = torch.float64


def _model_tensors(posedirs_zero: bool = False, dtype=D):
    m = sm.build_model()
    t = {k: torch.tensor(v, dtype=dtype) for k, v in m.items() if k not in ("kintree_table", "f")}
    if posedirs_zero:
        t["posedirs"] = torch.zeros_like(t["posedirs"])
    t["parents"] = tuple(int(p) for p in sm.MANO_PARENTS)
    return m, t


def _run_lbs(t, betas, pose):
    return lbs(
        betas, pose, t["v_template"], t["shapedirs"], t["posedirs"], t["J_regressor"], t["parents"], t["weights"]
    )


# ---------------------------------------------------------------- rotations (one Rodrigues: hands.models.rotations)


def batch_rodrigues(r: torch.Tensor) -> torch.Tensor:
    """``(N, 3)`` axis-angle -> ``(N, 3, 3)`` with the formula that :func:`lbs` uses."""
    return axis_angle_to_matrix(r)


def test_lbs_has_no_rodrigues_of_its_own():
    assert not hasattr(lbs_module, "batch_rodrigues") and not hasattr(lbs_module, "_skew")


@pytest.mark.parametrize("scale", [0.0, 1e-7, 2e-3, 5e-3, 0.0099, 0.5, 3.0])
def test_lbs_rotations_are_exactly_rotations_axis_angle_to_matrix(scale):
    # the root's LBS transform is its rotation: the same bits as hands.models.rotations gives (old lbs: its own
    # Taylor branch below 1e-2 rad differed in the last bits)
    m, t = _model_tensors()
    torch.manual_seed(3)
    r = torch.randn(4, 3, dtype=D)
    r = r / r.norm(dim=1, keepdim=True) * scale
    pose = torch.zeros(4, 48, dtype=D)
    pose[:, :3] = r
    _, _, rel = _run_lbs(t, torch.zeros(4, 10, dtype=D), pose)
    assert torch.equal(rel[:, 0, :3, :3], axis_angle_to_matrix(r))


def test_rodrigues_zero_is_identity_and_90deg_z_is_hand_computed():
    r = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, math.pi / 2]], dtype=D)
    rm = batch_rodrigues(r)
    assert torch.equal(rm[0], torch.eye(3, dtype=D))
    expected = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=D)
    torch.testing.assert_close(rm[1], expected, atol=1e-15, rtol=0)


@pytest.mark.parametrize("scale", [1e-7, 1e-3, 0.0099, 0.0101, 0.5, 3.0])
def test_rodrigues_matches_scipy(scale):
    rng = np.random.default_rng(1)
    v = rng.normal(size=(32, 3))
    v = v / np.linalg.norm(v, axis=1, keepdims=True) * scale
    got = batch_rodrigues(torch.tensor(v, dtype=D)).numpy()
    np.testing.assert_allclose(got, Rotation.from_rotvec(v).as_matrix(), atol=1e-14, rtol=0)


def test_rodrigues_gradient_at_zero_is_skew_generator():
    jac = torch.autograd.functional.jacobian(lambda r: batch_rodrigues(r[None])[0], torch.zeros(3, dtype=D))
    # dR/dr_x at 0 = [e_x]_x etc.
    gens = torch.tensor(
        [[[0, 0, 0], [0, 0, -1], [0, 1, 0]], [[0, 0, 1], [0, 0, 0], [-1, 0, 0]], [[0, -1, 0], [1, 0, 0], [0, 0, 0]]],
        dtype=D,
    )
    for i in range(3):
        torch.testing.assert_close(jac[:, :, i], gens[i], atol=1e-15, rtol=0)
    assert torch.isfinite(jac).all()


@pytest.mark.parametrize("scale", [0.0, 1e-6, 5e-3, 0.0101, 1.0, 2.5])
def test_rodrigues_gradcheck(scale):
    torch.manual_seed(0)
    r = torch.randn(6, 3, dtype=D)
    r = (r / r.norm(dim=1, keepdim=True) * scale).requires_grad_()
    assert torch.autograd.gradcheck(batch_rodrigues, (r,), eps=1e-7 if scale < 1e-2 else 1e-6, atol=1e-6)


def test_lbs_gradcheck_at_zero_pose():
    _, t = _model_tensors(dtype=D)
    pose = torch.zeros(1, 48, dtype=D, requires_grad=True)
    betas = torch.zeros(1, 10, dtype=D)
    assert torch.autograd.gradcheck(lambda p: _run_lbs(t, betas, p)[1], (pose,), eps=1e-7, atol=1e-6)


def test_rodrigues_float32_agrees_with_float64_and_is_orthonormal():
    r = torch.randn(100, 3, dtype=D) * 2
    r64 = batch_rodrigues(r)
    r32 = batch_rodrigues(r.float())
    assert r32.dtype == torch.float32
    torch.testing.assert_close(r32.double(), r64, atol=2e-6, rtol=0)
    torch.testing.assert_close(r64 @ r64.transpose(1, 2), torch.eye(3, dtype=D).expand(100, 3, 3))
    torch.testing.assert_close(torch.linalg.det(r64), torch.ones(100, dtype=D))


# ---------------------------------------------------------------- shapes / joints / features


def test_blend_shapes_matches_explicit_sum_and_checks_shapes():
    sd = torch.randn(7, 3, 4, dtype=D)
    b = torch.randn(2, 3, dtype=D)  # fewer coefficients than directions is allowed
    got = blend_shapes(b, sd)
    want = torch.stack([sum(b[i, k] * sd[:, :, k] for k in range(3)) for i in range(2)])
    torch.testing.assert_close(got, want)
    with pytest.raises(ValueError):
        blend_shapes(torch.randn(2, 5, dtype=D), sd)
    with pytest.raises(ValueError):
        blend_shapes(b, torch.randn(7, 4, dtype=D))


def test_vertices2joints_averages():
    v = torch.arange(12, dtype=D).reshape(1, 4, 3)
    jr = torch.tensor([[0.5, 0.5, 0, 0], [0, 0, 0, 1]], dtype=D)
    torch.testing.assert_close(vertices2joints(jr, v), torch.tensor([[[1.5, 2.5, 3.5], [9.0, 10.0, 11.0]]], dtype=D))
    with pytest.raises(ValueError):
        vertices2joints(jr, torch.zeros(1, 5, 3, dtype=D))


def test_pose_features_layout():
    rot = torch.eye(3, dtype=D).repeat(2, 3, 1, 1)
    rot[1, 2] = batch_rodrigues(torch.tensor([[0.0, 0.0, math.pi / 2]], dtype=D))[0]
    f = pose_features(rot)
    assert f.shape == (2, 18)
    assert torch.equal(f[0], torch.zeros(18, dtype=D))
    # joint 2 is the second non-root joint -> entries 9..17, (R - I) row-major
    torch.testing.assert_close(f[1, 9:], torch.tensor([-1.0, -1, 0, 1, -1, 0, 0, 0, 0], dtype=D), atol=1e-15, rtol=0)
    assert torch.equal(f[1, :9], torch.zeros(9, dtype=D))


# ---------------------------------------------------------------- forward kinematics


def test_rigid_transform_chain_hand_computed():
    # chain 0 -> 1 -> 2 along +x, 90 deg about z at joint 1
    joints = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]]], dtype=D)
    rot = torch.eye(3, dtype=D).repeat(1, 3, 1, 1)
    rot[0, 1] = batch_rodrigues(torch.tensor([[0.0, 0.0, math.pi / 2]], dtype=D))[0]
    posed, rel = batch_rigid_transform(rot, joints, [-1, 0, 1])
    torch.testing.assert_close(posed[0], torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [1.0, 1.0, 0]], dtype=D))
    # LBS-ready: A_j maps rest joint j to posed joint j, and a rest point near joint 2 rotates about joint 1
    hom = torch.cat([joints, torch.ones(1, 3, 1, dtype=D)], -1)
    torch.testing.assert_close((rel[0] @ hom[0, :, :, None])[:, :3, 0], posed[0])
    p = torch.tensor([2.5, 0.0, 0.0, 1.0], dtype=D)
    torch.testing.assert_close(rel[0, 2] @ p, torch.tensor([1.0, 1.5, 0.0, 1.0], dtype=D))


def _naive_chain(rot, joints, parents):
    out = []
    for j, p in enumerate(parents):
        t = torch.eye(4, dtype=rot.dtype)
        t[:3, :3] = rot[j]
        t[:3, 3] = joints[j] - (joints[p] if p >= 0 else 0)
        out.append(t if p < 0 else out[p] @ t)
    return torch.stack(out)


def test_rigid_transform_levels_equal_sequential_chain():
    torch.manual_seed(0)
    parents = tuple(int(p) for p in sm.MANO_PARENTS)
    rot = batch_rodrigues(torch.randn(3 * 16, 3, dtype=D)).reshape(3, 16, 3, 3)
    joints = torch.randn(3, 16, 3, dtype=D)
    posed, _ = batch_rigid_transform(rot, joints, torch.tensor(parents))
    for b in range(3):
        torch.testing.assert_close(posed[b], _naive_chain(rot[b], joints[b], parents)[:, :3, 3])


def test_rigid_transform_rejects_unsorted_tree():
    rot = torch.eye(3).repeat(1, 3, 1, 1)
    with pytest.raises(ValueError, match="topologically sorted"):
        batch_rigid_transform(rot, torch.zeros(1, 3, 3), [-1, 2, 0])


# ---------------------------------------------------------------- full LBS


def test_zero_pose_returns_shaped_template():
    m, t = _model_tensors()
    betas = torch.randn(2, 10, dtype=D) * 0.5
    verts, joints, rel = _run_lbs(t, betas, torch.zeros(2, 48, dtype=D))
    shaped = t["v_template"] + torch.einsum("bk,vck->bvc", betas, t["shapedirs"])
    torch.testing.assert_close(verts, shaped, atol=1e-15, rtol=0)
    torch.testing.assert_close(joints, torch.einsum("jv,bvc->bjc", t["J_regressor"], shaped))
    assert torch.equal(rel[:, :, :3, :3], torch.eye(3, dtype=D).expand(2, 16, 3, 3))


def test_90deg_joint_rotation_moves_children_as_hand_computed():
    m, t = _model_tensors(posedirs_zero=True)
    pose = torch.zeros(1, 48, dtype=D)
    pose[0, 3 * 2 + 2] = math.pi / 2  # index_2 (MANO joint 2), 90 deg about z
    verts, joints, _ = _run_lbs(t, torch.zeros(1, 10, dtype=D), pose)
    j = torch.tensor(m["_joints"], dtype=D)
    # index points along +x: index_3 = index_2 + (0.025, 0, 0) -> index_2 + (0, 0.025, 0)
    torch.testing.assert_close(joints[0, 3], j[2] + torch.tensor([0.0, 0.025, 0.0], dtype=D))
    torch.testing.assert_close(joints[0, :3], j[:3])
    torch.testing.assert_close(joints[0, 4:], j[4:])
    # a vertex fully skinned to index_3 rotates about index_2: (x, y, z) - J2 -> (-y, x, z)
    w = m["weights"]
    ids = np.flatnonzero(w[:, 3] == 1.0)
    rel = t["v_template"][ids] - j[2]
    want = j[2] + torch.stack([-rel[:, 1], rel[:, 0], rel[:, 2]], dim=1)
    torch.testing.assert_close(verts[0, ids], want)
    # vertices of other fingers do not move
    others = np.flatnonzero(w[:, [1, 2, 3]].sum(1) == 0)
    torch.testing.assert_close(verts[0, others], t["v_template"][others])


def test_pose_correctives_are_added_before_skinning():
    m, t = _model_tensors()
    pose = torch.zeros(1, 48, dtype=D)
    pose[0, 5] = 0.3  # joint 1, about z
    verts, _, rel = _run_lbs(t, torch.zeros(1, 10, dtype=D), pose)
    rot = batch_rodrigues(pose.reshape(-1, 3)).reshape(1, 16, 3, 3)
    v_posed = t["v_template"] + torch.einsum("p,vcp->vc", pose_features(rot)[0], t["posedirs"])
    torch.testing.assert_close(verts, skin_vertices(v_posed[None], t["weights"], rel))


def test_lbs_float32_matches_float64():
    _, t64 = _model_tensors()
    _, t32 = _model_tensors(dtype=torch.float32)
    torch.manual_seed(0)
    betas, pose = torch.randn(4, 10, dtype=D), torch.randn(4, 48, dtype=D) * 0.5
    v64 = _run_lbs(t64, betas, pose)[0]
    v32 = _run_lbs(t32, betas.float(), pose.float())[0]
    assert v32.dtype == torch.float32
    torch.testing.assert_close(v32.double(), v64, atol=2e-6, rtol=0)


def test_lbs_gradcheck():
    _, t = _model_tensors()
    torch.manual_seed(0)
    betas = (torch.randn(1, 10, dtype=D) * 0.3).requires_grad_()
    pose = torch.randn(1, 48, dtype=D) * 0.4
    pose[0, 6:9] = 0.0  # one joint exactly at zero rotation
    pose.requires_grad_()

    def f(b, p):
        v, j, _ = _run_lbs(t, b, p)
        return v[:, ::16], j

    assert torch.autograd.gradcheck(f, (betas, pose), eps=1e-6, atol=1e-6, fast_mode=True)


def test_lbs_rejects_wrong_pose_width():
    _, t = _model_tensors()
    with pytest.raises(ValueError, match="48"):
        _run_lbs(t, torch.zeros(1, 10, dtype=D), torch.zeros(1, 45, dtype=D))


def test_lbs_gradcheck_full_on_tiny_model():
    # 3-joint chain, 6 vertices: the full (slow-mode) Jacobian check w.r.t. every input that carries gradients
    torch.manual_seed(2)
    v, j, k = 6, 3, 2
    v_template = torch.randn(v, 3, dtype=D).requires_grad_()
    shapedirs = (torch.randn(v, 3, k, dtype=D) * 0.1).requires_grad_()
    posedirs = (torch.randn(v, 3, 9 * (j - 1), dtype=D) * 0.1).requires_grad_()
    jreg = torch.softmax(torch.randn(j, v, dtype=D), dim=1)
    w = torch.softmax(torch.randn(v, j, dtype=D), dim=1)
    betas = torch.randn(2, k, dtype=D, requires_grad=True)
    pose = torch.randn(2, 3 * j, dtype=D) * 0.7
    pose[1, :3] = 0.0
    pose.requires_grad_()

    def f(b, p, t, s, pd):
        verts, joints, rel = lbs(b, p, t, s, pd, jreg, [-1, 0, 1], w)
        return verts, joints, rel

    assert torch.autograd.gradcheck(f, (betas, pose, v_template, shapedirs, posedirs), eps=1e-6, atol=1e-6)
