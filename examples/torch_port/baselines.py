"""PyTorch ports of the MADDPG and continuous-action MAVEN updates, checked against golden traces.

Written from ``docs/golden-format.md`` Sec. 10 and 11 only (nothing of
``vm3ac_ref`` is imported), on :class:`port_common.BasePort` (trace I/O,
autograd, ``torch.optim.Adam``, the target, recording).  ``port.py``
dispatches here on ``config.algo.algo``; the command is the same::

    python examples/torch_port/port.py REFERENCE --out CANDIDATE [--polyak lerp] [--bug ...]

Injectable mistakes: ``reg-on-mu`` (MADDPG: the policy regulariser on the
squashed action mu instead of the pre-tanh output), ``log-shortcut``
(MAVEN: log(1 - a^2 + 1e-6)), and for both ``online-target`` (the critic
target from the online networks) and ``polyak-before-adam``.
"""

from __future__ import annotations

import math

import torch
from port_common import BasePort, log1m_tanh_sq, mlp, pick


def joint(x: torch.Tensor, actions, *extra) -> torch.Tensor:
    """``[x, a^1, ..., a^N, *extra]`` per sample: (B, X + N A + ...)."""
    return torch.cat([x, *actions, *extra], -1)


class MADDPGPort(BasePort):
    """MADDPG (Lowe et al. 2017, Sec. 4.1) as Sec. 10 states it."""

    BUGS = ("reg-on-mu", "online-target", "polyak-before-adam")

    def forward(self, batch, noise) -> tuple[dict, dict[str, torch.Tensor]]:
        """Steps 1-3 of Sec. 10: critic target, critic loss, actor loss (kind -> tensor)."""
        N, gamma, reg = self.dims["n_agents"], self.cfg["gamma"], self.cfg["policy_reg"]
        source = "actor" if "online-target" in self.bugs else "target"
        q_source = "critic" if "online-target" in self.bugs else "target"
        rec = {}
        with torch.no_grad():  # step 1: target networks only, a constant
            a_next = torch.tanh(mlp(self.net(source, "policy"), batch["obs_next"], False))
            nxt = joint(batch["x_next"], a_next)  # (B, X + N A)
            q_next = mlp(self.net(q_source, "q"), nxt.expand(N, *nxt.shape), False)[..., 0]
            y = batch["rewards"] + gamma * (1.0 - batch["terminated"]) * q_next  # (N, B)
        rec |= {"target/actions_next": a_next, "target/q_next": q_next, "critic/y": y}
        inp = joint(batch["x"], batch["actions"])
        q = mlp(self.net("critic", "q"), inp.expand(N, *inp.shape), False)[..., 0]  # (N, B)
        rec |= {"critic/q": q, "loss/q": 0.5 * ((q - y) ** 2).mean(1)}
        pre = mlp(self.net("actor", "policy"), batch["obs"], False)  # (N, B, A)
        mu = torch.tanh(pre)
        q_net = {k: v.detach() for k, v in self.net("critic", "q").items()}  # critics frozen
        q_actor = []
        for i in range(N):  # agent i's own action from its policy, the others' from the buffer
            acts = [mu[i] if j == i else batch["actions"][j] for j in range(N)]
            q_actor.append(mlp(pick(q_net, i), joint(batch["x"], acts)[None], False)[0, :, 0])
        rec |= {"actor/pre": pre, "actor/mu": mu, "actor/q": torch.stack(q_actor)}
        penalised = mu if "reg-on-mu" in self.bugs else pre
        rec["loss/actor"] = -rec["actor/q"].mean(1) + reg * (penalised**2).mean((1, 2))  # (N,)
        return rec, {"actor": rec["loss/actor"].sum(), "critic": rec["loss/q"].sum()}


