"""eq:MILB1 and eq:lb_mi2 (Sec. 3.2) on discrete actions: identities with their exact gaps.

The paper states ``I_ij >= H(a^j) + E log q(a^j | a^i)`` (eq:MILB1) because the
gap is a KL divergence.  These checks assert the identity itself (derivations 1.1,
4.1): the gap *equals* ``E_{a^i} KL(p(. | a^i) || q(. | a^i))``, and its
symmetrised form (eq:lb_mi2) equals the mean of the two one-sided gaps.  They
also check eq:MIform, the claim of Sec. 3 that conditionally independent
actions have zero MI, and the claim of Sec. 3.1 that a shared latent makes it
positive, through the chain ``I_ij <= min(I_iz, I_jz) <= H(z) <= log |Z|``.

Code under test: ``tabular.information`` (``pairwise_mutual_information``,
``mi_lower_bound``, ``mi_bound_gap``, ``symmetric_mi_lower_bound``,
``symmetric_mi_bound_gap``, ``latent_mutual_information``, ``exact_q``) on
``tabular.policies.LatentPolicy`` objects.  An arbitrary joint ``p(a^i, a^j)`` with
``p(a^i) > 0`` is written as a latent model with ``z = a^i``:
``p(z) = p(a^i)``, ``pi^i(a | z) = 1[a = z]``, ``pi^j(b | z) = p(b | a^i = z)``.
Oracle: SciPy (``scipy.stats.entropy`` for H and KL, ``scipy.special.xlogy`` for
``p log q`` with ``0 log 0 = 0``); see ``paper_checks/_oracles.py``.
"""

from __future__ import annotations

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from paper_checks import _oracles as orc
from tabular import information as info
from tabular.policies import LatentPolicy

# Sums of at most 36 terms p log q with |log q| < 100: float64 rounding stays below 1e-13.
TOL_IDENTITY = 1e-12
# |Z| = 1: the joint is an exact outer product up to the rounding of the marginals' sums.
TOL_NO_LATENT = 1e-14
N_EXAMPLES = 40

sizes = st.integers(min_value=2, max_value=6)
concentrations = st.floats(min_value=0.2, max_value=3.0)
seeds = st.integers(min_value=0, max_value=2**32 - 1)


def _joint_and_q(n_x, n_y, conc, seed, zero_cells):
    """A random joint ``p (Ai, Aj)`` (optionally with zero cells) and full-support ``q(y | x)``."""
    rng = np.random.default_rng(seed)
    p = orc.dirichlet_table(rng, (n_x, n_y), conc)  # (Ai, Aj)
    if zero_cells:
        keep = rng.random((n_x, n_y)) < 0.6  # (Ai, Aj)
        keep[np.arange(n_x), rng.integers(n_y, size=n_x)] = True  # p(a^i) > 0 in every row
        p = np.where(keep, p, 0.0) / np.where(keep, p, 0.0).sum()
    q_y_x = orc.dirichlet_rows(rng, n_x, n_y, conc)  # (Ai, Aj)
    q_x_y = orc.dirichlet_rows(rng, n_y, n_x, conc)  # (Aj, Ai)
    return p, q_y_x, q_x_y


def _as_model(p, q_y_x, q_x_y):
    """The joint as a one-state latent model with z = a^i, and q as a VariationalQ."""
    cond, _ = orc.conditional_rows(p)  # (Ai, Aj)
    n_x = p.shape[0]
    policy = LatentPolicy((np.eye(n_x)[None], cond[None]), p.sum(axis=1))  # (1, Z=Ai, A) tables
    q = info.VariationalQ({(1, 0): q_y_x[None], (0, 1): q_x_y[None]})  # (1, Ai, Aj), (1, Aj, Ai)
    return policy, q


def _bound_milb1(p, q_y_x):
    """Right-hand side of eq:MILB1: ``H(a^j) + E_p log q(a^j | a^i)``."""
    return orc.entropy(p.sum(axis=0)) + orc.expected_log(p, q_y_x)


