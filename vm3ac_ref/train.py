"""The training loop of Algorithm 1 (Appendix C), checkpoints and exact resume.

Per environment step (decision D-64 for the schedule):

1. at an episode start, ``env.reset(seed)`` with the seed drawn from the
   environment stream, then the episode latent ``k`` (``episode_latent``:
   none for VM3-AC and MADDPG, MAVEN's categorical z from the latent stream);
2. the action: uniform on [-1, 1] during the first ``warmup_steps`` steps,
   then ``a^i_t ~ pi^i(. | o^i_t, z_t)`` with the step's shared latent
   ``z_t`` (``step_latent``: one fresh ``z_t ~ N(0, I)`` per step, L = 1,
   Algorithm 1; MAVEN: ``onehot(k)``) and the exploration stream's ``eps``;
3. the transition ``(x, o, a, r, x', o', terminated, truncated, k)`` is stored;
4. after ``warmup_steps`` steps, every ``update_every`` steps,
   ``updates_per_block`` gradient steps (``update_step``, whose Polyak
   update runs per step when ``target_update = "per_step"``);
5. at an episode end, ``polyak_targets`` when ``target_update = "per_episode"``
   (Algorithm 1's placement, D-96), then ``on_episode_end`` (MAVEN's
   learned latent policy, D-144);
6. at step 0 and every ``eval_every`` steps, decentralized execution
   (:mod:`vm3ac_ref.evaluate`) from the run's fixed evaluation starts
   (``eval_seed``, D-173), with the mean action and the sampled action;
   every ``checkpoint_every`` steps and at the end, a checkpoint.

The algorithm (``config.algo.algo``) is a record of
:mod:`vm3ac_ref.algorithms`: its module's ``init_state``, ``sample_noise``,
``update_step``, ``polyak_targets``, ``policy_act``, checkpoint functions
and the hooks named above, so the loop is the same for every algorithm
(D-140).

Randomness (design.md): one root seed; the streams of ``STREAMS`` are its
``SeedSequence`` children, one per consumer, so changing how one consumer
draws never shifts another's numbers (D-94).  A checkpoint holds every
generator's state, the networks and Adam moments, the replay buffer, the
counters and the current episode's reset seed, first input x_0, latent,
return so far and actions: resuming replays that episode's actions from its
reset (the environments are deterministic given the seed; the replay checks
it) and then continues bitwise as if never stopped (D-95, D-147).  A
non-finite observation, reward or loss stops training with a
``FloatingPointError`` naming the quantity, the step and the agent; the last
checkpoint written before it is left as it was.
"""

from __future__ import annotations

import ast
import ctypes
import dataclasses
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

import vm3ac_ref
from vm3ac_ref.algorithms import Algorithm, RunConfig, algorithm_for
from vm3ac_ref.batch import Dims
from vm3ac_ref.buffer import ReplayBuffer
from vm3ac_ref.envs.registry import env_names, make_array_env
from vm3ac_ref.evaluate import (
    ENV_SEED_HIGH,
    EVAL_ACTIONS,
    EvalResult,
    child_seed,
    evaluate_actions,
    execution_seeds,
    raise_if_nonfinite,
)
from vm3ac_ref.io import (
    from_json_array,
    json_array,
    read_npz,
    write_csv,
    write_json,
    write_npz,
)
from vm3ac_ref.update import TrainState

