"""Tests of ``golden compare`` (vm3ac_ref.golden.compare; docs/golden-format.md Sec. 8).

Evidence: copies of a reference trace with known injected mistakes, the
failing element and its error computed by hand; for the float32
tolerances (D-189), candidates built here with the two mistakes a port
makes (Polyak before Adam with one step; the log-det shortcut evaluated in
float32 on the recorded u); candidate manifests edited by hand.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from tests.golden_common import DIMS, SMALL, K, copy_tensors, export
from vm3ac_ref import cli, golden


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    """A small float64 VM3-AC reference trace (path, trace, config)."""
    return export(tmp_path_factory.mktemp("golden"))


def test_identical_candidate_passes(ref):
    path, trace, _ = ref
    cmp = golden.compare_traces(path, copy_tensors(trace))
    assert cmp.exit_status == golden.EXIT_OK and cmp.first is None and not cmp.structure
    assert len(cmp.checks) == len(trace.tensors)


def test_sign_flip_in_one_gradient_is_named_with_its_worst_element(ref):
    """Negating grad/critic/q/W1 of step 1: first failure is that tensor, worst at argmax |r|."""
    path, trace, _ = ref
    cand = copy_tensors(trace)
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
    cand = copy_tensors(trace)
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
    rtol, atol = golden.tolerance_for("value/v", "float64")
    name = "update/0/value/v"
    r = trace.tensors[name]
    for factor, status in ((0.5, golden.EXIT_OK), (2.0, golden.EXIT_MISMATCH)):
        cand = copy_tensors(trace)
        cand[name] = r + factor * (atol + rtol * np.abs(r))
        assert golden.compare_traces(path, cand).exit_status == status
    cand = copy_tensors(trace)
    cand[name] = r * (1 + 1e-6)
    assert golden.compare_traces(path, cand, {"value/v": (1e-5, 0.0)}).exit_status == golden.EXIT_OK
    assert golden.compare_traces(path, cand, {"value/v_hat": (1e-5, 0.0)}).first.name == name
    assert golden.compare_traces(path, cand, {"float64": (1e-5, 0.0)}).exit_status == golden.EXIT_OK


def test_counters_compare_exactly_and_nan_fails(ref):
    path, trace, _ = ref
    cand = copy_tensors(trace)
    cand["update/1/after/adam_t/actor"] = np.int64(3)
    assert golden.compare_traces(path, cand).first.name == "update/1/after/adam_t/actor"
    cand = copy_tensors(trace)
    cand["update/1/loss/q"] = np.full_like(cand["update/1/loss/q"], np.nan)
    first = golden.compare_traces(path, cand).first
    assert first.name == "update/1/loss/q" and first.abs_err == np.inf


def test_structural_errors_are_named(ref):
    """Missing, extra, wrong shape and wrong dtype: each reported, exit status 2 (D-133)."""
    path, trace, _ = ref
    cand = copy_tensors(trace)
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
    cand = {k: v for k, v in copy_tensors(trace).items() if k.startswith("update/1/")}
    cmp = golden.compare_traces(path, cand, select=["update/1/*"])
    assert cmp.exit_status == golden.EXIT_OK and len(cmp.checks) == len(cand)


def test_corrupt_reference_is_refused(tmp_path, ref):
    path, trace, _ = ref
    bad = copy_tensors(trace)
    bad["update/0/value/v"] = bad["update/0/value/v"] + 1.0
    (tmp_path / "bad.npz").write_bytes(golden.npz_bytes(bad))
    shutil.copy(path.with_suffix(".json"), tmp_path / "bad.json")
    with pytest.raises(ValueError, match="update/0/value/v"):
        golden.compare_traces(tmp_path / "bad", copy_tensors(trace))


def test_cli_export_and_compare_exit_statuses(tmp_path, capsys):
    """main(): export writes both files; compare exits 0, 1 on a flipped gradient, 2 on misuse."""
    out = tmp_path / "cli"
    args = ["export", "--out", str(out), "--steps", "1", "--set", "hidden=8", "batch_size=4"]
    assert cli.main(["golden", *args]) == 0
    assert cli.main(["golden", "compare", str(out), str(out)]) == 0
    arrays = golden.read_arrays(out)
    arrays["update/0/grad/actor/policy/b0"] *= -1.0
    np.savez(tmp_path / "cand.npz", **arrays)
    assert cli.main(["golden", "compare", str(out), str(tmp_path / "cand")]) == golden.EXIT_MISMATCH
    assert "FIRST TENSOR BEYOND TOLERANCE: update/0/grad/actor/policy/b0" in capsys.readouterr().out
    assert (
        cli.main(["golden", "compare", str(out), str(out), "--tol", "float64=x"])
        == golden.EXIT_STRUCTURE
    )
    assert (
        cli.main(["golden", "export", "--out", str(out), "--mode", "train"])
        == golden.EXIT_STRUCTURE
    )


# ------------------------------------------- float32 tolerances (D-189, D-230)
OLD_FLOAT32 = {"float32": (1e-3, 1e-5)}  # the format-1.1 tolerance: about one Adam step


@pytest.fixture(scope="module")
def ref32(tmp_path_factory):
    """A float32 VM3-AC trace of one update (path, trace, config)."""
    return export(tmp_path_factory.mktemp("golden32"), steps=1, dtype="float32")


def test_polyak_before_adam_fails_in_float32_with_one_step(ref32):
    """V_bar averaged with the V *before* Adam: after/target differs by tau times an Adam step.

    The candidate is the reference with ``after/target`` replaced by the
    Polyak average of the ``before`` tensors, computed in float32 as a port
    would; every other tensor is the reference's.  The old tolerance
    (1e-3, 1e-5) let it pass; the target bound at n = 1 does not (D-230).
    """
    path, trace, config = ref32
    tau = np.float32(config.algo.tau)
    cand = copy_tensors(trace)
    for e in trace.meta["layout"]["target"]:
        n = e["name"]
        v, target = (
            trace.tensors[f"update/0/before/critic/{n}"],
            trace.tensors[f"update/0/before/target/{n}"],
        )
        cand[f"update/0/after/target/{n}"] = tau * v + (np.float32(1) - tau) * target
    cmp = golden.compare_traces(path, cand)
    assert cmp.exit_status == golden.EXIT_MISMATCH
    assert cmp.first.name.startswith("update/0/after/target/v/")
    assert all(c.ok for c in cmp.checks if "/after/target/" not in c.name)
    assert golden.compare_traces(path, cand, OLD_FLOAT32).exit_status == golden.EXIT_OK


def _shortcut_candidate(trace, k=0):
    """The reference with log pi of update k using log(1 - a^2 + 1e-6), both terms in float32."""
    u = trace.tensors[f"update/{k}/actor/u"]
    a, f32 = np.tanh(u), np.float32
    exact = f32(2) * (np.log(f32(2)) - u - np.logaddexp(f32(0), f32(-2) * u))
    shortcut = np.log(f32(1) - a * a + f32(1e-6))
    assert exact.dtype == shortcut.dtype == np.float32
    cand = copy_tensors(trace)
    name = f"update/{k}/actor/log_pi"
    cand[name] = trace.tensors[name] + (exact - shortcut).sum(-1)
    return cand


def test_log_shortcut_fails_in_float32_where_tanh_saturates(tmp_path, ref32):
    """log(1 - a^2 + 1e-6) shifts log pi by sum_d 1e-6 / (1 - a_d^2): caught where |a| is large.

    On the catalogue's wide-policy settings (log-std in [0, 1], D-235) it is
    named at log pi; at the quick-start settings (std ~ e^-1.5, |a| small)
    its shift is below the float32 log-pi tolerance and it passes: a
    float32 blind spot the doc states (float64 catches it everywhere).
    """
    path, trace, _ = export(tmp_path, steps=1, dtype="float32",
                            log_std_min="0", log_std_max="1")  # fmt: skip
    cmp = golden.compare_traces(path, _shortcut_candidate(trace))
    assert cmp.exit_status == golden.EXIT_MISMATCH and cmp.first.name == "update/0/actor/log_pi"
    assert cmp.first.usage > 10
    blind = golden.compare_traces(ref32[0], _shortcut_candidate(ref32[1]))
    assert blind.exit_status == golden.EXIT_OK


def test_relative_tolerance_is_taken_on_the_reference():
    """D-232: |c - r| <= atol + rtol |r| with r the reference's value, never the candidate's.

    rtol = 1, atol = 0.  Reference 1, candidate 3: |c - r| = 2 > 1 = |r| fails
    (on |c| = 3 it would pass).  Reference 3, candidate 1: 2 <= 3 passes (on
    |c| = 1 it would fail).  A symmetric rule (max or min of both) fails one
    of the two cases.
    """
    base = export_in_memory()
    kind, name = "value/v", "update/0/value/v"
    for r, c, status in ((1.0, 3.0, golden.EXIT_MISMATCH), (3.0, 1.0, golden.EXIT_OK)):
        ref = golden.Trace({k: v.copy() for k, v in base.tensors.items()}, base.kinds,
                           base.tensor_kinds, base.meta)  # fmt: skip
        ref.tensors[name] = np.full_like(ref.tensors[name], r)
        cand = {k: v.copy() for k, v in ref.tensors.items()}
        cand[name] = np.full_like(cand[name], c)
        cmp = golden.compare_traces(ref, cand, {kind: (1.0, 0.0)})
        assert cmp.exit_status == status, (r, c)
        check = next(x for x in cmp.checks if x.name == name)
        assert check.usage == pytest.approx(abs(c - r) / abs(r))
        assert check.rel_err == pytest.approx(abs(c - r) / abs(r))


def export_in_memory(**over):
    """A small float64 VM3-AC update trace, in memory."""
    from vm3ac_ref.algorithms import resolve_config

    config = resolve_config("cn3", "vm3ac", SMALL | over)
    return golden.export_update_trace(config, DIMS, K)


def test_an_in_memory_reference_compares_as_its_files(ref):
    """compare_traces(Trace, ...) equals compare_traces(path, ...) check for check."""
    path, trace, _ = ref
    cand = copy_tensors(trace)
    cand["update/1/loss/q"] = cand["update/1/loss/q"] * (1 + 1e-6)
    on_disk, in_memory = golden.compare_traces(path, cand), golden.compare_traces(trace, cand)
    assert on_disk.checks == in_memory.checks and on_disk.structure == in_memory.structure


# ------------------------------------------------------ --tol (D-233)
def test_tol_precedence_kind_globs_in_order_then_dtype_then_defaults(ref):
    """The first kind glob that matches wins (in the order given), then a dtype's, then defaults."""
    path, trace, _ = ref
    name, r = "update/0/value/v", trace.tensors["update/0/value/v"]
    cand = copy_tensors(trace)
    cand[name] = r * (1 + 1e-6)  # beyond 1e-9, within 1e-5
    loose, exact = (1e-5, 0.0), (0.0, 0.0)
    cases = [
        ({"value/*": loose, "value/v": exact}, golden.EXIT_OK),  # first glob wins
        ({"value/v": exact, "value/*": loose}, golden.EXIT_MISMATCH),
        ({"float64": loose, "value/v": exact}, golden.EXIT_MISMATCH),  # a kind glob beats a dtype
        ({"float64": loose}, golden.EXIT_OK),
        ({"int64": loose}, golden.EXIT_MISMATCH),  # a dtype name, not a kind glob: no float kind
    ]
    for overrides, status in cases:
        assert golden.compare_traces(path, cand, overrides).exit_status == status, overrides
    assert golden.tolerance_for("value/v", "float64", {"value/*": loose, "value/v": exact}) == loose
    assert golden.tolerance_source("value/v", "float64", {"int64": loose}) == "float64 all"


