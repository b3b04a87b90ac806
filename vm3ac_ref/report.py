"""``vm3ac report``: the replication protocol -- scores, intervals, corrected tests, labels.

Input: run directories, folders holding run directories (searched
recursively), or sweep files (their runs).  Only ``config.json`` and
``evals.csv`` of each run are read; columns of ``evals.csv`` the report does
not use are never parsed (a newer run may add its own).  Grouping, D-186:

- **Setting**: the environment with its constructor arguments and the
  evaluation protocol (episodes, ``exec_z``, ``eval_seed``, and the action
  when the configured one is reported).  One figure and one table each.
- **Arm** (variant): the algorithm, labelled with every configuration field
  whose value differs from that algorithm's default for the environment
  (``resolve_config(env, algo, training=True)``, D-175) unless all runs of
  the setting share it (the setting's fixed overrides).  The seed,
  ``total_steps``, ``checkpoint_every`` and ``blas_threads`` never make an arm.
- **Horizon**: a run is complete when ``evals.csv`` reaches its
  ``total_steps``; incomplete runs are listed and left out.  The complete
  runs of a setting are compared up to the last step they all reach.

The protocol (D-215; Agarwal et al. 2021, as ``rliable`` implements it):

- a run's **score** is the mean of its evaluations in the final fraction f
  of the horizon H (``--final-fraction``, default 0.25): the evaluations
  with ``(1 - f) H < step <= H`` (at least the last one);
- per arm: the number of runs n, the **mean** and the **interquartile
  mean** of the scores, each with a 95% percentile bootstrap interval
  (runs resampled within the setting, :mod:`vm3ac_ref.stats`, D-216);
- against the reference arm (``--reference``, default ``vm3ac``): the
  **probability of improvement** P(ref > arm) with its bootstrap interval
  (D-217), the difference in means, **Welch's p** and its **Holm-adjusted**
  value over the family of comparisons (every comparison of the report, or
  of each table with ``--holm-family setting``; D-218);
- with every table, the **smallest effect the seeds can detect**: Cohen's d
  of a two-sided two-sample t-test at alpha 0.05 with 80% power, and that d
  times the pooled standard deviation of each comparison (D-219);
- a **verdict label** per comparison and per table by the rule of
  ``docs/replication.md`` (D-220): "not tested at this budget" when no arm's
  interval of the mean lies above the better of the random and zero-action
  references (``--baselines``); otherwise "supported" / "contradicted" /
  "inconclusive" by the Holm-adjusted Welch test at alpha 0.05.

Returns are those of the evaluation column chosen by ``--action``; the unit
is the sum over an episode's steps of the mean reward over agents (D-92).
Every error names its file and is one line (exit 2 from the CLI; D-221).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np

from vm3ac_ref import stats
from vm3ac_ref.io import atomic_write_bytes
from vm3ac_ref.sweep_spec import load_spec

FINAL_FRACTION = "0.25"  # D-215: the last quarter of the steps
REFERENCE = "vm3ac"
BOOTSTRAP_SEED = 0  # D-216: every interval from a fresh generator of this seed
HOLM_FAMILIES = ("all", "setting")
CONFIG, EVALS = "config.json", "evals.csv"
# --action -> the evals.csv column of the mean return over evaluation episodes.
ACTION_COLUMNS = {
    "configured": "return_mean",
    "mean": "mean_action_return_mean",
    "sample": "sampled_return_mean",
}
# Fields that make a setting (compared only within one), as "section.field".
SETTING_FIELDS = ("train.env", "train.env_kwargs", "train.eval_episodes", "train.exec_z")
SETTING_FIELDS += ("train.eval_seed",)
# Fields that never make a variant: a run's identity or bookkeeping.
IGNORED_FIELDS = ("algo.algo", "train.seed", "train.total_steps", "train.checkpoint_every")
IGNORED_FIELDS += ("train.blas_threads",)
NOT_TESTED = "not tested at this budget"
SUPPORTED, CONTRADICTED, INCONCLUSIVE = "supported", "contradicted", "inconclusive"


# ------------------------------------------------------------------ the score of a run
def parse_fraction(value) -> Fraction:
    """``--final-fraction``: a number in (0, 1] read exactly ("0.25", "1/4"; a float as written)."""
    try:
        f = (
            value
            if isinstance(value, Fraction)
            else Fraction(value if isinstance(value, str) else repr(float(value)))
        )
    except (ValueError, TypeError, ZeroDivisionError):
        raise ValueError(f"--final-fraction: expected a number in (0, 1], got {value!r}") from None
    if not 0 < f <= 1:
        raise ValueError(f"--final-fraction: expected a number in (0, 1], got {value!r}")
    return f


def run_score(
    steps: np.ndarray, returns: np.ndarray, horizon: int, fraction: Fraction
) -> tuple[float, int]:
    """``(score, k)``: the mean return of the k evaluations in the final fraction of the run.

    The window is ``(1 - f) H < step <= H`` for the horizon ``H`` and the
    fraction ``f`` (exact rational arithmetic: ``step * den > H * (den -
    num)``); if it holds no evaluation, the last one with ``0 < step <= H``
    (step 0 is the untrained policy and never scores).  ``steps (E,)``
    integer, ``returns (E,)``.
    """
    upto = (steps > 0) & (steps <= horizon)  # (E,)
    if not upto.any():
        raise ValueError(f"run_score: no evaluation in (0, {horizon}]")
    num, den = fraction.numerator, fraction.denominator
    late = (steps.astype(object) * den > horizon * (den - num)).astype(bool)  # exact ints, (E,)
    window = upto & late  # (E,)
    if not window.any():
        window = np.zeros_like(upto)
        window[np.flatnonzero(upto)[-1]] = True
    return float(returns[window].mean()), int(window.sum())


# ------------------------------------------------------------------ reading runs
@dataclass(frozen=True)
class RunRecord:
    """One run: its directory, flattened configuration and evaluation curve."""

    path: Path
    algo: str
    seed: int
    total_steps: int
    fields: dict
    steps: np.ndarray
    returns: np.ndarray

    @property
    def complete(self) -> bool:
        """Whether ``evals.csv`` reaches ``total_steps``."""
        return bool(self.steps.size) and int(self.steps[-1]) >= self.total_steps


def _hashable(value):
    """JSON values as hashable, comparable Python values (lists -> tuples, dicts sorted)."""
    if isinstance(value, list | tuple):
        return tuple(_hashable(v) for v in value)
    if isinstance(value, dict):
        return tuple(sorted((k, _hashable(v)) for k, v in value.items()))
    return value


def flatten(config: Mapping) -> dict:
    """``{"algo": {...}, "train": {...}}`` -> ``{"algo.beta": 0.1, "train.env": "cn3", ...}``."""
    return {
        f"{section}.{k}": _hashable(v)
        for section in ("algo", "train")
        for k, v in config.get(section, {}).items()
    }


def _text(path: Path) -> str:
    """The UTF-8 text of ``path``; an error naming it otherwise."""
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text (byte {e.start})") from None


def read_config(path: Path) -> dict:
    """``config.json`` of a run, checked for what the report reads (D-221)."""
    try:
        doc = json.loads(_text(path))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e.msg}, line {e.lineno})") from None
    if not isinstance(doc, dict) or not all(
        isinstance(doc.get(s), dict) for s in ("algo", "train")
    ):
        raise ValueError(f"{path}: expected a run's config with objects 'algo' and 'train'")
    want = {"algo.algo": str, "train.env": str, "train.seed": int, "train.total_steps": int}
    for key, kind in want.items():
        section, name = key.split(".")
        v = doc[section].get(name)
        if not isinstance(v, kind) or isinstance(v, bool):
            raise ValueError(f"{path}: expected {key} to be {kind.__name__}, got {v!r}")
    return doc


def _number(text: str, where: str, column: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{where}: column {column}: expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{where}: column {column} is {text} (non-finite values are refused)")
    return v


def read_evals(run_dir: Path, column: str) -> tuple[np.ndarray, np.ndarray]:
    """``steps (E,) int64, returns (E,)``: two columns of a run's ``evals.csv`` (D-221).

    Every row must have the header's number of fields; only ``step`` and
    ``column`` are parsed (other columns, known or not, are never read), and
    they must be finite numbers; steps are increasing integers.
    """
    path = run_dir / EVALS
    rows = list(csv.reader(io.StringIO(_text(path), newline="")))
    if not rows:
        raise ValueError(f"{path}: empty (expected a header line)")
    header = rows[0]
    if column not in header or "step" not in header:
        old = (
            " -- a run from before D-173 reports only return_mean"
            if column != "return_mean"
            else ""
        )
        raise ValueError(f"{path}: expected columns step and {column}, got {header}{old}")
    i_step, i_ret = header.index("step"), header.index(column)
    steps, returns = [], []
    for n, row in enumerate(rows[1:], 2):
        if not row:
            continue
        where = f"run {run_dir}: {EVALS} line {n}"
        if len(row) != len(header):
            raise ValueError(f"{where}: {len(row)} fields, the header has {len(header)}")
        step = _number(row[i_step], where, "step")
        if step != int(step) or (steps and step <= steps[-1]) or step < 0:
            raise ValueError(f"{where}: step {row[i_step]} (expected increasing integers >= 0)")
        steps.append(step)
        returns.append(_number(row[i_ret], where, column))
    return np.array(steps, dtype=np.int64), np.array(returns, dtype=np.float64)  # (E,), (E,)


def read_record(run_dir, action: str = "configured") -> RunRecord:
    """The :class:`RunRecord` of ``run_dir`` (its ``config.json`` and ``evals.csv`` only)."""
    d = Path(run_dir)
    if not (d / CONFIG).is_file() or not (d / EVALS).is_file():
        raise ValueError(f"{d}: expected a run directory with {CONFIG} and {EVALS}")
    config = read_config(d / CONFIG)
    steps, returns = read_evals(d, ACTION_COLUMNS[action])
    t = config["train"]
    return RunRecord(
        d, config["algo"]["algo"], t["seed"], t["total_steps"], flatten(config), steps, returns
    )


def find_runs(inputs: Iterable) -> list[Path]:
    """Run directories from run directories, folders of them and sweep files, in order."""
    found: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.suffix == ".toml" and p.is_file():
            dirs = [r.out for r in load_spec(p).runs]
        elif (p / CONFIG).is_file():
            dirs = [p]
        elif p.is_dir():
            dirs = sorted(c.parent for c in p.rglob(CONFIG))
        else:
            raise ValueError(f"{p}: expected a run directory, a folder of runs or a sweep .toml")
        found += [d for d in dirs if (d / CONFIG).is_file() and (d / EVALS).is_file()]
    return list(dict.fromkeys(found))


def _defaults(env: str, algo: str) -> dict:
    """The flattened default configuration of ``algo`` on ``env`` (empty if unknown here)."""
    from vm3ac_ref.algorithms import resolve_config

    try:
        return flatten(resolve_config(env, algo, {}, training=True).to_dict())  # D-175
    except ValueError:
        return {}


# ------------------------------------------------------------------ settings and arms
@dataclass
class Variant:
    """The runs of one arm in a setting, their scores and the arm's statistics."""

    label: str
    algo: str
    runs: list[RunRecord] = field(default_factory=list)
    scores: list[float] = field(default_factory=list)
    windows: list[int] = field(default_factory=list)
    mean: tuple = (math.nan, math.nan, math.nan)  # (point, lo, hi)
    iqm: tuple = (math.nan, math.nan, math.nan)


