"""Tests of the MLP engine (vm3ac_ref.nn) and of its oracle (tests/mlp_oracle.py), G1-G3.

Evidence used: central finite differences in float64 with a random upstream
gradient (tests/gradcheck.py) for the oracle's layers and MLP and for the
engine; an independent forward written as a plain loop over agents and
samples; a loop of 1-agent networks against the stacked one; the engine
against the oracle; and the uniform law of decision D-03 checked with a KS test.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from scipy import stats

from tests.gradcheck import GRAD_RTOL, grad_rel_error, grad_rel_errors, numerical_grad, rel_error
from tests.mlp_oracle import (
    linear_backward,
    linear_forward,
    mlp_backward,
    mlp_forward,
    relu_backward,
    relu_forward,
    tanh_forward,
)
from vm3ac_ref import nn as nn_module
from vm3ac_ref.nn import MLPSpec, mlp_apply, mlp_backward_partial, mlp_init, tanh_backward

KINK_MARGIN = 1e-4  # derivations Sec. 5: FD steps (<~3e-5 in a pre-activation) never
# cross a ReLU kink
LOOP_ATOL = 1e-12  # stacked vs per-agent matmul differ only by summation order (~1e-16 each)
FORWARD_ATOL = 1e-12  # plain loop vs matmul: same products, different summation order
KS_PMIN = 1e-3  # KS test of D-03's uniform law; a fixed seed, so this never flakes
VAR_RTOL = 0.03  # sample variance of 65536 uniforms: relative s.e. ~0.4%, 3% is loose
CLOSED_FORM_RTOL = 1e-9  # FD of sin with h = 1e-6: truncation ~1e-12, round-off ~1e-10
F32_TOL = 1e-5  # float32 forward vs float64: a few layers of ~6e-8 rounding each
N_EXAMPLES = 30  # Hypothesis examples per property (runtime budget)
SAME_MATH_ATOL = 1e-13  # engine vs oracle: identical products, in-place bias/ReLU

agents = st.integers(1, 4)
batch = st.integers(1, 16)
width = st.integers(1, 32)
seeds = st.integers(0, 2**32 - 1)


def _hidden_preacts(params: dict, x: np.ndarray) -> list[np.ndarray]:
    """Pre-activations of every ReLU layer, recomputed independently of mlp_forward."""
    n_layers = len(params) // 2
    out, h = [], x
    for k in range(n_layers - 1):
        z = np.einsum("nbi,nio->nbo", h, params[f"W{k}"]) + params[f"b{k}"]  # (N, B, H_k)
        out.append(z)
        h = np.maximum(z, 0.0)
    return out


def _plain_mlp(params: dict, x: np.ndarray, out_act: str) -> np.ndarray:
    """The MLP as a loop over agents and samples with vector-matrix products only."""
    n_agents, n_batch, _ = x.shape
    n_layers = len(params) // 2
    out = np.empty((n_agents, n_batch, params[f"W{n_layers - 1}"].shape[2]))  # (N, B, O)
    for n in range(n_agents):
        for b in range(n_batch):
            h = x[n, b]
            for k in range(n_layers):
                h = h @ params[f"W{k}"][n] + params[f"b{k}"][n, 0]
                h = np.maximum(h, 0.0) if k < n_layers - 1 else h
            out[n, b] = np.tanh(h) if out_act == "tanh" else h
    return out


# ----------------------------------------------------------------- G1: linear
@settings(max_examples=N_EXAMPLES)
@given(n=agents, b=batch, i=width, o=width, seed=seeds)
@example(n=1, b=1, i=1, o=1, seed=0)
def test_linear_backward_matches_finite_differences(n, b, i, o, seed):
    """G1: dW = x^T dy, db = sum_B dy, dx = dy W^T against central differences."""
    rng = np.random.default_rng(seed)
    arrays = {
        "x": rng.standard_normal((n, b, i)),  # (N, B, I)
        "W": rng.standard_normal((n, i, o)),  # (N, I, O)
        "b": rng.standard_normal((n, 1, o)),  # (N, 1, O)
    }
    G = rng.standard_normal((n, b, o))  # (N, B, O) random upstream gradient

    def loss(a):
        return np.sum(G * linear_forward(a["x"], a["W"], a["b"])[0])

    _, cache = linear_forward(arrays["x"], arrays["W"], arrays["b"])
    dx, dW, db = linear_backward(G, cache)
    errors = grad_rel_errors(loss, arrays, {"x": dx, "W": dW, "b": db}, rng)
    assert max(errors.values()) <= GRAD_RTOL, errors


# ------------------------------------------------------------ G2: activations
@settings(max_examples=N_EXAMPLES)
@given(n=agents, b=batch, w=width, seed=seeds)
def test_relu_backward_matches_finite_differences(n, b, w, seed):
    """G2: dx = dy * 1[x > 0], inputs at least KINK_MARGIN away from the kink."""
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, b, w))  # (N, B, W)
    assume(np.min(np.abs(x)) >= KINK_MARGIN)
    G = rng.standard_normal((n, b, w))  # (N, B, W)
    _, mask = relu_forward(x)
    err = grad_rel_error(lambda v: np.sum(G * relu_forward(v)[0]), x, relu_backward(G, mask), rng)
    assert err <= GRAD_RTOL


@settings(max_examples=N_EXAMPLES)
@given(n=agents, b=batch, w=width, scale=st.floats(0.1, 5.0), seed=seeds)
def test_tanh_backward_matches_finite_differences(n, b, w, scale, seed):
    """G2: dx = dy * (1 - tanh(x)^2), including saturated inputs (scale up to 5)."""
    rng = np.random.default_rng(seed)
    x = scale * rng.standard_normal((n, b, w))  # (N, B, W)
    G = rng.standard_normal((n, b, w))  # (N, B, W)
    _, y = tanh_forward(x)
    err = grad_rel_error(lambda v: np.sum(G * tanh_forward(v)[0]), x, tanh_backward(G, y), rng)
    assert err <= GRAD_RTOL


def test_relu_forward_and_mask_are_exact():
    """max(x, 0) and its mask, against np.maximum (0 is taken as inactive at the kink)."""
    x = np.array([[[-2.0, -0.0, 0.0, 1e-300, 3.5]]])  # (1, 1, 5)
    y, mask = relu_forward(x)
    np.testing.assert_array_equal(y, np.maximum(x, 0.0))
    np.testing.assert_array_equal(mask, [[[False, False, False, True, True]]])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_engine_relu_is_bitwise_np_maximum_with_zero(dtype):
    """mlp_apply's ReLU (an array-array maximum with cached zeros, D-197) gives the bytes of
    np.maximum(y, 0.0), signed zeros and NaN included, and leaves its zeros untouched."""
    x = np.array([-2.0, -0.0, 0.0, 1e-30, 3.5, np.nan, -np.inf, np.inf], dtype)[None, :, None]
    params = {  # one input and one hidden unit: the pre-activations are the samples x
        "W0": np.ones((1, 1, 1), dtype),
        "b0": np.full((1, 1, 1), -0.0, dtype),  # x + (-0.0) == x, signed zeros kept
        "W1": np.ones((1, 1, 1), dtype),
        "b1": np.zeros((1, 1, 1), dtype),
    }
    with np.errstate(invalid="ignore"):
        _, (layers, _, _) = mlp_apply(params, x, "none")
        expected = np.maximum(np.matmul(x, params["W0"]) + params["b0"], 0.0)
    hidden = layers[1][0]  # the input of layer 1 = the ReLU output, (1, 8, 1)
    assert hidden.tobytes() == expected.tobytes()
    zeros = nn_module.zeros_like_cached(hidden)
    assert not zeros.flags.writeable and not np.any(zeros)


# ------------------------------------------------------------------ G3: MLP
@settings(max_examples=N_EXAMPLES)
@given(
    n=agents,
    b=batch,
    dims=st.tuples(width, width, width, width),
    out_act=st.sampled_from(["none", "tanh"]),
    seed=seeds,
)
@example(n=2, b=3, dims=(1, 1, 1, 1), out_act="tanh", seed=1)
def test_mlp_backward_matches_finite_differences(n, b, dims, out_act, seed):
    """G3: every parameter of a 2-hidden-layer MLP and its input, against differences."""
    in_dim, h1, h2, out_dim = dims
    rng = np.random.default_rng(seed)
    spec = MLPSpec(in_dim, (h1, h2), out_dim, out_act)
    arrays = {**mlp_init(rng, spec, n), "x": rng.standard_normal((n, b, in_dim))}  # x (N, B, I)
    params = {k: v for k, v in arrays.items() if k != "x"}
    assume(all(np.min(np.abs(z)) >= KINK_MARGIN for z in _hidden_preacts(params, arrays["x"])))
    G = rng.standard_normal((n, b, out_dim))  # (N, B, O) random upstream gradient

    def loss(a):
        p = {k: v for k, v in a.items() if k != "x"}
        return np.sum(G * mlp_forward(p, a["x"], out_act)[0])

    _, cache = mlp_forward(params, arrays["x"], out_act)
    dx, grads = mlp_backward(G, cache)
    errors = grad_rel_errors(loss, arrays, {**grads, "x": dx}, rng)
    assert set(errors) == {"W0", "b0", "W1", "b1", "W2", "b2", "x"}
    assert max(errors.values()) <= GRAD_RTOL, errors


@settings(max_examples=N_EXAMPLES)
@given(n=agents, b=batch, dims=st.tuples(width, width, width), seed=seeds)
def test_mlp_forward_matches_plain_loop(n, b, dims, seed):
    """The stacked forward equals a loop over agents and samples of vector-matrix products."""
    rng = np.random.default_rng(seed)
    in_dim, hidden, out_dim = dims
    params = mlp_init(rng, MLPSpec(in_dim, (hidden, hidden), out_dim), n)
    x = rng.standard_normal((n, b, in_dim))  # (N, B, I)
    for out_act in ("none", "tanh"):
        y, _ = mlp_forward(params, x, out_act)
        np.testing.assert_allclose(y, _plain_mlp(params, x, out_act), rtol=0, atol=FORWARD_ATOL)


@settings(max_examples=N_EXAMPLES)
@given(n=st.integers(2, 4), b=batch, dims=st.tuples(width, width, width), seed=seeds)
def test_stacked_agents_equal_loop_of_single_agents(n, b, dims, seed):
    """Forward and backward over N stacked agents equal N separate 1-agent MLPs."""
    rng = np.random.default_rng(seed)
    in_dim, hidden, out_dim = dims
    params = mlp_init(rng, MLPSpec(in_dim, (hidden, hidden), out_dim), n)
    x = rng.standard_normal((n, b, in_dim))  # (N, B, I)
    G = rng.standard_normal((n, b, out_dim))  # (N, B, O)
    y, cache = mlp_forward(params, x, "tanh")
    dx, grads = mlp_backward(G, cache)
    for i in range(n):
        p_i = {k: v[i : i + 1] for k, v in params.items()}  # each (1, ...)
        y_i, cache_i = mlp_forward(p_i, x[i : i + 1], "tanh")
        dx_i, grads_i = mlp_backward(G[i : i + 1], cache_i)
        np.testing.assert_allclose(y[i : i + 1], y_i, rtol=0, atol=LOOP_ATOL)
        np.testing.assert_allclose(dx[i : i + 1], dx_i, rtol=0, atol=LOOP_ATOL)
        for k, g in grads_i.items():
            np.testing.assert_allclose(grads[k][i : i + 1], g, rtol=0, atol=LOOP_ATOL)


def test_mlp_gradients_have_parameter_shapes():
    """mlp_backward returns one gradient per parameter with that parameter's shape."""
    spec = MLPSpec(3, (5, 4), 2)
    params = mlp_init(np.random.default_rng(0), spec, 3)
    _, cache = mlp_forward(params, np.ones((3, 7, 3)), "none")
    dx, grads = mlp_backward(np.ones((3, 7, 2)), cache)
    assert dx.shape == (3, 7, 3)
    assert {k: g.shape for k, g in grads.items()} == spec.param_shapes(3)


