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
    brute = 0.95 * torch.cdist(spheres.rest_centers(betas), full, compute_mode=exact).amin(dim=2)
    torch.testing.assert_close(spheres.radii(betas), brute, atol=1e-12, rtol=0)


def _brute_radii(spheres: BoneSpheres, betas: torch.Tensor) -> torch.Tensor:
    """0.95 x the distance from every rest centre to every surface sample (no candidate sets), float64."""
    m = spheres.model
    v = m.v_template.double() + torch.einsum("bk,vck->bvc", betas.double(), m.shapedirs.double()[..., : betas.shape[1]])
    pts = torch.einsum("ut,butc->buc", spheres.surface_bary.double(), v[:, spheres.surface_vertices])
    c = spheres.rest_centers(betas.double().to(m.v_template.dtype)).double()
    return 0.95 * torch.cdist(c, pts, compute_mode="donot_use_mm_for_euclid_dist").amin(dim=2)


def test_radii_from_candidate_sets_equal_the_distance_to_every_sample():
    """radii() looks only at each sphere's candidate samples for the row's |beta| level (RADIUS_LEVELS); the
    minimum must be the one over all ~7k samples: at every level, across level edges, in one batch of mixed
    levels and beyond the last level, in float64 and float32."""
    from hands.models.two_hands import TwoHandModel

    for dt, tol in ((torch.float64, 1e-12), (torch.float32, 1e-7)):
        sph = TwoHandModel(dtype=dt).spheres[1]
        g = torch.Generator().manual_seed(3)
        norms = torch.tensor([0.0, 0.2, 0.5, 0.51, 0.99, 1.7, 2.0, 2.9, 3.5, 4.0, 4.6, 5.9, 6.5, 8.0], dtype=dt)
        d = torch.randn(len(norms), 10, generator=g, dtype=dt)
        betas = d / d.norm(dim=1, keepdim=True) * norms[:, None]
        want = _brute_radii(sph, betas)
        got = sph.radii(betas)  # mixed levels in one call
        assert got.dtype == dt and got.shape == (len(norms), sph.n_spheres)
        torch.testing.assert_close(got.double(), want, atol=tol, rtol=0)
        for i in range(len(norms)):  # one row at a time (a single level)
            torch.testing.assert_close(sph.radii(betas[i : i + 1]).double(), want[i : i + 1], atol=tol, rtol=0)
        # fewer shape coefficients than the model has: the rest are zero
        torch.testing.assert_close(
            sph.radii(betas[:5, :4]).double(), _brute_radii(sph, betas[:5, :4]), atol=tol, rtol=0
        )
    # the candidate sets are much smaller than the sample set at small levels (the point of them)
    e0, _ = sph._radius_candidates(sph.RADIUS_LEVELS[0])
    assert e0.shape[1] < sph.surface_vertices.shape[0] / 20
