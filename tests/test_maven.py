"""vm3ac_ref.maven: continuous-action MAVEN's losses, latent, update step and checkpoints.

Evidence used: central finite differences in float64 with random upstream
weights (tests/gradcheck.py, derivations Sec. 5) for the discriminator, the actor
objective (with the other agents' actions frozen: the surrogate whose
gradient the code claims), the critics and the latent policy; an
independent forward written as a plain loop over agents and samples for
every loss value and target; exact enumeration over the K latents for the
unbiasedness of REINFORCE; the closed form of the first Adam step (G15) for
the latent policy; multinomial frequencies of the episode latent; and a
learning test on the product game ``r = a^1 a^2`` against the random
policy.  What every algorithm of the registry shares (the first Adam step of
update_step, Polyak's closed form, determinism, resume, the table:app1
defaults, one update on every environment) is checked in
tests/test_algorithm_contract.py.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
from scipy import special

from tests.gradcheck import GRAD_RTOL, grad_rel_error, grad_rel_errors, numerical_grad, rel_error
from tests.product_game import ProductGame
from tests.test_algorithm_contract import random_transitions
from vm3ac_ref import maven as M
from vm3ac_ref.batch import Batch, Dims
from vm3ac_ref.buffer import ReplayBuffer
from vm3ac_ref.config import MAVENConfig
from vm3ac_ref.envs.adapter import ArrayEnv
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.networks import actor_q_input, agent_slice, scalar_forward

LOOP_ATOL = 1e-11  # plain loop vs stacked matmul (and naive vs stable log(1 - a^2) at |u| < 5)
ADAM_RTOL = 1e-9  # G15: first Adam step = -lr g / (|g| + eps), float64 rounding only
LOG_SOFTMAX_ATOL = 1e-12  # against scipy.special.log_softmax, float64 rounding only
FREQ_SIGMAS = 5.0  # multinomial frequencies within 5 standard errors (a fixed seed: no flakes)
MARGIN_SE = 5.0  # learning test: trained minus random return > 5 standard errors (p ~ 3e-7)
SEEDS = (0, 1, 2)
HALF_LOG_2PI = 0.5 * np.log(2.0 * np.pi)

DIMS = Dims(n_agents=3, obs_dim=4, act_dim=2, x_dim=7)
CFG = MAVENConfig(
    hidden=(8, 8),
    batch_size=6,
    beta=0.3,
    n_categories=3,
    mi_weight=0.7,
    gamma=0.9,
    latent_policy="learned",
    latent_entropy=0.2,
)


def random_batch(rng: np.random.Generator, dims: Dims, B: int, K: int) -> M.MAVENBatch:
    """Random transitions with episode latents in [0, K), some terminated, actions in (-1, 1)."""
    return M.with_latent(random_transitions(rng, dims, B), rng.integers(0, K, size=B))


def perturbed(params: FlatParams, rng: np.random.Generator, scale: float = 0.1) -> FlatParams:
    return params.with_flat(params.flat + scale * rng.normal(size=params.flat.shape))


def setup(seed: int, cfg=CFG, dims=DIMS):
    """An initial state whose target differs from V, a batch and the step's noise."""
    rng = np.random.default_rng(seed)
    state = M.init_state(rng, dims, cfg)
    state = dataclasses.replace(state, target=perturbed(state.target, rng))
    batch = random_batch(rng, dims, cfg.batch_size, cfg.n_categories)
    return state, batch, M.sample_noise(rng, cfg.batch_size, dims, cfg)


def mlp_loop(params, k: int, v: np.ndarray) -> np.ndarray:
    """Network ``k`` of a stack on one input vector, a plain loop over layers."""
    n_layers = len(params) // 2
    h = v
    for layer in range(n_layers):
        h = h @ params[f"W{layer}"][k] + params[f"b{layer}"][k, 0]
        if layer < n_layers - 1:
            h = np.maximum(h, 0.0)
    return h


def copies(group: dict) -> dict:
    return {k: v.copy() for k, v in group.items()}


