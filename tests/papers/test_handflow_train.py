"""HandFlowNet's ψ, losses, network and training (thesis 6.2, A.7) on tiny inputs made here."""

from __future__ import annotations

import lightning as L
import numpy as np
import pytest
import torch

from hands.data.motion import MotionConfig, generate_motion
from hands.errors import HandsError
from hands.models.camera import project
from hands.models.rotations import axis_angle_to_matrix, matrix_to_rotation_6d
from hands.models.two_hands import TwoHandModel
from hands.papers.handflow.frames import Annotations, HandFlowFrames
from hands.papers.handflow.losses import (
    TERMS,
    l_detmag,
    l_j2d,
    l_j3d,
    l_nll,
    l_psi,
    l_theta,
    loss_terms,
    project_normalised,
    resolve_loss_config,
)
from hands.papers.handflow.network import HandFlowNet, ImageEncoder
from hands.papers.handflow.psi import (
    PSI_DIM,
    joints_from_psi,
    params_from_psi,
    psi_from_params,
    split_psi,
    vertices_from_psi,
)

PX = 32


@pytest.fixture(scope="module")
def model64() -> TwoHandModel:
    return TwoHandModel(dtype=torch.float64)


@pytest.fixture(scope="module")
def model32() -> TwoHandModel:
    return TwoHandModel()


@pytest.fixture(scope="module")
def frames() -> HandFlowFrames:
    """4 crops (2 distinct frames of a generated motion x 2 "views" of the same camera) with random images."""
    motion = generate_motion(0, MotionConfig(regime="rgb2hands", n_frames=40))
    cam = motion.camera.resized(PX, PX)
    t = 2
    idx = np.repeat([0, motion.n_frames - 1], 2)
    n = len(idx)
    flip = slice(None, None, -1)  # SIDES (left, right) -> chapter 6 (right, left)
    joints = motion.keypoints[idx][:, flip].astype(np.float32)
    K = np.repeat(cam.K[None].astype(np.float32), n, axis=0)
    rng = np.random.default_rng(0)
    return HandFlowFrames(
        rgb=rng.integers(0, 256, (n, PX, PX, 3), dtype=np.uint8),
        K=K,
        world_from_camera=np.repeat(np.eye(4, dtype=np.float32)[None], n, axis=0),
        betas=np.repeat(motion.betas[None], n, axis=0)[:, flip].astype(np.float32),
        global_orient=motion.global_orient[idx][:, flip].astype(np.float32),
        pose=motion.pose[idx][:, flip].astype(np.float32),
        transl=motion.transl[idx][:, flip].astype(np.float32),
        joints3d=joints,
        joints2d=project(joints.astype(np.float64), K[:, None, None].astype(np.float64)).astype(np.float32),
        visible=rng.random((n, 2, 21)) < 0.8,
        valid=np.ones((n, 2, 21), dtype=bool),
        depth=np.zeros((n, PX, PX), np.float32),
        seg=np.zeros((n, PX, PX), np.uint8),
        frame=idx.astype(np.int64),
        view=np.tile([0, 1], t).astype(np.int64),
        sequence=np.zeros(n, np.int64),
        meta={"source": "test"},
    )


def _params(frames: HandFlowFrames, dtype=torch.float64) -> list[torch.Tensor]:
    return [torch.as_tensor(getattr(frames, k), dtype=dtype) for k in ("betas", "global_orient", "pose", "transl")]


def _psi(frames: HandFlowFrames, model: TwoHandModel) -> torch.Tensor:
    return psi_from_params(*_params(frames), torch.as_tensor(frames.K, dtype=torch.float64), model, PX)


