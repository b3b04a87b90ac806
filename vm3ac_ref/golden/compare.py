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
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vm3ac_ref.golden.format import (
    EXIT_MISMATCH,
    EXIT_OK,
    EXIT_STRUCTURE,
    Trace,
    check_manifest,
    manifest_of,
    read_arrays,
    read_manifest,
    target_averages,
    tensor_sha256,
    trace_paths,
)
from vm3ac_ref.golden.tolerance import (
    TOLERANCES,
    Scales,
    resolve,
    rule_text,
    scaled,
    step_index,
    tolerance_source,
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
    """Structural errors (missing, extra, shape, dtype, manifest), per-tensor checks, in order.

    ``overrides`` are the ``--tol`` patterns as given (D-233), ``tau`` the
    reference's Polyak rate (the float32 target bound reads it, D-230).
    """

    reference: str
    candidate: str
    n_agents: int
    structure: list[str]
    checks: list[TensorCheck]
    overrides: dict[str, tuple[float, float]] = field(default_factory=dict)
    tau: float | None = None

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


_DTYPE_NAMES: dict[np.dtype, str] = {}


def dtype_name(a: np.ndarray) -> str:
    """``str(a.dtype)``, cached (it is slow, and compare asks it for every tensor)."""
    name = _DTYPE_NAMES.get(a.dtype)
    if name is None:
        name = _DTYPE_NAMES[a.dtype] = str(a.dtype)
    return name


def _errors(r: np.ndarray, c: np.ndarray, rtol: float, atol: float):
    """Elementwise ``|c - r|``, ``|c - r| / |r|`` and ``|c - r| / (atol + rtol |r|)``, float64.

    The tolerance is taken on the reference's magnitude ``|r|`` (D-232).  An
    element equal to the reference (NaN where it is NaN included) has no
    error; NaN or inf where the reference differs is an infinite error.
    """
    r64, c64 = r.astype(np.float64), c.astype(np.float64)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        err = np.abs(c64 - r64)
        finite = bool(np.isfinite(err).all())
        if not finite:  # the rare path: non-finite values on either side
            same = (r64 == c64) | (np.isnan(r64) & np.isnan(c64))
            err = np.where(same, 0.0, np.where(np.isnan(err), np.inf, err))
        mag = np.abs(r64)
        tol = atol + rtol * mag
        if atol > 0 and finite:
            usage = err / tol
        else:  # exact (tol 0) or non-finite: an error beyond a zero or infinite tolerance fails
            usage = np.where(err == 0.0, 0.0, np.where(tol > 0, err / tol, np.inf))
            usage = np.where(np.isnan(usage), np.inf, usage)
        rel = np.where(err == 0.0, 0.0, err / mag)
    return err, rel, usage


def check_tensor(
    name: str, kind: str, step, dims, r: np.ndarray, c: np.ndarray, tol
) -> TensorCheck:
    """Compare one candidate tensor with the reference (same shape and dtype)."""
    rtol, atol = tol
    err, rel, usage = _errors(r, c, rtol, atol)
    if r.size:
        flat = int(np.argmax(usage))
        worst = tuple(int(i) for i in np.unravel_index(flat, r.shape))
        n_bad = int(np.count_nonzero(usage > 1.0)) if usage.flat[flat] > 1.0 else 0
        at = (float(r.flat[flat]), float(c.flat[flat]), float(err.flat[flat]))
        picked = (*at, float(rel.flat[flat]), float(err.max()), float(rel.max()))
        picked += (float(usage.flat[flat]),)
    else:
        worst, n_bad, picked = (), 0, (0.0,) * 7
    return TensorCheck(name, kind, step, tuple(dims), tuple(r.shape), dtype_name(r), rtol, atol,
                       n_bad, worst, *picked)  # fmt: skip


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
        elif dtype_name(c) != e["dtype"]:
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


def _kind_errors(ref_kinds: dict, cand_kinds: dict, used: list[str], where: str) -> list[str]:
    """The kinds rule of a candidate manifest (D-234).

    It describes every kind of the compared tensors (``used``) exactly as the
    reference does; it may list other kinds of the reference (as the
    reference does: a port may write the whole manifest and compare with
    ``--select``), never a kind the reference lacks.
    """
    msgs = [f"{where}: kinds lacks {k!r}, a kind of the compared tensors"
            for k in used if k not in cand_kinds]  # fmt: skip
    msgs += [f"{where}: lists kind {k!r}, which the reference lacks"
             for k in cand_kinds if k not in ref_kinds]  # fmt: skip
    for k in [k for k in cand_kinds if k in ref_kinds]:
        diff = _first_difference(ref_kinds[k], cand_kinds[k], f"kinds.{k}")
        if diff is not None:
            msgs.append(f"{where}: field {diff} differs from the reference's")
    return msgs


def check_candidate_manifest(ref_man: dict, cand_man: dict, cand, select, where: str) -> list[str]:
    """Structural errors of a candidate manifest (D-190, D-234): it must be the reference's.

    Every field but ``PROVENANCE``, ``kinds`` and ``tensors`` equals the
    reference's; ``kinds`` follows :func:`_kind_errors`; its tensor entries
    (within ``select``) list the reference's names, kinds, steps, shapes and
    dtypes in the reference's order, and each ``sha256`` is that of the
    candidate's own tensor (a stale or copied manifest fails).
    """
    skip = (*PROVENANCE, "kinds", "tensors")
    ref_rest = {k: v for k, v in ref_man.items() if k not in skip}
    cand_rest = {k: v for k, v in cand_man.items() if k not in skip}
    msgs = []
    diff = _first_difference(ref_rest, cand_rest, "")
    if diff is not None:
        msgs.append(
            f"{where}: field {diff} differs from the reference's "
            f"(reference {_at(ref_rest, diff)!r}, candidate {_at(cand_rest, diff)!r})"
        )
    used = list(dict.fromkeys(e["kind"] for e in ref_man["tensors"] if _in(e["name"], select)))
    msgs += _kind_errors(ref_man["kinds"], cand_man["kinds"], used, where)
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


def _read_reference(reference) -> tuple[dict, dict[str, np.ndarray], str]:
    """Manifest, tensors and label of the reference, each tensor checked against its SHA-256.

    ``reference`` is a trace path or an in-memory :class:`Trace` (its
    manifest is built as :func:`write_trace` would write it, then checked).
    """
    if isinstance(reference, Trace):
        man = json.loads(json.dumps(manifest_of(reference)))
        return check_manifest(man, Path("<in-memory reference>")), reference.tensors, "<trace>"
    man, ref = read_manifest(reference), read_arrays(reference)
    for e in man["tensors"]:
        a = ref.get(e["name"])
        same = a is not None and list(a.shape) == e["shape"] and dtype_name(a) == e["dtype"]
        if not same or tensor_sha256(a) != e["sha256"]:
            raise ValueError(
                f"reference {trace_paths(reference)[0]}: tensor {e['name']} is missing or "
                "differs from its manifest's shape, dtype or checksum (corrupt or edited reference)"
            )
    return man, ref, str(trace_paths(reference)[0])


def _read_candidate(candidate):
    """``(tensors, label, manifest or None)``; a manifest is optional but checked if present."""
    if isinstance(candidate, Mapping):
        return dict(candidate), "<arrays>", None
    npz, js = trace_paths(candidate)
    man = read_manifest(candidate) if js.is_file() else None
    return read_arrays(candidate), str(npz), man


def _tolerances(man: dict, ref: Mapping[str, np.ndarray], entries, overrides):
    """``(rtol, atol)`` of each entry (D-134, D-230, D-233): overrides, then the stated bounds."""
    scales, averages, rules = Scales.of(man), target_averages(man, ref), {}
    out = []
    for e in entries:
        key = (e["kind"], e["dtype"])
        if key not in rules:
            rules[key] = resolve(e["kind"], e["dtype"], overrides)[1]
        head, k = step_index(e["name"])
        n_polyak = averages.get(k) if averages is not None and head == "update" else None
        out.append(scaled(rules[key], e["name"], scales, n_polyak))
    return out


def compare_traces(reference, candidate, overrides=None, select=None) -> Comparison:
    """Compare a candidate trace with the reference, tensor by tensor in order (D-133, D-134).

    ``reference``: a trace path (manifest and ``.npz``, checksums verified)
    or an in-memory :class:`Trace`.  ``candidate``: a trace path (its
    ``.npz`` is required; its manifest is optional and, if present, checked
    against the reference's, D-190) or a mapping name -> array.
    ``overrides``: pattern -> ``(rtol, atol)``, the pattern a dtype name or
    a kind glob (precedence: :func:`tolerance_for`).  ``select``: name globs
    restricting the comparison (e.g. ``["update/*"]``).  Nothing to compare
    (an empty manifest, a glob matching nothing) is a structural error.
    """
    man, ref, ref_name = _read_reference(reference)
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
    checks = []
    for e, tol in zip(entries, _tolerances(man, ref, entries, overrides), strict=True):
        c = cand.get(e["name"])
        if c is None or list(c.shape) != list(e["shape"]) or dtype_name(c) != e["dtype"]:
            continue
        dims = man["kinds"][e["kind"]]["dims"]
        checks.append(check_tensor(e["name"], e["kind"], e["step"], dims, ref[e["name"]], c, tol))
    n_agents, tau = int(man["dims"]["n_agents"]), float(man["config"]["algo"]["tau"])
    return Comparison(ref_name, cand_name, n_agents, structure, checks, dict(overrides or {}), tau)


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


def row_label(name: str, kind: str) -> str:
    """The summary row of a tensor: its kind with the name's prefix, ``env/<t>/action``."""
    head, _ = step_index(name)
    return f"{head}/<{'k' if head == 'update' else 't'}>/{kind}" if head else kind


def summary_rows(checks: list[TensorCheck], overrides=None) -> list[dict]:
    """One row per tensor pattern (``update/<k>/<kind>``, ``env/<t>/<kind>``), in order.

    Tensors, failures, max errors, the largest fraction of the tolerance
    used, the first failing step, and the tolerance applied: the largest
    rtol and atol over the row's tensors (they grow with k where a class
    scales) and where it comes from (:func:`tolerance_source`).
    """
    rows: dict[str, dict] = {}
    for c in checks:
        label = row_label(c.name, c.kind)
        r = rows.get(label)
        if r is None:
            r = rows[label] = {"kind": label, "tensors": 0, "failed": 0, "max_abs": 0.0}
            r |= {"max_rel": 0.0, "usage": 0.0, "first_step": None, "rtol": 0.0, "atol": 0.0}
            r["source"] = tolerance_source(c.kind, c.dtype, overrides)
        r["tensors"] += 1
        r["failed"] += int(not c.ok)
        r["max_abs"], r["max_rel"] = max(r["max_abs"], c.max_abs), max(r["max_rel"], c.max_rel)
        r["usage"] = max(r["usage"], c.usage)
        r["rtol"], r["atol"] = max(r["rtol"], c.rtol), max(r["atol"], c.atol)
        if not c.ok and r["first_step"] is None:
            r["first_step"] = c.step
    return list(rows.values())


def tolerance_lines(cmp: Comparison) -> list[str]:
    """The tolerances this comparison used (D-233): ``--tol`` first, then the default rules.

    Overrides are listed in their order of precedence with the number of
    tensors each applied to; the default classes of the compared dtypes
    follow (for the kinds no override matches).  The table's ``rtol``,
    ``atol`` and ``from`` columns give what each row used.
    """
    lines = ["tolerances: |c - r| <= atol + rtol |r|, r the reference's value (the table's "
             "rtol, atol, from columns: what each row used)"]  # fmt: skip
    sources = [tolerance_source(c.kind, c.dtype, cmp.overrides) for c in cmp.checks]
    if cmp.overrides:
        lines.append("  --tol, in precedence order (kind globs as given, the first match "
                     "wins; then a dtype's; applied as given, unscaled):")  # fmt: skip
        for pattern, (rtol, atol) in cmp.overrides.items():
            used = sources.count(f"--tol {pattern}")
            lines.append(f"    {pattern}={rtol:g},{atol:g}  ({used} tensors)")
    dtypes = list(dict.fromkeys(c.dtype for c in cmp.checks))
    defaults = [d for d in dtypes if d in TOLERANCES]
    if defaults:
        what = "defaults for the kinds no --tol matches" if cmp.overrides else "defaults"
        lines.append(f"  {what} (D-134, D-230; per dtype the first matching class; k the "
                     f"update, n = k + 1 updates, tau = {cmp.tau:g}):")  # fmt: skip
        for d in defaults:
            for cls in TOLERANCES[d]:
                used = sources.count(f"{d} {cls.name}")
                lines.append(f"    {d} {cls.name} ({used} tensors): {rule_text(cls)}")
    if "int64" in dtypes:
        lines.append(f"    int64 exact ({sources.count('exact')} tensors): equal")
    return lines


SUMMARY_HEADER = (
    "tensors failed  max abs err  max rel err  tol used  first bad      rtol      atol  from"
)


def format_report(cmp: Comparison, verbose: bool = False) -> str:
    """The report of ``vm3ac golden compare``: one line on PASS, details on failure or verbose.

    The last line is the verdict: ``PASS`` (exit 0), ``FAIL`` (exit 1: some
    value beyond tolerance) or ``ERROR`` (exit 2: a structural error, each
    listed above it as ``STRUCTURE ERROR: ...``).
    """
    n_bad = sum(not c.ok for c in cmp.checks)
    status = cmp.exit_status
    verdict = {EXIT_OK: "PASS", EXIT_MISMATCH: "FAIL", EXIT_STRUCTURE: "ERROR"}[status]
    usage = max((c.usage for c in cmp.checks), default=0.0)
    last = (f"{verdict}: {len(cmp.checks)} tensors compared, {n_bad} beyond tolerance, "
            f"{len(cmp.structure)} structural errors")  # fmt: skip
    if status == EXIT_OK and not verbose:
        return f"{last} (at most {usage:.2g} of a tolerance used; --verbose for the table)"
    lines = [f"reference: {cmp.reference}", f"candidate: {cmp.candidate}", *tolerance_lines(cmp)]
    lines += [f"STRUCTURE ERROR: {msg}" for msg in cmp.structure]
    if cmp.first is not None:
        lines += _first_report(cmp.first, cmp.n_agents)
    rows = summary_rows(cmp.checks, cmp.overrides)
    width = max([len(r["kind"]) for r in rows] + [6])
    lines.append(f"{'tensor':<{width}}  {SUMMARY_HEADER}")
    for r in rows:
        bad = "-" if r["first_step"] is None else str(r["first_step"])
        lines.append(
            f"{r['kind']:<{width}}  {r['tensors']:>7} {r['failed']:>6}  {r['max_abs']:>11.3e}"
            f"  {r['max_rel']:>11.3e}  {r['usage']:>8.2g}  {bad:>9}  {r['rtol']:>8.2g}"
            f"  {r['atol']:>8.2g}  {r['source']}"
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
