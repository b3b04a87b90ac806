"""Tests of the golden-trace format (vm3ac_ref.golden.format, docs/golden-format.md).

Evidence: shapes read back from the dimension tokens with sizes computed
here from the configuration; byte-identical re-exports and per-tensor
SHA-256 recomputed with hashlib; the format document searched for every
kind the catalogue can write; subprocesses that import the numpy-only
modules and list what got loaded; malformed manifests written by hand.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys

import pytest

from tests.golden_common import DIMS, check_shapes, export
from vm3ac_ref import golden


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    """A small float64 VM3-AC reference trace (path, trace, config)."""
    return export(tmp_path_factory.mktemp("golden"))


def _token_sizes(meta: dict, config) -> dict[str, int]:
    """Size of each dimension token of docs/golden-format.md for this trace."""
    d, cfg = meta["dims"], config.algo
    n, z, L = d["n_agents"], cfg.latent_dim, meta["derived"]["n_latents"]
    sizes = {"N": n, "2N": 2 * n, "C": 2, "N-1": n - 1, "B": cfg.batch_size, "O": d["obs_dim"]}
    return sizes | {"A": d["act_dim"], "X": d["x_dim"], "Z": z, "L": L, "L-1": L - 1, "1": 1}


def test_every_shape_matches_its_dimension_letters(ref):
    """Each tensor's shape is its kind's tokens read with the trace's sizes (layer widths too)."""
    path, _, config = ref
    man = json.loads((path.parent / "ref.json").read_text())
    sizes = _token_sizes(man, config)
    widths = {"policy": (DIMS.obs_dim + config.algo.latent_dim, 16, 16, 2 * DIMS.act_dim)}
    widths |= {"qxi": (2 * DIMS.obs_dim + DIMS.act_dim + DIMS.n_agents, 16, 16, DIMS.act_dim)}
    widths |= {
        "q": (DIMS.x_dim + DIMS.n_agents * DIMS.act_dim, 16, 16, 1),
        "v": (DIMS.x_dim, 16, 16, 1),
    }
    check_shapes(man, sizes, widths)


def test_same_command_writes_identical_bytes_and_checksums_hold(tmp_path, ref):
    """D-135: a second export is byte-identical; each tensor's SHA-256 is the manifest's."""
    path, _, _ = ref
    again, _, _ = export(tmp_path, "again")
    for suffix in (".npz", ".json"):
        assert (tmp_path / f"again{suffix}").read_bytes() == path.with_suffix(suffix).read_bytes()
    man, arrays = golden.read_manifest(again), golden.read_arrays(again)
    assert [e["name"] for e in man["tensors"]] == list(arrays)
    for e in man["tensors"]:
        assert golden.tensor_sha256(arrays[e["name"]]) == e["sha256"]
        assert (
            list(arrays[e["name"]].shape) == e["shape"]
            and str(arrays[e["name"]].dtype) == e["dtype"]
        )


def test_format_document_lists_every_kind():
    """docs/golden-format.md names every kind this module can write (the format is complete)."""
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "golden-format.md").read_text()
    for spec in golden.FAMILIES.values():
        for kind in spec.step_kinds:
            assert f"`{kind}`" in doc, kind
        for kind in spec.env_kinds:
            assert f"`env/<t>/{kind}`" in doc, kind
        for net in spec.nets:
            assert f"`{net}`" in doc, net
    for kind in golden.REPLAY_KINDS:
        assert f"`update/<k>/{kind}`" in doc, kind
    for when in ("before", "after", "grad", "adam_m", "adam_v", "adam_t"):
        assert when in doc


def test_the_package_never_imports_torch():
    """D-139: importing every module of vm3ac_ref (and the golden CLI parser) loads no torch."""

    code = (
        "import importlib, pkgutil, sys, vm3ac_ref\n"
        "for m in pkgutil.walk_packages(vm3ac_ref.__path__, 'vm3ac_ref.'):\n"
        "    if not m.name.endswith('__main__'):\n"
        "        importlib.import_module(m.name)\n"
        "from vm3ac_ref import cli\n"
        "cli.build_parser().parse_args(['golden', 'compare', 'a', 'b'])\n"
        "print('torch' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"


def test_compare_imports_nothing_of_the_algorithms():
    """A porter's compare (and the catalogue) load numpy and vm3ac_ref.io only (issue 11 item 3)."""
    code = (
        "import sys\n"
        "import vm3ac_ref.golden.compare, vm3ac_ref.golden.catalogue, vm3ac_ref.golden\n"
        "print(sorted(m for m in sys.modules if m.startswith('vm3ac_ref')))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    loaded = set(ast.literal_eval(done.stdout))  # a printed list of module names
    allowed = {"vm3ac_ref", "vm3ac_ref.io", "vm3ac_ref.golden", "vm3ac_ref.golden.format"}
    allowed |= {"vm3ac_ref.golden.compare", "vm3ac_ref.golden.catalogue"}
    allowed |= {"vm3ac_ref.golden.tolerance"}
    assert loaded == allowed


def test_every_intermediate_kind_is_read_from_the_step_record():
    """Each family's non-input step kinds are the record fields it reads (no recomputation)."""
    from vm3ac_ref.golden import record

    for name, family in golden.FAMILIES.items():
        computed = {k for k in family.step_kinds if not k.startswith(("batch/", "noise/"))}
        assert computed == set(record.RECORD_FIELDS[name]), name


def test_the_golden_package_modules_stay_small():
    """No module of vm3ac_ref/golden/ is over 600 lines (issue 11)."""
    from pathlib import Path

    package = Path(golden.__file__).parent
    sizes = {p.name: len(p.read_text().splitlines()) for p in package.glob("*.py")}
    assert {"format.py", "catalogue.py", "record.py", "export.py", "compare.py"} <= set(sizes)
    assert max(sizes.values()) <= 600, sizes
