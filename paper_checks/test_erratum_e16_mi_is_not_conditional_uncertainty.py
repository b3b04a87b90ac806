"""Sec. 3, the sentence after eq:MIform: MI and the uncertainty about other agents (erratum E16).

Claim: "Maximizing mutual information is equivalent to minimizing the
uncertainty about other agents' policies conditioned on the agent's own
policy."  By eq:MIform, ``I(a^i; a^j) = H(a^j) - H(a^j | a^i)``, so the two
problems are equivalent only where ``H(a^j)`` is held fixed; the MMI objective
does not hold it fixed (and the paper's term (a) even rewards raising it).
Counterexample, one state, two agents, a uniform latent z on 4 values:

* ``A``: ``a^j = 0`` always and ``a^i = z mod 2`` -- ``I = 0``, ``H(a^j | a^i) = 0``;
* ``B``: ``a^j = z`` (4 actions) and ``a^i = z mod 2`` -- ``I = log 2``,
  ``H(a^j | a^i) = log 2``.

``B`` has the larger MI *and* the larger conditional uncertainty, so the
maximiser of MI is not the minimiser of ``H(a^j | a^i)``.  Code under test:
``tabular.information.pairwise_mutual_information`` and ``marginal_entropy``;
oracle: ``H(a^j | a^i) = H(a^i, a^j) - H(a^i)`` from scipy entropies of the
latent joint (``paper_checks._oracles``), and the closed forms above.  The
check also confirms the equivalence at fixed ``H(a^j)`` on random latent
models: among policies with the same ``H(a^j)``, ``I`` and ``-H(a^j | a^i)``
differ by that constant.
"""

from __future__ import annotations

import numpy as np

from paper_checks._oracles import entropy, latent_joint, pair_marginal
from tabular.information import marginal_entropy, pairwise_mutual_information
from tabular.policies import LatentPolicy

# Entropies and MI of 8-cell tables: rounding only.
TOL = 1e-12
LOG2 = float(np.log(2.0))


def _deterministic(values: np.ndarray, n_actions: int) -> np.ndarray:
    """``pi(a | z) = [a = values[z]]`` as a table ``(S=1, Z, A)``."""
    return np.eye(n_actions)[values][None]


def _model(a_i: np.ndarray, a_j: np.ndarray, n_i: int, n_j: int) -> LatentPolicy:
    prior = np.full(a_i.shape[0], 1.0 / a_i.shape[0])  # uniform z
    return LatentPolicy((_deterministic(a_i, n_i), _deterministic(a_j, n_j)), prior)


def _conditional_entropy_oracle(policy: LatentPolicy) -> float:
    """``H(a^j | a^i) = H(a^i, a^j) - H(a^i)`` from scipy entropies of the joint."""
    joint = latent_joint(policy.prior, [t[0] for t in policy.tables])  # (A_i, A_j)
    pair = pair_marginal(joint, 0, 1)
    return float(entropy(pair, n_axes=2) - entropy(pair.sum(axis=1)))


def test_more_mutual_information_can_come_with_more_uncertainty_about_the_other_agent():
    z = np.arange(4)
    model_a = _model(z % 2, np.zeros(4, dtype=int), 2, 4)
    model_b = _model(z % 2, z, 2, 4)
    mi_a = float(pairwise_mutual_information(model_a, 0, 1)[0])
    mi_b = float(pairwise_mutual_information(model_b, 0, 1)[0])
    h_a, h_b = _conditional_entropy_oracle(model_a), _conditional_entropy_oracle(model_b)
    assert abs(mi_a) <= TOL and abs(mi_b - LOG2) <= TOL
    assert abs(h_a) <= TOL and abs(h_b - LOG2) <= TOL
    assert mi_b > mi_a and h_b > h_a  # the MI maximiser is not the uncertainty minimiser
    # the difference is H(a^j): 0 for A, log 4 for B (eq:MIform)
    h_j = marginal_entropy(model_b)[1, 0] - marginal_entropy(model_a)[1, 0]
    assert abs(h_j - 2 * LOG2) <= TOL


def test_at_fixed_marginal_entropy_more_mi_is_less_uncertainty():
    """The sentence holds where H(a^j) is fixed: permuting a^j's labels per z keeps H(a^j)."""
    rng = np.random.default_rng(0)
    prior = np.full(3, 1.0 / 3)
    pi_i = rng.dirichlet(np.ones(3), size=3)[None]  # (1, Z, A_i)
    pi_j = rng.dirichlet(np.ones(4), size=3)[None]  # (1, Z, A_j)
    base = LatentPolicy((pi_i, pi_j), prior)
    # the same a^j marginal, less dependence: every z gets the marginal of a^j
    flat = LatentPolicy((pi_i, np.broadcast_to(prior @ pi_j[0], (1, 3, 4)).copy()), prior)
    h_j = [float(marginal_entropy(p)[1, 0]) for p in (base, flat)]
    assert abs(h_j[0] - h_j[1]) <= TOL  # H(a^j) fixed
    mi = [float(pairwise_mutual_information(p, 0, 1)[0]) for p in (base, flat)]
    cond = [_conditional_entropy_oracle(p) for p in (base, flat)]
    assert mi[0] > mi[1] + 1e-3 and cond[0] < cond[1] - 1e-3
    for m, c, h in zip(mi, cond, h_j, strict=True):
        assert abs(m - (h - c)) <= TOL  # eq:MIform
