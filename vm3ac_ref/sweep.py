"""``vm3ac sweep``: a grid of training runs from a TOML file, on a local pool or on Ray.

A sweep file names a grid (engineering decision D-185)::

    root = "results/fig3"          # run directories go here (relative to this file)
    total_steps = 100000           # every run's budget (a multiple of eval_every)
    seeds = [0, 1, 2]              # or a count: seeds = 3 means 0, 1, 2
    envs = ["cn3", "pp2"]
    algos = ["vm3ac", "ma-sac"]

    [set]                          # --set overrides of every run (fixed)
    eval_every = 5000

    [grid]                         # --set overrides as axes: every combination
    beta = [0.05, 0.1]

    [env_set]                      # --env-set constructor arguments (fixed)

    [[group]]                      # optional: several grids, each taking the keys
    envs = ["mw3"]                 # above as defaults (set and env_set are merged)
    algos = ["vm3ac-z0"]

Each combination (env, algo, grid point, seed) is one run directory,
``<root>/<env>/<algo>[-<axis>=<value>...]/s<seed>`` (a grid key ``env.K``
is an environment argument and its value goes in the ``<env>`` part).  Two
names for one resolved configuration are run once (the first name); one name
for two configurations is an error.  A run is

- *complete* when its ``config.json`` matches the spec (every field but
  ``total_steps``) and ``evals.csv`` reaches ``total_steps``: skipped;
- *resumed* when it matches and has a checkpoint: ``vm3ac train --resume DIR
  --steps T``;
- *restarted* when it matches but has no checkpoint (killed before the
  first one): its ``config.json`` and ``evals.csv`` are removed, then started;
- *started* when its directory holds no run: ``vm3ac train ... --out DIR``;
- a *conflict* when its ``config.json`` differs from the spec: reported as a
  failure and left untouched.

Every run is one process, ``python -m vm3ac_ref train ...`` with one BLAS
thread (through :func:`vm3ac_ref.sweep_child.child_main`, which only ties the process's life to
its launcher's, then calls the CLI), its output appended to
``<root>/_sweep/<name>/train.log``, and an exclusive lock on ``run.lock``
there held while it trains, so two sweeps never train one run at once.  A failed run is reported
with the end of its log and does not stop the others; the exit status is 1
if any run failed.  ``--backend ray`` runs the same processes as Ray tasks
of one CPU each; :mod:`ray` is imported only then.
"""

from __future__ import annotations

import argparse
import fnmatch
import os
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from vm3ac_ref.sweep_spec import RunSpec, load_spec

CONFIG, EVALS, CHECKPOINT = "config.json", "evals.csv", "checkpoint.npz"
LOG, LOCK = "train.log", "run.lock"
# Every native thread pool of a run's process limited to one thread (design.md).
ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
# Lines of a failed run's log quoted in its report.
LOG_TAIL = 5


# ------------------------------------------------------------- run status
@dataclass(frozen=True)
class Plan:
    """What to do with one run: ``action`` in complete / resume / restart / start / conflict."""

    run: RunSpec
    action: str
    detail: str = ""
    steps_done: int = 0

    @property
    def steps_to_do(self) -> int:
        """Environment steps this plan trains (0 for complete runs and conflicts)."""
        if self.action in ("complete", "conflict"):
            return 0
        return self.run.total_steps - self.steps_done


def _differences(saved: Mapping, expected: Mapping, prefix: str = "") -> list[str]:
    """``section.field (run X, spec Y)`` for every field that differs, ``total_steps`` aside."""
    out = []
    for key in sorted(set(saved) | set(expected)):
        if key == "total_steps":
            continue
        a, b = saved.get(key, "<absent>"), expected.get(key, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict) and key in ("algo", "train"):
            out += _differences(a, b, f"{key}.")
        elif a != b:
            out.append(f"{prefix}{key} (run {a!r}, spec {b!r})")
    return out


def _last_eval_step(run_dir: Path) -> int:
    """The step of the last row of ``evals.csv`` (-1 when there is none)."""
    from vm3ac_ref.io import read_csv

    if not (run_dir / EVALS).is_file():
        return -1
    header, values = read_csv(run_dir / EVALS)
    return int(values[-1, header.index("step")]) if len(values) else -1


def checkpoint_meta(run_dir: Path) -> dict:
    """The JSON metadata of ``checkpoint.npz`` (step, config, ...), without its arrays."""
    import numpy as np

    from vm3ac_ref.io import from_json_array

    try:
        with np.load(run_dir / CHECKPOINT, allow_pickle=False) as data:
            return from_json_array(data["meta"])
    except (OSError, KeyError, ValueError) as e:
        raise ValueError(f"{run_dir / CHECKPOINT}: unreadable checkpoint ({e})") from None


