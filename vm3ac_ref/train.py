"""The training loop of Algorithm 1 (Appendix C).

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
(D-140).  What the loop advances is a :class:`vm3ac_ref.run.Run` (state,
episode in progress, checkpoints); its randomness is
:mod:`vm3ac_ref.seeding` (one root seed, one stream per consumer, D-94).

An optional :class:`TrainObserver` sees what the loop did, as it did it:
each environment step (the acting noise drawn, the slot of the stored
transition), each gradient step (replay indices, batch, noise, the state
before and after, ``info`` and the algorithm's step record) and each
episode end (D-194); golden traces in train mode are recorded this way,
with no copy of the loop.  A non-finite observation, reward or loss stops
training with a ``FloatingPointError`` naming the quantity, the step and
the agent; the last checkpoint written before it is left as it was.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from vm3ac_ref import interrupt, memory, rundir
from vm3ac_ref._checks import NonFiniteError
from vm3ac_ref.algorithms import RunConfig, algorithm_for
from vm3ac_ref.batch import Dims
from vm3ac_ref.envs.registry import coordination_spec
from vm3ac_ref.evaluate import EVAL_ACTIONS, EvalResult, coordination_values, evaluate_actions
from vm3ac_ref.guard import guard_error, raise_if_nonfinite
from vm3ac_ref.observe import (
    NO_OBSERVER,
    EnvStepEvent,
    EpisodeEndEvent,
    TrainObserver,
    UpdateEvent,
)
from vm3ac_ref.run import (
    CHECKPOINT,
    CONFIG,  # noqa: F401 -- re-exported, T.CONFIG
    EVAL_COLUMNS,
    EVAL_HEADER,  # noqa: F401 -- re-exported, T.EVAL_HEADER
    EVALS,  # noqa: F401 -- re-exported, T.EVALS
    LOSS_KEYS,
    EnvFactory,
    Episode,
    Run,
    SavedPolicy,
    check_env_name,
    default_env_factory,
    env_dims,
    load_policy,
    new_run,
    read_checkpoint,
    run_from_arrays,
    save_checkpoint,
    with_total_steps,
    write_config,
    write_evals,
)
from vm3ac_ref.seeding import ENV_SEED_HIGH, evaluation_seeds
from vm3ac_ref.update import TrainState

# Minimum seconds between two progress lines on stderr.
PROGRESS_INTERVAL = 5.0


# --------------------------------------------------------------------- one step
def choose_action(run: Run, obs: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``(a_t (N, A), drawn)``: uniform during warm-up (D-64), else the policy at z_t.

    ``z_t`` is the algorithm's ``step_latent`` from the latent stream (a
    fresh Gaussian, or MAVEN's episode one-hot); ``eps`` comes from the
    exploration stream (MADDPG: its Gaussian exploration noise, D-111).
    ``drawn`` holds the noise the action used (:class:`EnvStepEvent`).
    """
    N, A, cfg = run.dims.n_agents, run.dims.act_dim, run.config.algo
    dtype, explore, alg = np.dtype(cfg.dtype), run.rngs["explore"], run.alg
    if run.step < run.config.train.warmup_steps:  # D-64
        u = explore.uniform(-1.0, 1.0, size=(N, A)).astype(dtype)  # (N, A)
        return u, {"uniform": u}
    z = alg.step_latent(run.rngs["latent"], run.episode.latent, cfg)  # (1, Z)
    eps = explore.standard_normal((N, 1, A), dtype=dtype)  # (N, 1, A)
    o = np.asarray(obs, dtype=dtype)[:, None, :]  # (N, 1, O)
    a = alg.policy_act(run.state.params["actor"], o, z, eps, cfg, run.dims)[:, 0]  # (N, A)
    return a, {"z": z, "eps": eps}


def start_episode(run: Run, env) -> None:
    """Reset with a seed from the environment stream; draw the episode latent (D-142)."""
    seed = int(run.rngs["env"].integers(0, ENV_SEED_HIGH))  # D-94
    try:
        obs, x = env.reset(seed=seed)
    except NonFiniteError as e:  # the adapter's check of what the environment returned
        raise guard_error(e, run.step, env.agents) from None
    raise_if_nonfinite(obs, "observation", run.step, env.agents)
    raise_if_nonfinite(x, "centralized input x", run.step, env.agents)
    cfg = run.config.algo
    x0 = np.asarray(x, dtype=cfg.dtype)  # (X,)
    k = run.alg.episode_latent(run.rngs["latent"], run.state.params, x0, cfg, run.dims)
    ret = np.zeros(run.dims.n_agents)  # (N,)
    run.episode = Episode(seed, np.asarray(obs), np.asarray(x), x0, int(k), ret)


