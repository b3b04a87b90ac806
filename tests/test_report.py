"""vm3ac_ref.report: the protocol's numbers against scipy and closed forms, the verdict rule,
and every input error (one line naming the file, exit 2) on hand-made run directories."""

import csv
import json
import math
import sys
from fractions import Fraction

import numpy as np
import pytest
from scipy import stats as sps

from vm3ac_ref import cli, report, stats
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.io import write_csv, write_json

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
RTOL = 1e-12  # the same float operations in another order
NEW_HEADER = ["step", "wall_time", "return_mean", "return_std", "mean_action_return_mean"]
NEW_HEADER += ["mean_action_return_std", "sampled_return_mean", "sampled_return_std"]
OLD_HEADER = ["step", "wall_time", "return_mean", "return_std"]
FIXED = {"hidden": "16,16", "eval_every": 100}
STEPS = np.arange(0, 1100, 100)  # 0, 100, ..., 1000: the last quarter is 800, 900, 1000


# ---------------------------------------------------------------- run directories by hand
def make_run(root, name, env, algo, seed, returns, overrides=(), total=None, header=None):
    """A run directory: the CLI's config.json and an evals.csv of ``returns`` every 100 steps."""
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


def curve(score: float, n: int = 11) -> list[float]:
    """A curve of n evaluations whose last quarter of the steps (the last 3 of 11) is ``score``."""
    return [*np.linspace(-150.0, score - 20.0, n - 3).tolist(), score, score, score]


def baselines_file(path, env="cn3", random=-124.0, zero=-94.0):
    lines = [
        {"env": env, "env_kwargs": {}, "policy": p, "episodes": 100, "return_mean": r}
        for p, r in (("random", random), ("zero", zero), ("script", 6.0))
    ]
    path.write_text("".join(json.dumps(x) + "\n" for x in lines))
    return path


SCORES = {
    "vm3ac": [-90.0, -92.0, -97.0, -85.5],
    "ma-sac": [-99.0, -101.0, -96.5],
    "beta": [-94.0, -95.0, -93.0],
}


@pytest.fixture
def runs(tmp_path):
    root = tmp_path / "runs"
    for seed, x in enumerate(SCORES["vm3ac"]):
        make_run(root, f"v/s{seed}", "cn3", "vm3ac", seed, curve(x))
    for seed, x in enumerate(SCORES["ma-sac"]):
        make_run(root, f"m/s{seed}", "cn3", "ma-sac", seed, curve(x))
    for seed, x in enumerate(SCORES["beta"]):
        make_run(root, f"b/s{seed}", "cn3", "vm3ac", seed, curve(x), {"beta": 0.05})
    make_run(root, "late/s0", "cn3", "vm3ac", 9, curve(0.0, 6), total=1000)  # incomplete
    make_run(root, "pp/s0", "pp2", "maddpg", 0, curve(5.0), header=OLD_HEADER)
    return root


@pytest.fixture
def few(tmp_path):
    """Three runs: enough for every input error (a smaller fixture is a faster test)."""
    root = tmp_path / "few"
    for seed in range(2):
        make_run(root, f"v/s{seed}", "cn3", "vm3ac", seed, curve(-90.0 - seed))
    make_run(root, "m/s0", "cn3", "ma-sac", 0, curve(-99.0))
    return root


