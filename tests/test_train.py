"""vm3ac_ref.train: Algorithm 1's loop, its randomness, checkpoints, exact resume, failures."""

import dataclasses

import numpy as np
import pytest
from threadpoolctl import threadpool_info

import vm3ac_ref
from tests.mlp_oracle import mlp_forward
from tests.product_game import ProductGame
from vm3ac_ref import _malloc, algorithms, maven
from vm3ac_ref import train as T
from vm3ac_ref.algorithms import ALGOS, resolve_config
from vm3ac_ref.config import PAPER_PRESETS
from vm3ac_ref.envs.adapter import ArrayEnv
from vm3ac_ref.io import from_json_array, read_csv, read_json, read_npz
from vm3ac_ref.seeding import STREAMS, stream_seed

PRODUCT = "tests.product_game:parallel_env"
# Tiny networks and short schedules: a step of every test run costs ~1 ms.
TINY = {"hidden": "16,16", "batch_size": 32, "warmup_steps": 50, "buffer_size": 10_000}
# Learning test: the trained return must exceed the random policy's by this
# many standard errors of the difference (a 5-sigma margin, p ~ 3e-7 by chance).
MARGIN_SE = 5.0


def tiny(env="cn3", algo="vm3ac", **overrides):
    """A resolved RunConfig with TINY settings and ``overrides``."""
    return resolve_config(env, algo, {**TINY, **overrides})


def product_factory(**game_kwargs):
    """An env factory building ArrayEnv(ProductGame(**game_kwargs)) for every call."""
    return lambda config: ArrayEnv(ProductGame(**game_kwargs))


def assert_same_checkpoint(dir_a, dir_b):
    """Every array, generator state and counter equal; only wall times and the budget may differ."""
    a, b = read_npz(dir_a / T.CHECKPOINT), read_npz(dir_b / T.CHECKPOINT)
    assert set(a) == set(b)
    for k in a:
        if k == "evals":
            keep = [i for i, h in enumerate(T.EVAL_HEADER) if h != "wall_time"]
            assert np.array_equal(a[k][:, keep], b[k][:, keep], equal_nan=True)
        elif k != "meta":
            assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k
    ma, mb = from_json_array(a["meta"]), from_json_array(b["meta"])
    for m in (ma, mb):
        m.pop("wall_time")
        m["config"]["train"].pop("total_steps")
    assert ma == mb


# ------------------------------------------------------------------- randomness
def test_streams_are_the_spawned_children_of_the_root_seed():
    children = np.random.SeedSequence(7).spawn(len(STREAMS))
    for name, child in zip(STREAMS, children, strict=True):
        assert np.array_equal(stream_seed(7, name).generate_state(4), child.generate_state(4))
    with pytest.raises(ValueError, match="stream"):
        stream_seed(7, "nope")


def test_warmup_actions_are_uniform_draws_of_the_exploration_stream(tmp_path):
    run = T.train(tiny("cn3", total_steps=60, eval_every=1000), tmp_path / "r")
    rng = np.random.default_rng(stream_seed(0, "explore"))
    expected = np.stack([rng.uniform(-1.0, 1.0, size=(3, 2)) for _ in range(50)])  # (W, N, A)
    stored = run.buffer.arrays["actions"][:, :50].transpose(1, 0, 2)  # (W, N, A)
    assert np.array_equal(stored, expected)
    # the policy acts from step 50 on: no longer the next uniform draw
    assert not np.allclose(run.buffer.arrays["actions"][:, 50], rng.uniform(-1, 1, (3, 2)))


def test_changing_one_consumer_does_not_shift_another(tmp_path):
    """Batch size changes what the replay and update streams draw; env and warm-up streams keep."""
    a = T.train(tiny("cn3", total_steps=101, eval_every=1000, batch_size=16), tmp_path / "a")
    b = T.train(tiny("cn3", total_steps=101, eval_every=1000, batch_size=32), tmp_path / "b")
    xa, xb = a.buffer.arrays["x"], b.buffer.arrays["x"]
    assert np.array_equal(xa[:51], xb[:51])  # states reached by the warm-up actions
    assert not np.array_equal(xa[51:100], xb[51:100])  # then the policies differ
    assert np.array_equal(xa[100], xb[100])  # third reset: the env stream is untouched
    assert np.array_equal(a.buffer.arrays["actions"][:, :50], b.buffer.arrays["actions"][:, :50])
    assert not np.array_equal(a.state.params["actor"].flat, b.state.params["actor"].flat)


