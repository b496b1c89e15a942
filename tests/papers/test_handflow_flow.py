"""The conditional GLOW of HandFlowNet and the A.10 pose heads (hands.papers.handflow.flow / .heads)."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from hands.papers.handflow.flow import ActNorm, AffineCoupling, ConditionalGlow, GlowBlock, LULinear
from hands.papers.handflow.heads import (
    VAE_KL_WEIGHT,
    DeterministicHead,
    DropoutHead,
    FlowHead,
    GaussianHead,
    VAEHead,
    make_head,
)

torch.set_num_threads(1)


def _perturb(module: nn.Module, scale: float = 0.3, seed: int = 0) -> nn.Module:
    """Move every parameter off its (often identity) init, so the maps under test are non-trivial."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(scale * torch.randn(p.shape, generator=g, dtype=p.dtype))
    return module.eval()


def _flow(dim: int = 5, cond_dim: int = 3, n_blocks: int = 2, hidden: int = 8, scale: float = 0.3, seed: int = 0):
    torch.manual_seed(seed)
    return _perturb(ConditionalGlow(dim, cond_dim, n_blocks, hidden).double(), scale, seed)


def _logdet_autograd(fn, z: torch.Tensor) -> torch.Tensor:
    """``log|det d fn / dz|`` per row of ``z (M, d)`` from the autograd Jacobian."""
    out = []
    for row in z:
        jac = torch.autograd.functional.jacobian(fn, row)
        out.append(torch.linalg.slogdet(jac)[1])
    return torch.stack(out)


# -- the flow -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("dim", [1, 2, 5])
def test_inverse_undoes_forward_and_log_dets_cancel(dim):
    flow = _flow(dim=dim)
    g = torch.Generator().manual_seed(1)
    z = torch.randn(7, 4, dim, generator=g, dtype=torch.float64)
    cond = torch.randn(7, 3, generator=g, dtype=torch.float64)
    x, ld = flow(z, cond)
    assert x.shape == (7, 4, dim) and ld.shape == (7, 4)
    assert (x - z).abs().max() > 1e-2  # a non-trivial map
    z_back, ld_inv = flow.inverse(x, cond)
    assert (z_back - z).abs().max() < 1e-6
    assert (ld + ld_inv).abs().max() < 1e-9
    # cond (B, n, c) gives the same as cond (B, c) repeated
    x_rep, _ = flow(z, cond[:, None].expand(7, 4, 3))
    assert torch.allclose(x_rep, x)


def test_log_det_of_each_layer_matches_autograd_jacobian():
    torch.manual_seed(0)
    d, c = 5, 3
    g = torch.Generator().manual_seed(2)
    z = torch.randn(4, d, generator=g, dtype=torch.float64)
    cond = torch.randn(4, c, generator=g, dtype=torch.float64)
    actnorm = _perturb(ActNorm(d).double())
    linear = _perturb(LULinear(d).double())
    coupling = _perturb(AffineCoupling(d, c, hidden=8).double(), scale=0.5)
    block = _perturb(GlowBlock(d, c, hidden=8).double())
    for name, layer, with_cond in [
        ("actnorm", actnorm, False),
        ("lu", linear, False),
        ("coupling", coupling, True),
        ("block", block, True),
    ]:
        for i in range(z.shape[0]):
            args = (cond[i : i + 1],) if with_cond else ()
            _, ld = layer(z[i : i + 1], *args)
            want = _logdet_autograd(lambda r, a=args, f=layer: f(r[None], *a)[0][0], z[i : i + 1])
            assert torch.allclose(ld, want, atol=1e-10), name
            # inverse direction: log|det d layer^-1 / dx| at x
            x = layer(z[i : i + 1], *args)[0]
            _, ld_inv = layer.inverse(x, *args)
            want_inv = _logdet_autograd(lambda r, a=args, f=layer: f.inverse(r[None], *a)[0][0], x)
            assert torch.allclose(ld_inv, want_inv, atol=1e-10), name
    assert coupling(z, cond)[1].abs().min() > 1e-3  # the coupling really scales


