"""Unit tests of ``tabular.evaluation``: the regulariser, T^pi and the exact evaluation routes.

References are plain loops over states, latents and joint actions; the
dense-matrix route and the state-value route are checked against each other
and against a truncated series of the definition eq:value_function1.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tabular import evaluation as te
from tabular.games import coordination_game, random_game
from tabular.information import exact_q, random_q, uniform_q
from tabular.policies import random_policy, uniform_policy

# Loops vs vectorised sums of <= 100 terms of size <= 20: rounding ~1e-14.
EXACT = 1e-12
# Solves with kappa <= (1 + gamma) / (1 - gamma) = 19 at gamma = 0.9.
SOLVE = 1e-10
N_ACTIONS = (2, 3)
GAMMA = 0.9
# Truncated series of eq:value_function1: gamma^600 ~ 3e-28 of a per-step value <= 20.
N_SERIES = 600
SERIES_TOL = 1e-9


def _setup(seed=0, n_latents=2, n_actions=N_ACTIONS, shared=False):
    rng = np.random.default_rng(seed)
    game = random_game(rng, 3, n_actions, GAMMA, 0.5, 1.0, shared)
    policy = random_policy(rng, 3, n_actions, n_latents, 0.7)
    return game, policy, random_q(rng, 3, n_actions)


def _profiles(n_actions):
    return list(itertools.product(*[range(n) for n in n_actions]))


def _loop_joint(policy):
    profiles = _profiles(policy.n_actions)
    out = np.zeros((policy.n_states, len(profiles)))
    for s, z, (k, a) in itertools.product(
        range(policy.n_states), range(policy.n_latents), enumerate(profiles)
    ):
        out[s, k] += policy.prior[z] * np.prod(
            [policy.tables[m][s, z, a[m]] for m in range(policy.n_agents)]
        )
    return out


def _loop_h(policy, q, objective, i):
    """h_i(s) by loops: beta H + c sum_j E[log q(a^j|a^i) + log q(a^i|a^j)]."""
    n, n_s, n_z = policy.n_agents, policy.n_states, policy.n_latents
    c, out = objective.log_q_weight(n), np.zeros(n_s)
    for s in range(n_s):
        t = policy.tables[i][s]  # (Z, A)
        marg = policy.prior @ t
        h_m = -sum(p * np.log(p) for p in marg if p > 0)
        h_c = -sum(policy.prior[z] * sum(p * np.log(p) for p in t[z] if p > 0) for z in range(n_z))
        ent = {"marginal": h_m, "conditional": h_c, "none": 0.0}[objective.entropy]
        out[s] = objective.entropy_weight * ent
        for j in range(n):
            if j == i:
                continue
            for z, a, b in itertools.product(
                range(n_z), range(policy.n_actions[i]), range(policy.n_actions[j])
            ):
                w = policy.prior[z] * policy.tables[i][s, z, a] * policy.tables[j][s, z, b]
                out[s] += c * w * (np.log(q[(j, i)][s, a, b]) + np.log(q[(i, j)][s, b, a]))
    return out


def test_objective_validates_its_fields_and_gives_the_coefficients():
    o = te.Objective(1.5)
    assert o.entropy_weight == 1.5 and o.log_q_weight(3) == 0.5
    assert te.Objective(1.5, mi_coef="bound").log_q_weight(3) == 0.75
    assert te.Objective(1.5, mi_coef="none").log_q_weight(3) == 0.0
    assert te.Objective(1.5, entropy="none").entropy_weight == 0.0
    assert isinstance(te.Objective(2).beta, float)
    for kwargs, message in [
        ({"beta": -1.0}, "beta: expected a finite temperature >= 0"),
        ({"beta": float("inf")}, "beta: expected a finite temperature"),
        ({"beta": True}, "beta: expected a real number"),
        ({"beta": "1"}, "beta: expected a real number"),
        ({"beta": 1.0, "entropy": "max"}, "entropy: expected one of"),
        ({"beta": 1.0, "mi_coef": "half"}, "mi_coef: expected one of"),
    ]:
        with pytest.raises(ValueError, match=message):
            te.Objective(**kwargs)
    with pytest.raises(ValueError, match="N >= 2"):
        o.log_q_weight(1)


def test_check_evaluation_inputs_refuses_mismatches():
    game, policy, q = _setup()
    o = te.Objective(1.0)
    with pytest.raises(ValueError, match="policy: expected S=3"):
        te.check_evaluation_inputs(game, uniform_policy(2, N_ACTIONS), q, o)
    with pytest.raises(ValueError, match="q: expected S=3"):
        te.check_evaluation_inputs(game, policy, uniform_q(2, N_ACTIONS), o)
    with pytest.raises(ValueError, match="objective: expected a tabular"):
        te.check_evaluation_inputs(game, policy, q, 1.0)
    with pytest.raises(ValueError, match="game: expected a tabular"):
        te.check_evaluation_inputs(None, policy, q, o)


@pytest.mark.parametrize("entropy", te.ENTROPY_MODES)
@pytest.mark.parametrize("mi_coef", te.MI_COEFS)
def test_regularizer_matches_a_loop(entropy, mi_coef):
    _, policy, q = _setup()
    o = te.Objective(1.3, entropy, mi_coef)
    h = te.regularizer(policy, q, o)  # (N, S)
    for i in range(2):
        assert np.allclose(h[i], _loop_h(policy, q, o, i), atol=EXACT, rtol=0)
        assert np.array_equal(te.agent_regularizer(policy, q, o, i), h[i])
    assert np.array_equal(te.entropy_term(policy, te.Objective(1.0, "none")), np.zeros((2, 3)))


@pytest.mark.parametrize("mi_coef", te.MI_COEFS)
def test_global_regularizer_matches_a_loop(mi_coef):
    _, policy, q = _setup(n_actions=(2, 2, 3))
    o = te.Objective(0.7, "marginal", mi_coef)
    c, ent = o.log_q_weight(3), te.entropy_term(policy, o)
    loop = np.zeros(3)
    for s, i, j in itertools.product(range(3), range(3), range(3)):
        if i != j:
            p = np.einsum("z,za,zb->ab", policy.prior, policy.tables[i][s], policy.tables[j][s])
            loop[s] += c * np.sum(p * np.log(q[(j, i)][s]))
    loop += o.beta * ent.sum(axis=0)
    assert np.allclose(te.global_regularizer(policy, q, o), loop, atol=EXACT, rtol=0)


def test_expected_next_and_augmented_reward_match_loops():
    game, policy, q = _setup()
    o = te.Objective(1.0)
    v = np.random.default_rng(3).standard_normal((2, 3))  # (N, S)
    nxt = te.expected_next(game, v)
    h = te.regularizer(policy, q, o)
    r_pi = te.augmented_reward(game, policy, q, o)
    for i, s, k in itertools.product(range(2), range(3), range(6)):
        loop = sum(game.transitions[s, k, t] * v[i, t] for t in range(3))
        assert abs(nxt[i, s, k] - loop) <= EXACT
        r_loop = game.rewards[i, s, k] + GAMMA * sum(
            game.transitions[s, k, t] * h[i, t] for t in range(3)
        )
        assert abs(r_pi[i, s, k] - r_loop) <= EXACT


def test_safe_log_and_spread_on_joint():
    assert np.array_equal(te.safe_log(np.array([1.0, 0.0])), np.array([0.0, -np.inf]))
    rng = np.random.default_rng(0)
    n_actions = (2, 3, 2)
    table = rng.standard_normal((2, 2, 2))  # (S, A_2, A_0)
    spread = te.spread_on_joint(table, (2, 0), n_actions)
    single = te.spread_on_joint(table[:, :, 0] + 0.0, (0,), n_actions)
    for s, (k, a) in itertools.product(range(2), enumerate(_profiles(n_actions))):
        assert spread[s, k] == table[s, a[2], a[0]]
        assert single[s, k] == table[s, a[0], 0]
    with pytest.raises(ValueError, match="table: expected shape"):
        te.spread_on_joint(table, (1, 0), n_actions)
    with pytest.raises(ValueError, match="v: expected shape"):
        te.expected_next(random_game(rng, 2, (2, 2), 0.5), np.zeros((2, 3)))


def test_proof_augmented_reward_matches_a_loop_and_its_limits():
    game, policy, q = _setup()
    o = te.Objective(1.0)
    c = o.log_q_weight(2)
    r_wrong = te.proof_augmented_reward(game, policy, q, o)
    marg = [np.einsum("z,sza->sa", policy.prior, t) for t in policy.tables]
    for s, (k, (a0, a1)) in itertools.product(range(3), enumerate(_profiles(N_ACTIONS))):
        logq = np.log(q[(1, 0)][s, a0, a1]) + np.log(q[(0, 1)][s, a1, a0])
        for i, a in ((0, a0), (1, a1)):
            loop = game.rewards[i, s, k] + GAMMA * (-np.log(marg[i][s, a]) + c * logq)
            assert abs(r_wrong[i, s, k] - loop) <= EXACT
    with pytest.raises(ValueError, match="no conditional entropy"):
        te.proof_augmented_reward(game, policy, q, te.Objective(1.0, "conditional"))
    zero = {**q.tables, (1, 0): np.tile([1.0, 0.0, 0.0], (3, 2, 1))}
    with pytest.raises(ValueError, match="-inf"):
        te.proof_augmented_reward(game, policy, type(q)(zero), o)


def test_check_q_values_refuses_bad_tables():
    game, _, _ = _setup()
    for bad, message in [
        (np.zeros((2, 3, 5)), "Q: expected shape"),
        (np.zeros((2, 3)), "Q: expected 3 dimensions"),
        (np.full((2, 3, 6), np.nan), "Q: expected finite"),
        (np.zeros((2, 3, 6), dtype=np.float32), "Q: expected dtype float64"),
    ]:
        with pytest.raises(ValueError, match=message):
            te.check_q_values(game, bad)


def test_bellman_operator_equals_the_dense_matrix_form():
    game, policy, q = _setup()
    o = te.Objective(0.8, "conditional", "bound")
    big_q = np.random.default_rng(5).standard_normal((2, 3, 6))  # (N, S, K)
    p = te.joint_transition_matrix(game, policy)  # (SK, SK)
    r_pi = te.augmented_reward(game, policy, q, o).reshape(2, -1)  # (N, SK)
    dense = r_pi + GAMMA * big_q.reshape(2, -1) @ p.T
    out = te.bellman_operator(game, policy, q, o, big_q)
    assert np.allclose(out.reshape(2, -1), dense, atol=EXACT, rtol=0)
    v = te.state_values_from_q(game, policy, q, o, big_q)
    loop_v = np.einsum("sk,nsk->ns", _loop_joint(policy), big_q) + te.regularizer(policy, q, o)
    assert np.allclose(v, loop_v, atol=EXACT, rtol=0)
    wrong = te.proof_bellman_operator(game, policy, q, te.Objective(0.8), big_q)
    r_wrong = te.proof_augmented_reward(game, policy, q, te.Objective(0.8)).reshape(2, -1)
    assert np.allclose(wrong.reshape(2, -1), r_wrong + GAMMA * big_q.reshape(2, -1) @ p.T)


def test_joint_transition_matrix_matches_a_loop_and_refuses_large_games():
    game, policy, _ = _setup()
    p = te.joint_transition_matrix(game, policy)
    joint = _loop_joint(policy)
    for (s, k), (t, m) in itertools.product(
        itertools.product(range(3), range(6)), itertools.product(range(3), range(6))
    ):
        assert abs(p[s * 6 + k, t * 6 + m] - game.transitions[s, k, t] * joint[t, m]) <= EXACT
    assert np.allclose(p.sum(axis=1), 1.0, atol=EXACT, rtol=0)
    big = random_game(np.random.default_rng(0), 160, (3, 3, 3), 0.5)  # S K = 4320
    with pytest.raises(ValueError, match="MAX_DENSE_PAIRS"):
        te.joint_transition_matrix(big, uniform_policy(160, (3, 3, 3)))


@pytest.mark.parametrize("entropy", te.ENTROPY_MODES)
def test_exact_routes_agree_with_the_truncated_definition(entropy):
    game, policy, q = _setup(n_latents=3)
    o = te.Objective(1.1, entropy)
    q_dense = te.evaluate_exact(game, policy, q, o)
    v, q_route = te.evaluate_state_values(game, policy, q, o)
    joint = _loop_joint(policy)
    p_s = np.einsum("sk,skt->st", joint, game.transitions)
    per_step = np.einsum("sk,nsk->ns", joint, game.rewards) + te.regularizer(policy, q, o)
    series, power = np.zeros((2, 3)), np.eye(3)  # (N, S), P_S^t (S, S)
    for t in range(N_SERIES):  # eq:value_function1 truncated: gamma^t sum_s' P_S^t(s, s') x(s')
        series += GAMMA**t * (power @ per_step.T).T
        power = p_s @ power
    assert np.allclose(v, series, atol=SERIES_TOL, rtol=0)
    assert np.allclose(q_dense, q_route, atol=SOLVE, rtol=0)
    assert np.allclose(v, te.state_values_from_q(game, policy, q, o, q_route), atol=SOLVE)


def test_global_objective_matches_a_solve_with_the_mean_reward():
    game, policy, q = _setup()
    o = te.Objective(1.0)
    joint = _loop_joint(policy)
    p_s = np.einsum("sk,skt->st", joint, game.transitions)
    per_step = np.einsum("sk,sk->s", joint, game.rewards.mean(0)) + te.global_regularizer(
        policy, q, o
    )
    expected = np.linalg.solve(np.eye(3) - GAMMA * p_s, per_step)
    assert np.allclose(te.evaluate_global_objective(game, policy, q, o), expected, atol=SOLVE)


def test_bellman_iterates_apply_the_operator_step_by_step():
    game, policy, q = _setup()
    o = te.Objective(1.0)
    q0 = np.random.default_rng(0).standard_normal((2, 3, 6))
    it = te.bellman_iterates(game, policy, q, o, q0, 3)
    assert it.shape == (4, 2, 3, 6) and np.array_equal(it[0], q0)
    for k in range(3):
        assert np.allclose(it[k + 1], te.bellman_operator(game, policy, q, o, it[k]), atol=EXACT)
    with pytest.raises(ValueError, match="n_steps"):
        te.bellman_iterates(game, policy, q, o, q0, -1)


def test_evaluate_iterative_meets_its_a_posteriori_bound():
    game, policy, q = _setup()
    o = te.Objective(1.0)
    exact = te.evaluate_exact(game, policy, q, o)
    approx, k = te.evaluate_iterative(game, policy, q, o, tol=1e-8)
    assert np.max(np.abs(approx - exact)) <= 1e-8 and k > 1
    with pytest.raises(ValueError, match="no convergence"):
        te.evaluate_iterative(game, policy, q, o, tol=1e-8, max_iter=3)
    with pytest.raises(ValueError, match="tol"):
        te.evaluate_iterative(game, policy, q, o, tol=0.0)
    start, k0 = te.evaluate_iterative(game, policy, q, o, tol=1e-8, Q0=exact)
    assert k0 == 1 and np.allclose(start, exact, atol=1e-10)


def test_steps_for_accuracy():
    assert te.steps_for_accuracy(0.0, 1e-13) == 1
    for gamma in (0.3, 0.9, 0.99):
        k = te.steps_for_accuracy(gamma, 1e-13)
        assert gamma**k <= 1e-13 < gamma ** (k - 1)
    with pytest.raises(ValueError, match="ratio"):
        te.steps_for_accuracy(0.5, 1.0)


def test_evaluation_is_exact_for_the_uniform_coordination_policy():
    game = coordination_game(2, 0.5)
    policy = uniform_policy(1, (2, 2))
    v, _ = te.evaluate_state_values(game, policy, exact_q(policy), te.Objective(1.0))
    # Closed form: E[r] = 1/2 and h_i = beta log 2 + (beta / 2) 2 (-log 2) = 0 (independent
    # uniform actions, exact q = marginals), so V = (1/2) / (1 - gamma) = 1.
    assert np.allclose(v, 1.0, atol=EXACT, rtol=0)
