"""Exact entropies, mutual information and the variational bounds of Sec. 3.2 on finite tables.

Conventions (derivations Sec. 3.1): ``0 log 0 = 0`` (``scipy.special.xlogy``); an
expectation of ``log q`` is summed over ``p > 0`` only, and ``q = 0`` where
``p > 0`` is an error (the bound would be ``-inf``, erratum E6; D-32).  All
quantities are in nats and conditional on the state ``s``:

* ``H_i(s) = H(pi_bar^i(.|s))`` and ``H_{i|z}(s) = sum_z p(z) H(pi^i(.|s,z))``;
* ``I_iz(s) = I(a^i; z | s)`` and ``I_ij(s) = I(a^i; a^j | s)`` under ``p_s``;
* ``q(a^j | a^i, s)``: one table per ordered pair ``(j|i)``, stored as
  ``q[(j, i)][s, a^i, a^j]`` (conditioning action first, D-22).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import rel_entr, xlogy

from tabular.games import check_n_actions, check_probability_table, frozen_copy
from tabular.policies import LatentPolicy, check_agent, marginal_policy, pair_joint


# ------------------------------------------------------------------ entropies
def entropy(p: np.ndarray) -> np.ndarray:
    """Shannon entropy ``H(p) = -sum_a p(a) log p(a)`` over the last axis, ``0 log 0 = 0``.

    Shapes: ``p (..., A)`` -> ``(...)``.
    """
    check_probability_table(p, "p")
    return -xlogy(p, p).sum(axis=-1)


def marginal_entropy(policy: LatentPolicy) -> np.ndarray:
    """``H_i(s) = H(pi_bar^i(.|s))``, the entropy of eq:obj_mmi_bound (Sec. 3.3); ``(N, S)``."""
    return np.stack([entropy(marginal_policy(policy, i)) for i in range(policy.n_agents)])


def conditional_entropy(policy: LatentPolicy) -> np.ndarray:
    """``H_{i|z}(s) = sum_z p(z) H(pi^i(.|s,z))`` (the L = 1 estimate,
    derivations 1.5 item 1); ``(N, S)``."""
    return np.stack([entropy(t) @ policy.prior for t in policy.tables])  # (N, S)


def latent_mutual_information(policy: LatentPolicy) -> np.ndarray:
    """``I(a^i; z | s) = sum_z p(z) KL(pi^i(.|s,z) || pi_bar^i(.|s))`` (Sec. 3.1); ``(N, S)``.

    Computed in this KL form (not as ``H_i - H_{i|z}``), so the identity
    ``I_iz = H_i - H_{i|z}`` is a test, not a definition.
    """
    out = []
    for i, t in enumerate(policy.tables):
        m = marginal_policy(policy, i)  # (S, A_i)
        out.append(rel_entr(t, m[:, None, :]).sum(axis=-1) @ policy.prior)  # (S,)
    return np.stack(out)  # (N, S)


def pairwise_mutual_information(policy: LatentPolicy, i: int, j: int) -> np.ndarray:
    """eq:MIform (Sec. 3). ``I_ij(s) = sum p_s(a^i,a^j) log[p_s / (pi_bar^i pi_bar^j)]``; ``(S,)``.

    Zero for every state when ``Z = 1`` (conditional independence given s, Sec. 3).
    """
    p = pair_joint(policy, i, j)  # (S, A_i, A_j)
    prod = marginal_policy(policy, i)[:, :, None] * marginal_policy(policy, j)[:, None, :]
    return rel_entr(p, prod).sum(axis=(1, 2))  # (S,)


def sum_pairwise_mutual_information(policy: LatentPolicy) -> np.ndarray:
    """eq:obj_mmi (Sec. 3): ``sum_{i != j} I_ij(s)`` over ordered pairs (reading (A)); ``(S,)``."""
    n = policy.n_agents
    return sum(
        pairwise_mutual_information(policy, i, j) for i in range(n) for j in range(n) if i != j
    )


# ----------------------------------------------------------- variational tables
@dataclass(frozen=True, eq=False)
class VariationalQ:
    """The variational conditionals ``q(a^j | a^i, s)`` of every ordered pair ``(j|i)``, ``j != i``.

    Parameters
    ----------
    tables : dict mapping (j, i) -> ndarray (S, A_i, A_j)
        ``tables[(j, i)][s, a^i, a^j] = q(a^j | a^i, s)``; rows (last axis) sum to 1.
    """

    tables: dict

    def __post_init__(self) -> None:
        if not isinstance(self.tables, dict) or not self.tables:
            raise ValueError("tables: expected a non-empty dict {(j, i): (S, A_i, A_j) array}")
        for key in self.tables:
            if not (
                isinstance(key, tuple)
                and len(key) == 2
                and all(isinstance(v, (int, np.integer)) and v >= 0 for v in key)
            ):
                raise ValueError(f"tables: expected keys (j, i) of agent indices, got {key!r}")
        n = 1 + max(max(key) for key in self.tables)
        expected = {(j, i) for j in range(n) for i in range(n) if i != j}
        if set(self.tables) != expected:
            raise ValueError(
                f"tables: expected exactly the ordered pairs (j, i), j != i, of N={n} agents, "
                f"got keys {sorted(self.tables)}"
            )
        for (j, i), t in sorted(self.tables.items()):
            check_probability_table(t, f"q[({j}, {i})]", ndim=3)
        n_states = self.tables[(1, 0)].shape[0]
        n_actions: list[int | None] = [None] * n
        for (j, i), t in sorted(self.tables.items()):
            for k, a in ((i, t.shape[1]), (j, t.shape[2])):
                n_actions[k] = a if n_actions[k] is None else n_actions[k]
                if n_actions[k] != a or t.shape[0] != n_states:
                    raise ValueError(
                        f"q[({j}, {i})]: shape {t.shape} is inconsistent with the other tables "
                        f"(S={n_states}, A_{k}={n_actions[k]})"
                    )
        object.__setattr__(self, "tables", {k: frozen_copy(v) for k, v in self.tables.items()})

    def __getitem__(self, pair: tuple[int, int]) -> np.ndarray:
        """``q[(j, i)]``: the table ``q(a^j | a^i, s)`` of shape ``(S, A_i, A_j)``."""
        return self.tables[pair]

    @property
    def n_agents(self) -> int:
        """``N``."""
        return 1 + max(max(key) for key in self.tables)

    @property
    def n_states(self) -> int:
        """``S``."""
        return next(iter(self.tables.values())).shape[0]

    @property
    def n_actions(self) -> tuple[int, ...]:
        """``(A_1, ..., A_N)`` read off the tables."""
        return tuple(self.tables[(1 if i == 0 else 0, i)].shape[1] for i in range(self.n_agents))

    def replace(self, updates: dict) -> VariationalQ:
        """A new :class:`VariationalQ` with the given pairs' tables replaced."""
        unknown = set(updates) - set(self.tables)
        if unknown:
            raise ValueError(f"updates: unknown pairs {sorted(unknown)}")
        return VariationalQ({**self.tables, **updates})


