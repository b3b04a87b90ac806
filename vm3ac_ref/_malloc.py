"""Opt-in glibc allocator tuning for long training runs (D-152): speed only, never numbers.

Not part of the algorithm.  With ``VM3AC_TUNE_MALLOC=1`` the command-line
entry points call :func:`tune_allocator_if_asked` once per process; on glibc,
``mallopt`` then keeps freed memory in the process (1 GiB mmap and trim
thresholds, 64 MiB top pad), so an update step's fresh arrays come from pages
already mapped.  Results are bitwise the same with and without it; the
default allocator is what ``benchmarks/update.py`` and ``benchmarks/train.py``
measure first.
"""

from __future__ import annotations

import ctypes
import os
import platform

TUNE_MALLOC_ENV = "VM3AC_TUNE_MALLOC"
# glibc's mallopt options (malloc.h) and the values set.
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
MALLOC_KEEP = 2**30  # bytes: no trimming, no mmap below 1 GiB (a step's arrays are a few MiB)
MALLOC_TOP_PAD = 2**26  # bytes grown at once when the heap must grow


def tune_allocator() -> bool:
    """glibc only: keep freed memory in the process instead of returning it to the OS (D-152).

    Returns whether the settings were applied: False where the C library is
    not glibc (a no-op there).
    """
    if platform.libc_ver()[0] != "glibc":
        return False
    mallopt = ctypes.CDLL(None).mallopt  # the process's glibc
    settings = ((M_TRIM_THRESHOLD, MALLOC_KEEP), (M_TOP_PAD, MALLOC_TOP_PAD))
    settings += ((M_MMAP_THRESHOLD, MALLOC_KEEP),)
    return all(mallopt(option, value) == 1 for option, value in settings)


def tune_allocator_if_asked() -> bool:
    """:func:`tune_allocator` iff the environment variable ``VM3AC_TUNE_MALLOC`` is "1" (D-152)."""
    return os.environ.get(TUNE_MALLOC_ENV) == "1" and tune_allocator()
