"""Sec. 4.1: "minimizing -log q_xi(a^j | a^i, .) is equivalent to minimizing the MSE".

With ``q = N(mu, sigma^2 I)`` (constant sigma, derivations 1.4 item 7, 1.5 item 7):
``-log q = |a - mu|^2 / (2 sigma^2) + (d/2) log(2 pi sigma^2)`` exactly.  Hence
the argmin over the mean (the q network's parameters xi) is the MSE argmin for
every sigma, and dropping the constant changes no gradient; but sigma is not
free: the gradient w.r.t. mu is ``(mu - a) / sigma^2``, so relative to the
critic term sigma^2 scales the pull on the *actor* (derivations E12), and the
actor's optimum moves with sigma.

Code under test: ``vm3ac_ref.distributions.gaussian_log_q`` and
``gaussian_log_q_backward``.  Oracles: ``scipy.stats.norm.logpdf``,
``numpy.linalg.lstsq``, ``scipy.optimize.minimize`` / ``minimize_scalar``,
central differences.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize, stats

from vm3ac_ref.distributions import gaussian_log_q, gaussian_log_q_backward

# Elementwise float64 rounding of a sum of <= 4 squared terms of size <= 1e2.
TOL_EXACT = 1e-11
# Central differences with h = 1e-6 on a quadratic: truncation 0, rounding ~1e-9 relative.
TOL_FD = 1e-6
# BFGS with gtol 1e-10 on a strictly convex quadratic: minimiser to ~1e-7.
TOL_ARGMIN = 1e-5
FD_STEP = 1e-6
N_EXAMPLES = 30

dims = st.integers(min_value=1, max_value=4)
batches = st.integers(min_value=1, max_value=16)
sigmas = st.floats(min_value=0.05, max_value=5.0)
seeds = st.integers(min_value=0, max_value=2**32 - 1)


def _targets(seed, b, d):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, size=(b, d)), np.tanh(rng.normal(size=(b, d)))  # (B, A) x2


@settings(max_examples=N_EXAMPLES)
@given(dims, batches, sigmas, seeds)
def test_neg_log_q_is_scaled_squared_error_plus_constant(d, b, sigma, seed):
    """-log q = |a - mu|^2 / (2 sigma^2) + (d/2) log(2 pi sigma^2) = -sum_d log N(a_d; mu_d, s)."""
    a, mu = _targets(seed, b, d)
    neg = -gaussian_log_q(a, mu, sigma)  # (B,)
    closed = ((a - mu) ** 2).sum(axis=-1) / (2.0 * sigma**2) + 0.5 * d * np.log(
        2.0 * np.pi * sigma**2
    )  # (B,)
    scipy_ref = -stats.norm.logpdf(a, loc=mu, scale=sigma).sum(axis=-1)  # (B,)
    np.testing.assert_allclose(neg, closed, rtol=TOL_EXACT, atol=TOL_EXACT)
    np.testing.assert_allclose(neg, scipy_ref, rtol=TOL_EXACT, atol=TOL_EXACT)


@settings(max_examples=N_EXAMPLES)
@given(dims, batches, seeds)
def test_plain_mse_conventions_are_fixed_sigma_choices(d, b, seed):
    """Sum-over-dims MSE is -log q at sigma^2 = 1/2, mean-over-dims at sigma^2 = d/2 (+ const)."""
    a, mu = _targets(seed, b, d)
    sq = ((a - mu) ** 2).sum(axis=-1)  # (B,)
    neg_half = -gaussian_log_q(a, mu, np.sqrt(0.5))  # (B,)
    neg_d = -gaussian_log_q(a, mu, np.sqrt(0.5 * d))  # (B,)
    np.testing.assert_allclose(neg_half - sq, 0.5 * d * np.log(np.pi), rtol=0, atol=TOL_EXACT)
    np.testing.assert_allclose(neg_d - sq / d, 0.5 * d * np.log(np.pi * d), rtol=0, atol=TOL_EXACT)


@settings(max_examples=20)
@given(dims, dims, seeds)
def test_argmin_over_q_mean_is_the_mse_argmin_for_every_sigma(d_in, d_out, seed):
    """Linear mean mu = x W: argmin_W sum -log q (BFGS) = least squares, for sigma = 0.2, 1, 3."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(32, d_in))  # (B, I)
    a = np.tanh(x @ rng.normal(size=(d_in, d_out)) + 0.3 * rng.normal(size=(32, d_out)))  # (B, A)
    w_lstsq = np.linalg.lstsq(x, a, rcond=None)[0]  # (I, A)
    for sigma in (0.2, 1.0, 3.0):
        res = optimize.minimize(
            lambda w, s=sigma: -gaussian_log_q(a, x @ w.reshape(d_in, d_out), s).sum(),
            np.zeros(d_in * d_out),
            method="BFGS",
            options={"gtol": 1e-10},
        )
        np.testing.assert_allclose(res.x.reshape(d_in, d_out), w_lstsq, atol=TOL_ARGMIN)


