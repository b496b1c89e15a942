"""What ``run_row(config, context)`` gets besides its config: seed, paths, logger, artifact helpers.

A paper never opens MLflow runs itself: it logs through :attr:`RowContext.logger` (a Lightning ``MLFlowLogger``
bound to the row's child run) and hands curves and pictures to :meth:`log_curve` / :meth:`log_image`, which the
runner stores as artifacts of the child run and uses for the table's figures.
"""

from __future__ import annotations

import json
import logging
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class RowContext:
    """Everything a row needs from the harness.

    Attributes:
        seed: the row's seed (the runner has already seeded python, numpy and torch with it).
        profile: ``tiny``, ``smoke`` or ``full``.
        table, row: the table and row that asked (results must not depend on them).
        run_id: the MLflow child run of this row x seed.
        tracking_uri: the MLflow store.
        experiment: the MLflow experiment name.
        data_dir: the user's ``--data`` folder, or None for the synthetic default.
        hand_model: ``"builtin"`` or the path given with ``--hand-model``.
        cache_dir: where generated data is cached by fingerprint (shared between rows and runs).
        work_dir: a scratch folder for this row; files put in ``work_dir / "artifacts"`` are logged.
        trainer_overrides: the config's ``trainer`` section, passed through to Lightning.
        code_fp: the fingerprint of the code that computes the row (``hands.code_fingerprint``, part of the reuse
            key); a paper that caches what several rows share (e.g. one trained network) keys it on this too.
        data_fp: the data fingerprint (``hands.data_fingerprint``).
    """

    seed: int
    profile: str
    table: str
    row: str
    run_id: str
    tracking_uri: str
    experiment: str
    data_dir: Path | None
    hand_model: str
    cache_dir: Path
    work_dir: Path
    trainer_overrides: dict[str, Any] = field(default_factory=dict)
    code_fp: str = ""
    data_fp: str = ""
    curves: dict[str, dict[str, Any]] = field(default_factory=dict)
    images: dict[str, str] = field(default_factory=dict)
    _logger: Any = None

    @property
    def artifacts_dir(self) -> Path:
        """``work_dir / "artifacts"`` (created): everything in it is logged as an artifact of the row's run."""
        path = self.work_dir / "artifacts"
        path.mkdir(parents=True, exist_ok=True)
        return path

    @property
    def logger(self):
        """A Lightning ``MLFlowLogger`` writing into this row's child run."""
        if self._logger is None:
            from lightning.pytorch.loggers import MLFlowLogger

            self._logger = MLFlowLogger(
                experiment_name=self.experiment, tracking_uri=self.tracking_uri, run_id=self.run_id
            )
        return self._logger

    def trainer(self, **kwargs: Any):
        """A ``lightning.Trainer`` logging to this row; ``kwargs`` are the paper's settings (e.g. ``max_steps``),
        and the config's ``trainer`` section (``--set trainer.accelerator=gpu trainer.devices=4``) wins over them."""
        import lightning as L

        options: dict[str, Any] = {
            "logger": self.logger,
            "enable_checkpointing": False,
            "enable_progress_bar": False,
            "enable_model_summary": False,
            "deterministic": "warn",
            "accelerator": "cpu",
            "devices": 1,
        }
        options.update(kwargs)
        options.update(self.trainer_overrides)
        return L.Trainer(**options)

    def log_curve(
        self, name: str, x: Sequence[float], y: Sequence[float], x_label: str = "", y_label: str = ""
    ) -> None:
        """Record a curve (e.g. percentage of correct frames over thresholds) for this row."""
        data = {
            "x": [float(v) for v in x],
            "y": [float(v) for v in y],
            "x_label": x_label,
            "y_label": y_label,
        }
        if len(data["x"]) != len(data["y"]):
            raise ValueError(f"curve {name}: x has {len(data['x'])} points, y has {len(data['y'])}")
        self.curves[name] = data
        folder = self.artifacts_dir / "curves"
        folder.mkdir(exist_ok=True)
        (folder / f"{name}.json").write_text(json.dumps(data))

    def log_image(self, name: str, path: str | Path) -> None:
        """Record a picture (PNG) this row made; ``name`` is what a spec's ``image`` figure refers to."""
        import shutil

        folder = self.artifacts_dir / "images"
        folder.mkdir(exist_ok=True)
        dst = folder / name
        if Path(path).resolve() != dst.resolve():
            shutil.copyfile(path, dst)
        self.images[name] = str(dst)


class quiet_training:
    """Silence Lightning's banners and the warnings that do not concern a user of the harness."""

    def __enter__(self):
        """Raise Lightning's loggers to ERROR and filter the known harmless warnings."""
        self._levels = {}
        for name in (
            "lightning",
            "lightning.pytorch",
            "lightning.fabric",
            "lightning.pytorch.utilities.rank_zero",
            "lightning.fabric.utilities.rank_zero",
            "lightning.pytorch.accelerators.cuda",
            "pytorch_lightning",
        ):
            lg = logging.getLogger(name)
            self._levels[name] = lg.level
            lg.setLevel(logging.ERROR)
        self._warnings = warnings.catch_warnings()
        self._warnings.__enter__()
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        warnings.filterwarnings("ignore", message=".*GPU available but not used.*")
        warnings.filterwarnings("ignore", message=".*is an invalid version and will not be supported.*")
        warnings.filterwarnings("ignore", message=".*treespec.*")
        warnings.filterwarnings("ignore", category=UserWarning, module="lightning")
        warnings.filterwarnings("ignore", category=FutureWarning, module="mlflow")
        return self

    def __exit__(self, *exc):
        """Restore the logger levels and the warning filters."""
        self._warnings.__exit__(*exc)
        for name, level in self._levels.items():
            logging.getLogger(name).setLevel(level)
        return False
