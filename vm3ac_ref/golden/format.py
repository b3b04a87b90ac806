"""The golden-trace format: files, manifest, layout and tolerances (docs/golden-format.md).

This module imports numpy and :mod:`vm3ac_ref.io` (itself numpy only) and
nothing of the algorithms, so :mod:`vm3ac_ref.golden.compare`, which a
porter runs, loads no network, loss or environment code.

A trace is a pair of files with one stem: ``<stem>.npz`` (every tensor, one
``.npy`` member each, written byte-deterministically, D-135) and
``<stem>.json`` (the manifest: format version, configuration, derived
constants, parameter layout, per kind its dimension tokens, meaning and
equation, per tensor its name, kind, step, shape, dtype and SHA-256, D-130).
"""

from __future__ import annotations

import hashlib
import io
import json
import re
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vm3ac_ref.io import atomic_write_bytes, write_json

FORMAT_NAME = "vm3ac-golden"
# D-130: major.minor; a reader accepts its own major only.  D-170: 1.1 adds the
# MADDPG and MAVEN kinds; a trace carries the lowest version describing its kinds
# and manifest, so VM3-AC traces still say "1.0".  D-190: 1.2 renames MAVEN's
# config.algo.n_latents to n_categories (tensors unchanged); compare checks a
# candidate manifest fully and refuses to compare nothing.
FORMAT_VERSION = "1.2"
EXIT_OK, EXIT_MISMATCH, EXIT_STRUCTURE = 0, 1, 2
INT_DTYPE = np.dtype(np.int64)
TARGET_UPDATES = ("per_step", "per_episode")  # config.algo.target_update (D-96)

_SHA256 = re.compile(r"[0-9a-f]{64}")


