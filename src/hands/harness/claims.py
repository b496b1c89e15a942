"""Checking a spec's claims against reproduced (and published) numbers.

Claims are data (see :data:`hands.harness.spec.CLAIM_KINDS`); each verdict carries the numbers behind it. A claim
whose rows did not all produce a value is ``None`` ("could not be checked"), never silently true.

**Noise.** With several seeds, a comparative claim (``best``, ``better``, ``less``, ``greater``) that holds is also
checked against the seeds' spread (:func:`noise`): every margin it rests on, ``|mean_a - mean_b|``, must exceed the
pooled sample standard deviation of the two rows, ``sqrt((s_a**2 + s_b**2) / 2)`` (ddof=1). Otherwise the table
shows "✓ (within noise)". This is the effect-size rule "the difference is larger than the seed-to-seed scatter"
(Cohen's d > 1), chosen over Welch's t-test because with the 2-3 seeds a reproduction affords a t-test has almost
no power and its p-value would read as more than it is; it needs no distributional assumption to state.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from hands.harness.results import ClaimResult, TableResult
from hands.harness.spec import Claim, Column, Spec

Lookup = Callable[[str, Column], float | None]
#: ``(row, curve name) -> (x, y)`` of the curve the row logged (the mean over its finished seeds), or None.
CurveLookup = Callable[[str, str], tuple[list[float], list[float]] | None]
#: ``(row, column) -> (std over seeds, number of seeds)``; std is None when there is no value.
Spread = Callable[[str, Column], tuple[float | None, int]]


def _better(column: Column, a: float, b: float) -> bool:
    return a < b if column.better == "lower" else a > b


def _fmt(v: float | None, column: Column) -> str:
    return "n/a" if v is None else f"{v:.{column.decimals}f}"


def statement(claim: Claim, spec: Spec) -> str:
    """A readable sentence for a claim (its ``text`` if the spec gives one)."""
    if claim.text:
        return claim.text
    f = claim.fields
    if claim.kind == "monotone":
        tol = f" (up to {f['tolerance']:g} per step)" if f.get("tolerance") else ""
        return f"{f['row']}'s {f['curve']} curve is monotonically {f['direction']}{tol}"
    col = spec.column(f["column"])
    word = "lowest" if col.better == "lower" else "highest"
    if claim.kind == "best":
        among = f" among {', '.join(f['among'])}" if "among" in f else ""
        return f"{f['row']} has the {word} {col.label}{among}"
    if claim.kind == "better":
        return f"{f['a']} is better than {', '.join(f['b'])} on {col.label}"
    if claim.kind in ("less", "greater"):
        rel = "<" if claim.kind == "less" else ">"
        times = f"{f['factor']:g} x " if f.get("factor", 1.0) != 1.0 else ""
        return f"{f['a']} {rel} {times}{', '.join(f['b'])} on {col.label}"
    if claim.kind == "within":
        tol = f"{f['of_published'] * 100:g} % of" if "of_published" in f else f"{f['abs']:g} of"
        return f"{f['row']}'s {col.label} is within {tol} the published value"
    if claim.kind == "range":
        lo, hi = f.get("min"), f.get("max")
        bounds = " and ".join(x for x in (lo is not None and f">= {lo:g}", hi is not None and f"<= {hi:g}") if x)
        return f"{f['row']}'s {col.label} is {bounds}"
    raise ValueError(claim.kind)  # pragma: no cover - validated in spec.py


def check(
    claim: Claim, spec: Spec, value: Lookup, published: Lookup | None = None, curve: CurveLookup | None = None
) -> tuple[bool | None, str]:
    """Evaluate one claim with ``value(row, column) -> mean or None``; return (verdict, the numbers).

    A ``monotone`` claim reads ``curve(row, name)`` instead (None, or no ``curve``: not checkable, e.g. on the
    published numbers, which hold no curves).
    """
    f = claim.fields
    if claim.kind == "monotone":
        return _monotone(f, None if curve is None else curve(f["row"], f["curve"]))
    col = spec.column(f["column"])
    if claim.kind == "best":
        others = f.get("among") or [r.name for r in spec.rows if not r.published_only]
        names = [f["row"]] + [n for n in others if n != f["row"]]
        vals = {n: value(n, col) for n in names}
        if any(v is None for v in vals.values()):
            missing = ", ".join(n for n, v in vals.items() if v is None)
            return None, f"no value for {missing}"
        rivals = {n: v for n, v in vals.items() if n != f["row"]}
        if not rivals:
            return True, f"{f['row']} {_fmt(vals[f['row']], col)} (no other row)"
        best_rival = min(rivals, key=rivals.get) if col.better == "lower" else max(rivals, key=rivals.get)
        ok = _better(col, vals[f["row"]], rivals[best_rival])
        return (
            ok,
            f"{f['row']} {_fmt(vals[f['row']], col)} vs best other {best_rival} {_fmt(rivals[best_rival], col)}",
        )
    if claim.kind in ("better", "less", "greater"):
        a = value(f["a"], col)
        bs = {n: value(n, col) for n in f["b"]}
        if a is None or any(v is None for v in bs.values()):
            missing = ", ".join(n for n, v in {f["a"]: a, **bs}.items() if v is None)
            return None, f"no value for {missing}"

        factor = f.get("factor", 1.0)

        def ok(x: float, y: float) -> bool:
            if claim.kind == "better":
                return _better(col, x, y)
            return x < factor * y if claim.kind == "less" else x > factor * y

        verdict = all(ok(a, v) for v in bs.values())
        times = f"{factor:g} x " if factor != 1.0 else ""
        detail = f"{f['a']} {_fmt(a, col)} vs " + ", ".join(f"{times}{n} {_fmt(v, col)}" for n, v in bs.items())
        return verdict, detail
    if claim.kind == "within":
        v = value(f["row"], col)
        row = spec.row(f["row"])
        pub = spec.published_value(row, col)
        if v is None:
            return None, f"no value for {f['row']}"
        if pub is None:
            return None, f"no published {col.label} for {f['row']}"
        tol = f["of_published"] * abs(pub) if "of_published" in f else f["abs"]
        return abs(v - pub) <= tol, f"{_fmt(v, col)} vs published {_fmt(pub, col)} (tolerance {tol:.{col.decimals}f})"
    if claim.kind == "range":
        v = value(f["row"], col)
        if v is None:
            return None, f"no value for {f['row']}"
        lo, hi = f.get("min"), f.get("max")
        ok = (lo is None or v >= lo) and (hi is None or v <= hi)
        return ok, f"{f['row']} {_fmt(v, col)}"
    raise ValueError(claim.kind)  # pragma: no cover


def _monotone(f: dict, data: tuple[list[float], list[float]] | None) -> tuple[bool | None, str]:
    """Whether ``data = (x, y)`` never steps against ``f["direction"]`` by more than ``f["tolerance"]``.

    Points with a non-finite ``y`` are left out (e.g. a generalization error past the rank of the training set);
    fewer than 2 finite points cannot be checked. The detail names the worst step (its x and size).
    """
    if data is None:
        return None, f"no {f['curve']} curve for {f['row']}"
    pts = [(float(x), float(y)) for x, y in zip(*data, strict=True) if math.isfinite(float(y))]
    if len(pts) < 2:
        return None, f"{f['row']}'s {f['curve']} curve has fewer than 2 finite points"
    sign = 1.0 if f["direction"] == "decreasing" else -1.0  # a step against the direction is sign * dy > 0
    steps = [(sign * (b[1] - a[1]), b[0]) for a, b in zip(pts, pts[1:], strict=False)]
    worst, at = max(steps)
    tol = float(f.get("tolerance", 0.0))
    ends = f"{pts[0][1]:.4g} at x={pts[0][0]:g} -> {pts[-1][1]:.4g} at x={pts[-1][0]:g}"
    if worst <= 0:
        return True, f"{f['row']}: {ends}, every step {f['direction'][:-3]}es"
    word = "rise" if sign > 0 else "drop"
    bad = sum(1 for s, _ in steps if s > tol)
    return worst <= tol, f"{f['row']}: {ends}; largest {word} {worst:.3g} at x={at:g} ({bad} steps beyond {tol:g})"


def _pairs(claim: Claim, spec: Spec, value: Lookup) -> list[tuple[str, str]]:
    """The (row, other row) comparisons a comparative claim's verdict rests on."""
    f = claim.fields
    if claim.kind == "best":
        others = f.get("among") or [r.name for r in spec.rows if not r.published_only]
        return [(f["row"], n) for n in others if n != f["row"]]
    if claim.kind in ("better", "less", "greater"):
        return [(f["a"], n) for n in f["b"]]
    return []


