"""Variational policy improvement (Sec. 3.3, eq:policy_improvement, Lemma 2; Appendix B).

Agent ``i`` maximises, per state ``s`` and with ``Q_old = Q_i^{pi_k, q_k}`` and
``pi^{-i}`` fixed (derivations Sec. 1.3),

    F_s(pi^i, q) = sum_z p(z) sum_a pi^i(a^i|s,z) pi^{-i}(a^{-i}|s,z) Q_old(s,a) + h_i(s),

over its ``z``-conditional table and the ``q`` tables of the pairs ``(j|i)``
and ``(i|j)``.  ``F_s(pi_old, q_old) = V_i^old(s)``.  Building blocks (derivations 3.4):

* the **q-step**: ``q`` set to the exact conditionals (Gibbs: ``F_s`` cannot drop);
* the **pi-step** for fixed ``q``: ``F_s = sum_z p(z) sum_a pi^i(a|z) G(a,z) + w_H H``,
  closed-form softmax for the conditional entropy, a Blahut-Arimoto sweep
  (monotone) for the marginal entropy, greedy when ``w_H = 0``;
* for ``Z = 1`` the exact joint argmax in closed form: ``softmax(Qbar / (w_H - (N-1) c))``.

``stop_grad_a`` drops term (a) ``log q(a^i|a^j)`` of eq:qxiiij from ``G`` (the
practical actor gradient, D-31); that pi-step is not an ascent step on ``F_s`` (E5).
The solver and its defaults are decision D-25.
"""

from __future__ import annotations

import numpy as np
from scipy.special import xlogy

from tabular.evaluation import (
    Objective,
    agent_regularizer,
    check_evaluation_inputs,
    safe_log,
)
from tabular.games import MarkovGame, check_int, check_probability_table, check_real_array
from tabular.information import VariationalQ, exact_conditional
from tabular.policies import (
    LatentPolicy,
    check_agent,
    check_policy,
    conditional_joint,
    joint_policy,
    with_agent,
)

SOLVERS = ("auto", "alternating", "closed_form")
# Solver of derivations Sec. 3.7: 3 rounds of [q-step, pi-step], 20 Blahut-Arimoto sweeps (D-25).
DEFAULT_ROUNDS = 3
DEFAULT_BA_SWEEPS = 20


# ------------------------------------------------------------- stable helpers
def tempered_softmax(x: np.ndarray, temperature: float, log_prior: np.ndarray | None = None):
    """``softmax(log_prior + x / T)`` over the last axis, stable for any ``T > 0``.

    ``x`` and ``log_prior`` may hold ``-inf`` (probability 0); a row without a
    finite ``log_prior + x`` entry is an error.  The maximum of ``x`` over the
    prior's support is subtracted before dividing, so ``x / T`` never
    overflows upward and the row's best supported entry stays finite even for
    subnormal ``T``; a downward overflow is ``exp(-inf) = 0`` by design.
    """
    if not temperature > 0.0:
        raise ValueError(f"temperature: expected > 0, got {temperature}")
    if np.any(np.isnan(x)) or np.any(x == np.inf):
        raise ValueError("tempered_softmax: x holds NaN or +inf")
    prior = np.zeros_like(x) if log_prior is None else log_prior  # (..., A)
    x_on = np.where(prior > -np.inf, x, -np.inf)  # (..., A) x on the prior's support
    x_max = x_on.max(axis=-1, keepdims=True)  # (..., 1)
    if not np.all(np.isfinite(x_max)):
        raise ValueError("tempered_softmax: a row has no finite entry of log_prior + x / T")
    with np.errstate(over="ignore"):  # (x - max) / T <= 0; overflow to -inf means exp = 0
        y = prior + (x_on - x_max) / temperature  # (..., A)
    y_max = y.max(axis=-1, keepdims=True)  # (..., 1), finite: the support's argmax
    e = np.exp(y - y_max)  # (..., A)
    return e / e.sum(axis=-1, keepdims=True)


