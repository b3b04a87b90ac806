"""The step records (vm3ac_ref.records) hold what the update computed, checked by re-evaluation.

Evidence used: every recorded intermediate is recomputed here from the
state and the batch with the plain validated MLP (``tests/mlp_oracle.py``) and the
distributions' primitives, independently of the losses' cached passes; the
recorded losses are the losses the update reports; and ``record[name]``
reads the same array as the attribute.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests.mlp_oracle import mlp_forward
from tests.test_losses import cfg_small, make_problem
from vm3ac_ref import maddpg, maven
from vm3ac_ref.batch import Dims
from vm3ac_ref.config import MADDPGConfig, MAVENConfig
from vm3ac_ref.distributions import clamp_log_std
from vm3ac_ref.networks import joint_actions, partner_index, qxi_input
from vm3ac_ref.records import MADDPGRecord, MAVENRecord, StepRecord
from vm3ac_ref.update import compute_gradients, update_step

RTOL, ATOL = 1e-12, 1e-13  # the same products, the plain MLP's own order of operations
DIMS = Dims(n_agents=3, obs_dim=4, act_dim=2, x_dim=7)


def close(got, want):
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=ATOL)


def heads(policy, inp, cfg):
    """``m, l`` of the policy at ``inp`` with the plain MLP and the D-05 clamp."""
    out, _ = mlp_forward(policy, inp)
    a_dim = out.shape[-1] // 2
    return out[..., :a_dim], clamp_log_std(out[..., a_dim:], cfg.log_std_min, cfg.log_std_max)[0]


def scalars(params, inp, n):
    """A stack of n scalar heads at a shared ``(B, I)`` input: ``(n, B)``."""
    return mlp_forward(params, np.broadcast_to(inp, (n, *inp.shape)).copy())[0][..., 0]


@pytest.mark.parametrize("estimator", ["conditional", "nce"])
def test_vm3ac_record_holds_the_values_the_step_used(estimator):
    cfg = cfg_small(entropy_estimator=estimator, n_latent_samples=3 if estimator == "nce" else 1)
    dims, state, batch, noise = make_problem(cfg, 3)
    _, rec = compute_gradients(state, batch, noise, cfg, dims)
    assert isinstance(rec, StepRecord)
    actor, critic, n = state.params["actor"], state.params["critic"], dims.n_agents
    z_all = np.concatenate([noise.z[None], noise.z_extra], 0)  # (L, B, Z)
    for k in range(z_all.shape[0]):
        z = np.broadcast_to(z_all[k], (n, *z_all[k].shape))
        mu, ls = heads(actor.group("policy"), np.concatenate([batch.obs, z], -1), cfg)
        close(rec.actor.mu[:, k], mu)
        close(rec.actor.log_std[:, k], ls)
    u = rec.actor.mu[:, 0] + np.exp(rec.actor.log_std[:, 0]) * noise.eps
    close(rec.actor.u, u)
    close(rec.actor.actions, np.tanh(u))
    qxi, _ = mlp_forward(actor.group("qxi"), qxi_input(batch.obs, rec.actor.actions), "tanh")
    close(rec.actor.qxi_mean, qxi.reshape(n, n - 1, *rec.actor.actions.shape[1:]))
    close(rec.v, scalars(critic.group("v"), batch.x, n))
    close(rec.v_bar_next, scalars(state.target.group("v"), batch.x_next, n))
    q_in = np.concatenate([batch.x, joint_actions(batch.actions)], -1)  # (B, X + N A)
    close(rec.q, scalars(critic.group("q"), q_in, 2 * n).reshape(2, n, -1))
    close(rec.q_hat, batch.rewards + cfg.gamma * (1 - batch.terminated) * rec.v_bar_next)
    close(rec.loss_v, 0.5 * np.mean((rec.v - rec.v_hat) ** 2, axis=1))
    close(rec.loss_q, 0.5 * np.mean((rec.q - rec.q_hat) ** 2, axis=2))
    assert rec["log_pi"] is rec.actor.log_pi and rec["mi"] is rec.actor.mi
    with pytest.raises(KeyError):
        rec["nothing"]
    _, info = update_step(state, batch, noise, cfg, dims)
    assert info["loss_q"] == float(np.mean(rec.loss_q))


def test_vm3ac_record_term_b_uses_the_recorded_q_xi_means():
    cfg = cfg_small()
    dims, state, batch, noise = make_problem(cfg, 4)
    _, rec = compute_gradients(state, batch, noise, cfg, dims)
    a, n = rec.actor.actions, dims.n_agents
    tgt = a[partner_index(n)]  # (N, N-1, B, A): the predicted partner actions
    d = a.shape[-1]
    lam = -((tgt - rec.actor.qxi_mean) ** 2).sum(-1) / (2 * cfg.sigma_q**2)
    close(rec.actor.lam, lam - 0.5 * d * np.log(2 * np.pi * cfg.sigma_q**2))


def test_maddpg_record_holds_the_values_the_step_used():
    cfg = MADDPGConfig(hidden=(8, 8), batch_size=6, policy_reg=0.3, gamma=0.9)
    _, state, batch, _ = make_problem(cfg_small(), 5, b=6)  # a batch of DIMS-like sizes
    dims = Dims(3, batch.obs.shape[2], batch.actions.shape[2], batch.x.shape[1])
    state = maddpg.init_state(np.random.default_rng(1), dims, cfg)
    noise = maddpg.sample_noise(np.random.default_rng(0), 6, dims, cfg)
    _, rec = maddpg.compute_gradients(state, batch, noise, cfg, dims)
    assert isinstance(rec, MADDPGRecord)
    tgt, actor, critic = state.target, state.params["actor"], state.params["critic"]
    a_next = np.tanh(mlp_forward(tgt.group("policy"), batch.obs_next)[0])
    close(rec.actions_next, a_next)
    next_in = np.concatenate([batch.x_next, joint_actions(a_next)], -1)
    close(rec.q_next, scalars(tgt.group("q"), next_in, 3))
    close(rec.y, batch.rewards + 0.9 * (1 - batch.terminated) * rec.q_next)
    q_in = np.concatenate([batch.x, joint_actions(batch.actions)], -1)
    close(rec.q, scalars(critic.group("q"), q_in, 3))
    pre = mlp_forward(actor.group("policy"), batch.obs)[0]
    close(rec.pre, pre)
    close(rec.mu, np.tanh(pre))
    assert rec["q_actor"] is rec.q_actor


def test_maven_record_holds_the_values_the_step_used():
    cfg = MAVENConfig(hidden=(8, 8), batch_size=5, n_categories=3)
    rng = np.random.default_rng(6)
    _, _, batch, _ = make_problem(cfg_small(), 6, b=5)
    dims = Dims(3, batch.obs.shape[2], batch.actions.shape[2], batch.x.shape[1])
    batch = maven.with_latent(batch, rng.integers(0, 3, 5))
    state = maven.init_state(np.random.default_rng(2), dims, cfg)
    noise = maven.sample_noise(np.random.default_rng(3), 5, dims, cfg)
    _, rec = maven.compute_gradients(state, batch, noise, cfg, dims)
    assert isinstance(rec, MAVENRecord)
    actor, critic, act = state.params["actor"], state.params["critic"], rec.actor
    z = np.eye(3)[batch.latent]  # (B, K)
    close(act.z, z)
    mu, ls = heads(
        actor.group("policy"), np.concatenate([batch.obs, np.broadcast_to(z, (3, 5, 3))], -1), cfg
    )
    close(act.mu, mu)
    close(act.log_std, ls)
    close(act.actions, np.tanh(mu + np.exp(ls) * noise.eps))
    logits = mlp_forward(
        actor.group("disc"), np.concatenate([batch.x, joint_actions(act.actions)], -1)[None]
    )[0][0]
    logp = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    close(act.disc.log_probs, logp)
    close(act.disc.log_q, logp[np.arange(5), batch.latent])
    close(rec.v, scalars(critic.group("v"), np.concatenate([batch.x, z], -1), 3))
    close(
        rec.v_bar_next, scalars(state.target.group("v"), np.concatenate([batch.x_next, z], -1), 3)
    )
    q_in = np.concatenate([batch.x, joint_actions(batch.actions), z], -1)
    close(rec.q, scalars(critic.group("q"), q_in, 6).reshape(2, 3, -1))
    assert float(rec.loss_mi) == pytest.approx(-np.mean(act.disc.log_q), rel=1e-14)
    assert [f.name for f in dataclasses.fields(rec)][:3] == ["actor", "loss_actor", "loss_mi"]


@pytest.mark.parametrize("algo", ["vm3ac", "maddpg", "maven"])
def test_update_step_recorded_is_update_step_plus_its_record(algo):
    """Same new state (bitwise) and info as update_step; the record is compute_gradients'."""
    from vm3ac_ref import update

    if algo == "vm3ac":
        cfg = cfg_small()
        dims, state, batch, noise = make_problem(cfg, 8)
        mod = update
    else:
        _, _, batch, _ = make_problem(cfg_small(), 8, b=5)
        dims = Dims(3, batch.obs.shape[2], batch.actions.shape[2], batch.x.shape[1])
        mod = maddpg if algo == "maddpg" else maven
        cfg = (MADDPGConfig if algo == "maddpg" else MAVENConfig)(hidden=(8, 8), batch_size=5)
        if algo == "maven":
            batch = maven.with_latent(batch, np.random.default_rng(0).integers(0, 2, 5))
        state = mod.init_state(np.random.default_rng(1), dims, cfg)
        noise = mod.sample_noise(np.random.default_rng(2), 5, dims, cfg)
    new, info = mod.update_step(state, batch, noise, cfg, dims)
    new_r, info_r, rec, grads = mod.update_step_recorded(state, batch, noise, cfg, dims)
    assert info_r == info
    for k in new.params:
        np.testing.assert_array_equal(new_r.params[k].flat, new.params[k].flat)
    np.testing.assert_array_equal(new_r.target.flat, new.target.flat)
    grads2, rec2 = mod.compute_gradients(state, batch, noise, cfg, dims)
    np.testing.assert_array_equal(rec.loss_q, rec2.loss_q)
    assert set(grads) == set(grads2)
    for k in grads:  # the gradients Adam applied
        np.testing.assert_array_equal(grads[k].flat, grads2[k].flat)
