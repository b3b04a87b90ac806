"""Tests of vm3ac_ref.golden: what VM3-AC traces record, in update and train mode.

Evidence used: every recorded intermediate is recomputed here from the
trace's own inputs by an independent route (scipy.stats densities, the
closed forms of eq:practical_value / eq:loss_critic2, Kingma & Ba's Adam
written out, Polyak by hand, term (a) by a plain loop over ordered pairs);
gradients are checked as directional central differences of losses
recomputed from the forward functions; the training-run trace is checked
against ``train.train`` (bitwise), against a buffer rebuilt from the
recorded transitions, and its per-episode target update against the rule
of docs/golden-format.md Sec. 4 ("Episode ends") applied to the trace alone.
Format, compare and the baselines: tests/test_golden_{format,compare,baselines}.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from tests.golden_common import DIMS, DIMS_CN3, SMALL, K, export, flat, t_
from vm3ac_ref import golden
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.batch import Noise
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.golden import catalogue
from vm3ac_ref.losses import actor_loss
from vm3ac_ref.networks import q_input, scalar_forward, stack_input
from vm3ac_ref.run import new_run
from vm3ac_ref.update import policy_act

RECOMPUTE_RTOL = 1e-12  # same float64 formula by another route: rounding only
FD_H = 1e-6  # central-difference step (derivations 5)
FD_RTOL = 1e-6  # directional derivative vs g . d (derivations 5 protocol)


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    """A small float64 VM3-AC reference trace (path, trace, config)."""
    return export(tmp_path_factory.mktemp("golden"))


# ------------------------------------------------------------- the recording
def test_policy_and_log_pi_recomputed_with_scipy(ref):
    """u, a~ and log pi (eq:monte_policy, L = 1) from mu, log_std, eps by scipy's normal density."""
    _, trace, _ = ref
    mu, ls, eps = t_(trace, 0, "actor/mu")[:, 0], t_(trace, 0, "actor/log_std")[:, 0], None
    eps = t_(trace, 0, "noise/eps")
    u = mu + np.exp(ls) * eps
    np.testing.assert_allclose(t_(trace, 0, "actor/u"), u, rtol=RECOMPUTE_RTOL)
    np.testing.assert_allclose(t_(trace, 0, "actor/actions"), np.tanh(u), rtol=RECOMPUTE_RTOL)
    log_pi = (stats.norm.logpdf(u, mu, np.exp(ls)) - np.log(1.0 - np.tanh(u) ** 2)).sum(-1)
    np.testing.assert_allclose(t_(trace, 0, "actor/log_pi"), log_pi, rtol=1e-10)


def test_log_q_terms_recomputed_pair_by_pair(ref):
    """Term (b) is log N(a~^j; mu^{i->j}, sigma^2 I); term (a) of (i, j) is term (b) of (j, i)."""
    _, trace, config = ref
    a, mean = t_(trace, 1, "actor/actions"), t_(trace, 1, "actor/qxi_mean")
    lam_b, lam_a = t_(trace, 1, "actor/log_q_b"), t_(trace, 1, "actor/log_q_a")
    sigma = config.algo.sigma_q
    for i in range(DIMS.n_agents):
        partners = [j for j in range(DIMS.n_agents) if j != i]
        for m, j in enumerate(partners):
            expected_b = stats.norm.logpdf(a[j], mean[i, m], sigma).sum(-1)
            np.testing.assert_allclose(lam_b[i, m], expected_b, rtol=RECOMPUTE_RTOL)
            slot = [k for k in range(DIMS.n_agents) if k != j].index(i)
            np.testing.assert_array_equal(lam_a[i, m], lam_b[j, slot])
    np.testing.assert_allclose(t_(trace, 1, "actor/mi"), (lam_a + lam_b).sum(1), rtol=1e-13)


