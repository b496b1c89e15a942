"""Benchmark of the chapter-4 loss and network (thesis Section 4.3.1: 89 ms per training step at batch 16,
5 ms per inference forward pass, on a GPU with Caffe).

Prints milliseconds for

* ``E_dissim`` forward + backward at batch 16 (256 image Gaussians, the builtin SoG), against a naive baseline:
  a Python loop over (image, model) Gaussian pairs, timed on one frame and 32 image Gaussians and scaled
  linearly to the full pair count;
* ``E_collision`` forward + backward at batch 16;
* one training step (forward, every term of Eq. 4.3, backward, Adam) at batch 16 for widths 64 and 16;
* one inference forward pass (batch 1) for widths 64 and 16.

Run: ``python benchmarks/bench_modelloss.py [--device cuda] [--threads N] [--repeats R]``.
"""

from __future__ import annotations

import argparse
import math
import time

import torch

from hands.models import load_hand_model
from hands.models.skeleton import Skeleton
from hands.models.sog import sog_from_hand_model
from hands.papers.modelloss import losses
from hands.papers.modelloss.module import ModelLossModule
from hands.papers.modelloss.network import default_rotation


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def timeit(fn, device: torch.device, repeats: int) -> float:
    """Median milliseconds of ``fn()`` over ``repeats`` runs after two warm-up calls."""
    fn()
    fn()
    times = []
    for _ in range(repeats):
        _sync(device)
        t = time.perf_counter()
        fn()
        _sync(device)
        times.append((time.perf_counter() - t) * 1000.0)
    times.sort()
    return times[len(times) // 2]


def synthetic_batch(skeleton: Skeleton, sog, b: int, n: int, device: torch.device) -> dict[str, torch.Tensor]:
    """A batch of the modelloss contract with plausible numbers (for timing only; not a rendered hand)."""
    g = torch.Generator().manual_seed(0)
    f = 128.0 * 0.5 / 0.3  # 300 mm cube at 0.5 m onto 128 px
    K = torch.tensor([[f, 0.0, 64.0], [0.0, f, 64.0], [0.0, 0.0, 1.0]]).expand(b, 3, 3).clone()
    centre = torch.tensor([0.0, 0.0, 0.5]).expand(b, 3).clone()
    rot = default_rotation(skeleton).expand(b, 3, 3)
    theta = skeleton.sample_articulation(b, g)
    kp = skeleton(theta).keypoints @ rot.transpose(1, 2) + centre[:, None]
    sizes = torch.tensor([8.0, 4.0, 2.0, 1.0, 0.5])
    img_sigma = sizes[torch.randint(0, 5, (b, n), generator=g)]
    batch = {
        "depth": torch.rand(b, 1, 128, 128, generator=g) * 2 - 1,
        "K": K,
        "centre": centre,
        "keypoints": kp,
        "label3d": torch.ones(b, 21, dtype=torch.bool),
        "label2d": torch.zeros(b, 21, dtype=torch.bool),
        "rays": torch.zeros(b, 21, 3),
        "img_mu": torch.rand(b, n, 2, generator=g) * 80 + 24,
        "img_sigma": img_sigma,
        "img_depth": torch.rand(b, n, generator=g) * 60 + 470,
        "img_mask": torch.ones(b, n, dtype=torch.bool),
    }
    return {k: v.to(device) for k, v in batch.items()}


def naive_e_dissim(mu_p, sigma_p, z_p, sigma_h, img_mu, img_sigma, img_z) -> torch.Tensor:
    """Eq. 4.4-4.6 of one frame with a Python loop over the Gaussian pairs (the baseline)."""
    num = mu_p.new_zeros(())
    for i in range(img_mu.shape[0]):
        for p in range(mu_p.shape[0]):
            var = img_sigma[i] ** 2 + sigma_p[p] ** 2
            s = 2 * math.pi * img_sigma[i] ** 2 * sigma_p[p] ** 2 / var
            s = s * torch.exp(-((img_mu[i] - mu_p[p]) ** 2).sum() / (2 * var))
            delta = torch.clamp(1 - (img_z[i] - z_p[p]).abs() / (2 * sigma_h[p]), min=0)
            num = num + delta * s
    den = mu_p.new_zeros(())
    for i in range(img_mu.shape[0]):
        for k in range(img_mu.shape[0]):
            var = img_sigma[i] ** 2 + img_sigma[k] ** 2
            den = den + 2 * math.pi * img_sigma[i] ** 2 * img_sigma[k] ** 2 / var * torch.exp(
                -((img_mu[i] - img_mu[k]) ** 2).sum() / (2 * var)
            )
    return -num / den


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch default)")
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    model = load_hand_model("builtin")
    skeleton = Skeleton.from_hand_model(model)
    sog = sog_from_hand_model(model, skeleton)
    b, n = 16, 256
    print(f"device {device}, torch threads {torch.get_num_threads()}, batch {b}, {n} image Gaussians, "
          f"{sog.n_gaussians} model Gaussians")  # fmt: skip
    batch = synthetic_batch(skeleton, sog, b, n, device)

    # --- E_dissim forward + backward
    mod = ModelLossModule({"model": {"width": 8}}, skeleton, sog).to(device)
    with torch.no_grad():
        out = mod(batch)
    mu = out["mu"].detach().requires_grad_()
    sigma = out["sigma"].detach().requires_grad_()
    args_img = (batch["K"], batch["img_mu"], batch["img_sigma"], batch["img_depth"], batch["img_mask"])

    def dissim() -> None:
        losses.e_dissim(mu, sigma, *args_img).sum().backward()

    t_dissim = timeit(dissim, device, args.repeats)
    # naive baseline: one frame, 32 image Gaussians, scaled to b frames x n image Gaussians
    n_small = 32
    mu_c, sig_c = mu[:1].detach().cpu().requires_grad_(), sigma[:1].detach().cpu().requires_grad_()

    def naive() -> None:
        from hands.models.sog import project_sog

        mu_p, sigma_p = project_sog(mu_c, sig_c, batch["K"][:1].cpu())
        e = naive_e_dissim(
            mu_p[0], sigma_p[0], mu_c[0, :, 2] * 1000 - sig_c[0] * 1000, sig_c[0] * 1000,
            batch["img_mu"][0, :n_small].cpu(), batch["img_sigma"][0, :n_small].cpu(),
            batch["img_depth"][0, :n_small].cpu(),
        )  # fmt: skip
        e.backward()

    t_naive_small = timeit(naive, torch.device("cpu"), max(1, args.repeats // 5))
    pairs_small = n_small * sog.n_gaussians + n_small * n_small
    pairs_full = b * (n * sog.n_gaussians + n * n)
    t_naive = t_naive_small * pairs_full / pairs_small
    print(f"E_dissim fwd+bwd (B={b}):        {t_dissim:9.2f} ms   (target < 20 ms on CPU)")
    print(f"  naive pair loop, scaled:       {t_naive:9.0f} ms   ({t_naive_small:.0f} ms for 1 frame x {n_small} "
          f"image Gaussians; ratio {t_naive / t_dissim:.0f}x)")  # fmt: skip

    def collision() -> None:
        losses.e_collision(mu, sigma, mod.pair_mask).sum().backward()

    print(f"E_collision fwd+bwd (B={b}):     {timeit(collision, device, args.repeats):9.2f} ms")

    # --- training step and inference
    for width in (64, 16):
        t_step, t_inf = bench_width(width, skeleton, sog, batch, device, args.repeats)
        print(
            f"width {width:2d}: training step (B={b}) {t_step:8.1f} ms (thesis 89 ms, GPU; ratio {t_step / 89:.1f}x), "
            f"inference (B=1) {t_inf:6.1f} ms (thesis 5 ms; ratio {t_inf / 5:.1f}x)"
        )


def bench_width(width: int, skeleton, sog, batch, device: torch.device, repeats: int) -> tuple[float, float]:
    """Milliseconds of one proposed-method training step (all terms, Adam) and of one inference forward (B=1)."""
    torch.manual_seed(0)
    mod = ModelLossModule({"model": {"width": width}}, skeleton, sog).to(device)
    opt = mod.configure_optimizers()["optimizer"]

    def step() -> None:
        loss = mod.total_loss(mod.loss_terms(batch))
        opt.zero_grad()
        loss.backward()
        opt.step()

    t_step = timeit(step, device, max(3, repeats // 2))
    one = {k: v[:1] for k, v in batch.items()}
    mod.eval()
    return t_step, timeit(lambda: mod.predict(one), device, repeats)


if __name__ == "__main__":
    main()
