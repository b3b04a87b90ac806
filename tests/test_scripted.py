"""vm3ac_ref.scripted: reference policies, their returns against brute-force rollouts.

Each script's action in a constructed state is computed by hand (a wrong sign or
target changes it), and its returns on the recorded evaluation starts are pinned
to the published references (``experiments/results/baselines.jsonl``).
"""

import itertools
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from vm3ac_ref import cli, scripted
from vm3ac_ref import train as T
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.envs.adapter import ArrayEnv
from vm3ac_ref.envs.navigation import navigation_observations
from vm3ac_ref.envs.navigation import parallel_env as navigation
from vm3ac_ref.envs.particle_env import other_indices
from vm3ac_ref.envs.predator_prey import predator_prey_observations
from vm3ac_ref.envs.registry import make_array_env
from vm3ac_ref.seeding import child_seed, execution_seeds, stream_seed

EPISODES = 10
POLICIES = ("random", "zero", "script")
T_CN3, N_CN3 = 50, 3
# Zero action with no overlapping agents at the spawn: the agents never move, so every step
# pays the reward of the initial positions.  Contact forces of non-overlapping pairs are
# softplus tails (about e^-20 of 100 * 1e-3 at 0.02 beyond contact), hence the tolerance.
STILL_RTOL = 1e-6
# Hand-computed actions: a few float64 products and sums of short decimals.
HAND_ATOL = 1e-12
# The published references: `vm3ac baseline --episodes 100 --seed 0` (docs/replication.md).
BASELINES = Path(__file__).resolve().parents[1] / "experiments" / "results" / "baselines.jsonl"
# A return of a rollout from recorded starts, float64 throughout: identical on one platform;
# the band leaves room for another platform's last-bit rounding, far below a wrong sign or
# target (100 episodes: cn3 +6.17 -> -11.2 with the repulsion reversed; pp2 109.6 -> 35.9,
# pp4 118.4 -> 101.5 aiming at the other predators' centroid instead of the team's).
RETURN_RTOL = 1e-6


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


# ------------------------------------------------- known-answer single steps
def test_navigation_script_force_in_a_constructed_state_is_the_hand_computed_one():
    """Agents 0 and 1 are 0.3 apart (< SAFE_DISTANCE 0.34): each is pushed from the other.

    Agent 0: ``3 (0.1, 0.05) - (0.1, -0.2) + 20 (0.34 - 0.3) (-1, 0) = (-0.6, 0.35)``;
    agent 1: ``3 (0, 0.5) + 20 (0.04) (1, 0) = (0.8, 1.5)``, clipped to (0.8, 1);
    agent 2, far from both: ``3 (0.2, -0.2) = (0.6, -0.6)``.
    """
    env = make_array_env("cn3")
    pos = np.array([[0.0, 0.0], [0.3, 0.0], [-0.8, 0.8]])  # (N, 2)
    vel = np.array([[0.1, -0.2], [0.0, 0.0], [0.0, 0.0]])  # (N, 2)
    marks = np.array([[0.1, 0.05], [0.3, 0.5], [-0.6, 0.6]])  # (L, 2), landmark i nearest i
    obs = navigation_observations(
        pos, vel, pos[None] - pos[:, None], marks[None] - pos[:, None], other_indices(3)
    )  # (N, O)
    x = np.concatenate([pos.ravel(), vel.ravel(), marks.ravel()])  # D-47
    script = scripted.make_policy("script", env, None)
    script.reset(obs, x)
    assert script.target.tolist() == [0, 1, 2]
    want = np.array([[-0.6, 0.35], [0.8, 1.0], [0.6, -0.6]])
    np.testing.assert_allclose(script.act(obs), want, rtol=0, atol=HAND_ATOL)


def _pp_observations(pos, vel, preys, present):
    """Predator-prey observations (D-51) of predators at ``pos (N, 2)``, by their definition."""
    n = pos.shape[0]
    return predator_prey_observations(
        vel, pos[None] - pos[:, None], preys[None] - pos[:, None], present, other_indices(n)
    )  # (N, O)


