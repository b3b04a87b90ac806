"""Tests of vm3ac_ref.flat.FlatParams: one buffer, named views (decision D-07).

Evidence used: memory sharing asserted with ``np.shares_memory`` and by writing
through one side and reading the other; layouts recomputed from the declared
shapes with a running offset; round trips on random layouts.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.mlp_oracle import mlp_backward, mlp_forward
from vm3ac_ref.flat import FlatParams
from vm3ac_ref.nn import MLPSpec, mlp_init

N_EXAMPLES = 30  # Hypothesis examples per property (runtime budget)

shapes_st = st.lists(
    st.lists(st.integers(1, 4), min_size=1, max_size=3).map(tuple), min_size=1, max_size=6
)


def _layout(shapes: list[tuple[int, ...]]) -> dict[str, tuple[int, ...]]:
    return {f"net{k % 2}/t{k}": s for k, s in enumerate(shapes)}


def _example() -> FlatParams:
    rng = np.random.default_rng(0)
    return FlatParams.from_arrays(
        {
            "policy/W0": rng.standard_normal((2, 3, 4)),
            "policy/b0": rng.standard_normal((2, 1, 4)),
            "q/W0": rng.standard_normal((2, 5, 1)),
            "policy2/W0": rng.standard_normal((3,)),
        }
    )


@settings(max_examples=N_EXAMPLES)
@given(shapes=shapes_st, seed=st.integers(0, 2**32 - 1), dtype=st.sampled_from(["f4", "f8"]))
def test_from_arrays_round_trip_and_layout(shapes, seed, dtype):
    """Views equal the input arrays, in declaration order at running offsets, as copies."""
    rng = np.random.default_rng(seed)
    arrays = {k: rng.standard_normal(s).astype(dtype) for k, s in _layout(shapes).items()}
    fp = FlatParams.from_arrays(arrays)
    assert fp.names() == list(arrays)
    assert fp.flat.dtype == np.dtype(dtype)
    start = 0
    for k, a in arrays.items():
        np.testing.assert_array_equal(fp[k], a)
        assert fp[k].shape == a.shape
        assert fp.offsets[k] == (start, start + a.size)
        np.testing.assert_array_equal(fp.flat[start : start + a.size], a.ravel())
        start += a.size
        assert not np.shares_memory(fp[k], a)
    assert fp.flat.shape == (start,)


@settings(max_examples=N_EXAMPLES)
@given(shapes=shapes_st)
def test_views_share_memory_with_flat(shapes):
    """Writing the buffer shows in the views, and writing a view shows in the buffer."""
    fp = FlatParams.zeros(_layout(shapes), np.float64)
    fp.flat[:] = np.arange(fp.flat.size)  # (P,)
    for k, (lo, hi) in fp.offsets.items():
        assert np.shares_memory(fp[k], fp.flat)
        np.testing.assert_array_equal(fp[k].ravel(), np.arange(lo, hi))
        fp[k][...] = -1.0 - lo
        np.testing.assert_array_equal(fp.flat[lo:hi], -1.0 - lo)


def test_with_flat_shares_and_copy_does_not():
    """with_flat wraps a buffer without copying; copy and zeros_like are independent."""
    fp = _example()
    other = np.zeros_like(fp.flat)
    wrapped = fp.with_flat(other)
    assert wrapped.flat is other and np.shares_memory(wrapped["q/W0"], other)
    dup, zero = fp.copy(), fp.zeros_like()
    dup.flat[:] = 7.0
    assert not np.any(fp.flat == 7.0)
    assert zero.shapes == fp.shapes and zero.flat.dtype == fp.flat.dtype
    assert not np.any(zero.flat) and not np.shares_memory(zero.flat, fp.flat)


def test_group_returns_views_without_prefix():
    """group('policy') holds exactly policy/*, not policy2/*, as views of flat."""
    fp = _example()
    g = fp.group("policy")
    assert sorted(g) == ["W0", "b0"]
    assert all(np.shares_memory(v, fp.flat) for v in g.values())
    g["W0"][0, 0, 0] = 123.0
    assert fp.flat[fp.offsets["policy/W0"][0]] == 123.0
    assert "policy/W0" in fp and "W0" not in fp


def test_slice_of_is_the_contiguous_span():
    """flat[slice_of(p)] is the concatenation of p's tensors; gaps are refused."""
    fp = _example()
    sl = fp.slice_of("policy")
    expected = np.concatenate([fp["policy/W0"].ravel(), fp["policy/b0"].ravel()])  # (P_policy,)
    np.testing.assert_array_equal(fp.flat[sl], expected)
    assert np.shares_memory(fp.flat[sl], fp["policy/b0"])
    split = FlatParams.zeros({"a/x": (2,), "b/y": (3,), "a/z": (1,)}, np.float64)
    with pytest.raises(ValueError, match=r"slice_of: tensors under a/ are not contiguous"):
        split.slice_of("a")
    with pytest.raises(ValueError, match=r"slice_of: no tensor named zz/"):
        fp.slice_of("zz")


def test_assign_writes_views_with_and_without_prefix():
    """assign copies values into the named views; unknown names and bad shapes raise."""
    fp = _example()
    w = np.full((2, 3, 4), 2.5)
    fp.assign({"W0": w}, prefix="policy")
    np.testing.assert_array_equal(fp["policy/W0"], w)
    fp.assign({"q/W0": np.ones((2, 5, 1))})
    np.testing.assert_array_equal(fp["q/W0"], 1.0)
    with pytest.raises(ValueError, match=r"assign: unknown tensor 'policy/W9'"):
        fp.assign({"W9": w}, prefix="policy")
    with pytest.raises(ValueError, match=r"assign: policy/b0 expected shape \(2, 1, 4\)"):
        fp.assign({"b0": np.ones((2, 4))}, prefix="policy")


def test_mlp_runs_on_group_views_and_gradients_assign_into_flat():
    """A network reads its views, and its gradients land at the right flat offsets."""
    spec = MLPSpec(3, (4,), 2)
    params = mlp_init(np.random.default_rng(5), spec, 2)
    fp = FlatParams.from_arrays({f"pi/{k}": v for k, v in params.items()})
    x = np.random.default_rng(6).standard_normal((2, 7, 3))  # (N, B, I)
    y, cache = mlp_forward(fp.group("pi"), x)
    np.testing.assert_array_equal(y, mlp_forward(params, x)[0])
    _, grads = mlp_backward(np.ones_like(y), cache)
    gflat = fp.zeros_like()
    gflat.assign(grads, prefix="pi")
    expected = np.concatenate([grads[k].ravel() for k in params])  # (P,)
    np.testing.assert_array_equal(gflat.flat, expected)


def test_errors_name_the_problem():
    """Mixed dtypes, integer buffers, wrong sizes and unknown groups raise ValueError."""
    with pytest.raises(ValueError, match=r"arrays: expected one float dtype"):
        FlatParams.from_arrays({"a/x": np.zeros(2), "a/y": np.zeros(2, np.float32)})
    with pytest.raises(ValueError, match=r"flat: expected dtype float32 or float64"):
        FlatParams.from_arrays({"a/x": np.zeros(2, np.int64)})
    with pytest.raises(ValueError, match=r"flat: expected shape \(5,\) for this layout"):
        FlatParams({"a/x": (2,), "a/y": (3,)}, np.zeros(4))
    with pytest.raises(ValueError, match=r"flat: expected 1 dimensions"):
        FlatParams({"a/x": (2,)}, np.zeros((1, 2)))
    with pytest.raises(ValueError, match=r"group: no tensor named q2/\*"):
        _example().group("q2")
