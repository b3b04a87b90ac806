"""Linear layers and MLPs with parameters stacked over agents, hand-written backprop.

Every network kind exists once for all N agents: a weight is ``W: (N, in, out)``
and a bias ``b: (N, 1, out)``, activations are ``(N, B, features)``, and one
``np.matmul`` serves every agent.  Each ``*_forward`` returns its output and an
explicit cache; each ``*_backward`` takes the upstream gradient and that cache
and returns the input gradient (and the parameter gradients).  No hidden
state, no autograd engine.

Initialisation (decision D-03): every weight and bias is drawn from
``uniform(-1/sqrt(fan_in), 1/sqrt(fan_in))``, layer by layer in the order
``W0, b0, W1, b1, ...``, each as one draw of shape ``(N, in, out)`` resp.
``(N, 1, out)`` from the given Generator.  This is PyTorch's ``nn.Linear``
distribution, so a port can match it in law; to match it bitwise a port loads
the reference parameters (docs/golden-format.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from vm3ac_ref._checks import check_float_array, check_shape

OUT_ACTIVATIONS = ("none", "tanh")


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


# ------------------------------------------------------------------------------- MLP
@dataclass(frozen=True)
class MLPSpec:
    """Architecture of one stacked MLP.

    Attributes
    ----------
    in_dim, out_dim : int
        Input and output widths.
    hidden : tuple[int, ...]
        Hidden widths; table:app1 uses two layers of 128 units.
    out_act : str
        ``"none"`` (linear head) or ``"tanh"``.  Hidden layers are ReLU.
    """

    in_dim: int
    hidden: tuple[int, ...]
    out_dim: int
    out_act: str = "none"

    def __post_init__(self) -> None:
        widths = (self.in_dim, *self.hidden, self.out_dim)
        if any((not isinstance(w, int | np.integer)) or w < 1 for w in widths):
            raise ValueError(f"MLPSpec: every width must be a positive int, got {widths}")
        if self.out_act not in OUT_ACTIVATIONS:
            raise ValueError(
                f"MLPSpec.out_act: expected one of {OUT_ACTIVATIONS}, got {self.out_act!r}"
            )

    @property
    def widths(self) -> tuple[int, ...]:
        """``(in_dim, *hidden, out_dim)``."""
        return (self.in_dim, *self.hidden, self.out_dim)

    @property
    def n_layers(self) -> int:
        """Number of linear layers."""
        return len(self.hidden) + 1

    def param_shapes(self, n_agents: int) -> dict[str, tuple[int, ...]]:
        """Names and shapes ``{"W0": (N, I, H0), "b0": (N, 1, H0), ...}`` in init order."""
        shapes: dict[str, tuple[int, ...]] = {}
        w = self.widths
        for k in range(self.n_layers):
            shapes[f"W{k}"] = (n_agents, w[k], w[k + 1])
            shapes[f"b{k}"] = (n_agents, 1, w[k + 1])
        return shapes


def mlp_init(
    rng: np.random.Generator, spec: MLPSpec, n_agents: int, dtype: np.dtype = np.float64
) -> dict[str, np.ndarray]:
    """Stacked parameters of ``spec`` for ``n_agents`` agents (decision D-03).

    Each tensor is ``rng.uniform(-k, k, shape)`` with ``k = 1/sqrt(fan_in)``,
    drawn in the order of :meth:`MLPSpec.param_shapes`, computed in float64 and
    then stored in ``dtype`` (so float32 and float64 runs start from the same
    numbers up to rounding).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected numpy.random.Generator, got {type(rng).__name__}")
    if n_agents < 1:
        raise ValueError(f"n_agents: expected >= 1, got {n_agents}")
    if np.dtype(dtype) not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f"dtype: expected float32 or float64, got {np.dtype(dtype)}")
    params = {}
    for name, shape in spec.param_shapes(n_agents).items():
        bound = 1.0 / np.sqrt(spec.widths[int(name[1:])])  # fan_in of layer k
        params[name] = rng.uniform(-bound, bound, size=shape).astype(dtype)
    return params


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


def mlp_n_layers(params: Mapping[str, np.ndarray]) -> int:
    """Number of linear layers in a parameter mapping ``{"W0", "b0", ...}``."""
    n = 0
    while f"W{n}" in params:
        n += 1
    if n == 0:
        raise ValueError(f"params: expected keys W0, b0, ..., got {sorted(params)}")
    return n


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
