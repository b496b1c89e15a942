"""Hostile model files: each is refused in one line naming the file, exit code 2, fast, without a large allocation.

Every file is built here in tmp: an ``.npz`` whose header declares a huge array, pickled scipy.sparse / chumpy /
numpy / bytearray entries that would allocate terabytes, a pickle whose shared lists expand exponentially, a zip
bomb, devices and FIFOs that never end.
"""

from __future__ import annotations

import io
import os
import pickle
import subprocess
import sys
import time
import types
import zipfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from hands.cli import main
from hands.errors import ModelFileError
from hands.models.mano_io import load_hand_model_data, read_model_arrays

sys.path.insert(0, str(Path(__file__).parent))
import synthetic_mano as sm  # noqa: E402

SRC = Path(__file__).resolve().parents[2] / "src"


@pytest.fixture(scope="module")
def model():
    return {k: v for k, v in sm.build_model().items() if not k.startswith("_")}


@contextmanager
def _fake_class(module: str, name: str):
    """A class that pickles as ``module.name`` (a chumpy or scipy.sparse class) while the context is open."""
    mod = types.ModuleType(module)
    cls = type(name, (), {})
    cls.__module__, cls.__qualname__ = module, name
    setattr(mod, name, cls)
    parts = module.split(".")
    names = [".".join(parts[: i + 1]) for i in range(len(parts))]
    saved = {n: sys.modules.get(n) for n in names}
    for n in names[:-1]:
        sys.modules.setdefault(n, types.ModuleType(n))  # a package for the fake module (chumpy)
    sys.modules[module] = mod
    try:
        yield cls
    finally:
        for n, m in saved.items():
            if m is None:
                sys.modules.pop(n, None)
            else:
                sys.modules[n] = m


def _obj(cls: type, **state) -> object:
    o = cls.__new__(cls)
    o.__dict__.update(state)
    return o


class _HugeObjectArray:
    """Pickles as numpy's own reconstruction of a (10^6, 10^6) object array (numpy would allocate 8 TB)."""

    def __reduce__(self):
        return (np._core.multiarray._reconstruct, (np.ndarray, (0,), b"b"),
                (1, (10**6, 10**6), np.dtype(object), False, []))  # fmt: skip


class _HugeByteArray:
    def __reduce__(self):
        return (bytearray, (10**13,))


def _pickle_with(model: dict, path: Path, **entries) -> Path:
    d = dict(model, **entries)
    path.write_bytes(pickle.dumps(d, protocol=2))
    return path


def _npy_bytes(a: np.ndarray | None = None, header: dict | None = None) -> bytes:
    buf = io.BytesIO()
    if header is not None:
        np.lib.format.write_array_header_1_0(buf, header)
    else:
        np.save(buf, a)
    return buf.getvalue()


def _npz(path: Path, members: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, blob in members.items():
            zf.writestr(name + ".npy", blob)
    return path


@pytest.fixture(scope="module")
def hostile(model, tmp_path_factory):
    return hostile_files(model, tmp_path_factory.mktemp("hostile"))


def hostile_files(model: dict, tmp: Path) -> dict[str, tuple[Path, str]]:
    """name -> (file, a word of the expected message)."""
    out = {}
    good = {k: _npy_bytes(v) for k, v in model.items()}
    huge = {"descr": "<f8", "fortran_order": False, "shape": (10**12, 3)}
    out["npz huge header"] = (_npz(tmp / "huge_header.npz", dict(good, v_template=_npy_bytes(header=huge))), "larger")
    with _fake_class("scipy.sparse._csc", "csc_matrix") as csc:
        sparse = _obj(csc, _shape=(10**6, 10**6), data=np.ones(1), indices=np.zeros(1, np.int32),
                      indptr=np.zeros(10**6 + 1, np.int32))  # fmt: skip
        out["sparse huge shape"] = (_pickle_with(model, tmp / "sparse.pkl", J_regressor=sparse), "larger")
    with _fake_class("chumpy.ch", "Ch") as ch, _fake_class("chumpy.ch_ops", "multiply") as mul:
        column, row = _obj(ch, x=np.ones((10**5, 1))), _obj(ch, x=np.ones((1, 10**5)))
        bomb = _obj(mul, a=column, b=row)  # broadcasts to (10^5, 10^5): 80 GB
        out["chumpy broadcast"] = (_pickle_with(model, tmp / "chumpy.pkl", v_template=bomb), "larger")
        out["chumpy huge array"] = (_pickle_with(model, tmp / "ch_arr.pkl", shapedirs=_obj(ch, x=_HugeObjectArray())),
                                    "larger")  # fmt: skip
    out["bytearray"] = (_pickle_with(model, tmp / "bytearray.pkl", bs_style=_HugeByteArray()), "refuses bytearray")
    return out


@pytest.mark.parametrize(
    "case", ["npz huge header", "sparse huge shape", "chumpy broadcast", "chumpy huge array", "bytearray"]
)
def test_hostile_file_is_one_line_exit_2_and_fast(hostile, capsys, case):
    path, needle = hostile[case]
    t0 = time.perf_counter()
    rc = main(["model", "info", "--hand-model", str(path)])
    elapsed = time.perf_counter() - t0
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert "\n" not in err and str(path) in err and needle in err, err
    assert elapsed < 1.0


def _run_cli(*args: str, timeout: float = 20) -> tuple[subprocess.CompletedProcess, float]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]))
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "hands", *args], capture_output=True, text=True, timeout=timeout,
                          env=env)  # fmt: skip
    return proc, time.perf_counter() - t0


