"""Figures beside a table: reproduced vs published bars, curves logged by rows, pictures logged by rows.

Every figure file is named by the table's stem, the figure's 1-based position in the spec's ``figures`` list and
what it shows (``table-4.3-fig2-pcf-all21.png``, ``table-4.3-fig3-pcf-all21.png``), so two figures of one table
never share a file, even when they draw the same curve for different rows (Fig. 4.5b and Fig. 4.8).
"""

from __future__ import annotations

import glob
import re
import shutil
from pathlib import Path

from hands.harness.results import TableResult
from hands.harness.spec import Figure


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower() or "x"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def bars_figure(result: TableResult, fig: Figure):
    """The matplotlib figure of reproduced (mean, error bar = sample std over seeds) vs published bars, or None."""
    spec = result.spec
    labels = fig.fields.get("columns") or [c.label for c in spec.columns]
    cols = [spec.column(label) for label in labels]
    rows = result.rows
    if not rows or not cols:
        return None
    plt = _pyplot()
    width = max(4.0, 0.55 * len(rows) + 1.5)
    f, axes = plt.subplots(1, len(cols), figsize=(width * len(cols), 3.8), squeeze=False)
    for ax, col in zip(axes[0], cols, strict=True):
        xs = range(len(rows))
        means = [rr.mean(col) for rr in rows]
        stds = [rr.std(col) or 0.0 for rr in rows]
        pubs = [spec.published_value(rr.row, col) for rr in rows]
        n_seeds = max((len(rr.values(col)) for rr in rows), default=0)
        ax.bar(
            [x - 0.2 for x in xs],
            [m if m is not None else 0 for m in means],
            0.4,
            yerr=stds,
            capsize=3,
            error_kw={"elinewidth": 1.0, "ecolor": "#222222"},
            label=f"reproduced (mean ± std, {n_seeds} seeds)" if n_seeds > 1 else "reproduced (1 seed)",
            color="#3572a5",
        )
        ax.bar(
            [x + 0.2 for x in xs],
            [p if p is not None else 0 for p in pubs],
            0.4,
            label="published",
            color="#bbbbbb",
        )
        ax.set_xticks(list(xs))
        ax.set_xticklabels([rr.row.name for rr in rows], rotation=35, ha="right", fontsize=8)
        unit = f" ({col.unit})" if col.unit else ""
        ax.set_title(f"{col.label}{unit}, {col.better} is better", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].legend(fontsize=8)
    f.suptitle(
        fig.fields.get("title") or f"Table {spec.table}: reproduced ({result.profile}) vs published",
        fontsize=10,
    )
    f.tight_layout()
    return f


def bars(result: TableResult, fig: Figure, out: Path) -> Path | None:
    f = bars_figure(result, fig)
    if f is None:
        return None
    f.savefig(out, dpi=110)
    _pyplot().close(f)
    return out


def curves(result: TableResult, fig: Figure, out: Path) -> Path | None:
    import numpy as np

    name = fig.fields["curve"]
    wanted = fig.fields.get("rows")
    plt = _pyplot()
    f, ax = plt.subplots(figsize=(5.5, 4.0))
    drawn = 0
    x_label = fig.fields.get("x_label", "")
    y_label = fig.fields.get("y_label", "")
    for rr in result.rows:
        if wanted and rr.row.name not in wanted:
            continue
        data = [r.curves[name] for r in rr.runs if r.status == "finished" and name in r.curves]
        if not data:
            continue
        x = np.asarray(data[0]["x"], dtype=float)
        ys = [np.asarray(d["y"], dtype=float) for d in data if len(d["y"]) == len(x)]
        y = np.mean(ys, axis=0)
        ax.plot(x, y, label=rr.row.name)
        x_label = x_label or data[0].get("x_label", "")
        y_label = y_label or data[0].get("y_label", "")
        drawn += 1
    if not drawn:
        plt.close(f)
        return None
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(fig.fields.get("title") or f"Table {result.spec.table}: {name}", fontsize=10)
    f.tight_layout()
    f.savefig(out, dpi=110)
    plt.close(f)
    return out


def figure_file(stem: str, index: int, fig: Figure, row_name: str = "") -> str:
    """The file name of the spec's ``index``-th figure (1-based): unique within the table."""
    if fig.kind == "bars":
        what = "bars"
    elif fig.kind == "curves":
        what = slug(fig.fields["curve"])
    else:
        what = f"{slug(row_name)}-{slug(Path(fig.fields['artifact']).stem)}"
    suffix = Path(fig.fields["artifact"]).suffix if fig.kind == "image" else ".png"
    return f"{stem}-fig{index}-{what}{suffix or '.png'}"


def render_figures(result: TableResult, tables_dir: Path, stem: str | None = None) -> list[tuple[str, Path]]:
    """Render the spec's figures (bars by default) beside the table; return (title, path) pairs.

    Figure files of an earlier rendering of the same ``stem`` that this rendering does not produce (renamed or
    removed figures) are deleted, so the folder holds what the Markdown shows.
    """
    spec = result.spec
    figs = spec.figures or [Figure("bars", {})]
    made: list[tuple[str, Path]] = []
    tables_dir.mkdir(parents=True, exist_ok=True)
    stem = stem or f"table-{spec.table}"
    for index, fig in enumerate(figs, start=1):
        if fig.kind == "bars":
            path = bars(result, fig, tables_dir / figure_file(stem, index, fig))
            title = fig.fields.get("title", "Reproduced vs published")
        elif fig.kind == "curves":
            path = curves(result, fig, tables_dir / figure_file(stem, index, fig))
            title = fig.fields.get("title", fig.fields["curve"])
        else:  # image
            rr = result.row_result(fig.fields["row"])
            src = next(
                (r.images[fig.fields["artifact"]] for r in rr.runs if fig.fields["artifact"] in r.images),
                None,
            )
            path = None
            if src and Path(src).exists():
                path = tables_dir / figure_file(stem, index, fig, rr.row.name)
                shutil.copyfile(src, path)
            title = fig.fields.get("title", f"{rr.row.name}: {fig.fields['artifact']}")
        if path is not None:
            made.append((title, path))
    names = [p.name for _, p in made]
    assert len(set(names)) == len(names), names  # figure_file's names are unique by construction
    for old in tables_dir.glob(f"{glob.escape(stem)}-*"):
        if old.suffix.lower() in IMAGE_SUFFIXES and old.name not in names:
            old.unlink()
    return made


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".svg", ".gif")