def test_same_seed_gives_bitwise_identical_runs(tmp_path):
    cfg = tiny("cn3", total_steps=120, eval_every=60, eval_episodes=1)
    T.train(cfg, tmp_path / "a")
    T.train(cfg, tmp_path / "b")
    assert_same_checkpoint(tmp_path / "a", tmp_path / "b")


# ---------------------------------------------------------------- the schedule
@pytest.mark.parametrize(("warmup", "every", "per_block"), [(0, 1, 1), (5, 3, 2), (7, 2, 3)])
def test_number_of_gradient_steps_follows_the_schedule(tmp_path, warmup, every, per_block):
    total = 23
    cfg = tiny(
        PRODUCT,
        total_steps=total,
        warmup_steps=warmup,
        update_every=every,
        updates_per_block=per_block,
        eval_every=1000,
        z_dim=2,
    )
    run = T.train(cfg, tmp_path / "r")
    expected = sum(per_block for s in range(1, total + 1) if s >= max(warmup, 1) and s % every == 0)
    assert run.state.n_updates == expected


def test_per_episode_targets_move_only_at_episode_ends(tmp_path):
    """tau = 1: the target is a copy of V taken at the last episode end (Algorithm 1)."""
    over = {"target_update": "per_episode", "tau": 1.0, "warmup_steps": 2, "eval_every": 1000}
    factory = product_factory(horizon=5)
    at_end = T.train(tiny(PRODUCT, total_steps=10, **over), tmp_path / "a", factory)
    later = T.train(tiny(PRODUCT, total_steps=12, **over), tmp_path / "b", factory)
    v_end = at_end.state.params["critic"].group("v")
    critic = later.state.params["critic"]
    assert not np.array_equal(later.state.target.flat, critic.flat[critic.slice_of("v")])
    for k, v in later.state.target.group("v").items():
        assert np.array_equal(v, v_end[k])
    per_step = T.train(
        tiny(PRODUCT, total_steps=12, **{**over, "target_update": "per_step"}),
        tmp_path / "c",
        factory,
    )
    c = per_step.state.params["critic"]
    assert np.array_equal(per_step.state.target.flat, c.flat[c.slice_of("v")])


def test_evals_rows_hold_mean_losses_since_the_previous_row(tmp_path, monkeypatch):
    seen = []
    real = algorithms.ALGORITHMS["vm3ac"]

    def recording(*args):
        state, info, record, grads = real.update_step_recorded(*args)
        seen.append((args[0].n_updates, info))
        return state, info, record, grads

    patched = dataclasses.replace(real, update_step_recorded=recording)
    monkeypatch.setitem(algorithms.ALGORITHMS, "vm3ac", patched)
    cfg = tiny(PRODUCT, total_steps=40, warmup_steps=15, eval_every=10, z_dim=2, eval_episodes=3)
    T.train(cfg, tmp_path / "r")
    header, rows = read_csv(tmp_path / "r" / T.EVALS)
    assert tuple(header) == T.EVAL_HEADER
    assert rows[:, 0].tolist() == [0, 10, 20, 30, 40]  # step 0 first (D-173)
    first_loss = header.index(T.LOSS_KEYS[0])
    assert np.all(np.isnan(rows[:2, first_loss:]))  # no update before step 15
    # update k (0-based) happens at env step 15 + k; rows collect steps (10j, 10(j+1)]
    for j, step in enumerate([20, 30, 40], start=2):
        infos = [info for k, info in seen if step - 10 < 15 + k <= step]
        for c, key in enumerate(T.LOSS_KEYS):
            expected = np.mean([i[key] for i in infos])
            assert rows[j, first_loss + c] == pytest.approx(expected, rel=1e-12)