def noise(claim: Claim, spec: Spec, value: Lookup, spread: Spread) -> tuple[bool | None, str]:
    """Whether a comparative claim's margins all exceed the seeds' pooled std (module docstring); with the worst one.

    Returns (None, "") for ``within``/``range``/``monotone`` claims and when a compared row has fewer than 2 seeds.
    """
    if "column" not in claim.fields:
        return None, ""
    col = spec.column(claim.fields["column"])
    factor = claim.fields.get("factor", 1.0)  # less/greater compare a with factor x b: b's spread scales too
    worst: tuple[float, float, float, str] | None = None  # (margin / spread, margin, spread, other row)
    for a, b in _pairs(claim, spec, value):
        (sa, na), (sb, nb) = spread(a, col), spread(b, col)
        va, vb = value(a, col), value(b, col)
        if va is None or vb is None or sa is None or sb is None or na < 2 or nb < 2:
            return None, ""
        margin = abs(va - factor * vb)
        pooled = math.sqrt((sa**2 + (factor * sb) ** 2) / 2)
        ratio = margin / pooled if pooled > 0 else math.inf
        if worst is None or ratio < worst[0]:
            worst = (ratio, margin, pooled, b)
    if worst is None:
        return None, ""
    ratio, margin, pooled, other = worst
    text = f"margin {_fmt(margin, col)} vs seed spread {_fmt(pooled, col)}"
    if len(_pairs(claim, spec, value)) > 1:
        text += f" (closest: {other})"
    return ratio > 1, text


