"""BoneSpheres samples the rest surface at each shared grid point once: same point set, same radii."""

from __future__ import annotations

import sys
from pathlib import Path

import torch

from hands.models import load_hand_model
from hands.models.two_hands import BoneSpheres

sys.path.insert(0, str(Path(__file__).parent))
import synthetic_mano as sm  # noqa: E402

D = torch.float64


def test_deduplicated_surface_points_give_the_full_grid_and_the_same_radii(tmp_path):
    model = load_hand_model(sm.write_npz(sm.build_model(), tmp_path / "hand.npz"), dtype=D)
    spheres = BoneSpheres(model, per_bone=2, surface_order=3)
    betas = torch.randn(3, 10, dtype=D, generator=torch.Generator().manual_seed(0)) * 0.8
    v = model.v_template + torch.einsum("bk,vck->bvc", betas, model.shapedirs)
    full = torch.einsum("kt,bftc->bfkc", spheres.bary, v[:, model.faces]).reshape(3, -1, 3)
    uniq = torch.einsum("ut,butc->buc", spheres.surface_bary, v[:, spheres.surface_vertices])
    # fewer points (corners and edge points are shared), and every grid point is one of them
    n_f, n_k = model.faces.shape[0], spheres.bary.shape[0]
    assert uniq.shape[1] < full.shape[1] == n_f * n_k
    exact = "donot_use_mm_for_euclid_dist"
    assert torch.cdist(full, uniq, compute_mode=exact).amin(dim=2).max() < 1e-15
    assert torch.cdist(uniq, full, compute_mode=exact).amin(dim=2).max() < 1e-15
    brute = 0.95 * torch.cdist(spheres.rest_centers(betas), full).amin(dim=2)
    torch.testing.assert_close(spheres.radii(betas), brute, atol=1e-12, rtol=0)
