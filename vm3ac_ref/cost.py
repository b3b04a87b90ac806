"""Measured training throughput and the core-hours of the runs that remain (D-222).

Nothing of the package is imported (a floor-1 module, README "Layout"): the
numbers are a table, each with its source and date, and the estimate is
arithmetic.  One run uses one core (one BLAS thread, D-185), so a run of
``T`` environment steps at ``r`` steps per second costs ``T / r / 3600``
core-hours.  A setting without a measurement is reported as unknown, never
guessed from another.

Sources (all rates are environment steps per second of ``vm3ac train`` with
the paper's networks, batch 128, one gradient step per environment step,
float32 unless the key says float64):

- ``benchmark-loaded``: ``python benchmarks/train.py`` on the 2-core
  reference machine with the other core busy (``docs/results.md``, "End to
  end", the table "on the loaded machine before D-197"; CPU time of the
  process, evaluation every 5,000 steps and a checkpoint every 10,000 charged
  per step), 2026-12-18;
- ``benchmark-idle``: the same on the idle machine with the current engine
  (``docs/results.md``, the first table of "End to end"), 2026-12-18;
- ``runs-20k``: the committed 20k-step runs of ``experiments/results/``
  (two runs at a time on the same 2-core machine while it was also used for
  development; wall clock from the evaluation at step 2,000 to the one at
  20,000 in ``evals.csv``, so warm-up excluded and an evaluation of 10
  episodes every 2,000 steps included), the median over the runs of the
  paper's configuration (all seeds, every beta and ``mi_coef``), 2026-12-18.

- ``runs-coordination``: the committed runs of the coordination games
  (``experiments/results/coordination/``, 2,000 steps each, two at a time):
  ``total_steps`` over the wall time at the last evaluation, the median over
  every configuration of the algorithm, 2026-12-22.

The estimate uses the condition ``loaded`` (every core busy, as on a
cluster running one run per core): ``benchmark-loaded`` where it exists,
else ``runs-20k``, else ``runs-coordination``.  ``idle`` uses ``benchmark-idle`` only.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

SOURCES = {
    "benchmark-loaded": "benchmarks/train.py, other core busy (docs/results.md), 2026-12-18",
    "benchmark-idle": "benchmarks/train.py, idle machine (docs/results.md), 2026-12-18",
    "runs-20k": "wall clock of the committed 20k runs (experiments/results/), 2026-12-18",
    "runs-coordination": "wall clock of the committed coordination runs, 2026-12-22",
}
CONDITIONS = {
    "loaded": ("benchmark-loaded", "runs-20k", "runs-coordination"),
    "idle": ("benchmark-idle",),
}
DTYPES = ("float32", "float64")

# (env, algo, dtype) -> environment steps per second, per source (module docstring).
BENCHMARK_LOADED = {
    ("cn3", "vm3ac", "float32"): 76.3,
    ("cn3", "vm3ac", "float64"): 45.4,
    ("cn3", "ma-sac", "float32"): 110.0,
    ("cn3", "ma-sac", "float64"): 68.6,
    ("pp3", "vm3ac", "float32"): 84.7,
    ("pp3", "vm3ac", "float64"): 47.7,
    ("pp3", "ma-sac", "float32"): 115.5,
    ("pp3", "ma-sac", "float64"): 62.8,
    ("mw3", "vm3ac", "float32"): 57.2,
    ("mw3", "vm3ac", "float64"): 34.3,
    ("mw3", "ma-sac", "float32"): 71.1,
    ("mw3", "ma-sac", "float64"): 46.8,
}
BENCHMARK_IDLE = {
    ("cn3", "vm3ac", "float32"): 105.3,
    ("cn3", "ma-sac", "float32"): 153.6,
    ("pp3", "vm3ac", "float32"): 95.9,
    ("pp3", "ma-sac", "float32"): 142.2,
    ("mw3", "vm3ac", "float32"): 78.5,
    ("mw3", "ma-sac", "float32"): 98.5,
}
RUNS_20K = {
    ("cn3", "vm3ac", "float32"): 85.4,
    ("cn3", "vm3ac", "float64"): 41.0,
    ("cn3", "ma-sac", "float32"): 64.3,
    ("cn3", "ma-sac", "float64"): 52.0,
    ("cn3", "ma-ac", "float32"): 64.1,
    ("cn3", "i-sac", "float32"): 70.3,
    ("cn3", "maddpg", "float32"): 129.7,
    ("pp2", "vm3ac", "float32"): 90.0,
    ("pp2", "ma-sac", "float32"): 106.2,
    ("pp2", "ma-ac", "float32"): 138.8,
    ("pp2", "i-sac", "float32"): 148.3,
    ("pp2", "maddpg", "float32"): 255.5,
    ("pp2", "maven", "float32"): 160.8,
    ("pp3", "vm3ac", "float32"): 95.2,
    ("pp3", "ma-sac", "float32"): 121.8,
    ("pp3", "ma-ac", "float32"): 125.8,
    ("pp3", "i-sac", "float32"): 113.7,
    ("pp3", "maddpg", "float32"): 190.3,
    ("pp3", "maven", "float32"): 121.1,
    ("pp4", "vm3ac", "float32"): 55.2,
    ("pp4", "ma-sac", "float32"): 93.9,
    ("pp4", "ma-ac", "float32"): 75.0,
    ("pp4", "i-sac", "float32"): 65.7,
    ("pp4", "maddpg", "float32"): 101.1,
    ("mw3", "vm3ac", "float32"): 70.9,
    ("mw3", "vm3ac-z0", "float32"): 70.5,
    ("mw3", "ma-sac", "float32"): 84.7,
    ("mw3", "ma-ac", "float32"): 90.6,
    ("mw3", "i-sac", "float32"): 84.7,
    ("mw3", "maddpg", "float32"): 133.9,
    ("mw3", "maven", "float32"): 65.0,
    ("mw4", "vm3ac", "float32"): 52.3,
    ("mw4", "maven", "float32"): 62.2,
}
TABLES = {"benchmark-loaded": BENCHMARK_LOADED, "benchmark-idle": BENCHMARK_IDLE}
TABLES["runs-20k"] = RUNS_20K
# The committed coordination runs (experiments/results/coordination/, 2,000 steps each, two
# at a time on the shared 2-core machine): total_steps over the wall time at the last
# evaluation (warm-up and the evaluations included), the median per (env, algo, dtype)
# over every configuration of the algorithm (beta, entropy_estimator), 2026-12-22.
RUNS_COORDINATION = {
    ("coordination-n2", "ma-sac", "float32"): 186.8,
    ("coordination-n2", "maddpg", "float32"): 269.0,
    ("coordination-n2", "vm3ac", "float32"): 141.7,
    ("coordination-n2", "vm3ac-z0", "float32"): 203.4,
    ("overgen-n2", "ma-sac", "float32"): 117.5,
    ("overgen-n2", "maddpg", "float32"): 336.3,
    ("overgen-n2", "vm3ac", "float32"): 101.7,
}
TABLES["runs-coordination"] = RUNS_COORDINATION
# Share of a training step spent in evaluation at the benchmark's 10 episodes every 5,000
# steps (docs/results.md, the loaded table's "eval" column), for eval_overhead.
EVAL_SHARE = {
    ("cn3", "vm3ac", "float32"): 0.005,
    ("cn3", "vm3ac", "float64"): 0.003,
    ("cn3", "ma-sac", "float32"): 0.007,
    ("cn3", "ma-sac", "float64"): 0.004,
    ("pp3", "vm3ac", "float32"): 0.009,
    ("pp3", "vm3ac", "float64"): 0.005,
    ("pp3", "ma-sac", "float32"): 0.013,
    ("pp3", "ma-sac", "float64"): 0.008,
    ("mw3", "vm3ac", "float32"): 0.032,
    ("mw3", "vm3ac", "float64"): 0.024,
    ("mw3", "ma-sac", "float32"): 0.049,
    ("mw3", "ma-sac", "float64"): 0.033,
}
BENCH_EVAL_EPISODES, BENCH_EVAL_EVERY = 10, 5_000


@dataclass(frozen=True)
class Rate:
    """A measured rate: environment steps per second and the source it comes from."""

    steps_per_second: float
    source: str


def rate(env: str, algo: str, dtype: str, condition: str = "loaded") -> Rate | None:
    """The measured rate of ``(env, algo, dtype)`` under ``condition``, or None (unknown)."""
    if condition not in CONDITIONS:
        raise ValueError(f"condition: expected one of {tuple(CONDITIONS)}, got {condition!r}")
    if dtype not in DTYPES:
        raise ValueError(f"dtype: expected one of {DTYPES}, got {dtype!r}")
    for source in CONDITIONS[condition]:
        r = TABLES[source].get((env, algo, dtype))
        if r is not None:
            return Rate(r, source)
    return None


@dataclass(frozen=True)
class Estimate:
    """Core-hours of the runs with a measured rate, and the runs without one."""

    core_hours: float
    known: tuple  # ((env, algo, dtype, steps, Rate, hours), ...)
    unknown: tuple  # ((env, algo, dtype, steps), ...)

    def describe(self) -> str:
        """One line: ``X core-hours for K runs; unknown rate: ...`` (the unknown listed)."""
        text = f"{self.core_hours:.1f} core-hours for {len(self.known)} run(s)"
        if self.unknown:
            counts: dict[tuple, int] = {}
            for env, algo, dtype, _ in self.unknown:
                counts[(env, algo, dtype)] = counts.get((env, algo, dtype), 0) + 1
            listed = ", ".join(f"{e}/{a}/{d} x{n}" for (e, a, d), n in counts.items())
            text += f"; unknown (no measured rate) for {len(self.unknown)} run(s): {listed}"
        return text


def estimate_core_hours(items: Iterable, condition: str = "loaded") -> Estimate:
    """Core-hours of ``items``, each ``(env, algo, dtype, steps_remaining)``.

    ``hours = steps_remaining / rate / 3600`` per item with a measured rate
    (:func:`rate`), summed; items without one are returned as unknown and
    add nothing.  ``steps_remaining`` is an integer >= 0.
    """
    known, unknown, total = [], [], 0.0
    for item in items:
        env, algo, dtype, steps = item
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise ValueError(f"{env}/{algo}/{dtype}: steps_remaining must be an integer >= 0")
        r = rate(env, algo, dtype, condition)
        if r is None:
            unknown.append((env, algo, dtype, steps))
            continue
        hours = steps / r.steps_per_second / 3600.0
        known.append((env, algo, dtype, steps, r, hours))
        total += hours
    return Estimate(total, tuple(known), tuple(unknown))


def eval_overhead(env: str, algo: str, dtype: str, episodes: int, every: int) -> float:
    """Time per training step relative to the benchmark's evaluation protocol (D-223).

    With ``s`` the measured share of evaluation at 10 episodes every 5,000
    steps, evaluating ``episodes`` every ``every`` steps takes
    ``(1 - s) + s (episodes / 10) (5000 / every)`` times the measured time
    per step (an evaluation's cost is proportional to its episodes).  nan
    when ``s`` was not measured for ``(env, algo, dtype)``.
    """
    if episodes < 1 or every < 1:
        raise ValueError(f"episodes, every: expected integers >= 1, got {episodes}, {every}")
    s = EVAL_SHARE.get((env, algo, dtype))
    if s is None:
        return math.nan
    return (1.0 - s) + s * (episodes / BENCH_EVAL_EPISODES) * (BENCH_EVAL_EVERY / every)
