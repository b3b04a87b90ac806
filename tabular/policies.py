"""Latent-conditioned tabular policies (Sec. 3.1, "Inducing Mutual Information Using Latent ...").

Agent ``k`` acts with ``pi^k(a^k | s, z)``, a table ``(S, Z, A_k)``; the latent
``z ~ p(z)`` on ``{0..Z-1}`` (``p(z) > 0``) is drawn i.i.d. at every step and
shared by all agents, so the joint law is Markov in ``s`` (derivations Sec. 1.2):

* marginal ``pi_bar^k(a | s) = sum_z p(z) pi^k(a | s, z)``;
* joint ``pi(a | s) = sum_z p(z) prod_k pi^k(a^k | s, z)``, flattened row-major (D-20);
* pair joint ``p_s(a^i, a^j) = sum_z p(z) pi^i(a^i | s, z) pi^j(a^j | s, z)``.

``Z = 1`` is ``dim(z) = 0`` (no latent): then the agents act independently given ``s``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tabular.games import (
    MarkovGame,
    check_int,
    check_markov_game,
    check_n_actions,
    check_probability_table,
    frozen_copy,
)

EXECUTION_MODES = ("shared", "independent", "fixed")


@dataclass(frozen=True, eq=False)
class LatentPolicy:
    """Per-agent tables ``pi^k[s, z, a]`` and the latent prior ``p(z)``.

    Parameters
    ----------
    tables : sequence of ndarray, agent k's of shape (S, Z, A_k)
        Distributions over the last axis.
    prior : ndarray (Z,)
        ``p(z) > 0``, summing to 1.
    """

    tables: tuple[np.ndarray, ...]
    prior: np.ndarray

    def __post_init__(self) -> None:
        prior = check_probability_table(self.prior, "prior", ndim=1)
        if np.any(prior <= 0.0):
            raise ValueError(f"prior: expected p(z) > 0 for every latent value, got {prior}")
        if isinstance(self.tables, np.ndarray) or len(self.tables) < 2:
            raise ValueError("tables: expected a sequence of N >= 2 per-agent (S, Z, A_k) tables")
        n_s = None
        for k, t in enumerate(self.tables):
            check_probability_table(t, f"tables[{k}]", ndim=3)
            n_s = t.shape[0] if n_s is None else n_s
            if t.shape[:2] != (n_s, prior.shape[0]):
                raise ValueError(
                    f"tables[{k}]: expected shape (S={n_s}, Z={prior.shape[0]}, A_{k}), "
                    f"got {t.shape}"
                )
        object.__setattr__(self, "tables", tuple(frozen_copy(t) for t in self.tables))
        object.__setattr__(self, "prior", frozen_copy(prior))

    @property
    def n_states(self) -> int:
        """``S``."""
        return self.tables[0].shape[0]

    @property
    def n_latents(self) -> int:
        """``Z`` (``Z = 1`` means ``dim(z) = 0``)."""
        return self.prior.shape[0]

    @property
    def n_actions(self) -> tuple[int, ...]:
        """``(A_1, ..., A_N)``."""
        return tuple(t.shape[2] for t in self.tables)

    @property
    def n_agents(self) -> int:
        """``N``."""
        return len(self.tables)


def check_policy(policy, game: MarkovGame) -> LatentPolicy:
    """Check that ``policy`` is a :class:`LatentPolicy` whose S and action counts match ``game``."""
    check_markov_game(game)
    if not isinstance(policy, LatentPolicy):
        raise ValueError(
            f"policy: expected a tabular.policies.LatentPolicy, got {type(policy).__name__}"
        )
    if policy.n_states != game.n_states or policy.n_actions != game.n_actions:
        raise ValueError(
            f"policy: expected S={game.n_states} and n_actions={game.n_actions} (the game's), "
            f"got S={policy.n_states} and n_actions={policy.n_actions}"
        )
    return policy


def check_agent(i, n_agents: int, name: str = "i") -> int:
    """Check an agent index ``0 <= i < N``."""
    if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < n_agents:
        raise ValueError(f"{name}: expected an agent index in [0, {n_agents}), got {i!r}")
    return int(i)


def uniform_policy(n_states: int, n_actions, n_latents: int = 1) -> LatentPolicy:
    """Uniform tables ``pi^k(a | s, z) = 1 / A_k`` with a uniform prior ``p(z) = 1 / Z``."""
    n_actions = check_n_actions(n_actions)
    check_int(n_latents, "n_latents", 1)
    tables = tuple(np.full((n_states, n_latents, n), 1.0 / n) for n in n_actions)  # (S, Z, A_k)
    return LatentPolicy(tables, np.full(n_latents, 1.0 / n_latents))


def random_policy(
    rng: np.random.Generator,
    n_states: int,
    n_actions,
    n_latents: int = 1,
    concentration: float = 1.0,
    floor: float = 1e-6,
) -> LatentPolicy:
    """Random tables: ``Dirichlet(concentration)`` rows mixed with ``floor`` (full support).

    ``pi = (1 - A floor) d + floor`` for a Dirichlet draw ``d`` over ``A`` actions,
    so every entry is ``>= floor``.  The prior is ``Dirichlet(1)`` mixed the
    same way.  Draw order: agent tables in agent order, then the prior (D-30).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    n_actions = check_n_actions(n_actions)
    if not (np.isfinite(concentration) and concentration > 0.0):
        raise ValueError(f"concentration: expected a finite value > 0, got {concentration}")
    if not (0.0 <= floor and floor * max(*n_actions, n_latents) < 1.0):
        raise ValueError(f"floor: expected 0 <= floor < 1 / (largest table width), got {floor}")
    tables = []
    for n in n_actions:
        d = rng.dirichlet(np.full(n, float(concentration)), size=(n_states, n_latents))
        tables.append((1.0 - n * floor) * d + floor)  # (S, Z, A_k)
    prior = (1.0 - n_latents * floor) * rng.dirichlet(np.ones(n_latents)) + floor  # (Z,)
    return LatentPolicy(tuple(tables), prior)


