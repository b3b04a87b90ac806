"""Golden traces of VM3-AC update steps: export and compare (docs/golden-format.md).

A trace is a pair of files with one stem: ``<stem>.npz`` (every tensor, one
``.npy`` member each, written byte-deterministically) and ``<stem>.json``
(the manifest: format version, configuration, derived constants, parameter
layout, and for every tensor its name, kind, step, shape, dtype and SHA-256;
for every kind its dimension letters, meaning and the equation of the paper
that produces it).

Two export modes:

* ``update``: K gradient steps from the initial parameters of a seed, on
  synthetic minibatches (D-131) with fresh noise per step;
* ``train``: a short real training run (Algorithm 1): every environment
  step's acting noise and transition, and every gradient step as above plus
  the replay indices (D-136).

:func:`compare_traces` checks a candidate trace tensor by tensor in the
reference's order (the order the computation produces them) and reports the
first tensor beyond tolerance (D-133, D-134).  A candidate is produced by
its own code from the reference's inputs; nothing here runs inside it.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import fnmatch
import hashlib
import io
import json
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

import vm3ac_ref
from vm3ac_ref.config import VM3AC_ALGOS, RunConfig, VM3ACConfig, resolve_config
from vm3ac_ref.evaluate import child_seed
from vm3ac_ref.io import atomic_write_bytes, write_json
from vm3ac_ref.losses import actor_loss
from vm3ac_ref.networks import (
    Batch,
    Dims,
    Noise,
    latent_stack,
    mlp_apply,
    n_latents,
    policy_forward,
    policy_input,
    q_input,
    qxi_input,
    scalar_forward,
    stack_input,
    v_input,
)
from vm3ac_ref.optim import AdamConfig
from vm3ac_ref.update import TrainState, compute_gradients, init_state, sample_noise, update_step

FORMAT_NAME = "vm3ac-golden"
FORMAT_VERSION = "1.0"  # D-130: major.minor; a reader accepts its own major only
# D-134: default tolerances per dtype, |c - r| <= atol + rtol |r| elementwise.
# Measured against the PyTorch port (7 configurations, hidden 128x128, B = 128,
# K = 3; docs/golden-format.md Sec. 8): correct float64 implementations use at
# most 0.3% of (1e-9, 1e-12), which still sees a 1e-6 mistake 1000x over;
# float32 (rounding amplified by Adam on tiny gradients) uses at most 8% of
# (1e-3, 1e-5).  Integers (counters, indices) compare exactly.
TOLERANCES: dict[str, tuple[float, float]] = {
    "float64": (1e-9, 1e-12),
    "float32": (1e-3, 1e-5),
}
EXIT_OK, EXIT_MISMATCH, EXIT_STRUCTURE = 0, 1, 2
# D-131: child of the root seed that draws the synthetic minibatches of the
# update mode; far from train.STREAMS (0..6, appended in order) so it never collides.
BATCH_STREAM = 100
TERMINATED_P = 0.25  # D-131: fraction of real ends in synthetic batches (exercises 1 - d)
OPTIMIZERS = ("actor", "critic")
STEPS = 3  # default K of the update mode: enough to see Adam's moments carry over
INT_DTYPE = np.dtype(np.int64)


# ============================================================== the trace
@dataclass
class Trace:
    """An ordered set of named tensors with the metadata of docs/golden-format.md.

    Attributes
    ----------
    tensors : dict[str, numpy.ndarray]
        Name -> tensor, in the order the computation produces them.
    kinds : dict[str, dict]
        Kind -> ``{"dims": [...], "meaning": str, "equation": str}``.
    tensor_kinds : dict[str, tuple[str, int | None]]
        Name -> (kind, step index or None).
    meta : dict
        Format, configuration, derived constants, layout.
    """

    tensors: dict[str, np.ndarray] = field(default_factory=dict)
    kinds: dict[str, dict] = field(default_factory=dict)
    tensor_kinds: dict[str, tuple[str, int | None]] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def add(self, prefix: str, step: int | None, kind: str, value, doc) -> None:
        """Append ``prefix + kind`` (a copy) with the kind's ``(dims, meaning, equation)``."""
        name = prefix + kind
        if name in self.tensors:
            raise ValueError(f"trace: tensor {name!r} added twice")
        arr = np.array(value, copy=True)
        dims, meaning, equation = doc
        if arr.ndim != len(dims):
            raise ValueError(f"trace: {name} has shape {arr.shape}, kind dims {dims}")
        self.tensors[name] = arr
        self.tensor_kinds[name] = (kind, step)
        self.kinds.setdefault(kind, {"dims": list(dims), "meaning": meaning, "equation": equation})


