"""Lemma 2 (Sec. 3.3, Appendix B): variational policy improvement never lowers Q_i.

Claim (with erratum E4's correction: ``q`` is part of the argument):
``Q_i^{(pi^i_new, pi^-i_old), q_new} >= Q_i^{pi_old, q_old}`` elementwise, where
``(pi^i_new, q_new)`` improve eq:policy_improvement.  Checked on random games
with arbitrary full-support ``q_old`` (derivations Sec. 3.5, items 1-5):

1-2. ``Q_old`` is the exact evaluation; the improvement is the solver of derivations
     3.4 (exact ascent on ``F_s``), whose ``Z = 1`` closed form is the joint
     argmax (checked against a SciPy optimiser of ``F_s(pi, q*(pi))``) and the
     limit of the alternating solver;
3.   per state ``F_s(pi_new, q_new) >= V_i^old(s)``;
4.   ``Q_new >= Q_old`` elementwise and ``V_new >= V_old``, also for repeated
     steps that approach the agent's optimum;
5.   the proof's chain ``Q_old <= T_new Q_old <= T_new^2 Q_old <= ... -> Q_new``;
6.   the step does something (items 3-5 accept a step that returns the old
     policy): with a latent (``|Z| >= 2``), per state ``F_s(pi_new, q_new)`` is at
     least ``max_pi F_s(pi, q_1)``, found by a SciPy optimiser (L-BFGS-B on
     softmax logits), where ``q_1`` is the exact conditional of ``pi_old`` (the
     solver's first q-step, computed in ``paper_checks._oracles``) and ``F_s``
     is evaluated from its definition in ``paper_checks._oracles``; where
     ``pi_old`` is not stationary this is a strict improvement over
     ``F_s(pi_old, q_1) >= V_i^old(s)``.

The draws are non-degenerate (``paper_checks.strategies``); gamma = 0, beta = 0,
no regulariser and a single-action agent run as explicit examples of items 3-5.

The negative controls (item 6) are ``test_lemma2_*_erratum.py``.  Code under
test: ``tabular.improvement`` and ``tabular.evaluation``.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from paper_checks._oracles import exact_conditional_table, improvement_objective_from_definition
from paper_checks.strategies import instances, q_scale, with_degenerate_corners
from tabular.evaluation import bellman_iterates, evaluate_state_values, steps_for_accuracy
from tabular.improvement import closed_form_improvement, improve_agent, improvement_objective
from tabular.information import exact_q
from tabular.policies import with_agent

N_EXAMPLES = 40
# Monotonicity (derivations 3.5): exact in exact arithmetic; rounding of solves ~1e-13 * scale.
MONO_TOL = 1e-10
# The chain's limit and Q_new: a solve vs gamma^k <= 1e-13 iterates.
LIMIT_TOL = 1e-9
# The SciPy oracle (BFGS, gtol 1e-9) reaches F to ~1e-12; the closed form may not be beaten.
ORACLE_F_TOL = 1e-9
# Where F_s is T-strongly concave (T >= 0.1), F* - F(pi) >= (T/2) ||pi - pi*||_1^2, so the
# closed form must lie within sqrt(2 (F* - F_oracle) / T) of the oracle's policy.
MIN_STRICT_TEMPERATURE = 0.1
# Alternating [q, pi] rounds at Z = 1 contract log pi by (N - 1) / N <= 2/3 per round:
# 100 rounds leave (2/3)^100 ~ 2e-18 of an initial log-error <= 14 (floor 1e-6).
CONVERGENCE_ROUNDS = 100
CONVERGENCE_TOL = 1e-10
N_RANDOM_COMPETITORS = 5
# Repeated steps of one agent (others fixed), each re-evaluated: the later steps start
# close to the agent's optimum, where a step that is not an exact ascent lowers Q_i.
N_REPEATED_STEPS = 8
# The two solver checks run a BFGS oracle or 100 solver rounds per example: fewer examples.
N_SOLVER_EXAMPLES = 20
# Item 6: L-BFGS-B with finite-difference gradients reaches max F to ~1e-9 relative;
# the solver's later rounds only add to F, so it may not fall below the optimum by more.
PI_ORACLE_TOL = 1e-7
# A state where one exact pi-step gains more than this is "not stationary" (strict gain).
NOT_STATIONARY_GAP = 1e-4
# Item 6 runs one small optimisation per state: fewer, smaller examples.
N_IMPROVEMENT_EXAMPLES = 15


def _step(inst, i):
    """Evaluate ``(pi_old, q_old)`` exactly and improve agent ``i``."""
    g, p, q, o = inst.game, inst.policy, inst.q, inst.objective
    v_old, q_old = evaluate_state_values(g, p, q, o)  # (N, S), (N, S, K)
    p_new, q_new = improve_agent(g, p, q, i, q_old[i], o)
    return v_old, q_old, p_new, q_new


AGENTS = st.integers(0, 2)  # reduced modulo N


@settings(max_examples=N_EXAMPLES)
@given(instances(), AGENTS)
@with_degenerate_corners(0)
def test_lemma2_per_state_objective_does_not_decrease(inst, agent):
    i = agent % inst.game.n_agents
    v_old, q_old, p_new, q_new = _step(inst, i)
    f_new = improvement_objective(inst.game, p_new, q_new, i, q_old[i], inst.objective)
    assert np.all(f_new >= v_old[i] - MONO_TOL * q_scale(q_old))


@settings(max_examples=N_EXAMPLES)
@given(instances(), AGENTS)
@with_degenerate_corners(1)
def test_lemma2_new_q_dominates_old_elementwise(inst, agent):
    i = agent % inst.game.n_agents
    v_old, q_old, p_new, q_new = _step(inst, i)
    v_new, q_values_new = evaluate_state_values(inst.game, p_new, q_new, inst.objective)
    tol = MONO_TOL * q_scale(q_old)
    assert np.all(q_values_new[i] >= q_old[i] - tol)
    assert np.all(v_new[i] >= v_old[i] - tol)


@settings(max_examples=N_EXAMPLES)
@given(instances(), AGENTS)
@with_degenerate_corners(0)
def test_lemma2_proof_chain_is_monotone_and_reaches_q_new(inst, agent):
    i = agent % inst.game.n_agents
    g, o = inst.game, inst.objective
    _, q_old, p_new, q_new = _step(inst, i)
    _, q_values_new = evaluate_state_values(g, p_new, q_new, o)
    n_steps = steps_for_accuracy(g.gamma, 1e-13)
    chain = bellman_iterates(g, p_new, q_new, o, q_old, n_steps)[:, i]  # (k + 1, S, K)
    scale = q_scale(q_old)
    assert np.all(np.diff(chain, axis=0) >= -MONO_TOL * scale)
    assert np.max(np.abs(chain[-1] - q_values_new[i])) <= LIMIT_TOL * scale


@settings(max_examples=N_EXAMPLES)
@given(instances(min_beta=0.05), st.data())
def test_lemma2_repeated_steps_stay_monotone_up_to_convergence(inst, data):
    i = data.draw(st.integers(0, inst.game.n_agents - 1), label="agent")
    g, p, q, o = inst.game, inst.policy, inst.q, inst.objective
    _, q_old = evaluate_state_values(g, p, q, o)
    tol = MONO_TOL * q_scale(q_old)
    for _ in range(N_REPEATED_STEPS):  # near the agent's optimum a wrong step shows up
        p, q = improve_agent(g, p, q, i, q_old[i], o)
        _, q_new = evaluate_state_values(g, p, q, o)
        assert np.all(q_new[i] >= q_old[i] - tol)
        q_old = q_new


def _oracle_objective(inst, i, q_old_i, logits):
    """``F_s(pi, q*(pi))`` summed over states, through the module's general F and exact q."""
    n_s, n_a = inst.game.n_states, inst.game.n_actions[i]
    x = logits.reshape(n_s, 1, n_a)  # (S, Z=1, A_i)
    table = np.exp(x - x.max(axis=-1, keepdims=True))
    policy = with_agent(inst.policy, i, table / table.sum(axis=-1, keepdims=True))
    f = improvement_objective(inst.game, policy, exact_q(policy), i, q_old_i, inst.objective)
    return f, policy