def plan_run(run: RunSpec) -> Plan:
    """Decide what to do with ``run`` from its directory (module docstring).

    The configuration compared with the spec is ``config.json``'s, or the
    checkpoint's when a run was stopped after its first checkpoint but
    before ``config.json`` was written.
    """
    from vm3ac_ref.io import read_json

    d = run.out
    has_config, has_ckpt = (d / CONFIG).is_file(), (d / CHECKPOINT).is_file()
    if not (has_config or has_ckpt):
        return Plan(run, "start")
    try:
        meta = checkpoint_meta(d) if has_ckpt else None
    except ValueError as e:
        return Plan(run, "conflict", str(e))
    saved, source = (
        (read_json(d / CONFIG), d / CONFIG) if has_config else (meta["config"], d / CHECKPOINT)
    )
    diff = _differences({k: saved.get(k) for k in ("algo", "train")}, run.config)
    if diff:
        return Plan(run, "conflict", f"{source} differs from the spec: " + "; ".join(diff))
    last = _last_eval_step(d)
    if last >= run.total_steps:
        return Plan(run, "complete", f"evaluated at step {last}", run.total_steps)
    if meta is not None:
        step = int(meta["step"])
        return Plan(run, "resume", f"from step {step}", min(step, run.total_steps))
    return Plan(run, "restart", "no checkpoint yet: starting again")


# ------------------------------------------------------------- one run
@dataclass(frozen=True)
class Outcome:
    """A finished run: ``ok``, seconds taken, and the error (the end of its log) if not ok."""

    name: str
    action: str
    ok: bool
    seconds: float
    error: str = ""


def _tail(path: Path, n: int = LOG_TAIL) -> str:
    """The last ``n`` non-empty lines of a text file."""
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return " | ".join([ln for ln in lines if ln.strip()][-n:])


def _lock(run_dir: Path):
    """An open ``run.lock`` of ``run_dir`` locked exclusively, or None if another holds it."""
    import fcntl

    f = open(run_dir / LOCK, "a")  # held for the child's life, closed by the caller
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        return None
    return f


def execute(plan: Plan) -> Outcome:
    """Carry out ``plan`` in a child process (one BLAS thread), holding the run's lock.

    Never raises for a failed run: the outcome says what went wrong.
    """
    run, t0 = plan.run, time.monotonic()

    def done(ok: bool, error: str = "") -> Outcome:
        return Outcome(run.name, plan.action, ok, time.monotonic() - t0, error)

    if plan.action == "conflict":
        return done(False, plan.detail)
    run.aside.mkdir(parents=True, exist_ok=True)
    lock = _lock(run.aside)
    if lock is None:
        return done(False, f"{run.aside / LOCK} is held: another sweep is training this run")
    try:
        if plan.action == "restart":
            for name in (CONFIG, EVALS):
                (run.out / name).unlink(missing_ok=True)
        argv = run.resume_argv() if plan.action == "resume" else run.train_argv()
        cmd = [sys.executable, "-m", "vm3ac_ref.sweep_child", str(os.getpid()), *argv]
        with open(run.aside / LOG, "ab") as log:
            log.write(f"# {time.strftime('%Y-%m-%d %H:%M:%S')} vm3ac {' '.join(argv)}\n".encode())
            log.flush()
            rc = subprocess.run(
                cmd, stdout=log, stderr=log, stdin=subprocess.DEVNULL,
                env={**os.environ, **ONE_THREAD}, pass_fds=(lock.fileno(),), check=False,
            ).returncode  # fmt: skip
    except OSError as e:
        return done(False, f"{type(e).__name__}: {e}")
    finally:
        lock.close()
    if rc != 0:
        return done(False, f"exit status {rc}: {_tail(run.aside / LOG)}")
    return done(True)


# ---------------------------------------------------------------- backends
def _duration(seconds: float) -> str:
    """``h:mm:ss`` (``?`` when unknown)."""
    if seconds != seconds or seconds == float("inf"):
        return "?"
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Progress:
    """One line per finished run, with the totals and an ETA from the seconds per step so far."""

    def __init__(self, plans: Sequence[Plan], workers: int, stream):
        self.todo = {p.run.name: p for p in plans}
        self.total, self.workers, self.stream = len(plans), max(int(workers), 1), stream
        self.done = self.failed = 0
        self.steps_left = sum(p.steps_to_do for p in plans)
        self.steps_done = 0
        self.busy_seconds = 0.0
        self.t0 = time.monotonic()

    def finished(self, out: Outcome) -> None:
        """Count ``out`` and print its line."""
        plan = self.todo[out.name]
        self.done += 1
        self.failed += not out.ok
        self.steps_left -= plan.steps_to_do
        if out.ok:
            self.steps_done += plan.steps_to_do
            self.busy_seconds += out.seconds
        rate = self.busy_seconds / self.steps_done if self.steps_done else float("nan")
        eta = self.steps_left * rate / self.workers if self.steps_left else 0.0
        what = f"{out.action}ed" if out.action != "resume" else "resumed"
        status = f"done ({what}, {plan.steps_to_do} steps)" if out.ok else f"FAILED: {out.error}"
        print(
            f"[{self.done}/{self.total}] {out.name}: {status} in {_duration(out.seconds)} | "
            f"{self.failed} failed | elapsed {_duration(time.monotonic() - self.t0)} | "
            f"ETA {_duration(eta)}",
            file=self.stream,
            flush=True,
        )


