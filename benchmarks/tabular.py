"""Exact tabular evaluation and improvement time against |S| and the joint-action count K.

For each game size (random game, Dirichlet(1) transitions, |Z| = 2, marginal
entropy, paper coefficient) it times, best of ``--repeats`` with one BLAS
thread (design.md):

* the dense route ``tabular.evaluation.evaluate_exact`` (one (S K)^2 solve;
  skipped above ``MAX_DENSE_PAIRS``),
* the state-value route ``tabular.evaluation.evaluate_state_values`` (one S^2
  solve plus O(S^2 K) contractions),
* one improvement step ``tabular.improvement.improve_agent`` (agent 0, the
  default solver: 3 rounds, 20 Blahut-Arimoto sweeps).

    python -m benchmarks.tabular [--repeats 3] [--max-states 1000]

(run as a module from the repository root: the file shares the package's name,
so ``python benchmarks/tabular.py`` would import itself as ``tabular``).

The last line checks the budget of issue 3: the state-value route evaluates
S = 1000 states with K = 27 joint actions in under half a second.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

from tabular.evaluation import MAX_DENSE_PAIRS, Objective, evaluate_exact, evaluate_state_values
from tabular.games import random_game
from tabular.improvement import improve_agent
from tabular.information import random_q
from tabular.policies import random_policy

#: Issue 3: the state-value route at S = 1000, K = 27 must take under this (seconds).
BUDGET_SECONDS = 0.5
BUDGET_SIZE = (1000, (3, 3, 3))
STATE_COUNTS = (10, 100, 1000)
ACTION_COUNTS = ((2, 2), (3, 3), (3, 3, 3))
N_LATENTS = 2


def best_time(fn, repeats: int) -> float:
    """The smallest wall time of ``repeats`` calls of ``fn()`` (seconds)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def time_size(n_states: int, n_actions: tuple[int, ...], repeats: int) -> dict:
    """Times of the two evaluation routes and one improvement step for one game size."""
    rng = np.random.default_rng(0)
    game = random_game(rng, n_states, n_actions, 0.9)
    policy = random_policy(rng, n_states, n_actions, N_LATENTS)
    q, objective = random_q(rng, n_states, n_actions), Objective(1.0)
    out = {"S": n_states, "K": game.n_joint}
    if n_states * game.n_joint <= MAX_DENSE_PAIRS:
        out["dense"] = best_time(lambda: evaluate_exact(game, policy, q, objective), repeats)
    out["state"] = best_time(lambda: evaluate_state_values(game, policy, q, objective), repeats)
    q_values = evaluate_state_values(game, policy, q, objective)[1]
    out["improve"] = best_time(
        lambda: improve_agent(game, policy, q, 0, q_values[0], objective), repeats
    )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--max-states", type=int, default=max(STATE_COUNTS))
    args = parser.parse_args()
    print(
        f"{'S':>6} {'K':>4} {'dense Q solve [s]':>18} {'state-value [s]':>16} {'improve [s]':>12}"
    )
    results = []
    with threadpool_limits(1):
        for n_states in (s for s in STATE_COUNTS if s <= args.max_states):
            for n_actions in ACTION_COUNTS:
                r = time_size(n_states, n_actions, args.repeats)
                results.append(r)
                dense = f"{r['dense']:18.4f}" if "dense" in r else f"{'n/a (S*K > limit)':>18}"
                print(f"{r['S']:>6} {r['K']:>4} {dense} {r['state']:16.4f} {r['improve']:12.4f}")
    budget = [r for r in results if (r["S"], r["K"]) == (BUDGET_SIZE[0], 27)]
    if budget:
        t = budget[0]["state"]
        verdict = "within" if t < BUDGET_SECONDS else "OVER"
        print(
            f"state-value route, S=1000, K=27: {t:.3f} s ({verdict} the {BUDGET_SECONDS} s budget)"
        )


if __name__ == "__main__":
    main()
