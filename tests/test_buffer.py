"""vm3ac_ref.buffer: ring semantics, sampling law and layout, checkpoint round trips."""

import numpy as np
import pytest
from scipy import stats

from vm3ac_ref.batch import Dims
from vm3ac_ref.buffer import FIELDS, NO_LATENT, ReplayBuffer

DIMS = Dims(n_agents=3, obs_dim=4, act_dim=2, x_dim=5)
# Significance level of the uniformity test: a wrong sampler (e.g. one that
# never draws the newest slot) fails it with p << 1e-6 at these counts.
UNIFORM_ALPHA = 1e-4


def _transition(k: int, dims: Dims = DIMS):
    """Transition number k, every entry a distinct function of k (to tell rows apart)."""
    N, O, A, X = dims.n_agents, dims.obs_dim, dims.act_dim, dims.x_dim
    base = 1000.0 * k
    return dict(
        x=base + np.arange(X, dtype=np.float64),
        obs=base + 100 + np.arange(N * O, dtype=np.float64).reshape(N, O),
        actions=np.tanh(base + np.arange(N * A, dtype=np.float64)).reshape(N, A) * 0.5,
        rewards=base + 200 + np.arange(N, dtype=np.float64),
        x_next=base + 300 + np.arange(X, dtype=np.float64),
        obs_next=base + 400 + np.arange(N * O, dtype=np.float64).reshape(N, O),
        terminated=k % 3 == 0,
        truncated=k % 3 == 1,
        latent=k % 4,
    )


def _filled(capacity: int, n: int, dtype="float64") -> ReplayBuffer:
    buf = ReplayBuffer(capacity, DIMS, dtype)
    for k in range(n):
        buf.add(**_transition(k))
    return buf


def test_sample_equals_a_loop_over_the_drawn_indices():
    buf = _filled(10, 7)
    batch = buf.sample(np.random.default_rng(5), 6)
    idx = np.random.default_rng(5).integers(0, 7, size=6)  # the documented single draw
    for b, k in enumerate(idx):
        t = _transition(int(k))
        assert np.array_equal(batch.x[b], t["x"])
        assert np.array_equal(batch.x_next[b], t["x_next"])
        for i in range(DIMS.n_agents):
            assert np.array_equal(batch.obs[i, b], t["obs"][i])
            assert np.array_equal(batch.obs_next[i, b], t["obs_next"][i])
            assert np.array_equal(batch.actions[i, b], t["actions"][i])
            assert batch.rewards[i, b] == t["rewards"][i]
        assert batch.terminated[b] == (1.0 if t["terminated"] else 0.0)
    assert batch.obs.shape == (3, 6, 4) and batch.actions.shape == (3, 6, 2)
    assert batch.rewards.shape == (3, 6) and batch.terminated.shape == (6,)


def test_ring_keeps_the_newest_capacity_transitions():
    buf = _filled(5, 8)
    assert len(buf) == 5 and buf.ptr == 3
    kept = sorted(round(float(v) / 1000) for v in buf.arrays["x"][:, 0])
    assert kept == [3, 4, 5, 6, 7]
    # slot 0 was overwritten by transition 5 (8 - 5 = 3 overwrites: slots 0, 1, 2)
    assert np.array_equal(buf.arrays["x"][0], _transition(5)["x"])


def test_sampling_is_uniform_with_replacement():
    buf = _filled(8, 8)
    batch = buf.sample(np.random.default_rng(0), 40_000)
    ids = np.round(batch.x[:, 0] / 1000).astype(int)  # (B,)
    counts = np.bincount(ids, minlength=8)
    assert stats.chisquare(counts).pvalue > UNIFORM_ALPHA
    assert batch.x.shape[0] > len(buf)  # more draws than rows: with replacement


def test_same_generator_state_gives_the_same_batch():
    buf = _filled(20, 15)
    a = buf.sample(np.random.default_rng(3), 9)
    b = buf.sample(np.random.default_rng(3), 9)
    for name in ("x", "obs", "actions", "rewards", "x_next", "obs_next", "terminated"):
        assert np.array_equal(getattr(a, name), getattr(b, name))


@pytest.mark.parametrize("n", [0, 4, 6, 13])
def test_checkpoint_round_trip_is_exact_and_saves_only_the_filled_part(n):
    buf = _filled(6, n)
    arrays = buf.to_arrays()
    assert arrays["x"].shape == (min(n, 6), DIMS.x_dim)
    assert arrays["obs"].shape == (DIMS.n_agents, min(n, 6), DIMS.obs_dim)
    back = ReplayBuffer.from_arrays(arrays, DIMS, "float64")
    assert (back.size, back.ptr, back.capacity) == (buf.size, buf.ptr, buf.capacity)
    for k in FIELDS:
        assert np.array_equal(back.arrays[k], buf.arrays[k])
    # continuing after the restore is the same as never stopping
    for k in range(n, n + 4):
        buf.add(**_transition(k))
        back.add(**_transition(k))
    for k in FIELDS:
        assert np.array_equal(back.arrays[k], buf.arrays[k])


def test_from_arrays_rejects_a_mismatched_field():
    arrays = _filled(6, 3).to_arrays()
    arrays["obs"] = arrays["obs"][:, :2]
    with pytest.raises(ValueError, match="field obs"):
        ReplayBuffer.from_arrays(arrays, DIMS, "float64")


def test_float32_buffer_stores_its_own_dtype():
    buf = _filled(4, 2, dtype="float32")
    batch = buf.sample(np.random.default_rng(0), 3)
    assert batch.obs.dtype == np.float32 and batch.terminated.dtype == np.float32
    assert buf.arrays["truncated"].dtype == bool
    assert buf.arrays["x"][1, 0] == np.float32(1000.0)


def test_bad_inputs_raise_naming_the_field():
    buf = ReplayBuffer(4, DIMS, "float64")
    t = _transition(1)
    with pytest.raises(ValueError, match="obs"):
        buf.add(**{**t, "obs": np.zeros((2, 4))})
    with pytest.raises(ValueError, match="rewards: expected finite"):
        buf.add(**{**t, "rewards": np.array([0.0, np.nan, 0.0])})
    with pytest.raises(ValueError, match="empty"):
        buf.sample(np.random.default_rng(0), 2)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(0, DIMS, "float64")
    buf.add(**t)
    with pytest.raises(ValueError, match="batch_size"):
        buf.sample(np.random.default_rng(0), 0)


# ------------------------------------------------------------- episode latents
def test_sample_with_latent_is_sample_plus_the_stored_latents_of_the_same_draw():
    buf = _filled(10, 13)  # wrapped: slot s holds transition 10 + s for s < 3
    batch, latent = buf.sample_with_latent(np.random.default_rng(7), 9)
    same = buf.sample(np.random.default_rng(7), 9)
    for name in ("x", "obs", "actions", "rewards", "x_next", "obs_next", "terminated"):
        assert np.array_equal(getattr(batch, name), getattr(same, name))
    ids = np.round(batch.x[:, 0] / 1000).astype(int)  # (B,) the transitions drawn
    assert latent.dtype == np.int64 and latent.tolist() == [k % 4 for k in ids]


def test_latent_defaults_to_none_and_must_be_an_int():
    buf = ReplayBuffer(4, DIMS, "float64")
    t = {k: v for k, v in _transition(2).items() if k != "latent"}
    buf.add(**t)
    assert buf.arrays["latent"][0] == NO_LATENT == -1
    for bad in (1.0, True, "1"):
        with pytest.raises(ValueError, match="latent"):
            buf.add(**t, latent=bad)
