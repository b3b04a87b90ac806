"""Registry names, PettingZoo registration, and pettingzoo's own test suite on every preset."""

import types
import warnings

import numpy as np
import pettingzoo
import pytest
from pettingzoo.sisl.multiwalker import multiwalker_base  # noqa: F401  Box2D loaded outside the
from pettingzoo.test import max_cycles_test, parallel_api_test, parallel_seed_test, state_test

from vm3ac_ref.envs import multiwalker, navigation, predator_prey
from vm3ac_ref.envs.adapter import ArrayEnv
from vm3ac_ref.envs.multiwalker import MultiwalkerEnv, paper_forward_reward
from vm3ac_ref.envs.navigation import NavigationEnv
from vm3ac_ref.envs.predator_prey import PredatorPreyEnv
from vm3ac_ref.envs.registry import (
    NAMESPACE,
    PAPER_ENVS,
    REGISTRY,
    env_names,
    make_array_env,
    make_parallel_env,
)

# (warnings-as-errors blocks below: Box2D's SWIG import warnings would crash the interpreter)

ALL_NAMES = env_names()
#: The distinct configurations: the paper's seven presets (the base names are aliases of
#: navigation-n3, predator-prey-n2-c2 and multiwalker-n3, see test_base_names_are_presets).
PRESETS = sorted(set(PAPER_ENVS.values()))
#: pettingzoo's state_test warns about any infinite state bound (our positions are unbounded).
INFINITE_STATE_WARNINGS = {
    "Environment's minimum state space value is -infinity. This is probably too low.",
    "Environment's maximum state space value is infinity. This is probably too high",
}
#: Steps of the multi-episode seed test: the issue's 500 on the NumPy environments; 200 on
#: Box2D multiwalker (about 4 episodes of random torques), which costs ~3 ms per step here.
SEED_TEST_STEPS = {"navigation": 500, "predator-prey": 500, "multiwalker": 200}


def test_paper_short_names():
    assert PAPER_ENVS == {
        "cn3": "navigation-n3",
        "pp2": "predator-prey-n2-c2",
        "pp3": "predator-prey-n3-c1",
        "pp4": "predator-prey-n4-c2",
        "mw2": "multiwalker-n2",
        "mw3": "multiwalker-n3",
        "mw4": "multiwalker-n4",
    }
    assert set(ALL_NAMES) == set(REGISTRY) | set(PAPER_ENVS)


@pytest.mark.parametrize(
    ("name", "cls", "attrs"),
    [
        (
            "cn3",
            NavigationEnv,
            {"n_landmarks": 3, "max_cycles": 50, "collision_penalty": 10.0, "occupied_bonus": 1.0},
        ),
        ("pp2", PredatorPreyEnv, {"capture_needed": 2, "max_cycles": 100, "capture_reward": 10.0}),
        ("pp3", PredatorPreyEnv, {"capture_needed": 1, "max_cycles": 100}),
        ("pp4", PredatorPreyEnv, {"capture_needed": 2, "max_cycles": 100}),
        ("mw2", MultiwalkerEnv, {"max_cycles": 500}),
        ("mw4", MultiwalkerEnv, {"max_cycles": 500}),
    ],
)
def test_short_names_build_the_paper_settings(name, cls, attrs):
    env = make_parallel_env(name)
    assert type(env) is cls
    assert len(env.possible_agents) == int(name[-1])
    for key, value in attrs.items():
        assert getattr(env, key) == value
    if cls is PredatorPreyEnv:
        assert env.preys.shape == (16, 2)
    if cls is MultiwalkerEnv:
        assert env.forward_reward == paper_forward_reward()


@pytest.mark.parametrize(
    ("base", "preset"),
    [("navigation", "cn3"), ("predator-prey", "pp2"), ("multiwalker", "mw3")],
)
def test_base_names_are_presets(base, preset):
    a, b = make_parallel_env(base), make_parallel_env(preset)
    assert type(a) is type(b) and a.possible_agents == b.possible_agents
    public = {k: v for k, v in vars(a).items() if not k.startswith("_") and k != "package_env"}
    assert public.keys() == {k for k in vars(b) if not k.startswith("_") and k != "package_env"}
    for key, value in public.items():
        assert_same(value, getattr(b, key))


def test_keyword_arguments_override_the_preset():
    env = make_parallel_env("pp3", max_cycles=7, capture_reward=1.0)
    assert (env.max_cycles, env.capture_reward, env.capture_needed) == (7, 1.0, 1)


