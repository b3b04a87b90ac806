"""A training run as data: its state, the episode in progress, and their files.

A :class:`Run` is everything a training run holds (networks and Adam
moments, replay buffer, generators, counters, evaluation rows, the episode
in progress); a checkpoint is exactly a Run serialized
(:func:`run_to_arrays`, :func:`run_from_arrays`), so resuming continues
bitwise as if never stopped (D-95, D-147).  The files of a run directory:

* ``config.json``: the resolved RunConfig, the seed and the package version
  (:func:`write_config`), small and separate from the checkpoint;
* ``evals.csv``: one row per evaluation (``EVAL_HEADER``, D-97, D-173);
* ``checkpoint.npz``: the Run (format ``CHECKPOINT_FORMAT``), arrays plus
  JSON metadata, never pickled (D-90).

The environment of a run is named by ``TrainConfig.env`` and built with
its ``env_kwargs`` (D-174) by :func:`default_env_factory`.  The loop that
advances a Run is :mod:`vm3ac_ref.train`; where its random numbers come
from is :mod:`vm3ac_ref.seeding`.
"""

from __future__ import annotations

import ast
import dataclasses
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import vm3ac_ref
from vm3ac_ref import rundir
from vm3ac_ref.algorithms import Algorithm, RunConfig, algorithm_for, resolve_config
from vm3ac_ref.batch import Dims
from vm3ac_ref.buffer import ReplayBuffer
from vm3ac_ref.envs.registry import coordination_spec, env_names, make_array_env
from vm3ac_ref.evaluate import coordination_columns
from vm3ac_ref.io import (
    from_json_array,
    json_array,
    read_csv,
    read_npz,
    write_csv,
    write_json,
    write_npz,
)
from vm3ac_ref.seeding import (
    GENERATOR_STREAMS,
    generator_from_state,
    stream_generators,
    stream_seed,
)
from vm3ac_ref.update import TrainState

LOSS_KEYS = ("loss_v", "loss_q", "loss_actor", "entropy", "log_q")
# return_mean/return_std: the configured eval_action; then each action explicitly (D-173).
EVAL_COLUMNS = {"mean": "mean_action", "sample": "sampled"}  # eval_action -> column prefix
EVAL_RETURNS = tuple(f"{c}_return_{m}" for c in EVAL_COLUMNS.values() for m in ("mean", "std"))
EVAL_HEADER = ("step", "wall_time", "return_mean", "return_std", *EVAL_RETURNS, *LOSS_KEYS)


def eval_header(config: RunConfig) -> tuple[str, ...]:
    """The evals.csv header of a run: ``EVAL_HEADER``, then a coordination game's columns.

    A game of :mod:`vm3ac_ref.envs.coordination` (named in the registry, with
    the run's ``env_kwargs``) adds the measured coordination of
    :func:`vm3ac_ref.evaluate.coordination_columns` (D-280); every other
    environment has ``EVAL_HEADER`` alone.  Only registry names are looked
    at: a ``module:attr`` environment is never imported for a header (D-183).
    """
    return env_eval_header(config.train.env, config.train.env_kwargs)


def env_eval_header(env: str, env_kwargs: Mapping | None = None) -> tuple[str, ...]:
    """:func:`eval_header` from a run's ``train.env`` and ``train.env_kwargs`` alone."""
    known = isinstance(env, str) and env in env_names()
    spec = coordination_spec(env, **dict(env_kwargs or {})) if known else None
    return EVAL_HEADER if spec is None else (*EVAL_HEADER, *coordination_columns(spec))


CHECKPOINT = "checkpoint.npz"
CONFIG = "config.json"
EVALS = "evals.csv"
# 2: the buffer's episode latent, the episode's x_0, latent and return (D-143, D-147).
# 3: evaluation rows with both actions' returns (D-173).
CHECKPOINT_FORMAT = 3

EnvFactory = Callable[[RunConfig], object]


