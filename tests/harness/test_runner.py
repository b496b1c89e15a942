"""The harness end to end on the toy paper: real Lightning training, a real SQLite MLflow store in a tmp dir."""

from __future__ import annotations

import json

import pytest
from mlflow import MlflowClient

from hands.cli import main
from hands.harness.project import Project


def runs(project_dir, **tags):
    client = MlflowClient(Project(project_dir).default_tracking_uri)
    exp = client.get_experiment_by_name("hands/toy")
    flt = " and ".join(f"tags.`{k}` = '{v}'" for k, v in tags.items())
    return client.search_runs([exp.experiment_id], filter_string=flt, max_results=1000)


def reproduce(project_dir, *args):
    return main(["reproduce", "T.1", "--profile", "tiny", "--root", str(project_dir), *args])


def test_end_to_end_parent_children_params_tags_artifacts(toy_project):
    assert reproduce(toy_project) == 0
    md = (toy_project / "tables" / "tiny" / "table-T.1.md").read_text()
    assert "| Full |" in md and "## Claims" in md and "![loss](table-T.1-fig2-loss.png)" in md
    assert (toy_project / "tables" / "tiny" / "table-T.1-fig1-bars.png").stat().st_size > 1000
    summary = json.loads((toy_project / "tables" / "tiny" / "table-T.1.json").read_text())
    assert summary["profile"] == "tiny" and len(summary["claims"]) == 5

    parents = runs(toy_project, **{"hands.kind": "table"})
    assert len(parents) == 1
    parent = parents[0]
    assert parent.info.status == "FINISHED"
    for tag in (
        "hands.git_commit",
        "hands.git_dirty",
        "hands.spec_hash",
        "hands.profile",
        "hands.hand_model_id",
        "hands.versions",
        "hands.command",
    ):
        assert tag in parent.data.tags, tag
    client = MlflowClient(Project(toy_project).default_tracking_uri)
    artifacts = {a.path for a in client.list_artifacts(parent.info.run_id, "table")}
    assert {
        "table/table-T.1.md",
        "table/table-T.1.csv",
        "table/table-T.1.json",
        "table/table-T.1-fig1-bars.png",
    } <= artifacts

    children = runs(toy_project, **{"hands.kind": "row"})
    assert sorted(c.data.tags["hands.row"] for c in children) == ["Full", "Slow lr", "Small"]
    for child in children:
        assert child.data.tags["mlflow.parentRunId"] == parent.info.run_id
        assert child.info.status == "FINISHED"
        assert child.data.tags["hands.complete"] == "true"
        for tag in ("hands.config_hash", "hands.data_fingerprint", "hands.git_commit", "hands.spec_hash", "hands.seed"):
            assert tag in child.data.tags
        assert child.data.params["train.epochs"] == "2"  # the tiny profile's override, in the resolved config
        assert {"mse", "mae", "train_loss"} <= set(child.data.metrics)
        assert [a.path for a in client.list_artifacts(child.info.run_id, "curves")] == ["curves/loss.json"]
    small = next(c for c in children if c.data.tags["hands.row"] == "Small")
    assert small.data.params["model.hidden"] == "2"


def test_resume_reuses_and_force_recomputes(toy_project):
    assert reproduce(toy_project) == 0
    first = (toy_project / "tables" / "tiny" / "table-T.1.csv").read_text()
    assert reproduce(toy_project) == 0
    assert len(runs(toy_project, **{"hands.origin": "computed"})) == 3
    reused = runs(toy_project, **{"hands.origin": "reused"})
    assert len(reused) == 3 and all(r.data.tags["hands.reused_from"] for r in reused)
    assert (toy_project / "tables" / "tiny" / "table-T.1.csv").read_text() == first
    assert reproduce(toy_project, "--force", "--rows", "^Small$") == 0
    assert len(runs(toy_project, **{"hands.origin": "computed"})) == 4
    assert len(runs(toy_project, **{"hands.kind": "table"})) == 3


