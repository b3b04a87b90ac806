"""Tests of vm3ac_ref._state: the training state every algorithm shares (D-151).

Evidence used: the checkpoint key format written out by hand; per-buffer
``optim.adam_step`` calls as the reference of ``adam_steps``; non-finite
values planted at a known agent and tensor; bitwise round trips.
"""

from __future__ import annotations

import numpy as np
import pytest

from vm3ac_ref import _state as S
from vm3ac_ref import maddpg, maven, update
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.batch import Dims
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.optim import AdamConfig, adam_step

DIMS = Dims(3, 4, 2, 9)
SMALL = {"hidden": "8,8", "batch_size": 4}
MODULES = {"vm3ac": update, "maddpg": maddpg, "maven": maven}


def _state(algo: str, **overrides):
    """An initial state of ``algo`` on DIMS with tiny networks, and its config."""
    cfg = resolve_config("cn3", algo, SMALL | overrides).algo
    return MODULES[algo].init_state(np.random.default_rng(1), DIMS, cfg), cfg


def _random_grads(state: S.TrainState, rng) -> dict[str, FlatParams]:
    """A random gradient buffer per optimizer, of its layout and dtype."""
    return {
        k: p.with_flat(rng.standard_normal(p.flat.size).astype(p.flat.dtype))
        for k, p in state.params.items()
    }


# -------------------------------------------------------------- checkpoints
@pytest.mark.parametrize(
    ("algo", "overrides", "buffers"),
    [
        ("vm3ac", {}, ("actor", "critic")),
        ("maddpg", {}, ("actor", "critic")),
        ("maven", {"latent_policy": "learned"}, ("actor", "critic", "latent")),
    ],
)
def test_checkpoint_keys_are_the_documented_format_and_round_trip_bitwise(algo, overrides, buffers):
    """Keys params/<buf>, target, adam/<buf>/{m,v,t}, n_updates; the inverse is exact."""
    state, cfg = _state(algo, **overrides)
    rng = np.random.default_rng(2)
    state = S.adam_steps(state, _random_grads(state, rng), buffers, 1e-2)  # nonzero moments
    arrays = S.state_to_arrays(state)
    expected = {"target", "n_updates"} | {f"params/{b}" for b in buffers}
    expected |= {f"adam/{b}/{x}" for b in buffers for x in ("m", "v", "t")}
    assert set(arrays) == expected
    assert arrays["n_updates"].dtype == np.int64 and int(arrays["n_updates"]) == 1
    back = MODULES[algo].state_from_arrays(arrays, DIMS, cfg)
    again = S.state_to_arrays(back)
    for k, v in arrays.items():
        assert v.dtype == again[k].dtype and v.tobytes() == again[k].tobytes(), k
    arrays["params/actor"][0] += 1.0  # the arrays are copies: the state does not move
    assert back.params["actor"].flat[0] != arrays["params/actor"][0]


def test_read_vector_names_the_missing_or_malformed_array():
    """A missing key and a wrong dtype or length raise ValueError naming the key."""
    state, _ = _state("vm3ac")
    layout = state.params["critic"].shapes
    arrays = S.state_to_arrays(state)
    with pytest.raises(ValueError, match="missing array 'params/critic'"):
        S.read_vector({}, "params/critic", layout, "float64")
    with pytest.raises(ValueError, match="params/critic expected float32"):
        S.read_vector(arrays, "params/critic", layout, "float32")
    with pytest.raises(ValueError, match=r"params/critic expected float64 \("):
        S.read_vector(
            {"params/critic": arrays["params/critic"][:-1]}, "params/critic", layout, "f8"
        )


