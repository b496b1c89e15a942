"""Chapter-5 network: U-Net shapes, heatmaps, NetOutput, batches / flip augmentation, losses, training, checkpoints.

The frames are small real renders (a 4-frame motion, 32 x 32 px), painted with a constant skin colour over noise.
"""

from __future__ import annotations

import lightning as L
import numpy as np
import pytest
import torch

from hands.data.motion import MotionConfig, default_camera, generate_motion
from hands.errors import HandsError
from hands.models.camera import project
from hands.models.keypoints import palm_length
from hands.models.two_hands import TwoHandModel
from hands.papers.rgb2hands.batches import TrainBatches, flip_sample, sample_frame
from hands.papers.rgb2hands.frames import FIT_KP, TwoHandFrames
from hands.papers.rgb2hands.module import (
    NetOutput,
    Predictor,
    RGB2HandsModule,
    frame_heatmaps,
    load_predictor,
    loss_terms,
    resolve_config,
    train_network,
)
from hands.papers.rgb2hands.network import SEG_PRIOR, RGB2HandsNet, UNet, render_heatmaps
from hands.render.two_hands import dense_features, render_two_hands

PX = 32


def make_frames(seed: int = 0, n: int = 4, px: int = PX, sequence: int = 0) -> TwoHandFrames:
    """``n`` rendered frames of one motion at ``px x px``: rgb = skin colour on the hands over uniform noise."""
    motion = generate_motion(seed, MotionConfig(n_frames=n))
    cam = default_camera().resized(px, px)
    model = TwoHandModel(dtype=torch.float64)
    faces = (model.left.faces.numpy(), model.right.faces.numpy())
    feats = dense_features(model.right)
    rng = np.random.default_rng(seed)
    kp3 = motion.keypoints.astype(np.float64)
    kp2 = project(kp3, cam.K)
    palm = palm_length(kp3)
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("rgb", "seg", "dense", "intra", "inter", "depth", "sigma")}
    for t in range(n):
        maps = render_two_hands(motion.vertices[t], faces, cam.K, px, px, feats, kp3[t, :, 0])
        hand = maps.seg.astype(np.int64) - 1
        fg = hand >= 0
        p = np.where(fg, palm[t][np.clip(hand, 0, 1)], 1.0)
        rgb = rng.integers(0, 256, (px, px, 3)).astype(np.uint8)
        rgb[maps.seg == 1] = (200, 150, 120)
        rgb[maps.seg == 2] = (190, 140, 110)
        out["rgb"].append(rgb)
        out["seg"].append(maps.seg)
        out["dense"].append(maps.dense.astype(np.float32))
        out["intra"].append((maps.rel_depth_m / p).astype(np.float32))
        out["inter"].append((maps.inter_m / p).astype(np.float32))
        out["depth"].append(maps.depth.astype(np.float32))
        proj_v = project(motion.vertices[t], cam.K)
        edge = (proj_v.max(axis=1) - proj_v.min(axis=1)).max(axis=-1)
        out["sigma"].append((0.07 * edge).astype(np.float32))
    k_betas = motion.betas.shape[-1]
    return TwoHandFrames(
        rgb=np.stack(out["rgb"]),
        seg=np.stack(out["seg"]).astype(np.uint8),
        dense=np.stack(out["dense"]),
        intra=np.stack(out["intra"]),
        inter=np.stack(out["inter"]),
        label_mask=np.ones((n, px, px), dtype=bool),
        depth=np.stack(out["depth"]),
        K=np.repeat(cam.K[None].astype(np.float64), n, axis=0),
        keypoints3d=kp3,
        keypoints2d=kp2,
        occluded=np.zeros((n, 2, 21), dtype=bool),
        heat_sigma=np.stack(out["sigma"]),
        betas=np.broadcast_to(motion.betas, (n, 2, k_betas)).astype(np.float64),
        pose=motion.pose.astype(np.float64),
        global_orient=motion.global_orient.astype(np.float64),
        transl=motion.transl.astype(np.float64),
        palm=palm.astype(np.float64),
        sequence=np.full(n, sequence, dtype=np.int64),
        frame=np.arange(n, dtype=np.int64),
        annotated=np.arange(n) % 5 == 0,
    )


@pytest.fixture(scope="module")
def frames() -> TwoHandFrames:
    return make_frames()