def make_env(name: str, env_kwargs: Mapping[str, object] | None = None):
    """``make_array_env(name, **env_kwargs)``; arguments the constructor refuses are a ValueError.

    A ``TypeError`` or ``ValueError`` raised while building the environment
    with ``--env-set`` arguments (``bogus=1``: an unexpected keyword;
    ``n_agents=2.5``: a float where an integer is needed) becomes one
    ValueError naming the environment and every argument (D-206).  Without
    arguments nothing is translated: such an error is a defect, not input.
    """
    kwargs = dict(env_kwargs or {})
    try:
        return make_array_env(name, **kwargs)
    except (TypeError, ValueError) as e:
        if not kwargs:
            raise
        given = " ".join(f"{k}={v!r}" for k, v in kwargs.items())
        why = " ".join(str(e).split()) or type(e).__name__
        raise ValueError(
            f"environment {name!r} refused the arguments --env-set {given} "
            f"({type(e).__name__}: {why}); expected arguments its constructor accepts"
        ) from None


def default_env_factory(config: RunConfig):
    """``make_env(config.train.env, config.train.env_kwargs)`` (registry, D-174, D-206)."""
    return make_env(config.train.env, config.train.env_kwargs)


def parse_env_sets(pairs: list[str] | None) -> dict[str, bool | int | float | str | None]:
    """``--env-set`` pairs -> constructor keyword arguments (D-174).

    ``["continuous_actions=True", "N=3", "mode=fast"]`` ->
    ``{"continuous_actions": True, "N": 3, "mode": "fast"}``: a value is read
    as a Python literal (``ast.literal_eval``) when it is a bool, int,
    float or None literal, else kept as the string itself.  A name given
    twice is an error: one of the values would silently win (D-204).
    """
    out: dict[str, bool | int | float | str | None] = {}
    for pair in pairs or []:
        key, sep, text = pair.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise ValueError(f"--env-set {pair!r}: expected name=value with an identifier name")
        try:
            value = ast.literal_eval(text.strip())
        except (ValueError, SyntaxError):
            value = text.strip()
        if not isinstance(value, bool | int | float | str | None):
            raise ValueError(
                f"--env-set {pair!r}: expected a bool, int, float, str or None value, "
                f"got {type(value).__name__}"
            )
        if key in out:
            raise ValueError(
                f"--env-set {pair!r}: {key} is given twice ({key}={out[key]!r} before); "
                "give each argument once"
            )
        out[key] = value
    return out


# The fields that ``vm3ac train`` also takes as a flag: field -> (scope, flag).
FLAG_FIELDS = {
    "env": ("train", "--env"),
    "algo": ("algo", "--algo"),
    "total_steps": ("train", "--steps"),
    "seed": ("train", "--seed"),
}
# The scopes a --set name may carry (algorithms.resolve_config).
SET_SCOPES = ("", "algo", "train")


def field_name(key: str) -> str:
    """The field a ``--set`` name means: ``"algo.lr"`` and ``"lr"`` -> ``"lr"`` (D-204).

    Field names are unique across an algorithm's config and TrainConfig
    (``resolve_config``), so the name without its scope is the field; a key
    with another scope is left whole (``resolve_config`` refuses it).
    """
    scope, _, name = key.strip().rpartition(".")
    return name if scope in SET_SCOPES else key.strip()


def parse_sets(
    pairs: list[str] | None, flags: Mapping[str, object] | None = None
) -> dict[str, str]:
    """``["a=1", "b=x,y"]`` -> ``{"a": "1", "b": "x,y"}``, each field given once (D-204).

    A field given twice, under one name or two (``lr=0.1 algo.lr=0.2``), is
    refused: one of the values would silently win.  ``flags`` holds the
    values of the flags of :data:`FLAG_FIELDS` by field name (None: not
    given); a pair that sets one of those fields (bare or with its scope,
    e.g. ``seed`` or ``train.seed``) while its flag is given is refused too.
    """
    out: dict[str, str] = {}
    seen: dict[str, str] = {}  # field -> the pair that set it
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set {pair!r}: expected field=value")
        name = field_name(key)
        if name in FLAG_FIELDS and (flags or {}).get(name) is not None:
            flag = FLAG_FIELDS[name][1]
            raise ValueError(
                f"--set {pair!r} conflicts with {flag} {flags[name]}: give {name} once, "
                f"with {flag} or with --set"
            )
        if name in seen:
            raise ValueError(
                f"--set {pair!r}: the field {name} is given twice ({seen[name]!r} before); "
                "give each field once"
            )
        seen[name] = pair.strip()
        out[key.strip()] = value.strip()
    return out


