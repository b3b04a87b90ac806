"""Tests of vm3ac_ref.golden: golden-trace export and compare (docs/golden-format.md).

Evidence used: every recorded intermediate is recomputed here from the
trace's own inputs by an independent route (scipy.stats densities, the
closed forms of eq:practical_value / eq:loss_critic2, Kingma & Ba's Adam
written out, Polyak by hand, term (a) by a plain loop over ordered pairs);
gradients are checked as directional central differences of losses
recomputed from the forward functions; the training-run trace is checked
against ``train.train`` (bitwise) and against a buffer rebuilt from the
recorded transitions.  Compare is checked on copies of a trace with known
injected mistakes, against the element and error computed by hand.

MADDPG and MAVEN traces (format 1.1, D-170..D-172): every intermediate and
loss is recomputed by a plain numpy forward written here (no package
function), every gradient is checked per named tensor against central
differences of those numpy losses, Adam and Polyak are written out, the
train-mode run is checked bitwise against ``train.train`` (its whole
state), and compare is checked on a sign-flipped gradient.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from scipy import special, stats

from tests.gradcheck import GRAD_RTOL, grad_rel_errors
from vm3ac_ref import golden
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.batch import Dims, Noise
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.losses import actor_loss
from vm3ac_ref.networks import q_input, scalar_forward, stack_input
from vm3ac_ref.train import new_run, train
from vm3ac_ref.update import policy_act

DIMS = Dims(n_agents=3, obs_dim=5, act_dim=2, x_dim=7)
SMALL = {"hidden": "16,16", "batch_size": 8}
K = 2  # update steps per test trace
RECOMPUTE_RTOL = 1e-12  # same float64 formula by another route: rounding only
FD_H = 1e-6  # central-difference step (notes 5)
FD_RTOL = 1e-6  # directional derivative vs g . d (notes 5 protocol)


def _export(tmp_path, name="ref", algo="vm3ac", steps=K, **over):
    config = resolve_config("cn3", algo, SMALL | over)
    trace = golden.export_update_trace(config, DIMS, steps)
    golden.write_trace(trace, tmp_path / name)
    return tmp_path / name, trace, config


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    """A small float64 VM3-AC reference trace (path, trace, config)."""
    return _export(tmp_path_factory.mktemp("golden"))


def _t(trace, k, kind):
    return trace.tensors[f"update/{k}/{kind}"]


def _copy(trace) -> dict[str, np.ndarray]:
    return {k: v.copy() for k, v in trace.tensors.items()}


def _flat(trace, k, when, buf) -> FlatParams:
    layout = trace.meta["layout"][buf]
    arrays = {e["name"]: _t(trace, k, f"{when}/{buf}/{e['name']}") for e in layout}
    return FlatParams.from_arrays(arrays)


# ------------------------------------------------------------- the recording
def test_policy_and_log_pi_recomputed_with_scipy(ref):
    """u, a~ and log pi (eq:monte_policy, L = 1) from mu, log_std, eps by scipy's normal density."""
    _, trace, _ = ref
    mu, ls, eps = _t(trace, 0, "actor/mu")[:, 0], _t(trace, 0, "actor/log_std")[:, 0], None
    eps = _t(trace, 0, "noise/eps")
    u = mu + np.exp(ls) * eps
    np.testing.assert_allclose(_t(trace, 0, "actor/u"), u, rtol=RECOMPUTE_RTOL)
    np.testing.assert_allclose(_t(trace, 0, "actor/actions"), np.tanh(u), rtol=RECOMPUTE_RTOL)
    log_pi = (stats.norm.logpdf(u, mu, np.exp(ls)) - np.log(1.0 - np.tanh(u) ** 2)).sum(-1)
    np.testing.assert_allclose(_t(trace, 0, "actor/log_pi"), log_pi, rtol=1e-10)


def test_log_q_terms_recomputed_pair_by_pair(ref):
    """Term (b) is log N(a~^j; mu^{i->j}, sigma^2 I); term (a) of (i, j) is term (b) of (j, i)."""
    _, trace, config = ref
    a, mean = _t(trace, 1, "actor/actions"), _t(trace, 1, "actor/qxi_mean")
    lam_b, lam_a = _t(trace, 1, "actor/log_q_b"), _t(trace, 1, "actor/log_q_a")
    sigma = config.algo.sigma_q
    for i in range(DIMS.n_agents):
        partners = [j for j in range(DIMS.n_agents) if j != i]
        for m, j in enumerate(partners):
            expected_b = stats.norm.logpdf(a[j], mean[i, m], sigma).sum(-1)
            np.testing.assert_allclose(lam_b[i, m], expected_b, rtol=RECOMPUTE_RTOL)
            slot = [k for k in range(DIMS.n_agents) if k != j].index(i)
            np.testing.assert_array_equal(lam_a[i, m], lam_b[j, slot])
    np.testing.assert_allclose(_t(trace, 1, "actor/mi"), (lam_a + lam_b).sum(1), rtol=1e-13)


