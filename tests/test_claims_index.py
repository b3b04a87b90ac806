"""``paper_checks/CLAIMS.md`` and ``docs/reading-the-paper.md`` cannot drift from the code.

Every test id the index names must exist (a top-level ``test_*`` function of
the named file, found by parsing it with ``ast``), every test function of
``paper_checks/`` must be named by some row, and every row must carry a known
status and, unless it is "not checked", the evidence for it.  The reading
guide may name only test ids and ``module.function`` objects that exist.

A name that resolves is not yet evidence, so the cited tests are also run
through pytest (D-245): one subprocess collects every file the index cites
and records, for each cited test, its collected items and whether a skip,
xfail or smoke mark (none of which can be evidence) applies to it; it then
runs one cited test of every row (:data:`PROBES`, the row's cheapest) and
records the outcomes.  A cited test renamed or deleted is not collected; one
skipped by a mark is reported by its mark; one that skips itself must call
``pytest.skip``, ``xfail`` or ``importorskip`` somewhere, which no cited file
or shared test helper may do (checked on the source); and a row whose probe
does not run and pass fails here.  The probe runs about 6 s of tests; the
whole cited set (about a minute) runs with the rest of the suite anyway.
"""

from __future__ import annotations

import ast
import importlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CLAIMS = ROOT / "paper_checks" / "CLAIMS.md"
GUIDE = ROOT / "docs" / "reading-the-paper.md"
DOTTED = re.compile(r"`((?:vm3ac_ref|tabular)\.[\w.]+)`")
TEST_ID = re.compile(r"`((?:paper_checks|tests)/[\w/]+\.py)::(\w+)`")
ROW = re.compile(r"^\| (C\d{2}) \|")
CELL_SPLIT = re.compile(r"(?<!\\)\|")  # a Markdown cell boundary: an unescaped pipe
STATUSES = ("exact", "numerical", "approximate", "fails as written", "not checked")
N_COLUMNS = 6  # number, location, claim, test ids, tolerance, status
# The test of each row that the probe runs (D-245): its cheapest cited test, measured (about
# 6 s in all).  A row with evidence must have one; a probe must be one of its row's ids.
PROBES = {
    "C01": "test_project_values_are_the_corrected_return_not_the_background_one",
    "C02": "test_lemma1_needs_gamma_below_one",
    "C03": "test_paper_factor_is_the_sum_over_pairs_including_self_mi",
    "C04": "test_miform_mi_equals_entropy_minus_conditional_entropy",
    "C05": "test_without_latent_the_actions_are_uncorrelated_at_a_fixed_observation",
    "C06": "test_shared_latent_induces_positive_mi",
    "C07": "test_marginal_policy_matches_a_loop",
    "C08": "test_gaussian_log_q_estimator_matches_closed_form",
    "C09": "test_milb1_is_tight_at_the_exact_conditional",
    "C10": "test_lb_mi2_gap_equals_half_the_two_expected_kls",
    "C11": "test_two_independent_uniform_agents_bound_is_two_alpha_log_two",
    "C12": "test_tabular_log_q_weight_is_beta_over_n_or_over_n_minus_one",
    "C13": "test_paper_bound_without_latent_is_maximum_entropy_objective",
    "C14": "test_agent_objective_is_not_the_global_objective_in_a_markov_game",
    "C15": "test_stop_grad_step_without_latent_is_ma_sac_at_temperature_beta",
    "C16": "test_coordination_gain_comes_from_the_shared_latent_with_marginal_entropy",
    "C17": "test_lemma1_fixed_point_equals_q_pi_from_the_definition_of_the_regulariser",
    "C18": "test_lemma1_operator_is_gamma_contraction",
    "C19": "test_lemma1_proof_operator_has_a_different_fixed_point",
    "C20": "test_lemma2_new_q_dominates_old_elementwise",
    "C21": "test_lemma2_fails_when_evaluated_with_the_stale_q",
    "C22": "test_lemma2_proof_inequality_fails_with_beta_instead_of_beta_over_n",
    "C23": "test_simultaneous_soft_best_responses_lower_every_value_and_cycle",
    "C24": "test_policy_iteration_one_agents_improvement_lowers_the_other_and_the_global_objective",
    "C25": "test_plain_mse_conventions_are_fixed_sigma_choices",
    "C26": "test_deep_nce_estimator_is_logmeanexp_of_conditional_densities",
    "C27": "test_known_answer_losses_on_a_constant_two_agent_instance",
    "C28": "test_critic_target_masks_terminal_transitions_and_bootstraps_truncations",
    "C29": "test_known_answer_losses_on_a_constant_two_agent_instance",
    "C30": "test_stop_gradient_on_term_a_fd_of_full_loss_differs_by_exactly_its_gradient",
    "C31": "test_term_a_and_mi_term_follow_the_pair_definitions",
    "C33": "test_shared_seed_execution_equals_centralized_execution_bitwise",
    "C35": "test_without_log_q_terms_the_value_target_and_actor_loss_are_masac",
    "C36": "test_without_temperature_the_targets_and_actor_loss_are_plain_critic_values",
    "C37": "test_centralized_critics_blind_to_other_agents_reproduce_isac_losses_and_gradients",
    "C38": "test_dim_z_zero_equals_a_latent_policy_with_zeroed_latent_weights",
    "C39": "test_coordination_practical_analogue_loses_the_latent_at_beta_1_2",
    "C42": "test_batched_step_equals_a_loop_over_agents_with_one_agent_networks",
    "C43": "test_targets_move_only_by_tau_averaging",
    "C44": "test_each_agent_draws_from_its_own_generators",
    "C45": "test_value_heads_are_linear_and_only_mu_xi_is_tanh",
    "C47": "test_more_mutual_information_can_come_with_more_uncertainty_about_the_other_agent",
    "C48": "test_practical_objective_net_penalises_latent_use_by_at_least_alpha_latent_mi",
}
# What a test may not call or be decorated with, anywhere in a cited file or a shared helper.
SKIPPING = {"skip", "skipif", "xfail", "importorskip"}
# The pytest plugin of the probe (D-245), written to a temporary directory and loaded with -p.
PROBE_PLUGIN = """
import json, os
import pytest
from _pytest.skipping import evaluate_skip_marks, evaluate_xfail_marks

SPEC = json.loads(os.environ["CLAIMS_PROBE_SPEC"])
CITED, RUN = set(SPEC["cited"]), set(SPEC["run"])
OUT = {"items": {}, "outcomes": {}}


def base(nodeid):
    return nodeid.split("[")[0]


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(session, config, items):
    keep, drop = [], []
    for item in items:
        name = base(item.nodeid)
        if name in CITED:
            rec = OUT["items"].setdefault(name, {"n": 0, "marks": []})
            rec["n"] += 1
            skip, xfail = evaluate_skip_marks(item), evaluate_xfail_marks(item)
            rec["marks"] += [f"skip: {skip.reason}"] if skip else []
            rec["marks"] += [f"xfail: {xfail.reason}"] if xfail else []
            rec["marks"] += ["smoke"] if item.get_closest_marker("smoke") else []
        (keep if name in RUN else drop).append(item)
    config.hook.pytest_deselected(items=drop)
    items[:] = keep


def pytest_runtest_logreport(report):
    if report.when == "call" or report.outcome != "passed":
        OUT["outcomes"].setdefault(base(report.nodeid), []).append(report.outcome)


def pytest_sessionfinish(session):
    with open(os.environ["CLAIMS_PROBE_OUT"], "w", encoding="utf-8") as fh:
        json.dump(OUT, fh)
"""


