"""Continuous predator-prey: capture bookkeeping from hand-placed states, layout, errors."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vm3ac_ref.envs.particle_env import other_indices
from vm3ac_ref.envs.physics import pairwise
from vm3ac_ref.envs.predator_prey import (
    PredatorPreyEnv,
    captures,
    lattice_positions,
    predator_prey_observations,
)

FAR = np.array([5.0, 5.0])  # far from every lattice site (they lie in [-0.75, 0.75]^2)


def place(env, pos, present=None, rounds=0):
    """Predators at ``pos`` at rest: after one zero-force step they are still there."""
    n, m = len(env.possible_agents), env.preys.shape[0]
    present = np.ones(m, dtype=bool) if present is None else present
    env.set_state(np.asarray(pos, dtype=float).reshape(n, 2), np.zeros((n, 2)), present, rounds)


def still(env):
    return env.step({a: np.zeros(2) for a in env.agents})


def make(n=2, c=2):
    env = PredatorPreyEnv(n_predators=n, capture_needed=c)
    env.reset(seed=0)
    return env


def test_lattice_is_4x4_with_spacing_half_centred_on_origin():
    sites = lattice_positions(4, 0.5)
    coords = [-0.75, -0.25, 0.25, 0.75]
    assert sorted(map(tuple, sites)) == sorted(itertools.product(coords, coords))
    assert tuple(sites[1]) == (-0.25, -0.75)  # row-major: site m = row * 4 + column


def test_one_predator_cannot_capture_when_two_are_needed():
    env = make(n=2, c=2)
    prey = env.preys[5]
    place(env, [prey + np.array([0.05, 0.0]), FAR])
    _, rewards, _, _, infos = still(env)
    assert rewards == {"predator_0": 0.0, "predator_1": 0.0}
    assert infos["predator_0"]["captured"] == 0
    assert env.state()[8 + 5] == 1.0  # prey 5 still present


def test_two_predators_at_once_capture_and_remove_the_prey():
    env = make(n=2, c=2)
    prey = env.preys[5]
    place(env, [prey + np.array([0.05, 0.0]), prey + np.array([0.0, -0.1])])  # 0.05 and 0.1 < 0.125
    obs, rewards, *_ = still(env)
    assert rewards == {"predator_0": 10.0, "predator_1": 10.0}
    present = np.ones(16)
    present[5] = 0.0
    np.testing.assert_array_equal(env.state()[8:24], present)
    np.testing.assert_array_equal(obs["predator_1"][-16:], present)
    _, rewards, *_ = still(env)  # the prey is gone: staying there pays nothing
    assert rewards["predator_0"] == 0.0


def test_predators_near_the_prey_at_different_steps_do_not_capture():
    env = make(n=2, c=2)
    prey = env.preys[0]
    place(env, [prey, FAR])
    assert still(env)[1]["predator_0"] == 0.0
    place(env, [FAR, prey])  # the first left, the second arrived: never two at once
    assert still(env)[1]["predator_0"] == 0.0
    assert env.state()[8] == 1.0


def test_capture_radius_is_strict():
    env = make(n=2, c=2)
    prey = env.preys[3]
    place(env, [prey + np.array([0.126, 0.0]), prey - np.array([0.124, 0.0])])
    assert still(env)[1]["predator_0"] == 0.0
    place(env, [prey + np.array([0.124, 0.0]), prey - np.array([0.124, 0.0])])
    assert still(env)[1]["predator_0"] == 10.0


def test_single_predator_captures_when_c_is_one_and_captures_add_up():
    env = make(n=3, c=1)
    place(env, [env.preys[0], env.preys[7], env.preys[15]])
    _, rewards, _, _, infos = still(env)
    assert rewards["predator_2"] == 30.0
    assert infos["predator_2"]["captured"] == 3


def test_full_round_respawns_every_prey_and_doubles_the_reward():
    env = make(n=3, c=1)
    last = np.zeros(16, dtype=bool)
    last[9] = True  # one prey left in round k = 0
    place(env, [env.preys[9], FAR, FAR], present=last)
    _, rewards, _, _, infos = still(env)
    assert rewards["predator_0"] == 10.0
    assert infos["predator_0"]["rounds_done"] == 1
    np.testing.assert_array_equal(env.state()[12:28], np.ones(16))  # all respawned
    place(env, [env.preys[2], FAR, FAR], present=np.ones(16, dtype=bool), rounds=1)
    assert still(env)[1]["predator_1"] == 20.0  # round 1: R1 * 2
    place(env, [env.preys[2], env.preys[3], FAR], present=np.ones(16, dtype=bool), rounds=2)
    assert still(env)[1]["predator_1"] == 2 * 40.0  # round 2: R1 * 4 per capture


def test_two_rounds_of_captures_by_sweeping_the_lattice():
    # Independent route: teleport a C = 1 predator onto every site in turn, 32 steps.
    env = make(n=3, c=1)
    total = 0.0
    for step in range(32):
        place(env, [env.preys[step % 16], FAR, FAR], present=env._present, rounds=env._rounds)
        total += still(env)[1]["predator_0"]
    assert total == 16 * 10.0 + 16 * 20.0
    assert env._rounds == 2


def loop_captures(pos, preys, present, radius, needed):
    return np.array(
        [
            present[m]
            and sum(np.linalg.norm(pos[i] - preys[m]) < radius for i in range(len(pos))) >= needed
            for m in range(len(preys))
        ]
    )


@settings(max_examples=40)
@given(n=st.integers(1, 5), seed=st.integers(0, 2**32 - 1))
def test_captures_match_a_loop(n, seed):
    rng = np.random.default_rng(seed)
    preys = lattice_positions(4, 0.5)
    pos = preys[rng.integers(0, 16, n)] + rng.uniform(-0.2, 0.2, (n, 2))
    present = rng.random(16) < 0.7
    needed = int(rng.integers(1, n + 1))
    _, dist = pairwise(pos, preys)
    np.testing.assert_array_equal(
        captures(dist, present, 0.125, needed), loop_captures(pos, preys, present, 0.125, needed)
    )


@pytest.mark.parametrize("observe_velocity", [True, False])
def test_observation_layout_matches_a_loop(observe_velocity):
    rng = np.random.default_rng(1)
    n, preys = 3, lattice_positions(4, 0.5)
    pos, vel = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    present = rng.random(16) < 0.5
    delta, _ = pairwise(pos, np.concatenate([pos, preys]))
    got = predator_prey_observations(
        vel, delta[:, :n], delta[:, n:], present, other_indices(n), observe_velocity
    )
    for i in range(n):
        want = np.concatenate(
            [
                *([vel[i]] if observe_velocity else []),
                *(pos[j] - pos[i] for j in range(n) if j != i),
                *(preys[m] - pos[i] for m in range(16)),
                present.astype(float),
            ]
        )
        np.testing.assert_array_equal(got[i], want)


@pytest.mark.parametrize("observe_velocity", [True, False])
def test_env_observations_are_the_observation_function_of_the_world(observe_velocity):
    # The env gathers its observations, prey flags included, from the world buffer (D-160).
    n = 3
    env = PredatorPreyEnv(n_predators=n, capture_needed=2, observe_velocity=observe_velocity)
    env.reset(seed=2)
    rng = np.random.default_rng(2)
    env.set_state(rng.uniform(-1, 1, (n, 2)), rng.normal(size=(n, 2)), rng.random(16) < 0.5, 1)
    for _ in range(3):
        obs, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    delta, _ = pairwise(env._pos, np.concatenate([env._pos, env.preys]))
    want = predator_prey_observations(
        env._vel, delta[:, :n], delta[:, n:], env._present, other_indices(n), observe_velocity
    )
    np.testing.assert_array_equal(np.stack([obs[a] for a in env.possible_agents]), want)
    assert 0 < env._present.sum() < 16  # the flags gathered are a mix of present and absent


@pytest.mark.parametrize(("n", "dim"), [(2, 52), (3, 54), (4, 56)])
def test_observation_size_is_fixed(n, dim):
    env = PredatorPreyEnv(n_predators=n, capture_needed=1)
    obs, _ = env.reset(seed=0)
    assert {o.shape for o in obs.values()} == {(dim,)}


def test_predators_spawn_in_the_square_and_preys_start_present():
    env = PredatorPreyEnv(n_predators=4, capture_needed=2)
    env.reset(seed=11)
    assert np.all(np.abs(env._pos) <= 1.0)
    np.testing.assert_array_equal(env._present, np.ones(16, dtype=bool))
    np.testing.assert_array_equal(env._vel, 0.0)


def test_only_the_time_limit_ends_the_episode():
    env = PredatorPreyEnv(max_cycles=4)
    env.reset(seed=0)
    flags = [still(env)[2:4] for _ in range(4)]
    assert [any(t.values()) for t, _ in flags] == [False] * 4
    assert [all(tr.values()) for _, tr in flags] == [False, False, False, True]


def test_capture_needed_must_be_between_one_and_n():
    with pytest.raises(ValueError, match="capture_needed"):
        PredatorPreyEnv(n_predators=2, capture_needed=3)
    with pytest.raises(ValueError, match="capture_needed"):
        PredatorPreyEnv(n_predators=2, capture_needed=0)


def test_nan_action_raises_and_big_action_is_clipped():
    env = make()
    with pytest.raises(ValueError, match="finite"):
        env.step({"predator_0": np.array([np.nan, 0.0]), "predator_1": np.zeros(2)})
    twin = make()
    env.step({"predator_0": np.array([30.0, -2.0]), "predator_1": np.zeros(2)})
    twin.step({"predator_0": np.array([1.0, -1.0]), "predator_1": np.zeros(2)})
    np.testing.assert_array_equal(env._vel, twin._vel)


def test_set_state_checks_present_mask():
    env = make()
    with pytest.raises(ValueError, match="present"):
        env.set_state(np.zeros((2, 2)), np.zeros((2, 2)), np.ones(15, dtype=bool), 0)
