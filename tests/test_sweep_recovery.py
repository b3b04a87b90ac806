"""vm3ac sweep after a kill, beside another sweep, and on a dead start (issue 24 items 1-3, 11).

Real processes, tiny cn3 runs (a few seconds each).  Each test ends by
comparing the runs with ones trained straight through by ``vm3ac train``:
evals.csv bitwise (but wall_time) and, where a run was cut, every array of
the checkpoint.

- A sweep parent killed with SIGKILL while its run's final evaluation row is
  written and its final checkpoint is not (the child is held there by a
  ``sitecustomize`` hook on PYTHONPATH, which only the first sweep gets): the
  next sweep resumes the run from its last checkpoint, removes the temporary
  file of the interrupted write and ends where an uninterrupted run ends.
  Before issue 24 the run was "complete" (its evals.csv reached the end) and
  kept a checkpoint at an earlier step forever.
- A sweep waits while another holds a run's lock, then plans the run from what
  it finds (complete: nothing to do).  Before, it failed at once.
- Two sweeps on one root at once: both exit 0 and every run is trained once.
  Before, the second sweep acted on the plan it made at its start: it unlinked
  the config.json and evals.csv of a run the first had just restarted and
  completed (or failed on the lock the first held).
- A dead start (config.json and a complete but stale evals.csv, no
  checkpoint) is restarted for real, and a run at its final step whose
  evals.csv is gone is repaired by a resume that trains nothing.
"""

import fcntl
import io
import os
import signal
import subprocess
import sys
import time

import numpy as np

from tests.test_sweep import _lock_is_free, evals_without_time, spec_body, write_spec
from vm3ac_ref import cli, rundir, sweep, sweep_spec
from vm3ac_ref.io import read_csv, read_npz

# Seconds for a child process to reach a given point (imports on a shared machine).
START_WAIT = 120.0
# Seconds for the runs of a killed sweep to die (they get SIGKILL at once, PDEATHSIG).
KILL_WAIT = 20.0
# Seconds a sweep must keep waiting for a lock the test holds (it fails at once if it does not).
LOCK_WAIT = 1.0
HANG = "VM3AC_TEST_HANG_AT_FINAL_CHECKPOINT"
# Imported by every Python process started with this directory on PYTHONPATH: a write of a
# checkpoint at total_steps begins (its temporary file gets its first bytes), writes the
# marker file named by $VM3AC_TEST_HANG_AT_FINAL_CHECKPOINT, and waits to be killed.
HOOK = f"""
import os
import time

marker = os.environ.get({HANG!r})
if marker:
    from vm3ac_ref import io, run

    _write_npz = run.write_npz

    def write_npz(path, arrays):
        meta = io.from_json_array(arrays["meta"])
        if meta["step"] >= meta["config"]["train"]["total_steps"]:
            with io.atomic_file(path) as f:
                f.write(b"PK")
                f.flush()
                with open(marker, "w") as m:
                    m.write(str(os.getpid()))
                time.sleep(3600)
        return _write_npz(path, arrays)

    run.write_npz = write_npz
"""


def wait_for(condition, what: str, timeout: float, proc=None) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert proc is None or proc.poll() is None, f"the sweep ended before {what}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def sweep_process(spec, *args, env=None) -> subprocess.Popen:
    """``vm3ac sweep SPEC ARGS`` as a child process, its output unbuffered into one pipe."""
    env = {**(env or os.environ), "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "vm3ac_ref", "sweep", str(spec), *args],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
    )  # fmt: skip


def in_process_sweep(spec) -> tuple[int, list[str]]:
    """``vm3ac sweep SPEC --jobs 1`` from this process (its runs are still child processes):
    the status and, per finished run, ``name: done (...)`` or ``name: FAILED ...``."""
    stream = io.StringIO()
    status = sweep.run_sweep(spec, jobs=1, stream=stream)
    lines = [ln.split("] ", 1)[1] for ln in stream.getvalue().splitlines() if ln.startswith("[")]
    return status, [ln.split(" in ", 1)[0] for ln in lines]


