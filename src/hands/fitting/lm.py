"""Batched Levenberg-Marquardt least squares (thesis Sec. 5.3, Eq. 5.13: 10 LM iterations per frame).

Solves ``B`` independent nonlinear least-squares problems at once,

    minimise over x_b:  cost_b = 1/2 sum_i w_bi r_bi(x_b)^2,    b = 0..B-1,

with one call of the user's batched residual function per trial point and one (batched) Jacobian per
accepted step. Nothing loops over the batch in Python; the only Python loop is over iterations.

Algorithm (per problem, all problems in lock-step):

1. ``J``, ``r`` at ``x``; ``A = J^T J``, ``g = J^T r`` (weights folded in as ``sqrt(w) r``, ``sqrt(w) J``).
2. Damped normal equations ``(A + lambda D) dx = -g`` with ``D = diag(A)`` (``mode="marquardt"``; like
   MINPACK, ``D`` keeps the running maximum of ``diag(A)`` over the iterations so that it never shrinks to 0)
   or ``D = I`` (``mode="levenberg"``), solved by batched Cholesky (``torch.linalg.cholesky_ex``). A problem
   whose matrix is not numerically positive definite gets ``lambda *= 10`` and is factorised again (up to
   ``_CHOL_RETRIES`` times; after that its step counts as rejected).
3. Gain ratio ``rho = (cost(x) - cost(x + dx)) / (L(0) - L(dx))`` with the linear model's predicted reduction
   ``L(0) - L(dx) = 1/2 dx^T (lambda D dx - g)``. Nielsen's damping update (Madsen, Nielsen & Tingleff 2004,
   "Methods for non-linear least squares problems", Alg. 3.16): ``rho > 0``: accept,
   ``lambda *= max(1/3, 1 - (2 rho - 1)^3)``, ``nu = 2``; otherwise reject (``x`` unchanged),
   ``lambda *= nu``, ``nu *= 2``. A trial point whose residuals are not finite is rejected.
4. Per-problem stopping (then that problem is frozen while the others go on): ``max|g| <= gtol`` (status 1),
   an accepted step with ``cost_old - cost_new <= ftol * cost_old`` (status 2) or
   ``||dx|| <= xtol (||x|| + xtol)`` (status 3), or ``lambda > max_damping`` (status 4: no step reduces the
   cost any more). Status 0: the iteration budget ran out first.

Jacobians: an analytic callable, or ``torch.func`` on the batched residual function itself. Because problem
``b``'s residuals depend only on ``x_b``, the Jacobian of the batched function is block diagonal, so one
one-hot tangent per parameter, the same for every problem, gives column ``p`` of every problem's Jacobian at
once: ``"forward"`` = ``vmap`` over the free parameters of ``torch.func.jvp`` (``P`` batched forward passes,
best when ``P <= R``; fewer with a sparsity pattern, see ``jac_sparsity``), ``"reverse"`` = ``vmap`` over the
residuals of ``torch.func.vjp`` (best when ``R < P``). ``"central"`` differences use the same one-hot (or
coloured) directions, all ``2 P`` perturbed points in one ``vmap`` ed call of the residual function.
This is why ``residual_fn`` must keep the problems independent (no mixing across the batch dimension, e.g. no
batch norm, no ``x.sum()`` over problems).

On CPU with numba the loop's per-iteration bookkeeping (the damped Cholesky steps with their retries, the gain
ratio, the damping update and the stopping tests) and a :class:`BlockJacobian`'s normal equations run as compiled
loops (:mod:`hands.fitting._compiled`): the same formulas, iterates equal to the torch formulation's to rounding
(tests/fitting/test_lm_compiled.py), without the ~60 tensor operations per iteration that dominate a small batch.

Example (two problems, y = a exp(b t), different data per problem):
    >>> import torch
    >>> t = torch.linspace(0, 1, 20, dtype=torch.float64)
    >>> true = torch.tensor([[2.0, -1.0], [0.5, 0.7]], dtype=torch.float64)
    >>> y = true[:, :1] * torch.exp(true[:, 1:] * t)
    >>> res = solve(lambda x: x[:, :1] * torch.exp(x[:, 1:] * t) - y, torch.ones(2, 2, dtype=torch.float64),
    ...             iterations=50)
    >>> torch.allclose(res.x, true), res.converged.tolist()
    (True, [True, True])
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["BlockJacobian", "LMResult", "STATUS", "color_columns", "solve"]

MODES = ("marquardt", "levenberg")
JACOBIANS = ("auto", "forward", "reverse", "central")
STATUS = {0: "iteration budget exhausted", 1: "gtol", 2: "ftol", 3: "xtol", 4: "stalled (lambda > max_damping)"}
_CHOL_RETRIES = 8
_COMPILED = True  # the compiled per-iteration bookkeeping on CPU (_compiled_loop)


@dataclass
class LMResult:
    """Result of :func:`solve` (tensors detached, on ``x0``'s device, ``x0``'s float dtype unless noted).

    Attributes:
        x: ``(B, P)`` solution (the last accepted point of every problem).
        cost: ``(B,)`` ``1/2 sum_i w_i r_i(x)^2`` at ``x`` (same convention as ``scipy.optimize.least_squares``).
        iterations: ``(B,)`` long, LM iterations each problem took (one factorisation + one trial point each).
        converged: ``(B,)`` bool, ``status > 0``.
        status: ``(B,)`` long, the stopping reason, see :data:`STATUS`.
        damping: ``(B,)`` final ``lambda``.
        history_cost: ``(N + 1, B)`` cost at the start and after each of the ``N`` iterations run (a rejected
            or frozen problem repeats its cost; never increases).
        history_damping: ``(N + 1, B)`` ``lambda`` at the same moments.
        history_accepted: ``(N, B)`` bool, whether iteration ``k`` accepted problem ``b``'s step.
        n_residual_evals: calls of ``residual_fn`` outside the Jacobians (batched calls; 0 with a ``returns_residual``
            Jacobian and ``lookahead``, whose first call also gives the starting residuals).
        n_jacobian_evals: batched Jacobian evaluations (with ``lookahead``, each also gives a trial's residuals).
    """

    x: Tensor
    cost: Tensor
    iterations: Tensor
    converged: Tensor
    status: Tensor
    damping: Tensor
    history_cost: Tensor
    history_damping: Tensor
    history_accepted: Tensor
    n_residual_evals: int
    n_jacobian_evals: int


@dataclass
class BlockJacobian:
    """A ``(B, R, P)`` Jacobian held as parameter blocks: most rows depend on one block of ``Pb`` parameters
    (e.g. one hand), a few couple blocks. :func:`solve` forms ``J^T J`` block by block (``H`` products of
    ``Rh x Pb`` instead of one ``R x P``; the zeros are never stored). Return it from an analytic ``jacobian``
    callable.

    Attributes:
        blocks: ``(B, H, Rh, Pb)``: row ``k`` of block ``h`` is residual ``block_rows[h, k]``, its nonzero
            columns ``h Pb .. (h + 1) Pb - 1``; ``P = H Pb``.
        block_rows: ``(H, Rh)`` long, indices into the residual vector.
        dense: ``(B, Rd, P)`` the coupling rows (``Rd`` may be 0).
        dense_rows: ``(Rd,)`` long.
    """

    blocks: Tensor
    block_rows: Tensor
    dense: Tensor
    dense_rows: Tensor

    @property
    def shape(self) -> tuple[int, int, int]:
        b, h, _, pb = self.blocks.shape
        return b, int(self.block_rows.numel() + self.dense_rows.numel()), h * pb

    def to_dense(self) -> Tensor:
        """The plain ``(B, R, P)`` Jacobian (tests, debugging)."""
        b, n_r, p = self.shape
        h, pb = self.blocks.shape[1], self.blocks.shape[3]
        out = self.blocks.new_zeros(b, n_r, p)
        for k in range(h):
            out[:, self.block_rows[k], k * pb : (k + 1) * pb] = self.blocks[:, k]
        out[:, self.dense_rows] = self.dense
        return out

    def normal(self, r: Tensor) -> tuple[Tensor, Tensor]:
        """``J^T J (B, P, P)`` and ``J^T r (B, P)`` for residuals ``r (B, R)`` (on CPU with numba: one compiled
        pass that skips the zero entries, :func:`hands.fitting._compiled.block_normal`)."""
        b, _, p = self.shape
        if _COMPILED and self.blocks.device.type == "cpu" and not self.blocks.requires_grad:
            from hands.fitting import _compiled

            if _compiled.AVAILABLE:
                a = torch.empty(b, p, p, dtype=self.blocks.dtype)
                g = torch.empty(b, p, dtype=self.blocks.dtype)
                _compiled.block_normal(
                    self.blocks.contiguous().numpy(),
                    self.block_rows.contiguous().numpy(),
                    self.dense.contiguous().numpy(),
                    self.dense_rows.contiguous().numpy(),
                    r.detach().contiguous().numpy(),
                    a.numpy(),
                    g.numpy(),
                )
                return a, g
        h, pb = self.blocks.shape[1], self.blocks.shape[3]
        bt = self.blocks.transpose(-1, -2)
        ab = bt @ self.blocks  # (B, H, Pb, Pb)
        gb = (bt @ r[:, self.block_rows][..., None])[..., 0]  # (B, H, Pb)
        a = self.blocks.new_zeros(b, p, p)
        for k in range(h):
            a[:, k * pb : (k + 1) * pb, k * pb : (k + 1) * pb] = ab[:, k]
        g = gb.reshape(b, p)
        if self.dense_rows.numel():
            dt_ = self.dense.transpose(1, 2)
            a = a + dt_ @ self.dense
            g = g + (dt_ @ r[:, self.dense_rows][..., None])[..., 0]
        return a, g


def _where(cond: Tensor, new: Tensor | BlockJacobian, old: Tensor | BlockJacobian) -> Tensor | BlockJacobian:
    """Per problem ``new`` where ``cond (B,)`` else ``old`` (same row layout)."""
    if bool(cond.all()):
        return new
    if not bool(cond.any()):
        return old
    if isinstance(new, BlockJacobian):
        return BlockJacobian(
            torch.where(cond[:, None, None, None], new.blocks, old.blocks),
            new.block_rows,
            torch.where(cond[:, None, None], new.dense, old.dense),
            new.dense_rows,
        )
    return torch.where(cond[:, None, None], new, old)


def _compiled_loop(x0: Tensor) -> bool:
    """Whether :func:`solve` runs its per-iteration bookkeeping compiled (:mod:`hands.fitting._compiled`): CPU
    tensors and numba importable (``_COMPILED`` False turns it off, e.g. to compare both paths)."""
    if not _COMPILED or x0.device.type != "cpu":
        return False
    from hands.fitting import _compiled

    return bool(_compiled.AVAILABLE)


def _steps_compiled(a: Tensor, g: Tensor, lam: Tensor, d: Tensor, fixed_diag: Tensor | None, active: Tensor):
    """:func:`_steps_torch` by :func:`hands.fitting._compiled.damped_steps` (``lam`` is raised in place)."""
    from hands.fitting import _compiled

    b, p = g.shape
    dx = torch.empty(b, p, dtype=g.dtype)
    go = torch.empty(b, dtype=torch.bool)
    fd = fixed_diag if fixed_diag is not None else torch.zeros(0, p, dtype=g.dtype)
    _compiled.damped_steps(
        a.contiguous().numpy(),
        g.contiguous().numpy(),
        lam.numpy(),
        d.contiguous().numpy(),
        fd.contiguous().numpy(),
        active.numpy(),
        _CHOL_RETRIES,
        dx.numpy(),
        go.numpy(),
    )
    return dx, go


def _steps_torch(
    a: Tensor, g: Tensor, lam: Tensor, d: Tensor, fixed_diag: Tensor | None, active: Tensor, eye: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Steps ``(A + lambda D) dx = -g`` by batched Cholesky; a problem whose matrix is not numerically positive
    definite gets ``lambda *= 10`` and is factorised again, up to ``_CHOL_RETRIES`` times. Returns ``dx (B, P)``
    (0 where no step is taken), ``go (B,)`` (active and solved) and the damping."""
    b, p = g.shape
    m = a.clone()
    torch.diagonal(m, dim1=1, dim2=2).add_(lam[:, None] * d if fixed_diag is None else lam[:, None] * d + fixed_diag)
    chol, info = torch.linalg.cholesky_ex(m)
    solved = info == 0
    if bool(solved.all()):
        dx = torch.cholesky_solve(-g[:, :, None], chol)[:, :, 0]
    else:  # not numerically positive definite: lambda x10 for those problems, up to _CHOL_RETRIES times
        dx = torch.zeros(b, p, dtype=g.dtype, device=g.device)
        lam_try = lam.clone()
        for _retry in range(_CHOL_RETRIES + 1):
            ok = info == 0
            step = torch.cholesky_solve(-g[:, :, None], torch.where(ok[:, None, None], chol, eye))[:, :, 0]
            dx = torch.where(ok[:, None] & ~solved[:, None], step, dx)
            solved = solved | ok
            if bool(solved[active].all()) or _retry == _CHOL_RETRIES:
                break
            lam_try = torch.where(solved, lam_try, lam_try * 10.0)
            m = a.clone()
            extra = lam_try[:, None] * d
            torch.diagonal(m, dim1=1, dim2=2).add_(extra if fixed_diag is None else extra + fixed_diag)
            chol, info = torch.linalg.cholesky_ex(m)
        lam = torch.where(active, lam_try, lam)
    go = active & solved
    return dx * go[:, None], go, lam


def _normal(jac: Tensor | BlockJacobian, r: Tensor) -> tuple[Tensor, Tensor]:
    if isinstance(jac, BlockJacobian):
        return jac.normal(r)
    jt = jac.transpose(1, 2)
    return jt @ jac, (jt @ r[:, :, None])[:, :, 0]


def _check_residual(r: object, b: int, dtype: torch.dtype, what: str) -> Tensor:
    if not isinstance(r, Tensor):
        raise ValueError(f"lm.solve: {what} must return a torch.Tensor, got {type(r).__name__}")
    if r.dim() != 2 or r.shape[0] != b or r.shape[1] == 0:
        raise ValueError(f"lm.solve: {what} must return (B, R) = ({b}, R>0), got {tuple(r.shape)}")
    if r.dtype != dtype:
        raise ValueError(f"lm.solve: {what} returned {r.dtype}, expected x0's dtype {dtype}")
    return r


def _broadcast_rows(t: Tensor | None, b: int, n: int, name: str, dtype: torch.dtype, device) -> Tensor | None:
    """``(n,)`` or ``(B, n)`` -> ``(B, n)``; ``None`` stays ``None``."""
    if t is None:
        return None
    t = torch.as_tensor(t, device=device)
    if t.shape == (n,):
        t = t.expand(b, n)
    if t.shape != (b, n):
        raise ValueError(f"lm.solve: {name} must be ({n},) or ({b}, {n}), got {tuple(t.shape)}")
    return t.to(dtype)


def color_columns(sparsity: Tensor) -> list[int]:
    """Greedy column colouring of a Jacobian sparsity pattern (Curtis, Powell & Reid 1974).

    Columns of one colour have no nonzero row in common, so one forward-mode tangent (the sum of their unit
    vectors) gives all of them at once.

    Args:
        sparsity: ``(R, P)`` bool, ``True`` where ``d r_i / d x_p`` may be nonzero.

    Returns:
        The colour ``0..C-1`` of every column (``P`` ints, a column without nonzeros gets colour 0).

    Example:
        >>> color_columns(torch.tensor([[True, False, True], [False, True, True]]))
        [0, 0, 1]
    """
    if not isinstance(sparsity, Tensor) or sparsity.dim() != 2 or sparsity.dtype != torch.bool:
        raise ValueError("color_columns: sparsity must be an (R, P) bool tensor")
    packed = sparsity.T.cpu().numpy()
    masks = [int.from_bytes(row.tobytes(), "little") if row.any() else 0 for row in packed.view("uint8")]
    used: list[int] = []  # rows touched by each colour, as bit masks
    colors = []
    for m in masks:
        for c, rows in enumerate(used):
            if not rows & m:
                used[c] |= m
                colors.append(c)
                break
        else:
            colors.append(len(used))
            used.append(m)
    return colors


def _jacobian_forward(
    fn: Callable[[Tensor], Tensor],
    x: Tensor,
    cols: Tensor,
    chunk: int | None,
    sparsity: Tensor | None = None,
    colors: Tensor | None = None,
    with_residual: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """``(B, R, P)`` Jacobian from batched ``jvp`` s: one per free column, or one per colour of ``sparsity``.

    ``cols`` are the columns to fill (the others are 0); with ``sparsity (R, P)`` and ``colors (K,)`` (the
    colour of each of ``cols``), column ``cols[k]`` is read from tangent ``colors[k]`` on its pattern's rows.
    With ``with_residual`` also returns ``fn(x) (B, R)`` (the primal output, computed anyway).
    """
    from torch.func import jvp, vmap

    b, p = x.shape
    k = cols.numel()
    n_t = k if colors is None else int(colors.max()) + 1
    which = torch.arange(k, device=x.device) if colors is None else colors
    tangents = torch.zeros(n_t, b, p, dtype=x.dtype, device=x.device)
    tangents[which, :, cols] = 1.0
    prim, out = vmap(lambda v: jvp(fn, (x,), (v,)), chunk_size=chunk)(tangents)  # (T, B, R) each
    jac = _full_jacobian(out.permute(1, 2, 0)[:, :, which], cols, p, sparsity)  # from (B, R, K)
    return (jac, prim[0]) if with_residual else jac


def _full_jacobian(cols_jac: Tensor, cols: Tensor, p: int, sparsity: Tensor | None) -> Tensor:
    """The ``(B, R, P)`` Jacobian from its free columns ``cols_jac (B, R, K)`` (zero in the fixed ones); with a
    ``sparsity (R, P)`` pattern, entries outside it are zeroed (colouring mixes columns that share no residual)."""
    if sparsity is not None:
        cols_jac = cols_jac * sparsity[:, cols].to(cols_jac.dtype)
    jac = cols_jac.new_zeros(cols_jac.shape[0], cols_jac.shape[1], p)
    jac[:, :, cols] = cols_jac
    return jac


def _jacobian_central(
    fn: Callable[[Tensor], Tensor],
    x: Tensor,
    cols: Tensor,
    rel_step: float,
    chunk: int | None,
    sparsity: Tensor | None = None,
    colors: Tensor | None = None,
    with_residual: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """``(B, R, P)`` Jacobian by central differences, all perturbed points in one ``vmap`` ed call.

    Column ``p`` of problem ``b`` uses the step ``h = rel_step * max(1, |x[b, p]|)``; columns, colours and
    ``with_residual`` (then ``x`` itself is one more point of the call) as in :func:`_jacobian_forward`.
    """
    from torch.func import vmap

    b, p = x.shape
    k = cols.numel()
    n_t = k if colors is None else int(colors.max()) + 1
    which = torch.arange(k, device=x.device) if colors is None else colors
    h = rel_step * x[:, cols].abs().clamp_min(1.0)  # (B, K)
    steps = torch.zeros(n_t, b, p, dtype=x.dtype, device=x.device)
    steps[which, :, cols] = h.T
    points = [x[None], x + steps, x - steps] if with_residual else [x + steps, x - steps]
    out = vmap(fn, chunk_size=chunk)(torch.cat(points))  # (2T [+ 1], B, R)
    o = int(with_residual)
    cols_jac = (out[o : o + n_t] - out[o + n_t :]).permute(1, 2, 0)[:, :, which] / (2.0 * h[:, None, :])
    jac = _full_jacobian(cols_jac, cols, p, sparsity)
    return (jac, out[0]) if with_residual else jac


def _jacobian_reverse(
    fn: Callable[[Tensor], Tensor], x: Tensor, n_res: int, chunk: int | None, with_residual: bool = False
) -> Tensor | tuple[Tensor, Tensor]:
    """``(B, R, P)`` Jacobian from one batched ``vjp`` per residual (and ``fn(x)`` with ``with_residual``)."""
    from torch.func import vjp, vmap

    b = x.shape[0]
    r, pullback = vjp(fn, x)
    eye = torch.eye(n_res, dtype=x.dtype, device=x.device)[:, None, :].expand(n_res, b, n_res)
    (rows,) = vmap(pullback, chunk_size=chunk)(eye)  # (R, B, P)
    return (rows.permute(1, 0, 2), r) if with_residual else rows.permute(1, 0, 2)


def solve(
    residual_fn: Callable[[Tensor], Tensor],
    x0: Tensor,
    *,
    jacobian: str | Callable[[Tensor], Tensor] = "auto",
    iterations: int = 10,
    damping: float = 1e-3,
    mode: str = "marquardt",
    fixed: Tensor | None = None,
    weights: Tensor | None = None,
    ftol: float = 1e-10,
    xtol: float = 1e-10,
    gtol: float = 0.0,
    max_damping: float = 1e16,
    min_damping: float = 0.0,
    jac_sparsity: Tensor | None = None,
    fd_step: float | None = None,
    lookahead: bool = False,
    jacobian_chunk_size: int | None = None,
) -> LMResult:
    """Minimise ``1/2 sum_i w_i r_i(x)^2`` for ``B`` independent problems by Levenberg-Marquardt.

    Args:
        residual_fn: ``x (B, P) -> r (B, R)``, same dtype and device as ``x``; row ``b`` of ``r`` must depend
            only on row ``b`` of ``x``. Units are the caller's (a residual's unit is that of its ``sqrt`` weight
            times its term). Must be traceable by ``torch.func`` unless ``jacobian`` is a callable.
        x0: ``(B, P)`` float32 or float64 starting points (CPU or GPU; everything stays on its device).
        jacobian: ``"auto"`` (``"forward"`` when the free parameters are at most ``R``, else ``"reverse"``),
            ``"forward"``, ``"reverse"`` (``torch.func``, exact), ``"central"`` (central differences of the
            batched residual, ``2 P`` points or 2 per colour of ``jac_sparsity`` in one ``vmap`` ed call: no
            autodiff overhead, several times faster than ``"forward"`` for dispatch-bound residuals such as a
            hand model at small batch, relative error ~``fd_step^2``), or a callable ``x (B, P) -> J (B, R, P)`` with
            ``J[b, i, p] = d r[b, i] / d x[b, p]`` of the unweighted residuals (or a :class:`BlockJacobian`,
            then without ``weights`` and ``fixed``). A callable whose attribute ``returns_residual`` is True
            returns ``(J, r)`` (the residuals at the same point), which ``lookahead`` uses.
        iterations: maximum LM iterations ``N >= 0`` (the thesis uses 10 per frame).
        damping: initial ``lambda > 0`` (relative to ``diag(J^T J)`` in Marquardt mode).
        mode: ``"marquardt"`` (``D = diag(J^T J)``, scale-invariant) or ``"levenberg"`` (``D = I``).
        fixed: ``(P,)`` or ``(B, P)`` bool, ``True`` = keep that parameter at its ``x0`` value.
        weights: ``(R,)`` or ``(B, R)`` non-negative per-residual weights ``w`` (cost ``1/2 sum w r^2``).
        ftol: relative cost reduction of an accepted step below which a problem stops.
        xtol: relative step size ``||dx|| / (||x|| + xtol)`` below which a problem stops.
        gtol: a problem stops when ``max |J^T W r| <= gtol`` (0: only at an exact stationary point).
        max_damping: a problem whose ``lambda`` exceeds this stops (no step reduces its cost any more).
        min_damping: floor of ``lambda``; raise it (e.g. to 1e-6) for float32 problems with nearly
            degenerate parameter combinations, where a tiny ``lambda`` gives steps made of rounding noise.
        jac_sparsity: ``(R, P)`` bool, ``True`` where ``d r_i / d x_p`` can be nonzero in any problem (the
            structure, not the values at one point). ``"forward"`` and ``"central"`` then need one tangent
            (pair of points) per colour of :func:`color_columns` instead of one per parameter (e.g. two hands
            with their own residuals: 49 colours for the 122 parameters of ``benchmarks/bench_lm.py``). An
            entry outside the pattern MUST be zero: it would corrupt the columns sharing its colour. Ignored
            by an analytic Jacobian and by ``"reverse"``; ``"auto"`` picks forward mode when it is given.
        fd_step: relative step of ``"central"``: ``h = fd_step * max(1, |x_p|)`` (default ``eps^(1/3)`` of
            the dtype: 4.9e-3 in float32, 6.1e-6 in float64).
        lookahead: evaluate the Jacobian at every trial point in the same batched call as its residuals
            (``torch.func``, ``"central"`` and ``returns_residual`` Jacobians): one call per iteration instead of
            two after an
            accepted step, a wasted Jacobian after a rejected one. Same iterates up to rounding; faster when steps are
            mostly accepted and the residual is dispatch-bound (small batches, e.g. frame-by-frame tracking).
        jacobian_chunk_size: ``chunk_size`` for ``torch.func.vmap`` over the Jacobian's columns/rows (None:
            all at once; set it to bound memory).

    Returns:
        :class:`LMResult`.

    Raises:
        ValueError: bad shapes, dtypes or options (one line naming the argument).
    """
    if not isinstance(x0, Tensor) or x0.dim() != 2 or 0 in x0.shape:
        got = tuple(x0.shape) if isinstance(x0, Tensor) else type(x0).__name__
        raise ValueError(f"lm.solve: x0 must be a (B, P) tensor with B, P > 0, got {got}")
    if x0.dtype not in (torch.float32, torch.float64):
        raise ValueError(f"lm.solve: x0 must be float32 or float64, got {x0.dtype}")
    if mode not in MODES:
        raise ValueError(f"lm.solve: mode must be one of {MODES}, got {mode!r}")
    if not callable(jacobian) and jacobian not in JACOBIANS:
        raise ValueError(f"lm.solve: jacobian must be one of {JACOBIANS} or a callable, got {jacobian!r}")
    if int(iterations) != iterations or iterations < 0:
        raise ValueError(f"lm.solve: iterations must be an integer >= 0, got {iterations!r}")
    if not 0 <= min_damping <= damping < max_damping or damping <= 0:
        raise ValueError(
            f"lm.solve: need 0 <= min_damping <= damping < max_damping and damping > 0, got "
            f"{min_damping!r}, {damping!r}, {max_damping!r}"
        )
    if min(ftol, xtol, gtol) < 0:
        raise ValueError(f"lm.solve: tolerances must be >= 0, got ftol={ftol}, xtol={xtol}, gtol={gtol}")

    dt, dev = x0.dtype, x0.device
    b, p = x0.shape
    x = x0.detach().clone(memory_format=torch.contiguous_format)
    fast = _compiled_loop(x0)
    if fast:
        from hands.fitting import _compiled
    free = torch.ones(b, p, dtype=torch.bool, device=dev)
    if fixed is not None:
        fixed_t = torch.as_tensor(fixed, device=dev)
        if fixed_t.dtype != torch.bool:
            raise ValueError(f"lm.solve: fixed must be a bool mask, got {fixed_t.dtype}")
        free = ~_broadcast_rows(fixed_t, b, p, "fixed", torch.bool, dev)
    cols = torch.nonzero(free.any(0)).flatten()  # parameters free in at least one problem

    n_res_evals = 0

    def raw(xx: Tensor) -> Tensor:
        return residual_fn(xx)

    # a returns_residual Jacobian with lookahead gives the starting residuals too: one call at x0, not two
    first = None
    with torch.no_grad():
        if lookahead and callable(jacobian) and bool(getattr(jacobian, "returns_residual", False)) and weights is None:
            first = jacobian(x)
            if not isinstance(first, tuple) or len(first) != 2:
                raise ValueError("lm.solve: a returns_residual jacobian must return (J, r)")
            r = _check_residual(first[1], b, dt, "jacobian (its residual)")
        else:
            r = _check_residual(raw(x), b, dt, "residual_fn")
            n_res_evals += 1
    n_r = r.shape[1]
    sqrt_w = None
    if weights is not None:
        w = _broadcast_rows(weights, b, n_r, "weights", dt, dev)
        if not bool(torch.isfinite(w).all()) or bool((w < 0).any()):
            raise ValueError("lm.solve: weights must be finite and >= 0")
        sqrt_w = w.sqrt()

    def weighted(xx: Tensor) -> Tensor:
        rr = residual_fn(xx)
        return rr if sqrt_w is None else rr * sqrt_w

    if fd_step is None:
        fd_step = torch.finfo(dt).eps ** (1.0 / 3.0)
    if not fd_step > 0:
        raise ValueError(f"lm.solve: fd_step must be > 0, got {fd_step!r}")
    sparsity = colors = None
    if jac_sparsity is not None:
        sparsity = torch.as_tensor(jac_sparsity, device=dev)
        if sparsity.dtype != torch.bool or tuple(sparsity.shape) != (n_r, p):
            raise ValueError(
                f"lm.solve: jac_sparsity must be a ({n_r}, {p}) bool tensor, got {tuple(sparsity.shape)} "
                f"{sparsity.dtype}"
            )
        colors = torch.tensor(color_columns(sparsity[:, cols]), dtype=torch.long, device=dev)
    mode_j = jacobian
    if mode_j == "auto":
        mode_j = "forward" if sparsity is not None or cols.numel() <= n_r else "reverse"

    def jac_fn(xx: Tensor, with_residual: bool = False, given=None) -> Tensor | tuple[Tensor, Tensor]:
        """Weighted ``(B, R, P)`` Jacobian at ``xx`` (and the weighted residual with ``with_residual``); ``given``:
        the callable's result at ``xx`` if it was already called there."""
        rr = None
        if callable(mode_j):
            with torch.no_grad():
                jj = mode_j(xx) if given is None else given
            if isinstance(jj, tuple):  # a callable with returns_residual: (J, r)
                jj, rr = jj
                rr = _check_residual(rr, b, dt, "jacobian (its residual)")
                rr = rr if sqrt_w is None else rr * sqrt_w
            if with_residual and rr is None:
                with torch.no_grad():
                    rr = weighted(xx)
            if isinstance(jj, BlockJacobian):
                if tuple(jj.shape) != (b, n_r, p) or jj.blocks.dtype != dt:
                    raise ValueError(f"lm.solve: jacobian must return ({b}, {n_r}, {p}) {dt}, got {jj.shape}")
                if sqrt_w is not None or free_f is not None:
                    raise ValueError("lm.solve: a BlockJacobian takes neither weights nor fixed parameters")
                return (jj, rr) if with_residual else jj
            if not isinstance(jj, Tensor) or tuple(jj.shape) != (b, n_r, p) or jj.dtype != dt:
                got = tuple(jj.shape) if isinstance(jj, Tensor) else type(jj).__name__
                raise ValueError(f"lm.solve: jacobian must return ({b}, {n_r}, {p}) {dt}, got {got}")
            jj = jj if sqrt_w is None else jj * sqrt_w[:, :, None]
        elif cols.numel() == 0:  # every parameter fixed
            jj = torch.zeros(b, n_r, p, dtype=dt, device=dev)
            rr = weighted(xx) if with_residual else None
        elif mode_j == "forward":
            jj = _jacobian_forward(weighted, xx, cols, jacobian_chunk_size, sparsity, colors, with_residual)
        elif mode_j == "central":
            jj = _jacobian_central(weighted, xx, cols, fd_step, jacobian_chunk_size, sparsity, colors, with_residual)
        else:
            jj = _jacobian_reverse(weighted, xx, n_r, jacobian_chunk_size, with_residual)
        if isinstance(jj, tuple):
            jj, rr = jj
        jj = jj if free_f is None else jj * free_f[:, None, :]
        return (jj, rr) if with_residual else jj

    use_lookahead = bool(lookahead) and (not callable(mode_j) or bool(getattr(mode_j, "returns_residual", False)))

    # Constants of the loop, made once (the loop is dispatch-bound for small problems: few, allocation-free ops).
    free_f = None if bool(free.all()) else free.to(dt)
    lam_floor = max(float(min_damping), torch.finfo(dt).tiny)
    with torch.no_grad():
        if sqrt_w is not None:
            r = r * sqrt_w
        if fast:  # updated in place by the compiled loop: our own copy
            r = r.clone(memory_format=torch.contiguous_format)
        cost = 0.5 * (r * r).sum(1)
        if not bool(torch.isfinite(cost).all()):
            raise ValueError("lm.solve: residual_fn is not finite at x0")
        lam = torch.full((b,), float(damping), dtype=dt, device=dev)
        nu = torch.full((b,), 2.0, dtype=dt, device=dev)
        two = torch.full((b,), 2.0, dtype=dt, device=dev)
        status = torch.zeros(b, dtype=torch.long, device=dev)
        n_iter = torch.zeros(b, dtype=torch.long, device=dev)
        eye = torch.eye(p, dtype=dt, device=dev)
        # fixed parameters: their rows/columns of A are 0 and their diagonal is 1, so dx = 0 there
        fixed_diag = None if free_f is None else 1.0 - free_f
        diag_max = torch.zeros(b, p, dtype=dt, device=dev)
        d = torch.ones(b, p, dtype=dt, device=dev) if free_f is None else free_f.clone()
        hist_cost, hist_lam, hist_acc = [cost.clone()], [lam.clone()], []
        n_jac = 0
        need_jac = True
        jac = None
        for _ in range(int(iterations)):
            active = status == 0
            if need_jac:
                if not use_lookahead or jac is None:
                    jac = jac_fn(x, given=first)
                    first = None
                    n_jac += 1
                a, g = _normal(jac, r)  # (B, P, P), (B, P)
                if mode == "marquardt":
                    diag_max = torch.maximum(diag_max, torch.diagonal(a, dim1=1, dim2=2))
                    # the floor keeps a free parameter without influence (zero column) from making A + lambda D
                    # singular
                    floor = torch.finfo(dt).eps * diag_max.amax(1, keepdim=True).clamp_min(1.0)
                    d = diag_max.clamp_min(floor)
                    if free_f is not None:
                        d = d * free_f
            if gtol > 0:
                stationary = active & (g.abs().amax(1) <= gtol)
            else:
                stationary = active & (g == 0).all(1)
            status.masked_fill_(stationary, 1)
            active = active & ~stationary
            if not bool(active.any()):
                break
            n_iter += active
            if fast:
                dx, go = _steps_compiled(a, g, lam, d, fixed_diag, active)  # lam raised in place where retried
            else:
                dx, go, lam = _steps_torch(a, g, lam, d, fixed_diag, active, eye)
            if free_f is not None:
                dx = dx * free_f
            x_new = x + dx
            if use_lookahead:
                jac_new, r_new = jac_fn(x_new, with_residual=True)
                n_jac += 1
            else:
                r_new = _check_residual(raw(x_new), b, dt, "residual_fn")
                n_res_evals += 1
                if sqrt_w is not None:
                    r_new = r_new * sqrt_w
            if fast:  # x, r, cost, lam, nu, status in place
                accept = torch.empty(b, dtype=torch.bool)
                _compiled.accept_steps(
                    x.numpy(), x_new.numpy(), r.numpy(), r_new.contiguous().numpy(), cost.numpy(), dx.numpy(),
                    g.contiguous().numpy(), lam.numpy(), d.contiguous().numpy(), nu.numpy(), status.numpy(),
                    go.numpy(), active.numpy(), float(ftol), float(xtol), lam_floor, float(max_damping),
                    torch.finfo(dt).tiny, accept.numpy(),
                )  # fmt: skip
            else:
                cost_new = torch.nan_to_num(0.5 * (r_new * r_new).sum(1), nan=torch.inf)
                pred = 0.5 * (dx * (lam[:, None] * d * dx - g)).sum(1)
                actual = cost - cost_new
                accept = go & (actual > 0) & (pred > 0)
                rejected = active & ~accept
                # Nielsen's damping update: accepted lambda *= max(1/3, 1 - (2 rho - 1)^3), nu = 2; rejected
                # lambda *= nu, nu *= 2
                rho = actual / pred.abs().clamp_min(torch.finfo(dt).tiny)
                shrink = (1.0 - (2.0 * rho - 1.0) ** 3).clamp_min(1.0 / 3.0)
                factor = torch.where(accept, shrink, torch.where(rejected, nu, torch.ones_like(nu)))
                lam = (lam * factor).clamp_min(lam_floor)
                nu = torch.where(accept, two, torch.where(rejected, nu * 2.0, nu))
                small_f = accept & (actual <= ftol * cost)
                small_x = accept & (dx.norm(dim=1) <= xtol * (x.norm(dim=1) + xtol))
                x = torch.where(accept[:, None], x_new, x)
                r = torch.where(accept[:, None], r_new, r)
                cost = torch.where(accept, cost_new, cost)
                open_ = status == 0
                status.masked_fill_(open_ & small_f, 2)
                status.masked_fill_(open_ & ~small_f & small_x, 3)
                status.masked_fill_((status == 0) & (lam > max_damping), 4)
            if use_lookahead:
                jac = _where(accept, jac_new, jac)
            need_jac = bool(accept.any())
            hist_cost.append(cost.clone() if fast else cost)
            hist_lam.append(lam.clone() if fast else lam)
            hist_acc.append(accept)
        empty_acc = torch.zeros(0, b, dtype=torch.bool, device=dev)
        return LMResult(
            x=x,
            cost=cost,
            iterations=n_iter,
            converged=status > 0,
            status=status,
            damping=lam,
            history_cost=torch.stack(hist_cost),
            history_damping=torch.stack(hist_lam),
            history_accepted=torch.stack(hist_acc) if hist_acc else empty_acc,
            n_residual_evals=n_res_evals,
            n_jacobian_evals=n_jac,
        )