@dataclass
class Comparison:
    """The reference arm against one other arm of a setting (D-217..D-220)."""

    arm: Variant
    diff: float  # mean(reference) - mean(arm)
    poi: tuple  # P(reference > arm): (point, lo, hi)
    p: float  # Welch, two-sided
    d_min: float  # smallest detectable Cohen's d (nan below 3 runs in all)
    diff_min: float  # d_min times the pooled standard deviation
    p_holm: float = math.nan
    label: str = ""


@dataclass
class Setting:
    """Runs compared with one another: one figure and one table."""

    key: tuple
    title: str
    fixed: dict
    variants: list[Variant]
    horizon: int
    incomplete: list[RunRecord]
    reference: Variant | None = None
    comparisons: list[Comparison] = field(default_factory=list)
    references: dict = field(default_factory=dict)  # scripted policy -> return_mean
    label: str = ""


def _setting_key(rec: RunRecord, action: str) -> tuple:
    key = tuple(rec.fields.get(f) for f in SETTING_FIELDS)
    return key + ((rec.fields.get("train.eval_action"),) if action == "configured" else ())


def _format_value(v) -> str:
    if isinstance(v, tuple):
        if v and all(isinstance(x, tuple) and len(x) == 2 for x in v):
            return ",".join(f"{k}={_format_value(x)}" for k, x in v)
        return ",".join(_format_value(x) for x in v)
    return str(v)


