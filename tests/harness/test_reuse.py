"""Reuse never returns a stale row: the reuse key follows the code, the data generators and the config.

The code fingerprint is tested on a temporary copy of the package (a changed loss constant or generator version
changes it; a comment, a docstring or a bookkeeping module does not), and end to end on a temporary copy of the
toy paper (a changed constant recomputes the row, no change reuses it, and ``--dry-run`` says why).
"""

from __future__ import annotations

import importlib
import re
import shutil
import sys
import tempfile
from pathlib import Path

import pytest
from mlflow import MlflowClient

from hands import registry
from hands.cli import main
from hands.harness.project import Project, code_fingerprint

SRC = Path(__file__).resolve().parents[2] / "src"
TOY = Path(__file__).resolve().parents[1] / "toy"
MODELLOSS = "hands.papers.modelloss.experiment:run_row"


def _module_file(root: Path, module: str) -> Path:
    base = root.joinpath(*module.split("."))
    return base.with_suffix(".py") if base.with_suffix(".py").exists() else base / "__init__.py"


@pytest.fixture
def src_copy(tmp_path):
    dst = tmp_path / "src"
    shutil.copytree(SRC / "hands", dst / "hands", ignore=shutil.ignore_patterns("__pycache__", "assets"))
    return dst


def test_code_fingerprint_follows_the_code_that_computes_the_row(src_copy):
    here = code_fingerprint(MODELLOSS)
    copy = code_fingerprint(MODELLOSS, [str(src_copy)])
    assert copy.digest == here.digest  # another checkout path, same code: same fingerprint
    assert {"hands.papers.modelloss.losses", "hands.models.lbs", "hands.harness.context"} <= set(copy.modules)
    assert not {"hands.cli", "hands.registry", "hands.harness.runner", "hands.harness.tables"} & set(copy.modules)

    def edited(module: str, edit) -> str:
        path = _module_file(src_copy, module)
        original = path.read_text()
        path.write_text(edit(original))
        try:
            return code_fingerprint(MODELLOSS, [str(src_copy)]).digest
        finally:
            path.write_text(original)

    losses = "hands.papers.modelloss.losses"
    number = re.compile(r"(?m)^(\s*\w+\s*(?::\s*float)?\s*=\s*)(\d+\.\d+)")
    assert number.search(_module_file(src_copy, losses).read_text()), "no float constant in the losses to change"
    assert edited(losses, lambda t: number.sub(lambda m: m[1] + str(float(m[2]) * 2 + 1), t, count=1)) != here.digest
    assert edited(losses, lambda t: t + "\n# a comment changes nothing\n") == here.digest
    assert edited(losses, lambda t: t.replace('"""', '"""Edited docstring. ', 1)) == here.digest
    assert edited("hands.cli", lambda t: t + "\nX = 1\n") == here.digest  # bookkeeping, not computing
    assert edited("hands.models.lbs", lambda t: t + "\nX = 1\n") != here.digest  # lazily imported by name

    # a generator version is part of the code fingerprint and of the data fingerprint's generator list
    assert copy.generator_versions, "the chapter-4 code uses no versioned data generator"
    module, version = next(iter(copy.generator_versions.items()))
    path = _module_file(src_copy, module)
    text = path.read_text()
    path.write_text(text.replace(f'GENERATOR_VERSION = "{version}"', f'GENERATOR_VERSION = "{version}-bumped"'))
    bumped = code_fingerprint(MODELLOSS, [str(src_copy)])
    assert bumped.digest != here.digest and bumped.generator_versions[module] == f"{version}-bumped"


@pytest.fixture
def toy_copy(tmp_path, monkeypatch):
    """The toy paper as a temporary module ``toy_edit`` registered under the name ``toy``; yields its file."""
    folder = tmp_path / "mods"
    folder.mkdir()
    path = folder / "toy_edit.py"
    path.write_text((TOY / "toy_paper.py").read_text().replace('"toy_paper:', '"toy_edit:'))
    monkeypatch.syspath_prepend(str(folder))
    module = importlib.import_module("toy_edit")
    original = registry.papers()["toy"]
    registry.register(module.PAPER)
    yield path
    registry.register(original)
    sys.modules.pop("toy_edit", None)


def _origins(project_dir) -> list[str]:
    client = MlflowClient(Project(project_dir).default_tracking_uri)
    exp = client.get_experiment_by_name("hands/toy")
    runs = client.search_runs([exp.experiment_id], filter_string="tags.`hands.kind` = 'row'", max_results=100)
    return sorted(r.data.tags["hands.origin"] for r in runs)


