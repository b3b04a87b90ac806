"""Atomic file output: JSON, ``.npz`` and CSV that are either complete or absent.

Every writer puts the bytes into a temporary file in the target's directory,
flushes and ``fsync``s it, then ``os.replace``s it over the target (decision
D-90).  ``os.replace`` within one directory is atomic on POSIX and Windows, so
a reader (or a crash) sees the old file or the new one, never a torn mix; the
directory is ``fsync``ed too where the platform allows, so the rename itself
survives a power loss.  Readers never unpickle: ``.npz`` files are loaded
with ``allow_pickle=False``, and structured metadata travels as JSON text.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import BinaryIO

import numpy as np

TMP_SUFFIX = ".tmp"


def _fsync_dir(directory: Path) -> None:
    """``fsync`` a directory so a completed rename is durable (a no-op where unsupported)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        return
    finally:
        os.close(fd)


def _default_mode() -> int:
    """The mode ``open`` would give a new file (0o666 less the umask); mkstemp uses 0o600."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike) -> Iterator[BinaryIO]:
    """A binary file that becomes ``path`` atomically when the ``with`` block ends without error.

    The bytes go into a temporary file in the target's directory
    (``.<name>.<random>.tmp``), which is flushed, ``fsync``ed and
    ``os.replace``d over ``path``; the directory is ``fsync``ed too (D-90).
    The directory must exist.  On any error the temporary file is removed and
    the previous content of ``path`` (if any) is left untouched.  Writers
    stream into it, so nothing is held in memory twice (issue 13 item 13).
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise ValueError(f"atomic write: directory {path.parent} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX, dir=path.parent)
    try:
        os.chmod(tmp, _default_mode())
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_file`)."""
    with atomic_file(path) as f:
        f.write(data)
    return Path(path)


def write_json(path: str | os.PathLike, obj) -> Path:
    """Write ``obj`` as indented JSON (keys in insertion order), atomically.

    Floats are written with ``repr`` precision, so they read back bitwise.
    """
    text = json.dumps(obj, indent=2, allow_nan=True) + "\n"
    return atomic_write_bytes(path, text.encode("utf-8"))


def read_json(path: str | os.PathLike):
    """Read a JSON file."""
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def write_npz(path: str | os.PathLike, arrays: Mapping[str, np.ndarray]) -> Path:
    """Write ``{name: array}`` as an uncompressed ``.npz``, atomically, straight to disk.

    Object arrays are refused (they would need pickle to read back); store
    structured data as a JSON string in a 0-d unicode array instead
    (:func:`json_array`).
    """
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    for name, a in arrays.items():
        if a.dtype == object:
            raise ValueError(f"write_npz: array {name!r} has dtype object; store JSON text")
    with atomic_file(path) as f:
        np.savez(f, **arrays)  # streamed into the temporary file, in chunks
    return Path(path)


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read every array of an ``.npz`` into memory (no pickle)."""
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def json_array(obj) -> np.ndarray:
    """``obj`` as JSON text in a 0-d unicode array, storable in an ``.npz``."""
    return np.array(json.dumps(obj, allow_nan=True))


def from_json_array(a: np.ndarray):
    """Inverse of :func:`json_array`."""
    if a.shape != () or a.dtype.kind != "U":
        raise ValueError(f"from_json_array: expected a 0-d unicode array, got {a.dtype} {a.shape}")
    return json.loads(str(a))


def _cell(v) -> str:
    """One CSV cell: integers as such, floats with ``repr`` precision (round-trip exact)."""
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(int(v))
    return repr(float(v))


def write_csv(
    path: str | os.PathLike, header: Sequence[str], rows: Sequence[Sequence[float]]
) -> Path:
    """Write a whole CSV table atomically; integers as such, floats round-trip exact (``nan``)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        if len(row) != len(header):
            raise ValueError(f"write_csv: row of length {len(row)}, header has {len(header)}")
        writer.writerow([_cell(v) for v in row])
    return atomic_write_bytes(path, out.getvalue().encode("utf-8"))


def read_csv(path: str | os.PathLike) -> tuple[list[str], np.ndarray]:
    """Read a table written by :func:`write_csv`: ``(header, values (R, C) float64)``."""
    with open(path, encoding="utf-8", newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            raise ValueError(f"read_csv: {path} is empty (expected a header line)")
        rows = [[float(v) for v in r] for r in reader if r]
    values = np.array(rows, dtype=np.float64).reshape(len(rows), len(header))  # (R, C)
    return header, values
