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
# # Chapter 6. The deep coordination games: where every seed ends up
#
# Chapter 4 drew what the tabular theory predicts; this one reads what the
# deep code did. The coordination experiment (`docs/coordination.md`,
# sections 1-4 written before its runs) trains for 2,000 steps on two
# continuous one-step games, 20 seeds per arm, and commits each finished run
# as `experiments/results/coordination/<game>/<arm>/s<seed>/` (`config.json`,
# `evals.csv`). The experiment's own analysis (`vm3ac_ref.coordination_report`)
# reads them; the chapter draws whatever complete runs are committed. Stage 1:
# `vm3ac` (the paper's), `vm3ac` with the nce marginal entropy (L = 4), MA-SAC
# and MADDPG on `coordination-n2` and `overgen-n2` at beta = 0.1. Stage 2:
# `vm3ac`, nce, MA-SAC and `vm3ac-z0` (dim(z) = 0) on `coordination-n2` at
# beta = 0.6 and 1.2, where the tabular table tells the variants apart.

# %%
from dataclasses import asdict

import _tutorial as tut
import matplotlib.pyplot as plt
import numpy as np

from vm3ac_ref.coordination import wilson_interval
from vm3ac_ref.coordination_report import (
    COORDINATED_SHARE,
    POSTHOC,
    PRIMARY,
    REFERENCE,
    IncompleteRun,
    compare_panels,
    find_runs,
    group_arms,
    panel_title,
    read_run,
)
from vm3ac_ref.envs.registry import coordination_spec, make_parallel_env

RESULTS = tut.REPO / "experiments" / "results" / "coordination"
GAMES = ("coordination-n2", "overgen-n2")
FOCUS = ("coordination-n2", 0.1)  # (game, beta): the panel whose seeds are listed in (d)
GRID = np.linspace(-1.0, 1.0, 201)  # (G,) points per axis of a landscape
A0, A1 = np.meshgrid(GRID, GRID)  # (G, G) each
SPECS = {game: coordination_spec(game) for game in GAMES}
PAYOFF = {  # game -> (G, G): the per-step reward r(a^1, a^2) of the game's own payoff
    game: spec.payoff(np.stack([A0.ravel(), A1.ravel()], axis=1)[:, :, None]).reshape(A0.shape)
    for game, spec in SPECS.items()
}

# %% [markdown]
# ## (a) The payoff landscapes and what the tabular theory predicts
#
# **coordination-n2**: r(a) = sigma(10 a^1) sigma(10 a^2) + sigma(-10 a^1)
# sigma(-10 a^2), about 1 when both actions fall on the same side of 0 and
# about 0 when they split. Two equally good optima, (+1, +1) and (-1, -1),
# reward 0.99991; r(0, 0) = 1/2, and so does uniform or independent play. A
# seed counts as coordinated when both actions are within 0.5 of the same
# optimum (the boxes drawn). The tabular prediction (derivations 3.7, the
# table of `docs/coordination.md` section 1, chapter 4): at beta = 0.1 every
# arm coordinates; at beta = 0.6 MA-SAC and the paper's `vm3ac` (conditional
# entropy, stop-gradient) play uniformly, dim(z) = 0 coordinates softly
# (0.912) and the marginal entropy with a shared latent (nce) coordinates; at
# beta = 1.2 only the marginal entropy with the shared latent still does.
#
# **overgen-n2** (relative overgeneralization): a narrow bump of height 1 at
# (0.5, 0.5) and a wide one of height 0.5 at (-0.5, -0.5); only the narrow
# optimum counts (box 0.075). No tabular prediction exists. The trap
# (`OvergenEnv`'s docstring): a learner whose critic averages its reward over
# a partner exploring uniformly sees R(a^i), between max(W, V) and W + V, the
# bumps averaged one at a time (right panel, `OvergenEnv.averaged_bounds`):
# W(-0.5) = 0.263 at the wide centre exceeds the most W + V reaches on the
# narrow side, 0.225, so the averaging learner prefers the wide basin.

# %%
averaging = make_parallel_env("overgen-n2").averaged_bounds
wide, narrow = averaging(GRID)  # (G,) each: W and V on the grid of a^i
trap = {
    "wide_at_centre": float(averaging(np.array([-0.5]))[0][0]),
    "narrow_side_max": float((wide + narrow)[GRID > 0].max()),
    "coordination_optimum": float(SPECS["coordination-n2"].optimum_rewards[0]),
}


