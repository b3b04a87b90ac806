"""The losses of VM3-AC (Sec. 4.1), one function per equation, each with its gradients.

All losses of one update step use the same noise ``(z, eps)`` (derivations 1.4 item
1) and one parameter snapshot.  Conventions (style.md): ``V^i`` includes this
step's entropy and log-q bonus; ``Q^i = r^i + gamma E[V_bar^i(x')]`` does not.
Every loss is a per-agent batch mean ``(1/B) sum_b``; agent i's parameters
receive only the gradient of agent i's loss (D-71).  Targets are plain arrays
(stop-gradient by construction, derivations G10-G12).

Shapes: B batch, N agents, O observation, A action, Z latent, X critic input,
L latents per transition (1 except for the ``nce`` estimator).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from vm3ac_ref.batch import Dims, Noise
from vm3ac_ref.config import VM3ACConfig
from vm3ac_ref.distributions import squashed_gaussian_sample
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.information import (
    log_pi_backward,
    log_pi_estimate,
    log_q_pair_means,
    log_q_pairs,
    log_q_pairs_backward,
    term_a,
)
from vm3ac_ref.networks import (
    action_columns,
    actor_q_input,
    latent_stack,
    policy_backward,
    policy_forward,
    policy_input,
    scalar_forward,
    stack_input,
)
from vm3ac_ref.nn import cache_rows, mlp_backward_partial
from vm3ac_ref.records import ActorConstants, ActorRecord


# ------------------------------------------------------------------ value V
def value_target(
    q1: np.ndarray, q2: np.ndarray, log_pi: np.ndarray, mi: np.ndarray, beta: float, c: float
) -> np.ndarray:
    """Target V_hat of eq:practical_value (Sec. 4.1), a constant of the V loss.

    ``V_hat^i_b = min(Q^{i,1}, Q^{i,2})(x_b, a~_b) - beta log pi^i(a~^i_b | o^i_b) + c M^i_b``
    with fresh same-z actions ``a~`` (derivations 1.4 item 5, 1.5 item 2), ``c`` =
    ``cfg.mi_coefficient(N)`` and ``M^i`` of :func:`vm3ac_ref.information.mi_term`.
    Shapes: every array ``(N, B)`` -> ``(N, B)``.
    """
    return np.minimum(q1, q2) - beta * log_pi + c * mi  # (N, B)


def value_loss(
    v: Mapping[str, np.ndarray], v_in: np.ndarray, v_hat: np.ndarray, out=None
) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """eq:practical_value (Sec. 4.1): ``L_V(psi^i) = (1/B) sum_b (V_psi^i(x_b) - V_hat^i_b)^2 / 2``.

    ``v``: the stacked value nets (``critic.group("v")``); ``v_in``: ``x (B, X)``
    shared, or ``o (N, B, O)`` for I-SAC; ``v_hat (N, B)`` is a constant (derivations G10).
    Returns ``(loss (N,), grads of v, values V^i(x_b) (N, B))``; ``out``: views
    (``critic.group("v")`` of a gradient buffer) the gradients are written into.
    """
    n, b = v_hat.shape
    values, cache = scalar_forward(v, stack_input(v_in, n))  # (N, B)
    resid = values - v_hat  # (N, B)
    loss = 0.5 * np.mean(resid * resid, axis=1)  # (N,)
    _, grads = mlp_backward_partial((resid / b)[..., None], cache, None, True, out)
    return loss, grads, values


# ---------------------------------------------------------------- critics Q
def critic_target(
    rewards: np.ndarray, terminated: np.ndarray, v_bar_next: np.ndarray, gamma: float
) -> np.ndarray:
    """Target Q_hat of eq:loss_critic2 (Sec. 4.1) with the terminal mask (derivations 1.4 item 6).

    ``Q_hat^i_b = r^i_b + gamma (1 - d_b) V_bar^i(x'_b)``; a truncation has
    ``d = 0`` and bootstraps.  Shapes: ``rewards, v_bar_next (N, B)``,
    ``terminated (B,)`` -> ``(N, B)``.
    """
    return rewards + gamma * (1.0 - terminated) * v_bar_next  # (N, B)


def critic_loss(
    q: Mapping[str, np.ndarray], q_in: np.ndarray, q_hat: np.ndarray, out=None
) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """eq:loss_critic1 (Sec. 4.1), both critics: ``L_Q(theta^{i,k}) = mean_b (Q - Q_hat)^2 / 2``.

    ``q``: the 2N stacked critics (``critic.group("q")``, ``Q^{i,k}`` at
    ``(k-1) N + i``); ``q_in``: ``[x, a]`` with buffer actions, ``(B, X + N A)``
    shared or ``(N, B, O + A)`` for I-SAC; ``q_hat (N, B)`` a constant (derivations G11).
    Returns ``(loss (2, N), grads of q, values (2, N, B))``, ``values[k-1, i]
    = Q^{i,k}(x_b, a_b)``; ``out``: views the gradients are written into.
    """
    n, b = q_hat.shape
    values, cache = scalar_forward(q, stack_input(q_in, 2 * n))  # (2N, B)
    resid = values - np.concatenate([q_hat, q_hat], axis=0)  # (2N, B)
    loss = 0.5 * np.mean(resid * resid, axis=1).reshape(2, n)  # (2, N)
    _, grads = mlp_backward_partial((resid / b)[..., None], cache, None, True, out)
    return loss, grads, values.reshape(2, n, b)


# -------------------------------------------------------------------- actor
def sample_actions(policy: Mapping[str, np.ndarray], obs: np.ndarray, noise: Noise, cfg):
    """eq:monte_policy (Sec. 4.1): reparameterised actions and the ``log pi`` estimate.

    ``a~^k = tanh(m_k + exp(l_k) eps^k)`` with ``[m_k, l_k]`` the heads at
    ``[o^k, z]``; the heads are also evaluated at ``z_extra`` for ``nce``
    (one batched pass over the L latents).  Shapes: ``obs (N, B, O)`` ->
    ``a (N, B, A)``, ``log_pi (N, B)``; returns ``(a, log_pi, cache)``; the
    cache's last element is ``(mu, log_std (N, L, B, A), u (N, B, A))``.
    """
    n, b, _ = obs.shape
    z_all = latent_stack(noise)  # (L, B, Z)
    n_lat = z_all.shape[0]
    obs_rep = np.concatenate([obs] * n_lat, axis=1) if n_lat > 1 else obs  # (N, L B, O)
    inp = policy_input(obs_rep, z_all.reshape(n_lat * b, z_all.shape[-1]))  # (N, L B, O + Z)
    mu, log_std, p_cache = policy_forward(policy, inp, cfg)  # (N, L B, A)
    mu4 = mu.reshape(n, n_lat, b, -1)  # (N, L, B, A)
    ls4 = log_std.reshape(n, n_lat, b, -1)  # (N, L, B, A)
    log_pi, e_cache = log_pi_estimate(mu4, ls4, noise.eps, cfg.entropy_estimator)  # (N, B)
    a, u = squashed_gaussian_sample(mu4[:, 0], ls4[:, 0], noise.eps)  # (N, B, A)
    return a, log_pi, (p_cache, e_cache, (mu4, ls4, u))


def sample_actions_backward(d_a: np.ndarray, d_logp: np.ndarray, cache, out=None):
    """Policy gradients of :func:`sample_actions` from ``d_a (N, B, A)`` and ``d_logp (N, B)``.

    ``out``: views the gradients are written into (``policy_backward``).
    """
    p_cache, e_cache, _ = cache
    d_mu4, d_ls4 = log_pi_backward(d_a, d_logp, e_cache)  # (N, L, B, A)
    n, n_lat, b, a_dim = d_mu4.shape
    shape = (n, n_lat * b, a_dim)
    return policy_backward(d_mu4.reshape(shape), d_ls4.reshape(shape), p_cache, out)


def _actor_forward(actor: FlatParams, critic: FlatParams, obs, x, noise, cfg, dims, const):
    """Forward pass of eq:loss_actor_va; returns (per-agent loss (N,), aux, caches)."""
    n, c, beta = dims.n_agents, cfg.mi_coefficient(dims.n_agents), cfg.temperature
    a, log_pi, s_cache = sample_actions(actor.group("policy"), obs, noise, cfg)
    a_sg = a if const is None else const.a_sg  # derivations 1.5 item 5: same-z samples, sg
    q_all = critic.group("q")
    inp = actor_q_input(x, obs, a, a_sg, cfg.centralized)  # (N, B, I)
    q12, c12 = scalar_forward(q_all, np.concatenate([inp, inp]))  # (2N, B): both critics at once
    q1, q2 = q12[:n], q12[n:]  # (N, B) each
    c1, c2 = cache_rows(c12, slice(0, n)), cache_rows(c12, slice(n, 2 * n))
    lam = np.zeros((n, n - 1, a.shape[1]), a.dtype)  # (N, N-1, B)
    q_cache, qxi_mean = None, None
    if cfg.uses_mi:
        lam, q_cache = log_q_pairs(actor.group("qxi"), obs, a, a_sg, cfg.sigma_q)  # term (b)
        qxi_mean = log_q_pair_means(q_cache, n)  # (N, N-1, B, A)
    lam_a = term_a(lam) if const is None else const.lam_a  # term (a): a value only
    q_actor = q1 if cfg.actor_q == "q1" else np.minimum(q1, q2)  # D-75
    mi = (lam_a + lam).sum(axis=1)  # M^i = sum_j [lambda^{i|j} + lambda^{j|i}], (N, B)
    per_b = -q_actor + beta * log_pi - c * mi  # (N, B)
    mu4, ls4, u = s_cache[2]
    const_used = ActorConstants(a_sg, lam_a)
    aux = ActorRecord(mu4, ls4, u, a, log_pi, q1, q2, qxi_mean, lam, mi, const_used)
    return per_b.mean(axis=1), aux, (s_cache, c1, c2, q_cache)


def _actor_backward(aux: ActorRecord, caches, cfg: VM3ACConfig, dims: Dims, out=None):
    """Gradients of eq:loss_actor_va w.r.t. phi^i (policy) and xi^i (q_xi), term (b) only.

    ``out``: a gradient buffer of the actor layout to write them into, or None.
    """
    s_cache, c1, c2, q_cache = caches
    n, b = aux.log_pi.shape
    cols = action_columns(dims, cfg.centralized)  # (N, A)
    d_q = np.full((n, b), -1.0 / b, dtype=aux.log_pi.dtype)  # dL/dQ_actor
    if cfg.actor_q == "q1":
        d_a, _ = mlp_backward_partial(d_q[..., None], c1, cols, param_grads=False)
    else:
        first = aux.q1 <= aux.q2  # ties go to critic 1 (D-75)
        d_a1, _ = mlp_backward_partial((d_q * first)[..., None], c1, cols, param_grads=False)
        d_a2, _ = mlp_backward_partial((d_q * ~first)[..., None], c2, cols, param_grads=False)
        d_a = d_a1 + d_a2  # (N, B, A)
    grads = {}
    if cfg.uses_mi:
        c = cfg.mi_coefficient(n)
        d_lam = np.full(aux.lam.shape, -c / b, dtype=aux.lam.dtype)  # (N, N-1, B)
        g_qxi, d_a_in = log_q_pairs_backward(d_lam, q_cache, out and out.group("qxi"))
        d_a = d_a + d_a_in
        grads.update({f"qxi/{k}": v for k, v in g_qxi.items()})
    d_logp = np.full((n, b), cfg.temperature / b, dtype=aux.log_pi.dtype)  # (N, B)
    g_pol = sample_actions_backward(d_a, d_logp, s_cache, out and out.group("policy"))
    grads.update({f"policy/{k}": v for k, v in g_pol.items()})
    return grads


def actor_loss(
    actor: FlatParams,
    critic: FlatParams,
    obs: np.ndarray,
    x: np.ndarray,
    noise: Noise,
    cfg: VM3ACConfig,
    dims: Dims,
    const: ActorConstants | None = None,
    out: FlatParams | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray], ActorRecord]:
    """eq:loss_actor_va with eq:qxiiij (Sec. 4.1), minimised jointly over (phi^i, xi^i).

    ``L^i = (1/B) sum_b [ -Q^{i,1}(x_b, a~^i_b(phi^i), sg(a~^{-i}_b))
    + beta log pi^i(a~^i_b | o^i_b)
    - c sum_{j != i} ( sg(lambda^{i|j}_b) + lambda^{j|i}_b(phi^i, xi^i; sg(a~^j_b)) ) ]``
    (derivations 1.4 item 7): term (a) ``lambda^{i|j}`` (agent j's net) is a constant,
    the gradient flows through term (b) only; the critics are frozen.
    ``actor_q = "min"`` uses ``min(Q^{i,1}, Q^{i,2})``.  ``const=None`` takes
    the constants from this very pass (their values equal the live ones);
    passing ``const`` freezes them (the surrogate whose derivative the
    gradients are, derivations G7-G8).
    Shapes: ``obs (N, B, O)``, ``x (B, X)`` -> ``(loss (N,), grads, aux)``;
    ``grads`` is keyed ``"policy/W0", ..., "qxi/W0", ...`` like the actor buffer;
    ``aux`` is the :class:`ActorRecord` of the pass.  ``out``: a buffer of the
    actor layout the gradients are written into (the update's gradient buffer).
    """
    loss, aux, caches = _actor_forward(actor, critic, obs, x, noise, cfg, dims, const)
    return loss, _actor_backward(aux, caches, cfg, dims, out), aux