def test_predator_prey_script_with_c_2_chases_the_prey_nearest_the_teams_centroid():
    """pp2, only preys A = (0.25, 0.25) and B = (0.75, 0.75) present.

    The team's centroid (0.35, 0.45) is nearest A, so both chase A; predator
    0's partner alone, at (0.6, 0.7), is nearest B.  Forces ``3 (A - p) - v``:
    predator 0 ``3 (0.15, 0.05) - (0.1, -0.2) = (0.35, 0.35)``, predator 1
    ``3 (-0.35, -0.45) - (-0.2, -0.4) = (-0.85, -0.95)``.
    """
    env = make_array_env("pp2")
    preys = env.env.preys  # (M, 2), the lattice: site 10 is (0.25, 0.25), site 15 (0.75, 0.75)
    assert preys[10].tolist() == [0.25, 0.25] and preys[15].tolist() == [0.75, 0.75]
    present = np.zeros(16, dtype=bool)
    present[[10, 15]] = True
    pos = np.array([[0.1, 0.2], [0.6, 0.7]])  # (N, 2)
    vel = np.array([[0.1, -0.2], [-0.2, -0.4]])  # (N, 2)
    script = scripted.make_policy("script", env, None)
    obs = _pp_observations(pos, vel, preys, present)
    script.reset(obs, None)
    want = np.array([[0.35, 0.35], [-0.85, -0.95]])
    np.testing.assert_allclose(script.act(obs), want, rtol=0, atol=HAND_ATOL)


def test_predator_prey_script_with_c_1_chases_its_own_nearest_present_prey():
    """pp3: the nearest prey of predator 0, site 5 (-0.25, -0.25), is absent: it chases site 10.

    Predator 0 at (0, 0): present sites 10 (0.25, 0.25) and 15 (0.75, 0.75),
    force ``3 (0.25, 0.25) = (0.75, 0.75)``; predator 1 at (0.7, 0.6) is
    nearest 15: ``3 (0.05, 0.15) - (0.5, 0) = (-0.35, 0.45)``; predator 2 at
    (0.5, 0.2) is nearest 10: ``3 (-0.25, 0.05) = (-0.75, 0.15)``.
    """
    env = make_array_env("pp3")
    preys = env.env.preys  # (M, 2)
    assert preys[5].tolist() == [-0.25, -0.25]
    present = np.zeros(16, dtype=bool)
    present[[10, 15]] = True
    pos = np.array([[0.0, 0.0], [0.7, 0.6], [0.5, 0.2]])  # (N, 2)
    vel = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.0]])  # (N, 2)
    script = scripted.make_policy("script", env, None)
    obs = _pp_observations(pos, vel, preys, present)
    script.reset(obs, None)
    want = np.array([[0.75, 0.75], [-0.35, 0.45], [-0.75, 0.15]])
    np.testing.assert_allclose(script.act(obs), want, rtol=0, atol=HAND_ATOL)


def test_multiwalker_gait_step_in_a_constructed_state_is_the_hand_computed_one():
    """Two walkers after the first (zero) action, leg 0 moving, leg 1 supporting.

    Walker 0 keeps standing on leg 1 (its hip angle 0.2 >= 0.1): targets hip 0
    1.1, knee 0 -0.6, knee 1 min(0.1 + 0.03, 0.1) = 0.1.  Torques before the
    factor 0.5: hip 0 ``0.9 (1.1 - 0.3) - 0.25 (0.4) - [0.9 (0 - 0.1) - 1.5 (-0.2)]
    = 0.41``, hip 1 ``-0.21`` (the hull term only), knee 0 ``4 (-0.6 + 0.5)
    - 0.25 (-0.4) - 15 (0.02) = -0.6``, knee 1 ``4 (0.1 - 0.2) - 0.25 (0.2) - 0.3
    = -0.75``.  Walker 1's supporting hip is behind (0.05 < 0.1): it puts leg 0
    down in the same step, targets hip 0 0.1, both knees 0.1: hip 0
    ``0.9 (0.1 - 0.3) = -0.18``, knee 0 ``4 (0.1 - 0) = 0.4``, knee 1
    ``4 (0.1 - 0.2) = -0.4``, hip 1 0.
    """
    script = scripted.MultiwalkerScript(SimpleNamespace(possible_agents=["w0", "w1"]))
    obs = np.zeros((2, 31))
    # hull angle, angular speed, vx, vy; hip 0, its speed, knee 0 + 1, its speed, contact 0;
    # hip 1, its speed, knee 1 + 1, its speed, contact 1
    obs[0, :14] = [0.1, -0.2, 0.1, 0.02, 0.3, 0.4, -0.5, -0.4, 0, 0.2, 0.1, 0.2, 0.2, 1]
    obs[1, :14] = [0.0, 0.0, 0.1, 0.0, 0.3, 0.0, 0.0, 0.0, 0, 0.05, 0.0, 0.2, 0.0, 1]
    script.reset(obs, None)
    assert np.array_equal(script.act(obs), np.zeros((2, 4)))  # the demo loop's first action
    want = 0.5 * np.array([[0.41, -0.6, -0.21, -0.75], [-0.18, 0.4, 0.0, -0.4]])
    np.testing.assert_allclose(script.act(obs), want, rtol=0, atol=HAND_ATOL)
    assert script.state.tolist() == [script.STAY_ON_ONE_LEG, script.PUT_OTHER_DOWN]


