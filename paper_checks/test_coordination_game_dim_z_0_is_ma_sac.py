"""Sec. 5.2 (dim(z) = 0 ablation) in the tabular theory: VM3 without a latent is MA-SAC(beta / N).

With ``|Z| = 1`` and the paper's coefficient the exact joint step of
eq:policy_improvement is ``softmax(Qbar_i / (beta / N))`` (derivations 3.4, erratum
E1); in a single-state game ``Q_i`` differs between the two objectives only by
a constant, so the whole trajectory of modified policy iteration equals that
of MA-SAC (``mi_coef="none"``) at temperature ``beta / N``; likewise
``stop_grad_a`` at ``|Z| = 1`` gives MA-SAC(beta) (derivations 6, tabular
counterparts).  In a Markov game VM3's values contain the state-dependent
shaping ``-(beta/N) sum_{j!=i} H_j(s')``, and the trajectories differ.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings

from paper_checks.strategies import instances
from tabular.evaluation import Objective
from tabular.games import random_game
from tabular.information import exact_q
from tabular.iteration import modified_policy_iteration
from tabular.policies import random_policy

N_EXAMPLES = 15
# Same closed-form steps on Q tables that differ by a constant: rounding only.
TRAJECTORY_TOL = 1e-10
MIN_GAP = 1e-3
# The Markov-game gap (largest policy-table difference over 5 sweeps), measured with this
# project's code (issue 12); exact steps and solves reproduce it to ~1e-12 relative, and
# any other temperature or shaping changes it at the 1e-2 level.
PINNED_MARKOV_GAP = 0.2084717533882145
PIN_RTOL = 1e-8
MAX_SWEEPS = 5


def _tables(history):
    """Every policy of the history as one row of all table entries; ``(T + 1, entries)``."""
    return np.stack([np.concatenate([t.ravel() for t in p.tables]) for p in history.policies])


@pytest.mark.parametrize("stop_grad_a", [False, True])
@settings(max_examples=N_EXAMPLES)
@given(
    inst=instances(
        max_states=1, max_latents=1, entropies=("marginal",), mi_coefs=("paper",), min_beta=0.05
    )
)
def test_dim_z_0_trajectory_equals_ma_sac_in_single_state_games(inst, stop_grad_a):
    g, p, o = inst.game, inst.policy, inst.objective
    vm3 = modified_policy_iteration(g, p, inst.q, o, stop_grad_a=stop_grad_a, max_sweeps=MAX_SWEEPS)
    beta = o.beta if stop_grad_a else o.beta / g.n_agents
    ma_sac = modified_policy_iteration(
        g, p, inst.q, Objective(beta, mi_coef="none"), max_sweeps=MAX_SWEEPS
    )
    n = min(len(vm3.policies), len(ma_sac.policies))
    assert np.max(np.abs(_tables(vm3)[:n] - _tables(ma_sac)[:n])) <= TRAJECTORY_TOL


def test_dim_z_0_differs_from_ma_sac_in_a_markov_game():
    rng = np.random.default_rng(0)
    game = random_game(rng, 3, (2, 2), 0.9, concentration=0.5)
    policy = random_policy(rng, 3, (2, 2), 1)
    q = exact_q(policy)
    vm3 = modified_policy_iteration(game, policy, q, Objective(1.0), max_sweeps=MAX_SWEEPS)
    ma_sac = modified_policy_iteration(
        game, policy, q, Objective(0.5, mi_coef="none"), max_sweeps=MAX_SWEEPS
    )
    n = min(len(vm3.policies), len(ma_sac.policies))
    gap = np.max(np.abs(_tables(vm3)[:n] - _tables(ma_sac)[:n]))
    assert gap > MIN_GAP
    assert gap == pytest.approx(PINNED_MARKOV_GAP, rel=PIN_RTOL)
