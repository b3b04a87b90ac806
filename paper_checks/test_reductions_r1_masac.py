"""R1 (Sec. 5.1, derivations Sec. 6): VM3-AC without term (b) of eq:obj_mmi_bound_agent is MA-SAC.

"Term (b)" here is the first labelling of erratum E10: both log-q terms.  The
reduction is exact only with dim(z) = 0 (with a latent it is "MA-SAC with a
latent input"), so VM3-AC is ``vm3ac-z0`` and MA-SAC is ``ma-sac`` on the same
policy, critic and target weights, the same batch and the same noise.
Claims checked (derivations Sec. 6, R1):

* ``V_hat_vm3 - c M^i = V_hat_masac`` (eq:practical_value);
* ``L_vm3 + c (1/B) sum_b sum_j (lambda^{i|j} + lambda^{j|i}) = L_masac`` (eq:loss_actor_va);
* the critic losses are equal at equal V_bar (eq:loss_critic1/2);
* ``grad_phi L_vm3 - grad_phi L_masac`` = the gradient of term (b) of eq:qxiiij
  (finite differences of ``-c mean_b sum_j lambda^{j|i}(phi)``, xi and the targets fixed);
* with a q_xi blind to its own action input the policy gradients are identical.
"""

from __future__ import annotations

import numpy as np

from tests.gradcheck import N_DIRS, directional_derivatives, rel_error
from tests.test_losses import as_flat, cfg_small, make_problem
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.information import log_q_pairs
from vm3ac_ref.losses import actor_loss, sample_actions
from vm3ac_ref.update import TrainState, compute_gradients

SUM_ORDER_ATOL = 1e-12  # the same terms added in another order (float64)
FD_RTOL = 1e-6  # derivations Sec. 5: directional central differences, h = 1e-6


def _pair(seed: int, beta: float = 0.4):
    """(vm3ac-z0 problem, ma-sac config, ma-sac state on the same weights)."""
    cfg = cfg_small(algo="vm3ac-z0", beta=beta)
    dims, state, batch, noise = make_problem(cfg, seed)
    actor = state.params["actor"]
    policy_only = FlatParams.from_arrays(
        {k: actor[k] for k in actor.names() if k.startswith("policy/")}
    )
    cfg_sac = cfg_small(algo="ma-sac", beta=beta)
    sac = TrainState(
        {"actor": policy_only, "critic": state.params["critic"]}, state.target, state.adam, 0
    )
    return (dims, state, batch, noise, cfg), cfg_sac, sac


def test_without_log_q_terms_the_value_target_and_actor_loss_are_masac():
    (dims, state, batch, noise, cfg), cfg_sac, sac = _pair(1)
    _, vm3 = compute_gradients(state, batch, noise, cfg, dims)
    _, ms = compute_gradients(sac, batch, noise, cfg_sac, dims)
    c = cfg.mi_coefficient(dims.n_agents)
    np.testing.assert_allclose(
        vm3["v_hat"] - c * vm3["mi"], ms["v_hat"], rtol=0, atol=SUM_ORDER_ATOL
    )
    log_q_terms = c * vm3["mi"].mean(axis=1)  # c (1/B) sum_b sum_j (lambda^{i|j} + lambda^{j|i})
    np.testing.assert_allclose(
        vm3["loss_actor"] + log_q_terms, ms["loss_actor"], rtol=0, atol=SUM_ORDER_ATOL
    )
    np.testing.assert_array_equal(vm3["q_hat"], ms["q_hat"])
    np.testing.assert_array_equal(vm3["loss_q"], ms["loss_q"])
    assert np.all(np.abs(log_q_terms) > 1e-3)  # the removed terms are not negligible


def test_the_policy_gradients_differ_by_exactly_the_term_b_gradient():
    (dims, state, batch, noise, cfg), cfg_sac, sac = _pair(2)
    actor, c = state.params["actor"], cfg.mi_coefficient(dims.n_agents)
    _, g_vm3, aux = actor_loss(actor, state.params["critic"], batch.obs, batch.x, noise, cfg, dims)
    _, g_sac, _ = actor_loss(
        sac.params["actor"], sac.params["critic"], batch.obs, batch.x, noise, cfg_sac, dims
    )
    pol_names = [k for k in actor.names() if k.startswith("policy/")]
    diff = np.concatenate([(g_vm3[k] - g_sac[k]).ravel() for k in pol_names])  # (P_phi,)
    pol_slice = actor.slice_of("policy")

    def term_b(phi_flat):  # -c mean_b sum_j log q_{xi^i}(sg(a^j) | a^i(phi^i)), summed over i
        theta = actor.flat.copy()
        theta[pol_slice] = phi_flat
        a, _, _ = sample_actions(actor.with_flat(theta).group("policy"), batch.obs, noise, cfg)
        lam, _ = log_q_pairs(actor.group("qxi"), batch.obs, a, aux.const.a_sg, cfg.sigma_q)
        return float(-c * lam.sum(axis=1).mean(axis=1).sum())

    dirs = np.random.default_rng(0).standard_normal((N_DIRS, diff.size))
    fd = directional_derivatives(term_b, actor.flat[pol_slice].copy(), dirs)
    analytic = (dirs / np.linalg.norm(dirs, axis=1, keepdims=True)) @ diff
    assert rel_error(analytic, fd) < FD_RTOL
    assert np.linalg.norm(diff) > 1e-4  # term (b) does move the policies


def test_with_a_q_net_blind_to_its_own_action_the_policy_gradients_are_masac():
    (dims, state, batch, noise, cfg), cfg_sac, sac = _pair(3)
    blind = state.params["actor"].copy()
    rows = slice(2 * dims.obs_dim, 2 * dims.obs_dim + dims.act_dim)  # a^i rows of the q_xi input
    blind["qxi/W0"][:, rows] = 0.0  # d mu_xi / d a^i = 0
    _, g_vm3, _ = actor_loss(blind, state.params["critic"], batch.obs, batch.x, noise, cfg, dims)
    _, g_sac, _ = actor_loss(
        sac.params["actor"], sac.params["critic"], batch.obs, batch.x, noise, cfg_sac, dims
    )
    for k in g_sac:
        np.testing.assert_allclose(g_vm3[k], g_sac[k], rtol=0, atol=SUM_ORDER_ATOL, err_msg=k)
    g = as_flat(blind, g_vm3)
    assert np.any(g[blind.slice_of("qxi")] != 0.0)  # xi itself still learns