# ---------------------------------------------------------------------------------------------- ψ
def test_psi_round_trip_reproduces_the_hand_model(frames, model64, model32):
    K = torch.as_tensor(frames.K, dtype=torch.float64)
    psi = _psi(frames, model64)
    assert psi.shape == (len(frames), PSI_DIM)
    ref = torch.as_tensor(frames.joints3d, dtype=torch.float64)  # = TwoHandModel's keypoints, flipped
    b, go, po, tr = _params(frames)
    direct = model64(betas=b.flip(1), pose=po.flip(1), global_orient=go.flip(1), transl=tr.flip(1)).keypoints.flip(1)
    assert (direct - ref).abs().max() < 1e-5  # the fixture's hand axis is the chapter's
    assert (joints_from_psi(psi, K, model64, PX) - direct).abs().max() < 1e-9
    # float32 model and numpy in/out: within 1e-5 m
    psi32 = psi_from_params(frames.betas, frames.global_orient, frames.pose, frames.transl, frames.K, model32, PX)
    assert isinstance(psi32, np.ndarray) and psi32.dtype == np.float32
    j32 = joints_from_psi(torch.from_numpy(psi32), torch.from_numpy(frames.K), model32, PX)
    assert (j32.double() - direct).abs().max() < 1e-5
    # the parameters come back (axis-angle up to 2π ambiguity: compare rotations) and pose the same vertices
    p = params_from_psi(psi, K, model64, PX)
    assert torch.allclose(p["betas"], b) and torch.allclose(p["transl"], tr, atol=1e-9)
    aa = torch.cat([p["global_orient"][:, :, None], p["pose"].reshape(-1, 2, 15, 3)], 2)
    aa0 = torch.cat([go[:, :, None], po.reshape(-1, 2, 15, 3)], 2)
    assert torch.allclose(axis_angle_to_matrix(aa), axis_angle_to_matrix(aa0), atol=1e-9)
    v = vertices_from_psi(psi, K, model64, PX)
    v0 = model64(betas=b.flip(1), pose=po.flip(1), global_orient=go.flip(1), transl=tr.flip(1)).vertices.flip(1)
    assert (v - v0).abs().max() < 1e-9


def test_psi_layout(frames, model64):
    psi = _psi(frames, model64)
    parts = split_psi(psi)
    # right hand first, θ = 6-D of [global, 15 joints], t = wrist in normalised crop coordinates, s = fx / (z W)
    rot = axis_angle_to_matrix(torch.as_tensor(frames.global_orient[:, 0], dtype=torch.float64))
    assert torch.allclose(psi[:, :6], matrix_to_rotation_6d(rot), atol=1e-12)
    assert torch.allclose(parts["betas"][:, 1], torch.as_tensor(frames.betas[:, 1], dtype=torch.float64))
    wrist2d = torch.as_tensor(frames.joints2d[:, :, 0], dtype=torch.float64)
    assert torch.allclose((PX - 1) / 2 + parts["t"] * PX / 2, wrist2d, atol=1e-3)
    z = torch.as_tensor(frames.joints3d[:, :, 0, 2], dtype=torch.float64)
    assert torch.allclose(parts["s"], frames.K[0, 0, 0] / (z * PX), rtol=1e-5)
    assert parts["t"].abs().max() < 1 and (parts["s"] > 0).all()
    with pytest.raises(ValueError, match="psi must be"):
        split_psi(psi[:, :100])
    with pytest.raises(ValueError, match="image_px"):
        joints_from_psi(psi, torch.as_tensor(frames.K, dtype=torch.float64), model64, 0)


def test_joints_from_psi_gradients_finite(frames, model64):
    psi = _psi(frames, model64)[:1].clone().requires_grad_(True)
    K = torch.as_tensor(frames.K[:1], dtype=torch.float64)
    joints_from_psi(psi, K, model64, PX).square().sum().backward()
    assert torch.isfinite(psi.grad).all() and psi.grad.abs().sum() > 0
    # every part of ψ moves the joints (θ, β, t, s of both hands)
    g = split_psi(psi.grad)
    for name in ("theta", "betas", "t", "s"):
        assert (g[name].reshape(1, 2, -1).abs().sum(-1) > 0).all(), name


def test_hand_model_rotation_entry_point_matches_axis_angle(frames, model64):
    """The small edit of the shared LBS: ``HandModel(rotations=R)`` == ``HandModel(pose, global_orient)``."""
    b, go, po, tr = _params(frames)
    rot = axis_angle_to_matrix(torch.cat([go[:, 0, None], po[:, 0].reshape(-1, 15, 3)], 1))
    hand = model64.right
    ref = hand(betas=b[:, 0], pose=po[:, 0], global_orient=go[:, 0], transl=tr[:, 0])
    out = hand(betas=b[:, 0], rotations=rot, transl=tr[:, 0])
    assert (out.vertices - ref.vertices).abs().max() < 1e-12 and (out.keypoints - ref.keypoints).abs().max() < 1e-12
    assert out.full_pose is None
    with pytest.raises(ValueError, match="either rotations"):
        hand(pose=po[:, 0], rotations=rot)
    with pytest.raises(ValueError, match="rotations must be"):
        hand(rotations=rot[:, :15])


