"""A fingerprinted, atomic dataset cache, on disk and in memory (shared by every paper).

A generated (or pre-processed) dataset is a pure function of its generator, the generator's version and its
parameters; :func:`fingerprint` hashes the three, and :func:`cached` keeps the dataset under that key:

* **On disk**, as ``<cache_dir>/<fingerprint>.npz`` (compressed arrays plus the fingerprint), written to a
  temporary file in the same folder, flushed and renamed (:func:`write_npz`), so a killed process never leaves a
  half file. A file that cannot be read, lacks an array or holds another fingerprint is regenerated.
* **In memory**, in a bounded LRU (:class:`MemoryCache`, :data:`MEMORY`) keyed by the same fingerprint, so the rows
  of one invocation that use the same data share one copy instead of reading (and holding) it once per row.
  Cached values are shared: callers must not modify them (containers should make their arrays read-only).

A paper converts its container to and from a ``{name: array}`` dict (``save`` / ``load`` of :func:`cached`).
Bump the generator's version whenever its output changes: the fingerprint changes and old files are ignored.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from hands.errors import DataError
from hands.fileio import atomic_write, file_lock

__all__ = ["MEMORY", "MemoryCache", "cached", "fingerprint", "read_npz", "write_npz"]

T = TypeVar("T")

_FINGERPRINT_KEY = "__fingerprint__"


def fingerprint(generator: str, version: str, **params: Any) -> str:
    """16-hex-digit sha256 of a generator's name, version and parameters (JSON with sorted keys).

    Args:
        generator: the generator's name, e.g. ``"nyu_like"``.
        version: the generator's version string (bump it when its output changes).
        **params: every argument the output depends on (JSON-serialisable; others are ``str()``-ed).

    Returns:
        the fingerprint, e.g. ``"3f2a..."`` (16 characters).

    Example:
        >>> fingerprint("toy", "v1", n=3) == fingerprint("toy", "v1", n=3) != fingerprint("toy", "v2", n=3)
        True
    """
    blob = json.dumps({"version": version, "generator": generator, **params}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def write_npz(path: str | Path, arrays: Mapping[str, np.ndarray], fp: str) -> None:
    """Write ``arrays`` and the fingerprint ``fp`` to ``path`` (``.npz``, compressed) atomically.

    Raises:
        OSError: the folder cannot be created or written (the temporary file is removed).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "wb", fsync=True) as f:
        np.savez_compressed(f, **{_FINGERPRINT_KEY: np.array(fp)}, **arrays)


def read_npz(path: str | Path, required: Iterable[str], expected_fingerprint: str | None = None) -> dict[str, Any]:
    """Read a file of :func:`write_npz`.

    Args:
        path: the ``.npz`` file.
        required: names of the arrays that must be present.
        expected_fingerprint: if given, the fingerprint the file must hold.

    Returns:
        ``{name: array}`` of every array in the file (without the fingerprint).

    Raises:
        DataError: missing, unreadable (damaged zip / npy, pickled objects), lacking an array, or another
            fingerprint; one line naming the file.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: cached data set not found")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except Exception as exc:  # zip / zlib / npy format errors of a damaged file
        raise DataError(f"{path}: unreadable cached data set ({type(exc).__name__})") from None
    missing = [k for k in (_FINGERPRINT_KEY, *required) if k not in data]
    if missing:
        raise DataError(f"{path}: cached data set lacks {missing}")
    fp = str(data.pop(_FINGERPRINT_KEY))
    if expected_fingerprint is not None and fp != expected_fingerprint:
        raise DataError(f"{path}: fingerprint {fp} does not match the expected {expected_fingerprint}")
    return data


class MemoryCache:
    """A thread-safe LRU of datasets keyed by fingerprint, bounded by their total size in bytes.

    Args:
        max_bytes: the bound; the least recently used entries are dropped beyond it (an entry larger than the
            bound is not kept at all). ``0`` disables the cache.
    """

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = int(max_bytes)
        self._items: OrderedDict[str, tuple[Any, int]] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._items)

    @property
    def nbytes(self) -> int:
        """Total size of the cached values, bytes."""
        return sum(size for _, size in self._items.values())

    def get(self, key: str) -> Any | None:
        """The value of ``key`` (now the most recently used), or None."""
        with self._lock:
            item = self._items.get(key)
            if item is None:
                return None
            self._items.move_to_end(key)
            return item[0]

    def put(self, key: str, value: Any, nbytes: int) -> None:
        """Keep ``value`` (of ``nbytes`` bytes) under ``key``, dropping the least recently used beyond the bound."""
        with self._lock:
            self._items.pop(key, None)
            if nbytes > self.max_bytes:
                return
            self._items[key] = (value, int(nbytes))
            total = sum(size for _, size in self._items.values())
            while total > self.max_bytes:
                _, (_, size) = self._items.popitem(last=False)
                total -= size

    def clear(self) -> None:
        """Drop every entry."""
        with self._lock:
            self._items.clear()


def _memory_limit() -> int:
    raw = os.environ.get("HANDS_DATA_MEMORY_MB", "1536")
    try:
        return max(int(float(raw) * (1 << 20)), 0)
    except ValueError:
        return 1536 << 20


# The process-wide cache of loaded datasets (``HANDS_DATA_MEMORY_MB``, default 1536 MB; 0 disables it).
MEMORY = MemoryCache(_memory_limit())


def cached(
    cache_dir: str | Path | None,
    fp: str,
    build: Callable[[], T],
    save: Callable[[T], Mapping[str, np.ndarray]],
    load: Callable[[dict[str, Any], str], T],
    required: Iterable[str] = (),
    memory: MemoryCache | None = MEMORY,
) -> T:
    """The dataset of fingerprint ``fp``: from memory, else from ``cache_dir``, else built (and stored in both).

    Args:
        cache_dir: the cache folder (None: no disk cache).
        fp: the dataset's :func:`fingerprint`.
        build: makes the dataset.
        save: the dataset as ``{name: array}`` for the file.
        load: the dataset from the arrays of the file and ``fp``; raise ValueError (or DataError) if they are
            inconsistent (the file is then regenerated).
        required: array names the file must hold.
        memory: the in-memory cache (None: none); the value's size is its ``nbytes`` attribute.

    Returns:
        the dataset.
    """
    if memory is not None:
        hit = memory.get(fp)
        if hit is not None:
            return hit
    value = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"{fp}.npz"
        with contextlib.suppress(OSError):
            path.parent.mkdir(parents=True, exist_ok=True)
        # processes sharing the cache (``--jobs``) build a dataset once; the others wait, then read it
        with file_lock(path.with_name(path.name + ".lock")):
            if path.is_file():
                try:
                    value = load(read_npz(path, required, fp), fp)
                except (DataError, ValueError, KeyError):
                    value = None  # corrupt or stale: regenerate below
            if value is None:
                value = build()
                write_npz(path, save(value), fp)
    else:
        value = build()
    if memory is not None:
        memory.put(fp, value, int(getattr(value, "nbytes", 0)))
    return value
