"""Measured coordination: the games' optima as data, outcomes, mutual information, proportions.

NumPy and SciPy only; nothing of RL is imported (a low floor: the evaluation code,
the report and the environments all read it).

- :class:`CoordinationSpec`: what a coordination game (``vm3ac_ref.envs.coordination``)
  declares about itself in machine-readable form: its named optima as joint actions
  ``(K, N, A)``, a tolerance per optimum, the per-step reward at each, and the
  per-agent discretisation of actions used for mutual information.  Its
  :meth:`~CoordinationSpec.outcome` maps final joint actions to the optimum they are
  at (or -1), :meth:`~CoordinationSpec.discretise` maps actions to symbols.
- :func:`outcome_fractions`: fractions of outcomes at each optimum and elsewhere.
- :func:`joint_counts`, :func:`mutual_information`, :func:`pairwise_mutual_information`:
  the plug-in estimate of I(a^i; a^j) in nats on the discretisation, with its
  Miller-Madow bias correction (D-272); for N > 2 the mean over pairs.
- :func:`coordination_summary`: all of the above for one set of final joint actions.
- :func:`wilson_interval`: the Wilson score interval of a binomial proportion.
- :func:`fisher_exact_test`: Fisher's exact test of two proportions (scipy); Holm's
  correction of a family of its p-values is :func:`vm3ac_ref.stats.holm`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import special, stats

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
        constant joint action, D-92).  With T > 1 the optima are those of every step
        (the game is the same at each), so :meth:`outcome` applies to any step's joint
        action; which step's actions an evaluation classifies (e.g. the last) is its choice.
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


# ------------------------------------------------------------------------ outcomes
def outcome_fractions(outcomes: np.ndarray, n_optima: int) -> np.ndarray:
    """Fractions of outcomes at each optimum, then elsewhere: ``(M,) -> (K + 1,)``.

    ``outcomes`` are :meth:`CoordinationSpec.outcome` codes, ``0 .. K-1`` or -1
    (elsewhere, counted in the last entry); the fractions sum to 1.
    """
    o = np.asarray(outcomes)
    if o.ndim != 1 or o.size == 0 or o.dtype.kind not in "iu":
        raise ValueError(f"outcomes: expected a non-empty 1-D integer array (M,), got {o!r}")
    if not (isinstance(n_optima, int | np.integer) and n_optima >= 1):
        raise ValueError(f"n_optima: expected an integer >= 1, got {n_optima!r}")
    if np.any((o < ELSEWHERE) | (o >= n_optima)):
        raise ValueError(f"outcomes: expected codes in -1..{n_optima - 1}, got {np.unique(o)}")
    slots = np.where(o == ELSEWHERE, n_optima, o)  # (M,), elsewhere -> slot K
    return np.bincount(slots, minlength=n_optima + 1) / o.size  # (K + 1,)


# ---------------------------------------------------------------- mutual information
def joint_counts(x: np.ndarray, y: np.ndarray, n_symbols: tuple[int, int]) -> np.ndarray:
    """Contingency counts of paired symbols: ``(..., M), (..., M) -> (..., Sx, Sy)`` int64.

    ``x`` in ``[0, Sx)``, ``y`` in ``[0, Sy)``; leading axes are independent samples.
    """
    x, y = np.asarray(x), np.asarray(y)
    sx, sy = (int(v) for v in n_symbols)
    if x.shape != y.shape or x.ndim < 1 or x.shape[-1] == 0:
        raise ValueError(
            f"x, y: expected equal non-empty shapes (..., M), got {x.shape}, {y.shape}"
        )
    for name, v, s in (("x", x, sx), ("y", y, sy)):
        if v.dtype.kind not in "iu" or np.any((v < 0) | (v >= s)):
            raise ValueError(f"{name}: expected integer symbols in [0, {s}), got {np.unique(v)}")
    lead = x.shape[:-1]
    batch = np.arange(int(np.prod(lead, dtype=np.int64)))[:, None]  # (R, 1)
    cell = (batch * sx + x.reshape(-1, x.shape[-1])) * sy + y.reshape(-1, x.shape[-1])  # (R, M)
    counts = np.bincount(cell.ravel(), minlength=batch.size * sx * sy)  # (R * Sx * Sy,)
    return counts.reshape(*lead, sx, sy)  # (..., Sx, Sy)


def mutual_information(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plug-in MI and its Miller-Madow correction, in nats: ``(..., Sx, Sy) -> (...), (...)``.

    With M = sum of the counts c_ab and the empirical law p_ab = c_ab / M, the plug-in
    estimate is ``I = sum_ab p_ab log(p_ab / (p_a p_b))``, computed as
    ``(sum c log c - sum c_a log c_a - sum c_b log c_b + M log M) / M`` (0 log 0 = 0),
    clipped at 0 against rounding.  Its bias (D-272): each plug-in entropy of K cells
    of non-zero probability is low by ``(K - 1) / (2M) + O(1/M^2)`` (Miller 1955), so
    ``I = H_a + H_b - H_ab`` is high by ``((K_ab - 1) - (K_a - 1) - (K_b - 1)) / (2M)``,
    ``(Sx - 1)(Sy - 1) / (2M)`` for a table of full support.  The corrected value
    subtracts that with K counted as the occupied cells (Miller-Madow); it can be
    slightly negative.
    """
    c = np.asarray(counts)
    if c.ndim < 2 or c.dtype.kind not in "iu" or np.any(c < 0):
        raise ValueError(f"counts: expected non-negative integer counts (..., Sx, Sy), got {c!r}")
    m = c.sum(axis=(-2, -1))  # (...)
    if np.any(m == 0):
        raise ValueError("counts: expected at least one sample in every table")
    ca, cb = c.sum(axis=-1), c.sum(axis=-2)  # (..., Sx), (..., Sy)
    xlogx = lambda v, axes: special.xlogy(v, v).sum(axis=axes)  # noqa: E731
    plugin = (xlogx(c, (-2, -1)) - xlogx(ca, -1) - xlogx(cb, -1) + special.xlogy(m, m)) / m
    plugin = np.maximum(plugin, 0.0)  # (...)
    k_ab, k_a, k_b = (np.count_nonzero(v, axis=a) for v, a in ((c, (-2, -1)), (ca, -1), (cb, -1)))
    bias = (k_ab - k_a - k_b + 1) / (2.0 * m)  # (...), the Miller-Madow term  D-272
    return plugin, plugin - bias


