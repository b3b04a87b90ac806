"""vm3ac_ref.stats against rliable, scipy, statsmodels and closed forms on hand-made data.

rliable is an optional oracle: ``rliable.metrics`` needs only numpy/scipy,
``rliable.library`` (the bootstrap intervals) needs ``arch``, which does not
import with pandas 3 (arch 7.2.0: ``deprecate_kwarg() missing ... 'new_arg_name'``);
each rliable test skips with the reason where its part is missing.  The
bootstrap draws are checked exactly against ``scipy.stats.bootstrap``, which
makes the same draws (D-216).
"""

import math

import numpy as np
import pytest
from scipy import stats as sps

from tests.test_floors import GRAPH
from vm3ac_ref import stats

# A handful of float operations on the same numbers in another order.
RTOL = 1e-12
# Monte-Carlo check of the power: 40,000 simulated experiments estimate a power of 0.8
# with standard error sqrt(0.8 * 0.2 / 40000) = 0.002; 5 standard errors.
POWER_SIMULATIONS = 40_000
POWER_TOL = 5 * math.sqrt(0.8 * 0.2 / POWER_SIMULATIONS)


def _rliable_metrics():
    try:
        from rliable import metrics
    except ImportError as e:
        pytest.skip(f"rliable is not installed here ({e})")
    return metrics


def _rliable_library():
    _rliable_metrics()
    try:
        from rliable import library
    except Exception as e:  # arch fails at import with pandas 3 (a TypeError)
        pytest.skip(f"rliable.library does not import here: {type(e).__name__}: {e}")
    return library


# Three tasks on very different scales, ten runs each (hand-made: a fixed generator).
SCORES = np.random.default_rng(7).normal(size=(10, 3)) * [1.0, 3.0, 0.5] + [0.0, 5.0, -2.0]


def test_stats_is_a_floor_one_module():
    assert GRAPH["vm3ac_ref.stats"] == set()


# ---------------------------------------------------------------- point estimates
def test_iqm_is_the_mean_of_the_middle_half():
    # 8 values: floor(0.25 * 8) = 2 cut from each end; the middle four are 3, 4, 5, 6.
    x = np.array([[8.0, 1.0], [3.0, 100.0], [5.0, 4.0], [6.0, 2.0]])  # (R=4, M=2)
    assert stats.iqm(x) == 4.5  # (3 + 4 + 5 + 6) / 4, whatever the outliers
    # fewer than four values: nothing trimmed
    assert stats.iqm(np.array([[1.0], [2.0], [9.0]])) == 4.0
    # leading replicate axis: one IQM per matrix
    reps = np.stack([x, x + 1.0, -x])  # (3, 4, 2)
    np.testing.assert_array_equal(stats.iqm(reps), [4.5, 5.5, -4.5])


def test_iqm_and_mean_agree_with_rliable():
    metrics = _rliable_metrics()
    assert stats.iqm(SCORES) == pytest.approx(metrics.aggregate_iqm(SCORES), rel=RTOL)
    assert stats.mean_of_tasks(SCORES) == pytest.approx(metrics.aggregate_mean(SCORES), rel=RTOL)


def test_mean_of_tasks_is_the_mean_of_the_task_means():
    x = np.array([[1.0, 10.0], [3.0, 30.0]])
    assert stats.mean_of_tasks(x) == (2.0 + 20.0) / 2


# ---------------------------------------------------------------- bootstrap
def test_resampling_keeps_every_run_in_its_task():
    x = np.arange(12.0).reshape(4, 3)  # task m holds m, m + 3, m + 6, m + 9
    b = stats.stratified_resample(x, np.random.default_rng(0), 500)  # (500, 4, 3)
    assert b.shape == (500, 4, 3)
    np.testing.assert_array_equal(b % 3, np.broadcast_to([0.0, 1.0, 2.0], b.shape))
    # every value of every task is drawn: the resampling is over all R runs
    for task in range(3):
        assert set(np.unique(b[:, :, task])) == set(x[:, task])