def test_the_report_prints_the_tolerances_actually_used(ref):
    """With --tol: its patterns in precedence order, each row's rtol/atol/source; no 'default'."""
    path, trace, _ = ref
    cand = copy_tensors(trace)
    cand["update/0/loss/v"] = cand["update/0/loss/v"] + 1.0
    overrides = {"after/*": (1e-8, 1e-11), "float64": (2e-9, 3e-12)}
    report = golden.format_report(golden.compare_traces(path, cand, overrides))
    lines = report.splitlines()
    assert not any("default tolerances" in line for line in lines)
    assert "    after/*=1e-08,1e-11  (" in report and "    float64=2e-09,3e-12  (" in report
    n_after = sum("/after/" in n and v.dtype != np.int64 for n, v in trace.tensors.items())
    assert f"after/*=1e-08,1e-11  ({n_after} tensors)" in report  # adam_t (int64) stays exact
    row = next(line for line in lines if line.startswith("update/<k>/after/critic/q/W0 "))
    assert row.endswith("--tol after/*") and " 1e-08 " in row and " 1e-11 " in row
    row = next(line for line in lines if line.startswith("update/<k>/after/adam_t/actor "))
    assert row.endswith("exact")
    row = next(line for line in lines if line.startswith("update/<k>/loss/v "))
    assert row.endswith("--tol float64") and " 2e-09 " in row and " 3e-12 " in row
    plain = golden.format_report(golden.compare_traces(path, cand)).splitlines()
    assert any(line.startswith("  defaults (") for line in plain)
    row = next(line for line in plain if line.startswith("update/<k>/loss/v "))
    assert row.endswith("float64 all") and " 1e-09 " in row and " 1e-12 " in row


