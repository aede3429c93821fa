"""Large meshes' per-face kernels run on all cores: the faces cut into fixed blocks, one kernel
call per block, the calls shared among a few threads.

The compiled kernels release the GIL (``nogil``), so plain threads run them side
by side; numba's own parallel loops were slower on 2 busy cores (:mod:`.kernels`,
:mod:`.kernels_polish`).  The blocks depend on the face count only, never on the
number of threads: per-face outputs are the same bits as in one pass, sums over
the faces are added block by block in block order, and sums at the vertices are
added serially in face order (:func:`.kernels.corner_sums`), as one pass does.  So
a map is the same to the last bit with any thread count, and meshes under
2 x :data:`MIN_BLOCK_FACES` faces (one block, run in the calling thread) are
mapped exactly as without blocks.

Kernels whose result does not depend on how the faces are cut (per-face outputs, and the
smallest or largest of a per-face value) run through :func:`run_split` instead: from
:data:`MIN_SPLIT_FACES` faces, below the blocks' size, they are cut into one part per
thread, so mid-sized meshes use both cores too, with the same bits as one pass.
"""
import os
import threading

#: the smallest block: a call of the evaluation on 60k faces takes about 20 ms, on which a
#: thread's hand-over (tens of microseconds) is lost
MIN_BLOCK_FACES = 60_000
#: at most this many blocks, whatever the cores
MAX_BLOCKS = 8
#: the smallest mesh whose order-free kernels (:func:`run_split`) are cut into one part per
#: thread: the cut pays from meshes of bimba's size (17.7k faces), not at spot's (5.9k)
#: (docs/results.md, "The sword's iterations cheaper")
MIN_SPLIT_FACES = 16_000

_pool, _pool_threads = None, 0
_pool_lock = threading.Lock()


def face_slices(m):
    """The blocks of ``m`` faces: a list of slices in order, covering range(m), set by m alone."""
    count = max(1, min(MAX_BLOCKS, m // MIN_BLOCK_FACES))
    bounds = [m * b // count for b in range(count + 1)]
    return [slice(bounds[b], bounds[b + 1]) for b in range(count)]


def thread_count():
    """Threads for the blocks: the cores this process may use, or NUMBA_NUM_THREADS if set lower."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:                     # pragma: no cover - not on Linux
        cores = os.cpu_count() or 1
    wanted = os.environ.get("NUMBA_NUM_THREADS", "")
    if wanted.isdigit() and int(wanted) > 0:
        cores = min(cores, int(wanted))
    return max(1, min(cores, MAX_BLOCKS))


def _shared_pool(threads):
    global _pool, _pool_threads
    with _pool_lock:
        if _pool is None or _pool_threads != threads:
            import concurrent.futures           # here: the numpy path of small meshes has no pool

            _pool = concurrent.futures.ThreadPoolExecutor(threads, thread_name_prefix="arap-faces")
            _pool_threads = threads
        return _pool


def _forget_pool():
    """In a forked child: the parent's threads are not there, so a new pool is made when needed."""
    global _pool, _pool_lock, _pool_threads
    _pool, _pool_lock, _pool_threads = None, threading.Lock(), 0


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def run_blocks(work, m):
    """``work(block)`` for the blocks of ``m`` faces (:func:`face_slices`), on the shared threads
    when there are several; the results in a list, in block order."""
    if m < 2 * MIN_BLOCK_FACES:                # one block: no thread count to look up
        return [work(slice(0, m))]
    blocks, threads = face_slices(m), thread_count()
    if threads == 1:
        return [work(b) for b in blocks]
    return list(_shared_pool(threads).map(work, blocks))


def split_slices(m):
    """The parts :func:`run_split` cuts ``m`` faces into (one per thread, in order), or None
    where it runs the blocks of :func:`face_slices` instead."""
    if m < MIN_SPLIT_FACES or m >= 2 * MIN_BLOCK_FACES:
        return None
    threads = thread_count()
    if threads == 1:
        return None
    bounds = [m * p // threads for p in range(threads + 1)]
    return [slice(bounds[p], bounds[p + 1]) for p in range(threads)]


def run_split(work, m):
    """``work(part)`` for parts of ``m`` faces, for kernels whose results do not depend on the
    cut (per-face outputs, smallest or largest values); the results in a list, in order.

    Meshes with blocks (:func:`face_slices`) keep them; from :data:`MIN_SPLIT_FACES` faces
    below that, one part per thread.
    """
    if m < MIN_SPLIT_FACES:                    # the small meshes' path: one call, no look-ups
        return [work(slice(0, m))]
    parts = split_slices(m)
    if parts is None:
        return run_blocks(work, m)
    others = [_shared_pool(thread_count()).submit(work, part) for part in parts[1:]]
    first = work(parts[0])                     # in this thread: one hand-over fewer
    return [first] + [future.result() for future in others]


def uses_threads(m):
    """Whether a mesh of ``m`` faces runs its per-face passes on more than one thread, bool."""
    return m >= MIN_SPLIT_FACES and thread_count() > 1


def start_beside(work):
    """``work()`` started on a shared thread; its future, returned once it runs.

    Waiting for the start lets a call the caller makes next overlap it even if that call
    holds the GIL (a back-substitution), as long as ``work`` spends its time in code that
    releases it (a ``nogil`` kernel).
    """
    started = threading.Event()

    def job():
        started.set()
        return work()
    future = _shared_pool(thread_count()).submit(job)
    started.wait()
    return future


def add_in_order(parts):
    """The sum of ``parts`` (numbers, or tuples of numbers added entry by entry) in their order."""
    total = parts[0]
    for part in parts[1:]:
        total = tuple(a + b for a, b in zip(total, part)) if isinstance(part, tuple) else total + part
    return total