def run_config_from_args(
    env: str,
    algo: str | None,
    sets: list[str] | None = None,
    env_sets: list[str] | None = None,
    total_steps: int | None = None,
    seed: int | None = None,
) -> RunConfig:
    """What ``vm3ac train --env --algo --steps --seed --set ... --env-set ...`` trains.

    The one resolution of a new run's words, used by ``vm3ac train`` and by
    ``vm3ac sweep`` for every run it plans (D-203): ``--set`` pairs
    (:func:`parse_sets`, one name per field, none that a given flag sets),
    ``--env-set`` pairs (:func:`parse_env_sets`), ``resolve_config(...,
    training=True)`` (float32, D-175) and the environment's name
    (:func:`check_env_name`).  ``algo`` None is ``vm3ac``.
    """
    flags = {"env": env, "algo": algo, "total_steps": total_steps, "seed": seed}
    overrides: dict[str, object] = parse_sets(sets, flags)
    overrides |= {k: v for k, v in (("total_steps", total_steps), ("seed", seed)) if v is not None}
    if env_sets:
        overrides["env_kwargs"] = parse_env_sets(env_sets)  # D-174
    config = resolve_config(env, algo or "vm3ac", overrides, training=True)  # D-175
    check_env_name(config.train.env)
    return config


def check_env_name(name: str) -> None:
    """Raise ValueError unless ``name`` can name an environment of the registry.

    Registered and short names are checked here; a ``"module:attr"`` factory
    or a PettingZoo id is checked when it is built, still before any output.
    """
    names = tuple(env_names())
    if name not in names and ":" not in name and "/" not in name:
        raise ValueError(
            f"TrainConfig.env: unknown environment {name!r}; expected one of {names}, "
            "a 'module:attr' ParallelEnv factory or a PettingZoo registry id"
        )


def env_dims(env) -> Dims:
    """N, O, A, X of an ArrayEnv."""
    return Dims(
        n_agents=int(env.n_agents),
        obs_dim=int(env.obs_dim),
        act_dim=int(env.act_dim),
        x_dim=int(env.x_dim),
    )


# ---------------------------------------------------------------------- run state
@dataclass
class Episode:
    """The episode in progress (D-95, D-147).

    Attributes
    ----------
    seed : int
        Its reset seed.
    obs, x : ndarray
        ``o_t (N, O)`` and ``x_t (X,)``, the current observations and input.
    x0 : ndarray
        ``x_0 (X,)`` in the run's dtype, the episode's first centralized input.
    latent : int
        Its latent k (``NO_LATENT`` for algorithms without one).
    ret : ndarray
        ``(N,)`` each agent's undiscounted return so far (float64).
    actions : list of ndarray
        The actions ``(N, A)`` taken so far (replayed on resume).
    """

    seed: int
    obs: np.ndarray
    x: np.ndarray
    x0: np.ndarray
    latent: int
    ret: np.ndarray
    actions: list[np.ndarray] = field(default_factory=list)


@dataclass
class Run:
    """Everything a training run holds; a checkpoint is exactly this, serialized."""

    config: RunConfig
    dims: Dims
    state: TrainState
    buffer: ReplayBuffer
    rngs: dict[str, np.random.Generator]
    step: int = 0
    episodes: int = 0
    episode: Episode | None = None
    loss_sums: np.ndarray = field(default_factory=lambda: np.zeros(len(LOSS_KEYS)))
    loss_count: int = 0
    evals: list[list[float]] = field(default_factory=list)
    wall_before: float = 0.0
    started: float = field(default_factory=time.monotonic)
    checkpoint_step: int | None = None

    @property
    def wall_time(self) -> float:
        """Seconds of training so far, over every session of the run."""
        return self.wall_before + (time.monotonic() - self.started)

    @property
    def alg(self) -> Algorithm:
        """The run's algorithm: its module's functions and loop hooks (D-140)."""
        return algorithm_for(self.config.algo)


