"""The tracker's whole analytic Jacobian pass in two compiled calls (numba, optional).

:meth:`Tracker.analytic_jacobian <hands.papers.rgb2hands.fitter.Tracker.analytic_jacobian>` with the torch
assembly poses the hands (:meth:`StackedPoser.jacobian <hands.papers.rgb2hands.energies.StackedPoser.jacobian>`,
its compiled loops plus ~40 torch operations of glue), evaluates the residual heads (~60 operations) and writes
the Jacobian rows term by term (~80 operations): at one sequence (``B = 1``) a few hundred small dispatches per LM
iteration, which is what bounded the single-stream fitter. Here

* :func:`posed_points` goes from the parameter vector to the posed fit vertices, fingertips, joints and collision
  sphere centres with their ``3 x 61`` derivatives (shape blend, pose correctives, the kinematics and skinning
  loops of :mod:`hands.papers.rgb2hands._kernels`), and the palm lengths with theirs;
* :func:`term_rows` writes every enabled term's residuals and Jacobian rows (Phi_dense, Phi_sil, Phi_key,
  Phi_intra, Phi_inter, Omega_0, Omega_overlap, Omega_scale) in the layout of
  :meth:`Tracker.residual_fn <hands.papers.rgb2hands.fitter.Tracker.residual_fn>`.

Same formulas as the torch formulation (tests/papers/test_rgb2hands_fused.py compares residuals and Jacobians of
both, every term on and off, float32 and float64); sums accumulate in float64, so the values agree to rounding,
not bit for bit.

numba's on-disk cache (``cache=True``) keys a function on its own file: after editing
:mod:`hands.papers.rgb2hands._kernels`, whose loops these call, delete the ``__pycache__/*.nbi``/``*.nbc`` files
of this module (a fresh checkout or install compiles everything anew).

Term codes (rows of the ``layout`` argument of :func:`term_rows`): per-hand terms ``DENSE .. SCALE`` (block row
offset or -1, residual offset), coupling terms ``INTER .. OVERLAP`` (dense row offset or -1, residual offset).
"""

from __future__ import annotations

import numpy as np

from hands._numba import njit
from hands.papers.rgb2hands._kernels import bilinear_point, kinematics, rigid_jacobian, vertex_jacobian

# per-hand terms (rows in the BlockJacobian's blocks), then the coupling terms (its dense rows)
DENSE, SIL, KEY, INTRA, BETA, POSE, TEMPORAL, SCALE, INTER, SYM, OVERLAP = range(11)
TERM_CODES = {
    "dense": DENSE,
    "sil": SIL,
    "key": KEY,
    "intra": INTRA,
    "beta": BETA,
    "pose": POSE,
    "temporal": TEMPORAL,
    "scale": SCALE,
    "inter": INTER,
    "sym": SYM,
    "overlap": OVERLAP,
}
# coefficients (the ``coef`` argument of term_rows, in the points' dtype)
C_DENSE, C_SIL, C_KEY, C_INTRA, C_INTER, C_BETA, C_THETA, T_THETA, C_SYM, C_TAU, C_N, C_S = range(12)
N_COEF = 12
N_PAR = 61


