"""vm3ac_ref.evaluate: execution seeds, the agents' private generators, episode returns."""

import numpy as np
import pytest

from tests.mlp_oracle import mlp_forward
from tests.product_game import ProductGame
from vm3ac_ref import evaluate as E
from vm3ac_ref import maddpg, maven
from vm3ac_ref.batch import Dims
from vm3ac_ref.config import VM3ACConfig
from vm3ac_ref.envs.adapter import ArrayEnv
from vm3ac_ref.guard import raise_if_nonfinite
from vm3ac_ref.seeding import child_seed, execution_seeds
from vm3ac_ref.update import init_state

CFG = VM3ACConfig(hidden=(8,), z_dim=3)
DIMS = Dims(n_agents=2, obs_dim=1, act_dim=1, x_dim=2)
STREAM = np.random.SeedSequence(11, spawn_key=(5,))
STEPS = 6
MAVEN = maven.MAVENConfig(hidden=(8,), n_categories=3)
MADDPG = maddpg.MADDPGConfig(hidden=(8,))


def actor(seed=0, cfg=CFG, dims=DIMS):
    """Freshly initialised policies (plus q_xi) of ``dims``."""
    return init_state(np.random.default_rng(seed), dims, cfg).params["actor"]


class ScaledRewards:
    """An ArrayEnv whose agent i's reward is multiplied by ``scale[i]``; records every reward."""

    def __init__(self, env, scale):
        self.env, self.scale, self.rewards = env, np.asarray(scale, dtype=np.float64), []
        self.agents = env.agents

    def reset(self, seed=None):
        return self.env.reset(seed=seed)

    def step(self, actions):
        res = self.env.step(actions)
        rewards = res.rewards * self.scale  # (N,)
        self.rewards.append(rewards)
        return type(res)(res.obs, res.x, rewards, res.terminated, res.truncated, res.info)


def test_child_seed_is_the_spawned_child():
    for k in range(3):
        spawned = np.random.SeedSequence(11, spawn_key=(5,)).spawn(k + 1)[k]
        assert np.array_equal(child_seed(STREAM, k).generate_state(4), spawned.generate_state(4))


def test_phases_have_distinct_seeds_and_a_phase_is_reproducible():
    a, b = execution_seeds(STREAM, 0, 2), execution_seeds(STREAM, 1, 2)
    again = execution_seeds(STREAM, 0, 2)
    assert (
        a.shared_latent.generate_state(2).tolist() == again.shared_latent.generate_state(2).tolist()
    )
    assert a.shared_latent.generate_state(2).tolist() != b.shared_latent.generate_state(2).tolist()
    noise = [s.generate_state(2).tolist() for s in a.agent_noise]
    assert noise[0] != noise[1]
    with pytest.raises(ValueError, match="phase"):
        execution_seeds(STREAM, -1, 2)


@pytest.mark.parametrize("mode", E.EXEC_Z_MODES)
def test_each_agent_draws_from_its_own_generators(mode):
    seeds = execution_seeds(STREAM, 3, 2)
    agents = E.DecentralizedAgents(seeds, mode, DIMS, CFG)
    draws = [agents.step_noise() for _ in range(STEPS)]
    z = np.stack([d[0] for d in draws])  # (T, N, 1, Z)
    eps = np.stack([d[1] for d in draws])  # (T, N, 1, A)
    for i in range(2):
        g = np.random.default_rng(seeds.agent_noise[i])
        assert np.array_equal(
            eps[:, i], np.stack([g.standard_normal((1, 1)) for _ in range(STEPS)])
        )
    if mode == "zero":
        assert not np.any(z)
        return
    own = seeds.shared_latent if mode == "shared_seed" else None
    for i in range(2):
        g = np.random.default_rng(own or seeds.agent_latent[i])
        assert np.array_equal(z[:, i], np.stack([g.standard_normal((1, 3)) for _ in range(STEPS)]))
    assert np.array_equal(z[:, 0], z[:, 1]) == (mode == "shared_seed")


def test_return_is_the_sum_over_steps_of_the_mean_reward_over_agents():
    env = ScaledRewards(ArrayEnv(ProductGame(horizon=4)), [1.0, 3.0])
    seeds = execution_seeds(STREAM, 0, 2)
    res = E.evaluate_policy(env, actor(), CFG, DIMS, seeds, episodes=2, exec_z="shared_seed")
    r = np.array(env.rewards).reshape(2, 4, 2)  # (episodes, T, N)
    assert np.array_equal(res.lengths, [4, 4])
    np.testing.assert_allclose(res.returns, r.mean(axis=2).sum(axis=1), rtol=0, atol=1e-15)
    assert res.mean == np.mean(res.returns) and res.std == np.std(res.returns)


def test_mean_action_is_tanh_of_the_policy_mean():
    """One-shot product game, z = 0, mean actions: every episode earns tanh(m_1) tanh(m_2)."""
    params = actor(seed=3)
    seeds = execution_seeds(STREAM, 0, 2)
    env = ArrayEnv(ProductGame())
    res = E.evaluate_policy(env, params, CFG, DIMS, seeds, 5, "zero", "mean")
    inp = np.concatenate([np.ones((2, 1, 1)), np.zeros((2, 1, 3))], axis=-1)  # (N, 1, O + Z)
    out, _ = mlp_forward(params.group("policy"), inp)  # (N, 1, 2A)
    expected = np.tanh(out[0, 0, 0]) * np.tanh(out[1, 0, 0])
    np.testing.assert_allclose(res.returns, np.full(5, expected), rtol=1e-14)


