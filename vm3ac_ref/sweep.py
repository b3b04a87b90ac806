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
``<root>/<env>[-<K>=<v>...]/<algo>[-<axis>=<value>...]/s<seed>`` (a grid key ``env.K``
is an environment argument and its value goes in the ``<env>`` part).  Two
names for one resolved configuration are run once (the first name); one name
for two configurations is an error, and so is one field under two names
(D-204).  Every key is checked and the runs counted before any is built
(at most ``sweep_spec.MAX_RUNS``, D-205); every run is configured, and its
environment and memory checked, by the functions its ``vm3ac train``
applies, so ``--dry-run`` refuses what a child would refuse (D-203).  A run is

- *complete* when its checkpoint holds ``step >= total_steps``, its
  configuration and ``config.json``'s match the spec (every field but
  ``total_steps``), ``evals.csv`` is exactly the checkpoint's rows and no
  temporary file of an interrupted write is left: skipped (D-200);
- *resumed* when it matches and is not complete: ``vm3ac train --resume DIR
  --steps T``, which continues exactly and rewrites ``config.json`` and
  ``evals.csv`` from the checkpoint (a resume at ``total_steps`` only
  repairs them, D-202);
- *restarted* when it has the ``config.json`` of the spec but no checkpoint
  (a start killed before its first checkpoint, or a run whose checkpoint
  was deleted): ``vm3ac train ... --out DIR``, which starts it again under
  its own lock (D-181);
- *started* when its directory holds no run: ``vm3ac train ... --out DIR``;
- a *conflict* when its files differ from the spec or are refused by the
  checks ``vm3ac train`` applies: reported as a failure and left untouched.

What to do is decided again once the run's sweep lock is held (D-201), and
the sweep never deletes a file of a run itself.  Every run is one process,
``python -m vm3ac_ref train ...`` with one BLAS thread (through
:func:`vm3ac_ref.sweep_child.child_main`, which only ties the process's life
to its launcher's, then calls the CLI), its output appended to
``<root>/_sweep/<name>/train.log``, and an exclusive lock on ``run.lock``
there held while it trains: a second sweep waits for it, then plans the run
from what the first left, so two sweeps never train one run at once and
never undo each other's work.  A failed run is reported with the end of its
log and does not stop the others; the exit status is 1 if any run failed.
The ETA counts warm-up and update-phase steps at their own rates (D-207).
``--backend ray`` runs the same processes as Ray tasks of one CPU each;
:mod:`ray` is imported only then.
"""

from __future__ import annotations

import argparse
import fnmatch
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vm3ac_ref import cost, rundir
from vm3ac_ref.run import env_eval_header, evals_disagreement
from vm3ac_ref.sweep_spec import RunSpec, load_spec

CONFIG, EVALS, CHECKPOINT = rundir.CONFIG, rundir.EVALS, rundir.CHECKPOINT
LOG, LOCK = "train.log", "run.lock"
# Every native thread pool of a run's process limited to one thread (design.md).
ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
# Lines of a failed run's log quoted in its report.
LOG_TAIL = 5
# How a finished run's line says what was done.
DONE_WORDS = {
    "start": "started",
    "restart": "restarted",
    "resume": "resumed",
    "complete": "complete already",
    "conflict": "conflict",
}


# ------------------------------------------------------------- run status
@dataclass(frozen=True)
class Plan:
    """What to do with one run: ``action`` in complete / resume / restart / start / conflict.

    ``steps_done`` is where the run stands (its checkpoint's step, at most
    ``total_steps``); ``checkpoint_step`` the checkpoint's own step (a resume
    continues to the larger of it and ``total_steps``).
    """

    run: RunSpec
    action: str
    detail: str = ""
    steps_done: int = 0
    checkpoint_step: int = 0

    @property
    def steps_to_do(self) -> int:
        """Environment steps this plan trains (0 for complete runs and conflicts)."""
        if self.action in ("complete", "conflict"):
            return 0
        return self.run.total_steps - self.steps_done

    def argv(self) -> list[str]:
        """The ``vm3ac`` arguments that carry the plan out (a start, a restart or a resume)."""
        if self.action == "resume":
            return self.run.resume_argv(max(self.run.total_steps, self.checkpoint_step))
        return self.run.train_argv()  # a restart too: vm3ac train restarts a dead run (D-181)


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


def checkpoint_meta(run_dir: Path) -> dict:
    """The JSON metadata of ``checkpoint.npz`` (step, config, ...), without its arrays."""
    return rundir.read_checkpoint_meta(Path(run_dir) / CHECKPOINT)


def _against_spec(run: RunSpec, saved: Mapping, source: Path) -> str | None:
    """Why the configuration ``saved`` (read from ``source``) is not ``run``'s, or None."""
    diff = _differences({k: saved.get(k) for k in ("algo", "train")}, run.config)
    return f"{source} differs from the spec: " + "; ".join(diff) if diff else None


