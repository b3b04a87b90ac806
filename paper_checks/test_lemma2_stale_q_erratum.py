"""Erratum E4 (Lemma 2, Sec. 3.3 / Appendix B): the statement omits q.

``Q_i`` depends on ``(pi, q)``.  The true statement is
``Q_i^{(pi^i_new, pi^-i_old), q_new} >= Q_i^{pi_old, q_old}``; evaluated with
the stale ``q_old`` (as the statement's notation reads) the new policy can
lower ``Q_i``.  Negative control on fixed seeds (derivations E4): the violation
exists, while the same step evaluated with ``q_new`` satisfies the lemma.
Both magnitudes are pinned to the values this project's code gives on these
20 instances: with ``q_new`` every entry of ``Q_0`` rises on every instance, by
at least 0.5436 (1 + ||Q_old||) (the largest ``max (Q_old - Q_new) / scale`` is
-0.5436; the random ``q_old`` is far from exact, the q-step alone gains much),
and with the stale ``q_old`` exactly one instance (seed 17) loses, by 0.5047.
"""

from __future__ import annotations

import numpy as np
import pytest

from paper_checks.strategies import q_scale
from tabular.evaluation import Objective, evaluate_state_values
from tabular.games import random_game
from tabular.improvement import improve_agent
from tabular.information import random_q
from tabular.policies import random_policy

# Solves of size S = 3: rounding ~1e-14 * scale.
MONO_TOL = 1e-10
# The violation must be unmistakable.
MIN_VIOLATION = 1e-3
SEEDS = tuple(range(20))
# Measured with this project's code (issue 12): the worst scaled margin with q_new,
# and the stale-q violations (seed: max(Q_old - Q_stale)) above MIN_VIOLATION.
PINNED_NEW_MARGIN = -0.543550885540435
PINNED_STALE_VIOLATIONS = {17: 0.5047128127444767}
# Exact solves of size 12 and one closed-form/alternating step: ~1e-13 relative; 1e-9
# leaves room for other BLAS/LAPACK builds, far below a change of the step or the q used.
PIN_RTOL = 1e-9


def _violations(seed):
    """Largest ``Q_old - Q_new`` with ``q_new`` and with the stale ``q_old``, agent 0."""
    rng = np.random.default_rng(seed)
    game = random_game(rng, 3, (2, 2), 0.9, concentration=0.5)
    policy, q = random_policy(rng, 3, (2, 2), 2), random_q(rng, 3, (2, 2))
    objective = Objective(1.0)
    _, q_old = evaluate_state_values(game, policy, q, objective)
    p_new, q_new = improve_agent(game, policy, q, 0, q_old[0], objective)
    _, with_new = evaluate_state_values(game, p_new, q_new, objective)
    _, with_stale = evaluate_state_values(game, p_new, q, objective)
    scale = q_scale(q_old)
    return np.max(q_old[0] - with_new[0]) / scale, np.max(q_old[0] - with_stale[0])


def test_lemma2_fails_when_evaluated_with_the_stale_q():
    results = [_violations(seed) for seed in SEEDS]
    assert all(with_new <= MONO_TOL for with_new, _ in results)
    assert max(stale for _, stale in results) > MIN_VIOLATION
    assert max(new for new, _ in results) == pytest.approx(PINNED_NEW_MARGIN, rel=PIN_RTOL)
    violating = {s: v for s, (_, v) in zip(SEEDS, results, strict=True) if v > MIN_VIOLATION}
    assert violating.keys() == PINNED_STALE_VIOLATIONS.keys()
    for seed, violation in violating.items():
        assert violation == pytest.approx(PINNED_STALE_VIOLATIONS[seed], rel=PIN_RTOL)
