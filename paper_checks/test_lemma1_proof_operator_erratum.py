"""Erratum E2 (Appendix B, proof of Lemma 1): the proof's augmented reward is at the wrong time.

The proof writes ``-beta log pi^i(a_t^i|s_t) + beta/N sum log q^{(i,j)}(a_t^i, a_t^j, s_t)``
inside ``gamma E_{s_{t+1}, a_{t+1}}[.]``; these terms come from ``V_i(s_{t+1})``
and must be evaluated at ``t + 1``.  The corrected augmented reward is
``r_pi(s,a) = r(s,a) + gamma sum_s' T(s'|s,a) h_i(s')`` (derivations E2, Sec. 3.2).
The lemma is true; the operator the proof analyses has a different fixed point.

Negative control on fixed seeds: the proof operator's own fixed point (a true
fixed point: its residual is ~0) is far from ``Q^pi``, while the main-text
operator eq:bellman reproduces ``Q^pi`` of the state-value route.  The distance
is pinned, per instance, to the value this project's code gives for E2's
operator (``r + gamma g_t + gamma P^pi Q``, derivations E2), so another wrong operator
fails the check too.  (derivations E2 quotes 0.76 for an unrecorded 3-state instance;
these recorded instances give 3.434, 1.309 and 2.704.)
"""

from __future__ import annotations

import numpy as np
import pytest

from paper_checks.strategies import q_scale
from tabular.evaluation import (
    Objective,
    bellman_operator,
    evaluate_exact,
    evaluate_state_values,
    proof_bellman_operator,
    proof_fixed_point,
)
from tabular.games import random_game
from tabular.information import random_q
from tabular.policies import random_policy

# A linear solve of size S*K = 12 with kappa <= 19 is exact to ~1e-14 * scale.
SOLVE_TOL = 1e-10
# The violation must be unmistakable, far above any rounding (derivations 3.3 item 5).
MIN_VIOLATION = 1e-3
SEEDS = (0, 1, 2)
# ||Q_wrong - Q^pi||_inf of each seed, measured with this project's code (issue 12).
PINNED_DISTANCE = {0: 3.4341932730332108, 1: 1.309066172948394, 2: 2.7037503162189487}
# Two linear solves of size 12 with kappa <= 19 reproduce to ~1e-13 relative; 1e-9 leaves
# room for other BLAS/LAPACK builds, far below the change of any other wrong operator.
PIN_RTOL = 1e-9


def _instance(seed):
    """A random 3-state, 2x2-action game with |Z| = 2 and random q (derivations E2)."""
    rng = np.random.default_rng(seed)
    game = random_game(rng, 3, (2, 2), 0.9, concentration=0.5)
    policy = random_policy(rng, 3, (2, 2), 2)
    return game, policy, random_q(rng, 3, (2, 2)), Objective(1.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_lemma1_proof_operator_has_a_different_fixed_point(seed):
    game, policy, q, objective = _instance(seed)
    _, q_pi = evaluate_state_values(game, policy, q, objective)  # eq:value_function1/2
    scale = q_scale(q_pi)
    q_main = evaluate_exact(game, policy, q, objective)
    assert np.max(np.abs(bellman_operator(game, policy, q, objective, q_pi) - q_pi)) <= (
        SOLVE_TOL * scale
    )
    assert np.max(np.abs(q_main - q_pi)) <= SOLVE_TOL * scale
    q_wrong = proof_fixed_point(game, policy, q, objective)
    residual = proof_bellman_operator(game, policy, q, objective, q_wrong) - q_wrong
    assert np.max(np.abs(residual)) <= SOLVE_TOL * scale
    distance = np.max(np.abs(q_wrong - q_pi))
    assert distance > MIN_VIOLATION
    assert distance == pytest.approx(PINNED_DISTANCE[seed], rel=PIN_RTOL)
