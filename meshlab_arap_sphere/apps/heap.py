"""A heap that keeps the memory a map frees, in this package's own processes.

glibc's malloc gives the top of its heap back to the system as soon as 128 kB
there are free (``M_TRIM_THRESHOLD``), and serves blocks of 128 kB and more
with fresh mappings until freeing one raises that threshold
(``M_MMAP_THRESHOLD``, adjusted up to 32 MB as the process goes).  The polish
allocates and frees the same arrays every iteration.  On a small mesh (the
fish: (3, m) arrays of 45 kB, which never raise the thresholds) the frees
trimmed the heap in every iteration and the next allocations faulted its pages
in again (docs/results.md, "numba without all of scipy.linalg, a steady heap").
:func:`steady_heap` sets both thresholds at once to where glibc's own adjustment
ends on large meshes: mappings from 32 MB, and at most 64 MB of freed memory kept.

It changes the whole process, so only the command line and the batch workers
call it, never a library call made in someone else's process.
"""
import ctypes

#: glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: blocks from this size get a mapping of their own (glibc's largest dynamic threshold)
MMAP_THRESHOLD_BYTES = 32 << 20
#: the heap's top is given back beyond this much free memory (glibc: twice the mmap threshold)
TRIM_THRESHOLD_BYTES = 64 << 20


def steady_heap():
    """Set glibc's two thresholds (module docstring).

    Returns
    -------
    bool
        False where there is no glibc ``mallopt`` (macOS, Windows, musl's
        no-op): the allocator is left as it is.
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt          # the symbols of the process: its libc
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)
                and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