# ---------------------------------------------------------------------------------------------- losses
def _descend(fn, x0: torch.Tensor, steps: int = 30, lr: float = 0.02) -> torch.Tensor:
    x = x0.clone().requires_grad_(True)
    opt = torch.optim.Adam([x], lr=lr)
    for _ in range(steps):
        opt.zero_grad()
        fn(x).backward()
        opt.step()
    return x.detach()


def test_l_psi_and_l_theta_zero_at_truth_and_pull_back(frames, model64):
    psi = _psi(frames, model64)
    assert l_psi(psi, psi) == 0
    assert l_theta(psi) < 1e-20  # 6-D of true rotations: orthonormal columns
    # the value of Eq. 6.9 on a known A: columns (2, 0, 0), (0, 1, 1) -> (4-1)^2 + (2-1)^2 + 2 * 0 = 10 per A
    bad = psi.clone().reshape(-1, 2, 109)
    bad[:, :, :96] = torch.tensor([2.0, 0, 0, 0, 1, 1], dtype=torch.float64).repeat(16)
    assert torch.allclose(l_theta(bad.reshape(-1, PSI_DIM)), torch.tensor(320.0, dtype=torch.float64))
    noisy = psi + 0.1 * torch.randn(psi.shape, generator=torch.Generator().manual_seed(0), dtype=psi.dtype)
    back = _descend(lambda x: l_psi(x, psi), noisy)
    assert (back - psi).norm() < 0.5 * (noisy - psi).norm()
    back = _descend(l_theta, noisy)
    assert l_theta(back) < 0.1 * l_theta(noisy)


def test_l_j3d_and_l_j2d_zero_at_truth_and_pull_back(frames, model64):
    psi = _psi(frames, model64)
    K = torch.as_tensor(frames.K, dtype=torch.float64)
    j3 = torch.as_tensor(frames.joints3d, dtype=torch.float64)
    vis = torch.as_tensor(frames.visible)
    target2d = (torch.as_tensor(frames.joints2d, dtype=torch.float64) - (PX - 1) / 2) / (PX / 2)
    j = joints_from_psi(psi, K, model64, PX)
    assert l_j3d(j, j3) < 1e-10
    uv = project_normalised(j[:, None], K, PX)
    assert l_j2d(uv, target2d, vis) < 1e-8
    # a joint that is not visible / not valid does not count
    far = j3.clone()
    far[:, 0, 5] += 1.0
    valid = torch.ones_like(vis)
    valid[:, 0, 5] = False
    assert l_j3d(j, far, valid) < 1e-10 and l_j3d(j, far) > 1.0
    uv_far = uv.clone()
    uv_far[:, :, 1, 3] += 1.0
    hidden = vis.clone()
    hidden[:, 1, 3] = False
    assert l_j2d(uv_far, target2d, hidden) < 1e-8 and l_j2d(uv_far, target2d, vis | ~hidden) > 1.0
    # perturb the hand placement (t, s of both hands): each loss pulls it back
    g = torch.Generator().manual_seed(1)
    noisy = psi.clone().reshape(-1, 2, 109)
    noisy[..., 106:] += 0.05 * torch.randn(noisy[..., 106:].shape, generator=g, dtype=psi.dtype)
    noisy = noisy.reshape(-1, PSI_DIM)
    err = (noisy - psi).reshape(-1, 2, 109)[..., 106:].norm()
    back = _descend(lambda x: l_j3d(joints_from_psi(x, K, model64, PX), j3), noisy, lr=0.005)
    assert (back - psi).reshape(-1, 2, 109)[..., 106:].norm() < 0.5 * err
    back = _descend(
        lambda x: l_j2d(project_normalised(joints_from_psi(x, K, model64, PX)[:, None], K, PX), target2d, vis), noisy
    )
    assert (back - psi).reshape(-1, 2, 109)[..., 106:108].norm() < 0.5 * err  # t: the 2D term fixes the image position


