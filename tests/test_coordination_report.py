"""The coordination experiment's analysis (vm3ac_ref.coordination_report) on hand-made runs.

Every expected value is computed here independently: the counts by a plain loop over
the runs written, Fisher's p-values by ``scipy.stats.fisher_exact``, the Holm step-down
correction by hand, the Wilson interval from its closed form.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.stats import fisher_exact

from vm3ac_ref import coordination_report as CR
from vm3ac_ref.envs.registry import coordination_spec
from vm3ac_ref.io import write_csv
from vm3ac_ref.run import EVAL_HEADER, env_eval_header

TOTAL = 2000


def write_run(
    root, env, algo, seed, primary, sampled=0.0, beta=0.1, extra=None, steps=TOTAL, nan_at=None
):
    """A run directory whose final row puts ``primary`` of the episodes at optimum 0."""
    algo_cfg = {"algo": algo, **({} if algo == "maddpg" else {"beta": beta}), **(extra or {})}
    d = root / env / f"{algo}-{beta}-{json.dumps(extra or {}, sort_keys=True)}" / f"s{seed}"
    d.mkdir(parents=True)
    config = {
        "algo": algo_cfg,
        "train": {"env": env, "total_steps": TOTAL, "seed": seed, "env_kwargs": {}},
    }
    (d / "config.json").write_text(json.dumps(config))
    header = env_eval_header(env)
    rows = []
    for step in (0, steps // 2, steps):
        row = dict.fromkeys(header, 0.0)
        row["step"] = step
        row["loss_v"] = float("nan") if step == 0 else 1.0  # D-97: NaN before any update
        final = step == steps
        row["coord_shared_seed_mean_outcome_0"] = primary if final else 0.0
        row["coord_shared_seed_sample_outcome_0"] = sampled if final else 0.0
        row["coord_shared_seed_sample_return"] = float(step) / TOTAL
        rows.append([row[h] for h in header])
    if nan_at is not None:
        rows[-1][header.index(nan_at)] = float("nan")
    write_csv(d / "evals.csv", header, rows)
    return d


def holm_by_hand(p):
    """Holm's step-down adjusted p-values, written out for a short list."""
    order = sorted(range(len(p)), key=lambda i: p[i])
    m, out, running = len(p), [0.0] * len(p), 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out