# ---------------------------------------------------- the engine vs the oracle
@settings(max_examples=N_EXAMPLES)
@given(n=agents, b=st.integers(1, 9), seed=seeds, out_act=st.sampled_from(["none", "tanh"]))
def test_mlp_apply_and_its_backward_equal_the_oracle(n, b, seed, out_act):
    rng = np.random.default_rng(seed)
    params = mlp_init(rng, MLPSpec(5, (7, 6), 3, out_act), n)
    x = rng.standard_normal((n, b, 5))
    y_core, cache_core = mlp_forward(params, x, out_act)
    y, cache = mlp_apply(params, x, out_act)
    np.testing.assert_allclose(y, y_core, rtol=0, atol=SAME_MATH_ATOL)
    dy = rng.standard_normal(y.shape)
    dx_core, g_core = mlp_backward(dy, cache_core)
    rows = np.stack([rng.permutation(5)[:2] for _ in range(n)])  # (N, 2) arbitrary rows
    dx, g = mlp_backward_partial(dy, cache, rows, True)
    for k in g_core:
        np.testing.assert_allclose(g[k], g_core[k], rtol=0, atol=SAME_MATH_ATOL)
    expected_dx = np.take_along_axis(dx_core, rows[:, None, :], axis=2)  # (N, B, 2)
    np.testing.assert_allclose(dx, expected_dx, rtol=0, atol=SAME_MATH_ATOL)


