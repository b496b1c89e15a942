"""MLflow bookkeeping: one experiment per paper, a parent run per table reproduction, a child run per row x seed.

Everything goes through :class:`mlflow.MlflowClient` with explicit run ids (the fluent ``mlflow.log_*`` API opens
stray runs when none is active). Tags written by the harness all start with ``hands.``:

* parent: ``hands.kind=table``, ``hands.table``, ``hands.profile``, ``hands.spec_hash``, ``hands.command`` ...
* child: ``hands.kind=row``, ``hands.table`` (the table that first asked), ``hands.row``, ``hands.seed``,
  ``hands.config_hash``, ``hands.origin`` (``computed`` or ``reused``; a reused child points at the run it copies
  through ``hands.reused_from``), and ``hands.complete=true`` once its metrics are logged — only complete,
  computed runs are reused, so a run killed half-way (even one Lightning already marked FINISHED) is recomputed.
"""

from __future__ import annotations

import logging
import math
import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from hands.errors import HandsError

_PARAM_LIMIT = 6000
NOTE_LIMIT = 8000  # mlflow.utils.validation.MAX_TAG_VAL_LENGTH
#: Tags of every experiment the harness creates. ``mlflow.experimentKind`` is the key MLflow 3's UI reads and writes
#: (its experiment-kind selector; "custom_model_development" is shown as "Machine learning"): without it the UI
#: infers a kind and may open a GenAI experiment on its "first trace" page instead of the runs.
EXPERIMENT_TAGS = {"mlflow.experimentKind": "custom_model_development"}


def _quiet() -> None:
    for name in ("mlflow", "mlflow.store.db.utils", "alembic", "alembic.runtime.migration", "urllib3"):
        logging.getLogger(name).setLevel(logging.WARNING)