def read_rows(path):
    """The rows of a CSV the report wrote, as dictionaries."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def run_cli(args, capsys):
    """``vm3ac report ARGS``: (status, stderr lines)."""
    status = cli.main(["report", *map(str, args)])
    return status, capsys.readouterr().err.strip().splitlines()


# ---------------------------------------------------------------- the score of a run
def test_score_is_the_mean_over_the_last_quarter_of_the_steps():
    steps = np.arange(0, 2600, 100)  # 0..2500
    returns = steps / 100.0  # (26,)
    quarter = Fraction(1, 4)
    # (1 - 1/4) 2500 = 1875 < step <= 2500: 1900..2500, seven evaluations, mean 22
    assert report.run_score(steps, returns, 2500, quarter) == (22.0, 7)
    assert report.run_score(steps, returns, 1000, quarter) == (9.0, 3)  # 800, 900, 1000
    assert report.run_score(steps, returns, 2500, Fraction(1)) == (13.0, 25)  # not step 0


def test_the_window_is_exact_and_never_empty():
    steps, returns = np.arange(0, 1100, 100), np.arange(11.0)
    assert report.run_score(steps, returns, 1000, report.parse_fraction("0.1")) == (10.0, 1)
    # (1 - 0.07) 1000 = 930 exactly, but 929.9999999999999 in floats: 930 stays outside
    fine = np.arange(0, 1010, 10)
    assert report.run_score(fine, fine / 10.0, 1000, report.parse_fraction("0.07")) == (97.0, 7)
    # evaluations at 0, 600, 1200 compared up to 1000: none after 750, so the last up to 1000
    assert report.run_score(np.array([0, 600, 1200]), np.array([1.0, 2.0, 3.0]), 1000,
                            Fraction(1, 4)) == (2.0, 1)  # fmt: skip
    with pytest.raises(ValueError, match="no evaluation"):
        report.run_score(steps[:1], returns[:1], 0, Fraction(1, 4))


@pytest.mark.parametrize("bad", ["0", "1.5", "-0.25", "abc", "nan"])
def test_a_bad_final_fraction_is_one_line_and_exit_2(few, tmp_path, capsys, bad):
    status, err = run_cli([few, "--out", tmp_path / "o", "--final-fraction", bad], capsys)
    assert status == 2 and len(err) == 1 and "--final-fraction" in err[0]


def test_the_final_fraction_flag_moves_the_window(runs, tmp_path, capsys):
    assert cli.main(["report", str(runs), "--out", str(tmp_path / "o"), "--no-figures",
                     "--final-fraction", "1/2"]) == 0  # fmt: skip
    rows = read_rows(tmp_path / "o/final_returns.csv")
    # step > 500: the evaluations at 600 and 700 of the rising part and the three at the score
    want = np.mean(curve(SCORES["vm3ac"][0])[6:])
    row = next(r for r in rows if r["run"].endswith("/v/s0"))
    assert float(row["score"]) == pytest.approx(want, rel=RTOL) and row["evaluations"] == "5"


# ---------------------------------------------------------------- grouping
def test_settings_group_by_environment_and_label_variants_by_what_differs(runs):
    recs = [report.read_record(d) for d in report.find_runs([runs])]
    settings = {s.variants[0].runs[0].fields["train.env"]: s for s in report.build_settings(recs)}
    cn3 = settings["cn3"]
    assert [v.label for v in cn3.variants] == ["vm3ac", "vm3ac beta=0.05", "ma-sac"]
    assert cn3.fixed == {"eval_every": 100, "hidden": (16, 16)}  # shared by every cn3 run
    assert cn3.horizon == 1000 and [r.path.name for r in cn3.incomplete] == ["s0"]
    assert cn3.variants[0].scores == SCORES["vm3ac"] and cn3.variants[0].windows == [3] * 4
    assert [v.label for v in settings["pp2"].variants] == ["maddpg"]


def test_report_reads_the_runs_of_a_sweep_file(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(
        'root = "r"\ntotal_steps = 1000\nseeds = 2\nenvs = ["cn3"]\nalgos = ["ma-sac"]\n'
        "[set]\nhidden = [16, 16]\neval_every = 100\n"
    )
    for seed in range(2):
        make_run(tmp_path / "r/cn3/ma-sac", f"s{seed}", "cn3", "ma-sac", seed, curve(-1.0))
    dirs = report.find_runs([spec])
    assert [d.relative_to(tmp_path).as_posix() for d in dirs] == [
        "r/cn3/ma-sac/s0", "r/cn3/ma-sac/s1"
    ]  # fmt: skip


def test_report_action_column_is_chosen_and_an_old_run_says_why_it_has_none(runs):
    rec = report.read_record(runs / "v/s0", action="mean")
    assert rec.returns[-1] == report.read_record(runs / "v/s0").returns[-1] - 1.0
    with pytest.raises(ValueError, match="before D-173"):
        report.read_record(runs / "pp/s0", action="sample")


# ---------------------------------------------------------------- the table's numbers
def _scipy_interval(samples, statistic):
    """scipy's percentile bootstrap with the report's generator and replicates (D-216)."""
    return sps.bootstrap(
        samples, statistic, n_resamples=stats.DEFAULT_REPS, method="percentile",
        vectorized=True, rng=np.random.default_rng(report.BOOTSTRAP_SEED),
    ).confidence_interval  # fmt: skip


def welch_by_hand(a, b):
    """Welch's two-sided p, written out (t and the Welch-Satterthwaite df)."""
    na, nb = len(a), len(b)
    va, vb = np.var(a, ddof=1) / na, np.var(b, ddof=1) / nb
    t = (np.mean(a) - np.mean(b)) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / (na - 1) + vb**2 / (nb - 1))
    return 2 * sps.t.sf(abs(t), df)