def test_mlp_backward_partial_skips_only_what_it_is_told_to():
    rng = np.random.default_rng(3)
    params = mlp_init(rng, MLPSpec(4, (5,), 1), 2)
    y, cache = mlp_apply(params, rng.standard_normal((2, 6, 4)))
    dx, g = mlp_backward_partial(np.ones_like(y), cache, None, False)
    assert dx is None and g == {}


def test_mlp_backward_partial_input_rows_match_finite_differences():
    """G3: the input gradient (needed for dQ/da^i and dmu_xi/da^i) against FD."""
    rng = np.random.default_rng(11)
    params = mlp_init(rng, MLPSpec(6, (8, 8), 2, "tanh"), 3)
    x = rng.standard_normal((3, 4, 6))
    w = rng.standard_normal((3, 4, 2))  # random upstream gradient
    rows = np.array([[0, 5], [2, 3], [1, 4]])  # (N, R)

    def f(x_flat):
        return float((mlp_apply(params, x_flat.reshape(x.shape), "tanh")[0] * w).sum())

    _, cache = mlp_apply(params, x, "tanh")
    dx_rows, _ = mlp_backward_partial(w, cache, rows, False)
    fd_full = numerical_grad(f, x.ravel().copy()).reshape(x.shape)  # (N, B, I)
    fd_rows = np.take_along_axis(fd_full, rows[:, None, :], axis=2)  # (N, B, R)
    assert rel_error(dx_rows, fd_rows) < GRAD_RTOL