# ---------------------------------------------------------------------------------------------- network
def test_unet_bottleneck_is_h_over_16_and_uses_instance_norm():
    net = UNet(3, 5, width=4)
    y, bottleneck = net(torch.rand(2, 3, 32, 48), return_bottleneck=True)
    assert y.shape == (2, 5, 32, 48)
    assert bottleneck.shape == (2, 4 * 16, 2, 3)
    norms = [m for m in net.modules() if isinstance(m, torch.nn.InstanceNorm2d)]
    convs = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    assert len(norms) == len(convs) - 1  # every conv layer but the 1x1 output head
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())
    with pytest.raises(ValueError, match="multiples of 16"):
        net(torch.rand(1, 3, 40, 32))


def test_network_output_shapes_at_32px_and_end_to_end_gradient():
    net = RGB2HandsNet(width=4)
    out = net(torch.rand(2, 3, PX, PX))
    assert out["seg_logits"].shape == (2, 3, PX, PX)
    assert torch.allclose(out["seg_prob"].sum(1), torch.ones(2, PX, PX), atol=1e-5)
    assert out["dense"].shape == (2, 3, PX, PX)
    assert out["heat"].shape == (2, 12, PX, PX)
    assert out["intra"].shape == out["inter"].shape == (2, PX, PX)
    # a fresh network predicts the head biases for every pixel: the class prior, dense 0.5, zero heat / depths
    prior = torch.tensor(SEG_PRIOR)[None, :, None, None].expand(2, 3, PX, PX)
    assert torch.allclose(out["seg_prob"].detach(), prior, atol=1e-6)
    assert torch.all(out["dense"].detach() == 0.5) and torch.all(out["heat"].detach() == 0.0)
    assert torch.all(out["intra"].detach() == 0.0) and torch.all(out["inter"].detach() == 0.0)
    for unet in (net.seg, net.dense):
        torch.nn.init.normal_(unet.head.weight, std=0.1)
    out = net(torch.rand(2, 3, PX, PX))
    out["dense"].sum().backward()  # stage-2 loss reaches the stage-1 segmentation U-Net
    assert net.seg.head.weight.grad is not None and net.seg.head.weight.grad.abs().sum() > 0


# ---------------------------------------------------------------------------------------------- heatmaps
def test_heatmap_peak_location_and_value():
    kp = torch.zeros(2, 2, 21, 2)
    kp[..., 0], kp[..., 1] = 3.0, 4.0
    kp[1, 1, FIT_KP[3]] = torch.tensor([20.0, 9.0])  # right hand, 4th fit keypoint (ring tip) of frame 1
    kp[0, 0, FIT_KP[0]] = torch.tensor([10.25, 5.5])  # between pixel centres
    h = render_heatmaps(kp, torch.tensor([[2.0, 2.0], [1.5, 1.5]]), 16, 24)
    assert h.shape == (2, 12, 16, 24)
    c = 6 + 3
    r, col = divmod(int(h[1, c].argmax()), 24)
    assert (r, col) == (9, 20) and float(h[1, c, 9, 20]) == pytest.approx(1.0)
    assert float(h[1, c, 9, 22]) == pytest.approx(np.exp(-4 / (2 * 1.5**2)), rel=1e-5)
    r, col = divmod(int(h[0, 0].argmax()), 24)
    assert (r, col) in ((5, 10), (6, 10))
    assert float(h[0, 0].max()) == pytest.approx(np.exp(-(0.25**2 + 0.5**2) / 8), rel=1e-5)
    assert float(h.max()) <= 1.0
    with pytest.raises(ValueError, match="heat_sigma"):
        render_heatmaps(kp, torch.zeros(2, 2), 16, 24)


def test_net_output_from_frames_is_the_ground_truth(frames):
    out = NetOutput.from_frames(frames)
    n = len(frames)
    assert out.seg_prob.shape == (n, 3, PX, PX) and out.seg_prob.dtype == np.float32
    np.testing.assert_array_equal(out.seg, frames.seg)
    np.testing.assert_array_equal(out.seg_prob.sum(1), 1.0)
    np.testing.assert_allclose(np.moveaxis(out.dense, 1, -1), frames.dense)
    np.testing.assert_allclose(out.intra, frames.intra)
    np.testing.assert_allclose(out.inter, frames.inter)
    # heatmap c peaks at the nearest pixel of its keypoint (the keypoints of these frames are in view)
    kp = frames.keypoints2d[:, :, list(FIT_KP)].reshape(n, 12, 2)
    for i in range(n):
        for c in range(12):
            r, col = divmod(int(out.heat[i, c].argmax()), PX)
            assert abs(col - kp[i, c, 0]) <= 0.5 + 1e-6 and abs(r - kp[i, c, 1]) <= 0.5 + 1e-6
    np.testing.assert_allclose(out.heat, frame_heatmaps(frames.keypoints2d, frames.heat_sigma, PX, PX).numpy())
    both = NetOutput.concatenate([out.subset(np.array([2, 3])), out.subset(slice(0, 1))])
    assert len(both) == 3
    np.testing.assert_array_equal(both.heat[2], out.heat[0])
    np.testing.assert_array_equal(both.inter[0], out.inter[2])
    with pytest.raises(ValueError, match="heat"):
        NetOutput(out.seg_prob, out.dense, out.heat[:, :6], out.intra, out.inter)


