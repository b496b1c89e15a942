"""Trained models shared by the rows of one or several tables (one network for every fitter ablation, say).

A row that needs a model another row (or seed) also needs calls :func:`shared_model`: the first caller trains it
and stores it under the cache folder by a fingerprint of everything it depends on (the config sections it names,
the seed unless ``per_seed=False``, the hand model, the ``--data`` folder, the code and data fingerprints of the
row), behind a file lock, so that under ``--jobs`` two processes never train the same model; every later caller
loads it. The row that trained it logs its training; the others log ``shared.*`` params naming that run.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["shared_model"]


def shared_model(
    kind: str,
    key: dict[str, Any],
    context: Any,
    build: Callable[[], Any],
    save: Callable[[Any, Path], None],
    load: Callable[[Path], Any],
    per_seed: bool = True,
) -> tuple[Any, dict[str, str]]:
    """A trained model shared by rows: load it if a row already trained it, else train, store and return it.

    Args:
        kind: ``"network"`` or ``"crop"`` (file prefix).
        key: everything the model depends on besides seed, hand model and code (config sections).
        context: the row's :class:`hands.harness.context.RowContext`.
        build: trains the model (logs through the row's logger).
        save: writes the model to a path; load: reads it back.
        per_seed: False for what does not depend on the run seed (a deterministic fit with no training): it is
            computed once and every seed's row reuses it (their spread is then 0 by construction).

    Returns:
        ``(model, info)`` with ``info = {"shared.<kind>": fingerprint, "shared.<kind>_run": run that trained it,
        "shared.<kind>_trained_here": "true"/"false"}``.
    """
    from hands.fileio import file_lock

    payload = {"kind": kind, "key": key, "seed": context.seed if per_seed else None, "hand_model": context.hand_model}
    payload["data_dir"] = str(context.data_dir) if context.data_dir else None
    payload["code"] = context.code_fp  # what the runner keys reuse on: a code change retrains
    payload["data"] = context.data_fp
    fp = hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:16]
    folder = Path(context.cache_dir) / "models"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{kind}-{fp}.pt"
    meta = path.with_suffix(".json")
    with file_lock(path.with_suffix(".lock")):
        if path.exists() and meta.exists():
            try:
                model = load(path)
                trained_by = json.loads(meta.read_text()).get("run_id", "")
                return model, {f"shared.{kind}": fp, f"shared.{kind}_run": trained_by, f"shared.{kind}_here": "false"}
            except Exception:  # a corrupt file (an interrupted write cannot leave one: see below): train again
                pass
        model = build()
        tmp = path.with_suffix(".tmp")
        save(model, tmp)
        tmp.replace(path)
        meta.write_text(json.dumps({"run_id": context.run_id, "row": context.row, "table": context.table}))
    return model, {f"shared.{kind}": fp, f"shared.{kind}_run": context.run_id, f"shared.{kind}_here": "true"}
