"""Cooperative navigation: against mpe2's simple_spread, and reward bookkeeping by hand."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mpe2 import simple_spread_v4

from vm3ac_ref.envs.navigation import (
    NavigationEnv,
    navigation_observations,
    navigation_rewards,
)
from vm3ac_ref.envs.particle_env import other_indices
from vm3ac_ref.envs.physics import pairwise

#: mpe2's simple_spread reward is (1 - local_ratio) * R1 + local_ratio * (-collisions).
MPE_LOCAL_RATIO = 0.5


def five_way(force):
    """Our 2-D force (N, 2) as mpe2's continuous action [no-op, -x, +x, -y, +y] (N, 5).

    mpe2 sets u = (a[2] - a[1], a[4] - a[3]) (``SimpleEnv._set_action``); with
    one of each pair zero, u equals the force exactly.
    """
    five = np.zeros((force.shape[0], 5), dtype=np.float32)
    five[:, 1], five[:, 2] = np.maximum(-force[:, 0], 0), np.maximum(force[:, 0], 0)
    five[:, 3], five[:, 4] = np.maximum(-force[:, 1], 0), np.maximum(force[:, 1], 0)
    return five


def mpe_world(env):
    world = env.unwrapped.world
    pos = np.array([a.state.p_pos for a in world.agents])
    vel = np.array([a.state.p_vel for a in world.agents])
    return pos, vel


def place_mpe(env, pos, landmarks):
    world = env.unwrapped.world
    for agent, p in zip(world.agents, pos, strict=True):
        agent.state.p_pos, agent.state.p_vel = p.copy(), np.zeros(2)
    for landmark, q in zip(world.landmarks, landmarks, strict=True):
        landmark.state.p_pos = q.copy()


@pytest.mark.parametrize("n", [3, 4])
def test_episode_agrees_with_mpe2_simple_spread_bit_for_bit(n):
    mpe = simple_spread_v4.parallel_env(
        N=n,
        continuous_actions=True,
        max_cycles=50,
        local_ratio=MPE_LOCAL_RATIO,
        benchmark_data=True,
    )
    mpe.reset(seed=1)
    # R2 = 1, R3 = 0 turn our reward into simple_spread's R1 - collisions.
    ours = NavigationEnv(n_agents=n, n_landmarks=n, collision_penalty=1.0, occupied_bonus=0.0)
    ours.reset(seed=1)
    rng = np.random.default_rng(n)
    pos, landmarks = rng.uniform(-0.3, 0.3, (n, 2)), rng.uniform(-1, 1, (n, 2))  # crowded start
    place_mpe(mpe, pos, landmarks)
    ours.set_state(pos, np.zeros((n, 2)), landmarks)
    collisions = 0
    for _ in range(50):
        # float32-exact forces: mpe2's action Box is float32; |force| > 1 is clipped by both.
        force = rng.uniform(-1.3, 1.3, (n, 2)).astype(np.float32).astype(np.float64)
        five = five_way(np.clip(force, -1, 1))
        m_obs, m_rew, _, m_trunc, m_info = mpe.step(dict(zip(mpe.agents, five, strict=True)))
        o_obs, o_rew, _, o_trunc, o_info = ours.step(dict(zip(ours.agents, force, strict=True)))
        m_pos, m_vel = mpe_world(mpe)
        np.testing.assert_array_equal(ours._pos, m_pos)
        np.testing.assert_array_equal(ours._vel, m_vel)
        for agent in m_obs:
            width = o_obs[agent].size  # mpe2 appends 2(N-1) always-zero communication slots
            np.testing.assert_array_equal(o_obs[agent].astype(np.float32), m_obs[agent][:width])
            np.testing.assert_array_equal(m_obs[agent][width:], 0.0)
            assert o_rew[agent] == m_rew[agent] / MPE_LOCAL_RATIO
            assert o_info[agent]["occupied"] == m_info[agent]["benchmark_data"][3]
            collisions += o_info[agent]["collisions"]
        assert o_trunc == m_trunc
    assert collisions > 0  # the episode exercised the contact forces and the -R2 term
    assert not ours.agents and not mpe.agents


def test_reset_draws_the_same_spawn_as_mpe2_from_the_same_seed():
    mpe = simple_spread_v4.parallel_env(N=3, continuous_actions=True)
    mpe.reset(seed=123)
    ours = NavigationEnv()
    ours.reset(seed=123)
    world = mpe.unwrapped.world
    np.testing.assert_array_equal(ours._pos, mpe_world(mpe)[0])
    np.testing.assert_array_equal(ours._fixed, [q.state.p_pos for q in world.landmarks])


def step_in_place(env):
    """One step with zero force from rest: positions do not move (p' = p + v dt, v = 0)."""
    return env.step({a: np.zeros(2) for a in env.agents})


def test_every_landmark_occupied_gives_r3_to_all():
    env = NavigationEnv()
    env.reset(seed=0)
    landmarks = np.array([[-0.8, 0.0], [0.0, 0.0], [0.8, 0.0]])
    offsets = np.array([[0.03, 0.0], [0.0, -0.05], [0.0, 0.09]])  # all nearest < 0.1
    env.set_state(landmarks + offsets, np.zeros((3, 2)), landmarks)
    _, rewards, *_ = step_in_place(env)
    r1 = -np.sum(np.linalg.norm(offsets, axis=1))  # each landmark's nearest agent is its own
    for agent in env.possible_agents:
        assert rewards[agent] == pytest.approx(r1 + 1.0, rel=1e-12)


def test_one_unoccupied_landmark_withholds_r3():
    env = NavigationEnv()
    env.reset(seed=0)
    landmarks = np.array([[-0.8, 0.0], [0.0, 0.0], [0.8, 0.0]])
    offsets = np.array([[0.03, 0.0], [0.0, -0.05], [0.0, 0.1]])  # 0.1 is not < 0.1
    env.set_state(landmarks + offsets, np.zeros((3, 2)), landmarks)
    _, rewards, _, _, infos = step_in_place(env)
    r1 = -np.sum(np.linalg.norm(offsets, axis=1))
    assert rewards["agent_0"] == pytest.approx(r1, rel=1e-12)
    assert infos["agent_0"]["occupied"] == 2


def test_colliding_agents_receive_minus_r2_each():
    env = NavigationEnv()
    env.reset(seed=0)
    pos = np.array([[0.0, 0.0], [0.2, 0.0], [1.5, 1.5]])  # 0 and 1 overlap (0.2 < 0.3)
    landmarks = np.array([[0.0, 1.0], [1.0, 0.0], [-1.0, -1.0]])
    env.set_state(pos, np.zeros((3, 2)), landmarks)
    _, rewards, _, _, infos = step_in_place(env)
    r1 = -sum(min(np.linalg.norm(p - q) for p in pos) for q in landmarks)
    assert rewards["agent_0"] == pytest.approx(r1 - 10.0, rel=1e-12)
    assert rewards["agent_1"] == pytest.approx(r1 - 10.0, rel=1e-12)
    assert rewards["agent_2"] == pytest.approx(r1, rel=1e-12)
    assert [infos[a]["collisions"] for a in env.possible_agents] == [1, 1, 0]


@pytest.mark.parametrize(("per_partner", "penalty"), [(True, 20.0), (False, 10.0)])
def test_collision_count_per_partner_or_once(per_partner, penalty):
    env = NavigationEnv(per_partner=per_partner)
    env.reset(seed=0)
    pos = np.array([[0.0, 0.0], [0.1, 0.0], [0.05, 0.1]])  # everyone overlaps everyone
    landmarks = np.array([[2.0, 0.0], [0.0, 2.0], [-2.0, 0.0]])
    env.set_state(pos, np.zeros((3, 2)), landmarks)
    _, rewards, *_ = step_in_place(env)
    r1 = -sum(min(np.linalg.norm(p - q) for p in pos) for q in landmarks)
    assert rewards["agent_2"] == pytest.approx(r1 - penalty, rel=1e-12)


def loop_rewards(pos, landmarks, size, radius, r2, r3):
    nearest = [min(np.linalg.norm(p - q) for p in pos) for q in landmarks]
    bonus = r3 if all(d < radius for d in nearest) else 0.0
    hits = [
        sum(1 for j in range(len(pos)) if j != i and np.linalg.norm(pos[i] - pos[j]) < 2 * size)
        for i in range(len(pos))
    ]
    return np.array([-sum(nearest) + bonus - r2 * h for h in hits])


@settings(max_examples=40)
@given(n=st.integers(1, 5), n_land=st.integers(1, 4), seed=st.integers(0, 2**32 - 1))
def test_rewards_match_a_loop_over_agents_and_landmarks(n, n_land, seed):
    rng = np.random.default_rng(seed)
    pos, landmarks = rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(-0.5, 0.5, (n_land, 2))
    everything = np.concatenate([pos, landmarks])
    _, dist = pairwise(pos, everything)
    got, _, _ = navigation_rewards(dist[:, :n], dist[:, n:], 0.15, 0.1, 10.0, 1.0)
    np.testing.assert_allclose(
        got, loop_rewards(pos, landmarks, 0.15, 0.1, 10.0, 1.0), rtol=1e-12, atol=1e-12
    )


def test_observation_layout_matches_a_loop():
    rng = np.random.default_rng(4)
    n, n_land = 4, 3
    pos, vel, landmarks = rng.normal(size=(n, 2)), rng.normal(size=(n, 2)), rng.normal(size=(3, 2))
    delta, _ = pairwise(pos, np.concatenate([pos, landmarks]))
    got = navigation_observations(pos, vel, delta[:, :n], delta[:, n:], other_indices(n))
    for i in range(n):
        want = np.concatenate(
            [
                vel[i],
                pos[i],
                *(landmarks[l] - pos[i] for l in range(n_land)),
                *(pos[j] - pos[i] for j in range(n) if j != i),
            ]
        )
        np.testing.assert_array_equal(got[i], want)


def test_env_observations_are_the_observation_function_of_the_world():
    # The env gathers its observations from the world buffer (D-160); recompute them from
    # the positions with pairwise and navigation_observations.
    n, n_land = 4, 2
    env = NavigationEnv(n_agents=n, n_landmarks=n_land)
    env.reset(seed=5)
    rng = np.random.default_rng(5)
    for _ in range(6):
        obs, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    delta, _ = pairwise(env._pos, np.concatenate([env._pos, env._fixed]))
    want = navigation_observations(env._pos, env._vel, delta[:, :n], delta[:, n:], other_indices(n))
    np.testing.assert_array_equal(np.stack([obs[a] for a in env.possible_agents]), want)


def test_state_is_positions_velocities_landmarks():
    env = NavigationEnv()
    env.reset(seed=2)
    env.step({a: np.full(2, 0.5) for a in env.agents})
    np.testing.assert_array_equal(
        env.state(), np.concatenate([env._pos.ravel(), env._vel.ravel(), env._fixed.ravel()])
    )
    assert env.state().shape == env.state_space.shape == (18,)


def test_out_of_range_actions_are_clipped():
    a, b = NavigationEnv(), NavigationEnv()
    a.reset(seed=9)
    b.reset(seed=9)
    out_a = a.step(
        {
            "agent_0": np.array([4.0, -9.0]),
            "agent_1": np.zeros(2),
            "agent_2": np.array([0.5, 1.0 + 1e-9]),
        }
    )
    out_b = b.step(
        {"agent_0": np.array([1.0, -1.0]), "agent_1": np.zeros(2), "agent_2": np.array([0.5, 1.0])}
    )
    np.testing.assert_array_equal(a._vel, b._vel)
    assert out_a[1] == out_b[1]


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_actions_raise(bad):
    env = NavigationEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step({"agent_0": np.array([bad, 0.0]), "agent_1": np.zeros(2), "agent_2": np.zeros(2)})


def test_time_limit_truncates_everyone_and_step_after_end_raises():
    env = NavigationEnv(max_cycles=3)
    env.reset(seed=0)
    for t in range(3):
        _, _, terms, truncs, _ = step_in_place(env)
        assert not any(terms.values())
        assert all(truncs.values()) == (t == 2)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


@pytest.mark.parametrize(
    "kwargs", [{"n_agents": 0}, {"agent_size": 0.0}, {"max_cycles": 0}, {"render_mode": "human"}]
)
def test_bad_constructor_arguments_raise(kwargs):
    with pytest.raises(ValueError):
        NavigationEnv(**kwargs)


def test_set_state_checks_shapes():
    env = NavigationEnv()
    with pytest.raises(ValueError, match="pos"):
        env.set_state(np.zeros((2, 2)), np.zeros((3, 2)), np.zeros((3, 2)))