def _title(rec: RunRecord, action: str) -> str:
    f = rec.fields
    env = f["train.env"] + "".join(
        f" {k}={_format_value(v)}" for k, v in f.get("train.env_kwargs", ())
    )
    what = f.get("train.eval_action") if action == "configured" else action
    return (
        f"{env} (evaluation: {f.get('train.eval_episodes')} episodes, {what} action, "
        f"exec_z={f.get('train.exec_z')}, eval_seed={f.get('train.eval_seed', 'n/a')})"
    )


def _differences(rec: RunRecord, defaults: dict) -> dict:
    skip = set(SETTING_FIELDS) | set(IGNORED_FIELDS) | {"train.eval_action"}
    return {
        k: v for k, v in rec.fields.items() if k not in skip and defaults and defaults.get(k) != v
    }


def _variants(complete: Sequence[RunRecord]) -> tuple[dict, list[Variant]]:
    """The setting's fixed overrides and its arms, labelled by what differs (D-186)."""
    diffs = [_differences(r, _defaults(r.fields["train.env"], r.algo)) for r in complete]
    fixed = dict(set.intersection(*(set(d.items()) for d in diffs))) if diffs else {}
    variants: dict[str, Variant] = {}
    for rec, d in zip(complete, diffs, strict=True):
        own = sorted((k.split(".", 1)[1], v) for k, v in d.items() if k not in fixed)
        label = rec.algo + "".join(f" {k}={_format_value(v)}" for k, v in own)
        variants.setdefault(label, Variant(label, rec.algo)).runs.append(rec)
    ordered = sorted(variants.values(), key=lambda v: (_algo_rank(v.algo), v.label))
    return {k.split(".", 1)[1]: v for k, v in sorted(fixed.items())}, ordered


