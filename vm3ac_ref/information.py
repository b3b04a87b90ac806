"""The information terms of VM3-AC's deep losses (Sec. 4.1) and their gradients.

* ``log_q_pairs``: the variational log-densities
  ``lambda^{j|i} = log N(a^j; mu_xi^i([o^i, o^j, a^i, onehot_N(j)]), sigma_q^2 I)``
  for every ordered pair (i, j != i), all pairs in one batched pass (derivations 1.4
  item 3);
* ``term_a`` and ``mi_term``: term (a) ``lambda^{i|j}`` (agent j's net, erratum
  E11) and ``M^i = sum_{j != i} [lambda^{i|j} + lambda^{j|i}]`` (derivations 1.4 item 4);
* ``log_pi_estimate``: the estimator of ``log pi^i(a^i | o^i)`` in eq:practical_value
  and eq:loss_actor_va -- ``conditional`` ``log pi(a | o, z)`` with the
  generating z (L = 1, the paper) or ``nce`` ``log (1/L) sum_l pi(a | o, z^l)``
  with ``z^1`` the generating z (derivations 1.5 item 1, D-62, D-72).

Index conventions: ``lam[i, m, b]`` is computed by agent i's net for its m-th
partner ``j = partners[i, m]`` (:func:`vm3ac_ref.networks.partner_index`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from vm3ac_ref.distributions import (
    LOG_2PI,
    gaussian_log_q,
    gaussian_log_q_backward,
    log1m_tanh_sq,
    squashed_gaussian_backward,
    squashed_gaussian_log_prob,
)
from vm3ac_ref.networks import partner_index, qxi_input
from vm3ac_ref.nn import mlp_apply, mlp_backward_partial

ESTIMATORS = ("conditional", "nce")


# ------------------------------------------------------------ variational log q
def log_q_pairs(
    qxi: Mapping[str, np.ndarray],
    obs: np.ndarray,
    a_in: np.ndarray,
    a_tgt: np.ndarray,
    sigma_q: float,
):
    """eq:qxiiij (Sec. 4.1): ``log q_xi^i(a^j | a^i, o^i, o^j)`` of every ordered pair (i, j).

    Derivations 1.4 item 3:
    ``lam[i, m, b] = -|a_tgt^j_b - mu^{i->j}_b|^2 / (2 sigma_q^2) - (A/2) log(2 pi sigma_q^2)``
    with ``j = partners[i, m]`` and ``mu^{i->j} = mu_xi^i([o^i, o^j, a_in^i, onehot_N(j)])``.
    ``a_in`` is the predicting agent's action (live in term (b)), ``a_tgt`` the
    predicted one (a constant in every loss).
    Shapes: ``obs (N, B, O)``, ``a_in, a_tgt (N, B, A)`` -> ``lam (N, N-1, B)``;
    returns ``(lam, cache)``.
    """
    n, b, a_dim = a_in.shape
    partners = partner_index(n)  # (N, N-1)
    mu, mlp_cache = mlp_apply(qxi, qxi_input(obs, a_in), "tanh")  # (N, (N-1) B, A)
    tgt = a_tgt[partners].reshape(n, (n - 1) * b, a_dim)  # (N, (N-1) B, A)
    lam = gaussian_log_q(tgt, mu, sigma_q)  # (N, (N-1) B)
    rows = 2 * obs.shape[-1] + np.arange(a_dim)  # a^i rows of the q_xi input, (A,)
    cache = (mlp_cache, tgt, mu, sigma_q, np.broadcast_to(rows, (n, a_dim)))
    return lam.reshape(n, n - 1, b), cache


def log_q_pair_means(cache, n_agents: int) -> np.ndarray:
    """The means ``mu^{i->j}`` a :func:`log_q_pairs` pass used, ``(N, N-1, B, A)`` (a view).

    ``[i, m]`` is agent i's prediction of its partner ``partners[i, m]``.
    """
    mu = cache[2]  # (N, (N-1) B, A), partner-major
    return mu.reshape(n_agents, n_agents - 1, -1, mu.shape[-1])


def log_q_pairs_backward(
    d_lam: np.ndarray, cache, out=None
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Gradients of :func:`log_q_pairs` w.r.t. xi and ``a_in``; ``a_tgt`` is a constant.

    ``dlog q/dmu = (a^j - mu) / sigma_q^2`` (derivations G6), then back through the
    tanh MLP; the ``a^i`` rows of the input gradient are summed over partners.
    Shapes: ``d_lam (N, N-1, B)`` -> ``(grads of q_xi, d_a_in (N, B, A))``;
    ``out``: views to write the gradients into (``mlp_backward_partial``).
    """
    mlp_cache, tgt, mu, sigma_q, rows = cache
    n, m, b = d_lam.shape
    _, d_mu = gaussian_log_q_backward(d_lam.reshape(n, m * b), tgt, mu, sigma_q)  # (N, M B, A)
    d_x, grads = mlp_backward_partial(d_mu, mlp_cache, rows, True, out)  # d_x (N, (N-1) B, A)
    d_a_in = d_x.reshape(n, m, b, -1).sum(axis=1)  # (N, B, A)
    return grads, d_a_in


