"""Batched Levenberg-Marquardt (``hands.fitting.lm``) on a two-hand fitting problem vs. scipy's MINPACK LM.

Target (issue 9, thesis Sec. 5.3 / Eq. 5.13): <= 20 ms per frame for two hands with 10 LM iterations on 2 CPU
cores, and >= 10x faster than ``scipy.optimize.least_squares`` reaching the same final cost on the same frames.

The problem, per frame: the built-in right hand and its mirrored left hand, 61 parameters each (10 shape,
45 articulation, 3 global axis-angle, 3 translation; P = 122), fitted to

* 2-D keypoint reprojections: 21 keypoints per hand, pinhole camera (f = 500 px), 1 px noise, residual in px;
* intra-hand relative depth (``z_k - z_wrist`` of every keypoint, 2 mm noise), residual in units of 5 mm;
* the inter-hand wrist offset (3-D, 5 mm noise), in units of 5 mm;
* Tikhonov priors on shape (weight 1) and articulation (weight 0.3 per radian);

R = 2 (42 + 21 + 10 + 45) + 3 = 239 residuals. Ground truth: random shapes, poses (0.3 rad) and wrist
positions 0.5 m in front of the camera; the start is the truth perturbed like a tracker's previous frame
(0.15 rad articulation, 0.1 rad global, 2 cm).

Baseline: ``scipy.optimize.least_squares(method="lm")`` per frame, float64 residuals (MINPACK's finite
differences need them), its own finite-difference Jacobian; its time is taken at the first residual evaluation
whose cost is <= our final cost (so it is a lower bound of the time scipy needs to match us), and it is run on
to its own convergence for the reference optimum.

Residual implementations: ``mesh`` poses the full 778-vertex mesh with ``HandModel.forward`` (what the dense and
silhouette terms of the fitter need); ``keypoints`` poses only the 16 joints and the 5 fingertip vertices per
hand (enough for this problem; same numbers, checked); ``stacked`` is ``keypoints`` for both hands in one call
(hand axis in the batch), which halves the dispatch-bound op count. Jacobian variants of ``hands.fitting.solve``:
``forward`` (torch.func forward mode, 122 JVPs), ``forward-sparse`` (JVPs per colour of the structural
sparsity pattern, 49), ``central-sparse`` (central differences per colour, one vmapped call), optionally
``central-sparse-lookahead``.

Run: ``python benchmarks/bench_lm.py [--frames F] [--batch B ...] [--repeats N] [--threads T]
[--residual mesh keypoints stacked] [--jacobian forward forward-sparse central-sparse] [--scipy-frames S]``
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from hands.fitting import solve
from hands.models import load_hand_model
from hands.models.lbs import batch_rigid_transform, pose_features
from hands.models.rotations import axis_angle_to_matrix

F_PX, CX, CY = 500.0, 160.0, 120.0
N_HAND = 61  # 10 betas + 45 articulation + 3 global + 3 translation


def keypoints_only(model, x: torch.Tensor) -> torch.Tensor:
    """``(B, 21, 3)`` keypoints in metres of one hand from ``x (B, 61)`` without posing the whole mesh."""
    b = x.shape[0]
    betas, pose, go, tr = x[:, :10], x[:, 10:55], x[:, 55:58], x[:, 58:61]
    rot = axis_angle_to_matrix(torch.cat([go, pose], 1).reshape(b, 16, 3))
    rest = model.rest_joints_mean + torch.einsum("bk,jck->bjc", betas, model.joint_shapedirs[..., :10])
    joints, rel = batch_rigid_transform(rot, rest, model._parents_tuple)
    tip = model.fingertip_ids
    v = model.v_template[tip] + torch.einsum("bk,vck->bvc", betas, model.shapedirs[tip][..., :10])
    v = v + (pose_features(rot) @ model.posedirs[tip].reshape(-1, model.posedirs.shape[-1]).T).reshape(b, -1, 3)
    t = (model.lbs_weights[tip] @ rel[:, :, :3, :].reshape(b, 16, 12)).reshape(b, -1, 3, 4)
    tips = torch.einsum("bvij,bvj->bvi", t[..., :3], v) + t[..., 3]
    return torch.cat([joints, tips], 1)[:, model._kp_index] + tr[:, None]


class StackedHands:
    """Both hands' keypoint buffers stacked on a hand axis, so one call poses the two hands together."""

    def __init__(self, models):
        tips = [m.fingertip_ids for m in models]
        self.rest = torch.stack([m.rest_joints_mean for m in models])  # (2, 16, 3)
        self.jdirs = torch.stack([m.joint_shapedirs[..., :10] for m in models])  # (2, 16, 3, 10)
        self.v_tip = torch.stack([m.v_template[t] for m, t in zip(models, tips, strict=True)])  # (2, 5, 3)
        self.s_tip = torch.stack([m.shapedirs[t][..., :10] for m, t in zip(models, tips, strict=True)])  # (2, 5, 3, 10)
        self.p_tip = torch.stack(
            [m.posedirs[t].reshape(-1, m.posedirs.shape[-1]).T for m, t in zip(models, tips, strict=True)]
        )
        self.w_tip = torch.stack([m.lbs_weights[t] for m, t in zip(models, tips, strict=True)])  # (2, 5, 16)
        self.parents, self.kp_index = models[0]._parents_tuple, models[0]._kp_index

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """``x (B, 122)`` -> ``(B, 2, 21, 3)`` keypoints in metres (hand 0 right, 1 left)."""
        b = x.shape[0]
        xh = x.reshape(b, 2, N_HAND)
        betas, pose, go, tr = xh[..., :10], xh[..., 10:55], xh[..., 55:58], xh[..., 58:61]
        rot = axis_angle_to_matrix(torch.cat([go, pose], -1).reshape(2 * b, 16, 3))
        rest = self.rest + torch.einsum("bhk,hjck->bhjc", betas, self.jdirs)
        joints, rel = batch_rigid_transform(rot, rest.reshape(2 * b, 16, 3), self.parents)
        v = self.v_tip + torch.einsum("bhk,hvck->bhvc", betas, self.s_tip)
        feats = pose_features(rot).reshape(b, 2, -1)
        v = v + torch.einsum("bhf,hfn->bhn", feats, self.p_tip).reshape(b, 2, -1, 3)
        t = torch.einsum("hvj,bhjn->bhvn", self.w_tip, rel[:, :, :3, :].reshape(b, 2, 16, 12)).reshape(b, 2, -1, 3, 4)
        tips = torch.einsum("bhvij,bhvj->bhvi", t[..., :3], v) + t[..., 3]
        kp = torch.cat([joints.reshape(b, 2, 16, 3), tips], 2)[:, :, self.kp_index]
        return kp + tr[:, :, None]


