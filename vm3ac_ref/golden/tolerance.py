"""The tolerances of ``golden compare``: per dtype and kind class, as bounds (D-134, D-189, D-230).

NumPy and the standard library only (a porter's compare loads nothing of the
algorithms).  An element passes when ``|c - r| <= atol + rtol |r|``, where
``r`` is the **reference's** value (D-232): the rule is asymmetric on
purpose, a candidate cannot widen its own tolerance by being large.

Per dtype the kind classes are tried in order and the first whose glob
matches a kind gives its rule.  Three float32 classes accumulate over a
trace, and their tolerance is a stated bound in the number of updates n a
tensor has been through (D-230), not a constant:

* targets: a Polyak average per update, damped by ``1 - tau`` each later
  update, of online parameters that carry their own (Adam-class)
  tolerance: ``G_tau(n) ((tau RTOL_ADAM + 6 U) |r| + tau ATOL_ADAM + 6 U)``
  with ``G_tau(n) = (1 - (1 - tau)^n) / tau`` (:func:`target_tolerance`);
* Adam-moved parameters: rounding of ``p - step`` accumulates undamped,
  ``rtol = max(RTOL_ADAM, 2 n U)`` (the moments are damped by beta1 and
  beta2 and stay below the constant for every n);
* values: one forward pass from parameters carrying k chained steps,
  ``atol = 12 U A (k + 1)`` (D-189); log pi, whose A terms are as large as
  the log-std clamp's width W = ``max(|lo|, |hi|, hi - lo)`` (7 at the
  presets), ``atol = 5 U A (k + 1) W`` (D-236).
"""

from __future__ import annotations

import fnmatch
import math
from collections.abc import Mapping
from dataclasses import dataclass

U32 = 2.0**-24  # float32's unit roundoff (half an ulp of 1)
ADAM_AMPLIFIED = (1e-3, 1e-5)  # (rtol, atol) of gradients, moments, Adam-moved parameters
# D-230: one Polyak average of any correct association (tau P + (1 - tau) T, T + tau (P - T),
# torch.lerp; tau and 1 - tau rounded to float32 either way) is within 3 U max(|P|, |T|) of
# the exact average, so two correct implementations differ by at most 6 U max(|P|, |T|),
# and max(|P|, |T|) <= |r| + 1: 6 U on |r| and 6 U absolute per average.
POLYAK_ROUNDING = 6 * U32
# D-230: each Adam step rounds p - step once per implementation (|p| ~ |r|).
ADAM_STEP_ROUNDING = 2 * U32
DTYPE_NAMES = ("float64", "float32", "int64")  # --tol patterns that name a dtype, not a kind
FLOAT_DTYPES = ("float64", "float32")  # the dtypes a tolerance applies to (integers are exact)
EXACT = (0.0, 0.0)  # integers (counters, indices, latents) compare exactly


@dataclass(frozen=True)
class ToleranceClass:
    """One row of the tolerance table: kind globs, base ``(rtol, atol)`` and how it scales.

    ``rule`` is ``"constant"`` (as given), ``"values"`` (atol times
    ``A (k + 1)``), ``"adam"`` (rtol at least ``2 n U``) or ``"targets"``
    (the Polyak bound of :func:`target_tolerance`; ``rtol, atol`` are then
    the online parameters' tolerance it averages).
    """

    name: str
    globs: tuple[str, ...]
    rtol: float
    atol: float
    rule: str
    reason: str

    def matches(self, kind: str) -> bool:
        return any(fnmatch.fnmatchcase(kind, g) for g in self.globs)


TOLERANCES: dict[str, tuple[ToleranceClass, ...]] = {
    "float64": (
        ToleranceClass(
            "all", ("*",), 1e-9, 1e-12, "constant",
            "summation order and libm rounding only; above every accumulation bound (D-230)",
        ),
    ),
    "float32": (
        ToleranceClass(
            "targets", ("*before/target/*", "*after/target/*"), *ADAM_AMPLIFIED, "targets",
            "n Polyak averages of online parameters, damped by 1 - tau (D-230)",
        ),
        ToleranceClass(
            "adam", ("grad/*", "*/grad/*", "*before/*", "*after/*"), *ADAM_AMPLIFIED, "adam",
            "Adam amplifies rounding of gradients near eps (D-189); p - step rounds n times",
        ),
        ToleranceClass(
            "log_pi", ("actor/log_pi",), 32 * U32, 5 * U32, "log_pi",
            "A terms of magnitude up to the log-std clamp's width W, each rounded (D-236)",
        ),
        ToleranceClass(
            "values", ("*",), 16 * U32, 12 * U32, "values",
            "one forward pass of O(1) values; k chained steps (D-189)",
        ),
    ),
}  # fmt: skip


