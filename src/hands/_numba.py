"""numba, when it imports: ``njit`` and ``AVAILABLE`` for the project's optional compiled loops.

When numba is missing or broken, ``AVAILABLE`` is False and ``njit`` returns the function unchanged (the modules
that use it then take their numpy/torch formulations instead of calling the loops).
"""

from __future__ import annotations

try:  # pragma: no cover - exercised by whichever is installed
    from numba import njit

    AVAILABLE = True
except Exception:  # noqa: BLE001 - any import failure means: no compiled loops
    AVAILABLE = False

    def njit(*args, **kwargs):  # type: ignore[no-redef]
        def wrap(f):
            return f

        return wrap if not args or not callable(args[0]) else args[0]


__all__ = ["AVAILABLE", "njit"]
