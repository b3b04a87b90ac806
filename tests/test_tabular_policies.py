"""Unit tests of ``tabular.policies``: latent-conditioned tables, joints and marginals.

Every vectorised quantity is compared with a plain loop over states, latents
and joint actions (``itertools.product``).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tabular import policies as tp
from tabular.games import coordination_game, random_game

# Sums of at most 27 products of probabilities: rounding ~1e-16.
EXACT = 1e-14
N_ACTIONS = (2, 3, 2)


def _policy(seed=0, n_states=2, n_actions=N_ACTIONS, n_latents=3):
    return tp.random_policy(np.random.default_rng(seed), n_states, n_actions, n_latents, 0.7)


def _loop_conditional_joint(policy, skip=None):
    n_s, n_z = policy.n_states, policy.n_latents
    profiles = list(itertools.product(*[range(n) for n in policy.n_actions]))
    out = np.zeros((n_s, n_z, len(profiles)))
    for s, z, (k, a) in itertools.product(range(n_s), range(n_z), enumerate(profiles)):
        out[s, z, k] = np.prod(
            [policy.tables[m][s, z, a[m]] for m in range(policy.n_agents) if m != skip]
        )
    return out


def test_latent_policy_exposes_sizes_and_is_read_only():
    policy = _policy()
    assert (policy.n_states, policy.n_latents, policy.n_actions, policy.n_agents) == (
        2,
        3,
        N_ACTIONS,
        3,
    )
    with pytest.raises(ValueError):
        policy.tables[0][0, 0, 0] = 1.0
    with pytest.raises(ValueError):
        policy.prior[0] = 1.0


def _bad_policies():
    good = _policy()
    tables = [np.array(t) for t in good.tables]
    prior = np.array(good.prior)
    wrong_z = [tables[0][:, :2], *tables[1:]]
    wrong_s = [tables[0][:1], *tables[1:]]
    neg = [t.copy() for t in tables]
    neg[1][0, 0, :2] = [1.5, -0.5 - neg[1][0, 0, 2] + 0.0]
    return [
        ((tuple(tables), np.array([0.5, 0.5, 0.0])), "prior: expected p\\(z\\) > 0"),
        ((tuple(tables), prior * 1.1), "prior: each distribution .* must sum to 1"),
        ((tuple(tables), prior.astype(np.float32)), "prior: expected dtype float64"),
        ((tuple(tables[:1]), prior), "tables: expected a sequence of N >= 2"),
        ((np.stack([tables[0]] * 2), prior), "tables: expected a sequence of N >= 2"),
        ((tuple(wrong_z), prior), r"tables\[0\]: expected shape"),
        ((tuple(wrong_s), prior), r"tables\[1\]: expected shape"),
        ((tuple(neg), prior), r"tables\[1\]: probabilities must be >= 0"),
        ((tuple([tables[0][0], *tables[1:]]), prior), r"tables\[0\]: expected 3 dimensions"),
    ]


@pytest.mark.parametrize(("args", "message"), _bad_policies())
def test_latent_policy_refuses_broken_tables_with_a_named_error(args, message):
    with pytest.raises(ValueError, match=message):
        tp.LatentPolicy(*args)


def test_check_policy_refuses_a_mismatched_game_and_other_objects():
    game = random_game(np.random.default_rng(0), 2, (2, 3, 2), 0.5)
    assert tp.check_policy(_policy(), game) is not None
    with pytest.raises(ValueError, match="n_actions=\\(2, 3, 2\\) \\(the game's\\)"):
        tp.check_policy(_policy(n_actions=(2, 2, 2)), game)
    with pytest.raises(ValueError, match="S=2"):
        tp.check_policy(_policy(n_states=3), game)
    with pytest.raises(ValueError, match="policy: expected a tabular"):
        tp.check_policy(None, game)


@pytest.mark.parametrize("bad", [-1, 3, 1.0, True, "0"])
def test_check_agent_refuses_bad_indices(bad):
    with pytest.raises(ValueError, match="expected an agent index in \\[0, 3\\)"):
        tp.check_agent(bad, 3)


def test_uniform_policy_is_uniform_and_checks_its_latent_count():
    policy = tp.uniform_policy(2, (2, 3), 4)
    assert np.all(policy.tables[1] == 1.0 / 3.0) and np.all(policy.prior == 0.25)
    with pytest.raises(ValueError, match="n_latents: expected an int >= 1"):
        tp.uniform_policy(2, (2, 3), 0)


def test_random_policy_respects_the_floor_and_is_bitwise_reproducible():
    a, b = _policy(5), _policy(5)
    assert all(x.tobytes() == y.tobytes() for x, y in zip(a.tables, b.tables, strict=True))
    assert a.prior.tobytes() == b.prior.tobytes()
    assert not np.array_equal(a.tables[0], _policy(6).tables[0])
    floor = 1e-3
    c = tp.random_policy(np.random.default_rng(0), 4, (3, 3), 2, 0.05, floor)
    assert min(t.min() for t in c.tables) >= floor * (1 - EXACT) and c.prior.min() >= floor


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"rng": None}, "rng: expected a numpy.random.Generator"),
        ({"concentration": -1.0}, "concentration"),
        ({"floor": 0.5}, "floor"),
        ({"floor": -0.1}, "floor"),
        ({"n_actions": (2,)}, "n_actions"),
    ],
)
def test_random_policy_refuses_bad_arguments(kwargs, message):
    args = {"rng": np.random.default_rng(0), "n_states": 2, "n_actions": (2, 2), "n_latents": 2}
    with pytest.raises(ValueError, match=message):
        tp.random_policy(**{**args, **kwargs})


def test_with_agent_replaces_one_table_only():
    policy = _policy()
    table = _policy(9).tables[1]
    new = tp.with_agent(policy, 1, table)
    assert np.array_equal(new.tables[1], table)
    assert np.array_equal(new.tables[0], policy.tables[0])
    assert np.array_equal(new.prior, policy.prior)
    with pytest.raises(ValueError, match="expected shape"):
        tp.with_agent(policy, 1, table[:, :1] / table[:, :1].sum(-1, keepdims=True))


def test_marginal_policy_matches_a_loop():
    policy = _policy()
    for i in range(3):
        loop = np.array(
            [
                [
                    sum(policy.prior[z] * policy.tables[i][s, z, a] for z in range(3))
                    for a in range(N_ACTIONS[i])
                ]
                for s in range(2)
            ]
        )
        assert np.allclose(tp.marginal_policy(policy, i), loop, atol=EXACT, rtol=0)


@pytest.mark.parametrize("skip", [None, 0, 1, 2])
def test_conditional_joint_matches_a_loop(skip):
    policy = _policy()
    assert np.allclose(
        tp.conditional_joint(policy, skip), _loop_conditional_joint(policy, skip), atol=EXACT
    )


def test_joint_policy_matches_a_loop_and_sums_to_one():
    policy = _policy()
    loop = np.einsum("z,szk->sk", policy.prior, _loop_conditional_joint(policy))
    joint = tp.joint_policy(policy)
    assert np.allclose(joint, loop, atol=EXACT, rtol=0)
    assert np.allclose(joint.sum(-1), 1.0, atol=EXACT, rtol=0)


def test_pair_joint_matches_a_loop_and_needs_two_agents():
    policy = _policy()
    for i, j in [(0, 1), (2, 0), (1, 2)]:
        loop = np.zeros((2, N_ACTIONS[i], N_ACTIONS[j]))
        for s, z, a, b in itertools.product(
            range(2), range(3), range(N_ACTIONS[i]), range(N_ACTIONS[j])
        ):
            loop[s, a, b] += policy.prior[z] * policy.tables[i][s, z, a] * policy.tables[j][s, z, b]
        assert np.allclose(tp.pair_joint(policy, i, j), loop, atol=EXACT, rtol=0)
    with pytest.raises(ValueError, match="two different agents"):
        tp.pair_joint(policy, 1, 1)


def test_execution_joint_modes_match_loops():
    policy = _policy()
    cond = _loop_conditional_joint(policy)
    assert np.allclose(tp.execution_joint(policy), np.einsum("z,szk->sk", policy.prior, cond))
    for z in range(3):
        assert np.allclose(tp.execution_joint(policy, "fixed", z), cond[:, z], atol=EXACT)
    profiles = list(itertools.product(*[range(n) for n in N_ACTIONS]))
    marg = [tp.marginal_policy(policy, i) for i in range(3)]
    loop = np.array(
        [[np.prod([marg[m][s, a[m]] for m in range(3)]) for a in profiles] for s in range(2)]
    )
    assert np.allclose(tp.execution_joint(policy, "independent"), loop, atol=EXACT, rtol=0)


@pytest.mark.parametrize(
    ("mode", "z", "message"),
    [
        ("broadcast", None, "mode"),
        ("fixed", None, "z: give"),
        ("shared", 0, "z: give"),
        ("fixed", 3, "z: expected an agent index"),
    ],
)
def test_execution_joint_refuses_bad_modes(mode, z, message):
    with pytest.raises(ValueError, match=message):
        tp.execution_joint(_policy(), mode, z)


def test_coordinated_latent_policy_executes_as_expected_in_the_coordination_game():
    game = coordination_game(2)
    table = np.array([[[1.0, 0.0], [0.0, 1.0]]])  # a = z
    policy = tp.LatentPolicy((table, table.copy()), np.array([0.5, 0.5]))
    assert np.allclose(tp.execution_joint(policy) @ game.rewards[0, 0], 1.0)
    assert np.allclose(tp.execution_joint(policy, "independent") @ game.rewards[0, 0], 0.5)


def test_policy_distance_is_the_sup_norm_and_checks_shapes():
    a, b = _policy(0), _policy(1)
    expected = max(np.max(np.abs(x - y)) for x, y in zip(a.tables, b.tables, strict=True))
    assert tp.policy_distance(a, b) == expected and tp.policy_distance(a, a) == 0.0
    with pytest.raises(ValueError, match="identical table shapes"):
        tp.policy_distance(a, _policy(0, n_latents=2))