def _assert_one_line(proc: subprocess.CompletedProcess, path: Path | str, needle: str) -> None:
    err = proc.stderr.strip()
    assert proc.returncode == 2, err
    assert "\n" not in err and str(path) in err and needle in err, err


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="needs /dev/zero")
def test_dev_zero_is_not_read(tmp_path):
    proc, elapsed = _run_cli("model", "info", "--hand-model", "/dev/zero")  # it used to read for ever
    _assert_one_line(proc, "/dev/zero", "not a regular file")
    assert elapsed < 5


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_fifo_is_not_opened(tmp_path):
    fifo = tmp_path / "MANO_RIGHT.pkl"
    os.mkfifo(fifo)  # opening it would block until a writer comes
    proc, elapsed = _run_cli("model", "info", "--hand-model", str(fifo))
    _assert_one_line(proc, fifo, "not a regular file")
    assert elapsed < 5


def test_shared_lists_do_not_expand_exponentially(model, tmp_path):
    nested: list = [0.5, 0.5, 0.5]
    for _ in range(40):  # 2^40 leaves once expanded, a few hundred bytes as a pickle (its memo shares them)
        nested = [nested, nested]
    path = _pickle_with(model, tmp_path / "shared.pkl", v_template=nested)
    assert len(pickle.dumps(nested, protocol=2)) < 10_000
    proc, elapsed = _run_cli("model", "info", "--hand-model", str(path))
    _assert_one_line(proc, path, "v_template")
    assert elapsed < 5


def _peak_rss_mb_reading(path: Path) -> tuple[str, float]:
    """Message and peak resident memory (MB, VmHWM: this process only, not its parent's) of reading ``path``."""
    code = (
        "import sys\n"
        "from hands.errors import ModelFileError\n"
        "from hands.models.mano_io import read_model_arrays\n"
        "try:\n"
        "    read_model_arrays(sys.argv[1]); msg = 'loaded'\n"
        "except ModelFileError as exc:\n"
        "    msg = str(exc)\n"
        "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM:')][0].split()[1]\n"
        "print(msg); print(int(hwm) / 1024)\n"
    )
    env = dict(os.environ, PYTHONPATH=str(SRC))
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=60, env=env)
    msg, rss = out.stdout.strip().splitlines()
    return msg, float(rss)


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="peak memory from /proc (Linux)")
def test_zip_bomb_is_refused_from_its_names_without_decompressing(model, tmp_path):
    path = tmp_path / "bomb.npz"
    zeros = bytes(2**24)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("v_template.npy", _npy_bytes(model["v_template"]))
        with zf.open("hands_coeffs.npy", "w", force_zip64=True) as fp:  # 256 MiB of zeros in ~260 kB
            np.lib.format.write_array_header_1_0(fp, {"descr": "<f8", "fortran_order": False, "shape": (2**25,)})
            for _ in range(16):
                fp.write(zeros)
    assert path.stat().st_size < 2**20
    msg, rss_mb = _peak_rss_mb_reading(path)
    assert str(path) in msg and "missing key(s) shapedirs" in msg
    assert rss_mb < 200  # the 256 MiB member was never decompressed


def test_npz_headers_are_checked_before_any_data(model, tmp_path):
    good = {k: _npy_bytes(v) for k, v in model.items()}
    n_v = model["v_template"].shape[0]
    cases = {
        # declares a consistent (V, 3, 135) posedirs but holds 64 MiB more (data that np.load never checks)
        "trailing.npz": (dict(good, posedirs=good["posedirs"] + bytes(2**26)), "its .npy header"),
        "object.npz": (
            dict(good, f=_npy_bytes(header={"descr": "|O", "fortran_order": False, "shape": (3, 3)})),
            "expected a numeric array",
        ),  # fmt: skip
        "mismatch.npz": (dict(good, weights=_npy_bytes(np.zeros((n_v + 1, 16)))), "weights: expected shape (V, 16)"),
        "toolarge.npz": (dict(good, hands_components=_npy_bytes(np.zeros((46, 45)))), "larger than any hand model"),
    }
    for name, (members, needle) in cases.items():
        path = _npz(tmp_path / name, members)
        with pytest.raises(ModelFileError) as exc_info:
            read_model_arrays(path)
        msg = str(exc_info.value)
        assert "\n" not in msg and str(path) in msg and needle in msg, msg


def test_highly_compressed_large_member_is_refused(tmp_path):
    # a consistent 21,000-vertex model whose 68 MB of posedirs deflate ~1000:1: refused before decompression
    n_v = 21_000
    arrays = {
        "v_template": np.zeros((n_v, 3)),
        "shapedirs": np.zeros((n_v, 3, 1)),
        "posedirs": np.zeros((n_v, 3, 135)),
        "J_regressor": np.zeros((16, n_v)),
        "weights": np.zeros((n_v, 16)),
        "kintree_table": np.zeros((2, 16), dtype=np.int64),
        "f": np.zeros((1, 3), dtype=np.int64),
    }
    path = tmp_path / "dense_zeros.npz"
    np.savez_compressed(path, **arrays)
    with pytest.raises(ModelFileError, match="zip bomb") as exc_info:
        read_model_arrays(path)
    assert str(path) in str(exc_info.value)


def test_a_file_over_the_size_limit_is_not_read(tmp_path):
    path = tmp_path / "MANO_RIGHT.pkl"
    with open(path, "wb") as fh:  # sparse: 1.5 GiB on paper, nothing on disk
        fh.write(b"\x80\x02")
        fh.truncate(3 * 2**29)
    with pytest.raises(ModelFileError, match="larger than any hand model file"):
        load_hand_model_data(path)
