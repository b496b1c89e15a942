"""``hands reproduce``: rows x seeds of one or more tables, with MLflow runs, resume, and generated tables.

Order of work for each table: resolve every row x seed to a config (paper defaults <- spec data/defaults <- profile
<- row <- ``--set``) and its reuse key (:attr:`Item.config_hash`); reuse a finished run with the same key (from this
invocation or the store) unless ``--force``; wait for a row another process is computing (a *claim*, see
:mod:`hands.harness.tracking`); otherwise train it through the paper's ``run_row``. A row that raises is recorded
as FAILED with its reason and the table still renders. Ctrl-C, SIGTERM or a killed process loses at most the rows
in flight (a later run marks runs of dead processes KILLED and recomputes them).

**The reuse key** hashes: the paper's name and ``version``, the resolved config, the seed, the data fingerprint
(``synthetic-<hash>`` of the config's ``data`` section and the generators' ``GENERATOR_VERSION`` constants, or the
user-data fingerprint with ``--data``), the hand-model id, and the code fingerprint
(:func:`hands.harness.project.code_fingerprint`: the paper's package and the shared modules it runs). A row is
reused only if all of them are unchanged; ``hands reproduce --dry-run`` says for each row why it is reused or
computed.

**Parallel rows** (``--jobs N``, or the profile's ``jobs``): the command starts N - 1 worker processes of itself
(``--worker``) on the same store and splits the machine's cores between the N processes (torch threads). Every
process first trains the rows that nobody has claimed yet (the claims make each row train once), then this process
builds the tables from the finished runs, as a later invocation would reuse them. A worker writes no table and
no table run; its row runs are top-level runs tagged ``hands.worker``. Process ``k`` of N starts its pass ``k / N``
of the way down the list of rows (then wraps around), so processes seldom start two seeds of one row together: an
experiment that shares a model between rows or seeds computes it under a lock, and a second process on the same
model would only wait for it. Small convolutional networks use two CPU
cores poorly (1.3x for 2 threads here), so two one-thread trainings at once finish about 1.5x sooner.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hands.errors import HandsError, SpecError
from hands.harness import claims as claims_mod
from hands.harness.config import (
    OverrideError,
    check_overrides,
    check_ranges,
    flatten,
    merge,
    parse_set,
    stable_hash,
)
from hands.harness.context import RowContext, quiet_training
from hands.harness.project import (
    Project,
    code_fingerprint,
    data_fingerprint,
    file_id,
    git_state,
    owner_alive,
    package_versions,
    process_owner,
    synthetic_data_fingerprint,
)
from hands.harness.results import RowResult, RunRecord, TableResult
from hands.harness.spec import MAX_SEEDS, Row, Spec, available_specs, display_path, load_spec, spec_path
from hands.harness.tables import Published, publish
from hands.harness.tracking import redact, redact_uri

#: Seconds between two looks at a row that another process is computing.
WAIT_POLL_S = 2.0


@dataclass
class Options:
    """The options of ``hands reproduce`` (see ``hands reproduce --help``)."""

    tables: list[str]
    all: bool = False
    profile: str = "smoke"
    rows: str | None = None
    seeds: int | None = None
    sets: list[str] = field(default_factory=list)
    data: Path | None = None
    hand_model: str | None = None
    tracking_uri: str | None = None
    dry_run: bool = False
    force: bool = False
    command: str = ""
    jobs: int | None = None
    worker: bool = False
    argv: list[str] = field(default_factory=list)


@dataclass
class Item:
    """One row x seed of a table, resolved.

    Attributes:
        config_hash: the reuse key (see the module docstring); ``hands.config_hash`` of its runs.
        row_hash: paper, resolved config and seed only; finds the earlier run of the same row to say what changed.
        data_fp: the data fingerprint (``hands.data_fingerprint``).
        code_fp: the code fingerprint (``hands.code_fingerprint``).
        generators: ``module -> GENERATOR_VERSION`` of the data generators the code uses.
        selected: matched ``--rows``: computed if needed; unselected rows are only looked up.
    """

    spec: Spec
    row: Row
    seed: int
    config: dict[str, Any]
    config_hash: str
    data_fp: str
    selected: bool
    row_hash: str = ""
    code_fp: str = ""
    generators: dict[str, str] = field(default_factory=dict)


@dataclass
class TablePlan:
    """The items of one table and its seeds."""

    spec: Spec
    items: list[Item]
    seeds: list[int]


class Interrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) or SIGTERM reached ``hands reproduce``; the runs in flight are marked KILLED.

    Attributes:
        signum: the signal; ``exit_code`` is ``128 + signum`` (130 for Ctrl-C, 143 for SIGTERM).
    """

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)
        self.exit_code = 128 + self.signum


@dataclass
class Session:
    """What every step of one ``hands reproduce`` invocation shares.

    Attributes:
        project, opts: the project and the command's options.
        tracker: the :class:`~hands.harness.tracking.Tracker` of the store at ``uri``.
        hm_source, hm_id: the hand model (``"builtin"`` or a path) and its id.
        commit, dirty, versions: git state and package versions of this checkout.
        common_tags: tags of every run it creates (git state, profile, hand model, versions, this process).
        computed: config hash -> the record computed (or failed) in this invocation, so no config runs twice.
        scratch: a temporary folder for artifacts downloaded from the store (removed at the end).
        heartbeat: renews the heartbeat of the runs in flight.
        signum: the signal that interrupted it, if any.
    """

    project: Project
    opts: Options
    tracker: Any
    uri: str
    hm_source: str
    hm_id: str
    commit: str
    dirty: bool
    versions: dict[str, str]
    common_tags: dict[str, str]
    scratch: Path
    heartbeat: Any
    computed: dict[str, RunRecord] = field(default_factory=dict)
    signum: int | None = None
    started: float = field(default_factory=time.time)
    jobs: int = 1


class _Wait:
    """Returned for an item another live process is computing (its claim), to be looked at again later."""


WAIT = _Wait()


def experiment_name(spec: Spec) -> str:
    """The MLflow experiment of a spec's paper: ``hands/<paper>``."""
    return f"hands/{spec.paper.name}"