def _incomplete(run: RunSpec, step: int) -> list[str]:
    """Why a run whose checkpoint matches the spec is not complete (D-200); [] when it is.

    Complete: the checkpoint holds ``step >= total_steps``, ``config.json``
    exists, ``evals.csv`` is exactly the checkpoint's rows, and no temporary
    file of an interrupted write is left.
    """
    d = run.out
    if step < run.total_steps:
        return [f"checkpoint at step {step} of {run.total_steps}"]
    why = [] if (d / CONFIG).is_file() else [f"{d / CONFIG} is missing"]
    try:
        header = env_eval_header(run.config["train"]["env"], run.config["train"]["env_kwargs"])
        disagree = evals_disagreement(d, rundir.read_checkpoint_evals(d / CHECKPOINT), header)
    except ValueError as e:
        disagree = str(e)
    why += [disagree] if disagree else []
    temps = rundir.stale_temporaries(d)
    if temps:
        why.append(f"temporary files of an interrupted write: {', '.join(p.name for p in temps)}")
    return why


def _plan_without_checkpoint(run: RunSpec) -> Plan:
    """A directory with no checkpoint: a start, a restart of a dead start, or a conflict."""
    d = run.out
    if (d / CONFIG).is_file():
        try:
            why = _against_spec(run, rundir.read_config_file(d / CONFIG), d / CONFIG)
        except ValueError as e:
            why = str(e)
        if why:
            return Plan(run, "conflict", why)
    try:
        rundir.check_new_run(d, run.config)  # what the child's vm3ac train checks (D-203)
    except ValueError as e:
        return Plan(run, "conflict", str(e))
    if rundir.classify(d) != rundir.RUN:
        return Plan(run, "start")
    detail = "no checkpoint: vm3ac train starts it again (D-181)"
    if _last_eval_step(d) >= run.total_steps:
        detail += "; its evals.csv reaches total_steps, but no checkpoint shows it (D-200)"
    return Plan(run, "restart", detail)


def _last_eval_step(run_dir: Path) -> int:
    """The step of the last row of ``evals.csv`` (-1 when there is none or it is unreadable)."""
    from vm3ac_ref.io import read_csv

    try:
        header, values = read_csv(run_dir / EVALS)
        return int(values[-1, header.index("step")]) if len(values) else -1
    except (OSError, ValueError, IndexError):
        return -1


def plan_run(run: RunSpec) -> Plan:
    """Decide what to do with ``run`` from its directory (D-200); reads, never writes.

    Without a checkpoint the run is started (restarted when a dead start's
    ``config.json`` is there); with one whose configuration (and
    ``config.json``'s) is the spec's it is complete (:func:`_incomplete`)
    or resumed, a resume at ``total_steps`` rewriting the files that
    disagree; anything else is a conflict, with the message the child's
    own check would give (D-203).
    """
    d = run.out
    try:
        rundir.check_run_dir_path(d)
        if not (d / CHECKPOINT).is_file():
            return _plan_without_checkpoint(run)
        meta = rundir.read_checkpoint_meta(d / CHECKPOINT)
        why = _against_spec(run, meta["config"], d / CHECKPOINT)
        if why is None and (d / CONFIG).is_file():
            why = _against_spec(run, rundir.read_config_file(d / CONFIG), d / CONFIG)
            rundir.check_resume_config(d, meta["config"])  # as the child's resume (D-182)
    except ValueError as e:
        return Plan(run, "conflict", str(e))
    step = meta.get("step")
    if why is None and (isinstance(step, bool) or not isinstance(step, int) or step < 0):
        why = f"{d / CHECKPOINT}: its step {step!r} is not an integer >= 0"
    if why is not None:
        return Plan(run, "conflict", why)
    done = min(step, run.total_steps)
    reasons = _incomplete(run, step)
    if not reasons:
        return Plan(run, "complete", f"checkpoint at step {step}", done, step)
    return Plan(run, "resume", "; ".join(reasons), done, step)


