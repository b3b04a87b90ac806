"""The coordination columns of evals.csv (D-280) against an independent recomputation.

A short real training run on the one-step coordination game writes evals.csv; its last
row is checked against (a) the identities the columns must satisfy (the z = 0 sampled and
mean-action returns are the run's own returns, the fractions sum to one), and (b) a
recomputation from the final checkpoint: the episodes re-executed with
``evaluate_policy`` from the run's evaluation seeds, the outcome read with numpy from the
game's optima and tolerance, the plug-in MI of the sides computed cell by cell.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.envs.registry import coordination_spec, make_array_env
from vm3ac_ref.evaluate import COORDINATION_EXECUTIONS, evaluate_policy
from vm3ac_ref.io import read_csv
from vm3ac_ref.run import EVAL_HEADER, eval_header, load_policy
from vm3ac_ref.seeding import evaluation_seeds
from vm3ac_ref.train import train

TINY = {"hidden": (8, 8), "batch_size": 8, "buffer_size": 1000, "warmup_steps": 50}
EPISODES = 40


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("coord") / "run"
    overrides = {**TINY, "total_steps": 150, "eval_every": 50, "eval_episodes": EPISODES}
    config = resolve_config("coordination-n2", "vm3ac", overrides, training=True)
    train(config, out)
    header, rows = read_csv(out / "evals.csv")
    return out, config, header, rows


def plug_in_mi(x: np.ndarray, y: np.ndarray) -> float:
    """I(X; Y) of two binary samples from their 2x2 table, written out cell by cell."""
    m, total = len(x), 0.0
    for a in (0, 1):
        for b in (0, 1):
            pab = np.mean((x == a) & (y == b))
            pa, pb = np.mean(x == a), np.mean(y == b)
            if pab > 0:
                total += pab * math.log(pab / (pa * pb))
    assert m > 0
    return max(total, 0.0)


def test_header_is_the_runs_and_extends_the_paper_header(trained):
    _, config, header, rows = trained
    assert tuple(header) == eval_header(config)
    assert tuple(header[: len(EVAL_HEADER)]) == EVAL_HEADER
    assert rows.shape == (4, len(header))  # steps 0, 50, 100, 150


def test_columns_satisfy_their_identities(trained):
    _, _, header, rows = trained
    col = {h: j for j, h in enumerate(header)}
    last = rows[-1]
    assert last[col["coord_zero_sample_return"]] == last[col["sampled_return_mean"]]
    assert last[col["coord_zero_mean_return"]] == last[col["mean_action_return_mean"]]
    for mode, action in COORDINATION_EXECUTIONS:
        p = f"coord_{mode}_{action}"
        shares = [last[col[f"{p}_outcome_{k}"]] for k in (0, 1)] + [last[col[f"{p}_outcome_none"]]]
        assert sum(shares) == pytest.approx(1.0, abs=1e-12)


def test_last_row_equals_a_recomputation_from_the_checkpoint(trained):
    out, config, header, rows = trained
    col = {h: j for j, h in enumerate(header)}
    saved = load_policy(out)
    env = make_array_env("coordination-n2")
    spec = coordination_spec("coordination-n2")
    seeds = evaluation_seeds(config.train.seed, config.train.eval_seed, saved.dims.n_agents)
    params = saved.state.params

    def execute(episodes, mode, action):
        """The checkpoint's policy executed again from the run's evaluation seeds."""
        args = (env, params["actor"], config.algo, saved.dims, seeds, episodes, mode, action)
        return evaluate_policy(*args, params=params)

    for mode, action in COORDINATION_EXECUTIONS:
        res = execute(EPISODES, mode, action)
        a = res.final_actions[:, :, 0]  # (M, N)
        at = [np.all(np.abs(a - spec.optima[k, :, 0]) <= spec.tolerance[k], axis=1) for k in (0, 1)]
        p = f"coord_{mode}_{action}"
        assert rows[-1, col[f"{p}_outcome_0"]] == pytest.approx(np.mean(at[0]), abs=1e-15)
        assert rows[-1, col[f"{p}_outcome_1"]] == pytest.approx(np.mean(at[1]), abs=1e-15)
        sides = (a < 0).astype(int)  # the nearer of +1 / -1; 0 counts as + (D-267)
        expected = plug_in_mi(sides[:, 0], sides[:, 1])
        assert rows[-1, col[f"{p}_mi_plugin"]] == pytest.approx(expected, abs=1e-12)
        assert rows[-1, col[f"{p}_return"]] == pytest.approx(res.mean, abs=1e-12)
    det = execute(1, "zero", "mean")
    joint = [rows[-1, col[f"coord_mean_a{i}_0"]] for i in (0, 1)]
    assert joint == pytest.approx(det.final_actions[0, :, 0].tolist(), abs=0)


def test_the_papers_environments_keep_the_paper_header():
    config = resolve_config("cn3", "vm3ac", training=True)
    assert eval_header(config) == EVAL_HEADER