def test_report_rows_carry_the_full_name_pattern_and_errors_end_with_error(tmp_path):
    """Train-mode rows are env/<t>/<kind>, update rows update/<k>/<kind>; exit 2 ends 'ERROR:'."""
    from vm3ac_ref.algorithms import resolve_config

    config = resolve_config("cn3", "vm3ac", SMALL | {"warmup_steps": 10, "buffer_size": 50})
    trace, _ = golden.export_training_trace(config, 12)
    cand = copy_tensors(trace)
    del cand["env/3/reward"]
    report = golden.format_report(golden.compare_traces(trace, cand))
    lines = report.splitlines()
    assert any(line.startswith("env/<t>/action ") for line in lines)
    assert any(line.startswith("env/<t>/reward ") for line in lines)
    assert any(line.startswith("update/<k>/replay/indices ") for line in lines)
    assert not any(line.startswith(("action ", "reward ", "x ")) for line in lines)
    assert "STRUCTURE ERROR: missing tensor env/3/reward (expected float64 (3,))" in report
    assert lines[-1].startswith("ERROR: ") and "1 structural errors" in lines[-1]


# --------------------------------------------- candidate manifests (D-190)
def _write_candidate(ref, tmp_path, name="cand"):
    """The reference re-written as a candidate with its own manifest; returns its stem."""
    golden.write_trace(ref[1], tmp_path / name)
    return tmp_path / name


