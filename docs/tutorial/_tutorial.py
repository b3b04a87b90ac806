"""What every chapter of the tutorial shares: where its figure and its quoted numbers go.

A chapter draws its figure in the notebook as usual.  When the environment
variable ``VM3AC_TUTORIAL_OUT`` names a directory, it also writes the figure
there as ``<chapter>.png`` and the numbers its text quotes as
``<chapter>.json`` (D-255): ``docs/tutorial/figures/`` holds the committed
copies, and ``tests/test_tutorial.py`` runs every chapter into a temporary
directory and checks the numbers.  The repository root is put on
``sys.path`` so that a chapter can use ``paper_checks/_oracles.py`` (the
SciPy oracles of the paper checks), which is not part of the installed
package.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

OUT_ENV = "VM3AC_TUTORIAL_OUT"
DPI = 100  # D-255: figures small enough to commit (about 100 kB each)


def out_dir() -> Path | None:
    """The directory named by ``VM3AC_TUTORIAL_OUT`` (created), or None when it is unset."""
    value = os.environ.get(OUT_ENV, "")
    if not value:
        return None
    path = Path(value)
    path.mkdir(parents=True, exist_ok=True)
    return path


def save_figure(fig, name: str) -> Path | None:
    """Write ``fig`` as ``<out>/<name>.png`` (no timestamp in the file), if an output is set."""
    out = out_dir()
    if out is None:
        return None
    path = out / f"{name}.png"
    fig.savefig(path, dpi=DPI, metadata={"Software": None}, bbox_inches="tight")
    return path


def _plain(value):
    """``value`` with numpy scalars and arrays turned into JSON numbers and lists."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return float(value)
    return value


def save_numbers(name: str, numbers: dict) -> Path | None:
    """Write the numbers a chapter's text quotes as ``<out>/<name>.json``, if an output is set."""
    out = out_dir()
    if out is None:
        return None
    path = out / f"{name}.json"
    path.write_text(json.dumps(_plain(numbers), indent=1, sort_keys=True) + "\n")
    return path
