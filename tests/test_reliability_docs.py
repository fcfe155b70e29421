"""docs/reliability.md names a test for every case: each must be defined in its file."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "reliability.md"


def _rows() -> list[list[str]]:
    rows = []
    for line in DOC.read_text(encoding="utf-8").splitlines():
        if line.startswith("| ") and not line.startswith("| case ") and "---" not in line:
            rows.append([cell.strip() for cell in line.strip("|").split(" | ")])
    return rows


def test_every_row_has_a_case_a_behaviour_and_tests() -> None:
    rows = _rows()
    assert len(rows) >= 60
    for row in rows:
        assert len(row) == 3, row
        case, behaviour, tests = row
        assert case, row
        assert behaviour, row
        assert re.fullmatch(r"(`[\w/]+\.py::\w+`)(, `[\w/]+\.py::\w+`)*", tests), row


def test_every_test_named_exists() -> None:
    named = {ref for row in _rows() for ref in re.findall(r"`([\w/]+\.py)::(\w+)`", row[2])}
    missing = []
    for path, name in sorted(named):
        source = (ROOT / "tests" / path).read_text(encoding="utf-8")
        if not re.search(rf"^def {name}\(", source, re.MULTILINE):
            missing.append(f"{path}::{name}")
    assert not missing, missing
