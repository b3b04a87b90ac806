"""Tests of vm3ac_ref.losses and vm3ac_ref.information (derivations Sec. 5, G6-G13, G16).

Evidence used: central finite differences in float64 (tests/gradcheck.py) of
every loss with respect to every parameter it trains, the noise and the
stop-gradient constants held fixed; the full loss with term (a) made live
(G7); SciPy densities (``multivariate_normal``, ``norm``, ``logsumexp``) as
independent oracles of the log-q terms and the entropy estimators; plain loops
over agents and partners for the index bookkeeping of term (a) and M^i.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy import special, stats

from tests.gradcheck import (
    GRAD_RTOL,
    N_DIRS,
    directional_derivatives,
    grad_rel_error,
    numerical_grad,
    rel_error,
)
from tests.mlp_oracle import mlp_forward
from vm3ac_ref.batch import Batch, Dims, Noise
from vm3ac_ref.config import VM3ACConfig
from vm3ac_ref.distributions import squashed_gaussian_log_prob
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.information import (
    log_pi_backward,
    log_pi_estimate,
    log_q_pairs,
    log_q_pairs_backward,
    logmeanexp,
    mi_term,
    term_a,
)
from vm3ac_ref.losses import (
    ActorConstants,
    actor_loss,
    critic_loss,
    critic_target,
    sample_actions,
    value_loss,
)
from vm3ac_ref.networks import q_input
from vm3ac_ref.update import init_state, sample_noise

N_EXAMPLES = 12  # Hypothesis examples per FD property (each runs ~40 loss evaluations)
EXACT = 0.0  # quantities that must agree bitwise (same operations on the same numbers)
SUM_ORDER_ATOL = 1e-12  # batched vs loop/oracle: the same terms summed in another order
MEAN_RTOL = 1e-12  # a duplicated batch: the mean of 2B equal halves, one rounding apart
G7_RTOL = 1e-5  # difference of two FD vectors: each carries ~1e-9 relative FD error

ALGOS = ["vm3ac", "ma-sac", "ma-ac", "i-sac", "vm3ac-z0"]
seeds = st.integers(0, 2**32 - 1)


# ------------------------------------------------------------------ fixtures
def make_problem(cfg: VM3ACConfig, seed: int, n: int = 3, b: int = 4, o: int = 3, a: int = 2):
    """Small float64 networks, a batch with x = all observations, and the step's noise."""
    dims = Dims(n, o, a, n * o)
    rng = np.random.default_rng(seed)
    state = init_state(rng, dims, cfg)
    obs = rng.standard_normal((n, b, o))
    obs_next = rng.standard_normal((n, b, o))
    fields = dict(
        x=obs.transpose(1, 0, 2).reshape(b, n * o),
        obs=obs,
        actions=rng.uniform(-0.99, 0.99, (n, b, a)),
        rewards=rng.standard_normal((n, b)),
        x_next=obs_next.transpose(1, 0, 2).reshape(b, n * o),
        obs_next=obs_next,
        terminated=(rng.random(b) < 0.3).astype(np.float64),
    )
    batch = Batch(**{k: v.astype(cfg.dtype) for k, v in fields.items()})
    return dims, state, batch, sample_noise(rng, b, dims, cfg)


def as_flat(layout: FlatParams, grads: dict) -> np.ndarray:
    """Gradients keyed like the layout, written into a zero buffer (missing tensors stay 0)."""
    out = layout.zeros_like()
    out.assign(grads)
    return out.flat


def cfg_small(**kw) -> VM3ACConfig:
    base = {"hidden": (8, 8), "z_dim": 2, "beta": 0.3}
    return VM3ACConfig(**{**base, **kw})


configs = st.builds(
    lambda algo, est, aq, coef, beta: cfg_small(
        algo=algo,
        entropy_estimator=est,
        n_latent_samples=3 if est == "nce" else 1,
        actor_q=aq,
        mi_coef=coef,
        beta=beta,
    ),
    algo=st.sampled_from(ALGOS),
    est=st.sampled_from(["conditional", "nce"]),
    aq=st.sampled_from(["q1", "min"]),
    coef=st.sampled_from(["paper", "bound"]),
    beta=st.sampled_from([0.0, 0.3, 2.0]),
)


def actor_surrogate(state, batch, noise, cfg, dims, const):
    """theta -> sum_i L^i(theta) with the stop-gradient constants frozen (derivations G7-G8)."""
    actor, critic = state.params["actor"], state.params["critic"]

    def f(theta):
        loss, _, _ = actor_loss(
            actor.with_flat(theta), critic, batch.obs, batch.x, noise, cfg, dims, const
        )
        return float(loss.sum())

    return f


