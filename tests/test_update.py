"""Tests of vm3ac_ref.update: the batched step against a loop over agents, and its contracts.

Evidence used: an independent re-implementation of one whole step written as
plain loops over agents and partners with 1-agent networks of the core
(``tests/mlp_oracle.py``: ``mlp_forward`` / ``mlp_backward``, the distributions' primitives,
``optim.adam_step``); the Polyak closed form (derivations G14); bitwise
determinism and immutability; the float64 step as a reference for float32.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests.mlp_oracle import mlp_backward, mlp_forward
from tests.test_losses import cfg_small, make_problem
from vm3ac_ref.batch import Noise
from vm3ac_ref.config import VM3ACConfig
from vm3ac_ref.distributions import (
    clamp_log_std,
    clamp_log_std_backward,
    gaussian_log_q,
    squashed_gaussian_backward,
    squashed_gaussian_log_prob,
    squashed_gaussian_sample,
)
from vm3ac_ref.losses import actor_loss, critic_loss, sample_actions, value_loss
from vm3ac_ref.networks import q_input
from vm3ac_ref.optim import AdamConfig, adam_step
from vm3ac_ref.update import (
    TrainState,
    compute_gradients,
    init_state,
    policy_act,
    polyak_targets,
    sample_noise,
    state_from_arrays,
    state_to_arrays,
    update_step,
)

LOOP_RTOL, LOOP_ATOL = 1e-10, 1e-13  # batched vs loop: same terms, other summation order
POLYAK_ATOL = 1e-12  # derivations G14: k products of (1 - tau), each one rounding
F32_RTOL = 2e-4  # float32 step vs float64: a few layers of ~6e-8 rounding, then Adam's sign


# -------------------------------------------------- the loop reference step
def _one(params: dict, k: int) -> dict:
    """Network k of a stack, as a 1-network stack."""
    return {name: v[k : k + 1] for name, v in params.items()}


class _Loop:
    """One step computed agent by agent (derivations 1.4 items 1-9), conditional estimator only."""

    def __init__(self, state, batch, noise, cfg, dims):
        self.s, self.b, self.z, self.cfg, self.d = state, batch, noise, cfg, dims
        self.N, self.A, self.B = dims.n_agents, dims.act_dim, batch.x.shape[0]
        self.c, self.beta = cfg.mi_coefficient(self.N), cfg.temperature
        self.grads = {
            k: {n: np.zeros_like(v) for n, v in p.views.items()} for k, p in state.params.items()
        }
        self.losses = {
            "loss_actor": np.zeros(self.N),
            "loss_v": np.zeros(self.N),
            "loss_q": np.zeros((2, self.N)),
        }
        self._fresh_actions()
        if cfg.uses_mi:
            self._pairs()
        for i in range(self.N):
            self._agent(i)

    def _fresh_actions(self):
        pol, A, cfg = self.s.params["actor"].group("policy"), self.A, self.cfg
        self.pol = []
        for i in range(self.N):
            inp = np.concatenate([self.b.obs[i], self.z.z], axis=-1)[None]  # (1, B, O + Z)
            out, cache = mlp_forward(_one(pol, i), inp)
            mu, (ls, cc) = (
                out[..., :A],
                clamp_log_std(out[..., A:], cfg.log_std_min, cfg.log_std_max),
            )
            eps = self.z.eps[i : i + 1]
            a, _ = squashed_gaussian_sample(mu, ls, eps)
            self.pol.append(
                (a[0], squashed_gaussian_log_prob(mu, ls, eps)[0], mu, ls, eps, cc, cache)
            )
        self.a = np.stack([p[0] for p in self.pol])  # (N, B, A)

    def _pairs(self):
        qxi, O = self.s.params["actor"].group("qxi"), self.d.obs_dim
        self.lam, self.qc = {}, {}
        for i in range(self.N):
            for j in range(self.N):
                if j != i:
                    onehot = np.tile(np.eye(self.N)[j], (self.B, 1))
                    inp = np.concatenate([self.b.obs[i], self.b.obs[j], self.a[i], onehot], -1)[
                        None
                    ]
                    mu, cache = mlp_forward(_one(qxi, i), inp, "tanh")
                    self.lam[(i, j)] = gaussian_log_q(self.a[j][None], mu, self.cfg.sigma_q)[
                        0
                    ]  # lambda^{j|i}
                    self.qc[(i, j)] = (mu, cache)
        del O

    def _critic_in(self, i, actions, x, obs):
        if self.cfg.centralized:
            return np.concatenate([x, *[actions[k] for k in range(self.N)]], axis=-1)[None]
        return np.concatenate([obs[i], actions[i]], axis=-1)[None]

    def _own_cols(self, i):
        d = self.d
        start = d.x_dim + i * d.act_dim if self.cfg.centralized else d.obs_dim
        return slice(start, start + d.act_dim)

    def _agent(self, i):
        s, b, cfg, N, B = self.s, self.b, self.cfg, self.N, self.B
        q, v = s.params["critic"].group("q"), s.params["critic"].group("v")
        partners = [j for j in range(N) if j != i]
        mi = (
            sum((self.lam[(j, i)] + self.lam[(i, j)] for j in partners), np.zeros(B))
            if cfg.uses_mi
            else np.zeros(B)
        )
        inp = self._critic_in(i, self.a, b.x, b.obs)
        (q1, c1), (q2, c2) = mlp_forward(_one(q, i), inp), mlp_forward(_one(q, N + i), inp)
        q1, q2 = q1[0, :, 0], q2[0, :, 0]
        logp = self.pol[i][1]
        v_hat = np.minimum(q1, q2) - self.beta * logp + self.c * mi
        self._value(i, v, v_hat)
        self._critics(i, q)
        q_act = q1 if cfg.actor_q == "q1" else np.minimum(q1, q2)
        self.losses["loss_actor"][i] = np.mean(-q_act + self.beta * logp - self.c * mi)
        self._actor_backward(i, partners, c1, c2, q1, q2)

    def _value(self, i, v, v_hat):
        b, cen = self.b, self.cfg.centralized
        v_i, cache = mlp_forward(_one(v, i), (b.x if cen else b.obs[i])[None])
        resid = v_i[0, :, 0] - v_hat
        self.losses["loss_v"][i] = 0.5 * np.mean(resid**2)
        _, g = mlp_backward((resid / self.B)[None, :, None], cache)
        for n, gn in g.items():
            self.grads["critic"][f"v/{n}"][i] = gn[0]

    def _critics(self, i, q):
        b, cen, N = self.b, self.cfg.centralized, self.N
        vbar = self.s.target.group("v")
        v_next, _ = mlp_forward(_one(vbar, i), (b.x_next if cen else b.obs_next[i])[None])
        q_hat = b.rewards[i] + self.cfg.gamma * (1.0 - b.terminated) * v_next[0, :, 0]
        inp = self._critic_in(i, b.actions, b.x, b.obs)
        for k in range(2):
            q_k, cache = mlp_forward(_one(q, k * N + i), inp)
            resid = q_k[0, :, 0] - q_hat
            self.losses["loss_q"][k, i] = 0.5 * np.mean(resid**2)
            _, g = mlp_backward((resid / self.B)[None, :, None], cache)
            for n, gn in g.items():
                self.grads["critic"][f"q/{n}"][k * N + i] = gn[0]

    def _actor_backward(self, i, partners, c1, c2, q1, q2):
        cfg, B, O, A = self.cfg, self.B, self.d.obs_dim, self.A
        first = np.ones(B) if cfg.actor_q == "q1" else (q1 <= q2).astype(float)
        d_a = np.zeros((1, B, A))
        for weight, cache in ((first, c1), (1.0 - first, c2)):
            dx, _ = mlp_backward((-weight / B)[None, :, None], cache)
            d_a += dx[..., self._own_cols(i)]
        for j in partners if cfg.uses_mi else []:
            mu, cache = self.qc[(i, j)]
            d_mu = -self.c / B * (self.a[j][None] - mu) / cfg.sigma_q**2  # d(-c lambda^{j|i})/dmu
            dx, g = mlp_backward(d_mu, cache)
            d_a += dx[..., 2 * O : 2 * O + A]
            for n, gn in g.items():
                self.grads["actor"][f"qxi/{n}"][i] += gn[0]
        _, _, mu, ls, eps, cc, cache = self.pol[i]
        d_mu, d_ls = squashed_gaussian_backward(d_a, np.full((1, B), self.beta / B), mu, ls, eps)
        _, g = mlp_backward(np.concatenate([d_mu, clamp_log_std_backward(d_ls, cc)], -1), cache)
        for n, gn in g.items():
            self.grads["actor"][f"policy/{n}"][i] = gn[0]

    def stepped(self) -> TrainState:
        """Adam on each buffer with the loop's gradients, then Polyak if per step."""
        params, adam = {}, {}
        for k, p in self.s.params.items():
            g = p.zeros_like()
            g.assign(self.grads[k])
            flat, adam[k] = adam_step(p.flat, g.flat, self.s.adam[k], AdamConfig(lr=self.cfg.lr))
            params[k] = p.with_flat(flat)
        target = self.s.target.flat
        if self.cfg.target_update == "per_step":
            v_new = params["critic"].flat[params["critic"].slice_of("v")]
            target = self.cfg.tau * v_new + (1.0 - self.cfg.tau) * target
        return TrainState(params, self.s.target.with_flat(target), adam, self.s.n_updates + 1)


