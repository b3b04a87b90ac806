"""Run directories: one writer at a time, what a directory holds, checks before any work.

A run directory holds ``config.json``, ``checkpoint.npz`` and ``evals.csv``
(written atomically by :mod:`vm3ac_ref.io`, D-90) and, while a process
trains in it, the lock file ``.lock``.  This module has the mechanisms the
training entry points use before they build anything (D-180..D-184):

- :class:`writing`: the session of a writer (directory, lock, temporaries);
- :func:`check_new_run`: where a new run may start (D-181);

- :class:`RunLock`: an exclusive ``fcntl.flock`` on ``.lock`` for as long as
  a process trains in the directory, the holder's PID written in the file;
  a second writer gets :class:`RunDirLocked` naming that PID, and the lock of
  a process that died (``kill -9``) is free, so it is taken over (D-180);
- :func:`classify`: ``absent``, ``empty``, ``run`` or ``not-a-run``;
- :func:`check_run_dir_path` / :func:`prepare_run_dir`: ``--out`` that is a
  file, lies under a file or cannot be written is a ValueError before any
  environment is built;
- :func:`remove_stale_temporaries`: the ``.checkpoint.npz.*.tmp`` (and other
  run files') temporaries a killed write left behind;
- :func:`config_differences` / :func:`check_resume_config`: an edited
  ``config.json``, or a checkpoint of another run copied in, is refused
  naming the fields that differ (D-182);
- :func:`check_env_trusted`: a ``module:attr`` environment read from a file
  is imported only when the caller names it again (D-183);
- :func:`read_checkpoint_file`: a truncated or corrupted ``checkpoint.npz``
  is a one-line ValueError naming the file.

The memory check before a run is allocated is :mod:`vm3ac_ref.memory`; Ctrl-C
at a step boundary is :mod:`vm3ac_ref.interrupt` (D-184).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
import socket
import sys
import time
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from vm3ac_ref.io import TMP_SUFFIX, from_json_array, read_json, read_npz

CONFIG = "config.json"
CHECKPOINT = "checkpoint.npz"
EVALS = "evals.csv"
LOCK = ".lock"
# The files a run writes (train.py); their atomic writes' temporaries are
# ".<name>.<random>.tmp" (io.atomic_write_bytes).
RUN_FILES = (CONFIG, CHECKPOINT, EVALS)
ABSENT, EMPTY, RUN, NOT_A_RUN = "absent", "empty", "run", "not-a-run"
# The one field a resume may change (D-98); config.json's top-level "version"
# is the package that wrote it, not part of the run.
RESUMABLE_FIELDS = ("train.total_steps",)
# Seconds a second writer waits for a fresh holder to write its PID.
HOLDER_WAIT = 1.0
# Attempts to lock a lock file that its releasing holder unlinks meanwhile.
LOCK_ATTEMPTS = 20


class RunDirLocked(ValueError):
    """Another live process trains in the run directory (it holds the lock)."""

    def __init__(self, message: str, holder: dict | None):
        super().__init__(message)
        self.holder = holder


# ------------------------------------------------------------------ the lock
def _holder_record() -> dict:
    """What the lock file says about its holder: PID, host and start time."""
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    return {"pid": os.getpid(), "host": socket.gethostname(), "since": started}


def _read_holder(fd: int) -> dict | None:
    """The record in an open lock file, or None when it is empty or unreadable."""
    text = os.pread(fd, 4096, 0).decode("utf-8", "replace").strip()
    if not text:
        return None
    try:
        record = json.loads(text)
    except ValueError:
        return {"pid": None, "text": text}
    return record if isinstance(record, dict) else {"pid": None, "text": text}


def pid_alive(pid) -> bool:
    """Whether a process with this PID exists on this host (``kill(pid, 0)``)."""
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, owned by someone else
        return True
    return True


def describe_holder(holder: dict | None) -> str:
    """``process 1234 on host h (since ...)``, or what is known of it."""
    if not holder or holder.get("pid") is None:
        return "another process (its PID is not written yet)"
    where = f" on host {holder['host']}" if holder.get("host") else ""
    since = f" since {holder['since']}" if holder.get("since") else ""
    return f"process {holder['pid']}{where}{since}"


class RunLock:
    """Exclusive lock of one run directory (D-180): ``fcntl.flock`` on ``<dir>/.lock``.

    The kernel drops a ``flock`` when its holder exits, however it exits
    (``kill -9`` included), so a lock is stale exactly when ``flock``
    succeeds: no PID-liveness guess, no race between two processes taking
    over the same stale lock, and a reused PID cannot keep a dead run
    locked.  The PID is written in the file for the second writer's message
    and for a person; a clean release unlinks the file, so a lock file with
    a PID found free is the trace of a process that died holding it
    (:attr:`stale_holder`).  Use as a context manager.
    """

    def __init__(self, directory: str | os.PathLike):
        self.directory = Path(directory)
        self.path = self.directory / LOCK
        self.stale_holder: dict | None = None
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._fd is not None

    def acquire(self) -> RunLock:
        """Take the lock or raise :class:`RunDirLocked` naming the holder's PID."""
        if self._fd is not None:
            raise ValueError(f"{self.path}: this RunLock is held already")
        for _ in range(LOCK_ATTEMPTS):
            fd = self._open()
            try:
                if not _try_flock(fd, self.path):
                    raise self._locked_error(fd)
                if self._still_linked(fd):
                    self.stale_holder = _read_holder(fd)
                    _write_record(fd, _holder_record())
                    self._fd = fd
                    return self
            except BaseException:
                os.close(fd)
                raise
            os.close(fd)  # its holder unlinked the file we locked: lock the new one
        raise ValueError(f"{self.path}: could not lock it ({LOCK_ATTEMPTS} attempts)")

    def release(self) -> None:
        """Unlink the lock file, then drop the lock (no-op when not held)."""
        if self._fd is None:
            return
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass
        finally:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> RunLock:
        return self.acquire() if self._fd is None else self

    def __exit__(self, *exc) -> None:
        self.release()

    def _open(self) -> int:
        try:
            return os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise ValueError(f"{self.directory}: cannot create its lock file ({_why(e)})") from None

    def _still_linked(self, fd: int) -> bool:
        """Whether ``self.path`` is still the file ``fd`` locked (a release unlinks it)."""
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return False
        mine = os.fstat(fd)
        return (st.st_dev, st.st_ino) == (mine.st_dev, mine.st_ino)

    def _locked_error(self, fd: int) -> RunDirLocked:
        holder = _read_holder(fd)
        deadline = time.monotonic() + HOLDER_WAIT
        while (holder is None or holder.get("pid") is None) and time.monotonic() < deadline:
            time.sleep(0.02)  # the holder took the lock an instant ago: its PID follows
            holder = _read_holder(fd)
        return RunDirLocked(
            f"{self.directory} is in use: {describe_holder(holder)} is training in it "
            f"(lock {self.path}); wait for it to finish or stop it, then try again",
            holder,
        )