@pytest.mark.parametrize("statistic", [stats.iqm, stats.mean_of_tasks])
def test_stratified_interval_is_scipys_bootstrap_of_independent_task_samples(statistic):
    # scipy.stats.bootstrap resamples several samples independently, each with
    # rng.integers(0, n, (reps, n)) in order: with the tasks as the samples it is the
    # stratified bootstrap, draw for draw.
    reps, seed = 3000, 11

    def joint(*tasks, axis=-1):
        return statistic(np.stack(tasks, axis=-1))  # tasks: (..., R) each -> (..., R, M)

    want = sps.bootstrap(
        tuple(SCORES.T), joint, n_resamples=reps, method="percentile", vectorized=True,
        rng=np.random.default_rng(seed),
    ).confidence_interval  # fmt: skip
    point, lo, hi = stats.stratified_bootstrap_ci(
        SCORES, statistic, np.random.default_rng(seed), reps=reps
    )
    assert point == pytest.approx(float(statistic(SCORES)), rel=RTOL)
    assert (lo, hi) == pytest.approx((want.low, want.high), rel=RTOL)


def test_the_interval_is_reproducible_from_the_generator_and_moves_with_it():
    a = stats.stratified_bootstrap_ci(SCORES, stats.iqm, np.random.default_rng(3), reps=500)
    b = stats.stratified_bootstrap_ci(SCORES, stats.iqm, np.random.default_rng(3), reps=500)
    c = stats.stratified_bootstrap_ci(SCORES, stats.iqm, np.random.default_rng(4), reps=500)
    assert a == b and a != c


@pytest.fixture
def global_numpy_seed():
    """rliable's bootstrap draws from numpy's global state: seed it, then restore it."""
    state = np.random.get_state()  # noqa: NPY002 (rliable draws from the global state)
    np.random.seed(0)  # noqa: NPY002
    yield
    np.random.set_state(state)  # noqa: NPY002


# Monte-Carlo spread of an interval endpoint: its standard deviation over 30 generators of
# our implementation on these data at 5,000 replicates (rliable's measured over 12 global
# seeds: 0.012 for the mean, the same design), scaling as 1/sqrt(reps).  Tolerance: 5
# combined standard deviations of rliable's endpoint and ours (at 20,000 replicates).
ENDPOINT_SD_AT_5000 = {"mean": 0.012, "iqm": 0.007, "poi": 0.0036}


def _rliable_tolerance(statistic: str, reps_rliable: int) -> float:
    sd = ENDPOINT_SD_AT_5000[statistic]
    return 5 * math.hypot(sd * math.sqrt(5000 / reps_rliable), sd * math.sqrt(5000 / 20_000))


@pytest.mark.parametrize(
    ("ours", "theirs", "name"),
    [(stats.mean_of_tasks, "aggregate_mean", "mean"), (stats.iqm, "aggregate_iqm", "iqm")],
)
def test_stratified_interval_agrees_with_rliable(ours, theirs, name, global_numpy_seed):
    library = _rliable_library()
    from rliable import metrics

    def func(x):
        return np.array([getattr(metrics, theirs)(x)])

    reps = 2000
    points, intervals = library.get_interval_estimates({"a": SCORES}, func, reps=reps)
    point, lo, hi = stats.stratified_bootstrap_ci(
        SCORES, ours, np.random.default_rng(0), reps=20_000
    )
    assert point == pytest.approx(points["a"][0], rel=RTOL)
    tol = _rliable_tolerance(name, reps)
    assert lo == pytest.approx(intervals["a"][0, 0], abs=tol)
    assert hi == pytest.approx(intervals["a"][1, 0], abs=tol)


def test_three_seeds_give_the_range_of_the_seeds():
    # Closed form: of the 27 equally likely resamples of 3 values, 1 is all-minimum
    # (1/27 = 3.7% > 2.5%), so the 2.5% percentile of the mean is the minimum (and the
    # 97.5% the maximum).
    x = np.array([1.0, 4.0, 10.0])
    _, lo, hi = stats.stratified_bootstrap_ci(x, stats.mean_of_tasks, np.random.default_rng(0))
    assert (lo, hi) == (1.0, 10.0)