def test_log_det_of_the_whole_flow_matches_autograd_jacobian():
    flow = _flow(dim=4, cond_dim=3, n_blocks=3)
    g = torch.Generator().manual_seed(3)
    z = torch.randn(3, 4, generator=g, dtype=torch.float64)
    cond = torch.randn(3, 3, generator=g, dtype=torch.float64)
    _, ld = flow(z, cond)
    want = torch.stack(
        [_logdet_autograd(lambda r, i=i: flow(r[None], cond[i : i + 1])[0][0], z[i : i + 1])[0] for i in range(3)]
    )
    assert torch.allclose(ld, want, atol=1e-9)
    assert torch.allclose(flow.log_det_at(z, cond), ld)
    assert ld.std() > 1e-3  # the log-det depends on z (couplings are non-linear)


def test_lu_weight_is_the_product_of_its_factors_and_orthogonal_at_init():
    torch.manual_seed(0)
    lin = LULinear(6).double()
    w = lin.weight()
    assert torch.allclose(w @ w.T, torch.eye(6, dtype=torch.float64), atol=1e-5)  # built in float32
    assert abs(float(lin.log_abs_s.detach().sum())) < 1e-5  # |det| = 1 for an orthogonal init
    lower, upper = lin._lu()
    assert torch.equal(w, lin.perm @ lower @ upper)
    assert torch.equal(torch.diagonal(lower), torch.ones(6, dtype=torch.float64))
    assert torch.equal(lin.perm @ lin.perm.T, torch.eye(6, dtype=torch.float64))


def test_density_integrates_to_one_on_a_grid():
    cond1 = torch.tensor([[0.3, -0.2, 0.5]], dtype=torch.float64)
    flow1 = _flow(dim=1, scale=0.2)
    grid = torch.linspace(-30.0, 30.0, 20001, dtype=torch.float64)[:, None]
    p = flow1.log_prob(grid[None], cond1).exp()[0]
    mass1 = torch.trapezoid(p, grid[:, 0])
    assert abs(float(mass1.detach()) - 1.0) < 1e-3

    flow2 = _flow(dim=2, scale=0.2, seed=1)
    axis = torch.linspace(-15.0, 15.0, 301, dtype=torch.float64)
    xx = torch.cartesian_prod(axis, axis)
    p2 = flow2.log_prob(xx[None], cond1).exp()[0]
    mass2 = float(p2.detach().sum()) * float(axis[1] - axis[0]) ** 2
    assert abs(mass2 - 1.0) < 1e-2


def test_log_prob_of_an_affine_flow_is_the_gaussian_of_its_affine_map():
    """With zero coupling outputs the flow is x = A z + b: p(x) must be N(b, A A^T)."""
    torch.manual_seed(0)
    flow = ConditionalGlow(3, 2, n_blocks=2, hidden=8).double().eval()
    with torch.no_grad():
        for block in flow.blocks:
            block.actnorm.log_scale.normal_(0.0, 0.4)
            block.actnorm.bias.normal_(0.0, 1.0)
            block.linear.log_abs_s.normal_(0.0, 0.3)
            block.linear.lower.normal_(0.0, 0.3)
    cond = torch.randn(5, 2, dtype=torch.float64)
    b = flow.mode(cond)
    eye = torch.eye(3, dtype=torch.float64)
    a = flow(eye[None].expand(5, 3, 3), cond)[0] - b[:, None]  # rows A e_i = columns of A
    a = a.transpose(1, 2)
    x = torch.randn(5, 3, dtype=torch.float64) * 2
    want = torch.distributions.MultivariateNormal(b, covariance_matrix=a @ a.transpose(1, 2)).log_prob(x)
    assert torch.allclose(flow.log_prob(x, cond), want, atol=1e-9)


def test_mode_is_forward_at_zero_and_samples_have_their_shapes():
    flow = _flow()
    cond = torch.randn(4, 3, dtype=torch.float64)
    assert torch.equal(flow.mode(cond), flow(torch.zeros(4, 5, dtype=torch.float64), cond)[0])
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    s = flow.sample(cond, 6, generator=g1)
    assert s.shape == (4, 6, 5) and s.dtype == torch.float64
    x, z, ld = flow.sample_with_log_det(cond, 6, generator=g2)
    assert torch.equal(x, s) and z.shape == (4, 6, 5) and ld.shape == (4, 6)
    assert torch.allclose(flow.inverse(x, cond)[0], z)