@njit(cache=True, fastmath=True)
def posed_points(
    x, rest, jdirs, parents, rest_dirs, v0, pdirs, sdirs, skin_j, skin_w, desc, cor, rest_tip0, rest_tipd,
    kp_index, sph_w, rigid_dirs, rigid_j, kp_rest_dirs, xv, jv, xr, jr, palm, dpalm,
):  # fmt: skip  # pragma: no cover
    """``x (B, 122)`` -> posed points and their derivatives w.r.t. their own hand's 61 parameters.

    Args (constants of :class:`~hands.papers.rgb2hands.energies.StackedPoser`, per hand ``h``):
        rest ``(2, 16, 3)`` mean-shape rest joints, jdirs ``(2, 16, 3, 10)``, parents ``(16,)``; rest_dirs
        ``(2, 10 + 135, 3 n)`` shape and pose-corrective directions of the ``n`` vertices (fit vertices, then the
        5 tips; column ``3 v + axis``), v0 ``(2, n, 3)``; pdirs ``(2 x 15, 9, 3 n)`` the correctives per joint
        (``(0, 9, 3 n)``: the model has none, they are skipped), sdirs ``(2, n, 3, 10)``; skin_j, skin_w, desc,
        cor as :func:`~hands.papers.rgb2hands._kernels.vertex_jacobian`; rest_tip0 ``(2, 5, 3)``, rest_tipd
        ``(2, 5, 3, 10)``; kp_index ``(21,)`` (joints 0-15 then tips 16-20 -> keypoint order); sph_w ``(2, S,
        21)`` sphere centres as keypoint blends; rigid_dirs ``(2, 16 + S', 3, 10)``, rigid_j ``(2, 16 + S')``
        with ``S'`` = S or 0 (no centres); kp_rest_dirs ``(2, 21, 3, 10)``.
    Outputs: xv ``(B, 2, n, 3)``, jv ``(B, 2, n, 3, 61)``; xr ``(B, 2, 16 + S', 3)``, jr ``(B, 2, 16 + S', 3,
        61)`` (joints, then sphere centres), translation included; palm ``(B, 2)`` m, dpalm ``(B, 2, 10)``.
    """
    nb = x.shape[0]
    nj = rest.shape[1]
    m1 = nj - 1
    n = v0.shape[1]
    n3 = 3 * n
    n_rigid = xr.shape[2]
    n_sph = n_rigid - nj
    dt = xv.dtype
    rest_j, rot, q, c, dc, omega, offs, e, dr = _kinematic_state(x, rest, jdirs, parents, dt)
    has_cor = pdirs.shape[0] > 0
    vt = _rest_vertices(x, rot, rest_dirs, v0, has_cor, dt)
    acc = np.empty(n3)
    if has_cor:
        dp = np.empty((2, m1, nb, 3, n, 3), dt)
        for h in range(2):
            for m in range(m1):
                for b in range(nb):
                    for i in range(3):
                        for col in range(n3):
                            acc[col] = 0.0
                        for k in range(9):
                            d = dr[b, h, m, i, k]
                            for col in range(n3):
                                acc[col] += d * pdirs[h * m1 + m, k, col]
                        for v in range(n):
                            for a in range(3):
                                dp[h, m, b, i, v, a] = acc[3 * v + a]
    else:
        dp = np.zeros((2, m1, 1, 3, 1, 3), dt)
    rkp = _rest_keypoints(x, rest_j, rest_tip0, rest_tipd, kp_index, dt)
    n_kp = kp_index.shape[0]
    r_rest = np.empty((nb, 2, n_rigid, 3), dt)
    for b in range(nb):
        for h in range(2):
            for k in range(nj):
                for a in range(3):
                    r_rest[b, h, k, a] = rest_j[b, h, k, a]
            for k in range(n_sph):
                for a in range(3):
                    s = 0.0
                    for i in range(n_kp):
                        s += sph_w[h, k, i] * rkp[b, h, i, a]
                    r_rest[b, h, nj + k, a] = s
    vertex_jacobian(q, offs, c, omega, e, vt, dp, sdirs, skin_j, skin_w, desc, cor, xv, jv)
    rigid_jacobian(q, offs, c, omega, dc, r_rest, rigid_dirs, jdirs, rigid_j, desc, xr, jr)
    for b in range(nb):
        for h in range(2):
            o = h * N_PAR
            for a in range(3):
                t = x[b, o + 58 + a]
                for v in range(n):
                    xv[b, h, v, a] += t
                for v in range(n_rigid):
                    xr[b, h, v, a] += t
            d0 = rkp[b, h, 9, 0] - rkp[b, h, 0, 0]
            d1 = rkp[b, h, 9, 1] - rkp[b, h, 0, 1]
            d2 = rkp[b, h, 9, 2] - rkp[b, h, 0, 2]
            pl = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            palm[b, h] = pl
            for ll in range(10):
                s = d0 / pl * (kp_rest_dirs[h, 9, 0, ll] - kp_rest_dirs[h, 0, 0, ll])
                s += d1 / pl * (kp_rest_dirs[h, 9, 1, ll] - kp_rest_dirs[h, 0, 1, ll])
                s += d2 / pl * (kp_rest_dirs[h, 9, 2, ll] - kp_rest_dirs[h, 0, 2, ll])
                dpalm[b, h, ll] = s