def greedy(x: np.ndarray) -> np.ndarray:
    """One-hot at the first maximiser of the last axis (tie rule of D-26); same shape as ``x``."""
    if np.any(np.isnan(x)):
        raise ValueError("greedy: NaN in the payoff")
    out = np.zeros_like(x)
    np.put_along_axis(out, np.argmax(x, axis=-1)[..., None], 1.0, axis=-1)
    return out


# ---------------------------------------------------------------- the payoffs
def _check_improvement_inputs(game, policy, q, objective, i, Q_i) -> int:
    check_evaluation_inputs(game, policy, q, objective)
    i = check_agent(i, game.n_agents)
    check_real_array(Q_i, "Q_i", ndim=2)
    if Q_i.shape != (game.n_states, game.n_joint):
        raise ValueError(
            f"Q_i: expected shape (S={game.n_states}, K={game.n_joint}), got {Q_i.shape}"
        )
    return i


def others_expectation(policy: LatentPolicy, i: int, Q_i: np.ndarray) -> np.ndarray:
    """``Qbar_i(s,z,a^i) = sum_{a^-i} prod_{k!=i} pi^k(a^k|s,z) Q_i(s,a)`` (derivations 3.4).

    Shapes: ``Q_i (S, K)`` -> ``(S, Z, A_i)``.
    """
    i = check_agent(i, policy.n_agents)
    n_s, n_z, n_act = policy.n_states, policy.n_latents, policy.n_actions
    check_real_array(Q_i, "Q_i", ndim=2)
    if Q_i.shape != (n_s, int(np.prod(n_act))):
        raise ValueError(f"Q_i: expected shape (S={n_s}, K={int(np.prod(n_act))}), got {Q_i.shape}")
    w = conditional_joint(policy, skip=i) * Q_i[:, None, :]  # (S, Z, K)
    w = np.moveaxis(w.reshape(n_s, n_z, *n_act), 2 + i, -1)  # (S, Z, ..., A_i)
    return w.reshape(n_s, n_z, -1, n_act[i]).sum(axis=2)  # (S, Z, A_i)


def pi_step_payoff(
    game: MarkovGame,
    policy: LatentPolicy,
    q: VariationalQ,
    i: int,
    Q_i: np.ndarray,
    objective: Objective,
    stop_grad_a: bool = False,
) -> np.ndarray:
    """eq:policy_improvement (Sec. 3.3) for fixed q, per action: ``G(s, z, a^i)``; ``(S, Z, A_i)``.

    ``G = Qbar_i + c sum_{j!=i} sum_{a^j} pi^j(a^j|s,z) [log q(a^j|a^i,s) + log q(a^i|a^j,s)]``,
    the second (term (a) of eq:qxiiij) dropped under ``stop_grad_a`` (derivations 3.4, D-31).
    """
    i = _check_improvement_inputs(game, policy, q, objective, i, Q_i)
    g = others_expectation(policy, i, Q_i)  # (S, Z, A_i)
    c = objective.log_q_weight(game.n_agents)
    for j in range(game.n_agents):
        if j == i or c == 0.0:
            continue
        pj = policy.tables[j]  # (S, Z, A_j)
        g = g + c * xlogy(pj[:, :, None, :], q[(j, i)][:, None, :, :]).sum(axis=-1)  # term (b)
        if not stop_grad_a:
            g = g + c * xlogy(pj[:, :, :, None], q[(i, j)][:, None, :, :]).sum(axis=2)  # term (a)
    return g


