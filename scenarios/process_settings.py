"""Settings of a process of hev-acc that the C libraries read: memory and BLAS threads.

`keep_freed_memory`: freed memory is kept for reuse.  A run's outputs (the metrics, the
Parquet table, the figures, the recording) and the tuner's swarm work on arrays of a
few megabytes (at 100 egos a signal of a 400 s run is 3.2 MB), made and dropped by the
hundred.  With glibc's defaults a block that large is handed back to the system when
it is freed (``munmap``, or trimming the heap's top) and the next one of its size
faults its pages in again, zeroed by the kernel: the metrics of a 100-ego run took
18,800 page faults and 0.22 s, with the settings none and 0.18 s (measured
2026-12-22).  It raises the size from which a block gets a mapping of its own to 32 MiB
(glibc's largest) and the heap's trim threshold to 1 GiB, so that freed blocks stay in
the heap for the next array.  The peak memory is unchanged (a freed block is reused,
not added); what is kept after a peak is at most the peak.  A block above 32 MiB (a
signal of a 1000-ego run) is still mapped and unmapped as before.  On a C library
without ``mallopt`` (not glibc) it does nothing.  ``HEV_ACC_KEEP_FREED_MEMORY=0`` leaves
the allocator as it is.

`single_threaded_blas`: numpy's OpenBLAS runs one thread, unless the environment says
otherwise (``OPENBLAS_NUM_THREADS`` is set only where it is not).  hev-acc's matrix
products are small (the tuner's batched 79 x 5 by 5 x 64 products, the radar's 3 x 3
filters); OpenBLAS's extra threads gain nothing on them and spin after each call,
taking the core the output worker imports matplotlib on: measured 2026-12-22 on 2
cores, ``hev-acc tune`` 0.94 s -> 0.78 s (8 runs each, interleaved), the same gains to
the last bit.  A 100-ego run is not measurably changed (median ratio 0.99 over 6
interleaved pairs, 0.91-1.11) and gives the same files (timings apart).  It has to
run before numpy is imported.

`apply` does both; called first thing by the command line (whose output workers
inherit the environment), the output workers and a sweep's run processes.
"""

from __future__ import annotations

import ctypes
import os

__all__ = ["apply", "keep_freed_memory", "single_threaded_blas"]

#: glibc's mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
TRIM_THRESHOLD_BYTES = 1 << 30
#: ``0`` leaves the allocator as it is.
ENV_VAR = "HEV_ACC_KEEP_FREED_MEMORY"
#: OpenBLAS's thread count, where the environment sets none.
BLAS_ENV_VAR = "OPENBLAS_NUM_THREADS"


def keep_freed_memory() -> bool:
    """Keep freed memory for reuse (the module docstring); whether it was applied."""
    if os.environ.get(ENV_VAR, "1").strip() == "0":
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)
                and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))


def single_threaded_blas() -> None:
    """One OpenBLAS thread unless ``OPENBLAS_NUM_THREADS`` is set (before numpy loads)."""
    os.environ.setdefault(BLAS_ENV_VAR, "1")


def apply() -> None:
    """Both settings of the module docstring."""
    single_threaded_blas()
    keep_freed_memory()
