"""Tests of the conformance catalogue and of the guarantees of Sec. 8 (D-231, D-235).

Evidence: every catalogue entry parses as an export command and the CLI
writes its trace byte for byte; the deviation of each mistake with a closed
form (Polyak before Adam, the log-det shortcut, MADDPG's regulariser on mu)
is computed here from the reference trace alone and set against the
tolerance at every element, so each guarantee of docs/golden-format.md
("What compare catches") and each blind spot is checked where the doc
states it; the synthetic minibatch is redrawn with the calls of Sec. 6 (and
not with D-131's former listing); the per-episode Polyak count is checked
against the trace's own targets.  The ports that make these mistakes:
tests/test_torch_port.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.golden_common import catalogue_manifest, catalogue_trace
from vm3ac_ref import cli, golden
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.golden import export
from vm3ac_ref.golden.catalogue import CATALOGUE
from vm3ac_ref.run import default_env_factory, env_dims

DOC = Path(__file__).resolve().parents[1] / "docs" / "golden-format.md"
CATCH = 2.0  # D-231: deviation >= 2 tolerances: still beyond 1 after a passing port's own error
DTYPES = ("float64", "float32")
PER_STEP = [n for n, t in CATALOGUE.items() if dict(t.sets).get("target_update") != "per_episode"]
WITH_LOG_PI = [n for n, t in CATALOGUE.items() if t.algo != "maddpg"]


def _variant(name: str, dtype: str, steps: int = 1, env: str | None = None, **sets):
    """Catalogue entry ``name`` (update mode) with ``sets`` changed: the setting of a blind spot."""
    t = CATALOGUE[name]
    config = resolve_config(env or t.env, t.algo, dict(t.sets) | {"dtype": dtype} | sets)
    e = default_env_factory(config)
    dims = env_dims(e)
    e.close()
    return golden.export_update_trace(config, dims, steps)


def _usage(dev: np.ndarray, r: np.ndarray, tol) -> float:
    """The largest deviation over tolerance (atol + rtol |r|) of a tensor."""
    rtol, atol = tol
    return float((np.abs(dev) / (atol + rtol * np.abs(r.astype(np.float64)))).max())


def _tol(trace, name: str, n_polyak=None):
    """The default tolerance of tensor ``name`` of ``trace`` (its scales from the trace's meta)."""
    kind, _ = trace.tensor_kinds[name]
    dtype = str(trace.tensors[name].dtype)
    return golden.tolerance_for(kind, dtype, None, name, golden.Scales.of(trace.meta), n_polyak)


def polyak_before_adam_margin(trace) -> float:
    """Averaging before Adam moves update 0's target by tau (P_before - P_after), per element."""
    cfg, layout = trace.meta["config"]["algo"], trace.meta["layout"]
    source = {e["name"]: buf for buf in ("actor", "critic") for e in layout[buf]}
    worst = 0.0
    for e in layout["target"]:
        n, buf = e["name"], source[e["name"]]
        step = (
            trace.tensors[f"update/0/after/{buf}/{n}"].astype(np.float64)
            - trace.tensors[f"update/0/before/{buf}/{n}"]
        )
        name = f"update/0/after/target/{n}"
        worst = max(worst, _usage(cfg["tau"] * step, trace.tensors[name], _tol(trace, name)))
    return worst


def shortcut_margin(trace, k: int = 0) -> float:
    """log(1 - a^2 + 1e-6) - log(1 - a^2) = log1p(1e-6 / (1 - a^2)), summed over A, at u."""
    a = np.tanh(trace.tensors[f"update/{k}/actor/u"].astype(np.float64))
    dev = np.log1p(1e-6 / (1.0 - a * a)).sum(-1)
    name = f"update/{k}/actor/log_pi"
    return _usage(dev, trace.tensors[name], _tol(trace, name))


def reg_on_mu_margin(trace) -> float:
    """policy_reg mean_{b,d} (tanh(pre)^2 - pre^2) per agent: loss/actor of update 0."""
    pre = trace.tensors["update/0/actor/pre"].astype(np.float64)
    dev = trace.meta["config"]["algo"]["policy_reg"] * (np.tanh(pre) ** 2 - pre**2).mean((1, 2))
    name = "update/0/loss/actor"
    return _usage(dev, trace.tensors[name], _tol(trace, name))


# ------------------------------------------------------------ the catalogue
def test_every_entry_is_an_export_command():
    """Each entry's arguments parse as `vm3ac golden export` and resolve a configuration."""
    parser = cli.build_parser()
    for name, t in CATALOGUE.items():
        args = parser.parse_args(["golden", "export", "--out", "x", "--dtype", "float32",
                                  *t.argv()])  # fmt: skip
        assert (args.env, args.algo, args.mode) == (t.env, t.algo, t.mode), name
        assert (args.steps if t.mode == "update" else args.env_steps) == t.steps
        resolve_config(t.env, t.algo, dict(t.sets))


@pytest.mark.parametrize("name, dtype", [("vm3ac", "float32"), ("maddpg-train-episode", "float64")])
def test_the_cli_writes_the_catalogue_trace_byte_for_byte(tmp_path, name, dtype):
    """D-135, D-235: the documented command and export_catalogue write the same bytes."""
    argv = ["golden", "export", "--out", str(tmp_path / "cli"), "--dtype", dtype]
    assert cli.main([*argv, *CATALOGUE[name].argv()]) == golden.EXIT_OK
    golden.write_trace(export.export_catalogue(name, dtype), tmp_path / "py")
    for suffix in (".npz", ".json"):
        assert (tmp_path / f"cli{suffix}").read_bytes() == (tmp_path / f"py{suffix}").read_bytes()


def test_the_catalogue_refuses_unknown_names_and_dtypes():
    with pytest.raises(ValueError, match="no trace 'nope'"):
        export.export_catalogue("nope", "float64")
    with pytest.raises(ValueError, match="dtype 'float16'"):
        export.export_catalogue("vm3ac", "float16")


def test_the_document_lists_every_catalogue_trace_and_rule():
    """docs/golden-format.md Sec. 9 gives each entry's arguments; Sec. 8 its classes, verdicts."""
    doc = DOC.read_text(encoding="utf-8")
    for name, t in CATALOGUE.items():
        assert f"| `{name}` | `{' '.join(t.argv())}` |" in doc, name
    for classes in golden.TOLERANCES.values():
        for cls in classes:
            assert all(f"`{g}`" in doc or g == "*" for g in cls.globs), cls.name
    for needle in ("`ERROR`", "STRUCTURE ERROR: <message>", "r the reference's value",
                   "the first that matches wins", "G_tau(n)"):  # fmt: skip
        assert needle in doc, needle


# ---------------------------------------------------- guarantees (Sec. 8)
@pytest.mark.parametrize("name", PER_STEP)
def test_polyak_before_adam_is_caught_at_the_presets(name):
    """tau lr = 1.5e-6 against the target bound at n = 1: >= 2 tolerances in both dtypes."""
    assert polyak_before_adam_margin(catalogue_trace(name, "float32")) >= CATCH
    assert polyak_before_adam_margin(catalogue_trace(name, "float64")) >= 1e6


def test_polyak_before_adam_is_a_float32_blind_spot_at_small_tau_lr():
    """tau = 0.001, lr = 1e-4: tau lr = 1e-7 is below one float32 tolerance (it passes)."""
    slow = {"tau": "0.001", "lr": "1e-4"}
    assert polyak_before_adam_margin(_variant("vm3ac", "float32", **slow)) < 1.0
    assert polyak_before_adam_margin(_variant("vm3ac", "float64", **slow)) >= CATCH


@pytest.mark.parametrize("name", WITH_LOG_PI)
def test_the_shortcut_is_caught_in_float64_everywhere(name):
    assert shortcut_margin(catalogue_trace(name, "float64")) >= 8e3


def test_the_shortcut_in_float32_is_caught_only_where_tanh_saturates():
    """The doc's float32 row: vm3ac-saturated >= 100, vm3ac-train-episode >= 10 (its cn3
    observations at one hidden layer give large |u|); the other VM3-AC and MAVEN traces < 2
    (not guaranteed), the quick-start ones < 1 (it passes), pp2 with B = 2 too."""
    margins = {n: shortcut_margin(catalogue_trace(n, "float32")) for n in WITH_LOG_PI}
    assert margins.pop("vm3ac-saturated") >= 100 and margins.pop("vm3ac-train-episode") >= 10
    assert max(margins.values()) < CATCH, margins
    assert all(margins[n] < 1.0 for n in ("vm3ac", "vm3ac-nce", "i-sac", "vm3ac-train")), margins
    pp2 = shortcut_margin(_variant("vm3ac", "float32", env="pp2", batch_size="2"))
    assert pp2 < 1.0


@pytest.mark.parametrize("dtype", DTYPES)
def test_the_maddpg_regulariser_is_checked_iff_policy_reg_is_positive(dtype):
    """reg-on-mu deviates by policy_reg mean(tanh(pre)^2 - pre^2): caught at 0.3, nothing at 0."""
    assert reg_on_mu_margin(catalogue_trace("maddpg", dtype)) >= 1e3
    assert reg_on_mu_margin(catalogue_trace("maddpg-train-episode", dtype)) >= CATCH
    assert reg_on_mu_margin(_variant("maddpg", dtype, policy_reg="0")) == 0.0


@pytest.mark.parametrize("name", ["vm3ac", "maddpg", "maven"])
def test_at_update_0_the_target_is_the_online_net(name):
    """The blind spot of K = 1: before/target equals its online tensor bitwise at update 0."""
    trace = catalogue_trace(name, "float64")
    layout = trace.meta["layout"]
    source = {e["name"]: buf for buf in ("actor", "critic") for e in layout[buf]}
    for e in layout["target"]:
        n = e["name"]
        np.testing.assert_array_equal(
            trace.tensors[f"update/0/before/target/{n}"],
            trace.tensors[f"update/0/before/{source[n]}/{n}"],
        )
        assert not np.array_equal(
            trace.tensors[f"update/1/before/target/{n}"],
            trace.tensors[f"update/1/before/{source[n]}/{n}"],
        )


# ------------------------------------------------------ the doc's statements
def test_synthetic_batches_are_drawn_by_sec_6s_calls():
    """Sec. 6 (and D-131): x, obs, actions, rewards, x_next, obs_next, terminated, in that order.

    Redrawn here with numpy calls written from the doc; the order D-131
    listed before (rewards before actions) does not reproduce the trace.
    """
    trace = catalogue_trace("vm3ac", "float64")
    B, (N, O, A, X) = 8, (trace.meta["dims"][k] for k in ("n_agents", "obs_dim", "act_dim",
                                                          "x_dim"))  # fmt: skip
    g = np.random.default_rng(np.random.SeedSequence(0, spawn_key=(100,)))
    drawn = {"x": g.standard_normal((B, X)), "obs": g.standard_normal((N, B, O)),
             "actions": g.uniform(-1, 1, (N, B, A)), "rewards": g.standard_normal((N, B)),
             "x_next": g.standard_normal((B, X)), "obs_next": g.standard_normal((N, B, O)),
             "terminated": (g.random(B) < 0.25).astype(np.float64)}  # fmt: skip
    for field, value in drawn.items():
        np.testing.assert_array_equal(trace.tensors[f"update/0/batch/{field}"], value)
    g = np.random.default_rng(np.random.SeedSequence(0, spawn_key=(100,)))
    g.standard_normal((B, X)), g.standard_normal((N, B, O))
    rewards_first = g.standard_normal((N, B))
    assert not np.array_equal(trace.tensors["update/0/batch/rewards"], rewards_first)


@pytest.mark.parametrize("name", ["vm3ac", "maddpg", "maven"])
def test_before_target_precedes_the_adam_state(name):
    """Sec. 4 (and Sec. 10, 11): before/actor, critic, [latent], target, then the Adam state."""
    trace = catalogue_trace(name, "float64")
    groups = []
    for n in trace.tensors:
        if n.startswith("update/0/before/"):
            group = "/".join(n.split("/")[2:4])
            if group not in groups:
                groups.append(group)
    bufs = [f"before/{b}" for b in trace.meta["layout"] if b != "target"]
    expected = [*bufs, "before/target", "before/adam_m", "before/adam_v", "before/adam_t"]
    assert groups == expected


def test_per_episode_polyak_counts_follow_the_trace():
    """target_averages: the count grows by one exactly where before/target differs from the
    previous update's after/target (Sec. 4 "Episode ends"), and starts at 0."""
    trace = catalogue_trace("vm3ac-train-episode", "float32")
    counts = golden.target_averages(catalogue_manifest("vm3ac-train-episode", "float32"),
                                    trace.tensors)  # fmt: skip
    assert counts[0] == 0 and max(counts.values()) == 2
    name = "before/target/v/W0"
    for u in range(trace.meta["steps"] - 1):
        moved = not np.array_equal(
            trace.tensors[f"update/{u + 1}/{name}"],
            trace.tensors[f"update/{u}/after/target/v/W0"],
        )
        assert counts[u + 1] - counts[u] == int(moved), u
    assert golden.target_averages(catalogue_manifest("vm3ac", "float64"), {}) is None


def test_per_episode_polyak_counts_by_hand():
    """A hand-made train trace: episode ends at t = 4, 9, 14; updates at env steps 6, 8, 10, 12,
    15, 16.  The end at 4 precedes every update (no average); the one at 9 averages between the
    updates at 10 and 12 (t + 1 = 10 is not before 10), the one at 14 between 15 and 16."""
    steps, ends = [6, 8, 10, 12, 15, 16], {4, 9, 14}
    tensors = [{"name": f"env/{t}/terminated", "step": t} for t in range(17)]
    tensors += [{"name": f"update/{k}/replay/env_step", "step": k} for k in range(len(steps))]
    arrays = {f"env/{t}/terminated": np.float64(t in ends) for t in range(17)}
    arrays |= {f"env/{t}/truncated": np.int64(0) for t in range(17)}
    arrays |= {f"update/{k}/replay/env_step": np.int64(e) for k, e in enumerate(steps)}
    man = {"mode": "train", "config": {"algo": {"target_update": "per_episode"}}}
    counts = golden.target_averages(man | {"tensors": tensors}, arrays)
    assert counts == {0: 0, 1: 0, 2: 0, 3: 1, 4: 1, 5: 2}
    update_mode = man | {"mode": "update", "tensors": tensors[17:]}
    assert golden.target_averages(update_mode, arrays) == dict.fromkeys(range(6), 0)