def test_targets_and_losses_recomputed_from_their_equations(ref):
    """eq:practical_value, eq:loss_critic1/2 and eq:loss_actor_va from the recorded terms."""
    _, trace, config = ref
    cfg, k = config.algo, 1
    beta, c = cfg.temperature, cfg.mi_coefficient(DIMS.n_agents)
    g = {
        kind: _t(trace, k, kind)
        for kind in golden._STEP_KINDS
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
        t = int(_t(trace, k, f"before/adam_t/{buf}")) + 1
        assert int(_t(trace, k, f"after/adam_t/{buf}")) == t
        for e in trace.meta["layout"][buf]:
            n = e["name"]
            grad = _t(trace, k, f"grad/{buf}/{n}")
            m = b1 * _t(trace, k, f"before/adam_m/{buf}/{n}") + (1 - b1) * grad
            v = b2 * _t(trace, k, f"before/adam_v/{buf}/{n}") + (1 - b2) * grad**2
            step = lr * (m / (1 - b1**t)) / (np.sqrt(v / (1 - b2**t)) + eps)
            np.testing.assert_allclose(_t(trace, k, f"after/adam_m/{buf}/{n}"), m, rtol=1e-13)
            before = _t(trace, k, f"before/{buf}/{n}")
            np.testing.assert_allclose(
                _t(trace, k, f"after/{buf}/{n}"), before - step, rtol=1e-13, atol=1e-16
            )
    tau = config.algo.tau
    for e in trace.meta["layout"]["target"]:
        n = e["name"]
        expected = tau * _t(trace, k, f"after/critic/{n}") + (1 - tau) * _t(
            trace, k, f"before/target/{n}"
        )
        np.testing.assert_allclose(_t(trace, k, f"after/target/{n}"), expected, rtol=1e-14)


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
        np.testing.assert_array_equal(_flat(trace, 0, "before", buf).flat, state.params[buf].flat)


def _critic_total(trace, k, critic: FlatParams, cfg) -> float:
    """sum_i L_V^i + sum_{i,k} L_Q^{i,k} from the forward functions and the recorded targets."""
    n = DIMS.n_agents
    x, obs, acts = _t(trace, k, "batch/x"), _t(trace, k, "batch/obs"), _t(trace, k, "batch/actions")
    v, _ = scalar_forward(critic.group("v"), stack_input(x, n))
    q, _ = scalar_forward(critic.group("q"), stack_input(q_input(x, obs, acts, True), 2 * n))
    q_hat = np.concatenate([_t(trace, k, "critic/q_hat")] * 2)
    return float(
        0.5 * ((v - _t(trace, k, "value/v_hat")) ** 2).mean(1).sum()
        + 0.5 * ((q - q_hat) ** 2).mean(1).sum()
    )


def _directional(f, flat: FlatParams, direction: np.ndarray) -> float:
    plus, minus = (
        flat.with_flat(flat.flat + FD_H * direction),
        flat.with_flat(flat.flat - FD_H * direction),
    )
    return (f(plus) - f(minus)) / (2 * FD_H)


def test_recorded_gradients_are_derivatives_of_the_recorded_losses(ref):
    """Directional central differences of both optimizers' losses match grad . d (notes 5)."""
    _, trace, config = ref
    cfg, k, rng = config.algo, 1, np.random.default_rng(7)
    critic, actor = _flat(trace, k, "before", "critic"), _flat(trace, k, "before", "actor")
    g_c, g_a = _flat(trace, k, "grad", "critic").flat, _flat(trace, k, "grad", "actor").flat
    d = rng.standard_normal(critic.flat.shape)
    fd = _directional(lambda p: _critic_total(trace, k, p, cfg), critic, d)
    assert fd == pytest.approx(float(g_c @ d), rel=FD_RTOL)
    obs, x = _t(trace, k, "batch/obs"), _t(trace, k, "batch/x")
    noise = Noise(_t(trace, k, "noise/z"), _t(trace, k, "noise/eps"), _t(trace, k, "noise/z_extra"))
    const = actor_loss(actor, critic, obs, x, noise, cfg, DIMS)[2].const  # frozen term (a), sg(a~)
    d = rng.standard_normal(actor.flat.shape)
    loss = lambda p: float(actor_loss(p, critic, obs, x, noise, cfg, DIMS, const)[0].sum())  # noqa: E731
    assert _directional(loss, actor, d) == pytest.approx(float(g_a @ d), rel=FD_RTOL)


# ------------------------------------------------------ format and determinism
def _token_sizes(meta: dict, config) -> dict[str, int]:
    """Size of each dimension token of docs/golden-format.md for this trace."""
    d, cfg = meta["dims"], config.algo
    n, z, L = d["n_agents"], cfg.latent_dim, meta["derived"]["n_latents"]
    sizes = {"N": n, "2N": 2 * n, "C": 2, "N-1": n - 1, "B": cfg.batch_size, "O": d["obs_dim"]}
    return sizes | {"A": d["act_dim"], "X": d["x_dim"], "Z": z, "L": L, "L-1": L - 1, "1": 1}


def test_every_shape_matches_its_dimension_letters(ref):
    """Each tensor's shape is its kind's tokens read with the trace's sizes (layer widths too)."""
    path, _, config = ref
    man = json.loads((path.parent / "ref.json").read_text())
    sizes = _token_sizes(man, config)
    widths = {"policy": (DIMS.obs_dim + config.algo.latent_dim, 16, 16, 2 * DIMS.act_dim)}
    widths |= {"qxi": (2 * DIMS.obs_dim + DIMS.act_dim + DIMS.n_agents, 16, 16, DIMS.act_dim)}
    widths |= {
        "q": (DIMS.x_dim + DIMS.n_agents * DIMS.act_dim, 16, 16, 1),
        "v": (DIMS.x_dim, 16, 16, 1),
    }
    for e in man["tensors"]:
        kind = man["kinds"][e["kind"]]
        assert kind["meaning"] and kind["equation"], e["kind"]
        net = e["kind"].split("/")[-2] if e["kind"].split("/")[-1][0] in "Wb" else None
        expected = []
        for tok in kind["dims"]:
            if tok.startswith(("in", "out")):
                layer = int(tok.lstrip("inout"))
                expected.append(widths[net][layer + tok.startswith("out")])
            else:
                expected.append(sizes[tok])
        assert e["shape"] == expected, (e["name"], kind["dims"])


def test_same_command_writes_identical_bytes_and_checksums_hold(tmp_path, ref):
    """D-135: a second export is byte-identical; each tensor's SHA-256 is the manifest's."""
    path, _, _ = ref
    again, _, _ = _export(tmp_path, "again")
    for suffix in (".npz", ".json"):
        assert (tmp_path / f"again{suffix}").read_bytes() == path.with_suffix(suffix).read_bytes()
    man, arrays = golden.read_manifest(again), golden.read_arrays(again)
    assert [e["name"] for e in man["tensors"]] == list(arrays)
    for e in man["tensors"]:
        assert golden.tensor_sha256(arrays[e["name"]]) == e["sha256"]
        assert (
            list(arrays[e["name"]].shape) == e["shape"]
            and str(arrays[e["name"]].dtype) == e["dtype"]
        )


def test_float32_export_is_float32_throughout(tmp_path):
    """dtype=float32: every float tensor is float32, counters are int64 (no silent casts)."""
    _, trace, _ = _export(tmp_path, dtype="float32", steps=1)
    kinds = {str(a.dtype) for a in trace.tensors.values()}
    assert kinds == {"float32", "int64"}
    ints = {n for n, a in trace.tensors.items() if a.dtype == np.int64}
    assert all("/adam_t/" in n for n in ints)


def test_reductions_omit_the_variational_tensors(tmp_path):
    """MA-SAC has no q_xi: no MI kinds, no qxi parameters; its V target is min Q - beta log pi."""
    _, trace, config = _export(tmp_path, algo="ma-sac", steps=1)
    assert not any("qxi" in n or "/log_q_" in n or n.endswith("/mi") for n in trace.tensors)
    v_hat = np.minimum(_t(trace, 0, "actor/q1"), _t(trace, 0, "actor/q2")) - config.algo.beta * _t(
        trace, 0, "actor/log_pi"
    )
    np.testing.assert_allclose(_t(trace, 0, "value/v_hat"), v_hat, rtol=RECOMPUTE_RTOL)


def test_synthetic_batches_follow_the_documented_law(ref):
    """D-131: actions in [-1, 1], terminated in {0, 1}; both outcomes occur over the steps."""
    _, trace, _ = ref
    terms = np.concatenate([_t(trace, k, "batch/terminated") for k in range(K)])
    assert set(np.unique(terms)) == {0.0, 1.0}
    assert np.all(np.abs(np.concatenate([_t(trace, k, "batch/actions") for k in range(K)])) <= 1.0)


# ----------------------------------------------------------------- compare
def test_identical_candidate_passes(ref):
    path, trace, _ = ref
    cmp = golden.compare_traces(path, _copy(trace))
    assert cmp.exit_status == golden.EXIT_OK and cmp.first is None and not cmp.structure
    assert len(cmp.checks) == len(trace.tensors)


def test_sign_flip_in_one_gradient_is_named_with_its_worst_element(ref):
    """Negating grad/critic/q/W1 of step 1: first failure is that tensor, worst at argmax |r|."""
    path, trace, _ = ref
    cand = _copy(trace)
    name = "update/1/grad/critic/q/W1"
    cand[name] = -cand[name]
    cmp = golden.compare_traces(path, cand)
    first, r = cmp.first, trace.tensors[name]
    assert cmp.exit_status == golden.EXIT_MISMATCH and first.name == name and first.step == 1
    worst = np.unravel_index(np.argmax(np.abs(r)), r.shape)  # err = 2|r|, monotone in |r|
    assert first.worst == tuple(int(i) for i in worst)
    assert first.abs_err == pytest.approx(2 * abs(r[worst])) and first.rel_err == pytest.approx(2.0)
    assert first.n_bad == int(np.count_nonzero(r))
    n = DIMS.n_agents
    where = f"critic {worst[0] // n + 1} of agent {worst[0] % n}"
    assert where in golden.format_report(cmp)


def test_log_shortcut_injected_into_log_pi_is_named_first(ref):
    """The log(1 - a^2 + 1e-6) shortcut, applied to the recorded u, is caught at actor/log_pi."""
    path, trace, _ = ref
    cand = _copy(trace)
    u = trace.tensors["update/0/actor/u"]
    exact = np.log(1 - np.tanh(u) ** 2)
    cand["update/0/actor/log_pi"] = cand["update/0/actor/log_pi"] + (
        exact - np.log(1 - np.tanh(u) ** 2 + 1e-6)
    ).sum(-1)
    cmp = golden.compare_traces(path, cand)
    assert cmp.first.name == "update/0/actor/log_pi"


def test_tolerance_boundary_and_overrides(ref):
    """|c - r| <= atol + rtol |r|: inside passes, beyond fails; a kind glob overrides its kind."""
    path, trace, _ = ref
    rtol, atol = golden.TOLERANCES["float64"]
    name = "update/0/value/v"
    r = trace.tensors[name]
    for factor, status in ((0.5, golden.EXIT_OK), (2.0, golden.EXIT_MISMATCH)):
        cand = _copy(trace)
        cand[name] = r + factor * (atol + rtol * np.abs(r))
        assert golden.compare_traces(path, cand).exit_status == status
    cand = _copy(trace)
    cand[name] = r * (1 + 1e-6)
    assert golden.compare_traces(path, cand, {"value/v": (1e-5, 0.0)}).exit_status == golden.EXIT_OK
    assert golden.compare_traces(path, cand, {"value/v_hat": (1e-5, 0.0)}).first.name == name
    assert golden.compare_traces(path, cand, {"float64": (1e-5, 0.0)}).exit_status == golden.EXIT_OK


def test_counters_compare_exactly_and_nan_fails(ref):
    path, trace, _ = ref
    cand = _copy(trace)
    cand["update/1/after/adam_t/actor"] = np.int64(3)
    assert golden.compare_traces(path, cand).first.name == "update/1/after/adam_t/actor"
    cand = _copy(trace)
    cand["update/1/loss/q"] = np.full_like(cand["update/1/loss/q"], np.nan)
    first = golden.compare_traces(path, cand).first
    assert first.name == "update/1/loss/q" and first.abs_err == np.inf


def test_structural_errors_are_named(ref):
    """Missing, extra, wrong shape and wrong dtype: each reported, exit status 2 (D-133)."""
    path, trace, _ = ref
    cand = _copy(trace)
    del cand["update/0/noise/eps"]
    cand["update/0/extra"] = np.zeros(1)
    cand["update/1/actor/u"] = cand["update/1/actor/u"][:, :-1]
    cand["update/1/loss/v"] = cand["update/1/loss/v"].astype(np.float32)
    cmp = golden.compare_traces(path, cand)
    text = "\n".join(cmp.structure)
    assert cmp.exit_status == golden.EXIT_STRUCTURE and len(cmp.structure) == 4
    needles = ("missing tensor update/0/noise/eps", "extra tensor update/0/extra")
    needles += ("wrong shape for update/1/actor/u", "wrong dtype for update/1/loss/v")
    for needle in needles:
        assert needle in text
    assert (
        golden.compare_traces(path, cand, select=["update/0/*"]).structure[0].startswith("missing")
    )


def test_select_restricts_the_comparison(ref):
    path, trace, _ = ref
    cand = {k: v for k, v in _copy(trace).items() if k.startswith("update/1/")}
    cmp = golden.compare_traces(path, cand, select=["update/1/*"])
    assert cmp.exit_status == golden.EXIT_OK and len(cmp.checks) == len(cand)


def test_corrupt_reference_is_refused(tmp_path, ref):
    path, trace, _ = ref
    bad = _copy(trace)
    bad["update/0/value/v"] = bad["update/0/value/v"] + 1.0
    (tmp_path / "bad.npz").write_bytes(golden._npz_bytes(bad))
    shutil.copy(path.with_suffix(".json"), tmp_path / "bad.json")
    with pytest.raises(ValueError, match="update/0/value/v"):
        golden.compare_traces(tmp_path / "bad", _copy(trace))


def test_cli_export_and_compare_exit_statuses(tmp_path, capsys):
    """main(): export writes both files; compare exits 0, 1 on a flipped gradient, 2 on misuse."""
    out = tmp_path / "cli"
    args = ["export", "--out", str(out), "--steps", "1", "--set", "hidden=8", "batch_size=4"]
    assert golden.main(args) == 0
    assert golden.main(["compare", str(out), str(out)]) == 0
    arrays = golden.read_arrays(out)
    arrays["update/0/grad/actor/policy/b0"] *= -1.0
    np.savez(tmp_path / "cand.npz", **arrays)
    assert golden.main(["compare", str(out), str(tmp_path / "cand")]) == golden.EXIT_MISMATCH
    assert "FIRST TENSOR BEYOND TOLERANCE: update/0/grad/actor/policy/b0" in capsys.readouterr().out
    assert (
        golden.main(["compare", str(out), str(out), "--tol", "float64=x"]) == golden.EXIT_STRUCTURE
    )
    assert golden.main(["export", "--out", str(out), "--mode", "train"]) == golden.EXIT_STRUCTURE


# -------------------------------------------------------------- train mode
TRAIN_SETS = SMALL | {"warmup_steps": 12, "buffer_size": 64, "updates_per_block": 2}
ENV_STEPS = 18


@pytest.fixture(scope="module")
def train_trace():
    config = resolve_config("cn3", "vm3ac", TRAIN_SETS | {"total_steps": ENV_STEPS, "seed": 3})
    trace, run = golden.export_training_trace(config, ENV_STEPS)
    return config, trace, run


def test_training_trace_follows_the_real_loop(tmp_path, train_trace):
    """The traced run ends bitwise where ``train.train`` ends (same config, same seed)."""
    config, trace, run = train_trace
    saved = train(config, tmp_path / "run")
    assert trace.meta["steps"] == saved.state.n_updates == (ENV_STEPS - 12 + 1) * 2
    for buf in golden.OPTIMIZERS:
        np.testing.assert_array_equal(run.state.params[buf].flat, saved.state.params[buf].flat)
    np.testing.assert_array_equal(run.state.target.flat, saved.state.target.flat)


def test_training_trace_batches_are_the_recorded_transitions(train_trace):
    """Each minibatch equals the env-step records at its replay indices (buffer rebuilt by hand)."""
    _, trace, _ = train_trace
    env = {kind: np.stack([trace.tensors[f"env/{t}/{kind}"] for t in range(ENV_STEPS)])
           for kind in ("x", "obs", "action", "reward", "terminated")}  # fmt: skip
    for u in range(trace.meta["steps"]):
        idx = _t(trace, u, "replay/indices")
        assert idx.max() < int(_t(trace, u, "replay/env_step"))
        np.testing.assert_array_equal(_t(trace, u, "batch/x"), env["x"][idx])
        np.testing.assert_array_equal(_t(trace, u, "batch/obs"), env["obs"][idx].transpose(1, 0, 2))
        np.testing.assert_array_equal(
            _t(trace, u, "batch/actions"), env["action"][idx].transpose(1, 0, 2)
        )
        np.testing.assert_array_equal(_t(trace, u, "batch/rewards"), env["reward"][idx].T)
        np.testing.assert_array_equal(_t(trace, u, "batch/terminated"), env["terminated"][idx])


def test_recorded_acting_noise_reproduces_every_action(train_trace):
    """Warm-up actions are the recorded uniforms; later ones are policy_act(z_t, eps_t) bitwise."""
    config, trace, _ = train_trace
    for t in range(ENV_STEPS):
        action = trace.tensors[f"env/{t}/action"]
        if t < 12:
            np.testing.assert_array_equal(action, trace.tensors[f"env/{t}/explore/uniform"])
            continue
        done = [u for u in range(trace.meta["steps"]) if int(_t(trace, u, "replay/env_step")) <= t]
        actor = _flat(trace, done[-1], "after", "actor")
        obs = trace.tensors[f"env/{t}/obs"][:, None]
        z, eps = trace.tensors[f"env/{t}/explore/z"], trace.tensors[f"env/{t}/explore/eps"]
        np.testing.assert_array_equal(
            policy_act(actor, obs, z, eps, config.algo, DIMS_CN3)[:, 0], action
        )
    assert "env/0/reset_seed" in trace.tensors


DIMS_CN3 = Dims(n_agents=3, obs_dim=14, act_dim=2, x_dim=18)


def test_training_mode_without_updates_is_refused():
    config = resolve_config("cn3", "vm3ac", SMALL | {"warmup_steps": 50})
    with pytest.raises(ValueError, match="no gradient step"):
        golden.export_training_trace(config, 5)


def test_format_document_lists_every_kind():
    """docs/golden-format.md names every kind this module can write (the format is complete)."""
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "golden-format.md").read_text()
    for spec in golden.TRACE_SPECS.values():
        for kind in spec.step_kinds:
            assert f"`{kind}`" in doc, kind
        for kind in spec.env_kinds:
            assert f"`env/<t>/{kind}`" in doc, kind
        for net in spec.nets:
            assert f"`{net}`" in doc, net
    for kind in golden._REPLAY_KINDS:
        assert f"`update/<k>/{kind}`" in doc, kind
    for when in ("before", "after", "grad", "adam_m", "adam_v", "adam_t"):
        assert when in doc


