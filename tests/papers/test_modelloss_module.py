"""Tests of the chapter-4 network, decoder and Lightning module on small rendered depth frames."""

from __future__ import annotations

import lightning as L
import numpy as np
import pytest
import torch

from hands.data.depth import crop_transform, normalize_depth
from hands.data.quadtree import quadtree_gaussians_batch
from hands.models import load_hand_model
from hands.models.rotations import axis_angle_to_matrix
from hands.models.skeleton import Skeleton
from hands.models.sog import sog_from_hand_model
from hands.papers.modelloss import losses
from hands.papers.modelloss.module import ModelLossModule
from hands.papers.modelloss.network import ModelLossNet, decode_hand, default_rotation
from hands.render import render_buffers

NYU_K = np.array([[588.03, 0.0, 320.0], [0.0, 587.07, 240.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    # small convolutions: one thread avoids oversubscription slow-downs on a busy 2-core machine
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def hand():
    model = load_hand_model("builtin")
    skeleton = Skeleton.from_hand_model(model, n_samples=2000)
    return model, skeleton, sog_from_hand_model(model, skeleton)


def render_batch(hand, rotation, wrist, articulation, n_max=128):
    """Batch of the modelloss contract rendered from the builtin mesh (betas = 0) in a 300 mm crop."""
    model, skeleton, _ = hand
    b = rotation.shape[0]
    from hands.models.rotations import matrix_to_euler

    theta = torch.cat([matrix_to_euler(rotation), wrist, articulation], 1)
    mp = skeleton.to_mano_pose(theta)
    with torch.no_grad():
        verts = model(pose=mp.pose, global_orient=mp.global_orient, transl=mp.transl).vertices
        kp = skeleton(theta).keypoints
    depth_n, depth_mm, ks, centres = [], [], [], []
    for i in range(b):
        centre = kp[i].mean(0).double().numpy()
        tr = crop_transform(NYU_K, centre)
        buf = render_buffers([(verts[i].double().numpy(), model.faces.numpy())], tr.K_crop, 128, 128)
        d = buf.depth * 1000.0
        depth_mm.append(d)
        depth_n.append(normalize_depth(d, tr.centre_mm))
        ks.append(tr.K_crop)
        centres.append(centre)
    depth_mm = np.stack(depth_mm)
    g = quadtree_gaussians_batch(depth_mm, n_max).to_torch()
    lab3 = torch.zeros(b, 21, dtype=torch.bool)
    lab3[:, [0, 4, 8, 12, 16, 20]] = True
    return {
        "depth": torch.as_tensor(np.stack(depth_n))[:, None].float(),
        "depth_mm": torch.as_tensor(depth_mm).float(),
        "K": torch.as_tensor(np.stack(ks)).float(),
        "centre": torch.as_tensor(np.stack(centres)).float(),
        "keypoints": kp.float(),
        "label3d": lab3,
        "label2d": torch.zeros(b, 21, dtype=torch.bool),
        "rays": torch.zeros(b, 21, 3),
        "source": torch.zeros(b, dtype=torch.long),
        "img_mu": torch.as_tensor(g.centres),  # integer pixel centres, as the ray caster
        "img_sigma": g.sigmas,
        "img_depth": g.depths,
        "img_mask": g.mask,
    }


@pytest.fixture(scope="module")
def batch(hand):
    _, skeleton, _ = hand
    gen = torch.Generator().manual_seed(0)
    b = 2
    r0 = default_rotation(skeleton)
    tilt = axis_angle_to_matrix(torch.tensor([[0.0, 0.0, 0.3], [0.2, -0.3, 0.0]]))
    art = skeleton.sample_articulation(b, gen)[:, 6:] * 0.5
    wrist = torch.tensor([[0.02, 0.07, 0.55], [-0.03, 0.09, 0.6]])
    out = render_batch(hand, tilt @ r0, wrist, art)
    out.update(true_rotation=tilt @ r0, true_wrist=wrist, true_art=art)  # extra keys are ignored by the module
    return out


def small_config(method="proposed", **loss):
    return {"model": {"method": method, "width": 8}, "loss": loss, "train": {"lr": 1e-3}}


# ---------------------------------------------------------------------------------------------- network
def test_network_shapes_and_initial_hand(hand):
    _, skeleton, sog = hand
    depth = torch.rand(3, 1, 128, 128) * 2 - 1
    centre = torch.tensor([[0.0, 0.0, 0.5], [0.1, -0.05, 0.7], [0.0, 0.0, 0.4]])
    net = ModelLossNet(skeleton, "proposed", width=8).eval()
    out = net(depth, centre)
    assert out["rotation"].shape == (3, 3, 3) and out["wrist"].shape == (3, 3)
    assert out["articulation"].shape == (3, 20) and out["alpha"].shape == (3, 20)
    dec = decode_hand(skeleton, sog, out["rotation"], out["wrist"], out["articulation"], out["alpha"])
    kp = dec["keypoints"]
    assert kp.shape == (3, 21, 3) and dec["mu"].shape == (3, sog.n_gaussians, 3)
    # initial prediction: the rest hand centred on the crop centre, fingers up (-y), palm facing the camera
    assert torch.allclose(kp.mean(1), centre, atol=2e-3)
    up = torch.nn.functional.normalize(kp[:, 9] - kp[:, 0], dim=-1)
    assert (up[:, 1] < -0.99).all()
    palm = torch.linalg.cross(kp[:, 5] - kp[:, 0], kp[:, 17] - kp[:, 0], dim=-1)  # palmar normal of a right hand
    assert (torch.nn.functional.normalize(palm, dim=-1)[:, 2] < -0.95).all()
    assert (kp[:, 4, 0] > kp[:, 20, 0]).all()  # thumb tip right of the pinky tip in the image
    direct = ModelLossNet(skeleton, "direct", width=8).eval()(depth, centre)["keypoints"]
    assert direct.shape == (3, 21, 3)
    assert torch.allclose(direct, kp, atol=2e-3)
    euler = ModelLossNet(skeleton, "proposed", width=8, rotation="euler").eval()(depth, centre)["rotation"]
    r0 = default_rotation(skeleton).expand(3, 3, 3)
    assert torch.allclose(euler, r0, atol=1e-2) and torch.allclose(out["rotation"], r0, atol=1e-2)  # initial: R0
    with pytest.raises(ValueError, match="method"):
        ModelLossNet(skeleton, "nope")
    with pytest.raises(ValueError, match="depth"):
        net(depth[:, 0], centre)


def test_encoder_input_px_resamples_the_crop(hand):
    """``model.input_px`` < 128: the encoder sees the 2x2-area-averaged crop (same weights, same outputs)."""
    _, skeleton, _ = hand
    depth = torch.rand(2, 1, 128, 128) * 2 - 1
    centre = torch.tensor([[0.0, 0.0, 0.5], [0.1, -0.05, 0.7]])
    torch.manual_seed(0)
    small = ModelLossNet(skeleton, "proposed", width=8, input_px=64).eval()
    seen = []
    small.encoder.register_forward_hook(lambda m, args, out: seen.append(args[0].shape))
    out = small(depth, centre)
    assert seen == [torch.Size([2, 1, 64, 64])]
    pooled = torch.nn.functional.avg_pool2d(depth, 2)
    again = small(pooled, centre)  # already 64 x 64: not resampled again
    for key in out:
        assert torch.allclose(out[key], again[key], atol=1e-6), key
    with pytest.raises(ValueError, match="input_px"):
        ModelLossNet(skeleton, "proposed", width=8, input_px=8)


def test_decoder_matches_skeleton(hand):
    _, skeleton, sog = hand
    gen = torch.Generator().manual_seed(3)
    theta = skeleton.sample_articulation(4, gen)
    theta[:, :3] = torch.tensor([0.3, -0.5, 1.0])
    theta[:, 3:6] = torch.tensor([0.01, 0.02, 0.5])
    alpha = torch.randn(4, 20, generator=gen)
    from hands.models.rotations import euler_to_matrix

    b = skeleton.bone_pca.lengths(alpha)
    dec = decode_hand(skeleton, sog, euler_to_matrix(theta[:, :3], "XYZ"), theta[:, 3:6], theta[:, 6:], alpha)
    assert torch.allclose(dec["keypoints"], skeleton(theta, b).keypoints, atol=1e-6)
    mu, sigma = sog.pose_sog(theta, b)
    assert torch.allclose(dec["mu"], mu, atol=1e-6) and torch.allclose(dec["sigma"], sigma)
    assert torch.allclose(dec["theta"], theta, atol=1e-5)


def test_e_lim_and_true_pose_is_better(hand, batch):
    _, skeleton, sog = hand
    art = torch.zeros(2, 20)
    assert torch.equal(losses.e_lim(art, skeleton), torch.zeros(2))
    art[0, 0] = skeleton.lower[6] - 0.1  # thumb CMC flexion 0.1 rad below its lower limit
    assert losses.e_lim(art, skeleton)[0].item() == pytest.approx(0.01, rel=1e-4)
    # E_dissim of the rendered pose beats the same hand shifted by 3 cm (sideways or in depth)
    rot, wrist, art = batch["true_rotation"], batch["true_wrist"], batch["true_art"]
    alpha = skeleton.bone_pca.coefficients(skeleton.rest_lengths.expand(2, 20))

    def dissim(shift):
        dec = decode_hand(skeleton, sog, rot, wrist + torch.tensor(shift), art, alpha)
        args = (batch["K"], batch["img_mu"], batch["img_sigma"], batch["img_depth"], batch["img_mask"])
        return losses.e_dissim(dec["mu"], dec["sigma"], *args)

    true = dissim([0.0, 0.0, 0.0])
    assert (true < -0.3).all()  # capped S_sim: sum_i S_ii / sum_ik S_ik ~ 0.35-0.4 for a fully explained frame
    assert (true < dissim([0.03, 0.0, 0.0])).all() and (true < dissim([0.0, 0.0, 0.03])).all()
    dec = decode_hand(skeleton, sog, rot, wrist, art, alpha)
    assert torch.allclose(dec["keypoints"], batch["keypoints"], atol=1e-4)


def test_training_reduces_loss_each_method(hand, batch):
    _, skeleton, sog = hand
    for method, rotation in (("proposed", "6d"), ("proposed", "euler"), ("kinematic", "6d"), ("direct", "6d")):
        L.seed_everything(0, verbose=False)
        cfg = small_config(method)
        cfg["model"]["rotation"] = rotation
        mod = ModelLossModule(cfg, skeleton, sog)
        opt = mod.configure_optimizers()["optimizer"]
        values = []
        for _ in range(12):
            loss = mod.total_loss(mod.loss_terms(batch))
            opt.zero_grad()
            loss.backward()
            opt.step()
            values.append(loss.item())
        assert values[-1] < values[0], (method, values)


def test_cosine_schedule_warms_up_and_ends_at_zero(hand, batch):
    """``train.schedule``: the real Trainer steps the rate per optimiser step (warm-up, half cosine to 0)."""
    from hands.papers.modelloss.module import lr_factor

    _, skeleton, sog = hand
    loader = torch.utils.data.DataLoader([batch] * 2, batch_size=None)
    rates = {}
    for schedule in ("cosine", "constant"):
        L.seed_everything(0, verbose=False)
        cfg = small_config("proposed")
        cfg["train"].update(steps=6, warmup_steps=2, lr=1e-3, schedule=schedule)
        mod = ModelLossModule(cfg, skeleton, sog)
        seen: list[float] = []

        class Rate(L.Callback):
            def __init__(self, out: list[float]) -> None:
                self.out = out

            def on_train_batch_start(self, trainer, pl_module, b, i):
                self.out.append(trainer.optimizers[0].param_groups[0]["lr"])

        trainer = L.Trainer(
            max_steps=6, accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False,
            enable_model_summary=False, callbacks=[Rate(seen)],
        )  # fmt: skip
        trainer.fit(mod, loader)
        rates[schedule] = seen
    expected = [1e-3 * lr_factor(s, 6, 2) for s in range(6)]
    assert rates["cosine"] == pytest.approx(expected)
    assert rates["cosine"][0] == pytest.approx(5e-4) and rates["cosine"][2] == pytest.approx(1e-3)
    assert rates["cosine"][-1] < 1.5e-4 and lr_factor(6, 6, 2) == 0.0
    assert rates["constant"] == pytest.approx([1e-3] * 6)
    with pytest.raises(ValueError, match="schedule"):
        cfg["train"]["schedule"] = "step"
        ModelLossModule(cfg, skeleton, sog)


def test_trainer_logs_terms_and_switch_off(hand, batch):
    _, skeleton, sog = hand
    loader = torch.utils.data.DataLoader([batch] * 2, batch_size=None)

    def fit(cfg):
        L.seed_everything(0, verbose=False)
        mod = ModelLossModule(cfg, skeleton, sog)
        trainer = L.Trainer(
            max_steps=2, accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False,
            enable_model_summary=False, deterministic=True,
        )  # fmt: skip
        trainer.fit(mod, loader)
        return set(trainer.callback_metrics)

    full = fit(small_config("proposed"))
    assert {f"train/{t}" for t in ("e_dissim", "e_collision", "e_bone", "e_lim", "e_joint", "loss")} <= full
    no_coll = fit(small_config("proposed", collision=0.0))
    assert "train/e_collision" not in no_coll and "train/e_dissim" in no_coll
    kin = fit(small_config("kinematic", bone=0.0, lim=0.0, collision=0.0))
    assert {k for k in kin if k.startswith("train/e_")} == {"train/e_joint"}


def test_non_finite_loss_raises(hand, batch):
    _, skeleton, sog = hand
    mod = ModelLossModule(small_config("proposed"), skeleton, sog)
    bad = dict(batch)
    bad["depth"] = torch.full_like(batch["depth"], float("nan"))
    with pytest.raises(FloatingPointError, match="non-finite"):
        mod.training_step(bad, 0)


def test_deterministic_weights(hand, batch):
    _, skeleton, sog = hand

    def run():
        L.seed_everything(7, verbose=False)
        mod = ModelLossModule(small_config("proposed"), skeleton, sog)
        opt = mod.configure_optimizers()["optimizer"]
        for _ in range(3):
            loss = mod.total_loss(mod.loss_terms(batch))
            opt.zero_grad()
            loss.backward()
            opt.step()
        return [p.detach().clone() for p in mod.parameters()]

    a, b = run(), run()
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


def test_predict_and_config_errors(hand, batch):
    _, skeleton, sog = hand
    mod = ModelLossModule(small_config("proposed"), skeleton, sog)
    mod.train()
    p = mod.predict(batch)
    assert p["keypoints"].shape == (2, 21, 3) and p["bone_lengths"].shape == (2, 20)
    assert mod.training  # mode restored
    assert not p["keypoints"].requires_grad
    d = ModelLossModule(small_config("direct"), skeleton, sog).predict(batch)
    assert d["bone_lengths"] is None
    with pytest.raises(ValueError, match="method"):
        ModelLossModule({"model": {"method": "ground_truth"}}, skeleton, sog)
    with pytest.raises(ValueError, match="positive weight"):
        ModelLossModule(small_config("direct", joint=0.0), skeleton, sog)
    with pytest.raises(ValueError, match="supervision"):
        ModelLossModule({"model": {"supervision": "lab5"}}, skeleton, sog)


def test_precomputed_self_similarity_is_used(hand, batch):
    _, skeleton, sog = hand
    mod = ModelLossModule(small_config("proposed"), skeleton, sog).eval()
    with torch.no_grad():
        ref = mod.loss_terms(batch)["dissim"]
        ss = losses.image_self_similarity(batch["img_mu"], batch["img_sigma"], batch["img_mask"])
        same = mod.loss_terms({**batch, "img_self_sim": ss})["dissim"]
        half = mod.loss_terms({**batch, "img_self_sim": 2 * ss})["dissim"]
    assert torch.allclose(same, ref) and torch.allclose(half, 0.5 * ref)
    assert ref.item() < 0


def test_direct_fit_of_the_energy_moves_to_the_true_pose(hand, batch):
    """Eq. 4.3 as a model-fitting objective (no network): from a flat hand 2 cm / ~10 deg off, Adam on
    (rotation, wrist, articulation, alpha) approaches the rendered pose on all 21 keypoints."""
    _, skeleton, sog = hand
    from hands.models.rotations import euler_to_matrix

    mod = ModelLossModule(small_config("proposed"), skeleton, sog)
    gen = torch.Generator().manual_seed(1)
    e = (torch.randn(2, 3, generator=gen) * 0.15).requires_grad_()
    wrist = (batch["true_wrist"] + torch.tensor([0.02, -0.02, 0.02])).requires_grad_()
    art = torch.zeros(2, 20, requires_grad=True)
    alpha = torch.zeros(2, 20, requires_grad=True)
    opt = torch.optim.Adam([e, wrist, art, alpha], lr=0.02)

    def error_mm():
        with torch.no_grad():
            dec = decode_hand(skeleton, sog, euler_to_matrix(e, "XYZ") @ batch["true_rotation"], wrist, art, alpha)
        return ((dec["keypoints"] - batch["keypoints"]).norm(dim=-1).mean() * 1000).item()

    start = error_mm()
    for _ in range(150):
        rot = euler_to_matrix(e, "XYZ") @ batch["true_rotation"]
        dec = decode_hand(skeleton, sog, rot, wrist, art, alpha)
        out = {**dec, "alpha": alpha, "articulation": art}
        loss = mod.total_loss(mod.loss_terms(batch, out))
        opt.zero_grad()
        loss.backward()
        opt.step()
    end = error_mm()
    assert start > 35.0 and end < 12.0, (start, end)