class Tracker:
    """A thin wrapper over :class:`mlflow.MlflowClient` bound to one tracking URI."""

    def __init__(self, uri: str, artifact_root: Path | None = None):
        _quiet()
        os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
        # MLflow prints "View run at <tracking URI>/..." for every run it ends on a server, credentials included
        os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")
        import mlflow
        from mlflow import MlflowClient

        _quiet()  # mlflow sets its own logger levels on import

        if uri.startswith("sqlite:///"):
            Path(uri.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
        self.uri = uri
        self.artifact_root = artifact_root if uri.startswith("sqlite:") else None
        self._mlflow = mlflow
        try:
            self.client = MlflowClient(tracking_uri=uri)
            self.client.search_experiments(max_results=1)
        except Exception as exc:  # an unreachable server, a corrupt db, a bad URI
            reason = redact(_first_line(exc), uri)
            raise HandsError(f"tracking URI {redact_uri(uri)}: cannot open the MLflow store ({reason})") from None
        self._experiments: dict[str, str] = {}

    def experiment_id(self, name: str) -> str:
        if name not in self._experiments:
            exp = self.client.get_experiment_by_name(name)
            if exp is None:
                location = None
                if self.artifact_root is not None:
                    self.artifact_root.mkdir(parents=True, exist_ok=True)
                    location = (self.artifact_root.resolve() / name.replace("/", "-")).as_uri()
                exp_id = self.client.create_experiment(name, artifact_location=location, tags=EXPERIMENT_TAGS)
            else:
                exp_id = exp.experiment_id
                for key, value in EXPERIMENT_TAGS.items():  # stores made before the tag existed
                    if exp.tags.get(key) != value:
                        self.client.set_experiment_tag(exp_id, key, value)
            self._experiments[name] = exp_id
        return self._experiments[name]

    def create_run(self, experiment: str, name: str, tags: Mapping[str, str], parent: str | None = None) -> str:
        all_tags = {k: str(v) for k, v in tags.items()}
        if parent:
            all_tags["mlflow.parentRunId"] = parent
        run = self.client.create_run(self.experiment_id(experiment), run_name=name, tags=all_tags)
        return run.info.run_id

    def log_params(self, run_id: str, params: Mapping[str, Any]) -> None:
        from mlflow.entities import Param

        items = [Param(k[:250], _param_value(v)) for k, v in sorted(params.items())]
        for i in range(0, len(items), 100):
            self.client.log_batch(run_id, params=items[i : i + 100])

    def log_metrics(self, run_id: str, metrics: Mapping[str, float], step: int = 0) -> None:
        import time

        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        items = [Metric(k, float(v), now, step) for k, v in sorted(metrics.items()) if _finite(v)]
        for i in range(0, len(items), 500):
            self.client.log_batch(run_id, metrics=items[i : i + 500])

    def set_tags(self, run_id: str, tags: Mapping[str, Any]) -> None:
        from mlflow.entities import RunTag

        items = [RunTag(k, str(v)[:5000]) for k, v in tags.items()]
        if items:
            self.client.log_batch(run_id, tags=items)

    def set_note(self, run_id: str, markdown: str) -> None:
        """The run's description in the MLflow UI (``mlflow.note.content``), cut to MLflow's tag size limit."""
        if len(markdown) > NOTE_LIMIT:
            cut = markdown[: NOTE_LIMIT - 200]
            markdown = (
                cut[: cut.rfind("\n") + 1]
                + "\n*(cut to MLflow's size limit: the full table is in the `table/` artifacts)*\n"
            )
        self.client.set_tag(run_id, "mlflow.note.content", markdown)

    def log_artifact(self, run_id: str, path: Path, artifact_path: str | None = None) -> None:
        self.client.log_artifact(run_id, str(path), artifact_path)

    def terminate(self, run_id: str, status: str) -> None:
        self.client.set_terminated(run_id, status=status)

    def find_reusable(self, experiment: str, config_hash: str):
        """The newest complete, computed run with this config hash, or None."""
        exp = self.client.get_experiment_by_name(experiment)
        if exp is None:
            return None
        runs = self.client.search_runs(
            [exp.experiment_id],
            filter_string=(
                f"tags.`hands.config_hash` = '{config_hash}' and tags.`hands.complete` = 'true' "
                "and tags.`hands.origin` = 'computed'"
            ),
            order_by=["attributes.start_time DESC"],
            max_results=1,
        )
        return runs[0] if runs else None

    def latest_parent(self, experiment: str, table: str):
        """The newest finished reproduction of ``table`` (else the newest of any status), or None."""
        exp = self.client.get_experiment_by_name(experiment)
        if exp is None:
            return None
        base = f"tags.`hands.kind` = 'table' and tags.`hands.table` = '{table}'"
        for extra in (" and attributes.status = 'FINISHED'", ""):
            runs = self.client.search_runs(
                [exp.experiment_id],
                filter_string=base + extra,
                order_by=["attributes.start_time DESC"],
                max_results=1,
            )
            if runs:
                return runs[0]
        return None

    def children(self, experiment: str, parent_id: str) -> list:
        exp_id = self.experiment_id(experiment)
        return _all_pages(
            lambda token: self.client.search_runs(
                [exp_id],
                filter_string=f"tags.`mlflow.parentRunId` = '{parent_id}'",
                page_token=token,
                max_results=500,
            )
        )

    def run(self, run_id: str):
        return self.client.get_run(run_id)

    def download(self, run_id: str, artifact_path: str, dst: Path) -> Path | None:
        """Download one artifact file or folder of a run; None if it does not exist."""
        try:
            from mlflow.artifacts import download_artifacts

            dst.mkdir(parents=True, exist_ok=True)
            return Path(
                download_artifacts(run_id=run_id, artifact_path=artifact_path, dst_path=str(dst), tracking_uri=self.uri)
            )
        except Exception:
            return None


def _all_pages(fetch) -> list:
    out, token = [], None
    while True:
        page = fetch(token)
        out.extend(page)
        token = getattr(page, "token", None)
        if not token:
            return out


def _param_value(value: Any) -> str:
    text = str(value)
    return text if len(text) <= _PARAM_LIMIT else text[: _PARAM_LIMIT - 3] + "..."


def _finite(value: Any) -> bool:
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return (text[0] if text else exc.__class__.__name__)[:300]


_USERINFO = re.compile(r"(?<=://)[^/?#@\s]+@")
_SECRET_PARAM = re.compile(
    r"(?i)([?&;](?:[\w.-]*(?:token|secret|passw|pwd|key|auth|credential|signature|session)[\w.-]*|sig)=)[^&#\s'\"]*"
)


def redact_uri(uri: str) -> str:
    """A URI without credentials: ``http://user:secret@host/?token=x`` -> ``http://***@host/?token=***``."""
    return redact(uri)


def redact(text: str, uri: str | None = None) -> str:
    """``text`` (a command line, an error message) with the credentials of every URI in it replaced by ``***``:
    user info (``user:password@``) and query parameters whose name looks secret (``token``, ``key``, ``sig`` ...).
    If ``uri`` is given, its user info is also removed wherever it appears verbatim (e.g. split by a library)."""
    match = _USERINFO.search(uri or "")
    if match:
        info = match.group(0)[:-1]  # "user:password"
        password = info.partition(":")[2]
        text = text.replace(info, "***")
        if len(password) >= 4:  # a short one would match ordinary words
            text = text.replace(password, "***")
    text = _USERINFO.sub("***@", text)
    return _SECRET_PARAM.sub(r"\1***", text)


def iter_tags(run, prefix: str = "hands.") -> Iterable[tuple[str, str]]:
    for key, value in run.data.tags.items():
        if key.startswith(prefix):
            yield key, value
