"""Erratum E5 (Lemma 2 vs. Sec. 4.1): the lemma does not cover the practical update.

The practical actor loss stops the gradient of term (a) of eq:qxiiij while the
value keeps term (a).  Tabular analogue (notes 3.4, E5): maximise ``F_s`` with
term (a) held constant, then set ``q`` exact (``stop_grad_a=True``).  Started
from the agent's converged optimum of the full step, one such step lowers
``Q_i``; the full step from the same point does not.  Negative control on
fixed seeds: the decrease exists.
"""

from __future__ import annotations

import numpy as np

from paper_checks.strategies import q_scale
from tabular.evaluation import Objective, evaluate_state_values
from tabular.games import random_game
from tabular.improvement import improve_agent
from tabular.information import exact_q
from tabular.policies import policy_distance, random_policy

# Solves of size S = 3: rounding ~1e-14 * scale.
MONO_TOL = 1e-10
# The violation must be unmistakable.
MIN_VIOLATION = 1e-3
# The agent's own full steps have converged when no entry moves by more than this.
CONVERGED = 1e-12
MAX_OWN_STEPS = 300
SEEDS = (0, 1, 2)


def _converged_point(seed):
    """A random game and agent 0 iterated to its converged full-step optimum (others fixed)."""
    rng = np.random.default_rng(seed)
    game = random_game(rng, 3, (2, 2), 0.9, concentration=0.5)
    policy = random_policy(rng, 3, (2, 2), 2)
    q, objective = exact_q(policy), Objective(1.0)
    for _ in range(MAX_OWN_STEPS):
        _, q_values = evaluate_state_values(game, policy, q, objective)
        new_policy, q = improve_agent(game, policy, q, 0, q_values[0], objective)
        moved, policy = policy_distance(policy, new_policy), new_policy
        if moved <= CONVERGED:
            return game, policy, q, objective
    raise AssertionError(f"seed {seed}: agent 0 did not converge in {MAX_OWN_STEPS} steps")


def test_lemma2_does_not_cover_the_stop_gradient_step():
    decreases = []
    for seed in SEEDS:
        game, policy, q, objective = _converged_point(seed)
        _, q_old = evaluate_state_values(game, policy, q, objective)
        full = improve_agent(game, policy, q, 0, q_old[0], objective)
        stop = improve_agent(game, policy, q, 0, q_old[0], objective, stop_grad_a=True)
        _, q_full = evaluate_state_values(game, *full, objective)
        _, q_stop = evaluate_state_values(game, *stop, objective)
        assert np.all(q_full[0] >= q_old[0] - MONO_TOL * q_scale(q_old))
        decreases.append(np.max(q_old[0] - q_stop[0]))
    assert max(decreases) > MIN_VIOLATION