def _try_flock(fd: int, path: Path) -> bool:
    """``flock(LOCK_EX | LOCK_NB)``: True if taken, False if another holds it."""
    try:
        import fcntl
    except ImportError:
        raise ValueError(
            f"{path}: run-directory locks need fcntl.flock (POSIX); this platform has none"
        ) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    except OSError as e:  # ENOLCK, EOPNOTSUPP: a filesystem without locks
        raise ValueError(f"{path}: cannot lock it on this filesystem ({_why(e)})") from None
    return True


def _write_record(fd: int, record: dict) -> None:
    data = (json.dumps(record) + "\n").encode("utf-8")
    os.ftruncate(fd, 0)
    os.pwrite(fd, data, 0)
    os.fsync(fd)


def lock_run_dir(directory: str | os.PathLike, announce=None) -> RunLock:
    """Take :class:`RunLock` of ``directory`` (which must exist).

    When the lock is taken over from a process that died holding it, one
    line says so on ``announce`` (``sys.stderr`` by default; ``False``: silent).
    """
    lock = RunLock(directory).acquire()
    if lock.stale_holder is not None and announce is not False:
        print(
            f"vm3ac: took over the lock of {lock.directory} left by "
            f"{describe_holder(lock.stale_holder)}, which is no longer running",
            file=announce or sys.stderr,
        )
    return lock


# --------------------------------------------------------- what a directory is
def _why(e: OSError) -> str:
    return e.strerror or type(e).__name__


