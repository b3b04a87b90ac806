"""The evaluation protocol (D-173) and environment arguments of a run (D-174).

Fixed evaluation starts, an evaluation at step 0, the mean and the sampled
action both reported, the unit of a return said by ``vm3ac evaluate``;
``--env-set`` stored in config.json and used again by ``evaluate`` and
``--resume``; a completed run's config.json and evals.csv readable alone.
"""

import json

import numpy as np
import pytest

from vm3ac_ref import cli, plot
from vm3ac_ref import run as R
from vm3ac_ref import train as T
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.envs.adapter import ArrayEnv
from vm3ac_ref.envs.registry import make_array_env, make_parallel_env
from vm3ac_ref.evaluate import evaluate_policy
from vm3ac_ref.io import read_csv, read_json, read_npz
from vm3ac_ref.seeding import ENV_SEED_HIGH, execution_seeds, stream_seed

PRODUCT = "tests.product_game:parallel_env"
TINY = {"hidden": "8", "batch_size": 8, "buffer_size": 1000}
# A completed tiny run's config.json and evals.csv: a few KiB (no arrays in them).
SMALL_BYTES = 64 * 1024
# D-94: the evaluation stream is child 5 of the root seed; D-93: key (eval_seed, 0) resets.
EVAL_STREAM_INDEX = 5


def tiny(env, algo="vm3ac", **overrides):
    return resolve_config(env, algo, {**TINY, **overrides})


class ResetRecorder(ArrayEnv):
    """An ArrayEnv that records the seed of every reset."""

    def __init__(self, env):
        super().__init__(env)
        self.seeds = []

    def reset(self, seed=None):
        self.seeds.append(seed)
        return super().reset(seed=seed)


def recording_factory(made):
    """A factory building cn3 recorders (training env first, then the evaluation env)."""

    def factory(config):
        env = ResetRecorder(make_parallel_env(config.train.env, **config.train.env_kwargs))
        made.append(env)
        return env

    return factory


def expected_reset_seeds(seed, eval_seed, episodes):
    """The reset seeds of D-93/D-94 built from the SeedSequence keys directly."""
    ss = np.random.SeedSequence(seed, spawn_key=(EVAL_STREAM_INDEX, eval_seed, 0))
    return np.random.default_rng(ss).integers(0, ENV_SEED_HIGH, size=episodes).tolist()


# ------------------------------------------------------------ fixed evaluation starts
@pytest.mark.parametrize("algo", ["vm3ac", "maddpg", "maven"])
def test_every_evaluation_starts_from_the_same_seeded_resets_for_every_algorithm(tmp_path, algo):
    made = []
    cfg = tiny("cn3", algo, total_steps=20, warmup_steps=5, eval_every=10, eval_episodes=3, seed=2)
    T.train(cfg, tmp_path / "r", recording_factory(made))
    starts = made[1].seeds  # the evaluation env: 3 evaluations (steps 0, 10, 20) x 2 actions
    n_runs = 3 if algo == "maddpg" else 6  # a deterministic policy is executed once (D-146)
    assert starts == expected_reset_seeds(2, 0, 3) * n_runs


def test_two_evaluations_of_the_same_policy_give_identical_returns(tmp_path):
    # warm-up covers the run: the policy never changes, so every row must be the same
    cfg = tiny("cn3", total_steps=30, warmup_steps=100, eval_every=10, eval_episodes=2)
    T.train(cfg, tmp_path / "r")
    header, rows = read_csv(tmp_path / "r" / T.EVALS)
    returns = rows[:, [header.index(h) for h in ("return_mean", "return_std", *R.EVAL_RETURNS)]]
    assert rows[:, 0].tolist() == [0, 10, 20, 30]
    assert np.all(returns == returns[0]) and returns[0, 0] != 0.0
    env = make_array_env("cn3")
    params = T.new_run(cfg, T.env_dims(env)).state.params
    a = T.evaluate_actor(cfg, T.env_dims(env), params, env)
    b = T.evaluate_actor(cfg, T.env_dims(env), params, env)
    for action in ("mean", "sample"):
        assert np.array_equal(a[action].returns, b[action].returns)


def test_eval_seed_selects_another_fixed_set_of_starts(tmp_path):
    made = []
    cfg = tiny("cn3", total_steps=10, warmup_steps=100, eval_every=10, eval_episodes=2, eval_seed=4)
    T.train(cfg, tmp_path / "r", recording_factory(made))
    assert made[1].seeds == expected_reset_seeds(0, 4, 2) * 4
    _, rows = read_csv(tmp_path / "r" / T.EVALS)
    _, res, key = T.evaluate_saved(tmp_path / "r")
    assert key == 4 and res.mean == rows[-1, 2]
    _, other, _ = T.evaluate_saved(tmp_path / "r", eval_seed=0)
    assert other.mean != res.mean
    with pytest.raises(ValueError, match="eval_seed"):
        tiny("cn3", eval_seed=-1)


