"""vm3ac_ref.report: the statistics against scipy and closed forms, tables and figures
from hand-made run directories (no training)."""

import json
import math
import sys

import numpy as np
import pytest
from scipy import stats

from vm3ac_ref import cli, report
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.io import write_csv, write_json

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
# Intervals and p-values against scipy / the Welch formula: a handful of float operations.
RTOL = 1e-12
NEW_HEADER = ["step", "wall_time", "return_mean", "return_std", "mean_action_return_mean"]
NEW_HEADER += ["mean_action_return_std", "sampled_return_mean", "sampled_return_std"]
OLD_HEADER = ["step", "wall_time", "return_mean", "return_std"]
FIXED = {"hidden": "16,16", "eval_every": 100}


# ---------------------------------------------------------------- statistics
@pytest.mark.parametrize("values", [[1.0, 2.5, -0.5], [3.0, 3.1, 2.9, 3.4, 10.0], [-92.0, -96.0]])
def test_t_interval_is_scipy_t_interval(values):
    mean, lo, hi = report.t_interval(values)
    v = np.array(values)
    want = stats.t.interval(0.95, v.size - 1, loc=v.mean(), scale=stats.sem(v))
    assert mean == pytest.approx(v.mean(), rel=RTOL)
    assert (lo, hi) == pytest.approx(want, rel=RTOL)


def test_t_interval_of_one_value_has_no_band():
    mean, lo, hi = report.t_interval([4.0])
    assert mean == 4.0 and math.isnan(lo) and math.isnan(hi)
    with pytest.raises(ValueError, match=r"shape \(n,\)"):
        report.t_interval([])


def welch_by_hand(a, b):
    """Welch's t and the Welch-Satterthwaite degrees of freedom, written out."""
    na, nb = len(a), len(b)
    ma, mb = sum(a) / na, sum(b) / nb
    va = sum((x - ma) ** 2 for x in a) / (na - 1)
    vb = sum((x - mb) ** 2 for x in b) / (nb - 1)
    se2 = va / na + vb / nb
    t = (ma - mb) / math.sqrt(se2)
    df = se2**2 / ((va / na) ** 2 / (na - 1) + (vb / nb) ** 2 / (nb - 1))
    return ma - mb, 2 * stats.t.sf(abs(t), df)


@pytest.mark.parametrize(
    ("a", "b"),
    [([1.0, 2.0, 4.0], [0.0, 0.5, 0.2, 0.1]), ([-92.0, -96.0, -90.0], [-100.0, -99.0, -101.5])],
)
def test_welch_matches_the_formula(a, b):
    diff, p = report.welch(a, b)
    want_diff, want_p = welch_by_hand(a, b)
    assert diff == pytest.approx(want_diff, rel=RTOL) and p == pytest.approx(want_p, rel=1e-9)


def test_welch_without_variance_or_with_one_seed_has_no_p():
    assert math.isnan(report.welch([1.0], [2.0, 3.0])[1])
    assert math.isnan(report.welch([1.0, 1.0], [2.0, 2.0])[1])
    assert report.welch([1.0, 1.0], [2.0, 2.0])[0] == -1.0


def test_final_window_is_the_last_tenth_after_step_zero():
    steps = np.arange(0, 2600, 100)  # 0, 100, ..., 2500: 25 evaluations after step 0
    returns = steps / 100.0  # (26,)
    assert report.final_window(steps, returns, 2500) == (24.0, 3)  # ceil(2.5): 23, 24, 25
    assert report.final_window(steps, returns, 1000) == (10.0, 1)  # 10 evaluations: the last
    assert report.final_window(steps[:11], returns[:11] * 0 + 7.0, 1000) == (7.0, 1)
    with pytest.raises(ValueError, match="no evaluation"):
        report.final_window(steps[:1], returns[:1], 0)


# ---------------------------------------------------------------- run dirs
def make_run(root, name, env, algo, seed, returns, overrides=(), total=None, header=None):
    """A run directory by hand: the CLI's config.json and an evals.csv of ``returns``."""
    d = root / name
    d.mkdir(parents=True)
    steps = np.arange(len(returns)) * 100
    ov = {**FIXED, **dict(overrides), "seed": seed, "total_steps": total or int(steps[-1])}
    config = resolve_config(env, algo, ov, training=True)
    write_json(d / "config.json", {**config.to_dict(), "seed": seed, "version": "0"})
    header = header or NEW_HEADER
    rows = []
    for s, r in zip(steps, returns, strict=True):
        extra = [r - 1.0, 0.0, r, 0.0] if header is NEW_HEADER else []
        rows.append([int(s), 0.5, r, 0.0, *extra])
    write_csv(d / "evals.csv", header, rows)
    return d


def curves(final: float, n: int = 11) -> list[float]:
    """A curve whose last evaluation (the final window of 10 evaluations) is ``final``."""
    return [*np.linspace(-120.0, final - 5.0, n - 1).tolist(), final]


