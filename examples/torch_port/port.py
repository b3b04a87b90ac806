"""A compact PyTorch port of the VM3-AC update, checked against a golden trace.

Written from the paper (Sec. 4.1, eq:practical_value, eq:loss_critic1/2,
eq:loss_actor_va, eq:qxiiij) and ``docs/golden-format.md`` only: gradients
come from ``torch.autograd``, the optimizer is ``torch.optim.Adam``, and the
variational pairs are plain Python loops over ordered pairs (i, j).  Nothing
of ``vm3ac_ref`` is imported; the reference's inputs (initial parameters,
minibatches, noise) are read from its trace, and this port writes its own
trace with the same tensor names::

    python examples/torch_port/port.py REFERENCE --out CANDIDATE [--reload]
        [--bug missing-stop-grad|log-shortcut|polyak-before-adam]
    vm3ac golden compare REFERENCE CANDIDATE

``--bug`` injects a known mistake (for the conformance tests):
``missing-stop-grad`` lets term (a) of eq:qxiiij carry gradient;
``log-shortcut`` uses log(1 - a^2 + 1e-6) for the tanh log-determinant;
``polyak-before-adam`` averages the target with the value nets before
their Adam step instead of after it.
``--reload`` starts every step from the reference's ``before/*`` tensors
instead of chaining the port's own updates (localises a mistake to one step).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch

BUGS = ("missing-stop-grad", "log-shortcut", "polyak-before-adam")
BATCH_FIELDS = ("x", "obs", "actions", "rewards", "x_next", "obs_next", "terminated")
NOISE_FIELDS = ("z", "eps", "z_extra")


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


def log1m_tanh_sq(u: torch.Tensor, shortcut: bool) -> torch.Tensor:
    """``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))``; or the inexact shortcut."""
    if shortcut:
        return torch.log(1.0 - torch.tanh(u) ** 2 + 1e-6)
    return 2.0 * (math.log(2.0) - u - torch.nn.functional.softplus(-2.0 * u))


def gauss_log_q(target: torch.Tensor, mean: torch.Tensor, sigma: float) -> torch.Tensor:
    """``log N(target; mean, sigma^2 I)``, full density, summed over the last axis."""
    d = target.shape[-1]
    sq = ((target - mean) ** 2).sum(-1)
    return -sq / (2.0 * sigma**2) - 0.5 * d * math.log(2.0 * math.pi * sigma**2)


# -------------------------------------------------------------------- port
class Port:
    """The networks, optimizers and one update step of VM3-AC in PyTorch."""

    def __init__(self, manifest: dict, arrays: dict[str, np.ndarray], bugs=(), reload=False):
        unknown = set(bugs) - set(BUGS)
        if unknown:
            raise ValueError(f"unknown bug(s) {sorted(unknown)}; expected some of {BUGS}")
        self.cfg, self.der = manifest["config"]["algo"], manifest["derived"]
        self.dims, self.layout = manifest["dims"], manifest["layout"]
        self.dtype = {"float64": torch.float64, "float32": torch.float32}[self.cfg["dtype"]]
        self.arrays, self.bugs, self.reload = arrays, set(bugs), reload
        self.load_state(update_prefixes(manifest)[0])

    def tensor(self, name: str) -> torch.Tensor:
        return torch.from_numpy(np.array(self.arrays[name])).to(self.dtype)

    def load_state(self, prefix: str) -> None:
        """Parameters, target and Adam state from the trace's ``before/*`` of one step."""
        get = {b: {e["name"]: self.tensor(f"{prefix}before/{b}/{e['name']}") for e in lay}
               for b, lay in self.layout.items()}  # fmt: skip
        self.params = {b: {k: v.requires_grad_() for k, v in get[b].items()}
                       for b in ("actor", "critic")}  # fmt: skip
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

    # ------------------------------------------------------------ policy
    def policy(self, obs, noise):
        """Heads at every latent, the fresh actions and log pi (eq:monte_policy, D-62)."""
        N, cfg = self.dims["n_agents"], self.cfg
        lo, hi = cfg["log_std_min"], cfg["log_std_max"]
        latents = [noise["z"], *noise["z_extra"]]  # L tensors (B, Z)
        mus, lss = [], []
        for z in latents:
            inp = torch.cat([obs, z.expand(N, *z.shape)], -1)  # (N, B, O + Z)
            out = mlp(self.net("actor", "policy"), inp, False)
            m, raw = out.chunk(2, dim=-1)
            mus.append(m)
            lss.append(lo + 0.5 * (hi - lo) * (torch.tanh(raw) + 1.0))
        mu, log_std = torch.stack(mus, 1), torch.stack(lss, 1)  # (N, L, B, A)
        eps = noise["eps"]
        u = mu[:, 0] + torch.exp(log_std[:, 0]) * eps  # (N, B, A)
        a = torch.tanh(u)
        log_det = log1m_tanh_sq(u, "log-shortcut" in self.bugs).sum(-1)  # (N, B)
        half_log_2pi = 0.5 * math.log(2.0 * math.pi)
        log_p = [(-0.5 * eps**2 - log_std[:, 0] - half_log_2pi).sum(-1) - log_det]
        for li in range(1, len(latents)):
            r = (u - mu[:, li]) / torch.exp(log_std[:, li])
            log_p.append((-0.5 * r**2 - log_std[:, li] - half_log_2pi).sum(-1) - log_det)
        log_pi = torch.logsumexp(torch.stack(log_p, 0), 0) - math.log(len(log_p))  # (N, B)
        return {"mu": mu, "log_std": log_std, "u": u, "actions": a, "log_pi": log_pi}

    # ----------------------------------------------------------- critics
    def critic_input(self, x, obs, acts, i):
        """Agent i's critic input: ``[x, a^1..a^N]`` or (I-SAC) ``[o^i, a^i]``."""
        if self.der["centralized"]:
            return torch.cat([x, *acts], -1)  # (B, X + N A)
        return torch.cat([obs[i], acts[i]], -1)  # (B, O + A)

    def q_pair(self, x, obs, acts, i):
        """``Q^{i,1}, Q^{i,2}`` at agent i's input (networks i and N + i of the stack)."""
        N, inp = self.dims["n_agents"], self.critic_input(x, obs, acts, i)
        q = self.net("critic", "q")
        q1 = mlp(pick(q, i), inp[None], False)[0, :, 0]
        q2 = mlp(pick(q, N + i), inp[None], False)[0, :, 0]
        return q1, q2

    # ------------------------------------------------------ variational q
    def qxi_mean(self, k, j, obs, a_k):
        """``mu_xi^k([o^k, o^j, a^k, onehot_N(j)])`` for the pair (k predicts j), ``(B, A)``."""
        N, B = self.dims["n_agents"], obs.shape[1]
        onehot = torch.zeros(B, N, dtype=self.dtype)
        onehot[:, j] = 1.0
        inp = torch.cat([obs[k], obs[j], a_k, onehot], -1)  # (B, 2 O + A + N)
        return mlp(pick(self.net("actor", "qxi"), k), inp[None], True)[0]

    def log_q_terms(self, obs, a):
        """Terms (b) ``lambda^{j|i}`` (live in a^i, xi^i) and (a) ``lambda^{i|j}`` (constant).

        Term (a) of agent i and partner j is agent j's net predicting a^i:
        ``log q_xi^j(a^i | a^j, o^j, o^i)``; with ``missing-stop-grad`` it
        keeps its gradient in a^i and xi^j.
        """
        N, sigma = self.dims["n_agents"], self.cfg["sigma_q"]
        means, lam_b, lam_a = [], [], []
        for i in range(N):
            partners = [j for j in range(N) if j != i]
            mu_i = [self.qxi_mean(i, j, obs, a[i]) for j in partners]
            means.append(torch.stack(mu_i))
            lam_b.append(torch.stack([gauss_log_q(a[j].detach(), m, sigma)
                                      for j, m in zip(partners, mu_i, strict=True)]))  # fmt: skip
            terms = [gauss_log_q(a[i], self.qxi_mean(j, i, obs, a[j].detach()), sigma)
                     for j in partners]  # fmt: skip
            term_a = torch.stack(terms)
            lam_a.append(term_a if "missing-stop-grad" in self.bugs else term_a.detach())
        return torch.stack(means), torch.stack(lam_b), torch.stack(lam_a)  # (N, N-1, B[, A])

    # -------------------------------------------------------------- step
    def forward(self, batch, noise) -> tuple[dict, torch.Tensor, torch.Tensor]:
        """Every intermediate and loss of one step; returns (record, actor loss, critic loss)."""
        rec = self.policy(batch["obs"], noise)
        a, N = rec["actions"], self.dims["n_agents"]
        beta, c = self.der["temperature"], self.der["mi_coefficient"]
        q1, q2 = [], []
        for i in range(N):  # own action live, the others stop-gradient (derivations 1.5 item 5)
            acts = [a[j] if j == i else a[j].detach() for j in range(N)]
            qi = self.q_pair(batch["x"], batch["obs"], acts, i)
            q1.append(qi[0])
            q2.append(qi[1])
        rec["q1"], rec["q2"] = torch.stack(q1), torch.stack(q2)  # (N, B)
        mi = torch.zeros_like(rec["log_pi"])
        if self.der["uses_mi"]:
            rec["qxi_mean"], rec["log_q_b"], rec["log_q_a"] = self.log_q_terms(batch["obs"], a)
            mi = rec["mi"] = (rec["log_q_a"] + rec["log_q_b"]).sum(1)  # (N, B)
        q_act = rec["q1"] if self.cfg["actor_q"] == "q1" else torch.minimum(rec["q1"], rec["q2"])
        rec["loss/actor"] = (-q_act + beta * rec["log_pi"] - c * mi).mean(1)  # (N,)
        v_hat = (torch.minimum(rec["q1"], rec["q2"]) - beta * rec["log_pi"] + c * mi).detach()
        v_in = batch["x"].expand(N, *batch["x"].shape) if self.der["centralized"] else batch["obs"]
        v = mlp(self.net("critic", "v"), v_in, False)[..., 0]  # (N, B)
        rec |= {"value/v_hat": v_hat, "value/v": v, "loss/v": 0.5 * ((v - v_hat) ** 2).mean(1)}
        rec |= self.critic_losses(batch)
        critic_total = rec["loss/v"].sum() + rec["loss/q"].sum()
        return rec, rec["loss/actor"].sum(), critic_total

    def critic_losses(self, batch) -> dict:
        """eq:loss_critic1/2: targets from V_bar(x'), both critics at the buffer actions."""
        N, gamma = self.dims["n_agents"], self.cfg["gamma"]
        cen = self.der["centralized"]
        with torch.no_grad():
            nxt = batch["x_next"].expand(N, *batch["x_next"].shape) if cen else batch["obs_next"]
            v_bar = mlp(self.net("target", "v"), nxt, False)[..., 0]  # (N, B)
            q_hat = batch["rewards"] + gamma * (1.0 - batch["terminated"]) * v_bar
        acts = list(batch["actions"])
        q = torch.stack([torch.stack(self.q_pair(batch["x"], batch["obs"], acts, i))
                         for i in range(N)], 1)  # (2, N, B)  # fmt: skip
        loss_q = 0.5 * ((q - q_hat) ** 2).mean(-1)  # (2, N)
        return {"critic/v_bar_next": v_bar, "critic/q_hat": q_hat, "critic/q": q, "loss/q": loss_q}

    def step(self, prefix: str, record: bool = True) -> dict[str, np.ndarray]:
        """One gradient step on the reference's batch and noise of ``prefix``; its tensors."""
        if self.reload:
            self.load_state(prefix)
        batch = {f: self.tensor(f"{prefix}batch/{f}") for f in BATCH_FIELDS}
        noise = {f: self.tensor(f"{prefix}noise/{f}") for f in NOISE_FIELDS}
        out = self.snapshot(prefix, "before") if record else {}
        rec, actor_total, critic_total = self.forward(batch, noise)
        grads = {}
        for buf, total in (("actor", actor_total), ("critic", critic_total)):
            ps = list(self.params[buf].values())
            gs = torch.autograd.grad(total, ps, allow_unused=True)
            for p, g in zip(ps, gs, strict=True):
                p.grad = torch.zeros_like(p) if g is None else g
            grads[buf] = dict(zip(self.params[buf], [p.grad for p in ps], strict=True))
        per_step = self.cfg["target_update"] == "per_step"
        if per_step and "polyak-before-adam" in self.bugs:
            self.polyak()
        for buf in ("actor", "critic"):
            self.opt[buf].step()
        if per_step and "polyak-before-adam" not in self.bugs:
            self.polyak()
        if not record:
            return {}
        return out | self.record(prefix, batch, noise, rec, grads) | self.snapshot(prefix, "after")

    def polyak(self) -> None:
        """``psi_bar <- tau psi + (1 - tau) psi_bar`` (Algorithm 1, SAC)."""
        tau = self.cfg["tau"]
        with torch.no_grad():
            for k, t in self.target.items():
                t.copy_(tau * self.params["critic"][k] + (1.0 - tau) * t)

    # ------------------------------------------------------------- record
    def snapshot(self, prefix: str, when: str) -> dict[str, np.ndarray]:
        """Parameters (before) or Adam state then parameters (after), by the format's names."""
        params = {"actor": self.params["actor"], "critic": self.params["critic"]}
        params["target"] = self.target
        adam = {}
        for buf in ("actor", "critic"):
            st = [self.opt[buf].state.get(p, {}) for p in self.params[buf].values()]
            for mom, key in (("m", "exp_avg"), ("v", "exp_avg_sq")):
                for (k, p), s in zip(self.params[buf].items(), st, strict=True):
                    value = s.get(key, torch.zeros_like(p))
                    adam[f"{prefix}{when}/adam_{mom}/{buf}/{k}"] = value
            step = int(st[0]["step"]) if st and "step" in st[0] else 0
            adam[f"{prefix}{when}/adam_t/{buf}"] = np.int64(step)
        par = {f"{prefix}{when}/{b}/{k}": v for b, ps in params.items() for k, v in ps.items()}
        ordered = {**par, **adam} if when == "before" else {**adam, **par}
        return {k: to_numpy(v) for k, v in ordered.items()}

    def record(self, prefix, batch, noise, rec, grads) -> dict[str, np.ndarray]:
        """The step's inputs, intermediates and gradients under the format's names.

        A training-run trace's ``replay/*`` tensors (inputs of the loop, not
        of the update) are passed through unchanged.
        """
        replay = f"{prefix}replay/"
        out = {k: v for k, v in self.arrays.items() if k.startswith(replay)}
        out |= {f"{prefix}batch/{k}": v for k, v in batch.items()}
        out |= {f"{prefix}noise/{k}": v for k, v in noise.items()}
        out |= {f"{prefix}{k if '/' in k else 'actor/' + k}": v for k, v in rec.items()}
        out |= {f"{prefix}grad/{b}/{k}": g for b, gs in grads.items() for k, g in gs.items()}
        return {k: to_numpy(v) for k, v in out.items()}


def to_numpy(v) -> np.ndarray:
    if isinstance(v, torch.Tensor):
        return v.detach().cpu().numpy().copy()
    return np.asarray(v)


def run_port(reference, out, bugs=(), reload=False) -> Path:
    """Port every update step of ``reference``; write the candidate ``out.npz``."""
    manifest, arrays = read_reference(reference)
    port = Port(manifest, arrays, bugs, reload)
    trace: dict[str, np.ndarray] = {}
    for prefix in update_prefixes(manifest):
        trace |= port.step(prefix)
    out = Path(out)
    out = out.with_suffix("") if out.suffix in (".npz", ".json") else out
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(f"{out}.npz", **trace)
    return Path(f"{out}.npz")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("reference", help="reference trace stem (or its .npz / .json)")
    p.add_argument("--out", required=True, help="candidate trace stem to write")
    p.add_argument("--bug", action="append", choices=BUGS, default=[])
    p.add_argument("--reload", action="store_true", help="start each step from the reference")
    args = p.parse_args(argv)
    path = run_port(args.reference, args.out, args.bug, args.reload)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