def loop_forward(state, batch, noise, cfg=CFG, dims=DIMS) -> dict:
    """Every quantity of one step by plain loops over samples and agents (independent oracle)."""
    N, A, K, B = dims.n_agents, dims.act_dim, cfg.n_categories, batch.x.shape[0]
    actor, critic = state.params["actor"], state.params["critic"]
    pol, disc, q = actor.group("policy"), actor.group("disc"), critic.group("q")
    v_bar = state.target.group("v")
    out = {k: np.zeros((N, B)) for k in ("log_pi", "q1", "q2", "q_hat")}
    out["ce"] = np.zeros(B)
    lo, hi = cfg.log_std_min, cfg.log_std_max
    for b in range(B):
        zo = np.eye(K)[batch.latent[b]]
        acts = []
        for i in range(N):
            head = mlp_loop(pol, i, np.concatenate([batch.obs[i, b], zo]))
            ls = lo + 0.5 * (hi - lo) * (np.tanh(head[A:]) + 1.0)
            e = noise.eps[i, b]
            a = np.tanh(head[:A] + np.exp(ls) * e)
            acts.append(a)
            out["log_pi"][i, b] = np.sum(-0.5 * e * e - ls - HALF_LOG_2PI - np.log(1.0 - a * a))
        q_in = np.concatenate([batch.x[b], *acts, zo])
        for i in range(N):
            out["q1"][i, b] = mlp_loop(q, i, q_in)[0]
            out["q2"][i, b] = mlp_loop(q, N + i, q_in)[0]
            v_next = mlp_loop(v_bar, i, np.concatenate([batch.x_next[b], zo]))[0]
            r, d = batch.rewards[i, b], batch.terminated[b]
            out["q_hat"][i, b] = r + cfg.gamma * (1.0 - d) * v_next
        logits = mlp_loop(disc, 0, np.concatenate([batch.x[b], *acts]))
        out["ce"][b] = -(logits[batch.latent[b]] - np.log(np.sum(np.exp(logits))))
    out["loss_actor"] = (-out["q1"] + cfg.beta * out["log_pi"]).mean(axis=1)
    out["v_hat"] = np.minimum(out["q1"], out["q2"]) - cfg.beta * out["log_pi"]
    return out


# ------------------------------------------------------------------- config
@pytest.mark.parametrize(
    "field, value",
    [
        ("algo", "maddpg"),
        ("n_categories", 1),
        ("mi_weight", -1.0),
        ("beta", -0.1),
        ("latent_policy", "bandit"),
        ("latent_entropy", -0.5),
    ],
)
def test_config_rejects_bad_values_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        MAVENConfig(**{field: value})


def test_config_defaults():
    """MAVEN's own defaults; the shared ones are in test_algorithm_contract.py."""
    cfg = MAVENConfig()
    assert (cfg.n_categories, cfg.mi_weight, cfg.latent_policy) == (2, 1.0, "uniform")
    assert cfg.latent_dim == 2 and M.LATENT_PER_EPISODE


# ---------------------------------------------------------- stable helpers
def test_log_softmax_matches_scipy_at_extreme_logits():
    logits = np.array([[0.0, 1.0, 2.0], [1e4, -1e4, 0.0], [-800.0, -801.0, -1e5], [7e307, 0, 1]])
    ours = M.log_softmax(logits)
    assert np.all(np.isfinite(ours[:, 0]))
    assert np.allclose(ours, special.log_softmax(logits, axis=-1), rtol=0, atol=LOG_SOFTMAX_ATOL)
    assert np.allclose(special.logsumexp(ours, axis=-1), 0.0, atol=LOG_SOFTMAX_ATOL)


def test_latent_input_is_one_hot_and_rejects_bad_latents():
    assert np.array_equal(M.latent_input(np.array([2, 0]), CFG), np.eye(3)[[2, 0]])
    with pytest.raises(ValueError, match="latent"):
        M.latent_input(np.array([3]), CFG)
    with pytest.raises(ValueError, match="latent"):
        M.latent_input(np.array([0.0]), CFG)


# ------------------------------------------------- loss values against a plain loop
@pytest.mark.parametrize("seed", SEEDS)
def test_every_loss_value_and_target_equals_a_plain_loop(seed):
    state, batch, noise = setup(seed)
    _, losses = M.compute_gradients(state, batch, noise, CFG, DIMS)
    ref = loop_forward(state, batch, noise)
    for ours, theirs in [
        (losses["log_pi"], ref["log_pi"]),
        (losses["loss_actor"], ref["loss_actor"]),
        (losses["v_hat"], ref["v_hat"]),
        (losses["q_hat"], ref["q_hat"]),
        (losses["log_q"], -ref["ce"]),
        (losses["loss_mi"], ref["ce"].mean()),
    ]:
        assert np.allclose(ours, theirs, rtol=0, atol=LOOP_ATOL)