def test_targets_and_losses_recomputed_from_their_equations(ref):
    """eq:practical_value, eq:loss_critic1/2 and eq:loss_actor_va from the recorded terms."""
    _, trace, config = ref
    cfg, k = config.algo, 1
    beta, c = cfg.temperature, cfg.mi_coefficient(DIMS.n_agents)
    g = {
        kind: t_(trace, k, kind)
        for kind in catalogue.VM3AC.step_kinds
        if f"update/{k}/{kind}" in trace.tensors
    }
    v_hat = np.minimum(g["actor/q1"], g["actor/q2"]) - beta * g["actor/log_pi"] + c * g["actor/mi"]
    np.testing.assert_allclose(g["value/v_hat"], v_hat, rtol=RECOMPUTE_RTOL)
    np.testing.assert_allclose(g["loss/v"], 0.5 * ((g["value/v"] - v_hat) ** 2).mean(1), rtol=1e-11)
    q_hat = g["batch/rewards"] + cfg.gamma * (1 - g["batch/terminated"]) * g["critic/v_bar_next"]
    np.testing.assert_allclose(g["critic/q_hat"], q_hat, rtol=RECOMPUTE_RTOL)
    loss_q = 0.5 * ((g["critic/q"] - q_hat[None]) ** 2).mean(-1)
    np.testing.assert_allclose(g["loss/q"], loss_q, rtol=1e-11)
    per_b = -g["actor/q1"] + beta * g["actor/log_pi"] - c * g["actor/mi"]
    np.testing.assert_allclose(g["loss/actor"], per_b.mean(1), rtol=1e-11)


def test_adam_and_polyak_written_out(ref):
    """after = Kingma & Ba's step from before and the recorded gradient; V_bar by tau-averaging."""
    _, trace, config = ref
    b1, b2, eps, lr, k = 0.9, 0.999, 1e-8, config.algo.lr, 1
    for buf in golden.OPTIMIZERS:
        t = int(t_(trace, k, f"before/adam_t/{buf}")) + 1
        assert int(t_(trace, k, f"after/adam_t/{buf}")) == t
        for e in trace.meta["layout"][buf]:
            n = e["name"]
            grad = t_(trace, k, f"grad/{buf}/{n}")
            m = b1 * t_(trace, k, f"before/adam_m/{buf}/{n}") + (1 - b1) * grad
            v = b2 * t_(trace, k, f"before/adam_v/{buf}/{n}") + (1 - b2) * grad**2
            step = lr * (m / (1 - b1**t)) / (np.sqrt(v / (1 - b2**t)) + eps)
            np.testing.assert_allclose(t_(trace, k, f"after/adam_m/{buf}/{n}"), m, rtol=1e-13)
            before = t_(trace, k, f"before/{buf}/{n}")
            np.testing.assert_allclose(
                t_(trace, k, f"after/{buf}/{n}"), before - step, rtol=1e-13, atol=1e-16
            )
    tau = config.algo.tau
    for e in trace.meta["layout"]["target"]:
        n = e["name"]
        expected = tau * t_(trace, k, f"after/critic/{n}") + (1 - tau) * t_(
            trace, k, f"before/target/{n}"
        )
        np.testing.assert_allclose(t_(trace, k, f"after/target/{n}"), expected, rtol=1e-14)


def test_steps_chain_and_start_from_the_training_init(ref):
    """Step k+1 starts bitwise where step k ended; step 0 is a training run's init (D-131)."""
    _, trace, config = ref
    for name in trace.tensors:
        if name.startswith("update/0/after/"):
            np.testing.assert_array_equal(
                trace.tensors[name.replace("0/after", "1/before", 1)], trace.tensors[name]
            )
    state = new_run(config, DIMS).state
    for buf in golden.OPTIMIZERS:
        np.testing.assert_array_equal(flat(trace, 0, "before", buf).flat, state.params[buf].flat)


def _critic_total(trace, k, critic: FlatParams, cfg) -> float:
    """sum_i L_V^i + sum_{i,k} L_Q^{i,k} from the forward functions and the recorded targets."""
    n = DIMS.n_agents
    x, obs, acts = t_(trace, k, "batch/x"), t_(trace, k, "batch/obs"), t_(trace, k, "batch/actions")
    v, _ = scalar_forward(critic.group("v"), stack_input(x, n))
    q, _ = scalar_forward(critic.group("q"), stack_input(q_input(x, obs, acts, True), 2 * n))
    q_hat = np.concatenate([t_(trace, k, "critic/q_hat")] * 2)
    return float(
        0.5 * ((v - t_(trace, k, "value/v_hat")) ** 2).mean(1).sum()
        + 0.5 * ((q - q_hat) ** 2).mean(1).sum()
    )


def _directional(f, flat: FlatParams, direction: np.ndarray) -> float:
    plus, minus = (
        flat.with_flat(flat.flat + FD_H * direction),
        flat.with_flat(flat.flat - FD_H * direction),
    )
    return (f(plus) - f(minus)) / (2 * FD_H)


