"""Two-hand model: shapes/units, left = mirror of right, collision spheres inside the hand, penetration check."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hands.models.builtin.pose import sample_poses
from hands.models.camera import PinholeCamera, project
from hands.models.keypoints import TIP_KP21
from hands.models.two_hands import (
    SIDES,
    TwoHandModel,
    mirror_points,
    mirror_to_left,
    pairwise_penetration,
    self_penetration,
    sphere_penetration,
)

F64 = torch.float64


@pytest.fixture(scope="module")
def model() -> TwoHandModel:
    return TwoHandModel(dtype=F64)


def _right_params(b: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    pose = torch.as_tensor(sample_poses(b, seed=seed + 1))
    orient = 0.8 * torch.randn(b, 3, generator=g, dtype=F64)
    transl = torch.randn(b, 3, generator=g, dtype=F64) * 0.05 + torch.tensor([-0.1, 0.0, 0.5], dtype=F64)
    betas = torch.randn(b, 10, generator=g, dtype=F64)
    return betas, pose, orient, transl


def test_shapes_dtypes_and_metres(model):
    assert SIDES == ("left", "right")
    out = model(betas=torch.zeros(3, 2, 10), pose=torch.zeros(3, 2, 45))
    v = model.right.n_vertices
    assert out.vertices.shape == (3, 2, v, 3) and out.keypoints.shape == (3, 2, 21, 3)
    assert out.joints.shape == (3, 2, 16, 3) and out.vertices.dtype == F64
    # wrist -> middle fingertip of an adult hand: 15-22 cm, in metres
    length = (out.keypoints[:, :, TIP_KP21[2]] - out.keypoints[:, :, 0]).norm(dim=-1)
    assert torch.all((length > 0.15) & (length < 0.22)), length
    f32 = TwoHandModel(dtype=torch.float32)(transl=torch.zeros(1, 2, 3))
    assert f32.vertices.dtype == torch.float32
    c, r = model.collision_spheres(out)
    s = model.spheres[0].n_spheres
    assert c.shape == (3, 2, s, 3) and r.shape == (3, 2, s) and s > 42  # denser than the 42 built-in spheres


def test_bad_shapes_are_one_clear_error(model):
    with pytest.raises(ValueError, match=r"pose must be \(B, 2, D\)"):
        model(pose=torch.zeros(2, 45))
    with pytest.raises(ValueError, match="centres must be"):
        pairwise_penetration(torch.zeros(4, 3), torch.ones(4), torch.zeros(1, 4, 3), torch.ones(4))


def test_left_is_the_mirror_of_the_right(model):
    betas, pose, orient, transl = _right_params(4)
    right = model.right(betas=betas, pose=pose, global_orient=orient, transl=transl)
    lp, lo, lt = mirror_to_left(pose, orient, transl)
    left = model.left(betas=betas, pose=lp, global_orient=lo, transl=lt)
    assert torch.allclose(left.keypoints, mirror_points(right.keypoints), atol=1e-12)
    assert torch.allclose(left.vertices, mirror_points(right.vertices), atol=1e-12)
    # the mirrored mesh keeps outward normals: the left winding is flipped
    assert torch.equal(model.left.faces, model.right.faces[:, [0, 2, 1]])
    # the two-hand forward stacks left then right
    both = model(
        betas=torch.stack([betas, betas], 1),
        pose=torch.stack([lp, pose], 1),
        global_orient=torch.stack([lo, orient], 1),
        transl=torch.stack([lt, transl], 1),
    )
    assert torch.allclose(both.keypoints[:, 0], left.keypoints) and torch.allclose(
        both.keypoints[:, 1], right.keypoints
    )
    # a plain left hand (no mirrored parameters) is *not* the mirror: the check can fail
    plain = model.left(betas=betas, pose=pose, global_orient=orient, transl=transl)
    assert (plain.keypoints - mirror_points(right.keypoints)).abs().max() > 0.01
    # and the mirrored spheres are the mirrored right spheres
    c, r = model.collision_spheres(both)
    assert torch.allclose(c[:, 0], mirror_points(c[:, 1]), atol=1e-12) and torch.allclose(r[:, 0], r[:, 1])


def test_spheres_lie_inside_the_hand_and_cover_it(model):
    betas = torch.randn(3, 10, generator=torch.Generator().manual_seed(3), dtype=F64)
    sph = model.spheres[1]
    rest = model.right(betas=betas)
    c, r = sph(rest, betas)
    # every vertex is on the surface, so no vertex may be inside a sphere (radius = 0.95 x surface distance)
    assert torch.all(torch.cdist(c, rest.vertices).amin(dim=2) >= r)
    assert torch.all(r > 0)
    # the spheres cover the hand: 95 % of the vertices within 7 mm of the sphere set
    gap = (torch.cdist(rest.vertices, c) - r[:, None, :]).amin(dim=2)
    assert torch.quantile(gap, 0.95) < 0.007, torch.quantile(gap, 0.95)
    # the spheres move rigidly with the hand
    shift = torch.tensor([[0.1, -0.2, 0.6]], dtype=F64).expand(3, 3)
    c2, r2 = sph(model.right(betas=betas, transl=shift), betas)
    assert torch.allclose(c2, c + shift[:, None]) and torch.equal(r2, r)
    # ... and with the pose: the fingertip bone's spheres stay near the posed fingertip
    posed = model.right(betas=betas, pose=torch.as_tensor(sample_poses(3, seed=7)))
    cp, _ = sph(posed, betas)
    tip = posed.keypoints[:, TIP_KP21[1]]
    assert torch.all((cp - tip[:, None]).norm(dim=-1).amin(dim=1) < 0.01)


def test_pairwise_penetration_of_two_spheres():
    a = torch.tensor([[[0.0, 0.0, 0.0]]], dtype=F64)
    b = torch.tensor([[[0.015, 0.0, 0.0]]], dtype=F64)
    r = torch.tensor([0.01], dtype=F64)
    assert float(pairwise_penetration(a, r, b, r)) == pytest.approx(0.005)
    assert float(sphere_penetration(a, r, b + torch.tensor([0.02, 0.0, 0.0], dtype=F64), r)) == pytest.approx(-0.015)


def test_check_flags_a_constructed_interpenetrating_pair(model):
    # a right hand and its mirror image, brought together until the wrists meet
    betas, pose, _, _ = _right_params(1, seed=5)
    orient = torch.tensor([[0.0, 0.0, -np.pi / 2]], dtype=F64)  # fingers along +y (down), palms along x
    depths = []
    for gap in (0.30, 0.10, 0.0):
        transl = torch.tensor([[-gap / 2, 0.0, 0.5]], dtype=F64)
        lp, lo, lt = mirror_to_left(pose, orient, transl)
        out = model(
            betas=torch.stack([betas, betas], 1),
            pose=torch.stack([lp, pose], 1),
            global_orient=torch.stack([lo, orient], 1),
            transl=torch.stack([lt, transl], 1),
        )
        depths.append(float(model.penetration(out)[0]))
    assert depths[0] < -0.1  # 30 cm apart
    assert depths[2] > 0.01  # both wrists at the same point: the hands are inside each other
    assert depths[0] < depths[1] < depths[2]


def test_self_penetration_flags_crossed_fingers(model):
    rest = model.right()
    c, r = model.spheres[1](rest, torch.zeros(1, 10, dtype=F64))
    assert float(self_penetration(model.spheres[1], c, r)) < 0  # the flat hand: fingers apart
    # the index finger swung 35 deg sideways at its MCP (about the back-of-hand axis y), into the middle finger
    pose = torch.zeros(1, 45, dtype=F64)
    pose[0, 1] = -0.6
    crossed = model.right(pose=pose)
    c2, r2 = model.spheres[1](crossed, torch.zeros(1, 10, dtype=F64))
    pose[0, 1] = 0.6
    apart = model.right(pose=pose)
    c3, r3 = model.spheres[1](apart, torch.zeros(1, 10, dtype=F64))
    d_crossed = float(self_penetration(model.spheres[1], c2, r2))
    d_apart = float(self_penetration(model.spheres[1], c3, r3))
    assert max(d_crossed, d_apart) > 0.005 and min(d_crossed, d_apart) < 0  # one way into the middle finger
    assert model.self_penetration(model()).shape == (1, 2)


def test_pinhole_camera():
    cam = PinholeCamera(200.0, 210.0, 63.5, 47.5, 128, 96)
    p = np.array([[0.05, -0.02, 0.5], [0.0, 0.0, 1.0]])
    assert np.allclose(cam.project(p), project(p, cam.K))
    assert np.allclose(cam.project(p)[1], [63.5, 47.5])  # the optical axis hits the image centre
    half = cam.resized(64, 48)
    # same field of view: pixel corners scale by 1/2 (pixel centres at integers: u' = (u + 0.5) / 2 - 0.5)
    assert np.allclose(half.project(p), (cam.project(p) + 0.5) / 2 - 0.5)
    with pytest.raises(ValueError, match="focal"):
        PinholeCamera(0.0, 1.0, 0.0, 0.0, 4, 4)
