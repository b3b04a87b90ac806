"""The MLP engine: stacked over agents, hand-written backprop (derivations G1-G3).

Every network kind exists once for all N agents: a weight is ``W: (N, in, out)``
and a bias ``b: (N, 1, out)``, activations are ``(N, B, features)``, and one
``np.matmul`` serves every agent.  :func:`mlp_apply` is the forward pass
``x -> [Linear, ReLU]* -> Linear -> out_act`` and returns an explicit cache;
:func:`mlp_backward_partial` takes the upstream gradient and that cache and
returns what a loss needs (parameter gradients, the gradient w.r.t. chosen
input columns, or both).  This is the code every loss runs.  It does not
validate its inputs (the public entry points validate once at the boundary);
``tests/mlp_oracle.py`` holds the plain, validated layer-by-layer version it
is tested against, together with finite differences.  No hidden state, no
autograd engine.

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

OUT_ACTIVATIONS = ("none", "tanh")

# Read-only zero arrays by (shape, dtype) for the ReLU (D-197): ``np.maximum(y, zeros)``
# is the same elementwise maximum as ``np.maximum(y, 0.0)`` (bitwise), and numpy 2.x
# runs the array-array form about four times faster than the array-scalar one.  At
# most _MAX_ZEROS shapes are kept (a training run uses a handful).
_ZEROS: dict[tuple[tuple[int, ...], np.dtype], np.ndarray] = {}
_MAX_ZEROS = 64


def zeros_like_cached(y: np.ndarray) -> np.ndarray:
    """A read-only zero array of ``y``'s shape and dtype, made once and reused (D-197)."""
    key = (y.shape, y.dtype)
    zeros = _ZEROS.get(key)
    if zeros is None:
        if len(_ZEROS) >= _MAX_ZEROS:
            _ZEROS.clear()
        zeros = _ZEROS[key] = np.zeros(y.shape, y.dtype)
        zeros.flags.writeable = False
    return zeros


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


def mlp_n_layers(params: Mapping[str, np.ndarray]) -> int:
    """Number of linear layers in a parameter mapping ``{"W0", "b0", ...}``."""
    n = 0
    while f"W{n}" in params:
        n += 1
    if n == 0:
        raise ValueError(f"params: expected keys W0, b0, ..., got {sorted(params)}")
    return n


# ------------------------------------------------------------ forward/backward
def mlp_apply(
    params: Mapping[str, np.ndarray], x: np.ndarray, out_act: str = "none"
) -> tuple[np.ndarray, tuple]:
    """Forward pass ``x -> [Linear, ReLU]* -> Linear -> out_act`` of a stacked MLP (D-78).

    Per layer ``h_{k+1} = relu(h_k W_k + b_k)``, the last layer linear or
    tanh; the bias and the activations are applied in place and there is no
    per-call validation (the public entry points validate their inputs
    once).  ``x (n, M, I)`` may be a broadcast view.  Returns ``y (n, M, O)``
    and the cache ``(layer inputs and weights, output, out_act)`` read by
    :func:`mlp_backward_partial`.
    """
    n_layers = mlp_n_layers(params)
    layers = []
    h = x
    for k in range(n_layers):
        W = params[f"W{k}"]
        y = np.matmul(h, W)  # (n, M, H_k)
        y += params[f"b{k}"]
        if k < n_layers - 1:
            np.maximum(y, zeros_like_cached(y), out=y)  # ReLU (D-197)
        elif out_act == "tanh":
            np.tanh(y, out=y)
        layers.append((h, W))
        h = y
    return h, (layers, h, out_act)


def mlp_backward_partial(
    dy: np.ndarray,
    cache: tuple,
    input_rows: np.ndarray | None = None,
    param_grads: bool = True,
    out: Mapping[str, np.ndarray] | None = None,
) -> tuple[np.ndarray | None, dict[str, np.ndarray]]:
    """Backward of :func:`mlp_apply` computing only what a loss needs (derivations G1-G3).

    ``input_rows (n, R)`` selects the input features whose gradient is
    returned as ``dx (n, M, R)`` (e.g. agent i's own action columns of its
    critic input); ``None`` skips the input gradient.  ``param_grads=False``
    skips ``dW, db`` (the actor's pass through the frozen critics).  ``out``
    (``{"W0": view, ...}``, e.g. a group of a flat gradient buffer) receives
    ``dW, db`` in place instead of new arrays (the same products).  ``dy``
    is never modified.  ReLU's subgradient at 0 is 0.
    """
    layers, y_out, out_act = cache
    grads: dict[str, np.ndarray] = {}
    d = tanh_backward(dy, y_out) if out_act == "tanh" else dy  # (n, M, O)
    dx = None
    for k in range(len(layers) - 1, -1, -1):
        x, W = layers[k]
        if param_grads:
            gW, gb = (None, None) if out is None else (out[f"W{k}"], out[f"b{k}"])
            grads[f"W{k}"] = np.matmul(x.transpose(0, 2, 1), d, out=gW)  # (n, I_k, O_k)
            ones = np.ones((1, 1, d.shape[1]), dtype=d.dtype)  # (1, 1, M)
            grads[f"b{k}"] = np.matmul(ones, d, out=gb)  # (n, 1, O_k): sum over M
        if k > 0:
            if d.shape[-1] == 1:  # a scalar head: an outer product, far faster than matmul
                d = d * W.transpose(0, 2, 1)  # (n, M, I_k)
            else:
                d = np.matmul(d, W.transpose(0, 2, 1))  # (n, M, I_k)
            np.multiply(d, x > 0, out=d)  # ReLU of layer k-1 (x is its output)
        elif input_rows is not None:
            rows_w = W[np.arange(W.shape[0])[:, None], input_rows]  # (n, R, O_0)
            dx = np.matmul(d, rows_w.transpose(0, 2, 1))  # (n, M, R)
    return dx, grads


def cache_rows(cache: tuple, sl: slice) -> tuple:
    """The cache of the networks ``sl`` of a stack (views), as if :func:`mlp_apply` ran on them."""
    layers, y_out, out_act = cache
    return [(x[sl], W[sl]) for x, W in layers], y_out[sl], out_act
