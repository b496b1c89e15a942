"""Spec validation: every malformed spec gives ONE line naming the file and the key, and exit code 2."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hands.errors import SpecError
from hands.harness.spec import load_spec

TOY_SPEC = Path(__file__).parents[1] / "toy" / "experiments" / "table-T.1.yaml"
BASE = yaml.safe_load(TOY_SPEC.read_text())


def write(tmp_path: Path, data, name="table-T.1.yaml") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return path


def mutate(fn):
    data = copy.deepcopy(BASE)
    fn(data)
    return data


CASES = [
    (
        lambda d: d["rows"][1]["overrides"].update({"model.hidden": "yes"}),
        "rows[1].overrides.model.hidden: expected an integer, got 'yes'",
    ),
    (
        lambda d: d["rows"][2]["overrides"]["train"].update({"lr": "yes"}),
        "rows[2].overrides.train.lr: expected a number, got 'yes'",
    ),
    (lambda d: d["rows"][1]["overrides"].update({"loss.dissim": 1.0}), "rows[1].overrides.loss: unknown key"),
    (lambda d: d.update({"colour": "red"}), "colour: unknown key"),
    (lambda d: d.pop("rows"), "rows: missing required key"),
    (lambda d: d.update({"rows": []}), "rows: must not be empty"),
    (lambda d: d.update({"rows": "Full"}), "rows: expected a list, got 'Full'"),
    (lambda d: d["rows"].append({"name": "Full"}), "rows[4].name: duplicate row name 'Full'"),
    (lambda d: d["rows"][0].update({"overides": {}}), "rows[0].overides: unknown key"),
    (lambda d: d.update({"paper": "nope"}), "paper: unknown paper 'nope'"),
    (lambda d: d.update({"table": "T.2"}), "table: 'T.2' does not match the file name"),
    (
        lambda d: d["columns"][0].update({"key": "accuracy"}),
        "columns[0].key: paper 'toy' produces no metric 'accuracy'",
    ),
    (lambda d: d["columns"][0].update({"better": "smaller"}), "columns[0].better: expected 'lower' or 'higher'"),
    (lambda d: d["columns"][1].update({"label": "MSE"}), "columns[1].label: duplicate column label 'MSE'"),
    (lambda d: d["profiles"].pop("smoke"), "profiles.smoke: missing required key"),
    (lambda d: d["profiles"]["tiny"].update({"seeds": 0}), "profiles.tiny.seeds: must be >= 1"),
    (lambda d: d["profiles"]["tiny"].update({"seeds": "two"}), "profiles.tiny.seeds: expected an integer, got 'two'"),
    (
        lambda d: d["profiles"]["full"]["overrides"].update({"train.epochs": 2.5}),
        "profiles.full.overrides.train.epochs: expected an integer",
    ),
    (lambda d: d["published"]["values"].update({"Ghost": {"MSE": 1}}), "published.values.Ghost: no row is named"),
    (lambda d: d["published"]["values"]["Full"].update({"R2": 1}), "published.values.Full.R2: no column labelled 'R2'"),
    (
        lambda d: d["published"]["values"]["Full"].update({"MSE": "low"}),
        "published.values.Full.MSE: expected a number, got 'low'",
    ),
    (
        lambda d: d["claims"].append({"kind": "best", "row": "Ghost", "column": "MSE"}),
        "claims[5].row: no row named 'Ghost'",
    ),
    (
        lambda d: d["claims"].append({"kind": "best", "row": "Full", "column": "R2"}),
        "claims[5].column: no column labelled 'R2'",
    ),
    (lambda d: d["claims"].append({"kind": "eval", "expr": "1"}), "claims[5].kind: unknown claim kind 'eval'"),
    (lambda d: d["claims"].append({"kind": "less", "a": "Full", "column": "MSE"}), "claims[5].b: missing required key"),
    (
        lambda d: d["claims"].append({"kind": "less", "a": "Full", "b": "Small", "column": "MSE", "factor": 0}),
        "claims[5].factor: must be > 0",
    ),
    (
        lambda d: d["claims"].append({"kind": "best", "row": "Published baseline", "column": "MSE"}),
        "claims[5].row: row 'Published baseline' is published_only",
    ),
    (
        lambda d: d["claims"].append({"kind": "within", "row": "Full", "column": "MSE"}),
        "claims[5]: a 'within' claim needs exactly one",
    ),
    (
        lambda d: d["claims"].append({"kind": "range", "row": "Full", "column": "MSE"}),
        "claims[5]: a 'range' claim needs min, max or both",
    ),
    (
        lambda d: d["figures"].append({"kind": "curves", "curve": "accuracy"}),
        "figures[2].curve: paper 'toy' logs no curve 'accuracy'",
    ),
    (
        lambda d: d["rows"][3].update({"overrides": {"model.hidden": 3}}),
        "rows[3].overrides: a published_only row runs nothing",
    ),
    (lambda d: d.update({"data": {"noise": "loud"}}), "data.noise: expected a number, got 'loud'"),
    # published.none: a table the thesis prints no numbers for must say so; one that forgot its numbers fails
    (lambda d: d["published"].update({"values": {}}), "published.values: no published number (if the thesis prints"),
    (
        lambda d: d["published"]["values"].update({k: dict.fromkeys(v) for k, v in d["published"]["values"].items()}),
        "published.values: no published number",
    ),
    (lambda d: d["published"].pop("values"), "published.values: missing required key (say none: true"),
    (lambda d: d["published"].update({"none": True}), "published.values: must be empty when published.none is true"),
    (lambda d: d["published"].update({"none": "yes"}), "published.none: expected true or false, got 'yes'"),
    (
        lambda d: d.update({"published": {"none": True}}),
        "published.source: say where the thesis shows this table without numbers",
    ),
    # monotone claims read a logged curve (the toy paper logs "loss")
    (
        lambda d: d["claims"].append({"kind": "monotone", "row": "Full", "curve": "accuracy"}),
        "claims[5].curve: paper 'toy' logs no curve 'accuracy'",
    ),
    (
        lambda d: d["claims"].append({"kind": "monotone", "row": "Full", "curve": "loss", "direction": "up"}),
        "claims[5].direction: expected 'decreasing' or 'increasing', got 'up'",
    ),
    (
        lambda d: d["claims"].append({"kind": "monotone", "row": "Full", "curve": "loss", "tolerance": -1}),
        "claims[5].tolerance: must be >= 0",
    ),
    (
        lambda d: d["claims"].append({"kind": "monotone", "row": "Full", "curve": "loss", "column": "MSE"}),
        "claims[5].column: unknown key",
    ),
    (lambda d: d["claims"].append({"kind": "monotone", "row": "Full"}), "claims[5].curve: missing required key"),
    # ranges from the paper's RANGES metadata (toy: lr > 0, epochs >= 1, noise >= 0)
    (lambda d: d["rows"][2]["overrides"]["train"].update({"lr": 0}), "rows[2].overrides.train.lr: must be > 0, got 0"),
    (
        lambda d: d["profiles"]["tiny"]["overrides"].update({"train.epochs": -1}),
        "profiles.tiny.overrides.train.epochs: must be >= 1, got -1",
    ),
    (lambda d: d.update({"data": {"noise": -0.5}}), "data.noise: must be >= 0, got -0.5"),
    (lambda d: d.update({"defaults": {"model.hidden": 0}}), "defaults.model.hidden: must be >= 1, got 0"),
    (
        lambda d: d["profiles"]["full"].update({"seeds": 10**12}),
        "profiles.full.seeds: must be <= 100, got 1000000000000",
    ),
]


@pytest.mark.parametrize("fn, expected", CASES, ids=[c[1][:40] for c in CASES])
def test_malformed_spec_one_line(tmp_path, fn, expected):
    path = write(tmp_path, mutate(fn))
    with pytest.raises(SpecError) as exc:
        load_spec(path)
    message = str(exc.value)
    assert "\n" not in message
    assert message.startswith(str(path) + ": ") or message.startswith("table-T.1.yaml")
    assert expected in message, message


def test_monotone_claim_and_published_none_load(tmp_path):
    data = copy.deepcopy(BASE)
    data["claims"].append({"kind": "monotone", "row": "Small", "curve": "loss", "tolerance": 0.01})
    spec = load_spec(write(tmp_path, data))
    assert spec.claims[-1].fields == {"row": "Small", "curve": "loss", "direction": "decreasing", "tolerance": 0.01}
    assert not spec.published_none
    data["rows"] = data["rows"][:3]  # no published_only row (it would have no number to show)
    data["claims"] = [c for c in data["claims"] if c["kind"] != "within"]
    data["published"] = {"source": "Fig. T.1 (curves only)", "none": True, "values": {}}
    spec = load_spec(write(tmp_path, data))
    assert spec.published_none and spec.published == {} and spec.published_source == "Fig. T.1 (curves only)"
    data["claims"].append({"kind": "within", "row": "Full", "column": "MSE", "of_published": 0.1})
    with pytest.raises(SpecError, match="claims.+row 'Full' has no published MSE to compare with"):
        load_spec(write(tmp_path, data))


def test_valid_spec_loads():
    spec = load_spec(TOY_SPEC)
    assert [r.name for r in spec.rows] == ["Full", "Small", "Slow lr", "Published baseline"]
    assert spec.rows[1].overrides == {"model": {"hidden": 2}}
    assert spec.published["Full"]["MSE"] == 0.05
    assert spec.profiles["tiny"].overrides == {"train": {"epochs": 2}, "data": {"n_train": 64}}


@pytest.mark.parametrize(
    "text, expected",
    [
        ("table: [1\n", "invalid YAML at line"),
        ("- just\n- a list\n", "expected a mapping, got a list"),
        ("", "expected a mapping, got null"),
    ],
)
def test_unparseable_specs(tmp_path, text, expected):
    with pytest.raises(SpecError, match=expected):
        load_spec(write(tmp_path, text))


def _bomb(levels: int = 9) -> str:
    """A "billion laughs" YAML: 9 levels of 9-fold aliases expand to 9**9 nodes (a few hundred bytes of text)."""
    lines = ["    l0: &l0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    for i in range(1, levels):
        lines.append(f"    l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n"


def _with_defaults(section: str) -> str:
    return TOY_SPEC.read_text().replace("data:\n  noise: 0.1\n", "data:\n  noise: 0.1\ndefaults:\n" + section)


HOSTILE = {
    # the open trainer: section is free-form (passed to Lightning): the bomb used to hang validate/list/reproduce
    "alias bomb in trainer": (
        _with_defaults("  trainer:\n" + _bomb()),
        "invalid YAML at line 1, column 1: aliases expand the document by more than 10000 nodes",
    ),
    "recursive alias": (
        _with_defaults("  trainer:\n    loop: &loop [1, *loop]\n"),
        "an alias refers to the node that contains it",
    ),
    "5000-deep nesting": (
        _with_defaults("  trainer:\n    deep: " + "[" * 5000 + "]" * 5000 + "\n"),
        "nesting deeper than 64 levels",
    ),
    "two overrides in one row": (
        TOY_SPEC.read_text().replace(
            "  - name: Small\n    overrides:\n      model.hidden: 2\n",
            "  - name: Small\n    overrides:\n      model.hidden: 2\n    overrides:\n      train.lr: 0.5\n",
        ),
        "invalid YAML at line 12, column 5: duplicate key 'overrides'",
    ),
}


@pytest.mark.parametrize("name", list(HOSTILE))
def test_hostile_yaml_fails_fast_with_one_line(tmp_path, name):
    import time

    text, expected = HOSTILE[name]
    path = write(tmp_path, text)
    started = time.perf_counter()
    with pytest.raises(SpecError) as exc:
        load_spec(path)
    assert time.perf_counter() - started < 5
    assert "\n" not in str(exc.value) and expected in str(exc.value), str(exc.value)


@pytest.mark.parametrize("command", ["validate", "list", "reproduce"])
def test_alias_bomb_cli_one_line_exit_2(tmp_path, command):
    exp = tmp_path / "experiments"
    exp.mkdir()
    write(exp, HOSTILE["alias bomb in trainer"][0])
    args = [command, "--root", str(tmp_path)] + (["T.1", "--profile", "tiny"] if command == "reproduce" else [])
    proc = subprocess.run(
        [sys.executable, "-m", "hands", *args], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr + proc.stdout
    out = proc.stdout if command == "list" else proc.stderr
    line = next(x for x in out.splitlines() if "alias bomb" in x)
    assert "table-T.1.yaml: invalid YAML at line" in line


def test_missing_and_binary_spec(tmp_path):
    with pytest.raises(SpecError, match="no such spec file"):
        load_spec(tmp_path / "table-T.1.yaml")
    path = tmp_path / "table-T.1.yaml"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(SpecError, match="cannot read spec"):
        load_spec(path)


leaf_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 5),
    st.floats(allow_nan=False),
    st.text(max_size=5),
    st.lists(st.integers(), max_size=2),
)


def _paths(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield prefix + (i,)
            yield from _paths(v, prefix + (i,))


ALL_PATHS = list(_paths(BASE))


@settings(
    max_examples=int(__import__("os").environ.get("HYPOTHESIS_EXAMPLES", 150)),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(path=st.sampled_from(ALL_PATHS), value=leaf_values)
def test_random_corruption_never_crashes(tmp_path, path, value):
    """Any leaf replaced by any value: the spec loads or fails with ONE SpecError line, never another exception."""
    data = copy.deepcopy(BASE)
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    target = write(tmp_path, data)
    try:
        load_spec(target)
    except SpecError as exc:
        assert "\n" not in str(exc)
        assert str(exc).startswith(str(target))


def test_cli_validate_exit_code_and_one_line(tmp_path):
    exp = tmp_path / "experiments"
    exp.mkdir()
    write(exp, mutate(lambda d: d["rows"][2]["overrides"]["train"].update({"lr": "yes"})))
    proc = subprocess.run(
        [sys.executable, "-m", "hands", "validate", "--root", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip() == (
        "hands: experiments/table-T.1.yaml: rows[2].overrides.train.lr: expected a number, got 'yes'"
    )
    # and reproduce refuses before training anything
    proc = subprocess.run(
        [sys.executable, "-m", "hands", "reproduce", "T.1", "--profile", "tiny", "--root", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert proc.returncode == 2 and "rows[2].overrides.train.lr" in proc.stderr
    assert not (tmp_path / ".hands").exists()
