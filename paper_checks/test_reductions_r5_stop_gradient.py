"""R5 (Sec. 4.1, eq:qxiiij, derivations Sec. 6 and G7): the gradient flows only through term (b).

"We propagate the gradient only through the term (b)": term (a)
``lambda^{i|j} = log q_xi^j(a^i | a^j, o^j, o^i)`` (agent j's net, erratum
E11) is a constant of agent i's actor loss.  Claims checked: deleting term
(a) from L^i changes the value by exactly ``c (1/B) sum_b sum_j lambda^{i|j}``
and leaves the gradient bitwise unchanged; and the stop is not vacuous --
term (a) made live has a gradient in phi^i (finite differences).
"""

from __future__ import annotations

import numpy as np

from tests.gradcheck import N_DIRS, directional_derivatives
from tests.test_losses import cfg_small, make_problem
from vm3ac_ref.information import log_q_pairs, term_a
from vm3ac_ref.losses import ActorConstants, actor_loss, sample_actions

SUM_ORDER_ATOL = 1e-12  # the same terms added in another order (float64)


def _actor(seed: int):
    cfg = cfg_small(algo="vm3ac", beta=0.5)
    dims, state, batch, noise = make_problem(cfg, seed)
    actor, critic = state.params["actor"], state.params["critic"]
    loss, grads, aux = actor_loss(actor, critic, batch.obs, batch.x, noise, cfg, dims)
    return cfg, dims, state, batch, noise, loss, grads, aux


def test_deleting_term_a_changes_the_actor_loss_value_by_c_times_term_a():
    cfg, dims, state, batch, noise, loss, _, aux = _actor(1)
    deleted = ActorConstants(aux.const.a_sg, np.zeros_like(aux.const.lam_a))
    loss_del, _, _ = actor_loss(
        *state.params.values(), batch.obs, batch.x, noise, cfg, dims, deleted
    )
    c = cfg.mi_coefficient(dims.n_agents)
    expected = c * aux.const.lam_a.sum(axis=1).mean(axis=1)  # (N,)
    np.testing.assert_allclose(loss_del - loss, expected, rtol=0, atol=SUM_ORDER_ATOL)
    assert np.all(np.abs(expected) > 1e-3)


def test_deleting_term_a_leaves_the_actor_gradient_bitwise_unchanged():
    cfg, dims, state, batch, noise, _, grads, aux = _actor(2)
    deleted = ActorConstants(aux.const.a_sg, np.zeros_like(aux.const.lam_a))
    _, grads_del, _ = actor_loss(
        *state.params.values(), batch.obs, batch.x, noise, cfg, dims, deleted
    )
    for k in grads:
        np.testing.assert_array_equal(grads_del[k], grads[k])


def test_term_a_has_a_gradient_in_the_own_policy_that_the_loss_stops():
    cfg, _dims, state, batch, noise, _, _, aux = _actor(3)
    actor = state.params["actor"]
    pol = actor.slice_of("policy")

    def live_term_a(phi):
        theta = actor.flat.copy()
        theta[pol] = phi
        a, _, _ = sample_actions(actor.with_flat(theta).group("policy"), batch.obs, noise, cfg)
        lam, _ = log_q_pairs(actor.group("qxi"), batch.obs, aux.const.a_sg, a, cfg.sigma_q)
        return float(term_a(lam).sum())

    dirs = np.random.default_rng(0).standard_normal((N_DIRS, pol.stop - pol.start))
    fd = directional_derivatives(live_term_a, actor.flat[pol].copy(), dirs)
    assert np.linalg.norm(fd) > 1e-3
