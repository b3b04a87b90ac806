"""Updates per second: the NumPy reference beside an agents-batched PyTorch VM3-AC update.

``examples/torch_port/port.py`` loops over agents and ordered pairs in
Python, so its speed (``benchmarks/port.py``) says little about what PyTorch
can do.  :class:`BatchedVM3AC` below is the same gradient step (Sec. 4.1:
eq:practical_value, eq:loss_critic1/2, eq:loss_actor_va with eq:qxiiij;
docs/golden-format.md Sec. 6) with the port's loops vectorised:

* every network kind is one stack over agents (``W (S, in, out)``,
  ``b (S, 1, out)``, ``torch.baddbmm``): policies over ``(N, L B)`` rows (all
  latents at once), the twin critics as one stack of 2N, the q_xi nets over
  ``(N, (N-1) B)`` rows (every ordered pair (i, j != i) at once), V and
  V_bar over ``(N, B)``;
* the critics' part of the actor loss runs through detached critic weights,
  so one ``backward()`` of ``sum_i L^i + sum_i L_V^i + sum_{i,k} L_Q^{i,k}``
  gives both optimizers' gradients (the critics receive none from the actor
  loss, as in the port's two ``autograd.grad`` calls);
* term (a) of eq:qxiiij is agent j's mean mu^{j->i}, the same number as in
  term (b) of agent j, so it is gathered from the pair batch and detached
  (the port evaluates agent j's net again on sg(a~^j); the value is the same);
* ``torch.optim.Adam`` over each optimizer's parameters (``actor``: policy
  and q_xi; ``critic``: q and v), then Polyak of V_bar (per step, after Adam).

The implementation imports nothing of ``vm3ac_ref`` (only numpy and torch;
the package is imported lazily by the benchmark driver below): it reads the
reference's inputs (initial parameters, minibatches, noise) from a golden
trace, as the port does, and :func:`candidate_trace` returns every tensor of
the format under its name, so ``golden.compare_traces`` checks it.

The benchmark (one thread each: threadpoolctl for numpy's BLAS,
``torch.set_num_threads(1)``; CPU time of the process)::

    python benchmarks/torch_batched.py [--seconds S] [--dtype float32] [--compile]
        [--env cn3] [--algo vm3ac] [--rounds 5] [--set hidden=128,128 batch_size=128]

1. exports a reference trace (``golden.export_update_trace``, K = 3 steps)
   for the configuration (cn3's dimensions from the environment registry,
   hidden 128,128, batch 128 by default) and checks every torch variant on it
   with ``golden.compare_traces`` at the golden tolerances (PASS/FAIL per
   variant; on a FAIL it prints the report and no timing, exit status 1);
2. replays the trace's minibatches and noise in a loop, interleaved in
   ``--rounds`` rounds of ``S / rounds`` CPU seconds per variant (``S``
   default 10): the reference's ``vm3ac_ref.update.update_step``, and the
   batched torch step (the very model just checked) with
   ``Adam(foreach=False)``, ``Adam(foreach=True)`` and ``Adam(fused=True)``
   (skipped with a message where the build has no fused CPU Adam);
3. prints the median updates/s per variant, its range over the rounds, the
   ratio reference/variant and the best torch variant (issue 14 asks for a
   ratio of at least 2 to it).

``--compile`` adds ``torch.compile`` of the step's forward (losses; the
backward through AOTAutograd) with ``Adam(fused=True)`` (foreach where the
build has no fused Adam), checked like the others.  It works offline
(Inductor needs a C++ compiler): the first compilation took about 40 s of
wall time on this shared 2-core machine, later runs reuse Inductor's
on-disk cache (about 2 s).  It was slower than the eager fused variant here
(about 0.85x), so it is opt-in; where it fails to compile it is skipped
with a message.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

BUGS = ("missing-stop-grad", "log-shortcut", "polyak-before-adam")
BATCH_FIELDS = ("x", "obs", "actions", "rewards", "x_next", "obs_next", "terminated")
NOISE_FIELDS = ("z", "eps", "z_extra")
BUFFERS = ("actor", "critic")
DTYPES = {"float64": torch.float64, "float32": torch.float32}
HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


# ------------------------------------------------------------------ trace I/O
# Reading a trace is the example port's code (examples/torch_port/port.py), loaded by
# path: both PyTorch implementations read the reference's inputs the same way, and
# neither imports vm3ac_ref.
PORT_PATH = Path(__file__).resolve().parents[1] / "examples" / "torch_port" / "port.py"


def _load_port():
    spec = importlib.util.spec_from_file_location("torch_port", PORT_PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_PORT = _load_port()
read_trace = _PORT.read_reference  # (manifest, {name: array}) of a trace stem
update_prefixes = _PORT.update_prefixes  # ["update/0/", ...] in step order


# ------------------------------------------------------------------ helpers
def mlp(layers: list[tuple[torch.Tensor, torch.Tensor]], x: torch.Tensor, out_tanh: bool):
    """``[Linear, ReLU]* -> Linear (-> tanh)`` of a stack: ``x (S, R, in) -> (S, R, out)``.

    ``layers`` holds ``(W (S, in, out), b (S, 1, out))``; ``y = b + x W``.
    """
    h = x
    for k, (W, b) in enumerate(layers):
        h = torch.baddbmm(b, h, W)  # (S, R, out_k)
        if k < len(layers) - 1:
            h = h.relu_()  # in place: baddbmm keeps its inputs, not its output
    return torch.tanh(h) if out_tanh else h


# The two densities' stable forms are the port's, elementwise and shape-agnostic.
log1m_tanh_sq = _PORT.log1m_tanh_sq  # (u, shortcut) -> log(1 - tanh(u)^2)
gauss_log_q = _PORT.gauss_log_q  # (target, mean, sigma) -> log N(target; mean, sigma^2 I)


def pair_indices(n_agents: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``partner (N, N-1)``: j = m + [m >= i]; ``mirror (N, N-1)``: the slot of i in j's list."""
    i = torch.arange(n_agents)[:, None]  # (N, 1)
    m = torch.arange(n_agents - 1)[None]  # (1, N-1)
    partner = m + (m >= i).long()  # (N, N-1)
    mirror = (i - (i > partner).long()).expand(n_agents, n_agents - 1)  # (N, N-1)
    return partner, mirror