@njit(cache=True, fastmath=True)
def _kinematic_state(x, rest, jdirs, parents, dt):  # pragma: no cover
    """Shaped rest joints and :func:`~hands.papers.rgb2hands._kernels.kinematics` of ``x (B, 122)``."""
    nb = x.shape[0]
    nj = rest.shape[1]
    aa = np.empty((nb, 2, nj, 3), dt)
    rest_j = np.empty((nb, 2, nj, 3), dt)
    for b in range(nb):
        for h in range(2):
            o = h * N_PAR
            for k in range(nj):
                for a in range(3):
                    aa[b, h, k, a] = x[b, o + 55 + a] if k == 0 else x[b, o + 10 + 3 * (k - 1) + a]
                    s = np.float64(rest[h, k, a])
                    for ll in range(10):
                        s += x[b, o + ll] * jdirs[h, k, a, ll]
                    rest_j[b, h, k, a] = s
    rot = np.empty((nb, 2, nj, 3, 3), dt)
    q = np.empty((nb, 2, nj, 3, 3), dt)
    omega = np.empty((nb, 2, nj, 3, 3), dt)
    c = np.empty((nb, 2, nj, 3), dt)
    offs = np.empty((nb, 2, nj, 3), dt)
    dc = np.empty((nb, 2, nj, 3, 10), dt)
    e = np.empty((nb, 2, nj, 3, 10), dt)
    dr = np.empty((nb, 2, nj - 1, 3, 9), dt)
    kinematics(aa, rest_j, jdirs, parents, rot, q, c, dc, omega, offs, e, dr)
    return rest_j, rot, q, c, dc, omega, offs, e, dr


@njit(cache=True, fastmath=True)
def _rest_vertices(x, rot, rest_dirs, v0, has_cor, dt):  # pragma: no cover
    """``v0 + [betas, vec(R_m - I)] @ rest_dirs`` per hand: ``(B, 2, n, 3)`` rest vertices with correctives
    (without ``has_cor`` only the shape rows are read)."""
    nb = x.shape[0]
    m1 = rot.shape[2] - 1
    n = v0.shape[1]
    n3 = 3 * n
    vt = np.empty((nb, 2, n, 3), dt)
    acc = np.empty(n3)
    coef = np.empty(10 + 9 * m1)
    for b in range(nb):
        for h in range(2):
            o = h * N_PAR
            for ll in range(10):
                coef[ll] = x[b, o + ll]
            n_coef = 10
            if has_cor:
                for m in range(m1):
                    for i in range(3):
                        for j in range(3):
                            coef[10 + 9 * m + 3 * i + j] = rot[b, h, m + 1, i, j] - (1.0 if i == j else 0.0)
                n_coef = 10 + 9 * m1
            for col in range(n3):
                acc[col] = 0.0
            for f in range(n_coef):
                cf = coef[f]
                for col in range(n3):
                    acc[col] += cf * rest_dirs[h, f, col]
            for v in range(n):
                for a in range(3):
                    vt[b, h, v, a] = v0[h, v, a] + acc[3 * v + a]
    return vt