def keypoints_mesh(model, x: torch.Tensor) -> torch.Tensor:
    """``(B, 21, 3)`` keypoints of one hand from ``x (B, 61)`` through ``HandModel.forward`` (full mesh)."""
    return model(betas=x[:, :10], pose=x[:, 10:55], global_orient=x[:, 55:58], transl=x[:, 58:61]).keypoints


def project(p: torch.Tensor) -> torch.Tensor:
    """``(..., 3)`` camera-frame metres -> ``(..., 2)`` pixels."""
    return torch.stack([F_PX * p[..., 0] / p[..., 2] + CX, F_PX * p[..., 1] / p[..., 2] + CY], -1)


def make_frames(models, n: int, dtype: torch.dtype, seed: int = 0):
    """Ground truth ``(n, 122)``, observations and a perturbed start ``(n, 122)``."""
    g = torch.Generator().manual_seed(seed)

    def randn(*s, scale=1.0):
        return torch.randn(*s, generator=g, dtype=torch.float64) * scale

    truth = []
    for _side, x_off in ((0, 0.06), (1, -0.06)):
        t = torch.tensor([x_off, 0.0, 0.5], dtype=torch.float64) + randn(n, 3, scale=0.02)
        truth.append(torch.cat([randn(n, 10, scale=0.7), randn(n, 45, scale=0.3), randn(n, 3, scale=0.5), t], 1))
    truth = torch.cat(truth, 1)
    start = truth.clone()
    for h in range(2):
        o = h * N_HAND
        start[:, o : o + 10] = 0.0  # shape: the mean hand
        start[:, o + 10 : o + 55] += randn(n, 45, scale=0.15)
        start[:, o + 55 : o + 58] += randn(n, 3, scale=0.1)
        start[:, o + 58 : o + 61] += randn(n, 3, scale=0.02)
    with torch.no_grad():
        kp = [keypoints_only(m.double(), truth[:, h * N_HAND : (h + 1) * N_HAND]) for h, m in enumerate(models)]
    obs = {
        "uv": torch.stack([project(k) for k in kp], 1) + randn(n, 2, 21, 2, scale=1.0),
        "rel_z": torch.stack([k[..., 2] - k[:, :1, 2] for k in kp], 1) + randn(n, 2, 21, scale=0.002),
        "offset": kp[0][:, 0] - kp[1][:, 0] + randn(n, 3, scale=0.005),
    }
    for m in models:
        m.to(dtype)
    return truth.to(dtype), start.to(dtype), {k: v.to(dtype) for k, v in obs.items()}