@settings(max_examples=N_EXAMPLES)
@given(sizes, sizes, concentrations, seeds, st.booleans())
@example(2, 2, 0.2, 0, True)
def test_milb1_gap_equals_expected_kl(n_x, n_y, conc, seed, zero_cells):
    """I_ij - [H_j + E log q(a^j|a^i)] == E_{a^i} KL(p(.|a^i) || q(.|a^i)) (eq:MILB1)."""
    p, q_y_x, q_x_y = _joint_and_q(n_x, n_y, conc, seed, zero_cells)
    policy, q = _as_model(p, q_y_x, q_x_y)
    mi = info.pairwise_mutual_information(policy, 0, 1)[0]
    bound = info.mi_lower_bound(policy, q, 1, 0)[0]
    gap = info.mi_bound_gap(policy, q, 1, 0)[0]
    assert abs(mi - orc.mutual_information(p)) <= TOL_IDENTITY
    assert abs(bound - _bound_milb1(p, q_y_x)) <= TOL_IDENTITY * (1.0 + abs(bound))
    assert abs(gap - orc.expected_kl(p, q_y_x)) <= TOL_IDENTITY * (1.0 + gap)
    assert abs((mi - bound) - gap) <= TOL_IDENTITY * (1.0 + gap)
    assert gap >= 0.0


@settings(max_examples=N_EXAMPLES)
@given(sizes, sizes, concentrations, seeds, st.booleans())
def test_milb1_is_tight_at_the_exact_conditional(n_x, n_y, conc, seed, zero_cells):
    """With q(a^j|a^i) = p(a^j|a^i) the bound of eq:MILB1 equals I_ij."""
    p, q_y_x, q_x_y = _joint_and_q(n_x, n_y, conc, seed, zero_cells)
    policy, _ = _as_model(p, q_y_x, q_x_y)
    exact_q = info.exact_q(policy)
    mi = orc.mutual_information(p)
    assert abs(mi - _bound_milb1(p, orc.conditional_rows(p)[0])) <= TOL_IDENTITY
    assert abs(mi - info.mi_lower_bound(policy, exact_q, 1, 0)[0]) <= TOL_IDENTITY
    assert abs(mi - info.symmetric_mi_lower_bound(policy, exact_q, 0, 1)[0]) <= TOL_IDENTITY


@settings(max_examples=N_EXAMPLES)
@given(sizes, sizes, concentrations, seeds, st.floats(min_value=0.05, max_value=1.0))
def test_milb1_gap_is_strict_by_pinsker(n_x, n_y, conc, seed, t):
    """A perturbed q loses at least (1/2) E_x ||p(.|x) - q(.|x)||_1^2 (Pinsker), hence > 0."""
    p, r, q_x_y = _joint_and_q(n_x, n_y, conc, seed, False)
    exact, _ = orc.conditional_rows(p)
    q = (1.0 - t) * exact + t * r  # (Ai, Aj)
    policy, q_model = _as_model(p, q, q_x_y)
    gap = info.mi_bound_gap(policy, q_model, 1, 0)[0]
    pinsker = 0.5 * orc.total_variation_sq(p, q)
    assert gap >= pinsker - TOL_IDENTITY
    assert pinsker > 0.0
    assert gap > 0.0


@settings(max_examples=N_EXAMPLES)
@given(sizes, sizes, concentrations, seeds, st.booleans())
@example(2, 2, 0.2, 0, True)
def test_lb_mi2_gap_equals_half_the_two_expected_kls(n_x, n_y, conc, seed, zero_cells):
    """I_ij - (1/2)[H_i + H_j + E log q(a^i|a^j) + E log q(a^j|a^i)] == (1/2)(KL_j|i + KL_i|j)."""
    p, q_y_x, q_x_y = _joint_and_q(n_x, n_y, conc, seed, zero_cells)
    policy, q = _as_model(p, q_y_x, q_x_y)
    h_i, h_j = orc.entropy(p.sum(axis=1)), orc.entropy(p.sum(axis=0))
    bound = 0.5 * (h_i + h_j + orc.expected_log(p.T, q_x_y) + orc.expected_log(p, q_y_x))
    half_kls = 0.5 * (orc.expected_kl(p, q_y_x) + orc.expected_kl(p.T, q_x_y))
    module_bound = info.symmetric_mi_lower_bound(policy, q, 0, 1)[0]
    module_gap = info.symmetric_mi_bound_gap(policy, q, 0, 1)[0]
    assert abs(module_bound - bound) <= TOL_IDENTITY * (1.0 + abs(bound))
    assert abs(module_gap - half_kls) <= TOL_IDENTITY * (1.0 + half_kls)
    assert abs((orc.mutual_information(p) - bound) - half_kls) <= TOL_IDENTITY * (1.0 + half_kls)