def draw_boxes(ax, game, best_only=False):
    """The tolerance box of every optimum of ``game`` (solid: counted as coordinated)."""
    spec = SPECS[game]
    counted = (0,) if spec.game == "overgen" else range(len(spec.optima))
    for k, (centre, tol) in enumerate(zip(spec.optima[:, :, 0], spec.tolerance, strict=True)):
        if best_only and k not in counted:
            continue
        lo = np.clip(centre - tol, -1, 1)  # (2,)
        hi = np.clip(centre + tol, -1, 1)
        style = "-" if k in counted else "--"
        ax.add_patch(plt.Rectangle(lo, *(hi - lo), fill=False, ls=style, lw=0.8, ec="k"))


fig, axes = plt.subplots(1, 3, figsize=(12, 3.7))
for ax, game in zip(axes, GAMES, strict=False):
    mesh = ax.contourf(A0, A1, PAYOFF[game], levels=20, cmap="YlGn")
    draw_boxes(ax, game)
    ax.set(xlabel="a^1", ylabel="a^2", title=f"{game}: r(a^1, a^2)", aspect="equal")
    fig.colorbar(mesh, ax=ax, shrink=0.8)
ax = axes[2]
ax.plot(GRID, wide, label="W: wide bump averaged over the partner")
ax.plot(GRID, narrow, label="V: narrow bump averaged")
ax.plot(GRID, wide + narrow, "k:", label="W + V (upper bound of R)")
ax.set(xlabel="a^i", ylabel="averaged reward", title="overgen-n2: the averaging learner's view")
ax.set_ylim(0, 0.4)
ax.legend(fontsize=7, loc="upper right")
fig.tight_layout()
tut.save_figure(fig, "06_deep_coordination_landscapes")
print({k: round(v, 5) for k, v in trap.items()})

# %% [markdown]
# ## (b) Every seed's final joint action over the landscape
#
# One row per panel (stage, game, beta), one column per arm. A point is a
# seed's final *deterministic* joint action: each agent's mean action with
# z = 0 (`RunOutcome.joint`). Filled dot: coordinated by the primary outcome
# (at least 90% of the final 100 episodes, mean action under a shared
# latent, inside a solid box); hollow circle: coordinated only by the
# post-hoc reading (below); red cross: neither.

# %%
runs, incomplete = [], []
for path in find_runs([RESULTS]):
    try:
        runs.append(read_run(path))
    except IncompleteRun as e:  # still training when its files were read
        incomplete.append(str(path.relative_to(tut.REPO)))
        print("excluded:", e)
if not runs:
    raise RuntimeError(f"no complete run under {RESULTS}: nothing to draw yet")
panels = {  # (stage, game, beta) -> arm -> Arm, the paper's vm3ac first
    key: dict(sorted(arms.items(), key=lambda item: item[0] != REFERENCE))
    for key, arms in group_arms(runs).items()
}


def label(arm):
    return arm.replace("entropy_estimator=", "").replace("n_latent_samples=", "L = ")


width = max(len(arms) for arms in panels.values())
fig, axes = plt.subplots(
    len(panels), width, figsize=(2.7 * width, 2.9 * len(panels)), squeeze=False
)
for row, (key, arms) in zip(axes, panels.items(), strict=True):
    for ax in row[len(arms) :]:
        ax.set_axis_off()
    game = key[1]
    for ax, arm in zip(row, arms.values(), strict=False):
        ax.contourf(A0, A1, PAYOFF[game], levels=20, cmap="YlGn")
        draw_boxes(ax, game, best_only=True)
        joint = np.array([r.joint for r in arm.runs])  # (R, 2)
        primary = np.array([r.coordinated for r in arm.runs])  # (R,)
        posthoc = np.array([r.shares[POSTHOC] >= COORDINATED_SHARE for r in arm.runs]) & ~primary
        rest = ~(primary | posthoc)
        ax.plot(*joint[primary].T, "o", color="tab:orange", mec="k", mew=0.5, ms=5)
        ax.plot(*joint[posthoc].T, "o", mfc="none", mec="tab:blue", mew=1.2, ms=6)
        ax.plot(*joint[rest].T, "x", color="tab:red", ms=6)
        ax.set(xlim=(-1, 1), ylim=(-1, 1), aspect="equal", xticks=[-1, 0, 1], yticks=[-1, 0, 1])
        ax.set_title(f"{label(arm.name)}: {arm.count()}/{arm.n} ({arm.count(POSTHOC)})", fontsize=8)
    row[0].set_ylabel(f"{game}, beta = {key[2]:g}\na^2", fontsize=8)
