"""Erratum E6 (Lemma 1, Sec. 3.3 / Appendix B): the lemma needs gamma < 1 and bounded r_pi.

The Background allows ``gamma in [0, 1]`` and the lemma states no condition on
``q``.  The contraction argument needs ``gamma < 1`` and a bounded augmented
reward, i.e. ``q > 0`` wherever ``p_s > 0`` (else ``log q = -inf``).  Checks:

* at ``gamma = 1`` the operator has no fixed point: in a one-state game with
  ``E[r] + h != 0`` the iterates drift by exactly ``E[r] + h`` per step (the
  operator is applied by hand, since ``MarkovGame`` refuses ``gamma = 1``);
* as ``q -> 0`` on the support, ``h_i`` falls like ``c p log(eps)`` without
  bound, and at ``q = 0`` the evaluation refuses (``ValueError``) instead of
  returning ``-inf``.
"""

from __future__ import annotations

import numpy as np
import pytest

from tabular.evaluation import Objective, agent_regularizer, evaluate_state_values, regularizer
from tabular.games import MarkovGame, coordination_game
from tabular.information import VariationalQ, exact_q
from tabular.policies import joint_policy, uniform_policy

# One-state sums of 4 terms: rounding ~1e-15.
TOL = 1e-12
N_DRIFT_STEPS = 50
EPSILONS = (1e-2, 1e-4, 1e-8, 1e-16)


def test_lemma1_needs_gamma_below_one():
    game = coordination_game(2, gamma=0.5)
    with pytest.raises(ValueError, match="gamma"):
        MarkovGame(np.array(game.transitions), np.array(game.rewards), game.n_actions, 1.0)
    policy = uniform_policy(1, (2, 2), 1)
    objective = Objective(1.0)
    q = exact_q(policy)
    joint, h = joint_policy(policy), regularizer(policy, q, objective)  # (1, K), (N, 1)
    drift = joint[0] @ game.rewards[0, 0] + h[0, 0]  # E[r] + h per step
    assert abs(drift) > 0.1
    current = np.zeros(game.n_joint)  # (K,)
    for _ in range(N_DRIFT_STEPS):  # the operator of eq:bellman at gamma = 1
        nxt = game.rewards[0, 0] + (joint[0] @ current + h[0, 0])
        step, current = nxt - current, nxt
    assert np.max(np.abs(step - drift)) <= TOL
    assert np.max(np.abs(current)) >= (N_DRIFT_STEPS - 1) * abs(drift)


def _one_sided_q(eps):
    """``q(a^1 | a^0) = (1 - eps, eps)`` for both ``a^0``; the reverse pair uniform."""
    row = np.array([1.0 - eps, eps])
    return VariationalQ({(1, 0): np.tile(row, (1, 2, 1)), (0, 1): np.full((1, 2, 2), 0.5)})


def test_lemma1_needs_q_positive_on_the_support():
    game = coordination_game(2, gamma=0.5)
    policy = uniform_policy(1, (2, 2), 1)  # p_s(a^0, a^1) = 1/4 everywhere
    objective = Objective(1.0)
    c = objective.log_q_weight(2)
    h = np.array([agent_regularizer(policy, _one_sided_q(e), objective, 0)[0] for e in EPSILONS])
    # E_{p_s} log q(a^1|a^0) = (log(1 - eps) + log eps) / 2; the other terms do not move.
    expected_change = c * 0.5 * (np.log1p(-np.array(EPSILONS)) + np.log(EPSILONS))
    assert np.allclose(h - h[0], expected_change - expected_change[0], rtol=0.0, atol=TOL)
    assert np.all(np.diff(h) < 0.0)  # no lower bound: h -> -inf as eps -> 0
    with pytest.raises(ValueError, match="E6"):
        evaluate_state_values(game, policy, _one_sided_q(0.0), objective)
