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
# # Chapter 2. Lemma 1: the variational evaluation operator contracts
#
# For a fixed joint policy pi and fixed variational tables q, Lemma 1 says
# that the modified Bellman operator of eq:bellman,
#
#     (T Q_i)(s, a) = r(s, a) + gamma sum_s' T(s' | s, a) V_i(s'),
#     V_i(s') = sum_a' pi(a' | s') Q_i(s', a') + h_i(s'),
#
# with h_i the entropy and log-q regulariser of eq:bellman2, is a
# gamma-contraction in the sup norm, so iterating it from any Q^0 converges to
# the regularised value Q^pi (derivations 3.2, 3.3). The regulariser cancels in
# T Q - T Q', which is why the factor is gamma whatever beta and q are.
#
# Every number below comes from `tabular.evaluation`: `bellman_operator`,
# `bellman_iterates`, `evaluate_exact` and, for erratum E2, the operator of
# the proof as the paper writes it, `proof_bellman_operator`.

# %%
import _tutorial as tut
import matplotlib.pyplot as plt
import numpy as np

from tabular.evaluation import (
    Objective,
    bellman_iterates,
    bellman_operator,
    evaluate_exact,
    proof_bellman_operator,
    proof_fixed_point,
)
from tabular.games import random_game
from tabular.information import random_q
from tabular.policies import random_policy

GAMMAS = (0.5, 0.9, 0.99)  # discount factors of the histogram
N_GAMES = 300  # random games per discount factor
N_STEPS = 60  # iterations of the fixed-point panel
rng = np.random.default_rng(0)

# %% [markdown]
# ## The contraction factor over random finite games
#
# For each gamma: random games with 1 to 4 states, two agents with 2 or 3
# actions, a binary latent, random policies, random q and beta drawn from
# [0.1, 2]; for each game two arbitrary tables Q, Q' and the ratio
# ||T Q - T Q'||_inf / ||Q - Q'||_inf. A constant shift Q' = Q + c attains the
# factor: the rows of P^pi sum to 1 (derivations 3.3 item 2).


# %%
def random_instance(gamma):
    """A random game, latent policy, q and objective (the ranges of the text above)."""
    n_states, n_actions = int(rng.integers(1, 5)), tuple(int(k) for k in rng.integers(2, 4, 2))
    game = random_game(rng, n_states, n_actions, gamma, concentration=0.5)
    policy = random_policy(rng, n_states, n_actions, 2)
    q = random_q(rng, n_states, n_actions)
    return game, policy, q, Objective(float(rng.uniform(0.1, 2.0)))


ratios, shift_ratios = {}, {}
for gamma in GAMMAS:
    r, r_shift = [], []
    for _ in range(N_GAMES):
        game, policy, q, objective = random_instance(gamma)
        shape = (game.n_agents, game.n_states, game.n_joint)
        q1, q2 = rng.uniform(-10, 10, shape), rng.uniform(-10, 10, shape)  # (N, S, K)
        t1, t2 = (bellman_operator(game, policy, q, objective, x) for x in (q1, q2))
        r.append(np.max(np.abs(t1 - t2)) / np.max(np.abs(q1 - q2)))
        t_shift = bellman_operator(game, policy, q, objective, q1 + 3.0)
        r_shift.append(np.max(np.abs(t_shift - t1)) / 3.0)
    ratios[gamma], shift_ratios[gamma] = np.array(r), np.array(r_shift)
    print(
        f"gamma = {gamma}: largest ratio {ratios[gamma].max():.4f}, "
        f"constant shift {shift_ratios[gamma].min():.12f}..{shift_ratios[gamma].max():.12f}"
    )

# %% [markdown]
# ## The fixed-point iteration, and the operator of the proof (erratum E2)
#
# One recorded instance (the seed-0 game of
# `paper_checks/test_lemma1_proof_operator_erratum.py`: 3 states, 2 x 2
# actions, |Z| = 2, gamma = 0.9, beta = 1, random q). From Q^0 = 0 the iterates
# of eq:bellman approach Q^pi (the linear solve) at least as fast as
# gamma^k ||Q^0 - Q^pi||. The proof of Lemma 1 in Appendix B puts the
# regulariser at time t instead of t + 1. Its operator is a contraction too,
# so it converges just as fast, but to another point.

# %%
e2_rng = np.random.default_rng(0)
game = random_game(e2_rng, 3, (2, 2), 0.9, concentration=0.5)
policy = random_policy(e2_rng, 3, (2, 2), 2)
q = random_q(e2_rng, 3, (2, 2))
objective = Objective(1.0)

