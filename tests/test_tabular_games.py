"""Unit tests of ``tabular.games``: the validated MarkovGame, generators and named games.

References are plain loops over states and joint actions (``itertools.product``).
"""

from __future__ import annotations

import itertools
import subprocess
import sys

import numpy as np
import pytest

from tabular import games as tg

# Probability rows built by hand are exact to rounding ~1e-16.
EXACT = 1e-14


def _valid_parts(n_s=2, n_actions=(2, 3)):
    rng = np.random.default_rng(0)
    k = int(np.prod(n_actions))
    t = rng.dirichlet(np.ones(n_s), size=(n_s, k))  # (S, K, S)
    r = rng.standard_normal((n_s, k))  # (S, K)
    return t, r, n_actions


def test_markov_game_broadcasts_a_shared_reward_and_exposes_its_sizes():
    t, r, n_actions = _valid_parts()
    game = tg.MarkovGame(t, r, n_actions, 0.5)
    assert (game.n_states, game.n_agents, game.n_joint) == (2, 2, 6)
    assert game.rewards.shape == (2, 2, 6)
    for i in range(2):
        assert np.array_equal(game.rewards[i], r)
    assert np.array_equal(game.transitions, t)
    assert game.gamma == 0.5 and game.n_actions == (2, 3)


def test_markov_game_keeps_per_agent_rewards_and_is_read_only():
    t, r, n_actions = _valid_parts()
    per_agent = np.stack([r, -r])  # (N, S, K)
    game = tg.MarkovGame(t, per_agent, list(n_actions), 0.0)
    assert np.array_equal(game.rewards, per_agent)
    assert game.n_actions == (2, 3)
    with pytest.raises(ValueError):
        game.transitions[0, 0, 0] = 1.0
    with pytest.raises(ValueError):
        game.rewards[0, 0, 0] = 1.0
    t[0, 0, 0] = 5.0  # the game holds its own copy
    assert game.transitions[0, 0, 0] != 5.0


def _bad_cases():
    t, r, n = _valid_parts()
    neg = t.copy()
    neg[0, 0] = [1.5, -0.5]
    unnorm = t.copy()
    unnorm[1, 2] *= 1.1
    nan_r = r.copy()
    nan_r[0, 1] = np.nan
    return [
        ((t.tolist(), r, n, 0.5), "transitions: expected a numpy.ndarray"),
        ((t.astype(np.float32), r, n, 0.5), "transitions: expected dtype float64"),
        ((t[0], r, n, 0.5), "transitions: expected 3 dimensions"),
        ((t[:, :4], r, n, 0.5), r"transitions: expected shape \(S, K=6, S\)"),
        ((t[:1], r, n, 0.5), r"transitions: expected shape \(S, K=6, S\)"),
        ((neg, r, n, 0.5), "probabilities must be >= 0"),
        ((unnorm, r, n, 0.5), "must sum to 1"),
        ((t, nan_r, n, 0.5), "rewards: expected finite values"),
        ((t, r[:, :5], n, 0.5), "rewards: expected shape"),
        ((t, np.stack([r] * 3), n, 0.5), "rewards: expected shape"),
        ((t, r, n, 1.0), "gamma: expected 0 <= gamma < 1"),
        ((t, r, n, -0.1), "gamma: expected 0 <= gamma < 1"),
        ((t, r, n, float("nan")), "gamma: expected 0 <= gamma < 1"),
        ((t, r, n, True), "gamma: expected a real number"),
        ((t, r, n, "0.5"), "gamma: expected a real number"),
        ((t, r, (6,), 0.5), "n_actions: expected N >= 2"),
        ((t, r, (2, 0), 0.5), r"n_actions\[1\]: expected a positive int"),
        ((t, r, (2, 3.0), 0.5), r"n_actions\[1\]: expected a positive int"),
        ((t, r, (True, 6), 0.5), r"n_actions\[0\]: expected a positive int"),
        ((t, r, "23", 0.5), "n_actions: expected a sequence of ints"),
    ]


@pytest.mark.parametrize(("args", "message"), _bad_cases())
def test_markov_game_refuses_every_broken_contract_with_a_named_error(args, message):
    with pytest.raises(ValueError, match=message):
        tg.MarkovGame(*args)


def test_check_probability_table_refuses_an_empty_axis():
    with pytest.raises(ValueError, match="non-empty last"):
        tg.check_probability_table(np.zeros((2, 0)), "p")


def test_check_markov_game_refuses_other_objects():
    with pytest.raises(ValueError, match="game: expected a tabular"):
        tg.check_markov_game({"transitions": None})


