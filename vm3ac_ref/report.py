"""``vm3ac report``: learning curves and final-return tables with confidence intervals.

Input: run directories, folders holding run directories (searched
recursively), or sweep files (their runs).  Only ``config.json`` and
``evals.csv`` of each run are read.  Engineering decision D-186:

- **Setting**: the environment with its constructor arguments and the
  evaluation protocol (episodes, ``exec_z``, ``eval_seed``, and the action
  when the configured one is reported).  One figure and one table each.
- **Variant**: the algorithm, labelled with every configuration field whose
  value differs from that algorithm's default for the environment
  (``resolve_config(env, algo, training=True)``, D-175) unless all runs of the setting share it;
  shared differences are the setting's fixed overrides, printed above its
  table.  The seed, ``total_steps``, ``checkpoint_every`` and
  ``blas_threads`` never make a variant.
- **Horizon**: a run is complete when ``evals.csv`` reaches its
  ``total_steps``; incomplete runs are listed and left out.  The complete
  runs of a setting are compared up to the last step they all reach.
- **Final-window return** of a run: the mean of the last 10% of its
  evaluations after step 0 up to the horizon (at least one, rounded up).
  Per variant: the mean over seeds and its two-sided 95% Student-t interval,
  ``mean +- t_{0.975, n-1} s / sqrt(n)`` (ddof = 1; none for one seed), and
  against VM3-AC (the variant ``vm3ac`` without labels) the difference in
  means and the p-value of Welch's unequal-variance t-test
  (``scipy.stats.ttest_ind(equal_var=False)``).
- **Curves**: per variant the mean over seeds and its 95% t-band at every
  evaluation step its runs share (:func:`vm3ac_ref.plot.t_band`, D-99).

Returns are those of the evaluation column chosen by ``--action``:
``configured`` (``return_mean``, the run's ``eval_action``), ``mean`` or
``sample`` (the mean-action and sampled-action columns, D-173); the unit is
the sum over an episode's steps of the mean reward over agents (D-92).
Scripted reference returns (``vm3ac baseline`` output, ``--baselines``) are
added to the table and the figure of their environment.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vm3ac_ref.io import atomic_write_bytes, read_csv, read_json
from vm3ac_ref.sweep_spec import load_spec

CONFIDENCE = 0.95
FINAL_FRACTION = 0.1
REFERENCE = "vm3ac"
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


# ------------------------------------------------------------------ statistics
def t_interval(values: Sequence[float], confidence: float = CONFIDENCE):
    """``(mean, lo, hi)`` of ``values (n,)``: ``mean +- t_{(1+c)/2, n-1} s / sqrt(n)``.

    ``s`` is the sample standard deviation (ddof = 1).  With n = 1 the
    interval is undefined: ``lo = hi = nan``.
    """
    from scipy import stats  # here: importing scipy.stats costs every CLI start a second

    v = np.asarray(values, dtype=np.float64)  # (n,)
    if v.ndim != 1 or v.size < 1:
        raise ValueError(f"values: expected shape (n,) with n >= 1, got {v.shape}")
    mean = float(v.mean())
    if v.size == 1:
        return mean, math.nan, math.nan
    half = stats.t.ppf(0.5 + confidence / 2, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size)
    return mean, mean - float(half), mean + float(half)


def welch(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """``(mean(a) - mean(b), p)``: p of Welch's two-sided t-test (unequal variances).

    ``p`` is nan when either sample has fewer than 2 values or both have zero variance.
    """
    from scipy import stats

    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)  # (n_a,), (n_b,)
    diff = float(a.mean() - b.mean())
    if a.size < 2 or b.size < 2 or (np.ptp(a) == 0 and np.ptp(b) == 0):
        return diff, math.nan
    return diff, float(stats.ttest_ind(a, b, equal_var=False).pvalue)


def final_window(steps: np.ndarray, returns: np.ndarray, horizon: int) -> tuple[float, int]:
    """``(mean, k)``: the mean return of the last ``k = ceil(10% of E)`` evaluations.

    ``E`` counts the evaluations with ``0 < step <= horizon`` (step 0 is the
    untrained policy and is not part of the window's base); ``k >= 1``.
    """
    keep = (steps > 0) & (steps <= horizon)  # (E,)
    r = returns[keep]
    if r.size == 0:
        raise ValueError(f"final_window: no evaluation in (0, {horizon}]")
    k = max(1, math.ceil(FINAL_FRACTION * r.size - 1e-9))
    return float(r[-k:].mean()), k


# ------------------------------------------------------------------ runs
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


def read_record(run_dir, action: str = "configured") -> RunRecord:
    """The :class:`RunRecord` of ``run_dir`` (its ``config.json`` and ``evals.csv`` only)."""
    d = Path(run_dir)
    if not (d / CONFIG).is_file() or not (d / EVALS).is_file():
        raise ValueError(f"{d}: expected a run directory with {CONFIG} and {EVALS}")
    config = read_json(d / CONFIG)
    header, values = read_csv(d / EVALS)  # (E, C)
    column = ACTION_COLUMNS[action]
    if column not in header or "step" not in header:
        raise ValueError(
            f"{d / EVALS}: no column {column!r} (--action {action}); columns {header}"
            + (
                " -- a run from before D-173 reports only return_mean"
                if action != "configured"
                else ""
            )
        )
    t = config["train"]
    return RunRecord(
        d, config["algo"]["algo"], int(t["seed"]), int(t["total_steps"]), flatten(config),
        values[:, header.index("step")].astype(np.int64), values[:, header.index(column)],
    )  # fmt: skip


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


# ------------------------------------------------------------------ settings
@dataclass
class Variant:
    """The runs of one algorithm/variant in a setting, and their final-window returns."""

    label: str
    algo: str
    runs: list[RunRecord] = field(default_factory=list)
    finals: list[float] = field(default_factory=list)
    window: int = 0


@dataclass
class Setting:
    """Runs compared with one another: one figure and one table."""

    key: tuple
    title: str
    fixed: dict
    variants: list[Variant]
    horizon: int
    incomplete: list[RunRecord]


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


def build_settings(records: Sequence[RunRecord], action: str = "configured") -> list[Setting]:
    """Group runs into settings and variants (module docstring); final-window returns."""
    groups: dict[tuple, list[RunRecord]] = {}
    for rec in records:
        groups.setdefault(_setting_key(rec, action), []).append(rec)
    settings = []
    for key, recs in groups.items():
        complete = [r for r in recs if r.complete]
        incomplete = [r for r in recs if not r.complete]
        diffs = [_differences(r, _defaults(r.fields["train.env"], r.algo)) for r in complete]
        fixed = dict(set.intersection(*(set(d.items()) for d in diffs))) if diffs else {}
        variants: dict[str, Variant] = {}
        for rec, d in zip(complete, diffs, strict=True):
            own = sorted((k.split(".", 1)[1], v) for k, v in d.items() if k not in fixed)
            label = rec.algo + "".join(f" {k}={_format_value(v)}" for k, v in own)
            variants.setdefault(label, Variant(label, rec.algo)).runs.append(rec)
        horizon = min((int(r.steps[-1]) for r in complete), default=0)
        for v in variants.values():
            for rec in v.runs:
                value, v.window = final_window(rec.steps, rec.returns, horizon)
                v.finals.append(value)
        ordered = sorted(variants.values(), key=lambda v: (_algo_rank(v.algo), v.label))
        fixed_named = {k.split(".", 1)[1]: v for k, v in sorted(fixed.items())}
        settings.append(
            Setting(key, _title(recs[0], action), fixed_named, ordered, horizon, incomplete)
        )
    return settings


def _algo_rank(algo: str) -> int:
    from vm3ac_ref.algorithms import ALGOS

    return ALGOS.index(algo) if algo in ALGOS else len(ALGOS)


# ------------------------------------------------------------------ baselines
def read_baselines(path) -> list[dict]:
    """JSON lines of ``vm3ac baseline``: each with env, policy, episodes, return_mean."""
    rows = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        row = json.loads(line)
        if not {"env", "policy", "return_mean"} <= set(row):
            raise ValueError(f"{path}:{n}: expected a vm3ac baseline record, got {sorted(row)}")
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


def setting_table(setting: Setting, baselines: Sequence[dict] = ()) -> str:
    """The Markdown table of one setting (module docstring)."""
    ref = next((v for v in setting.variants if v.label == REFERENCE), None)
    lines = [
        "| algorithm | seeds | final return | 95% CI | vs VM3-AC: difference | Welch p |",
        "|---|---:|---:|---|---:|---:|",
    ]
    for v in setting.variants:
        mean, lo, hi = t_interval(v.finals)
        if ref is None or v is ref:
            diff, p = "", ""
        else:
            d, pv = welch(v.finals, ref.finals)
            diff, p = f"{d:+.2f}", _p(pv)
        ci = f"[{_num(lo)}, {_num(hi)}]"
        lines.append(f"| {v.label} | {len(v.finals)} | {_num(mean)} | {ci} | {diff} | {p} |")
    for b in baselines:
        n = b.get("episodes", "?")
        lines.append(
            f"| scripted: {b['policy']} | ({n} episodes) | {_num(b['return_mean'])} | | | |"
        )
    return "\n".join(lines)


def setting_section(setting: Setting, figure: str | None, baselines: Sequence[dict]) -> str:
    """The Markdown of one setting: title, fixed overrides, window, table, figure, gaps."""
    windows = sorted({v.window for v in setting.variants})
    out = [f"## {setting.title}", ""]
    if setting.fixed:
        fixed = ", ".join(f"{k}={_format_value(v)}" for k, v in setting.fixed.items())
        out += [f"Fixed overrides (every run): {fixed}.", ""]
    out += [
        f"Final-window return: mean of the last {'/'.join(map(str, windows))} evaluation(s) "
        f"(10% of those after step 0) up to step {setting.horizon} of each run, then the "
        "mean over seeds with a 95% t-interval; Welch's t-test against vm3ac. A return is the "
        "sum over an episode's steps of the mean reward over agents (D-92).",
        "",
        setting_table(setting, baselines),
        "",
    ]
    if figure:
        out += [f"![{setting.title}]({figure})", ""]
    if setting.incomplete:
        listed = ", ".join(
            f"{r.path} ({int(r.steps[-1]) if r.steps.size else 0}/{r.total_steps})"
            for r in setting.incomplete
        )
        out += [f"Incomplete, left out: {listed}.", ""]
    return "\n".join(out)


def draw_setting(setting: Setting, out_png: Path, baselines: Sequence[dict]) -> None:
    """Every variant's mean curve and 95% t-band over seeds into one PNG."""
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
    for b in baselines:
        ax.axhline(b["return_mean"], linestyle="--", linewidth=1, color="gray")
        ax.annotate(f"scripted {b['policy']}", (0, b["return_mean"]), fontsize=7, color="gray")
    ax.set_xlabel("environment steps")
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


def write_report(
    inputs: Sequence,
    out_dir,
    action: str = "configured",
    baselines_file=None,
    figures: bool = True,
) -> list[Setting]:
    """``report.md``, ``final_returns.csv`` and one PNG per setting into ``out_dir``."""
    if action not in ACTION_COLUMNS:
        raise ValueError(f"--action: expected one of {tuple(ACTION_COLUMNS)}, got {action!r}")
    if figures:
        from vm3ac_ref.plot import _pyplot

        _pyplot()  # fail now, with the install hint, rather than after the tables
    dirs = find_runs(inputs)
    if not dirs:
        raise ValueError(f"report: no run directory (config.json and evals.csv) in {list(inputs)}")
    settings = build_settings([read_record(d, action) for d in dirs], action)
    baselines = read_baselines(baselines_file) if baselines_file else []
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    used: set[str] = set()
    sections, rows = ["# Results", ""], []
    for s in settings:
        mine = _baselines_for(s, baselines)
        figure = None
        if figures and s.variants:
            figure = f"{_slug(s, used)}.png"
            draw_setting(s, out / figure, mine)
        sections.append(setting_section(s, figure, mine))
        for v in s.variants:
            rows += [
                [s.title, v.label, r.seed, f, v.window, str(r.path)]
                for r, f in zip(v.runs, v.finals, strict=True)
            ]
    atomic_write_bytes(out / "report.md", "\n".join(sections).encode("utf-8"))
    _write_finals(out / "final_returns.csv", rows)
    return settings


def _write_finals(path: Path, rows: list[list]) -> None:
    """Per run: setting, variant, seed, final-window return, window size, directory."""
    text = io.StringIO()
    import csv

    w = csv.writer(text, lineterminator="\n")
    w.writerow(["setting", "variant", "seed", "final_return", "window", "run"])
    w.writerows([[a, b, c, repr(float(f)), k, p] for a, b, c, f, k, p in rows])
    atomic_write_bytes(path, text.getvalue().encode("utf-8"))


# ------------------------------------------------------------------ the CLI
def add_subparser(sub) -> None:
    """``vm3ac report RUNS_OR_SWEEPS... --out DIR [--action A] [--baselines F] [--no-figures]``."""
    r = sub.add_parser("report", help="curves and final-return tables with 95%% intervals")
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


def cmd_report(args: argparse.Namespace) -> int:
    """``vm3ac report``: 0 on success, 2 with a message when matplotlib is missing."""
    try:
        settings = write_report(
            args.inputs, args.out, args.action, args.baselines, not args.no_figures
        )
    except ImportError as e:
        print(f"vm3ac report: error: {e}", file=sys.stderr)
        return 2
    n = sum(len(v.runs) for s in settings for v in s.variants)
    print(f"vm3ac report: {len(settings)} setting(s), {n} complete run(s) -> {args.out}")
    return 0
