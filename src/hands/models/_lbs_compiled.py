"""Compiled loops of the LBS forward for inference (numba, optional): :func:`hands.models.lbs.lbs_prepared`
with ~20 fewer tensor operations.

:meth:`HandModel.forward <hands.models.hand_model.HandModel.forward>` takes this path for plain CPU tensors (no
gradient to record, no ``torch.func`` transform): the two GEMMs of the prepared layout (shape + pose correctives,
the joints and chain offsets) stay torch ``addmm`` calls, and

* :func:`rotations_and_features` evaluates Rodrigues' formula for every joint (level order) and writes the GEMM's
  left operand ``[transl, betas, R_1 .. R_{J-1}]``;
* :func:`chain` composes the kinematic chain and forms ``A_j = G_j T(-J_j)``; the skinning product ``(B, 12,
  J + 1) @ (J + 1, V)`` stays a torch GEMM (dense BLAS beats a sparse loop over the weights at larger batches);
* :func:`skin` applies each vertex's blended transform and gathers the keypoints.

Same formulas as the torch path (its docstring); sums in float64, so the results agree with it to rounding
(tests/models/test_lbs_compiled.py).
"""

from __future__ import annotations

import numpy as np

from hands._numba import AVAILABLE, njit  # noqa: F401 - AVAILABLE is read as this module's attribute


@njit(cache=True)
def rotations_and_features(aa, level_perm, transl, betas, n_betas, rot, x):  # pragma: no cover
    """``aa (B, J, 3)`` axis-angles (MANO order), ``transl (B, 3)``, ``betas (B, K')`` -> ``rot (B, J, 3, 3)``
    local rotations in level order and ``x (B, 3 + n_betas + 9 (J - 1))`` (``betas`` zero-padded to
    ``n_betas``). ``R = cos t I + (sin t / t) [w]_x + ((1 - cos t) / t^2) w w^T`` (series below ``t^2 = 1e-8``)."""
    nb, nj = aa.shape[0], aa.shape[1]
    kb = betas.shape[1]
    for b in range(nb):
        for i in range(3):
            x[b, i] = transl[b, i]
        for k in range(n_betas):
            x[b, 3 + k] = betas[b, k] if k < kb else 0.0
        for li in range(nj):
            j = level_perm[li]
            w0, w1, w2 = np.float64(aa[b, j, 0]), np.float64(aa[b, j, 1]), np.float64(aa[b, j, 2])
            t2 = w0 * w0 + w1 * w1 + w2 * w2
            if t2 < 1e-8:
                sa = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
                cb = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
            else:
                t = np.sqrt(t2)
                sa = np.sin(t) / t
                cb = 2.0 * np.sin(0.5 * t) ** 2 / t2
            co = 1.0 - cb * t2
            ww = (w0, w1, w2)
            k0 = (0.0, -w2, w1)
            k1 = (w2, 0.0, -w0)
            k2 = (-w1, w0, 0.0)
            ks = (k0, k1, k2)
            for r in range(3):
                for c in range(3):
                    v = (co if r == c else 0.0) + sa * ks[r][c] + cb * ww[r] * ww[c]
                    rot[b, li, r, c] = v
                    if li > 0:
                        x[b, 3 + n_betas + 9 * (li - 1) + 3 * r + c] = v


@njit(cache=True)
def chain(rot, jj, parents_lvl, level_inv, out_a12, out_j, out_a):  # pragma: no cover
    """The kinematic chain and the skinning transforms.

    Args:
        rot: ``(B, J, 3, 3)`` level order; jj: ``(B, 22 J + 12)`` the joint GEMM's result (rest joints, chain
            offsets, the ``T(-J_j)`` inverses, the pure translation as a flattened 3 x 4; layout of
            :func:`~hands.models.lbs.prepare_lbs`); parents_lvl: ``(J,)`` parent positions in level order (-1
            for the root); level_inv: ``(J,)`` MANO joint -> level position.
    Outputs: out_a12 ``(B, J + 1, 12)`` the flattened 3 x 4 ``A_j`` (level order) and the translation, the left
    operand of the skinning GEMM; out_j ``(B, J, 3)`` posed joints and out_a ``(B, J, 4, 4)`` the ``A_j``, MANO
    order.
    """
    nb, nj = rot.shape[0], rot.shape[1]
    g = np.empty((nj, 4, 4))
    loc = np.empty((4, 4))
    for b in range(nb):
        for li in range(nj):
            for r in range(3):
                for c in range(3):
                    loc[r, c] = rot[b, li, r, c]
                loc[r, 3] = jj[b, 3 * nj + 3 * li + r]
                loc[3, r] = 0.0
            loc[3, 3] = 1.0
            p = parents_lvl[li]
            for r in range(4):
                for c in range(4):
                    if p < 0:
                        g[li, r, c] = loc[r, c]
                    else:
                        s = 0.0
                        for m in range(4):
                            s += g[p, r, m] * loc[m, c]
                        g[li, r, c] = s
            o = 6 * nj + 16 * li  # A_j = G_j T(-J_j)
            for r in range(3):
                for c in range(4):
                    s = 0.0
                    for m in range(4):
                        s += g[li, r, m] * jj[b, o + 4 * m + c]
                    out_a12[b, li, 4 * r + c] = s
        for e in range(12):
            out_a12[b, nj, e] = jj[b, 22 * nj + e]
        for j in range(nj):
            li = level_inv[j]
            for r in range(3):
                out_j[b, j, r] = g[li, r, 3]
                for c in range(4):
                    out_a[b, j, r, c] = out_a12[b, li, 4 * r + c]
            for c in range(4):
                out_a[b, j, 3, c] = 1.0 if c == 3 else 0.0


@njit(cache=True)
def skin(t, v_posed, joints, tip_ids, kp_index, out_v, out_kp):  # pragma: no cover
    """``T [v; 1]`` per vertex and the keypoints: ``t (B, 12, V)`` the blended 3 x 4 transforms (the skinning
    GEMM's result), ``v_posed (B, 3 V)`` planar, ``joints (B, J, 3)`` -> ``out_v (B, V, 3)``, ``out_kp (B, 21,
    3)`` (``kp_index`` into ``[joints, vertices[tip_ids]]``)."""
    nb, _, nv = t.shape
    nj = joints.shape[1]
    for b in range(nb):
        for v in range(nv):
            px, py, pz = v_posed[b, v], v_posed[b, nv + v], v_posed[b, 2 * nv + v]
            for r in range(3):
                out_v[b, v, r] = (
                    t[b, 4 * r + 3, v] + t[b, 4 * r, v] * px + t[b, 4 * r + 1, v] * py + t[b, 4 * r + 2, v] * pz
                )
        for k in range(kp_index.shape[0]):
            src = kp_index[k]
            for r in range(3):
                out_kp[b, k, r] = joints[b, src, r] if src < nj else out_v[b, tip_ids[src - nj], r]