def test_config_json_holds_the_resolved_config_seed_and_version(tmp_path):
    cfg = tiny("cn3", total_steps=5, eval_every=1000, seed=4)
    T.train(cfg, tmp_path / "r")
    doc = read_json(tmp_path / "r" / T.CONFIG)
    assert doc["seed"] == 4 and doc["version"] == vm3ac_ref.__version__
    assert T.RunConfig.from_dict(doc) == cfg


@pytest.mark.parametrize("threads", [1, 2])
def test_blas_threads_are_limited_during_training(tmp_path, threads):
    seen = []

    def factory(config):
        seen.append({i["internal_api"]: i["num_threads"] for i in threadpool_info()})
        return ArrayEnv(ProductGame())

    T.train(
        tiny(PRODUCT, total_steps=3, blas_threads=threads, eval_every=10), tmp_path / "r", factory
    )
    assert seen and all(set(s.values()) == {threads} for s in seen if s)


# ---------------------------------------------------------------- resume
def test_resumed_run_ends_bitwise_equal_to_an_uninterrupted_one(tmp_path):
    """K = 175 ends mid-episode (T = 50): resume replays the episode's actions (D-95)."""
    over = {"eval_every": 25, "eval_episodes": 1, "checkpoint_every": 0}
    T.train(tiny("cn3", total_steps=350, **over), tmp_path / "full")
    T.train(tiny("cn3", total_steps=175, **over), tmp_path / "half")
    meta = from_json_array(read_npz(tmp_path / "half" / T.CHECKPOINT)["meta"])
    assert meta["step"] == 175 and meta["episode"] is not None  # mid-episode checkpoint
    T.resume(tmp_path / "half", total_steps=350)
    assert_same_checkpoint(tmp_path / "full", tmp_path / "half")
    header, full = read_csv(tmp_path / "full" / T.EVALS)
    _, half = read_csv(tmp_path / "half" / T.EVALS)
    keep = [i for i, h in enumerate(header) if h != "wall_time"]
    assert np.array_equal(full[:, keep], half[:, keep], equal_nan=True)


@pytest.mark.parametrize("damage", ["deleted", "stale", "truncated"])
def test_a_resume_at_total_steps_rewrites_evals_csv_from_the_checkpoint(tmp_path, damage):
    """Issue 24 item 3: every session writes evals.csv from the checkpoint's rows (D-202).

    A run at its final step whose evals.csv is gone (or was left by an older
    attempt: a row with another value, a row missing) got nothing from a resume
    before: no step is left, so no evaluation rewrote it.  The rows come back
    byte for byte as training wrote them, and config.json too.
    """
    out = tmp_path / "r"
    over = {"eval_every": 50, "eval_episodes": 1}
    T.train(tiny("cn3", total_steps=100, **over), out)
    evals, config = (out / T.EVALS).read_bytes(), (out / T.CONFIG).read_bytes()
    if damage == "deleted":
        (out / T.EVALS).unlink()
    else:
        lines = evals.decode().splitlines(keepends=True)
        cells = lines[2].split(",")
        cells[2] = "123.0"  # the step-50 row's return
        lines[2] = ",".join(cells)
        (out / T.EVALS).write_text("".join(lines if damage == "stale" else lines[:-1]))
    (out / T.CONFIG).unlink()
    run = T.resume(out)
    assert run.step == 100 and len(run.evals) == 3  # nothing trained, nothing evaluated
    assert (out / T.EVALS).read_bytes() == evals
    assert (out / T.CONFIG).read_bytes() == config


