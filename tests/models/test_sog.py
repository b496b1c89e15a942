"""Tests of the Sum-of-Gaussians hand: overlaps (eqs. 3.7-3.8), projection (3.5-3.6), fitting and posing."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from hands.models import load_hand_model
from hands.models.camera import intrinsics
from hands.models.lbs import skin_vertices
from hands.models.skeleton import Skeleton
from hands.models.sog import (
    SoGHand,
    gaussian_overlap,
    project_sog,
    self_overlap,
    sog_coverage,
    sog_from_hand_model,
    surface_samples,
    total_overlap,
)

D = torch.float64


@pytest.fixture(scope="module")
def model():
    return load_hand_model("builtin", dtype=D)


@pytest.fixture(scope="module")
def skel(model):
    return Skeleton.from_hand_model(model, n_samples=2000)


@pytest.fixture(scope="module")
def sog(model, skel):
    return sog_from_hand_model(model, skel)


def _g(*rows):
    return torch.tensor(rows, dtype=D)[None]


# ---------------------------------------------------------------------------------------------- overlap
def test_identical_gaussians_hand_computed():
    # eq. 3.7 with mu_h = mu_k, sigma_h = sigma_k = s: sqrt((2 pi)^d s^(4d) / (2 s^2)^d) = (pi s^2)^(d/2)
    s = 1.7
    for d in (2, 3):
        mu = torch.full((1, 1, d), 0.3, dtype=D)
        sig = torch.full((1, 1), s, dtype=D)
        assert gaussian_overlap(mu, sig, mu, sig).item() == pytest.approx((math.pi * s * s) ** (d / 2), rel=1e-12)
    assert gaussian_overlap(_g([0.0, 0.0]), _g(2.0), _g([0.0, 0.0]), _g(2.0)).item() == pytest.approx(4 * math.pi)


def test_overlap_matches_numerical_integration_2d():
    mu_a, s_a = np.array([1.0, -0.5]), 0.8
    mu_b, s_b = np.array([0.2, 0.4]), 1.3
    x = np.linspace(-8, 8, 1601)
    xx, yy = np.meshgrid(x, x, indexing="ij")
    ga = np.exp(-((xx - mu_a[0]) ** 2 + (yy - mu_a[1]) ** 2) / (2 * s_a**2))
    gb = np.exp(-((xx - mu_b[0]) ** 2 + (yy - mu_b[1]) ** 2) / (2 * s_b**2))
    numeric = (ga * gb).sum() * (x[1] - x[0]) ** 2
    s = gaussian_overlap(_g(list(mu_a)), _g(s_a), _g(list(mu_b)), _g(s_b)).item()
    assert s == pytest.approx(numeric, rel=1e-8)


def test_overlap_matches_numerical_integration_3d():
    mu_a, s_a = np.array([0.3, 0.0, -0.2]), 0.6
    mu_b, s_b = np.array([-0.4, 0.5, 0.1]), 0.9
    x = np.linspace(-5, 5, 121)
    xx, yy, zz = np.meshgrid(x, x, x, indexing="ij")
    pts = np.stack([xx, yy, zz], -1)
    ga = np.exp(-((pts - mu_a) ** 2).sum(-1) / (2 * s_a**2))
    gb = np.exp(-((pts - mu_b) ** 2).sum(-1) / (2 * s_b**2))
    numeric = (ga * gb).sum() * (x[1] - x[0]) ** 3
    s = gaussian_overlap(_g(list(mu_a)), _g(s_a), _g(list(mu_b)), _g(s_b)).item()
    assert s == pytest.approx(numeric, rel=1e-8)


def test_total_and_self_overlap_are_sums():
    g = torch.Generator().manual_seed(0)
    mu_a, s_a = torch.randn(3, 5, 2, generator=g, dtype=D), torch.rand(3, 5, generator=g, dtype=D) + 0.2
    mu_b, s_b = torch.randn(3, 7, 2, generator=g, dtype=D), torch.rand(3, 7, generator=g, dtype=D) + 0.2
    pair = gaussian_overlap(mu_a, s_a, mu_b, s_b)
    assert pair.shape == (3, 5, 7)
    assert torch.allclose(pair, gaussian_overlap(mu_b, s_b, mu_a, s_a).transpose(1, 2))
    assert torch.allclose(total_overlap(mu_a, s_a, mu_b, s_b), pair.sum(dim=(1, 2)))
    w = torch.rand(3, 5, 7, generator=g, dtype=D)
    assert torch.allclose(total_overlap(mu_a, s_a, mu_b, s_b, w), (pair * w).sum(dim=(1, 2)))
    # explicit loop for the pairs j < k
    expected = torch.zeros(3, dtype=D)
    full = gaussian_overlap(mu_a, s_a, mu_a, s_a)
    for j in range(5):
        for k in range(j + 1, 5):
            expected += full[:, j, k]
    assert torch.allclose(self_overlap(mu_a, s_a), expected)
    with pytest.raises(ValueError):
        total_overlap(mu_a, s_a, mu_b, s_b, w[:, :4])


def test_overlap_numerically_stable():
    # tiny and huge sigmas, far-apart and coincident centres: finite values and gradients
    mu_a = torch.tensor([[[0.0, 0.0], [1e4, 0.0], [1.0, 1.0]]], dtype=D, requires_grad=True)
    s_a = torch.tensor([[1e-4, 1e3, 1.0]], dtype=D, requires_grad=True)
    mu_b = torch.tensor([[[0.0, 0.0], [-1e4, 3.0]]], dtype=D, requires_grad=True)
    s_b = torch.tensor([[1e-4, 0.5]], dtype=D, requires_grad=True)
    s = gaussian_overlap(mu_a, s_a, mu_b, s_b)
    assert torch.isfinite(s).all()
    assert s[0, 0, 0].item() == pytest.approx(math.pi * 1e-8, rel=1e-10)
    s.sum().backward()
    for t in (mu_a, s_a, mu_b, s_b):
        assert torch.isfinite(t.grad).all()
    f32 = gaussian_overlap(mu_a.float(), s_a.float(), mu_b.float(), s_b.float())
    assert torch.isfinite(f32).all()


@pytest.mark.parametrize("d", [2, 3])
def test_overlap_gradcheck(d):
    g = torch.Generator().manual_seed(d)
    mu_a = torch.randn(2, 3, d, generator=g, dtype=D).requires_grad_(True)
    s_a = (torch.rand(2, 3, generator=g, dtype=D) + 0.3).requires_grad_(True)
    mu_b = torch.cat([mu_a.detach()[:, :1], torch.randn(2, 3, d, generator=g, dtype=D)], 1).requires_grad_(True)
    s_b = (torch.rand(2, 4, generator=g, dtype=D) + 0.3).requires_grad_(True)
    assert torch.autograd.gradcheck(gaussian_overlap, (mu_a, s_a, mu_b, s_b))
    assert torch.autograd.gradcheck(self_overlap, (mu_a, s_a))


def test_overlap_shape_errors():
    with pytest.raises(ValueError):
        gaussian_overlap(torch.zeros(1, 3, 2), torch.ones(1, 4), torch.zeros(1, 3, 2), torch.ones(1, 3))
    with pytest.raises(ValueError):
        gaussian_overlap(torch.zeros(1, 3, 2), torch.ones(1, 3), torch.zeros(1, 3, 3), torch.ones(1, 3))


# ---------------------------------------------------------------------------------------------- projection
def test_project_sog_hand_computed():
    K = intrinsics(torch.tensor(500.0, dtype=D), 400.0, 320.0, 240.0)
    mu = torch.tensor([[[0.0, 0.0, 0.5], [0.1, -0.05, 0.25]]], dtype=D)
    sigma = torch.tensor([[0.01, 0.02]], dtype=D)
    mu_p, sigma_p = project_sog(mu, sigma, K)
    assert torch.allclose(mu_p[0, 0], torch.tensor([320.0, 240.0], dtype=D))
    assert torch.allclose(mu_p[0, 1], torch.tensor([320 + 500 * 0.4, 240 - 400 * 0.2], dtype=D))
    f = 450.0
    assert torch.allclose(sigma_p, torch.tensor([[0.01 * f / 0.5, 0.02 * f / 0.25]], dtype=D))
    # per-batch intrinsics
    Kb = torch.stack([K, 2 * K.clone().fill_diagonal_(0) + torch.diag(torch.tensor([1000.0, 800.0, 1.0], dtype=D))])
    mu_b, sig_b = project_sog(mu.expand(2, 2, 3), sigma.expand(2, 2), Kb)
    assert torch.allclose(sig_b[1], 2 * sig_b[0])
    with pytest.raises(ValueError):
        project_sog(mu, sigma, torch.eye(4, dtype=D))


def test_project_sog_gradcheck():
    K = intrinsics(torch.tensor(300.0, dtype=D), 310.0, 100.0, 90.0)
    g = torch.Generator().manual_seed(1)
    mu = (torch.randn(2, 4, 3, generator=g, dtype=D) * 0.05 + torch.tensor([0, 0, 0.4], dtype=D)).requires_grad_(True)
    sigma = (torch.rand(2, 4, generator=g, dtype=D) * 0.01 + 0.005).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda m, s: project_sog(m, s, K), (mu, sigma))


# ---------------------------------------------------------------------------------------------- fitted SoG
def _posed_meshes(model, skel, theta):
    mp = skel.to_mano_pose(theta)
    with torch.no_grad():
        return model(pose=mp.pose, global_orient=mp.global_orient, transl=mp.transl).vertices


def _random_theta(skel, n, seed):
    g = torch.Generator().manual_seed(seed)
    theta = skel.sample_articulation(n, g)
    theta[:, :3] = (torch.rand(n, 3, generator=g, dtype=D) * 2 - 1) * math.pi
    theta[:, 3:6] = torch.tensor([0.0, 0.0, 0.5], dtype=D)
    return theta


def test_sog_structure(sog):
    assert 30 <= sog.n_gaussians <= 120
    counts = torch.bincount(sog.bone_index, minlength=20)
    assert (counts[[k for k in range(20) if k % 4]] >= 1).all()  # every finger bone carries Gaussians
    assert counts[::4].sum() >= 6  # the palm is filled
    assert ((sog.sigma_rest > 0.004) & (sog.sigma_rest < 0.04)).all()


def test_sog_fit_is_deterministic(model, skel, sog):
    again = sog_from_hand_model(model, skel)
    assert torch.equal(again.rest_centers, sog.rest_centers) and torch.equal(again.sigma_rest, sog.sigma_rest)


def test_sog_rest_pose(skel, sog):
    theta = torch.zeros(1, 26, dtype=D)
    theta[0, 3:6] = skel.rest_keypoints[0]
    mu, sigma = sog.pose_sog(theta)
    assert torch.allclose(mu[0], sog.rest_centers, atol=1e-12) and torch.equal(sigma[0], sog.sigma_rest)


def test_sog_fills_mesh_at_rest_and_random_poses(model, skel, sog):
    faces = model.faces.numpy()
    theta = torch.cat([torch.zeros(1, 26, dtype=D), _random_theta(skel, 6, seed=11)])
    theta[0, 3:6] = torch.tensor([0.0, 0.0, 0.5], dtype=D)
    verts = _posed_meshes(model, skel, theta)
    mu, sigma = sog.pose_sog(theta)
    pts = torch.stack([torch.as_tensor(surface_samples(v.numpy(), faces, 2000, seed=3)) for v in verts])
    cover_1 = sog_coverage(pts, mu, sigma, k=1.0)
    cover_11 = sog_coverage(pts, mu, sigma, k=1.1)
    assert cover_1[0] >= 0.85, cover_1  # rest: most of the surface within 1 sigma
    assert cover_11[0] >= 0.97, cover_11
    # random poses inside the limits: the LBS mesh deforms non-rigidly near joints (blended weights), so
    # the bound is on 1.1 sigma; the same mesh skinned rigidly (each vertex by its largest-weight joint)
    # stays covered like the rest pose at 1 sigma
    assert (cover_11[1:] >= 0.88).all(), cover_11
    assert (cover_1[1:] >= 0.70).all(), cover_1
    weights = torch.as_tensor(np.array(model.data.weights))
    hard = torch.nn.functional.one_hot(weights.argmax(1), weights.shape[1]).to(D)
    mp = skel.to_mano_pose(theta)
    with torch.no_grad():
        transforms = model(pose=mp.pose, global_orient=mp.global_orient, transl=mp.transl).transforms
        rest_v = model().vertices.expand(len(theta), -1, -1)
    rigid = skin_vertices(rest_v, hard, transforms)
    assert (sog_coverage(rigid, mu, sigma, k=1.0) >= 0.85).all()
    # centres lie inside the (watertight) mesh
    for b in range(len(theta)):
        mesh = trimesh.Trimesh(verts[b].numpy(), faces, process=False)
        assert mesh.is_watertight
        assert mesh.contains(mu[b].numpy()).mean() >= 0.95


def test_sog_rigid_attachment_and_bone_scaling(skel, sog):
    theta = _random_theta(skel, 3, seed=12)
    mu, sigma = sog.pose_sog(theta)
    mu0 = sog.rest_centers
    for k in (1, 6, 11, 19):
        sel = torch.nonzero(sog.bone_index == k)[:, 0]
        if len(sel) < 2:
            continue
        d_rest = torch.cdist(mu0[sel][None], mu0[sel][None])
        assert torch.allclose(torch.cdist(mu[:, sel], mu[:, sel]), d_rest.expand(3, -1, -1), atol=1e-12)
    # doubling every bone length at the rest pose (wrist at the origin) doubles all offsets; sigma_h stays fixed
    # (eq. 4.2: a longer hand must not also become a fatter one)
    theta0 = torch.zeros(1, 26, dtype=D)
    mu2, sigma2 = sog.pose_sog(theta0, 2 * skel.rest_lengths[None])
    assert torch.allclose(mu2[0], 2 * (mu0 - skel.rest_keypoints[0]), atol=1e-12)
    assert torch.equal(sigma2[0], sog.sigma_rest)


def test_pose_sog_gradcheck(skel, sog):
    small = SoGHand(skel, sog.bone_index[::6], sog.rest_centers[::6], sog.sigma_rest[::6])
    theta = _random_theta(skel, 1, seed=13).requires_grad_(True)
    lengths = (skel.rest_lengths * 1.05)[None].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t, b: small.pose_sog(t, b), (theta, lengths))


def test_end_to_end_gradient(skel, sog):
    """FK -> SoG -> projection -> overlap with image Gaussians: gradients reach theta and bone lengths."""
    theta = _random_theta(skel, 2, seed=14).requires_grad_(True)
    lengths = skel.bone_pca.lengths(torch.zeros(2, 20, dtype=D)).requires_grad_(True)
    mu, sigma = sog.pose_sog(theta, lengths)
    K = intrinsics(torch.tensor(475.0, dtype=D), 475.0, 64.0, 64.0)
    mu_p, sigma_p = project_sog(mu, sigma, K)
    img_mu = torch.rand(2, 50, 2, dtype=D) * 128
    img_sigma = torch.full((2, 50), 4.0, dtype=D)
    s = total_overlap(img_mu, img_sigma, mu_p, sigma_p) + self_overlap(mu, sigma)
    s.sum().backward()
    assert torch.isfinite(theta.grad).all() and theta.grad.abs().sum() > 0
    assert torch.isfinite(lengths.grad).all() and lengths.grad.abs().sum() > 0