def env_step(run: Run, env, observer: TrainObserver = NO_OBSERVER) -> bool:
    """Act, step the environment, store the transition; return whether the episode ended."""
    t, starting = run.step, run.episode is None
    if starting:
        start_episode(run, env)
    ep, step = run.episode, run.step + 1
    try:
        action, drawn = choose_action(run, ep.obs)  # (N, A)
        raise_if_nonfinite(action, "action", step, env.agents)
        res = env.step(action)
    except NonFiniteError as e:  # the policy's or the adapter's input check (D-192)
        raise guard_error(e, step, env.agents, "policy output") from None
    for values, what in ((res.obs, "observation"), (res.rewards, "reward")):
        raise_if_nonfinite(values, what, step, env.agents)
    raise_if_nonfinite(res.x, "centralized input x", step, env.agents)
    slot = run.buffer.ptr
    run.buffer.add(
        ep.x, ep.obs, action, res.rewards, res.x, res.obs, res.terminated, res.truncated, ep.latent
    )
    run.step = step
    ep.actions.append(action)
    ep.ret = ep.ret + np.asarray(res.rewards, dtype=np.float64)  # (N,)
    ep.obs, ep.x = np.asarray(res.obs), np.asarray(res.x)
    done = bool(res.terminated or res.truncated)
    if observer is not NO_OBSERVER:
        seed, k = (ep.seed, ep.latent) if starting else (None, None)
        observer.on_env_step(run, EnvStepEvent(t, seed, k, drawn, action, slot, done))
    return done


def update_block(run: Run, observer: TrainObserver = NO_OBSERVER) -> None:
    """``updates_per_block`` gradient steps, each on a fresh minibatch and fresh noise.

    The minibatch carries its transitions' episode latents where the
    algorithm reads them (``with_latent``: MAVEN's ``MAVENBatch``, D-143).
    """
    cfg, B, alg, buffer = run.config.algo, run.config.algo.batch_size, run.alg, run.buffer
    for _ in range(run.config.train.updates_per_block):
        idx = buffer.draw_indices(run.rngs["replay"], B)  # (B,) D-91
        batch = alg.with_latent(buffer.gather(idx), buffer.arrays["latent"][idx])
        noise = alg.sample_noise(run.rngs["update"], B, run.dims, cfg)
        before, u = run.state, run.state.n_updates
        try:
            step = alg.update_step_recorded(before, batch, noise, cfg, run.dims)
            run.state, info, record, grads = step
        except NonFiniteError as e:  # an input check inside the step (D-192)
            agent = f", agent {e.index[0]}" if e.index else ""
            raise FloatingPointError(
                f"at step {run.step}, update {u}: non-finite {e.name}{agent} "
                f"(index {e.index}): {e.value}"
            ) from None
        except FloatingPointError as e:
            raise FloatingPointError(f"at step {run.step}, update {u}: {e}") from None
        run.loss_sums += np.array([info[k] for k in LOSS_KEYS], dtype=np.float64)
        run.loss_count += 1
        if observer is not NO_OBSERVER:
            event = UpdateEvent(
                run.step, u, idx, batch, noise, before, run.state, info, record, grads
            )
            observer.on_update(run, event)


def polyak_targets(state: TrainState, cfg) -> TrainState:
    """The target update of ``cfg``'s algorithm (``tau``-averaging of its targets)."""
    return algorithm_for(cfg).polyak_targets(state, cfg)


def end_episode(run: Run, observer: TrainObserver = NO_OBSERVER) -> None:
    """A training episode ended: per-episode targets (D-96), then ``on_episode_end`` (D-144)."""
    cfg, ep, before = run.config.algo, run.episode, run.state
    if cfg.target_update == "per_episode" and run.state.n_updates > 0:
        run.state = polyak_targets(run.state, cfg)  # D-96
    targets = run.state
    run.state, info = run.alg.on_episode_end(run.state, ep.x0, ep.latent, ep.ret, cfg, run.dims)
    run.episodes += 1
    run.episode = None
    if observer is not NO_OBSERVER:
        event = EpisodeEndEvent(run.step, ep, before, targets, run.state, info or {})
        observer.on_episode_end(run, event)


def updates_due(run: Run) -> bool:
    """Whether a block of gradient steps follows the environment step just taken (D-64)."""
    t = run.config.train
    return run.step >= max(t.warmup_steps, 1) and run.step % t.update_every == 0