def test_report_table_numbers_are_scipys(runs, tmp_path):
    out = tmp_path / "out"
    bl = baselines_file(tmp_path / "b.jsonl")
    assert cli.main(["report", str(runs), "--out", str(out), "--baselines", str(bl)]) == 0
    text = (out / "report.md").read_text()
    a, b, c = (np.array(SCORES[k]) for k in ("vm3ac", "ma-sac", "beta"))
    mean = _scipy_interval((b,), lambda x, axis: x.mean(axis=axis))
    iqm = _scipy_interval((b,), lambda x, axis: sps.trim_mean(x, 0.25, axis=axis))
    poi_hat = sps.mannwhitneyu(a, b).statistic / (a.size * b.size)

    def poi(x, y, axis):
        return ((x[..., :, None] > y[..., None, :]) + 0.5 * (x[..., :, None] == y[..., None, :])
                ).mean(axis=(-2, -1))  # fmt: skip

    poi_ci = _scipy_interval((a, b), poi)
    # Holm over the two comparisons of the report (ma-sac and beta against vm3ac), by hand
    p_b, p_c = welch_by_hand(a, b), welch_by_hand(a, c)
    holm_b = min(1, 2 * p_b) if p_b <= p_c else max(min(1, 2 * p_c), p_b)
    pooled = math.sqrt(((a - a.mean()) ** 2).sum() + ((b - b.mean()) ** 2).sum()) / math.sqrt(5)
    d = stats.detectable_effect(4, 3)
    row = (
        f"| ma-sac | 3 | {b.mean():.2f} [{mean.low:.2f}, {mean.high:.2f}] "
        f"| {sps.trim_mean(b, 0.25):.2f} [{iqm.low:.2f}, {iqm.high:.2f}] "
        f"| {poi_hat:.2f} [{poi_ci.low:.2f}, {poi_ci.high:.2f}] | {a.mean() - b.mean():+.2f} "
        f"| {d * pooled:.2f} | {p_b:.3g} | {holm_b:.3g} |"
    )
    assert row in text
    # the reference arm has 4 runs: its IQM drops the best and the worst (-91.0, not -91.12)
    ref_mean = _scipy_interval((a,), lambda x, axis: x.mean(axis=axis))
    ref_iqm = _scipy_interval((a,), lambda x, axis: sps.trim_mean(x, 0.25, axis=axis))
    assert sps.trim_mean(a, 0.25) == -91.0
    assert (
        f"| vm3ac (reference) | 4 | {a.mean():.2f} [{ref_mean.low:.2f}, {ref_mean.high:.2f}] "
        f"| -91.00 [{ref_iqm.low:.2f}, {ref_iqm.high:.2f}] |"
    ) in text
    assert "| scripted: zero | (100 episodes) | -94.00 |" in text
    assert "Incomplete, left out:" in text and "late/s0 (500/1000)" in text
    assert f"d = {stats.detectable_effect(4, 3):.2f} for 4 vs 3 runs" in text
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == PNG_MAGIC
    assert sorted(p.name for p in out.glob("*.png")) == ["cn3.png", "pp2.png"]
    lines = (out / "final_returns.csv").read_text().splitlines()
    assert lines[0] == "setting,variant,seed,score,evaluations,run" and len(lines) == 1 + 11
    comp = (out / "comparisons.csv").read_text().splitlines()
    assert len(comp) == 1 + 2 and comp[0].startswith("setting,reference,arm,")


def test_the_detectable_effect_of_three_seeds_is_printed(tmp_path):
    root = tmp_path / "r"
    for seed in range(3):
        make_run(root, f"v/s{seed}", "cn3", "vm3ac", seed, curve(-90.0 - seed))
        make_run(root, f"m/s{seed}", "cn3", "ma-sac", seed, curve(-95.0 + seed))
    assert cli.main(["report", str(root), "--out", str(tmp_path / "o"), "--no-figures"]) == 0
    # the noncentral-t root for 3 vs 3 at alpha 0.05, power 0.8 (tests/test_stats.py)
    assert "d = 3.07 for 3 vs 3 runs" in (tmp_path / "o/report.md").read_text()