def build_settings(
    records: Sequence[RunRecord], action: str = "configured", fraction=FINAL_FRACTION
) -> list[Setting]:
    """Group runs into settings and arms (module docstring); each run's score."""
    fraction = parse_fraction(fraction)
    groups: dict[tuple, list[RunRecord]] = {}
    for rec in records:
        groups.setdefault(_setting_key(rec, action), []).append(rec)
    settings = []
    for key, recs in groups.items():
        complete = [r for r in recs if r.complete]
        fixed, variants = _variants(complete)
        horizon = min((int(r.steps[-1]) for r in complete), default=0)
        for v in variants:
            for rec in v.runs:
                score, k = run_score(rec.steps, rec.returns, horizon, fraction)
                v.scores.append(score)
                v.windows.append(k)
        incomplete = [r for r in recs if not r.complete]
        settings.append(Setting(key, _title(recs[0], action), fixed, variants, horizon, incomplete))
    return settings


def _algo_rank(algo: str) -> int:
    from vm3ac_ref.algorithms import ALGOS

    return ALGOS.index(algo) if algo in ALGOS else len(ALGOS)


# ------------------------------------------------------------------ statistics of a setting
def _rng() -> np.random.Generator:
    return np.random.default_rng(BOOTSTRAP_SEED)  # D-216


def arm_statistics(v: Variant, reps: int = stats.DEFAULT_REPS) -> None:
    """The arm's mean and IQM of its scores, each with its 95% bootstrap interval."""
    s = np.asarray(v.scores)[:, None]  # (R, 1): one task
    v.mean = stats.stratified_bootstrap_ci(s, stats.mean_of_tasks, _rng(), reps)
    v.iqm = stats.stratified_bootstrap_ci(s, stats.iqm, _rng(), reps)


