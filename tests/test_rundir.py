"""vm3ac_ref.rundir: the run-directory lock, classification, checks and their messages."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest

from vm3ac_ref import interrupt, rundir
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.io import json_array, write_json, write_npz

# A child process has this long to take the lock and say so.
CHILD_TIMEOUT = 30

HOLD_LOCK = textwrap.dedent(
    """
    import sys
    from vm3ac_ref.rundir import lock_run_dir
    lock = lock_run_dir(sys.argv[1])
    print("locked", flush=True)
    sys.stdin.readline()
    lock.release()
    """
)


def hold_lock_in_child(directory):
    """A child process holding the lock of ``directory`` until its stdin gets a line."""
    child = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(directory)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert child.stdout.readline().strip() == "locked"
    return child


# ------------------------------------------------------------------- the lock
def test_a_second_lock_is_refused_naming_the_holders_pid(tmp_path):
    with rundir.RunLock(tmp_path) as lock:
        record = json.loads((tmp_path / rundir.LOCK).read_text())
        assert record["pid"] == os.getpid()
        with pytest.raises(rundir.RunDirLocked, match=rf"process {os.getpid()} on host") as info:
            rundir.RunLock(tmp_path).acquire()  # another open file: flock conflicts
        assert info.value.holder["pid"] == os.getpid() and isinstance(info.value, ValueError)
        assert lock.held and lock.stale_holder is None
    assert not (tmp_path / rundir.LOCK).exists()  # a clean release unlinks the file
    assert rundir.classify(tmp_path) == rundir.EMPTY


def test_the_lock_holds_across_processes_and_frees_when_the_holder_ends(tmp_path):
    child = hold_lock_in_child(tmp_path)
    try:
        with pytest.raises(rundir.RunDirLocked, match=rf"process {child.pid} on host"):
            rundir.RunLock(tmp_path).acquire()
    finally:
        child.communicate("\n", timeout=CHILD_TIMEOUT)
    assert child.returncode == 0
    with rundir.RunLock(tmp_path) as lock:
        assert lock.stale_holder is None  # released cleanly: nothing stale


def test_the_lock_of_a_killed_process_is_detected_stale_and_taken_over(tmp_path, capsys):
    child = hold_lock_in_child(tmp_path)
    child.kill()  # SIGKILL: no chance to release
    child.wait(timeout=CHILD_TIMEOUT)
    assert json.loads((tmp_path / rundir.LOCK).read_text())["pid"] == child.pid
    assert not rundir.pid_alive(child.pid)
    lock = rundir.lock_run_dir(tmp_path)
    try:
        assert lock.stale_holder["pid"] == child.pid
        assert json.loads((tmp_path / rundir.LOCK).read_text())["pid"] == os.getpid()
        err = capsys.readouterr().err
        assert f"left by process {child.pid}" in err and "no longer running" in err
    finally:
        lock.release()


def test_a_lock_file_without_a_holder_is_taken_over(tmp_path):
    (tmp_path / rundir.LOCK).write_text('{"pid": 999999999, "host": "elsewhere"}\n')
    with rundir.RunLock(tmp_path) as lock:  # no flock on it: whatever it says is stale
        assert lock.stale_holder["pid"] == 999999999


def test_a_writer_that_opened_the_file_before_its_release_checks_it_is_still_the_lock(
    tmp_path, monkeypatch
):
    first = rundir.RunLock(tmp_path).acquire()
    early = os.open(tmp_path / rundir.LOCK, os.O_RDWR)  # opened before the release unlinks it
    first.release()
    third = rundir.RunLock(tmp_path).acquire()  # creates and locks a new file at the path
    second = rundir.RunLock(tmp_path)
    real_open, opened = second._open, []

    def open_early_then_real():  # the race: the first open got the file being unlinked
        opened.append(len(opened))
        return early if len(opened) == 1 else real_open()

    monkeypatch.setattr(second, "_open", open_early_then_real)
    # flock on the unlinked file succeeds, but it is no longer the path's file: the
    # second writer tries the current one, which the third holds
    with pytest.raises(rundir.RunDirLocked, match=rf"process {os.getpid()}"):
        second.acquire()
    assert len(opened) == 2 and not second.held and third.held
    third.release()


# --------------------------------------------------------- what a directory is
def test_classify_names_absent_empty_run_and_not_a_run(tmp_path):
    assert rundir.classify(tmp_path / "missing") == rundir.ABSENT
    assert rundir.classify(tmp_path) == rundir.EMPTY
    (tmp_path / ".checkpoint.npz.k2j3.tmp").write_bytes(b"partial")
    (tmp_path / rundir.LOCK).write_text("")
    assert rundir.classify(tmp_path) == rundir.EMPTY
    (tmp_path / "evals.csv").write_text("step\n")
    assert rundir.classify(tmp_path) == rundir.NOT_A_RUN  # evals.csv alone is no run
    (tmp_path / "checkpoint.npz").write_bytes(b"")
    assert rundir.classify(tmp_path) == rundir.RUN
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert rundir.classify(other) == rundir.NOT_A_RUN
    (other / "config.json").write_text("{}")
    assert rundir.classify(other) == rundir.RUN
    with pytest.raises(ValueError, match=r"notes.txt: is a file, expected a run directory"):
        rundir.classify(other / "notes.txt")


def test_prepare_run_dir_names_a_file_a_file_parent_and_an_unwritable_place(tmp_path):
    assert rundir.prepare_run_dir(tmp_path / "a" / "b") is True
    assert rundir.prepare_run_dir(tmp_path / "a" / "b") is False
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match=r"f: is a file; expected a run directory"):
        rundir.prepare_run_dir(tmp_path / "f")
    with pytest.raises(ValueError, match=r"f/g/h: lies under .*f, which is a file"):
        rundir.prepare_run_dir(tmp_path / "f" / "g" / "h")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_prepare_run_dir_refuses_an_unwritable_directory(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o555)
    with pytest.raises(ValueError, match="cannot create the run directory"):
        rundir.prepare_run_dir(ro / "run")
    with pytest.raises(ValueError, match="not writable"):
        rundir.prepare_run_dir(ro)


@pytest.mark.skipif(not os.path.isdir("/sys/kernel"), reason="needs Linux sysfs")
def test_prepare_run_dir_refuses_a_place_even_root_cannot_write():
    with pytest.raises(ValueError, match="/sys/kernel/vm3ac-run: cannot create the run directory"):
        rundir.prepare_run_dir("/sys/kernel/vm3ac-run")


KILLED_WRITE = textwrap.dedent(
    """
    import os, signal, sys
    import numpy as np
    from vm3ac_ref import io
    os.fsync = lambda fd: os.kill(os.getpid(), signal.SIGKILL)  # die mid-write
    io.write_npz(sys.argv[1], {"a": np.zeros(10)})
    """
)


def test_a_write_killed_midway_leaves_a_temporary_that_cleaning_removes(tmp_path):
    target = tmp_path / rundir.CHECKPOINT
    done = subprocess.run([sys.executable, "-c", KILLED_WRITE, str(target)], timeout=60)
    assert done.returncode == -signal.SIGKILL
    left = [p.name for p in tmp_path.iterdir()]
    assert len(left) == 1 and rundir.is_run_temporary(left[0]), left  # io's real name
    (tmp_path / ".config.json.x1.tmp").write_text("{")
    (tmp_path / ".evals.csv.x2.tmp").write_text("step")
    keep = [".other.x.tmp", "notes.tmp", ".checkpoint.npz"]
    for name in keep:
        (tmp_path / name).write_text("keep")
    with pytest.raises(ValueError, match="only while holding its lock"):
        rundir.remove_stale_temporaries(tmp_path, rundir.RunLock(tmp_path))
    with rundir.RunLock(tmp_path) as lock:
        removed = rundir.remove_stale_temporaries(tmp_path, lock)
    assert sorted(p.name for p in removed) == sorted(
        [left[0], ".config.json.x1.tmp", ".evals.csv.x2.tmp"]
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(keep)


# ---------------------------------------------------------- config comparison
def test_config_differences_names_each_differing_field():
    a = {"algo": {"lr": 0.1, "hidden": [8, 8], "x": True}, "train": {"total_steps": 5, "env": "e"}}
    b = {"algo": {"lr": 0.2, "hidden": (8, 8), "x": 1}, "train": {"total_steps": 9}}
    assert rundir.config_differences(a, b) == [
        "algo.lr (0.1 vs 0.2)",
        "algo.x (True vs 1)",
        "train.env ('e' vs '<absent>')",
    ]
    assert rundir.config_differences(a, a) == []


def test_check_resume_config_refuses_an_edited_config_json(tmp_path):
    saved = resolve_config("cn3", "vm3ac").to_dict()
    rundir.check_resume_config(tmp_path, saved)  # no config.json: the resume writes it
    doc = {**saved, "seed": saved["train"]["seed"], "version": "0.0"}
    write_json(tmp_path / "config.json", doc)
    rundir.check_resume_config(tmp_path, saved)
    doc["train"] = {**saved["train"], "total_steps": 10}  # the one field a resume may change
    write_json(tmp_path / "config.json", doc)
    rundir.check_resume_config(tmp_path, saved)
    doc["algo"] = {**saved["algo"], "lr": 0.5}
    doc["seed"] = 7
    write_json(tmp_path / "config.json", doc)
    with pytest.raises(ValueError, match=r"disagree on algo.lr \(0.5 vs 0.0003\), seed \(7 vs 0\)"):
        rundir.check_resume_config(tmp_path, saved)
    (tmp_path / "config.json").write_text('{"algo": ')
    with pytest.raises(ValueError, match=r"config.json: cannot read it as JSON"):
        rundir.check_resume_config(tmp_path, saved)


# ------------------------------------------------------------ trusted names
@pytest.mark.parametrize(
    ("saved", "given", "trust", "match"),
    [
        ("cn3", None, False, None),
        ("sisl/multiwalker-v10", None, False, None),
        ("os:abort", "os:abort", False, None),
        ("os:abort", None, True, None),
        ("os:abort", None, False, r"'os:abort', a 'module:attr' factory .* --trust-env"),
        ("cn3", "pp2", False, r"--env 'pp2': .* was trained on 'cn3'"),
        ("os:abort", "tests.product_game:parallel_env", True, r"trained on 'os:abort'"),
    ],
)
def test_check_env_trusted(saved, given, trust, match):
    if match is None:
        rundir.check_env_trusted(saved, given, trust, "run/checkpoint.npz")
    else:
        with pytest.raises(ValueError, match=match):
            rundir.check_env_trusted(saved, given, trust, "run/checkpoint.npz")


# ------------------------------------------------------------- checkpoints
def valid_checkpoint(path):
    write_npz(path, {"meta": json_array({"config": {}, "step": 0}), "x": np.arange(1000.0)})


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage", "no_meta", "bad_meta"])
def test_a_damaged_checkpoint_is_a_one_line_error_naming_the_file(tmp_path, damage):
    path = tmp_path / rundir.CHECKPOINT
    valid_checkpoint(path)
    arrays, meta = rundir.read_checkpoint_file(path)
    assert meta["step"] == 0 and arrays["x"].shape == (1000,)
    data = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "flip":  # inside the array's bytes: the CRC check fails
        i = data.index(np.arange(1000.0)[500:].tobytes()[:8])
        path.write_bytes(data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1 :])
    elif damage == "garbage":
        path.write_bytes(b"not a zip file at all")
    elif damage == "no_meta":
        write_npz(path, {"x": np.zeros(3)})
    else:
        write_npz(path, {"meta": np.array("{not json")})
    with pytest.raises(ValueError, match=rf"{path}: ") as info:
        rundir.read_checkpoint_file(path)
    assert "\n" not in str(info.value)
    assert zipfile.is_zipfile(path) or damage in ("truncate", "garbage")


# ------------------------------------------------------- the writer's session
def test_writing_creates_locks_cleans_and_removes_a_directory_left_empty(tmp_path):
    out = tmp_path / "new" / "run"
    with pytest.raises(RuntimeError, match="env failed"):
        with rundir.writing(out, create=True) as lock:
            assert lock.held and (out / rundir.LOCK).exists()
            raise RuntimeError("env failed")
    assert not out.exists()  # created here, nothing written: removed again
    out.mkdir(parents=True)
    (out / ".config.json.zz.tmp").write_text("{")
    with rundir.writing(out, create=False):
        assert sorted(p.name for p in out.iterdir()) == [rundir.LOCK]
        (out / "config.json").write_text("{}")
    assert sorted(p.name for p in out.iterdir()) == ["config.json"]  # kept: it existed
    with pytest.raises(ValueError, match="missing: no such run directory"):
        with rundir.writing(tmp_path / "missing", create=False):
            pass


def test_check_new_run_allows_empty_and_an_identical_start_only(tmp_path):
    new = resolve_config("cn3", "vm3ac").to_dict()
    rundir.check_new_run(tmp_path, new)  # empty
    write_json(tmp_path / "config.json", {**new, "seed": 0, "version": "x"})
    (tmp_path / "evals.csv").write_text("step\n0\n")
    before = sorted((q.name, q.read_bytes()) for q in tmp_path.iterdir())
    rundir.check_new_run(tmp_path, new)  # the same start, no checkpoint: a restart
    # A check only (a sweep plans with it, D-203): the restart itself rewrites evals.csv.
    assert sorted((q.name, q.read_bytes()) for q in tmp_path.iterdir()) == before
    other = resolve_config("cn3", "vm3ac", {"lr": 0.01}).to_dict()
    with pytest.raises(ValueError, match=r"start of another run .* differs in algo.lr"):
        rundir.check_new_run(tmp_path, other)
    longer = resolve_config("cn3", "vm3ac", {"total_steps": 7}).to_dict()
    rundir.check_new_run(tmp_path, longer)  # only the budget differs: fine
    write_npz(
        tmp_path / "checkpoint.npz", {"meta": json_array({"config": {"train": new["train"]}})}
    )
    with pytest.raises(ValueError, match=rf"continue it with `vm3ac train --resume {tmp_path}`"):
        rundir.check_new_run(tmp_path, new)
    (tmp_path / "mine.txt").write_text("x")
    (tmp_path / "checkpoint.npz").unlink()
    (tmp_path / "config.json").unlink()
    with pytest.raises(
        ValueError, match=r"not empty and not a run directory \(it holds evals.csv, mine.txt\)"
    ):
        rundir.check_new_run(tmp_path, new)


def test_messages_give_commands_that_name_an_untrusted_env(tmp_path):
    assert (
        rundir.resume_command(tmp_path / "a b", "cn3") == f"vm3ac train --resume '{tmp_path}/a b'"
    )
    assert rundir.resume_command("r", "m:f").endswith("--resume r --env m:f")
    e = interrupt.interrupted(12, "r", "cn3")
    assert isinstance(e, KeyboardInterrupt) and e.step == 12
    assert "at step 12; checkpoint written to r/checkpoint.npz" in str(e)
    assert "`vm3ac train --resume r`" in str(e)
    assert "no checkpoint.npz" in rundir.no_checkpoint_message(tmp_path)
    (tmp_path / "config.json").write_text("{}")
    assert "start it again with `vm3ac train --out" in rundir.no_checkpoint_message(tmp_path)


def test_read_checkpoint_meta_reads_only_meta(tmp_path):
    path = tmp_path / rundir.CHECKPOINT
    valid_checkpoint(path)
    assert rundir.read_checkpoint_meta(path)["step"] == 0
    path.write_bytes(path.read_bytes()[:50])
    with pytest.raises(ValueError, match="truncated or corrupted"):
        rundir.read_checkpoint_meta(path)