def test_actnorm_data_dependent_init_normalises_the_first_batch_only():
    torch.manual_seed(0)
    flow = ConditionalGlow(3, 2, n_blocks=2, hidden=8).double()
    x = torch.randn(64, 3, dtype=torch.float64) * torch.tensor([2.0, 0.5, 4.0], dtype=torch.float64) + 3.0
    cond = torch.randn(64, 2, dtype=torch.float64)
    flow.eval()
    flow.log_prob(x, cond)  # eval: no init
    assert not bool(flow.blocks[-1].actnorm.initialized)
    flow.initialize(x, cond)
    last = flow.blocks[-1].actnorm  # nearest the data
    h, _ = last.inverse(x)
    assert torch.allclose(h.mean(0), torch.zeros(3, dtype=torch.float64), atol=1e-9)
    assert torch.allclose(h.std(0, unbiased=False), torch.ones(3, dtype=torch.float64), atol=1e-9)
    assert all(bool(b.actnorm.initialized) for b in flow.blocks)
    assert not flow.training  # mode restored
    before = [p.clone() for p in flow.parameters()]
    flow.train()
    flow.log_prob(x * 10.0, cond)  # later training batches do not re-initialise
    assert all(torch.equal(a, b) for a, b in zip(before, flow.parameters(), strict=True))
    # a batch of one: no division by a zero std
    single = ActNorm(2).double().train()
    single.inverse(torch.tensor([[1.0, 2.0]], dtype=torch.float64))
    assert torch.equal(single.log_scale.detach(), torch.zeros(2, dtype=torch.float64))


def test_first_training_step_may_sample_before_the_actnorm_init():
    """A step that runs the mode before the NLL (which initialises ActNorm in place) still back-propagates."""
    torch.manual_seed(0)
    flow = ConditionalGlow(3, 2, n_blocks=2, hidden=8).double().train()
    cond = torch.randn(8, 2, dtype=torch.float64, requires_grad=True)
    x = torch.randn(8, 4, 3, dtype=torch.float64) + 5.0
    mode = flow.mode(cond)
    nll = -flow.log_prob(x, cond)
    assert all(bool(b.actnorm.initialized) for b in flow.blocks)
    (mode.square().sum() + nll.mean()).backward()
    assert cond.grad is not None and torch.isfinite(cond.grad).all()


def test_training_by_nll_recovers_a_conditional_gaussian():
    torch.manual_seed(0)
    flow = ConditionalGlow(2, 1, n_blocks=2, hidden=32)
    opt = torch.optim.Adam(flow.parameters(), lr=1e-2)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 1 - i / 300)  # linear decay to 0

    def draw(v):
        eps = torch.randn(v.shape[0], 2)
        mean = torch.cat([1.0 + 2.0 * v, -v], dim=1)
        std = torch.cat([0.2 + 0.15 * (v + 1.0), torch.full_like(v, 0.3)], dim=1)
        return mean + std * eps, mean, std

    flow.train()
    for _ in range(300):
        v = torch.rand(256, 1) * 2 - 1
        x, _, _ = draw(v)
        loss = -flow.log_prob(x, v).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    flow.eval()
    with torch.no_grad():
        v = torch.tensor([[-0.5], [0.6]])
        s = flow.sample(v, 4000, generator=torch.Generator().manual_seed(0))
        _, mean, std = draw(v)
        assert (s.mean(1) - mean).abs().max() < 0.04
        assert ((s.std(1) / std) - 1).abs().max() < 0.1
        assert (flow.mode(v) - mean).abs().max() < 0.05  # the mode of a Gaussian is its mean