# ------------------------------------------------ returns on recorded starts
def _published(env: str, policy: str) -> dict:
    rows = [json.loads(line) for line in BASELINES.read_text(encoding="utf-8").splitlines()]
    (row,) = [r for r in rows if r["env"] == env and r["policy"] == policy]
    return row


@pytest.mark.parametrize("env", ["cn3", "pp2", "pp3", "pp4"])
def test_script_return_on_the_recorded_starts_is_the_published_reference(env):
    row = _published(env, "script")
    assert (row["seed"], row["eval_seed"], row["env_kwargs"]) == (0, 0, {})
    res = scripted.baseline(env, "script", row["episodes"], seed=0)
    assert res.returns.mean() == pytest.approx(row["return_mean"], rel=RETURN_RTOL)
    assert res.returns.std() == pytest.approx(row["return_std"], rel=RETURN_RTOL, abs=1e-9)


def test_multiwalker_script_returns_on_the_first_recorded_starts_are_pinned():
    """mw3, the first two evaluation starts of root seed 0 (100 episodes take ~30 s).

    Recorded with this code (float64, pettingzoo[sisl]'s Box2D); their mean
    is +50.4 and the 100-episode reference +55.7 (``baselines.jsonl``).
    """
    pytest.importorskip("Box2D", reason="multiwalker needs pettingzoo[sisl] (Box2D)")
    res = scripted.baseline("mw3", "script", 2, seed=0)
    np.testing.assert_allclose(
        res.returns, [90.00979715647797, 10.808528245737154], rtol=RETURN_RTOL
    )


# ------------------------------------------------------------ --eval-seed
def _record_resets(monkeypatch) -> list:
    """Every ``ArrayEnv.reset`` seed from now on, in order."""
    seen, reset = [], ArrayEnv.reset

    def recording(self, seed=None):
        seen.append(seed)
        return reset(self, seed=seed)

    monkeypatch.setattr(ArrayEnv, "reset", recording)
    return seen


def test_baseline_eval_seed_plays_the_starts_of_vm3ac_evaluate_with_that_seed(
    tmp_path, capsys, monkeypatch
):
    out, episodes, key = tmp_path / "run", 4, 5
    train = ["train", "--env", "cn3", "--algo", "ma-sac", "--steps", "20", "--seed", "3"]
    tiny = ["--set", "hidden=8", "batch_size=8", "warmup_steps=10", "eval_episodes=1"]
    assert cli.main([*train, "--out", str(out), *tiny, "--quiet"]) == 0
    seen = _record_resets(monkeypatch)
    args = ["--episodes", str(episodes), "--eval-seed", str(key)]
    assert cli.main(["evaluate", str(out), *args]) == 0
    evaluated = list(seen)
    seen.clear()
    base = ["baseline", "--env", "cn3", "--policy", "zero", "--seed", "3"]
    assert cli.main([*base, *args]) == 0
    assert seen == evaluated and len(seen) == episodes
    assert seen == scripted.evaluation_starts(3, key, episodes, N_CN3).tolist()
    seen.clear()
    assert cli.main([*base, "--episodes", str(episodes)]) == 0  # --eval-seed 0
    assert not set(seen) & set(evaluated)  # other starts: 4 of 2^31 - 1 values
    lines = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    assert [r.get("eval_seed") for r in lines[-2:]] == [key, 0]