def test_critic_target_depends_on_the_target_value_nets_only():
    state, batch, noise = setup(3)
    _, losses = M.compute_gradients(state, batch, noise, CFG, DIMS)
    rng = np.random.default_rng(4)
    online = dataclasses.replace(
        state, params={k: perturbed(p, rng, 1.0) for k, p in state.params.items()}
    )
    assert np.array_equal(
        M.compute_gradients(online, batch, noise, CFG, DIMS)[1]["q_hat"], losses["q_hat"]
    )
    moved = dataclasses.replace(state, target=perturbed(state.target, rng, 1.0))
    assert not np.allclose(
        M.compute_gradients(moved, batch, noise, CFG, DIMS)[1]["q_hat"], losses["q_hat"]
    )


# ------------------------------------------------------ finite differences
@pytest.mark.parametrize("seed", SEEDS)
def test_discriminator_gradients_match_central_differences(seed):
    state, batch, _ = setup(seed)
    rng = np.random.default_rng(seed + 30)
    a = rng.uniform(-0.9, 0.9, size=(3, 6, 2))
    disc = copies(state.params["actor"].group("disc"))
    w = 0.7
    _, grads, d_a, _ = M.discriminator_loss(disc, batch.x, a, batch.latent, w)

    def f_disc(p):
        return w * M.discriminator_loss(p, batch.x, a, batch.latent, w)[0]

    errors = grad_rel_errors(f_disc, disc, grads)
    assert max(errors.values()) < GRAD_RTOL, errors

    def f_a(act):
        return w * M.discriminator_loss(disc, batch.x, act, batch.latent, w)[0]

    assert rel_error(d_a, numerical_grad(f_a, a)) < GRAD_RTOL


def actor_surrogate(state, batch, noise, a_frozen, cfg=CFG, dims=DIMS):
    """The objective the actor gradient claims: sum_i L^i(phi^i; sg(a~^{-i})) + lambda L_MI."""
    q = state.params["critic"].group("q")
    z_in = M.latent_input(batch.latent, cfg)
    N = dims.n_agents

    def f(arrays):
        pol = {k[len("policy/") :]: v for k, v in arrays.items() if k.startswith("policy/")}
        disc = {k[len("disc/") :]: v for k, v in arrays.items() if k.startswith("disc/")}
        a, log_pi, _ = M.sample_actions(pol, batch.obs, z_in, noise.eps, cfg)
        joint = actor_q_input(batch.x, batch.obs, a, a_frozen, True)
        inp = np.concatenate([joint, np.broadcast_to(z_in, (N, *z_in.shape))], axis=-1)
        q1, _ = scalar_forward(agent_slice(q, slice(0, N)), inp)
        loss_pi = (-q1 + cfg.beta * log_pi).mean(axis=1)
        ce = M.discriminator_loss(disc, batch.x, a, batch.latent, 1.0)[0]
        return float(np.sum(loss_pi) + cfg.mi_weight * ce)

    return f


@pytest.mark.parametrize("seed", SEEDS)
def test_actor_gradient_matches_central_differences_of_the_surrogate(seed):
    state, batch, noise = setup(seed)
    actor = state.params["actor"]
    _, _, grads, aux = M.actor_loss(actor, state.params["critic"], batch, noise.eps, CFG, DIMS)
    arrays = {k: actor[k].copy() for k in actor.names()}
    f = actor_surrogate(state, batch, noise, aux[0].copy())
    errors = grad_rel_errors(f, arrays, grads, rng=np.random.default_rng(seed))
    assert max(errors.values()) < GRAD_RTOL, errors


