"""Tests of the textured hand layer and the photometric loss (chapter 7, section 7.3.2, Eq. 7.7)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from hands.models.hand_model import HandModel, load_hand_model
from hands.papers.html.layer import (
    DEFAULT_LIGHT,
    PointLight,
    TexturedHand,
    photometric_loss,
    uv_to_grid,
)
from hands.render import render_buffers
from hands.render.attributes import bilinear_sample, unproject_depth, vertex_normals

DT = torch.float64
# palm towards the camera, hand in the image plane (as in benchmarks/bench_render.py)
ORIENT = [-np.pi / 2, 0.0, 0.0]


@pytest.fixture(scope="module")
def model() -> HandModel:
    return load_hand_model("builtin", dtype=DT)


def scene(model: HandModel, px: int, depth: float = 0.45) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``global_orient (1, 3)``, ``transl (1, 3)`` centring the hand at ``depth`` m, ``K (1, 3, 3)``: the
    hand (~20 cm long) spans ~80 % of a ``px`` x ``px`` image."""
    orient = torch.tensor([ORIENT], dtype=DT)
    v = model(global_orient=orient).vertices[0]
    centre = (v.max(0).values + v.min(0).values) / 2
    transl = (torch.tensor([0.0, 0.0, depth], dtype=DT) - centre).unsqueeze(0).detach()
    f = 0.8 * px * depth / 0.2
    K = torch.tensor([[[f, 0.0, (px - 1) / 2], [0.0, f, (px - 1) / 2], [0.0, 0.0, 1.0]]], dtype=DT)
    return orient, transl, K


def smooth_texture(s: int) -> torch.Tensor:
    """``(1, S, S, 3)`` smoothly varying RGB in ``[0.1, 0.9]`` (structure for the photometric gradients)."""
    r, c = torch.meshgrid(torch.arange(s, dtype=DT), torch.arange(s, dtype=DT), indexing="ij")
    a = 2 * np.pi / s
    tex = torch.stack(
        [0.5 + 0.4 * torch.sin(a * r), 0.5 + 0.4 * torch.cos(a * c), 0.5 + 0.4 * torch.sin(a * (r + c))], -1
    )
    return tex.unsqueeze(0)


def test_uv_to_grid_flips_v_row_zero_is_top():
    s = 4
    tex = torch.arange(s * s * 3, dtype=DT).reshape(1, s, s, 3)
    r, c = torch.meshgrid(torch.arange(s, dtype=DT), torch.arange(s, dtype=DT), indexing="ij")
    uv = torch.stack([(c + 0.5) / s, 1.0 - (r + 0.5) / s], -1)  # texel centres; row 0 at v = 1 - 0.5 / S
    grid = uv_to_grid(uv).unsqueeze(0)
    out = F.grid_sample(tex.permute(0, 3, 1, 2), grid, mode="bilinear", align_corners=False)
    torch.testing.assert_close(out.permute(0, 2, 3, 1), tex)  # every texel centre samples its own texel
    # v = 1 is the top edge (grid y = -1), v = 0 the bottom (grid y = +1)
    assert uv_to_grid(torch.tensor([0.0, 1.0])).tolist() == [-1.0, -1.0]
    assert uv_to_grid(torch.tensor([1.0, 0.0])).tolist() == [1.0, 1.0]
    # the same convention as the project's numpy lookup (hands.render.attributes.bilinear_sample)
    rng = np.random.default_rng(0)
    tex_np = rng.random((5, 5, 3))
    uv_np = rng.random((50, 2))
    got = F.grid_sample(
        torch.from_numpy(tex_np).permute(2, 0, 1)[None],
        uv_to_grid(torch.from_numpy(uv_np))[None, None],
        mode="bilinear",
        padding_mode="border",
        align_corners=False,
    )[0, :, 0].T
    np.testing.assert_allclose(got.numpy(), bilinear_sample(tex_np, uv_np), atol=1e-12)