def advance(run: Run, env, observer: TrainObserver = NO_OBSERVER) -> None:
    """One environment step and what follows it: updates, episode end (Algorithm 1, D-64)."""
    done = env_step(run, env, observer)
    if updates_due(run):
        update_block(run, observer)
    if done:
        end_episode(run, observer)


# ------------------------------------------------------------------- evaluation
def evaluate_actor(
    config: RunConfig,
    dims: Dims,
    params,
    env,
    eval_seed: int | None = None,
    episodes: int | None = None,
    exec_z: str | None = None,
    actions: tuple[str, ...] = EVAL_ACTIONS,
) -> dict[str, EvalResult]:
    """Decentralized execution of ``params["actor"]`` from evaluation starts ``eval_seed``.

    One result per action of ``actions`` (``"sample"``, ``"mean"``), all
    from the same starts and agents' seeds (D-173).  The seeds are
    those of key ``eval_seed`` of the run seed's evaluation stream (D-93);
    ``eval_seed``, ``episodes`` and ``exec_z`` default to the run's
    ``eval_seed``, ``eval_episodes`` and ``exec_z``.  ``params`` is the
    state's ``params`` (MAVEN's learned episode latent reads
    ``params["latent"]``, D-145).
    """
    t = config.train
    key = t.eval_seed if eval_seed is None else int(eval_seed)
    seeds = evaluation_seeds(t.seed, key, dims.n_agents)  # D-93, D-173
    return evaluate_actions(
        env,
        params["actor"],
        config.algo,
        dims,
        seeds,
        t.eval_episodes if episodes is None else episodes,
        exec_z or t.exec_z,
        params=params,
        actions=actions,
    )


def evaluation_row(
    run: Run, results: dict[str, EvalResult], coordination: list[float] = ()
) -> list[float]:
    """One evals.csv row (``eval_header``): returns, the mean losses since the last row,
    then a coordination game's measured coordination (``coordination``, D-280)."""
    if run.loss_count:
        losses = run.loss_sums / run.loss_count  # (5,) means since the previous row
    else:
        losses = np.full(len(LOSS_KEYS), np.nan)  # no gradient step yet (D-97)
    chosen = results[run.config.train.eval_action]
    both = [v for a in EVAL_COLUMNS for v in (results[a].mean, results[a].std)]
    row = [run.step, run.wall_time, chosen.mean, chosen.std, *both, *losses.tolist()]
    return row + list(coordination)


def evaluate_coordination(run: Run, env) -> list[float]:
    """The coordination columns of a coordination game's evaluation row, [] elsewhere (D-280).

    From the run's evaluation seeds (D-173) and ``eval_episodes`` episodes
    per execution of the latent (:func:`vm3ac_ref.evaluate.coordination_values`).
    """
    spec = coordination_spec(env)
    if spec is None:
        return []
    cfg, t = run.config, run.config.train
    seeds = evaluation_seeds(t.seed, t.eval_seed, run.dims.n_agents)  # D-93, D-173
    params = run.state.params
    actor = params["actor"]
    return coordination_values(env, actor, cfg.algo, run.dims, seeds, t.eval_episodes, spec, params)


def record_evaluation(run: Run, env, out: Path) -> None:
    """Evaluate, append a row (mean losses since the last row) and rewrite evals.csv.

    A non-finite value in the evaluation names the training step and the
    evaluation (D-192).
    """
    try:
        results = evaluate_actor(run.config, run.dims, run.state.params, env)  # D-173
        coordination = evaluate_coordination(run, env)  # D-280
    except FloatingPointError as e:
        where = f"in evaluation {len(run.evals)} at training step {run.step}"
        raise FloatingPointError(f"{where}: {e}") from None
    run.evals.append(evaluation_row(run, results, coordination))
    run.loss_sums = np.zeros(len(LOSS_KEYS))
    run.loss_count = 0
    write_evals(run, out)