LOOP_CASES = [
    {"algo": "vm3ac"},
    {"algo": "vm3ac", "actor_q": "min", "mi_coef": "bound", "sigma_q": 0.6},
    {"algo": "vm3ac-z0", "target_update": "per_episode"},
    {"algo": "ma-sac"},
    {"algo": "ma-ac"},
    {"algo": "i-sac", "actor_q": "min"},
]


@pytest.mark.parametrize("kw", LOOP_CASES, ids=lambda kw: "-".join(map(str, kw.values())))
def test_batched_step_equals_a_loop_over_agents_with_one_agent_networks(kw):
    cfg = cfg_small(hidden=(6, 7), lr=1e-2, **kw)
    dims, state, batch, noise = make_problem(cfg, 17, n=3, b=5)
    state, _ = update_step(state, batch, noise, cfg, dims)  # non-zero Adam moments
    noise = sample_noise(np.random.default_rng(1), 5, dims, cfg)
    grads, losses = compute_gradients(state, batch, noise, cfg, dims)
    loop = _Loop(state, batch, noise, cfg, dims)
    for name, want in loop.losses.items():
        np.testing.assert_allclose(losses[name], want, rtol=LOOP_RTOL, atol=LOOP_ATOL)
    for k, g in grads.items():
        for name in g.names():
            np.testing.assert_allclose(
                g[name], loop.grads[k][name], rtol=LOOP_RTOL, atol=LOOP_ATOL, err_msg=name
            )
    new, _ = update_step(state, batch, noise, cfg, dims)
    ref = loop.stepped()
    for k in new.params:
        np.testing.assert_allclose(
            new.params[k].flat, ref.params[k].flat, rtol=LOOP_RTOL, atol=LOOP_ATOL
        )
        np.testing.assert_allclose(new.adam[k].v, ref.adam[k].v, rtol=LOOP_RTOL, atol=1e-20)
    np.testing.assert_allclose(new.target.flat, ref.target.flat, rtol=LOOP_RTOL, atol=LOOP_ATOL)