# ---------------------------------------------------------------- verdict labels (D-220)
def _two_arms(root, ref_scores, other_scores, env="cn3", other="ma-sac"):
    for seed, x in enumerate(ref_scores):
        make_run(root, f"{env}/v/s{seed}", env, "vm3ac", seed, curve(x))
    for seed, x in enumerate(other_scores):
        make_run(root, f"{env}/o/s{seed}", env, other, seed, curve(x))


def _labels(tmp_path, baselines=True, family="all"):
    out = tmp_path / "o"
    args = ["report", str(tmp_path / "r"), "--out", str(out), "--no-figures"]
    args += ["--holm-family", family]
    if baselines:
        args += ["--baselines", str(baselines_file(tmp_path / "b.jsonl"))]
    assert cli.main(args) == 0
    rows = read_rows(out / "comparisons.csv")
    return [[r["label"], r["setting_label"]] for r in rows], (out / "report.md").read_text()


# The better of random (-124) and zero (-94) is -94: an arm beats it when its whole
# interval of the mean (for these seeds: from its lowest to its highest score) lies above.
@pytest.mark.parametrize(
    ("ref", "other", "want"),
    [
        ([-100.0, -99.0, -98.0], [-97.0, -120.0, -96.0], "not tested at this budget"),
        # the arm's mean (-92.3) is above -94, its interval [-120, -60] is not
        ([-100.0, -99.0, -98.0], [-60.0, -120.0, -97.0], "not tested at this budget"),
        ([-93.0, -80.0, -91.0], [-95.0, -85.0, -100.0], "inconclusive"),  # Welch p = 0.42
        ([-80.0, -81.0, -79.0, -80.5, -79.5], [-99.0, -101.0, -100.0, -98.0, -102.0],
         "supported"),
        ([-99.0, -101.0, -100.0, -98.0, -102.0], [-80.0, -81.0, -79.0, -80.5, -79.5],
         "contradicted"),
    ],
)  # fmt: skip
def test_the_verdict_rule(tmp_path, ref, other, want):
    _two_arms(tmp_path / "r", ref, other)
    labels, text = _labels(tmp_path)
    assert labels == [[want, want]]
    assert f"**Verdict: {want}**" in text


def test_an_arm_just_above_the_references_makes_the_setting_tested(tmp_path):
    # the reference arm's lowest score is -93.9 > -94: tested, and then judged by the test
    _two_arms(tmp_path / "r", [-93.9, -93.0, -92.0], [-120.0, -125.0, -130.0])
    labels, _ = _labels(tmp_path)
    p = welch_by_hand([-93.9, -93.0, -92.0], [-120.0, -125.0, -130.0])
    assert labels == [["supported" if p < 0.05 else "inconclusive"] * 2]


def test_without_references_there_is_no_label(tmp_path):
    _two_arms(tmp_path / "r", [-93.0, -90.0, -92.0], [-99.0, -101.0, -100.0])
    labels, _ = _labels(tmp_path, baselines=False)
    assert labels == [["no label", "no label (no random and zero-action references for this "
                                   "environment)"]]  # fmt: skip


def test_holm_family_is_the_report_or_each_table(tmp_path):
    ref, other = [-80.0, -81.0, -79.0, -80.5], [-90.0, -93.0, -89.0, -91.0]
    ref2 = [x + 1 for x in ref]
    _two_arms(tmp_path / "r", ref, other)
    _two_arms(tmp_path / "r", ref2, other, env="pp2")  # a second table
    low, high = sorted([welch_by_hand(ref, other), welch_by_hand(ref2, other)])
    # one family of m = 2: the smaller p doubled, the larger at least that (Holm, by hand)
    for family, want in (("all", [2 * low, max(2 * low, high)]), ("setting", [low, high])):
        _labels(tmp_path, family=family)
        holm = sorted(float(r["holm_p"]) for r in read_rows(tmp_path / "o/comparisons.csv"))
        np.testing.assert_allclose(holm, want, rtol=1e-9)


