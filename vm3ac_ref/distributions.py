"""The policy head (tanh-squashed diagonal Gaussian) and the variational Gaussian q.

Everything here works elementwise on arrays of any leading shape ``(..., A)``
(usually ``(N, B, A)``) and returns log-densities summed over the last axis,
shape ``(...)``.  Gradients are total derivatives with the noise ``eps`` held
fixed (the reparameterisation trick, Sec. 4.1).  Stable forms live in one
named helper each (:func:`softplus`, :func:`log1m_tanh_sq`).
"""

from __future__ import annotations

import numpy as np

from vm3ac_ref._checks import check_float_array

LOG_2PI = float(np.log(2.0 * np.pi))
LOG_2 = float(np.log(2.0))

# Decision D-05: the smooth log-std clamp of SAC implementations, range [-5, 2].
LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0


# ----------------------------------------------------------------- stable helpers
def softplus(x: np.ndarray) -> np.ndarray:
    """``log(1 + exp(x))`` without overflow: ``max(x, 0) + log1p(exp(-|x|))``."""
    return np.maximum(x, 0.0) + np.log1p(np.exp(-np.abs(x)))


def log1m_tanh_sq(u: np.ndarray) -> np.ndarray:
    """``log(1 - tanh(u)^2)`` in the stable form ``2 (log 2 - u - softplus(-2u))``.

    Exact for every finite ``u``: at ``|u| = 20`` the naive form is ``log(0)``
    in float64, and the common ``log(1 - a^2 + 1e-6)`` is off by ~25 nats.
    The expression is even in ``u`` (tested).
    """
    return 2.0 * (LOG_2 - u - softplus(-2.0 * u))


# --------------------------------------------------------------- log-std clamp
def clamp_log_std(raw: np.ndarray, lo: float = LOG_STD_MIN, hi: float = LOG_STD_MAX):
    """Smooth clamp ``l = lo + (hi - lo) (tanh(raw) + 1) / 2`` (decision D-05).

    Maps the network's raw output onto ``(lo, hi)`` with a non-zero gradient
    everywhere.  Returns ``(log_std, cache)``; shapes ``(..., A)``.
    """
    check_float_array(raw, "raw")
    if not lo < hi:
        raise ValueError(f"clamp_log_std: expected lo < hi, got lo={lo}, hi={hi}")
    t = np.tanh(raw)
    return lo + 0.5 * (hi - lo) * (t + 1.0), (t, lo, hi)


def clamp_log_std_backward(d_log_std: np.ndarray, cache) -> np.ndarray:
    """``d raw = d l * (hi - lo) / 2 * (1 - tanh(raw)^2)`` (derivations G4)."""
    t, lo, hi = cache
    return d_log_std * (0.5 * (hi - lo)) * (1.0 - t * t)


# ------------------------------------------------------- tanh-squashed Gaussian
def _check_policy_inputs(mu, log_std, eps) -> None:
    check_float_array(mu, "mu")
    check_float_array(log_std, "log_std", dtype=mu.dtype)
    check_float_array(eps, "eps", dtype=mu.dtype)
    if not (mu.shape == log_std.shape == eps.shape) or mu.ndim < 1:
        raise ValueError(
            f"squashed Gaussian: mu {mu.shape}, log_std {log_std.shape} and eps {eps.shape} "
            "must share one shape (..., A)"
        )


def squashed_gaussian_sample(mu: np.ndarray, log_std: np.ndarray, eps: np.ndarray):
    """Reparameterised action ``a = tanh(u)``, ``u = mu + exp(log_std) * eps`` (Sec. 4.1).

    Shapes: ``mu, log_std, eps (..., A)`` -> ``a, u (..., A)``.  ``eps`` is the
    given standard-normal noise; nothing is drawn here.
    """
    _check_policy_inputs(mu, log_std, eps)
    u = mu + np.exp(log_std) * eps  # (..., A)
    return np.tanh(u), u


