"""R4 (Sec. 5.2, Fig. 4, derivations Sec. 6): VM3-AC with dim(z) = 0, the latent ablation.

The policy input is ``o^k`` only; q_xi and M^i are kept.  Claims checked:

* dim(z) = 0 equals dim(z) = k with the policy's first-layer weights on z set
  to zero: identical losses and gradients (the zeroed weights still receive
  a gradient);
* without a latent the agents' actions are conditionally independent given
  the observations, so their cross-covariance at a fixed o is zero (a
  statistical check with a CLT bound); with a latent that the policies use,
  it is not (the negative control that gives the check its power).
"""

from __future__ import annotations

import numpy as np

from tests.test_losses import cfg_small, make_problem
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.update import TrainState, compute_gradients, init_state, policy_act

SUM_ORDER_ATOL = 1e-12  # zero weights add exact zeros; other summation order only
N_SAMPLES = 20_000  # joint actions at one fixed observation
CLT_Z = 5.0  # |cov| / s.e. above which a cross-covariance is called non-zero


def test_dim_z_zero_equals_a_latent_policy_with_zeroed_latent_weights():
    cfg_k, cfg_0 = cfg_small(algo="vm3ac", z_dim=3), cfg_small(algo="vm3ac-z0")
    dims, state_k, batch, noise_k = make_problem(cfg_k, 41)
    O = dims.obs_dim
    actor_k = state_k.params["actor"].copy()
    actor_k["policy/W0"][:, O:] = 0.0  # weights on z
    arrays0 = {k: actor_k[k] for k in actor_k.names()}
    arrays0["policy/W0"] = actor_k["policy/W0"][:, :O].copy()
    actor_0 = FlatParams.from_arrays(arrays0)
    state_k = TrainState({**state_k.params, "actor": actor_k}, state_k.target, state_k.adam, 0)
    state_0 = TrainState({**state_k.params, "actor": actor_0}, state_k.target, state_k.adam, 0)
    noise_0 = type(noise_k)(noise_k.z[:, :0], noise_k.eps, noise_k.z_extra[:, :, :0])
    g_k, l_k = compute_gradients(state_k, batch, noise_k, cfg_k, dims)
    g_0, l_0 = compute_gradients(state_0, batch, noise_0, cfg_0, dims)
    for k in ("loss_actor", "loss_v", "loss_q", "v_hat", "mi", "log_pi"):
        np.testing.assert_allclose(l_k[k], l_0[k], rtol=0, atol=SUM_ORDER_ATOL, err_msg=k)
    np.testing.assert_allclose(g_k["critic"].flat, g_0["critic"].flat, rtol=0, atol=SUM_ORDER_ATOL)
    gk, g0 = actor_k.with_flat(g_k["actor"].flat), actor_0.with_flat(g_0["actor"].flat)
    for name in g0.names():
        want = gk[name][:, :O] if name == "policy/W0" else gk[name]
        np.testing.assert_allclose(want, g0[name], rtol=0, atol=SUM_ORDER_ATOL, err_msg=name)
    assert np.abs(gk["policy/W0"][:, O:]).max() > 1e-6  # the zeroed z-weights are still trained


def _cross_cov_z_scores(cfg, seed: int, z_gain: float) -> np.ndarray:
    """|Cov(a^1_d, a^2_d)| / s.e. at one fixed observation, per action dimension."""
    dims, _, _, _ = make_problem(cfg, seed)
    state = init_state(np.random.default_rng(seed), dims, cfg)
    actor = state.params["actor"].copy()
    actor["policy/W0"][:, dims.obs_dim :] *= z_gain  # make the policies use the latent
    rng = np.random.default_rng(seed + 1)
    obs = np.broadcast_to(
        rng.standard_normal((dims.n_agents, 1, dims.obs_dim)),
        (dims.n_agents, N_SAMPLES, dims.obs_dim),
    )
    z = rng.standard_normal((N_SAMPLES, cfg.latent_dim))
    eps = rng.standard_normal((dims.n_agents, N_SAMPLES, dims.act_dim))
    a = policy_act(actor, np.ascontiguousarray(obs), z, eps, cfg, dims)  # (N, S, A)
    d1, d2 = a[0] - a[0].mean(0), a[1] - a[1].mean(0)  # (S, A)
    prod = d1 * d2
    return np.abs(prod.mean(0)) / (prod.std(0) / np.sqrt(N_SAMPLES))


def test_without_latent_the_actions_are_uncorrelated_at_a_fixed_observation():
    assert np.all(_cross_cov_z_scores(cfg_small(algo="vm3ac-z0"), 50, 1.0) < CLT_Z)


def test_with_a_used_latent_the_actions_are_correlated_at_a_fixed_observation():
    assert np.any(_cross_cov_z_scores(cfg_small(algo="vm3ac", z_dim=2), 50, 30.0) > CLT_Z)
