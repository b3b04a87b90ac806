"""Conformance of the PyTorch ports (examples/torch_port/) with the catalogue (D-231, D-235).

The ports are independent implementations (autograd, ``torch.optim.Adam``,
loops over agents and ordered pairs) written from the paper and
docs/golden-format.md; they read only the reference's inputs and write
their own traces.  Evidence: with the target's Polyak average written as
``target + tau (v - target)`` (``torch.lerp`` for MADDPG) they pass every
catalogue trace in both dtypes (float64 update traces also at a tolerance a
hundred times tighter), while the former constant target tolerance fails
the longest VM3-AC trace; each injectable mistake of Sec. 8's table is named
at the first tensor it changes with at least the margin the doc states, and
passes where the doc says it is blind.

torch is optional (the package never imports it): this module is skipped
where torch is missing; CI installs the CPU build so it runs there.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from tests.golden_common import catalogue_manifest, catalogue_trace  # noqa: E402
from tests.test_golden_catalogue import CATCH, _variant  # noqa: E402
from vm3ac_ref import golden  # noqa: E402
from vm3ac_ref.golden.catalogue import CATALOGUE  # noqa: E402

PORT_PATH = Path(__file__).resolve().parents[1] / "examples" / "torch_port" / "port.py"
TIGHTER = 100.0  # float64 update traces must also pass at TOLERANCES / 100 (measured <= 1e-3)
U = 2.0**-24
OLD_TARGET = (16 * U, 4 * U)  # format 1.2's constant float32 target tolerance (D-189)
LONGEST = ("vm3ac-train", "float32")  # tested on its own below (with the former constant)


def _load_port():
    spec = importlib.util.spec_from_file_location("torch_port", PORT_PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


port = _load_port()


@pytest.fixture(scope="module", autouse=True)
def _release_the_catalogue():
    """The catalogue's traces are shared with tests/test_golden_catalogue.py; freed after this."""
    yield
    catalogue_trace.cache_clear()
    catalogue_manifest.cache_clear()


def _polyak_form(name: str) -> str:
    """The PyTorch idiom, not the doc's expression: lerp for MADDPG, rearranged for the others."""
    return "lerp" if CATALOGUE[name].algo == "maddpg" else "rearranged"


def _select(name: str):
    """A port of the update alone is compared on the updates of a train-mode trace."""
    return ["update/*"] if CATALOGUE[name].mode == "train" else None


def _port(name, dtype, bugs=(), steps=None, polyak=None, trace=None, **kw):
    """``(reference, candidate tensors)``: the port run on ``steps`` updates (all by default)."""
    if trace is None:
        trace, man = catalogue_trace(name, dtype), catalogue_manifest(name, dtype)
    else:
        man = json.loads(json.dumps(golden.manifest_of(trace)))  # as the .json holds it
    p = port.port_class(man)(man, trace.tensors, bugs, polyak=polyak or _polyak_form(name), **kw)
    cand = {}
    for prefix in p.prefixes[:steps]:
        cand |= p.step(prefix)
    return trace, cand


CASES = [(n, d) for n in CATALOGUE for d in ("float64", "float32") if (n, d) != LONGEST]


@pytest.mark.parametrize("name, dtype", CASES)
def test_the_ports_pass_every_catalogue_trace(name, dtype):
    """The rearranged average (lerp for MADDPG), every update of the trace, both dtypes."""
    trace, cand = _port(name, dtype)
    cmp = golden.compare_traces(trace, cand, select=_select(name))
    assert cmp.exit_status == golden.EXIT_OK, golden.format_report(cmp)
    n_updates = sum(n.startswith("update/") for n in trace.tensors)
    assert len(cmp.checks) == n_updates
    if dtype == "float64" and CATALOGUE[name].mode == "update":
        assert max(c.usage for c in cmp.checks) * TIGHTER <= 1.0


