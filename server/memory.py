"""Process memory: the resident set size, and handing freed heap back to the OS after a reset.

A reset replaces the whole cell (MuJoCo model and data, cameras' ray tables: some tens of MB).
The old cell is freed by reference counting the moment the new one is built (``sim`` keeps no
reference cycles between its parts); what glibc's allocator keeps of it afterwards is returned
with ``malloc_trim(0)``, so the resident size stays flat across resets instead of creeping up
by fragmentation. Units: MB = 10^6 bytes.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import resource
from functools import cache
from typing import Any


@cache
def _libc() -> Any:
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
    except OSError:  # pragma: no cover - no C library to load (not Linux/glibc)
        return None
    return libc if libc is not None and hasattr(libc, "malloc_trim") else None


def release_freed() -> None:
    """Hand the allocator's free pages back to the OS where it can (glibc; a no-op elsewhere).
    No ``gc.collect()``: the cell has no cycles, and a full collection would hold the GIL for
    about 0.1 s in the sim thread."""
    libc = _libc()
    if libc is not None:
        libc.malloc_trim(0)


def rss_mb() -> float:
    """The resident set size of this process now [MB] (Linux ``/proc``; else the peak)."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):  # pragma: no cover - not Linux
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6