def squashed_gaussian_log_prob(mu: np.ndarray, log_std: np.ndarray, eps: np.ndarray):
    """``log pi(a)`` of ``a = tanh(mu + sigma eps)`` with the change-of-variables term.

    ``log pi = sum_d [ -eps_d^2 / 2 - log_std_d - log(2 pi) / 2 - log(1 - tanh(u_d)^2) ]``
    (derivations 1.4 item 2), the last term by :func:`log1m_tanh_sq`.
    Shapes: ``(..., A)`` -> ``(...)``.
    """
    _check_policy_inputs(mu, log_std, eps)
    u = mu + np.exp(log_std) * eps  # (..., A)
    per_dim = -0.5 * eps * eps - log_std - 0.5 * LOG_2PI - log1m_tanh_sq(u)  # (..., A)
    return per_dim.sum(axis=-1)


def squashed_gaussian_backward(
    d_a: np.ndarray, d_logp: np.ndarray, mu: np.ndarray, log_std: np.ndarray, eps: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Total gradients of ``L(a, log pi)`` w.r.t. ``mu`` and ``log_std``, ``eps`` fixed.

    With ``s = exp(log_std)``, ``a = tanh(u)`` (derivations G5):
    ``da/dmu = 1 - a^2``, ``da/dlog_std = (1 - a^2) s eps``,
    ``dlogpi/dmu = 2 a``, ``dlogpi/dlog_std = -1 + 2 a s eps``.
    Shapes: ``d_a, mu, log_std, eps (..., A)``, ``d_logp (...)`` ->
    ``d_mu, d_log_std (..., A)``.  ``1 - a^2`` is computed as
    ``exp(log1m_tanh_sq(u))`` so it stays accurate where ``a`` rounds to +-1.
    """
    _check_policy_inputs(mu, log_std, eps)
    s = np.exp(log_std)
    u = mu + s * eps  # (..., A)
    a = np.tanh(u)
    one_m_a2 = np.exp(log1m_tanh_sq(u))  # (..., A)
    g = d_logp[..., None]  # (..., 1)
    d_mu = d_a * one_m_a2 + g * (2.0 * a)
    d_log_std = d_a * one_m_a2 * s * eps + g * (-1.0 + 2.0 * a * s * eps)
    return d_mu, d_log_std


# ------------------------------------------------- constant-variance Gaussian q
def gaussian_log_q(a: np.ndarray, mu: np.ndarray, sigma: float) -> np.ndarray:
    """``log N(a; mu, sigma^2 I) = -|a - mu|^2 / (2 sigma^2) - (d/2) log(2 pi sigma^2)``.

    The variational distribution of Sec. 4 with constant sigma (sigma_q,
    decision D-06), full density including the constant (derivations 1.5 item 7).
    Shapes: ``a, mu (..., A)`` -> ``(...)``.
    """
    check_float_array(a, "a")
    check_float_array(mu, "mu", dtype=a.dtype)
    if a.shape != mu.shape or a.ndim < 1:
        raise ValueError(f"gaussian_log_q: a {a.shape} and mu {mu.shape} must share (..., A)")
    if not (np.isfinite(sigma) and sigma > 0):
        raise ValueError(f"gaussian_log_q: sigma must be finite and > 0, got {sigma}")
    sigma = float(sigma)  # a Python float never upcasts float32 (NEP 50); np.float64 would
    d = a.shape[-1]
    diff = a - mu  # (..., A)
    const = 0.5 * d * float(np.log(2.0 * np.pi * sigma**2))
    return -(diff * diff).sum(axis=-1) / (2.0 * sigma**2) - const


def gaussian_log_q_backward(
    d_out: np.ndarray, a: np.ndarray, mu: np.ndarray, sigma: float
) -> tuple[np.ndarray, np.ndarray]:
    """Gradients of ``L(log q)`` w.r.t. ``a`` and ``mu`` given ``d_out = dL/dlog q (...)``.

    ``dlog q/da = -(a - mu) / sigma^2``, ``dlog q/dmu = (a - mu) / sigma^2``.
    Shapes: ``d_out (...)``, ``a, mu (..., A)`` -> ``d_a, d_mu (..., A)``.
    """
    g = d_out[..., None] * (a - mu) / float(sigma) ** 2  # (..., A); float: keep the dtype
    return -g, g
