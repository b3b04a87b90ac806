"""Unit tests of ``tabular.information``: entropies, MI, q tables and the bounds' gaps.

Oracles: ``scipy.stats.entropy`` (entropies and KL divergences) inside plain
loops over states and latents.
"""

from __future__ import annotations

import itertools
from fractions import Fraction

import numpy as np
import pytest
from scipy import stats

from tabular import information as ti
from tabular.policies import LatentPolicy, marginal_policy, pair_joint, random_policy

# Sums of at most 9 terms p log p: rounding ~1e-15.
EXACT = 1e-13
N_ACTIONS = (2, 3, 2)


def _policy(seed=0, n_latents=3, n_states=2, n_actions=N_ACTIONS):
    return random_policy(np.random.default_rng(seed), n_states, n_actions, n_latents, 0.7)


def _pairs(n):
    return [(j, i) for j in range(n) for i in range(n) if i != j]


def test_entropy_matches_scipy_and_takes_zero_log_zero_as_zero():
    p = np.array([[0.2, 0.8, 0.0], [1.0, 0.0, 0.0]])
    assert np.allclose(ti.entropy(p), stats.entropy(p, axis=-1), atol=EXACT, rtol=0)
    assert ti.entropy(p)[1] == 0.0
    with pytest.raises(ValueError, match="probabilities must be >= 0"):
        ti.entropy(np.array([1.5, -0.5]))


def test_marginal_and_conditional_entropies_match_scipy_loops():
    policy = _policy()
    for i in range(3):
        m = marginal_policy(policy, i)
        for s in range(2):
            assert abs(ti.marginal_entropy(policy)[i, s] - stats.entropy(m[s])) <= EXACT
            cond = sum(policy.prior[z] * stats.entropy(policy.tables[i][s, z]) for z in range(3))
            assert abs(ti.conditional_entropy(policy)[i, s] - cond) <= EXACT


def test_latent_mutual_information_is_marginal_minus_conditional_entropy():
    policy = _policy()
    i_z = ti.latent_mutual_information(policy)
    assert np.allclose(
        i_z, ti.marginal_entropy(policy) - ti.conditional_entropy(policy), atol=EXACT, rtol=0
    )
    assert np.all(i_z >= -EXACT)
    one = _policy(n_latents=1)
    assert np.allclose(ti.latent_mutual_information(one), 0.0, atol=EXACT, rtol=0)


def test_pairwise_mutual_information_matches_scipy_and_vanishes_without_latent():
    policy = _policy()
    for i, j in [(0, 1), (2, 1)]:
        p = pair_joint(policy, i, j)
        for s in range(2):
            outer = np.outer(p[s].sum(1), p[s].sum(0))
            oracle = stats.entropy(p[s].ravel(), outer.ravel())
            assert abs(ti.pairwise_mutual_information(policy, i, j)[s] - oracle) <= EXACT
    assert np.allclose(
        ti.pairwise_mutual_information(policy, 0, 1),
        ti.pairwise_mutual_information(policy, 1, 0),
        atol=EXACT,
        rtol=0,
    )
    assert np.allclose(ti.pairwise_mutual_information(_policy(n_latents=1), 0, 2), 0.0, atol=EXACT)


def test_sum_pairwise_mutual_information_sums_ordered_pairs():
    policy = _policy()
    loop = sum(ti.pairwise_mutual_information(policy, i, j) for j, i in _pairs(3))
    assert np.allclose(ti.sum_pairwise_mutual_information(policy), loop, atol=EXACT, rtol=0)


def test_variational_q_exposes_sizes_replaces_pairs_and_is_read_only():
    q = ti.random_q(np.random.default_rng(0), 2, N_ACTIONS)
    assert (q.n_agents, q.n_states, q.n_actions) == (3, 2, N_ACTIONS)
    assert q[(1, 0)].shape == (2, 2, 3) and q[(0, 1)].shape == (2, 3, 2)
    new_table = np.full((2, 2, 3), 1.0 / 3.0)
    r = q.replace({(1, 0): new_table})
    assert np.array_equal(r[(1, 0)], new_table) and np.array_equal(r[(2, 0)], q[(2, 0)])
    with pytest.raises(ValueError, match="unknown pairs"):
        q.replace({(0, 0): new_table})
    with pytest.raises(ValueError):
        q[(1, 0)][0, 0, 0] = 1.0


