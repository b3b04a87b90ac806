"""Adam (Kingma & Ba, with bias correction) and the Polyak (soft target) update.

Both act on one flat parameter vector (see :mod:`vm3ac_ref.flat`), so each is a
single vectorized operation over every tensor of every agent.  Both are pure:
they return new arrays and never modify their inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vm3ac_ref._checks import check_float_array


@dataclass(frozen=True)
class AdamConfig:
    """Adam hyper-parameters.

    lr : float
        Learning rate; 3e-4 from table:app1.
    beta1, beta2, eps : float
        Moment decay rates and the denominator constant; the Kingma & Ba (and
        ``torch.optim.Adam``) defaults 0.9, 0.999, 1e-8 (decision D-04).
    """

    lr: float = 3e-4
    beta1: float = 0.9
    beta2: float = 0.999
    eps: float = 1e-8

    def __post_init__(self) -> None:
        if not (self.lr > 0 and np.isfinite(self.lr)):
            raise ValueError(f"AdamConfig.lr: expected a finite value > 0, got {self.lr}")
        for name in ("beta1", "beta2"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(
                    f"AdamConfig.{name}: expected in [0, 1), got {getattr(self, name)}"
                )
        if not (self.eps > 0 and np.isfinite(self.eps)):
            raise ValueError(f"AdamConfig.eps: expected > 0, got {self.eps}")


@dataclass(frozen=True)
class AdamState:
    """First and second moments ``m, v (P,)`` and the step count ``t`` (0 before any step)."""

    m: np.ndarray
    v: np.ndarray
    t: int


def adam_init(params: np.ndarray) -> AdamState:
    """Zero moments of the shape and dtype of the flat ``params (P,)``, ``t = 0``."""
    check_float_array(params, "params", ndim=1)
    return AdamState(np.zeros_like(params), np.zeros_like(params), 0)


def adam_step(
    params: np.ndarray, grads: np.ndarray, state: AdamState, cfg: AdamConfig
) -> tuple[np.ndarray, AdamState]:
    """One Adam step (Kingma & Ba 2015, Algorithm 1) on flat vectors ``(P,)``.

    ``t <- t + 1``; ``m <- beta1 m + (1 - beta1) g``; ``v <- beta2 v + (1 - beta2) g^2``;
    ``m_hat = m / (1 - beta1^t)``; ``v_hat = v / (1 - beta2^t)``;
    ``params <- params - lr * m_hat / (sqrt(v_hat) + eps)``.
    This is ``torch.optim.Adam`` without weight decay or amsgrad: eps is added
    to ``sqrt(v_hat)``, after the bias correction.  Validates its inputs,
    then computes :func:`adam_update`.
    """
    check_float_array(params, "params", ndim=1)
    check_float_array(grads, "grads", ndim=1, dtype=params.dtype)
    if (
        grads.shape != params.shape
        or state.m.shape != params.shape
        or state.v.shape != params.shape
    ):
        raise ValueError(
            f"adam_step: params {params.shape}, grads {grads.shape} and moments "
            f"{state.m.shape} must have one shape"
        )
    if state.m.dtype != params.dtype or state.v.dtype != params.dtype:
        raise ValueError(f"adam_step: moments are {state.m.dtype}, params are {params.dtype}")
    return adam_update(params, grads, state, cfg)


# Two reusable (P,) work arrays per dtype: the intermediate terms of adam_update.
_WORK: dict[tuple[np.dtype, int], np.ndarray] = {}


def _work(dtype: np.dtype, size: int, slot: int) -> np.ndarray:
    """Work array ``slot`` of ``size`` elements (reused across calls, never returned)."""
    key = (np.dtype(dtype), slot)
    if key not in _WORK or _WORK[key].size < size:
        _WORK[key] = np.empty(size, dtype=dtype)
    return _WORK[key][:size]


def adam_update(
    params: np.ndarray, grads: np.ndarray, state: AdamState, cfg: AdamConfig
) -> tuple[np.ndarray, AdamState]:
    """The formula of :func:`adam_step` on inputs the caller has validated (the update step).

    The operations of the formula in its order (so bitwise the same numbers,
    D-150), written into three new arrays (``m``, ``v``, the new parameters)
    and two reused work arrays instead of fourteen temporaries: fresh large
    arrays are the cost here, not the arithmetic.  Pure: no input is modified.
    """
    t = state.t + 1
    P, dt = params.size, params.dtype
    scratch = np.multiply(state.m, cfg.beta1, out=_work(dt, P, 0))  # (P,) beta1 m, later the step
    m = np.multiply(grads, 1.0 - cfg.beta1)  # (P,)
    m += scratch
    v = np.multiply(grads, 1.0 - cfg.beta2)  # (P,)
    v *= grads
    np.multiply(state.v, cfg.beta2, out=scratch)
    v += scratch
    step = np.divide(m, 1.0 - cfg.beta1**t, out=scratch)  # m_hat
    denom = np.divide(v, 1.0 - cfg.beta2**t, out=_work(dt, P, 1))  # (P,) v_hat
    np.sqrt(denom, out=denom)
    denom += cfg.eps
    step *= cfg.lr
    step /= denom
    return np.subtract(params, step), AdamState(m, v, t)  # (P,)


def polyak_update(target: np.ndarray, source: np.ndarray, tau: float) -> np.ndarray:
    """Soft target update ``target <- tau * source + (1 - tau) * target`` (SAC; tau = 0.005).

    Shapes: ``target, source (P,)`` (any equal shapes work).  ``tau = 1``
    copies, ``tau = 0`` keeps the target.
    """
    if not 0.0 <= tau <= 1.0:
        raise ValueError(f"tau: expected in [0, 1], got {tau}")
    if target.shape != source.shape or target.dtype != source.dtype:
        raise ValueError(
            f"polyak_update: target {target.shape} {target.dtype} and source "
            f"{source.shape} {source.dtype} must match"
        )
    new = np.multiply(source, tau)  # (P,) tau * source + (1 - tau) * target, one new array
    new += np.multiply(target, 1.0 - tau)
    return new
