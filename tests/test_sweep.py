"""vm3ac_ref.sweep: expanding a spec, planning runs, and the local backend end to end.

The end-to-end tests train tiny networks on cn3 for a few hundred steps (a
few seconds per run, mostly the child's start-up).  They check what a sweep
promises: every run completes and is exactly ``vm3ac train``'s, complete runs
are skipped, a sweep killed with SIGKILL and started again resumes and ends
bitwise where an uninterrupted sweep ends, a failed run is reported and does
not stop the others, and ``--dry-run`` only lists.
"""

import dataclasses
import fcntl
import io
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vm3ac_ref import cli, rundir, sweep, sweep_spec
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.io import json_array, read_csv, read_json, write_csv, write_json, write_npz
from vm3ac_ref.run import EVAL_HEADER

TINY_SET = """
[set]
hidden = [16, 16]
batch_size = 32
buffer_size = 1000
warmup_steps = 50
eval_every = 100
eval_episodes = 2
checkpoint_every = 100
"""
EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
# Seconds to wait for a killed sweep's runs to die (they get SIGKILL at once).
KILL_WAIT = 20.0
# Seconds to wait for a killable mid-run state (a checkpoint of an unfinished run).
START_WAIT = 120.0


def write_spec(directory: Path, body: str, name: str = "spec.toml") -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / name
    path.write_text(body + TINY_SET)
    return path


def spec_body(root="runs", steps=200, algos=("vm3ac", "ma-sac"), seeds=2, extra=""):
    algo_list = ", ".join(f'"{a}"' for a in algos)
    return (
        f'root = "{root}"\ntotal_steps = {steps}\nseeds = {seeds}\nenvs = ["cn3"]\n'
        f"algos = [{algo_list}]\n{extra}"
    )


def evals_without_time(run_dir: Path) -> list[list[str]]:
    """evals.csv as text cells, the wall_time column left out (bitwise comparison)."""
    lines = (run_dir / "evals.csv").read_text().splitlines()
    header = lines[0].split(",")
    keep = [i for i, h in enumerate(header) if h != "wall_time"]
    return [[row.split(",")[i] for i in keep] for row in lines]


def run_cli(*argv, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "vm3ac_ref", *argv],
        capture_output=True, text=True, cwd=cwd, check=False,
    )  # fmt: skip


# ------------------------------------------------------------------ expansion
def test_cli_value_reads_back_through_the_config_parser():
    assert sweep_spec.cli_value([64, 64]) == "64,64" and sweep_spec.cli_value(True) == "True"
    assert sweep_spec.cli_value(0.05) == "0.05" and sweep_spec.cli_value(3) == "3"
    cfg = resolve_config("cn3", "vm3ac", {"hidden": sweep_spec.cli_value([64, 32])}, training=True)
    assert cfg.algo.hidden == (64, 32)
    with pytest.raises(ValueError, match="expected a number"):
        sweep_spec.cli_value({"a": 1})


def test_expand_names_every_combination_in_spec_order(tmp_path):
    body = spec_body(seeds=2) + '[grid]\nbeta = [0.0, 0.05]\n"env.max_cycles" = [25]\n'
    s = sweep_spec.load_spec(write_spec(tmp_path, body))
    names = [r.name for r in s.runs]
    assert names == [
        f"cn3-max_cycles=25/{a}-beta={b}/s{seed}"
        for a in ("vm3ac", "ma-sac")
        for b in ("0.0", "0.05")
        for seed in (0, 1)
    ]
    run = s.runs[0]
    assert run.out == tmp_path / "runs" / names[0]
    assert run.config["algo"]["beta"] == 0.0 and run.config["algo"]["hidden"] == [16, 16]
    assert run.config["train"]["env_kwargs"] == {"max_cycles": 25}
    argv = run.train_argv()
    assert argv[argv.index("--env-set") + 1 :] == ["max_cycles=25"]
    assert "beta=0.0" in argv and "hidden=16,16" in argv


def test_expand_runs_one_configuration_once_under_its_first_name(tmp_path):
    # Fig. 4's shape: VM3-AC at the preset beta (0.1 for cn3) and a beta axis containing it.
    body = (
        'root = "r"\ntotal_steps = 200\nseeds = [3]\n'
        '[[group]]\nenvs = ["cn3"]\nalgos = ["vm3ac", "vm3ac-z0"]\n'
        '[[group]]\nenvs = ["cn3"]\nalgos = ["vm3ac"]\ngrid = { beta = [0.0, 0.1] }\n'
    )
    s = sweep_spec.load_spec(write_spec(tmp_path, body))
    assert [r.name for r in s.runs] == [
        "cn3/vm3ac/s3", "cn3/vm3ac-z0/s3", "cn3/vm3ac-beta=0.0/s3"
    ]  # fmt: skip
    assert s.duplicates == (("cn3/vm3ac-beta=0.1/s3", "cn3/vm3ac/s3"),)


