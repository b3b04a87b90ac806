"""Configuration: one frozen dataclass per algorithm, the training loop's, the paper's presets.

A leaf of the package: nothing here imports the algorithms, so every module
may import its configuration from here.  ``AlgorithmConfig`` holds the
fields every algorithm has (gamma, lr, tau, batch size, hidden widths,
target update, dtype); ``VM3ACConfig`` (VM3-AC and its reductions, switches
of one code path), ``MADDPGConfig`` and ``MAVENConfig`` add their own.
``TrainConfig`` holds the training loop.  :func:`check_fields` is the one
validator of them all: every field has its declared type (integers are ints,
never floats), every float field is finite, and each class's choices and
ranges hold, so a bad value is a ``ValueError`` naming the field when the
configuration is built, never a NaN after warm-up.  :func:`build_config`
reads a configuration from field values (JSON values or the strings of
``--set``), integers exactly.

Every field documents its meaning, its paper symbol and the source of its
default: table:app1 (Appendix E, "Hyperparameters of all algorithms"), the
two tables of Appendix E (temperature beta, dim(z)), or a decision D-xx of
docs/decisions.md.  The algorithm registry, the run configuration and its
resolution from ``field=value`` overrides are in :mod:`vm3ac_ref.algorithms`.
"""

from __future__ import annotations

import dataclasses
import decimal
import functools
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import ClassVar

# VM3-AC and its reductions: the values of VM3ACConfig.algo (one code path, update.py).
VM3AC_ALGOS = ("vm3ac", "ma-sac", "ma-ac", "i-sac", "vm3ac-z0")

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

# D-175: training runs compute in float32; the dataclasses' default, float64,
# is the precision of gradient checks, golden traces and paper_checks.
TRAINING_DEFAULTS: dict[str, str] = {"dtype": "float32"}

DTYPES = ("float64", "float32")
TARGET_UPDATES = ("per_step", "per_episode")
LATENT_POLICIES = ("uniform", "learned")
EXEC_Z_MODES = ("zero", "shared_seed", "independent")
EVAL_ACTIONS = ("sample", "mean")
ENV_KWARG_TYPES = (bool, int, float, str, type(None))


# ------------------------------------------------------------- the validator
@functools.cache
def _field_types(kind: type) -> dict[str, object]:
    """``{field name: resolved type}`` of the dataclass ``kind``."""
    hints = typing.get_type_hints(kind)
    return {f.name: hints[f.name] for f in dataclasses.fields(kind)}


def _type_error(value, hint) -> str | None:
    """Why ``value`` is not a value of the field type ``hint`` (None if it is)."""
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            return f"expected a number, got {type(value).__name__} {value!r}"
        if not math.isfinite(value):
            return f"expected a finite number, got {value!r}"
    elif hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            return f"expected an int, got {type(value).__name__} {value!r}"
    elif hint is str:
        if not isinstance(value, str):
            return f"expected a str, got {type(value).__name__} {value!r}"
    elif typing.get_origin(hint) is tuple:
        if not isinstance(value, tuple) or any(
            isinstance(v, bool) or not isinstance(v, int) for v in value
        ):
            return f"expected a tuple of ints, got {value!r}"
    return None


def check_fields(
    obj,
    choices: Mapping[str, tuple] = (),
    positive: tuple[str, ...] = (),
    non_negative: tuple[str, ...] = (),
) -> None:
    """The one validator of every configuration; ValueError naming the first bad field.

    Every field must have its declared type (``float``: a finite number;
    ``int``: an int, not a bool or a float; ``str``; a tuple of ints), every
    field of ``choices`` one of its allowed values, the fields ``positive``
    > 0 and ``non_negative`` >= 0.
    """
    owner = type(obj).__name__
    for name, hint in _field_types(type(obj)).items():
        why = _type_error(getattr(obj, name), hint)
        if why is not None:
            raise ValueError(f"{owner}.{name}: {why}")
    for name, allowed in dict(choices).items():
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


# ------------------------------------------------------ the shared fields
@dataclass(frozen=True)
class AlgorithmConfig:
    """The fields every algorithm has, and their checks (table:app1 for every algorithm).

    A subclass gives ``algo`` its one default (or, for VM3ACConfig, its
    choices), adds its own fields and extends the class-level constraints
    ``CHOICES``, ``POSITIVE``, ``NON_NEGATIVE`` that :func:`check_fields`
    checks when an instance is built.

    Attributes
    ----------
    algo : str
        The algorithm's name (the registry of :mod:`vm3ac_ref.algorithms`
        dispatches on it).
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
    target_update : str
        ``per_step`` = Polyak after every gradient step (SAC, D-63) or
        ``per_episode`` (Algorithm 1's placement).
    dtype : str
        Floating type of parameters and computation: float64 (the default:
        gradient checks, golden traces, paper_checks) or float32 (what
        training runs resolve to, D-175).
    """

    algo: str
    gamma: float = 0.99
    lr: float = 3e-4
    tau: float = 0.005
    batch_size: int = 128
    hidden: tuple[int, ...] = (128, 128)
    target_update: str = "per_step"
    dtype: str = "float64"

    CHOICES: ClassVar[Mapping[str, tuple]] = {"target_update": TARGET_UPDATES, "dtype": DTYPES}
    POSITIVE: ClassVar[tuple[str, ...]] = ("lr", "batch_size")
    NON_NEGATIVE: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        check_fields(self, self.CHOICES, self.POSITIVE, self.NON_NEGATIVE)
        owner = type(self).__name__
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"{owner}.gamma: expected in [0, 1), got {self.gamma}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"{owner}.tau: expected in (0, 1], got {self.tau}")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(f"{owner}.hidden: expected positive widths, got {self.hidden}")


