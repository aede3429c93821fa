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
import threading

from ..compiled.blocks import thread_count
from ..geometry.linsolve import SUPERNODAL_MIN_SIZE
from .arap import ArapSphereSolver

#: from this many vertices the loop's solver is factored at r0, beside the start
BESIDE_MIN_VERTICES = SUPERNODAL_MIN_SIZE


class LoopSolverBeside:
    """The loop's :class:`.ArapSphereSolver` of (V, F), its K at r0 factored.

    Parameters
    ----------
    V : (n, 3) float64; F : (m, 3) int64
    threads : int, optional
        Cores this process may use (default :func:`.blocks.thread_count`): from 2 the
        solver is made on a thread of its own, started here; with 1 it is made by
        :meth:`result`.
    """

    def __init__(self, V, F, threads=None):
        self._V, self._F = V, F
        self._solver = self._error = None
        self._thread = None
        if (thread_count() if threads is None else threads) >= 2:
            self._thread = threading.Thread(target=self._make, name="arap-loop-solver",
                                            daemon=True)
            self._thread.start()

    def _make(self):
        try:
            solver = ArapSphereSolver(self._V, self._F)
            solver.preconditioner_solve(release=True)   # the loop rebuilds K, G at its radius
            self._solver = solver
        except Exception as exc:            # noqa: BLE001 - re-raised by result()
            self._error = exc

    def result(self):
        """The solver (waits for its thread; raises what making it raised)."""
        if self._thread is not None:
            self._thread.join()
        elif self._solver is None and self._error is None:
            self._make()
        self._V = self._F = None
        if self._error is not None:
            raise self._error
        return self._solver

    def discard(self):
        """Wait for the thread, if any, and drop what it made (the start failed)."""
        if self._thread is not None:
            self._thread.join()
        self._V = self._F = self._solver = self._error = None


def loop_solver_beside(V, F, options, threads=None):
    """A :class:`LoopSolverBeside` for a mesh of at least :data:`BESIDE_MIN_VERTICES`
    vertices mapped with the short loop and the polish (the default), else None.

    V : (n, 3) float64; F : (m, 3) int64; options : MappingOptions
    """
    if len(V) < BESIDE_MIN_VERTICES or not (options.polish and options.mode == "certified"):
        return None
    return LoopSolverBeside(V, F, threads)
