"""The tutorial (docs/tutorial/, issue 21): each chapter runs as a notebook and shows what it says.

Each chapter (a jupytext percent script ``NN_*.py``) is converted with
jupytext and executed with nbclient on a python3 kernel of ipykernel built
from this interpreter (D-257). A chapter that raises fails its test. Run with
``VM3AC_TUTORIAL_OUT`` set, a chapter writes its figure and the numbers its
text quotes (``<chapter>.json``); each test then checks those numbers

* against the values the chapter's text quotes (restated here), and
* against an independent route: closed forms by determinants and
  eigenvalues, the soft-equilibrium equation solved by ``scipy.optimize.brentq``,
  the values pinned by the paper checks' negative controls, and the golden
  trace read with ``numpy.load`` and recombined by the equations of
  docs/golden-format.md Sec. 6;

and ``test_committed_figures_are_what_the_chapters_produce`` checks that the
committed ``docs/tutorial/figures/*.json`` (written together with the
committed PNGs) equal what the chapters produce now (D-256).

All five chapters together take about 40 s on one core of the reference
machine, kernel start-ups included (measured with ``pytest --durations``).
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq, minimize_scalar
from scipy.special import expit
from scipy.stats import binomtest, fisher_exact

jupytext = pytest.importorskip("jupytext", reason="the tutorial extra is not installed")
nbclient = pytest.importorskip("nbclient", reason="the tutorial extra is not installed")
KernelManager = pytest.importorskip("jupyter_client.manager").KernelManager

ROOT = Path(__file__).resolve().parents[1]
TUTORIAL = ROOT / "docs" / "tutorial"
FIGURES = TUTORIAL / "figures"
CHAPTERS = sorted(p.stem for p in TUTORIAL.glob("[0-9][0-9]_*.py"))
OUT_ENV = "VM3AC_TUTORIAL_OUT"
CELL_TIMEOUT = 300  # seconds per cell: generous for a loaded 2-core machine

# Identities of float64 closed forms: rounding ~1e-15.
TOL_EXACT = 1e-12
# A chapter's quoted number is its computed value rounded to the printed digits.
# Committed numbers against a fresh run: Monte-Carlo means and linear solves are
# deterministic; other BLAS builds move the last few digits only.
COMMITTED_RTOL, COMMITTED_ATOL = 1e-7, 1e-10


def _kernel_specs(tmp: Path):
    """Kernel specs holding only ipykernel's python3 kernel, run by this interpreter (D-257)."""
    from ipykernel.kernelspec import write_kernel_spec
    from jupyter_client.kernelspec import KernelSpecManager

    write_kernel_spec(path=tmp / "python3")
    return KernelSpecManager(kernel_dirs=[str(tmp)], ensure_native_kernel=False)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """``run(chapter) -> numbers``: execute a chapter once into a temporary output directory."""
    out = tmp_path_factory.mktemp("tutorial")
    specs = _kernel_specs(tmp_path_factory.mktemp("kernels"))
    numbers: dict[str, dict] = {}

    def execute(chapter: str) -> dict:
        if chapter not in numbers:
            notebook = jupytext.read(TUTORIAL / f"{chapter}.py")
            old = os.environ.get(OUT_ENV)
            os.environ[OUT_ENV] = str(out)  # the kernel inherits the environment
            try:
                client = nbclient.NotebookClient(
                    notebook,
                    km=KernelManager(kernel_name="python3", kernel_spec_manager=specs),
                    timeout=CELL_TIMEOUT,
                    resources={"metadata": {"path": str(TUTORIAL)}},
                )
                client.execute()
            finally:
                if old is None:
                    del os.environ[OUT_ENV]
                else:
                    os.environ[OUT_ENV] = old
            numbers[chapter] = {
                p.stem: json.loads(p.read_text())
                for p in out.glob(f"{chapter[:2]}_*.json")
                if not p.stem.startswith(f"{chapter[:2]}_trace")
            }
        return numbers[chapter]

    execute.out = out
    return execute


