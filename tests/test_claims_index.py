"""``paper_checks/CLAIMS.md`` and ``docs/reading-the-paper.md`` cannot drift from the code.

Every test id the index names must exist (a top-level ``test_*`` function of
the named file, found by parsing it with ``ast``, so nothing is collected),
every test function of ``paper_checks/`` must be named by some row, and every
row must carry a known status and, unless it is "not checked", the evidence
for it.  The reading guide may name only test ids and ``module.function``
objects that exist.
"""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CLAIMS = ROOT / "paper_checks" / "CLAIMS.md"
GUIDE = ROOT / "docs" / "reading-the-paper.md"
DOTTED = re.compile(r"`((?:vm3ac_ref|tabular)\.[\w.]+)`")
TEST_ID = re.compile(r"`((?:paper_checks|tests)/[\w/]+\.py)::(\w+)`")
ROW = re.compile(r"^\| (C\d{2}) \|")
CELL_SPLIT = re.compile(r"(?<!\\)\|")  # a Markdown cell boundary: an unescaped pipe
STATUSES = ("exact", "numerical", "approximate", "fails as written", "not checked")
N_COLUMNS = 6  # number, location, claim, test ids, tolerance, status


def _test_functions(path: Path) -> set[str]:
    """Names of the top-level ``test_*`` functions of a Python file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return {
        node.name
        for node in tree.body
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name.startswith("test")
    }


def _rows() -> list[list[str]]:
    """The claim rows of the table, each as its stripped cells."""
    rows = []
    for line in CLAIMS.read_text(encoding="utf-8").splitlines():
        if ROW.match(line):
            rows.append([c.strip() for c in CELL_SPLIT.split(line.strip())[1:-1]])
    return rows


def _listed_ids(doc: Path = CLAIMS) -> set[tuple[str, str]]:
    return set(TEST_ID.findall(doc.read_text(encoding="utf-8")))


def _missing_ids(doc: Path) -> list[str]:
    return [
        f"{path}::{name}"
        for path, name in sorted(_listed_ids(doc))
        if not (ROOT / path).is_file() or name not in _test_functions(ROOT / path)
    ]


def _resolves(dotted: str) -> bool:
    """Whether ``package.module.attr...`` names an importable object."""
    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        for attr in parts[k:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def test_every_listed_test_id_exists():
    missing = _missing_ids(CLAIMS)
    assert not missing, f"CLAIMS.md names test ids that do not exist: {missing}"


def test_every_paper_check_is_listed():
    listed = _listed_ids()
    unlisted = [
        f"{path.relative_to(ROOT).as_posix()}::{name}"
        for path in sorted((ROOT / "paper_checks").glob("test_*.py"))
        for name in sorted(_test_functions(path))
        if (path.relative_to(ROOT).as_posix(), name) not in listed
    ]
    assert not unlisted, f"paper_checks tests missing from CLAIMS.md: {unlisted}"


def test_every_claim_row_has_a_known_status_and_its_evidence():
    rows = _rows()
    assert len(rows) >= 40, f"expected the full claim table, parsed {len(rows)} rows"
    for cells in rows:
        assert len(cells) == N_COLUMNS, f"row {cells[0]}: expected {N_COLUMNS} cells, got {cells}"
        number, _, claim, ids, _, status = cells
        assert claim, f"row {number}: empty claim"
        assert status.startswith(STATUSES), f"row {number}: unknown status {status!r}"
        if status.startswith("not checked"):
            assert "(" in status, f"row {number}: 'not checked' needs its reason in parentheses"
        else:
            assert TEST_ID.search(ids), f"row {number}: status {status!r} without a test id"


def test_claim_numbers_are_unique_and_consecutive():
    numbers = [int(cells[0][1:]) for cells in _rows()]
    assert numbers == list(range(1, len(numbers) + 1)), f"claim numbers: {numbers}"


def test_reading_guide_names_only_existing_checks_and_functions():
    text = GUIDE.read_text(encoding="utf-8")
    missing = _missing_ids(GUIDE)
    assert not missing, f"reading-the-paper.md names test ids that do not exist: {missing}"
    unresolved = sorted(name for name in set(DOTTED.findall(text)) if not _resolves(name))
    assert not unresolved, f"reading-the-paper.md names objects that do not exist: {unresolved}"