def _bad_q():
    good = ti.uniform_q(2, (2, 3)).tables
    bad_norm = {**good, (1, 0): good[(1, 0)] * 2.0}
    bad_shape = {**good, (1, 0): np.full((2, 3, 3), 1.0 / 3.0)}
    bad_states = {**good, (1, 0): np.full((1, 2, 3), 1.0 / 3.0)}
    return [
        ({}, "non-empty dict"),
        ([1], "non-empty dict"),
        ({(0, "1"): good[(1, 0)], (1, 0): good[(1, 0)]}, "expected keys \\(j, i\\)"),
        ({(1, 0): good[(1, 0)]}, "exactly the ordered pairs"),
        ({**good, (0, 0): good[(1, 0)]}, "exactly the ordered pairs"),
        (bad_norm, "must sum to 1"),
        (bad_shape, "inconsistent with the other tables"),
        (bad_states, "inconsistent with the other tables"),
    ]


@pytest.mark.parametrize(("tables", "message"), _bad_q())
def test_variational_q_refuses_broken_tables(tables, message):
    with pytest.raises(ValueError, match=message):
        ti.VariationalQ(tables)


def test_check_q_refuses_mismatched_tables_and_other_objects():
    policy = _policy()
    with pytest.raises(ValueError, match="q: expected S=2"):
        ti.check_q(ti.uniform_q(2, (2, 2, 2)), policy)
    with pytest.raises(ValueError, match="q: expected a tabular"):
        ti.check_q({}, policy)


def test_exact_conditional_matches_a_loop_and_uses_the_marginal_off_support():
    policy = _policy()
    for j, i in [(1, 0), (0, 2)]:
        ti_, tj, prior = policy.tables[i], policy.tables[j], policy.prior
        loop = np.zeros((policy.n_states, ti_.shape[-1], tj.shape[-1]))
        for s, a, b in itertools.product(*map(range, loop.shape)):  # Bayes over z, by hand
            joint = sum(prior[z] * ti_[s, z, a] * tj[s, z, b] for z in range(len(prior)))
            loop[s, a, b] = joint / sum(prior[z] * ti_[s, z, a] for z in range(len(prior)))
        assert np.allclose(ti.exact_conditional(policy, j, i), loop, atol=EXACT, rtol=0)
    table = np.array([[[1.0, 0.0]]])  # agent 0 never plays action 1 (decision D-22)
    other = np.array([[[0.3, 0.7]]])
    det = LatentPolicy((table, other), np.ones(1))
    assert np.allclose(ti.exact_conditional(det, 1, 0)[0, 1], [0.3, 0.7], atol=EXACT)


def test_exact_conditional_rows_stay_distributions_where_the_marginal_is_subnormal():
    """D-22: agent 0 plays action 1 with subnormal probability (as after many improvement
    steps). Dividing by the separately computed marginal leaves the row 0.4% off 1 (what
    the tables' own check refuses); dividing by the row's own sum keeps it a distribution.
    Its entries are only as accurate as subnormal products allow (a few bits), against
    exact rational arithmetic over z; such a row carries no weight in any expectation."""
    t0 = np.array([[[1.0, 3.19e-321], [1.0, 2.03e-321], [1.0, 2.367e-321]]])  # (S, Z, A_0)
    t1 = np.array(
        [
            [
                [0.15389621201875275, 0.1700101384805905, 0.6760936495006568],
                [0.42248876160704696, 0.18990029222720908, 0.387610946165744],
                [0.38712634476309987, 0.2560535592686858, 0.3568200959682144],
            ]
        ]
    )  # (S, Z, A_1)
    prior = np.array([0.37570908591283453, 0.5798894663156073, 0.04440144777155811])
    policy = LatentPolicy((t0, t1 / t1.sum(axis=-1, keepdims=True)), prior / prior.sum())
    old = pair_joint(policy, 0, 1)[0, 1] / marginal_policy(policy, 0)[0, 1]
    assert abs(old.sum() - 1.0) > 1e-3  # the failure the row-sum denominator removes
    row = ti.exact_conditional(policy, 1, 0)[0, 1]  # q(a^1 | a^0 = 1), (A_1,)
    assert abs(row.sum() - 1.0) < 1e-12
    w = [
        Fraction(float(p)) * Fraction(float(t))
        for p, t in zip(prior / prior.sum(), t0[0, :, 1], strict=True)
    ]
    t1n = t1[0] / t1[0].sum(axis=-1, keepdims=True)
    exact = [sum(w[z] * Fraction(float(t1n[z, b])) for z in range(3)) / sum(w) for b in range(3)]
    np.testing.assert_allclose(row, [float(x) for x in exact], rtol=0, atol=1e-2)