# D-94: the root seed's SeedSequence children, by index.  New consumers are
# appended, never inserted, so existing streams keep their numbers.
STREAMS = ("env", "explore", "latent", "replay", "init", "eval", "update")
# The streams that are live generators during training (init is used once,
# eval is a pure function of the evaluation number, D-93).
GENERATOR_STREAMS = ("env", "explore", "latent", "replay", "update")
LOSS_KEYS = ("loss_v", "loss_q", "loss_actor", "entropy", "log_q")
# return_mean/return_std: the configured eval_action; then each action explicitly (D-173).
EVAL_COLUMNS = {"mean": "mean_action", "sample": "sampled"}  # eval_action -> column prefix
EVAL_RETURNS = tuple(f"{c}_return_{m}" for c in EVAL_COLUMNS.values() for m in ("mean", "std"))
EVAL_HEADER = ("step", "wall_time", "return_mean", "return_std", *EVAL_RETURNS, *LOSS_KEYS)
CHECKPOINT = "checkpoint.npz"
CONFIG = "config.json"
EVALS = "evals.csv"
# 2: the buffer's episode latent, the episode's x_0, latent and return (D-143, D-147).
# 3: evaluation rows with both actions' returns (D-173).
CHECKPOINT_FORMAT = 3
# Minimum seconds between two progress lines on stderr.
PROGRESS_INTERVAL = 5.0
# D-152: opt-in allocator tuning; glibc's mallopt options (malloc.h) and values.
TUNE_MALLOC_ENV = "VM3AC_TUNE_MALLOC"
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
MALLOC_KEEP = 2**30  # bytes: no trimming, no mmap below 1 GiB (a step's arrays are a few MiB)
MALLOC_TOP_PAD = 2**26  # bytes grown at once when the heap must grow

EnvFactory = Callable[[RunConfig], object]


def stream_seed(seed: int, name: str) -> np.random.SeedSequence:
    """The root seed's child for consumer ``name`` (one of ``STREAMS``), D-94."""
    if name not in STREAMS:
        raise ValueError(f"stream: expected one of {STREAMS}, got {name!r}")
    return child_seed(np.random.SeedSequence(int(seed)), STREAMS.index(name))


def default_env_factory(config: RunConfig):
    """``make_array_env(config.train.env, **config.train.env_kwargs)`` (registry, D-174)."""
    return make_array_env(config.train.env, **config.train.env_kwargs)


