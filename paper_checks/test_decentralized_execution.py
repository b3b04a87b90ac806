"""Sec. 4.2 (Decentralized Execution) and Algorithm 1's z = 0 (derivations 1.4 item 10, E13).

Claim (Sec. 4.2): giving every agent "the same Gaussian random sequence
generator" and "the same seed ... only once in the beginning of the execution
phase" reproduces the common latent z_t of centralized operation with no
communication.  Checked bitwise: each agent builds its own generator from the
shared seed and computes its action from its own parameters, observation and
noise only; the latent sequence and the actions equal those of a centralized
executor that draws one z_t and hands it to every policy.  Negative control:
per-agent seeds (``independent``) break both equalities.

E13 (Algorithm 1 executes with z = 0): for a^k = tanh(3 z_1 + 0.3 eps^k) and
r = a^1 a^2, a shared z earns E[r] = E_z[(E_eps tanh(3 z_1 + 0.3 eps))^2]
(computed here by Gauss-Hermite quadrature), while independent latents and
z = 0 both earn 0 by symmetry: whether z = 0 execution keeps the learned
coordination depends on the policy, not only on the training.
"""

import numpy as np
from numpy.polynomial.hermite_e import hermegauss

from tests.product_game import ProductGame
from vm3ac_ref import evaluate as E
from vm3ac_ref import seeding
from vm3ac_ref.batch import Dims
from vm3ac_ref.config import VM3ACConfig
from vm3ac_ref.envs.adapter import ArrayEnv
from vm3ac_ref.envs.registry import make_array_env
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.networks import buffer_layouts
from vm3ac_ref.run import env_dims
from vm3ac_ref.update import init_state, policy_act

STREAM = np.random.SeedSequence(2024, spawn_key=(5,))
# E13's policy: mean 3 z_1, standard deviation 0.3.
Z_GAIN, SIGMA = 3.0, 0.3
# Monte Carlo episodes per execution mode (one step each) and the acceptance
# band in standard errors (|r| <= 1, so the SE is at most 1/sqrt(M) ~ 0.02).
MC_EPISODES = 2000
MC_SE = 5.0
# Gauss-Hermite nodes: tanh has poles at +-i pi/6, so convergence is slow;
# 300 nodes are within ~1e-8 of the integral (80 nodes: 4e-4), far below the MC SE.
GH_NODES = 300


class RecordingEnv:
    """An ArrayEnv that records the actions it receives."""

    def __init__(self, env):
        self.env, self.agents, self.actions = env, env.agents, []

    def reset(self, seed=None):
        return self.env.reset(seed=seed)

    def step(self, actions):
        self.actions.append(actions.copy())
        return self.env.step(actions)


def decentralized_rollout(env, actor, cfg, dims, seeds, exec_z):
    """One episode of evaluate_policy; returns the recorded joint actions (T, N, A)."""
    rec = RecordingEnv(env)
    E.evaluate_policy(rec, actor, cfg, dims, seeds, 1, exec_z)
    return np.stack(rec.actions)


def centralized_rollout(env, actor, cfg, dims, seeds, steps):
    """One generator draws z_t (1, Z) for everyone; the stacked policy acts on it."""
    central = np.random.default_rng(seeds.shared_latent)
    noise = [np.random.default_rng(s) for s in seeds.agent_noise]
    env_seed = np.random.default_rng(seeds.env).integers(0, seeding.ENV_SEED_HIGH)
    obs, _ = env.reset(seed=int(env_seed))
    zs, actions = [], []
    for _ in range(steps):
        z = central.standard_normal((1, cfg.latent_dim))  # (B=1, Z), shared
        eps = np.stack([g.standard_normal((1, dims.act_dim)) for g in noise])  # (N, 1, A)
        a = policy_act(actor, obs[:, None, :], z, eps, cfg, dims)[:, 0]  # (N, A)
        zs.append(z[0])
        actions.append(a)
        obs = env.step(a).obs
    return np.stack(zs), np.stack(actions)


def own_policy(actor: FlatParams, i: int) -> FlatParams:
    """Agent i's own policy parameters only (a 1-agent stack)."""
    return FlatParams.from_arrays(
        {f"policy/{k}": v[i : i + 1] for k, v in actor.group("policy").items()}
    )