@settings(max_examples=N_EXAMPLES)
@given(
    n=agents,
    b=batch,
    dims=st.tuples(width, width, width),
    out_act=st.sampled_from(["none", "tanh"]),
    seed=seeds,
)
def test_mlp_apply_backward_matches_finite_differences(n, b, dims, out_act, seed):
    """G3 on the engine itself: every parameter and the full input, against differences."""
    in_dim, hidden, out_dim = dims
    rng = np.random.default_rng(seed)
    spec = MLPSpec(in_dim, (hidden, hidden), out_dim, out_act)
    arrays = {**mlp_init(rng, spec, n), "x": rng.standard_normal((n, b, in_dim))}
    params = {k: v for k, v in arrays.items() if k != "x"}
    assume(all(np.min(np.abs(z)) >= KINK_MARGIN for z in _hidden_preacts(params, arrays["x"])))
    G = rng.standard_normal((n, b, out_dim))  # (N, B, O)

    def loss(a):
        return np.sum(G * mlp_apply({k: v for k, v in a.items() if k != "x"}, a["x"], out_act)[0])

    _, cache = mlp_apply(params, arrays["x"], out_act)
    all_rows = np.broadcast_to(np.arange(in_dim), (n, in_dim))  # every input column
    dx, grads = mlp_backward_partial(G, cache, all_rows, True)
    errors = grad_rel_errors(loss, arrays, {**grads, "x": dx}, rng)
    assert max(errors.values()) <= GRAD_RTOL, errors


