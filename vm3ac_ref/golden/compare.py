"""Comparing a candidate trace with the reference (docs/golden-format.md Sec. 8; D-133, D-134).

NumPy only (through :mod:`vm3ac_ref.golden.format`): a porter's ``compare``
imports nothing of the algorithms.  The reference's manifest and tensors are
verified first (checksums); a candidate manifest, when present, must agree
with the reference's in every field but provenance, and with its own tensors'
checksums (D-190).  Then the structure (missing, extra, shape, dtype) and the
values, tensor by tensor in the reference's order; the report names the first
tensor beyond tolerance.  Comparing nothing is an error.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from vm3ac_ref.golden.format import (
    EXIT_MISMATCH,
    EXIT_OK,
    EXIT_STRUCTURE,
    SCALED_DTYPES,
    TOLERANCES,
    read_arrays,
    read_manifest,
    tensor_sha256,
    tolerance_for,
    trace_paths,
)

# Manifest fields a candidate may write differently: who wrote it and how.
PROVENANCE = ("package_version", "command")


@dataclass(frozen=True)
class TensorCheck:
    """The comparison of one tensor (docs/golden-format.md, "Compare").

    ``worst`` is the element with the largest ``|c - r| / (atol + rtol |r|)``;
    ``abs_err``/``rel_err`` are its errors, ``max_abs``/``max_rel`` the
    tensor's largest (``rel = |c - r| / |r|``, inf where ``r = 0 != c``).
    """

    name: str
    kind: str
    step: int | None
    dims: tuple[str, ...]
    shape: tuple[int, ...]
    dtype: str
    rtol: float
    atol: float
    n_bad: int
    worst: tuple[int, ...]
    ref_value: float
    cand_value: float
    abs_err: float
    rel_err: float
    max_abs: float
    max_rel: float
    usage: float

    @property
    def ok(self) -> bool:
        """Whether every element is within tolerance."""
        return self.n_bad == 0


@dataclass
class Comparison:
    """Structural errors (missing, extra, shape, dtype, manifest), per-tensor checks, in order."""

    reference: str
    candidate: str
    n_agents: int
    structure: list[str]
    checks: list[TensorCheck]

    @property
    def first(self) -> TensorCheck | None:
        """The first tensor beyond tolerance, in the reference's order."""
        return next((c for c in self.checks if not c.ok), None)

    @property
    def exit_status(self) -> int:
        """0 all match; 1 some value beyond tolerance; 2 a structural error (D-133)."""
        if self.structure:
            return EXIT_STRUCTURE
        return EXIT_OK if self.first is None else EXIT_MISMATCH


def _errors(r: np.ndarray, c: np.ndarray, rtol: float, atol: float):
    """Elementwise ``|c - r|``, ``|c - r| / |r|`` and ``|c - r| / (atol + rtol |r|)``, float64."""
    r64, c64 = r.astype(np.float64), c.astype(np.float64)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        err = np.abs(c64 - r64)
        same = (r64 == c64) | (np.isnan(r64) & np.isnan(c64))
        err = np.where(same, 0.0, np.where(np.isnan(err), np.inf, err))
        tol = atol + rtol * np.abs(r64)
        usage = np.where(err == 0.0, 0.0, np.where(tol > 0, err / tol, np.inf))
        rel = np.where(err == 0.0, 0.0, err / np.abs(r64))
    return err, rel, usage


def check_tensor(
    name: str, kind: str, step, dims, r: np.ndarray, c: np.ndarray, tol
) -> TensorCheck:
    """Compare one candidate tensor with the reference (same shape and dtype)."""
    rtol, atol = tol
    err, rel, usage = _errors(r, c, rtol, atol)
    bad = usage > 1.0
    worst = np.unravel_index(int(np.argmax(usage)), r.shape) if r.size else ()
    worst = tuple(int(i) for i in worst)
    pick = (lambda a: float(a[worst])) if r.size else (lambda a: 0.0)
    return TensorCheck(
        name, kind, step, tuple(dims), tuple(r.shape), str(r.dtype), rtol, atol,
        int(bad.sum()), worst, pick(r), pick(c), pick(err), pick(rel),
        float(err.max(initial=0.0)), float(rel.max(initial=0.0)), float(usage.max(initial=0.0)),
    )  # fmt: skip


def _in(name: str, select) -> bool:
    """Whether ``name`` matches one of the ``select`` globs (every name if none)."""
    return not select or any(fnmatch.fnmatchcase(name, g) for g in select)


def _describe(entry: dict) -> str:
    """``"dtype (shape)"`` of a manifest entry."""
    return f"{entry['dtype']} {tuple(entry['shape'])}"


