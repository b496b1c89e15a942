"""The docstring examples of ``src/hands`` run in the suite, and every module imports quietly for them.

``pyproject.toml`` puts ``src/hands`` in pytest's ``testpaths`` with ``--doctest-modules``, so a plain ``pytest``
(what tox and CI run) runs each ``>>>`` example; these tests keep that wiring and its precondition honest.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src"


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]))


def test_pytest_collects_the_doctests_of_src():
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
         "src/hands/models/rotations.py", "src/hands/models/keypoints.py", "src/hands/models/mano_io.py"],
        cwd=REPO, capture_output=True, text=True, timeout=300, env=_env(),
    )  # fmt: skip
    out = proc.stdout
    assert proc.returncode == 0, out + proc.stderr
    for item in (
        "src/hands/models/rotations.py::hands.models.rotations.axis_angle_to_matrix",
        "src/hands/models/rotations.py::hands.models.rotations.rotation_6d_to_matrix",
        "src/hands/models/keypoints.py::hands.models.keypoints.bone_lengths",
        "src/hands/models/mano_io.py::hands.models.mano_io.hand_model_id",
    ):
        assert item in out, out


def test_every_module_imports_without_side_effects(tmp_path):
    # what --doctest-modules does to each module: import it (hands/__main__.py, which runs the CLI, is skipped)
    code = (
        "import importlib, pkgutil, hands\n"
        "names = [m.name for m in pkgutil.walk_packages(hands.__path__, 'hands.') if m.name != 'hands.__main__']\n"
        "for name in names:\n"
        "    importlib.import_module(name)\n"
        "import sys; sys.stderr.write(f'{len(names)} modules')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env=_env())  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "" and proc.stderr.endswith("modules") and "\n" not in proc.stderr, proc.stderr
    assert int(proc.stderr.split()[0]) > 40
    assert list(tmp_path.iterdir()) == []  # nothing written where it ran
