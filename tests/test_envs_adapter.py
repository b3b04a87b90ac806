"""ArrayEnv: action rescaling, centralized input, the episode-end reduction, input checks."""

import functools
from typing import ClassVar

import numpy as np
import pytest
from gymnasium import spaces
from mpe2 import simple_adversary_v3, simple_spread_v4
from pettingzoo import ParallelEnv

from vm3ac_ref.envs.adapter import ArrayEnv, StepResult
from vm3ac_ref.envs.navigation import NavigationEnv


class RecordingEnv(ParallelEnv):
    """Two agents with different Box bounds; records actions; scripted episode ends."""

    metadata: ClassVar[dict] = {"name": "recording_v0"}

    def __init__(self, ends=None, with_state=True):
        self.possible_agents = ["a", "b"]
        self.agents = []
        self.max_cycles = 7
        self.low = {"a": np.array([-2.0, 0.0]), "b": np.array([0.0, -0.5])}
        self.high = {"a": np.array([4.0, 1.0]), "b": np.array([10.0, 0.5])}
        self.ends = ends or {}  # step -> (terminations, truncations)
        self.received = []
        if with_state:
            self.state_space = spaces.Box(-np.inf, np.inf, (3,), np.float64)

    @functools.cache  # noqa: B019
    def observation_space(self, agent):
        return spaces.Box(-np.inf, np.inf, (2,), np.float64)

    @functools.cache  # noqa: B019
    def action_space(self, agent):
        return spaces.Box(self.low[agent], self.high[agent], dtype=np.float64)

    def reset(self, seed=None, options=None):
        self.agents, self.t = self.possible_agents[:], 0
        return {a: np.full(2, i, dtype=np.float32) for i, a in enumerate(self.agents)}, {}

    def step(self, actions):
        self.received.append(actions)
        self.t += 1
        terms, truncs = self.ends.get(self.t, ({}, {}))
        flags = (
            {a: terms.get(a, False) for a in self.agents},
            {a: truncs.get(a, False) for a in self.agents},
        )
        obs = {a: np.full(2, self.t + i) for i, a in enumerate(self.agents)}
        return obs, {"a": 1.0, "b": -2.0}, *flags, {a: {"t": self.t} for a in self.agents}

    def state(self):
        return np.array([self.t, 0.5, -0.5])


def test_actions_are_mapped_affinely_onto_each_box():
    env = RecordingEnv()
    array_env = ArrayEnv(env)
    array_env.reset(seed=0)
    array_env.step(np.array([[-1.0, 1.0], [0.0, 0.5]]))
    array_env.step(np.array([[1.0, -1.0], [1.0, -1.0]]))
    first, second = env.received
    np.testing.assert_array_equal(first["a"], [-2.0, 1.0])  # a = -1 -> low, a = 1 -> high
    np.testing.assert_array_equal(first["b"], [5.0, 0.25])  # midpoint 5; 0.5 -> 3/4 of the way
    np.testing.assert_array_equal(second["a"], [4.0, 0.0])
    np.testing.assert_array_equal(second["b"], [10.0, -0.5])


def test_out_of_range_actions_are_clipped_before_rescaling():
    env = RecordingEnv()
    array_env = ArrayEnv(env)
    array_env.reset()
    array_env.step(np.array([[-5.0, 3.0], [2.0, -1.5]]))
    np.testing.assert_array_equal(env.received[0]["a"], [-2.0, 1.0])
    np.testing.assert_array_equal(env.received[0]["b"], [10.0, -0.5])


def test_identity_on_our_unit_boxes():
    # Box(-1, 1): center 0, half-width 1, so the mapping is the identity bit for bit.
    env = NavigationEnv()
    array_env = ArrayEnv(env)
    array_env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (3, 2))
    twin = NavigationEnv()
    twin.reset(seed=0)
    array_env.step(actions)
    twin.step(dict(zip(twin.agents, actions, strict=True)))
    np.testing.assert_array_equal(env._vel, twin._vel)


def test_mpe2_continuous_actions_reach_the_world_as_forces():
    # mpe2: Box(0, 1, (5,)), u = 5 * (a2 - a1, a4 - a3) (SimpleEnv._set_action).
    array_env = ArrayEnv(simple_spread_v4.parallel_env(N=3, continuous_actions=True))
    array_env.reset(seed=0)
    actions = np.random.default_rng(1).uniform(-1, 1, (3, 5))
    array_env.step(actions)
    box = ((actions + 1) / 2).astype(np.float32).astype(np.float64)  # onto [0, 1], then float32
    want = 5.0 * np.stack([box[:, 2] - box[:, 1], box[:, 4] - box[:, 3]], axis=1)
    world = array_env.env.unwrapped.world
    got = np.array([agent.action.u for agent in world.agents])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)  # float32 subtraction inside mpe2


