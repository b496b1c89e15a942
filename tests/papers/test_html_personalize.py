"""Tests of chapter 7's personalization from one image (thesis 7.3.1, Eqs. 7.3-7.6, Fig. 7.9).

Small real data made here: the built-in hand seen palm-first in a 64 px image, S = 32 textures, the atlas of
:mod:`hands.papers.html.atlas` and a texture PCA built from 8 synthetic subjects (:mod:`.scans`, :mod:`.canonical`).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hands.errors import HandsError
from hands.papers.html import personalize as P
from hands.render import first_hit, render_buffers

ALPHA = np.array([2.0, -1.0, 0.8, 0.5, -0.4, 0.3, 0, 0, 0, 0, 0, 0, 0, 0, 0])

S = 32
PX = 64
K = np.array([[80.0, 0.0, 31.5], [0.0, 80.0, 31.5], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def hand():
    from hands.models.hand_model import load_hand_model

    return load_hand_model("builtin", side="right", dtype=torch.float64)


@pytest.fixture(scope="module")
def atlas():
    from hands.papers.html.atlas import texel_faces

    return texel_faces(S)


@pytest.fixture(scope="module")
def pca():
    """The texture model of chapter 7 at a tiny size: 8 synthetic subjects, 16 canonical textures, k = 15."""
    from hands.papers.html.atlas import atlas_mask
    from hands.papers.html.canonical import canonicalize
    from hands.papers.html.pca import build_pca
    from hands.papers.html.scans import make_scans

    cfg = {"n_subjects": 8, "texture_px": S}
    return build_pca(canonicalize(make_scans(cfg, seed=0), cfg), atlas_mask(S))


@pytest.fixture(scope="module")
def params(hand):
    """Palm toward the camera (palm normal -y -> -z), centred, 0.3 m away."""
    p = {
        "betas": np.zeros(10),
        "pose": np.zeros(45),
        "global_orient": np.array([np.pi / 2, 0, 0]),
        "transl": np.zeros(3),
    }
    v = P._posed_vertices(hand, p)
    centre = (v.max(0) + v.min(0)) / 2
    p["transl"] = np.array([-centre[0], -centre[1], 0.3 - centre[2]])
    p["pose"] = 0.15 * np.random.default_rng(0).standard_normal(45) * 0.5
    return p


def _mask(v, hand):
    return render_buffers([(v, P._faces(hand))], K, PX, PX).mask


def test_correspondences_respect_eta_and_delta(hand, params):
    faces = P._faces(hand)
    target = _mask(P._posed_vertices(hand, params), hand)
    moved = dict(params, transl=params["transl"] + [0.006, -0.004, 0.0])  # ~1.6 px right, ~1 px up
    v = P._posed_vertices(hand, moved)
    cfg = P.PersonalizeConfig()
    c = P.silhouette_correspondences(v, faces, K, target, cfg)
    assert len(c["boundary"]) > 30 and c["valid"].sum() > 15
    assert c["delta"] == pytest.approx(0.04 * PX)
    pix, pn = P.boundary_normals(target)
    # brute force Eqs. 7.3-7.4: nearest compatible silhouette pixel, kept when closer than delta
    for i in range(len(c["boundary"])):
        ok = pn @ c["vnormal"][i] > cfg.eta
        d = np.linalg.norm(pix - c["uv"][i], axis=1)
        best = d[ok].min() if ok.any() else np.inf
        assert c["valid"][i] == (best < c["delta"])
        if c["valid"][i]:
            j = np.flatnonzero((pix == c["target"][i]).all(1))[0]
            assert pn[j] @ c["vnormal"][i] > cfg.eta
            assert np.linalg.norm(c["target"][i] - c["uv"][i]) == pytest.approx(best)
    # the thresholds bite: a stricter eta or a smaller delta keeps fewer matches
    strict = P.silhouette_correspondences(v, faces, K, target, P.PersonalizeConfig(eta=0.99))
    near = P.silhouette_correspondences(v, faces, K, target, P.PersonalizeConfig(delta_frac=0.01))
    assert strict["valid"].sum() < c["valid"].sum() and near["valid"].sum() < c["valid"].sum()


def test_icp_moves_the_silhouette_toward_the_target(hand, params):
    faces = P._faces(hand)
    target = _mask(P._posed_vertices(hand, params), hand)
    moved = dict(params, transl=params["transl"] + [0.006, -0.004, 0.0])
    v0 = P._posed_vertices(hand, moved)
    before = P.boundary_distance_px(_mask(v0, hand), target)
    v1, hist = P.silhouette_icp(v0, faces, K, target, {"icp_iterations": 20})
    after = P.boundary_distance_px(_mask(v1, hand), target)
    assert before > 0.8  # ~1.6 px shift
    assert after < 0.6 * before, (before, after)
    assert len(hist) == 20 and hist[-1]["data_px2"] < hist[0]["data_px2"]


def test_partial_texture_uses_only_fully_visible_triangles(hand, params, atlas, pca):
    faces = P._faces(hand)
    v = P._posed_vertices(hand, params)
    truth = pca.mean + (ALPHA @ pca.components).reshape(S, S, 3)
    image, _ = P.render_textured(truth, v, hand, K, PX, atlas_mask=pca.mask)
    tex, valid, fully = P.extract_partial_texture(image, K, v, faces, atlas)
    face = atlas[0]
    assert valid.any() and np.all(fully[face[valid]])
    assert not valid[face < 0].any() and np.all(tex[~valid] == 0)
    # independent visibility by ray casting: a vertex whose ray first hits a surface > 1 cm in front is occluded
    d = v / np.linalg.norm(v, axis=1, keepdims=True)
    hit = first_hit(v, faces, np.zeros_like(v), d)
    tri = v[faces[hit]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    t = np.einsum("vi,vi->v", n, tri[:, 0]) / np.einsum("vi,vi->v", n, d)
    occluded = t < np.linalg.norm(v, axis=1) - 0.01
    assert occluded.sum() > 100  # the back of the hand
    assert not occluded[faces[face[valid]]].any()
    frac = valid.sum() / (face >= 0).sum()
    assert 0.15 < frac < 0.7, frac  # "usually at most half the texels"
    # the colours are the image's: with a smooth texture the seen texels match the truth (v-flip consistent);
    # texels on a chart's edge may sample silhouette pixels blended with the background, so judge the interior
    from scipy import ndimage

    inner = valid & ndimage.binary_erosion(pca.mask)
    assert inner.sum() > 30 and np.abs(tex - truth)[inner].mean() < 0.01


def test_tikhonov_alpha_exact_and_shrinks(pca):
    alpha = ALPHA.copy()
    tex = pca.mean + (alpha @ pca.components).reshape(S, S, 3)
    np.testing.assert_allclose(P.fit_alpha(pca, tex, pca.mask, 0.0), alpha, atol=1e-4)
    np.testing.assert_allclose(P.fit_alpha(pca, tex, pca.mask, 1e-9), alpha, atol=1e-4)
    norms = []
    for lam in (0.1, 1.0, 10.0, 1e3):
        a = P.fit_alpha(pca, tex, pca.mask, lam)
        np.testing.assert_allclose(a, alpha / (1.0 + lam), atol=1e-4)  # orthonormal Phi, complete texture
        norms.append(np.linalg.norm(a))
    assert np.all(np.diff(norms) < 0) and norms[-1] < 1e-2 * np.linalg.norm(alpha)
    with pytest.raises(HandsError):
        P.fit_alpha(pca, tex, np.zeros((S, S), bool), 0.0)


def test_model_fit_beats_direct_projection(hand, params, atlas, pca, tmp_path):
    """Thesis 7.4.2 / Fig. 7.9: from a partial, noisy texture the model gives a complete texture closer to the truth
    than direct projection, on the texels direct projection cannot see (filled with the PCA mean, its best guess)
    and on average over the atlas; with occluders on the image, on average (module doc of ``robustness``)."""
    noisy = P.robustness(pca, hand, K, PX, params, noise_levels=[0.0, 0.05, 0.15], detail=0.02, seed=1, atlas=atlas)
    for row in noisy.rows:
        assert 0.1 < row["seen_fraction"] < 0.8
        assert row["mad_fit_unseen"] < row["mad_direct_unseen"], row
        assert row["mad_fit"] < row["mad_direct"], row
    # a misaligned start (a regressor's mesh): ICP refines the fit's mesh, direct projection keeps the start
    start = dict(params, transl=params["transl"] + [0.006, -0.004, 0.0])
    occluded = P.robustness(
        pca, hand, K, PX, params, [0.05, 0.15], corruption=0.15, seed=2, init_params=start, atlas=atlas
    )
    fit = np.mean([r["mad_fit"] for r in occluded.rows])
    assert fit < np.mean([r["mad_direct"] for r in occluded.rows])
    out = P.plot_robustness(noisy, tmp_path / "fig-7.9.png")
    assert out.stat().st_size > 1000


def test_personalize_and_keypoint_fit(hand, params, atlas, pca):
    v = P._posed_vertices(hand, params)
    truth = pca.mean + (-ALPHA @ pca.components).reshape(S, S, 3)
    image, mask = P.render_textured(truth, v, hand, K, PX, atlas_mask=pca.mask)
    img8 = (image * 255 + 0.5).astype(np.uint8)
    with torch.no_grad():
        kp3 = hand(**{k: torch.as_tensor(params[k])[None] for k in P.PARAM_KEYS}).keypoints[0].numpy()
    kp2 = P._project(kp3, K)
    start = dict(params, transl=params["transl"] + [0.01, 0.0, 0.02], keypoints_2d=kp2)
    cfg = {"fit_iterations": 15, "icp_iterations": 5}
    out, alpha, tex, partial, pmask = P.personalize(img8, mask, K, pca, hand, start, cfg, atlas)
    fitted = hand(**{k: torch.as_tensor(out[k])[None] for k in P.PARAM_KEYS}).keypoints[0].detach().numpy()
    assert np.abs(P._project(fitted, K) - kp2).max() < 0.5
    assert out["vertices"].shape == (hand.n_vertices, 3) and alpha.shape == (pca.k,)
    assert tex.shape == (S, S, 3) and tex.dtype == np.float32 and pmask.any()
    err, prior = np.abs(tex - truth)[pca.mask].mean(), np.abs(pca.mean - truth)[pca.mask].mean()
    assert err < 0.5 * prior, (err, prior)  # the fit found the subject's texture, not just the mean
    with pytest.raises(HandsError, match="mask"):
        P.personalize(img8, mask[:10], K, pca, hand, params, None, atlas)
    with pytest.raises(HandsError, match="unknown config"):
        P.personalize(img8, mask, K, pca, hand, params, {"etaa": 1}, atlas)


def test_left_hand_uses_the_right_atlas_mirrored(hand, atlas):
    from hands.models.hand_model import load_hand_model

    left = load_hand_model("builtin", side="left", dtype=torch.float64)
    zero = {"betas": np.zeros(10), "pose": np.zeros(45), "global_orient": np.zeros(3), "transl": np.zeros(3)}
    right_pts = P.texel_points(P._posed_vertices(hand, zero), P._faces(hand), P._atlas(hand, S, atlas))
    left_pts = P.texel_points(P._posed_vertices(left, zero), P._faces(left), P._atlas(left, S, atlas))
    np.testing.assert_allclose(left_pts, right_pts * [-1.0, 1.0, 1.0], atol=1e-9)
