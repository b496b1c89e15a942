"""Forward time of the shared MANO-format layer (``HandModel``) against smplx's MANO layer, same model and batch.

Run: ``python benchmarks/bench_lbs.py [--model builtin|random|PATH] [--repeats N] [--batches 1 16 64]
[--threads 1 2] [--dtypes float32 float64]``

Prints, per (dtype, batch, threads), the median time of our ``HandModel.forward`` (vertices + joints +
keypoints, translation applied; under ``torch.no_grad`` it takes its compiled inference path when numba imports),
of the same forward with that path off (the torch path: what runs under autograd) and of the smplx MANO forward
(``lbs`` + translation) on the same arrays and inputs, the ratios smplx/ours and smplx/torch path, and the
largest vertex difference (metres). The baseline is
``smplx.lbs.lbs`` when the ``smplx`` package is importable; otherwise :func:`smplx_style_mano_forward`, a
re-implementation here of the same sequence of operations (smplx's ``batch_rodrigues`` with its ``+1e-8`` angle
offset, sequential per-joint chain, ``(B, V, 4, 4)`` skinning), which is what the table then says.
Uses the built-in hand when its asset exists, else a random model of MANO's size.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
import torch.nn.functional as F

from hands.models.hand_model import HandModel
from hands.models.mano_io import BUILTIN_ASSET, HandModelData, load_hand_model_data

PARENTS = np.array([-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14])


def random_mano_sized(n_v: int = 778, n_f: int = 1538, seed: int = 0) -> HandModelData:
    """A random model with MANO's array sizes (geometry meaningless, timing representative)."""
    rng = np.random.default_rng(seed)
    w = rng.random((n_v, 16)) ** 8
    jr = rng.random((16, n_v)) ** 8
    return HandModelData(
        v_template=rng.normal(size=(n_v, 3)) * 0.05,
        shapedirs=rng.normal(size=(n_v, 3, 10)) * 1e-3,
        posedirs=rng.normal(size=(n_v, 3, 135)) * 1e-3,
        J_regressor=jr / jr.sum(1, keepdims=True),
        weights=w / w.sum(1, keepdims=True),
        kintree_table=np.stack([PARENTS, np.arange(16)]),
        f=rng.integers(0, n_v, size=(n_f, 3)),
        fingertip_ids=np.array([744, 320, 443, 554, 671]),
        source="random-mano-sized",
    )


# ---------------------------------------------------------------- the smplx-style baseline (same op sequence)


def _smplx_rodrigues(r: torch.Tensor) -> torch.Tensor:
    n = r.shape[0]
    angle = torch.norm(r + 1e-8, dim=1, keepdim=True)
    d = r / angle
    cos, sin = torch.cos(angle)[:, None], torch.sin(angle)[:, None]
    rx, ry, rz = torch.split(d, 1, dim=1)
    zeros = torch.zeros((n, 1), dtype=r.dtype, device=r.device)
    k = torch.cat([zeros, -rz, ry, rz, zeros, -rx, -ry, rx, zeros], dim=1).view(n, 3, 3)
    eye = torch.eye(3, dtype=r.dtype, device=r.device)[None]
    return eye + sin * k + (1 - cos) * torch.bmm(k, k)


def _smplx_chain(rot: torch.Tensor, joints: torch.Tensor, parents: torch.Tensor):
    joints = joints[..., None]
    rel = joints.clone()
    rel[:, 1:] -= joints[:, parents[1:]]
    local = torch.cat(
        [F.pad(rot.reshape(-1, 3, 3), [0, 0, 0, 1]), F.pad(rel.reshape(-1, 3, 1), [0, 0, 0, 1], value=1)], 2
    )
    local = local.reshape(-1, joints.shape[1], 4, 4)
    chain = [local[:, 0]]
    for i in range(1, parents.shape[0]):
        chain.append(torch.matmul(chain[parents[i]], local[:, i]))
    g = torch.stack(chain, dim=1)
    rel_t = g - F.pad(torch.matmul(g, F.pad(joints, [0, 0, 0, 1])), [3, 0, 0, 0, 0, 0, 0, 0])
    return g[:, :, :3, 3], rel_t


def smplx_style_mano_forward(arrays: dict, betas, global_orient, hand_pose, transl):
    """smplx ``MANO.forward`` (flat hand mean, no PCA) as a sequence of the same torch operations.

    ``arrays``: ``v_template (V,3)``, ``shapedirs (V,3,K)``, ``posedirs (135, V*3)`` (smplx's layout),
    ``J_regressor (16,V)``, ``parents (16,)`` long, ``lbs_weights (V,16)``, ``pose_mean (48,)``.
    """
    full_pose = torch.cat([global_orient, hand_pose], dim=1)
    full_pose = full_pose + arrays["pose_mean"]
    b = betas.shape[0]
    v_shaped = arrays["v_template"] + torch.einsum("bl,mkl->bmk", betas, arrays["shapedirs"])
    j = torch.einsum("bik,ji->bjk", v_shaped, arrays["J_regressor"])
    rot = _smplx_rodrigues(full_pose.view(-1, 3)).view(b, -1, 3, 3)
    eye = torch.eye(3, dtype=betas.dtype, device=betas.device)
    feat = (rot[:, 1:] - eye).view(b, -1)
    v_posed = torch.matmul(feat, arrays["posedirs"]).view(b, -1, 3) + v_shaped
    j_posed, a = _smplx_chain(rot, j, arrays["parents"])
    w = arrays["lbs_weights"][None].expand(b, -1, -1)
    t = torch.matmul(w, a.view(b, 16, 16)).view(b, -1, 4, 4)
    ones = torch.ones(b, v_posed.shape[1], 1, dtype=betas.dtype, device=betas.device)
    v = torch.matmul(t, torch.cat([v_posed, ones], dim=2)[..., None])[:, :, :3, 0]
    return v + transl[:, None], j_posed + transl[:, None]


