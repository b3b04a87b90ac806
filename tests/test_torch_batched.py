"""Conformance of the agents-batched PyTorch step (benchmarks/torch_batched.py) with the reference.

``BatchedVM3AC`` is the example port's update with its loops over agents
and pairs vectorised (stacked networks, ``torch.bmm``, autograd,
``torch.optim.Adam``); it reads only the reference's inputs from a trace and
writes every tensor of the format.  Evidence: ``golden.compare_traces``
passes in float64 (also at a tolerance a hundred times tighter) and in
float32 at the documented tolerances (D-189), with each timed Adam variant
and on the switches the step has (I-SAC's inputs, dim(z) = 0, the ``nce``
estimator with the min critic and per-episode targets); the port's three
injectable mistakes fail, named at the first tensor they change; the torch
side imports nothing of ``vm3ac_ref``.

torch is optional (the package never imports it): skipped where it is missing.
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from vm3ac_ref import golden  # noqa: E402
from vm3ac_ref.algorithms import resolve_config  # noqa: E402
from vm3ac_ref.batch import Dims  # noqa: E402

BATCHED_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "torch_batched.py"
DIMS = Dims(n_agents=3, obs_dim=5, act_dim=2, x_dim=7)
SMALL = {"hidden": "16,16", "batch_size": 8}
K = 2  # chained update steps per trace
TIGHTER = 100.0  # float64 must also pass at TOLERANCES / 100 (measured use <= 1e-4 of them)
DRIVER = {"reference_stepper", "check_variants", "main"}  # may import vm3ac_ref (the benchmark)
SWITCHES = {
    "i-sac": ("i-sac", {}),
    "vm3ac-z0": ("vm3ac-z0", {}),
    "nce-min-episode": (
        "vm3ac",
        {"entropy_estimator": "nce", "n_latent_samples": 3, "actor_q": "min"}
        | {"target_update": "per_episode"},
    ),
}


def _load():
    spec = importlib.util.spec_from_file_location("torch_batched", BATCHED_PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


tb = _load()
ADAM = {
    "foreach=False": {"foreach": False},
    "foreach=True": {"foreach": True},
    "fused=True": {"fused": True},
}


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """One thread, as the benchmark: torch's OpenMP waits on every op when a core is busy."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _reference(path, algo="vm3ac", steps=K, **over):
    config = resolve_config("cn3", algo, SMALL | over)
    golden.write_trace(golden.export_update_trace(config, DIMS, steps), path)
    return path


@pytest.fixture(scope="module", params=["float64", "float32"])
def ref(request, tmp_path_factory):
    dtype = request.param
    return _reference(tmp_path_factory.mktemp(dtype) / "ref", dtype=dtype)


def _compare(ref, bugs=(), **adam):
    return golden.compare_traces(ref, tb.candidate_trace(ref, bugs, **adam))


@pytest.mark.parametrize("variant", sorted(ADAM))
def test_batched_step_matches_the_reference(ref, variant):
    if "fused" in ADAM[variant] and (why := tb.fused_adam_available()) is not None:
        pytest.skip(f"this torch build has no fused CPU Adam: {why}")
    cmp = _compare(ref, **ADAM[variant])
    assert cmp.exit_status == golden.EXIT_OK, golden.format_report(cmp)
    assert len(cmp.checks) == len(golden.read_manifest(ref)["tensors"])
    if cmp.checks[0].dtype == "float64":
        assert max(c.usage for c in cmp.checks) * TIGHTER <= 1.0


@pytest.mark.parametrize("case", sorted(SWITCHES))
def test_batched_step_matches_on_every_switch_in_float64(tmp_path, case):
    algo, over = SWITCHES[case]
    cmp = _compare(_reference(tmp_path / "ref", algo, **over))
    assert cmp.exit_status == golden.EXIT_OK, golden.format_report(cmp)
    assert max(c.usage for c in cmp.checks) * TIGHTER <= 1.0


def test_missing_stop_gradient_fails_at_the_first_actor_gradient(ref):
    """Term (a) carrying gradient: every value before the gradients and the critics' still match."""
    cmp = _compare(ref, ["missing-stop-grad"])
    assert cmp.exit_status == golden.EXIT_MISMATCH
    assert cmp.first.name == "update/0/grad/actor/policy/W0"
    step0 = [c for c in cmp.checks if c.step == 0]
    first_grad = next(i for i, c in enumerate(step0) if c.kind.startswith("grad/"))
    assert all(c.ok for c in step0[:first_grad])
    assert all(c.ok for c in step0 if c.kind.startswith("grad/critic/"))


def test_log_shortcut_fails_at_log_pi(ref, tmp_path):
    """log(1 - a^2 + 1e-6): heads, u and actions match; log pi is the first to differ (D-189).

    In float32 the shortcut is caught only where some |a| is near 1 (D-231): there the
    reference's policies are widened (log-std in [0, 1]) as the catalogue's vm3ac-saturated.
    """
    if golden.read_manifest(ref)["config"]["algo"]["dtype"] == "float32":
        ref = _reference(tmp_path / "wide", dtype="float32", log_std_min=0.0, log_std_max=1.0)
    cmp = _compare(ref, ["log-shortcut"])
    assert cmp.first.name == "update/0/actor/log_pi"
    step0 = {c.kind: c for c in cmp.checks if c.step == 0}
    assert all(step0[k].ok for k in ("actor/mu", "actor/log_std", "actor/u", "actor/actions"))


def test_polyak_before_adam_fails_at_the_first_target_in_float32(tmp_path):
    """One float32 step: only the target differs, by tau times an Adam step (D-189)."""
    one = _reference(tmp_path / "one", steps=1, dtype="float32")
    cmp = _compare(one, ["polyak-before-adam"])
    assert cmp.exit_status == golden.EXIT_MISMATCH
    assert cmp.first.name == "update/0/after/target/v/W0"
    assert all(c.ok for c in cmp.checks if "/after/target/" not in c.name)


def test_unknown_bug_is_refused(ref):
    manifest, arrays = tb.read_trace(ref)
    with pytest.raises(ValueError, match="unknown bug"):
        tb.BatchedVM3AC(manifest, arrays, bugs=["typo"])


def test_only_the_benchmark_driver_imports_the_reference():
    """The torch implementation is independent: ``vm3ac_ref`` is imported in DRIVER only."""
    tree = ast.parse(BATCHED_PATH.read_text(encoding="utf-8"))
    owners = {}
    for fn in ast.walk(tree):
        if isinstance(fn, ast.FunctionDef):
            for node in ast.walk(fn):
                owners[id(node)] = fn.name
    found = []
    for node in ast.walk(tree):
        names = [node.module or ""] if isinstance(node, ast.ImportFrom) else []
        names += [a.name for a in node.names] if isinstance(node, ast.Import) else []
        if any(n.split(".")[0] == "vm3ac_ref" for n in names):
            found.append(owners.get(id(node), "<module>"))
    assert found and set(found) <= DRIVER, found


def test_the_benchmark_refuses_a_variant_that_fails(ref, monkeypatch, capsys):
    """check_variants passes the correct step and gates the timings on a mistake (log pi off)."""
    assert set(tb.check_variants(ref, {"torch": {"foreach": False}})) == {"torch"}
    assert capsys.readouterr().out.startswith("PASS: torch")
    monkeypatch.setattr(tb, "HALF_LOG_2PI", tb.HALF_LOG_2PI + 1e-3)
    assert tb.check_variants(ref, {"torch": {"foreach": False}}) is None
    out = capsys.readouterr().out
    assert out.startswith("FAIL: torch") and "FIRST TENSOR BEYOND TOLERANCE" in out
