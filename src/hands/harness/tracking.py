"""MLflow bookkeeping: one experiment per paper, a parent run per table reproduction, a child run per row x seed.

Everything goes through :class:`mlflow.MlflowClient` with explicit run ids (the fluent ``mlflow.log_*`` API opens
stray runs when none is active). Tags written by the harness all start with ``hands.``:

* parent: ``hands.kind=table``, ``hands.table``, ``hands.profile``, ``hands.spec_hash``, ``hands.command`` ...
* child: ``hands.kind=row``, ``hands.table`` (the table that first asked), ``hands.row``, ``hands.seed``,
  ``hands.config_hash`` (the reuse key), ``hands.row_hash`` (the row's config and seed alone, to explain a
  recomputation), ``hands.code_fingerprint``, ``hands.data_fingerprint``, ``hands.origin`` (``computed`` or
  ``reused``; a reused child points at the run it copies through ``hands.reused_from``), and
  ``hands.complete=true`` once its metrics are logged — only complete, computed runs are reused, so a run killed
  half-way (even one Lightning already marked FINISHED) is recomputed.
* every run: ``hands.host``, ``hands.pid``, ``hands.proc_start`` (the process that made it) and, while it
  computes, ``hands.heartbeat`` (epoch seconds, renewed by :class:`Heartbeat`). A later process marks a run
  left RUNNING by a dead process as KILLED (:meth:`Tracker.mark_dead`).

**Claims.** A computed child run that is not complete and whose process is alive *claims* its config hash: a
second process sharing the store (another terminal, another machine on one MLflow server) does not compute the
same row, it waits for the claim to finish and reuses it (or takes over when the claimant dies). On the embedded
SQLite store a claim is made under a file lock (atomic); on a server, a claim is created ``pending``, confirmed
after :data:`CLAIM_SETTLE_S` if no confirmed claim or older pending claim (smaller run id) competes, else
withdrawn (deleted).

**The embedded store** is created under the same file lock (two processes starting on a fresh project at once
both work), in a temporary file renamed into place (a full disk never leaves a half-migrated store), and its
artifact locations follow the project (a copied or moved project is repaired on open).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import math
import os
import re
import sqlite3
import threading
import time
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from hands.errors import HandsError
from hands.fileio import file_lock
from hands.harness.project import owner_alive

_PARAM_LIMIT = 6000
NOTE_LIMIT = 8000  # mlflow.utils.validation.MAX_TAG_VAL_LENGTH
#: Tags of every experiment the harness creates. ``mlflow.experimentKind`` is the key MLflow 3's UI reads and writes
#: (its experiment-kind selector; "custom_model_development" is shown as "Machine learning"): without it the UI
#: infers a kind and may open a GenAI experiment on its "first trace" page instead of the runs.
EXPERIMENT_TAGS = {"mlflow.experimentKind": "custom_model_development"}

#: Seconds a pending claim on a tracking server waits before it checks for competitors (see the module docstring).
CLAIM_SETTLE_S = 2.0

#: Seconds between two heartbeats of a computing process.
HEARTBEAT_S = 30.0

#: How long (seconds) the probe of a tracking server may take before the URI is reported unreachable.
PROBE_TIMEOUT_S = 5

_STORAGE_ERRORS = (
    "disk i/o error",
    "database or disk is full",
    "readonly database",
    "read-only",
    "unable to open database file",
    "no space left",
    "file too large",
    "permission denied",
)

#: ``errno`` values of an ``OSError`` that mean the machine cannot store results (not a bug of a row).
STORAGE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES, errno.EPERM})


def _quiet() -> None:
    """Keep MLflow's, alembic's and urllib3's info logging off the user's terminal."""
    for name in ("mlflow", "alembic", "alembic.runtime.migration", "urllib3"):
        logging.getLogger(name).setLevel(logging.WARNING)
    # it logs every database error with a traceback before raising it; the harness reports it in one line
    logging.getLogger("mlflow.store.db.utils").setLevel(logging.CRITICAL)


class Tracker:
    """A thin wrapper over :class:`mlflow.MlflowClient` bound to one tracking URI.

    Args:
        uri: ``sqlite:///<path>`` (the embedded store, created if missing) or a tracking server's URL.
        artifact_root: where the embedded store keeps artifacts (the project's ``.hands/artifacts``); ignored for
            a server, which has its own.

    Raises:
        HandsError: the store cannot be created or opened (an unreachable server fails within ~10 s).
    """

    def __init__(self, uri: str, artifact_root: Path | None = None):
        _quiet()
        os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
        # MLflow prints "View run at <tracking URI>/..." for every run it ends on a server, credentials included
        os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")
        import mlflow
        from mlflow import MlflowClient

        _quiet()  # mlflow sets its own logger levels on import

        self.uri = uri
        self.artifact_root = artifact_root if uri.startswith("sqlite:") else None
        self.db = Path(uri.removeprefix("sqlite:///")) if uri.startswith("sqlite:///") else None
        self._mlflow = mlflow
        self._experiments: dict[str, str] = {}
        if self.db is not None:
            try:
                self.db.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise HandsError(f"{self.db.parent}: cannot create the MLflow store ({exc.strerror})") from None
            with self.lock():
                if not self.db.exists():
                    _create_sqlite_store(self.db, self.artifact_root)
                if self.artifact_root is not None:
                    _repair_artifact_locations(self.db, self.artifact_root)
        try:
            self.client = MlflowClient(tracking_uri=uri)
            with _fast_http():
                self.client.search_experiments(max_results=1)
        except Exception as exc:  # an unreachable server, a corrupt db, a bad URI
            hint = ""
            if "_alembic_tmp" in str(exc):
                hint = "; it was left half-created by an interrupted migration: move it aside and rerun"
            reason = redact(_first_line(exc), uri)
            raise HandsError(f"tracking URI {redact_uri(uri)}: cannot open the MLflow store ({reason}){hint}") from None

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Hold the embedded store's file lock (``<db>.lock``, ``flock``); a no-op for a tracking server.

        Store creation, artifact-location repair and claims take it, so that processes sharing the store on one
        machine do these one at a time. A store whose folder is read-only is used without the lock (reading).
        """
        if self.db is None:
            yield
            return
        with file_lock(self.db.with_name(self.db.name + ".lock")):
            yield

    def experiment_id(self, name: str) -> str:
        """The id of experiment ``name``, created (with its artifacts under ``artifact_root``) if missing."""
        if name not in self._experiments:
            exp = self.client.get_experiment_by_name(name)
            if exp is None:
                location = None
                if self.artifact_root is not None:
                    self.artifact_root.mkdir(parents=True, exist_ok=True)
                    location = (self.artifact_root.resolve() / name.replace("/", "-")).as_uri()
                try:
                    exp_id = self.client.create_experiment(name, artifact_location=location, tags=EXPERIMENT_TAGS)
                except Exception:  # another process created it a moment ago
                    exp = self.client.get_experiment_by_name(name)
                    if exp is None:
                        raise
                    exp_id = exp.experiment_id
            else:
                exp_id = exp.experiment_id
                for key, value in EXPERIMENT_TAGS.items():  # stores made before the tag existed
                    if exp.tags.get(key) != value:
                        self.client.set_experiment_tag(exp_id, key, value)
            self._experiments[name] = exp_id
        return self._experiments[name]

    def create_run(self, experiment: str, name: str, tags: Mapping[str, str], parent: str | None = None) -> str:
        """Create a RUNNING run with ``tags`` (string values), a child of ``parent`` if given; return its id."""
        all_tags = {k: str(v) for k, v in tags.items()}
        if parent:
            all_tags["mlflow.parentRunId"] = parent
        run = self.client.create_run(self.experiment_id(experiment), run_name=name, tags=all_tags)
        return run.info.run_id

    def log_params(self, run_id: str, params: Mapping[str, Any]) -> None:
        """Log params (keys cut to 250 characters, values to 6000), 100 per request."""
        from mlflow.entities import Param

        items = [Param(k[:250], _param_value(v)) for k, v in sorted(params.items())]
        for i in range(0, len(items), 100):
            self.client.log_batch(run_id, params=items[i : i + 100])

    def log_metrics(self, run_id: str, metrics: Mapping[str, float], step: int = 0) -> None:
        """Log the finite values of ``metrics`` at ``step`` (non-finite values are left out)."""
        import time

        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        items = [Metric(k, float(v), now, step) for k, v in sorted(metrics.items()) if _finite(v)]
        for i in range(0, len(items), 500):
            self.client.log_batch(run_id, metrics=items[i : i + 500])

    def set_tags(self, run_id: str, tags: Mapping[str, Any]) -> None:
        """Set tags (values as strings, cut to 5000 characters)."""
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
        """Copy the file ``path`` into the run's artifacts (under ``artifact_path`` if given)."""
        self.client.log_artifact(run_id, str(path), artifact_path)

    def terminate(self, run_id: str, status: str) -> None:
        """End a run with ``status`` (FINISHED, FAILED or KILLED)."""
        self.client.set_terminated(run_id, status=status)

    def find_reusable(self, experiment: str, config_hash: str):
        """The newest complete, computed run with this config hash, or None."""
        return self._newest(
            experiment,
            f"tags.`hands.config_hash` = '{config_hash}' and tags.`hands.complete` = 'true' "
            "and tags.`hands.origin` = 'computed'",
        )

    def find_reusable_row(self, experiment: str, row_hash: str):
        """The newest complete, computed run of the same row (config and seed), whatever its code or data."""
        return self._newest(
            experiment,
            f"tags.`hands.row_hash` = '{row_hash}' and tags.`hands.complete` = 'true' "
            "and tags.`hands.origin` = 'computed'",
        )

    def latest_computed(self, experiment: str, key: str, value: str):
        """The newest computed run (any status) whose tag ``key`` is ``value``, or None."""
        return self._newest(experiment, f"tags.`{key}` = '{value}' and tags.`hands.origin` = 'computed'")

    def _newest(self, experiment: str, filter_string: str):
        """The newest run of ``experiment`` matching ``filter_string``, or None."""
        exp = self.client.get_experiment_by_name(experiment)
        if exp is None:
            return None
        runs = self.client.search_runs(
            [exp.experiment_id], filter_string=filter_string, order_by=["attributes.start_time DESC"], max_results=1
        )
        return runs[0] if runs else None

    def claims(self, experiment: str, config_hash: str) -> list:
        """The live claims of a config hash: computed, incomplete runs whose process is alive, oldest first."""
        exp = self.client.get_experiment_by_name(experiment)
        if exp is None:
            return []
        runs = self.client.search_runs(
            [exp.experiment_id],
            filter_string=f"tags.`hands.config_hash` = '{config_hash}' and tags.`hands.origin` = 'computed'",
            order_by=["attributes.start_time ASC"],
            max_results=100,
        )
        return [
            r
            for r in runs
            if r.info.status in ("RUNNING", "FINISHED", "SCHEDULED")
            and r.data.tags.get("hands.complete") != "true"
            and owner_alive(r.data.tags)
        ]

    def claim(
        self, experiment: str, name: str, tags: Mapping[str, str], parent: str | None, config_hash: str
    ) -> str | None:
        """Create the computing run of ``config_hash`` unless a live process already claims it.

        Returns:
            the new run's id (this process computes the row), or None (another process does; wait for it).
        """
        if self.db is not None:  # the embedded store: check and create under the file lock
            with self.lock():
                if self.claims(experiment, config_hash):
                    return None
                return self.create_run(experiment, name, {**tags, "hands.claim": "confirmed"}, parent)
        run_id = self.create_run(experiment, name, {**tags, "hands.claim": "pending"}, parent)
        time.sleep(CLAIM_SETTLE_S)
        for other in self.claims(experiment, config_hash):
            if other.info.run_id == run_id:
                continue
            state = other.data.tags.get("hands.claim", "confirmed")
            if state == "confirmed" or other.info.run_id < run_id:
                self.client.delete_run(run_id)
                return None
        self.set_tags(run_id, {"hands.claim": "confirmed"})
        return run_id

    def mark_dead(self, experiments: Iterable[str]) -> list[str]:
        """Mark runs whose process is gone as KILLED: left RUNNING, or left incomplete after Lightning ended them.

        Only runs that name their process (``hands.host``/``hands.pid``) are judged; return the ids marked.
        """
        marked = []
        for name in experiments:
            exp = self.client.get_experiment_by_name(name)
            if exp is None:
                continue
            runs = []
            for flt in (  # MLflow's search has no OR: the RUNNING ones, and the ones Lightning ended before us
                "attributes.status = 'RUNNING'",
                "attributes.status = 'FINISHED' and tags.`hands.claim` = 'confirmed'",
            ):
                runs += _all_pages(
                    lambda token, exp_id=exp.experiment_id, flt=flt: self.client.search_runs(
                        [exp_id], filter_string=flt, page_token=token, max_results=1000
                    )
                )
            for run in runs:
                tags = run.data.tags
                if "hands.kind" not in tags or tags.get("hands.complete") == "true":
                    continue
                if run.info.status == "FINISHED" and (
                    tags["hands.kind"] != "row" or tags.get("hands.origin") != "computed"
                ):
                    continue
                if owner_alive(tags) is not False:
                    continue
                reason = f"killed: its process ({tags['hands.pid']} on {tags['hands.host']}) ended without finishing"
                self.set_tags(run.info.run_id, {"hands.error": tags.get("hands.error") or reason})
                self.terminate(run.info.run_id, "KILLED")
                marked.append(run.info.run_id)
        return marked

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
        """Every child run of ``parent_id`` (all pages)."""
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
        """The MLflow run ``run_id``."""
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
    """Every result of a paged MLflow search (``fetch(page_token)`` returns one page)."""
    out, token = [], None
    while True:
        page = fetch(token)
        out.extend(page)
        token = getattr(page, "token", None)
        if not token:
            return out


def _param_value(value: Any) -> str:
    """A param value as MLflow stores it (at most 6000 characters)."""
    text = str(value)
    return text if len(text) <= _PARAM_LIMIT else text[: _PARAM_LIMIT - 3] + "..."


def _finite(value: Any) -> bool:
    """Whether ``value`` is a finite number."""
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


def _first_line(exc: BaseException) -> str:
    """The first line of an exception's message (at most 300 characters)."""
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


class Heartbeat:
    """A daemon thread that renews ``hands.heartbeat`` on the runs this process is computing, every ``interval_s``.

    A process on another host judges a claim by it (see :func:`hands.harness.project.owner_alive`).
    """

    def __init__(self, tracker: Tracker, interval_s: float = HEARTBEAT_S):
        self.tracker, self.interval_s = tracker, interval_s
        self.runs: set[str] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="hands-heartbeat", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        """Beat every ``interval_s`` until stopped."""
        while not self._stop.wait(self.interval_s):
            for run_id in list(self.runs):
                try:
                    self.tracker.set_tags(run_id, {"hands.heartbeat": f"{time.time():.0f}"})
                except Exception:  # a transient store error must not kill the row; the next beat retries
                    pass

    def stop(self) -> None:
        """Stop the thread (it ends within one interval; it is a daemon, so it never holds the process up)."""
        self._stop.set()


def storage_error(exc: BaseException, where: str) -> HandsError | None:
    """A one-line :class:`HandsError` if ``exc`` means that results cannot be stored (full disk, read-only files,
    a store that cannot be written), else None. ``where`` names the store or the project in the message."""
    if isinstance(exc, OSError) and exc.errno in STORAGE_ERRNOS:
        name = exc.filename or where
        what = "cannot access" if exc.errno in (errno.EACCES, errno.EPERM) else "cannot write"
        return HandsError(f"{name}: {what} ({exc.strerror}); free space or fix permissions, then rerun")
    text = str(exc).lower()
    if any(key in text for key in _STORAGE_ERRORS):
        return HandsError(
            f"{where}: cannot write to the MLflow store ({_first_line(exc)}); free space or fix permissions, then rerun"
        )
    return None


@contextlib.contextmanager
def _fast_http() -> Iterator[None]:
    """No retries and a short timeout while probing a tracking server (MLflow's defaults retry for minutes)."""
    saved = {k: os.environ.get(k) for k in ("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "MLFLOW_HTTP_REQUEST_TIMEOUT")}
    os.environ["MLFLOW_HTTP_REQUEST_MAX_RETRIES"] = "0"
    os.environ["MLFLOW_HTTP_REQUEST_TIMEOUT"] = str(PROBE_TIMEOUT_S)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _create_sqlite_store(db: Path, artifact_root: Path | None) -> None:
    """Create and migrate an empty embedded store in a temporary file, then rename it to ``db`` (atomic).

    A failure (full disk, read-only folder) removes the temporary file and raises a one-line HandsError; ``db``
    is then still absent, so the next run starts over instead of meeting a half-migrated store.
    """
    from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore

    tmp = db.with_name(f".{db.name}.{os.getpid()}.tmp")
    root = (artifact_root.resolve() if artifact_root is not None else db.parent / "artifacts").as_uri()
    try:
        store = SqlAlchemyStore(f"sqlite:///{tmp}", root)
        store.engine.dispose()
        os.replace(tmp, db)
    except BaseException as exc:  # Ctrl-C/SIGTERM included: never leave the temporary store behind
        for leftover in (tmp, tmp.with_name(tmp.name + "-journal")):
            with contextlib.suppress(OSError):
                leftover.unlink()
        if not isinstance(exc, Exception):
            raise
        err = storage_error(exc, str(db))
        raise err or HandsError(f"{db}: cannot create the MLflow store ({_first_line(exc)})") from None


def _repair_artifact_locations(db: Path, artifact_root: Path) -> None:
    """Point artifact locations recorded under another project's ``.hands/artifacts`` at this project's.

    A project copied or moved with its ``.hands/`` keeps absolute ``file://`` locations of the original in its
    store; without this the copy would write into (or read from) the original. Only a store that lives in this
    project's ``.hands/`` (beside ``artifact_root``) is repaired.
    """
    if db.resolve().parent != artifact_root.resolve().parent:
        return
    new = artifact_root.resolve().as_uri()
    marker = "/.hands/artifacts"
    columns = (("experiments", "artifact_location"), ("runs", "artifact_uri"), ("logged_models", "artifact_location"))
    try:
        con = sqlite3.connect(db, timeout=30)
    except sqlite3.Error:
        return
    try:
        rows = con.execute("SELECT artifact_location FROM experiments").fetchall()
        olds = set()
        for (location,) in rows:
            if location and location.startswith("file://") and marker in location:
                old = location[: location.index(marker) + len(marker)]
                if old != new:
                    olds.add(old)
        if not olds:
            return
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        with con:
            for old in olds:
                for table, column in columns:
                    if table in tables:
                        con.execute(
                            f"UPDATE {table} SET {column} = ? || substr({column}, ?) WHERE {column} LIKE ? ESCAPE '\\'",
                            (new, len(old) + 1, _like_prefix(old)),
                        )
    except sqlite3.Error:
        return  # a read-only store: reading still works, writing is refused later with one line
    finally:
        con.close()


def _like_prefix(text: str) -> str:
    """A LIKE pattern matching strings that start with ``text`` (``%``/``_`` escaped)."""
    return text.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%"
