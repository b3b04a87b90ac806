"""The algorithms the training loop runs, and the per-algorithm hooks it calls (D-140).

Each algorithm is one module with the API of :mod:`vm3ac_ref.update`:

========================================================  =================================
``init_state(rng, dims, cfg)``                            networks, targets, Adam moments
``sample_noise(rng, B, dims, cfg)``                       the random numbers of one update
``update_step(state, batch, noise, cfg, dims)``           one gradient step, ``(state, info)``
``polyak_targets(state, cfg)``                            the target update
``policy_act(actor, obs, z, eps, cfg, dims, mean)``       actions ``(N, B, A)``
``state_to_arrays(state)`` / ``state_from_arrays(...)``   checkpoints
========================================================  =================================

VM3-AC and its four reductions share :mod:`vm3ac_ref.update` (design.md,
"Algorithms as configurations"); MADDPG is :mod:`vm3ac_ref.maddpg`, the
continuous-action MAVEN of Appendix F :mod:`vm3ac_ref.maven`.  What the loop
does differently per algorithm is a hook of :class:`Algorithm`, with a
default for the algorithms that need nothing, so ``train.py`` and
``evaluate.py`` never test an algorithm's name:

``episode_latent(rng, params, x0, cfg, dims) -> int``
    The episode latent ``k``, drawn at every episode start, in training from
    the run's latent stream and at execution from each agent's latent
    generator.  Default: :data:`NO_LATENT`, nothing drawn.  MAVEN: ``z ~
    p(z | x_0)``, one uniform (``maven.episode_latent``, D-125).
``step_latent(rng, k, cfg) -> (1, Z)``
    The policy's latent input at one step.  Default: a fresh
    ``z_t ~ N(0, I)`` (Algorithm 1, L = 1; ``Z = 0`` draws nothing, MADDPG).
    MAVEN: ``onehot_K(k)``, nothing drawn (D-142).
``with_latent(batch, latent) -> Batch``
    The minibatch ``update_step`` takes, given the stored episode latents
    ``latent (B,)``.  Default: ``batch``.  MAVEN: ``maven.with_latent``.
``on_episode_end(state, x0, k, episode_return, cfg, dims) -> (state, info)``
    After every training episode.  Default: nothing.  MAVEN: the REINFORCE
    step of a learned latent policy (``maven.on_episode_end``, D-127, D-144).
``exec_z_mode(exec_z) -> str``
    The execution latent mode that ``exec_z`` means.  Default: itself.
    MAVEN: ``"zero"`` is read as ``"shared_seed"`` (D-145).
``deterministic_policy``
    True when the learned policy has no action noise (MADDPG): execution
    then takes ``mean=True`` whatever ``eval_action`` says (D-146).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType

import numpy as np

from vm3ac_ref import maddpg, maven, update
from vm3ac_ref.buffer import NO_LATENT
from vm3ac_ref.config import ALGOS, VM3AC_ALGOS, VM3ACConfig
from vm3ac_ref.networks import Batch

__all__ = ["ALGORITHMS", "NO_LATENT", "Algorithm", "algorithm_for", "module_for"]


def no_episode_latent(rng: np.random.Generator, params, x0, cfg, dims) -> int:
    """Default ``episode_latent``: no latent per episode; nothing is drawn."""
    return NO_LATENT


def gaussian_step_latent(rng: np.random.Generator, latent: int, cfg) -> np.ndarray:
    """Default ``step_latent``: a fresh ``z_t ~ N(0, I)``, ``(1, Z)`` (Algorithm 1, L = 1)."""
    return rng.standard_normal((1, cfg.latent_dim), dtype=np.dtype(cfg.dtype))  # (1, Z)


def one_hot_step_latent(rng: np.random.Generator, latent: int, cfg) -> np.ndarray:
    """MAVEN's ``step_latent``: the episode's ``onehot_K(k)``, ``(1, K)``; nothing drawn (D-142)."""
    return maven.latent_input(np.array([latent]), cfg)  # (1, K)


def batch_as_is(batch: Batch, latent: np.ndarray) -> Batch:
    """Default ``with_latent``: the stored latents are not part of the update's input."""
    return batch


def nothing_at_episode_end(state, x0, latent: int, episode_return, cfg, dims):
    """Default ``on_episode_end``: the state unchanged, empty info."""
    return state, {}


def same_exec_z(exec_z: str) -> str:
    """Default ``exec_z_mode``: every execution latent mode means itself (D-65)."""
    return exec_z


def zero_is_shared(exec_z: str) -> str:
    """MAVEN's ``exec_z_mode``: a categorical latent has no zero, so ``zero`` is shared (D-145)."""
    return "shared_seed" if exec_z == "zero" else exec_z


@dataclass(frozen=True)
class Algorithm:
    """One algorithm: its configuration class, its module's API and its loop hooks.

    The functions ``init_state`` .. ``state_from_arrays`` are the module's
    (table of the module docstring); the hooks are described there too.
    """

    name: str
    module: ModuleType
    config_class: type
    init_state: Callable
    sample_noise: Callable
    update_step: Callable
    polyak_targets: Callable
    policy_act: Callable
    state_to_arrays: Callable
    state_from_arrays: Callable
    episode_latent: Callable = no_episode_latent
    step_latent: Callable = gaussian_step_latent
    with_latent: Callable = batch_as_is
    on_episode_end: Callable = nothing_at_episode_end
    exec_z_mode: Callable[[str], str] = same_exec_z
    deterministic_policy: bool = False


_API = (
    "init_state",
    "sample_noise",
    "update_step",
    "polyak_targets",
    "policy_act",
    "state_to_arrays",
    "state_from_arrays",
)


def _record(name: str, module: ModuleType, config_class: type, **hooks) -> Algorithm:
    """The :class:`Algorithm` of ``module`` with its API functions and ``hooks``."""
    api = {k: getattr(module, k) for k in _API}
    return Algorithm(name, module, config_class, **api, **hooks)


# D-140: the registry, in the order of config.ALGOS.
ALGORITHMS: dict[str, Algorithm] = {
    **{name: _record(name, update, VM3ACConfig) for name in VM3AC_ALGOS},
    "maddpg": _record("maddpg", maddpg, maddpg.MADDPGConfig, deterministic_policy=True),
    "maven": _record(
        "maven",
        maven,
        maven.MAVENConfig,
        episode_latent=maven.episode_latent,
        step_latent=one_hot_step_latent,
        with_latent=maven.with_latent,
        on_episode_end=maven.on_episode_end,
        exec_z_mode=zero_is_shared,
    ),
}


def algorithm_for(cfg) -> Algorithm:
    """The :class:`Algorithm` of a configuration (its ``algo`` field) or of an algorithm name.

    Raises ValueError for an unknown name, or for a configuration whose
    class is not the algorithm's (e.g. a VM3ACConfig claiming ``maddpg``).
    """
    name = cfg if isinstance(cfg, str) else getattr(cfg, "algo", None)
    if name not in ALGORITHMS:
        raise ValueError(f"algo: expected one of {ALGOS}, got {name!r}")
    alg = ALGORITHMS[name]
    if not isinstance(cfg, str) and type(cfg) is not alg.config_class:
        raise ValueError(
            f"algo {name!r} is configured by {alg.config_class.__name__}, "
            f"got a {type(cfg).__name__}"
        )
    return alg


def module_for(cfg) -> ModuleType:
    """The module implementing ``cfg``'s algorithm (``update``, ``maddpg`` or ``maven``)."""
    return algorithm_for(cfg).module
