"""Continuous-action MAVEN (Appendix F): the idea of MAVEN (Mahajan et al. 2019) on actor-critic.

Appendix F says only that "the idea of MAVEN [was applied] to actor-critic".
This port (docs/baselines.md; decisions D-118..D-129) keeps MAVEN's three
ingredients and puts them on the project's MA-SAC:

* a categorical latent ``z in {0..K-1}`` drawn ONCE PER EPISODE, shared by
  every agent and fed as ``onehot_K(z)`` to every network (D-118); its
  distribution is uniform or a learned policy ``p_omega(z | x_0)`` on the
  episode's first centralized input, trained by REINFORCE on the episode
  return (D-119);
* per agent i a tanh-Gaussian policy ``pi^i(a | o^i, z)`` and MA-SAC's soft
  centralized critics conditioned on z: twin ``Q^{i,k}(x, a, z)``,
  ``V^i(x, z)``, target ``V_bar^i(x, z)`` (D-120);
* a variational discriminator ``q_upsilon(z | x, a^1..a^N)`` trained by
  cross-entropy on the current policies' actions; its log-likelihood enters
  the actor objective with weight ``lambda_MI`` (D-121, D-122).

How it differs from VM3-AC: VM3-AC draws a fresh Gaussian z at EVERY step and
regularises the mutual information between the agents' ACTIONS (through q_xi
predicting a^j from a^i); MAVEN holds one categorical z for a whole episode
and maximises the information between z and the agents' behaviour
(a lower bound on I(z; x, a) per transition).  With z constant over an
episode, (x, z) is the critics' Markov state, so the critics take z.

API: the shape of :mod:`vm3ac_ref.update`, plus the per-episode hooks
:func:`episode_latent`, :func:`latent_input` and :func:`on_episode_end`, and
:class:`MAVENBatch` (a Batch with the episode latent of each transition).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from vm3ac_ref._checks import check_float_array, check_shape
from vm3ac_ref._state import (
    TrainState,
    adam_steps,
    check_gradients,
    check_noise_request,
    flatten_grads,
    initial_state,
    polyak_into_target,
    raise_if_nonfinite,
    state_from_layouts,
    state_to_arrays,
)
from vm3ac_ref.batch import Batch, Dims, Noise, check_act_inputs, check_batch
from vm3ac_ref.config import MAVENConfig
from vm3ac_ref.distributions import (
    squashed_gaussian_backward,
    squashed_gaussian_log_prob,
    squashed_gaussian_sample,
)
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.losses import critic_loss, critic_target, value_loss, value_target
from vm3ac_ref.networks import (
    action_columns,
    actor_q_input,
    agent_slice,
    init_buffers,
    policy_backward,
    policy_forward,
    policy_input,
    q_input,
    scalar_forward,
    stack_input,
    stack_layouts,
)
from vm3ac_ref.nn import MLPSpec, mlp_apply, mlp_backward_partial
from vm3ac_ref.records import CriticRecord, DiscRecord, MAVENActorRecord, MAVENRecord

__all__ = [
    "LATENT_PER_EPISODE",
    "MAVENBatch",
    "compute_gradients",
    "episode_latent",
    "init_state",
    "latent_input",
    "on_episode_end",
    "policy_act",
    "polyak_targets",
    "sample_noise",
    "state_from_arrays",
    "state_to_arrays",
    "update_step",
    "update_step_recorded",
    "with_latent",
]

# The training loop draws one latent per episode (episode_latent) and stores it.
LATENT_PER_EPISODE = True
STEP_OPTIMIZERS = ("actor", "critic")  # what update_step moves; "latent" moves per episode


@dataclass(frozen=True)
class MAVENBatch(Batch):
    """A :class:`Batch` plus ``latent (B,)``: the int episode latent z of each transition."""

    latent: np.ndarray


def with_latent(batch: Batch, latent: np.ndarray) -> MAVENBatch:
    """``batch`` with the stored episode latents ``latent (B,)`` (ints in [0, K))."""
    fields = {k: getattr(batch, k) for k in Batch.__dataclass_fields__}
    return MAVENBatch(**fields, latent=np.asarray(latent))


def optimizers(cfg: MAVENConfig) -> tuple[str, ...]:
    """Optimizer buffers: ``actor``, ``critic`` and, for a learned latent policy, ``latent``."""
    return (*STEP_OPTIMIZERS, "latent") if cfg.latent_policy == "learned" else STEP_OPTIMIZERS


# ------------------------------------------------------------------ networks
def network_specs(dims: Dims, cfg: MAVENConfig) -> dict[str, tuple[MLPSpec, int]]:
    """``{kind: (spec, stack size)}`` of every network (D-126); K = ``cfg.n_categories``.

    policy ``[o^i, z] -> [m, l_raw]`` (N); disc ``[x, a^1..a^N] -> K logits`` (1);
    q ``[x, a^1..a^N, z] -> 1`` (2N, ``Q^{i,k}`` at ``(k-1) N + i``); v ``[x, z] -> 1``
    (N); zpol ``x_0 -> K logits`` (1, only for ``latent_policy = "learned"``).
    """
    N, O, A, X, K = dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim, cfg.n_categories
    h = tuple(cfg.hidden)
    specs = {
        "policy": (MLPSpec(O + K, h, 2 * A, "none"), N),
        "disc": (MLPSpec(X + N * A, h, K, "none"), 1),
        "q": (MLPSpec(X + N * A + K, h, 1, "none"), 2 * N),
        "v": (MLPSpec(X + K, h, 1, "none"), N),
    }
    if cfg.latent_policy == "learned":
        specs["zpol"] = (MLPSpec(X, h, K, "none"), 1)
    return specs


# D-126: the tensors of each buffer, by network kind (``latent`` only when learned).
BUFFER_GROUPS = {"actor": ("policy", "disc"), "critic": ("q", "v"), "target": ("v",)}
BUFFER_GROUPS["latent"] = ("zpol",)


def buffer_layouts(dims: Dims, cfg: MAVENConfig) -> dict[str, dict[str, tuple[int, ...]]]:
    """Names and shapes of ``actor``, ``critic``, ``target`` (and ``latent``) buffers (D-126)."""
    return stack_layouts(BUFFER_GROUPS, network_specs(dims, cfg))


def init_state(rng: np.random.Generator, dims: Dims, cfg: MAVENConfig) -> TrainState:
    """Initial networks (D-03; draw order policy, disc, q, v, zpol), ``V_bar = V``, zero moments."""
    bufs = init_buffers(rng, BUFFER_GROUPS, network_specs(dims, cfg), cfg.dtype)
    return initial_state(bufs, optimizers(cfg))


def sample_noise(rng: np.random.Generator, batch_size: int, dims: Dims, cfg: MAVENConfig) -> Noise:
    """One step's noise: ``eps (N, B, A)`` standard normal, ``z (B, 0)``, ``z_extra (0, B, 0)``.

    MAVEN's latent is data (the stored episode z), not per-step noise (D-125).
    """
    B, dt = check_noise_request(rng, batch_size), np.dtype(cfg.dtype)
    eps = rng.standard_normal((dims.n_agents, B, dims.act_dim)).astype(dt)  # (N, B, A)
    return Noise(np.zeros((B, 0), dtype=dt), eps, np.zeros((0, B, 0), dtype=dt))


# ------------------------------------------------------------- latent inputs
def latent_input(latent, cfg: MAVENConfig) -> np.ndarray:
    """``onehot_K(z)`` of int latents ``latent (...)`` -> ``(..., K)`` in ``cfg.dtype`` (D-118)."""
    z = np.asarray(latent)
    K = cfg.n_categories
    if not np.issubdtype(z.dtype, np.integer):
        raise ValueError(f"latent: expected integers in [0, {K}), got dtype {z.dtype}")
    if np.any((z < 0) | (z >= K)):
        raise ValueError(f"latent: expected integers in [0, {K}), got {z}")
    return np.eye(K, dtype=np.dtype(cfg.dtype))[z]  # (..., K)


def log_softmax(logits: np.ndarray) -> np.ndarray:
    """``log softmax`` over the last axis, max-subtracted (exact for any finite logits)."""
    shifted = logits - logits.max(axis=-1, keepdims=True)  # (..., K)
    return shifted - np.log(np.exp(shifted).sum(axis=-1, keepdims=True))


def _check_one_hot(z: np.ndarray, name: str) -> None:
    """``z (..., K)`` must be one-hot rows (MAVEN's latent is categorical, D-118)."""
    if not (np.all((z == 0.0) | (z == 1.0)) and np.all(z.sum(axis=-1) == 1.0)):
        raise ValueError(f"{name}: expected one-hot rows of the categorical latent (D-118)")


# -------------------------------------------------------------- the policies
def sample_actions(policy: Mapping[str, np.ndarray], obs, z_in, eps, cfg: MAVENConfig):
    """Reparameterised ``a~^k = tanh(m_k + exp(l_k) eps^k)`` at ``[o^k, onehot(z)]`` and log pi.

    The policy of D-118 (derivations 1.4 item 2 with the categorical z).  Shapes:
    ``obs (N, B, O)``, ``z_in (B, K)``, ``eps (N, B, A)`` -> ``a (N, B, A)``,
    ``log_pi (N, B)``; returns ``(a, log_pi, cache)``, the cache
    ``(mu, log_std, eps, mlp cache, u)``.
    """
    mu, log_std, p_cache = policy_forward(policy, policy_input(obs, z_in), cfg)  # (N, B, A)
    a, u = squashed_gaussian_sample(mu, log_std, eps)  # (N, B, A)
    log_pi = squashed_gaussian_log_prob(mu, log_std, eps)  # (N, B)
    return a, log_pi, (mu, log_std, eps, p_cache, u)


def sample_actions_backward(d_a, d_logp, cache) -> dict[str, np.ndarray]:
    """Policy gradients of :func:`sample_actions` given ``d_a (N, B, A)``, ``d_logp (N, B)``."""
    mu, log_std, eps, p_cache, _ = cache
    d_mu, d_log_std = squashed_gaussian_backward(d_a, d_logp, mu, log_std, eps)  # (N, B, A)
    return policy_backward(d_mu, d_log_std, p_cache)


# ----------------------------------------------------------------- the losses
def discriminator_loss(
    disc: Mapping[str, np.ndarray], x: np.ndarray, a: np.ndarray, latent: np.ndarray, weight: float
):
    """MAVEN's variational MI loss (Mahajan et al. 2019, Sec. 4), per transition (D-121).

    ``L_MI = (1/B) sum_b -log q_upsilon(z_b | x_b, a~^1_b, ..., a~^N_b)`` with
    ``q_upsilon = softmax(MLP_upsilon([x, a^1..a^N]))``; ``H(z) + E log q`` is a
    lower bound on ``I(z; x, a)`` (Barber-Agakov), so minimising ``L_MI`` over
    the discriminator tightens it and over the actors raises it.  Gradients
    are those of ``weight * L_MI`` w.r.t. the discriminator and the actions.
    Shapes: ``x (B, X)``, ``a (N, B, A)``, ``latent (B,)`` ints ->
    ``(L_MI, grads of disc, d_a (N, B, A), DiscRecord)``.
    """
    n, b, a_dim = a.shape
    inp = q_input(x, None, a, True)[None]  # (1, B, X + N A)
    logits, cache = mlp_apply(disc, inp, "none")  # (1, B, K)
    logp = log_softmax(logits[0])  # (B, K)
    log_q = logp[np.arange(b), latent]  # (B,)
    onehot = np.eye(logp.shape[-1], dtype=logp.dtype)[latent]  # (B, K)
    d_logits = weight * (np.exp(logp) - onehot) / b  # (B, K)
    rows = (x.shape[-1] + np.arange(n * a_dim))[None]  # (1, N A) action columns
    d_in, grads = mlp_backward_partial(d_logits[None], cache, rows, True)  # (1, B, N A)
    d_a = d_in[0].reshape(b, n, a_dim).transpose(1, 0, 2)  # (N, B, A)
    return -float(np.mean(log_q)), grads, d_a, DiscRecord(logp, log_q)


def actor_critic_terms(q_all: Mapping[str, np.ndarray], x, obs, a, z_in, dims: Dims):
    """Both critics at the fresh joint action, with ``d(-Q^{i,1})/da^i`` for the actor loss.

    Critic i's input is ``[x, sg(a~^1), .., a~^i, .., sg(a~^N), onehot(z)]`` (the
    other agents' actions are the fresh same-z samples, stop-gradient, as in
    VM3-AC, D-123).  Shapes: ``a (N, B, A)``, ``z_in (B, K)`` ->
    ``q1, q2 (N, B)`` and ``d_a (N, B, A)`` of ``(1/B) sum_b -Q^{i,1}``.
    """
    n, b, _ = a.shape
    joint = actor_q_input(x, obs, a, a, True)  # (N, B, X + N A)
    inp = np.concatenate([joint, np.broadcast_to(z_in, (n, *z_in.shape))], axis=-1)  # (N, B, I)
    q1, c1 = scalar_forward(agent_slice(q_all, slice(0, n)), inp)  # (N, B)
    q2, _ = scalar_forward(agent_slice(q_all, slice(n, 2 * n)), inp)  # (N, B)
    d_q = np.full((n, b, 1), -1.0 / b, dtype=q1.dtype)  # (N, B, 1)
    d_a, _ = mlp_backward_partial(d_q, c1, action_columns(dims, True), param_grads=False)
    return q1, q2, d_a


def actor_pass(actor: FlatParams, critic: FlatParams, batch: MAVENBatch, eps, cfg, dims: Dims):
    """eq:loss_actor_va (Sec. 4.1) of MA-SAC with z, plus MAVEN's MI term (D-121, D-123).

    ``L^i = (1/B) sum_b [ -Q^{i,1}(x_b, a~_b, z_b) + beta log pi^i(a~^i_b | o^i_b, z_b) ]``
    per agent, and the joint objective ``sum_i L^i + lambda_MI L_MI`` minimised
    over the policies and the discriminator (critics frozen).  Returns
    ``(MAVENActorRecord, grads of policy/* and disc/*)``.
    """
    z_in = latent_input(batch.latent, cfg)  # (B, K)
    n, b = batch.rewards.shape
    a, log_pi, s_cache = sample_actions(actor.group("policy"), batch.obs, z_in, eps, cfg)
    q1, q2, d_a_q = actor_critic_terms(critic.group("q"), batch.x, batch.obs, a, z_in, dims)
    ce, g_disc, d_a_mi, disc = discriminator_loss(
        actor.group("disc"), batch.x, a, batch.latent, cfg.mi_weight
    )
    loss_pi = (-q1 + cfg.beta * log_pi).mean(axis=1)  # (N,)
    d_logp = np.full((n, b), cfg.beta / b, dtype=log_pi.dtype)  # (N, B)
    g_pol = sample_actions_backward(d_a_q + d_a_mi, d_logp, s_cache)
    grads = {f"policy/{k}": v for k, v in g_pol.items()} | {
        f"disc/{k}": v for k, v in g_disc.items()
    }
    mu, log_std, u = s_cache[0], s_cache[1], s_cache[4]
    record = MAVENActorRecord(z_in, mu, log_std, u, a, log_pi, q1, q2, disc, loss_pi, ce)
    return record, grads


def actor_loss(actor: FlatParams, critic: FlatParams, batch: MAVENBatch, eps, cfg, dims: Dims):
    """:func:`actor_pass` as ``(loss_pi (N,), L_MI, grads, aux)``, ``aux`` = ``(a, log_pi, q1,
    q2, log_q)`` reused by the V target."""
    rec, grads = actor_pass(actor, critic, batch, eps, cfg, dims)
    return rec.loss_actor, rec.loss_mi, grads, rec.aux


def critic_pass(critic: FlatParams, target: FlatParams, batch: MAVENBatch, aux, cfg, dims):
    """eq:practical_value and eq:loss_critic1/2 (Sec. 4.1) with z in every input (D-120, D-122).

    ``V_hat^i = min_k Q^{i,k}(x, a~, z) - beta log pi^i(a~^i | o^i, z)`` (fresh
    same-z actions, no MI bonus); ``Q_hat^i = r^i + gamma (1 - d) V_bar^i(x', z)``
    (the target value net only, the episode's z).  ``aux`` is
    :attr:`MAVENActorRecord.aux`.  Returns ``(CriticRecord, grads of q/* and v/*)``.
    """
    _, log_pi, q1, q2, _ = aux
    n = dims.n_agents
    z_in = latent_input(batch.latent, cfg)  # (B, K)
    v_hat = value_target(q1, q2, log_pi, np.zeros_like(log_pi), cfg.beta, 0.0)  # (N, B)
    v_in = np.concatenate([batch.x, z_in], axis=-1)  # (B, X + K)
    loss_v, g_v, v = value_loss(critic.group("v"), v_in, v_hat)
    v_next_in = np.concatenate([batch.x_next, z_in], axis=-1)  # (B, X + K), same z: D-128
    v_next, _ = scalar_forward(target.group("v"), stack_input(v_next_in, n))  # (N, B)
    q_hat = critic_target(batch.rewards, batch.terminated, v_next, cfg.gamma)  # (N, B)
    q_in = np.concatenate([q_input(batch.x, None, batch.actions, True), z_in], axis=-1)
    loss_q, g_q, q = critic_loss(critic.group("q"), q_in, q_hat)
    grads = {f"q/{k}": v for k, v in g_q.items()} | {f"v/{k}": v for k, v in g_v.items()}
    return CriticRecord(v_hat, v, loss_v, v_next, q_hat, q, loss_q), grads


def critic_losses(critic: FlatParams, target: FlatParams, batch: MAVENBatch, aux, cfg, dims):
    """:func:`critic_pass` as ``(loss_v (N,), loss_q (2, N), grads, v_hat, q_hat)``."""
    rec, grads = critic_pass(critic, target, batch, aux, cfg, dims)
    return rec.loss_v, rec.loss_q, grads, rec.v_hat, rec.q_hat


# ----------------------------------------------------------------- gradients
def check_maven_batch(batch: MAVENBatch, dims: Dims, cfg: MAVENConfig) -> int:
    """Validate ``batch`` (shapes, dtypes, actions, the int latents); return B."""
    if not isinstance(batch, MAVENBatch):
        raise ValueError(
            f"batch: expected a MAVENBatch (a Batch with the episode latents), "
            f"got {type(batch).__name__}; build it with maven.with_latent"
        )
    B = check_batch(batch, dims, cfg.dtype)
    check_shape(np.asarray(batch.latent), "batch.latent", (B,), "B")
    latent_input(batch.latent, cfg)  # validates dtype and range
    return B


def compute_gradients(state: TrainState, batch: MAVENBatch, noise: Noise, cfg, dims: Dims):
    """All losses and gradients of one step from one parameter snapshot (derivations 1.4 item 9).

    Returns ``(grads, record)``: ``grads["actor"]`` (policy/*, disc/*) and
    ``grads["critic"]`` (q/*, v/*) flat like ``state.params``; ``record`` the
    :class:`MAVENRecord` of the step (``record["loss_mi"]`` etc. by name).
    """
    actor, critic = state.params["actor"], state.params["critic"]
    with np.errstate(all="ignore"):  # overflow is reported below, by name
        act, g_actor = actor_pass(actor, critic, batch, noise.eps, cfg, dims)
        crit, g_critic = critic_pass(critic, state.target, batch, act.aux, cfg, dims)
    loss_mi = np.array(act.loss_mi)
    losses = {"loss_actor": act.loss_actor, "loss_mi": loss_mi, "loss_v": crit.loss_v}
    for name, value in (losses | {"loss_q": crit.loss_q}).items():
        raise_if_nonfinite(name, value)  # agent last (loss_q is (2, N))
    grads = {"actor": flatten_grads(actor, g_actor), "critic": flatten_grads(critic, g_critic)}
    for buf, g in grads.items():
        check_gradients(buf, g, dims.n_agents)
    record = MAVENRecord(
        act, act.loss_actor, loss_mi, crit.v_hat, crit.v, crit.loss_v, crit.v_bar_next,
        crit.q_hat, crit.q, crit.loss_q,
    )  # fmt: skip
    return grads, record


def polyak_targets(state: TrainState, cfg: MAVENConfig) -> TrainState:
    """``V_bar <- tau V + (1 - tau) V_bar`` for every agent (derivations 1.4 item 8);
    a new state."""
    critic = state.params["critic"]
    v_now = critic.flat[critic.slice_of("v")]  # (P_v,) view, the target's layout
    return polyak_into_target(state, v_now, cfg.tau)


def update_step(state: TrainState, batch: MAVENBatch, noise: Noise, cfg: MAVENConfig, dims: Dims):
    """One gradient step for every agent: Adam on ``actor`` and ``critic``, then Polyak (D-63).

    ``info`` (means over agents): ``loss_v``, ``loss_q``, ``loss_actor``,
    ``entropy`` (``-mean log pi``), ``log_q`` (``mean log q(z | x, a~)``),
    ``loss_mi``, ``v_hat``, ``q_hat``.  The ``latent`` buffer is not moved
    here (see :func:`on_episode_end`).
    """
    new, info, _, _ = update_step_recorded(state, batch, noise, cfg, dims)
    return new, info


def update_step_recorded(state: TrainState, batch: MAVENBatch, noise: Noise, cfg, dims: Dims):
    """:func:`update_step`, its :class:`MAVENRecord` and gradients: ``(new, info, rec, grads)``."""
    B = check_maven_batch(batch, dims, cfg)
    check_float_array(noise.eps, "noise.eps", dtype=cfg.dtype)
    check_shape(noise.eps, "noise.eps", (dims.n_agents, B, dims.act_dim), "NBA")
    grads, rec = compute_gradients(state, batch, noise, cfg, dims)
    info = {k: float(np.mean(rec[k])) for k in ("loss_v", "loss_q", "loss_actor", "loss_mi")}
    info.update(entropy=-float(np.mean(rec.log_pi)), log_q=float(np.mean(rec.log_q)))
    info.update(v_hat=float(np.mean(rec.v_hat)), q_hat=float(np.mean(rec.q_hat)))
    return apply_gradients(state, grads, cfg), info, rec, grads


def apply_gradients(state: TrainState, grads, cfg: MAVENConfig) -> TrainState:
    """Adam on ``actor`` and ``critic`` (D-04), then Polyak of ``V_bar`` iff ``per_step`` (D-63)."""
    new = adam_steps(state, grads, STEP_OPTIMIZERS, cfg.lr)
    if cfg.target_update == "per_step":
        new = polyak_targets(new, cfg)
    return new


# ------------------------------------------------------ the episode latent
def latent_probs(params: Mapping[str, FlatParams], x0: np.ndarray, cfg: MAVENConfig):
    """``p(z | x_0)``: uniform, or ``softmax(MLP_omega(x_0))`` (D-119).

    Shapes: ``x0 (E, X)`` -> ``(probs (E, K), cache)``; ``cache`` is None for
    the uniform distribution.
    """
    E, K = x0.shape[0], cfg.n_categories
    if cfg.latent_policy == "uniform":
        return np.full((E, K), 1.0 / K, dtype=np.dtype(cfg.dtype)), None
    logits, cache = mlp_apply(params["latent"].group("zpol"), x0[None], "none")  # (1, E, K)
    logp = log_softmax(logits[0])  # (E, K)
    return np.exp(logp), (logp, cache)


def episode_latent(rng: np.random.Generator, params, x0: np.ndarray, cfg: MAVENConfig, dims):
    """The episode's latent ``z ~ p(z | x_0)`` as an int in [0, K) (D-119, D-125).

    One uniform ``u = rng.random()`` per episode, inverted through the CDF, so
    the uniform and the learned distribution consume the same numbers.
    ``params`` is ``state.params``; ``x0 (X,)`` the first centralized input.
    """
    check_float_array(x0, "x0", ndim=1, dtype=cfg.dtype)
    check_shape(x0, "x0", (dims.x_dim,), "X")
    probs, _ = latent_probs(params, x0[None], cfg)  # (1, K)
    u = rng.random()
    k = int(np.searchsorted(np.cumsum(probs[0]), u, side="right"))
    return min(k, cfg.n_categories - 1)  # a cumulative sum rounded below 1 never yields K


def latent_policy_loss(zpol: Mapping[str, np.ndarray], x0, latent, returns, eta: float):
    """REINFORCE for the latent policy ``p_omega(z | x_0)`` (Mahajan et al. 2019, Sec. 4; D-119).

    ``L(omega) = (1/E) sum_e [ -R_e log p_omega(z_e | x0_e) - eta H(p_omega(. | x0_e)) ]``,
    no baseline; with ``g = softmax``: ``dL/dlogits = (1/E) [ -R (onehot - g)
    + eta g (log g + H) ]``.  Shapes: ``x0 (E, X)``, ``latent, returns (E,)`` ->
    ``(loss, grads of zpol, entropy (E,), probabilities p_omega(. | x0) (E, K))``.
    """
    E = x0.shape[0]
    logits, cache = mlp_apply(zpol, x0[None], "none")  # (1, E, K)
    logp = log_softmax(logits[0])  # (E, K)
    p = np.exp(logp)
    H = -(p * logp).sum(axis=-1)  # (E,)
    onehot = np.eye(p.shape[-1], dtype=p.dtype)[latent]  # (E, K)
    loss = float(np.mean(-returns * logp[np.arange(E), latent] - eta * H))
    d_logits = (-returns[:, None] * (onehot - p) + eta * p * (logp + H[:, None])) / E  # (E, K)
    _, grads = mlp_backward_partial(d_logits[None], cache, None, True)
    return loss, grads, H, p


def on_episode_end(state: TrainState, x0, latent: int, episode_return, cfg: MAVENConfig, dims):
    """After a training episode: one Adam step of REINFORCE on ``p_omega`` (D-119, D-127).

    ``x0 (X,)`` is the episode's first centralized input, ``latent`` its z and
    ``episode_return`` the mean over agents of the undiscounted return (D-92;
    an ``(N,)`` array is averaged).  A uniform latent distribution has nothing
    to learn: the state is returned unchanged with empty info.
    """
    if cfg.latent_policy == "uniform":
        return state, {}
    check_float_array(x0, "x0", ndim=1, dtype=cfg.dtype)
    check_shape(x0, "x0", (dims.x_dim,), "X")
    R = float(np.mean(episode_return))
    if not np.isfinite(R):
        raise FloatingPointError(f"episode return is not finite: {episode_return}")
    z = np.array([latent])
    latent_input(z, cfg)  # validates the latent
    buf = state.params["latent"]
    R_arr = np.array([R], dtype=x0.dtype)  # (1,)
    loss, g, H, p = latent_policy_loss(buf.group("zpol"), x0[None], z, R_arr, cfg.latent_entropy)
    grads = {"latent": flatten_grads(buf, {f"zpol/{k}": v for k, v in g.items()})}
    new = adam_steps(state, grads, ("latent",), cfg.lr, count=False)  # not a gradient step
    # What the step used, for an observer (golden traces record it, D-188).
    used = {"probs": p[0], "grads": grads["latent"], "return": R_arr[0]}
    return new, {"loss_latent": loss, "latent_entropy": float(H[0]), **used}


# ----------------------------------------------------------------- execution
def policy_act(actor: FlatParams, obs, z, eps, cfg: MAVENConfig, dims: Dims, mean: bool = False):
    """Decentralised actions ``a^k = tanh(m_k + exp(l_k) eps^k)`` at ``[o^k, onehot(z)]`` (D-124).

    ``z (B, K)`` one-hot shared by all agents (from :func:`latent_input`) or
    ``(N, B, K)`` per agent (independent latents, a negative control);
    ``mean=True`` returns ``tanh(m_k)``.  Shapes: ``obs (N, B, O)``,
    ``eps (N, B, A)`` -> ``(N, B, A)`` in (-1, 1).
    """
    check_act_inputs(obs, z, eps, dims, cfg.n_categories, cfg.dtype)
    _check_one_hot(z, "z")
    mu, log_std, _ = policy_forward(actor.group("policy"), policy_input(obs, z), cfg)
    return np.tanh(mu if mean else mu + np.exp(log_std) * eps)  # (N, B, A)


# --------------------------------------------------------------- checkpoints
def state_from_arrays(arrays: Mapping[str, np.ndarray], dims: Dims, cfg: MAVENConfig) -> TrainState:
    """Inverse of :func:`state_to_arrays`, validated against the layout of ``(dims, cfg)``."""
    return state_from_layouts(arrays, buffer_layouts(dims, cfg), optimizers(cfg), cfg.dtype)
