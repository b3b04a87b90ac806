"""Erratum E3 (Appendix B, proof of Lemma 2): beta where beta / N is meant.

Both expansion lines of the proof use ``+beta sum_{j!=i} log q_new^{(i,j)}``;
the objective eq:policy_improvement has ``beta / N``.  With ``beta`` the
proof's intermediate inequality
``V_i^old(s) <= E_new[Q_old - beta log pi_new + beta sum_j log q_new^{(i,j)}]``
fails.  Negative control on fixed instances (derivations E3): ``V_old`` is the
paper's objective (``c = beta / N``); the proof's step is the solver of
eq:policy_improvement run at ``c = beta`` (at N = 2 that is
``mi_coef="bound"``, ``c = beta / (N - 1) = beta``), and its right-hand side
``F_s`` at ``c = beta`` falls below ``V_old(s)`` at some state; the same solver
at ``c = beta / N`` keeps the inequality at every state (Lemma 2's chain).

Pinned to what this project's code gives on 100 recorded instances (3 states,
2 x 2 actions, |Z| = 2, gamma = 0.9, beta = 1, Dirichlet(0.5) transitions,
random q): the inequality fails at some state in 71 of them, by at most
0.6456 (seed 53).  (derivations E3 quotes 88 of 100 for an unrecorded family.)
"""

from __future__ import annotations

import numpy as np
import pytest

from paper_checks.strategies import q_scale
from tabular.evaluation import Objective, evaluate_state_values
from tabular.games import random_game
from tabular.improvement import improve_agent, improvement_objective
from tabular.information import random_q
from tabular.policies import random_policy

# Solves of size S = 3: rounding ~1e-14 * scale.
MONO_TOL = 1e-10
# The violation must be unmistakable.
MIN_VIOLATION = 1e-3
SEEDS = tuple(range(100))
N_AGENTS = 2
BETA = 1.0
# Measured with this project's code (issue 12): instances with a violation and the worst.
PINNED_N_VIOLATING = 71
PINNED_WORST_MARGIN = -0.645626063805365
# Exact solves and a deterministic 3-round solver: ~1e-13 relative; 1e-9 leaves room for
# other BLAS/LAPACK builds and no room for another coefficient or step.
PIN_RTOL = 1e-9


def _margins(seed):
    """``min_s`` of (RHS - V_old): the solver at ``c = beta / N`` (scaled) and at ``c = beta``."""
    rng = np.random.default_rng(seed)
    n_actions = (2,) * N_AGENTS
    game = random_game(rng, 3, n_actions, 0.9, concentration=0.5)
    policy, q = random_policy(rng, 3, n_actions, 2), random_q(rng, 3, n_actions)
    paper = Objective(BETA)  # c = beta / N
    typo = Objective(BETA, mi_coef="bound")  # c = beta / (N - 1) = beta at N = 2
    v_old, q_old = evaluate_state_values(game, policy, q, paper)
    margins = []
    for objective in (paper, typo):
        p_new, q_new = improve_agent(game, policy, q, 0, q_old[0], objective)
        rhs = improvement_objective(game, p_new, q_new, 0, q_old[0], objective)  # (S,)
        margins.append(np.min(rhs - v_old[0]))
    return margins[0] / q_scale(q_old), margins[1]


def test_lemma2_proof_inequality_fails_with_beta_instead_of_beta_over_n():
    assert Objective(BETA, mi_coef="bound").log_q_weight(N_AGENTS) == BETA  # the proof's c
    results = [_margins(seed) for seed in SEEDS]
    assert all(correct >= -MONO_TOL for correct, _ in results)
    typo = np.array([t for _, t in results])  # (100,)
    assert int(np.sum(typo < -MIN_VIOLATION)) == PINNED_N_VIOLATING
    assert int(np.sum(typo < 0.0)) == PINNED_N_VIOLATING  # no borderline instance
    assert typo.min() == pytest.approx(PINNED_WORST_MARGIN, rel=PIN_RTOL)
