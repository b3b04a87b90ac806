"""The field's statistics for comparing training runs (Agarwal et al. 2021, as ``rliable``).

NumPy and SciPy only; nothing of RL (a floor-1 module, README "Layout").
Scores are a matrix ``scores (R, M)``: R runs (seeds) of one arm on each of
M tasks (settings), ``scores[r, m]`` the score of run r on task m -- the
layout of ``rliable``.  A single setting is ``M = 1``.

- :func:`iqm`, :func:`mean_of_tasks`: the point estimates (``rliable``'s
  ``aggregate_iqm`` and ``aggregate_mean``), also over a leading axis of
  bootstrap replicates;
- :func:`stratified_bootstrap_ci`: percentile intervals, resampling runs with
  replacement within each task (D-216);
- :func:`probability_of_improvement` and :func:`poi_bootstrap_ci`:
  ``P(X > Y) + 0.5 P(X = Y)`` averaged over tasks, and its interval (D-217);
- :func:`welch_test`, :func:`holm`: the unequal-variance t-test and the
  Holm step-down correction of a family of p-values (D-218);
- :func:`detectable_effect`: the smallest standardized difference a
  two-sided two-sample t-test detects with given power (D-219).

Randomness only from an explicit ``numpy.random.Generator``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

# D-216: bootstrap replicates of every interval.  The Monte-Carlo error of a
# 2.5% percentile with 10,000 replicates is about 0.16% of the bootstrap
# distribution's mass; the cost is a few milliseconds for tens of runs.
DEFAULT_REPS = 10_000
CONFIDENCE = 0.95
ALPHA = 0.05  # D-218: the level of every test and of the detectable effect
POWER = 0.8  # D-219
IQM_CUT = 0.25  # the interquartile mean trims 25% from each end (rliable's aggregate_iqm)
# D-219: the lower tail P(T < -t_c) of a noncentral t is at most P(Z < -nc) (T < 0 needs
# Z + nc < 0); where scipy's nct.cdf returns nan (nc above about 7.6) that bound is
# below this, and the tail is taken as 0.
_NEGLIGIBLE_TAIL = 1e-12


def _scores(scores, name: str = "scores") -> np.ndarray:
    """``scores`` as a float64 ``(R, M)`` matrix; a 1-d ``(R,)`` is one task."""
    s = np.asarray(scores, dtype=np.float64)
    if s.ndim == 1:
        s = s[:, None]  # (R, 1)
    if s.ndim != 2 or s.shape[0] < 1 or s.shape[1] < 1:
        raise ValueError(f"{name}: expected shape (R,) or (R, M) with R, M >= 1, got {s.shape}")
    if not np.isfinite(s).all():
        raise ValueError(f"{name}: expected finite scores, got {s[~np.isfinite(s)][:3]}")
    return s


# ------------------------------------------------------------------ point estimates
def iqm(scores: np.ndarray) -> np.ndarray:
    """Interquartile mean: ``scipy.stats.trim_mean(x, 0.25)`` over all runs and tasks.

    ``x`` is the flattened ``(R, M)`` matrix of the last two axes; with
    ``k = floor(0.25 R M)``, IQM is the mean of the sorted values
    ``x_(k+1) .. x_(RM-k)`` (``rliable.metrics.aggregate_iqm``).  For
    ``R M < 4`` nothing is trimmed and IQM is the mean.

    Parameters
    ----------
    scores : (..., R, M) array; leading axes (bootstrap replicates) are kept.

    Returns
    -------
    (...) array (a 0-d array for a single matrix).
    """
    from scipy import stats  # here: importing scipy.stats costs every CLI start a second

    s = np.asarray(scores, dtype=np.float64)
    flat = s.reshape(*s.shape[:-2], s.shape[-2] * s.shape[-1])  # (..., R M)
    return np.asarray(stats.trim_mean(flat, IQM_CUT, axis=-1))


def mean_of_tasks(scores: np.ndarray) -> np.ndarray:
    """Mean over tasks of the mean over runs: ``(1/M) sum_m (1/R) sum_r s[r, m]``.

    ``rliable.metrics.aggregate_mean``; with equal R per task it is the mean
    of all R M values.  ``scores (..., R, M)`` -> ``(...)``.
    """
    return np.asarray(np.asarray(scores, dtype=np.float64).mean(axis=(-2, -1)))


# ------------------------------------------------------------------ bootstrap
def stratified_resample(scores: np.ndarray, rng: np.random.Generator, reps: int) -> np.ndarray:
    """``reps`` stratified bootstrap samples of ``scores (R, M)``: ``(reps, R, M)``.

    Within each task m (a stratum), R runs are drawn with replacement from
    that task's R runs: ``out[b, :, m] = scores[i_bm, m]`` with
    ``i_bm = rng.integers(0, R, size=(reps, R))`` drawn task after task, in
    task order (the draw ``scipy.stats.bootstrap`` makes for each of
    several independent samples).  Runs never move between tasks.
    """
    s = _scores(scores)
    r, m = s.shape
    out = np.empty((reps, r, m))  # (reps, R, M)
    for task in range(m):  # one draw per stratum (tasks are few; the runs are one array op)
        out[:, :, task] = s[rng.integers(0, r, size=(reps, r)), task]  # (reps, R)
    return out


def _percentile_interval(replicates: np.ndarray, confidence: float) -> tuple[float, float]:
    """The ``(1 -+ c) / 2`` quantiles of ``replicates (reps,)`` (linear interpolation)."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence: expected a value in (0, 1), got {confidence}")
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(replicates, [alpha, 1.0 - alpha])
    return float(lo), float(hi)