def _structure(entries: list[dict], cand: Mapping[str, np.ndarray], select) -> list[str]:
    """Messages for missing and extra tensors, wrong shapes and wrong dtypes (D-133)."""
    known = {e["name"] for e in entries}
    msgs = [f"missing tensor {e['name']} (expected {_describe(e)})" for e in entries
            if e["name"] not in cand]  # fmt: skip
    msgs += [f"extra tensor {n} (not in the reference)" for n in cand
             if _in(n, select) and n not in known]  # fmt: skip
    for e in entries:
        c = cand.get(e["name"])
        if c is None:
            continue
        if list(c.shape) != list(e["shape"]):
            msgs.append(f"wrong shape for {e['name']}: expected {_describe(e)}, got {c.shape}")
        elif str(c.dtype) != e["dtype"]:
            msgs.append(f"wrong dtype for {e['name']}: expected {e['dtype']}, got {c.dtype}")
    return msgs


def _first_difference(ref, cand, path: str) -> str | None:
    """The first path where two JSON values differ (``config.algo.lr``), or None."""
    if isinstance(ref, dict) and isinstance(cand, dict):
        for key in list(ref) + [k for k in cand if k not in ref]:
            if key not in ref or key not in cand:
                return f"{path}.{key}".lstrip(".")
            diff = _first_difference(ref[key], cand[key], f"{path}.{key}")
            if diff is not None:
                return diff
        return None
    if ref != cand or type(ref) is not type(cand):
        return path.lstrip(".") or "(top level)"
    return None


def _at(doc, path: str):
    """The value of ``doc`` at a dotted ``path`` (None where absent)."""
    for part in path.split("."):
        doc = doc.get(part) if isinstance(doc, dict) else None
    return doc


def check_candidate_manifest(ref_man: dict, cand_man: dict, cand, select, where: str) -> list[str]:
    """Structural errors of a candidate manifest (D-190): it must be the reference's.

    Every field but ``PROVENANCE`` and ``tensors`` equals the reference's;
    its tensor entries (within ``select``) list the reference's names, kinds,
    steps, shapes and dtypes in the reference's order, and each ``sha256`` is
    that of the candidate's own tensor (a stale or copied manifest fails).
    """
    skip = (*PROVENANCE, "tensors")
    ref_rest = {k: v for k, v in ref_man.items() if k not in skip}
    cand_rest = {k: v for k, v in cand_man.items() if k not in skip}
    if select:  # only the kinds of the selected tensors must be described
        used = {e["kind"] for e in ref_man["tensors"] if _in(e["name"], select)}
        for rest in (ref_rest, cand_rest):
            rest["kinds"] = {k: v for k, v in rest["kinds"].items() if k in used}
    msgs = []
    diff = _first_difference(ref_rest, cand_rest, "")
    if diff is not None:
        msgs.append(
            f"{where}: field {diff} differs from the reference's "
            f"(reference {_at(ref_rest, diff)!r}, candidate {_at(cand_rest, diff)!r})"
        )
    fields = ("name", "kind", "step", "shape", "dtype")
    ref_entries = [{f: e[f] for f in fields} for e in ref_man["tensors"] if _in(e["name"], select)]
    cand_sel = [e for e in cand_man["tensors"] if _in(e["name"], select)]
    cand_entries = [{f: e[f] for f in fields} for e in cand_sel]
    if cand_entries != ref_entries:
        pairs = enumerate(zip(ref_entries, cand_entries, strict=False))
        bad = next((i for i, (r, c) in pairs if r != c), min(len(ref_entries), len(cand_entries)))
        r = ref_entries[bad] if bad < len(ref_entries) else "nothing"
        c = cand_entries[bad] if bad < len(cand_entries) else "nothing"
        msgs.append(f"{where}: tensor entry {bad} differs from the reference's "
                    f"(reference {r}, candidate {c})")  # fmt: skip
    for e in cand_sel:
        a = cand.get(e["name"])
        if a is None:
            msgs.append(f"{where}: lists tensor {e['name']}, which the candidate .npz lacks")
        elif tensor_sha256(a) != e["sha256"]:
            msgs.append(f"{where}: sha256 of {e['name']} is not that of the candidate's tensor")
    listed = {e["name"] for e in cand_man["tensors"]}
    msgs += [f"{where}: the candidate .npz holds {n}, which the manifest does not list"
             for n in cand if n not in listed and _in(n, select)]  # fmt: skip
    return msgs