# --------------------------------------------------------- harness controls
def test_gradcheck_recovers_a_closed_form_gradient():
    """numerical_grad of sum(sin(x) * c) is c * cos(x) (the harness itself)."""
    rng = np.random.default_rng(0)
    x, c = rng.standard_normal((3, 4)), rng.standard_normal((3, 4))
    g_hat = numerical_grad(lambda v: np.sum(c * np.sin(v)), x)
    assert rel_error(c * np.cos(x), g_hat) < CLOSED_FORM_RTOL


@pytest.mark.parametrize("size", [12, 5000])
def test_gradcheck_rejects_a_wrong_backward(size):
    """Negative control: a backward that forgets the bias sum or transposes fails the check.

    ``size`` 5000 exercises the directional-derivative branch.
    """
    rng = np.random.default_rng(1)
    x = rng.standard_normal((1, size // 4, 4))  # (1, B, I)
    W, b = rng.standard_normal((1, 4, 4)), rng.standard_normal((1, 1, 4))
    G = rng.standard_normal((1, size // 4, 4))  # (1, B, O)
    dx, dW, _ = linear_backward(G, (x, W))
    assert grad_rel_error(lambda v: np.sum(G * (v @ W + b)), x, G @ W, rng) > 1e-2
    assert grad_rel_error(lambda v: np.sum(G * (x @ v + b)), W, dW.transpose(0, 2, 1), rng) > 1e-2
    assert grad_rel_error(lambda v: np.sum(G * (v @ W + b)), x, dx, rng) <= GRAD_RTOL


# ---------------------------------------------------------- D-03: initialisation
def test_init_same_seed_is_bitwise_identical_and_other_seed_differs():
    """Same seed -> identical bytes; another seed -> different numbers in every tensor."""
    spec = MLPSpec(6, (16, 16), 3, "tanh")
    a = mlp_init(np.random.default_rng(123), spec, 3)
    b = mlp_init(np.random.default_rng(123), spec, 3)
    c = mlp_init(np.random.default_rng(124), spec, 3)
    assert list(a) == ["W0", "b0", "W1", "b1", "W2", "b2"]
    for k in a:
        assert a[k].tobytes() == b[k].tobytes()
        assert not np.any(a[k] == c[k])


def test_init_draws_in_documented_order_and_dtype():
    """D-03: one uniform draw per tensor in order W0, b0, ...; float32 = rounded float64."""
    spec = MLPSpec(4, (100,), 50)
    rng = np.random.default_rng(7)
    expected = {
        "W0": rng.uniform(-0.5, 0.5, (2, 4, 100)),  # fan_in 4
        "b0": rng.uniform(-0.5, 0.5, (2, 1, 100)),
        "W1": rng.uniform(-0.1, 0.1, (2, 100, 50)),  # fan_in 100
        "b1": rng.uniform(-0.1, 0.1, (2, 1, 50)),
    }
    p64 = mlp_init(np.random.default_rng(7), spec, 2, np.float64)
    p32 = mlp_init(np.random.default_rng(7), spec, 2, np.float32)
    for k, v in expected.items():
        np.testing.assert_array_equal(p64[k], v)
        assert p32[k].dtype == np.float32
        np.testing.assert_array_equal(p32[k], v.astype(np.float32))


def test_init_bounds_and_uniform_law():
    """D-03: |W_k| <= 1/sqrt(fan_in_k), the bound is nearly reached, and KS accepts uniform."""
    spec = MLPSpec(64, (256,), 9)
    params = mlp_init(np.random.default_rng(2024), spec, 4)
    for k, fan_in in ((0, 64), (1, 256)):
        bound = 1.0 / np.sqrt(fan_in)
        for name in (f"W{k}", f"b{k}"):
            assert np.max(np.abs(params[name])) <= bound
        assert np.max(np.abs(params[f"W{k}"])) > 0.99 * bound
    w = params["W0"].ravel()  # 65536 draws from U(-1/8, 1/8)
    bound = 1.0 / 8.0
    assert stats.kstest(w, stats.uniform(loc=-bound, scale=2 * bound).cdf).pvalue > KS_PMIN
    np.testing.assert_allclose(np.var(w), bound**2 / 3.0, rtol=VAR_RTOL)


def test_init_law_is_detectably_not_normal():
    """Negative control for the KS test: the same draws are rejected as a normal law."""
    w = mlp_init(np.random.default_rng(2024), MLPSpec(64, (256,), 9), 4)["W0"].ravel()
    normal = stats.norm(scale=np.std(w)).cdf
    assert stats.kstest(w, normal).pvalue < KS_PMIN


# ------------------------------------------------------------------- dtypes
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("out_act", ["none", "tanh"])
def test_dtype_is_preserved(dtype, out_act):
    """Outputs, caches and gradients keep the input dtype; float32 agrees with float64."""
    rng = np.random.default_rng(3)
    spec = MLPSpec(5, (8, 8), 3, out_act)
    p64 = mlp_init(rng, spec, 2)
    x64 = rng.standard_normal((2, 4, 5))  # (N, B, I)
    G64 = rng.standard_normal((2, 4, 3))  # (N, B, O)
    params = {k: v.astype(dtype) for k, v in p64.items()}
    y, cache = mlp_forward(params, x64.astype(dtype), out_act)
    dx, grads = mlp_backward(G64.astype(dtype), cache)
    assert y.dtype == dx.dtype == dtype
    assert all(g.dtype == dtype for g in grads.values())
    y_ref, _ = mlp_forward(p64, x64, out_act)
    np.testing.assert_allclose(y, y_ref, rtol=F32_TOL, atol=F32_TOL)
    for fn in (relu_forward, tanh_forward):
        assert fn(x64.astype(dtype))[0].dtype == dtype


# ------------------------------------------------------------------- errors
def _ok():
    spec = MLPSpec(3, (4,), 2)
    return mlp_init(np.random.default_rng(0), spec, 2), np.zeros((2, 5, 3))


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda p, x: (p, x[0]), r"x: expected 3 dimensions"),
        (lambda p, x: (p, x[:1]), r"x: expected shape \(N=2, B, I=3\)"),
        (lambda p, x: (p, x[..., :2]), r"x: expected shape \(N=2, B, I=3\)"),
        (lambda p, x: ({**p, "W0": p["W0"][:1]}, x), r"b0: expected shape \(N=1"),
        (lambda p, x: ({**p, "W1": p["W1"][0]}, x), r"W1: expected 3 dimensions"),
        (lambda p, x: ({**p, "b0": p["b0"][:, :, :3]}, x), r"b0: expected shape"),
        (lambda p, x: (p, x.astype(np.float32)), r"W0: expected dtype float32"),
        (lambda p, x: (p, x.astype(np.int64)), r"x: expected dtype float32 or float64"),
        (lambda p, x: (p, np.where(x == 0, np.nan, x)), r"x: expected finite values"),
        (lambda p, x: ({**p, "b1": p["b1"] + np.inf}, x), r"b1: expected finite values"),
        (lambda p, x: ({"b0": p["b0"]}, x), r"params: expected keys W0"),
        (lambda p, x: (p, x.tolist()), r"x: expected a numpy.ndarray"),
    ],
)
def test_mlp_forward_rejects_bad_input(mutate, match):
    """Bad shapes, agent counts, dtypes and non-finite values raise a naming ValueError."""
    params, x = mutate(*_ok())
    with pytest.raises(ValueError, match=match):
        mlp_forward(params, x)


def test_mlp_forward_rejects_layer_width_mismatch():
    """A weight whose input width differs from the previous layer's output is named."""
    params, x = _ok()
    params["W1"] = np.zeros((2, 5, 2))
    with pytest.raises(ValueError, match=r"W1: expected shape \(N=2, I=4, O\)"):
        mlp_forward(params, x)


@pytest.mark.parametrize(
    ("W_shape", "b_shape", "W_dtype", "match"),
    [
        ((1, 3, 2), (1, 1, 2), np.float64, r"W: expected shape \(N=2, I=3, O\)"),
        ((2, 5, 2), (2, 1, 2), np.float64, r"W: expected shape \(N=2, I=3, O\)"),
        ((2, 3, 2), (2, 2), np.float64, r"b: expected 3 dimensions"),
        ((2, 3, 2), (2, 1, 3), np.float64, r"b: expected shape \(N=2, 1=1, O=2\)"),
        ((2, 3, 2), (2, 1, 2), np.float32, r"W: expected dtype float64"),
    ],
)
def test_linear_forward_rejects_mismatched_agents_widths_dtypes(W_shape, b_shape, W_dtype, match):
    """x, W and b must agree on agents, widths and dtype: no silent broadcasting or casting."""
    x = np.zeros((2, 4, 3))  # (N, B, I)
    with pytest.raises(ValueError, match=match):
        linear_forward(x, np.zeros(W_shape, dtype=W_dtype), np.zeros(b_shape))


def test_mlp_forward_rejects_bad_out_act():
    """out_act must be 'none' or 'tanh'."""
    params, x = _ok()
    with pytest.raises(ValueError, match=r"out_act: expected one of \('none', 'tanh'\)"):
        mlp_forward(params, x, "relu")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"in_dim": 0, "hidden": (4,), "out_dim": 2}, r"every width must be a positive int"),
        ({"in_dim": 3, "hidden": (4, -1), "out_dim": 2}, r"every width must be a positive int"),
        ({"in_dim": 3, "hidden": (4.0,), "out_dim": 2}, r"every width must be a positive int"),
        ({"in_dim": 3, "hidden": (), "out_dim": 0}, r"every width must be a positive int"),
        ({"in_dim": 3, "hidden": (4,), "out_dim": 2, "out_act": "sigmoid"}, r"MLPSpec.out_act"),
    ],
)
def test_mlp_spec_rejects_bad_config(kwargs, match):
    """MLPSpec validates widths and the output activation at construction."""
    with pytest.raises(ValueError, match=match):
        MLPSpec(**kwargs)


def test_mlp_init_rejects_bad_rng_and_agent_count():
    """mlp_init needs a Generator (no global seeding) and at least one agent."""
    spec = MLPSpec(3, (4,), 2)
    with pytest.raises(ValueError, match=r"rng: expected numpy.random.Generator"):
        mlp_init(np.random.RandomState(0), spec, 2)
    with pytest.raises(ValueError, match=r"n_agents: expected >= 1"):
        mlp_init(np.random.default_rng(0), spec, 0)