def polyak_gain(tau: float, n: int) -> float:
    """``G_tau(n) = sum_{j < n} (1 - tau)^j = (1 - (1 - tau)^n) / tau`` (n >= 1, 0 < tau <= 1).

    The damped count of Polyak averages: an error made at an average is
    multiplied by ``1 - tau`` at each later one.  ``G = 1`` at n = 1, ``~n``
    while ``n tau << 1``, and ``< 1 / tau`` for every n.
    """
    if not 0.0 < tau <= 1.0 or n < 1:
        raise ValueError(f"polyak_gain: expected 0 < tau <= 1 and n >= 1, got {tau}, {n}")
    if tau == 1.0:
        return 1.0
    return -math.expm1(n * math.log1p(-tau)) / tau


def target_tolerance(tau: float, n: int, online=ADAM_AMPLIFIED) -> tuple[float, float]:
    """``(rtol, atol)`` of a float32 target tensor after n Polyak averages (D-230).

    With e(n) the target's error bound after n averages: ``e(n + 1) = (1 -
    tau) e(n) + tau tol_online + POLYAK_ROUNDING (|r| + 1)``, e(0) = 0 (the
    target starts as a copy of the online net), so
    ``e(n) = G_tau(n) ((tau rtol_online + 6 U) |r| + tau atol_online + 6 U)``.
    It assumes the online parameter and its target have about the same
    magnitude (they differ by the last ~1 / tau Adam steps).
    """
    gain = polyak_gain(tau, max(int(n), 1))
    rtol_online, atol_online = online
    rtol = gain * (tau * rtol_online + POLYAK_ROUNDING)
    return rtol, gain * (tau * atol_online + POLYAK_ROUNDING)


def step_index(name: str) -> tuple[str, int]:
    """``("update", k)`` for ``update/<k>/...``, ``("env", t)`` for ``env/<t>/...``; ``("", 0)``."""
    head, _, rest = name.partition("/")
    index = rest.split("/")[0]
    if head in ("update", "env") and index.isdigit():
        return head, int(index)
    return "", 0


@dataclass(frozen=True)
class Scales:
    """What a trace's tolerances scale with (from its manifest, D-230, D-236).

    ``act_dim`` A; ``tau`` the Polyak rate; ``log_std_width`` W =
    ``max(|lo|, |hi|, hi - lo)`` of the log-std clamp ``[lo, hi]`` (None
    where the algorithm has none, MADDPG).
    """

    act_dim: int = 1
    tau: float | None = None
    log_std_width: float | None = None

    @classmethod
    def of(cls, man: Mapping) -> Scales:
        """The scales of a (checked) manifest."""
        algo = man["config"]["algo"]
        lo, hi = algo.get("log_std_min"), algo.get("log_std_max")
        width = None if lo is None or hi is None else max(abs(lo), abs(hi), hi - lo)
        return cls(int(man["dims"]["act_dim"]), float(algo["tau"]), width)


def _scaled(cls: ToleranceClass, name: str, scales: Scales, n_polyak) -> tuple[float, float]:
    """The class's ``(rtol, atol)`` scaled for the tensor ``name`` (module docstring)."""
    head, k = step_index(name)
    steps = (k if head == "update" else 0) + 1  # D-189: env/* kinds count as k = 0
    if cls.rule == "values":
        return cls.rtol, cls.atol * max(scales.act_dim, 1) * steps
    if cls.rule == "log_pi":  # D-236: W = 7 at the presets' clamp [-5, 2]
        width = 1.0 if scales.log_std_width is None else max(scales.log_std_width, 1.0)
        return cls.rtol, cls.atol * max(scales.act_dim, 1) * steps * width
    if cls.rule == "adam":  # n = k + 1 updates (t + 1 bounds the latent steps of env/<t>)
        return max(cls.rtol, ADAM_STEP_ROUNDING * (k + 1)), cls.atol
    if cls.rule == "targets":
        if scales.tau is None:
            raise ValueError(f"tolerance of {name or cls.name}: a target's tolerance needs tau")
        n = k + 1 if n_polyak is None else n_polyak
        return target_tolerance(scales.tau, n, (cls.rtol, cls.atol))
    return cls.rtol, cls.atol


