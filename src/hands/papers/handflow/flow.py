"""The conditional normalizing flow of HandFlowNet (thesis 6.2.2, Eq. 6.1-6.2): a conditional GLOW ``f_v``.

``x = f_v(z)`` maps a latent ``z ~ N(0, I)`` (``dim`` values) to a pose vector ``x`` (ψ, :mod:`.psi`) given the
image feature ``v`` (``cond_dim`` values). Plain torch, no flow library (FrEIA / zuko are not dependencies).

**Direction.** ``forward`` is the generative direction ``z -> x`` (sampling, the mode ``f_v(0)``); ``inverse``
is ``x -> z`` (likelihood of annotations, Eq. 6.4). Both are exact and cheap.

**Blocks.** ``n_blocks`` times, in the ``x -> z`` direction as GLOW's step (Kingma and Dhariwal, 2018):
ActNorm, invertible linear map ("1x1 convolution" on a vector), affine coupling. So ``forward`` (``z -> x``) runs
each block as coupling, then linear, then ActNorm, the last block's ActNorm nearest the data.

* :class:`ActNorm`: ``x = z * exp(log_scale) + bias`` per dimension. **Data-dependent initialisation**: the first
  call of :meth:`ActNorm.inverse` in training mode (data direction) sets ``bias`` and ``log_scale`` so that its
  output on that batch has zero mean and unit standard deviation per dimension (a dimension whose std is below
  ``1e-6``, e.g. a batch of one, gets ``log_scale = 0``); afterwards the flag buffer ``initialized`` (saved in the
  state dict) is True and nothing changes again. ``forward`` never initialises: a flow that is only used at
  ``z = 0`` (the baselines' feed-forward use) keeps the identity init (a learned affine output layer). Call
  :meth:`ConditionalGlow.initialize` on the first training batch of data to do it explicitly before training.
* :class:`LULinear`: ``x = W z`` with ``W = P L (U + diag(sign_s * exp(log_abs_s)))``: ``P`` a fixed permutation,
  ``L`` unit lower triangular, ``U`` strictly upper triangular, both learned, ``log_abs_s`` learned,
  ``sign_s`` fixed; initialised as the LU decomposition of a random orthogonal matrix (from torch's global RNG,
  as ``nn.Linear``'s init). ``log|det W| = sum(log_abs_s)``.
* :class:`AffineCoupling`: split ``z = [z_a, z_b]`` (``z_a`` the first ``dim // 2`` values; for ``dim = 1``
  ``z_a`` is empty and the block is an affine map of ``v`` alone), ``x_a = z_a``,
  ``x_b = z_b * exp(s) + t`` with ``(s_raw, t) = MLP([z_a, v])`` and the stable log-scale
  ``s = clamp * tanh(s_raw / clamp)`` (``|s| < clamp``, default 2). The MLP is ``Linear(dim_a + cond_dim,
  hidden) - ReLU - Dropout - Linear(hidden, hidden) - ReLU - Dropout - Linear(hidden, 2 dim_b)``, the last
  layer zero-initialised (every coupling starts as the identity). The dropout layers are :class:`MCDropout`:
  their probability can be changed after construction and they can stay on in eval mode
  (:meth:`ConditionalGlow.set_dropout`, :meth:`ConditionalGlow.dropout_as`), which MC-dropout needs (A.10,
  p = 0.5 at inference). With dropout active every call draws new masks, so the flow is then a different
  bijection per call and ``inverse(forward(z))`` is no longer ``z``.

**Log-determinants.** ``forward`` returns ``log|det df_v/dz|`` at ``z`` and ``inverse`` returns
``log|det d f_v^{-1}/dx| = -log|det df_v/dz|`` at ``z = f_v^{-1}(x)``; both per sample, natural log.
``log_prob(x, cond) = log N(f_v^{-1}(x); 0, I) + log|det d f_v^{-1}/dx|`` (Eq. 6.2).

**L_DetMag** (Eq. 6.5) needs ``log|det df_v/dz|`` at latent samples: :meth:`ConditionalGlow.log_det_at`. Its
gradient must not reach the image encoder (6.2.3): the caller passes ``cond.detach()``, e.g.
``l_detmag = -flow.log_det_at(z, v.detach())``; the flow's own parameters still get the gradient.

**Shapes.** ``z``/``x``: ``(B, dim)`` with ``cond (B, cond_dim)``, or ``(B, n, dim)`` with ``cond (B, cond_dim)``
(the same ``v`` for the ``n`` rows of an example, e.g. ``A`` annotations or ``n`` samples) or
``cond (B, n, cond_dim)``. Per-sample outputs (``log_det``, ``log_prob``) have the leading shape of ``x``:
``(B,)`` or ``(B, n)``. Any float dtype; parameters and inputs must share it (``flow.double()`` for float64).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator

import torch
from torch import Tensor, nn
from torch.nn import functional as F

__all__ = ["ActNorm", "AffineCoupling", "ConditionalGlow", "GlowBlock", "LULinear", "MCDropout"]

LOG_SCALE_CLAMP = 2.0  # |s| bound of the coupling's log-scale: a factor of at most e^2 per coupling


class MCDropout(nn.Module):
    """Dropout with a settable probability ``p`` that can stay on in eval mode (``at_inference``)."""

    def __init__(self, p: float = 0.0) -> None:
        super().__init__()
        self.p = float(p)
        self.at_inference = False

    def forward(self, x: Tensor) -> Tensor:
        return F.dropout(x, self.p, training=self.training or self.at_inference)

    def extra_repr(self) -> str:
        return f"p={self.p}, at_inference={self.at_inference}"


class ActNorm(nn.Module):
    """``x = z * exp(log_scale) + bias`` per dimension, data-dependent init on the first ``inverse`` batch."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.log_scale = nn.Parameter(torch.zeros(dim))
        self.bias = nn.Parameter(torch.zeros(dim))
        self.register_buffer("initialized", torch.tensor(False))

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """``z (M, dim)`` -> ``x (M, dim)``, ``log_det (M,)``."""
        x = z * self.log_scale.exp() + self.bias
        return x, self.log_scale.sum().expand(z.shape[0])

    def inverse(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``x (M, dim)`` -> ``z (M, dim)``, ``log_det_inv (M,)``; initialises on the first training batch."""
        if self.training and not bool(self.initialized):
            self.initialize(x)
        z = (x - self.bias) * (-self.log_scale).exp()
        return z, (-self.log_scale.sum()).expand(x.shape[0])

    @torch.no_grad()
    def initialize(self, x: Tensor) -> None:
        """Set ``bias``, ``log_scale`` so that ``inverse(x)`` has zero mean and unit std per dimension."""
        std = x.std(0, unbiased=False) if x.shape[0] > 1 else torch.zeros_like(x[0])
        self.bias.copy_(x.mean(0))
        self.log_scale.copy_(torch.where(std > 1e-6, std.clamp_min(1e-6).log(), torch.zeros_like(std)))
        self.initialized.fill_(True)


class LULinear(nn.Module):
    """Invertible linear map ``x = W z``, ``W = P L (U + diag(sign_s exp(log_abs_s)))`` (GLOW's LU 1x1 conv)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        q = torch.linalg.qr(torch.randn(dim, dim))[0]
        p, lower, upper = torch.linalg.lu(q)
        s = torch.diagonal(upper)
        self.register_buffer("perm", p)
        self.register_buffer("sign_s", torch.sign(s))
        self.lower = nn.Parameter(torch.tril(lower, -1))
        self.upper = nn.Parameter(torch.triu(upper, 1))
        self.log_abs_s = nn.Parameter(s.abs().log())

    def _lu(self) -> tuple[Tensor, Tensor]:
        eye = torch.eye(self.lower.shape[0], dtype=self.lower.dtype, device=self.lower.device)
        lower = torch.tril(self.lower, -1) + eye
        upper = torch.triu(self.upper, 1) + torch.diag(self.sign_s * self.log_abs_s.exp())
        return lower, upper

    def weight(self) -> Tensor:
        """``W (dim, dim)``."""
        lower, upper = self._lu()
        return self.perm @ lower @ upper

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """``z (M, dim)`` -> ``x = z W^T (M, dim)``, ``log_det (M,)``."""
        return z @ self.weight().T, self.log_abs_s.sum().expand(z.shape[0])

    def inverse(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``x (M, dim)`` -> ``z = W^{-1} x`` by two triangular solves, ``log_det_inv (M,)``."""
        lower, upper = self._lu()
        y = (x @ self.perm).T  # P^T x, (dim, M)
        y = torch.linalg.solve_triangular(lower, y, upper=False, unitriangular=True)
        z = torch.linalg.solve_triangular(upper, y, upper=True).T
        return z, (-self.log_abs_s.sum()).expand(x.shape[0])


class AffineCoupling(nn.Module):
    """``x_a = z_a``, ``x_b = z_b exp(s) + t`` with ``(s, t)`` from an MLP on ``[z_a, v]`` (see the module doc)."""

    def __init__(
        self, dim: int, cond_dim: int, hidden: int, dropout: float = 0.0, clamp: float = LOG_SCALE_CLAMP
    ) -> None:
        super().__init__()
        self.dim_a = dim // 2
        self.dim_b = dim - self.dim_a
        self.clamp = float(clamp)
        self.net = nn.Sequential(
            nn.Linear(self.dim_a + cond_dim, hidden),
            nn.ReLU(),
            MCDropout(dropout),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            MCDropout(dropout),
            nn.Linear(hidden, 2 * self.dim_b),
        )
        nn.init.zeros_(self.net[-1].weight)
        nn.init.zeros_(self.net[-1].bias)

    def _scale_shift(self, a: Tensor, cond: Tensor) -> tuple[Tensor, Tensor]:
        s_raw, t = self.net(torch.cat([a, cond], dim=-1)).chunk(2, dim=-1)
        return self.clamp * torch.tanh(s_raw / self.clamp), t

    def forward(self, z: Tensor, cond: Tensor) -> tuple[Tensor, Tensor]:
        """``z (M, dim)``, ``cond (M, cond_dim)`` -> ``x (M, dim)``, ``log_det (M,)``."""
        a, b = z[:, : self.dim_a], z[:, self.dim_a :]
        s, t = self._scale_shift(a, cond)
        return torch.cat([a, b * s.exp() + t], dim=-1), s.sum(-1)

    def inverse(self, x: Tensor, cond: Tensor) -> tuple[Tensor, Tensor]:
        """``x (M, dim)``, ``cond (M, cond_dim)`` -> ``z (M, dim)``, ``log_det_inv (M,)``."""
        a, b = x[:, : self.dim_a], x[:, self.dim_a :]
        s, t = self._scale_shift(a, cond)
        return torch.cat([a, (b - t) * (-s).exp()], dim=-1), -s.sum(-1)


class GlowBlock(nn.Module):
    """One step: ``forward`` = coupling, linear, ActNorm (``z -> x``); ``inverse`` the reverse (GLOW's order)."""

    def __init__(self, dim: int, cond_dim: int, hidden: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.coupling = AffineCoupling(dim, cond_dim, hidden, dropout)
        self.linear = LULinear(dim)
        self.actnorm = ActNorm(dim)

    def forward(self, z: Tensor, cond: Tensor) -> tuple[Tensor, Tensor]:
        h, ld1 = self.coupling(z, cond)
        h, ld2 = self.linear(h)
        x, ld3 = self.actnorm(h)
        return x, ld1 + ld2 + ld3

    def inverse(self, x: Tensor, cond: Tensor) -> tuple[Tensor, Tensor]:
        h, ld1 = self.actnorm.inverse(x)
        h, ld2 = self.linear.inverse(h)
        z, ld3 = self.coupling.inverse(h, cond)
        return z, ld1 + ld2 + ld3


class ConditionalGlow(nn.Module):
    """Conditional GLOW ``x = f_v(z)``, ``z ~ N(0, I_dim)``, conditioned on ``cond = v``; see the module doc.

    Args:
        dim: size of ``z`` and ``x`` (ψ of both hands: 218).
        cond_dim: size of the feature vector ``v``.
        n_blocks: number of GLOW steps.
        hidden: width of each coupling MLP.
        dropout: probability of the coupling MLPs' dropout layers (active in training mode).
    """

    def __init__(self, dim: int, cond_dim: int, n_blocks: int = 8, hidden: int = 128, dropout: float = 0.0) -> None:
        super().__init__()
        for name, value in (("dim", dim), ("cond_dim", cond_dim), ("n_blocks", n_blocks), ("hidden", hidden)):
            if int(value) != value or value < 1:
                raise ValueError(f"ConditionalGlow: {name} must be a positive integer, got {value!r}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"ConditionalGlow: dropout must be in [0, 1), got {dropout!r}")
        self.dim, self.cond_dim = int(dim), int(cond_dim)
        self.blocks = nn.ModuleList(GlowBlock(self.dim, self.cond_dim, hidden, dropout) for _ in range(n_blocks))

    # -- shapes ---------------------------------------------------------------------------------------------
    def _flat(self, x: Tensor, cond: Tensor, what: str) -> tuple[Tensor, Tensor, torch.Size]:
        if x.ndim not in (2, 3) or x.shape[-1] != self.dim:
            raise ValueError(
                f"ConditionalGlow: {what} must be (B, {self.dim}) or (B, n, {self.dim}), got {tuple(x.shape)}"
            )
        if cond.ndim not in (2, 3) or cond.shape[-1] != self.cond_dim or cond.shape[0] != x.shape[0]:
            raise ValueError(
                f"ConditionalGlow: cond must be ({x.shape[0]}, {self.cond_dim}) or ({x.shape[0]}, n, "
                f"{self.cond_dim}), got {tuple(cond.shape)}"
            )
        if cond.ndim == 3 and (x.ndim == 2 or cond.shape[1] != x.shape[1]):
            raise ValueError(f"ConditionalGlow: cond {tuple(cond.shape)} does not match {what} {tuple(x.shape)}")
        if x.ndim == 3 and cond.ndim == 2:
            cond = cond[:, None].expand(-1, x.shape[1], -1)
        lead = x.shape[:-1]
        return x.reshape(-1, self.dim), cond.reshape(-1, self.cond_dim), lead

    # -- the two directions ---------------------------------------------------------------------------------
    def forward(self, z: Tensor, cond: Tensor) -> tuple[Tensor, Tensor]:
        """``x = f_v(z)`` and ``log|det df_v/dz|``: ``z (B[, n], dim)`` -> ``x`` same shape, ``log_det (B[, n])``."""
        h, c, lead = self._flat(z, cond, "z")
        log_det = h.new_zeros(h.shape[0])
        for block in self.blocks:
            h, ld = block(h, c)
            log_det = log_det + ld
        return h.reshape(*lead, self.dim), log_det.reshape(lead)

    def inverse(self, x: Tensor, cond: Tensor) -> tuple[Tensor, Tensor]:
        """``z = f_v^{-1}(x)`` and ``log|det df_v^{-1}/dx|`` (= minus ``forward``'s at ``z``), shapes as forward."""
        h, c, lead = self._flat(x, cond, "x")
        log_det = h.new_zeros(h.shape[0])
        for block in reversed(self.blocks):
            h, ld = block.inverse(h, c)
            log_det = log_det + ld
        return h.reshape(*lead, self.dim), log_det.reshape(lead)

    # -- densities and samples ------------------------------------------------------------------------------
    def log_prob(self, x: Tensor, cond: Tensor) -> Tensor:
        """``ln p(x | v)`` in nats under ``z ~ N(0, I)`` (Eq. 6.2): ``x (B[, n], dim)`` -> ``(B[, n])``."""
        z, log_det_inv = self.inverse(x, cond)
        return -0.5 * (z * z).sum(-1) - 0.5 * self.dim * math.log(2 * math.pi) + log_det_inv

    def sample_latent(self, cond: Tensor, n: int, generator: torch.Generator | None = None) -> Tensor:
        """``z ~ N(0, I)``: ``(B, n, dim)`` in ``cond``'s dtype and device (``generator`` for reproducibility)."""
        if int(n) != n or n < 1:
            raise ValueError(f"ConditionalGlow: n must be a positive integer, got {n!r}")
        return torch.randn(cond.shape[0], int(n), self.dim, generator=generator, dtype=cond.dtype, device=cond.device)

    def sample(self, cond: Tensor, n: int, generator: torch.Generator | None = None) -> Tensor:
        """``n`` reparameterised samples ``f_v(z)`` per example: ``cond (B, cond_dim)`` -> ``(B, n, dim)``."""
        return self.forward(self.sample_latent(cond, n, generator), cond)[0]

    def sample_with_log_det(
        self, cond: Tensor, n: int, generator: torch.Generator | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Samples with their latents and ``log|det df_v/dz|``: ``x (B, n, dim)``, ``z (B, n, dim)``, ``(B, n)``."""
        z = self.sample_latent(cond, n, generator)
        x, log_det = self.forward(z, cond)
        return x, z, log_det

    def mode(self, cond: Tensor) -> Tensor:
        """``f_v(0)`` (6.2.2, the mode used by L_ψ): ``cond (B, cond_dim)`` -> ``(B, dim)``."""
        return self.forward(cond.new_zeros(cond.shape[0], self.dim), cond)[0]

    def log_det_at(self, z: Tensor, cond: Tensor) -> Tensor:
        """``log|det df_v/dz|`` at ``z (B[, n], dim)`` -> ``(B[, n])``, for L_DetMag (Eq. 6.5).

        Pass ``cond.detach()`` so that L_DetMag's gradient stays out of the image encoder (6.2.3); the flow's
        parameters still receive it.
        """
        return self.forward(z, cond)[1]

    # -- initialisation and dropout -------------------------------------------------------------------------
    @torch.no_grad()
    def initialize(self, x: Tensor, cond: Tensor) -> None:
        """Data-dependent ActNorm init on a batch of data ``x (B[, n], dim)`` (each ActNorm not yet initialised)."""
        was_training = self.training
        self.train()
        try:
            with self.dropout_as(0.0, at_inference=False):
                self.inverse(x, cond)
        finally:
            self.train(was_training)

    def dropout_layers(self) -> Iterator[MCDropout]:
        return (m for m in self.modules() if isinstance(m, MCDropout))

    def set_dropout(self, p: float, at_inference: bool = False) -> None:
        """Set every coupling dropout layer's probability; ``at_inference`` keeps them on in eval mode."""
        if not 0.0 <= p < 1.0:
            raise ValueError(f"ConditionalGlow: dropout must be in [0, 1), got {p!r}")
        for m in self.dropout_layers():
            m.p, m.at_inference = float(p), bool(at_inference)

    @contextlib.contextmanager
    def dropout_as(self, p: float, at_inference: bool = True) -> Iterator[None]:
        """Temporarily :meth:`set_dropout` (e.g. MC-dropout sampling at ``p = 0.5``), restoring it afterwards."""
        saved = [(m, m.p, m.at_inference) for m in self.dropout_layers()]
        self.set_dropout(p, at_inference)
        try:
            yield
        finally:
            for m, old_p, old_on in saved:
                m.p, m.at_inference = old_p, old_on