def critic_weights(seed: int, dims=DIMS):
    """Random upstream weights of L_V (per agent) and L_Q (per critic k and agent)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(0.5, 2.0, dims.n_agents), rng.uniform(0.5, 2.0, (2, dims.n_agents))


@pytest.mark.parametrize("seed", SEEDS)
def test_critic_gradients_match_central_differences_with_targets_held_constant(seed):
    state, batch, noise = setup(seed)
    actor, critic = state.params["actor"], state.params["critic"]
    aux = M.actor_loss(actor, critic, batch, noise.eps, CFG, DIMS)[3]  # the snapshot's a~, Q's
    w_v, w_q = critic_weights(seed + 40)
    _, _, grads, _, _ = M.critic_losses(critic, state.target, batch, aux, CFG, DIMS)
    scale = {"v": w_v, "q": w_q.reshape(-1)}  # v/* stack index i; q/* index (k-1) N + i
    weighted = {k: g * scale[k.split("/")[0]][:, None, None] for k, g in grads.items()}
    arrays = {k: critic[k].copy() for k in critic.names()}

    def f(params):
        buf = FlatParams.from_arrays({k: params[k] for k in critic.names()})
        loss_v, loss_q, _, _, _ = M.critic_losses(buf, state.target, batch, aux, CFG, DIMS)
        return float(w_v @ loss_v + np.sum(w_q * loss_q))

    errors = grad_rel_errors(f, arrays, weighted, rng=np.random.default_rng(seed))
    assert max(errors.values()) < GRAD_RTOL, errors


@pytest.mark.parametrize("seed", SEEDS)
def test_latent_policy_gradient_matches_central_differences(seed):
    state, _, _ = setup(seed)
    rng = np.random.default_rng(seed + 50)
    x0, z = rng.normal(size=(4, 7)), rng.integers(0, 3, size=4)
    R = rng.normal(scale=3.0, size=4)
    zpol = copies(state.params["latent"].group("zpol"))
    _, grads, _, _ = M.latent_policy_loss(zpol, x0, z, R, CFG.latent_entropy)

    def f(p):
        return M.latent_policy_loss(p, x0, z, R, CFG.latent_entropy)[0]

    errors = grad_rel_errors(f, zpol, grads)
    assert max(errors.values()) < GRAD_RTOL, errors


def test_reinforce_is_unbiased_by_exact_enumeration_over_the_latents():
    """sum_k p(k) grad L(z = k, R_k) = grad [ -sum_k p(k) R_k - eta H(p) ] (one episode)."""
    state, _, _ = setup(6)
    rng = np.random.default_rng(60)
    x0, R = rng.normal(size=(1, 7)), rng.normal(scale=2.0, size=3)
    zpol = copies(state.params["latent"].group("zpol"))
    probs, _ = M.latent_probs(state.params, x0, CFG)
    expected = {}
    for k in range(3):
        _, g, _, _ = M.latent_policy_loss(zpol, x0, np.array([k]), R[k : k + 1], CFG.latent_entropy)
        for name, v in g.items():
            expected[name] = expected.get(name, 0.0) + probs[0, k] * v

    def objective(p):
        logits = np.array([mlp_loop(p, 0, x0[0])])
        logp = special.log_softmax(logits, axis=-1)[0]
        return float(-np.exp(logp) @ R + CFG.latent_entropy * np.exp(logp) @ logp)

    errors = grad_rel_errors(objective, zpol, expected)
    assert max(errors.values()) < GRAD_RTOL, errors


# --------------------------------------- nothing reaches the critics in the actor step
def test_critic_gradient_is_the_critic_losses_gradient_alone():
    state, batch, noise = setup(7)
    grads, _ = M.compute_gradients(state, batch, noise, CFG, DIMS)
    actor, critic = state.params["actor"], state.params["critic"]
    aux = M.actor_loss(actor, critic, batch, noise.eps, CFG, DIMS)[3]

    def critic_only(flat):
        buf = critic.with_flat(flat)
        loss_v, loss_q, _, _, _ = M.critic_losses(buf, state.target, batch, aux, CFG, DIMS)
        return float(np.sum(loss_v) + np.sum(loss_q))

    def with_actor(flat):
        loss_pi = M.actor_loss(actor, critic.with_flat(flat), batch, noise.eps, CFG, DIMS)[0]
        return critic_only(flat) + float(np.sum(loss_pi))

    rng = np.random.default_rng(0)
    g = grads["critic"].flat
    assert grad_rel_error(critic_only, critic.flat.copy(), g, rng) < GRAD_RTOL
    assert grad_rel_error(with_actor, critic.flat.copy(), g, rng) > 1e-3  # the control fails


def test_the_discriminator_learns_only_through_the_mi_term():
    cfg = dataclasses.replace(CFG, mi_weight=0.0)
    state, batch, noise = setup(8, cfg)
    grads, _ = M.compute_gradients(state, batch, noise, cfg, DIMS)
    assert np.all(grads["actor"].flat[grads["actor"].slice_of("disc")] == 0.0)
    grads_mi, _ = M.compute_gradients(state, batch, noise, CFG, DIMS)
    assert np.any(grads_mi["actor"].flat[grads_mi["actor"].slice_of("disc")] != 0.0)


# ------------------------------------------------------------- the step itself
def test_update_step_rejects_bad_batches():
    state, batch, noise = setup(11)
    plain = Batch(**{k: getattr(batch, k) for k in Batch.__dataclass_fields__})
    with pytest.raises(ValueError, match="MAVENBatch"):
        M.update_step(state, plain, noise, CFG, DIMS)
    with pytest.raises(ValueError, match="latent"):
        M.update_step(state, dataclasses.replace(batch, latent=batch.latent + 3), noise, CFG, DIMS)
    with pytest.raises(ValueError, match="latent"):
        M.update_step(state, dataclasses.replace(batch, latent=batch.latent[:2]), noise, CFG, DIMS)


# ------------------------------------------------------------ the episode latent
def test_uniform_episode_latent_inverts_one_uniform_draw():
    cfg = dataclasses.replace(CFG, latent_policy="uniform", n_categories=4)
    state = M.init_state(np.random.default_rng(0), DIMS, cfg)
    assert "latent" not in state.params
    x0 = np.zeros(7)
    rng, twin = np.random.default_rng(5), np.random.default_rng(5)
    for _ in range(50):
        assert M.episode_latent(rng, state.params, x0, cfg, DIMS) == int(4 * twin.random())


def test_learned_episode_latent_has_the_frequencies_of_the_latent_policy():
    state, _, _ = setup(13)
    x0 = np.random.default_rng(1).normal(size=7)
    zpol = state.params["latent"].group("zpol")
    logits = mlp_loop(zpol, 0, x0)
    p = np.exp(logits - special.logsumexp(logits))  # oracle: a plain-loop softmax
    probs, _ = M.latent_probs(state.params, x0[None], CFG)
    assert np.allclose(probs[0], p, rtol=0, atol=LOOP_ATOL)
    n = 3000
    rng = np.random.default_rng(2)
    draws = np.array([M.episode_latent(rng, state.params, x0, CFG, DIMS) for _ in range(n)])
    freq = np.bincount(draws, minlength=3) / n
    assert np.all(np.abs(freq - p) < FREQ_SIGMAS * np.sqrt(p * (1 - p) / n))


def test_on_episode_end_is_one_adam_step_of_reinforce():
    state, _, _ = setup(14)
    x0 = np.random.default_rng(3).normal(size=7)
    returns = np.array([1.0, 2.0, 6.0])  # per agent: averaged to R = 3
    new, info = M.on_episode_end(state, x0, 2, returns, CFG, DIMS)
    zpol = state.params["latent"].group("zpol")
    _, g, _, _ = M.latent_policy_loss(zpol, x0[None], np.array([2]), np.array([3.0]), 0.2)
    g_flat = np.concatenate([g[k.split("/")[1]].ravel() for k in state.params["latent"].names()])
    expected = state.params["latent"].flat - CFG.lr * g_flat / (np.abs(g_flat) + 1e-8)  # G15
    assert np.allclose(new.params["latent"].flat, expected, rtol=ADAM_RTOL, atol=0)
    for k in M.STEP_OPTIMIZERS:
        assert new.params[k] is state.params[k]
    assert new.n_updates == state.n_updates and np.isfinite(info["loss_latent"])
    with pytest.raises(FloatingPointError, match="return"):
        M.on_episode_end(state, x0, 2, np.array([np.nan, 0, 0]), CFG, DIMS)
    uniform = dataclasses.replace(CFG, latent_policy="uniform")
    u_state = M.init_state(np.random.default_rng(0), DIMS, uniform)
    assert M.on_episode_end(u_state, x0, 1, 5.0, uniform, DIMS) == (u_state, {})


# ------------------------------------------------------------------- execution
def test_policy_act_shared_and_per_agent_latents_agree_and_bad_z_is_refused():
    state, batch, noise = setup(15)
    actor = state.params["actor"]
    z = M.latent_input(batch.latent, CFG)  # (B, K)
    shared = M.policy_act(actor, batch.obs, z, noise.eps, CFG, DIMS)
    per_agent = M.policy_act(actor, batch.obs, np.stack([z] * 3), noise.eps, CFG, DIMS)
    assert np.array_equal(shared, per_agent)
    a, _, _ = M.sample_actions(actor.group("policy"), batch.obs, z, noise.eps, CFG)
    assert np.array_equal(shared, a)
    with pytest.raises(ValueError, match="one-hot"):
        M.policy_act(actor, batch.obs, 0.5 * z, noise.eps, CFG, DIMS)
    with pytest.raises(ValueError, match="z"):
        M.policy_act(actor, batch.obs, z[:, :2], noise.eps, CFG, DIMS)


# --------------------------------------------------------------------- resume
def test_a_state_without_the_latent_policy_is_refused_by_a_learned_configuration():
    rng = np.random.default_rng(0)
    uniform = dataclasses.replace(CFG, latent_policy="uniform")
    with pytest.raises(ValueError, match="missing"):
        M.state_from_arrays(M.state_to_arrays(M.init_state(rng, DIMS, uniform)), DIMS, CFG)


# ---------------------------------------------------------------- learning is real
def product_game_returns(cfg, steps: int, warmup: int, episodes: int, seed: int = 0):
    """Train on the one-shot product game with a minimal loop (a latent per episode); evaluate.

    Each episode: ``z = episode_latent(...)`` at the reset, stored with its
    transition; uniform actions for ``warmup`` steps, then sampled actions;
    one update per step after warm-up; ``on_episode_end`` after each episode.
    Evaluation samples actions with a fresh shared latent per episode.
    """
    env = ArrayEnv(ProductGame(n_agents=2))
    obs, x = env.reset(seed=0)
    dims = Dims(n_agents=2, obs_dim=obs.shape[1], act_dim=1, x_dim=x.shape[0])
    rng = np.random.default_rng(seed)
    state = M.init_state(rng, dims, cfg)
    buffer, latents = ReplayBuffer(steps, dims, cfg.dtype), np.zeros(steps, dtype=np.int64)
    for t in range(steps):
        obs, x = env.reset(seed=t)
        latents[t] = M.episode_latent(rng, state.params, x, cfg, dims)
        z = M.latent_input(latents[t : t + 1], cfg)  # (1, K)
        eps = rng.standard_normal((2, 1, 1))
        a = M.policy_act(state.params["actor"], obs[:, None], z, eps, cfg, dims)[:, 0]
        if t < warmup:
            a = rng.uniform(-1.0, 1.0, size=(2, 1))
        res = env.step(a)
        buffer.add(x, obs, a, res.rewards, res.x, res.obs, res.terminated, res.truncated)
        state, _ = M.on_episode_end(state, x, int(latents[t]), res.rewards, cfg, dims)
        if t >= warmup:
            twin = copy.deepcopy(rng)  # the buffer draws its indices in one integers call (D-91)
            batch = buffer.sample(rng, cfg.batch_size)
            idx = twin.integers(0, len(buffer), size=cfg.batch_size)  # the same indices
            batch = M.with_latent(batch, latents[idx])
            noise = M.sample_noise(rng, cfg.batch_size, dims, cfg)
            state, _ = M.update_step(state, batch, noise, cfg, dims)
    out = np.empty(episodes)
    for e in range(episodes):
        obs, x = env.reset(seed=e)
        z = M.latent_input(np.array([M.episode_latent(rng, state.params, x, cfg, dims)]), cfg)
        eps = rng.standard_normal((2, 1, 1))
        a = M.policy_act(state.params["actor"], obs[:, None], z, eps, cfg, dims)[:, 0]
        out[e] = env.step(a).rewards[0]
    return out


@pytest.mark.parametrize("latent_policy", ["uniform", "learned"])
def test_trained_maven_beats_the_random_policy_on_the_product_game(latent_policy):
    cfg = MAVENConfig(
        hidden=(32, 32), batch_size=64, lr=1e-3, beta=0.02, latent_policy=latent_policy
    )
    episodes = 400
    trained = product_game_returns(cfg, steps=900, warmup=200, episodes=episodes)
    rng = np.random.default_rng(12345)
    random = np.prod(rng.uniform(-1.0, 1.0, size=(episodes, 2)), axis=1)
    se = np.sqrt(np.var(trained, ddof=1) / episodes + np.var(random, ddof=1) / episodes)
    assert trained.mean() - random.mean() > MARGIN_SE * se
    assert trained.mean() > 0.5  # far above the random policy's E[r] = 0
