"""``vm3ac sweep --dry-run`` prints the core-hours of what is left (issue 20 item 5, D-282).

The expected hours are computed here from the rate table of :mod:`vm3ac_ref.cost` by
hand: steps / rate / 3600 per run, scaled by the evaluation overhead formula written out.
"""

from __future__ import annotations

import io

import pytest

from vm3ac_ref import cost, sweep
from vm3ac_ref.sweep_spec import load_spec

BODY = """root = "runs"
total_steps = {steps}
seeds = 2
envs = ["cn3", "coordination-n3"]
algos = ["vm3ac"]
[set]
eval_every = {every}
eval_episodes = {episodes}
hidden = [8, 8]
batch_size = 4
buffer_size = 1000
"""


def dry_run_text(tmp_path, steps, every, episodes):
    spec = tmp_path / "spec.toml"
    spec.write_text(BODY.format(steps=steps, every=every, episodes=episodes))
    out = io.StringIO()
    assert sweep.run_sweep(spec, dry_run=True, stream=out) == 0
    return spec, out.getvalue()


@pytest.mark.parametrize(("every", "episodes"), [(5000, 10), (1000, 50)])
def test_dry_run_prints_the_core_hours_of_the_runs_left(tmp_path, every, episodes):
    steps = 20000
    spec, text = dry_run_text(tmp_path, steps, every, episodes)
    rate = cost.BENCHMARK_LOADED[("cn3", "vm3ac", "float32")]
    share = cost.EVAL_SHARE[("cn3", "vm3ac", "float32")]
    overhead = (1 - share) + share * (episodes / 10) * (5000 / every)  # D-223 by hand
    hours = 2 * round(steps * overhead) / rate / 3600  # two seeds of cn3
    line = next(x for x in text.splitlines() if "cost of what is left" in x)
    assert f"{hours:.1f} core-hours for 2 run(s)" in line
    # the three-agent coordination game has no measured rate: listed, never guessed
    assert "unknown (no measured rate) for 2 run(s): coordination-n3/vm3ac/float32 x2" in line
    plans = [sweep.plan_run(r) for r in load_spec(spec).runs]
    assert sweep.remaining_cost(plans).core_hours == pytest.approx(hours, rel=1e-12)


def test_complete_runs_cost_nothing(tmp_path):
    spec, _ = dry_run_text(tmp_path, 20000, 5000, 10)
    plans = [sweep.plan_run(r) for r in load_spec(spec).runs]
    done = [sweep.Plan(p.run, "complete", steps_done=p.run.total_steps) for p in plans]
    est = sweep.remaining_cost(done)
    assert est.core_hours == 0.0 and not est.known and not est.unknown
