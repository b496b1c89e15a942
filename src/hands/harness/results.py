"""What a reproduction produced: per-row runs, aggregated cells, claim verdicts. Plain data, no I/O."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from hands.harness.spec import Claim, Column, Row, Spec


@dataclass
class RunRecord:
    """One row x seed."""

    seed: int
    run_id: str = ""
    status: str = "pending"  # finished | failed | pending
    error: str = ""
    metrics: dict[str, float] = field(default_factory=dict)
    origin: str = "computed"  # computed | reused
    source_run_id: str = ""  # the computed run whose results these are (== run_id unless reused)
    config_hash: str = ""
    curves: dict[str, dict[str, Any]] = field(default_factory=dict)
    images: dict[str, str] = field(default_factory=dict)  # name -> local file path
    computed_commit: str = ""  # the git commit (+ " (dirty)") of the process that computed these results
    computed_at: str = ""  # when they were computed ("YYYY-MM-DD HH:MM UTC")


@dataclass
class RowResult:
    """One row of a table and its runs (one per seed)."""

    row: Row
    runs: list[RunRecord] = field(default_factory=list)

    @property
    def status(self) -> str:
        """``ok``, ``failed``, ``incomplete``, ``not run`` or ``published only``."""
        if self.row.published_only:
            return "published only"
        if not self.runs:
            return "not run"
        if all(r.status == "finished" for r in self.runs):
            return "ok"
        if any(r.status == "failed" for r in self.runs):
            return "failed"
        return "incomplete"

    @property
    def errors(self) -> list[str]:
        """``seed <n>: <reason>`` of every failed run."""
        return [f"seed {r.seed}: {r.error}" for r in self.runs if r.status == "failed"]

    def values(self, column: Column) -> list[float]:
        """The finite values of ``column`` over the finished seeds."""
        return [
            r.metrics[column.key]
            for r in self.runs
            if r.status == "finished" and column.key in r.metrics and math.isfinite(r.metrics[column.key])
        ]

    def mean(self, column: Column) -> float | None:
        """Mean of :meth:`values` (None if there are none)."""
        v = self.values(column)
        return sum(v) / len(v) if v else None

    def std(self, column: Column) -> float | None:
        """Sample standard deviation over seeds (ddof=1); 0 for a single seed."""
        v = self.values(column)
        if not v:
            return None
        if len(v) == 1:
            return 0.0
        m = sum(v) / len(v)
        return math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1))


@dataclass
class ClaimResult:
    """One claim's verdict on the reproduction (``holds``) and on the published numbers.

    ``beyond_noise`` (comparative claims with at least 2 seeds on every row they compare, see
    :func:`hands.harness.claims.noise`): True when every margin the verdict rests on exceeds the seeds' pooled
    standard deviation, False when one does not (shown as "✓ (within noise)"), None when it cannot be said (one
    seed, a ``within``/``range`` claim, or a claim that does not hold).
    """

    claim: Claim
    statement: str
    holds: bool | None  # None: could not be evaluated (a row failed or is missing)
    detail: str
    holds_on_published: bool | None
    beyond_noise: bool | None = None

    @property
    def mark(self) -> str:
        """✓, ✓ (within noise), ✗ or ? (not evaluable)."""
        if self.holds and self.beyond_noise is False:
            return "✓ (within noise)"
        return {True: "✓", False: "✗", None: "?"}[self.holds]


@dataclass
class TableResult:
    """Everything a table file is rendered from."""

    spec: Spec
    profile: str
    seeds: list[int]
    rows: list[RowResult]
    claims: list[ClaimResult] = field(default_factory=list)
    provenance: dict[str, Any] = field(default_factory=dict)
    figures: list[tuple[str, str]] = field(default_factory=list)  # (title, file name beside the table)
    notice: str = ""  # shown under the title, e.g. why this table was written beside the table of record

    def row_result(self, name: str) -> RowResult:
        """The row called ``name``."""
        return next(r for r in self.rows if r.row.name == name)

    @property
    def failed_rows(self) -> list[RowResult]:
        """The rows whose status is ``failed``."""
        return [r for r in self.rows if r.status == "failed"]

    @property
    def score(self) -> str:
        """``held/total`` (a claim that holds within the seeds' noise counts as held; see :attr:`within_noise`)."""
        held = sum(1 for c in self.claims if c.holds)
        return f"{held}/{len(self.claims)}"

    @property
    def within_noise(self) -> int:
        """How many claims hold by a margin smaller than the seeds' spread."""
        return sum(1 for c in self.claims if c.holds and c.beyond_noise is False)