def test_the_longest_trace_passes_the_bound_and_fails_the_former_constant():
    """vm3ac-train in float32 (251 updates): the issue-23 failure, then its fix.

    The rearranged average passes at the target bound (D-230); at the former
    constant (16 U, 4 U) a target tensor fails, late in the trace (the
    roundings accumulate over ~1 / tau updates), while nothing else does.
    """
    name, dtype = LONGEST
    trace, cand = _port(name, dtype)
    cmp = golden.compare_traces(trace, cand, select=["update/*"])
    assert cmp.exit_status == golden.EXIT_OK, golden.format_report(cmp)
    old = {"*before/target/*": OLD_TARGET, "*after/target/*": OLD_TARGET}
    cmp = golden.compare_traces(trace, cand, old, select=["update/*"])
    assert cmp.exit_status == golden.EXIT_MISMATCH
    assert "/target/" in cmp.first.name and cmp.first.step >= 50, cmp.first.name
    assert all(c.ok for c in cmp.checks if "/target/" not in c.name)


def test_the_three_polyak_forms_pass_and_differ_in_float32():
    """literal, rearranged and lerp: three different float32 targets, each within the bound."""
    targets = []
    for form in ("literal", "rearranged", "lerp"):
        trace, cand = _port("vm3ac", "float32", polyak=form)
        assert golden.compare_traces(trace, cand).exit_status == golden.EXIT_OK, form
        targets.append(cand["update/2/after/target/v/W0"])
    assert not (targets[0] == targets[1]).all() and not (targets[1] == targets[2]).all()


# (catalogue trace, mistake, first tensor it changes, margin >= in float64, in float32)
CAUGHT = [
    ("vm3ac", "missing-stop-grad", "update/0/grad/actor/policy/W0", 1e8, 100),
    ("vm3ac", "log-shortcut", "update/0/actor/log_pi", 1e5, None),
    ("vm3ac-saturated", "log-shortcut", "update/0/actor/log_pi", 1e6, 100),
    ("vm3ac-train-episode", "log-shortcut", "update/0/actor/log_pi", 1e4, 10),
    ("vm3ac", "polyak-before-adam", "update/0/after/target/v/W0", 1e6, 3),
    ("vm3ac", "online-target", "update/1/critic/v_bar_next", 1e8, 1e3),
    ("maddpg", "reg-on-mu", "update/0/loss/actor", 1e8, 1e3),
    ("maddpg", "online-target", "update/1/target/actions_next", 1e8, 1e3),
    ("maddpg", "polyak-before-adam", "update/0/after/target/policy/W0", 1e5, 3),
    ("maven", "log-shortcut", "update/0/actor/log_pi", 1e4, None),
    ("maven", "online-target", "update/1/critic/v_bar_next", 1e8, 1e3),
    ("maven", "polyak-before-adam", "update/0/after/target/v/W0", 1e6, 3),
]


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("name, bug, first, margin64, margin32", CAUGHT)
def test_each_mistake_is_named_at_its_first_tensor_with_its_margin(
    name, bug, first, margin64, margin32, dtype
):
    """Sec. 8's table: the first tensor beyond tolerance, by the margin the doc states.

    Where the doc says float32 does not catch a mistake (``None``), the
    port with it passes those updates.
    """
    trace, cand = _port(name, dtype, [bug], steps=2)
    cmp = golden.compare_traces(trace, cand, select=["update/0/*", "update/1/*"])
    margin = margin64 if dtype == "float64" else margin32
    if margin is None:
        assert cmp.exit_status == golden.EXIT_OK, golden.format_report(cmp)
        return
    assert cmp.exit_status == golden.EXIT_MISMATCH and cmp.first.name == first
    assert cmp.first.usage >= max(margin, CATCH)


def test_missing_stop_gradient_changes_the_actor_gradients_only():
    """Term (a) carrying gradient: every value before the gradients matches; the critics' too."""
    trace, cand = _port("vm3ac", "float64", ["missing-stop-grad"], steps=1)
    step0 = golden.compare_traces(trace, cand, select=["update/0/*"]).checks
    first_grad = next(i for i, c in enumerate(step0) if c.kind.startswith("grad/"))
    assert all(c.ok for c in step0[:first_grad])
    assert all(not c.ok for c in step0 if c.kind.startswith(("grad/actor/policy/W",
                                                             "grad/actor/qxi/W")))  # fmt: skip
    assert all(c.ok for c in step0 if c.kind.startswith("grad/critic/"))


