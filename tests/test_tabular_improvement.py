"""Unit tests of ``tabular.improvement``: the stable helpers, payoffs, q/pi steps and solvers.

References: loops over states, latents and joint actions; ``scipy.special.softmax``;
a SciPy optimiser (BFGS on softmax logits) for the Blahut-Arimoto pi-step.
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.special import softmax

from tabular import improvement as tm
from tabular.evaluation import Objective, entropy_term, evaluate_state_values, safe_log
from tabular.games import random_game
from tabular.information import entropy, exact_conditional, exact_q, random_q
from tabular.policies import LatentPolicy, random_policy, with_agent

# Loops vs vectorised sums of <= 50 terms of size <= 20: rounding ~1e-14.
EXACT = 1e-12
# Monotone steps: exact in exact arithmetic, rounding of F ~1e-14 * |F|.
MONO = 1e-12
# BFGS on logits (gtol 1e-10) reaches the concave optimum to ~1e-10 in F.
ORACLE = 1e-8
N_ACTIONS = (2, 3, 2)
GAMMA = 0.8
# Blahut-Arimoto vs BFGS restarts (derivations 3.4: 300 sweeps match the best of the restarts).
N_BA_INSTANCES = 3
N_BA_SWEEPS = 300
N_BFGS_STARTS = 4
BA_TEMPERATURE = 0.7


def _setup(seed=0, n_latents=2, n_actions=N_ACTIONS):
    rng = np.random.default_rng(seed)
    game = random_game(rng, 2, n_actions, GAMMA, 0.5)
    policy = random_policy(rng, 2, n_actions, n_latents, 0.7)
    return game, policy, random_q(rng, 2, n_actions)


def _q_values(game, policy, q, objective):
    return evaluate_state_values(game, policy, q, objective)[1]


def test_tempered_softmax_matches_scipy_and_survives_extreme_inputs():
    x = np.random.default_rng(0).standard_normal((3, 4))
    assert np.allclose(tm.tempered_softmax(x, 0.7), softmax(x / 0.7, axis=-1), atol=EXACT)
    prior = np.log(np.array([0.1, 0.2, 0.3, 0.4]))
    assert np.allclose(
        tm.tempered_softmax(x, 2.0, prior), softmax(x / 2.0 + prior, axis=-1), atol=EXACT
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = tm.tempered_softmax(np.array([[1e300, -1e300, 0.0]]), 1e-300)
        assert np.array_equal(out, [[1.0, 0.0, 0.0]])
        out = tm.tempered_softmax(np.array([[-np.inf, 2.0, 2.0]]), 1.0)
        assert np.allclose(out, [[0.0, 0.5, 0.5]], atol=EXACT)
        # subnormal T: the best entry on the prior's support wins, not the unsupported max
        out = tm.tempered_softmax(
            np.array([[5.0, 1.0, 2.0]]), 5e-324, safe_log(np.array([[0, 1, 1.0]]))
        )
        assert np.array_equal(out, [[0.0, 0.0, 1.0]])
    for bad, message in [
        (np.array([[-np.inf, -np.inf]]), "no finite entry"),
        (np.array([[np.nan, 1.0]]), "NaN"),
        (np.array([[np.inf, 1.0]]), "NaN or \\+inf"),
    ]:
        with pytest.raises(ValueError, match=message):
            tm.tempered_softmax(bad, 1.0)
    with pytest.raises(ValueError, match="temperature"):
        tm.tempered_softmax(x, 0.0)
    with pytest.raises(ValueError, match="no finite entry"):
        tm.tempered_softmax(np.zeros((1, 2)), 1.0, np.full((1, 2), -np.inf))


def test_greedy_is_one_hot_at_the_first_maximiser():
    out = tm.greedy(np.array([[1.0, 3.0, 3.0], [-np.inf, 0.0, -1.0]]))
    assert np.array_equal(out, [[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    with pytest.raises(ValueError, match="NaN"):
        tm.greedy(np.array([np.nan, 1.0]))


def test_others_expectation_matches_a_loop():
    _, policy, _ = _setup()
    q_i = np.random.default_rng(1).standard_normal((2, 12))  # (S, K)
    profiles = list(itertools.product(*[range(n) for n in N_ACTIONS]))
    for i in range(3):
        out = tm.others_expectation(policy, i, q_i)
        loop = np.zeros((2, 2, N_ACTIONS[i]))
        for s, z, (k, a) in itertools.product(range(2), range(2), enumerate(profiles)):
            w = np.prod([policy.tables[m][s, z, a[m]] for m in range(3) if m != i])
            loop[s, z, a[i]] += w * q_i[s, k]
        assert np.allclose(out, loop, atol=EXACT, rtol=0)


@pytest.mark.parametrize("stop_grad_a", [False, True])
def test_pi_step_payoff_matches_a_loop(stop_grad_a):
    game, policy, q = _setup()
    o = Objective(1.2)
    q_i = _q_values(game, policy, q, o)[1]
    g = tm.pi_step_payoff(game, policy, q, 1, q_i, o, stop_grad_a)
    loop = tm.others_expectation(policy, 1, q_i).copy()
    c = o.log_q_weight(3)
    for s, z, a, j in itertools.product(range(2), range(2), range(3), (0, 2)):
        for b in range(N_ACTIONS[j]):
            w = policy.tables[j][s, z, b]
            loop[s, z, a] += c * w * np.log(q[(j, 1)][s, a, b])  # term (b)
            if not stop_grad_a:
                loop[s, z, a] += c * w * np.log(q[(1, j)][s, b, a])  # term (a)
    assert np.allclose(g, loop, atol=EXACT, rtol=0)


@pytest.mark.parametrize("entropy_mode", ["marginal", "conditional", "none"])
def test_improvement_objective_is_v_old_at_the_old_point_and_the_payoff_form(entropy_mode):
    game, policy, q = _setup()
    o = Objective(0.9, entropy_mode, "bound")
    v, big_q = evaluate_state_values(game, policy, q, o)
    for i in range(3):
        f = tm.improvement_objective(game, policy, q, i, big_q[i], o)
        assert np.allclose(f, v[i], atol=EXACT, rtol=0)  # F_s(pi_old, q_old) = V_old(s)
        g = tm.pi_step_payoff(game, policy, q, i, big_q[i], o)
        payoff_form = np.einsum("z,sza,sza->s", policy.prior, policy.tables[i], g)
        payoff_form += o.entropy_weight * entropy_term(policy, o)[i]
        assert np.allclose(f, payoff_form, atol=EXACT, rtol=0)


def test_improvement_inputs_are_checked():
    game, policy, q = _setup()
    o = Objective(1.0)
    with pytest.raises(ValueError, match="Q_i: expected shape"):
        tm.improvement_objective(game, policy, q, 0, np.zeros((2, 11)), o)
    with pytest.raises(ValueError, match="agent index"):
        tm.pi_step_payoff(game, policy, q, 3, np.zeros((2, 12)), o)
    with pytest.raises(ValueError, match="Q_i: expected shape"):
        tm.others_expectation(policy, 0, np.zeros((2, 5)))
    with pytest.raises(ValueError, match="objective: expected"):
        tm.closed_form_improvement(game, policy, 0, np.zeros((2, 12)), "beta")
    for kwargs, message in [
        ({"solver": "newton"}, "solver"),
        ({"n_rounds": 0}, "n_rounds"),
        ({"n_ba_sweeps": 1.5}, "n_ba_sweeps"),
    ]:
        with pytest.raises(ValueError, match=message):
            tm.improve_agent(game, policy, q, 0, np.zeros((2, 12)), o, **kwargs)


def test_q_step_sets_the_agents_pairs_exact_and_cannot_lower_the_objective():
    game, policy, q = _setup()
    o = Objective(1.0)
    q_i = _q_values(game, policy, q, o)[0]
    new = tm.q_step(policy, q, 0)
    for j in (1, 2):
        assert np.array_equal(new[(j, 0)], exact_conditional(policy, j, 0))
        assert np.array_equal(new[(0, j)], exact_conditional(policy, 0, j))
    assert np.array_equal(new[(1, 2)], q[(1, 2)]) and np.array_equal(new[(2, 1)], q[(2, 1)])
    before = tm.improvement_objective(game, policy, q, 0, q_i, o)
    after = tm.improvement_objective(game, policy, new, 0, q_i, o)
    assert np.all(after >= before - MONO)


def _fixed_q_objective(table, g, prior, beta):
    """``sum_z p(z) sum_a pi G + beta H(pi_bar)`` per state, for a fixed payoff G."""
    return np.einsum("z,sza,sza->s", prior, table, g) + beta * entropy(
        np.einsum("z,sza->sa", prior, table)
    )


def test_blahut_arimoto_sweeps_are_monotone_and_reach_the_optimum():
    rng = np.random.default_rng(4)
    prior = np.array([0.2, 0.5, 0.3])
    for _ in range(N_BA_INSTANCES):
        g = 2.0 * rng.standard_normal((1, 3, 4))  # (S, Z, A)
        table = random_policy(rng, 1, (4, 4), 3).tables[0]
        values = [_fixed_q_objective(table, g, prior, BA_TEMPERATURE)]
        for _ in range(N_BA_SWEEPS):
            table = tm.blahut_arimoto_sweep(table, g, prior, BA_TEMPERATURE)
            values.append(_fixed_q_objective(table, g, prior, BA_TEMPERATURE))
        assert np.all(np.diff(np.array(values), axis=0) >= -MONO)

        def negative(x, g=g):
            """-F and its gradient in the logits (softmax chain rule)."""
            t = softmax(x.reshape(1, 3, 4), -1)  # (1, Z, A)
            m = np.einsum("z,sza->sa", prior, t)  # (1, A)
            d = prior[None, :, None] * (g - BA_TEMPERATURE * (np.log(m)[:, None, :] + 1.0))
            grad = t * (d - np.sum(t * d, axis=-1, keepdims=True))  # dF / dlogits
            return -_fixed_q_objective(t, g, prior, BA_TEMPERATURE)[0], -grad.ravel()

        starts = 3.0 * rng.standard_normal((N_BFGS_STARTS, 12))
        best = min(
            minimize(negative, x0, jac=True, method="BFGS", options={"gtol": 1e-10}).fun
            for x0 in starts
        )
        assert values[-1][0] >= -best - ORACLE


def test_blahut_arimoto_with_one_latent_is_the_softmax_and_handles_dead_actions():
    g = np.random.default_rng(0).standard_normal((2, 1, 3))
    table = np.full((2, 1, 3), 1.0 / 3.0)
    out = tm.blahut_arimoto_sweep(table, g, np.ones(1), 0.5)
    assert np.allclose(out, softmax(g / 0.5, axis=-1), atol=EXACT)
    dead = np.array([[[1.0, 0.0], [1.0, 0.0]]])  # action 1 never played: rho = p(z) (D-33)
    out = tm.blahut_arimoto_sweep(dead, np.zeros((1, 2, 2)), np.array([0.5, 0.5]), 1.0)
    assert np.all(out[..., 1] > 0.0)


def test_pi_step_dispatches_on_the_entropy_weight_and_mode():
    rng = np.random.default_rng(2)
    g = rng.standard_normal((2, 3, 3))
    table = random_policy(rng, 2, (3, 3), 3).tables[0]
    prior = np.array([0.3, 0.3, 0.4])
    greedy = tm.pi_step(table, g, prior, Objective(0.0), 5)
    assert np.array_equal(greedy, tm.greedy(g))
    assert np.array_equal(tm.pi_step(table, g, prior, Objective(2.0, "none"), 5), tm.greedy(g))
    cond = tm.pi_step(table, g, prior, Objective(0.6, "conditional"), 5)
    assert np.allclose(cond, softmax(g / 0.6, axis=-1), atol=EXACT)
    with pytest.raises(ValueError, match="pi-step: expected G and table of one shape"):
        tm.pi_step(table, g[:, :2], prior, Objective(0.6), 7)
    with pytest.raises(ValueError, match="pi-step"):
        tm.blahut_arimoto_sweep(table, g, prior[:2] / prior[:2].sum(), 0.6)
    marg = tm.pi_step(table, g, prior, Objective(0.6), 7)
    loop = table
    for _ in range(7):
        loop = tm.blahut_arimoto_sweep(loop, g, prior, 0.6)
    assert np.array_equal(marg, loop)


def test_closed_form_improvement_temperatures():
    game, policy, q = _setup(n_latents=1)
    q_i = _q_values(game, policy, q, Objective(1.0))[1]
    q_bar = tm.others_expectation(policy, 1, q_i)
    for o, temperature in [
        (Objective(1.5), 0.5),
        (Objective(1.5, mi_coef="none"), 1.5),
        (Objective(1.5, "conditional"), 0.5),
    ]:
        out = tm.closed_form_improvement(game, policy, 1, q_i, o)
        assert np.allclose(out, softmax(q_bar / temperature, axis=-1), atol=EXACT)
    stop = tm.closed_form_improvement(game, policy, 1, q_i, Objective(1.5), stop_grad_a=True)
    assert np.allclose(stop, softmax(q_bar / 1.5, axis=-1), atol=EXACT)
    for o in (Objective(1.5, mi_coef="bound"), Objective(1.5, "none"), Objective(0.0)):
        assert np.array_equal(tm.closed_form_improvement(game, policy, 1, q_i, o), tm.greedy(q_bar))
    _, two, _ = _setup(n_latents=2)
    with pytest.raises(ValueError, match="needs Z = 1"):
        tm.closed_form_improvement(game, two, 1, q_i, Objective(1.0))


def test_improve_agent_solvers_touch_only_the_agents_blocks_and_are_deterministic():
    game, policy, q = _setup()
    o = Objective(1.0)
    q_i = _q_values(game, policy, q, o)[2]
    p1, q1 = tm.improve_agent(game, policy, q, 2, q_i, o)
    p2, q2 = tm.improve_agent(game, policy, q, 2, q_i, o)
    assert all(a.tobytes() == b.tobytes() for a, b in zip(p1.tables, p2.tables, strict=True))
    assert all(q1[k].tobytes() == q2[k].tobytes() for k in q1.tables)
    assert np.array_equal(p1.tables[0], policy.tables[0])
    assert np.array_equal(p1.tables[1], policy.tables[1])
    assert np.array_equal(q1[(1, 0)], q[(1, 0)]) and np.array_equal(q1[(0, 1)], q[(0, 1)])
    assert np.array_equal(q1[(2, 0)], exact_conditional(p1, 2, 0))
    manual_policy, manual_q = policy, q
    for _ in range(tm.DEFAULT_ROUNDS):
        manual_q = tm.q_step(manual_policy, manual_q, 2)
        g = tm.pi_step_payoff(game, manual_policy, manual_q, 2, q_i, o)
        table = tm.pi_step(manual_policy.tables[2], g, policy.prior, o, tm.DEFAULT_BA_SWEEPS)
        manual_policy = with_agent(manual_policy, 2, table)
    assert np.array_equal(p1.tables[2], manual_policy.tables[2])


def test_improve_agent_auto_uses_the_closed_form_at_one_latent():
    game, policy, q = _setup(n_latents=1)
    o = Objective(1.0)
    q_i = _q_values(game, policy, q, o)[0]
    auto, q_auto = tm.improve_agent(game, policy, q, 0, q_i, o)
    closed = tm.closed_form_improvement(game, policy, 0, q_i, o)
    assert np.array_equal(auto.tables[0], closed)
    assert np.array_equal(q_auto[(1, 0)], exact_q(auto)[(1, 0)])
    stop, _ = tm.improve_agent(game, policy, q, 0, q_i, o, stop_grad_a=True)
    expected = tm.closed_form_improvement(game, policy, 0, q_i, o, stop_grad_a=True)
    assert np.allclose(stop.tables[0], expected, atol=EXACT, rtol=0)


def test_improve_agent_keeps_a_deterministic_coordinated_profile_fixed():
    from tabular.games import coordination_game

    game = coordination_game(2)
    table = np.array([[[1.0, 0.0], [0.0, 1.0]]])  # a = z: the optimum of derivations 3.7
    policy = LatentPolicy((table, table.copy()), np.array([0.5, 0.5]))
    q = exact_q(policy)
    o = Objective(1.2)
    q_i = _q_values(game, policy, q, o)[0]
    new, _ = tm.improve_agent(game, policy, q, 0, q_i, o)
    assert np.allclose(new.tables[0], table, atol=EXACT, rtol=0)