def _edit_manifest(stem, edit) -> None:
    js = stem.with_name(stem.name + ".json")
    man = json.loads(js.read_text())
    edit(man)
    js.write_text(json.dumps(man))


def test_a_candidate_manifest_that_agrees_passes(tmp_path, ref):
    cand = _write_candidate(ref, tmp_path)
    _edit_manifest(cand, lambda m: m.update(package_version="port 9", command="python port.py"))
    assert golden.compare_traces(ref[0], cand).exit_status == golden.EXIT_OK


def test_a_wrong_sha256_in_the_candidate_manifest_is_an_error(tmp_path, ref):
    """Today's gap: only ``format`` was read, so a wrong checksum passed."""
    cand = _write_candidate(ref, tmp_path)
    _edit_manifest(cand, lambda m: m["tensors"][5].update(sha256="0" * 64))
    cmp = golden.compare_traces(ref[0], cand)
    name = list(ref[1].tensors)[5]
    assert cmp.exit_status == golden.EXIT_STRUCTURE
    assert any(f"sha256 of {name}" in msg for msg in cmp.structure), cmp.structure


def test_a_candidate_manifest_of_another_configuration_is_an_error(tmp_path, ref):
    """Every field but provenance must be the reference's; the first differing path is named."""
    cand = _write_candidate(ref, tmp_path)
    _edit_manifest(cand, lambda m: m["config"]["algo"].update(lr=1e-3))
    cmp = golden.compare_traces(ref[0], cand)
    assert cmp.exit_status == golden.EXIT_STRUCTURE
    assert any("field config.algo.lr differs" in msg for msg in cmp.structure), cmp.structure
    cand = _write_candidate(ref, tmp_path, "cand2")
    _edit_manifest(cand, lambda m: m["tensors"].pop(3))
    cmp = golden.compare_traces(ref[0], cand)
    assert any("tensor entry 3 differs" in msg for msg in cmp.structure), cmp.structure
    assert any("which the manifest does not list" in msg for msg in cmp.structure)


