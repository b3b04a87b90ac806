"""Erratum E3 (Appendix B, proof of Lemma 2): beta where beta / N is meant.

Both expansion lines of the proof use ``+beta sum_{j!=i} log q_new^{(i,j)}``;
the objective eq:policy_improvement has ``beta / N``.  With ``beta`` the
proof's intermediate inequality
``V_i^old(s) <= E_new[Q_old - beta log pi_new + beta sum_j log q_new^{(i,j)}]``
fails.  Negative control on fixed seeds (notes E3): with ``beta / N`` it holds
at every state, with ``beta`` it is violated.
"""

from __future__ import annotations

import numpy as np

from paper_checks.strategies import q_scale
from tabular.evaluation import Objective, evaluate_state_values
from tabular.games import random_game
from tabular.improvement import improve_agent, improvement_objective
from tabular.information import expected_log_q, random_q
from tabular.policies import random_policy

# Solves of size S = 3: rounding ~1e-14 * scale.
MONO_TOL = 1e-10
# The violation must be unmistakable.
MIN_VIOLATION = 1e-3
SEEDS = tuple(range(5))
N_AGENTS = 3


def _margins(seed):
    """``min_s`` of (RHS - V_old) with beta/N and with the proof's beta, agent 0."""
    rng = np.random.default_rng(seed)
    n_actions = (2,) * N_AGENTS
    game = random_game(rng, 3, n_actions, 0.9, concentration=0.5)
    policy, q = random_policy(rng, 3, n_actions, 2), random_q(rng, 3, n_actions)
    objective = Objective(1.5)  # paper coefficient c = beta / N
    v_old, q_old = evaluate_state_values(game, policy, q, objective)
    p_new, q_new = improve_agent(game, policy, q, 0, q_old[0], objective)
    rhs = improvement_objective(game, p_new, q_new, 0, q_old[0], objective)  # (S,)
    log_q = sum(
        expected_log_q(p_new, q_new, j, 0) + expected_log_q(p_new, q_new, 0, j)
        for j in range(1, N_AGENTS)
    )  # (S,) E_new[sum_j log q^{(0,j)}]
    c = objective.log_q_weight(N_AGENTS)
    rhs_typo = rhs + (objective.beta - c) * log_q  # coefficient beta instead of beta / N
    return np.min(rhs - v_old[0]) / q_scale(q_old), np.min(rhs_typo - v_old[0])


def test_lemma2_proof_inequality_fails_with_beta_instead_of_beta_over_n():
    results = [_margins(seed) for seed in SEEDS]
    assert all(correct >= -MONO_TOL for correct, _ in results)
    assert min(typo for _, typo in results) < -MIN_VIOLATION