class MAVENPort(BasePort):
    """The continuous-action MAVEN of Appendix F as Sec. 11 states it (the update alone)."""

    BUGS = ("log-shortcut", "online-target", "polyak-before-adam")
    BATCH_FIELDS = (*BasePort.BATCH_FIELDS, "latent")
    NOISE_FIELDS = ("eps",)

    def policy(self, obs, e, eps) -> dict:
        """Step 1: heads at ``[o^i, onehot(z_b)]``, fresh actions and log pi (L = 1)."""
        N, lo, hi = self.dims["n_agents"], self.cfg["log_std_min"], self.cfg["log_std_max"]
        out = mlp(self.net("actor", "policy"), torch.cat([obs, e.expand(N, *e.shape)], -1), False)
        m, raw = out.chunk(2, dim=-1)
        log_std = lo + 0.5 * (hi - lo) * (torch.tanh(raw) + 1.0)
        u = m + torch.exp(log_std) * eps  # (N, B, A)
        log_det = log1m_tanh_sq(u, "log-shortcut" in self.bugs)
        log_pi = (-0.5 * eps**2 - log_std - 0.5 * math.log(2.0 * math.pi) - log_det).sum(-1)
        return {"actor/mu": m, "actor/log_std": log_std, "actor/u": u,
                "actor/actions": torch.tanh(u), "actor/log_pi": log_pi}  # fmt: skip

    def forward(self, batch, noise) -> tuple[dict, dict[str, torch.Tensor]]:
        """Steps 1-6 of Sec. 11 (kind -> tensor) and the actor and critic objectives."""
        N, K = self.dims["n_agents"], self.cfg["n_categories"]
        beta, lam, gamma = self.der["temperature"], self.der["mi_weight"], self.cfg["gamma"]
        z = batch["latent"]
        e = torch.nn.functional.one_hot(z, K).to(self.dtype)  # (B, Z)
        rec = {"actor/z": e, **self.policy(batch["obs"], e, noise["eps"])}
        a, q = rec["actor/actions"], self.net("critic", "q")
        q_frozen = {k: v.detach() for k, v in q.items()}
        q1, q2 = [], []
        for i in range(N):  # own action live, the others constants (D-123); critics frozen
            inp = joint(batch["x"], [a[j] if j == i else a[j].detach() for j in range(N)], e)
            q1.append(mlp(pick(q_frozen, i), inp[None], False)[0, :, 0])
            q2.append(mlp(pick(q_frozen, N + i), inp[None], False)[0, :, 0])
        rec["actor/q1"], rec["actor/q2"] = torch.stack(q1), torch.stack(q2)  # (N, B)
        logits = mlp(self.net("actor", "disc"), joint(batch["x"], a)[None], False)[0]  # (B, Z)
        log_probs = torch.log_softmax(logits, -1)
        log_q = log_probs.gather(1, z[:, None])[:, 0]  # (B,)
        rec |= {"disc/log_probs": log_probs, "disc/log_q": log_q}
        rec["loss/actor"] = (-rec["actor/q1"] + beta * rec["actor/log_pi"]).mean(1)  # (N,)
        rec["loss/mi"] = -log_q.mean()
        actor_total = rec["loss/actor"].sum() + lam * rec["loss/mi"]
        v_hat = torch.minimum(rec["actor/q1"], rec["actor/q2"]) - beta * rec["actor/log_pi"]
        v_in = torch.cat([batch["x"], e], -1)
        v = mlp(self.net("critic", "v"), v_in.expand(N, *v_in.shape), False)[..., 0]  # (N, B)
        rec |= {"value/v_hat": v_hat.detach(), "value/v": v}
        rec["loss/v"] = 0.5 * ((v - v_hat.detach()) ** 2).mean(1)
        source = "critic" if "online-target" in self.bugs else "target"
        with torch.no_grad():
            nxt = torch.cat([batch["x_next"], e], -1)
            v_bar = mlp(self.net(source, "v"), nxt.expand(N, *nxt.shape), False)[..., 0]
            q_hat = batch["rewards"] + gamma * (1.0 - batch["terminated"]) * v_bar  # (N, B)
        q_in = joint(batch["x"], batch["actions"], e)
        q_all = mlp(q, q_in.expand(2 * N, *q_in.shape), False)[..., 0].reshape(2, N, -1)
        rec |= {"critic/v_bar_next": v_bar, "critic/q_hat": q_hat, "critic/q": q_all}
        rec["loss/q"] = 0.5 * ((q_all - q_hat) ** 2).mean(-1)  # (C, N)
        critic_total = rec["loss/v"].sum() + rec["loss/q"].sum()
        return rec, {"actor": actor_total, "critic": critic_total}


PORTS = {"maddpg": MADDPGPort, "maven": MAVENPort}