def _check_log_std_range(cfg) -> None:
    """ValueError unless ``log_std_min < log_std_max`` (D-05)."""
    if cfg.log_std_min >= cfg.log_std_max:
        raise ValueError(f"{type(cfg).__name__}: expected log_std_min < log_std_max")


# ------------------------------------------------------------------- VM3-AC
@dataclass(frozen=True)
class VM3ACConfig(AlgorithmConfig):
    """VM3-AC (Sec. 4, Appendix C) and its reductions, as switches of one code path.

    The shared fields (gamma, lr, tau, batch_size, hidden, target_update,
    dtype) are those of :class:`AlgorithmConfig`.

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
    sigma_q : float
        Constant std sigma of q_xi (Sec. 4); not given by the paper, D-06.
    mi_coef : str
        Coefficient c of the log-q terms: ``paper`` = beta/N (eq:practical_value);
        ``bound`` = beta/(N-1), the valid lower bound (erratum E1, D-61).
    entropy_estimator : str
        ``conditional``: log pi(a | o, z) with the generating z (L = 1, the
        paper, derivations 1.5 item 1); ``nce``: log (1/L) sum_l pi(a | o, z^l) with
        z^1 the generating z (a lower bound for every L, D-62).
    n_latent_samples : int
        L of eq:monte_policy for the ``nce`` estimator; 1 = the paper.
    actor_q : str
        Critic in eq:loss_actor_va: ``q1`` = Q^{i,1} (the paper) or ``min``.
    log_std_min, log_std_max : float
        Range of the policy's log-std (D-05).
    """

    algo: str = "vm3ac"
    beta: float = 0.1
    z_dim: int = 8
    sigma_q: float = 1.0
    mi_coef: str = "paper"
    entropy_estimator: str = "conditional"
    n_latent_samples: int = 1
    actor_q: str = "q1"
    log_std_min: float = -5.0
    log_std_max: float = 2.0

    CHOICES: ClassVar[Mapping[str, tuple]] = {
        "algo": VM3AC_ALGOS,
        "mi_coef": ("paper", "bound"),
        "entropy_estimator": ("conditional", "nce"),
        "actor_q": ("q1", "min"),
        **AlgorithmConfig.CHOICES,
    }
    POSITIVE: ClassVar[tuple[str, ...]] = (*AlgorithmConfig.POSITIVE, "sigma_q", "n_latent_samples")
    NON_NEGATIVE: ClassVar[tuple[str, ...]] = ("beta", "z_dim")

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_log_std_range(self)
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
        """c of derivations 1.4 item 4: beta/N (paper) or beta/(N-1) (bound); 0 without MI."""
        if not self.uses_mi:
            return 0.0
        if self.mi_coef == "bound":
            if n_agents < 2:
                raise ValueError("mi_coef='bound' needs at least 2 agents")
            return self.beta / (n_agents - 1)
        return self.beta / n_agents


# -------------------------------------------------------------------- MADDPG
@dataclass(frozen=True)
class MADDPGConfig(AlgorithmConfig):
    """MADDPG hyper-parameters (table:app1 column "MADDPG"; D-110..D-117).

    The shared fields are those of :class:`AlgorithmConfig`; ``target_update
    = "per_episode"`` leaves the targets to ``maddpg.polyak_targets`` (D-115).

    Attributes
    ----------
    algo : str
        Always ``"maddpg"``.
    explore_sigma : float
        Std of the Gaussian exploration noise added to ``mu^i(o^i)`` during
        collection, before clipping to [-1, 1]; 0.1 (D-111).
    policy_reg : float
        Weight of the penalty ``mean(pre^2)`` on the policy's pre-tanh output
        in the actor loss; 0 (the original code's 1e-3 acts on Gumbel-softmax
        logits of discrete actions, D-114).
    """

    algo: str = "maddpg"
    explore_sigma: float = 0.1
    policy_reg: float = 0.0

    CHOICES: ClassVar[Mapping[str, tuple]] = {"algo": ("maddpg",), **AlgorithmConfig.CHOICES}
    NON_NEGATIVE: ClassVar[tuple[str, ...]] = ("explore_sigma", "policy_reg")

    @property
    def latent_dim(self) -> int:
        """dim(z): MADDPG has no latent (policy_act takes ``z (B, 0)``)."""
        return 0


