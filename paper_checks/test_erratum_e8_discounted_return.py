"""Erratum E8 (Sec. 2, Background): the return is written R_t = sum_{tau >= t} gamma^tau r_tau.

The discount must start at t: ``G_t = sum_{tau >= t} gamma^(tau - t) r_tau``, the
quantity that satisfies the Bellman recursion ``G_t = r_t + gamma G_{t+1}`` on
which every value function of Sec. 3 rests.  As written, ``R_t = gamma^t G_t``:
it agrees at ``t = 0`` (so ``J = E[R_0]`` is unaffected) but breaks the
recursion after it: the residual at ``t`` is
``(gamma^t - 1) r_t + gamma^(t+1) (1 - gamma) G_{t+1}``.  Both returns are
computed from their definitions by an explicit double sum (the brute-force
oracle), the recursion by a backward scan.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

# Sums of <= 40 terms of size <= 3: rounding ~1e-14.
TOL = 1e-12
# The recursion violation must exceed this to count as a violation.
MIN_VIOLATION = 1e-6

horizons = st.integers(min_value=3, max_value=40)
gammas = st.floats(min_value=0.1, max_value=0.99)
seeds = st.integers(min_value=0, max_value=2**32 - 1)


def _returns(r, gamma):
    """``(R_paper, G)``: the paper's and the corrected return at every t, by the double sum."""
    t = np.arange(r.shape[0])  # (T,)
    later = t[None, :] >= t[:, None]  # (T, T): tau >= t
    paper = np.where(later, gamma ** t[None, :] * r[None, :], 0.0).sum(axis=1)  # (T,)
    lag = np.where(later, t[None, :] - t[:, None], 0)  # (T, T): tau - t
    corrected = np.where(later, gamma**lag * r[None, :], 0.0).sum(axis=1)  # (T,)
    return paper, corrected


def _backward_scan(r, gamma):
    """``G_t = r_t + gamma G_{t+1}``, ``G_T = 0`` (the recursion value functions use)."""
    g, out = 0.0, np.empty_like(r)
    for t in range(r.shape[0] - 1, -1, -1):
        g = r[t] + gamma * g
        out[t] = g
    return out


@settings(max_examples=30)
@given(horizons, gammas, seeds)
def test_background_return_breaks_the_bellman_recursion(horizon, gamma, seed):
    """As written R_t = gamma^t G_t: equal at t = 0, violating R_t = r_t + gamma R_{t+1} after."""
    r = np.random.default_rng(seed).uniform(0.1, 3.0, size=horizon)  # (T,), positive rewards
    paper, corrected = _returns(r, gamma)
    scan = _backward_scan(r, gamma)
    np.testing.assert_allclose(corrected, scan, rtol=TOL, atol=TOL)
    np.testing.assert_allclose(paper, gamma ** np.arange(horizon) * corrected, rtol=TOL, atol=TOL)
    assert abs(paper[0] - corrected[0]) <= TOL
    residual = paper[1:-1] - (r[1:-1] + gamma * paper[2:])  # (T-2,) for t = 1..T-2
    assert np.max(np.abs(residual)) > MIN_VIOLATION