# ------------------------------------------------------------------- actor
@settings(max_examples=N_EXAMPLES)
@given(cfg=configs, seed=seeds, n=st.integers(2, 3))
@example(cfg=cfg_small(entropy_estimator="nce", n_latent_samples=4), seed=0, n=3)
@example(cfg=cfg_small(actor_q="min"), seed=1, n=2)
def test_actor_gradient_matches_finite_differences_of_its_surrogate(cfg, seed, n):
    """G5, G6, G8, G16: through a~ into the critic and the q_xi input, log pi, and xi."""
    dims, state, batch, noise = make_problem(cfg, seed, n=n)
    actor = state.params["actor"]
    _, grads, aux = actor_loss(actor, state.params["critic"], batch.obs, batch.x, noise, cfg, dims)
    f = actor_surrogate(state, batch, noise, cfg, dims, aux.const)
    rng = np.random.default_rng(seed)
    assert grad_rel_error(f, actor.flat.copy(), as_flat(actor, grads), rng) < GRAD_RTOL


def test_actor_gradient_matches_finite_differences_coordinatewise():
    """G8 on every coordinate (no directions) for the paper's configuration."""
    cfg = cfg_small(hidden=(5, 5))
    dims, state, batch, noise = make_problem(cfg, 7, n=3, b=3)
    actor = state.params["actor"]
    _, grads, aux = actor_loss(actor, state.params["critic"], batch.obs, batch.x, noise, cfg, dims)
    f = actor_surrogate(state, batch, noise, cfg, dims, aux.const)
    g_fd = numerical_grad(f, actor.flat.copy())
    np.testing.assert_allclose(as_flat(actor, grads), g_fd, rtol=1e-5, atol=1e-8)


def _live_term_a(state, batch, noise, cfg, dims, a_sg):
    """theta -> lambda^{i|j}(phi^i) = log q_{xi_0^j}(a~^i(phi^i) | sg(a^j)): term (a) made live."""
    qxi0 = state.params["actor"].group("qxi")

    def lam_a(theta):
        policy = state.params["actor"].with_flat(theta).group("policy")
        a_live, _, _ = sample_actions(policy, batch.obs, noise, cfg)
        lam, _ = log_q_pairs(qxi0, batch.obs, a_sg, a_live, cfg.sigma_q)  # net j predicts a^i
        return term_a(lam)  # (N, N-1, B)

    return lam_a


def test_stop_gradient_on_term_a_fd_of_full_loss_differs_by_exactly_its_gradient():
    """G7: FD of the surrogate = analytic; FD of the full loss - analytic = FD of L_a."""
    cfg = cfg_small()
    dims, state, batch, noise = make_problem(cfg, 21)
    actor, c = state.params["actor"], cfg.mi_coefficient(dims.n_agents)
    _, grads, aux = actor_loss(actor, state.params["critic"], batch.obs, batch.x, noise, cfg, dims)
    lam_a = _live_term_a(state, batch, noise, cfg, dims, aux.const.a_sg)
    np.testing.assert_allclose(lam_a(actor.flat), aux.const.lam_a, rtol=0, atol=SUM_ORDER_ATOL)
    surrogate = actor_surrogate(state, batch, noise, cfg, dims, aux.const)

    def full(theta):
        const = ActorConstants(aux.const.a_sg, lam_a(theta))
        return actor_surrogate(state, batch, noise, cfg, dims, const)(theta)

    def loss_a(theta):  # L_a = -c mean_b sum_j lambda^{i|j}, summed over agents
        return float(-c * lam_a(theta).sum(axis=1).mean(axis=1).sum())

    rng = np.random.default_rng(0)
    dirs = rng.standard_normal((N_DIRS, actor.flat.size))
    g = as_flat(actor, grads)
    analytic = (dirs / np.linalg.norm(dirs, axis=1, keepdims=True)) @ g
    fd_sur, fd_full, fd_a = (
        directional_derivatives(h, actor.flat, dirs) for h in (surrogate, full, loss_a)
    )
    assert rel_error(analytic, fd_sur) < GRAD_RTOL
    assert rel_error(fd_full - analytic, fd_a) < G7_RTOL
    assert np.linalg.norm(fd_a) > 1e-3 * np.linalg.norm(analytic)  # term (a) really has a gradient


