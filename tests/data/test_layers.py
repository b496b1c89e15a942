"""The package layers, checked on the import graph of the sources (every import, also those inside functions).

Shared layers never reach up into what builds on them: ``data`` (generic datasets, formats, pre-processing) is
used by every paper and must not import ``metrics``, a paper or the harness; ``models`` and ``render`` are the
bottom layers; ``metrics`` knows no data, papers or harness; a paper never imports the harness or the CLI.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src"

# package -> packages its modules must not reach, directly or through other modules of hands
FORBIDDEN = {
    "hands.models": ("hands.data", "hands.render", "hands.metrics", "hands.fitting", "hands.papers", "hands.harness",
                     "hands.cli"),
    "hands.render": ("hands.data", "hands.metrics", "hands.fitting", "hands.papers", "hands.harness", "hands.cli"),
    "hands.data": ("hands.metrics", "hands.fitting", "hands.papers", "hands.harness", "hands.cli"),
    "hands.metrics": ("hands.data", "hands.papers", "hands.harness", "hands.cli"),
    "hands.papers": ("hands.harness", "hands.cli"),
}  # fmt: skip


def _modules() -> dict[str, Path]:
    out = {}
    for path in (SRC / "hands").rglob("*.py"):
        parts = path.relative_to(SRC).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The hands modules that ``name`` imports anywhere in its source."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            targets = [base] + [f"{base}.{a.name}" for a in node.names]  # `from pkg import module`
        else:
            continue
        found.update(t for t in targets if t in modules)
    return found


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _reach(graph: dict[str, set[str]], start: str) -> dict[str, str]:
    """Every module reachable from ``start`` -> the module that imports it (for the error message)."""
    seen, stack = {start: ""}, [start]
    while stack:
        current = stack.pop()
        for dep in graph[current]:
            if dep not in seen:
                seen[dep] = current
                stack.append(dep)
    return seen


def _within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_layer_rules(package):
    graph = _graph()
    bad = []
    for start in (m for m in graph if _within(m, package)):
        for reached, importer in _reach(graph, start).items():
            if any(_within(reached, f) for f in FORBIDDEN[package]):
                bad.append(f"{start} reaches {reached} (imported by {importer})")
    assert not bad, "\n".join(sorted(set(bad)))


def test_the_import_graph_is_read():
    graph = _graph()
    assert "hands.data.quadtree" in graph and "hands.data.depth" in graph["hands.papers.modelloss.batches"]
    assert "hands.papers.modelloss.batches" in graph["hands.papers.modelloss.experiment"]  # an import in a function
