"""vm3ac_ref.cost: the rate tables against their sources (docs/results.md and the committed
runs' evals.csv, read here independently) and the estimate against hand arithmetic."""

import csv
import json
import math
import statistics
from pathlib import Path

import pytest

from tests.test_floors import GRAPH
from vm3ac_ref import cost

ROOT = Path(__file__).resolve().parents[1]
RTOL = 1e-12


def test_cost_is_a_floor_one_module():
    assert GRAPH["vm3ac_ref.cost"] == set()


def _results_tables() -> list[dict]:
    """The tables of docs/results.md's "End to end" section: {(env, algo, dtype): row}."""
    text = (ROOT / "docs/results.md").read_text(encoding="utf-8")
    section = text.split("### End to end", 1)[1].split("\n### ", 1)[0]
    tables, current = [], None
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| env |"):
            current = {}
            tables.append(current)
        elif line.startswith("|") and current is not None and cells[0] != "---":
            current[tuple(cells[:3])] = cells
        elif not line.startswith("|"):
            current = None
    return tables


def test_benchmark_rates_are_the_numbers_of_docs_results():
    idle, loaded = _results_tables()[:2]  # the idle machine first, then the loaded one
    assert cost.BENCHMARK_IDLE == {k: float(row[3]) for k, row in idle.items()}
    assert cost.BENCHMARK_LOADED == {k: float(row[3]) for k, row in loaded.items()}
    # the "eval" column (index 8), a percentage
    want = {k: float(row[8].rstrip("%")) / 100 for k, row in loaded.items()}
    assert cost.EVAL_SHARE == pytest.approx(want, rel=RTOL)


def _paper_configuration(config: dict) -> bool:
    a = config["algo"]
    return a.get("n_latent_samples", 1) == 1 and a.get("entropy_estimator") in (None, "conditional")


def test_run_rates_are_the_medians_of_the_committed_runs():
    # rate of a run: 18,000 steps over the wall time between its evaluations at 2,000 and
    # 20,000; the table holds the median per (env, algo, dtype), rounded to 0.1
    rates: dict[tuple, list[float]] = {}
    for path in sorted((ROOT / "experiments/results").glob("*-20k/*/*/s*/config.json")):
        config = json.loads(path.read_text())
        if not _paper_configuration(config):
            continue
        with open(path.parent / "evals.csv", newline="") as f:
            wall = {int(float(r["step"])): float(r["wall_time"]) for r in csv.DictReader(f)}
        key = (config["train"]["env"], config["algo"]["algo"], config["algo"]["dtype"])
        rates.setdefault(key, []).append(18_000 / (wall[20_000] - wall[2_000]))
    assert len(rates) == len(cost.RUNS_20K)
    for key, values in rates.items():
        assert cost.RUNS_20K[key] == pytest.approx(statistics.median(values), abs=0.05), key


def test_estimate_is_steps_over_rate_and_never_guesses():
    items = [
        ("cn3", "vm3ac", "float32", 1_000_000),  # benchmark-loaded: 76.3 steps/s
        ("pp2", "maddpg", "float32", 20_000),  # only the runs: 255.5 steps/s
        ("mw2", "vm3ac", "float32", 1_000_000),  # never measured
        ("mw4", "ma-sac", "float32", 5),  # never measured
        ("cn3", "vm3ac", "float32", 0),
    ]
    est = cost.estimate_core_hours(items)
    want = 1_000_000 / 76.3 / 3600 + 20_000 / 255.5 / 3600
    assert est.core_hours == pytest.approx(want, rel=RTOL)
    assert [k[:3] for k in est.unknown] == [
        ("mw2", "vm3ac", "float32"),
        ("mw4", "ma-sac", "float32"),
    ]
    assert [k[4].source for k in est.known] == ["benchmark-loaded", "runs-20k", "benchmark-loaded"]
    assert "unknown (no measured rate) for 2 run(s): mw2/vm3ac/float32 x1" in est.describe()
    idle = cost.estimate_core_hours(items[:2], condition="idle")
    assert idle.core_hours == pytest.approx(1_000_000 / 105.3 / 3600, rel=RTOL)
    assert [k[:3] for k in idle.unknown] == [("pp2", "maddpg", "float32")]


@pytest.mark.parametrize(
    ("item", "condition", "match"),
    [
        (("cn3", "vm3ac", "float32", -1), "loaded", "integer >= 0"),
        (("cn3", "vm3ac", "float32", 1.5), "loaded", "integer >= 0"),
        (("cn3", "vm3ac", "float16", 10), "loaded", "dtype"),
        (("cn3", "vm3ac", "float32", 10), "busy", "condition"),
    ],
)
def test_bad_items_are_refused(item, condition, match):
    with pytest.raises(ValueError, match=match):
        cost.estimate_core_hours([item], condition)


def test_eval_overhead_scales_the_measured_share():
    assert cost.eval_overhead("mw3", "vm3ac", "float32", 10, 5000) == 1.0
    # five times the episodes: 1 - s + 5 s with s = 3.2%
    assert cost.eval_overhead("mw3", "vm3ac", "float32", 50, 5000) == pytest.approx(1.128)
    # every 2,000 steps: 2.5 times as many evaluations
    assert cost.eval_overhead("cn3", "vm3ac", "float32", 10, 2000) == pytest.approx(1.0075)
    assert math.isnan(cost.eval_overhead("pp2", "maddpg", "float32", 50, 5000))


def test_coordination_rates_are_the_medians_of_the_committed_coordination_runs():
    # rate of a run: total_steps over the wall time of its last evaluation (D-282)
    rates: dict[tuple, list[float]] = {}
    for path in sorted((ROOT / "experiments/results/coordination").glob("*/*/s*/config.json")):
        config = json.loads(path.read_text())
        with open(path.parent / "evals.csv", newline="") as f:
            wall = {int(float(r["step"])): float(r["wall_time"]) for r in csv.DictReader(f)}
        total = config["train"]["total_steps"]
        key = (config["train"]["env"], config["algo"]["algo"], config["algo"]["dtype"])
        rates.setdefault(key, []).append(total / wall[total])
    assert len(rates) == len(cost.RUNS_COORDINATION)
    for key, values in rates.items():
        assert cost.RUNS_COORDINATION[key] == pytest.approx(statistics.median(values), abs=0.05)
    est = cost.estimate_core_hours([("coordination-n2", "vm3ac", "float32", 2000)])
    assert est.core_hours == pytest.approx(2000 / cost.RUNS_COORDINATION[est.known[0][:3]] / 3600)
    assert est.known[0][4].source == "runs-coordination"