def test_a_start_replaces_the_evals_csv_of_a_dead_start(tmp_path):
    """A dead start's config.json and stale evals.csv (no checkpoint): train starts again (D-181).

    The stale rows (more than the new run has, another value) are gone from the first
    session on: evals.csv is the checkpoint's rows, then the new evaluations.
    """
    config = tiny("cn3", total_steps=100, eval_every=50, eval_episodes=1)
    T.train(config, tmp_path / "whole")
    out = tmp_path / "dead"
    out.mkdir()
    (out / T.CONFIG).write_bytes((tmp_path / "whole" / T.CONFIG).read_bytes())
    rows = (tmp_path / "whole" / T.EVALS).read_text().splitlines(keepends=True)
    (out / T.EVALS).write_text("".join([*rows, rows[-1].replace("100,", "150,", 1)]))
    T.train(config, out)
    header, a = read_csv(out / T.EVALS)
    _, b = read_csv(tmp_path / "whole" / T.EVALS)
    keep = [i for i, h in enumerate(header) if h != "wall_time"]
    assert np.array_equal(a[:, keep], b[:, keep], equal_nan=True)


def test_float32_runs_store_float32_and_resume_bitwise(tmp_path):
    over = {"dtype": "float32", "warmup_steps": 4, "eval_every": 5, "eval_episodes": 2}
    factory = product_factory(horizon=3)
    T.train(tiny(PRODUCT, total_steps=20, **over), tmp_path / "full", factory)
    half = T.train(tiny(PRODUCT, total_steps=10, **over), tmp_path / "half", factory)
    assert half.buffer.arrays["obs"].dtype == np.float32
    assert half.state.params["actor"].flat.dtype == np.float32
    T.resume(tmp_path / "half", total_steps=20, env_factory=factory)
    assert_same_checkpoint(tmp_path / "full", tmp_path / "half")


class CountingGame(ProductGame):
    """Not deterministic given the seed: the observation is the parity of the resets so far."""

    resets = 0

    def reset(self, seed=None, options=None):
        self.resets += 1
        return super().reset(seed, options)

    def _obs(self):
        return {a: np.array([float(self.resets % 2)]) for a in self.possible_agents}


def test_resume_refuses_an_environment_that_does_not_replay(tmp_path):
    factory = lambda config: ArrayEnv(CountingGame(horizon=4))  # noqa: E731
    T.train(tiny(PRODUCT, total_steps=6, warmup_steps=2, eval_every=100), tmp_path / "r", factory)
    with pytest.raises(RuntimeError, match="not deterministic"):
        T.resume(tmp_path / "r", total_steps=8, env_factory=factory)


def test_resume_validates_before_work(tmp_path):
    with pytest.raises(ValueError, match="no checkpoint"):
        T.resume(tmp_path)
    T.train(tiny(PRODUCT, total_steps=2, eval_every=10), tmp_path / "r")
    with pytest.raises(ValueError, match="total_steps"):
        T.resume(tmp_path / "r", total_steps=0)
    with pytest.raises(ValueError, match="total_steps"):
        T.resume(tmp_path / "r", total_steps="9")


# ---------------------------------------------------------------- failures
def test_nan_reward_stops_training_and_keeps_the_last_good_checkpoint(tmp_path):
    # the step-0 evaluation (1 episode, mean and sampled action) takes 6 steps of the
    # evaluation env, whose 8th step (the bad one) is never reached
    over = {"warmup_steps": 2, "checkpoint_every": 3, "eval_every": 1000, "eval_episodes": 1}
    factory = product_factory(horizon=3, bad_reward_at=8, bad_agent=1)
    with pytest.raises(FloatingPointError) as err:
        T.train(tiny(PRODUCT, total_steps=20, **over), tmp_path / "bad", factory)
    msg = str(err.value)
    assert "non-finite reward at step 8, agent 'agent_1'" in msg
    assert "last good checkpoint (step 6)" in msg
    T.train(tiny(PRODUCT, total_steps=6, **over), tmp_path / "good", product_factory(horizon=3))
    assert_same_checkpoint(tmp_path / "bad", tmp_path / "good")