BLIND = [
    # (entry, mistake, dtype, settings changed, updates): Sec. 8's blind spots
    ("vm3ac", "polyak-before-adam", "float32", {"tau": "0.001", "lr": "1e-4"}, 1),
    ("vm3ac", "online-target", "float64", {}, 1),
    ("maddpg", "online-target", "float64", {}, 1),
    ("maddpg", "reg-on-mu", "float64", {"policy_reg": "0"}, 2),
]


@pytest.mark.parametrize("name, bug, dtype, sets, steps", BLIND)
def test_the_blind_spots_pass(name, bug, dtype, sets, steps):
    """Polyak before Adam at tau lr = 1e-7 in float32; the wrong target net at K = 1 (target =
    online at update 0); the regulariser on mu at policy_reg = 0: each passes, as stated."""
    ref = _variant(name, dtype, steps=steps, **sets)
    trace, cand = _port(name, dtype, [bug], trace=ref)
    cmp = golden.compare_traces(trace, cand)
    assert cmp.exit_status == golden.EXIT_OK, golden.format_report(cmp)


def test_the_ports_log_determinant_is_exact_where_tanh_saturates():
    """log(1 - tanh(u)^2) against numpy's logaddexp form at |u| > 10, where torch's softplus
    (threshold 20) would drop log1p(exp(-2|u|)): 1.4e-9, 45x the float64 tolerance (D-238)."""
    import numpy as np

    baselines = importlib.import_module("baselines")  # port.py put its directory on sys.path
    u = np.array([-30.0, -12.0, -10.5, -3.0, 0.0, 4.0, 10.5, 12.0])
    exact = 2.0 * (np.log(2.0) - u - np.logaddexp(0.0, -2.0 * u))
    for f in (port.log1m_tanh_sq, baselines.log1m_tanh_sq):
        np.testing.assert_array_equal(f(torch.from_numpy(u), False).numpy(), exact)


def test_log_pi_needs_its_own_class(tmp_path):
    """The cn3 training data of one hidden layer: log pi near 0 with terms near 5 (D-236).

    The rearranged port uses under half of the log-pi class at update 0 and
    nearly all (here > 0.8) of the former value rule (16 U, 12 U A), which
    an independent port's rounding can exceed (ours did by 0.7%, at warm-up 10).
    """
    from vm3ac_ref.algorithms import resolve_config

    t = CATALOGUE["vm3ac-train-episode"]
    config = resolve_config(t.env, t.algo, dict(t.sets) | {"dtype": "float32", "warmup_steps": 10})
    ref, _ = golden.export_training_trace(config, 11)
    trace, cand = _port("vm3ac-train-episode", "float32", trace=ref)
    select = ["update/0/actor/log_pi"]
    new = golden.compare_traces(trace, cand, select=select).checks[0]
    old = golden.compare_traces(trace, cand, {"actor/log_pi": (16 * U, 12 * U * 2)}, select)
    assert new.usage < 0.5 and old.checks[0].usage > 0.8, (new.usage, old.checks[0].usage)


def test_reloading_every_step_matches():
    trace, cand = _port("vm3ac", "float64", reload=True)
    assert golden.compare_traces(trace, cand).exit_status == golden.EXIT_OK


def test_the_port_command_writes_a_candidate(tmp_path):
    """`python examples/torch_port/port.py REF --out CAND --polyak lerp` through main()."""
    golden.write_trace(catalogue_trace("maven", "float32"), tmp_path / "ref")
    assert port.main([str(tmp_path / "ref"), "--out", str(tmp_path / "cand"), "--polyak",
                      "lerp"]) == 0  # fmt: skip
    cmp = golden.compare_traces(tmp_path / "ref", tmp_path / "cand")
    assert cmp.exit_status == golden.EXIT_OK


def test_unknown_bugs_and_polyak_forms_are_refused():
    man, arrays = catalogue_manifest("vm3ac", "float64"), catalogue_trace("vm3ac", "float64")
    with pytest.raises(ValueError, match="unknown bug"):
        port.Port(man, arrays.tensors, bugs=["typo"])
    with pytest.raises(ValueError, match="unknown bug"):
        port.port_class(catalogue_manifest("maddpg", "float64"))(
            catalogue_manifest("maddpg", "float64"), {}, bugs=["log-shortcut"]
        )
    with pytest.raises(ValueError, match="unknown Polyak form"):
        port.Port(man, arrays.tensors, polyak="average")
