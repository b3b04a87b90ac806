"""vm3ac_ref.envs.coordination: payoffs, optima, tolerances and references against closed forms."""

import math
import types
import warnings

import numpy as np
import pytest
from pettingzoo.test import max_cycles_test, parallel_api_test, parallel_seed_test
from scipy import integrate

from vm3ac_ref import scripted
from vm3ac_ref.envs import coordination as C
from vm3ac_ref.envs.registry import (
    PAPER_ENVS,
    REGISTRY,
    coordination_spec,
    make_array_env,
    make_parallel_env,
)

GAME_NAMES = sorted(n for n, (module, _) in REGISTRY.items() if module == C.__name__)
#: Closed forms evaluated in plain float64 scalars: agreement to rounding of a few operations.
EXACT = 1e-12
#: Gauss-Legendre nodes per dimension for expectations under uniform actions: sigma(10 a) is
#: analytic in a strip of half-width pi / 10 around [-1, 1], where 60 nodes integrate to
#: about 1e-14 (60 and 120 nodes agree to 1e-15 here); the tolerance leaves a margin.
GL_NODES, GL_TOL = 60, 1e-10
#: Scripted returns are computed through the float32 action Box: 0.5, 1 are exact in float32.
SCRIPT_TOL = 1e-12


def sig(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def joint(*rows) -> np.ndarray:
    """One joint action (1, N, A) from N rows."""
    return np.array([rows], dtype=np.float64).reshape(1, len(rows), -1)


def uniform_expectation(f, n_dims: int) -> float:
    """E f(u), u uniform on [-1, 1]^n_dims, by a tensor Gauss-Legendre rule; f: (P, n) -> (P,)."""
    x, w = np.polynomial.legendre.leggauss(GL_NODES)
    grids = np.meshgrid(*([x] * n_dims), indexing="ij")
    weights = np.prod(np.meshgrid(*([w] * n_dims), indexing="ij"), axis=0)
    points = np.stack([g.ravel() for g in grids], axis=1)  # (P, n)
    return float((f(points) * weights.ravel()).sum() / 2**n_dims)


# --------------------------------------------------------------------- the PettingZoo API
@pytest.mark.parametrize("name", GAME_NAMES)
def test_pettingzoo_parallel_api_and_seed_tests(name, capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(make_parallel_env(name), num_cycles=30)
        parallel_seed_test(lambda: make_parallel_env(name), num_cycles=30)
    assert "Passed Parallel API test" in capsys.readouterr().out


@pytest.mark.parametrize("game", sorted(C.GAMES))
def test_pettingzoo_max_cycles_test(game):
    mod = types.SimpleNamespace(
        parallel_env=lambda **kw: C.parallel_env(game, **kw),
        env=lambda **kw: C.env(game=game, **kw),
    )
    max_cycles_test(mod)


def test_registry_names_and_their_games():
    expected = {
        "coordination-n2": (C.CoordinationEnv, 2, 1, 1),
        "coordination-n3": (C.CoordinationEnv, 3, 1, 1),
        "coordination-n2-t10": (C.CoordinationEnv, 2, 1, 10),
        "coordination-n3-t10": (C.CoordinationEnv, 3, 1, 10),
        "overgen-n2": (C.OvergenEnv, 2, 1, 1),
        "overgen-n3": (C.OvergenEnv, 3, 1, 1),
        "meeting-n2": (C.MeetingEnv, 2, 2, 1),
    }
    assert GAME_NAMES == sorted(expected)
    for name, (cls, n, a, t) in expected.items():
        env = make_array_env(name)
        assert type(env.env) is cls
        assert (env.n_agents, env.act_dim, env.obs_dim, env.max_steps) == (n, a, 2, t)


def test_one_step_games_end_by_termination_and_multi_step_by_truncation_at_t():
    env = make_array_env("coordination-n2")
    obs, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs, [[1.0, 0.0], [1.0, 0.0]])
    res = env.step(np.ones((2, 1)))
    assert (res.terminated, res.truncated) == (True, False)  # no bootstrap (D-265)
    env = make_array_env("coordination-n3-t10")
    env.reset(seed=0)
    for t in range(1, 11):
        res = env.step(np.zeros((3, 1)))
        np.testing.assert_array_equal(res.obs[:, 1], np.full(3, np.float32(t / 10)))  # float32 Box
        assert (res.terminated, res.truncated) == (False, t == 10)
    with pytest.raises(RuntimeError, match="ended"):
        env.step(np.zeros((3, 1)))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"game": "poker"}, "game: expected one of"),
        ({"n_agents": 1}, "n_agents: expected an integer >= 2"),
        ({"max_cycles": 0}, "max_cycles: expected an integer >= 1"),
        ({"sharpness": -1.0}, "sharpness"),
        ({"render_mode": "human"}, "render_mode"),
        ({"game": "overgen", "wide": (2.0, -0.5, 0.5)}, "wide height < narrow height"),
        ({"game": "overgen", "wide": (0.5, 0.45, 0.5)}, "covers the wide one's centre"),
        ({"game": "overgen", "narrow": (1.0, 0.5)}, r"\(height, centre, width\)"),
        ({"game": "meeting", "width": 0.0}, "width"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        C.parallel_env(**kwargs)


def test_a_wrong_action_raises():
    env = C.parallel_env("meeting")
    env.reset()
    with pytest.raises(ValueError, match="shape"):
        env.step({a: np.zeros(1) for a in env.agents})
    with pytest.raises(ValueError, match="finite"):
        env.step({a: np.array([np.nan, 0.0]) for a in env.agents})


# ----------------------------------------------------------------- the coordination game
K = C.SHARPNESS


@pytest.mark.parametrize(
    "a", [(0.3, -0.2), (1.0, 1.0), (-1.0, -1.0), (0.0, 0.0), (1.0, -1.0), (0.05, 0.7)]
)
def test_coordination_payoff_at_chosen_points_n2(a):
    want = sig(K * a[0]) * sig(K * a[1]) + sig(-K * a[0]) * sig(-K * a[1])
    got = C.coordination_payoff(joint(*a))
    assert got.shape == (1,) and got[0] == pytest.approx(want, abs=EXACT)


def test_coordination_payoff_n3_and_extreme_sharpness_stay_finite():
    a = (0.2, 0.4, -0.1)
    want = math.prod(sig(K * x) for x in a) + math.prod(sig(-K * x) for x in a)
    assert C.coordination_payoff(joint(*a))[0] == pytest.approx(want, abs=EXACT)
    r = C.coordination_payoff(joint(1.0, -1.0, 1.0), sharpness=1e4)
    assert np.isfinite(r).all() and r[0] == 0.0


@pytest.mark.parametrize("n", [2, 3])
def test_coordination_optima_are_the_two_corners_by_brute_force(n):
    grid = np.linspace(-1.0, 1.0, 41)
    points = np.stack(np.meshgrid(*([grid] * n), indexing="ij"), axis=-1).reshape(-1, n, 1)
    r = C.coordination_payoff(points)  # (P,)
    best = sig(K) ** n + sig(-K) ** n
    assert r.max() == pytest.approx(best, abs=EXACT)
    winners = points[r >= best - EXACT][:, :, 0]  # the grid contains the corners
    np.testing.assert_array_equal(np.sort(winners.sum(axis=1)), [-n, n])
    spec = coordination_spec(f"coordination-n{n}")
    np.testing.assert_allclose(spec.optimum_rewards, [best, best], atol=EXACT)


@pytest.mark.parametrize("n", [2, 3])
def test_coordination_uniform_and_zero_play_earn_two_to_the_one_minus_n(n):
    assert C.coordination_payoff(np.zeros((1, n, 1)))[0] == pytest.approx(2.0 ** (1 - n))
    mean = uniform_expectation(lambda u: C.coordination_payoff(u[:, :, None]), n)
    assert mean == pytest.approx(2.0 ** (1 - n), abs=GL_TOL)


@pytest.mark.parametrize("n", [2, 3])
def test_coordination_tolerance_box_pays_at_least_its_corner(n):
    spec = coordination_spec(f"coordination-n{n}")
    inside = np.stack(np.meshgrid(*([np.linspace(0.5, 1.0, 11)] * n)), axis=-1).reshape(-1, n, 1)
    r = C.coordination_payoff(inside)
    corner = sig(0.5 * K) ** n + sig(-0.5 * K) ** n  # the box's worst point
    assert r.min() == pytest.approx(corner, abs=EXACT)
    assert (spec.outcome(inside) == 0).all() and (spec.outcome(-inside) == 1).all()


# ------------------------------------------------------ relative overgeneralization
H_N, C_N, S_N = C.NARROW
H_W, C_W, S_W = C.WIDE


def overgen_by_hand(a: tuple) -> float:
    d_n = sum((x - C_N) ** 2 for x in a)
    d_w = sum((x - C_W) ** 2 for x in a)
    return max(H_N * math.exp(-d_n / (2 * S_N**2)), H_W * math.exp(-d_w / (2 * S_W**2)))


@pytest.mark.parametrize(
    "a", [(0.5, 0.5), (-0.5, -0.5), (0.0, 0.0), (0.45, 0.6), (-0.9, 0.2), (0.5, -0.5, 0.1)]
)
def test_overgen_payoff_at_chosen_points(a):
    env = C.OvergenEnv(n_agents=len(a))
    assert env.payoff(joint(*a))[0] == pytest.approx(overgen_by_hand(a), abs=EXACT)


@pytest.mark.parametrize("n", [2, 3])
def test_overgen_optimum_and_wide_local_optimum(n):
    env = C.OvergenEnv(n_agents=n)
    spec = env.coordination_spec()
    np.testing.assert_array_equal(spec.optimum_rewards, [H_N, H_W])
    assert spec.optimum_names == ("narrow", "wide")
    # global: a grid never beats the narrow centre
    grid = np.linspace(-1.0, 1.0, 41)
    points = np.stack(np.meshgrid(*([grid] * n), indexing="ij"), axis=-1).reshape(-1, n, 1)
    assert env.payoff(points).max() == H_N
    # local: every point of a small cube around the wide centre pays less
    rng = np.random.default_rng(0)
    near = spec.optima[1] + rng.uniform(-0.05, 0.05, size=(500, n, 1))
    assert env.payoff(near).max() < H_W


@pytest.mark.parametrize("n", [2, 3])
def test_overgen_narrow_tolerance_box_beats_the_wide_optimum(n):
    spec = coordination_spec(f"overgen-n{n}")
    np.testing.assert_array_equal(spec.tolerance, [S_N / 2, S_W / 2])
    corner = spec.optima[0] + S_N / 2  # (N, 1), the box's worst point
    r = spec.payoff(corner[None])[0]
    assert r == pytest.approx(H_N * math.exp(-n / 8), abs=EXACT)
    assert r > H_W
    assert spec.outcome(corner[None])[0] == 0
    assert spec.outcome((corner + 1e-9)[None])[0] == -1


def averaged_reward_by_integration(n: int, a_i: float) -> float:
    """R(a_i) = E over partners uniform on [-1, 1] of r (by hand), by scipy quadrature."""
    if n == 2:
        f = lambda a2: overgen_by_hand((a_i, a2))  # noqa: E731
        return integrate.quad(f, -1, 1, points=[C_W, C_N], epsabs=1e-12, limit=200)[0] / 2
    g = lambda a3, a2: overgen_by_hand((a_i, a2, a3))  # noqa: E731
    return integrate.dblquad(g, -1, 1, -1, 1, epsabs=1e-9)[0] / 4


def test_partner_mean_against_quadrature():
    for c, s in [(C_N, S_N), (C_W, S_W), (0.9, 0.3)]:
        bump = lambda x, c=c, s=s: math.exp(-((x - c) ** 2) / (2 * s * s))  # noqa: E731
        want = integrate.quad(bump, -1, 1)[0] / 2
        got = C.overgen_partner_mean(np.array([c]), np.array([s]))[0]
        assert got == pytest.approx(want, abs=1e-12)


#: Quadrature of R: scipy's quad/dblquad at epsabs 1e-12 / 1e-9, with margin.
QUAD_TOL = 1e-7


@pytest.mark.parametrize("n", [2, 3])
def test_averaging_learner_prefers_the_wide_basin(n):
    env = C.OvergenEnv(n_agents=n)
    points = [-0.9, -0.6, C_W, -0.4, -0.1, 0.1, 0.35, C_N, 0.65, 0.9]
    if n == 3:  # a double integral per point: fewer points
        points = [-0.6, C_W, -0.4, 0.1, C_N]
    exact = np.array([averaged_reward_by_integration(n, a) for a in points])
    w, v = env.averaged_bounds(np.array(points))
    assert np.all(exact >= np.maximum(w, v) - QUAD_TOL)
    assert np.all(exact <= w + v + QUAD_TOL)
    # the preferred action: c_w, and the wide basin beats anything on the narrow side
    i_w, i_n = points.index(C_W), points.index(C_N)
    assert points[int(np.argmax(exact))] == C_W
    assert exact[i_w] == pytest.approx(w[i_w], abs=QUAD_TOL)  # R(c_w) = h_w m_w^(N-1)
    x = np.linspace(0.0, 1.0, 2001)
    w_x, v_x = env.averaged_bounds(x)
    assert exact[i_w] > (w_x + v_x).max()
    # the documented values (docstring of OvergenEnv)
    want = {2: (0.263, 0.225, 0.218), 3: (0.139, 0.084, 0.054)}[n]
    got = (exact[i_w], (w_x + v_x).max(), exact[i_n])
    np.testing.assert_allclose(got, want, atol=6e-4)


def test_averaging_learners_optimum_is_the_wide_centre_to_1e9():
    # a scalar optimisation of the upper and lower bounds, which agree near c_w
    from scipy.optimize import minimize_scalar

    for n in (2, 3):
        env = C.OvergenEnv(n_agents=n)
        upper = minimize_scalar(
            lambda a, env=env: -float(np.sum(env.averaged_bounds(np.array([a])))),
            bounds=(-1, 0),
            method="bounded",
        )
        assert abs(upper.x - C_W) < 1e-5  # the bounded Brent search's own tolerance
        w, v = env.averaged_bounds(np.array([C_W]))
        assert v[0] < 1e-9 * w[0]


# ---------------------------------------------------------------------- the meeting game
W = C.MEETING_WIDTH


def test_meeting_payoff_closed_forms():
    q0, q1 = C.GOALS
    env = C.MeetingEnv()
    assert env.payoff(joint(q0, q0))[0] == 1.0 and env.payoff(joint(q1, q1))[0] == 1.0
    assert env.payoff(joint(q0, q1))[0] == pytest.approx(math.exp(-8.0), rel=EXACT)
    assert env.payoff(joint((0, 0), (0, 0)))[0] == pytest.approx(math.exp(-4.0), rel=EXACT)
    a, b = (0.3, 0.2), (0.6, -0.1)
    d0 = sum((x - y) ** 2 for p in (a, b) for x, y in zip(p, q0, strict=True))
    d1 = sum((x - y) ** 2 for p in (a, b) for x, y in zip(p, q1, strict=True))
    want = math.exp(-min(d0, d1) / (2 * W * W))
    assert env.payoff(joint(a, b))[0] == pytest.approx(want, rel=EXACT)


def test_meeting_tolerance_box_and_outcomes():
    spec = coordination_spec("meeting-n2")
    q0 = np.array(C.GOALS[0])
    corner = np.stack([q0 + 0.1, q0 - 0.1])[None]  # (1, 2, 2)
    assert spec.outcome(corner)[0] == 0
    assert spec.payoff(corner)[0] == pytest.approx(math.exp(-0.32), rel=EXACT)
    assert spec.outcome(np.stack([q0 + 0.1001, q0])[None])[0] == -1
    np.testing.assert_array_equal(spec.discretise(np.array([[C.GOALS[0], C.GOALS[1]]])), [[0, 1]])


# ------------------------------------------------------------------ spec and outcomes
def test_coordination_spec_from_names_envs_and_kwargs():
    by_name = coordination_spec("coordination-n3-t10")
    assert (by_name.game, by_name.n_agents, by_name.act_dim, by_name.horizon) == (
        "coordination",
        3,
        1,
        10,
    )
    np.testing.assert_allclose(by_name.optimum_returns, 10 * by_name.optimum_rewards)
    for built in (make_array_env("overgen-n2"), make_parallel_env("overgen-n2")):
        assert coordination_spec(built).as_dict() == coordination_spec("overgen-n2").as_dict()
    aec = C.env(game="meeting")
    assert coordination_spec(aec).game == "meeting"
    assert coordination_spec("coordination-n2", n_agents=4).optima.shape == (2, 4, 1)
    assert coordination_spec("coordination-n2", sharpness=2.0).optimum_rewards[0] == (
        pytest.approx(sig(2.0) ** 2 + sig(-2.0) ** 2, abs=EXACT)
    )
    for name in PAPER_ENVS:
        assert coordination_spec(name) is None
    assert coordination_spec(make_array_env("cn3")) is None
    with pytest.raises(ValueError, match="unknown environment"):
        coordination_spec("coordination-n9")
    with pytest.raises(ValueError, match="need a name"):
        coordination_spec(make_parallel_env("overgen-n2"), n_agents=3)


def test_outcome_and_discretise_against_hand_labels():
    spec = coordination_spec("coordination-n2")
    actions = np.array(
        [[[0.9], [0.5]], [[-0.5], [-1.0]], [[0.9], [0.49]], [[0.9], [-0.9]], [[0.0], [0.0]]]
    )  # (5, 2, 1)
    np.testing.assert_array_equal(spec.outcome(actions), [0, 1, -1, -1, -1])
    np.testing.assert_array_equal(
        spec.discretise(actions), [[0, 0], [1, 1], [0, 0], [0, 1], [0, 0]]
    )
    assert spec.outcome(actions).dtype == np.int64


@pytest.mark.parametrize(
    ("actions", "match"),
    [
        (np.zeros((4, 3, 1)), r"shape \(M, N=2, A=1\)"),
        (np.zeros((2, 1)), r"shape \(M, N=2, A=1\)"),
        (np.full((1, 2, 1), np.nan), "finite"),
        ([[[0.0], [0.0]]], "numpy array"),
    ],
)
def test_outcome_refuses_bad_actions(actions, match):
    with pytest.raises(ValueError, match=match):
        coordination_spec("coordination-n2").outcome(actions)


def test_spec_arrays_are_read_only_and_overlapping_boxes_are_refused():
    spec = coordination_spec("overgen-n2")
    with pytest.raises(ValueError, match="read-only"):
        spec.optima[0, 0, 0] = 3.0
    fields = {**spec.__dict__, "tolerance": np.array([0.6, 0.5])}
    with pytest.raises(ValueError, match="overlap"):
        type(spec)(**fields)
    with pytest.raises(ValueError, match="optima: expected shape"):
        type(spec)(**{**spec.__dict__, "optima": np.zeros((2, 3, 1))})


# -------------------------------------------------------------- scripted references
def baseline_return(name: str, policy: str, episodes: int = 4) -> np.ndarray:
    return scripted.baseline(name, policy, episodes, seed=0).returns


@pytest.mark.parametrize("n", [2, 3])
def test_scripted_references_of_the_coordination_game(n):
    best, split = (
        sig(K) ** n + sig(-K) ** n,
        sig(K) * sig(-K) ** (n - 1) + sig(-K) * sig(K) ** (n - 1),
    )
    for horizon, name in ((1, f"coordination-n{n}"), (10, f"coordination-n{n}-t10")):
        for policy, want in [
            ("optimum", best), ("script", best), ("competing", best), ("miscoordination", split),
            ("zero", 2.0 ** (1 - n)),
        ]:  # fmt: skip
            np.testing.assert_allclose(baseline_return(name, policy), horizon * want, atol=1e-9)


def test_scripted_references_of_overgen_and_meeting():
    for n in (2, 3):
        name = f"overgen-n{n}"
        np.testing.assert_allclose(baseline_return(name, "optimum"), H_N, atol=SCRIPT_TOL)
        np.testing.assert_allclose(baseline_return(name, "competing"), H_W, atol=SCRIPT_TOL)
        mis = overgen_by_hand((C_N,) + (C_W,) * (n - 1))
        np.testing.assert_allclose(baseline_return(name, "miscoordination"), mis, atol=SCRIPT_TOL)
        zero = overgen_by_hand((0.0,) * n)
        np.testing.assert_allclose(baseline_return(name, "zero"), zero, atol=SCRIPT_TOL)
    np.testing.assert_allclose(baseline_return("meeting-n2", "optimum"), 1.0, atol=SCRIPT_TOL)
    np.testing.assert_allclose(baseline_return("meeting-n2", "competing"), 1.0, atol=SCRIPT_TOL)
    mis = baseline_return("meeting-n2", "miscoordination")
    np.testing.assert_allclose(mis, math.exp(-8.0), rtol=1e-9)


#: Monte-Carlo references: M episodes of a return bounded in [0, 1]; 5 standard errors.
MC_EPISODES = 800


@pytest.mark.parametrize(
    ("name", "want"),
    [
        ("coordination-n2", 0.5),  # 2^(1-N), the tabular independent-latent value
        ("coordination-n3", 0.25),
        ("meeting-n2", (1 + math.exp(-8.0)) / 2),
    ],
)
def test_independent_choice_earns_its_closed_form(name, want):
    r = baseline_return(name, "independent", MC_EPISODES)
    assert abs(r.mean() - want) < 5 * r.std() / math.sqrt(MC_EPISODES)
    spec = coordination_spec(name)
    hits = np.isin(np.round(r, 6), np.round(spec.optimum_rewards, 6)).mean()
    assert abs(hits - 2.0 ** (1 - spec.n_agents)) < 5 * 0.5 / math.sqrt(MC_EPISODES)


def test_random_reference_of_the_coordination_game_is_two_to_the_one_minus_n():
    r = baseline_return("coordination-n2", "random", MC_EPISODES)
    assert abs(r.mean() - 0.5) < 5 * r.std() / math.sqrt(MC_EPISODES)


def test_references_are_refused_on_the_papers_environments():
    with pytest.raises(ValueError, match="only for the coordination games"):
        scripted.baseline("pp3", "competing", 1)