def test_non_finite_loss_stops_training_naming_loss_step_and_agent(tmp_path):
    """A finite but huge reward overflows the critic loss at the first update (step 2)."""
    factory = product_factory(horizon=3, bad_reward_at=2, bad_agent=1, bad_reward=1e308)
    with pytest.raises(FloatingPointError) as err:
        cfg = tiny(PRODUCT, total_steps=20, warmup_steps=2, eval_every=1000)
        T.train(cfg, tmp_path / "r", factory)
    msg = str(err.value)
    assert "loss_q" in msg and "at step 2" in msg and "agent 1" in msg
    assert "the last good checkpoint (step 0) is kept" in msg  # the step-0 checkpoint (D-181)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: tiny("no-such-env"), "unknown environment 'no-such-env'"),
        (lambda: tiny("cn3", algo="no-such-algo"), "algo"),
        (lambda: tiny("cn3", bogus=1), "unknown field"),
        (lambda: tiny("cn3", batch_size="many"), "batch_size"),
        (lambda: tiny("cn3", eval_every=0), "eval_every"),
        (lambda: "cn3", "expected a RunConfig"),
    ],
)
def test_bad_configuration_is_an_error_before_any_work(tmp_path, make, match):
    out = tmp_path / "r"
    with pytest.raises(ValueError, match=match):
        T.train(make(), out)
    assert not out.exists()


def test_an_existing_run_is_never_overwritten(tmp_path):
    T.train(tiny(PRODUCT, total_steps=2, eval_every=10), tmp_path / "r")
    before = (tmp_path / "r" / T.CHECKPOINT).read_bytes()
    with pytest.raises(ValueError, match="exists"):
        T.train(tiny(PRODUCT, total_steps=2, eval_every=10), tmp_path / "r")
    assert (tmp_path / "r" / T.CHECKPOINT).read_bytes() == before


# --------------------------------------------------------------- evaluation, progress
def test_evaluating_the_checkpoint_reproduces_the_last_evaluation_row(tmp_path):
    T.train(tiny("cn3", total_steps=100, eval_every=50, eval_episodes=2), tmp_path / "r")
    _, rows = read_csv(tmp_path / "r" / T.EVALS)
    saved, res, eval_seed = T.evaluate_saved(tmp_path / "r")
    assert (saved.step, eval_seed) == (100, 0)
    assert res.mean == rows[-1, 2] and res.std == rows[-1, 3]


def test_progress_line_reports_steps_rate_last_return_and_eta():
    class FakeRun:
        step, evals = 0, []
        config = tiny("cn3", total_steps=1000, warmup_steps=0)

    run = FakeRun()
    p = T.Progress(run, enabled=True)
    run.step = 1  # the first update-phase step (updates from step max(warmup, 1) = 1)
    p.mark(run, p.t0 + 0.04)
    run.step, run.evals = 251, [[200, 1.0, -12.5, 0.0]]
    line = p.line(run, p.t0 + 10.04)
    assert line == "step 251/1000 | 25.0 steps/s | last eval return -12.500 | ETA 0:00:30"


def test_progress_eta_is_the_update_phase_rate_and_warming_up_before():
    """Issue 24 item 12: warm-up steps (no gradient step) no longer set the rate.

    Warm-up 100 of 1000 steps in 2 s, then 150 update steps in 10 s: 15 steps/s, so
    750 steps left take 50 s.  The code before issue 24 took 250 steps in 12 s
    (20.8 steps/s) and promised 36 s.
    """

    class FakeRun:
        step, evals = 0, []
        config = tiny("cn3", total_steps=1000, warmup_steps=100)

    run = FakeRun()
    p = T.Progress(run, enabled=True)
    run.step = 50
    assert p.line(run, p.t0 + 1.0).endswith(
        "| 50.0 steps/s | last eval return n/a | ETA warming up"
    )
    run.step = 100  # the step after which the first gradient steps are taken
    p.mark(run, p.t0 + 2.0)
    p.mark(run, p.t0 + 5.0)  # marked once: the phase started at the first mark
    run.step = 250
    assert p.line(run, p.t0 + 12.0) == (
        "step 250/1000 | 15.0 steps/s | last eval return n/a | ETA 0:00:50"
    )


def test_progress_prints_at_most_once_per_interval(capsys):
    class FakeRun:
        step, evals = 1, []
        config = tiny("cn3", total_steps=10)

    quiet = T.Progress(FakeRun(), enabled=True, interval=1e9)
    loud = T.Progress(FakeRun(), enabled=True, interval=0.0)
    for _ in range(3):
        quiet.update(FakeRun())
        loud.update(FakeRun())
    assert capsys.readouterr().err.count("step 1/10") == 3


