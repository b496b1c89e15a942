"""The chapter-4 paper through the harness: NYU-format user data (--data), bad data, and the evaluation helpers."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from hands.cli import main

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def nyu_root(tmp_path_factory):
    from hands.data.nyu import write_nyu_fixture
    from hands.papers.modelloss import synthetic as sd

    root = tmp_path_factory.mktemp("nyu")
    for split, n in (("train", 8), ("test", 6)):
        depth, joints = sd.nyu_format_frames(n, seed=3, split=split)
        write_nyu_fixture(root, depth, joints, split=split)
    return root


def _project(tmp_path: Path) -> Path:
    (tmp_path / "experiments").mkdir(parents=True)
    shutil.copy(REPO / "experiments" / "table-4.1.yaml", tmp_path / "experiments")
    return tmp_path


def test_reproduce_on_nyu_format_data(tmp_path, nyu_root):
    from mlflow import MlflowClient

    from hands.harness.project import Project

    project = _project(tmp_path / "p")
    code = main(
        ["reproduce", "4.1", "--profile", "tiny", "--rows", "^Full$", "--data", str(nyu_root), "--root", str(project)]
    )
    assert code == 0
    client = MlflowClient(Project(project).default_tracking_uri)
    exp = client.get_experiment_by_name("hands/modelloss")
    row = client.search_runs([exp.experiment_id], filter_string="tags.`hands.kind` = 'row'")[0]
    assert row.data.tags["hands.data_fingerprint"].startswith("user-")
    assert row.data.metrics["all21_mm"] > 0
    assert str(nyu_root) in (project / "tables" / "tiny" / "table-4.1.md").read_text()
    # learning curves: errors of the monitored test frames at the training steps, as curves and stepped metrics
    history = client.get_metric_history(row.info.run_id, "monitor/all21_mm")
    assert [m.step for m in history] == [1, 2] and all(m.value > 0 for m in history)
    import json

    curve = json.loads(
        Path(client.download_artifacts(row.info.run_id, "curves/learning_all21.json", str(tmp_path))).read_text()
    )
    assert curve["x"] == [1, 2] and curve["y"] == pytest.approx([m.value for m in history])


def test_corrupt_nyu_data_is_one_line(tmp_path, nyu_root, capsys):
    bad = tmp_path / "bad"
    shutil.copytree(nyu_root, bad)
    (bad / "test" / "joint_data.mat").write_bytes(b"MATLAB 5.0 MAT-file, truncated")
    project = _project(tmp_path / "p")
    code = main(
        ["reproduce", "4.1", "--profile", "tiny", "--rows", "^Full$", "--data", str(bad), "--root", str(project)]
    )
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "joint_data.mat" in err and err.startswith("hands: ")


@pytest.mark.parametrize("fault", ["zero_frames", "all_zero_joints", "symlink_loop"])
def test_nyu_input_faults_are_one_line_exit_2(tmp_path, nyu_root, capsys, fault):
    import scipy.io

    bad = tmp_path / "bad"
    shutil.copytree(nyu_root, bad)
    mat_path = bad / "test" / "joint_data.mat"
    mat = {k: v for k, v in scipy.io.loadmat(mat_path).items() if not k.startswith("__")}
    if fault == "zero_frames":
        scipy.io.savemat(mat_path, dict(mat, joint_xyz=mat["joint_xyz"][:, :0], joint_uvd=mat["joint_uvd"][:, :0]))
    elif fault == "all_zero_joints":
        scipy.io.savemat(mat_path, dict(mat, joint_xyz=0 * mat["joint_xyz"], joint_uvd=0 * mat["joint_uvd"]))
    else:
        png = bad / "test" / "depth_1_0000003.png"
        png.unlink()
        png.symlink_to(png.name)
    project = _project(tmp_path / "p")
    code = main(
        ["reproduce", "4.1", "--profile", "tiny", "--rows", "^Full$", "--data", str(bad), "--root", str(project)]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert err[-1].startswith("hands: ") and str(bad / "test") in err[-1], err
    assert "Traceback" not in "\n".join(err)


def test_bone_length_f1_and_subsets():
    from hands.papers.modelloss import evaluate as ev

    rng = np.random.default_rng(0)
    a = rng.normal(0.03, 0.0005, size=(20, 20))
    b = rng.normal(0.04, 0.0005, size=(20, 20))
    f1 = ev.bone_length_f1(np.concatenate([a, b]), np.array([1] * 20 + [2] * 20))
    assert f1 == {"f1_s1": 1.0, "f1_s2": 1.0}
    assert np.isnan(ev.bone_length_f1(a, np.ones(20))["f1_s1"])  # one subject only: not defined
    true = rng.normal(size=(5, 21, 3))
    pred = true.copy()
    pred[:, 4] += np.array([0.021, 0.0, 0.0])  # thumb tip (a Lab-6 keypoint) 21 mm off
    m, curve = ev.keypoint_metrics(pred, true, pcf_max_mm=40.0)
    assert m["lab6_mm"] == pytest.approx(21.0 / 6)
    assert m["unlab15_mm"] == pytest.approx(0.0)
    assert m["all21_mm"] == pytest.approx(1.0)
    assert curve["y"][0] == 0.0 and curve["y"][-1] == 100.0
    assert {k for k in ev.SUBSETS} == {"unlab15_mm", "lab6_mm", "all21_mm", "match11_mm"}
