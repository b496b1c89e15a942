"""Compiled per-iteration bookkeeping of :func:`hands.fitting.lm.solve` for CPU tensors (numba, optional).

At a small batch (one tracked sequence: ``B = 1``) the LM loop's own work is ~60 torch operations per
iteration on ``(B,)`` and ``(B, P)`` tensors, each a few microseconds of dispatch. These two loops do the same
per problem, in one call each:

* :func:`damped_steps`: ``(A + lambda D) dx = -g`` by Cholesky (LAPACK ``potrf`` through numpy) and two
  triangular substitutions, ``lambda *= 10`` and again for a matrix that is not numerically positive definite
  (up to ``retries`` times), ``dx = 0`` for a finished problem;
* :func:`accept_steps`: the new cost, the gain ratio, Nielsen's damping update, accept/reject and the stopping
  tests, updating ``x``, ``r``, ``cost``, ``lambda``, ``nu`` and ``status`` in place.

The formulas are those of the torch loop in :func:`~hands.fitting.lm.solve` (its docstring); sums accumulate in
float64, so iterates agree with the torch path to rounding (tests/fitting/test_lm_compiled.py).
"""

from __future__ import annotations

import numpy as np

from hands._numba import AVAILABLE, njit  # noqa: F401 - AVAILABLE is read as this module's attribute


@njit(cache=True)
def damped_steps(a, g, lam, d, fixed_diag, active, retries, dx, solved):  # pragma: no cover
    """Damped Gauss-Newton steps of every active problem.

    Args:
        a: ``(B, P, P)`` ``J^T J``; g: ``(B, P)`` ``J^T r``; lam: ``(B,)`` damping (raised in place for a
            problem that needed retries); d: ``(B, P)`` the damping's diagonal ``D``; fixed_diag: ``(B, P)`` 1 on
            fixed parameters (``(0, P)``: none); active: ``(B,)`` bool; retries: most ``x10`` raises.
        dx: ``(B, P)`` out, the steps (0 where not solved); solved: ``(B,)`` bool out.
    """
    nb, p = g.shape
    m = np.empty((p, p), dtype=a.dtype)
    y = np.empty(p)
    has_fixed = fixed_diag.shape[0] > 0
    for b in range(nb):
        for i in range(p):
            dx[b, i] = 0.0
        solved[b] = False
        if not active[b]:
            continue
        lt = lam[b]
        for attempt in range(retries + 1):
            for i in range(p):
                for j in range(p):
                    m[i, j] = a[b, i, j]
                extra = lt * d[b, i]
                if has_fixed:
                    extra = extra + fixed_diag[b, i]
                m[i, i] += extra
            ok = True
            try:
                low = np.linalg.cholesky(m)
            except Exception:  # noqa: BLE001 - not positive definite, or not finite
                ok = False
                low = m
            if ok:
                for i in range(p):  # L y = -g
                    s = -np.float64(g[b, i])
                    for k in range(i):
                        s -= low[i, k] * y[k]
                    y[i] = s / low[i, i]
                for i in range(p - 1, -1, -1):  # L^T dx = y
                    s = y[i]
                    for k in range(i + 1, p):
                        s -= low[k, i] * dx[b, k]
                    dx[b, i] = s / low[i, i]
                solved[b] = True
                break
            if attempt < retries:
                lt = lt * 10.0
        lam[b] = lt