def test_exact_q_makes_every_one_sided_bound_tight():
    policy = _policy()
    q = ti.exact_q(policy)
    for j, i in _pairs(3):
        mi = ti.pairwise_mutual_information(policy, i, j)
        assert np.allclose(ti.mi_lower_bound(policy, q, j, i), mi, atol=EXACT, rtol=0)
        assert np.allclose(ti.mi_bound_gap(policy, q, j, i), 0.0, atol=EXACT, rtol=0)


def test_uniform_and_random_q_are_valid_reproducible_and_floored():
    u = ti.uniform_q(3, (2, 4))
    assert np.all(u[(1, 0)] == 0.25) and np.all(u[(0, 1)] == 0.5)
    a = ti.random_q(np.random.default_rng(3), 2, N_ACTIONS, 0.1, 1e-3)
    b = ti.random_q(np.random.default_rng(3), 2, N_ACTIONS, 0.1, 1e-3)
    assert all(a[k].tobytes() == b[k].tobytes() for k in a.tables)
    assert min(t.min() for t in a.tables.values()) >= 1e-3 * (1 - EXACT)
    for kwargs, message in [({"floor": 0.5}, "floor"), ({"concentration": 0.0}, "concentration")]:
        with pytest.raises(ValueError, match=message):
            ti.random_q(np.random.default_rng(0), 2, (2, 2), **kwargs)
    with pytest.raises(ValueError, match="rng"):
        ti.random_q(0, 2, (2, 2))


def test_expected_log_q_matches_a_loop_and_refuses_zero_q_on_the_support():
    policy = _policy()
    q = ti.random_q(np.random.default_rng(1), 2, N_ACTIONS)
    for j, i in [(1, 0), (0, 2)]:
        p = pair_joint(policy, i, j)
        loop = [
            sum(
                p[s, a, b] * np.log(q[(j, i)][s, a, b])
                for a, b in itertools.product(range(N_ACTIONS[i]), range(N_ACTIONS[j]))
            )
            for s in range(2)
        ]
        assert np.allclose(ti.expected_log_q(policy, q, j, i), loop, atol=EXACT, rtol=0)
    table = np.array([[[1.0, 0.0]]])
    det = LatentPolicy((table, np.array([[[0.5, 0.5]]])), np.ones(1))
    zero_off_support = {
        (1, 0): np.array([[[0.5, 0.5], [1.0, 0.0]]]),
        (0, 1): np.array([[[1.0, 0.0], [1.0, 0.0]]]),
    }
    assert np.isfinite(ti.expected_log_q(det, ti.VariationalQ(zero_off_support), 1, 0)).all()
    zero_on_support = {**zero_off_support, (1, 0): np.array([[[1.0, 0.0], [0.5, 0.5]]])}
    with pytest.raises(ValueError, match="E6"):
        ti.expected_log_q(det, ti.VariationalQ(zero_on_support), 1, 0)


def test_bound_identities_hold_for_arbitrary_q():
    policy = _policy()
    q = ti.random_q(np.random.default_rng(2), 2, N_ACTIONS)
    for j, i in _pairs(3):
        mi = ti.pairwise_mutual_information(policy, i, j)
        gap = ti.mi_bound_gap(policy, q, j, i)
        assert np.all(gap >= 0.0)
        assert np.allclose(mi - ti.mi_lower_bound(policy, q, j, i), gap, atol=EXACT, rtol=0)
        sym_gap = ti.symmetric_mi_bound_gap(policy, q, i, j)
        assert np.allclose(sym_gap, 0.5 * (gap + ti.mi_bound_gap(policy, q, i, j)), atol=EXACT)
        sym = ti.symmetric_mi_lower_bound(policy, q, i, j)
        assert np.allclose(mi - sym, sym_gap, atol=EXACT, rtol=0)
