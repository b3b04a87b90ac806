"""Finite Markov games (Sec. 2 "Background"; derivations Sec. 3.1), validated on construction.

A game has ``S`` states, ``N >= 2`` agents with action counts ``n_actions``,
transitions ``T[s, k, s'] = T(s' | s, a)`` and per-agent rewards
``r[i, s, k] = r^i(s, a)`` (a shared reward is broadcast over agents), with a
discount ``0 <= gamma < 1``.  The joint action ``a = (a^1, ..., a^N)`` is
flattened row-major into ``k`` (agent 1 varies slowest), so a ``(S, K)`` table
reshapes to ``(S, n_1, ..., n_N)`` (decision D-20).

Contents: the shared input checkers of the tabular package, :class:`MarkovGame`,
a seeded random-game generator, and the two named games of derivations Sec. 3.6 /
3.7.  Nothing here depends on policies.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import prod

import numpy as np

# Rows of T and of every policy / q table must sum to 1 within this: float64
# rounding of a normalised row of <= 1e4 entries is ~1e-12 (D-21).
PROB_ATOL = 1e-10

# Section 3.6 counterexample (derivations Sec. 3.6): rewards of the three states.
EXTERNALITY_REWARD_S1 = 1.0
EXTERNALITY_REWARD_S2_GOOD = 1.1
EXTERNALITY_REWARD_S2_BAD = -10.0


# ------------------------------------------------------------------ checkers
def check_real_array(x, name: str, ndim: int | None = None) -> np.ndarray:
    """Check that ``x`` is a finite float64 ndarray of rank ``ndim``; return it.

    The tabular code is exact float64 arithmetic, so other dtypes are refused
    rather than cast (D-21).
    """
    if not isinstance(x, np.ndarray):
        raise ValueError(f"{name}: expected a numpy.ndarray, got {type(x).__name__}")
    if x.dtype != np.float64:
        raise ValueError(f"{name}: expected dtype float64 (no silent casts), got {x.dtype}")
    if ndim is not None and x.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim} dimensions, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        bad = tuple(int(v) for v in np.argwhere(~np.isfinite(x))[0])
        raise ValueError(f"{name}: expected finite values, found {x[bad]} at index {bad}")
    return x


def check_probability_table(x, name: str, ndim: int | None = None) -> np.ndarray:
    """Check a table of distributions over its last axis: >= 0 and rows summing to 1.

    Returns ``x`` unchanged; raises ``ValueError`` naming the first bad row.
    """
    check_real_array(x, name, ndim)
    if x.ndim == 0 or x.shape[-1] == 0:
        raise ValueError(f"{name}: expected a non-empty last (distribution) axis, got {x.shape}")
    if np.any(x < 0.0):
        bad = tuple(int(v) for v in np.argwhere(x < 0.0)[0])
        raise ValueError(f"{name}: probabilities must be >= 0, found {x[bad]} at index {bad}")
    err = np.abs(x.sum(axis=-1) - 1.0)  # (...)
    if np.any(err > PROB_ATOL):
        bad = tuple(int(v) for v in np.argwhere(err > PROB_ATOL)[0])
        raise ValueError(
            f"{name}: each distribution over the last axis must sum to 1 (atol {PROB_ATOL}), "
            f"row {bad} sums to {x[bad].sum()}"
        )
    return x


def check_n_actions(n_actions) -> tuple[int, ...]:
    """Check the per-agent action counts: a sequence of >= 2 positive ints."""
    if isinstance(n_actions, (str, bytes)) or not hasattr(n_actions, "__len__"):
        raise ValueError(f"n_actions: expected a sequence of ints, got {n_actions!r}")
    if len(n_actions) < 2:
        raise ValueError(f"n_actions: expected N >= 2 agents, got {len(n_actions)}")
    for k, n in enumerate(n_actions):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n_actions[{k}]: expected a positive int, got {n!r}")
    return tuple(int(n) for n in n_actions)


def check_int(x, name: str, minimum: int) -> int:
    """Check that ``x`` is an int (not a bool) with ``x >= minimum``; return it as ``int``."""
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x < minimum:
        raise ValueError(f"{name}: expected an int >= {minimum}, got {x!r}")
    return int(x)


def check_gamma(gamma) -> float:
    """Check the discount: a real number in [0, 1) (Lemma 1 needs gamma < 1, erratum E6)."""
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float, np.floating, np.integer)):
        raise ValueError(f"gamma: expected a real number, got {type(gamma).__name__}")
    if not (0.0 <= float(gamma) < 1.0):
        raise ValueError(
            f"gamma: expected 0 <= gamma < 1 (the Bellman operator is a contraction only for "
            f"gamma < 1, erratum E6), got {gamma}"
        )
    return float(gamma)


def frozen_copy(x: np.ndarray) -> np.ndarray:
    """A read-only copy, so a validated object cannot be changed afterwards."""
    y = np.array(x, dtype=np.float64, copy=True)
    y.flags.writeable = False
    return y


# -------------------------------------------------------------------- the game
@dataclass(frozen=True, eq=False)
class MarkovGame:
    """An N-agent Markov game (Sec. 2), every contract checked on construction.

    Parameters
    ----------
    transitions : ndarray (S, K, S)
        ``T[s, k, s'] = T(s' | s, a)`` with ``k`` the row-major joint index (D-20).
    rewards : ndarray (S, K) or (N, S, K)
        Shared reward (broadcast, stored as ``(N, S, K)``) or per-agent ``r^i``.
    n_actions : sequence of int, length N >= 2
        Action count of each agent; ``K = prod(n_actions)``.
    gamma : float in [0, 1)
        Discount.
    """

    transitions: np.ndarray
    rewards: np.ndarray
    n_actions: tuple[int, ...]
    gamma: float

    def __post_init__(self) -> None:
        n_actions = check_n_actions(self.n_actions)
        gamma = check_gamma(self.gamma)
        t = check_probability_table(self.transitions, "transitions", ndim=3)
        n_s, n_k = t.shape[0], prod(n_actions)
        if t.shape != (n_s, n_k, n_s):
            raise ValueError(
                f"transitions: expected shape (S, K={n_k}, S) for n_actions={n_actions}, "
                f"got {t.shape}"
            )
        r = check_real_array(self.rewards, "rewards")
        shapes = ((n_s, n_k), (len(n_actions), n_s, n_k))
        if r.shape not in shapes:
            raise ValueError(
                f"rewards: expected shape (S, K)={shapes[0]} (shared) or (N, S, K)={shapes[1]}, "
                f"got {r.shape}"
            )
        r_full = np.broadcast_to(r, shapes[1])  # (N, S, K)
        object.__setattr__(self, "n_actions", n_actions)
        object.__setattr__(self, "gamma", gamma)
        object.__setattr__(self, "transitions", frozen_copy(t))
        object.__setattr__(self, "rewards", frozen_copy(r_full))

    @property
    def n_states(self) -> int:
        """``S``."""
        return self.transitions.shape[0]

    @property
    def n_agents(self) -> int:
        """``N``."""
        return len(self.n_actions)

    @property
    def n_joint(self) -> int:
        """``K = prod_k n_k``, the number of joint actions."""
        return self.transitions.shape[1]


def check_markov_game(game) -> MarkovGame:
    """Check that ``game`` is a :class:`MarkovGame` (its contracts hold by construction)."""
    if not isinstance(game, MarkovGame):
        raise ValueError(f"game: expected a tabular.games.MarkovGame, got {type(game).__name__}")
    return game


def action_profiles(n_actions) -> np.ndarray:
    """All joint actions in the row-major order of D-20: ``(K, N)`` ints, row ``k`` = ``a``."""
    n_actions = check_n_actions(n_actions)
    return np.indices(n_actions).reshape(len(n_actions), -1).T  # (K, N)


def expected_reward(game: MarkovGame, joint: np.ndarray) -> np.ndarray:
    """Per-step expected reward ``sum_a p(a | s) r^i(s, a)`` of a joint law; ``(N, S)``.

    ``joint`` is any ``(S, K)`` distribution over joint actions (the shared-z
    joint, the independent-z product, or a fixed-z conditional).
    """
    check_markov_game(game)
    check_probability_table(joint, "joint", ndim=2)
    if joint.shape != (game.n_states, game.n_joint):
        raise ValueError(
            f"joint: expected shape (S={game.n_states}, K={game.n_joint}), got {joint.shape}"
        )
    return np.einsum("sk,nsk->ns", joint, game.rewards)  # (N, S)


# ------------------------------------------------------------------ generators
def random_game(
    rng: np.random.Generator,
    n_states: int,
    n_actions,
    gamma: float,
    concentration: float = 1.0,
    reward_scale: float = 1.0,
    shared_reward: bool = True,
) -> MarkovGame:
    """A random game: ``T(.|s, a) ~ Dirichlet(concentration * 1_S)``, ``r ~ N(0, 1) * scale``.

    ``concentration < 1`` gives peaky transitions (mass on few next states).
    Draw order (fixed, so one seed gives one game bitwise): transitions, then
    rewards (D-30).  Shapes: ``T (S, K, S)``, ``r (S, K)`` shared or
    ``(N, S, K)`` per agent.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    n_actions = check_n_actions(n_actions)
    check_int(n_states, "n_states", 1)
    if not (np.isfinite(concentration) and concentration > 0.0):
        raise ValueError(f"concentration: expected a finite value > 0, got {concentration}")
    if not (np.isfinite(reward_scale) and reward_scale >= 0.0):
        raise ValueError(f"reward_scale: expected a finite value >= 0, got {reward_scale}")
    n_k = prod(n_actions)
    alpha = np.full(n_states, float(concentration))  # (S,)
    t = rng.dirichlet(alpha, size=(n_states, n_k))  # (S, K, S)
    shape = (n_states, n_k) if shared_reward else (len(n_actions), n_states, n_k)
    r = reward_scale * rng.standard_normal(shape)  # (S, K) or (N, S, K)
    return MarkovGame(t, r, n_actions, gamma)


