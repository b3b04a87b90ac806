"""Sec. 3.3: "maximizing term (a) ... is maximum entropy RL" -- with temperature beta/N, not beta.

Term (a) of eq:obj_mmi_bound_agent reads ``r + beta H(pi^i)``, but term (b)
also depends on ``pi^i``.  Without a latent (|Z| = 1) the optimal q is the
product of marginals, ``q*(a^j | a^i) = pi^j(a^j)``, ``q*(a^i | a^j) = pi^i(a^i)``, so
``max_q F_s = E[Qbar_i] + beta H_i - (beta/N) sum_{j != i} (H_i + H_j)`` and the
joint ``(pi^i, q)`` step of eq:policy_improvement is ``softmax(Qbar_i / (beta/N))``:
the net own-entropy temperature is ``beta/N = alpha`` (derivations 1.1, 3.4, E1).
With the stop-gradient of the practical actor (term (a) of eq:qxiiij held
constant) it is ``softmax(Qbar_i / beta)``: MA-SAC(beta).  The consequence for
whole trajectories (VM3 with |Z| = 1 follows MA-SAC(beta/N) in single-state
games) is checked in ``test_coordination_game_dim_z_0_is_ma_sac.py``.

Code under test: ``tabular.improvement.improve_agent`` (its closed-form
solver for the joint step, the alternating solver under ``stop_grad_a``).
Oracle: ``scipy.optimize.minimize`` (BFGS) on the softmax logits of ``pi^i``,
maximising ``F_s`` written out in the test with its q terms at their Gibbs
optimum (minus conditional entropies, computed numerically with SciPy) -- a
joint BFGS over pi and all q logits stalls at deterministic corners, where
the objective is not jointly concave.
"""

from __future__ import annotations

import string

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize, special

from paper_checks import _oracles as orc
from tabular.evaluation import Objective, evaluate_state_values
from tabular.games import MarkovGame
from tabular.improvement import improve_agent
from tabular.information import exact_q
from tabular.policies import LatentPolicy

# BFGS (gtol 1e-10) on softmax logits of a smooth unimodal function: probabilities to ~1e-7.
TOL_OPTIMUM = 1e-5
# Closed forms and exact iteration in float64: rounding only.
TOL_EXACT = 1e-10
# The temperature-beta reading must miss the optimum by more than this in F_s.
MIN_VALUE_GAP = 1e-6
N_RESTARTS = 1
BFGS = {"gtol": 1e-10}
N_EXAMPLES = 15

agents = st.integers(min_value=2, max_value=3)
actions = st.integers(min_value=2, max_value=3)
betas = st.floats(min_value=0.2, max_value=3.0)
seeds = st.integers(min_value=0, max_value=2**32 - 1)


def _instance(n, n_a, seed):
    """A one-state game with random shared reward, random |Z| = 1 policies and agent i."""
    rng = np.random.default_rng(seed)
    k = n_a**n
    game = MarkovGame(np.ones((1, k, 1)), rng.normal(size=(1, k)), (n_a,) * n, 0.5)
    tables = tuple(orc.dirichlet_rows(rng, 1, n_a, 1.0)[None] for _ in range(n))  # (1, 1, A)
    return game, LatentPolicy(tables, np.ones(1)), int(rng.integers(n))


def _q_bar(game, policy, i, q_i):
    """``Qbar_i(a^i) = sum_{a^-i} prod_{k != i} pi^k(a^k) Q_i(a)`` by one einsum; ``(A_i,)``."""
    n = game.n_agents
    letters = string.ascii_lowercase[:n]
    others = [policy.tables[k][0, 0] for k in range(n) if k != i]
    spec = letters + "," + ",".join(c for k, c in enumerate(letters) if k != i) + "->" + letters[i]
    return np.einsum(spec, q_i[0].reshape(game.n_actions), *others)


def _argmax_over_pi(f, n_i, rng):
    """argmax of ``f(pi)`` over the simplex by BFGS on softmax logits (zero start + restarts)."""
    starts = [np.zeros(n_i)] + [rng.normal(size=n_i) for _ in range(N_RESTARTS)]
    runs = [
        optimize.minimize(lambda x: -f(special.softmax(x)), x0, method="BFGS", options=BFGS)
        for x0 in starts
    ]
    best = min(runs, key=lambda res: res.fun)
    return special.softmax(best.x), -best.fun


def _entropy(p):
    """``-sum p log p`` over all axes (``scipy.special.entr``; fast inside the optimiser)."""
    return special.entr(p).sum()


