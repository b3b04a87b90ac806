"""vm3ac_ref.maddpg: MADDPG's losses, targets, update step, execution and checkpoints.

Evidence used: central finite differences in float64 with random upstream
weights per agent (tests/gradcheck.py, derivations Sec. 5); an independent forward
written as a plain loop over agents and samples (the critic target from the
target networks, the actor loss with the other agents' buffer actions); the
identity of the target update with ``optim.polyak_update``; and a learning
test on the one-shot product game ``r = a^1 a^2`` against the random policy.
What every algorithm of the registry shares (the first Adam step, Polyak's
closed form, determinism, resume, the table:app1 defaults, one update on
every environment) is checked in tests/test_algorithm_contract.py.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests.gradcheck import GRAD_RTOL, grad_rel_error, grad_rel_errors
from tests.product_game import ProductGame
from vm3ac_ref import maddpg as M
from vm3ac_ref.batch import Batch, Dims
from vm3ac_ref.buffer import ReplayBuffer
from vm3ac_ref.config import MADDPGConfig
from vm3ac_ref.envs.adapter import ArrayEnv
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.optim import polyak_update

LOOP_ATOL = 1e-12  # plain loop vs stacked matmul: same products, another summation order
MARGIN_SE = 5.0  # learning test: trained minus random return > 5 standard errors (p ~ 3e-7)
SEEDS = (0, 1, 2)

DIMS = Dims(n_agents=3, obs_dim=4, act_dim=2, x_dim=7)
CFG = MADDPGConfig(hidden=(8, 8), batch_size=6, policy_reg=0.3, gamma=0.9)
NO_NOISE = M.sample_noise(np.random.default_rng(0), CFG.batch_size, DIMS, CFG)  # empty, D-117


def random_batch(rng: np.random.Generator, dims: Dims, B: int, dtype=np.float64) -> Batch:
    """A batch of random transitions, some terminated, actions inside (-1, 1)."""
    N, O, A, X = dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim
    return Batch(
        x=rng.normal(size=(B, X)).astype(dtype),
        obs=rng.normal(size=(N, B, O)).astype(dtype),
        actions=rng.uniform(-0.99, 0.99, size=(N, B, A)).astype(dtype),
        rewards=rng.normal(size=(N, B)).astype(dtype),
        x_next=rng.normal(size=(B, X)).astype(dtype),
        obs_next=rng.normal(size=(N, B, O)).astype(dtype),
        terminated=(rng.random(B) < 0.4).astype(dtype),
    )


def perturbed(params: FlatParams, rng: np.random.Generator, scale: float = 0.1) -> FlatParams:
    """A copy of ``params`` with Gaussian noise added (targets that differ from the online nets)."""
    return params.with_flat(params.flat + scale * rng.normal(size=params.flat.shape))


def state_with_distinct_targets(seed: int, cfg=CFG, dims=DIMS):
    """An initial state whose targets differ from the online networks, and a batch."""
    rng = np.random.default_rng(seed)
    state = M.init_state(rng, dims, cfg)
    state = dataclasses.replace(state, target=perturbed(state.target, rng))
    return state, random_batch(rng, dims, cfg.batch_size)


def mlp_loop(params, k: int, v: np.ndarray) -> np.ndarray:
    """Network ``k`` of a stack on one input vector, written as a plain loop over layers."""
    n_layers = len(params) // 2
    h = v
    for layer in range(n_layers):
        h = h @ params[f"W{layer}"][k] + params[f"b{layer}"][k, 0]
        if layer < n_layers - 1:
            h = np.maximum(h, 0.0)
    return h


def copies(group: dict) -> dict:
    """Independent copies of a group of views (so finite differences never write a buffer)."""
    return {k: v.copy() for k, v in group.items()}


# ------------------------------------------------------------------- config
@pytest.mark.parametrize(
    "field, value",
    [
        ("algo", "vm3ac"),
        ("explore_sigma", -0.1),
        ("policy_reg", -1.0),
    ],
)
def test_config_rejects_bad_values_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        MADDPGConfig(**{field: value})


def test_config_has_no_latent():
    """The table:app1 defaults are checked for every algorithm in test_algorithm_contract.py."""
    cfg = MADDPGConfig()
    assert cfg.latent_dim == 0 and not M.LATENT_PER_EPISODE


# ---------------------------------------------------------- critic target
@pytest.mark.parametrize("seed", SEEDS)
def test_critic_target_equals_a_plain_loop_over_the_target_networks(seed):
    state, batch = state_with_distinct_targets(seed)
    y = M.critic_target(state.target, batch, CFG, DIMS)  # (N, B)
    pol, q = state.target.group("policy"), state.target.group("q")
    N, B = DIMS.n_agents, CFG.batch_size
    expected = np.empty((N, B))
    for b in range(B):
        a_next = [np.tanh(mlp_loop(pol, j, batch.obs_next[j, b])) for j in range(N)]
        inp = np.concatenate([batch.x_next[b], *a_next])
        for i in range(N):
            q_next = mlp_loop(q, i, inp)[0]
            expected[i, b] = batch.rewards[i, b] + CFG.gamma * (1 - batch.terminated[b]) * q_next
    assert np.allclose(y, expected, rtol=0, atol=LOOP_ATOL)


def test_critic_target_depends_on_the_target_networks_only():
    state, batch = state_with_distinct_targets(3)
    _, losses = M.compute_gradients(state, batch, NO_NOISE, CFG, DIMS)
    rng = np.random.default_rng(4)
    moved_online = dataclasses.replace(
        state,
        params={k: perturbed(p, rng, 1.0) for k, p in state.params.items()},
    )
    _, losses_online = M.compute_gradients(moved_online, batch, NO_NOISE, CFG, DIMS)
    assert np.array_equal(losses_online["y"], losses["y"])
    moved_target = dataclasses.replace(state, target=perturbed(state.target, rng, 1.0))
    _, losses_target = M.compute_gradients(moved_target, batch, NO_NOISE, CFG, DIMS)
    assert not np.allclose(losses_target["y"], losses["y"])  # the check can fail


# ----------------------------------------------------------- finite differences
@pytest.mark.parametrize("seed", SEEDS)
def test_critic_loss_gradient_matches_central_differences(seed):
    state, batch = state_with_distinct_targets(seed)
    y = M.critic_target(state.target, batch, CFG, DIMS)
    w = np.random.default_rng(seed + 10).uniform(0.5, 2.0, DIMS.n_agents)  # per-agent upstream
    q0 = copies(state.params["critic"].group("q"))
    _, grads = M.critic_loss(q0, batch, y)
    weighted = {k: g * w[:, None, None] for k, g in grads.items()}

    def f(q):
        return float(w @ M.critic_loss(q, batch, y)[0])

    errors = grad_rel_errors(f, q0, weighted)
    assert max(errors.values()) < GRAD_RTOL, errors


@pytest.mark.parametrize("seed", SEEDS)
def test_actor_loss_gradient_matches_central_differences(seed):
    state, batch = state_with_distinct_targets(seed)
    w = np.random.default_rng(seed + 20).uniform(0.5, 2.0, DIMS.n_agents)
    pol0 = copies(state.params["actor"].group("policy"))
    q0 = copies(state.params["critic"].group("q"))
    _, grads, _ = M.actor_loss(pol0, q0, batch, CFG, DIMS)
    weighted = {k: g * w[:, None, None] for k, g in grads.items()}

    def f(pol):
        return float(w @ M.actor_loss(pol, q0, batch, CFG, DIMS)[0])

    errors = grad_rel_errors(f, pol0, weighted)
    assert max(errors.values()) < GRAD_RTOL, errors


@pytest.mark.parametrize("seed", SEEDS)
def test_actor_loss_equals_a_plain_loop_with_the_other_agents_buffer_actions(seed):
    state, batch = state_with_distinct_targets(seed)
    pol, q = state.params["actor"].group("policy"), state.params["critic"].group("q")
    loss, _, _ = M.actor_loss(pol, q, batch, CFG, DIMS)
    N, B, A = DIMS.n_agents, CFG.batch_size, DIMS.act_dim
    expected = np.zeros(N)
    for i in range(N):
        for b in range(B):
            pre = mlp_loop(pol, i, batch.obs[i, b])
            acts = [batch.actions[j, b] for j in range(N)]
            acts[i] = np.tanh(pre)
            q_ib = mlp_loop(q, i, np.concatenate([batch.x[b], *acts]))[0]
            expected[i] += (-q_ib + CFG.policy_reg * np.sum(pre * pre) / A) / B
    assert np.allclose(loss, expected, rtol=0, atol=LOOP_ATOL)


def test_an_agents_actor_loss_ignores_the_other_agents_policies():
    """MADDPG's actor step uses the buffer actions a^j, not mu^j(o^j) (D-113)."""
    state, batch = state_with_distinct_targets(5)
    pol, q = copies(state.params["actor"].group("policy")), state.params["critic"].group("q")
    loss, _, _ = M.actor_loss(pol, q, batch, CFG, DIMS)
    moved = {k: v.copy() for k, v in pol.items()}
    for v in moved.values():
        v[1:] += 0.5  # every agent but agent 0
    loss_moved, _, _ = M.actor_loss(moved, q, batch, CFG, DIMS)
    assert loss_moved[0] == loss[0]
    assert not np.allclose(loss_moved[1:], loss[1:])