def _read_reference(reference) -> tuple[dict, dict[str, np.ndarray]]:
    """Manifest and tensors of the reference, each tensor checked against its SHA-256."""
    man, ref = read_manifest(reference), read_arrays(reference)
    for e in man["tensors"]:
        a = ref.get(e["name"])
        same = a is not None and list(a.shape) == e["shape"] and str(a.dtype) == e["dtype"]
        if not same or tensor_sha256(a) != e["sha256"]:
            raise ValueError(
                f"reference {trace_paths(reference)[0]}: tensor {e['name']} is missing or "
                "differs from its manifest's shape, dtype or checksum (corrupt or edited reference)"
            )
    return man, ref


def _read_candidate(candidate):
    """``(tensors, label, manifest or None)``; a manifest is optional but checked if present."""
    if isinstance(candidate, Mapping):
        return dict(candidate), "<arrays>", None
    npz, js = trace_paths(candidate)
    man = read_manifest(candidate) if js.is_file() else None
    return read_arrays(candidate), str(npz), man


def compare_traces(reference, candidate, overrides=None, select=None) -> Comparison:
    """Compare a candidate trace with the reference, tensor by tensor in order (D-133, D-134).

    ``reference``: a trace path (manifest and ``.npz``, checksums verified).
    ``candidate``: a trace path (its ``.npz`` is required; its manifest is
    optional and, if present, checked against the reference's, D-190) or a
    mapping name -> array.  ``overrides``: pattern -> ``(rtol, atol)``, the
    pattern a dtype name or a kind glob.  ``select``: name globs restricting
    the comparison (e.g. ``["update/*"]``).  Nothing to compare (an empty
    manifest, a glob matching nothing) is a structural error.
    """
    man, ref = _read_reference(reference)
    cand, cand_name, cand_man = _read_candidate(candidate)
    entries = [e for e in man["tensors"] if _in(e["name"], select)]
    structure = []
    if not entries:
        total = len(man["tensors"])
        what = (f"--select {list(select)} matches none of the reference's {total} tensors"
                if select and total else "the reference lists no tensors")  # fmt: skip
        structure.append(f"nothing to compare: {what}")
    if cand_man is not None:
        where = f"candidate manifest {trace_paths(candidate)[1]}"
        structure += check_candidate_manifest(man, cand_man, cand, select, where)
    structure += _structure(entries, cand, select)
    checks, act_dim = [], int(man["dims"].get("act_dim", 1))
    for e in entries:
        c = cand.get(e["name"])
        if c is None or list(c.shape) != list(e["shape"]) or str(c.dtype) != e["dtype"]:
            continue
        tol = tolerance_for(e["kind"], e["dtype"], overrides, e["name"], act_dim)
        dims = man["kinds"][e["kind"]]["dims"]
        checks.append(check_tensor(e["name"], e["kind"], e["step"], dims, ref[e["name"]], c, tol))
    n_agents = int(man["dims"]["n_agents"])
    return Comparison(str(trace_paths(reference)[0]), cand_name, n_agents, structure, checks)


# ================================================================= report
def locate(dims, index, n_agents: int) -> str:
    """Human form of an element index: agent, critic, partner and sample it belongs to.

    Dimension tokens (docs/golden-format.md): ``N`` agent i; ``2N`` the twin
    critic stack, index ``(k-1) N + i``; ``C`` critic k - 1; ``N-1`` the
    partner slot m of agent i, ``j = m + [m >= i]``; ``B`` sample.
    """
    parts, agent = [], None
    for tok, i in zip(dims, index, strict=True):
        if tok == "N":
            agent = i
            parts.append(f"agent {i}")
        elif tok == "2N":
            agent = i % n_agents
            parts.append(f"critic {i // n_agents + 1} of agent {agent}")
        elif tok == "C":
            parts.append(f"critic {i + 1}")
        elif tok == "N-1":
            j = "?" if agent is None else i + (i >= agent)
            parts.append(f"partner j = {j}")
        elif tok == "B":
            parts.append(f"sample {i}")
    return ", ".join(parts) if parts else "-"


def _where(check: TensorCheck) -> str:
    """``"update k"`` or ``"environment step t"``."""
    head = check.name.split("/")[0]
    return f"{'environment step' if head == 'env' else head} {check.step}"


