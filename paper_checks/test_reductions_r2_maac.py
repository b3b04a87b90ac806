"""R2 (Sec. 5, derivations Sec. 6): MA-SAC without the entropy term is MA-AC (beta = 0).

With beta = 0: ``V_hat = min(Q^{i,1}, Q^{i,2})(x, a~)`` and ``L^i = -(1/B) sum_b
Q^{i,1}(x, a~)``, still with a stochastic reparameterised policy.  VM3-AC with
beta = 0 has c = beta/N = 0, so it is MA-AC for every dim(z) and its
variational nets never receive a gradient (derivations G9).  The expected values are
recomputed with the core MLP (``nn.mlp_forward``) on hand-built critic inputs.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.mlp_oracle import mlp_forward
from tests.test_losses import cfg_small, make_problem
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.losses import sample_actions
from vm3ac_ref.update import TrainState, compute_gradients

SUM_ORDER_ATOL = 1e-12  # the same terms added in another order (float64)


def _critics_at_fresh_actions(state, batch, noise, cfg, dims):
    """Q^{i,k}(x, a~) for k = 1, 2 by the core MLP, one agent at a time: (2, N, B)."""
    a, _, _ = sample_actions(state.params["actor"].group("policy"), batch.obs, noise, cfg)
    q = state.params["critic"].group("q")
    inp = np.concatenate([batch.x, *a], axis=-1)[None]  # (1, B, X + N A)
    out = np.zeros((2, dims.n_agents, batch.x.shape[0]))
    for k in range(2):
        for i in range(dims.n_agents):
            net = {n: v[k * dims.n_agents + i][None] for n, v in q.items()}
            out[k, i] = mlp_forward(net, inp)[0][0, :, 0]
    return out


def test_masac_with_zero_temperature_is_maac_bitwise():
    cfg_ac = cfg_small(algo="ma-ac", beta=0.7)
    dims, state, batch, noise = make_problem(cfg_ac, 4)
    cfg_sac = cfg_small(algo="ma-sac", beta=0.0)
    g_ac, l_ac = compute_gradients(state, batch, noise, cfg_ac, dims)
    g_sac, l_sac = compute_gradients(state, batch, noise, cfg_sac, dims)
    for k in ("loss_actor", "loss_v", "loss_q", "v_hat"):
        np.testing.assert_array_equal(l_ac[k], l_sac[k])
    for k in g_ac:
        np.testing.assert_array_equal(g_ac[k].flat, g_sac[k].flat)


@pytest.mark.parametrize("algo,z_dim", [("ma-ac", 0), ("vm3ac", 3), ("vm3ac-z0", 0)])
def test_without_temperature_the_targets_and_actor_loss_are_plain_critic_values(algo, z_dim):
    cfg = cfg_small(algo=algo, beta=0.0, z_dim=max(z_dim, 1))
    dims, state, batch, noise = make_problem(cfg, 5)
    _, losses = compute_gradients(state, batch, noise, cfg, dims)
    q = _critics_at_fresh_actions(state, batch, noise, cfg, dims)  # (2, N, B)
    np.testing.assert_allclose(losses["v_hat"], q.min(axis=0), rtol=0, atol=SUM_ORDER_ATOL)
    np.testing.assert_allclose(
        losses["loss_actor"], -q[0].mean(axis=1), rtol=0, atol=SUM_ORDER_ATOL
    )


def test_vm3ac_with_zero_beta_never_trains_xi_and_moves_policies_like_maac():
    cfg = cfg_small(algo="vm3ac-z0", beta=0.0)
    dims, state, batch, noise = make_problem(cfg, 6)
    grads, _ = compute_gradients(state, batch, noise, cfg, dims)
    actor = state.params["actor"]
    assert np.all(grads["actor"].flat[actor.slice_of("qxi")] == 0.0)
    policy = FlatParams.from_arrays({k: actor[k] for k in actor.names() if k.startswith("policy/")})
    ac = TrainState(
        {"actor": policy, "critic": state.params["critic"]}, state.target, state.adam, 0
    )
    g_ac, _ = compute_gradients(ac, batch, noise, cfg_small(algo="ma-ac"), dims)
    np.testing.assert_array_equal(grads["actor"].flat[actor.slice_of("policy")], g_ac["actor"].flat)
    np.testing.assert_array_equal(grads["critic"].flat, g_ac["critic"].flat)
