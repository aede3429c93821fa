"""A heap that keeps the memory a map frees, in this package's own processes.

glibc's malloc gives the top of its heap back to the system as soon as 128 kB
there are free (``M_TRIM_THRESHOLD``), and serves blocks of 128 kB and more
with fresh mappings (``M_MMAP_THRESHOLD``, adjusted up to 32 MB as the process
goes; blocks beyond 32 MB always get one).  The polish allocates and frees the
same arrays every iteration, and every fresh page costs a page fault:

- on a small mesh (the fish: (3, m) arrays of 45 kB, which never raise the
  thresholds) the frees trimmed the heap in every iteration and the next
  allocations faulted its pages in again;
- on a large one, every array of more than 32 MB (the kernels' and CHOLMOD's
  own, which numpy's huge pages do not cover) was a new mapping, faulted in
  4 kB pages and unmapped at its free: on multi-million-vertex meshes a large
  share of the run was spent in the kernel (docs/results.md, "A heap without
  mappings").

:func:`steady_heap` serves every block from the heap, for every thread, and keeps up to
1 GB of freed memory at its top, so that freed blocks are reused as they are.  Freed
memory inside the heap is given back by :func:`release_heap`, which the batch
workers call between meshes.

It changes the whole process, so only the command line and the batch workers
call it, never a library call made in someone else's process.
"""
import ctypes

#: glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_M_ARENA_MAX = -8
#: the heap's top is given back beyond this much free memory
TRIM_THRESHOLD_BYTES = 1 << 30


def _libc_function(name, argtypes):
    """The process's libc function ``name`` with int result, or None where it has none."""
    try:
        function = getattr(ctypes.CDLL(None), name)    # the symbols of the process: its libc
    except (OSError, AttributeError, TypeError):
        return None
    function.argtypes = argtypes
    function.restype = ctypes.c_int
    return function


def steady_heap():
    """Serve every block from the heap and keep freed memory (module docstring).

    Returns
    -------
    bool
        False where there is no glibc ``mallopt`` (macOS, Windows, musl's
        no-op): the allocator is left as it is.
    """
    mallopt = _libc_function("mallopt", [ctypes.c_int, ctypes.c_int])
    if mallopt is None:
        return False
    # no mappings of their own: when the heap cannot grow, glibc still maps as a fallback.  One
    # arena: another thread's arena is made of 64 MB heaps, so its larger blocks (the loop
    # solver's factorization beside the start, :mod:`...core.solve.beside`) would be mapped
    return bool(mallopt(_M_MMAP_MAX, 0) and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)
                and mallopt(_M_ARENA_MAX, 1))


def release_heap():
    """Give the heap's free memory back to the system (glibc's ``malloc_trim``).

    Returns
    -------
    bool
        Whether any memory was given back (False too where there is no glibc).
    """
    malloc_trim = _libc_function("malloc_trim", [ctypes.c_size_t])
    return bool(malloc_trim is not None and malloc_trim(0))