def run_local(plans: Sequence[Plan], jobs: int, on_done: Callable[[Outcome], None]) -> None:
    """Every plan on a pool of ``jobs`` workers, each waiting on one child process."""
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(execute, p) for p in plans]
        for f in as_completed(futures):
            on_done(f.result())


def run_ray(
    plans: Sequence[Plan], jobs: int | None, address: str | None, on_done: Callable
) -> None:
    """Every plan as a Ray task of one CPU (``ray.init(address)``, or a local Ray).

    An already initialized Ray is used as it is; a local one gets ``jobs``
    CPUs when given.  A task that dies is reported as a failed run.
    """
    try:
        import ray
    except ImportError:
        raise ValueError(
            "--backend ray needs ray: pip install 'vm3ac-ref[ray]' (or pip install -e '.[ray]')"
        ) from None
    if not ray.is_initialized():
        if address:
            ray.init(address=address)
        else:
            ray.init(num_cpus=jobs, include_dashboard=False, log_to_driver=False)
    task = ray.remote(num_cpus=1, max_retries=0)(execute)
    pending = {task.remote(p): p for p in plans}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        plan = pending.pop(ready[0])
        try:
            out = ray.get(ready[0])
        except Exception as e:  # a lost worker is one failed run
            out = Outcome(plan.run.name, plan.action, False, 0.0, f"ray task failed: {e}")
        on_done(out)


def select(runs: Sequence[RunSpec], patterns: Sequence[str] | None) -> list[RunSpec]:
    """The runs whose name matches one of the glob ``patterns`` (all when none)."""
    if not patterns:
        return list(runs)
    return [r for r in runs if any(fnmatch.fnmatchcase(r.name, p) for p in patterns)]


def run_sweep(
    spec,
    jobs: int | None = None,
    backend: str = "local",
    ray_address: str | None = None,
    dry_run: bool = False,
    only: Sequence[str] | None = None,
    stream=None,
) -> int:
    """Plan every run of ``spec``, print the plan, run what is left; 0 iff no run failed."""
    stream = stream or sys.stdout
    if backend not in ("local", "ray"):
        raise ValueError(f"--backend: expected local or ray, got {backend!r}")
    if jobs is not None and jobs < 1:
        raise ValueError(f"--jobs: expected >= 1, got {jobs}")
    sweep = load_spec(spec)
    plans = [plan_run(r) for r in select(sweep.runs, only)]
    counts = {a: sum(p.action == a for p in plans) for a in ("complete", "resume", "restart")}
    counts |= {a: sum(p.action == a for p in plans) for a in ("start", "conflict")}
    print(
        f"sweep {spec}: {len(plans)} runs under {sweep.root}: "
        + ", ".join(f"{n} {a}" for a, n in counts.items()),
        file=stream,
    )
    for name, kept in sweep.duplicates:
        print(f"  {name}: the same configuration as {kept}, run once", file=stream)
    if dry_run:
        for p in plans:
            detail = f" ({p.detail})" if p.detail else ""
            print(f"  {p.action:8s} {p.run.name}{detail}", file=stream)
        return 0
    todo = [p for p in plans if p.action != "complete"]
    workers = jobs or os.cpu_count() or 1
    progress = Progress(todo, workers, stream)
    if backend == "local":
        run_local(todo, workers, progress.finished)
    else:
        run_ray(todo, jobs, ray_address, progress.finished)
    print(
        f"sweep {spec}: {len(todo) - progress.failed} of {len(todo)} runs finished, "
        f"{progress.failed} failed, {counts['complete']} were complete already",
        file=stream,
    )
    return 1 if progress.failed else 0


# ---------------------------------------------------------------- the CLI
def add_subparser(sub) -> None:
    """``vm3ac sweep SPEC [--jobs K] [--backend local|ray] [--ray-address A] [--dry-run]``."""
    s = sub.add_parser("sweep", help="run a grid of training runs from a TOML file")
    s.add_argument("spec", help="the sweep's TOML file")
    s.add_argument("--jobs", type=int, help="runs at once (default: the number of cores)")
    s.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="a local pool of processes (default) or Ray tasks of one CPU each",
    )
    s.add_argument("--ray-address", dest="ray_address", help="ray.init(address=...)")
    s.add_argument("--dry-run", action="store_true", help="list the runs and what would happen")
    s.add_argument("--only", nargs="+", metavar="GLOB", help="only runs whose name matches")


def cmd_sweep(args: argparse.Namespace) -> int:
    """``vm3ac sweep``: exit status 0 when every run finished, 1 when one failed."""
    return run_sweep(args.spec, args.jobs, args.backend, args.ray_address, args.dry_run, args.only)
