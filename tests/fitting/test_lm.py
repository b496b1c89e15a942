"""Batched Levenberg-Marquardt (hands.fitting.lm) against scipy.optimize.least_squares(method="lm") in float64."""

import subprocess
import sys

import numpy as np
import pytest
import torch
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from hands.fitting import solve
from hands.models.rotations import axis_angle_to_matrix

D = torch.float64


# --- small problems, each as a batched torch residual and a per-problem numpy residual for scipy ---------------


def rosenbrock(x):
    """Rosenbrock as residuals: cost = 1/2 (100 (x2 - x1^2)^2 + (1 - x1)^2), minimum 0 at (1, 1)."""
    return torch.stack([10.0 * (x[:, 1] - x[:, 0] ** 2), 1.0 - x[:, 0]], dim=1)


def rosenbrock_np(x):
    return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])


def exp_data(b=3, n=25, seed=0):
    """Noisy y = a exp(k t) + c, different parameters and noise per problem: (t (N,), y (B, N), true (B, 3))."""
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0.0, 2.0, n, dtype=D)
    true = torch.stack(
        [torch.rand(b, generator=g, dtype=D) * 2 + 0.5, -torch.rand(b, generator=g, dtype=D) * 2 - 0.2,
         torch.rand(b, generator=g, dtype=D) - 0.5], dim=1
    )  # fmt: skip
    y = true[:, :1] * torch.exp(true[:, 1:2] * t) + true[:, 2:] + 0.02 * torch.randn(b, n, generator=g, dtype=D)
    return t, y, true


def exp_residual(t, y):
    return lambda x: x[:, :1] * torch.exp(x[:, 1:2] * t) + x[:, 2:] - y


def exp_jacobian(t):
    def jac(x):
        e = torch.exp(x[:, 1:2] * t)  # (B, N)
        return torch.stack([e, x[:, :1] * t * e, torch.ones_like(e)], dim=2)

    return jac


def rigid_data(b=2, n=8, seed=1):
    """Points p (B, N, 3) and q = R p + t + noise, rotation angles < 2 rad: (p, q, rotvec (B, 3), t (B, 3))."""
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(b, n, 3, generator=g, dtype=D)
    w = torch.randn(b, 3, generator=g, dtype=D)
    w = w / w.norm(dim=1, keepdim=True) * (torch.rand(b, 1, generator=g, dtype=D) * 1.5 + 0.3)
    tr = torch.randn(b, 3, generator=g, dtype=D)
    q = (
        torch.einsum("bij,bnj->bni", axis_angle_to_matrix(w), p)
        + tr[:, None]
        + 0.01 * torch.randn(b, n, 3, generator=g, dtype=D)
    )
    return p, q, w, tr


def rigid_residual(p, q):
    def fn(x):
        r = axis_angle_to_matrix(x[:, :3])
        return (torch.einsum("bij,bnj->bni", r, p) + x[:, None, 3:] - q).reshape(x.shape[0], -1)

    return fn


TIGHT = {"ftol": 1e-15, "xtol": 1e-15}  # our stopping tests as tight as the reference's


def scipy_lm(fun, x0, **kw):
    return least_squares(fun, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=100000, **kw)


# --- agreement with scipy -------------------------------------------------------------------------------------------


def test_rosenbrock_matches_scipy():
    x0 = torch.tensor([[-1.2, 1.0], [2.0, -1.5]], dtype=D)
    res = solve(rosenbrock, x0, iterations=200, **TIGHT)
    for i in range(2):
        ref = scipy_lm(rosenbrock_np, x0[i].numpy())
        np.testing.assert_allclose(res.x[i].numpy(), ref.x, atol=1e-9)
        np.testing.assert_allclose(res.x[i].numpy(), [1.0, 1.0], atol=1e-9)
    assert res.cost.max() < 1e-20
    assert res.converged.all()