def test_the_kinds_rule_of_a_candidate_manifest_with_select(tmp_path, ref):
    """D-234: the kinds of the compared tensors, as the reference's; more of the reference's are
    allowed (a port writing the whole manifest), a kind the reference lacks or describes
    otherwise is not."""
    path, trace, _ = ref
    select = ["update/1/*"]
    used = {trace.tensor_kinds[n][0] for n in trace.tensors if n.startswith("update/1/")}

    def status(edit):
        cand = _write_candidate(ref, tmp_path)
        _edit_manifest(cand, edit)
        return golden.compare_traces(path, cand, select=select)

    assert status(lambda m: None).exit_status == golden.EXIT_OK  # the whole manifest

    def minimal(m):
        m["kinds"] = {k: v for k, v in m["kinds"].items() if k in used}
        m["tensors"] = [e for e in m["tensors"] if e["name"].startswith("update/1/")]

    assert status(minimal).exit_status == golden.EXIT_OK
    with pytest.raises(ValueError, match=r"tensors\[\d+\]\.kind: expected a kind listed"):
        status(lambda m: m["kinds"].pop("loss/q"))  # its entries name it: a malformed manifest
    cases = {
        "lists kind 'no/such', which the reference lacks": lambda m: m["kinds"].update(
            {"no/such": {"dims": [], "meaning": "-", "equation": "-"}}
        ),
        "field kinds.loss/q.meaning differs": lambda m: m["kinds"]["loss/q"].update(meaning="x"),
    }
    for needle, edit in cases.items():
        cmp = status(edit)
        assert cmp.exit_status == golden.EXIT_STRUCTURE
        assert any(needle in msg for msg in cmp.structure), (needle, cmp.structure)


# ------------------------------------------------ nothing compared, malformed
def test_nothing_compared_is_an_error(tmp_path, ref, capsys):
    """A --select glob matching nothing, or a manifest without tensors: exit 2 (issue 13 item 7)."""
    path, trace, _ = ref
    cmp = golden.compare_traces(path, copy_tensors(trace), select=["update/9/*"])
    assert cmp.exit_status == golden.EXIT_STRUCTURE and not cmp.checks
    assert cmp.structure == [
        f"nothing to compare: --select ['update/9/*'] matches none of the reference's "
        f"{len(trace.tensors)} tensors"
    ]
    args = ["golden", "compare", str(path), str(path), "--select", "nope/*"]
    assert cli.main(args) == golden.EXIT_STRUCTURE
    assert "ERROR: 0 tensors compared" in capsys.readouterr().out
    empty = tmp_path / "empty"
    shutil.copy(path.with_suffix(".npz"), tmp_path / "empty.npz")
    man = json.loads(path.with_suffix(".json").read_text()) | {"tensors": []}
    (tmp_path / "empty.json").write_text(json.dumps(man))
    cmp = golden.compare_traces(empty, {})
    assert cmp.structure == ["nothing to compare: the reference lists no tensors"]
    assert cmp.exit_status == golden.EXIT_STRUCTURE


