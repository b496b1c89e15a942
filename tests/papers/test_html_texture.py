"""Chapter 7's texture model: atlas convention, synthetic scans, canonicalization, PCA, Fig. 7.6 metrics (tiny)."""

from __future__ import annotations

import numpy as np
import pytest

from hands.errors import DataError
from hands.papers.html.atlas import (
    atlas_maps,
    atlas_mask,
    push_pull,
    rasterize_uv,
    texel_faces,
    texel_to_uv,
    uv_to_texel,
)
from hands.papers.html.canonical import canonicalize, remove_shading, well_lit
from hands.papers.html.pca import TexturePCA, build_pca, load_pca
from hands.papers.html.scans import make_scans
from hands.papers.html.texeval import evaluate_texture_model, figure_7_6, figure_components, specificity

S = 32
CONFIG = {"n_subjects": 6, "texture_px": S}


@pytest.fixture(scope="module")
def scans():
    return make_scans(CONFIG, seed=3)


@pytest.fixture(scope="module")
def textures(scans):
    return {sr: canonicalize(scans, CONFIG, shading_removal=sr) for sr in (True, False)}


# ------------------------------------------------------------------------------------------ atlas
def test_v_flip_round_trip_and_convention():
    # texel (row 0, col 0) is the top-left: u = 0.5 / S, v = 1 - 0.5 / S
    assert np.allclose(texel_to_uv(np.array([0.0, 0.0]), 4), [0.125, 0.875])
    assert np.allclose(uv_to_texel(np.array([0.0, 1.0]), 4), [-0.5, -0.5])  # (u, v) = (0, 1): top-left corner
    assert np.allclose(uv_to_texel(np.array([1.0, 0.0]), 4), [3.5, 3.5])  # bottom-right corner
    uv = np.random.default_rng(0).random((10, 2))
    assert np.allclose(texel_to_uv(uv_to_texel(uv, 16), 16), uv)
    with pytest.raises(ValueError, match="uv"):
        uv_to_texel(np.zeros((3, 3)), 4)


def test_rasterize_known_triangle():
    # the lower-left half of the square below the diagonal u = v ... in texel terms: v <= u
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    face, bary = rasterize_uv(uv, np.array([[0, 1, 2]]), 8)
    rows, cols = np.mgrid[0:8, 0:8]
    u, v = (cols + 0.5) / 8, 1 - (rows + 0.5) / 8
    assert np.array_equal(face == 0, v <= u + 1e-12)  # the v flip: the triangle is the bottom-right half
    inside = face == 0
    rebuilt = np.einsum("hwk,kd->hwd", bary, uv)  # barycentrics reproduce the texel centres' UVs
    assert np.allclose(rebuilt[inside], np.stack([u, v], -1)[inside])
    assert np.allclose(bary[inside].sum(-1), 1.0) and (face[~inside] == -1).all()


def test_builtin_atlas_maps():
    m = atlas_maps(S)
    assert m.mask is atlas_mask(S) and atlas_maps(S) is m  # cached
    face, bary = texel_faces(S)
    assert ((face >= 0) == m.mask).all() and 0.3 < m.mask.mean() < 0.8
    # each atlas texel's centre is inside its UV triangle: barycentrics of the built-in UVs give it back
    from hands.models.mano_io import load_hand_model_data

    d = load_hand_model_data("builtin", "right")
    uv = np.einsum("tk,tkd->td", bary[m.mask], np.asarray(d.uv_coords)[np.asarray(d.uv_faces)[face[m.mask]]])
    rows, cols = np.nonzero(m.mask)
    assert np.allclose(uv_to_texel(uv, S), np.stack([cols, rows], -1), atol=1e-6)
    # palm texels' rest normals point to -y (the built-in hand's palm), back texels' to +y
    assert m.normal[m.palm][:, 1].mean() < -0.3 and m.normal[m.mask & ~m.palm][:, 1].mean() > 0.3
    assert 0.3 < m.palm.sum() / m.mask.sum() < 0.7
    assert (m.chart[m.mask] >= 0).all() and len(np.unique(m.chart[m.mask])) > 1
    assert well_lit(m, 0).any() and well_lit(m, 1).any() and not (well_lit(m, 0) & well_lit(m, 1)).any()


def test_push_pull_keeps_set_texels_and_fills_holes():
    rng = np.random.default_rng(1)
    img = rng.random((2, 9, 7, 3))
    valid = rng.random((2, 9, 7)) < 0.3
    out = push_pull(img, valid)
    assert np.allclose(out[valid], img[valid])
    assert np.isfinite(out).all() and (out >= img.min() - 1e-9).all() and (out <= img.max() + 1e-9).all()
    assert np.allclose(push_pull(np.full((8, 8, 3), 0.4), rng.random((8, 8)) < 0.2), 0.4)