@njit(cache=True, fastmath=True)
def _rest_keypoints(x, rest_j, rest_tip0, rest_tipd, kp_index, dt):  # pragma: no cover
    """``(B, 2, 21, 3)`` rest keypoints: the shaped joints, and the tips ``rest_tip0 + rest_tipd beta``."""
    nb = x.shape[0]
    nj = rest_j.shape[2]
    n_kp = kp_index.shape[0]
    rkp = np.empty((nb, 2, n_kp, 3), dt)
    for b in range(nb):
        for h in range(2):
            o = h * N_PAR
            for k in range(n_kp):
                src = kp_index[k]
                for a in range(3):
                    if src < nj:
                        rkp[b, h, k, a] = rest_j[b, h, src, a]
                    else:
                        s = np.float64(rest_tip0[h, src - nj, a])
                        for ll in range(10):
                            s += x[b, o + ll] * rest_tipd[h, src - nj, a, ll]
                        rkp[b, h, k, a] = s
    return rkp


@njit(cache=True, fastmath=True)
def posed_forward(x, rest, jdirs, parents, rest_dirs, v0, has_cor, skin_j, skin_w, rest_tip0, rest_tipd, kp_index,
                  sph_w, sph_j, out_v, out_c):  # fmt: skip  # pragma: no cover
    """The full meshes and the collision sphere centres of ``x (B, 122)``, no derivatives (the fitter's boundary
    and overlap selections): as :func:`posed_points` with ``rest_dirs (2, 145, 3 V)``, ``v0 (2, V, 3)`` and
    ``skin_j, skin_w (2, V, K)`` of every vertex, ``sph_j (2, S)`` the spheres' joints. Outputs ``out_v (B, 2,
    V, 3)``, ``out_c (B, 2, S, 3)``, metres, translation included."""
    nb = x.shape[0]
    dt = out_v.dtype
    n = v0.shape[1]
    nk = skin_j.shape[2]
    rest_j, rot, q, c, dc, omega, offs, e, dr = _kinematic_state(x, rest, jdirs, parents, dt)
    vt = _rest_vertices(x, rot, rest_dirs, v0, has_cor, dt)
    rkp = _rest_keypoints(x, rest_j, rest_tip0, rest_tipd, kp_index, dt)
    n_kp = kp_index.shape[0]
    for b in range(nb):
        for h in range(2):
            o = h * N_PAR
            for v in range(n):
                p0, p1, p2 = vt[b, h, v, 0], vt[b, h, v, 1], vt[b, h, v, 2]
                for a in range(3):
                    s = 0.0
                    for k in range(nk):
                        j = skin_j[h, v, k]
                        y = q[b, h, j, a, 0] * p0 + q[b, h, j, a, 1] * p1 + q[b, h, j, a, 2] * p2 + offs[b, h, j, a]
                        s += skin_w[h, v, k] * y
                    out_v[b, h, v, a] = s + x[b, o + 58 + a]
            for k in range(sph_j.shape[1]):
                j = sph_j[h, k]
                r0 = 0.0
                r1 = 0.0
                r2 = 0.0
                for i in range(n_kp):
                    r0 += sph_w[h, k, i] * rkp[b, h, i, 0]
                    r1 += sph_w[h, k, i] * rkp[b, h, i, 1]
                    r2 += sph_w[h, k, i] * rkp[b, h, i, 2]
                for a in range(3):
                    out_c[b, h, k, a] = (
                        q[b, h, j, a, 0] * r0 + q[b, h, j, a, 1] * r1 + q[b, h, j, a, 2] * r2 + offs[b, h, j, a]
                        + x[b, o + 58 + a]
                    )  # fmt: skip


@njit(cache=True, inline="always")
def _projection_rows(cw, fx, sk, fy, px, py, pz):  # pragma: no cover
    """``cw d Pi / d x`` at the point ``(px, py, pz)``: ``(a0, a1, a2)`` the u row, ``(0, b1, b2)`` the v row
    (``Pi = (fx x / z + s y / z + cx, fy y / z + cy)``)."""
    iz = 1.0 / pz
    return (cw * fx * iz, cw * sk * iz, -cw * (fx * px + sk * py) * iz * iz, cw * fy * iz, -cw * fy * py * iz * iz)