def term_a(lam: np.ndarray) -> np.ndarray:
    """eq:qxiiij (Sec. 4.1), term (a) of every agent: ``lam_a[i, m] = lambda^{i|j}``.

    ``lambda^{i|j} = log q_xi^j(a^i | a^j, o^j, o^i)`` comes from agent j's net
    (erratum E11): it is ``lam[j, s]`` with ``s`` the slot of i among j's
    partners, ``s = i - [i > j]``.  Shapes: ``(N, N-1, B) -> (N, N-1, B)``.
    """
    n = lam.shape[0]
    partners = partner_index(n)  # (N, N-1)
    i = np.arange(n)[:, None]  # (N, 1)
    slot = i - (i > partners)  # (N, N-1)
    return lam[partners, slot]  # (N, N-1, B)


def mi_term(lam: np.ndarray) -> np.ndarray:
    """The MI term ``M^i = sum_{j != i} [lambda^{i|j} + lambda^{j|i}]`` (derivations 1.4 item 4).

    Shapes: ``lam (N, N-1, B)`` -> ``(N, B)``.
    """
    return (term_a(lam) + lam).sum(axis=1)  # (N, B)


# ---------------------------------------------------------- entropy estimators
def logmeanexp(x: np.ndarray, axis: int) -> np.ndarray:
    """``log mean_l exp(x_l)`` along ``axis``, max-subtracted (exact for one element)."""
    m = np.max(x, axis=axis, keepdims=True)
    return np.squeeze(m, axis=axis) + np.log(np.mean(np.exp(x - m), axis=axis))


def _nce_log_p(mu: np.ndarray, log_std: np.ndarray, eps: np.ndarray):
    """``log pi(a | o, z^l)`` for every l of the action generated with ``z^1``; ``(N, L, B)``.

    ``a = tanh(u1)``, ``u1 = m_1 + s_1 eps``; for ``l >= 2``
    ``log pi_l = sum_d [-r_d^2/2 - l_{l,d} - log(2 pi)/2 - log(1 - tanh^2 u1_d)]``,
    ``r = (u1 - m_l) / s_l``; for ``l = 1`` ``r = eps`` exactly (the conditional form).
    """
    u1 = mu[:, 0] + np.exp(log_std[:, 0]) * eps  # (N, B, A)
    s_rest = np.exp(log_std[:, 1:])  # (N, L-1, B, A)
    r = (u1[:, None] - mu[:, 1:]) / s_rest  # (N, L-1, B, A)
    gauss = (-0.5 * r * r - log_std[:, 1:] - 0.5 * LOG_2PI).sum(axis=-1)  # (N, L-1, B)
    log_det = log1m_tanh_sq(u1).sum(axis=-1)  # (N, B)
    log_p1 = squashed_gaussian_log_prob(mu[:, 0], log_std[:, 0], eps)  # (N, B)
    log_p = np.concatenate([log_p1[:, None], gauss - log_det[:, None]], axis=1)  # (N, L, B)
    return log_p, (u1, s_rest, r)