def test_rows_filter_and_set_change_the_config_hash(toy_project):
    assert reproduce(toy_project, "--rows", "Full") == 0
    assert [r.data.tags["hands.row"] for r in runs(toy_project, **{"hands.origin": "computed"})] == ["Full"]
    md = (toy_project / "tables" / "tiny" / "table-T.1.md").read_text()
    assert "| Small | n/a |" in md  # not selected and never run: shown, not invented
    assert reproduce(toy_project, "--rows", "Full", "--set", "train.lr=0.02") == 0
    computed = runs(toy_project, **{"hands.origin": "computed"})
    assert len(computed) == 2
    assert {c.data.params["train.lr"] for c in computed} == {"0.05", "0.02"}


def test_a_metric_returned_as_none_is_na_not_a_failure(toy_project, capsys):
    """``None`` = undefined for this row (e.g. a 2-D-only method has no 3-D error): the row finishes, the cell reads
    n/a and a claim on it cannot be checked; NaN stays an error (test_failure_isolation)."""
    spec = toy_project / "experiments" / "table-T.1.yaml"
    text = spec.read_text().replace(
        "  - name: Slow lr\n    overrides:\n      train: {lr: 0.001}",
        "  - name: Slow lr\n    overrides:\n      train: {lr: 0.001}\n      fail: {no_mae: true}",
    )
    spec.write_text(text)
    assert reproduce(toy_project) == 0
    run = runs(toy_project, **{"hands.row": "Slow lr"})[0]
    assert run.info.status == "FINISHED" and "mae" not in run.data.metrics and "mse" in run.data.metrics
    md = (toy_project / "tables" / "tiny" / "table-T.1.md").read_text()
    line = next(x for x in md.splitlines() if x.startswith("| Slow lr |"))
    assert "n/a" in line and "failed" not in line


def test_failure_isolation(toy_project, capsys):
    spec = toy_project / "experiments" / "table-T.1.yaml"
    text = spec.read_text().replace(
        "  - name: Slow lr\n    overrides:\n      train: {lr: 0.001}",
        "  - name: Slow lr\n    overrides:\n      train: {lr: 0.001}\n      fail: {nan: true}",
    )
    spec.write_text(text)
    assert reproduce(toy_project) == 1
    err = capsys.readouterr().err
    assert "failed rows" in err and "T.1/Slow lr (seed 0): FloatingPointError: loss is nan" in err
    failed = runs(toy_project, **{"hands.row": "Slow lr"})[0]
    assert failed.info.status == "FAILED"
    assert failed.data.tags["hands.error"].startswith("FloatingPointError")
    md = (toy_project / "tables" / "tiny" / "table-T.1.md").read_text()
    assert "| Slow lr | failed |" in md and "## Failed rows" in md
    assert "| ? |" in md  # the claims that need the failed row cannot be checked
    assert "| ✓ | Full has the lowest MSE" not in md  # best-of needs every row
    # the failed row is retried on the next run; the finished rows are reused
    assert reproduce(toy_project) == 1
    assert len(runs(toy_project, **{"hands.row": "Slow lr", "hands.origin": "computed"})) == 2
    assert len(runs(toy_project, **{"hands.row": "Full", "hands.origin": "computed"})) == 1


def test_raising_row_is_recorded(toy_project):
    spec = toy_project / "experiments" / "table-T.1.yaml"
    spec.write_text(spec.read_text().replace("      model.hidden: 2", "      model.hidden: 2\n      fail.raise: true"))
    assert reproduce(toy_project) == 1
    failed = runs(toy_project, **{"hands.row": "Small"})[0]
    assert failed.data.tags["hands.error"] == "ValueError: bad data: this row was asked to fail"
    client = MlflowClient(Project(toy_project).default_tracking_uri)
    assert [a.path for a in client.list_artifacts(failed.info.run_id)] == ["error.txt"]


