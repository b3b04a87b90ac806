"""Modified policy iteration (Sec. 3.3, end) in a Markov game: J_hat can decrease
(derivations 3.6, E7).

Each agent's own update satisfies Lemma 2, so its own ``V_i`` cannot drop at
its step; but in a Markov game ``pi^i`` also moves the state distribution and
the shared ``q`` tables, and other agents' values and the global objective
``J_hat`` of eq:obj_mmi_bound can fall.  Counterexample (derivations 3.6, the game
``tabular.games.externality_game``): agent 2 first converges (deterministic
``a^2 = 0`` in ``s2``); one improvement of agent 1 then raises ``V_1(s0)`` but
lowers ``V_2(s0)`` and ``J_hat(s0)``.  Mechanism: agent 1's objective contains
``-alpha H_2`` (it likes agent 2 predictable), ``J_hat`` contains ``+alpha H_2``.
Also checked: in random 3-state games every agent's own value is
non-decreasing at its own steps of the full iteration.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings

from paper_checks.strategies import instances
from tabular.evaluation import Objective, evaluate_global_objective, evaluate_state_values
from tabular.games import externality_game
from tabular.improvement import improve_agent
from tabular.information import exact_q
from tabular.iteration import modified_policy_iteration
from tabular.policies import policy_distance, uniform_policy, with_agent

# Solves of size S = 3: rounding ~1e-14 * scale.
MONO_TOL = 1e-10
# The decrease must be unmistakable.
MIN_DECREASE = 1e-3
CONVERGED = 1e-14
MAX_OWN_STEPS = 100
N_EXAMPLES = 20
MAX_SWEEPS = 4
START_S0 = np.array([0.6, 0.4])  # pi^1(. | s0) of derivations 3.6, all else uniform


def _agent_two_converged():
    """The start of derivations 3.6 with agent 2 iterated to convergence (agent 1 fixed)."""
    game, objective = externality_game(0.9), Objective(1.0)
    table = np.array(uniform_policy(3, (2, 2), 1).tables[0])  # (S, Z, A)
    table[0, 0] = START_S0
    policy = with_agent(uniform_policy(3, (2, 2), 1), 0, table)
    q = exact_q(policy)
    for _ in range(MAX_OWN_STEPS):
        _, q_values = evaluate_state_values(game, policy, q, objective)
        new_policy, q = improve_agent(game, policy, q, 1, q_values[1], objective)
        moved, policy = policy_distance(policy, new_policy), new_policy
        if moved <= CONVERGED:
            return game, policy, q, objective
    raise AssertionError("agent 2 did not converge")


def test_policy_iteration_one_agents_improvement_lowers_the_other_and_the_global_objective():
    game, policy, q, objective = _agent_two_converged()
    v_old, q_old = evaluate_state_values(game, policy, q, objective)
    j_old = evaluate_global_objective(game, policy, q, objective)
    new_policy, new_q = improve_agent(game, policy, q, 0, q_old[0], objective)
    v_new, _ = evaluate_state_values(game, new_policy, new_q, objective)
    j_new = evaluate_global_objective(game, new_policy, new_q, objective)
    assert new_policy.tables[1][2, 0, 0] > 1.0 - 1e-6  # agent 2 plays a^2 = 0 in s2
    assert np.all(v_new[0] >= v_old[0] - MONO_TOL * (1.0 + np.max(np.abs(v_old))))
    assert v_new[1, 0] < v_old[1, 0] - MIN_DECREASE
    assert j_new[0] < j_old[0] - MIN_DECREASE


@settings(max_examples=N_EXAMPLES)
@given(instances(max_states=3, max_latents=2))
def test_policy_iteration_each_agent_never_lowers_its_own_value_in_markov_games(inst):
    history = modified_policy_iteration(
        inst.game, inst.policy, inst.q, inst.objective, max_sweeps=MAX_SWEEPS
    )
    steps = np.arange(history.agents.size)
    own = history.values[1:][steps, history.agents] - history.values[:-1][steps, history.agents]
    assert np.all(own >= -MONO_TOL * (1.0 + np.max(np.abs(history.values))))
