"""The transitions the training loop stores, on environments whose observation changes (issue 12).

Every other training test runs on a product game with a constant
observation, where storing the current observation as ``obs_next`` passes.
Here a short training run (warm-up and policy steps, several episodes) is read
back from the replay buffer and checked against the environment's dynamics:

* within an episode ``obs_next[t] == obs[t + 1]`` and ``x_next[t] == x[t + 1]``
  (bitwise: the loop copies arrays, it computes nothing);
* on :class:`CounterEnv`, whose observation is the step counter, every stored
  value is also known exactly: ``obs[t]`` is the step within the episode and
  ``obs_next[t]`` the next one, including the final observation of an episode;
* the episode boundary as documented (D-55, D-91, derivations 1.4 item 6): a time
  limit is stored as ``truncated = True, terminated = 0.0`` and bootstraps
  (``Q_hat = r + gamma V_bar(x')``), a real end as ``terminated = 1.0`` and
  does not (``Q_hat = r``); the next stored transition starts from the reset
  observation, not from the final one.
"""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo import ParallelEnv

from vm3ac_ref import train as T
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.envs.adapter import ArrayEnv
from vm3ac_ref.update import compute_gradients, sample_noise

TINY = {"hidden": "8", "batch_size": 8, "buffer_size": 1000, "eval_every": 10_000}


class CounterEnv(ParallelEnv):
    """Agent k observes ``(t, k)`` with t the steps taken this episode; ``x`` = all observations.

    An episode ends after ``horizon`` steps, by truncation (a time limit) or,
    with ``terminal=True``, by termination.  The reward of agent k is
    ``t - a^k`` (any finite function of the action would do).
    """

    def __init__(self, n_agents: int = 2, horizon: int = 4, terminal: bool = False):
        self.metadata = {"name": "counter_v0", "render_modes": []}
        self.possible_agents = [f"agent_{k}" for k in range(n_agents)]
        self.agents: list[str] = []
        self.horizon, self.terminal = horizon, terminal
        self.max_cycles = horizon
        self._t = 0

    def observation_space(self, agent):
        return spaces.Box(0.0, np.inf, shape=(2,), dtype=np.float64)

    def action_space(self, agent):
        return spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float64)

    def _obs(self) -> dict:
        return {a: np.array([float(self._t), float(k)]) for k, a in enumerate(self.possible_agents)}

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        self._t = 0
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions):
        self._t += 1
        rewards = {a: self._t - float(actions[a][0]) for a in self.possible_agents}
        end = self._t >= self.horizon
        terms = {a: end and self.terminal for a in self.possible_agents}
        truncs = {a: end and not self.terminal for a in self.possible_agents}
        if end:
            self.agents = []
        return self._obs(), rewards, terms, truncs, {a: {} for a in self.possible_agents}


def _stored(run):
    """The buffer's filled part (no wrap in these runs)."""
    arrays = run.buffer.to_arrays()
    assert int(arrays["size"]) == run.step and int(arrays["ptr"]) == run.step  # no wrap
    return arrays


def _assert_consecutive_within_episodes(a):
    """``obs_next[t] == obs[t+1]`` and ``x_next[t] == x[t+1]`` wherever t did not end an episode."""
    ended = (a["terminated"] == 1.0) | a["truncated"]  # (T,)
    inside = ~ended[:-1]  # transitions t followed by t + 1 of the same episode
    assert inside.sum() >= 10
    assert np.array_equal(a["obs_next"][:, :-1][:, inside], a["obs"][:, 1:][:, inside])
    assert np.array_equal(a["x_next"][:-1][inside], a["x"][1:][inside])
    return ended


def test_cn3_transitions_chain_within_episodes_and_truncate_at_the_time_limit(tmp_path):
    horizon = 50  # cn3: navigation-n3, max_cycles = 50 (D-55: a truncation)
    cfg = resolve_config(
        "cn3", "vm3ac", {**TINY, "warmup_steps": 40, "total_steps": 2 * horizon + 7}
    )
    run = T.train(cfg, tmp_path / "r")
    a = _stored(run)
    ended = _assert_consecutive_within_episodes(a)
    assert np.array_equal(np.flatnonzero(ended), [horizon - 1, 2 * horizon - 1])
    assert np.all(a["terminated"] == 0.0) and np.all(a["truncated"] == ended)
    # the observation changes along an episode (else the chain check above would be blind)
    assert np.all(np.any(a["obs_next"] != a["obs"], axis=(0, 2)))
    # after a time limit the next transition starts from the reset, not from the last obs
    for t in np.flatnonzero(ended):
        assert not np.array_equal(a["obs"][:, t + 1], a["obs_next"][:, t])