fig.suptitle(
    "final joint action (mean action, z = 0); titles: primary k/n (post hoc k)", fontsize=9
)
fig.tight_layout()
tut.save_figure(fig, "06_deep_coordination")

# %% [markdown]
# ## (c) The share of coordinated seeds, with 95% Wilson intervals
#
# The **primary** outcome is the rule fixed before the runs
# (`docs/coordination.md` section 4): the mean action under a shared latent
# ends inside a coordinated optimum's box in at least 90% of the final
# episodes. The **post-hoc** reading (`POSTHOC`) was chosen after stage 1's
# first runs showed the primary's box calling same-side play at a = 0.45
# uncoordinated: a seed counts when its modes earn at least 90% of the best
# optimum's return. It is reported beside the primary, never instead of it,
# with its own Holm family. The tests: the paper's `vm3ac` against every
# other arm of its panel, Fisher's exact test, Holm-corrected within a stage.
# While the experiment runs the counts are interim (n < 20 seeds).

# %%
readings = {"primary": PRIMARY, "post hoc": POSTHOC}
tests = {name: compare_panels(panels, reading) for name, reading in readings.items()}
fig, axes = plt.subplots(1, len(panels), figsize=(3.4 * len(panels), 3.4), squeeze=False)
summary = {}
for ax, (key, arms) in zip(axes[0], panels.items(), strict=True):
    n = np.array([a.n for a in arms.values()])  # (arms,)
    entry = {"env": key[1], "stage": key[0], "beta": key[2], "arms": {}}
    for shift, (name, reading) in zip((-0.12, 0.12), readings.items(), strict=True):
        k = np.array([a.count(reading) for a in arms.values()])  # (arms,)
        lo, hi = wilson_interval(k, n)
        x = np.arange(len(arms)) + shift
        marker, fill = ("o", "tab:orange") if name == "primary" else ("D", "none")
        ax.errorbar(x, k / n, [k / n - lo, hi - k / n], fmt=marker, mfc=fill, capsize=3, label=name)
        for arm, kj, lj, hj in zip(arms, k, lo, hi, strict=True):
            entry["arms"].setdefault(arm, {})[name] = {"k": kj, "wilson": [lj, hj]}
    for arm in arms.values():
        entry["arms"][arm.name].update(
            n=arm.n,
            seeds=[r.seed for r in arm.runs],
            paths=[str(r.path.relative_to(tut.REPO)) for r in arm.runs],
            joint=[r.joint for r in arm.runs],
            posthoc_share=[r.shares[POSTHOC] for r in arm.runs],
        )
    ax.set_xticks(np.arange(len(arms)), [label(a).replace(" ", "\n", 1) for a in arms], fontsize=7)
    ax.set(ylim=(-0.03, 1.03), title=panel_title(key), ylabel="share of seeds coordinated")
    summary[panel_title(key)] = entry
axes[0][0].legend(fontsize=7, loc="lower left")
fig.tight_layout()
tut.save_figure(fig, "06_deep_coordination_shares")
comparisons = {  # reading -> [Comparison as a dict]: vm3ac against one arm of its panel
    name: [{**asdict(c), "panel": panel_title(c.panel), "verdict": c.verdict} for c in family]
    for name, family in tests.items()
}
for name, family in comparisons.items():
    for c in family:
        print(f"{name:8s} {c['panel']:36s} vm3ac vs {label(c['arm']):14s} Holm p {c['p_holm']:.3g}")

# %% [markdown]
# ## (d) What it shows
#
# Computed from the counts above, so they say what the committed runs say
# (`tests/test_tutorial.py` recounts them from the `evals.csv` files).

