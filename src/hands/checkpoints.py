"""Network checkpoints of the papers: one torch file per trained network, written atomically, read safely (a
shared layer: the papers import it; it imports no paper and not the harness).

A checkpoint is a dict ``{"format": FORMAT, "model": model config, "state_dict": ..., **extra}`` saved with
``torch.save`` and read with ``torch.load(weights_only=True)`` (no code runs while reading). ``FORMAT`` names the
paper and version (``"hands.rgb2hands.net/1"``), so a checkpoint of another network is refused by name instead of
failing on a state-dict mismatch. Reading errors of any kind are one :class:`~hands.errors.HandsError` line that
names the file.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import torch

from hands.errors import HandsError
from hands.fileio import atomic_write

T = TypeVar("T")


def write_checkpoint(path: str | Path, fmt: str, model_config: dict, net: torch.nn.Module, **extra) -> Path:
    """Save ``net``'s state dict (on the CPU) with its format tag, model config and ``extra`` entries to ``path``
    (a temporary file renamed into place, so an interrupted write leaves no partial checkpoint); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in net.state_dict().items()}
    with atomic_write(path, "wb") as fh:
        torch.save({"format": fmt, "model": model_config, "state_dict": state, **extra}, fh)
    return path


def read_checkpoint(path: str | Path, fmt: str, what: str, build: Callable[[dict], T]) -> T:
    """Read a checkpoint written by :func:`write_checkpoint` and turn it into an object with ``build(ckpt)``.

    Args:
        path: the file.
        fmt: the format tag it must carry.
        what: the network's name in messages (``"rgb2hands network"``).
        build: ``ckpt dict -> object`` (builds the network, loads the state dict strictly); any exception it raises
            is reported as an unreadable checkpoint.

    Raises:
        HandsError: ``"<path>: <what> checkpoint not found"`` or ``"<path>: not a readable <what> checkpoint
            (<reason>)"``.
    """
    path = Path(path)
    if not path.is_file():
        raise HandsError(f"{path}: {what} checkpoint not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(ckpt, dict) or ckpt.get("format") != fmt:
            raise ValueError(f"not a {fmt} checkpoint")
        return build(ckpt)
    except Exception as e:  # noqa: BLE001 - any failure to read it is the same user error
        why = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise HandsError(f"{path}: not a readable {what} checkpoint ({why[:200]})") from None