def test_exponential_batch_matches_scipy_per_problem():
    t, y, true = exp_data()
    x0 = torch.tensor([1.0, -1.0, 0.0], dtype=D).expand(3, 3)
    res = solve(exp_residual(t, y), x0, iterations=100, **TIGHT)
    assert res.converged.all()
    for i in range(3):
        ref = scipy_lm(lambda x, i=i: x[0] * np.exp(x[1] * t.numpy()) + x[2] - y[i].numpy(), x0[i].numpy())
        np.testing.assert_allclose(res.x[i].numpy(), ref.x, rtol=1e-7, atol=1e-9)
        assert res.cost[i].item() == pytest.approx(ref.cost, rel=1e-10)
        assert res.cost[i].item() > 1e-4  # a noisy fit: the optimum is not a zero residual
    assert (res.x - true).abs().max() < 0.2  # and it is near the generating parameters


def test_rigid_alignment_matches_scipy():
    p, q, w, tr = rigid_data()
    x0 = torch.zeros(2, 6, dtype=D)
    res = solve(rigid_residual(p, q), x0, iterations=100, **TIGHT)
    assert res.converged.all()
    for i in range(2):

        def fun(x, i=i):
            return (Rotation.from_rotvec(x[:3]).apply(p[i].numpy()) + x[3:] - q[i].numpy()).ravel()

        ref = scipy_lm(fun, x0[i].numpy())
        assert res.cost[i].item() == pytest.approx(ref.cost, rel=1e-9)
        rot = axis_angle_to_matrix(res.x[i, :3]).numpy()
        np.testing.assert_allclose(rot, Rotation.from_rotvec(ref.x[:3]).as_matrix(), atol=1e-9)
        np.testing.assert_allclose(res.x[i, 3:].numpy(), ref.x[3:], atol=1e-9)
        np.testing.assert_allclose(res.x[i, :3].numpy(), w[i].numpy(), atol=0.05)


