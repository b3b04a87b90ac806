"""The analysis of the coordination experiment (docs/coordination.md section 4), from files.

    python -m vm3ac_ref.coordination_report experiments/results/coordination \\
        --out docs/coordination [--no-figures]

Reads only each run's ``config.json`` and ``evals.csv`` (the columns that
:func:`vm3ac_ref.evaluate.coordination_columns` adds) and writes
``results.md`` (the tables), ``runs.csv`` (one line per run: its arm, seed
and outcomes) and, unless ``--no-figures``, ``outcomes.png``,
``landscape-<env>.png`` and ``mi.png``.  The rules are those written before
the runs (D-281):

- a run's **primary outcome** is *coordinated* when at least
  :data:`COORDINATED_SHARE` of its final evaluation's episodes, executed with
  the mean action under a shared latent (``coord_shared_seed_mean_*``), end at
  a coordinated optimum (:func:`coordinated_optima`);
- per arm the count of coordinated seeds with a 95% Wilson interval;
- VM3-AC as in the paper against every other arm of its panel by Fisher's
  exact test (two-sided), Holm-corrected across the comparisons of one
  stage (a stage is a set of betas, :data:`STAGES`);
- the final return (mean of the sampled return under a shared latent over the
  evaluations of the last quarter of the run) per arm, mean and IQM with
  stratified bootstrap intervals (:mod:`vm3ac_ref.stats`).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vm3ac_ref import stats
from vm3ac_ref.coordination import fisher_exact_test, wilson_interval
from vm3ac_ref.envs.registry import coordination_spec
from vm3ac_ref.io import atomic_write_bytes, read_csv
from vm3ac_ref.report import find_runs  # run dirs, folders of them, sweep files

#: A run is coordinated when at least this share of its final episodes is at a coordinated
#: optimum (docs/coordination.md section 4, D-281).
COORDINATED_SHARE = 0.9
#: The execution of the primary outcome: the mean action under a shared latent (Sec. 4.2).
PRIMARY = "coord_shared_seed_mean"
#: Secondary readings, in the order of the tables.
SECONDARY = ("coord_zero_mean", "coord_shared_seed_sample", "coord_zero_sample")
#: The post-hoc reading (docs/coordination.md section 5, chosen after stage 1's first runs):
#: the return of the policy's modes (mean action, shared latent) over the best optimum's,
#: coordinated when it reaches COORDINATED_SHARE.  Reported beside the primary, never
#: instead of it, with its own Holm family.
POSTHOC = "posthoc_mode_reward"
READINGS = (PRIMARY, *SECONDARY, POSTHOC)
#: The final window of the secondary return: the evaluations of the last quarter of a run.
FINAL_FRACTION = 0.25
#: Stages of docs/coordination.md section 2 by beta; MADDPG (no beta) belongs to stage 1.
STAGES = {1: (0.1,), 2: (0.6, 1.2)}
#: The reference arm of every comparison: VM3-AC as in the paper.
REFERENCE = "vm3ac"
#: Configuration fields that name an arm when they differ from the paper's VM3-AC.
ARM_FIELDS = ("entropy_estimator", "n_latent_samples", "mi_coef")
BOOTSTRAP_SEED = 0  # D-281: the intervals' resampling generator
CONFIG, EVALS = "config.json", "evals.csv"


class IncompleteRun(ValueError):
    """A run whose evals.csv does not reach its total_steps (listed, not analysed)."""


@dataclass(frozen=True)
class RunOutcome:
    """One run's arm and outcomes (``shares``: reading -> share of coordinated episodes)."""

    path: Path
    env: str
    arm: str
    beta: float | None
    seed: int
    shares: Mapping[str, float]
    final_return: float
    steps: np.ndarray = field(repr=False)
    mi: np.ndarray = field(repr=False)
    joint: np.ndarray = field(repr=False)

    @property
    def coordinated(self) -> bool:
        """The primary outcome."""
        return self.shares[PRIMARY] >= COORDINATED_SHARE


