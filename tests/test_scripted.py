"""vm3ac_ref.scripted: reference policies, their returns against brute-force rollouts."""

import itertools
import json
from types import SimpleNamespace

import numpy as np
import pytest

from vm3ac_ref import cli, scripted
from vm3ac_ref import train as T
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.envs.navigation import parallel_env as navigation
from vm3ac_ref.envs.registry import make_array_env
from vm3ac_ref.seeding import child_seed, execution_seeds, stream_seed

EPISODES = 10
POLICIES = ("random", "zero", "script")
T_CN3, N_CN3 = 50, 3
# Zero action with no overlapping agents at the spawn: the agents never move, so every step
# pays the reward of the initial positions.  Contact forces of non-overlapping pairs are
# softplus tails (about e^-20 of 100 * 1e-3 at 0.02 beyond contact), hence the tolerance.
STILL_RTOL = 1e-6


def test_evaluation_starts_are_the_training_evaluations_reset_seeds():
    config = resolve_config(
        "cn3", "ma-sac", {"hidden": "8", "eval_episodes": 3, "seed": 5}, training=True
    )
    env = make_array_env("cn3")
    dims = T.env_dims(env)
    params = T.new_run(config, dims).state.params
    seen, reset = [], env.reset
    env.reset = lambda seed=None: (seen.append(seed), reset(seed=seed))[1]
    T.evaluate_actor(config, dims, params, env)
    assert seen[:3] == scripted.evaluation_starts(5, 0, 3, N_CN3).tolist()


def still_return(seed: int) -> float | None:
    """The zero-action return of cn3 from reset seed ``seed`` by hand, None if agents overlap."""
    draws = np.random.default_rng(seed).uniform(-1.0, 1.0, (6, 2))  # agents, then landmarks
    p, q = draws[:3], draws[3:]
    if min(np.linalg.norm(p[i] - p[j]) for i, j in itertools.combinations(range(3), 2)) < 0.32:
        return None
    nearest = [min(np.linalg.norm(p[i] - q[l]) for i in range(3)) for l in range(3)]
    bonus = 1.0 if all(d < 0.1 for d in nearest) else 0.0
    return T_CN3 * (bonus - sum(nearest))  # the same reward for every agent: no collision


def test_zero_action_return_is_the_reward_of_the_spawn_times_the_horizon():
    res = scripted.baseline("cn3", "zero", 30, seed=0)
    starts = scripted.evaluation_starts(0, 0, 30, N_CN3)
    pairs = [(r, still_return(int(s))) for r, s in zip(res.returns, starts, strict=True)]
    checked = [(r, w) for r, w in pairs if w is not None]
    assert len(checked) >= 10
    for got, want in checked:
        assert got == pytest.approx(want, rel=STILL_RTOL)


def test_random_policy_return_is_a_rollout_through_the_pettingzoo_api():
    res = scripted.baseline("cn3", "random", 3, seed=2)
    phase = execution_seeds(stream_seed(2, "eval"), 0, N_CN3)
    rng = np.random.default_rng(child_seed(phase.env, 0))
    env = navigation(n_agents=3, n_landmarks=3, max_cycles=T_CN3)
    for got, seed in zip(res.returns, scripted.evaluation_starts(2, 0, 3, N_CN3), strict=True):
        env.reset(seed=int(seed))
        total = 0.0
        for _ in range(T_CN3):
            a = rng.uniform(-1.0, 1.0, size=(3, 2))
            _, rewards, _, _, _ = env.step({f"agent_{i}": a[i] for i in range(3)})
            total += sum(rewards.values()) / 3  # D-92: mean over agents, summed over steps
        assert got == total


def test_navigation_assignment_is_the_minimum_total_distance_matching():
    rng = np.random.default_rng(0)
    env = make_array_env("cn3")
    script = scripted.make_policy("script", env, rng)
    for _ in range(20):
        obs, x = env.reset(seed=int(rng.integers(1 << 30)))
        script.reset(obs, x)
        p, q = x[:6].reshape(3, 2), x[12:18].reshape(3, 2)
        costs = {
            perm: sum(np.linalg.norm(p[i] - q[perm[i]]) for i in range(3))
            for perm in itertools.permutations(range(3))
        }
        best = min(costs, key=costs.get)
        assert tuple(script.target.tolist()) == best


def test_on_cn3_the_script_beats_standing_still_which_beats_random():
    means = {p: scripted.baseline("cn3", p, EPISODES, seed=0).returns.mean() for p in POLICIES}
    assert means["script"] > means["zero"] > means["random"]


@pytest.mark.parametrize("env", ["pp2", "pp3", "pp4"])
def test_on_predator_prey_the_chase_beats_zero_and_random(env):
    means = {p: scripted.baseline(env, p, 3, seed=0).returns.mean() for p in scripted.POLICIES}
    assert means["script"] > max(means["zero"], means["random"])


def test_multiwalker_gait_is_gymnasiums_bipedal_heuristic_for_every_walker():
    pytest.importorskip("Box2D", reason="multiwalker needs pettingzoo[sisl] (Box2D)")
    from gymnasium.envs.box2d.bipedal_walker import BipedalWalkerHeuristics

    env = make_array_env("mw3")
    script = scripted.make_policy("script", env, None)
    obs, x = env.reset(seed=11)
    script.reset(obs, x)
    oracles = [BipedalWalkerHeuristics() for _ in range(3)]
    for h in oracles:
        h.a = np.zeros(4)  # an instance's own array (the class's is shared)
    a = script.act(obs)
    assert np.array_equal(a, np.zeros((3, 4)))  # the demo loop's first action
    done, steps = False, 0
    while not done:
        res = env.step(a)
        obs, done, steps = res.obs, res.terminated or res.truncated, steps + 1
        a = script.act(obs)
        want = np.stack([h.step_heuristic(o) for h, o in zip(oracles, obs, strict=True)])
        assert np.array_equal(a, want), steps
    assert steps > 50


def test_multiwalker_gait_beats_standing_still_which_beats_flailing():
    pytest.importorskip("Box2D", reason="multiwalker needs pettingzoo[sisl] (Box2D)")
    means = {p: scripted.baseline("mw2", p, 3, seed=0).returns.mean() for p in POLICIES}
    assert means["script"] > means["zero"] > means["random"]


def test_policy_and_environment_errors_name_the_choices():
    env = make_array_env("cn3")
    with pytest.raises(ValueError, match="expected one of"):
        scripted.make_policy("clever", env, None)
    with pytest.raises(ValueError, match="episodes"):
        scripted.baseline("cn3", "zero", 0)

    class OtherEnv:
        pass

    game = SimpleNamespace(env=OtherEnv(), n_agents=2, act_dim=1)
    with pytest.raises(ValueError, match="no scripted controller for OtherEnv"):
        scripted.make_policy("script", game, None)


def test_baseline_cli_prints_one_json_line_per_policy(capsys):
    assert (
        cli.main(["baseline", "--env", "cn3", "--policy", "zero", "random", "--episodes", "2"]) == 0
    )
    lines = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    assert [r["policy"] for r in lines] == ["zero", "random"]
    want = scripted.baseline("cn3", "zero", 2).returns.mean()
    assert lines[0]["return_mean"] == want and lines[0]["episodes"] == 2
    assert "mean reward over agents" in lines[0]["return"]
