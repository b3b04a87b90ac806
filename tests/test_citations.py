"""Every reference in the repository resolves from a clone.

The text files of the repository (``*.py``, ``*.md``, ``*.toml``, ``*.cfg``,
``*.txt`` outside hidden, cache, build and run directories) cite five kinds of
things, and each must exist in a file of the repository:

* the paper's LaTeX labels (``eq:practical_value``, ``table:app1``, ...): in
  ``docs/paper-labels.txt`` (the paper itself is not in the repository);
* decisions ``D-nn``: an entry ``**D-nn ...`` of ``docs/decisions.md`` (the
  paper's open choices) or ``docs/engineering.md`` (how the reference is
  built), and in exactly one of them;
* errata ``E1``..``E15`` (also written ``E-01``): a heading of ``docs/errata.md``;
* ``derivations X`` (a section ``1.4``, an item ``1.4 item 7``, an id ``G10``,
  ``E13``, ``R1``; lists such as ``1.1, 3.4, E1``): a unit of ``docs/derivations.md``;
* and nothing cites the external spec document that derivations.md replaced.

The code objects (``vm3ac_ref.losses.actor_loss``) and the files
(``paper_checks/test_log_q_is_mse.py``) that derivations.md names must exist too,
so a refactoring that moves them has to move the text with them.

The parsing is plain regular expressions; each test names the file and line of
every citation it cannot resolve.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from tests.test_claims_index import _resolves

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SUFFIXES = {".py", ".md", ".toml", ".cfg", ".txt"}
SKIP_DIR = re.compile(r"^(\..*|__pycache__|.*\.egg-info|build|dist|runs)$")

LABEL = re.compile(r"\b(?:eq|table|fig|sec|subsec|alg):[A-Za-z][\w-]*")
DECISION = re.compile(r"\bD-(\d{2,3})\b")
DECISION_ENTRY = re.compile(r"^\*\*D-(\d{2,3}) ", re.MULTILINE)
ERRATUM = re.compile(r"\bE-?(\d{1,2})\b")
ERRATUM_HEADING = re.compile(r"^## E(\d+) ", re.MULTILINE)

# derivations X: the grammar of a citation (a line break, with a comment marker
# in code, may fall anywhere inside it).
GAP = r"(?:[ \t]|\n[ \t]*(?:#[ \t]*)?)"
SEC_WORD = r"(?:Sec\.|Sections?|§)"
NUMS = r"\d+(?:" + GAP + r"*(?:-|,|and)" + GAP + r"*\d+)*"
UNIT = (
    r"(?:\d\.\d\.\d+"  # the dotted form 1.5.7: read, and reported (write 1.5 item 7)
    r"|[GER]\d+(?:" + GAP + r"*-" + GAP + r"*[GER]?\d+)?"  # G10, G7-G8, E13, R1
    r"|\d(?:\.\d)?(?:-\d(?:\.\d)?)?"  # a section, a subsection, a range 0-1
    r"(?:,?" + GAP + r"+items?" + GAP + r"+" + NUMS + r")?)"  # item 7, items 8-9, items 4 and 7
    r"(?![\w.]*\d)"  # not the start of a longer number
)
SEP = r"(?:" + GAP + r"*," + GAP + r"*(?:and" + GAP + r"+)?|" + GAP + r"+and" + GAP + r"+)"
HEAD = rf"(?:{SEC_WORD}{GAP}*)?"  # an optional "Sec." before a unit
REF = rf"{HEAD}{UNIT}(?:{SEP}{HEAD}{UNIT})*"
DERIVATIONS = re.compile(r"\b[Dd]erivations(?:\.md`?)?" + GAP + r"+(" + REF + r")")

# The replaced document and its old citation form, spelled in pieces so that
# this file does not match itself.
OLD_DOC = re.compile("math_" + "no" + "tes")
OLD_CITE = re.compile(r"\b[Nn]" + "otes" + GAP + r"+" + REF)


def _files() -> list[Path]:
    """The repository's text files, sorted (hidden, cache, build and run directories pruned)."""
    out = []
    for top, dirs, names in os.walk(ROOT):
        dirs[:] = [d for d in dirs if not SKIP_DIR.match(d)]
        out += [Path(top) / n for n in names if Path(n).suffix in SUFFIXES]
    return sorted(out)


def _where(path: Path, text: str, pos: int) -> str:
    return f"{path.relative_to(ROOT).as_posix()}:{text.count(chr(10), 0, pos) + 1}"