def _first_report(first: TensorCheck, n_agents: int) -> list[str]:
    """The report's lines on the first tensor beyond tolerance."""
    idx = "[" + ", ".join(map(str, first.worst)) + "]"
    return [
        f"FIRST TENSOR BEYOND TOLERANCE: {first.name}",
        f"  {_where(first)}, kind {first.kind}",
        f"  shape {first.shape} ({', '.join(first.dims) or 'scalar'}), dtype {first.dtype}",
        f"  worst element {idx}: {locate(first.dims, first.worst, n_agents)}",
        f"  reference {first.ref_value:.17g}, candidate {first.cand_value:.17g}",
        f"  abs error {first.abs_err:.3e}, rel error {first.rel_err:.3e} "
        f"(tolerance {first.atol:g} + {first.rtol:g} |r|)",
        f"  elements beyond tolerance: {first.n_bad} of {int(np.prod(first.shape))}",
    ]


def summary_rows(checks: list[TensorCheck]) -> list[dict]:
    """One row per kind, in order: tensors, failures, max errors, tolerance used, first bad step."""
    rows: dict[str, dict] = {}
    for c in checks:
        r = rows.get(c.kind)
        if r is None:
            r = rows[c.kind] = {"kind": c.kind, "tensors": 0, "failed": 0, "max_abs": 0.0}
            r |= {"max_rel": 0.0, "usage": 0.0, "first_step": None}
        r["tensors"] += 1
        r["failed"] += int(not c.ok)
        r["max_abs"], r["max_rel"] = max(r["max_abs"], c.max_abs), max(r["max_rel"], c.max_rel)
        r["usage"] = max(r["usage"], c.usage)
        if not c.ok and r["first_step"] is None:
            r["first_step"] = c.step
    return list(rows.values())


def tolerance_lines() -> list[str]:
    """The default tolerances, one line per dtype (first matching kind glob wins)."""
    lines = ["default tolerances (|c - r| <= atol + rtol |r|; first matching kind glob):"]
    for dtype, table in TOLERANCES.items():
        parts = []
        for pattern, (rtol, atol) in table:
            scale = " x A (k + 1)" if pattern == "*" and dtype in SCALED_DTYPES else ""
            parts.append(f"{pattern} ({rtol:.2g}, {atol:.2g}{scale})")
        lines.append(f"  {dtype}: " + ", ".join(parts))
    return lines


SUMMARY_HEADER = "tensors failed  max abs err  max rel err  tol used  first bad"


def format_report(cmp: Comparison, verbose: bool = False) -> str:
    """The report of ``vm3ac golden compare``: one line on PASS, details on failure or verbose."""
    n_bad = sum(not c.ok for c in cmp.checks)
    status = cmp.exit_status
    verdict = {EXIT_OK: "PASS", EXIT_MISMATCH: "FAIL", EXIT_STRUCTURE: "ERROR"}[status]
    usage = max((c.usage for c in cmp.checks), default=0.0)
    last = (f"{verdict}: {len(cmp.checks)} tensors compared, {n_bad} beyond tolerance, "
            f"{len(cmp.structure)} structural errors")  # fmt: skip
    if status == EXIT_OK and not verbose:
        return f"{last} (at most {usage:.2g} of a tolerance used; --verbose for the table)"
    lines = [f"reference: {cmp.reference}", f"candidate: {cmp.candidate}", *tolerance_lines()]
    lines += [f"STRUCTURE ERROR: {msg}" for msg in cmp.structure]
    if cmp.first is not None:
        lines += _first_report(cmp.first, cmp.n_agents)
    rows = summary_rows(cmp.checks)
    width = max([len(r["kind"]) for r in rows] + [4])
    lines.append(f"{'kind':<{width}}  {SUMMARY_HEADER}")
    for r in rows:
        bad = "-" if r["first_step"] is None else str(r["first_step"])
        lines.append(
            f"{r['kind']:<{width}}  {r['tensors']:>7} {r['failed']:>6}  {r['max_abs']:>11.3e}"
            f"  {r['max_rel']:>11.3e}  {r['usage']:>8.2g}  {bad:>9}"
        )
    return "\n".join([*lines, last])


def parse_tol(items: list[str]) -> dict[str, tuple[float, float]]:
    """``["float32=1e-3,1e-5", "after/*=1e-8,1e-10"]`` -> ``{pattern: (rtol, atol)}``."""
    out = {}
    for item in items or []:
        pattern, sep, value = item.partition("=")
        parts = value.split(",")
        try:
            if not sep or len(parts) != 2:
                raise ValueError(item)
            rtol, atol = float(parts[0]), float(parts[1])
        except ValueError:
            raise ValueError(f"--tol {item!r}: expected PATTERN=RTOL,ATOL") from None
        if not (rtol >= 0 and atol >= 0):
            raise ValueError(f"--tol {item!r}: tolerances must be >= 0")
        out[pattern] = (rtol, atol)
    return out
