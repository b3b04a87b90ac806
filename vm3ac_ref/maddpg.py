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
D-110..D-117 of docs/decisions.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from vm3ac_ref._checks import check_float_array, check_shape
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.networks import (
    Batch,
    Dims,
    Noise,
    action_columns,
    actor_q_input,
    check_batch,
    mlp_apply,
    mlp_backward_partial,
    q_input,
    scalar_forward,
    stack_input,
)
from vm3ac_ref.nn import MLPSpec, mlp_init
from vm3ac_ref.optim import AdamConfig, AdamState, adam_init, adam_step, polyak_update
from vm3ac_ref.update import TrainState, state_to_arrays

__all__ = [
    "ALGO",
    "LATENT_PER_EPISODE",
    "MADDPGConfig",
    "compute_gradients",
    "init_state",
    "policy_act",
    "polyak_targets",
    "sample_noise",
    "state_from_arrays",
    "state_to_arrays",
    "update_step",
]

ALGO = "maddpg"
# The latent of MADDPG: none, so the training loop draws no per-episode latent.
LATENT_PER_EPISODE = False
OPTIMIZERS = ("actor", "critic")
# Allowed values of the string fields shared by the baselines' configurations.
CHOICES = {"target_update": ("per_step", "per_episode"), "dtype": ("float64", "float32")}


def check_config_fields(obj, choices: Mapping, positive=(), non_negative=()) -> None:
    """Raise ValueError naming the first field of ``obj`` outside its allowed values or range."""
    owner = type(obj).__name__
    for name, allowed in choices.items():
        if getattr(obj, name) not in allowed:
            raise ValueError(
                f"{owner}.{name}: expected one of {allowed}, got {getattr(obj, name)!r}"
            )
    for name in positive:
        if not getattr(obj, name) > 0:
            raise ValueError(f"{owner}.{name}: expected > 0, got {getattr(obj, name)!r}")
    for name in non_negative:
        if not getattr(obj, name) >= 0:
            raise ValueError(f"{owner}.{name}: expected >= 0, got {getattr(obj, name)!r}")


@dataclass(frozen=True)
class MADDPGConfig:
    """MADDPG hyper-parameters (table:app1 column "MADDPG"; D-110..D-117).

    Attributes
    ----------
    algo : str
        Always ``"maddpg"`` (the training loop dispatches on it).
    gamma : float
        Discount gamma; 0.99, table:app1.
    lr : float
        Adam learning rate of actors and critics; 3e-4, table:app1 (D-04).
    tau : float
        Target smoothing coefficient tau of both targets; 0.005, table:app1.
    batch_size : int
        Minibatch size B; 128, table:app1.
    hidden : tuple of int
        Hidden widths of every network; two layers of 128 ReLU units, table:app1.
    explore_sigma : float
        Std of the Gaussian exploration noise added to ``mu^i(o^i)`` during
        collection, before clipping to [-1, 1]; 0.1 (D-111).
    policy_reg : float
        Weight of the penalty ``mean(pre^2)`` on the policy's pre-tanh output
        in the actor loss; 0 (the original code's 1e-3 acts on Gumbel-softmax
        logits of discrete actions, D-114).
    target_update : str
        ``per_step`` (Polyak after every gradient step, D-63, D-115) or
        ``per_episode`` (the loop calls :func:`polyak_targets`).
    dtype : str
        Floating type of parameters and computation.
    """

    algo: str = ALGO
    gamma: float = 0.99
    lr: float = 3e-4
    tau: float = 0.005
    batch_size: int = 128
    hidden: tuple[int, ...] = (128, 128)
    explore_sigma: float = 0.1
    policy_reg: float = 0.0
    target_update: str = "per_step"
    dtype: str = "float64"

    def __post_init__(self) -> None:
        check_config_fields(
            self,
            {"algo": (ALGO,), **CHOICES},
            ("lr", "batch_size"),
            ("explore_sigma", "policy_reg"),
        )
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"MADDPGConfig.gamma: expected in [0, 1), got {self.gamma}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"MADDPGConfig.tau: expected in (0, 1], got {self.tau}")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(f"MADDPGConfig.hidden: expected positive widths, got {self.hidden}")

    @property
    def latent_dim(self) -> int:
        """dim(z): MADDPG has no latent (policy_act takes ``z (B, 0)``)."""
        return 0


