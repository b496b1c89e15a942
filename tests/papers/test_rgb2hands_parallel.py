"""TrackerPool: sequences tracked by worker processes give what track_sequences gives on the same shares."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hands.data.motion import MotionConfig, default_camera, generate_motion
from hands.models.two_hands import TwoHandModel
from hands.papers.rgb2hands import fitter as F
from hands.papers.rgb2hands.parallel import TrackerPool, split_sequences

PX = 32


def test_split_sequences_balances_frames_longest_first():
    assert split_sequences([5, 5, 5, 5], 2) == [[0, 2], [1, 3]]
    assert split_sequences([9, 1, 1, 1, 5], 2) == [[0], [1, 2, 3, 4]]  # 9 vs 1 + 1 + 1 + 5 = 8
    assert split_sequences([3], 4) == [[0]]  # idle workers are left out
    assert split_sequences([], 2) == []
    shares = split_sequences(list(range(1, 12)), 3)
    assert sorted(i for s in shares for i in s) == list(range(11))
    with pytest.raises(ValueError, match="workers must be >= 1"):
        split_sequences([1], 0)


def _data(model, n_seq: int, n_frames: list[int]):
    cam = default_camera().resized(PX, PX)
    outs, inits = [], []
    for s in range(n_seq):
        mo = generate_motion(s, MotionConfig(regime="tzionas", n_frames=max(n_frames[s], 2)))
        n = n_frames[s]
        outs.append(F.observation_arrays_from_truth(mo.vertices[:n], mo.keypoints[:n], cam.K, PX, PX, model))
        inits.append(np.concatenate([mo.betas, mo.pose[0], mo.global_orient[0], mo.transl[0]], -1).reshape(-1))
    return cam, outs, inits


def test_pool_results_equal_track_sequences_on_each_share():
    torch.set_num_threads(1)
    model = TwoHandModel(dtype=torch.float32)
    cfg = F.FitterConfig(iterations=4, fit_vertices=60, boundary_vertices=8)
    cam, outs, inits = _data(model, 3, [3, 2, 2])
    tracker = F.Tracker(model, cfg)
    faces_before = [f.copy() for f in tracker.faces]
    with TrackerPool(model, cfg, workers=2) as pool:
        got = pool.track(outs, cam.K, inits=inits)
        with pytest.raises(ValueError, match="2 inits for 3 sequences"):
            pool.track(outs, cam.K, inits=inits[:2])
    # handing the model to the workers leaves the caller's arrays (numpy views of its tensors) intact
    assert all(np.array_equal(a, b) for a, b in zip(faces_before, tracker.faces, strict=True))
    shares = split_sequences([3, 2, 2], 2)
    assert shares == [[0], [1, 2]]
    for share in shares:
        want = F.track_sequences([outs[i] for i in share], cam.K, cfg, model, inits=[inits[i] for i in share])
        for i, w in zip(share, want, strict=True):
            assert got[i].keypoints3d.shape == (len(outs[i]["seg_prob"]), 2, 21, 3)
            np.testing.assert_allclose(got[i].keypoints3d, w.keypoints3d, atol=1e-6, rtol=0)
            np.testing.assert_allclose(got[i].energy, w.energy, rtol=1e-4, atol=1e-6)
