"""Pose-distribution heads on the image feature ``v``: HandFlowNet's flow and the baselines of A.10.

A.10 reuses HandFlowNet's parts "as much as possible to ensure fair comparison in terms of network capacity";
"when using the normalizing flow network as a feed forward network, z = 0 was used". Every head is a
:class:`PoseHead` with one interface (``cond`` = ``v``, ``(B, cond_dim)``; poses ``x``, ``(..., dim)``, e.g. ψ):

* ``sample(cond, n, generator=None) -> (B, n, dim)``: reparameterised samples (gradients flow into the head and
  ``cond``, so the sample losses L_J3D / L_J2D / L_θ apply to them);
* ``mode(cond) -> (B, dim)``: the single prediction (L_ψ's mode);
* ``nll(x, cond)``: ``-ln p(x | v)`` in nats, ``x (B, dim) -> (B,)`` or ``x (B, A, dim) -> (B, A)``; ``None``
  where the head has no density (VAE, MC-dropout, deterministic);
* ``log_det_at(z, cond)``: ``log|det dx/dz|`` of the head's sampling map at latents ``z (B[, n], dim)`` ->
  ``(B[, n])``; ``None`` where undefined. Pass ``cond.detach()`` for L_DetMag (no gradient into the encoder);
* ``loss_terms(cond, annotations=None, valid=None, generator=None) -> dict[str, (B,)]``: the head's own terms,
  per example and UNWEIGHTED (weights: A.7 for ``nll`` / ``detmag``, :data:`VAE_KL_WEIGHT` for ``kl``):
  ``"nll"`` (mean over the valid annotations ``(B, A, dim)``, ``valid (B, A)`` bool), ``"detmag"``
  (``-log|det|`` at ``n_detmag`` fresh latents, ``cond`` detached), ``"kl"`` (VAE). A.10: MC-dropout and the
  VAE have neither L_nll nor L_DetMag; every other loss (the trainer's) applies to every head.

The heads (the method names of Tables 6.2 / A.1 in brackets):

* :class:`FlowHead` [HandFlowNet]: :class:`~.flow.ConditionalGlow` on ``v``.
* :class:`GaussianHead` [Gaussian, Kendall and Gal 2017]: the flow network used feed-forward (``z = 0``) with
  ``2 dim`` outputs, ``[μ, s]``; ``Σ = diag(σ²)`` with ``σ = exp(7 tanh(s / 7))`` (σ = 1 at s = 0, within
  ``e^±7``). Diagonal, because a full Cholesky factor of a 218-D pose is 23,871 outputs. Sampling
  ``x = μ + σ z`` is itself a flow, so ``log_det_at`` is ``Σ ln σ`` and L_DetMag is defined for it.
* :class:`VAEHead` [VAE, Kingma and Welling 2014]: "a fully connected layer added to the image feature extractor
  acts as the encoder for the image; the normalizing flow network acts as the decoder" (A.10): ``nn.Linear(v) ->
  (μ_c, ln σ_c²)`` of a latent code ``c`` (``latent_dim`` = 256), ``x = f_c(0)`` the flow at ``z = 0``
  conditioned on ``c``, ``KL(q(c | v) || N(0, I))`` with weight :data:`VAE_KL_WEIGHT` = 4e-4. Samples decode
  ``c ~ q(c | v)`` (``sample_from="posterior"``, the default: the only way the image reaches a sample, since the
  encoder sees only ``v``) or ``c ~ N(0, I)`` (``"prior"``: then samples ignore the image); the mode decodes
  ``μ_c``. The reconstruction terms are the trainer's sample losses.
* :class:`DropoutHead` [MC-dropout, Gal and Ghahramani 2016]: the flow at ``z = 0`` with its dropout layers
  (trained at ``p``, default 0.5); ``sample`` keeps them on at ``p_inference`` (0.5, A.10), one independent
  mask per sample; ``mode`` runs the network as in its mode (dropout off in eval mode).
* :class:`DeterministicHead` [deterministic regressors]: ``kind="flow"`` the flow at ``z = 0`` (InterNet
  stand-in), ``kind="mlp"`` a plain 3-layer MLP (Fan et al. stand-in). ``sample`` returns the mode ``n`` times
  (a Dirac distribution).

:func:`make_head` builds one by its name in :data:`HEADS`.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator

import torch
from torch import Tensor, nn

from hands.papers.handflow.flow import ConditionalGlow

__all__ = [
    "HEADS",
    "VAE_KL_WEIGHT",
    "DeterministicHead",
    "DropoutHead",
    "FlowHead",
    "GaussianHead",
    "PoseHead",
    "VAEHead",
    "make_head",
]

VAE_KL_WEIGHT = 4e-4  # A.10
VAE_LATENT_DIM = 256  # A.10
MC_DROPOUT_P = 0.5  # A.10
LOG_SIGMA_CLAMP = 7.0  # Gaussian head: σ in [e^-7, e^7]


def _check_cond(head: PoseHead, cond: Tensor) -> None:
    if cond.ndim != 2 or cond.shape[1] != head.cond_dim:
        raise ValueError(f"{type(head).__name__}: cond must be (B, {head.cond_dim}), got {tuple(cond.shape)}")


def _check_n(n: int) -> int:
    if int(n) != n or n < 1:
        raise ValueError(f"sample: n must be a positive integer, got {n!r}")
    return int(n)


def _mean_valid(values: Tensor, valid: Tensor | None) -> Tensor:
    """``values (B, A)`` -> ``(B,)`` mean over ``valid (B, A)`` bool (all when None); 0 where none is valid."""
    if valid is None:
        return values.mean(-1)
    if valid.shape != values.shape:
        raise ValueError(f"loss_terms: valid must be {tuple(values.shape)}, got {tuple(valid.shape)}")
    w = valid.to(values.dtype)
    return (values * w).sum(-1) / w.sum(-1).clamp_min(1.0)


def _annotations(head: PoseHead, annotations: Tensor, cond: Tensor) -> Tensor:
    if annotations.ndim == 2:
        annotations = annotations[:, None]
    if annotations.ndim != 3 or annotations.shape[0] != cond.shape[0] or annotations.shape[-1] != head.dim:
        raise ValueError(
            f"{type(head).__name__}: annotations must be ({cond.shape[0]}, A, {head.dim}), "
            f"got {tuple(annotations.shape)}"
        )
    return annotations


class PoseHead(nn.Module):
    """The interface every head implements (see the module doc). ``dim``: pose size; ``cond_dim``: ``v``'s."""

    dim: int
    cond_dim: int

    def sample(self, cond: Tensor, n: int, generator: torch.Generator | None = None) -> Tensor:
        """``(B, n, dim)`` samples given ``cond (B, cond_dim)``."""
        raise NotImplementedError

    def mode(self, cond: Tensor) -> Tensor:
        """``(B, dim)`` single prediction."""
        raise NotImplementedError

    def nll(self, x: Tensor, cond: Tensor) -> Tensor | None:
        """``-ln p(x | v)`` nats, ``(B,)`` / ``(B, A)``; None where the head has no density."""
        return None

    def log_det_at(self, z: Tensor, cond: Tensor) -> Tensor | None:
        """``log|det dx/dz|`` at ``z (B[, n], dim)`` -> ``(B[, n])``; None where undefined."""
        return None

    def loss_terms(
        self,
        cond: Tensor,
        annotations: Tensor | None = None,
        valid: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> dict[str, Tensor]:
        """The head's own unweighted per-example terms ``{name: (B,)}``; empty for heads without any."""
        return {}


class _DensityTerms:
    """``nll`` over annotations and ``detmag`` at fresh latents, shared by the flow and Gaussian heads."""

    n_detmag: int

    def loss_terms(
        self,
        cond: Tensor,
        annotations: Tensor | None = None,
        valid: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> dict[str, Tensor]:
        _check_cond(self, cond)
        terms: dict[str, Tensor] = {}
        if annotations is not None:
            annotations = _annotations(self, annotations, cond)
            terms["nll"] = _mean_valid(self.nll(annotations, cond), valid)  # Eq. 6.4 over all annotations
        z = torch.randn(
            cond.shape[0], self.n_detmag, self.dim, generator=generator, dtype=cond.dtype, device=cond.device
        )
        terms["detmag"] = -self.log_det_at(z, cond.detach()).mean(-1)  # Eq. 6.5, no gradient into the encoder
        return terms


class FlowHead(_DensityTerms, PoseHead):
    """HandFlowNet's head: a :class:`~.flow.ConditionalGlow` ``f_v`` (6.2.2). ``self.flow`` is the flow."""

    def __init__(
        self, dim: int, cond_dim: int, n_blocks: int = 8, hidden: int = 128, dropout: float = 0.0, n_detmag: int = 2
    ) -> None:
        super().__init__()
        self.dim, self.cond_dim, self.n_detmag = int(dim), int(cond_dim), int(n_detmag)
        self.flow = ConditionalGlow(dim, cond_dim, n_blocks, hidden, dropout)

    def sample(self, cond: Tensor, n: int, generator: torch.Generator | None = None) -> Tensor:
        _check_cond(self, cond)
        return self.flow.sample(cond, _check_n(n), generator)

    def mode(self, cond: Tensor) -> Tensor:
        _check_cond(self, cond)
        return self.flow.mode(cond)

    def nll(self, x: Tensor, cond: Tensor) -> Tensor:
        return -self.flow.log_prob(x, cond)

    def log_det_at(self, z: Tensor, cond: Tensor) -> Tensor:
        return self.flow.log_det_at(z, cond)


class GaussianHead(_DensityTerms, PoseHead):
    """``N(μ(v), diag σ(v)²)`` with ``[μ, s]`` = the flow network at ``z = 0`` (``2 dim`` outputs), A.10."""

    def __init__(
        self, dim: int, cond_dim: int, n_blocks: int = 8, hidden: int = 128, dropout: float = 0.0, n_detmag: int = 2
    ) -> None:
        super().__init__()
        self.dim, self.cond_dim, self.n_detmag = int(dim), int(cond_dim), int(n_detmag)
        self.net = ConditionalGlow(2 * self.dim, cond_dim, n_blocks, hidden, dropout)

    def mean_and_log_sigma(self, cond: Tensor) -> tuple[Tensor, Tensor]:
        """``μ (B, dim)`` and ``ln σ (B, dim)`` (``Σ = diag(exp(2 ln σ))``)."""
        _check_cond(self, cond)
        mu, s = self.net.mode(cond).split(self.dim, dim=-1)
        return mu, LOG_SIGMA_CLAMP * torch.tanh(s / LOG_SIGMA_CLAMP)

    def _lead(self, t: Tensor, x: Tensor) -> Tensor:
        return t[:, None] if x.ndim == 3 else t

    def sample(self, cond: Tensor, n: int, generator: torch.Generator | None = None) -> Tensor:
        mu, log_sigma = self.mean_and_log_sigma(cond)
        z = torch.randn(cond.shape[0], _check_n(n), self.dim, generator=generator, dtype=mu.dtype, device=mu.device)
        return mu[:, None] + log_sigma.exp()[:, None] * z

    def mode(self, cond: Tensor) -> Tensor:
        return self.mean_and_log_sigma(cond)[0]

    def nll(self, x: Tensor, cond: Tensor) -> Tensor:
        mu, log_sigma = self.mean_and_log_sigma(cond)
        if x.ndim not in (2, 3) or x.shape[0] != cond.shape[0] or x.shape[-1] != self.dim:
            raise ValueError(f"GaussianHead: x must be (B, {self.dim}) or (B, A, {self.dim}), got {tuple(x.shape)}")
        mu, log_sigma = self._lead(mu, x), self._lead(log_sigma, x)
        r = (x - mu) * (-log_sigma).exp()
        return 0.5 * (r * r).sum(-1) + log_sigma.sum(-1) + 0.5 * self.dim * math.log(2 * math.pi)

    def log_det_at(self, z: Tensor, cond: Tensor) -> Tensor:
        log_sigma = self.mean_and_log_sigma(cond)[1].sum(-1)  # x = μ + σ z: the same at every z
        return log_sigma[:, None].expand(z.shape[:-1]) if z.ndim == 3 else log_sigma


class VAEHead(PoseHead):
    """Encoder ``nn.Linear(v) -> q(c | v) = N(μ_c, diag σ_c²)``, decoder ``x = f_c(0)`` (the flow), A.10."""

    def __init__(
        self,
        dim: int,
        cond_dim: int,
        latent_dim: int = VAE_LATENT_DIM,
        n_blocks: int = 8,
        hidden: int = 128,
        dropout: float = 0.0,
        sample_from: str = "posterior",
        kl_weight: float = VAE_KL_WEIGHT,
    ) -> None:
        super().__init__()
        if sample_from not in ("posterior", "prior"):
            raise ValueError(f"VAEHead: sample_from must be 'posterior' or 'prior', got {sample_from!r}")
        self.dim, self.cond_dim, self.latent_dim = int(dim), int(cond_dim), int(latent_dim)
        self.sample_from, self.kl_weight = sample_from, float(kl_weight)
        self.encoder = nn.Linear(cond_dim, 2 * self.latent_dim)
        self.decoder = ConditionalGlow(dim, self.latent_dim, n_blocks, hidden, dropout)

    def posterior(self, cond: Tensor) -> tuple[Tensor, Tensor]:
        """``μ_c (B, latent_dim)`` and ``ln σ_c² (B, latent_dim)`` (clamped to [-20, 10])."""
        _check_cond(self, cond)
        mu, log_var = self.encoder(cond).chunk(2, dim=-1)
        return mu, log_var.clamp(-20.0, 10.0)

    def decode(self, c: Tensor) -> Tensor:
        """``f_c(0)``: ``c (B, latent_dim)`` -> ``(B, dim)``."""
        return self.decoder.mode(c)

    def sample(self, cond: Tensor, n: int, generator: torch.Generator | None = None) -> Tensor:
        mu, log_var = self.posterior(cond)
        b, n = cond.shape[0], _check_n(n)
        eps = torch.randn(b, n, self.latent_dim, generator=generator, dtype=mu.dtype, device=mu.device)
        c = eps if self.sample_from == "prior" else mu[:, None] + (0.5 * log_var).exp()[:, None] * eps
        return self.decode(c.reshape(b * n, self.latent_dim)).reshape(b, n, self.dim)

    def mode(self, cond: Tensor) -> Tensor:
        return self.decode(self.posterior(cond)[0])

    def kl(self, cond: Tensor) -> Tensor:
        """``KL(q(c | v) || N(0, I))`` nats, ``(B,)``."""
        mu, log_var = self.posterior(cond)
        return 0.5 * (mu * mu + log_var.exp() - 1.0 - log_var).sum(-1)

    def loss_terms(
        self,
        cond: Tensor,
        annotations: Tensor | None = None,
        valid: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> dict[str, Tensor]:
        return {"kl": self.kl(cond)}  # weight: self.kl_weight (4e-4)


class DropoutHead(PoseHead):
    """MC-dropout: the flow at ``z = 0``, its dropout layers kept on at ``p_inference`` for ``sample`` (A.10)."""

    def __init__(
        self,
        dim: int,
        cond_dim: int,
        n_blocks: int = 8,
        hidden: int = 128,
        p: float = MC_DROPOUT_P,
        p_inference: float = MC_DROPOUT_P,
    ) -> None:
        super().__init__()
        if not 0.0 <= p_inference < 1.0:
            raise ValueError(f"DropoutHead: p_inference must be in [0, 1), got {p_inference!r}")
        self.dim, self.cond_dim, self.p_inference = int(dim), int(cond_dim), float(p_inference)
        self.flow = ConditionalGlow(dim, cond_dim, n_blocks, hidden, dropout=p)

    def sample(self, cond: Tensor, n: int, generator: torch.Generator | None = None) -> Tensor:
        """``n`` passes at ``z = 0``, each row its own dropout masks at ``p_inference``: ``(B, n, dim)``."""
        _check_cond(self, cond)
        b, n = cond.shape[0], _check_n(n)
        rows = cond[:, None].expand(b, n, self.cond_dim).reshape(b * n, self.cond_dim)
        with self.flow.dropout_as(self.p_inference, at_inference=True), _rng_from(generator, cond.device):
            return self.flow.mode(rows).reshape(b, n, self.dim)

    def mode(self, cond: Tensor) -> Tensor:
        _check_cond(self, cond)
        return self.flow.mode(cond)


class DeterministicHead(PoseHead):
    """A Dirac prediction: ``kind="flow"`` the flow at ``z = 0``, ``kind="mlp"`` a plain MLP (3 linear layers)."""

    def __init__(self, dim: int, cond_dim: int, kind: str = "flow", n_blocks: int = 8, hidden: int = 128) -> None:
        super().__init__()
        if kind not in ("flow", "mlp"):
            raise ValueError(f"DeterministicHead: kind must be 'flow' or 'mlp', got {kind!r}")
        self.dim, self.cond_dim, self.kind = int(dim), int(cond_dim), kind
        if kind == "flow":
            self.net = ConditionalGlow(dim, cond_dim, n_blocks, hidden)
        else:
            self.net = nn.Sequential(
                nn.Linear(cond_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, dim)
            )

    def mode(self, cond: Tensor) -> Tensor:
        _check_cond(self, cond)
        return self.net.mode(cond) if self.kind == "flow" else self.net(cond)

    def sample(self, cond: Tensor, n: int, generator: torch.Generator | None = None) -> Tensor:
        """The mode repeated: ``(B, n, dim)``, all ``n`` equal."""
        return self.mode(cond)[:, None].repeat(1, _check_n(n), 1)


@contextlib.contextmanager
def _rng_from(generator: torch.Generator | None, device: torch.device) -> Iterator[None]:
    """Within the block torch's RNG (CPU, and ``device`` if CUDA) is seeded from ``generator``, restored after.

    A no-op when ``generator`` is None. Dropout layers draw from the global RNG, so this makes MC-dropout
    samples reproducible from a generator without changing the caller's RNG state.
    """
    if generator is None:
        yield
        return
    seed = int(torch.randint(0, 2**62, (1,), generator=generator, device=generator.device))
    cuda = device.type == "cuda"
    with torch.random.fork_rng(devices=[device] if cuda else []):
        torch.default_generator.manual_seed(seed)
        if cuda:
            with torch.cuda.device(device):
                torch.cuda.manual_seed(seed)
        yield


HEADS: dict[str, type[PoseHead]] = {
    "flow": FlowHead,
    "gaussian": GaussianHead,
    "vae": VAEHead,
    "mc_dropout": DropoutHead,
    "deterministic": DeterministicHead,
}


def make_head(name: str, dim: int, cond_dim: int, **kwargs: object) -> PoseHead:
    """Build the head ``name`` (a key of :data:`HEADS`; ``"deterministic_mlp"`` = ``DeterministicHead(kind="mlp")``,
    ``"deterministic_flow"`` = ``kind="flow"``) with its keyword arguments."""
    if name in ("deterministic_flow", "deterministic_mlp"):
        return DeterministicHead(dim, cond_dim, kind=name.split("_")[1], **kwargs)
    if name not in HEADS:
        raise ValueError(f"make_head: unknown head {name!r}; expected one of {sorted(HEADS) + ['deterministic_mlp']}")
    return HEADS[name](dim, cond_dim, **kwargs)
