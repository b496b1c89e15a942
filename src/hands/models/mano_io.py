"""Reading MANO-format hand model files (numpy only, no torch, no chumpy).

Accepted files:
    * ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` as published (python-2 pickles holding numpy arrays, a scipy
      sparse ``J_regressor`` and chumpy objects), read with a restricted unpickler: only numpy array/dtype
      reconstruction, scipy sparse matrices and chumpy objects (rebuilt from their pickled state as plain arrays,
      so chumpy need not be installed) are allowed; anything else (``os.system``, ``builtins.eval``, arbitrary
      classes) is refused.
    * plain-numpy pickles in the same layout, and ``.npz`` files with the same keys (the built-in asset).

Every problem with a file raises :class:`hands.errors.ModelFileError` with one line naming the file.

The left hand is the mirror of the right one (x -> -x); see :func:`mirror_arrays`. MANO_LEFT.pkl ships with a
known bug (smplx issue #48): its ``shapedirs`` are the right hand's, so their x component has the wrong sign;
:func:`detect_left_shapedirs_bug` finds it and the loader fixes it, warns once and sets
``HandModelData.shapedirs_fixed``.
"""

from __future__ import annotations

import _compat_pickle
import hashlib
import io
import logging
import math
import pickle
import stat
import warnings
import zipfile
import zlib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from hands.errors import HandsError, ModelFileError
from hands.models.keypoints import MANO_FINGERTIP_IDS, derive_fingertip_ids

__all__ = [
    "BUILTIN_ASSET",
    "CORE_KEYS",
    "ENTRY_SHAPES",
    "EXTRA_KEYS",
    "HandModelData",
    "MAX_FILE_BYTES",
    "MAX_SIZES",
    "detect_left_shapedirs_bug",
    "hand_model_id",
    "load_hand_model_data",
    "mirror_arrays",
    "read_model_arrays",
]

logger = logging.getLogger(__name__)

BUILTIN_ASSET = Path(__file__).resolve().parent / "assets" / "builtin_right.npz"
N_JOINTS = 16  # MANO's kinematic tree; the keypoint layer relies on its joint order
CORE_KEYS = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")
PCA_KEYS = ("hands_components", "hands_mean")
EXTRA_KEYS = (
    "fingertip_ids",
    "uv_coords",
    "uv_faces",
    "sphere_centers",
    "sphere_radii",
    "sphere_joints",
    "dense_embedding",
    "dense_colors",
    "vertex_part",
    "generator_version",
)
_HASHED_KEYS = CORE_KEYS + PCA_KEYS
_MIRROR = np.array([-1.0, 1.0, 1.0])  # M = diag(-1, 1, 1)


