"""Every spec in experiments/: valid, published numbers equal to the thesis CSVs, claims true on the published
numbers, and a real run in the tiny profile."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from hands.harness import claims
from hands.harness.spec import available_specs, load_spec

REPO = Path(__file__).resolve().parents[2]
SPECS = sorted(available_specs(REPO / "experiments").items())


def published_csv(table: str) -> dict[str, dict[str, float | None]]:
    lines = [
        line
        for line in (REPO / "experiments" / "published" / f"table-{table}.csv").read_text().splitlines()
        if line and not line.startswith("#")
    ]
    out = {}
    for row in csv.DictReader(lines):
        name = row.pop(next(iter(row)))
        out[name] = {k: (None if v in ("-", "") else v) for k, v in row.items()}
    return out


def test_published_csvs_are_copied_for_every_thesis_table():
    from hands.registry import THESIS_TABLES

    for table in THESIS_TABLES:
        assert (REPO / "experiments" / "published" / f"table-{table}.csv").exists()


@pytest.mark.parametrize("table, path", SPECS, ids=[t for t, _ in SPECS])
def test_spec_published_numbers_match_thesis_csv(table, path):
    """Every published cell whose row and column the thesis table has equals the printed number; numbers quoted from
    the text (e.g. the MDPC of section 4.3.4, noted in the CSV's comments) must appear in those comments."""
    spec = load_spec(path)
    thesis = published_csv(table)
    notes = "\n".join(
        line
        for line in (REPO / "experiments" / "published" / f"table-{table}.csv").read_text().splitlines()
        if line.startswith("#")
    )
    compared = 0
    for row, cells in spec.published.items():
        for label, value in cells.items():
            if row in thesis and label in thesis[row]:
                printed = thesis[row][label]
                if value is None:
                    assert printed is None, (row, label)
                else:
                    assert printed is not None and float(printed) == pytest.approx(value), (row, label)
                compared += 1
            elif value is not None:
                assert f"{value:.2f}" in notes, f"{row} / {label} = {value} is neither in table {table} nor its notes"
    if spec.published_none:  # the thesis prints no numbers (a figure of curves): nor may its CSV
        assert not spec.published and not thesis, f"table {table} says published.none but has numbers"
    else:
        assert compared > 0


@pytest.mark.parametrize("table, path", SPECS, ids=[t for t, _ in SPECS])
def test_spec_claims_hold_on_published_numbers(table, path):
    spec = load_spec(path)
    for claim in spec.claims:
        if claim.kind == "within":
            continue
        verdict, detail = claims.check(claim, spec, claims.published_lookup(spec))
        assert verdict in (True, None), (
            f"claim {claims.statement(claim, spec)} is false on the thesis's own numbers: {detail}"
        )


@pytest.mark.parametrize("table, path", SPECS, ids=[t for t, _ in SPECS])
def test_spec_runs_in_tiny_profile(tmp_path, table, path):
    import shutil

    from hands.cli import main

    (tmp_path / "experiments").mkdir()
    shutil.copy(path, tmp_path / "experiments")
    code = main(["reproduce", table, "--profile", "tiny", "--root", str(tmp_path)])
    assert code == 0
    assert (tmp_path / "tables" / "tiny" / f"table-{table}.md").exists()


def test_shared_rows_resolve_to_one_config_per_profile():
    """Rows with the same name in several tables of one paper are the same configuration (trained once)."""
    from hands.harness.project import Project
    from hands.harness.runner import Options, build_plan

    specs = [load_spec(p) for _, p in SPECS]
    for profile in ("tiny", "smoke", "full"):
        plans = build_plan(Project(REPO), specs, Options(tables=[], profile=profile), "model")
        hashes: dict[tuple[str, str, int], set[str]] = {}
        for plan in plans:
            for item in plan.items:
                hashes.setdefault((plan.spec.paper.name, item.row.name, item.seed), set()).add(item.config_hash)
        assert all(len(h) == 1 for h in hashes.values()), {k: v for k, v in hashes.items() if len(v) > 1}