def test_l_nll_mean_over_accepted_only():
    lp = torch.tensor([[-1.0, -3.0, -100.0], [-2.0, -2.0, -2.0]])
    acc = torch.tensor([[True, True, False], [True, True, True]])
    assert torch.allclose(l_nll(lp, acc), torch.tensor((2.0 + 2.0) / 2))
    with pytest.raises(ValueError, match="no accepted"):
        l_nll(lp, torch.zeros_like(acc))
    assert torch.allclose(l_detmag(torch.tensor([1.0, 3.0])), torch.tensor(-2.0))


from hands.papers.handflow.module import initialize_head  # noqa: E402


def _tiny_net(seed: int = 0) -> HandFlowNet:
    from hands.papers.handflow.heads import FlowHead

    torch.manual_seed(seed)
    return HandFlowNet(ImageEncoder(16, 4, 2, 1), FlowHead(PSI_DIM, 16, 2, 32)).double()


def _batch(frames: HandFlowFrames, model: TwoHandModel) -> dict:
    from hands.papers.handflow.module import CropSet

    crops = CropSet(frames, None, model, 0)
    b = crops.batch(np.arange(len(frames)))
    return {k: v.double() if v.is_floating_point() else v for k, v in b.items()}


def test_l_nll_pulls_the_flow_to_the_annotations(frames, model64):
    net = _tiny_net()
    batch = _batch(frames, model64)
    w = resolve_loss_config({"loss": {k: (1.0 if k == "nll" else 0) for k in TERMS}})
    initialize_head(net.head, batch["psi"][:, 0], net.encoder(batch["rgb"]))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    first = None
    for _ in range(15):
        opt.zero_grad()
        terms = loss_terms(net, batch, model64, w)
        assert set(terms) == {"nll"}
        terms["nll"].backward()
        opt.step()
        first = float(terms["nll"].detach()) if first is None else first
    assert float(loss_terms(net, batch, model64, w)["nll"].detach()) < first - 5.0


def test_l_detmag_gives_no_gradient_to_the_encoder(frames, model64):
    batch = _batch(frames, model64)
    for at in ("samples", "annotations"):
        net = _tiny_net()
        for p in net.head.parameters():  # make the couplings depend on v (their last layer starts at zero)
            torch.nn.init.normal_(p, std=0.05) if p.dim() == 2 else None
        w = resolve_loss_config({"loss": {**{k: 0 for k in TERMS}, "detmag": 1.0, "detmag_at": at}})
        terms = loss_terms(net, batch, model64, w, torch.Generator().manual_seed(0))
        assert set(terms) == {"detmag"}
        terms["detmag"].backward()
        enc = [p.grad for p in net.encoder.parameters()]
        assert all(g is None or g.abs().max() == 0 for g in enc), at
        assert sum(float(p.grad.abs().sum()) for p in net.head.parameters() if p.grad is not None) > 0, at
    # the same flow with L_nll: the encoder does get a gradient (the test above can fail)
    net.zero_grad()
    w = resolve_loss_config({"loss": {**{k: 0 for k in TERMS}, "nll": 1.0}})
    loss_terms(net, batch, model64, w)["nll"].backward()
    assert sum(float(p.grad.abs().sum()) for p in net.encoder.parameters() if p.grad is not None) > 0


def test_loss_terms_switchable_and_finite(frames, model64):
    net = _tiny_net()
    batch = _batch(frames, model64)
    initialize_head(net.head, batch["psi"][:, 0], net.encoder(batch["rgb"]))
    all_terms = loss_terms(net, batch, model64, resolve_loss_config({}), torch.Generator().manual_seed(0))
    assert tuple(all_terms) == TERMS[:-1] and all(torch.isfinite(v) for v in all_terms.values())
    for k in TERMS:
        w = resolve_loss_config({"loss": {k: False}})
        assert k not in loss_terms(net, batch, model64, w), k
    w = resolve_loss_config({})
    assert (w["j3d"], w["j2d"], w["detmag"], w["psi"], w["nll"], w["theta"]) == (1e2, 1e-1, 1e-3, 1.25e-3, 1e-3, 1e-1)
    for bad in ({"nll": -1}, {"bogus": 1}, {"n_samples": 0}, {"detmag_at": "x"}, {"j2d_units": "mm"}):
        with pytest.raises(ValueError):
            resolve_loss_config({"loss": bad})