def load_specs(project: Project, tables: Sequence[str], all_tables: bool) -> list[Spec]:
    """Validate every requested spec before anything runs."""
    found = available_specs(project.experiments)
    if all_tables:
        ids = list(found)
    else:
        ids = list(dict.fromkeys(tables))
    if not ids:
        if all_tables:
            return []
        raise HandsError("name at least one table (e.g. hands reproduce 4.1) or use --all")
    from hands.registry import THESIS_TABLES

    specs = []
    for table in ids:
        path = found.get(table) or spec_path(project.experiments, table)
        if not path.exists():
            if table in THESIS_TABLES:
                raise HandsError(
                    f"table {table} has no spec yet ({path} is missing): paper "
                    f"'{THESIS_TABLES[table][0]}' is not reproducible yet; see `hands list`"
                )
            known = ", ".join(found) or "none"
            raise HandsError(f"unknown table '{table}' (specs in {project.experiments}: {known})")
        specs.append(load_spec(path))
    return specs


def resolve_hand_model(value: str | None) -> tuple[str, str]:
    """(source, id) for ``--hand-model`` (None = the built-in hand)."""
    if value in (None, "", "builtin"):
        return "builtin", _model_id("builtin")
    path = Path(value)
    if not path.is_file():
        from hands.errors import ModelFileError

        raise ModelFileError(f"{value}: no such hand model file")
    return str(path.resolve()), _model_id(str(path.resolve()))


def _model_id(source: str) -> str:
    """The hand model's id (a hash of its arrays), or a hash of the file when the model layer is unavailable."""
    try:
        from hands.models import hand_model_id

        return hand_model_id(source, "right")
    except ImportError:
        if source == "builtin":
            return "builtin"
        return "file-" + file_id(Path(source))


def build_plan(project: Project, specs: list[Spec], opts: Options, hand_model_id: str) -> list[TablePlan]:
    """Resolve every row x seed of ``specs`` to an :class:`Item` with its config and reuse key.

    Raises:
        HandsError: a bad ``--set``, ``--rows`` or ``--seeds`` value, or a paper whose source cannot be found.
    """
    sets: dict[str, Any] = {}
    for item in opts.sets:
        try:
            sets = merge(sets, parse_set(item))
        except OverrideError as exc:
            raise HandsError(f"--set {item}: {exc.message}") from None
    try:
        rows_re = re.compile(opts.rows) if opts.rows else None
    except re.error as exc:
        raise HandsError(f"--rows {opts.rows!r}: invalid regular expression ({exc})") from None
    user_fp = data_fingerprint(opts.data) if opts.data else None

    plans = []
    fingerprints: dict[str, Any] = {}
    for spec in specs:
        if opts.profile not in spec.profiles:
            raise SpecError(f"{spec.path}: profiles: no profile '{opts.profile}'")
        profile = spec.profiles[opts.profile]
        n_seeds = opts.seeds if opts.seeds is not None else profile.seeds
        if not 1 <= n_seeds <= MAX_SEEDS:
            raise HandsError(f"--seeds {n_seeds}: must be between 1 and {MAX_SEEDS}")
        seeds = list(range(n_seeds))
        defaults = spec.paper.load_defaults()
        base = merge(merge(defaults, spec.base_overrides()), profile.overrides)
        if sets:
            try:
                check_overrides(defaults, sets, spec.paper.open_sections)
                check_ranges(sets, spec.paper.load_ranges())
            except OverrideError as exc:
                raise HandsError(f"--set {exc.path}: {exc.message} (table {spec.table})") from None
        if spec.paper.name not in fingerprints:
            try:
                fingerprints[spec.paper.name] = code_fingerprint(spec.paper.run_row)
            except (OSError, SyntaxError) as exc:
                raise HandsError(
                    f"paper {spec.paper.name}: cannot read the source of {spec.paper.run_row} ({exc})"
                ) from None
        code = fingerprints[spec.paper.name]
        items = []
        for row in spec.rows:
            if row.published_only:
                continue
            selected = rows_re is None or bool(rows_re.search(row.name))
            config = merge(merge(base, row.overrides), sets)
            _check_trainer(config.get("trainer") or {}, spec)
            data_fp = synthetic_data_fingerprint(config.get("data", {}), code.generator_versions, user_fp)
            for seed in seeds:
                identity = {"paper": spec.paper.name, "config": config, "seed": seed}
                payload = {
                    **identity,
                    "paper_version": spec.paper.version,
                    "data": data_fp,
                    "hand_model": hand_model_id,
                    "code": code.digest,
                }
                items.append(
                    Item(
                        spec,
                        row,
                        seed,
                        config,
                        stable_hash(payload),
                        data_fp,
                        selected,
                        row_hash=stable_hash(identity),
                        code_fp=code.digest,
                        generators=dict(code.generator_versions),
                    )
                )
        if rows_re is not None and not any(i.selected for i in items) and len(specs) == 1:
            names = ", ".join(r.name for r in spec.rows)
            raise HandsError(f"--rows {opts.rows!r} matches no row of table {spec.table} (rows: {names})")
        plans.append(TablePlan(spec, items, seeds))
    return plans


#: Lightning strategies whose launcher re-runs the command line once per extra process (``hands reproduce`` itself).
_RELAUNCHING = ("ddp", "fsdp", "deepspeed")
_IN_PROCESS = ("ddp_spawn", "ddp_fork", "ddp_notebook")


def _check_trainer(trainer: dict[str, Any], spec: Spec) -> None:
    """Refuse a multi-process strategy that would re-launch ``hands reproduce`` for every rank.

    Lightning's ``ddp``/``fsdp``/``deepspeed`` start their extra processes by running the same command line again;
    each copy would be a whole reproduction of its own. ``ddp_spawn`` starts them inside the row and works; several
    machines scale out by sharing one MLflow server (they split the rows).
    """
    strategy = str(trainer.get("strategy", "auto"))
    devices, nodes = str(trainer.get("devices", 1)), str(trainer.get("num_nodes", 1))
    multi = devices not in ("1", "[0]", "auto") or nodes != "1"
    if multi and strategy.startswith(_RELAUNCHING) and not strategy.startswith(_IN_PROCESS):
        raise HandsError(
            f"trainer.strategy={strategy} (table {spec.table}): Lightning would re-run `hands reproduce` once per "
            "process; use trainer.strategy=ddp_spawn on one machine, or run the command on several machines that "
            "share one MLflow server (they split the rows)"
        )


