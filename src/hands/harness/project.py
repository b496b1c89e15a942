"""Where a project's files live, and the provenance facts logged with every run.

A *project* is a folder with ``experiments/`` (specs), ``tables/`` (generated tables) and ``.hands/`` (the
embedded MLflow store, its artifacts and the data cache). It is found from, in order: ``--root``, the
``HANDS_ROOT`` environment variable, the nearest folder at or above the working directory that has
``experiments/``, and else the working directory.

The facts that decide whether a finished row may be reused are computed here too: :func:`code_fingerprint`
(the source the row runs), :func:`generator_versions` (the data generators' ``GENERATOR_VERSION`` constants),
:func:`data_fingerprint` (a user's ``--data`` folder), and the identity of this process (:func:`process_owner`,
:func:`owner_alive`) that the runner records on every run so that a later run can tell a dead one from a live one.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
import json
import os
import re
import socket
import subprocess
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from hands.errors import DataError


@dataclass(frozen=True)
class Project:
    """A project folder (``root``) and the paths the harness derives from it."""

    root: Path

    @property
    def experiments(self) -> Path:
        """The experiment specs (``experiments/table-<id>.yaml``)."""
        return self.root / "experiments"

    @property
    def tables(self) -> Path:
        """The generated tables."""
        return self.root / "tables"

    @property
    def state(self) -> Path:
        """``.hands/``: the embedded MLflow store, its artifacts, the data cache, kept images."""
        return self.root / ".hands"

    @property
    def cache(self) -> Path:
        """Cache of generated synthetic data, keyed by fingerprint."""
        return Path(os.environ.get("HANDS_CACHE", self.state / "cache"))

    @property
    def default_tracking_uri(self) -> str:
        """``sqlite:///<root>/.hands/mlflow.db`` (absolute)."""
        return f"sqlite:///{(self.state / 'mlflow.db').resolve()}"

    @property
    def artifact_root(self) -> Path:
        """Where the embedded store keeps artifacts (one folder per experiment)."""
        return self.state / "artifacts"

    def tracking_uri(self, override: str | None = None) -> str:
        """``--tracking-uri``, else ``MLFLOW_TRACKING_URI``, else the embedded SQLite store."""
        return override or os.environ.get("MLFLOW_TRACKING_URI") or self.default_tracking_uri


def find_project(root: str | Path | None = None) -> Project:
    """The project of ``--root``, else ``$HANDS_ROOT``, else the nearest folder with ``experiments/``, else cwd."""
    if root is not None:
        return Project(Path(root).resolve())
    if os.environ.get("HANDS_ROOT"):
        return Project(Path(os.environ["HANDS_ROOT"]).resolve())
    here = Path.cwd().resolve()
    for folder in (here, *here.parents):
        if (folder / "experiments").is_dir():
            return Project(folder)
    return Project(here)


def git_state(root: Path) -> tuple[str, bool]:
    """(commit sha or 'unknown', dirty flag) of the git checkout holding ``root``."""
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout
        return sha or "unknown", bool(status.strip())
    except (OSError, subprocess.SubprocessError):
        return "unknown", False


def package_versions() -> dict[str, str]:
    """Installed versions of hands and the packages its numbers depend on (``"absent"`` if not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in ("hands", "torch", "lightning", "mlflow", "numpy", "trimesh", "scipy"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "absent"
    return out


def data_fingerprint(path: Path, head_bytes: int = 1 << 20) -> str:
    """Fingerprint of a user data folder or file: relative paths, sizes and a sha256 of each file's first MiB.

    Hashing every byte of a multi-GB dataset at each run would be slow; names + sizes + heads catch the usual
    changes (another dataset, a re-export, truncated files). Raise :class:`DataError` if ``path`` is missing.
    """
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such data folder or file")
    digest = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        rel = f.name if f == path else f.relative_to(path).as_posix()
        digest.update(f"{rel}\0{f.stat().st_size}\0".encode())
        with open(f, "rb") as fh:
            digest.update(hashlib.sha256(fh.read(head_bytes)).digest())
    return "user-" + digest.hexdigest()[:16]


def file_id(path: Path) -> str:
    """sha256 (16 hex) of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:16]


#: Shared packages whose source belongs to a row's code fingerprint when the paper's code imports them (directly or
#: through another module of the fingerprint). The rest of ``hands.harness``, ``hands.registry`` and ``hands.cli``
#: do bookkeeping, not computing, and stay out: a change there never forces a recomputation.
COMPUTE_PACKAGES: tuple[str, ...] = (
    "hands.models",
    "hands.render",
    "hands.metrics",
    "hands.data",
    "hands.fitting",
    "hands.errors",
    "hands.harness.context",
)


