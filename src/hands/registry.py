"""The paper registry: one entry per paper of the thesis, read by the CLI, the specs and the tests.

Everything here is cheap to import (no torch, lightning or mlflow). A paper's heavy code is named by an import
path (``"hands.papers.modelloss:run_row"``) and loaded only when a row runs. A paper's *defaults* (the nested config
that spec rows override) and its *metrics* live in a light module of the paper (``config.py``) so that specs can be
validated in milliseconds.

Papers outside the package (a test-only paper, a user's extension) register through the ``hands.papers`` entry-point
group or the ``HANDS_PAPERS`` environment variable: a comma-separated list of ``module:attribute`` names, each a
:class:`Paper`.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

#: Every ablation/comparison table of the thesis that the project regenerates, with its chapter and paper.
THESIS_TABLES: dict[str, tuple[str, str]] = {
    "4.1": ("modelloss", "Model-based loss ablation on NYU (mean per-joint error)"),
    "4.2": ("modelloss", "k-means F1 of predicted bone lengths for the two NYU test subjects"),
    "4.3": ("modelloss", "Comparison to the state of the art on NYU (Match-11) and MDPC on HIM"),
    "5.2": ("rgb2hands", "RGB2Hands vs depth- and RGB-based methods on TZIONAS and RGB2HANDS"),
    "6.1": ("handflow", "Deterministic methods against the closest/farthest MultiHands annotation"),
    "6.2": ("handflow", "Predicted pose distributions in MMD"),
    "6.3": ("handflow", "HandFlow ablation on dataset and loss terms (MMD)"),
    "A.1": ("handflow", "MPJPE on InterHand2.6M"),
    "7.6": ("html", "HTML texture model evaluation (Fig. 7.6, curves only) and personalization robustness"),
    "A.2": ("html", "FreiHAND evaluation of the photometric loss (HTML)"),
}

#: The four papers of the thesis: name -> (chapter, title).
THESIS_PAPERS: dict[str, tuple[int, str]] = {
    "modelloss": (4, "Model-based self-supervision for hand pose estimation (depth, SoG loss)"),
    "rgb2hands": (5, "RGB2Hands: live reconstruction of two interacting hands from monocular RGB"),
    "handflow": (6, "HandFlow: modelling hand-interaction uncertainty with a conditional normalizing flow"),
    "html": (7, "HTML: a parametric hand texture model"),
}


@dataclass(frozen=True)
class Paper:
    """One paper packaged as an experiment.

    Attributes:
        name: registry key, used as ``paper:`` in specs (e.g. ``"modelloss"``).
        chapter: thesis chapter (0 for papers that are not part of the thesis, e.g. test-only papers).
        title: one-line title.
        tables: table ids this paper regenerates (e.g. ``("4.1", "4.2", "4.3")``).
        run_row: ``"module:function"``; ``run_row(config: dict, context: RowContext) -> dict[str, float]``.
        defaults: ``"module:attribute"`` of the nested default config (a dict) that rows override.
        metrics: ``"module:attribute"`` of a dict ``metric key -> (unit, description)`` the paper produces.
        curves: ``"module:attribute"`` of a dict ``curve name -> description`` (optional).
        ranges: ``"module:attribute"`` of a dict ``dotted key -> allowed values`` (optional): interval notation
            such as ``"[1, inf)"`` / ``"(0, inf)"`` / ``"[0, 1]"`` or a tuple of choices
            (:func:`hands.harness.config.parse_range`); checked for spec rows, profiles and ``--set``.
        version: bump when a change of the paper's code changes results; part of every config hash so that
            an old run is not reused for new code.
        open_sections: config sections whose keys are free-form (passed through, e.g. ``trainer`` to Lightning).
        uses_hand_model: whether rows depend on the hand model (``--hand-model``); its id joins the config hash.
    """

    name: str
    chapter: int
    title: str
    tables: tuple[str, ...]
    run_row: str
    defaults: str
    metrics: str
    curves: str | None = None
    ranges: str | None = None
    version: str = "1"
    open_sections: tuple[str, ...] = ("trainer",)
    uses_hand_model: bool = True
    _cache: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def _load(self, ref: str) -> Any:
        if ref not in self._cache:
            module, _, attr = ref.partition(":")
            self._cache[ref] = getattr(importlib.import_module(module), attr)
        return self._cache[ref]

    def load_defaults(self) -> dict[str, Any]:
        """The paper's default config (a fresh deep copy)."""
        import copy

        return copy.deepcopy(self._load(self.defaults))

    def load_metrics(self) -> Mapping[str, tuple[str, str]]:
        return self._load(self.metrics)

    def load_curves(self) -> Mapping[str, str]:
        return self._load(self.curves) if self.curves else {}

    def load_ranges(self) -> Mapping[str, Any]:
        return self._load(self.ranges) if self.ranges else {}

    def load_run_row(self) -> Callable[..., Mapping[str, float]]:
        return self._load(self.run_row)