def test_actor_step_sends_nothing_to_the_critics_or_to_other_agents():
    """L^i does not depend on agent j's actor slices (j != i); no critic key in the gradient."""
    cfg = cfg_small()
    dims, state, batch, noise = make_problem(cfg, 4)
    actor, critic = state.params["actor"], state.params["critic"]
    critic_before = critic.flat.copy()
    loss, grads, aux = actor_loss(actor, critic, batch.obs, batch.x, noise, cfg, dims)
    assert set(grads) == set(actor.names())
    np.testing.assert_array_equal(critic.flat, critic_before)
    rng = np.random.default_rng(1)
    for j in range(dims.n_agents):
        moved = actor.copy()
        for name in moved.names():
            moved[name][j] += rng.standard_normal(moved[name][j].shape)
        loss_j, _, _ = actor_loss(moved, critic, batch.obs, batch.x, noise, cfg, dims, aux.const)
        others = np.arange(dims.n_agents) != j
        np.testing.assert_array_equal(loss_j[others], loss[others])
        assert loss_j[j] != loss[j]


@pytest.mark.parametrize("algo", ["vm3ac", "vm3ac-z0"])
def test_zero_temperature_gives_exactly_zero_xi_gradient(algo):
    """G9: with beta = 0 the coefficient c is 0, so xi is never trained."""
    for beta, zero in ((0.0, True), (0.3, False)):
        cfg = cfg_small(algo=algo, beta=beta)
        dims, state, batch, noise = make_problem(cfg, 9)
        _, grads, _ = actor_loss(*state.params.values(), batch.obs, batch.x, noise, cfg, dims)
        xi = np.concatenate([g.ravel() for k, g in grads.items() if k.startswith("qxi/")])
        assert np.all(xi == 0.0) == zero


# ---------------------------------------------------------------- V and Q
@settings(max_examples=N_EXAMPLES)
@given(seed=seeds, algo=st.sampled_from(ALGOS))
def test_value_loss_gradient_matches_finite_differences(seed, algo):
    """G10: (V - V_hat) dV/dpsi with V_hat a constant."""
    cfg = cfg_small(algo=algo)
    dims, state, batch, _ = make_problem(cfg, seed)
    critic = state.params["critic"]
    v_hat = np.random.default_rng(seed).standard_normal((dims.n_agents, 4))
    v_in = batch.x if cfg.centralized else batch.obs
    _, grads, _ = value_loss(critic.group("v"), v_in, v_hat)

    def f(theta):
        return float(value_loss(critic.with_flat(theta).group("v"), v_in, v_hat)[0].sum())

    g = as_flat(critic, {f"v/{k}": v for k, v in grads.items()})
    assert grad_rel_error(f, critic.flat.copy(), g, np.random.default_rng(0)) < GRAD_RTOL


@settings(max_examples=N_EXAMPLES)
@given(seed=seeds, algo=st.sampled_from(ALGOS))
def test_critic_loss_gradient_matches_finite_differences(seed, algo):
    """G11: both critics, buffer actions, Q_hat a constant."""
    cfg = cfg_small(algo=algo)
    dims, state, batch, _ = make_problem(cfg, seed)
    critic = state.params["critic"]
    q_hat = np.random.default_rng(seed).standard_normal((dims.n_agents, 4))
    q_in = q_input(batch.x, batch.obs, batch.actions, cfg.centralized)
    loss, grads, _ = critic_loss(critic.group("q"), q_in, q_hat)
    assert loss.shape == (2, dims.n_agents)

    def f(theta):
        return float(critic_loss(critic.with_flat(theta).group("q"), q_in, q_hat)[0].sum())

    g = as_flat(critic, {f"q/{k}": v for k, v in grads.items()})
    assert grad_rel_error(f, critic.flat.copy(), g, np.random.default_rng(0)) < GRAD_RTOL


def test_critic_target_masks_terminal_transitions_and_bootstraps_truncations():
    rng = np.random.default_rng(0)
    r, v_next = rng.standard_normal((3, 6)), rng.standard_normal((3, 6))
    done = np.array([0.0, 1.0, 0.0, 1.0, 0.0, 0.0])
    q_hat = critic_target(r, done, v_next, 0.9)
    for i in range(3):
        for b in range(6):
            want = r[i, b] if done[b] == 1.0 else r[i, b] + 0.9 * v_next[i, b]
            assert q_hat[i, b] == pytest.approx(want, abs=1e-15)


def _doubled(batch: Batch, noise: Noise) -> tuple[Batch, Noise]:
    """The batch and its noise concatenated with themselves along B."""
    cat = {f.name: getattr(batch, f.name) for f in dataclasses.fields(batch)}
    axis = {"x": 0, "x_next": 0, "terminated": 0}
    cat = {k: np.concatenate([v, v], axis=axis.get(k, 1)) for k, v in cat.items()}
    z2 = np.concatenate([noise.z, noise.z], 0)
    return Batch(**cat), Noise(
        z2, np.concatenate([noise.eps] * 2, 1), np.concatenate([noise.z_extra] * 2, 1)
    )


