"""The process's memory allocator, set up for a tick that frees what it allocates.

A tick of a big crowd allocates and frees hundreds of temporary arrays, many larger than
glibc's default 128 KiB mmap threshold: each came as fresh pages from the kernel and went
back at its free, so every tick paid for the same megabytes again in page faults and zeroing
(measured at 10,000 characters: about 900 faults and 12 % of the tick). With the thresholds
raised, freed blocks stay in the heap and the next tick reuses them; the process keeps its
largest tick's working set, which it needs again 1/60 s later anyway.
"""

from __future__ import annotations

import ctypes
import os
import platform

# glibc <malloc.h> parameter numbers for mallopt().
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3

# Blocks up to this size come from the heap (glibc's largest allowed threshold on 64 bits).
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
# Free memory kept at the top of the heap before any is returned to the kernel.
TRIM_THRESHOLD_BYTES = 512 * 1024 * 1024


def tune_allocator() -> bool:
    """Raise glibc's mmap and trim thresholds for this process; False (nothing changed) on
    another C library (macOS, musl), where the allocator is left as it is, and when the user
    set either threshold (glibc's MALLOC_MMAP_THRESHOLD_, MALLOC_TRIM_THRESHOLD_) already."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    if {"MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_"} & set(os.environ):
        return False
    # The process's own symbols include the C library's (and no ldconfig run to find it).
    mallopt = getattr(ctypes.CDLL(None), "mallopt", None)
    if mallopt is None:
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    # Setting the mmap threshold also turns off glibc's own adjustment of both thresholds. A
    # 32-bit glibc refuses 32 MiB (its ceiling is 512 KiB): then nothing is changed.
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(
        mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)
    )
