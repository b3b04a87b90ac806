"""The test oracle of the MLP engine: a plain, fully validated stacked MLP
(derivations Sec. 5, G1-G3).

This is the simple version the engine (:func:`vm3ac_ref.nn.mlp_apply`,
:func:`vm3ac_ref.nn.mlp_backward_partial`) is checked against: one function
per layer kind (linear, ReLU, tanh), each with its own backward and explicit
cache, every input validated (shapes, agent counts, dtypes, finiteness), no
in-place arithmetic and no shortcuts.  Its own correctness is established by
finite differences and plain loops in ``tests/test_nn.py``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from vm3ac_ref._checks import check_float_array, check_shape
from vm3ac_ref.nn import OUT_ACTIVATIONS, mlp_n_layers


# ----------------------------------------------------------------------------- linear
def linear_forward(
    x: np.ndarray, W: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Affine map ``y = x @ W + b`` for every agent at once.

    Shapes: ``x (N, B, I)``, ``W (N, I, O)``, ``b (N, 1, O)`` -> ``y (N, B, O)``.
    The cache is ``(x, W)``.  Shapes and dtypes are checked (cheaply, no
    finiteness scan): a 1-agent ``W`` would otherwise broadcast silently.
    """
    check_float_array(x, "x", ndim=3, finite=False)
    check_float_array(W, "W", ndim=3, dtype=x.dtype, finite=False)
    check_float_array(b, "b", ndim=3, dtype=x.dtype, finite=False)
    check_shape(W, "W", (x.shape[0], x.shape[2], None), "NIO")
    check_shape(b, "b", (x.shape[0], 1, W.shape[2]), "N1O")
    y = np.matmul(x, W) + b  # (N, B, O)
    return y, (x, W)


def linear_backward(
    dy: np.ndarray, cache: tuple[np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gradients of ``y = x @ W + b`` given ``dy = dL/dy (N, B, O)``.

    ``dx = dy @ W^T (N, B, I)``, ``dW = x^T @ dy (N, I, O)``,
    ``db = sum_B dy (N, 1, O)``.
    """
    x, W = cache
    dx = np.matmul(dy, W.transpose(0, 2, 1))  # (N, B, I)
    dW = np.matmul(x.transpose(0, 2, 1), dy)  # (N, I, O)
    db = dy.sum(axis=1, keepdims=True)  # (N, 1, O)
    return dx, dW, db


# ------------------------------------------------------------------------ activations
def relu_forward(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``y = max(x, 0)``; the cache is the mask ``x > 0``."""
    mask = x > 0
    return x * mask, mask


def relu_backward(dy: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``dx = dy * 1[x > 0]`` (the subgradient 0 is taken at the kink)."""
    return dy * mask


def tanh_forward(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``y = tanh(x)``; the cache is ``y``."""
    y = np.tanh(x)
    return y, y


def tanh_backward(dy: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``dx = dy * (1 - tanh(x)^2)`` from the cached output ``y``."""
    return dy * (1.0 - y * y)


def _check_mlp_inputs(params: Mapping[str, np.ndarray], x: np.ndarray, n_layers: int) -> None:
    check_float_array(x, "x", ndim=3)
    n_agents = params["W0"].shape[0]
    for k in range(n_layers):
        W, b = params[f"W{k}"], params[f"b{k}"]
        check_float_array(W, f"W{k}", ndim=3, dtype=x.dtype)
        check_float_array(b, f"b{k}", ndim=3, dtype=x.dtype)
        check_shape(b, f"b{k}", (n_agents, 1, W.shape[2]), "N1O")
        in_width = params[f"W{k - 1}"].shape[2] if k else None  # previous layer's output
        check_shape(W, f"W{k}", (n_agents, in_width, None), "NIO")
    check_shape(x, "x", (n_agents, None, params["W0"].shape[1]), "NBI")


def mlp_forward(
    params: Mapping[str, np.ndarray], x: np.ndarray, out_act: str = "none"
) -> tuple[np.ndarray, list]:
    """Forward pass ``x -> [Linear, ReLU]* -> Linear -> out_act`` for all agents.

    Shapes: ``x (N, B, I)`` -> ``y (N, B, O)``.  The cache lists, per layer,
    the linear cache and the activation cache (ReLU mask, tanh output or None).
    """
    if out_act not in OUT_ACTIVATIONS:
        raise ValueError(f"out_act: expected one of {OUT_ACTIVATIONS}, got {out_act!r}")
    n_layers = mlp_n_layers(params)
    _check_mlp_inputs(params, x, n_layers)
    cache = []
    h = x
    for k in range(n_layers):
        h, lin_cache = linear_forward(h, params[f"W{k}"], params[f"b{k}"])  # (N, B, H_k)
        if k < n_layers - 1:
            h, act_cache = relu_forward(h)
        elif out_act == "tanh":
            h, act_cache = tanh_forward(h)
        else:
            act_cache = None
        cache.append((lin_cache, act_cache))
    return h, cache


def mlp_backward(dy: np.ndarray, cache: list) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Backward pass of :func:`mlp_forward` given ``dy = dL/dy (N, B, O)``.

    Returns ``dx (N, B, I)`` and ``{"W0": dW0, "b0": db0, ...}`` with the
    parameters' shapes.  The output activation is read from the cache (tanh if
    the last activation cache is an array, linear if it is None).
    """
    grads: dict[str, np.ndarray] = {}
    n_layers = len(cache)
    d = dy
    for k in range(n_layers - 1, -1, -1):
        lin_cache, act_cache = cache[k]
        if k < n_layers - 1:
            d = relu_backward(d, act_cache)
        elif act_cache is not None:
            d = tanh_backward(d, act_cache)
        d, grads[f"W{k}"], grads[f"b{k}"] = linear_backward(d, lin_cache)
    return d, grads
