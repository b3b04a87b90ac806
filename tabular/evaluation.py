"""Variational policy evaluation (Sec. 3.3, Lemma 1; Appendix B): the operator T^pi, solved exactly.

Conventions (derivations Sec. 1.2, SAC): ``V_i(s)`` includes the regulariser
``h_i(s)`` of the current step, ``Q_i(s, a) = r^i(s, a) + gamma E[V_i(s')]``
does not.  The per-state regulariser of agent ``i`` is (derivations Sec. 3.2)

    h_i(s) = w_H H_i(s) + c sum_{j != i} E_{p_s}[log q(a^j|a^i,s) + log q(a^i|a^j,s)]

with ``w_H = beta`` (``0`` for ``entropy="none"``), ``H_i`` marginal or
conditional on ``z``, and ``c = beta / N`` (paper), ``beta / (N - 1)``
(``mi_coef="bound"``, the valid lower bound of erratum E1) or ``0``.
Shapes: ``Q (N, S, K)``, ``V (N, S)``, ``h (N, S)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import ceil, log

import numpy as np

from tabular.games import MarkovGame, check_int, check_markov_game, check_real_array
from tabular.information import (
    VariationalQ,
    check_q,
    conditional_entropy,
    expected_log_q,
    marginal_entropy,
)
from tabular.policies import LatentPolicy, check_agent, check_policy, joint_policy, marginal_policy

ENTROPY_MODES = ("marginal", "conditional", "none")
MI_COEFS = ("paper", "bound", "none")

# Largest S*K for the dense (SK x SK) solve: 4096^2 float64 = 134 MB (D-29).
MAX_DENSE_PAIRS = 4096


@dataclass(frozen=True)
class Objective:
    """The regularised objective of eq:obj_mmi_bound_agent (Sec. 3.3) with the switches of
    derivations 3.1.

    Parameters
    ----------
    beta : float >= 0
        Temperature ``beta = alpha N`` (paper).
    entropy : {"marginal", "conditional", "none"}
        ``H(pi_bar^i)`` (the theory), ``H(pi^i | z)`` (the practical L = 1 reading), or no entropy.
    mi_coef : {"paper", "bound", "none"}
        Coefficient ``c`` of the log-q terms: ``beta / N``, ``beta / (N - 1)`` or 0 (D-23).
    """

    beta: float
    entropy: str = "marginal"
    mi_coef: str = "paper"

    def __post_init__(self) -> None:
        b = self.beta
        if isinstance(b, bool) or not isinstance(b, (int, float, np.floating, np.integer)):
            raise ValueError(f"beta: expected a real number, got {type(b).__name__}")
        if not (np.isfinite(b) and b >= 0.0):
            raise ValueError(f"beta: expected a finite temperature >= 0, got {b}")
        if self.entropy not in ENTROPY_MODES:
            raise ValueError(f"entropy: expected one of {ENTROPY_MODES}, got {self.entropy!r}")
        if self.mi_coef not in MI_COEFS:
            raise ValueError(f"mi_coef: expected one of {MI_COEFS}, got {self.mi_coef!r}")
        object.__setattr__(self, "beta", float(b))

    @property
    def entropy_weight(self) -> float:
        """``w_H``: ``beta``, or 0 with ``entropy="none"``."""
        return 0.0 if self.entropy == "none" else self.beta

    def log_q_weight(self, n_agents: int) -> float:
        """``c``: ``beta / N`` (paper, eq:obj_mmi_bound_agent), ``beta / (N - 1)`` (E1) or 0."""
        if n_agents < 2:
            raise ValueError(f"n_agents: expected N >= 2, got {n_agents}")
        return {"paper": self.beta / n_agents, "bound": self.beta / (n_agents - 1), "none": 0.0}[
            self.mi_coef
        ]


def check_evaluation_inputs(game, policy, q, objective) -> None:
    """Check a (game, policy, q, objective) quadruple for mutual consistency."""
    check_markov_game(game)
    check_policy(policy, game)
    check_q(q, policy)
    if not isinstance(objective, Objective):
        raise ValueError(f"objective: expected a tabular.evaluation.Objective, got {objective!r}")


def entropy_term(policy: LatentPolicy, objective: Objective) -> np.ndarray:
    """The entropy inside ``h_i``: ``H_i``, ``H_{i|z}`` or 0 (``objective.entropy``); ``(N, S)``."""
    if objective.entropy == "marginal":
        return marginal_entropy(policy)
    if objective.entropy == "conditional":
        return conditional_entropy(policy)
    return np.zeros((policy.n_agents, policy.n_states))  # (N, S)


def agent_regularizer(
    policy: LatentPolicy, q: VariationalQ, objective: Objective, i: int
) -> np.ndarray:
    """eq:bellman2 (Sec. 3.3), the non-Q part of V_i: ``h_i(s)`` of the module docstring; ``(S,)``.

    ``E_a[-beta log pi_bar^i(a^i|s)] = beta H_i(s)`` and the log-q expectation
    is under ``p_s`` (derivations 1.2).
    """
    i = check_agent(i, policy.n_agents)
    c = objective.log_q_weight(policy.n_agents)
    h = objective.entropy_weight * entropy_term(policy, objective)[i]  # (S,)
    if c == 0.0:
        return h
    for j in range(policy.n_agents):
        if j != i:
            h = h + c * (expected_log_q(policy, q, j, i) + expected_log_q(policy, q, i, j))
    return h


def regularizer(policy: LatentPolicy, q: VariationalQ, objective: Objective) -> np.ndarray:
    """``h_i(s)`` of every agent (eq:bellman2, Sec. 3.3); ``(N, S)``."""
    return np.stack([agent_regularizer(policy, q, objective, i) for i in range(policy.n_agents)])


def global_regularizer(policy: LatentPolicy, q: VariationalQ, objective: Objective) -> np.ndarray:
    """eq:obj_mmi_bound (Sec. 3.3), per state: ``w_H sum_i H_i + c sum_{i,j!=i} E log q``; (S,).

    With ``c = beta / N`` this is the paper's ``alpha N sum H + alpha sum log q``
    (``alpha = beta / N``); with ``c = beta / (N - 1)`` the valid bound of E1 (D-23).
    """
    n = policy.n_agents
    c = objective.log_q_weight(n)
    g = objective.entropy_weight * entropy_term(policy, objective).sum(axis=0)  # (S,)
    if c == 0.0:
        return g
    for i in range(n):
        for j in range(n):
            if j != i:
                g = g + c * expected_log_q(policy, q, j, i)
    return g


def expected_next(game: MarkovGame, v: np.ndarray) -> np.ndarray:
    """``sum_s' T(s'|s,a) v_i(s')`` for every agent, as one matmul; ``(N, S)`` -> ``(N, S, K)``."""
    if v.shape != (game.n_agents, game.n_states):
        raise ValueError(f"v: expected shape (N={game.n_agents}, S={game.n_states}), got {v.shape}")
    return np.moveaxis(game.transitions @ v.T, -1, 0)  # (N, S, K)


def augmented_reward(
    game: MarkovGame, policy: LatentPolicy, q: VariationalQ, objective: Objective
) -> np.ndarray:
    """Appendix B (Lemma 1 proof), corrected (E2): ``r_pi^i = r^i + gamma sum_s' T(s'|s,a) h_i(s')``

    The regulariser comes from ``V_i(s')`` and so sits at time ``t + 1``
    (derivations Sec. 3.2).  Shape ``(N, S, K)``.
    """
    check_evaluation_inputs(game, policy, q, objective)
    h = regularizer(policy, q, objective)  # (N, S)
    return game.rewards + game.gamma * expected_next(game, h)


def safe_log(x: np.ndarray) -> np.ndarray:
    """``log x`` with ``log 0 = -inf`` and no floating-point warning (x >= 0)."""
    return np.log(x, out=np.full(x.shape, -np.inf), where=x > 0.0)


def spread_on_joint(table: np.ndarray, agents: tuple[int, ...], n_actions) -> np.ndarray:
    """Spread a table over some agents' actions onto the joint index (D-20); ``(S, K)``.

    ``table`` has shape ``(S, A_{agents[0]}, A_{agents[1]}, ...)`` (one or two
    distinct agents, in any order); the result at joint ``k`` reads the entry
    of the agents' components of ``k``.
    """
    expected = (table.shape[0], *(n_actions[k] for k in agents))
    if len(set(agents)) != len(agents) or table.shape != expected:
        raise ValueError(
            f"table: expected shape (S, A_k for k in {agents})={expected}, got {table.shape}"
        )
    order = np.argsort(agents)  # axes of the table sorted by agent index
    t = np.transpose(table, (0, *(1 + order)))  # (S, A_sorted...)
    shape = [table.shape[0]] + [1] * len(n_actions)
    for k in sorted(agents):
        shape[1 + k] = n_actions[k]
    full = np.broadcast_to(t.reshape(shape), (table.shape[0], *n_actions))  # (S, n_1..n_N)
    return full.reshape(table.shape[0], -1)  # (S, K)


def proof_augmented_reward(
    game: MarkovGame, policy: LatentPolicy, q: VariationalQ, objective: Objective
) -> np.ndarray:
    """Appendix B (Lemma 1 proof) as written, the regulariser at time ``t`` (erratum E2).

    ``r_wrong^i(s,a) = r^i(s,a) + gamma g_i(s,a)`` with the time-t term at the
    given action, ``g_i = -w_H log pi_bar^i(a^i|s) + c sum_{j!=i} log q^{(i,j)}(a^i,a^j,s)``
    and ``log q^{(i,j)} = log q(a^i|a^j,s) + log q(a^j|a^i,s)``.  Only
    ``entropy`` ``"marginal"`` or ``"none"`` (the proof has no conditional
    form; D-27).  Shape ``(N, S, K)``.
    """
    check_evaluation_inputs(game, policy, q, objective)
    if objective.entropy == "conditional":
        raise ValueError("proof_augmented_reward: the proof's operator has no conditional entropy")
    n, n_act, c = game.n_agents, game.n_actions, objective.log_q_weight(game.n_agents)
    g = np.zeros((n, game.n_states, game.n_joint))  # (N, S, K)
    for i in range(n):
        if objective.entropy_weight != 0.0:
            log_m = safe_log(marginal_policy(policy, i))  # (S, A_i)
            g[i] = -objective.entropy_weight * spread_on_joint(log_m, (i,), n_act)
        for j in range(n):
            if j != i and c != 0.0:
                g[i] += c * spread_on_joint(safe_log(q[(j, i)]), (i, j), n_act)
                g[i] += c * spread_on_joint(safe_log(q[(i, j)]), (j, i), n_act)
    if not np.all(np.isfinite(g)):
        raise ValueError("proof_augmented_reward: log pi_bar or log q is -inf at some joint action")
    return game.rewards + game.gamma * g


# ------------------------------------------------------------------ operators
def check_q_values(game: MarkovGame, Q: np.ndarray, name: str = "Q") -> np.ndarray:
    """Check a Q table of all agents: finite float64 of shape ``(N, S, K)``."""
    check_real_array(Q, name, ndim=3)
    expected = (game.n_agents, game.n_states, game.n_joint)
    if Q.shape != expected:
        raise ValueError(f"{name}: expected shape (N, S, K)={expected}, got {Q.shape}")
    return Q


def state_values_from_q(
    game: MarkovGame, policy: LatentPolicy, q: VariationalQ, objective: Objective, Q: np.ndarray
) -> np.ndarray:
    """eq:bellman2 (Sec. 3.3). ``V_i(s) = sum_a pi(a|s) Q_i(s,a) + h_i(s)``; shape ``(N, S)``."""
    check_evaluation_inputs(game, policy, q, objective)
    check_q_values(game, Q)
    return np.einsum("sk,nsk->ns", joint_policy(policy), Q) + regularizer(policy, q, objective)


def _apply_operator(game: MarkovGame, joint: np.ndarray, h: np.ndarray, Q: np.ndarray):
    """``r + gamma T (sum_a pi Q + h)`` for a precomputed joint ``(S, K)`` and ``h (N, S)``."""
    v = np.einsum("sk,nsk->ns", joint, Q) + h  # (N, S)
    return game.rewards + game.gamma * expected_next(game, v)  # (N, S, K)


def bellman_operator(
    game: MarkovGame, policy: LatentPolicy, q: VariationalQ, objective: Objective, Q: np.ndarray
) -> np.ndarray:
    """eq:bellman (Sec. 3.3). ``(T^pi Q_i)(s,a) = r^i(s,a) + gamma sum_s' T(s'|s,a) V_i(s')``.

    ``V_i`` from eq:bellman2 (:func:`state_values_from_q`); equal to
    ``r_pi + gamma P^pi Q`` (derivations 3.2) without forming ``P^pi``.  ``(N, S, K)``.
    """
    check_evaluation_inputs(game, policy, q, objective)
    check_q_values(game, Q)
    return _apply_operator(game, joint_policy(policy), regularizer(policy, q, objective), Q)


def proof_bellman_operator(
    game: MarkovGame, policy: LatentPolicy, q: VariationalQ, objective: Objective, Q: np.ndarray
) -> np.ndarray:
    """Appendix B (Lemma 1 proof) as written: ``r_wrong + gamma P^pi Q`` (E2); ``(N, S, K)``."""
    check_q_values(game, Q)
    r_wrong = proof_augmented_reward(game, policy, q, objective)  # (N, S, K)
    v = np.einsum("sk,nsk->ns", joint_policy(policy), Q)  # (N, S)
    return r_wrong + game.gamma * expected_next(game, v)


def joint_transition_matrix(game: MarkovGame, policy: LatentPolicy) -> np.ndarray:
    """``P^pi[(s,a),(s',a')] = T(s'|s,a) pi(a'|s')`` (derivations 3.2); ``(S*K, S*K)``,
    rows sum to 1."""
    check_policy(policy, game)
    n_sk = game.n_states * game.n_joint
    if n_sk > MAX_DENSE_PAIRS:
        raise ValueError(
            f"joint_transition_matrix: S*K = {n_sk} exceeds MAX_DENSE_PAIRS = {MAX_DENSE_PAIRS} "
            "(dense matrix too large); use evaluate_state_values"
        )
    p = np.einsum("skt,tl->sktl", game.transitions, joint_policy(policy))  # (S, K, S, K)
    return p.reshape(n_sk, n_sk)


def _solve_joint(game: MarkovGame, policy: LatentPolicy, r: np.ndarray) -> np.ndarray:
    """Solve ``(I - gamma P^pi) Q = r`` for every agent; ``r (N, S, K)`` -> ``(N, S, K)``."""
    p = joint_transition_matrix(game, policy)  # (SK, SK)
    a = np.eye(p.shape[0]) - game.gamma * p  # (SK, SK)
    x = np.linalg.solve(a, r.reshape(game.n_agents, -1).T)  # (SK, N)
    return x.T.reshape(r.shape)  # (N, S, K)


def evaluate_exact(
    game: MarkovGame, policy: LatentPolicy, q: VariationalQ, objective: Objective
) -> np.ndarray:
    """Lemma 1 (Sec. 3.3): the fixed point ``Q^pi`` of eq:bellman by one linear solve; ``(N,S,K)``.

    ``Q^pi = (I - gamma P^pi)^{-1} r_pi`` with ``r_pi`` the corrected augmented
    reward (derivations 3.2); ``numpy.linalg.solve``, no explicit inverse.
    """
    return _solve_joint(game, policy, augmented_reward(game, policy, q, objective))


def proof_fixed_point(
    game: MarkovGame, policy: LatentPolicy, q: VariationalQ, objective: Objective
) -> np.ndarray:
    """The fixed point of the proof's time-t operator (erratum E2); ``(N, S, K)``."""
    return _solve_joint(game, policy, proof_augmented_reward(game, policy, q, objective))


def _solve_states(game: MarkovGame, policy: LatentPolicy, per_state: np.ndarray) -> np.ndarray:
    """Solve ``(I - gamma P_S) V = b`` with ``P_S = sum_a pi T``, ``b (M, S)`` -> ``V (M, S)``."""
    p_s = (joint_policy(policy)[:, None, :] @ game.transitions)[:, 0, :]  # (S, S)
    a = np.eye(game.n_states) - game.gamma * p_s  # (S, S)
    return np.linalg.solve(a, per_state.T).T  # (M, S)


def evaluate_state_values(
    game: MarkovGame, policy: LatentPolicy, q: VariationalQ, objective: Objective
) -> tuple[np.ndarray, np.ndarray]:
    """eq:value_function1 / eq:value_function2 (Sec. 3.3) by the state-value solve.

    ``V_i = (I - gamma P_S)^{-1} (rbar_i + h_i)`` with ``rbar_i(s) = sum_a pi(a|s) r^i(s,a)``,
    then ``Q_i = r^i + gamma T V_i`` (derivations 3.2): an independent route to
    :func:`evaluate_exact` of size ``S`` instead of ``S K``.  Returns
    ``(V (N, S), Q (N, S, K))``.
    """
    check_evaluation_inputs(game, policy, q, objective)
    rbar = np.einsum("sk,nsk->ns", joint_policy(policy), game.rewards)  # (N, S)
    v = _solve_states(game, policy, rbar + regularizer(policy, q, objective))  # (N, S)
    return v, game.rewards + game.gamma * expected_next(game, v)


def evaluate_global_objective(
    game: MarkovGame, policy: LatentPolicy, q: VariationalQ, objective: Objective
) -> np.ndarray:
    """eq:obj_mmi_bound (Sec. 3.3) from each start state: ``J_hat(s)``; ``(S,)``.

    Reward ``mean_i r^i`` (the shared reward when it is shared, D-23) plus
    :func:`global_regularizer` at every step, by the state-value solve.
    """
    check_evaluation_inputs(game, policy, q, objective)
    rbar = np.einsum("sk,sk->s", joint_policy(policy), game.rewards.mean(axis=0))  # (S,)
    per_state = rbar + global_regularizer(policy, q, objective)  # (S,)
    return _solve_states(game, policy, per_state[None, :])[0]  # (S,)


def bellman_iterates(
    game: MarkovGame,
    policy: LatentPolicy,
    q: VariationalQ,
    objective: Objective,
    Q0: np.ndarray,
    n_steps: int,
) -> np.ndarray:
    """Lemma 1 (Sec. 3.3): ``Q^0, Q^1 = T^pi Q^0, ..., Q^n``; shape ``(n + 1, N, S, K)``.

    The same operator as :func:`bellman_operator`, with ``pi(a|s)`` and
    ``h_i`` computed once.
    """
    check_evaluation_inputs(game, policy, q, objective)
    check_q_values(game, Q0, "Q0")
    check_int(n_steps, "n_steps", 0)
    joint, h = joint_policy(policy), regularizer(policy, q, objective)  # (S, K), (N, S)
    out = [Q0]
    for _ in range(n_steps):
        out.append(_apply_operator(game, joint, h, out[-1]))
    return np.stack(out)  # (n + 1, N, S, K)


def evaluate_iterative(
    game: MarkovGame,
    policy: LatentPolicy,
    q: VariationalQ,
    objective: Objective,
    tol: float = 1e-10,
    max_iter: int = 100_000,
    Q0: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """Lemma 1 (Sec. 3.3): iterate eq:bellman until the a-posteriori bound is below ``tol``.

    Stops at the first ``k`` with ``gamma / (1 - gamma) ||Q^k - Q^{k-1}||_inf <= tol``,
    which bounds ``||Q^k - Q^pi||_inf`` (contraction).  Returns ``(Q^k, k)``;
    raises ``ValueError`` if ``max_iter`` steps do not suffice.
    """
    if not (np.isfinite(tol) and tol > 0.0):
        raise ValueError(f"tol: expected a finite value > 0, got {tol}")
    check_evaluation_inputs(game, policy, q, objective)
    shape = (game.n_agents, game.n_states, game.n_joint)
    cur = np.zeros(shape) if Q0 is None else check_q_values(game, Q0, "Q0")  # (N, S, K)
    joint, h = joint_policy(policy), regularizer(policy, q, objective)  # (S, K), (N, S)
    factor = game.gamma / (1.0 - game.gamma)
    for k in range(1, max_iter + 1):
        nxt = _apply_operator(game, joint, h, cur)  # (N, S, K)
        if factor * np.max(np.abs(nxt - cur)) <= tol:
            return nxt, k
        cur = nxt
    raise ValueError(f"evaluate_iterative: no convergence to tol={tol} in max_iter={max_iter}")


def steps_for_accuracy(gamma: float, ratio: float) -> int:
    """The ``k`` with ``gamma^k <= ratio``: ``ceil(log(ratio) / log(gamma))`` (1 if gamma = 0)."""
    if not 0.0 < ratio < 1.0:
        raise ValueError(f"ratio: expected 0 < ratio < 1, got {ratio}")
    return 1 if gamma == 0.0 else max(1, ceil(log(ratio) / log(gamma)))
