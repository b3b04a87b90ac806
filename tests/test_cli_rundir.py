"""Run directories through the command line: one writer, restartable runs, one-line errors.

Issue 13.  The concurrency, kill and Ctrl-C tests run ``python -m vm3ac_ref``
in real child processes; the others call ``cli.main`` (the same parser,
commands and exit statuses) in this process.
"""

import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vm3ac_ref import cli, rundir
from vm3ac_ref import train as T
from vm3ac_ref.io import from_json_array, json_array, read_json, read_npz, write_json, write_npz

ROOT = Path(__file__).resolve().parents[1]
PRODUCT = "tests.product_game:parallel_env"
TINY = {
    "hidden": "8,8", "batch_size": "8", "warmup_steps": "10", "eval_every": "50",
    "checkpoint_every": "50", "buffer_size": "1000", "eval_episodes": "1",
}  # fmt: skip
# A child process gets this long to reach a given point (it imports numpy,
# pettingzoo and the package first, on a shared machine).
CHILD_TIMEOUT = 60.0
POLL = 0.01  # seconds between two looks at a child's run directory


def train_args(out, steps=100, env=PRODUCT, algo="ma-sac", seed=1, **sets):
    pairs = [f"{k}={v}" for k, v in {**TINY, **sets}.items()]
    return [
        "train", "--env", env, "--algo", algo, "--steps", str(steps), "--seed", str(seed),
        "--out", str(out), "--set", *pairs, "--quiet",
    ]  # fmt: skip


def resume_args(out, steps=None, extra=("--trust-env",)):
    more = [] if steps is None else ["--steps", str(steps)]
    return ["train", "--resume", str(out), *more, *extra, "--quiet"]