def coordinated_optima(env: str) -> tuple[int, ...]:
    """Indices of the optima that count as coordinated: all, or the best one in ``overgen``."""
    spec = coordination_spec(env)
    if spec is None:
        raise ValueError(f"{env!r}: not a coordination game (vm3ac_ref.envs.coordination)")
    return (0,) if spec.game == "overgen" else tuple(range(spec.n_optima))


def arm_name(algo: Mapping) -> str:
    """``vm3ac``, ``vm3ac entropy_estimator=nce n_latent_samples=4``, ``ma-sac``, ..."""
    defaults = {"entropy_estimator": "conditional", "n_latent_samples": 1, "mi_coef": "paper"}
    extra = [f"{k}={algo[k]}" for k in ARM_FIELDS if k in algo and algo[k] != defaults[k]]
    return " ".join([algo["algo"], *extra])


def read_run(run_dir: Path) -> RunOutcome:
    """The :class:`RunOutcome` of a complete run; ValueError naming the file otherwise."""
    run_dir = Path(run_dir)
    try:
        config = json.loads((run_dir / CONFIG).read_text(encoding="utf-8"))
        algo, train = config["algo"], config["train"]
        header, rows = read_csv(run_dir / EVALS)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{run_dir}: cannot read its config.json / evals.csv ({e})") from None
    col = {name: j for j, name in enumerate(header)}
    used = [j for name, j in col.items() if name.startswith("coord_") or name == "step"]
    if not used[1:]:
        raise ValueError(f"{run_dir / EVALS}: no coordination columns (not a coordination game)")
    if not np.isfinite(rows[:, used]).all():  # the losses of row 0 are NaN by design (D-97)
        raise ValueError(f"{run_dir / EVALS}: non-finite coordination values")
    if not rows.size or rows[-1, col["step"]] != train["total_steps"]:
        raise IncompleteRun(f"{run_dir}: evals.csv does not reach step {train['total_steps']}")
    best = coordinated_optima(train["env"])
    best_return = float(coordination_spec(train["env"]).optimum_returns[0])
    final = rows[-1]

    def share(prefix: str) -> float:
        return float(sum(final[col[f"{prefix}_outcome_{k}"]] for k in best))

    steps = rows[:, col["step"]]
    window = steps >= (1.0 - FINAL_FRACTION) * train["total_steps"]
    joint_cols = [j for name, j in col.items() if name.startswith("coord_mean_a")]
    return RunOutcome(
        path=run_dir,
        env=train["env"],
        arm=arm_name(algo),
        beta=algo.get("beta"),
        seed=int(train["seed"]),
        shares={
            **{p: share(p) for p in (PRIMARY, *SECONDARY)},
            POSTHOC: float(final[col[f"{PRIMARY}_return"]] / best_return),
        },
        final_return=float(rows[window, col["coord_shared_seed_sample_return"]].mean()),
        steps=steps,
        mi=rows[:, col["coord_shared_seed_sample_mi_miller_madow"]],
        joint=final[joint_cols],
    )


def stage_of(run: RunOutcome) -> int:
    """The stage (:data:`STAGES`) of a run's beta; MADDPG's runs are stage 1's."""
    if run.beta is None:
        return 1
    for stage, betas in STAGES.items():
        if any(np.isclose(run.beta, b) for b in betas):
            return stage
    raise ValueError(f"{run.path}: beta {run.beta} belongs to no stage of {STAGES}")


@dataclass
class Arm:
    """The runs of one arm in one panel (environment, stage, beta)."""

    env: str
    stage: int
    beta: float | None
    name: str
    runs: list[RunOutcome]

    @property
    def n(self) -> int:
        return len(self.runs)

    def count(self, reading: str = PRIMARY) -> int:
        """Runs whose ``reading`` share reaches :data:`COORDINATED_SHARE`."""
        return sum(r.shares[reading] >= COORDINATED_SHARE for r in self.runs)