def test_the_package_never_imports_torch():
    """D-139: importing every module of vm3ac_ref (and the golden CLI parser) loads no torch."""
    import subprocess
    import sys

    code = (
        "import importlib, pkgutil, sys, vm3ac_ref\n"
        "for m in pkgutil.walk_packages(vm3ac_ref.__path__, 'vm3ac_ref.'):\n"
        "    if not m.name.endswith('__main__'):\n"
        "        importlib.import_module(m.name)\n"
        "from vm3ac_ref import cli\n"
        "cli.build_parser().parse_args(['golden', 'compare', 'a', 'b'])\n"
        "print('torch' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"


def test_a_bare_algorithm_configuration_is_refused():
    """A trace needs the RunConfig (its seed and streams), not an algorithm's dataclass alone."""
    config = resolve_config("cn3", "maddpg", {"hidden": "8", "batch_size": 4})
    with pytest.raises(ValueError, match="expected a RunConfig"):
        golden.export_update_trace(config.algo, DIMS, 1)
    with pytest.raises(ValueError, match="expected a RunConfig"):
        golden.export_training_trace(config.algo, 5)


def test_per_episode_training_trace_ends_where_the_loop_ends(tmp_path):
    """With per-episode targets the traced run (train.end_episode) equals train.train bitwise."""
    sets = TRAIN_SETS | {"total_steps": 60, "seed": 5, "target_update": "per_episode"}
    config = resolve_config("cn3", "vm3ac", sets)
    _, run = golden.export_training_trace(config, 60)
    saved = train(config, tmp_path / "run")
    assert run.episodes == saved.episodes >= 1  # cn3 episodes last at most 50 steps
    for buf in golden.OPTIMIZERS:
        np.testing.assert_array_equal(run.state.params[buf].flat, saved.state.params[buf].flat)
    np.testing.assert_array_equal(run.state.target.flat, saved.state.target.flat)
    assert not np.array_equal(run.state.target.flat, new_run(config, run.dims).state.target.flat)


# ==================================================== MADDPG and MAVEN (D-170..D-172)
# Evidence: every recorded intermediate and loss is recomputed below by a plain
# numpy forward (_mlp, loops over agents, scipy densities and log-softmax) from
# the recorded parameters and inputs alone; every recorded gradient is checked
# per named tensor against central differences of those numpy losses
# (tests/gradcheck.py); Adam and Polyak are written out; train mode is checked
# bitwise against train.train.
BASE_SETS = {
    "maddpg": SMALL | {"policy_reg": 0.3},  # exercises the D-114 penalty term
    "maven": SMALL | {"latent_policy": "learned", "mi_weight": 0.7, "n_categories": 3},
}
LOSS_RTOL, LOSS_ATOL = 1e-10, 1e-13  # numpy forward vs the module: summation order only
FD_MAX_COORDS = 64  # tensors above this size: 16 random directional derivatives (gradcheck)
ADAM = {"b1": 0.9, "b2": 0.999, "eps": 1e-8}  # torch.optim.Adam defaults (D-04)


def _export_base(tmp_path, algo, name="ref", steps=K, **over):
    config = resolve_config("cn3", algo, BASE_SETS[algo] | over)
    trace = golden.export_update_trace(config, DIMS, steps)
    golden.write_trace(trace, tmp_path / name)
    return tmp_path / name, trace, config


@pytest.fixture(scope="module", params=["maddpg", "maven"])
def base_ref(request, tmp_path_factory):
    """(algo, path, trace, config) of a small float64 update trace of each baseline."""
    return request.param, *_export_base(tmp_path_factory.mktemp(request.param), request.param)


def _params(trace, k, when, buf) -> dict[str, np.ndarray]:
    """``{net/tensor: array}`` of buffer ``buf`` at step k (``before``, ``after`` or ``grad``)."""
    return {e["name"]: _t(trace, k, f"{when}/{buf}/{e['name']}") for e in trace.meta["layout"][buf]}


def _mlp(params: dict, net: str, x: np.ndarray, nets=None) -> np.ndarray:
    """Stacked MLP ``net`` written out: ReLU after each hidden layer, linear head; (S, B, I)."""
    n_layers = sum(1 for name in params if name.startswith(f"{net}/W"))
    h = x
    for layer in range(n_layers):
        W, b = params[f"{net}/W{layer}"], params[f"{net}/b{layer}"]
        if nets is not None:
            W, b = W[nets], b[nets]
        h = h @ W + b
        if layer < n_layers - 1:
            h = np.maximum(h, 0.0)
    return h


def _joint(actions: np.ndarray) -> np.ndarray:
    """``[a^1, .., a^N]`` per sample: (N, B, A) -> (B, N A), agent-major."""
    return np.concatenate(list(actions), axis=-1)


def _maddpg_numpy(g, actor, critic, target, cfg) -> dict[str, np.ndarray]:
    """MADDPG's step (Lowe et al. 2017, Sec. 4.1) from the recorded inputs, plain numpy."""
    a, n = g["batch/actions"], g["batch/actions"].shape[0]
    out = {"target/actions_next": np.tanh(_mlp(target, "policy", g["batch/obs_next"]))}
    nxt = np.concatenate([g["batch/x_next"], _joint(out["target/actions_next"])], -1)
    out["target/q_next"] = _mlp(target, "q", np.stack([nxt] * n))[..., 0]
    d = g["batch/terminated"]
    out["critic/y"] = g["batch/rewards"] + cfg.gamma * (1 - d) * out["target/q_next"]
    buf_in = np.concatenate([g["batch/x"], _joint(a)], -1)
    out["critic/q"] = _mlp(critic, "q", np.stack([buf_in] * n))[..., 0]
    out["loss/q"] = 0.5 * ((out["critic/q"] - out["critic/y"]) ** 2).mean(1)
    out["actor/pre"] = _mlp(actor, "policy", g["batch/obs"])
    out["actor/mu"] = np.tanh(out["actor/pre"])
    q_actor = []
    for i in range(n):  # critic i with agent i's policy action, the others' buffer actions
        acts = a.copy()
        acts[i] = out["actor/mu"][i]
        inp = np.concatenate([g["batch/x"], _joint(acts)], -1)[None]
        q_actor.append(_mlp(critic, "q", inp, nets=slice(i, i + 1))[0, :, 0])
    out["actor/q"] = np.stack(q_actor)
    reg = cfg.policy_reg * (out["actor/pre"] ** 2).mean(axis=(1, 2))
    out["loss/actor"] = -out["actor/q"].mean(1) + reg
    return out


def _maven_actor_numpy(g, actor, critic, cfg, a_sg=None) -> dict[str, np.ndarray]:
    """MAVEN's actor side (D-121, D-123) from the recorded inputs, plain numpy and scipy.

    ``a_sg``: the other agents' actions in critic i's input (default: the
    fresh ones; a constant for the finite differences of the actor loss).
    """
    eps, z = g["noise/eps"], g["batch/latent"]
    n, b, a_dim = eps.shape
    onehot = np.eye(cfg.n_categories)[z]
    pol_in = np.concatenate([g["batch/obs"], np.stack([onehot] * n)], -1)
    head = _mlp(actor, "policy", pol_in)
    lo, hi = cfg.log_std_min, cfg.log_std_max
    out = {"actor/z": onehot, "actor/mu": head[..., :a_dim]}
    out["actor/log_std"] = lo + (hi - lo) * (np.tanh(head[..., a_dim:]) + 1) / 2
    out["actor/u"] = out["actor/mu"] + np.exp(out["actor/log_std"]) * eps
    act = out["actor/actions"] = np.tanh(out["actor/u"])
    dens = stats.norm.logpdf(out["actor/u"], out["actor/mu"], np.exp(out["actor/log_std"]))
    out["actor/log_pi"] = (dens - np.log(1 - act**2)).sum(-1)
    sg = act if a_sg is None else a_sg
    q1, q2 = [], []
    for i in range(n):
        acts = sg.copy()
        acts[i] = act[i]
        inp = np.concatenate([g["batch/x"], _joint(acts), onehot], -1)[None]
        q1.append(_mlp(critic, "q", inp, nets=slice(i, i + 1))[0, :, 0])
        q2.append(_mlp(critic, "q", inp, nets=slice(n + i, n + i + 1))[0, :, 0])
    out["actor/q1"], out["actor/q2"] = np.stack(q1), np.stack(q2)
    logits = _mlp(actor, "disc", np.concatenate([g["batch/x"], _joint(act)], -1)[None])[0]
    out["disc/log_probs"] = special.log_softmax(logits, axis=-1)
    out["disc/log_q"] = out["disc/log_probs"][np.arange(b), z]
    out["loss/actor"] = (-out["actor/q1"] + cfg.beta * out["actor/log_pi"]).mean(1)
    out["loss/mi"] = -out["disc/log_q"].mean()
    return out


def _maven_critic_numpy(g, critic, target, cfg, v_hat) -> dict[str, np.ndarray]:
    """MAVEN's V and Q losses (eq:practical_value, eq:loss_critic1/2 with z), plain numpy."""
    n = g["batch/rewards"].shape[0]
    onehot = np.eye(cfg.n_categories)[g["batch/latent"]]
    out = {"value/v": _mlp(critic, "v", np.stack([np.concatenate([g["batch/x"], onehot], -1)] * n))}
    out["value/v"] = out["value/v"][..., 0]
    out["loss/v"] = 0.5 * ((out["value/v"] - v_hat) ** 2).mean(1)
    nxt = np.stack([np.concatenate([g["batch/x_next"], onehot], -1)] * n)
    out["critic/v_bar_next"] = _mlp(target, "v", nxt)[..., 0]
    d = g["batch/terminated"]
    out["critic/q_hat"] = g["batch/rewards"] + cfg.gamma * (1 - d) * out["critic/v_bar_next"]
    q_in = np.concatenate([g["batch/x"], _joint(g["batch/actions"]), onehot], -1)
    out["critic/q"] = _mlp(critic, "q", np.stack([q_in] * 2 * n))[..., 0].reshape(2, n, -1)
    out["loss/q"] = 0.5 * ((out["critic/q"] - out["critic/q_hat"][None]) ** 2).mean(-1)
    return out


def _step(trace, k) -> dict[str, np.ndarray]:
    """Every non-parameter tensor of update k, by kind."""
    head = f"update/{k}/"
    return {n[len(head) :]: v for n, v in trace.tensors.items() if n.startswith(head)}


def _numpy_step(algo, trace, k, cfg) -> dict[str, np.ndarray]:
    """All intermediates and losses of update k recomputed from its recorded inputs."""
    g = _step(trace, k)
    actor, critic = _params(trace, k, "before", "actor"), _params(trace, k, "before", "critic")
    target = _params(trace, k, "before", "target")
    if algo == "maddpg":
        return _maddpg_numpy(g, actor, critic, target, cfg)
    out = _maven_actor_numpy(g, actor, critic, cfg)
    out["value/v_hat"] = (
        np.minimum(out["actor/q1"], out["actor/q2"]) - cfg.beta * out["actor/log_pi"]
    )
    return out | _maven_critic_numpy(g, critic, target, cfg, out["value/v_hat"])


def test_baseline_intermediates_and_losses_recomputed_with_numpy(base_ref):
    """Every recorded intermediate and loss equals a plain numpy forward from recorded inputs."""
    algo, _, trace, config = base_ref
    spec = golden.spec_for(config.algo)
    for k in range(K):
        expected = _numpy_step(algo, trace, k, config.algo)
        recorded = {kind for kind in spec.step_kinds if not kind.startswith(("batch/", "noise/"))}
        assert set(expected) == recorded
        for kind, value in expected.items():
            np.testing.assert_allclose(
                _t(trace, k, kind), value, rtol=LOSS_RTOL, atol=LOSS_ATOL, err_msg=kind
            )


def _fd_errors(f, arrays, grads):
    return grad_rel_errors(f, arrays, grads, np.random.default_rng(11), FD_MAX_COORDS)


def test_baseline_gradients_match_central_differences_per_tensor(base_ref):
    """grad/<opt>/<tensor> = d(recorded loss)/d tensor, central differences one tensor at a time.

    MADDPG: sum_i of the critic and actor losses.  MAVEN: critic sum_i L_V^i +
    sum L_Q^{i,k} with V_hat held at its recorded value (a constant); actor
    sum_i L^i + lambda_MI L_MI with the other agents' actions in critic i's
    input held at the recorded a~ (stop-gradient, D-123).
    """
    algo, _, trace, config = base_ref
    cfg, k = config.algo, 1
    g = _step(trace, k)
    actor, critic = _params(trace, k, "before", "actor"), _params(trace, k, "before", "critic")
    target = _params(trace, k, "before", "target")
    if algo == "maddpg":

        def actor_total(p):
            return _maddpg_numpy(g, p, critic, target, cfg)["loss/actor"].sum()

        def critic_total(p):
            return _maddpg_numpy(g, actor, p, target, cfg)["loss/q"].sum()
    else:
        sg, v_hat = g["actor/actions"], g["value/v_hat"]

        def actor_total(p):
            out = _maven_actor_numpy(g, p, critic, cfg, a_sg=sg)
            return out["loss/actor"].sum() + cfg.mi_weight * out["loss/mi"]

        def critic_total(p):
            out = _maven_critic_numpy(g, p, target, cfg, v_hat)
            return out["loss/v"].sum() + out["loss/q"].sum()

    for buf, f, arrays in (("actor", actor_total, actor), ("critic", critic_total, critic)):
        errors = _fd_errors(f, arrays, _params(trace, k, "grad", buf))
        assert set(errors) == set(arrays)
        assert max(errors.values()) < GRAD_RTOL, errors


def _optimizers(trace) -> list[str]:
    return [buf for buf in trace.meta["layout"] if buf != "target"]


def _check_adam_step(trace, head: str, buf: str, lr: float) -> None:
    """``<head>after/*`` of ``buf``: Kingma & Ba's step from ``<head>before/*`` and ``grad``."""
    t = int(trace.tensors[f"{head}before/adam_t/{buf}"]) + 1
    assert int(trace.tensors[f"{head}after/adam_t/{buf}"]) == t
    for e in trace.meta["layout"][buf]:
        n = e["name"]
        grad = trace.tensors[f"{head}grad/{buf}/{n}"]
        m = ADAM["b1"] * trace.tensors[f"{head}before/adam_m/{buf}/{n}"] + (1 - ADAM["b1"]) * grad
        v = (
            ADAM["b2"] * trace.tensors[f"{head}before/adam_v/{buf}/{n}"]
            + (1 - ADAM["b2"]) * grad**2
        )
        step = lr * (m / (1 - ADAM["b1"] ** t)) / (np.sqrt(v / (1 - ADAM["b2"] ** t)) + ADAM["eps"])
        np.testing.assert_allclose(trace.tensors[f"{head}after/adam_m/{buf}/{n}"], m, rtol=1e-13)
        np.testing.assert_allclose(trace.tensors[f"{head}after/adam_v/{buf}/{n}"], v, rtol=1e-13)
        expected = trace.tensors[f"{head}before/{buf}/{n}"] - step
        np.testing.assert_allclose(
            trace.tensors[f"{head}after/{buf}/{n}"], expected, rtol=1e-13, atol=1e-16
        )


def test_baseline_adam_and_polyak_written_out(base_ref):
    """Adam on each stepped optimizer; a buffer without a gradient (MAVEN's latent) is kept;
    every target tensor is tau-averaged with the same-named tensor of the stepped buffers."""
    _, _, trace, config = base_ref
    cfg = config.algo
    for k in range(K):
        grads = [n for n in trace.tensors if n.startswith(f"update/{k}/grad/")]
        stepped = [b for b in _optimizers(trace) if any(f"/grad/{b}/" in n for n in grads)]
        assert stepped == list(golden.OPTIMIZERS)
        for buf in stepped:
            _check_adam_step(trace, f"update/{k}/", buf, cfg.lr)
        for buf in set(_optimizers(trace)) - set(stepped):
            for when in ("", "adam_m/", "adam_v/"):
                for n in _params(trace, k, "before", buf):
                    np.testing.assert_array_equal(
                        _t(trace, k, f"after/{when}{buf}/{n}"),
                        _t(trace, k, f"before/{when}{buf}/{n}"),
                    )
        source = {n: v for buf in stepped for n, v in _params(trace, k, "after", buf).items()}
        target = _params(trace, k, "before", "target")
        assert set(target) <= set(source)  # MADDPG: policy/* and q/*; MAVEN: v/*
        for n, before in target.items():
            expected = cfg.tau * source[n] + (1 - cfg.tau) * before
            np.testing.assert_allclose(_t(trace, k, f"after/target/{n}"), expected, rtol=1e-14)


def test_baseline_steps_chain_from_the_training_init(base_ref):
    """Update 0 starts at `vm3ac train --seed S`'s state (every buffer); k + 1 at k's after."""
    _, _, trace, config = base_ref
    state = new_run(config, DIMS).state
    bufs = {**state.params, "target": state.target}
    assert list(trace.meta["layout"]) == list(bufs)
    for buf, flat in bufs.items():
        for n in flat.names():
            np.testing.assert_array_equal(_t(trace, 0, f"before/{buf}/{n}"), flat[n])
    for name, value in trace.tensors.items():
        if name.startswith("update/0/after/"):
            np.testing.assert_array_equal(
                trace.tensors[name.replace("0/after", "1/before", 1)], value
            )


def _widths(algo, cfg) -> dict[str, tuple[int, ...]]:
    """Layer widths of every net of ``algo`` on DIMS (D-110, D-126)."""
    N, O, A, X, h = DIMS.n_agents, DIMS.obs_dim, DIMS.act_dim, DIMS.x_dim, (16, 16)
    if algo == "maddpg":
        return {"policy": (O, *h, A), "q": (X + N * A, *h, 1)}
    Kz = cfg.n_categories
    return {
        "policy": (O + Kz, *h, 2 * A),
        "disc": (X + N * A, *h, Kz),
        "q": (X + N * A + Kz, *h, 1),
        "v": (X + Kz, *h, 1),
        "zpol": (X, *h, Kz),
    }


def test_baseline_shapes_match_their_dimension_letters(base_ref):
    """Each tensor's shape is its kind's tokens read with the trace's sizes; version 1.1."""
    algo, path, _, config = base_ref
    man = json.loads(path.with_suffix(".json").read_text())
    assert man["format_version"] == "1.1" and man["config"]["algo"]["algo"] == algo
    n = DIMS.n_agents
    sizes = {"N": n, "2N": 2 * n, "C": 2, "B": 8, "O": DIMS.obs_dim, "A": DIMS.act_dim}
    sizes |= {"X": DIMS.x_dim, "Z": man["derived"]["latent_dim"], "1": 1}
    widths = _widths(algo, config.algo)
    for e in man["tensors"]:
        kind = man["kinds"][e["kind"]]
        assert kind["meaning"] and kind["equation"], e["kind"]
        net = e["kind"].split("/")[-2] if e["kind"].split("/")[-1][0] in "Wb" else None
        expected = []
        for tok in kind["dims"]:
            if tok.startswith(("in", "out")):
                layer = int(tok.lstrip("inout"))
                expected.append(widths[net][layer + tok.startswith("out")])
            else:
                expected.append(sizes[tok])
        assert e["shape"] == expected, (e["name"], kind["dims"])
    assert any("/noise/" in e["name"] for e in man["tensors"]) == (algo == "maven")  # D-117


def test_baseline_cli_export_is_byte_identical(tmp_path, base_ref):
    """D-135: `golden export --algo maddpg|maven` twice writes the same bytes; compare passes."""
    algo = base_ref[0]
    sets = [f"{k}={v}" for k, v in BASE_SETS[algo].items()]
    for name in ("a", "b"):
        args = ["export", "--out", str(tmp_path / name), "--algo", algo, "--steps", "2"]
        assert golden.main([*args, "--set", *sets]) == golden.EXIT_OK
    for suffix in (".npz", ".json"):
        assert (tmp_path / f"a{suffix}").read_bytes() == (tmp_path / f"b{suffix}").read_bytes()
    cmd = json.loads((tmp_path / "a.json").read_text())["command"]
    assert f"--algo {algo}" in cmd
    assert golden.main(["compare", str(tmp_path / "a"), str(tmp_path / "b")]) == golden.EXIT_OK


def test_baseline_compare_names_a_sign_flipped_gradient_first(base_ref):
    """Identical copy passes; one negated gradient is the first failure, worst at argmax |r|."""
    algo, path, trace, _ = base_ref
    cmp = golden.compare_traces(path, _copy(trace))
    assert cmp.exit_status == golden.EXIT_OK and len(cmp.checks) == len(trace.tensors)
    name = {"maddpg": "update/1/grad/actor/policy/W1", "maven": "update/0/grad/actor/disc/W0"}[algo]
    cand = _copy(trace)
    cand[name] = -cand[name]
    cmp = golden.compare_traces(path, cand)
    first, r = cmp.first, trace.tensors[name]
    assert cmp.exit_status == golden.EXIT_MISMATCH and first.name == name
    worst = np.unravel_index(np.argmax(np.abs(r)), r.shape)
    assert first.worst == tuple(int(i) for i in worst)
    assert first.rel_err == pytest.approx(2.0) and first.n_bad == int(np.count_nonzero(r))
    report = golden.format_report(cmp)
    assert f"FIRST TENSOR BEYOND TOLERANCE: {name}" in report
    if algo == "maddpg":  # the policy stack is per agent (token N)
        assert f"agent {worst[0]}" in report


def test_maven_float32_trace_is_float32_throughout(tmp_path):
    """dtype=float32: floats float32 (loss/mi included), ints are int64 (counters, latents)."""
    _, trace, _ = _export_base(tmp_path, "maven", steps=1, dtype="float32")
    assert {str(a.dtype) for a in trace.tensors.values()} == {"float32", "int64"}
    ints = {n for n, a in trace.tensors.items() if a.dtype == np.int64}
    assert all("/adam_t/" in n or n.endswith("batch/latent") for n in ints)


# ------------------------------------------------------- baselines, train mode
BASE_TRAIN = {
    "maddpg": BASE_SETS["maddpg"] | {"target_update": "per_episode"},
    "maven": BASE_SETS["maven"],
}
BASE_ENV_STEPS = 60  # cn3 episodes end by step 50: one episode end (Polyak / latent step)


@pytest.fixture(scope="module", params=["maddpg", "maven"])
def base_train(request):
    algo = request.param
    sets = BASE_TRAIN[algo] | {"warmup_steps": 12, "buffer_size": 64, "updates_per_block": 2}
    config = resolve_config("cn3", algo, sets | {"total_steps": BASE_ENV_STEPS, "seed": 4})
    trace, run = golden.export_training_trace(config, BASE_ENV_STEPS)
    return algo, config, trace, run


def test_baseline_training_trace_ends_where_train_ends(tmp_path, base_train):
    """The traced run's whole state (buffers, targets, Adam) is train.train's, bitwise."""
    _, config, trace, run = base_train
    saved = train(config, tmp_path / "run")
    assert run.episodes == saved.episodes >= 1
    assert trace.meta["steps"] == saved.state.n_updates == (BASE_ENV_STEPS - 12 + 1) * 2
    ours, theirs = run.alg.state_to_arrays(run.state), saved.alg.state_to_arrays(saved.state)
    assert list(ours) == list(theirs)
    for key, value in ours.items():
        np.testing.assert_array_equal(value, theirs[key], err_msg=key)
    assert trace.meta["format_version"] == "1.1"


def test_baseline_recorded_acting_noise_reproduces_every_action(base_train):
    """Actions are warm-up uniforms or policy_act at the recorded z, eps (bitwise); MAVEN's
    z is onehot of the episode latent, which every replayed transition carries."""
    algo, config, trace, run = base_train
    latents, k = [], None
    for t in range(BASE_ENV_STEPS):
        action, prefix = trace.tensors[f"env/{t}/action"], f"env/{t}/"
        if prefix + "episode/latent" in trace.tensors:
            k = int(trace.tensors[prefix + "episode/latent"])
        latents.append(k)
        if t < 12:
            np.testing.assert_array_equal(action, trace.tensors[prefix + "explore/uniform"])
            continue
        done = [u for u in range(trace.meta["steps"]) if int(_t(trace, u, "replay/env_step")) <= t]
        actor = _flat(trace, done[-1], "after", "actor")
        obs = trace.tensors[prefix + "obs"][:, None]
        if algo == "maven":
            z = trace.tensors[prefix + "explore/z"]
            np.testing.assert_array_equal(z, np.eye(config.algo.n_categories)[[k]])
        else:
            assert prefix + "explore/z" not in trace.tensors
            z = np.zeros((1, 0))
        eps = trace.tensors[prefix + "explore/eps"]
        acted = run.alg.policy_act(actor, obs, z, eps, config.algo, DIMS_CN3)[:, 0]
        np.testing.assert_array_equal(acted, action)
    if algo == "maven":
        for u in range(trace.meta["steps"]):
            idx = _t(trace, u, "replay/indices")
            np.testing.assert_array_equal(_t(trace, u, "batch/latent"), np.array(latents)[idx])


def test_maven_latent_step_recomputed_and_adam_written_out(base_train):
    """The REINFORCE step (D-119): loss by numpy, gradient by central differences, Adam by hand."""
    algo, config, trace, _ = base_train
    if algo != "maven":
        assert not any("latent_step" in n for n in trace.tensors)
        return
    cfg = config.algo
    heads = sorted({n.split("latent_step/")[0] for n in trace.tensors if "/latent_step/" in n})
    assert len(heads) == 1  # one episode end in BASE_ENV_STEPS steps
    head = heads[0] + "latent_step/"
    tens = {n[len(head) :]: v for n, v in trace.tensors.items() if n.startswith(head)}
    zpol = {
        n[len("before/latent/") :]: v for n, v in tens.items() if n.startswith("before/latent/")
    }
    x0, k, R = tens["x0"], int(tens["latent"]), float(tens["return"])

    def loss(p):
        logp = special.log_softmax(_mlp(p, "zpol", x0[None, None])[0, 0])
        return -R * logp[k] + cfg.latent_entropy * (np.exp(logp) * logp).sum()

    assert float(tens["loss"]) == pytest.approx(loss(zpol), rel=LOSS_RTOL)
    probs = np.exp(special.log_softmax(_mlp(zpol, "zpol", x0[None, None])[0, 0]))
    np.testing.assert_allclose(tens["probs"], probs, rtol=LOSS_RTOL)
    grads = {n[len("grad/latent/") :]: v for n, v in tens.items() if n.startswith("grad/latent/")}
    assert max(_fd_errors(loss, zpol, grads).values()) < GRAD_RTOL
    _check_adam_step(trace, head, "latent", cfg.lr)