@settings(max_examples=N_EXAMPLES)
@given(dims, batches, sigmas, seeds)
def test_gradient_wrt_mu_is_residual_over_sigma_squared(d, b, sigma, seed):
    """d(-log q)/d mu == (mu - a) / sigma^2 (analytic backward and central differences)."""
    a, mu = _targets(seed, b, d)
    _, d_mu = gaussian_log_q_backward(-np.ones(b), a, mu, sigma)  # (B, A): gradient of -log q
    np.testing.assert_allclose(d_mu, (mu - a) / sigma**2, rtol=TOL_EXACT, atol=TOL_EXACT)
    steps = FD_STEP * np.eye(b * d).reshape(b * d, b, d)  # (B*A, B, A)
    plus = -gaussian_log_q(np.broadcast_to(a, steps.shape), mu + steps, sigma).sum(axis=-1)
    minus = -gaussian_log_q(np.broadcast_to(a, steps.shape), mu - steps, sigma).sum(axis=-1)
    fd = ((plus - minus) / (2.0 * FD_STEP)).reshape(b, d)  # (B, A)
    np.testing.assert_allclose(fd, d_mu, rtol=TOL_FD, atol=TOL_FD * max(1.0, np.abs(d_mu).max()))


@settings(max_examples=N_EXAMPLES)
@given(dims, dims, batches, sigmas, seeds)
def test_dropping_the_constant_shifts_v_hat_and_changes_no_gradient(d_i, d_j, b, sigma, seed):
    """Derivations 1.5 item 7: without -(d/2) log(2 pi s^2), each pair's log q^(i,j) shifts by
    ((d_i + d_j)/2) log(2 pi s^2); the gradients w.r.t. a and mu are unchanged."""
    a_i, mu_i = _targets(seed, b, d_i)
    a_j, mu_j = _targets(seed + 1, b, d_j)
    full = gaussian_log_q(a_i, mu_i, sigma) + gaussian_log_q(a_j, mu_j, sigma)  # (B,)
    mse_only = -(((a_i - mu_i) ** 2).sum(-1) + ((a_j - mu_j) ** 2).sum(-1)) / (2 * sigma**2)
    shift = 0.5 * (d_i + d_j) * np.log(2.0 * np.pi * sigma**2)
    np.testing.assert_allclose(mse_only - full, shift, rtol=TOL_EXACT, atol=TOL_EXACT)
    g = np.random.default_rng(seed + 2).normal(size=b)  # (B,): random upstream gradient
    d_a, d_mu = gaussian_log_q_backward(g, a_i, mu_i, sigma)  # (B, Ai) x2
    np.testing.assert_allclose(d_mu, g[:, None] * (a_i - mu_i) / sigma**2, rtol=TOL_EXACT)
    np.testing.assert_allclose(d_a, -d_mu, rtol=TOL_EXACT)


@settings(max_examples=N_EXAMPLES)
@given(
    st.floats(min_value=-0.9, max_value=0.9),
    st.floats(min_value=-0.9, max_value=0.9),
    st.floats(min_value=0.5, max_value=2.0),
    st.floats(min_value=0.2, max_value=1.0),
)
def test_sigma_moves_the_actor_optimum(a0, a_j, w, c):
    """Actor view: argmin_a (a - a0)^2/2 - c log q(a_j; w a, s) = a0 + t(s) (a_j/w - a0),
    t = k/(1+k), k = c w^2/s^2 (checked with minimize_scalar): it moves with sigma."""
    optima = []
    for sigma in (0.3, 1.0):
        res = optimize.minimize_scalar(
            lambda a, s=sigma: (
                0.5 * (a - a0) ** 2 - c * gaussian_log_q(np.array([a_j]), np.array([w * a]), s)
            ),
            bracket=(-1.0, 1.0),
            tol=1e-12,
        )
        kappa = c * w**2 / sigma**2
        assert abs(res.x - (a0 + kappa / (1.0 + kappa) * (a_j / w - a0))) <= TOL_ARGMIN
        optima.append(res.x)
    # Over these ranges t(0.3) - t(1.0) >= 0.17, so the optima differ visibly.
    assert abs(optima[0] - optima[1]) >= 0.1 * abs(a_j / w - a0) - TOL_ARGMIN
