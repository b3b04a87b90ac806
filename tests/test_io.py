"""vm3ac_ref.io: atomic writes (old file intact on failure), exact round trips."""

import json
import os

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from vm3ac_ref import io


def _leftovers(directory):
    """Temporary files the writer may have left behind."""
    return [p for p in os.listdir(directory) if p.endswith(io.TMP_SUFFIX)]


def test_atomic_write_replaces_content_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "f.bin"
    target.write_bytes(b"old")
    io.atomic_write_bytes(target, b"new content")
    assert target.read_bytes() == b"new content"
    assert _leftovers(tmp_path) == []


@pytest.mark.parametrize("failing", ["fsync", "replace"])
def test_failed_write_keeps_the_previous_file(tmp_path, monkeypatch, failing):
    target = tmp_path / "checkpoint.npz"
    target.write_bytes(b"the last good checkpoint")

    def boom(*args, **kwargs):
        raise OSError(f"simulated failure in os.{failing}")

    monkeypatch.setattr(io.os, failing, boom)
    with pytest.raises(OSError, match="simulated"):
        io.atomic_write_bytes(target, b"half-written")
    monkeypatch.undo()
    assert target.read_bytes() == b"the last good checkpoint"
    assert _leftovers(tmp_path) == []


def test_new_files_get_the_umask_mode_not_mkstemp_0600(tmp_path):
    old = os.umask(0o022)
    try:
        io.write_json(tmp_path / "c.json", {"a": 1})
    finally:
        os.umask(old)
    assert (tmp_path / "c.json").stat().st_mode & 0o777 == 0o644


def test_missing_directory_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        io.write_json(tmp_path / "nope" / "c.json", {})


def test_npz_round_trip_is_bitwise_for_every_dtype(tmp_path):
    rng = np.random.default_rng(0)
    arrays = {
        "f64": rng.standard_normal((3, 4)),
        "f32": rng.standard_normal(5).astype(np.float32),
        "i64": np.arange(7, dtype=np.int64),
        "b": np.array([True, False]),
        "empty": np.zeros((0, 2, 3)),
        "meta": io.json_array({"x": [1, 2.5], "s": "t"}),
    }
    io.write_npz(tmp_path / "a.npz", arrays)
    back = io.read_npz(tmp_path / "a.npz")
    assert set(back) == set(arrays)
    for k, v in arrays.items():
        assert back[k].dtype == v.dtype and back[k].shape == v.shape
        assert np.array_equal(back[k], v)
    assert io.from_json_array(back["meta"]) == {"x": [1, 2.5], "s": "t"}


def test_object_arrays_are_refused(tmp_path):
    with pytest.raises(ValueError, match="dtype object"):
        io.write_npz(tmp_path / "a.npz", {"o": np.array([{}, 1], dtype=object)})


def test_from_json_array_rejects_other_arrays():
    with pytest.raises(ValueError, match="0-d unicode"):
        io.from_json_array(np.zeros(2))


@settings(max_examples=30)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), max_size=8))
@example([5e-324, 1.7976931348623157e308, -0.0, 0.1])
def test_json_floats_read_back_bitwise(tmp_path_factory, values):
    path = tmp_path_factory.mktemp("j") / "v.json"
    io.write_json(path, {"v": values})
    back = io.read_json(path)["v"]
    assert np.array_equal(np.array(back, dtype=np.float64), np.array(values, dtype=np.float64))
    # the sign of zero survives too (array_equal would not see it)
    assert [np.signbit(b) for b in back] == [np.signbit(v) for v in values]


def test_generator_state_survives_json(tmp_path):
    g = np.random.default_rng(123)
    g.standard_normal(10)
    io.write_json(tmp_path / "s.json", g.bit_generator.state)
    h = np.random.Generator(np.random.PCG64())
    h.bit_generator.state = io.read_json(tmp_path / "s.json")
    assert np.array_equal(g.standard_normal(5), h.standard_normal(5))


def test_csv_round_trip_with_ints_and_nan(tmp_path):
    rows = [[100, 0.25, 1 / 3, float("nan")], [200, 1e-300, -2.5, 7.0]]
    io.write_csv(tmp_path / "e.csv", ["step", "a", "b", "c"], rows)
    text = (tmp_path / "e.csv").read_text()
    assert text.splitlines()[1].startswith("100,")  # an int stays an int
    header, values = io.read_csv(tmp_path / "e.csv")
    assert header == ["step", "a", "b", "c"]
    assert np.array_equal(values, np.array(rows, dtype=np.float64), equal_nan=True)


def test_csv_with_no_rows_reads_as_an_empty_table(tmp_path):
    io.write_csv(tmp_path / "e.csv", ["step", "a"], [])
    header, values = io.read_csv(tmp_path / "e.csv")
    assert header == ["step", "a"] and values.shape == (0, 2)


def test_csv_row_length_must_match_header(tmp_path):
    with pytest.raises(ValueError, match="row of length 1"):
        io.write_csv(tmp_path / "e.csv", ["a", "b"], [[1.0]])


def test_write_json_is_plain_json(tmp_path):
    io.write_json(tmp_path / "c.json", {"k": [1, 2]})
    assert json.loads((tmp_path / "c.json").read_text()) == {"k": [1, 2]}
