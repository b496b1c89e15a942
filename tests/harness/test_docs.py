"""The README, tox.ini and the committed tables agree with the specs: nothing named that does not exist."""

from __future__ import annotations

import configparser
import json
import re
from pathlib import Path

from hands.harness.spec import available_specs

REPO = Path(__file__).resolve().parents[2]
SPECS = set(available_specs(REPO / "experiments"))
TABLE_ID = r"(?:\d+\.\d+|[A-Z]\.\d+)"


def _tox() -> configparser.ConfigParser:
    cfg = configparser.ConfigParser(interpolation=None)
    cfg.read(REPO / "tox.ini")
    return cfg


def test_every_tox_table_env_has_a_spec_and_vice_versa():
    cfg = _tox()
    labels = {}
    for line in cfg["tox"]["labels"].splitlines():
        if "=" in line:
            name, _, envs = line.partition("=")
            labels[name.strip()] = [e.strip() for e in envs.split(",") if e.strip()]
    assert {e.removeprefix("table-") for e in labels["tables"]} == SPECS
    factor_sections = [s for s in cfg.sections() if s.startswith("testenv:table-")]
    assert len(factor_sections) == 1, factor_sections
    factors = re.fullmatch(r"testenv:table-\{(.+)\}", factor_sections[0]).group(1).split(",")
    assert set(factors) == SPECS
    commands = dict(
        line.strip().split(": ", 1) for line in cfg[factor_sections[0]]["commands"].splitlines() if line.strip()
    )
    assert set(commands) == SPECS
    for table, command in commands.items():
        assert command == f"hands reproduce {table} --profile full {{posargs}}"


def test_readme_names_only_tables_that_exist():
    readme = (REPO / "README.md").read_text()
    named = set(re.findall(rf"tox -e table-({TABLE_ID})", readme))
    named |= set(re.findall(rf"hands reproduce ({TABLE_ID})", readme))
    assert named and named <= SPECS, named - SPECS
    tables_section = readme.split("## Tables\n", 1)[1].split("\n## ", 1)[0]
    listed = set(re.findall(rf"^\| ({TABLE_ID}) \|", tables_section, re.M))
    assert listed == SPECS


def test_readme_states_the_committed_tables_scores():
    """The README's block on the committed tables matches tables/*.json (update it when the tables change)."""
    readme = (REPO / "README.md").read_text()
    block = readme.split("<!-- committed-tables: begin", 1)[1].split("<!-- committed-tables: end -->", 1)[0]
    stated = {
        m[0]: (m[1], int(m[2]), m[3])
        for m in re.findall(rf"^\| ({TABLE_ID}) \| (\w+) \| (\d+) \| (\d+/\d+) \|$", block, re.M)
    }
    committed = {}
    for path in sorted((REPO / "tables").glob("table-*.json")):
        data = json.loads(path.read_text())
        committed[data["table"]] = (data["profile"], len(data["seeds"]), data["score"])
    assert stated == committed


def test_committed_tables_have_no_absolute_paths_and_their_images_exist():
    for md in sorted((REPO / "tables").glob("table-*.md")):
        text = md.read_text()
        assert not re.search(r"/(?:home|root|work|tmp|Users|mnt|var|private)/", text), md.name
        for name in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text):
            assert (md.parent / name).is_file(), (md.name, name)
