# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Chapter 5. One VM3-AC update step, read from a golden trace
#
# A golden trace (`docs/golden-format.md`) records every tensor of an update
# step: the minibatch, the noise, the parameters before and after, and every
# intermediate of the losses of Sec. 4.1. This chapter exports one small
# trace, reads it with `vm3ac_ref.golden.format` (numpy only: a porter reads
# the same files), draws which tensor feeds which with its shape, and
# recomputes each arrow from the tensors at its tail with the package's own
# function for that step (`vm3ac_ref.networks`, `.distributions`,
# `.information`, `.losses`).

# %%
import subprocess
import sys
import tempfile
from pathlib import Path
from types import SimpleNamespace

import _tutorial as tut
import matplotlib.pyplot as plt
import numpy as np

from vm3ac_ref.distributions import gaussian_log_q, squashed_gaussian_sample
from vm3ac_ref.golden.format import read_arrays, read_manifest
from vm3ac_ref.information import log_pi_estimate, mi_term, term_a
from vm3ac_ref.losses import critic_loss, critic_target, value_loss, value_target
from vm3ac_ref.networks import (
    actor_q_input,
    partner_index,
    policy_forward,
    policy_input,
    qxi_input,
    scalar_forward,
    stack_input,
)
from vm3ac_ref.nn import mlp_apply

ALGO = "vm3ac"  # vm3ac, ma-sac, ma-ac or vm3ac-z0 (the centralised critics drawn here)
SETTINGS = ["hidden=8,8", "batch_size=4"]  # small networks, a minibatch of 4

# %% [markdown]
# The export is the command line of the README: `vm3ac golden export` with
# cooperative navigation's dimensions (N = 3 agents, dim(z) = 8, beta = 0.1 of
# Appendix E), one update step, float64.

# %%
where = tut.out_dir() or Path(tempfile.mkdtemp())
stem = where / f"05_trace_{ALGO}"
args = ["golden", "export", "--out", str(stem), "--env", "cn3", "--algo", ALGO, "--steps", "1"]
command = [sys.executable, "-m", "vm3ac_ref", *args, "--set", *SETTINGS]
print(subprocess.run(command, check=True, capture_output=True, text=True).stdout)
manifest, arrays = read_manifest(stem), read_arrays(stem)
dims, derived, cfg = manifest["dims"], manifest["derived"], manifest["config"]["algo"]
print(dims, {k: derived[k] for k in ("latent_dim", "temperature", "mi_coefficient")})


def kind(name):
    """The tensor ``update/0/<name>`` of the trace."""
    return arrays[f"update/0/{name}"]


def params(buffer, net, when="before"):
    """The parameters of one network stack, ``{"W0": (S, in, out), "b0": (S, 1, out), ...}``."""
    prefix = f"update/0/{when}/{buffer}/{net}/"
    return {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}


# %% [markdown]
# Each arrow of the figure, recomputed. The policy heads at [o^i, z], the
# reparameterised action a~ = tanh(m + exp(l) eps), log pi, the critics at
# the fresh actions (the others' actions a constant), the q_xi means and the
# two log-q terms of eq:qxiiij (term (a) is agent j's net, E11), the MI term,
# the targets of eq:practical_value and eq:loss_critic2, and the value and
# critic losses. The value of each is compared with the tensor in the trace.

