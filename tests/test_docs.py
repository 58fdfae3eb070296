"""The experiments' README stays a reference: short rows, every experiment and config listed.

- no table row of ``experiments/README.md`` is longer than 600 characters (the
  measurements and their history live in the ``papers/`` note a row links);
- every ``experiments/<name>.py`` has a row (its name in backticks in the first
  cell), and every ``configs/<name>.toml`` is named in the file;
- every ``papers/`` note that the file links exists.

Pure text checks: no JAX, well under a second.
"""

import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.single_pass

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "experiments" / "README.md"
MAX_ROW = 600


def _text():
    return README.read_text(encoding="utf-8")


def _table_rows(text):
    return [line for line in text.splitlines() if line.lstrip().startswith("|")]


def _first_cells(text):
    out = set()
    for line in _table_rows(text):
        cells = line.strip().strip("|").split("|")
        out.update(re.findall(r"`([A-Za-z0-9_]+)`", cells[0]))
    return out


def test_no_row_over_600_characters():
    long = [(len(r), r[:60]) for r in _table_rows(_text()) if len(r) > MAX_ROW]
    assert not long, f"rows over {MAX_ROW} characters: {long}"


def test_every_experiment_has_a_row():
    names = {p.stem for p in (ROOT / "experiments").glob("*.py") if not p.stem.startswith("_")}
    missing = sorted(names - _first_cells(_text()))
    assert not missing, f"experiments without a row in experiments/README.md: {missing}"


def test_every_config_is_mentioned():
    text = _text()
    missing = sorted(p.name for p in (ROOT / "configs").glob("*.toml") if f"configs/{p.name}" not in text)
    assert not missing, f"configs not named in experiments/README.md: {missing}"


def test_linked_notes_exist():
    text = _text()
    links = set(re.findall(r"\]\((\.\./papers/[^)#\s]+)", text))
    links |= {f"../{m}" for m in re.findall(r"`(papers/[^`\s]+\.md)`", text)}
    missing = sorted(link for link in links if not (README.parent / link).resolve().is_file())
    assert links and not missing, f"linked notes missing: {missing}"


def test_checker_sees_the_table():
    """The row parser is live: it finds the table and its experiments."""
    text = _text()
    assert len(_table_rows(text)) > 20
    assert {"paper_cup", "hello", "extremes"} <= _first_cells(text)