# ------------------------------------------------------------- contracts
def _run(seed: int, cfg: VM3ACConfig, steps: int = 3):
    dims, state, batch, _ = make_problem(cfg, seed)
    rng = np.random.default_rng(seed + 1)
    for _ in range(steps):
        state, info = update_step(state, batch, sample_noise(rng, 4, dims, cfg), cfg, dims)
    return state_to_arrays(state), info


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_same_seed_gives_bitwise_identical_states(dtype):
    cfg = cfg_small(dtype=dtype, entropy_estimator="nce", n_latent_samples=2)
    (a, info_a), (b, info_b) = _run(3, cfg), _run(3, cfg)
    assert a.keys() == b.keys() and info_a == info_b
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
        assert a[k].dtype == b[k].dtype
    c, _ = _run(4, cfg)
    assert not np.array_equal(a["params/actor"], c["params/actor"])


def test_update_step_does_not_modify_its_inputs():
    cfg = cfg_small()
    dims, state, batch, noise = make_problem(cfg, 6)
    before = state_to_arrays(state)
    data = {f.name: getattr(batch, f.name).copy() for f in dataclasses.fields(batch)}
    z, eps = noise.z.copy(), noise.eps.copy()
    update_step(state, batch, noise, cfg, dims)
    for k, v in state_to_arrays(state).items():
        np.testing.assert_array_equal(v, before[k])
    for k, v in data.items():
        np.testing.assert_array_equal(getattr(batch, k), v)
    np.testing.assert_array_equal(noise.z, z)
    np.testing.assert_array_equal(noise.eps, eps)


