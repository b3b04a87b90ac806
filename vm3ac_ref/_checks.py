"""Input contracts shared by the numerical core: clear ValueErrors, never NaNs.

Each checker raises ``ValueError`` naming the argument, what was expected and
what was received (a NaN or inf: :class:`NonFiniteError`, also a
FloatingPointError).  They never convert: a wrong dtype is an error, not a cast.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


class NonFiniteError(ValueError, FloatingPointError):
    """A NaN or inf where finite values were expected (:func:`check_float_array`).

    A ValueError like every other input check, and a FloatingPointError, so
    the training loop can report it as a non-finite stop naming the step and
    the agent (D-192).  ``name`` is the checked argument, ``index`` the first
    bad entry (a tuple of int), ``value`` its value.
    """

    def __init__(self, name: str, index: tuple[int, ...], value: float):
        super().__init__(f"{name}: expected finite values, found {value} at index {index}")
        self.name, self.index, self.value = name, index, value


def check_float_array(
    x: np.ndarray,
    name: str,
    ndim: int | None = None,
    dtype: np.dtype | None = None,
    finite: bool = True,
) -> np.ndarray:
    """Check that ``x`` is a float32/float64 ndarray of rank ``ndim``, finite.

    Returns ``x`` unchanged so the call can be used inline.
    """
    if not isinstance(x, np.ndarray):
        raise ValueError(f"{name}: expected a numpy.ndarray, got {type(x).__name__}")
    if x.dtype not in FLOAT_DTYPES:
        raise ValueError(f"{name}: expected dtype float32 or float64, got {x.dtype}")
    if dtype is not None and x.dtype != np.dtype(dtype):
        raise ValueError(
            f"{name}: expected dtype {np.dtype(dtype)} (no silent casts), got {x.dtype}"
        )
    if ndim is not None and x.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim} dimensions, got shape {x.shape}")
    if finite and not np.all(np.isfinite(x)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(x))[0])
        raise NonFiniteError(name, bad, float(x[bad]))
    return x


def check_shape(x: np.ndarray, name: str, expected: Sequence[int | None], letters: str) -> None:
    """Check ``x.shape`` against ``expected`` (``None`` = any), naming dims by ``letters``.

    ``letters`` spells the dimension letters of the design (e.g. ``"NBA"``).
    """
    if x.ndim != len(expected) or any(
        e is not None and s != e for s, e in zip(x.shape, expected, strict=True)
    ):
        want = (
            "("
            + ", ".join(
                f"{letter}={e}" if e is not None else letter
                for letter, e in zip(letters, expected, strict=True)
            )
            + ")"
        )
        raise ValueError(f"{name}: expected shape {want}, got {x.shape}")
