"""vm3ac_ref.cli and vm3ac_ref.plot: the commands, their errors, the curves' statistics."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from vm3ac_ref import cli, plot
from vm3ac_ref import train as T
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.io import from_json_array, read_csv, read_json, read_npz, write_csv, write_json

PRODUCT = "tests.product_game:parallel_env"
NAN_GAME = "tests.product_game:nan_reward_game"
TINY_SETS = ["--set", "hidden=8", "batch_size=8", "--set", "warmup_steps=10", "eval_every=20"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
# t_band against scipy.stats.t.interval: both are a handful of float operations.
BAND_RTOL = 1e-12


def train_args(out, steps=40, env=PRODUCT, algo="ma-sac", extra=()):
    return [
        "train", "--env", env, "--algo", algo, "--steps", str(steps), "--seed", "3",
        "--out", str(out), *TINY_SETS, *extra, "--quiet",
    ]  # fmt: skip


def checkpoint_step(run_dir):
    return from_json_array(read_npz(run_dir / T.CHECKPOINT)["meta"])["step"]


# ------------------------------------------------------------------ parsing
def test_parse_sets_reads_pairs_and_refuses_a_field_given_twice():
    """One field, one name (issue 24 item 6): before, the later pair silently won."""
    assert cli.parse_sets(["a=1", "hidden=16,16"]) == {"a": "1", "hidden": "16,16"}
    with pytest.raises(ValueError, match="expected field=value"):
        cli.parse_sets(["novalue"])
    for pairs in (["lr=0.1", "algo.lr=0.2"], ["lr=0.1", "lr=0.2"], ["train.seed=1", "seed=2"]):
        with pytest.raises(ValueError, match=rf"--set '{pairs[1]}': the field \w+ is given twice"):
            cli.parse_sets(pairs)
    with pytest.raises(ValueError, match="eval_every is given twice"):
        cli.parse_sets(["eval_every=10", "train.eval_every=20"])


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--set", "lr=0.1", "algo.lr=0.2"], "--set 'algo.lr=0.2': the field lr is given twice"),
        (["--set", "lr=0.1", "--set", "lr=0.2"], "--set 'lr=0.2': the field lr is given twice"),
        (
            ["--env-set", "max_cycles=5", "max_cycles=6"],
            "'max_cycles=6': max_cycles is given twice",
        ),
    ],
)
def test_train_refuses_two_values_for_one_field(tmp_path, capsys, argv, named):
    out = tmp_path / "r"
    status = cli.main(["train", "--env", "cn3", "--steps", "10", "--out", str(out), *argv])
    assert status == cli.EXIT_CONFIG and not out.exists()
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and named in err, err


def test_set_is_repeatable_with_several_pairs_per_flag():
    args = cli.build_parser().parse_args(
        ["train", "--env", "cn3", "--out", "x", "--set", "a=1", "b=2", "--set", "c=3"]
    )
    assert args.set == ["a=1", "b=2", "c=3"]


# -------------------------------------------------------------------- train
def test_train_writes_the_resolved_config_and_evaluation_rows(tmp_path):
    out = tmp_path / "r"
    assert cli.main(train_args(out)) == 0
    doc = read_json(out / "config.json")
    assert doc["seed"] == 3 and doc["algo"]["algo"] == "ma-sac"
    assert doc["train"]["total_steps"] == 40 and doc["algo"]["hidden"] == [8]
    assert doc["algo"]["batch_size"] == 8 and doc["train"]["warmup_steps"] == 10
    header, rows = read_csv(out / "evals.csv")
    assert header[:4] == ["step", "wall_time", "return_mean", "return_std"]
    assert rows[:, 0].tolist() == [0, 20, 40]  # step 0 first (D-173)
    assert checkpoint_step(out) == 40


def test_resume_via_cli_equals_training_straight_through(tmp_path):
    assert cli.main(train_args(tmp_path / "a", steps=30)) == 0
    assert (
        cli.main(
            ["train", "--resume", str(tmp_path / "a"), "--steps", "60", "--trust-env", "--quiet"]
        )
        == 0
    )
    assert cli.main(train_args(tmp_path / "b", steps=60)) == 0
    a, b = read_npz(tmp_path / "a" / T.CHECKPOINT), read_npz(tmp_path / "b" / T.CHECKPOINT)
    for k in a:
        if k.startswith(("state/", "buffer/")):
            assert np.array_equal(a[k], b[k]), k
    assert read_json(tmp_path / "a" / "config.json")["train"]["total_steps"] == 60


def test_resume_refuses_configuration_changes(tmp_path, capsys):
    assert cli.main(train_args(tmp_path / "a", steps=20)) == 0
    code = cli.main(["train", "--resume", str(tmp_path / "a"), "--set", "lr=1", "--quiet"])
    assert code == cli.EXIT_CONFIG
    assert "only --steps may change" in capsys.readouterr().err


def test_progress_line_goes_to_stderr(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(T, "PROGRESS_INTERVAL", 0.0)
    args = [a for a in train_args(tmp_path / "r", steps=20) if a != "--quiet"]
    assert cli.main(args) == 0
    err = capsys.readouterr().err
    assert "step 20/20" in err and "steps/s" in err and "ETA" in err and "last eval return" in err


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"--env": "no-such-env"}, "unknown environment 'no-such-env'"),
        ({"extra": ["--set", "bogus=1"]}, "unknown field"),
        ({"extra": ["--set", "updates_per_block=many"]}, "updates_per_block: cannot read 'many'"),
        ({"extra": ["--set", "tau=2"]}, r"tau: expected in \(0, 1\]"),
        ({"--steps": "0"}, "total_steps: expected > 0"),
    ],
)
def test_bad_configuration_exits_2_before_any_work(tmp_path, capsys, change, match):
    out = tmp_path / "r"
    args = train_args(out, env=change.get("--env", PRODUCT), extra=change.get("extra", ()))
    if "--steps" in change:
        args[args.index("--steps") + 1] = change["--steps"]
    assert cli.main(args) == cli.EXIT_CONFIG
    assert re.search(match, capsys.readouterr().err)
    assert not out.exists()


def test_unknown_algorithm_is_refused_by_the_parser(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(train_args(tmp_path / "r", algo="no-such-algo"))
    assert exit_info.value.code == 2
    assert "invalid choice: 'no-such-algo'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_a_nan_reward_exits_1_naming_quantity_step_and_agent(tmp_path, capsys):
    # the step-0 evaluation (1 episode, mean and sampled action) takes 6 steps of the
    # evaluation env, whose 8th step (the bad one) is never reached
    extra = ["--set", "checkpoint_every=3", "eval_episodes=1"]
    args = train_args(tmp_path / "r", env=NAN_GAME, extra=extra)
    assert cli.main(args) == cli.EXIT_STOPPED
    err = capsys.readouterr().err
    assert "non-finite reward at step 8, agent 'agent_1'" in err
    assert checkpoint_step(tmp_path / "r") == 6


@pytest.mark.parametrize(
    ("algo", "pair", "match"),
    [
        (
            "maddpg",
            "z_dim=3",
            r"override 'z_dim': unknown field for MADDPGConfig \(algo 'maddpg'\)",
        ),
        ("maddpg", "beta=0.1", r"override 'beta': unknown field for MADDPGConfig"),
        ("maven", "z_dim=3", r"override 'z_dim': unknown field for MAVENConfig"),
        ("maven", "n_categories=1", r"MAVENConfig.n_categories: expected an int >= 2, got 1"),
        ("maven", "latent_policy=bandit", r"MAVENConfig.latent_policy: expected one of"),
        ("vm3ac", "explore_sigma=0.2", r"override 'explore_sigma': unknown field for VM3ACConfig"),
    ],
)
def test_a_field_the_algorithm_does_not_have_exits_2(tmp_path, capsys, algo, pair, match):
    out = tmp_path / "r"
    assert cli.main(train_args(out, algo=algo, extra=["--set", pair])) == cli.EXIT_CONFIG
    assert re.search(match, capsys.readouterr().err)
    assert not out.exists()


@pytest.mark.parametrize("algo", ["maddpg", "maven"])
def test_baselines_train_resume_and_evaluate_via_the_cli(tmp_path, capsys, algo):
    assert cli.main(train_args(tmp_path / "a", steps=20, algo=algo)) == 0
    assert (
        cli.main(
            ["train", "--resume", str(tmp_path / "a"), "--steps", "40", "--trust-env", "--quiet"]
        )
        == 0
    )
    assert cli.main(train_args(tmp_path / "b", steps=40, algo=algo)) == 0
    a, b = read_npz(tmp_path / "a" / T.CHECKPOINT), read_npz(tmp_path / "b" / T.CHECKPOINT)
    assert set(a) == set(b)
    for k in a:
        if k.startswith(("state/", "buffer/")):
            assert np.array_equal(a[k], b[k]), k
    assert read_json(tmp_path / "a" / "config.json")["algo"]["algo"] == algo
    capsys.readouterr()
    assert (
        cli.main(
            ["evaluate", str(tmp_path / "a"), "--trust-env", "--exec-z", "zero", "independent"]
        )
        == 0
    )
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    _, rows = read_csv(tmp_path / "a" / "evals.csv")
    assert [r["exec_z"] for r in lines] == ["zero", "independent"]
    assert lines[0]["step"] == 40 and lines[0]["return_mean"] == rows[-1, 2]


# ----------------------------------------------------------------- evaluate
def test_evaluate_prints_one_json_line_per_mode(tmp_path, capsys):
    out = tmp_path / "r"
    assert cli.main(train_args(out, steps=40, algo="vm3ac", extra=["--set", "z_dim=2"])) == 0
    capsys.readouterr()
    assert cli.main(["evaluate", str(out), "--env", PRODUCT]) == 0
    default = json.loads(capsys.readouterr().out)
    _, rows = read_csv(out / "evals.csv")
    assert default["step"] == 40 and default["eval_seed"] == 0
    assert default["return_mean"] == rows[-1, 2]  # the last in-training evaluation, reproduced
    modes = ["zero", "shared_seed", "independent"]
    assert (
        cli.main(["evaluate", str(out), "--env", PRODUCT, "--episodes", "3", "--exec-z", *modes])
        == 0
    )
    lines = [json.loads(s) for s in capsys.readouterr().out.splitlines()]
    assert [r["exec_z"] for r in lines] == modes and {r["episodes"] for r in lines} == {3}


def test_evaluate_without_a_checkpoint_is_an_error(tmp_path, capsys):
    assert cli.main(["evaluate", str(tmp_path)]) == cli.EXIT_CONFIG
    assert "no checkpoint.npz" in capsys.readouterr().err


def test_golden_commands_are_reachable_from_vm3ac(tmp_path, capsys):
    stem = str(tmp_path / "trace")
    args = ["golden", "export", "--out", stem, "--steps", "1", "--set", "hidden=8", "batch_size=4"]
    assert cli.main(args) == 0
    assert (tmp_path / "trace.npz").is_file() and (tmp_path / "trace.json").is_file()
    assert cli.main(["golden", "compare", stem, stem]) == 0
    assert "PASS" in capsys.readouterr().out


def test_python_dash_m_runs_the_cli():
    done = subprocess.run(
        [sys.executable, "-m", "vm3ac_ref", "--help"], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0 and "train" in done.stdout and "evaluate" in done.stdout


# --------------------------------------------------------------------- plot
def fake_run(directory, algo, steps, returns):
    directory.mkdir()
    write_json(directory / "config.json", resolve_config("cn3", algo).to_dict())
    rest = [np.nan] * (len(T.EVAL_HEADER) - 4)
    rows = [[s, 0.0, r, 0.0, *rest] for s, r in zip(steps, returns, strict=True)]
    write_csv(directory / "evals.csv", T.EVAL_HEADER, rows)
    return directory


def test_t_band_is_scipys_t_interval():
    r = np.random.default_rng(0).normal(size=(5, 7))  # (R, E)
    mean, lo, hi = plot.t_band(r)
    ref_lo, ref_hi = stats.t.interval(0.95, 4, loc=r.mean(0), scale=stats.sem(r, axis=0))
    np.testing.assert_allclose(mean, r.mean(0), rtol=BAND_RTOL)
    np.testing.assert_allclose(lo, ref_lo, rtol=BAND_RTOL)
    np.testing.assert_allclose(hi, ref_hi, rtol=BAND_RTOL)
    one = plot.t_band(r[:1])
    assert all(np.array_equal(v, r[0]) for v in one)
    with pytest.raises(ValueError, match="shape"):
        plot.t_band(np.zeros(3))


def test_curves_group_by_algorithm_at_common_steps(tmp_path):
    runs = [
        fake_run(tmp_path / "a0", "vm3ac", [10, 20, 30], [1.0, 2.0, 3.0]),
        fake_run(tmp_path / "a1", "vm3ac", [10, 20], [3.0, 4.0]),
        fake_run(tmp_path / "b0", "ma-sac", [10, 20], [0.5, 0.25]),
    ]
    curves = {c.algo: c for c in plot.group_curves(runs)}
    assert sorted(curves) == ["ma-sac", "vm3ac"]
    v = curves["vm3ac"]
    assert v.steps.tolist() == [10, 20] and v.n_runs == 2
    assert v.mean.tolist() == [2.0, 3.0]
    half = stats.t.ppf(0.975, 1) * np.std([1.0, 3.0], ddof=1) / np.sqrt(2)
    np.testing.assert_allclose(v.hi - v.mean, [half, half], rtol=BAND_RTOL)
    assert np.array_equal(curves["ma-sac"].lo, curves["ma-sac"].mean)  # one run: no band
    with pytest.raises(ValueError, match="run directory"):
        plot.group_curves([tmp_path])


def test_plot_writes_a_png(tmp_path):
    runs = [fake_run(tmp_path / f"s{k}", "vm3ac", [10, 20], [k, k + 1.0]) for k in range(3)]
    out = tmp_path / "curves.png"
    assert cli.main(["plot", *map(str, runs), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC


def test_plot_without_matplotlib_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    run = fake_run(tmp_path / "s", "vm3ac", [10], [1.0])
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    code = cli.main(["plot", str(run), "--out", str(tmp_path / "c.png")])
    assert code == cli.EXIT_CONFIG
    assert "pip install vm3ac-ref[plot]" in capsys.readouterr().err
    assert not (tmp_path / "c.png").exists()


@pytest.mark.parametrize(
    ("pair", "named"),
    [("bogus=1", "bogus=1 (TypeError"), ("n_agents=2.5", "n_agents=2.5 (TypeError")],
)
@pytest.mark.parametrize("command", ["train", "baseline"])
def test_env_set_values_the_constructor_refuses_are_one_line_exit_2(
    tmp_path, capsys, command, pair, named
):
    """Issue 24 item 5: these were tracebacks with exit status 1 (the non-finite status)."""
    out = tmp_path / "r"
    argv = {
        "train": ["train", "--env", "cn3", "--steps", "10", "--out", str(out), "--quiet"],
        "baseline": ["baseline", "--env", "cn3", "--episodes", "1", "--policy", "zero"],
    }[command]
    assert cli.main([*argv, "--env-set", pair]) == cli.EXIT_CONFIG
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"vm3ac {command}: error: environment 'cn3' refused the arguments")
    assert f"--env-set {named}" in err and not captured.out and not out.exists()
