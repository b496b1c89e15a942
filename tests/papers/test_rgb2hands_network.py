"""Chapter-5 network: U-Net shapes, heatmaps, NetOutput, batches / flip augmentation, losses, training, checkpoints.

The frames are small real renders (a 4-frame motion, 32 x 32 px), painted with a constant skin colour over noise.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hands.data.motion import MotionConfig, default_camera, generate_motion
from hands.models.camera import project
from hands.models.keypoints import palm_length
from hands.models.two_hands import TwoHandModel
from hands.papers.rgb2hands.frames import FIT_KP, TwoHandFrames
from hands.papers.rgb2hands.module import NetOutput, frame_heatmaps
from hands.papers.rgb2hands.network import RGB2HandsNet, UNet, render_heatmaps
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
