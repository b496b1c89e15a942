"""Compiled loops of :meth:`hands.papers.rgb2hands.energies.StackedPoser.jacobian` (numba, optional).

The torch formulation of the skinned points' Jacobian is ~10 passes over a ``(B, 2, n, 3, 61)`` array with
broadcasts and permutes; these loops compute each point's ``3 x 61`` block once, in registers, with the skinning
weights' sparsity (about 5 of 16 joints per vertex). Same formulas, same layout, the same numbers to rounding
(tests/papers/test_rgb2hands_jacobian.py compares both paths). ``AVAILABLE`` is False when numba does not import;
the torch path is then used.

Column layout of the last axis (61, :func:`~hands.papers.rgb2hands.energies.split_params`): ``0..9`` betas,
``10 + 3 (m - 1) + i`` articulation of joint ``m >= 1``, ``55 + i`` global rotation, ``58..60`` translation.
"""

from __future__ import annotations

import numpy as np

from hands._numba import AVAILABLE, njit  # noqa: F401 - AVAILABLE is read (and patched) as this module's attribute


@njit(cache=True, fastmath=True, inline="always")
def _rotation_columns(out_j, b, h, v, omega, m, z0, z1, z2):  # pragma: no cover
    """``out_j[b, h, v, :, cols of w_m] = omega[b, h, m, :, i] x z`` for the three axes ``i`` of joint ``m``."""
    for i in range(3):
        o0, o1, o2 = omega[b, h, m, 0, i], omega[b, h, m, 1, i], omega[b, h, m, 2, i]
        col = 55 + i if m == 0 else 10 + 3 * (m - 1) + i
        out_j[b, h, v, 0, col] = o1 * z2 - o2 * z1
        out_j[b, h, v, 1, col] = o2 * z0 - o0 * z2
        out_j[b, h, v, 2, col] = o0 * z1 - o1 * z0


@njit(cache=True, fastmath=True, inline="always")
def _zero_point(out_j, b, h, v):  # pragma: no cover
    for a in range(3):
        for col in range(out_j.shape[4]):
            out_j[b, h, v, a, col] = 0.0


