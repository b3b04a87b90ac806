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
# # Chapter 1. The MI lower bound, and the bound that is not one
#
# VM3-AC never computes the mutual information I(a^i; a^j) between two
# agents' actions. It maximises the Barber-Agakov lower bound of eq:MILB1,
#
#     I(a^i; a^j) >= H(a^j) + E log q(a^j | a^i),
#
# with a variational q. The gap is exactly E KL(p(a^j | a^i) || q(a^j | a^i))
# (derivations 1.1). The deep code's q is a Gaussian with a constant variance
# s^2, `vm3ac_ref.distributions.gaussian_log_q`. How tight is the bound as s
# varies?
#
# Take jointly Gaussian actions built from a shared latent, as in derivations
# 4.2: a^k = A_k z + sigma_k eps_k with z ~ N(0, 1). Then the true MI has a
# closed form, and so does the best bound for each s.

# %%
import _tutorial as tut
import matplotlib.pyplot as plt
import numpy as np

from paper_checks import _oracles as orc
from tabular.evaluation import Objective, global_regularizer
from tabular.information import exact_q, marginal_entropy, sum_pairwise_mutual_information
from tabular.policies import LatentPolicy
from vm3ac_ref.distributions import gaussian_log_q

D_J = 2  # dimension of the predicted action a^j
LOAD_I = np.array([[1.0], [0.5]])  # A_i (d_i, k): a^i's loading on the latent
LOAD_J = np.array([[0.8], [-0.6], [0.3]])[:D_J]  # A_j (d_j, k)
SIGMA_I, SIGMA_J = 0.5, 0.4  # the agents' own noise
N_SAMPLES = 20_000  # Monte-Carlo samples per value of s
rng = np.random.default_rng(0)

# %% [markdown]
# The joint covariance of (a^i, a^j) and the exact conditional law of a^j given
# a^i (a linear regression for Gaussians). The best mean of q is the
# conditional mean m*(a^i), whatever s is (derivations 4.2).

# %%
d_i, d_j = LOAD_I.shape[0], LOAD_J.shape[0]
cov = np.block(
    [
        [LOAD_I @ LOAD_I.T + SIGMA_I**2 * np.eye(d_i), LOAD_I @ LOAD_J.T],
        [LOAD_J @ LOAD_I.T, LOAD_J @ LOAD_J.T + SIGMA_J**2 * np.eye(d_j)],
    ]
)  # (d_i + d_j, d_i + d_j)
s_ii, s_ij, s_jj = cov[:d_i, :d_i], cov[:d_i, d_i:], cov[d_i:, d_i:]
gain = np.linalg.solve(s_ii, s_ij).T  # (d_j, d_i): m*(a^i) = gain a^i
cond_cov = s_jj - gain @ s_ij  # (d_j, d_j): Sigma_{j|i}

true_mi = orc.gaussian_mi(cov, d_i)  # h(a^i) + h(a^j) - h(a^i, a^j), scipy entropies
h_j = orc.gaussian_entropy(s_jj)  # h(a^j)
print(f"I(a^i; a^j) = {true_mi:.4f} nats")

# %% [markdown]
# Two routes to the bound B(s) = h(a^j) + E log q:
#
# * **closed form**: B(s) = I - KL(N(0, Sigma_{j|i}) || N(0, s^2 I)), the gap
#   identity of derivations 4.2 (the KL by the oracle of the paper checks);
# * **Monte Carlo**: sample (a^i, a^j), feed the deep code's estimator
#   `gaussian_log_q(a^j, m*(a^i), s)` and average, with two standard errors.

# %%
s_curve = np.geomspace(0.15, 3.0, 200)  # (200,)
bound_curve = np.array([true_mi - orc.gaussian_kl(cond_cov, s**2 * np.eye(d_j)) for s in s_curve])

z = rng.standard_normal((N_SAMPLES, LOAD_I.shape[1]))  # (B, k)
a_i = z @ LOAD_I.T + SIGMA_I * rng.standard_normal((N_SAMPLES, d_i))  # (B, d_i)
a_j = z @ LOAD_J.T + SIGMA_J * rng.standard_normal((N_SAMPLES, d_j))  # (B, d_j)
m_star = a_i @ gain.T  # (B, d_j)
s_points = np.geomspace(0.3, 2.5, 8)  # (8,)
log_q = np.stack([gaussian_log_q(a_j, m_star, s) for s in s_points])  # (8, B)
mc_bound = h_j + log_q.mean(axis=1)  # (8,)
mc_se = log_q.std(axis=1, ddof=1) / np.sqrt(N_SAMPLES)  # (8,)
mc_closed = np.array([true_mi - orc.gaussian_kl(cond_cov, s**2 * np.eye(d_j)) for s in s_points])

s_star = float(np.sqrt(np.trace(cond_cov) / d_j))  # the best constant s (derivations 4.2)
best_bound = true_mi - orc.gaussian_kl(cond_cov, s_star**2 * np.eye(d_j))
print(f"best s = {s_star:.4f}, best bound = {best_bound:.4f}, gap = {true_mi - best_bound:.4f}")

# %% [markdown]
# ## Erratum E1: the objective's "lower bound" lies above what it bounds
#
# Summing eq:lb_mi2 over ordered pairs i != j gives alpha (N - 1) sum_i H_i in
# front of the entropies; the paper's eq:obj_mmi_bound writes alpha N. At the
# optimal q the paper's regulariser therefore exceeds the MMI regulariser
# alpha sum_{i != j} I_ij by exactly alpha sum_i H_i (docs/errata.md, E1).
# Here: two agents with binary actions and a shared binary latent,
# pi(. | z1) = (p, 1 - p) and pi(. | z2) = (1 - p, p); p moves the MI from 0
# (p = 1/2) to log 2 (p = 1), the marginals stay uniform. The regularisers
# come from `tabular.evaluation.global_regularizer` with the exact q.
#
# (Erratum E2, the proof of Lemma 1 with its regulariser at the wrong time
# step, is in chapter 2.)