def _citations(pattern: re.Pattern, skip: tuple[str, ...] = ()):
    """``(where, match)`` of every match of ``pattern`` outside the files ``skip``."""
    for path in _files():
        if path.relative_to(ROOT).as_posix() in skip:
            continue
        text = path.read_text(encoding="utf-8")
        for m in pattern.finditer(text):
            yield _where(path, text, m.start()), m


def units_of_ref(ref: str) -> list[str]:
    """The units a ref names: ``"1.4 item 7"``, ``"3.3"``, ``"G10"`` (ranges expanded)."""
    ref = re.sub(SEC_WORD, " ", re.sub(r"[ \t]*\n[ \t]*(?:#[ \t]*)?", " ", ref))
    out = []
    for unit in re.finditer(UNIT, ref):
        part = unit.group(0)
        if m := re.fullmatch(r"([GER])(\d+)\s*-\s*[GER]?(\d+)", part):
            out += [f"{m.group(1)}{k}" for k in range(int(m.group(2)), int(m.group(3)) + 1)]
        elif m := re.fullmatch(r"(\d\.\d),?\s+items?\s+(.+)", part):
            for piece in re.split(r"\s*(?:,|and)\s*", m.group(2)):
                lo, _, hi = piece.partition("-")
                out += [f"{m.group(1)} item {k}" for k in range(int(lo), int(hi or lo) + 1)]
        elif m := re.fullmatch(r"(\d)-(\d)", part):
            out += [str(k) for k in range(int(m.group(1)), int(m.group(2)) + 1)]
        else:
            out.append(part)  # a section, a subsection, or one G/E/R id
    return out


def derivation_units() -> set[str]:
    """Every citable unit of docs/derivations.md: headings, bold items, E/R/G ids."""
    units: set[str] = set()
    sub = None
    for line in (DOCS / "derivations.md").read_text(encoding="utf-8").splitlines():
        if m := re.match(r"^## (\d)\. ", line):
            units.add(m.group(1))
            sub = None
        elif m := re.match(r"^### (\d\.\d) ", line):
            units.add(m.group(1))
            sub = m.group(1)
        units.update(f"{sub} item {k}" for k in re.findall(r"\*\*item (\d+)\.", line))
        if m := re.match(r"^- \*\*([ER]\d+)\.", line):
            units.add(m.group(1))
        if m := re.match(r"^\| (G\d+) \|", line):
            units.add(m.group(1))
    return units


def test_ref_grammar_reads_every_citation_form():
    cases = {
        "1.4 item 7": ["1.4 item 7"],
        "Sec. 3.3, items 1-4": [f"3.3 item {k}" for k in range(1, 5)],
        "1.4 item 3, 1.5 items 4 and 7": ["1.4 item 3", "1.5 item 4", "1.5 item 7"],
        "Sec. 5, G6-G8, G16": ["5", "G6", "G7", "G8", "G16"],
        "1.1, 3.4, E1": ["1.1", "3.4", "E1"],
        "Sec. 6 and G7": ["6", "G7"],
        "Sections 0-1": ["0", "1"],
        "1.4 item\n    # 1": ["1.4 item 1"],
    }
    for ref, expected in cases.items():
        m = DERIVATIONS.match("derivations " + ref)
        assert m and m.group(1) == ref, f"{ref!r}: the citation grammar read {m and m.group(1)!r}"
        assert units_of_ref(m.group(1)) == expected, f"{ref!r}: {units_of_ref(m.group(1))}"
    # A citation ends where the list of units ends.
    assert DERIVATIONS.match("derivations 1.4 item 2, D-67").group(1) == "1.4 item 2"
    assert DERIVATIONS.match("derivations 3.7, 0.731").group(1) == "3.7"


def test_derivations_defines_every_section_and_the_numbered_units():
    units = derivation_units()
    expected = {str(k) for k in range(8)} | {"1.1", "1.4", "1.5", "3.3", "3.7", "4.2"}
    expected |= {"1.4 item 10", "1.5 item 9", "3.3 item 5", "3.5 item 6", "G16", "E15", "R5"}
    assert expected <= units, f"derivations.md lacks {sorted(expected - units)}"


def test_every_cited_derivations_unit_exists():
    units = derivation_units()
    missing = [
        f"{where}: {m.group(0)!r} names {unit!r}"
        for where, m in _citations(DERIVATIONS)
        for unit in units_of_ref(m.group(1))
        if unit not in units
    ]
    assert not missing, "citations of units docs/derivations.md does not define:\n" + "\n".join(
        missing
    )


