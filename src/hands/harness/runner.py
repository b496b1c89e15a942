"""``hands reproduce``: rows x seeds of one or more tables, with MLflow runs, resume, and generated tables.

Order of work for each table: resolve every row x seed to a config (paper defaults <- spec data/defaults <- profile
<- row <- ``--set``) and a config hash; reuse a finished run with the same hash (from this invocation or the store)
unless ``--force``; otherwise train it through the paper's ``run_row``. A row that raises is recorded as FAILED
with its reason and the table still renders. Ctrl-C (or a killed process) loses at most the row in flight.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
import time
import traceback
from collections.abc import Iterable, Sequence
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
from hands.harness.project import Project, data_fingerprint, file_id, git_state, package_versions
from hands.harness.results import RowResult, RunRecord, TableResult
from hands.harness.spec import MAX_SEEDS, Row, Spec, available_specs, display_path, load_spec, spec_path
from hands.harness.tables import Published, publish
from hands.harness.tracking import redact, redact_uri


@dataclass
class Options:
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


@dataclass
class Item:
    spec: Spec
    row: Row
    seed: int
    config: dict[str, Any]
    config_hash: str
    data_fp: str
    selected: bool  # matched --rows: computed if needed; unselected rows are only looked up


@dataclass
class TablePlan:
    spec: Spec
    items: list[Item]
    seeds: list[int]


def experiment_name(spec: Spec) -> str:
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
    try:
        from hands.models import hand_model_id

        return hand_model_id(source, "right")
    except ImportError:
        if source == "builtin":
            return "builtin"
        return "file-" + file_id(Path(source))


def build_plan(project: Project, specs: list[Spec], opts: Options, hand_model_id: str) -> list[TablePlan]:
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
        items = []
        for row in spec.rows:
            if row.published_only:
                continue
            selected = rows_re is None or bool(rows_re.search(row.name))
            config = merge(merge(base, row.overrides), sets)
            for seed in seeds:
                data_fp = user_fp or f"synthetic-{stable_hash(config.get('data', {}))}"
                payload = {
                    "paper": spec.paper.name,
                    "paper_version": spec.paper.version,
                    "config": config,
                    "seed": seed,
                    "data": data_fp,
                    "hand_model": hand_model_id,
                }
                items.append(Item(spec, row, seed, config, stable_hash(payload), data_fp, selected))
        if rows_re is not None and not any(i.selected for i in items) and len(specs) == 1:
            names = ", ".join(r.name for r in spec.rows)
            raise HandsError(f"--rows {opts.rows!r} matches no row of table {spec.table} (rows: {names})")
        plans.append(TablePlan(spec, items, seeds))
    return plans


def _progress(console):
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
    if uri.startswith("sqlite:///"):
        return Path(uri.removeprefix("sqlite:///")).exists()
    return True


def reproduce(project: Project, opts: Options, console=None) -> int:
    """Run ``hands reproduce``; return the exit code (0 ok, 1 failed rows). Bad input raises HandsError."""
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
        return _dry_run(plans, uri, project, opts, console)

    from hands.harness.tracking import Tracker

    tracker = Tracker(uri, project.artifact_root)
    commit, dirty = git_state(project.root)
    versions = package_versions()
    common_tags = {
        "hands.git_commit": commit,
        "hands.git_dirty": str(dirty).lower(),
        "hands.profile": opts.profile,
        "hands.hand_model_id": hm_id,
        "hands.versions": json.dumps(versions, sort_keys=True),
    }
    session: dict[str, RunRecord] = {}  # config hash -> computed record in this invocation
    failed: list[str] = []
    total = sum(1 for p in plans for i in p.items if i.selected)
    progress = _progress(console)
    task = progress.add_task("reproduce", total=total, table="", row="", seed="")
    done, t0 = 0, time.time()
    with progress:
        for plan in plans:
            spec = plan.spec
            exp = experiment_name(spec)
            started = time.time()
            parent = tracker.create_run(
                exp,
                f"table {spec.table} · {opts.profile}",
                {
                    **common_tags,
                    "hands.kind": "table",
                    "hands.table": spec.table,
                    "hands.paper": spec.paper.name,
                    "hands.spec_hash": spec.hash,
                    "hands.seeds": ",".join(map(str, plan.seeds)),
                    "hands.command": redact(opts.command, uri),
                    "hands.data": str(opts.data) if opts.data else "synthetic",
                    "hands.rows_regex": opts.rows or "",
                },
            )
            tracker.log_params(parent, {"profile": opts.profile, "seeds": len(plan.seeds), "spec": spec.path.name})
            results = {r.name: RowResult(r) for r in spec.rows}
            try:
                for item in plan.items:
                    if item.selected:
                        progress.update(task, table=spec.table, row=item.row.name, seed=item.seed)
                    record = _run_item(item, tracker, parent, exp, session, opts, project, hm_source, common_tags)
                    if record is not None:
                        results[item.row.name].runs.append(record)
                        if record.status == "failed":
                            failed.append(f"{spec.table}/{item.row.name} (seed {item.seed}): {record.error}")
                    if item.selected:
                        progress.advance(task)
                        done += 1
                        if not console.is_terminal:  # CI logs: one plain line per row x seed
                            _log_line(console, done, total, item, record, time.time() - t0)
            except KeyboardInterrupt:
                tracker.terminate(parent, "KILLED")
                raise
            result = TableResult(spec, opts.profile, plan.seeds, [results[r.name] for r in spec.rows])
            out = _finish_table(result, tracker, parent, project, opts, uri, started, commit, dirty, hm_id, versions)
            status = "with failed rows" if result.failed_rows else "ok"
            console.print(
                f"table {spec.table} ({opts.profile}): {display_path(out.markdown)} · "
                f"claims {result.score} hold · {status}" + (f"\n  note: {out.note}" if out.note else ""),
                highlight=False,
                soft_wrap=True,
            )
    if failed:
        console.print("[red]failed rows:[/]\n  " + "\n  ".join(failed))
        return 1
    return 0


def _log_line(console, done: int, total: int, item: Item, record: RunRecord | None, elapsed: float) -> None:
    what = "not run" if record is None else (record.origin if record.status == "finished" else record.status)
    eta = elapsed / done * (total - done)
    console.print(
        f"[{done}/{total}] table {item.spec.table} · {item.row.name} · seed {item.seed}: {what} "
        f"· elapsed {elapsed / 60:.1f} min · ETA {eta / 60:.1f} min",
        highlight=False,
        soft_wrap=True,
    )


def _run_item(
    item: Item,
    tracker,
    parent: str,
    exp: str,
    session: dict[str, RunRecord],
    opts: Options,
    project: Project,
    hm_source: str,
    common_tags: dict[str, str],
) -> RunRecord | None:
    spec = item.spec
    tags = {
        **common_tags,
        "hands.kind": "row",
        "hands.paper": spec.paper.name,
        "hands.table": spec.table,
        "hands.row": item.row.name,
        "hands.seed": str(item.seed),
        "hands.config_hash": item.config_hash,
        "hands.spec_hash": spec.hash,
        "hands.data_fingerprint": item.data_fp,
    }
    name = f"{item.row.name} · seed {item.seed}"
    source: RunRecord | None = session.get(item.config_hash)
    if source is None and (not opts.force or not item.selected):
        found = tracker.find_reusable(exp, item.config_hash)
        if found is not None:
            source = _record_from_run(found, tracker, item.seed)
    if source is not None and source.status == "finished":
        run_id = tracker.create_run(
            exp,
            name,
            {
                **tags,
                "hands.origin": "reused",
                "hands.reused_from": source.source_run_id,
                "hands.complete": "true",
            },
            parent=parent,
        )
        tracker.log_params(run_id, flatten(item.config))
        tracker.log_metrics(run_id, source.metrics)
        tracker.terminate(run_id, "FINISHED")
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
        )
    if not item.selected:
        return None
    if source is not None:  # failed earlier in this invocation: do not train the same config twice
        return RunRecord(seed=item.seed, status="failed", error=source.error, config_hash=item.config_hash)
    record = _compute(item, tracker, parent, exp, tags, name, project, opts, hm_source)
    session[item.config_hash] = record
    return record


def _seed_everything(seed: int) -> None:
    import random

    import numpy as np
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _compute(item, tracker, parent, exp, tags, name, project, opts, hm_source) -> RunRecord:
    spec = item.spec
    run_id = tracker.create_run(exp, name, {**tags, "hands.origin": "computed"}, parent=parent)
    tracker.log_params(run_id, flatten(item.config))
    record = RunRecord(seed=item.seed, run_id=run_id, source_run_id=run_id, config_hash=item.config_hash)
    with tempfile.TemporaryDirectory(prefix="hands-row-") as tmp:
        ctx = RowContext(
            seed=item.seed,
            profile=opts.profile,
            table=spec.table,
            row=item.row.name,
            run_id=run_id,
            tracking_uri=tracker.uri,
            experiment=exp,
            data_dir=Path(opts.data).resolve() if opts.data else None,
            hand_model=hm_source,
            cache_dir=project.cache,
            work_dir=Path(tmp),
            trainer_overrides=dict(item.config.get("trainer", {}) or {}),
        )
        started = time.time()
        saved_uri = os.environ.get("MLFLOW_TRACKING_URI")  # Lightning's MLFlowLogger sets it process-wide
        try:
            run_row = spec.paper.load_run_row()
            _seed_everything(item.seed)
            with quiet_training():
                metrics = run_row(item.config, ctx)
            metrics = _check_metrics(metrics, spec)
        except (KeyboardInterrupt, SystemExit):
            tracker.set_tags(run_id, {"hands.error": "interrupted"})
            tracker.terminate(run_id, "KILLED")
            raise KeyboardInterrupt from None
        except HandsError as exc:  # bad user input (a corrupt --data file, a wrong model file): stop, one line
            tracker.set_tags(run_id, {"hands.error": str(exc)[:500]})
            tracker.terminate(run_id, "FAILED")
            tracker.terminate(parent, "FAILED")
            raise
        except Exception as exc:  # a failing row must not stop the table
            reason = _reason(exc)
            (Path(tmp) / "error.txt").write_text(traceback.format_exc())
            tracker.log_artifact(run_id, Path(tmp) / "error.txt")
            tracker.set_tags(run_id, {"hands.error": reason})
            tracker.terminate(run_id, "FAILED")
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
        keep = project.state / "images" / run_id
        for img_name, img_path in ctx.images.items():
            keep.mkdir(parents=True, exist_ok=True)
            dst = keep / img_name
            dst.write_bytes(Path(img_path).read_bytes())
            record.images[img_name] = str(dst)
        tracker.set_tags(run_id, {"hands.complete": "true"})
        tracker.terminate(run_id, "FINISHED")
    record.status = "finished"
    record.metrics = metrics
    record.curves = dict(ctx.curves)
    return record


def _check_metrics(metrics: Any, spec: Spec) -> dict[str, float]:
    if not isinstance(metrics, dict):
        raise TypeError(f"run_row returned {type(metrics).__name__}, expected a dict of metric -> number")
    out = {}
    for key, value in metrics.items():
        try:
            out[str(key)] = float(value)
        except (TypeError, ValueError):
            raise TypeError(f"metric {key!r} is not a number: {value!r}") from None
    for col in spec.columns:
        if col.key not in out:
            raise KeyError(f"run_row returned no metric '{col.key}'")
        if not math.isfinite(out[col.key]):
            raise FloatingPointError(f"metric '{col.key}' is {out[col.key]}")
    return out


def _reason(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    text = f"{exc.__class__.__name__}: {lines[0]}" if lines else exc.__class__.__name__
    return text[:500]


def _record_from_run(run, tracker, seed: int) -> RunRecord:
    complete = run.data.tags.get("hands.complete") == "true"
    status = "finished" if complete and run.info.status == "FINISHED" else "failed"
    if run.info.status in ("RUNNING", "KILLED", "SCHEDULED") and not complete:
        status = "pending"
    origin = run.data.tags.get("hands.origin", "computed")
    source_id = run.data.tags.get("hands.reused_from", run.info.run_id) if origin == "reused" else run.info.run_id
    record = RunRecord(
        seed=seed,
        run_id=run.info.run_id,
        status=status,
        error=run.data.tags.get("hands.error", ""),
        metrics=dict(run.data.metrics),
        origin=origin,
        source_run_id=source_id,
        config_hash=run.data.tags.get("hands.config_hash", ""),
    )
    if status == "finished":
        tmp = Path(tempfile.mkdtemp(prefix="hands-art-"))
        curves_dir = tracker.download(source_id, "curves", tmp)
        if curves_dir is not None and curves_dir.is_dir():
            for f in sorted(curves_dir.glob("*.json")):
                record.curves[f.stem] = json.loads(f.read_text())
        images_dir = tracker.download(source_id, "images", tmp)
        if images_dir is not None and images_dir.is_dir():
            for f in sorted(images_dir.iterdir()):
                record.images[f.name] = str(f)
    return record


def _provenance(result, opts, uri, parent, started, ended, commit, dirty, hm_id, versions) -> dict[str, Any]:
    return {
        "command": redact(opts.command, uri),
        "commit": f"{commit}{' (dirty)' if dirty else ''}",
        "profile": result.profile,
        "seeds": result.seeds,
        "data": str(opts.data) if opts.data else "synthetic (embedded generator)",
        "hand_model": hm_id,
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


def _finish_table(result, tracker, parent, project, opts, uri, started, commit, dirty, hm_id, versions) -> Published:
    prov = _provenance(result, opts, uri, parent, started, time.time(), commit, dirty, hm_id, versions)
    out = _render(result, project, prov)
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


def _dry_run(plans: list[TablePlan], uri: str, project: Project, opts: Options, console) -> int:
    from rich.table import Table

    tracker = None
    if _store_exists(uri):
        from hands.harness.tracking import Tracker

        tracker = Tracker(uri, project.artifact_root)
    seen: set[str] = set()
    n_compute = n_reuse = 0
    for plan in plans:
        exp = experiment_name(plan.spec)
        table = Table(title=f"table {plan.spec.table} · profile {opts.profile} · seeds {len(plan.seeds)}")
        for col in ("row", "seed", "config hash", "action"):
            table.add_column(col)
        for item in plan.items:
            lookup = tracker is not None and (not opts.force or not item.selected)
            found = tracker.find_reusable(exp, item.config_hash) if lookup and item.config_hash not in seen else None
            if item.config_hash in seen:
                action = "reuse (computed earlier in this run)"
            elif found is not None:
                action = f"reuse run {found.info.run_id}"
            elif item.selected:
                action = "compute" + (" (--force)" if opts.force else "")
            else:
                action = "skip (not selected by --rows, no earlier run)"
            if action.startswith("reuse"):
                n_reuse += 1
            elif action.startswith("compute"):
                n_compute += 1
                seen.add(item.config_hash)
            table.add_row(item.row.name, str(item.seed), item.config_hash, action)
        for row in plan.spec.rows:
            if row.published_only:
                table.add_row(row.name, "-", "-", "published number only (not re-implemented)")
        console.print(table)
    console.print(f"dry run: {n_compute} to compute, {n_reuse} to reuse · store {redact_uri(uri)}")
    return 0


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
    for spec in specs:
        exp = experiment_name(spec)
        parent = tracker.latest_parent(exp, spec.table)
        if parent is None:
            missing.append(spec.table)
            continue
        tags = parent.data.tags
        seeds = [int(s) for s in tags.get("hands.seeds", "0").split(",") if s != ""]
        results = {r.name: RowResult(r) for r in spec.rows}
        for child in sorted(tracker.children(exp, parent.info.run_id), key=lambda r: r.info.start_time):
            row = child.data.tags.get("hands.row")
            if row in results:
                rec = _record_from_run(child, tracker, int(child.data.tags.get("hands.seed", 0)))
                results[row].runs.append(rec)
        result = TableResult(spec, tags.get("hands.profile", "?"), seeds, [results[r.name] for r in spec.rows])
        end = parent.info.end_time or parent.info.start_time
        opts = Options(tables=[spec.table], profile=result.profile, command=tags.get("hands.command", ""))
        opts.data = None if tags.get("hands.data", "synthetic") == "synthetic" else Path(tags["hands.data"])
        commit, dirty = tags.get("hands.git_commit", "unknown"), tags.get("hands.git_dirty") == "true"
        versions = json.loads(tags.get("hands.versions", "{}"))
        started = parent.info.start_time / 1000
        prov = _provenance(
            result,
            opts,
            uri,
            parent.info.run_id,
            started,
            end / 1000,
            commit,
            dirty,
            tags.get("hands.hand_model_id", "?"),
            versions,
        )  # wall time of the original reproduction, not of this re-render
        out = _render(result, project, prov)
        console.print(
            f"table {spec.table} ({result.profile}): re-rendered {display_path(out.markdown)} from {parent.info.run_id}"
            + (f"\n  note: {out.note}" if out.note else ""),
            highlight=False,
            soft_wrap=True,
        )
    if missing:
        raise HandsError(
            f"no reproduction of table(s) {', '.join(missing)} in {redact_uri(uri)}; run `hands reproduce` first"
        )
    return 0