@dataclass(frozen=True)
class CodeFingerprint:
    """What a row's code fingerprint covers.

    Attributes:
        digest: 16 hex digits over the normalised source of every module in ``modules``.
        modules: the dotted names of the modules it covers, sorted.
        generator_versions: ``module -> GENERATOR_VERSION`` for every covered module that defines one.
    """

    digest: str
    modules: tuple[str, ...]
    generator_versions: dict[str, str]


def code_fingerprint(run_row: str, search_path: Sequence[str] | None = None) -> CodeFingerprint:
    """Fingerprint of the code that computes a paper's rows, read from the source files without importing them.

    The fingerprint covers the paper's own package (every ``.py`` file beside and below the module of ``run_row``;
    a top-level module alone when ``run_row`` names one), every module of :data:`COMPUTE_PACKAGES` that this code
    imports, transitively (imports inside functions and lazy imports by module name count; a package's
    ``__init__`` counts when any of its modules does), and always ``hands.harness.context`` (the Lightning trainer
    defaults). Each file is parsed and its syntax tree, without docstrings, is hashed under its module name:
    comments, formatting and docstrings do not change it, any change of code or of a constant does, and two
    checkouts at different paths agree. (The tree's textual form is the running Python's, so machines that share
    a store should run the same Python minor version, or they recompute each other's rows.)

    Args:
        run_row: the paper's ``"module:function"`` (e.g. ``"hands.papers.modelloss.experiment:run_row"``).
        search_path: folders to look for top-level packages in (default ``sys.path``); a test points it at a copy.

    Returns:
        the digest, the modules it covers and the ``GENERATOR_VERSION`` constants found among them.
    """
    module = run_row.partition(":")[0]
    finder = _ModuleFiles(tuple(search_path) if search_path is not None else None)
    root_file = finder.file(module)
    if root_file is None:
        raise FileNotFoundError(f"cannot find the source of module {module}")
    if "." in module:  # the paper's package: every module beside and below run_row's module
        package = module.rsplit(".", 1)[0]
        base = root_file.parent
        own = {_module_name(package, base, f) for f in sorted(base.rglob("*.py"))}
    else:
        package, own = module, {module}
    seen: dict[str, ast.Module] = {}
    todo = sorted(own | {"hands.harness.context"})  # the trainer defaults every row gets
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = finder.file(name)
        if path is None:
            continue
        tree = ast.parse(path.read_bytes(), filename=str(path))
        seen[name] = tree
        for dep in _imports(tree, name, is_package=path.name == "__init__.py"):
            if dep not in seen and (dep in own or _covered(dep)):
                todo.append(dep)
    digest = hashlib.sha256()
    versions = {}
    for name in sorted(seen):
        tree = _strip_docstrings(seen[name])
        digest.update(f"{name}\0{ast.dump(tree, annotate_fields=False)}\0".encode())
        version = _generator_version(tree)
        if version is not None:
            versions[name] = version
    return CodeFingerprint(digest.hexdigest()[:16], tuple(sorted(seen)), versions)


def generator_versions(run_row: str) -> dict[str, str]:
    """``module -> GENERATOR_VERSION`` of the data generators a paper's code uses (see :func:`code_fingerprint`)."""
    return dict(code_fingerprint(run_row).generator_versions)


def synthetic_data_fingerprint(data_config: dict, versions: dict[str, str], user: str | None = None) -> str:
    """The data fingerprint of a row: ``synthetic-<hash>``, or ``<user fingerprint>-<hash>`` with ``--data``.

    The hash covers the row's ``data`` config section and the generator versions (synthetic test sets stay
    synthetic even with ``--data``), so a bumped ``GENERATOR_VERSION`` changes the fingerprint logged on every run.
    """
    blob = json.dumps({"data": data_config, "generators": versions}, sort_keys=True, default=str)
    digest = hashlib.sha256(blob.encode()).hexdigest()[:16]
    return f"{user}-{digest}" if user else f"synthetic-{digest}"


