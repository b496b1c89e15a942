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


def plain_cpu(*tensors) -> bool:
    """Whether a compiled loop may stand in for torch operations on ``tensors``: numba present, CPU tensors of
    one float dtype (float32/64), no gradient to record and no ``torch.func`` transform active."""
    import torch

    dt = tensors[0].dtype
    return (
        AVAILABLE
        and dt in (torch.float32, torch.float64)
        and all(t.device.type == "cpu" and t.dtype == dt for t in tensors)
        and not (torch.is_grad_enabled() and any(t.requires_grad for t in tensors))
        and not torch._C._are_functorch_transforms_active()
    )


__all__ = ["AVAILABLE", "njit", "plain_cpu"]