def check_q(q, policy: LatentPolicy) -> VariationalQ:
    """Check that ``q`` is a :class:`VariationalQ` matching the policy's S, N and action counts."""
    if not isinstance(q, VariationalQ):
        raise ValueError(f"q: expected a tabular.information.VariationalQ, got {type(q).__name__}")
    if q.n_states != policy.n_states or q.n_actions != policy.n_actions:
        raise ValueError(
            f"q: expected S={policy.n_states}, n_actions={policy.n_actions} (the policy's), "
            f"got S={q.n_states}, n_actions={q.n_actions}"
        )
    return q


def exact_conditional(policy: LatentPolicy, j: int, i: int) -> np.ndarray:
    """``p(a^j|a^i,s) = p_s(a^i,a^j) / pi_bar^i(a^i|s)`` (the q-step, derivations 3.4);
    ``(S, A_i, A_j)``.

    The denominator is each row's own sum ``sum_{a^j} p_s(a^i, a^j)``, which
    equals ``pi_bar^i(a^i | s)`` in exact arithmetic and keeps every row a
    distribution to rounding even where ``pi_bar^i`` is subnormal (D-22).
    Where it is 0 the conditional is undefined and set to the marginal
    ``pi_bar^j(. | s)`` (D-22): then ``Z = 1`` always gives the product.
    """
    p = pair_joint(policy, i, j)  # (S, A_i, A_j)
    m_i = p.sum(axis=-1, keepdims=True)  # (S, A_i, 1) = pi_bar^i(a^i | s)
    m_j = np.broadcast_to(marginal_policy(policy, j)[:, None, :], p.shape)  # (S, A_i, A_j)
    out = np.array(m_j)  # (S, A_i, A_j)
    np.divide(p, m_i, out=out, where=np.broadcast_to(m_i > 0.0, p.shape))
    return out


def exact_q(policy: LatentPolicy) -> VariationalQ:
    """The optimal ``q`` of every ordered pair: the exact conditionals (tight eq:MILB1)."""
    n = policy.n_agents
    return VariationalQ(
        {(j, i): exact_conditional(policy, j, i) for j in range(n) for i in range(n) if i != j}
    )