# ---------------------------------------------------------- step 0 and both actions
@pytest.mark.parametrize(("algo", "eval_action"), [("vm3ac", "sample"), ("ma-sac", "mean")])
def test_rows_report_the_configured_action_and_both_actions_from_the_same_starts(
    tmp_path, algo, eval_action
):
    over = {"total_steps": 10, "warmup_steps": 4, "eval_every": 10, "eval_episodes": 2}
    cfg = tiny("cn3", algo, **over, eval_action=eval_action)
    run = T.train(cfg, tmp_path / "r")
    header, rows = read_csv(tmp_path / "r" / T.EVALS)
    col = {h: rows[:, i] for i, h in enumerate(header)}
    assert col["step"].tolist() == [0, 10]
    assert np.all(np.isnan(rows[0, header.index(T.LOSS_KEYS[0]) :]))  # no update before step 0
    env = make_array_env("cn3")
    seeds = execution_seeds(stream_seed(0, "eval"), 0, run.dims.n_agents)
    untrained = T.new_run(cfg, run.dims).state.params
    for step_row, params in ((0, untrained), (1, run.state.params)):
        for action, prefix in (("mean", "mean_action"), ("sample", "sampled")):
            res = evaluate_policy(
                env, params["actor"], cfg.algo, run.dims, seeds, 2, "zero", action, params
            )
            assert col[f"{prefix}_return_mean"][step_row] == res.mean
            assert col[f"{prefix}_return_std"][step_row] == res.std
    chosen = "mean_action" if eval_action == "mean" else "sampled"
    assert np.array_equal(col["return_mean"], col[f"{chosen}_return_mean"])
    assert np.array_equal(col["return_std"], col[f"{chosen}_return_std"])
    assert not np.array_equal(col["mean_action_return_mean"], col["sampled_return_mean"])


def test_a_deterministic_policy_reports_the_same_return_for_both_actions(tmp_path):
    cfg = tiny("cn3", "maddpg", total_steps=10, warmup_steps=4, eval_every=10, eval_episodes=2)
    T.train(cfg, tmp_path / "r")
    header, rows = read_csv(tmp_path / "r" / T.EVALS)
    mean_col, sampled_col = (header.index(f"{p}_return_mean") for p in ("mean_action", "sampled"))
    assert np.array_equal(rows[:, mean_col], rows[:, sampled_col])


def test_resumed_run_keeps_one_step_zero_row(tmp_path):
    cfg = tiny(PRODUCT, total_steps=12, warmup_steps=4, eval_every=4, eval_episodes=1)
    T.train(cfg, tmp_path / "full")
    half = tiny(PRODUCT, total_steps=6, warmup_steps=4, eval_every=4, eval_episodes=1)
    T.train(half, tmp_path / "half")
    T.resume(tmp_path / "half", total_steps=12, trust_env=True)
    _, a = read_csv(tmp_path / "full" / T.EVALS)
    _, b = read_csv(tmp_path / "half" / T.EVALS)
    assert a[:, 0].tolist() == b[:, 0].tolist() == [0, 4, 8, 12]
    assert np.array_equal(np.delete(a, 1, axis=1), np.delete(b, 1, axis=1), equal_nan=True)