def test_losses_are_batch_means_so_a_duplicated_batch_changes_nothing():
    """G13: every loss is (1/B) sum_b, so repeating the batch keeps values and gradients."""
    cfg = cfg_small(entropy_estimator="nce", n_latent_samples=2)
    dims, state, batch, noise = make_problem(cfg, 13)
    batch2, noise2 = _doubled(batch, noise)
    actor, critic = state.params["actor"], state.params["critic"]
    l1, g1, _ = actor_loss(actor, critic, batch.obs, batch.x, noise, cfg, dims)
    l2, g2, _ = actor_loss(actor, critic, batch2.obs, batch2.x, noise2, cfg, dims)
    np.testing.assert_allclose(l2, l1, rtol=MEAN_RTOL)
    np.testing.assert_allclose(as_flat(actor, g2), as_flat(actor, g1), rtol=1e-10, atol=1e-14)
    q_hat = np.arange(12.0).reshape(3, 4) / 7
    qa, qg, _ = critic_loss(
        critic.group("q"), q_input(batch.x, batch.obs, batch.actions, True), q_hat
    )
    q2 = q_input(batch2.x, batch2.obs, batch2.actions, True)
    qa2, qg2, _ = critic_loss(critic.group("q"), q2, np.concatenate([q_hat, q_hat], 1))
    np.testing.assert_allclose(qa2, qa, rtol=MEAN_RTOL)
    for k in qg:
        np.testing.assert_allclose(qg2[k], qg[k], rtol=1e-10, atol=1e-14)


# ------------------------------------------------------ information terms
def test_log_q_pairs_equal_scipy_gaussian_log_densities_pair_by_pair():
    """derivations 1.4 item 3: full density, constants included (1.5 item 7)."""
    rng = np.random.default_rng(2)
    cfg = cfg_small(sigma_q=0.7)
    _dims, state, batch, _ = make_problem(cfg, 2, n=3, b=3)
    qxi = state.params["actor"].group("qxi")
    a_in, a_tgt = rng.uniform(-1, 1, (2, 3, 3, 2))
    lam, _ = log_q_pairs(qxi, batch.obs, a_in, a_tgt, 0.7)
    for i in range(3):
        for m, j in enumerate(j for j in range(3) if j != i):
            inp = np.concatenate(
                [batch.obs[i], batch.obs[j], a_in[i], np.tile(np.eye(3)[j], (3, 1))], -1
            )
            mu, _ = mlp_forward({k: v[i : i + 1] for k, v in qxi.items()}, inp[None], "tanh")
            for b in range(3):
                want = stats.multivariate_normal(mu[0, b], 0.49 * np.eye(2)).logpdf(a_tgt[j, b])
                assert lam[i, m, b] == pytest.approx(want, abs=SUM_ORDER_ATOL)


def test_log_q_pairs_backward_matches_finite_differences_in_xi_and_the_input_action():
    """G6: wrt xi^i and wrt a^i (the predictor's action); the target a^j is a constant."""
    cfg = cfg_small()
    _dims, state, batch, _ = make_problem(cfg, 5)
    actor = state.params["actor"]
    rng = np.random.default_rng(5)
    a_in, a_tgt = rng.uniform(-1, 1, (2, 3, 4, 2))
    w = rng.standard_normal((3, 2, 4))  # random upstream gradient

    def f(theta, a=a_in):
        return float(
            (
                w * log_q_pairs(actor.with_flat(theta).group("qxi"), batch.obs, a, a_tgt, 1.0)[0]
            ).sum()
        )

    _, cache = log_q_pairs(actor.group("qxi"), batch.obs, a_in, a_tgt, 1.0)
    g_xi, d_a = log_q_pairs_backward(w, cache)
    g = as_flat(actor, {f"qxi/{k}": v for k, v in g_xi.items()})
    assert grad_rel_error(f, actor.flat.copy(), g, rng) < GRAD_RTOL
    fa = lambda a: f(actor.flat, a.reshape(a_in.shape))  # noqa: E731
    assert grad_rel_error(fa, a_in.ravel().copy(), d_a.ravel()) < GRAD_RTOL