@pytest.mark.parametrize("terminal", [False, True])
def test_counter_env_stores_the_step_counter_and_the_documented_episode_end(tmp_path, terminal):
    horizon, n_agents, total = 4, 2, 19  # four full episodes and three steps of a fifth
    cfg = resolve_config(
        "tests.test_train_transitions:CounterEnv",
        "vm3ac",
        {**TINY, "warmup_steps": 6, "total_steps": total, "z_dim": 2},
    )
    env = lambda config: ArrayEnv(CounterEnv(n_agents, horizon, terminal))  # noqa: E731
    run = T.train(cfg, tmp_path / "r", env_factory=env)
    a = _stored(run)
    ended = _assert_consecutive_within_episodes(a)
    step_in_episode = np.arange(total) % horizon  # (T,)
    for k in range(n_agents):
        assert np.array_equal(a["obs"][k, :, 0], step_in_episode)
        assert np.array_equal(a["obs_next"][k, :, 0], step_in_episode + 1)  # incl. the final obs
        assert np.all(a["obs"][k, :, 1] == k) and np.all(a["obs_next"][k, :, 1] == k)
        assert np.array_equal(a["x"][:, 2 * k], step_in_episode)  # x = [o^1, o^2]
        assert np.array_equal(a["x_next"][:, 2 * k], step_in_episode + 1)
        assert np.array_equal(a["rewards"][k], step_in_episode + 1 - a["actions"][k, :, 0])
    assert np.array_equal(ended, step_in_episode == horizon - 1)
    assert np.array_equal(a["terminated"] == 1.0, ended & terminal)
    assert np.array_equal(a["truncated"], ended & (not terminal))

    # The learner's target on the stored boundary transitions: truncation bootstraps,
    # a real end does not (Q_hat = r + gamma (1 - d) V_bar(x'), derivations 1.4 item 6).
    idx = np.flatnonzero(ended)  # (E,)
    batch = run.buffer.gather(idx)
    algo = cfg.algo
    noise = sample_noise(np.random.default_rng(0), idx.size, run.dims, algo)
    _, losses = compute_gradients(run.state, batch, noise, algo, run.dims)
    bootstrap = losses["q_hat"] - batch.rewards  # (N, E) = gamma (1 - d) V_bar(x')
    if terminal:
        assert np.all(bootstrap == 0.0)
    else:
        assert np.all(np.abs(bootstrap) > 0.0)


# ----------------------------------------------------- exact resume on every preset (D-95)
PRESETS = ("cn3", "mw2", "mw3", "mw4", "pp2", "pp3", "pp4")  # config.PAPER_PRESETS


@pytest.mark.parametrize("env", PRESETS)
def test_every_preset_resumes_mid_episode_bitwise_equal_to_an_uninterrupted_run(tmp_path, env):
    """D-95 on every environment of the paper: K = 5 steps (mid-episode, past the warm-up)
    resumed to 2K end bitwise equal to 2K steps run at once (buffer, networks, Adam, streams)."""
    over = {"hidden": "8", "batch_size": 4, "warmup_steps": 3, "buffer_size": 64}
    over |= {"eval_every": 10_000, "checkpoint_every": 0}
    full = T.train(resolve_config(env, "vm3ac", {**over, "total_steps": 10}), tmp_path / "full")
    T.train(resolve_config(env, "vm3ac", {**over, "total_steps": 5}), tmp_path / "half")
    resumed = T.resume(tmp_path / "half", total_steps=10)
    assert resumed.step == full.step == 10
    assert resumed.episode is not None and full.episode is not None  # still inside episode 1
    a, b = full.buffer.to_arrays(), resumed.buffer.to_arrays()
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k
    for buf in ("actor", "critic"):
        assert np.array_equal(full.state.params[buf].flat, resumed.state.params[buf].flat), buf
    assert np.array_equal(full.state.target.flat, resumed.state.target.flat)
    for name, rng in full.rngs.items():
        assert rng.bit_generator.state == resumed.rngs[name].bit_generator.state, name