def resolve(kind: str, dtype: str, overrides=None):
    """``(source, rule)`` of ``kind`` by the precedence of :func:`tolerance_for` (D-233).

    ``rule`` is an override's ``(rtol, atol)``, a :class:`ToleranceClass`
    or None (exact); ``source`` names it: ``"--tol PATTERN"``, ``"<dtype>
    <class>"`` or ``"exact"``.
    """
    if dtype not in FLOAT_DTYPES:  # integers (counters, indices, latents): exact, always
        return "exact", None
    overrides = overrides or {}
    for pattern, tol in overrides.items():
        if pattern not in DTYPE_NAMES and fnmatch.fnmatchcase(kind, pattern):
            return f"--tol {pattern}", tuple(tol)
    if dtype in overrides:
        return f"--tol {dtype}", tuple(overrides[dtype])
    cls = next((c for c in TOLERANCES.get(dtype, ()) if c.matches(kind)), None)
    return ("exact", None) if cls is None else (f"{dtype} {cls.name}", cls)


def scaled(rule, name: str, scales: Scales, n_polyak=None) -> tuple[float, float]:
    """``(rtol, atol)`` of a tensor from its :func:`resolve` rule (overrides apply as given)."""
    if rule is None:
        return EXACT
    if isinstance(rule, tuple):
        return rule
    return _scaled(rule, name, scales, n_polyak)


def tolerance_for(
    kind: str,
    dtype: str,
    overrides: Mapping[str, tuple[float, float]] | None = None,
    name: str = "",
    scales: Scales | None = None,
    n_polyak: int | None = None,
) -> tuple[float, float]:
    """``(rtol, atol)`` of a tensor of ``kind`` and ``dtype`` named ``name`` (D-134, D-230, D-233).

    Precedence: the ``overrides`` whose pattern is a kind glob, in the
    order given (the first that matches ``kind`` wins); then an override
    naming ``dtype``; then the first class of ``TOLERANCES[dtype]`` whose
    glob matches.  Overrides apply as given (no scaling) and never to
    integer tensors, which compare exactly.  ``scales`` (A,
    tau, W) and ``n_polyak`` (the Polyak averages a target went through;
    default the update index k + 1) scale the classes; integers are exact.
    """
    return scaled(resolve(kind, dtype, overrides)[1], name, scales or Scales(), n_polyak)


def tolerance_source(kind: str, dtype: str, overrides=None) -> str:
    """Where :func:`tolerance_for` takes the tolerance of ``kind`` from (:func:`resolve`)."""
    return resolve(kind, dtype, overrides)[0]


def rule_text(cls: ToleranceClass) -> str:
    """One line: the class's globs and its rule with its constants."""
    globs = ", ".join(cls.globs)
    if cls.rule == "values":
        return f"{globs}: rtol {cls.rtol:.3g}, atol {cls.atol:.3g} x A (k + 1)"
    if cls.rule == "log_pi":
        return f"{globs}: rtol {cls.rtol:.3g}, atol {cls.atol:.3g} x A (k + 1) W"
    if cls.rule == "adam":
        return f"{globs}: rtol max({cls.rtol:.3g}, {ADAM_STEP_ROUNDING:.3g} n), atol {cls.atol:.3g}"
    if cls.rule == "targets":
        return (
            f"{globs}: G_tau(n) x (rtol tau {cls.rtol:.3g} + {POLYAK_ROUNDING:.3g}, "
            f"atol tau {cls.atol:.3g} + {POLYAK_ROUNDING:.3g}), G_tau(n) = (1 - (1 - tau)^n) / tau"
        )
    return f"{globs}: rtol {cls.rtol:.3g}, atol {cls.atol:.3g}"