@njit(cache=True)
def accept_steps(
    x, x_new, r, r_new, cost, dx, g, lam, d, nu, status, go, active, ftol, xtol, lam_floor, max_damping, tiny, accept
):  # pragma: no cover
    """Gain ratio, Nielsen's damping update, accept/reject and the stopping tests (in place).

    Args:
        x, x_new, dx: ``(B, P)``; r, r_new: ``(B, R)`` residuals at ``x`` and ``x_new`` (weighted); cost:
            ``(B,)`` at ``x``; g ``(B, P)``, lam ``(B,)``, d ``(B, P)`` of the step; nu ``(B,)``; status ``(B,)``
            int64; go: ``(B,)`` bool, a step was taken; active: ``(B,)`` bool; ftol, xtol, lam_floor,
            max_damping as :func:`~hands.fitting.lm.solve`; tiny: the dtype's smallest normal number.
        accept: ``(B,)`` bool out. ``x``, ``r``, ``cost`` take the accepted problems' new values; ``lam``,
            ``nu`` and ``status`` are updated.
    """
    nb, p = x.shape
    n_r = r.shape[1]
    one = np.empty(1, dtype=x.dtype)  # rounds the new cost to the dtype, as the torch loop's
    for b in range(nb):
        s = 0.0
        for i in range(n_r):
            s += np.float64(r_new[b, i]) * r_new[b, i]
        cost_new = 0.5 * s
        if np.isnan(cost_new):
            cost_new = np.inf
        one[0] = cost_new
        cost_new = one[0]
        s = 0.0
        for i in range(p):
            s += np.float64(dx[b, i]) * (lam[b] * d[b, i] * dx[b, i] - g[b, i])
        pred = 0.5 * s
        actual = np.float64(cost[b]) - cost_new
        acc = go[b] and actual > 0.0 and pred > 0.0
        rejected = active[b] and not acc
        rho = actual / max(abs(pred), tiny)
        shrink = max(1.0 - (2.0 * rho - 1.0) ** 3, 1.0 / 3.0)
        if acc:
            factor = shrink
        elif rejected:
            factor = np.float64(nu[b])
        else:
            factor = 1.0
        lam_new = max(lam[b] * factor, lam_floor)
        if acc:
            nu[b] = 2.0
        elif rejected:
            nu[b] = nu[b] * 2.0
        small_f = acc and actual <= ftol * cost[b]
        small_x = False
        if acc:
            sx = 0.0
            sd = 0.0
            for i in range(p):
                sx += np.float64(x[b, i]) * x[b, i]
                sd += np.float64(dx[b, i]) * dx[b, i]
            small_x = np.sqrt(sd) <= xtol * (np.sqrt(sx) + xtol)
            for i in range(p):
                x[b, i] = x_new[b, i]
            for i in range(n_r):
                r[b, i] = r_new[b, i]
            cost[b] = cost_new
        if status[b] == 0:
            if small_f:
                status[b] = 2
            elif small_x:
                status[b] = 3
        lam[b] = lam_new
        if status[b] == 0 and lam[b] > max_damping:
            status[b] = 4
        accept[b] = acc


@njit(cache=True)
def block_normal(blocks, block_rows, dense, dense_rows, r, a, g):  # pragma: no cover
    """``J^T J`` and ``J^T r`` of a :class:`~hands.fitting.lm.BlockJacobian`, skipping its zero entries (a
    hand-model residual depends on ~25 of a hand's 61 parameters): each row adds ``J_ri J_r.`` to row ``i`` of
    ``A`` for its nonzero ``J_ri`` only (the inner loop over the columns vectorises).

    Args:
        blocks ``(B, H, Rh, Pb)``, block_rows ``(H, Rh)``, dense ``(B, Rd, P)``, dense_rows ``(Rd,)``: the
        Jacobian; r ``(B, R)`` the residuals. Outputs (overwritten): a ``(B, P, P)``, g ``(B, P)``.
    """
    nb, nh, nr, pb = blocks.shape
    p = nh * pb
    for b in range(nb):
        for i in range(p):
            g[b, i] = 0.0
            for j in range(p):
                a[b, i, j] = 0.0
        for h in range(nh):
            o = h * pb
            for k in range(nr):
                rk = r[b, block_rows[h, k]]
                for i in range(pb):
                    v = blocks[b, h, k, i]
                    if v == 0.0:
                        continue
                    g[b, o + i] += v * rk
                    for j in range(pb):
                        a[b, o + i, o + j] += v * blocks[b, h, k, j]
        for k in range(dense.shape[1]):
            rk = r[b, dense_rows[k]]
            for i in range(p):
                v = dense[b, k, i]
                if v == 0.0:
                    continue
                g[b, i] += v * rk
                for j in range(p):
                    a[b, i, j] += v * dense[b, k, j]
