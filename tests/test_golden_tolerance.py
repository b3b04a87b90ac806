"""Tests of the tolerance bounds of golden compare (vm3ac_ref.golden.tolerance; D-230, D-236).

Evidence: the damped count G_tau(n) against a plain loop over the
averages; the target bound against its recursion iterated by hand; the
per-average rounding constant against every association of a float32
Polyak average evaluated on random operands, with the exact average in
float64; the accumulation of two float32 associations simulated over
thousands of averages (the situation of a 251-update trace, without a
port), where the former constant tolerance fails and the bound holds; the
other classes' rules from their documented formulas.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vm3ac_ref import golden
from vm3ac_ref.golden import tolerance
from vm3ac_ref.optim import AdamConfig

U = 2.0**-24  # float32's unit roundoff, written out
TAUS = (0.005, 0.001, 0.05, 0.3, 0.7, 1.0)
OLD_TARGET = (16 * U, 4 * U)  # format 1.2's constant float32 target tolerance (D-189)


@pytest.mark.parametrize("tau", TAUS)
def test_polyak_gain_is_the_damped_count_of_averages(tau):
    """G_tau(n) = sum_{j < n} (1 - tau)^j by a loop; G = 1 at n = 1 and < 1 / tau always."""
    for n in (1, 2, 3, 138, 251, 5000):
        expected = sum((1.0 - tau) ** j for j in range(n))
        assert golden.polyak_gain(tau, n) == pytest.approx(expected, rel=1e-12)
        assert golden.polyak_gain(tau, n) <= 1.0 / tau * (1 + 1e-12)
    assert golden.polyak_gain(tau, 1) == 1.0
    with pytest.raises(ValueError, match="tau"):
        golden.polyak_gain(tau, 0)


@pytest.mark.parametrize("tau", TAUS)
def test_target_bound_is_its_recursion(tau):
    """e(n + 1) = (1 - tau) e(n) + tau tol_online + 6 U (|r| + 1), e(0) = 0, iterated by hand."""
    rtol_online, atol_online = tolerance.ADAM_AMPLIFIED
    e_rel, e_abs = 0.0, 0.0
    for n in range(1, 400):
        e_rel = (1 - tau) * e_rel + tau * rtol_online + 6 * U
        e_abs = (1 - tau) * e_abs + tau * atol_online + 6 * U
        assert golden.target_tolerance(tau, n) == pytest.approx((e_rel, e_abs), rel=1e-10)


def _associations(P: np.ndarray, T: np.ndarray, tau: float) -> dict[str, np.ndarray]:
    """Every way a port writes the float32 average tau P + (1 - tau) T (D-230).

    ``torch.lerp(T, P, w)`` is ``T + w (P - T)`` for w < 0.5 and ``P - (1 -
    w) (P - T)`` otherwise (possibly fused: one rounding fewer).
    """
    f = np.float32
    t32, c64, c32 = f(tau), f(1.0 - tau), f(1) - f(tau)  # 1 - tau rounded either way
    out = {
        "reference (tau P + (1 - tau) T)": t32 * P + c64 * T,
        "1 - tau in float32": t32 * P + c32 * T,
        "(1 - tau) T + tau P": c64 * T + t32 * P,
    }
    lerp = T + t32 * (P - T) if tau < 0.5 else P - c64 * (P - T)
    return out | {"T + tau (P - T), lerp's form": lerp}


@pytest.mark.parametrize("tau", TAUS)
def test_each_association_is_within_three_roundings_of_the_exact_average(tau):
    """|fl(average) - exact| <= 3 U max(|P|, |T|), so two correct ports differ by <= 6 U max(...).

    Operands: float32 targets of magnitude 1e-3..10 and online values that
    differ from them by up to 30% (a target lags its online net by a few
    Adam steps); the exact average in float64 (exact to 1e-16).
    """
    rng = np.random.default_rng(0)
    T = (rng.standard_normal(200_000) * 10.0 ** rng.uniform(-3, 1, 200_000)).astype(np.float32)
    P = (T * (1 + rng.uniform(-0.3, 0.3, T.size)) + rng.normal(0, 1e-3, T.size)).astype(np.float32)
    exact = tau * P.astype(np.float64) + (1 - tau) * T.astype(np.float64)
    scale = np.maximum(np.abs(P), np.abs(T)).astype(np.float64)
    for name, value in _associations(P, T, tau).items():
        assert value.dtype == np.float32, name
        worst = (np.abs(value.astype(np.float64) - exact) / scale).max()
        assert worst <= 3 * U, (name, worst / U)
    assert tolerance.POLYAK_ROUNDING == 6 * U


def _simulate(tau: float, n: int, lr: float, rng) -> tuple[np.ndarray, ...]:
    """Two float32 targets of one online parameter path: the doc's average and the rearranged.

    The online parameters take Adam-like steps of size lr (random signs
    with a drift), identical for both: the difference is the targets' own
    rounding, accumulated.  Returns per average the two targets' difference
    and the reference target.
    """
    f = np.float32
    p = rng.uniform(-0.5, 0.5, 4096).astype(f)
    t_ref, t_alt = p.copy(), p.copy()
    diffs, refs = [], []
    for _ in range(n):
        p = (p - f(lr) * np.sign(rng.standard_normal(p.size) + 0.3).astype(f)).astype(f)
        t_ref = f(tau) * p + f(1.0 - tau) * t_ref
        t_alt = t_alt + f(tau) * (p - t_alt)
        diffs.append(np.abs(t_alt.astype(np.float64) - t_ref))
        refs.append(np.abs(t_ref.astype(np.float64)))
    return np.array(diffs), np.array(refs)


@pytest.mark.parametrize("tau, n, old_fails", [(0.005, 400, True), (0.05, 200, False)])
def test_accumulated_rounding_stays_within_the_bound(tau, n, old_fails):
    """The issue-23 failure without a port: the rearranged average drifts from the doc's.

    Over n averages (beyond 1 / tau, where G_tau saturates) the difference
    stays within ``target_tolerance(tau, k)`` at every k.  At the presets'
    tau = 0.005 it exceeds the former constant (16 U, 4 U), as a correct
    port's did on a 251-update trace; at tau = 0.05 it saturates below it.
    """
    diffs, refs = _simulate(tau, n, 3e-4, np.random.default_rng(1))
    worst_bound, worst_old = 0.0, 0.0
    for k in range(n):
        rtol, atol = golden.target_tolerance(tau, k + 1, (0.0, 0.0))  # rounding only
        worst_bound = max(worst_bound, (diffs[k] / (atol + rtol * refs[k])).max())
        worst_old = max(worst_old, (diffs[k] / (OLD_TARGET[1] + OLD_TARGET[0] * refs[k])).max())
    assert worst_bound <= 1.0
    assert (worst_old > 1.0) == old_fails


def test_tolerance_classes_follow_their_documented_rules():
    """Each float32 class by its formula (D-189, D-230, D-236); float64 constant; ints exact."""
    sc = golden.Scales(act_dim=4, tau=0.005, log_std_width=7.0)
    G3 = sum(0.995**j for j in range(3))
    expected = (G3 * (0.005 * 1e-3 + 6 * U), G3 * (0.005 * 1e-5 + 6 * U))
    name = "update/2/after/target/v/W0"
    got = golden.tolerance_for("after/target/v/W0", "float32", None, name, sc)
    assert got == pytest.approx(expected, rel=1e-12)
    per_episode = golden.tolerance_for(
        "before/target/q/b1", "float32", None, "update/9/before/target/q/b1", sc, n_polyak=0
    )
    assert per_episode == pytest.approx((0.005 * 1e-3 + 6 * U, 0.005 * 1e-5 + 6 * U))  # n >= 1
    adam = ("grad/actor/policy/W0", "after/critic/q/W1", "before/adam_m/actor/policy/b0")
    for kind in (*adam, "latent_step/after/latent/zpol/W0"):
        assert golden.tolerance_for(kind, "float32", None, f"update/4/{kind}", sc) == (1e-3, 1e-5)
    late = golden.tolerance_for("after/critic/q/W1", "float32", None, "update/9999/after/x", sc)
    assert late == (2 * U * 10000, 1e-5)  # p - step rounds once per update: 2 n U > 1e-3
    log_pi = golden.tolerance_for("actor/log_pi", "float32", None, "update/2/actor/log_pi", sc)
    assert log_pi == (32 * U, 5 * U * 4 * 3 * 7.0)
    assert golden.tolerance_for("actor/q1", "float32", None, "update/2/actor/q1", sc) == (
        16 * U,
        12 * U * 4 * 3,
    )
    assert golden.tolerance_for("reward", "float32", None, "env/7/reward", sc) == (16 * U, 48 * U)
    assert golden.tolerance_for("after/target/v/W0", "float64", None, "update/2/x", sc) == (
        1e-9,
        1e-12,
    )
    assert golden.tolerance_for("replay/indices", "int64") == (0.0, 0.0)
    with pytest.raises(ValueError, match="needs tau"):
        golden.tolerance_for("after/target/v/W0", "float32", None, "update/0/after/target/v/W0")


def test_the_constants_cover_what_they_do_not_scale():
    """Adam's moments (damped by beta1, beta2) and float64 stay below their constants for every n.

    Per update each moment rounds about 3 U per implementation; damped by
    beta it accumulates to at most 6 U / (1 - beta): below 1e-3 for the
    torch-default betas (D-04).  In float64 the target rounding bound
    6 U64 / tau is below the constant 1e-9 for tau >= 1e-5.
    """
    adam = AdamConfig()
    for beta in (adam.beta1, adam.beta2):
        assert 6 * U / (1 - beta) < tolerance.ADAM_AMPLIFIED[0]
    assert 6 * 2.0**-53 / 1e-5 < 1e-9


def test_scales_read_from_a_manifest():
    """A, tau and the clamp width W = max(|lo|, |hi|, hi - lo) (7 at the presets' [-5, 2])."""
    man = {"dims": {"act_dim": 2}, "config": {"algo": {"tau": 0.01, "log_std_min": -5.0,
                                                       "log_std_max": 2.0}}}  # fmt: skip
    assert golden.Scales.of(man) == golden.Scales(2, 0.01, 7.0)
    man["config"]["algo"] = {"tau": 0.01}  # MADDPG: no clamp
    assert golden.Scales.of(man).log_std_width is None
    assert math.isclose(golden.polyak_gain(0.01, 10**6), 100.0)