def with_agent(policy: LatentPolicy, i: int, table: np.ndarray) -> LatentPolicy:
    """The policy with agent ``i``'s table replaced by ``table (S, Z, A_i)``; others shared."""
    i = check_agent(i, policy.n_agents)
    tables = list(policy.tables)
    tables[i] = table
    return LatentPolicy(tuple(tables), policy.prior)


def marginal_policy(policy: LatentPolicy, i: int) -> np.ndarray:
    """``pi_bar^i(a | s) = sum_z p(z) pi^i(a | s, z)`` (Sec. 3.1); ``(S, A_i)``."""
    i = check_agent(i, policy.n_agents)
    return np.einsum("z,sza->sa", policy.prior, policy.tables[i])  # (S, A_i)


def conditional_joint(policy: LatentPolicy, skip: int | None = None) -> np.ndarray:
    """``prod_k pi^k(a^k | s, z)`` over the joint index (D-20); ``(S, Z, K)``.

    With ``skip = i`` agent ``i``'s factor is replaced by 1 (the weights of
    ``a^{-i}``), still indexed by the full joint ``k``.
    """
    if skip is not None:
        skip = check_agent(skip, policy.n_agents, "skip")
    out = np.ones((policy.n_states, policy.n_latents, 1))  # (S, Z, 1)
    for k, t in enumerate(policy.tables):
        factor = np.ones_like(t) if k == skip else t  # (S, Z, A_k)
        out = (out[:, :, :, None] * factor[:, :, None, :]).reshape((*out.shape[:2], -1))
    return out  # (S, Z, K)


def joint_policy(policy: LatentPolicy) -> np.ndarray:
    """``pi(a | s) = sum_z p(z) prod_k pi^k(a^k | s, z)`` (Sec. 3.1); ``(S, K)``."""
    return np.einsum("z,szk->sk", policy.prior, conditional_joint(policy))  # (S, K)


def pair_joint(policy: LatentPolicy, i: int, j: int) -> np.ndarray:
    """``p_s(a^i, a^j) = sum_z p(z) pi^i(a^i|s,z) pi^j(a^j|s,z)``; ``(S, A_i, A_j)``, ``i != j``."""
    i = check_agent(i, policy.n_agents, "i")
    j = check_agent(j, policy.n_agents, "j")
    if i == j:
        raise ValueError(f"pair_joint: expected two different agents, got i = j = {i}")
    return np.einsum("z,sza,szb->sab", policy.prior, policy.tables[i], policy.tables[j])


def execution_joint(policy: LatentPolicy, mode: str = "shared", z: int | None = None) -> np.ndarray:
    """The joint action law under an execution mode of the latent (Sec. 4.2,
    derivations 1.4 item 10).

    ``shared``: one ``z`` per step for all agents (the model's joint);
    ``independent``: each agent draws its own ``z`` (product of the marginals,
    the negative control); ``fixed``: ``z`` held at the given value (D-24).  ``(S, K)``.
    """
    if mode not in EXECUTION_MODES:
        raise ValueError(f"mode: expected one of {EXECUTION_MODES}, got {mode!r}")
    if (mode == "fixed") != (z is not None):
        raise ValueError(f"z: give a latent value exactly when mode='fixed' (mode={mode!r}, z={z})")
    if mode == "shared":
        return joint_policy(policy)
    if mode == "fixed":
        z = check_agent(z, policy.n_latents, "z")
        return conditional_joint(policy)[:, z, :]  # (S, K)
    out = np.ones((policy.n_states, 1))  # (S, 1)
    for k in range(policy.n_agents):
        m = marginal_policy(policy, k)  # (S, A_k)
        out = (out[:, :, None] * m[:, None, :]).reshape(policy.n_states, -1)  # (S, K)
    return out


def policy_distance(a: LatentPolicy, b: LatentPolicy) -> float:
    """``max_k max |pi_a^k - pi_b^k|`` over all entries (sup norm); shapes must match."""
    if a.n_actions != b.n_actions or a.n_states != b.n_states or a.n_latents != b.n_latents:
        raise ValueError("policy_distance: the two policies must have identical table shapes")
    return max(float(np.max(np.abs(x - y))) for x, y in zip(a.tables, b.tables, strict=True))