def mean_curve(result: TableResult, row: str, name: str) -> tuple[list[float], list[float]] | None:
    """The curve ``name`` of ``row`` averaged over its finished seeds (as the figures draw it), or None.

    Seeds whose curve has another length than the first seed's are left out; a NaN at a point stays NaN.
    """
    data = [r.curves[name] for r in result.row_result(row).runs if r.status == "finished" and name in r.curves]
    if not data:
        return None
    x = [float(v) for v in data[0]["x"]]
    ys = [[float(v) for v in d["y"]] for d in data if len(d["y"]) == len(x)]
    return x, [sum(col) / len(col) for col in zip(*ys, strict=True)]


def published_lookup(spec: Spec) -> Lookup:
    return lambda name, col: spec.published_value(spec.row(name), col)


def evaluate(result: TableResult) -> list[ClaimResult]:
    """Verdicts for every claim of the table, on the reproduced means and on the published numbers."""
    spec = result.spec

    def reproduced(name: str, col: Column) -> float | None:
        return result.row_result(name).mean(col)

    def spread(name: str, col: Column) -> tuple[float | None, int]:
        rr = result.row_result(name)
        return rr.std(col), len(rr.values(col))

    out = []
    for claim in spec.claims:
        holds, detail = check(claim, spec, reproduced, curve=lambda row, name: mean_curve(result, row, name))
        on_pub = None if claim.kind == "within" else check(claim, spec, published_lookup(spec))[0]
        beyond, why = noise(claim, spec, reproduced, spread) if holds else (None, "")
        if why:
            detail += f"; {why}"
        out.append(ClaimResult(claim, statement(claim, spec), holds, detail, on_pub, beyond))
    return out
