"""How a training process keeps the memory its tensors free.

A training step allocates and frees the same few hundred tensors every step, many of them several
MB. glibc's defaults hand each freed block back to the system (large ones are unmapped, the heap's
top is trimmed), so the next step faults every page in again: about a fifth of a default step on
2 cores (reports/bench.md, "allocator"). Keeping freed memory in the process changes no number,
only where the bytes come from; the resident size stays at the step's peak.
"""

from __future__ import annotations

import ctypes
import ctypes.util

__all__ = ["keep_freed_memory"]

# mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
# glibc's largest mmap threshold on 64-bit systems: blocks up to this size come from the heap
_HEAP_BLOCKS_UP_TO = 32 << 20
# freed memory at the heap's top stays in the process up to this much
_KEEP_UP_TO = 1 << 30


def keep_freed_memory() -> bool:
    """Tell glibc's malloc to serve blocks up to 32 MiB from the heap and not to return freed
    memory to the system. Both settings are needed: either alone is slower than the defaults.
    Returns whether they took effect (False where the C library has no ``mallopt``, e.g. macOS
    or musl, which then keep their own behaviour)."""
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, _HEAP_BLOCKS_UP_TO)) and bool(mallopt(_M_TRIM_THRESHOLD, _KEEP_UP_TO))