def trained_straight(run: sweep_spec.RunSpec, out) -> None:
    """``run`` trained by ``vm3ac train`` into ``out`` in one go (this process)."""
    argv = run.train_argv()
    argv[argv.index("--out") + 1] = str(out)
    assert cli.main(argv) == 0


def assert_same_arrays(dir_a, dir_b) -> None:
    """Every array of the two checkpoints equal (wall times and metadata aside)."""
    a, b = read_npz(dir_a / "checkpoint.npz"), read_npz(dir_b / "checkpoint.npz")
    assert set(a) == set(b)
    for k in a:
        if k not in ("meta", "evals"):
            assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k


def last_step(run_dir) -> int:
    header, values = read_csv(run_dir / "evals.csv")
    return int(values[-1, header.index("step")])


def test_a_sweep_killed_at_the_final_row_resumes_its_run_exactly(tmp_path):
    (tmp_path / "hook").mkdir()
    (tmp_path / "hook" / "sitecustomize.py").write_text(HOOK)
    marker = tmp_path / "hung"
    spec = write_spec(tmp_path / "cut", spec_body(steps=200, algos=("ma-sac",), seeds=1))
    (run,) = sweep_spec.load_spec(spec).runs
    path = os.pathsep.join(p for p in (str(tmp_path / "hook"), os.environ.get("PYTHONPATH")) if p)
    proc = sweep_process(spec, env={**os.environ, "PYTHONPATH": path, HANG: str(marker)})
    try:
        wait_for(marker.exists, "the final checkpoint's write", START_WAIT, proc)
        # Issue 24 item 1's state: the final row written, the final checkpoint not.
        assert last_step(run.out) == 200
        assert sweep.checkpoint_meta(run.out)["step"] == 100  # checkpoint_every = 100
        temporaries = rundir.stale_temporaries(run.out)  # the final checkpoint, begun
        assert len(temporaries) == 1 and temporaries[0].name.startswith(".checkpoint.npz.")
        os.kill(proc.pid, signal.SIGKILL)  # the sweep parent: PDEATHSIG kills its run
    finally:
        proc.kill()
        proc.wait()
    wait_for(lambda: _lock_is_free(run.aside / sweep.LOCK), "the run's death", KILL_WAIT)
    plan = sweep.plan_run(run)
    assert (plan.action, plan.steps_done) == ("resume", 100), plan
    assert in_process_sweep(spec) == (0, [f"{run.name}: done (resumed, 100 steps)"])
    assert sweep.checkpoint_meta(run.out)["step"] == 200
    assert rundir.stale_temporaries(run.out) == []
    trained_straight(run, tmp_path / "straight")
    assert evals_without_time(run.out) == evals_without_time(tmp_path / "straight")
    assert_same_arrays(run.out, tmp_path / "straight")
    assert in_process_sweep(spec) == (0, [])  # complete now: nothing to do


CONCURRENT = """root = "runs"
envs = ["cn3"]
algos = ["ma-sac"]
[[group]]
seeds = [1]
total_steps = 400
[[group]]
seeds = [0]
total_steps = 200
"""


