"""Tests of vm3ac_ref.networks and vm3ac_ref.batch: layouts, input builders, validation.

Evidence used: plain Python loops over agents and partners for every batched
input builder (D-68, D-69); the layouts' closed forms.  The MLP engine itself
is tested in tests/test_nn.py.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vm3ac_ref.batch import Batch, Dims, check_batch
from vm3ac_ref.config import VM3ACConfig
from vm3ac_ref.networks import (
    action_columns,
    actor_q_input,
    buffer_layouts,
    init_networks,
    network_specs,
    partner_index,
    policy_forward,
    policy_input,
    q_input,
    qxi_input,
)
from vm3ac_ref.nn import MLPSpec, mlp_init

N_EXAMPLES = 25  # Hypothesis examples per property (runtime budget)

agents = st.integers(1, 4)
seeds = st.integers(0, 2**32 - 1)


def _random_batch(rng, dims: Dims, B: int, dtype=np.float64) -> Batch:
    N, O, A, X = dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim
    return Batch(
        x=rng.standard_normal((B, X)).astype(dtype),
        obs=rng.standard_normal((N, B, O)).astype(dtype),
        actions=rng.uniform(-0.99, 0.99, (N, B, A)).astype(dtype),
        rewards=rng.standard_normal((N, B)).astype(dtype),
        x_next=rng.standard_normal((B, X)).astype(dtype),
        obs_next=rng.standard_normal((N, B, O)).astype(dtype),
        terminated=(rng.random(B) < 0.3).astype(dtype),
    )


# ------------------------------------------------------------ input builders
@settings(max_examples=N_EXAMPLES)
@given(n=st.integers(1, 5))
def test_partner_index_lists_every_other_agent_in_ascending_order(n):
    expected = np.array([[j for j in range(n) if j != i] for i in range(n)]).reshape(n, n - 1)
    np.testing.assert_array_equal(partner_index(n), expected)


@settings(max_examples=N_EXAMPLES)
@given(n=st.integers(2, 4), b=st.integers(1, 5), seed=seeds)
def test_qxi_input_stacks_each_pair_as_in_a_loop_over_partners(n, b, seed):
    rng = np.random.default_rng(seed)
    obs, act = rng.standard_normal((n, b, 3)), rng.standard_normal((n, b, 2))
    inp = qxi_input(obs, act)  # (N, (N-1) B, 2O + A + N)
    for i in range(n):
        partners = [j for j in range(n) if j != i]
        for m, j in enumerate(partners):
            for s in range(b):
                want = np.concatenate([obs[i, s], obs[j, s], act[i, s], np.eye(n)[j]])
                np.testing.assert_array_equal(inp[i, m * b + s], want)


@settings(max_examples=N_EXAMPLES)
@given(n=st.integers(1, 4), b=st.integers(1, 5), seed=seeds, centralized=st.booleans())
def test_actor_q_input_puts_the_live_action_in_the_own_slot_only(n, b, seed, centralized):
    rng = np.random.default_rng(seed)
    dims = Dims(n, 3, 2, 5)
    x, obs = rng.standard_normal((b, 5)), rng.standard_normal((n, b, 3))
    a_own, a_sg = rng.standard_normal((n, b, 2)), rng.standard_normal((n, b, 2))
    inp = actor_q_input(x, obs, a_own, a_sg, centralized)
    cols = action_columns(dims, centralized)  # (N, A)
    for i in range(n):
        if centralized:
            joint = [a_own[i] if k == i else a_sg[k] for k in range(n)]
            want = np.concatenate([x, *joint], axis=-1)
        else:
            want = np.concatenate([obs[i], a_own[i]], axis=-1)
        np.testing.assert_array_equal(inp[i], want)
        np.testing.assert_array_equal(inp[i][:, cols[i]], a_own[i])


@settings(max_examples=N_EXAMPLES)
@given(n=st.integers(1, 4), b=st.integers(1, 5), seed=seeds)
def test_q_input_is_x_then_the_actions_in_agent_order(n, b, seed):
    rng = np.random.default_rng(seed)
    x, obs, act = (rng.standard_normal(s) for s in ((b, 4), (n, b, 3), (n, b, 2)))
    shared = q_input(x, obs, act, True)
    for s in range(b):
        np.testing.assert_array_equal(shared[s], np.concatenate([x[s], *act[:, s]]))
    np.testing.assert_array_equal(q_input(x, obs, act, False), np.concatenate([obs, act], -1))


def test_policy_input_broadcasts_a_shared_latent_and_keeps_per_agent_latents():
    rng = np.random.default_rng(0)
    obs, z = rng.standard_normal((3, 4, 2)), rng.standard_normal((4, 5))
    shared = policy_input(obs, z)
    for i in range(3):
        np.testing.assert_array_equal(shared[i], np.concatenate([obs[i], z], -1))
    z_n = rng.standard_normal((3, 4, 5))
    np.testing.assert_array_equal(policy_input(obs, z_n)[1], np.concatenate([obs[1], z_n[1]], -1))


# ------------------------------------------------------------- parameters
@pytest.mark.parametrize("algo", ["vm3ac", "ma-sac", "ma-ac", "i-sac", "vm3ac-z0"])
def test_layouts_follow_the_algorithm_switches(algo):
    cfg = VM3ACConfig(algo=algo, z_dim=3, hidden=(4,))
    dims = Dims(2, 5, 2, 7)
    specs = network_specs(dims, cfg)
    assert ("qxi" in specs) == cfg.uses_mi
    assert specs["policy"].in_dim == 5 + cfg.latent_dim
    assert specs["q"].in_dim == (7 + 2 * 2 if cfg.centralized else 5 + 2)
    assert specs["v"].in_dim == (7 if cfg.centralized else 5)
    assert specs["q"].out_act == specs["v"].out_act == "none"  # derivations 1.5 item 6, E14
    lay = buffer_layouts(dims, cfg)
    assert lay["critic"]["q/W0"][0] == 4  # the twin critics are one stack of 2N
    assert lay["target"] == {k: v for k, v in lay["critic"].items() if k.startswith("v/")}


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_init_copies_v_into_the_target_and_keeps_the_dtype(dtype):
    cfg = VM3ACConfig(hidden=(6, 6), z_dim=2, dtype=dtype)
    bufs = init_networks(np.random.default_rng(5), Dims(3, 4, 2, 12), cfg)
    critic = bufs["critic"]
    np.testing.assert_array_equal(bufs["target"].flat, critic.flat[critic.slice_of("v")])
    assert all(b.flat.dtype == np.dtype(dtype) for b in bufs.values())
    again = init_networks(np.random.default_rng(5), Dims(3, 4, 2, 12), cfg)
    for k in bufs:
        np.testing.assert_array_equal(bufs[k].flat, again[k].flat)


def test_policy_log_std_stays_in_the_configured_range_for_extreme_outputs():
    cfg = VM3ACConfig(hidden=(4,), z_dim=0, log_std_min=-3.0, log_std_max=0.5)
    rng = np.random.default_rng(2)
    params = mlp_init(rng, MLPSpec(3, (4,), 4), 2)
    params = {k: v * 1e3 for k, v in params.items()}  # saturate the clamp
    mu, log_std, _ = policy_forward(params, rng.standard_normal((2, 50, 3)), cfg)
    assert mu.shape == log_std.shape == (2, 50, 2)
    assert np.all(log_std >= cfg.log_std_min) and np.all(log_std <= cfg.log_std_max)
    assert log_std.min() < cfg.log_std_min + 1e-3 and log_std.max() > cfg.log_std_max - 1e-3


# -------------------------------------------------------------- validation
@pytest.mark.parametrize("field", ["n_agents", "obs_dim", "act_dim", "x_dim"])
@pytest.mark.parametrize("bad", [0, -1, 2.5, True])
def test_dims_refuse_non_positive_or_non_integer_sizes(field, bad):
    kw = {"n_agents": 2, "obs_dim": 3, "act_dim": 2, "x_dim": 6, field: bad}
    with pytest.raises(ValueError, match=field):
        Dims(**kw)


def _bad_batches(batch: Batch):
    yield "obs", dataclasses.replace(batch, obs=batch.obs[:, :-1])
    yield "rewards", dataclasses.replace(batch, rewards=batch.rewards[0])
    yield "x_next", dataclasses.replace(batch, x_next=batch.x_next.astype(np.float32))
    yield "terminated", dataclasses.replace(batch, terminated=batch.terminated + 0.5)
    yield "actions", dataclasses.replace(batch, actions=batch.actions * 3.0)
    yield "x", dataclasses.replace(batch, x=np.full_like(batch.x, np.nan))


def test_check_batch_names_the_offending_field():
    dims = Dims(2, 3, 2, 6)
    batch = _random_batch(np.random.default_rng(0), dims, 5)
    assert check_batch(batch, dims, "float64") == 5
    for name, bad in _bad_batches(batch):
        with pytest.raises(ValueError, match=name):
            check_batch(bad, dims, "float64")