def test_determinism_identical_csv(tmp_path, toy_project):
    import shutil

    other = tmp_path / "other"
    shutil.copytree(toy_project / "experiments", other / "experiments")
    assert reproduce(toy_project) == 0
    assert reproduce(other) == 0
    a = (toy_project / "tables" / "tiny" / "table-T.1.csv").read_text()
    b = (other / "tables" / "tiny" / "table-T.1.csv").read_text()
    assert a == b
    assert "0." in a


def test_tables_rerender_from_store(toy_project, capsys):
    assert reproduce(toy_project) == 0
    csv = (toy_project / "tables" / "tiny" / "table-T.1.csv").read_text()
    md = (toy_project / "tables" / "tiny" / "table-T.1.md").read_text()
    for f in (toy_project / "tables" / "tiny").iterdir():
        f.unlink()
    assert main(["tables", "T.1", "--root", str(toy_project)]) == 0
    assert "table T.1 (tiny): re-rendered tables/tiny/table-T.1.md from " in capsys.readouterr().err.replace(
        str(toy_project) + "/", ""
    )
    assert (toy_project / "tables" / "tiny" / "table-T.1.csv").read_text() == csv
    again = (toy_project / "tables" / "tiny" / "table-T.1.md").read_text()
    assert again.split("## Provenance")[0] == md.split("## Provenance")[0]
    assert (toy_project / "tables" / "tiny" / "table-T.1-fig2-loss.png").exists()


def test_dry_run_runs_nothing(toy_project, capsys):
    assert reproduce(toy_project, "--dry-run") == 0
    out = capsys.readouterr().err
    assert "3 to compute, 0 to reuse" in out
    assert not (toy_project / ".hands" / "mlflow.db").exists()
    assert reproduce(toy_project) == 0
    capsys.readouterr()
    assert reproduce(toy_project, "--dry-run") == 0
    assert "0 to compute, 3 to reuse" in capsys.readouterr().err


