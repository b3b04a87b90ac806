"""vm3ac_ref.coordination: outcome fractions, plug-in MI, Wilson intervals, Fisher's test.

Every expected value is computed independently: MI of a table by a plain loop over its
cells, the plug-in estimator's expectation by enumerating every multinomial sample,
Wilson's endpoints by root-finding on the score test, Fisher's p-value by summing
hypergeometric probabilities with math.comb.
"""

import itertools
import math

import numpy as np
import pytest
from scipy import optimize, stats

from vm3ac_ref import coordination as C
from vm3ac_ref.envs.registry import coordination_spec

#: A dependent 2x2 law (exact MI below by a loop), and an independent 3x3 one.
P_DEP = np.array([[0.4, 0.1], [0.15, 0.35]])
P_IND = np.outer([0.2, 0.3, 0.5], [0.6, 0.3, 0.1])
#: Plug-in MI equals the exact MI of the empirical table: a few float operations apart.
EXACT = 1e-12


def mi_by_loop(p: np.ndarray) -> float:
    """sum_ab p_ab log(p_ab / (p_a p_b)), a plain loop over cells (0 log 0 = 0)."""
    pa, pb = p.sum(axis=1), p.sum(axis=0)
    total = 0.0
    for a, b in itertools.product(range(p.shape[0]), range(p.shape[1])):
        if p[a, b] > 0:
            total += p[a, b] * math.log(p[a, b] / (pa[a] * pb[b]))
    return total


def sample_pairs(p: np.ndarray, shape: tuple, rng: np.random.Generator):
    """Paired symbols drawn from the joint law p: two int arrays of ``shape``."""
    cells = rng.choice(p.size, size=shape, p=p.ravel())
    return cells // p.shape[1], cells % p.shape[1]


# ------------------------------------------------------------------------ outcomes
def test_outcome_fractions_by_hand():
    got = C.outcome_fractions(np.array([0, 1, -1, 0, 0, -1, 1, 0]), 2)
    np.testing.assert_array_equal(got, [4 / 8, 2 / 8, 2 / 8])
    np.testing.assert_array_equal(C.outcome_fractions(np.array([-1, -1]), 3), [0, 0, 0, 1])


@pytest.mark.parametrize(
    ("outcomes", "k", "match"),
    [
        (np.array([0, 2]), 2, r"codes in -1\.\.1"),
        (np.array([], dtype=int), 2, "non-empty"),
        (np.array([0.0]), 2, "integer"),
        (np.array([0]), 0, "n_optima"),
    ],
)
def test_outcome_fractions_refuse_bad_input(outcomes, k, match):
    with pytest.raises(ValueError, match=match):
        C.outcome_fractions(outcomes, k)


# --------------------------------------------------------------- counts and plug-in MI
def test_joint_counts_against_a_loop_and_over_a_batch():
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 3, size=(4, 50)), rng.integers(0, 2, size=(4, 50))
    counts = C.joint_counts(x, y, (3, 2))
    assert counts.shape == (4, 3, 2)
    for r in range(4):
        want = np.zeros((3, 2), dtype=int)
        for a, b in zip(x[r], y[r], strict=True):
            want[a, b] += 1
        np.testing.assert_array_equal(counts[r], want)


@pytest.mark.parametrize(
    "counts", [[[40, 10], [15, 35]], [[7, 0, 3], [1, 9, 0]], [[1, 2, 3], [4, 5, 6], [7, 8, 9]]]
)
def test_plugin_mi_is_the_exact_mi_of_the_empirical_table(counts):
    c = np.array(counts)
    plugin, corrected = C.mutual_information(c)
    assert plugin == pytest.approx(mi_by_loop(c / c.sum()), abs=EXACT)
    occupied = (c > 0).sum() - (c.sum(1) > 0).sum() - (c.sum(0) > 0).sum() + 1
    assert plugin - corrected == pytest.approx(occupied / (2 * c.sum()), abs=EXACT)


def test_perfect_coupling_is_log_2_and_independence_is_0():
    coupled, corr_c = C.mutual_information(np.array([[50, 0], [0, 50]]))
    assert coupled == pytest.approx(math.log(2), abs=EXACT)
    # two occupied cells of four: the correction adds 1 / (2M) (H(a) is the whole of it)
    assert corr_c == pytest.approx(math.log(2) + 1 / 200, abs=EXACT)
    independent, corr_i = C.mutual_information(np.array([[25, 25], [25, 25]]))
    assert independent == 0.0
    assert corr_i == pytest.approx(-1 / 200, abs=EXACT)  # (2 - 1)(2 - 1) / (2M)


#: Samples for the convergence test; its tolerance is 5 asymptotic standard deviations,
#: sd = sqrt(Var[log p_ab / (p_a p_b)] / M) (the delta method for a dependent law).
CONVERGENCE_M = 200_000


