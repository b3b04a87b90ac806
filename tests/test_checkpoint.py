"""Checkpoints a hostile or damaged file cannot abuse (issue 13 items 6, 11, 13).

Only numpy's own bit generators are restored (D-191); the counters are
checked against the buffer, the schedule and each other (D-193); a resumed
run keeps one replay buffer, and a checkpoint is streamed to disk without
a second copy in memory (D-195).
"""

import gc
import itertools
import tracemalloc
import weakref

import numpy as np
import pytest

from tests.product_game import ProductGame
from vm3ac_ref import run as R
from vm3ac_ref import seeding
from vm3ac_ref import train as T
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.config import TrainConfig
from vm3ac_ref.envs.adapter import ArrayEnv
from vm3ac_ref.io import from_json_array, json_array, read_npz, write_npz
from vm3ac_ref.observe import TrainObserver

PRODUCT = "tests.product_game:parallel_env"
TINY = {"hidden": "8", "batch_size": 8, "buffer_size": 1000, "warmup_steps": 4}
# 10 steps of 3-step episodes: the checkpoint falls mid-episode (step 10 = episode 4, step 1).
OVER = {"total_steps": 10, "eval_every": 4, "eval_episodes": 1, "checkpoint_every": 0}


def factory(config):
    return ArrayEnv(ProductGame(horizon=3))


@pytest.fixture
def run_dir(tmp_path):
    T.train(resolve_config(PRODUCT, "vm3ac", {**TINY, **OVER}), tmp_path / "r", factory)
    return tmp_path / "r"


def rewrite(run_dir, edit_meta=None, edit_arrays=None):
    """Rewrite the run's checkpoint with ``edit_meta(meta)`` / ``edit_arrays(arrays)`` applied."""
    arrays = read_npz(run_dir / R.CHECKPOINT)
    meta = from_json_array(arrays["meta"])
    if edit_meta:
        edit_meta(meta)
    if edit_arrays:
        edit_arrays(arrays)
    arrays["meta"] = json_array(meta)
    write_npz(run_dir / R.CHECKPOINT, arrays)


# --------------------------------------------------------------- item 6: bit generators
def test_a_checkpoint_cannot_name_what_is_called_to_restore_a_generator(run_dir, monkeypatch):
    called = []
    monkeypatch.setattr(np.random, "Evil", lambda *a: called.append(a), raising=False)
    rewrite(run_dir, lambda m: m["rngs"]["env"].update(bit_generator="Evil"))
    with pytest.raises(ValueError, match=r"rngs\['env'\].*bit generator.*'Evil'"):
        T.resume(run_dir, total_steps=12, env_factory=factory)
    assert not called


def test_a_known_bit_generator_with_a_broken_state_is_a_value_error(run_dir):
    rewrite(run_dir, lambda m: m["rngs"]["replay"].update(state={"state": "x", "inc": 1}))
    with pytest.raises(ValueError, match=r"rngs\['replay'\]: invalid PCG64 state"):
        T.resume(run_dir, total_steps=12, env_factory=factory)


def test_every_numpy_bit_generator_round_trips():
    for name, kind in seeding.BIT_GENERATORS.items():
        g = np.random.Generator(kind(5))
        g.random(3)
        again = seeding.generator_from_state(g.bit_generator.state)
        assert type(again.bit_generator).__name__ == name
        assert np.array_equal(again.random(4), g.random(4))


def test_the_streams_of_a_checkpoint_are_exactly_the_runs(run_dir):
    rewrite(run_dir, lambda m: m["rngs"].pop("update"))
    with pytest.raises(ValueError, match="checkpoint rngs: expected the streams"):
        T.resume(run_dir, total_steps=12, env_factory=factory)


# -------------------------------------------------------------------- item 11: counters
def _set(key, value):
    return lambda m: m.__setitem__(key, value)


@pytest.mark.parametrize(
    ("edit_meta", "edit_arrays", "match"),
    [
        (_set("step", -5), None, r"checkpoint step: expected an int >= 0, got -5"),
        (_set("step", 7), None, r"buffer size 10 and next slot 10 after 7 steps"),
        (_set("step", 13), None, r"buffer size 10 and next slot 10 after 13 steps"),
        (_set("step", 10.5), None, r"checkpoint step: expected an int >= 0"),
        (_set("episodes", 11), None, r"11 episodes in 10 steps"),
        (_set("episodes", True), None, r"checkpoint episodes: expected an int >= 0"),
        (_set("loss_count", 0), None, r"loss_count 0 since the last evaluation row"),
        (_set("loss_count", -1), None, r"checkpoint loss_count: expected an int >= 0"),
        (_set("wall_time", -3.0), None, r"wall_time -3.0"),
        (None, lambda a: a.__setitem__("state/n_updates", np.array(3)), r"3 gradient steps"),
        (None, lambda a: a.__setitem__("evals", a["evals"][1:]), r"evaluation rows at steps"),
        (None, lambda a: a.__setitem__("episode/actions", a["episode/actions"][:0]), "actions"),
    ],
)
def test_inconsistent_checkpoint_counters_are_refused(run_dir, edit_meta, edit_arrays, match):
    rewrite(run_dir, edit_meta, edit_arrays)
    with pytest.raises(ValueError, match=match):
        T.resume(run_dir, total_steps=12, env_factory=factory)