def new_run(config: RunConfig, dims: Dims) -> Run:
    """A fresh run: networks from the init stream, an empty buffer, generators at their seeds."""
    seed = config.train.seed
    init = algorithm_for(config.algo).init_state
    state = init(np.random.default_rng(stream_seed(seed, "init")), dims, config.algo)
    buffer = ReplayBuffer(config.train.buffer_size, dims, config.algo.dtype)
    rngs = stream_generators(seed)  # D-94
    return Run(config=config, dims=dims, state=state, buffer=buffer, rngs=rngs)


# ------------------------------------------------------------------ checkpoints
def run_to_arrays(run: Run) -> dict[str, np.ndarray]:
    """The checkpoint of ``run``: every array, plus JSON metadata in ``meta``."""
    arrays = {f"state/{k}": v for k, v in run.alg.state_to_arrays(run.state).items()}
    arrays |= {f"buffer/{k}": v for k, v in run.buffer.to_arrays().items()}
    ep = run.episode
    if ep is not None:
        N, A = run.dims.n_agents, run.dims.act_dim
        acts = np.stack(ep.actions) if ep.actions else np.zeros((0, N, A))  # (T, N, A)
        arrays |= {"episode/actions": acts, "episode/obs": ep.obs, "episode/x": ep.x}
        arrays |= {"episode/x0": ep.x0, "episode/return": ep.ret}  # D-147
    width = len(eval_header(run.config))  # D-280
    arrays["evals"] = np.array(run.evals, dtype=np.float64).reshape(-1, width)
    arrays["loss_sums"] = run.loss_sums.copy()
    meta = {
        "format": CHECKPOINT_FORMAT,
        "version": vm3ac_ref.__version__,
        "config": run.config.to_dict(),
        "dims": [run.dims.n_agents, run.dims.obs_dim, run.dims.act_dim, run.dims.x_dim],
        "step": run.step,
        "episodes": run.episodes,
        "loss_count": run.loss_count,
        "wall_time": run.wall_time,
        "episode": None if ep is None else {"seed": ep.seed, "latent": ep.latent},
        "rngs": {k: g.bit_generator.state for k, g in run.rngs.items()},
    }
    arrays["meta"] = json_array(meta)
    return arrays


def save_checkpoint(run: Run, out: Path) -> None:
    """Write ``checkpoint.npz`` atomically (io.write_npz)."""
    write_npz(out / CHECKPOINT, run_to_arrays(run))
    run.checkpoint_step = run.step


def replay_episode(run: Run, env, arrays: dict, meta: dict) -> None:
    """Rebuild the environment state of the episode in progress by replaying its actions (D-95).

    Its latent, ``x_0`` and return so far are the saved ones (D-147); the
    replay must reproduce ``x_0``, the last observations and ``x``.
    """
    if meta["episode"] is None:
        run.episode = None
        return
    seed, actions = int(meta["episode"]["seed"]), arrays["episode/actions"]  # (T, N, A)
    obs, x = env.reset(seed=seed)
    x0 = np.asarray(x, dtype=run.config.algo.dtype)  # (X,)
    for a in actions:  # D-95: the environment is deterministic given its reset seed
        res = env.step(a)
        obs, x = res.obs, res.x
    same = np.array_equal(x0, arrays["episode/x0"]) and np.array_equal(obs, arrays["episode/obs"])
    if not (same and np.array_equal(x, arrays["episode/x"])):
        raise RuntimeError(
            f"resume: replaying the current episode (reset seed {seed}, {len(actions)} actions) "
            "did not reproduce the saved observations; the environment is not deterministic "
            "given its seed, so this run cannot be resumed exactly"
        )
    latent, ret = int(meta["episode"]["latent"]), np.array(arrays["episode/return"])  # (N,)
    run.episode = Episode(seed, np.asarray(obs), np.asarray(x), x0, latent, ret, list(actions))


def _prefixed(arrays: dict, prefix: str) -> dict[str, np.ndarray]:
    """The entries ``prefix/<name>`` of ``arrays``, keyed by ``<name>``."""
    head = prefix + "/"
    return {k[len(head) :]: v for k, v in arrays.items() if k.startswith(head)}