# ------------------------------------------------------------- one run
@dataclass(frozen=True)
class Outcome:
    """A finished run: what was done, ``ok``, seconds taken, and the error (its log's end).

    ``action`` is what the plan made under the run's lock was (D-201);
    ``start_step`` the step it started from and ``steps`` the steps it trained.
    """

    name: str
    action: str
    ok: bool
    seconds: float
    error: str = ""
    start_step: int = 0
    steps: int = 0


def _tail(path: Path, n: int = LOG_TAIL) -> str:
    """The last ``n`` non-empty lines of a text file."""
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return " | ".join([ln for ln in lines if ln.strip()][-n:])


def _lock(run_dir: Path):
    """``run.lock`` of ``run_dir``, open and locked exclusively: waits while another holds it.

    Another sweep holds it for as long as its child trains the run; the
    plan is made only once this lock is held (D-201).
    """
    import fcntl

    f = open(run_dir / LOCK, "a")  # held for the child's life, closed by the caller
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
    except BaseException:
        f.close()
        raise
    return f


def _child(plan: Plan, lock) -> int:
    """Run ``python -m vm3ac_ref.sweep_child PID vm3ac-args`` with one BLAS thread; its status."""
    run, argv = plan.run, plan.argv()
    cmd = [sys.executable, "-m", "vm3ac_ref.sweep_child", str(os.getpid()), *argv]
    with open(run.aside / LOG, "ab") as log:
        log.write(f"# {time.strftime('%Y-%m-%d %H:%M:%S')} vm3ac {' '.join(argv)}\n".encode())
        log.flush()
        return subprocess.run(
            cmd, stdout=log, stderr=log, stdin=subprocess.DEVNULL,
            env={**os.environ, **ONE_THREAD}, pass_fds=(lock.fileno(),), check=False,
        ).returncode  # fmt: skip


def execute(plan: Plan) -> Outcome:
    """Carry out what ``plan.run`` needs, decided again under its lock, in a child process.

    The run's ``run.lock`` is taken first (waiting while another sweep trains
    the run); then the run is planned again from what its directory holds now
    (D-201): complete (done meanwhile) is skipped, a conflict reported, and
    anything else is ``vm3ac train`` in a child holding the lock.  The sweep
    itself never deletes a file of a run.  Never raises for a failed run:
    the outcome says what went wrong.
    """
    run, t0 = plan.run, time.monotonic()

    def done(now: Plan, ok: bool, error: str = "") -> Outcome:
        steps = now.steps_to_do if ok else 0
        return Outcome(
            run.name, now.action, ok, time.monotonic() - t0, error, now.steps_done, steps
        )

    if plan.action == "conflict":
        return done(plan, False, plan.detail)
    try:
        run.aside.mkdir(parents=True, exist_ok=True)
        lock = _lock(run.aside)
    except OSError as e:
        return done(plan, False, f"{run.aside / LOCK}: cannot lock it ({e})")
    try:
        plan = plan_run(run)  # D-201: what the directory holds now, under the lock
        if plan.action in ("complete", "conflict"):
            return done(plan, plan.action == "complete", plan.detail)
        rc = _child(plan, lock)
    except OSError as e:
        return done(plan, False, f"{type(e).__name__}: {e}")
    finally:
        lock.close()
    if rc != 0:
        return done(plan, False, f"exit status {rc}: {_tail(run.aside / LOG)}")
    return done(plan, True)