def residual_factory(models, obs, keypoints):
    """Batched residual ``x (B, 122) -> r (B, 239)`` for frames with observations ``obs`` (leading dim B)."""

    stacked = StackedHands(models) if keypoints == "stacked" else None

    def fn(x: torch.Tensor) -> torch.Tensor:
        if stacked is not None:
            kp = stacked(x).unbind(1)
        else:
            kp = [keypoints(m, x[:, h * N_HAND : (h + 1) * N_HAND]) for h, m in enumerate(models)]
        res = []
        for h in range(2):
            xh = x[:, h * N_HAND : (h + 1) * N_HAND]
            res.append((project(kp[h]) - obs["uv"][:, h]).flatten(1))  # px
            res.append((kp[h][..., 2] - kp[h][:, :1, 2] - obs["rel_z"][:, h]) / 0.005)
            res.append(xh[:, :10])  # shape Tikhonov
            res.append(0.3 * xh[:, 10:55])  # articulation prior
        res.append((kp[0][:, 0] - kp[1][:, 0] - obs["offset"]) / 0.005)
        return torch.cat(res, 1)

    return fn


def sparsity_pattern(models) -> torch.Tensor:
    """``(239, 122)`` bool structural Jacobian pattern of :func:`residual_factory` (a superset is safe).

    Keypoint ``k`` of a hand moves with the shape, translation, global rotation and the rotations of the
    joints its position depends on: a joint's strict ancestors; a fingertip vertex's skinning joints, their
    ancestors, and the joints its pose correctives read. The priors are diagonal; the inter-hand wrist offset
    reads both hands' shape, rotation and translation.
    """
    rows_per_hand = 42 + 21 + 10 + 45
    pat = torch.zeros(2 * rows_per_hand + 3, 2 * N_HAND, dtype=torch.bool)
    for h, m in enumerate(models):
        parents = m._parents_tuple

        def with_ancestors(joints, parents=parents):
            out = set()
            for j in joints:
                while j >= 0:
                    out.add(j)
                    j = parents[j]
            return out

        tip_ids = m.fingertip_ids.tolist()
        deps = []
        for src in m._kp_index.tolist():
            if src < 16:  # a joint: its position depends on its strict ancestors' rotations
                joints = with_ancestors([parents[src]]) if src > 0 else set()
            else:
                v = tip_ids[src - 16]
                skin = torch.nonzero(m.lbs_weights[v] != 0).flatten().tolist()
                pdirs = (m.posedirs[v] != 0).any(0).reshape(15, 9).any(1)
                joints = with_ancestors(skin) | with_ancestors([j + 1 for j in torch.nonzero(pdirs).flatten().tolist()])
            cols = list(range(10)) + list(range(55, 61))  # shape, global rotation, translation
            cols += [10 + 3 * (j - 1) + c for j in joints if j > 0 for c in range(3)]
            deps.append(cols)
        o, c0 = h * rows_per_hand, h * N_HAND
        for k, cols in enumerate(deps):
            cc = [c0 + c for c in cols]
            pat[o + 2 * k, cc] = pat[o + 2 * k + 1, cc] = True  # (u, v) of keypoint k
            pat[o + 42 + k, cc] = True  # relative depth z_k - z_wrist
            pat[o + 42 + k, [c0 + c for c in deps[0]]] = True
        for i in range(55):
            pat[o + 63 + i, c0 + i] = True  # shape and articulation priors
        pat[-3:, [c0 + c for c in deps[0]]] = True  # wrist offset
    return pat


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return sorted(times)[len(times) // 2]


def scipy_time_to_cost(fn64, x0: np.ndarray, target: float) -> tuple[float, float, float, int]:
    """Seconds until scipy's LM first evaluates a cost <= ``target``, its converged cost, total seconds, nfev."""
    from scipy.optimize import least_squares

    reached = [None]
    t0 = time.perf_counter()

    def fun(x):
        with torch.no_grad():
            r = fn64(torch.from_numpy(x)[None])[0].numpy()
        if reached[0] is None and 0.5 * float(r @ r) <= target:
            reached[0] = time.perf_counter() - t0
        return r

    sol = least_squares(fun, x0, method="lm")
    total = time.perf_counter() - t0
    return (reached[0] if reached[0] is not None else float("nan")), float(sol.cost), total, int(sol.nfev)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8, help="frames (distinct problems) per timing")
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 8], help="frames solved together by one call")
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    kinds = ["mesh", "keypoints", "stacked"]
    ap.add_argument("--residual", choices=kinds, nargs="+", default=kinds)
    ap.add_argument("--scipy-frames", type=int, default=2, help="frames the scipy baseline is run on")
    variants = ["forward", "forward-sparse", "central-sparse", "central-sparse-lookahead"]
    ap.add_argument("--jacobian", choices=variants, nargs="+", default=variants[:3])
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    models = [load_hand_model("builtin", "right"), load_hand_model("builtin", "left")]
    truth, start, obs = make_frames(models, args.frames, torch.float32)
    kinds = args.residual
    jacs = args.jacobian
    fns = {"mesh": keypoints_mesh, "keypoints": keypoints_only, "stacked": "stacked"}
    pattern = sparsity_pattern(models)
    with torch.no_grad():  # the three residual implementations agree
        a, b, c = (residual_factory(models, obs, fns[k])(start) for k in ("mesh", "keypoints", "stacked"))
        assert torch.allclose(a, b, atol=1e-3) and torch.allclose(b, c, atol=1e-3), float((a - c).abs().max())
    from hands.fitting import color_columns
    from hands.fitting.lm import _jacobian_forward

    dense_j = _jacobian_forward(residual_factory(models, obs, keypoints_only), start, torch.arange(2 * N_HAND), None)
    assert ((dense_j != 0).any(0) <= pattern).all(), "the sparsity pattern misses nonzeros"
    n_colors = max(color_columns(pattern)) + 1
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, float32, two hands P=122, R=239, "
        f"{args.iterations} LM iterations, {args.frames} frames, median of {args.repeats}; "
        f"Jacobian pattern: {int(pattern.sum())} of {pattern.numel()} entries, {n_colors} colours; "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs"
    )
    final, ms_by = {}, {}
    head = f"{'residual':>9} | {'jacobian':>24} | {'batch':>5} | {'ms/frame':>8} | {'cost start':>10} | {'cost end':>9}"
    print(head + " | target 20 ms\n" + "-" * (len(head) + 15))
    for kind in kinds:
        for jac in jacs:
            for bsz in args.batch:
                chunks = [slice(i, min(i + bsz, args.frames)) for i in range(0, args.frames, bsz)]
                out = {}
                opts = {
                    "jacobian": jac.split("-")[0],
                    "jac_sparsity": pattern if "sparse" in jac else None,
                    "lookahead": jac.endswith("lookahead"),
                }

                def run(chunks=chunks, kind=kind, out=out, opts=opts):
                    for c in chunks:
                        fn = residual_factory(models, {k: v[c] for k, v in obs.items()}, fns[kind])
                        out[c.start] = solve(fn, start[c], iterations=args.iterations, **opts)

                ms = median_ms(run, args.repeats) / args.frames
                ms_by[kind, jac, bsz] = ms
                res_cost = torch.cat([out[c.start].cost for c in chunks])
                res_start = torch.cat([out[c.start].history_cost[0] for c in chunks])
                final[kind, jac, bsz] = torch.cat([out[c.start].x for c in chunks])
                print(
                    f"{kind:>9} | {jac:>24} | {bsz:>5} | {ms:>8.1f} | {res_start.median():>10.1f} | "
                    f"{res_cost.median():>9.2f} | {'met' if ms <= 20 else 'missed'}"
                )
    # scipy baseline on the first frames, float64 model and residuals, FD Jacobian (MINPACK lmdif)
    models64 = [load_hand_model("builtin", side, dtype=torch.float64) for side in ("right", "left")]
    n_sc = min(args.scipy_frames, args.frames)
    print(f"\nscipy.optimize.least_squares(method='lm'), float64, finite differences, {n_sc} frame(s):")
    reach = []
    for i in range(n_sc):
        fn64 = residual_factory(models64, {k: v[i : i + 1].double() for k, v in obs.items()}, keypoints_only)
        with torch.no_grad():  # our final cost (float64 evaluation), the largest over our variants
            ours_cost = max(0.5 * float((fn64(x[i : i + 1].double()) ** 2).sum()) for x in final.values())
        t_reach, cost_opt, t_total, nfev = scipy_time_to_cost(fn64, start[i].double().numpy(), ours_cost)
        reach.append(1e3 * t_reach)
        print(
            f"  frame {i}: our cost after {args.iterations} it. {ours_cost:.4f} (scipy's optimum {cost_opt:.4f}, "
            f"ours +{100 * (ours_cost / cost_opt - 1):.2f}%); scipy reaches our cost after {1e3 * t_reach:.0f} ms, "
            f"converges after {1e3 * t_total:.0f} ms ({nfev} evaluations)"
        )
    scipy_ms = float(np.median(reach))
    print(f"\nspeed-up vs scipy reaching the same cost (median {scipy_ms:.0f} ms per frame), target >= 10x:")
    for (kind, jac, bsz), ms in ms_by.items():
        print(f"  {kind:>9}, {jac:>24} Jacobian, batch {bsz:>3}: {scipy_ms / ms:6.1f}x")


if __name__ == "__main__":
    main()