def to_numpy(v) -> np.ndarray:
    if isinstance(v, torch.Tensor):
        return v.detach().cpu().numpy().copy()
    return np.asarray(v)


# ------------------------------------------------------------------ the step
class BatchedVM3AC:
    """Networks, Adam and one VM3-AC gradient step, batched over agents and pairs.

    ``adam`` holds extra ``torch.optim.Adam`` options (``foreach``,
    ``fused``); ``bugs`` injects the port's known mistakes (for the tests).
    """

    def __init__(self, manifest: dict, arrays: dict[str, np.ndarray], bugs=(), **adam):
        unknown = set(bugs) - set(BUGS)
        if unknown:
            raise ValueError(f"unknown bug(s) {sorted(unknown)}; expected some of {BUGS}")
        self.cfg, self.der = manifest["config"]["algo"], manifest["derived"]
        self.dims, self.layout = manifest["dims"], manifest["layout"]
        self.dtype = DTYPES[self.cfg["dtype"]]
        self.arrays, self.bugs = arrays, set(bugs)
        N = self.dims["n_agents"]
        self.eye = torch.eye(N, dtype=torch.bool)[:, :, None, None]  # (N, N, 1, 1)
        self.onehot = torch.eye(N, dtype=self.dtype)  # (N, N)
        self.partner, self.mirror = pair_indices(N)  # (N, N-1)
        self.load(update_prefixes(manifest)[0], adam)

    def tensor(self, name: str) -> torch.Tensor:
        return torch.from_numpy(np.array(self.arrays[name])).to(self.dtype)

    def load(self, prefix: str, adam: dict) -> None:
        """Parameters and target from the trace's ``before/*`` of its first step; fresh Adam.

        A trace's first update starts from t = 0 (zero moments, Adam's own
        initial state); steps are chained from there (no ``--reload``).
        """
        get = {b: {e["name"]: self.tensor(f"{prefix}before/{b}/{e['name']}") for e in lay}
               for b, lay in self.layout.items()}  # fmt: skip
        self.params = {b: {k: v.requires_grad_() for k, v in get[b].items()} for b in BUFFERS}
        self.target = get["target"]
        a = self.der["adam"]
        self.opt = {}
        for b, ps in self.params.items():
            if int(self.arrays[f"{prefix}before/adam_t/{b}"]) != 0:
                raise ValueError(f"{prefix}before/adam_t/{b}: expected a fresh optimizer (t = 0)")
            self.opt[b] = torch.optim.Adam(list(ps.values()), lr=a["lr"], eps=a["eps"],
                                           betas=(a["beta1"], a["beta2"]), **adam)  # fmt: skip
        self.nets = {kind: self.layers(buf, kind) for buf, kind in self.kinds()}
        self.nets["q_frozen"] = [(W.detach(), b.detach()) for W, b in self.nets["q"]]
        self.nets["v_bar"] = self.layers("target", "v")

    def kinds(self) -> list[tuple[str, str]]:
        kinds = [("actor", "policy"), ("critic", "q"), ("critic", "v")]
        return kinds + ([("actor", "qxi")] if self.der["uses_mi"] else [])

    def layers(self, buf: str, kind: str) -> list[tuple[torch.Tensor, torch.Tensor]]:
        src = self.target if buf == "target" else self.params[buf]
        n = sum(k.startswith(f"{kind}/W") for k in src)
        return [(src[f"{kind}/W{k}"], src[f"{kind}/b{k}"]) for k in range(n)]

    # ------------------------------------------------------------ policy
    def policy(self, obs, noise) -> dict[str, torch.Tensor]:
        """Heads at every latent, the fresh actions and log pi (eq:monte_policy, D-62)."""
        N, B, O = obs.shape
        lo, hi = self.cfg["log_std_min"], self.cfg["log_std_max"]
        latents = torch.cat([noise["z"][None], noise["z_extra"]], 0)  # (L, B, Z)
        L, Z = latents.shape[0], latents.shape[-1]
        inp = torch.cat([obs[:, None].expand(N, L, B, O), latents[None].expand(N, L, B, Z)], -1)
        out = mlp(self.nets["policy"], inp.reshape(N, L * B, O + Z), False)  # (N, L B, 2A)
        mu, raw = out.reshape(N, L, B, -1).chunk(2, dim=-1)  # (N, L, B, A) each
        log_std = lo + 0.5 * (hi - lo) * (torch.tanh(raw) + 1.0)  # (N, L, B, A), D-05
        eps = noise["eps"]
        u = mu[:, 0] + torch.exp(log_std[:, 0]) * eps  # (N, B, A)
        a = torch.tanh(u)  # (N, B, A)
        log_det = log1m_tanh_sq(u, "log-shortcut" in self.bugs).sum(-1)  # (N, B)
        if L == 1:
            log_pi = (-0.5 * eps**2 - log_std[:, 0] - HALF_LOG_2PI).sum(-1) - log_det  # (N, B)
        else:  # nce: the generating latent's residual is eps itself, the others' from u
            r = torch.cat([eps[:, None], (u[:, None] - mu[:, 1:]) / torch.exp(log_std[:, 1:])], 1)
            log_p = (-0.5 * r**2 - log_std - HALF_LOG_2PI).sum(-1) - log_det[:, None]  # (N, L, B)
            log_pi = torch.logsumexp(log_p, 1) - math.log(L)  # (N, B)
        return {"mu": mu, "log_std": log_std, "u": u, "actions": a, "log_pi": log_pi}

    # ----------------------------------------------------------- critics
    def critic_input(self, x, obs, joint) -> torch.Tensor:
        """Input of Q^{i,1}, Q^{i,2} for every agent i, ``(2N, B, in)``.

        ``joint (N, N, B, A)``: row i the actions agent i's critics see.
        Centralised ``[x, a^1..a^N]``; I-SAC ``[o^i, a^i]``.
        """
        N, _, B, A = joint.shape
        if self.der["centralized"]:
            acts = joint.permute(0, 2, 1, 3).reshape(N, B, N * A)  # (N, B, N A)
            inp = torch.cat([x[None].expand(N, *x.shape), acts], -1)  # (N, B, X + N A)
        else:
            inp = torch.cat([obs, torch.diagonal(joint, 0, 0, 1).permute(2, 0, 1)], -1)
        return inp.repeat(2, 1, 1)  # (2N, B, in): network (k-1) N + i is Q^{i,k}

    # ------------------------------------------------------ variational q
    def qxi_means(self, obs, a) -> torch.Tensor:
        """``mu^{i->j} = mu_xi^i([o^i, o^j, a^i, onehot_N(j)])``, every pair: ``(N, N-1, B, A)``."""
        N, B, O = obs.shape
        A, P = a.shape[-1], N - 1
        inp = torch.cat([obs[:, None].expand(N, P, B, O), obs[self.partner],
                         a[:, None].expand(N, P, B, A),
                         self.onehot[self.partner][:, :, None].expand(N, P, B, N)], -1)  # fmt: skip
        out = mlp(self.nets["qxi"], inp.reshape(N, P * B, -1), True)  # (N, (N-1) B, A)
        return out.reshape(N, P, B, A)

    def log_q_terms(self, obs, a) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Means, term (b) ``lambda^{j|i}`` (live in a^i, xi^i) and (a) ``lambda^{i|j}``.

        Term (a) of agent i and partner j is agent j's mean mu^{j->i} at a^i,
        a constant (Sec. 4.1); ``missing-stop-grad`` keeps its gradient in
        a^i and xi^j (agent j's net on sg(a^j), as the port's mistake).
        """
        sigma, a_det = self.cfg["sigma_q"], a.detach()
        means = self.qxi_means(obs, a)  # (N, N-1, B, A)
        lam_b = gauss_log_q(a_det[self.partner], means, sigma)  # (N, N-1, B)
        if "missing-stop-grad" in self.bugs:
            other = self.qxi_means(obs, a_det)[self.partner, self.mirror]  # (N, N-1, B, A)
            lam_a = gauss_log_q(a[:, None], other, sigma)  # (N, N-1, B)
        else:
            other = means.detach()[self.partner, self.mirror]  # (N, N-1, B, A)
            lam_a = gauss_log_q(a_det[:, None], other, sigma)  # (N, N-1, B)
        return means, lam_b, lam_a

    # -------------------------------------------------------------- step
    def forward(self, batch, noise) -> tuple[dict, torch.Tensor]:
        """Every intermediate and loss of one step; ``(record, total loss)``."""
        rec = self.policy(batch["obs"], noise)
        a, N = rec["actions"], self.dims["n_agents"]
        beta, c = self.der["temperature"], self.der["mi_coefficient"]
        joint = torch.where(self.eye, a[None], a.detach()[None])  # (N, N, B, A): own a~^i live
        q = mlp(self.nets["q_frozen"], self.critic_input(batch["x"], batch["obs"], joint), False)
        rec["q1"], rec["q2"] = q[..., 0].reshape(2, N, -1)  # (N, B) each
        mi = torch.zeros_like(rec["log_pi"])  # (N, B)
        if self.der["uses_mi"]:
            rec["qxi_mean"], rec["log_q_b"], rec["log_q_a"] = self.log_q_terms(batch["obs"], a)
            mi = rec["mi"] = (rec["log_q_a"] + rec["log_q_b"]).sum(1)  # (N, B)
        q_min = torch.minimum(rec["q1"], rec["q2"])  # (N, B)
        q_act = rec["q1"] if self.cfg["actor_q"] == "q1" else q_min
        rec["loss/actor"] = (-q_act + beta * rec["log_pi"] - c * mi).mean(1)  # (N,)
        v_hat = (q_min - beta * rec["log_pi"] + c * mi).detach()  # (N, B)
        cen = self.der["centralized"]
        v_in = batch["x"].expand(N, *batch["x"].shape) if cen else batch["obs"]
        v = mlp(self.nets["v"], v_in, False)[..., 0]  # (N, B)
        rec |= {"value/v_hat": v_hat, "value/v": v, "loss/v": 0.5 * ((v - v_hat) ** 2).mean(1)}
        rec |= self.critic_losses(batch)
        total = rec["loss/actor"].sum() + rec["loss/v"].sum() + rec["loss/q"].sum()
        return rec, total

    def critic_losses(self, batch) -> dict[str, torch.Tensor]:
        """eq:loss_critic1/2: targets from V_bar(x'), both critics at the buffer actions."""
        N, gamma = self.dims["n_agents"], self.cfg["gamma"]
        with torch.no_grad():
            cen = self.der["centralized"]
            nxt = batch["x_next"].expand(N, *batch["x_next"].shape) if cen else batch["obs_next"]
            v_bar = mlp(self.nets["v_bar"], nxt, False)[..., 0]  # (N, B)
            q_hat = batch["rewards"] + gamma * (1.0 - batch["terminated"]) * v_bar  # (N, B)
        acts = batch["actions"]
        joint = acts[None].expand(N, *acts.shape)  # (N, N, B, A)
        inp = self.critic_input(batch["x"], batch["obs"], joint)  # (2N, B, in)
        q = mlp(self.nets["q"], inp, False)[..., 0].reshape(2, N, -1)  # (2, N, B)
        loss_q = 0.5 * ((q - q_hat) ** 2).mean(-1)  # (2, N)
        return {"critic/v_bar_next": v_bar, "critic/q_hat": q_hat, "critic/q": q, "loss/q": loss_q}

    def step(self, batch, noise) -> dict[str, torch.Tensor]:
        """One gradient step on tensors ``batch``, ``noise``: backward, Adam, Polyak."""
        for opt in self.opt.values():
            opt.zero_grad(set_to_none=True)
        rec, total = self.forward(batch, noise)
        total.backward()
        for ps in self.params.values():
            for p in ps.values():
                if p.grad is None:  # unused in this configuration: Adam still steps it
                    p.grad = torch.zeros_like(p)
        per_step = self.cfg["target_update"] == "per_step"
        if per_step and "polyak-before-adam" in self.bugs:
            self.polyak()
        for opt in self.opt.values():
            opt.step()
        if per_step and "polyak-before-adam" not in self.bugs:
            self.polyak()
        return rec

    def polyak(self) -> None:
        """``psi_bar <- tau psi + (1 - tau) psi_bar`` (Algorithm 1, SAC; D-63)."""
        tau = self.cfg["tau"]
        with torch.no_grad():
            for k, t in self.target.items():
                t.copy_(tau * self.params["critic"][k] + (1.0 - tau) * t)

    # ------------------------------------------------------------- inputs
    def inputs(self, prefix: str) -> tuple[dict, dict]:
        """The trace's minibatch and noise of one step, as tensors of the trace dtype."""
        batch = {f: self.tensor(f"{prefix}batch/{f}") for f in BATCH_FIELDS}
        noise = {f: self.tensor(f"{prefix}noise/{f}") for f in NOISE_FIELDS}
        return batch, noise


# ------------------------------------------------------------ the candidate
def snapshot(model: BatchedVM3AC, prefix: str, when: str) -> dict[str, np.ndarray]:
    """Parameters, target and Adam state of ``model`` under the format's names."""
    out = {f"{prefix}{when}/{b}/{k}": v for b in BUFFERS for k, v in model.params[b].items()}
    out |= {f"{prefix}{when}/target/{k}": v for k, v in model.target.items()}
    for b in BUFFERS:
        states = [model.opt[b].state.get(p, {}) for p in model.params[b].values()]
        for (k, p), s in zip(model.params[b].items(), states, strict=True):
            out[f"{prefix}{when}/adam_m/{b}/{k}"] = s.get("exp_avg", torch.zeros_like(p))
            out[f"{prefix}{when}/adam_v/{b}/{k}"] = s.get("exp_avg_sq", torch.zeros_like(p))
        t = int(states[0]["step"]) if states and "step" in states[0] else 0
        out[f"{prefix}{when}/adam_t/{b}"] = np.int64(t)
    return {k: to_numpy(v) for k, v in out.items()}


def record(model: BatchedVM3AC, prefix: str, batch, noise, rec) -> dict[str, np.ndarray]:
    """The step's inputs, intermediates and gradients under the format's names.

    A training-run trace's ``replay/*`` tensors (inputs of the loop) pass through.
    """
    out = {k: v for k, v in model.arrays.items() if k.startswith(f"{prefix}replay/")}
    out |= {f"{prefix}batch/{k}": v for k, v in batch.items()}
    out |= {f"{prefix}noise/{k}": v for k, v in noise.items()}
    out |= {f"{prefix}{k if '/' in k else 'actor/' + k}": v for k, v in rec.items()}
    for b in BUFFERS:
        out |= {f"{prefix}grad/{b}/{k}": p.grad for k, p in model.params[b].items()}
    return {k: to_numpy(v) for k, v in out.items()}


def chain(model: BatchedVM3AC, manifest: dict) -> dict[str, np.ndarray]:
    """Every tensor of ``model``'s steps chained over the trace's updates (its own state)."""
    trace: dict[str, np.ndarray] = {}
    for prefix in update_prefixes(manifest):
        batch, noise = model.inputs(prefix)
        before = snapshot(model, prefix, "before")
        rec = model.step(batch, noise)
        trace |= before | record(model, prefix, batch, noise, rec)
        trace |= snapshot(model, prefix, "after")
    return trace


def candidate_trace(reference, bugs=(), **adam) -> dict[str, np.ndarray]:
    """The candidate trace of the batched step on the reference trace ``reference``."""
    manifest, arrays = read_trace(reference)
    return chain(BatchedVM3AC(manifest, arrays, bugs, **adam), manifest)


# ------------------------------------------------------------ the benchmark
STEPS = 3  # distinct minibatches in the replayed loop (and steps of the checked trace)
WARMUP = 2  # untimed steps first (allocation, torch's first-call overheads)
COMPILE = "torch compile"  # the --compile variant: forward compiled, Adam fused where it can be


def fused_adam_available() -> str | None:
    """None if ``Adam(fused=True)`` steps a CPU tensor of this build, else why not."""
    p = torch.zeros(2, requires_grad=True)
    p.grad = torch.ones(2)
    try:
        torch.optim.Adam([p], fused=True).step()
    except (RuntimeError, ValueError, NotImplementedError) as err:
        return str(err).splitlines()[0]
    return None


def torch_variants(compiled: bool) -> dict[str, dict]:
    """The Adam options of each timed torch variant (fused, compile only where they work)."""
    variants = {"torch foreach=False": {"foreach": False}, "torch foreach=True": {"foreach": True}}
    why = fused_adam_available()
    if why is None:
        variants["torch fused=True"] = {"fused": True}
    else:
        print(f"skipping torch fused=True: {why}")
    if compiled:
        variants[COMPILE] = {"fused": True} if why is None else {"foreach": True}
    return variants


def checked_model(stem: Path, name: str, adam: dict):
    """``(model, candidate, seconds)``: the variant's model after its chained candidate trace.

    The compile variant's ``forward`` is ``torch.compile``d; the first step
    compiles it (``seconds``: wall time of the whole candidate).
    """
    manifest, arrays = read_trace(stem)
    model = BatchedVM3AC(manifest, arrays, **adam)
    if name == COMPILE:
        model.forward = torch.compile(model.forward)
    start = time.perf_counter()
    candidate = chain(model, manifest)
    return model, candidate, time.perf_counter() - start


def torch_stepper(model: BatchedVM3AC, manifest: dict):
    """``step(i)``: ``model``'s step on minibatch ``i % STEPS`` (inputs converted once)."""
    inputs = [model.inputs(p) for p in update_prefixes(manifest)]
    return lambda i: model.step(*inputs[i % len(inputs)])


def reference_stepper(trace, config, dims):
    """``step(i)``: ``vm3ac_ref.update.update_step`` on the trace's minibatch ``i % STEPS``."""
    from vm3ac_ref.batch import Batch, Noise  # the driver only: the torch side stays independent
    from vm3ac_ref.update import init_state, update_step

    cfg, inputs = config.algo, []
    for k in range(STEPS):
        t = {f: trace.tensors[f"update/{k}/batch/{f}"] for f in Batch.__dataclass_fields__}
        z = {f: trace.tensors[f"update/{k}/noise/{f}"] for f in Noise.__dataclass_fields__}
        inputs.append((Batch(**t), Noise(**z)))
    state = [init_state(np.random.default_rng(config.train.seed), dims, cfg)]

    def step(i: int) -> None:
        state[0] = update_step(state[0], *inputs[i % STEPS], cfg, dims)[0]

    return step


def interleaved_rates(steppers: dict, seconds: float, rounds: int) -> dict[str, list[float]]:
    """Updates per CPU second of each stepper, ``rounds`` rounds of ``seconds / rounds`` each."""
    for step in steppers.values():
        for i in range(WARMUP):
            step(i)
    done = dict.fromkeys(steppers, 0)
    rates: dict[str, list[float]] = {name: [] for name in steppers}
    for _ in range(rounds):
        for name, step in steppers.items():
            n, start = 0, time.process_time()
            while (elapsed := time.process_time() - start) < seconds / rounds:
                step(done[name] + n)
                n += 1
            done[name] += n
            rates[name].append(n / elapsed)
    return rates


def check_variants(stem: Path, variants: dict) -> dict | None:
    """Each variant's model, checked against the reference trace; None if any FAILs."""
    from vm3ac_ref import golden

    models, manifest = {}, read_trace(stem)[0]
    for name, adam in variants.items():
        try:
            model, candidate, seconds = checked_model(stem, name, adam)
        except Exception as err:  # torch.compile's errors have no common base but Exception
            if name != COMPILE:
                raise
            print(f"skipping {name}: {type(err).__name__}: {str(err).splitlines()[0]}")
            continue
        cmp = golden.compare_traces(stem, candidate)
        usage = max(c.usage for c in cmp.checks)
        passed = cmp.exit_status == golden.EXIT_OK
        print(f"{'PASS' if passed else 'FAIL'}: {name}, {len(cmp.checks)} tensors compared "
              f"(at most {usage:.2g} of a tolerance used; {seconds:.1f} s)")  # fmt: skip
        if not passed:
            print(golden.format_report(cmp))
            return None
        models[name] = torch_stepper(model, manifest)
    return models


def print_table(rates: dict[str, list[float]]) -> None:
    """Median updates/s, its round range, the ratio reference/variant; the best torch variant."""
    med = {name: statistics.median(r) for name, r in rates.items()}
    ref = med["reference"]
    print(f"{'variant':<22} {'updates/s':>10} {'rounds (min-max)':>18} {'ref/variant':>12}")
    for name, r in rates.items():
        span = f"{min(r):.1f}-{max(r):.1f}"
        print(f"{name:<22} {med[name]:10.1f} {span:>18} {ref / med[name]:12.2f}")
    best = max((n for n in med if n != "reference"), key=med.get)
    verdict = "meets" if ref / med[best] >= 2.0 else "does not meet"
    print(f"best PyTorch variant: {best}; reference/best = {ref / med[best]:.2f} "
          f"({verdict} issue 14's 2x)")  # fmt: skip


def main(argv=None) -> int:
    from threadpoolctl import threadpool_limits

    from vm3ac_ref import golden
    from vm3ac_ref.algorithms import resolve_config
    from vm3ac_ref.run import default_env_factory, env_dims

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="cn3")
    ap.add_argument("--algo", default="vm3ac")
    ap.add_argument("--dtype", default="float32", choices=sorted(DTYPES))
    ap.add_argument("--seconds", type=float, default=10.0, help="CPU seconds per variant")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--set", nargs="+", default=["hidden=128,128", "batch_size=128"])
    ap.add_argument("--compile", action="store_true", help="add a torch.compile variant")
    ap.add_argument("--out", default="/tmp/vm3ac_torch_batched", help="where the trace goes")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    sets = dict(pair.split("=", 1) for pair in args.set)
    config = resolve_config(args.env, args.algo, sets | {"dtype": args.dtype})
    env = default_env_factory(config)
    dims = env_dims(env)
    env.close()
    trace = golden.export_update_trace(config, dims, STEPS)
    stem = Path(args.out) / args.dtype
    golden.write_trace(trace, stem)
    print(f"{args.env} {args.algo} {args.dtype}: N {dims.n_agents}, hidden {config.algo.hidden}, "
          f"B {config.algo.batch_size}; torch {torch.__version__}, one thread each")  # fmt: skip
    with threadpool_limits(limits=1):
        torch_steppers = check_variants(stem, torch_variants(args.compile))
        if torch_steppers is None:
            print("FAIL: no timings (a variant is not the reference's update)")
            return 1
        steppers = {"reference": reference_stepper(trace, config, dims)} | torch_steppers
        rates = interleaved_rates(steppers, args.seconds, args.rounds)
    print(f"updates per CPU second, median of {args.rounds} interleaved rounds")
    print_table(rates)
    return 0


if __name__ == "__main__":
    sys.exit(main())