# ------------------------------------------------------------------------------------------ scans
def test_scans_deterministic_cached_and_plausible(scans, tmp_path):
    from hands.data.cache import MEMORY

    assert make_scans(CONFIG, seed=3) is scans  # memory cache
    MEMORY.clear()
    a = make_scans(CONFIG, seed=3, cache_dir=tmp_path)
    MEMORY.clear()
    b = make_scans(CONFIG, seed=3, cache_dir=tmp_path)  # from disk
    assert len(list(tmp_path.glob("*.npz"))) == 1
    for k in ("albedo", "captures", "valid"):
        assert np.array_equal(getattr(a, k), getattr(scans, k)) and np.array_equal(getattr(b, k), getattr(a, k))
    assert not np.array_equal(make_scans(CONFIG, seed=4).albedo, scans.albedo)
    m = atlas_maps(S)
    assert scans.albedo.shape == (6, 2, S, S, 3) and scans.captures.shape == (6, 2, 2, S, S, 3)
    assert not scans.captures.flags.writeable
    # ~6.5 % of the texels a capture covers are unset; the other side's texels are unset
    seen_palm = m.mask & (m.palm_weight >= 0.35 + 1e-9)
    unset = 1.0 - scans.valid[:, :, 0][..., seen_palm].mean()
    assert 0.055 < unset < 0.075
    assert not scans.valid[:, :, 0][..., m.mask & (m.palm_weight < 0.3)].any()
    assert not scans.valid[:, :, 1][..., m.mask & (m.palm_weight > 0.7)].any()
    assert not scans.valid[..., ~m.mask].any()
    # palm lighter than the back, for every hand; tones spread over a wide range
    lum = scans.albedo.mean(-1)
    assert (lum[:, :, m.palm].mean(-1) > lum[:, :, m.mask & ~m.palm].mean(-1)).all()
    assert np.ptp(scans.tone) > 0.3
    with pytest.raises(ValueError, match="unset_fraction"):
        make_scans({**CONFIG, "unset_fraction": 0.9})


# ------------------------------------------------------------------------------------------ canonicalization
def test_remove_shading_constant_and_details():
    img = np.full((32, 32, 3), 0.3, dtype=np.float32)
    assert np.allclose(remove_shading(img, np.array([0.5, 0.4, 0.2])), [0.5, 0.4, 0.2], atol=1e-6)
    # a smooth ramp (shading) goes, a checkerboard (detail) stays (64 texels: the deepest level is 4 x 4)
    ramp = np.linspace(0.2, 0.8, 64)[None, :, None] * np.ones((64, 1, 3))
    checker = 0.05 * ((np.indices((64, 64)).sum(0) % 2) * 2 - 1)[..., None]
    out = remove_shading((ramp + checker).astype(np.float32), np.array([0.5, 0.5, 0.5]))
    inner = slice(8, -8)
    assert (out - checker)[inner, inner].std() < 0.25 * ramp.std()
    assert abs((out - checker).mean() - 0.5) < 0.02
    assert np.abs((out - out.mean()) * np.sign(checker)).mean() > 0.04


def test_shading_removal_lowers_albedo_error(scans, textures):
    m = atlas_maps(S)
    gt = scans.textures_albedo()
    err = {sr: np.abs(textures[sr] - gt)[:, m.mask].mean() for sr in (True, False)}
    assert err[True] < err[False]
    # per capture too: the shading-removed palm capture is nearer its albedo than the raw capture
    from hands.papers.html.atlas import push_pull as fill

    cap, val, alb = scans.captures[0, 1, 0], scans.valid[0, 1, 0], scans.albedo[0, 1]
    lit = val & well_lit(m, 0)
    removed = remove_shading(fill(cap, val), cap[lit].mean(0))
    assert np.abs(removed - alb)[val].mean() < np.abs(cap - alb)[val].mean()


def test_stitched_textures_complete(textures):
    m = atlas_maps(S)
    for tex in textures.values():
        assert tex.shape == (12, S, S, 3) and tex.dtype == np.float32
        assert np.isfinite(tex).all() and (tex[:, ~m.mask] == 0).all()
        assert (tex[:, m.mask].max(-1) > 0.02).all() and (tex <= 1).all()