def test_two_sweeps_on_one_root_train_every_run_once(tmp_path):
    """Sweep B trains s1 (400 steps), then reaches s0, which sweep A (--only s0) restarted."""
    spec = write_spec(tmp_path, CONCURRENT)
    s1, s0 = sweep_spec.load_spec(spec).runs
    trained_straight(s0, tmp_path / "straight0")
    trained_straight(s1, tmp_path / "straight1")
    s0.out.mkdir(parents=True)  # a dead start: config.json and a stale, partial evals.csv
    (s0.out / "config.json").write_bytes((tmp_path / "straight0" / "config.json").read_bytes())
    rows = (tmp_path / "straight0" / "evals.csv").read_text().splitlines(keepends=True)
    (s0.out / "evals.csv").write_text("".join(rows[:2]).replace(",", ",9", 7))
    assert sweep.plan_run(s0).action == "restart"
    a = sweep_process(spec, "--only", "cn3/ma-sac/s0", "--jobs", "1")
    b = sweep_process(spec, "--jobs", "1")
    out_a, _ = a.communicate(timeout=4 * START_WAIT)
    out_b, _ = b.communicate(timeout=4 * START_WAIT)
    assert (a.returncode, b.returncode) == (0, 0), out_a + out_b
    for run, straight in ((s0, "straight0"), (s1, "straight1")):
        assert sorted(p.name for p in run.out.iterdir()) == [
            "checkpoint.npz", "config.json", "evals.csv"
        ]  # fmt: skip
        assert evals_without_time(run.out) == evals_without_time(tmp_path / straight)
        assert sweep.plan_run(run).action == "complete"
    trained = [ln for ln in (out_a + out_b).splitlines() if "cn3/ma-sac/s0: done (" in ln]
    assert len(trained) == 2 and sum("complete already, 0 steps" in ln for ln in trained) == 1


def test_a_sweep_waits_for_the_runs_lock_then_plans_what_it_finds(tmp_path):
    """While another sweep holds a run's lock, wait; then act on what that sweep left (D-201).

    The test holds ``run.lock`` as a sweep holds it for its child and, meanwhile,
    trains the run to completion itself.  Before issue 24 the sweep failed at once
    ("another sweep is training this run"); planning only at its start, it would
    then have started a run that exists (vm3ac train refuses: exit status 1).
    """
    spec = write_spec(tmp_path, spec_body(steps=100, algos=("ma-sac",), seeds=1))
    (run,) = sweep_spec.load_spec(spec).runs
    run.aside.mkdir(parents=True)
    with open(run.aside / sweep.LOCK, "a") as held:
        fcntl.flock(held.fileno(), fcntl.LOCK_EX)
        proc = sweep_process(spec, "--jobs", "1")
        assert "1 start" in proc.stdout.readline()  # planned: a start; now it waits
        trained_straight(run, run.out)
        time.sleep(LOCK_WAIT)
        assert proc.poll() is None, proc.stdout.read()
        checkpoint = (run.out / "checkpoint.npz").stat().st_mtime_ns
    out, _ = proc.communicate(timeout=START_WAIT)
    assert proc.returncode == 0, out
    assert f"{run.name}: done (complete already, 0 steps)" in out
    assert (run.out / "checkpoint.npz").stat().st_mtime_ns == checkpoint  # not trained again


def test_a_dead_start_is_restarted_and_a_final_run_without_evals_repaired(tmp_path):
    """Item 11: a restart carried out for real; item 3: a resume at total_steps rewrites evals."""
    spec = write_spec(tmp_path, spec_body(steps=200, algos=("ma-sac",), seeds=2))
    s0, s1 = sweep_spec.load_spec(spec).runs
    trained_straight(s0, tmp_path / "straight0")
    s0.out.mkdir(parents=True)  # config.json and a complete, stale evals.csv; no checkpoint
    (s0.out / "config.json").write_bytes((tmp_path / "straight0" / "config.json").read_bytes())
    stale = (tmp_path / "straight0" / "evals.csv").read_text().replace(",", ",9", 7)
    (s0.out / "evals.csv").write_text(stale)
    trained_straight(s1, s1.out)  # s1 is exactly a sweep's run, then loses its evals.csv
    evals = (s1.out / "evals.csv").read_bytes()
    (s1.out / "evals.csv").unlink()
    status, lines = in_process_sweep(spec)
    assert status == 0 and sorted(lines) == [
        f"{s0.name}: done (restarted, 200 steps)", f"{s1.name}: done (resumed, 0 steps)"
    ]  # fmt: skip
    assert evals_without_time(s0.out) == evals_without_time(tmp_path / "straight0")
    assert_same_arrays(s0.out, tmp_path / "straight0")
    assert (s1.out / "evals.csv").read_bytes() == evals  # the checkpoint's rows, exactly
    assert in_process_sweep(spec) == (0, [])
