"""One contiguous parameter buffer with a named view for every tensor.

Adam, the Polyak update, checkpoints and golden traces all work on the flat
vector; networks read their tensors through the named views (design.md,
Arrays).  Names are ``"<network>/<tensor>"``, e.g. ``"policy/W0"``; the order
of the layout is the order in which the tensors were declared, which is part
of the golden-trace format.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from vm3ac_ref._checks import check_float_array


class FlatParams:
    """A flat float buffer ``flat (P,)`` and named, shaped views into it.

    The views share memory with ``flat``: writing a view writes the buffer.
    Build one with :meth:`from_arrays` (copies) or :meth:`zeros`, and make a
    new one over another buffer of the same layout with :meth:`with_flat`.
    """

    def __init__(self, shapes: Mapping[str, tuple[int, ...]], flat: np.ndarray):
        self.shapes = {k: tuple(int(d) for d in v) for k, v in shapes.items()}
        sizes = [math.prod(s) for s in self.shapes.values()]
        total = int(sum(sizes))
        check_float_array(flat, "flat", ndim=1, finite=False)
        if flat.shape != (total,):
            raise ValueError(f"flat: expected shape ({total},) for this layout, got {flat.shape}")
        self.flat = flat
        self.offsets: dict[str, tuple[int, int]] = {}
        self.views: dict[str, np.ndarray] = {}
        start = 0
        for (name, shape), size in zip(self.shapes.items(), sizes, strict=True):
            self.offsets[name] = (start, start + size)
            self.views[name] = flat[start : start + size].reshape(shape)
            start += size

    # ------------------------------------------------------------------ builders
    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> FlatParams:
        """Copy ``{name: array}`` (all of one float dtype) into a new buffer."""
        dtypes = {a.dtype for a in arrays.values()}
        if len(dtypes) != 1:
            raise ValueError(f"arrays: expected one float dtype, got {sorted(map(str, dtypes))}")
        flat = np.concatenate([np.ravel(a) for a in arrays.values()])  # (P,)
        return cls({k: a.shape for k, a in arrays.items()}, flat)

    @classmethod
    def zeros(cls, shapes: Mapping[str, tuple[int, ...]], dtype) -> FlatParams:
        """A zero buffer of the given layout."""
        total = int(sum(math.prod(s) for s in shapes.values()))
        return cls(shapes, np.zeros(total, dtype=dtype))

    def with_flat(self, flat: np.ndarray) -> FlatParams:
        """The same layout over another buffer (no copy)."""
        return FlatParams(self.shapes, flat)

    def zeros_like(self) -> FlatParams:
        """A zero buffer of this layout and dtype."""
        return self.with_flat(np.zeros_like(self.flat))

    def copy(self) -> FlatParams:
        """A deep copy."""
        return self.with_flat(self.flat.copy())

    # ------------------------------------------------------------------- access
    def __getitem__(self, name: str) -> np.ndarray:
        return self.views[name]

    def __contains__(self, name: str) -> bool:
        return name in self.views

    def names(self) -> list[str]:
        """Tensor names in layout order."""
        return list(self.shapes)

    def group(self, prefix: str) -> dict[str, np.ndarray]:
        """The views of one network, keys without the prefix: ``group("policy")["W0"]``."""
        head = prefix + "/"
        out = {k[len(head) :]: v for k, v in self.views.items() if k.startswith(head)}
        if not out:
            raise ValueError(f"group: no tensor named {head}*; have {self.names()}")
        return out

    def slice_of(self, prefix: str) -> slice:
        """The contiguous slice of ``flat`` holding every tensor under ``prefix``."""
        spans = [v for k, v in self.offsets.items() if k.startswith(prefix + "/")]
        if not spans:
            raise ValueError(f"slice_of: no tensor named {prefix}/*")
        lo, hi = min(s[0] for s in spans), max(s[1] for s in spans)
        if hi - lo != sum(s[1] - s[0] for s in spans):
            raise ValueError(f"slice_of: tensors under {prefix}/ are not contiguous")
        return slice(lo, hi)

    def assign(self, grads: Mapping[str, np.ndarray], prefix: str = "") -> None:
        """Write ``{name: array}`` into the views ``prefix/name`` (shapes must match)."""
        for k, g in grads.items():
            name = f"{prefix}/{k}" if prefix else k
            if name not in self.views:
                raise ValueError(f"assign: unknown tensor {name!r}")
            if g.shape != self.views[name].shape:
                raise ValueError(
                    f"assign: {name} expected shape {self.views[name].shape}, got {g.shape}"
                )
            self.views[name][...] = g


def pack_buffers(
    arrays: Mapping[str, np.ndarray], layouts: Mapping[str, Mapping]
) -> dict[str, FlatParams]:
    """One flat buffer per layout, copying its tensors from ``arrays`` (layout order)."""
    return {b: FlatParams.from_arrays({k: arrays[k] for k in lay}) for b, lay in layouts.items()}