def test_detmag_gradient_stops_at_a_detached_cond():
    flow = _flow(dim=4, cond_dim=3)
    encoder = nn.Linear(6, 3).double()
    inp = torch.randn(5, 6, dtype=torch.float64)
    z = torch.randn(5, 2, 4, dtype=torch.float64)

    (-flow.log_det_at(z, encoder(inp).detach())).mean().backward()  # L_DetMag, Eq. 6.5
    assert encoder.weight.grad is None
    assert sum(float(p.grad.abs().sum()) for p in flow.parameters() if p.grad is not None) > 0

    flow.zero_grad()
    (-flow.log_det_at(z, encoder(inp))).mean().backward()  # without detach it does reach the encoder
    assert encoder.weight.grad.abs().sum() > 0

    head = FlowHead(4, 3, n_blocks=2, hidden=8).double()
    _perturb(head)
    encoder.zero_grad()
    terms = head.loss_terms(encoder(inp), torch.randn(5, 3, 4, dtype=torch.float64))
    terms["detmag"].sum().backward(retain_graph=True)
    assert encoder.weight.grad is None or encoder.weight.grad.abs().sum() == 0
    terms["nll"].sum().backward()  # the NLL does train the encoder
    assert encoder.weight.grad.abs().sum() > 0


def test_dropout_is_settable_and_only_on_where_asked():
    torch.manual_seed(0)
    flow = _perturb(ConditionalGlow(3, 2, n_blocks=2, hidden=16, dropout=0.3).double())
    cond = torch.randn(4, 2, dtype=torch.float64)
    assert torch.equal(flow.mode(cond), flow.mode(cond))  # eval: off
    with flow.dropout_as(0.5):
        assert all(m.p == 0.5 and m.at_inference for m in flow.dropout_layers())
        assert not torch.equal(flow.mode(cond), flow.mode(cond))
    assert all(m.p == 0.3 and not m.at_inference for m in flow.dropout_layers())
    with pytest.raises(ValueError, match="dropout"):
        flow.set_dropout(1.0)


def test_bad_input_is_one_clear_value_error():
    with pytest.raises(ValueError, match="dim must be a positive integer"):
        ConditionalGlow(0, 3)
    with pytest.raises(ValueError, match="dropout"):
        ConditionalGlow(3, 3, dropout=1.5)
    flow = ConditionalGlow(3, 2, n_blocks=1, hidden=4)
    with pytest.raises(ValueError, match=r"z must be \(B, 3\)"):
        flow(torch.zeros(2, 4), torch.zeros(2, 2))
    with pytest.raises(ValueError, match="cond must be"):
        flow(torch.zeros(2, 3), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="does not match"):
        flow(torch.zeros(2, 5, 3), torch.zeros(2, 4, 2))
    with pytest.raises(ValueError, match="n must be"):
        flow.sample(torch.zeros(2, 2), 0)
    with pytest.raises(ValueError, match="unknown head"):
        make_head("nope", 3, 2)
    with pytest.raises(ValueError, match="sample_from"):
        VAEHead(3, 2, sample_from="both")
    with pytest.raises(ValueError, match=r"cond must be \(B, 2\)"):
        FlowHead(3, 2, n_blocks=1, hidden=4).mode(torch.zeros(2, 5))


# -- the heads ------------------------------------------------------------------------------------------------
HEAD_NAMES = ["flow", "gaussian", "vae", "mc_dropout", "deterministic_flow", "deterministic_mlp"]
EXPECTED_TERMS = {
    "flow": {"nll", "detmag"},
    "gaussian": {"nll", "detmag"},
    "vae": {"kl"},
    "mc_dropout": set(),
    "deterministic_flow": set(),
    "deterministic_mlp": set(),
}


def _head(name: str, dim: int = 4, cond_dim: int = 3):
    torch.manual_seed(0)
    kwargs = {"latent_dim": 5} if name == "vae" else {}
    return _perturb(make_head(name, dim, cond_dim, n_blocks=2, hidden=8, **kwargs).double())


