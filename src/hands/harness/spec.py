"""Experiment specs (``experiments/table-<id>.yaml``): loading and validation before anything trains.

A spec names the paper, the data, the rows (overrides on the paper's defaults), the columns (metric keys with units
and the better direction), per-profile budgets and seeds, the published numbers and the claims to check. Every
problem is reported as ONE line naming the file and the key::

    experiments/table-4.1.yaml: rows[2].overrides.loss.dissim: expected a number, got 'yes'

Claims are structured data, never evaluated code; see :data:`CLAIM_KINDS`.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hands.errors import SpecError
from hands.harness.config import (
    OverrideError,
    check_overrides,
    check_ranges,
    expand_dotted,
    load_yaml,
    merge,
    stable_hash,
)
from hands.registry import Paper, get_paper

PROFILES = ("tiny", "smoke", "full", "paper")  # increasing budget: a table is never replaced by a lower profile's
#: Profiles every spec must define; ``paper`` (the thesis's own scale, for a GPU) is optional.
REQUIRED_PROFILES = ("tiny", "smoke", "full")
#: The most rows a profile may train at once (``jobs``; ``--jobs`` has the same limit).
MAX_JOBS = 64
#: The most seeds a profile or ``--seeds`` may ask for (every seed trains every row once).
MAX_SEEDS = 100

#: claim kind -> (required fields, optional fields). Row fields name rows, ``column`` names a column label.
CLAIM_KINDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "best": (("row", "column"), ("among",)),  # row is best in column (by the column's direction)
    "better": (("a", "b", "column"), ()),  # a beats every row in b (str or list) by the column's direction
    "less": (("a", "b", "column"), ("factor",)),  # mean(a) < factor x mean(b), literally (factor 1 by default)
    "greater": (("a", "b", "column"), ("factor",)),  # mean(a) > factor x mean(b), literally (e.g. "50x slower")
    "within": (("row", "column"), ("of_published", "abs")),  # |repro - published| <= tolerance
    "range": (("row", "column"), ("min", "max")),  # min <= repro <= max
    # a curve the row logged (mean over seeds) never moves against ``direction`` ("decreasing" by default) by more
    # than ``tolerance`` (curve units, default 0) from one point to the next; finite points only
    "monotone": (("row", "curve"), ("direction", "tolerance")),
}
#: Claim kinds that read a logged curve instead of a column (they have no ``column``).
CURVE_CLAIMS = ("monotone",)
MONOTONE_DIRECTIONS = ("decreasing", "increasing")
_CLAIM_COMMON = ("kind", "text", "source")
FIGURE_KINDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "bars": ((), ("columns", "title")),  # reproduced vs published, one panel per column
    "curves": (("curve",), ("rows", "title", "x_label", "y_label")),  # a curve every row logged
    "image": (("row", "artifact"), ("title",)),  # a picture a row logged (e.g. predictions on test frames)
}


@dataclass(frozen=True)
class Column:
    key: str  # metric key the paper's run_row returns
    label: str  # column header, as in the thesis (e.g. "Unlab-15")
    unit: str  # e.g. "mm", "px", "" for unitless
    better: str  # "lower" or "higher"
    decimals: int = 2


@dataclass(frozen=True)
class Row:
    name: str
    overrides: dict[str, Any]
    published_as: str | None = None  # name of the published row this reproduces, when it differs
    published_only: bool = False  # not re-implemented: the table shows the published number only
    note: str = ""

    @property
    def published_name(self) -> str:
        return self.published_as or self.name


@dataclass(frozen=True)
class Profile:
    """A budget of a spec: seeds, config overrides and ``jobs`` (rows trained at once, see ``hands reproduce
    --jobs``; capped at the machine's cores when it comes from the spec)."""

    name: str
    seeds: int
    overrides: dict[str, Any]
    jobs: int = 1


@dataclass(frozen=True)
class Claim:
    kind: str
    fields: dict[str, Any]
    text: str = ""
    source: str = ""


@dataclass(frozen=True)
class Figure:
    kind: str
    fields: dict[str, Any]


@dataclass
class Spec:
    path: Path
    table: str
    title: str
    paper: Paper
    description: str
    data: dict[str, Any]
    defaults: dict[str, Any]
    rows: list[Row]
    columns: list[Column]
    profiles: dict[str, Profile]
    published: dict[str, dict[str, float | None]]  # published row name -> column label -> value
    published_source: str
    claims: list[Claim]
    figures: list[Figure]
    #: ``published.none: true``: the thesis prints no numbers for this table (e.g. a figure of curves only); the
    #: published columns read "-" and only the claims compare. Without it a spec must give >= 1 published number.
    published_none: bool = False
    hash: str = ""
    raw: dict[str, Any] = field(default_factory=dict, repr=False)

    def row(self, name: str) -> Row:
        return next(r for r in self.rows if r.name == name)

    def column(self, label: str) -> Column:
        return next(c for c in self.columns if c.label == label)

    def published_value(self, row: Row, column: Column) -> float | None:
        return self.published.get(row.published_name, {}).get(column.label)

    def base_overrides(self) -> dict[str, Any]:
        """Overrides shared by every row: the spec's ``data`` section and its ``defaults``."""
        return merge({"data": self.data} if self.data else {}, self.defaults)


def display_path(path: Path) -> str:
    """The path as the user would type it: relative to the working directory when below it."""
    try:
        return os.path.relpath(path) if not os.path.relpath(path).startswith("..") else str(path)
    except ValueError:  # pragma: no cover - other drive on Windows
        return str(path)


class _Checker:
    def __init__(self, path: Path):
        self.where = display_path(path)

    def fail(self, key: str, message: str) -> SpecError:
        text = f"{self.where}: {key}: {message}" if key else f"{self.where}: {message}"
        return SpecError(text.replace("\r", "\\r").replace("\n", "\\n"))  # always one line

    def mapping(self, value: Any, key: str, required: tuple[str, ...], optional: tuple[str, ...]) -> dict:
        if not isinstance(value, Mapping):
            raise self.fail(key, f"expected a mapping, got {_kind(value)}")
        for name in value:
            if name not in required and name not in optional:
                allowed = ", ".join(required + optional)
                raise self.fail(_join(key, str(name)), f"unknown key (allowed: {allowed})")
        for name in required:
            if name not in value:
                raise self.fail(_join(key, name), "missing required key")
        return dict(value)

    def string(self, value: Any, key: str, allow_empty: bool = False) -> str:
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            raise self.fail(key, f"expected a string, got {_kind(value)}")
        value = str(value)
        if not value.strip() and not allow_empty:
            raise self.fail(key, "must not be empty")
        return value

    def number(self, value: Any, key: str, allow_null: bool = False) -> float | None:
        if value is None and allow_null:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"expected a number, got {_kind(value)}")
        return float(value)

    def integer(self, value: Any, key: str, minimum: int | None = None, maximum: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"expected an integer, got {_kind(value)}")
        if minimum is not None and value < minimum:
            raise self.fail(key, f"must be >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise self.fail(key, f"must be <= {maximum}, got {value}")
        return value

    def boolean(self, value: Any, key: str) -> bool:
        if not isinstance(value, bool):
            raise self.fail(key, f"expected true or false, got {_kind(value)}")
        return value

    def seq(self, value: Any, key: str, nonempty: bool = True) -> list:
        if not isinstance(value, list):
            raise self.fail(key, f"expected a list, got {_kind(value)}")
        if nonempty and not value:
            raise self.fail(key, "must not be empty")
        return value


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    return repr(value)


_TOP_REQUIRED = ("table", "title", "paper", "rows", "columns", "profiles", "published")
_TOP_OPTIONAL = ("description", "data", "defaults", "claims", "figures")


def load_spec(path: str | Path) -> Spec:
    """Load and validate one spec; raise :class:`SpecError` (one line) on any problem."""
    import yaml

    path = Path(path)
    ck = _Checker(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SpecError(f"{ck.where}: no such spec file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{ck.where}: cannot read spec ({exc.__class__.__name__})") from None
    try:
        raw = load_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or "syntax error"
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise SpecError(f"{ck.where}: invalid YAML{at}: {problem}") from None
    top = ck.mapping(raw, "", _TOP_REQUIRED, _TOP_OPTIONAL)

    table = ck.string(top["table"], "table")
    match = re.fullmatch(r"table-(.+)\.ya?ml", path.name)
    if match and match.group(1) != table:
        raise ck.fail("table", f"'{table}' does not match the file name {path.name}")
    paper_name = ck.string(top["paper"], "paper")
    paper = get_paper(paper_name)
    if paper is None:
        raise ck.fail("paper", f"unknown paper '{paper_name}'")
    if table not in paper.tables:
        raise ck.fail("table", f"paper '{paper_name}' does not produce table {table}")
    defaults = paper.load_defaults()
    metrics = paper.load_metrics()
    ranges = paper.load_ranges()

    def checked(overrides: Any, key: str, base: Mapping[str, Any]) -> dict[str, Any]:
        if overrides is None:
            return {}
        if not isinstance(overrides, Mapping):
            raise ck.fail(key, f"expected a mapping, got {_kind(overrides)}")
        try:
            nested = expand_dotted(overrides)
            check_overrides(base, nested, paper.open_sections)
            check_ranges(nested, ranges)
        except OverrideError as exc:
            raise ck.fail(_join(key, exc.path), exc.message) from None
        return nested

    data = checked({"data": top["data"]} if top.get("data") is not None else {}, "", defaults).get("data", {})
    base = merge(defaults, {"data": data}) if data else defaults
    spec_defaults = checked(top.get("defaults"), "defaults", base)
    base = merge(base, spec_defaults)

    rows: list[Row] = []
    for i, item in enumerate(ck.seq(top["rows"], "rows")):
        key = f"rows[{i}]"
        r = ck.mapping(item, key, ("name",), ("overrides", "published_as", "published_only", "note"))
        name = ck.string(r["name"], f"{key}.name")
        if any(row.name == name for row in rows):
            raise ck.fail(f"{key}.name", f"duplicate row name '{name}'")
        published_only = ck.boolean(r.get("published_only", False), f"{key}.published_only")
        if published_only and r.get("overrides"):
            raise ck.fail(f"{key}.overrides", "a published_only row runs nothing and takes no overrides")
        rows.append(
            Row(
                name=name,
                overrides=checked(r.get("overrides"), f"{key}.overrides", base),
                published_as=ck.string(r["published_as"], f"{key}.published_as") if "published_as" in r else None,
                published_only=published_only,
                note=ck.string(r.get("note", ""), f"{key}.note", allow_empty=True),
            )
        )

    columns: list[Column] = []
    for i, item in enumerate(ck.seq(top["columns"], "columns")):
        key = f"columns[{i}]"
        c = ck.mapping(item, key, ("key", "label", "better"), ("unit", "decimals"))
        metric = ck.string(c["key"], f"{key}.key")
        if metric not in metrics:
            raise ck.fail(f"{key}.key", f"paper '{paper_name}' produces no metric '{metric}'")
        label = ck.string(c["label"], f"{key}.label")
        if any(col.label == label for col in columns):
            raise ck.fail(f"{key}.label", f"duplicate column label '{label}'")
        better = ck.string(c["better"], f"{key}.better")
        if better not in ("lower", "higher"):
            raise ck.fail(f"{key}.better", f"expected 'lower' or 'higher', got '{better}'")
        unit = ck.string(c.get("unit", ""), f"{key}.unit", allow_empty=True)
        decimals = ck.integer(c.get("decimals", 2), f"{key}.decimals", minimum=0)
        columns.append(Column(metric, label, unit, better, decimals))

    profiles: dict[str, Profile] = {}
    praw = ck.mapping(
        top["profiles"], "profiles", REQUIRED_PROFILES, tuple(p for p in PROFILES if p not in REQUIRED_PROFILES)
    )
    for name in (p for p in PROFILES if p in praw):
        key = f"profiles.{name}"
        p = ck.mapping(praw[name], key, ("seeds",), ("overrides", "jobs"))
        profiles[name] = Profile(
            name=name,
            seeds=ck.integer(p["seeds"], f"{key}.seeds", minimum=1, maximum=MAX_SEEDS),
            overrides=checked(p.get("overrides"), f"{key}.overrides", base),
            jobs=ck.integer(p.get("jobs", 1), f"{key}.jobs", minimum=1, maximum=MAX_JOBS),
        )

    row_names = {r.name for r in rows}
    published_names = {r.published_name: r for r in rows}
    labels = {c.label for c in columns}
    pub = ck.mapping(top["published"], "published", (), ("values", "source", "none"))
    published: dict[str, dict[str, float | None]] = {}
    published_none = ck.boolean(pub.get("none", False), "published.none")
    if "values" not in pub and not published_none:
        raise ck.fail("published.values", "missing required key (say none: true if the thesis prints no numbers)")
    values = pub.get("values")
    if values is None and published_none:
        values = {}
    if not isinstance(values, Mapping):
        raise ck.fail("published.values", f"expected a mapping, got {_kind(values)}")
    if published_none and values:
        raise ck.fail("published.values", "must be empty when published.none is true (the thesis prints no numbers)")
    for rname, cells in values.items():
        key = f"published.values.{rname}"
        if rname not in published_names:
            raise ck.fail(key, f"no row is named or published_as '{rname}'")
        if not isinstance(cells, Mapping):
            raise ck.fail(key, f"expected a mapping of column -> number, got {_kind(cells)}")
        published[str(rname)] = {}
        for label, value in cells.items():
            if label not in labels:
                raise ck.fail(f"{key}.{label}", f"no column labelled '{label}'")
            published[str(rname)][str(label)] = ck.number(value, f"{key}.{label}", allow_null=True)
    if not published_none and not any(v is not None for cells in published.values() for v in cells.values()):
        raise ck.fail(
            "published.values",
            "no published number (if the thesis prints none, e.g. curves only, say published.none: true)",
        )
    if published_none and not ck.string(pub.get("source", ""), "published.source", allow_empty=True).strip():
        raise ck.fail("published.source", "say where the thesis shows this table without numbers (published.none)")
    for r in rows:
        if r.published_only and not any(v is not None for v in published.get(r.published_name, {}).values()):
            raise ck.fail("published.values", f"published_only row '{r.name}' has no published number")

    claims: list[Claim] = []
    curves = paper.load_curves()
    for i, item in enumerate(ck.seq(top.get("claims", []), "claims", nonempty=False)):
        key = f"claims[{i}]"
        if not isinstance(item, Mapping):
            raise ck.fail(key, f"expected a mapping, got {_kind(item)}")
        kind = item.get("kind")
        if not isinstance(kind, str) or kind not in CLAIM_KINDS:
            raise ck.fail(f"{key}.kind", f"unknown claim kind {_kind(kind)} (known: {', '.join(CLAIM_KINDS)})")
        required, optional = CLAIM_KINDS[kind]
        c = ck.mapping(item, key, required + ("kind",), optional + ("text", "source"))
        fields: dict[str, Any] = {}
        for fname in ("row", "a"):
            if fname in c:
                fields[fname] = _claim_row(ck, c[fname], f"{key}.{fname}", row_names, rows)
        for fname in ("b", "among"):
            if fname in c:
                names = c[fname] if isinstance(c[fname], list) else [c[fname]]
                if not names:
                    raise ck.fail(f"{key}.{fname}", "must not be empty")
                fields[fname] = [_claim_row(ck, n, f"{key}.{fname}", row_names, rows) for n in names]
        if kind in CURVE_CLAIMS:
            label = ""
            fields["curve"] = ck.string(c["curve"], f"{key}.curve")
            if fields["curve"] not in curves:
                raise ck.fail(f"{key}.curve", f"paper '{paper_name}' logs no curve '{fields['curve']}'")
            direction = ck.string(c.get("direction", "decreasing"), f"{key}.direction")
            if direction not in MONOTONE_DIRECTIONS:
                raise ck.fail(f"{key}.direction", f"expected 'decreasing' or 'increasing', got '{direction}'")
            fields["direction"] = direction
        else:
            label = ck.string(c["column"], f"{key}.column")
            if label not in labels:
                raise ck.fail(f"{key}.column", f"no column labelled '{label}'")
            fields["column"] = label
        for fname in ("of_published", "abs", "min", "max", "factor", "tolerance"):
            if fname in c:
                fields[fname] = ck.number(c[fname], f"{key}.{fname}")
        if "factor" in fields and not fields["factor"] > 0:
            raise ck.fail(f"{key}.factor", f"must be > 0, got {fields['factor']!r}")
        if "tolerance" in fields and not fields["tolerance"] >= 0:
            raise ck.fail(f"{key}.tolerance", f"must be >= 0, got {fields['tolerance']!r}")
        if kind == "within":
            if ("of_published" in c) == ("abs" in c):
                raise ck.fail(key, "a 'within' claim needs exactly one of of_published, abs")
            row = next(r for r in rows if r.name == fields["row"])
            if "of_published" in c and published.get(row.published_name, {}).get(label) is None:
                raise ck.fail(f"{key}.row", f"row '{row.name}' has no published {label} to compare with")
        if kind == "range" and "min" not in c and "max" not in c:
            raise ck.fail(key, "a 'range' claim needs min, max or both")
        claims.append(
            Claim(
                kind=kind,
                fields=fields,
                text=ck.string(c.get("text", ""), f"{key}.text", allow_empty=True),
                source=ck.string(c.get("source", ""), f"{key}.source", allow_empty=True),
            )
        )

    figures: list[Figure] = []
    for i, item in enumerate(ck.seq(top.get("figures", []), "figures", nonempty=False)):
        key = f"figures[{i}]"
        if not isinstance(item, Mapping):
            raise ck.fail(key, f"expected a mapping, got {_kind(item)}")
        kind = item.get("kind")
        if not isinstance(kind, str) or kind not in FIGURE_KINDS:
            raise ck.fail(f"{key}.kind", f"unknown figure kind {_kind(kind)} (known: {', '.join(FIGURE_KINDS)})")
        required, optional = FIGURE_KINDS[kind]
        f = ck.mapping(item, key, required + ("kind",), optional)
        for fname in ("curve", "artifact", "title", "x_label", "y_label"):
            if fname in f:
                f[fname] = ck.string(f[fname], f"{key}.{fname}")
        if kind == "curves" and f["curve"] not in curves:
            raise ck.fail(f"{key}.curve", f"paper '{paper_name}' logs no curve '{f['curve']}'")
        if "row" in f:
            _claim_row(ck, f["row"], f"{key}.row", row_names, rows)
        for fname, known, what in (("columns", labels, "column labelled"), ("rows", row_names, "row named")):
            if fname in f:
                names = [ck.string(n, f"{key}.{fname}") for n in ck.seq(f[fname], f"{key}.{fname}")]
                for name in names:
                    if name not in known:
                        raise ck.fail(f"{key}.{fname}", f"no {what} '{name}'")
                f[fname] = names
        figures.append(Figure(kind=kind, fields={k: v for k, v in f.items() if k != "kind"}))

    return Spec(
        path=path,
        table=table,
        title=ck.string(top["title"], "title"),
        paper=paper,
        description=ck.string(top.get("description", ""), "description", allow_empty=True),
        data=data,
        defaults=spec_defaults,
        rows=rows,
        columns=columns,
        profiles=profiles,
        published=published,
        published_source=ck.string(pub.get("source", ""), "published.source", allow_empty=True),
        published_none=published_none,
        claims=claims,
        figures=figures,
        hash=stable_hash(raw),
        raw=raw,
    )


def _claim_row(ck: _Checker, value: Any, key: str, names: set[str], rows: list[Row]) -> str:
    name = ck.string(value, key)
    if name not in names:
        raise ck.fail(key, f"no row named '{name}'")
    if next(r for r in rows if r.name == name).published_only:
        raise ck.fail(key, f"row '{name}' is published_only: it has no reproduced value to check")
    return name


def spec_path(experiments_dir: Path, table: str) -> Path:
    return experiments_dir / f"table-{table}.yaml"


def available_specs(experiments_dir: Path) -> dict[str, Path]:
    """Table id -> spec path for every ``table-*.yaml`` in the experiments folder (not validated)."""
    out = {}
    for p in sorted(experiments_dir.glob("table-*.yaml")):
        out[p.stem.removeprefix("table-")] = p
    return out
