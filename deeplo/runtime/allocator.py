"""The C allocator set to keep the memory it frees, so a network's large CPU tensors reuse pages.

glibc's malloc serves each allocation above its mmap threshold (32 MiB at most, set adaptively) with a fresh
``mmap`` and unmaps it when freed. A forward pass of a batch of 8 pairs allocates and frees hundreds of tensors of 1
to 100 MB, and the kernel faults in and zeroes every page of each anew. `keep_freed_memory` raises the mmap and trim
thresholds, so freed blocks stay in the heap for the next allocation: the process keeps its peak, and the kernel
does not zero it again. Elsewhere (macOS, musl) it does nothing.
"""

from __future__ import annotations

import ctypes
import platform

THRESHOLD = 1 << 30  # bytes: allocations up to this come from the heap, and up to this much freed memory stays in it
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)

_kept = False


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds to `THRESHOLD` in this process; True where they are set (glibc)."""
    global _kept
    if not _kept and platform.libc_ver()[0] == "glibc":
        mallopt = ctypes.CDLL(None).mallopt
        _kept = bool(mallopt(M_MMAP_THRESHOLD, THRESHOLD) and mallopt(M_TRIM_THRESHOLD, THRESHOLD))
    return _kept