# -------------------------------------------- nothing reaches the critics in the actor step
def test_critic_gradient_is_the_critic_loss_gradient_alone():
    """grads["critic"] = d L_Q / d theta; adding the actor loss (which depends on theta) differs."""
    state, batch = state_with_distinct_targets(6)
    grads, _ = M.compute_gradients(state, batch, NO_NOISE, CFG, DIMS)
    critic = state.params["critic"]
    y = M.critic_target(state.target, batch, CFG, DIMS)
    pol = state.params["actor"].group("policy")

    def critic_only(flat):
        return float(np.sum(M.critic_loss(critic.with_flat(flat).group("q"), batch, y)[0]))

    def with_actor(flat):
        q = critic.with_flat(flat).group("q")
        return critic_only(flat) + float(np.sum(M.actor_loss(pol, q, batch, CFG, DIMS)[0]))

    rng = np.random.default_rng(0)
    g = grads["critic"].flat
    assert grad_rel_error(critic_only, critic.flat.copy(), g, rng) < GRAD_RTOL
    assert grad_rel_error(with_actor, critic.flat.copy(), g, rng) > 1e-3  # the control fails


def test_the_critic_update_does_not_depend_on_the_actor():
    state, batch = state_with_distinct_targets(7)
    noise = M.sample_noise(np.random.default_rng(0), CFG.batch_size, DIMS, CFG)
    new, _ = M.update_step(state, batch, noise, CFG, DIMS)
    moved = dataclasses.replace(
        state,
        params=state.params
        | {"actor": perturbed(state.params["actor"], np.random.default_rng(1), 1.0)},
    )
    new_moved, _ = M.update_step(moved, batch, noise, CFG, DIMS)
    assert np.array_equal(new_moved.params["critic"].flat, new.params["critic"].flat)
    assert np.array_equal(new_moved.adam["critic"].v, new.adam["critic"].v)