@pytest.mark.parametrize(
    ("body", "message"),
    [
        (spec_body() + "colour = 1\n", "unknown key"),
        (spec_body(steps=150), "not a multiple of eval_every"),
        (spec_body(seeds=0), "seeds = 0"),
        (spec_body() + "[grid]\nseed = [1]\n", "set by the spec's own keys"),
        (spec_body() + "[grid]\nno_such_field = [1]\n", "unknown field"),
        ('total_steps = 100\nseeds = 1\nenvs = ["cn3"]\nalgos = ["vm3ac"]\n', "'root'"),
        ('root = "r"\nseeds = 1\nenvs = ["cn3"]\nalgos = ["vm3ac"]\n', "'total_steps'"),
        ('root = "r"\ntotal_steps = 100\nseeds = 1\n[[group]]\nenvs = ["cn3"]\n', "'algos'"),
    ],
)
def test_expand_refuses_a_bad_spec_before_any_work(tmp_path, body, message):
    with pytest.raises(ValueError, match=message):
        sweep_spec.load_spec(write_spec(tmp_path, body))
    assert not (tmp_path / "runs").exists() and not (tmp_path / "r").exists()


def test_two_configurations_under_one_name_are_an_error(tmp_path):
    body = (
        'root = "r"\ntotal_steps = 200\nseeds = 1\nenvs = ["cn3"]\nalgos = ["vm3ac"]\n'
        "[[group]]\nset = { lr = 0.001 }\n[[group]]\nset = { lr = 0.002 }\n"
    )
    with pytest.raises(ValueError, match="both named cn3/vm3ac/s0"):
        sweep_spec.load_spec(write_spec(tmp_path, body))


def test_resume_trusts_a_module_attr_environment_the_spec_names():
    args = dict(out=Path("r"), aside=Path("a"), algo="ma-sac", seed=0, total_steps=100)
    mpe = sweep_spec.RunSpec(
        "n", env="mpe2:simple_spread_v4", sets=(), env_sets=(), config={}, **args
    )
    cn3 = sweep_spec.RunSpec("n", env="cn3", sets=(), env_sets=(), config={}, **args)
    assert mpe.resume_argv()[-1] == "--trust-env" and "--trust-env" not in cn3.resume_argv()
    assert cn3.resume_argv() == ["train", "--resume", "r", "--steps", "100", "--quiet"]


def test_select_keeps_the_runs_matching_a_glob(tmp_path):
    s = sweep_spec.load_spec(write_spec(tmp_path, spec_body()))
    assert [r.name for r in sweep.select(s.runs, ["*/ma-sac/*"])] == [
        "cn3/ma-sac/s0", "cn3/ma-sac/s1"
    ]  # fmt: skip


# ------------------------------------------------------------------- planning
def eval_rows(last_step: int) -> list[list[float]]:
    """Evaluation rows at steps 0, 100, ..., last_step (EVAL_HEADER long, NaN losses)."""
    width = len(EVAL_HEADER)
    return [
        [s, 0.5 * s, -1.0, 0.0] + [float("nan")] * (width - 4) for s in range(0, last_step + 1, 100)
    ]


def fake_run(run, last_step, config=None, checkpoint=None, rows=None) -> None:
    """A run directory by hand: config.json (the spec's unless given), evals up to last_step.

    ``checkpoint``: the step of a checkpoint.npz (meta and the evaluation rows up to it).
    """
    run.out.mkdir(parents=True)
    write_json(run.out / "config.json", config or run.config)
    write_csv(run.out / "evals.csv", EVAL_HEADER, rows or eval_rows(last_step))
    if checkpoint is not None:
        meta = {"step": checkpoint, "config": config or run.config}
        evals = np.array(eval_rows(checkpoint), dtype=np.float64)
        write_npz(run.out / "checkpoint.npz", {"meta": json_array(meta), "evals": evals})