@njit(cache=True, fastmath=True)
def vertex_jacobian(q, offs, c, omega, e, vt, dp, sdirs, skin_j, skin_w, desc, cor, out_x, out_j):  # pragma: no cover
    """Skinned vertices with pose correctives.

    Args:
        q: ``(B, 2, 16, 3, 3)`` world rotations; offs: ``(B, 2, 16, 3)`` translations of ``A_k``;
        c: ``(B, 2, 16, 3)`` world joint positions; omega: ``(B, 2, 16, 3, 3)`` angular velocities (columns);
        e: ``(B, 2, 16, 3, 10)`` ``dc_k/dbeta - Q_k dJ_k/dbeta``; vt: ``(B, 2, n, 3)`` rest vertices;
        dp: ``(2, 15, B, 3, n, 3)`` ``d p~ / d w_m,i`` (corrective offsets); sdirs: ``(2, n, 3, 10)``;
        skin_j, skin_w: ``(2, n, K)`` the nonzero skinning joints and weights (weight 0 = padding);
        desc: ``(16, 16)`` ``desc[m, j] = 1`` when ``j`` is ``m`` or below it; cor: ``(2, n, 15)`` 1 where the
        vertex has pose correctives of joint ``m + 1`` (``dp`` is not read elsewhere; the built-in hand has none).
        out_x: ``(B, 2, n, 3)`` posed vertices (before the translation); out_j: ``(B, 2, n, 3, 61)`` (every
        entry written).
    """
    nb, _, n, _ = vt.shape
    nk_max = skin_j.shape[2]
    nj = q.shape[2]
    y = np.empty((nk_max, 3), dtype=vt.dtype)
    m_bl = np.empty((3, 3), dtype=vt.dtype)
    # each joint's ancestors (itself included): the rotations whose subtree holds it
    anc = np.zeros((nj, nj), dtype=np.int64)
    n_anc = np.zeros(nj, dtype=np.int64)
    for j in range(nj):
        for m in range(nj):
            if desc[m, j] != 0.0:
                anc[j, n_anc[j]] = m
                n_anc[j] += 1
    zs = np.empty((nj, 3))
    wms = np.empty(nj)
    for b in range(nb):
        for h in range(2):
            for v in range(n):
                _zero_point(out_j, b, h, v)
                nk = 0  # the vertex's nonzero weights come first, padding (weight 0) after
                while nk < nk_max and skin_w[h, v, nk] != 0.0:
                    nk += 1
                p0, p1, p2 = vt[b, h, v, 0], vt[b, h, v, 1], vt[b, h, v, 2]
                for a in range(3):
                    for d in range(3):
                        m_bl[a, d] = 0.0
                x0 = 0.0
                x1 = 0.0
                x2 = 0.0
                for k in range(nk):
                    j = skin_j[h, v, k]
                    w = skin_w[h, v, k]
                    for a in range(3):
                        y[k, a] = q[b, h, j, a, 0] * p0 + q[b, h, j, a, 1] * p1 + q[b, h, j, a, 2] * p2
                        y[k, a] += offs[b, h, j, a]
                        for d in range(3):
                            m_bl[a, d] += w * q[b, h, j, a, d]
                    x0 += w * y[k, 0]
                    x1 += w * y[k, 1]
                    x2 += w * y[k, 2]
                out_x[b, h, v, 0] = x0
                out_x[b, h, v, 1] = x1
                out_x[b, h, v, 2] = x2
                # rotations: omega_m,i x (sum_{j in D(m)} w_j (A_j p~) - W_m c_m), the sums over the weights in
                # their order, each weight added to the joints above it
                for m in range(nj):
                    zs[m, 0] = 0.0
                    zs[m, 1] = 0.0
                    zs[m, 2] = 0.0
                    wms[m] = 0.0
                for k in range(nk):
                    j = skin_j[h, v, k]
                    w = skin_w[h, v, k]
                    for t in range(n_anc[j]):
                        m = anc[j, t]
                        zs[m, 0] += w * y[k, 0]
                        zs[m, 1] += w * y[k, 1]
                        zs[m, 2] += w * y[k, 2]
                        wms[m] += w
                for m in range(nj):
                    wm = wms[m]
                    if wm == 0.0:
                        continue
                    z0 = zs[m, 0] - wm * c[b, h, m, 0]
                    z1 = zs[m, 1] - wm * c[b, h, m, 1]
                    z2 = zs[m, 2] - wm * c[b, h, m, 2]
                    _rotation_columns(out_j, b, h, v, omega, m, z0, z1, z2)
                # pose correctives: M d p~ / d w_m,i
                for m in range(1, nj):
                    if cor[h, v, m - 1] == 0:
                        continue
                    for i in range(3):
                        d0 = dp[h, m - 1, b, i, v, 0]
                        d1 = dp[h, m - 1, b, i, v, 1]
                        d2 = dp[h, m - 1, b, i, v, 2]
                        col = 10 + 3 * (m - 1) + i
                        for a in range(3):
                            out_j[b, h, v, a, col] += m_bl[a, 0] * d0 + m_bl[a, 1] * d1 + m_bl[a, 2] * d2
                # shape: M S + sum_k w_k E_k
                for a in range(3):
                    for ll in range(10):
                        s = m_bl[a, 0] * sdirs[h, v, 0, ll] + m_bl[a, 1] * sdirs[h, v, 1, ll]
                        s += m_bl[a, 2] * sdirs[h, v, 2, ll]
                        for k in range(nk):
                            s += skin_w[h, v, k] * e[b, h, skin_j[h, v, k], a, ll]
                        out_j[b, h, v, a, ll] = s
                    out_j[b, h, v, a, 58 + a] = 1.0


@njit(cache=True, fastmath=True)
def rigid_jacobian(q, offs, c, omega, dc, r_rest, r_dirs, jdirs, joint, desc, out_x, out_j):  # pragma: no cover
    """Points carried by one joint (the joints themselves, the sphere centres): ``x = Q_j r + offs_j``.

    Args:
        q, offs, c, omega: as :func:`vertex_jacobian`; dc: ``(B, 2, 16, 3, 10)`` ``dc_k/dbeta``;
        r_rest: ``(B, 2, N, 3)`` rest positions; r_dirs: ``(2, N, 3, 10)`` their shape directions;
        jdirs: ``(2, 16, 3, 10)`` rest joint shape directions; joint: ``(2, N)`` the carrying joint.
        out_x: ``(B, 2, N, 3)``; out_j: ``(B, 2, N, 3, 61)`` (every entry written).
    """
    nb, _, n, _ = r_rest.shape
    nj = q.shape[2]
    for b in range(nb):
        for h in range(2):
            for v in range(n):
                _zero_point(out_j, b, h, v)
                j = joint[h, v]
                x = np.empty(3, dtype=r_rest.dtype)
                for a in range(3):
                    x[a] = (
                        q[b, h, j, a, 0] * r_rest[b, h, v, 0]
                        + q[b, h, j, a, 1] * r_rest[b, h, v, 1]
                        + q[b, h, j, a, 2] * r_rest[b, h, v, 2]
                        + offs[b, h, j, a]
                    )
                    out_x[b, h, v, a] = x[a]
                for m in range(nj):
                    if desc[m, j] == 0.0:
                        continue
                    _rotation_columns(out_j, b, h, v, omega, m, x[0] - c[b, h, m, 0], x[1] - c[b, h, m, 1],
                                      x[2] - c[b, h, m, 2])  # fmt: skip
                for a in range(3):
                    for ll in range(10):
                        s = dc[b, h, j, a, ll]
                        for d in range(3):
                            s += q[b, h, j, a, d] * (r_dirs[h, v, d, ll] - jdirs[h, j, d, ll])
                        out_j[b, h, v, a, ll] = s
                    out_j[b, h, v, a, 58 + a] = 1.0