def vm3ac_process(args):
    """``python -m vm3ac_ref ARGS`` as a child process (stderr captured)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "vm3ac_ref", *map(str, args)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def vm3ac(args):
    """Run ``python -m vm3ac_ref ARGS`` to the end: ``(exit status, stderr)``."""
    child = vm3ac_process(args)
    _, err = child.communicate(timeout=CHILD_TIMEOUT)
    return child.returncode, err


def wait_for(predicate, child):
    deadline = time.monotonic() + CHILD_TIMEOUT
    while not predicate():
        assert child.poll() is None, child.communicate()[1]
        assert time.monotonic() < deadline, "the child did not get there in time"
        time.sleep(POLL)


def meta(run_dir):
    return from_json_array(read_npz(Path(run_dir) / rundir.CHECKPOINT)["meta"])


def one_error_line(err, status_text="error: "):
    lines = err.strip().splitlines()
    assert len(lines) == 1 and status_text in lines[0] and "Traceback" not in err, err
    return lines[0]


def advised_command(line):
    """The command an error message advises, in backquotes, as arguments."""
    return shlex.split(re.search(r"`([^`]+)`", line).group(1))


def same_run(a, b):
    """The checkpoints of two run directories hold the same networks and buffer, bitwise."""
    x, y = read_npz(Path(a) / rundir.CHECKPOINT), read_npz(Path(b) / rundir.CHECKPOINT)
    keys = [k for k in x if k.startswith(("state/", "buffer/"))]
    assert keys and set(keys) == {k for k in y if k.startswith(("state/", "buffer/"))}
    return all(np.array_equal(x[k], y[k]) for k in keys)


# ------------------------------------------------------------ 1. one writer
def test_a_second_writer_is_refused_and_a_killed_writers_lock_taken_over(tmp_path, capsys):
    out = tmp_path / "r"
    first = vm3ac_process(train_args(out, steps=10**7))  # the writer: another process
    try:
        wait_for(lambda: (out / rundir.CHECKPOINT).exists(), first)
        for args in (train_args(out, steps=100), resume_args(out, steps=100)):
            assert cli.main(args) == cli.EXIT_CONFIG  # the second writer: this process
            line = one_error_line(capsys.readouterr().err)
            assert f"process {first.pid}" in line and "is in use" in line
    finally:
        first.kill()  # kill -9: the lock file stays, with the dead process's PID
        first.communicate(timeout=CHILD_TIMEOUT)
    assert json.loads((out / rundir.LOCK).read_text())["pid"] == first.pid
    (out / ".checkpoint.npz.dead0000.tmp").write_bytes(b"half a checkpoint")  # item 5
    assert cli.main(resume_args(out, steps=meta(out)["step"] + 20)) == 0
    err = capsys.readouterr().err
    assert f"took over the lock of {out} left by process {first.pid}" in err
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.npz", "config.json", "evals.csv"]


def test_two_trainings_started_together_leave_one_whole_run(tmp_path):
    out = tmp_path / "r"
    children = [vm3ac_process(train_args(out, steps=60, seed=s)) for s in (1, 2)]
    results = []
    for c in children:
        _, err = c.communicate(timeout=CHILD_TIMEOUT)
        results.append((c.returncode, err))
    codes = sorted(code for code, _ in results)
    assert codes == [0, cli.EXIT_CONFIG], results
    winner = next(c for c, (code, _) in zip(children, results, strict=True) if code == 0)
    seed = 1 if winner is children[0] else 2
    loser_err = next(err for code, err in results if code != 0)
    assert "is in use" in loser_err or "holds a run" in loser_err, loser_err
    assert read_json(out / "config.json")["train"]["seed"] == seed
    assert meta(out)["config"]["train"]["seed"] == seed and meta(out)["step"] == 60


# ------------------------------------------- 2. restartable before a checkpoint
def test_a_run_killed_before_its_first_checkpoint_resumes(tmp_path):
    out = tmp_path / "r"
    child = vm3ac_process(train_args(out, steps=10**7, checkpoint_every=0))
    try:
        wait_for(lambda: (out / "config.json").exists(), child)
    finally:
        child.kill()
        child.communicate(timeout=CHILD_TIMEOUT)
    assert meta(out)["step"] == 0  # the step-0 checkpoint is written before config.json
    code, err = vm3ac(resume_args(out, steps=60))
    assert code == 0, err
    assert cli.main(train_args(tmp_path / "straight", steps=60)) == 0
    assert same_run(out, tmp_path / "straight")


def test_a_config_json_without_checkpoint_restarts_and_each_message_advises_what_works(
    tmp_path, capsys
):
    out = tmp_path / "r"
    assert cli.main(train_args(out, steps=60)) == 0
    (out / rundir.CHECKPOINT).unlink()  # what a run of today's main killed early leaves
    assert cli.main(resume_args(out, steps=60)) == cli.EXIT_CONFIG
    line = one_error_line(capsys.readouterr().err)
    assert "no checkpoint.npz" in line and "vm3ac train" in line and "same configuration" in line
    assert cli.main(train_args(out, steps=60)) == 0  # the advice: start it again, same config
    assert cli.main(train_args(tmp_path / "straight", steps=60)) == 0
    assert same_run(out, tmp_path / "straight")
    code = cli.main(train_args(out, steps=60, lr=0.01))
    assert code == cli.EXIT_CONFIG  # a different configuration into the run: refused
    advice = advised_command(one_error_line(capsys.readouterr().err))
    assert advice[:4] == ["vm3ac", "train", "--resume", str(out)]
    assert cli.main([*advice[1:], "--steps", "80", "--quiet"]) == 0  # that advice works too
    assert meta(out)["step"] == 80


# -------------------------------------------------------- 3. not a run
@pytest.mark.parametrize("name", ["notes.txt", "evals.csv"])
def test_out_into_a_non_empty_directory_that_is_not_a_run_is_refused(tmp_path, capsys, name):
    out = tmp_path / "mine"
    out.mkdir()
    (out / name).write_text("precious\n")
    assert cli.main(train_args(out)) == cli.EXIT_CONFIG
    line = one_error_line(capsys.readouterr().err)
    # the message names the user's files, not the lock this process took to look
    assert f"{out}: not empty and not a run directory (it holds {name})" in line
    assert sorted(p.name for p in out.iterdir()) == [name]
    assert (out / name).read_text() == "precious\n"


# ------------------------------------------- 4. resume compares what it reads
def test_resume_refuses_an_edited_config_json_naming_the_fields(tmp_path, capsys):
    out = tmp_path / "r"
    assert cli.main(train_args(out, steps=50)) == 0
    doc = read_json(out / "config.json")
    doc["algo"]["lr"] = 0.5
    doc["train"]["blas_threads"] = 2  # part of the run's identity too (item 14)
    write_json(out / "config.json", doc)
    before = (out / "config.json").read_bytes()
    assert cli.main(resume_args(out, steps=60)) == cli.EXIT_CONFIG
    line = one_error_line(capsys.readouterr().err)
    assert "algo.lr (0.5 vs 0.0003)" in line and "train.blas_threads (2 vs 1)" in line
    assert (out / "config.json").read_bytes() == before and meta(out)["step"] == 50


def test_resume_refuses_a_checkpoint_of_another_run_copied_in(tmp_path, capsys):
    assert cli.main(train_args(tmp_path / "a", steps=50)) == 0
    assert cli.main(train_args(tmp_path / "b", steps=50, algo="maddpg", seed=4)) == 0
    (tmp_path / "b" / rundir.CHECKPOINT).replace(tmp_path / "a" / rundir.CHECKPOINT)
    assert cli.main(resume_args(tmp_path / "a", steps=60)) == cli.EXIT_CONFIG
    line = one_error_line(capsys.readouterr().err)
    assert "algo.algo ('ma-sac' vs 'maddpg')" in line and "train.seed (1 vs 4)" in line


# ----------------------------------------------------------- 5. temporaries
def test_training_removes_stale_temporaries_and_keeps_other_files(tmp_path):
    out = tmp_path / "r"
    out.mkdir()
    (out / ".checkpoint.npz.k1.tmp").write_bytes(b"x" * 1000)
    (out / ".evals.csv.k2.tmp").write_text("step")
    assert rundir.classify(out) == rundir.EMPTY
    assert cli.main(train_args(out, steps=50)) == 0
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.npz", "config.json", "evals.csv"]


# --------------------------------------------------- 6. files are data, not code
def crafted_run(tmp_path, env_name="os:abort"):
    """A real run whose checkpoint and config.json name the environment ``env_name``."""
    out = tmp_path / "crafted"
    assert cli.main(train_args(out, steps=50)) == 0
    arrays = read_npz(out / rundir.CHECKPOINT)
    m = from_json_array(arrays["meta"])
    m["config"]["train"]["env"] = env_name
    write_npz(out / rundir.CHECKPOINT, {**arrays, "meta": json_array(m)})
    doc = read_json(out / "config.json")
    doc["train"]["env"] = env_name
    write_json(out / "config.json", doc)
    return out


def test_a_module_attr_env_read_from_a_file_is_not_imported(tmp_path):
    out = crafted_run(tmp_path)
    for args in (["evaluate", out], ["train", "--resume", out, "--steps", "60"]):
        code, err = vm3ac(args)
        assert code == cli.EXIT_CONFIG, (code, err)  # not -SIGABRT: os.abort was never called
        line = one_error_line(err)
        assert "'os:abort', a 'module:attr' factory" in line and "--trust-env" in line


def test_a_module_attr_env_runs_when_given_again_or_trusted(tmp_path, capsys):
    out = tmp_path / "r"
    assert cli.main(train_args(out, steps=50)) == 0
    assert cli.main(["evaluate", str(out)]) == cli.EXIT_CONFIG
    assert "--trust-env" in capsys.readouterr().err
    assert cli.main(["evaluate", str(out), "--env", PRODUCT]) == 0
    assert cli.main(["evaluate", str(out), "--trust-env"]) == 0
    assert cli.main(["evaluate", str(out), "--env", "cn3"]) == cli.EXIT_CONFIG
    assert "trained on 'tests.product_game:parallel_env'" in capsys.readouterr().err
    assert cli.main(resume_args(out, steps=60, extra=["--env", PRODUCT])) == 0
    assert meta(out)["step"] == 60


# ------------------------------------------------------ 12. one-line errors
def damage(path, how):
    data = path.read_bytes()
    if how == "truncate":
        path.write_bytes(data[: len(data) // 3])
    else:  # the same length, a run of zeros over the first array's header and data
        path.write_bytes(data[:100] + b"\0" * 400 + data[500:])


@pytest.mark.parametrize("how", ["truncate", "zero"])
def test_a_damaged_checkpoint_is_one_line_exit_2(tmp_path, capsys, how):
    out = tmp_path / "r"
    assert cli.main(train_args(out, steps=50)) == 0
    damage(out / rundir.CHECKPOINT, how)
    for args in (["evaluate", str(out), "--trust-env"], resume_args(out, steps=60)):
        assert cli.main(args) == cli.EXIT_CONFIG
        assert f"{out / rundir.CHECKPOINT}: " in one_error_line(capsys.readouterr().err)


def test_out_that_is_a_file_or_under_one_is_refused_before_the_environment(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    for out, what in ((tmp_path / "f", "is a file"), (tmp_path / "f" / "r", "lies under")):
        # the environment cannot even be imported: the --out check comes first
        assert cli.main(train_args(out, env="no_such_module_xyz:env")) == cli.EXIT_CONFIG
        assert f"{out}: {what}" in one_error_line(capsys.readouterr().err)
    assert (tmp_path / "f").read_text() == "x"


@pytest.mark.skipif(not os.path.isdir("/sys/kernel"), reason="needs Linux sysfs")
def test_out_that_cannot_be_created_is_refused(capsys):
    assert cli.main(train_args("/sys/kernel/vm3ac-run")) == cli.EXIT_CONFIG
    assert "cannot create the run directory" in one_error_line(capsys.readouterr().err)


def test_an_env_that_is_not_a_factory_is_one_line_exit_2(tmp_path, capsys):
    assert cli.main(train_args(tmp_path / "r", env="math:sqrt")) == cli.EXIT_CONFIG
    line = one_error_line(capsys.readouterr().err)
    assert "'math:sqrt': calling it as a ParallelEnv factory failed" in line
    assert not (tmp_path / "r").exists()  # created for the lock, removed again


@pytest.mark.parametrize(
    ("pair", "part"),
    [
        ("hidden=100000,100000,100000", r"networks \(hidden=\(100000, 100000, 100000\)\)"),
        ("batch_size=10000000000", r"a batch \(batch_size=10000000000\)"),
        ("buffer_size=100000000000", r"replay buffer \(buffer_size=100000000000\)"),
    ],
)
def test_a_configuration_that_cannot_fit_in_memory_is_refused(tmp_path, capsys, pair, part):
    assert cli.main(train_args(tmp_path / "r", **dict([pair.split("=")]))) == cli.EXIT_CONFIG
    line = one_error_line(capsys.readouterr().err)
    assert re.search(rf"needs at least .*{part}.* is available", line), line
    assert not (tmp_path / "r").exists()


def test_a_memory_error_is_one_line_exit_2(tmp_path, capsys, monkeypatch):
    def no_memory(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(T, "train", no_memory)
    assert cli.main(train_args(tmp_path / "r")) == cli.EXIT_CONFIG
    line = one_error_line(capsys.readouterr().err)
    assert "out of memory; reduce buffer_size, hidden or batch_size" in line


def test_plot_of_a_run_without_algo_is_one_line_exit_2(tmp_path, capsys):
    run = tmp_path / "r"
    assert cli.main(train_args(run, steps=50)) == 0
    doc = read_json(run / "config.json")
    del doc["algo"]["algo"]
    write_json(run / "config.json", doc)
    assert cli.main(["plot", str(run), "--out", str(tmp_path / "c.png")]) == cli.EXIT_CONFIG
    line = one_error_line(capsys.readouterr().err)
    assert f"{run / 'config.json'}: expected the field algo.algo" in line


def test_ctrl_c_writes_a_checkpoint_at_the_current_step_and_exits_130(tmp_path):
    out = tmp_path / "r"
    child = vm3ac_process(train_args(out, steps=10**7))
    try:
        wait_for(lambda: meta_step_at_least(out, 50), child)
        child.send_signal(signal.SIGINT)
        _, err = child.communicate(timeout=CHILD_TIMEOUT)
    finally:
        child.kill()
    assert child.returncode == cli.EXIT_INTERRUPTED, err
    line = one_error_line(err, "interrupted")
    step = int(re.search(r"at step (\d+)", line).group(1))
    assert meta(out)["step"] == step
    advice = advised_command(line)
    assert advice[:4] == ["vm3ac", "train", "--resume", str(out)]
    assert cli.main([*advice[1:], "--steps", str(step + 30), "--quiet"]) == 0
    assert cli.main(train_args(tmp_path / "straight", steps=step + 30)) == 0
    assert same_run(out, tmp_path / "straight")  # the checkpoint was exact


def meta_step_at_least(out, step):
    try:
        return meta(out)["step"] >= step
    except (OSError, ValueError, KeyError):
        return False
