"""What every PyTorch port of the example shares: trace I/O, MLPs, Adam state, Polyak, recording.

Written from ``docs/golden-format.md`` only (nothing of ``vm3ac_ref`` is
imported).  A port subclasses :class:`BasePort` with its algorithm's
``forward`` (every recorded intermediate and the loss of each optimizer)
and ``target_sources`` (which online tensor each target tensor averages);
:class:`BasePort` reads the reference's inputs, runs autograd and
``torch.optim.Adam``, moves the target (per step, or at the episode ends it
infers from a train-mode trace, Sec. 4 "Episode ends") and records the
port's own tensors under the format's names.

The Polyak average is written three ways (``POLYAK_FORMS``), all correct
(Sec. 8, D-230): the doc's ``tau v + (1 - tau) target`` (``literal``), the
PyTorch idiom ``target + tau (v - target)`` (``rearranged``) and
``torch.lerp(target, v, tau)`` (``lerp``); their float32 roundings differ
and accumulate over ~1 / tau updates, which the target tolerance bounds.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

POLYAK_FORMS = ("literal", "rearranged", "lerp")


# ------------------------------------------------------------------ trace I/O
def read_reference(stem: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """The manifest ``STEM.json`` and the tensors ``STEM.npz`` of a reference trace."""
    stem = Path(stem)
    stem = stem.with_suffix("") if stem.suffix in (".npz", ".json") else stem
    with open(f"{stem}.json", encoding="utf-8") as f:
        manifest = json.load(f)
    if manifest["format"] != "vm3ac-golden" or not manifest["format_version"].startswith("1."):
        raise ValueError(f"{stem}.json: not a vm3ac-golden 1.x trace")
    with np.load(f"{stem}.npz", allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    return manifest, arrays


def update_prefixes(manifest: dict) -> list[str]:
    """``update/<k>/`` for every gradient step of the trace, in order."""
    steps = sorted({e["step"] for e in manifest["tensors"] if e["name"].startswith("update/")})
    return [f"update/{k}/" for k in steps]


def episode_target_moves(manifest: dict, arrays: dict[str, np.ndarray]) -> set[int]:
    """Updates u after which a per-episode target moves (Sec. 4, "Episode ends").

    In a train-mode trace with ``target_update = "per_episode"``: an episode
    ends at environment step t when ``env/<t>/terminated`` is 1 or
    ``env/<t>/truncated`` is 1, and the target moves between updates u and
    u + 1 iff ``replay/env_step(u) <= t + 1 < replay/env_step(u + 1)``.
    """
    if manifest["mode"] != "train" or manifest["config"]["algo"]["target_update"] != "per_episode":
        return set()
    steps = [int(arrays[f"{p}replay/env_step"]) for p in update_prefixes(manifest)]
    ts = sorted({e["step"] for e in manifest["tensors"] if e["name"].startswith("env/")})
    ends = [t for t in ts if float(arrays[f"env/{t}/terminated"]) == 1.0
            or int(arrays[f"env/{t}/truncated"]) == 1]  # fmt: skip
    return {u for u in range(len(steps) - 1) if any(steps[u] <= t + 1 < steps[u + 1] for t in ends)}


def to_numpy(v) -> np.ndarray:
    if isinstance(v, torch.Tensor):
        return v.detach().cpu().numpy().copy()
    return np.asarray(v)


def write_candidate(trace: dict[str, np.ndarray], out) -> Path:
    """Write the candidate ``out.npz`` (no manifest: compare needs the tensors only)."""
    out = Path(out)
    out = out.with_suffix("") if out.suffix in (".npz", ".json") else out
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(f"{out}.npz", **trace)
    return Path(f"{out}.npz")


# ---------------------------------------------------------------- networks
def mlp(params: dict[str, torch.Tensor], x: torch.Tensor, out_tanh: bool) -> torch.Tensor:
    """``[Linear, ReLU]* -> Linear (-> tanh)`` with stacked ``W (n, in, out)``, ``b (n, 1, out)``.

    ``x (n, B, in)``; the format's orientation is ``y = x W + b`` (the
    transpose of ``torch.nn.Linear.weight``).
    """
    n_layers = len(params) // 2
    h = x
    for k in range(n_layers):
        h = torch.matmul(h, params[f"W{k}"]) + params[f"b{k}"]
        if k < n_layers - 1:
            h = torch.relu(h)
    return torch.tanh(h) if out_tanh else h


def pick(params: dict[str, torch.Tensor], rows) -> dict[str, torch.Tensor]:
    """The networks ``rows`` (an index or slice) of a stack, keeping the stack axis."""
    if isinstance(rows, int):
        rows = slice(rows, rows + 1)
    return {k: v[rows] for k, v in params.items()}


def polyak_average(target: torch.Tensor, online: torch.Tensor, tau: float, form: str):
    """``tau online + (1 - tau) target``, written as ``form`` (one of ``POLYAK_FORMS``)."""
    if form == "literal":
        return tau * online + (1.0 - tau) * target
    if form == "rearranged":
        return target + tau * (online - target)
    return torch.lerp(target, online, tau)


# -------------------------------------------------------------------- port
class BasePort:
    """Inputs, autograd, ``torch.optim.Adam``, the target and recording; ``forward`` per algorithm.

    Subclasses set ``BUGS`` (injectable mistakes) and define ``forward(batch,
    noise) -> (record, {optimizer: loss})`` and ``target_sources()``.
    ``--bug polyak-before-adam`` and ``--bug online-target`` are shared:
    the first averages the target before Adam's step, the second is the
    subclass's (the critic target read from the online networks).
    """

    BUGS: tuple[str, ...] = ()
    BATCH_FIELDS = ("x", "obs", "actions", "rewards", "x_next", "obs_next", "terminated")
    NOISE_FIELDS: tuple[str, ...] = ()
    OPTIMIZERS = ("actor", "critic")

    def __init__(self, manifest, arrays, bugs=(), reload=False, polyak="literal"):
        unknown = set(bugs) - set(self.BUGS)
        if unknown:
            raise ValueError(f"unknown bug(s) {sorted(unknown)}; expected some of {self.BUGS}")
        if polyak not in POLYAK_FORMS:
            raise ValueError(f"unknown Polyak form {polyak!r}; expected one of {POLYAK_FORMS}")
        self.cfg, self.der = manifest["config"]["algo"], manifest["derived"]
        self.dims, self.layout = manifest["dims"], manifest["layout"]
        self.dtype = {"float64": torch.float64, "float32": torch.float32}[self.cfg["dtype"]]
        self.arrays, self.bugs, self.reload, self.polyak_form = arrays, set(bugs), reload, polyak
        self.prefixes = update_prefixes(manifest)
        self.moves = episode_target_moves(manifest, arrays)
        self.replay = {p: [] for p in self.prefixes}  # the loop's replay/* inputs, per update
        for k in arrays:
            if k.startswith("update/") and "/replay/" in k:
                self.replay[k[: k.index("replay/")]].append(k)
        self.load_state(self.prefixes[0])

    def tensor(self, name: str) -> torch.Tensor:
        """A reference tensor in the trace's float dtype (integers, e.g. latents, stay int64)."""
        a = torch.from_numpy(np.array(self.arrays[name]))
        return a if not a.is_floating_point() else a.to(self.dtype)

    def load_state(self, prefix: str) -> None:
        """Parameters, target and Adam state from the trace's ``before/*`` of one step."""
        get = {b: {e["name"]: self.tensor(f"{prefix}before/{b}/{e['name']}") for e in lay}
               for b, lay in self.layout.items()}  # fmt: skip
        self.params = {b: {k: v.requires_grad_() for k, v in get[b].items()}
                       for b in self.OPTIMIZERS}  # fmt: skip
        self.target = get["target"]
        adam = self.der["adam"]
        self.opt = {}
        for b, ps in self.params.items():
            opt = torch.optim.Adam(list(ps.values()), lr=adam["lr"], eps=adam["eps"],
                                   betas=(adam["beta1"], adam["beta2"]))  # fmt: skip
            t = int(self.arrays[f"{prefix}before/adam_t/{b}"])
            for k, p in ps.items():
                if t == 0:  # a fresh optimizer: zero moments (Adam's initial state)
                    break
                m = self.tensor(f"{prefix}before/adam_m/{b}/{k}")
                v = self.tensor(f"{prefix}before/adam_v/{b}/{k}")
                opt.state[p] = {"step": torch.tensor(float(t)), "exp_avg": m, "exp_avg_sq": v}
            self.opt[b] = opt

    def net(self, buf: str, kind: str) -> dict[str, torch.Tensor]:
        head = kind + "/"
        src = self.target if buf == "target" else self.params[buf]
        return {k[len(head) :]: v for k, v in src.items() if k.startswith(head)}

    def target_sources(self) -> dict[str, torch.Tensor]:
        """The online tensor each target tensor averages (by the target's tensor name)."""
        online = {k: v for buf in self.OPTIMIZERS for k, v in self.params[buf].items()}
        return {k: online[k] for k in self.target}

    def polyak(self) -> None:
        """``target <- tau online + (1 - tau) target`` over the whole target buffer."""
        tau, sources = self.cfg["tau"], self.target_sources()
        with torch.no_grad():
            for k, t in self.target.items():
                t.copy_(polyak_average(t, sources[k], tau, self.polyak_form))

    # -------------------------------------------------------------- step
    def step(self, prefix: str, record: bool = True) -> dict[str, np.ndarray]:
        """One gradient step on the reference's batch and noise of ``prefix``; its tensors."""
        if self.reload:
            self.load_state(prefix)
        batch = {f: self.tensor(f"{prefix}batch/{f}") for f in self.BATCH_FIELDS}
        noise = {f: self.tensor(f"{prefix}noise/{f}") for f in self.NOISE_FIELDS}
        out = self.snapshot(prefix, "before") if record else {}
        rec, totals = self.forward(batch, noise)
        grads = {}
        for buf in self.OPTIMIZERS:
            ps = list(self.params[buf].values())
            gs = torch.autograd.grad(totals[buf], ps, allow_unused=True)
            for p, g in zip(ps, gs, strict=True):
                p.grad = torch.zeros_like(p) if g is None else g
            grads[buf] = dict(zip(self.params[buf], [p.grad for p in ps], strict=True))
        per_step = self.cfg["target_update"] == "per_step"
        if per_step and "polyak-before-adam" in self.bugs:
            self.polyak()
        for buf in self.OPTIMIZERS:
            self.opt[buf].step()
        if per_step and "polyak-before-adam" not in self.bugs:
            self.polyak()
        if record:
            out |= self.record(prefix, batch, noise, rec, grads) | self.snapshot(prefix, "after")
        if int(prefix.split("/")[1]) in self.moves:  # an episode ended before the next update
            self.polyak()
        return out

    # ------------------------------------------------------------- record
    def passthrough(self, prefix: str, when: str) -> dict[str, np.ndarray]:
        """Buffers no update moves (MAVEN's ``latent``): the reference's ``before``, as given."""
        out = {}
        for b in (b for b in self.layout if b not in self.OPTIMIZERS and b != "target"):
            names = [f"{b}/{e['name']}" for e in self.layout[b]]
            names += [f"{mom}/{n}" for mom in ("adam_m", "adam_v") for n in names]
            names.append(f"adam_t/{b}")
            out |= {f"{prefix}{when}/{n}": self.arrays[f"{prefix}before/{n}"] for n in names}
        return out

    def snapshot(self, prefix: str, when: str) -> dict[str, np.ndarray]:
        """Parameters, target and Adam state, by the format's names (compare reads by name)."""
        params = {**self.params, "target": self.target}
        out = {f"{prefix}{when}/{b}/{k}": v for b, ps in params.items() for k, v in ps.items()}
        for buf in self.OPTIMIZERS:
            st = [self.opt[buf].state.get(p, {}) for p in self.params[buf].values()]
            for mom, key in (("m", "exp_avg"), ("v", "exp_avg_sq")):
                for (k, p), s in zip(self.params[buf].items(), st, strict=True):
                    out[f"{prefix}{when}/adam_{mom}/{buf}/{k}"] = s.get(key, torch.zeros_like(p))
            step = int(st[0]["step"]) if st and "step" in st[0] else 0
            out[f"{prefix}{when}/adam_t/{buf}"] = np.int64(step)
        return {k: to_numpy(v) for k, v in out.items()} | self.passthrough(prefix, when)

    def record(self, prefix, batch, noise, rec, grads) -> dict[str, np.ndarray]:
        """The step's inputs, intermediates (kind -> tensor) and gradients under the format's names.

        A training-run trace's ``replay/*`` tensors (inputs of the loop, not
        of the update) are passed through unchanged.
        """
        out = {k: self.arrays[k] for k in self.replay[prefix]}
        out |= {f"{prefix}batch/{k}": v for k, v in batch.items()}
        out |= {f"{prefix}noise/{k}": v for k, v in noise.items()}
        out |= {f"{prefix}{k}": v for k, v in rec.items()}
        out |= {f"{prefix}grad/{b}/{k}": g for b, gs in grads.items() for k, g in gs.items()}
        return {k: to_numpy(v) for k, v in out.items()}


def run_steps(port: BasePort) -> dict[str, np.ndarray]:
    """Every update step of the port's trace, in order: the candidate's tensors."""
    trace: dict[str, np.ndarray] = {}
    for prefix in port.prefixes:
        trace |= port.step(prefix)
    return trace


def log1m_tanh_sq(u: torch.Tensor, shortcut: bool) -> torch.Tensor:
    """``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))``; or the inexact shortcut.

    softplus as ``logaddexp(0, x)``: ``torch.nn.functional.softplus`` returns x
    itself above its ``threshold = 20``, dropping ``log1p(exp(-x))`` (1.4e-9
    at x = 20.4, i.e. |u| > 10), which float64 compare catches.
    """
    if shortcut:
        return torch.log(1.0 - torch.tanh(u) ** 2 + 1e-6)
    return 2.0 * (math.log(2.0) - u - torch.logaddexp(torch.zeros_like(u), -2.0 * u))
