"""eq:MILB1 (Sec. 3.2) with the constant-variance Gaussian q of Sec. 4, on Gaussian actions.

Actions from a shared latent (derivations 4.2): ``a^k = mu_k + A_k z + sigma_k eps_k``,
``z ~ N(0, I_K)``, independent ``eps``; ``a^i, a^j`` are jointly Gaussian with
``Sigma_ii = A_i A_i^T + sigma_i^2 I``, ``Sigma_ij = A_i A_j^T``.  For
``q = N(m(a^i), s^2 I)`` the best mean is the exact conditional mean ``m*``
and the bound is ``B(s^2) = h(a^j) - (d_j / 2) log(2 pi s^2) - tr Sigma_j|i / (2 s^2)``;
its gap ``I - B(s^2)`` is ``KL(N(0, Sigma_j|i) || N(0, s^2 I))``, smallest at
``s*^2 = tr Sigma_j|i / d_j``.  The Monte-Carlo check runs the estimator of the
deep code, ``vm3ac_ref.distributions.gaussian_log_q``, with ``mu = m*``.

Oracles: ``scipy.stats.multivariate_normal`` entropies, the general Gaussian KL
formula (numpy), ``scipy.optimize.minimize_scalar``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize

from paper_checks import _oracles as orc
from vm3ac_ref.distributions import gaussian_log_q

# Log-determinants of well-conditioned (sigma >= 0.3) matrices of size <= 6: rounding ~1e-14.
TOL_CLOSED_FORM = 1e-10
# minimize_scalar (bounded Brent, xatol 1e-10 on log s^2) locates the minimiser to ~1e-8.
TOL_ARGMIN = 1e-6
# A Monte-Carlo mean is accepted within 4 standard errors (two-sided p ~ 6e-5 per check), D-101.
N_SE = 4.0
N_MC = 20_000
N_EXAMPLES = 30

dims = st.integers(min_value=1, max_value=3)
latent_dims = st.integers(min_value=0, max_value=3)
noise_scales = st.floats(min_value=0.3, max_value=1.5)
seeds = st.integers(min_value=0, max_value=2**32 - 1)
log_s2 = st.floats(min_value=-4.0, max_value=4.0)


def _model(d_i, d_j, k, sig_i, sig_j, seed):
    """Means ``(Ai,), (Aj,)``, loadings ``(Ai, K), (Aj, K)`` and the joint covariance."""
    rng = np.random.default_rng(seed)
    mu_i, mu_j = rng.normal(size=d_i), rng.normal(size=d_j)  # (Ai,), (Aj,)
    load_i, load_j = rng.normal(size=(d_i, k)), rng.normal(size=(d_j, k))  # (Ai, K), (Aj, K)
    cov = np.block(
        [
            [load_i @ load_i.T + sig_i**2 * np.eye(d_i), load_i @ load_j.T],
            [load_j @ load_i.T, load_j @ load_j.T + sig_j**2 * np.eye(d_j)],
        ]
    )  # (Ai + Aj, Ai + Aj)
    return mu_i, mu_j, load_i, load_j, cov


def _conditional(cov, d_i):
    """Regression matrix ``Sigma_ji Sigma_ii^-1 (Aj, Ai)`` and ``Sigma_j|i (Aj, Aj)``."""
    s_ii, s_ij, s_jj = cov[:d_i, :d_i], cov[:d_i, d_i:], cov[d_i:, d_i:]
    gain = np.linalg.solve(s_ii, s_ij).T  # (Aj, Ai)
    return gain, s_jj - gain @ s_ij  # (Aj, Ai), (Aj, Aj)


def _mi_closed_form(cov, d_i):
    """``I = (1/2) log det Sigma_jj - (1/2) log det Sigma_j|i`` (derivations 4.2)."""
    _, cond = _conditional(cov, d_i)
    return 0.5 * np.linalg.slogdet(cov[d_i:, d_i:])[1] - 0.5 * np.linalg.slogdet(cond)[1]


def _expected_log_q(cov, d_i, s2):
    """``E log N(a^j; m*(a^i), s^2 I) = -(d_j/2) log(2 pi s^2) - tr Sigma_j|i / (2 s^2)``."""
    _, cond = _conditional(cov, d_i)
    d_j = cond.shape[0]
    return -0.5 * d_j * np.log(2.0 * np.pi * s2) - np.trace(cond) / (2.0 * s2)


def _bound(cov, d_i, s2):
    """``B(s^2) = h(a^j) + E log q``, ``h(a^j) = (1/2) log((2 pi e)^d_j det Sigma_jj)``."""
    d_j = cov.shape[0] - d_i
    h_j = 0.5 * (d_j * np.log(2.0 * np.pi * np.e) + np.linalg.slogdet(cov[d_i:, d_i:])[1])
    return h_j + _expected_log_q(cov, d_i, s2)


@settings(max_examples=N_EXAMPLES)
@given(dims, dims, latent_dims, noise_scales, noise_scales, seeds)
def test_gaussian_mi_closed_form_matches_scipy_entropies(d_i, d_j, k, sig_i, sig_j, seed):
    """I(a^i; a^j) = (1/2) log det Sigma_jj / det Sigma_j|i == h_i + h_j - h_ij (scipy)."""
    cov = _model(d_i, d_j, k, sig_i, sig_j, seed)[-1]
    assert abs(_mi_closed_form(cov, d_i) - orc.gaussian_mi(cov, d_i)) <= TOL_CLOSED_FORM


@settings(max_examples=N_EXAMPLES)
@given(dims, dims, latent_dims, noise_scales, noise_scales, seeds, log_s2)
def test_constant_variance_gap_is_kl_to_isotropic_gaussian(d_i, d_j, k, sig_i, sig_j, seed, ls2):
    """I - B(s^2) == KL(N(0, Sigma_j|i) || N(0, s^2 I)) >= 0 for every s."""
    cov = _model(d_i, d_j, k, sig_i, sig_j, seed)[-1]
    s2 = float(np.exp(ls2))
    _, cond = _conditional(cov, d_i)
    gap = orc.gaussian_mi(cov, d_i) - _bound(cov, d_i, s2)
    kl = orc.gaussian_kl(cond, s2 * np.eye(d_j))
    assert abs(gap - kl) <= TOL_CLOSED_FORM * (1.0 + kl)
    assert gap >= -TOL_CLOSED_FORM


@settings(max_examples=N_EXAMPLES)
@given(dims, dims, latent_dims, noise_scales, noise_scales, seeds)
def test_best_constant_variance_is_the_mean_conditional_variance(d_i, d_j, k, sig_i, sig_j, seed):
    """argmin_s (I - B(s^2)) = tr Sigma_j|i / d_j; residual gap = (d_j/2) log(AM/GM) of eig."""
    cov = _model(d_i, d_j, k, sig_i, sig_j, seed)[-1]
    _, cond = _conditional(cov, d_i)
    mi = orc.gaussian_mi(cov, d_i)
    res = optimize.minimize_scalar(
        lambda ls: mi - _bound(cov, d_i, np.exp(ls)),
        bounds=(-12.0, 12.0),
        method="bounded",
        options={"xatol": 1e-10},
    )
    s2_star = np.trace(cond) / d_j
    assert abs(np.exp(res.x) - s2_star) <= TOL_ARGMIN * s2_star
    eig = np.linalg.eigvalsh(cond)  # (Aj,)
    residual = 0.5 * d_j * (np.log(eig.mean()) - np.log(eig).mean())
    assert abs((mi - _bound(cov, d_i, s2_star)) - residual) <= TOL_CLOSED_FORM


@pytest.mark.parametrize(
    ("d_i", "d_j", "k", "sigma_q", "seed"),
    [(1, 1, 1, 1.0, 11), (2, 2, 2, 0.5, 12), (3, 2, 1, 1.5, 13), (2, 3, 3, 0.8, 14)],
)
def test_gaussian_log_q_estimator_matches_closed_form(d_i, d_j, k, sigma_q, seed):
    """Monte Carlo of gaussian_log_q(a^j, m*(a^i), s) within 4 SE of E log q in closed form."""
    mu_i, mu_j, load_i, load_j, cov = _model(d_i, d_j, k, 0.6, 0.7, seed)
    rng = np.random.default_rng(seed + 1000)
    z = rng.normal(size=(N_MC, k))  # (B, K)
    a_i = mu_i + z @ load_i.T + 0.6 * rng.normal(size=(N_MC, d_i))  # (B, Ai)
    a_j = mu_j + z @ load_j.T + 0.7 * rng.normal(size=(N_MC, d_j))  # (B, Aj)
    gain, _ = _conditional(cov, d_i)
    m_star = mu_j + (a_i - mu_i) @ gain.T  # (B, Aj)
    log_q = gaussian_log_q(a_j, m_star, sigma_q)  # (B,)
    se = log_q.std(ddof=1) / np.sqrt(N_MC)
    assert abs(log_q.mean() - _expected_log_q(cov, d_i, sigma_q**2)) <= N_SE * se


@settings(max_examples=N_EXAMPLES)
@given(dims, dims, noise_scales, noise_scales, seeds)
def test_no_latent_gives_zero_mi_and_nonpositive_bounds(d_i, d_j, sig_i, sig_j, seed):
    """dim(z) = 0: I = 0 exactly and B(s^2) <= 0 for every s (max 0 at s = sigma_j)."""
    cov = _model(d_i, d_j, 0, sig_i, sig_j, seed)[-1]
    assert _mi_closed_form(cov, d_i) == 0.0
    assert abs(orc.gaussian_mi(cov, d_i)) <= TOL_CLOSED_FORM
    grid = np.exp(np.linspace(-8.0, 8.0, 161))  # (161,)
    bounds = _bound(cov, d_i, grid)  # (161,)
    assert bounds.max() <= TOL_CLOSED_FORM
    assert abs(_bound(cov, d_i, sig_j**2)) <= TOL_CLOSED_FORM


@settings(max_examples=N_EXAMPLES)
@given(latent_dims, noise_scales, noise_scales, seeds)
def test_scalar_gaussian_mi_is_minus_half_log_one_minus_rho_squared(k, sig_i, sig_j, seed):
    """d = 1: rho^2 = (A_i.A_j)^2 / ((|A_i|^2 + s_i^2)(|A_j|^2 + s_j^2)), I = -log(1 - rho^2)/2."""
    _, _, load_i, load_j, cov = _model(1, 1, k, sig_i, sig_j, seed)
    rho2 = float((load_i @ load_j.T)[0, 0] ** 2 / (cov[0, 0] * cov[1, 1]))
    assert abs(-0.5 * np.log1p(-rho2) - orc.gaussian_mi(cov, 1)) <= TOL_CLOSED_FORM


@settings(max_examples=N_EXAMPLES)
@given(dims, dims, latent_dims, noise_scales, noise_scales, seeds)
def test_uninformative_q_bound_is_nonpositive(d_i, d_j, k, sig_i, sig_j, seed):
    """A q whose mean ignores a^i: best bound (1/2) log det S_jj - (d_j/2) log(tr S_jj/d_j) <= 0."""
    cov = _model(d_i, d_j, k, sig_i, sig_j, seed)[-1]
    s_jj = cov[d_i:, d_i:]
    h_j = orc.gaussian_entropy(s_jj)
    s2 = np.trace(s_jj) / d_j
    best = h_j - 0.5 * d_j * np.log(2.0 * np.pi * s2) - np.trace(s_jj) / (2.0 * s2)
    closed = 0.5 * np.linalg.slogdet(s_jj)[1] - 0.5 * d_j * np.log(s2)
    assert abs(best - closed) <= TOL_CLOSED_FORM
    assert best <= TOL_CLOSED_FORM
