"""Algorithm 1 (Appendix C) executes with z_t = 0; Sec. 4.2 with a shared seed (erratum E13).

Sec. 4.2 says decentralized execution can reproduce the training-time joint
by giving every agent the same latent generator and seed; Algorithm 1 instead
sets ``z_t = 0``.  With ``z = 0`` the agents' actions are conditionally
independent given the observation, so whether they stay coordinated depends on
where ``z = 0`` falls.  The example of derivations E13: ``a^k = tanh(3 z_1 + 0.3 eps^k)``,
``r = a^1 a^2``.  Shared z: ``E[r] = E_z[g(z)^2]`` with ``g(z) = E_eps tanh(3z + 0.3 eps)``
(about 0.731); independent z: ``E[r] = (E_z g(z))^2 = 0`` (g is odd); ``z = 0``:
``E[r] = g(0)^2 = E[tanh(0.3 eps)]^2 = 0`` by symmetry.  In the tabular
coordination game (``a^k = z`` on ``|Z| = 2``) a fixed z keeps the return 1,
independent seeds give ``1 / 2^(N-1)``.

Code under test: ``vm3ac_ref.evaluate.DecentralizedAgents`` (the latent and
noise streams of each ``exec_z`` mode), ``vm3ac_ref.distributions.squashed_gaussian_sample``,
and ``tabular.policies.execution_joint`` with ``tabular.games.expected_reward``.
References: Gauss-Hermite quadrature (``numpy.polynomial.hermite_e``), checked
against nested ``scipy.integrate.quad``; brute-force enumeration of joint actions.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from numpy.polynomial import hermite_e
from scipy import integrate

from tabular.games import coordination_game, expected_reward
from tabular.policies import LatentPolicy, execution_joint
from vm3ac_ref.batch import Dims
from vm3ac_ref.config import VM3ACConfig
from vm3ac_ref.distributions import squashed_gaussian_sample
from vm3ac_ref.evaluate import DecentralizedAgents
from vm3ac_ref.seeding import execution_seeds

SLOPE_Z, SIGMA_EPS = 3.0, 0.3  # a^k = tanh(SLOPE_Z z_1 + SIGMA_EPS eps^k), derivations E13
# 300 probabilists' Gauss-Hermite nodes: the integrand tanh(3z) has poles at z = +-i pi/6,
# so convergence is geometric but slow; 300 nodes reach ~1e-8 (200 nodes: 6e-7).
N_QUAD = 300
# Agreement of the two quadratures (GH vs adaptive quad with epsabs 1e-12).
TOL_QUAD = 1e-7
# Odd integrands on symmetric nodes cancel to rounding.
TOL_SYMMETRY = 1e-14
# A Monte-Carlo mean is accepted within 4 standard errors (two-sided p ~ 6e-5 per check), D-101.
N_SE = 4.0
N_STEPS = 10_000
# Exact tabular expectations of a 2^N-cell table: rounding only.
TOL_TABULAR = 1e-12


def _gh():
    x, w = hermite_e.hermegauss(N_QUAD)  # weight exp(-x^2 / 2)
    return x, w / np.sqrt(2.0 * np.pi)  # (Q,), (Q,): E f(x) = w @ f(x), x ~ N(0, 1)


def _g_on_nodes():
    """``g(z) = E_eps tanh(3 z + 0.3 eps)`` at the GH nodes, and the weights; ``(Q,)`` each."""
    x, w = _gh()
    g = np.tanh(SLOPE_Z * x[:, None] + SIGMA_EPS * x[None, :]) @ w  # (Q,)
    return g, w


def _expected_rewards():
    """GH references ``E[r]`` for shared z, independent z, z = 0."""
    g, w = _g_on_nodes()
    x, _ = _gh()
    g0 = w @ np.tanh(SIGMA_EPS * x)  # E tanh(0.3 eps)
    return {"shared_seed": w @ g**2, "independent": (w @ g) ** 2, "zero": g0**2}


def test_gauss_hermite_reference_matches_adaptive_quadrature():
    """E_z[g(z)^2] by 300-node Gauss-Hermite == nested scipy.integrate.quad, to 1e-7."""

    def g(z):
        return integrate.quad(
            lambda e: np.tanh(SLOPE_Z * z + SIGMA_EPS * e) * np.exp(-0.5 * e * e),
            -np.inf,
            np.inf,
            epsabs=1e-13,
        )[0] / np.sqrt(2.0 * np.pi)

    quad, _ = integrate.quad(
        lambda z: g(z) ** 2 * np.exp(-0.5 * z * z) / np.sqrt(2.0 * np.pi),
        -np.inf,
        np.inf,
        epsabs=1e-12,
    )
    assert abs(_expected_rewards()["shared_seed"] - quad) <= TOL_QUAD


def test_independent_and_zero_latent_expected_rewards_vanish_by_symmetry():
    """g is odd: E_z g(z) = 0 and g(0) = E tanh(0.3 eps) = 0, so both E[r] are 0; shared > 0.7."""
    ref = _expected_rewards()
    assert abs(ref["independent"]) <= TOL_SYMMETRY
    assert abs(ref["zero"]) <= TOL_SYMMETRY
    assert ref["shared_seed"] > 0.7


@pytest.mark.parametrize("exec_z", ["shared_seed", "independent", "zero"])
def test_execution_modes_reward_matches_quadrature(exec_z):
    """Decentralized execution streams of each exec_z mode: mean of a^1 a^2 within 4 SE of E[r]."""
    cfg, dims = VM3ACConfig(z_dim=1), Dims(n_agents=2, obs_dim=1, act_dim=1, x_dim=2)
    seeds = execution_seeds(np.random.SeedSequence(5), 0, 2)
    agents = DecentralizedAgents(seeds, exec_z, dims, cfg)
    steps = [agents.step_noise() for _ in range(N_STEPS)]  # the agents' generators are sequential
    z = np.stack([s[0] for s in steps])[:, :, 0, :]  # (T, N, Z)
    eps = np.stack([s[1] for s in steps])[:, :, 0, :]  # (T, N, A)
    mu = SLOPE_Z * z[..., :1]  # (T, N, A)
    a, _ = squashed_gaussian_sample(mu, np.full(mu.shape, np.log(SIGMA_EPS)), eps)  # (T, N, A)
    r = a[:, 0, 0] * a[:, 1, 0]  # (T,)
    se = r.std(ddof=1) / np.sqrt(N_STEPS)
    assert abs(r.mean() - _expected_rewards()[exec_z]) <= N_SE * se


def _follow_z_policy(n_agents):
    """Coordination game policy a^k = z on |Z| = 2, p(z) uniform: tables (S=1, Z=2, A=2)."""
    return LatentPolicy((np.eye(2)[None],) * n_agents, np.array([0.5, 0.5]))


@pytest.mark.parametrize("n_agents", [2, 3, 4])
def test_independent_seeds_destroy_coordination_in_the_coordination_game(n_agents):
    """a^k = z: shared z returns 1, a fixed z returns 1, independent z returns 1 / 2^(N-1)."""
    game, policy = coordination_game(n_agents), _follow_z_policy(n_agents)
    shared = expected_reward(game, execution_joint(policy, "shared"))[0, 0]
    independent = expected_reward(game, execution_joint(policy, "independent"))[0, 0]
    fixed = [expected_reward(game, execution_joint(policy, "fixed", z))[0, 0] for z in (0, 1)]
    profiles = np.array(list(itertools.product((0, 1), repeat=n_agents)))  # (2^N, N)
    brute = np.mean(np.all(profiles == profiles[:, :1], axis=1))  # uniform independent play
    assert abs(shared - 1.0) <= TOL_TABULAR
    assert abs(independent - brute) <= TOL_TABULAR
    assert abs(independent - 0.5 ** (n_agents - 1)) <= TOL_TABULAR
    np.testing.assert_allclose(fixed, 1.0, rtol=0.0, atol=TOL_TABULAR)
