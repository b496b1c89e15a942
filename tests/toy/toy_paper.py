"""A test-only paper: a small MLP regression trained with real Lightning and logged to real MLflow.

It drives the harness end to end in the tests (``HANDS_PAPERS=toy_paper:PAPER``). Its ``fail`` section makes a
row raise, produce a NaN loss, or sleep, so that failure isolation and resume can be tested. The Lightning module
is a module attribute (``ToyNet``, made on first use so that importing this file stays free of torch), so that
``trainer.strategy=ddp_spawn`` can pickle it into its worker processes; the loss curve is read back from the
row's MLflow run, which rank 0 alone writes.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from hands.registry import Paper

DEFAULTS = {
    "data": {"n_train": 96, "n_test": 48, "dim": 4, "noise": 0.1},
    "model": {"hidden": 8},
    "train": {"lr": 0.05, "epochs": 3, "batch_size": 16},
    "fail": {"raise": False, "nan": False, "sleep_s": 0.0, "marker": "", "bad_input": False, "no_mae": False},
    "trainer": {"accelerator": "cpu", "devices": 1},
}
METRICS = {
    "mse": ("", "test mean squared error"),
    "mae": ("", "test mean absolute error"),
    "train_loss": ("", "last training loss"),
}
CURVES = {"loss": "training loss per epoch"}
RANGES = {"train.lr": "(0, inf)", "train.epochs": "[1, inf)", "data.noise": "[0, inf)", "model.hidden": "[1, inf)"}

# Bump when _data changes (part of the data fingerprint, like a real generator's).
GENERATOR_VERSION = "toy-1"
# The training loss is LOSS_SCALE x MSE (a constant that the reuse tests change in a copy of this file).
LOSS_SCALE = 1.0

PAPER = Paper(
    name="toy",
    chapter=0,
    title="Toy regression (test-only paper)",
    tables=("T.1", "T.2"),
    run_row="toy_paper:run_row",
    defaults="toy_paper:DEFAULTS",
    metrics="toy_paper:METRICS",
    curves="toy_paper:CURVES",
    ranges="toy_paper:RANGES",
    uses_hand_model=False,
)


def _data(cfg, seed):
    import numpy as np

    rng = np.random.default_rng(1234)  # the task is fixed; the seed varies the sample and the init
    w = rng.normal(size=(cfg["dim"], 1))
    rs = np.random.default_rng(seed)
    n = cfg["n_train"] + cfg["n_test"]
    x = rs.normal(size=(n, cfg["dim"]))
    y = np.tanh(x @ w) + cfg["noise"] * rs.normal(size=(n, 1))
    return x.astype("float32"), y.astype("float32")


def __getattr__(name):
    if name != "ToyNet":
        raise AttributeError(name)
    import lightning as L
    import torch

    class ToyNet(L.LightningModule):
        def __init__(self, config):
            super().__init__()
            self.config = config
            d, h = config["data"]["dim"], config["model"]["hidden"]
            self.net = torch.nn.Sequential(torch.nn.Linear(d, h), torch.nn.Tanh(), torch.nn.Linear(h, 1))

        def training_step(self, batch, _):
            xb, yb = batch
            loss = LOSS_SCALE * torch.nn.functional.mse_loss(self.net(xb), yb)
            if self.config["fail"]["nan"]:
                loss = loss * float("nan")
            if not torch.isfinite(loss):
                raise FloatingPointError(f"loss is {loss.item()} at step {self.global_step}")
            self.log("train_loss", loss, on_epoch=True, on_step=False, sync_dist=True)
            return loss

        def configure_optimizers(self):
            return torch.optim.Adam(self.parameters(), lr=self.config["train"]["lr"])

    ToyNet.__qualname__ = "ToyNet"  # pickled by reference as toy_paper.ToyNet
    globals()["ToyNet"] = ToyNet
    return ToyNet


def run_row(config, context):
    import numpy as np
    import torch
    from mlflow import MlflowClient
    from torch.utils.data import DataLoader, TensorDataset

    fail = config["fail"]
    if fail["marker"]:
        Path(f"{fail['marker']}-{context.row}-{context.seed}").write_text("started")
    if fail["sleep_s"]:
        time.sleep(fail["sleep_s"])
    if fail["bad_input"]:
        from hands.errors import DataError

        raise DataError(f"{context.data_dir or 'data'}/train.csv: truncated file (expected 96 rows, got 3)")
    if fail["raise"]:
        raise ValueError("bad data: this row was asked to fail")
    x, y = _data(config["data"], context.seed)
    n = config["data"]["n_train"]
    model = sys.modules[__name__].ToyNet(config)
    loader = DataLoader(
        TensorDataset(torch.from_numpy(x[:n]), torch.from_numpy(y[:n])),
        batch_size=config["train"]["batch_size"],
        shuffle=True,  # seeded by the harness; a torch.Generator here could not be sent to ddp_spawn's workers
    )
    trainer = context.trainer(max_epochs=config["train"]["epochs"], log_every_n_steps=1)
    trainer.fit(model, loader)
    with torch.no_grad():
        pred = model.net(torch.from_numpy(x[n:])).numpy()
    err = pred - y[n:]
    history = MlflowClient(context.tracking_uri).get_metric_history(context.run_id, "train_loss")
    losses = [m.value for m in sorted(history, key=lambda m: (m.step, m.timestamp))]
    context.log_curve("loss", list(range(1, len(losses) + 1)), losses, "epoch", "training MSE")
    mae = None if config["fail"]["no_mae"] else float(np.mean(np.abs(err)))  # None: undefined for this row
    return {"mse": float(np.mean(err**2)), "mae": mae, "train_loss": losses[-1]}
