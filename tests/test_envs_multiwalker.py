"""Multi-walker adapter: the paper's R1 = 10 d, R2, the drop penalty, truncation at T."""

import numpy as np
import pettingzoo
import pytest

from vm3ac_ref.envs.adapter import ArrayEnv
from vm3ac_ref.envs.multiwalker import (
    MULTIWALKER_ID,
    MultiwalkerEnv,
    make_package_env,
    paper_forward_reward,
)

#: Rewards recomputed from the package's own state: only float rounding of x (~10) may differ.
REWARD_ATOL = 1e-9


def package_state(env):
    base = env.package_env.unwrapped.env  # pettingzoo's MultiWalkerEnv (Box2D world)
    return base.package.position.x, base.prev_shaping.copy(), base


def run_until_end(env, seed, max_steps):
    """Random torques from ``seed``; returns the per-step (rewards, expected R1 + shaping) pairs."""
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    records = []
    for _ in range(max_steps):
        x0, shaping0, base = package_state(env)
        _, rewards, terms, truncs, _ = env.step(
            {a: rng.uniform(-1, 1, 4).astype(np.float32) for a in env.agents}
        )
        x1, shaping1, _ = package_state(env)
        got = np.array([rewards[a] for a in env.possible_agents])
        base_part = 10.0 * (x1 - x0) + (shaping1 - shaping0)  # R1 = 10 d + the package's shaping
        records.append((got, base_part, base.fallen_walkers.copy(), terms, truncs))
        if not env.agents:
            break
    return records


def test_paper_forward_reward_is_thirty_thirteenths():
    assert paper_forward_reward() == pytest.approx(30 / 13, rel=1e-15)  # 10 * SCALE / 130


def test_reward_is_ten_times_the_package_distance_plus_head_shaping():
    env = MultiwalkerEnv(n_walkers=3)
    records = run_until_end(env, seed=3, max_steps=100)
    moving = [(g, b) for g, b, _, terms, _ in records if not any(terms.values())]
    assert len(moving) > 10
    assert max(abs(b).max() for _, b in moving) > 0  # the package moved
    for got, base_part in moving:
        np.testing.assert_allclose(got, base_part, rtol=0, atol=REWARD_ATOL)


@pytest.mark.parametrize("drop_reward", [-10.0, -100.0, 0.0])
def test_fall_costs_r2_locally_and_the_drop_penalty_is_exposed(drop_reward):
    env = MultiwalkerEnv(n_walkers=3, drop_reward=drop_reward)
    records = run_until_end(env, seed=3, max_steps=500)
    got, base_part, fallen, terms, truncs = records[-1]
    assert all(terms.values()) and not any(truncs.values())
    assert fallen.any() and not fallen.all()
    np.testing.assert_allclose(
        got - base_part, -10.0 * fallen + drop_reward, rtol=0, atol=REWARD_ATOL
    )


def test_step_limit_is_a_truncation_not_a_termination():
    env = MultiwalkerEnv(n_walkers=2, max_cycles=5)
    env.reset(seed=0)
    for t in range(5):
        _, _, terms, truncs, _ = env.step({a: np.zeros(4, np.float32) for a in env.agents})
        assert not any(terms.values())
        assert all(truncs.values()) == (t == 4)
    assert env.agents == []
    assert env.package_env.agents  # the package's own limit (T + 1) has not fired
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_array_env_bootstraps_at_the_limit():
    array_env = ArrayEnv(MultiwalkerEnv(n_walkers=2, max_cycles=3))
    array_env.reset(seed=0)
    results = [array_env.step(np.zeros((2, 4))) for _ in range(3)]
    assert [(r.terminated, r.truncated) for r in results] == [(False, False)] * 2 + [(False, True)]
    assert array_env.max_steps == 3


def test_a_fall_on_the_last_allowed_step_is_a_termination():
    fall_step = len(run_until_end(MultiwalkerEnv(n_walkers=3), seed=3, max_steps=500))
    records = run_until_end(MultiwalkerEnv(n_walkers=3, max_cycles=fall_step), 3, fall_step)
    _, _, fallen, terms, truncs = records[-1]
    assert len(records) == fall_step and fallen.any()
    assert all(terms.values()) and not any(truncs.values())


def test_built_through_pettingzoo_make_with_the_paper_settings():
    env = MultiwalkerEnv(n_walkers=4)
    base = env.package_env.unwrapped.env
    assert env.package_env.unwrapped.metadata["name"] == "multiwalker_v10"
    assert MULTIWALKER_ID in pettingzoo.parallel_registry
    assert (base.n_walkers, base.fall_reward, base.terminate_reward) == (4, -10.0, -10.0)
    assert base.forward_reward == paper_forward_reward()
    assert base.local_ratio == 1  # shared_reward=False: R2 stays with the walker that fell
    assert base.terminate_on_fall and not base.remove_on_fall
    assert (env.max_cycles, base.max_cycles) == (500, 501)


def test_without_pettingzoo_make_the_module_parallel_env_is_used(monkeypatch):
    made = make_package_env(n_walkers=2)
    monkeypatch.delattr(pettingzoo, "make")
    fallback = make_package_env(n_walkers=2)
    assert type(fallback) is type(made)
    first, _ = made.reset(seed=5)
    second, _ = fallback.reset(seed=5)
    for agent in first:
        np.testing.assert_array_equal(first[agent], second[agent])


def test_nan_torque_raises_and_large_torque_is_clipped():
    env = MultiwalkerEnv(n_walkers=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step({"walker_0": np.full(4, np.nan), "walker_1": np.zeros(4)})
    twin = MultiwalkerEnv(n_walkers=2)
    twin.reset(seed=0)
    big = env.step({"walker_0": np.full(4, 7.0), "walker_1": -np.full(4, 3.0)})
    unit = twin.step({"walker_0": np.ones(4), "walker_1": -np.ones(4)})
    for agent in big[0]:
        np.testing.assert_array_equal(big[0][agent], unit[0][agent])