def compare(ref: Variant, arm: Variant, reps: int = stats.DEFAULT_REPS) -> Comparison:
    """The reference against ``arm``: difference, P(ref > arm), Welch p, detectable effect."""
    a, b = np.asarray(ref.scores), np.asarray(arm.scores)  # (n_a,), (n_b,)
    poi = stats.poi_bootstrap_ci(a[:, None], b[:, None], _rng(), reps)
    _, _, p = stats.welch_test(a, b)
    d_min = diff_min = math.nan
    if a.size + b.size >= 3:
        d_min = stats.detectable_effect(a.size, b.size)
        ss = ((a - a.mean()) ** 2).sum() + ((b - b.mean()) ** 2).sum()
        diff_min = d_min * math.sqrt(ss / (a.size + b.size - 2))  # pooled sd (D-219)
    return Comparison(arm, float(a.mean() - b.mean()), poi, p, d_min, diff_min)


def learned(setting: Setting) -> bool | None:
    """Whether some arm's 95% interval of the mean lies above max(random, zero) (D-220).

    None when the random or the zero-action reference of the setting is unknown.
    """
    refs = setting.references
    if "random" not in refs or "zero" not in refs:
        return None
    better = max(refs["random"], refs["zero"])
    return any(v.mean[1] > better for v in setting.variants)


def label_comparison(c: Comparison, alpha: float = stats.ALPHA) -> str:
    """The claim "reference > arm": by the sign and the Holm-adjusted Welch p (D-220)."""
    if not math.isfinite(c.p_holm) or c.p_holm >= alpha:
        return INCONCLUSIVE
    return SUPPORTED if c.diff > 0 else CONTRADICTED


def label_setting(setting: Setting) -> str:
    """The table's verdict (D-220): not tested / contradicted / supported / inconclusive."""
    tested = learned(setting)
    if tested is None:
        return "no label (no random and zero-action references for this environment)"
    if not tested:
        return NOT_TESTED
    if not setting.comparisons:
        return f"no label (no arm {REFERENCE!r} to compare against)"
    labels = {c.label for c in setting.comparisons}
    if CONTRADICTED in labels:
        return CONTRADICTED
    return SUPPORTED if labels == {SUPPORTED} else INCONCLUSIVE


def analyse(settings: Sequence[Setting], reference: str = REFERENCE, family: str = "all") -> None:
    """Every arm's statistics, every comparison, Holm over the family, every label."""
    if family not in HOLM_FAMILIES:
        raise ValueError(f"--holm-family: expected one of {HOLM_FAMILIES}, got {family!r}")
    for s in settings:
        for v in s.variants:
            arm_statistics(v)
        s.reference = next((v for v in s.variants if v.label == reference), None)
        others = [v for v in s.variants if v is not s.reference]
        s.comparisons = [compare(s.reference, v) for v in others] if s.reference else []
    groups = [[c for s in settings for c in s.comparisons]]
    if family == "setting":
        groups = [s.comparisons for s in settings]
    for group in groups:  # D-218
        for c, q in zip(group, stats.holm([c.p for c in group]), strict=True):
            c.p_holm = float(q)
    for s in settings:
        tested = learned(s)
        for c in s.comparisons:
            c.label = {True: label_comparison(c), False: NOT_TESTED, None: "no label"}[tested]
        s.label = label_setting(s)


# ------------------------------------------------------------------ baselines
def read_baselines(path) -> list[dict]:
    """JSON lines of ``vm3ac baseline``: each with env, policy, and a finite return_mean (D-221)."""
    path = Path(path)
    rows = []
    for n, line in enumerate(_text(path).splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}:{n}: not valid JSON ({e.msg})") from None
        if not isinstance(row, dict) or not {"env", "policy", "return_mean"} <= set(row):
            got = sorted(row) if isinstance(row, dict) else type(row).__name__
            raise ValueError(f"{path}:{n}: expected a vm3ac baseline record, got {got}")
        r = row["return_mean"]
        if isinstance(r, bool) or not isinstance(r, int | float) or not math.isfinite(r):
            raise ValueError(f"{path}:{n}: expected return_mean to be a finite number, got {r!r}")
        if not isinstance(row.get("env_kwargs", {}), dict):
            raise ValueError(f"{path}:{n}: expected env_kwargs to be an object")
        rows.append(row)
    return rows


def _baselines_for(setting: Setting, baselines: Sequence[dict]) -> list[dict]:
    env = setting.variants[0].runs[0].fields if setting.variants else {}
    name, kwargs = env.get("train.env"), dict(env.get("train.env_kwargs", ()))
    return [b for b in baselines if b["env"] == name and b.get("env_kwargs", {}) == kwargs]