def test_evaluate_says_what_a_return_is(tmp_path, capsys):
    T.train(tiny(PRODUCT, total_steps=4, warmup_steps=2, eval_every=4), tmp_path / "r")
    assert cli.main(["evaluate", str(tmp_path / "r"), "--trust-env"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert "sum over" in record["return"] and "mean reward over agents" in record["return"]
    assert "D-92" in record["return"]


# ------------------------------------------------------------ environment arguments
@pytest.mark.parametrize(
    ("pair", "value"),
    [
        ("continuous_actions=True", True),
        ("N=3", 3),
        ("max_cycles=25", 25),
        ("scale=0.5", 0.5),
        ("mode=fast", "fast"),
        ("name='3'", "3"),
        ("x=None", None),
        ("x=-2", -2),
    ],
)
def test_env_set_reads_python_literals_or_strings(pair, value):
    parsed = R.parse_env_sets([pair])
    assert list(parsed.values()) == [value] and type(parsed[pair.split("=")[0]]) is type(value)


@pytest.mark.parametrize("pair", ["noequals", "=3", "not an id=3", "xs=[1, 2]", "d={'a': 1}"])
def test_env_set_refuses_malformed_pairs_and_containers(pair):
    with pytest.raises(ValueError, match="--env-set"):
        R.parse_env_sets([pair])


def cli_train(out, steps, extra=()):
    return [
        "train", "--env", PRODUCT, "--steps", str(steps), "--out", str(out), "--quiet",
        "--set", "hidden=8", "batch_size=8", "warmup_steps=4", "eval_every=5", "eval_episodes=2",
        *extra,
    ]  # fmt: skip


def test_env_set_round_trips_through_config_json_resume_and_evaluate(tmp_path, capsys):
    env_set = ["--env-set", "n_agents=3", "horizon=4"]
    assert cli.main(cli_train(tmp_path / "full", 20, env_set)) == 0
    assert cli.main(cli_train(tmp_path / "half", 10, env_set)) == 0
    doc = read_json(tmp_path / "half" / "config.json")
    assert doc["train"]["env_kwargs"] == {"n_agents": 3, "horizon": 4}
    assert (
        cli.main(
            ["train", "--resume", str(tmp_path / "half"), "--steps", "20", "--trust-env", "--quiet"]
        )
        == 0
    )
    a, b = read_npz(tmp_path / "full" / T.CHECKPOINT), read_npz(tmp_path / "half" / T.CHECKPOINT)
    for k in a:
        if k.startswith(("state/", "buffer/")):
            assert np.array_equal(a[k], b[k]), k
    assert b["buffer/actions"].shape[0] == 3  # three agents, from the stored arguments
    capsys.readouterr()
    assert cli.main(["evaluate", str(tmp_path / "half"), "--env", PRODUCT]) == 0
    record = json.loads(capsys.readouterr().out)
    _, rows = read_csv(tmp_path / "half" / T.EVALS)
    assert record["return_mean"] == rows[-1, 2]
    _, res, _ = T.evaluate_saved(tmp_path / "half", trust_env=True)
    assert res.lengths.tolist() == [4, 4]  # horizon=4, not the default 1


def test_resume_refuses_env_set(tmp_path, capsys):
    assert cli.main(cli_train(tmp_path / "r", 5)) == 0
    args = ["train", "--resume", str(tmp_path / "r"), "--env-set", "horizon=2", "--quiet"]
    assert cli.main(args) == cli.EXIT_CONFIG
    assert "--env-set" in capsys.readouterr().err


def test_a_run_trained_from_python_with_env_kwargs_is_evaluable_from_the_cli(tmp_path, capsys):
    over = {"total_steps": 10, "warmup_steps": 4, "eval_every": 5, "eval_episodes": 2}
    cfg = tiny("cn3", **over, env_kwargs={"max_cycles": 7})
    T.train(cfg, tmp_path / "r")
    capsys.readouterr()
    assert cli.main(["evaluate", str(tmp_path / "r")]) == 0
    record = json.loads(capsys.readouterr().out)
    _, rows = read_csv(tmp_path / "r" / T.EVALS)
    assert record["return_mean"] == rows[-1, 2]
    _, res, _ = T.evaluate_saved(tmp_path / "r")
    assert res.lengths.tolist() == [7, 7]


def test_env_kwargs_must_be_scalars_with_identifier_keys():
    with pytest.raises(ValueError, match="env_kwargs"):
        tiny("cn3", env_kwargs={"max_cycles": [7]})
    with pytest.raises(ValueError, match="env_kwargs"):
        tiny("cn3", env_kwargs={"not id": 7})
    with pytest.raises(ValueError, match="env_kwargs"):
        tiny("cn3", env_kwargs="max_cycles=7")


# ------------------------------------------------------------- results without checkpoints
def test_a_completed_run_is_readable_from_config_json_and_evals_csv_alone(tmp_path):
    cfg = tiny(PRODUCT, total_steps=20, warmup_steps=4, eval_every=5, env_kwargs={"horizon": 2})
    T.train(cfg, tmp_path / "r")
    run_dir = tmp_path / "r"
    (run_dir / T.CHECKPOINT).unlink()
    for name in (T.CONFIG, T.EVALS):
        assert (run_dir / name).stat().st_size < SMALL_BYTES
    doc = read_json(run_dir / T.CONFIG)
    assert T.RunConfig.from_dict(doc) == cfg
    algo, steps, returns = plot.read_run(run_dir)
    assert algo == "vm3ac" and steps.tolist() == [0, 5, 10, 15, 20] and returns.shape == (5,)


def test_evaluating_a_checkpoint_runs_only_the_asked_action_and_reproduces_its_column(tmp_path):
    cfg = tiny("cn3", total_steps=10, warmup_steps=4, eval_every=10, eval_episodes=2)
    T.train(cfg, tmp_path / "r")
    header, rows = read_csv(tmp_path / "r" / T.EVALS)
    for action, prefix in (("mean", "mean_action"), ("sample", "sampled")):
        made = []
        _, res, _ = T.evaluate_saved(
            tmp_path / "r", eval_action=action, env_factory=recording_factory(made)
        )
        assert made[0].seeds == expected_reset_seeds(0, 0, 2)  # one execution, 2 episodes
        assert res.mean == rows[-1, header.index(f"{prefix}_return_mean")]