def test_reduction_one_termination_ends_the_episode_as_terminated():
    env = RecordingEnv(ends={2: ({"a": True}, {"b": True})})
    array_env = ArrayEnv(env)
    array_env.reset()
    first = array_env.step(np.zeros((2, 2)))
    second = array_env.step(np.zeros((2, 2)))
    assert (first.terminated, first.truncated) == (False, False)
    assert (second.terminated, second.truncated) == (True, False)  # never both
    with pytest.raises(RuntimeError, match="reset"):
        array_env.step(np.zeros((2, 2)))


def test_reduction_truncation_alone_is_truncated():
    array_env = ArrayEnv(RecordingEnv(ends={1: ({}, {"b": True})}))
    array_env.reset()
    result = array_env.step(np.zeros((2, 2)))
    assert (result.terminated, result.truncated) == (False, True)
    assert result.info["truncations"] == {"a": False, "b": True}
    assert result.info["t"] == 1


def test_step_result_arrays_are_float64_in_agent_order():
    array_env = ArrayEnv(RecordingEnv())
    obs, x = array_env.reset()
    assert obs.dtype == x.dtype == np.float64
    np.testing.assert_array_equal(obs, [[0.0, 0.0], [1.0, 1.0]])
    result = array_env.step(np.zeros((2, 2)))
    assert isinstance(result, StepResult)
    np.testing.assert_array_equal(result.rewards, [1.0, -2.0])
    np.testing.assert_array_equal(result.obs, [[1.0, 1.0], [2.0, 2.0]])
    assert result.info["agent_infos"]["b"] == {"t": 1}


def test_centralized_input_state_or_concatenated_observations():
    auto = ArrayEnv(RecordingEnv())
    _, x = auto.reset()
    np.testing.assert_array_equal(x, [0.0, 0.5, -0.5])
    assert auto.x_dim == 3
    by_obs = ArrayEnv(RecordingEnv(), centralized="obs")
    obs, x = by_obs.reset()
    np.testing.assert_array_equal(x, obs.reshape(-1))
    assert by_obs.x_dim == 4
    no_state = ArrayEnv(RecordingEnv(with_state=False))
    assert not no_state.use_state and no_state.x_dim == 4
    with pytest.raises(ValueError, match="state_space"):
        ArrayEnv(RecordingEnv(with_state=False), centralized="state")
    with pytest.raises(ValueError, match="centralized"):
        ArrayEnv(RecordingEnv(), centralized="global")


def test_our_state_is_the_centralized_input():
    array_env = ArrayEnv(NavigationEnv())
    _, x = array_env.reset(seed=3)
    np.testing.assert_array_equal(x, array_env.env.state())
    assert (array_env.n_agents, array_env.obs_dim, array_env.act_dim, array_env.x_dim) == (
        3,
        14,
        2,
        18,
    )


@pytest.mark.parametrize(
    ("actions", "match"),
    [
        (np.array([[np.nan, 0.0], [0.0, 0.0]]), "finite"),
        (np.array([[np.inf, 0.0], [0.0, 0.0]]), "finite"),
        (np.zeros((2, 3)), "shape"),
        (np.zeros(4), "dimensions"),
        (np.zeros((2, 2), dtype=int), "dtype"),
    ],
)
def test_bad_actions_raise_value_error(actions, match):
    array_env = ArrayEnv(RecordingEnv())
    array_env.reset()
    with pytest.raises(ValueError, match=match):
        array_env.step(actions)


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        ArrayEnv(RecordingEnv()).step(np.zeros((2, 2)))


def test_discrete_actions_are_refused():
    with pytest.raises(ValueError, match="1-D gymnasium Box"):
        ArrayEnv(simple_spread_v4.parallel_env(N=3))


def test_heterogeneous_agents_are_refused():
    with pytest.raises(ValueError, match="different observation spaces"):
        ArrayEnv(simple_adversary_v3.parallel_env(continuous_actions=True))


def test_same_seed_same_trajectory():
    def roll(seed):
        array_env = ArrayEnv(NavigationEnv())
        obs, x = array_env.reset(seed=seed)
        rng = np.random.default_rng(0)
        out = [obs, x]
        for _ in range(60):
            result = array_env.step(rng.uniform(-1, 1, (3, 2)))
            out += [result.obs, result.x, result.rewards]
            if result.truncated:
                out += list(array_env.reset())
        return out

    for a, b in zip(roll(7), roll(7), strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(roll(7)[0], roll(8)[0])
