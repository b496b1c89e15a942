"""Chapter 7 end to end: the regressor's losses, and Table A.2 on a FreiHAND-format folder the test writes.

The tiny reproduction on synthetic data runs in ``tests/harness/test_experiments.py``.
"""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import torch

from hands.cli import main

REPO = Path(__file__).resolve().parents[2]


def _module(photometric: float):
    from hands.models.hand_model import load_hand_model
    from hands.papers.html.config import DEFAULTS
    from hands.papers.html.experiment import texture_model
    from hands.papers.html.regressor import RegressorModule

    cfg = copy.deepcopy(DEFAULTS)
    cfg["data"]["image_px"] = 32
    cfg["model"].update(width=4, blocks=(1, 1, 1, 1))
    cfg["loss"] = {k: 0.0 for k in cfg["loss"]} | {"photometric": photometric, "kp2d": 1.0}
    pca = texture_model({"n_subjects": 4, "texture_px": 16, "components": 4, "shading_removal": True})
    return RegressorModule(cfg, pca, load_hand_model("builtin", "right"))


def _batch():
    from hands.papers.html.freihand import make_freihand
    from hands.papers.html.regressor import _Batches

    frei = make_freihand({"image_px": 32, "n_samples": 4}, 3, None)
    return next(iter(_Batches(frei, 4, 0)))


def test_photometric_term_reaches_the_network_and_switches_off():
    from hands.papers.html.regressor import decode, loss_terms

    batch = _batch()
    for w, present in ((1.0, True), (0.0, False)):
        m = _module(w)
        pred = decode(m.net(batch["rgb"]), batch["K"], 32, m.hand_model)
        terms = loss_terms(pred, batch, m.weights, m.layer, m.pca_t)
        assert ("photometric" in terms) == present
        if present:
            assert float(terms["photometric"]) > 0
            terms["photometric"].backward()
            head = m.net.head.weight.grad
            assert head is not None and float(head.abs().sum()) > 0  # through render -> texture / pose -> head


def test_a_channels_last_input_trains():
    """A permuted (channels-last strided) image batch made the CPU convolution's backward crash (segfault)."""
    m = _module(0.0)
    rgb = torch.rand(4, 32, 32, 3).permute(0, 3, 1, 2)
    assert not rgb.is_contiguous()
    m.net(rgb).sum().backward()
    assert all(p.grad is not None for p in m.net.stem.parameters())


def test_freihand_format_data_runs_table_a2(tmp_path):
    from hands.papers.html.freihand import make_freihand, write_freihand_fixture

    frei = make_freihand({"image_px": 32, "n_samples": 12}, 5, None)
    data = write_freihand_fixture(tmp_path / "FreiHAND", frei)
    root = tmp_path / "proj"
    (root / "experiments").mkdir(parents=True)
    shutil.copy(REPO / "experiments" / "table-A.2.yaml", root / "experiments")
    assert main(["reproduce", "A.2", "--profile", "tiny", "--root", str(root), "--data", str(data)]) == 0
    folder = root / "tables" / "tiny"
    path = next(p for p in (folder / "table-A.2.json", folder / "table-A.2.partial.json") if p.exists())
    rows = {r["name"]: r for r in json.loads(path.read_text())["rows"]}
    proposed = rows["Regressor + photometric loss (HTML)"]
    assert proposed["status"] == "ok" and proposed["cells"]["KP Error"]["mean"] > 0
