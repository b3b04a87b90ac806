"""Erratum E14 (Appendix E, table:app1): "final layer: Tanh" for all networks.

A tanh output lies in (-1, 1), but the value targets of the paper's setting
do not: with gamma = 0.99 (table:app1) a reward of 1 per step is worth 100.
So V and Q must have linear heads; tanh is kept only where the target lies in
(-1, 1): the policy squash and the mean mu_xi of q (derivations 1.5 item 6).
Checks: a tanh-headed MLP (``vm3ac_ref.nn.mlp_forward``) can never fit a
target of 100 (loss >= (100 - 1)^2 / 2 for any weights); the exact soft value
of the coordination game at gamma = 0.99 (``tabular.evaluation``, against the
closed form ``(1 + h) / (1 - gamma)``) is that large; the project's network
specs (``vm3ac_ref.networks.network_specs``) give V and Q linear heads and
mu_xi a tanh head.
"""

from __future__ import annotations

import numpy as np
import pytest

from tabular.evaluation import Objective, evaluate_state_values
from tabular.games import coordination_game
from tabular.information import exact_q
from tabular.policies import LatentPolicy
from tests.mlp_oracle import mlp_forward
from vm3ac_ref.batch import Dims
from vm3ac_ref.config import VM3ACConfig
from vm3ac_ref.networks import network_specs
from vm3ac_ref.nn import MLPSpec, mlp_init

GAMMA = 0.99  # table:app1
# Exact linear solve of a one-state game: rounding only.
TOL = 1e-9


def test_tanh_head_cannot_reach_a_value_target_of_one_hundred():
    """For any weights (here scaled up to saturate) |tanh head| < 1, so the loss is >= 99^2 / 2."""
    rng = np.random.default_rng(0)
    spec = MLPSpec(4, (32, 32), 1, "tanh")
    for scale in (1.0, 10.0, 1e3):
        params = {k: scale * v for k, v in mlp_init(rng, spec, 1, np.float64).items()}
        y, _ = mlp_forward(params, rng.normal(size=(1, 256, 4)), "tanh")  # (1, B, 1)
        assert np.max(np.abs(y)) <= 1.0
        assert np.mean(0.5 * (y - 100.0) ** 2) >= 0.5 * 99.0**2


def test_soft_value_of_a_gamma_099_task_is_far_outside_tanh_range():
    """Coordination game, a^k = z, gamma = 0.99: V = (1 + h) / (1 - gamma) ~ 100 (exact solve)."""
    game = coordination_game(2, GAMMA)
    policy = LatentPolicy((np.eye(2)[None],) * 2, np.array([0.5, 0.5]))
    beta = 0.1
    v, _ = evaluate_state_values(game, policy, exact_q(policy), Objective(beta))  # (N, S)
    # h = beta H_i + (beta/N) [E log q(a^j|a^i) + E log q(a^i|a^j)] = beta log 2 + 0 (q exact)
    expected = (1.0 + beta * np.log(2.0)) / (1.0 - GAMMA)
    np.testing.assert_allclose(v[:, 0], expected, rtol=TOL)
    assert np.all(v > 1.0)


@pytest.mark.parametrize("algo", ["vm3ac", "ma-sac", "i-sac"])
def test_value_heads_are_linear_and_only_mu_xi_is_tanh(algo):
    """network_specs: V and Q heads "none" (linear); q_xi mean "tanh"; policy head pre-squash."""
    specs = network_specs(Dims(3, 5, 2, 15), VM3ACConfig(algo=algo))
    assert specs["q"].out_act == "none"
    assert specs["v"].out_act == "none"
    assert specs["policy"].out_act == "none"
    assert ("qxi" in specs) == (algo == "vm3ac")
    if "qxi" in specs:
        assert specs["qxi"].out_act == "tanh"
