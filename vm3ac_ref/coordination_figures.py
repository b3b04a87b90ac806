"""Figures of the coordination experiment (docs/coordination.md section 5; matplotlib, optional).

- ``outcomes.png``: per panel, the share of coordinated seeds of every arm
  with its 95% Wilson interval (the primary outcome), and the same read from
  the sampled action (hollow marker);
- ``landscape-<env>-beta=<b>.png``: per arm, every seed's final deterministic
  joint action (mean action, z = 0) over the game's payoff (N = 2 games): a
  filled dot when the seed is coordinated by the primary outcome, a hollow
  circle by the post-hoc reading only, a cross by neither (a policy that
  coordinates through the latent has its z = 0 mode on the boundary, E13);
- ``mi.png``: the plug-in MI (Miller-Madow) of the sampled actions under a
  shared latent over training, mean over seeds per arm.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from vm3ac_ref.coordination import wilson_interval
from vm3ac_ref.envs.registry import coordination_spec
from vm3ac_ref.plot import _pyplot as pyplot

GRID = 201  # points per axis of the payoff landscape


def _colours(panels: Mapping) -> dict[str, str]:
    """One colour per arm name, the same in every panel."""
    names = sorted({name for arms in panels.values() for name in arms})
    return {n: f"C{i % 10}" for i, n in enumerate(names)}


def draw_outcomes(
    panels: Mapping,
    path: Path,
    title: Callable[[tuple], str] = str,
    posthoc: str | None = None,
) -> None:
    """``outcomes.png``: coordinated share per arm and panel, Wilson intervals.

    ``posthoc`` names a further reading drawn as a diamond (the report's post-hoc one).
    """
    plt = pyplot()
    keys = list(panels)
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.6), squeeze=False)
    for ax, key in zip(axes[0], keys, strict=True):
        arms = list(panels[key].values())
        x = np.arange(len(arms))
        share = np.array([a.count() / a.n for a in arms])
        lo, hi = wilson_interval(np.array([a.count() for a in arms]), np.array([a.n for a in arms]))
        ax.bar(x, share, color="tab:blue", alpha=0.7, label="mean action, shared z")
        ax.errorbar(x, share, yerr=[share - lo, hi - share], fmt="none", ecolor="k", capsize=3)
        sampled = [a.count("coord_shared_seed_sample") / a.n for a in arms]
        ax.plot(x, sampled, "o", mfc="none", mec="tab:red", label="sampled, shared z")
        if posthoc is not None:
            later = [a.count(posthoc) / a.n for a in arms]
            ax.plot(x, later, "D", color="tab:green", ms=5, label="post hoc: modes' return")
        ax.set_xticks(x, [a.name.replace(" ", "\n") for a in arms], fontsize=7)
        ax.set_ylim(0, 1.05)
        ax.set_title(title(key), fontsize=9)
        ax.set_ylabel("share of seeds coordinated")
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def draw_landscape(
    key: tuple,
    arms: Mapping,
    path: Path,
    title: Callable[[tuple], str] = str,
    posthoc: str | None = None,
) -> bool:
    """The seeds' final joint actions over the payoff of a two-agent game; False if N != 2."""
    spec = coordination_spec(key[1])
    if spec is None or spec.n_agents != 2 or spec.act_dim != 1:
        return False
    plt = pyplot()
    g = np.linspace(-1, 1, GRID)
    a0, a1 = np.meshgrid(g, g)
    payoff = spec.payoff(np.stack([a0.ravel(), a1.ravel()], axis=1)[:, :, None])  # (G*G,)
    fig, axes = plt.subplots(1, len(arms), figsize=(3.2 * len(arms), 3.3), squeeze=False)
    for ax, arm in zip(axes[0], arms.values(), strict=True):
        ax.contourf(a0, a1, payoff.reshape(a0.shape), levels=20, cmap="YlGn")
        joint = np.array([r.joint for r in arm.runs])  # (R, 2)
        done = np.array([r.coordinated for r in arm.runs])
        later = np.array([posthoc is not None and r.shares[posthoc] >= 0.9 for r in arm.runs])
        later &= ~done
        rest = ~done & ~later
        ax.plot(joint[done, 0], joint[done, 1], "o", color="tab:orange", ms=5)
        ax.plot(joint[later, 0], joint[later, 1], "o", mfc="none", mec="tab:blue", ms=6)
        ax.plot(joint[rest, 0], joint[rest, 1], "x", color="tab:red", ms=6)
        counts = f"{arm.count()}/{arm.n} coordinated"
        if posthoc is not None:
            counts += f", {arm.count(posthoc)}/{arm.n} post hoc"
        ax.set_title(f"{arm.name}\n{counts}", fontsize=8)
        ax.set_xlim(-1, 1)
        ax.set_ylim(-1, 1)
        ax.set_aspect("equal")
        ax.set_xlabel("a^1")
    axes[0][0].set_ylabel("a^2")
    fig.suptitle(title(key) + " (mean action, z = 0)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def draw_mi(panels: Mapping, path: Path, title: Callable[[tuple], str] = str) -> None:
    """``mi.png``: the sampled actions' MI under a shared latent over training, per arm."""
    plt = pyplot()
    colour = _colours(panels)
    keys = list(panels)
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.2), squeeze=False)
    for ax, key in zip(axes[0], keys, strict=True):
        for arm in panels[key].values():
            steps = arm.runs[0].steps
            mi = np.mean([r.mi for r in arm.runs], axis=0)  # (E,)
            ax.plot(steps, mi, label=arm.name, color=colour[arm.name])
        ax.set_title(title(key), fontsize=9)
        ax.set_xlabel("environment step")
        ax.set_ylabel("I(a^i; a^j) (nats, Miller-Madow)")
    for ax in axes[0]:
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def draw_all(
    panels: Mapping,
    out: Path,
    title: Callable[[tuple], str] = str,
    posthoc: str | None = None,
) -> list[Path]:
    """Every figure of the module docstring into ``out``; the paths written.

    ``panels`` is ``coordination_report.group_arms``'s mapping (panel key -> arm
    name -> Arm); ``title`` names a panel key (the report passes its ``panel_title``).
    """
    out = Path(out)
    written = [out / "outcomes.png", out / "mi.png"]
    draw_outcomes(panels, written[0], title, posthoc)
    draw_mi(panels, written[1], title)
    for key, arms in panels.items():
        path = out / f"landscape-{key[1]}-beta={key[2]:g}.png"
        if draw_landscape(key, arms, path, title, posthoc):
            written.append(path)
    return written
