"""Every chapter-4 energy term proven on its own on single synthetic frames (DESIGN.md, "Energies").

Started at the truth a term stays there (it is ~0 or minimal at the ground truth); started from a perturbation
(+-20 deg on every angle, +-15 mm on the wrist, mean bone lengths) it pulls toward the truth. The fits are the
single-frame tracker of :mod:`hands.papers.modelloss.tracker` (no network), on NYU-like frames rendered from the
mesh (train subject = the mean hand, test subjects = a larger and a smaller hand).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hands.models import load_hand_model
from hands.models.keypoints import LAB_6, UNLAB_15
from hands.models.skeleton import DOF_NAMES, Skeleton
from hands.models.sog import sog_from_hand_model
from hands.papers.modelloss import config as cfg
from hands.papers.modelloss import losses, tracker
from hands.papers.modelloss.synthetic import nyu_like

D = torch.float64
W = {k: float(cfg.LOSS[k]) for k in tracker.TERM_NAMES}  # the A.1 weights
N_FRAMES = 6
DOF = {name: i for i, name in enumerate(DOF_NAMES)}


@pytest.fixture(scope="module")
def hand():
    model = load_hand_model("builtin", "right", dtype=D)
    skeleton = Skeleton.from_hand_model(model)
    return skeleton, sog_from_hand_model(model, skeleton)


def _frames(split: str, n: int = N_FRAMES, seed: int = 7):
    ds = nyu_like(n, seed=seed, split=split)
    return ds, tracker.frame_batch(ds, D)


@pytest.fixture(scope="module")
def train_frames():
    return _frames("train")


@pytest.fixture(scope="module")
def test_frames():
    return _frames("test")


def _truth(ds, skeleton):
    return tracker.truth(ds, skeleton)


def _start(theta, seed=1):
    return tracker.perturb(theta, torch.Generator().manual_seed(seed))


def test_truth_reproduces_the_labels(hand, train_frames, test_frames):
    """The stored true pose + true bone lengths give the true keypoints (what "at the truth" means below)."""
    skeleton, _ = hand
    for ds, batch in (train_frames, test_frames):
        theta, alpha = _truth(ds, skeleton)
        err = tracker.keypoint_error_mm(skeleton, theta, alpha, batch["keypoints_true"])
        assert float(err.max()) < 1.5, err


def test_quadtree_keeps_every_cell(train_frames):
    _, batch = train_frames
    assert int(batch["img_dropped"].sum()) == 0
    assert int(batch["img_mask"].sum(1).min()) > 256  # the old 256-slot cap dropped cells of these frames


# ---------------------------------------------------------------------------------------------- E_collision
def test_collision_is_zero_on_true_poses(hand):
    """>= 90 % of true training and test poses have E_collision = 0 (the plain 1-sigma contact: 0 %)."""
    skeleton, sog = hand
    for split in ("train", "test"):
        ds = nyu_like(300, seed=3, split=split, noise=False)
        theta = torch.tensor(np.array(ds.theta), dtype=D)
        lengths = torch.tensor(np.array(ds.bone_lengths), dtype=D)
        e = tracker.collision_at_truth(skeleton, sog, theta, lengths)
        assert float((e < 1e-6).double().mean()) >= 0.90, (split, float((e < 1e-6).double().mean()))
        one_sigma = tracker.collision_at_truth(skeleton, sog, theta, lengths, radius=1.0)
        assert float((one_sigma < 1e-6).double().mean()) < 0.10  # why the literal Eq. 4.7 is biased


def test_collision_is_large_for_crossed_fingers(hand):
    skeleton, sog = hand
    theta = torch.zeros(2, 26, dtype=D)
    theta[:, DOF["index_mcp_abd"]] = -math.radians(30)  # index towards the middle finger ...
    theta[:, DOF["middle_mcp_abd"]] = math.radians(30)  # ... and the middle finger towards the index
    theta[1, DOF["index_mcp_abd"]] = -math.radians(20)
    theta[1, DOF["middle_mcp_abd"]] = math.radians(20)
    e = tracker.collision_at_truth(skeleton, sog, theta, skeleton.rest_lengths.expand(2, -1))
    assert (e > 1.0).all(), e
    rest = tracker.collision_at_truth(skeleton, sog, torch.zeros(1, 26, dtype=D), skeleton.rest_lengths[None])
    assert float(rest) == 0.0


def test_collision_pulls_crossed_fingers_apart(hand):
    skeleton, sog = hand
    theta = torch.zeros(1, 26, dtype=D)
    theta[0, DOF["index_mcp_abd"]] = -math.radians(30)
    theta[0, DOF["middle_mcp_abd"]] = math.radians(30)
    alpha = torch.zeros(1, skeleton.bone_pca.n_components, dtype=D)
    batch = {}  # E_collision needs no image
    fit = tracker.fit_frames(batch, skeleton, sog, theta, alpha, {"collision": 1.0}, iterations=100)
    before = tracker.collision_at_truth(skeleton, sog, theta, skeleton.bone_pca.lengths(alpha))
    after = tracker.collision_at_truth(skeleton, sog, fit.theta, skeleton.bone_pca.lengths(fit.alpha))
    assert float(after) < 0.1 * float(before)
    gap = fit.theta[0, DOF["middle_mcp_abd"]] - fit.theta[0, DOF["index_mcp_abd"]]
    assert float(gap) < math.radians(60)  # the fingers were moved back towards each other's side


def test_collision_does_not_hurt_a_labelled_fit(hand, train_frames, test_frames):
    """Adding E_collision to a joint + lim + bone fit does not raise the error; the 1-sigma version of Eq. 4.7
    (biased at true poses) does. A start that already interpenetrates can be pushed out on the wrong side, so
    the check is on the mean over both splits and on most frames."""
    skeleton, sog = hand
    base = {"joint": W["joint"], "lim": W["lim"], "bone": W["bone"]}
    errs = {"none": [], 0.75: [], 1.0: []}
    for ds, batch in (train_frames, test_frames):
        theta, _ = _truth(ds, skeleton)
        theta0, alpha0 = _start(theta), torch.zeros(len(ds), skeleton.bone_pca.n_components, dtype=D)
        for key in errs:
            weights = base if key == "none" else {**base, "collision": W["collision"]}
            radius = losses.COLLISION_RADIUS if key == "none" else key
            fit = tracker.fit_frames(batch, skeleton, sog, theta0, alpha0, weights, 200, collision_radius=radius)
            errs[key].append(tracker.keypoint_error_mm(skeleton, fit.theta, fit.alpha, batch["keypoints_true"]))
    none, ours, one_sigma = (torch.cat(errs[k]) for k in ("none", 0.75, 1.0))
    assert float(ours.mean()) <= float(none.mean()) + 0.25, (none, ours)
    assert float((ours <= none + 0.1).double().mean()) >= 0.8, (none, ours)
    assert float(one_sigma.mean()) > float(ours.mean()) + 0.5, (one_sigma, ours)


# ---------------------------------------------------------------------------------------------- E_dissim
def test_dissim_is_bounded(hand, train_frames):
    skeleton, sog = hand
    ds, batch = train_frames
    theta, alpha = _truth(ds, skeleton)
    e = tracker.energy_terms(theta, alpha, batch, skeleton, sog, ["dissim"])["dissim"]
    assert ((e >= -1.0) & (e < -0.05)).all(), e
    # three copies of the hand on top of each other: Eq. 4.6 as printed triples, the capped term stays in [-1, 0]
    _, mu, sigma = tracker._decode(skeleton, sog, theta, alpha)
    args = (batch["K"], batch["img_mu"], batch["img_sigma"], batch["img_depth"], batch["img_mask"])
    e3 = losses.e_dissim(torch.cat([mu] * 3, 1), torch.cat([sigma] * 3, 1), *args)
    assert (e3 >= -1.0).all() and (e3 - e).abs().max() < 0.05
    e3_uncapped = losses.e_dissim(torch.cat([mu] * 3, 1), torch.cat([sigma] * 3, 1), *args, cap=False)
    assert torch.allclose(e3_uncapped, 3.0 * losses.e_dissim(mu, sigma, *args, cap=False))


def test_dissim_alone_stays_at_the_truth(hand, train_frames, test_frames):
    """From the true pose, E_dissim alone drifts <= 2 mm (mean) with bone lengths within 1 +- 0.02.

    Gradient descent, not Adam: the capped term is flat where every image Gaussian is fully explained, and
    Adam's normalised steps walk along the ~1e-4 gradients of such a plateau (see ``fit_frames``)."""
    skeleton, sog = hand
    for ds, batch in (train_frames, test_frames):
        theta, alpha = _truth(ds, skeleton)
        fit = tracker.fit_frames(batch, skeleton, sog, theta, alpha, {"dissim": W["dissim"]}, 150, optimizer="gd")
        drift = tracker.keypoint_error_mm(skeleton, fit.theta, fit.alpha, batch["keypoints_true"])
        ratio = skeleton.bone_pca.lengths(fit.alpha) / torch.tensor(np.array(ds.bone_lengths), dtype=D)
        assert float(drift.mean()) <= 2.0, drift
        assert abs(float(ratio.mean()) - 1.0) <= 0.02, ratio.mean(1)