def _npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """An uncompressed ``.npz`` whose bytes depend on the tensors only (D-135).

    ``numpy.savez`` stamps each member with the current time; here every
    member carries the fixed zip date 1980-01-01 and mode 0644.
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name, a in arrays.items():
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asarray(a, order="C"), allow_pickle=False)
    return buf.getvalue()


def tensor_sha256(a: np.ndarray) -> str:
    """SHA-256 of a tensor's C-order bytes (the manifest's checksum)."""
    return hashlib.sha256(np.asarray(a, order="C").tobytes()).hexdigest()


def trace_paths(path) -> tuple[Path, Path]:
    """``(<stem>.npz, <stem>.json)`` for a stem or either file of a trace."""
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".npz", ".json") else p
    return stem.with_name(stem.name + ".npz"), stem.with_name(stem.name + ".json")


def manifest_of(trace: Trace) -> dict:
    """The JSON manifest of ``trace`` (docs/golden-format.md, "Manifest")."""
    entries = []
    for name, a in trace.tensors.items():
        kind, step = trace.tensor_kinds[name]
        entry = {"name": name, "kind": kind, "step": step, "shape": list(a.shape)}
        entry |= {"dtype": str(a.dtype), "sha256": tensor_sha256(a)}
        entries.append(entry)
    return {**trace.meta, "kinds": trace.kinds, "tensors": entries}


def write_trace(trace: Trace, path) -> tuple[Path, Path]:
    """Write ``<stem>.npz`` and ``<stem>.json`` atomically; returns both paths."""
    npz, js = trace_paths(path)
    npz.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(npz, _npz_bytes(trace.tensors))
    write_json(js, manifest_of(trace))
    return npz, js


def read_arrays(path) -> dict[str, np.ndarray]:
    """Every tensor of a trace's ``.npz`` (no pickle), in file order."""
    npz, _ = trace_paths(path)
    if not npz.is_file():
        raise ValueError(f"trace: {npz} does not exist")
    with np.load(npz, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def read_manifest(path) -> dict:
    """A trace's manifest, its format name and major version checked (D-130)."""
    _, js = trace_paths(path)
    if not js.is_file():
        raise ValueError(f"trace: manifest {js} does not exist")
    with open(js, encoding="utf-8") as f:
        man = json.load(f)
    if man.get("format") != FORMAT_NAME:
        raise ValueError(f"{js}: expected format {FORMAT_NAME!r}, got {man.get('format')!r}")
    major = str(man.get("format_version", "")).split(".")[0]
    if major != FORMAT_VERSION.split(".")[0]:
        raise ValueError(
            f"{js}: format version {man.get('format_version')!r}; this reader reads "
            f"{FORMAT_VERSION.split('.')[0]}.x"
        )
    return man


# ========================================================== kind catalogue
_NETS = {
    "policy": "policy MLP_phi^i([o^i, z]) -> [m, l_raw] of every agent (D-67)",
    "qxi": "variational mean net mu_xi^i([o^i, o^j, a^i, onehot_N(j)]), tanh head (D-69)",
    "q": "twin critics Q^{i,k}, network (k-1) N + i of the stack (D-68)",
    "v": "value nets V_psi^i",
}
_STACK_DIM = {"policy": "N", "qxi": "N", "q": "2N", "v": "N"}

_STEP_KINDS: dict[str, tuple[tuple[str, ...], str, str]] = {
    "batch/x": (("B", "X"), "critic input x_t", "Algorithm 1 (minibatch of D)"),
    "batch/obs": (("N", "B", "O"), "observations o^i_t", "Algorithm 1 (minibatch of D)"),
    "batch/actions": (("N", "B", "A"), "buffer actions a^i_t", "eq:loss_critic1 (Sec. 4.1)"),
    "batch/rewards": (("N", "B"), "rewards r^i_t", "eq:loss_critic2 (Sec. 4.1)"),
    "batch/x_next": (("B", "X"), "x_{t+1}", "eq:loss_critic2 (Sec. 4.1)"),
    "batch/obs_next": (("N", "B", "O"), "o^i_{t+1} (I-SAC's V_bar input)", "eq:loss_critic2"),
    "batch/terminated": (("B",), "d_t: 1 real end, 0 otherwise", "eq:loss_critic2, D-76"),
    "noise/z": (("B", "Z"), "shared latent z_b ~ N(0, I)", "eq:monte_policy (Sec. 4.1)"),
    "noise/eps": (("N", "B", "A"), "policy noise eps^i_b ~ N(0, I)", "Sec. 4.1 (reparam.)"),
    "noise/z_extra": (("L-1", "B", "Z"), "latents z^2..z^L of the nce estimator", "D-62"),
    "actor/mu": (("N", "L", "B", "A"), "policy mean m at [o^i, z^l]", "notes 1.4 item 2"),
    "actor/log_std": (("N", "L", "B", "A"), "clamped log-std l at [o^i, z^l]", "D-05"),
    "actor/u": (("N", "B", "A"), "pre-tanh u = m + exp(l) eps (generating z)", "Sec. 4.1"),
    "actor/actions": (("N", "B", "A"), "fresh actions a~ = tanh(u)", "Sec. 4.1"),
    "actor/log_pi": (("N", "B"), "log pi^i(a~^i | o^i) estimate", "eq:monte_policy, D-62"),
    "actor/q1": (("N", "B"), "Q^{i,1}(x, a~)", "eq:loss_actor_va, eq:practical_value"),
    "actor/q2": (("N", "B"), "Q^{i,2}(x, a~)", "eq:practical_value (Q_min)"),
    "actor/qxi_mean": (("N", "N-1", "B", "A"), "mu^{i->j} at a~^i", "Sec. 4 (q_xi)"),
    "actor/log_q_b": (("N", "N-1", "B"), "term (b) lambda^{j|i}", "eq:qxiiij (b)"),
    "actor/log_q_a": (("N", "N-1", "B"), "term (a) lambda^{i|j} (net xi^j)", "eq:qxiiij (a)"),
    "actor/mi": (("N", "B"), "M^i = sum_j lambda^{i|j} + lambda^{j|i}", "eq:practical_value"),
    "loss/actor": (("N",), "actor + variational loss of agent i", "eq:loss_actor_va"),
    "value/v_hat": (("N", "B"), "V target V_hat^i (a constant)", "eq:practical_value"),
    "value/v": (("N", "B"), "V_psi^i(x)", "eq:practical_value"),
    "loss/v": (("N",), "value loss of agent i", "eq:practical_value (Sec. 4.1)"),
    "critic/v_bar_next": (("N", "B"), "target value V_psibar^i(x')", "eq:loss_critic2"),
    "critic/q_hat": (("N", "B"), "Q target r + gamma (1 - d) V_bar(x')", "eq:loss_critic2"),
    "critic/q": (("C", "N", "B"), "Q^{i,k}(x, a) at buffer actions", "eq:loss_critic1"),
    "loss/q": (("C", "N"), "critic loss of Q^{i,k}", "eq:loss_critic1 (Sec. 4.1)"),
}
_EQUATIONS = {
    "before": "D-03 (initialisation), then the previous step's after",
    "after": "Adam (D-04); target: Polyak average (Algorithm 1, D-63)",
    "grad": "d loss / d parameter: eq:loss_actor_va (actor), "
    "eq:practical_value + eq:loss_critic1 (critic)",
    "adam": "Adam, Kingma & Ba with bias correction (D-04)",
}


def _param_doc(buf: str, name: str, what: str, equation: str) -> tuple[tuple[str, ...], str, str]:
    """``(dims, meaning, equation)`` of the parameter-shaped tensor ``name`` of ``buf``."""
    net, tensor = name.split("/")
    layer = int(tensor[1:])
    dims = (_STACK_DIM[net], f"in{layer}" if tensor[0] == "W" else "1", f"out{layer}")
    part = "weight (y = x W + b)" if tensor[0] == "W" else "bias"
    who = "target value nets V_psibar^i" if buf == "target" else _NETS[net]
    return dims, f"{what}: {who}, layer {layer} {part}", equation


# ======================================================== one traced step
def _add_params(trace: Trace, prefix: str, step, head: str, state: TrainState) -> None:
    """Every parameter tensor of ``state`` (actor, critic, target) under ``head/`` (D-138)."""
    bufs = {**state.params, "target": state.target}
    for buf, flat in bufs.items():
        for name in flat.names():
            doc = _param_doc(buf, name, f"parameters {head} the step", _EQUATIONS[head])
            trace.add(prefix, step, f"{head}/{buf}/{name}", flat[name], doc)


def _add_adam(trace: Trace, prefix: str, step, head: str, state: TrainState) -> None:
    """Adam moments (per parameter tensor) and step counters of both optimizers."""
    for k in OPTIMIZERS:
        layout = state.params[k]
        for moment in ("m", "v"):
            moments = layout.with_flat(getattr(state.adam[k], moment))
            what = f"Adam {'first' if moment == 'm' else 'second'} moment {moment} {head} the step"
            for name in layout.names():
                doc = _param_doc(k, name, what, _EQUATIONS["adam"])
                trace.add(prefix, step, f"{head}/adam_{moment}/{k}/{name}", moments[name], doc)
        doc = ((), f"Adam step counter t of the {k} optimizer", "D-04")
        trace.add(prefix, step, f"{head}/adam_t/{k}", np.int64(state.adam[k].t), doc)


def _add_inputs(trace: Trace, prefix: str, step, batch: Batch, noise: Noise) -> None:
    """The minibatch and the noise of one step, in the order of their dataclass fields."""
    for group, value in (("batch", batch), ("noise", noise)):
        for f in dataclasses.fields(value):
            kind = f"{group}/{f.name}"
            trace.add(prefix, step, kind, getattr(value, f.name), _STEP_KINDS[kind])


def policy_heads(state: TrainState, obs: np.ndarray, noise: Noise, cfg: VM3ACConfig):
    """Policy heads at every latent, ``mu, log_std (N, L, B, A)``, and ``u (N, B, A)``.

    The same public functions the actor loss uses (``policy_input``,
    ``policy_forward``), latents in the order of ``latent_stack`` (the
    generating z first); ``u = m + exp(l) eps`` at the generating z.
    """
    n, b, _ = obs.shape
    z_all = latent_stack(noise)  # (L, B, Z)
    n_lat, z_dim = z_all.shape[0], z_all.shape[2]
    obs_rep = np.concatenate([obs] * n_lat, axis=1)  # (N, L B, O)
    inp = policy_input(obs_rep, z_all.reshape(n_lat * b, z_dim))  # (N, L B, O + Z)
    mu, log_std, _ = policy_forward(state.params["actor"].group("policy"), inp, cfg)
    mu = mu.reshape(n, n_lat, b, -1)  # (N, L, B, A)
    log_std = log_std.reshape(n, n_lat, b, -1)  # (N, L, B, A)
    u = mu[:, 0] + np.exp(log_std[:, 0]) * noise.eps  # (N, B, A)
    return mu, log_std, u


def actor_intermediates(state: TrainState, batch: Batch, noise: Noise, cfg, dims: Dims):
    """Kinds ``actor/*`` of one step, in computation order (MI kinds iff ``cfg.uses_mi``).

    From ``losses.actor_loss`` (fresh actions, log pi, both critics at the
    fresh actions, terms (b) and (a), M^i) and the forward functions of
    :mod:`vm3ac_ref.networks` (policy heads, q_xi means).
    """
    actor, critic, n = state.params["actor"], state.params["critic"], dims.n_agents
    _, _, aux = actor_loss(actor, critic, batch.obs, batch.x, noise, cfg, dims)
    mu, log_std, u = policy_heads(state, batch.obs, noise, cfg)
    out = {"actor/mu": mu, "actor/log_std": log_std, "actor/u": u, "actor/actions": aux.actions}
    out |= {"actor/log_pi": aux.log_pi, "actor/q1": aux.q1, "actor/q2": aux.q2}
    if cfg.uses_mi:
        qxi_mu, _ = mlp_apply(actor.group("qxi"), qxi_input(batch.obs, aux.actions), "tanh")
        out["actor/qxi_mean"] = qxi_mu.reshape(n, n - 1, *aux.actions.shape[1:])  # (N, N-1, B, A)
        out |= {"actor/log_q_b": aux.lam, "actor/log_q_a": aux.const.lam_a, "actor/mi": aux.mi}
    return out


def critic_intermediates(state: TrainState, batch: Batch, cfg, dims: Dims, losses: Mapping):
    """Kinds ``value/*``, ``critic/*`` and ``loss/*`` of one step, in computation order.

    ``losses`` is ``update.compute_gradients``'s (the losses, ``v_hat``,
    ``q_hat``); V, V_bar and both critics are re-evaluated with the forward
    functions of :mod:`vm3ac_ref.networks`.
    """
    critic, n, cen = state.params["critic"], dims.n_agents, cfg.centralized
    out = {"loss/actor": losses["loss_actor"], "value/v_hat": losses["v_hat"]}
    out["value/v"], _ = scalar_forward(
        critic.group("v"), stack_input(v_input(batch.x, batch.obs, cen), n)
    )
    out["loss/v"] = losses["loss_v"]
    v_next_in = stack_input(v_input(batch.x_next, batch.obs_next, cen), n)  # (N, B, .)
    out["critic/v_bar_next"], _ = scalar_forward(state.target.group("v"), v_next_in)  # (N, B)
    out["critic/q_hat"] = losses["q_hat"]
    q_in = stack_input(q_input(batch.x, batch.obs, batch.actions, cen), 2 * n)  # (2N, B, .)
    q, _ = scalar_forward(critic.group("q"), q_in)  # (2N, B)
    out |= {"critic/q": q.reshape(2, n, -1), "loss/q": losses["loss_q"]}  # (2, N, B), (2, N)
    return out


def trace_update(
    trace: Trace,
    prefix: str,
    step: int,
    state: TrainState,
    batch: Batch,
    noise: Noise,
    cfg: VM3ACConfig,
    dims: Dims,
) -> TrainState:
    """Append every tensor of one gradient step to ``trace``; return the new state.

    Order (docs/golden-format.md Sec. 4; what is recorded: D-137): inputs, parameters
    and Adam state before, intermediates, gradients, Adam state after,
    parameters after (batch, noise first).  Gradients and losses are ``update.compute_gradients``'s;
    the new state is ``update.update_step``'s own.
    """
    _add_inputs(trace, prefix, step, batch, noise)
    _add_params(trace, prefix, step, "before", state)
    _add_adam(trace, prefix, step, "before", state)
    grads, losses = compute_gradients(state, batch, noise, cfg, dims)
    values = actor_intermediates(state, batch, noise, cfg, dims)
    values |= critic_intermediates(state, batch, cfg, dims, losses)
    for kind, value in values.items():
        trace.add(prefix, step, kind, value, _STEP_KINDS[kind])
    for k in OPTIMIZERS:
        for name in grads[k].names():
            doc = _param_doc(k, name, "gradient", _EQUATIONS["grad"])
            trace.add(prefix, step, f"grad/{k}/{name}", grads[k][name], doc)
    new_state, _ = update_step(state, batch, noise, cfg, dims)
    _add_adam(trace, prefix, step, "after", new_state)
    _add_params(trace, prefix, step, "after", new_state)
    return new_state


# ============================================================ update mode
def synthetic_batch(rng: np.random.Generator, batch_size: int, dims: Dims, dtype) -> Batch:
    """A minibatch drawn from the documented law of D-131 (update mode).

    Drawn in the order of :class:`Batch`'s fields, float64, then stored in
    ``dtype``: ``x, obs, rewards, x_next, obs_next ~ N(0, 1)``, ``actions ~
    U(-1, 1)``, ``terminated ~ Bernoulli(TERMINATED_P)`` as 1.0 / 0.0.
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


def check_config(config: RunConfig) -> None:
    """Golden traces cover VM3-AC and its reductions (one code path); refuse anything else."""
    if not isinstance(config, RunConfig) or not isinstance(config.algo, VM3ACConfig):
        got = type(getattr(config, "algo", config)).__name__
        raise ValueError(
            f"golden traces: expected a RunConfig of one of {VM3AC_ALGOS} (VM3ACConfig), got {got}"
        )


def _base_meta(mode: str, config: RunConfig, dims: Dims, state: TrainState, command) -> dict:
    """Format, provenance, configuration, derived constants and layout of a trace."""
    cfg, n = config.algo, dims.n_agents
    adam = AdamConfig(lr=cfg.lr)
    derived = {"uses_mi": cfg.uses_mi, "latent_dim": cfg.latent_dim}
    derived |= {"temperature": cfg.temperature, "centralized": cfg.centralized}
    derived |= {"mi_coefficient": cfg.mi_coefficient(n), "n_latents": n_latents(cfg)}
    derived |= {"adam": dataclasses.asdict(adam)}
    bufs = {**state.params, "target": state.target}
    layout = {
        k: [
            {"name": nm, "shape": list(f.shapes[nm]), "offset": f.offsets[nm][0]}
            for nm in f.names()
        ]
        for k, f in bufs.items()
    }
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "package_version": vm3ac_ref.__version__,
        "mode": mode,
        "command": command,
        "config": config.to_dict(),
        "dims": dataclasses.asdict(dims),
        "derived": derived,
        "layout": layout,
    }


def export_update_trace(config: RunConfig, dims: Dims, steps: int, command=None) -> Trace:
    """K = ``steps`` gradient steps from the seed's initial parameters (D-131).

    Streams of the root seed ``config.train.seed``: ``init`` (train.py's
    ``init`` stream, so the parameters equal those of a training run with
    this seed), ``update`` (the noise, as in training) and ``BATCH_STREAM``
    (the synthetic minibatches).
    """
    from vm3ac_ref.train import stream_seed

    check_config(config)
    if isinstance(steps, bool) or int(steps) < 1:
        raise ValueError(f"steps: expected an int >= 1, got {steps!r}")
    cfg, seed = config.algo, config.train.seed
    state = init_state(np.random.default_rng(stream_seed(seed, "init")), dims, cfg)
    noise_rng = np.random.default_rng(stream_seed(seed, "update"))
    batch_rng = np.random.default_rng(child_seed(np.random.SeedSequence(seed), BATCH_STREAM))
    trace = Trace(meta=_base_meta("update", config, dims, state, command) | {"steps": int(steps)})
    with threadpool_limits(limits=config.train.blas_threads, user_api="blas"):  # D-135
        for k in range(int(steps)):
            batch = synthetic_batch(batch_rng, cfg.batch_size, dims, cfg.dtype)
            noise = sample_noise(noise_rng, cfg.batch_size, dims, cfg)
            state = trace_update(trace, f"update/{k}/", k, state, batch, noise, cfg, dims)
    return trace


# ============================================================= train mode
_ENV_KINDS: dict[str, tuple[tuple[str, ...], str, str]] = {
    "reset_seed": ((), "seed of env.reset at this episode start", "D-94 (env stream)"),
    "explore/uniform": (("N", "A"), "warm-up action a_t ~ U(-1, 1)", "D-64"),
    "explore/z": (("1", "Z"), "acting latent z_t ~ N(0, I)", "Algorithm 1"),
    "explore/eps": (("N", "1", "A"), "acting policy noise eps_t", "Algorithm 1"),
    "x": (("X",), "x_t", "Algorithm 1 (stored transition)"),
    "obs": (("N", "O"), "o^i_t, the observation acted on", "Algorithm 1"),
    "action": (("N", "A"), "a_t as executed, in [-1, 1]", "Algorithm 1"),
    "reward": (("N",), "r^i_t", "Algorithm 1"),
    "x_next": (("X",), "x_{t+1}", "Algorithm 1"),
    "obs_next": (("N", "O"), "o^i_{t+1}", "Algorithm 1"),
    "terminated": ((), "1.0 for a real end", "D-76"),
    "truncated": ((), "1 for a time-limit end (bootstraps)", "D-76"),
}
_REPLAY_KINDS = {
    "replay/indices": (("B",), "buffer slots of the minibatch", "D-91"),
    "replay/env_step": ((), "environment steps taken before this update", "D-64"),
}


def _acting_noise(run, copies: dict, t: int) -> dict[str, np.ndarray]:
    """The random numbers ``train.choose_action`` drew at step ``t``, redrawn from copies.

    Warm-up: ``explore.uniform(-1, 1, (N, A))``; after: ``latent`` gives
    ``z (1, Z)``, then ``explore`` gives ``eps (N, 1, A)`` (D-64).
    """
    N, A, dt = run.dims.n_agents, run.dims.act_dim, np.dtype(run.config.algo.dtype)
    if t < run.config.train.warmup_steps:
        return {"explore/uniform": copies["explore"].uniform(-1.0, 1.0, size=(N, A)).astype(dt)}
    z = copies["latent"].standard_normal((1, run.config.algo.latent_dim), dtype=dt)  # (1, Z)
    eps = copies["explore"].standard_normal((N, 1, A), dtype=dt)  # (N, 1, A)
    return {"explore/z": z, "explore/eps": eps}


def _add_env_step(trace: Trace, run, copies: dict, t: int, starting: bool) -> None:
    """Append the acting noise and the stored transition of environment step ``t``."""
    from vm3ac_ref.evaluate import ENV_SEED_HIGH

    prefix = f"env/{t}/"
    if starting:
        seed = np.int64(copies["env"].integers(0, ENV_SEED_HIGH))
        trace.add(prefix, t, "reset_seed", seed, _ENV_KINDS["reset_seed"])
    for kind, value in _acting_noise(run, copies, t).items():
        trace.add(prefix, t, kind, value, _ENV_KINDS[kind])
    a, slot = run.buffer.arrays, (run.buffer.ptr - 1) % run.buffer.capacity
    values = {"x": a["x"][slot], "obs": a["obs"][:, slot], "action": a["actions"][:, slot]}
    values |= {"reward": a["rewards"][:, slot], "x_next": a["x_next"][slot]}
    values |= {"obs_next": a["obs_next"][:, slot], "terminated": a["terminated"][slot]}
    values["truncated"] = np.int64(a["truncated"][slot])
    for kind, value in values.items():
        trace.add(prefix, t, kind, value, _ENV_KINDS[kind])


def _traced_replay_update(trace: Trace, run) -> None:
    """One gradient step of ``train.update_block``, traced, with its replay indices."""
    cfg, B = run.config.algo, run.config.algo.batch_size
    u = run.state.n_updates
    prefix = f"update/{u}/"
    idx = copy.deepcopy(run.rngs["replay"]).integers(0, run.buffer.size, size=B)  # (B,), D-91
    batch = run.buffer.sample(run.rngs["replay"], B)
    noise = sample_noise(run.rngs["update"], B, run.dims, cfg)
    trace.add(prefix, u, "replay/indices", idx.astype(INT_DTYPE), _REPLAY_KINDS["replay/indices"])
    trace.add(prefix, u, "replay/env_step", np.int64(run.step), _REPLAY_KINDS["replay/env_step"])
    run.state = trace_update(trace, prefix, u, run.state, batch, noise, cfg, run.dims)


def _traced_advance(trace: Trace, run, env) -> None:
    """``train.advance`` with every environment step and gradient step traced (D-136)."""
    from vm3ac_ref import train

    t = run.step
    copies = {k: copy.deepcopy(run.rngs[k]) for k in ("env", "explore", "latent")}
    starting = run.episode is None
    done = train.env_step(run, env)
    _add_env_step(trace, run, copies, t, starting)
    if train.updates_due(run):
        for _ in range(run.config.train.updates_per_block):
            _traced_replay_update(trace, run)
    if done:
        train.end_episode(run)


def export_training_trace(config: RunConfig, env_steps: int, env_factory=None, command=None):
    """A trace of a short real training run of ``env_steps`` environment steps (D-136).

    The loop is ``train.py``'s (its ``new_run``, ``env_step`` and schedule);
    no evaluation and no checkpoint.  Raises ValueError when the run takes no
    gradient step (``warmup_steps`` too large for ``env_steps``).
    Returns ``(trace, run)``; ``run`` is the finished run (for checks).
    """
    from vm3ac_ref import train

    check_config(config)
    if isinstance(env_steps, bool) or int(env_steps) < 1:
        raise ValueError(f"env_steps: expected an int >= 1, got {env_steps!r}")
    if env_factory is None:
        train.check_env_name(config.train.env)
    env = (env_factory or train.default_env_factory)(config)
    try:
        with threadpool_limits(limits=config.train.blas_threads, user_api="blas"):  # D-135
            run = train.new_run(config, train.env_dims(env))
            trace = Trace(meta=_base_meta("train", config, run.dims, run.state, command))
            for _ in range(int(env_steps)):
                _traced_advance(trace, run, env)
    finally:
        env.close()
    if run.state.n_updates == 0:
        raise ValueError(
            f"train mode: no gradient step in {env_steps} environment steps "
            f"(warmup_steps={config.train.warmup_steps}); lower warmup_steps or add steps"
        )
    trace.meta |= {"env_steps": int(env_steps), "steps": run.state.n_updates}
    return trace, run


# ================================================================ compare
@dataclass(frozen=True)
class TensorCheck:
    """The comparison of one tensor (docs/golden-format.md, "Compare").

    ``worst`` is the element with the largest ``|c - r| / (atol + rtol |r|)``;
    ``abs_err``/``rel_err`` are its errors, ``max_abs``/``max_rel`` the
    tensor's largest (``rel = |c - r| / |r|``, inf where ``r = 0 != c``).
    """

    name: str
    kind: str
    step: int | None
    dims: tuple[str, ...]
    shape: tuple[int, ...]
    dtype: str
    rtol: float
    atol: float
    n_bad: int
    worst: tuple[int, ...]
    ref_value: float
    cand_value: float
    abs_err: float
    rel_err: float
    max_abs: float
    max_rel: float
    usage: float

    @property
    def ok(self) -> bool:
        """Whether every element is within tolerance."""
        return self.n_bad == 0


@dataclass
class Comparison:
    """Structural errors (missing, extra, shape, dtype) and per-tensor checks, in order."""

    reference: str
    candidate: str
    n_agents: int
    structure: list[str]
    checks: list[TensorCheck]

    @property
    def first(self) -> TensorCheck | None:
        """The first tensor beyond tolerance, in the reference's order."""
        return next((c for c in self.checks if not c.ok), None)

    @property
    def exit_status(self) -> int:
        """0 all match; 1 some value beyond tolerance; 2 a structural error (D-133)."""
        if self.structure:
            return EXIT_STRUCTURE
        return EXIT_OK if self.first is None else EXIT_MISMATCH


def tolerance_for(kind: str, dtype: str, overrides: Mapping[str, tuple[float, float]] | None):
    """``(rtol, atol)`` of a tensor: a kind glob of ``overrides``, its dtype's, or the default.

    Integer tensors compare exactly (0, 0) unless a kind glob says otherwise.
    """
    overrides = overrides or {}
    for pattern, tol in overrides.items():
        if pattern not in TOLERANCES and fnmatch.fnmatchcase(kind, pattern):
            return tol
    if dtype in overrides:
        return overrides[dtype]
    return TOLERANCES.get(dtype, (0.0, 0.0))


def _errors(r: np.ndarray, c: np.ndarray, rtol: float, atol: float):
    """Elementwise ``|c - r|``, ``|c - r| / |r|`` and ``|c - r| / (atol + rtol |r|)``, float64."""
    r64, c64 = r.astype(np.float64), c.astype(np.float64)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        err = np.abs(c64 - r64)
        same = (r64 == c64) | (np.isnan(r64) & np.isnan(c64))
        err = np.where(same, 0.0, np.where(np.isnan(err), np.inf, err))
        tol = atol + rtol * np.abs(r64)
        usage = np.where(err == 0.0, 0.0, np.where(tol > 0, err / tol, np.inf))
        rel = np.where(err == 0.0, 0.0, err / np.abs(r64))
    return err, rel, usage


def check_tensor(
    name: str, kind: str, step, dims, r: np.ndarray, c: np.ndarray, tol
) -> TensorCheck:
    """Compare one candidate tensor with the reference (same shape and dtype)."""
    rtol, atol = tol
    err, rel, usage = _errors(r, c, rtol, atol)
    bad = usage > 1.0
    worst = np.unravel_index(int(np.argmax(usage)), r.shape) if r.size else ()
    worst = tuple(int(i) for i in worst)
    pick = (lambda a: float(a[worst])) if r.size else (lambda a: 0.0)
    return TensorCheck(
        name, kind, step, tuple(dims), tuple(r.shape), str(r.dtype), rtol, atol,
        int(bad.sum()), worst, pick(r), pick(c), pick(err), pick(rel),
        float(err.max(initial=0.0)), float(rel.max(initial=0.0)), float(usage.max(initial=0.0)),
    )  # fmt: skip


def _selected(man: dict, select) -> list[dict]:
    """Manifest entries whose name matches one of the ``select`` globs (all if None)."""
    entries = man["tensors"]
    if not select:
        return entries
    return [e for e in entries if any(fnmatch.fnmatchcase(e["name"], g) for g in select)]


def _structure(entries: list[dict], cand: Mapping[str, np.ndarray], select) -> list[str]:
    """Messages for missing and extra tensors, wrong shapes and wrong dtypes (D-133)."""
    known = {e["name"] for e in entries}
    msgs = [f"missing tensor {e['name']} (expected {_describe(e)})" for e in entries
            if e["name"] not in cand]  # fmt: skip
    in_scope = [n for n in cand if not select or any(fnmatch.fnmatchcase(n, g) for g in select)]
    msgs += [f"extra tensor {n} (not in the reference)" for n in in_scope if n not in known]
    for e in entries:
        c = cand.get(e["name"])
        if c is None:
            continue
        if list(c.shape) != list(e["shape"]):
            msgs.append(f"wrong shape for {e['name']}: expected {_describe(e)}, got {c.shape}")
        elif str(c.dtype) != e["dtype"]:
            msgs.append(f"wrong dtype for {e['name']}: expected {e['dtype']}, got {c.dtype}")
    return msgs


def _describe(entry: dict) -> str:
    """``"dtype (shape)"`` of a manifest entry."""
    return f"{entry['dtype']} {tuple(entry['shape'])}"


def _read_reference(reference) -> tuple[dict, dict[str, np.ndarray]]:
    """Manifest and tensors of the reference, each tensor checked against its SHA-256."""
    man, ref = read_manifest(reference), read_arrays(reference)
    for e in man["tensors"]:
        a = ref.get(e["name"])
        if a is None or tensor_sha256(a) != e["sha256"]:
            raise ValueError(
                f"reference {trace_paths(reference)[0]}: tensor {e['name']} is missing or "
                "differs from its manifest checksum (corrupt or edited reference)"
            )
    return man, ref


def _read_candidate(candidate) -> tuple[dict[str, np.ndarray], str]:
    """A candidate's tensors (and a label); its manifest is optional but checked if present."""
    if isinstance(candidate, Mapping):
        return dict(candidate), "<arrays>"
    if trace_paths(candidate)[1].is_file():
        read_manifest(candidate)
    return read_arrays(candidate), str(trace_paths(candidate)[0])


def compare_traces(reference, candidate, overrides=None, select=None) -> Comparison:
    """Compare a candidate trace with the reference, tensor by tensor in order (D-133, D-134).

    ``reference``: a trace path (manifest and ``.npz``, checksums verified).
    ``candidate``: a trace path (its ``.npz`` is required; its manifest is
    optional) or a mapping name -> array.  ``overrides``: pattern ->
    ``(rtol, atol)``, the pattern a dtype name or a kind glob.  ``select``:
    name globs restricting the comparison (e.g. ``["update/*"]`` for a port
    of the update alone checked against a training-run trace).
    """
    man, ref = _read_reference(reference)
    cand, cand_name = _read_candidate(candidate)
    entries = _selected(man, select)
    structure = _structure(entries, cand, select)
    checks = []
    for e in entries:
        c = cand.get(e["name"])
        if c is None or list(c.shape) != list(e["shape"]) or str(c.dtype) != e["dtype"]:
            continue
        tol = tolerance_for(e["kind"], e["dtype"], overrides)
        dims = man["kinds"][e["kind"]]["dims"]
        checks.append(check_tensor(e["name"], e["kind"], e["step"], dims, ref[e["name"]], c, tol))
    n_agents = int(man["dims"]["n_agents"])
    return Comparison(str(trace_paths(reference)[0]), cand_name, n_agents, structure, checks)


def locate(dims, index, n_agents: int) -> str:
    """Human form of an element index: agent, critic, partner and sample it belongs to.

    Dimension tokens (docs/golden-format.md): ``N`` agent i; ``2N`` the twin
    critic stack, index ``(k-1) N + i``; ``C`` critic k - 1; ``N-1`` the
    partner slot m of agent i, ``j = m + [m >= i]``; ``B`` sample.
    """
    parts, agent = [], None
    for tok, i in zip(dims, index, strict=True):
        if tok == "N":
            agent = i
            parts.append(f"agent {i}")
        elif tok == "2N":
            agent = i % n_agents
            parts.append(f"critic {i // n_agents + 1} of agent {agent}")
        elif tok == "C":
            parts.append(f"critic {i + 1}")
        elif tok == "N-1":
            j = "?" if agent is None else i + (i >= agent)
            parts.append(f"partner j = {j}")
        elif tok == "B":
            parts.append(f"sample {i}")
    return ", ".join(parts) if parts else "-"


def _where(check: TensorCheck) -> str:
    """``"update k"`` or ``"environment step t"``."""
    head = check.name.split("/")[0]
    return f"{'environment step' if head == 'env' else head} {check.step}"


def _first_report(first: TensorCheck, n_agents: int) -> list[str]:
    """The report's lines on the first tensor beyond tolerance."""
    idx = "[" + ", ".join(map(str, first.worst)) + "]"
    return [
        f"FIRST TENSOR BEYOND TOLERANCE: {first.name}",
        f"  {_where(first)}, kind {first.kind}",
        f"  shape {first.shape} ({', '.join(first.dims) or 'scalar'}), dtype {first.dtype}",
        f"  worst element {idx}: {locate(first.dims, first.worst, n_agents)}",
        f"  reference {first.ref_value:.17g}, candidate {first.cand_value:.17g}",
        f"  abs error {first.abs_err:.3e}, rel error {first.rel_err:.3e} "
        f"(tolerance {first.atol:g} + {first.rtol:g} |r|)",
        f"  elements beyond tolerance: {first.n_bad} of {int(np.prod(first.shape))}",
    ]


def summary_rows(checks: list[TensorCheck]) -> list[dict]:
    """One row per kind, in order: tensors, failures, max errors, tolerance used, first bad step."""
    rows: dict[str, dict] = {}
    for c in checks:
        r = rows.get(c.kind)
        if r is None:
            r = rows[c.kind] = {"kind": c.kind, "tensors": 0, "failed": 0, "max_abs": 0.0}
            r |= {"max_rel": 0.0, "usage": 0.0, "first_step": None}
        r["tensors"] += 1
        r["failed"] += int(not c.ok)
        r["max_abs"], r["max_rel"] = max(r["max_abs"], c.max_abs), max(r["max_rel"], c.max_rel)
        r["usage"] = max(r["usage"], c.usage)
        if not c.ok and r["first_step"] is None:
            r["first_step"] = c.step
    return list(rows.values())


SUMMARY_HEADER = "tensors failed  max abs err  max rel err  tol used  first bad"


def format_report(cmp: Comparison) -> str:
    """The text report of ``vm3ac golden compare``."""
    lines = [f"reference: {cmp.reference}", f"candidate: {cmp.candidate}"]
    tols = ", ".join(f"{d} rtol={r:g} atol={a:g}" for d, (r, a) in TOLERANCES.items())
    lines.append(f"default tolerances (|c - r| <= atol + rtol |r|): {tols}")
    for msg in cmp.structure:
        lines.append(f"STRUCTURE ERROR: {msg}")
    first = cmp.first
    if first is not None:
        lines += _first_report(first, cmp.n_agents)
    width = max([len(r["kind"]) for r in summary_rows(cmp.checks)] + [4])
    lines.append(
        f"{'kind':<{width}}  tensors failed  max abs err  max rel err  tol used  first bad"
    )
    for r in summary_rows(cmp.checks):
        bad = "-" if r["first_step"] is None else str(r["first_step"])
        lines.append(
            f"{r['kind']:<{width}}  {r['tensors']:>7} {r['failed']:>6}  {r['max_abs']:>11.3e}"
            f"  {r['max_rel']:>11.3e}  {r['usage']:>8.2g}  {bad:>9}"
        )
    n_bad = sum(not c.ok for c in cmp.checks)
    verdict = {EXIT_OK: "PASS", EXIT_MISMATCH: "FAIL", EXIT_STRUCTURE: "ERROR"}[cmp.exit_status]
    lines.append(
        f"{verdict}: {len(cmp.checks)} tensors compared, {n_bad} beyond tolerance, "
        f"{len(cmp.structure)} structural errors"
    )
    return "\n".join(lines)


# ==================================================================== CLI
def _parse_tol(items: list[str]) -> dict[str, tuple[float, float]]:
    """``["float32=1e-3,1e-5", "after/*=1e-8,1e-10"]`` -> ``{pattern: (rtol, atol)}``."""
    out = {}
    for item in items or []:
        pattern, sep, value = item.partition("=")
        parts = value.split(",")
        try:
            if not sep or len(parts) != 2:
                raise ValueError(item)
            rtol, atol = float(parts[0]), float(parts[1])
        except ValueError:
            raise ValueError(f"--tol {item!r}: expected PATTERN=RTOL,ATOL") from None
        if not (rtol >= 0 and atol >= 0):
            raise ValueError(f"--tol {item!r}: tolerances must be >= 0")
        out[pattern] = (rtol, atol)
    return out


def add_golden_subparser(subparsers) -> argparse.ArgumentParser:
    """Add ``golden export`` and ``golden compare`` to a ``vm3ac`` subparsers object."""
    g = subparsers.add_parser("golden", help="export / compare golden traces of update steps")
    sub = g.add_subparsers(dest="golden_command", required=True)
    e = sub.add_parser("export", help="write STEM.npz and STEM.json")
    e.add_argument("--out", required=True, help="trace stem (writes STEM.npz and STEM.json)")
    e.add_argument("--env", default="cn3", help="environment / preset (default cn3)")
    e.add_argument("--algo", choices=VM3AC_ALGOS, default="vm3ac")
    e.add_argument("--seed", type=int, default=0, help="root seed (default 0)")
    e.add_argument("--mode", choices=("update", "train"), default="update")
    e.add_argument("--steps", type=int, help=f"K gradient steps, update mode (default {STEPS})")
    e.add_argument("--env-steps", type=int, dest="env_steps", help="environment steps, train mode")
    e.add_argument("--dtype", choices=("float64", "float32"), help="default float64")
    e.add_argument("--set", nargs="+", action="extend", metavar="FIELD=VALUE", default=[])
    c = sub.add_parser("compare", help="compare CANDIDATE with REFERENCE; exit 0 iff all match")
    c.add_argument("reference", help="reference trace (STEM, STEM.npz or STEM.json)")
    c.add_argument("candidate", help="candidate trace (its .npz; a manifest is optional)")
    c.add_argument("--tol", nargs="+", action="extend", default=[], metavar="PATTERN=RTOL,ATOL",
                   help="tolerance for a dtype (float32=1e-3,1e-5) or a kind glob")  # fmt: skip
    c.add_argument("--select", nargs="+", action="extend", default=[], metavar="GLOB",
                   help="compare only tensors whose name matches (e.g. 'update/*')")  # fmt: skip
    return g


def _overrides(pairs: list[str]) -> dict[str, str]:
    """``--set`` pairs ``field=value`` -> dict (later pairs win)."""
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set {pair!r}: expected field=value")
        out[key.strip()] = value.strip()
    return out


def _command(args) -> str:
    """The export command in canonical form (no ``--out``): the manifest's provenance."""
    parts = ["vm3ac golden export", f"--env {args.env}", f"--algo {args.algo}"]
    parts += [f"--seed {args.seed}", f"--mode {args.mode}"]
    parts.append(
        f"--env-steps {args.env_steps}" if args.mode == "train" else f"--steps {args.steps}"
    )
    parts += [f"--dtype {args.dtype}"] if args.dtype else []
    parts += ["--set " + " ".join(args.set)] if args.set else []
    return " ".join(parts)


def cmd_export(args) -> int:
    """``vm3ac golden export``: resolve the configuration, export, write, print the paths."""
    from vm3ac_ref import train

    overrides = {"dtype": "float64"} | _overrides(args.set) | {"seed": args.seed}
    overrides |= {"dtype": args.dtype} if args.dtype else {}
    config = resolve_config(args.env, args.algo, overrides)
    if args.mode == "train":
        if args.env_steps is None or args.steps is not None:
            raise ValueError("golden export --mode train: give --env-steps (not --steps)")
        trace, _ = export_training_trace(config, args.env_steps, command=_command(args))
    else:
        if args.env_steps is not None:
            raise ValueError("golden export: --env-steps belongs to --mode train")
        args.steps = STEPS if args.steps is None else args.steps
        train.check_env_name(config.train.env)
        env = train.default_env_factory(config)
        dims = train.env_dims(env)
        env.close()
        trace = export_update_trace(config, dims, args.steps, command=_command(args))
    npz, js = write_trace(trace, args.out)
    print(f"wrote {npz} and {js}: {len(trace.tensors)} tensors, {trace.meta['steps']} updates")
    return EXIT_OK


def cmd_compare(args) -> int:
    """``vm3ac golden compare``: print the report, return the exit status (D-133)."""
    cmp = compare_traces(args.reference, args.candidate, _parse_tol(args.tol), args.select)
    print(format_report(cmp))
    return cmp.exit_status


def cmd_golden(args) -> int:
    """Dispatch of ``vm3ac golden export | compare`` (for :mod:`vm3ac_ref.cli`)."""
    return cmd_export(args) if args.golden_command == "export" else cmd_compare(args)


def main(argv: list[str] | None = None) -> int:
    """``python -m vm3ac_ref.golden export|compare ...``: the same as ``vm3ac golden``."""
    import sys

    parser = argparse.ArgumentParser(prog="vm3ac")
    add_golden_subparser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["golden", *(sys.argv[1:] if argv is None else argv)])
    try:
        return cmd_golden(args)
    except ValueError as e:
        print(f"vm3ac golden: error: {e}", file=sys.stderr)
        return EXIT_STRUCTURE


if __name__ == "__main__":
    raise SystemExit(main())
