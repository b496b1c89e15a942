"""Nested configs: overrides, ``--set key=value`` parsing, type checks against a paper's defaults, hashing.

A config is a nested dict of plain YAML values (numbers, strings, booleans, lists, dicts, null). Rows, profiles and
``--set`` are *overrides*: partial nested dicts (or dotted keys, ``{"loss.dissim": 0}``) merged onto the paper's
defaults. Every override is checked against the type of the default it replaces, so that a typo or a wrong type is
one clear line before anything trains; a paper may also declare the *range* of a key (``RANGES`` beside its
defaults: ``{"train.steps": "[1, inf)", "train.lr": "(0, inf)"}``, see :class:`Range`), checked the same way for
spec rows, profiles and ``--set``. Spec files are parsed by a hardened loader (:func:`yaml_loader`): duplicate keys,
deep nesting and alias bombs are one-line errors.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

_MISSING = object()


class OverrideError(ValueError):
    """An override that does not fit the defaults; ``path`` is the dotted key, ``message`` the problem."""

    def __init__(self, path: str, message: str):
        super().__init__(f"{path}: {message}")
        self.path = path
        self.message = message


def expand_dotted(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``{"a.b": 1, "c": {"d.e": 2}}`` -> ``{"a": {"b": 1}, "c": {"d": {"e": 2}}}``."""
    out: dict[str, Any] = {}
    for key, value in overrides.items():
        if isinstance(value, Mapping):
            value = expand_dotted(value)
        parts = str(key).split(".")
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise OverrideError(key, "conflicts with another override of the same key")
        leaf = parts[-1]
        if isinstance(value, dict) and isinstance(node.get(leaf), dict):
            node[leaf] = merge(node[leaf], value)
        else:
            node[leaf] = value
    return out


def merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge; dicts merge key by key, everything else (lists included) is replaced."""
    out = copy.deepcopy(dict(base))
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _type_name(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, Mapping):
        return "a mapping"
    return type(value).__name__


def _fits(default: Any, value: Any) -> bool:
    if default is None or value is None:
        return True  # null defaults are free-form (e.g. an optional path), null values unset
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, int):
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, str):
        return isinstance(value, str)
    if isinstance(default, list):
        return isinstance(value, list)
    if isinstance(default, Mapping):
        return isinstance(value, Mapping)
    return True


def check_overrides(
    defaults: Mapping[str, Any],
    overrides: Mapping[str, Any],
    open_sections: Iterable[str] = (),
    prefix: str = "",
) -> None:
    """Raise :class:`OverrideError` if ``overrides`` (nested) names a key the defaults lack or has a wrong type.

    Keys below an *open section* (e.g. ``trainer``) are free-form. Integers are accepted where the default is a
    float; a float where the default is an integer is refused (``expected an integer, got 2.5``).
    """
    open_sections = tuple(open_sections)
    for key, value in overrides.items():
        path = f"{prefix}{key}"
        if path in open_sections:
            if not isinstance(value, Mapping):
                raise OverrideError(path, f"expected a mapping, got {_type_name(value)}")
            continue
        if key not in defaults:
            known = ", ".join(sorted(map(str, defaults))) or "none"
            raise OverrideError(path, f"unknown key (known here: {known})")
        default = defaults[key]
        if isinstance(default, Mapping):
            if not isinstance(value, Mapping):
                raise OverrideError(path, f"expected a mapping, got {_describe(value)}")
            check_overrides(default, value, open_sections, prefix=f"{path}.")
            continue
        if not _fits(default, value):
            expected = "an integer" if isinstance(default, int) and not isinstance(default, bool) else None
            raise OverrideError(path, f"expected {expected or _type_name(default)}, got {_describe(value)}")


@dataclass(frozen=True)
class Range:
    """The allowed values of one config key: an interval (numbers) or a set of choices (any YAML scalar).

    Written in a paper's ``RANGES`` dict (dotted key -> spec) as interval notation, ``"[1, inf)"`` (>= 1),
    ``"(0, inf)"`` (> 0), ``"[0, 1]"`` (a probability), ``"(0, 1)"`` ... or as a list/tuple of allowed values,
    ``("proposed", "kinematic", "direct")``. See :func:`parse_range`.
    """

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    choices: tuple[Any, ...] | None = None

    def problem(self, value: Any) -> str | None:
        """None if ``value`` is allowed (null always is: it unsets), else the reason, e.g. ``must be >= 1``."""
        if value is None:
            return None
        if self.choices is not None:
            return None if value in self.choices else "must be one of " + ", ".join(map(repr, self.choices))
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return None  # a wrong type is check_overrides' business
        low_ok = value > self.low if self.low_open else value >= self.low
        high_ok = value < self.high if self.high_open else value <= self.high
        if low_ok and high_ok and not math.isnan(value):
            return None
        if self.high == math.inf:
            return f"must be {'>' if self.low_open else '>='} {self.low:g}"
        if self.low == -math.inf:
            return f"must be {'<' if self.high_open else '<='} {self.high:g}"
        return f"must be in {str(self)}"

    def __str__(self) -> str:
        if self.choices is not None:
            return "{" + ", ".join(map(repr, self.choices)) + "}"
        return f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"


_INTERVAL = re.compile(r"^\s*([\[(])\s*([^,\s]+)\s*,\s*([^,\s\])]+)\s*([\])])\s*$")


def parse_range(spec: Any) -> Range:
    """``"[1, inf)"`` -> ``Range(1, inf, high_open=True)``; a list/tuple -> choices. ValueError if malformed."""
    if isinstance(spec, Range):
        return spec
    if isinstance(spec, (list, tuple, set, frozenset)):
        return Range(choices=tuple(spec))
    match = _INTERVAL.match(spec) if isinstance(spec, str) else None
    if not match:
        raise ValueError(f"range {spec!r}: expected interval notation such as '[1, inf)' or a tuple of choices")
    low, high = float(match.group(2)), float(match.group(3))
    if not low <= high:
        raise ValueError(f"range {spec!r}: the lower bound exceeds the upper one")
    return Range(low, high, match.group(1) == "(", match.group(4) == ")")


def check_ranges(config: Mapping[str, Any], ranges: Mapping[str, Any]) -> None:
    """Raise :class:`OverrideError` if a value of ``config`` (nested or dotted) is outside its range.

    ``ranges`` maps dotted keys (``"train.steps"``) to :class:`Range` objects or their notation (see
    :func:`parse_range`); keys without a range are free. Works on a full config as well as on overrides.
    """
    if not ranges:
        return
    parsed = {key: parse_range(spec) for key, spec in ranges.items()}
    for key, value in flatten(config).items():
        rng = parsed.get(key)
        reason = rng.problem(value) if rng is not None else None
        if reason:
            raise OverrideError(key, f"{reason}, got {_describe(value)}")


def _describe(value: Any) -> str:
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, (Mapping, list)):
        return _type_name(value)
    return repr(value) if not isinstance(value, bool) else str(value).lower()


#: Limits of :func:`load_yaml`: a spec is a few hundred nodes deep-copied, merged and hashed, so anything near
#: these limits is an attack or an accident, refused with one line before it can hang or exhaust the stack.
MAX_YAML_DEPTH = 64  # nested mappings/sequences
MAX_ALIAS_EXPANSION = 10_000  # nodes that aliases add when the document is expanded (a "billion laughs" bomb)


def yaml_loader():
    """A hardened YAML 1.2-style safe loader.

    * only ``true``/``false`` are booleans (``yes``, ``no``, ``on``, ``off`` stay strings, so that ``dissim: yes``
      is reported as the string it looks like), and ``1e-4`` is a float;
    * a key written twice in one mapping is an error naming the key (PyYAML silently keeps the last one);
    * nesting deeper than :data:`MAX_YAML_DEPTH` is an error (PyYAML's composer would raise RecursionError);
    * aliases may add at most :data:`MAX_ALIAS_EXPANSION` nodes to the expanded document, and may not refer to
      themselves (PyYAML builds shared objects, but every later merge, deep copy or hash expands them).

    Errors are :class:`yaml.MarkedYAMLError` subclasses with a ``problem`` and a ``problem_mark`` (line, column).
    """
    import yaml
    from yaml.composer import ComposerError
    from yaml.constructor import ConstructorError
    from yaml.nodes import MappingNode, ScalarNode, SequenceNode

    class Loader(yaml.SafeLoader):
        _depth = 0

        def compose_node(self, parent, index):
            if self.check_event(yaml.MappingStartEvent, yaml.SequenceStartEvent):
                if self._depth >= MAX_YAML_DEPTH:
                    mark = self.peek_event().start_mark
                    raise ComposerError(None, None, f"nesting deeper than {MAX_YAML_DEPTH} levels", mark)
            self._depth += 1
            try:
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1

        def compose_document(self):
            node = super().compose_document()
            _check_expansion(node)
            return node

        def construct_mapping(self, node, deep=False):
            if isinstance(node, MappingNode):
                seen: set = set()
                for key_node, _ in node.value:
                    if key_node.tag == "tag:yaml.org,2002:merge" or not isinstance(key_node, ScalarNode):
                        continue  # merge keys (<<) may repeat keys; complex keys are refused by SafeConstructor
                    key = self.construct_object(key_node, deep=True)
                    if key in seen:
                        raise ConstructorError(
                            "while constructing a mapping",
                            node.start_mark,
                            f"duplicate key {key!r}",
                            key_node.start_mark,
                        )
                    seen.add(key)
            return super().construct_mapping(node, deep=deep)

    def _check_expansion(root) -> None:
        sizes: dict[int, int] = {}
        active: set[int] = set()
        literal: set[int] = set()

        def size(node) -> int:  # nodes of the fully expanded tree below ``node`` (recursion: depth is capped)
            key = id(node)
            if key in sizes:
                return sizes[key]
            if key in active:
                raise ComposerError(None, None, "an alias refers to the node that contains it", node.start_mark)
            literal.add(key)
            if isinstance(node, (SequenceNode, MappingNode)):
                active.add(key)
                children = node.value if isinstance(node, SequenceNode) else [n for kv in node.value for n in kv]
                total = 1
                for child in children:
                    total += size(child)
                    if total > MAX_ALIAS_EXPANSION + 100_000:
                        break  # already hopeless: stop counting
                active.discard(key)
            else:
                total = 1
            sizes[key] = total
            return total

        if root is None:
            return
        expanded = size(root)
        if expanded - len(literal) > MAX_ALIAS_EXPANSION:
            raise ComposerError(
                None,
                None,
                f"aliases expand the document by more than {MAX_ALIAS_EXPANSION} nodes (an alias bomb?)",
                root.start_mark,
            )

    Loader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
    for first in list(Loader.yaml_implicit_resolvers):
        Loader.yaml_implicit_resolvers[first] = [
            (tag, rx) for tag, rx in Loader.yaml_implicit_resolvers[first] if tag != "tag:yaml.org,2002:bool"
        ]
    Loader.add_implicit_resolver(
        "tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF")
    )
    float_re = re.compile(r"^[-+]?(?:\d[\d_]*)?(?:\.\d*)?(?:[eE][-+]?\d+)$|^[-+]?\d[\d_]*\.\d*$|^[-+]?\.\d+$")
    Loader.add_implicit_resolver("tag:yaml.org,2002:float", float_re, list("-+0123456789."))
    return Loader


_LOADER = None


def load_yaml(text: str) -> Any:
    """Parse one YAML document with :func:`yaml_loader` (raises ``yaml.YAMLError`` on any problem)."""
    import yaml

    global _LOADER
    if _LOADER is None:
        _LOADER = yaml_loader()
    return yaml.load(text, Loader=_LOADER)  # noqa: S506 - a SafeLoader subclass


def parse_set(item: str) -> dict[str, Any]:
    """Parse one ``--set key=value`` (value in YAML syntax: ``1e-4``, ``true``, ``[1, 2]``, ``gpu``)."""
    import yaml

    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise OverrideError(item, "expected key=value")
    try:
        value = load_yaml(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return expand_dotted({key: value})


def flatten(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (lists stay values)."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            out.update(flatten(value, prefix=f"{path}."))
        else:
            out[path] = value
    return out


def canonical_json(obj: Any) -> str:
    """Deterministic JSON (sorted keys, no whitespace): the input of every hash in the project."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def stable_hash(obj: Any, length: int = 16) -> str:
    """Short sha256 of :func:`canonical_json` of ``obj``."""
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()[:length]
