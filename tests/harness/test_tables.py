"""Table rendering against a golden file, and claim verdicts on hand-made numbers."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from hands.harness import claims
from hands.harness.results import RowResult, RunRecord, TableResult
from hands.harness.spec import load_spec
from hands.harness.tables import render_csv, render_markdown

TOY_SPEC = Path(__file__).parents[1] / "toy" / "experiments" / "table-T.1.yaml"
GOLDEN = Path(__file__).parents[1] / "golden"


def make_result(values):
    """values: row -> list of (mse, mae) per seed, or 'failed'."""
    spec = load_spec(TOY_SPEC)
    rows = []
    for row in spec.rows:
        rr = RowResult(row)
        for seed, v in enumerate(values.get(row.name, [])):
            if v == "failed":
                rr.runs.append(
                    RunRecord(seed=seed, run_id=f"run-{row.name}-{seed}", status="failed", error="ValueError: boom")
                )
            else:
                rr.runs.append(
                    RunRecord(seed=seed, run_id=f"run-{seed}", status="finished", metrics={"mse": v[0], "mae": v[1]})
                )
        rows.append(rr)
    result = TableResult(spec, "smoke", [0, 1], rows)
    result.claims = claims.evaluate(result)
    result.provenance = {
        "command": "hands reproduce T.1 --profile smoke",
        "commit": "0123abc (dirty)",
        "profile": "smoke",
        "seeds": [0, 1],
        "data": "synthetic (embedded generator)",
        "hand_model": "none",
        "parent_run_id": "parent-1",
        "wall_time_s": 12.5,
        "runs": [{"row": "Full", "seed": 0, "run_id": "run-0", "origin": "reused", "source_run_id": "run-x"}],
    }
    result.figures = [("Reproduced vs published", "table-T.1-bars.png")]
    return result


GOOD = {
    "Full": [(0.04, 0.17), (0.06, 0.19)],
    "Small": [(0.10, 0.25), (0.08, 0.23)],
    "Slow lr": [(0.3, 0.5), (0.32, 0.52)],
}


@pytest.mark.parametrize(
    "name, values", [("table-T.1-good", GOOD), ("table-T.1-failed", {**GOOD, "Small": ["failed", "failed"]})]
)
def test_markdown_golden(name, values):
    text = render_markdown(make_result(values))
    golden = GOLDEN / f"{name}.md"
    if os.environ.get("UPDATE_GOLDEN"):
        golden.write_text(text)
    assert text == golden.read_text()


def test_cells_mean_std_and_claims():
    result = make_result(GOOD)
    full = result.row_result("Full")
    mse = result.spec.column("MSE")
    assert full.mean(mse) == pytest.approx(0.05)
    assert full.std(mse) == pytest.approx(0.0141421356)  # sample std of (0.04, 0.06)
    verdicts = {c.claim.kind: c.holds for c in result.claims}
    assert verdicts == {"best": True, "better": True, "less": True, "within": True, "range": True}
    assert result.score == "5/5"


def test_claims_fail_when_numbers_contradict():
    bad = {**GOOD, "Full": [(0.5, 0.9), (0.5, 0.9)]}
    result = make_result(bad)
    verdicts = {c.claim.kind: c.holds for c in result.claims}
    assert verdicts["best"] is False and verdicts["better"] is False
    assert result.claims[0].detail == "Full 0.500 vs best other Small 0.090"
    assert result.score == "3/5"


def test_less_and_greater_with_a_factor():
    """``factor`` compares a with factor x b ("50x slower"): the verdict flips where a / b crosses the factor."""
    from hands.harness.claims import check, noise, statement
    from hands.harness.spec import Claim

    result = make_result(GOOD)
    spec = result.spec
    a, b = result.row_result("Full").mean(spec.column("MSE")), result.row_result("Small").mean(spec.column("MSE"))
    ratio = a / b

    def value(name, col):
        return result.row_result(name).mean(col)

    def spread(name, col):
        rr = result.row_result(name)
        return rr.std(col), len(rr.values(col))

    for kind, factor, expected in (
        ("less", ratio * 1.01, True),
        ("less", ratio * 0.99, False),
        ("greater", ratio * 0.99, True),
        ("greater", ratio * 1.01, False),
    ):
        claim = Claim(kind=kind, fields={"a": "Full", "b": ["Small"], "column": "MSE", "factor": factor})
        holds, detail = check(claim, spec, value)
        assert holds is expected, (kind, factor, detail)
        assert f"{factor:g} x Small" in detail and f"{factor:g} x Small" in statement(claim, spec)
    # the noise margin is |a - factor b|, the spread sqrt((s_a^2 + (factor s_b)^2) / 2)
    claim = Claim(kind="greater", fields={"a": "Full", "b": ["Small"], "column": "MSE", "factor": 0.5})
    sa, sb = spread("Full", spec.column("MSE"))[0], spread("Small", spec.column("MSE"))[0]
    beyond, text = noise(claim, spec, value, spread)
    margin, pooled = abs(a - 0.5 * b), ((sa**2 + (0.5 * sb) ** 2) / 2) ** 0.5
    assert beyond is (margin > pooled)
    assert f"margin {margin:.{spec.column('MSE').decimals}f}" in text


def test_failed_row_makes_dependent_claims_uncheckable():
    result = make_result({**GOOD, "Small": ["failed", "failed"]})
    verdicts = {c.claim.kind: c.holds for c in result.claims}
    assert verdicts["best"] is None and verdicts["less"] is None and verdicts["better"] is True
    csv = render_csv(result)
    assert "T.1,Small,Small,MSE,mse,,lower,,,0,0.09,failed" in csv


def test_lower_and_higher_is_better():
    spec = load_spec(TOY_SPEC)
    col = spec.column("MSE")
    from dataclasses import replace

    higher = replace(col, better="higher")
    assert claims._better(col, 1.0, 2.0) and not claims._better(higher, 1.0, 2.0)


def test_claim_within_the_seeds_noise_is_marked():
    """Full beats Small on MSE by 0.01 while the seeds scatter by ~0.03: ✓ (within noise), not a plain ✓."""
    noisy = {**GOOD, "Full": [(0.04, 0.17), (0.08, 0.19)], "Small": [(0.05, 0.25), (0.09, 0.23)]}
    result = make_result(noisy)
    best = next(c for c in result.claims if c.claim.kind == "best")
    assert best.holds is True and best.beyond_noise is False and best.mark == "✓ (within noise)"
    assert best.detail.endswith("; margin 0.010 vs seed spread 0.028 (closest: Small)")
    better = next(c for c in result.claims if c.claim.kind == "better")  # 0.18 vs 0.51 on MAE: far beyond noise
    assert better.beyond_noise is True and better.mark == "✓"
    within = next(c for c in result.claims if c.claim.kind == "within")
    assert within.beyond_noise is None  # not a comparison between rows
    assert result.score == "5/5" and result.within_noise == 1
    md = render_markdown(result)
    assert "## Claims — 5/5 hold on the reproduction (1 of them within the seeds' noise)" in md
    assert "| ✓ (within noise) | Full has the lowest MSE |" in md
    from hands.harness.tables import to_json

    assert [c["beyond_noise"] for c in to_json(result)["claims"]] == [False, True, True, None, None]


def test_one_seed_says_nothing_about_noise():
    one = {name: runs[:1] for name, runs in GOOD.items()}
    result = make_result(one)
    assert all(c.beyond_noise is None and c.mark in ("✓", "✗", "?") for c in result.claims)
    assert "seed spread" not in render_markdown(result)


# ------------------------------------------------------------------------------------------ monotone curves
def _monotone(**fields):
    from hands.harness.spec import Claim

    return Claim(kind="monotone", fields={"row": "Full", "curve": "loss", "direction": "decreasing", **fields})


def test_monotone_claim_on_a_logged_curve():
    """A ``monotone`` claim reads a row's curve: it holds for a decreasing curve and fails at the first rise beyond
    the tolerance (its place in the detail); non-finite points are left out; no curve cannot be checked."""
    spec = load_spec(TOY_SPEC)
    x = [1, 2, 3, 4, 5]

    def curve(y):
        return lambda row, name: (x, y) if (row, name) == ("Full", "loss") else None

    holds, detail = claims.check(_monotone(), spec, None, curve=curve([5.0, 4.0, 3.5, 3.5, 1.0]))
    assert holds is True and "every step decreases" in detail  # a tie is not a rise
    holds, detail = claims.check(_monotone(), spec, None, curve=curve([5.0, 4.0, 4.2, 3.0, 1.0]))
    assert holds is False and "largest rise 0.2 at x=3" in detail and "(1 steps beyond 0)" in detail
    assert claims.check(_monotone(tolerance=0.25), spec, None, curve=curve([5.0, 4.0, 4.2, 3.0, 1.0]))[0] is True
    assert claims.check(_monotone(direction="increasing"), spec, None, curve=curve([1.0, 2.0, 3.0, 4, 5]))[0]
    assert claims.check(_monotone(direction="increasing"), spec, None, curve=curve([5.0, 4.0, 3, 2, 1]))[0] is False
    nan = float("nan")
    assert claims.check(_monotone(), spec, None, curve=curve([5.0, 4.0, 3.0, nan, nan]))[0] is True
    assert claims.check(_monotone(), spec, None, curve=curve([5.0, nan, nan, nan, nan]))[0] is None
    assert claims.check(_monotone(), spec, None, curve=lambda row, name: None)[0] is None
    assert claims.check(_monotone(), spec, None)[0] is None  # e.g. on the published numbers: no curves
    assert claims.statement(_monotone(), spec) == "Full's loss curve is monotonically decreasing"
    assert claims.noise(_monotone(), spec, None, None) == (None, "")


def test_monotone_claim_uses_the_mean_curve_over_seeds():
    """Seed 0 alone rises at x = 2, the mean over the two seeds does not (the curve the figure draws)."""
    from dataclasses import replace

    result = make_result(GOOD)
    runs = result.row_result("Full").runs
    runs[0].curves = {"loss": {"x": [1, 2, 3], "y": [3.0, 3.1, 1.0]}}
    runs[1].curves = {"loss": {"x": [1, 2, 3], "y": [3.0, 2.5, 1.0]}}
    assert claims.mean_curve(result, "Full", "loss") == ([1.0, 2.0, 3.0], [3.0, 2.8, 1.0])
    result.spec = replace(result.spec, claims=[_monotone()])
    (verdict,) = claims.evaluate(result)
    assert verdict.holds is True and verdict.holds_on_published is None and verdict.beyond_noise is None
    runs[1].curves = {"loss": {"x": [1, 2, 3], "y": [3.0, 3.0, 1.0]}}
    assert claims.evaluate(result)[0].holds is False


# ------------------------------------------------------------------------------------------ no published numbers
def test_table_without_published_numbers_renders_dashes_and_scores_its_claims(tmp_path):
    """``published.none: true`` (a figure of curves only): the table loads, its published cells read –, its
    comparative claims score on the reproduction (and say nothing about the published side)."""
    import yaml

    data = yaml.safe_load(TOY_SPEC.read_text())
    data["published"] = {"source": "Fig. T.1, curves only", "none": True}
    data["rows"] = [r for r in data["rows"] if not r.get("published_only")]
    data["claims"] = [c for c in data["claims"] if c["kind"] != "within"]
    path = tmp_path / "table-T.1.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    spec = load_spec(path)
    assert spec.published_none and spec.published == {}
    rows = []
    for row in spec.rows:
        rr = RowResult(row)
        for seed, (mse, mae) in enumerate(GOOD[row.name]):
            rr.runs.append(RunRecord(seed=seed, run_id=f"r{seed}", status="finished", metrics={"mse": mse, "mae": mae}))
        rows.append(rr)
    result = TableResult(spec, "smoke", [0, 1], rows)
    result.claims = claims.evaluate(result)
    assert result.score == "4/4" and all(c.holds_on_published is None for c in result.claims)
    md = render_markdown(result)
    assert "the thesis prints no numbers for this table (Fig. T.1, curves only)" in md
    assert "| Full | 0.050 ± 0.014 | – | 0.180 ± 0.014 | – |" in md
