"""Golden traces of update steps of every algorithm: export and compare (docs/golden-format.md).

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

Every algorithm of the registry (:mod:`vm3ac_ref.algorithms`) is traced the
same way: its record supplies ``init_state``, ``sample_noise``,
``with_latent``, ``update_step`` and the loop hooks; a :class:`TraceSpec`
per module (VM3-AC and its reductions, MADDPG, MAVEN) supplies the kind
catalogue and the intermediates its module computes (D-170..D-172).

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
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import numpy as np
from threadpoolctl import threadpool_limits

import vm3ac_ref
from vm3ac_ref import maddpg, maven, update
from vm3ac_ref._state import flatten_grads
from vm3ac_ref.algorithms import ALGOS, RunConfig, algorithm_for, resolve_config
from vm3ac_ref.batch import Batch, Dims, Noise, n_latents
from vm3ac_ref.config import VM3ACConfig
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.io import atomic_write_bytes, write_json
from vm3ac_ref.losses import actor_loss
from vm3ac_ref.networks import (
    latent_stack,
    policy_forward,
    policy_input,
    q_input,
    qxi_input,
    scalar_forward,
    stack_input,
    v_input,
)
from vm3ac_ref.nn import mlp_apply
from vm3ac_ref.optim import AdamConfig
from vm3ac_ref.seeding import child_seed
from vm3ac_ref.update import TrainState, compute_gradients

FORMAT_NAME = "vm3ac-golden"
# D-130: major.minor; a reader accepts its own major only.  D-170: 1.1 adds the
# MADDPG and MAVEN kinds; a trace carries the lowest version defining its kinds
# (TraceSpec.format_version), so VM3-AC traces still say "1.0".
FORMAT_VERSION = "1.1"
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
OPTIMIZERS = ("actor", "critic")  # the optimizers every algorithm's update step moves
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
# VM3-AC and its reductions (format 1.0; every name, meaning and order unchanged).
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
_VM3AC_TARGET_NETS = {"v": "target value nets V_psibar^i"}

# MADDPG (format 1.1, D-170): Lowe et al. 2017, Sec. 4.1; docs/baselines.md steps 1-4.
_LOWE = "Lowe et al. 2017 Sec. 4.1"
_MADDPG_NETS = {
    "policy": ("N", "policy MLP_phi^i(o^i) -> pre-tanh action, mu^i = tanh(.) (D-110)"),
    "q": ("N", "critic Q^i([x, a^1, ..., a^N]), linear head (D-110)"),
}
_MADDPG_TARGET_NETS = {"policy": "target policies mu'^i", "q": "target critics Q'^i"}
_MADDPG_KINDS: dict[str, tuple[tuple[str, ...], str, str]] = {
    "batch/x": (("B", "X"), "critic input x_t", f"{_LOWE} (minibatch of D)"),
    "batch/obs": (("N", "B", "O"), "observations o^i_t (policy input)", f"{_LOWE} (actor loss)"),
    "batch/actions": (("N", "B", "A"), "buffer actions a^i_t", f"{_LOWE} (critic loss), D-113"),
    "batch/rewards": (("N", "B"), "rewards r^i_t", f"{_LOWE} (critic target y)"),
    "batch/x_next": (("B", "X"), "x_{t+1}, input of Q'", f"{_LOWE} (critic target y)"),
    "batch/obs_next": (("N", "B", "O"), "o^i_{t+1}, input of mu'", f"{_LOWE} (critic target y)"),
    "batch/terminated": (("B",), "d_t: 1 real end, 0 otherwise", "critic target y, D-76"),
    "target/actions_next": (("N", "B", "A"), "target actions mu'^i(o'^i)", "critic target, D-112"),
    "target/q_next": (("N", "B"), "Q'^i(x', mu'^1(o'^1), .., mu'^N(o'^N))", "critic target, D-112"),
    "critic/y": (("N", "B"), "y^i = r^i + gamma (1 - d) Q'^i (a constant)", f"{_LOWE}, D-112"),
    "critic/q": (("N", "B"), "Q^i(x, a^1, .., a^N) at the buffer actions", f"{_LOWE} critic loss"),
    "loss/q": (("N",), "critic loss mean_b (Q^i - y^i)^2 / 2", f"{_LOWE} critic loss, D-114"),
    "actor/pre": (("N", "B", "A"), "pre-tanh policy output MLP_phi^i(o^i)", "D-110, D-114"),
    "actor/mu": (("N", "B", "A"), "policy actions mu^i(o^i) = tanh(pre)", f"{_LOWE}"),
    "actor/q": (("N", "B"), "Q^i(x, a^1, .., mu^i(o^i), .., a^N)", f"{_LOWE} actor loss, D-113"),
    "loss/actor": (("N",), "-mean_b Q^i(.., mu^i, ..) + policy_reg mean(pre^2)", f"{_LOWE}, D-114"),
}
_MADDPG_EQUATIONS = {
    "before": _EQUATIONS["before"],
    "after": "Adam (D-04); target: Polyak average of mu' and Q' (D-115)",
    "grad": f"d loss / d parameter: actor loss (actor), critic loss (critic) of {_LOWE}",
    "adam": _EQUATIONS["adam"],
}

# Continuous-action MAVEN (format 1.1, D-171): Appendix F as ported in docs/baselines.md.
_MAVEN_NETS = {
    "policy": ("N", "policy MLP_phi^i([o^i, onehot_K(z)]) -> [m, l_raw] (D-118, D-123)"),
    "disc": ("1", "discriminator MLP_upsilon([x, a^1, .., a^N]) -> K logits (D-121)"),
    "q": ("2N", "twin critics Q^{i,k}([x, a, onehot_K(z)]), network (k-1) N + i (D-120)"),
    "v": ("N", "value nets V^i([x, onehot_K(z)]) (D-120)"),
    "zpol": ("1", "latent policy MLP_omega(x_0) -> K logits (D-119)"),
}
_MAVEN_TARGET_NETS = {"v": "target value nets V_bar^i([x, onehot_K(z)])"}
_MAVEN_KINDS: dict[str, tuple[tuple[str, ...], str, str]] = {
    "batch/x": (("B", "X"), "critic input x_t", "Algorithm 1 (minibatch of D)"),
    "batch/obs": (("N", "B", "O"), "observations o^i_t", "Algorithm 1 (minibatch of D)"),
    "batch/actions": (("N", "B", "A"), "buffer actions a^i_t", "eq:loss_critic1 (Sec. 4.1)"),
    "batch/rewards": (("N", "B"), "rewards r^i_t", "eq:loss_critic2 (Sec. 4.1)"),
    "batch/x_next": (("B", "X"), "x_{t+1}", "eq:loss_critic2 (Sec. 4.1)"),
    "batch/obs_next": (("N", "B", "O"), "o^i_{t+1} (unused by MAVEN's step)", "Algorithm 1"),
    "batch/terminated": (("B",), "d_t: 1 real end, 0 otherwise", "eq:loss_critic2, D-76"),
    "batch/latent": (("B",), "episode latent z_b in [0, K) (int64)", "D-118, D-143"),
    "noise/eps": (("N", "B", "A"), "policy noise eps^i_b ~ N(0, I)", "D-125 (reparam.)"),
    "actor/z": (("B", "Z"), "onehot_K(z_b), the latent input of every net", "D-118"),
    "actor/mu": (("N", "B", "A"), "policy mean m at [o^i, onehot(z)]", "notes 1.4 item 2, D-123"),
    "actor/log_std": (("N", "B", "A"), "clamped log-std l at [o^i, onehot(z)]", "D-05"),
    "actor/u": (("N", "B", "A"), "pre-tanh u = m + exp(l) eps", "Sec. 4.1 (reparam.)"),
    "actor/actions": (("N", "B", "A"), "fresh same-z actions a~ = tanh(u)", "D-123"),
    "actor/log_pi": (("N", "B"), "log pi^i(a~^i | o^i, z)", "eq:monte_policy (L = 1), D-123"),
    "actor/q1": (("N", "B"), "Q^{i,1}(x, a~, z)", "eq:loss_actor_va, eq:practical_value"),
    "actor/q2": (("N", "B"), "Q^{i,2}(x, a~, z)", "eq:practical_value (Q_min)"),
    "disc/log_probs": (("B", "Z"), "log q_upsilon(k | x, a~) for every k", "D-121 (log-softmax)"),
    "disc/log_q": (("B",), "log q_upsilon(z_b | x_b, a~_b) at the stored z", "D-121"),
    "loss/actor": (("N",), "L^i = mean_b [-Q^{i,1} + beta log pi^i]", "eq:loss_actor_va, D-123"),
    "loss/mi": ((), "L_MI = -mean_b log q_upsilon(z_b | x_b, a~_b)", "D-121"),
    "value/v_hat": (("N", "B"), "V_hat^i = min_k Q^{i,k} - beta log pi^i", "eq:practical_value"),
    "value/v": (("N", "B"), "V^i(x, z)", "eq:practical_value, D-120"),
    "loss/v": (("N",), "value loss of agent i", "eq:practical_value (Sec. 4.1)"),
    "critic/v_bar_next": (("N", "B"), "target value V_bar^i(x', z)", "eq:loss_critic2, D-128"),
    "critic/q_hat": (("N", "B"), "Q target r + gamma (1 - d) V_bar(x', z)", "eq:loss_critic2"),
    "critic/q": (("C", "N", "B"), "Q^{i,k}(x, a, z) at buffer actions", "eq:loss_critic1"),
    "loss/q": (("C", "N"), "critic loss of Q^{i,k}", "eq:loss_critic1 (Sec. 4.1)"),
}
_MAVEN_EQUATIONS = {
    "before": _EQUATIONS["before"],
    "after": "Adam (D-04) on actor, critic; V_bar: Polyak (D-63); latent: unchanged (D-127)",
    "grad": "d loss / d parameter: sum_i L^i + lambda_MI L_MI (actor: policy, disc; D-121), "
    "eq:practical_value + eq:loss_critic1 (critic)",
    "adam": _EQUATIONS["adam"],
}


@dataclass(frozen=True)
class TraceSpec:
    """What the trace of one algorithm family records, and how (D-170).

    Attributes
    ----------
    format_version : str
        The lowest format version that defines every kind of the family.
    step_kinds, env_kinds : Mapping
        Kind -> ``(dims, meaning, equation)`` of a gradient step and of an
        environment step (train mode); a kind outside ``env_kinds`` is not
        recorded.
    nets, target_nets : Mapping
        Net -> ``(stack token, description)``; target net -> description.
    equations : Mapping
        ``before``, ``after``, ``grad``, ``adam``: the equation of each
        parameter-shaped kind.
    noise_fields : tuple of str
        The fields of :class:`Noise` the step uses (recorded as ``noise/*``).
    step_values : callable
        ``(state, batch, noise, cfg, dims) -> (grads, {kind: value})``, the
        intermediates in computation order.
    derived : callable
        ``(cfg, dims) -> dict``, the manifest's ``derived`` (without ``adam``).
    batch_latent : callable or None
        ``(rng, B, cfg) -> (B,)`` ints: the synthetic episode latents (D-171).
    episode_end : callable or None
        Records what ``on_episode_end`` does in train mode (D-172).
    """

    format_version: str
    step_kinds: Mapping[str, tuple]
    env_kinds: Mapping[str, tuple]
    nets: Mapping[str, tuple[str, str]]
    target_nets: Mapping[str, str]
    equations: Mapping[str, str]
    noise_fields: tuple[str, ...]
    step_values: Callable
    derived: Callable
    batch_latent: Callable | None = None
    episode_end: Callable | None = None


def _param_doc(
    spec: TraceSpec, buf: str, name: str, what: str, equation: str
) -> tuple[tuple[str, ...], str, str]:
    """``(dims, meaning, equation)`` of the parameter-shaped tensor ``name`` of ``buf``."""
    net, tensor = name.split("/")
    layer = int(tensor[1:])
    dims = (spec.nets[net][0], f"in{layer}" if tensor[0] == "W" else "1", f"out{layer}")
    part = "weight (y = x W + b)" if tensor[0] == "W" else "bias"
    who = spec.target_nets[net] if buf == "target" else spec.nets[net][1]
    return dims, f"{what}: {who}, layer {layer} {part}", equation


# ======================================================== one traced step
def _buffers(state: TrainState) -> dict[str, FlatParams]:
    """Every buffer of ``state``: the optimizers' (in their order), then ``target``."""
    return {**state.params, "target": state.target}


def _add_params(
    trace: Trace, prefix: str, step, head: str, bufs: Mapping[str, FlatParams], spec, sub=""
) -> None:
    """Every parameter tensor of ``bufs`` as ``<sub><head>/<buf>/<net>/<tensor>`` (D-138)."""
    equation = spec.equations[head]
    for buf, flat in bufs.items():
        for name in flat.names():
            doc = _param_doc(spec, buf, name, f"parameters {head} the step", equation)
            trace.add(prefix, step, f"{sub}{head}/{buf}/{name}", flat[name], doc)


def _add_adam(
    trace: Trace, prefix: str, step, head: str, state: TrainState, spec, optimizers, sub=""
) -> None:
    """Adam moments (per parameter tensor) and step counters of the ``optimizers``."""
    for k in optimizers:
        layout = state.params[k]
        for moment in ("m", "v"):
            moments = layout.with_flat(getattr(state.adam[k], moment))
            what = f"Adam {'first' if moment == 'm' else 'second'} moment {moment} {head} the step"
            for name in layout.names():
                doc = _param_doc(spec, k, name, what, spec.equations["adam"])
                trace.add(prefix, step, f"{sub}{head}/adam_{moment}/{k}/{name}", moments[name], doc)
        doc = ((), f"Adam step counter t of the {k} optimizer", "D-04")
        trace.add(prefix, step, f"{sub}{head}/adam_t/{k}", np.int64(state.adam[k].t), doc)


def _add_inputs(trace: Trace, prefix: str, step, batch: Batch, noise: Noise, spec) -> None:
    """The minibatch (every field) and the noise the step uses, in dataclass field order."""
    for f in dataclasses.fields(batch):
        kind = f"batch/{f.name}"
        trace.add(prefix, step, kind, getattr(batch, f.name), spec.step_kinds[kind])
    for f in dataclasses.fields(noise):
        if f.name in spec.noise_fields:
            kind = f"noise/{f.name}"
            trace.add(prefix, step, kind, getattr(noise, f.name), spec.step_kinds[kind])


# ------------------------------------------------------- VM3-AC, reductions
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


def vm3ac_step_values(state: TrainState, batch: Batch, noise: Noise, cfg, dims: Dims):
    """Gradients (``update.compute_gradients``) and the VM3-AC intermediates, in order."""
    grads, losses = compute_gradients(state, batch, noise, cfg, dims)
    values = actor_intermediates(state, batch, noise, cfg, dims)
    values |= critic_intermediates(state, batch, cfg, dims, losses)
    return grads, values


# ------------------------------------------------------------------- MADDPG
def maddpg_step_values(state: TrainState, batch: Batch, noise: Noise, cfg, dims: Dims):
    """Gradients and the MADDPG intermediates of one step, in computation order (D-170).

    Gradients, losses, ``y`` and the actor's Q are ``maddpg.compute_gradients``'s;
    the target actions ``mu'(o')``, ``Q'`` at them, Q at the buffer actions
    and the policy's pre-tanh output are re-evaluated with the same forward
    functions (``maddpg.policy_forward``, ``networks.scalar_forward``).
    """
    grads, losses = maddpg.compute_gradients(state, batch, noise, cfg, dims)
    actor, critic, n = state.params["actor"], state.params["critic"], dims.n_agents
    a_next, _, _ = maddpg.policy_forward(state.target.group("policy"), batch.obs_next)
    next_in = stack_input(q_input(batch.x_next, batch.obs_next, a_next, True), n)  # (N, B, I)
    q_next, _ = scalar_forward(state.target.group("q"), next_in)  # (N, B)
    q_in = stack_input(q_input(batch.x, batch.obs, batch.actions, True), n)  # (N, B, I)
    q_buffer, _ = scalar_forward(critic.group("q"), q_in)  # (N, B)
    mu, pre, _ = maddpg.policy_forward(actor.group("policy"), batch.obs)  # (N, B, A)
    values = {"target/actions_next": a_next, "target/q_next": q_next, "critic/y": losses["y"]}
    values |= {"critic/q": q_buffer, "loss/q": losses["loss_q"]}
    values |= {"actor/pre": pre, "actor/mu": mu, "actor/q": losses["q_actor"]}
    values["loss/actor"] = losses["loss_actor"]
    return grads, values


# -------------------------------------------------------------------- MAVEN
def maven_actor_values(state: TrainState, batch, noise: Noise, cfg, dims: Dims, losses):
    """MAVEN's kinds ``actor/*``, ``disc/*``, ``loss/actor``, ``loss/mi`` in computation order.

    Fresh actions, log pi, both critics and ``log q(z | x, a~)`` are
    ``maven.actor_loss``'s; the policy heads at ``[o, onehot(z)]`` and the
    discriminator's log-softmax over every k are re-evaluated with the same
    forward functions.  ``loss_mi`` is stored in the trace dtype (it is a
    float of that dtype's mean, so the cast is exact).
    """
    actor, critic = state.params["actor"], state.params["critic"]
    z_in = maven.latent_input(batch.latent, cfg)  # (B, Z)
    mu, log_std, _ = policy_forward(actor.group("policy"), policy_input(batch.obs, z_in), cfg)
    _, _, _, (a, log_pi, q1, q2, log_q) = maven.actor_loss(
        actor, critic, batch, noise.eps, cfg, dims
    )
    disc_in = q_input(batch.x, None, a, True)[None]  # (1, B, X + N A)
    logits, _ = mlp_apply(actor.group("disc"), disc_in, "none")  # (1, B, Z)
    out = {"actor/z": z_in, "actor/mu": mu, "actor/log_std": log_std}
    out |= {"actor/u": mu + np.exp(log_std) * noise.eps, "actor/actions": a}  # (N, B, A)
    out |= {"actor/log_pi": log_pi, "actor/q1": q1, "actor/q2": q2}
    out |= {"disc/log_probs": maven.log_softmax(logits[0]), "disc/log_q": log_q}  # (B, Z), (B,)
    out["loss/actor"] = losses["loss_actor"]
    out["loss/mi"] = np.asarray(losses["loss_mi"], dtype=np.dtype(cfg.dtype))  # ()
    return out


def maven_critic_values(state: TrainState, batch, cfg, dims: Dims, losses: Mapping):
    """MAVEN's kinds ``value/*``, ``critic/*``, ``loss/v``, ``loss/q`` in computation order.

    Targets and losses are ``maven.compute_gradients``'s; ``V(x, z)``,
    ``V_bar(x', z)`` and both critics at the buffer actions are re-evaluated
    on the inputs ``maven.critic_losses`` builds (z appended, D-120, D-128).
    """
    critic, n = state.params["critic"], dims.n_agents
    z_in = maven.latent_input(batch.latent, cfg)  # (B, Z)
    v_in = stack_input(np.concatenate([batch.x, z_in], axis=-1), n)  # (N, B, X + Z)
    v_next_in = stack_input(np.concatenate([batch.x_next, z_in], axis=-1), n)  # (N, B, X + Z)
    q_shared = np.concatenate([q_input(batch.x, None, batch.actions, True), z_in], axis=-1)
    out = {"value/v_hat": losses["v_hat"]}
    out["value/v"], _ = scalar_forward(critic.group("v"), v_in)  # (N, B)
    out["loss/v"] = losses["loss_v"]
    out["critic/v_bar_next"], _ = scalar_forward(state.target.group("v"), v_next_in)  # (N, B)
    out["critic/q_hat"] = losses["q_hat"]
    q, _ = scalar_forward(critic.group("q"), stack_input(q_shared, 2 * n))  # (2N, B)
    out |= {"critic/q": q.reshape(2, n, -1), "loss/q": losses["loss_q"]}  # (2, N, B), (2, N)
    return out


def maven_step_values(state: TrainState, batch, noise: Noise, cfg, dims: Dims):
    """Gradients (``maven.compute_gradients``) and the MAVEN intermediates, in order (D-171)."""
    grads, losses = maven.compute_gradients(state, batch, noise, cfg, dims)
    values = maven_actor_values(state, batch, noise, cfg, dims, losses)
    values |= maven_critic_values(state, batch, cfg, dims, losses)
    return grads, values


# ------------------------------------------------------------- one step
def trace_update(
    trace: Trace,
    prefix: str,
    step: int,
    state: TrainState,
    batch: Batch,
    noise: Noise,
    cfg,
    dims: Dims,
) -> TrainState:
    """Append every tensor of one gradient step to ``trace``; return the new state.

    Order (docs/golden-format.md Sec. 4; what is recorded: D-137, D-170,
    D-171): inputs, parameters and Adam state before, intermediates,
    gradients, Adam state after, parameters after.  The algorithm is
    ``cfg``'s record of :mod:`vm3ac_ref.algorithms`; gradients and losses
    are its module's ``compute_gradients``, the new state its own
    ``update_step``.
    """
    alg, spec = algorithm_for(cfg), spec_for(cfg)
    _add_inputs(trace, prefix, step, batch, noise, spec)
    _add_params(trace, prefix, step, "before", _buffers(state), spec)
    _add_adam(trace, prefix, step, "before", state, spec, state.params)
    grads, values = spec.step_values(state, batch, noise, cfg, dims)
    for kind, value in values.items():
        trace.add(prefix, step, kind, value, spec.step_kinds[kind])
    for k, g in grads.items():
        for name in g.names():
            doc = _param_doc(spec, k, name, "gradient", spec.equations["grad"])
            trace.add(prefix, step, f"grad/{k}/{name}", g[name], doc)
    new_state, _ = alg.update_step(state, batch, noise, cfg, dims)
    _add_adam(trace, prefix, step, "after", new_state, spec, new_state.params)
    _add_params(trace, prefix, step, "after", _buffers(new_state), spec)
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


def synthetic_latent(rng: np.random.Generator, batch_size: int, cfg) -> np.ndarray:
    """MAVEN's synthetic episode latents ``z_b ~ U{0, .., K-1}``, int64 ``(B,)`` (D-171).

    Drawn after the fields of :func:`synthetic_batch`, from the same stream.
    """
    return rng.integers(0, cfg.n_categories, size=int(batch_size), dtype=INT_DTYPE)  # (B,)


def check_config(config: RunConfig) -> None:
    """A trace needs a RunConfig of an algorithm of the registry (any of ``config.ALGOS``)."""
    if not isinstance(config, RunConfig):
        raise ValueError(
            f"golden traces: expected a RunConfig (algorithms {ALGOS}; build it with "
            f"config.resolve_config), got {type(config).__name__}"
        )
    spec_for(config.algo)


def _layout(bufs: Mapping[str, FlatParams]) -> dict[str, list[dict]]:
    """Per buffer, ``[{name, shape, offset}]`` in flat order (the manifest's ``layout``)."""
    return {
        k: [
            {"name": nm, "shape": list(f.shapes[nm]), "offset": f.offsets[nm][0]}
            for nm in f.names()
        ]
        for k, f in bufs.items()
    }


def _base_meta(mode: str, config: RunConfig, dims: Dims, state: TrainState, command) -> dict:
    """Format, provenance, configuration, derived constants and layout of a trace."""
    cfg, spec = config.algo, spec_for(config.algo)
    derived = spec.derived(cfg, dims) | {"adam": dataclasses.asdict(AdamConfig(lr=cfg.lr))}
    return {
        "format": FORMAT_NAME,
        "format_version": spec.format_version,
        "package_version": vm3ac_ref.__version__,
        "mode": mode,
        "command": command,
        "config": config.to_dict(),
        "dims": dataclasses.asdict(dims),
        "derived": derived,
        "layout": _layout(_buffers(state)),
    }


def export_update_trace(config: RunConfig, dims: Dims, steps: int, command=None) -> Trace:
    """K = ``steps`` gradient steps from the seed's initial parameters (D-131).

    Streams of the root seed ``config.train.seed``: ``init`` (train.py's
    ``init`` stream, so the parameters equal those of a training run with
    this seed), ``update`` (the noise, as in training) and ``BATCH_STREAM``
    (the synthetic minibatches; MAVEN's latents after each batch, D-171).
    The algorithm's functions come from its record in
    :mod:`vm3ac_ref.algorithms` (``init_state``, ``sample_noise``,
    ``with_latent``, ``update_step``).
    """
    from vm3ac_ref.seeding import stream_seed

    check_config(config)
    if isinstance(steps, bool) or int(steps) < 1:
        raise ValueError(f"steps: expected an int >= 1, got {steps!r}")
    cfg, seed, B = config.algo, config.train.seed, config.algo.batch_size
    alg, spec = algorithm_for(cfg), spec_for(cfg)
    state = alg.init_state(np.random.default_rng(stream_seed(seed, "init")), dims, cfg)
    noise_rng = np.random.default_rng(stream_seed(seed, "update"))
    batch_rng = np.random.default_rng(child_seed(np.random.SeedSequence(seed), BATCH_STREAM))
    trace = Trace(meta=_base_meta("update", config, dims, state, command) | {"steps": int(steps)})
    with threadpool_limits(limits=config.train.blas_threads, user_api="blas"):  # D-135
        for k in range(int(steps)):
            batch = synthetic_batch(batch_rng, B, dims, cfg.dtype)
            if spec.batch_latent is not None:
                batch = alg.with_latent(batch, spec.batch_latent(batch_rng, B, cfg))
            noise = alg.sample_noise(noise_rng, B, dims, cfg)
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
# MADDPG: no acting latent; eps is the Gaussian exploration noise (D-111).
_MADDPG_ENV_KINDS = {k: v for k, v in _ENV_KINDS.items() if k != "explore/z"}
_MADDPG_ENV_KINDS["explore/eps"] = (
    ("N", "1", "A"),
    "exploration noise eps_t: a_t = clip(mu(o_t) + explore_sigma eps_t, -1, 1)",
    "D-111",
)
# MAVEN: the episode latent at each episode start; z_t is its one-hot (nothing drawn).
_MAVEN_ENV_KINDS = {"reset_seed": _ENV_KINDS["reset_seed"]}
_MAVEN_ENV_KINDS["episode/latent"] = ((), "episode latent k ~ p(z | x_0) (int64)", "D-119, D-125")
_MAVEN_ENV_KINDS |= {k: v for k, v in _ENV_KINDS.items() if k != "reset_seed"}
_MAVEN_ENV_KINDS["explore/z"] = (("1", "Z"), "onehot_K(k), the episode latent as input", "D-142")
# MAVEN with a learned latent policy: the REINFORCE step at an episode end (D-172).
_LATENT_STEP_KINDS = {
    "latent_step/x0": (("X",), "x_0 of the episode that ended", "D-119 (input of p_omega)"),
    "latent_step/latent": ((), "its latent k (int64)", "D-119"),
    "latent_step/return": ((), "R = mean over agents of the undiscounted return", "D-92, D-119"),
    "latent_step/probs": (("Z",), "p_omega(. | x_0) before the step", "D-119 (softmax)"),
    "latent_step/loss": ((), "-R log p_omega(k | x_0) - eta H(p_omega(. | x_0))", "D-119"),
}
_MAVEN_ENV_KINDS |= _LATENT_STEP_KINDS
_LATENT_STEP_EQUATIONS = {
    "before": "the latest update's or latent step's after",
    "after": "Adam (D-04) on the REINFORCE gradient (D-119, D-127)",
    "grad": "d latent_step/loss / d omega (D-119)",
    "adam": _EQUATIONS["adam"],
}


def _acting_noise(run, copies: dict, t: int, starting: bool, spec) -> dict[str, np.ndarray]:
    """The random numbers ``start_episode`` and ``choose_action`` drew at step ``t``, redrawn.

    From copies of the generators taken before the step, through the
    algorithm's own hooks (D-142): at an episode start ``episode_latent``
    (MAVEN: one uniform of ``latent``); then warm-up ``explore.uniform(-1,
    1, (N, A))``, or ``step_latent`` (``latent``: ``z (1, Z)``; MAVEN: the
    one-hot, nothing drawn) and ``explore``'s ``eps (N, 1, A)`` (D-64).
    Kinds outside ``spec.env_kinds`` are drawn (to keep the copies in step)
    but not returned.
    """
    N, A, cfg, alg = run.dims.n_agents, run.dims.act_dim, run.config.algo, run.alg
    dt, ep, out = np.dtype(cfg.dtype), run.episode, {}
    if starting:
        k = alg.episode_latent(copies["latent"], run.state.params, ep.x0, cfg, run.dims)
        out["episode/latent"] = np.int64(k)
    if t < run.config.train.warmup_steps:
        out["explore/uniform"] = copies["explore"].uniform(-1.0, 1.0, size=(N, A)).astype(dt)
    else:
        out["explore/z"] = alg.step_latent(copies["latent"], ep.latent, cfg)  # (1, Z)
        out["explore/eps"] = copies["explore"].standard_normal((N, 1, A), dtype=dt)  # (N, 1, A)
    return {kind: v for kind, v in out.items() if kind in spec.env_kinds}


def _add_env_step(trace: Trace, run, copies: dict, t: int, starting: bool, spec) -> None:
    """Append the acting noise and the stored transition of environment step ``t``."""
    from vm3ac_ref.seeding import ENV_SEED_HIGH

    prefix, kinds = f"env/{t}/", spec.env_kinds
    if starting:
        seed = np.int64(copies["env"].integers(0, ENV_SEED_HIGH))
        trace.add(prefix, t, "reset_seed", seed, kinds["reset_seed"])
    for kind, value in _acting_noise(run, copies, t, starting, spec).items():
        trace.add(prefix, t, kind, value, kinds[kind])
    a, slot = run.buffer.arrays, (run.buffer.ptr - 1) % run.buffer.capacity
    values = {"x": a["x"][slot], "obs": a["obs"][:, slot], "action": a["actions"][:, slot]}
    values |= {"reward": a["rewards"][:, slot], "x_next": a["x_next"][slot]}
    values |= {"obs_next": a["obs_next"][:, slot], "terminated": a["terminated"][slot]}
    values["truncated"] = np.int64(a["truncated"][slot])
    for kind, value in values.items():
        trace.add(prefix, t, kind, value, kinds[kind])


def maven_latent_step(trace: Trace, prefix: str, t: int, before, after, episode, cfg, spec):
    """The REINFORCE step of a learned latent policy at an episode end (D-119, D-172).

    Inputs (``x_0``, ``k``, ``R`` as ``maven.on_episode_end`` forms them),
    the ``latent`` buffer and its Adam state before, ``p_omega(. | x_0)``,
    the loss and gradient of ``maven.latent_policy_loss``, then the Adam
    state and buffer after (``after`` is the state ``train.end_episode``
    left).  Nothing for a uniform latent distribution (no step).
    """
    if cfg.latent_policy != "learned":
        return
    dt, kinds = np.dtype(cfg.dtype), spec.env_kinds
    x0, k = episode.x0, np.array([episode.latent])  # (X,), (1,)
    R = np.array([float(np.mean(episode.ret))], dtype=dt)  # (1,), as on_episode_end forms it
    zpol = before.params["latent"].group("zpol")
    loss, g, _ = maven.latent_policy_loss(zpol, x0[None], k, R, cfg.latent_entropy)
    probs, _ = maven.latent_probs(before.params, x0[None], cfg)  # (1, Z)
    inputs = {
        "latent_step/x0": x0,
        "latent_step/latent": np.int64(k[0]),
        "latent_step/return": R[0],
    }
    for kind, value in inputs.items():
        trace.add(prefix, t, kind, value, kinds[kind])
    sub, step_spec = "latent_step/", dataclasses.replace(spec, equations=_LATENT_STEP_EQUATIONS)
    _add_params(trace, prefix, t, "before", {"latent": before.params["latent"]}, step_spec, sub)
    _add_adam(trace, prefix, t, "before", before, step_spec, ("latent",), sub)
    trace.add(prefix, t, "latent_step/probs", probs[0], kinds["latent_step/probs"])
    trace.add(prefix, t, "latent_step/loss", np.asarray(loss, dtype=dt), kinds["latent_step/loss"])
    grads = flatten_grads(before.params["latent"], {f"zpol/{n}": v for n, v in g.items()})
    for name in grads.names():  # layout order
        doc = _param_doc(step_spec, "latent", name, "gradient", step_spec.equations["grad"])
        trace.add(prefix, t, f"{sub}grad/latent/{name}", grads[name], doc)
    _add_adam(trace, prefix, t, "after", after, step_spec, ("latent",), sub)
    _add_params(trace, prefix, t, "after", {"latent": after.params["latent"]}, step_spec, sub)


def _traced_replay_update(trace: Trace, run, spec) -> None:
    """One gradient step of ``train.update_block``, traced, with its replay indices."""
    cfg, B, alg = run.config.algo, run.config.algo.batch_size, run.alg
    u = run.state.n_updates
    prefix = f"update/{u}/"
    idx = copy.deepcopy(run.rngs["replay"]).integers(0, run.buffer.size, size=B)  # (B,), D-91
    batch, latent = run.buffer.sample_with_latent(run.rngs["replay"], B)
    batch = alg.with_latent(batch, latent)
    noise = alg.sample_noise(run.rngs["update"], B, run.dims, cfg)
    trace.add(prefix, u, "replay/indices", idx.astype(INT_DTYPE), _REPLAY_KINDS["replay/indices"])
    trace.add(prefix, u, "replay/env_step", np.int64(run.step), _REPLAY_KINDS["replay/env_step"])
    run.state = trace_update(trace, prefix, u, run.state, batch, noise, cfg, run.dims)


def _traced_advance(trace: Trace, run, env, spec) -> None:
    """``train.advance`` with every environment step and gradient step traced (D-136)."""
    from vm3ac_ref import train

    t = run.step
    copies = {k: copy.deepcopy(run.rngs[k]) for k in ("env", "explore", "latent")}
    starting = run.episode is None
    done = train.env_step(run, env)
    _add_env_step(trace, run, copies, t, starting, spec)
    if train.updates_due(run):
        for _ in range(run.config.train.updates_per_block):
            _traced_replay_update(trace, run, spec)
    if done:
        episode, before = run.episode, run.state
        train.end_episode(run)
        if spec.episode_end is not None:
            spec.episode_end(
                trace, f"env/{t}/", t, before, run.state, episode, run.config.algo, spec
            )


def export_training_trace(config: RunConfig, env_steps: int, env_factory=None, command=None):
    """A trace of a short real training run of ``env_steps`` environment steps (D-136).

    The loop is ``train.py``'s (its ``new_run``, ``env_step``,
    ``updates_due``, ``end_episode`` and the algorithm's record); no
    evaluation and no checkpoint.  Raises ValueError when the run takes no
    gradient step (``warmup_steps`` too large for ``env_steps``).
    Returns ``(trace, run)``; ``run`` is the finished run (for checks).
    """
    from vm3ac_ref import train

    check_config(config)
    if isinstance(env_steps, bool) or int(env_steps) < 1:
        raise ValueError(f"env_steps: expected an int >= 1, got {env_steps!r}")
    if env_factory is None:
        train.check_env_name(config.train.env)
    spec = spec_for(config.algo)
    env = (env_factory or train.default_env_factory)(config)
    try:
        with threadpool_limits(limits=config.train.blas_threads, user_api="blas"):  # D-135
            run = train.new_run(config, train.env_dims(env))
            trace = Trace(meta=_base_meta("train", config, run.dims, run.state, command))
            for _ in range(int(env_steps)):
                _traced_advance(trace, run, env, spec)
    finally:
        env.close()
    if run.state.n_updates == 0:
        raise ValueError(
            f"train mode: no gradient step in {env_steps} environment steps "
            f"(warmup_steps={config.train.warmup_steps}); lower warmup_steps or add steps"
        )
    trace.meta |= {"env_steps": int(env_steps), "steps": run.state.n_updates}
    return trace, run


# ============================================================ the families
def _vm3ac_derived(cfg: VM3ACConfig, dims: Dims) -> dict:
    """What VM3-AC's switches mean: MI, Z, beta, centralized critics, c and L."""
    derived = {"uses_mi": cfg.uses_mi, "latent_dim": cfg.latent_dim}
    derived |= {"temperature": cfg.temperature, "centralized": cfg.centralized}
    return derived | {
        "mi_coefficient": cfg.mi_coefficient(dims.n_agents),
        "n_latents": n_latents(cfg),
    }


def _maddpg_derived(cfg, dims: Dims) -> dict:
    """MADDPG: no latent, centralized critics, the exploration std (D-111)."""
    return {"latent_dim": 0, "centralized": True, "explore_sigma": cfg.explore_sigma}


def _maven_derived(cfg, dims: Dims) -> dict:
    """MAVEN: Z = K (the one-hot width), beta, lambda_MI and the latent distribution."""
    derived = {"latent_dim": cfg.latent_dim, "temperature": cfg.temperature, "centralized": True}
    return derived | {"mi_weight": cfg.mi_weight, "latent_policy": cfg.latent_policy}


VM3AC_SPEC = TraceSpec(
    format_version="1.0",  # D-170: unchanged since 1.0, so VM3-AC traces stay byte-identical
    step_kinds=_STEP_KINDS,
    env_kinds=_ENV_KINDS,
    nets={k: (_STACK_DIM[k], v) for k, v in _NETS.items()},
    target_nets=_VM3AC_TARGET_NETS,
    equations=_EQUATIONS,
    noise_fields=("z", "eps", "z_extra"),
    step_values=vm3ac_step_values,
    derived=_vm3ac_derived,
)
MADDPG_SPEC = TraceSpec(
    format_version="1.1",
    step_kinds=_MADDPG_KINDS,
    env_kinds=_MADDPG_ENV_KINDS,
    nets=_MADDPG_NETS,
    target_nets=_MADDPG_TARGET_NETS,
    equations=_MADDPG_EQUATIONS,
    noise_fields=(),  # D-117: the step draws nothing
    step_values=maddpg_step_values,
    derived=_maddpg_derived,
)
MAVEN_SPEC = TraceSpec(
    format_version="1.1",
    step_kinds=_MAVEN_KINDS,
    env_kinds=_MAVEN_ENV_KINDS,
    nets=_MAVEN_NETS,
    target_nets=_MAVEN_TARGET_NETS,
    equations=_MAVEN_EQUATIONS,
    noise_fields=("eps",),  # D-125: z is data (batch/latent); z, z_extra are empty
    step_values=maven_step_values,
    derived=_maven_derived,
    batch_latent=synthetic_latent,
    episode_end=maven_latent_step,
)
# D-170: the trace family of each module of the registry (vm3ac_ref.algorithms).
TRACE_SPECS: dict[ModuleType, TraceSpec] = {
    update: VM3AC_SPEC,
    maddpg: MADDPG_SPEC,
    maven: MAVEN_SPEC,
}


def spec_for(cfg) -> TraceSpec:
    """The :class:`TraceSpec` of a configuration or algorithm name, via its registry module."""
    return TRACE_SPECS[algorithm_for(cfg).module]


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
    e.add_argument("--algo", choices=ALGOS, default="vm3ac")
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