# ---------------------------------------------------------------- backends
def _duration(seconds: float) -> str:
    """``h:mm:ss`` (``?`` when unknown)."""
    if seconds != seconds or seconds == float("inf"):
        return "?"
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def phase_seconds(run: RunSpec, start_step: int) -> dict[str, tuple[float, int]]:
    """Seconds and steps of warm-up and of update phase that ``run``'s evals.csv shows (D-207).

    Between two consecutive rows at steps ``s0 < s1`` (both after
    ``start_step``, the step this session started from) the run took
    ``wall1 - wall0`` seconds for ``s1 - s0`` steps, of warm-up when
    ``s1 <= warmup_steps`` and of the update phase when ``s0 >= warmup_steps``
    (an interval across the boundary counts for neither).
    """
    from vm3ac_ref.io import read_csv

    out = {"warmup": (0.0, 0), "update": (0.0, 0)}
    try:
        header, values = read_csv(run.out / EVALS)
        s, w = values[:, header.index("step")], values[:, header.index("wall_time")]  # (R,)
    except (OSError, ValueError):
        return out
    warmup = run.config["train"]["warmup_steps"]
    keep = s[:-1] >= start_step  # (R-1,) intervals of this session
    ds, dw = np.diff(s)[keep], np.diff(w)[keep]
    lo, hi = s[:-1][keep], s[1:][keep]
    for phase, mask in (("warmup", hi <= warmup), ("update", lo >= warmup)):
        out[phase] = (float(dw[mask].sum()), int(ds[mask].sum()))
    return out


def steps_left(plan: Plan) -> dict[str, int]:
    """Warm-up and update-phase steps ``plan`` has still to train (steps ``s <= warmup_steps``
    are warm-up)."""
    warmup, total = plan.run.config["train"]["warmup_steps"], plan.run.total_steps
    if plan.action in ("complete", "conflict"):
        return {"warmup": 0, "update": 0}
    done = plan.steps_done
    return {
        "warmup": max(min(total, warmup) - done, 0),
        "update": max(total - max(done, warmup), 0),
    }