def _only(numbers: dict) -> dict:
    assert len(numbers) == 1, f"expected one numbers file, got {sorted(numbers)}"
    return next(iter(numbers.values()))


def _rounded(value: float, digits: int) -> float:
    return round(float(value), digits)


# ------------------------------------------------------------------ structure
@pytest.mark.parametrize("chapter", CHAPTERS)
def test_chapter_is_a_short_notebook_that_ends_with_a_question(chapter):
    """jupytext opens it as a notebook with a python3 kernel; the last cell is the question."""
    notebook = jupytext.read(TUTORIAL / f"{chapter}.py")
    assert notebook.metadata["kernelspec"]["name"] == "python3"
    assert notebook.cells[0].cell_type == "markdown"
    assert notebook.cells[0].source.startswith(f"# Chapter {int(chapter[:2])}.")
    last = notebook.cells[-1]
    assert last.cell_type == "markdown" and last.source.startswith("**Question.**")
    assert len((TUTORIAL / f"{chapter}.py").read_text().splitlines()) <= 320


def test_chapters_are_numbered_in_order_and_each_has_a_test_of_its_numbers():
    """Chapters 01, 02, ... without a gap (at least 1-5), each with a test_chapter_NN_* here."""
    numbers = [int(c[:2]) for c in CHAPTERS]
    assert numbers == list(range(1, len(numbers) + 1)) and len(numbers) >= 5
    tested = {
        name[len("test_chapter_") :][:2] for name in globals() if name.startswith("test_chapter_")
    }
    assert {c[:2] for c in CHAPTERS} <= tested


# ------------------------------------------------------------------ chapter 1
def test_chapter_01_mi_bound_matches_closed_forms(run):
    n = _only(run("01_mi_lower_bound"))
    load_i, load_j, sig_i, sig_j = np.array([[1.0], [0.5]]), np.array([[0.8], [-0.6]]), 0.5, 0.4
    cov = np.block(
        [
            [load_i @ load_i.T + sig_i**2 * np.eye(2), load_i @ load_j.T],
            [load_j @ load_i.T, load_j @ load_j.T + sig_j**2 * np.eye(2)],
        ]
    )  # (4, 4)
    logdet = lambda m: np.linalg.slogdet(m)[1]  # noqa: E731
    mi = 0.5 * (logdet(cov[:2, :2]) + logdet(cov[2:, 2:]) - logdet(cov))  # derivations 4.2
    cond = cov[2:, 2:] - cov[2:, :2] @ np.linalg.inv(cov[:2, :2]) @ cov[:2, 2:]  # (2, 2)
    eig = np.linalg.eigvalsh(cond)  # (2,)
    residual = np.log(eig.mean()) - np.log(eig).mean()  # (d_j / 2) log(AM / GM), d_j = 2
    assert abs(n["true_mi"] - mi) <= TOL_EXACT
    assert abs(n["s_star"] - np.sqrt(eig.mean())) <= TOL_EXACT
    assert abs(n["best_gap"] - residual) <= TOL_EXACT
    assert abs(n["best_bound"] - (mi - residual)) <= TOL_EXACT
    np.testing.assert_allclose(n["cond_cov"], cond, rtol=0, atol=TOL_EXACT)
    quoted = {"true_mi": 0.634, "s_star": 0.493, "best_bound": 0.571, "best_gap": 0.062}
    assert {k: _rounded(n[k], 3) for k in quoted} == quoted
    assert n["bound_below_mi"] is True
    assert n["mc_max_abs_z"] <= 2.0  # "within two standard errors"


def test_chapter_01_paper_bound_exceeds_mmi_by_two_log_two(run):
    n = _only(run("01_mi_lower_bound"))
    expected = 2 * n["alpha"] * np.log(2.0)  # alpha sum_i H_i, uniform binary marginals
    assert _rounded(expected, 3) == 1.386
    assert abs(n["e1_excess_min"] - expected) <= TOL_EXACT
    assert abs(n["e1_excess_max"] - expected) <= TOL_EXACT
    np.testing.assert_allclose(n["e1_entropy_sum"], expected, rtol=0, atol=TOL_EXACT)
    assert n["e1_max_corrected_minus_mmi"] <= TOL_EXACT


