"""Where tables and figures go (tables.publish, plots.render_figures): never clobbered, never lying.

Hand-made results on the toy spec (no training): a lower profile never replaces a ``full`` table, a reproduction
with failed rows is written beside a complete one, every figure the Markdown shows exists under its own name, and
the provenance a table shows has no credentials and no absolute project paths.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from hands.harness import claims
from hands.harness.results import RowResult, RunRecord, TableResult
from hands.harness.spec import load_spec
from hands.harness.tables import publish, render_markdown, summaries

TOY_SPEC = Path(__file__).parents[1] / "toy" / "experiments" / "table-T.1.yaml"
GOOD = {
    "Full": [(0.04, 0.17), (0.06, 0.19)],
    "Small": [(0.10, 0.25), (0.08, 0.23)],
    "Slow lr": [(0.3, 0.5), (0.3, 0.5)],
}


def _spec(tmp_path: Path, figures: str | None = None):
    text = TOY_SPEC.read_text()
    if figures is not None:
        text = text[: text.index("figures:")] + figures
    path = tmp_path / "spec" / "table-T.1.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return load_spec(path)


def result(spec, profile: str, values=GOOD, image: Path | None = None, root: Path | None = None) -> TableResult:
    rows = []
    for row in spec.rows:
        rr = RowResult(row)
        for seed, v in enumerate(values.get(row.name, [])):
            if v == "failed":
                rr.runs.append(RunRecord(seed=seed, status="failed", error="ValueError: boom"))
                continue
            curve = {"x": [0, 1, 2], "y": [v[0] * 3, v[0] * 2, v[0]], "x_label": "epoch", "y_label": "loss"}
            rr.runs.append(
                RunRecord(
                    seed=seed,
                    run_id=f"{row.name}-{seed}",
                    status="finished",
                    metrics={"mse": v[0], "mae": v[1]},
                    curves={"loss": curve},
                    images={"pic.png": str(image)} if image else {},
                )
            )
        rows.append(rr)
    res = TableResult(spec, profile, [0, 1], rows)
    res.claims = claims.evaluate(res)
    res.provenance = {
        "command": "hands reproduce T.1",
        "profile": profile,
        "tracking_uri": f"sqlite:///{(root or Path('/nowhere')) / '.hands' / 'mlflow.db'}",
    }
    return res


def test_lower_profiles_never_touch_the_full_tables(tmp_path):
    spec = _spec(tmp_path)
    tables = tmp_path / "tables"
    full = publish(result(spec, "full"), tables)
    assert full.markdown == tables / "table-T.1.md" and not full.note
    committed = {p.name: p.read_bytes() for p in tables.iterdir() if p.is_file()}
    for profile in ("smoke", "tiny"):
        out = publish(result(spec, profile, {**GOOD, "Full": [(0.9, 0.9), (0.9, 0.9)]}), tables)
        assert out.markdown == tables / profile / "table-T.1.md" and not out.note
        assert f"profile **{profile}**" in out.markdown.read_text()
    assert {p.name: p.read_bytes() for p in tables.iterdir() if p.is_file()} == committed
    assert [s["profile"] for s in summaries(tables, "T.1")] == ["full", "smoke", "tiny"]


def test_a_higher_profile_table_is_kept_if_one_sits_in_the_folder(tmp_path):
    spec = _spec(tmp_path)
    folder = tmp_path / "tables" / "smoke"
    publish(result(spec, "smoke"), tmp_path / "tables")
    summary = json.loads((folder / "table-T.1.json").read_text())
    summary["profile"] = "full"  # e.g. a full table copied there by hand
    (folder / "table-T.1.json").write_text(json.dumps(summary))
    out = publish(result(spec, "smoke"), tmp_path / "tables")
    assert out.markdown == folder / "table-T.1.smoke.md" and "higher profile full is kept" in out.note
    assert json.loads((folder / "table-T.1.json").read_text())["profile"] == "full"


def test_failed_rows_never_replace_a_complete_table(tmp_path):
    spec = _spec(tmp_path)
    tables = tmp_path / "tables"
    good = publish(result(spec, "full"), tables)
    before = good.markdown.read_text()
    out = publish(result(spec, "full", {**GOOD, "Small": ["failed", "failed"]}), tables)
    assert out.markdown == tables / "table-T.1.failed.md"
    assert "failed rows" in out.note and "table-T.1.md is kept" in out.note
    assert good.markdown.read_text() == before  # the table of record is untouched
    failed_md = out.markdown.read_text()
    assert (
        failed_md.startswith("# Table T.1") and "> **Not the table of record: this reproduction has failed" in failed_md
    )
    assert "![Reproduced vs published](table-T.1.failed-fig1-bars.png)" in failed_md
    # rows that were never run (e.g. --rows) do not replace it either
    partial = publish(result(spec, "full", {"Full": GOOD["Full"]}), tables)
    assert partial.markdown.name == "table-T.1.partial.md" and "never run" in partial.note
    # a complete reproduction replaces the table and removes the attempts beside it
    again = publish(result(spec, "full", {**GOOD, "Full": [(0.03, 0.1), (0.05, 0.12)]}), tables)
    assert again.markdown == tables / "table-T.1.md" and not again.note
    assert not list(tables.glob("table-T.1.failed*")) and not list(tables.glob("table-T.1.partial*"))
    # with no complete table yet, a failed reproduction is the table (shown with its failed rows)
    other = tmp_path / "other"
    first = publish(result(spec, "full", {**GOOD, "Small": ["failed", "failed"]}), other)
    assert first.markdown == other / "table-T.1.md" and "## Failed rows" in first.markdown.read_text()


FIGURES_43 = """figures:
  - {kind: bars}
  - {kind: curves, curve: loss, rows: [Full, Small], title: "Fig. A: two rows"}
  - {kind: curves, curve: loss, rows: [Slow lr], title: "Fig. B: the same curve, another row"}
  - {kind: image, row: Full, artifact: pic.png, title: "Fig. C: a picture"}
