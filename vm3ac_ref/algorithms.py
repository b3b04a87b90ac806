"""The algorithm registry: what the training loop runs, its hooks, and the run configuration.

The registry :data:`ALGORITHMS` (D-140) maps each name of :data:`ALGOS` to
its configuration class (in :mod:`vm3ac_ref.config`), its module and its
loop hooks; :class:`RunConfig` pairs an algorithm's configuration with the
training loop's, and :func:`resolve_config` builds one from an environment
name, an algorithm name and ``field=value`` overrides (D-141).

Each algorithm is one module with the API of :mod:`vm3ac_ref.update`:

========================================================  =================================
``init_state(rng, dims, cfg)``                            networks, targets, Adam moments
``sample_noise(rng, B, dims, cfg)``                       the random numbers of one update
``update_step(state, batch, noise, cfg, dims)``           one gradient step, ``(state, info)``
``update_step_recorded(state, batch, noise, cfg, dims)``  the same, ``(state, info, record, grads)``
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

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import ModuleType

import numpy as np

from vm3ac_ref import maddpg, maven, update
from vm3ac_ref.batch import Batch
from vm3ac_ref.buffer import NO_LATENT
from vm3ac_ref.config import (
    PAPER_PRESETS,
    TRAINING_DEFAULTS,
    VM3AC_ALGOS,
    AlgorithmConfig,
    MADDPGConfig,
    MAVENConfig,
    TrainConfig,
    VM3ACConfig,
    build_config,
)

__all__ = [
    "ALGORITHMS",
    "ALGOS",
    "NO_LATENT",
    "Algorithm",
    "RunConfig",
    "algorithm_for",
    "config_class",
    "module_for",
    "resolve_config",
]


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
    update_step_recorded: Callable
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
    "update_step_recorded",
    "polyak_targets",
    "policy_act",
    "state_to_arrays",
    "state_from_arrays",
)


def _record(name: str, module: ModuleType, config_class: type, **hooks) -> Algorithm:
    """The :class:`Algorithm` of ``module`` with its API functions and ``hooks``."""
    api = {k: getattr(module, k) for k in _API}
    return Algorithm(name, module, config_class, **api, **hooks)


# D-140: the registry: the five VM3-AC configurations, then the baselines.
ALGORITHMS: dict[str, Algorithm] = {
    **{name: _record(name, update, VM3ACConfig) for name in VM3AC_ALGOS},
    "maddpg": _record("maddpg", maddpg, MADDPGConfig, deterministic_policy=True),
    "maven": _record(
        "maven",
        maven,
        MAVENConfig,
        episode_latent=maven.episode_latent,
        step_latent=one_hot_step_latent,
        with_latent=maven.with_latent,
        on_episode_end=maven.on_episode_end,
        exec_z_mode=zero_is_shared,
    ),
}
# Every algorithm name, in the registry's order (the choices of ``--algo``).
ALGOS: tuple[str, ...] = tuple(ALGORITHMS)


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


def config_class(algo: str) -> type[AlgorithmConfig]:
    """The configuration dataclass of algorithm ``algo`` (D-140).

    VM3ACConfig for VM3-AC and its reductions, MADDPGConfig, MAVENConfig;
    ValueError for an unknown name.
    """
    return algorithm_for(algo).config_class


# ------------------------------------------------------------ the run configuration
@dataclass(frozen=True)
class RunConfig:
    """A resolved run: algorithm and training configuration together.

    ``algo`` is the configuration of one algorithm: a VM3ACConfig, a
    MADDPGConfig or a MAVENConfig, the class :func:`config_class` gives for
    its ``algo`` field (checked).
    """

    algo: AlgorithmConfig = field(default_factory=VM3ACConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self) -> None:
        name = getattr(self.algo, "algo", None)
        if name not in ALGORITHMS or type(self.algo) is not config_class(name):
            raise ValueError(
                f"RunConfig.algo: expected the configuration class of its algorithm, got "
                f"{type(self.algo).__name__} with algo={name!r}"
            )
        if not isinstance(self.train, TrainConfig):
            raise ValueError(f"RunConfig.train: expected a TrainConfig, got {type(self.train)}")

    def to_dict(self) -> dict:
        """Plain-JSON form (tuples become lists)."""
        return {"algo": dataclasses.asdict(self.algo), "train": dataclasses.asdict(self.train)}

    @classmethod
    def from_dict(cls, d: Mapping) -> RunConfig:
        """Inverse of :meth:`to_dict`, validating every field (the class from ``algo.algo``)."""
        algo_values = d.get("algo", {})
        kind = config_class(str(algo_values.get("algo", VM3ACConfig.algo)))
        return cls(build_config(kind, algo_values), build_config(TrainConfig, d.get("train", {})))


def _algorithm_choice(algo: str, overrides: Mapping[str, object]) -> str:
    """The algorithm name: ``algo``, unless an override sets ``algo`` (or ``algo.algo``)."""
    chosen = overrides.get("algo.algo", overrides.get("algo", algo))
    return str(chosen)


def resolve_config(
    env: str,
    algo: str = "vm3ac",
    overrides: Mapping[str, object] | None = None,
    *,
    training: bool = False,
) -> RunConfig:
    """The run configuration for ``env`` and ``algo`` with ``field=value`` overrides.

    Each field takes, from lowest to highest priority: the dataclass
    default; the Appendix E preset of a paper short name (``cn3``, ``pp2``,
    ...), beta and dim(z) as far as the algorithm has them (MADDPG neither,
    MAVEN beta only, D-141); with ``training=True``, the training defaults
    :data:`~vm3ac_ref.config.TRAINING_DEFAULTS` (float32, D-175; what
    ``vm3ac train`` resolves); the overrides.  Override keys are field names
    of the algorithm's configuration class or of TrainConfig (unique across
    both) or ``algo.<field>`` / ``train.<field>``; an override ``algo``
    selects the algorithm.  Unknown names (including a field another
    algorithm has, e.g. ``z_dim`` for MADDPG), unreadable values and
    out-of-range values raise ``ValueError``.
    """
    overrides = dict(overrides or {})
    algo = _algorithm_choice(algo, overrides)
    kind = config_class(algo)
    algo_names = {f.name for f in dataclasses.fields(kind)}
    train_names = {f.name for f in dataclasses.fields(TrainConfig)}
    preset = {k: v for k, v in PAPER_PRESETS.get(env, {}).items() if k in algo_names}  # D-141
    algo_values: dict[str, object] = {**preset, **(TRAINING_DEFAULTS if training else {})}
    train_values: dict[str, object] = {"env": env}
    for key, value in overrides.items():
        scope, _, name = key.rpartition(".")
        if scope not in ("", "algo", "train"):
            raise ValueError(f"override {key!r}: scope must be 'algo.' or 'train.'")
        if name in algo_names and scope in ("", "algo"):
            algo_values[name] = value
        elif name in train_names and scope in ("", "train"):
            train_values[name] = value
        else:
            raise ValueError(
                f"override {key!r}: unknown field for {kind.__name__} (algo {algo!r}) and "
                f"TrainConfig; algorithm fields {sorted(algo_names)}, "
                f"training fields {sorted(train_names)}"
            )
    algo_values["algo"] = algo
    return RunConfig(build_config(kind, algo_values), build_config(TrainConfig, train_values))