def parse_env_sets(pairs: list[str] | None) -> dict[str, bool | int | float | str | None]:
    """``--env-set`` pairs -> constructor keyword arguments (D-174).

    ``["continuous_actions=True", "N=3", "mode=fast"]`` ->
    ``{"continuous_actions": True, "N": 3, "mode": "fast"}``: a value is read
    as a Python literal (``ast.literal_eval``) when it is a bool, int,
    float or None literal, else kept as the string itself; later pairs win.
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
        out[key] = value
    return out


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
    rngs = {k: np.random.default_rng(stream_seed(seed, k)) for k in GENERATOR_STREAMS}
    return Run(config=config, dims=dims, state=state, buffer=buffer, rngs=rngs)


# --------------------------------------------------------------------- one step
def choose_action(run: Run, obs: np.ndarray) -> np.ndarray:
    """``a_t (N, A)``: uniform during warm-up (D-64), else the policy at the step's shared z_t.

    ``z_t`` is the algorithm's ``step_latent`` from the latent stream (a
    fresh Gaussian, or MAVEN's episode one-hot); ``eps`` comes from the
    exploration stream (MADDPG: its Gaussian exploration noise, D-111).
    """
    N, A, cfg = run.dims.n_agents, run.dims.act_dim, run.config.algo
    dtype, explore, alg = np.dtype(cfg.dtype), run.rngs["explore"], run.alg
    if run.step < run.config.train.warmup_steps:  # D-64
        return explore.uniform(-1.0, 1.0, size=(N, A)).astype(dtype)  # (N, A)
    z = alg.step_latent(run.rngs["latent"], run.episode.latent, cfg)  # (1, Z)
    eps = explore.standard_normal((N, 1, A), dtype=dtype)  # (N, 1, A)
    o = np.asarray(obs, dtype=dtype)[:, None, :]  # (N, 1, O)
    return alg.policy_act(run.state.params["actor"], o, z, eps, cfg, run.dims)[:, 0]


def start_episode(run: Run, env) -> None:
    """Reset with a seed from the environment stream; draw the episode latent (D-142)."""
    seed = int(run.rngs["env"].integers(0, ENV_SEED_HIGH))  # D-94
    obs, x = env.reset(seed=seed)
    raise_if_nonfinite(obs, "observation", run.step, env.agents)
    raise_if_nonfinite(x, "centralized input x", run.step, env.agents)
    cfg = run.config.algo
    x0 = np.asarray(x, dtype=cfg.dtype)  # (X,)
    k = run.alg.episode_latent(run.rngs["latent"], run.state.params, x0, cfg, run.dims)
    ret = np.zeros(run.dims.n_agents)  # (N,)
    run.episode = Episode(seed, np.asarray(obs), np.asarray(x), x0, int(k), ret)


def env_step(run: Run, env) -> bool:
    """Act, step the environment, store the transition; return whether the episode ended."""
    if run.episode is None:
        start_episode(run, env)
    ep = run.episode
    action = choose_action(run, ep.obs)  # (N, A)
    res = env.step(action)
    step = run.step + 1
    for values, what in ((res.obs, "observation"), (res.rewards, "reward")):
        raise_if_nonfinite(values, what, step, env.agents)
    raise_if_nonfinite(res.x, "centralized input x", step, env.agents)
    run.buffer.add(
        ep.x, ep.obs, action, res.rewards, res.x, res.obs, res.terminated, res.truncated, ep.latent
    )
    run.step = step
    ep.actions.append(action)
    ep.ret = ep.ret + np.asarray(res.rewards, dtype=np.float64)  # (N,)
    ep.obs, ep.x = np.asarray(res.obs), np.asarray(res.x)
    return bool(res.terminated or res.truncated)


def update_block(run: Run) -> None:
    """``updates_per_block`` gradient steps, each on a fresh minibatch and fresh noise.

    The minibatch carries its transitions' episode latents where the
    algorithm reads them (``with_latent``: MAVEN's ``MAVENBatch``, D-143).
    """
    cfg, B, alg = run.config.algo, run.config.algo.batch_size, run.alg
    for _ in range(run.config.train.updates_per_block):
        batch, latent = run.buffer.sample_with_latent(run.rngs["replay"], B)  # D-91
        batch = alg.with_latent(batch, latent)
        noise = alg.sample_noise(run.rngs["update"], B, run.dims, cfg)
        try:
            run.state, info = alg.update_step(run.state, batch, noise, cfg, run.dims)
        except FloatingPointError as e:
            raise FloatingPointError(
                f"at step {run.step}, update {run.state.n_updates}: {e}"
            ) from None
        run.loss_sums += np.array([info[k] for k in LOSS_KEYS], dtype=np.float64)
        run.loss_count += 1


def polyak_targets(state: TrainState, cfg) -> TrainState:
    """The target update of ``cfg``'s algorithm (``tau``-averaging of its targets)."""
    return algorithm_for(cfg).polyak_targets(state, cfg)


def end_episode(run: Run) -> None:
    """A training episode ended: per-episode targets (D-96), then ``on_episode_end`` (D-144)."""
    cfg, ep = run.config.algo, run.episode
    if cfg.target_update == "per_episode" and run.state.n_updates > 0:
        run.state = polyak_targets(run.state, cfg)  # D-96
    run.state, _ = run.alg.on_episode_end(run.state, ep.x0, ep.latent, ep.ret, cfg, run.dims)
    run.episodes += 1
    run.episode = None


def updates_due(run: Run) -> bool:
    """Whether a block of gradient steps follows the environment step just taken (D-64)."""
    t = run.config.train
    return run.step >= max(t.warmup_steps, 1) and run.step % t.update_every == 0


def advance(run: Run, env) -> None:
    """One environment step and what follows it: updates, episode end (Algorithm 1, D-64)."""
    done = env_step(run, env)
    if updates_due(run):
        update_block(run)
    if done:
        end_episode(run)


# ------------------------------------------------------------------- evaluation
def evaluate_actor(
    config: RunConfig,
    dims: Dims,
    params,
    env,
    eval_seed: int | None = None,
    episodes: int | None = None,
    exec_z: str | None = None,
) -> dict[str, EvalResult]:
    """Decentralized execution of ``params["actor"]`` from evaluation starts ``eval_seed``.

    One result per action of ``EVAL_ACTIONS`` (``"mean"``, ``"sample"``),
    both from the same starts and agents' seeds (D-173).  The seeds are
    those of key ``eval_seed`` of the run seed's evaluation stream (D-93);
    ``eval_seed``, ``episodes`` and ``exec_z`` default to the run's
    ``eval_seed``, ``eval_episodes`` and ``exec_z``.  ``params`` is the
    state's ``params`` (MAVEN's learned episode latent reads
    ``params["latent"]``, D-145).
    """
    t = config.train
    key = t.eval_seed if eval_seed is None else int(eval_seed)
    seeds = execution_seeds(stream_seed(t.seed, "eval"), key, dims.n_agents)
    return evaluate_actions(
        env,
        params["actor"],
        config.algo,
        dims,
        seeds,
        t.eval_episodes if episodes is None else episodes,
        exec_z or t.exec_z,
        params=params,
    )


def evaluation_row(run: Run, results: dict[str, EvalResult]) -> list[float]:
    """One evals.csv row (``EVAL_HEADER``): returns, then the mean losses since the last row."""
    if run.loss_count:
        losses = run.loss_sums / run.loss_count  # (5,) means since the previous row
    else:
        losses = np.full(len(LOSS_KEYS), np.nan)  # no gradient step yet (D-97)
    chosen = results[run.config.train.eval_action]
    both = [v for a in EVAL_COLUMNS for v in (results[a].mean, results[a].std)]
    return [run.step, run.wall_time, chosen.mean, chosen.std, *both, *losses.tolist()]


def record_evaluation(run: Run, env, out: Path) -> None:
    """Evaluate, append a row (mean losses since the last row) and rewrite evals.csv."""
    results = evaluate_actor(run.config, run.dims, run.state.params, env)  # D-173
    run.evals.append(evaluation_row(run, results))
    run.loss_sums = np.zeros(len(LOSS_KEYS))
    run.loss_count = 0
    write_csv(out / EVALS, EVAL_HEADER, [[int(r[0]), *r[1:]] for r in run.evals])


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
    arrays["evals"] = np.array(run.evals, dtype=np.float64).reshape(-1, len(EVAL_HEADER))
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


def _generator(state: dict) -> np.random.Generator:
    """A Generator whose bit generator is restored to ``state``."""
    bits = getattr(np.random, state["bit_generator"])()
    bits.state = state
    return np.random.Generator(bits)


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
    run = Run(
        config=config,
        dims=dims,
        state=algorithm_for(config.algo).state_from_arrays(
            _prefixed(arrays, "state"), dims, config.algo
        ),
        buffer=ReplayBuffer.from_arrays(_prefixed(arrays, "buffer"), dims, config.algo.dtype),
        rngs={k: _generator(s) for k, s in meta["rngs"].items()},
        step=int(meta["step"]),
        episodes=int(meta["episodes"]),
        loss_sums=np.array(arrays["loss_sums"], dtype=np.float64),
        loss_count=int(meta["loss_count"]),
        evals=[list(r) for r in arrays["evals"].tolist()],
        wall_before=float(meta["wall_time"]),
    )
    replay_episode(run, env, arrays, meta)
    run.checkpoint_step = run.step
    return run


# ------------------------------------------------------------------- the loop
class Progress:
    """A progress line on stderr (steps, steps/s, last evaluation return, ETA), rate-limited."""

    def __init__(self, run: Run, enabled: bool, stream=None, interval: float | None = None):
        self.enabled, self.stream = enabled, stream
        self.interval = PROGRESS_INTERVAL if interval is None else interval
        self.t0 = self.last = time.monotonic()
        self.step0 = run.step

    def line(self, run: Run, now: float) -> str:
        """The progress line for ``run`` at monotonic time ``now``."""
        total = run.config.train.total_steps
        rate = (run.step - self.step0) / max(now - self.t0, 1e-9)
        eta = (total - run.step) / rate if rate > 0 else float("inf")
        last = f"{run.evals[-1][2]:.3f}" if run.evals else "n/a"
        return (
            f"step {run.step}/{total} | {rate:.1f} steps/s | last eval return {last} "
            f"| ETA {_duration(eta)}"
        )

    def update(self, run: Run) -> None:
        """Print the line if enabled and at least ``interval`` seconds passed since the last."""
        now = time.monotonic()
        if self.enabled and now - self.last >= self.interval:
            print(self.line(run, now), file=self.stream or sys.stderr, flush=True)
            self.last = now


def _duration(seconds: float) -> str:
    """``h:mm:ss`` (or ``?`` when unknown)."""
    if not np.isfinite(seconds):
        return "?"
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def run_loop(run: Run, env, eval_env, out: Path, progress: bool = False) -> Run:
    """Advance ``run`` to ``total_steps`` with evaluations and checkpoints (module docstring).

    Evaluations happen at step 0 and at the multiples of ``eval_every``
    only (D-97, D-173), so a resumed run evaluates at the same steps, with
    the same seeds, as an uninterrupted one.  A ``FloatingPointError`` is re-raised naming the
    checkpoint that is kept.
    """
    t = run.config.train
    report = Progress(run, progress)
    try:
        if run.step == 0 and not run.evals:
            record_evaluation(run, eval_env, out)  # the untrained policy (D-173)
        while run.step < t.total_steps:
            advance(run, env)
            if run.step % t.eval_every == 0:  # D-97
                record_evaluation(run, eval_env, out)
            if t.checkpoint_every and run.step % t.checkpoint_every == 0:
                save_checkpoint(run, out)
            report.update(run)
    except FloatingPointError as e:
        if run.checkpoint_step is None:
            kept = "no checkpoint had been written"
        else:
            kept = f"the last good checkpoint (step {run.checkpoint_step}) is kept in {out}"
        raise FloatingPointError(f"training stopped: {e}; {kept}") from None
    save_checkpoint(run, out)
    return run


def write_config(run: Run, out: Path) -> None:
    """``config.json``: the resolved RunConfig, the seed and the package version."""
    doc = run.config.to_dict()
    doc |= {"seed": run.config.train.seed, "version": vm3ac_ref.__version__}
    write_json(out / CONFIG, doc)


def thread_limits(config: RunConfig) -> threadpool_limits:
    """Every native thread pool limited to ``blas_threads`` while training or evaluating (D-153).

    BLAS and any OpenMP runtime loaded in the process (e.g. by PyTorch) alike.
    """
    return threadpool_limits(limits=config.train.blas_threads)


def tune_allocator() -> bool:
    """glibc only: keep freed memory in the process instead of returning it to the OS (D-152).

    ``M_MMAP_THRESHOLD`` and ``M_TRIM_THRESHOLD`` of 1 GiB and ``M_TOP_PAD`` of
    64 MiB, so the update step's fresh arrays come from pages already mapped
    (no page faults).  Numbers are unchanged; only speed and the resident
    memory (up to the peak of the step's temporaries) change.  Returns
    whether the settings were applied: False where the C library is not
    glibc (a no-op there).
    """
    if platform.libc_ver()[0] != "glibc":
        return False
    mallopt = ctypes.CDLL(None).mallopt  # the process's glibc
    settings = ((M_TRIM_THRESHOLD, MALLOC_KEEP), (M_TOP_PAD, MALLOC_TOP_PAD))
    settings += ((M_MMAP_THRESHOLD, MALLOC_KEEP),)
    return all(mallopt(option, value) == 1 for option, value in settings)


def tune_allocator_if_asked() -> bool:
    """:func:`tune_allocator` iff the environment variable ``VM3AC_TUNE_MALLOC`` is "1" (D-152)."""
    return os.environ.get(TUNE_MALLOC_ENV) == "1" and tune_allocator()


def _session(config: RunConfig, factory, out: Path, progress: bool, start) -> Run:
    """One training session of :func:`train` or :func:`resume`, to ``total_steps``.

    Under the allocator setting (D-152) and thread limits (D-153): builds the
    training and evaluation environments, ``start(env)`` gives the run,
    ``config.json`` is (re)written, :func:`run_loop` runs, and both
    environments are closed whatever happens.
    """
    tune_allocator_if_asked()
    with thread_limits(config):
        env, eval_env = factory(config), factory(config)
        try:
            run = start(env)
            out.mkdir(parents=True, exist_ok=True)
            write_config(run, out)
            return run_loop(run, env, eval_env, out, progress)
        finally:
            env.close()
            eval_env.close()


def train(
    config: RunConfig,
    out_dir,
    env_factory: EnvFactory | None = None,
    progress: bool = False,
) -> Run:
    """Train a new run into ``out_dir`` (created; must not hold a run already).

    Everything is validated before any work: ``config`` must be a RunConfig
    (build it with :func:`vm3ac_ref.config.resolve_config`), its environment
    must be registered (unless ``env_factory`` is given), and ``out_dir``
    must not contain a checkpoint or config.  ``env_factory(config)`` builds
    an ArrayEnv (the registry's ``make_array_env`` by default).
    """
    if not isinstance(config, RunConfig):
        raise ValueError(f"config: expected a RunConfig, got {type(config).__name__}")
    if env_factory is None:
        check_env_name(config.train.env)
    out = Path(out_dir)
    for name in (CHECKPOINT, CONFIG):
        if (out / name).exists():
            raise ValueError(f"out_dir: {out / name} exists; resume the run or choose another")
    factory = env_factory or default_env_factory
    return _session(config, factory, out, progress, lambda env: new_run(config, env_dims(env)))


def with_total_steps(config: RunConfig, total_steps: int | None) -> RunConfig:
    """``config`` with ``total_steps`` replaced (validated), or unchanged for ``None``."""
    if total_steps is None:
        return config
    if isinstance(total_steps, bool) or not isinstance(total_steps, int | np.integer):
        raise ValueError(f"total_steps: expected an int, got {total_steps!r}")
    train_cfg = dataclasses.replace(config.train, total_steps=int(total_steps))  # D-98
    return RunConfig(config.algo, train_cfg)


def read_checkpoint(out_dir) -> tuple[dict[str, np.ndarray], RunConfig]:
    """The arrays of ``out_dir/checkpoint.npz`` and the RunConfig saved in them."""
    out = Path(out_dir)
    if not (out / CHECKPOINT).is_file():
        raise ValueError(f"no {CHECKPOINT} in {out}")
    arrays = read_npz(out / CHECKPOINT)
    return arrays, RunConfig.from_dict(from_json_array(arrays["meta"])["config"])


def resume(
    out_dir,
    total_steps: int | None = None,
    env_factory: EnvFactory | None = None,
    progress: bool = False,
) -> Run:
    """Continue the run in ``out_dir`` from its checkpoint up to ``total_steps`` (D-95).

    The configuration is the checkpoint's; ``total_steps`` may replace its
    budget, the only field a resume may change, since any other change would
    break exact continuation (D-98).
    """
    out = Path(out_dir)
    arrays, saved = read_checkpoint(out)
    config = with_total_steps(saved, total_steps)
    factory = env_factory or default_env_factory
    return _session(
        config, factory, out, progress, lambda env: run_from_arrays(arrays, config, env)
    )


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


def evaluate_saved(
    out_dir,
    episodes: int | None = None,
    exec_z: str | None = None,
    eval_action: str | None = None,
    eval_seed: int | None = None,
    env_factory: EnvFactory | None = None,
) -> tuple[SavedPolicy, EvalResult, int]:
    """Evaluate the checkpoint of ``out_dir``: ``(policy, result, eval_seed)``.

    ``eval_action`` and ``eval_seed`` default to the run's, so with the
    run's own settings the result reproduces the last row of evals.csv when
    the checkpoint was written at that step (D-93, D-173).  The environment
    is built as the run's (its ``env`` and ``env_kwargs``, D-174) unless
    ``env_factory`` is given.
    """
    saved = load_policy(out_dir)
    t = saved.config.train
    key = t.eval_seed if eval_seed is None else int(eval_seed)
    if key < 0:
        raise ValueError(f"eval_seed: expected >= 0, got {key}")
    action = eval_action or t.eval_action
    if action not in EVAL_ACTIONS:
        raise ValueError(f"eval_action: expected one of {EVAL_ACTIONS}, got {action!r}")
    factory = env_factory or default_env_factory
    with thread_limits(saved.config):
        env = factory(saved.config)
        try:
            if env_dims(env) != saved.dims:
                raise ValueError(
                    f"evaluate: environment dims {env_dims(env)} != saved {saved.dims}"
                )
            results = evaluate_actor(
                saved.config, saved.dims, saved.state.params, env, key, episodes, exec_z
            )
        finally:
            env.close()
    return saved, results[action], key
