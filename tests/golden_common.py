"""Shared helpers of the golden-trace tests (tests/test_golden*.py)."""

from __future__ import annotations

import functools
import json

import numpy as np

from vm3ac_ref import golden
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.batch import Dims
from vm3ac_ref.flat import FlatParams

DIMS = Dims(n_agents=3, obs_dim=5, act_dim=2, x_dim=7)
DIMS_CN3 = Dims(n_agents=3, obs_dim=14, act_dim=2, x_dim=18)
SMALL = {"hidden": "16,16", "batch_size": 8}
K = 2  # update steps per test trace


def export(tmp_path, name="ref", algo="vm3ac", steps=K, sets=SMALL, **over):
    """``(path, trace, config)`` of an update trace on DIMS, written to ``tmp_path / name``."""
    config = resolve_config("cn3", algo, sets | over)
    trace = golden.export_update_trace(config, DIMS, steps)
    golden.write_trace(trace, tmp_path / name)
    return tmp_path / name, trace, config


def t_(trace, k, kind):
    """Tensor ``update/<k>/<kind>`` of ``trace``."""
    return trace.tensors[f"update/{k}/{kind}"]


def copy_tensors(trace) -> dict[str, np.ndarray]:
    """A candidate: a copy of every tensor of ``trace``."""
    return {k: v.copy() for k, v in trace.tensors.items()}


def flat(trace, k, when, buf) -> FlatParams:
    """Buffer ``buf`` of update k (``before``, ``after`` or ``grad``) as FlatParams."""
    layout = trace.meta["layout"][buf]
    arrays = {e["name"]: t_(trace, k, f"{when}/{buf}/{e['name']}") for e in layout}
    return FlatParams.from_arrays(arrays)


def check_shapes(manifest: dict, sizes: dict[str, int], widths: dict[str, tuple]) -> None:
    """Each tensor's shape is its kind's dimension tokens read with ``sizes``.

    A token ``in<k>`` / ``out<k>`` of a parameter of network ``net`` is that
    network's layer width ``widths[net][k]`` / ``widths[net][k + 1]``; every
    kind must also carry its meaning and equation (docs/golden-format.md).
    """
    for e in manifest["tensors"]:
        kind = manifest["kinds"][e["kind"]]
        assert kind["meaning"] and kind["equation"], e["kind"]
        net = e["kind"].split("/")[-2] if e["kind"].split("/")[-1][0] in "Wb" else None
        expected = []
        for tok in kind["dims"]:
            if tok.startswith(("in", "out")):
                layer = int(tok.lstrip("inout"))
                expected.append(widths[net][layer + tok.startswith("out")])
            else:
                expected.append(sizes[tok])
        assert e["shape"] == expected, (e["name"], kind["dims"])


@functools.cache
def catalogue_trace(name: str, dtype: str) -> golden.Trace:
    """Catalogue trace ``name`` in ``dtype``, exported once per test session (D-235)."""
    from vm3ac_ref.golden import export as golden_export

    return golden_export.export_catalogue(name, dtype)


@functools.cache
def catalogue_manifest(name: str, dtype: str) -> dict:
    """The manifest of :func:`catalogue_trace` as its ``.json`` holds it (JSON types)."""
    return json.loads(json.dumps(golden.manifest_of(catalogue_trace(name, dtype))))
