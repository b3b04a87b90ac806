"""Erratum E7 (Sec. 3.3): J_hat^i is "the terms of J_hat associated with pi^i" only per state.

eq:obj_mmi_bound_agent is introduced as the sum of the terms of
eq:obj_mmi_bound that involve ``pi^i``.  Per state this is exact: in a
single-state game ``J_hat - J_hat^i`` does not change when ``pi^i`` changes
(``q`` fixed).  In a Markov game ``pi^i`` also moves the state distribution,
so ``J_hat - J_hat^i`` depends on ``pi^i`` and the agent-wise iteration is not
coordinate ascent on ``J_hat`` (derivations E7).  ``J_hat^i`` is agent i's value
``V_i`` (eq:value_function1), ``J_hat`` the global value.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from paper_checks.strategies import instances
from tabular.evaluation import Objective, evaluate_global_objective, evaluate_state_values
from tabular.games import externality_game
from tabular.information import random_q
from tabular.policies import random_policy, with_agent

N_EXAMPLES = 30
# Differences of 1x1 solves: rounding ~1e-14 * scale.
INVARIANCE_TOL = 1e-10
MIN_CHANGE = 1e-3


def _difference(game, policy, q, objective, i):
    """``J_hat(s) - V_i(s)`` per state; ``(S,)``."""
    v, _ = evaluate_state_values(game, policy, q, objective)
    return evaluate_global_objective(game, policy, q, objective) - v[i]


@settings(max_examples=N_EXAMPLES)
@given(instances(max_states=1, shared_reward=True), st.data())
def test_agent_objective_differs_from_global_by_terms_free_of_pi_i_in_single_state_games(
    inst, data
):
    i = data.draw(st.integers(0, inst.game.n_agents - 1), label="agent")
    g, p, q, o = inst.game, inst.policy, inst.q, inst.objective
    other = random_policy(inst.rng, g.n_states, g.n_actions, p.n_latents, 0.5).tables[i]
    before = _difference(g, p, q, o, i)
    after = _difference(g, with_agent(p, i, other), q, o, i)
    scale = 1.0 + np.max(np.abs(evaluate_global_objective(g, p, q, o)))
    assert np.max(np.abs(after - before)) <= INVARIANCE_TOL * scale


def test_agent_objective_is_not_the_global_objective_in_a_markov_game():
    game, objective = externality_game(0.9), Objective(1.0)
    rng = np.random.default_rng(0)
    policy = random_policy(rng, 3, (2, 2), 1)
    q = random_q(rng, 3, (2, 2))
    other = random_policy(rng, 3, (2, 2), 1).tables[0]
    before = _difference(game, policy, q, objective, 0)
    after = _difference(game, with_agent(policy, 0, other), q, objective, 0)
    assert np.max(np.abs(after - before)) > MIN_CHANGE