def _progress(console):
    """The rich progress bar of a reproduction (table · row · seed, count, elapsed, ETA)."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        SpinnerColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        SpinnerColumn(),
        TextColumn("table [bold]{task.fields[table]}[/] · {task.fields[row]} · seed {task.fields[seed]}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )


def _store_exists(uri: str) -> bool:
    """Whether the store at ``uri`` exists (a tracking server is assumed to)."""
    if uri.startswith("sqlite:///"):
        return Path(uri.removeprefix("sqlite:///")).exists()
    return True


def _check_writable(project: Project, uri: str) -> None:
    """Refuse, in one line, a read-only project before anything runs (the store, data cache and tables)."""
    folders = [project.tables, project.cache]
    if uri.startswith("sqlite:///"):
        folders.append(Path(uri.removeprefix("sqlite:///")).parent)
    for folder in folders:
        existing = folder
        while not existing.exists() and existing.parent != existing:
            existing = existing.parent
        try:
            fd, probe = tempfile.mkstemp(prefix=".hands-probe-", dir=existing)
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            raise HandsError(
                f"{existing}: cannot write ({exc.strerror}); `hands reproduce` keeps its runs, data cache and "
                "tables in the project (or give --tracking-uri and HANDS_CACHE elsewhere)"
            ) from None


_SIGNAL: dict[str, int | None] = {"signum": None}


@contextlib.contextmanager
def _handle_signals() -> Iterator[None]:
    """Turn SIGTERM (what ``timeout``, schedulers and ``kill`` send) and SIGINT into :class:`Interrupted`.

    The first signal unwinds the run (rows in flight and the table's parent run are marked KILLED); further
    signals while it unwinds are ignored, so the bookkeeping finishes. The previous handlers come back at the end.
    """
    _SIGNAL["signum"] = None
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, _frame):
        """Raise :class:`Interrupted` for the first signal only."""
        if _SIGNAL["signum"] is None:
            _SIGNAL["signum"] = signum
            raise Interrupted(signum)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def reproduce(project: Project, opts: Options, console=None) -> int:
    """Run ``hands reproduce``; return the exit code (0 ok, 1 failed rows).

    Raises:
        HandsError: bad input, a read-only project, a full disk or an unreachable store (one line).
        Interrupted: Ctrl-C or SIGTERM, after the runs in flight are marked KILLED.
    """
    from rich.console import Console

    console = console or Console(stderr=True)
    specs = load_specs(project, opts.tables, opts.all)
    if not specs:
        console.print(f"no specs in {project.experiments}: nothing to reproduce")
        return 0
    if any(s.paper.uses_hand_model for s in specs) or opts.hand_model:
        hm_source, hm_id = resolve_hand_model(opts.hand_model)
    else:
        hm_source, hm_id = "builtin", "none"
    if opts.data is not None and not Path(opts.data).exists():
        from hands.errors import DataError

        raise DataError(f"{opts.data}: no such data folder")
    plans = build_plan(project, specs, opts, hm_id)
    uri = project.tracking_uri(opts.tracking_uri)

    if opts.dry_run:
        return _dry_run(plans, uri, project, opts, hm_id, console)

    from hands.harness.tracking import Heartbeat, Tracker, redact_uri, storage_error

    _check_writable(project, uri)
    with _handle_signals():
        try:
            tracker = Tracker(uri, project.artifact_root)
            tracker.mark_dead(dict.fromkeys(experiment_name(s) for s in specs))
            commit, dirty = git_state(project.root)
            versions = package_versions()
            common_tags = {
                "hands.git_commit": commit,
                "hands.git_dirty": str(dirty).lower(),
                "hands.profile": opts.profile,
                "hands.hand_model_id": hm_id,
                "hands.versions": json.dumps(versions, sort_keys=True),
                **process_owner(),
            }
            with tempfile.TemporaryDirectory(prefix="hands-art-") as scratch:
                heartbeat = Heartbeat(tracker)
                session = Session(
                    project, opts, tracker, uri, hm_source, hm_id, commit, dirty, versions, common_tags,
                    Path(scratch), heartbeat,
                )  # fmt: skip
                if opts.worker:
                    session.started = float(os.environ.get(_T0_ENV, session.started))
                    session.common_tags["hands.worker"] = "true"
                try:
                    if opts.worker:
                        return _work(session, plans, console)
                    jobs = session.jobs = _jobs(opts, plans)
                    if jobs == 1:
                        return _reproduce_plans(session, plans, console)
                    with _workers(session, jobs, console):
                        _work(session, plans, console)
                        return _reproduce_plans(session, plans, console)
                finally:
                    heartbeat.stop()
        except KeyboardInterrupt:
            raise Interrupted(_SIGNAL["signum"] or signal.SIGINT) from None
        except HandsError:
            raise
        except Exception as exc:
            err = storage_error(exc, redact_uri(uri))
            if err is None:
                raise
            raise err from None


_SLOT_ENV = "HANDS_WORKER_SLOT"  # "k/N": this process is worker k of N (the parent is 0)
_T0_ENV = "HANDS_INVOCATION_T0"  # the parent's start time, so workers under --force reuse rows computed since


def _jobs(opts: Options, plans: list[TablePlan]) -> int:
    """Processes that train rows at once: ``--jobs``, else the largest ``jobs`` of the plans' profiles, capped at
    the CPU cores (a spec cannot ask a 1-core machine for 2), and at the rows that may need training."""
    rows = sum(1 for p in plans for i in p.items if i.selected)
    if opts.jobs is not None:
        return max(1, min(opts.jobs, rows))
    wanted = max((p.spec.profiles[opts.profile].jobs for p in plans), default=1)
    return max(1, min(wanted, os.cpu_count() or 1, rows))


def _threads(jobs: int) -> int:
    """Torch threads per process when ``jobs`` processes share the machine's cores."""
    return max(1, (os.cpu_count() or 1) // jobs)


@contextlib.contextmanager
def _workers(s: Session, jobs: int, console) -> Iterator[None]:
    """Start ``jobs - 1`` worker processes of this command (``--worker``), set this process's torch threads to its
    share of the cores, and wait for the workers at the end (terminate them if this process is interrupted).

    A worker's output goes to ``.hands/logs/worker-<n>.log``. A worker that fails leaves its rows to this process
    (their claims die with it), so the tables are complete either way.
    """
    import torch

    threads = _threads(jobs)
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    env = {
        **os.environ,
        _T0_ENV: f"{s.started:.3f}",
        "OMP_NUM_THREADS": str(threads),
        "MKL_NUM_THREADS": str(threads),
    }
    if s.opts.tracking_uri is None:
        env["MLFLOW_TRACKING_URI"] = s.uri  # the same store, whatever the workers' environment says
    logs = s.project.state / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    argv = [a for a in s.opts.argv if a != "--worker"]
    procs: list[tuple[subprocess.Popen, Path]] = []
    try:
        for n in range(1, jobs):
            log = logs / f"worker-{n}.log"
            with open(log, "w") as out:
                cmd = [sys.executable, "-m", "hands", *argv, "--worker"]
                slot = {**env, _SLOT_ENV: f"{n}/{jobs}"}
                procs.append((subprocess.Popen(cmd, env=slot, stdout=out, stderr=subprocess.STDOUT), log))
        console.print(
            f"{jobs} processes train rows at once ({threads} torch thread{'s' * (threads > 1)} each); "
            f"worker logs: {display_path(logs)}",
            highlight=False,
            soft_wrap=True,
        )
        yield
        for proc, log in procs:
            if proc.wait() != 0:
                console.print(f"worker {proc.pid} exited with {proc.returncode}: see {display_path(log)}")
    finally:
        torch.set_num_threads(previous)
        for proc, _ in procs:
            if proc.poll() is None:
                proc.terminate()
        for proc, _ in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=60)


def _work(s: Session, plans: list[TablePlan], console=None) -> int:
    """Train every selected row that no process has finished or claimed (the workers' loop, and the parent's first
    pass under ``--jobs``); its runs have no table parent. Returns 1 if a row failed, else 0."""
    failed = 0
    for item in work_order([i for plan in plans for i in plan.items], os.environ.get(_SLOT_ENV, "0/1")):
        if not item.selected or item.config_hash in s.computed:
            continue
        exp = experiment_name(item.spec)
        if _found(s, item) is not None:
            continue
        tags = {**_row_tags(s, item), "hands.origin": "computed"}
        run_id = s.tracker.claim(exp, f"{item.row.name} · seed {item.seed}", tags, None, item.config_hash)
        if run_id is None:  # another process trains it
            continue
        started = time.time()
        record = _compute(s, item, None, run_id)
        s.computed[item.config_hash] = record
        failed |= record.status == "failed"
        if console is not None:  # one plain line per row: the tables' progress bar comes only afterwards
            what = "computed" if record.status == "finished" else f"FAILED ({record.error})"
            console.print(
                f"table {item.spec.table} · {item.row.name} · seed {item.seed}: {what} in "
                f"{time.time() - started:.0f} s (pid {os.getpid()}) · elapsed "
                f"{(time.time() - s.started) / 60:.1f} min",
                highlight=False,
                soft_wrap=True,
            )
    return int(failed)


def work_order(items: Sequence, slot: str) -> list:
    """``items`` rotated for the process in ``slot`` (``"k/N"``, module docstring): it starts ``k / N`` of the way
    down the list and wraps around, so every process still visits every item. A malformed slot means ``0/1``."""
    try:
        k, n = (int(x) for x in slot.split("/"))
    except ValueError:
        k, n = 0, 1
    if not items or n < 1 or not 0 <= k < n:
        return list(items)
    start = (k * len(items)) // n
    return list(items[start:]) + list(items[:start])


def _found(s: Session, item: Item):
    """The finished run to reuse for ``item``: any, or under ``--force`` one computed during this invocation."""
    found = s.tracker.find_reusable(experiment_name(item.spec), item.config_hash)
    if found is not None and s.opts.force and found.info.start_time < s.started * 1000:
        return None
    return found


def _reproduce_plans(s: Session, plans: list[TablePlan], console) -> int:
    """Every table of the invocation, one after the other; the exit code (1 if a row failed)."""
    failed: list[str] = []
    total = sum(1 for p in plans for i in p.items if i.selected)
    progress = _progress(console)
    task = progress.add_task("reproduce", total=total, table="", row="", seed="")
    counter = {"done": 0, "total": total, "t0": time.time()}
    with progress:
        for plan in plans:
            result, out = _reproduce_table(s, plan, progress, task, counter, failed, console)
            status = "with failed rows" if result.failed_rows else "ok"
            console.print(
                f"table {plan.spec.table} ({s.opts.profile}): {display_path(out.markdown)} · "
                f"claims {result.score} hold · {status}" + (f"\n  note: {out.note}" if out.note else ""),
                highlight=False,
                soft_wrap=True,
            )
    if failed:
        console.print("[red]failed rows:[/]\n  " + "\n  ".join(failed))
        return 1
    return 0


def _reproduce_table(
    s: Session, plan: TablePlan, progress, task, counter, failed: list[str], console
) -> tuple[TableResult, Published]:
    """One table: a parent run, its rows (computed, reused or waited for), the rendered table files.

    Any exception ends the parent run (KILLED for Ctrl-C/SIGTERM, FAILED otherwise) before it propagates.
    """
    spec = plan.spec
    exp = experiment_name(spec)
    # under --jobs every table's rows train together before any table is built: its wall time is the invocation's
    started = s.started if s.jobs > 1 else time.time()
    parent = s.tracker.create_run(
        exp,
        f"table {spec.table} · {s.opts.profile}",
        {
            **s.common_tags,
            "hands.kind": "table",
            "hands.table": spec.table,
            "hands.paper": spec.paper.name,
            "hands.spec_hash": spec.hash,
            "hands.seeds": ",".join(map(str, plan.seeds)),
            "hands.command": redact(s.opts.command, s.uri),
            "hands.data": str(s.opts.data) if s.opts.data else "synthetic",
            "hands.rows_regex": s.opts.rows or "",
            "hands.heartbeat": f"{time.time():.0f}",
        },
    )
    s.heartbeat.runs.add(parent)
    try:
        s.tracker.log_params(parent, {"profile": s.opts.profile, "seeds": len(plan.seeds), "spec": spec.path.name})
        results = {r.name: RowResult(r) for r in spec.rows}
        records: dict[int, RunRecord | None] = {}

        def done(index: int, item: Item, record: RunRecord | None) -> None:
            """Record one finished item (computed, reused, failed or not run) and report progress."""
            records[index] = record
            if record is not None and record.status == "failed":
                failed.append(f"{spec.table}/{item.row.name} (seed {item.seed}): {record.error}")
            if item.selected:
                progress.advance(task)
                counter["done"] += 1
                if not console.is_terminal:  # CI logs: one plain line per row x seed
                    _log_line(console, counter, item, record)

        waiting: dict[int, Item] = {}
        since = time.time()
        for index, item in enumerate(plan.items):
            if item.selected:
                progress.update(task, table=spec.table, row=item.row.name, seed=item.seed)
            outcome = _run_item(s, item, parent)
            if outcome is WAIT:
                waiting[index] = item
            else:
                done(index, item, outcome)
        while waiting:  # rows other processes are computing: reuse them when they finish, take over if they die
            for index, item in list(waiting.items()):
                progress.update(task, table=spec.table, row=f"{item.row.name} (computed elsewhere)", seed=item.seed)
                outcome = _look_again(s, item, parent, since)
                if outcome is not WAIT:
                    del waiting[index]
                    done(index, item, outcome)
            if waiting:
                time.sleep(WAIT_POLL_S)
        for index, item in enumerate(plan.items):
            record = records.get(index)
            if record is not None:
                results[item.row.name].runs.append(record)
        result = TableResult(spec, s.opts.profile, plan.seeds, [results[r.name] for r in spec.rows])
        out = _finish_table(s, result, parent, started)
        return result, out
    except BaseException as exc:
        status = "KILLED" if isinstance(exc, (KeyboardInterrupt, SystemExit)) else "FAILED"
        with contextlib.suppress(Exception):
            s.tracker.terminate(parent, status)
        raise
    finally:
        s.heartbeat.runs.discard(parent)


def _log_line(console, counter: dict[str, Any], item: Item, record: RunRecord | None) -> None:
    """One plain progress line (for logs, when stderr is not a terminal)."""
    done, total = counter["done"], counter["total"]
    elapsed = time.time() - counter["t0"]
    what = "not run" if record is None else (record.origin if record.status == "finished" else record.status)
    eta = elapsed / done * (total - done)
    console.print(
        f"[{done}/{total}] table {item.spec.table} · {item.row.name} · seed {item.seed}: {what} "
        f"· elapsed {elapsed / 60:.1f} min · ETA {eta / 60:.1f} min",
        highlight=False,
        soft_wrap=True,
    )


def _row_tags(s: Session, item: Item) -> dict[str, str]:
    """The tags of a child run of ``item`` (reused or computed)."""
    return {
        **s.common_tags,
        "hands.kind": "row",
        "hands.paper": item.spec.paper.name,
        "hands.table": item.spec.table,
        "hands.row": item.row.name,
        "hands.seed": str(item.seed),
        "hands.config_hash": item.config_hash,
        "hands.row_hash": item.row_hash,
        "hands.spec_hash": item.spec.hash,
        "hands.data_fingerprint": item.data_fp,
        "hands.code_fingerprint": item.code_fp,
        "hands.generator_versions": json.dumps(item.generators, sort_keys=True),
        "hands.heartbeat": f"{time.time():.0f}",
    }


def _run_item(s: Session, item: Item, parent: str) -> RunRecord | _Wait | None:
    """Reuse, compute, or (another process computes it) :data:`WAIT` for one item; None if unselected and new."""
    exp = experiment_name(item.spec)
    source: RunRecord | None = s.computed.get(item.config_hash)
    if source is None:
        # an unselected row reuses any finished run; a selected one under --force only a run of this invocation
        found = _found(s, item) if item.selected else s.tracker.find_reusable(exp, item.config_hash)
        if found is not None:
            source = _record_from_run(found, s.tracker, item.seed, s.scratch)
    if source is not None and source.status == "finished":
        return _reuse(s, item, parent, source)
    if not item.selected:
        return None
    if source is not None:  # failed earlier in this invocation: do not train the same config twice
        return RunRecord(seed=item.seed, status="failed", error=source.error, config_hash=item.config_hash)
    tags = {**_row_tags(s, item), "hands.origin": "computed"}
    run_id = s.tracker.claim(exp, f"{item.row.name} · seed {item.seed}", tags, parent, item.config_hash)
    if run_id is None:
        return WAIT
    record = _compute(s, item, parent, run_id)
    s.computed[item.config_hash] = record
    return record


def _look_again(s: Session, item: Item, parent: str, since: float) -> RunRecord | _Wait | None:
    """An item another process claimed: reuse its result, share its failure, keep waiting, or take it over."""
    exp = experiment_name(item.spec)
    found = s.tracker.find_reusable(exp, item.config_hash)
    if found is not None:
        return _reuse(s, item, parent, _record_from_run(found, s.tracker, item.seed, s.scratch))
    if s.tracker.claims(exp, item.config_hash):
        return WAIT
    latest = s.tracker.latest_computed(exp, "hands.config_hash", item.config_hash)
    if latest is not None and latest.info.status == "FAILED" and latest.info.start_time >= since * 1000 - 5000:
        tags = latest.data.tags
        error = f"{tags.get('hands.error', 'failed')} (in process {tags.get('hands.pid')} on {tags.get('hands.host')})"
        return RunRecord(seed=item.seed, status="failed", error=error, config_hash=item.config_hash)
    if latest is not None and owner_alive(latest.data.tags) is False:
        s.tracker.mark_dead([exp])  # the claimant died: its run becomes KILLED, and this process takes over
    return _run_item(s, item, parent)


def _reuse(s: Session, item: Item, parent: str, source: RunRecord) -> RunRecord:
    """A reused child run of ``parent`` that copies ``source``'s metrics (and names the run, commit and date)."""
    exp = experiment_name(item.spec)
    run_id = s.tracker.create_run(
        exp,
        f"{item.row.name} · seed {item.seed}",
        {
            **_row_tags(s, item),
            "hands.origin": "reused",
            "hands.reused_from": source.source_run_id,
            "hands.source_commit": source.computed_commit,
            "hands.source_started": source.computed_at,
            "hands.complete": "true",
        },
        parent=parent,
    )
    s.tracker.log_params(run_id, flatten(item.config))
    s.tracker.log_metrics(run_id, source.metrics)
    s.tracker.terminate(run_id, "FINISHED")
    return RunRecord(
        seed=item.seed,
        run_id=run_id,
        status="finished",
        metrics=dict(source.metrics),
        origin="reused",
        source_run_id=source.source_run_id,
        config_hash=item.config_hash,
        curves=source.curves,
        images=source.images,
        computed_commit=source.computed_commit,
        computed_at=source.computed_at,
    )


def _seed_everything(seed: int) -> None:
    """Seed python's, numpy's and torch's global generators with ``seed``."""
    import random

    import numpy as np
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _compute(s: Session, item: Item, parent: str | None, run_id: str) -> RunRecord:
    """Train and evaluate one item in its (claimed) child run ``run_id``; a failing row becomes a FAILED record.

    Raises:
        HandsError: bad user input inside the row, or the machine cannot store results (full disk, read-only).
        Interrupted: Ctrl-C or SIGTERM (the run is marked KILLED first).
    """
    from hands.harness.tracking import storage_error

    spec, tracker = item.spec, s.tracker
    s.heartbeat.runs.add(run_id)
    tracker.log_params(run_id, flatten(item.config))
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    record = RunRecord(
        seed=item.seed,
        run_id=run_id,
        source_run_id=run_id,
        config_hash=item.config_hash,
        computed_commit=_commit_label(s.commit, s.dirty),
        computed_at=when,
    )
    try:
        with tempfile.TemporaryDirectory(prefix="hands-row-") as tmp:
            ctx = RowContext(
                seed=item.seed,
                profile=s.opts.profile,
                table=spec.table,
                row=item.row.name,
                run_id=run_id,
                tracking_uri=tracker.uri,
                experiment=experiment_name(spec),
                data_dir=Path(s.opts.data).resolve() if s.opts.data else None,
                hand_model=s.hm_source,
                cache_dir=s.project.cache,
                work_dir=Path(tmp),
                trainer_overrides=dict(item.config.get("trainer", {}) or {}),
                code_fp=item.code_fp,
                data_fp=item.data_fp,
            )
            started = time.time()
            saved_uri = os.environ.get("MLFLOW_TRACKING_URI")  # Lightning's MLFlowLogger sets it process-wide
            try:
                run_row = spec.paper.load_run_row()
                _seed_everything(item.seed)
                with quiet_training():
                    metrics = run_row(item.config, ctx)
                metrics = _check_metrics(metrics, spec)
            except (KeyboardInterrupt, SystemExit):  # Lightning turns Ctrl-C into SystemExit(1)
                with contextlib.suppress(Exception):
                    tracker.set_tags(run_id, {"hands.error": "interrupted", "hands.claim": "done"})
                    tracker.terminate(run_id, "KILLED")
                raise Interrupted(_SIGNAL["signum"] or signal.SIGINT) from None
            except HandsError as exc:  # bad user input (a corrupt --data file, a wrong model file): stop, one line
                tracker.set_tags(run_id, {"hands.error": str(exc)[:500], "hands.claim": "done"})
                tracker.terminate(run_id, "FAILED")
                raise
            except Exception as exc:  # a failing row must not stop the table; a full disk stops everything
                fatal = storage_error(exc, str(s.project.root))
                reason = _reason(exc)
                with contextlib.suppress(Exception) if fatal else contextlib.nullcontext():
                    (Path(tmp) / "error.txt").write_text(traceback.format_exc())
                    tracker.log_artifact(run_id, Path(tmp) / "error.txt")
                    tracker.set_tags(run_id, {"hands.error": reason, "hands.claim": "done"})
                    tracker.terminate(run_id, "FAILED")
                if fatal is not None:
                    raise fatal from None
                record.status, record.error = "failed", reason
                return record
            finally:
                import gc

                gc.collect()  # Lightning's trainer/module cycles hold the row's data (GBs in the full profile)
                if saved_uri is None:
                    os.environ.pop("MLFLOW_TRACKING_URI", None)
                else:
                    os.environ["MLFLOW_TRACKING_URI"] = saved_uri
            metrics = {**metrics, "wall_time_s": time.time() - started}
            tracker.log_metrics(run_id, metrics)
            if (Path(tmp) / "artifacts").exists():
                for path in sorted((Path(tmp) / "artifacts").iterdir()):
                    if path.is_dir():
                        tracker.client.log_artifacts(run_id, str(path), path.name)
                    else:
                        tracker.log_artifact(run_id, path)
            # keep local copies of images for this invocation's figures
            keep = s.project.state / "images" / run_id
            for img_name, img_path in ctx.images.items():
                keep.mkdir(parents=True, exist_ok=True)
                dst = keep / img_name
                dst.write_bytes(Path(img_path).read_bytes())
                record.images[img_name] = str(dst)
            tracker.set_tags(run_id, {"hands.complete": "true", "hands.claim": "done"})
            tracker.terminate(run_id, "FINISHED")
    except BaseException as exc:  # also when storing the result failed, or a signal came after training
        interrupted = isinstance(exc, (KeyboardInterrupt, SystemExit))
        with contextlib.suppress(Exception):
            if tracker.run(run_id).info.status == "RUNNING":
                tracker.terminate(run_id, "KILLED" if interrupted else "FAILED")
        if interrupted and not isinstance(exc, Interrupted):
            raise Interrupted(_SIGNAL["signum"] or signal.SIGINT) from None
        raise
    finally:
        s.heartbeat.runs.discard(run_id)
    record.status = "finished"
    record.metrics = metrics
    record.curves = dict(ctx.curves)
    return record


def _commit_label(commit: str, dirty: bool) -> str:
    """``<sha>`` or ``<sha> (dirty)``."""
    return f"{commit}{' (dirty)' if dirty else ''}"


def _check_metrics(metrics: Any, spec: Spec) -> dict[str, float]:
    """``run_row``'s result as ``metric -> float``; every column's metric must be there and finite.

    A metric whose value is ``None`` is *undefined for this row* (a 2-D-only method has no 3-D error; a method that
    gave no estimate on any frame has no mean error): it is left out, its cell reads "n/a" and claims that need it
    cannot be checked. A NaN or infinite value is an error (a diverged training, a bug), never "n/a".
    """
    if not isinstance(metrics, dict):
        raise TypeError(f"run_row returned {type(metrics).__name__}, expected a dict of metric -> number")
    out = {}
    undefined = set()
    for key, value in metrics.items():
        if value is None:
            undefined.add(str(key))
            continue
        try:
            out[str(key)] = float(value)
        except (TypeError, ValueError):
            raise TypeError(f"metric {key!r} is not a number: {value!r}") from None
    for col in spec.columns:
        if col.key in undefined:
            continue
        if col.key not in out:
            raise KeyError(f"run_row returned no metric '{col.key}'")
        if not math.isfinite(out[col.key]):
            raise FloatingPointError(f"metric '{col.key}' is {out[col.key]}")
    return out


def _reason(exc: BaseException) -> str:
    """``<ExceptionClass>: <first line of its message>`` (at most 500 characters), a failed row's reason."""
    lines = str(exc).strip().splitlines()
    text = f"{exc.__class__.__name__}: {lines[0]}" if lines else exc.__class__.__name__
    return text[:500]


def _record_from_run(run, tracker, seed: int, scratch: Path) -> RunRecord:
    """A :class:`RunRecord` of a stored run; curves are read and images downloaded into ``scratch``."""
    tags = run.data.tags
    complete = tags.get("hands.complete") == "true"
    status = "finished" if complete and run.info.status == "FINISHED" else "failed"
    if run.info.status in ("RUNNING", "KILLED", "SCHEDULED") and not complete:
        status = "pending"
    origin = tags.get("hands.origin", "computed")
    source_id = tags.get("hands.reused_from", run.info.run_id) if origin == "reused" else run.info.run_id
    if origin == "reused":
        commit, when = tags.get("hands.source_commit", ""), tags.get("hands.source_started", "")
    else:
        commit = _commit_label(tags.get("hands.git_commit", "unknown"), tags.get("hands.git_dirty") == "true")
        when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(run.info.start_time / 1000))
    record = RunRecord(
        seed=seed,
        run_id=run.info.run_id,
        status=status,
        error=tags.get("hands.error", ""),
        metrics=dict(run.data.metrics),
        origin=origin,
        source_run_id=source_id,
        config_hash=tags.get("hands.config_hash", ""),
        computed_commit=commit,
        computed_at=when,
    )
    if status == "finished":
        folder = scratch / source_id
        curves_dir = tracker.download(source_id, "curves", folder)
        if curves_dir is not None and curves_dir.is_dir():
            for f in sorted(curves_dir.glob("*.json")):
                record.curves[f.stem] = json.loads(f.read_text())
        images_dir = tracker.download(source_id, "images", folder)
        if images_dir is not None and images_dir.is_dir():
            for f in sorted(images_dir.iterdir()):
                record.images[f.name] = str(f)
    return record


