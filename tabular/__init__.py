"""Exact modified policy iteration on finite Markov games (no sampling, no networks).

Verifies the paper's Lemma 1 (variational policy evaluation) and Lemma 2
(variational policy improvement) numerically; see docs/derivations.md
Section 3 for the specification followed here.  Modules, bottom to top:
``games`` (validated MarkovGame, random and named games), ``policies``
(latent-conditioned tables), ``information`` (entropies, MI, variational q),
``evaluation`` (T^pi and exact solves), ``improvement`` (eq:policy_improvement)
and ``iteration`` (modified policy iteration).  Nothing here imports ``vm3ac_ref``.
"""

from tabular.evaluation import Objective, evaluate_exact, evaluate_state_values
from tabular.games import MarkovGame, coordination_game, externality_game, random_game
from tabular.improvement import improve_agent
from tabular.information import VariationalQ, exact_q, random_q
from tabular.iteration import IterationHistory, modified_policy_iteration
from tabular.policies import LatentPolicy, random_policy, uniform_policy

__all__ = [
    "IterationHistory",
    "LatentPolicy",
    "MarkovGame",
    "Objective",
    "VariationalQ",
    "coordination_game",
    "evaluate_exact",
    "evaluate_state_values",
    "exact_q",
    "externality_game",
    "improve_agent",
    "modified_policy_iteration",
    "random_game",
    "random_policy",
    "random_q",
    "uniform_policy",
]