@settings(max_examples=N_EXAMPLES)
@given(sizes, sizes, concentrations, seeds, st.booleans())
def test_miform_mi_equals_entropy_minus_conditional_entropy(n_x, n_y, conc, seed, zero_cells):
    """eq:MIform: I(a^i; a^j) = H(a^j) - H(a^j | a^i), H(a^j|a^i) = H(a^i, a^j) - H(a^i)."""
    p, q_y_x, q_x_y = _joint_and_q(n_x, n_y, conc, seed, zero_cells)
    policy, _ = _as_model(p, q_y_x, q_x_y)
    h_j_given_i = orc.entropy(p, n_axes=2) - orc.entropy(p.sum(axis=1))
    mi = info.pairwise_mutual_information(policy, 0, 1)[0]
    assert abs(mi - (orc.entropy(p.sum(axis=0)) - h_j_given_i)) <= TOL_IDENTITY


def _latent_model(n_z, n_i, n_j, conc, seed):
    """A one-state two-agent latent model: the LatentPolicy and its raw tables."""
    rng = np.random.default_rng(seed)
    p_z = 0.5 * rng.dirichlet(np.full(n_z, conc)) + 0.5 / n_z  # (Z,), p(z) > 0
    pi_i = orc.dirichlet_rows(rng, n_z, n_i, conc)  # (Z, Ai)
    pi_j = orc.dirichlet_rows(rng, n_z, n_j, conc)  # (Z, Aj)
    return LatentPolicy((pi_i[None], pi_j[None]), p_z), p_z, pi_i, pi_j


@settings(max_examples=N_EXAMPLES)
@given(st.integers(min_value=1, max_value=5), sizes, sizes, concentrations, seeds)
@example(1, 3, 3, 0.5, 1)
def test_latent_mi_chain_is_bounded_by_latent_entropy(n_z, n_i, n_j, conc, seed):
    """Sec. 3.1 latent model: I_ij <= min(I_iz, I_jz) <= H(z) <= log|Z| (data processing)."""
    policy, p_z, pi_i, pi_j = _latent_model(n_z, n_i, n_j, conc, seed)
    i_ij = info.pairwise_mutual_information(policy, 0, 1)[0]
    i_iz, i_jz = info.latent_mutual_information(policy)[:, 0]
    assert abs(i_ij - orc.mutual_information(orc.latent_joint(p_z, [pi_i, pi_j]))) <= TOL_IDENTITY
    assert abs(i_iz - orc.latent_action_mi(p_z, pi_i)) <= TOL_IDENTITY
    assert abs(i_jz - orc.latent_action_mi(p_z, pi_j)) <= TOL_IDENTITY
    h_z = orc.entropy(p_z)
    assert i_ij <= min(i_iz, i_jz) + TOL_IDENTITY
    assert max(i_iz, i_jz) <= h_z + TOL_IDENTITY
    assert h_z <= np.log(n_z) + TOL_IDENTITY


@settings(max_examples=N_EXAMPLES)
@given(sizes, sizes, concentrations, seeds)
def test_no_latent_gives_zero_mi(n_i, n_j, conc, seed):
    """Sec. 3 (Fig. 1a): without a latent (|Z| = 1) the actions are independent and I_ij = 0."""
    policy, p_z, pi_i, pi_j = _latent_model(1, n_i, n_j, conc, seed)
    assert abs(info.pairwise_mutual_information(policy, 0, 1)[0]) <= TOL_NO_LATENT
    assert abs(orc.mutual_information(orc.latent_joint(p_z, [pi_i, pi_j]))) <= TOL_NO_LATENT


def test_shared_latent_induces_positive_mi():
    """Sec. 3.1: a shared z makes I > 0; a^k = z on |Z| = 2 reaches I = H(z) = log 2.

    Negative control: the same policies driven by independent latents give I = 0.
    """
    p_z = np.array([0.5, 0.5])  # (Z,)
    follow_z = np.eye(2)  # (Z, A): a^k = z
    policy = LatentPolicy((follow_z[None], follow_z[None]), p_z)
    shared = orc.latent_joint(p_z, [follow_z, follow_z])  # (A, A)
    independent = np.outer(p_z @ follow_z, p_z @ follow_z)  # (A, A): each agent its own z
    assert abs(info.pairwise_mutual_information(policy, 0, 1)[0] - np.log(2.0)) <= TOL_IDENTITY
    assert abs(orc.mutual_information(shared) - np.log(2.0)) <= TOL_IDENTITY
    assert abs(orc.mutual_information(independent)) <= TOL_NO_LATENT