"""


def _referenced_images(md: str) -> list[str]:
    return re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)


def test_every_figure_exists_and_no_two_share_a_name(tmp_path):
    """Table 4.3 draws the same curve for two sets of rows (Fig. 4.5b, Fig. 4.8): they overwrote each other."""
    from PIL import Image

    spec = _spec(tmp_path, FIGURES_43)
    pic = tmp_path / "pic.png"
    Image.new("RGB", (8, 8), (200, 10, 10)).save(pic)
    tables = tmp_path / "tables"
    out = publish(result(spec, "full", image=pic), tables)
    md = out.markdown.read_text()
    names = _referenced_images(md)
    assert len(names) == 4 and len(set(names)) == 4, names
    for name in names:
        assert (tables / name).is_file() and (tables / name).stat().st_size > 50, name
    curves = [tables / n for n in names if "loss" in n]
    assert curves[0].read_bytes() != curves[1].read_bytes()  # two different pictures, not one shown twice
    assert names == [
        "table-T.1-fig1-bars.png",
        "table-T.1-fig2-loss.png",
        "table-T.1-fig3-loss.png",
        "table-T.1-fig4-full-pic.png",
    ]
    # figures of an earlier layout of the same table are removed, nothing else
    (tables / "table-T.1-loss.png").write_bytes(b"stale")
    (tables / "table-T.10-fig1-bars.png").write_bytes(b"another table")
    publish(result(spec, "full", image=pic), tables)
    assert not (tables / "table-T.1-loss.png").exists() and (tables / "table-T.10-fig1-bars.png").exists()
    pngs = sorted(p.name for p in tables.glob("table-T.1-*.png"))
    assert pngs == sorted(names)


def test_bars_have_error_bars_of_the_seed_std(tmp_path):
    from matplotlib.container import ErrorbarContainer

    from hands.harness.plots import bars_figure
    from hands.harness.spec import Figure

    spec = _spec(tmp_path)
    res = result(spec, "full")
    fig = bars_figure(res, Figure("bars", {"columns": ["MSE"]}))
    ax = fig.axes[0]
    errorbars = [c for c in ax.containers if isinstance(c, ErrorbarContainer)]
    assert len(errorbars) == 1
    segments = errorbars[0].lines[2][0].get_segments()  # one vertical segment per row: mean - std .. mean + std
    heights = [seg[1][1] - seg[0][1] for seg in segments]
    stds = [rr.std(spec.column("MSE")) or 0.0 for rr in res.rows]
    assert heights == pytest.approx([2 * s for s in stds])
    assert heights[0] > 0  # Full's two seeds differ
    assert "2 seeds" in ax.get_legend().get_texts()[0].get_text()


def test_tables_show_no_credentials_and_no_absolute_project_paths(tmp_path):
    spec = _spec(tmp_path)
    root = tmp_path / "project"
    res = result(spec, "full", root=root)
    res.provenance["command"] = (
        f"hands reproduce T.1 --root {root} --data {root}/data --tracking-uri http://alice:s3cret@mlflow.example.org"
        "/?token=abc123"
    )
    res.provenance["data"] = str(root / "data")
    out = publish(res, root / "tables", root)
    for path in (out.markdown, root / "tables" / "table-T.1.json"):
        text = path.read_text()
        assert "s3cret" not in text and "abc123" not in text and str(tmp_path) not in text, path
    md = out.markdown.read_text()
    assert "- tracking uri: `sqlite:///.hands/mlflow.db`" in md
    assert "--root . --data data --tracking-uri http://***@mlflow.example.org/?token=***" in md
    assert "- data: `data`" in md


@pytest.mark.parametrize(
    "uri, shown",
    [
        ("http://user:secret@host:5000", "http://***@host:5000"),
        ("https://token@host/path", "https://***@host/path"),
        ("https://host/?token=abc&page=2", "https://host/?token=***&page=2"),
        ("https://host/x?api_key=abc&X-Amz-Signature=def", "https://host/x?api_key=***&X-Amz-Signature=***"),
        ("databricks://profile", "databricks://profile"),
        ("http://127.0.0.1:5000", "http://127.0.0.1:5000"),
    ],
)
def test_redact_uri(uri, shown):
    from hands.harness.tracking import redact_uri

    assert redact_uri(uri) == shown


def test_markdown_notice_renders_under_the_title(tmp_path):
    res = result(_spec(tmp_path), "full")
    res.notice = "Not the table of record: because."
    assert render_markdown(res).splitlines()[2] == "> **Not the table of record: because.**"


def test_table_files_are_replaced_atomically(tmp_path):
    """Two processes finishing one table at once: a reader sees a whole old file or a whole new one, and no
    temporary file is left behind (the files are written beside the table and renamed into place)."""
    import threading

    from hands.harness.tables import write_table

    spec = _spec(tmp_path)
    a, b = result(spec, "full"), result(spec, "full", values={**GOOD, "Full": [(0.05, 0.18), (0.07, 0.2)]})
    folder = tmp_path / "tables"
    write_table(a, folder)
    wholes = {render_markdown(a), render_markdown(b)}
    stop, seen = threading.Event(), []

    def reader():
        while not stop.is_set():
            seen.append((folder / "table-T.1.md").read_text(encoding="utf-8"))

    t = threading.Thread(target=reader)
    t.start()
    for i in range(40):
        write_table(b if i % 2 else a, folder)
    stop.set()
    t.join()
    assert seen and all(text in wholes for text in seen)
    assert sorted(p.name for p in folder.iterdir()) == ["table-T.1.csv", "table-T.1.json", "table-T.1.md"]
