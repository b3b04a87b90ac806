"""Independent reference computations (oracles) for the paper checks (D-100).

Nothing here imports ``vm3ac_ref`` or ``tabular``: every quantity is computed
from its textbook definition with SciPy (``scipy.stats.entropy`` for entropies
and KL divergences, ``scipy.special.xlogy`` so that ``0 log 0 = 0``,
``scipy.stats.multivariate_normal`` for Gaussian entropies), so the code under
test is compared with a route it does not share.

Shapes use the project's letters plus ``Z`` (latent values) and, for a pair of
agents ``i, j``, ``Ai, Aj`` (their action counts or action dimensions).
"""

from __future__ import annotations

import string

import numpy as np
from scipy import special, stats


# ------------------------------------------------------------ discrete tables
def dirichlet_table(rng: np.random.Generator, shape: tuple[int, ...], concentration: float):
    """A random probability table of ``shape`` (all cells sum to 1), Dirichlet(concentration)."""
    flat = rng.dirichlet(np.full(int(np.prod(shape)), concentration))  # (prod(shape),)
    return flat.reshape(shape)


def dirichlet_rows(rng: np.random.Generator, n_rows: int, n_cols: int, concentration: float):
    """``n_rows`` independent Dirichlet(concentration) distributions, shape ``(n_rows, n_cols)``."""
    return rng.dirichlet(np.full(n_cols, concentration), size=n_rows)  # (n_rows, n_cols)


def entropy(p: np.ndarray, n_axes: int = 1) -> np.ndarray:
    """Shannon entropy (nats) over the last ``n_axes`` axes of ``p`` (``scipy.stats.entropy``).

    ``p (..., A)`` (or ``(..., Ai, Aj)`` with ``n_axes = 2``) -> ``(...)``.
    """
    flat = p.reshape((*p.shape[: p.ndim - n_axes], -1))  # (..., prod)
    return stats.entropy(flat, axis=-1)


def mutual_information(p_xy: np.ndarray) -> np.ndarray:
    """``I(X;Y) = KL(p(x, y) || p(x) p(y))`` (scipy) of joints ``(..., Ai, Aj)`` -> ``(...)``."""
    outer = p_xy.sum(axis=-1)[..., :, None] * p_xy.sum(axis=-2)[..., None, :]  # (..., Ai, Aj)
    lead = p_xy.shape[:-2]
    return stats.entropy(p_xy.reshape((*lead, -1)), outer.reshape((*lead, -1)), axis=-1)


