"""Modified policy iteration (Sec. 3.3, end): exact evaluation and improvement, agents in turn.

One *sweep* updates agents ``0, 1, ..., N-1`` in order; each *step* evaluates
the current ``(pi, q)`` exactly (state-value solve) and improves one agent
with :func:`tabular.improvement.improve_agent`.  After every step the history
records every agent's ``V_i`` (its own objective eq:obj_mmi_bound_agent), the
global objective ``J_hat`` of eq:obj_mmi_bound and the policy.  Lemma 2 says
the updated agent's own ``Q_i`` does not drop at its step; nothing is claimed
for the other agents or for ``J_hat`` in a Markov game (derivations 3.6, erratum E7).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tabular.evaluation import (
    Objective,
    check_evaluation_inputs,
    evaluate_global_objective,
    evaluate_state_values,
)
from tabular.games import MarkovGame, check_int
from tabular.improvement import DEFAULT_BA_SWEEPS, DEFAULT_ROUNDS, improve_agent
from tabular.information import VariationalQ
from tabular.policies import LatentPolicy, policy_distance

# Stop when no policy entry moved by more than this over a full sweep: the
# closed-form and alternating steps are exact to ~1e-15 per entry (D-28).
DEFAULT_TOL = 1e-10
DEFAULT_MAX_SWEEPS = 200


@dataclass(frozen=True, eq=False)
class IterationHistory:
    """Everything recorded by :func:`modified_policy_iteration` (``T`` = number of steps).

    Attributes
    ----------
    agents : ndarray (T,) of int
        The agent improved at step ``t = 1..T`` (entry ``t - 1``).
    sweeps : ndarray (T,) of int
        The sweep (0-based) that step belongs to.
    values : ndarray (T + 1, N, S)
        ``V_i(s)`` of every agent after each step (row 0: the start).
    objective : ndarray (T + 1, S)
        ``J_hat(s)`` of eq:obj_mmi_bound after each step.
    policies, qs : tuple of length T + 1
        The policies and variational tables after each step.
    converged : bool
        True if the last full sweep moved no policy entry by more than ``tol``.
    """

    agents: np.ndarray
    sweeps: np.ndarray
    values: np.ndarray
    objective: np.ndarray
    policies: tuple[LatentPolicy, ...]
    qs: tuple[VariationalQ, ...]
    converged: bool

    @property
    def n_sweeps(self) -> int:
        """Number of sweeps run."""
        return 0 if self.sweeps.size == 0 else int(self.sweeps[-1]) + 1


def _record(game, policy, q, objective, out: dict):
    """Evaluate ``(pi, q)`` exactly, append V, J_hat, pi, q to ``out``; return ``Q (N, S, K)``."""
    v, big_q = evaluate_state_values(game, policy, q, objective)  # (N, S), (N, S, K)
    out["values"].append(v)
    out["objective"].append(evaluate_global_objective(game, policy, q, objective))  # (S,)
    out["policies"].append(policy)
    out["qs"].append(q)
    return big_q


def modified_policy_iteration(
    game: MarkovGame,
    policy: LatentPolicy,
    q: VariationalQ,
    objective: Objective,
    *,
    stop_grad_a: bool = False,
    tol: float = DEFAULT_TOL,
    max_sweeps: int = DEFAULT_MAX_SWEEPS,
    n_rounds: int = DEFAULT_ROUNDS,
    n_ba_sweeps: int = DEFAULT_BA_SWEEPS,
    solver: str = "auto",
) -> IterationHistory:
    """Modified policy iteration (Sec. 3.3): sweeps of per-agent exact improvement.

    Runs until a full sweep changes no policy entry by more than ``tol`` or
    ``max_sweeps`` sweeps are done (D-28).  Improvement options are passed to
    :func:`tabular.improvement.improve_agent`.  Returns the full history.
    """
    check_evaluation_inputs(game, policy, q, objective)
    if not (np.isfinite(tol) and tol >= 0.0):
        raise ValueError(f"tol: expected a finite value >= 0, got {tol}")
    check_int(max_sweeps, "max_sweeps", 1)
    options = {"stop_grad_a": stop_grad_a, "n_rounds": n_rounds, "n_ba_sweeps": n_ba_sweeps}
    out = {"values": [], "objective": [], "policies": [], "qs": [], "agents": [], "sweeps": []}
    big_q, converged = _record(game, policy, q, objective, out), False
    for sweep in range(max_sweeps):
        moved = 0.0
        for i in range(game.n_agents):
            new, q = improve_agent(
                game, policy, q, i, big_q[i], objective, solver=solver, **options
            )
            # D-28: the sweep's move is the largest of every agent's, not the last agent's
            moved, policy = max(moved, policy_distance(policy, new)), new
            big_q = _record(game, policy, q, objective, out)
            out["agents"].append(i)
            out["sweeps"].append(sweep)
        if moved <= tol:
            converged = True
            break
    return IterationHistory(
        np.array(out["agents"], dtype=int),
        np.array(out["sweeps"], dtype=int),
        np.stack(out["values"]),  # (T + 1, N, S)
        np.stack(out["objective"]),  # (T + 1, S)
        tuple(out["policies"]),
        tuple(out["qs"]),
        converged,
    )
