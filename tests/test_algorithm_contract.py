"""The contract every algorithm of the registry keeps, checked once for all of them.

Each algorithm of :data:`vm3ac_ref.algorithms.ALGORITHMS` (VM3-AC and its
four reductions, MADDPG, MAVEN) is driven only through its registry record:
its configuration class, its module's API (``init_state``, ``sample_noise``,
``compute_gradients``, ``update_step``, ``polyak_targets``,
``state_to_arrays``, ``state_from_arrays``) and its loop hooks.  Evidence
used: the table:app1 defaults as literals; the closed form of the first Adam
step (G15: ``-lr g / (|g| + eps)`` at t = 1) and of Polyak averaging (G14:
k steps towards a fixed source leave ``(1 - tau)^k`` of the gap), with the
source each algorithm's target follows written here from its buffer layout
(D-110, D-126: V_bar follows V; MADDPG's targets follow both its buffers);
bitwise equality for determinism and resume.  What is particular to one
algorithm stays in its own test file (tests/test_update.py,
tests/test_maddpg.py, tests/test_maven.py).
"""

from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest

from vm3ac_ref.algorithms import ALGORITHMS, ALGOS, algorithm_for, config_class
from vm3ac_ref.batch import Batch, Dims
from vm3ac_ref.buffer import ReplayBuffer
from vm3ac_ref.config import PAPER_PRESETS, VM3ACConfig
from vm3ac_ref.envs.registry import make_array_env

POLYAK_ATOL = 1e-12  # G14: float64 rounding only
ADAM_RTOL = 1e-9  # G15: first Adam step = -lr g / (|g| + eps), float64 rounding only
ADAM_EPS = 1e-8  # D-04
DIMS = Dims(n_agents=3, obs_dim=4, act_dim=2, x_dim=7)
SMALL = {"hidden": (8, 8), "batch_size": 6, "gamma": 0.9}
# Non-default values of each family's own fields, so that every term is exercised.
SPECIFIC = {
    "vm3ac": {"z_dim": 3, "beta": 0.3},
    "maddpg": {"policy_reg": 0.3},
    "maven": {"n_categories": 3, "beta": 0.3, "mi_weight": 0.7, "latent_policy": "learned"},
}
# The keys every update_step's info has (the loss columns of evals.csv, D-144), and more.
INFO_KEYS = {"loss_q", "loss_actor", "loss_v", "entropy", "log_q"}
EXTRA_INFO_KEYS = {"maven": {"loss_mi"}}


def small_config(name: str, **overrides):
    """A small float64 configuration of algorithm ``name``."""
    kind = config_class(name)
    specific = SPECIFIC["vm3ac" if kind is VM3ACConfig else name]
    return kind(**{"algo": name, **SMALL, **specific, **overrides})


def random_transitions(rng: np.random.Generator, dims: Dims, B: int) -> Batch:
    """``B`` random transitions: some terminated, actions in (-1, 1)."""
    N, O, A, X = dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim
    return Batch(
        x=rng.normal(size=(B, X)),
        obs=rng.normal(size=(N, B, O)),
        actions=rng.uniform(-0.99, 0.99, size=(N, B, A)),
        rewards=rng.normal(size=(N, B)),
        x_next=rng.normal(size=(B, X)),
        obs_next=rng.normal(size=(N, B, O)),
        terminated=(rng.random(B) < 0.4).astype(np.float64),
    )


def random_batch(rng: np.random.Generator, alg, cfg, dims: Dims = DIMS):
    """Random transitions as the update takes them.

    The episode latents (ints in [0, 2), a valid category of every MAVEN) are
    given to the algorithm's ``with_latent`` hook, which ignores them unless
    the update reads them.
    """
    batch = random_transitions(rng, dims, cfg.batch_size)
    return alg.with_latent(batch, rng.integers(0, 2, size=cfg.batch_size))


def target_source(name: str, state) -> np.ndarray:
    """The online parameters the target buffer follows, in the target's layout."""
    if name == "maddpg":  # D-110: mu' and Q' follow policy/* then q/*
        return np.concatenate([state.params["actor"].flat, state.params["critic"].flat])
    critic = state.params["critic"]  # V_bar follows V (derivations 1.4 item 8, D-126)
    return critic.flat[critic.slice_of("v")]


def perturbed_target(state, rng: np.random.Generator):
    """``state`` with a target that differs from its source (so Polyak moves it)."""
    moved = state.target.flat + 0.1 * rng.normal(size=state.target.flat.shape)
    return dataclasses.replace(state, target=state.target.with_flat(moved))


