import numpy as np
import pytest
import torch

from hands.models.camera import depth_to_points, intrinsics, project, unproject

K = intrinsics(100.0, 200.0, 50.0, 40.0)


def test_intrinsics_layout():
    np.testing.assert_array_equal(K, [[100.0, 0.0, 50.0], [0.0, 200.0, 40.0], [0.0, 0.0, 1.0]])
    assert K.dtype == np.float64


def test_intrinsics_batched_and_torch():
    kb = intrinsics(np.array([100.0, 300.0]), 200.0, 50.0, 40.0)
    assert kb.shape == (2, 3, 3) and kb[1, 0, 0] == 300.0 and kb[1, 1, 1] == 200.0
    kt = intrinsics(torch.tensor(100.0, dtype=torch.float64), 200.0, 50.0, 40.0)
    assert isinstance(kt, torch.Tensor) and kt.dtype == torch.float64
    np.testing.assert_array_equal(kt.numpy(), K)


def test_project_hand_computed():
    # u = 100 * 0.1/2 + 50 = 55, v = 200 * -0.2/2 + 40 = 20
    np.testing.assert_allclose(project(np.array([0.1, -0.2, 2.0]), K), [55.0, 20.0])


def test_project_principal_point_and_skew():
    np.testing.assert_allclose(project(np.array([[0.0, 0.0, 0.7]]), K), [[50.0, 40.0]])
    ks = intrinsics(100.0, 100.0, 0.0, 0.0, skew=10.0)
    # u = (100 x + 10 y) / z
    np.testing.assert_allclose(project(np.array([0.1, 0.2, 1.0]), ks), [12.0, 20.0])


def test_unproject_inverts_project_batched_k():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.2, -0.2, 0.3], [0.2, 0.2, 1.5], size=(4, 10, 3))
    kb = intrinsics(rng.uniform(100, 600, (4, 1)), rng.uniform(100, 600, (4, 1)), 64.0, 48.0, 3.0)
    uv = project(pts, kb)
    np.testing.assert_allclose(unproject(uv, pts[..., 2], kb), pts, atol=1e-12)


def test_torch_gradients_and_kinds():
    pts = torch.tensor([[0.1, -0.2, 2.0]], dtype=torch.float64, requires_grad=True)
    uv = project(pts, K)  # numpy K converted to the tensor's dtype
    assert isinstance(uv, torch.Tensor)
    torch.testing.assert_close(uv, torch.tensor([[55.0, 20.0]], dtype=torch.float64))
    assert torch.autograd.gradcheck(lambda p: project(p, K), (pts,))
    # u = fx x / z + cx: du/dx = fx / z = 50, du/dz = -fx x / z^2 = -2.5
    uv[0, 0].backward()
    torch.testing.assert_close(pts.grad, torch.tensor([[50.0, 0.0, -2.5]], dtype=torch.float64))
    uvt = torch.tensor([[55.0, 20.0]], dtype=torch.float64, requires_grad=True)
    depth = torch.tensor([2.0], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, d: unproject(a, d, K), (uvt, depth))


def test_depth_to_points():
    depth = np.zeros((3, 4))
    depth[1, 2] = 2.0  # pixel (row 1, col 2) -> (u, v) = (2, 1)
    depth[2, 0] = 1.0
    depth[0, 0] = np.nan
    pts, rc = depth_to_points(depth, K, return_pixels=True)
    np.testing.assert_array_equal(rc, [[1, 2], [2, 0]])
    expected = [[(2 - 50) / 100 * 2.0, (1 - 40) / 200 * 2.0, 2.0], [(0 - 50) / 100, (2 - 40) / 200, 1.0]]
    np.testing.assert_allclose(pts, expected)
    pts_t = depth_to_points(torch.from_numpy(depth), torch.from_numpy(K))
    np.testing.assert_allclose(pts_t.numpy(), expected)
    # round trip: projecting the points gives back the pixel centres
    np.testing.assert_allclose(project(pts, K), rc[:, ::-1].astype(float))


def test_shape_errors():
    with pytest.raises(ValueError, match="points"):
        project(np.zeros((4, 2)), K)
    with pytest.raises(ValueError, match="K"):
        project(np.zeros((4, 3)), np.eye(2))
    with pytest.raises(ValueError, match="depth"):
        depth_to_points(np.zeros(5), K)