def _provenance(
    result: TableResult,
    *,
    command: str,
    commit: str,
    data: Path | None,
    hand_model: str,
    uri: str,
    parent: str,
    started: float,
    ended: float,
    versions: dict[str, str],
) -> dict[str, Any]:
    """The provenance section of a table: how, where and from which runs (and commits) it was made."""
    return {
        "command": redact(command, uri),
        "commit": commit,
        "profile": result.profile,
        "seeds": result.seeds,
        "data": str(data) if data else "synthetic (embedded generator)",
        "hand_model": hand_model,
        "tracking_uri": redact_uri(uri),
        "parent_run_id": parent,
        "wall_time_s": round(ended - started, 1),
        "started": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(started)),
        "versions": versions,
        "runs": [
            {
                "row": rr.row.name,
                "seed": r.seed,
                "run_id": r.run_id,
                "origin": r.origin,
                "source_run_id": r.source_run_id,
                "computed_commit": r.computed_commit,
                "computed_at": r.computed_at,
            }
            for rr in result.rows
            for r in rr.runs
        ],
    }


def _render(result: TableResult, project: Project, provenance: dict[str, Any]) -> Published:
    """Evaluate the claims, draw the figures and write the table files where they belong (tables.publish)."""
    result.claims = claims_mod.evaluate(result)
    result.provenance = provenance
    return publish(result, project.tables, project.root)


