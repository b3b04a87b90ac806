"""What the regulariser h_i equals at the optimal q (derivations 1.1 table; Sec. 3.3, Sec. 4.1).

With ``q`` the exact conditionals ``p(a^j | a^i, s)``, the per-state
regulariser of eq:bellman2, ``h_i = beta H_i + c sum_{j!=i} E[log q(a^j|a^i) +
log q(a^i|a^j)]``, is a combination of entropies and mutual informations:

=====================================  =========================================================
convention                             ``h_i`` at exact q
=====================================  =========================================================
paper (``c = beta/N``, marginal H)     ``(beta/N) [H_i + 2 sum_j I_ij - sum_j H_j]``
corrected (``c = beta/(N-1)``)         ``(beta/(N-1)) [2 sum_j I_ij - sum_j H_j]`` (no own entropy)
stop-gradient on term (a)              ``beta H_i - (beta/N) sum_j (H_j - I_ij)`` (what the
                                       practical actor gradient sees, envelope theorem)
conditional entropy (L = 1)            ``beta H_i`` replaced by ``beta (H_i - I_iz)``
=====================================  =========================================================

The last check is the analytic core of the finding "the practical algorithm
net-penalises latent use by at least (beta/N) I_iz": its pi^i-dependent part
``beta H_i - beta I_iz + (beta/N) sum_j I_ij`` is at most
``beta H_i - (beta/N) I_iz`` because ``I_ij <= I_iz`` (data processing,
``a^i - z - a^j`` given s).  Code under test: ``tabular.evaluation.agent_regularizer``
and, for the stop-gradient row, ``tabular.improvement.pi_step_payoff`` (its
``G`` with ``Q = 0`` is exactly the log-q part the stop-gradient step
maximises).  Oracle: scipy entropies and MIs of the latent joint
(``paper_checks._oracles``).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from paper_checks._oracles import (
    entropy,
    latent_action_mi,
    mutual_information,
    pair_marginal,
    state_joint,
)
from paper_checks.strategies import instances
from tabular.evaluation import Objective, agent_regularizer
from tabular.improvement import pi_step_payoff
from tabular.information import exact_q

N_EXAMPLES = 30
# Entropies and expectations of log-probabilities floored at 1e-6: rounding ~1e-14 per
# term, times beta <= 3 and a few dozen terms.
TOL = 1e-11
AGENTS = st.integers(0, 2)  # reduced modulo N


def _information(policy, i):
    """Per state: ``H_k (N, S)``, ``I_ij`` over partners ``(N-1, S)``, ``I_iz (S,)``."""
    n, n_s = policy.n_agents, policy.n_states
    h = np.zeros((n, n_s))
    mi = np.zeros((n - 1, n_s))
    mi_z = np.zeros(n_s)
    partners = [j for j in range(n) if j != i]
    for s in range(n_s):
        joint = state_joint(policy.tables, policy.prior, s)
        for k in range(n):
            h[k, s] = entropy(policy.prior @ policy.tables[k][s])
        for m, j in enumerate(partners):
            mi[m, s] = mutual_information(pair_marginal(joint, i, j))
        mi_z[s] = latent_action_mi(policy.prior, policy.tables[i][s])
    return h, mi, mi_z, partners


@settings(max_examples=N_EXAMPLES)
@given(instances(entropies=("marginal",), mi_coefs=("paper",)), AGENTS)
def test_paper_regularizer_at_exact_q_is_alpha_own_entropy_plus_twice_mi_minus_others(inst, a):
    p, beta = inst.policy, inst.objective.beta
    i, n = a % p.n_agents, p.n_agents
    h, mi, _, partners = _information(p, i)
    expected = beta / n * (h[i] + 2 * mi.sum(axis=0) - h[partners].sum(axis=0))  # (S,)
    got = agent_regularizer(p, exact_q(p), Objective(beta, "marginal", "paper"), i)
    np.testing.assert_allclose(got, expected, rtol=0, atol=TOL * (1 + beta))


@settings(max_examples=N_EXAMPLES)
@given(instances(entropies=("marginal",), mi_coefs=("bound",)), AGENTS)
def test_corrected_regularizer_at_exact_q_has_no_own_entropy_term(inst, a):
    p, beta = inst.policy, inst.objective.beta
    i, n = a % p.n_agents, p.n_agents
    h, mi, _, partners = _information(p, i)
    expected = beta / (n - 1) * (2 * mi.sum(axis=0) - h[partners].sum(axis=0))  # (S,)
    got = agent_regularizer(p, exact_q(p), Objective(beta, "marginal", "bound"), i)
    np.testing.assert_allclose(got, expected, rtol=0, atol=TOL * (1 + beta))


@settings(max_examples=N_EXAMPLES)
@given(instances(entropies=("conditional",), mi_coefs=("paper", "bound")), AGENTS)
def test_conditional_entropy_replaces_beta_h_by_beta_h_minus_latent_mi(inst, a):
    p, o = inst.policy, inst.objective
    i = a % p.n_agents
    _, _, mi_z, _ = _information(p, i)
    q = exact_q(p)
    marginal = agent_regularizer(p, q, Objective(o.beta, "marginal", o.mi_coef), i)
    conditional = agent_regularizer(p, q, o, i)
    np.testing.assert_allclose(
        conditional, marginal - o.beta * mi_z, rtol=0, atol=TOL * (1 + o.beta)
    )


def _stop_grad_regularizer(inst, i, objective):
    """``sum_z p(z) sum_a pi^i G_sg`` at ``Q = 0``: the log-q part the stop-gradient step sees."""
    g, p = inst.game, inst.policy
    payoff = pi_step_payoff(
        g, p, exact_q(p), i, np.zeros((g.n_states, g.n_joint)), objective, stop_grad_a=True
    )  # (S, Z, A_i): term (b) only, Q = 0
    return np.einsum("z,sza,sza->s", p.prior, p.tables[i], payoff)  # (S,)


@settings(max_examples=N_EXAMPLES)
@given(instances(entropies=("marginal",), mi_coefs=("paper",)), AGENTS)
def test_stop_gradient_regularizer_at_exact_q_is_beta_h_minus_alpha_sum_of_h_j_minus_i_ij(inst, a):
    p, beta = inst.policy, inst.objective.beta
    i, n = a % p.n_agents, p.n_agents
    h, mi, _, partners = _information(p, i)
    got = beta * h[i] + _stop_grad_regularizer(inst, i, inst.objective)
    expected = beta * h[i] - beta / n * (h[partners].sum(axis=0) - mi.sum(axis=0))
    np.testing.assert_allclose(got, expected, rtol=0, atol=TOL * (1 + beta))


@settings(max_examples=N_EXAMPLES)
@given(instances(entropies=("conditional",), mi_coefs=("paper",), min_latents=2), AGENTS)
def test_practical_objective_net_penalises_latent_use_by_at_least_alpha_latent_mi(inst, a):
    """Conditional log pi and stop-gradient: pi^i-dependent part <= beta H_i - (beta/N) I_iz."""
    p, beta = inst.policy, inst.objective.beta
    i, n = a % p.n_agents, p.n_agents
    h, mi, mi_z, partners = _information(p, i)
    assert np.all(mi <= mi_z + TOL)  # data processing: I(a^i; a^j) <= I(a^i; z)
    entropy_part = beta * (h[i] - mi_z)  # beta H(a^i | z), the L = 1 estimator's entropy
    practical = entropy_part + _stop_grad_regularizer(inst, i, inst.objective)  # (S,)
    own_part = practical + beta / n * h[partners].sum(axis=0)  # drop the pi^i-free -alpha H_j
    np.testing.assert_allclose(
        own_part, beta * h[i] - beta * mi_z + beta / n * mi.sum(axis=0), atol=TOL * (1 + beta)
    )
    assert np.all(own_part <= beta * h[i] - beta / n * mi_z + TOL * (1 + beta))