# ------------------------------------------------------------------ chapter 2
def test_chapter_02_contraction_and_the_proof_operator(run):
    n = _only(run("02_lemma1_contraction"))
    gammas = np.array(n["gammas"])
    assert n["n_games"] * len(gammas) == 900
    assert np.all(np.array(n["max_ratio"]) <= gammas * (1 + TOL_EXACT))
    np.testing.assert_allclose(n["shift_ratio_min"], gammas, rtol=TOL_EXACT)
    np.testing.assert_allclose(n["shift_ratio_max"], gammas, rtol=TOL_EXACT)
    assert [_rounded(r, 2) for r in n["max_ratio"]] == [0.43, 0.70, 0.86]
    assert n["errors_below_bound"] is True
    assert n["final_error"] <= n["gamma"] ** n["n_steps"] * n["start_error"] * (1 + 1e-9)
    assert (_rounded(n["start_error"], 2), _rounded(n["final_error"], 3)) == (9.34, 0.015)
    # paper_checks/test_lemma1_proof_operator_erratum.py pins seed 0 at 3.4341932730332108.
    assert n["e2_distance"] == pytest.approx(3.4341932730332108, rel=1e-9)
    assert abs(n["e2_final_iterate_distance"] - n["e2_distance"]) <= 0.9**60 * 20


# ------------------------------------------------------------------ chapter 3
def test_chapter_03_lemma2_holds_with_the_new_q_and_fails_with_the_stale_one(run):
    n = _only(run("03_lemma2_improvement"))
    assert n["n_steps"] == 40 and n["seed"] == 17
    assert min(n["gain_new"]) >= -1e-10
    assert _rounded(min(n["gain_new"]), 6) == pytest.approx(1e-6, abs=5e-7)
    assert n["first_step_new_min_gain"] >= 8.2
    # paper_checks/test_lemma2_stale_q_erratum.py pins seed 17 at 0.5047128127444767.
    assert n["e4_drop"] == pytest.approx(0.5047128127444767, rel=1e-9)
    assert n["first_step_stale_falls"] == 12
    failures = n["stale_failures"]
    assert failures[0] == 1 and len(failures) == 9
    gains = np.array(n["gain_stale"])
    agents = np.array(n["agents"])
    later = np.array(failures[1:]) - 1  # step t is entry t - 1
    assert np.all(agents[later] == 0) and np.all(gains[later] > -1e-6)
    assert n["other_drops"] == 18


# ------------------------------------------------------------------ chapter 4
def _soft_equilibrium(temperature: float) -> float:
    """MA-SAC(T)'s coordinated fixed point p = sigmoid((2p - 1) / T), reward p^2 + (1 - p)^2."""
    p = brentq(lambda x: x - expit((2.0 * x - 1.0) / temperature), 0.5 + 1e-9, 1.0)
    return p**2 + (1.0 - p) ** 2