# %%
n, uses_mi = dims["n_agents"], derived["uses_mi"]
clamp = SimpleNamespace(log_std_min=cfg["log_std_min"], log_std_max=cfg["log_std_max"])
obs, x, eps = kind("batch/obs"), kind("batch/x"), kind("noise/eps")
mu, log_std, _ = policy_forward(
    params("actor", "policy"), policy_input(obs, kind("noise/z")), clamp
)  # (N, B, A) each
actions, u = squashed_gaussian_sample(kind("actor/mu")[:, 0], kind("actor/log_std")[:, 0], eps)
log_pi, _ = log_pi_estimate(kind("actor/mu"), kind("actor/log_std"), eps, "conditional")
critic_in = actor_q_input(x, obs, kind("actor/actions"), kind("actor/actions"), True)  # (N, B, I)
q12, _ = scalar_forward(params("critic", "q"), stack_input(critic_in, 2 * n))  # (2N, B)
buffer_in = np.concatenate([x, kind("batch/actions").transpose(1, 0, 2).reshape(len(x), -1)], 1)
q_buffer, _ = scalar_forward(params("critic", "q"), stack_input(buffer_in, 2 * n))  # (2N, B)
v_bar_next, _ = scalar_forward(params("target", "v"), stack_input(kind("batch/x_next"), n))
q_hat = critic_target(
    kind("batch/rewards"), kind("batch/terminated"), kind("critic/v_bar_next"), cfg["gamma"]
)  # (N, B)
recomputed = {
    "actor/mu": mu[:, None],
    "actor/log_std": log_std[:, None],
    "actor/u": u,
    "actor/actions": actions,
    "actor/log_pi": log_pi,
    "actor/q1": q12[:n],
    "actor/q2": q12[n:],
    "critic/q": q_buffer.reshape(2, n, -1),
    "critic/v_bar_next": v_bar_next,
    "critic/q_hat": q_hat,
    "loss/q": critic_loss(params("critic", "q"), buffer_in, kind("critic/q_hat"))[0],
}
mi = np.zeros((n, len(x)))  # (N, B): no MI term without q_xi
if uses_mi:
    means, _ = mlp_apply(params("actor", "qxi"), qxi_input(obs, kind("actor/actions")), "tanh")
    partner_actions = kind("actor/actions")[partner_index(n)]  # (N, N-1, B, A)
    recomputed["actor/qxi_mean"] = means.reshape(kind("actor/qxi_mean").shape)
    recomputed["actor/log_q_b"] = gaussian_log_q(
        partner_actions, kind("actor/qxi_mean"), cfg["sigma_q"]
    )  # (N, N-1, B)
    recomputed["actor/log_q_a"] = term_a(kind("actor/log_q_b"))  # (N, N-1, B)
    recomputed["actor/mi"] = mi = mi_term(kind("actor/log_q_b"))  # (N, B)
v_hat = value_target(
    kind("actor/q1"),
    kind("actor/q2"),
    kind("actor/log_pi"),
    mi,
    derived["temperature"],
    derived.get("mi_coefficient", 0.0),
)  # (N, B)
recomputed["value/v_hat"] = v_hat
v_loss, _, v_values = value_loss(params("critic", "v"), x, kind("value/v_hat"))
recomputed["value/v"], recomputed["loss/v"] = v_values, v_loss
residual = {k: float(np.max(np.abs(v - kind(k)))) for k, v in recomputed.items()}
print(f"largest |recomputed - trace| over {len(residual)} tensors: {max(residual.values()):.1e}")

# %% [markdown]
# The graph. Its arrows are Sec. 6 of `docs/golden-format.md` ("one gradient
# step, as a port must compute it"); each box gives the kind, its dimension
# tokens and their sizes in this trace. A green box was recomputed above from
# its inputs and agrees with the trace to rounding; loss/actor is left grey
# (its gradient, not its value, is the point: see the missing-stop-grad bug of
# the golden-format quick start).

# %%
EDGES = [  # (sources, target, what computes it)
    (("batch/obs", "noise/z"), "actor/mu", "policy net"),
    (("batch/obs", "noise/z"), "actor/log_std", "policy net"),
    (("actor/mu", "actor/log_std", "noise/eps"), "actor/u", "m + exp(l) eps"),
    (("actor/u",), "actor/actions", "tanh"),
    (("actor/mu", "actor/log_std", "noise/eps"), "actor/log_pi", "log_pi_estimate"),
    (("batch/x", "actor/actions"), "actor/q1", "critic 1"),
    (("batch/x", "actor/actions"), "actor/q2", "critic 2"),
    (("batch/obs", "actor/actions"), "actor/qxi_mean", "q_xi net"),
    (("actor/qxi_mean", "actor/actions"), "actor/log_q_b", "gaussian_log_q"),
    (("actor/log_q_b",), "actor/log_q_a", "term_a"),
    (("actor/log_q_a", "actor/log_q_b"), "actor/mi", "mi_term"),
    (("actor/q1", "actor/log_pi", "actor/mi"), "loss/actor", "eq:loss_actor_va"),
    (("actor/q1", "actor/q2", "actor/log_pi", "actor/mi"), "value/v_hat", "value_target"),
    (("batch/x",), "value/v", "value net"),
    (("value/v", "value/v_hat"), "loss/v", "value_loss"),
    (("batch/x_next",), "critic/v_bar_next", "target value net"),
    (("batch/rewards", "batch/terminated", "critic/v_bar_next"), "critic/q_hat", "critic_target"),
    (("batch/x", "batch/actions"), "critic/q", "critics"),
    (("critic/q", "critic/q_hat"), "loss/q", "critic_loss"),
]
POSITION = {  # (column, row) of each box: the actor half on top, the critic half below
    "noise/z": (0, 0),
    "batch/obs": (0, 1),
    "noise/eps": (0, 2),
    "batch/x": (0, 4),
    "batch/actions": (0, 5),
    "batch/x_next": (0, 6),
    "batch/rewards": (0, 7),
    "batch/terminated": (0, 8),
    "actor/mu": (1, 0.5),
    "actor/log_std": (1, 1.5),
    "value/v": (1, 4),
    "critic/q": (1, 5),
    "critic/v_bar_next": (1, 6.5),
    "actor/u": (2, 0.5),
    "actor/log_pi": (2, 2),
    "critic/q_hat": (2, 7),
    "actor/actions": (3, 0.5),
    "loss/q": (3, 6),
    "actor/q1": (4, 0),
    "actor/q2": (4, 1),
    "actor/qxi_mean": (4, 2),
    "actor/log_q_b": (5, 2),
    "actor/log_q_a": (6, 2.5),
    "actor/mi": (7, 2),
    "loss/actor": (8, 0.5),
    "value/v_hat": (8, 3),
    "loss/v": (9, 4),
}
present = {e["kind"] for e in manifest["tensors"] if e["step"] == 0}
edges = [
    (tuple(s for s in src if s in present), dst, how) for src, dst, how in EDGES if dst in present
]
targets = {dst for _, dst, _ in edges}
shown = sorted(targets | {k for src, _, _ in edges for k in src})
inputs = [k for k in shown if k not in targets]
position = {k: (POSITION[k][0], -POSITION[k][1]) for k in shown}


