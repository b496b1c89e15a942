"""The CLI as a user meets it: fast help and list, exit codes, the MLflow UI."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from hands.cli import main
from hands.registry import THESIS_TABLES

REPO = Path(__file__).resolve().parents[2]


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "hands", *args], capture_output=True, text=True, cwd=cwd, timeout=600)


def test_help_does_not_import_heavy_modules():
    code = (
        "import sys; from hands.cli import main\n"
        "try: main(['--help'])\nexcept SystemExit: pass\n"
        "heavy = [m for m in ('torch', 'lightning', 'mlflow', 'matplotlib') if m in sys.modules]\n"
        "print('HEAVY', heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout
    assert "HEAVY []" in out
    assert "reproduce" in out and "tables" in out


def test_list_shows_every_thesis_table_and_is_light(toy_project):
    code = (
        f"import sys; from hands.cli import main; main(['list', '--root', {str(toy_project)!r}])\n"
        "print('HEAVY', [m for m in ('torch', 'lightning', 'mlflow') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout
    assert "HEAVY []" in out
    for table in THESIS_TABLES:
        assert f"\n{table} " in out
    assert "T.1" in out and "never reproduced" in out


def test_list_reports_last_reproduction(toy_project, capsys):
    assert main(["reproduce", "T.1", "--profile", "tiny", "--root", str(toy_project)]) == 0
    capsys.readouterr()
    assert main(["list", "--root", str(toy_project)]) == 0
    line = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("T.1"))
    assert "tiny" in line and "claims" in line and "hold" in line


def test_list_of_repo_marks_unspecified_tables():
    proc = run("list", cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    # every table that has a spec is listed with its rows, not as "no spec yet" (a shadowed name once hid every
    # table after the first one); a thesis table without one is marked
    from hands.harness.spec import available_specs
    from hands.registry import THESIS_TABLES

    specs = available_specs(REPO / "experiments")
    lines = {line.split()[0]: line for line in proc.stdout.splitlines()[1:] if line.strip()}
    assert set(THESIS_TABLES) <= set(lines)
    for table in THESIS_TABLES:
        assert ("not yet reproducible" in lines[table]) == (table not in specs), lines[table]


def test_exit_codes(toy_project):
    assert run("reproduce", "--root", str(toy_project)).returncode == 2
    assert run("reproduce", "T.1", "--all", "--root", str(toy_project)).returncode == 2
    assert run("reproduce", "T.1", "--profile", "huge", "--root", str(toy_project)).returncode == 2  # argparse
    proc = run("tables", "T.1", "--root", str(toy_project))
    assert proc.returncode == 2 and "no MLflow store yet" in proc.stderr and "Traceback" not in proc.stderr
    proc = run("validate", "--root", str(toy_project))
    assert proc.returncode == 0 and "table-T.1.yaml: ok" in proc.stdout


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_ui(project, port):
    proc = subprocess.Popen(
        [sys.executable, "-m", "hands", "ui", "--port", str(port), "--root", str(project)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    first = proc.stdout.readline()
    assert f"http://127.0.0.1:{port}" in first, first + proc.stdout.read()
    deadline = time.time() + 300  # generous on a loaded 2-core machine
    while True:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2) as resp:
                assert resp.status == 200
                return proc
        except OSError:
            assert proc.poll() is None, proc.stdout.read()
            assert time.time() < deadline, "the MLflow UI did not answer"
            time.sleep(0.5)


def _port_closes(port, within_s):
    deadline = time.time() + within_s
    while True:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) != 0:
                return True
        if time.time() > deadline:
            return False
        time.sleep(0.1)


def test_ui_serves_the_project_store(toy_project):
    port = _free_port()
    proc = _start_ui(toy_project, port)
    try:
        # a second `hands ui` on the same port: one line, exit 2, no server left behind
        taken = run("ui", "--port", str(port), "--root", str(toy_project))
        assert taken.returncode == 2 and taken.stderr.count("\n") == 1
        assert f"127.0.0.1:{port} is already in use" in taken.stderr
        # the same server as a *remote* tracking URI: a reproduction logs through HTTP and resumes through it
        uri = f"http://127.0.0.1:{port}"
        args = ["reproduce", "T.1", "--profile", "tiny", "--rows", "^Full$", "--root", str(toy_project)]
        assert main([*args, "--tracking-uri", uri]) == 0
        assert main([*args, "--tracking-uri", uri]) == 0
        from mlflow import MlflowClient

        from hands.harness.project import process_owner
        from hands.harness.tracking import Tracker

        client = MlflowClient(uri)
        exp = client.get_experiment_by_name("hands/toy")
        origins = sorted(
            r.data.tags.get("hands.origin", "")
            for r in client.search_runs([exp.experiment_id], filter_string="tags.`hands.kind` = 'row'")
        )
        assert origins == ["computed", "reused"]
        # the UI reads the project's own store: the runs made through HTTP are in its SQLite file
        assert (toy_project / ".hands" / "mlflow.db").exists()
        # claims through a server (no file lock): the first confirms, a second one for the same key withdraws
        tracker = Tracker(uri)
        tags = {"hands.kind": "row", "hands.origin": "computed", "hands.config_hash": "k", **process_owner()}
        first = tracker.claim("hands/toy", "a", tags, None, "k")
        assert first is not None and tracker.run(first).data.tags["hands.claim"] == "confirmed"
        assert tracker.claim("hands/toy", "b", tags, None, "k") is None
        assert [r.info.run_id for r in tracker.claims("hands/toy", "k")] == [first]  # the loser deleted its run
    finally:
        t0 = time.time()
        proc.terminate()
        proc.wait(timeout=60)
        stopped = time.time() - t0
    # stopping `hands ui` stops the whole server at once: nothing answers on the port any more
    assert _port_closes(port, 5) and stopped < 3, stopped


def test_ui_leaves_no_server_behind_when_killed(toy_project):
    port = _free_port()
    proc = _start_ui(toy_project, port)
    proc.kill()  # kill -9: `hands ui` cannot clean up; the server's guard notices and takes the server down
    proc.wait()
    assert _port_closes(port, 10)


def test_model_commands(tmp_path):
    proc = run("model", "info")
    assert proc.returncode == 0 and "vertices:      778" in proc.stdout and "palm length" in proc.stdout
    out = tmp_path / "left.ply"
    proc = run("model", "export", str(out), "--format", "ply", "--side", "left")
    assert proc.returncode == 0 and out.stat().st_size > 10_000
    pkl = tmp_path / "MANO_RIGHT.pkl"
    assert run("model", "export", str(pkl), "--format", "mano-pkl").returncode == 0
    proc = run("model", "info", "--hand-model", str(pkl))
    assert proc.returncode == 0 and str(pkl) in proc.stdout
    png = tmp_path / "hand.png"
    proc = run("model", "view", "--out", str(png))
    assert proc.returncode == 0 and png.read_bytes()[:4] == b"\x89PNG"


def test_model_commands_bad_files(tmp_path):
    garbage = tmp_path / "MANO_RIGHT.pkl"
    garbage.write_text("not a pickle")
    for args in (["model", "info", "--hand-model", str(garbage)], ["model", "info", "--hand-model", "/no/such.pkl"]):
        proc = run(*args)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
        assert args[-1] in proc.stderr
