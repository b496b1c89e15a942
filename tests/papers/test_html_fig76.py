"""Table 7.6 (chapter 7): Fig. 7.6's texture model rows and the personalization robustness rows.

End to end through the CLI in the tiny profile (a tmp project with the repository's spec), plus the pieces: the
``k`` the columns read, the row dispatch, and the choice of ``w_reg`` on the validation subjects only.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from hands.cli import main

REPO = Path(__file__).resolve().parents[2]
TEXTURE_COLS = ("Explained variance", "Generalization", "Specificity")
PERS_COLS = ("Completion", "Seen texels")
TINY_TEXTURE = {"n_subjects": 4, "texture_px": 16, "components": 7, "shading_removal": True}
TINY_PERS = {"method": "fit", "n_val": 1, "n_test": 1, "image_px": 32, "noise": 0.05, "corruption": 0.15,
             "init_offset_mm": 6.0}  # fmt: skip


def test_table_7_6_tiny_through_the_cli(tmp_path):
    (tmp_path / "experiments").mkdir()
    shutil.copy(REPO / "experiments" / "table-7.6.yaml", tmp_path / "experiments")
    assert main(["reproduce", "7.6", "--profile", "tiny", "--root", str(tmp_path)]) == 0
    folder = tmp_path / "tables" / "tiny"
    data = json.loads((folder / "table-7.6.json").read_text())
    rows = {r["name"]: r for r in data["rows"]}
    assert all(r["status"] == "ok" for r in rows.values())
    for name in ("HTML, with shading removal (w/ sr)", "HTML, without shading removal (w/o sr)"):
        cells = rows[name]["cells"]
        assert 0 < cells["Explained variance"]["mean"] <= 1
        assert 0 < cells["Generalization"]["mean"] < 0.5 and 0 < cells["Specificity"]["mean"] < 0.5
        assert all(cells[c]["mean"] is None for c in PERS_COLS)  # not this row's columns: n/a
    fit, direct = rows["Texture fit (HTML α, Tikhonov, Eq. 7.6)"], rows["Direct projection (no model)"]
    for r in (fit, direct):
        assert all(r["cells"][c]["mean"] is None for c in TEXTURE_COLS)
        assert 0 < r["cells"]["Completion"]["mean"] < 0.5 and 0 < r["cells"]["Seen texels"]["mean"] < 0.5
    assert all(c["published"] is None for r in rows.values() for c in r["cells"].values())
    verdicts = {c["kind"]: [] for c in data["claims"]}
    for c in data["claims"]:
        verdicts[c["kind"]].append(c["holds"])
    assert len(data["claims"]) == 7 and sorted(verdicts) == ["better", "monotone"]
    assert all(v in (True, False) for vs in verdicts.values() for v in vs)  # every claim could be checked
    md = (folder / "table-7.6.md").read_text()
    assert "the thesis prints no numbers for this table" in md
    figures = {p.name for p in folder.glob("table-7.6-fig*")}
    assert {"table-7.6-fig1-compactness.png", "table-7.6-fig2-generalization.png"} <= figures
    assert any("fig-7-9" in f for f in figures) and any("components" in f for f in figures)
    assert len(figures) == 7


def test_column_k_is_ten_percent_of_the_components():
    from hands.papers.html.fig76 import column_k

    assert column_k(102, 0.1) == 10  # 51 subjects: 10 of 101
    assert column_k(24, 0.1) == 2 and column_k(8, 0.1) == 1  # smoke, tiny
    assert column_k(8, 1.0) == 7
    with pytest.raises(ValueError, match="k_frac"):
        column_k(8, 0.0)


def test_run_row_dispatch_rejects_an_unknown_kind():
    from hands.papers.html.config import DEFAULTS
    from hands.papers.html.experiment import run_row

    config = {**DEFAULTS, "eval": {**DEFAULTS["eval"], "kind": "nope"}}
    with pytest.raises(ValueError, match="eval.kind: expected"):
        run_row(config, None)


def test_w_reg_is_chosen_on_the_validation_subjects_only():
    """More scored subjects change the scored numbers but not the validation curve nor the chosen ``w_reg``
    (the held-out subjects follow the PCA's and the validation ones); w_reg is the argmin of the curve."""
    from hands.papers.html.fig76 import W_REG_GRID, personalization_experiment

    one = personalization_experiment(TINY_TEXTURE, TINY_PERS, seed=5)
    two = personalization_experiment(TINY_TEXTURE, {**TINY_PERS, "n_test": 2}, seed=5)
    assert len(one.fit_completion) == 2 and len(two.fit_completion) == 4  # two images (hands) per subject
    assert np.array_equal(one.val_mad, two.val_mad) and float(one.w_reg) == float(two.w_reg)
    assert np.array_equal(one.w_reg_grid, W_REG_GRID)
    assert float(one.w_reg) == W_REG_GRID[int(np.argmin(one.val_mad))]
    assert np.allclose(one.fit_completion, two.fit_completion[:2])  # the first scored subject is the same
    # another validation split (one more validation subject) gives another curve
    three = personalization_experiment(TINY_TEXTURE, {**TINY_PERS, "n_val": 2}, seed=5)
    assert not np.array_equal(three.val_mad, one.val_mad)
    assert one.images.dtype == np.uint8 and one.truth.shape == (2, 16, 16, 3)
