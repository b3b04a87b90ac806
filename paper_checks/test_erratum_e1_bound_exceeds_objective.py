"""Erratum E1: eq:obj_mmi_bound (Sec. 3.3) is not a lower bound of eq:obj_mmi as written.

Summing eq:lb_mi2 over the ordered pairs ``i != j`` gives the regulariser
``alpha (N - 1) sum_i H_i + alpha sum_i sum_{j != i} E log q(a^j | a^i)``; the
paper writes ``alpha N`` in front of the entropies.  At the optimal ``q`` (the
exact conditionals) the paper's regulariser therefore exceeds the MMI
regulariser ``alpha sum_{i != j} I_ij`` by exactly ``alpha sum_i H_i`` (derivations 1.1,
E1); with ``alpha (N - 1)`` it equals it, and it stays below it for every ``q``.
The ``alpha N`` form equals reading (C) of ``sum_{(i,j)}``: all ordered pairs
including ``i = j``, with ``I(a^i; a^i) = H_i``.

Code under test: ``tabular.information`` (``marginal_entropy``,
``sum_pairwise_mutual_information``, ``expected_log_q``, ``exact_q``) and
``tabular.evaluation`` (``global_regularizer``, ``evaluate_global_objective``:
eq:obj_mmi_bound per state and discounted) on the latent models of
``tabular.policies``; every term is recomputed by the SciPy oracles of
``paper_checks/_oracles.py`` and by a plain linear solve.
"""

from __future__ import annotations

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from paper_checks import _oracles as orc
from tabular import information as info
from tabular.evaluation import Objective, evaluate_global_objective, global_regularizer
from tabular.games import random_game
from tabular.policies import (
    joint_policy,
    marginal_policy,
    pair_joint,
    random_policy,
    uniform_policy,
)

# Per-state sums of <= 12 ordered-pair terms of size <= log 3: rounding ~1e-15.
TOL_IDENTITY = 1e-12
# Linear solves with gamma <= 0.9 (condition number <= 19): rounding ~1e-13 relative.
TOL_SOLVE = 1e-10
N_EXAMPLES = 30

agents = st.integers(min_value=2, max_value=4)
latents = st.integers(min_value=1, max_value=3)
actions = st.integers(min_value=2, max_value=3)
states = st.integers(min_value=1, max_value=3)
alphas = st.floats(min_value=0.01, max_value=3.0)
concentrations = st.floats(min_value=0.3, max_value=3.0)
seeds = st.integers(min_value=0, max_value=2**32 - 1)


def _pair_terms(policy, q=None):
    """Per state, from ``tabular.information``: marginal entropies ``H (N, S)``,
    ``sum_{i != j} I_ij (S,)`` and ``sum_{i != j} E log q(a^j | a^i) (S,)`` (q exact if None).

    Each term is also recomputed by the SciPy oracle and must agree.
    """
    n = policy.n_agents
    q = info.exact_q(policy) if q is None else q
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    h = info.marginal_entropy(policy)  # (N, S)
    mi = info.sum_pairwise_mutual_information(policy)  # (S,)
    log_q = sum(info.expected_log_q(policy, q, j, i) for i, j in pairs)  # (S,)
    joints = {(i, j): pair_joint(policy, i, j) for i, j in pairs}  # (S, Ai, Aj) each
    oracle_h = np.stack([orc.entropy(marginal_policy(policy, i)) for i in range(n)])  # (N, S)
    oracle_mi = sum(orc.mutual_information(joints[pair]) for pair in pairs)  # (S,)
    oracle_log_q = sum(orc.expected_log(joints[(i, j)], q[(j, i)]) for i, j in pairs)  # (S,)
    for value, oracle in ((h, oracle_h), (mi, oracle_mi), (log_q, oracle_log_q)):
        np.testing.assert_allclose(value, oracle, rtol=0.0, atol=TOL_IDENTITY)
    return h, mi, log_q


def _random_policy(n, n_z, n_a, n_s, conc, seed):
    return random_policy(np.random.default_rng(seed), n_s, (n_a,) * n, n_z, conc)


@settings(max_examples=N_EXAMPLES)
@given(agents, latents, actions, states, alphas, concentrations, seeds)
@example(2, 1, 2, 1, 1.0, 1.0, 0)
def test_paper_bound_exceeds_mmi_objective_by_alpha_sum_of_entropies(
    n, n_z, n_a, n_s, alpha, conc, seed
):
    """Optimal q: [alpha N sum H_i + alpha sum E log q] - alpha sum I_ij = alpha sum H_i > 0."""
    policy = _random_policy(n, n_z, n_a, n_s, conc, seed)
    h, mi, log_q = _pair_terms(policy)
    paper = alpha * n * h.sum(axis=0) + alpha * log_q  # (S,)
    module = global_regularizer(policy, info.exact_q(policy), Objective(beta=alpha * n))  # (S,)
    np.testing.assert_allclose(module, paper, rtol=0.0, atol=TOL_IDENTITY)
    excess = paper - alpha * mi  # (S,)
    np.testing.assert_allclose(excess, alpha * h.sum(axis=0), rtol=0.0, atol=TOL_IDENTITY)
    assert np.all(excess > 0.0)


@settings(max_examples=N_EXAMPLES)
@given(agents, latents, actions, states, alphas, concentrations, seeds)
def test_corrected_bound_with_n_minus_one_equals_mmi_at_optimal_q(
    n, n_z, n_a, n_s, alpha, conc, seed
):
    """alpha (N-1) sum H_i + alpha sum E log q*(a^j|a^i) == alpha sum_{i != j} I_ij."""
    policy = _random_policy(n, n_z, n_a, n_s, conc, seed)
    h, mi, log_q = _pair_terms(policy)
    corrected = alpha * (n - 1) * h.sum(axis=0) + alpha * log_q  # (S,)
    bound = Objective(beta=alpha * (n - 1), mi_coef="bound")  # c = beta / (N-1) = alpha
    module = global_regularizer(policy, info.exact_q(policy), bound)  # (S,)
    np.testing.assert_allclose(module, corrected, rtol=0.0, atol=TOL_IDENTITY)
    np.testing.assert_allclose(corrected, alpha * mi, rtol=0.0, atol=TOL_IDENTITY)