# ------------------------------------------------------------- the step itself
def test_polyak_targets_is_polyak_update_of_both_buffers_in_one_op():
    """Both targets (mu' then Q') follow the concatenated online buffers (D-110)."""
    cfg = dataclasses.replace(CFG, target_update="per_episode")
    state, batch = state_with_distinct_targets(9, cfg)
    noise = M.sample_noise(np.random.default_rng(0), cfg.batch_size, DIMS, cfg)
    new, _ = M.update_step(state, batch, noise, cfg, DIMS)
    source = np.concatenate([new.params["actor"].flat, new.params["critic"].flat])
    assert np.array_equal(
        M.polyak_targets(new, cfg).target.flat, polyak_update(new.target.flat, source, cfg.tau)
    )


def test_target_names_follow_the_online_buffers():
    state = M.init_state(np.random.default_rng(0), DIMS, CFG)
    online = state.params["actor"].names() + state.params["critic"].names()
    assert state.target.names() == online
    assert np.array_equal(
        state.target.flat,
        np.concatenate([state.params["actor"].flat, state.params["critic"].flat]),
    )


def test_update_step_rejects_bad_inputs():
    state, batch = state_with_distinct_targets(11)
    noise = M.sample_noise(np.random.default_rng(0), CFG.batch_size, DIMS, CFG)
    bad_actions = dataclasses.replace(batch, actions=batch.actions * 3.0)
    with pytest.raises(ValueError, match="actions"):
        M.update_step(state, bad_actions, noise, CFG, DIMS)
    nonempty = dataclasses.replace(noise, eps=np.zeros((3, CFG.batch_size, 2)))
    with pytest.raises(ValueError, match=r"noise\.eps"):
        M.update_step(state, batch, nonempty, CFG, DIMS)