@settings(max_examples=N_EXAMPLES)
@given(n=st.integers(2, 5), seed=seeds)
def test_term_a_and_mi_term_follow_the_pair_definitions(n, seed):
    """derivations 1.4 item 4, erratum E11: term (a) lambda^{i|j} comes from agent j's net."""
    lam = np.random.default_rng(seed).standard_normal((n, n - 1, 3))
    partners = [[j for j in range(n) if j != i] for i in range(n)]
    lam_of = {
        (i, j): lam[i, m] for i in range(n) for m, j in enumerate(partners[i])
    }  # lambda^{j|i}
    ta, mi = term_a(lam), mi_term(lam)
    for i in range(n):
        for m, j in enumerate(partners[i]):
            np.testing.assert_array_equal(ta[i, m], lam_of[(j, i)])
        want = sum(lam_of[(j, i)] + lam_of[(i, j)] for j in partners[i])
        np.testing.assert_allclose(mi[i], want, rtol=0, atol=SUM_ORDER_ATOL)


def _heads(seed, n=2, n_lat=3, b=4, a=2):
    rng = np.random.default_rng(seed)
    mu = rng.normal(0, 0.8, (n, n_lat, b, a))
    log_std = rng.uniform(-1.5, 0.5, (n, n_lat, b, a))
    return mu, log_std, rng.standard_normal((n, b, a)), rng


def test_nce_estimator_equals_scipy_log_mean_of_policy_densities():
    """D-62: log (1/L) sum_l pi(a | o, z^l) with a = tanh(u1) drawn at z^1."""
    mu, log_std, eps, _ = _heads(3)
    log_pi, _ = log_pi_estimate(mu, log_std, eps, "nce")
    u1 = mu[:, 0] + np.exp(log_std[:, 0]) * eps  # (N, B, A)
    a = np.tanh(u1)
    per_l = (
        stats.norm.logpdf(u1[:, None], mu, np.exp(log_std)).sum(-1)
        - np.log1p(-a * a).sum(-1)[:, None]
    )
    want = special.logsumexp(per_l, axis=1) - np.log(mu.shape[1])  # (N, B)
    np.testing.assert_allclose(log_pi, want, rtol=0, atol=1e-10)


def test_nce_with_one_latent_is_the_conditional_estimator_bitwise():
    mu, log_std, eps, _ = _heads(4, n_lat=1)
    nce, _ = log_pi_estimate(mu, log_std, eps, "nce")
    cond, _ = log_pi_estimate(mu, log_std, eps, "conditional")
    np.testing.assert_array_equal(nce, cond)
    np.testing.assert_array_equal(cond, squashed_gaussian_log_prob(mu[:, 0], log_std[:, 0], eps))


@pytest.mark.parametrize("estimator,n_lat", [("conditional", 1), ("nce", 1), ("nce", 4)])
def test_log_pi_backward_matches_finite_differences_through_all_latents(estimator, n_lat):
    """G5 and G16: the action and the estimator together, eps fixed, every head l = 1..L."""
    mu, log_std, eps, rng = _heads(6, n_lat=n_lat)
    w_a, w_p = rng.standard_normal(eps.shape), rng.standard_normal(eps.shape[:2])

    def f(flat):
        m, s = flat[: mu.size].reshape(mu.shape), flat[mu.size :].reshape(mu.shape)
        a = np.tanh(m[:, 0] + np.exp(s[:, 0]) * eps)
        return float((w_a * a).sum() + (w_p * log_pi_estimate(m, s, eps, estimator)[0]).sum())

    _, cache = log_pi_estimate(mu, log_std, eps, estimator)
    d_mu, d_ls = log_pi_backward(w_a, w_p, cache)
    x = np.concatenate([mu.ravel(), log_std.ravel()])
    assert grad_rel_error(f, x, np.concatenate([d_mu.ravel(), d_ls.ravel()])) < GRAD_RTOL


def test_logmeanexp_is_stable_at_extreme_inputs():
    x = np.array([[-1e4, 1e4, 1e4 - 1.0], [-800.0, -801.0, -2e3]])
    want = special.logsumexp(x, axis=1) - np.log(3)
    np.testing.assert_allclose(logmeanexp(x, axis=1), want, rtol=1e-15)


def test_extra_latents_change_the_estimate_but_not_the_action():
    """The action is generated with z^1 only; z^2..z^L only enter log pi
    (derivations 1.5 item 1)."""
    cfg = cfg_small(entropy_estimator="nce", n_latent_samples=3)
    _dims, state, batch, noise = make_problem(cfg, 8)
    policy = state.params["actor"].group("policy")
    a1, lp1, _ = sample_actions(policy, batch.obs, noise, cfg)
    other = Noise(noise.z, noise.eps, noise.z_extra + 1.0)
    a2, lp2, _ = sample_actions(policy, batch.obs, other, cfg)
    np.testing.assert_array_equal(a1, a2)
    assert np.all(lp1 != lp2)