def test_chapter_04_coordination_game_matches_derivations_3_7(run):
    n = _only(run("04_coordination_game"))
    betas = np.array(n["betas"])
    reward, mi = n["reward"], n["mi"]
    assert n["n_agents"] == 2
    assert all(all(c) for c in n["converged"].values())
    table = {  # derivations 3.7, N = 2, shared-z reward at beta = 0.3 / 0.6 / 1.2 / 2.5
        "MA-SAC": [0.912, 0.5, 0.5, 0.5],
        "VM3, dim(z) = 0": [0.997, 0.912, 0.5, 0.5],
        "VM3 theory": [1.0, 1.0, 1.0, 1.0],
        "VM3 practical analogue": [0.995, 0.5, 0.5, 0.5],
    }
    columns = [int(np.flatnonzero(np.isclose(betas, b))[0]) for b in (0.3, 0.6, 1.2, 2.5)]
    for name, row in table.items():
        assert [_rounded(reward[name][c], 3) for c in columns] == row, name
    np.testing.assert_allclose(mi["VM3 theory"], np.log(2.0), atol=1e-6)
    np.testing.assert_allclose(n["independent_reward"]["VM3 theory"], 0.5, atol=1e-6)
    assert _rounded(mi["VM3 practical analogue"][columns[0]], 2) == 0.66
    assert abs(reward["VM3 practical analogue"][int(np.flatnonzero(betas == 0.55)[0])] - 0.5) < 1e-9
    # The soft best response p -> sigmoid((2p - 1) / T): uniform play iff T > 1/2, else the
    # coordinated equilibrium; dim(z) = 0 is MA-SAC at T = beta / N (E1).
    for name, temperature in (("MA-SAC", betas), ("VM3, dim(z) = 0", betas / 2)):
        expected = [0.5 if t > 0.5 else _soft_equilibrium(t) for t in temperature]
        np.testing.assert_allclose(reward[name], expected, rtol=0, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(mi[name], 0.0, atol=1e-12)


# ------------------------------------------------------------------ chapter 5
def test_chapter_05_update_step_shapes_and_the_trace_it_reads(run):
    n = _only(run("05_one_update_step"))
    shapes = {k: tuple(v) for k, v in n["shapes"].items()}
    quoted = {
        "actor/mu": (3, 1, 4, 2),
        "actor/actions": (3, 4, 2),
        "actor/qxi_mean": (3, 2, 4, 2),
        "actor/log_q_b": (3, 2, 4),
        "actor/mi": (3, 4),
        "loss/actor": (3,),
        "loss/v": (3,),
        "loss/q": (2, 3),
    }
    assert {k: shapes[k] for k in quoted} == quoted
    assert len(n["inputs"]) == 8 and "batch/obs_next" not in n["inputs"]
    assert len(n["computed"]) == 19 and n["losses"] == ["loss/actor", "loss/q", "loss/v"]
    assert max(n["residual"].values()) <= TOL_EXACT and len(n["residual"]) == 18
    with np.load(run.out / "05_trace_vm3ac.npz", allow_pickle=False) as data:
        t = {k.removeprefix("update/0/"): data[k] for k in data.files}
    beta, c, gamma = 0.1, 0.1 / 3, 0.99  # cn3: Appendix E beta, c = beta / N, table:app1 gamma
    assert all(t[k].shape == shapes[k] for k in shapes)
    v_hat = np.minimum(t["actor/q1"], t["actor/q2"]) - beta * t["actor/log_pi"] + c * t["actor/mi"]
    q_hat = t["batch/rewards"] + gamma * (1 - t["batch/terminated"]) * t["critic/v_bar_next"]
    actor = np.mean(-t["actor/q1"] + beta * t["actor/log_pi"] - c * t["actor/mi"], axis=1)
    expected = {
        "value/v_hat": v_hat,
        "critic/q_hat": q_hat,
        "loss/actor": actor,
        "loss/v": 0.5 * np.mean((t["value/v"] - t["value/v_hat"]) ** 2, axis=1),
        "loss/q": 0.5 * np.mean((t["critic/q"] - t["critic/q_hat"]) ** 2, axis=2),
        "actor/actions": np.tanh(t["actor/u"]),
    }
    for k, value in expected.items():
        np.testing.assert_allclose(t[k], value, rtol=1e-12, atol=1e-12, err_msg=k)


# ------------------------------------------------------------------ chapter 6
COORDINATION_RESULTS = ROOT / "experiments" / "results" / "coordination"


def _coordination_runs() -> tuple[dict, list]:
    """Every run under experiments/results/coordination read with json and csv alone.

    ``(complete, incomplete)``: path (from the repository root) -> its config, whether
    its final evaluation counts it coordinated by the primary outcome (at least 90% of
    the episodes at a counted optimum, mean action under a shared latent) and by the
    post-hoc reading (the modes' return over the closed-form optimum's: 1 in overgen,
    sigma(10)^2 + sigma(-10)^2 in the coordination game), and its z = 0 mode; and the
    paths whose evals.csv stops before total_steps.
    """
    complete, incomplete = {}, []
    for config_path in sorted(COORDINATION_RESULTS.rglob("config.json")):
        evals = config_path.parent / "evals.csv"
        if not evals.is_file():
            continue
        config = json.loads(config_path.read_text())
        with evals.open(newline="") as f:
            rows = list(csv.DictReader(f))
        path = str(config_path.parent.relative_to(ROOT))
        if not rows or float(rows[-1]["step"]) != config["train"]["total_steps"]:
            incomplete.append(path)
            continue
        final = rows[-1]
        overgen = config["train"]["env"].startswith("overgen")
        counted = ("0",) if overgen else ("0", "1")  # the narrow optimum / either side
        share = sum(float(final[f"coord_shared_seed_mean_outcome_{k}"]) for k in counted)
        optimum = 1.0 if overgen else expit(10.0) ** 2 + expit(-10.0) ** 2
        complete[path] = {
            "config": config,
            "primary": share >= 0.9,
            "posthoc": float(final["coord_shared_seed_mean_return"]) / optimum >= 0.9,
            "joint": [float(final["coord_mean_a0_0"]), float(final["coord_mean_a1_0"])],
        }
    return complete, incomplete


def _holm(p: list[float]) -> np.ndarray:
    """Holm's step-down adjustment, by its definition: max_{j <= i} (m - j) p_(j), capped at 1."""
    order = np.argsort(p, kind="stable")
    adjusted = np.maximum.accumulate((len(p) - np.arange(len(p))) * np.asarray(p)[order])
    out = np.empty(len(p))
    out[order] = np.minimum(adjusted, 1.0)
    return out


def test_chapter_06_counts_match_the_committed_evals(run):
    """Every complete run is in one arm; the counts, Wilson intervals and tests recounted."""
    n = _only(run("06_deep_coordination"))
    complete, incomplete = _coordination_runs()
    assert complete, "no complete coordination run is committed"
    assert n["n_runs"] == len(complete) and sorted(n["incomplete"]) == sorted(incomplete)
    seen, counts = [], {}
    for title, panel in n["panels"].items():
        algos = []
        for arm, entry in panel["arms"].items():
            runs = [complete[p] for p in entry["paths"]]
            seen += entry["paths"]
            algos.append(runs[0]["config"]["algo"])
            assert all(r["config"]["algo"] == algos[-1] for r in runs), (title, arm)
            assert all(r["config"]["train"]["env"] == panel["env"] for r in runs)
            assert np.isclose(algos[-1].get("beta", 0.1), panel["beta"])  # MADDPG: stage 1
            assert panel["stage"] == (1 if np.isclose(panel["beta"], 0.1) else 2)
            assert entry["seeds"] == sorted(r["config"]["train"]["seed"] for r in runs)
            assert entry["joint"] == [r["joint"] for r in runs]
            for name, key in (("primary", "primary"), ("post hoc", "posthoc")):
                k = sum(r[key] for r in runs)
                ci = binomtest(k, len(runs)).proportion_ci(method="wilson")
                assert entry[name]["k"] == k and entry["n"] == len(runs), (title, arm, name)
                np.testing.assert_allclose(entry[name]["wilson"], [ci.low, ci.high], atol=1e-12)
                counts[title, arm, name] = (k, len(runs))
        assert all(a != b for i, a in enumerate(algos) for b in algos[:i]), title
    assert sorted(seen) == sorted(complete)  # every complete run exactly once
    for name, family in n["tests"].items():
        stages = {n["panels"][c["panel"]]["stage"] for c in family}
        for stage in stages:
            tests = [c for c in family if n["panels"][c["panel"]]["stage"] == stage]
            p = []
            for c in tests:
                k_ref, n_ref = counts[c["panel"], "vm3ac", name]
                k, m = counts[c["panel"], c["arm"], name]
                p.append(fisher_exact([[k_ref, n_ref - k_ref], [k, m - k]])[1])
            np.testing.assert_allclose([c["p"] for c in tests], p, rtol=1e-9)
            np.testing.assert_allclose([c["p_holm"] for c in tests], _holm(p), rtol=1e-9)
    for (title, arm, name), (k, m) in counts.items():  # the sentences quote these counts
        if name == "primary":
            label = arm.replace("entropy_estimator=", "").replace("n_latent_samples=", "L = ")
            post = counts[title, arm, "post hoc"][0]
            assert any(s.startswith(title) and f"{label} {k}/{m} ({post})" in s
                       for s in n["sentences"]), (title, arm)  # fmt: skip
    for title, panel in n["panels"].items():
        if panel["env"].startswith("overgen"):
            k = sum(counts[title, arm, "primary"][0] for arm in panel["arms"])
            m = sum(counts[title, arm, "primary"][1] for arm in panel["arms"])
            assert f"Of the {m} {panel['env']} seeds, {k} reach" in " ".join(n["sentences"])


def test_chapter_06_landscape_numbers_match_closed_forms(run):
    """The overgen trap (bumps averaged over a uniform partner, by quad) and r* of the game."""
    trap = _only(run("06_deep_coordination"))["trap"]
    (h_n, c_n, s_n), (h_w, c_w, s_w) = (1.0, 0.5, 0.15), (0.5, -0.5, 0.5)  # OvergenEnv
    bump = lambda x, c, s: np.exp(-((x - c) ** 2) / (2 * s**2))  # noqa: E731
    m_n, m_w = (0.5 * quad(bump, -1, 1, args=(c, s))[0] for c, s in ((c_n, s_n), (c_w, s_w)))
    both = lambda x: h_w * bump(x, c_w, s_w) * m_w + h_n * bump(x, c_n, s_n) * m_n  # noqa: E731
    best = minimize_scalar(
        lambda x: -both(x), bounds=(0.0, 1.0), method="bounded", options={"xatol": 1e-10}
    )
    assert trap["wide_at_centre"] == pytest.approx(h_w * m_w, rel=1e-9)
    assert -best.fun - 1e-4 <= trap["narrow_side_max"] <= -best.fun + 1e-12  # grid step 0.01
    assert trap["coordination_optimum"] == pytest.approx(expit(10.0) ** 2 + expit(-10.0) ** 2)
    quoted = {"wide_at_centre": 0.263, "narrow_side_max": 0.225}
    assert {k: _rounded(trap[k], 3) for k in quoted} == quoted
    assert _rounded(trap["coordination_optimum"], 5) == 0.99991


# ------------------------------------------------------------ committed figures
@pytest.mark.parametrize("chapter", CHAPTERS)
def test_committed_figures_are_what_the_chapters_produce(run, chapter):
    """docs/tutorial/figures/ holds each chapter's PNG and the numbers behind it, up to date."""
    produced = run(chapter)
    assert produced, f"{chapter} wrote no numbers"
    for stem, numbers in produced.items():
        assert (FIGURES / f"{stem}.png").is_file(), f"figures/{stem}.png is not committed"
        assert (run.out / f"{stem}.png").is_file(), f"{chapter} wrote no figure {stem}.png"
        committed = json.loads((FIGURES / f"{stem}.json").read_text())
        _assert_same(committed, numbers, stem)


def _assert_same(committed, produced, where: str) -> None:
    """Equal structure; numbers within COMMITTED_RTOL / COMMITTED_ATOL."""
    if isinstance(committed, dict):
        assert isinstance(produced, dict) and committed.keys() == produced.keys(), where
        for k in committed:
            _assert_same(committed[k], produced[k], f"{where}.{k}")
    elif isinstance(committed, list):
        assert isinstance(produced, list) and len(committed) == len(produced), where
        for k, (a, b) in enumerate(zip(committed, produced, strict=True)):
            _assert_same(a, b, f"{where}[{k}]")
    elif isinstance(committed, float) and not isinstance(committed, bool):
        assert produced == pytest.approx(committed, rel=COMMITTED_RTOL, abs=COMMITTED_ATOL), where
    else:
        assert committed == produced, where
