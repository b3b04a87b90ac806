"""Unit tests of ``tabular.iteration``: the history of modified policy iteration.

Every recorded quantity is recomputed from the recorded policy and q with the
evaluation functions, and the sequence of steps is replayed by hand.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tabular.evaluation import Objective, evaluate_global_objective, evaluate_state_values
from tabular.games import random_game
from tabular.improvement import improve_agent
from tabular.information import random_q
from tabular.iteration import modified_policy_iteration
from tabular.policies import random_policy

# Recomputed solves of size S = 2: rounding ~1e-15 * scale.
EXACT = 1e-12
# The stopping tolerance of the one-mover games below (the default of modified_policy_iteration).
TOL = 1e-10


def _setup(seed=0, n_latents=2):
    rng = np.random.default_rng(seed)
    game = random_game(rng, 2, (2, 3), 0.7, 0.5)
    return game, random_policy(rng, 2, (2, 3), n_latents), random_q(rng, 2, (2, 3))


def test_history_records_every_step_consistently():
    game, policy, q = _setup()
    o = Objective(0.8)
    h = modified_policy_iteration(game, policy, q, o, max_sweeps=3, tol=0.0)
    assert not h.converged and h.n_sweeps == 3
    assert np.array_equal(h.agents, [0, 1] * 3) and np.array_equal(h.sweeps, [0, 0, 1, 1, 2, 2])
    assert h.values.shape == (7, 2, 2) and h.objective.shape == (7, 2)
    assert len(h.policies) == len(h.qs) == 7 and h.policies[0] is policy and h.qs[0] is q
    for t in range(7):
        v, _ = evaluate_state_values(game, h.policies[t], h.qs[t], o)
        assert np.allclose(h.values[t], v, atol=EXACT, rtol=0)
        j = evaluate_global_objective(game, h.policies[t], h.qs[t], o)
        assert np.allclose(h.objective[t], j, atol=EXACT, rtol=0)


def test_history_replays_as_agent_by_agent_improvement():
    game, policy, q = _setup(1)
    o = Objective(1.1, "conditional")
    h = modified_policy_iteration(game, policy, q, o, max_sweeps=2, tol=0.0, stop_grad_a=True)
    p, qq = policy, q
    for t, i in enumerate(h.agents):
        _, big_q = evaluate_state_values(game, p, qq, o)
        p, qq = improve_agent(game, p, qq, int(i), big_q[i], o, stop_grad_a=True)
        assert all(
            np.array_equal(a, b) for a, b in zip(p.tables, h.policies[t + 1].tables, strict=True)
        )


def test_iteration_stops_at_the_tolerance_and_is_deterministic():
    game, policy, q = _setup(2, n_latents=1)
    o = Objective(1.0)
    a = modified_policy_iteration(game, policy, q, o, tol=1e-10, max_sweeps=200)
    b = modified_policy_iteration(game, policy, q, o, tol=1e-10, max_sweeps=200)
    assert a.converged and a.n_sweeps < 200
    assert a.values.tobytes() == b.values.tobytes()
    last = a.policies[-1]
    again = modified_policy_iteration(game, last, a.qs[-1], o, tol=1e-10, max_sweeps=1)
    assert again.converged and again.n_sweeps == 1


def _moves(history) -> np.ndarray:
    """Every step's sup-norm policy move ``(T,)``, from the recorded policies by hand."""
    return np.array(
        [
            max(np.max(np.abs(a - b)) for a, b in zip(p.tables, n.tables, strict=True))
            for p, n in itertools.pairwise(history.policies)
        ]
    )


@pytest.mark.parametrize(("mover", "seed"), [(0, 10), (1, 3)])
def test_stopping_rule_looks_at_every_agents_move_of_the_sweep(mover, seed):
    """Only agent ``mover`` has more than one action, so it is the only one that ever moves.

    With agent 0 the mover, a rule that reads only the last agent's move
    would stop after the first sweep; with agent 1, one that reads only the
    first agent's.  The sweep before the last moved by less than 5 tol (the
    seeds are chosen so), so a rule with a looser threshold stops early too.
    """
    n_actions = tuple(3 if k == mover else 1 for k in range(2))
    rng = np.random.default_rng(seed)
    game = random_game(rng, 2, n_actions, 0.7, 0.5)
    policy, q = random_policy(rng, 2, n_actions, 1), random_q(rng, 2, n_actions)
    o = Objective(1.0)
    h = modified_policy_iteration(game, policy, q, o, tol=TOL, max_sweeps=50)
    per_sweep = _moves(h).reshape(h.n_sweeps, 2)  # (sweeps, N)
    assert np.all(per_sweep[:, 1 - mover] == 0.0)  # one action: the table is 1 everywhere
    assert h.converged and h.n_sweeps >= 3
    assert np.all(per_sweep[:-1, mover] > TOL) and per_sweep[-1, mover] <= TOL
    assert per_sweep[-2, mover] < 5 * TOL  # just above tol: the rule is sharp
    short = modified_policy_iteration(game, policy, q, o, tol=TOL, max_sweeps=h.n_sweeps - 1)
    assert not short.converged and short.n_sweeps == h.n_sweeps - 1


def test_iteration_refuses_bad_arguments():
    game, policy, q = _setup()
    o = Objective(1.0)
    for kwargs, message in [
        ({"tol": -1.0}, "tol"),
        ({"tol": float("nan")}, "tol"),
        ({"max_sweeps": 0}, "max_sweeps"),
        ({"max_sweeps": 2.0}, "max_sweeps"),
        ({"solver": "x"}, "solver"),
    ]:
        with pytest.raises(ValueError, match=message):
            modified_policy_iteration(game, policy, q, o, **kwargs)
    with pytest.raises(ValueError, match="objective"):
        modified_policy_iteration(game, policy, q, 1.0)
