"""``hands reproduce --jobs N``: N processes train the rows of one invocation, each row exactly once.

Real subprocesses on a real SQLite store (the toy paper; each row sleeps a little so both processes get rows).
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections import Counter

import pytest
from mlflow import MlflowClient

from hands.harness.project import Project
from hands.harness.spec import load_spec


def _runs(root, kind):
    client = MlflowClient(Project(root).default_tracking_uri)
    exp = client.get_experiment_by_name("hands/toy")
    return client.search_runs([exp.experiment_id], filter_string=f"tags.`hands.kind` = '{kind}'", max_results=1000)


def _reproduce(root, *extra):
    cmd = [sys.executable, "-m", "hands", "reproduce", "T.1", "--profile", "tiny", "--root", str(root), "--seeds", "2"]
    cmd += ["--set", "fail.sleep_s=1.5", *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=900)


def test_two_jobs_split_the_rows_and_train_each_once(toy_project):
    proc = _reproduce(toy_project, "--jobs", "2")
    assert proc.returncode == 0, proc.stderr
    threads = max(1, (os.cpu_count() or 1) // 2)
    assert f"2 processes train rows at once ({threads} torch thread" in proc.stderr

    rows = _runs(toy_project, "row")
    computed = [r for r in rows if r.data.tags.get("hands.origin") == "computed"]
    keys = Counter((r.data.tags["hands.row"], r.data.tags["hands.seed"]) for r in computed)
    assert sorted(keys) == [(n, s) for n in ("Full", "Slow lr", "Small") for s in ("0", "1")]
    assert set(keys.values()) == {1}  # no row trained twice
    assert all(r.info.status == "FINISHED" for r in computed)
    pids = {r.data.tags["hands.pid"] for r in computed}
    assert len(pids) == 2, "both processes trained rows"
    workers = [r for r in computed if r.data.tags.get("hands.worker") == "true"]
    assert workers and len(workers) < len(computed)
    assert {r.data.tags["hands.pid"] for r in workers} != pids  # the parent trained the others
    # one table run (the workers write none), and the table has every row, with both seeds
    tables = _runs(toy_project, "table")
    assert len(tables) == 1 and tables[0].info.status == "FINISHED"
    md = (toy_project / "tables" / "tiny" / "table-T.1.md").read_text()
    for name in ("Full", "Small", "Slow lr"):
        assert f"| {name} |" in md
    # one progress line per computed row, from whichever process trained it (the worker's go to its log)
    log = (toy_project / ".hands" / "logs" / "worker-1.log").read_text()
    lines = [x for x in (proc.stderr + log).splitlines() if ": computed in " in x]
    assert len(lines) == 6 and all(x.startswith("table T.1 · ") for x in lines), proc.stderr + log
    # the table's wall time covers the training of its rows (6 x 1.5 s of sleep over 2 processes), not only the
    # final pass that builds it from the finished runs
    import json

    provenance = json.loads((toy_project / "tables" / "tiny" / "table-T.1.json").read_text())["provenance"]
    assert provenance["wall_time_s"] >= 4.5, provenance

    # --force under --jobs: every row is recomputed exactly once more, by one of the processes
    proc = _reproduce(toy_project, "--jobs", "2", "--force")
    assert proc.returncode == 0, proc.stderr
    again = [r for r in _runs(toy_project, "row") if r.data.tags.get("hands.origin") == "computed"]
    assert len(again) == 2 * len(computed)
    assert set(Counter((r.data.tags["hands.row"], r.data.tags["hands.seed"]) for r in again).values()) == {2}


@pytest.mark.parametrize("value", ["0", "-1", "65"])
def test_bad_jobs_is_one_line_exit_2(toy_project, value):
    proc = subprocess.run(
        [sys.executable, "-m", "hands", "reproduce", "T.1", "--profile", "tiny", "--root", str(toy_project),
         "--jobs", value],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"hands: --jobs {value}: must be between 1 and 64"]


def test_profile_jobs_is_checked_and_capped(toy_project, monkeypatch):
    from hands.errors import SpecError
    from hands.harness import runner

    spec = toy_project / "experiments" / "table-T.1.yaml"
    text = spec.read_text()
    spec.write_text(text.replace("tiny: {seeds: 1,", "tiny: {seeds: 1, jobs: 0,"))
    with pytest.raises(SpecError, match=r"profiles\.tiny\.jobs: must be >= 1, got 0"):
        load_spec(spec)
    spec.write_text(text.replace("tiny: {seeds: 1,", "tiny: {seeds: 1, jobs: 4,"))
    loaded = load_spec(spec)
    assert loaded.profiles["tiny"].jobs == 4 and loaded.profiles["smoke"].jobs == 1
    plan = runner.build_plan(
        Project(toy_project), [loaded], runner.Options(tables=["T.1"], profile="tiny"), "none"
    )  # fmt: skip
    monkeypatch.setattr(runner.os, "cpu_count", lambda: 2)
    assert runner._jobs(runner.Options(tables=["T.1"], profile="tiny"), plan) == 2  # the spec's 4, capped at cores
    assert runner._jobs(runner.Options(tables=["T.1"], profile="tiny", jobs=3), plan) == 3  # --jobs is not capped
    assert runner._jobs(runner.Options(tables=["T.1"], profile="tiny", jobs=8), plan) == 3  # ... beyond the rows
    assert runner._threads(2) == 1 and runner._threads(1) == 2


def test_work_order_rotates_each_process_to_its_own_start():
    from hands.harness.runner import work_order

    items = list(range(42))
    assert work_order(items, "0/1") == items
    assert work_order(items, "0/2") == items
    second = work_order(items, "1/2")
    assert second[:3] == [21, 22, 23] and second[-1] == 20
    assert sorted(second) == items  # every process still visits every row
    assert work_order(items, "2/3")[0] == 28
    assert work_order(items, "garbage") == items and work_order(items, "3/2") == items
    assert work_order([], "1/2") == []
