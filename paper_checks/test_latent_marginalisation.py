"""eq:monte_policy (Sec. 4.1): the marginal policy by Monte Carlo over z, "we use L = 1".

``pi(a | o) = E_z pi(a | o, z)`` is intractable; with ``L = 1`` the only
implementable reading of ``log pi^i(a^i | o^i)`` is ``log pi(a | o, z)`` with the
z that generated ``a`` (derivations 1.5 item 1, D-62), whose negative mean is
``H(a | z) = H(a) - I(a; z) <= H(a)``: the entropy bonus is under-estimated by
the latent information.  With ``L > 1`` and the generating z as ``z^1``,
``-log (1/L) sum_l pi(a | z^l)`` keeps a lower bound on ``H(a)`` that rises with
``L`` (InfoNCE structure; it gains at most ``log L`` over ``L = 1``); using only
fresh latents instead over-estimates ``H(a)`` and falls with ``L``.

Checks: exact expectations on discrete latent models by enumeration (the
estimator depends on the extra latents only through their counts, weighted by
``scipy.stats.multinomial``); ``tabular.information`` for ``H_i``, ``H_{i|z}`` and
``I_iz``; and the deep estimator ``vm3ac_ref.information.log_pi_estimate``
(``nce``) on a Gaussian latent model whose entropies are known in closed form
up to one Gauss-Hermite quadrature (``numpy.polynomial.hermite_e``).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.polynomial import hermite_e
from scipy import special, stats

from paper_checks import _oracles as orc
from tabular import information as info
from tabular.policies import LatentPolicy
from vm3ac_ref.information import log_pi_estimate

# Enumerated expectations are sums of <= 1e4 positive terms: rounding ~1e-13.
TOL_EXACT = 1e-11
# Per-sample float64 log-densities of size <= 50: rounding ~1e-13.
TOL_PER_SAMPLE = 1e-10
# A Monte-Carlo mean is accepted within 4 standard errors (two-sided p ~ 6e-5 per check), D-101.
N_SE = 4.0
N_MC = 20_000
# 120 Gauss-Hermite nodes integrate log(1 - tanh^2 u), u ~ N(0, 4.25), to ~1e-12.
N_QUAD = 120
N_EXAMPLES = 25

latent_counts = st.integers(min_value=1, max_value=4)
action_counts = st.integers(min_value=2, max_value=5)
concentrations = st.floats(min_value=0.3, max_value=3.0)
seeds = st.integers(min_value=0, max_value=2**32 - 1)


def _model(n_z, n_a, conc, seed):
    """``p(z) (Z,)`` with ``p(z) > 0`` and ``pi(a | z) (Z, A)`` with full support."""
    rng = np.random.default_rng(seed)
    p_z = 0.5 * rng.dirichlet(np.full(n_z, conc)) + 0.5 / n_z  # (Z,)
    pi = 0.9 * orc.dirichlet_rows(rng, n_z, n_a, conc) + 0.1 / n_a  # (Z, A)
    return p_z, pi


def _counts(n_draws: int, n_z: int) -> np.ndarray:
    """Every count vector of ``n_draws`` latents over ``Z`` values; ``(M, Z)``."""
    combos = list(itertools.combinations_with_replacement(range(n_z), n_draws))
    idx = np.array(combos, dtype=int).reshape(len(combos), n_draws)  # (M, n_draws)
    return (idx[:, :, None] == np.arange(n_z)).sum(axis=1)  # (M, Z)


def _nce_with_generating_z(p_z, pi, n_latents):
    """Exact ``E[-log (1/L)(pi(a|z^1) + sum_{l>=2} pi(a|z^l))]``, ``z^1`` generating ``a``."""
    counts = _counts(n_latents - 1, p_z.shape[0])  # (M, Z)
    weights = stats.multinomial.pmf(counts, n_latents - 1, p_z)  # (M,)
    mix = (pi[:, :, None] + (counts @ pi).T[None]) / n_latents  # (Z, A, M)
    return np.einsum("z,za,m,zam->", p_z, pi, weights, -np.log(mix))


def _nce_fresh_only(p_z, pi, n_latents):
    """Exact ``E[-log (1/L) sum_l pi(a|z'^l)]`` with every ``z'^l`` independent of ``a``."""
    counts = _counts(n_latents, p_z.shape[0])  # (M, Z)
    weights = stats.multinomial.pmf(counts, n_latents, p_z)  # (M,)
    mix = counts @ pi / n_latents  # (M, A)
    return np.einsum("a,m,ma->", p_z @ pi, weights, -np.log(mix))


@settings(max_examples=N_EXAMPLES)
@given(latent_counts, action_counts, concentrations, seeds)
def test_conditional_entropy_underestimates_marginal_entropy_by_latent_mi(n_z, n_a, conc, seed):
    """L = 1: E[-log pi(a|z)] = H(a|z) = H(a) - I(a; z) <= H(a), equal iff I(a; z) = 0."""
    p_z, pi = _model(n_z, n_a, conc, seed)
    policy = LatentPolicy((pi[None], pi[None]), p_z)
    h_marg = info.marginal_entropy(policy)[0, 0]
    h_cond = info.conditional_entropy(policy)[0, 0]
    i_az = info.latent_mutual_information(policy)[0, 0]
    assert abs(h_marg - orc.entropy(p_z @ pi)) <= TOL_EXACT
    assert abs(h_cond - p_z @ orc.entropy(pi)) <= TOL_EXACT
    assert abs(_nce_with_generating_z(p_z, pi, 1) - h_cond) <= TOL_EXACT
    assert abs((h_marg - h_cond) - i_az) <= TOL_EXACT
    assert h_cond <= h_marg + TOL_EXACT
    if n_z == 1:
        assert abs(h_marg - h_cond) <= TOL_EXACT


@settings(max_examples=N_EXAMPLES)
@given(latent_counts, action_counts, concentrations, seeds)
def test_nce_with_generating_latent_stays_below_entropy_and_rises_with_l(n_z, n_a, conc, seed):
    """E_L (z^1 generating) stays <= H(a), rises with L, and E_L - E_1 <= log L.

    ``E_L = E[-log (1/L) sum_l pi(a|z^l)]``, enumerated over the counts of z^2..z^L.
    """
    p_z, pi = _model(n_z, n_a, conc, seed)
    ls = np.array([1, 2, 3, 4, 6, 8])  # (6,)
    e = np.array([_nce_with_generating_z(p_z, pi, n) for n in ls])  # (6,)
    assert np.all(e <= orc.entropy(p_z @ pi) + TOL_EXACT)
    assert np.all(np.diff(e) >= -TOL_EXACT)
    assert np.all(e - e[0] <= np.log(ls) + TOL_EXACT)


@settings(max_examples=N_EXAMPLES)
@given(latent_counts, action_counts, concentrations, seeds)
def test_fresh_latents_only_overestimate_the_entropy(n_z, n_a, conc, seed):
    """Fresh z's only: E[-log (1/L) sum_l pi(a|z'^l)] >= H(a) (Jensen), falling in L."""
    p_z, pi = _model(n_z, n_a, conc, seed)
    e = np.array([_nce_fresh_only(p_z, pi, n) for n in (1, 2, 3, 4, 6, 8)])  # (6,)
    assert np.all(e >= orc.entropy(p_z @ pi) - TOL_EXACT)
    assert np.all(np.diff(e) <= TOL_EXACT)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_both_l_estimators_converge_to_the_marginal_entropy(seed):
    """At L = 64 both biases have shrunk to < 5% of their L = 1 size (they decay like 1/L)."""
    p_z, pi = _model(3, 4, 0.5, seed)
    h = orc.entropy(p_z @ pi)
    lower = [_nce_with_generating_z(p_z, pi, n) for n in (1, 64)]
    upper = [_nce_fresh_only(p_z, pi, n) for n in (1, 64)]
    assert h - lower[1] <= 0.05 * (h - lower[0])
    assert upper[1] - h <= 0.05 * (upper[0] - h)


# ------------------------------------------- the deep estimator, Gaussian latent model
W_Z, S_EPS = 2.0, 0.5  # mu(z) = W_Z z, std S_EPS: u = W_Z z + S_EPS eps, a = tanh(u)


def _squashed_entropies():
    """``H(a)`` and ``H(a | z)`` of ``a = tanh(W z + s eps)``, ``z, eps ~ N(0, 1)``.

    ``u ~ N(0, W^2 + s^2)`` marginally and ``N(W z, s^2)`` given z, and
    ``H(tanh u) = H(u) + E log(1 - tanh^2 u)`` with the same expectation in both
    cases (u has the same marginal law); that expectation by Gauss-Hermite.
    """
    x, w = hermite_e.hermegauss(N_QUAD)  # probabilists' nodes, weight exp(-x^2 / 2)
    sd_u = np.hypot(W_Z, S_EPS)
    log_det = np.sum(w * orc.log_one_minus_tanh_sq(sd_u * x)) / np.sqrt(2.0 * np.pi)
    h_a = 0.5 * np.log(2.0 * np.pi * np.e * sd_u**2) + log_det
    h_a_given_z = 0.5 * np.log(2.0 * np.pi * np.e * S_EPS**2) + log_det
    return h_a, h_a_given_z


def _deep_estimates(n_latents, rng_seed=7):
    """``-log_pi_estimate`` per sample, ``(B,)``, with L latents (the generating one first)."""
    rng = np.random.default_rng(rng_seed)
    eps = rng.normal(size=(1, N_MC, 1))  # (N=1, B, A=1), the same for every L
    z = rng.normal(size=(n_latents, N_MC))  # (L, B): rows are shared prefixes across L
    mu = (W_Z * z)[None, :, :, None]  # (N, L, B, A)
    log_std = np.full(mu.shape, np.log(S_EPS))  # (N, L, B, A)
    log_pi, _ = log_pi_estimate(mu, log_std, eps, "nce")  # (N, B)
    return -log_pi[0], z, eps[0, :, 0]


def test_deep_nce_estimator_is_logmeanexp_of_conditional_densities():
    """log_pi_estimate(nce) == log (1/L) sum_l N(u; W z^l, s^2) - log(1 - tanh^2 u), per sample."""
    neg_log_pi, z, eps = _deep_estimates(4)
    u = W_Z * z[0] + S_EPS * eps  # (B,)
    log_n = stats.norm.logpdf(u[None, :], loc=W_Z * z, scale=S_EPS)  # (L, B)
    log_mix = special.logsumexp(log_n, axis=0) - np.log(4)  # (B,)
    oracle = log_mix - orc.log_one_minus_tanh_sq(u)  # (B,)
    np.testing.assert_allclose(-neg_log_pi, oracle, rtol=0, atol=TOL_PER_SAMPLE)


def test_deep_nce_estimator_lower_bounds_the_marginal_entropy():
    """Gaussian latent model: mean of -log_pi_estimate is H(a|z) at L = 1 (4 SE), rises with L,
    stays <= H(a) (4 SE), and each sample gains at most log L over L = 1."""
    h_a, h_a_given_z = _squashed_entropies()
    est = {n: _deep_estimates(n)[0] for n in (1, 2, 8, 32)}  # common random numbers
    se = {n: v.std(ddof=1) / np.sqrt(N_MC) for n, v in est.items()}
    assert abs(est[1].mean() - h_a_given_z) <= N_SE * se[1]
    for n in (2, 8, 32):
        assert est[n].mean() <= h_a + N_SE * se[n]
        assert np.all(est[n] - est[1] <= np.log(n) + TOL_PER_SAMPLE)
    for lo, hi in ((1, 2), (2, 8), (8, 32)):
        diff = est[hi] - est[lo]  # (B,)
        assert diff.mean() > N_SE * diff.std(ddof=1) / np.sqrt(N_MC)