def test_plan_reads_each_state_of_a_run_directory(tmp_path):
    """Complete only when the checkpoint holds total_steps and the files agree (issue 24 item 1).

    On the code before issue 24, directories 5, 6 and 8 were "complete" (their evals.csv
    reaches 200): 5 has no checkpoint, 6 has one at step 100 (killed between the final row
    and the final checkpoint), 8 has the temporary file of an interrupted write.
    """
    runs = sweep_spec.load_spec(write_spec(tmp_path, spec_body(algos=("vm3ac",), seeds=10))).runs
    fake_run(runs[0], 200, checkpoint=200)
    fake_run(runs[1], 100, checkpoint=107)
    fake_run(runs[2], 100)
    other = {**runs[3].config, "algo": {**runs[3].config["algo"], "beta": 0.5}}
    fake_run(runs[3], 200, config=other)
    fake_run(runs[5], 200)
    fake_run(runs[6], 200, checkpoint=100)
    fake_run(runs[7], 200, checkpoint=200)
    (runs[7].out / "evals.csv").unlink()
    fake_run(runs[8], 200, checkpoint=200)
    (runs[8].out / ".checkpoint.npz.k7.tmp").write_bytes(b"PK")
    changed = eval_rows(200)
    changed[1][2] = -2.0
    fake_run(runs[9], 200, checkpoint=200, rows=changed)
    plans = [sweep.plan_run(r) for r in runs]
    assert [p.action for p in plans] == [
        "complete", "resume", "restart", "conflict", "start",
        "restart", "resume", "resume", "resume", "resume",
    ]  # fmt: skip
    assert plans[1].steps_done == 107 and plans[1].steps_to_do == 200 - 107
    assert "algo.beta (run 0.5, spec 0.1)" in plans[3].detail
    assert plans[6].steps_done == 100 and "checkpoint at step 100 of 200" in plans[6].detail
    assert plans[7].steps_to_do == 0 and "evals.csv is missing" in plans[7].detail
    assert ".checkpoint.npz.k7.tmp" in plans[8].detail
    assert "differs from the checkpoint's 3 rows" in plans[9].detail
    longer = {**runs[0].config, "train": {**runs[0].config["train"], "total_steps": 999}}
    write_json(runs[0].out / "config.json", longer)
    assert sweep.plan_run(runs[0]).action == "complete"  # only total_steps differs
    assert plans[7].argv() == runs[7].resume_argv(200)


def test_plan_refuses_what_the_childs_own_checks_refuse(tmp_path):
    """A directory vm3ac train would refuse is a conflict, with the child's own message."""
    runs = sweep_spec.load_spec(write_spec(tmp_path, spec_body(algos=("vm3ac",), seeds=3))).runs
    runs[0].out.mkdir(parents=True)
    (runs[0].out / "notes.txt").write_text("mine")  # not a run: vm3ac train refuses it
    runs[1].out.parent.mkdir(parents=True, exist_ok=True)
    runs[1].out.write_text("a file")  # --out is a file
    fake_run(runs[2], 200, checkpoint=200)
    doc = read_json(runs[2].out / "config.json")
    write_json(runs[2].out / "config.json", {**doc, "seed": 99})  # edited: a resume refuses it
    plans = [sweep.plan_run(r) for r in runs]
    assert [p.action for p in plans] == ["conflict"] * 3
    with pytest.raises(ValueError) as refused:
        rundir.check_new_run(runs[0].out, runs[0].config)
    assert plans[0].detail == str(refused.value)
    assert "is a file" in plans[1].detail
    assert "seed (99 vs 2)" in plans[2].detail


