"""Keeping freed memory for reuse, so a batched step does not fault in fresh pages every time.

A step of thousands of worlds allocates and frees tensors of a few MiB each. By default glibc's
``malloc`` gives freed blocks that large back to the system (it unmaps them, or trims them off the
top of its heap), so each step's new tensors arrive as fresh pages that the kernel must fault in and
zero: about 1,300 page faults a compiled ``dual`` step at 4096 worlds, and 8,000 an eager step at
2048 (docs/measured.md, *Page faults*). Serving blocks up to 32 MiB from the heap and keeping up
to 256 MiB of freed heap removes them. The command line calls :func:`keep_freed_memory` first;
a script of one's own can call it too, before its first step.
"""

from __future__ import annotations

import ctypes
import os
import platform
from collections.abc import MutableMapping

MMAP_THRESHOLD = 32 << 20
"""Blocks up to this size (bytes) come from the heap, not a mapping of their own (glibc's largest allowed)."""
TRIM_THRESHOLD = 256 << 20
"""Freed memory (bytes) the heap keeps at its top before it gives any back to the system."""
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
"""``mallopt`` parameter numbers (``malloc.h``)."""
USER_SETTINGS = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")
"""Environment variables that, when set (or ``glibc.malloc`` tunables in ``GLIBC_TUNABLES``), leave malloc to the user."""


def keep_freed_memory(environ: MutableMapping[str, str] | None = None) -> bool:
    """Makes glibc's ``malloc`` keep freed blocks for reuse, in this process and the ones it starts.

    This process is set through ``mallopt``; its children (training workers, benchmark processes)
    through ``MALLOC_MMAP_THRESHOLD_`` and ``MALLOC_TRIM_THRESHOLD_`` in ``environ``, which glibc
    reads when a process starts. Nothing is changed when the user has set either variable or a
    ``glibc.malloc`` tunable, or off glibc.

    Args:
        environ: The environment the children inherit (``os.environ`` by default).

    Returns:
        Whether the settings were applied.
    """
    environ = os.environ if environ is None else environ
    if any(name in environ for name in USER_SETTINGS) or "glibc.malloc." in environ.get("GLIBC_TUNABLES", ""):
        return False
    if platform.libc_ver()[0] != "glibc":
        return False
    libc = ctypes.CDLL(None)
    if not (libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) and libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD)):
        return False
    environ["MALLOC_MMAP_THRESHOLD_"] = str(MMAP_THRESHOLD)
    environ["MALLOC_TRIM_THRESHOLD_"] = str(TRIM_THRESHOLD)
    return True