def _finish_table(s: Session, result: TableResult, parent: str, started: float) -> Published:
    """Render the table, log its files and claim score to the parent run, and end the parent FINISHED."""
    prov = _provenance(
        result,
        command=s.opts.command,
        commit=_commit_label(s.commit, s.dirty),
        data=s.opts.data,
        hand_model=s.hm_id,
        uri=s.uri,
        parent=parent,
        started=started,
        ended=time.time(),
        versions=s.versions,
    )
    tracker = s.tracker
    out = _render(result, s.project, prov)
    for path in out.paths:
        tracker.log_artifact(parent, path, "table")
    tracker.set_note(parent, out.markdown.read_text(encoding="utf-8"))
    tracker.log_metrics(
        parent,
        {
            "claims_held": sum(1 for c in result.claims if c.holds),
            "claims_total": len(result.claims),
            "failed_rows": len(result.failed_rows),
        },
    )
    tracker.set_tags(
        parent,
        {
            "hands.claims_score": result.score,
            "hands.failed_rows": ", ".join(r.row.name for r in result.failed_rows),
        },
    )
    tracker.terminate(parent, "FINISHED")
    return out


def _dry_run(plans: list[TablePlan], uri: str, project: Project, opts: Options, hm_id: str, console) -> int:
    """``--dry-run``: print each row x seed with what would happen and why; run and write nothing."""
    from rich.table import Table

    tracker = None
    if _store_exists(uri):
        from hands.harness.tracking import Tracker

        tracker = Tracker(uri, project.artifact_root)
    planned: set[str] = set()
    counts = {"compute": 0, "reuse": 0, "wait": 0}
    for plan in plans:
        title = f"table {plan.spec.table} · profile {opts.profile} · seeds {len(plan.seeds)}"
        lines = []
        for item in plan.items:
            action = _explain(tracker, item, opts, hm_id, planned)
            kind = action.split(" ", 1)[0].rstrip(":")
            if kind in counts:
                counts[kind] += 1
            if kind in ("compute", "wait"):
                planned.add(item.config_hash)
            lines.append((item.row.name, str(item.seed), item.config_hash, action))
        for row in plan.spec.rows:
            if row.published_only:
                lines.append((row.name, "-", "-", "published number only (not re-implemented)"))
        if console.is_terminal:
            table = Table(title=title)
            for col in ("row", "seed", "config hash", "action"):
                table.add_column(col)
            for line in lines:
                table.add_row(*line)
            console.print(table)
        else:  # a log or a pipe: one unwrapped line per row x seed
            console.print(title, highlight=False, soft_wrap=True)
            for name, seed, key, action in lines:
                console.print(f"  {name} · seed {seed} · {key}: {action}", highlight=False, soft_wrap=True)
    waits = f", {counts['wait']} computed by another process" if counts["wait"] else ""
    console.print(
        f"dry run: {counts['compute']} to compute, {counts['reuse']} to reuse{waits} · store {redact_uri(uri)}",
        highlight=False,
        soft_wrap=True,
    )
    return 0