def test_l_j2d_is_in_pixels_of_the_input_crop(frames, model64):
    """Eq. 6.8 in pixels of the crop the network sees: (W/2)^2 times the normalised-unit value; and the samples'
    2-D spread enters it (the term that keeps samples consistent with the image, losses module docstring)."""
    net = _tiny_net()
    batch = _batch(frames, model64)
    initialize_head(net.head, batch["psi"][:, 0], net.encoder(batch["rgb"]))
    only = {**{k: 0 for k in TERMS}, "j2d": 1.0}
    px = loss_terms(net, batch, model64, resolve_loss_config({"loss": only}), torch.Generator().manual_seed(0))
    norm = loss_terms(
        net, batch, model64, resolve_loss_config({"loss": {**only, "j2d_units": "normalised"}}),
        torch.Generator().manual_seed(0),
    )  # fmt: skip
    w = batch["rgb"].shape[-1]
    assert resolve_loss_config({})["j2d_units"] == "pixels"
    assert float(px["j2d"]) == pytest.approx(float(norm["j2d"]) * (w / 2) ** 2, rel=1e-5)
    assert float(px["j2d"]) > 0


def test_encoder_shapes():
    enc = ImageEncoder(feat_dim=8, width=4, n_stages=3, blocks=2, norm="batch")
    assert enc(torch.rand(2, 3, PX, PX)).shape == (2, 8)
    with pytest.raises(ValueError, match="rgb must be"):
        enc(torch.rand(2, 1, PX, PX))
    with pytest.raises(ValueError, match="norm"):
        ImageEncoder(norm="layer")


# ---------------------------------------------------------------------------------------------- training
TINY = {
    "model": {"feat_dim": 16, "width": 4, "n_stages": 2, "flow_blocks": 2, "flow_hidden": 32},
    "train": {"batch_size": 4, "lr": 2e-3},
}


def _trainer(steps: int, callbacks=()) -> L.Trainer:
    return L.Trainer(
        max_steps=steps, limit_train_batches=steps, logger=False, enable_checkpointing=False,
        enable_progress_bar=False, enable_model_summary=False, accelerator="cpu", devices=1, callbacks=list(callbacks),
    )  # fmt: skip


class _Record(L.Callback):
    def __init__(self) -> None:
        self.losses: list[float] = []

    def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx) -> None:
        self.losses.append(float(outputs["loss"]))


def _annotations(frames: HandFlowFrames) -> Annotations:
    """3 slots: the ground truth, a copy with a bent finger, and an unaccepted slot."""
    assert np.abs(frames.pose[0] - frames.pose[-1]).max() > 0.1  # distinct poses
    n = len(frames)
    rep = {
        k: np.repeat(getattr(frames, k)[:, None], 3, axis=1).copy()
        for k in ("betas", "global_orient", "pose", "transl")
    }
    rep["pose"][:, 1, :, 3] += 0.3
    joints = np.repeat(frames.joints3d[:, None], 3, axis=1)
    accepted = np.ones((n, 3), dtype=bool)
    accepted[:, 2] = False
    return Annotations(**rep, joints3d=joints, accepted=accepted, meta={})


def test_training_lowers_the_loss_and_checkpoint_round_trip(frames, tmp_path):
    from hands.papers.handflow.module import load_predictor, train_handflow

    steps = 60
    rec = _Record()
    torch.manual_seed(0)
    cfg = {**TINY, "train": {**TINY["train"], "steps": steps}}
    pred = train_handflow(cfg, frames, _annotations(frames), _trainer(steps, [rec]))
    assert len(rec.losses) == steps and all(np.isfinite(rec.losses))
    assert np.mean(rec.losses[-5:]) < 0.75 * np.mean(rec.losses[:5]), rec.losses
    s = pred.sample(frames.rgb, frames.K, 3, seed=7)
    assert s.shape == (len(frames), 3, 2, 21, 3) and s.dtype == np.float32 and np.isfinite(s).all()
    assert not np.allclose(s[:, 0], s[:, 1])  # distinct samples
    m = pred.mode(frames.rgb, frames.K)
    assert m.shape == (len(frames), 2, 21, 3)
    path = pred.save(tmp_path / "net.pt")
    again = load_predictor(path)
    np.testing.assert_array_equal(again.sample(frames.rgb, frames.K, 3, seed=7), s)
    np.testing.assert_array_equal(again.mode(frames.rgb, frames.K), m)
    assert not np.array_equal(again.sample(frames.rgb, frames.K, 3, seed=8), s)
    with pytest.raises(ValueError, match="rgb must be"):
        pred.mode(frames.rgb[:, :16, :16], frames.K)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    for p in (bad, tmp_path / "missing.pt"):
        with pytest.raises(HandsError) as e:
            load_predictor(p)
        assert "\n" not in str(e.value)