def panel_key(run: RunOutcome) -> tuple:
    """``(stage, env, beta)``: MADDPG joins the beta of stage 1 in its environment."""
    stage = stage_of(run)
    beta = STAGES[1][0] if run.beta is None else run.beta
    return stage, run.env, beta


def group_arms(runs: Sequence[RunOutcome]) -> dict[tuple, dict[str, Arm]]:
    """Panels ``(stage, env, beta)`` -> arm name -> :class:`Arm`, seeds in order."""
    panels: dict[tuple, dict[str, Arm]] = {}
    for run in sorted(runs, key=lambda r: (panel_key(r), r.arm, r.seed)):
        key = panel_key(run)
        arms = panels.setdefault(key, {})
        arms.setdefault(run.arm, Arm(run.env, key[0], key[2], run.arm, [])).runs.append(run)
    return panels


@dataclass(frozen=True)
class Comparison:
    """VM3-AC (paper) against one arm of its panel: Fisher's test, Holm within the stage."""

    panel: tuple
    arm: str
    k_ref: int
    n_ref: int
    k_arm: int
    n_arm: int
    p: float
    p_holm: float

    @property
    def verdict(self) -> str:
        """supported / contradicted / inconclusive at family-wise alpha (D-281)."""
        if self.p_holm >= stats.ALPHA:
            return "inconclusive"
        ref, other = self.k_ref / self.n_ref, self.k_arm / self.n_arm
        return "supported" if ref > other else "contradicted"


def compare_panels(
    panels: Mapping[tuple, Mapping[str, Arm]], reading: str = PRIMARY
) -> list[Comparison]:
    """Every comparison of :data:`REFERENCE` with the other arms, Holm-corrected per stage."""
    raw = []
    for key, arms in panels.items():
        ref = arms.get(REFERENCE)
        if ref is None:
            continue
        for name, arm in arms.items():
            if name == REFERENCE:
                continue
            k_ref, k_arm = ref.count(reading), arm.count(reading)
            _, p = fisher_exact_test(k_ref, ref.n, k_arm, arm.n)
            raw.append((key, name, k_ref, ref.n, k_arm, arm.n, float(p)))
    out = []
    for stage in sorted({r[0][0] for r in raw}):
        family = [r for r in raw if r[0][0] == stage]
        corrected = stats.holm([r[-1] for r in family])
        out += [Comparison(*r, float(q)) for r, q in zip(family, corrected, strict=True)]
    return out


def return_interval(arm: Arm) -> tuple[tuple, tuple]:
    """``((mean, lo, hi), (iqm, lo, hi))`` of the final returns, stratified bootstrap."""
    scores = np.array([r.final_return for r in arm.runs])  # (R,)
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    mean = stats.stratified_bootstrap_ci(scores, stats.mean_of_tasks, rng)
    iqm = stats.stratified_bootstrap_ci(scores, stats.iqm, rng)
    return mean, iqm


# ------------------------------------------------------------------ writing
def _fmt_ci(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} [{float(lo):.2f}, {float(hi):.2f}]"


def panel_title(key: tuple) -> str:
    stage, env, beta = key
    return f"Stage {stage}: {env}, beta = {beta:g}"


READING_TITLES = {
    PRIMARY: "coordinated (primary: mean action, shared z)",
    "coord_zero_mean": "mean action, z = 0",
    "coord_shared_seed_sample": "sampled, shared z",
    "coord_zero_sample": "sampled, z = 0",
    POSTHOC: "modes earn >= 90% of the optimum (post hoc)",
}