@pytest.mark.parametrize("name", HEAD_NAMES)
def test_every_head_has_the_documented_shapes(name):
    head = _head(name)
    cond = torch.randn(3, 3, dtype=torch.float64)
    s1 = head.sample(cond, 7, generator=torch.Generator().manual_seed(4))
    s2 = head.sample(cond, 7, generator=torch.Generator().manual_seed(4))
    assert s1.shape == (3, 7, 4) and torch.equal(s1, s2)  # reproducible from a generator
    assert head.mode(cond).shape == (3, 4)
    ann = torch.randn(3, 2, 4, dtype=torch.float64)
    nll = head.nll(ann, cond)
    ld = head.log_det_at(torch.randn(3, 7, 4, dtype=torch.float64), cond)
    if name in ("flow", "gaussian"):
        assert nll.shape == (3, 2) and head.nll(ann[:, 0], cond).shape == (3,)
        assert ld.shape == (3, 7)
    else:
        assert nll is None and ld is None
    terms = head.loss_terms(cond, ann, valid=torch.tensor([[True, False]] * 3))
    assert set(terms) == EXPECTED_TERMS[name]
    assert all(t.shape == (3,) and torch.isfinite(t).all() for t in terms.values())
    if "nll" in terms:
        assert torch.allclose(terms["nll"], nll[:, 0])  # the mean over the valid annotation only
    # samples are differentiable (the sample losses train the head and the encoder)
    c = cond.clone().requires_grad_(True)
    head.train()
    head.sample(c, 2).sum().backward()
    assert c.grad is not None and c.grad.abs().sum() > 0


@pytest.mark.parametrize("name", HEAD_NAMES)
def test_initialize_puts_a_fresh_heads_mode_at_the_data_mean(name):
    torch.manual_seed(0)
    kwargs = {"latent_dim": 5} if name == "vae" else {}
    head = make_head(name, 4, 3, n_blocks=2, hidden=8, **kwargs).double()
    cond = torch.randn(16, 3, dtype=torch.float64)
    scale = torch.tensor([0.5, 1.0, 2.0, 0.1], dtype=torch.float64)
    x = torch.randn(16, 3, 4, dtype=torch.float64) * scale + torch.tensor([1.0, 0.0, -2.0, 3.0], dtype=torch.float64)
    head.initialize(x, cond)
    head.eval()
    mean = x.reshape(-1, 4).mean(0)
    assert torch.allclose(head.mode(cond), mean.expand(16, 4), atol=1e-9)
    if name == "gaussian":
        std = x.reshape(-1, 4).std(0, unbiased=False)
        assert torch.allclose(head.mean_and_log_sigma(cond)[1], std.log().expand(16, 4), atol=1e-9)
    with pytest.raises(ValueError, match="x must be"):
        head.initialize(x[..., :3], cond)


@pytest.mark.parametrize("name", ["deterministic_flow", "deterministic_mlp"])
def test_deterministic_heads_are_dirac(name):
    head = _head(name)
    cond = torch.randn(3, 3, dtype=torch.float64)
    s = head.sample(cond, 5)
    assert torch.equal(s, head.mode(cond)[:, None].expand(3, 5, 4))
    assert isinstance(head, DeterministicHead)


def test_deterministic_flow_head_is_the_flow_at_zero():
    head = _head("deterministic_flow")
    cond = torch.randn(3, 3, dtype=torch.float64)
    assert torch.equal(head.mode(cond), head.net(torch.zeros(3, 4, dtype=torch.float64), cond)[0])


def test_gaussian_head_nll_matches_multivariate_normal():
    head = _head("gaussian")
    assert isinstance(head, GaussianHead)
    cond = torch.randn(4, 3, dtype=torch.float64)
    mu, log_sigma = head.mean_and_log_sigma(cond)
    assert log_sigma.std() > 0.05  # a non-trivial Σ
    mvn = torch.distributions.MultivariateNormal(mu, scale_tril=torch.diag_embed(log_sigma.exp()))
    x = mu + torch.randn(4, 4, dtype=torch.float64)
    assert torch.allclose(head.nll(x, cond), -mvn.log_prob(x), atol=1e-10)
    xs = mu[:, None] + torch.randn(4, 3, 4, dtype=torch.float64)
    assert torch.allclose(head.nll(xs, cond), -mvn.log_prob(xs.transpose(0, 1)).T, atol=1e-10)
    assert torch.allclose(head.log_det_at(torch.zeros(4, 4, dtype=torch.float64), cond), log_sigma.sum(-1))
    assert torch.equal(head.mode(cond), mu)
    with torch.no_grad():
        s = head.sample(cond, 20000, generator=torch.Generator().manual_seed(0))
    sigma = log_sigma.exp()
    assert ((s.mean(1) - mu).abs() / sigma).max() < 0.05
    assert ((s.std(1) / sigma) - 1).abs().max() < 0.05


