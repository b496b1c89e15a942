"""Chapter 6 end to end: ``--data`` on an InterHand2.6M-format folder the test writes, and its bad-input errors.

The four tables' tiny reproductions on synthetic data run in ``tests/harness/test_experiments.py``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from hands.cli import main

REPO = Path(__file__).resolve().parents[2]


def _project(root: Path, tables: tuple[str, ...] = ("6.2",)) -> Path:
    (root / "experiments").mkdir(parents=True)
    for t in tables:
        shutil.copy(REPO / "experiments" / f"table-{t}.yaml", root / "experiments")
    return root


@pytest.fixture(scope="module")
def interhand_folder(tmp_path_factory):
    """Synthetic train and test crops written in InterHand2.6M's published layout."""
    from hands.papers.handflow.interhand import write_interhand_fixture
    from hands.papers.handflow.synthetic import make_frames

    root = tmp_path_factory.mktemp("ih")
    cfg = {"image_px": 32, "n_train_sequences": 1, "n_test_sequences": 1, "frames_per_sequence": 2, "n_views": 2}
    sets = make_frames(cfg, "builtin", root / "cache", 0)
    write_interhand_fixture(root / "InterHand2.6M", sets["train"], split="train")
    write_interhand_fixture(root / "InterHand2.6M", sets["test"], split="test")
    return root / "InterHand2.6M"


def test_interhand_format_data_runs_the_method(interhand_folder, tmp_path):
    root = _project(tmp_path / "proj")
    code = main(
        ["reproduce", "6.2", "--profile", "tiny", "--root", str(root), "--data", str(interhand_folder),
         "--rows", "^(HandFlowNet|Deterministic MLP head.*)$"]
    )  # fmt: skip
    assert code == 0
    folder = root / "tables" / "tiny"
    path = next(p for p in (folder / "table-6.2.json", folder / "table-6.2.partial.json") if p.exists())
    rows = {r["name"]: r for r in json.loads(path.read_text())["rows"]}
    flow = rows["HandFlowNet"]
    assert flow["status"] == "ok"
    assert flow["cells"]["Global"]["mean"] is not None and flow["cells"]["Mean std"]["mean"] > 0
    det = rows["Deterministic MLP head (Fan et al. stand-in)"]
    assert det["cells"]["Mean std"]["mean"] == 0.0  # a Dirac distribution


def test_a_corrupt_interhand_file_is_one_line_and_exit_2(interhand_folder, tmp_path, capsys):
    broken = tmp_path / "broken"
    shutil.copytree(interhand_folder, broken)
    camera = next(broken.rglob("*_camera.json"))
    camera.write_text("{ not json")
    root = _project(tmp_path / "proj")
    code = main(["reproduce", "6.2", "--profile", "tiny", "--root", str(root), "--data", str(broken)])
    err = capsys.readouterr().err
    messages = [line for line in err.splitlines() if line.startswith("hands:")]  # besides the (transient) progress
    assert code == 2 and "Traceback" not in err
    assert len(messages) == 1 and camera.name in messages[0] and "not valid JSON" in messages[0], err