def box_label(k):
    spec = manifest["kinds"][k]["dims"]
    shape = kind(k).shape
    return f"{k}\n({', '.join(spec)})\n= {tuple(int(s) for s in shape)}"


fig, ax = plt.subplots(figsize=(17, 8.5))
for src, dst, how in edges:
    x1, y1 = position[dst]
    for s in src:
        x0, y0 = position[s]
        ax.annotate(
            "",
            xy=(x1 - 0.33, y1),
            xytext=(x0 + 0.33, y0),
            arrowprops={"arrowstyle": "->", "color": "0.6", "lw": 0.8},
        )
    ax.text(x1 - 0.33, y1 + 0.33, how, fontsize=6, color="0.3", ha="left")
for k, (px, py) in position.items():
    if k in inputs:
        face = "#cfe2f3"
    elif k in recomputed and residual[k] <= 1e-12:
        face = "#d9ead3"
    else:
        face = "#eeeeee"
    ax.text(
        px,
        py,
        box_label(k),
        ha="center",
        va="center",
        fontsize=6.5,
        bbox={"boxstyle": "round", "facecolor": face, "edgecolor": "0.4"},
    )
ax.set_xlim(-0.6, max(x for x, _ in position.values()) + 0.6)
ax.set_ylim(min(y for _, y in position.values()) - 0.8, max(y for _, y in position.values()) + 0.8)
ax.axis("off")
ax.set_title(
    f"One {ALGO} update step from a golden trace (N = {n}, B = {len(x)}, "
    f"A = {dims['act_dim']}, Z = {derived['latent_dim']}): blue = inputs, "
    "green = recomputed from its inputs with the package's function"
)
tut.save_figure(fig, f"05_one_update_step_{ALGO}")

# %% [markdown]
# What the figure shows (checked by `tests/test_tutorial.py`):
#
# * The step reads 8 inputs: 6 of the 7 minibatch fields (`batch/obs_next`
#   is I-SAC's value input and feeds nothing here) and the noise z and eps
#   (`noise/z_extra` has L - 1 = 0 rows). From them it computes 19 tensors,
#   3 of them losses: loss/actor (N) = (3,), loss/v (N) = (3,) and
#   loss/q (C, N) = (2, 3).
# * The actor half runs left to right along the top: policy heads at
#   [o^i, z] (N, L, B, A) = (3, 1, 4, 2), fresh actions (N, B, A) =
#   (3, 4, 2), the q_xi means of every ordered pair (N, N-1, B, A) =
#   (3, 2, 4, 2), the two log-q terms (N, N-1, B) and the MI term (N, B).
#   The critic losses (bottom) use no tensor of the actor half; the value
#   loss takes its target V_hat from it.
# * Every green box agrees with the trace to 1e-12 or better (the largest
#   difference is printed above): the trace is what these functions compute.

# %%
tut.save_numbers(
    f"05_one_update_step_{ALGO}",
    {
        "algo": ALGO,
        "dims": dims,
        "latent_dim": derived["latent_dim"],
        "shapes": {k: list(kind(k).shape) for k in shown},
        "residual": residual,
        "inputs": inputs,
        "computed": sorted(targets),
        "losses": sorted(k for k in targets if k.startswith("loss/")),
        "trace": stem.name,
    },
)

# %% [markdown]
# **Question.** Set `ALGO = "ma-sac"` and rerun. Which boxes disappear, and
# what does V_hat lose? Then try `ALGO = "vm3ac-z0"`: which box changes its
# shape, and why does term (a) still exist without a latent?