def _test_functions(path: Path) -> set[str]:
    """Names of the top-level ``test_*`` functions of a Python file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return {
        node.name
        for node in tree.body
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name.startswith("test")
    }


def _rows() -> list[list[str]]:
    """The claim rows of the table, each as its stripped cells."""
    rows = []
    for line in CLAIMS.read_text(encoding="utf-8").splitlines():
        if ROW.match(line):
            rows.append([c.strip() for c in CELL_SPLIT.split(line.strip())[1:-1]])
    return rows


def _row_ids() -> dict[str, list[str]]:
    """``{claim number: its cited test ids "path::name"}`` of the rows that cite any."""
    out = {}
    for cells in _rows():
        ids = [f"{path}::{name}" for path, name in TEST_ID.findall(cells[3])]
        if ids:
            out[cells[0]] = ids
    return out


def _listed_ids(doc: Path = CLAIMS) -> set[tuple[str, str]]:
    return set(TEST_ID.findall(doc.read_text(encoding="utf-8")))


def _missing_ids(doc: Path) -> list[str]:
    return [
        f"{path}::{name}"
        for path, name in sorted(_listed_ids(doc))
        if not (ROOT / path).is_file() or name not in _test_functions(ROOT / path)
    ]


def _resolves(dotted: str) -> bool:
    """Whether ``package.module.attr...`` names an importable object."""
    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        for attr in parts[k:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def test_every_listed_test_id_exists():
    missing = _missing_ids(CLAIMS)
    assert not missing, f"CLAIMS.md names test ids that do not exist: {missing}"


def test_every_paper_check_is_listed():
    listed = _listed_ids()
    unlisted = [
        f"{path.relative_to(ROOT).as_posix()}::{name}"
        for path in sorted((ROOT / "paper_checks").glob("test_*.py"))
        for name in sorted(_test_functions(path))
        if (path.relative_to(ROOT).as_posix(), name) not in listed
    ]
    assert not unlisted, f"paper_checks tests missing from CLAIMS.md: {unlisted}"


def test_every_claim_row_has_a_known_status_and_its_evidence():
    rows = _rows()
    assert len(rows) >= 40, f"expected the full claim table, parsed {len(rows)} rows"
    for cells in rows:
        assert len(cells) == N_COLUMNS, f"row {cells[0]}: expected {N_COLUMNS} cells, got {cells}"
        number, _, claim, ids, _, status = cells
        assert claim, f"row {number}: empty claim"
        assert status.startswith(STATUSES), f"row {number}: unknown status {status!r}"
        if status.startswith("not checked"):
            assert "(" in status, f"row {number}: 'not checked' needs its reason in parentheses"
        else:
            assert TEST_ID.search(ids), f"row {number}: status {status!r} without a test id"


def test_claim_numbers_are_unique_and_consecutive():
    numbers = [int(cells[0][1:]) for cells in _rows()]
    assert numbers == list(range(1, len(numbers) + 1)), f"claim numbers: {numbers}"


def test_reading_guide_names_only_existing_checks_and_functions():
    text = GUIDE.read_text(encoding="utf-8")
    missing = _missing_ids(GUIDE)
    assert not missing, f"reading-the-paper.md names test ids that do not exist: {missing}"
    unresolved = sorted(name for name in set(DOTTED.findall(text)) if not _resolves(name))
    assert not unresolved, f"reading-the-paper.md names objects that do not exist: {unresolved}"


# ------------------------------------------------------- the cited tests run (D-245)
def _probe_ids() -> dict[str, str]:
    """``{claim number: the cited id of its probe}``; a probe not among its row's ids is absent."""
    rows = _row_ids()
    return {
        number: next((i for i in rows.get(number, []) if i.endswith(f"::{name}")), "")
        for number, name in PROBES.items()
    }