# ------------------------------------------------------------------- the loop
class Progress:
    """A progress line on stderr (steps, steps/s, last evaluation return, ETA), rate-limited.

    The rate and the ETA are those of the update phase (D-207): the warm-up
    steps take no gradient step and run several times faster, so a rate that
    counts them promises too early an end.  Before the first update-phase
    step (``step >= max(warmup_steps, 1)``, when gradient steps start) the
    line says ``ETA warming up``; from then on the rate is measured from the
    first update-phase step this session saw, and the ETA is the steps left
    over that rate.
    """

    def __init__(self, run: Run, enabled: bool, stream=None, interval: float | None = None):
        self.enabled, self.stream = enabled, stream
        self.interval = PROGRESS_INTERVAL if interval is None else interval
        self.t0 = self.last = time.monotonic()
        self.step0 = run.step
        self.first_update = max(run.config.train.warmup_steps, 1)  # as updates_due
        self.base: tuple[int, float] | None = None  # (step, time) of the update phase's start

    def mark(self, run: Run, now: float) -> None:
        """Note the step and time at which this session is first in the update phase."""
        if self.base is None and run.step >= self.first_update:
            self.base = (run.step, now)

    def line(self, run: Run, now: float) -> str:
        """The progress line for ``run`` at monotonic time ``now``."""
        self.mark(run, now)
        total = run.config.train.total_steps
        if self.base is None:  # warm-up: its own rate, no ETA from it (D-207)
            rate = (run.step - self.step0) / max(now - self.t0, 1e-9)
            eta = "warming up"
        else:
            step, t = self.base
            rate = (run.step - step) / (now - t) if now > t else 0.0
            eta = _duration((total - run.step) / rate if rate > 0 else float("inf"))
        last = f"{run.evals[-1][2]:.3f}" if run.evals else "n/a"
        return f"step {run.step}/{total} | {rate:.1f} steps/s | last eval return {last} | ETA {eta}"

    def update(self, run: Run) -> None:
        """Print the line if enabled and at least ``interval`` seconds passed since the last."""
        now = time.monotonic()
        self.mark(run, now)
        if self.enabled and now - self.last >= self.interval:
            print(self.line(run, now), file=self.stream or sys.stderr, flush=True)
            self.last = now


def _duration(seconds: float) -> str:
    """``h:mm:ss`` (or ``?`` when unknown)."""
    if not np.isfinite(seconds):
        return "?"
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def run_loop(
    run: Run,
    env,
    eval_env,
    out: Path,
    progress: bool = False,
    observer: TrainObserver = NO_OBSERVER,
    stop: interrupt.DeferredInterrupt | None = None,
) -> Run:
    """Advance ``run`` to ``total_steps`` with evaluations and checkpoints (module docstring).

    Evaluations happen at step 0 and at the multiples of ``eval_every``
    only (D-97, D-173), so a resumed run evaluates at the same steps, with
    the same seeds, as an uninterrupted one.  A ``FloatingPointError`` is
    re-raised naming the checkpoint that is kept.  ``observer`` sees every
    environment step, gradient step and episode end (:class:`TrainObserver`).
    Once ``stop`` is requested (Ctrl-C), a checkpoint is written at the step
    just completed and :class:`interrupt.Interrupted` raised (D-184).
    """
    t = run.config.train
    report = Progress(run, progress)
    try:
        if run.step == 0 and not run.evals:
            record_evaluation(run, eval_env, out)  # the untrained policy (D-173)
        while run.step < t.total_steps:
            advance(run, env, observer)
            if run.step % t.eval_every == 0:  # D-97
                record_evaluation(run, eval_env, out)
            if t.checkpoint_every and run.step % t.checkpoint_every == 0:
                save_checkpoint(run, out)
            report.update(run)
            if stop is not None and stop.requested:  # Ctrl-C: a checkpoint here is exact
                save_checkpoint(run, out)
                raise interrupt.interrupted(run.step, out, t.env)
    except FloatingPointError as e:
        if run.checkpoint_step is None:
            kept = "no checkpoint had been written"
        else:
            kept = f"the last good checkpoint (step {run.checkpoint_step}) is kept in {out}"
        raise FloatingPointError(f"training stopped: {e}; {kept}") from None
    save_checkpoint(run, out)
    return run


def thread_limits(config: RunConfig) -> threadpool_limits:
    """Every native thread pool limited to ``blas_threads`` while training or evaluating (D-153).

    BLAS and any OpenMP runtime loaded in the process (e.g. by PyTorch) alike.
    """
    return threadpool_limits(limits=config.train.blas_threads)


# ------------------------------------------------------------------ sessions
def _session(
    config: RunConfig, factory, out: Path, progress: bool, start, observer: TrainObserver
) -> Run:
    """One training session of :func:`train` or :func:`resume`, to ``total_steps``.

    Under the thread limits (D-153): builds the training and evaluation
    environments, checks the memory the run needs (D-184), ``start(env)``
    gives the run, a new run's step-0 checkpoint is written before
    ``config.json`` is (re)written (D-181), :func:`run_loop` runs with Ctrl-C
    deferred to a step boundary, and both environments are closed whatever
    happens.
    """
    with thread_limits(config):
        env, eval_env = factory(config), factory(config)
        try:
            memory.check_memory(config, env_dims(env))  # before the run is allocated (D-184)
            run = start(env)
            if run.checkpoint_step is None:
                save_checkpoint(run, out)  # step 0, before config.json (D-181)
            write_evals(run, out)  # the checkpoint's rows, whatever a killed run left (D-202)
            write_config(run, out)
            with interrupt.DeferredInterrupt() as stop:
                return run_loop(run, env, eval_env, out, progress, observer, stop)
        finally:
            env.close()
            eval_env.close()


