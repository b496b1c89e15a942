"""Tests of the generic fingerprinted, atomic dataset cache (hands.data.cache): on disk and in memory."""

from __future__ import annotations

import numpy as np
import pytest

from hands.data.cache import MemoryCache, cached, fingerprint, read_npz, write_npz
from hands.errors import DataError


class Toy:
    """A minimal dataset container, as a paper of chapters 5-7 would write one."""

    def __init__(self, x: np.ndarray) -> None:
        self.x = x

    @property
    def nbytes(self) -> int:
        return self.x.nbytes

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"x": self.x}

    @classmethod
    def from_arrays(cls, arrays: dict, fp: str) -> Toy:
        if arrays["x"].shape != (4,):
            raise ValueError("x: wrong shape")
        return cls(arrays["x"])


def _get(tmp_path, fp, calls, memory=None, value=1.0):
    def build() -> Toy:
        calls.append(fp)
        return Toy(np.full(4, value))

    return cached(tmp_path, fp, build, Toy.to_arrays, Toy.from_arrays, ("x",), memory=memory)


def test_fingerprint_covers_generator_version_and_params():
    base = fingerprint("gen", "v1", n=3, seed=0)
    assert len(base) == 16 and base == fingerprint("gen", "v1", seed=0, n=3)  # key order does not matter
    others = {fingerprint("gen", "v2", n=3, seed=0), fingerprint("other", "v1", n=3, seed=0),
              fingerprint("gen", "v1", n=4, seed=0)}  # fmt: skip
    assert base not in others and len(others) == 3


def test_build_once_then_read_the_file(tmp_path):
    calls: list[str] = []
    a = _get(tmp_path, "f1", calls)
    assert calls == ["f1"] and (tmp_path / "f1.npz").is_file()
    assert not list(tmp_path.glob("*.tmp")), "temporary files left behind"
    b = _get(tmp_path, "f1", calls, value=2.0)  # from the file, not rebuilt
    assert calls == ["f1"]
    np.testing.assert_array_equal(a.x, b.x)


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty", "wrong_fingerprint", "inconsistent"])
def test_damaged_or_stale_file_is_regenerated(tmp_path, damage):
    calls: list[str] = []
    _get(tmp_path, "f1", calls)
    path = tmp_path / "f1.npz"
    raw = path.read_bytes()
    if damage == "wrong_fingerprint":
        write_npz(path, {"x": np.zeros(4)}, "other")
    elif damage == "inconsistent":
        write_npz(path, {"x": np.zeros(5)}, "f1")
    else:
        path.write_bytes({"garbage": b"not a zip file", "truncated": raw[: len(raw) // 2], "empty": b""}[damage])
    again = _get(tmp_path, "f1", calls, value=3.0)
    assert calls == ["f1", "f1"]
    np.testing.assert_array_equal(again.x, 3.0)
    np.testing.assert_array_equal(read_npz(path, ["x"], "f1")["x"], 3.0)  # rewritten


def test_read_errors_are_one_line(tmp_path):
    with pytest.raises(DataError) as e:
        read_npz(tmp_path / "missing.npz", ["x"])
    assert "\n" not in str(e.value) and "missing.npz" in str(e.value)
    write_npz(tmp_path / "a.npz", {"x": np.zeros(2)}, "f")
    with pytest.raises(DataError, match="fingerprint"):
        read_npz(tmp_path / "a.npz", ["x"], "g")
    with pytest.raises(DataError, match="lacks"):
        read_npz(tmp_path / "a.npz", ["x", "y"])


def test_memory_cache_shares_one_copy_and_is_bounded(tmp_path):
    memory = MemoryCache(max_bytes=3 * 32)  # three Toys of 4 float64
    calls: list[str] = []
    a = _get(None, "a", calls, memory)
    assert _get(None, "a", calls, memory) is a and calls == ["a"]  # shared, not rebuilt
    for key in ("b", "c"):
        _get(None, key, calls, memory)
    assert len(memory) == 3 and memory.nbytes == 96
    _get(None, "a", calls, memory)  # a is now the most recently used
    _get(None, "d", calls, memory)  # evicts b, the least recently used
    assert memory.get("b") is None and memory.get("a") is a and len(memory) == 3
    memory.put("huge", Toy(np.zeros(100)), 800)  # larger than the bound: not kept, nothing evicted
    assert memory.get("huge") is None and len(memory) == 3
    off = MemoryCache(0)  # HANDS_DATA_MEMORY_MB=0: no sharing
    off.put("a", a, a.nbytes)
    assert off.get("a") is None and len(off) == 0


def test_processes_sharing_the_cache_build_a_dataset_once(tmp_path):
    """Two processes that need the same missing dataset at once (``reproduce --jobs``): one builds, one reads."""
    import subprocess
    import sys

    script = (
        "import sys, time, numpy as np\n"
        "from hands.data.cache import cached\n"
        "log = sys.argv[2]\n"
        "def build():\n"
        "    open(log, 'a').write('built\\n'); time.sleep(1.5); return np.arange(5.0)\n"
        "v = cached(sys.argv[1], 'fp0', build, lambda a: {'x': a}, lambda d, fp: d['x'], ('x',), memory=None)\n"
        "assert v.tolist() == [0, 1, 2, 3, 4]\n"
    )
    log = tmp_path / "log"
    procs = [subprocess.Popen([sys.executable, "-c", script, str(tmp_path / "cache"), str(log)]) for _ in range(2)]
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    assert log.read_text() == "built\n"