def _explain(tracker, item: Item, opts: Options, hm_id: str, planned: set[str]) -> str:
    """What ``hands reproduce`` would do with one item, and why (one phrase, starting with the action)."""
    if item.config_hash in planned:
        return "reuse: computed earlier in this run"
    exp = experiment_name(item.spec)
    if tracker is not None and (not opts.force or not item.selected):
        found = tracker.find_reusable(exp, item.config_hash)
        if found is not None:
            tags = found.data.tags
            commit = _commit_label(tags.get("hands.git_commit", "unknown"), tags.get("hands.git_dirty") == "true")
            when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(found.info.start_time / 1000))
            return f"reuse run {found.info.run_id} (computed at commit {commit} on {when})"
    if not item.selected:
        return "skip (not selected by --rows, no earlier run)"
    if opts.force:
        return "compute: --force"
    if tracker is None:
        return "compute: no earlier run (no store yet)"
    claims = tracker.claims(exp, item.config_hash)
    if claims:
        tags = claims[0].data.tags
        return f"wait: run {claims[0].info.run_id} is being computed by pid {tags['hands.pid']} on {tags['hands.host']}"
    same = tracker.latest_computed(exp, "hands.config_hash", item.config_hash)
    if same is not None:
        why = same.data.tags.get("hands.error", "") or "incomplete"
        return f"compute: run {same.info.run_id} of the same key {same.info.status.lower()} ({why})"
    earlier = tracker.find_reusable_row(exp, item.row_hash)
    if earlier is None:
        return "compute: no earlier run"
    tags = earlier.data.tags
    changed = [
        what
        for what, key, now in (
            ("code", "hands.code_fingerprint", item.code_fp),
            ("data", "hands.data_fingerprint", item.data_fp),
            ("hand model", "hands.hand_model_id", hm_id),
        )
        if tags.get(key) != now
    ] or ["paper version"]
    commit = _commit_label(tags.get("hands.git_commit", "unknown"), tags.get("hands.git_dirty") == "true")
    return f"compute: {' and '.join(changed)} changed since run {earlier.info.run_id} (commit {commit})"


