"""Faults of the machine and of other processes: signals, dead processes, concurrent runs, full or read-only disks,
unreachable servers, and scale-out (Lightning DDP on CPU, two processes splitting a table's rows).

Subprocesses are real ``hands reproduce`` processes on the toy paper in the tiny profile; deadlines are generous
because a loaded 2-core machine is slow to import Lightning.
"""

from __future__ import annotations

import os
import resource
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow import MlflowClient

from hands.cli import main
from hands.harness.project import Project, process_owner

DEADLINE_S = 900
REPO = Path(__file__).resolve().parents[2]


def _cmd(root, *args):
    return [sys.executable, "-m", "hands", "reproduce", "T.1", "--profile", "tiny", "--root", str(root), *args]


def _runs(root, flt=""):
    client = MlflowClient(Project(root).default_tracking_uri)
    exp = client.get_experiment_by_name("hands/toy")
    return client.search_runs([exp.experiment_id], filter_string=flt, max_results=1000) if exp else []


def _wait_for(path, proc):
    deadline = time.time() + DEADLINE_S
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.time() < deadline, f"{path} never appeared"
        time.sleep(0.2)


def test_sigterm_marks_runs_killed_and_exits_143(toy_project, tmp_path):
    marker = tmp_path / "marker"
    proc = subprocess.Popen(
        _cmd(toy_project, "--set", "fail.sleep_s=120", f"fail.marker={marker}", "--rows", "^Full$"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    _wait_for(marker.with_name("marker-Full-0"), proc)
    t0 = time.time()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1].startswith("hands: terminated (SIGTERM); finished rows are saved")
    assert "Traceback" not in err
    assert time.time() - t0 < 60
    statuses = {r.data.tags["hands.kind"]: r.info.status for r in _runs(toy_project)}
    assert statuses == {"row": "KILLED", "table": "KILLED"}


def _foreign_run(root, tags):
    """A run as another process would have left it (created through MLflow, tagged with that process)."""
    client = MlflowClient(Project(root).default_tracking_uri)
    exp = client.get_experiment_by_name("hands/toy")
    return client.create_run(exp.experiment_id, tags=tags).info.run_id


def test_claims_of_live_processes_are_respected_dead_or_silent_ones_taken_over(toy_project):
    from hands.harness.tracking import Tracker

    assert main(["reproduce", "T.1", "--profile", "tiny", "--rows", "^Full$", "--root", str(toy_project)]) == 0
    tracker = Tracker(Project(toy_project).default_tracking_uri, Project(toy_project).artifact_root)
    base = {"hands.kind": "row", "hands.origin": "computed", "hands.row": "Full", "hands.claim": "confirmed"}
    live = process_owner()  # this very process: alive
    dead = {"hands.host": live["hands.host"], "hands.pid": "999999999", "hands.proc_start": ""}
    silent = {"hands.host": "another-machine", "hands.pid": "12", "hands.heartbeat": f"{time.time() - 3600:.0f}"}
    beating = {"hands.host": "another-machine", "hands.pid": "12", "hands.heartbeat": f"{time.time():.0f}"}
    ids = {}
    for name, owner in (("live", live), ("dead", dead), ("silent", silent), ("beating", beating)):
        ids[name] = _foreign_run(toy_project, {**base, **owner, "hands.config_hash": f"hash-{name}"})
    tags = {**base, **process_owner()}
    assert tracker.claim("hands/toy", "x", tags, None, "hash-live") is None
    assert tracker.claim("hands/toy", "x", tags, None, "hash-beating") is None
    assert tracker.claim("hands/toy", "x", tags, None, "hash-dead") is not None
    assert tracker.claim("hands/toy", "x", tags, None, "hash-silent") is not None
    marked = tracker.mark_dead(["hands/toy"])
    assert set(marked) == {ids["dead"], ids["silent"]}
    run = tracker.run(ids["dead"])
    assert run.info.status == "KILLED" and "999999999" in run.data.tags["hands.error"]
    assert tracker.run(ids["live"]).info.status == "RUNNING"


def test_two_processes_on_a_fresh_store_split_the_rows(toy_project):
    """Both start on a store that does not exist yet; each row is computed exactly once, both tables are full."""
    cmd = _cmd(toy_project, "--set", "fail.sleep_s=4")
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=DEADLINE_S) for p in procs]
    for proc, (_, err) in zip(procs, outs, strict=True):
        assert proc.returncode == 0, err
    rows = _runs(toy_project, "tags.`hands.kind` = 'row'")
    computed = [r for r in rows if r.data.tags["hands.origin"] == "computed"]
    assert sorted(r.data.tags["hands.row"] for r in computed) == ["Full", "Slow lr", "Small"]
    assert len({r.data.tags["hands.pid"] for r in computed}) == 2  # the work was split between the processes
    reused = [r for r in rows if r.data.tags["hands.origin"] == "reused"]
    assert len(reused) == 3  # each process reused what the other computed
    parents = _runs(toy_project, "tags.`hands.kind` = 'table'")
    assert [p.info.status for p in parents] == ["FINISHED", "FINISHED"]