@settings(max_examples=N_SOLVER_EXAMPLES)
@given(instances(max_latents=1), st.data())
def test_lemma2_closed_form_at_one_latent_is_the_joint_argmax(inst, data):
    i = data.draw(st.integers(0, inst.game.n_agents - 1), label="agent")
    g, o = inst.game, inst.objective
    _, q_old = evaluate_state_values(g, inst.policy, inst.q, o)
    best = with_agent(inst.policy, i, closed_form_improvement(g, inst.policy, i, q_old[i], o))
    f_best = improvement_objective(g, best, exact_q(best), i, q_old[i], o)  # (S,)
    res = minimize(
        lambda x: -_oracle_objective(inst, i, q_old[i], x)[0].sum(),
        np.zeros(g.n_states * g.n_actions[i]),
        method="BFGS",
        options={"gtol": 1e-9},
    )
    f_oracle, oracle_policy = _oracle_objective(inst, i, q_old[i], res.x)
    scale = q_scale(q_old)
    assert np.all(f_best >= f_oracle - ORACLE_F_TOL * scale)
    rng = inst.rng
    for _ in range(N_RANDOM_COMPETITORS):
        f_rand, _ = _oracle_objective(inst, i, q_old[i], 3.0 * rng.standard_normal(res.x.shape))
        assert np.all(f_best >= f_rand - ORACLE_F_TOL * scale)
    temperature = o.entropy_weight - (g.n_agents - 1) * o.log_q_weight(g.n_agents)
    if temperature >= MIN_STRICT_TEMPERATURE:  # F_s is T-strongly concave in ||.||_1 (Pinsker)
        l1 = np.abs(best.tables[i] - oracle_policy.tables[i]).sum(axis=(1, 2))  # (S,)
        slack = f_best - f_oracle + ORACLE_F_TOL * scale  # (S,)
        assert np.all(l1**2 <= 2.0 * slack / temperature)