def test_each_optimizer_receives_only_its_own_losses_from_one_snapshot():
    """Critics do not move in the actor step; V_hat, min(Q1, Q2) carry no gradient (G10, G12)."""
    cfg = cfg_small(actor_q="min")
    dims, state, batch, noise = make_problem(cfg, 12)
    grads, losses = compute_gradients(state, batch, noise, cfg, dims)
    actor, critic = state.params["actor"], state.params["critic"]
    _, g_pi, _ = actor_loss(actor, critic, batch.obs, batch.x, noise, cfg, dims)
    for name, g in g_pi.items():
        np.testing.assert_array_equal(grads["actor"][name], g)
    _, g_v, _ = value_loss(critic.group("v"), batch.x, losses["v_hat"])
    _, g_q, _ = critic_loss(
        critic.group("q"), q_input(batch.x, batch.obs, batch.actions, True), losses["q_hat"]
    )
    for name, g in {
        **{f"v/{k}": v for k, v in g_v.items()},
        **{f"q/{k}": v for k, v in g_q.items()},
    }.items():
        np.testing.assert_array_equal(grads["critic"][name], g)


def test_targets_move_only_by_tau_averaging():
    for mode in ("per_step", "per_episode"):
        cfg = cfg_small(tau=0.2, target_update=mode)
        dims, state, batch, noise = make_problem(cfg, 8)
        new, _ = update_step(state, batch, noise, cfg, dims)
        v_new = new.params["critic"].flat[new.params["critic"].slice_of("v")]
        want = 0.2 * v_new + 0.8 * state.target.flat if mode == "per_step" else state.target.flat
        np.testing.assert_allclose(new.target.flat, want, rtol=0, atol=1e-15)


def test_repeated_polyak_with_fixed_source_has_the_geometric_closed_form():
    """G14: psi_bar_k = psi + (1 - tau)^k (psi_bar_0 - psi)."""
    cfg = cfg_small(tau=0.05)
    _dims, state, _, _ = make_problem(cfg, 2)
    state = dataclasses.replace(state, target=state.target.with_flat(state.target.flat + 1.0))
    psi = state.params["critic"].flat[state.params["critic"].slice_of("v")].copy()
    bar0 = state.target.flat.copy()
    for _ in range(40):
        state = polyak_targets(state, cfg)
    np.testing.assert_allclose(
        state.target.flat, psi + 0.95**40 * (bar0 - psi), rtol=0, atol=POLYAK_ATOL
    )


def test_non_finite_loss_raises_naming_quantity_and_agent():
    cfg = cfg_small()
    dims, state, batch, noise = make_problem(cfg, 5)
    rewards = batch.rewards.copy()
    rewards[1] = 1e200  # finite input whose squared TD error overflows
    with pytest.raises(FloatingPointError, match=r"loss_q .*agent 1"):
        update_step(state, dataclasses.replace(batch, rewards=rewards), noise, cfg, dims)
    broken = state.params["critic"].copy()
    broken["v/b2"][2] = np.inf
    bad = dataclasses.replace(state, params={**state.params, "critic": broken})
    with pytest.raises(FloatingPointError, match=r"loss_v .*agent 2"):
        update_step(bad, batch, noise, cfg, dims)


def test_bad_shapes_and_dtypes_raise_value_errors_naming_the_input():
    cfg = cfg_small()
    dims, state, batch, noise = make_problem(cfg, 5)
    cases = [
        ("batch.obs", dataclasses.replace(batch, obs=batch.obs[:2]), noise),
        ("noise.eps", batch, Noise(noise.z, noise.eps[:, :3], noise.z_extra)),
        ("noise.z", batch, Noise(noise.z[:, :1], noise.eps, noise.z_extra)),
        ("noise.z", batch, Noise(noise.z.astype(np.float32), noise.eps, noise.z_extra)),
        ("noise.z_extra", batch, Noise(noise.z, noise.eps, np.zeros((1, 4, 2)))),
    ]
    for name, b, nz in cases:
        with pytest.raises(ValueError, match=name):
            update_step(state, b, nz, cfg, dims)
    with pytest.raises(ValueError, match="eps"):
        policy_act(state.params["actor"], batch.obs, noise.z, noise.eps[:1], cfg, dims)


def test_float32_step_keeps_float32_and_tracks_the_float64_step():
    cfg64 = cfg_small(lr=1e-3)
    cfg32 = dataclasses.replace(cfg64, dtype="float32")
    dims, s64, batch, noise = make_problem(cfg64, 10)
    s32 = init_state(np.random.default_rng(10), dims, cfg32)
    cast = {f.name: getattr(batch, f.name).astype(np.float32) for f in dataclasses.fields(batch)}
    b32 = dataclasses.replace(batch, **cast)
    n32 = Noise(*(a.astype(np.float32) for a in (noise.z, noise.eps, noise.z_extra)))
    new64, info64 = update_step(s64, batch, noise, cfg64, dims)
    new32, info32 = update_step(s32, b32, n32, cfg32, dims)
    for k, v in state_to_arrays(new32).items():
        assert v.dtype in (np.float32, np.int64), k
    for k in info64:
        assert info32[k] == pytest.approx(info64[k], rel=F32_RTOL, abs=1e-5), k
    np.testing.assert_allclose(new32.params["critic"].flat, new64.params["critic"].flat, atol=1e-5)