# ------------------------------------------------------------------ output
def _num(x: float, digits: int = 2) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _p(p: float) -> str:
    if not math.isfinite(p):
        return "n/a"
    return f"{p:.3g}" if p >= 1e-4 else f"{p:.1e}"


def _ci(t: tuple, digits: int = 2) -> str:
    return f"{_num(t[0], digits)} [{_num(t[1], digits)}, {_num(t[2], digits)}]"


TABLE_HEAD = (
    "| arm | n | mean [95% CI] | IQM [95% CI] | P(ref > arm) [95% CI] | ref - arm "
    "| detectable diff. | Welch p | Holm p | verdict |"
)


def setting_table(setting: Setting, baselines: Sequence[dict] = ()) -> str:
    """The Markdown table of one setting (module docstring); needs :func:`analyse` first."""
    lines = [TABLE_HEAD, "|---|---:|---|---|---|---:|---:|---:|---:|---|"]
    by_arm = {id(c.arm): c for c in setting.comparisons}
    for v in setting.variants:
        c = by_arm.get(id(v))
        name = f"{v.label} (reference)" if v is setting.reference else v.label
        cells = [name, str(len(v.scores)), _ci(v.mean), _ci(v.iqm)]
        if c is None:
            cells += ["", "", "", "", "", ""]
        else:
            cells += [_ci(c.poi), f"{c.diff:+.2f}", _num(c.diff_min), _p(c.p), _p(c.p_holm)]
            cells += [c.label]
        lines.append("| " + " | ".join(cells) + " |")
    for b in baselines:
        n = b.get("episodes", "?")
        lines.append(
            f"| scripted: {b['policy']} | ({n} episodes) | {_num(b['return_mean'])} | | | | | | | |"
        )
    return "\n".join(lines)


def _protocol_text(setting: Setting, fraction: Fraction, family: str) -> str:
    windows = "/".join(map(str, sorted({k for v in setting.variants for k in v.windows})))
    fam = "all comparisons of this report" if family == "all" else "the comparisons of this table"
    ref = setting.reference.label if setting.reference else "none in this setting"
    return (
        f"Score of a run: the mean of its {windows} evaluation(s) in the last {float(fraction):g} "
        f"of the steps up to step {setting.horizon}. Per arm: mean and interquartile mean (IQM) "
        "of the scores with 95% percentile bootstrap intervals (runs resampled, "
        f"{stats.DEFAULT_REPS} replicates). Against the reference arm ({ref}): "
        "the probability of improvement P(ref > arm) + 0.5 P(ref = arm) with its bootstrap "
        "interval, the difference in means, Welch's two-sided p and its Holm-adjusted value "
        f"over {fam}; verdicts at alpha = {stats.ALPHA} by the rule of docs/replication.md. "
        "A return is the sum over an episode's steps of the mean reward over agents (D-92)."
    )


def _power_text(setting: Setting) -> str:
    pairs = sorted(
        {(len(setting.reference.scores), len(c.arm.scores)) for c in setting.comparisons}
    )
    parts = [
        f"d = {_num(stats.detectable_effect(a, b))} for {a} vs {b} runs"
        for a, b in pairs
        if a + b >= 3
    ]
    return (
        "Smallest effect the seeds can detect (two-sided two-sample t-test, alpha = "
        f"{stats.ALPHA}, power = {stats.POWER}): {'; '.join(parts) or 'none (too few runs)'} "
        "(Cohen's d; the column 'detectable diff.' is d times the pooled standard deviation "
        "of the two arms' scores)."
    )


def _verdict_text(setting: Setting) -> str:
    refs = setting.references
    if "random" not in refs or "zero" not in refs:
        return f"**Verdict: {setting.label}.**"
    better = max(("random", "zero"), key=lambda k: refs[k])
    above = [v.label for v in setting.variants if v.mean[1] > refs[better]]
    why = (
        f"arms whose interval of the mean lies above the better of the random and zero-action "
        f"references ({better}, {_num(refs[better])}): {', '.join(above) or 'none'}"
    )
    return f"**Verdict: {setting.label}** ({why})."