def test_changed_constant_recomputes_unchanged_code_reuses(toy_project, toy_copy, capsys):
    args = ["reproduce", "T.1", "--profile", "tiny", "--rows", "^Full$", "--root", str(toy_project)]
    assert main(args) == 0
    assert main(args) == 0
    assert _origins(toy_project) == ["computed", "reused"]
    capsys.readouterr()
    assert main([*args, "--dry-run"]) == 0
    out = capsys.readouterr().err
    assert re.search(r"reuse run \w+ \(computed at commit \S+", out), out
    md = (toy_project / "tables" / "tiny" / "table-T.1.md").read_text()
    assert re.search(r"Full · 0 · `\w+` · reused \(from `\w+`\) · computed at `[^`]+` on \d{4}-\d\d-\d\d", md), md

    toy_copy.write_text(toy_copy.read_text().replace("LOSS_SCALE = 1.0", "LOSS_SCALE = 2.0"))
    assert main([*args, "--dry-run"]) == 0
    assert re.search(r"compute: code changed since run \w+", capsys.readouterr().err)
    assert main(args) == 0
    assert _origins(toy_project) == ["computed", "computed", "reused"]

    toy_copy.write_text(toy_copy.read_text().replace('GENERATOR_VERSION = "toy-1"', 'GENERATOR_VERSION = "toy-2"'))
    capsys.readouterr()
    assert main([*args, "--dry-run"]) == 0
    assert re.search(r"compute: code and data changed since run \w+", capsys.readouterr().err)
    assert main(args) == 0
    client = MlflowClient(Project(toy_project).default_tracking_uri)
    exp = client.get_experiment_by_name("hands/toy")
    newest = client.search_runs([exp.experiment_id], "tags.`hands.origin` = 'computed'", max_results=1)[0]
    assert '"toy_edit": "toy-2"' in newest.data.tags["hands.generator_versions"]
    assert newest.data.tags["hands.data_fingerprint"].startswith("synthetic-")


def test_dry_run_explains_each_row(toy_project, capsys):
    args = ["reproduce", "T.1", "--profile", "tiny", "--root", str(toy_project)]
    assert main([*args, "--dry-run"]) == 0
    assert capsys.readouterr().err.count("compute: no earlier run") == 3
    assert main([*args, "--rows", "^Full$"]) == 0
    capsys.readouterr()
    assert main([*args, "--dry-run", "--set", "data.noise=0.2"]) == 0
    out = capsys.readouterr().err
    assert out.count("compute: no earlier run") == 3  # another config is another row
    assert main([*args, "--dry-run", "--force"]) == 0
    assert capsys.readouterr().err.count("compute: --force") == 3


def test_reused_rows_leave_no_temporary_folders(toy_project, tmp_path, monkeypatch):
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    args = ["reproduce", "T.1", "--profile", "tiny", "--root", str(toy_project)]
    assert main(args) == 0
    assert main(args) == 0  # three reused rows, their curves downloaded for the figures
    assert (toy_project / "tables" / "tiny" / "table-T.1-fig2-loss.png").exists()
    assert main(["tables", "T.1", "--root", str(toy_project)]) == 0
    assert sorted(p.name for p in scratch.iterdir() if p.name.startswith("hands-")) == []


def test_copied_or_moved_project_keeps_its_artifacts_to_itself(toy_project, tmp_path):
    orig, copy, moved = tmp_path / "orig", tmp_path / "copy", tmp_path / "moved"
    shutil.copytree(toy_project / "experiments", orig / "experiments")
    args = ["reproduce", "T.1", "--profile", "tiny", "--rows", "^(Full|Small)$"]
    assert main([*args, "--root", str(orig)]) == 0
    shutil.copytree(orig, copy)
    shutil.copytree(orig, moved)
    before = sorted(p for p in (orig / ".hands" / "artifacts").rglob("*"))

    assert main([*args, "--root", str(copy), "--force", "--rows", "^Full$"]) == 0
    assert sorted(p for p in (orig / ".hands" / "artifacts").rglob("*")) == before
    client = MlflowClient(Project(copy).default_tracking_uri)
    exp = client.get_experiment_by_name("hands/toy")
    assert exp.artifact_location.startswith((copy / ".hands" / "artifacts").resolve().as_uri())
    runs = client.search_runs([exp.experiment_id], max_results=100)
    assert all(r.info.artifact_uri.startswith((copy / ".hands").resolve().as_uri()) for r in runs)

    shutil.rmtree(orig)  # the original is gone: the moved project reads its own artifacts
    assert main([*args, "--root", str(moved)]) == 0  # both rows reused, curves read from moved/.hands
    assert (moved / "tables" / "tiny" / "table-T.1-fig2-loss.png").exists()
    assert not orig.exists()