def sparse_skin(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(2, n, 16)`` skinning weights -> the nonzero joints ``(2, n, K)`` int64 and weights ``(2, n, K)``
    (``K`` = the most nonzero weights of any point; padding: joint 0, weight 0)."""
    nz = weights != 0
    k = max(int(nz.sum(-1).max()), 1)
    joints = np.zeros((*weights.shape[:2], k), np.int64)
    w = np.zeros((*weights.shape[:2], k), weights.dtype)
    for h in range(weights.shape[0]):
        for v in range(weights.shape[1]):
            idx = np.flatnonzero(nz[h, v])
            joints[h, v, : idx.size] = idx
            w[h, v, : idx.size] = weights[h, v, idx]
    return joints, w


@njit(cache=True, fastmath=True)
def vertex_rows(jv, xv, kmat, valid, c_dense, c_intra, root_dz, out, off_dense, off_intra):  # pragma: no cover
    """The dense-matching and intra-depth rows of the fit vertices straight into a block Jacobian.

    Args:
        jv: ``(B, 2, Vf, 3, 61)`` vertex Jacobians; xv: ``(B, 2, Vf, 3)`` posed vertices (camera frame, m);
        kmat: ``(3, 3)`` intrinsics; valid: ``(B, 2, Vf)`` 1 = matched and seen, 0 = no residual;
        c_dense: ``sqrt(lambda_d) x pixel scale``; c_intra: ``sqrt(lambda_intra)``;
        root_dz: ``(B, 2, 61)`` the derivative of each hand's root depth;
        out: ``(B, 2, Rh, 61)`` the blocks; rows ``off_dense + 2 v + (0: u, 1: v)`` and ``off_intra + v``.
        ``d Pi / d x = [[fx / z, s / z, -(fx x + s y) / z^2], [0, fy / z, -fy y / z^2]]``.
    """
    nb, _, n, _, npar = jv.shape
    fx, s, fy = kmat[0, 0], kmat[0, 1], kmat[1, 1]
    for b in range(nb):
        for h in range(2):
            for v in range(n):
                w = valid[b, h, v]
                ru = off_dense + 2 * v
                ri = off_intra + v
                if w == 0.0:
                    for p in range(npar):
                        out[b, h, ru, p] = 0.0
                        out[b, h, ru + 1, p] = 0.0
                        out[b, h, ri, p] = 0.0
                    continue
                x, y, z = xv[b, h, v, 0], xv[b, h, v, 1], xv[b, h, v, 2]
                iz = 1.0 / z
                a0 = c_dense * w * fx * iz
                a1 = c_dense * w * s * iz
                a2 = -c_dense * w * (fx * x + s * y) * iz * iz
                b1 = c_dense * w * fy * iz
                b2 = -c_dense * w * fy * y * iz * iz
                ci = -c_intra * w
                for p in range(npar):
                    j0, j1, j2 = jv[b, h, v, 0, p], jv[b, h, v, 1, p], jv[b, h, v, 2, p]
                    out[b, h, ru, p] = a0 * j0 + a1 * j1 + a2 * j2
                    out[b, h, ru + 1, p] = b1 * j1 + b2 * j2
                    out[b, h, ri, p] = ci * (j2 - root_dz[b, h, p])


@njit(cache=True, fastmath=True)
def kinematics(aa, rest_j, jdirs, parents, rot, q, c, dc, omega, offs, e, dr):  # pragma: no cover
    """Rotations, forward kinematics and their derivatives of every hand (float64 inside).

    Args:
        aa: ``(B, 2, 16, 3)`` axis-angles (joint 0 = global rotation); rest_j: ``(B, 2, 16, 3)`` shaped rest
        joints; jdirs: ``(2, 16, 3, 10)`` their shape directions; parents: ``(16,)`` (``parents[k] < k``).
        Outputs: rot ``(B, 2, 16, 3, 3)`` local rotations (Rodrigues); q, c, dc: world rotations, joint positions
        and ``dc/dbeta`` ``(B, 2, 16, 3, 10)``; omega ``(B, 2, 16, 3, 3)`` = ``Q_parent J_l(w)``; offs
        ``c - Q J``; e ``dc/dbeta - Q dJ/dbeta``; dr ``(B, 2, 15, 3, 9)`` = ``vec([J_l e_i]_x R_m)``, the
        derivative of the pose-corrective features ``vec(R_m - I)`` (:func:`hands.models.lbs.pose_features`).
        The series below ``t^2 = 1e-2`` as :func:`hands.models.rotations.axis_angle_left_jacobian`.
    """
    nb = aa.shape[0]
    nj = aa.shape[2]
    kmat = np.zeros((3, 3))
    jl = np.zeros((nj, 3, 3))
    for b in range(nb):
        for h in range(2):
            for k in range(nj):
                w0, w1, w2 = np.float64(aa[b, h, k, 0]), np.float64(aa[b, h, k, 1]), np.float64(aa[b, h, k, 2])
                t2 = w0 * w0 + w1 * w1 + w2 * w2
                if t2 < 1e-2:
                    sa = 1.0 - t2 / 6.0 + t2 * t2 / 120.0 - t2 * t2 * t2 / 5040.0
                    cb = 0.5 - t2 / 24.0 + t2 * t2 / 720.0 - t2 * t2 * t2 / 40320.0
                    cc = 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0 - t2 * t2 * t2 / 362880.0
                else:
                    t = np.sqrt(t2)
                    sa = np.sin(t) / t
                    cb = (1.0 - np.cos(t)) / t2
                    cc = (t - np.sin(t)) / (t2 * t)
                co = 1.0 - cb * t2
                kmat[0, 0], kmat[0, 1], kmat[0, 2] = 0.0, -w2, w1
                kmat[1, 0], kmat[1, 1], kmat[1, 2] = w2, 0.0, -w0
                kmat[2, 0], kmat[2, 1], kmat[2, 2] = -w1, w0, 0.0
                ww = (w0, w1, w2)
                for i in range(3):
                    for j in range(3):
                        kk = 0.0
                        for m in range(3):
                            kk += kmat[i, m] * kmat[m, j]
                        eye = 1.0 if i == j else 0.0
                        rot[b, h, k, i, j] = co * eye + sa * kmat[i, j] + cb * ww[i] * ww[j]
                        jl[k, i, j] = eye + cb * kmat[i, j] + cc * kk
            for k in range(nj):
                p = parents[k]
                for i in range(3):
                    for j in range(3):
                        if k == 0:
                            q[b, h, k, i, j] = rot[b, h, k, i, j]
                        else:
                            s = 0.0
                            for m in range(3):
                                s += q[b, h, p, i, m] * rot[b, h, k, m, j]
                            q[b, h, k, i, j] = s
                for i in range(3):
                    if k == 0:
                        c[b, h, k, i] = rest_j[b, h, k, i]
                        for ll in range(10):
                            dc[b, h, k, i, ll] = jdirs[h, k, i, ll]
                    else:
                        s = c[b, h, p, i]
                        for m in range(3):
                            s += q[b, h, p, i, m] * (rest_j[b, h, k, m] - rest_j[b, h, p, m])
                        c[b, h, k, i] = s
                        for ll in range(10):
                            s = dc[b, h, p, i, ll]
                            for m in range(3):
                                s += q[b, h, p, i, m] * (jdirs[h, k, m, ll] - jdirs[h, p, m, ll])
                            dc[b, h, k, i, ll] = s
                for i in range(3):
                    for j in range(3):
                        if k == 0:
                            omega[b, h, k, i, j] = jl[k, i, j]
                        else:
                            s = 0.0
                            for m in range(3):
                                s += q[b, h, p, i, m] * jl[k, m, j]
                            omega[b, h, k, i, j] = s
                    s = c[b, h, k, i]
                    for m in range(3):
                        s -= q[b, h, k, i, m] * rest_j[b, h, k, m]
                    offs[b, h, k, i] = s
                    for ll in range(10):
                        s = dc[b, h, k, i, ll]
                        for m in range(3):
                            s -= q[b, h, k, i, m] * jdirs[h, k, m, ll]
                        e[b, h, k, i, ll] = s
                if k > 0:  # d vec(R_k - I) / d w_k,i = vec([J_l e_i]_x R_k)
                    for i in range(3):
                        v0, v1, v2 = jl[k, 0, i], jl[k, 1, i], jl[k, 2, i]
                        for col in range(3):
                            r0, r1, r2 = rot[b, h, k, 0, col], rot[b, h, k, 1, col], rot[b, h, k, 2, col]
                            dr[b, h, k - 1, i, 0 * 3 + col] = v1 * r2 - v2 * r1
                            dr[b, h, k - 1, i, 1 * 3 + col] = v2 * r0 - v0 * r2
                            dr[b, h, k - 1, i, 2 * 3 + col] = v0 * r1 - v1 * r0


@njit(cache=True, inline="always")
def bilinear_point(img, b, c, uu, vv, consts):  # pragma: no cover
    """One point of :func:`bilinear`: the value at ``(uu, vv)`` of ``img[b, c]`` and its derivatives ``d/du``,
    ``d/dv`` (0 along an axis where the point is clamped). ``consts`` as :func:`bilinear`."""
    zero, one, wm1, hm1, wm2, hm2 = consts[0], consts[1], consts[2], consts[3], consts[4], consts[5]
    bad = not (np.isfinite(uu) and np.isfinite(vv))
    u = zero if bad else min(max(uu, zero), wm1)
    v = zero if bad else min(max(vv, zero), hm1)
    u0 = min(np.floor(u), wm2)
    v0 = min(np.floor(v), hm2)
    fu, fv = u - u0, v - v0
    r, k = int(v0), int(u0)
    g00, g01 = img[b, c, r, k], img[b, c, r, k + 1]
    g10, g11 = img[b, c, r + 1, k], img[b, c, r + 1, k + 1]
    top = (one - fu) * g00 + fu * g01
    bot = (one - fu) * g10 + fu * g11
    val = np.nan if bad else (one - fv) * top + fv * bot
    du = (one - fv) * (g01 - g00) + fv * (g11 - g10)
    gu = du if (uu >= zero and uu <= wm1) else zero * du
    gv = (bot - top) if (vv >= zero and vv <= hm1) else zero * (bot - top)
    return val, gu, gv


@njit(cache=True)
def bilinear(img, uv, consts, out, grad, with_grad):  # pragma: no cover
    """:func:`~hands.papers.rgb2hands.energies.sample_bilinear` in one pass (no ``fastmath``: NaN points must
    stay NaN). ``img (B, C, H, W)``, ``uv (B, C, N, 2)``, ``consts = [0, 1, W - 1, H - 1, W - 2, H - 2]`` in the
    images' dtype (so every operation is in that dtype, as torch's), ``out (B, C, N)``, ``grad (B, C, N, 2)``
    (written when ``with_grad``). The same operations in the same order as the torch formulation."""
    for b in range(img.shape[0]):
        for c in range(img.shape[1]):
            for n in range(uv.shape[2]):
                val, gu, gv = bilinear_point(img, b, c, uv[b, c, n, 0], uv[b, c, n, 1], consts)
                out[b, c, n] = val
                if with_grad:
                    grad[b, c, n, 0] = gu
                    grad[b, c, n, 1] = gv


@njit(cache=True)
def candidate_overlaps(c, sig, cand, out):  # pragma: no cover
    """Normalised Gaussian overlaps of the candidate sphere pairs (:func:`~hands.papers.rgb2hands.energies.
    pair_overlap`): ``c (B, N, 3)`` centres, ``sig (B, N)`` widths, ``cand (Nc, 2)`` pairs -> ``out (B, Nc)``."""
    for b in range(c.shape[0]):
        for k in range(cand.shape[0]):
            i, j = cand[k, 0], cand[k, 1]
            d2 = 0.0
            for a in range(3):
                e = np.float64(c[b, i, a]) - c[b, j, a]
                d2 += e * e
            si, sj = np.float64(sig[b, i]), np.float64(sig[b, j])
            s2 = si * si + sj * sj
            out[b, k] = (2.0 * si * sj / s2) ** 1.5 * np.exp(-d2 / (2.0 * s2))
