"""An interrupted reproduction resumes without recomputing finished rows (a killed subprocess, not a simulation)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from mlflow import MlflowClient

from hands.harness.project import Project


def _computed(root):
    client = MlflowClient(Project(root).default_tracking_uri)
    exp = client.get_experiment_by_name("hands/toy")
    runs = client.search_runs([exp.experiment_id], filter_string="tags.`hands.kind` = 'row'")
    return runs


def test_killed_run_resumes(toy_project, tmp_path):
    marker = tmp_path / "marker"
    spec = toy_project / "experiments" / "table-T.1.yaml"
    # the third row sleeps long enough to be killed while in flight
    spec.write_text(
        spec.read_text().replace(
            "      train: {lr: 0.001}", f"      train: {{lr: 0.001}}\n      fail: {{sleep_s: 60.0, marker: '{marker}'}}"
        )
    )
    cmd = [sys.executable, "-m", "hands", "reproduce", "T.1", "--profile", "tiny", "--root", str(toy_project)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    started = marker.with_name("marker-Slow lr-0")
    deadline = time.time() + 900  # generous: a loaded 2-core machine is slow to import lightning
    while not started.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.time() < deadline, "the third row never started"
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()

    before = _computed(toy_project)
    finished = {r.data.tags["hands.row"] for r in before if r.data.tags.get("hands.complete") == "true"}
    assert finished == {"Full", "Small"}
    in_flight = [r for r in before if r.data.tags["hands.row"] == "Slow lr"]
    assert len(in_flight) == 1 and in_flight[0].info.status == "RUNNING"

    # resume: the sleeping row no longer sleeps (another config), the finished rows are reused, not recomputed
    spec.write_text(spec.read_text().replace("sleep_s: 60.0", "sleep_s: 0.0"))
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    after = _computed(toy_project)
    computed = [r.data.tags["hands.row"] for r in after if r.data.tags.get("hands.origin") == "computed"]
    assert sorted(computed) == ["Full", "Slow lr", "Slow lr", "Small"]  # the killed one + its recomputation
    reused = sorted(r.data.tags["hands.row"] for r in after if r.data.tags.get("hands.origin") == "reused")
    assert reused == ["Full", "Small"]
    # the run the killed process left RUNNING is marked KILLED by the next start, naming that process
    killed = next(r for r in after if r.info.run_id == in_flight[0].info.run_id)
    assert killed.info.status == "KILLED"
    assert f"({in_flight[0].data.tags['hands.pid']} on " in killed.data.tags["hands.error"]
    parents = MlflowClient(Project(toy_project).default_tracking_uri).search_runs(
        [MlflowClient(Project(toy_project).default_tracking_uri).get_experiment_by_name("hands/toy").experiment_id],
        filter_string="tags.`hands.kind` = 'table'",
    )
    assert sorted(p.info.status for p in parents) == ["FINISHED", "KILLED"]
    assert "| Slow lr |" in (toy_project / "tables" / "tiny" / "table-T.1.md").read_text()


def test_ctrl_c_marks_runs_killed_and_exits_130(toy_project, tmp_path):
    marker = tmp_path / "marker"
    spec = toy_project / "experiments" / "table-T.1.yaml"
    spec.write_text(
        spec.read_text().replace(
            "  - name: Full\n", f"  - name: Full\n    overrides: {{fail: {{sleep_s: 60.0, marker: '{marker}'}}}}\n"
        )
    )
    cmd = [sys.executable, "-m", "hands", "reproduce", "T.1", "--profile", "tiny", "--root", str(toy_project)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 900  # generous: a loaded 2-core machine is slow to import lightning
    while not marker.with_name("marker-Full-0").exists():
        assert proc.poll() is None and time.time() < deadline
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "rerun the same command to resume" in err and "Traceback" not in err
    client = MlflowClient(Project(toy_project).default_tracking_uri)
    exp = client.get_experiment_by_name("hands/toy")
    statuses = {r.data.tags.get("hands.kind"): r.info.status for r in client.search_runs([exp.experiment_id])}
    assert statuses == {"row": "KILLED", "table": "KILLED"}