# ---------------------------------------------------------------------------------------------- batches
def test_flip_swaps_the_hands_and_twice_is_identity(frames):
    i = 0
    s = sample_frame(frames, i)
    f = flip_sample(s)
    ff = flip_sample(f)
    for k in s:
        if k == "keypoints2d":  # (W - 1) - ((W - 1) - x) rounds in float32
            np.testing.assert_allclose(ff[k], s[k], atol=1e-5)
        else:
            np.testing.assert_array_equal(ff[k], s[k], err_msg=k)
    w = PX
    # segmentation mirrored with classes 1 <-> 2
    assert (f["seg"] == 1).sum() == (s["seg"] == 2).sum() > 0 and (f["seg"] == 2).sum() == (s["seg"] == 1).sum() > 0
    np.testing.assert_array_equal(f["seg"][:, ::-1] == 1, s["seg"] == 2)
    np.testing.assert_array_equal(f["seg"][:, ::-1] == 0, s["seg"] == 0)
    # the maps move with their pixels and keep their values (dense: shared indexing; depths: per own hand)
    for k in ("dense", "intra", "inter", "rgb", "mask"):
        np.testing.assert_array_equal(f[k][:, ::-1], s[k], err_msg=k)
    # keypoints: mirrored x, the hands swap
    np.testing.assert_allclose(f["keypoints2d"][0, :, 0], w - 1 - s["keypoints2d"][1, :, 0])
    np.testing.assert_allclose(f["keypoints2d"][1, :, 1], s["keypoints2d"][0, :, 1])
    np.testing.assert_array_equal(f["heat_sigma"], s["heat_sigma"][::-1])
    # the heatmaps drawn from the flipped keypoints = the mirrored heatmaps with the channel groups swapped
    h = frame_heatmaps(s["keypoints2d"][None], s["heat_sigma"][None], PX, PX)[0].numpy()
    hf = frame_heatmaps(f["keypoints2d"][None], f["heat_sigma"][None], PX, PX)[0].numpy()
    np.testing.assert_allclose(hf, np.concatenate([h[6:], h[:6]])[:, :, ::-1], atol=1e-6)
    # the flipped right hand's segment (now class 1) still surrounds its wrist keypoint's heatmap peak region
    wrist = f["keypoints2d"][0, 0]
    assert hf[0, int(round(wrist[1])), int(round(wrist[0]))] > 0.3


def test_batches_are_deterministic_mixed_and_consistent(frames):
    other = frames.subset(np.array([1, 2]))
    sets = {"train_synthetic": frames, "train_reallike": other}
    stream = TrainBatches(sets, {"train_synthetic": 1.0, "train_reallike": 0.0}, batch_size=6, seed=3)
    assert stream.names == ["train_synthetic"]
    b = stream.batch(5)
    assert b["rgb"].shape == (6, 3, PX, PX) and b["rgb"].dtype == torch.float32
    assert 0.0 <= float(b["rgb"].min()) and float(b["rgb"].max()) <= 1.0
    assert b["seg"].dtype == torch.int64 and b["seg"].shape == (6, PX, PX)
    assert b["dense"].shape == (6, 3, PX, PX) and b["heat"].shape == (6, 12, PX, PX)
    assert b["intra"].shape == b["inter"].shape == b["mask"].shape == (6, PX, PX) and b["mask"].dtype == torch.bool
    again = TrainBatches(sets, {"train_synthetic": 1.0, "train_reallike": 0.0}, batch_size=6, seed=3).batch(5)
    for k in b:
        assert torch.equal(b[k], again[k]), k
    assert not torch.equal(stream.batch(6)["rgb"], b["rgb"])
    # labels follow the (possibly flipped) frame they came from
    for j in range(6):
        s = sample_frame(frames, int(b["index"][j]))
        if bool(b["flipped"][j]):
            s = flip_sample(s)
        np.testing.assert_array_equal(b["seg"][j].numpy(), s["seg"])
        np.testing.assert_array_equal(b["inter"][j].numpy(), s["inter"])
    mixed = TrainBatches(sets, {"train_synthetic": 1.0, "train_reallike": 1.0}, batch_size=64, seed=0).batch(0)
    counts = np.bincount(mixed["source"].numpy(), minlength=2)
    assert counts.min() > 10  # both sets drawn
    only_real = TrainBatches({"train_reallike": other}, None, batch_size=8).batch(0)
    assert set(only_real["index"].tolist()) <= {0, 1}
    with pytest.raises(ValueError, match="positive weight"):
        TrainBatches(sets, {"train_synthetic": 0.0})