# ---------------------------------------------------------------- input errors (D-221)
def _one_line_error(capsys, args, *needles):
    status, err = run_cli(args, capsys)
    assert status == 2 and len(err) == 1, err
    assert err[0].startswith("vm3ac report: error: ")
    for needle in needles:
        assert str(needle) in err[0], (needle, err[0])


def test_a_short_row_names_the_file(few, tmp_path, capsys):
    path = few / "v/s1/evals.csv"
    path.write_text(path.read_text() + "1100,0.5,-1.0\n")
    _one_line_error(capsys, [few, "--out", tmp_path / "o"], few / "v/s1", "line 13", "3 fields")


def test_a_non_utf8_evals_names_the_file(few, tmp_path, capsys):
    path = few / "v/s1/evals.csv"
    path.write_bytes(path.read_bytes().replace(b"wall_time", b"wall\xff_time"))
    _one_line_error(capsys, [few, "--out", tmp_path / "o"], path, "UTF-8")


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('{"algo": {"algo": "vm3ac"}, "train": ', "not valid JSON"),
        ('{"train": {"env": "cn3", "seed": 0, "total_steps": 1000}}', "'algo' and 'train'"),
        ('{"algo": {"algo": "vm3ac"}}', "'algo' and 'train'"),
        ('{"algo": {"algo": "vm3ac"}, "train": {"env": "cn3", "seed": "0"}}', "train.seed"),
        ("[1, 2]", "'algo' and 'train'"),
    ],
)
def test_a_bad_config_names_the_file(few, tmp_path, capsys, text, needle):
    path = few / "v/s1/config.json"
    path.write_text(text)
    _one_line_error(capsys, [few, "--out", tmp_path / "o"], path, needle)


@pytest.mark.parametrize(
    ("line", "needle"),
    [
        ('{"env": "cn3", "policy": "zero", "return_mean": ', "not valid JSON"),
        ('{"env": "cn3", "policy": "zero", "return_mean": "-94"}', "finite number"),
        ('{"env": "cn3", "policy": "zero", "return_mean": NaN}', "finite number"),
        ('{"env": "cn3", "policy": "zero"}', "baseline record"),
        ("[]", "baseline record"),
    ],
)
def test_a_bad_baselines_line_names_the_file_and_line(few, tmp_path, capsys, line, needle):
    bl = baselines_file(tmp_path / "b.jsonl")
    bl.write_text(bl.read_text() + line + "\n")
    args = [few, "--out", tmp_path / "o", "--baselines", bl]
    _one_line_error(capsys, args, f"{bl}:4", needle)


@pytest.mark.filterwarnings("error")  # no RuntimeWarning either
@pytest.mark.parametrize(("column", "value"), [(2, "nan"), (0, "nan"), (2, "inf"), (0, "1e400")])
def test_non_finite_values_are_refused_naming_the_run(few, tmp_path, capsys, column, value):
    path = few / "m/s0/evals.csv"
    lines = path.read_text().splitlines()
    cells = lines[5].split(",")
    cells[column] = value
    lines[5] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    name = "step" if column == 0 else "return_mean"
    _one_line_error(capsys, [few, "--out", tmp_path / "o"], f"run {few / 'm/s0'}", name,
                    "non-finite")  # fmt: skip


def test_unknown_and_unused_columns_are_never_read(runs, tmp_path):
    # A newer run's extra columns (text included) and nan in a column the report does not
    # use (the losses at step 0) change nothing.
    cli.main(["report", str(runs), "--out", str(tmp_path / "a"), "--no-figures"])
    for path in runs.rglob("evals.csv"):
        lines = path.read_text().splitlines()
        lines = [lines[0] + ",coordination,loss_v"] + [x + ",greedy,nan" for x in lines[1:]]
        path.write_text("\n".join(lines) + "\n")
    assert cli.main(["report", str(runs), "--out", str(tmp_path / "b"), "--no-figures"]) == 0
    for name in ("report.md", "final_returns.csv"):
        assert (tmp_path / "a" / name).read_text() == (tmp_path / "b" / name).read_text()


def test_report_without_matplotlib_says_how_to_install_it(runs, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    assert cli.main(["report", str(runs), "--out", str(tmp_path / "o")]) == 2
    assert "pip install" in capsys.readouterr().err
    assert cli.main(["report", str(runs), "--out", str(tmp_path / "o"), "--no-figures"]) == 0
    assert not list((tmp_path / "o").glob("*.png"))
