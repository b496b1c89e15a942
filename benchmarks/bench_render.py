"""Benchmark of hands.render: two-hand frames at 128 x 128 and 256 x 256 and the differentiable interpolation.

Run:  python benchmarks/bench_render.py [--frames 50] [--size 128 256]

Prints ms per frame (wall-clock mean and min over the frames, and the mean CPU time of the process: the min and
the CPU time are less affected by other load on the machine, which only delays the process) of the depth +
face-id + barycentric + hand-label buffers from the z-buffer rasteriser (``backend="raster"``, the default; also
with its numpy loops instead of the compiled ones, "raster, numpy loops"), the Embree ray caster (the previous
default), the older numpy rasteriser and trimesh's pure-python intersector, with the ratios against the
rasteriser measured in the same run; then the torch interpolation / depth (forward + backward) for fixed
visibility. Uses the built-in hand when its asset is present, else two icospheres of 1280 faces each (printed).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import trimesh

from hands.render import (
    _compiled,
    available_backends,
    first_hit,
    interpolate,
    interpolate_torch,
    render_buffers,
    render_depth_torch,
)
from hands.render.raycast import camera_rays


def two_hands() -> tuple[str, list[tuple[np.ndarray, np.ndarray]], list[np.ndarray]]:
    """Two meshes in the camera frame and a 3-channel vertex attribute for each (dense-matching colours)."""
    try:
        from hands.models import load_hand_model

        meshes, colors = [], []
        for side, shift in (("right", [0.05, 0.0, 0.45]), ("left", [-0.05, 0.01, 0.5])):
            model = load_hand_model("builtin", side=side, dtype=torch.float64)
            orient = torch.tensor([[-np.pi / 2, 0.0, 0.0]], dtype=torch.float64)
            v = model(global_orient=orient).vertices[0].detach().numpy()
            meshes.append((v - v.mean(0) + shift, model.faces.numpy()))
            colors.append(model.data.dense_colors)
        what = f"built-in hand x2 ({len(meshes[0][0])} vertices, {len(meshes[0][1])} faces each)"
    except Exception as exc:  # the asset is missing: fall back to spheres of similar size
        m = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
        meshes = [(v + [0.03, 0.0, 0.45], f), (v + [-0.03, 0.01, 0.5], f)]
        colors = [(v - v.min(0)) / np.ptp(v, 0)] * 2
        what = f"icosphere x2 ({len(v)} vertices, {len(f)} faces each; built-in hand unavailable: {exc})"
    return what, meshes, colors


def render(meshes, K: np.ndarray, s: int, backend: str):
    """``render_buffers`` with ``backend``; ``"raster-numpy"``: the default rasteriser with its numpy loops instead of
    the compiled ones (:mod:`hands.render._compiled`), the same buffers to the bit."""
    if backend != "raster-numpy":
        return render_buffers(meshes, K, s, s, backend=backend)
    was = _compiled.AVAILABLE
    _compiled.AVAILABLE = False
    try:
        return render_buffers(meshes, K, s, s, backend="raster")
    finally:
        _compiled.AVAILABLE = was


def per_frame_ms(fn, frames: int) -> float:
    return frame_times_ms(fn, frames)[0]


def frame_times_ms(fn, frames: int) -> tuple[float, float, float]:
    """Mean wall, min wall and mean CPU ms per call of ``fn(i)`` over ``frames`` calls after a warm-up call.

    CPU time (``time.process_time``, all threads of this process) is what a frame costs when the process
    is descheduled by other load; wall time includes the waiting.
    """
    fn(0)  # warm-up (imports, caches)
    wall, cpu = [], []
    for i in range(frames):
        t0, c0 = time.perf_counter(), time.process_time()
        fn(i + 1)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.mean(wall)) * 1e3, float(np.min(wall)) * 1e3, float(np.mean(cpu)) * 1e3


def compare_buffers(meshes, K: np.ndarray, s: int, frames: int, baseline_frames: int) -> None:
    """Rasteriser vs each ray caster on one frame: ms per frame (wall mean / min, CPU mean) and agreement."""
    print(f"\n--- image {s} x {s} ---")

    def moved(i: int) -> list[tuple[np.ndarray, np.ndarray]]:
        # a new pose every frame, so nothing (no BVH) is reused between frames
        return [(v + [1e-4 * i, 0.0, 0.0], f) for v, f in meshes]

    def frame(backend: str):
        return lambda i: render(moved(i), K, s, backend)

    counts = {
        "raster": frames,
        "raster-numpy": frames,
        "embree": frames,
        "numpy": max(1, frames // 5),
        "trimesh": baseline_frames,
    }
    counts = {b: n for b, n in counts.items() if b.startswith("raster") or b in available_backends()}
    if not _compiled.AVAILABLE:  # the default already is the numpy formulation
        counts.pop("raster-numpy")
    # interleave the backends in rounds so that changing load on the machine hits all of them alike (a
    # backend with fewer frames than rounds runs in the first round only)
    times: dict[str, list[tuple[float, float, float]]] = {b: [] for b in counts}
    rounds = 3
    for i in range(rounds):
        for b, n in counts.items():
            if n >= rounds or i == 0:
                times[b].append(frame_times_ms(frame(b), n // rounds if n >= rounds else n))
    ref = render_buffers(meshes, K, s, s)
    print(f"visible pixels: {int(ref.mask.sum())} ({int((ref.mesh_id == 0).sum())} / {int((ref.mesh_id == 1).sum())})")
    print(f"{'render_buffers backend':26s} {'wall mean':>10s} {'wall min':>9s} {'CPU mean':>9s}  (ms/frame)")
    stats = {b: np.array(ts) for b, ts in times.items()}
    mean = {b: float(t[:, 0].mean()) for b, t in stats.items()}
    best = {b: float(t[:, 1].min()) for b, t in stats.items()}
    cpu = {b: float(t[:, 2].mean()) for b, t in stats.items()}
    label = {
        "raster": "raster (default)",
        "raster-numpy": "raster, numpy loops",
        "embree": "embree (old default)",
        "numpy": "numpy rasteriser (old)",
    }
    for b in times:
        other = render(meshes, K, s, b)
        both = ref.mask & other.mask
        agree = (ref.face_id == other.face_id)[both].mean() if both.any() else 1.0
        ratio = (
            ""
            if b == "raster"
            else f"  raster faster: {mean[b] / mean['raster']:.1f}x wall, {best[b] / best['raster']:.1f}x min, "
            f"{cpu[b] / cpu['raster']:.1f}x CPU"
        )
        print(
            f"{label.get(b, b + ' pure-python'):26s} {mean[b]:10.2f} {best[b]:9.2f} {cpu[b]:9.2f}{ratio}; "
            f"same face id on {100 * agree:.2f} % of covered px, mask differs on {int((ref.mask != other.mask).sum())}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=50)
    parser.add_argument("--baseline-frames", type=int, default=3)
    parser.add_argument("--size", type=int, nargs="+", default=[128, 256], help="image sizes (square)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1: per-frame work)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    what, meshes, colors = two_hands()
    print(f"scene: {what}; backends available: raster, {', '.join(available_backends())}")
    print(f"torch threads: {torch.get_num_threads()}")
    for s in args.size:
        K = np.array([[180.0 * s / 128, 0.0, (s - 1) / 2], [0.0, 180.0 * s / 128, (s - 1) / 2], [0.0, 0.0, 1.0]])
        compare_buffers(meshes, K, s, args.frames, args.baseline_frames)
        if "embree" in available_backends():
            origins, dirs = camera_rays(K, s, s)
            all_v = np.concatenate([v for v, _ in meshes])
            all_f = np.concatenate([meshes[0][1], meshes[1][1] + len(meshes[0][0])])

            def bvh(i: int, all_v=all_v, all_f=all_f, origins=origins, dirs=dirs) -> None:
                first_hit(all_v + [1e-4 * i, 0, 0], all_f, origins, dirs, "embree")

            print(f"  embree first_hit alone on all {s * s} rays: {per_frame_ms(bvh, args.frames):8.2f} ms/frame")

    s = args.size[0]
    print(f"\n--- attributes at {s} x {s} ---")
    K = np.array([[180.0 * s / 128, 0.0, (s - 1) / 2], [0.0, 180.0 * s / 128, (s - 1) / 2], [0.0, 0.0, 1.0]])
    buf = render_buffers(meshes, K, s, s)
    interp_ms = per_frame_ms(lambda i: interpolate(buf, colors), args.frames)
    print(f"interpolate (numpy, 3 ch):           {interp_ms:8.2f} ms/frame")

    for dtype in (torch.float32, torch.float64):
        fid = torch.as_tensor(buf.face_id_of(0))
        verts = torch.tensor(meshes[0][0], dtype=dtype, requires_grad=True)
        attrs = torch.tensor(colors[0], dtype=dtype, requires_grad=True)
        faces = torch.as_tensor(meshes[0][1])

        def interp_step(i: int, fid=fid, verts=verts, faces=faces, attrs=attrs) -> None:
            interpolate_torch(fid, verts, faces, attrs, K).sum().backward()

        def depth_step(i: int, fid=fid, verts=verts, faces=faces) -> None:
            render_depth_torch(fid, verts, faces, K).sum().backward()

        name = str(dtype).replace("torch.", "")
        print(f"interpolate_torch fwd+bwd ({name}):  {per_frame_ms(interp_step, args.frames):8.2f} ms/frame")
        print(f"render_depth_torch fwd+bwd ({name}): {per_frame_ms(depth_step, args.frames):8.2f} ms/frame")


if __name__ == "__main__":
    main()
