"""Configuration: one frozen dataclass per family, the paper's presets, overrides.

``VM3ACConfig`` holds the algorithm for VM3-AC and its reductions (switches
of one code path); the baselines with their own modules have their own
dataclasses, ``maddpg.MADDPGConfig`` and ``maven.MAVENConfig``
(:func:`config_class` maps an algorithm name to its class, D-140).
``TrainConfig`` holds the training loop.  Every field documents its meaning,
its paper symbol and the source of its default: table:app1 (Appendix E,
"Hyperparameters of all algorithms"), the two tables of Appendix E
(temperature beta, dim(z)), or a decision D-xx of docs/decisions.md.
``resolve_config`` builds a validated pair from an environment name, an
algorithm name and ``field=value`` overrides.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from vm3ac_ref._state import check_discount_fields

if TYPE_CHECKING:  # the baselines' modules import this one (D-140)
    from vm3ac_ref.maddpg import MADDPGConfig
    from vm3ac_ref.maven import MAVENConfig

# VM3-AC and its reductions: one code path (update.py), configured by VM3ACConfig.
VM3AC_ALGOS = ("vm3ac", "ma-sac", "ma-ac", "i-sac", "vm3ac-z0")
# The baselines with their own modules and configuration classes (D-140).
BASELINE_ALGOS = ("maddpg", "maven")
ALGOS = (*VM3AC_ALGOS, *BASELINE_ALGOS)

# Appendix E, temperature table (identical for I-SAC, MA-SAC, VM3-AC) and the
# dim(z) table.  mw2 is in neither table (the paper ran it but reports no
# setting): decision D-60 gives it the N = 3 values.
PAPER_PRESETS: dict[str, dict[str, float | int]] = {
    "mw2": {"beta": 0.05, "z_dim": 8},  # D-60
    "mw3": {"beta": 0.05, "z_dim": 8},
    "mw4": {"beta": 0.1, "z_dim": 8},
    "pp2": {"beta": 0.05, "z_dim": 4},
    "pp3": {"beta": 0.1, "z_dim": 2},
    "pp4": {"beta": 0.05, "z_dim": 4},
    "cn3": {"beta": 0.1, "z_dim": 8},
}

_CHOICES: dict[str, tuple[str, ...]] = {
    "algo": VM3AC_ALGOS,
    "mi_coef": ("paper", "bound"),
    "entropy_estimator": ("conditional", "nce"),
    "actor_q": ("q1", "min"),
    "target_update": ("per_step", "per_episode"),
    "dtype": ("float64", "float32"),
    "exec_z": ("zero", "shared_seed", "independent"),
    "eval_action": ("sample", "mean"),
}


def _check_choices(obj) -> None:
    for f in dataclasses.fields(obj):
        if f.name in _CHOICES and getattr(obj, f.name) not in _CHOICES[f.name]:
            raise ValueError(
                f"{type(obj).__name__}.{f.name}: expected one of {_CHOICES[f.name]}, "
                f"got {getattr(obj, f.name)!r}"
            )


def _check_positive(obj, names: tuple[str, ...], strict: bool = True) -> None:
    for name in names:
        v = getattr(obj, name)
        if (v <= 0) if strict else (v < 0):
            op = ">" if strict else ">="
            raise ValueError(f"{type(obj).__name__}.{name}: expected {op} 0, got {v!r}")


@dataclass(frozen=True)
class VM3ACConfig:
    """VM3-AC (Sec. 4, Appendix C) and its reductions, as switches of one code path.

    Attributes
    ----------
    algo : str
        ``vm3ac``; ``ma-sac`` (no log-q terms, no latent); ``ma-ac`` (MA-SAC
        with beta = 0); ``i-sac`` (MA-SAC with decentralized critics on
        (o_i, a_i)); ``vm3ac-z0`` (VM3-AC with dim(z) = 0, the ablation of
        Fig. 4).  See design.md "Algorithms as configurations".
    beta : float
        Temperature beta (eq:obj_mmi_bound_agent); Appendix E table; 0.1 = cn3.
    z_dim : int
        dim(z) of the shared latent z ~ N(0, I); Appendix E table; 8 = cn3.
    gamma : float
        Discount gamma; 0.99, table:app1.
    lr : float
        Adam learning rate of every network; 3e-4, table:app1 (D-04).
    tau : float
        Target smoothing coefficient tau; 0.005, table:app1.
    batch_size : int
        Minibatch size B; 128, table:app1.
    hidden : tuple of int
        Hidden widths of every network; two layers of 128 ReLU units, table:app1.
    sigma_q : float
        Constant std sigma of q_xi (Sec. 4); not given by the paper, D-06.
    mi_coef : str
        Coefficient c of the log-q terms: ``paper`` = beta/N (eq:practical_value);
        ``bound`` = beta/(N-1), the valid lower bound (erratum E1, D-61).
    entropy_estimator : str
        ``conditional``: log pi(a | o, z) with the generating z (L = 1, the
        paper, notes 1.5 item 1); ``nce``: log (1/L) sum_l pi(a | o, z^l) with
        z^1 the generating z (a lower bound for every L, D-62).
    n_latent_samples : int
        L of eq:monte_policy for the ``nce`` estimator; 1 = the paper.
    actor_q : str
        Critic in eq:loss_actor_va: ``q1`` = Q^{i,1} (the paper) or ``min``.
    target_update : str
        ``per_step`` = Polyak after every gradient step (SAC, D-63) or
        ``per_episode`` (Algorithm 1's placement).
    log_std_min, log_std_max : float
        Range of the policy's log-std (D-05).
    dtype : str
        Floating type of parameters and computation; float64 for gradient
        checks and golden traces.
    """

    algo: str = "vm3ac"
    beta: float = 0.1
    z_dim: int = 8
    gamma: float = 0.99
    lr: float = 3e-4
    tau: float = 0.005
    batch_size: int = 128
    hidden: tuple[int, ...] = (128, 128)
    sigma_q: float = 1.0
    mi_coef: str = "paper"
    entropy_estimator: str = "conditional"
    n_latent_samples: int = 1
    actor_q: str = "q1"
    target_update: str = "per_step"
    log_std_min: float = -5.0
    log_std_max: float = 2.0
    dtype: str = "float64"

    def __post_init__(self) -> None:
        _check_choices(self)
        _check_positive(self, ("lr", "sigma_q", "batch_size", "n_latent_samples"))
        _check_positive(self, ("beta", "z_dim"), strict=False)
        check_discount_fields(self)
        if self.log_std_min >= self.log_std_max:
            raise ValueError("VM3ACConfig: expected log_std_min < log_std_max")
        if self.entropy_estimator == "conditional" and self.n_latent_samples != 1:
            raise ValueError(
                "VM3ACConfig.n_latent_samples: the conditional estimator is L = 1; "
                "use entropy_estimator='nce' for L > 1"
            )

    # ---- what the algorithm switches mean (design.md) ----
    @property
    def uses_mi(self) -> bool:
        """Whether the log-q terms (term (b) of eq:obj_mmi_bound_agent) are present."""
        return self.algo in ("vm3ac", "vm3ac-z0")

    @property
    def latent_dim(self) -> int:
        """dim(z) actually used: 0 for MA-SAC, MA-AC, I-SAC and vm3ac-z0."""
        return self.z_dim if self.algo == "vm3ac" else 0

    @property
    def temperature(self) -> float:
        """beta actually used: 0 for MA-AC (MA-SAC without the entropy term)."""
        return 0.0 if self.algo == "ma-ac" else self.beta

    @property
    def centralized(self) -> bool:
        """Centralized critics on (x, a); False for I-SAC (critics on (o_i, a_i))."""
        return self.algo != "i-sac"

    def mi_coefficient(self, n_agents: int) -> float:
        """c of notes 1.4 item 4: beta/N (paper) or beta/(N-1) (bound); 0 without MI."""
        if not self.uses_mi:
            return 0.0
        if self.mi_coef == "bound":
            if n_agents < 2:
                raise ValueError("mi_coef='bound' needs at least 2 agents")
            return self.beta / (n_agents - 1)
        return self.beta / n_agents


@dataclass(frozen=True)
class TrainConfig:
    """The training loop of Appendix C and its evaluation (decentralized execution).

    Attributes
    ----------
    env : str
        Environment: a paper short name (cn3, pp2, ...) or a registered name.
    total_steps : int
        Environment steps to train for.
    seed : int
        Root seed; every generator is spawned from it (design.md, Randomness).
    buffer_size : int
        Replay capacity; 5e5, table:app1.
    warmup_steps : int
        Initial steps with uniform random actions and no updates (D-64).
    update_every : int
        Environment steps between blocks of gradient steps (D-64).
    updates_per_block : int
        Gradient steps per block; 1 per env step by default (D-64).
    eval_every : int
        Environment steps between evaluations.
    eval_episodes : int
        Episodes per evaluation.
    exec_z : str
        Latent at execution: ``zero`` (Algorithm 1), ``shared_seed`` (Sec. 4.2),
        ``independent`` (per-agent seeds, a negative control) (D-65).
    eval_action : str
        ``sample`` (Algorithm 1) or ``mean`` (tanh of the mean).
    checkpoint_every : int
        Environment steps between checkpoints (0 = only at the end).
    blas_threads : int
        BLAS threads during training (threadpoolctl); 1 by default (design.md).
    eval_seed : int
        Which fixed set of evaluation starts (reset seeds and the agents' own
        seeds) every evaluation of the run uses: set ``eval_seed`` of the
        run seed's evaluation stream, the same at every evaluation and for
        every algorithm at the same run seed; 0 by default (D-173).
    env_kwargs : dict
        Keyword arguments of the environment's constructor (``--env-set``),
        values bool, int, float, str or None; stored with the run so that
        ``evaluate`` and ``--resume`` rebuild the same environment (D-174).
    """

    env: str = "cn3"
    total_steps: int = 200_000
    seed: int = 0
    buffer_size: int = 500_000
    warmup_steps: int = 1_000
    update_every: int = 1
    updates_per_block: int = 1
    eval_every: int = 5_000
    eval_episodes: int = 10
    exec_z: str = "zero"
    eval_action: str = "sample"
    checkpoint_every: int = 10_000
    blas_threads: int = 1
    eval_seed: int = 0
    env_kwargs: dict[str, bool | int | float | str | None] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "env_kwargs", _checked_env_kwargs(self.env_kwargs))
        _check_choices(self)
        _check_positive(
            self,
            (
                "total_steps",
                "buffer_size",
                "update_every",
                "updates_per_block",
                "eval_every",
                "eval_episodes",
                "blas_threads",
            ),
        )
        _check_positive(
            self, ("warmup_steps", "checkpoint_every", "seed", "eval_seed"), strict=False
        )


ENV_KWARG_TYPES = (bool, int, float, str, type(None))


def _checked_env_kwargs(values) -> dict:
    """A copy of ``values`` as a dict of identifier keys and scalar values, or ValueError."""
    if not isinstance(values, Mapping):
        raise ValueError(f"TrainConfig.env_kwargs: expected a mapping, got {type(values).__name__}")
    out = {}
    for key, value in values.items():
        if not isinstance(key, str) or not key.isidentifier():
            raise ValueError(f"TrainConfig.env_kwargs: expected identifier keys, got {key!r}")
        if not isinstance(value, ENV_KWARG_TYPES):
            raise ValueError(
                f"TrainConfig.env_kwargs[{key!r}]: expected a bool, int, float, str or None, "
                f"got {type(value).__name__} {value!r}"
            )
        out[key] = value
    return out


def config_class(algo: str) -> type:
    """The configuration dataclass of algorithm ``algo`` (D-140).

    VM3ACConfig for VM3-AC and its reductions, ``maddpg.MADDPGConfig``,
    ``maven.MAVENConfig``; ValueError for an unknown name.
    """
    if algo in VM3AC_ALGOS:
        return VM3ACConfig
    if algo not in ALGOS:
        raise ValueError(f"algo: expected one of {ALGOS}, got {algo!r}")
    # Deferred: the baselines' modules import this one (D-140).
    from vm3ac_ref.algorithms import algorithm_for

    return algorithm_for(algo).config_class


@dataclass(frozen=True)
class RunConfig:
    """A resolved run: algorithm and training configuration together.

    ``algo`` is the configuration of one algorithm: a VM3ACConfig, a
    MADDPGConfig or a MAVENConfig, the class :func:`config_class` gives for
    its ``algo`` field (checked).
    """

    algo: VM3ACConfig | MADDPGConfig | MAVENConfig = field(default_factory=VM3ACConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self) -> None:
        name = getattr(self.algo, "algo", None)
        if not isinstance(name, str) or type(self.algo) is not config_class(name):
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
        return cls(algo=_build(kind, algo_values), train=_build(TrainConfig, d.get("train", {})))


def _build(kind, values: Mapping):
    names = {f.name for f in dataclasses.fields(kind)}
    unknown = set(values) - names
    if unknown:
        raise ValueError(
            f"{kind.__name__}: unknown field(s) {sorted(unknown)}; known {sorted(names)}"
        )
    hints = typing.get_type_hints(kind)
    return kind(**{k: _coerce(kind.__name__, k, v, hints[k]) for k, v in values.items()})


def _coerce(owner: str, name: str, value, hint):
    """Convert ``value`` (possibly a string from ``--set``) to the field's type, or raise."""
    try:
        if hint is bool or hint == "bool":
            if isinstance(value, str):
                if value.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(value)
                return value.lower() in ("true", "1")
            return bool(value)
        if hint is int:
            if isinstance(value, float) and not value.is_integer():
                raise ValueError(value)
            if isinstance(value, str):
                return int(float(value)) if float(value).is_integer() else int(value)
            return int(value)
        if hint is float:
            return float(value)
        if hint is str:
            if not isinstance(value, str):
                raise ValueError(value)
            return value
        if typing.get_origin(hint) is dict:
            if not isinstance(value, Mapping):
                raise ValueError(value)
            return dict(value)
        if typing.get_origin(hint) is tuple:
            if isinstance(value, str):
                value = [v for v in value.replace("(", "").replace(")", "").split(",") if v.strip()]
            return tuple(int(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name}: cannot read {value!r} as {hint}") from None
    raise ValueError(f"{owner}.{name}: unsupported field type {hint}")


def _algorithm_choice(algo: str, overrides: Mapping[str, object]) -> str:
    """The algorithm name: ``algo``, unless an override sets ``algo`` (or ``algo.algo``)."""
    chosen = overrides.get("algo.algo", overrides.get("algo", algo))
    return str(chosen)


def resolve_config(env: str, algo: str = "vm3ac", overrides: Mapping[str, object] | None = None):
    """The run configuration for ``env`` and ``algo`` with ``field=value`` overrides.

    A paper short name (``cn3``, ``pp2``, ...) selects beta and dim(z) of
    Appendix E, as far as the algorithm has them: MADDPG takes neither,
    MAVEN beta only (D-141); any other environment name uses the dataclass
    defaults unless overridden.  Override keys are field names of the
    algorithm's configuration class or of TrainConfig (unique across both)
    or ``algo.<field>`` / ``train.<field>``.  Unknown names (including a
    field another algorithm has, e.g. ``z_dim`` for MADDPG), wrong types and
    out-of-range values raise ``ValueError``.
    """
    overrides = dict(overrides or {})
    algo = _algorithm_choice(algo, overrides)
    kind = config_class(algo)
    algo_names = {f.name for f in dataclasses.fields(kind)}
    train_names = {f.name for f in dataclasses.fields(TrainConfig)}
    preset = {k: v for k, v in PAPER_PRESETS.get(env, {}).items() if k in algo_names}  # D-141
    algo_values: dict[str, object] = {**preset, "algo": algo}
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
    return RunConfig(_build(kind, algo_values), _build(TrainConfig, train_values))