def test_shared_seed_execution_equals_centralized_execution_bitwise():
    env = make_array_env("cn3")
    cfg = VM3ACConfig(hidden=(16, 16), z_dim=8)
    dims = env_dims(env)
    actor = init_state(np.random.default_rng(1), dims, cfg).params["actor"]
    seeds = seeding.execution_seeds(STREAM, 0, dims.n_agents)
    decentral = decentralized_rollout(env, actor, cfg, dims, seeds, "shared_seed")  # (T, N, A)
    z_central, central = centralized_rollout(env, actor, cfg, dims, seeds, len(decentral))
    assert decentral.shape == (50, 3, 2)
    assert np.array_equal(decentral, central)
    # every agent's own generator yields the centralized latent sequence, bit for bit
    for _ in range(dims.n_agents):
        own = np.random.default_rng(seeds.shared_latent)
        assert np.array_equal(np.stack([own.standard_normal(8) for _ in range(50)]), z_central)
    # agent i needs nothing but its own parameters, observation, latent and noise
    agents = E.DecentralizedAgents(seeds, "shared_seed", dims, cfg)
    reset_seed = np.random.default_rng(seeds.env).integers(0, seeding.ENV_SEED_HIGH)
    obs, _ = env.reset(seed=int(reset_seed))
    z, eps = agents.step_noise()
    one = Dims(1, dims.obs_dim, dims.act_dim, dims.x_dim)
    for i in range(dims.n_agents):
        a_i = policy_act(own_policy(actor, i), obs[i : i + 1, None], z[i], eps[i : i + 1], cfg, one)
        assert np.array_equal(a_i[0, 0], central[0, i])


def test_independent_seeds_break_the_shared_latent():
    env = make_array_env("cn3")
    cfg = VM3ACConfig(hidden=(16, 16), z_dim=8)
    dims = env_dims(env)
    actor = init_state(np.random.default_rng(1), dims, cfg).params["actor"]
    seeds = seeding.execution_seeds(STREAM, 0, dims.n_agents)
    independent = decentralized_rollout(env, actor, cfg, dims, seeds, "independent")
    _, central = centralized_rollout(env, actor, cfg, dims, seeds, len(independent))
    assert not np.array_equal(independent[0], central[0])
    agents = E.DecentralizedAgents(seeds, "independent", dims, cfg)
    z, _ = agents.step_noise()
    assert not np.array_equal(z[0], z[1])


def e13_actor(cfg: VM3ACConfig, dims: Dims) -> FlatParams:
    """Policies with m = 3 z_1 (via relu(z_1) - relu(-z_1)) and log-std log 0.3, for every agent."""
    layout = buffer_layouts(dims, cfg)["actor"]
    actor = FlatParams.zeros(layout, np.float64)
    n, o = dims.n_agents, dims.obs_dim
    actor["policy/W0"][:, o, 0], actor["policy/W0"][:, o, 1] = 1.0, -1.0  # h = relu(+-z_1)
    actor["policy/W1"][:, 0, 0], actor["policy/W1"][:, 1, 0] = Z_GAIN, -Z_GAIN  # m = 3 z_1
    lo, hi = cfg.log_std_min, cfg.log_std_max
    raw = np.arctanh(2.0 * (np.log(SIGMA) - lo) / (hi - lo) - 1.0)  # inverse of D-05's clamp
    actor["policy/b1"][:, 0, 1] = np.full(n, raw)
    return actor


def e13_shared_expectation() -> float:
    """E_z[(E_eps tanh(3 z + 0.3 eps))^2], z, eps ~ N(0, 1), by Gauss-Hermite quadrature."""
    x, w = hermegauss(GH_NODES)
    w = w / np.sqrt(2.0 * np.pi)  # weights of the standard normal
    inner = np.tanh(Z_GAIN * x[:, None] + SIGMA * x[None, :]) @ w  # (nodes,) over z
    return float(w @ inner**2)


def test_e13_shared_latent_coordinates_while_zero_and_independent_do_not():
    cfg = VM3ACConfig(hidden=(2,), z_dim=1)
    env = ArrayEnv(ProductGame())
    dims = env_dims(env)
    actor = e13_actor(cfg, dims)
    expected = {"shared_seed": e13_shared_expectation(), "independent": 0.0, "zero": 0.0}
    assert 0.7 < expected["shared_seed"] < 0.76  # the 0.731 of derivations E13, recomputed
    for phase, (mode, value) in enumerate(expected.items()):
        seeds = seeding.execution_seeds(STREAM, phase, dims.n_agents)
        res = E.evaluate_policy(env, actor, cfg, dims, seeds, MC_EPISODES, mode)
        se = res.returns.std(ddof=1) / np.sqrt(MC_EPISODES)
        assert abs(res.mean - value) < MC_SE * se, (mode, res.mean, value)
