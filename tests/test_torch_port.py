"""Conformance of the PyTorch port (examples/torch_port/port.py) with the reference's traces.

The port is an independent implementation (autograd, ``torch.optim.Adam``,
loops over ordered pairs) written from the paper and docs/golden-format.md;
it reads only the reference's inputs and writes its own trace.  Evidence:
``golden.compare_traces`` passes in float64 at the default tolerance and at
one a hundred times tighter, and in float32 at the documented one (D-189);
the port's injectable mistakes are named at the first tensor they change
(in float32 too), and every tensor the mistake cannot reach still matches.

torch is optional (the package never imports it): this module is skipped
where torch is missing; CI installs the CPU build so it runs there.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from vm3ac_ref import golden  # noqa: E402
from vm3ac_ref.algorithms import resolve_config  # noqa: E402
from vm3ac_ref.batch import Dims  # noqa: E402

PORT_PATH = Path(__file__).resolve().parents[1] / "examples" / "torch_port" / "port.py"
DIMS = Dims(n_agents=3, obs_dim=5, act_dim=2, x_dim=7)
SMALL = {"hidden": "16,16", "batch_size": 8}
K = 2
TIGHTER = 100.0  # float64 must also pass at TOLERANCES / 100 (measured use <= 3e-3 of them)
CONFIGS = {
    "vm3ac": ("vm3ac", {}),
    "i-sac": ("i-sac", {}),
    "vm3ac-z0": ("vm3ac-z0", {}),
    "nce-min-bound-episode": (
        "vm3ac",
        {"entropy_estimator": "nce", "n_latent_samples": 3, "actor_q": "min"}
        | {"mi_coef": "bound", "target_update": "per_episode"},
    ),
}


def _load_port():
    spec = importlib.util.spec_from_file_location("torch_port", PORT_PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


port = _load_port()


def _reference(tmp_path, algo="vm3ac", **over):
    config = resolve_config("cn3", algo, SMALL | over)
    golden.write_trace(golden.export_update_trace(config, DIMS, K), tmp_path / "ref")
    return tmp_path / "ref"


@pytest.fixture(scope="module")
def ref64(tmp_path_factory):
    return _reference(tmp_path_factory.mktemp("ref64"))


def _compare(ref, tmp_path, name="cand", **port_kw):
    cand = port.run_port(ref, tmp_path / name, **port_kw)
    return golden.compare_traces(ref, cand)


@pytest.mark.parametrize("case", sorted(CONFIGS))
def test_port_matches_in_float64(tmp_path, case):
    algo, over = CONFIGS[case]
    ref = _reference(tmp_path, algo, **over)
    cmp = _compare(ref, tmp_path)
    assert cmp.exit_status == golden.EXIT_OK, golden.format_report(cmp)
    assert max(c.usage for c in cmp.checks) * TIGHTER <= 1.0


def test_port_matches_in_float32_at_the_documented_tolerance(tmp_path):
    ref = _reference(tmp_path, dtype="float32")
    cmp = _compare(ref, tmp_path)
    assert cmp.exit_status == golden.EXIT_OK, golden.format_report(cmp)
    assert {c.dtype for c in cmp.checks} == {"float32", "int64"}


def test_port_reloading_every_step_matches(tmp_path, ref64):
    assert _compare(ref64, tmp_path, reload=True).exit_status == golden.EXIT_OK


def test_port_of_the_update_matches_a_training_run_trace(tmp_path):
    """A training-run trace checked on its update steps only (``select``)."""
    sets = SMALL | {"warmup_steps": 10, "buffer_size": 50}
    config = resolve_config("cn3", "vm3ac", sets)
    trace, _ = golden.export_training_trace(config, 13)
    golden.write_trace(trace, tmp_path / "run")
    cand = port.run_port(tmp_path / "run", tmp_path / "cand")
    cmp = golden.compare_traces(tmp_path / "run", cand, select=["update/*"])
    assert cmp.exit_status == golden.EXIT_OK, golden.format_report(cmp)
    assert len(cmp.checks) == sum(n.startswith("update/") for n in trace.tensors)


def test_missing_stop_gradient_is_named_at_the_first_actor_gradient(tmp_path, ref64):
    """Term (a) carrying gradient changes the actor's gradients, not a single value before them."""
    cmp = _compare(ref64, tmp_path, bugs=["missing-stop-grad"])
    assert cmp.exit_status == golden.EXIT_MISMATCH
    assert cmp.first.name == "update/0/grad/actor/policy/W0"
    step0 = [c for c in cmp.checks if c.step == 0]
    first_grad = next(i for i, c in enumerate(step0) if c.kind.startswith("grad/"))
    assert all(c.ok for c in step0[:first_grad])
    assert all(
        not c.ok for c in step0 if c.kind.startswith(("grad/actor/policy/W", "grad/actor/qxi/W"))
    )
    assert all(c.ok for c in step0 if c.kind.startswith("grad/critic/"))


def test_log_shortcut_is_named_at_log_pi(tmp_path, ref64):
    """log(1 - a^2 + 1e-6): heads, u and actions still match; log pi is the first to differ."""
    cmp = _compare(ref64, tmp_path, bugs=["log-shortcut"])
    assert cmp.first.name == "update/0/actor/log_pi"
    step0 = {c.kind: c for c in cmp.checks if c.step == 0}
    assert all(step0[k].ok for k in ("actor/mu", "actor/log_std", "actor/u", "actor/actions"))
    assert "FIRST TENSOR BEYOND TOLERANCE: update/0/actor/log_pi" in golden.format_report(cmp)


def test_float32_port_mistakes_fail_at_the_tightened_tolerance(tmp_path):
    """D-189: in float32 the log-det shortcut is named at log pi, and Polyak before Adam
    (one step) at the first target tensor; the correct float32 port passes (above)."""
    ref = _reference(tmp_path, dtype="float32")
    cmp = _compare(ref, tmp_path, "short", bugs=["log-shortcut"])
    assert cmp.exit_status == golden.EXIT_MISMATCH and cmp.first.name == "update/0/actor/log_pi"
    config = resolve_config("cn3", "vm3ac", SMALL | {"dtype": "float32"})
    golden.write_trace(golden.export_update_trace(config, DIMS, 1), tmp_path / "one")
    cand = port.run_port(tmp_path / "one", tmp_path / "polyak", bugs=["polyak-before-adam"])
    cmp = golden.compare_traces(tmp_path / "one", cand)
    assert cmp.exit_status == golden.EXIT_MISMATCH
    assert cmp.first.name == "update/0/after/target/v/W0"
    assert all(c.ok for c in cmp.checks if "/after/target/" not in c.name)


def test_unknown_bug_is_refused(ref64):
    manifest, arrays = port.read_reference(ref64)
    with pytest.raises(ValueError, match="unknown bug"):
        port.Port(manifest, arrays, bugs=["typo"])