# ------------------------------------------------------------- MADDPG and MAVEN
BASELINES = {"maddpg": {}, "maven": {"latent_policy": "learned"}}


@pytest.mark.parametrize("algo", sorted(BASELINES))
def test_baseline_runs_are_deterministic_and_resume_bitwise(tmp_path, algo):
    """2K steps = K steps + a resume for K more, bitwise (K = 18 is mid-episode, T = 4)."""
    over = {"warmup_steps": 6, "eval_every": 10, "eval_episodes": 2, "checkpoint_every": 0}
    over |= BASELINES[algo]
    factory = product_factory(horizon=4)
    for name, steps, seed in (("full", 36, 0), ("again", 36, 0), ("other", 36, 1), ("half", 18, 0)):
        cfg = tiny(PRODUCT, algo, total_steps=steps, seed=seed, **over)
        T.train(cfg, tmp_path / name, factory)
    meta = from_json_array(read_npz(tmp_path / "half" / T.CHECKPOINT)["meta"])
    assert meta["step"] == 18 and meta["episode"] is not None  # mid-episode checkpoint
    T.resume(tmp_path / "half", total_steps=36, env_factory=factory)
    assert_same_checkpoint(tmp_path / "full", tmp_path / "again")
    assert_same_checkpoint(tmp_path / "full", tmp_path / "half")
    with pytest.raises(AssertionError):
        assert_same_checkpoint(tmp_path / "full", tmp_path / "other")
    header, rows = read_csv(tmp_path / "full" / T.EVALS)
    losses = rows[1:, header.index(T.LOSS_KEYS[0]) :]  # after the step-0 row (D-173)
    assert np.all(np.isfinite(losses))  # every loss key is logged once updates run


