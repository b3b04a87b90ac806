"""The training loop's observer (D-194): what it is shown is what the loop used.

Each event is checked against an independent account of the same step: the
generators' streams re-drawn from their seeds (D-94), the replay buffer's
stored rows, the update function applied again to the recorded inputs, and
a run without an observer (which must be bitwise the same run).
"""

import numpy as np
import pytest

from tests.product_game import ProductGame
from vm3ac_ref import algorithms
from vm3ac_ref import run as R
from vm3ac_ref import train as T
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.envs.adapter import ArrayEnv
from vm3ac_ref.io import read_npz
from vm3ac_ref.observe import TrainObserver
from vm3ac_ref.seeding import ENV_SEED_HIGH, stream_seed

TINY = {"hidden": "8", "batch_size": 8, "buffer_size": 1000, "eval_every": 1000}


class Recorder(TrainObserver):
    """Keeps every event, with copies of the arrays a later step could overwrite."""

    def __init__(self):
        self.steps, self.updates, self.ends = [], [], []

    def on_env_step(self, run, event):
        self.steps.append((event, {k: v.copy() for k, v in event.drawn.items()}))

    def on_update(self, run, event):
        self.updates.append(event)

    def on_episode_end(self, run, event):
        self.ends.append(event)


def product_factory(horizon):
    return lambda config: ArrayEnv(ProductGame(horizon=horizon))


@pytest.mark.parametrize("algo", ["vm3ac", "maddpg", "maven"])
def test_every_update_is_shown_with_the_inputs_and_states_it_used(tmp_path, algo):
    over = {"total_steps": 14, "warmup_steps": 6, "updates_per_block": 2}
    cfg = resolve_config("cn3", algo, {**TINY, **over})
    rec = Recorder()
    run = T.train(cfg, tmp_path / "r", observer=rec)
    assert [e.update for e in rec.updates] == list(range(run.state.n_updates)) == list(range(18))
    assert [e.step for e in rec.updates] == [s for s in range(6, 15) for _ in range(2)]
    replay = np.random.default_rng(stream_seed(0, "replay"))
    alg = algorithms.ALGORITHMS[algo]
    for k, e in enumerate(rec.updates):
        assert np.array_equal(e.indices, replay.integers(0, e.step, size=8))  # D-91
        assert np.array_equal(e.batch.x, run.buffer.arrays["x"][e.indices])
        assert np.array_equal(e.batch.actions, run.buffer.arrays["actions"][:, e.indices])
        if k:  # no episode ends in 14 steps of cn3: each step starts from the previous one
            assert e.before is rec.updates[k - 1].after
        again, info = alg.update_step(e.before, e.batch, e.noise, cfg.algo, run.dims)
        assert info == e.info
        for name, buf in again.params.items():
            assert np.array_equal(buf.flat, e.after.params[name].flat), name
        assert float(np.mean(e.record["loss_q"])) == e.info["loss_q"]
        grads, _ = alg.module.compute_gradients(e.before, e.batch, e.noise, cfg.algo, run.dims)
        for name, g in grads.items():  # the gradients Adam applied
            assert np.array_equal(g.flat, e.grads[name].flat), name
    assert not rec.ends and rec.updates[-1].after is run.state


def test_environment_steps_show_the_reset_seeds_noise_and_stored_slots(tmp_path):
    cfg = resolve_config("cn3", "vm3ac", {**TINY, "total_steps": 12, "warmup_steps": 4})
    rec = Recorder()
    cn3_horizon = 50
    run = T.train(cfg, tmp_path / "r", observer=rec)
    env_rng = np.random.default_rng(stream_seed(0, "env"))
    explore = np.random.default_rng(stream_seed(0, "explore"))
    assert [e.t for e, _ in rec.steps] == list(range(12))
    assert [e.slot for e, _ in rec.steps] == list(range(12))
    first, _ = rec.steps[0]
    assert first.reset_seed == int(env_rng.integers(0, ENV_SEED_HIGH))
    assert all(e.reset_seed is None for e, _ in rec.steps[1:])  # one episode of 50 steps
    assert not any(e.done for e, _ in rec.steps) and cn3_horizon > 12
    for e, drawn in rec.steps:
        assert np.array_equal(run.buffer.arrays["actions"][:, e.slot], e.action)
        if e.t < 4:
            assert np.array_equal(drawn["uniform"], explore.uniform(-1, 1, size=(3, 2)))
            assert np.array_equal(e.action, drawn["uniform"])
        else:
            assert set(drawn) == {"z", "eps"}
            assert np.array_equal(drawn["eps"], explore.standard_normal((3, 1, 2)))


def test_episode_ends_show_the_finished_episode_and_the_states_around_it(tmp_path):
    over = {"total_steps": 12, "warmup_steps": 2, "target_update": "per_episode"}
    cfg = resolve_config("tests.product_game:parallel_env", "vm3ac", {**TINY, **over, "z_dim": 2})
    rec = Recorder()
    run = T.train(cfg, tmp_path / "r", product_factory(horizon=3), observer=rec)
    assert [e.step for e in rec.ends] == [3, 6, 9, 12] and run.episodes == 4
    starts = [e.reset_seed for e, _ in rec.steps if e.reset_seed is not None]
    assert [e.episode.seed for e in rec.ends] == starts
    for e in rec.ends:
        rewards = run.buffer.arrays["rewards"][:, e.step - 3 : e.step]  # (N, 3)
        assert np.array_equal(e.episode.ret, rewards.astype(np.float64).sum(axis=1))
        assert e.targets is not e.before  # a per-episode Polyak step (D-96)
        expected = algorithms.ALGORITHMS["vm3ac"].polyak_targets(e.before, cfg.algo)
        assert np.array_equal(expected.target.flat, e.targets.target.flat)


def test_an_observed_run_is_bitwise_the_unobserved_run(tmp_path):
    over = {"total_steps": 30, "warmup_steps": 5, "checkpoint_every": 0, "eval_every": 10}
    cfg = resolve_config("tests.product_game:parallel_env", "maven", {**TINY, **over})
    factory = product_factory(horizon=4)
    T.train(cfg, tmp_path / "plain", factory)
    T.train(cfg, tmp_path / "seen", factory, observer=Recorder())
    a, b = read_npz(tmp_path / "plain" / R.CHECKPOINT), read_npz(tmp_path / "seen" / R.CHECKPOINT)
    for k in a:
        if k not in ("meta", "evals"):
            assert np.array_equal(a[k], b[k]), k