def test_dropout_head_samples_vary_only_with_p_above_zero():
    head = _head("mc_dropout")
    assert isinstance(head, DropoutHead) and head.p_inference == 0.5
    cond = torch.randn(3, 3, dtype=torch.float64)
    s = head.sample(cond, 50)
    assert s.std(1).min() > 1e-3  # p = 0.5 at inference: samples differ
    assert torch.equal(head.mode(cond), head.mode(cond))  # the mode (eval) has dropout off
    assert torch.equal(head.mode(cond), head.flow.mode(cond))
    head.p_inference = 0.0
    s0 = head.sample(cond, 50)
    assert torch.allclose(s0, head.mode(cond)[:, None].expand(3, 50, 4), atol=1e-12, rtol=0)  # p = 0: the mode
    assert all(not m.at_inference for m in head.flow.dropout_layers())  # restored after sampling


def test_vae_head_kl_and_sampling():
    head = _head("vae")
    assert isinstance(head, VAEHead) and head.kl_weight == VAE_KL_WEIGHT == 4e-4
    assert VAEHead(4, 3, n_blocks=1, hidden=4).latent_dim == 256  # A.10's default
    cond = torch.randn(3, 3, dtype=torch.float64)
    mu, log_var = head.posterior(cond)
    q = torch.distributions.Normal(mu, (0.5 * log_var).exp())
    p = torch.distributions.Normal(torch.zeros_like(mu), torch.ones_like(mu))
    assert torch.allclose(head.kl(cond), torch.distributions.kl_divergence(q, p).sum(-1), atol=1e-10)
    assert torch.allclose(head.mode(cond), head.decode(mu))
    # posterior sampling depends on the image; prior sampling ignores it
    two = torch.stack([cond[0], cond[1]])
    post = head.sample(two, 6, generator=torch.Generator().manual_seed(1))
    assert not torch.allclose(post[0], post[1])
    head.sample_from = "prior"
    g1 = torch.Generator().manual_seed(1)
    prior_a = head.sample(cond[:1], 6, generator=g1)
    prior_b = head.sample(cond[1:2], 6, generator=torch.Generator().manual_seed(1))
    assert torch.allclose(prior_a, prior_b)
    # posterior samples: c = μ + σ ε decoded by f_c(0)
    head.sample_from = "posterior"
    eps = torch.randn(3, 6, 5, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    c = mu[:, None] + (0.5 * log_var).exp()[:, None] * eps
    want = head.decode(c.reshape(18, 5)).reshape(3, 6, 4)
    assert torch.allclose(head.sample(cond, 6, generator=torch.Generator().manual_seed(2)), want)


def test_gaussian_detmag_is_minus_sum_log_sigma_without_encoder_gradient():
    head = _head("gaussian")
    encoder = nn.Linear(2, 3).double()
    v = encoder(torch.randn(4, 2, dtype=torch.float64))
    terms = head.loss_terms(v)
    assert set(terms) == {"detmag"}
    assert torch.allclose(terms["detmag"], -head.mean_and_log_sigma(v)[1].sum(-1))
    terms["detmag"].sum().backward()
    assert encoder.weight.grad is None


def test_flow_head_nll_is_minus_log_prob():
    head = _head("flow")
    cond = torch.randn(2, 3, dtype=torch.float64)
    x = torch.randn(2, 4, dtype=torch.float64)
    assert torch.allclose(head.nll(x, cond), -head.flow.log_prob(x, cond))
    with torch.no_grad():
        assert math.isclose(float(head.loss_terms(cond, x)["nll"].sum()), float(head.nll(x, cond).sum()))
