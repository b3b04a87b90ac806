"""Measured coordination: the games' optima as data, outcomes, mutual information, proportions.

NumPy and SciPy only; nothing of RL is imported (a low floor: the evaluation code,
the report and the environments all read it).

- :class:`CoordinationSpec`: what a coordination game (``vm3ac_ref.envs.coordination``)
  declares about itself in machine-readable form: its named optima as joint actions
  ``(K, N, A)``, a tolerance per optimum, the per-step reward at each, and the
  per-agent discretisation of actions used for mutual information.  Its
  :meth:`~CoordinationSpec.outcome` maps final joint actions to the optimum they are
  at (or -1), :meth:`~CoordinationSpec.discretise` maps actions to symbols.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

#: Outcome code of a joint action at no optimum.
ELSEWHERE = -1


def _frozen(x, dtype=np.float64) -> np.ndarray:
    """A read-only float64 copy of ``x`` (a spec's arrays never change)."""
    out = np.array(x, dtype=dtype)
    out.setflags(write=False)
    return out


def _check_joint_actions(actions: np.ndarray, n_agents: int, act_dim: int) -> np.ndarray:
    """``actions`` as a float64 array of shape (M, N, A); a clear ValueError otherwise."""
    if not isinstance(actions, np.ndarray) or actions.dtype.kind not in "fiu":
        raise ValueError(
            f"actions: expected a numeric numpy array of shape (M, N={n_agents}, A={act_dim}), "
            f"got {type(actions).__name__}"
            + (f" of dtype {actions.dtype}" if isinstance(actions, np.ndarray) else "")
        )
    if actions.ndim != 3 or actions.shape[1:] != (n_agents, act_dim):
        raise ValueError(
            f"actions: expected shape (M, N={n_agents}, A={act_dim}), got {actions.shape}"
        )
    if not np.all(np.isfinite(actions)):
        raise ValueError("actions: expected finite values, found NaN or inf")
    return actions.astype(np.float64, copy=False)


@dataclass(frozen=True, eq=False)
class CoordinationSpec:
    """A coordination game's optima, tolerances and discretisation (D-266, D-267).

    Attributes
    ----------
    game : str
        ``"coordination"``, ``"overgen"`` or ``"meeting"``.
    n_agents, act_dim, horizon : int
        N, A and T (steps per episode; a return is T times a per-step reward at a
        constant joint action, D-92).
    optima : ndarray, shape (K, N, A)
        The named optima as joint actions, the best first (index 0).
    optimum_names : tuple of str, length K
    optimum_rewards : ndarray, shape (K,)
        The per-step reward at each optimum, in closed form.
    tolerance : ndarray, shape (K,)
        A joint action is at optimum k when every agent's action is within
        ``tolerance[k]`` of the optimum's on every action dimension (sup norm).
        The boxes are disjoint (checked), so a joint action is at one optimum at most.
    symbols : ndarray, shape (S, A)
        The discretisation for mutual information: an agent's action maps to the
        index of the nearest symbol (Euclidean; a tie to the lower index).
    symbol_names : tuple of str, length S
    payoff : callable
        ``payoff(actions (M, N, A)) -> (M,)``: the game's per-step reward (not compared).
    """

    game: str
    n_agents: int
    act_dim: int
    horizon: int
    optima: np.ndarray
    optimum_names: tuple[str, ...]
    optimum_rewards: np.ndarray
    tolerance: np.ndarray
    symbols: np.ndarray
    symbol_names: tuple[str, ...]
    payoff: Callable[[np.ndarray], np.ndarray] = field(repr=False)

    def __post_init__(self) -> None:
        for name in ("optima", "optimum_rewards", "tolerance", "symbols"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        n, a, k = self.n_agents, self.act_dim, len(self.optimum_names)
        expected = {
            "optima": (k, n, a),
            "optimum_rewards": (k,),
            "tolerance": (k,),
            "symbols": (len(self.symbol_names), a),
        }
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(
                    f"CoordinationSpec.{name}: expected shape {shape}, "
                    f"got {getattr(self, name).shape}"
                )
        if not np.all(self.tolerance > 0):
            raise ValueError(f"CoordinationSpec.tolerance: expected > 0, got {self.tolerance}")
        gap = np.abs(self.optima[:, None] - self.optima[None]).max(axis=(2, 3))  # (K, K)
        reach = self.tolerance[:, None] + self.tolerance[None]  # (K, K)
        if np.any((gap <= reach) & ~np.eye(k, dtype=bool)):
            raise ValueError("CoordinationSpec: the tolerance boxes of two optima overlap")

    @property
    def n_optima(self) -> int:
        """K."""
        return int(self.optima.shape[0])

    @property
    def optimum_returns(self) -> np.ndarray:
        """``(K,)`` the return of playing each optimum at every step: ``T * optimum_rewards``."""
        return self.horizon * self.optimum_rewards

    def outcome(self, actions: np.ndarray) -> np.ndarray:
        """Index of the optimum each joint action is at, or -1: ``(M, N, A) -> (M,)`` int64.

        Joint action m is at optimum k iff
        ``max_{i, d} |actions[m, i, d] - optima[k, i, d]| <= tolerance[k]``.
        """
        a = _check_joint_actions(actions, self.n_agents, self.act_dim)  # (M, N, A)
        dist = np.abs(a[:, None] - self.optima[None]).max(axis=(2, 3))  # (M, K)
        within = dist <= self.tolerance  # (M, K), at most one True per row
        return np.where(within.any(axis=1), within.argmax(axis=1), ELSEWHERE).astype(np.int64)

    def discretise(self, actions: np.ndarray) -> np.ndarray:
        """Every agent's symbol (nearest of ``symbols``): ``(M, N, A) -> (M, N)`` int64."""
        a = _check_joint_actions(actions, self.n_agents, self.act_dim)  # (M, N, A)
        d2 = np.square(a[:, :, None, :] - self.symbols).sum(axis=-1)  # (M, N, S)
        return d2.argmin(axis=-1).astype(np.int64)  # (M, N)

    def as_dict(self) -> dict:
        """A JSON-ready description (arrays as nested lists; the payoff left out)."""
        return {
            "game": self.game,
            "n_agents": self.n_agents,
            "act_dim": self.act_dim,
            "horizon": self.horizon,
            "optima": self.optima.tolist(),
            "optimum_names": list(self.optimum_names),
            "optimum_rewards": self.optimum_rewards.tolist(),
            "optimum_returns": self.optimum_returns.tolist(),
            "tolerance": self.tolerance.tolist(),
            "symbols": self.symbols.tolist(),
            "symbol_names": list(self.symbol_names),
        }