# ------------------------------------------------------------------ networks
def network_specs(dims: Dims, cfg: MADDPGConfig) -> dict[str, MLPSpec]:
    """``policy`` on ``o^i`` (``O -> A``, tanh after) and ``q`` on ``[x, a^1..a^N]`` (D-110)."""
    N, O, A, X = dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim
    h = tuple(cfg.hidden)
    return {"policy": MLPSpec(O, h, A, "none"), "q": MLPSpec(X + N * A, h, 1, "none")}


def buffer_layouts(dims: Dims, cfg: MADDPGConfig) -> dict[str, dict[str, tuple[int, ...]]]:
    """Names and shapes of the ``actor``, ``critic`` and ``target`` buffers (D-110)."""
    specs = network_specs(dims, cfg)
    shapes = {k: s.param_shapes(dims.n_agents) for k, s in specs.items()}
    policy = {f"policy/{k}": v for k, v in shapes["policy"].items()}
    q = {f"q/{k}": v for k, v in shapes["q"].items()}
    return {"actor": policy, "critic": q, "target": policy | q}


def init_state(rng: np.random.Generator, dims: Dims, cfg: MADDPGConfig) -> TrainState:
    """Initial networks (D-03; draw order policy, q), targets equal to them, zero Adam moments."""
    specs, dt = network_specs(dims, cfg), np.dtype(cfg.dtype)
    arrays = {}
    for kind in ("policy", "q"):
        params = mlp_init(rng, specs[kind], dims.n_agents, dt)
        arrays.update({f"{kind}/{k}": v for k, v in params.items()})
    lay = buffer_layouts(dims, cfg)
    bufs = {b: FlatParams.from_arrays({k: arrays[k] for k in lay[b]}) for b in lay}
    params = {k: bufs[k] for k in OPTIMIZERS}
    return TrainState(params, bufs["target"], {k: adam_init(params[k].flat) for k in params}, 0)


