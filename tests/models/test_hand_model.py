"""Tests for the HandModel layer (hands.models.hand_model) and the keypoint converters."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from hands.errors import ModelFileError
from hands.models import HandModel, HandOutput, load_hand_model
from hands.models.keypoints import (
    BONES,
    KEYPOINT_NAMES,
    from_interhand,
    from_mano16_with_tips,
    to_interhand,
    to_mano16,
)
from hands.models.mano_io import BUILTIN_ASSET
from hands.models.rotations import axis_angle_to_matrix

sys.path.insert(0, str(Path(__file__).parent))
import synthetic_mano as sm  # noqa: E402

D = torch.float64
M = torch.tensor([-1.0, 1.0, 1.0], dtype=D)
AA = torch.tensor([1.0, -1.0, -1.0], dtype=D)  # axis-angle under mirroring: r -> (r_x, -r_y, -r_z)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("hands")
    m = sm.build_model()
    flat = dict(m, posedirs=np.zeros_like(m["posedirs"]))
    # spheres: one on each joint plus one 1 cm off the index_3 joint
    centers = np.concatenate([m["_joints"], m["_joints"][3:4] + [0.0, 0.01, 0.0]])
    spheres = {
        "sphere_centers": centers,
        "sphere_radii": np.full(17, 0.008),
        "sphere_joints": np.concatenate([np.arange(16), [3]]),
    }
    return {
        "model": m,
        "npz": sm.write_npz(m, d / "hand.npz"),
        "flat": sm.write_npz(flat, d / "flat.npz", **spheres),
    }


def test_defaults_return_template_and_keypoint_order(files):
    model = load_hand_model(files["npz"], dtype=D)
    out = model()
    assert isinstance(out, HandOutput)
    assert out.vertices.shape == (1, 257, 3) and out.joints.shape == (1, 16, 3)
    assert out.keypoints.shape == (1, 21, 3) and out.transforms.shape == (1, 16, 4, 4)
    torch.testing.assert_close(out.vertices[0], model.v_template)
    torch.testing.assert_close(out.joints[0], torch.tensor(files["model"]["_joints"], dtype=D))
    kp = out.keypoints[0]
    j = out.joints[0]
    torch.testing.assert_close(kp[0], j[0])
    torch.testing.assert_close(kp[1:4], j[13:16])  # thumb base..distal joint
    torch.testing.assert_close(kp[5:8], j[1:4])  # index
    torch.testing.assert_close(kp[9:12], j[4:7])  # middle
    torch.testing.assert_close(kp[13:16], j[10:13])  # ring
    torch.testing.assert_close(kp[17:20], j[7:10])  # pinky
    torch.testing.assert_close(kp[[4, 8, 12, 16, 20]], out.vertices[0, model.fingertip_ids])
    torch.testing.assert_close(kp[8], torch.tensor([0.193, 0.0, 0.025], dtype=D))  # index tip
    assert model.faces.dtype == torch.long and model.faces.shape == (490, 3)


def test_betas_shape_the_template(files):
    model = load_hand_model(files["npz"], dtype=D)
    betas = torch.randn(3, 10, dtype=D)
    out = model(betas=betas)
    want = model.v_template + torch.einsum("bk,vck->bvc", betas, model.shapedirs)
    torch.testing.assert_close(out.vertices, want)
    out5 = model(betas=betas[:, :5])  # fewer coefficients are allowed
    torch.testing.assert_close(
        out5.vertices, model.v_template + torch.einsum("bk,vck->bvc", betas[:, :5], model.shapedirs[..., :5])
    )


def test_global_orient_and_transl_rotate_about_the_wrist(files):
    model = load_hand_model(files["npz"], dtype=D)
    go = torch.tensor([[0.0, 0.0, math.pi / 2]], dtype=D)
    t = torch.tensor([[0.1, -0.2, 0.5]], dtype=D)
    out = model(global_orient=go, transl=t)
    r = axis_angle_to_matrix(go)[0]
    j0 = out.rest_joints[0, 0]
    want = (model.v_template - j0) @ r.T + j0 + t
    torch.testing.assert_close(out.vertices[0], want)
    # transforms are LBS-ready and include the translation
    hom = torch.cat([model.v_template, torch.ones(257, 1, dtype=D)], 1)
    torch.testing.assert_close((out.transforms[0, 0] @ hom.T).T[:, :3], want)


def test_90deg_rotation_of_index_2_moves_index_3_and_tip(files):
    model = load_hand_model(files["flat"], dtype=D)
    pose = torch.zeros(1, 45, dtype=D)
    pose[0, 3 * 1 + 2] = math.pi / 2  # articulation joint 2 = index_2 (pose excludes the root)
    kp = model(pose=pose).keypoints[0]
    kp0 = model().keypoints[0]
    # index_3 was 0.025 beyond index_2 along +x, the tip 0.025 + 0.038; both swing to +y (Rz 90)
    torch.testing.assert_close(kp[7], kp0[6] + torch.tensor([0.0, 0.025, 0.0], dtype=D))
    torch.testing.assert_close(kp[8], kp0[6] + torch.tensor([0.0, 0.063, 0.0], dtype=D))
    keep = [i for i in range(21) if i not in (7, 8)]
    torch.testing.assert_close(kp[keep], kp0[keep])


def test_left_is_mirror_of_right(files):
    right = load_hand_model(files["npz"], "right", dtype=D)
    left = load_hand_model(files["npz"], "left", dtype=D)
    torch.manual_seed(0)
    betas, pose = torch.randn(2, 10, dtype=D), torch.randn(2, 45, dtype=D) * 0.5
    go, t = torch.randn(2, 3, dtype=D), torch.randn(2, 3, dtype=D) * 0.1
    out_l = left(betas=betas, pose=pose, global_orient=go, transl=t)
    out_r = right(betas=betas, pose=pose * AA.repeat(15), global_orient=go * AA, transl=t * M)
    torch.testing.assert_close(out_l.vertices, out_r.vertices * M)
    torch.testing.assert_close(out_l.keypoints, out_r.keypoints * M)
    torch.testing.assert_close(left.faces, right.faces[:, [0, 2, 1]])


def test_pca_pose_space_adds_hands_mean(files):
    aa = load_hand_model(files["npz"], dtype=D)
    pca = load_hand_model(files["npz"], dtype=D, pose_space="pca")
    c = torch.randn(2, 6, dtype=D)
    full = pca.hands_mean + c @ pca.hands_components[:6]
    torch.testing.assert_close(pca(pose=c).vertices, aa(pose=full).vertices)
    mean_pose = pca.hands_mean.expand(1, 45)
    torch.testing.assert_close(pca().vertices, aa(pose=mean_pose).vertices)
    assert not torch.allclose(pca().vertices, aa().vertices)  # axis-angle space does not add the mean
    with pytest.raises(ValueError, match="pca pose"):
        pca(pose=torch.zeros(1, 46, dtype=D))


def test_float32_agrees_with_float64(files):
    m64 = load_hand_model(files["npz"], dtype=D)
    m32 = load_hand_model(files["npz"])
    torch.manual_seed(1)
    args = {"betas": torch.randn(4, 10), "pose": torch.randn(4, 45) * 0.5, "global_orient": torch.randn(4, 3)}
    o32 = m32(**args)
    o64 = m64(**{k: v.double() for k, v in args.items()})
    assert o32.vertices.dtype == torch.float32
    torch.testing.assert_close(o32.keypoints.double(), o64.keypoints, atol=2e-6, rtol=0)


def test_gradcheck_keypoints(files):
    model = load_hand_model(files["npz"], dtype=D)
    betas = (torch.randn(1, 10, dtype=D) * 0.3).requires_grad_()
    pose = (torch.randn(1, 45, dtype=D) * 0.3).requires_grad_()
    go = torch.zeros(1, 3, dtype=D, requires_grad=True)  # gradient at the identity rotation
    assert torch.autograd.gradcheck(
        lambda b, p, g: model(b, p, g).keypoints, (betas, pose, go), eps=1e-6, atol=1e-6, fast_mode=True
    )


def test_sphere_centers(files):
    model = load_hand_model(files["flat"], dtype=D)
    rest = model()
    torch.testing.assert_close(model.sphere_centers(rest)[0], model.sphere_centers_rest)
    betas = torch.randn(1, 10, dtype=D)
    out = model(betas=betas)
    torch.testing.assert_close(model.sphere_centers(out)[0, :16], out.rest_joints[0])  # centred on the joints
    pose = torch.zeros(1, 45, dtype=D)
    pose[0, 3 * 1 + 2] = math.pi / 2  # index_2
    out = model(pose=pose)
    s = model.sphere_centers(out)[0]
    torch.testing.assert_close(s[:16], out.joints[0])
    # 1 cm above index_3 (+y) swings with index_2's Rz(90): +y -> -x
    torch.testing.assert_close(s[16], out.joints[0, 3] + torch.tensor([-0.01, 0.0, 0.0], dtype=D))
    plain = load_hand_model(files["npz"], dtype=D)
    with pytest.raises(ModelFileError, match="no sphere_centers"):
        plain.sphere_centers(plain())


def test_wrong_input_shapes_raise_value_error(files):
    model = load_hand_model(files["npz"])
    with pytest.raises(ValueError, match="pose"):
        model(pose=torch.zeros(2, 48))
    with pytest.raises(ValueError, match="batch"):
        model(betas=torch.zeros(2, 10), pose=torch.zeros(3, 45))
    with pytest.raises(ValueError, match="betas"):
        model(betas=torch.zeros(1, 11))
    with pytest.raises(ValueError, match="pose_space"):
        HandModel(model.data, pose_space="euler")


def test_keypoint_converters_round_trip(files):
    out = load_hand_model(files["npz"], dtype=D)(pose=torch.randn(2, 45, dtype=D) * 0.3)
    torch.testing.assert_close(to_mano16(out.keypoints), out.joints)
    tips = out.keypoints[:, [4, 8, 12, 16, 20]]
    torch.testing.assert_close(from_mano16_with_tips(out.joints, tips), out.keypoints)
    ih = to_interhand(out.keypoints)
    torch.testing.assert_close(ih[:, 0], out.keypoints[:, 4])  # thumb tip first
    torch.testing.assert_close(ih[:, 3], out.keypoints[:, 1])  # thumb base
    torch.testing.assert_close(ih[:, 20], out.keypoints[:, 0])  # wrist last
    torch.testing.assert_close(from_interhand(ih), out.keypoints)
    np_kp = out.keypoints.detach().numpy()
    np.testing.assert_array_equal(from_mano16_with_tips(to_mano16(np_kp), np_kp[:, [4, 8, 12, 16, 20]]), np_kp)
    assert len(BONES) == 20 and len(KEYPOINT_NAMES) == 21
    assert sorted(c for _, c in BONES) == list(range(1, 21))
    assert all(p < c for p, c in BONES)


@pytest.mark.skipif(not BUILTIN_ASSET.is_file(), reason="built-in asset not generated yet")
def test_builtin_model_forward():
    model = load_hand_model("builtin")
    out = model(betas=torch.zeros(2, 10), pose=torch.zeros(2, 45))
    assert out.vertices.shape == (2, model.n_vertices, 3) and out.keypoints.shape == (2, 21, 3)
    assert torch.isfinite(out.vertices).all()
    spheres = model.sphere_centers(out)
    assert spheres.shape == (2, model.sphere_radii.shape[0], 3)