def setup(name: str, seed: int, **overrides):
    """``(alg, cfg, state, batch, noise)``: an initial state with a moved target, a batch, noise."""
    alg, cfg = algorithm_for(name), small_config(name, **overrides)
    rng = np.random.default_rng(seed)
    state = perturbed_target(alg.init_state(rng, DIMS, cfg), rng)
    batch = random_batch(rng, alg, cfg)
    return alg, cfg, state, batch, alg.sample_noise(rng, cfg.batch_size, DIMS, cfg)


def test_the_contract_covers_every_algorithm_of_the_registry():
    assert ALGOS == tuple(ALGORITHMS) and len(ALGOS) == 7


# ------------------------------------------------------------------- config
@pytest.mark.parametrize("name", ALGOS)
def test_config_defaults_are_table_app1(name):
    cfg = config_class(name)(algo=name)
    assert (cfg.gamma, cfg.lr, cfg.tau, cfg.batch_size, cfg.hidden) == (
        0.99,
        3e-4,
        0.005,
        128,
        (128, 128),
    )
    assert (cfg.target_update, cfg.dtype) == ("per_step", "float64")  # D-63, D-175


@pytest.mark.parametrize("name", ALGOS)
@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("tau", 0.0, r"expected in \(0, 1\]"),
        ("gamma", 1.0, r"expected in \[0, 1\)"),
        ("lr", 0.0, "expected > 0"),
        ("batch_size", 0, "expected > 0"),
        ("hidden", (), "expected positive widths"),
        ("target_update", "sometimes", "expected one of"),
        ("dtype", "int32", "expected one of"),
    ],
)
def test_config_rejects_bad_shared_values_naming_the_field(name, field, value, message):
    kind = config_class(name)
    with pytest.raises(ValueError, match=rf"{kind.__name__}\.{field}: {message}"):
        kind(**{"algo": name, field: value})


# ------------------------------------------------------------- the step itself
@pytest.mark.parametrize("name", ALGOS)
def test_update_step_is_one_adam_step_per_buffer_then_polyak(name):
    alg, cfg, state, batch, noise = setup(name, 8)
    grads, _ = alg.module.compute_gradients(state, batch, noise, cfg, DIMS)
    new, info = alg.update_step(state, batch, noise, cfg, DIMS)
    assert set(grads) <= set(state.params)
    for k in state.params:
        if k in grads:
            g = grads[k].flat
            expected = state.params[k].flat - cfg.lr * g / (np.abs(g) + ADAM_EPS)  # G15, t = 1
            assert np.allclose(new.params[k].flat, expected, rtol=ADAM_RTOL, atol=0), k
            assert new.adam[k].t == 1
        else:  # e.g. MAVEN's latent policy: moved per episode only (D-127)
            assert new.params[k] is state.params[k] and new.adam[k].t == 0
    source = target_source(name, new)
    expected_target = cfg.tau * source + (1 - cfg.tau) * state.target.flat
    assert np.allclose(new.target.flat, expected_target, rtol=0, atol=POLYAK_ATOL)
    assert new.n_updates == 1 and state.n_updates == 0  # the input state is unchanged
    assert set(info) >= INFO_KEYS | EXTRA_INFO_KEYS.get(name, set())


@pytest.mark.parametrize("name", ALGOS)
def test_per_episode_targets_move_only_through_polyak_targets(name):
    alg, cfg, state, batch, noise = setup(name, 9, target_update="per_episode")
    new, _ = alg.update_step(state, batch, noise, cfg, DIMS)
    assert np.array_equal(new.target.flat, state.target.flat)
    source = target_source(name, new).copy()
    moved = new
    for _ in range(5):
        moved = alg.polyak_targets(moved, cfg)
    closed = source + (1 - cfg.tau) ** 5 * (state.target.flat - source)  # G14
    assert np.allclose(moved.target.flat, closed, rtol=0, atol=POLYAK_ATOL)


@pytest.mark.parametrize("name", ALGOS)
def test_non_finite_loss_raises_floating_point_error_naming_it(name):
    alg, cfg, state, batch, noise = setup(name, 10)
    huge = dataclasses.replace(batch, rewards=np.full_like(batch.rewards, 1e200))
    with pytest.raises(FloatingPointError, match="loss_q is not finite for agent 0"):
        alg.update_step(state, huge, noise, cfg, DIMS)


