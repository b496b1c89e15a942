"""The chapter-5 fitter (``hands.papers.rgb2hands.fitter``): ms per frame for two hands, and vs scipy.

Targets (issue 9): <= 20 ms per frame for two hands with 10 LM iterations on 2 CPU cores (batching over sequences
counts), and >= 10x faster than ``scipy.optimize.least_squares`` reaching the same final energy on the same frames.

Data: ``--sequences`` TZIONAS-like motions (seeds 0..S-1) of ``--frames`` frames, perfect network outputs rendered
from the truth (``observation_arrays_from_truth``) at ``--px`` pixels; every sequence starts from its true first
frame (``init``), so the timing is the tracking loop (the first-frame rotation search is timed once, separately).

Timed per variant (threads x dtype x Jacobian), the whole call (observation preprocessing, boundary renders, LM,
recovery) divided by the frames, the minimum of ``--repeats`` runs after a warm-up on every sequence (compiled
kernels, radius candidate sets): ``sequential`` = ``track_sequence`` per sequence (B = 1: the latency of one
tracked stream), ``batch S`` = ``track_sequences`` over all sequences (B = S: throughput). ``N procs`` rows:
:class:`~hands.papers.rgb2hands.parallel.TrackerPool` with ``--workers`` processes of one thread each, the
sequences split between them (each worker one batch); there the parent only waits, so its wall time per frame is
the figure (process start-up excluded, printed). The aligned 3-D error (Procrustes without rotation) is printed so
a fast but wrong variant shows.

Baseline: on ``--scipy-frames`` frames (frame 1 of sequences 0.., started from our fit of frame 0), ONE segment of
the frame's energy (the boundary/overlap selections fixed at the start, ``boundary_updates = 1``), the same residual
function in float64 for both: ``hands.fitting.solve`` (10 iterations, coloured ``--scipy-jacobian``: central
differences, as the fitter's ``"central64-sparse"`` does in float64) vs
``scipy.optimize.least_squares(method="lm")`` (MINPACK, its own finite differences), scipy's time taken at its first
evaluation whose energy is <= ours (a lower bound of what scipy needs to match us).

Times are process CPU time (the machine may be shared; the load average is printed), wall time next to it; with 2
threads the CPU time counts both. The target column judges the CPU time of the single-process rows and the wall
time of the ``N procs`` rows.

Run: ``python benchmarks/bench_rgb2hands_fit.py [--px 64] [--sequences 4] [--frames 6] [--threads 1 2]
[--dtype float32 float64] [--jacobian central64-sparse forward-sparse] [--scipy-frames 2] [--workers 2]
[--repeats 3]``
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np
import torch

from hands.data.motion import MotionConfig, default_camera, generate_motion
from hands.fitting import solve
from hands.metrics.alignment import align_two_hands_translation_scale
from hands.models.two_hands import TwoHandModel
from hands.papers.rgb2hands import energies as E
from hands.papers.rgb2hands import fitter as F

NAMES = ("seg_prob", "dense", "heat", "intra", "inter")


def make_data(model, n_seq: int, n_frames: int, px: int):
    cam = default_camera().resized(px, px)
    seqs = []
    for s in range(n_seq):
        mo = generate_motion(s, MotionConfig(regime="tzionas", n_frames=max(n_frames, 2)))
        arr = F.observation_arrays_from_truth(mo.vertices[:n_frames], mo.keypoints[:n_frames], cam.K, px, px, model)
        init = np.concatenate([mo.betas, mo.pose[0], mo.global_orient[0], mo.transl[0]], -1).reshape(-1)
        seqs.append((arr, init, mo.keypoints[:n_frames]))
    return cam, seqs


def aligned_error_mm(results, seqs) -> float:
    errs = []
    for res, (_, _, gt) in zip(results, seqs, strict=True):
        al = align_two_hands_translation_scale(res.keypoints3d, gt)
        errs.append(np.linalg.norm(al - gt, axis=-1).mean((1, 2)))
    return 1e3 * float(np.median(np.concatenate(errs)))


def scipy_time_to_energy(fn64, x0: np.ndarray, target: float, jac64=None) -> tuple[float, float, float, int]:
    """Seconds until scipy's LM first evaluates an energy <= ``target`` (1e-6 relative slack); its final energy,
    total seconds, nfev. ``jac64``: ``x (1, P) -> J (1, R, P)`` handed to scipy (else its own differences)."""
    from scipy.optimize import least_squares

    jac = "2-point"
    if jac64 is not None:

        def jac(x):
            with torch.no_grad():
                return jac64(torch.from_numpy(x)[None])[0].numpy()

    reached = [None]
    t0 = time.process_time()

    def fun(x):
        with torch.no_grad():
            r = fn64(torch.from_numpy(x)[None])[0].numpy()
        if reached[0] is None and float(r @ r) <= target * (1.0 + 1e-6):
            reached[0] = time.process_time() - t0
        return r

    sol = least_squares(fun, x0, method="lm", jac=jac, max_nfev=20000)
    total = time.process_time() - t0
    return (reached[0] if reached[0] is not None else float("nan")), 2.0 * float(sol.cost), total, int(sol.nfev)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--px", type=int, default=64)
    ap.add_argument("--sequences", type=int, default=4)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--dtype", nargs="+", default=["float32", "float64"])
    ap.add_argument("--jacobian", nargs="+", default=["analytic", "forward-sparse"])
    ap.add_argument("--scipy-frames", type=int, default=2)
    ap.add_argument("--workers", type=int, nargs="*", default=[2], help="TrackerPool rows (processes)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per row (the minimum is printed)")
    ap.add_argument(
        "--scipy-jacobian", default="analytic", help="our Jacobian in the scipy comparison (analytic or coloured)"
    )
    args = ap.parse_args()

    model = TwoHandModel(dtype=torch.float32)
    cam, seqs = make_data(model, args.sequences, args.frames, args.px)
    n_total = args.sequences * args.frames
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"torch {torch.__version__}, {args.sequences} sequences x {args.frames} frames at {args.px} px, two hands, "
        f"10 LM iterations per frame; load average {load:.1f} on {os.cpu_count()} CPUs"
    )
    head = (
        f"{'threads':>7} | {'dtype':>7} | {'jacobian':>16} | {'mode':>10} | {'cpu ms/fr':>9} | {'wall ms/fr':>10} | "
        f"{'3-D err mm':>10} | {'energy':>8}"
    )
    print(head + " | target 20 ms\n" + "-" * (len(head) + 15))
    best = {}

    def report(n_thr, dt, jac, mode, cpu, wall, err, en, judge):
        best[n_thr, dt, jac, mode] = judge
        print(
            f"{n_thr:>7} | {dt:>7} | {jac:>16} | {mode:>10} | {cpu:>9.1f} | {wall:>10.1f} | {err:>10.1f} | "
            f"{en:>8.4f} | {'met' if judge <= 20 else 'missed'}"
        )

    def timed(run):
        """min over --repeats of (cpu, wall) ms per frame, and the last result"""
        cpu = wall = float("inf")
        for _ in range(args.repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            res = run()
            cpu = min(cpu, 1e3 * (time.process_time() - c0) / n_total)
            wall = min(wall, 1e3 * (time.perf_counter() - t0) / n_total)
        return cpu, wall, res

    inits = [i for _, i, _ in seqs]
    outs = [a for a, _, _ in seqs]
    for n_thr in args.threads:
        torch.set_num_threads(n_thr)
        for dt in args.dtype:
            for jac in args.jacobian:
                cfg = F.FitterConfig(dtype=dt, jacobian=jac)
                tracker = F.Tracker(model, cfg)
                F.track_sequences(outs, cam.K, cfg, model, inits=inits, tracker=tracker)  # warm-up (compiles, caches)
                cpu, wall, res = timed(
                    lambda cfg=cfg, tracker=tracker: [
                        F.track_sequences([a], cam.K, cfg, model, inits=[i], tracker=tracker)[0]
                        for a, i in zip(outs, inits, strict=True)
                    ]
                )
                en = float(np.mean([r.energy.mean() for r in res]))
                report(n_thr, dt, jac, "sequential", cpu, wall, aligned_error_mm(res, seqs), en, cpu)
                cpu, wall, res = timed(
                    lambda cfg=cfg, tracker=tracker: F.track_sequences(
                        outs, cam.K, cfg, model, inits=inits, tracker=tracker
                    )
                )
                en = float(np.mean([r.energy.mean() for r in res]))
                report(n_thr, dt, jac, f"batch {args.sequences}", cpu, wall, aligned_error_mm(res, seqs), en, cpu)
    # worker processes, one thread each, the sequences split between them (hands.papers.rgb2hands.parallel);
    # the parent only waits: its CPU time is not the work, so the wall time per frame is the figure
    for n_work in args.workers:
        from hands.papers.rgb2hands.parallel import TrackerPool

        cfg = F.FitterConfig(dtype=args.dtype[0])
        t0 = time.perf_counter()
        with TrackerPool(model, cfg, workers=n_work) as pool:
            pool.track(outs, cam.K, inits=inits)  # start-up and warm-up
            start_s = time.perf_counter() - t0
            cpu, wall, res = timed(lambda pool=pool: pool.track(outs, cam.K, inits=inits))
        en = float(np.mean([r.energy.mean() for r in res]))
        report(
            f"{n_work}x1", cfg.dtype, cfg.jacobian, f"{n_work} procs", cpu, wall, aligned_error_mm(res, seqs), en, wall
        )
        print(f"        ({n_work} worker processes: start-up + first call {start_s:.1f} s, not in the figure)")
    torch.set_num_threads(args.threads[0])
    cfg = F.FitterConfig()
    tracker = F.Tracker(model, cfg)
    t0 = time.perf_counter()
    F.track_sequences([seqs[0][0]], cam.K, dataclasses.replace(cfg, iterations=0), model, tracker=tracker)
    print(
        f"\nfirst-frame initialisation (24 rotation candidates, {cfg.init_iterations} iterations): "
        f"{1e3 * (time.perf_counter() - t0):.0f} ms per sequence"
    )

    # ------------------------------------------------------------------ scipy on the same residual function
    cfg64 = F.FitterConfig(dtype="float64", boundary_updates=1)
    tr64 = F.Tracker(model, cfg64)
    ratios, ratios_a = [], []
    print(
        f"\nscipy.optimize.least_squares(method='lm') vs hands.fitting.solve, float64, one segment, "
        f"{args.scipy_frames} frame(s):"
    )
    for s in range(min(args.scipy_frames, len(seqs))):
        arr, init, _ = seqs[s]
        first = F.track_sequences([{k: v[:1] for k, v in arr.items()}], cam.K, cfg64, model, inits=[init], tracker=tr64)
        prev = torch.as_tensor(
            np.concatenate([first[0].betas, first[0].pose, first[0].global_orient, first[0].transl], -1).reshape(1, -1)
        )
        obs = E.prepare_observations(*[arr[k][1:2] for k in NAMES], tr64.features, tr64.alpha, dtype=torch.float64)
        boundary, overlap = tr64._selections(prev, obs, cam.K, cfg64)
        fn = tr64.residual_fn(obs, torch.as_tensor(cam.K), cfg64, prev, boundary, overlap)

        pattern = tr64.sparsity(cfg64, prev, boundary, overlap)
        k64 = torch.as_tensor(cam.K)
        analytic = tr64.analytic_jacobian(obs, k64, cfg64, prev, boundary, overlap)

        def dense_jac(x, analytic=analytic):
            return analytic(x).to_dense()

        def ours(fn=fn, prev=prev, pattern=pattern, analytic=analytic, jac=args.scipy_jacobian):
            return solve(
                fn,
                prev,
                iterations=10,
                jacobian=analytic if jac == "analytic" else jac,
                jac_sparsity=None if jac == "analytic" else pattern,
                mode="levenberg",
                damping=1.0,
                ftol=0.0,
                xtol=0.0,
            )

        ours()
        t0 = time.process_time()
        r = ours()
        t_ours = time.process_time() - t0
        e_ours = 2.0 * float(r.cost[0])
        t_reach, e_scipy, t_total, nfev = scipy_time_to_energy(fn, prev[0].numpy(), e_ours)
        ratios.append(t_reach / t_ours)
        print(
            f"  frame {s}: start {2.0 * float(r.history_cost[0, 0]):.4f}, ours {e_ours:.4f} in {1e3 * t_ours:.1f} ms; "
            f"scipy (own differences) reaches it after {1e3 * t_reach:.0f} ms, converges to {e_scipy:.4f} after "
            f"{1e3 * t_total:.0f} ms ({nfev} evaluations): {t_reach / t_ours:.1f}x"
        )
        t_reach_a, e_a, t_total_a, nfev_a = scipy_time_to_energy(fn, prev[0].numpy(), e_ours, dense_jac)
        ratios_a.append(t_reach_a / t_ours)
        print(
            f"           scipy given our analytic Jacobian reaches it after {1e3 * t_reach_a:.0f} ms, converges to "
            f"{e_a:.4f} after {1e3 * t_total_a:.0f} ms ({nfev_a} evaluations): {t_reach_a / t_ours:.1f}x"
        )
    print(
        f"speed-up vs scipy reaching the same energy (median): {float(np.median(ratios)):.1f}x with its own "
        f"differences, {float(np.median(ratios_a)):.1f}x given our Jacobian; target >= 10x"
    )
    for key, ms in best.items():
        if ms == min(best.values()):
            print(f"fastest variant: {key} at {ms:.1f} ms/frame")


if __name__ == "__main__":
    main()