# -------------------------------------------------------------------- steps
def test_adam_steps_moves_only_the_named_buffers_like_adam_step():
    """Each named buffer equals its own adam_step bitwise; the others keep their objects."""
    state, _ = _state("maven", latent_policy="learned")
    grads = _random_grads(state, np.random.default_rng(3))
    before = S.state_to_arrays(state)
    new = S.adam_steps(state, grads, ("actor", "critic"), 1e-3)
    for k in ("actor", "critic"):
        ref, ref_adam = adam_step(
            state.params[k].flat, grads[k].flat, state.adam[k], AdamConfig(1e-3)
        )
        assert new.params[k].flat.tobytes() == ref.tobytes()
        assert new.adam[k].m.tobytes() == ref_adam.m.tobytes() and new.adam[k].t == 1
    assert new.params["latent"] is state.params["latent"] and new.adam["latent"].t == 0
    assert new.target is state.target and new.n_updates == state.n_updates + 1
    latent_only = S.adam_steps(state, grads, ("latent",), 1e-3, count=False)
    assert latent_only.n_updates == state.n_updates and latent_only.adam["latent"].t == 1
    for k, v in S.state_to_arrays(state).items():  # the input state is untouched
        np.testing.assert_array_equal(v, before[k])


def test_polyak_into_target_is_tau_averaging_into_a_new_state():
    """target' = tau source + (1 - tau) target elementwise; params and Adam are kept as objects."""
    state, _ = _state("vm3ac")
    source = np.random.default_rng(4).standard_normal(state.target.flat.size)  # (P_t,)
    new = S.polyak_into_target(state, source, 0.25)
    expected = [0.25 * s + 0.75 * t for s, t in zip(source, state.target.flat, strict=True)]
    np.testing.assert_allclose(new.target.flat, expected, rtol=1e-15, atol=1e-15)
    assert new.params is state.params and new.adam is state.adam
    assert not np.shares_memory(new.target.flat, state.target.flat)


# ----------------------------------------------------------- finite checks
@pytest.mark.parametrize(
    ("shape", "where", "message"),
    [
        ((3,), (2,), "loss_x is not finite for agent 2"),
        ((2, 3), (0, 2), "loss_x is not finite for agent 2"),  # twin critics: agent = last axis
        ((), (), "loss_x is not finite: nan"),
    ],
)
def test_raise_if_nonfinite_names_the_agent_of_the_last_axis(shape, where, message):
    """A NaN planted at a known index is reported with that agent; finite values pass."""
    values = np.zeros(shape)
    S.raise_if_nonfinite("loss_x", values)
    values[where] = np.nan
    with pytest.raises(FloatingPointError, match=message):
        S.raise_if_nonfinite("loss_x", values)


def test_check_gradients_names_tensor_and_agent_modulo_n():
    """An inf in critic 2 of agent 1 (stack index N + 1) names q/W1 and agent 1."""
    state, _ = _state("vm3ac")
    grads = state.params["critic"].zeros_like()
    S.check_gradients("critic", grads, DIMS.n_agents)
    grads["q/W1"][DIMS.n_agents + 1, 0, 0] = np.inf
    with pytest.raises(FloatingPointError, match="gradient critic/q/W1 is not finite for agent 1"):
        S.check_gradients("critic", grads, DIMS.n_agents)


def test_flatten_grads_follows_the_layout_order_and_refuses_gaps():
    """The flat vector is the tensors in layout order; a missing tensor is named."""
    layout = FlatParams.from_arrays({"a/W0": np.zeros((2, 3)), "a/b0": np.zeros((1,))})
    grads = {"a/b0": np.array([7.0]), "a/W0": np.arange(6.0).reshape(2, 3)}
    np.testing.assert_array_equal(S.flatten_grads(layout, grads).flat, [0, 1, 2, 3, 4, 5, 7])
    with pytest.raises(ValueError, match="do not cover the buffer"):
        S.flatten_grads(layout, {"a/W0": grads["a/W0"]})


def test_noise_request_checks_generator_and_batch_size():
    """sample_noise of every algorithm refuses a non-Generator and B < 1 alike."""
    for algo, module in MODULES.items():
        _, cfg = _state(algo)
        with pytest.raises(ValueError, match=r"rng: expected numpy\.random\.Generator"):
            module.sample_noise(np.random.RandomState(0), 4, DIMS, cfg)
        with pytest.raises(ValueError, match="batch_size: expected >= 1"):
            module.sample_noise(np.random.default_rng(0), 0, DIMS, cfg)
