"""Tests for the keypoint orders, trees, bones and subsets (hands.models.keypoints), their one home."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch

from hands.models import keypoints as kp

SRC = Path(__file__).resolve().parents[2] / "src" / "hands"


def test_trees_are_the_hand_and_manos_native_order():
    assert kp.KEYPOINT_PARENTS == (-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19)
    assert kp.MANO16_PARENTS == (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14)
    assert kp.BONES == tuple((p, c) for c, p in enumerate(kp.KEYPOINT_PARENTS) if p >= 0)
    # the two trees are one: a MANO joint's parent is its keypoint's parent
    for j, k in enumerate(kp.MANO16_FROM_KP21[1:], start=1):
        assert kp.MANO16_FROM_KP21[kp.MANO16_PARENTS[j]] == kp.KEYPOINT_PARENTS[k]
    assert [kp.MANO16_NAMES[j] for j in kp.FINGER_FIRST_MANO_JOINT] == [f"{f}_1" for f in kp.FINGERS]
    assert [kp.MANO16_NAMES[j] for j in kp.FINGER_LAST_MANO_JOINT] == [f"{f}_3" for f in kp.FINGERS]


def test_subsets_of_figure_4_4():
    assert kp.LAB_6 == (0, 4, 8, 12, 16, 20) and len(kp.UNLAB_15) == 15
    assert sorted(kp.LAB_6 + kp.UNLAB_15) == list(kp.ALL_21)
    assert set(kp.KEYPOINT_SUBSETS) == {"Lab-6", "Unlab-15", "All-21", "Match-11"}


def test_match_11_is_what_nyus_evaluation_points_name():
    from hands.data.nyu import MATCH_11_NYU, NYU_TO_21

    assert kp.MATCH_11 == tuple(sorted(int(np.flatnonzero(NYU_TO_21[:, j])[0]) for j in MATCH_11_NYU))


def test_bone_lengths_numpy_and_torch_agree_and_differentiate():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(4, 21, 3))
    want = np.stack([[np.linalg.norm(p[c] - p[q]) for q, c in kp.BONES] for p in pts])
    np.testing.assert_allclose(kp.bone_lengths(pts), want, rtol=1e-12)
    t = torch.tensor(pts, requires_grad=True)
    got = kp.bone_lengths(t)
    np.testing.assert_allclose(got.detach().numpy(), want, rtol=1e-12)
    got.sum().backward()
    assert torch.isfinite(t.grad).all()
    assert kp.bone_lengths(np.array([[0, 0, 0], [0.03, 0.04, 0.0]]), parents=[-1, 0])[0] == pytest.approx(0.05)
    with pytest.raises(ValueError, match=r"\(\.\.\., 21, 3\)"):
        kp.bone_lengths(np.zeros((20, 3)))


def test_every_layer_uses_these_very_objects():
    from hands import metrics
    from hands.data import nyu
    from hands.models import skeleton
    from hands.models.builtin import skeleton as builtin_skeleton
    from hands.papers.modelloss import batches, evaluate, synthetic

    assert metrics.KEYPOINT_PARENTS is kp.KEYPOINT_PARENTS and metrics.bone_lengths is kp.bone_lengths
    assert nyu.LAB_6 is kp.LAB_6 and nyu.MATCH_11 is kp.MATCH_11 and nyu.KEYPOINT_SUBSETS is kp.KEYPOINT_SUBSETS
    assert synthetic.LAB_6 is kp.LAB_6 and batches.LAB_6 is kp.LAB_6
    assert skeleton.N_BONES == kp.N_BONES and not hasattr(skeleton, "bone_lengths_from_keypoints")
    assert tuple(builtin_skeleton.PARENTS) == kp.MANO16_PARENTS
    assert builtin_skeleton.FINGER_ROOTS is kp.FINGER_FIRST_MANO_JOINT
    assert {k: v for k, v in evaluate.SUBSETS.items()} == {
        "unlab15_mm": kp.UNLAB_15, "lab6_mm": kp.LAB_6, "all21_mm": kp.ALL_21, "match11_mm": kp.MATCH_11,
    }  # fmt: skip


# literal tables that may stand only in keypoints.py (whitespace-insensitive, brackets of any kind)
_FACTS = {
    "21-keypoint parents": r"-1,0,1,2,3,0,5,6,7,0",
    "MANO parents": r"-1,0,1,2,0,4,5,0,7,8",
    "Lab-6": r"[(\[]0,4,8,12,16,20[)\]]",
    "Match-11": r"2,3,4,6,8,10,12,14,16,18,20",
}


def test_no_other_module_spells_out_a_keypoint_table():
    offenders = []
    for path in sorted(SRC.rglob("*.py")):
        if path.name == "keypoints.py" and path.parent.name == "models":
            continue
        text = re.sub(r"\s+", "", path.read_text())
        offenders += [f"{path.relative_to(SRC)}: {name}" for name, rx in _FACTS.items() if re.search(rx, text)]
    assert not offenders, offenders