def test_derivations_names_only_existing_code_and_files():
    text = (DOCS / "derivations.md").read_text(encoding="utf-8")
    objects = set(re.findall(r"`((?:vm3ac_ref|tabular)\.[\w.]+)`", text))
    assert len(objects) >= 20, f"expected the code map of derivations.md, found {sorted(objects)}"
    missing = sorted(name for name in objects if not _resolves(name))
    assert not missing, f"docs/derivations.md names objects that do not exist: {missing}"
    files = set(re.findall(r"`((?:paper_checks|tests|docs|vm3ac_ref|tabular)/[\w/.-]+)`", text))
    absent = sorted(f for f in files if "*" not in f and not (ROOT / f).exists())
    assert not absent, f"docs/derivations.md names files that do not exist: {absent}"


def test_every_cited_paper_label_is_a_label_of_the_paper():
    listed = set()
    for line in (DOCS / "paper-labels.txt").read_text(encoding="utf-8").splitlines():
        if line and not line.startswith("#"):
            listed.add(line.split("\t")[0])
    assert {"eq:practical_value", "eq:loss_actor_va", "table:app1"} <= listed
    missing = [
        f"{where}: {m.group(0)}"
        for where, m in _citations(LABEL, skip=("docs/paper-labels.txt",))
        if m.group(0) not in listed
    ]
    assert not missing, "labels that are not in docs/paper-labels.txt:\n" + "\n".join(missing)


def test_every_decision_number_is_defined_once_and_every_cited_one_exists():
    defined: dict[int, list[str]] = {}
    for name in ("decisions.md", "engineering.md"):
        for m in DECISION_ENTRY.finditer((DOCS / name).read_text(encoding="utf-8")):
            defined.setdefault(int(m.group(1)), []).append(name)
    twice = {f"D-{n:02d}": files for n, files in sorted(defined.items()) if len(files) > 1}
    assert not twice, f"decision numbers defined more than once: {twice}"
    missing = [
        f"{where}: {m.group(0)}"
        for where, m in _citations(DECISION)
        if int(m.group(1)) not in defined
    ]
    assert not missing, (
        "decisions cited but defined in neither docs/decisions.md nor docs/engineering.md:\n"
        + "\n".join(missing)
    )


def _index_and_sections(text: str) -> tuple[dict[str, set[int]], dict[str, set[int]]]:
    """The "Sections" list of a decisions file (title -> numbers, ranges expanded) and
    the entries under each ``## `` heading."""
    index: dict[str, set[int]] = {}
    for ids, title in re.findall(r"^- ((?:D-\d+(?:\.\.D-\d+)?(?:, )?)+): (.+)$", text, re.M):
        nums = set()
        for lo, hi in re.findall(r"D-(\d+)(?:\.\.D-(\d+))?", ids):
            nums.update(range(int(lo), int(hi or lo) + 1))
        index[title] = nums
    sections: dict[str, set[int]] = {}
    for block in re.split(r"^## ", text, flags=re.M)[1:]:
        title, _, body = block.partition("\n")
        if entries := {int(n) for n in DECISION_ENTRY.findall(body)}:
            sections[title] = entries
    return index, sections


def test_the_section_index_of_each_decisions_file_lists_its_entries():
    for name in ("decisions.md", "engineering.md"):
        index, sections = _index_and_sections((DOCS / name).read_text(encoding="utf-8"))
        assert index == sections, (
            f"docs/{name}: the Sections list does not match the entries; "
            f"listed {index}, entries {sections}"
        )


def test_every_cited_erratum_exists():
    text = (DOCS / "errata.md").read_text(encoding="utf-8")
    defined = {int(n) for n in ERRATUM_HEADING.findall(text)}
    assert defined == set(range(1, len(defined) + 1)), f"errata headings: {sorted(defined)}"
    missing = [
        f"{where}: {m.group(0)}"
        for where, m in _citations(ERRATUM, skip=("ruff.toml",))
        if int(m.group(1)) not in defined
    ]
    assert not missing, "errata cited but not in docs/errata.md:\n" + "\n".join(missing)


def test_nothing_cites_the_replaced_spec_document():
    # The equations are cited from docs/derivations.md, which is in the repository.
    left = [f"{where}: {m.group(0)!r}" for where, m in _citations(OLD_DOC)]
    left += [f"{where}: {m.group(0)!r}" for where, m in _citations(OLD_CITE)]
    assert not left, "citations of the replaced document (cite docs/derivations.md):\n" + "\n".join(
        left
    )