# ============================================================== the trace
@dataclass
class Trace:
    """An ordered set of named tensors with the metadata of docs/golden-format.md.

    Attributes
    ----------
    tensors : dict[str, numpy.ndarray]
        Name -> tensor, in the order the computation produces them.
    kinds : dict[str, dict]
        Kind -> ``{"dims": [...], "meaning": str, "equation": str}``.
    tensor_kinds : dict[str, tuple[str, int | None]]
        Name -> (kind, step index or None).
    meta : dict
        Format, configuration, derived constants, layout.
    """

    tensors: dict[str, np.ndarray] = field(default_factory=dict)
    kinds: dict[str, dict] = field(default_factory=dict)
    tensor_kinds: dict[str, tuple[str, int | None]] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def add(self, prefix: str, step: int | None, kind: str, value, doc) -> None:
        """Append ``prefix + kind`` (a copy) with the kind's ``(dims, meaning, equation)``."""
        name = prefix + kind
        if name in self.tensors:
            raise ValueError(f"trace: tensor {name!r} added twice")
        arr = np.array(value, copy=True)
        dims, meaning, equation = doc
        if arr.ndim != len(dims):
            raise ValueError(f"trace: {name} has shape {arr.shape}, kind dims {dims}")
        self.tensors[name] = arr
        self.tensor_kinds[name] = (kind, step)
        self.kinds.setdefault(kind, {"dims": list(dims), "meaning": meaning, "equation": equation})


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """An uncompressed ``.npz`` whose bytes depend on the tensors only (D-135).

    ``numpy.savez`` stamps each member with the current time; here every
    member carries the fixed zip date 1980-01-01 and mode 0644.
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name, a in arrays.items():
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asarray(a, order="C"), allow_pickle=False)
    return buf.getvalue()


def tensor_sha256(a: np.ndarray) -> str:
    """SHA-256 of a tensor's C-order bytes (the manifest's checksum)."""
    return hashlib.sha256(np.asarray(a, order="C").tobytes()).hexdigest()


def trace_paths(path) -> tuple[Path, Path]:
    """``(<stem>.npz, <stem>.json)`` for a stem or either file of a trace."""
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".npz", ".json") else p
    return stem.with_name(stem.name + ".npz"), stem.with_name(stem.name + ".json")


def layout_of(bufs: Mapping) -> dict[str, list[dict]]:
    """Per buffer, ``[{name, shape, offset}]`` in flat order (the manifest's ``layout``).

    ``bufs`` maps a buffer name to a :class:`vm3ac_ref.flat.FlatParams`
    (anything with ``names()``, ``shapes`` and ``offsets``).
    """
    return {
        k: [
            {"name": nm, "shape": list(f.shapes[nm]), "offset": f.offsets[nm][0]}
            for nm in f.names()
        ]
        for k, f in bufs.items()
    }


def manifest_of(trace: Trace) -> dict:
    """The JSON manifest of ``trace`` (docs/golden-format.md, "Manifest")."""
    entries = []
    for name, a in trace.tensors.items():
        kind, step = trace.tensor_kinds[name]
        entry = {"name": name, "kind": kind, "step": step, "shape": list(a.shape)}
        entry |= {"dtype": str(a.dtype), "sha256": tensor_sha256(a)}
        entries.append(entry)
    return {**trace.meta, "kinds": trace.kinds, "tensors": entries}


def write_trace(trace: Trace, path) -> tuple[Path, Path]:
    """Write ``<stem>.npz`` and ``<stem>.json`` atomically; returns both paths."""
    npz, js = trace_paths(path)
    npz.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(npz, npz_bytes(trace.tensors))
    write_json(js, manifest_of(trace))
    return npz, js


# ================================================================ reading
def read_arrays(path) -> dict[str, np.ndarray]:
    """Every tensor of a trace's ``.npz`` (no pickle), in file order."""
    npz, _ = trace_paths(path)
    if not npz.is_file():
        raise ValueError(f"trace: {npz} does not exist")
    try:
        with np.load(npz, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise ValueError(f"trace: {npz} is not a readable .npz of arrays ({e})") from None


def _expect(ok: bool, js: Path, what: str, expected: str, got) -> None:
    """Raise the one-line error of a malformed manifest."""
    if not ok:
        raise ValueError(f"{js}: malformed manifest: {what}: expected {expected}, got {got!r}")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_manifest(man, js: Path) -> dict:
    """``man`` if it is a well-formed manifest of this format's major version (D-130).

    Checked: the top-level object, ``format``, ``format_version``, ``dims``
    (``n_agents``, ``act_dim``), ``config.algo`` (``tau``, ``target_update``:
    the target tolerance reads them, D-230), ``kinds`` (each with a ``dims`` list) and every tensor
    entry (``name``, ``kind`` among ``kinds``, ``step``, ``shape``,
    ``dtype``, ``sha256``), names unique.  Each failure is a one-line
    ValueError naming the file and the field.
    """
    _expect(isinstance(man, dict), js, "top level", "a JSON object", type(man).__name__)
    _expect(man.get("format") == FORMAT_NAME, js, "format", repr(FORMAT_NAME), man.get("format"))
    version = man.get("format_version")
    _expect(isinstance(version, str), js, "format_version", "a 'MAJOR.MINOR' string", version)
    major = FORMAT_VERSION.split(".")[0]
    if version.split(".")[0] != major:
        raise ValueError(f"{js}: format version {version!r}; this reader reads {major}.x")
    dims = man.get("dims")
    n_agents = dims.get("n_agents") if isinstance(dims, dict) else None
    _expect(_is_int(n_agents) and n_agents > 0, js, "dims.n_agents", "an int >= 1", n_agents)
    act_dim = dims.get("act_dim")
    _expect(_is_int(act_dim) and act_dim > 0, js, "dims.act_dim", "an int >= 1", act_dim)
    config = man.get("config")
    algo = config.get("algo") if isinstance(config, dict) else None
    algo = algo if isinstance(algo, dict) else {}
    tau = algo.get("tau")
    ok = isinstance(tau, (int, float)) and not isinstance(tau, bool) and 0 < tau <= 1
    _expect(ok, js, "config.algo.tau", "a number in (0, 1]", tau)
    update = algo.get("target_update")
    _expect(update in TARGET_UPDATES, js, "config.algo.target_update",
            " or ".join(map(repr, TARGET_UPDATES)), update)  # fmt: skip
    kinds = man.get("kinds")
    _expect(isinstance(kinds, dict), js, "kinds", "an object", type(kinds).__name__)
    for kind, doc in kinds.items():
        ok = isinstance(doc, dict) and isinstance(doc.get("dims"), list)
        _expect(ok, js, f"kinds[{kind!r}]", "an object with a 'dims' list", doc)
    tensors = man.get("tensors")
    _expect(isinstance(tensors, list), js, "tensors", "a list", type(tensors).__name__)
    seen: set[str] = set()
    for i, e in enumerate(tensors):
        where = f"tensors[{i}]"
        _expect(isinstance(e, dict), js, where, "an object", e)
        name = e.get("name")
        _expect(isinstance(name, str) and name not in seen, js, f"{where}.name",
                "a unique string", name)  # fmt: skip
        seen.add(name)
        _expect(e.get("kind") in kinds, js, f"{where}.kind", "a kind listed in 'kinds'",
                e.get("kind"))  # fmt: skip
        step = e.get("step")
        _expect(step is None or _is_int(step), js, f"{where}.step", "an int or null", step)
        shape = e.get("shape")
        ok = isinstance(shape, list) and all(_is_int(s) and s >= 0 for s in shape)
        _expect(ok, js, f"{where}.shape", "a list of ints >= 0", shape)
        _expect(len(shape) == len(kinds[e["kind"]]["dims"]), js, f"{where}.shape",
                f"one size per dim of kind {e['kind']}", shape)  # fmt: skip
        try:
            np.dtype(e.get("dtype"))
            ok = isinstance(e.get("dtype"), str)
        except TypeError:
            ok = False
        _expect(ok, js, f"{where}.dtype", "a numpy dtype name", e.get("dtype"))
        sha = e.get("sha256")
        ok = isinstance(sha, str) and _SHA256.fullmatch(sha) is not None
        _expect(ok, js, f"{where}.sha256", "64 lowercase hex digits", sha)
    return man


def read_manifest(path) -> dict:
    """A trace's manifest, checked by :func:`check_manifest` (one-line errors)."""
    _, js = trace_paths(path)
    if not js.is_file():
        raise ValueError(f"trace: manifest {js} does not exist")
    try:
        with open(js, encoding="utf-8") as f:
            man = json.load(f)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{js}: malformed manifest: not JSON ({e})") from None
    return check_manifest(man, js)


def target_averages(man: dict, arrays: Mapping[str, np.ndarray]) -> dict[int, int] | None:
    """Per update k, how many Polyak averages its ``before/target`` went through (D-230).

    None for ``target_update = "per_step"``: update k averages once, so
    ``after/target`` of update k has been through k + 1 (the default of
    :func:`~vm3ac_ref.golden.tolerance.tolerance_for`).  For
    ``"per_episode"`` no update averages; in train mode the target averages
    at each episode end t (terminated or truncated) once a gradient step has
    run, between the updates with ``replay/env_step <= t + 1`` and the next
    (Sec. 4, "Episode ends"); update mode has none.
    """
    if man["config"]["algo"]["target_update"] == "per_step":
        return None
    steps = sorted({e["step"] for e in man["tensors"] if e["name"].startswith("update/")})
    if man.get("mode") != "train" or not steps:
        return {k: 0 for k in steps}
    env_step = np.array([int(arrays[f"update/{k}/replay/env_step"]) for k in steps])  # (K,)
    ts = sorted({e["step"] for e in man["tensors"] if e["name"].startswith("env/")})
    ends = np.array([t for t in ts if float(arrays[f"env/{t}/terminated"]) == 1.0
                     or int(arrays[f"env/{t}/truncated"]) == 1], dtype=np.int64)  # fmt: skip
    ends = ends[ends + 1 >= env_step[0]]  # an end before the first update moves nothing
    before = np.searchsorted(ends + 1, env_step, side="left")  # ends with t + 1 < env_step(k)
    return {k: int(n) for k, n in zip(steps, before, strict=True)}