def improvement_objective(
    game: MarkovGame,
    policy: LatentPolicy,
    q: VariationalQ,
    i: int,
    Q_i: np.ndarray,
    objective: Objective,
) -> np.ndarray:
    """eq:policy_improvement (Sec. 3.3): ``F_s = sum_a pi(a|s) Q_old(s,a) + h_i(s)``; ``(S,)``.

    ``policy`` holds the candidate ``pi^i`` and the fixed ``pi^{-i}``; at
    ``(pi_old, q_old)`` this is ``V_i^old(s)`` (eq:bellman2).
    """
    i = _check_improvement_inputs(game, policy, q, objective, i, Q_i)
    expected_q = np.einsum("sk,sk->s", joint_policy(policy), Q_i)  # (S,)
    return expected_q + agent_regularizer(policy, q, objective, i)


# ---------------------------------------------------------------- the steps
def q_step(policy: LatentPolicy, q: VariationalQ, i: int) -> VariationalQ:
    """The exact q-step (derivations 3.4): ``q(a^j|a^i) <- p(a^j|a^i)`` and
    ``q(a^i|a^j) <- p(a^i|a^j)``.

    Other pairs are unchanged; by Gibbs' inequality ``F_s`` cannot decrease.
    """
    i = check_agent(i, policy.n_agents)
    updates = {}
    for j in range(policy.n_agents):
        if j != i:
            updates[(j, i)] = exact_conditional(policy, j, i)  # (S, A_i, A_j)
            updates[(i, j)] = exact_conditional(policy, i, j)  # (S, A_j, A_i)
    return q.replace(updates)


def _check_pi_inputs(table: np.ndarray, G: np.ndarray, prior: np.ndarray) -> None:
    check_probability_table(table, "table", ndim=3)
    check_probability_table(prior, "prior", ndim=1)
    if not isinstance(G, np.ndarray) or G.shape != table.shape or prior.shape[0] != table.shape[1]:
        raise ValueError(
            f"pi-step: expected G and table of one shape (S, Z, A) with Z = len(prior), got "
            f"G {getattr(G, 'shape', None)}, table {table.shape}, prior {prior.shape}"
        )


def blahut_arimoto_sweep(
    table: np.ndarray, G: np.ndarray, prior: np.ndarray, temperature: float
) -> np.ndarray:
    """One monotone sweep for the marginal entropy (derivations 3.4); ``(S, Z, A)``
    -> ``(S, Z, A)``.

    ``rho(z|a) = p(z) pi(a|z) / pi_bar(a)`` (``p(z)`` where ``pi_bar(a) = 0``, D-33),
    then ``pi(a|z) ∝ rho(z|a) exp(G(a,z) / T)``.  Each half-step maximises
    ``sum_z p(z) sum_a pi(a|z)[G + T(-log pi + log rho - log p(z))]``, a lower
    bound of ``F_s`` that is tight at the posterior ``rho``.
    """
    _check_pi_inputs(table, G, prior)
    joint = prior[None, :, None] * table  # (S, Z, A)
    m = joint.sum(axis=1, keepdims=True)  # (S, 1, A)
    rho = np.broadcast_to(prior[None, :, None], joint.shape).copy()  # (S, Z, A)
    np.divide(joint, m, out=rho, where=np.broadcast_to(m > 0.0, joint.shape))
    return tempered_softmax(G, temperature, log_prior=safe_log(rho))


def pi_step(
    table: np.ndarray, G: np.ndarray, prior: np.ndarray, objective: Objective, n_ba_sweeps: int
) -> np.ndarray:
    """The pi-step for fixed q (derivations 3.4): maximise ``sum p(z) pi G + w_H H`` over ``pi^i``.

    ``w_H = 0``: greedy per ``(s, z)``; conditional entropy or ``Z = 1``:
    ``softmax(G / w_H)`` per ``z`` (exact); marginal entropy: ``n_ba_sweeps``
    Blahut-Arimoto sweeps from ``table`` (monotone).  Shapes ``(S, Z, A_i)``.
    """
    _check_pi_inputs(table, G, prior)
    w = objective.entropy_weight
    if w == 0.0:
        return greedy(G)
    if objective.entropy == "conditional" or prior.shape[0] == 1:
        return tempered_softmax(G, w)
    for _ in range(n_ba_sweeps):
        table = blahut_arimoto_sweep(table, G, prior, w)
    return table


