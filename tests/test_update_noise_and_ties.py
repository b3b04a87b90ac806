"""Known-answer tests of two conventions of the update step: D-73 (noise order), D-75 (ties).

* D-73: ``sample_noise`` draws z (B, Z), then eps (N, B, A), then z_extra
  (L-1, B, Z), as float64 standard normals from the given Generator, stored in
  ``cfg.dtype``.  Checked bitwise against the same three draws made here in
  that order, against the first literal draws of ``default_rng(0)``, and by
  the generator state left behind.
* D-75: with ``actor_q = "min"`` the actor's critic is ``min(Q^{i,1}, Q^{i,2})``
  per sample and its gradient goes to the smaller critic, to critic 1 at a
  tie.  Checked on a hand-built 2-agent MA-AC instance (beta = 0, so the
  actor loss is ``-mean_b Q_min``) whose actions are exactly 0 (zero policy
  mean, eps = 0) and whose critics are ``Q^{i,1} = b_i`` (constant) and
  ``Q^{i,2} = relu(w_i a^i + 1) + 1/2`` (slope w_i in a^i): the gradient of
  the policy mean head is 0 when critic 1 is the minimum or tied, and exactly
  ``-w_i`` (``d a / d m = 1 - tanh(0)^2 = 1``) when critic 2 is the minimum.
"""

from __future__ import annotations

import numpy as np
import pytest

from vm3ac_ref.batch import Batch, Dims, Noise
from vm3ac_ref.config import VM3ACConfig
from vm3ac_ref.update import compute_gradients, init_state, sample_noise

# The first standard normals of numpy's default_rng(0) (PCG64, ziggurat), the D-73 known answer.
FIRST_NORMALS_OF_SEED_0 = (0.1257302210933933, -0.1321048632913019, 0.6404226504432821)


# ------------------------------------------------------------------------ D-73
@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize(("estimator", "n_lat"), [("conditional", 1), ("nce", 3)])
def test_sample_noise_draws_z_then_eps_then_extra_latents_as_float64_normals(
    dtype, estimator, n_lat
):
    cfg = VM3ACConfig(z_dim=3, entropy_estimator=estimator, n_latent_samples=n_lat, dtype=dtype)
    dims, B = Dims(2, 4, 2, 8), 5
    rng = np.random.default_rng(7)
    noise = sample_noise(rng, B, dims, cfg)
    ref = np.random.default_rng(7)
    z = ref.standard_normal((B, 3))
    eps = ref.standard_normal((2, B, 2))
    extra = ref.standard_normal((n_lat - 1, B, 3))
    for got, want in ((noise.z, z), (noise.eps, eps), (noise.z_extra, extra)):
        assert got.dtype == np.dtype(dtype)
        assert np.array_equal(got, want.astype(dtype))
    assert rng.bit_generator.state == ref.bit_generator.state  # nothing else was drawn


def test_sample_noise_first_values_are_the_literal_first_normals_of_the_stream():
    noise = sample_noise(np.random.default_rng(0), 1, Dims(1, 1, 1, 1), VM3ACConfig(z_dim=2))
    assert tuple(noise.z[0]) == FIRST_NORMALS_OF_SEED_0[:2]  # z first (B = 1, Z = 2)
    assert noise.eps[0, 0, 0] == FIRST_NORMALS_OF_SEED_0[2]  # then eps


# ------------------------------------------------------------------------ D-75
SLOPE = (0.7, -1.3)  # w_i: d Q^{i,2} / d a^i at a = 0
N, O, A, X, B = 2, 1, 1, 2, 3


def _tie_instance(q1_bias: float):
    """MA-AC, actor_q="min"; a = 0 exactly; Q^{i,1} = q1_bias, Q^{i,2}(a = 0) = 1.5."""
    cfg = VM3ACConfig(algo="ma-ac", actor_q="min", hidden=(2,), batch_size=B)
    dims = Dims(N, O, A, X)
    state = init_state(np.random.default_rng(0), dims, cfg)
    actor, critic = state.params["actor"], state.params["critic"]
    actor.flat[:] = 0.0  # policy mean 0 (and raw log-std 0) for every input
    critic.flat[:] = 0.0
    for i in range(N):
        critic["q/b1"][i, 0, 0] = q1_bias  # Q^{i,1}: a constant
        k = N + i  # Q^{i,2}
        critic["q/W0"][k, X + i * A, 0] = SLOPE[i]  # hidden unit 0 sees a^i
        critic["q/b0"][k, 0, 0] = 1.0  # relu(w a + 1) is active at a = 0
        critic["q/W1"][k, 0, 0] = 1.0
        critic["q/b1"][k, 0, 0] = 0.5  # Q^{i,2}(x, 0) = 1.5
    rng = np.random.default_rng(1)
    batch = Batch(
        x=rng.standard_normal((B, X)),
        obs=rng.standard_normal((N, B, O)),
        actions=rng.uniform(-1, 1, (N, B, A)),
        rewards=rng.standard_normal((N, B)),
        x_next=rng.standard_normal((B, X)),
        obs_next=rng.standard_normal((N, B, O)),
        terminated=np.zeros(B),
    )
    noise = Noise(np.zeros((B, 0)), np.zeros((N, B, A)), np.zeros((0, B, 0)))
    return state, batch, noise, cfg, dims


@pytest.mark.parametrize(
    ("q1_bias", "gets_critic_2"),
    [(1.5, False), (1.4, False), (1.6, True)],
    ids=["tie-goes-to-critic-1", "critic-1-smaller", "critic-2-smaller"],
)
def test_min_critic_gradient_goes_to_the_smaller_critic_and_to_critic_1_at_a_tie(
    q1_bias, gets_critic_2
):
    state, batch, noise, cfg, dims = _tie_instance(q1_bias)
    grads, losses = compute_gradients(state, batch, noise, cfg, dims)
    q_min = min(q1_bias, 1.5)
    np.testing.assert_allclose(losses["loss_actor"], -q_min, rtol=1e-15)  # -mean_b Q_min
    d_mean = grads["actor"]["policy/b1"][:, 0, 0]  # (N,) the mean head's bias
    expected = -np.array(SLOPE) if gets_critic_2 else np.zeros(N)
    np.testing.assert_allclose(d_mean, expected, rtol=1e-15, atol=0.0)
