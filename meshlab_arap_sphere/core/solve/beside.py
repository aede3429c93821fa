"""The ARAP loop's solver of a large mesh, factored on another core while the start runs.

The start's decimation is one serial kernel that releases the GIL, so one core idles
through it.  From :data:`BESIDE_MIN_VERTICES` vertices (where K is factored by CHOLMOD's
supernodal code, :data:`.linsolve.SUPERNODAL_MIN_SIZE`) the loop's solver is made and K
factored in that time: K (Eq. 10) at the mesh's own radius r0 = (area / 4 pi)^(1/2), since
the radius the start's map asks for is not known yet.  The short loop and the polish use a
factorization only to precondition (the loop's steps, the polish's directions), so an r0
one serves them (on meshes whose start asks for 0.67 r0 too: docs/results.md); they work at
their own radius as before.

The map does not depend on where the factorization is made: on one core the same
factorization is made in the calling thread, before the loop (``threads=1``).
"""
import concurrent.futures

from ..compiled.blocks import thread_count
from ..geometry.linsolve import SUPERNODAL_MIN_SIZE
from .arap import ArapSphereSolver

#: from this many vertices the loop's solver is factored at r0, beside the start
BESIDE_MIN_VERTICES = SUPERNODAL_MIN_SIZE


def factored_loop_solver(V, F):
    """A fresh :class:`.ArapSphereSolver` of (V, F), K at r0 factored and its assembly freed.

    V : (n, 3) float64; F : (m, 3) int64
    """
    solver = ArapSphereSolver(V, F)
    solver.preconditioner_solve(release=True)       # the loop rebuilds K, G at its radius
    return solver


class LoopSolverBeside:
    """:func:`factored_loop_solver` of (V, F), on a thread of its own when there are cores.

    Parameters
    ----------
    V : (n, 3) float64; F : (m, 3) int64
    threads : int, optional
        Cores this process may use (default :func:`.blocks.thread_count`): from 2 the
        solver is made on a thread started here; with 1 it is made by :meth:`result`.
    """

    def __init__(self, V, F, threads=None):
        self._mesh = (V, F)
        self._pool = self._future = None
        if (thread_count() if threads is None else threads) >= 2:
            self._pool = concurrent.futures.ThreadPoolExecutor(
                1, thread_name_prefix="arap-loop-solver")
            self._future = self._pool.submit(factored_loop_solver, V, F)

    def result(self):
        """The solver (waits for its thread; raises what making it raised)."""
        if self._future is None:
            return factored_loop_solver(*self._mesh)
        try:
            return self._future.result()
        finally:
            self._pool.shutdown()                   # its thread joined

    def discard(self):
        """Wait for the thread, if any, without its result (the start failed)."""
        if self._pool is not None:
            self._pool.shutdown()


def loop_solver_beside(V, F, options, threads=None):
    """A :class:`LoopSolverBeside` for a mesh of at least :data:`BESIDE_MIN_VERTICES`
    vertices mapped with the short loop and the polish (the default), else None.

    V : (n, 3) float64; F : (m, 3) int64; options : MappingOptions
    """
    if len(V) < BESIDE_MIN_VERTICES or not (options.polish and options.mode == "certified"):
        return None
    return LoopSolverBeside(V, F, threads)