def run_from_arrays(arrays: dict, config: RunConfig, env) -> Run:
    """Inverse of :func:`run_to_arrays`, with the environment brought to the saved step."""
    meta = from_json_array(arrays["meta"])
    if meta["format"] != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint format {meta['format']}, expected {CHECKPOINT_FORMAT}")
    dims = env_dims(env)
    if list(meta["dims"]) != [dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim]:
        raise ValueError(f"checkpoint dims {meta['dims']} differ from the environment's {dims}")
    rngs = meta["rngs"]
    if not isinstance(rngs, dict) or sorted(rngs) != sorted(GENERATOR_STREAMS):
        raise ValueError(f"checkpoint rngs: expected the streams {GENERATOR_STREAMS}")
    run = Run(
        config=config,
        dims=dims,
        state=algorithm_for(config.algo).state_from_arrays(
            _prefixed(arrays, "state"), dims, config.algo
        ),
        buffer=ReplayBuffer.from_arrays(_prefixed(arrays, "buffer"), dims, config.algo.dtype),
        rngs={k: generator_from_state(v, f"checkpoint rngs[{k!r}]") for k, v in rngs.items()},
        step=_counter(meta, "step"),
        episodes=_counter(meta, "episodes"),
        loss_sums=np.array(arrays["loss_sums"], dtype=np.float64),
        loss_count=_counter(meta, "loss_count"),
        evals=[list(r) for r in arrays["evals"].tolist()],
        wall_before=float(meta["wall_time"]),
    )
    check_counters(run, meta, arrays)  # D-193
    replay_episode(run, env, arrays, meta)
    run.checkpoint_step = run.step
    return run


def _counter(meta: dict, name: str) -> int:
    """``meta[name]`` as an int >= 0, or ValueError naming it."""
    v = meta.get(name)
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise ValueError(f"checkpoint {name}: expected an int >= 0, got {v!r}")
    return v