# --------------------------------------------------------------------- MAVEN
@dataclass(frozen=True)
class MAVENConfig(AlgorithmConfig):
    """Continuous-action MAVEN hyper-parameters (Appendix F; D-118..D-129).

    The shared fields are those of :class:`AlgorithmConfig` (table:app1
    values, as for every algorithm).

    Attributes
    ----------
    algo : str
        Always ``"maven"``.
    beta : float
        Temperature beta of the soft critics and the actor; the MA-SAC value of
        the Appendix E table (0.1 = cn3, D-120).
    n_categories : int
        K, the number of values of the categorical latent; 2 (MAVEN's
        ``noise_dim: 2`` in its noisemix configs, D-118).
    mi_weight : float
        lambda_MI, the weight of the discriminator's cross-entropy in the
        actor objective; 1.0 (MAVEN's ``mi_loss: 1``, D-121).
    latent_policy : str
        ``uniform`` (MAVEN's default ``noise_bandit: False``) or ``learned``
        (p_omega(z | x_0), REINFORCE per episode, D-119).
    latent_entropy : float
        eta, the weight of the exact entropy of p_omega in its loss; 0.001
        (MAVEN's ``entropy_scaling``, D-119).
    log_std_min, log_std_max : float
        Range of the policy's log-std (D-05).
    """

    algo: str = "maven"
    beta: float = 0.1
    n_categories: int = 2
    mi_weight: float = 1.0
    latent_policy: str = "uniform"
    latent_entropy: float = 0.001
    log_std_min: float = -5.0
    log_std_max: float = 2.0

    CHOICES: ClassVar[Mapping[str, tuple]] = {
        "algo": ("maven",),
        "latent_policy": LATENT_POLICIES,
        **AlgorithmConfig.CHOICES,
    }
    NON_NEGATIVE: ClassVar[tuple[str, ...]] = ("beta", "mi_weight", "latent_entropy")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_categories < 2:
            raise ValueError(
                f"MAVENConfig.n_categories: expected an int >= 2, got {self.n_categories!r}"
            )
        _check_log_std_range(self)

    @property
    def latent_dim(self) -> int:
        """Width of the latent input of every network: K (the one-hot of z)."""
        return self.n_categories

    @property
    def temperature(self) -> float:
        """beta of the soft critics and the actor."""
        return self.beta


# ------------------------------------------------------------ training loop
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
        Environment steps between checkpoints; a run also writes one at step 0
        and one at the end (0 = only those, D-181).
    blas_threads : int
        BLAS threads during training (threadpoolctl); 1 by default (design.md).
        Part of the run's identity: the thread count changes the order of
        floating-point sums, so with 2x128 networks 2 threads give different
        (valid) numbers than 1; a resume refuses a config.json whose value
        differs from the checkpoint's (D-182).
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
        check_fields(
            self,
            {"exec_z": EXEC_Z_MODES, "eval_action": EVAL_ACTIONS},
            positive=(
                "total_steps",
                "buffer_size",
                "update_every",
                "updates_per_block",
                "eval_every",
                "eval_episodes",
                "blas_threads",
            ),
            non_negative=("warmup_steps", "checkpoint_every", "seed", "eval_seed"),
        )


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


# ------------------------------------------------------- reading field values
def build_config(kind: type, values: Mapping[str, object]):
    """A ``kind`` configuration from field values: JSON values or the strings of ``--set``.

    Unknown field names and values that cannot be read as the field's type
    raise ``ValueError`` naming them; the class then validates the values.
    Integers are read exactly (``"9007199254740993"`` stays that int, never
    a float on the way).
    """
    names = {f.name for f in dataclasses.fields(kind)}
    unknown = set(values) - names
    if unknown:
        raise ValueError(
            f"{kind.__name__}: unknown field(s) {sorted(unknown)}; known {sorted(names)}"
        )
    hints = _field_types(kind)
    return kind(**{k: _read(kind.__name__, k, v, hints[k]) for k, v in values.items()})


def _read_int(value) -> int:
    """``value`` (an int, an integral float, or a decimal string like ``"2e5"``) as an exact int."""
    if isinstance(value, bool):
        raise ValueError(value)
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        if not value.is_integer():
            raise ValueError(value)
        return int(value)
    if isinstance(value, str):
        exact = decimal.Decimal(value.strip())  # raises decimal.InvalidOperation if not a number
        if not exact.is_finite() or exact != exact.to_integral_value():
            raise ValueError(value)
        return int(exact)
    raise ValueError(value)


def _read(owner: str, name: str, value, hint):
    """Convert ``value`` (possibly a string from ``--set``) to the field's type, or raise."""
    try:
        if hint is int:
            return _read_int(value)
        if hint is float:
            if isinstance(value, bool):
                raise ValueError(value)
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
            return tuple(_read_int(v) for v in value)
    except (TypeError, ValueError, ArithmeticError):
        raise ValueError(f"{owner}.{name}: cannot read {value!r} as {hint}") from None
    raise ValueError(f"{owner}.{name}: unsupported field type {hint}")