def is_run_temporary(name: str) -> bool:
    """Whether ``name`` is a temporary of an atomic write of a run file (``.<file>.*.tmp``)."""
    return any(
        name.startswith(f".{f}.") and name.endswith(TMP_SUFFIX) and len(name) > len(f) + 6
        for f in RUN_FILES
    )


def classify(directory: str | os.PathLike) -> str:
    """``absent``, ``empty``, ``run`` or ``not-a-run``.

    ``empty``: nothing but a lock file and temporaries of run files;
    ``run``: a ``config.json`` or a ``checkpoint.npz`` is there; anything
    else (other files, or only an ``evals.csv``) is ``not-a-run``.  A path
    that exists and is not a directory raises ValueError.
    """
    d = Path(directory)
    if not d.exists():
        return ABSENT
    if not d.is_dir():
        raise ValueError(f"{d}: is a file, expected a run directory")
    names = {p.name for p in d.iterdir()}
    if CONFIG in names or CHECKPOINT in names:
        return RUN
    if all(n == LOCK or is_run_temporary(n) for n in names):
        return EMPTY
    return NOT_A_RUN


def check_run_dir_path(directory: str | os.PathLike) -> None:
    """ValueError, naming the path, when ``directory`` is a file or lies under one (no writes)."""
    d = Path(directory)
    for parent in (d, *d.parents):
        if parent.exists() and not parent.is_dir():
            what = "is a file" if parent == d else f"lies under {parent}, which is a file"
            raise ValueError(f"{d}: {what}; expected a run directory")


def prepare_run_dir(directory: str | os.PathLike) -> bool:
    """Create ``directory`` (and parents) if needed; True when it was created here.

    ValueError, naming the path, when it is a file, lies under a file or
    cannot be created or written: all found before any environment is built.
    """
    d = Path(directory)
    check_run_dir_path(d)
    created = not d.exists()
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{d}: cannot create the run directory ({_why(e)})") from None
    if not os.access(d, os.W_OK | os.X_OK):
        raise ValueError(f"{d}: the run directory is not writable")
    return created


def stale_temporaries(directory: str | os.PathLike) -> list[Path]:
    """The temporaries of run files in ``directory`` (left by a killed atomic write)."""
    d = Path(directory)
    return sorted(p for p in d.iterdir() if is_run_temporary(p.name) and p.is_file())


def remove_stale_temporaries(directory: str | os.PathLike, lock: RunLock) -> list[Path]:
    """Remove :func:`stale_temporaries`; only under ``lock`` (no writer is using them)."""
    if not lock.held or lock.directory.resolve() != Path(directory).resolve():
        raise ValueError(f"{directory}: remove temporaries only while holding its lock")
    removed = stale_temporaries(directory)
    for p in removed:
        p.unlink(missing_ok=True)
    return removed


@contextlib.contextmanager
def writing(directory: str | os.PathLike, create: bool):
    """The session of a writer: directory ready, lock held, stale temporaries removed.

    ``create``: make the directory (and parents) if needed (:func:`prepare_run_dir`),
    else it must exist.  The lock (D-180) is taken before anything in the
    directory is looked at and held until the block ends; then it is
    released, and a directory created here and left empty (the session
    failed before writing anything) is removed again.  Yields the RunLock.
    """
    d = Path(directory)
    if create:
        created = prepare_run_dir(d)
    elif not d.is_dir():
        raise ValueError(f"{d}: no such run directory")
    else:
        created = False
    lock = lock_run_dir(d)
    try:
        remove_stale_temporaries(d, lock)  # under the lock: no writer is using them
        yield lock
    finally:
        lock.release()
        if created and not any(d.iterdir()):
            d.rmdir()


def resume_command(directory: str | os.PathLike, env_name: str | None) -> str:
    """The command that continues the run in ``directory`` (``--env`` when it must be given)."""
    command = f"vm3ac train --resume {shlex.quote(str(directory))}"
    if env_name is not None and imports_code(env_name):
        command += f" --env {shlex.quote(env_name)}"  # D-183
    return command


