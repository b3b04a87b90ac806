"""The training state every algorithm shares, and the algorithm-independent parts of a step.

VM3-AC (:mod:`vm3ac_ref.update`), MADDPG (:mod:`vm3ac_ref.maddpg`) and MAVEN
(:mod:`vm3ac_ref.maven`) hold the same value, :class:`TrainState`: flat
parameter buffers, one Adam state per optimizer, the target buffer and a step
count.  What does not depend on the algorithm lives here once (D-151): the
initial state, gradient flattening and the non-finite checks of D-74, the
Adam steps of D-04, the Polyak update of a target, the checkpoint arrays
(keys ``params/<buf>``, ``target``, ``adam/<buf>/{m,v,t}``, ``n_updates``).
The configurations' field checks are :func:`vm3ac_ref.config.check_fields`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from vm3ac_ref.flat import FlatParams
from vm3ac_ref.optim import AdamConfig, AdamState, adam_init, adam_update, polyak_update


@dataclass(frozen=True)
class TrainState:
    """Everything an update step reads and writes (an immutable value).

    Attributes
    ----------
    params : dict[str, FlatParams]
        One flat buffer per optimizer, e.g. ``"actor"`` and ``"critic"``.
    target : FlatParams
        The target networks.
    adam : dict[str, AdamState]
        One Adam state per key of ``params``.
    n_updates : int
        Gradient steps taken.
    """

    params: dict[str, FlatParams]
    target: FlatParams
    adam: dict[str, AdamState]
    n_updates: int


# ------------------------------------------------------------ noise request
def check_noise_request(rng: np.random.Generator, batch_size: int) -> int:
    """``sample_noise``'s argument checks: a Generator and ``batch_size >= 1``; returns B."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected numpy.random.Generator, got {type(rng).__name__}")
    if int(batch_size) < 1:
        raise ValueError(f"batch_size: expected >= 1, got {batch_size}")
    return int(batch_size)


# ------------------------------------------------------------ initial state
def initial_state(buffers: Mapping[str, FlatParams], optimizers) -> TrainState:
    """``params`` = the ``optimizers`` buffers, ``target`` = ``buffers["target"]``, zero Adam."""
    params = {k: buffers[k] for k in optimizers}
    adam = {k: adam_init(params[k].flat) for k in params}
    return TrainState(params, buffers["target"], adam, 0)


# ---------------------------------------------------------------- gradients
def flatten_grads(layout: FlatParams, grads: Mapping[str, np.ndarray]) -> FlatParams:
    """Gradients ``{name: array}`` covering every tensor of ``layout`` as one flat buffer."""
    if set(grads) != set(layout.names()):
        raise ValueError(f"gradients {sorted(grads)} do not cover the buffer {layout.names()}")
    return layout.with_flat(np.concatenate([grads[k].ravel() for k in layout.names()]))  # (P,)


def raise_if_nonfinite(name: str, values: np.ndarray) -> None:
    """FloatingPointError naming ``name`` and the agent (LAST axis) of a non-finite value (D-74).

    Per-agent losses are ``(N,)`` or ``(2, N)`` (twin critics); a scalar (a
    joint quantity such as MAVEN's ``loss_mi``) names no agent.
    """
    bad = ~np.isfinite(values)
    if not np.any(bad):
        return
    if values.ndim == 0:
        raise FloatingPointError(f"{name} is not finite: {values}")
    agent = int(np.argwhere(bad)[0][-1])
    raise FloatingPointError(f"{name} is not finite for agent {agent}: {values}")


def check_gradients(buf: str, grads: FlatParams, n_agents: int) -> None:
    """FloatingPointError naming the tensor and agent of a non-finite gradient (D-74).

    The agent of a stacked tensor is its first index modulo N (a stack of 2N
    twin critics holds ``Q^{i,k}`` at ``(k-1) N + i``).
    """
    if np.all(np.isfinite(grads.flat)):
        return
    for name in grads.names():
        g = grads[name]
        if not np.all(np.isfinite(g)):
            agent = int(np.argwhere(~np.isfinite(g))[0][0]) % n_agents
            raise FloatingPointError(f"gradient {buf}/{name} is not finite for agent {agent}")


# -------------------------------------------------------------------- steps
def adam_steps(
    state: TrainState,
    grads: Mapping[str, FlatParams],
    optimizers,
    lr: float,
    count: bool = True,
) -> TrainState:
    """One Adam step (D-04) on each buffer of ``optimizers``; the others are kept.

    A new state; ``n_updates`` grows by one iff ``count`` (a gradient step
    of the update, not MAVEN's per-episode latent step).
    """
    adam_cfg = AdamConfig(lr=lr)
    params, adam = dict(state.params), dict(state.adam)
    for k in optimizers:  # the optimizers, not agents
        # inputs validated by the caller: layouts (check_state), finite gradients (D-74)
        new_flat, adam[k] = adam_update(
            state.params[k].flat, grads[k].flat, state.adam[k], adam_cfg
        )
        params[k] = state.params[k].with_flat(new_flat)
    return TrainState(params, state.target, adam, state.n_updates + int(count))


def polyak_into_target(state: TrainState, source: np.ndarray, tau: float) -> TrainState:
    """``target <- tau source + (1 - tau) target`` on the flat target ``(P_t,)``; a new state."""
    new_target = state.target.with_flat(polyak_update(state.target.flat, source, tau))
    return TrainState(state.params, new_target, state.adam, state.n_updates)


# -------------------------------------------------------------- checkpoints
def state_to_arrays(state: TrainState) -> dict[str, np.ndarray]:
    """Flat vectors, Adam moments and counters: everything needed to resume exactly (copies)."""
    out = {f"params/{k}": p.flat.copy() for k, p in state.params.items()}
    out["target"] = state.target.flat.copy()
    for k, a in state.adam.items():
        out[f"adam/{k}/m"], out[f"adam/{k}/v"] = a.m.copy(), a.v.copy()
        out[f"adam/{k}/t"] = np.array(a.t, dtype=np.int64)
    out["n_updates"] = np.array(state.n_updates, dtype=np.int64)
    return out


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
    """Inverse of :func:`state_to_arrays` for the buffers ``layouts`` (optimizers, ``target``)."""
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