@njit(cache=True)
def term_rows(
    x, xv, jv, xr, jr, palm, dpalm, n_fit, nj, kp_index, fit_kp, kmat, coef, layout,
    psi, valid, q_intra, sdf, sil_consts, bidx, bw, key_uv, key_valid, q_inter, alpha, prev, pose_mean,
    pairs, pmask, sig, blocks, dense, r,
):  # fmt: skip  # pragma: no cover
    """Residuals and Jacobian rows of every term whose ``layout`` row is not -1 (module docstring).

    Args:
        x ``(B, 122)``; xv, jv, xr, jr, palm, dpalm from :func:`posed_points`; n_fit: the fit vertices (the
        first ``n_fit`` of ``xv``); nj: the joints (the first ``nj`` of ``xr``); kp_index ``(21,)``; fit_kp
        ``(6,)`` keypoints of Phi_key; kmat ``(3, 3)``; coef ``(N_COEF,)`` the ``sqrt`` weights (``C_*``, and
        the threshold ``T_THETA``), in the dtype;
        layout ``(11, 2)`` int64: per term code its first row in the blocks / dense rows (-1 = off) and its
        first residual.
        Observations (the fitter's segment constants): psi ``(B, 2, Vf, 2)`` px, valid ``(B, 2, Vf)`` 1 =
        matched and seen, q_intra ``(B, 2, Vf)`` m; sdf ``(B, 2, H, W)`` px, sil_consts ``[0, 1, W - 1, H - 1,
        W - 2, H - 2]``, bidx ``(B, 2, Nb)`` into the fit vertices, bw ``(B, 2, Nb)``; key_uv ``(B, 12, 2)``,
        key_valid ``(B, 12)``; q_inter, alpha ``(B,)`` m; prev ``(B, 122)``; pose_mean ``(2, 45)``; pairs
        ``(B, k, 2)`` into the stacked 2 S spheres, pmask ``(B, k)``, sig ``(B, 2 S)`` the Gaussians' widths.
    Outputs (zero on entry): blocks ``(B, 2, Rh, 61)``, dense ``(B, Rd, 122)``, r ``(B, R)``.
    """
    nb = x.shape[0]
    fx, sk, cx, fy, cy = kmat[0, 0], kmat[0, 1], kmat[0, 2], kmat[1, 1], kmat[1, 2]
    n_sph = sig.shape[1] // 2
    src0 = kp_index[0]
    for b in range(nb):
        for h in range(2):
            o = h * N_PAR
            zr = xr[b, h, src0, 2] if src0 < nj else xv[b, h, n_fit + src0 - nj, 2]
            # ---- dense matching and intra-hand depth
            row, ro = layout[DENSE, 0], layout[DENSE, 1] + h * 2 * n_fit
            row_i, ro_i = layout[INTRA, 0], layout[INTRA, 1] + h * n_fit
            c_d, c_i = coef[C_DENSE], coef[C_INTRA]
            if row >= 0 or row_i >= 0:
                for v in range(n_fit):
                    w = valid[b, h, v]
                    px, py, pz = xv[b, h, v, 0], xv[b, h, v, 1], xv[b, h, v, 2]
                    if row >= 0:
                        u = fx * px / pz + sk * py / pz + cx
                        vv = fy * py / pz + cy
                        r[b, ro + 2 * v] = c_d * ((u - psi[b, h, v, 0]) * w)
                        r[b, ro + 2 * v + 1] = c_d * ((vv - psi[b, h, v, 1]) * w)
                    if row_i >= 0:
                        r[b, ro_i + v] = c_i * ((q_intra[b, h, v] - (pz - zr)) * w)
                    if w == 0.0:
                        continue
                    a0, a1, a2, b1, b2 = _projection_rows(c_d * w, fx, sk, fy, px, py, pz)
                    ci = -c_i * w
                    for p in range(N_PAR):
                        j0, j1, j2 = jv[b, h, v, 0, p], jv[b, h, v, 1, p], jv[b, h, v, 2, p]
                        if row >= 0:
                            blocks[b, h, row + 2 * v, p] = a0 * j0 + a1 * j1 + a2 * j2
                            blocks[b, h, row + 2 * v + 1, p] = b1 * j1 + b2 * j2
                        if row_i >= 0:
                            dz = jr[b, h, src0, 2, p] if src0 < nj else jv[b, h, n_fit + src0 - nj, 2, p]
                            blocks[b, h, row_i + v, p] = ci * (j2 - dz)
            # ---- silhouette
            row, ro = layout[SIL, 0], layout[SIL, 1]
            if row >= 0:
                nbd = bidx.shape[2]
                ro += h * nbd
                c_s = coef[C_SIL]
                for k in range(nbd):
                    vi = bidx[b, h, k]
                    px, py, pz = xv[b, h, vi, 0], xv[b, h, vi, 1], xv[b, h, vi, 2]
                    u = fx * px / pz + sk * py / pz + cx
                    vv = fy * py / pz + cy
                    val, gu, gv = bilinear_point(sdf, b, h, u, vv, sil_consts)
                    wk = bw[b, h, k]
                    r[b, ro + k] = c_s * (wk * val)
                    iz = 1.0 / pz
                    g0 = gu * (fx * iz)
                    g1 = gu * (sk * iz) + gv * (fy * iz)
                    g2 = gu * (-(fx * px + sk * py) * iz * iz) + gv * (-fy * py * iz * iz)
                    cw = c_s * wk
                    for p in range(N_PAR):
                        s = g0 * jv[b, h, vi, 0, p] + g1 * jv[b, h, vi, 1, p] + g2 * jv[b, h, vi, 2, p]
                        blocks[b, h, row + k, p] = cw * s
            # ---- keypoints
            row, ro = layout[KEY, 0], layout[KEY, 1]
            if row >= 0:
                nk = fit_kp.shape[0]
                ro += h * 2 * nk
                c_k = coef[C_KEY]
                for jk in range(nk):
                    src = kp_index[fit_kp[jk]]
                    kv = key_valid[b, nk * h + jk]
                    if src < nj:
                        px, py, pz = xr[b, h, src, 0], xr[b, h, src, 1], xr[b, h, src, 2]
                    else:
                        px, py, pz = (
                            xv[b, h, n_fit + src - nj, 0],
                            xv[b, h, n_fit + src - nj, 1],
                            xv[b, h, n_fit + src - nj, 2],
                        )
                    u = fx * px / pz + sk * py / pz + cx
                    vv = fy * py / pz + cy
                    r[b, ro + 2 * jk] = c_k * ((u - key_uv[b, nk * h + jk, 0]) * kv)
                    r[b, ro + 2 * jk + 1] = c_k * ((vv - key_uv[b, nk * h + jk, 1]) * kv)
                    a0, a1, a2, b1, b2 = _projection_rows(c_k * kv, fx, sk, fy, px, py, pz)
                    for p in range(N_PAR):
                        if src < nj:
                            j0, j1, j2 = jr[b, h, src, 0, p], jr[b, h, src, 1, p], jr[b, h, src, 2, p]
                        else:
                            vi = n_fit + src - nj
                            j0, j1, j2 = jv[b, h, vi, 0, p], jv[b, h, vi, 1, p], jv[b, h, vi, 2, p]
                        blocks[b, h, row + 2 * jk, p] = a0 * j0 + a1 * j1 + a2 * j2
                        blocks[b, h, row + 2 * jk + 1, p] = b1 * j1 + b2 * j2
            # ---- Omega_0: shape Tikhonov, thresholded articulation, temporal
            row, ro = layout[BETA, 0], layout[BETA, 1] + h * 10
            if row >= 0:
                for ll in range(10):
                    r[b, ro + ll] = coef[C_BETA] * x[b, o + ll]
                    blocks[b, h, row + ll, ll] = coef[C_BETA]
            row, ro = layout[POSE, 0], layout[POSE, 1] + h * 45
            if row >= 0:
                nrm = 0.0
                for i in range(45):
                    d = x[b, o + 10 + i] - pose_mean[h, i]
                    nrm += d * d
                on = 1.0 if np.sqrt(nrm) > coef[T_THETA] else 0.0
                for i in range(45):
                    r[b, ro + i] = coef[C_THETA] * ((x[b, o + 10 + i] - pose_mean[h, i]) * on)
                    blocks[b, h, row + i, 10 + i] = coef[C_THETA] * on
            row, ro = layout[TEMPORAL, 0], layout[TEMPORAL, 1] + h * N_PAR
            if row >= 0:
                for p in range(N_PAR):
                    r[b, ro + p] = coef[C_TAU] * (prev[b, o + p] - x[b, o + p])
                    blocks[b, h, row + p, p] = -coef[C_TAU]
            # ---- Omega_scale
            row, ro = layout[SCALE, 0], layout[SCALE, 1] + h
            if row >= 0:
                r[b, ro] = coef[C_S] * (palm[b, h] - alpha[b])
                for ll in range(10):
                    blocks[b, h, row, ll] = coef[C_S] * dpalm[b, h, ll]
        # ---- coupling rows: inter-hand depth, shape symmetry, overlap
        row, ro = layout[INTER, 0], layout[INTER, 1]
        if row >= 0:
            z = np.empty(2, xv.dtype)
            for h in range(2):
                z[h] = xr[b, h, src0, 2] if src0 < nj else xv[b, h, n_fit + src0 - nj, 2]
            r[b, ro] = coef[C_INTER] * (z[0] - z[1] - q_inter[b])
            for h in range(2):
                sgn = 1.0 if h == 0 else -1.0
                for p in range(N_PAR):
                    dz = jr[b, h, src0, 2, p] if src0 < nj else jv[b, h, n_fit + src0 - nj, 2, p]
                    dense[b, row, h * N_PAR + p] = coef[C_INTER] * sgn * dz
        row, ro = layout[SYM, 0], layout[SYM, 1]
        if row >= 0:
            for ll in range(10):
                r[b, ro + ll] = coef[C_SYM] * (x[b, ll] - x[b, N_PAR + ll])
                dense[b, row + ll, ll] = coef[C_SYM]
                dense[b, row + ll, N_PAR + ll] = -coef[C_SYM]
        row, ro = layout[OVERLAP, 0], layout[OVERLAP, 1]
        if row >= 0:
            for k in range(pairs.shape[1]):
                i, j = pairs[b, k, 0], pairs[b, k, 1]
                hi, si = i // n_sph, nj + i % n_sph
                hj, sj = j // n_sph, nj + j % n_sph
                e0 = xr[b, hi, si, 0] - xr[b, hj, sj, 0]
                e1 = xr[b, hi, si, 1] - xr[b, hj, sj, 1]
                e2 = xr[b, hi, si, 2] - xr[b, hj, sj, 2]
                d2 = e0 * e0 + e1 * e1 + e2 * e2
                sa, sb = sig[b, i], sig[b, j]
                s2 = sa * sa + sb * sb
                ov = (2.0 * sa * sb / s2) ** 1.5 * np.exp(-d2 / (2.0 * s2))
                mk = pmask[b, k]
                r[b, ro + k] = coef[C_N] * ov * mk
                f = -coef[C_N] * mk * ov / s2
                for p in range(N_PAR):
                    di = f * (e0 * jr[b, hi, si, 0, p] + e1 * jr[b, hi, si, 1, p] + e2 * jr[b, hi, si, 2, p])
                    dj = f * (e0 * jr[b, hj, sj, 0, p] + e1 * jr[b, hj, sj, 1, p] + e2 * jr[b, hj, sj, 2, p])
                    dense[b, row + k, hi * N_PAR + p] += di
                    dense[b, row + k, hj * N_PAR + p] -= dj