def sample_noise(rng: np.random.Generator, batch_size: int, dims: Dims, cfg: MADDPGConfig) -> Noise:
    """The MADDPG update uses no random numbers: empty arrays, nothing drawn (D-117).

    Returns ``z (B, 0)``, ``eps (N, B, 0)``, ``z_extra (0, B, 0)``; ``rng`` is
    validated but its state is left unchanged.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected numpy.random.Generator, got {type(rng).__name__}")
    if int(batch_size) < 1:
        raise ValueError(f"batch_size: expected >= 1, got {batch_size}")
    B, dt = int(batch_size), np.dtype(cfg.dtype)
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
def critic_target(target: FlatParams, batch: Batch, cfg: MADDPGConfig, dims: Dims) -> np.ndarray:
    """Critic target of MADDPG (Lowe et al. 2017, Sec. 4.1), target networks only (D-112).

    ``y^i_b = r^i_b + gamma (1 - d_b) Q'^i(x'_b, mu'^1(o'^1_b), ..., mu'^N(o'^N_b))``;
    a truncation has ``d = 0`` and bootstraps.  ``target`` holds ``policy/*``
    (mu') and ``q/*`` (Q').  Shapes: ``batch`` as in :class:`Batch` -> ``(N, B)``.
    """
    a_next, _, _ = policy_forward(target.group("policy"), batch.obs_next)  # (N, B, A)
    q_in = q_input(batch.x_next, batch.obs_next, a_next, True)  # (B, X + N A)
    q_next, _ = scalar_forward(target.group("q"), stack_input(q_in, dims.n_agents))  # (N, B)
    return batch.rewards + cfg.gamma * (1.0 - batch.terminated) * q_next  # (N, B)


def critic_loss(
    q: Mapping[str, np.ndarray], batch: Batch, y: np.ndarray
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Critic loss of MADDPG (Lowe et al. 2017, Sec. 4.1) with the factor 1/2 (D-114).

    ``L(theta^i) = (1/B) sum_b (Q^i(x_b, a^1_b, ..., a^N_b) - y^i_b)^2 / 2``,
    buffer actions, ``y (N, B)`` a constant.  Returns ``(loss (N,), grads of q)``.
    """
    n, b = y.shape
    q_in = q_input(batch.x, batch.obs, batch.actions, True)  # (B, X + N A)
    values, cache = scalar_forward(q, stack_input(q_in, n))  # (N, B)
    resid = values - y  # (N, B)
    loss = 0.5 * np.mean(resid * resid, axis=1)  # (N,)
    _, grads = mlp_backward_partial((resid / b)[..., None], cache, None, True)
    return loss, grads


def actor_loss(
    policy: Mapping[str, np.ndarray],
    q: Mapping[str, np.ndarray],
    batch: Batch,
    cfg: MADDPGConfig,
    dims: Dims,
) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """Actor loss of MADDPG (Lowe et al. 2017, Sec. 4.1), the deterministic policy gradient.

    ``L(phi^i) = (1/B) sum_b [ -Q^i(x_b, a^1_b, .., mu^i(o^i_b), .., a^N_b)
    + policy_reg * mean_A(pre^i_b ^ 2) ]`` with the other agents' actions
    ``a^j_b`` from the buffer (D-113) and the critics frozen: their gradient
    is never formed.  ``grad phi^i = -(1/B) sum_b dmu/dphi^T dQ^i/da^i + ...``.
    Returns ``(loss (N,), grads of policy, q_actor (N, B))``.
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
    return loss, grads, q_val


# ----------------------------------------------------------------- gradients
def flatten_grads(layout: FlatParams, grads: Mapping[str, np.ndarray]) -> FlatParams:
    """Gradients ``{name: array}`` covering every tensor of ``layout`` as one flat buffer."""
    if set(grads) != set(layout.names()):
        raise ValueError(f"gradients {sorted(grads)} do not cover the buffer {layout.names()}")
    return layout.with_flat(np.concatenate([grads[k].ravel() for k in layout.names()]))


def raise_if_nonfinite(name: str, values: np.ndarray) -> None:
    """FloatingPointError naming ``name`` and the agent (first axis) of a non-finite value.

    A scalar (a joint quantity such as MAVEN's ``loss_mi``) names no agent.
    """
    bad = ~np.isfinite(values)
    if np.any(bad) and values.ndim == 0:
        raise FloatingPointError(f"{name} is not finite: {values}")
    if np.any(bad):
        agent = int(np.argwhere(bad)[0][0])
        raise FloatingPointError(f"{name} is not finite for agent {agent}: {values}")


def check_gradients(buf: str, grads: FlatParams, n_agents: int) -> None:
    """FloatingPointError naming the tensor and agent of a non-finite gradient.

    The agent of a stacked tensor is its first index modulo N (a stack of 2N
    twin critics holds ``Q^{i,k}`` at ``(k-1) N + i``).
    """
    for name in grads.names():
        g = grads[name]
        if not np.all(np.isfinite(g)):
            agent = int(np.argwhere(~np.isfinite(g))[0][0]) % n_agents
            raise FloatingPointError(f"gradient {buf}/{name} is not finite for agent {agent}")


def compute_gradients(
    state: TrainState, batch: Batch, noise: Noise, cfg: MADDPGConfig, dims: Dims
) -> tuple[dict[str, FlatParams], dict[str, np.ndarray]]:
    """Both losses and their gradients from one parameter snapshot (D-115).

    ``noise`` is the empty value of :func:`sample_noise` (unused, D-117; the
    argument keeps the signature of :func:`vm3ac_ref.update.compute_gradients`).

    Returns ``(grads, losses)``: ``grads["actor"]`` is the gradient of the
    actor loss w.r.t. ``policy/*`` only, ``grads["critic"]`` that of the
    critic loss w.r.t. ``q/*`` only; ``losses`` holds ``loss_actor (N,)``,
    ``loss_q (N,)``, ``y (N, B)``, ``q_actor (N, B)``.
    """
    actor, critic = state.params["actor"], state.params["critic"]
    with np.errstate(all="ignore"):  # overflow is reported below, by name
        y = critic_target(state.target, batch, cfg, dims)  # (N, B)
        loss_q, g_q = critic_loss(critic.group("q"), batch, y)
        loss_pi, g_pi, q_actor = actor_loss(
            actor.group("policy"), critic.group("q"), batch, cfg, dims
        )
    for name, value in (("loss_q", loss_q), ("loss_actor", loss_pi)):
        raise_if_nonfinite(name, value)
    grads = {
        "actor": flatten_grads(actor, {f"policy/{k}": v for k, v in g_pi.items()}),
        "critic": flatten_grads(critic, {f"q/{k}": v for k, v in g_q.items()}),
    }
    for buf, g in grads.items():
        check_gradients(buf, g, dims.n_agents)
    return grads, {"loss_actor": loss_pi, "loss_q": loss_q, "y": y, "q_actor": q_actor}


# ---------------------------------------------------------------------- step
def polyak_targets(state: TrainState, cfg: MADDPGConfig) -> TrainState:
    """``mu' <- tau mu + (1 - tau) mu'``, ``Q' <- tau Q + (1 - tau) Q'`` in one op; a new state."""
    source = np.concatenate([state.params["actor"].flat, state.params["critic"].flat])  # (P,)
    new_target = state.target.with_flat(polyak_update(state.target.flat, source, cfg.tau))
    return TrainState(state.params, new_target, state.adam, state.n_updates)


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
    B = check_batch(batch, dims, cfg.dtype)
    _check_empty_noise(noise, B, dims, cfg)
    grads, losses = compute_gradients(state, batch, noise, cfg, dims)
    adam_cfg = AdamConfig(lr=cfg.lr)
    params, adam = {}, {}
    for k in OPTIMIZERS:  # the two optimizers, not agents
        new_flat, adam[k] = adam_step(state.params[k].flat, grads[k].flat, state.adam[k], adam_cfg)
        params[k] = state.params[k].with_flat(new_flat)
    new = TrainState(params, state.target, adam, state.n_updates + 1)
    if cfg.target_update == "per_step":
        new = polyak_targets(new, cfg)
    info = {k: float(np.mean(losses[k])) for k in ("loss_q", "loss_actor")}
    info.update(q_mean=float(np.mean(losses["q_actor"])), y_mean=float(np.mean(losses["y"])))
    info.update(loss_v=0.0, entropy=0.0, log_q=0.0)
    return new, info


def _check_empty_noise(noise: Noise, batch_size: int, dims: Dims, cfg: MADDPGConfig) -> None:
    """The noise of an update step must be the empty value of :func:`sample_noise`."""
    B, N = batch_size, dims.n_agents
    expected = {"z": ((B, 0), "BZ"), "eps": ((N, B, 0), "NBA"), "z_extra": ((0, B, 0), "LBZ")}
    for name, (shape, letters) in expected.items():
        arr = getattr(noise, name)
        check_float_array(arr, f"noise.{name}", dtype=cfg.dtype)
        check_shape(arr, f"noise.{name}", shape, letters)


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
    N, O, A = dims.n_agents, dims.obs_dim, dims.act_dim
    check_float_array(obs, "obs", ndim=3, dtype=cfg.dtype)
    check_shape(obs, "obs", (N, None, O), "NBO")
    B = obs.shape[1]
    check_float_array(z, "z", dtype=cfg.dtype)
    check_shape(z, "z", (B, 0) if z.ndim == 2 else (N, B, 0), "BZ" if z.ndim == 2 else "NBZ")
    check_float_array(eps, "eps", dtype=cfg.dtype)
    check_shape(eps, "eps", (N, B, A), "NBA")
    mu, _, _ = policy_forward(actor.group("policy"), obs)  # (N, B, A)
    if mean:
        return mu
    return np.clip(mu + cfg.explore_sigma * eps, -1.0, 1.0)  # (N, B, A), D-111


# --------------------------------------------------------------- checkpoints
def read_vector(arrays: Mapping[str, np.ndarray], key: str, layout, dtype) -> np.ndarray:
    """A copy of ``arrays[key]``, checked to be the flat vector of ``layout`` in ``dtype``."""
    if key not in arrays:
        raise ValueError(f"state_from_arrays: missing array {key!r}")
    vec = np.asarray(arrays[key])
    expected = (sum(int(np.prod(s)) for s in layout.values()),)
    if vec.shape != expected or vec.dtype != np.dtype(dtype):
        raise ValueError(
            f"state_from_arrays: {key} expected {np.dtype(dtype)} {expected}, "
            f"got {vec.dtype} {vec.shape}"
        )
    return vec.copy()


def state_from_layouts(
    arrays: Mapping[str, np.ndarray], layouts: Mapping[str, Mapping], optimizers, dtype
) -> TrainState:
    """A TrainState from ``arrays`` for the buffers ``layouts`` (optimizers plus ``target``)."""
    params = {
        k: FlatParams(layouts[k], read_vector(arrays, f"params/{k}", layouts[k], dtype))
        for k in optimizers
    }
    target = FlatParams(layouts["target"], read_vector(arrays, "target", layouts["target"], dtype))
    adam = {}
    for k in optimizers:
        m = read_vector(arrays, f"adam/{k}/m", layouts[k], dtype)
        v = read_vector(arrays, f"adam/{k}/v", layouts[k], dtype)
        adam[k] = AdamState(m, v, int(arrays[f"adam/{k}/t"]))
    return TrainState(params, target, adam, int(arrays["n_updates"]))


def state_from_arrays(
    arrays: Mapping[str, np.ndarray], dims: Dims, cfg: MADDPGConfig
) -> TrainState:
    """Inverse of :func:`state_to_arrays`, validated against the layout of ``(dims, cfg)``."""
    return state_from_layouts(arrays, buffer_layouts(dims, cfg), OPTIMIZERS, cfg.dtype)