@pytest.fixture
def runs(tmp_path):
    finals = {
        "vm3ac": [-90.0, -92.0, -97.0],
        "ma-sac": [-99.0, -101.0, -96.5],
        "beta": [-94.0, -95.0, -93.0],
    }
    root = tmp_path / "runs"
    for seed in range(3):
        make_run(root, f"v/s{seed}", "cn3", "vm3ac", seed, curves(finals["vm3ac"][seed]))
        make_run(root, f"m/s{seed}", "cn3", "ma-sac", seed, curves(finals["ma-sac"][seed]))
        b = curves(finals["beta"][seed])
        make_run(root, f"b/s{seed}", "cn3", "vm3ac", seed, b, {"beta": 0.05})
    make_run(root, "late/s0", "cn3", "vm3ac", 9, curves(0.0, 6), total=1000)  # incomplete
    make_run(root, "pp/s0", "pp2", "maddpg", 0, curves(5.0), header=OLD_HEADER)
    return root, finals


def test_settings_group_by_environment_and_label_variants_by_what_differs(runs):
    root, finals = runs
    recs = [report.read_record(d) for d in report.find_runs([root])]
    settings = {s.variants[0].runs[0].fields["train.env"]: s for s in report.build_settings(recs)}
    cn3 = settings["cn3"]
    assert [v.label for v in cn3.variants] == ["vm3ac", "vm3ac beta=0.05", "ma-sac"]
    assert cn3.fixed == {"eval_every": 100, "hidden": (16, 16)}  # shared by every cn3 run
    assert cn3.horizon == 1000 and [r.path.name for r in cn3.incomplete] == ["s0"]
    assert cn3.variants[0].finals == finals["vm3ac"] and cn3.variants[0].window == 1
    assert [v.label for v in settings["pp2"].variants] == ["maddpg"]


def test_report_table_numbers_are_the_statistics_of_the_final_windows(runs, tmp_path):
    root, finals = runs
    out = tmp_path / "out"
    baselines = tmp_path / "b.jsonl"
    baselines.write_text(
        json.dumps({"env": "cn3", "env_kwargs": {}, "policy": "zero", "episodes": 10,
                    "return_mean": -100.25}) + "\n"
    )  # fmt: skip
    assert cli.main(["report", str(root), "--out", str(out), "--baselines", str(baselines)]) == 0
    text = (out / "report.md").read_text()
    mean, lo, hi = report.t_interval(finals["ma-sac"])
    diff, p = welch_by_hand(finals["ma-sac"], finals["vm3ac"])
    row = f"| ma-sac | 3 | {mean:.2f} | [{lo:.2f}, {hi:.2f}] | {diff:+.2f} | {p:.3g} |"
    assert row in text
    m, lo, hi = report.t_interval(finals["vm3ac"])
    assert f"| vm3ac | 3 | {m:.2f} | [{lo:.2f}, {hi:.2f}] |  |  |" in text
    assert "| scripted: zero | (10 episodes) | -100.25 |" in text
    assert "Incomplete, left out:" in text and "late/s0 (500/1000)" in text
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == PNG_MAGIC
    assert sorted(p.name for p in out.glob("*.png")) == ["cn3.png", "pp2.png"]
    lines = (out / "final_returns.csv").read_text().splitlines()
    assert lines[0] == "setting,variant,seed,final_return,window,run" and len(lines) == 1 + 10


def test_report_action_column_is_chosen_and_an_old_run_says_why_it_has_none(runs, tmp_path):
    root, _ = runs
    rec = report.read_record(root / "v/s0", action="mean")
    assert rec.returns[-1] == report.read_record(root / "v/s0").returns[-1] - 1.0
    with pytest.raises(ValueError, match="before D-173"):
        report.read_record(root / "pp/s0", action="sample")


def test_report_reads_the_runs_of_a_sweep_file(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(
        'root = "r"\ntotal_steps = 1000\nseeds = 2\nenvs = ["cn3"]\nalgos = ["ma-sac"]\n'
        "[set]\nhidden = [16, 16]\neval_every = 100\n"
    )
    for seed in range(2):
        make_run(tmp_path / "r/cn3/ma-sac", f"s{seed}", "cn3", "ma-sac", seed, curves(-1.0))
    dirs = report.find_runs([spec])
    assert [d.relative_to(tmp_path).as_posix() for d in dirs] == [
        "r/cn3/ma-sac/s0", "r/cn3/ma-sac/s1"
    ]  # fmt: skip


def test_report_without_matplotlib_says_how_to_install_it(runs, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    assert cli.main(["report", str(runs[0]), "--out", str(tmp_path / "o")]) == 2
    assert "pip install" in capsys.readouterr().err
    assert cli.main(["report", str(runs[0]), "--out", str(tmp_path / "o"), "--no-figures"]) == 0
    assert not list((tmp_path / "o").glob("*.png"))
