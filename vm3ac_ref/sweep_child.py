"""The process of one sweep run: ``vm3ac train ...`` that dies with the sweep that launched it.

:mod:`vm3ac_ref.sweep` starts every run as ``python -m vm3ac_ref.sweep_child
PARENT_PID train ...``.  This module sits above the command line it calls
and nothing imports it, so the sweep (which the command line offers as
``vm3ac sweep``) and the command line never import each other.
"""

from __future__ import annotations

import ctypes
import os
import sys

from vm3ac_ref.cli import main

# Linux prctl option: signal delivered to a process when its parent thread dies.
PR_SET_PDEATHSIG = 1
SIGKILL = 9


def child_main(argv: list[str]) -> int:
    """``python -m vm3ac_ref.sweep_child PARENT_PID train ...``: the CLI, dying with its launcher.

    On Linux the process asks for SIGKILL when the thread that launched it
    dies (``prctl(PR_SET_PDEATHSIG)``), and exits at once if that launcher is
    already gone, so killing a sweep (even with ``kill -9``) stops its runs;
    elsewhere this is a no-op.  Then it is exactly ``vm3ac train ...``.
    """
    parent = int(argv[0])
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, SIGKILL, 0, 0, 0)
        if os.getppid() != parent:
            return 1
    return main(argv[1:])


if __name__ == "__main__":
    sys.exit(child_main(sys.argv[1:]))