def test_recorded_gradients_are_derivatives_of_the_recorded_losses(ref):
    """Directional central differences of both optimizers' losses match grad . d (derivations 5)."""
    _, trace, config = ref
    cfg, k, rng = config.algo, 1, np.random.default_rng(7)
    critic, actor = flat(trace, k, "before", "critic"), flat(trace, k, "before", "actor")
    g_c, g_a = flat(trace, k, "grad", "critic").flat, flat(trace, k, "grad", "actor").flat
    d = rng.standard_normal(critic.flat.shape)
    fd = _directional(lambda p: _critic_total(trace, k, p, cfg), critic, d)
    assert fd == pytest.approx(float(g_c @ d), rel=FD_RTOL)
    obs, x = t_(trace, k, "batch/obs"), t_(trace, k, "batch/x")
    noise = Noise(t_(trace, k, "noise/z"), t_(trace, k, "noise/eps"), t_(trace, k, "noise/z_extra"))
    const = actor_loss(actor, critic, obs, x, noise, cfg, DIMS)[2].const  # frozen term (a), sg(a~)
    d = rng.standard_normal(actor.flat.shape)
    loss = lambda p: float(actor_loss(p, critic, obs, x, noise, cfg, DIMS, const)[0].sum())  # noqa: E731
    assert _directional(loss, actor, d) == pytest.approx(float(g_a @ d), rel=FD_RTOL)


def test_float32_export_is_float32_throughout(tmp_path):
    """dtype=float32: every float tensor is float32, counters are int64 (no silent casts)."""
    _, trace, _ = export(tmp_path, dtype="float32", steps=1)
    kinds = {str(a.dtype) for a in trace.tensors.values()}
    assert kinds == {"float32", "int64"}
    ints = {n for n, a in trace.tensors.items() if a.dtype == np.int64}
    assert all("/adam_t/" in n for n in ints)


def test_reductions_omit_the_variational_tensors(tmp_path):
    """MA-SAC has no q_xi: no MI kinds, no qxi parameters; its V target is min Q - beta log pi."""
    _, trace, config = export(tmp_path, algo="ma-sac", steps=1)
    assert not any("qxi" in n or "/log_q_" in n or n.endswith("/mi") for n in trace.tensors)
    v_hat = np.minimum(t_(trace, 0, "actor/q1"), t_(trace, 0, "actor/q2")) - config.algo.beta * t_(
        trace, 0, "actor/log_pi"
    )
    np.testing.assert_allclose(t_(trace, 0, "value/v_hat"), v_hat, rtol=RECOMPUTE_RTOL)


def test_synthetic_batches_follow_the_documented_law(ref):
    """D-131: actions in [-1, 1], terminated in {0, 1}; both outcomes occur over the steps."""
    _, trace, _ = ref
    terms = np.concatenate([t_(trace, k, "batch/terminated") for k in range(K)])
    assert set(np.unique(terms)) == {0.0, 1.0}
    assert np.all(np.abs(np.concatenate([t_(trace, k, "batch/actions") for k in range(K)])) <= 1.0)


# -------------------------------------------------------------- train mode
TRAIN_SETS = SMALL | {"warmup_steps": 12, "buffer_size": 64, "updates_per_block": 2}
ENV_STEPS = 18


@pytest.fixture(scope="module")
def train_trace():
    config = resolve_config("cn3", "vm3ac", TRAIN_SETS | {"total_steps": ENV_STEPS, "seed": 3})
    trace, run = golden.export_training_trace(config, ENV_STEPS)
    return config, trace, run


def test_training_trace_counts_the_loops_updates(train_trace):
    """Train mode is train.py's loop with an observer (D-188): warm-up, then 2 updates per step."""
    _, trace, run = train_trace
    assert trace.meta["steps"] == run.state.n_updates == (ENV_STEPS - 12 + 1) * 2
    assert trace.meta["env_steps"] == ENV_STEPS == run.step
    assert [int(t_(trace, u, "replay/env_step")) for u in (0, 1, 2)] == [12, 12, 13]


def test_training_trace_batches_are_the_recorded_transitions(train_trace):
    """Each minibatch equals the env-step records at its replay indices (buffer rebuilt by hand)."""
    _, trace, _ = train_trace
    env = {kind: np.stack([trace.tensors[f"env/{t}/{kind}"] for t in range(ENV_STEPS)])
           for kind in ("x", "obs", "action", "reward", "terminated")}  # fmt: skip
    for u in range(trace.meta["steps"]):
        idx = t_(trace, u, "replay/indices")
        assert idx.max() < int(t_(trace, u, "replay/env_step"))
        np.testing.assert_array_equal(t_(trace, u, "batch/x"), env["x"][idx])
        np.testing.assert_array_equal(t_(trace, u, "batch/obs"), env["obs"][idx].transpose(1, 0, 2))
        np.testing.assert_array_equal(
            t_(trace, u, "batch/actions"), env["action"][idx].transpose(1, 0, 2)
        )
        np.testing.assert_array_equal(t_(trace, u, "batch/rewards"), env["reward"][idx].T)
        np.testing.assert_array_equal(t_(trace, u, "batch/terminated"), env["terminated"][idx])


