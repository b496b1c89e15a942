"""Tests of the chapter-4 energy terms (hands.papers.modelloss.losses), hand-computed values and gradchecks."""

from __future__ import annotations

import math

import pytest
import torch

from hands.papers.modelloss import losses as L

F64 = torch.float64


def _k(f: float = 200.0, c: float = 64.0, dtype: torch.dtype = F64) -> torch.Tensor:
    return torch.tensor([[[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]]], dtype=dtype)


def _image_from_model(mu: torch.Tensor, sigma: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Image Gaussians equal to the projected model Gaussians, with the depth of their camera-facing surface."""
    f = K[0, 0, 0]
    z = mu[..., 2]
    uv = torch.stack([f * mu[..., 0] / z + K[0, 0, 2], f * mu[..., 1] / z + K[0, 1, 2]], dim=-1)
    return uv, sigma * f / z, (z - sigma) * 1000.0


# ---------------------------------------------------------------------------------------------- E_dissim
def test_depth_weight_hand_values():
    z_img = torch.tensor([[500.0, 515.0, 530.0, 480.0]])
    z_model = torch.tensor([[505.0]])
    sigma = torch.tensor([[10.0]])
    w = L.depth_weight(z_img, z_model, sigma)[0, :, 0]
    # |dz| = 5, 10, 25, 25 mm against 2 sigma = 20 mm
    assert torch.allclose(w, torch.tensor([0.75, 0.5, 0.0, 0.0]))


def test_s_sim_perfect_overlap_is_one():
    mu = torch.tensor([[[0.01, -0.02, 0.5], [0.03, 0.01, 0.48], [-0.02, 0.0, 0.52]]], dtype=F64)
    sigma = torch.tensor([[0.01, 0.008, 0.012]], dtype=F64)
    K = _k()
    img_mu, img_sigma, img_z = _image_from_model(mu, sigma, K)
    # equal depths so that every pair has Delta = 1 (the numerator then equals the image self-similarity)
    img_z = torch.full_like(img_z, 490.0)
    mu_eq = mu.clone()
    mu_eq[..., 2] = (490.0 / 1000.0 + sigma) * torch.ones_like(mu[..., 2])
    img_mu, img_sigma, _ = _image_from_model(mu_eq, sigma, K)
    mask = torch.ones(1, 3, dtype=torch.bool)
    e = L.e_dissim(mu_eq, sigma, K, img_mu, img_sigma, img_z, mask, cap=False)  # Eq. 4.6 as printed
    assert torch.allclose(e, torch.tensor([-1.0], dtype=F64), atol=1e-12)
    # capped: every image Gaussian counts at most its self-overlap pi sigma_i^2 -> sum_i S_ii / sum_ik S_ik
    capped = L.e_dissim(mu_eq, sigma, K, img_mu, img_sigma, img_z, mask)
    s_ii = torch.pi * img_sigma[0] ** 2
    expected = -s_ii.sum() / L.image_self_similarity(img_mu, img_sigma, mask)
    assert torch.allclose(capped, expected, atol=1e-12) and -1.0 < float(capped) < -0.3


def test_s_sim_single_pair_hand_computed():
    # image Gaussian at (0, 0) sigma 1 px, model at (3, 0) sigma 1 px, same depth:
    # S_ip = (2 pi 1 1 / 2) exp(-9 / 4) = pi e^-2.25, S_ii = pi, so S_sim = e^-2.25; at a depth offset of
    # sigma_h the weight is 1/2.
    img_mu = torch.zeros(1, 1, 2, dtype=F64)
    one = torch.ones(1, 1, dtype=F64)
    mask = torch.ones(1, 1, dtype=torch.bool)
    mu_p = torch.tensor([[[3.0, 0.0]]], dtype=F64)
    s = L.s_sim(img_mu, one, one * 500.0, mask, mu_p, one, one * 500.0, one * 10.0)
    assert torch.allclose(s, torch.tensor([math.exp(-2.25)], dtype=F64))
    s_half = L.s_sim(img_mu, one, one * 500.0, mask, mu_p, one, one * 510.0, one * 10.0)
    assert torch.allclose(s_half, 0.5 * s)


def test_camera_facing_depth_convention():
    # a model Gaussian whose centre is sigma_h behind the image surface matches it fully (Delta = 1)
    mu = torch.tensor([[[0.0, 0.0, 0.51]]], dtype=F64)
    sigma = torch.tensor([[0.01]], dtype=F64)
    K = _k()
    img_mu, img_sigma, _ = _image_from_model(mu, sigma, K)
    mask = torch.ones(1, 1, dtype=torch.bool)
    at_surface = L.e_dissim(mu, sigma, K, img_mu, img_sigma, torch.tensor([[500.0]], dtype=F64), mask)
    at_centre = L.e_dissim(mu, sigma, K, img_mu, img_sigma, torch.tensor([[510.0]], dtype=F64), mask)
    assert torch.allclose(at_surface, torch.tensor([-1.0], dtype=F64))
    assert torch.allclose(at_centre, torch.tensor([-0.5], dtype=F64))


def test_e_dissim_ignores_padded_slots():
    torch.manual_seed(0)
    mu = torch.randn(2, 4, 3, dtype=F64) * 0.03 + torch.tensor([0.0, 0.0, 0.5], dtype=F64)
    sigma = torch.rand(2, 4, dtype=F64) * 0.01 + 0.005
    img_mu = torch.rand(2, 5, 2, dtype=F64) * 128
    img_sigma = torch.rand(2, 5, dtype=F64) * 4 + 1
    img_z = torch.rand(2, 5, dtype=F64) * 40 + 480
    mask = torch.ones(2, 5, dtype=torch.bool)
    K = _k().expand(2, 3, 3)
    ref = L.e_dissim(mu, sigma, K, img_mu, img_sigma, img_z, mask)
    pad_mu = torch.cat([img_mu, torch.rand(2, 3, 2, dtype=F64) * 128], 1)
    pad_sigma = torch.cat([img_sigma, torch.ones(2, 3, dtype=F64)], 1)
    pad_z = torch.cat([img_z, torch.full((2, 3), 500.0, dtype=F64)], 1)
    pad_mask = torch.cat([mask, torch.zeros(2, 3, dtype=torch.bool)], 1)
    assert torch.allclose(L.e_dissim(mu, sigma, K, pad_mu, pad_sigma, pad_z, pad_mask), ref)
    # a frame without any image Gaussian gives 0 (no NaN)
    none = L.e_dissim(mu, sigma, K, img_mu, img_sigma, img_z, torch.zeros_like(mask))
    assert torch.equal(none, torch.zeros(2, dtype=F64))


def test_e_dissim_gradcheck():
    torch.manual_seed(1)
    mu = (torch.randn(1, 3, 3, dtype=F64) * 0.02 + torch.tensor([0.0, 0.0, 0.5], dtype=F64)).requires_grad_()
    sigma = (torch.rand(1, 3, dtype=F64) * 0.005 + 0.01).requires_grad_()
    K = _k()
    with torch.no_grad():
        img_mu, img_sigma, img_z = _image_from_model(mu, sigma, K)
    img_mu = img_mu + torch.randn_like(img_mu) * 2.0
    img_z = img_z + torch.tensor([[3.0, -4.0, 6.0]], dtype=F64)  # inside the Delta support, away from kinks
    mask = torch.ones(1, 3, dtype=torch.bool)
    assert torch.autograd.gradcheck(
        lambda m, s: L.e_dissim(m, s, K, img_mu, img_sigma, img_z, mask), (mu, sigma), eps=1e-7, atol=1e-6
    )


# ---------------------------------------------------------------------------------------------- E_collision
def test_collision_pair_mask_parts():
    # bones: 0 thumb palm, 4 index palm, 1-3 thumb phalanges, 5 index proximal, 9 middle proximal
    bones = torch.tensor([0, 4, 1, 2, 3, 5, 9])
    m = L.collision_pair_mask(bones)
    name = {i: int(b) for i, b in enumerate(bones)}
    counted = {(name[j], name[k]) for j, k in m.nonzero().tolist()}
    expected = {
        (0, 2), (0, 3), (4, 2), (4, 3),  # palm vs non-adjacent thumb phalanges
        (1, 3),  # thumb proximal vs distal part (not adjacent)
        (1, 5), (1, 9), (2, 5), (2, 9), (3, 5), (3, 9), (5, 9),  # different fingers
    }  # fmt: skip
    assert counted == expected
    assert not m.tril().any()


def test_e_collision_values():
    sigma = torch.full((1, 2), 0.01, dtype=F64)
    pair = torch.tensor([[False, True], [False, False]])
    far = torch.tensor([[[0.0, 0.0, 0.5], [0.1, 0.0, 0.5]]], dtype=F64)
    touching = torch.tensor([[[0.0, 0.0, 0.5], [0.02, 0.0, 0.5]]], dtype=F64)
    same = torch.tensor([[[0.0, 0.0, 0.5], [0.0, 0.0, 0.5]]], dtype=F64)
    assert L.e_collision(far, sigma, pair).item() == 0.0
    assert L.e_collision(touching, sigma, pair, radius=1.0).item() == pytest.approx(0.0, abs=1e-12)
    # default contact radius r = 0.75 sigma: 1 - exp(-r^2 (2 sigma)^2 / (4 sigma^2)) = 1 - exp(-r^2)
    assert L.e_collision(same, sigma, pair).item() == pytest.approx(1.0 - math.exp(-(L.COLLISION_RADIUS**2)))
    assert L.e_collision(same, sigma, pair, radius=1.0).item() == pytest.approx(1.0 - math.exp(-1.0))
    # touching 1-sigma spheres and 0.75-sigma spheres in contact (1.5 sigma apart) count 0; closer ones count
    assert L.e_collision(touching, sigma, pair).item() == 0.0
    contact = torch.tensor([[[0.0, 0.0, 0.5], [0.015, 0.0, 0.5]]], dtype=F64)
    assert L.e_collision(contact, sigma, pair).item() == pytest.approx(0.0, abs=1e-12)
    closer = torch.tensor([[[0.0, 0.0, 0.5], [0.012, 0.0, 0.5]]], dtype=F64)
    assert L.e_collision(closer, sigma, pair).item() > 0.0
    assert L.e_collision(same, sigma, torch.zeros(2, 2, dtype=torch.bool)).item() == 0.0
    # the normalised overlap of two identical Gaussians is 1 and scale-free
    assert L.normalised_overlap(same * 1000, sigma * 1000, same * 1000, sigma * 1000)[0, 0, 1].item() == pytest.approx(
        1.0
    )


def test_e_collision_gradcheck():
    mu = torch.tensor([[[0.0, 0.0, 0.5], [0.008, 0.003, 0.5], [0.0, 0.012, 0.505]]], dtype=F64, requires_grad=True)
    sigma = torch.tensor([[0.01, 0.009, 0.011]], dtype=F64, requires_grad=True)
    pair = torch.ones(3, 3, dtype=torch.bool).triu(1)
    assert L.e_collision(mu, sigma, pair).item() > 0
    assert torch.autograd.gradcheck(lambda m, s: L.e_collision(m, s, pair), (mu, sigma))


# ---------------------------------------------------------------------------------------------- priors
def test_e_bone():
    assert torch.equal(L.e_bone(torch.tensor([[1.0, -2.0, 0.5], [0.0, 0.0, 0.0]])), torch.tensor([5.25, 0.0]))


# ---------------------------------------------------------------------------------------------- E_joint
def test_e_joint_3d_and_slack():
    pred = torch.zeros(1, 2, 3)
    target = torch.tensor([[[0.003, 0.004, 0.0], [0.0, 0.0, 0.1]]])  # 5 mm and 100 mm away
    m = torch.tensor([[True, False]])
    assert L.e_joint(pred, target, m).item() == pytest.approx(25.0, rel=1e-5)
    assert L.e_joint(pred, target, m, slack_mm=10.0).item() == 0.0  # inside the slack radius
    assert L.e_joint(pred, target, m, slack_mm=2.0).item() == pytest.approx(9.0, rel=1e-5)
    assert L.e_joint(pred, target, torch.tensor([[True, True]])).item() == pytest.approx(25.0 + 1e4, rel=1e-5)


def test_e_joint_rays():
    ray = torch.tensor([0.0, 0.6, 0.8])
    on_ray = (0.5 * ray).reshape(1, 1, 3)
    off = on_ray + torch.tensor([0.007, 0.0, 0.0])  # 7 mm perpendicular to the ray
    rays = ray.reshape(1, 1, 3)
    no3d = torch.zeros(1, 1, dtype=torch.bool)
    yes = torch.ones(1, 1, dtype=torch.bool)
    far_target = torch.ones(1, 1, 3)  # ignored: no 3-D label
    assert L.ray_distance(on_ray, rays).item() == pytest.approx(0.0, abs=1e-12)
    assert L.e_joint(on_ray, far_target, no3d, rays, yes).item() == pytest.approx(0.0, abs=1e-6)
    assert L.e_joint(off, far_target, no3d, rays, yes).item() == pytest.approx(49.0, rel=1e-4)
    # a 3-D label wins over a 2-D one
    assert L.e_joint(off, on_ray, yes, rays, yes).item() == pytest.approx(49.0, rel=1e-4)
    # without any label: 0
    assert L.e_joint(off, far_target, no3d, rays, no3d).item() == 0.0


def test_e_joint_gradcheck():
    pred = torch.tensor([[[0.01, 0.02, 0.5], [0.0, -0.01, 0.45], [0.02, 0.0, 0.52]]], dtype=F64, requires_grad=True)
    target = torch.tensor([[[0.04, 0.02, 0.5], [0.0, 0.0, 0.45], [0.0, 0.0, 0.5]]], dtype=F64)
    rays = torch.nn.functional.normalize(torch.tensor([[[0.0, 0.0, 1.0]] * 3], dtype=F64), dim=-1)
    m3 = torch.tensor([[True, True, False]])
    m2 = torch.tensor([[False, False, True]])
    for slack in (0.0, 5.0):
        assert torch.autograd.gradcheck(lambda p, s=slack: L.e_joint(p, target, m3, rays, m2, s), (pred,))