def conditional_rows(p_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``p(y | x)`` rows ``(..., Ai, Aj)`` and the mask of rows with ``p(x) > 0`` ``(..., Ai)``.

    Rows with ``p(x) = 0`` are set uniform (they carry no weight anywhere).
    """
    px = p_xy.sum(axis=-1)  # (..., Ai)
    support = px > 0
    safe = np.where(support, px, 1.0)[..., None]  # (..., Ai, 1)
    cond = np.where(support[..., None], p_xy / safe, 1.0 / p_xy.shape[-1])  # (..., Ai, Aj)
    return cond, support


def expected_kl(p_xy: np.ndarray, q_y_given_x: np.ndarray) -> np.ndarray:
    """``sum_x p(x) KL(p(. | x) || q(. | x))`` (rows of ``q`` are ``q(y | x)``), via scipy.

    ``p_xy, q_y_given_x (..., Ai, Aj)`` -> ``(...)``.
    """
    cond, support = conditional_rows(p_xy)
    kl_rows = stats.entropy(cond, q_y_given_x, axis=-1)  # (..., Ai)
    return np.where(support, p_xy.sum(axis=-1) * kl_rows, 0.0).sum(axis=-1)


def expected_log(p: np.ndarray, q: np.ndarray, n_axes: int = 2) -> np.ndarray:
    """``sum p log q`` over the last ``n_axes`` axes, ``0 log 0 = 0`` (``scipy.special.xlogy``)."""
    return special.xlogy(p, q).sum(axis=tuple(range(-n_axes, 0)))


def total_variation_sq(p_xy: np.ndarray, q_y_given_x: np.ndarray) -> np.ndarray:
    """``sum_x p(x) ||p(. | x) - q(. | x)||_1^2`` (the Pinsker side of the gap); ``(...)``."""
    cond, support = conditional_rows(p_xy)
    l1 = np.abs(cond - q_y_given_x).sum(axis=-1)  # (..., Ai)
    return np.where(support, p_xy.sum(axis=-1) * l1**2, 0.0).sum(axis=-1)


# ---------------------------------------------------------------- latent models
def latent_joint(p_z: np.ndarray, policies: list[np.ndarray]) -> np.ndarray:
    """``p(a^1, ..., a^N) = sum_z p(z) prod_k pi^k(a^k | z)``, shape ``(A1, ..., AN)``.

    ``p_z (Z,)``, ``policies[k] (Z, Ak)``.  One einsum over all agents.
    """
    letters = string.ascii_lowercase[: len(policies)]
    spec = "z," + ",".join("z" + c for c in letters) + "->" + letters
    return np.einsum(spec, p_z, *policies)  # (A1, ..., AN)


def pair_marginal(joint: np.ndarray, i: int, j: int) -> np.ndarray:
    """The ``(a^i, a^j)`` marginal ``(Ai, Aj)`` of an N-agent joint table (``i != j``)."""
    others = tuple(k for k in range(joint.ndim) if k not in (i, j))
    pair = joint.sum(axis=others)  # axes in the order (min(i, j), max(i, j))
    return pair if i < j else pair.T


def latent_action_mi(p_z: np.ndarray, policy: np.ndarray) -> float:
    """``I(a; z)`` of ``p(z) pi(a | z)``: the MI of the joint table ``(Z, A)``."""
    return mutual_information(p_z[:, None] * policy)


# ------------------------------------------------------------------ Gaussians
def log_one_minus_tanh_sq(u: np.ndarray) -> np.ndarray:
    """``log(1 - tanh(u)^2) = -2 log cosh u = -2 (|u| + log1p(exp(-2|u|)) - log 2)``; same shape.

    The textbook log-cosh form: accurate where ``tanh(u)^2`` rounds to 1.
    """
    m = np.abs(u)
    return -2.0 * (m + np.log1p(np.exp(-2.0 * m)) - np.log(2.0))


def gaussian_entropy(cov: np.ndarray) -> float:
    """Differential entropy of ``N(0, cov)``: ``scipy.stats.multivariate_normal.entropy``."""
    return float(stats.multivariate_normal(mean=np.zeros(cov.shape[0]), cov=cov).entropy())


def gaussian_mi(cov: np.ndarray, d_i: int) -> float:
    """``I(a^i; a^j) = h(a^i) + h(a^j) - h(a^i, a^j)`` of a joint Gaussian, via scipy entropies.

    ``cov (Ai + Aj, Ai + Aj)`` with the ``a^i`` block first.
    """
    return (
        gaussian_entropy(cov[:d_i, :d_i])
        + gaussian_entropy(cov[d_i:, d_i:])
        - gaussian_entropy(cov)
    )


def gaussian_kl(cov_p: np.ndarray, cov_q: np.ndarray) -> float:
    """``KL(N(0, cov_p) || N(0, cov_q))`` by the general formula (numpy linear algebra).

    ``(1/2) [tr(cov_q^-1 cov_p) - d + log det cov_q - log det cov_p]``.
    """
    d = cov_p.shape[0]
    trace = float(np.trace(np.linalg.solve(cov_q, cov_p)))
    logdet_q = np.linalg.slogdet(cov_q)[1]
    logdet_p = np.linalg.slogdet(cov_p)[1]
    return 0.5 * (trace - d + logdet_q - logdet_p)


# ------------------------------------------------- regularised values, from the definitions
# Plain arrays only (no tabular objects): ``tables[k] (S, Z, A_k)``, ``prior (Z,)``,
# ``q_tables[(j, i)] (S, A_i, A_j) = q(a^j | a^i, s)``, ``transitions (S, K, S)`` and
# ``rewards (N, S, K)`` with K the row-major joint index.
def mi_coefficient(beta: float, mi_coef: str, n_agents: int) -> float:
    """``c`` written from the paper: beta/N (eq:obj_mmi_bound_agent), beta/(N-1) (E1), or 0."""
    return {"paper": beta / n_agents, "bound": beta / (n_agents - 1), "none": 0.0}[mi_coef]


def state_joint(tables, prior: np.ndarray, s: int) -> np.ndarray:
    """``p_s(a^1, ..., a^N) = sum_z p(z) prod_k pi^k(a^k | s, z)``, shape ``(A1, ..., AN)``."""
    return latent_joint(prior, [t[s] for t in tables])


def agent_regularizer_from_definition(
    tables, prior, q_tables, i: int, beta: float, entropy_mode: str, mi_coef: str
) -> np.ndarray:
    """``h_i(s)`` of eq:bellman2 from its definition (derivations 1.1, 3.2), by scipy; ``(S,)``.

    ``beta H(pi_bar^i(. | s))`` (``marginal``), ``beta sum_z p(z) H(pi^i(. | s, z))``
    (``conditional``) or 0 (``none``), plus ``c sum_{j != i} E_{p_s}[log q(a^j | a^i, s)
    + log q(a^i | a^j, s)]`` with the pair marginals of the latent joint.
    """
    n, n_s = len(tables), tables[0].shape[0]
    c = mi_coefficient(beta, mi_coef, n)
    h = np.zeros(n_s)
    for s in range(n_s):
        if entropy_mode == "marginal":
            h[s] += beta * entropy(prior @ tables[i][s])
        elif entropy_mode == "conditional":
            h[s] += beta * float(prior @ entropy(tables[i][s]))
        joint = state_joint(tables, prior, s)
        for j in range(n):
            if j != i and c != 0.0:
                p_ij = pair_marginal(joint, i, j)  # (Ai, Aj)
                h[s] += c * expected_log(p_ij, q_tables[(j, i)][s])  # log q(a^j | a^i)
                h[s] += c * expected_log(p_ij.T, q_tables[(i, j)][s])  # log q(a^i | a^j)
    return h


def joint_policy_table(tables, prior) -> np.ndarray:
    """``pi(a | s)`` flattened row-major over joint actions, ``(S, K)``."""
    return np.stack([state_joint(tables, prior, s).reshape(-1) for s in range(tables[0].shape[0])])


def q_pi_from_definition(
    transitions, rewards, gamma, tables, prior, q_tables, beta, entropy_mode, mi_coef
) -> np.ndarray:
    """``Q_i^pi`` of eq:value_function1/2 for every agent, ``(N, S, K)``, by a numpy solve.

    ``V_i = (I - gamma P_S)^{-1} (r_bar_i + h_i)`` with ``P_S(s'|s) = sum_a pi(a|s) T(s'|s,a)``
    and ``r_bar_i(s) = sum_a pi(a|s) r^i(s,a)``, then ``Q_i = r^i + gamma T V_i``.
    """
    n, n_s = len(tables), transitions.shape[0]
    pi = joint_policy_table(tables, prior)  # (S, K)
    p_s = np.einsum("sk,skt->st", pi, transitions)  # (S, S)
    out = np.empty_like(rewards, dtype=np.float64)
    for i in range(n):
        h = agent_regularizer_from_definition(
            tables, prior, q_tables, i, beta, entropy_mode, mi_coef
        )
        r_bar = np.einsum("sk,sk->s", pi, rewards[i])  # (S,)
        v = np.linalg.solve(np.eye(n_s) - gamma * p_s, r_bar + h)  # (S,)
        out[i] = rewards[i] + gamma * transitions @ v
    return out


def improvement_objective_from_definition(
    tables, prior, q_tables, i, q_old_i, beta, entropy_mode, mi_coef
) -> np.ndarray:
    """``F_s(pi, q) = sum_a pi(a|s) Q_old(s, a) + h_i(s)`` of eq:policy_improvement; ``(S,)``."""
    pi = joint_policy_table(tables, prior)  # (S, K)
    h = agent_regularizer_from_definition(tables, prior, q_tables, i, beta, entropy_mode, mi_coef)
    return np.einsum("sk,sk->s", pi, q_old_i) + h


def exact_conditional_table(tables, prior, j: int, i: int) -> np.ndarray:
    """``p(a^j | a^i, s)`` of the latent joint, ``(S, A_i, A_j)``; uniform rows where p(a^i) = 0."""
    rows = []
    for s in range(tables[0].shape[0]):
        cond, _ = conditional_rows(pair_marginal(state_joint(tables, prior, s), i, j))
        rows.append(cond)
    return np.stack(rows)