# ------------------------------------------------------------------- noise, actions
def test_sample_noise_draws_nothing():
    rng = np.random.default_rng(3)
    before = rng.bit_generator.state
    noise = M.sample_noise(rng, 5, DIMS, CFG)
    assert rng.bit_generator.state == before
    assert noise.z.shape == (5, 0) and noise.eps.shape == (3, 5, 0)


def test_policy_act_is_the_clipped_noisy_deterministic_policy():
    rng = np.random.default_rng(12)
    state = M.init_state(rng, DIMS, CFG)
    obs = rng.normal(size=(3, 9, 4))
    eps = 8.0 * rng.normal(size=(3, 9, 2))  # large, so clipping is exercised
    z = np.zeros((9, 0))
    pol = state.params["actor"].group("policy")
    mu = np.array([[np.tanh(mlp_loop(pol, i, obs[i, b])) for b in range(9)] for i in range(3)])
    mean = M.policy_act(state.params["actor"], obs, z, eps, CFG, DIMS, mean=True)
    assert np.allclose(mean, mu, rtol=0, atol=LOOP_ATOL)
    act = M.policy_act(state.params["actor"], obs, z, eps, CFG, DIMS)
    assert np.allclose(act, np.clip(mu + CFG.explore_sigma * eps, -1, 1), rtol=0, atol=LOOP_ATOL)
    assert np.any(np.abs(act) == 1.0) and np.all(np.abs(act) <= 1.0)
    with pytest.raises(ValueError, match="z"):
        M.policy_act(state.params["actor"], obs, np.zeros((9, 2)), eps, CFG, DIMS)
    with pytest.raises(ValueError, match="obs"):
        M.policy_act(state.params["actor"], obs[:2], z, eps, CFG, DIMS)


# ---------------------------------------------------------------- learning is real
def product_game_returns(cfg, steps: int, warmup: int, episodes: int, seed: int = 0):
    """Train on the one-shot product game with a minimal collection loop; evaluate mu.

    Collection: uniform actions for ``warmup`` steps, then ``policy_act``
    with Gaussian exploration; one update per step after warm-up.  Returns
    the evaluation rewards of the deterministic policy (``mean=True``, D-116).
    """
    env = ArrayEnv(ProductGame(n_agents=2))
    obs, x = env.reset(seed=0)
    dims = Dims(n_agents=2, obs_dim=obs.shape[1], act_dim=1, x_dim=x.shape[0])
    rng = np.random.default_rng(seed)
    state = M.init_state(rng, dims, cfg)
    buffer = ReplayBuffer(steps, dims, cfg.dtype)
    z = np.zeros((1, 0))
    for t in range(steps):
        obs, x = env.reset(seed=t)
        if t < warmup:
            a = rng.uniform(-1.0, 1.0, size=(2, 1))
        else:
            eps = rng.standard_normal((2, 1, 1))
            a = M.policy_act(state.params["actor"], obs[:, None], z, eps, cfg, dims)[:, 0]
        res = env.step(a)
        buffer.add(x, obs, a, res.rewards, res.x, res.obs, res.terminated, res.truncated)
        if t >= warmup:
            batch = buffer.sample(rng, cfg.batch_size)
            state, _ = M.update_step(
                state, batch, M.sample_noise(rng, cfg.batch_size, dims, cfg), cfg, dims
            )
    obs, _ = env.reset(seed=0)
    mu = M.policy_act(state.params["actor"], obs[:, None], z, np.zeros((2, 1, 1)), cfg, dims, True)
    return np.full(episodes, float(np.prod(mu[:, 0, 0])))  # deterministic policy, one state


def test_trained_maddpg_beats_the_random_policy_on_the_product_game():
    cfg = MADDPGConfig(hidden=(32, 32), batch_size=64, lr=1e-3)
    episodes = 400
    trained = product_game_returns(cfg, steps=900, warmup=200, episodes=episodes)
    rng = np.random.default_rng(12345)
    random = np.prod(rng.uniform(-1.0, 1.0, size=(episodes, 2)), axis=1)
    se = np.sqrt(np.var(random, ddof=1) / episodes)  # the trained policy is deterministic
    assert trained.mean() - random.mean() > MARGIN_SE * se
    assert trained.mean() > 0.5  # far above the random policy's E[r] = 0