def test_state_round_trips_through_arrays_and_resumes_exactly():
    cfg = cfg_small()
    dims, state, batch, noise = make_problem(cfg, 14)
    state, _ = update_step(state, batch, noise, cfg, dims)
    back = state_from_arrays(state_to_arrays(state), dims, cfg)
    a, _ = update_step(state, batch, noise, cfg, dims)
    b, _ = update_step(back, batch, noise, cfg, dims)
    for k, v in state_to_arrays(a).items():
        np.testing.assert_array_equal(state_to_arrays(b)[k], v)
    arrays = state_to_arrays(state)
    with pytest.raises(ValueError, match="params/actor"):
        state_from_arrays({**arrays, "params/actor": arrays["params/actor"][:-1]}, dims, cfg)
    with pytest.raises(ValueError, match="adam/critic/v"):
        state_from_arrays({k: v for k, v in arrays.items() if k != "adam/critic/v"}, dims, cfg)


def test_policy_act_samples_the_training_action_and_respects_per_agent_latents():
    cfg = cfg_small()
    dims, state, batch, noise = make_problem(cfg, 15)
    actor = state.params["actor"]
    a_train, _, _ = sample_actions(actor.group("policy"), batch.obs, noise, cfg)
    a = policy_act(actor, batch.obs, noise.z, noise.eps, cfg, dims)
    np.testing.assert_array_equal(a, a_train)
    z_n = np.broadcast_to(noise.z, (3, *noise.z.shape)).copy()
    np.testing.assert_array_equal(policy_act(actor, batch.obs, z_n, noise.eps, cfg, dims), a)
    z_n[0] += 5.0  # agent 0's own latent moves; the others' actions must not
    moved = policy_act(actor, batch.obs, z_n, noise.eps, cfg, dims)
    np.testing.assert_array_equal(moved[1:], a[1:])
    assert not np.array_equal(moved[0], a[0])
    mean = policy_act(actor, batch.obs, noise.z, noise.eps, cfg, dims, mean=True)
    np.testing.assert_array_equal(
        mean, policy_act(actor, batch.obs, noise.z, 0 * noise.eps, cfg, dims)
    )


@pytest.mark.parametrize(
    "algo,estimator,n_lat", [("vm3ac", "nce", 3), ("ma-sac", "conditional", 1)]
)
def test_sample_noise_shapes_follow_the_configuration(algo, estimator, n_lat):
    cfg = VM3ACConfig(
        algo=algo, entropy_estimator=estimator, n_latent_samples=n_lat, z_dim=5, dtype="float32"
    )
    dims = make_problem(cfg_small(), 0)[0]
    noise = sample_noise(np.random.default_rng(0), 7, dims, cfg)
    assert noise.z.shape == (7, cfg.latent_dim)
    assert noise.eps.shape == (3, 7, 2)
    assert noise.z_extra.shape == (n_lat - 1, 7, cfg.latent_dim)
    assert {noise.z.dtype, noise.eps.dtype, noise.z_extra.dtype} == {np.dtype(np.float32)}


def test_info_reports_agent_means_of_the_step_quantities():
    cfg = cfg_small()
    dims, state, batch, noise = make_problem(cfg, 16)
    _, losses = compute_gradients(state, batch, noise, cfg, dims)
    _, info = update_step(state, batch, noise, cfg, dims)
    assert info["entropy"] == pytest.approx(-losses["log_pi"].mean(), rel=1e-14)
    assert info["log_q"] == pytest.approx(losses["mi"].mean(), rel=1e-14)
    assert info["loss_q"] == pytest.approx(losses["loss_q"].mean(), rel=1e-14)
    assert all(isinstance(v, float) for v in info.values())


def test_a_state_of_another_dtype_or_algorithm_is_refused_not_cast():
    cfg = cfg_small()
    dims, _, batch, noise = make_problem(cfg, 18)
    s32 = init_state(np.random.default_rng(0), dims, dataclasses.replace(cfg, dtype="float32"))
    with pytest.raises(ValueError, match=r"state\.actor"):
        update_step(s32, batch, noise, cfg, dims)
    sac = init_state(np.random.default_rng(0), dims, cfg_small(algo="ma-sac"))
    with pytest.raises(ValueError, match=r"state\.actor: expected the vm3ac layout"):
        update_step(sac, batch, noise, cfg, dims)
