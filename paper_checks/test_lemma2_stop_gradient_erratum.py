"""Erratum E5 (Lemma 2 vs. Sec. 4.1): the lemma does not cover the practical update.

The practical actor loss stops the gradient of term (a) of eq:qxiiij while the
value keeps term (a).  Tabular analogue (derivations 3.4, E5): maximise ``F_s`` with
term (a) held constant, then set ``q`` exact (``stop_grad_a=True``).  Started
from the agent's converged optimum of the full step, one such step lowers
``Q_i``; the full step from the same point does not.  Negative control on
fixed seeds: the decrease exists, and is pinned per seed to the value this
project's code gives (0.0238, 0.2913, 0.2358), so a step other than the
stop-gradient one fails the check.  (derivations E5 quotes 33 of 40 instances with
a largest decrease of 0.15 for an unrecorded family; on seeds 0-39 of this
family 38 converge within 300 steps and 35 of those decrease by more than
1e-3, the largest by 0.524.)
"""

from __future__ import annotations

import numpy as np
import pytest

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
# max(Q_old - Q_stop) of each seed, measured with this project's code (issue 12).
PINNED_DECREASE = {0: 0.02379416273547541, 1: 0.29134530843280615, 2: 0.23576228137280308}
# The converged point is within 1e-12 (policy distance) of the fixed point of the full
# step, and the decrease is smooth in it: reproducible to ~1e-10 relative on every build.
PIN_RTOL = 1e-7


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
        decrease = np.max(q_old[0] - q_stop[0])
        assert decrease == pytest.approx(PINNED_DECREASE[seed], rel=PIN_RTOL)
        decreases.append(decrease)
    assert min(decreases) > MIN_VIOLATION