def pairwise_mutual_information(symbols: np.ndarray, n_symbols: int) -> tuple[float, float]:
    """Mean over agent pairs i < j of the plug-in MI and its correction: ``(M, N) -> 2 floats``.

    ``symbols`` are :meth:`CoordinationSpec.discretise` codes in ``[0, S)``; with N = 2 the
    one pair's estimate, for N > 2 the mean over the N (N - 1) / 2 pairs (D-272).
    """
    z = np.asarray(symbols)
    if z.ndim != 2 or z.shape[1] < 2:
        raise ValueError(f"symbols: expected shape (M, N) with N >= 2, got {z.shape}")
    i, j = np.triu_indices(z.shape[1], k=1)  # (P,) each
    counts = joint_counts(z.T[i], z.T[j], (n_symbols, n_symbols))  # (P, S, S)
    plugin, corrected = mutual_information(counts)  # (P,) each
    return float(plugin.mean()), float(corrected.mean())


def coordination_summary(spec: CoordinationSpec, actions: np.ndarray) -> dict[str, float]:
    """The coordination metrics of final joint actions ``(M, N, A)`` under ``spec``.

    Keys: ``outcome_<k>`` the fraction at optimum k (k = 0 .. K-1, named by
    ``spec.optimum_names[k]``), ``outcome_none`` the fraction at none, ``mi_plugin`` and
    ``mi_miller_madow`` the mean pairwise MI (nats) of the discretised actions.
    """
    fractions = outcome_fractions(spec.outcome(actions), spec.n_optima)  # (K + 1,)
    mi, mi_mm = pairwise_mutual_information(spec.discretise(actions), len(spec.symbol_names))
    out = {f"outcome_{k}": float(f) for k, f in enumerate(fractions[:-1])}
    return {**out, "outcome_none": float(fractions[-1]), "mi_plugin": mi, "mi_miller_madow": mi_mm}


# ------------------------------------------------------------------------ proportions
def wilson_interval(successes, trials, confidence: float = 0.95) -> tuple:
    """Wilson score interval of a binomial proportion (D-273); broadcasts over arrays.

    With p = k / n and z the ``(1 + confidence) / 2`` normal quantile, the interval is
    ``(p + z^2 / (2n) -+ z sqrt(p (1 - p) / n + z^2 / (4 n^2))) / (1 + z^2 / n)``: the
    proportions q whose score test ``|p - q| <= z sqrt(q (1 - q) / n)`` does not reject.
    Returns ``(low, high)`` (floats for scalar input).
    """
    k, n = np.asarray(successes), np.asarray(trials)
    if k.dtype.kind not in "iu" or n.dtype.kind not in "iu":
        raise ValueError(f"successes, trials: expected integers, got {k!r}, {n!r}")
    if np.any(n < 1) or np.any((k < 0) | (k > n)):
        raise ValueError(f"expected 0 <= successes <= trials, trials >= 1; got {k}, {n}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence: expected a value in (0, 1), got {confidence!r}")
    z = stats.norm.ppf(0.5 + confidence / 2.0)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    low, high = np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)
    low, high = np.where(k == 0, 0.0, low), np.where(k == n, 1.0, high)  # exact at the ends
    return (float(low), float(high)) if low.ndim == 0 else (low, high)


def fisher_exact_test(
    successes_a: int, trials_a: int, successes_b: int, trials_b: int, alternative="two-sided"
) -> tuple[float, float]:
    """Fisher's exact test of p_a = p_b: ``(odds ratio, p-value)`` (``scipy.stats.fisher_exact``).

    The 2x2 table is ``[[k_a, n_a - k_a], [k_b, n_b - k_b]]``; ``alternative`` is
    ``"two-sided"``, ``"greater"`` (p_a > p_b) or ``"less"``.  The two-sided p-value sums
    the hypergeometric probabilities of the tables (same margins) no more likely than the
    observed one (D-273).  For a family of comparisons, adjust with ``vm3ac_ref.stats.holm``.
    """
    for name, v in (("successes_a", successes_a), ("trials_a", trials_a)):
        _check_count(name, v)
    for name, v in (("successes_b", successes_b), ("trials_b", trials_b)):
        _check_count(name, v)
    if not (successes_a <= trials_a and successes_b <= trials_b and min(trials_a, trials_b) >= 1):
        raise ValueError(
            f"expected 0 <= successes <= trials, trials >= 1; got {successes_a}/{trials_a}, "
            f"{successes_b}/{trials_b}"
        )
    if alternative not in ("two-sided", "greater", "less"):
        raise ValueError(f"alternative: expected two-sided, greater or less, got {alternative!r}")
    table = [[successes_a, trials_a - successes_a], [successes_b, trials_b - successes_b]]
    res = stats.fisher_exact(table, alternative=alternative)
    return float(res.statistic), float(res.pvalue)


def _check_count(name: str, v) -> None:
    if not (isinstance(v, int | np.integer) and not isinstance(v, bool) and v >= 0):
        raise ValueError(f"{name}: expected an integer >= 0, got {v!r}")