def test_recorded_acting_noise_reproduces_every_action(train_trace):
    """Warm-up actions are the recorded uniforms; later ones are policy_act(z_t, eps_t) bitwise."""
    config, trace, _ = train_trace
    for t in range(ENV_STEPS):
        action = trace.tensors[f"env/{t}/action"]
        if t < 12:
            np.testing.assert_array_equal(action, trace.tensors[f"env/{t}/explore/uniform"])
            continue
        done = [u for u in range(trace.meta["steps"]) if int(t_(trace, u, "replay/env_step")) <= t]
        actor = flat(trace, done[-1], "after", "actor")
        obs = trace.tensors[f"env/{t}/obs"][:, None]
        z, eps = trace.tensors[f"env/{t}/explore/z"], trace.tensors[f"env/{t}/explore/eps"]
        np.testing.assert_array_equal(
            policy_act(actor, obs, z, eps, config.algo, DIMS_CN3)[:, 0], action
        )
    assert "env/0/reset_seed" in trace.tensors


def test_training_mode_without_updates_is_refused():
    config = resolve_config("cn3", "vm3ac", SMALL | {"warmup_steps": 50})
    with pytest.raises(ValueError, match="no gradient step"):
        golden.export_training_trace(config, 5)


def test_a_bare_algorithm_configuration_is_refused():
    """A trace needs the RunConfig (its seed and streams), not an algorithm's dataclass alone."""
    config = resolve_config("cn3", "maddpg", {"hidden": "8", "batch_size": 4})
    with pytest.raises(ValueError, match="expected a RunConfig"):
        golden.export_update_trace(config.algo, DIMS, 1)
    with pytest.raises(ValueError, match="expected a RunConfig"):
        golden.export_training_trace(config.algo, 5)


def _episode_end_steps(trace, env_steps: int) -> list[int]:
    """Environment steps t whose transition ends an episode: terminated or truncated (Sec. 4)."""
    ends = []
    for t in range(env_steps):
        term, trunc = trace.tensors[f"env/{t}/terminated"], trace.tensors[f"env/{t}/truncated"]
        if float(term) == 1.0 or int(trunc) == 1:
            ends.append(t)
    return ends


def test_per_episode_target_update_is_inferred_from_the_trace_alone():
    """docs/golden-format.md Sec. 4 "Episode ends", applied to the trace by hand.

    An episode ends at environment step t when terminated or truncated is 1
    there (a truncation counts); with ``target_update = "per_episode"`` the
    target moves then, after the updates with ``replay/env_step = t + 1``:
    the next update's ``before/target`` is ``tau after/critic/v + (1 - tau)
    after/target`` of the update before it; between any other two updates
    the target is carried over bitwise, and no update moves it.
    """
    sets = TRAIN_SETS | {"total_steps": 110, "seed": 5, "target_update": "per_episode"}
    config = resolve_config("cn3", "vm3ac", sets)
    trace, _ = golden.export_training_trace(config, 110)
    ends = _episode_end_steps(trace, 110)
    assert len(ends) == 2 and all(int(trace.tensors[f"env/{t}/truncated"]) for t in ends)
    tau, moved = config.algo.tau, 0
    names = [e["name"] for e in trace.meta["layout"]["target"]]
    for u in range(trace.meta["steps"]):
        for n in names:  # an update never moves a per-episode target
            np.testing.assert_array_equal(
                t_(trace, u, f"after/target/{n}"), t_(trace, u, f"before/target/{n}")
            )
    for u in range(trace.meta["steps"] - 1):
        step_u, step_next = (
            int(t_(trace, u, "replay/env_step")),
            int(t_(trace, u + 1, "replay/env_step")),
        )
        crossed = [t for t in ends if step_u <= t + 1 < step_next]
        for n in names:
            carried = t_(trace, u, f"after/target/{n}")
            if crossed:
                carried = tau * t_(trace, u, f"after/critic/{n}") + (1 - tau) * carried
            np.testing.assert_allclose(
                t_(trace, u + 1, f"before/target/{n}"), carried, rtol=1e-15, atol=0
            )
        moved += bool(crossed)
    assert moved == 2