def smplx_baseline(model: HandModel):
    """``(name, fn(betas, global_orient, hand_pose, transl) -> (vertices, joints))`` for this model's arrays."""
    arrays = {
        "v_template": model.v_template,
        "shapedirs": model.shapedirs,
        "posedirs": model.posedirs.reshape(-1, model.posedirs.shape[-1]).T.contiguous(),
        "J_regressor": model.J_regressor,
        "parents": model.parents,
        "lbs_weights": model.lbs_weights,
        "pose_mean": torch.zeros(48, dtype=model.v_template.dtype),
    }
    try:
        from smplx.lbs import lbs as smplx_lbs  # noqa: PLC0415
    except ImportError:
        return "smplx-style re-implementation (smplx not installed)", (
            lambda b, g, p, t: smplx_style_mano_forward(arrays, b, g, p, t)
        )

    def real(betas, global_orient, hand_pose, transl):
        full_pose = torch.cat([global_orient, hand_pose], dim=1) + arrays["pose_mean"]
        v, j = smplx_lbs(
            betas, full_pose, arrays["v_template"], arrays["shapedirs"], arrays["posedirs"],
            arrays["J_regressor"], arrays["parents"], arrays["lbs_weights"], pose2rot=True,
        )  # fmt: skip
        return v + transl[:, None], j + transl[:, None]

    return "smplx.lbs.lbs (installed)", real


# ---------------------------------------------------------------- timing


def _median_times(fns, repeats: int, inner: int, clock=time.perf_counter) -> list[float]:
    """Median seconds per call of each function, the functions timed in turn inside every repeat (so a load
    change on a shared machine hits all of them alike)."""
    for fn in fns:
        for _ in range(3):
            fn()
    times = [[] for _ in fns]
    for _ in range(repeats):
        for fn, ts in zip(fns, times, strict=True):
            t0 = clock()
            for _ in range(inner):
                fn()
            ts.append((clock() - t0) / inner)
    return [statistics.median(ts) for ts in times]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="builtin" if BUILTIN_ASSET.is_file() else "random")
    ap.add_argument("--repeats", type=int, default=15, help="timed repeats (median reported)")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16, 64])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--dtypes", nargs="+", default=["float32", "float64"], choices=["float32", "float64"])
    ap.add_argument(
        "--clock",
        default="auto",
        choices=["auto", "cpu", "wall"],
        help="cpu: process CPU time (robust to other load on a shared machine, but with several threads it "
        "sums them); wall: elapsed time; auto: cpu for 1 thread, wall for more",
    )
    args = ap.parse_args()
    data = random_mano_sized() if args.model == "random" else load_hand_model_data(args.model)
    print(
        f"model: {data.source} (V={data.n_vertices}), torch {torch.__version__}, median of {args.repeats} "
        f"({args.clock} time)"
    )
    rows = []
    for dname in args.dtypes:
        dt = getattr(torch, dname)
        model = HandModel(data, dtype=dt)
        base_name, base = smplx_baseline(model)
        print(f"baseline: {base_name}")
        g = torch.Generator().manual_seed(0)
        for b in args.batches:
            betas = torch.randn(b, 10, generator=g, dtype=dt)
            pose = torch.randn(b, 45, generator=g, dtype=dt) * 0.5
            go = torch.randn(b, 3, generator=g, dtype=dt)
            tr = torch.randn(b, 3, generator=g, dtype=dt) * 0.1
            with torch.no_grad():
                dv = (model(betas, pose, go, tr).vertices - base(betas, go, pose, tr)[0]).abs().max().item()
            for th in args.threads:
                torch.set_num_threads(th)
                cpu = args.clock == "cpu" or (args.clock == "auto" and th == 1)
                clock = time.process_time if cpu else time.perf_counter
                inner = max(2, 100 // b)
                with torch.no_grad():
                    t_ours, t_torch, t_base = _median_times(
                        [
                            lambda m=model, a=(betas, pose, go, tr): m(*a),
                            lambda m=model, a=(betas, pose, go, tr): _torch_path(m, a),
                            lambda f=base, a=(betas, go, pose, tr): f(*a),
                        ],
                        args.repeats,
                        inner,
                        clock,
                    )
                rows.append((dname, b, th, t_ours, t_torch, t_base, dv, "cpu" if cpu else "wall"))
    print(
        f"{'dtype':>8} | {'batch':>5} | {'thr':>3} | {'ours ms':>8} | {'torch ms':>8} | {'smplx ms':>8} | "
        f"{'smplx/ours':>10} | {'smplx/torch':>11} | max |dv| m"
    )
    print("-" * 104)
    for dname, b, th, t_ours, t_torch, t_base, dv, ck in rows:
        print(
            f"{dname:>8} | {b:>5} | {th:>3} | {1e3 * t_ours:>8.3f} | {1e3 * t_torch:>8.3f} | {1e3 * t_base:>8.3f} | "
            f"{t_base / t_ours:>9.2f}x | {t_base / t_torch:>10.2f}x | {dv:.1e}    | {ck}"
        )
    print("ours: HandModel.forward as called (its compiled inference path when numba imports); torch: the same")
    print("forward with that path off (what runs under autograd or torch.func)")


def _torch_path(model: HandModel, args: tuple):
    """``model(*args)`` with the compiled inference path off (:data:`hands.models.hand_model._COMPILED`)."""
    from hands.models import hand_model  # noqa: PLC0415

    hand_model._COMPILED = False
    try:
        return model(*args)
    finally:
        hand_model._COMPILED = True


if __name__ == "__main__":
    main()