def check_new_run(directory: str | os.PathLike, new: Mapping) -> None:
    """ValueError unless a new run with config ``new`` (``RunConfig.to_dict()``) may start here.

    Under the lock (D-181): an empty directory is fine; so is one with only
    the ``config.json`` (and ``evals.csv``) of an identical configuration
    but no checkpoint, the trace of a run that died before its first
    checkpoint (the restart rewrites its ``evals.csv``, D-202).  A run with
    a checkpoint, a different configuration, or a directory with other
    files is refused, with the command that does work.  A check only: it
    changes nothing, so a sweep applies it when planning (D-203).
    """
    d = Path(directory)
    kind = classify(d)
    if kind == NOT_A_RUN:
        names = sorted(p.name for p in d.iterdir() if p.name != LOCK)  # ours, not the user's
        shown = ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")
        raise ValueError(
            f"{d}: not empty and not a run directory (it holds {shown}); "
            f"choose a new or empty --out"
        )
    if kind != RUN:
        return
    if (d / CHECKPOINT).exists():
        env = read_checkpoint_meta(d / CHECKPOINT)["config"].get("train", {}).get("env")
        raise ValueError(
            f"{d} holds a run (its {CHECKPOINT} exists); continue it with "
            f"`{resume_command(d, env)}`, or choose another --out"
        )
    doc = read_config_file(d / CONFIG)
    diffs = config_differences({k: doc.get(k) for k in ("algo", "train")}, new)
    if diffs:
        raise ValueError(
            f"{d} holds the start of another run ({CONFIG}, no {CHECKPOINT}) that differs in "
            f"{', '.join(diffs)} (config.json vs this one); start that run with the "
            f"configuration of its {CONFIG}, or choose another --out"
        )


def no_checkpoint_message(directory: str | os.PathLike) -> str:
    """Why ``directory`` cannot be resumed or evaluated, and what works instead."""
    d = Path(directory)
    if (d / CONFIG).is_file():
        return (
            f"{d} has a {CONFIG} but no {CHECKPOINT}: nothing to resume or evaluate (the run "
            f"stopped before its first checkpoint); start it again with `vm3ac train --out "
            f"{shlex.quote(str(d))}` and the same configuration as its {CONFIG}"
        )
    return f"{d}: no {CHECKPOINT}; expected a run directory written by vm3ac train"


# ---------------------------------------------------------- config comparison
def flatten(doc: Mapping, prefix: str = "") -> dict[str, object]:
    """``{"algo": {"lr": 1}}`` -> ``{"algo.lr": 1}`` (lists kept as values)."""
    out: dict[str, object] = {}
    for k, v in doc.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out |= flatten(v, key + ".")
        else:
            out[key] = v
    return out


def config_differences(a: Mapping, b: Mapping, ignore=RESUMABLE_FIELDS) -> list[str]:
    """``field (a, b)`` for every field where the nested dicts ``a`` and ``b`` differ.

    Lists and tuples compare by value; a field missing on one side shows as
    ``<absent>``.  Fields in ``ignore`` are skipped.
    """
    fa, fb = flatten(a), flatten(b)
    missing = "<absent>"
    diffs = []
    for key in sorted(set(fa) | set(fb)):
        va, vb = fa.get(key, missing), fb.get(key, missing)
        if key in ignore or _same(va, vb):
            continue
        diffs.append(f"{key} ({va!r} vs {vb!r})")
    return diffs


def _same(a, b) -> bool:
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    return a == b


def check_resume_config(run_dir: str | os.PathLike, saved: Mapping) -> None:
    """ValueError unless ``config.json`` agrees with the checkpoint's config ``saved`` (D-182).

    ``saved`` is ``RunConfig.to_dict()`` of the checkpoint.  Every field but
    ``train.total_steps`` must agree, and config.json's ``seed`` must equal
    ``train.seed``; a missing config.json (the run died before writing it)
    passes, since the resume rewrites it.
    """
    path = Path(run_dir) / CONFIG
    if not path.exists():
        return
    doc = read_config_file(path)
    written = {k: doc.get(k) for k in ("algo", "train")}
    diffs = config_differences(written, saved)
    if "seed" in doc and not _same(doc["seed"], saved.get("train", {}).get("seed")):
        diffs.append(f"seed ({doc['seed']!r} vs {saved.get('train', {}).get('seed')!r})")
    if diffs:
        raise ValueError(
            f"{path} and {path.parent / CHECKPOINT} disagree on {', '.join(diffs)} "
            f"(config.json vs checkpoint); a resume continues the checkpoint's run and may "
            f"change only total_steps (--steps): restore config.json, or start a new run"
        )


