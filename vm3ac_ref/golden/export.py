"""Exporting golden traces: update mode and train mode (D-131, D-136, D-188).

* ``update``: K gradient steps from the initial parameters of a seed, on
  synthetic minibatches (D-131) with fresh noise per step;
* ``train``: a short real training run (Algorithm 1) of ``train.py``'s own
  loop, recorded through its observer: every environment step's acting noise
  and transition, every gradient step as above plus the replay indices, and
  the episode ends (D-136, D-190).

Every algorithm of the registry (:mod:`vm3ac_ref.algorithms`) is exported the
same way: its module's ``compute_gradients`` (gradients and the typed record
of the step) and ``apply_gradients`` make the step, its record supplies
``init_state``, ``sample_noise`` and ``with_latent``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from threadpoolctl import threadpool_limits

import vm3ac_ref
from vm3ac_ref.algorithms import ALGOS, RunConfig, algorithm_for, resolve_config
from vm3ac_ref.batch import Batch, Dims, n_latents
from vm3ac_ref.golden import record
from vm3ac_ref.golden.catalogue import CATALOGUE
from vm3ac_ref.golden.format import FORMAT_NAME, INT_DTYPE, Trace, layout_of
from vm3ac_ref.observe import TrainObserver
from vm3ac_ref.optim import AdamConfig
from vm3ac_ref.seeding import child_seed, stream_seed

# D-131: child of the root seed that draws the synthetic minibatches of the
# update mode; far from train.STREAMS (0..6, appended in order) so it never collides.
BATCH_STREAM = 100
TERMINATED_P = 0.25  # D-131: P(terminated = 1) in synthetic batches (exercises 1 - d)
OPTIMIZERS = ("actor", "critic")  # the optimizers every algorithm's update step moves
STEPS = 3  # default K of the update mode: enough to see Adam's moments carry over


# ============================================================ update mode
def synthetic_batch(rng: np.random.Generator, batch_size: int, dims: Dims, dtype) -> Batch:
    """A minibatch drawn from the documented law of D-131 (update mode).

    Drawn in the order of :class:`Batch`'s fields, float64, then stored in
    ``dtype``: ``x, obs ~ N(0, 1)`` (``standard_normal``), ``actions ~ U(-1,
    1)`` (``uniform``), ``rewards, x_next, obs_next ~ N(0, 1)``, then
    ``terminated = (rng.random(B) < TERMINATED_P)`` as 1.0 / 0.0.
    """
    B, N, O, A, X = int(batch_size), dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim
    dt = np.dtype(dtype)
    x = rng.standard_normal((B, X))  # (B, X)
    obs = rng.standard_normal((N, B, O))  # (N, B, O)
    actions = rng.uniform(-1.0, 1.0, (N, B, A))  # (N, B, A)
    rewards = rng.standard_normal((N, B))  # (N, B)
    x_next = rng.standard_normal((B, X))  # (B, X)
    obs_next = rng.standard_normal((N, B, O))  # (N, B, O)
    terminated = (rng.random(B) < TERMINATED_P).astype(np.float64)  # (B,)
    arrays = (x, obs, actions, rewards, x_next, obs_next, terminated)
    return Batch(*(a.astype(dt) for a in arrays))


def synthetic_latent(rng: np.random.Generator, batch_size: int, cfg) -> np.ndarray:
    """MAVEN's synthetic episode latents ``z_b ~ U{0, .., K-1}``, int64 ``(B,)`` (D-171).

    Drawn after the fields of :func:`synthetic_batch`, from the same stream.
    """
    return rng.integers(0, cfg.n_categories, size=int(batch_size), dtype=INT_DTYPE)  # (B,)


def check_config(config: RunConfig) -> None:
    """A trace needs a RunConfig of an algorithm of the registry (any of ``ALGOS``)."""
    if not isinstance(config, RunConfig):
        raise ValueError(
            f"golden traces: expected a RunConfig (algorithms {ALGOS}; build it with "
            f"algorithms.resolve_config), got {type(config).__name__}"
        )
    record.family_for(config.algo)


def derived(cfg, dims: Dims) -> dict:
    """The manifest's ``derived``: what the switches of ``cfg`` mean, then Adam's constants."""
    family = record.family_for(cfg).name
    if family == "vm3ac":
        out = {"uses_mi": cfg.uses_mi, "latent_dim": cfg.latent_dim}
        out |= {"temperature": cfg.temperature, "centralized": cfg.centralized}
        out |= {"mi_coefficient": cfg.mi_coefficient(dims.n_agents), "n_latents": n_latents(cfg)}
    elif family == "maddpg":  # no latent, centralized critics, the exploration std (D-111)
        out = {"latent_dim": 0, "centralized": True, "explore_sigma": cfg.explore_sigma}
    else:  # MAVEN: Z = K (the one-hot width), beta, lambda_MI, the latent distribution
        out = {"latent_dim": cfg.latent_dim, "temperature": cfg.temperature, "centralized": True}
        out |= {"mi_weight": cfg.mi_weight, "latent_policy": cfg.latent_policy}
    return out | {"adam": dataclasses.asdict(AdamConfig(lr=cfg.lr))}


def base_meta(mode: str, config: RunConfig, dims: Dims, state, command) -> dict:
    """Format, provenance, configuration, derived constants and layout of a trace."""
    cfg = config.algo
    return {
        "format": FORMAT_NAME,
        "format_version": record.family_for(cfg).format_version,
        "package_version": vm3ac_ref.__version__,
        "mode": mode,
        "command": command,
        "config": config.to_dict(),
        "dims": dataclasses.asdict(dims),
        "derived": derived(cfg, dims),
        "layout": layout_of(record.buffers(state)),
    }


def gradient_step(state, batch, noise, cfg, dims):
    """``(grads, record, new_state)`` of one update: the module's own two halves (D-188).

    ``compute_gradients`` returns the gradients and the typed record of what
    it computed; ``apply_gradients`` is Adam, then Polyak iff ``per_step``;
    together they are ``update_step``, bitwise.
    """
    module = algorithm_for(cfg).module
    grads, rec = module.compute_gradients(state, batch, noise, cfg, dims)
    return grads, rec, module.apply_gradients(state, grads, cfg)


def export_update_trace(config: RunConfig, dims: Dims, steps: int, command=None) -> Trace:
    """K = ``steps`` gradient steps from the seed's initial parameters (D-131).

    Streams of the root seed ``config.train.seed``: ``init`` (train.py's
    ``init`` stream, so the parameters equal those of a training run with
    this seed), ``update`` (the noise, as in training) and ``BATCH_STREAM``
    (the synthetic minibatches; MAVEN's latents after each batch, D-171).
    """

    check_config(config)
    if isinstance(steps, bool) or int(steps) < 1:
        raise ValueError(f"steps: expected an int >= 1, got {steps!r}")
    cfg, seed, B = config.algo, config.train.seed, config.algo.batch_size
    alg, family = algorithm_for(cfg), record.family_for(cfg)
    state = alg.init_state(np.random.default_rng(stream_seed(seed, "init")), dims, cfg)
    noise_rng = np.random.default_rng(stream_seed(seed, "update"))
    batch_rng = np.random.default_rng(child_seed(np.random.SeedSequence(seed), BATCH_STREAM))
    trace = Trace(meta=base_meta("update", config, dims, state, command) | {"steps": int(steps)})
    with threadpool_limits(limits=config.train.blas_threads, user_api="blas"):  # D-135
        for k in range(int(steps)):
            batch = synthetic_batch(batch_rng, B, dims, cfg.dtype)
            if family.name == "maven":
                batch = alg.with_latent(batch, synthetic_latent(batch_rng, B, cfg))
            noise = alg.sample_noise(noise_rng, B, dims, cfg)
            update = gradient_step(state, batch, noise, cfg, dims)
            record.trace_update(trace, f"update/{k}/", k, state, batch, noise, update, cfg)
            state = update[2]
    return trace


# ============================================================= train mode
class TraceObserver(TrainObserver):
    """Records what ``train.py``'s loop used, as the loop hands it over (D-136, D-188, D-190).

    ``on_env_step``: the reset seed, the episode latent and the acting noise
    the loop drew, and the transition it stored (read from the replay
    buffer's slot); ``on_update``: the replay indices and every tensor of the
    gradient step (inputs, states before and after, the step's record, its
    gradients); ``on_episode_end``: MAVEN's learned latent step.  The
    per-episode target update is not a tensor of its own: it is the
    difference between an update's ``after/target`` and the next update's
    ``before/target`` (docs/golden-format.md Sec. 4, "Episode ends").
    """

    def __init__(self, trace: Trace, cfg):
        self.trace, self.cfg, self.family = trace, cfg, record.family_for(cfg)

    def on_env_step(self, run, event) -> None:
        drawn = {}
        if event.reset_seed is not None:
            drawn["reset_seed"] = np.int64(event.reset_seed)
            drawn["episode/latent"] = np.int64(event.episode_latent)
        drawn |= {f"explore/{k}": v for k, v in event.drawn.items()}
        a, s = run.buffer.arrays, event.slot
        transition = {"x": a["x"][s], "obs": a["obs"][:, s], "action": a["actions"][:, s]}
        transition |= {"reward": a["rewards"][:, s], "x_next": a["x_next"][s]}
        transition |= {"obs_next": a["obs_next"][:, s], "terminated": a["terminated"][s]}
        transition["truncated"] = a["truncated"][s]
        record.add_env_step(self.trace, event.t, drawn, transition, self.family)

    def on_update(self, run, event) -> None:
        u, prefix = event.update, f"update/{event.update}/"
        record.add_replay(self.trace, prefix, u, event.indices, event.step)
        update = (event.grads, event.record, event.after)
        record.trace_update(self.trace, prefix, u, event.before, event.batch, event.noise,
                            update, self.cfg)  # fmt: skip

    def on_episode_end(self, run, event) -> None:
        if self.family.name != "maven" or self.cfg.latent_policy != "learned":
            return
        info, ep = event.info, event.episode  # what maven.on_episode_end used
        inputs = {"x0": ep.x0, "latent": ep.latent, "return": info["return"]}
        step = {"probs": info["probs"], "loss": info["loss_latent"], "grads": info["grads"]}
        t = event.step - 1  # the environment step that ended the episode
        record.add_latent_step(self.trace, t, event.targets, event.after, inputs, step, self.cfg)


def export_training_trace(config: RunConfig, env_steps: int, env_factory=None, command=None):
    """A trace of a short real training run of ``env_steps`` environment steps (D-136).

    The loop is ``train.py``'s own ``advance`` with a :class:`TraceObserver`;
    no evaluation and no checkpoint.  Raises ValueError when the run takes
    no gradient step (``warmup_steps`` too large for ``env_steps``).
    Returns ``(trace, run)``; ``run`` is the finished run (for checks).
    """
    from vm3ac_ref import run as run_mod
    from vm3ac_ref import train

    check_config(config)
    if isinstance(env_steps, bool) or int(env_steps) < 1:
        raise ValueError(f"env_steps: expected an int >= 1, got {env_steps!r}")
    if env_factory is None:
        run_mod.check_env_name(config.train.env)
    env = (env_factory or run_mod.default_env_factory)(config)
    try:
        with threadpool_limits(limits=config.train.blas_threads, user_api="blas"):  # D-135
            run = run_mod.new_run(config, run_mod.env_dims(env))
            trace = Trace(meta=base_meta("train", config, run.dims, run.state, command))
            observer = TraceObserver(trace, config.algo)
            for _ in range(int(env_steps)):
                train.advance(run, env, observer)
    finally:
        env.close()
    if run.state.n_updates == 0:
        raise ValueError(
            f"train mode: no gradient step in {env_steps} environment steps "
            f"(warmup_steps={config.train.warmup_steps}); lower warmup_steps or add steps"
        )
    trace.meta |= {"env_steps": int(env_steps), "steps": run.state.n_updates}
    return trace, run


# ============================================================ the catalogue
def catalogue_command(name: str, dtype: str) -> str:
    """The canonical command of catalogue trace ``name``, as ``vm3ac golden export`` records it."""
    t = CATALOGUE[name]
    count = f"--steps {t.steps}" if t.mode == "update" else f"--env-steps {t.steps}"
    sets = " --set " + " ".join(f"{k}={v}" for k, v in t.sets) if t.sets else ""
    return (f"vm3ac golden export --env {t.env} --algo {t.algo} --seed 0 --mode {t.mode} "
            f"{count} --dtype {dtype}{sets}")  # fmt: skip


def export_catalogue(name: str, dtype: str) -> Trace:
    """Catalogue trace ``name`` in ``dtype`` (D-235): the trace ``vm3ac golden export --dtype
    DTYPE`` with its arguments writes, byte for byte (the same configuration and command).
    """
    from vm3ac_ref import run as run_mod

    if name not in CATALOGUE:
        raise ValueError(f"golden catalogue: no trace {name!r}; expected one of {list(CATALOGUE)}")
    if dtype not in ("float64", "float32"):
        raise ValueError(f"golden catalogue: dtype {dtype!r}; expected float64 or float32")
    t, command = CATALOGUE[name], catalogue_command(name, dtype)
    config = resolve_config(t.env, t.algo, dict(t.sets) | {"seed": 0, "dtype": dtype})
    if t.mode == "train":
        return export_training_trace(config, t.steps, command=command)[0]
    run_mod.check_env_name(config.train.env)
    env = run_mod.default_env_factory(config)
    dims = run_mod.env_dims(env)
    env.close()
    return export_update_trace(config, dims, t.steps, command)
