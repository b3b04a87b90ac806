"""Erratum E8 (Sec. 2, Background): the return is written R_t = sum_{tau >= t} gamma^tau r_tau.

The discount must start at t: ``G_t = sum_{tau >= t} gamma^(tau - t) r_tau``, the
quantity that satisfies the Bellman recursion ``G_t = r_t + gamma G_{t+1}`` on
which every value function of Sec. 3 rests.  As written, ``R_t = gamma^t G_t``:
it agrees at ``t = 0`` (so ``J = E[R_0]`` is unaffected) but breaks the
recursion after it: the residual at ``t`` is
``(gamma^t - 1) r_t + gamma^(t+1) (1 - gamma) G_{t+1}``.  Both returns are
computed from their definitions by an explicit double sum (the brute-force
oracle), the recursion by a backward scan.  The first check is about the
paper's formula alone; the second ties it to this project's code: the exact
values of ``tabular.evaluation`` on a deterministic cycle are the corrected
``G_t`` along the trajectory, not the Background's ``R_t``.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tabular.evaluation import Objective, evaluate_state_values
from tabular.games import MarkovGame
from tabular.information import uniform_q
from tabular.policies import uniform_policy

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


# A cycle of S states visited in order; the double sum is cut at H steps (gamma^H < 1e-18).
CYCLE_STATES, CYCLE_GAMMA, CYCLE_HORIZON, CHECKED_STEPS = 5, 0.9, 400, 12


def test_project_values_are_the_corrected_return_not_the_background_one():
    """tabular V(s_t) on s_t = t mod S (no regulariser) equals G_t, and differs from R_t, t >= 1."""
    rng = np.random.default_rng(0)
    state_reward = rng.uniform(0.1, 3.0, size=CYCLE_STATES)  # (S,)
    n_actions = (2, 2)  # the actions do not matter
    t_next = np.zeros((CYCLE_STATES, 4, CYCLE_STATES))  # (S, K, S)
    t_next[np.arange(CYCLE_STATES), :, (np.arange(CYCLE_STATES) + 1) % CYCLE_STATES] = 1.0
    rewards = np.repeat(state_reward[:, None], 4, axis=1)  # (S, K)
    game = MarkovGame(t_next, rewards, n_actions, CYCLE_GAMMA)
    policy = uniform_policy(CYCLE_STATES, n_actions)
    v, _ = evaluate_state_values(
        game, policy, uniform_q(CYCLE_STATES, n_actions), Objective(0.0, "none", "none")
    )  # (N, S)
    r = state_reward[np.arange(CYCLE_HORIZON) % CYCLE_STATES]  # (H,) rewards along s_t
    paper, corrected = _returns(r, CYCLE_GAMMA)
    values = v[0, np.arange(CHECKED_STEPS) % CYCLE_STATES]  # (t,) V(s_t)
    np.testing.assert_allclose(values, corrected[:CHECKED_STEPS], rtol=TOL, atol=TOL)
    assert np.all(np.abs(values[1:] - paper[1:CHECKED_STEPS]) > MIN_VIOLATION)
