"""A compact PyTorch port of the VM3-AC update, checked against a golden trace.

Written from the paper (Sec. 4.1, eq:practical_value, eq:loss_critic1/2,
eq:loss_actor_va, eq:qxiiij) and ``docs/golden-format.md`` only: gradients
come from ``torch.autograd``, the optimizer is ``torch.optim.Adam``, and the
variational pairs are plain Python loops over ordered pairs (i, j).  Nothing
of ``vm3ac_ref`` is imported; the reference's inputs (initial parameters,
minibatches, noise) are read from its trace, and this port writes its own
trace with the same tensor names.  A MADDPG or MAVEN trace is ported by
``baselines.py`` (the same command)::

    python examples/torch_port/port.py REFERENCE --out CANDIDATE [--reload]
        [--polyak literal|rearranged|lerp] [--bug NAME ...]
    vm3ac golden compare REFERENCE CANDIDATE

``--bug`` injects a known mistake (for the conformance tests):
``missing-stop-grad`` lets term (a) of eq:qxiiij carry gradient;
``log-shortcut`` uses log(1 - a^2 + 1e-6) for the tanh log-determinant;
``polyak-before-adam`` averages the target with the value nets before
their Adam step instead of after it; ``online-target`` reads V_bar(x') of
the critic target from the online value nets.  ``--polyak`` writes the
target's average as the doc does (``literal``, the default), as
``target + tau (v - target)`` (``rearranged``) or with ``torch.lerp``: all
three are correct and pass (Sec. 8).  ``--reload`` starts every step from
the reference's ``before/*`` tensors instead of chaining the port's own
updates (localises a mistake to one step).
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
from pathlib import Path

import torch

# The sibling modules (port_common, baselines), also when this file is loaded by its path.
sys.path.insert(0, str(Path(__file__).resolve().parent))

from port_common import (
    POLYAK_FORMS,
    BasePort,
    log1m_tanh_sq,
    mlp,
    pick,
    read_reference,
    run_steps,
    update_prefixes,
    write_candidate,
)

__all__ = ["Port", "gauss_log_q", "log1m_tanh_sq", "mlp", "pick", "port_trace", "read_reference",
           "run_port", "update_prefixes"]  # fmt: skip
BUGS = ("missing-stop-grad", "log-shortcut", "polyak-before-adam", "online-target")


# ---------------------------------------------------------------- networks
def gauss_log_q(target: torch.Tensor, mean: torch.Tensor, sigma: float) -> torch.Tensor:
    """``log N(target; mean, sigma^2 I)``, full density, summed over the last axis."""
    d = target.shape[-1]
    sq = ((target - mean) ** 2).sum(-1)
    return -sq / (2.0 * sigma**2) - 0.5 * d * math.log(2.0 * math.pi * sigma**2)


# -------------------------------------------------------------------- port
class Port(BasePort):
    """The networks, optimizers and one update step of VM3-AC in PyTorch."""

    BUGS = BUGS
    NOISE_FIELDS = ("z", "eps", "z_extra")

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
    def forward(self, batch, noise) -> tuple[dict, dict[str, torch.Tensor]]:
        """Every intermediate (kind -> tensor) and the loss of each optimizer, of one step."""
        pol = self.policy(batch["obs"], noise)
        rec = {f"actor/{k}": v for k, v in pol.items()}
        a, N = pol["actions"], self.dims["n_agents"]
        beta, c = self.der["temperature"], self.der["mi_coefficient"]
        q1, q2 = [], []
        for i in range(N):  # own action live, the others stop-gradient (derivations 1.5 item 5)
            acts = [a[j] if j == i else a[j].detach() for j in range(N)]
            qi = self.q_pair(batch["x"], batch["obs"], acts, i)
            q1.append(qi[0])
            q2.append(qi[1])
        q1, q2 = torch.stack(q1), torch.stack(q2)  # (N, B)
        rec["actor/q1"], rec["actor/q2"] = q1, q2
        mi = torch.zeros_like(pol["log_pi"])
        if self.der["uses_mi"]:
            mean, lam_b, lam_a = self.log_q_terms(batch["obs"], a)
            rec |= {"actor/qxi_mean": mean, "actor/log_q_b": lam_b, "actor/log_q_a": lam_a}
            mi = rec["actor/mi"] = (lam_a + lam_b).sum(1)  # (N, B)
        q_act = q1 if self.cfg["actor_q"] == "q1" else torch.minimum(q1, q2)
        rec["loss/actor"] = (-q_act + beta * pol["log_pi"] - c * mi).mean(1)  # (N,)
        v_hat = (torch.minimum(q1, q2) - beta * pol["log_pi"] + c * mi).detach()
        v_in = batch["x"].expand(N, *batch["x"].shape) if self.der["centralized"] else batch["obs"]
        v = mlp(self.net("critic", "v"), v_in, False)[..., 0]  # (N, B)
        rec |= {"value/v_hat": v_hat, "value/v": v, "loss/v": 0.5 * ((v - v_hat) ** 2).mean(1)}
        rec |= self.critic_losses(batch)
        critic_total = rec["loss/v"].sum() + rec["loss/q"].sum()
        return rec, {"actor": rec["loss/actor"].sum(), "critic": critic_total}

    def critic_losses(self, batch) -> dict:
        """eq:loss_critic1/2: targets from V_bar(x'), both critics at the buffer actions."""
        N, gamma = self.dims["n_agents"], self.cfg["gamma"]
        cen = self.der["centralized"]
        source = "critic" if "online-target" in self.bugs else "target"  # the bug: V, not V_bar
        with torch.no_grad():
            nxt = batch["x_next"].expand(N, *batch["x_next"].shape) if cen else batch["obs_next"]
            v_bar = mlp(self.net(source, "v"), nxt, False)[..., 0]  # (N, B)
            q_hat = batch["rewards"] + gamma * (1.0 - batch["terminated"]) * v_bar
        acts = list(batch["actions"])
        q = torch.stack([torch.stack(self.q_pair(batch["x"], batch["obs"], acts, i))
                         for i in range(N)], 1)  # (2, N, B)  # fmt: skip
        loss_q = 0.5 * ((q - q_hat) ** 2).mean(-1)  # (2, N)
        return {"critic/v_bar_next": v_bar, "critic/q_hat": q_hat, "critic/q": q, "loss/q": loss_q}


# ------------------------------------------------------------------- run
def port_class(manifest: dict):
    """The port of the trace's algorithm: :class:`Port` (VM3-AC, its reductions) or a baseline's."""
    algo = manifest["config"]["algo"]["algo"]
    if algo in ("maddpg", "maven"):
        return importlib.import_module("baselines").PORTS[algo]
    return Port


def port_trace(manifest, arrays, bugs=(), reload=False, polyak="literal") -> dict:
    """Every update step of a reference (manifest, tensors) ported: the candidate's tensors."""
    return run_steps(port_class(manifest)(manifest, arrays, bugs, reload, polyak))


def run_port(reference, out, bugs=(), reload=False, polyak="literal") -> Path:
    """Port every update step of ``reference``; write the candidate ``out.npz``."""
    manifest, arrays = read_reference(reference)
    return write_candidate(port_trace(manifest, arrays, bugs, reload, polyak), out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("reference", help="reference trace stem (or its .npz / .json)")
    p.add_argument("--out", required=True, help="candidate trace stem to write")
    p.add_argument("--bug", action="append", default=[], help="an injectable mistake (docstring)")
    p.add_argument("--polyak", choices=POLYAK_FORMS, default="literal")
    p.add_argument("--reload", action="store_true", help="start each step from the reference")
    args = p.parse_args(argv)
    path = run_port(args.reference, args.out, args.bug, args.reload, args.polyak)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