@pytest.fixture(scope="module")
def probe(tmp_path_factory) -> dict:
    """Collect every cited file, run the probes; ``{"items": ..., "outcomes": ..., "log": ...}``."""
    tmp = tmp_path_factory.mktemp("claims_probe")
    (tmp / "claims_probe.py").write_text(PROBE_PLUGIN, encoding="utf-8")
    cited = sorted({i for ids in _row_ids().values() for i in ids})
    run = sorted({i for i in _probe_ids().values() if i})
    files = sorted({i.split("::")[0] for i in cited})
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([str(tmp), str(ROOT), env.get("PYTHONPATH", "")])
    env["CLAIMS_PROBE_SPEC"] = json.dumps({"cited": cited, "run": run})
    env["CLAIMS_PROBE_OUT"] = str(tmp / "out.json")
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "claims_probe"]
    proc = subprocess.run(
        [*cmd, *files], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600
    )
    log = (proc.stdout + proc.stderr)[-4000:]
    assert (tmp / "out.json").is_file(), f"the probe did not finish:\n{log}"
    out = json.loads((tmp / "out.json").read_text(encoding="utf-8"))
    return {**out, "log": log, "returncode": proc.returncode}


def test_every_row_has_a_probe_among_its_own_tests():
    rows, probes = _row_ids(), _probe_ids()
    assert sorted(probes) == sorted(rows), (
        f"PROBES must name one test of each row with evidence: rows without a probe "
        f"{sorted(set(rows) - set(probes))}, probes of rows without tests "
        f"{sorted(set(probes) - set(rows))}"
    )
    wrong = {n: PROBES[n] for n, i in probes.items() if not i}
    assert not wrong, f"probes that are not among their row's test ids: {wrong}"


def test_every_cited_test_is_collected_without_a_skip_xfail_or_smoke_mark(probe):
    rows = _row_ids()
    missing = sorted({i for ids in rows.values() for i in ids} - set(probe["items"]))
    assert not missing, f"cited tests pytest does not collect: {missing}\n{probe['log']}"
    marked = {i: rec["marks"] for i, rec in probe["items"].items() if rec["marks"]}
    assert not marked, f"cited tests that cannot be evidence (their marks): {marked}"


def test_the_probe_of_every_row_runs_and_passes(probe):
    failed = {
        number: (i, probe["outcomes"].get(i, ["not run"]))
        for number, i in _probe_ids().items()
        if set(probe["outcomes"].get(i, ["not run"])) != {"passed"}
    }
    assert not failed, f"probes that did not run and pass: {failed}\n{probe['log']}"
    assert probe["returncode"] == 0, probe["log"]


def _skipping_calls(path: Path) -> list[str]:
    """``file:line name`` of every ``pytest.skip/skipif/xfail/importorskip`` use in a file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return [
        f"{path.relative_to(ROOT).as_posix()}:{node.lineno} {node.attr}"
        for node in ast.walk(tree)
        if isinstance(node, ast.Attribute) and node.attr in SKIPPING
    ]


def test_no_cited_file_or_shared_helper_can_skip_a_test():
    files = {ROOT / i.split("::")[0] for ids in _row_ids().values() for i in ids}
    helpers = [
        p
        for folder in (ROOT / "paper_checks", ROOT / "tests")
        for p in folder.glob("*.py")
        if not p.name.startswith("test_")
    ]
    found = [c for path in sorted(files | set(helpers)) for c in _skipping_calls(path)]
    found += _skipping_calls(ROOT / "conftest.py")
    assert not found, f"a cited test could skip itself or be skipped here: {found}"
