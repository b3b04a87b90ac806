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
# # Chapter 4. The coordination game: what the shared latent buys
#
# One state, N agents, actions {A, B}, reward 1 if every agent plays the same
# action and 0 otherwise (`tabular.games.coordination_game`). Two coordinated
# joint actions are equally good, and an agent that randomises for entropy
# cannot know which one its partner picks, unless both see the same latent z.
# This chapter draws the table of derivations 3.7: four methods, each run to
# convergence by exact modified policy iteration from the same start marginal,
# and their expected reward and I(a^1; a^2) against the temperature beta.
#
# | method | latent | entropy | log-q coefficient | gradient through term (a) |
# |---|---|---|---|---|
# | MA-SAC(beta) | none (\|Z\| = 1) | marginal | 0 | - |
# | VM3, dim(z) = 0 | none (\|Z\| = 1) | marginal | beta / N | full |
# | VM3 theory | binary, shared | marginal H(pi_bar) | beta / N | full |
# | VM3 practical analogue | binary, shared | conditional H(pi \| z) (L = 1) | beta / N | stopped |
#
# The last row is the tabular analogue of what the deep code optimises
# (derivations 1.1 and 1.5 item 1: log pi(a | o, z) with the generating z,
# and the stop-gradient on term (a) of eq:qxiiij).

# %%
import _tutorial as tut
import matplotlib.pyplot as plt
import numpy as np

from tabular.evaluation import Objective
from tabular.games import coordination_game, expected_reward
from tabular.information import exact_q, pairwise_mutual_information
from tabular.iteration import modified_policy_iteration
from tabular.policies import LatentPolicy, execution_joint

N_AGENTS = 2
GAMMA = 0.9  # one state: gamma only scales the values by 1 / (1 - gamma)
BETAS = (0.1, 0.2, 0.3, 0.4, 0.45, 0.55, 0.6, 0.7, 0.8, 0.9, 1.1, 1.2, 1.6, 2.0, 2.5)
MAX_SWEEPS = 200
METHODS = {  # name: (|Z|, entropy, mi_coef, stop_grad_a)
    "MA-SAC": (1, "marginal", "none", False),
    "VM3, dim(z) = 0": (1, "marginal", "paper", False),
    "VM3 theory": (2, "marginal", "paper", False),
    "VM3 practical analogue": (2, "conditional", "paper", True),
}

# %% [markdown]
# The common start of derivations 3.7: every method begins with the same
# marginal pi^k(A) = 0.6. Without a latent pi^k = (0.6, 0.4); with the binary
# latent, p(z) = (1/2, 1/2), pi^k(. | z1) = (0.7, 0.3) and pi^k(. | z2) = (0.5, 0.5).


# %%
def start_policy(n_latents):
    rows = np.array([[0.6, 0.4]]) if n_latents == 1 else np.array([[0.7, 0.3], [0.5, 0.5]])
    prior = np.full(n_latents, 1.0 / n_latents)  # (Z,)
    return LatentPolicy(tuple(rows[None].copy() for _ in range(N_AGENTS)), prior)  # (S=1, Z, A)


def outcome(n_latents, entropy, mi_coef, stop_grad_a, beta):
    """Run to convergence; (shared-z reward, independent-z reward, I(a^1; a^2), converged)."""
    game, policy = coordination_game(N_AGENTS, GAMMA), start_policy(n_latents)
    history = modified_policy_iteration(
        game,
        policy,
        exact_q(policy),
        Objective(beta, entropy, mi_coef),
        stop_grad_a=stop_grad_a,
        max_sweeps=MAX_SWEEPS,
    )
    final = history.policies[-1]
    shared = expected_reward(game, execution_joint(final, "shared"))[0, 0]
    independent = expected_reward(game, execution_joint(final, "independent"))[0, 0]
    mi = pairwise_mutual_information(final, 0, 1)[0]
    return float(shared), float(independent), float(mi), history.converged


results = {
    name: np.array([outcome(*spec, beta) for beta in BETAS]) for name, spec in METHODS.items()
}  # name -> (len(BETAS), 4)
for name, res in results.items():
    print(f"{name:24s} reward " + " ".join(f"{r:.3f}" for r in res[:, 0]))

# %%
fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4))
styles = {
    "MA-SAC": ("C0", "o"),
    "VM3, dim(z) = 0": ("C1", "s"),
    "VM3 theory": ("C2", "^"),
    "VM3 practical analogue": ("C3", "v"),
}
for name, res in results.items():
    color, marker = styles[name]
    ax0.plot(BETAS, res[:, 0], marker=marker, color=color, ms=4, label=name)
    ax1.plot(BETAS, res[:, 2], marker=marker, color=color, ms=4, label=name)
theory = results["VM3 theory"]
ax0.plot(BETAS, theory[:, 1], ls=":", color="C2", label="VM3 theory, independent z per agent")
for ax in (ax0, ax1):
    for beta in (0.3, 0.6, 1.2, 2.5):  # the columns of the table of derivations 3.7
        ax.axvline(beta, color="grey", lw=0.5, ls="--")
    ax.set_xlabel("temperature beta")
ax0.set(
    ylabel="expected reward (shared z)",
    ylim=(0.45, 1.03),
    title=f"Coordination game, N = {N_AGENTS}: reward at convergence",
)
ax1.set(ylabel="I(a^1; a^2) (nats)", ylim=(-0.03, 0.75), title="Mutual information at convergence")
ax1.axhline(np.log(2), color="k", lw=0.5)
ax1.text(2.45, np.log(2) - 0.05, "log 2", ha="right", fontsize=8)
ax0.legend(fontsize=8, loc="center right")
fig.tight_layout()
tut.save_figure(fig, "04_coordination_game")

# %% [markdown]
# What the figure shows for N = 2 (the dashed verticals are the columns of the
# table of derivations 3.7; `tests/test_tutorial.py` checks its numbers):
#
# * **MA-SAC(beta)** coordinates only while beta < 1/2 (0.912 at beta = 0.3);
#   above it the soft best response is a contraction towards uniform play and
#   the reward is 1/2.
# * **VM3 with dim(z) = 0** is MA-SAC with temperature beta / N (E1): the
#   same curve stretched by N = 2 (0.912 at beta = 0.6, uniform from beta = 1),
#   and no MI without a latent.
# * **VM3 theory** plays "A iff z = z1" at every beta: reward 1 and
#   I(a^1; a^2) = log 2 = 0.693. Executed with independent per-agent seeds the
#   same policy earns 1/2 (the dotted line, under the uniform-play level):
#   the coordination lives in the shared z.
# * **The practical analogue** (conditional entropy and stop-gradient) keeps
#   a softened version for small beta (0.995 and MI 0.66 at beta = 0.3) and
#   falls to uniform play by beta = 0.55, below the beta = 0.6 of the table:
#   with log pi(a | z) using the latent is penalised (derivations 1.1).

# %%
tut.save_numbers(
    "04_coordination_game",
    {
        "n_agents": N_AGENTS,
        "betas": list(BETAS),
        "reward": {name: res[:, 0] for name, res in results.items()},
        "independent_reward": {name: res[:, 1] for name, res in results.items()},
        "mi": {name: res[:, 2] for name, res in results.items()},
        "converged": {name: res[:, 3].astype(bool) for name, res in results.items()},
    },
)

# %% [markdown]
# **Question.** Set `N_AGENTS = 3` and rerun. Where does VM3 with
# dim(z) = 0 now stop coordinating, and why at that beta? Does the theory
# still reach reward 1, and what does independent execution earn now?
# (Derivations 3.7 lists the N = 3 values.)
