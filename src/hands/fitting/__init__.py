"""Model fitting shared by chapters 5-7: a batched Levenberg-Marquardt solver (:mod:`hands.fitting.lm`).

Importing this package is cheap: torch is imported only when a name (``solve``, ``LMResult``,
``color_columns``) is first used.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "BlockJacobian": "hands.fitting.lm",
    "solve": "hands.fitting.lm",
    "LMResult": "hands.fitting.lm",
    "STATUS": "hands.fitting.lm",
    "color_columns": "hands.fitting.lm",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'hands.fitting' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