def setting_section(
    setting: Setting,
    figure: str | None,
    baselines: Sequence[dict],
    fraction: Fraction = Fraction(FINAL_FRACTION),
    family: str = "all",
) -> str:
    """The Markdown of one setting: title, protocol, table, power, verdict, figure, gaps."""
    out = [f"## {setting.title}", ""]
    if setting.fixed:
        fixed = ", ".join(f"{k}={_format_value(v)}" for k, v in setting.fixed.items())
        out += [f"Fixed overrides (every run): {fixed}.", ""]
    out += [_protocol_text(setting, fraction, family), "", setting_table(setting, baselines), ""]
    if setting.comparisons:
        out += [_power_text(setting), ""]
    out += [_verdict_text(setting), ""]
    if figure:
        out += [f"![{setting.title}]({figure})", ""]
    if setting.incomplete:
        listed = ", ".join(
            f"{r.path} ({int(r.steps[-1]) if r.steps.size else 0}/{r.total_steps})"
            for r in setting.incomplete
        )
        out += [f"Incomplete, left out: {listed}.", ""]
    return "\n".join(out)


def draw_setting(
    setting: Setting, out_png: Path, baselines: Sequence[dict], fraction: Fraction
) -> None:
    """Every arm's mean curve and 95% t-band over seeds (D-99), the score window shaded."""
    from vm3ac_ref.plot import _pyplot, t_band

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for v in setting.variants:
        common = v.runs[0].steps
        for rec in v.runs[1:]:
            common = np.intersect1d(common, rec.steps)  # (E,)
        common = common[common <= setting.horizon]
        table = np.stack([r.returns[np.searchsorted(r.steps, common)] for r in v.runs])  # (R, E)
        mean, lo, hi = t_band(table)
        (line,) = ax.plot(common, mean, label=f"{v.label} (n={len(v.runs)})")
        ax.fill_between(common, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
    ax.axvspan(float(1 - fraction) * setting.horizon, setting.horizon, color="gray", alpha=0.08)
    for b in baselines:
        ax.axhline(b["return_mean"], linestyle="--", linewidth=1, color="gray")
        ax.annotate(f"scripted {b['policy']}", (0, b["return_mean"]), fontsize=7, color="gray")
    ax.set_xlabel("environment steps (shaded: the window of the score)")
    ax.set_ylabel("evaluation return (sum over steps of the mean over agents)")
    ax.set_title(setting.title, fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=120)
    plt.close(fig)
    atomic_write_bytes(out_png, png.getvalue())


def _slug(setting: Setting, used: set[str]) -> str:
    f = setting.variants[0].runs[0].fields if setting.variants else {}
    base = "".join(c if c.isalnum() or c in "-_" else "_" for c in str(f.get("train.env", "runs")))
    for k, v in f.get("train.env_kwargs", ()):
        base += f"-{k}={_format_value(v)}".replace("/", "_")
    name, i = base, 1
    while name in used:
        i += 1
        name = f"{base}-{i}"
    used.add(name)
    return name


@dataclass(frozen=True)
class ReportOptions:
    """What ``vm3ac report`` computes: the flags of its command line."""

    action: str = "configured"
    baselines: str | None = None
    figures: bool = True
    final_fraction: str = FINAL_FRACTION
    reference: str = REFERENCE
    holm_family: str = "all"


def write_report(inputs: Sequence, out_dir, options: ReportOptions = ReportOptions()):
    """``report.md``, ``final_returns.csv``, ``comparisons.csv`` and a PNG per setting."""
    if options.action not in ACTION_COLUMNS:
        raise ValueError(
            f"--action: expected one of {tuple(ACTION_COLUMNS)}, got {options.action!r}"
        )
    fraction = parse_fraction(options.final_fraction)
    if options.figures:
        from vm3ac_ref.plot import _pyplot

        _pyplot()  # fail now, with the install hint, rather than after the tables
    baselines = read_baselines(options.baselines) if options.baselines else []
    dirs = find_runs(inputs)
    if not dirs:
        raise ValueError(f"report: no run directory (config.json and evals.csv) in {list(inputs)}")
    settings = build_settings(
        [read_record(d, options.action) for d in dirs], options.action, fraction
    )
    for s in settings:
        s.references = {b["policy"]: float(b["return_mean"]) for b in _baselines_for(s, baselines)}
    analyse(settings, options.reference, options.holm_family)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    used: set[str] = set()
    sections = ["# Results", ""]
    for s in settings:
        mine = _baselines_for(s, baselines)
        figure = None
        if options.figures and s.variants:
            figure = f"{_slug(s, used)}.png"
            draw_setting(s, out / figure, mine, fraction)
        sections.append(setting_section(s, figure, mine, fraction, options.holm_family))
    atomic_write_bytes(out / "report.md", "\n".join(sections).encode("utf-8"))
    _write_csv(out / "final_returns.csv", *_score_rows(settings))
    _write_csv(out / "comparisons.csv", *_comparison_rows(settings))
    return settings


def _score_rows(settings: Sequence[Setting]) -> tuple[list[str], list[list]]:
    head = ["setting", "variant", "seed", "score", "evaluations", "run"]
    rows = [
        [s.title, v.label, r.seed, repr(float(x)), k, str(r.path)]
        for s in settings
        for v in s.variants
        for r, x, k in zip(v.runs, v.scores, v.windows, strict=True)
    ]
    return head, rows


def _comparison_rows(settings: Sequence[Setting]) -> tuple[list[str], list[list]]:
    head = ["setting", "reference", "arm", "n_reference", "n_arm", "difference", "poi"]
    head += ["poi_lo", "poi_hi", "welch_p", "holm_p", "detectable_d", "detectable_diff"]
    head += ["label", "setting_label"]
    rows = [
        [s.title, s.reference.label, c.arm.label, len(s.reference.scores), len(c.arm.scores)]
        + [repr(x) for x in (c.diff, *c.poi, c.p, c.p_holm, c.d_min, c.diff_min)]
        + [c.label, s.label]
        for s in settings
        for c in s.comparisons
    ]
    return head, rows


def _write_csv(path: Path, head: list[str], rows: list[list]) -> None:
    text = io.StringIO()
    w = csv.writer(text, lineterminator="\n")
    w.writerow(head)
    w.writerows(rows)
    atomic_write_bytes(path, text.getvalue().encode("utf-8"))


# ------------------------------------------------------------------ the CLI
def add_subparser(sub) -> None:
    """``vm3ac report RUNS_OR_SWEEPS... --out DIR [options]`` (module docstring)."""
    r = sub.add_parser("report", help="scores, bootstrap intervals, Holm-corrected tests, labels")
    r.add_argument("inputs", nargs="+", help="run directories, folders of runs, sweep .toml files")
    r.add_argument("--out", required=True, help="directory for report.md and the figures")
    r.add_argument(
        "--action",
        choices=tuple(ACTION_COLUMNS),
        default="configured",
        help="which evaluation return: the run's eval_action (default), mean or sampled action",
    )
    r.add_argument("--baselines", help="JSON lines from vm3ac baseline, added per environment")
    r.add_argument("--no-figures", action="store_true", dest="no_figures", help="tables only")
    r.add_argument(
        "--final-fraction",
        default=FINAL_FRACTION,
        dest="final_fraction",
        help="a run's score is the mean of its evaluations in this last fraction of the steps "
        "(default 0.25)",
    )
    r.add_argument("--reference", default=REFERENCE, help="the arm compared with every other")
    r.add_argument(
        "--holm-family",
        choices=HOLM_FAMILIES,
        default="all",
        dest="holm_family",
        help="Holm over all comparisons of the report (default: one report per figure) "
        "or over each table's",
    )


def cmd_report(args: argparse.Namespace) -> int:
    """``vm3ac report``: 0 on success, 2 with a message when matplotlib is missing."""
    options = ReportOptions(
        args.action, args.baselines, not args.no_figures, args.final_fraction,
        args.reference, args.holm_family,
    )  # fmt: skip
    try:
        settings = write_report(args.inputs, args.out, options)
    except ImportError as e:
        print(f"vm3ac report: error: {e}", file=sys.stderr)
        return 2
    n = sum(len(v.runs) for s in settings for v in s.variants)
    print(f"vm3ac report: {len(settings)} setting(s), {n} complete run(s) -> {args.out}")
    return 0
