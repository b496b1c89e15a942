"""Benchmark of the textured hand layer (chapter 7, Eq. 7.7): one hand at 224 x 224, forward + backward.

Run:  python benchmarks/bench_html_render.py [--repeats 30] [--px 224] [--texture-px 128] [--threads 1]

One step = pose the built-in hand (LBS), rasterise (no gradient), differentiable barycentrics, UV / position /
normal interpolation, texture sampling, shading, ``photometric_loss`` and ``loss.backward()`` to the texture and
the pose parameters (betas, pose, global_orient, transl). Prints the median wall-clock and process-CPU ms per
step (the CPU time is less affected by other load on the machine, which only delays the process), the share of
the non-differentiable rasterisation in it, and the same step through a baseline measured in the same run: the
straightforward composition of the public functions of :mod:`hands.render.differentiable` (one
``interpolate_torch`` each for UV, position and normal, so three ray-triangle passes, and
``texture_sample_torch`` / shading on the full ``H x W`` image instead of the covered pixels only). Both
pipelines are checked to give the same image first. Target: <= 30 ms per step on one CPU core.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from hands.models.hand_model import load_hand_model
from hands.papers.html.layer import DEFAULT_LIGHT, TexturedHand, photometric_loss, vertex_normals_torch
from hands.render.differentiable import interpolate_torch, texture_sample_torch


def setup(px: int, s: int, dtype: torch.dtype):
    model = load_hand_model("builtin", dtype=dtype)
    layer = TexturedHand(model, s)
    orient = torch.tensor([[-np.pi / 2, 0.0, 0.0]], dtype=dtype)
    v = model(global_orient=orient).vertices[0]
    centre = (v.max(0).values + v.min(0).values) / 2
    transl = (torch.tensor([0.0, 0.0, 0.45], dtype=dtype) - centre).unsqueeze(0).detach()
    f = 0.8 * px * 0.45 / 0.2
    K = torch.tensor([[[f, 0.0, (px - 1) / 2], [0.0, f, (px - 1) / 2], [0.0, 0.0, 1.0]]], dtype=dtype)
    gen = torch.Generator().manual_seed(0)
    texture = torch.rand(1, s, s, 3, dtype=dtype, generator=gen)
    pose = 0.1 * torch.randn(1, 45, dtype=dtype, generator=gen)
    with torch.no_grad():
        target = layer(None, pose, orient, transl, texture, K, px).image
    return layer, orient, transl, K, texture, pose, target


def baseline_render(layer, betas, pose, orient, transl, texture, K, px, face_id):
    """The same image through the public differentiable functions on full images."""
    model = layer.hand_model
    verts = model(betas=betas, pose=pose, global_orient=orient, transl=transl).vertices
    uv = interpolate_torch(face_id, verts, model.faces, layer.uv_coords, K, attr_faces=layer.uv_faces)
    pos = interpolate_torch(face_id, verts, model.faces, verts, K)
    nrm = interpolate_torch(face_id, verts, model.faces, vertex_normals_torch(verts, model.faces), K)
    nrm = nrm / nrm.norm(dim=-1, keepdim=True).clamp_min(1e-30)
    albedo = texture_sample_torch(uv, texture)
    to_light = torch.as_tensor(DEFAULT_LIGHT.position, dtype=verts.dtype) - pos
    to_light = to_light / to_light.norm(dim=-1, keepdim=True).clamp_min(1e-30)
    shade = DEFAULT_LIGHT.ambient + DEFAULT_LIGHT.diffuse * (nrm * to_light).sum(-1).clamp_min(0.0)
    return albedo * (shade * (face_id >= 0)).unsqueeze(-1)


def timed(fn, repeats: int) -> tuple[float, float, float]:
    """Median wall-clock, median and min process-CPU ms of ``fn()`` over ``repeats`` calls (after a warm-up)."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return 1e3 * statistics.median(wall), 1e3 * statistics.median(cpu), 1e3 * min(cpu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--px", type=int, default=224)
    ap.add_argument("--texture-px", type=int, default=128)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--float64", action="store_true", help="model and render in float64 (default float32)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    dtype = torch.float64 if args.float64 else torch.float32
    px, s = args.px, args.texture_px
    layer, orient, transl0, K, texture0, pose0, target = setup(px, s, dtype)

    def leaves():
        return [
            torch.zeros(1, 10, dtype=dtype, requires_grad=True),
            (pose0 + 0.02).requires_grad_(),
            orient.clone().requires_grad_(),
            (transl0 + 0.002).requires_grad_(),
            (texture0 * 0.9).requires_grad_(),
        ]

    def step():
        betas, pose, go, transl, tex = leaves()
        out = layer(betas, pose, go, transl, tex, K, px)
        photometric_loss(out.image, target, out.mask).backward()
        return out, (betas, pose, go, transl, tex)

    def baseline_step():
        betas, pose, go, transl, tex = leaves()
        with torch.no_grad():
            verts = layer.hand_model(betas=betas, pose=pose, global_orient=go, transl=transl).vertices
        fid = layer.visibility(verts, K, px)
        image = baseline_render(layer, betas, pose, go, transl, tex, K, px, fid)
        photometric_loss(image, target, fid >= 0).backward()
        return image, (betas, pose, go, transl, tex)

    out, grads = step()
    ref, ref_grads = baseline_step()
    tol = 1e-5 if dtype == torch.float32 else 1e-10
    assert torch.allclose(out.image, ref, atol=tol), float((out.image - ref).abs().max())
    for a, b in zip(grads, ref_grads, strict=True):
        assert torch.allclose(a.grad, b.grad, rtol=1e-3, atol=1e-5), float((a.grad - b.grad).abs().max())
    with torch.no_grad():
        verts = layer.hand_model(pose=pose0 + 0.02, global_orient=orient, transl=transl0 + 0.002).vertices

    raster = timed(lambda: layer.visibility(verts, K, px), args.repeats)
    ours = timed(step, args.repeats)
    base = timed(baseline_step, args.repeats)
    n_px = int(out.mask.sum())
    print(
        f"one hand {px}x{px} ({n_px} covered pixels), texture {s}x{s}, {str(dtype)[6:]}, "
        f"{torch.get_num_threads()} thread(s), median of {args.repeats}"
    )
    print("step (forward + photometric loss + backward to texture, betas, pose, orient, transl):")
    print(f"  layer    : {ours[0]:7.2f} ms wall  {ours[1]:7.2f} ms cpu  (min {ours[2]:.2f})")
    print(
        f"  baseline : {base[0]:7.2f} ms wall  {base[1]:7.2f} ms cpu  (min {base[2]:.2f}; "
        "public full-image composition)"
    )
    print(f"  ratio    : {base[0] / ours[0]:7.2f} x wall  {base[1] / ours[1]:7.2f} x cpu  (baseline / layer)")
    print(
        f"rasterisation (no grad): {raster[0]:.2f} ms wall, {raster[1]:.2f} ms cpu = "
        f"{100 * raster[1] / ours[1]:.0f} % of the layer's step (cpu)"
    )
    print(f"target <= 30 ms per step: {'met' if ours[1] <= 30 else 'NOT met'} (cpu time)")


if __name__ == "__main__":
    main()
