"""The LM loop's compiled bookkeeping (hands.fitting._compiled) against its torch formulation: same iterates."""

import pytest
import torch

from hands.fitting import _compiled, lm, solve

pytestmark = pytest.mark.skipif(not _compiled.AVAILABLE, reason="numba missing")
D = torch.float64


def rosenbrock(x):
    return torch.stack([10.0 * (x[:, 1] - x[:, 0] ** 2), 1.0 - x[:, 0]], dim=1)


def exp_problem(dtype=D):
    g = torch.Generator().manual_seed(0)
    t = torch.linspace(0.0, 2.0, 25, dtype=D)
    true = torch.tensor([[2.0, -1.0, 0.3], [0.5, -0.4, -0.2], [1.2, -2.0, 0.1]], dtype=D)
    y = true[:, :1] * torch.exp(true[:, 1:2] * t) + true[:, 2:] + 0.02 * torch.randn(3, 25, generator=g, dtype=D)
    t, y = t.to(dtype), y.to(dtype)
    return (lambda x: x[:, :1] * torch.exp(x[:, 1:2] * t) + x[:, 2:] - y), torch.tensor(
        [1.0, -1.0, 0.0], dtype=dtype
    ).expand(3, 3)


def singular(x):  # only x0 + x1 matters: Cholesky fails at a tiny damping, which is raised x10 until it works
    s = x[:, :1] + x[:, 1:]
    return torch.cat([s - 3.0, 2.0 * (s**2 - 9.0)], dim=1)


def sqrt_problem(x):  # NaN trial points for x < 0
    return torch.cat([torch.sqrt(x) - 2.0, 1e-3 * (x - 100.0)], dim=1)


def block_problem():
    """Two 2-parameter blocks with their own residuals and one coupling row, as a BlockJacobian."""
    g = torch.Generator().manual_seed(3)
    y = torch.randn(4, 6, generator=g, dtype=D)

    def fn(x):
        a = torch.stack([x[:, 0] ** 2 - y[:, 0], x[:, 0] * x[:, 1] - y[:, 1], x[:, 1] - y[:, 2]], 1)
        b = torch.stack([x[:, 2] ** 2 - y[:, 3], x[:, 2] * x[:, 3] - y[:, 4], x[:, 3] - y[:, 5]], 1)
        return torch.cat([a, b, (x[:, 0] - x[:, 2])[:, None]], 1)

    def jac(x):
        z, o = torch.zeros_like(x[:, 0]), torch.ones_like(x[:, 0])
        ja = torch.stack(
            [torch.stack([2 * x[:, 0], z], -1), torch.stack([x[:, 1], x[:, 0]], -1), torch.stack([z, o], -1)], 1
        )
        jb = torch.stack(
            [torch.stack([2 * x[:, 2], z], -1), torch.stack([x[:, 3], x[:, 2]], -1), torch.stack([z, o], -1)], 1
        )
        dense = torch.stack([o, z, -o, z], -1)[:, None]
        out = lm.BlockJacobian(torch.stack([ja, jb], 1), torch.arange(6).reshape(2, 3), dense, torch.tensor([6]))
        return out, fn(x)

    jac.returns_residual = True
    return fn, jac, torch.full((4, 4), 1.5, dtype=D)


CASES = {
    "rosenbrock_rejections": lambda: (rosenbrock, torch.tensor([[-1.2, 1.0], [-3.0, 8.0], [4.0, -4.0]], dtype=D),
                                      {"iterations": 60, "damping": 1e-6}),
    "exp_marquardt_fixed": lambda: (*exp_problem(), {"iterations": 30, "fixed": torch.tensor([False, False, True])}),
    "exp_levenberg_weights": lambda: (*exp_problem(), {"iterations": 30, "mode": "levenberg",
                                                       "weights": torch.linspace(0.5, 2.0, 25, dtype=D)}),
    "exp_float32": lambda: (*exp_problem(torch.float32), {"iterations": 30}),
    "singular_retries": lambda: (singular, torch.tensor([[0.5, 0.5], [1.0, 0.0]], dtype=D),
                                 {"iterations": 40, "damping": 1e-20}),
    "non_finite_trials": lambda: (sqrt_problem, torch.tensor([[100.0]], dtype=D),
                                  {"iterations": 60, "damping": 1e-9, "ftol": 1e-15, "xtol": 1e-15}),
    "stops": lambda: (rosenbrock, torch.tensor([[1.0, 1.0], [-1.2, 1.0], [0.9, 0.8]], dtype=D),
                      {"iterations": 100, "gtol": 1e-10, "ftol": 1e-12, "xtol": 1e-12}),
}  # fmt: skip


def _both(monkeypatch, fn, x0, **kw):
    fast = solve(fn, x0, **kw)
    with monkeypatch.context() as m:
        m.setattr(lm, "_COMPILED", False)
        ref = solve(fn, x0, **kw)
    return fast, ref