def test_seeds_option_aggregates_mean_and_std(toy_project):
    assert reproduce(toy_project, "--seeds", "2", "--rows", "Full") == 0
    data = json.loads((toy_project / "tables" / "tiny" / "table-T.1.json").read_text())
    full = next(r for r in data["rows"] if r["name"] == "Full")["cells"]["MSE"]
    assert len(full["values"]) == 2 and full["values"][0] != full["values"][1]
    assert full["mean"] == pytest.approx(sum(full["values"]) / 2)
    assert full["std"] > 0
    assert " ± " in (toy_project / "tables" / "tiny" / "table-T.1.md").read_text()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--set", "train.lr=yes"], "--set train.lr: expected a number, got 'yes'"),
        (["--set", "train.lrr=1"], "--set train.lrr: unknown key"),
        (["--set", "oops"], "--set oops: expected key=value"),
        (["--rows", "("], "--rows '(': invalid regular expression"),
        (["--rows", "Nothing"], "--rows 'Nothing' matches no row of table T.1"),
        (["--data", "/no/such/dir"], "/no/such/dir: no such data folder"),
        (["--hand-model", "/no/such/MANO_RIGHT.pkl"], "/no/such/MANO_RIGHT.pkl: no such hand model file"),
        (["--seeds", "0"], "--seeds 0: must be between 1 and 100"),
        (["--seeds", "1000000000000"], "--seeds 1000000000000: must be between 1 and 100"),
        (["--set", "train.lr=-1"], "--set train.lr: must be > 0, got -1 (table T.1)"),
        (["--set", "train.epochs=0", "--dry-run"], "--set train.epochs: must be >= 1, got 0 (table T.1)"),
    ],
)
def test_bad_options_exit_2_one_line(toy_project, capsys, args, message):
    assert reproduce(toy_project, *args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err, err
    assert not (toy_project / ".hands" / "mlflow.db").exists()


def test_unknown_and_unspecified_tables(toy_project, capsys):
    assert main(["reproduce", "9.9", "--root", str(toy_project)]) == 2
    assert "unknown table '9.9'" in capsys.readouterr().err
    assert main(["reproduce", "5.2", "--root", str(toy_project)]) == 2
    assert "table 5.2 has no spec yet" in capsys.readouterr().err


def test_trainer_settings_pass_through(toy_project):
    # an invalid accelerator reaches Lightning, which refuses it: the row fails with Lightning's reason
    assert reproduce(toy_project, "--rows", "Full", "--set", "trainer.accelerator=nonsense") == 1
    run = runs(toy_project, **{"hands.row": "Full"})[0]
    assert run.data.params["trainer.accelerator"] == "nonsense"
    assert "nonsense" in run.data.tags["hands.error"]


def test_bad_input_inside_a_row_stops_with_one_line(toy_project, capsys):
    spec = toy_project / "experiments" / "table-T.1.yaml"
    spec.write_text(
        spec.read_text().replace("      model.hidden: 2", "      model.hidden: 2\n      fail.bad_input: true")
    )
    assert reproduce(toy_project) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err == "hands: data/train.csv: truncated file (expected 96 rows, got 3)"
    small = runs(toy_project, **{"hands.row": "Small"})[0]
    assert small.info.status == "FAILED" and "truncated" in small.data.tags["hands.error"]
    assert runs(toy_project, **{"hands.kind": "table"})[0].info.status == "FAILED"
    assert runs(toy_project, **{"hands.row": "Full"})[0].data.tags["hands.complete"] == "true"  # nothing lost


def test_plain_progress_lines_when_not_a_terminal(toy_project, capsys):
    assert reproduce(toy_project) == 0
    assert "[3/3] table T.1 · Slow lr · seed 0: computed" in capsys.readouterr().err
    assert reproduce(toy_project) == 0
    assert "[1/3] table T.1 · Full · seed 0: reused" in capsys.readouterr().err


def test_tiny_run_leaves_committed_tables_alone_and_shows_no_project_path(toy_project, capsys):
    """tables/ holds the full profile: a tiny reproduction used to overwrite it (and wrote the absolute store path)."""
    committed = toy_project / "tables" / "table-T.1.md"
    committed.parent.mkdir()
    committed.write_text("# the full table\n")
    assert reproduce(toy_project) == 0
    assert committed.read_text() == "# the full table\n"
    out = toy_project / "tables" / "tiny" / "table-T.1.md"
    assert "table T.1 (tiny): " in capsys.readouterr().err
    for path in (out, out.with_suffix(".json")):
        assert str(toy_project) not in path.read_text(), path
    assert "- tracking uri: `sqlite:///.hands/mlflow.db`" in out.read_text()
    assert main(["list", "--root", str(toy_project)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("T.1"))
    assert " tiny · 1 seed · " in line


def test_parent_run_description_is_the_table_and_experiment_opens_on_runs(toy_project):
    assert reproduce(toy_project) == 0
    client = MlflowClient(Project(toy_project).default_tracking_uri)
    exp = client.get_experiment_by_name("hands/toy")
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development"
    parent = runs(toy_project, **{"hands.kind": "table"})[0]
    note = parent.data.tags["mlflow.note.content"]
    assert note == (toy_project / "tables" / "tiny" / "table-T.1.md").read_text()
    assert note.startswith("# Table T.1") and "## Claims" in note
    # an experiment created before the tag existed gets it on the next reproduction
    client.delete_experiment_tag(exp.experiment_id, "mlflow.experimentKind")
    assert reproduce(toy_project) == 0
    assert client.get_experiment(exp.experiment_id).tags["mlflow.experimentKind"] == "custom_model_development"


def test_long_table_note_is_cut_to_mlflow_limit(tmp_path):
    from hands.harness.tracking import NOTE_LIMIT, Tracker

    tracker = Tracker(f"sqlite:///{tmp_path / 'db.sqlite'}", tmp_path / "art")
    run_id = tracker.create_run("hands/x", "r", {})
    tracker.set_note(run_id, "# Table\n" + "| a | b |\n" * 2000)
    note = tracker.run(run_id).data.tags["mlflow.note.content"]
    assert len(note) <= NOTE_LIMIT and note.startswith("# Table\n| a | b |") and "size limit" in note
