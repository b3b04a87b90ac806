"""Tests of vm3ac_ref.optim: Adam (decision D-04, derivations G15) and the Polyak update (G14).

Evidence used: Kingma & Ba's recurrence written out with plain Python floats
one coordinate at a time; the closed form of the first step; the closed form
``target_k = source + (1 - tau)^k (target_0 - source)`` of repeated averaging.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from vm3ac_ref.optim import AdamConfig, AdamState, adam_init, adam_step, polyak_update

SEQ_RTOL = 1e-13  # scalar vs vectorized Adam: the same operations, rounding only (~1e-16)
FIRST_STEP_RTOL = 1e-12  # first step vs lr g / (|g| + eps): exact up to rounding of sqrt(g^2)
POLYAK_ATOL = 1e-12  # derivations G14: k <= 200 averagings accumulate ~k ulps of O(1) values
ROUND_SLACK = 1e-15  # absolute slack for the rounding of steps of size <= lr <= 0.1
N_EXAMPLES = 30  # Hypothesis examples per property (runtime budget)

grads_st = st.floats(-1e3, 1e3, allow_nan=False).filter(lambda g: abs(g) >= 1e-2)
lr_st = st.floats(1e-5, 1e-1)
seeds = st.integers(0, 2**32 - 1)


def _adam_by_hand(theta, grads_seq, lr, beta1, beta2, eps):
    """Kingma & Ba (2015) Algorithm 1, one coordinate at a time, plain Python floats."""
    theta = [float(t) for t in theta]
    m = [0.0] * len(theta)
    v = [0.0] * len(theta)
    for t, g_t in enumerate(grads_seq, start=1):
        for i, g in enumerate(map(float, g_t)):
            m[i] = beta1 * m[i] + (1.0 - beta1) * g
            v[i] = beta2 * v[i] + (1.0 - beta2) * g * g
            m_hat = m[i] / (1.0 - beta1**t)
            v_hat = v[i] / (1.0 - beta2**t)
            theta[i] = theta[i] - lr * m_hat / (math.sqrt(v_hat) + eps)
    return theta, m, v


# -------------------------------------------------------------------- Adam
@settings(max_examples=N_EXAMPLES)
@given(seed=seeds, p=st.integers(1, 20), lr=lr_st, beta1=st.floats(0.0, 0.99))
@example(seed=0, p=3, lr=3e-4, beta1=0.9)
def test_adam_three_steps_match_hand_recurrence(seed, p, lr, beta1):
    """Three steps (params, moments, t) equal the scalar recurrence written out by hand."""
    rng = np.random.default_rng(seed)
    theta0 = rng.standard_normal(p)  # (P,)
    grads_seq = [rng.standard_normal(p) * 10.0 ** rng.uniform(-3, 3) for _ in range(3)]
    cfg = AdamConfig(lr=lr, beta1=beta1, beta2=0.999, eps=1e-8)
    theta, state = theta0, adam_init(theta0)
    for g in grads_seq:
        theta, state = adam_step(theta, g, state, cfg)
    theta_ref, m_ref, v_ref = _adam_by_hand(theta0, grads_seq, lr, beta1, 0.999, 1e-8)
    np.testing.assert_allclose(theta, theta_ref, rtol=SEQ_RTOL, atol=0)
    np.testing.assert_allclose(state.m, m_ref, rtol=SEQ_RTOL, atol=0)
    np.testing.assert_allclose(state.v, v_ref, rtol=SEQ_RTOL, atol=0)
    assert state.t == 3


@settings(max_examples=N_EXAMPLES)
@given(g=st.lists(grads_st, min_size=1, max_size=8), lr=lr_st)
@example(g=[1.0], lr=1e-5)
def test_adam_first_step_is_lr_sign_g(g, lr):
    """G15: step 1 moves by -lr g / (|g| + eps), within lr eps / |g| of -lr sign(g).

    theta_0 = 0 so that theta_1 is the step itself, free of cancellation.
    """
    g = np.array(g)  # (P,)
    theta0 = np.zeros(g.size)  # (P,)
    cfg = AdamConfig(lr=lr)
    theta1, _ = adam_step(theta0, g, adam_init(theta0), cfg)
    step = theta1 - theta0  # (P,)
    np.testing.assert_allclose(step, -lr * g / (np.abs(g) + cfg.eps), rtol=FIRST_STEP_RTOL)
    assert np.all(np.abs(step + lr * np.sign(g)) <= lr * cfg.eps / np.abs(g) + ROUND_SLACK)


@settings(max_examples=N_EXAMPLES)
@given(seed=seeds, scale=st.floats(1e-2, 1e3))
def test_adam_is_invariant_to_gradient_scale(seed, scale):
    """G15: gradients c g and g give the same steps up to the eps terms.

    With ``s = sqrt(v_hat)`` the two updates are ``lr m_hat / (s + eps)`` and
    ``lr m_hat / (s + eps / c)``; they differ by at most
    ``lr eps |1 - 1/c| |m_hat| / s^2 <= lr eps (1 + 1/c) max|g| / min|g|^2`` per step,
    and the gradients do not depend on the parameters here, so differences add up.
    """
    rng = np.random.default_rng(seed)
    theta0 = rng.standard_normal(6)  # (P,)
    grads_seq = [rng.choice([-1.0, 1.0], 6) * rng.uniform(0.1, 2.0, 6) for _ in range(3)]
    cfg = AdamConfig(lr=1e-3)
    a, b, sa, sb = theta0, theta0, adam_init(theta0), adam_init(theta0)
    g_abs = np.abs(np.array(grads_seq))  # (3, P)
    per_step = cfg.lr * cfg.eps * (1.0 + 1.0 / scale) * g_abs.max() / g_abs.min() ** 2
    for t, g in enumerate(grads_seq, start=1):
        a, sa = adam_step(a, g, sa, cfg)
        b, sb = adam_step(b, scale * g, sb, cfg)
        assert np.max(np.abs(a - b)) <= t * per_step + ROUND_SLACK
    assert np.max(np.abs(a - theta0)) > 1e3 * 3 * per_step  # the steps themselves are not tiny


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_adam_is_pure_and_keeps_dtype(dtype):
    """No input is modified or aliased; params and moments keep the input dtype."""
    rng = np.random.default_rng(4)
    theta = rng.standard_normal(5).astype(dtype)  # (P,)
    g = rng.standard_normal(5).astype(dtype)  # (P,)
    state = AdamState(np.full(5, 0.1, dtype), np.full(5, 0.2, dtype), 2)
    before = [theta.copy(), g.copy(), state.m.copy(), state.v.copy()]
    new, new_state = adam_step(theta, g, state, AdamConfig(lr=1e-2))
    for orig, arr in zip(before, [theta, g, state.m, state.v], strict=True):
        np.testing.assert_array_equal(orig, arr)
    assert state.t == 2 and new_state.t == 3
    assert new.dtype == new_state.m.dtype == new_state.v.dtype == dtype
    for out in (new, new_state.m, new_state.v):
        assert not any(np.shares_memory(out, x) for x in (theta, g, state.m, state.v))
    init = adam_init(theta)
    assert init.t == 0 and init.m.dtype == dtype and not np.any(init.m) and not np.any(init.v)


@pytest.mark.parametrize(
    ("case", "match"),
    [
        ("grad_shape", r"adam_step: params \(4,\), grads \(3,\)"),
        ("grad_dtype", r"grads: expected dtype float64"),
        ("moment_dtype", r"adam_step: moments are float32, params are float64"),
        ("moment_shape", r"moments \(5,\) must have one shape"),
        ("grad_nan", r"grads: expected finite values"),
        ("params_2d", r"params: expected 1 dimensions"),
    ],
)
def test_adam_step_rejects_mismatches(case, match):
    """Shape, dtype and finiteness mismatches raise a ValueError naming them."""
    theta, g, state = np.zeros(4), np.ones(4), adam_init(np.zeros(4))
    if case == "grad_shape":
        g = np.ones(3)
    elif case == "grad_dtype":
        g = g.astype(np.float32)
    elif case == "moment_dtype":
        state = adam_init(np.zeros(4, np.float32))
    elif case == "moment_shape":
        state = adam_init(np.zeros(5))
    elif case == "grad_nan":
        g[2] = np.nan
    else:
        theta = np.zeros((2, 2))
    with pytest.raises(ValueError, match=match):
        adam_step(theta, g, state, AdamConfig())


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"lr": 0.0}, r"AdamConfig.lr: expected a finite value > 0"),
        ({"lr": -1e-3}, r"AdamConfig.lr"),
        ({"lr": float("inf")}, r"AdamConfig.lr"),
        ({"lr": float("nan")}, r"AdamConfig.lr"),
        ({"beta1": 1.0}, r"AdamConfig.beta1: expected in \[0, 1\)"),
        ({"beta1": -0.1}, r"AdamConfig.beta1"),
        ({"beta2": 1.5}, r"AdamConfig.beta2: expected in \[0, 1\)"),
        ({"beta2": float("nan")}, r"AdamConfig.beta2"),
        ({"eps": 0.0}, r"AdamConfig.eps: expected > 0"),
    ],
)
def test_adam_config_rejects_bad_values(kwargs, match):
    """lr must be finite and positive, betas in [0, 1), eps positive."""
    with pytest.raises(ValueError, match=match):
        AdamConfig(**kwargs)


def test_adam_config_defaults_are_d04():
    """D-04 / table:app1: lr 3e-4, betas 0.9 / 0.999, eps 1e-8."""
    cfg = AdamConfig()
    assert (cfg.lr, cfg.beta1, cfg.beta2, cfg.eps) == (3e-4, 0.9, 0.999, 1e-8)


# ------------------------------------------------------------------ Polyak
@settings(max_examples=N_EXAMPLES)
@given(tau=st.floats(1e-3, 1.0 - 1e-3), k=st.integers(1, 200), seed=seeds)
@example(tau=0.005, k=200, seed=0)
def test_polyak_k_updates_follow_closed_form(tau, k, seed):
    """G14: k updates toward a fixed source give source + (1 - tau)^k (target_0 - source)."""
    rng = np.random.default_rng(seed)
    target0, source = rng.standard_normal(7), rng.standard_normal(7)  # (P,)
    target = target0
    for _ in range(k):
        target = polyak_update(target, source, tau)
    expected = source + (1.0 - tau) ** k * (target0 - source)
    np.testing.assert_allclose(target, expected, rtol=0, atol=POLYAK_ATOL)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_polyak_limits_purity_and_dtype(dtype):
    """tau = 1 copies the source, tau = 0 keeps the target, exactly; inputs are untouched."""
    rng = np.random.default_rng(8)
    target, source = rng.standard_normal(5).astype(dtype), rng.standard_normal(5).astype(dtype)
    t_copy, s_copy = target.copy(), source.copy()
    np.testing.assert_array_equal(polyak_update(target, source, 1.0), source)
    np.testing.assert_array_equal(polyak_update(target, source, 0.0), target)
    out = polyak_update(target, source, 0.3)
    assert out.dtype == dtype and not np.shares_memory(out, target)
    np.testing.assert_array_equal(target, t_copy)
    np.testing.assert_array_equal(source, s_copy)


@pytest.mark.parametrize("tau", [-0.1, 1.0001, float("nan"), float("inf")])
def test_polyak_rejects_bad_tau(tau):
    """tau outside [0, 1] (or NaN) is refused."""
    with pytest.raises(ValueError, match=r"tau: expected in \[0, 1\]"):
        polyak_update(np.zeros(3), np.ones(3), tau)


def test_polyak_rejects_shape_or_dtype_mismatch():
    """target and source must share shape and dtype."""
    with pytest.raises(ValueError, match=r"polyak_update: target \(3,\) float64"):
        polyak_update(np.zeros(3), np.ones(4), 0.5)
    with pytest.raises(ValueError, match=r"must match"):
        polyak_update(np.zeros(3), np.ones(3, np.float32), 0.5)


# ------------------------------------------------ D-150: fewer temporaries
def _adam_one_expression_per_line(params, grads, state, cfg):
    """adam_step as first written: each operation a new array (the D-150 reference)."""
    t = state.t + 1
    m = cfg.beta1 * state.m + (1.0 - cfg.beta1) * grads
    v = cfg.beta2 * state.v + (1.0 - cfg.beta2) * grads * grads
    m_hat = m / (1.0 - cfg.beta1**t)
    v_hat = v / (1.0 - cfg.beta2**t)
    return params - cfg.lr * m_hat / (np.sqrt(v_hat) + cfg.eps), m, v


@settings(max_examples=N_EXAMPLES)
@given(
    seed=seeds,
    dtype=st.sampled_from(["float32", "float64"]),
    t=st.integers(0, 10_000),
    lr=lr_st,
    beta1=st.floats(0.0, 0.99),
    beta2=st.floats(0.9, 0.9999),
)
@example(seed=0, dtype="float32", t=0, lr=3e-4, beta1=0.9, beta2=0.999)
def test_adam_with_out_buffers_is_bitwise_the_plain_expression(seed, dtype, t, lr, beta1, beta2):
    """D-150: the out= form performs the same operations, so every bit of the result agrees."""
    rng = np.random.default_rng(seed)
    P = 257
    theta = (rng.standard_normal(P) * 10.0 ** rng.uniform(-3, 3)).astype(dtype)  # (P,)
    g = (rng.standard_normal(P) * 10.0 ** rng.uniform(-6, 4)).astype(dtype)  # (P,)
    g[::7] = 0.0
    state = AdamState(rng.standard_normal(P).astype(dtype), rng.random(P).astype(dtype), t)
    cfg = AdamConfig(lr=lr, beta1=beta1, beta2=beta2)
    new, new_state = adam_step(theta, g, state, cfg)
    ref = _adam_one_expression_per_line(theta, g, state, cfg)
    for got, want in zip((new, new_state.m, new_state.v), ref, strict=True):
        assert got.dtype == want.dtype == np.dtype(dtype)
        assert got.tobytes() == want.tobytes()


@settings(max_examples=N_EXAMPLES)
@given(seed=seeds, dtype=st.sampled_from(["float32", "float64"]), tau=st.floats(0.0, 1.0))
def test_polyak_with_one_temporary_is_bitwise_the_plain_expression(seed, dtype, tau):
    """D-150: ``tau s + (1 - tau) t`` computed into one new array equals the plain expression."""
    rng = np.random.default_rng(seed)
    target, source = (rng.standard_normal(64).astype(dtype) for _ in range(2))  # (P,)
    want = tau * source + (1.0 - tau) * target  # (P,)
    got = polyak_update(target, source, tau)
    assert got.dtype == want.dtype and got.tobytes() == want.tobytes()


def test_adam_update_outputs_survive_later_calls_of_its_reused_work_arrays():
    """The work arrays are reused across calls; what a call returned is never overwritten."""
    from vm3ac_ref.optim import adam_update

    rng = np.random.default_rng(9)
    theta, g = rng.standard_normal(300), rng.standard_normal(300)  # (P,)
    first, first_state = adam_update(theta, g, adam_init(theta), AdamConfig())
    kept = [first.copy(), first_state.m.copy(), first_state.v.copy()]
    adam_update(-theta, 3 * g, first_state, AdamConfig(lr=0.1))
    adam_update(theta[:7], g[:7], adam_init(theta[:7]), AdamConfig())
    for got, want in zip((first, first_state.m, first_state.v), kept, strict=True):
        np.testing.assert_array_equal(got, want)