def _same(fast, ref, tol):
    """The same decisions and iterates; from a problem's first accepted step that lowers the cost by less than
    ``1e-6`` relative on, the gain ratio (hence the damping) is rounding noise and is not compared."""
    assert fast.x.dtype == ref.x.dtype and fast.cost.dtype == ref.cost.dtype
    scale = float(ref.x.abs().max()) + 1.0
    torch.testing.assert_close(fast.x, ref.x, rtol=0, atol=tol * scale)
    torch.testing.assert_close(fast.cost, ref.cost, rtol=tol, atol=tol * 1e-3)
    if fast.x.dtype == torch.float32:
        return  # float32: near the optimum the accept decisions themselves are rounding noise
    assert torch.equal(fast.history_accepted, ref.history_accepted)
    assert torch.equal(fast.status, ref.status) and torch.equal(fast.iterations, ref.iterations)
    torch.testing.assert_close(fast.history_cost, ref.history_cost, rtol=tol, atol=tol * 1e-3)
    hc = ref.history_cost
    stall = ref.history_accepted & ((hc[:-1] - hc[1:]) <= 1e-6 * hc[:-1])  # (N, B) accepted, barely moving
    moving = (~stall).to(torch.int64).cumprod(0).bool()  # before each problem's first such step
    assert bool(moving.any())
    torch.testing.assert_close(fast.history_damping[1:][moving], ref.history_damping[1:][moving], rtol=1e-6, atol=0)


@pytest.mark.parametrize("case", sorted(CASES))
def test_compiled_loop_takes_the_torch_loops_steps(monkeypatch, case):
    fn, x0, kw = CASES[case]()
    assert lm._compiled_loop(x0)
    fast, ref = _both(monkeypatch, fn, x0, **kw)
    _same(fast, ref, 2e-3 if x0.dtype == torch.float32 else 1e-9)
    if case == "singular_retries":
        assert (fast.history_damping[1] > 1e-16).all()  # the retries did happen
    if case == "rosenbrock_rejections":
        assert not bool(fast.history_accepted.all())
    if case == "stops":
        assert bool(fast.converged.all())


@pytest.mark.parametrize("lookahead", [False, True])
def test_compiled_loop_with_a_block_jacobian(monkeypatch, lookahead):
    fn, jac, x0 = block_problem()
    fast, ref = _both(monkeypatch, fn, x0, jacobian=jac, iterations=15, lookahead=lookahead)
    _same(fast, ref, 1e-9)
    assert fast.n_residual_evals == ref.n_residual_evals and fast.n_jacobian_evals == ref.n_jacobian_evals


def test_history_is_a_record_not_a_view(monkeypatch):
    """The compiled loop updates cost and damping in place: each history row is its own copy."""
    fn, x0, kw = CASES["rosenbrock_rejections"]()
    res = solve(fn, x0, **kw)
    assert (res.history_cost[1:] <= res.history_cost[:-1]).all()
    assert not torch.equal(res.history_cost[0], res.history_cost[-1])
    assert torch.equal(res.history_cost[-1], res.cost) and torch.equal(res.history_damping[-1], res.damping)
    assert lm._compiled_loop(x0) and not lm._compiled_loop(x0.to("meta"))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compiled_block_normal_equations_equal_the_torch_ones(monkeypatch, dtype):
    g = torch.Generator().manual_seed(5)
    blocks = torch.randn(3, 2, 40, 7, generator=g, dtype=torch.float64)
    blocks[torch.rand(blocks.shape, generator=g) < 0.6] = 0.0  # sparse rows, as a hand model's
    dense = torch.randn(3, 4, 14, generator=g, dtype=torch.float64)
    dense[:, 1] = 0.0
    perm = torch.randperm(84, generator=g)
    jac = lm.BlockJacobian(blocks.to(dtype), perm[:80].reshape(2, 40), dense.to(dtype), perm[80:])
    r = torch.randn(3, 84, generator=g, dtype=torch.float64).to(dtype)
    a, gr = jac.normal(r)
    with monkeypatch.context() as m:
        m.setattr(lm, "_COMPILED", False)
        a_ref, g_ref = jac.normal(r)
    full = jac.to_dense().double()
    assert a.dtype == dtype and a.shape == (3, 14, 14) and gr.shape == (3, 14)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(a, a_ref, rtol=tol, atol=tol)
    torch.testing.assert_close(gr, g_ref, rtol=tol, atol=tol)
    torch.testing.assert_close(a.double(), full.transpose(1, 2) @ full, rtol=tol, atol=tol)
    torch.testing.assert_close(gr.double(), (full.transpose(1, 2) @ r.double()[..., None])[..., 0], rtol=tol, atol=tol)
