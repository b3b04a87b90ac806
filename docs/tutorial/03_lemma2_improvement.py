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
# # Chapter 3. Lemma 2: improvement is monotone, with the updated q
#
# Lemma 2 (Sec. 3.3): improve agent i by eq:policy_improvement, jointly over
# its policy pi^i and the variational tables q, holding the other agents
# fixed. Then agent i's regularised value does not drop. But Q_i depends on
# (pi, q), and the lemma's statement forgets q (erratum E4). The true
# statement is
#
#     Q_i^{(pi^i_new, pi^-i_old), q_new} >= Q_i^{pi_old, q_old}   elementwise.
#
# With the stale q_old in place of q_new it can fail. Modified policy
# iteration (`tabular.iteration.modified_policy_iteration`) improves the agents
# in turn; its history keeps the policy and q after every step, and
# `tabular.evaluation.evaluate_state_values` evaluates any (pi, q) exactly.

# %%
import _tutorial as tut
import matplotlib.pyplot as plt
import numpy as np

from tabular.evaluation import Objective, evaluate_state_values
from tabular.games import random_game
from tabular.information import random_q
from tabular.iteration import modified_policy_iteration
from tabular.policies import random_policy

SEED = 17  # the instance of paper_checks/test_lemma2_stale_q_erratum.py where the stale q fails
N_SWEEPS = 20  # sweeps of modified policy iteration (each improves agent 0, then agent 1)

# %% [markdown]
# The game: 3 states, two agents with 2 actions, a binary latent, gamma = 0.9,
# beta = 1 and the paper's coefficients; a random start policy and a random
# q, far from the exact conditionals (the E4 control's instances).

# %%
rng = np.random.default_rng(SEED)
game = random_game(rng, 3, (2, 2), 0.9, concentration=0.5)
policy0, q0 = random_policy(rng, 3, (2, 2), 2), random_q(rng, 3, (2, 2))
objective = Objective(1.0)
history = modified_policy_iteration(game, policy0, q0, objective, max_sweeps=N_SWEEPS)


def q_values(policy, q):
    """Q_i(s, a) of every agent for (pi, q), exactly; (N, S, K)."""
    return evaluate_state_values(game, policy, q, objective)[1]


steps = np.arange(1, len(history.policies))  # (T,)
q_with_new = [q_values(p, q) for p, q in zip(history.policies, history.qs, strict=True)]
gain_new, gain_stale, gain_other = [], [], []
for t in steps:
    i = history.agents[t - 1]  # the agent improved at step t
    stale = q_values(history.policies[t], history.qs[t - 1])  # new pi, old q
    gain_new.append(np.min(q_with_new[t][i] - q_with_new[t - 1][i]))
    gain_stale.append(np.min(stale[i] - q_with_new[t - 1][i]))
    gain_other.append(np.min(q_with_new[t][1 - i] - q_with_new[t - 1][1 - i]))
gain_new, gain_stale, gain_other = map(np.array, (gain_new, gain_stale, gain_other))
print(
    f"{len(steps)} steps; smallest gain with q_new {gain_new.min():.3g}; "
    f"stale q fails at steps {steps[gain_stale < 0].tolist()}"
)

# %% [markdown]
# The first step, entry by entry: agent 0's Q_0(s, a) before the step, after
# it with q_new, and after it with the stale q_old.

# %%
first_old, first_new = q_with_new[0][0].ravel(), q_with_new[1][0].ravel()  # (S K,)
first_stale = q_values(history.policies[1], history.qs[0])[0].ravel()  # (S K,)
e4_drop = float(np.max(first_old - first_stale))

fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4))
entries = np.arange(first_old.size)
ax0.plot(entries, first_old, "ko", label="before: Q^{pi_old, q_old}")
ax0.plot(entries, first_new, "^", color="C2", label="after, with q_new (Lemma 2)")
ax0.plot(entries, first_stale, "v", color="C3", label="after, with the stale q_old (E4)")
worst = int(np.argmax(first_old - first_stale))
ax0.annotate(
    f"-{e4_drop:.3f}",
    xy=(worst, first_stale[worst]),
    xytext=(worst + 0.6, first_stale[worst] - 1.5),
    color="C3",
    arrowprops={"arrowstyle": "->", "color": "C3"},
)
ax0.set_xticks(
    entries,
    [f"s{s},a{k}" for s in range(game.n_states) for k in range(game.n_joint)],
    rotation=60,
    fontsize=7,
)
ax0.set(ylabel="Q_0(s, a)", title="Step 1 (agent 0), entry by entry")
ax0.legend(fontsize=8)
ax1.plot(steps, gain_new, "^-", ms=4, color="C2", label="improved agent, with q_new")
ax1.plot(steps, gain_stale, "v", ms=4, color="C3", label="improved agent, with the stale q_old")
ax1.plot(steps, gain_other, ".", color="grey", label="the other agent (no claim, E7)")
ax1.axhline(0.0, color="k", lw=0.8)
ax1.set_yscale("symlog", linthresh=1e-6)
ax1.set(
    xlabel="step of modified policy iteration",
    ylabel="min over (s, a) of the change in Q",
    title="Every step: the smallest change of Q",
)
ax1.legend(fontsize=8, loc="upper right")
fig.tight_layout()
tut.save_figure(fig, "03_lemma2_improvement")

# %% [markdown]
# What the figure shows (checked by `tests/test_tutorial.py`):
#
# * **Left.** Evaluated with q_new, every one of the 12 entries of Q_0 rises
#   at the first step, by 8.2 or more: the random q_old is far from the exact
#   conditionals, and the q-step alone gains much. Evaluated with the stale
#   q_old, all 12 entries fall, the worst by 0.505 (the value pinned by the E4
#   control of the paper checks): the new policy is good only together with
#   the q it was chosen with.
# * **Right.** Over all 40 steps of 20 sweeps the improved agent's Q never
#   drops with q_new (the smallest rise is about 1e-6, as the iteration
#   settles). With the stale q_old it drops at step 1 and again at 8 later
#   steps of agent 0, by less than 1e-6 each. The other agent's Q drops at 18
#   steps: Lemma 2 holds the other agents fixed and promises them nothing, and
#   in a Markov game no global quantity is monotone (E7, derivations 3.6).

# %%
tut.save_numbers(
    "03_lemma2_improvement",
    {
        "n_steps": len(steps),
        "agents": history.agents,
        "gain_new": gain_new,
        "gain_stale": gain_stale,
        "gain_other": gain_other,
        "first_step_new_min_gain": float(np.min(first_new - first_old)),
        "e4_drop": e4_drop,
        "first_step_stale_falls": int(np.sum(first_stale < first_old)),
        "stale_failures": steps[gain_stale < 0],
        "other_drops": int(np.sum(gain_other < 0)),
        "seed": SEED,
    },
)

# %% [markdown]
# **Question.** Set `SEED = 3` (another of the 20 instances of the E4 control,
# seeds 0 to 19) and rerun. Does the stale q still fail at the first step? At
# which of the 20 seeds does it? (`paper_checks/test_lemma2_stale_q_erratum.py`
# has the answer.)