def read_config_file(path: str | os.PathLike) -> dict:
    """A run's ``config.json`` as a dict, or a ValueError naming the file."""
    try:
        doc = read_json(path)
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ValueError(f"{path}: cannot read it as JSON ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("algo"), dict):
        raise ValueError(f"{path}: expected an object with 'algo' and 'train' objects")
    if not isinstance(doc.get("train"), dict):
        raise ValueError(f"{path}: expected an object with 'algo' and 'train' objects")
    return doc


# ------------------------------------------------------------ trusted names
def imports_code(env_name: str) -> bool:
    """Whether building ``env_name`` imports and calls a named object (``module:attr``)."""
    return ":" in env_name


def check_env_trusted(saved: str, given: str | None, trust: bool, source) -> None:
    """ValueError unless the environment ``saved``, read from file ``source``, may be built (D-183).

    A registry or PettingZoo name is always fine.  A ``module:attr`` name
    would import ``module`` and call ``attr``: only when the caller gives the
    same name again (``given``, ``--env``) or trusts the file (``--trust-env``).
    A ``given`` name that differs from ``saved`` is refused too: a run is
    continued or evaluated in its own environment.
    """
    if given is not None and given != saved:
        raise ValueError(
            f"--env {given!r}: {source} was trained on {saved!r}; give that name or none"
        )
    if imports_code(saved) and given is None and not trust:
        raise ValueError(
            f"{source} names the environment {saved!r}, a 'module:attr' factory that would be "
            f"imported and called; to run it, give it again (--env {saved}) or pass --trust-env"
        )


# ------------------------------------------------------------- checkpoints
def read_checkpoint_file(
    path: str | os.PathLike, reader=read_npz
) -> tuple[dict[str, np.ndarray], dict]:
    """``(arrays, meta)`` of a checkpoint, or a ValueError naming the file and the fault.

    Catches what a truncated or corrupted ``.npz`` raises (not a zip, a bad
    CRC, a damaged array header) and a missing or unreadable ``meta``.
    ``reader(path)`` loads the arrays (``io.read_npz``).
    """
    path = Path(path)
    expected = "expected a checkpoint.npz written by vm3ac train"
    try:
        arrays = reader(path)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such checkpoint") from None
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path}: truncated or corrupted ({_fault(e)}); {expected}") from None
    if "meta" not in arrays:
        raise ValueError(f"{path}: no 'meta' entry; {expected}")
    try:
        meta = from_json_array(arrays["meta"])
    except ValueError as e:
        raise ValueError(f"{path}: unreadable 'meta' entry ({_fault(e)}); {expected}") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("config"), dict):
        raise ValueError(f"{path}: its 'meta' has no 'config' object; {expected}")
    return arrays, meta


def read_checkpoint_meta(path: str | os.PathLike) -> dict:
    """Only the ``meta`` of a checkpoint (the arrays are not read), or a ValueError."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            entry = data["meta"]
    except FileNotFoundError:
        raise ValueError(f"{path}: no such checkpoint") from None
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path}: truncated or corrupted ({_fault(e)})") from None
    try:
        meta = from_json_array(entry)
    except ValueError as e:
        raise ValueError(f"{path}: unreadable 'meta' entry ({_fault(e)})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("config"), dict):
        raise ValueError(f"{path}: its 'meta' has no 'config' object")
    return meta


def read_checkpoint_evals(path: str | os.PathLike) -> np.ndarray:
    """The evaluation rows ``(R, C)`` of a checkpoint (its ``evals`` entry), or a ValueError."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            rows = np.asarray(data["evals"], dtype=np.float64)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such checkpoint") from None
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path}: truncated or corrupted ({_fault(e)})") from None
    if rows.ndim != 2:
        raise ValueError(f"{path}: its 'evals' entry has shape {rows.shape}, expected (R, C)")
    return rows


def _fault(e: BaseException) -> str:
    text = re.sub(r"\s+", " ", str(e)).strip()
    return f"{type(e).__name__}: {text}" if text else type(e).__name__