@pytest.mark.parametrize("mode", ["levenberg", "marquardt"])
@pytest.mark.parametrize("jacobian", ["forward", "reverse", "central", "analytic"])
def test_modes_and_jacobians_reach_the_same_optimum(mode, jacobian):
    t, y, _ = exp_data(b=2)
    fn = exp_residual(t, y)
    jac = exp_jacobian(t) if jacobian == "analytic" else jacobian
    x0 = torch.tensor([1.0, -1.0, 0.0], dtype=D).expand(2, 3)
    ref = solve(fn, x0, iterations=100)
    res = solve(fn, x0, iterations=100, mode=mode, jacobian=jac)
    torch.testing.assert_close(res.x, ref.x, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("jacobian", ["forward", "reverse", "central"])
def test_lookahead_gives_the_same_iterates(jacobian):
    x0 = torch.tensor([[-1.2, 1.0], [2.0, -1.5], [0.5, 0.5]], dtype=D)
    ref = solve(rosenbrock, x0, iterations=30, jacobian=jacobian)
    res = solve(rosenbrock, x0, iterations=30, jacobian=jacobian, lookahead=True)
    ran = torch.arange(ref.history_accepted.shape[0])[:, None] < ref.iterations
    assert (ran & ~ref.history_accepted).any()  # rejected steps (a wasted look-ahead Jacobian) are covered
    torch.testing.assert_close(res.history_cost, ref.history_cost, rtol=1e-10, atol=1e-14)
    torch.testing.assert_close(res.x, ref.x, rtol=1e-10, atol=1e-12)
    assert (res.status == ref.status).all() and (res.iterations == ref.iterations).all()
    assert res.n_residual_evals == 1 and res.n_jacobian_evals == int(res.iterations.max()) + 1


# --- Jacobians ------------------------------------------------------------------------------------------------------


def test_analytic_jacobian_equals_torch_func_jacobians():
    from hands.fitting.lm import _jacobian_forward, _jacobian_reverse

    t, y, _ = exp_data(b=4)
    x = torch.randn(4, 3, dtype=D, generator=torch.Generator().manual_seed(3))
    want = exp_jacobian(t)(x)
    fwd = _jacobian_forward(exp_residual(t, y), x, torch.arange(3), None)
    rev = _jacobian_reverse(exp_residual(t, y), x, t.numel(), None)
    torch.testing.assert_close(fwd, want, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(rev, want, rtol=1e-12, atol=1e-12)
    # only the requested columns are filled (fixed parameters): the others are exactly 0
    part = _jacobian_forward(exp_residual(t, y), x, torch.tensor([0, 2]), 1)
    torch.testing.assert_close(part[:, :, [0, 2]], want[:, :, [0, 2]], rtol=1e-12, atol=1e-12)
    assert (part[:, :, 1] == 0).all()


def test_central_differences_close_to_analytic_jacobian():
    from hands.fitting import color_columns
    from hands.fitting.lm import _jacobian_central, _jacobian_forward

    t, y, _ = exp_data(b=4)
    x = torch.randn(4, 3, dtype=D, generator=torch.Generator().manual_seed(3))
    want = exp_jacobian(t)(x)
    got = _jacobian_central(exp_residual(t, y), x, torch.arange(3), 6e-6, None)
    torch.testing.assert_close(got, want, rtol=1e-8, atol=1e-8)
    got32 = _jacobian_central(exp_residual(t.float(), y.float()), x.float(), torch.arange(3), 4.9e-3, None)
    torch.testing.assert_close(got32.double(), want, rtol=1e-3, atol=1e-3)
    fn, sparsity = separable_problem()  # coloured directions
    x = torch.randn(2, 6, dtype=D, generator=torch.Generator().manual_seed(4))
    colors = torch.tensor(color_columns(sparsity))
    got = _jacobian_central(fn, x, torch.arange(6), 6e-6, None, sparsity, colors)
    torch.testing.assert_close(got, _jacobian_forward(fn, x, torch.arange(6), None), rtol=1e-8, atol=1e-8)


def test_rigid_jacobian_by_torch_func_matches_autograd():
    from hands.fitting.lm import _jacobian_forward

    p, q, _, _ = rigid_data()
    fn = rigid_residual(p, q)
    x = torch.tensor([[0.3, -0.2, 0.5, 0.1, 0.0, -0.1], [1.0, 0.5, -0.5, 0.0, 1.0, 2.0]], dtype=D)
    jac = _jacobian_forward(fn, x, torch.arange(6), None)
    for i in range(2):
        ref = torch.autograd.functional.jacobian(lambda xi, i=i: fn(torch.cat([x[:i], xi[None], x[i + 1 :]]))[i], x[i])
        torch.testing.assert_close(jac[i], ref, rtol=1e-12, atol=1e-12)


def separable_problem():
    """Two independent exponential fits in one problem (P = 6) plus one row coupling their offsets c."""
    t, y, _ = exp_data(b=4)

    def fn(x):
        a = exp_residual(t, y[:2])(x[:, :3])
        b = exp_residual(t, y[2:])(x[:, 3:])
        return torch.cat([a, b, (x[:, 2:3] - x[:, 5:6])], dim=1)

    n = t.numel()
    sparsity = torch.zeros(2 * n + 1, 6, dtype=torch.bool)
    sparsity[:n, :3] = sparsity[n : 2 * n, 3:] = True
    sparsity[-1, [2, 5]] = True
    return fn, sparsity


def test_sparse_forward_jacobian_equals_dense():
    from hands.fitting import color_columns
    from hands.fitting.lm import _jacobian_forward

    fn, sparsity = separable_problem()
    colors = color_columns(sparsity)
    assert max(colors) + 1 == 4  # (a1, a2), (k1, k2), c1, c2: 4 tangents instead of 6
    for c in set(colors):  # columns of one colour share no row
        assert (sparsity[:, [p for p in range(6) if colors[p] == c]].sum(1) <= 1).all()
    x = torch.randn(2, 6, dtype=D, generator=torch.Generator().manual_seed(2))
    dense = _jacobian_forward(fn, x, torch.arange(6), None)
    sparse = _jacobian_forward(fn, x, torch.arange(6), None, sparsity, torch.tensor(colors))
    torch.testing.assert_close(sparse, dense, rtol=0, atol=0)
    assert ((dense != 0) <= sparsity).all()  # the pattern is right
    x0 = torch.tensor([1.0, -1.0, 0.0] * 2, dtype=D).expand(2, 6)
    ref = solve(fn, x0, iterations=50, **TIGHT)
    res = solve(fn, x0, iterations=50, jac_sparsity=sparsity, fixed=torch.tensor([0, 0, 0, 1, 0, 0], dtype=bool))
    assert (res.x[:, 3] == 1.0).all()
    res = solve(fn, x0, iterations=50, jac_sparsity=sparsity, **TIGHT)
    torch.testing.assert_close(res.x, ref.x, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="jac_sparsity must be"):
        solve(fn, x0, jac_sparsity=sparsity[:-1])


# --- batching, masks, weights, robustness ---------------------------------------------------------------------------


def test_batch_has_no_cross_talk():
    """An easy (quadratic) and a hard (Rosenbrock from far) problem: batched == each solved alone."""

    def mixed(easy):  # easy: (B,) bool, which problems are the quadratic one
        def fn(x):
            quad = torch.stack([x[:, 0] - 3.0, 2.0 * (x[:, 1] + 1.0)], dim=1)
            return torch.where(easy[:, None], quad, rosenbrock(x))

        return fn

    easy = torch.tensor([True, False])
    x0 = torch.tensor([[0.0, 0.0], [-1.2, 1.0]], dtype=D)
    both = solve(mixed(easy), x0, iterations=60)
    assert both.converged.all()
    assert both.iterations[0] < both.iterations[1]  # the easy one stopped early ...
    for i in range(2):
        alone = solve(mixed(easy[i : i + 1]), x0[i : i + 1], iterations=60)
        torch.testing.assert_close(both.x[i : i + 1], alone.x, rtol=0, atol=1e-13)
        assert both.iterations[i] == alone.iterations[0]
        n = alone.history_cost.shape[0]
        torch.testing.assert_close(both.history_cost[:n, i], alone.history_cost[:, 0], rtol=0, atol=1e-13)
    # ... and stayed frozen while the other iterated
    k = int(both.iterations[0])
    assert (both.history_cost[k:, 0] == both.history_cost[k, 0]).all()
    torch.testing.assert_close(both.x[0], torch.tensor([3.0, -1.0], dtype=D), rtol=0, atol=1e-12)


def test_fixed_parameters_stay_fixed_and_the_rest_is_optimal():
    t, y, _ = exp_data(b=2)
    x0 = torch.tensor([[1.0, -1.0, 0.25], [1.5, -0.5, 0.0]], dtype=D)
    fixed = torch.tensor([[False, False, True], [True, False, False]])
    res = solve(exp_residual(t, y), x0, iterations=200, fixed=fixed, **TIGHT)
    assert (res.x[fixed] == x0[fixed]).all()
    # reduced problems solved by scipy
    ref0 = scipy_lm(lambda v: v[0] * np.exp(v[1] * t.numpy()) + 0.25 - y[0].numpy(), np.array([1.0, -1.0]))
    ref1 = scipy_lm(lambda v: 1.5 * np.exp(v[0] * t.numpy()) + v[1] - y[1].numpy(), np.array([-0.5, 0.0]))
    np.testing.assert_allclose(res.x[0, :2].numpy(), ref0.x, rtol=1e-7)
    np.testing.assert_allclose(res.x[1, 1:].numpy(), ref1.x, rtol=1e-7, atol=1e-9)
    # everything fixed: nothing moves, the problems are stationary
    res = solve(exp_residual(t, y), x0, fixed=torch.ones(3, dtype=torch.bool))
    assert (res.x == x0).all() and (res.status == 1).all()
    # a (P,) mask applies to every problem
    res = solve(exp_residual(t, y), x0, iterations=20, fixed=torch.tensor([False, True, False]))
    assert (res.x[:, 1] == x0[:, 1]).all() and (res.x[:, [0, 2]] != x0[:, [0, 2]]).all()


def test_weights_equal_scaled_residuals():
    t, y, _ = exp_data(b=2)
    w = torch.rand(2, t.numel(), dtype=D, generator=torch.Generator().manual_seed(5)) + 0.1
    w[:, :5] = 0.0  # zero weight = residual ignored
    fn = exp_residual(t, y)
    x0 = torch.tensor([1.0, -1.0, 0.0], dtype=D).expand(2, 3)
    res = solve(fn, x0, iterations=100, weights=w, jacobian=exp_jacobian(t), **TIGHT)
    for i in range(2):
        sw = np.sqrt(w[i].numpy())
        ref = scipy_lm(
            lambda x, i=i, sw=sw: sw * (x[0] * np.exp(x[1] * t.numpy()) + x[2] - y[i].numpy()), x0[i].numpy()
        )
        np.testing.assert_allclose(res.x[i].numpy(), ref.x, rtol=1e-7, atol=1e-9)
        assert res.cost[i].item() == pytest.approx(ref.cost, rel=1e-10)


def test_cost_never_increases_and_rejections_happen():
    x0 = torch.tensor([[-1.2, 1.0], [-3.0, 8.0], [4.0, -4.0]], dtype=D)
    res = solve(rosenbrock, x0, iterations=80, damping=1e-6)  # tiny initial damping: early steps overshoot
    assert (res.history_cost[1:] <= res.history_cost[:-1]).all()
    ran = torch.arange(res.history_accepted.shape[0])[:, None] < res.iterations  # not yet converged
    rejected = ran & ~res.history_accepted
    assert rejected.any()
    assert (res.history_cost[1:][rejected] == res.history_cost[:-1][rejected]).all()
    assert (res.history_damping[1:][rejected] > res.history_damping[:-1][rejected]).all()
    assert res.converged.all() and (res.x - 1.0).abs().max() < 1e-8


def test_non_finite_trial_points_are_rejected():
    # sqrt is NaN for x < 0; the undamped Gauss-Newton step from x = 100 (x - 2 r / J = -60) overshoots past 0
    nan_trials = []

    def fn(x):
        r = torch.cat([torch.sqrt(x) - 2.0, 1e-3 * (x - 100.0)], dim=1)
        nan_trials.append(bool(torch.isnan(r).any()))
        return r

    res = solve(fn, torch.tensor([[100.0]], dtype=D), iterations=100, damping=1e-9, **TIGHT)
    assert any(nan_trials) and not res.history_accepted[0, 0]
    assert torch.isfinite(res.history_cost).all() and res.converged.all()
    ref = scipy_lm(lambda v: np.array([np.sqrt(max(v[0], 0.0)) - 2.0, 1e-3 * (v[0] - 100.0)]), np.array([3.0]))
    np.testing.assert_allclose(res.x[0].numpy(), ref.x, rtol=1e-8)


def test_parameter_without_influence_does_not_break_the_solve():
    def fn(x):  # x[:, 1] has no effect: a zero Jacobian column
        return torch.stack([x[:, 0] - 2.0, 3.0 * (x[:, 0] ** 2 - 4.0)], dim=1)

    x0 = torch.tensor([[1.0, 7.0]], dtype=D)
    for mode in ("marquardt", "levenberg"):
        res = solve(fn, x0, iterations=30, mode=mode)
        assert res.x[0, 1] == 7.0
        assert abs(res.x[0, 0].item() - 2.0) < 1e-10


def test_singular_normal_equations_raise_the_damping_and_recover():
    def fn(x):  # only x0 + x1 matters: J^T J is singular, and with lambda = 1e-20 so is J^T J + lambda D
        s = x[:, :1] + x[:, 1:]
        return torch.cat([s - 3.0, 2.0 * (s**2 - 9.0)], dim=1)

    x0 = torch.tensor([[0.5, 0.5], [1.0, 0.0]], dtype=D)
    res = solve(fn, x0, iterations=40, damping=1e-20)
    assert (res.history_damping[1] > 1e-16).all()  # Cholesky failed, lambda was raised x10 until it worked
    torch.testing.assert_close(res.x.sum(1), torch.full((2,), 3.0, dtype=D), rtol=0, atol=1e-12)
    torch.testing.assert_close(res.x[:, 0] - res.x[:, 1], x0[:, 0] - x0[:, 1])  # no motion along the null space
    # on a linear problem every step is accepted with rho = 1, and Nielsen's 1/3 decrease meets the floor
    res = solve(lambda x: 2.0 * x - 3.0, x0, iterations=3, damping=1e-3, min_damping=1e-3)
    assert res.history_accepted.all() and (res.history_damping == 1e-3).all()


def test_float32_close_to_float64():
    t, y, _ = exp_data(b=2)
    x0 = torch.tensor([1.0, -1.0, 0.0], dtype=D).expand(2, 3)
    ref = solve(exp_residual(t, y), x0, iterations=50)
    res = solve(exp_residual(t.float(), y.float()), x0.float(), iterations=50)
    assert res.x.dtype == torch.float32 and res.cost.dtype == torch.float32
    torch.testing.assert_close(res.x.double(), ref.x, rtol=1e-3, atol=1e-4)


def test_gtol_and_zero_iterations():
    x0 = torch.tensor([[1.0, 1.0], [-1.2, 1.0]], dtype=D)
    res = solve(rosenbrock, x0, iterations=5, gtol=1e-12)
    assert res.status.tolist()[0] == 1 and res.iterations[0] == 0  # already at the optimum
    assert res.status[1] == 0 and res.iterations[1] == 5 and not res.converged[1]
    zero = solve(rosenbrock, x0, iterations=0)
    assert (zero.x == x0).all() and zero.history_cost.shape == (1, 2) and zero.history_accepted.shape == (0, 2)


def test_x0_is_not_modified_and_result_is_detached():
    x0 = torch.tensor([[-1.2, 1.0]], dtype=D, requires_grad=True)
    keep = x0.detach().clone()
    res = solve(rosenbrock, x0, iterations=5)
    assert (x0.detach() == keep).all() and not res.x.requires_grad


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"x0": torch.zeros(3, dtype=D)}, "x0 must be a"),
        ({"x0": torch.zeros(2, 2, dtype=torch.long)}, "float32 or float64"),
        ({"mode": "gauss"}, "mode must be one of"),
        ({"jacobian": "centered"}, "jacobian must be one of"),
        ({"jacobian": "central", "fd_step": 0.0}, "fd_step must be > 0"),
        ({"iterations": -1}, "iterations must be"),
        ({"damping": 0.0}, "damping"),
        ({"damping": 1e-3, "min_damping": 1e-2}, "min_damping <= damping"),
        ({"fixed": torch.zeros(3, dtype=torch.bool)}, "fixed must be"),
        ({"fixed": torch.zeros(2)}, "bool mask"),
        ({"weights": torch.ones(3, dtype=D)}, "weights must be"),
        ({"weights": -torch.ones(2, dtype=D)}, ">= 0"),
        ({"jacobian": lambda x: torch.zeros(2, 2, dtype=D)}, "jacobian must return"),
        ({"residual_fn": lambda x: x[0]}, r"must return \(B, R\)"),
        ({"residual_fn": lambda x: x.float()}, "expected x0's dtype"),
        ({"residual_fn": lambda x: x.numpy()}, "must return a torch.Tensor"),
        ({"residual_fn": lambda x: x / 0.0}, "not finite at x0"),
    ],
)
def test_bad_input_is_one_line_value_error(kwargs, match):
    args = {"residual_fn": rosenbrock, "x0": torch.zeros(2, 2, dtype=D), **kwargs}
    with pytest.raises(ValueError, match=match) as err:
        solve(args.pop("residual_fn"), args.pop("x0"), **args)
    assert "\n" not in str(err.value)