@settings(max_examples=N_SOLVER_EXAMPLES)
@given(
    instances(
        max_latents=1, entropies=("marginal", "conditional"), mi_coefs=("paper",), min_beta=0.05
    ),
    st.data(),
)
def test_lemma2_alternating_solver_converges_to_the_closed_form(inst, data):
    i = data.draw(st.integers(0, inst.game.n_agents - 1), label="agent")
    g, o = inst.game, inst.objective
    _, q_old = evaluate_state_values(g, inst.policy, inst.q, o)
    closed = closed_form_improvement(g, inst.policy, i, q_old[i], o)
    p_alt, _ = improve_agent(
        g, inst.policy, inst.q, i, q_old[i], o, solver="alternating", n_rounds=CONVERGENCE_ROUNDS
    )
    assert np.max(np.abs(p_alt.tables[i] - closed)) <= CONVERGENCE_TOL


def _softmax(x: np.ndarray) -> np.ndarray:
    e = np.exp(x - x.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def _max_over_pi_at_fixed_q(inst, i, q_tables, q_old_i):
    """``max_pi F_s(pi, q)`` per state by L-BFGS-B on the logits of ``pi^i(. | s, z)``; ``(S,)``."""
    p, o = inst.policy, inst.objective
    _, n_z, n_a = p.tables[i].shape
    best = np.empty(p.n_states)
    for s in range(p.n_states):
        tabs = [t[s : s + 1] for t in p.tables]
        qs = {k: v[s : s + 1] for k, v in q_tables.items()}

        def neg_f(x, tabs=tabs, qs=qs, s=s):
            tabs = [*tabs[:i], _softmax(x.reshape(1, n_z, n_a)), *tabs[i + 1 :]]
            f = improvement_objective_from_definition(
                tabs, p.prior, qs, i, q_old_i[s : s + 1], o.beta, o.entropy, o.mi_coef
            )
            return -f[0]

        x0 = np.log(p.tables[i][s]).ravel()  # start at pi_old
        res = minimize(neg_f, x0, method="L-BFGS-B", options={"gtol": 1e-10, "ftol": 1e-15})
        best[s] = -res.fun
    return best


@settings(max_examples=N_IMPROVEMENT_EXAMPLES)
@given(instances(max_states=2, min_latents=2, mi_coefs=("paper", "bound")), AGENTS)
def test_lemma2_step_is_at_least_the_exact_pi_step_at_fixed_q_and_strictly_improves(inst, agent):
    i = agent % inst.game.n_agents
    g, p, o = inst.game, inst.policy, inst.objective
    v_old, q_old, p_new, q_new = _step(inst, i)
    q1 = dict(inst.q.tables)  # the first q-step: exact conditionals of pi_old for i's pairs
    for j in range(g.n_agents):
        if j != i:
            q1[(j, i)] = exact_conditional_table(p.tables, p.prior, j, i)
            q1[(i, j)] = exact_conditional_table(p.tables, p.prior, i, j)

    def f_def(policy, q_tables):
        return improvement_objective_from_definition(
            policy.tables, policy.prior, q_tables, i, q_old[i], o.beta, o.entropy, o.mi_coef
        )  # (S,)

    f_new, f_old_q1 = f_def(p_new, q_new.tables), f_def(p, q1)
    f_best_pi = _max_over_pi_at_fixed_q(inst, i, q1, q_old[i])  # (S,)
    scale = q_scale(q_old)
    assert np.all(f_old_q1 >= v_old[i] - MONO_TOL * scale)  # Gibbs: the q-step cannot lose
    assert np.all(f_new >= f_best_pi - PI_ORACLE_TOL * scale)
    moving = f_best_pi - f_old_q1 > NOT_STATIONARY_GAP * scale  # (S,)
    assert np.all(f_new[moving] - v_old[i][moving] > NOT_STATIONARY_GAP * scale / 2)