def test_maven_latent_is_drawn_once_per_episode_and_fed_at_every_step(tmp_path):
    """k_e = floor(K u_e), u_e the e-th uniform of the latent stream; a_t = pi(o, onehot(k_e))."""
    over = {"warmup_steps": 0, "update_every": 100, "eval_every": 100}
    cfg = tiny(PRODUCT, "maven", total_steps=12, **over)  # no gradient step: the initial actor
    run = T.train(cfg, tmp_path / "r", product_factory(horizon=3))
    latent_rng = np.random.default_rng(stream_seed(0, "latent"))
    k = np.floor(2 * latent_rng.random(4)).astype(int)  # (E,) uniform over K = 2 categories
    assert np.array_equal(run.buffer.arrays["latent"][:12], np.repeat(k, 3))
    explore = np.random.default_rng(stream_seed(0, "explore"))
    init = T.new_run(cfg, run.dims).state.params["actor"]
    for t in range(12):
        z = np.eye(2)[[k[t // 3]]]  # (1, K)
        eps = explore.standard_normal((2, 1, 1))
        a = maven.policy_act(init, np.ones((2, 1, 1)), z, eps, cfg.algo, run.dims)  # (N, 1, A)
        assert np.array_equal(run.buffer.arrays["actions"][:, t], a[:, 0])


def test_maven_minibatches_carry_their_episode_latents_and_the_latent_policy_learns(
    tmp_path, monkeypatch
):
    """Update u reads batch.latent = the stored k at its indices; one REINFORCE step per episode."""
    real, seen = algorithms.ALGORITHMS["maven"], []

    def recording(state, batch, *rest):
        seen.append(batch)
        return real.update_step_recorded(state, batch, *rest)

    monkeypatch.setitem(
        algorithms.ALGORITHMS, "maven", dataclasses.replace(real, update_step_recorded=recording)
    )
    over = {"warmup_steps": 5, "eval_every": 100, "latent_policy": "learned", "batch_size": 8}
    run = T.train(tiny(PRODUCT, "maven", total_steps=20, **over), tmp_path / "r")
    replay = np.random.default_rng(stream_seed(0, "replay"))
    stored = run.buffer.arrays["latent"][:20]  # (T,) one-shot episodes: one k per step
    assert len(seen) == 16 and len(set(stored.tolist())) == 2
    for u, batch in enumerate(seen):  # update u runs after env step 5 + u, on 5 + u transitions
        assert isinstance(batch, maven.MAVENBatch)
        assert np.array_equal(batch.latent, stored[replay.integers(0, 5 + u, size=8)])
    assert run.episodes == 20 and run.state.adam["latent"].t == 20  # D-127: warm-up included
    init = T.new_run(run.config, run.dims).state.params["latent"].flat
    assert not np.array_equal(run.state.params["latent"].flat, init)


def test_maddpg_collects_with_clipped_gaussian_exploration_and_draws_no_update_noise(tmp_path):
    """a_t = clip(tanh(MLP(o)) + sigma eps_t, -1, 1) (D-111); no update noise is drawn (D-117)."""
    over = {"warmup_steps": 0, "update_every": 100, "eval_every": 100, "explore_sigma": 0.5}
    cfg = tiny(PRODUCT, "maddpg", total_steps=10, **over)
    run = T.train(cfg, tmp_path / "r")
    out, _ = mlp_forward(run.state.params["actor"].group("policy"), np.ones((2, 1, 1)))
    explore = np.random.default_rng(stream_seed(0, "explore"))
    eps = np.stack([explore.standard_normal((2, 1)) for _ in range(10)], axis=1)  # (N, T, A)
    expected = np.clip(np.tanh(out) + 0.5 * eps, -1.0, 1.0)  # (N, T, A)
    assert np.array_equal(run.buffer.arrays["actions"][:, :10], expected)
    assert np.any(np.abs(expected) == 1.0)  # the clip is exercised at sigma = 0.5
    updated = T.train(tiny(PRODUCT, "maddpg", total_steps=10, warmup_steps=2), tmp_path / "u")
    fresh = np.random.default_rng(stream_seed(0, "update"))
    assert updated.state.n_updates > 0
    assert updated.rngs["update"].bit_generator.state == fresh.bit_generator.state


def test_algorithms_without_an_episode_latent_store_none(tmp_path):
    run = T.train(tiny(PRODUCT, "vm3ac", total_steps=6, z_dim=2, eval_every=100), tmp_path / "r")
    assert np.all(run.buffer.arrays["latent"][:6] == algorithms.NO_LATENT)


# --------------------------------------------------------------- learning is real
def assert_beats_random_and_untrained(cfg, run, episodes):
    """Trained return > the random and the untrained policy's by MARGIN_SE, and > 0.5."""
    env = ArrayEnv(ProductGame())
    trained = T.evaluate_actor(cfg, run.dims, run.state.params, env, 0)["sample"].returns
    untrained_state = T.new_run(cfg, run.dims).state
    untrained = T.evaluate_actor(cfg, run.dims, untrained_state.params, env, 0)["sample"].returns
    rng = np.random.default_rng(12345)
    random = []
    for _ in range(episodes):
        env.reset(seed=0)
        random.append(env.step(rng.uniform(-1.0, 1.0, size=(2, 1))).rewards[0])
    for baseline in (np.array(random), untrained):
        se = np.sqrt(trained.var(ddof=1) / episodes + baseline.var(ddof=1) / episodes)
        assert trained.mean() - baseline.mean() > MARGIN_SE * se
    assert trained.mean() > 0.5  # far above the random policy's E[r] = 0


def test_trained_vm3ac_beats_the_random_policy_on_the_product_game(tmp_path):
    """r = a1 a2 (one shot): random and untrained policies earn ~0; coordination earns ~1."""
    episodes = 400
    cfg = resolve_config(
        PRODUCT,
        "vm3ac",
        {"hidden": "32,32", "batch_size": 64, "warmup_steps": 200, "total_steps": 1000}
        | {"eval_every": 1000, "eval_episodes": episodes, "z_dim": 2, "beta": 0.02},
    )
    assert_beats_random_and_untrained(cfg, T.train(cfg, tmp_path / "r"), episodes)


@pytest.mark.parametrize(
    ("algo", "extra"), [("maddpg", {}), ("maven", {"beta": 0.02, "latent_policy": "learned"})]
)
def test_trained_baselines_beat_the_random_policy_through_the_loop(tmp_path, algo, extra):
    """The product game through train.py: MADDPG evaluated as mu(o), MAVEN with its latent."""
    episodes = 400
    over = {"hidden": "32,32", "batch_size": 64, "lr": 1e-3, "warmup_steps": 200}
    over |= {"total_steps": 900, "eval_every": 1000, "eval_episodes": episodes}
    cfg = resolve_config(PRODUCT, algo, over | extra)
    assert_beats_random_and_untrained(cfg, T.train(cfg, tmp_path / "r"), episodes)


# ---------------------------------------------------------------- smoke
@pytest.mark.smoke
@pytest.mark.parametrize("env", sorted(PAPER_PRESETS))
@pytest.mark.parametrize("algo", ALGOS)
def test_every_algorithm_trains_evaluates_and_resumes_on_every_preset(tmp_path, env, algo):
    over = {"hidden": "8", "batch_size": 4, "warmup_steps": 3, "total_steps": 6}
    over |= {"eval_every": 6, "eval_episodes": 1, "checkpoint_every": 3, "buffer_size": 64}
    T.train(resolve_config(env, algo, over), tmp_path / "r")
    run = T.resume(tmp_path / "r", total_steps=8)
    saved, res, _ = T.evaluate_saved(tmp_path / "r", episodes=1, exec_z="shared_seed")
    assert run.step == 8 and saved.step == 8 and np.isfinite(res.mean)


# ---------------------------------------------------------- allocator (D-152)
def test_allocator_tuning_is_opt_in_and_a_no_op_outside_glibc(monkeypatch):
    """Without VM3AC_TUNE_MALLOC=1 nothing is called; a non-glibc C library is left alone."""
    calls = []
    monkeypatch.delenv(_malloc.TUNE_MALLOC_ENV, raising=False)
    monkeypatch.setattr(_malloc, "tune_allocator", lambda: calls.append(1) or True)
    assert _malloc.tune_allocator_if_asked() is False and not calls
    monkeypatch.setenv(_malloc.TUNE_MALLOC_ENV, "1")
    assert _malloc.tune_allocator_if_asked() is True and calls == [1]
    monkeypatch.undo()
    monkeypatch.setattr(_malloc.platform, "libc_ver", lambda: ("", ""))
    monkeypatch.setattr(_malloc.ctypes, "CDLL", lambda *a: pytest.fail("CDLL loaded outside glibc"))
    assert _malloc.tune_allocator() is False


def test_the_training_loop_never_touches_the_allocator():
    """D-152: the tuning is an opt-in of the command line, not on the algorithm's path."""
    assert not hasattr(T, "tune_allocator") and not hasattr(T, "tune_allocator_if_asked")


def test_tuned_allocator_trains_bitwise_the_same_run(tmp_path):
    """D-152: ``vm3ac train`` with VM3AC_TUNE_MALLOC=1 (a fresh process): the same checkpoint."""
    import os
    import platform
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from vm3ac_ref import _malloc, cli\n"
        "applied, real = [], _malloc.tune_allocator\n"
        "_malloc.tune_allocator = lambda: applied.append(real()) or applied[-1]\n"
        "status = cli.main(['train', '--env', 'cn3', '--steps', '90', '--out', sys.argv[1],\n"
        "    '--quiet', '--set', 'hidden=16,16', 'batch_size=32', 'warmup_steps=50',\n"
        "    'buffer_size=10000', 'eval_every=1000'])\n"
        "print(status, applied)\n"
    )
    outputs = []
    for flag, name in (("0", "plain"), ("1", "tuned")):
        env = os.environ | {_malloc.TUNE_MALLOC_ENV: flag}
        done = subprocess.run(
            [sys.executable, "-c", code, str(tmp_path / name)],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
        assert done.returncode == 0, done.stderr
        outputs.append(done.stdout.strip())
    assert outputs == ["0 []", f"0 [{platform.libc_ver()[0] == 'glibc'}]"]
    assert_same_checkpoint(tmp_path / "plain", tmp_path / "tuned")