def test_import_hands_fitting_does_not_import_torch():
    code = "import sys, hands.fitting; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def _two_block_problem():
    """Two independent exponential fits (parameters 0-1 and 2-3) plus one row coupling them (x0 - x2)."""
    t = torch.linspace(0, 1, 12, dtype=torch.float64)
    true = torch.tensor([[2.0, -1.0, 0.5, 0.7], [1.0, 0.3, 1.5, -0.4]], dtype=torch.float64)
    y = torch.cat([true[:, :1] * torch.exp(true[:, 1:2] * t), true[:, 2:3] * torch.exp(true[:, 3:4] * t)], 1)

    def fn(x):
        a = x[:, :1] * torch.exp(x[:, 1:2] * t)
        b = x[:, 2:3] * torch.exp(x[:, 3:4] * t)
        return torch.cat([a, b, 0.1 * (x[:, :1] - x[:, 2:3])], 1) - torch.cat(
            [y, 0.1 * (true[:, :1] - true[:, 2:3])], 1
        )

    def block(x):
        from hands.fitting import BlockJacobian

        e1, e2 = torch.exp(x[:, 1:2] * t), torch.exp(x[:, 3:4] * t)
        blocks = torch.stack(
            [torch.stack([e1, x[:, :1] * t * e1], -1), torch.stack([e2, x[:, 2:3] * t * e2], -1)], 1
        )  # (B, 2, 12, 2)
        dense = torch.zeros(x.shape[0], 1, 4, dtype=x.dtype)
        dense[:, 0, 0], dense[:, 0, 2] = 0.1, -0.1
        rows = torch.arange(24).reshape(2, 12)
        return BlockJacobian(blocks, rows, dense, torch.tensor([24]))

    return fn, block, true