class _ModuleFiles:
    """Finds a module's source file on disk without importing it (or its parent packages)."""

    def __init__(self, search_path: tuple[str, ...] | None):
        self.search_path = list(search_path) if search_path is not None else None
        self._roots: dict[str, Path | None] = {}

    def _root(self, top: str) -> Path | None:
        """The source file of top-level module or package ``top`` (its ``__init__.py``), or None."""
        if top not in self._roots:
            if self.search_path is None:
                spec = importlib.util.find_spec(top)
            else:
                from importlib.machinery import PathFinder

                spec = PathFinder.find_spec(top, self.search_path)
            origin = getattr(spec, "origin", None) if spec is not None else None
            self._roots[top] = Path(origin) if origin and origin.endswith(".py") else None
        return self._roots[top]

    def file(self, module: str) -> Path | None:
        """The source file of ``module`` (``a/b.py`` or ``a/b/__init__.py``), or None if it has none."""
        top, *rest = module.split(".")
        root = self._root(top)
        if root is None:
            return None
        if not rest:
            return root
        if root.name != "__init__.py":
            return None
        base = root.parent.joinpath(*rest)
        for candidate in (base.with_suffix(".py"), base / "__init__.py"):
            if candidate.is_file():
                return candidate
        return None


def _module_name(package: str, base: Path, path: Path) -> str:
    """The dotted name of ``path``, a file below ``base``, the folder of ``package``."""
    parts = list(path.relative_to(base).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join([package, *parts])


def _covered(module: str) -> bool:
    """Whether ``module`` belongs to one of :data:`COMPUTE_PACKAGES`."""
    return any(module == p or module.startswith(p + ".") for p in COMPUTE_PACKAGES)


def _imports(tree: ast.Module, module: str, is_package: bool) -> Iterable[str]:
    """Every module an AST imports (absolute names; ``from a import b`` yields ``a`` and ``a.b``), plus parents.

    A string constant that is a dotted module name (``"hands.models.lbs"``, ``"pkg.mod:attr"``) counts as an import
    too: lazy imports through ``importlib.import_module`` name their modules that way.
    """
    here = module if is_package else module.rpartition(".")[0]
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and _DOTTED.match(node.value):
            names.append(node.value.partition(":")[0])
        elif isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = here.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1])
                target = f"{base}.{node.module}" if node.module else base
            else:
                target = node.module or ""
            names.append(target)
            names += [f"{target}.{alias.name}" for alias in node.names if alias.name != "*"]
    for name in names:
        parts = name.split(".")
        for i in range(1, len(parts) + 1):  # importing a.b.c runs a/__init__ and a/b/__init__ too
            yield ".".join(parts[:i])


_DOTTED = re.compile(r"^[A-Za-z_]\w*(\.\w+)+(:\w+)?$")


def _strip_docstrings(tree: ast.Module) -> ast.Module:
    """Remove the docstrings of a module and of its classes and functions, in place (an empty body gets ``pass``)."""
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant):
                if isinstance(body[0].value.value, str):
                    node.body = body[1:] or [ast.Pass()]
    return tree


def _generator_version(tree: ast.Module) -> str | None:
    """The module-level ``GENERATOR_VERSION = "..."`` constant of a module, or None."""
    for node in tree.body:
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant):
            if any(isinstance(t, ast.Name) and t.id == "GENERATOR_VERSION" for t in node.targets):
                return str(node.value.value)
    return None


def process_owner() -> dict[str, str]:
    """Tags naming this process (``hands.host``, ``hands.pid``, ``hands.proc_start``), recorded on every run."""
    return {
        "hands.host": socket.gethostname(),
        "hands.pid": str(os.getpid()),
        "hands.proc_start": _proc_start(os.getpid()),
    }


def _proc_start(pid: int) -> str:
    """The process's start time in clock ticks since boot (Linux; ``""`` elsewhere): tells a reused pid apart."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return ""


#: A run of another host whose heartbeat is older than this (seconds) belongs to a dead process.
HEARTBEAT_STALE_S = 180.0


def owner_alive(tags: dict[str, str], now: float | None = None) -> bool | None:
    """Whether the process that recorded these run tags still runs: True, False, or None (no owner recorded).

    On this host the pid is checked (and its start time, so a reused pid does not count); for another host, the
    run's ``hands.heartbeat`` (epoch seconds, renewed while the row computes) must be younger than
    :data:`HEARTBEAT_STALE_S`.
    """
    host, pid = tags.get("hands.host"), tags.get("hands.pid")
    if not host or not pid:
        return None
    if host == socket.gethostname():
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            return False
        except (PermissionError, ValueError):
            return True
        start = tags.get("hands.proc_start", "")
        return not start or start == _proc_start(int(pid))
    try:
        beat = float(tags.get("hands.heartbeat", "0"))
    except ValueError:
        return False
    return ((now if now is not None else time.time()) - beat) < HEARTBEAT_STALE_S
