"""Lemma 1 (Sec. 3.3, Appendix B): variational policy evaluation.

Claim: for fixed ``pi`` and ``q``, the modified Bellman operator ``T^pi`` of
eq:bellman / eq:bellman2 is a gamma-contraction, ``Q^{k+1} = T^pi Q^k``
converges to ``Q_i^pi`` of eq:value_function2 from any ``Q^0``.  Checked as
facts on random finite games (derivations Sec. 3.3, items 1-4):

1. contraction of arbitrary pairs with ratio at most gamma;
2. the ratio is attained by a constant shift (rows of ``P^pi`` sum to 1);
3. geometric convergence ``||Q^k - Q^pi|| <= gamma^k ||Q^0 - Q^pi||`` and the
   a-posteriori bound ``||Q^k - Q^pi|| <= gamma / (1 - gamma) ||Q^k - Q^{k-1}||``;
4. the fixed point equals the linear solve of ``(I - gamma P^pi) Q = r_pi``
   and the state-value route of eq:value_function1;
5. the fixed point equals ``Q_i^pi`` computed in ``paper_checks._oracles`` from
   the paper's definition (eq:value_function1/2 with the regulariser of
   eq:bellman2 built from scipy entropies and log-q expectations of the latent
   joint, then a numpy solve), a route that shares no code with
   ``tabular.evaluation.regularizer``.  Items 1-3 hold for any ``h`` (it cancels
   in ``T Q - T Q'``) and the routes of item 4 share ``regularizer()``, so item
   5 is the check that sees the regulariser.

The draws are non-degenerate (``paper_checks.strategies``: gamma >= 0.3,
beta >= 0.05, a regulariser present, two actions or more); gamma = 0, beta = 0,
no regulariser and a single-action agent run as explicit examples.

Code under test: ``tabular.evaluation``.  Item 5 (the proof's operator) is in
``test_lemma1_proof_operator_erratum.py``; the hypotheses (E6) in
``test_lemma1_hypotheses.py``.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings

from paper_checks._oracles import q_pi_from_definition
from paper_checks.strategies import instances, q_scale, with_degenerate_corners
from tabular.evaluation import (
    bellman_iterates,
    bellman_operator,
    evaluate_exact,
    evaluate_state_values,
    steps_for_accuracy,
)

N_EXAMPLES = 40
# Ratio slack of derivations 3.3 item 1: the inequality is exact up to float64 rounding.
RATIO_SLACK = 1e-12
# Rounding of r + gamma E[V]: a few ulps of the operands' magnitude, which
# matters only when gamma ||Q - Q'|| is itself below the ulp of r (tiny gamma).
ULPS = 64 * np.finfo(np.float64).eps
# Constant shift (item 2): sum_a pi(a|s) = 1 up to ~1e-15, times |c| + ||Q||.
SHIFT_TOL = 1e-12
# Geometric bound (item 3), derivations 3.3: relative 1e-9 plus absolute 1e-10 * scale.
GEOMETRIC_REL = 1e-9
GEOMETRIC_ABS = 1e-10
N_GEOMETRIC_STEPS = 60
# Fixed point (item 4): kappa_inf(I - gamma P) <= (1 + gamma) / (1 - gamma) <= 199.
FIXED_POINT_TOL = 1e-10
ITERATION_TOL = 1e-9
ROUTES_TOL = 1e-9
# Item 5: two linear solves of the same system, conditioned as above.
DEFINITION_TOL = 1e-9
# Magnitude of the arbitrary Q tables of item 1 (derivations 3.3: up to 1e3).
Q_MAGNITUDE = 1e3


def _random_q_table(rng, game, magnitude):
    """An arbitrary table ``(N, S, K)`` with entries in [-magnitude, magnitude]."""
    return magnitude * rng.uniform(-1.0, 1.0, (game.n_agents, game.n_states, game.n_joint))


@settings(max_examples=N_EXAMPLES)
@given(instances())
@with_degenerate_corners()
def test_lemma1_operator_is_gamma_contraction(inst):
    rng = inst.rng
    g, p, q, o = inst.game, inst.policy, inst.q, inst.objective
    q1 = _random_q_table(rng, g, Q_MAGNITUDE)  # (N, S, K)
    q2 = _random_q_table(rng, g, Q_MAGNITUDE * rng.uniform())  # (N, S, K)
    t1, t2 = bellman_operator(g, p, q, o, q1), bellman_operator(g, p, q, o, q2)
    lhs = np.max(np.abs(t1 - t2))
    rounding = ULPS * (np.max(np.abs(t1)) + np.max(np.abs(t2)))
    assert lhs <= g.gamma * np.max(np.abs(q1 - q2)) * (1.0 + RATIO_SLACK) + rounding


@settings(max_examples=N_EXAMPLES)
@given(instances())
@with_degenerate_corners()
def test_lemma1_contraction_is_tight_under_constant_shift(inst):
    rng = inst.rng
    g, p, q, o = inst.game, inst.policy, inst.q, inst.objective
    base = _random_q_table(rng, g, Q_MAGNITUDE)  # (N, S, K)
    c = float(rng.uniform(-Q_MAGNITUDE, Q_MAGNITUDE))
    diff = bellman_operator(g, p, q, o, base + c) - bellman_operator(g, p, q, o, base)
    tol = SHIFT_TOL * (1.0 + abs(c) + Q_MAGNITUDE)
    assert np.max(np.abs(diff - g.gamma * c)) <= tol
    assert abs(np.max(np.abs(diff)) - g.gamma * abs(c)) <= tol


@settings(max_examples=N_EXAMPLES)
@given(instances())
@with_degenerate_corners()
def test_lemma1_iterates_converge_geometrically_at_rate_gamma(inst):
    g, p, q, o = inst.game, inst.policy, inst.q, inst.objective
    q_pi = evaluate_exact(g, p, q, o)  # (N, S, K)
    scale = q_scale(q_pi)
    q0 = _random_q_table(inst.rng, g, Q_MAGNITUDE)  # (N, S, K)
    iterates = bellman_iterates(g, p, q, o, q0, N_GEOMETRIC_STEPS)  # (k + 1, N, S, K)
    err = np.max(np.abs(iterates - q_pi), axis=(1, 2, 3))  # (k + 1,)
    bound = g.gamma ** np.arange(N_GEOMETRIC_STEPS + 1) * err[0]  # (k + 1,)
    assert np.all(err <= bound * (1.0 + GEOMETRIC_REL) + GEOMETRIC_ABS * scale)
    if g.gamma < 1.0:
        steps = np.max(np.abs(np.diff(iterates, axis=0)), axis=(1, 2, 3))  # (k,)
        posterior = g.gamma / (1.0 - g.gamma) * steps  # (k,)
        assert np.all(err[1:] <= posterior * (1.0 + GEOMETRIC_REL) + GEOMETRIC_ABS * scale)


@settings(max_examples=N_EXAMPLES)
@given(instances())
@with_degenerate_corners()
def test_lemma1_fixed_point_equals_linear_solve_and_state_value_route(inst):
    g, p, q, o = inst.game, inst.policy, inst.q, inst.objective
    q_solve = evaluate_exact(g, p, q, o)  # (N, S, K)
    scale = q_scale(q_solve)
    residual = bellman_operator(g, p, q, o, q_solve) - q_solve
    assert np.max(np.abs(residual)) <= FIXED_POINT_TOL * scale
    n_steps = steps_for_accuracy(g.gamma, 1e-13)
    q_iter = bellman_iterates(g, p, q, o, np.zeros_like(q_solve), n_steps)[-1]
    assert np.max(np.abs(q_iter - q_solve)) <= ITERATION_TOL * scale
    _, q_route = evaluate_state_values(g, p, q, o)  # eq:value_function1 -> eq:value_function2
    assert np.max(np.abs(q_route - q_solve)) <= ROUTES_TOL * scale


@settings(max_examples=N_EXAMPLES)
@given(instances())
@with_degenerate_corners()
def test_lemma1_fixed_point_equals_q_pi_from_the_definition_of_the_regulariser(inst):
    g, p, q, o = inst.game, inst.policy, inst.q, inst.objective
    q_solve = evaluate_exact(g, p, q, o)  # (N, S, K)
    q_def = q_pi_from_definition(
        g.transitions, g.rewards, g.gamma, p.tables, p.prior, q.tables, o.beta, o.entropy, o.mi_coef
    )  # (N, S, K)
    assert np.max(np.abs(q_def - q_solve)) <= DEFINITION_TOL * q_scale(q_solve)