def test_block_jacobian_is_the_dense_jacobian_and_solves_like_it():
    from hands.fitting.lm import _normal

    fn, block, true = _two_block_problem()
    x = true + 0.1
    ref = torch.func.jacfwd(fn)(x)[torch.arange(2), :, torch.arange(2)]  # (B, R, P)
    jb = block(x)
    assert jb.shape == tuple(ref.shape)
    torch.testing.assert_close(jb.to_dense(), ref, rtol=0, atol=1e-12)
    r = fn(x)
    for got, want in zip(jb.normal(r), _normal(ref, r), strict=True):
        torch.testing.assert_close(got, want, rtol=0, atol=1e-12)
    x0 = true + torch.tensor([0.3, -0.2, -0.2, 0.3], dtype=torch.float64)
    a = solve(fn, x0, jacobian=block, iterations=30)
    b = solve(fn, x0, jacobian="forward", iterations=30)
    torch.testing.assert_close(a.x, b.x, rtol=0, atol=1e-9)
    torch.testing.assert_close(a.x, true, rtol=0, atol=1e-6)

    def with_residual(xx):
        return block(xx), fn(xx)

    with_residual.returns_residual = True
    c = solve(fn, x0, jacobian=with_residual, iterations=30, lookahead=True)
    torch.testing.assert_close(c.x, a.x, rtol=0, atol=1e-9)
    # every residual came with its Jacobian, the starting one too
    assert c.n_residual_evals == 0 and c.n_jacobian_evals == int(c.iterations.max()) + 1
    assert float(c.history_cost[0, 0]) == pytest.approx(0.5 * float((fn(x0) ** 2).sum(1)[0]), rel=1e-12)
    d = solve(fn, x0, jacobian=with_residual, iterations=30, lookahead=False)  # residual_fn for every trial
    torch.testing.assert_close(d.x, a.x, rtol=0, atol=1e-9)
    assert d.n_residual_evals >= 2

    def not_a_pair(xx):
        return block(xx)

    not_a_pair.returns_residual = True
    with pytest.raises(ValueError, match=r"must return \(J, r\)"):
        solve(fn, x0, jacobian=not_a_pair, iterations=2, lookahead=True)
    with pytest.raises(ValueError, match="BlockJacobian"):
        solve(fn, x0, jacobian=block, iterations=2, weights=torch.ones(25, dtype=torch.float64))
