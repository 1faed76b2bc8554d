"""How a training process keeps the memory its tensors free.

A training step allocates and frees the same few hundred tensors every step, many of them several
MB. glibc's defaults hand each freed block back to the system (large ones are unmapped, the heap's
top is trimmed), so the next step faults every page in again: a quarter or more of a default step
on 2 cores (reports/bench.md, "allocator"). Keeping freed memory in the process changes no number,
only where the bytes come from.
"""

from __future__ import annotations

import ctypes
import functools
import os

__all__ = ["keep_freed_memory", "GLIBC_ENVIRONMENT"]

# mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
# glibc's largest mmap threshold on 64-bit systems: blocks up to this size come from the heap
_HEAP_BLOCKS_UP_TO = 32 << 20
# freed memory at the heap's top stays in the process up to this much (above it, glibc trims)
_KEEP_UP_TO = 1 << 30
# the same two settings as glibc's environment variables, for a process started with them (code
# without this module: the benchmark's earlier commit)
GLIBC_ENVIRONMENT = {"MALLOC_MMAP_THRESHOLD_": str(_HEAP_BLOCKS_UP_TO), "MALLOC_TRIM_THRESHOLD_": str(_KEEP_UP_TO)}
# a user's own allocator settings win
_USER_SETTINGS = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_", "GLIBC_TUNABLES")


@functools.lru_cache(maxsize=None)
def keep_freed_memory() -> bool:
    """Tell glibc's malloc to serve blocks up to 32 MiB from the heap and to keep up to 1 GiB of
    freed memory instead of returning it to the system. Both settings are needed: either alone is
    slower than the defaults. Once per process. Returns whether they were applied: False where the
    user set glibc's allocator variables (``MALLOC_*_``, ``GLIBC_TUNABLES``), or the C library has
    no ``mallopt`` (macOS, musl). With another malloc preloaded (jemalloc, tcmalloc) the call
    reaches glibc's and changes nothing."""
    if any(name in os.environ for name in _USER_SETTINGS):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, _HEAP_BLOCKS_UP_TO)) and bool(mallopt(_M_TRIM_THRESHOLD, _KEEP_UP_TO))