def results_markdown(
    panels: Mapping, comparisons: Sequence[Comparison], posthoc: Sequence[Comparison] = ()
) -> str:
    """The tables of docs/coordination.md section 5 (Markdown): outcomes, then tests."""
    lines = ["# Coordination experiment: tables", ""]
    lines += [
        "Generated by `python -m vm3ac_ref.coordination_report` from the committed runs.",
        f"A reading counts a seed when at least {COORDINATED_SHARE:.0%} of its final",
        "evaluation's episodes are at a coordinated optimum (the post-hoc reading: when the",
        f"mode's return is at least {COORDINATED_SHARE:.0%} of the best optimum's); counts with",
        "95% Wilson intervals. The return is the sampled return under a shared latent over",
        "the last quarter of the run, mean and IQM with 95% stratified bootstrap intervals.",
        "Tests: VM3-AC (paper) against each arm, Fisher's exact test, Holm within a stage;",
        "the post-hoc reading is its own family.",
        "",
    ]
    tests = {}
    for family, comps in (("primary", comparisons), ("post hoc", posthoc)):
        for c in comps:
            tests.setdefault(c.panel, {}).setdefault(c.arm, {})[family] = c
    for key, arms in panels.items():
        lines += [f"## {panel_title(key)}", ""]
        head = ["arm", "n", *(READING_TITLES[r] for r in READINGS), "return mean", "return IQM"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for name, arm in arms.items():
            (m, mlo, mhi), (q, qlo, qhi) = return_interval(arm)
            cells = [name, str(arm.n), *(_fmt_ci(arm.count(r), arm.n) for r in READINGS)]
            cells += [f"{m:.3f} [{mlo:.3f}, {mhi:.3f}]", f"{q:.3f} [{qlo:.3f}, {qhi:.3f}]"]
            lines.append("| " + " | ".join(cells) + " |")
        lines += [
            "",
            "| vm3ac against | primary: p | Holm p | verdict | post hoc: p | Holm p | verdict |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, fams in tests.get(key, {}).items():
            cells = [name]
            for family in ("primary", "post hoc"):
                c = fams.get(family)
                cells += [f"{c.p:.3g}", f"{c.p_holm:.3g}", c.verdict] if c else ["", "", ""]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def write_runs_csv(runs: Sequence[RunOutcome], path: Path) -> None:
    """One row per run: arm, seed, the primary and secondary shares, return, joint action."""
    width = max(len(r.joint) for r in runs)
    header = ["env", "arm", "stage", "beta", "seed", "coordinated", *READINGS]
    header += ["final_return", *(f"joint_{j}" for j in range(width))]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for r in runs:
        stage, _, beta = panel_key(r)
        shares = [repr(r.shares[p]) for p in READINGS]
        joint = [repr(float(v)) for v in r.joint] + [""] * (width - len(r.joint))
        head = [r.env, r.arm, stage, beta, r.seed, int(r.coordinated)]
        writer.writerow([*head, *shares, repr(r.final_return), *joint])
    atomic_write_bytes(path, buf.getvalue().encode("utf-8"))


def write_report(roots: Sequence, out_dir, figures: bool = True) -> str:
    """Read every run under ``roots``, write the tables (and figures) to ``out_dir``."""
    runs, incomplete = [], []
    for path in find_runs(roots):
        try:
            runs.append(read_run(path))
        except IncompleteRun as e:
            incomplete.append(str(e))
    if not runs:
        raise ValueError(f"no run (config.json and evals.csv) under {list(map(str, roots))}")
    panels = group_arms(runs)
    comparisons = compare_panels(panels)
    posthoc = compare_panels(panels, POSTHOC)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    text = results_markdown(panels, comparisons, posthoc)
    if incomplete:
        text += "\n## Runs not complete (excluded)\n\n" + "\n".join(f"- {w}" for w in incomplete)
    (out / "results.md").write_text(text + "\n", encoding="utf-8")
    write_runs_csv(runs, out / "runs.csv")
    if figures:
        from vm3ac_ref.coordination_figures import draw_all

        draw_all(panels, out, panel_title, POSTHOC)
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m vm3ac_ref.coordination_report")
    parser.add_argument("roots", nargs="+", help="result roots of the coordination sweep")
    parser.add_argument("--out", required=True, help="directory of results.md and figures")
    parser.add_argument("--no-figures", action="store_true", help="tables only")
    args = parser.parse_args(argv)
    try:
        print(write_report(args.roots, args.out, figures=not args.no_figures))
    except ValueError as e:
        print(f"coordination_report: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