MALFORMED = {
    "not json": ("{", "not JSON"),
    "a list": ("[]", "top level: expected a JSON object"),
    "format": ('{"format": "x"}', "format: expected 'vm3ac-golden'"),
    "major": ('{"format": "vm3ac-golden", "format_version": "2.0"}', "this reader reads 1.x"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_manifests_are_one_line_errors(tmp_path, ref, capsys, case):
    """Each is a one-line error naming the file and field, exit 2 (issue 13 item 12)."""
    text, needle = MALFORMED[case]
    shutil.copy(ref[0].with_suffix(".npz"), tmp_path / "bad.npz")
    (tmp_path / "bad.json").write_text(text)
    assert cli.main(["golden", "compare", str(tmp_path / "bad"), str(ref[0])]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "bad.json" in err and "\n" not in err


@pytest.mark.parametrize(
    "field, value, needle",
    [
        ("tensors", {}, "tensors: expected a list"),
        ("kinds", None, "kinds: expected an object"),
        ("dims", {"n_agents": 0}, "dims.n_agents: expected an int >= 1"),
    ],
)
def test_malformed_manifest_fields_are_named(tmp_path, ref, field, value, needle):
    man = json.loads(ref[0].with_suffix(".json").read_text()) | {field: value}
    (tmp_path / "bad.json").write_text(json.dumps(man))
    with pytest.raises(ValueError, match=needle):
        golden.read_manifest(tmp_path / "bad")


def test_malformed_tensor_entries_are_named(tmp_path, ref):
    base = json.loads(ref[0].with_suffix(".json").read_text())
    edits = {
        "shape": ([2, "x"], r"tensors\[0\]\.shape: expected a list of ints"),
        "sha256": ("abc", r"tensors\[0\]\.sha256: expected 64 lowercase hex"),
        "kind": ("no/such", r"tensors\[0\]\.kind: expected a kind listed"),
        "dtype": (7, r"tensors\[0\]\.dtype: expected a numpy dtype name"),
    }
    for key, (value, needle) in edits.items():
        man = json.loads(json.dumps(base))
        man["tensors"][0][key] = value
        (tmp_path / "bad.json").write_text(json.dumps(man))
        with pytest.raises(ValueError, match=needle):
            golden.read_manifest(tmp_path / "bad")


def test_an_unreadable_npz_is_a_one_line_error(tmp_path, ref, capsys):
    (tmp_path / "cand.npz").write_bytes(b"not a zip")
    assert cli.main(["golden", "compare", str(ref[0]), str(tmp_path / "cand")]) == 2
    err = capsys.readouterr().err.strip()
    assert "cand.npz is not a readable .npz" in err and "\n" not in err


# ------------------------------------------------------------------ report
def test_pass_is_one_line_and_details_come_with_verbose_or_failure(ref, capsys):
    path, trace, _ = ref
    assert cli.main(["golden", "compare", str(path), str(path)]) == golden.EXIT_OK
    out = capsys.readouterr().out.strip()
    assert out.startswith(f"PASS: {len(trace.tensors)} tensors compared") and "\n" not in out
    assert cli.main(["golden", "compare", str(path), str(path), "--verbose"]) == golden.EXIT_OK
    out = capsys.readouterr().out
    assert "grad/actor/policy/W0" in out and out.strip().splitlines()[-1].startswith("PASS")
    cand = copy_tensors(trace)
    cand["update/0/loss/v"] = cand["update/0/loss/v"] + 1.0
    report = golden.format_report(golden.compare_traces(path, cand))
    assert "FIRST TENSOR BEYOND TOLERANCE: update/0/loss/v" in report
    assert report.splitlines()[-1].startswith("FAIL") and len(report.splitlines()) > 20


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_a_keras_style_adam_fails_by_design(tmp_path, dtype):
    """D-04: eps = 1e-7 added to the uncorrected sqrt(v), the rate bias-corrected instead.

    The candidate's ``after`` parameters are that step from the reference's
    ``before`` and ``grad`` (first step, zero moments), in the trace dtype.
    """
    path, trace, config = export(tmp_path, steps=1, dtype=dtype)
    f, cand = np.dtype(dtype).type, copy_tensors(trace)
    alpha = f(config.algo.lr * np.sqrt(1 - 0.999) / (1 - 0.9))
    for buf in ("actor", "critic"):
        for e in trace.meta["layout"][buf]:
            n = e["name"]
            g, p = (
                trace.tensors[f"update/0/grad/{buf}/{n}"],
                trace.tensors[f"update/0/before/{buf}/{n}"],
            )
            m, v = f(0.1) * g, f(0.001) * g * g
            cand[f"update/0/after/{buf}/{n}"] = p - alpha * m / (np.sqrt(v) + f(1e-7))
    cmp = golden.compare_traces(path, cand)
    assert cmp.exit_status == golden.EXIT_MISMATCH
    assert cmp.first.name == "update/0/after/actor/policy/W0"