def test_dissim_uncapped_runs_away_from_the_truth(hand, train_frames):
    """The documented failure of Eq. 4.6 as printed: from the truth it runs away and changes the bones (with the
    fixed sigma it piles the Gaussians up on the image: bones ~20 % short; Adam, as the earlier measurements; the
    capped term under the same fit moves < 6 mm on average, along its plateau)."""
    skeleton, sog = hand
    ds, batch = train_frames
    theta, alpha = _truth(ds, skeleton)
    fit = tracker.fit_frames(batch, skeleton, sog, theta, alpha, {"dissim": W["dissim"]}, 150, dissim_cap=False)
    drift = tracker.keypoint_error_mm(skeleton, fit.theta, fit.alpha, batch["keypoints_true"])
    ratio = skeleton.bone_pca.lengths(fit.alpha) / torch.tensor(np.array(ds.bone_lengths), dtype=D)
    assert float(drift.mean()) > 10.0, drift
    assert abs(float(ratio.mean()) - 1.0) > 0.1, ratio.mean(1)


def test_dissim_helps_the_unlabelled_keypoints(hand, train_frames, test_frames):
    """From +-20 deg / +-15 mm starts, adding E_dissim to the 6-label fit lowers Unlab-15 (train and test)."""
    skeleton, sog = hand
    base = {"joint": W["joint"], "lim": W["lim"], "bone": W["bone"]}
    for ds, batch in (train_frames, test_frames):
        theta, _ = _truth(ds, skeleton)
        theta0, alpha0 = _start(theta), torch.zeros(len(ds), skeleton.bone_pca.n_components, dtype=D)
        unlab = []
        for weights in (base, {**base, "dissim": W["dissim"]}):
            fit = tracker.fit_frames(batch, skeleton, sog, theta0, alpha0, weights, iterations=250)
            err = tracker.keypoint_error_mm(skeleton, fit.theta, fit.alpha, batch["keypoints_true"], UNLAB_15)
            unlab.append(float(err.mean()))
        assert unlab[1] < unlab[0] - 0.2, (ds.source, unlab)