def test_unreachable_tracking_server_fails_fast(toy_project, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens here once the socket closes
    t0 = time.time()
    code = main(
        [
            "reproduce",
            "T.1",
            "--profile",
            "tiny",
            "--root",
            str(toy_project),
            "--tracking-uri",
            f"http://127.0.0.1:{port}",
        ]
    )
    assert code == 2 and time.time() - t0 < 10
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"tracking URI http://127.0.0.1:{port}: cannot open the MLflow store" in err


def _read_only(path, on: bool):
    if os.geteuid() != 0:
        mode = "a-w" if on else "u+w"
        subprocess.run(["chmod", "-R", mode, str(path)], check=True)
    elif shutil.which("chattr") and subprocess.run(["chattr", "-R", "+i" if on else "-i", str(path)]).returncode == 0:
        pass
    else:
        pytest.skip("running as root without chattr: cannot make a folder read-only")


def test_read_only_project_is_one_line_and_leaves_the_store_intact(toy_project, capsys):
    args = ["reproduce", "T.1", "--profile", "tiny", "--rows", "^Full$", "--root", str(toy_project)]
    assert main(args) == 0
    capsys.readouterr()
    _read_only(toy_project, True)
    try:
        assert main([*args, "--force"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "cannot write" in err and str(toy_project) in err, err
    finally:
        _read_only(toy_project, False)
    assert not _runs(toy_project, "attributes.status = 'RUNNING'")
    assert main(args) == 0  # the store still opens and works


def _limited(max_bytes):
    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG, like a full disk
        resource.setrlimit(resource.RLIMIT_FSIZE, (max_bytes, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))

    return apply


def test_full_disk_is_one_line_and_the_store_still_opens(toy_project):
    # no room to create the store: nothing half-created is left behind
    proc = subprocess.run(
        _cmd(toy_project), capture_output=True, text=True, timeout=DEADLINE_S, preexec_fn=_limited(64_000)
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "cannot" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    db = toy_project / ".hands" / "mlflow.db"
    assert not db.exists()
    assert main(["reproduce", "T.1", "--profile", "tiny", "--rows", "^Full$", "--root", str(toy_project)]) == 0

    # the disk fills up while rows compute: one line; the next run marks what was left RUNNING as KILLED
    size = db.stat().st_size
    proc = subprocess.run(
        _cmd(toy_project, "--force", "--set", "data.noise=0.3"),
        capture_output=True,
        text=True,
        timeout=DEADLINE_S,
        preexec_fn=_limited(size),
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("hands: ") and "Traceback" not in proc.stderr
    assert "cannot write" in proc.stderr.strip().splitlines()[-1]
    assert main(["reproduce", "T.1", "--profile", "tiny", "--rows", "^Full$", "--root", str(toy_project)]) == 0
    assert not _runs(toy_project, "attributes.status = 'RUNNING'")
    with sqlite3.connect(db) as con:
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert not any(t.startswith("_alembic_tmp") for t in tables)


def test_ddp_spawn_on_cpu_trains_a_chapter4_row_and_logs_from_rank_zero(tmp_path):
    """Scale-out through Lightning: the tiny Full row of Table 4.1 on two CPU processes (gloo), end to end."""
    (tmp_path / "experiments").mkdir()
    shutil.copy(REPO / "experiments" / "table-4.1.yaml", tmp_path / "experiments")
    args = ["--rows", "^Full$", "--set", "trainer.accelerator=cpu", "trainer.devices=2", "trainer.strategy=ddp_spawn"]
    assert main(["reproduce", "4.1", "--profile", "tiny", "--root", str(tmp_path), *args]) == 0
    client = MlflowClient(Project(tmp_path).default_tracking_uri)
    exp = client.get_experiment_by_name("hands/modelloss")
    runs = client.search_runs([exp.experiment_id])
    assert sorted(r.data.tags["hands.kind"] for r in runs) == ["row", "table"]  # no stray runs from rank 1
    row = next(r for r in runs if r.data.tags["hands.kind"] == "row")
    assert row.data.tags["hands.complete"] == "true" and row.data.params["trainer.strategy"] == "ddp_spawn"
    assert row.data.metrics["all21_mm"] > 0
    steps = [m.step for m in client.get_metric_history(row.info.run_id, "train/loss")]
    assert steps and len(steps) == len(set(steps))  # each step logged once: by rank 0 only
    monitored = [m.step for m in client.get_metric_history(row.info.run_id, "monitor/all21_mm")]
    assert monitored == sorted(set(monitored)) and monitored  # the learning-curve monitor ran on the workers


def test_relaunching_strategy_is_refused_before_anything_runs(toy_project, capsys):
    args = ["reproduce", "T.1", "--profile", "tiny", "--root", str(toy_project), "--set", "trainer.devices=2"]
    assert main([*args, "trainer.strategy=ddp"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "trainer.strategy=ddp (table T.1)" in err and "ddp_spawn" in err
    assert not (toy_project / ".hands" / "mlflow.db").exists()
