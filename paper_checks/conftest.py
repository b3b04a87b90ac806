"""A readable summary of the paper's claims at the end of ``pytest paper_checks/``.

When every collected test lies in ``paper_checks/`` (or ``--claims`` is given),
the terminal summary lists each check as a sentence, grouped by file, with
its outcome.  Checks of an erratum pass because the violation exists; their
files are tagged so a reader does not mistake them for confirmations.
``paper_checks/CLAIMS.md`` maps each check to the paper's location and label.
"""

from __future__ import annotations

from pathlib import Path

import pytest

_HERE = Path(__file__).parent
_OUTCOMES: dict[str, dict[str, str]] = {}


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--claims",
        action="store_true",
        help="print the paper-claims summary even when other tests ran too",
    )


def _sentence(name: str) -> str:
    return name.removeprefix("test_").replace("_", " ")


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    path, _, func = report.nodeid.partition("::")
    if not path.startswith("paper_checks/"):
        return
    func = func.split("[")[0]
    if report.when == "call" or report.outcome != "passed":
        outcomes = _OUTCOMES.setdefault(path, {})
        if outcomes.get(func) != "FAILED":  # a parametrized test fails if any case fails
            outcomes[func] = report.outcome.upper()


def pytest_terminal_summary(terminalreporter, exitstatus, config: pytest.Config) -> None:
    items = getattr(terminalreporter, "_session", None)
    collected = [i.nodeid for i in getattr(items, "items", [])] if items else []
    only_paper = collected and all(n.startswith("paper_checks/") for n in collected)
    if not _OUTCOMES or not (only_paper or config.getoption("--claims")):
        return
    terminalreporter.section("claims of the paper (index: paper_checks/CLAIMS.md)")
    for path in sorted(_OUTCOMES):
        stem = Path(path).stem
        tag = "  [erratum: passes because the violation exists]" if "erratum" in stem else ""
        terminalreporter.write_line(f"{_sentence(stem)}{tag}")
        for func, outcome in _OUTCOMES[path].items():
            mark = "ok  " if outcome == "PASSED" else outcome
            terminalreporter.write_line(f"    {mark} {_sentence(func)}")
