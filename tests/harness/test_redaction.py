"""A credential in the tracking URI never reaches a table, a tag, stdout or stderr (a real MLflow server)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request

from mlflow import MlflowClient

SECRET = "s3cret-pw"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_credentials_in_tracking_uri_are_redacted_everywhere(toy_project):
    port = _free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "hands", "ui", "--port", str(port), "--root", str(toy_project)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.time() + 300  # generous on a loaded 2-core machine
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2):
                    break
            except OSError:
                assert server.poll() is None and time.time() < deadline, "the MLflow server did not answer"
                time.sleep(0.5)
        # the plain server ignores basic auth, so the run succeeds and every place the URI could leak is exercised
        uri = f"http://alice:{SECRET}@127.0.0.1:{port}"
        cmd = [sys.executable, "-m", "hands", "reproduce", "T.1", "--profile", "tiny", "--rows", "^Full$"]
        cmd += ["--root", str(toy_project), "--tracking-uri", uri]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr
        assert SECRET not in proc.stdout + proc.stderr
        table = toy_project / "tables" / "tiny" / "table-T.1.md"
        for path in (table, table.with_suffix(".json"), table.with_suffix(".csv")):
            assert SECRET not in path.read_text(), path
        summary = json.loads(table.with_suffix(".json").read_text())
        assert summary["provenance"]["tracking_uri"] == f"http://***@127.0.0.1:{port}"
        client = MlflowClient(f"http://127.0.0.1:{port}")
        exp = client.get_experiment_by_name("hands/toy")
        everything = client.search_runs([exp.experiment_id])
        assert len(everything) == 2  # the parent and its row
        for run in everything:
            for key, value in {**run.data.tags, **run.data.params}.items():
                assert SECRET not in value, key
        parent = next(r for r in everything if r.data.tags.get("hands.kind") == "table")
        assert f"--tracking-uri http://***@127.0.0.1:{port}" in parent.data.tags["hands.command"]
        # an unreachable server with credentials: the one-line error does not show them either
        env = {**os.environ, "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "0", "MLFLOW_HTTP_REQUEST_TIMEOUT": "3"}
        bad = [*cmd[:-1], f"http://alice:{SECRET}@127.0.0.1:{_free_port()}"]
        proc = subprocess.run(bad, capture_output=True, text=True, timeout=600, env=env)
        assert proc.returncode == 2 and "cannot open the MLflow store" in proc.stderr, proc.stderr
        assert SECRET not in proc.stdout + proc.stderr
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=60)