def test_mask_face_id_and_bary_are_the_rasterisers(model):
    px = 32
    layer = TexturedHand(model, 8)
    orient, transl, K = scene(model, px)
    out = layer(None, None, orient, transl, smooth_texture(8), K, px)
    v = model(global_orient=orient, transl=transl).vertices[0].numpy()
    buf = render_buffers([(v, model.faces.numpy())], K[0].numpy(), px, px)
    assert out.image.shape == (1, px, px, 3) and out.mask.dtype == torch.bool
    assert 0.2 * px * px < buf.mask.sum() < 0.8 * px * px  # the hand is in view, not filling it
    np.testing.assert_array_equal(out.mask[0].numpy(), buf.mask)
    np.testing.assert_array_equal(out.face_id[0].numpy(), buf.face_id)
    np.testing.assert_allclose(out.bary[0].detach().numpy(), buf.bary, atol=1e-9)  # differentiable recompute
    assert (out.image[~out.mask] == 0).all()


def test_constant_texture_renders_colour_times_shading(model):
    px, s = 32, 8
    layer = TexturedHand(model, s)
    orient, transl, K = scene(model, px)
    colour = torch.tensor([0.8, 0.5, 0.3], dtype=DT)
    tex = colour.expand(1, s, s, 3)
    out = layer(None, None, orient, transl, tex, K, px)
    # independent numpy shading: interpolated vertex normals, hit points from the depth, Lambert + ambient
    v = model(global_orient=orient, transl=transl).vertices[0].numpy()
    faces = model.faces.numpy()
    buf = render_buffers([(v, faces)], K[0].numpy(), px, px)
    m = buf.mask
    n = np.einsum("pk,pkc->pc", buf.bary[m], vertex_normals(v, faces)[faces[buf.face_id[m]]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    x = unproject_depth(buf.depth, K[0].numpy())[m]
    to_light = np.asarray(DEFAULT_LIGHT.position) - x
    to_light /= np.linalg.norm(to_light, axis=1, keepdims=True)
    shade = DEFAULT_LIGHT.ambient + DEFAULT_LIGHT.diffuse * np.maximum((n * to_light).sum(1), 0.0)
    assert shade.std() > 0.02 and shade.max() > 0.9  # the shading is not trivial
    np.testing.assert_allclose(out.image[0][torch.from_numpy(m)].numpy(), shade[:, None] * colour.numpy(), atol=1e-9)
    # ambient only: exactly colour * ambient; a light moved elsewhere changes the image
    flat = layer(None, None, orient, transl, tex, K, px, light=PointLight(ambient=0.25, diffuse=0.0))
    torch.testing.assert_close(flat.image[flat.mask], (0.25 * colour).expand(int(flat.mask.sum()), 3))
    moved = layer(None, None, orient, transl, tex, K, px, light=PointLight(position=(0.3, 0.0, 0.2)))
    assert (moved.image - out.image).abs().max() > 0.05


def test_gradcheck_image_wrt_texture(model):
    px, s = 12, 4
    layer = TexturedHand(model, s)
    orient, transl, K = scene(model, px)
    fid = layer(None, None, orient, transl, smooth_texture(s), K, px).face_id
    tex = torch.rand(1, s, s, 3, dtype=DT, generator=torch.Generator().manual_seed(0)).requires_grad_()
    assert torch.autograd.gradcheck(
        lambda t: layer(None, None, orient, transl, t, K, px, face_id=fid).image, (tex,), eps=1e-6, atol=1e-8
    )


def test_gradcheck_image_wrt_translation_pose_shape(model):
    """For fixed visibility the image is smooth in (transl, global_orient, pose, betas): gradcheck them."""
    px, s = 12, 8
    layer = TexturedHand(model, s)
    orient, transl, K = scene(model, px)
    tex = smooth_texture(s)
    fid = layer(None, None, orient, transl, tex, K, px).face_id
    pose0 = torch.zeros(1, 45, dtype=DT)

    def render(t, go, p3, b2):
        pose = torch.cat([pose0[:, :6], p3, pose0[:, 9:]], 1)  # joint 3 (index finger tip joint) articulated
        return layer(b2, pose, go, t, tex, K, px, face_id=fid).image

    inputs = (
        transl.clone().requires_grad_(),
        orient.clone().requires_grad_(),
        torch.tensor([[0.05, -0.02, 0.1]], dtype=DT, requires_grad=True),
        torch.tensor([[0.1, -0.1]], dtype=DT, requires_grad=True),
    )
    assert torch.autograd.gradcheck(render, inputs, eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True)


def test_gradients_reach_every_input_and_alpha_through_a_linear_decode(model):
    px, s, k = 24, 8, 3
    layer = TexturedHand(model, s)
    orient, transl, K = scene(model, px)
    gen = torch.Generator().manual_seed(1)
    mean = smooth_texture(s).reshape(-1)
    basis = torch.randn(k, s * s * 3, dtype=DT, generator=gen) * 0.05
    alpha = torch.zeros(1, k, dtype=DT, requires_grad=True)
    betas = torch.zeros(1, 10, dtype=DT, requires_grad=True)
    pose = torch.full((1, 45), 0.05, dtype=DT, requires_grad=True)
    orient = orient.clone().requires_grad_()
    transl = transl.clone().requires_grad_()
    texture = (mean + alpha @ basis).reshape(1, s, s, 3)  # t(alpha) = mean + alpha U (a PCA decode)
    out = layer(betas, pose, orient, transl, texture, K, px)
    target = torch.rand(out.image.shape, dtype=DT, generator=gen)
    photometric_loss(out.image, target, out.mask).backward()
    for name, t in (("alpha", alpha), ("betas", betas), ("pose", pose), ("orient", orient), ("transl", transl)):
        assert t.grad is not None and torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0, name


def test_photometric_loss_is_eq_7_7():
    image = torch.zeros(1, 2, 2, 3, dtype=DT)
    target = torch.zeros(1, 2, 2, 3, dtype=DT)
    target[0, 0, 0] = torch.tensor([3.0, 4.0, 0.0])  # distance 5 (Euclidean, not squared)
    target[0, 1, 1] = torch.tensor([1.0, 0.0, 0.0])  # distance 1
    target[0, 0, 1] = 100.0  # outside Gamma: ignored
    mask = torch.tensor([[[True, False], [True, True]]])
    assert photometric_loss(image, target, mask).item() == pytest.approx((5.0 + 0.0 + 1.0) / 3)
    empty = photometric_loss(image.requires_grad_(), target, torch.zeros_like(mask))
    assert empty.item() == 0.0 and empty.requires_grad


def test_photometric_loss_zero_at_truth_and_descent_from_perturbed_translation(model):
    px, s = 40, 16
    layer = TexturedHand(model, s)
    orient, transl_true, K = scene(model, px)
    tex = smooth_texture(s)
    # the target through the same (recording) path as the fit: a no-grad forward takes the hand model's compiled
    # path, equal to rounding only, and the loss at the truth would be ~1e-16 instead of 0
    target = layer(None, None, orient, transl_true.clone().requires_grad_(), tex, K, px).image.detach()
    t_true = transl_true.clone().requires_grad_()
    at_truth = layer(None, None, orient, t_true, tex, K, px)
    loss0 = photometric_loss(at_truth.image, target, at_truth.mask)
    loss0.backward()
    assert loss0.item() == 0.0 and torch.isfinite(t_true.grad).all()  # minimum, no NaN from the norm at 0

    transl = (transl_true + torch.tensor([[0.004, -0.003, 0.0]], dtype=DT)).requires_grad_()
    opt = torch.optim.Adam([transl], lr=5e-4)
    losses = []
    for _ in range(30):
        opt.zero_grad()
        out = layer(None, None, orient, transl, tex, K, px)
        loss = photometric_loss(out.image, target, out.mask)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    err0 = 0.005
    err = float((transl - transl_true).detach().norm())
    assert losses[-1] < 0.5 * losses[0], losses
    assert err < 0.5 * err0, err


def test_photometric_loss_descent_from_perturbed_texture(model):
    px, s = 32, 8
    layer = TexturedHand(model, s)
    orient, transl, K = scene(model, px)
    tex_true = smooth_texture(s)
    target = layer(None, None, orient, transl, tex_true, K, px)
    noise = 0.2 * torch.randn(tex_true.shape, dtype=DT, generator=torch.Generator().manual_seed(2))
    tex = (tex_true + noise).requires_grad_()
    opt = torch.optim.Adam([tex], lr=0.02)
    losses = []
    for _ in range(40):
        opt.zero_grad()
        out = layer(None, None, orient, transl, tex, K, px, face_id=target.face_id)
        loss = photometric_loss(out.image, target.image.detach(), out.mask)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.3 * losses[0], losses
    # the texels the image sees move towards the truth (the others get no gradient and stay put)
    seen = tex.grad.abs().sum(-1) > 0
    err0 = noise[seen].abs().mean()
    assert (tex - tex_true).detach()[seen].abs().mean() < 0.5 * err0


def test_bad_shapes_raise_one_line_value_errors(model):
    px, s = 16, 4
    layer = TexturedHand(model, s)
    orient, transl, K = scene(model, px)
    tex = smooth_texture(s)
    bad = [
        dict(texture=torch.zeros(1, s + 1, s, 3, dtype=DT)),
        dict(texture=torch.zeros(1, s, s, 4, dtype=DT)),
        dict(K=torch.zeros(1, 3, 4, dtype=DT)),
        dict(image_px=0),
        dict(image_px=(16, 16, 3)),
        dict(face_id=torch.zeros(1, 8, 8, dtype=torch.long)),
        dict(texture=tex.expand(3, -1, -1, -1), transl=transl.expand(2, -1)),
    ]
    for kw in bad:
        args = dict(betas=None, pose=None, global_orient=orient, transl=transl, texture=tex, K=K, image_px=px)
        args.update(kw)
        if "transl" in kw:
            args["global_orient"] = orient.expand(2, -1)
        with pytest.raises(ValueError) as info:
            layer(**args)
        assert "\n" not in str(info.value), str(info.value)
    image = torch.zeros(1, 4, 4, 3)
    for args in (
        (image[..., :2], image[..., :2], torch.ones(1, 4, 4, dtype=torch.bool)),
        (image, torch.zeros(1, 4, 5, 3), torch.ones(1, 4, 4, dtype=torch.bool)),
        (image, image, torch.ones(4, 4, dtype=torch.bool)),
    ):
        with pytest.raises(ValueError) as info:
            photometric_loss(*args)
        assert "\n" not in str(info.value)
    no_uv = HandModel(dataclasses.replace(model.data, uv_coords=None, uv_faces=None), dtype=DT)
    with pytest.raises(ValueError, match="no UV atlas"):
        TexturedHand(no_uv, s)
    with pytest.raises(ValueError, match="texture_px"):
        TexturedHand(model, 0)


def test_float32_layer_matches_float64(model):
    px, s = 24, 8
    orient, transl, K = scene(model, px)
    tex = smooth_texture(s)
    ref = TexturedHand(model, s)(None, None, orient, transl, tex, K, px)
    layer32 = TexturedHand(load_hand_model("builtin", dtype=torch.float32), s)
    out = layer32(None, None, orient.float(), transl.float(), tex.float(), K.float(), px)
    assert out.image.dtype == torch.float32
    np.testing.assert_array_equal(out.face_id.numpy(), ref.face_id.numpy())
    np.testing.assert_allclose(out.image.numpy(), ref.image.numpy(), atol=1e-4)