q_pi = evaluate_exact(game, policy, q, objective)  # (N, S, K)
q0 = np.zeros_like(q_pi)
iterates = bellman_iterates(game, policy, q, objective, q0, N_STEPS)  # (k + 1, N, S, K)
err = np.max(np.abs(iterates - q_pi), axis=(1, 2, 3))  # (k + 1,)
bound = game.gamma ** np.arange(N_STEPS + 1) * err[0]  # (k + 1,)

proof = [q0]
for _ in range(N_STEPS):
    proof.append(proof_bellman_operator(game, policy, q, objective, proof[-1]))
proof_err = np.max(np.abs(np.stack(proof) - q_pi), axis=(1, 2, 3))  # (k + 1,)
e2_distance = float(np.max(np.abs(proof_fixed_point(game, policy, q, objective) - q_pi)))
print(
    f"after {N_STEPS} steps: |Q^k - Q^pi| = {err[-1]:.2e}; the proof's iterates stay "
    f"{proof_err[-1]:.4f} away (their fixed point: {e2_distance:.4f})"
)

# %%
fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4))
bins = np.linspace(0.0, 1.0, 51)
for k, gamma in enumerate(GAMMAS):
    ax0.hist(ratios[gamma], bins=bins, alpha=0.6, color=f"C{k}", label=f"gamma = {gamma}")
    ax0.axvline(gamma, color=f"C{k}", ls="--")
ax0.set(
    xlabel="||T Q - T Q'|| / ||Q - Q'||  (dashed: gamma)",
    ylabel="random games",
    title=f"Lemma 1: contraction factor, {N_GAMES} games per gamma",
)
ax0.legend(fontsize=8, loc="upper left")
ks = np.arange(N_STEPS + 1)
ax1.semilogy(ks, err, "o", ms=3, color="C0", label="eq:bellman iterates: |Q^k - Q^pi|")
ax1.semilogy(ks, bound, color="C0", lw=1, label="gamma^k |Q^0 - Q^pi|")
ax1.semilogy(ks, proof_err, "s", ms=3, color="C3", label="proof's operator (E2): |Q^k - Q^pi|")
ax1.axhline(e2_distance, color="C3", ls=":", label=f"its fixed point: {e2_distance:.3f} away")
ax1.set(
    xlabel="iteration k",
    ylabel="sup-norm distance to Q^pi",
    title="Fixed-point iteration (3 states, gamma = 0.9)",
)
ax1.legend(fontsize=8)
fig.tight_layout()
tut.save_figure(fig, "02_lemma1_contraction")

# %% [markdown]
# What the figure shows (checked by `tests/test_tutorial.py`):
#
# * **Left.** In all 900 random games the ratio lies at or below gamma (the
#   dashed line of its colour), and a constant shift of Q attains exactly
#   gamma in every game. Arbitrary pairs usually contract more than gamma
#   (the largest ratios are 0.43, 0.70 and 0.86): gamma is a worst case, and
#   the worst case is a shift.
# * **Right.** The iterates of eq:bellman stay under the line gamma^k
#   ||Q^0 - Q^pi|| and are within 0.015 of Q^pi after 60 steps (0.9^60 = 0.0018
#   times the starting error of 9.34). The operator of the proof converges as
#   fast, but to a point 3.434 away from Q^pi in the sup norm: E2 is an
#   error of the proof, not of the lemma (docs/errata.md).

# %%
tut.save_numbers(
    "02_lemma1_contraction",
    {
        "gammas": list(GAMMAS),
        "n_games": N_GAMES,
        "max_ratio": [ratios[g].max() for g in GAMMAS],
        "shift_ratio_min": [shift_ratios[g].min() for g in GAMMAS],
        "shift_ratio_max": [shift_ratios[g].max() for g in GAMMAS],
        "start_error": err[0],
        "final_error": err[-1],
        "errors_below_bound": bool(np.all(err <= bound * (1 + 1e-9) + 1e-12)),
        "e2_distance": e2_distance,
        "e2_final_iterate_distance": proof_err[-1],
        "gamma": game.gamma,
        "n_steps": N_STEPS,
    },
)

# %% [markdown]
# **Question.** Set `N_STEPS = 300` and rerun. How many iterations does
# eq:bellman need before |Q^k - Q^pi| falls below 1e-6? Compare with
# log(1e-6 / 9.34) / log(0.9). And where do the proof's iterates end?