def test_evaluation_is_deterministic_given_its_seeds():
    env = ArrayEnv(ProductGame(horizon=3))
    runs = [
        E.evaluate_policy(env, actor(), CFG, DIMS, execution_seeds(STREAM, p, 2), 4, "shared_seed")
        for p in (0, 0, 1)
    ]
    assert np.array_equal(runs[0].returns, runs[1].returns)
    assert not np.array_equal(runs[0].returns, runs[2].returns)


def test_non_finite_evaluation_reward_names_the_agent():
    env = ArrayEnv(ProductGame(horizon=3, bad_reward_at=2, bad_agent=0))
    seeds = execution_seeds(STREAM, 0, 2)
    # which episode of the evaluation, never the step inside it (D-192)
    match = r"non-finite evaluation reward in episode 1 of 1 \(sample\), agent 'agent_0'"
    with pytest.raises(FloatingPointError, match=match):
        E.evaluate_policy(env, actor(), CFG, DIMS, seeds, 1)


def test_raise_if_nonfinite_names_agents_or_entries():
    raise_if_nonfinite(np.zeros((2, 3)), "observation", 1, ["a", "b"])
    with pytest.raises(
        FloatingPointError, match=r"observation at step 4, agent 'b' \(index \(1, 2\)\)"
    ):
        raise_if_nonfinite(np.array([[0, 0, 0], [0, 0, np.inf]]), "observation", 4, ["a", "b"])
    with pytest.raises(FloatingPointError, match=r"x at step 2, entry \(index \(3,\)\)"):
        raise_if_nonfinite(np.array([0, 0, 0, np.nan, 0]), "x", 2, ["a", "b"])


def test_bad_arguments_raise_value_errors():
    seeds = execution_seeds(STREAM, 0, 2)
    env = ArrayEnv(ProductGame())
    with pytest.raises(ValueError, match="exec_z"):
        E.evaluate_policy(env, actor(), CFG, DIMS, seeds, 1, exec_z="broadcast")
    with pytest.raises(ValueError, match="eval_action"):
        E.evaluate_policy(env, actor(), CFG, DIMS, seeds, 1, eval_action="greedy")
    with pytest.raises(ValueError, match="episodes"):
        E.evaluate_policy(env, actor(), CFG, DIMS, seeds, 0)
    with pytest.raises(ValueError, match="expected 3 agents"):
        E.DecentralizedAgents(seeds, "zero", Dims(3, 1, 1, 3), CFG)


# ------------------------------------------------------- the other algorithms
def uniform_category(u: float, k: int) -> int:
    """The category of a uniform u under the uniform distribution on {0..k-1}: floor(k u)."""
    return int(np.floor(k * u))


@pytest.mark.parametrize("mode", E.EXEC_Z_MODES)
def test_maven_agents_hold_one_categorical_latent_per_episode(mode):
    """D-145: k^i drawn at each episode start from agent i's latent generator, held every step."""
    seeds = execution_seeds(STREAM, 2, 2)
    agents = E.DecentralizedAgents(seeds, mode, DIMS, MAVEN)
    params = maven.init_state(np.random.default_rng(0), DIMS, MAVEN).params
    shared = mode in ("zero", "shared_seed")  # zero has no categorical meaning: shared (D-145)
    gens = [np.random.default_rng(seeds.shared_latent if shared else s) for s in seeds.agent_latent]
    for _ in range(4):  # episodes
        agents.start_episode(params, np.zeros(DIMS.x_dim))
        k = [uniform_category(g.random(), 3) for g in gens]  # (N,) one uniform per agent
        for _ in range(3):  # steps: the same one-hot, nothing drawn
            z, _ = agents.step_noise()
            assert z.shape == (2, 1, 3) and np.array_equal(z[:, 0], np.eye(3)[k])
    assert agents.exec_z == ("shared_seed" if shared else "independent")


def test_maven_execution_uses_the_learned_latent_distribution():
    """A zpol whose logits favour z = 1 by e^50: every episode runs onehot(1), mean actions."""
    cfg = maven.MAVENConfig(hidden=(8,), latent_policy="learned")
    state = maven.init_state(np.random.default_rng(1), DIMS, cfg)
    zpol = state.params["latent"].copy()
    zpol["zpol/W1"][...] = 0.0
    zpol["zpol/b1"][...] = [0.0, 50.0]
    params = state.params | {"latent": zpol}
    seeds = execution_seeds(STREAM, 0, 2)
    env = ArrayEnv(ProductGame())
    res = E.evaluate_policy(
        env, params["actor"], cfg, DIMS, seeds, 5, "shared_seed", "mean", params
    )
    inp = np.concatenate([np.ones((2, 1, 1)), np.tile([0.0, 1.0], (2, 1, 1))], axis=-1)  # [o, z]
    out, _ = mlp_forward(params["actor"].group("policy"), inp)  # (N, 1, 2A)
    expected = np.tanh(out[0, 0, 0]) * np.tanh(out[1, 0, 0])
    np.testing.assert_allclose(res.returns, np.full(5, expected), rtol=1e-14)


@pytest.mark.parametrize("eval_action", E.EVAL_ACTIONS)
def test_maddpg_is_executed_as_its_deterministic_policy(eval_action):
    """D-146: mu(o) = tanh(MLP(o)), no exploration noise, whatever eval_action says."""
    params = maddpg.init_state(np.random.default_rng(2), DIMS, MADDPG).params["actor"]
    seeds = execution_seeds(STREAM, 0, 2)
    env = ArrayEnv(ProductGame())
    res = E.evaluate_policy(env, params, MADDPG, DIMS, seeds, 4, "independent", eval_action)
    out, _ = mlp_forward(params.group("policy"), np.ones((2, 1, 1)))  # (N, 1, A)
    expected = np.tanh(out[0, 0, 0]) * np.tanh(out[1, 0, 0])
    np.testing.assert_allclose(res.returns, np.full(4, expected), rtol=1e-14)