# %%
TABULAR = {  # docs/coordination.md section 1 (derivations 3.7, N = 2), by arm and beta
    "vm3ac": {0.1: "coordinates", 0.6: "uniform", 1.2: "uniform"},
    "vm3ac entropy_estimator=nce n_latent_samples=4": dict.fromkeys((0.1, 0.6, 1.2), "coordinates"),
    "ma-sac": {0.1: "coordinates", 0.6: "uniform", 1.2: "uniform"},
    "vm3ac-z0": {0.1: "coordinates", 0.6: "coordinates softly", 1.2: "uniform"},
}
sentences = []
for key, arms in panels.items():
    counts = [f"{label(a)} {arm.count()}/{arm.n} ({arm.count(POSTHOC)})" for a, arm in arms.items()]
    sentences.append(
        f"{panel_title(key)}, coordinated seeds (post hoc): " + ", ".join(counts) + "."
    )
    spec = SPECS[key[1]]
    best = spec.optima[(0,) if spec.game == "overgen" else slice(None), :, 0]  # (K, 2)
    for arm in arms.values():
        differ = [r for r in arm.runs if r.shares[POSTHOC] >= COORDINATED_SHARE > r.shares[PRIMARY]]
        if differ:
            joint = np.array([r.joint for r in differ])  # (R', 2)
            dist = np.abs(joint[:, None] - best[None]).max(axis=2).min(axis=1)  # (R',)
            sentences.append(
                f"{label(arm.name)}: {len(differ)} of {arm.n} seeds count post hoc only; their "
                f"z = 0 modes lie {dist.min():.2f}-{dist.max():.2f} (sup norm) from a coordinated "
                f"optimum, the primary's box admits {spec.tolerance[0]:g}."
            )
    if spec.game == "overgen":
        share = np.array([r.shares[POSTHOC] for a in arms.values() for r in a.runs])  # (R,)
        ratio = spec.optimum_rewards[1] / spec.optimum_rewards[0]
        sentences.append(
            f"Of the {share.size} {key[1]} seeds, {sum(a.count() for a in arms.values())} reach "
            f"the narrow optimum; their modes earn {share.min():.2f}-{share.max():.2f} of its "
            f"return (the wide centre earns {ratio:.2f})."
        )
    else:
        told = [(a, TABULAR[a][key[2]]) for a in arms if key[2] in TABULAR.get(a, {})]
        sentences.append(
            f"Tabular prediction at beta = {key[2]:g} against the deep primary counts: "
            + "; ".join(f"{label(a)} {p}, {arms[a].count()}/{arms[a].n}" for a, p in told)
            + "."
        )
print("\n".join(sentences))
if incomplete:
    print(f"{len(incomplete)} runs still training were left out.")

# %% [markdown]
# The seeds of the `FOCUS` panel, one line each: the z = 0 mode, the share of
# the final episodes at a coordinated optimum (primary), the modes' return
# over the optimum's (post hoc) and the final sampled return.

# %%
focus = [key for key in panels if key[1:] == FOCUS]
for r in (r for key in focus for arm in panels[key].values() for r in arm.runs):
    shares = f"primary {r.shares[PRIMARY]:.2f}, post hoc {r.shares[POSTHOC]:.2f}"
    mode = f"({r.joint[0]:+.2f}, {r.joint[1]:+.2f})"
    print(f"{label(r.arm):15s} s{r.seed:<2d} mode {mode}, {shares}, return {r.final_return:.3f}")
if not focus:
    print(f"no committed runs for {FOCUS}; panels: {[k[1:] for k in panels]}")

# %%
tut.save_numbers(
    "06_deep_coordination",
    {
        "panels": summary,
        "tests": comparisons,
        "sentences": sentences,
        "incomplete": incomplete,
        "n_runs": len(runs),
        "trap": trap,
        "focus": [panel_title(key) for key in focus],
    },
)

# %% [markdown]
# **Question.** Set `FOCUS = ("overgen-n2", 0.1)` and rerun. Where on the
# landscape of (a) do the seeds' modes sit, what share of the optimum's return
# do they earn, and which curve of the averaging learner's view explains
# that? Once stage 2's runs are committed, try `("coordination-n2", 1.2)`:
# which arms does the tabular table of (a) say should play uniformly there,
# and do their deep seeds?
