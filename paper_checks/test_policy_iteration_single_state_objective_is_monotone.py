"""Modified policy iteration (Sec. 3.3, end): in single-state games it ascends J_hat.

The paper says each agent "trains its policy ... to maximize its objective"
(eq:obj_mmi_bound_agent) and calls the scheme policy iteration.  In a
single-state game agent ``i``'s per-state objective ``F_s`` differs from the
per-step ``J_hat`` of eq:obj_mmi_bound only by terms that do not involve
``(pi^i, q_(.|i), q_(i|.))`` (derivations 3.6), so agent-wise improvement is block
coordinate ascent on ``J_hat``: it never decreases.  Checked over random
single-state games (shared reward, every convention), with each agent's own
``V_i`` non-decreasing at its own step (Lemma 2 inside the iteration).
The Markov-game counterexample is ``test_policy_iteration_markov_game_counterexample.py``.
"""

from __future__ import annotations

import numpy as np
from hypothesis import example, given, settings

from paper_checks.strategies import build_instance, instances
from tabular.iteration import modified_policy_iteration

N_EXAMPLES = 30
# Monotone in exact arithmetic; each value is a 1x1 solve, rounding ~1e-14 * scale.
MONO_TOL = 1e-10
MAX_SWEEPS = 5


@settings(max_examples=N_EXAMPLES)
@given(instances(max_states=1, shared_reward=True))
# Found by Hypothesis: subnormal beta = 5e-324 with |Z| = 3 made x / T overflow on the
# Blahut-Arimoto row's support (fixed in tabular.improvement.tempered_softmax).
@example(build_instance(1, 1, (2, 3, 3), 3, 0.5, 5e-324, "marginal", "paper", 0.5, 5.0))
def test_policy_iteration_global_objective_never_decreases_in_single_state_games(inst):
    history = modified_policy_iteration(
        inst.game, inst.policy, inst.q, inst.objective, max_sweeps=MAX_SWEEPS
    )
    scale = 1.0 + np.max(np.abs(history.objective))
    assert np.all(np.diff(history.objective, axis=0) >= -MONO_TOL * scale)
    steps = np.arange(history.agents.size)
    own = history.values[1:][steps, history.agents] - history.values[:-1][steps, history.agents]
    assert np.all(own >= -MONO_TOL * (1.0 + np.max(np.abs(history.values))))
