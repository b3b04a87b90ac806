"""The data an update step consumes: sizes, minibatch, noise, and their checks.

:class:`Dims` (the sizes of a homogeneous N-agent environment), :class:`Batch`
(a minibatch of transitions, Algorithm 1) and :class:`Noise` (every random
number of one step, derivations 1.4 item 1) are plain frozen dataclasses of arrays;
the ``check_*`` functions validate them once at the public entry points
(``compute_gradients``, ``update_step``, ``policy_act``), never inside the
inner loop.  A low module: NumPy and :mod:`vm3ac_ref._checks` only.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from vm3ac_ref._checks import check_float_array, check_shape


# ------------------------------------------------------------------ data types
@dataclass(frozen=True)
class Dims:
    """Sizes of a homogeneous N-agent environment.

    Attributes
    ----------
    n_agents, obs_dim, act_dim, x_dim : int
        N agents, O = dim(o^i), A = dim(a^i), X = dim(x) (the critics' input,
        the state or all observations, Sec. 4).
    """

    n_agents: int
    obs_dim: int
    act_dim: int
    x_dim: int

    def __post_init__(self) -> None:
        for name in ("n_agents", "obs_dim", "act_dim", "x_dim"):
            v = getattr(self, name)
            if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < 1:
                raise ValueError(f"Dims.{name}: expected a positive int, got {v!r}")


@dataclass(frozen=True)
class Batch:
    """A minibatch of transitions from the replay buffer D (Algorithm 1).

    Attributes
    ----------
    x : (B, X)           critic input x_t
    obs : (N, B, O)      observations o^i_t
    actions : (N, B, A)  buffer actions a^i_t
    rewards : (N, B)     r^i_t (a shared reward is broadcast, derivations 1.5 item 9)
    x_next : (B, X)      x_{t+1}
    obs_next : (N, B, O) o^i_{t+1}
    terminated : (B,)    1.0 for a real end, 0.0 otherwise (a truncation bootstraps)
    """

    x: np.ndarray
    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    x_next: np.ndarray
    obs_next: np.ndarray
    terminated: np.ndarray


@dataclass(frozen=True)
class Noise:
    """Every random number of one update step (derivations 1.4 item 1, D-73).

    Attributes
    ----------
    z : (B, Z)             the shared latent z_b ~ N(0, I), one per transition (Z may be 0)
    eps : (N, B, A)        the policies' reparameterisation noise eps^k_b
    z_extra : (L-1, B, Z)  the extra latents z^2..z^L of the ``nce`` estimator (D-62)
    """

    z: np.ndarray
    eps: np.ndarray
    z_extra: np.ndarray


def check_batch(batch: Batch, dims: Dims, dtype) -> int:
    """Validate shapes, dtypes and values of ``batch``; return the batch size B."""
    N, O, A, X = dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim
    check_float_array(batch.x, "batch.x", ndim=2, dtype=dtype)
    B = batch.x.shape[0]
    expected = {
        "x": ((B, X), "BX"),
        "obs": ((N, B, O), "NBO"),
        "actions": ((N, B, A), "NBA"),
        "rewards": ((N, B), "NB"),
        "x_next": ((B, X), "BX"),
        "obs_next": ((N, B, O), "NBO"),
        "terminated": ((B,), "B"),
    }
    check_fields(batch, "batch", expected, dtype)
    if not np.all((batch.terminated == 0.0) | (batch.terminated == 1.0)):
        raise ValueError("batch.terminated: expected values 0.0 or 1.0 (D-76)")
    if np.any(np.abs(batch.actions) > 1.0):
        raise ValueError("batch.actions: expected actions in [-1, 1] (derivations 1.4 item 2)")
    return B


def check_noise(noise: Noise, dims: Dims, cfg, batch_size: int) -> None:
    """Validate the shapes and dtypes of ``noise`` for a batch of ``batch_size``."""
    B, Z, L = batch_size, cfg.latent_dim, n_latents(cfg)
    expected = {
        "z": ((B, Z), "BZ"),
        "eps": ((dims.n_agents, B, dims.act_dim), "NBA"),
        "z_extra": ((L - 1, B, Z), "LBZ"),
    }
    check_fields(noise, "noise", expected, cfg.dtype)


def check_fields(obj, owner: str, expected: Mapping[str, tuple], dtype) -> None:
    """ValueError unless each field ``name`` of ``obj`` is a ``dtype`` array of ``expected[name]``.

    ``expected`` maps a field to ``(shape, letters)`` as for :func:`check_shape`;
    messages name the field as ``owner.name``.
    """
    for name, (shape, letters) in expected.items():
        arr = getattr(obj, name)
        check_float_array(arr, f"{owner}.{name}", dtype=dtype)
        check_shape(arr, f"{owner}.{name}", shape, letters)


def check_act_inputs(obs, z, eps, dims: Dims, z_dim: int, dtype) -> int:
    """``policy_act``'s checks: ``obs (N, B, O)``, ``z (B, Z)`` or ``(N, B, Z)``, ``eps (N, B, A)``.

    Every array of ``dtype``; ``z_dim`` is Z.  Returns B.
    """
    N, O, A, Z = dims.n_agents, dims.obs_dim, dims.act_dim, z_dim
    check_float_array(obs, "obs", ndim=3, dtype=dtype)
    check_shape(obs, "obs", (N, None, O), "NBO")
    B = obs.shape[1]
    check_float_array(z, "z", dtype=dtype)
    check_shape(z, "z", (B, Z) if z.ndim == 2 else (N, B, Z), "BZ" if z.ndim == 2 else "NBZ")
    check_float_array(eps, "eps", dtype=dtype)
    check_shape(eps, "eps", (N, B, A), "NBA")
    return B


def n_latents(cfg) -> int:
    """L, the number of latents per transition: 1, or ``n_latent_samples`` for ``nce``."""
    return cfg.n_latent_samples if cfg.entropy_estimator == "nce" else 1