def test_plugin_mi_converges_to_the_tables_mi():
    rng = np.random.default_rng(1)
    x, y = sample_pairs(P_DEP, (CONVERGENCE_M,), rng)
    plugin, corrected = C.mutual_information(C.joint_counts(x, y, (2, 2)))
    exact = mi_by_loop(P_DEP)
    log_ratio = np.log(P_DEP / np.outer(P_DEP.sum(1), P_DEP.sum(0)))
    sd = math.sqrt(((P_DEP * log_ratio**2).sum() - exact**2) / CONVERGENCE_M)
    assert abs(plugin - exact) < 5 * sd
    assert abs(corrected - exact) < 5 * sd


def exact_expectation(p: np.ndarray, m: int) -> tuple[float, float]:
    """E over every multinomial table of M samples from p: (plug-in, Miller-Madow)."""
    k = p.size
    tables = [
        c for c in itertools.product(range(m + 1), repeat=k - 1) if sum(c) <= m
    ]  # all but the last cell
    counts = np.array([[*c, m - sum(c)] for c in tables])  # (T, K)
    prob = stats.multinomial.pmf(counts, m, p.ravel())  # (T,)
    plugin, corrected = C.mutual_information(counts.reshape(-1, *p.shape))
    return float(prob @ plugin), float(prob @ corrected)


#: Samples per estimate in the bias tests: small enough that the bias is visible.
BIAS_M = 40


def test_plugin_bias_is_miller_madow_in_expectation():
    # Exact expectation by enumeration (12341 tables): E I_hat - I = 1/(2M) + O(1/M^2).
    exact = mi_by_loop(P_DEP)
    mean_plugin, mean_corrected = exact_expectation(P_DEP, BIAS_M)
    first_order = 1 / (2 * BIAS_M)  # (2 - 1)(2 - 1) / (2M)
    assert mean_plugin - exact == pytest.approx(first_order, rel=0.15)  # 0.0136 vs 0.0125
    assert abs(mean_corrected - exact) < 0.15 * first_order  # 0.0013: it removes most
    # and the estimator on sampled data has that expectation (5 standard errors)
    rng = np.random.default_rng(2)
    x, y = sample_pairs(P_DEP, (20_000, BIAS_M), rng)
    plugin, _ = C.mutual_information(C.joint_counts(x, y, (2, 2)))  # (R,)
    assert abs(plugin.mean() - mean_plugin) < 5 * plugin.std() / math.sqrt(plugin.size)


def test_independent_symbols_have_bias_sx_minus_1_times_sy_minus_1_over_2m():
    # Under independence 2 M I_hat is asymptotically chi-square with (Sx-1)(Sy-1) = 4
    # degrees of freedom: the mean plug-in value is 4 / (2M), the corrected one about 0.
    rng = np.random.default_rng(3)
    m = 400
    x, y = sample_pairs(P_IND, (5_000, m), rng)
    plugin, corrected = C.mutual_information(C.joint_counts(x, y, (3, 3)))  # (R,)
    se = plugin.std() / math.sqrt(plugin.size)
    assert abs(plugin.mean() - 4 / (2 * m)) < 0.1 * 4 / (2 * m) + 5 * se
    assert abs(corrected.mean()) < 0.1 * 4 / (2 * m) + 5 * se


def test_pairwise_mi_is_the_mean_over_pairs():
    a = np.repeat([0, 1], 200)  # (400,)
    b = np.tile([0, 1], 200)  # empirically independent of a: every cell holds 100
    symbols = np.stack([a, a, b], axis=1)  # (M, 3): agents 0 and 1 coupled, 2 apart
    plugin, corrected = C.pairwise_mutual_information(symbols, 2)
    assert plugin == pytest.approx(math.log(2) / 3, abs=EXACT)
    # pair (0, 1): +1/(2M); pairs (0, 2) and (1, 2): -1/(2M) each
    assert corrected == pytest.approx((math.log(2) + 1 / 800 - 2 / 800) / 3, abs=EXACT)
    with pytest.raises(ValueError, match="N >= 2"):
        C.pairwise_mutual_information(a[:, None], 2)


@pytest.mark.parametrize(
    ("x", "y", "match"),
    [
        (np.array([0, 2]), np.array([0, 1]), r"x: expected integer symbols in \[0, 2\)"),
        (np.array([0, 1]), np.array([0]), "equal non-empty shapes"),
        (np.array([0.0, 1.0]), np.array([0, 1]), "x: expected integer"),
    ],
)
def test_joint_counts_refuse_bad_symbols(x, y, match):
    with pytest.raises(ValueError, match=match):
        C.joint_counts(x, y, (2, 2))


def test_mutual_information_refuses_empty_or_negative_tables():
    with pytest.raises(ValueError, match="at least one sample"):
        C.mutual_information(np.zeros((2, 2), dtype=int))
    with pytest.raises(ValueError, match="non-negative integer"):
        C.mutual_information(np.array([[1, -1], [0, 2]]))


