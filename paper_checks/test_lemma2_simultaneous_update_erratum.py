"""Erratum E5, second part (Lemma 2 vs. Sec. 4.1 / Alg. 1): simultaneous updates are not covered.

Lemma 2 improves one agent with the others fixed; the deep algorithm updates
all agents at once from one snapshot.  In the 2x2 coordination game (derivations
3.7) with beta = 0.1 and no latent, starting anti-coordinated, every agent's
soft best response to the other's old action swaps the profile
``(A, B) -> (B, A) -> (A, B) -> ...``: both values fall and the updates cycle,
while the same steps taken in turn (modified policy iteration) coordinate.
Negative control, deterministic instance.
"""

from __future__ import annotations

import numpy as np

from tabular.evaluation import Objective, evaluate_state_values
from tabular.games import coordination_game, expected_reward
from tabular.improvement import improve_agent
from tabular.information import exact_q
from tabular.iteration import modified_policy_iteration
from tabular.policies import LatentPolicy, execution_joint

BETA = 0.1
N_SIMULTANEOUS = 4
# The violation must be unmistakable; the cycle repeats to within float rounding of softmax.
MIN_DROP = 1e-3
CYCLE_TOL = 1e-6
COORDINATED_TOL = 1e-6


def _anti_coordinated():
    a = np.array([[[0.9, 0.1]]])  # agent 1 mostly A
    b = np.array([[[0.1, 0.9]]])  # agent 2 mostly B
    return LatentPolicy((a, b), np.ones(1))


def _simultaneous_step(game, policy, objective):
    """Every agent improves against the same snapshot; q set exact for the new profile."""
    _, q_values = evaluate_state_values(game, policy, exact_q(policy), objective)
    tables = tuple(
        improve_agent(game, policy, exact_q(policy), i, q_values[i], objective)[0].tables[i]
        for i in range(game.n_agents)
    )
    return LatentPolicy(tables, policy.prior)


def test_simultaneous_soft_best_responses_lower_every_value_and_cycle():
    game, objective = coordination_game(2, 0.9), Objective(BETA)
    policies = [_anti_coordinated()]
    for _ in range(N_SIMULTANEOUS):
        policies.append(_simultaneous_step(game, policies[-1], objective))
    v0, _ = evaluate_state_values(game, policies[0], exact_q(policies[0]), objective)
    v1, _ = evaluate_state_values(game, policies[1], exact_q(policies[1]), objective)
    assert np.all(v1 < v0 - MIN_DROP)
    first = [t[0, 0, 0] for t in policies[1].tables]
    for t in range(1, N_SIMULTANEOUS):
        now, nxt = policies[t].tables, policies[t + 1].tables
        assert all(abs(x[0, 0, 0] - y[0, 0, 0]) > 0.9 for x, y in zip(now, nxt, strict=True))
    assert all(
        abs(t[0, 0, 0] - f) <= CYCLE_TOL for t, f in zip(policies[3].tables, first, strict=True)
    )
    start = _anti_coordinated()
    in_turn = modified_policy_iteration(game, start, exact_q(start), objective)
    reward = expected_reward(game, execution_joint(in_turn.policies[-1]))[0, 0]
    assert in_turn.converged and abs(reward - 1.0) <= COORDINATED_TOL