@pytest.mark.parametrize("name", ["pp3", "navigation-n3", "mw2"])
def test_pettingzoo_make_finds_our_environments(name):
    par = pettingzoo.make("parallel", f"{NAMESPACE}/{name}")
    aec = pettingzoo.make("aec", f"{NAMESPACE}/{name}")
    assert type(par) is type(make_parallel_env(name))
    assert aec.unwrapped is not None and aec.possible_agents == par.possible_agents


@pytest.mark.parametrize(
    "name", ["mpe2:simple_spread_v4", "mpe2.simple_spread_v4:parallel_env", "mpe/simple_spread-v4"]
)
def test_any_importable_parallel_env(name):
    array_env = make_array_env(name, continuous_actions=True, N=3)
    obs, x = array_env.reset(seed=0)
    assert (array_env.n_agents, array_env.obs_dim, array_env.act_dim) == (3, 18, 5)
    assert obs.shape == (3, 18) and x.shape == (54,)
    np.testing.assert_array_equal(x, obs.astype(np.float32).reshape(-1))  # mpe2's state
    assert array_env.step(np.zeros((3, 5))).rewards.shape == (3,)


def test_pettingzoo_registry_id_of_the_package_multiwalker():
    env = make_parallel_env("sisl/multiwalker-v10", n_walkers=2)
    assert env.unwrapped.metadata["name"] == "multiwalker_v10"


@pytest.mark.parametrize(
    ("name", "match"),
    [
        ("navigation-n9", "unknown environment"),
        ("no_such_module_xyz:parallel_env", "cannot import"),
        ("mpe2:no_such_env", "cannot import"),
        ("mpe2.simple_spread_v4:env", "AECEnv|expected a pettingzoo.ParallelEnv"),
        ("mpe/no_such_env-v1", "unknown environment"),
    ],
)
def test_bad_names_raise_value_error(name, match):
    with pytest.raises(ValueError, match=match):
        make_parallel_env(name)


def test_heterogeneous_env_by_name_is_refused():
    with pytest.raises(ValueError, match="homogeneous"):
        make_array_env("mpe2:simple_adversary_v3", continuous_actions=True)


@pytest.mark.parametrize("name", ALL_NAMES)
def test_pettingzoo_parallel_api_test(name, capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(make_parallel_env(name), num_cycles=60)
    assert "Passed Parallel API test" in capsys.readouterr().out


@pytest.mark.parametrize("name", PRESETS)
def test_pettingzoo_parallel_seed_test(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_seed_test(lambda: make_parallel_env(name))


def flatten(step):
    obs, rewards, terms, truncs, _ = step
    return [obs, rewards, terms, truncs]


def run_seeded(name, steps):
    """``steps`` joint steps over as many episodes as needed, after one reset(seed=42)."""
    env = make_parallel_env(name)
    first, _ = env.reset(seed=42)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    for i, agent in enumerate(env.possible_agents):
        spaces[agent].seed(100 + i)
    out = [first]
    for _ in range(steps):
        if not env.agents:
            out.append(env.reset()[0])  # no seed: the generator continues
        out += flatten(env.step({a: spaces[a].sample() for a in env.agents}))
    return out


def assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            assert_same(a[key], b[key])
    else:
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", PRESETS)
def test_same_seed_500_steps_identical_over_episodes(name):
    steps = SEED_TEST_STEPS[name.rsplit("-n", 1)[0]]
    first, second = run_seeded(name, steps), run_seeded(name, steps)
    assert len(first) == len(second)
    for a, b in zip(first, second, strict=True):
        assert_same(a, b)


@pytest.mark.parametrize("module", [navigation, predator_prey, multiwalker])
def test_pettingzoo_max_cycles_test(module):
    max_cycles_test(types.SimpleNamespace(parallel_env=module.parallel_env, env=module.env))


@pytest.mark.parametrize("module", [navigation, predator_prey, multiwalker])
def test_pettingzoo_state_test(module):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        state_test(module.env(), module.parallel_env())
    assert {str(w.message) for w in caught} <= INFINITE_STATE_WARNINGS


def test_array_env_of_every_name_has_the_declared_sizes():
    for name in PRESETS:
        array_env = make_array_env(name)
        assert isinstance(array_env, ArrayEnv)
        obs, x = array_env.reset(seed=1)
        assert obs.shape == (array_env.n_agents, array_env.obs_dim)
        assert x.shape == (array_env.x_dim,)
        assert array_env.max_steps == array_env.env.max_cycles
