"""Sec. 3.1 / Fig. 3-4 (qualitative) in the coordination game of derivations Sec. 3.7.

Claim: a shared latent lets decentralised policies coordinate, which
entropy-regularised independent play (MA-SAC) and VM3 without a latent
(dim(z) = 0) cannot do at high temperature.  Game: one state, N agents,
actions {A, B}, reward 1 iff all agree.  Same start marginal for every method
(derivations 3.7): ``|Z| = 1``: ``pi^k = (0.6, 0.4)``; ``|Z| = 2``:
``pi^k(.|z1) = (0.7, 0.3)``, ``pi^k(.|z2) = (0.5, 0.5)``, ``p(z) = (1/2, 1/2)``.
Modified policy iteration, exact evaluation, solver of derivations 3.4.

Expected outcomes, each from a derivation (derivations 3.7), recomputed here:

* MA-SAC(beta): the soft best response ``p -> sigmoid((2p - 1) / beta)`` is a
  contraction for beta > 1/2, so play falls to ``p = 1/2``: reward 1/2.
* VM3 with dim(z) = 0 is MA-SAC(beta / N) in a single-state game (derivations 3.4):
  uniform for beta = 1.2 (N = 2); for beta = 0.6 the coordinated soft
  equilibrium of MA-SAC(0.3), ``p^2 + (1 - p)^2`` with ``p = sigmoid((2p - 1) / 0.3)``
  solved here with ``scipy.optimize.brentq``.
* VM3 theory (|Z| = 2, marginal entropy): "``a^k = A`` iff ``z = z1``" maximises
  each term of the per-state objective, so reward 1 with ``I(a^1; a^2) = log 2``;
  executing with independent per-agent seeds gives ``1 / 2^(N-1)``, fixing z keeps 1.
* Honest attribution: MA-SAC with a latent and marginal entropy (no MI term)
  also reaches 1; the practical convention (conditional entropy + stop-grad on
  term (a)) loses it at beta = 1.2 (a finding of derivations 3.7, not a paper claim).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import expit

from tabular.evaluation import Objective
from tabular.games import coordination_game, expected_reward
from tabular.information import exact_q, pairwise_mutual_information
from tabular.iteration import modified_policy_iteration
from tabular.policies import LatentPolicy, execution_joint

GAMMA = 0.9
MAX_SWEEPS = 200
# Derivations 3.7 test tolerances: uniform play to 1e-9, the latent optimum to 1e-6,
# the analytic MA-SAC(0.3) equilibrium to 1e-6 (brentq is exact to 1e-14).
UNIFORM_TOL = 1e-9
OPTIMUM_TOL = 1e-6
START_ONE = (0.6, 0.4)
START_TWO = ((0.7, 0.3), (0.5, 0.5))


def _start(n_agents, n_latents):
    """The common start of derivations 3.7 (same marginal 0.6 / 0.4 for every method)."""
    rows = np.array([START_ONE]) if n_latents == 1 else np.array(START_TWO)  # (Z, A)
    prior = np.full(n_latents, 1.0 / n_latents)  # (Z,)
    return LatentPolicy(tuple(rows[None].copy() for _ in range(n_agents)), prior)


def _run(beta, n_latents, n_agents=2, entropy="marginal", mi_coef="paper", stop_grad_a=False):
    """Run the iteration to convergence; return the game and the final policy."""
    game = coordination_game(n_agents, GAMMA)
    policy = _start(n_agents, n_latents)
    objective = Objective(beta, entropy, mi_coef)
    history = modified_policy_iteration(
        game, policy, exact_q(policy), objective, stop_grad_a=stop_grad_a, max_sweeps=MAX_SWEEPS
    )
    assert history.converged
    return game, history.policies[-1]


def _reward(game, policy, mode="shared", z=None):
    return float(expected_reward(game, execution_joint(policy, mode, z))[0, 0])


def _soft_equilibrium(temperature):
    """The coordinated fixed point ``p = sigmoid((2p - 1) / T)`` in (1/2, 1) of MA-SAC(T)."""
    p = brentq(lambda x: x - expit((2.0 * x - 1.0) / temperature), 0.5 + 1e-9, 1.0)
    return p**2 + (1.0 - p) ** 2


@pytest.mark.parametrize("beta", [1.2, 0.6])
def test_coordination_ma_sac_falls_to_uniform_play(beta):
    game, policy = _run(beta, 1, mi_coef="none")
    assert abs(_reward(game, policy) - 0.5) <= UNIFORM_TOL


def test_coordination_dim_z_0_falls_to_uniform_play_at_beta_1_2():
    game, policy = _run(1.2, 1)
    assert abs(_reward(game, policy) - 0.5) <= UNIFORM_TOL
    assert abs(pairwise_mutual_information(policy, 0, 1)[0]) <= UNIFORM_TOL


def test_coordination_dim_z_0_at_beta_0_6_is_the_ma_sac_0_3_equilibrium():
    game, policy = _run(0.6, 1)
    assert abs(_reward(game, policy) - _soft_equilibrium(0.3)) <= OPTIMUM_TOL


@pytest.mark.parametrize("n_agents", [2, 3])
@pytest.mark.parametrize("beta", [1.2, 0.6])
def test_coordination_vm3_theory_reaches_reward_one_with_mi_log_2(beta, n_agents):
    game, policy = _run(beta, 2, n_agents)
    assert abs(_reward(game, policy) - 1.0) <= OPTIMUM_TOL
    for j in range(1, n_agents):
        assert abs(pairwise_mutual_information(policy, 0, j)[0] - np.log(2.0)) <= OPTIMUM_TOL
    independent = _reward(game, policy, "independent")
    assert abs(independent - 0.5 ** (n_agents - 1)) <= OPTIMUM_TOL
    for z in range(2):
        assert abs(_reward(game, policy, "fixed", z) - 1.0) <= OPTIMUM_TOL


def test_coordination_gain_comes_from_the_shared_latent_with_marginal_entropy():
    game, policy = _run(1.2, 2, mi_coef="none")
    assert abs(_reward(game, policy) - 1.0) <= OPTIMUM_TOL
    assert abs(pairwise_mutual_information(policy, 0, 1)[0] - np.log(2.0)) <= OPTIMUM_TOL


def test_coordination_practical_analogue_loses_the_latent_at_beta_1_2():
    game, policy = _run(1.2, 2, entropy="conditional", stop_grad_a=True)
    assert abs(_reward(game, policy) - 0.5) <= UNIFORM_TOL
    assert abs(pairwise_mutual_information(policy, 0, 1)[0]) <= UNIFORM_TOL