def uniform_q(n_states: int, n_actions) -> VariationalQ:
    """``q(a^j | a^i, s) = 1 / A_j`` for every ordered pair."""
    n_actions = check_n_actions(n_actions)
    n = len(n_actions)
    return VariationalQ(
        {
            (j, i): np.full((n_states, n_actions[i], n_actions[j]), 1.0 / n_actions[j])
            for j in range(n)
            for i in range(n)
            if i != j
        }
    )


def random_q(
    rng: np.random.Generator,
    n_states: int,
    n_actions,
    concentration: float = 1.0,
    floor: float = 1e-6,
) -> VariationalQ:
    """Random full-support ``q``: Dirichlet rows mixed with ``floor`` (as ``random_policy``).

    Pairs are drawn in the order ``(j, i)`` sorted lexicographically (D-30).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    n_actions = check_n_actions(n_actions)
    if not (0.0 <= floor and floor * max(n_actions) < 1.0):
        raise ValueError(f"floor: expected 0 <= floor < 1 / max(n_actions), got {floor}")
    if not (np.isfinite(concentration) and concentration > 0.0):
        raise ValueError(f"concentration: expected a finite value > 0, got {concentration}")
    tables = {}
    for j, i in sorted((j, i) for j in range(len(n_actions)) for i in range(len(n_actions))):
        if i != j:
            d = rng.dirichlet(np.full(n_actions[j], float(concentration)), (n_states, n_actions[i]))
            tables[(j, i)] = (1.0 - n_actions[j] * floor) * d + floor  # (S, A_i, A_j)
    return VariationalQ(tables)


# ------------------------------------------------------------- the MI bounds
def expected_log_q(policy: LatentPolicy, q: VariationalQ, j: int, i: int) -> np.ndarray:
    """``E_{p_s}[log q(a^j | a^i, s)]`` (the log-q term of eq:MILB1, Sec. 3.2); ``(S,)``.

    Raises ``ValueError`` if ``q = 0`` where ``p_s > 0`` (the term is ``-inf``; E6, D-32).
    """
    check_q(q, policy)
    j, i = check_agent(j, policy.n_agents, "j"), check_agent(i, policy.n_agents, "i")
    out = xlogy(pair_joint(policy, i, j), q[(j, i)]).sum(axis=(1, 2))  # (S,)
    if not np.all(np.isfinite(out)):
        s = int(np.argmax(~np.isfinite(out)))
        raise ValueError(
            f"q[({j}, {i})]: q(a^{j} | a^{i}, s={s}) = 0 where p_s(a^{i}, a^{j}) > 0; "
            "E[log q] = -inf (the augmented reward is unbounded, erratum E6)"
        )
    return out


def mi_lower_bound(policy: LatentPolicy, q: VariationalQ, j: int, i: int) -> np.ndarray:
    """eq:MILB1 (Sec. 3.2). ``I_ij(s) >= H_j(s) + E_{p_s}[log q(a^j | a^i, s)]``; ``(S,)``."""
    return entropy(marginal_policy(policy, j)) + expected_log_q(policy, q, j, i)


def mi_bound_gap(policy: LatentPolicy, q: VariationalQ, j: int, i: int) -> np.ndarray:
    """The gap of eq:MILB1 (Sec. 3.2): ``E_{a^i}[KL(p(.|a^i,s) || q(.|a^i,s))]``; ``(S,)``.

    Computed from the exact conditional and ``q`` directly, so that
    ``I_ij - bound = gap`` is an identity to test.
    """
    check_q(q, policy)
    m_i = marginal_policy(policy, i)  # (S, A_i)
    kl = rel_entr(exact_conditional(policy, j, i), q[(j, i)]).sum(axis=-1)  # (S, A_i)
    kl = np.where(m_i > 0.0, kl, 0.0)  # (S, A_i) rows of probability 0 carry no weight
    return np.sum(m_i * kl, axis=-1)  # (S,)


def symmetric_mi_lower_bound(policy: LatentPolicy, q: VariationalQ, i: int, j: int) -> np.ndarray:
    """eq:lb_mi2 (Sec. 3.2). ``I_ij >= [H_i + H_j + E log q(a^i|a^j) + E log q(a^j|a^i)] / 2``."""
    return 0.5 * (mi_lower_bound(policy, q, j, i) + mi_lower_bound(policy, q, i, j))


def symmetric_mi_bound_gap(policy: LatentPolicy, q: VariationalQ, i: int, j: int) -> np.ndarray:
    """The gap of eq:lb_mi2 (Sec. 3.2): ``(E_{a^i} KL_{j|i} + E_{a^j} KL_{i|j}) / 2``; ``(S,)``."""
    return 0.5 * (mi_bound_gap(policy, q, j, i) + mi_bound_gap(policy, q, i, j))