def log_pi_estimate(mu: np.ndarray, log_std: np.ndarray, eps: np.ndarray, estimator: str):
    """eq:monte_policy (Sec. 4.1): the estimate of ``log pi^i(a^i | o^i)`` in the losses.

    ``conditional`` (L = 1): ``log pi(a | o, z)`` with the generating z, whose
    negative mean estimates ``H(a | o, z) = H(a | o) - I(a; z | o)`` (derivations 1.5 item 1).
    ``nce``: ``log (1/L) sum_l pi(a | o, z^l)`` with ``z^1`` the generating z, a
    lower bound of ``H(a | o)`` for every L (InfoNCE structure; D-62).
    Shapes: ``mu, log_std (N, L, B, A)`` (policy heads at the L latents, the
    generating one first), ``eps (N, B, A)`` -> ``(log_pi (N, B), cache)``.
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator: expected one of {ESTIMATORS}, got {estimator!r}")
    if estimator == "conditional":
        if mu.shape[1] != 1:
            raise ValueError(f"conditional estimator: expected L = 1 latent, got {mu.shape[1]}")
        log_pi = squashed_gaussian_log_prob(mu[:, 0], log_std[:, 0], eps)  # (N, B)
        return log_pi, (estimator, mu, log_std, eps, None, None)
    log_p, aux = _nce_log_p(mu, log_std, eps)  # (N, L, B)
    log_pi = logmeanexp(log_p, axis=1)  # (N, B)
    weights = np.exp(log_p - np.max(log_p, axis=1, keepdims=True))  # (N, L, B)
    weights = weights / weights.sum(axis=1, keepdims=True)  # softmax over l
    return log_pi, (estimator, mu, log_std, eps, weights, aux)


def log_pi_backward(d_a: np.ndarray, d_logp: np.ndarray, cache):
    """Total gradients w.r.t. every policy head given ``dL/da (N, B, A)`` and ``dL/dlog pi (N, B)``.

    The action ``a = tanh(m_1 + s_1 eps)`` and the estimator are
    differentiated together, eps held fixed (derivations G5).  For ``nce``, with
    softmax weights ``w_l``: ``dm_l = g w_l r / s_l``, ``dl_l = g w_l (r^2 - 1)``
    for ``l >= 2``, and ``u1`` collects ``g w_l (-r / s_l + 2 tanh u1)``
    (derivations G16).  Returns ``d_mu, d_log_std (N, L, B, A)``.
    """
    estimator, mu, log_std, eps, w, aux = cache
    if estimator == "conditional":
        d_mu0, d_ls0 = squashed_gaussian_backward(d_a, d_logp, mu[:, 0], log_std[:, 0], eps)
        return d_mu0[:, None], d_ls0[:, None]
    u1, s_rest, r = aux
    d_mu0, d_ls0 = squashed_gaussian_backward(d_a, d_logp * w[:, 0], mu[:, 0], log_std[:, 0], eps)
    gw = (d_logp[:, None] * w[:, 1:])[..., None]  # (N, L-1, B, 1)
    d_mu_rest = gw * r / s_rest  # (N, L-1, B, A)
    d_ls_rest = gw * (r * r - 1.0)  # (N, L-1, B, A)
    d_u1 = (-gw * r / s_rest).sum(axis=1) + gw.sum(axis=1) * (2.0 * np.tanh(u1))  # (N, B, A)
    d_mu0 = d_mu0 + d_u1
    d_ls0 = d_ls0 + d_u1 * np.exp(log_std[:, 0]) * eps
    d_mu = np.concatenate([d_mu0[:, None], d_mu_rest], axis=1)  # (N, L, B, A)
    d_ls = np.concatenate([d_ls0[:, None], d_ls_rest], axis=1)  # (N, L, B, A)
    return d_mu, d_ls