def train(
    config: RunConfig,
    out_dir,
    env_factory: EnvFactory | None = None,
    progress: bool = False,
    observer: TrainObserver = NO_OBSERVER,
) -> Run:
    """Train a new run into ``out_dir`` (created if needed; locked while training, D-180).

    Everything is validated before any work: ``config`` must be a RunConfig
    (build it with :func:`vm3ac_ref.algorithms.resolve_config`), its environment
    must be registered (unless ``env_factory`` is given), and ``out_dir``
    must be new, empty, or hold only the config.json of this same
    configuration (a run that died before its first checkpoint, D-181); it
    is checked under its lock.  ``env_factory(config)`` builds
    an ArrayEnv (the registry's ``make_array_env`` with the run's
    ``env_kwargs`` by default, D-174); ``observer`` sees the loop
    (:class:`TrainObserver`).
    """
    if not isinstance(config, RunConfig):
        raise ValueError(f"config: expected a RunConfig, got {type(config).__name__}")
    if env_factory is None:
        check_env_name(config.train.env)
    out = Path(out_dir)
    factory = env_factory or default_env_factory
    start = lambda env: new_run(config, env_dims(env))  # noqa: E731
    with rundir.writing(out, create=True):  # the lock before any check (D-180)
        rundir.check_new_run(out, config.to_dict())  # D-181
        return _session(config, factory, out, progress, start, observer)


def resume(
    out_dir,
    total_steps: int | None = None,
    env_factory: EnvFactory | None = None,
    progress: bool = False,
    observer: TrainObserver = NO_OBSERVER,
    env: str | None = None,
    trust_env: bool = False,
) -> Run:
    """Continue the run in ``out_dir`` from its checkpoint up to ``total_steps`` (D-95).

    The configuration is the checkpoint's; ``total_steps`` may replace its
    budget, the only field a resume may change, since any other change would
    break exact continuation (D-98).  Under the run directory's lock
    (D-180), ``config.json`` must agree with the checkpoint (D-182), and a
    ``module:attr`` environment named in the checkpoint is built only when
    ``env`` names it again, ``trust_env`` is True or ``env_factory`` is
    given (D-183).
    """
    out = Path(out_dir)
    with rundir.writing(out, create=False):
        arrays, saved = read_checkpoint(out)
        config = with_total_steps(saved, total_steps)
        rundir.check_resume_config(out, saved.to_dict())
        trusted = trust_env or env_factory is not None
        rundir.check_env_trusted(saved.train.env, env, trusted, out / CHECKPOINT)
        factory = env_factory or default_env_factory
        # The loaded arrays are handed over and dropped once the run is rebuilt (its buffer is a
        # copy), so a resumed run holds one replay buffer, not two (issue 13 item 13).
        loaded = [arrays]
        del arrays
        start = lambda e: run_from_arrays(loaded.pop(), config, e)  # noqa: E731
        return _session(config, factory, out, progress, start, observer)


# ----------------------------------------------------------- saved policies
def evaluate_saved(
    out_dir,
    episodes: int | None = None,
    exec_z: str | None = None,
    eval_action: str | None = None,
    eval_seed: int | None = None,
    env_factory: EnvFactory | None = None,
    env: str | None = None,
    trust_env: bool = False,
) -> tuple[SavedPolicy, EvalResult, int]:
    """Evaluate the checkpoint of ``out_dir``: ``(policy, result, eval_seed)``.

    ``eval_action`` and ``eval_seed`` default to the run's, so with the
    run's own settings the result reproduces the last row of evals.csv when
    the checkpoint was written at that step (D-93, D-173).  The environment
    is built as the run's (its ``env`` and ``env_kwargs``, D-174) unless
    ``env_factory`` is given; a ``module:attr`` environment only when
    ``env`` names it again or ``trust_env`` is True (D-183).
    """
    saved = load_policy(out_dir)
    t = saved.config.train
    trusted = trust_env or env_factory is not None
    rundir.check_env_trusted(t.env, env, trusted, Path(out_dir) / CHECKPOINT)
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
                saved.config, saved.dims, saved.state.params, env, key, episodes, exec_z, (action,)
            )
        finally:
            env.close()
    return saved, results[action], key