@dataclass(eq=False)
class HandModelData:
    """All arrays of a MANO-format hand model, as read (and mirrored/fixed) from its file.

    Arrays are read-only numpy arrays (float64 / int64). Optional entries are ``None`` when the file lacks them.

    Attributes:
        v_template: ``(V, 3)`` rest template, metres.
        shapedirs: ``(V, 3, K)`` shape blend shapes (eq. 3.9).
        posedirs: ``(V, 3, 135)`` pose blend shapes over ``(R_j - I)`` features (eq. 3.10).
        J_regressor: ``(16, V)`` dense joint regressor.
        weights: ``(V, 16)`` skinning weights.
        kintree_table: ``(2, 16)`` int64; row 0 parents (root -1), row 1 joint ids.
        f: ``(F, 3)`` int64 faces, counter-clockwise seen from outside.
        hands_components: ``(N, 45)`` PCA directions of the articulation (rows), or None.
        hands_mean: ``(45,)`` mean articulation, or None.
        fingertip_ids: ``(5,)`` thumb..pinky tip vertices (from the file, MANO's standard ids, or derived).
        uv_coords, uv_faces, sphere_centers, sphere_radii, sphere_joints, dense_embedding, dense_colors,
            vertex_part, generator_version: built-in extras (see the model contract), or None.
        source: where it came from (``"builtin"`` or the file path).
        side: ``"right"`` or ``"left"``.
        shapedirs_fixed: whether MANO_LEFT's shapedirs x-sign bug was detected and fixed.
        mirrored: whether the arrays were mirrored from the other hand's file.
        fingertips_from: ``"file"``, ``"mano-standard"`` or ``"derived"``.
    """

    v_template: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray
    J_regressor: np.ndarray
    weights: np.ndarray
    kintree_table: np.ndarray
    f: np.ndarray
    hands_components: np.ndarray | None = None
    hands_mean: np.ndarray | None = None
    fingertip_ids: np.ndarray | None = None
    uv_coords: np.ndarray | None = None
    uv_faces: np.ndarray | None = None
    sphere_centers: np.ndarray | None = None
    sphere_radii: np.ndarray | None = None
    sphere_joints: np.ndarray | None = None
    dense_embedding: np.ndarray | None = None
    dense_colors: np.ndarray | None = None
    vertex_part: np.ndarray | None = None
    generator_version: str | None = None
    source: str = ""
    side: str = "right"
    shapedirs_fixed: bool = False
    mirrored: bool = False
    fingertips_from: str = "file"
    _id: str = field(default="", repr=False)

    @property
    def id(self) -> str:
        """Short sha256 (16 hex digits) of the core arrays (dtype, shape and bytes)."""
        if not self._id:
            self._id = _arrays_id({k: getattr(self, k) for k in _HASHED_KEYS})
        return self._id

    @property
    def n_vertices(self) -> int:
        """Number of vertices ``V``."""
        return int(self.v_template.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of faces ``F``."""
        return int(self.f.shape[0])

    @property
    def n_joints(self) -> int:
        """Number of joints (16)."""
        return int(self.J_regressor.shape[0])

    @property
    def n_betas(self) -> int:
        """Number of shape directions ``K``."""
        return int(self.shapedirs.shape[2])

    @property
    def parents(self) -> np.ndarray:
        """``(16,)`` int64 parent of each joint, root ``-1``."""
        return self.kintree_table[0]

    def arrays(self) -> dict[str, np.ndarray]:
        """All present arrays by contract key (``None`` entries left out)."""
        out = {}
        for fl in fields(self):
            v = getattr(self, fl.name)
            if isinstance(v, np.ndarray):
                out[fl.name] = v
        return out


def _arrays_id(arrays: dict[str, np.ndarray | None]) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = arrays[k]
        if a is None:
            continue
        a = np.ascontiguousarray(a)
        h.update(f"{k}:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


# --------------------------------------------------------------------------------------------------------------
# Size limits: every entry's shape is checked against these before its data is read or rebuilt

#: Largest sizes the loader accepts: vertices ``V``, shape directions ``K``, faces ``F``, pose components ``N``,
#: UV vertices ``T`` and spheres ``S`` (MANO: 778, 10, 1538, 45; a file beyond them is refused, not loaded).
MAX_SIZES = {"V": 100_000, "K": 1_000, "F": 400_000, "N": 45, "T": 400_000, "S": 10_000}
#: Expected shape of every entry the loader reads: letters are the sizes of :data:`MAX_SIZES` (the same letter
#: is the same size throughout a file), ``()`` is a 0-d string.
ENTRY_SHAPES: dict[str, tuple[int | str, ...]] = {
    "v_template": ("V", 3),
    "shapedirs": ("V", 3, "K"),
    "posedirs": ("V", 3, 9 * (N_JOINTS - 1)),
    "J_regressor": (N_JOINTS, "V"),
    "weights": ("V", N_JOINTS),
    "kintree_table": (2, N_JOINTS),
    "f": ("F", 3),
    "hands_components": ("N", 3 * (N_JOINTS - 1)),
    "hands_mean": (3 * (N_JOINTS - 1),),
    "fingertip_ids": (5,),
    "uv_coords": ("T", 2),
    "uv_faces": ("F", 3),
    "sphere_centers": ("S", 3),
    "sphere_radii": ("S",),
    "sphere_joints": ("S",),
    "dense_embedding": ("V", 3),
    "dense_colors": ("V", 3),
    "vertex_part": ("V",),
    "generator_version": (),
    "side": (),
}
MAX_FILE_BYTES = 2**30  # 1 GiB: a 100k-vertex model in float64 is ~0.4 GB
_MAX_STRING = 256  # characters of a 0-d string entry
_BOMB_BYTES, _BOMB_RATIO = 64 * 2**20, 200  # an .npz member above 64 MiB may not compress more than 200:1


def _cap(key: str) -> int:
    """Most elements entry ``key`` can have (any entry of a pickle: the largest, ``posedirs``)."""
    spec = ENTRY_SHAPES.get(key, ENTRY_SHAPES["posedirs"])
    return math.prod(MAX_SIZES[s] if isinstance(s, str) else s for s in spec)


_MAX_ELEMENTS = max(_cap(k) for k in ENTRY_SHAPES)


def _shape_text(shape: tuple) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _check_shape(path: Path, key: str, shape: tuple[int, ...], sizes: dict[str, int] | None = None) -> None:
    """Check a declared shape against :data:`ENTRY_SHAPES` and :data:`MAX_SIZES` (nothing is allocated).

    Args:
        path: the file (for the message).
        key: entry name.
        shape: its declared shape.
        sizes: sizes bound so far (``{"V": 778, ...}``), updated with this entry's; None: limits only.

    Raises:
        ModelFileError: wrong number of dimensions, a size over its limit, or one that contradicts ``sizes``.
    """
    spec = ENTRY_SHAPES[key]
    if len(shape) != len(spec):
        raise ModelFileError(f"{path}: {key}: expected a {len(spec)}-d array, got shape {tuple(shape)}")
    for s, n in zip(spec, shape, strict=True):
        if isinstance(s, str) and n > MAX_SIZES[s]:
            raise ModelFileError(
                f"{path}: {key}: shape {tuple(shape)} is larger than any hand model ({s} <= {MAX_SIZES[s]})"
            )
    if sizes is None:
        return
    want = tuple(sizes.get(s, s) if isinstance(s, str) else s for s in spec)
    if any(not isinstance(w, str) and w != n for w, n in zip(want, shape, strict=True)):
        raise ModelFileError(f"{path}: {key}: expected shape {_shape_text(spec)} = {_shape_text(want)}, got {shape}")
    sizes.update({s: n for s, n in zip(spec, shape, strict=True) if isinstance(s, str)})


# --------------------------------------------------------------------------------------------------------------
# Restricted unpickling


class _Refused(Exception):
    """A pickle asks for something too large to build; the message says what."""


class _Stub:
    """Stand-in for a chumpy or scipy.sparse object: keeps the pickled arguments and state, runs no code."""

    _module = ""
    _name = ""

    def __new__(cls, *args: Any, **kwargs: Any) -> _Stub:
        obj = object.__new__(cls)
        obj.args = args
        obj.state = None
        return obj

    def __setstate__(self, state: Any) -> None:
        self.state = state


_STUB_CLASSES: dict[tuple[str, str], type] = {}


def _stub_class(module: str, name: str) -> type:
    key = (module, name)
    if key not in _STUB_CLASSES:
        _STUB_CLASSES[key] = type(name, (_Stub,), {"_module": module, "_name": name})
    return _STUB_CLASSES[key]


def _safe_reconstructor(cls: Any, base: Any, state: Any) -> Any:
    """``copyreg._reconstructor`` restricted to stub classes (python-2 pickles of new-style objects)."""
    if isinstance(cls, type) and issubclass(cls, _Stub) and base is object and state is None:
        return cls.__new__(cls)
    raise pickle.UnpicklingError(f"refuses copyreg._reconstructor for {cls!r}")


def _safe_bytearray(source: Any = b"", *args: Any) -> bytearray:
    """``bytearray`` from bytes or text only: ``bytearray(10**12)`` would allocate a terabyte."""
    if not isinstance(source, bytes | bytearray | str):
        raise pickle.UnpicklingError(f"refuses bytearray({type(source).__name__})")
    return bytearray(source, *args)


def _check_array_state(state: Any) -> None:
    """Refuse an ``ndarray.__setstate__`` state whose shape is larger than any hand model entry."""
    if not isinstance(state, tuple) or len(state) not in (4, 5):
        raise pickle.UnpicklingError("malformed numpy array state")
    shape, dtype, data = state[-4], state[-3], state[-1]
    if not isinstance(shape, tuple) or not all(isinstance(s, int) and s >= 0 for s in shape):
        raise pickle.UnpicklingError(f"malformed numpy array shape {shape!r}")
    n = math.prod(shape)
    if n > _MAX_ELEMENTS:
        raise _Refused(f"pickled array of shape {shape} is larger than any hand model entry")
    if isinstance(dtype, np.dtype) and dtype.hasobject and (not isinstance(data, list) or len(data) != n):
        raise pickle.UnpicklingError(f"object array of shape {shape} with {type(data).__name__} data")


_SPARSE_NAMES = {"csc_matrix", "csr_matrix", "coo_matrix", "csc_array", "csr_array", "coo_array"}
_SAFE_BUILTINS = {"set", "frozenset", "object", "slice", "complex", "list", "tuple", "dict"}


class _RestrictedUnpickler(pickle._Unpickler):
    """Unpickler whose ``find_class`` only hands out numpy reconstruction helpers and inert stubs.

    It is the pure-python unpickler so that every numpy array's state (its shape) is checked before
    numpy allocates it (``BUILD``).
    """

    dispatch = dict(pickle._Unpickler.dispatch)

    def load_build(self) -> None:
        if len(self.stack) >= 2 and isinstance(self.stack[-2], np.ndarray):
            _check_array_state(self.stack[-1])
        pickle._Unpickler.load_build(self)

    dispatch[pickle.BUILD[0]] = load_build

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _compat_pickle.NAME_MAPPING:  # python-2 names (what fix_imports would do)
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        elif module in _compat_pickle.IMPORT_MAPPING:
            module = _compat_pickle.IMPORT_MAPPING[module]
        if module in ("numpy.core.multiarray", "numpy._core.multiarray") and name in ("_reconstruct", "scalar"):
            return getattr(np._core.multiarray, name) if hasattr(np, "_core") else getattr(np.core.multiarray, name)
        if module in ("numpy.core.numeric", "numpy._core.numeric") and name == "_frombuffer":
            from numpy._core.numeric import _frombuffer

            return _frombuffer
        if module == "numpy" and name in ("ndarray", "dtype"):
            return getattr(np, name)
        if module == "_codecs" and name == "encode":  # python-3 protocol-2 pickles encode bytes this way
            import _codecs

            return _codecs.encode
        if module == "copyreg" and name == "_reconstructor":
            return _safe_reconstructor
        if module == "builtins" and name == "bytearray":
            return _safe_bytearray
        if module == "builtins" and name in _SAFE_BUILTINS:
            return getattr(__import__("builtins"), name)
        if (module == "chumpy" or module.startswith("chumpy.")) and name.isidentifier():
            return _stub_class(module, name)
        if module.startswith("scipy.sparse") and name in _SPARSE_NAMES:
            return _stub_class(module, name)
        raise pickle.UnpicklingError(f"refuses to load {module}.{name}")


_CH_BINARY = {"add": np.add, "subtract": np.subtract, "multiply": np.multiply, "divide": np.divide}
_MAX_DEPTH = 64


class _Rebuilder:
    """Turns one entry's stubs into plain numpy arrays, checking every result's size before allocating it.

    A pickle can share one object many times (its memo), so a small file can describe a huge expression: the
    number of visited nodes and every intermediate array are bounded by the entry's :func:`_cap`.
    """

    def __init__(self, path: Path, key: str) -> None:
        self.path, self.key = path, key
        self.cap = _cap(key)
        self.budget = 2 * self.cap + 10_000  # nodes (list items, stubs) that rebuilding may visit

    def _room(self, shape: tuple[int, ...]) -> None:
        if math.prod(shape) > self.cap:
            raise ModelFileError(
                f"{self.path}: {self.key}: rebuilding it would make an array of shape {tuple(shape)}, "
                "larger than any hand model"
            )

    def _visit(self, n: int, depth: int) -> None:
        self.budget -= n
        if self.budget < 0 or depth > _MAX_DEPTH:
            raise ModelFileError(f"{self.path}: {self.key}: entry is nested too deeply or shares too many parts")

    def plain(self, obj: Any, depth: int = 0) -> Any:
        """Replace stubs by plain numpy arrays (recursively through lists/tuples)."""
        if isinstance(obj, _Stub):
            self._visit(1, depth)
            if obj._module.startswith("scipy.sparse"):
                return self.sparse(obj)
            return self.chumpy(obj, depth)
        if isinstance(obj, list | tuple):
            self._visit(len(obj) + 1, depth)
            return type(obj)(self.plain(o, depth + 1) for o in obj)
        if isinstance(obj, np.ndarray):
            self._room(obj.shape)
        return obj

    def sparse(self, stub: _Stub) -> np.ndarray:
        st = stub.state if isinstance(stub.state, dict) else {}
        shape = st.get("_shape", st.get("shape"))
        if shape is None or "data" not in st:
            raise ValueError(f"scipy.sparse {stub._name} without shape/data")
        shape = tuple(int(s) for s in shape)
        if len(shape) != 2 or min(shape) < 0:
            raise ValueError(f"scipy.sparse {stub._name} with shape {shape}")
        self._room(shape)
        data = np.asarray(st["data"], dtype=np.float64).ravel()
        if stub._name.startswith("coo"):
            rows, cols = st["coords"] if "coords" in st else (st["row"], st["col"])
            rows, cols = np.asarray(rows, dtype=np.int64).ravel(), np.asarray(cols, dtype=np.int64).ravel()
            if not len(rows) == len(cols) == len(data):
                raise ValueError(f"scipy.sparse {stub._name}: {len(data)} values for {len(rows)} coordinates")
        else:
            indptr = np.asarray(st["indptr"], dtype=np.int64).ravel()
            minor = np.asarray(st["indices"], dtype=np.int64).ravel()
            n_major = shape[1] if stub._name.startswith("csc") else shape[0]
            if len(indptr) != n_major + 1 or indptr[0] != 0 or np.any(np.diff(indptr) < 0):
                raise ValueError(f"scipy.sparse {stub._name}: indptr does not fit shape {shape}")
            if not indptr[-1] == len(minor) == len(data):
                raise ValueError(f"scipy.sparse {stub._name}: indptr ends at {indptr[-1]}, {len(data)} values")
            major = np.repeat(np.arange(n_major), np.diff(indptr))
            rows, cols = (major, minor) if stub._name.startswith("csr") else (minor, major)
        out = np.zeros(shape, dtype=np.float64)
        np.add.at(out, (rows, cols), data)
        return out

    def chumpy(self, stub: _Stub, depth: int) -> np.ndarray:
        """Plain array value of a pickled chumpy node (its state holds inputs, never the cached result)."""
        st = stub.state if isinstance(stub.state, dict) else {}
        name = stub._name

        def val(key: str) -> np.ndarray:
            return np.asarray(self.plain(st[key], depth + 1))

        if "x" in st and "a" not in st:  # chumpy.ch.Ch and other leaves
            return val("x")
        if name == "Reshape":
            return val("a").reshape(st["newshape"])
        if name == "transpose":
            return np.transpose(val("a"), st.get("axes"))
        if name == "Select":
            idxs = np.asarray(st["idxs"])
            self._room(idxs.shape)
            r = val("a").ravel()[idxs]
            return r.reshape(st["preferred_shape"]) if "preferred_shape" in st else r
        if name == "Concatenate":
            parts = [val(t) for t in st["dterms"]]
            self._room((sum(p.size for p in parts),))
            return np.concatenate(parts, axis=st["axis"])
        if name in _CH_BINARY:
            a, b = val("a"), val("b")
            self._room(np.broadcast_shapes(a.shape, b.shape))
            return _CH_BINARY[name](a, b)
        if name == "negative":
            return -val("a")
        raise ValueError(f"chumpy object {stub._module}.{name} cannot be rebuilt without chumpy")


def _one_line(exc: BaseException) -> str:
    msg = " ".join(str(exc).split()) or type(exc).__name__
    return msg[:200]


def _missing_keys(path: Path, names: Any) -> None:
    missing = [k for k in CORE_KEYS if k not in names]
    if missing:
        raise ModelFileError(f"{path}: missing key(s) {', '.join(missing)} (not a MANO-format hand model?)")


def _read_pickle(path: Path) -> dict[str, Any]:
    try:
        blob = path.read_bytes()
        obj = _RestrictedUnpickler(io.BytesIO(blob), encoding="latin1").load()
    except OSError as exc:
        raise ModelFileError(f"{path}: cannot read hand model file ({_one_line(exc)})") from None
    except _Refused as exc:
        raise ModelFileError(f"{path}: {exc}") from None
    except pickle.UnpicklingError as exc:
        if str(exc).startswith("refuses"):
            raise ModelFileError(f"{path}: {exc} (only numpy, scipy.sparse and chumpy arrays are allowed)") from None
        raise ModelFileError(f"{path}: corrupt or truncated pickle ({_one_line(exc)})") from None
    except Exception as exc:  # noqa: BLE001 - any failure of a corrupt stream (EOFError, struct.error, ...)
        raise ModelFileError(f"{path}: corrupt or truncated pickle ({_one_line(exc)})") from None
    if not isinstance(obj, dict):
        raise ModelFileError(f"{path}: expected a pickled dict of model arrays, got {type(obj).__name__}")
    return obj


def _npy_header(path: Path, zf: zipfile.ZipFile, key: str, info: zipfile.ZipInfo, sizes: dict[str, int]) -> None:
    """Check one ``.npz`` member from its zip entry and ``.npy`` header alone (no data is decompressed)."""
    if info.file_size > _BOMB_BYTES and info.file_size > _BOMB_RATIO * max(info.compress_size, 1):
        ratio = info.file_size // max(info.compress_size, 1)
        raise ModelFileError(f"{path}: {key}: {info.file_size} bytes compressed {ratio}:1 (a zip bomb?), refused")
    with zf.open(info) as fp:
        version = np.lib.format.read_magic(fp)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fp)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(fp)
        else:
            raise ModelFileError(f"{path}: {key}: unsupported .npy format version {version}")
        header_bytes = fp.tell()
    if key in ("side", "generator_version"):
        if dtype.kind not in "US" or dtype.itemsize > 4 * _MAX_STRING:
            raise ModelFileError(f"{path}: {key}: expected a short string, got dtype {dtype}")
    elif dtype.kind not in "biuf":
        raise ModelFileError(f"{path}: {key}: expected a numeric array, got dtype {dtype}")
    _check_shape(path, key, shape, sizes)
    declared = header_bytes + math.prod(shape) * dtype.itemsize
    if info.file_size != declared:
        raise ModelFileError(f"{path}: {key}: member holds {info.file_size} bytes, its .npy header {declared}")


def _read_npz(path: Path) -> dict[str, Any]:
    """Entries of an ``.npz`` that the loader knows, each checked from its header before its data is read."""
    try:
        with zipfile.ZipFile(path) as zf:
            members: dict[str, zipfile.ZipInfo] = {}
            for info in zf.infolist():
                if info.filename.endswith(".npy"):
                    members.setdefault(info.filename[:-4], info)
            _missing_keys(path, members)
            known = [k for k in ENTRY_SHAPES if k in members]
            sizes: dict[str, int] = {}
            for key in known:
                _npy_header(path, zf, key, members[key], sizes)
            out = {}
            for key in known:
                with zf.open(members[key]) as fp:
                    out[key] = np.lib.format.read_array(fp, allow_pickle=False)
            return out
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError, NotImplementedError, zlib.error) as exc:
        raise ModelFileError(f"{path}: corrupt or truncated .npz file ({_one_line(exc)})") from None


def read_raw(path: str | Path) -> dict[str, Any]:
    """Read a model file into a dict of raw (unvalidated) entries.

    Only a regular file is read (a device such as ``/dev/zero`` or a FIFO would never end), at most
    :data:`MAX_FILE_BYTES`. An ``.npz`` member is checked from its header (name, dtype, shape within
    :data:`MAX_SIZES`, consistent with the others, declared and compressed sizes) before its data is read;
    members with other names are never decompressed.

    Args:
        path: ``.pkl``/``.pickle`` (restricted unpickling) or ``.npz``; other names are sniffed by content.

    Returns:
        The file's entries; chumpy/sparse entries are left as stubs until :func:`read_model_arrays`.

    Raises:
        ModelFileError: missing, unreadable, unsafe, oversized or corrupt file.
    """
    path = Path(path)
    try:
        st = path.stat()
        if stat.S_ISREG(st.st_mode):
            with open(path, "rb") as fh:
                head = fh.read(4)
    except FileNotFoundError:
        raise ModelFileError(f"{path}: hand model file not found") from None
    except OSError as exc:
        raise ModelFileError(f"{path}: cannot read hand model file ({_one_line(exc)})") from None
    if not stat.S_ISREG(st.st_mode):
        raise ModelFileError(f"{path}: not a regular file (expected a MANO .pkl or .npz hand model)")
    if st.st_size == 0:
        raise ModelFileError(f"{path}: empty file, expected a MANO .pkl or .npz hand model")
    if st.st_size > MAX_FILE_BYTES:
        raise ModelFileError(f"{path}: {st.st_size / 2**30:.1f} GiB is larger than any hand model file (1 GiB)")
    is_zip = head == b"PK\x03\x04"
    looks_pickle = head[:1] in (b"\x80", b"(", b"}", b"]", b"c")
    suffix = path.suffix.lower()
    if suffix == ".npz" or (suffix not in (".pkl", ".pickle") and is_zip):
        if not is_zip:
            raise ModelFileError(f"{path}: not an .npz (zip) file")
        return _read_npz(path)
    if not looks_pickle:
        raise ModelFileError(f"{path}: not a pickle or .npz file (expected a MANO .pkl or .npz hand model)")
    return _read_pickle(path)


# --------------------------------------------------------------------------------------------------------------
# Validation


def _entry(raw: dict[str, Any], key: str, path: Path) -> Any:
    try:
        value = _Rebuilder(path, key).plain(raw[key])
    except (ValueError, KeyError, TypeError, IndexError, OverflowError) as exc:
        raise ModelFileError(f"{path}: {key}: cannot rebuild array ({_one_line(exc)})") from None
    if isinstance(value, np.ndarray) and key in ENTRY_SHAPES:
        _check_shape(path, key, value.shape)
    return value


def _float_array(raw: dict[str, Any], key: str, path: Path, ndim: int) -> np.ndarray:
    try:
        a = np.asarray(_entry(raw, key, path), dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"{path}: {key}: not a numeric array ({_one_line(exc)})") from None
    if a.ndim != ndim:
        raise ModelFileError(f"{path}: {key}: expected a {ndim}-d array, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ModelFileError(f"{path}: {key}: contains NaN or infinite values")
    return a


def _int_array(raw: dict[str, Any], key: str, path: Path, ndim: int) -> np.ndarray:
    a = np.asarray(_entry(raw, key, path))
    if a.ndim != ndim or not (np.issubdtype(a.dtype, np.integer) or a.size == 0):
        if a.ndim == ndim and np.issubdtype(a.dtype, np.floating) and np.all(a == np.round(a)):
            a = a.astype(np.int64)
        else:
            raise ModelFileError(f"{path}: {key}: expected a {ndim}-d integer array, got {a.dtype} shape {a.shape}")
    return a.astype(np.int64)


def _expect_shape(a: np.ndarray, shape: tuple, key: str, path: Path, what: str) -> None:
    if len(a.shape) != len(shape) or any(s is not None and s != t for s, t in zip(shape, a.shape, strict=True)):
        raise ModelFileError(f"{path}: {key}: expected shape {what}, got {a.shape}")


def _parents(kintree: np.ndarray, path: Path) -> np.ndarray:
    if kintree.shape != (2, N_JOINTS):
        raise ModelFileError(f"{path}: kintree_table: expected shape (2, {N_JOINTS}), got {kintree.shape}")
    parents = kintree[0].astype(np.int64).copy()
    parents[0] = -1  # MANO stores the root's parent as uint32 4294967295
    for j in range(1, N_JOINTS):
        if not 0 <= parents[j] < j:
            raise ModelFileError(
                f"{path}: kintree_table: joint {j} has parent {parents[j]}, expected a joint in 0..{j - 1}"
            )
    return np.stack([parents, np.arange(N_JOINTS, dtype=np.int64)])


def read_model_arrays(path: str | Path) -> dict[str, Any]:
    """Read and validate a MANO-format file; return its arrays as float64/int64 numpy arrays.

    Args:
        path: model file (see :func:`read_raw`).

    Returns:
        Dict with :data:`CORE_KEYS`, and the PCA and extra keys that the file has (missing ones absent),
        plus ``"side"`` (str) when an ``.npz`` names it.

    Raises:
        ModelFileError: one line naming the file and the first problem found.
    """
    path = Path(path)
    raw = read_raw(path)
    _missing_keys(path, raw)
    out: dict[str, Any] = {}
    v = _float_array(raw, "v_template", path, 2)
    _expect_shape(v, (None, 3), "v_template", path, "(V, 3)")
    n_v = v.shape[0]
    if n_v < 4:
        raise ModelFileError(f"{path}: v_template: only {n_v} vertices")
    out["v_template"] = v
    sd = _float_array(raw, "shapedirs", path, 3)
    _expect_shape(sd, (n_v, 3, None), "shapedirs", path, f"(V, 3, K) = ({n_v}, 3, K)")
    out["shapedirs"] = sd
    pd = _float_array(raw, "posedirs", path, 3)
    n_feat = 9 * (N_JOINTS - 1)
    _expect_shape(pd, (n_v, 3, n_feat), "posedirs", path, f"(V, 3, {n_feat}) = ({n_v}, 3, {n_feat})")
    out["posedirs"] = pd
    jr = _float_array(raw, "J_regressor", path, 2)
    _expect_shape(jr, (N_JOINTS, n_v), "J_regressor", path, f"({N_JOINTS}, V) = ({N_JOINTS}, {n_v})")
    out["J_regressor"] = jr
    w = _float_array(raw, "weights", path, 2)
    _expect_shape(w, (n_v, N_JOINTS), "weights", path, f"(V, {N_JOINTS}) = ({n_v}, {N_JOINTS})")
    if np.any(np.abs(w.sum(1) - 1.0) > 1e-3) or np.any(w < -1e-6):
        raise ModelFileError(f"{path}: weights: rows must be non-negative and sum to 1")
    out["weights"] = w
    out["kintree_table"] = _parents(_int_array(raw, "kintree_table", path, 2), path)
    f = _int_array(raw, "f", path, 2)
    _expect_shape(f, (None, 3), "f", path, "(F, 3)")
    if f.size and (f.min() < 0 or f.max() >= n_v):
        raise ModelFileError(f"{path}: f: vertex index out of range [0, {n_v}) (min {f.min()}, max {f.max()})")
    out["f"] = f
    if ("hands_components" in raw) != ("hands_mean" in raw):
        raise ModelFileError(f"{path}: hands_components and hands_mean must come together")
    if "hands_components" in raw:
        hc = _float_array(raw, "hands_components", path, 2)
        n_pose = 3 * (N_JOINTS - 1)
        if hc.shape[1] != n_pose or not 1 <= hc.shape[0] <= n_pose:
            raise ModelFileError(f"{path}: hands_components: expected shape (N<={n_pose}, {n_pose}), got {hc.shape}")
        hm = _float_array(raw, "hands_mean", path, 1)
        _expect_shape(hm, (n_pose,), "hands_mean", path, f"({n_pose},)")
        out["hands_components"], out["hands_mean"] = hc, hm
    out.update(_read_extras(raw, path, n_v, f.shape[0]))
    if "side" in raw:
        out["side"] = str(np.asarray(raw["side"]))
    return out


def _read_extras(raw: dict[str, Any], path: Path, n_v: int, n_f: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if "fingertip_ids" in raw:
        ft = _int_array(raw, "fingertip_ids", path, 1)
        _expect_shape(ft, (5,), "fingertip_ids", path, "(5,)")
        if ft.min() < 0 or ft.max() >= n_v:
            raise ModelFileError(f"{path}: fingertip_ids: vertex index out of range [0, {n_v})")
        out["fingertip_ids"] = ft
    if "uv_coords" in raw or "uv_faces" in raw:
        if "uv_coords" not in raw or "uv_faces" not in raw:
            raise ModelFileError(f"{path}: uv_coords and uv_faces must come together")
        uv = _float_array(raw, "uv_coords", path, 2)
        _expect_shape(uv, (None, 2), "uv_coords", path, "(T, 2)")
        uf = _int_array(raw, "uv_faces", path, 2)
        _expect_shape(uf, (n_f, 3), "uv_faces", path, f"(F, 3) = ({n_f}, 3)")
        if uf.size and (uf.min() < 0 or uf.max() >= uv.shape[0]):
            raise ModelFileError(f"{path}: uv_faces: index out of range [0, {uv.shape[0]})")
        out["uv_coords"], out["uv_faces"] = uv, uf
    sphere_keys = ("sphere_centers", "sphere_radii", "sphere_joints")
    present = [k for k in sphere_keys if k in raw]
    if present:
        if len(present) != 3:
            raise ModelFileError(f"{path}: sphere_centers, sphere_radii and sphere_joints must come together")
        sc = _float_array(raw, "sphere_centers", path, 2)
        _expect_shape(sc, (None, 3), "sphere_centers", path, "(S, 3)")
        n_s = sc.shape[0]
        sr = _float_array(raw, "sphere_radii", path, 1)
        _expect_shape(sr, (n_s,), "sphere_radii", path, f"(S,) = ({n_s},)")
        sj = _int_array(raw, "sphere_joints", path, 1)
        _expect_shape(sj, (n_s,), "sphere_joints", path, f"(S,) = ({n_s},)")
        if sj.size and (sj.min() < 0 or sj.max() >= N_JOINTS):
            raise ModelFileError(f"{path}: sphere_joints: joint index out of range [0, {N_JOINTS})")
        out.update(sphere_centers=sc, sphere_radii=sr, sphere_joints=sj)
    for key in ("dense_embedding", "dense_colors"):
        if key in raw:
            a = _float_array(raw, key, path, 2)
            _expect_shape(a, (n_v, 3), key, path, f"(V, 3) = ({n_v}, 3)")
            out[key] = a
    if "vertex_part" in raw:
        vp = _int_array(raw, "vertex_part", path, 1)
        _expect_shape(vp, (n_v,), "vertex_part", path, f"(V,) = ({n_v},)")
        out["vertex_part"] = vp
    if "generator_version" in raw:
        out["generator_version"] = str(np.asarray(raw["generator_version"]))
    return out


# --------------------------------------------------------------------------------------------------------------
# Mirroring and MANO_LEFT's shapedirs bug


def mirror_arrays(arrays: dict[str, Any]) -> dict[str, Any]:
    """Mirror a hand model through the plane x = 0 (right <-> left); an involution.

    With ``M = diag(-1, 1, 1)``: positions ``x -> M x`` (template, shape directions, sphere centres), face
    winding flipped (``f``, ``uv_faces``), rotations conjugated ``R -> M R M`` so that pose-corrective features
    ``(R - I)_{ik}`` pick up ``m_i m_k`` and the displacement they cause another ``m_c``:
    ``posedirs[v, c, 9 j + 3 i + k] *= m_c m_i m_k``; axis-angle vectors map ``r -> det(M) M r = (r_x, -r_y, -r_z)``
    (``hands_mean`` and the columns of ``hands_components``). Regressor, weights, tree, ids are unchanged.

    Args:
        arrays: dict as returned by :func:`read_model_arrays`.

    Returns:
        A new dict with the mirrored arrays.
    """
    out = dict(arrays)
    m = _MIRROR
    out["v_template"] = arrays["v_template"] * m
    out["shapedirs"] = arrays["shapedirs"] * m[None, :, None]
    n_feat = arrays["posedirs"].shape[2]
    feat_sign = np.tile(np.outer(m, m).ravel(), n_feat // 9)  # m_i m_k for each (R - I)_{ik}
    out["posedirs"] = arrays["posedirs"] * m[None, :, None] * feat_sign[None, None, :]
    out["f"] = arrays["f"][:, [0, 2, 1]]
    if arrays.get("uv_faces") is not None:
        out["uv_faces"] = arrays["uv_faces"][:, [0, 2, 1]]
    aa_sign = np.tile(-m, arrays["hands_mean"].shape[0] // 3) if arrays.get("hands_mean") is not None else None
    if aa_sign is not None:
        out["hands_mean"] = arrays["hands_mean"] * aa_sign
        out["hands_components"] = arrays["hands_components"] * aa_sign[None, :]
    if arrays.get("sphere_centers") is not None:
        out["sphere_centers"] = arrays["sphere_centers"] * m
    return out


def _axis_corr(d: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Per-axis correlation of displacements ``d (V, 3)`` with centred positions ``p (V, 3)`` -> ``(3,)``."""
    d = d - d.mean(0)
    num = (d * p).sum(0)
    den = np.sqrt((d * d).sum(0) * (p * p).sum(0)) + 1e-30
    return num / den


def detect_left_shapedirs_bug(
    shapedirs: np.ndarray, v_template: np.ndarray, right_shapedirs: np.ndarray | None = None
) -> bool:
    """Whether a left-hand file has MANO_LEFT's shapedirs x-sign bug (its shapedirs are the right hand's).

    Test 1 (used when the right model's shapedirs are given, unmirrored as read from MANO_RIGHT): the left y/z
    components equal the right ones and the x component equals the right one (bug) rather than its negative.

    Test 2 (left file alone): take the most size-like shape component, the one whose y and z displacements
    correlate most strongly, with the same sign, with the centred template's y and z (|corr| >= 0.5). A size
    change scales all three axes alike, so its x displacement must correlate with x with that same sign; the
    bug flips it (corr_x * corr_y < 0 with |corr_x| >= 0.3). No size-like component -> no bug reported.

    Args:
        shapedirs: ``(V, 3, K)`` of the left-hand file.
        v_template: ``(V, 3)`` of the left-hand file.
        right_shapedirs: optional ``(V, 3, K)`` from the matching right-hand file.

    Returns:
        True if the bug is detected.
    """
    if right_shapedirs is not None and right_shapedirs.shape == shapedirs.shape:
        scale = np.linalg.norm(right_shapedirs) + 1e-30
        if np.linalg.norm(shapedirs[:, 1:] - right_shapedirs[:, 1:]) <= 1e-3 * scale:
            same = np.linalg.norm(shapedirs[:, 0] - right_shapedirs[:, 0])
            flipped = np.linalg.norm(shapedirs[:, 0] + right_shapedirs[:, 0])
            return bool(same < flipped)
    p = v_template - v_template.mean(0)
    best, best_k = 0.5, -1
    corrs = [_axis_corr(shapedirs[:, :, k], p) for k in range(shapedirs.shape[2])]
    for k, c in enumerate(corrs):
        if c[1] * c[2] > 0 and min(abs(c[1]), abs(c[2])) >= best:
            best, best_k = min(abs(c[1]), abs(c[2])), k
    if best_k < 0:
        return False
    c = corrs[best_k]
    return bool(c[0] * c[1] < 0 and abs(c[0]) >= 0.3)


# --------------------------------------------------------------------------------------------------------------
# Loading


def _resolve(source: str | Path, side: str) -> tuple[Path, str]:
    """Model file for ``source`` and the side that file holds."""
    if str(source) == "builtin":
        if not BUILTIN_ASSET.is_file():
            raise ModelFileError(f"{BUILTIN_ASSET}: built-in hand model asset is missing (reinstall hands)")
        return BUILTIN_ASSET, "right"
    path = Path(source).expanduser()
    if path.is_dir():
        for name in (f"MANO_{side.upper()}.pkl", f"MANO_{'LEFT' if side == 'right' else 'RIGHT'}.pkl"):
            if (path / name).is_file():
                path = path / name
                break
        else:
            raise ModelFileError(f"{path}: folder holds neither MANO_RIGHT.pkl nor MANO_LEFT.pkl")
    return path, ("left" if "left" in path.name.lower() else "right")


_WARNED: set[str] = set()
_CACHE: dict[tuple, HandModelData] = {}


def _freeze(a: Any) -> Any:
    if isinstance(a, np.ndarray):
        a = np.ascontiguousarray(a)
        a.setflags(write=False)
    return a


def load_hand_model_data(source: str | Path = "builtin", side: str = "right") -> HandModelData:
    """Read a MANO-format hand model for one side as numpy arrays (no torch).

    Args:
        source: ``"builtin"`` (the packaged procedural hand), a ``.pkl``/``.npz`` file, or a folder with
            ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl``. A file holds the left hand if its name contains ``left``
            (or an ``.npz`` has ``side = "left"``), else the right hand; the other side is its mirror.
        side: ``"right"`` or ``"left"``.

    Returns:
        The validated (and, if needed, mirrored and bug-fixed) :class:`HandModelData`; cached per file
        version, arrays read-only.

    Raises:
        ModelFileError: missing, corrupt, unsafe or malformed file.
        HandsError: ``side`` is not ``"right"``/``"left"``.
    """
    if side not in ("right", "left"):
        raise HandsError(f"side: expected 'right' or 'left', got {side!r}")
    path, file_side = _resolve(source, side)
    try:
        st = path.stat()
    except OSError:
        raise ModelFileError(f"{path}: hand model file not found") from None
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size, side)
    if key in _CACHE:
        return _CACHE[key]
    arrays = read_model_arrays(path)
    file_side = arrays.pop("side", file_side)
    if file_side not in ("right", "left"):
        raise ModelFileError(f"{path}: side: expected 'right' or 'left', got {file_side!r}")
    fixed = False
    if file_side == "left":
        ref = None
        sibling = path.with_name(path.name.replace("LEFT", "RIGHT").replace("left", "right"))
        if sibling != path and sibling.is_file():
            try:
                ref = read_model_arrays(sibling)["shapedirs"]
            except ModelFileError:
                ref = None
        if detect_left_shapedirs_bug(arrays["shapedirs"], arrays["v_template"], ref):
            arrays["shapedirs"] = arrays["shapedirs"] * _MIRROR[None, :, None]
            fixed = True
            if str(path) not in _WARNED:
                _WARNED.add(str(path))
                msg = f"{path}: left-hand shapedirs have MANO_LEFT's x-sign bug (smplx issue #48); fixed (x negated)"
                logger.warning(msg)
                warnings.warn(msg, UserWarning, stacklevel=2)
    mirrored = file_side != side
    if mirrored:
        arrays = mirror_arrays(arrays)
    tips_from = "file"
    if "fingertip_ids" not in arrays:
        n_v = arrays["v_template"].shape[0]
        if n_v == 778:
            arrays["fingertip_ids"] = np.asarray(MANO_FINGERTIP_IDS, dtype=np.int64)
            tips_from = "mano-standard"
        else:
            joints = arrays["J_regressor"] @ arrays["v_template"]
            try:
                arrays["fingertip_ids"] = derive_fingertip_ids(
                    arrays["v_template"], arrays["weights"], joints, arrays["kintree_table"][0]
                )
            except ValueError as exc:
                raise ModelFileError(f"{path}: cannot derive fingertip vertices: {exc}") from None
            tips_from = "derived"
    known = {fl.name for fl in fields(HandModelData)}
    data = HandModelData(
        **{k: _freeze(v) for k, v in arrays.items() if k in known},
        source="builtin" if str(source) == "builtin" else str(path),
        side=side,
        shapedirs_fixed=fixed,
        mirrored=mirrored,
        fingertips_from=tips_from,
    )
    _CACHE[key] = data
    return data


def hand_model_id(source: str | Path = "builtin", side: str = "right") -> str:
    """Id of a hand model (= :attr:`HandModelData.id`): short sha256 of its arrays; numpy only, cached.

    Args:
        source: as for :func:`load_hand_model_data`.
        side: ``"right"`` or ``"left"``.

    Returns:
        16 hex digits.

    Example:
        >>> hid = hand_model_id("builtin")
        >>> len(hid), hid == load_hand_model_data("builtin").id, hid != hand_model_id("builtin", "left")
        (16, True, True)
    """
    return load_hand_model_data(source, side).id
