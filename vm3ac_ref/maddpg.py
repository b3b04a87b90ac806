"""MADDPG (Lowe et al. 2017), the deterministic-policy baseline of Sec. 5 (table:app1).

Per agent i: a deterministic policy ``mu^i(o^i) = tanh(MLP_phi^i(o^i))``, one
centralized critic ``Q^i(x, a^1, ..., a^N)`` with a linear head, and target
copies ``mu'^i``, ``Q'^i`` that follow by Polyak averaging.  One gradient step
(Lowe et al. 2017, Sec. 4.1; docs/baselines.md):

1. critic target ``y^i = r^i + gamma (1 - d) Q'^i(x', mu'^1(o'^1), ..., mu'^N(o'^N))``,
   computed from the target networks only;
2. critic loss ``L(theta^i) = (1/B) sum_b (Q^i(x_b, a_b) - y^i_b)^2 / 2`` on
   buffer actions;
3. actor loss ``L(phi^i) = -(1/B) sum_b Q^i(x_b, a^1_b, .., mu^i(o^i_b), .., a^N_b)``
   with the other agents' actions from the buffer and the critic frozen;
4. Adam on both buffers from one parameter snapshot, then the Polyak update
   of both targets (per step, or per episode through :func:`polyak_targets`).

The API has the shape of :mod:`vm3ac_ref.update` (``init_state``,
``sample_noise``, ``compute_gradients``, ``update_step``, ``polyak_targets``,
``policy_act``, ``state_to_arrays``, ``state_from_arrays``) and uses its
``TrainState`` and the ``Batch``/``Dims``/``Noise`` of :mod:`vm3ac_ref.networks`.
Buffers (D-110): ``actor`` = ``policy/*``, ``critic`` = ``q/*``, ``target`` =
``policy/*`` then ``q/*``.  Every choice the paper leaves open is a decision
D-110..D-116 of docs/decisions.md (D-117: docs/engineering.md).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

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
from vm3ac_ref.batch import Batch, Dims, Noise, check_act_inputs, check_batch, check_fields
from vm3ac_ref.config import MADDPGConfig
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.losses import critic_target as sac_critic_target
from vm3ac_ref.losses import value_loss
from vm3ac_ref.networks import (
    action_columns,
    actor_q_input,
    init_buffers,
    q_input,
    scalar_forward,
    stack_input,
    stack_layouts,
)
from vm3ac_ref.nn import MLPSpec, mlp_apply, mlp_backward_partial
from vm3ac_ref.records import MADDPGActorRecord, MADDPGRecord

__all__ = [
    "LATENT_PER_EPISODE",
    "MADDPGRecord",
    "apply_gradients",
    "compute_gradients",
    "init_state",
    "policy_act",
    "polyak_targets",
    "sample_noise",
    "state_from_arrays",
    "state_to_arrays",
    "update_step",
    "update_step_recorded",
]

# The latent of MADDPG: none, so the training loop draws no per-episode latent.
LATENT_PER_EPISODE = False
OPTIMIZERS = ("actor", "critic")


# ------------------------------------------------------------------ networks
def network_specs(dims: Dims, cfg: MADDPGConfig) -> dict[str, MLPSpec]:
    """``policy`` on ``o^i`` (``O -> A``, tanh after) and ``q`` on ``[x, a^1..a^N]`` (D-110)."""
    N, O, A, X = dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim
    h = tuple(cfg.hidden)
    return {"policy": MLPSpec(O, h, A, "none"), "q": MLPSpec(X + N * A, h, 1, "none")}


# D-110: the tensors of each buffer, by network kind.
BUFFER_GROUPS = {"actor": ("policy",), "critic": ("q",), "target": ("policy", "q")}


def network_stacks(dims: Dims, cfg: MADDPGConfig) -> dict[str, tuple[MLPSpec, int]]:
    """``{kind: (spec, N)}``: one network per agent of each kind."""
    return {k: (spec, dims.n_agents) for k, spec in network_specs(dims, cfg).items()}


def buffer_layouts(dims: Dims, cfg: MADDPGConfig) -> dict[str, dict[str, tuple[int, ...]]]:
    """Names and shapes of the ``actor``, ``critic`` and ``target`` buffers (D-110)."""
    return stack_layouts(BUFFER_GROUPS, network_stacks(dims, cfg))


def init_state(rng: np.random.Generator, dims: Dims, cfg: MADDPGConfig) -> TrainState:
    """Initial networks (D-03; draw order policy, q), targets equal to them, zero Adam moments."""
    bufs = init_buffers(rng, BUFFER_GROUPS, network_stacks(dims, cfg), cfg.dtype)
    return initial_state(bufs, OPTIMIZERS)


def sample_noise(rng: np.random.Generator, batch_size: int, dims: Dims, cfg: MADDPGConfig) -> Noise:
    """The MADDPG update uses no random numbers: empty arrays, nothing drawn (D-117).

    Returns ``z (B, 0)``, ``eps (N, B, 0)``, ``z_extra (0, B, 0)``; ``rng`` is
    validated but its state is left unchanged.
    """
    B, dt = check_noise_request(rng, batch_size), np.dtype(cfg.dtype)
    empty = np.zeros((dims.n_agents, B, 0), dtype=dt)  # (N, B, 0)
    return Noise(np.zeros((B, 0), dtype=dt), empty, np.zeros((0, B, 0), dtype=dt))


def policy_forward(policy: Mapping[str, np.ndarray], obs: np.ndarray):
    """Deterministic policy ``mu^i(o^i) = tanh(MLP_phi^i(o^i))`` (Lowe et al. 2017, Sec. 4.1).

    Shapes: ``obs (N, B, O)`` -> ``mu (N, B, A)``; returns ``(mu, pre, cache)``
    with ``pre`` the pre-tanh output (the penalty of D-114 acts on it).
    """
    pre, cache = mlp_apply(policy, obs, "none")  # (N, B, A)
    return np.tanh(pre), pre, cache


# --------------------------------------------------------------------- losses
def target_action_values(target: FlatParams, batch: Batch, dims: Dims):
    """``a' = mu'(o')`` and ``Q'^i(x', a')`` from the target networks only (D-112).

    Shapes: ``batch`` as in :class:`Batch` -> ``(a_next (N, B, A), q_next (N, B))``.
    """
    a_next, _, _ = policy_forward(target.group("policy"), batch.obs_next)  # (N, B, A)
    q_in = q_input(batch.x_next, batch.obs_next, a_next, True)  # (B, X + N A)
    q_next, _ = scalar_forward(target.group("q"), stack_input(q_in, dims.n_agents))  # (N, B)
    return a_next, q_next


def critic_target(target: FlatParams, batch: Batch, cfg: MADDPGConfig, dims: Dims) -> np.ndarray:
    """Critic target of MADDPG (Lowe et al. 2017, Sec. 4.1), target networks only (D-112).

    ``y^i_b = r^i_b + gamma (1 - d_b) Q'^i(x'_b, mu'^1(o'^1_b), ..., mu'^N(o'^N_b))``;
    a truncation has ``d = 0`` and bootstraps.  ``target`` holds ``policy/*``
    (mu') and ``q/*`` (Q').  Shapes: ``batch`` as in :class:`Batch` -> ``(N, B)``.
    """
    _, q_next = target_action_values(target, batch, dims)  # (N, B)
    return sac_critic_target(batch.rewards, batch.terminated, q_next, cfg.gamma)  # (N, B)


def critic_regression(q: Mapping[str, np.ndarray], batch: Batch, y: np.ndarray):
    """Critic loss of MADDPG (Lowe et al. 2017, Sec. 4.1) with the factor 1/2 (D-114).

    ``L(theta^i) = (1/B) sum_b (Q^i(x_b, a^1_b, ..., a^N_b) - y^i_b)^2 / 2``,
    buffer actions, ``y (N, B)`` a constant.  This is the regression of
    :func:`vm3ac_ref.losses.value_loss` on a stack of N scalar heads, so that
    function computes it.  Returns ``(loss (N,), grads of q, Q^i(x_b, a_b) (N, B))``.
    """
    q_in = q_input(batch.x, batch.obs, batch.actions, True)  # (B, X + N A)
    return value_loss(q, q_in, y)


def critic_loss(
    q: Mapping[str, np.ndarray], batch: Batch, y: np.ndarray
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """:func:`critic_regression` without the values: ``(loss (N,), grads of q)``."""
    loss, grads, _ = critic_regression(q, batch, y)
    return loss, grads


def actor_loss(
    policy: Mapping[str, np.ndarray],
    q: Mapping[str, np.ndarray],
    batch: Batch,
    cfg: MADDPGConfig,
    dims: Dims,
) -> tuple[np.ndarray, dict[str, np.ndarray], MADDPGActorRecord]:
    """Actor loss of MADDPG (Lowe et al. 2017, Sec. 4.1), the deterministic policy gradient.

    ``L(phi^i) = (1/B) sum_b [ -Q^i(x_b, a^1_b, .., mu^i(o^i_b), .., a^N_b)
    + policy_reg * mean_A(pre^i_b ^ 2) ]`` with the other agents' actions
    ``a^j_b`` from the buffer (D-113) and the critics frozen: their gradient
    is never formed.  ``grad phi^i = -(1/B) sum_b dmu/dphi^T dQ^i/da^i + ...``.
    Returns ``(loss (N,), grads of policy, MADDPGActorRecord(pre, mu, q))``.
    """
    n, b, a_dim = batch.actions.shape
    mu, pre, p_cache = policy_forward(policy, batch.obs)  # (N, B, A)
    inp = actor_q_input(batch.x, batch.obs, mu, batch.actions, True)  # (N, B, X + N A)
    q_val, q_cache = scalar_forward(q, inp)  # (N, B)
    reg = cfg.policy_reg * np.mean(pre * pre, axis=(1, 2))  # (N,)
    loss = -q_val.mean(axis=1) + reg  # (N,)
    d_q = np.full((n, b, 1), -1.0 / b, dtype=q_val.dtype)  # (N, B, 1)
    cols = action_columns(dims, True)  # (N, A)
    d_mu, _ = mlp_backward_partial(d_q, q_cache, cols, param_grads=False)  # (N, B, A)
    d_pre = d_mu * (1.0 - mu * mu) + cfg.policy_reg * 2.0 * pre / (b * a_dim)  # (N, B, A)
    _, grads = mlp_backward_partial(d_pre, p_cache, None, True)
    return loss, grads, MADDPGActorRecord(pre, mu, q_val)


# ----------------------------------------------------------------- gradients
def compute_gradients(
    state: TrainState, batch: Batch, noise: Noise, cfg: MADDPGConfig, dims: Dims
) -> tuple[dict[str, FlatParams], MADDPGRecord]:
    """Both losses and their gradients from one parameter snapshot (D-115).

    ``noise`` is the empty value of :func:`sample_noise` (unused, D-117; the
    argument keeps the signature of :func:`vm3ac_ref.update.compute_gradients`).

    Returns ``(grads, losses)``: ``grads["actor"]`` is the gradient of the
    actor loss w.r.t. ``policy/*`` only, ``grads["critic"]`` that of the
    critic loss w.r.t. ``q/*`` only; ``record`` is the :class:`MADDPGRecord`
    of the step (``record["y"]`` etc. read its fields by name).
    """
    actor, critic = state.params["actor"], state.params["critic"]
    with np.errstate(all="ignore"):  # overflow is reported below, by name
        a_next, q_next = target_action_values(state.target, batch, dims)  # (N, B, A), (N, B)
        y = sac_critic_target(batch.rewards, batch.terminated, q_next, cfg.gamma)  # (N, B)
        loss_q, g_q, q_buf = critic_regression(critic.group("q"), batch, y)
        loss_pi, g_pi, act = actor_loss(actor.group("policy"), critic.group("q"), batch, cfg, dims)
    for name, value in (("loss_q", loss_q), ("loss_actor", loss_pi)):
        raise_if_nonfinite(name, value)
    grads = {
        "actor": flatten_grads(actor, {f"policy/{k}": v for k, v in g_pi.items()}),
        "critic": flatten_grads(critic, {f"q/{k}": v for k, v in g_q.items()}),
    }
    for buf, g in grads.items():
        check_gradients(buf, g, dims.n_agents)
    record = MADDPGRecord(a_next, q_next, y, q_buf, loss_q, act.pre, act.mu, act.q, loss_pi)
    return grads, record


# ---------------------------------------------------------------------- step
def polyak_targets(state: TrainState, cfg: MADDPGConfig) -> TrainState:
    """``mu' <- tau mu + (1 - tau) mu'``, ``Q' <- tau Q + (1 - tau) Q'`` in one op; a new state."""
    source = np.concatenate([state.params["actor"].flat, state.params["critic"].flat])  # (P,)
    return polyak_into_target(state, source, cfg.tau)


def apply_gradients(
    state: TrainState, grads: Mapping[str, FlatParams], cfg: MADDPGConfig
) -> TrainState:
    """Adam on each buffer (D-04), then Polyak of both targets iff ``per_step``."""
    new = adam_steps(state, grads, OPTIMIZERS, cfg.lr)
    if cfg.target_update == "per_step":
        new = polyak_targets(new, cfg)
    return new


def update_step(
    state: TrainState, batch: Batch, noise: Noise, cfg: MADDPGConfig, dims: Dims
) -> tuple[TrainState, dict[str, float]]:
    """One MADDPG gradient step for every agent (Lowe et al. 2017, Algorithm 1 of its appendix).

    Gradients from one snapshot (:func:`compute_gradients`), Adam on each
    buffer (D-04), then Polyak of both targets iff ``target_update ==
    "per_step"``.  ``noise`` is the empty value of :func:`sample_noise` (the
    step is deterministic).  ``info``: means over agents of ``loss_q``,
    ``loss_actor``, ``q_mean`` (the actor's Q) and ``y_mean``; ``entropy`` and
    ``log_q`` are 0.0 (MADDPG has neither; keys kept for the loop's log).
    """
    new, info, _, _ = update_step_recorded(state, batch, noise, cfg, dims)
    return new, info


def update_step_recorded(state: TrainState, batch: Batch, noise: Noise, cfg, dims: Dims):
    """:func:`update_step`, its :class:`MADDPGRecord` and gradients: ``(new, info, rec, grads)``."""
    B = check_batch(batch, dims, cfg.dtype)
    _check_empty_noise(noise, B, dims, cfg)
    grads, record = compute_gradients(state, batch, noise, cfg, dims)
    new = apply_gradients(state, grads, cfg)
    info = {k: float(np.mean(record[k])) for k in ("loss_q", "loss_actor")}
    info.update(q_mean=float(np.mean(record.q_actor)), y_mean=float(np.mean(record.y)))
    info.update(loss_v=0.0, entropy=0.0, log_q=0.0)
    return new, info, record, grads


def _check_empty_noise(noise: Noise, batch_size: int, dims: Dims, cfg: MADDPGConfig) -> None:
    """The noise of an update step must be the empty value of :func:`sample_noise`."""
    B, N = batch_size, dims.n_agents
    expected = {"z": ((B, 0), "BZ"), "eps": ((N, B, 0), "NBA"), "z_extra": ((0, B, 0), "LBZ")}
    check_fields(noise, "noise", expected, cfg.dtype)


# ----------------------------------------------------------------- execution
def policy_act(
    actor: FlatParams,
    obs: np.ndarray,
    z: np.ndarray,
    eps: np.ndarray,
    cfg: MADDPGConfig,
    dims: Dims,
    mean: bool = False,
) -> np.ndarray:
    """Collection actions ``clip(mu^i(o^i) + explore_sigma * eps^i, -1, 1)`` (D-111).

    ``mean=True`` returns the deterministic policy ``mu^i(o^i)`` itself (the
    MADDPG policy; evaluation should use it, D-116).  ``z`` must have a last
    axis of size 0 (``(B, 0)`` or ``(N, B, 0)``; MADDPG has no latent).
    Shapes: ``obs (N, B, O)``, ``eps (N, B, A)`` standard normal ->
    ``(N, B, A)`` in [-1, 1].
    """
    check_act_inputs(obs, z, eps, dims, 0, cfg.dtype)
    mu, _, _ = policy_forward(actor.group("policy"), obs)  # (N, B, A)
    if mean:
        return mu
    return np.clip(mu + cfg.explore_sigma * eps, -1.0, 1.0)  # (N, B, A), D-111


# --------------------------------------------------------------- checkpoints
def state_from_arrays(
    arrays: Mapping[str, np.ndarray], dims: Dims, cfg: MADDPGConfig
) -> TrainState:
    """Inverse of :func:`state_to_arrays`, validated against the layout of ``(dims, cfg)``."""
    return state_from_layouts(arrays, buffer_layouts(dims, cfg), OPTIMIZERS, cfg.dtype)
