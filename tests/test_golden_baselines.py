"""Tests of the MADDPG and MAVEN golden traces (format 1.1, D-170..D-172).

Evidence: every recorded intermediate and loss is recomputed by a plain
numpy forward written here (no package function), every gradient is
checked per named tensor against central differences of those numpy
losses, Adam and Polyak are written out, the train-mode run is checked
bitwise against ``train.train`` (its whole state), and compare is checked
on a sign-flipped gradient.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import special, stats

from tests import golden_common
from tests.golden_common import DIMS, DIMS_CN3, SMALL, K, check_shapes, copy_tensors, t_
from tests.gradcheck import GRAD_RTOL, grad_rel_errors
from vm3ac_ref import cli, golden
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.run import new_run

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
    return {e["name"]: t_(trace, k, f"{when}/{buf}/{e['name']}") for e in trace.meta["layout"][buf]}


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
    spec = golden.family_for(config.algo)
    for k in range(K):
        expected = _numpy_step(algo, trace, k, config.algo)
        recorded = {kind for kind in spec.step_kinds if not kind.startswith(("batch/", "noise/"))}
        assert set(expected) == recorded
        for kind, value in expected.items():
            np.testing.assert_allclose(
                t_(trace, k, kind), value, rtol=LOSS_RTOL, atol=LOSS_ATOL, err_msg=kind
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
                        t_(trace, k, f"after/{when}{buf}/{n}"),
                        t_(trace, k, f"before/{when}{buf}/{n}"),
                    )
        source = {n: v for buf in stepped for n, v in _params(trace, k, "after", buf).items()}
        target = _params(trace, k, "before", "target")
        assert set(target) <= set(source)  # MADDPG: policy/* and q/*; MAVEN: v/*
        for n, before in target.items():
            expected = cfg.tau * source[n] + (1 - cfg.tau) * before
            np.testing.assert_allclose(t_(trace, k, f"after/target/{n}"), expected, rtol=1e-14)


def test_baseline_steps_chain_from_the_training_init(base_ref):
    """Update 0 starts at `vm3ac train --seed S`'s state (every buffer); k + 1 at k's after."""
    _, _, trace, config = base_ref
    state = new_run(config, DIMS).state
    bufs = {**state.params, "target": state.target}
    assert list(trace.meta["layout"]) == list(bufs)
    for buf, flat in bufs.items():
        for n in flat.names():
            np.testing.assert_array_equal(t_(trace, 0, f"before/{buf}/{n}"), flat[n])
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
    version = {"maddpg": "1.1", "maven": "1.2"}[algo]  # D-190: MAVEN's n_categories
    assert man["format_version"] == version and man["config"]["algo"]["algo"] == algo
    n = DIMS.n_agents
    sizes = {"N": n, "2N": 2 * n, "C": 2, "B": 8, "O": DIMS.obs_dim, "A": DIMS.act_dim}
    sizes |= {"X": DIMS.x_dim, "Z": man["derived"]["latent_dim"], "1": 1}
    widths = _widths(algo, config.algo)
    check_shapes(man, sizes, widths)
    assert any("/noise/" in e["name"] for e in man["tensors"]) == (algo == "maven")  # D-117


def test_baseline_cli_export_is_byte_identical(tmp_path, base_ref):
    """D-135: `golden export --algo maddpg|maven` twice writes the same bytes; compare passes."""
    algo = base_ref[0]
    sets = [f"{k}={v}" for k, v in BASE_SETS[algo].items()]
    for name in ("a", "b"):
        args = ["export", "--out", str(tmp_path / name), "--algo", algo, "--steps", "2"]
        assert cli.main(["golden", *args, "--set", *sets]) == golden.EXIT_OK
    for suffix in (".npz", ".json"):
        assert (tmp_path / f"a{suffix}").read_bytes() == (tmp_path / f"b{suffix}").read_bytes()
    cmd = json.loads((tmp_path / "a.json").read_text())["command"]
    assert f"--algo {algo}" in cmd
    assert (
        cli.main(["golden", "compare", str(tmp_path / "a"), str(tmp_path / "b")]) == golden.EXIT_OK
    )


def test_baseline_compare_names_a_sign_flipped_gradient_first(base_ref):
    """Identical copy passes; one negated gradient is the first failure, worst at argmax |r|."""
    algo, path, trace, _ = base_ref
    cmp = golden.compare_traces(path, copy_tensors(trace))
    assert cmp.exit_status == golden.EXIT_OK and len(cmp.checks) == len(trace.tensors)
    name = {"maddpg": "update/1/grad/actor/policy/W1", "maven": "update/0/grad/actor/disc/W0"}[algo]
    cand = copy_tensors(trace)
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


def test_baseline_training_trace_counts_the_loops_updates(base_train):
    """Train mode is train.py's loop with an observer (D-188): one episode end, 2 updates a step."""
    _, config, trace, run = base_train
    assert run.episodes == 1 and trace.meta["steps"] == (BASE_ENV_STEPS - 12 + 1) * 2
    assert trace.meta["format_version"] == {"maddpg": "1.1", "maven": "1.2"}[config.algo.algo]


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
        done = [u for u in range(trace.meta["steps"]) if int(t_(trace, u, "replay/env_step")) <= t]
        actor = golden_common.flat(trace, done[-1], "after", "actor")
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
            idx = t_(trace, u, "replay/indices")
            np.testing.assert_array_equal(t_(trace, u, "batch/latent"), np.array(latents)[idx])


def test_maven_latent_step_recomputed_and_adam_written_out(base_train):
    """The REINFORCE step (D-119): loss by numpy, gradient by central differences, Adam by hand."""
    algo, config, trace, _ = base_train
    if algo != "maven":
        assert not any("latent_step" in n for n in trace.tensors)
        return
    cfg = config.algo
    heads = sorted({n.split("latent_step/")[0] for n in trace.tensors if "/latent_step/" in n})
    assert len(heads) == 1  # one episode end in BASE_ENV_STEPS steps
    end = heads[0]  # env/<t>/: the step whose transition ended the episode (Sec. 4)
    assert int(trace.tensors[end + "truncated"]) == 1 or float(trace.tensors[end + "terminated"])
    head = end + "latent_step/"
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