def closed_form_improvement(
    game: MarkovGame,
    policy: LatentPolicy,
    i: int,
    Q_i: np.ndarray,
    objective: Objective,
    stop_grad_a: bool = False,
) -> np.ndarray:
    """eq:policy_improvement (Sec. 3.3) at ``Z = 1``, jointly over ``(pi^i, q)``: ``(S, 1, A_i)``.

    At the optimal ``q`` (the product marginals) ``F_s = E[Q] + (w_H - (N-1) c) H_i + const``,
    so ``pi^i = softmax(Qbar_i / T)`` with ``T = w_H - (N-1) c`` (``beta / N``
    for the paper's coefficient, erratum E1), greedy if ``T <= 0``.  Under
    ``stop_grad_a`` term (b) is constant at the exact q and ``T = w_H`` (derivations 3.4).
    """
    check_policy(policy, game)
    if not isinstance(objective, Objective):
        raise ValueError(f"objective: expected a tabular.evaluation.Objective, got {objective!r}")
    if policy.n_latents != 1:
        raise ValueError(f"closed_form_improvement: needs Z = 1, got Z = {policy.n_latents}")
    c = objective.log_q_weight(game.n_agents)
    temperature = objective.entropy_weight - (0.0 if stop_grad_a else (game.n_agents - 1) * c)
    q_bar = others_expectation(policy, i, Q_i)  # (S, 1, A_i)
    return tempered_softmax(q_bar, temperature) if temperature > 0.0 else greedy(q_bar)


def improve_agent(
    game: MarkovGame,
    policy: LatentPolicy,
    q: VariationalQ,
    i: int,
    Q_i: np.ndarray,
    objective: Objective,
    *,
    stop_grad_a: bool = False,
    n_rounds: int = DEFAULT_ROUNDS,
    n_ba_sweeps: int = DEFAULT_BA_SWEEPS,
    solver: str = "auto",
) -> tuple[LatentPolicy, VariationalQ]:
    """eq:policy_improvement (Sec. 3.3) for agent ``i``, others fixed: returns ``(pi_new, q_new)``.

    ``alternating`` (derivations 3.4): from ``(pi_old, q_old)``, ``n_rounds`` of
    [q-step, pi-step], then a q-step; every half-step is non-decreasing in
    ``F_s`` (unless ``stop_grad_a``).  ``closed_form``: the exact joint argmax
    at ``Z = 1``, then a q-step.  ``auto``: ``closed_form`` iff ``Z = 1`` and
    not ``stop_grad_a`` (D-25).  For ``Z > 1`` the joint problem is not
    concave and the result is an exact ascent step, not a global argmax; that
    is all the proof of Lemma 2 uses (derivations 3.4).
    """
    i = _check_improvement_inputs(game, policy, q, objective, i, Q_i)
    if solver not in SOLVERS:
        raise ValueError(f"solver: expected one of {SOLVERS}, got {solver!r}")
    check_int(n_rounds, "n_rounds", 1)
    check_int(n_ba_sweeps, "n_ba_sweeps", 1)
    if solver == "auto":
        solver = "closed_form" if policy.n_latents == 1 and not stop_grad_a else "alternating"
    if solver == "closed_form":
        table = closed_form_improvement(game, policy, i, Q_i, objective, stop_grad_a)
        policy = with_agent(policy, i, table)
        return policy, q_step(policy, q, i)
    for _ in range(n_rounds):
        q = q_step(policy, q, i)
        g = pi_step_payoff(game, policy, q, i, Q_i, objective, stop_grad_a)  # (S, Z, A_i)
        table = pi_step(policy.tables[i], g, policy.prior, objective, n_ba_sweeps)
        policy = with_agent(policy, i, table)
    return policy, q_step(policy, q, i)
