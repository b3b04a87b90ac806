"""Tests of vm3ac_ref.distributions: stable helpers, log-std clamp, tanh-Gaussian, Gaussian q.

Evidence used: central finite differences in float64 through random linear
functionals (derivations G4, G5, G6); ``scipy.stats.norm.logpdf`` plus an
extended-precision ``-2 log cosh u`` as an independent log-density;
``scipy.integrate.quad`` for the normalisation on (-1, 1); ``np.logaddexp``
for softplus.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy import integrate, stats

from tests.gradcheck import GRAD_RTOL, grad_rel_error, grad_rel_errors
from vm3ac_ref.distributions import (
    LOG_STD_MAX,
    LOG_STD_MIN,
    clamp_log_std,
    clamp_log_std_backward,
    gaussian_log_q,
    gaussian_log_q_backward,
    log1m_tanh_sq,
    softplus,
    squashed_gaussian_backward,
    squashed_gaussian_log_prob,
    squashed_gaussian_sample,
)

STABLE_RTOL = 1e-14  # float64 stable forms vs 64-bit-mantissa references: a few ulps
STABLE_ATOL = 1e-13  # absolute floor for values near 0 (ulp of |u| <= 20 is ~4e-15)
EVEN_ATOL = 1e-13  # log1m_tanh_sq(u) - log1m_tanh_sq(-u): rounding of log 2 +- u only
LOGPDF_ATOL = 1e-9  # scipy recomputes eps = (u - mu) / sigma: rounding of u times 1/sigma <= e^5
LOGPDF_RTOL = 1e-12  # relative part of the same comparison (values up to ~100 nats)
QUAD_EPSABS, QUAD_EPSREL = 1e-13, 1e-12  # what quad is asked for (it reports ~1e-13)
QUAD_TOL = 1e-8  # normalisation bar of the brief, far above the quadrature error
SATURATION_ATOL = 1e-7  # at |raw| = 10 the clamp is 3.5 (1 - tanh 10) ~ 1.4e-8 from its bound
SAT_GRAD_RTOL = 1e-12  # exp of a log accurate to ~1e-14 absolute: relative error ~1e-14
NAIVE_GAP = 20.0  # nats: the log(1 - a^2 + 1e-6) hack at |u| = 20 is off by more than this
F32_RTOL = 1e-5  # float32 results vs float64 references: ~10 ulps of float32
F32_ATOL = 1e-6  # absolute floor for float32 values near 0
N_EXAMPLES = 30  # Hypothesis examples per property (runtime budget)

agents = st.integers(1, 4)
batch = st.integers(1, 16)
act_dim = st.integers(1, 32)
seeds = st.integers(0, 2**32 - 1)


def _log1m_tanh_sq_ref(u) -> np.ndarray:
    """log(1 - tanh(u)^2) = -2 log cosh u in extended precision (np.longdouble)."""
    return -2.0 * np.log(np.cosh(np.asarray(u, dtype=np.longdouble)))


def _policy_inputs(rng, n, b, a, mu_scale=2.0):
    mu = mu_scale * rng.standard_normal((n, b, a))  # (N, B, A)
    log_std = rng.uniform(LOG_STD_MIN, LOG_STD_MAX, (n, b, a))  # (N, B, A)
    eps = rng.standard_normal((n, b, a))  # (N, B, A)
    return mu, log_std, eps


# ----------------------------------------------------------- stable helpers
def test_softplus_matches_logaddexp_at_extremes():
    """softplus(x) = log(1 + e^x) = logaddexp(0, x), finite at +-1000 without overflow."""
    x = np.array([-1000.0, -40.0, -1.0, 0.0, 1e-300, 1.0, 40.0, 700.0, 1000.0])
    np.testing.assert_allclose(softplus(x), np.logaddexp(0.0, x), rtol=STABLE_RTOL, atol=0)


@settings(max_examples=N_EXAMPLES)
@given(u=st.floats(-20.0, 20.0))
@example(u=20.0)
@example(u=-20.0)
@example(u=0.0)
def test_log1m_tanh_sq_matches_extended_precision(u):
    """log(1 - tanh^2 u) against -2 log cosh u in long double, |u| <= 20."""
    ref = float(_log1m_tanh_sq_ref(u))
    got = float(log1m_tanh_sq(np.array([u]))[0])
    assert abs(got - ref) <= STABLE_ATOL + STABLE_RTOL * abs(ref)


def test_log1m_tanh_sq_matches_abs_identity_far_out():
    """-2 (|u| + log1p(e^{-2|u|}) - log 2) for |u| up to 1e5: finite and equal."""
    u = np.array([-1e5, -700.0, -50.0, -20.0, 20.0, 50.0, 700.0, 1e5])
    ref = -2.0 * (np.abs(u) + np.log1p(np.exp(-2.0 * np.abs(u))) - np.log(2.0))
    got = log1m_tanh_sq(u)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, ref, rtol=STABLE_RTOL, atol=0)


@settings(max_examples=N_EXAMPLES)
@given(u=st.floats(-1e4, 1e4))
def test_log1m_tanh_sq_is_even(u):
    """1 - tanh^2 is even, so the stable form must be even too (it is not symmetric in code)."""
    pair = log1m_tanh_sq(np.array([u, -u]))
    assert abs(pair[0] - pair[1]) <= EVEN_ATOL * max(1.0, abs(u))


def test_naive_log1m_hack_is_off_by_more_than_20_nats_at_u20():
    """Documentation test: log(1 - a^2 + 1e-6) at |u| = 20 misses the true value by > 20 nats.

    In float64 tanh(20) rounds to 1, so the hack returns log(1e-6) = -13.8 while
    the true value is -2 (20 - log 2 + log1p(e^-40)) = -38.6; the exact form without
    the 1e-6 is log(0) = -inf.
    """
    u = np.array([-20.0, 20.0])
    a = np.tanh(u)
    naive = np.log(1.0 - a * a + 1e-6)
    truth = _log1m_tanh_sq_ref(u).astype(np.float64)
    assert np.all(naive - truth > NAIVE_GAP)
    with np.errstate(divide="ignore"):
        assert np.all(np.isneginf(np.log(1.0 - a * a)))
    np.testing.assert_allclose(log1m_tanh_sq(u), truth, rtol=STABLE_RTOL)


def test_stable_helpers_keep_float32():
    """float32 in, float32 out, and close to the float64 reference."""
    u = np.array([-20.0, -3.0, 0.5, 20.0], dtype=np.float32)
    assert softplus(u).dtype == np.float32 and log1m_tanh_sq(u).dtype == np.float32
    ref = _log1m_tanh_sq_ref(u.astype(np.float64)).astype(np.float64)
    np.testing.assert_allclose(log1m_tanh_sq(u), ref, rtol=F32_RTOL, atol=F32_ATOL)


# ---------------------------------------------------------- G4: log-std clamp
@settings(max_examples=N_EXAMPLES)
@given(n=agents, b=batch, a=act_dim, seed=seeds)
def test_clamp_log_std_backward_matches_finite_differences(n, b, a, seed):
    """G4: d l / d raw = (hi - lo) / 2 (1 - tanh(raw)^2), random upstream gradient."""
    rng = np.random.default_rng(seed)
    raw = 2.0 * rng.standard_normal((n, b, a))  # (N, B, A)
    G = rng.standard_normal((n, b, a))  # (N, B, A)
    _, cache = clamp_log_std(raw)
    err = grad_rel_error(
        lambda v: np.sum(G * clamp_log_std(v)[0]), raw, clamp_log_std_backward(G, cache), rng
    )
    assert err <= GRAD_RTOL


def test_clamp_log_std_range_midpoint_and_monotone():
    """D-05: values in (lo, hi), midpoint at raw = 0, increasing, tending to the bounds."""
    raw = np.linspace(-10.0, 10.0, 2001)
    log_std, _ = clamp_log_std(raw)
    assert np.all((log_std > LOG_STD_MIN) & (log_std < LOG_STD_MAX))
    assert np.all(np.diff(log_std) > 0.0)
    assert clamp_log_std(np.array([0.0]))[0][0] == pytest.approx(0.5 * (LOG_STD_MIN + LOG_STD_MAX))
    np.testing.assert_allclose(log_std[[0, -1]], [LOG_STD_MIN, LOG_STD_MAX], atol=SATURATION_ATOL)
    custom, _ = clamp_log_std(np.array([0.0], dtype=np.float32), lo=-1.0, hi=3.0)
    assert custom.dtype == np.float32 and custom[0] == 1.0


@pytest.mark.parametrize(("lo", "hi"), [(2.0, -5.0), (1.0, 1.0)])
def test_clamp_log_std_rejects_empty_range(lo, hi):
    """lo must be below hi."""
    with pytest.raises(ValueError, match=r"clamp_log_std: expected lo < hi"):
        clamp_log_std(np.zeros(3), lo=lo, hi=hi)


# ------------------------------------------------------ G5: tanh-Gaussian
@settings(max_examples=N_EXAMPLES)
@given(n=agents, b=batch, a=act_dim, seed=seeds)
@example(n=1, b=1, a=1, seed=0)
def test_squashed_gaussian_backward_matches_finite_differences(n, b, a, seed):
    """G5: (mu, log_std) jointly through L = sum C_a a + sum C_l log pi, eps fixed."""
    rng = np.random.default_rng(seed)
    mu, log_std, eps = _policy_inputs(rng, n, b, a)
    C_a = rng.standard_normal((n, b, a))  # (N, B, A) upstream gradient of a
    C_l = rng.standard_normal((n, b))  # (N, B) upstream gradient of log pi

    def loss(theta):  # theta = stack(mu, log_std), (2, N, B, A)
        a_, _ = squashed_gaussian_sample(theta[0], theta[1], eps)
        return np.sum(C_a * a_) + np.sum(C_l * squashed_gaussian_log_prob(theta[0], theta[1], eps))

    d_mu, d_log_std = squashed_gaussian_backward(C_a, C_l, mu, log_std, eps)
    theta, g = np.stack([mu, log_std]), np.stack([d_mu, d_log_std])  # (2, N, B, A)
    assert grad_rel_error(loss, theta, g, rng) <= GRAD_RTOL


@settings(max_examples=N_EXAMPLES)
@given(n=agents, b=batch, a=act_dim, seed=seeds)
@example(n=1, b=1, a=1, seed=3)
def test_squashed_log_prob_matches_scipy_oracle(n, b, a, seed):
    """log pi(a) = sum_d [norm.logpdf(u; mu, sigma) + 2 log cosh u], |u| up to ~40."""
    rng = np.random.default_rng(seed)
    mu, log_std, eps = _policy_inputs(rng, n, b, a, mu_scale=8.0)
    log_std[..., 0] = LOG_STD_MIN  # always include sigma at the clamp exp(-5)
    u = mu + np.exp(log_std) * eps  # (N, B, A)
    per_dim = stats.norm.logpdf(u, loc=mu, scale=np.exp(log_std)) - _log1m_tanh_sq_ref(u)
    expected = per_dim.astype(np.float64).sum(axis=-1)  # (N, B)
    got = squashed_gaussian_log_prob(mu, log_std, eps)
    assert got.shape == (n, b) and np.all(np.isfinite(got))
    np.testing.assert_allclose(got, expected, rtol=LOGPDF_RTOL, atol=LOGPDF_ATOL)


@pytest.mark.parametrize(
    ("mu", "log_std"),
    [(0.0, 0.0), (0.7, -1.0), (-1.5, 0.5), (2.0, -5.0), (0.0, -5.0), (-0.3, LOG_STD_MAX / 4)],
)
def test_squashed_density_integrates_to_one(mu, log_std):
    """int_{-1}^{1} exp(log pi(a)) da = 1, with eps = (atanh(a) - mu) / sigma."""
    mu_a, ls_a = np.array([mu]), np.array([log_std])
    sigma = np.exp(log_std)

    def density(a):
        eps = np.array([(np.arctanh(a) - mu) / sigma])
        return float(np.exp(squashed_gaussian_log_prob(mu_a, ls_a, eps)))

    peak = np.tanh(mu)
    lo = integrate.quad(density, -1.0, peak, epsabs=QUAD_EPSABS, epsrel=QUAD_EPSREL, limit=500)[0]
    hi = integrate.quad(density, peak, 1.0, epsabs=QUAD_EPSABS, epsrel=QUAD_EPSREL, limit=500)[0]
    assert abs(lo + hi - 1.0) <= QUAD_TOL


def test_squashed_backward_exact_where_action_rounds_to_one():
    """At u = +-20, tanh(u) rounds to +-1 but da/dmu = 1 - tanh^2 u = e^{-2 log cosh u} > 0."""
    mu = np.array([20.0, -20.0])
    zeros = np.zeros(2)
    a, _ = squashed_gaussian_sample(mu, zeros, zeros)
    assert np.all(np.abs(a) == 1.0)
    d_mu, _ = squashed_gaussian_backward(np.ones(2), np.zeros(()), mu, zeros, zeros)
    expected = np.exp(_log1m_tanh_sq_ref(mu)).astype(np.float64)  # ~1.7e-17
    np.testing.assert_allclose(d_mu, expected, rtol=SAT_GRAD_RTOL)
    assert np.all(d_mu > 0.0)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_squashed_gaussian_keeps_dtype(dtype):
    """Sample, log-prob and both gradients keep the input dtype; float32 ~ float64."""
    rng = np.random.default_rng(11)
    mu, log_std, eps = _policy_inputs(rng, 2, 3, 4)
    args32 = [x.astype(dtype) for x in (mu, log_std, eps)]
    a, u = squashed_gaussian_sample(*args32)
    logp = squashed_gaussian_log_prob(*args32)
    d_mu, d_ls = squashed_gaussian_backward(
        np.ones((2, 3, 4), dtype), np.ones((2, 3), dtype), *args32
    )
    assert {x.dtype for x in (a, u, logp, d_mu, d_ls)} == {np.dtype(dtype)}
    np.testing.assert_allclose(logp, squashed_gaussian_log_prob(mu, log_std, eps), rtol=F32_RTOL)
    np.testing.assert_array_equal(a, np.tanh(u))


@pytest.mark.parametrize(
    ("case", "match"),
    [
        ("shape", r"squashed Gaussian: mu \(2, 3\), log_std \(2, 4\)"),
        ("dtype", r"log_std: expected dtype float64"),
        ("nan", r"eps: expected finite values"),
        ("inf_mu", r"mu: expected finite values"),
        ("scalar", r"must share one shape \(\.\.\., A\)"),
        ("list", r"mu: expected a numpy.ndarray"),
    ],
)
def test_squashed_gaussian_rejects_bad_input(case, match):
    """Mismatched shapes or dtypes, non-finite values and 0-d inputs raise ValueError."""
    mu, log_std, eps = np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3))
    if case == "shape":
        log_std = np.zeros((2, 4))
    elif case == "dtype":
        log_std = log_std.astype(np.float32)
    elif case == "nan":
        eps[1, 2] = np.nan
    elif case == "inf_mu":
        mu[0, 0] = np.inf
    elif case == "scalar":
        mu, log_std, eps = np.zeros(()), np.zeros(()), np.zeros(())
    else:
        mu = mu.tolist()
    for fn in (squashed_gaussian_sample, squashed_gaussian_log_prob):
        with pytest.raises(ValueError, match=match):
            fn(mu, log_std, eps)


# ------------------------------------------------------------ G6: Gaussian q
@settings(max_examples=N_EXAMPLES)
@given(n=agents, b=batch, a=act_dim, sigma=st.floats(0.1, 3.0), seed=seeds)
def test_gaussian_log_q_matches_scipy_and_finite_differences(n, b, a, sigma, seed):
    """log N(a; mu, sigma^2 I) = sum norm.logpdf; gradients w.r.t. a and mu against FD."""
    rng = np.random.default_rng(seed)
    arrays = {"a": np.tanh(rng.standard_normal((n, b, a))), "mu": rng.standard_normal((n, b, a))}
    expected = stats.norm.logpdf(arrays["a"], loc=arrays["mu"], scale=sigma).sum(axis=-1)
    np.testing.assert_allclose(gaussian_log_q(arrays["a"], arrays["mu"], sigma), expected)
    G = rng.standard_normal((n, b))  # (N, B) random upstream gradient
    d_a, d_mu = gaussian_log_q_backward(G, arrays["a"], arrays["mu"], sigma)

    def loss(x):
        return np.sum(G * gaussian_log_q(x["a"], x["mu"], sigma))

    errors = grad_rel_errors(loss, arrays, {"a": d_a, "mu": d_mu}, rng)
    assert max(errors.values()) <= GRAD_RTOL, errors


@pytest.mark.parametrize("sigma", [1.0, np.float64(0.5)])
def test_gaussian_log_q_keeps_float32(sigma):
    """float32 a, mu give float32 log q and gradients, even for a NumPy-scalar sigma."""
    a = np.full((2, 3), 0.25, np.float32)
    mu = np.zeros((2, 3), np.float32)
    out = gaussian_log_q(a, mu, sigma)
    d_a, d_mu = gaussian_log_q_backward(np.ones(2, np.float32), a, mu, sigma)
    assert out.dtype == d_a.dtype == d_mu.dtype == np.float32
    ref = 3.0 * stats.norm.logpdf(0.25, scale=float(sigma))  # 3 independent dimensions
    np.testing.assert_allclose(out, [ref, ref], rtol=F32_RTOL)


@pytest.mark.parametrize(
    ("sigma", "mu_shape", "mu_dtype", "match"),
    [
        (0.0, (2, 3), np.float64, r"gaussian_log_q: sigma must be finite and > 0, got 0.0"),
        (-1.0, (2, 3), np.float64, r"sigma must be finite and > 0"),
        (float("nan"), (2, 3), np.float64, r"sigma must be finite and > 0"),
        (1.0, (2, 4), np.float64, r"gaussian_log_q: a \(2, 3\) and mu \(2, 4\)"),
        (1.0, (2, 3), np.float32, r"mu: expected dtype float64"),
    ],
)
def test_gaussian_log_q_rejects_bad_input(sigma, mu_shape, mu_dtype, match):
    """sigma must be positive and finite; a and mu share shape and dtype."""
    with pytest.raises(ValueError, match=match):
        gaussian_log_q(np.zeros((2, 3)), np.zeros(mu_shape, mu_dtype), sigma)
