"""Learning curves: mean evaluation return and a 95% t-interval across seeds, per algorithm.

Runs are grouped by the ``algo`` of their ``config.json``; within a group the
curves are compared at the evaluation steps every run of the group has.  At
each such step the band is the two-sided 95% Student-t confidence interval
of the mean over the R runs (seeds), ``mean +- t_{0.975, R-1} s / sqrt(R)``
with ``s`` the sample standard deviation (ddof = 1), decision D-99; a group
of one run has no band.  matplotlib is an optional dependency (the ``plot``
extra) and is imported only when a figure is drawn.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from vm3ac_ref.io import atomic_write_bytes, read_csv, read_json

CONFIDENCE = 0.95
EVALS = "evals.csv"
CONFIG = "config.json"


@dataclass(frozen=True)
class Curve:
    """One algorithm's curve: ``steps (E,)``, ``mean, lo, hi (E,)`` over ``n_runs`` runs."""

    algo: str
    steps: np.ndarray
    mean: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    n_runs: int


def t_band(returns: np.ndarray, confidence: float = CONFIDENCE):
    """Mean and two-sided t-interval over runs: ``returns (R, E)`` -> ``mean, lo, hi (E,)``.

    ``half = t_{(1 + confidence)/2, R-1} * s / sqrt(R)``, ``s`` with ddof = 1
    (D-99).  With R = 1 the band collapses onto the mean.
    """
    r = np.asarray(returns, dtype=np.float64)
    if r.ndim != 2 or r.shape[0] < 1 or r.shape[1] < 1:
        raise ValueError(f"returns: expected shape (R, E) with R, E >= 1, got {r.shape}")
    mean = r.mean(axis=0)  # (E,)
    if r.shape[0] == 1:
        return mean, mean.copy(), mean.copy()
    n = r.shape[0]
    t_crit = stats.t.ppf(0.5 + confidence / 2, n - 1)  # D-99
    half = t_crit * r.std(axis=0, ddof=1) / np.sqrt(n)  # (E,)
    return mean, mean - half, mean + half


def read_run(run_dir) -> tuple[str, np.ndarray, np.ndarray]:
    """``(algo, steps (E,), return_mean (E,))`` of one run directory."""
    d = Path(run_dir)
    if not (d / CONFIG).is_file() or not (d / EVALS).is_file():
        raise ValueError(f"{d}: expected a run directory with {CONFIG} and {EVALS}")
    try:
        doc = read_json(d / CONFIG)
    except ValueError as e:
        raise ValueError(f"{d / CONFIG}: cannot read it as JSON ({e})") from None
    algo = doc.get("algo") if isinstance(doc, dict) else None
    algo = algo.get("algo") if isinstance(algo, dict) else None
    if not isinstance(algo, str):
        raise ValueError(f"{d / CONFIG}: expected the field algo.algo (the algorithm's name)")
    try:
        header, values = read_csv(d / EVALS)  # (E, C)
    except ValueError as e:
        raise ValueError(f"{d / EVALS}: expected a table of numbers with a header ({e})") from None
    if "step" not in header or "return_mean" not in header:
        raise ValueError(f"{d / EVALS}: expected columns step and return_mean, got {header}")
    return algo, values[:, header.index("step")], values[:, header.index("return_mean")]


def group_curves(run_dirs) -> list[Curve]:
    """One :class:`Curve` per algorithm, at the evaluation steps common to its runs."""
    groups: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for d in run_dirs:
        algo, steps, ret = read_run(d)
        groups.setdefault(algo, []).append((steps, ret))
    curves = []
    for algo, runs in sorted(groups.items()):
        common = runs[0][0]
        for steps, _ in runs[1:]:
            common = np.intersect1d(common, steps)  # (E,)
        if common.size == 0:
            raise ValueError(f"algo {algo}: its runs share no evaluation step")
        table = np.stack([ret[np.searchsorted(steps, common)] for steps, ret in runs])  # (R, E)
        mean, lo, hi = t_band(table)
        curves.append(Curve(algo, common, mean, lo, hi, len(runs)))
    return curves


def _pyplot():
    """matplotlib's pyplot on the non-interactive Agg backend, or a clear error."""
    try:
        import matplotlib
    except ImportError:
        raise ImportError(
            "plotting needs matplotlib: pip install vm3ac-ref[plot]  (or pip install -e '.[plot]')"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_runs(run_dirs, out_png, title: str | None = None) -> list[Curve]:
    """Draw every algorithm's mean evaluation return and 95% band into ``out_png``."""
    if not run_dirs:
        raise ValueError("plot_runs: expected at least one run directory")
    curves = group_curves(run_dirs)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for c in curves:
        (line,) = ax.plot(c.steps, c.mean, label=f"{c.algo} (n={c.n_runs})")
        ax.fill_between(c.steps, c.lo, c.hi, color=line.get_color(), alpha=0.25, linewidth=0)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return (mean over agents)")
    ax.set_title(title or "mean and 95% t-interval across seeds")
    ax.legend()
    fig.tight_layout()
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=120)
    plt.close(fig)
    atomic_write_bytes(out_png, png.getvalue())
    return curves