def wilson_by_hand(k, n, z=1.959963984540054):
    phat = k / n
    centre = (phat + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(phat * (1 - phat) / n + z * z / (4 * n * n))
    return centre - half, centre + half


def test_header_of_a_coordination_game_extends_the_paper_header():
    header = env_eval_header("coordination-n2")
    assert header[: len(EVAL_HEADER)] == EVAL_HEADER
    spec = coordination_spec("coordination-n2")
    per_exec = spec.n_optima + 1 + 2 + 1  # outcomes, none, two MI, return
    assert len(header) == len(EVAL_HEADER) + 4 * per_exec + spec.n_agents * spec.act_dim
    assert env_eval_header("cn3") == EVAL_HEADER


def test_counts_threshold_overgen_best_only_and_fisher_holm(tmp_path):
    # coordination-n2: vm3ac 4/5 coordinated (0.9 counts, 0.89 does not), ma-sac 1/5.
    for s, share in enumerate([0.9, 1.0, 1.0, 0.95, 0.89]):
        write_run(tmp_path, "coordination-n2", "vm3ac", s, share, sampled=share)
    for s, share in enumerate([1.0, 0.0, 0.0, 0.5, 0.0]):
        write_run(tmp_path, "coordination-n2", "ma-sac", s, share)
    for s, share in enumerate([0.0, 0.0, 1.0, 0.0, 0.0]):
        write_run(tmp_path, "coordination-n2", "maddpg", s, share)
    # overgen: only optimum 0 (narrow) counts; put everything at optimum 1 for ma-sac.
    for s in range(4):
        write_run(tmp_path, "overgen-n2", "vm3ac", s, 1.0)
        d = write_run(tmp_path, "overgen-n2", "ma-sac", s, 0.0)
        header = env_eval_header("overgen-n2")
        rows = np.loadtxt(d / "evals.csv", delimiter=",", skiprows=1)
        rows[-1, header.index("coord_shared_seed_mean_outcome_1")] = 1.0  # the wide basin
        write_csv(d / "evals.csv", header, rows.tolist())
    runs = [CR.read_run(p) for p in CR.find_runs([tmp_path])]
    panels = CR.group_arms(runs)
    coord = panels[(1, "coordination-n2", 0.1)]
    assert {n: a.count() for n, a in coord.items()} == {"vm3ac": 4, "ma-sac": 1, "maddpg": 1}
    assert {n: a.count() for n, a in panels[(1, "overgen-n2", 0.1)].items()} == {
        "vm3ac": 4,
        "ma-sac": 0,
    }
    comps = {(c.panel[1], c.arm): c for c in CR.compare_panels(panels)}
    raw = {
        ("coordination-n2", "ma-sac"): fisher_exact([[4, 1], [1, 4]]).pvalue,
        ("coordination-n2", "maddpg"): fisher_exact([[4, 1], [1, 4]]).pvalue,
        ("overgen-n2", "ma-sac"): fisher_exact([[4, 0], [0, 4]]).pvalue,
    }
    keys = list(raw)
    adjusted = dict(zip(keys, holm_by_hand([raw[k] for k in keys]), strict=True))
    for k in keys:
        assert comps[k].p == pytest.approx(raw[k], rel=1e-12)
        assert comps[k].p_holm == pytest.approx(adjusted[k], rel=1e-12)
    assert comps[("overgen-n2", "ma-sac")].verdict == (
        "supported" if adjusted[("overgen-n2", "ma-sac")] < 0.05 else "inconclusive"
    )


def test_stages_are_separate_families_and_maddpg_joins_stage_one(tmp_path):
    for s in range(3):
        write_run(tmp_path, "coordination-n2", "vm3ac", s, 1.0, beta=1.2)
        write_run(tmp_path, "coordination-n2", "ma-sac", s, 0.0, beta=1.2)
        write_run(tmp_path, "coordination-n2", "vm3ac", s, 1.0, beta=0.1)
        write_run(tmp_path, "coordination-n2", "maddpg", s, 0.0)
    panels = CR.group_arms([CR.read_run(p) for p in CR.find_runs([tmp_path])])
    assert set(panels) == {(1, "coordination-n2", 0.1), (2, "coordination-n2", 1.2)}
    assert set(panels[(1, "coordination-n2", 0.1)]) == {"vm3ac", "maddpg"}
    comps = CR.compare_panels(panels)
    p = fisher_exact([[3, 0], [0, 3]]).pvalue
    # one comparison per stage: Holm with m = 1 leaves each p unchanged
    assert [c.p_holm for c in comps] == pytest.approx([p, p], rel=1e-12)


def test_final_return_window_and_wilson_in_the_table(tmp_path):
    for s in range(3):
        write_run(tmp_path, "coordination-n2", "vm3ac", s, 1.0 if s else 0.0)
    text = CR.write_report([tmp_path], tmp_path / "out", figures=False)
    lo, hi = wilson_by_hand(2, 3)
    assert f"2/3 [{lo:.2f}, {hi:.2f}]" in text
    run = CR.read_run(CR.find_runs([tmp_path])[0])
    assert run.final_return == pytest.approx(1.0)  # only the step-2000 row is in the last 25%
    assert (tmp_path / "out" / "runs.csv").read_text().count("\n") == 4


def test_incomplete_runs_are_listed_and_bad_values_name_the_file(tmp_path):
    write_run(tmp_path, "coordination-n2", "vm3ac", 0, 1.0)
    short = write_run(tmp_path, "coordination-n2", "vm3ac", 1, 1.0, steps=1000)
    text = CR.write_report([tmp_path], tmp_path / "out", figures=False)
    assert "not complete" in text and str(short) in text
    bad = write_run(
        tmp_path, "coordination-n2", "vm3ac", 2, 1.0, nan_at="coord_zero_mean_mi_plugin"
    )
    with pytest.raises(ValueError, match=str(bad)):
        CR.read_run(bad)
    assert CR.main([str(tmp_path), "--out", str(tmp_path / "o2"), "--no-figures"]) == 2


def test_the_post_hoc_reading_is_the_modes_return_over_the_best_optimum(tmp_path):
    spec = coordination_spec("overgen-n2")
    best = float(spec.optimum_returns[0])  # the narrow optimum, reward 1 per step
    header = env_eval_header("overgen-n2")
    for s, mode_return in enumerate([0.95 * best, 0.89 * best, 0.5 * best]):
        d = write_run(tmp_path, "overgen-n2", "vm3ac", s, 0.0)  # never in the tolerance box
        rows = np.loadtxt(d / "evals.csv", delimiter=",", skiprows=1)
        rows[-1, header.index("coord_shared_seed_mean_return")] = mode_return
        write_csv(d / "evals.csv", header, rows.tolist())
    runs = [CR.read_run(p) for p in CR.find_runs([tmp_path])]
    assert [r.shares[CR.POSTHOC] for r in runs] == pytest.approx([0.95, 0.89, 0.5])
    assert [r.coordinated for r in runs] == [False] * 3  # the primary reading is unchanged
    arm = CR.group_arms(runs)[(1, "overgen-n2", 0.1)]["vm3ac"]
    assert (arm.count(), arm.count(CR.POSTHOC)) == (0, 1)