class Progress:
    """One line per finished run, with the totals and an ETA from each phase's rate (D-207).

    The ETA is (warm-up steps left) x (seconds per warm-up step) + (update
    steps left) x (seconds per update step), over the workers; the rates are
    measured from the ``evals.csv`` rows of the runs finished so far, so the
    fast warm-up steps no longer stand for the slow update steps.  ``?``
    while a needed rate has not been measured.
    """

    def __init__(self, plans: Sequence[Plan], workers: int, stream):
        self.left = {p.run.name: p for p in plans}
        self.total, self.workers, self.stream = len(plans), max(int(workers), 1), stream
        self.done = self.failed = 0
        self.measured = {"warmup": [0.0, 0], "update": [0.0, 0]}  # phase -> [seconds, steps]
        self.t0 = time.monotonic()

    def eta(self) -> float:
        """Seconds until every plan left is done (nan when a needed rate is unknown)."""
        left = {"warmup": 0, "update": 0}
        for p in self.left.values():
            for phase, n in steps_left(p).items():
                left[phase] += n
        seconds = 0.0
        for phase, n in left.items():
            spent, steps = self.measured[phase]
            if n:
                seconds += n * spent / steps if steps else float("nan")
        return seconds / self.workers

    def finished(self, out: Outcome) -> None:
        """Count ``out``, measure its rates and print its line."""
        plan = self.left.pop(out.name)
        self.done += 1
        self.failed += not out.ok
        if out.ok and out.steps:
            for phase, (spent, steps) in phase_seconds(plan.run, out.start_step).items():
                self.measured[phase][0] += spent
                self.measured[phase][1] += steps
        what = DONE_WORDS.get(out.action, out.action)
        status = f"done ({what}, {out.steps} steps)" if out.ok else f"FAILED: {out.error}"
        print(
            f"[{self.done}/{self.total}] {out.name}: {status} in {_duration(out.seconds)} | "
            f"{self.failed} failed | elapsed {_duration(time.monotonic() - self.t0)} | "
            f"ETA {_duration(self.eta())}",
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
    """The runs whose name matches one of the glob ``patterns`` (all when none).

    A pattern that matches no run is an error (a typo would otherwise select
    nothing and exit 0), and so is a sweep without runs (D-205).
    """
    if not runs:
        raise ValueError("the spec selects no run")
    if not patterns:
        return list(runs)
    for p in patterns:
        if not any(fnmatch.fnmatchcase(r.name, p) for r in runs):
            raise ValueError(
                f"--only {p!r} matches none of the {len(runs)} runs (their names look like "
                f"{runs[0].name!r})"
            )
    return [r for r in runs if any(fnmatch.fnmatchcase(r.name, p) for p in patterns)]


def check_runs(runs: Sequence[RunSpec], memory: bool = True) -> None:
    """The checks each run's ``vm3ac train`` applies once its environment is built (D-203).

    Each distinct environment (name and ``--env-set`` arguments) is built
    once with the child's own factory (``run.default_env_factory``: an
    argument the constructor refuses is a ValueError naming it, D-206) and
    closed; with ``memory``, each run's configuration is compared with the
    memory available here by the child's own ``memory.check_memory``
    (D-184), which is what a child on this machine does.  The first failure
    is a ValueError naming the run.
    """
    from vm3ac_ref.algorithms import RunConfig
    from vm3ac_ref.memory import check_memory
    from vm3ac_ref.run import default_env_factory, env_dims

    dims: dict[str, object] = {}
    for run in runs:
        config = RunConfig.from_dict(run.config)
        key = repr((config.train.env, sorted(config.train.env_kwargs.items())))
        try:
            if key not in dims:
                env = default_env_factory(config)
                try:
                    dims[key] = env_dims(env)
                finally:
                    env.close()
            if memory:
                check_memory(config, dims[key])
        except ValueError as e:
            raise ValueError(f"run {run.name}: {e}") from None


def remaining_cost(plans: Sequence[Plan]) -> cost.Estimate:
    """Core-hours of the steps the plans still train, at the rates measured (D-282).

    Each run counts ``steps_to_do`` environment steps at the rate of its
    ``(env, algo, dtype)`` in :mod:`vm3ac_ref.cost` (the loaded machine, two
    runs at a time), times that setting's evaluation overhead at the run's
    ``eval_episodes`` and ``eval_every`` where it was measured; a setting with
    no measured rate is listed as unknown, never guessed.
    """
    items = []
    for p in plans:
        if p.steps_to_do == 0:
            continue
        train, algo = p.run.config["train"], p.run.config["algo"]
        key = (p.run.env, algo["algo"], algo["dtype"])
        over = cost.eval_overhead(*key, train["eval_episodes"], train["eval_every"])
        effective = p.steps_to_do * (1.0 if math.isnan(over) else over)  # steps at bench time
        items.append((*key, round(effective)))
    return cost.estimate_core_hours(items)


def run_sweep(
    spec,
    jobs: int | None = None,
    backend: str = "local",
    ray_address: str | None = None,
    dry_run: bool = False,
    only: Sequence[str] | None = None,
    stream=None,
) -> int:
    """Check and plan every run of ``spec``, print the plan, run what is left; 0 iff none failed.

    Everything a child would refuse is refused here first, ``--dry-run``
    included (D-203): the spec and every run's configuration
    (:func:`vm3ac_ref.sweep_spec.load_spec`), the selection, the
    environments and the memory (:func:`check_runs`; the memory only when
    the runs run on this machine, not on a Ray cluster at ``ray_address``)
    and each run directory (:func:`plan_run`).
    """
    stream = stream or sys.stdout
    if backend not in ("local", "ray"):
        raise ValueError(f"--backend: expected local or ray, got {backend!r}")
    if jobs is not None and jobs < 1:
        raise ValueError(f"--jobs: expected >= 1, got {jobs}")
    sweep = load_spec(spec)
    runs = select(sweep.runs, only)
    check_runs(runs, memory=backend == "local" or not ray_address)
    plans = [plan_run(r) for r in runs]
    counts = {a: sum(p.action == a for p in plans) for a in ("complete", "resume", "restart")}
    counts |= {a: sum(p.action == a for p in plans) for a in ("start", "conflict")}
    print(
        f"sweep {spec}: {len(plans)} runs under {sweep.root}: "
        + ", ".join(f"{n} {a}" for a, n in counts.items()),
        file=stream,
        flush=True,  # the plan is seen before the first run ends
    )
    for name, kept in sweep.duplicates:
        print(f"  {name}: the same configuration as {kept}, run once", file=stream)
    if dry_run:
        for p in plans:
            detail = f" ({p.detail})" if p.detail else ""
            print(f"  {p.action:8s} {p.run.name}{detail}", file=stream)
        print(f"  cost of what is left: {remaining_cost(plans).describe()}", file=stream)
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
