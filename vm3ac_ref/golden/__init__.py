"""Golden traces of update steps of every algorithm: export and compare (docs/golden-format.md).

The package, by module:

* :mod:`~vm3ac_ref.golden.format`: files, manifest, layout (numpy only);
* :mod:`~vm3ac_ref.golden.tolerance`: the tolerance classes and their
  bounds (standard library only);
* :mod:`~vm3ac_ref.golden.compare`: compare a candidate with the reference
  and report (numpy only: a porter's ``compare`` imports nothing of the
  algorithms);
* :mod:`~vm3ac_ref.golden.catalogue`: every tensor kind, its dimension
  tokens, meaning and equation, per algorithm family (data only);
* :mod:`~vm3ac_ref.golden.record`: a gradient step, an environment step and
  an episode end into a trace, from what the update used (typed records);
* :mod:`~vm3ac_ref.golden.export`: update mode and train mode.

The command line ``vm3ac golden export | compare`` is :mod:`vm3ac_ref.cli`'s
(also ``python -m vm3ac_ref.golden``).  The names of ``record`` and
``export`` are loaded on first use, so ``import vm3ac_ref.golden`` alone
stays numpy-only.
"""

from __future__ import annotations

import importlib

from vm3ac_ref.golden.compare import (
    Comparison,
    TensorCheck,
    check_tensor,
    compare_traces,
    format_report,
    locate,
    parse_tol,
    summary_rows,
)
from vm3ac_ref.golden.format import (
    EXIT_MISMATCH,
    EXIT_OK,
    EXIT_STRUCTURE,
    FORMAT_NAME,
    FORMAT_VERSION,
    Trace,
    manifest_of,
    npz_bytes,
    read_arrays,
    read_manifest,
    target_averages,
    tensor_sha256,
    trace_paths,
    write_trace,
)
from vm3ac_ref.golden.tolerance import (
    TOLERANCES,
    U32,
    Scales,
    polyak_gain,
    target_tolerance,
    tolerance_for,
    tolerance_source,
)

_LAZY = {
    "export_update_trace": "export",
    "export_training_trace": "export",
    "export_catalogue": "export",
    "CATALOGUE": "catalogue",
    "synthetic_batch": "export",
    "synthetic_latent": "export",
    "BATCH_STREAM": "export",
    "TERMINATED_P": "export",
    "OPTIMIZERS": "export",
    "STEPS": "export",
    "family_for": "record",
    "RECORD_FIELDS": "record",
    "FAMILIES": "catalogue",
    "REPLAY_KINDS": "catalogue",
}

__all__ = [
    "EXIT_MISMATCH",
    "EXIT_OK",
    "EXIT_STRUCTURE",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "TOLERANCES",
    "U32",
    "Comparison",
    "Scales",
    "TensorCheck",
    "Trace",
    "check_tensor",
    "compare_traces",
    "format_report",
    "locate",
    "manifest_of",
    "npz_bytes",
    "parse_tol",
    "read_arrays",
    "read_manifest",
    "summary_rows",
    "polyak_gain",
    "target_averages",
    "target_tolerance",
    "tensor_sha256",
    "tolerance_for",
    "tolerance_source",
    "trace_paths",
    "write_trace",
    *_LAZY,
]


def __getattr__(name: str):
    """The export and record names, imported on first use (they load the algorithms)."""
    if name in _LAZY:
        return getattr(importlib.import_module(f"vm3ac_ref.golden.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'vm3ac_ref.golden' has no attribute {name!r}")