# ------------------------------------------------------ determinism and resume
def run_steps(name: str, seed: int, n_steps: int, state=None, rng=None):
    """Update steps on fresh batches, each followed by an episode end (latent drawn first)."""
    alg, cfg = algorithm_for(name), small_config(name)
    rng = rng or np.random.default_rng(seed)
    state = state or alg.init_state(rng, DIMS, cfg)
    for _ in range(n_steps):
        batch = random_batch(rng, alg, cfg)
        noise = alg.sample_noise(rng, cfg.batch_size, DIMS, cfg)
        state, _ = alg.update_step(state, batch, noise, cfg, DIMS)
        k = alg.episode_latent(rng, state.params, batch.x[0], cfg, DIMS)
        state, _ = alg.on_episode_end(state, batch.x[0], k, rng.normal(size=3), cfg, DIMS)
    return state, rng


def assert_same_state(alg, a, b):
    arrays_a, arrays_b = alg.state_to_arrays(a), alg.state_to_arrays(b)
    assert set(arrays_a) == set(arrays_b)
    for k in arrays_a:
        assert arrays_a[k].dtype == arrays_b[k].dtype and np.array_equal(arrays_a[k], arrays_b[k])


@pytest.mark.parametrize("name", ALGOS)
def test_same_seed_gives_bitwise_identical_states_and_another_seed_does_not(name):
    a, _ = run_steps(name, 0, 3)
    b, _ = run_steps(name, 0, 3)
    c, _ = run_steps(name, 1, 3)
    assert_same_state(algorithm_for(name), a, b)
    for k in a.params:  # every buffer moved differently, MAVEN's learned latent policy too
        assert not np.array_equal(a.params[k].flat, c.params[k].flat), k


@pytest.mark.parametrize("name", ALGOS)
def test_resume_through_arrays_continues_bitwise(name):
    alg, cfg = algorithm_for(name), small_config(name)
    straight, _ = run_steps(name, 0, 4)
    half, rng = run_steps(name, 0, 2)
    buf = io.BytesIO()
    np.savez(buf, **alg.state_to_arrays(half))
    buf.seek(0)
    with np.load(buf) as saved:
        restored = alg.state_from_arrays(dict(saved), DIMS, cfg)
    resumed, _ = run_steps(name, 0, 2, restored, rng)
    assert_same_state(alg, straight, resumed)


@pytest.mark.parametrize("name", ALGOS)
def test_state_from_arrays_rejects_a_wrong_layout_and_a_missing_array(name):
    alg, cfg = algorithm_for(name), small_config(name)
    arrays = alg.state_to_arrays(alg.init_state(np.random.default_rng(0), DIMS, cfg))
    other = Dims(n_agents=2, obs_dim=4, act_dim=2, x_dim=7)
    with pytest.raises(ValueError, match="params/actor"):
        alg.state_from_arrays(arrays, other, cfg)
    with pytest.raises(ValueError, match="missing"):
        alg.state_from_arrays({k: v for k, v in arrays.items() if k != "target"}, DIMS, cfg)


# ---------------------------------------------------------------------- smoke
@pytest.mark.smoke
@pytest.mark.parametrize("env_name", sorted(PAPER_PRESETS))
@pytest.mark.parametrize("name", ALGOS)
def test_collects_and_updates_on_every_environment_preset(name, env_name):
    """Acting through the hooks, storing, sampling with latents, one update, an episode end."""
    env = make_array_env(env_name)
    dims = Dims(n_agents=env.n_agents, obs_dim=env.obs_dim, act_dim=env.act_dim, x_dim=env.x_dim)
    alg, cfg = algorithm_for(name), small_config(name, hidden=(8,), batch_size=4)
    rng = np.random.default_rng(0)
    state = alg.init_state(rng, dims, cfg)
    buffer = ReplayBuffer(16, dims, cfg.dtype)
    obs, x = env.reset(seed=0)
    k = alg.episode_latent(rng, state.params, x, cfg, dims)
    for _ in range(6):
        z, eps = alg.step_latent(rng, k, cfg), rng.standard_normal((dims.n_agents, 1, dims.act_dim))
        a = alg.policy_act(state.params["actor"], obs[:, None], z, eps, cfg, dims)[:, 0]
        res = env.step(a)
        buffer.add(x, obs, a, res.rewards, res.x, res.obs, res.terminated, res.truncated, k)
        obs, x = res.obs, res.x
        if res.terminated or res.truncated:
            obs, x = env.reset(seed=1)
            k = alg.episode_latent(rng, state.params, x, cfg, dims)
    batch, latent = buffer.sample_with_latent(rng, cfg.batch_size)
    noise = alg.sample_noise(rng, cfg.batch_size, dims, cfg)
    state, info = alg.update_step(state, alg.with_latent(batch, latent), noise, cfg, dims)
    state, _ = alg.on_episode_end(state, x, k, res.rewards, cfg, dims)
    assert state.n_updates == 1 and all(np.isfinite(v) for v in info.values())