# %%
ALPHA, N_AGENTS = 1.0, 2
ps = np.linspace(0.5, 1.0, 21)  # (21,)
mmi, paper, corrected, entropies = [], [], [], []
for p in ps:
    table = np.array([[[p, 1.0 - p], [1.0 - p, p]]])  # (S=1, Z=2, A=2)
    policy = LatentPolicy(tuple(table.copy() for _ in range(N_AGENTS)), np.array([0.5, 0.5]))
    q = exact_q(policy)
    mmi.append(ALPHA * sum_pairwise_mutual_information(policy)[0])
    paper.append(global_regularizer(policy, q, Objective(beta=ALPHA * N_AGENTS))[0])
    fixed = Objective(beta=ALPHA * (N_AGENTS - 1), mi_coef="bound")  # c = beta / (N - 1) = alpha
    corrected.append(global_regularizer(policy, q, fixed)[0])
    entropies.append(ALPHA * marginal_entropy(policy)[:, 0].sum())
mmi, paper, corrected, entropies = map(np.array, (mmi, paper, corrected, entropies))
excess = paper - mmi  # (21,)
print(
    f"paper - MMI: min {excess.min():.4f}, max {excess.max():.4f}; 2 alpha log 2 = "
    f"{2 * ALPHA * np.log(2):.4f}"
)

# %%
fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4))
ax0.semilogx(s_curve, bound_curve, color="C0", label="bound B(s), closed form")
ax0.errorbar(
    s_points,
    mc_bound,
    yerr=2 * mc_se,
    fmt="o",
    color="C1",
    ms=4,
    label="B(s), Monte Carlo of gaussian_log_q (±2 SE)",
)
ax0.axhline(true_mi, color="k", ls="--", label=f"true I(a^i; a^j) = {true_mi:.3f}")
ax0.axvline(s_star, color="grey", ls=":", label=f"best s* = {s_star:.3f}")
ax0.set(
    xlabel="std s of q",
    ylabel="nats",
    ylim=(-2.2, 1.7),
    title="eq:MILB1 with a constant-variance Gaussian q",
)
ax0.set_xticks([0.2, 0.5, 1.0, 2.0], ["0.2", "0.5", "1", "2"])
ax0.minorticks_off()
ax0.legend(fontsize=8, loc="upper right")
ax1.plot(ps, paper, color="C3", label="paper's eq:obj_mmi_bound (alpha N)")
ax1.plot(ps, mmi, color="k", lw=3, alpha=0.4, label="MMI: alpha sum I_ij")
ax1.plot(ps, corrected, color="C2", ls="--", label="corrected (alpha (N-1))")
ax1.annotate(
    "",
    xy=(0.75, paper[10]),
    xytext=(0.75, mmi[10]),
    arrowprops={"arrowstyle": "<->", "color": "C3"},
)
ax1.text(0.76, 0.5 * (paper[10] + mmi[10]), "alpha sum_i H_i", color="C3", fontsize=8)
ax1.set(
    xlabel="p = pi(A | z1)",
    ylabel="regulariser per step (nats)",
    title="E1: the paper's 'bound' exceeds the MMI term",
)
ax1.legend(fontsize=8)
fig.tight_layout()
tut.save_figure(fig, "01_mi_lower_bound")

# %% [markdown]
# What the figure shows (the numbers are checked by `tests/test_tutorial.py`):
#
# * **Left.** The true MI is 0.634 nats. The bound lies below it for every s,
#   and the Monte-Carlo estimates of the deep code's estimator fall on the
#   closed form within two standard errors. The bound is best at
#   s* = 0.493 = sqrt(tr Sigma_{j|i} / d_j), where it reaches 0.571 nats: it
#   still misses 0.062 nats, because Sigma_{j|i} has two different
#   eigenvalues and no isotropic q fits it. Too small an s is punished
#   hard (the bound falls like -tr Sigma_{j|i} / (2 s^2)), too large an s
#   mildly (like -d_j log s).
# * **Right.** The corrected regulariser equals the MMI term at every p. The
#   paper's lies above it by alpha sum_i H_i = 2 log 2 = 1.386 nats at every
#   p, also at p = 1/2, where the actions are independent and the MI is 0.
#   So eq:obj_mmi_bound is not a lower bound of eq:obj_mmi; with dim(z) = 0
#   it is maximum-entropy RL with temperature beta / N (E1).

# %%
tut.save_numbers(
    "01_mi_lower_bound",
    {
        "true_mi": true_mi,
        "s_star": s_star,
        "best_bound": best_bound,
        "best_gap": true_mi - best_bound,
        "bound_below_mi": bool(np.all(bound_curve <= true_mi)),
        "mc_max_abs_z": float(np.max(np.abs(mc_bound - mc_closed) / mc_se)),
        "d_j": d_j,
        "cond_cov": cond_cov,
        "e1_excess_min": excess.min(),
        "e1_excess_max": excess.max(),
        "e1_max_corrected_minus_mmi": float(np.max(np.abs(corrected - mmi))),
        "e1_entropy_sum": entropies,
        "alpha": ALPHA,
    },
)

# %% [markdown]
# **Question.** Set `D_J = 1` in the first code cell and run the chapter
# again. Does the best bound now touch the true MI? Why does a
# one-dimensional a^j make the constant-variance q exact at s*?