def test_train_handflow_checks_its_inputs(frames):
    from hands.papers.handflow.module import resolve_config, train_handflow

    with pytest.raises(ValueError, match="max_steps"):
        train_handflow({**TINY, "train": {"steps": 3}}, frames, None, _trainer(2))
    with pytest.raises(ValueError, match="image_px"):
        train_handflow({**TINY, "train": {"steps": 2}, "data": {"image_px": 64}}, frames, None, _trainer(2))
    with pytest.raises(ValueError, match="unknown"):
        resolve_config({"model": {"bogus": 1}})
    cfg = resolve_config({})
    assert (cfg["train"]["lr"], cfg["train"]["weight_decay"]) == (1e-4, 1e-4)


@pytest.mark.parametrize("head", ["flow", "gaussian", "vae", "mc_dropout", "deterministic_flow", "deterministic_mlp"])
def test_every_head_gets_its_terms_and_predicts(frames, model32, head):
    from hands.papers.handflow.module import Predictor, build_net, initialize_head, resolve_config

    cfg = resolve_config({"model": {**TINY["model"], "head": head}})
    torch.manual_seed(0)
    net = build_net(cfg["model"])
    from hands.papers.handflow.module import CropSet

    batch = CropSet(frames, _annotations(frames), model32).batch(np.arange(len(frames)))
    initialize_head(net.head, batch["psi"][:, 0], net.encoder(batch["rgb"]))
    terms = loss_terms(net, batch, model32, cfg["loss"], torch.Generator().manual_seed(0))
    density = head in ("flow", "gaussian")  # A.10: VAE and MC-dropout have neither L_nll nor L_DetMag
    want = (
        {"psi", "j3d", "j2d", "theta"}
        | ({"nll", "detmag"} if density else set())
        | ({"kl"} if head == "vae" else set())
    )
    assert set(terms) == want and all(torch.isfinite(v) for v in terms.values())
    # initialised near the data: the mode's joints within 10 cm RMS of the truth (a zero ψ would be ~100 m away)
    assert terms["j3d"] / 42 < 0.1**2
    sum(cfg["loss"][k] * v for k, v in terms.items()).backward()
    # (the flows' couplings start as identities, so at step 0 the gradient reaches the head, not yet the encoder)
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in net.head.parameters())
    pred = Predictor(net, cfg["model"], PX)
    s = pred.sample(frames.rgb[:2], frames.K[:2], 2, seed=0)
    assert s.shape == (2, 2, 2, 21, 3) and np.isfinite(s).all()
    np.testing.assert_array_equal(pred.sample(frames.rgb[:2], frames.K[:2], 2, seed=0), s)


def test_trains_on_the_synthetic_generator_crops(model64):
    """End to end on helper data's crops (principal point off the crop centre): ψ reproduces their joints and a
    short run trains and predicts."""
    from hands.papers.handflow.module import train_handflow
    from hands.papers.handflow.synthetic import make_frames

    cfg_data = {"image_px": PX, "n_train_sequences": 1, "n_test_sequences": 1, "frames_per_sequence": 2, "n_views": 2}
    train = make_frames(cfg_data, seed=0)["train"]
    assert np.abs(train.K[:, :2, 2] - (PX - 1) / 2).max() > 0.5  # the case t's crop-centre origin is for
    psi = _psi(train, model64)
    j = joints_from_psi(psi, torch.as_tensor(train.K, dtype=torch.float64), model64, PX)
    assert (j - torch.as_tensor(train.joints3d, dtype=torch.float64)).abs().max() < 1e-5
    t = split_psi(psi)["t"]
    assert torch.allclose(
        (PX - 1) / 2 + t * PX / 2, torch.as_tensor(train.joints2d[:, :, 0], dtype=torch.float64), atol=1e-3
    )
    steps = 3
    pred = train_handflow(
        {**TINY, "train": {**TINY["train"], "steps": steps}, "data": cfg_data}, train, None, _trainer(steps)
    )
    assert np.isfinite(pred.sample(train.rgb, train.K, 2)).all()