def updates_by(step: int, t) -> int:
    """Gradient steps the schedule of TrainConfig ``t`` takes in ``step`` environment steps.

    One block of ``updates_per_block`` after every step ``s >= max(warmup_steps,
    1)`` with ``s % update_every == 0`` (D-64, ``train.updates_due``).
    """
    first, every = max(t.warmup_steps, 1), t.update_every
    blocks = max(step // every - (first - 1) // every, 0)
    return blocks * t.updates_per_block


def check_counters(run: Run, meta: dict, arrays: dict) -> None:
    """ValueError unless the checkpoint's counters agree with the buffer and each other (D-193).

    With ``step`` environment steps taken: the buffer holds ``min(step,
    capacity)`` transitions (capacity ``buffer_size``) and its next slot is
    ``step % capacity``; ``n_updates`` is what the schedule gives; the
    evaluation rows are at steps ``0, eval_every, 2 eval_every, ...`` up to
    ``step`` (none yet at step 0); ``loss_count`` counts the gradient steps
    since the last row; at most ``step`` episodes ended, and the episode in
    progress has taken between 1 and ``step`` actions.
    """
    t, buf = run.config.train, run.buffer
    step, episodes = _counter(meta, "step"), _counter(meta, "episodes")
    loss_count = _counter(meta, "loss_count")
    wrong = []
    if buf.capacity != t.buffer_size:
        wrong.append(f"buffer capacity {buf.capacity}, but buffer_size is {t.buffer_size}")
    if (buf.size, buf.ptr) != (min(step, buf.capacity), step % buf.capacity):
        wrong.append(f"buffer size {buf.size} and next slot {buf.ptr} after {step} steps")
    if episodes > step:
        wrong.append(f"{episodes} episodes in {step} steps")
    if run.state.n_updates != updates_by(step, t):
        wrong.append(
            f"{run.state.n_updates} gradient steps, the schedule gives {updates_by(step, t)}"
        )
    rows = [r[0] for r in run.evals]
    expected = list(range(0, step + 1, t.eval_every))
    if rows != expected and not (step == 0 and not rows):
        wrong.append(f"evaluation rows at steps {rows[:4]}..., expected {expected[:4]}...")
    elif loss_count != run.state.n_updates - updates_by(int(rows[-1]) if rows else 0, t):
        wrong.append(f"loss_count {loss_count} since the last evaluation row")
    if meta.get("episode") is not None and not 1 <= len(arrays["episode/actions"]) <= step:
        wrong.append(f"an episode in progress with {len(arrays['episode/actions'])} actions")
    if not np.isfinite(run.wall_before) or run.wall_before < 0:
        wrong.append(f"wall_time {run.wall_before}")
    if wrong:
        raise ValueError(f"checkpoint counters disagree (step {step}): " + "; ".join(wrong))


def read_checkpoint(out_dir) -> tuple[dict[str, np.ndarray], RunConfig]:
    """The arrays of ``out_dir/checkpoint.npz`` and the RunConfig saved in them."""
    out = Path(out_dir)
    if not (out / CHECKPOINT).is_file():
        raise ValueError(rundir.no_checkpoint_message(out))
    arrays, meta = rundir.read_checkpoint_file(out / CHECKPOINT, read_npz)  # D-184
    try:
        return arrays, RunConfig.from_dict(meta["config"])
    except ValueError as e:
        raise ValueError(f"{out / CHECKPOINT}: its configuration is invalid ({e})") from None


def with_total_steps(config: RunConfig, total_steps: int | None) -> RunConfig:
    """``config`` with ``total_steps`` replaced (validated), or unchanged for ``None``."""
    if total_steps is None:
        return config
    if isinstance(total_steps, bool) or not isinstance(total_steps, int | np.integer):
        raise ValueError(f"total_steps: expected an int, got {total_steps!r}")
    train_cfg = dataclasses.replace(config.train, total_steps=int(total_steps))  # D-98
    return RunConfig(config.algo, train_cfg)


def write_config(run: Run, out: Path) -> None:
    """``config.json``: the resolved RunConfig, the seed and the package version."""
    doc = run.config.to_dict()
    doc |= {"seed": run.config.train.seed, "version": vm3ac_ref.__version__}
    write_json(out / CONFIG, doc)


def write_evals(run: Run, out: Path) -> None:
    """``evals.csv``: every evaluation row of ``run`` (:func:`eval_header`), the file's one writer.

    Called after each evaluation and at the start of every session, so a
    start or a resume replaces whatever ``evals.csv`` a killed run left with
    the checkpoint's rows (D-202).  The step is written as an integer.
    """
    write_csv(out / EVALS, eval_header(run.config), [[int(r[0]), *r[1:]] for r in run.evals])


def evals_disagreement(
    out: Path, rows: np.ndarray, header: tuple[str, ...] = EVAL_HEADER
) -> str | None:
    """Why ``out/evals.csv`` is not exactly the rows ``(R, C)`` of a checkpoint, or None.

    ``header`` is the run's :func:`eval_header` (a coordination game's is longer).

    What :func:`write_evals` writes from those rows reads back bitwise
    (io.write_csv), so anything else (no file, another header, a row more or
    less, a different value; NaN equals NaN) is a disagreement (D-200).
    """
    path = out / EVALS
    try:
        found, values = read_csv(path)
    except FileNotFoundError:
        return f"{path} is missing"
    except (OSError, ValueError) as e:  # unreadable, a short row, a non-number
        return f"{path} is unreadable ({' '.join(str(e).split())})"
    if tuple(found) != tuple(header):
        return f"{path} has another header than {tuple(header)}"
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, len(header))  # (R, C)
    if values.shape != rows.shape or not np.array_equal(values, rows, equal_nan=True):
        return f"{path} ({len(values)} rows) differs from the checkpoint's {len(rows)} rows"
    return None


# ----------------------------------------------------------- saved policies
@dataclass(frozen=True)
class SavedPolicy:
    """The policies of a checkpoint, for evaluation (no environment replay needed)."""

    config: RunConfig
    dims: Dims
    state: TrainState
    step: int
    n_evals: int


def load_policy(out_dir) -> SavedPolicy:
    """Read ``out_dir/checkpoint.npz`` into a :class:`SavedPolicy`."""
    arrays, config = read_checkpoint(out_dir)
    meta = from_json_array(arrays["meta"])
    dims = Dims(*(int(d) for d in meta["dims"]))
    state = algorithm_for(config.algo).state_from_arrays(
        _prefixed(arrays, "state"), dims, config.algo
    )
    return SavedPolicy(config, dims, state, int(meta["step"]), int(arrays["evals"].shape[0]))