# ------------------------------------------------------------------------------------------ PCA
def test_pca_orthonormal_exact_and_monotone(textures, tmp_path):
    tex = textures[True]
    m = atlas_maps(S)
    pca = build_pca(tex, m.mask)
    assert pca.k == 11 and pca.components.shape == (11, S * S * 3)
    assert np.allclose(pca.components @ pca.components.T, np.eye(11), atol=1e-5)
    assert (pca.components.reshape(11, S, S, 3)[:, ~m.mask] == 0).all()
    assert (np.diff(pca.stddev) <= 1e-7).all()
    alpha = pca.encode(tex[3])
    assert np.abs(pca.decode(alpha) - tex[3]).max() < 1e-4  # k = n - 1 spans every training texture
    # reconstruction error (RMS: a projection's L2 error) of a training texture decreases with k
    errs = []
    for k in range(1, 12):
        p = build_pca(tex, m.mask, k)
        errs.append(np.sqrt(((p.decode(p.encode(tex[3])) - tex[3])[m.mask] ** 2).mean()))
    assert (np.diff(errs) < 0).all() and errs[-1] < 1e-4 < errs[0]
    # weighted least squares on half the texels: still exact for a training texture with k = n - 1
    w = m.palm.astype(np.float32)
    assert np.abs(pca.decode(pca.encode(tex[3], w)) - tex[3])[m.palm].max() < 2e-3
    # torch agrees with numpy and is differentiable
    import torch

    a = torch.tensor(alpha[None], requires_grad=True)
    out = pca.decode(a)
    assert out.shape == (1, S, S, 3) and np.allclose(out.detach().numpy()[0], pca.decode(alpha), atol=1e-5)
    out.sum().backward()
    assert a.grad is not None and torch.isfinite(a.grad).all()
    assert np.allclose(pca.encode(torch.tensor(tex[3])).numpy(), alpha, atol=1e-4)
    assert np.allclose(pca.encode(torch.tensor(tex[3]), torch.tensor(w)).numpy(), pca.encode(tex[3], w), atol=1e-3)
    # save / load, and a bad file is one clear line
    back = load_pca(pca.save(tmp_path / "pca.npz"))
    assert np.array_equal(back.components, pca.components) and np.array_equal(back.mask, pca.mask)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(DataError, match="bad.npz: unreadable texture PCA file"):
        load_pca(bad)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(DataError, match="not a texture PCA file"):
        load_pca(tmp_path / "other.npz")
    with pytest.raises(ValueError, match="k: expected"):
        build_pca(tex, m.mask, k=12)
    with pytest.raises(ValueError, match="alpha"):
        pca.decode(np.zeros(3))
    assert isinstance(pca, TexturePCA)


# ------------------------------------------------------------------------------------------ Fig. 7.6
def test_texture_metrics_and_shading_removal(textures, tmp_path):
    m = atlas_maps(S)
    curves = {sr: evaluate_texture_model(textures[sr], m.mask, n_samples=50) for sr in (True, False)}
    for c in curves.values():
        assert np.array_equal(c["k"], np.arange(1, 12))
        assert (np.diff(c["compactness"]) >= -1e-12).all() and abs(c["compactness"][-1] - 1) < 1e-9
        gen = c["generalization"][:9]  # k <= n - 3 after leaving one subject (2 textures) out
        assert np.isfinite(gen).all() and np.isnan(c["generalization"][9:]).all()
        assert gen[-1] < 0.9 * gen[0] and (np.diff(gen) < 1e-4).all()  # MAD: decreasing up to ties
        assert np.isfinite(c["specificity"]).all()
    # the L2 pre-selection finds the MAD-nearest texture here (compare with the exhaustive search)
    x = textures[True][:, m.mask].reshape(12, -1).astype(np.float64)
    assert np.allclose(specificity(x, 50, 0, 5)[0], specificity(x, 50, 0, None)[0], rtol=1e-3)
    figure_7_6({"w/ sr": curves[True], "w/o sr": curves[False]}, tmp_path / "fig.png")
    figure_components(build_pca(textures[True], m.mask), tmp_path / "pcs.png")
    assert (tmp_path / "fig.png").stat().st_size > 1000 and (tmp_path / "pcs.png").stat().st_size > 1000


@pytest.mark.xfail(strict=False, reason="the thesis's claim (Fig. 7.6) does not hold on these synthetic scans")
def test_shading_removal_improves_all_metrics(textures):
    """Fig. 7.6: with shading removal, better compactness, generalization and specificity (the thesis's claim).

    Measured honestly on the synthetic scans (the generator is not tuned toward it): see the report.
    """
    m = atlas_maps(S)
    c = {sr: evaluate_texture_model(textures[sr], m.mask, n_samples=50) for sr in (True, False)}
    assert (c[True]["compactness"][:5] >= c[False]["compactness"][:5]).all()
    assert (c[True]["generalization"][:9] <= c[False]["generalization"][:9]).all()
    assert (c[True]["specificity"] <= c[False]["specificity"]).all()