def _profile(pi, q_bar, partners, beta, c):
    """``max_q F_s(pi, q)``: by Gibbs each log-q term is at best minus a conditional entropy,
    ``E log q(a^j|a^i) <= -H(a^j|a^i) = H(a^i) - H(a^i, a^j)``, with the joint of
    ``pi`` and ``pi^j`` (|Z| = 1) entropies computed numerically (scipy)."""
    h_i = _entropy(pi)
    log_q = sum(
        (h_i - _entropy(np.outer(pi, p_j))) + (_entropy(p_j) - _entropy(np.outer(pi, p_j)))
        for p_j in partners
    )
    return pi @ q_bar + beta * h_i + c * log_q


def _stop_grad_payoff(pi, q_bar, partners, old_pi, beta, c):
    """The practical pi-step objective: term (a) constant, term (b) with q at the old exact
    conditional ``q(a^j|a^i) = p_old(a^j | a^i)``: ``E Qbar + beta H + c sum_j E log q``."""
    log_q = sum(
        orc.expected_log(np.outer(pi, p_j), orc.conditional_rows(np.outer(old_pi, p_j))[0])
        for p_j in partners
    )
    return pi @ q_bar + beta * _entropy(pi) + c * log_q


@settings(max_examples=N_EXAMPLES)
@given(agents, actions, betas, seeds)
def test_joint_pi_q_step_without_latent_is_softmax_at_temperature_beta_over_n(n, n_a, beta, seed):
    """|Z| = 1, coefficient beta/N: improve_agent == BFGS argmax == softmax(Qbar / (beta/N))."""
    game, policy, i = _instance(n, n_a, seed)
    objective = Objective(beta)
    _, q_values = evaluate_state_values(game, policy, exact_q(policy), objective)  # (N, 1, K)
    new_policy, _ = improve_agent(game, policy, exact_q(policy), i, q_values[i], objective)
    q_bar = _q_bar(game, policy, i, q_values[i])  # (A_i,)
    partners = [policy.tables[j][0, 0] for j in range(n) if j != i]
    pi_oracle, _ = _argmax_over_pi(
        lambda pi: _profile(pi, q_bar, partners, beta, beta / n), n_a, np.random.default_rng(seed)
    )
    np.testing.assert_allclose(new_policy.tables[i][0, 0], pi_oracle, atol=TOL_OPTIMUM)
    np.testing.assert_allclose(
        new_policy.tables[i][0, 0], special.softmax(q_bar / (beta / n)), atol=TOL_EXACT
    )


@settings(max_examples=N_EXAMPLES)
@given(agents, actions, betas, seeds)
def test_temperature_beta_reading_is_not_the_optimum(n, n_a, beta, seed):
    """softmax(Qbar / beta) (the 'max-ent with temperature beta' reading) scores strictly lower."""
    game, policy, i = _instance(n, n_a, seed)
    _, q_values = evaluate_state_values(game, policy, exact_q(policy), Objective(beta))
    q_bar = _q_bar(game, policy, i, q_values[i])  # (A_i,)

    partners = [policy.tables[j][0, 0] for j in range(n) if j != i]

    def profile(pi):
        return _profile(pi, q_bar, partners, beta, beta / n)

    _, f_star = _argmax_over_pi(profile, n_a, np.random.default_rng(seed))
    assert abs(profile(special.softmax(q_bar / (beta / n))) - f_star) <= TOL_OPTIMUM
    if np.ptp(q_bar) > 1e-3:
        assert profile(special.softmax(q_bar / beta)) < f_star - MIN_VALUE_GAP


@settings(max_examples=N_EXAMPLES)
@given(agents, actions, betas, seeds)
def test_stop_grad_step_without_latent_is_ma_sac_at_temperature_beta(n, n_a, beta, seed):
    """Stop-gradient on term (a), |Z| = 1: the pi-step at the exact q is softmax(Qbar / beta)."""
    game, policy, i = _instance(n, n_a, seed)
    objective = Objective(beta)
    _, q_values = evaluate_state_values(game, policy, exact_q(policy), objective)
    new_policy, _ = improve_agent(
        game, policy, exact_q(policy), i, q_values[i], objective, stop_grad_a=True
    )
    q_bar = _q_bar(game, policy, i, q_values[i])  # (A_i,)
    partners = [policy.tables[j][0, 0] for j in range(n) if j != i]
    old_pi = policy.tables[i][0, 0]
    pi_oracle, _ = _argmax_over_pi(
        lambda pi: _stop_grad_payoff(pi, q_bar, partners, old_pi, beta, beta / n),
        n_a,
        np.random.default_rng(seed),
    )
    np.testing.assert_allclose(new_policy.tables[i][0, 0], pi_oracle, atol=TOL_OPTIMUM)
    np.testing.assert_allclose(new_policy.tables[i][0, 0], special.softmax(q_bar / beta), atol=1e-8)