# ---------------------------------------------------------------- probability of improvement
def test_probability_of_improvement_by_hand():
    x, y = np.array([[3.0], [1.0]]), np.array([[2.0], [2.0], [1.0]])
    # pairs: 3 beats 2, 2, 1 (3 wins); 1 loses to 2, 2 and ties 1 (0.5): 3.5 / 6
    assert stats.probability_of_improvement(x, y) == pytest.approx(3.5 / 6, rel=RTOL)
    assert stats.probability_of_improvement(y, x) == pytest.approx(2.5 / 6, rel=RTOL)
    assert stats.probability_of_improvement(x, x) == 0.5
    # two tasks: the mean of the tasks' probabilities (1 and 0)
    assert stats.probability_of_improvement([[5.0, 0.0]], [[1.0, 2.0]]) == 0.5


def test_probability_of_improvement_is_mann_whitney_u_and_rliable():
    metrics = _rliable_metrics()
    rng = np.random.default_rng(1)
    x = np.round(rng.normal(size=(6, 3)), 1)  # rounded: ties between x and y
    y = np.round(rng.normal(size=(4, 3)) - 0.3, 1)
    u = [sps.mannwhitneyu(x[:, m], y[:, m], alternative="greater").statistic for m in range(3)]
    want = np.mean(u) / (6 * 4)
    assert stats.probability_of_improvement(x, y) == pytest.approx(want, rel=RTOL)
    assert stats.probability_of_improvement(x, y) == pytest.approx(
        metrics.probability_of_improvement(x, y), rel=RTOL
    )


def test_poi_interval_is_scipys_bootstrap_of_the_two_independent_samples():
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=(5, 2)), rng.normal(size=(4, 2)) - 0.5
    reps, seed = 2000, 5

    def poi(x1, x2, y1, y2, axis=-1):
        return stats.probability_of_improvement(np.stack([x1, x2], -1), np.stack([y1, y2], -1))

    want = sps.bootstrap(
        (*x.T, *y.T), poi, n_resamples=reps, method="percentile", vectorized=True,
        rng=np.random.default_rng(seed),
    ).confidence_interval  # fmt: skip
    point, lo, hi = stats.poi_bootstrap_ci(x, y, np.random.default_rng(seed), reps=reps)
    assert point == pytest.approx(float(stats.probability_of_improvement(x, y)), rel=RTOL)
    assert (lo, hi) == pytest.approx((want.low, want.high), rel=RTOL)


def test_poi_interval_agrees_with_rliable(global_numpy_seed):
    library = _rliable_library()
    from rliable import metrics

    y = np.random.default_rng(8).normal(size=(7, 3)) * [1.0, 3.0, 0.5] + [0.3, 5.0, -2.0]
    points, intervals = library.get_interval_estimates(
        {"x,y": (SCORES, y)}, metrics.probability_of_improvement, reps=500
    )  # rliable runs one Mann-Whitney test per task and replicate: slow
    point, lo, hi = stats.poi_bootstrap_ci(SCORES, y, np.random.default_rng(0), reps=20_000)
    assert point == pytest.approx(points["x,y"], rel=RTOL)
    tol = _rliable_tolerance("poi", 500)
    assert (lo, hi) == pytest.approx(tuple(intervals["x,y"][:, 0]), abs=tol)


# ---------------------------------------------------------------- tests and corrections
@pytest.mark.parametrize(
    ("a", "b"),
    [
        ([1.0, 2.0, 4.0], [0.0, 0.5, 0.2, 0.1]),
        ([-92.0, -96.0, -90.0], [-100.0, -99.0, -101.5]),
        ([5.0, 5.0, 5.0], [1.0, 2.0]),  # one side without variance
    ],
)
@pytest.mark.filterwarnings("ignore:Precision loss:RuntimeWarning")  # scipy's, on [5, 5, 5]
def test_welch_is_scipys_unequal_variance_t_test(a, b):
    t, df, p = stats.welch_test(a, b)
    want = sps.ttest_ind(a, b, equal_var=False)
    assert (t, df, p) == pytest.approx((want.statistic, want.df, want.pvalue), rel=1e-10)