def coordination_game(n_agents: int = 2, gamma: float = 0.9) -> MarkovGame:
    """The coordination game of derivations Sec. 3.7: one state, actions {A, B}, r =
    1 iff all agree.

    Two equally good coordinated joint actions (all A, all B); every other
    joint action pays 0.  ``T (1, 2^N, 1)`` is identically 1.
    """
    n_actions = check_n_actions((2,) * n_agents)
    profiles = action_profiles(n_actions)  # (K, N)
    agree = np.all(profiles == profiles[:, :1], axis=1)  # (K,)
    r = agree.astype(np.float64)[None, :]  # (S=1, K)
    t = np.ones((1, profiles.shape[0], 1))  # (S, K, S)
    return MarkovGame(t, r, n_actions, gamma)


def externality_game(gamma: float = 0.9) -> MarkovGame:
    """The 3-state game of derivations Sec. 3.6, where one agent's improvement lowers
    the other's value.

    States ``s0, s1, s2``; 2 agents x 2 actions.  From ``s0`` agent 1's action
    picks the next state (``a^1 = 0 -> s1``, ``a^1 = 1 -> s2``), agent 2's is
    irrelevant; ``s1`` and ``s2`` return to ``s0``.  ``r(s0, .) = 0``,
    ``r(s1, .) = 1``, ``r(s2, a) = 1.1`` if ``a^2 = 0`` else ``-10``.
    """
    n_actions = (2, 2)
    a1, a2 = action_profiles(n_actions).T  # (K,), (K,)
    t = np.zeros((3, 4, 3))  # (S, K, S)
    t[0, :, 1] = a1 == 0
    t[0, :, 2] = a1 == 1
    t[1:, :, 0] = 1.0
    r = np.zeros((3, 4))  # (S, K)
    r[1] = EXTERNALITY_REWARD_S1
    r[2] = np.where(a2 == 0, EXTERNALITY_REWARD_S2_GOOD, EXTERNALITY_REWARD_S2_BAD)
    return MarkovGame(t, r, n_actions, gamma)