def test_a_consistent_checkpoint_still_resumes(run_dir):
    rewrite(run_dir, lambda m: None)  # read and written back unchanged
    assert T.resume(run_dir, total_steps=12, env_factory=factory).step == 12


def test_updates_by_counts_the_schedule_of_the_loop():
    """Brute force: count the steps at which ``train.updates_due`` holds."""
    for warmup, every, per_block in itertools.product((0, 1, 3, 7), (1, 2, 5), (1, 3)):
        t = TrainConfig(warmup_steps=warmup, update_every=every, updates_per_block=per_block)
        due = 0
        for step in range(0, 40):
            if step >= max(warmup, 1) and step % every == 0:
                due += per_block
            assert R.updates_by(step, t) == due, (warmup, every, per_block, step)


# ------------------------------------------------------------------ item 13: memory
class LoadedArraysGone(TrainObserver):
    """At the first step after the resume, checks that the loaded buffer arrays were freed."""

    def __init__(self, refs):
        self.refs, self.alive = refs, None

    def on_env_step(self, run, event):
        if self.alive is None:
            gc.collect()
            self.alive = [name for name, ref in self.refs.items() if ref() is not None]


def test_a_resumed_run_drops_the_loaded_buffer(run_dir, monkeypatch):
    refs = {}
    real = R.read_npz

    def reading(path):
        arrays = real(path)
        refs.update({k: weakref.ref(v) for k, v in arrays.items() if k.startswith("buffer/")})
        return arrays

    monkeypatch.setattr(R, "read_npz", reading)
    seen = LoadedArraysGone(refs)
    T.resume(run_dir, total_steps=12, env_factory=factory, observer=seen)
    assert "buffer/obs" in refs and seen.alive == []


def test_an_npz_is_streamed_to_disk_without_a_copy_in_memory(tmp_path):
    a = np.ones(8 * 2**20)  # 64 MiB
    tracemalloc.start()
    try:
        write_npz(tmp_path / "x.npz", {"a": a, "b": np.arange(3)})
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < a.nbytes / 2  # numpy writes zip members in 16 MiB chunks
    assert np.array_equal(read_npz(tmp_path / "x.npz")["a"], a)


def test_the_command_line_refuses_a_checkpoint_with_a_negative_step(tmp_path, capsys):
    from vm3ac_ref import cli

    out = tmp_path / "r"
    sets = ["hidden=8", "batch_size=8", "warmup_steps=4", "eval_every=4", "eval_episodes=1"]
    assert cli.main(["train", "--env", "cn3", "--steps", "6", "--out", str(out), "--quiet",
                     "--set", *sets]) == 0  # fmt: skip
    rewrite(out, _set("step", -5))
    capsys.readouterr()
    assert cli.main(["train", "--resume", str(out), "--steps", "8", "--quiet"]) == cli.EXIT_CONFIG
    err = capsys.readouterr().err
    assert "checkpoint step: expected an int >= 0, got -5" in err and len(err.splitlines()) == 1


def test_saving_a_checkpoint_makes_no_copy_of_the_buffer(tmp_path):
    cfg = resolve_config("cn3", "vm3ac", {**TINY, "buffer_size": 80_000})
    env = R.default_env_factory(cfg)
    run = R.new_run(cfg, R.env_dims(env))
    env.close()
    run.buffer.size = run.buffer.ptr = run.buffer.capacity  # a full buffer (zeros)
    run.state = run.state.__class__(run.state.params, run.state.target, run.state.adam, 0)
    filled = sum(v.nbytes for v in run.buffer.arrays.values())
    tracemalloc.start()
    try:
        R.save_checkpoint(run, tmp_path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert filled > 64 * 2**20 and peak < filled / 2
    saved = read_npz(tmp_path / R.CHECKPOINT)
    assert saved["buffer/obs"].shape == run.buffer.arrays["obs"].shape