def test_welch_is_undefined_without_two_runs_or_any_variance():
    assert all(math.isnan(v) for v in stats.welch_test([1.0], [2.0, 3.0]))
    assert all(math.isnan(v) for v in stats.welch_test([1.0, 1.0], [2.0, 2.0]))


def test_holm_by_hand():
    # sorted: 0.005 x 4 = 0.02, 0.01 x 3 = 0.03, 0.03 x 2 = 0.06, 0.04 x 1 = 0.04 -> 0.06
    np.testing.assert_allclose(
        stats.holm([0.01, 0.04, 0.03, 0.005]), [0.03, 0.06, 0.06, 0.02], rtol=RTOL
    )
    # capped at 1; a nan is not part of the family (m = 2) and stays nan
    np.testing.assert_array_equal(stats.holm([0.6, 0.7]), [1.0, 1.0])
    np.testing.assert_allclose(stats.holm([0.2, np.nan, 0.01]), [0.2, np.nan, 0.02], rtol=RTOL)
    assert stats.holm([]).shape == (0,)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        stats.holm([0.5, 1.5])


def test_holm_agrees_with_statsmodels():
    multitest = pytest.importorskip("statsmodels.stats.multitest")
    p = np.random.default_rng(3).uniform(0, 0.2, size=9)
    want = multitest.multipletests(p, method="holm")[1]
    np.testing.assert_allclose(stats.holm(p), want, rtol=RTOL)


# ---------------------------------------------------------------- detectable effect
def test_detectable_effect_sanity_values():
    # The figures: 17 seeds per arm detect about d = 1, 3 seeds about d = 3.
    assert stats.detectable_effect(17, 17) == pytest.approx(1.0, abs=0.02)
    assert stats.detectable_effect(3, 3) == pytest.approx(3.07, abs=0.01)
    assert stats.t_test_power(0.0, 5, 5) == pytest.approx(0.05, rel=1e-9)  # the size at d = 0


@pytest.mark.parametrize(("n1", "n2"), [(3, 3), (5, 9), (10, 10)])
def test_detectable_effect_has_80_percent_power_by_simulation(n1, n2):
    d = stats.detectable_effect(n1, n2)
    rng = np.random.default_rng(n1 * 100 + n2)
    a = rng.normal(d, 1.0, size=(POWER_SIMULATIONS, n1))
    b = rng.normal(0.0, 1.0, size=(POWER_SIMULATIONS, n2))
    rejected = sps.ttest_ind(a, b, axis=1).pvalue < 0.05  # Student's t (equal variances)
    assert rejected.mean() == pytest.approx(0.8, abs=POWER_TOL)


def test_detectable_effect_agrees_with_statsmodels():
    power = pytest.importorskip("statsmodels.stats.power")
    for n1, n2 in [(3, 3), (7, 7), (4, 12)]:
        want = power.TTestIndPower().solve_power(None, nobs1=n1, alpha=0.05, power=0.8,
                                                 ratio=n2 / n1)  # fmt: skip
        assert stats.detectable_effect(n1, n2) == pytest.approx(want, rel=1e-6)


def test_detectable_effect_of_too_few_runs_is_an_error():
    with pytest.raises(ValueError, match="n1 \\+ n2 >= 3"):
        stats.detectable_effect(1, 1)
    assert stats.detectable_effect(2, 1) > stats.detectable_effect(2, 2)


# ---------------------------------------------------------------- bad input
def test_bad_scores_are_refused_by_name():
    with pytest.raises(ValueError, match="finite"):
        stats.stratified_bootstrap_ci([1.0, np.nan], stats.iqm, np.random.default_rng(0))
    with pytest.raises(ValueError, match="same number of tasks"):
        stats.poi_bootstrap_ci(np.ones((3, 2)), np.ones((3, 1)), np.random.default_rng(0))
    with pytest.raises(ValueError, match="reps"):
        stats.stratified_bootstrap_ci([1.0, 2.0], stats.iqm, np.random.default_rng(0), reps=0)