def render_from_store(project: Project, tables: Iterable[str], tracking_uri: str | None, console=None) -> int:
    """``hands tables``: re-render tables from the MLflow store without training."""
    from rich.console import Console

    from hands.harness.tracking import Tracker

    console = console or Console(stderr=True)
    specs = load_specs(project, list(tables), all_tables=not tables)
    uri = project.tracking_uri(tracking_uri)
    if not _store_exists(uri):
        raise HandsError(f"tracking URI {redact_uri(uri)}: no MLflow store yet; run `hands reproduce` first")
    tracker = Tracker(uri, project.artifact_root)
    missing = []
    with tempfile.TemporaryDirectory(prefix="hands-art-") as scratch:
        for spec in specs:
            exp = experiment_name(spec)
            parent = tracker.latest_parent(exp, spec.table)
            if parent is None:
                missing.append(spec.table)
                continue
            tags = parent.data.tags
            seeds = [int(x) for x in tags.get("hands.seeds", "0").split(",") if x != ""]
            results = {r.name: RowResult(r) for r in spec.rows}
            for child in sorted(tracker.children(exp, parent.info.run_id), key=lambda r: r.info.start_time):
                row = child.data.tags.get("hands.row")
                if row in results:
                    seed = int(child.data.tags.get("hands.seed", 0))
                    results[row].runs.append(_record_from_run(child, tracker, seed, Path(scratch)))
            profile = tags.get("hands.profile", "?")
            result = TableResult(spec, profile, seeds, [results[r.name] for r in spec.rows])
            end = parent.info.end_time or parent.info.start_time
            data = None if tags.get("hands.data", "synthetic") == "synthetic" else Path(tags["hands.data"])
            prov = _provenance(
                result,
                command=tags.get("hands.command", ""),
                commit=_commit_label(tags.get("hands.git_commit", "unknown"), tags.get("hands.git_dirty") == "true"),
                data=data,
                hand_model=tags.get("hands.hand_model_id", "?"),
                uri=uri,
                parent=parent.info.run_id,
                started=parent.info.start_time / 1000,
                ended=end / 1000,  # wall time of the original reproduction, not of this re-render
                versions=json.loads(tags.get("hands.versions", "{}")),
            )
            out = _render(result, project, prov)
            console.print(
                f"table {spec.table} ({result.profile}): re-rendered {display_path(out.markdown)} from "
                f"{parent.info.run_id}" + (f"\n  note: {out.note}" if out.note else ""),
                highlight=False,
                soft_wrap=True,
            )
    if missing:
        raise HandsError(
            f"no reproduction of table(s) {', '.join(missing)} in {redact_uri(uri)}; run `hands reproduce` first"
        )
    return 0