def test_coordination_summary_by_hand():
    spec = coordination_spec("coordination-n2")
    actions = np.array([[[0.9], [0.8]]] * 3 + [[[-0.9], [-0.6]]] * 3 + [[[0.9], [-0.9]]] * 2)
    got = C.coordination_summary(spec, actions)  # (8, 2, 1): 3 at +, 3 at -, 2 split
    assert got["outcome_0"] == 3 / 8 and got["outcome_1"] == 3 / 8
    assert got["outcome_none"] == 2 / 8
    table = np.array([[3, 2], [0, 3]]) / 8  # symbols of (agent 0, agent 1)
    assert got["mi_plugin"] == pytest.approx(mi_by_loop(table), abs=EXACT)
    assert got["mi_plugin"] - got["mi_miller_madow"] == pytest.approx(
        (3 - 2 - 2 + 1) / 16, abs=EXACT
    )


# ------------------------------------------------------------------------ proportions
def score_test_root(k: int, n: int, z: float, lo: float, hi: float) -> float:
    """A q in [lo, hi] with (k/n - q)^2 = z^2 q (1 - q) / n (the score test's boundary)."""
    return optimize.brentq(lambda q: (k / n - q) ** 2 - z * z * q * (1 - q) / n, lo, hi)


@pytest.mark.parametrize(("k", "n"), [(1, 20), (7, 20), (13, 20), (19, 20), (3, 7)])
def test_wilson_interval_is_the_inverted_score_test(k, n):
    z = stats.norm.ppf(0.975)
    low, high = C.wilson_interval(k, n)
    assert low == pytest.approx(score_test_root(k, n, z, 0.0, k / n), abs=1e-10)
    assert high == pytest.approx(score_test_root(k, n, z, k / n, 1.0), abs=1e-10)
    mirror = C.wilson_interval(n - k, n)
    assert (low, high) == pytest.approx((1 - mirror[1], 1 - mirror[0]), abs=1e-12)


def test_wilson_interval_at_the_ends_and_over_arrays():
    z2 = stats.norm.ppf(0.975) ** 2
    assert C.wilson_interval(0, 20) == pytest.approx((0.0, z2 / (20 + z2)), abs=1e-12)
    assert C.wilson_interval(0, 20)[1] == pytest.approx(0.1611, abs=1e-4)  # the tabled value
    assert C.wilson_interval(20, 20) == pytest.approx((20 / (20 + z2), 1.0), abs=1e-12)
    low, high = C.wilson_interval(np.array([0, 7, 20]), np.array([20, 20, 20]), 0.9)
    for i, k in enumerate([0, 7, 20]):
        assert (low[i], high[i]) == pytest.approx(C.wilson_interval(k, 20, 0.9), abs=1e-15)


@pytest.mark.parametrize(
    ("args", "match"),
    [((21, 20), "successes <= trials"), ((1.0, 20), "integers"), ((0, 0), "trials >= 1")],
)
def test_wilson_interval_refuses_bad_counts(args, match):
    with pytest.raises(ValueError, match=match):
        C.wilson_interval(*args)


def fisher_by_hand(ka: int, na: int, kb: int, nb: int) -> tuple[float, float, float]:
    """Two-sided, greater and less p-values from the hypergeometric law of k_a (math.comb)."""
    total, s = na + nb, ka + kb
    support = range(max(0, s - nb), min(s, na) + 1)
    prob = {x: math.comb(na, x) * math.comb(nb, s - x) / math.comb(total, s) for x in support}
    observed = prob[ka]
    two = sum(q for q in prob.values() if q <= observed * (1 + 1e-7))
    greater = sum(q for x, q in prob.items() if x >= ka)
    less = sum(q for x, q in prob.items() if x <= ka)
    return two, greater, less


@pytest.mark.parametrize(("ka", "kb"), [(16, 5), (10, 10), (20, 0), (3, 9), (12, 7)])
def test_fisher_exact_test_against_the_hypergeometric_law(ka, kb):
    n = 20
    two, greater, less = fisher_by_hand(ka, n, kb, n)
    assert C.fisher_exact_test(ka, n, kb, n)[1] == pytest.approx(min(two, 1.0), rel=1e-9)
    assert C.fisher_exact_test(ka, n, kb, n, "greater")[1] == pytest.approx(greater, rel=1e-9)
    assert C.fisher_exact_test(ka, n, kb, n, "less")[1] == pytest.approx(less, rel=1e-9)
    odds = C.fisher_exact_test(ka, n, kb, n)[0]
    b, d = n - ka, n - kb
    want = math.inf if b * kb == 0 and ka * d > 0 else (ka * d) / (b * kb) if b * kb else math.nan
    if math.isnan(want):
        assert math.isnan(odds)
    else:
        assert odds == pytest.approx(want)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((21, 20, 3, 20), "successes <= trials"),
        ((-1, 20, 3, 20), "successes_a"),
        ((1, 20, 3.0, 20), "successes_b"),
        ((1, 20, 3, 20, "both"), "alternative"),
    ],
)
def test_fisher_exact_test_refuses_bad_counts(args, match):
    with pytest.raises(ValueError, match=match):
        C.fisher_exact_test(*args)