_BUILTIN: tuple[Paper, ...] = (
    # Papers register here as they land; a thesis table without a registered paper shows as not reproducible.
    Paper(
        name="modelloss",
        chapter=4,
        title=THESIS_PAPERS["modelloss"][1],
        tables=("4.1", "4.2", "4.3"),
        run_row="hands.papers.modelloss.experiment:run_row",
        defaults="hands.papers.modelloss.config:DEFAULTS",
        metrics="hands.papers.modelloss.config:METRICS",
        curves="hands.papers.modelloss.config:CURVES",
        ranges="hands.papers.modelloss.config:RANGES",
        version="2",  # 2: capped E_dissim, fixed sigma_h, E_collision contact radius (single-frame proofs)
    ),
    Paper(
        name="rgb2hands",
        chapter=5,
        title=THESIS_PAPERS["rgb2hands"][1],
        tables=("5.2",),
        run_row="hands.papers.rgb2hands.experiment:run_row",
        defaults="hands.papers.rgb2hands.config:DEFAULTS",
        metrics="hands.papers.rgb2hands.config:METRICS",
        curves="hands.papers.rgb2hands.config:CURVES",
        ranges="hands.papers.rgb2hands.config:RANGES",
    ),
    Paper(
        name="handflow",
        chapter=6,
        title=THESIS_PAPERS["handflow"][1],
        tables=("6.1", "6.2", "6.3", "A.1"),
        run_row="hands.papers.handflow.experiment:run_row",
        defaults="hands.papers.handflow.config:DEFAULTS",
        metrics="hands.papers.handflow.config:METRICS",
        curves="hands.papers.handflow.config:CURVES",
        ranges="hands.papers.handflow.config:RANGES",
    ),
    Paper(
        name="html",
        chapter=7,
        title=THESIS_PAPERS["html"][1],
        tables=("7.6", "A.2"),
        run_row="hands.papers.html.experiment:run_row",
        defaults="hands.papers.html.config:DEFAULTS",
        metrics="hands.papers.html.config:METRICS",
        curves="hands.papers.html.config:CURVES",
        ranges="hands.papers.html.config:RANGES",
    ),
)

_registry: dict[str, Paper] | None = None


def _discover() -> dict[str, Paper]:
    papers = {p.name: p for p in _BUILTIN}
    try:
        from importlib.metadata import entry_points

        for ep in entry_points(group="hands.papers"):
            paper = ep.load()
            papers[paper.name] = paper
    except Exception:  # pragma: no cover - a broken third-party plugin must not break the CLI
        pass
    for ref in filter(None, (s.strip() for s in os.environ.get("HANDS_PAPERS", "").split(","))):
        module, _, attr = ref.partition(":")
        paper = getattr(importlib.import_module(module), attr or "PAPER")
        papers[paper.name] = paper
    return papers


def papers() -> dict[str, Paper]:
    """All registered papers, by name."""
    global _registry
    if _registry is None:
        _registry = _discover()
    return _registry


def register(paper: Paper) -> None:
    """Register a paper at run time (tests, notebooks)."""
    papers()[paper.name] = paper


def get_paper(name: str) -> Paper | None:
    return papers().get(name)