def stratified_bootstrap_ci(
    scores: np.ndarray,
    statistic: Callable[[np.ndarray], np.ndarray],
    rng: np.random.Generator,
    reps: int = DEFAULT_REPS,
    confidence: float = CONFIDENCE,
) -> tuple[float, float, float]:
    """``(point, lo, hi)``: a statistic and its stratified percentile bootstrap interval.

    ``point = statistic(scores)``; ``lo, hi`` are the ``(1 - c)/2`` and
    ``(1 + c)/2`` quantiles (linear interpolation, ``np.quantile``) of
    ``statistic`` over ``reps`` stratified resamples
    (:func:`stratified_resample`).  This is ``rliable.library.
    get_interval_estimates(..., method="percentile")`` (whose resampling is
    ``StratifiedBootstrap``), with numpy's quantile and our draws.

    Parameters
    ----------
    scores : (R, M) or (R,) finite scores.
    statistic : maps ``(..., R, M)`` to ``(...)``, e.g. :func:`iqm`, :func:`mean_of_tasks`.
    rng : the generator of the resampling (D-216).
    reps : number of bootstrap replicates (default :data:`DEFAULT_REPS`).
    """
    s = _scores(scores)
    if reps < 1:
        raise ValueError(f"reps: expected at least 1, got {reps}")
    theta = np.asarray(statistic(stratified_resample(s, rng, reps)))  # (reps,)
    return (float(statistic(s)), *_percentile_interval(theta, confidence))