# ---------------------------------------------------------------------------------------------- priors, E_joint
def test_joint_is_zero_at_the_truth_and_pulls_back(hand, train_frames):
    skeleton, sog = hand
    ds, batch = train_frames
    theta, alpha = _truth(ds, skeleton)
    e = tracker.energy_terms(theta, alpha, batch, skeleton, sog, ["joint"])["joint"]
    assert float(e.max()) < 5.0  # mm^2 over 6 keypoints (FK vs mesh tips: < 1 mm each)
    theta0 = _start(theta)
    fit = tracker.fit_frames(batch, skeleton, sog, theta0, alpha, {"joint": W["joint"]}, iterations=200)
    before = tracker.keypoint_error_mm(skeleton, theta0, alpha, batch["keypoints_true"], LAB_6)
    after = tracker.keypoint_error_mm(skeleton, fit.theta, fit.alpha, batch["keypoints_true"], LAB_6)
    assert float(after.mean()) < 0.2 * float(before.mean())


def test_joint_slack_ignores_errors_inside_the_radius(hand, train_frames):
    skeleton, sog = hand
    ds, batch = train_frames
    theta, alpha = _truth(ds, skeleton)
    shifted = theta.clone()
    shifted[:, 3] += 0.010  # 10 mm
    e = tracker.energy_terms(shifted, alpha, batch, skeleton, sog, ["joint"], slack_mm=15.0)["joint"]
    assert float(e.max()) == 0.0


def test_lim_is_zero_on_true_poses_and_pulls_into_the_limits(hand, train_frames):
    skeleton, sog = hand
    ds, batch = train_frames
    theta, alpha = _truth(ds, skeleton)
    assert float(skeleton.limit_energy(theta).max()) == 0.0
    bent = theta.clone()
    bent[:, DOF["index_pip_flex"]] = math.radians(150)  # beyond the 110 deg limit
    fit = tracker.fit_frames(batch, skeleton, sog, bent, alpha, {"lim": 1.0}, iterations=100)
    assert float(fit.theta[:, DOF["index_pip_flex"]].max()) < math.radians(110) + 0.05  # Adam hovers by ~lr


def test_bone_is_minimal_at_the_mean_and_pulls_back(hand, train_frames):
    skeleton, sog = hand
    ds, batch = train_frames
    theta, _ = _truth(ds, skeleton)
    alpha = torch.full((len(ds), skeleton.bone_pca.n_components), 0.5, dtype=D)
    fit = tracker.fit_frames(batch, skeleton, sog, theta, alpha, {"bone": 1.0}, iterations=100)
    assert float(fit.alpha.abs().max()) < 0.05
    # the training subject is the mean hand: its true bone prior is ~0
    _, alpha_true = _truth(ds, skeleton)
    assert float(losses.e_bone(alpha_true).max()) < 0.1  # (a random N(0, I) hand: ~8)


def test_calibration_puts_the_data_terms_on_one_scale(hand, train_frames):
    """A.1's procedure on the single-frame tracker: weighted E_joint, E_lim and the drop of E_dissim at the
    perturbed starts are within a factor of 10 of each other."""
    skeleton, sog = hand
    ds, batch = train_frames
    theta, alpha = _truth(ds, skeleton)
    cal = tracker.calibrate(batch, skeleton, sog, theta, alpha, W)
    sizes = [cal["start"]["joint"], cal["start"]["lim"], cal["start"]["dissim"] - cal["truth"]["dissim"]]
    assert min(sizes) > 0 and max(sizes) / min(sizes) < 10.0, cal