# ----------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """experiments/smoke.toml (4 runs) run to completion once through the CLI, in a tmp dir.

    Returns (spec, its runs, the CompletedProcess).
    """
    d = tmp_path_factory.mktemp("sweep")
    spec = d / "smoke.toml"
    spec.write_text((EXPERIMENTS / "smoke.toml").read_text())
    res = run_cli("sweep", str(spec), "--jobs", "2")
    return spec, sweep_spec.load_spec(spec).runs, res


@pytest.mark.parametrize(
    ("name", "n_runs", "n_duplicates"),
    [
        ("fig3", 105, 0),
        ("fig3-20k", 84, 0),
        ("fig4", 15, 3),
        ("appF", 24, 0),
        ("fig4-20k", 15, 0),
        ("appF-20k", 15, 0),
        ("smoke", 4, 0),
        ("coordination", 320, 0),
        ("pp3-100k", 20, 0),
        ("fig3-1m", 300, 0),
        ("fig4-1m", 100, 0),
        ("appF-1m", 80, 0),
    ],
)
def test_the_experiment_specs_expand_to_their_grids(name, n_runs, n_duplicates):
    s = sweep_spec.load_spec(EXPERIMENTS / f"{name}.toml")
    assert len(s.runs) == n_runs and len(s.duplicates) == n_duplicates
    shared = {"fig3-1m": "paper-1m", "fig4-1m": "paper-1m", "appF-1m": "paper-1m"}
    assert s.root == EXPERIMENTS / "results" / shared.get(name, name)
    assert len({r.name for r in s.runs}) == n_runs


def test_sweep_completes_every_run_and_reports_each(finished):
    _, runs, res = finished
    assert res.returncode == 0, res.stderr + res.stdout
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("[")]
    assert len(lines) == 4 and all("done (started, 200 steps)" in ln for ln in lines)
    assert lines[-1].startswith("[4/4]") and "ETA 0:00:00" in lines[-1]
    for run in runs:
        header, values = read_csv(run.out / "evals.csv")
        assert values[:, header.index("step")].tolist() == [0, 100, 200]
        saved = read_json(run.out / "config.json")
        assert {k: saved[k] for k in ("algo", "train")} == run.config


def test_sweep_runs_are_exactly_what_vm3ac_train_produces(finished, tmp_path):
    _, runs, _ = finished
    run = runs[1]
    argv = run.train_argv()
    argv[argv.index("--out") + 1] = str(tmp_path / "direct")
    assert cli.main(argv) == 0
    assert evals_without_time(tmp_path / "direct") == evals_without_time(run.out)


def test_sweep_skips_complete_runs(finished):
    spec, runs, _ = finished
    before = [(r.out / "evals.csv").stat().st_mtime_ns for r in runs]
    res = run_cli("sweep", str(spec))
    assert res.returncode == 0 and "4 complete" in res.stdout
    assert not [ln for ln in res.stdout.splitlines() if ln.startswith("[")]
    assert [(r.out / "evals.csv").stat().st_mtime_ns for r in runs] == before


def test_dry_run_lists_every_run_and_touches_nothing(finished, tmp_path):
    spec = write_spec(tmp_path, spec_body(root="fresh"))
    res = run_cli("sweep", str(spec), "--dry-run")
    assert res.returncode == 0
    for name in ("cn3/vm3ac/s0", "cn3/vm3ac/s1", "cn3/ma-sac/s0", "cn3/ma-sac/s1"):
        assert f"start    {name}" in res.stdout
    assert not (tmp_path / "fresh").exists()
    res = run_cli("sweep", str(finished[0]), "--dry-run")
    assert res.stdout.count("complete cn3/") == 4


def _lock_is_free(path: Path) -> bool:
    with open(path, "a") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
        return True


def _checkpoint_below(run: sweep_spec.RunSpec) -> bool:
    ckpt = run.out / "checkpoint.npz"
    try:
        return ckpt.is_file() and 0 < sweep.checkpoint_meta(run.out)["step"] < run.total_steps
    except (OSError, ValueError, KeyError):  # being written
        return False


def test_a_sweep_killed_mid_run_resumes_and_ends_as_if_never_stopped(tmp_path):
    body = spec_body(steps=300, algos=("vm3ac",), seeds=2)
    whole = write_spec(tmp_path / "whole", body)
    cut = write_spec(tmp_path / "cut", body)
    proc = subprocess.Popen(
        [sys.executable, "-m", "vm3ac_ref", "sweep", str(cut), "--jobs", "2"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    runs = sweep_spec.load_spec(cut).runs
    deadline = time.monotonic() + START_WAIT
    while not any(_checkpoint_below(r) for r in runs):
        assert proc.poll() is None and time.monotonic() < deadline, "no mid-run checkpoint"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + KILL_WAIT
    while not all(_lock_is_free(r.aside / sweep.LOCK) for r in runs if r.aside.is_dir()):
        assert time.monotonic() < deadline, "a run outlived its killed sweep"
        time.sleep(0.05)
    plans = [sweep.plan_run(r) for r in runs]
    assert "resume" in [p.action for p in plans]
    res = run_cli("sweep", str(cut), "--jobs", "2")
    assert res.returncode == 0, res.stdout
    assert "done (resumed" in res.stdout
    assert run_cli("sweep", str(whole), "--jobs", "2").returncode == 0
    for a, b in zip(runs, sweep_spec.load_spec(whole).runs, strict=True):
        assert evals_without_time(a.out) == evals_without_time(b.out)


def test_a_failed_run_is_reported_and_the_others_finish(tmp_path):
    # lr = 1e30 makes the first gradient steps overflow: that run stops with exit status 1.
    body = (
        'root = "r"\ntotal_steps = 100\nseeds = 1\nalgos = ["ma-sac"]\n'
        '[[group]]\nenvs = ["cn3"]\n'
        '[[group]]\nenvs = ["pp3"]\ngrid = { lr = [1e30] }\n'
    )
    spec = write_spec(tmp_path, body)
    res = run_cli("sweep", str(spec), "--jobs", "2")
    assert res.returncode == 1
    failed = [ln for ln in res.stdout.splitlines() if "FAILED" in ln]
    assert len(failed) == 1 and "pp3/ma-sac-lr=1e+30/s0" in failed[0]
    assert "non-finite" in failed[0] and "exit status 1" in failed[0]
    assert "done (started, 100 steps)" in res.stdout
    header, values = read_csv(tmp_path / "r/cn3/ma-sac/s0/evals.csv")
    assert values[-1, header.index("step")] == 100


def test_a_conflicting_run_is_left_untouched_and_fails_the_sweep(tmp_path):
    spec = write_spec(tmp_path, spec_body(algos=("ma-sac",), seeds=1))
    run = sweep_spec.load_spec(spec).runs[0]
    other = {**run.config, "algo": {**run.config["algo"], "lr": 0.5}}
    fake_run(run, 100, config=other)
    before = (run.out / "config.json").read_bytes()
    out = sweep.run_sweep(spec, jobs=1, stream=io.StringIO())
    assert out == 1 and (run.out / "config.json").read_bytes() == before


# -------------------------------------------------------------------- imports
def test_importing_the_sweep_and_the_cli_does_not_import_ray():
    code = "import sys, vm3ac_ref.sweep, vm3ac_ref.cli; print('ray' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "False"


def test_the_ray_backend_without_ray_says_how_to_install_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    spec = write_spec(tmp_path, spec_body(algos=("ma-sac",), seeds=1))
    with pytest.raises(ValueError, match=r"pip install .*\[ray\]"):
        sweep.run_sweep(spec, backend="ray", stream=io.StringIO())


def test_progress_eta_counts_each_phase_at_its_own_rate(tmp_path):
    """The sweep's ETA: warm-up and update steps left, each at its measured rate (item 12).

    Runs of 400 steps with warm-up 100, rows every 100 steps.  The run that finished
    took 1 s per 100 warm-up steps and 10 s per 100 update steps (its evals.csv), so
    one run left from step 0 needs 1 + 30 = 31 s and one left at step 200 needs 20 s:
    (31 + 20) / 2 workers = 25.5 s.  The code before issue 24 took 40 s / 400 steps for
    every step: (400 + 200) * 0.1 / 2 = 30 s.
    """
    spec = write_spec(tmp_path, spec_body(steps=400, algos=("ma-sac",), seeds=3))
    runs = sweep_spec.load_spec(spec).runs  # warmup_steps = 50 in TINY_SET: set it to 100
    runs = [
        dataclasses.replace(
            r, config={**r.config, "train": {**r.config["train"], "warmup_steps": 100}}
        )
        for r in runs
    ]
    walls = [0.0, 1.0, 11.0, 21.0, 31.0]
    rows = [
        [s, w, -1.0, 0.0] + [0.0] * (len(EVAL_HEADER) - 4)
        for s, w in zip(range(0, 401, 100), walls, strict=True)
    ]
    runs[0].out.mkdir(parents=True)
    write_csv(runs[0].out / "evals.csv", EVAL_HEADER, rows)
    plans = [sweep.Plan(runs[0], "start"), sweep.Plan(runs[1], "start"),
             sweep.Plan(runs[2], "resume", steps_done=200)]  # fmt: skip
    stream = io.StringIO()
    p = sweep.Progress(plans, workers=2, stream=stream)
    assert math.isnan(p.eta())  # nothing measured yet
    p.finished(sweep.Outcome(runs[0].name, "start", True, 40.0, start_step=0, steps=400))
    assert p.eta() == pytest.approx((31 + 20) / 2)
    p.finished(sweep.Outcome(runs[1].name, "start", False, 1.0, "boom"))
    lines = stream.getvalue().splitlines()
    assert "ETA 0:00:26" in lines[0] and lines[0].startswith(f"[1/3] {runs[0].name}: done")
    assert "FAILED: boom" in lines[1] and "1 failed" in lines[1]
    assert "ETA 0:00:10" in lines[1]  # the failed run's steps are no longer to do: 20 / 2