def test_frozen_copy_is_a_read_only_float64_copy():
    x = np.arange(3.0)
    y = tg.frozen_copy(x)
    assert np.array_equal(x, y) and not y.flags.writeable and y is not x


@pytest.mark.parametrize("n_actions", [(2, 2), (1, 3), (2, 3, 2)])
def test_action_profiles_enumerate_joint_actions_row_major(n_actions):
    expected = np.array(list(itertools.product(*[range(n) for n in n_actions])))
    assert np.array_equal(tg.action_profiles(n_actions), expected)


def test_expected_reward_matches_a_loop():
    t, r, n = _valid_parts()
    game = tg.MarkovGame(t, np.stack([r, 2 * r]), n, 0.5)
    joint = np.random.default_rng(1).dirichlet(np.ones(6), size=2)  # (S, K)
    loop = np.array(
        [
            [sum(joint[s, k] * game.rewards[i, s, k] for k in range(6)) for s in range(2)]
            for i in range(2)
        ]
    )
    assert np.allclose(tg.expected_reward(game, joint), loop, atol=EXACT, rtol=0)
    with pytest.raises(ValueError, match="joint: expected shape"):
        tg.expected_reward(game, joint[:, :3] / joint[:, :3].sum(-1, keepdims=True))


def test_random_game_is_bitwise_reproducible_and_valid():
    a = tg.random_game(np.random.default_rng(7), 3, (2, 3), 0.9, 0.3, 2.0, False)
    b = tg.random_game(np.random.default_rng(7), 3, (2, 3), 0.9, 0.3, 2.0, False)
    c = tg.random_game(np.random.default_rng(8), 3, (2, 3), 0.9, 0.3, 2.0, False)
    assert a.transitions.tobytes() == b.transitions.tobytes()
    assert a.rewards.tobytes() == b.rewards.tobytes()
    assert not np.array_equal(a.transitions, c.transitions)
    assert a.rewards.shape == (2, 3, 6) and not np.array_equal(a.rewards[0], a.rewards[1])
    shared = tg.random_game(np.random.default_rng(7), 3, (2, 3), 0.9)
    assert np.array_equal(shared.rewards[0], shared.rewards[1])


def test_random_game_low_concentration_gives_peaky_transitions():
    peaky = tg.random_game(np.random.default_rng(0), 6, (3, 3), 0.5, concentration=0.1)
    flat = tg.random_game(np.random.default_rng(0), 6, (3, 3), 0.5, concentration=10.0)
    assert peaky.transitions.max(axis=-1).mean() > 0.6 > 0.4 > flat.transitions.max(-1).mean()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"rng": 0}, "rng: expected a numpy.random.Generator"),
        ({"n_states": 0}, "n_states: expected an int >= 1"),
        ({"n_states": 2.0}, "n_states: expected an int >= 1"),
        ({"concentration": 0.0}, "concentration: expected a finite value > 0"),
        ({"reward_scale": -1.0}, "reward_scale: expected a finite value >= 0"),
        ({"gamma": 1.0}, "gamma"),
    ],
)
def test_random_game_refuses_bad_arguments(kwargs, message):
    args = {"rng": np.random.default_rng(0), "n_states": 2, "n_actions": (2, 2), "gamma": 0.5}
    with pytest.raises(ValueError, match=message):
        tg.random_game(**{**args, **kwargs})


@pytest.mark.parametrize("n_agents", [2, 3])
def test_coordination_game_pays_one_iff_all_agents_agree(n_agents):
    game = tg.coordination_game(n_agents, 0.3)
    for k, a in enumerate(itertools.product(range(2), repeat=n_agents)):
        assert game.rewards[0, 0, k] == float(len(set(a)) == 1)
    assert game.n_states == 1 and game.gamma == 0.3
    assert np.all(game.transitions == 1.0)


def test_externality_game_follows_its_specification():
    game = tg.externality_game(0.8)
    for k, (a1, a2) in enumerate(itertools.product(range(2), repeat=2)):
        assert game.transitions[0, k, 1 + a1] == 1.0  # agent 1 picks s1 or s2
        assert game.transitions[1, k, 0] == game.transitions[2, k, 0] == 1.0
        assert game.rewards[0, 0, k] == 0.0 and game.rewards[0, 1, k] == 1.0
        assert game.rewards[1, 2, k] == (1.1 if a2 == 0 else -10.0)
    assert game.gamma == 0.8


def test_tabular_never_imports_vm3ac_ref():
    code = (
        "import sys, tabular.iteration, tabular.information, tabular.improvement; "
        "assert not any(m.split('.')[0] == 'vm3ac_ref' for m in sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