@settings(max_examples=N_EXAMPLES)
@given(agents, latents, actions, states, alphas, concentrations, seeds)
def test_corrected_bound_is_a_lower_bound_for_every_q(n, n_z, n_a, n_s, alpha, conc, seed):
    """For arbitrary full-support q the alpha (N-1) form stays <= alpha sum_{i != j} I_ij."""
    policy = _random_policy(n, n_z, n_a, n_s, conc, seed)
    q = info.random_q(np.random.default_rng(seed + 1), n_s, (n_a,) * n, conc)
    h, mi, log_q = _pair_terms(policy, q)
    corrected = alpha * (n - 1) * h.sum(axis=0) + alpha * log_q  # (S,)
    assert np.all(corrected <= alpha * mi + TOL_IDENTITY)


@settings(max_examples=N_EXAMPLES)
@given(agents, latents, actions, states, alphas, concentrations, seeds)
def test_paper_factor_is_the_sum_over_pairs_including_self_mi(n, n_z, n_a, n_s, alpha, conc, seed):
    """Reading (C): the alpha N form = alpha [sum_{i != j} I_ij + sum_i I(a^i; a^i)], I(a;a) = H."""
    policy = _random_policy(n, n_z, n_a, n_s, conc, seed)
    h, mi, log_q = _pair_terms(policy)
    self_mi = sum(
        orc.mutual_information(np.einsum("sa,ab->sab", marginal_policy(policy, i), np.eye(n_a)))
        for i in range(n)
    )  # (S,): I(a^i; a^i) of the diagonal joint p(a, a') = pi_bar(a) 1[a = a']
    paper = alpha * n * h.sum(axis=0) + alpha * log_q  # (S,)
    np.testing.assert_allclose(paper, alpha * (mi + self_mi), rtol=0.0, atol=TOL_IDENTITY)


def test_two_independent_uniform_agents_bound_is_two_alpha_log_two():
    """N = 2, independent uniform binary actions, exact q: paper bound 2 alpha log 2, MMI 0."""
    alpha = 0.7
    policy = uniform_policy(1, (2, 2))
    h, mi, log_q = _pair_terms(policy)
    paper = alpha * 2 * h.sum(axis=0) + alpha * log_q  # (S,)
    assert abs(paper[0] - 2.0 * alpha * np.log(2.0)) <= TOL_IDENTITY
    assert abs(alpha * mi[0]) <= TOL_IDENTITY


@settings(max_examples=N_EXAMPLES)
@given(agents, actions, states, alphas, concentrations, seeds)
def test_paper_bound_without_latent_is_maximum_entropy_objective(n, n_a, n_s, alpha, conc, seed):
    """|Z| = 1 (Sec. 3: MMI then reduces to the return): the paper's bound keeps alpha sum H_i."""
    h, mi, log_q = _pair_terms(_random_policy(n, 1, n_a, n_s, conc, seed))
    paper = alpha * n * h.sum(axis=0) + alpha * log_q  # (S,)
    np.testing.assert_allclose(mi, 0.0, rtol=0.0, atol=TOL_IDENTITY)
    np.testing.assert_allclose(paper, alpha * h.sum(axis=0), rtol=0.0, atol=TOL_IDENTITY)


@settings(max_examples=N_EXAMPLES)
@given(agents, latents, states, alphas, seeds, st.floats(min_value=0.0, max_value=0.9))
def test_discounted_paper_bound_exceeds_mmi_by_discounted_entropy(n, n_z, n_s, alpha, seed, gamma):
    """In a Markov game: J_hat_paper(s0) - J_MMI(s0) == alpha E[sum_t gamma^t sum_i H_i(s_t)] > 0.

    Both objectives are evaluated by the linear solve V = (I - gamma P_S)^-1 (r_bar + reg).
    """
    rng = np.random.default_rng(seed)
    game = random_game(rng, n_s, (2,) * n, gamma)
    policy = random_policy(rng, n_s, (2,) * n, n_z)
    h, mi, log_q = _pair_terms(policy)
    joint = joint_policy(policy)  # (S, K)
    p_s = np.einsum("sk,skt->st", joint, game.transitions)  # (S, S)
    r_bar = np.einsum("sk,sk->s", joint, game.rewards[0])  # (S,)
    resolvent = np.linalg.inv(np.eye(n_s) - gamma * p_s)  # (S, S)
    v_paper = resolvent @ (r_bar + alpha * n * h.sum(axis=0) + alpha * log_q)  # (S,)
    v_mmi = resolvent @ (r_bar + alpha * mi)  # (S,)
    module = evaluate_global_objective(game, policy, info.exact_q(policy), Objective(alpha * n))
    np.testing.assert_allclose(module, v_paper, rtol=TOL_SOLVE, atol=TOL_SOLVE)
    rollout = np.zeros(n_s)  # (S,): truncated series sum_t gamma^t P_S^t (alpha sum_i H_i)
    term = alpha * h.sum(axis=0)  # (S,)
    for _ in range(400):
        rollout, term = rollout + term, gamma * p_s @ term
    np.testing.assert_allclose(v_paper - v_mmi, rollout, rtol=TOL_SOLVE, atol=TOL_SOLVE)
    assert np.all(v_paper - v_mmi > 0.0)
