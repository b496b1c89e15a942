"""Atomic file writes (write beside the target, then rename into place) and an advisory file lock between
processes (cheap to import: standard library only).

A reader, or a second process writing the same file, sees the old file or the new one, never a half-written one;
a failed write leaves the old file and no temporary file behind.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

__all__ = ["atomic_write", "file_lock"]


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", fsync: bool = False) -> Iterator[IO]:
    """Open a temporary file beside ``path`` for writing; on success rename it to ``path``.

    Args:
        path: the target file (its folder must exist).
        mode: ``"w"`` (text, UTF-8) or ``"wb"``.
        fsync: flush the data to disk before the rename (for files that must survive a crash).

    Yields:
        the open temporary file.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if mode == "w" else {})) as fh:
            yield fh
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def file_lock(path: str | Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``path`` (created if missing) for the ``with`` block.

    Processes on one machine that take the lock of the same file run their blocks one at a time. Where the lock
    file cannot be opened (a read-only folder) or ``fcntl`` does not exist, the block runs without the lock.
    """
    try:
        import fcntl

        fh = open(path, "a")
    except (ImportError, OSError):
        yield
        return
    with fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