# ------------------------------------------------------------------ probability of improvement
def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + 0.5 P(X = Y), per task over all pairs of runs, averaged over tasks.

    ``(1/M) sum_m (1/(R_x R_y)) sum_{i,j} ([x_im > y_jm] + 0.5 [x_im = y_jm])``:
    the Mann-Whitney U of task m over ``R_x R_y`` (``rliable.metrics.
    probability_of_improvement``).  1 when every run of X beats every run of
    Y, 0.5 for identical samples.

    Parameters
    ----------
    x : (..., R_x, M); y : (..., R_y, M), the same M and broadcastable leading axes.

    Returns
    -------
    (...) array.
    """
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if x.ndim < 2 or y.ndim < 2 or x.shape[-1] != y.shape[-1]:
        raise ValueError(
            f"x, y: expected (..., R_x, M) and (..., R_y, M), got {x.shape}, {y.shape}"
        )
    xi, yj = x[..., :, None, :], y[..., None, :, :]  # (..., R_x, 1, M), (..., 1, R_y, M)
    wins = (xi > yj) + 0.5 * (xi == yj)  # (..., R_x, R_y, M)
    return np.asarray(wins.mean(axis=(-3, -2)).mean(axis=-1))


def poi_bootstrap_ci(
    x: np.ndarray,
    y: np.ndarray,
    rng: np.random.Generator,
    reps: int = DEFAULT_REPS,
    confidence: float = CONFIDENCE,
) -> tuple[float, float, float]:
    """``(point, lo, hi)``: :func:`probability_of_improvement` of X over Y and its interval.

    The runs of X and of Y are resampled independently, each stratified by
    task (X's draws first, then Y's; D-217): two independent samples, as
    ``scipy.stats.bootstrap((x_1..x_M, y_1..y_M), paired=False)`` draws them.
    Percentile interval as in :func:`stratified_bootstrap_ci`.  ``x (R_x, M)``,
    ``y (R_y, M)`` (or 1-d for one task).
    """
    xs, ys = _scores(x, "x"), _scores(y, "y")
    if xs.shape[1] != ys.shape[1]:
        raise ValueError(f"x, y: expected the same number of tasks, got {xs.shape}, {ys.shape}")
    xb = stratified_resample(xs, rng, reps)  # (reps, R_x, M)
    yb = stratified_resample(ys, rng, reps)  # (reps, R_y, M)
    theta = probability_of_improvement(xb, yb)  # (reps,)
    return (float(probability_of_improvement(xs, ys)), *_percentile_interval(theta, confidence))


# ------------------------------------------------------------------ tests
def welch_test(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """``(t, df, p)`` of Welch's two-sided unequal-variance t-test of mean(a) = mean(b).

    ``t = (mean_a - mean_b) / sqrt(v_a/n_a + v_b/n_b)`` with sample
    variances ``v`` (ddof = 1); Welch-Satterthwaite
    ``df = (v_a/n_a + v_b/n_b)^2 / ((v_a/n_a)^2/(n_a - 1) + (v_b/n_b)^2/(n_b - 1))``;
    ``p = 2 sf_t(|t|; df)`` (``scipy.stats.ttest_ind(a, b, equal_var=False)``).
    Undefined (all three nan) when ``n_a < 2``, ``n_b < 2`` or both
    variances are 0 (D-218).  ``a (n_a,)``, ``b (n_b,)``.
    """
    from scipy import stats

    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)  # (n_a,), (n_b,)
    if a.ndim != 1 or b.ndim != 1:
        raise ValueError(f"a, b: expected 1-d samples, got shapes {a.shape}, {b.shape}")
    na, nb = a.size, b.size
    if na < 2 or nb < 2:
        return math.nan, math.nan, math.nan
    sa, sb = a.var(ddof=1) / na, b.var(ddof=1) / nb  # squared standard errors
    if sa + sb == 0.0:
        return math.nan, math.nan, math.nan
    t = (a.mean() - b.mean()) / math.sqrt(sa + sb)
    df = (sa + sb) ** 2 / (sa**2 / (na - 1) + sb**2 / (nb - 1))
    return float(t), float(df), float(2.0 * stats.t.sf(abs(t), df))


def holm(pvalues: Sequence[float]) -> np.ndarray:
    """Holm's step-down adjusted p-values of a family of m tests, in the input order.

    Sort the p-values ascending, ``p_(1) <= ... <= p_(m)``; the adjusted
    value of the i-th is ``max_{j <= i} min(1, (m - j + 1) p_(j))``.  Rejecting
    where the adjusted value is at most alpha controls the family-wise
    error rate at alpha.  nan p-values (tests that could not be made) are
    not part of the family: m counts the finite ones, and nan stays nan
    (D-218).  ``pvalues (m,)`` -> ``(m,)``.
    """
    p = np.asarray(pvalues, dtype=np.float64).reshape(-1)  # (m,)
    if ((p < 0) | (p > 1)).any():
        raise ValueError(f"pvalues: expected values in [0, 1] (or nan), got {p}")
    out = np.full(p.shape, np.nan)
    finite = np.flatnonzero(np.isfinite(p))
    order = finite[np.argsort(p[finite], kind="stable")]  # (m,)
    m = order.size
    scaled = np.minimum(1.0, (m - np.arange(m)) * p[order])  # (m - j + 1) p_(j), j = 1..m
    out[order] = np.maximum.accumulate(scaled)
    return out


# ------------------------------------------------------------------ power
def t_test_power(d: float, n1: int, n2: int, alpha: float = ALPHA) -> float:
    """Power of the two-sided two-sample Student t-test at standardized effect ``d``.

    ``df = n1 + n2 - 2``, noncentrality ``nc = d sqrt(n1 n2 / (n1 + n2))``,
    critical value ``t_c = t_{1 - alpha/2; df}``; power ``= P(T > t_c) +
    P(T < -t_c)`` for ``T ~ noncentral t(df, nc)`` (``scipy.stats.nct``).
    ``d`` is the difference in means over the common standard deviation
    (Cohen's d).
    """
    from scipy import stats

    _check_sizes(n1, n2)
    df = n1 + n2 - 2
    nc = abs(d) * math.sqrt(n1 * n2 / (n1 + n2))
    tc = stats.t.ppf(1.0 - alpha / 2.0, df)
    lower = float(stats.nct.cdf(-tc, df, nc))
    if not math.isfinite(lower):
        if stats.norm.sf(nc) > _NEGLIGIBLE_TAIL:
            raise ValueError(f"t_test_power: no lower tail for df={df}, nc={nc}")
        lower = 0.0  # D-219
    return float(stats.nct.sf(tc, df, nc)) + lower


def _check_sizes(n1: int, n2: int) -> None:
    if int(n1) != n1 or int(n2) != n2 or n1 < 1 or n2 < 1 or n1 + n2 < 3:
        raise ValueError(f"n1, n2: expected integers >= 1 with n1 + n2 >= 3, got {n1}, {n2}")


def detectable_effect(n1: int, n2: int, alpha: float = ALPHA, power: float = POWER) -> float:
    """The smallest Cohen's d a two-sided two-sample t-test at ``alpha`` detects with ``power``.

    The root in d of :func:`t_test_power` ``(d, n1, n2, alpha) = power``
    (power rises with d from alpha at d = 0), by Brent's method on a bracket
    doubled from ``nc = 1`` until it holds the root.  About 3.07 for
    ``n1 = n2 = 3``, 1.63 for 7 and 0.99 for 17 (alpha 0.05, power 0.8).
    A difference in means of ``d`` times the common standard deviation is
    what the seeds can detect (D-219).
    """
    from scipy import optimize

    _check_sizes(n1, n2)
    if not alpha < power < 1.0:
        raise ValueError(f"power: expected a value in (alpha={alpha}, 1), got {power}")
    hi = 1.0 / math.sqrt(n1 * n2 / (n1 + n2))  # d at which nc = 1
    while t_test_power(hi, n1, n2, alpha) < power:
        hi *= 2.0
    return float(
        optimize.brentq(lambda d: t_test_power(d, n1, n2, alpha) - power, 0.0, hi, xtol=1e-12)
    )
