import pytest
import yaml

from hands.harness.config import (
    OverrideError,
    Range,
    check_overrides,
    check_ranges,
    expand_dotted,
    flatten,
    load_yaml,
    merge,
    parse_range,
    parse_set,
    stable_hash,
)

DEFAULTS = {"loss": {"dissim": 1.0, "bone": 2}, "name": "x", "flag": False, "items": [1], "trainer": {}}


def test_expand_dotted_and_merge():
    assert expand_dotted({"a.b": 1, "c": {"d.e": 2}}) == {"a": {"b": 1}, "c": {"d": {"e": 2}}}
    assert merge({"a": {"b": 1, "c": 2}}, {"a": {"c": 3}, "d": [1]}) == {"a": {"b": 1, "c": 3}, "d": [1]}


@pytest.mark.parametrize(
    "override, message",
    [
        ({"loss": {"dissim": "yes"}}, "loss.dissim: expected a number, got 'yes'"),
        ({"loss": {"bone": 2.5}}, "loss.bone: expected an integer, got 2.5"),
        ({"loss": {"disim": 1.0}}, "loss.disim: unknown key (known here: bone, dissim)"),
        ({"loss": 3}, "loss: expected a mapping, got 3"),
        ({"flag": 1}, "flag: expected a boolean, got 1"),
        ({"name": 3}, "name: expected a string, got 3"),
        ({"items": "a"}, "items: expected a list, got 'a'"),
        ({"trainer": 4}, "trainer: expected a mapping"),
    ],
)
def test_check_overrides_messages(override, message):
    with pytest.raises(OverrideError) as exc:
        check_overrides(DEFAULTS, override, open_sections=("trainer",))
    assert str(exc.value).startswith(message)


def test_check_overrides_accepts_valid_and_open_sections():
    check_overrides(
        DEFAULTS, {"loss": {"dissim": 0, "bone": 3}, "trainer": {"devices": 4, "strategy": "ddp"}}, ("trainer",)
    )


def test_parse_set_yaml_values():
    assert parse_set("trainer.devices=4") == {"trainer": {"devices": 4}}
    assert parse_set("train.lr=1e-4") == {"train": {"lr": 1e-4}}
    assert parse_set("a.b=yes") == {"a": {"b": "yes"}}  # YAML 1.2: yes is a string
    assert parse_set("a=[1, 2]") == {"a": [1, 2]}
    with pytest.raises(OverrideError):
        parse_set("novalue")


def test_yaml_loader_booleans_and_floats():
    assert load_yaml("a: yes\nb: true\nc: 1e-5\nd: off") == {"a": "yes", "b": True, "c": 1e-5, "d": "off"}


def test_flatten_and_hash_stability():
    cfg = {"b": {"y": 1, "x": [1, 2]}, "a": 1}
    assert flatten(cfg) == {"b.y": 1, "b.x": [1, 2], "a": 1}
    assert stable_hash(cfg) == stable_hash({"a": 1, "b": {"x": [1, 2], "y": 1}})
    assert stable_hash(cfg) != stable_hash({"a": 2, "b": {"x": [1, 2], "y": 1}})


@pytest.mark.parametrize(
    "text, problem",
    [
        ("a: 1\nb: {x: 1, x: 2}\n", "duplicate key 'x'"),
        ("a: 1\na: 1\n", "duplicate key 'a'"),
        ("[" * 5000 + "]" * 5000, "nesting deeper than 64 levels"),
        ("a: &a [1, *a]\n", "an alias refers to the node that contains it"),
        (
            "a: &a [x, x, x, x, x, x, x, x, x, x]\n"
            + "".join(f"b{i}: &b{i} [{', '.join([f'*b{i - 1}' if i else '*a'] * 10)}]\n" for i in range(5)),
            "aliases expand the document by more than 10000 nodes",
        ),
    ],
)
def test_yaml_loader_refuses_hostile_documents(text, problem):
    with pytest.raises(yaml.YAMLError) as exc:
        load_yaml(text)
    assert exc.value.problem.startswith(problem)


def test_yaml_loader_keeps_ordinary_aliases_and_merge_keys():
    text = "base: &b {lr: 1, steps: 2}\nrow: {<<: *b, lr: 3}\nlist: &l [1, 2]\nagain: *l\n"
    assert load_yaml(text) == {
        "base": {"lr": 1, "steps": 2},
        "row": {"lr": 3, "steps": 2},
        "list": [1, 2],
        "again": [1, 2],
    }
    assert load_yaml("a:" + " [" * 60 + " 1" + " ]" * 60)["a"] is not None  # 60 levels: fine


@pytest.mark.parametrize(
    "notation, inside, outside, message",
    [
        ("[1, inf)", [1, 10**9], [0, -1], "must be >= 1"),
        ("(0, inf)", [1e-9, 3], [0, -1e-4], "must be > 0"),
        ("[0, 1]", [0, 0.5, 1], [-0.1, 1.5, float("nan")], "must be in [0, 1]"),
        ("(-inf, 5)", [-3, 4.9], [5, 6], "must be < 5"),
        (("a", "b"), ["a", "b", None], ["c", 1], "must be one of 'a', 'b'"),
    ],
)
def test_ranges(notation, inside, outside, message):
    rng = parse_range(notation)
    assert isinstance(rng, Range)
    for value in inside:
        assert rng.problem(value) is None, value
    for value in outside:
        assert rng.problem(value).startswith(message), value


def test_check_ranges_names_the_key_and_value():
    ranges = {"train.steps": "[1, inf)", "train.lr": "(0, inf)"}
    check_ranges({"train": {"steps": 5, "lr": 1e-3}, "other": -1}, ranges)
    with pytest.raises(OverrideError) as exc:
        check_ranges(expand_dotted({"train.steps": -1}), ranges)
    assert str(exc.value) == "train.steps: must be >= 1, got -1"
    with pytest.raises(ValueError, match="interval notation"):
        parse_range(">= 1")


def test_every_paper_range_names_a_default_and_the_defaults_fit():
    from hands.harness.config import flatten
    from hands.registry import papers

    for paper in papers().values():
        flat = flatten(paper.load_defaults())
        ranges = paper.load_ranges()
        assert set(ranges) <= set(flat), (paper.name, set(ranges) - set(flat))
        check_ranges(paper.load_defaults(), ranges)
    assert "train.steps" in papers()["modelloss"].load_ranges()


def test_modelloss_steps_minus_one_refused_in_dry_run(capsys):
    """``--set train.steps=-1`` trained forever; now one line, exit 2, before anything runs (dry run included)."""
    from hands.cli import main

    repo = __import__("pathlib").Path(__file__).resolve().parents[2]
    code = main(["reproduce", "4.1", "--dry-run", "--root", str(repo), "--set", "train.steps=-1"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err == "hands: --set train.steps: must be >= 1, got -1 (table 4.1)"
