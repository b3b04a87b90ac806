"""The VM3-AC family's update: one gradient step for all agents at once (Sec. 4.1,
Algorithm 1, derivations 1.4 items 8-9), for VM3-AC and its reductions MA-SAC,
MA-AC, I-SAC and dim(z) = 0 (MADDPG and MAVEN have their own modules).

Order (derivations 1.4 item 9): from ONE parameter snapshot compute the actor loss
(eq:loss_actor_va with eq:qxiiij), the V target and loss (eq:practical_value)
and the critic targets and losses (eq:loss_critic1/2); then one Adam step on
each optimizer's flat buffer (``actor`` = policies and q_xi, ``critic`` =
twin Q and V, D-66); then the Polyak update of ``V_bar`` if
``cfg.target_update == "per_step"`` (D-63).  The algorithms of the paper's
comparison are switches of this one path (``cfg.algo``, design.md).

States are immutable values: every function returns new arrays and never
modifies its inputs.  Randomness enters only through :class:`Noise`, drawn by
:func:`sample_noise` from an explicit Generator, so a step is a deterministic
function of ``(state, batch, noise)``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from vm3ac_ref._state import (
    TrainState,
    adam_steps,
    check_gradients,
    check_noise_request,
    initial_state,
    polyak_into_target,
    raise_if_nonfinite,
    state_from_layouts,
    state_to_arrays,
)
from vm3ac_ref.batch import (
    Batch,
    Dims,
    Noise,
    check_act_inputs,
    check_batch,
    check_noise,
    n_latents,
)
from vm3ac_ref.config import VM3ACConfig
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.losses import actor_loss, critic_loss, critic_target, value_loss, value_target
from vm3ac_ref.networks import (
    buffer_layouts,
    init_networks,
    policy_forward,
    policy_input,
    q_input,
    scalar_forward,
    stack_input,
    v_input,
)
from vm3ac_ref.records import StepRecord

__all__ = [
    "Batch",
    "Dims",
    "Noise",
    "StepRecord",
    "TrainState",
    "apply_gradients",
    "check_state",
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

OPTIMIZERS = ("actor", "critic")


def init_state(rng: np.random.Generator, dims: Dims, cfg: VM3ACConfig) -> TrainState:
    """Initial networks (D-03, D-66), ``V_bar = V``, zero Adam moments."""
    return initial_state(init_networks(rng, dims, cfg), OPTIMIZERS)


def sample_noise(rng: np.random.Generator, batch_size: int, dims: Dims, cfg: VM3ACConfig) -> Noise:
    """The noise of one step (derivations 1.4 item 1, D-73): ``z (B, Z)``,
    ``eps (N, B, A)``, ``z_extra``.

    Drawn in this order as float64 standard normals and stored in
    ``cfg.dtype``; ``z_extra (L-1, B, Z)`` is empty unless ``nce`` (D-62).
    """
    B, Z, dt = check_noise_request(rng, batch_size), cfg.latent_dim, np.dtype(cfg.dtype)
    z = rng.standard_normal((B, Z)).astype(dt)  # (B, Z)
    eps = rng.standard_normal((dims.n_agents, B, dims.act_dim)).astype(dt)  # (N, B, A)
    z_extra = rng.standard_normal((n_latents(cfg) - 1, B, Z)).astype(dt)  # (L-1, B, Z)
    return Noise(z, eps, z_extra)


# --------------------------------------------------------------- gradients
def check_state(state: TrainState, dims: Dims, cfg: VM3ACConfig) -> None:
    """ValueError unless every buffer has the layout of ``(dims, cfg)`` and dtype ``cfg.dtype``."""
    layouts = buffer_layouts(dims, cfg)
    buffers = {**state.params, "target": state.target}
    if set(buffers) != set(layouts):
        raise ValueError(f"state: expected buffers {sorted(layouts)}, got {sorted(buffers)}")
    for k, lay in layouts.items():
        if buffers[k].shapes != lay or buffers[k].flat.dtype != np.dtype(cfg.dtype):
            raise ValueError(
                f"state.{k}: expected the {cfg.algo} layout for {dims} in {cfg.dtype}, "
                f"got {buffers[k].flat.dtype} {buffers[k].shapes}"
            )


def compute_gradients(
    state: TrainState, batch: Batch, noise: Noise, cfg: VM3ACConfig, dims: Dims
) -> tuple[dict[str, FlatParams], StepRecord]:
    """All losses and gradients of one step from one parameter snapshot (derivations 1.4 item 9).

    Returns ``(grads, record)``: ``grads["actor"], grads["critic"]`` flat like
    ``state.params``; ``record`` is the :class:`StepRecord` of the step
    (``record["loss_actor"]`` etc. read its fields by name).
    Raises ValueError on a malformed state, batch or noise (D-76) and
    FloatingPointError naming the quantity and agent of a non-finite loss (D-74).
    """
    check_state(state, dims, cfg)
    check_noise(noise, dims, cfg, check_batch(batch, dims, cfg.dtype))
    actor, critic = state.params["actor"], state.params["critic"]
    N, cen = dims.n_agents, cfg.centralized
    c = cfg.mi_coefficient(N)
    with np.errstate(all="ignore"):  # overflow is reported below, by name (D-74)
        # one gradient buffer per optimizer; every loss writes its tensors into it
        g_actor, g_critic = (p.with_flat(np.empty_like(p.flat)) for p in (actor, critic))
        loss_pi, _, aux = actor_loss(
            actor, critic, batch.obs, batch.x, noise, cfg, dims, out=g_actor
        )
        v_hat = value_target(aux.q1, aux.q2, aux.log_pi, aux.mi, cfg.temperature, c)  # (N, B)
        v_in = v_input(batch.x, batch.obs, cen)
        loss_v, _, v = value_loss(critic.group("v"), v_in, v_hat, g_critic.group("v"))
        v_next_in = stack_input(v_input(batch.x_next, batch.obs_next, cen), N)  # (N, B, .)
        v_next, _ = scalar_forward(state.target.group("v"), v_next_in)  # (N, B)
        q_hat = critic_target(batch.rewards, batch.terminated, v_next, cfg.gamma)  # (N, B)
        q_in = q_input(batch.x, batch.obs, batch.actions, cen)
        loss_q, _, q = critic_loss(critic.group("q"), q_in, q_hat, g_critic.group("q"))
    losses = {"loss_actor": loss_pi, "loss_v": loss_v, "loss_q": loss_q}
    for name, value in losses.items():
        raise_if_nonfinite(name, value)
    grads = {"actor": g_actor, "critic": g_critic}
    for buf, g in grads.items():
        check_gradients(buf, g, N)
    return grads, StepRecord(aux, loss_pi, v_hat, v, loss_v, v_next, q_hat, q, loss_q)


# -------------------------------------------------------------------- step
def polyak_targets(state: TrainState, cfg: VM3ACConfig) -> TrainState:
    """``psi_bar <- tau psi + (1 - tau) psi_bar``, every agent (derivations 1.4 item 8);
    a new state."""
    critic = state.params["critic"]
    v_now = critic.flat[critic.slice_of("v")]  # (P_v,) view, same layout as the target
    return polyak_into_target(state, v_now, cfg.tau)


def apply_gradients(
    state: TrainState, grads: Mapping[str, FlatParams], cfg: VM3ACConfig
) -> TrainState:
    """Adam on each flat buffer (D-04), then Polyak of ``V_bar`` iff ``per_step`` (D-63)."""
    new = adam_steps(state, grads, OPTIMIZERS, cfg.lr)
    if cfg.target_update == "per_step":
        new = polyak_targets(new, cfg)
    return new


def step_info(record: StepRecord) -> dict[str, float]:
    """``update_step``'s info: means over agents (and critics) of the step's quantities."""
    info = {k: float(np.mean(record[k])) for k in ("loss_v", "loss_q", "loss_actor")}
    info.update(entropy=-float(np.mean(record.log_pi)), log_q=float(np.mean(record.mi)))
    info.update(v_hat=float(np.mean(record.v_hat)), q_hat=float(np.mean(record.q_hat)))
    return info


def update_step(
    state: TrainState, batch: Batch, noise: Noise, cfg: VM3ACConfig, dims: Dims
) -> tuple[TrainState, dict[str, float]]:
    """One gradient step for every agent (Algorithm 1's inner loop, derivations 1.4 items 8-9).

    Gradients from one snapshot (:func:`compute_gradients`), Adam on each
    flat buffer (D-04), then Polyak of ``V_bar`` iff ``target_update ==
    "per_step"`` (D-63).  ``info`` holds means over agents (and critics):
    ``loss_v``, ``loss_q``, ``loss_actor``, ``entropy`` (``-mean log pi``),
    ``log_q`` (``mean M^i``), ``v_hat``, ``q_hat``.
    """
    new, info, _, _ = update_step_recorded(state, batch, noise, cfg, dims)
    return new, info


def update_step_recorded(
    state: TrainState, batch: Batch, noise: Noise, cfg: VM3ACConfig, dims: Dims
) -> tuple[TrainState, dict[str, float], StepRecord, dict]:
    """:func:`update_step` that also returns the step's :class:`StepRecord` and gradients.

    ``(new_state, info, record, grads)``, ``grads`` as :func:`compute_gradients`
    returns them (what Adam applied), for observers of the loop (D-194).
    """
    grads, record = compute_gradients(state, batch, noise, cfg, dims)  # validates the inputs
    return apply_gradients(state, grads, cfg), step_info(record), record, grads


# --------------------------------------------------------------- execution
def policy_act(
    actor: FlatParams,
    obs: np.ndarray,
    z: np.ndarray,
    eps: np.ndarray,
    cfg: VM3ACConfig,
    dims: Dims,
    mean: bool = False,
) -> np.ndarray:
    """Decentralised actions ``a^k = tanh(m_k + exp(l_k) eps^k)`` at ``[o^k, z]`` (Sec. 4.2).

    ``z (B, Z)`` is one latent shared by all agents; ``z (N, B, Z)`` gives each
    agent its own (execution with independent seeds, D-77).  ``mean=True``
    returns ``tanh(m_k)``.  Shapes: ``obs (N, B, O)``, ``eps (N, B, A)`` ->
    ``(N, B, A)`` in (-1, 1).
    """
    check_act_inputs(obs, z, eps, dims, cfg.latent_dim, cfg.dtype)
    mu, log_std, _ = policy_forward(actor.group("policy"), policy_input(obs, z), cfg)
    return np.tanh(mu if mean else mu + np.exp(log_std) * eps)  # (N, B, A)


# ------------------------------------------------------------- checkpoints
def state_from_arrays(arrays: Mapping[str, np.ndarray], dims: Dims, cfg: VM3ACConfig) -> TrainState:
    """Inverse of :func:`state_to_arrays`, validated against the layout of ``(dims, cfg)``."""
    return state_from_layouts(arrays, buffer_layouts(dims, cfg), OPTIMIZERS, cfg.dtype)