# ---------------------------------------------------------------------------------------------- losses
def _perfect(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    onehot = torch.nn.functional.one_hot(batch["seg"], 3).permute(0, 3, 1, 2).float()
    return {"seg_logits": 60.0 * onehot, "dense": batch["dense"].clone(), "heat": batch["heat"].clone(),
            "intra": batch["intra"].clone(), "inter": batch["inter"].clone()}  # fmt: skip


def test_losses_vanish_at_a_perfect_prediction_and_skip_masked_pixels(frames):
    holes = frames.subset(np.arange(len(frames)))
    hole = np.zeros((PX, PX), dtype=bool)
    hole[:, : PX // 2] = True
    holes.label_mask = holes.label_mask & ~hole
    b = TrainBatches({"s": holes}, batch_size=4, seed=0).batch(0)
    terms = loss_terms(_perfect(b), b)
    for k, v in terms.items():
        assert float(v) < 1e-10, k
    # garbage on background pixels and in the label holes changes nothing but the (all-pixel) heatmap term
    out = _perfect(b)
    ignored = ((b["seg"] == 0) | ~b["mask"])[:, None]
    assert bool(ignored.any()) and bool((~ignored).any())
    out["dense"] = torch.where(ignored, torch.full_like(out["dense"], 7.0), out["dense"])
    out["intra"] = torch.where(ignored[:, 0], torch.full_like(out["intra"], 5.0), out["intra"])
    out["inter"] = torch.where(ignored[:, 0], torch.full_like(out["inter"], -3.0), out["inter"])
    terms = loss_terms(out, b)
    assert float(terms["dense"]) < 1e-10 and float(terms["intra"]) < 1e-10 and float(terms["inter"]) < 1e-10
    # an error on a trusted hand pixel counts
    out["intra"] = out["intra"] + 0.5 * (~ignored[:, 0]).float()
    assert float(loss_terms(out, b)["intra"]) == pytest.approx(0.25, rel=1e-5)
    # the heatmap term covers every pixel; the segmentation term every pixel too
    out["heat"][:, :, 0, 0] += 1.0
    assert float(loss_terms(out, b)["heat"]) == pytest.approx(1.0 / (PX * PX), rel=1e-3)


def test_seg_hand_weight_is_the_weighted_mean_of_the_pixel_cross_entropies(frames):
    b = TrainBatches({"s": frames}, batch_size=2, seed=0).batch(0)
    logits = torch.randn(2, 3, PX, PX, generator=torch.Generator().manual_seed(0))
    out = {**_perfect(b), "seg_logits": logits}
    ce = torch.nn.functional.cross_entropy(logits, b["seg"], reduction="none")  # (B, H, W)
    hand = (b["seg"] > 0).float()
    assert bool(hand.any()) and bool((hand == 0).any())
    assert float(loss_terms(out, b)["seg"]) == pytest.approx(float(ce.mean()), rel=1e-5)
    w = 1.0 + 3.0 * hand
    want = float((w * ce).sum() / w.sum())
    assert float(loss_terms(out, b, seg_hand_weight=4.0)["seg"]) == pytest.approx(want, rel=1e-5)
    assert want != pytest.approx(float(ce.mean()), rel=1e-3)
    with pytest.raises(ValueError, match="seg_hand_weight"):
        resolve_config({"model": {"seg_hand_weight": 0}})


def test_seg_lr_weight_adds_the_left_vs_right_cross_entropy_of_the_hand_pixels(frames):
    b = TrainBatches({"s": frames}, batch_size=2, seed=0).batch(0)
    hand = b["seg"] > 0
    assert bool((b["seg"] == 1).any()) and bool((b["seg"] == 2).any())
    out = _perfect(b)
    base = float(loss_terms(out, b)["seg"])
    assert float(loss_terms(out, b, seg_lr_weight=3.0)["seg"]) == pytest.approx(base, abs=1e-10)  # right: no cost
    swapped = out["seg_logits"].clone()
    swapped[:, 1], swapped[:, 2] = out["seg_logits"][:, 2], out["seg_logits"][:, 1]  # every hand the wrong side
    out = {**out, "seg_logits": swapped}
    lr_logits = swapped[:, 1:3].permute(0, 2, 3, 1)[hand]
    lr_ce = float(torch.nn.functional.cross_entropy(lr_logits, b["seg"][hand] - 1))
    assert lr_ce > 10.0
    plain = float(loss_terms(out, b)["seg"])
    assert float(loss_terms(out, b, seg_lr_weight=3.0)["seg"]) == pytest.approx(plain + 3.0 * lr_ce, rel=1e-5)
    with pytest.raises(ValueError, match="seg_lr_weight"):
        resolve_config({"model": {"seg_lr_weight": -1}})


def test_coordinate_channels_make_the_network_position_aware():
    torch.manual_seed(0)
    plain, coords = RGB2HandsNet(4), RGB2HandsNet(4, coords=True)

    def first_conv_inputs(unet):
        return next(m for m in unet.modules() if isinstance(m, torch.nn.Conv2d)).in_channels

    assert (first_conv_inputs(plain.seg), first_conv_inputs(coords.seg)) == (3, 5)
    assert (first_conv_inputs(plain.heat), first_conv_inputs(coords.heat)) == (6, 8)
    for net in (plain, coords):  # random heads so that the outputs depend on the input
        for m in (net.seg, net.heat):
            torch.nn.init.normal_(m.head.weight, std=0.5)
    img = torch.full((1, 3, 32, 32), 0.5)
    for net, varies in ((plain, False), (coords, True)):
        with torch.no_grad():
            logits = net.eval()(img)["seg_logits"][0]
        inner = logits[:, 8:24, 8:24]  # away from the zero padding's border effects
        spread = float((inner - inner[:, :1, :1]).abs().max())
        assert (spread > 1e-3) == varies, spread


# ---------------------------------------------------------------------------------------------- training
def _trainer(steps: int) -> L.Trainer:
    return L.Trainer(
        max_steps=steps, logger=False, enable_checkpointing=False, enable_progress_bar=False,
        enable_model_summary=False, accelerator="cpu", devices=1, log_every_n_steps=1,
    )  # fmt: skip


def _config(steps: int) -> dict:
    return {"model": {"width": 4}, "train": {"steps": steps, "batch_size": 4, "warmup_steps": 2, "seed": 0}}


def _total(module: RGB2HandsModule, batch: dict[str, torch.Tensor]) -> float:
    with torch.no_grad():
        return float(module.total_loss(loss_terms(module.net.eval()(batch["rgb"]), batch)))


def test_training_lowers_the_loss_and_checkpoints_round_trip(frames, tmp_path):
    torch.manual_seed(0)
    steps = 30
    sets = {"train_synthetic": frames}
    fixed = TrainBatches(sets, batch_size=4, seed=99, augment=False).batch(0)
    before = _total(RGB2HandsModule(_config(steps)), fixed)
    pred = train_network(_config(steps), sets, _trainer(steps))
    assert isinstance(pred, Predictor)
    module = RGB2HandsModule(_config(steps))
    module.net.load_state_dict(pred.net.state_dict())
    after = _total(module, fixed)
    assert after < 0.85 * before, (before, after)  # 4.68 -> 3.53 when written
    out = pred(frames.rgb)
    assert out.seg_prob.shape == (len(frames), 3, PX, PX) and out.heat.dtype == np.float32
    assert not pred.net.training and not any(p.requires_grad for p in pred.net.parameters())
    path = pred.save(tmp_path / "net.pt")
    again = load_predictor(path)(frames.rgb)
    for k in ("seg_prob", "dense", "heat", "intra", "inter"):
        np.testing.assert_array_equal(getattr(again, k), getattr(out, k), err_msg=k)
    split = NetOutput.concatenate([pred(frames.rgb[:1]), pred(frames.rgb[1:])])
    np.testing.assert_allclose(split.heat, out.heat, atol=1e-5)
    with pytest.raises(ValueError, match="max_steps"):
        train_network(_config(steps), sets, _trainer(steps + 1))


def test_bad_checkpoint_is_one_line_naming_the_file(tmp_path):
    missing = tmp_path / "none.pt"
    with pytest.raises(HandsError, match="none.pt: rgb2hands network checkpoint not found"):
        load_predictor(missing)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(HandsError, match="junk.pt") as e:
        load_predictor(junk)
    assert "\n" not in str(e.value)
    other = tmp_path / "other.pt"
    torch.save({"format": "something else"}, other)
    with pytest.raises(HandsError, match="other.pt"):
        load_predictor(other)
    wrong = tmp_path / "wrong.pt"
    Predictor(RGB2HandsNet(4), {"width": 8}).save(wrong)  # the config does not match the weights
    with pytest.raises(HandsError, match="wrong.pt"):
        load_predictor(wrong)
