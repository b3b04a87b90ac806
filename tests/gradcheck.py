"""Central finite differences for checking hand-written backward passes
(docs/derivations.md Sec. 5).

Protocol of derivations 5: float64, central differences with step ``h = 1e-6``
scaled by ``max(1, |theta|)``, compared with the normwise relative error
``||g - g_hat|| / max(||g|| + ||g_hat||, 1e-12) <= 1e-6``.  For large
parameter vectors, ``K`` random directional derivatives ``g . v`` are compared
with ``[L(theta + t v) - L(theta - t v)] / (2 t)`` instead of every coordinate.
Every function below takes the checked function as a pure callable returning a
Python/NumPy scalar; nothing here imports the package under test.

API
---
``STEP``, ``GRAD_RTOL``, ``MAX_COORDS``, ``N_DIRS``
    Default step, accepted normwise error, size above which directions replace
    coordinates, and the number of directions.
``numerical_grad(f, x, h=STEP) -> ndarray``
    Central differences of ``f`` at the float64 array ``x``, one coordinate at a
    time, coordinate ``i`` stepped by ``h * max(1, |x_i|)``; shape of ``x``.
``directional_derivatives(f, x, directions, h=STEP) -> ndarray (K,)``
    Central differences of ``f`` along each direction ``directions[k]`` (shape of
    ``x``, normalised to unit 2-norm inside), step ``h * max(1, max|x|)``.
``rel_error(g, g_hat) -> float``
    The normwise relative error above.
``grad_rel_error(f, x, g, rng=None, max_coords=MAX_COORDS, n_dirs=N_DIRS, h=STEP) -> float``
    Error of the analytic gradient ``g`` of ``f`` at ``x``: all coordinates when
    ``x.size <= max_coords``, else ``n_dirs`` standard-normal directions drawn
    from ``rng`` (then required), comparing the vectors ``(g . v_k)_k``.
``grad_rel_errors(f, arrays, grads, rng=None, ...) -> dict[str, float]``
    The same for each named tensor of a mapping: ``f(mapping) -> scalar`` is
    perturbed one tensor at a time, the others held fixed.

Example
-------
>>> import numpy as np
>>> x = np.linspace(-1.0, 1.0, 5)
>>> rel_error(np.cos(x), numerical_grad(lambda y: np.sin(y).sum(), x)) < GRAD_RTOL
True
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

STEP = 1e-6  # derivations Sec. 5: balances truncation O(h^2) and round-off O(1e-16 / h)
GRAD_RTOL = 1e-6  # derivations Sec. 5: measured FD errors of the core are ~1e-9, so 1e-6 has margin
MAX_COORDS = 600  # above this many coordinates, directional derivatives keep tests fast
N_DIRS = 16  # random directions: a wrong gradient escapes all 16 with negligible probability
_TINY = 1e-12  # floor of the denominator of rel_error (both gradients zero -> error 0)

ScalarFn = Callable[[np.ndarray], float]


def _as_float64(x: np.ndarray, name: str) -> np.ndarray:
    if not isinstance(x, np.ndarray) or x.dtype != np.float64:
        got = getattr(x, "dtype", type(x).__name__)
        raise ValueError(f"{name}: gradient checks run in float64, got {got}")
    return x


def numerical_grad(f: ScalarFn, x: np.ndarray, h: float = STEP) -> np.ndarray:
    """Central-difference gradient of the scalar function ``f`` at ``x`` (float64, any shape).

    Coordinate ``i`` is stepped by ``h * max(1, |x_i|)``; the denominator is
    the difference of the two perturbed coordinates as stored, so the
    rounding of ``x_i +- step`` does not bias the quotient.  ``x`` is not
    modified (``f`` receives a scratch copy).
    """
    _as_float64(x, "x")
    xp = x.copy()
    flat = xp.reshape(-1)  # (P,) view into xp
    grad = np.empty(x.size)  # (P,)
    for i in range(x.size):
        x_i = flat[i]
        step = h * max(1.0, abs(x_i))
        flat[i] = x_i + step
        f_plus, hi = float(f(xp)), flat[i]
        flat[i] = x_i - step
        f_minus, lo = float(f(xp)), flat[i]
        flat[i] = x_i
        grad[i] = (f_plus - f_minus) / (hi - lo)
    return grad.reshape(x.shape)


def directional_derivatives(
    f: ScalarFn, x: np.ndarray, directions: np.ndarray, h: float = STEP
) -> np.ndarray:
    """Central differences of ``f`` at ``x`` along each row of ``directions (K, *x.shape)``.

    Each direction is normalised to unit 2-norm and stepped by
    ``t = h * max(1, max|x|)``.  Returns ``(K,)`` derivatives along the
    *normalised* directions.
    """
    _as_float64(x, "x")
    t = h * max(1.0, float(np.max(np.abs(x), initial=0.0)))
    out = np.empty(len(directions))  # (K,)
    for k, v in enumerate(directions):
        v = v / np.linalg.norm(v)
        out[k] = (float(f(x + t * v)) - float(f(x - t * v))) / (2.0 * t)
    return out


def rel_error(g: np.ndarray, g_hat: np.ndarray) -> float:
    """Normwise relative error ``||g - g_hat|| / max(||g|| + ||g_hat||, 1e-12)``."""
    g, g_hat = np.asarray(g, dtype=np.float64), np.asarray(g_hat, dtype=np.float64)
    if g.shape != g_hat.shape:
        raise ValueError(f"rel_error: shapes differ, {g.shape} vs {g_hat.shape}")
    num = np.linalg.norm((g - g_hat).ravel())
    return float(num / max(np.linalg.norm(g.ravel()) + np.linalg.norm(g_hat.ravel()), _TINY))


def grad_rel_error(
    f: ScalarFn,
    x: np.ndarray,
    g: np.ndarray,
    rng: np.random.Generator | None = None,
    max_coords: int = MAX_COORDS,
    n_dirs: int = N_DIRS,
    h: float = STEP,
) -> float:
    """Normwise error of the analytic gradient ``g`` of ``f`` at ``x`` against differences.

    Every coordinate when ``x.size <= max_coords``; otherwise ``n_dirs``
    standard-normal directions ``v_k`` from ``rng`` and the error between the
    vectors ``(g . v_k / |v_k|)_k`` and their central differences.
    """
    _as_float64(x, "x")
    _as_float64(g, "g")
    if g.shape != x.shape:
        raise ValueError(f"grad_rel_error: g {g.shape} must have the shape of x {x.shape}")
    if x.size <= max_coords:
        return rel_error(g, numerical_grad(f, x, h))
    if rng is None:
        raise ValueError(f"grad_rel_error: x has {x.size} > {max_coords} entries, pass rng")
    dirs = rng.standard_normal((n_dirs, *x.shape))  # (K, *x.shape)
    unit = dirs.reshape(n_dirs, -1) / np.linalg.norm(dirs.reshape(n_dirs, -1), axis=1)[:, None]
    analytic = unit @ g.ravel()  # (K,)
    return rel_error(analytic, directional_derivatives(f, x, dirs, h))


def grad_rel_errors(
    f: Callable[[Mapping[str, np.ndarray]], float],
    arrays: Mapping[str, np.ndarray],
    grads: Mapping[str, np.ndarray],
    rng: np.random.Generator | None = None,
    max_coords: int = MAX_COORDS,
    n_dirs: int = N_DIRS,
    h: float = STEP,
) -> dict[str, float]:
    """:func:`grad_rel_error` for each tensor ``name`` of ``grads``, the others held fixed.

    ``f`` maps ``{name: array}`` (the keys of ``arrays``) to a scalar; ``grads``
    holds the analytic gradient of ``f`` for some or all of those names.
    """
    errors = {}
    for name, g in grads.items():

        def f_name(v: np.ndarray, name: str = name) -> float:
            return f({**arrays, name: v})

        errors[name] = grad_rel_error(f_name, arrays[name], g, rng, max_coords, n_dirs, h)
    return errors
