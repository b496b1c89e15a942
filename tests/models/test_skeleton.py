"""Tests of the chapter-4 skeleton: DOF table, limits, forward kinematics, bone-length PCA, MANO mapping."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from hands.errors import ModelFileError
from hands.models import load_hand_model
from hands.models.keypoints import BONES, bone_lengths
from hands.models.rotations import euler_to_matrix
from hands.models.skeleton import (
    DOF_NAMES,
    JOINT_LIMITS_DEG,
    BoneLengthPCA,
    Skeleton,
    joint_limit_energy,
)

sys.path.insert(0, str(Path(__file__).parent))
import synthetic_mano as sm  # noqa: E402

D = torch.float64


def toy_rest_keypoints() -> np.ndarray:
    """Hard-coded planar right hand: fingers along -x, palmar side -y, thumb side +z (metres).

    All finger bones lie in the plane y = 0, so the palm normal is exactly -y and hand-computed poses are easy.
    """
    kp = np.zeros((21, 3))
    bases = {0: (-0.02, 0.02), 1: (-0.09, 0.02), 2: (-0.095, 0.0), 3: (-0.09, -0.02), 4: (-0.08, -0.03)}
    lengths = {0: (0.04, 0.03, 0.025), 1: (0.04, 0.025, 0.02), 2: (0.045, 0.028, 0.02), 3: (0.042, 0.026, 0.02),
               4: (0.032, 0.02, 0.018)}  # fmt: skip
    for f in range(5):
        x, z = bases[f]
        kp[1 + 4 * f] = (x, 0.0, z)
        direction = np.array([-1.0, 0.0, 1.0]) / math.sqrt(2) if f == 0 else np.array([-1.0, 0.0, 0.0])
        for level in range(3):
            kp[2 + 4 * f + level] = kp[1 + 4 * f + level] + lengths[f][level] * direction
    return kp


@pytest.fixture(scope="module")
def model():
    return load_hand_model("builtin", dtype=D)


@pytest.fixture(scope="module")
def skel(model):
    return Skeleton.from_hand_model(model)


@pytest.fixture(scope="module")
def toy():
    return Skeleton(toy_rest_keypoints(), dtype=D)


def theta_with(**angles: float) -> torch.Tensor:
    theta = torch.zeros(1, 26, dtype=D)
    for name, value in angles.items():
        theta[0, DOF_NAMES.index(name)] = value
    return theta


# ---------------------------------------------------------------------------------------------- table
def test_dof_table_counts_and_limits():
    assert len(DOF_NAMES) == 26 and len(set(DOF_NAMES)) == 26
    art = DOF_NAMES[6:]
    assert len(art) == 20  # 4 fingers x 4 + thumb 4
    assert sum(n.startswith("thumb") for n in art) == 4
    assert set(JOINT_LIMITS_DEG) == set(art)
    for name, (lo, hi, source) in JOINT_LIMITS_DEG.items():
        assert lo < hi and source, name
    # 15 articulating joints (fig. 4.3): one abduction per finger, three flexions per finger
    assert sum(n.endswith("_abd") for n in art) == 5 and sum(n.endswith("_flex") for n in art) == 15


def test_limits_are_radians(toy):
    i = DOF_NAMES.index("index_pip_flex")
    assert toy.upper[i].item() == pytest.approx(math.radians(110.0))
    assert toy.lower[i].item() == 0.0
    assert torch.isinf(toy.lower[:6]).all() and torch.isinf(toy.upper[:6]).all()


def test_joint_limit_energy_hand_computed(toy):
    i, j = DOF_NAMES.index("index_mcp_abd"), DOF_NAMES.index("thumb_mcp_flex")
    theta = torch.zeros(2, 26, dtype=D)
    theta[0, i] = math.radians(15.0) + 0.1  # 0.1 above the upper limit
    theta[0, j] = -0.2  # 0.2 below the lower limit 0
    theta[0, :6] = 100.0  # global DOF are unlimited
    theta[1, 6:] = toy.sample_articulation(1, torch.Generator().manual_seed(3))[0, 6:]
    e = toy.limit_energy(theta)
    assert e[0].item() == pytest.approx(0.1**2 + 0.2**2, rel=1e-9)
    assert e[1].item() == 0.0
    theta.requires_grad_(True)
    toy.limit_energy(theta).sum().backward()
    assert theta.grad[0, i].item() == pytest.approx(0.2) and theta.grad[0, j].item() == pytest.approx(-0.4)
    with pytest.raises(ValueError):
        joint_limit_energy(theta[:, :5], toy.lower, toy.upper)


def test_sample_articulation_inside_limits(skel):
    theta = skel.sample_articulation(500, torch.Generator().manual_seed(0))
    assert (theta[:, :6] == 0).all()
    assert (theta[:, 6:] >= skel.lower[6:]).all() and (theta[:, 6:] <= skel.upper[6:]).all()
    assert skel.limit_energy(theta).max().item() == 0.0


# ---------------------------------------------------------------------------------------------- FK
def test_rest_pose_reproduces_model_keypoints(model, skel):
    theta = torch.zeros(1, 26, dtype=D)
    theta[0, 3:6] = skel.rest_keypoints[0]
    kp = skel(theta).keypoints[0]
    rest = model().keypoints[0]
    assert torch.allclose(kp, rest, atol=1e-12)


def test_toy_pip_flexion_hand_computed(toy):
    kp0 = torch.as_tensor(toy_rest_keypoints())
    out = toy(theta_with(index_pip_flex=math.pi / 2))
    kp = out.keypoints[0]
    # wrist..PIP unchanged; DIP and tip swing towards the palm (-y) about the PIP
    assert torch.allclose(kp[:7], kp0[:7], atol=1e-12)
    assert torch.allclose(kp[7], torch.tensor([-0.13, -0.025, 0.02], dtype=D), atol=1e-12)
    assert torch.allclose(kp[8], torch.tensor([-0.13, -0.045, 0.02], dtype=D), atol=1e-12)


def test_toy_mcp_two_dof_hand_computed(toy):
    # abduction by +90 deg turns the whole index towards the thumb side (+z) in the palm plane
    kp = toy(theta_with(index_mcp_abd=math.pi / 2)).keypoints[0]
    assert torch.allclose(kp[8], torch.tensor([-0.09, 0.0, 0.02 + 0.085], dtype=D), atol=1e-12)
    # flexion first, then abduction about the palm normal: a 90-deg flexed finger points along the normal,
    # which abduction does not move (abduction is the outer rotation)
    kp = toy(theta_with(index_mcp_flex=math.pi / 2, index_mcp_abd=0.3)).keypoints[0]
    assert torch.allclose(kp[8], torch.tensor([-0.09, -0.085, 0.02], dtype=D), atol=1e-12)


def test_global_rotation_and_translation_are_rigid(toy):
    g = torch.Generator().manual_seed(1)
    theta = toy.sample_articulation(4, g)
    local = toy(theta).keypoints
    theta[:, :3] = torch.rand(4, 3, generator=g, dtype=D) * 4 - 2
    theta[:, 3:6] = torch.rand(4, 3, generator=g, dtype=D)
    posed = toy(theta).keypoints
    r = euler_to_matrix(theta[:, :3], "XYZ")
    expected = (local - local[:, :1]) @ r.transpose(1, 2) + theta[:, None, 3:6]
    assert torch.allclose(posed, expected, atol=1e-12)


def test_bone_lengths_and_frames(skel):
    g = torch.Generator().manual_seed(2)
    theta = skel.sample_articulation(6, g)
    theta[:, :3] = torch.randn(6, 3, generator=g, dtype=D)
    lengths = skel.rest_lengths * (0.8 + 0.4 * torch.rand(6, 20, generator=g, dtype=D))
    out = skel(theta, lengths)
    assert torch.allclose(bone_lengths(out.keypoints), lengths, atol=1e-12)
    rot = out.joint_frames[:, :, :3, :3]
    eye = torch.eye(3, dtype=D).expand_as(rot)
    assert torch.allclose(rot.transpose(-1, -2) @ rot, eye, atol=1e-12)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(6, 21, dtype=D), atol=1e-12)
    assert torch.allclose(out.joint_frames[:, :, :3, 3], out.keypoints)
    # the first column of a joint frame is the direction of the bone leaving it
    parents = [p for p, _ in BONES[1::4]]  # the finger base joints carry the proximal bones
    children = [c for _, c in BONES[1::4]]
    bone = out.keypoints[:, children] - out.keypoints[:, parents]
    bone = bone / bone.norm(dim=-1, keepdim=True)
    assert torch.allclose(rot[:, parents, :, 0], bone, atol=1e-12)


def test_flexion_curls_towards_palm_and_abduction_towards_thumb(skel):
    frame = skel.rest_frames[0]
    along, radial = frame[:, 0], frame[:, 1]
    rest = skel(torch.zeros(1, 26, dtype=D)).keypoints[0]
    palmar = -torch.linalg.cross(along, radial)  # rest_frames[0][:, 2] is dorsal for a right hand
    for f, name in enumerate(["index", "middle", "ring", "pinky"], start=1):
        tip = 4 + 4 * f
        flexed = skel(theta_with(**{f"{name}_pip_flex": 1.0})).keypoints[0]
        assert torch.dot(flexed[tip] - rest[tip], palmar) > 0.01
        abducted = skel(theta_with(**{f"{name}_mcp_abd": 0.2})).keypoints[0]
        assert torch.dot(abducted[tip] - rest[tip], radial) > 0.005
    # thumb: flexion moves the tip across the palm (away from the radial side) and palmar; CMC abduction is
    # palmar abduction (away from the palm plane)
    thumb = skel(theta_with(thumb_ip_flex=1.0)).keypoints[0]
    assert torch.dot(thumb[4] - rest[4], -radial) > 0.005 and torch.dot(thumb[4] - rest[4], palmar) > 0.005
    thumb = skel(theta_with(thumb_cmc_abd=0.5)).keypoints[0]
    assert torch.dot(thumb[4] - rest[4], palmar) > 0.01


def test_fk_gradcheck(toy):
    g = torch.Generator().manual_seed(4)
    theta = toy.sample_articulation(1, g)
    theta[:, :3] = torch.randn(1, 3, generator=g, dtype=D)
    theta.requires_grad_(True)
    lengths = toy.rest_lengths.expand(1, 20).clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t, b: toy(t, b).keypoints, (theta, lengths))
    assert torch.autograd.gradcheck(lambda t: toy(t).joint_frames[:, :, :3], (theta,))


def test_fk_rejects_bad_shapes(toy):
    with pytest.raises(ValueError, match="26"):
        toy(torch.zeros(2, 25, dtype=D))
    with pytest.raises(ValueError, match="bone_lengths"):
        toy(torch.zeros(2, 26, dtype=D), torch.ones(2, 19, dtype=D))
    with pytest.raises(ValueError):
        Skeleton(np.zeros((20, 3)))


# ---------------------------------------------------------------------------------------------- PCA
def test_pca_hand_computed():
    # 4 samples: +-2 e1 and +-1 e2 in 3D -> C = diag(8, 2, 0) / 3 (eq. 3.1, n - 1 = 3)
    x = torch.tensor([[2.0, 0, 0], [-2, 0, 0], [0, 1, 0], [0, -1, 0]], dtype=D) + torch.tensor([1.0, 2, 3], dtype=D)
    pca = BoneLengthPCA.fit(x, n_components=2)
    assert torch.allclose(pca.mean, torch.tensor([1.0, 2, 3], dtype=D))
    assert torch.allclose(pca.eigenvalues, torch.tensor([8 / 3, 2 / 3, 0.0], dtype=D), atol=1e-12)
    assert torch.allclose(pca.components[:, :2].abs(), torch.eye(3, dtype=D)[:, :2], atol=1e-12)
    # eq. 3.2: alpha = (1, 0) moves by sqrt(8/3) along e1
    v = pca.lengths(torch.tensor([[1.0, 0.0]], dtype=D))
    assert torch.allclose(v[0], torch.tensor([1 + math.sqrt(8 / 3), 2, 3], dtype=D), atol=1e-12)
    c = math.sqrt(1.5)  # 2 / sqrt(8/3) = 1 / sqrt(2/3)
    expected = torch.tensor([[c, 0], [c, 0], [0, c], [0, c]], dtype=D)
    assert torch.allclose(pca.coefficients(x).abs(), expected, atol=1e-12)


def test_bone_pca_of_model(model, skel):
    pca = skel.bone_pca
    assert pca.n_components == 20 and pca.basis.shape == (20, 20)
    ev = pca.eigenvalues
    assert (ev[:-1] >= ev[1:]).all() and (ev >= 0).all()
    assert torch.allclose(pca.components.T @ pca.components, torch.eye(20, dtype=D), atol=1e-10)
    # the mean is close to the rest lengths (betas = 0), which lies at the centre of the shape space
    assert torch.allclose(pca.mean, skel.rest_lengths, atol=1e-3)
    assert torch.allclose(pca.lengths(torch.zeros(1, 20, dtype=D))[0], pca.mean)
    # deterministic: rebuilt with the same seed gives the same PCA
    again = Skeleton.from_hand_model(model, n_samples=10_000, seed=0)
    assert torch.equal(again.bone_pca.components, pca.components)
    # fresh shape samples have ~unit variance coefficients (E_bone = |alpha|^2 is the N(0, I) prior)
    betas = torch.randn(1000, model.n_betas, generator=torch.Generator().manual_seed(99), dtype=D)
    with torch.no_grad():
        alpha = pca.coefficients(bone_lengths(model(betas=betas).keypoints))
    std = alpha[:, :6].std(0)
    assert ((std > 0.9) & (std < 1.1)).all(), std


def test_skeleton_save_load_roundtrip(skel, tmp_path):
    path = tmp_path / "skel.npz"
    skel.save(path)
    back = Skeleton.load(path, dtype=D)
    assert back.side == skel.side and back.model_id == skel.model_id
    for name in ("rest_keypoints", "flex_axes", "abd_axes", "lower", "upper"):
        assert torch.equal(getattr(back, name), getattr(skel, name)), name
    assert torch.equal(back.bone_pca.components, skel.bone_pca.components)
    theta = skel.sample_articulation(3, torch.Generator().manual_seed(5))
    assert torch.allclose(back(theta).keypoints, skel(theta).keypoints)


def test_skeleton_load_errors(tmp_path):
    with pytest.raises(ModelFileError, match="not found"):
        Skeleton.load(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(ModelFileError, match="bad.npz"):
        Skeleton.load(bad)
    short = tmp_path / "short.npz"
    np.savez(short, rest_keypoints=np.zeros((20, 3)))
    with pytest.raises(ModelFileError, match="rest_keypoints"):
        Skeleton.load(short)


# ---------------------------------------------------------------------------------------------- MANO
def _random_poses(skel: Skeleton, n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    theta = skel.sample_articulation(n, g)
    theta[:, :3] = (torch.rand(n, 3, generator=g, dtype=D) * 2 - 1) * math.pi
    theta[:, 3:6] = torch.rand(n, 3, generator=g, dtype=D) * 0.2 + torch.tensor([0.0, 0.0, 0.4], dtype=D)
    return theta


def test_mano_pose_matches_mesh_keypoints(model, skel):
    theta = _random_poses(skel, 32, seed=7)
    mp = skel.to_mano_pose(theta)
    assert mp.pose.shape == (32, 45) and mp.global_orient.shape == (32, 3) and mp.transl.shape == (32, 3)
    with torch.no_grad():
        mesh_kp = model(pose=mp.pose, global_orient=mp.global_orient, transl=mp.transl).keypoints
    err = (mesh_kp - skel(theta).keypoints).norm(dim=-1)
    tips = [4, 8, 12, 16, 20]
    joints = [k for k in range(21) if k not in tips]
    assert err[:, joints].max().item() < 1e-9  # the joints are exact
    assert err[:, tips].max().item() < 3e-3  # tips are mesh vertices: within a few mm


def test_mano_pose_zero_is_rest(skel):
    mp = skel.to_mano_pose(torch.zeros(2, 26, dtype=D))
    assert torch.equal(mp.pose, torch.zeros(2, 45, dtype=D))
    assert torch.equal(mp.global_orient, torch.zeros(2, 3, dtype=D))
    assert torch.allclose(mp.transl, -skel.rest_keypoints[0].expand(2, 3))


@pytest.mark.parametrize("which", ["left", "synthetic"])
def test_mano_pose_other_models(which, tmp_path):
    """Axes are derived generically: the mirrored left builtin and a synthetic MANO-format file work too."""
    if which == "left":
        other = load_hand_model("builtin", side="left", dtype=D)
    else:
        m = sm.build_model()
        other = load_hand_model(sm.write_npz(dict(m, posedirs=np.zeros_like(m["posedirs"])), tmp_path / "s.npz"),
                                dtype=D)  # fmt: skip
    sk = Skeleton.from_hand_model(other, n_samples=500)
    assert sk.side == ("left" if which == "left" else "right")
    theta = _random_poses(sk, 16, seed=8)
    mp = sk.to_mano_pose(theta)
    with torch.no_grad():
        out = other(pose=mp.pose, global_orient=mp.global_orient, transl=mp.transl)
    err = (out.keypoints - sk(theta).keypoints).norm(dim=-1)
    assert err.max().item() < 3e-3
    assert err[:, [0, 1, 2, 3, 5, 6, 7]].max().item() < 1e-9


def test_left_skeleton_mirrors_right(skel):
    left = Skeleton.from_hand_model(load_hand_model("builtin", side="left", dtype=D), n_samples=200)
    theta = skel.sample_articulation(4, torch.Generator().manual_seed(9))
    mirror = torch.tensor([-1.0, 1.0, 1.0], dtype=D)
    assert torch.allclose(left(theta).keypoints, skel(theta).keypoints * mirror, atol=1e-9)


def test_joint_rotations_are_the_one_rodrigues_of_rotations():
    # the skeleton's fixed-axis joint rotations are hands.models.rotations.axis_angle_to_matrix (bit for bit),
    # not a second Rodrigues formula
    from hands.models.rotations import axis_angle_to_matrix
    from hands.models.skeleton import _axis_rotation

    torch.manual_seed(0)
    axes = torch.nn.functional.normalize(torch.randn(15, 3, dtype=torch.float64), dim=1)
    angles = torch.cat([torch.zeros(1, 15), 1e-3 * torch.randn(1, 15), torch.randn(2, 15)]).double()
    assert torch.equal(_axis_rotation(axes, angles), axis_angle_to_matrix(axes * angles[..., None]))
