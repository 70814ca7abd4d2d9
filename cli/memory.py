"""Process-wide allocator settings for the long-running commands (analyze, check, batch).

An hour-long analyze allocates and frees gigabytes in arrays of a few megabytes from three
threads. glibc's malloc serves such arrays from its heaps once its dynamic mmap threshold has
grown (up to 32 MB), and freed heap memory between live blocks is not returned to the system,
so the resident size keeps the peak of everything ever freed. A fixed 1 MiB mmap threshold
returns such arrays to the system when they are freed, and pyarrow goes on the system
allocator because its mimalloc pool keeps freed pages too. docs/PERFORMANCE.md ("Memory") has
the measured figures.
"""

from __future__ import annotations

import ctypes
import ctypes.util

MMAP_THRESHOLD_BYTES = 1 << 20
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)


def return_freed_memory_promptly() -> bool:
    """Large allocations straight from mmap (freed back to the system at once) and pyarrow on
    the system allocator. Returns False where malloc is not glibc's (the settings are then left
    as they are: only the memory figure changes, never a result)."""
    try:
        import pyarrow as pa

        pa.set_memory_pool(pa.system_memory_pool())
    except (ImportError, NotImplementedError):
        pass
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return False
    ok = mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
    return ok and mallopt(_M_TRIM_THRESHOLD, 8 * MMAP_THRESHOLD_BYTES) == 1
